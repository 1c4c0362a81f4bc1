//! Connection URLs as MAVLink tooling and MAVSDK write them, and the one
//! non-MAVLink vehicle address, `ardrone:HOST`: every URL a config or a
//! `--connect` gives is read here.
//!
//! `udp:` and `udp://` listen, as `udpin:` does (pymavlink, MAVProxy and
//! MAVSDK all read them so); `tcp:` and `tcp://` connect, as `tcpout:` does.

use super::LinkError;
use std::net::{IpAddr, SocketAddr, ToSocketAddrs};

/// A parsed connection URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkUrl {
    /// Listen on a UDP address; replies go to the last sender.
    UdpIn(SocketAddr),
    /// Send to a UDP address from an ephemeral port.
    UdpOut(SocketAddr),
    /// Accept one TCP client at a time.
    TcpIn(SocketAddr),
    /// Connect to a TCP server (reconnects when it goes away).
    TcpOut(SocketAddr),
    /// A serial device (reopened when it disappears, as a USB autopilot does on reboot).
    Serial { path: String, baud: u32 },
}

/// Default baud rate when a serial URL does not give one (MAVLink telemetry radios).
pub const DEFAULT_BAUD: u32 = 57_600;

/// Baud rates a serial link accepts: the standard termios rates MAVLink
/// radios and autopilot UARTs use.
pub const BAUD_RATES: &[u32] = &[
    1_200, 2_400, 4_800, 9_600, 19_200, 38_400, 57_600, 115_200, 230_400, 460_800, 500_000, 576_000, 921_600, 1_000_000, 1_500_000,
    2_000_000, 3_000_000,
];

/// Where an AR.Drone is: `ardrone:HOST`, its standard ports (AT 5556,
/// navdata 5554) overridable as `ardrone:HOST?at=PORT&navdata=PORT`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ArDroneAddr {
    pub host: IpAddr,
    pub at_port: u16,
    pub navdata_port: u16,
}

/// What a vehicle URL (`connection.url`, `--connect`) names: a MAVLink
/// link or an AR.Drone.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum VehicleUrl {
    Link(LinkUrl),
    ArDrone(ArDroneAddr),
}

impl VehicleUrl {
    /// Parse a MAVLink link URL or `ardrone:HOST[?at=PORT&navdata=PORT]`.
    pub fn parse(url: &str) -> Result<VehicleUrl, LinkError> {
        let url = url.trim();
        match url.strip_prefix(ARDRONE_SCHEME) {
            Some(rest) => parse_ardrone(rest).map(VehicleUrl::ArDrone).map_err(|reason| url_err(url, reason)),
            None => LinkUrl::parse(url).map(VehicleUrl::Link),
        }
    }
}

const ARDRONE_SCHEME: &str = "ardrone:";

fn parse_ardrone(rest: &str) -> Result<ArDroneAddr, String> {
    let (host, query) = rest.split_once('?').unwrap_or((rest, ""));
    let host: IpAddr = host
        .parse()
        .map_err(|_| format!("{host:?} is not an IP address (give ardrone:192.168.1.1)"))?;
    let mut a = ArDroneAddr {
        host,
        at_port: crate::codec::ardrone::AT_PORT,
        navdata_port: crate::codec::ardrone::NAVDATA_PORT,
    };
    for kv in query.split('&').filter(|kv| !kv.is_empty()) {
        let (k, v) = kv.split_once('=').ok_or_else(|| format!("{kv:?}: give key=value"))?;
        let port: u16 = v
            .parse()
            .ok()
            .filter(|p| *p != 0)
            .ok_or_else(|| format!("{k}={v}: a port is 1..65535"))?;
        match k {
            "at" => a.at_port = port,
            "navdata" => a.navdata_port = port,
            _ => return Err(format!("{k:?}: the keys are at and navdata")),
        }
    }
    Ok(a)
}

impl std::fmt::Display for LinkUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkUrl::UdpIn(a) => write!(f, "udpin:{a}"),
            LinkUrl::UdpOut(a) => write!(f, "udpout:{a}"),
            LinkUrl::TcpIn(a) => write!(f, "tcpin:{a}"),
            LinkUrl::TcpOut(a) => write!(f, "tcpout:{a}"),
            LinkUrl::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
        }
    }
}

impl std::str::FromStr for LinkUrl {
    type Err = LinkError;
    fn from_str(s: &str) -> Result<LinkUrl, LinkError> {
        LinkUrl::parse(s)
    }
}

