//! UDP: one socket, frames framed per datagram.

use super::*;

pub(super) async fn udp_receive(
    socket: Arc<UdpSocket>,
    peer: Arc<RwLock<Option<SocketAddr>>>,
    listen: bool,
    mut handler: FrameHandler,
    stats: Arc<LinkStats>,
) {
    let mut buf = vec![0u8; 65_536];
    let mut decoder = FrameDecoder::new();
    let mut tally = DecodeTally::default();
    let mut frames = Vec::new();
    let mut foreign_reported = false;
    loop {
        match socket.recv_from(&mut buf).await {
            Ok((n, from)) => {
                let at = crate::clock::now();
                stats.rx_bytes.fetch_add(n as u64, Ordering::Relaxed);
                decode_datagram(&mut decoder, &buf[..n], &mut frames);
                tally.update(&decoder, &stats);
                let mut urgent = false;
                let mut from_peer = false;
                let garbage = frames.is_empty();
                for f in frames.drain(..) {
                    stats.rx_frames.fetch_add(1, Ordering::Relaxed);
                    let h = handler(f, at);
                    urgent |= h.urgent;
                    from_peer |= h.from_peer;
                }
                if listen {
                    // udpin: reply to the autopilot, wherever it sends from;
                    // never to whoever else writes to the port.
                    let known = *peer.read().unwrap_or_else(|p| p.into_inner());
                    if from_peer && known != Some(from) {
                        if known.is_some() {
                            tracing::info!(%from, "UDP peer changed");
                        }
                        *peer.write().unwrap_or_else(|p| p.into_inner()) = Some(from);
                    } else if !from_peer && known != Some(from) {
                        stats.rx_foreign.fetch_add(1, Ordering::Relaxed);
                        // Before the autopilot is heard its own first frames
                        // look foreign too: warn about garbage at once, about
                        // other MAVLink senders once the autopilot is known.
                        if (garbage || known.is_some()) && !foreign_reported {
                            foreign_reported = true;
                            tracing::warn!(%from, "datagram not from the autopilot ignored (reported once; counted as rx_foreign)");
                        }
                    }
                }
                if urgent {
                    tokio::task::yield_now().await;
                }
            }
            Err(e) => {
                // Not fatal (e.g. ICMP port unreachable reported on Windows,
                // or a transient ENOBUFS); reported, counted, and retried.
                stats.rx_errors.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(error = %e, "UDP receive failed");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    }
}
