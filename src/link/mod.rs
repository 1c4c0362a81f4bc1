//! Links to the autopilot chosen by URL (UDP, TCP, serial).
//!
//! A link owns its socket or device. Received bytes are framed by our codec
//! (`codec::mavlink`) in the link's own task or thread (UDP on a real
//! clock: a receive thread of its own, the hot path) and handed, with
//! their arrival instant, to a handler the caller provides; nothing queues
//! between the socket and the handler, so the arrival time is the time the
//! bytes left the kernel. Sending never waits: UDP writes with `try_send_to`
//! straight from the caller; byte streams (TCP, serial) hand the frame to
//! a writer through an unbounded channel.
//!
//! URL forms (MAVLink tooling and MAVSDK): `udpin:HOST:PORT`, `udpout:HOST:PORT`,
//! `tcpin:HOST:PORT`, `tcpout:HOST:PORT`, `serial:/dev/ttyACM0:921600`, and the
//! same with `://`; MAVSDK's `udp://[HOST]:PORT` (listen), `tcp://HOST:PORT`
//! (connect) and `serial:///dev/ttyACM0:921600`.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::mpsc;

mod serial;
mod tcp;
mod udp;
mod url;

use crate::codec::mavlink::{decode_datagram, Frame, FrameDecoder, RawFrame};
use serial::serial_threads;
use tcp::{tcp_connect, tcp_serve};
use udp::{udp_receive, udp_receive_thread};

pub use url::{ArDroneAddr, LinkUrl, VehicleUrl, BAUD_RATES, DEFAULT_BAUD};

/// Why a link cannot be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("connection URL {url:?}: {reason}")]
    Url { url: String, reason: String },
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error("link closed")]
    Closed,
}

/// Counters of one link (all monotonic).
#[derive(Debug, Default)]
pub struct LinkStats {
    pub rx_bytes: AtomicU64,
    pub rx_frames: AtomicU64,
    pub rx_errors: AtomicU64,
    pub tx_frames: AtomicU64,
    /// Frames not sent: socket full, no peer yet, or stream link down.
    pub tx_dropped: AtomicU64,
    pub tx_errors: AtomicU64,
    /// Times a stream link was (re)established.
    pub connects: AtomicU64,
    /// `udpin` datagrams not from the autopilot (garbage, or another
    /// system or component): counted and ignored, never a reply target.
    pub rx_foreign: AtomicU64,
    /// Frames whose checksum failed (noise, a wrong baud rate, a second
    /// writer on the line).
    pub rx_bad_crc: AtomicU64,
    /// Bytes outside any frame.
    pub rx_garbage_bytes: AtomicU64,
    /// Frames of message ids our dialect does not know, handed whole to
    /// the router (forwarded by header to the ground stations).
    pub rx_unknown_forwarded: AtomicU64,
    /// Not a counter: where those frames go (the ground-station router).
    unknown: UnknownSlot,
}

/// Called with every frame of an unknown message id read from the link's
/// peer, whole (see [`RawFrame`]): the ground-station router forwards it
/// by its header.
pub type RawFrameObserver = Arc<dyn Fn(&RawFrame) + Send + Sync>;

#[derive(Default)]
struct UnknownSlot(RwLock<Option<RawFrameObserver>>);

impl std::fmt::Debug for UnknownSlot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("UnknownSlot")
    }
}

impl LinkStats {
    /// Hand the frames of unknown ids `decoder` kept to the router (when
    /// routing runs and `from_peer`), else drop them.
    pub(crate) fn forward_unknown(&self, decoder: &mut FrameDecoder, scratch: &mut Vec<RawFrame>, from_peer: bool) {
        decoder.take_unknown_frames(scratch);
        if scratch.is_empty() {
            return;
        }
        if from_peer {
            if let Some(o) = self.unknown.0.read().unwrap_or_else(|p| p.into_inner()).as_ref() {
                for f in scratch.iter() {
                    o(f);
                }
                self.rx_unknown_forwarded.fetch_add(scratch.len() as u64, Ordering::Relaxed);
            }
        }
        scratch.clear();
    }
}

