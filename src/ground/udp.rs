//! A ground-station UDP endpoint serving several peers (`udpin`) or one
//! fixed address (`udpout`).

use super::counters::EndpointStats;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;

/// A ground-station UDP endpoint: `udpin` serves every peer admitted
/// ([`UdpEndpoint::admit_peer`]: a frame the router took from it, with
/// signing on one validly signed) within [`PEER_EXPIRY`], at most
/// `max_peers` at once (QGroundControl, MAVProxy and a script); a mere
/// datagram enrols nobody, so a stranger (or a spoofed source) receives
/// nothing. `udpout` sends to one fixed address.
#[derive(Debug)]
pub struct UdpEndpoint {
    socket: Arc<UdpSocket>,
    send: std::net::UdpSocket,
    listen: bool,
    fixed: Option<SocketAddr>,
    peers: Mutex<HashMap<SocketAddr, Instant>>,
    /// Which peer each (system, component) speaks from, so that a frame
    /// addressed to one ground station is not sent to the others.
    peer_of: Mutex<HashMap<(u8, u8), SocketAddr>>,
    max_peers: usize,
    pub stats: EndpointStats,
}

/// How long a `udpin` peer keeps receiving without sending.
pub const PEER_EXPIRY: Duration = Duration::from_secs(10);

impl UdpEndpoint {
    /// Bind `udpin:` at `addr` (serving at most `max_peers`), or a local
    /// socket for `udpout:` to `addr`.
    pub fn open(addr: SocketAddr, listen: bool, max_peers: usize) -> std::io::Result<Arc<UdpEndpoint>> {
        let bind: SocketAddr = if listen {
            addr
        } else if addr.ip().is_loopback() {
            SocketAddr::new(addr.ip(), 0)
        } else {
            "0.0.0.0:0".parse().expect("literal address")
        };
        let std_socket = std::net::UdpSocket::bind(bind)?;
        std_socket.set_nonblocking(true)?;
        let send = std_socket.try_clone()?;
        let socket = Arc::new(UdpSocket::from_std(std_socket)?);
        Ok(Arc::new(UdpEndpoint {
            socket,
            send,
            listen,
            fixed: (!listen).then_some(addr),
            peers: Mutex::new(HashMap::new()),
            peer_of: Mutex::new(HashMap::new()),
            max_peers,
            stats: EndpointStats::default(),
        }))
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }

    /// Receive one datagram (its sender is not served until admitted).
    pub async fn recv(&self, buf: &mut [u8]) -> std::io::Result<(usize, SocketAddr)> {
        self.socket.recv_from(buf).await
    }

    /// Serve `from` (or keep serving it) for [`PEER_EXPIRY`]: the router took
    /// a frame from it. Returns false when the endpoint serves its cap of
    /// live peers already (counted; logged once a minute at most).
    pub fn admit_peer(&self, from: SocketAddr) -> bool {
        if !self.listen {
            return true;
        }
        let now = crate::clock::now();
        let mut peers = self.peers.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(at) = peers.get_mut(&from) {
            *at = now;
            return true;
        }
        peers.retain(|_, at| now.saturating_duration_since(*at) < PEER_EXPIRY);
        if peers.len() >= self.max_peers {
            if self.stats.peers_refused.fetch_add(1, Ordering::Relaxed) == 0 {
                tracing::warn!(%from, max = self.max_peers, "ground-station endpoint full (ground.max_udp_peers); further senders counted, not served");
            }
            return false;
        }
        peers.insert(from, now);
        tracing::info!(%from, "ground station connected");
        self.stats.peers.store(peers.len() as u64, Ordering::Relaxed);
        true
    }

    /// (system, component) was heard from `peer`.
    pub fn learn_peer(&self, system: u8, component: u8, peer: SocketAddr) {
        if self.listen {
            self.peer_of
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .insert((system, component), peer);
        }
    }

    /// Send a frame addressed to (system, component): to the peer it was
    /// heard from when known and live, else to every peer.
    pub fn send_to(&self, frame: &[u8], target: (u8, u8)) {
        if self.listen && target.0 != 0 {
            let peer = {
                let map = self.peer_of.lock().unwrap_or_else(|p| p.into_inner());
                match target.1 {
                    0 => map.iter().find(|((s, _), _)| *s == target.0).map(|(_, a)| *a),
                    c => map.get(&(target.0, c)).copied(),
                }
            };
            let live = peer.filter(|p| {
                // Admitted and not quiet.
                self.peers
                    .lock()
                    .unwrap_or_else(|x| x.into_inner())
                    .get(p)
                    .is_some_and(|at| crate::clock::since(*at) < PEER_EXPIRY)
            });
            if let Some(p) = live {
                match self.send.send_to(frame, p) {
                    Ok(_) => self.stats.tx_frames.fetch_add(1, Ordering::Relaxed),
                    Err(_) => self.stats.tx_errors.fetch_add(1, Ordering::Relaxed),
                };
                return;
            }
        }
        self.send(frame);
    }

