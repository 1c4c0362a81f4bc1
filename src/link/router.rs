//! MAVLink routing between endpoints, as mavlink-router does it.
//!
//! Every endpoint (the autopilot's link, each ground-station endpoint, the
//! bridge itself) is a number. The table learns which systems and
//! components are heard on which endpoint; a frame then goes
//! - to every endpoint that has heard its target system (and component,
//!   when the target component is not 0), when it has a target;
//! - to every endpoint, when it is a broadcast (no target, or target 0);
//! - never back to the endpoint it came from, and at most once to each
//!   (so no loops and no duplicates). A frame whose target nobody has
//!   heard yet is not sent anywhere (mavlink-router's behaviour: the
//!   target will be heard before it is expected to answer).
//!
//! The table is pure (no I/O, no clock: the caller passes the time for
//! expiry). [`UdpEndpoint`] is a ground-station socket serving several peers.

use crate::codec::mavlink::{Frame, RawFrame};
use ::mavlink::dialects::common::MavMessage;
use ::mavlink::Message;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;

/// A frame as the router takes it: checked and decoded when our dialect
/// knows its id, else whole, by its header ([`RawFrame`]), as
/// mavlink-router forwards ids its tables lack.
// Known frames are the common case and move by value everywhere else too
// (a `Frame` through every receive path): boxing them would cost an
// allocation per frame to shrink the rare unknown ones.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum AnyFrame {
    Known(Frame),
    Unknown(RawFrame),
}

impl AnyFrame {
    pub fn raw(&self) -> &[u8] {
        match self {
            AnyFrame::Known(f) => &f.raw,
            AnyFrame::Unknown(f) => &f.raw,
        }
    }

    /// (system, component) of the sender.
    pub fn source(&self) -> (u8, u8) {
        let h = match self {
            AnyFrame::Known(f) => &f.header,
            AnyFrame::Unknown(f) => &f.header,
        };
        (h.system_id as u8, h.component_id)
    }

    pub fn msg_id(&self) -> u32 {
        match self {
            AnyFrame::Known(f) => f.message.message_id(),
            AnyFrame::Unknown(f) => f.msg_id,
        }
    }

    /// The command id of a COMMAND_LONG or COMMAND_INT (decoded or not:
    /// a command id outside the dialect is read from the payload).
    pub fn command_id(&self) -> Option<u16> {
        match self.message() {
            Some(MavMessage::COMMAND_LONG(c)) => Some(c.command as u16),
            Some(MavMessage::COMMAND_INT(c)) => Some(c.command as u16),
            Some(_) => None,
            None => crate::codec::mavlink::raw_command_id(self.msg_id(), self.raw()),
        }
    }

    /// The decoded message, when our dialect knows it.
    pub fn message(&self) -> Option<&MavMessage> {
        match self {
            AnyFrame::Known(f) => Some(&f.message),
            AnyFrame::Unknown(_) => None,
        }
    }

    /// Where it is addressed: the target fields of its definition when we
    /// decode it, else those at the dialect's target offsets (ardupilotmega
    /// included, `codec::targets`); a broadcast (`None`) when it has none.
    pub fn target(&self) -> Option<(u8, u8)> {
        match self {
            AnyFrame::Known(f) => {
                let m = &f.message;
                m.target_system_id().map(|s| (s, m.target_component_id().unwrap_or(0)))
            }
            AnyFrame::Unknown(f) => crate::codec::targets::raw_target(f.msg_id, &f.raw),
        }
    }
}

/// Which endpoints hear which (system, component).
#[derive(Debug, Default, Clone)]
pub struct RoutingTable {
    /// (system, component) -> endpoint -> last heard.
    seen: HashMap<(u8, u8), HashMap<usize, Instant>>,
}

/// How long a (system, component) stays routed to an endpoint without being heard.
pub const ROUTE_EXPIRY: Duration = Duration::from_secs(10);

impl RoutingTable {
    pub fn new() -> RoutingTable {
        RoutingTable::default()
    }

    /// `endpoint` has just heard (system, component).
    pub fn learn(&mut self, endpoint: usize, system: u8, component: u8, now: Instant) {
        self.seen.entry((system, component)).or_default().insert(endpoint, now);
    }

    /// Forget routes not heard for [`ROUTE_EXPIRY`] (an endpoint that went away).
    pub fn expire(&mut self, now: Instant) {
        for eps in self.seen.values_mut() {
            eps.retain(|_, at| now.saturating_duration_since(*at) < ROUTE_EXPIRY);
        }
        self.seen.retain(|_, eps| !eps.is_empty());
    }