/// Carries a decoder's rejection counters into the link's stats.
#[derive(Debug, Default)]
pub(crate) struct DecodeTally {
    bad_crc: u64,
    garbage: u64,
}

impl DecodeTally {
    pub(crate) fn update(&mut self, decoder: &FrameDecoder, stats: &LinkStats) {
        let d = decoder.stats();
        stats
            .rx_bad_crc
            .fetch_add(d.bad_crc.saturating_sub(self.bad_crc), Ordering::Relaxed);
        stats
            .rx_garbage_bytes
            .fetch_add(d.garbage_bytes.saturating_sub(self.garbage), Ordering::Relaxed);
        self.bad_crc = d.bad_crc;
        self.garbage = d.garbage_bytes;
    }
}

/// A snapshot of [`LinkStats`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkCounters {
    pub rx_bytes: u64,
    pub rx_frames: u64,
    pub rx_errors: u64,
    pub tx_frames: u64,
    pub tx_dropped: u64,
    pub tx_errors: u64,
    pub connects: u64,
    pub rx_foreign: u64,
    pub rx_bad_crc: u64,
    pub rx_garbage_bytes: u64,
    pub rx_unknown_forwarded: u64,
}

impl LinkStats {
    pub fn snapshot(&self) -> LinkCounters {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        LinkCounters {
            rx_bytes: g(&self.rx_bytes),
            rx_frames: g(&self.rx_frames),
            rx_errors: g(&self.rx_errors),
            tx_frames: g(&self.tx_frames),
            tx_dropped: g(&self.tx_dropped),
            tx_errors: g(&self.tx_errors),
            connects: g(&self.connects),
            rx_foreign: g(&self.rx_foreign),
            rx_bad_crc: g(&self.rx_bad_crc),
            rx_garbage_bytes: g(&self.rx_garbage_bytes),
            rx_unknown_forwarded: g(&self.rx_unknown_forwarded),
        }
    }
}

/// What became of one frame handed to [`LinkTx::send`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sent {
    /// Written to the socket (UDP) or queued for the writer (streams).
    Written,
    /// Not sent, and not an error: no peer yet (`udpin` before the first
    /// datagram), the socket buffer is full, or the stream is reconnecting.
    Dropped,
}

/// What the handler made of a frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Handled {
    /// The receive task yields before reading more, so that whoever the
    /// frame woke (the control tick) runs first.
    pub urgent: bool,
    /// The frame came from the peer the link follows (the autopilot):
    /// only such a frame makes its sender the `udpin` reply address.
    pub from_peer: bool,
}

/// Called with every checked frame and the instant its bytes were read.
pub type FrameHandler = Box<dyn FnMut(Frame, Instant) -> Handled + Send + 'static>;

#[derive(Debug)]
enum TxPath {
    Udp {
        /// A plain non-blocking handle on the same socket: every send is a
        /// direct syscall (tokio's `try_send_to` answers WouldBlock from its
        /// readiness cache until the reactor has seen the socket writable,
        /// which drops the first frames after bind).
        socket: std::net::UdpSocket,
        peer: Arc<RwLock<Option<SocketAddr>>>,
    },
    Stream {
        queue: mpsc::UnboundedSender<Vec<u8>>,
        up: Arc<std::sync::atomic::AtomicBool>,
    },
}

/// The sending side of a link: cheap to clone, never blocks.
#[derive(Debug, Clone)]
pub struct LinkTx {
    path: Arc<TxPath>,
    stats: Arc<LinkStats>,
}

