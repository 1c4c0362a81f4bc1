//! The ground-station endpoints of `[[gcs]]`, opened: UDP datagrams or TCP
//! streams, each with its filter, by routing index (endpoint `k` is routing
//! index `k + 1`; 0 is the autopilot, see [`super::router::AUTOPILOT`]).

use super::counters::{EndpointRefusals, EndpointStats};
use super::tcp::{TcpEndpoint, TcpFrame, TcpLimits};
use super::udp::UdpEndpoint;
use super::GcsError;
use crate::config::ground::{GcsEndpoint, GroundConfig};
use crate::link::LinkUrl;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use tokio::sync::mpsc;

/// A ground-station endpoint: UDP datagrams or TCP streams.
pub(super) enum Endpoint {
    Udp(Arc<UdpEndpoint>),
    Tcp(TcpEndpoint),
}

impl Endpoint {
    fn send(&self, raw: &[u8]) {
        match self {
            Endpoint::Udp(e) => e.send(raw),
            Endpoint::Tcp(e) => e.send(raw),
        }
    }

    fn send_to(&self, raw: &[u8], target: (u8, u8)) {
        match self {
            Endpoint::Udp(e) => e.send_to(raw, target),
            Endpoint::Tcp(e) => e.send_to(raw, target),
        }
    }

    fn local_addr(&self) -> Option<SocketAddr> {
        match self {
            Endpoint::Udp(e) => e.local_addr(),
            Endpoint::Tcp(e) => e.local_addr(),
        }
    }

    fn stats(&self) -> &EndpointStats {
        match self {
            Endpoint::Udp(e) => &e.stats,
            Endpoint::Tcp(e) => e.stats(),
        }
    }
}

/// Frames from the clients of one TCP endpoint, read by its own tasks.
pub(super) struct TcpFrames {
    pub(super) endpoint: usize,
    pub(super) frames: mpsc::Receiver<TcpFrame>,
}

/// Every endpoint of `[[gcs]]`, in order, with its configuration.
pub(super) struct Endpoints {
    list: Vec<(Endpoint, GcsEndpoint)>,
}

impl Endpoints {
    /// Open every endpoint `cfg` names (`udpin`, `udpout`, `tcpin`, `tcpout`).
    pub(super) async fn open(cfg: &GroundConfig) -> Result<(Endpoints, Vec<TcpFrames>), GcsError> {
        let mut list = Vec::new();
        let mut tcp_frames = Vec::new();
        for e in &cfg.endpoints {
            let bind_err = |source| GcsError::Bind {
                url: e.url.to_string(),
                source,
            };
            let ep = match &e.url {
                LinkUrl::UdpIn(a) => Endpoint::Udp(UdpEndpoint::open(*a, true, cfg.max_udp_peers).map_err(bind_err)?),
                LinkUrl::UdpOut(a) => Endpoint::Udp(UdpEndpoint::open(*a, false, 1).map_err(bind_err)?),
                LinkUrl::TcpIn(a) | LinkUrl::TcpOut(a) => {
                    let limits = TcpLimits {
                        max_clients: cfg.max_tcp_clients,
                        rx_queue: cfg.tcp_rx_queue,
                        // With signing on, a client is sent to once it has signed.
                        admit_on_connect: cfg.signing_key_file.is_none(),
                    };
                    let (ep, frames) = TcpEndpoint::open(*a, matches!(e.url, LinkUrl::TcpIn(_)), limits)
                        .await
                        .map_err(bind_err)?;
                    tcp_frames.push(TcpFrames {
                        endpoint: list.len(),
                        frames,
                    });
                    Endpoint::Tcp(ep)
                }
                other => {
                    return Err(GcsError::Bind {
                        url: other.to_string(),
                        source: std::io::Error::other("ground-station endpoints are UDP or TCP"),
                    })
                }
            };
            // The bound address, for `udpin:HOST:0` / `tcpin:HOST:0` (the OS chose the port).
            match ep.local_addr() {
                Some(local) => tracing::info!(url = %e.url, %local, "ground-station endpoint open"),
                None => tracing::info!(url = %e.url, "ground-station endpoint open"),
            }
            list.push((ep, e.clone()));
        }
        Ok((Endpoints { list }, tcp_frames))
    }

    /// The routing indices of every endpoint (`1..=len`).
    pub(super) fn indices(&self) -> Vec<usize> {
        (1..=self.list.len()).collect()
    }

    pub(super) fn len(&self) -> usize {
        self.list.len()
    }

    /// Send a frame to the endpoint of routing index `index`, if its filter
    /// passes `msg_id`: to the peer that speaks for `target` when known.
    pub(super) fn send(&self, index: usize, msg_id: u32, raw: &[u8], target: Option<(u8, u8)>) {
        if let Some((ep, cfg)) = self.list.get(index.wrapping_sub(1)) {
            if cfg.passes(msg_id) {
                match target {
                    Some(t) => ep.send_to(raw, t),
                    None => ep.send(raw),
                }
            }
        }
    }

    /// The counters of endpoint `k` (0-based).
    pub(super) fn stats(&self, k: usize) -> Option<&EndpointStats> {
        self.list.get(k).map(|(e, _)| e.stats())
    }

    /// Endpoint `k` as UDP, to serve the peers the router admits.
    pub(super) fn udp(&self, k: usize) -> Option<&Arc<UdpEndpoint>> {
        match self.list.get(k) {
            Some((Endpoint::Udp(e), _)) => Some(e),
            _ => None,
        }
    }

    /// Endpoint `k` as TCP, to serve the clients the router admits.
    pub(super) fn tcp(&self, k: usize) -> Option<&TcpEndpoint> {
        match self.list.get(k) {
            Some((Endpoint::Tcp(e), _)) => Some(e),
            _ => None,
        }
    }

    pub(super) fn local_addrs(&self) -> Vec<Option<SocketAddr>> {
        self.list.iter().map(|(e, _)| e.local_addr()).collect()
    }

    /// Refusals before routing, per endpoint (in `[[gcs]]` order).
    pub(super) fn refusals(&self) -> Vec<EndpointRefusals> {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        self.list
            .iter()
            .map(|(e, cfg)| {
                let st = e.stats();
                EndpointRefusals {
                    url: cfg.url.to_string(),
                    unsigned: g(&st.rx_unsigned),
                    bad_signature: g(&st.rx_bad_signature),
                    replayed: g(&st.rx_replayed),
                    system_id: g(&st.rx_refused_system_id),
                }
            })
            .collect()
    }
}
