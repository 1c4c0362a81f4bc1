//! UDP endpoint addresses of the SITL in MAVLink tooling's spelling.
//!
//! `udpout:HOST:PORT` / `udp:HOST:PORT` (and the `//` forms): send to that
//! peer; `udpin:HOST:PORT`: bind there and answer whoever speaks first. The
//! bridge has its own, more general link module; the SITL keeps this small
//! parser so that it depends on nothing but the codec.

use std::net::{SocketAddr, ToSocketAddrs};

/// Where one MAVLink endpoint of the vehicle binds and whom it talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UdpEndpoint {
    /// Send to this peer (from a local port chosen elsewhere).
    Out(SocketAddr),
    /// Bind here; reply to the latest sender.
    In(SocketAddr),
}

/// Why an endpoint address is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UrlError {
    #[error("{0:?}: expected udpout:HOST:PORT, udp:HOST:PORT or udpin:HOST:PORT")]
    Scheme(String),
    #[error("{0:?}: cannot resolve HOST:PORT")]
    Address(String),
}

/// Parse `udpout:`, `udp:`, `udpin:` with or without `//`.
pub fn parse_udp_url(url: &str) -> Result<UdpEndpoint, UrlError> {
    let (scheme, rest) = url.split_once(':').ok_or_else(|| UrlError::Scheme(url.to_string()))?;
    let rest = rest.strip_prefix("//").unwrap_or(rest);
    let addr = resolve(rest).ok_or_else(|| UrlError::Address(url.to_string()))?;
    match scheme {
        "udpout" | "udp" => Ok(UdpEndpoint::Out(addr)),
        "udpin" => Ok(UdpEndpoint::In(addr)),
        _ => Err(UrlError::Scheme(url.to_string())),
    }
}

fn resolve(host_port: &str) -> Option<SocketAddr> {
    // MAVSDK writes `udpin://:14540` for "every interface".
    let host_port = if let Some(port) = host_port.strip_prefix(':') {
        format!("0.0.0.0:{port}")
    } else {
        host_port.to_string()
    };
    if let Ok(a) = host_port.parse::<SocketAddr>() {
        return Some(a);
    }
    host_port.to_socket_addrs().ok()?.find(|a| a.is_ipv4())
}

/// PX4 SITL's ports for instance `i`: (api bind, api target, gcs bind, gcs target).
pub fn px4_ports(instance: u16) -> (u16, u16, u16, u16) {
    (
        14580 + instance,
        14540 + instance,
        18570 + instance,
        // Every instance reports to the same ground station port.
        14550,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_the_tooling_forms() {
        let out: SocketAddr = "127.0.0.1:14540".parse().unwrap();
        for u in [
            "udpout:127.0.0.1:14540",
            "udp:127.0.0.1:14540",
            "udpout://127.0.0.1:14540",
            "udp://127.0.0.1:14540",
        ] {
            assert_eq!(parse_udp_url(u), Ok(UdpEndpoint::Out(out)), "{u}");
        }
        assert_eq!(
            parse_udp_url("udpin:0.0.0.0:14580"),
            Ok(UdpEndpoint::In("0.0.0.0:14580".parse().unwrap()))
        );
        assert_eq!(
            parse_udp_url("udpin://:14580"),
            Ok(UdpEndpoint::In("0.0.0.0:14580".parse().unwrap()))
        );
        assert_eq!(
            parse_udp_url("udpout:localhost:9"),
            Ok(UdpEndpoint::Out("127.0.0.1:9".parse().unwrap()))
        );
    }

    #[test]
    fn refuses_other_schemes_and_bad_addresses() {
        assert!(matches!(parse_udp_url("tcpout:127.0.0.1:5760"), Err(UrlError::Scheme(_))));
        assert!(matches!(parse_udp_url("127.0.0.1"), Err(UrlError::Scheme(_))));
        assert!(matches!(parse_udp_url("udpout:127.0.0.1"), Err(UrlError::Address(_))));
        assert!(matches!(parse_udp_url("udpout:127.0.0.1:99999"), Err(UrlError::Address(_))));
    }

    #[test]
    fn instances_offset_like_px4() {
        assert_eq!(px4_ports(0), (14580, 14540, 18570, 14550));
        assert_eq!(px4_ports(2), (14582, 14542, 18572, 14550));
    }
}
