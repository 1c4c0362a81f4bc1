//! A TCP ground-station endpoint for the router, as QGroundControl and
//! MAVProxy use them: `tcpin:HOST:PORT` serves every client that connects
//! (each its own byte stream), `tcpout:HOST:PORT` (or `tcp:`) connects to a
//! ground station that listens and reconnects when it goes away.
//!
//! Frames read from any client come out of one bounded channel with the
//! client's number, so that the router can learn which client speaks for
//! which (system, component); when the router falls behind, the clients are
//! not read (TCP's own backpressure), so memory stays bounded whatever they
//! send. Writes never wait: each client has a bounded queue, and a client
//! too slow to drain it loses frames (counted), as mavlink-router does,
//! rather than holding up the autopilot's link. `tcpin` serves at most
//! [`TcpLimits::max_clients`] at once; with `admit_on_connect` false (signing
//! on) a client receives nothing until the router admits it
//! ([`TcpEndpoint::admit_client`]: a validly signed frame).

use super::counters::EndpointStats;
use super::frame::AnyFrame;
use crate::codec::mavlink::FrameDecoder;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;

/// Frames queued to one client before further ones are dropped.
pub const CLIENT_QUEUE: usize = 512;
/// Pause between attempts to reach a `tcpout` ground station.
pub const RECONNECT: Duration = Duration::from_secs(1);

struct Client {
    addr: SocketAddr,
    queue: mpsc::Sender<Arc<[u8]>>,
    /// Sent to (see [`TcpLimits::admit_on_connect`]).
    admitted: bool,
}

/// Caps of one TCP endpoint.
#[derive(Debug, Clone, Copy)]
pub struct TcpLimits {
    /// Clients served at once by `tcpin`; further connections are closed.
    pub max_clients: usize,
    /// Frames read from the clients waiting for the router.
    pub rx_queue: usize,
    /// Whether a client is sent to from its connection on (signing off, or
    /// `tcpout`: the ground station the operator named), or only once admitted.
    pub admit_on_connect: bool,
}

impl Default for TcpLimits {
    fn default() -> Self {
        TcpLimits {
            max_clients: 16,
            rx_queue: 256,
            admit_on_connect: true,
        }
    }
}

#[derive(Default)]
struct Shared {
    clients: Mutex<HashMap<u64, Client>>,
    /// Which client each (system, component) speaks from.
    peer_of: Mutex<HashMap<(u8, u8), u64>>,
    next_id: AtomicU64,
    stats: EndpointStats,
    limits: Option<TcpLimits>,
}

/// A frame read from client `client`.
pub struct TcpFrame {
    pub frame: AnyFrame,
    pub client: u64,
}

/// The endpoint; dropping it closes every connection.
pub struct TcpEndpoint {
    shared: Arc<Shared>,
    local: Option<SocketAddr>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for TcpEndpoint {
    fn drop(&mut self) {
        self.task.abort();
        // The client tasks end when their queues close.
        self.shared.clients.lock().unwrap_or_else(|p| p.into_inner()).clear();
    }
}

impl std::fmt::Debug for TcpEndpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TcpEndpoint").field("local", &self.local).finish()
    }
}

impl TcpEndpoint {
    /// Listen at `addr` (`listen`) or connect to it; frames read come out of the receiver.
    pub async fn open(addr: SocketAddr, listen: bool, limits: TcpLimits) -> std::io::Result<(TcpEndpoint, mpsc::Receiver<TcpFrame>)> {
        let limits = TcpLimits {
            // The ground station we connect to was named by the operator.
            admit_on_connect: limits.admit_on_connect || !listen,
            max_clients: limits.max_clients.max(1),
            rx_queue: limits.rx_queue.max(1),
        };
        let shared = Arc::new(Shared {
            limits: Some(limits),
            ..Shared::default()
        });
        let (frames, rx) = mpsc::channel(limits.rx_queue);
        let (local, task) = if listen {
            let listener = TcpListener::bind(addr).await?;
            let local = listener.local_addr().ok();
            (local, tokio::spawn(serve(listener, shared.clone(), frames)))
        } else {
            (None, tokio::spawn(connect(addr, shared.clone(), frames)))
        };
        Ok((TcpEndpoint { shared, local, task }, rx))
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.local
    }

