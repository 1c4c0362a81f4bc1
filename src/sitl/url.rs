//! UDP endpoint addresses of the SITL in MAVLink tooling's spelling, read
//! by the link's parser ([`LinkUrl`]) and narrowed to the two forms a
//! vehicle endpoint takes.
//!
//! `udpout:HOST:PORT` (and `udpout://`): send to that peer;
//! `udpin:HOST:PORT`, `udp:HOST:PORT` (and the `//` forms): bind there and
//! answer whoever speaks first. `udp:` means what it means to the link
//! (and to pymavlink, MAVProxy and MAVSDK): listen.

use crate::link::{LinkError, LinkUrl};
use std::net::SocketAddr;

/// Where one MAVLink endpoint of the vehicle binds and whom it talks to:
/// [`LinkUrl::UdpOut`] or [`LinkUrl::UdpIn`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SitlUdpAddr {
    /// Send to this peer (from a local port chosen elsewhere).
    Out(SocketAddr),
    /// Bind here; reply to the latest sender.
    In(SocketAddr),
}

impl From<SitlUdpAddr> for LinkUrl {
    fn from(e: SitlUdpAddr) -> LinkUrl {
        match e {
            SitlUdpAddr::Out(a) => LinkUrl::UdpOut(a),
            SitlUdpAddr::In(a) => LinkUrl::UdpIn(a),
        }
    }
}

/// Why an endpoint address is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UrlError {
    #[error("{0:?}: expected udpout:HOST:PORT (send there) or udpin:HOST:PORT (listen there; udp: is the same)")]
    Scheme(String),
    /// The link's parser refused the address (its reason: a port out of
    /// range, a host that does not resolve, ...).
    #[error("{url:?}: {reason}")]
    Address { url: String, reason: String },
}

/// Parse `udpout:`, `udpin:`, `udp:` (listen) with or without `//`.
pub fn parse_udp_url(url: &str) -> Result<SitlUdpAddr, UrlError> {
    let url = url.trim();
    let scheme_err = || UrlError::Scheme(url.to_string());
    let (scheme, _) = url.split_once(':').ok_or_else(scheme_err)?;
    if !matches!(scheme, "udpout" | "udpin" | "udp") {
        return Err(scheme_err());
    }
    match LinkUrl::parse(url) {
        Ok(LinkUrl::UdpOut(a)) => Ok(SitlUdpAddr::Out(a)),
        Ok(LinkUrl::UdpIn(a)) => Ok(SitlUdpAddr::In(a)),
        Ok(_) => Err(scheme_err()),
        Err(LinkError::Url { reason, .. }) => Err(UrlError::Address {
            url: url.to_string(),
            reason,
        }),
        Err(e) => Err(UrlError::Address {
            url: url.to_string(),
            reason: e.to_string(),
        }),
    }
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
    fn endpoints_are_the_links_udp_urls() {
        for u in [
            "udpout:127.0.0.1:14540",
            "udpin:0.0.0.0:14580",
            "udp:127.0.0.1:14540",
            "udp://:14580",
        ] {
            let e = parse_udp_url(u).unwrap();
            assert_eq!(LinkUrl::from(e), LinkUrl::parse(u).unwrap(), "{u}");
        }
    }

    #[test]
    fn accepts_the_tooling_forms() {
        let out: SocketAddr = "127.0.0.1:14540".parse().unwrap();
        for u in ["udpout:127.0.0.1:14540", "udpout://127.0.0.1:14540"] {
            assert_eq!(parse_udp_url(u), Ok(SitlUdpAddr::Out(out)), "{u}");
        }
        // `udp:` listens, as it does for the link and for MAVLink tooling.
        for u in ["udpin:127.0.0.1:14540", "udp:127.0.0.1:14540", "udp://127.0.0.1:14540"] {
            assert_eq!(parse_udp_url(u), Ok(SitlUdpAddr::In(out)), "{u}");
        }
        assert_eq!(
            parse_udp_url("udpin:0.0.0.0:14580"),
            Ok(SitlUdpAddr::In("0.0.0.0:14580".parse().unwrap()))
        );
        assert_eq!(
            parse_udp_url("udpin://:14580"),
            Ok(SitlUdpAddr::In("0.0.0.0:14580".parse().unwrap()))
        );
        assert_eq!(
            parse_udp_url("udpout:localhost:9"),
            Ok(SitlUdpAddr::Out("127.0.0.1:9".parse().unwrap()))
        );
    }

    #[test]
    fn refuses_other_schemes_and_bad_addresses() {
        assert!(matches!(parse_udp_url("tcpout:127.0.0.1:5760"), Err(UrlError::Scheme(_))));
        assert!(matches!(parse_udp_url("127.0.0.1"), Err(UrlError::Scheme(_))));
        let reason = |u: &str| match parse_udp_url(u) {
            Err(UrlError::Address { reason, .. }) => reason,
            other => panic!("{u}: {other:?}"),
        };
        assert_eq!(reason("udpout:127.0.0.1"), "expected HOST:PORT");
        assert!(reason("udpout:127.0.0.1:99999").contains("not a number in 1..65535"));
        // Listening on port 0 lets the OS choose; nothing can be sent to it.
        assert!(reason("udpout:127.0.0.1:0").contains("port 0"));
        assert_eq!(
            parse_udp_url("udpin:127.0.0.1:0"),
            Ok(SitlUdpAddr::In("127.0.0.1:0".parse().unwrap()))
        );
        let e = parse_udp_url("udpout:127.0.0.1:99999").unwrap_err().to_string();
        assert!(e.starts_with("\"udpout:127.0.0.1:99999\": port"), "{e}");
    }

    #[test]
    fn instances_offset_like_px4() {
        assert_eq!(px4_ports(0), (14580, 14540, 18570, 14550));
        assert_eq!(px4_ports(2), (14582, 14542, 18572, 14550));
    }
}