impl LinkTx {
    /// Send one frame without waiting. An I/O error of the socket is
    /// returned (and counted); a frame that cannot go out for a transient
    /// reason is reported as [`Sent::Dropped`] (and counted).
    pub fn send(&self, frame: &[u8]) -> Result<Sent, LinkError> {
        match &*self.path {
            TxPath::Udp { socket, peer } => {
                let to = *peer.read().unwrap_or_else(|p| p.into_inner());
                let Some(to) = to else {
                    self.stats.tx_dropped.fetch_add(1, Ordering::Relaxed);
                    return Ok(Sent::Dropped);
                };
                match socket.send_to(frame, to) {
                    Ok(_) => {
                        self.stats.tx_frames.fetch_add(1, Ordering::Relaxed);
                        Ok(Sent::Written)
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        self.stats.tx_dropped.fetch_add(1, Ordering::Relaxed);
                        Ok(Sent::Dropped)
                    }
                    Err(source) => {
                        self.stats.tx_errors.fetch_add(1, Ordering::Relaxed);
                        Err(LinkError::Io {
                            what: format!("send to {to}"),
                            source,
                        })
                    }
                }
            }
            TxPath::Stream { queue, up } => {
                // While the stream is down, old setpoints must not pile up
                // and burst out on reconnect: drop them here.
                if !up.load(Ordering::Acquire) {
                    self.stats.tx_dropped.fetch_add(1, Ordering::Relaxed);
                    return Ok(Sent::Dropped);
                }
                queue.send(frame.to_vec()).map_err(|_| LinkError::Closed)?;
                self.stats.tx_frames.fetch_add(1, Ordering::Relaxed);
                Ok(Sent::Written)
            }
        }
    }
}

/// An open link: its sender, counters and background tasks.
pub struct Link {
    tx: LinkTx,
    stats: Arc<LinkStats>,
    local_addr: Option<SocketAddr>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    url: LinkUrl,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("url", &self.url)
            .field("local_addr", &self.local_addr)
            .finish()
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        for t in &self.tasks {
            t.abort();
        }
    }
}

const RECONNECT: Duration = Duration::from_millis(500);

/// How long a tcpin client has to send a frame from the autopilot before
/// it is dropped (a stranger connecting first would otherwise hold the
/// only session). An autopilot sends a HEARTBEAT every second.
pub const TCP_VET: Duration = Duration::from_secs(3);

impl Link {
    /// Open the link and start receiving; must be called inside a tokio runtime.
    pub async fn open(url: &LinkUrl, handler: FrameHandler) -> Result<Link, LinkError> {
        let stats = Arc::new(LinkStats::default());
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let io = |what: String| move |source| LinkError::Io { what, source };
        match url {
            LinkUrl::UdpIn(addr) | LinkUrl::UdpOut(addr) => {
                let listen = matches!(url, LinkUrl::UdpIn(_));
                let bind = if listen {
                    *addr
                } else if addr.ip().is_loopback() {
                    SocketAddr::new(addr.ip(), 0)
                } else if addr.is_ipv4() {
                    "0.0.0.0:0".parse().expect("literal address")
                } else {
                    "[::]:0".parse().expect("literal address")
                };
                let std_socket = std::net::UdpSocket::bind(bind).map_err(io(format!("bind UDP {bind}")))?;
                std_socket
                    .set_nonblocking(true)
                    .map_err(io(format!("set UDP {bind} non-blocking")))?;
                let send_socket = std_socket.try_clone().map_err(io(format!("clone UDP {bind}")))?;
                let local = std_socket.local_addr().map_err(io("UDP local address".into()))?;
                let peer = Arc::new(RwLock::new(if listen { None } else { Some(*addr) }));
                let mut tasks = Vec::new();
                if crate::clock::simulated() {
                    let socket = Arc::new(UdpSocket::from_std(std_socket).map_err(io(format!("register UDP {bind}")))?);
                    tasks.push(tokio::spawn(udp_receive(socket, peer.clone(), listen, handler, stats.clone())));
                } else {
                    // The hot path: a receive thread of its own (see `udp`).
                    udp_receive_thread(std_socket, peer.clone(), listen, handler, stats.clone(), stop.clone())
                        .map_err(io(format!("start the receive thread of UDP {bind}")))?;
                }
                Ok(Link {
                    tx: LinkTx {
                        path: Arc::new(TxPath::Udp { socket: send_socket, peer }),
                        stats: stats.clone(),
                    },
                    stats,
                    local_addr: Some(local),
                    tasks,
                    stop,
                    url: url.clone(),
                })
            }
            LinkUrl::TcpIn(addr) | LinkUrl::TcpOut(addr) => {
                let (queue, rx) = mpsc::unbounded_channel();
                let up = Arc::new(std::sync::atomic::AtomicBool::new(false));
                let (task, local) = if let LinkUrl::TcpIn(_) = url {
                    let listener = TcpListener::bind(addr).await.map_err(io(format!("listen TCP {addr}")))?;
                    let local = listener.local_addr().map_err(io("TCP local address".into()))?;
                    let t = tokio::spawn(tcp_serve(listener, rx, up.clone(), handler, stats.clone()));
                    (t, Some(local))
                } else {
                    let t = tokio::spawn(tcp_connect(*addr, rx, up.clone(), handler, stats.clone()));
                    (t, None)
                };
                Ok(Link {
                    tx: LinkTx {
                        path: Arc::new(TxPath::Stream { queue, up }),
                        stats: stats.clone(),
                    },
                    stats,
                    local_addr: local,
                    tasks: vec![task],
                    stop,
                    url: url.clone(),
                })
            }
            LinkUrl::Serial { path, baud } => {
                let (queue, rx) = mpsc::unbounded_channel();
                let up = Arc::new(std::sync::atomic::AtomicBool::new(false));
                serial_threads(path.clone(), *baud, rx, up.clone(), handler, stats.clone(), stop.clone())?;
                Ok(Link {
                    tx: LinkTx {
                        path: Arc::new(TxPath::Stream { queue, up }),
                        stats: stats.clone(),
                    },
                    stats,
                    local_addr: None,
                    tasks: Vec::new(),
                    stop,
                    url: url.clone(),
                })
            }
        }
    }

