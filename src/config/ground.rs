//! `[[gcs]]` and `[ground]` of a bridge config: the ground-station endpoints
//! the bridge routes to, who may command it, its telemetry rate and MAVLink 2
//! signing. Validated into [`GroundConfig`].

use crate::config::{ensure, ensure_in, ensure_mav_id, Invalid};
use crate::link::LinkUrl;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// One `[[gcs]]` endpoint as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GcsEndpointFile {
    /// `udpin:HOST:PORT` (serves every ground station that sends to it),
    /// `udpout:HOST:PORT`, `tcpin:HOST:PORT` (serves every client that
    /// connects) or `tcpout:HOST:PORT` / `tcp:HOST:PORT` (connects to one).
    pub url: String,
    /// Only these message ids go out to this endpoint (default: all).
    #[serde(default)]
    pub allow_out: Vec<u32>,
    /// These message ids never go out to this endpoint (default: none).
    #[serde(default)]
    pub block_out: Vec<u32>,
}

/// `[ground]` as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundFile {
    /// System ids that may command the autopilot through the bridge and the
    /// bridge itself (default 245..=255: MAVSDK 245, QGroundControl,
    /// MAVProxy and pymavlink 255, and the ids between, the ground-station
    /// range). Any other id may send only what a read-only observer needs
    /// (`ground::OBSERVER_MESSAGES`).
    #[serde(default = "default_allowed")]
    pub allowed_system_ids: Vec<u8>,
    /// NAMED_VALUE_FLOAT err, xi1..xi8 and DEBUG_VECT rate, Hz (default 5; 0 = off).
    #[serde(default = "default_telemetry_hz")]
    pub telemetry_hz: f64,
    /// MAVLink 2 signing secret (32 bytes, or 64 hex digits) for ground-station
    /// links; the file must not be readable by group or others. Absent: no signing.
    #[serde(default)]
    pub signing_key_file: Option<PathBuf>,
    /// Link id our own signed frames carry (default 1).
    #[serde(default = "default_link_id")]
    pub signing_link_id: u8,
    /// With a signing key: route unsigned frames from ground stations to the
    /// autopilot and the other ground stations anyway (default false:
    /// dropped before routing). Badly signed and replayed frames are dropped
    /// regardless; the bridge's own commands still need a valid signature.
    /// Warned about at start.
    #[serde(default)]
    pub allow_unsigned: bool,
    /// Where `mission start NAME|INDEX` finds missions (default config/missions; the
    /// shipped ones are always offered).
    #[serde(default)]
    pub missions_dir: Option<PathBuf>,
    /// Ground stations one `udpin` endpoint serves at once (default 16);
    /// further senders are not served (counted) until one goes quiet.
    #[serde(default = "default_max_peers")]
    pub max_udp_peers: usize,
    /// Clients one `tcpin` endpoint serves at once (default 16); further
    /// connections are closed at once (counted).
    #[serde(default = "default_max_peers")]
    pub max_tcp_clients: usize,
    /// Frames read from a TCP endpoint's clients waiting for the router
    /// (default 256); when full, the clients are not read (TCP backpressure).
    #[serde(default = "default_tcp_rx_queue")]
    pub tcp_rx_queue: usize,
    /// The autopilot's frames waiting to go out to the ground stations
    /// (default 1024; the fan-out runs off the autopilot link's reader);
    /// when full, further ones are dropped and counted, never waited for.
    #[serde(default = "default_fanout_queue")]
    pub fanout_queue: usize,
}

impl Default for GroundFile {
    fn default() -> Self {
        GroundFile {
            allowed_system_ids: default_allowed(),
            telemetry_hz: default_telemetry_hz(),
            signing_key_file: None,
            signing_link_id: default_link_id(),
            allow_unsigned: false,
            missions_dir: None,
            max_udp_peers: default_max_peers(),
            max_tcp_clients: default_max_peers(),
            tcp_rx_queue: default_tcp_rx_queue(),
            fanout_queue: default_fanout_queue(),
        }
    }
}

fn default_max_peers() -> usize {
    16
}
fn default_tcp_rx_queue() -> usize {
    256
}
fn default_fanout_queue() -> usize {
    1024
}

/// The ground-station and SDK system ids (MAVSDK 245 ... QGroundControl 255).
pub const DEFAULT_ALLOWED_SYSTEM_IDS: std::ops::RangeInclusive<u8> = 245..=255;

fn default_allowed() -> Vec<u8> {
    DEFAULT_ALLOWED_SYSTEM_IDS.collect()
}
fn default_telemetry_hz() -> f64 {
    5.0
}
fn default_link_id() -> u8 {
    1
}

/// A validated endpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct GcsEndpoint {
    pub url: LinkUrl,
    pub allow_out: Vec<u32>,
    pub block_out: Vec<u32>,
}

impl GcsEndpoint {
    /// Whether a frame of message `id` may go out to this endpoint.
    pub fn passes(&self, id: u32) -> bool {
        (self.allow_out.is_empty() || self.allow_out.contains(&id)) && !self.block_out.contains(&id)
    }
}

/// The validated ground-station side of the bridge.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundConfig {
    pub endpoints: Vec<GcsEndpoint>,
    pub allowed_system_ids: Vec<u8>,
    pub telemetry_hz: f64,
    pub signing_key_file: Option<PathBuf>,
    pub signing_link_id: u8,
    pub allow_unsigned: bool,
    pub missions_dir: Option<PathBuf>,
    pub max_udp_peers: usize,
    pub max_tcp_clients: usize,
    pub tcp_rx_queue: usize,
    pub fanout_queue: usize,
}

impl Default for GroundConfig {
    fn default() -> Self {
        GroundConfig::from_file(&[], &GroundFile::default()).expect("the defaults are valid")
    }
}