    pub fn stats(&self) -> &EndpointStats {
        &self.shared.stats
    }

    /// Send to `client` from now on (the router took a frame from it).
    pub fn admit_client(&self, client: u64) {
        if let Some(c) = self.shared.clients.lock().unwrap_or_else(|p| p.into_inner()).get_mut(&client) {
            c.admitted = true;
        }
    }

    /// (system, component) was heard from `client`.
    pub fn learn_peer(&self, system: u8, component: u8, client: u64) {
        self.shared
            .peer_of
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert((system, component), client);
    }

    /// Send a frame addressed to (system, component): to the client it was
    /// heard from when that client is still connected, else to every client.
    pub fn send_to(&self, frame: &[u8], target: (u8, u8)) {
        if target.0 != 0 {
            let client = {
                let map = self.shared.peer_of.lock().unwrap_or_else(|p| p.into_inner());
                match target.1 {
                    0 => map.iter().find(|((s, _), _)| *s == target.0).map(|(_, c)| *c),
                    c => map.get(&(target.0, c)).copied(),
                }
            };
            if let Some(c) = client {
                let clients = self.shared.clients.lock().unwrap_or_else(|p| p.into_inner());
                if let Some(cl) = clients.get(&c).filter(|cl| cl.admitted) {
                    self.shared.queue(cl, frame.into());
                    return;
                }
            }
        }
        self.send(frame);
    }

    /// Send a frame to every connected client (never waits).
    pub fn send(&self, frame: &[u8]) {
        let bytes: Arc<[u8]> = frame.into();
        let clients = self.shared.clients.lock().unwrap_or_else(|p| p.into_inner());
        for cl in clients.values().filter(|cl| cl.admitted) {
            self.shared.queue(cl, bytes.clone());
        }
    }
}

impl Shared {
    fn queue(&self, client: &Client, bytes: Arc<[u8]>) {
        match client.queue.try_send(bytes) {
            Ok(()) => self.stats.tx_frames.fetch_add(1, Ordering::Relaxed),
            // Full: a client not reading; closed: one going away.
            Err(_) => self.stats.tx_errors.fetch_add(1, Ordering::Relaxed),
        };
    }

    fn limits(&self) -> TcpLimits {
        self.limits.unwrap_or_default()
    }

    /// A new client, or `None` when the endpoint serves its cap already.
    fn add(&self, addr: SocketAddr) -> Option<(u64, mpsc::Receiver<Arc<[u8]>>)> {
        let limits = self.limits();
        let mut clients = self.clients.lock().unwrap_or_else(|p| p.into_inner());
        if clients.len() >= limits.max_clients {
            if self.stats.peers_refused.fetch_add(1, Ordering::Relaxed) == 0 {
                tracing::warn!(from = %addr, max = limits.max_clients, "TCP ground-station endpoint full (ground.max_tcp_clients); further connections closed and counted");
            }
            return None;
        }
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let (queue, rx) = mpsc::channel(CLIENT_QUEUE);
        clients.insert(
            id,
            Client {
                addr,
                queue,
                admitted: limits.admit_on_connect,
            },
        );
        self.stats.peers.store(clients.len() as u64, Ordering::Relaxed);
        Some((id, rx))
    }

    fn remove(&self, id: u64) {
        let mut clients = self.clients.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(c) = clients.remove(&id) {
            tracing::info!(from = %c.addr, "TCP ground station disconnected");
        }
        self.stats.peers.store(clients.len() as u64, Ordering::Relaxed);
        self.peer_of.lock().unwrap_or_else(|p| p.into_inner()).retain(|_, c| *c != id);
    }
}