    /// Whether (system, component) has been heard on `endpoint`.
    pub fn heard_on(&self, endpoint: usize, system: u8, component: u8) -> bool {
        self.seen.get(&(system, component)).is_some_and(|e| e.contains_key(&endpoint))
    }

    /// Whether any component of `system` has been heard on `endpoint`.
    pub fn system_heard_on(&self, endpoint: usize, system: u8) -> bool {
        self.seen.iter().any(|((s, _), eps)| *s == system && eps.contains_key(&endpoint))
    }

    /// [`RoutingTable::destinations`] of a frame sent by `sender`: never to
    /// an endpoint that has heard `sender` (a ground station reachable over
    /// two endpoints does not get its own frames back, as in mavlink-router).
    pub fn destinations_from(&self, source: usize, sender: (u8, u8), target: Option<(u8, u8)>, all: &[usize]) -> Vec<usize> {
        let mut out = self.destinations(source, target, all);
        out.retain(|ep| !self.heard_on(*ep, sender.0, sender.1));
        out
    }

    /// The endpoints out of `all` a frame from `source` addressed to
    /// (`target_system`, `target_component`) goes to (0 = broadcast),
    /// each once, never `source`.
    pub fn destinations(&self, source: usize, target: Option<(u8, u8)>, all: &[usize]) -> Vec<usize> {
        let mut out: Vec<usize> = match target {
            None | Some((0, _)) => all.to_vec(),
            Some((sys, comp)) => all
                .iter()
                .copied()
                .filter(|ep| {
                    self.seen
                        .iter()
                        .any(|((s, c), eps)| *s == sys && (comp == 0 || *c == comp) && eps.contains_key(ep))
                })
                .collect(),
        };
        out.retain(|ep| *ep != source);
        out.sort_unstable();
        out.dedup();
        out
    }
}

/// What a system id not in `ground.allowed_system_ids` may send to the
/// autopilot: what a read-only observer needs (its heartbeat, reading
/// parameters, downloading the mission, asking for telemetry streams and
/// message intervals, time sync). Everything else from such a system is
/// held back from the autopilot (an allowlist: ids of other dialects, the
/// PX4 shell, signing setup, log erase, RTK and vision inputs included).
pub const OBSERVER_MESSAGES: &[(u32, &str)] = &[
    (0, "HEARTBEAT"),
    (2, "SYSTEM_TIME"),
    (20, "PARAM_REQUEST_READ"),
    (21, "PARAM_REQUEST_LIST"),
    (40, "MISSION_REQUEST"),
    (43, "MISSION_REQUEST_LIST"),
    (47, "MISSION_ACK"),
    (51, "MISSION_REQUEST_INT"),
    (66, "REQUEST_DATA_STREAM"),
    (111, "TIMESYNC"),
];

/// The commands (COMMAND_LONG or COMMAND_INT) an observer may send: they
/// only ask for messages.
pub const OBSERVER_COMMANDS: &[(u16, &str)] = &[
    (511, "MAV_CMD_SET_MESSAGE_INTERVAL"),
    (512, "MAV_CMD_REQUEST_MESSAGE"),
    (519, "MAV_CMD_REQUEST_PROTOCOL_VERSION"),
    (520, "MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES"),
];

/// Whether a system id not allowed to act may send `f` to the autopilot
/// (see [`OBSERVER_MESSAGES`], [`OBSERVER_COMMANDS`]).
pub fn observer_may_send(f: &AnyFrame) -> bool {
    match f.command_id() {
        Some(c) => OBSERVER_COMMANDS.iter().any(|(i, _)| *i == c),
        None => OBSERVER_MESSAGES.iter().any(|(i, _)| *i == f.msg_id()),
    }
}

