//! UDP: one socket, frames framed per datagram.
//!
//! Two receive loops share the per-datagram work ([`UdpReceive`]):
//! - [`udp_receive_thread`], the hot path on a real clock: a thread of its
//!   own blocks on the socket (poll(2), then a non-blocking read), so a
//!   datagram wakes exactly that thread and the handler (for MAVLink, the
//!   client's receiver and, through its state hook, the control step and
//!   the setpoint's `send_to`) runs right there, with no task wake-up and no
//!   channel between the kernel and the answer;
//! - [`udp_receive`], a tokio task, on a simulated clock
//!   ([`crate::clock::simulated`]): time there moves only when every task
//!   waits, which a thread reading in wall time would break.

use super::*;

/// The work of one datagram, whichever loop read it.
struct UdpReceive {
    peer: Arc<RwLock<Option<SocketAddr>>>,
    listen: bool,
    handler: FrameHandler,
    stats: Arc<LinkStats>,
    decoder: FrameDecoder,
    tally: DecodeTally,
    frames: Vec<Frame>,
    unknown: Vec<RawFrame>,
    foreign_reported: bool,
}

impl UdpReceive {
    fn new(peer: Arc<RwLock<Option<SocketAddr>>>, listen: bool, handler: FrameHandler, stats: Arc<LinkStats>) -> UdpReceive {
        UdpReceive {
            peer,
            listen,
            handler,
            stats,
            decoder: {
                let mut d = FrameDecoder::new();
                d.keep_unknown(true);
                d
            },
            tally: DecodeTally::default(),
            frames: Vec::new(),
            unknown: Vec::new(),
            foreign_reported: false,
        }
    }

    /// Frame and hand on one datagram read at `at`; returns whether a frame was urgent.
    fn datagram(&mut self, bytes: &[u8], from: SocketAddr, at: Instant) -> bool {
        let stats = &self.stats;
        stats.rx_bytes.fetch_add(bytes.len() as u64, Ordering::Relaxed);
        decode_datagram(&mut self.decoder, bytes, &mut self.frames);
        self.tally.update(&self.decoder, stats);
        let mut urgent = false;
        let mut from_peer = false;
        let garbage = self.frames.is_empty();
        for f in self.frames.drain(..) {
            stats.rx_frames.fetch_add(1, Ordering::Relaxed);
            let h = (self.handler)(f, at);
            urgent |= h.urgent;
            from_peer |= h.from_peer;
        }
        // Unknown ids are forwarded only from the autopilot's address.
        let peer_now = *self.peer.read().unwrap_or_else(|p| p.into_inner());
        let from_autopilot = from_peer || peer_now == Some(from);
        stats.forward_unknown(&mut self.decoder, &mut self.unknown, from_autopilot);
        if self.listen {
            // udpin: reply to the autopilot, wherever it sends from;
            // never to whoever else writes to the port.
            let known = *self.peer.read().unwrap_or_else(|p| p.into_inner());
            if from_peer && known != Some(from) {
                if known.is_some() {
                    tracing::info!(%from, "UDP peer changed");
                }
                *self.peer.write().unwrap_or_else(|p| p.into_inner()) = Some(from);
            } else if !from_peer && known != Some(from) {
                stats.rx_foreign.fetch_add(1, Ordering::Relaxed);
                // Before the autopilot is heard its own first frames
                // look foreign too: warn about garbage at once, about
                // other MAVLink senders once the autopilot is known.
                if (garbage || known.is_some()) && !self.foreign_reported {
                    self.foreign_reported = true;
                    tracing::warn!(%from, "datagram not from the autopilot ignored (reported once; counted as rx_foreign)");
                }
            }
        }
        urgent
    }

    fn receive_failed(&self, e: &std::io::Error) {
        // Not fatal (e.g. ICMP port unreachable reported on Windows,
        // or a transient ENOBUFS); reported, counted, and retried.
        self.stats.rx_errors.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(error = %e, "UDP receive failed");
    }
}

pub(super) async fn udp_receive(
    socket: Arc<UdpSocket>,
    peer: Arc<RwLock<Option<SocketAddr>>>,
    listen: bool,
    handler: FrameHandler,
    stats: Arc<LinkStats>,
) {
    let mut buf = vec![0u8; 65_536];
    let mut rx = UdpReceive::new(peer, listen, handler, stats);
    loop {
        match socket.recv_from(&mut buf).await {
            Ok((n, from)) => {
                let at = crate::clock::now();
                if rx.datagram(&buf[..n], from, at) {
                    tokio::task::yield_now().await;
                }
            }
            Err(e) => {
                rx.receive_failed(&e);
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    }
}

/// How often the receive thread looks at the link's stop flag while idle.
const STOP_POLL_MS: i32 = 100;

/// Wait until `socket` is readable or `timeout_ms` passed.
#[cfg(unix)]
fn wait_readable(socket: &std::net::UdpSocket, timeout_ms: i32) {
    use std::os::fd::AsRawFd;
    let mut fds = libc::pollfd {
        fd: socket.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    // SAFETY: one valid pollfd for the duration of the call; the socket
    // outlives it. An error (EINTR) just returns to the read.
    unsafe {
        libc::poll(&mut fds, 1, timeout_ms);
    }
}

#[cfg(not(unix))]
fn wait_readable(_socket: &std::net::UdpSocket, timeout_ms: i32) {
    // No poll(2): a short sleep between reads (a slower, still correct path).
    std::thread::sleep(Duration::from_micros(200).min(Duration::from_millis(timeout_ms as u64)));
}

/// The receive loop on its own thread (see the module comment); ends when
/// `stop` is set (the link dropped), within [`STOP_POLL_MS`].
pub(super) fn udp_receive_thread(
    socket: std::net::UdpSocket,
    peer: Arc<RwLock<Option<SocketAddr>>>,
    listen: bool,
    handler: FrameHandler,
    stats: Arc<LinkStats>,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new().name("udp-rx".into()).spawn(move || {
        let mut buf = vec![0u8; 65_536];
        let mut rx = UdpReceive::new(peer, listen, handler, stats);
        while !stop.load(Ordering::Acquire) {
            // The socket is non-blocking (its sending side must never
            // wait): read first, wait only when there is nothing.
            match socket.recv_from(&mut buf) {
                Ok((n, from)) => {
                    let at = crate::clock::now();
                    rx.datagram(&buf[..n], from, at);
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => wait_readable(&socket, STOP_POLL_MS),
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => {
                    rx.receive_failed(&e);
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
        }
    })
}
