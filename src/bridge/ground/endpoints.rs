//! The ground-station endpoints (UDP datagrams or TCP streams) and the
//! loops that read their frames into the router.

use super::station::Inner;
use crate::codec::mavlink::{decode_datagram, FrameDecoder};
use crate::link::router::{AnyFrame, EndpointStats, UdpEndpoint};
use crate::link::router_tcp::{TcpEndpoint, TcpFrame};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::mpsc;

/// A ground-station endpoint: UDP datagrams or TCP streams.
pub(super) enum Endpoint {
    Udp(Arc<UdpEndpoint>),
    Tcp(TcpEndpoint),
}

impl Endpoint {
    pub(super) fn send(&self, raw: &[u8]) {
        match self {
            Endpoint::Udp(e) => e.send(raw),
            Endpoint::Tcp(e) => e.send(raw),
        }
    }

    pub(super) fn send_to(&self, raw: &[u8], target: (u8, u8)) {
        match self {
            Endpoint::Udp(e) => e.send_to(raw, target),
            Endpoint::Tcp(e) => e.send_to(raw, target),
        }
    }

    pub(super) fn local_addr(&self) -> Option<std::net::SocketAddr> {
        match self {
            Endpoint::Udp(e) => e.local_addr(),
            Endpoint::Tcp(e) => e.local_addr(),
        }
    }

    pub(super) fn stats(&self) -> &EndpointStats {
        match self {
            Endpoint::Udp(e) => &e.stats,
            Endpoint::Tcp(e) => e.stats(),
        }
    }
}

pub(super) async fn receive_loop(inner: Arc<Inner>, k: usize, ep: Arc<UdpEndpoint>) {
    let mut buf = vec![0u8; 65_536];
    let mut decoder = FrameDecoder::new();
    // Every frame is routed, whether our dialect knows its id or not.
    decoder.keep_unknown(true);
    let mut frames = Vec::new();
    let mut unknown = Vec::new();
    loop {
        match ep.recv(&mut buf).await {
            Ok((n, from)) => {
                decode_datagram(&mut decoder, &buf[..n], &mut frames);
                decoder.take_unknown_frames(&mut unknown);
                let all = frames
                    .drain(..)
                    .map(AnyFrame::Known)
                    .chain(unknown.drain(..).map(AnyFrame::Unknown));
                for f in all {
                    ep.stats.rx_frames.fetch_add(1, Ordering::Relaxed);
                    let (decision, trusted) = inner.decide(k, &f);
                    // Served from now on only when the router took the frame
                    // (with signing on: validly signed), and only while the
                    // endpoint has room; a mere datagram enrols nobody.
                    if trusted && ep.admit_peer(from) {
                        let (s, c) = f.source();
                        ep.learn_peer(s, c, from);
                    }
                    inner.route_from_gcs(k, f, decision, trusted);
                }
            }
            Err(e) => {
                // ICMP port unreachable from a peer that left, a transient ENOBUFS: retried.
                tracing::debug!(error = %e, "ground-station endpoint receive failed");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    }
}

/// Frames from the clients of TCP endpoint `k` (read by its own tasks).
pub(super) async fn tcp_receive_loop(inner: Arc<Inner>, k: usize, mut frames: mpsc::Receiver<TcpFrame>) {
    while let Some(TcpFrame { frame, client }) = frames.recv().await {
        let (decision, trusted) = inner.decide(k, &frame);
        if trusted {
            if let Endpoint::Tcp(ep) = &inner.endpoints[k].0 {
                let (s, c) = frame.source();
                ep.admit_client(client);
                ep.learn_peer(s, c, client);
            }
        }
        inner.route_from_gcs(k, frame, decision, trusted);
    }
}