fn url_err(url: &str, reason: impl Into<String>) -> LinkError {
    LinkError::Url {
        url: url.to_string(),
        reason: reason.into(),
    }
}

/// `HOST:PORT` to an address; an empty host means every interface when
/// listening and is refused when connecting.
fn host_port(url: &str, rest: &str, listen: bool) -> Result<SocketAddr, LinkError> {
    let (host, port) = rest.rsplit_once(':').ok_or_else(|| url_err(url, "expected HOST:PORT"))?;
    let port: u16 = port
        .parse()
        .map_err(|_| url_err(url, format!("port {port:?} is not a number in 1..65535")))?;
    // Listening on port 0 lets the OS choose (tests, the demo); sending or
    // connecting to port 0 fails on every attempt.
    if port == 0 && !listen {
        return Err(url_err(url, "port 0 cannot be sent or connected to: give 1..65535"));
    }
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let host = match host {
        "" if listen => "0.0.0.0",
        "" => return Err(url_err(url, "a host is needed to connect or send")),
        h => h,
    };
    let addrs: Vec<SocketAddr> = (host, port)
        .to_socket_addrs()
        .map_err(|e| url_err(url, format!("cannot resolve {host:?}: {e}")))?
        .collect();
    // A name with both families (`localhost`) means its IPv4 address:
    // autopilots, SITLs and ground stations listen on IPv4.
    addrs
        .iter()
        .find(|a| a.is_ipv4())
        .or(addrs.first())
        .copied()
        .ok_or_else(|| url_err(url, format!("{host:?} resolves to no address")))
}

impl LinkUrl {
    /// A loopback UDP listener on a port the OS chooses: the demo's and the
    /// bench's SITL link, and the stand-in `client.url` of an AR.Drone
    /// flown without a pose stream (which opens no socket for it).
    pub const LOOPBACK_ANY: LinkUrl = LinkUrl::UdpIn(SocketAddr::new(IpAddr::V4(std::net::Ipv4Addr::LOCALHOST), 0));

    /// Parse a connection URL (see the module documentation for the forms).
    pub fn parse(url: &str) -> Result<LinkUrl, LinkError> {
        let url = url.trim();
        let (scheme, rest) = url
            .split_once(':')
            .ok_or_else(|| url_err(url, "expected SCHEME:ADDRESS (udpin:, udpout:, tcpin:, tcpout:, serial:)"))?;
        let rest = rest.strip_prefix("//").unwrap_or(rest);
        match scheme {
            // pymavlink's, MAVProxy's and MAVSDK's `udp:` / `udp://` listen, like `udpin`.
            "udpin" | "udp" => Ok(LinkUrl::UdpIn(host_port(url, rest, true)?)),
            "udpout" => Ok(LinkUrl::UdpOut(host_port(url, rest, false)?)),
            "tcpin" => Ok(LinkUrl::TcpIn(host_port(url, rest, true)?)),
            // MAVSDK's `tcp://` connects, like `tcpout`.
            "tcpout" | "tcp" => Ok(LinkUrl::TcpOut(host_port(url, rest, false)?)),
            "serial" => {
                let (path, baud) = match rest.rsplit_once(':') {
                    Some((p, b)) if !b.is_empty() && b.bytes().all(|c| c.is_ascii_digit()) => {
                        let baud: u32 = b.parse().map_err(|_| url_err(url, format!("baud {b:?} is too large")))?;
                        (p, baud)
                    }
                    // A word after the last colon is a baud rate mistyped
                    // ("fast", "57k6"); device names with colons (by-path
                    // links) have '/', '-' or '.' after theirs.
                    Some((_, b)) if !b.is_empty() && !b.contains(['/', '-', '.']) => {
                        return Err(url_err(url, format!("baud {b:?} is not a number: use one of {:?}", BAUD_RATES)))
                    }
                    _ => (rest, DEFAULT_BAUD),
                };
                if path.is_empty() {
                    return Err(url_err(url, "expected serial:DEVICE[:BAUD]"));
                }
                if !BAUD_RATES.contains(&baud) {
                    return Err(url_err(
                        url,
                        format!("baud {baud} is not a standard rate: use one of {:?}", BAUD_RATES),
                    ));
                }
                Ok(LinkUrl::Serial {
                    path: path.to_string(),
                    baud,
                })
            }
            "ardrone" => Err(url_err(
                url,
                "an AR.Drone is a vehicle, not a MAVLink link: give it as connection.url or --connect",
            )),
            other => Err(url_err(
                url,
                format!("unknown scheme {other:?}: use udpin, udpout, tcpin, tcpout or serial"),
            )),
        }
    }
}