    pub fn tx(&self) -> LinkTx {
        self.tx.clone()
    }

    pub fn stats(&self) -> LinkCounters {
        self.stats.snapshot()
    }

    /// Bound address of a UDP socket or TCP listener.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.local_addr
    }

    pub fn url(&self) -> &LinkUrl {
        &self.url
    }

    /// Hand every frame of an unknown message id read from the peer to
    /// `observer` (the ground-station router; `None` stops it).
    pub fn set_unknown_observer(&self, observer: Option<RawFrameObserver>) {
        *self.stats.unknown.0.write().unwrap_or_else(|p| p.into_inner()) = observer;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> LinkUrl {
        LinkUrl::parse(s).unwrap_or_else(|e| panic!("{s}: {e}"))
    }

    #[test]
    fn every_url_form_parses() {
        let a: SocketAddr = "127.0.0.1:14540".parse().unwrap();
        assert_eq!(parse("udpin:127.0.0.1:14540"), LinkUrl::UdpIn(a));
        assert_eq!(parse("udpin://127.0.0.1:14540"), LinkUrl::UdpIn(a));
        assert_eq!(parse("udp://:14540"), LinkUrl::UdpIn("0.0.0.0:14540".parse().unwrap()));
        assert_eq!(parse("udpin::14540"), LinkUrl::UdpIn("0.0.0.0:14540".parse().unwrap()));
        assert_eq!(parse("udpout:127.0.0.1:14540"), LinkUrl::UdpOut(a));
        assert_eq!(parse("udpout://127.0.0.1:14540"), LinkUrl::UdpOut(a));
        assert_eq!(parse("tcpin:127.0.0.1:14540"), LinkUrl::TcpIn(a));
        assert_eq!(parse("tcpout:127.0.0.1:14540"), LinkUrl::TcpOut(a));
        assert_eq!(parse("tcp://127.0.0.1:14540"), LinkUrl::TcpOut(a));
        assert!(parse("udpout:localhost:14540").to_string().ends_with(":14540"));
        assert_eq!(
            parse("serial:/dev/ttyACM0:921600"),
            LinkUrl::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 921_600
            }
        );
        assert_eq!(
            parse("serial:///dev/ttyACM0:921600"),
            LinkUrl::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 921_600
            }
        );
        assert_eq!(
            parse("serial:/dev/ttyUSB0"),
            LinkUrl::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: DEFAULT_BAUD
            }
        );
        // A by-path device name keeps its colons; listening on port 0 lets the OS choose.
        assert_eq!(
            parse("serial:/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0-port0"),
            LinkUrl::Serial {
                path: "/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0-port0".into(),
                baud: DEFAULT_BAUD
            }
        );
        assert_eq!(parse("udpin:127.0.0.1:0"), LinkUrl::UdpIn("127.0.0.1:0".parse().unwrap()));
        // Display gives back a parseable URL.
        for s in ["udpin:127.0.0.1:14540", "tcpout:127.0.0.1:5760", "serial:/dev/ttyACM0:921600"] {
            assert_eq!(parse(&parse(s).to_string()), parse(s));
        }
    }

    #[test]
    fn bad_urls_are_refused_with_a_reason() {
        for (s, why) in [
            ("udpout::14540", "host"),
            ("udpin:127.0.0.1", "HOST:PORT"),
            ("udpin:127.0.0.1:99999", "port"),
            ("http://x:1", "unknown scheme"),
            ("14540", "SCHEME"),
            ("serial:", "DEVICE"),
            ("serial:/dev/x:0", "baud"),
            ("serial:/dev/ttyS0:fast", "baud \"fast\" is not a number"),
            ("serial:/dev/ttyS0:12345", "not a standard rate"),
            ("udpout:127.0.0.1:0", "port 0"),
            ("tcpout:127.0.0.1:0", "port 0"),
            ("ardrone:192.168.1.1", "not a MAVLink link"),
        ] {
            let e = LinkUrl::parse(s).unwrap_err().to_string();
            assert!(e.contains(why), "{s}: {e}");
        }
    }

    #[test]
    fn a_vehicle_url_is_a_link_or_an_ardrone() {
        let drone = |s: &str| match VehicleUrl::parse(s) {
            Ok(VehicleUrl::ArDrone(a)) => a,
            other => panic!("{s}: {other:?}"),
        };
        let a = drone("ardrone:192.168.1.1");
        assert_eq!(
            (a.host.to_string().as_str(), a.at_port, a.navdata_port),
            ("192.168.1.1", 5556, 5554)
        );
        let a = drone(" ardrone:127.0.0.1?at=7000&navdata=7001");
        assert_eq!((a.at_port, a.navdata_port), (7000, 7001));
        assert_eq!(VehicleUrl::parse("udp://:14540").unwrap(), VehicleUrl::Link(parse("udpin::14540")));
        for (s, why) in [
            ("ardrone:drone.local", "IP address"),
            ("ardrone:127.0.0.1?at=0", "1..65535"),
            ("ardrone:127.0.0.1?at=x", "1..65535"),
            ("ardrone:127.0.0.1?video=5555", "at and navdata"),
            ("ardrone:127.0.0.1?at", "key=value"),
            ("udpin:127.0.0.1", "HOST:PORT"),
        ] {
            let e = VehicleUrl::parse(s).unwrap_err().to_string();
            assert!(e.contains(why) && e.contains(s.trim()), "{s}: {e}");
        }
    }

    #[test]
    fn the_loopback_listener_is_the_url_it_spells() {
        assert_eq!(LinkUrl::LOOPBACK_ANY, parse("udpin:127.0.0.1:0"));
    }

    fn heartbeat_bytes() -> Vec<u8> {
        use ::mavlink::dialects::common::*;
        crate::codec::mavlink::encode(
            ::mavlink::MavlinkVersion::V2,
            ::mavlink::MavHeader {
                sequence: 0,
                system_id: 1,
                component_id: 1,
            },
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        )
    }

    fn collector() -> (FrameHandler, std::sync::mpsc::Receiver<Frame>) {
        let (tx, rx) = std::sync::mpsc::channel();
        (
            Box::new(move |f, _| {
                let _ = tx.send(f);
                Handled {
                    urgent: false,
                    from_peer: true,
                }
            }),
            rx,
        )
    }

    /// On a real clock a UDP link reads on a thread of its own (the hot
    /// path) and the handler runs there; on a simulated clock it runs on
    /// the runtime's thread.
    #[test]
    fn udp_reads_on_its_own_thread_except_on_a_simulated_clock() {
        for simulated in [false, true] {
            let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
            let _scope = simulated.then(crate::clock::SimulatedScope::enter);
            let runtime_thread = std::thread::current().id();
            let (tx, rx) = std::sync::mpsc::channel();
            let handler: FrameHandler = Box::new(move |_, _| {
                let _ = tx.send((std::thread::current().id(), std::thread::current().name().map(String::from)));
                Handled::default()
            });
            let (id, name) = rt.block_on(async {
                let link = Link::open(&parse("udpin:127.0.0.1:0"), handler).await.unwrap();
                let peer = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
                peer.send_to(&heartbeat_bytes(), link.local_addr().unwrap()).unwrap();
                let t0 = Instant::now();
                loop {
                    if let Ok(got) = rx.try_recv() {
                        break got;
                    }
                    assert!(t0.elapsed() < Duration::from_secs(2), "no frame handled");
                    tokio::time::sleep(Duration::from_millis(2)).await;
                }
            });
            if simulated {
                assert_eq!(id, runtime_thread);
            } else {
                assert_ne!(id, runtime_thread);
                assert_eq!(name.as_deref(), Some("udp-rx"));
            }
        }
    }

    #[tokio::test]
    async fn udpin_replies_to_the_last_sender() {
        let (h, _rx) = collector();
        let link = Link::open(&parse("udpin:127.0.0.1:0"), h).await.unwrap();
        let addr = link.local_addr().unwrap();
        // Before any datagram, there is nobody to send to.
        assert_eq!(link.tx().send(&heartbeat_bytes()).unwrap(), Sent::Dropped);
        let peer = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        peer.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        peer.send_to(&heartbeat_bytes(), addr).unwrap();
        let t0 = Instant::now();
        while link.stats().rx_frames == 0 {
            assert!(t0.elapsed() < Duration::from_secs(2));
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        assert_eq!(link.tx().send(&heartbeat_bytes()).unwrap(), Sent::Written);
        let mut buf = [0u8; 512];
        let (n, from) = peer.recv_from(&mut buf).unwrap();
        assert_eq!(from, addr);
        assert_eq!(&buf[..n], &heartbeat_bytes()[..]);
    }

    /// Only a frame the handler calls the peer's makes its sender the reply
    /// address: garbage and other systems' frames are counted and ignored.
    #[tokio::test]
    async fn udpin_follows_only_the_peer_the_handler_names() {
        let handler: FrameHandler = Box::new(|f, _| Handled {
            urgent: false,
            from_peer: f.header.system_id == 1 && f.header.component_id == 1,
        });
        let link = Link::open(&parse("udpin:127.0.0.1:0"), handler).await.unwrap();
        let addr = link.local_addr().unwrap();
        let stranger = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        stranger.set_read_timeout(Some(Duration::from_millis(300))).unwrap();
        let other_system = {
            use ::mavlink::dialects::common::*;
            crate::codec::mavlink::encode(
                ::mavlink::MavlinkVersion::V2,
                ::mavlink::MavHeader {
                    sequence: 0,
                    system_id: 42,
                    component_id: 1,
                },
                &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
            )
        };
        stranger.send_to(b"not mavlink at all", addr).unwrap();
        stranger.send_to(&other_system, addr).unwrap();
        let t0 = Instant::now();
        while link.stats().rx_foreign < 2 {
            assert!(t0.elapsed() < Duration::from_secs(2), "{:?}", link.stats());
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        assert_eq!(link.tx().send(&heartbeat_bytes()).unwrap(), Sent::Dropped, "adopted a stranger");
        let autopilot = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        autopilot.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        autopilot.send_to(&heartbeat_bytes(), addr).unwrap();
        while link.tx().send(&heartbeat_bytes()).unwrap() != Sent::Written {
            assert!(t0.elapsed() < Duration::from_secs(2));
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let mut buf = [0u8; 512];
        assert!(autopilot.recv_from(&mut buf).is_ok(), "the autopilot got nothing");
        // The stranger speaking again does not take the link back.
        stranger.send_to(&other_system, addr).unwrap();
        stranger.send_to(b"garbage", addr).unwrap();
        while link.stats().rx_foreign < 4 {
            assert!(t0.elapsed() < Duration::from_secs(2));
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        link.tx().send(&heartbeat_bytes()).unwrap();
        assert!(autopilot.recv_from(&mut buf).is_ok());
        assert!(stranger.recv_from(&mut buf).is_err(), "the stranger was answered");
    }

    /// A tcpin client that sends nothing from the autopilot is dropped
    /// after [`TCP_VET`] and hears nothing meanwhile; the autopilot
    /// connecting next gets the link.
    #[tokio::test]
    async fn tcpin_drops_a_client_that_is_not_the_autopilot() {
        let handler: FrameHandler = Box::new(|f, _| Handled {
            urgent: false,
            from_peer: f.header.system_id == 1 && f.header.component_id == 1,
        });
        let link = Link::open(&parse("tcpin:127.0.0.1:0"), handler).await.unwrap();
        let addr = link.local_addr().unwrap();
        let mut stranger = TcpStream::connect(addr).await.unwrap();
        stranger.write_all(b"GET / HTTP/1.0\r\n\r\n").await.unwrap();
        let t0 = Instant::now();
        while link.stats().connects == 0 {
            assert!(t0.elapsed() < Duration::from_secs(2));
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        assert_eq!(
            link.tx().send(&heartbeat_bytes()).unwrap(),
            Sent::Dropped,
            "a stranger was written to"
        );
        let mut buf = [0u8; 64];
        let n = tokio::time::timeout(TCP_VET + Duration::from_secs(2), stranger.read(&mut buf))
            .await
            .expect("the stranger is dropped")
            .unwrap_or(0);
        assert_eq!(n, 0, "the stranger got bytes");
        assert!(t0.elapsed() >= TCP_VET - Duration::from_millis(100));
        let mut autopilot = TcpStream::connect(addr).await.unwrap();
        autopilot.write_all(&heartbeat_bytes()).await.unwrap();
        while link.tx().send(&heartbeat_bytes()).unwrap() != Sent::Written {
            assert!(t0.elapsed() < TCP_VET + Duration::from_secs(4));
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let mut got = vec![0u8; heartbeat_bytes().len()];
        autopilot.read_exact(&mut got).await.unwrap();
        assert_eq!(got, heartbeat_bytes());
        assert!(link.stats().rx_foreign >= 1);
    }

    async fn next_frame(rx: &std::sync::mpsc::Receiver<Frame>) -> Frame {
        let t0 = Instant::now();
        loop {
            if let Ok(f) = rx.try_recv() {
                return f;
            }
            assert!(t0.elapsed() < Duration::from_secs(2), "no frame within 2 s");
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    #[tokio::test]
    async fn tcpout_reconnects_after_the_server_drops_it() {
        let server = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = server.local_addr().unwrap();
        let (h, rx) = collector();
        let link = Link::open(&LinkUrl::TcpOut(addr), h).await.unwrap();
        for round in 0..2 {
            let (mut s, _) = server.accept().await.unwrap();
            s.write_all(&heartbeat_bytes()).await.unwrap();
            let got = next_frame(&rx).await;
            assert!(matches!(got.message, ::mavlink::dialects::common::MavMessage::HEARTBEAT(_)));
            // And the other way.
            let t0 = Instant::now();
            while link.tx().send(&heartbeat_bytes()).unwrap() != Sent::Written {
                assert!(t0.elapsed() < Duration::from_secs(2), "round {round}");
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            let mut buf = vec![0u8; heartbeat_bytes().len()];
            s.read_exact(&mut buf).await.unwrap();
            assert_eq!(buf, heartbeat_bytes());
            drop(s);
        }
        assert!(link.stats().connects >= 2);
    }
}