async fn serve(listener: TcpListener, shared: Arc<Shared>, frames: mpsc::Sender<TcpFrame>) {
    loop {
        match listener.accept().await {
            Ok((stream, from)) => {
                // Beyond the cap the connection is closed at once (dropped).
                if let Some((id, queue)) = shared.add(from) {
                    tracing::info!(%from, "TCP ground station connected");
                    tokio::spawn(session(stream, id, queue, shared.clone(), frames.clone()));
                }
            }
            Err(e) => {
                // Out of file descriptors, say: retried, not fatal.
                tracing::warn!(error = %e, "TCP ground-station accept failed");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

async fn connect(addr: SocketAddr, shared: Arc<Shared>, frames: mpsc::Sender<TcpFrame>) {
    let mut reported = false;
    loop {
        match TcpStream::connect(addr).await {
            Ok(stream) => {
                tracing::info!(%addr, "connected to the TCP ground station");
                reported = false;
                if let Some((id, queue)) = shared.add(addr) {
                    session(stream, id, queue, shared.clone(), frames.clone()).await;
                }
            }
            Err(e) if !reported => {
                tracing::warn!(%addr, error = %e, "TCP ground station not reachable; retrying every second");
                reported = true;
            }
            Err(_) => {}
        }
        tokio::time::sleep(RECONNECT).await;
    }
}

/// One client until it disconnects (or the endpoint is dropped).
async fn session(stream: TcpStream, id: u64, mut queue: mpsc::Receiver<Arc<[u8]>>, shared: Arc<Shared>, frames: mpsc::Sender<TcpFrame>) {
    let _ = stream.set_nodelay(true);
    let (mut rd, mut wr) = stream.into_split();
    let mut decoder = FrameDecoder::new();
    // Every frame is routed, whether our dialect knows its id or not.
    decoder.keep_unknown(true);
    let mut unknown = Vec::new();
    let mut buf = vec![0u8; 4096];
    loop {
        tokio::select! {
            r = rd.read(&mut buf) => match r {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    decoder.push(&buf[..n]);
                    // Known frames keep their order; an unknown one comes after
                    // the known ones of the same read.
                    while let Some(frame) = decoder.next_frame() {
                        shared.stats.rx_frames.fetch_add(1, Ordering::Relaxed);
                        // Waits while the router is behind: this client is not read meanwhile.
                        if frames.send(TcpFrame { frame: AnyFrame::Known(frame), client: id }).await.is_err() {
                            return;
                        }
                    }
                    decoder.take_unknown_frames(&mut unknown);
                    for frame in unknown.drain(..) {
                        shared.stats.rx_frames.fetch_add(1, Ordering::Relaxed);
                        if frames.send(TcpFrame { frame: AnyFrame::Unknown(frame), client: id }).await.is_err() {
                            return;
                        }
                    }
                }
            },
            out = queue.recv() => match out {
                Some(bytes) => {
                    if wr.write_all(&bytes).await.is_err() {
                        break;
                    }
                }
                None => return,
            },
        }
    }
    shared.remove(id);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::mavlink::encode;
    use ::mavlink::dialects::common::*;
    use ::mavlink::{MavHeader, MavlinkVersion};

    fn heartbeat(system: u8) -> Vec<u8> {
        encode(
            MavlinkVersion::V2,
            MavHeader {
                system_id: system as _,
                component_id: 190,
                sequence: 0,
            },
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        )
    }

    async fn read_some(s: &mut TcpStream) -> Vec<u8> {
        let mut buf = vec![0u8; 256];
        let n = tokio::time::timeout(Duration::from_secs(2), s.read(&mut buf))
            .await
            .unwrap()
            .unwrap();
        buf.truncate(n);
        buf
    }

    #[tokio::test]
    async fn tcpin_serves_each_client_and_addresses_one() {
        let (ep, mut rx) = TcpEndpoint::open("127.0.0.1:0".parse().unwrap(), true, TcpLimits::default())
            .await
            .unwrap();
        let addr = ep.local_addr().unwrap();
        let mut a = TcpStream::connect(addr).await.unwrap();
        let mut b = TcpStream::connect(addr).await.unwrap();
        // A frame split across two writes still comes out whole.
        let hb = heartbeat(42);
        a.write_all(&hb[..5]).await.unwrap();
        a.flush().await.unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
        a.write_all(&hb[5..]).await.unwrap();
        let got = tokio::time::timeout(Duration::from_secs(2), rx.recv()).await.unwrap().unwrap();
        assert_eq!(got.frame.source(), (42, 190));
        b.write_all(&heartbeat(43)).await.unwrap();
        let got_b = tokio::time::timeout(Duration::from_secs(2), rx.recv()).await.unwrap().unwrap();
        assert_ne!(got.client, got_b.client);
        ep.learn_peer(42, 190, got.client);
        ep.send(b"both");
        assert_eq!(read_some(&mut a).await, b"both");
        assert_eq!(read_some(&mut b).await, b"both");
        ep.send_to(b"only-a", (42, 190));
        assert_eq!(read_some(&mut a).await, b"only-a");
        let mut buf = [0u8; 16];
        assert!(
            tokio::time::timeout(Duration::from_millis(200), b.read(&mut buf)).await.is_err(),
            "b got a's frame"
        );
        // A client that leaves is forgotten; its frames go to the others.
        drop(a);
        for _ in 0..100 {
            if ep.stats().peers.load(Ordering::Relaxed) == 1 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        assert_eq!(ep.stats().peers.load(Ordering::Relaxed), 1);
        ep.send_to(b"to-42", (42, 190));
        assert_eq!(read_some(&mut b).await, b"to-42");
    }

    #[tokio::test]
    async fn tcpout_reconnects_to_a_listening_ground_station() {
        let gcs = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let (ep, _rx) = TcpEndpoint::open(gcs.local_addr().unwrap(), false, TcpLimits::default())
            .await
            .unwrap();
        let (mut s, _) = tokio::time::timeout(Duration::from_secs(3), gcs.accept()).await.unwrap().unwrap();
        // Sent once the connection is registered.
        for _ in 0..100 {
            if ep.stats().peers.load(Ordering::Relaxed) == 1 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        ep.send(b"hello");
        assert_eq!(read_some(&mut s).await, b"hello");
        drop(s);
        let (mut s2, _) = tokio::time::timeout(Duration::from_secs(5), gcs.accept()).await.unwrap().unwrap();
        for _ in 0..200 {
            if ep.stats().peers.load(Ordering::Relaxed) == 1 && ep.stats().tx_frames.load(Ordering::Relaxed) >= 1 {
                ep.send(b"again");
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        assert_eq!(read_some(&mut s2).await, b"again");
    }

    #[tokio::test]
    async fn tcpin_caps_its_clients_holds_back_a_flood_and_admits_before_sending() {
        let limits = TcpLimits {
            max_clients: 2,
            rx_queue: 16,
            admit_on_connect: false,
        };
        let (ep, mut rx) = TcpEndpoint::open("127.0.0.1:0".parse().unwrap(), true, limits).await.unwrap();
        let addr = ep.local_addr().unwrap();
        let mut a = TcpStream::connect(addr).await.unwrap();
        let mut b = TcpStream::connect(addr).await.unwrap();
        for _ in 0..100 {
            if ep.stats().peers.load(Ordering::Relaxed) == 2 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        // A third is closed at once.
        let mut c = TcpStream::connect(addr).await.unwrap();
        let mut buf = [0u8; 16];
        let n = tokio::time::timeout(Duration::from_secs(2), c.read(&mut buf)).await.unwrap();
        assert!(matches!(n, Ok(0) | Err(_)), "a client beyond max_clients 2 was served: {n:?}");
        assert_eq!(ep.stats().peers_refused.load(Ordering::Relaxed), 1);
        // Not admitted: nothing sent to it.
        ep.send(b"telemetry");
        assert!(tokio::time::timeout(Duration::from_millis(200), a.read(&mut buf)).await.is_err());
        // A flood while the router does not read: the queue holds rx_queue
        // frames and the client is no longer read (backpressure), not buffered.
        let hb = heartbeat(42);
        let flood: Vec<u8> = (0..2000).flat_map(|_| hb.clone()).collect();
        let writer = tokio::spawn(async move {
            let _ = b.write_all(&flood).await;
            b
        });
        tokio::time::sleep(Duration::from_millis(300)).await;
        // Read: the queue's 16, and what was decoded of the one read blocked on it.
        let read = ep.stats().rx_frames.load(Ordering::Relaxed);
        assert!(
            read <= 16 + 4096 / hb.len() as u64 + 1,
            "read {read} frames with nobody taking them"
        );
        // Admitted (b, the flooder, here): sent to from now on; a still is not.
        let first = tokio::time::timeout(Duration::from_secs(2), rx.recv()).await.unwrap().unwrap();
        ep.admit_client(first.client);
        ep.send(b"admitted");
        assert_eq!(ep.stats().tx_frames.load(Ordering::Relaxed), 1);
        assert!(tokio::time::timeout(Duration::from_millis(200), a.read(&mut buf)).await.is_err());
        writer.abort();
    }
}