impl GroundConfig {
    pub fn from_file(gcs: &[GcsEndpointFile], ground: &GroundFile) -> Result<GroundConfig, Invalid> {
        let mut endpoints = Vec::new();
        for (i, g) in gcs.iter().enumerate() {
            let key = format!("gcs[{i}].url");
            let url = LinkUrl::parse(&g.url).map_err(|e| Invalid::new(&key, &g.url, &e.to_string()))?;
            ensure(
                !matches!(url, LinkUrl::Serial { .. }),
                &key,
                &g.url,
                "ground-station endpoints are udpin:, udpout:, tcpin: or tcpout: (tcp:) HOST:PORT",
            )?;
            ensure(
                !endpoints.iter().any(|e: &GcsEndpoint| e.url == url),
                &key,
                &g.url,
                "listed twice: frames would go out twice",
            )?;
            endpoints.push(GcsEndpoint {
                url,
                allow_out: g.allow_out.clone(),
                block_out: g.block_out.clone(),
            });
        }
        for id in &ground.allowed_system_ids {
            ensure_mav_id("ground.allowed_system_ids", *id)?;
        }
        ensure(
            !ground.allow_unsigned || ground.signing_key_file.is_some(),
            "ground.allow_unsigned",
            true,
            "only means something with ground.signing_key_file (without a key nothing is checked); remove it or set a key",
        )?;
        for (key, v, lo, hi) in [
            ("ground.max_udp_peers", ground.max_udp_peers, 1, 1024),
            ("ground.max_tcp_clients", ground.max_tcp_clients, 1, 1024),
            ("ground.tcp_rx_queue", ground.tcp_rx_queue, 16, 65_536),
            ("ground.fanout_queue", ground.fanout_queue, 16, 65_536),
        ] {
            ensure((lo..=hi).contains(&v), key, v, &format!("from {lo} to {hi}"))?;
        }
        if ground.telemetry_hz != 0.0 {
            ensure_in("ground.telemetry_hz", ground.telemetry_hz, 0.1, 50.0, " Hz")?;
        }
        Ok(GroundConfig {
            endpoints,
            allowed_system_ids: ground.allowed_system_ids.clone(),
            telemetry_hz: ground.telemetry_hz,
            signing_key_file: ground.signing_key_file.clone(),
            signing_link_id: ground.signing_link_id,
            allow_unsigned: ground.allow_unsigned,
            missions_dir: ground.missions_dir.clone(),
            max_udp_peers: ground.max_udp_peers,
            max_tcp_clients: ground.max_tcp_clients,
            tcp_rx_queue: ground.tcp_rx_queue,
            fanout_queue: ground.fanout_queue,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_and_ids_are_checked() {
        let ok = GroundConfig::from_file(
            &[GcsEndpointFile {
                url: "udpin:127.0.0.1:14550".into(),
                allow_out: vec![],
                block_out: vec![30],
            }],
            &GroundFile::default(),
        )
        .unwrap();
        assert!(ok.endpoints[0].passes(0) && !ok.endpoints[0].passes(30));
        for url in ["tcpin:127.0.0.1:5760", "tcp:127.0.0.1:5760"] {
            let tcp = GroundConfig::from_file(
                &[GcsEndpointFile {
                    url: url.into(),
                    allow_out: vec![],
                    block_out: vec![],
                }],
                &GroundFile::default(),
            );
            assert!(tcp.is_ok(), "{url}: {tcp:?}");
        }
        for (url, why) in [("serial:/dev/ttyUSB0:57600", "tcpin"), ("bogus", "SCHEME")] {
            let e = GroundConfig::from_file(
                &[GcsEndpointFile {
                    url: url.into(),
                    allow_out: vec![],
                    block_out: vec![],
                }],
                &GroundFile::default(),
            )
            .unwrap_err();
            assert!(e.key == "gcs[0].url" && e.reason.contains(why), "{e:?}");
        }
        let e = GroundConfig::from_file(
            &[],
            &GroundFile {
                allowed_system_ids: vec![0],
                ..GroundFile::default()
            },
        )
        .unwrap_err();
        assert_eq!(e.key, "ground.allowed_system_ids");
        // allow_unsigned: off by default, and only with a key.
        assert!(!GroundConfig::default().allow_unsigned);
        let e = GroundConfig::from_file(
            &[],
            &GroundFile {
                allow_unsigned: true,
                ..GroundFile::default()
            },
        )
        .unwrap_err();
        assert!(e.key == "ground.allow_unsigned" && e.reason.contains("signing_key_file"), "{e:?}");
        let ok = GroundConfig::from_file(
            &[],
            &GroundFile {
                allow_unsigned: true,
                signing_key_file: Some("/etc/quadapt/signing.key".into()),
                ..GroundFile::default()
            },
        )
        .unwrap();
        assert!(ok.allow_unsigned);
    }

    #[test]
    fn caps_and_queues_have_defaults_and_bounds() {
        let d = GroundConfig::default();
        assert_eq!(
            (d.max_udp_peers, d.max_tcp_clients, d.tcp_rx_queue, d.fanout_queue),
            (16, 16, 256, 1024)
        );
        assert_eq!(d.allowed_system_ids, (245..=255).collect::<Vec<u8>>());
        let e = GroundConfig::from_file(
            &[],
            &GroundFile {
                max_udp_peers: 0,
                ..GroundFile::default()
            },
        )
        .unwrap_err();
        assert_eq!(e.key, "ground.max_udp_peers");
        let parsed: GroundFile = toml::from_str("max_tcp_clients = 2\nfanout_queue = 64\n").unwrap();
        assert_eq!((parsed.max_tcp_clients, parsed.fanout_queue, parsed.max_udp_peers), (2, 64, 16));
    }
}
