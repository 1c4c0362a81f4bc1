//! Connection URLs as MAVLink tooling and MAVSDK write them.

use super::LinkError;
use std::net::{SocketAddr, ToSocketAddrs};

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
    /// Parse a connection URL (see the module documentation for the forms).
    pub fn parse(url: &str) -> Result<LinkUrl, LinkError> {
        let url = url.trim();
        let (scheme, rest) = url
            .split_once(':')
            .ok_or_else(|| url_err(url, "expected SCHEME:ADDRESS (udpin:, udpout:, tcpin:, tcpout:, serial:)"))?;
        let rest = rest.strip_prefix("//").unwrap_or(rest);
        match scheme {
            // MAVSDK's `udp://` listens, like `udpin`.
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
            other => Err(url_err(
                url,
                format!("unknown scheme {other:?}: use udpin, udpout, tcpin, tcpout or serial"),
            )),
        }
    }
}