    /// Send a frame to every live peer (never waits; errors are counted).
    pub fn send(&self, frame: &[u8]) {
        let targets: Vec<SocketAddr> = match self.fixed {
            Some(a) => vec![a],
            None => {
                let mut peers = self.peers.lock().unwrap_or_else(|p| p.into_inner());
                let now = crate::clock::now();
                let before = peers.len();
                peers.retain(|_, at| now.saturating_duration_since(*at) < PEER_EXPIRY);
                if peers.len() != before {
                    tracing::info!("ground station gone quiet; no longer sent to");
                    self.stats.peers.store(peers.len() as u64, Ordering::Relaxed);
                }
                peers.keys().copied().collect()
            }
        };
        for to in targets {
            match self.send.send_to(frame, to) {
                Ok(_) => {
                    self.stats.tx_frames.fetch_add(1, Ordering::Relaxed);
                }
                Err(_) => {
                    // A peer that went away (ICMP unreachable) or a full buffer: counted, not fatal.
                    self.stats.tx_errors.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(start_paused = true)]
    async fn quiet_peers_expire_on_the_runtime_clock() {
        // On a paused runtime (the simulated clock of `quadapt bench`) a peer
        // goes quiet after PEER_EXPIRY of simulated time, not of wall time.
        let ep = UdpEndpoint::open("127.0.0.1:0".parse().unwrap(), true, 16).unwrap();
        let addr = ep.local_addr().unwrap();
        let peer = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        peer.send_to(b"hi", addr).unwrap();
        let mut buf = [0u8; 16];
        let (_, from) = ep.recv(&mut buf).await.unwrap();
        assert!(ep.admit_peer(from));
        ep.learn_peer(255, 190, peer.local_addr().unwrap());
        tokio::time::advance(PEER_EXPIRY - Duration::from_secs(1)).await;
        ep.send_to(b"still", (255, 190));
        assert_eq!(ep.stats.tx_frames.load(Ordering::Relaxed), 1);
        tokio::time::advance(Duration::from_secs(2)).await;
        ep.send_to(b"gone", (255, 190));
        ep.send(b"gone");
        assert_eq!(
            ep.stats.tx_frames.load(Ordering::Relaxed),
            1,
            "sent to a peer quiet for longer than PEER_EXPIRY"
        );
        assert_eq!(ep.stats.peers.load(Ordering::Relaxed), 0);
    }

    #[tokio::test]
    async fn udpin_serves_every_peer_that_spoke() {
        let ep = UdpEndpoint::open("127.0.0.1:0".parse().unwrap(), true, 16).unwrap();
        let addr = ep.local_addr().unwrap();
        let a = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let b = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        for s in [&a, &b] {
            s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
            s.send_to(b"hi", addr).unwrap();
        }
        let mut buf = [0u8; 16];
        for _ in 0..2 {
            let (_, from) = ep.recv(&mut buf).await.unwrap();
            ep.admit_peer(from);
        }
        ep.send(b"frame");
        for s in [&a, &b] {
            let (n, from) = s.recv_from(&mut buf).unwrap();
            assert_eq!((&buf[..n], from), (&b"frame"[..], addr));
        }
        assert_eq!(ep.stats.tx_frames.load(Ordering::Relaxed), 2);
        // A frame addressed to the system heard from `b` goes to `b` alone.
        ep.learn_peer(42, 190, b.local_addr().unwrap());
        ep.send_to(b"only-b", (42, 190));
        let (n, _) = b.recv_from(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"only-b");
        a.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
        assert!(a.recv_from(&mut buf).is_err(), "a got b's frame");
    }

    #[tokio::test]
    async fn a_sender_not_admitted_receives_nothing_and_the_peers_are_capped() {
        let ep = UdpEndpoint::open("127.0.0.1:0".parse().unwrap(), true, 2).unwrap();
        let addr = ep.local_addr().unwrap();
        let socks: Vec<_> = (0..3).map(|_| std::net::UdpSocket::bind("127.0.0.1:0").unwrap()).collect();
        let mut buf = [0u8; 16];
        let mut from = Vec::new();
        for s in &socks {
            s.send_to(b"stranger", addr).unwrap();
            from.push(ep.recv(&mut buf).await.unwrap().1);
        }
        // Datagrams alone enrol nobody.
        ep.send(b"telemetry");
        assert_eq!(ep.stats.tx_frames.load(Ordering::Relaxed), 0, "sent to senders not admitted");
        assert!(ep.admit_peer(from[0]) && ep.admit_peer(from[1]));
        assert!(!ep.admit_peer(from[2]), "a third peer beyond max_peers 2");
        assert!(ep.admit_peer(from[0]), "an admitted peer stays admitted");
        assert_eq!(ep.stats.peers_refused.load(Ordering::Relaxed), 1);
        ep.send(b"telemetry");
        assert_eq!(ep.stats.tx_frames.load(Ordering::Relaxed), 2);
    }
}