/// Counters of one ground-station endpoint.
#[derive(Debug, Default)]
pub struct EndpointStats {
    pub rx_frames: AtomicU64,
    pub tx_frames: AtomicU64,
    pub tx_errors: AtomicU64,
    pub peers: AtomicU64,
    /// Frames dropped before routing (signing on): no signature.
    pub rx_unsigned: AtomicU64,
    /// ... a signature not made with our key (or a corrupted frame).
    pub rx_bad_signature: AtomicU64,
    /// ... a valid signature, timestamp not newer than its stream's.
    pub rx_replayed: AtomicU64,
    /// Frames to the autopilot from a system id not in
    /// `ground.allowed_system_ids` beyond what an observer may send
    /// ([`observer_may_send`]), not routed to the autopilot.
    pub rx_refused_system_id: AtomicU64,
    /// Frames in the autopilot's (or the bridge's) system id from the ground.
    pub rx_spoofed: AtomicU64,
    /// Senders not served: the endpoint served its cap of peers or clients.
    pub peers_refused: AtomicU64,
}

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

    #[test]
    fn observer_messages_are_named_as_the_dialect_names_them() {
        use ::mavlink::dialects::common::{MavCmd, MavMessage};
        use ::mavlink::Message;
        for (id, name) in OBSERVER_MESSAGES {
            let m = MavMessage::default_message_from_id(*id).unwrap();
            assert_eq!(m.message_name(), *name, "{id}");
        }
        for (id, name) in OBSERVER_COMMANDS {
            let c = <MavCmd as num_traits::FromPrimitive>::from_u16(*id).unwrap();
            assert_eq!(format!("{c:?}"), *name, "{id}");
        }
    }

    const AUTOPILOT: usize = 0;
    const BRIDGE: usize = 1;
    const QGC: usize = 2;
    const MAVPROXY: usize = 3;
    const ALL: [usize; 4] = [AUTOPILOT, BRIDGE, QGC, MAVPROXY];

    fn table() -> RoutingTable {
        let t0 = Instant::now();
        let mut t = RoutingTable::new();
        t.learn(AUTOPILOT, 1, 1, t0);
        t.learn(BRIDGE, 1, 191, t0);
        t.learn(QGC, 255, 190, t0);
        t.learn(MAVPROXY, 254, 190, t0);
        t
    }

    #[test]
    fn broadcasts_reach_everyone_but_the_sender_once() {
        let t = table();
        assert_eq!(t.destinations(AUTOPILOT, None, &ALL), vec![BRIDGE, QGC, MAVPROXY]);
        assert_eq!(t.destinations(QGC, Some((0, 0)), &ALL), vec![AUTOPILOT, BRIDGE, MAVPROXY]);
        // The same endpoint listed twice is still sent to once.
        assert_eq!(t.destinations(QGC, None, &[AUTOPILOT, AUTOPILOT, QGC]), vec![AUTOPILOT]);
    }

    #[test]
    fn targeted_frames_go_only_where_the_target_was_heard() {
        let t = table();
        // A ground station's PARAM_SET to the autopilot.
        assert_eq!(t.destinations(QGC, Some((1, 1)), &ALL), vec![AUTOPILOT]);
        // A command to the bridge's component stays local.
        assert_eq!(t.destinations(QGC, Some((1, 191)), &ALL), vec![BRIDGE]);
        // Component 0: every component of the system.
        assert_eq!(t.destinations(QGC, Some((1, 0)), &ALL), vec![AUTOPILOT, BRIDGE]);
        // The autopilot's ACK to one ground station does not reach the other.
        assert_eq!(t.destinations(AUTOPILOT, Some((255, 190)), &ALL), vec![QGC]);
        // Nobody has heard system 42: nowhere.
        assert!(t.destinations(QGC, Some((42, 1)), &ALL).is_empty());
        // Never back where it came from, even when the target was heard there.
        assert!(t.destinations(AUTOPILOT, Some((1, 1)), &ALL).is_empty());
    }

    #[test]
    fn a_ground_station_on_two_endpoints_does_not_get_its_own_frames_back() {
        let mut t = table();
        // QGroundControl (255, 190) is heard on MAVPROXY's endpoint too.
        t.learn(MAVPROXY, 255, 190, Instant::now());
        assert_eq!(t.destinations_from(QGC, (255, 190), None, &ALL), vec![AUTOPILOT, BRIDGE]);
        assert_eq!(t.destinations_from(AUTOPILOT, (1, 1), None, &ALL), vec![BRIDGE, QGC, MAVPROXY]);
        assert!(t.system_heard_on(AUTOPILOT, 1) && !t.system_heard_on(QGC, 1));
    }

    #[test]
    fn routes_expire_when_an_endpoint_goes_quiet() {
        let t0 = Instant::now();
        let mut t = RoutingTable::new();
        t.learn(QGC, 255, 190, t0);
        t.learn(MAVPROXY, 255, 190, t0 + Duration::from_secs(8));
        t.expire(t0 + Duration::from_secs(12));
        assert!(!t.heard_on(QGC, 255, 190));
        assert!(t.heard_on(MAVPROXY, 255, 190));
        assert_eq!(t.destinations(AUTOPILOT, Some((255, 190)), &ALL), vec![MAVPROXY]);
    }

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
