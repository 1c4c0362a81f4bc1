//! AR.Drone 2.0 backend: the client (this file) and the vehicle the
//! runtime flies ([`vehicle`]: the client plus an external pose stream).
//!
//! - an AT sender task that owns the command socket and the sequence
//!   counter and sends `AT*REF` + `AT*PCMD` every 30 ms whatever the control
//!   rate (the drone hovers after 2 s without a command), plus one-shot
//!   commands (FTRIM, CONFIG_IDS + CONFIG, CTRL, COMWDG) as soon as they
//!   are queued;
//! - a navdata receiver task that starts the stream (4 bytes to 5554),
//!   re-requests it when it stalls, drops out-of-order datagrams and
//!   publishes each decoded one with its arrival instant on a watch;
//! - the bootstrap: navdata, then (multiconfig) the session, profile and
//!   application ids, then `general:navdata_demo`, each acknowledged
//!   through state bit 6 and cleared with `AT*CTRL=seq,5,0`.
//!
//! The paper's command goes through [`pcmd_from_paper`] (pitch = -u_x,
//! roll = -u_y, gaz = u_z, yaw = -u_psi, clamped, NaN sent as 0).

pub mod dead_reckoning;
pub mod pose;
mod seam;
pub mod vehicle;

pub use vehicle::{ArDroneVehicle, ArStatusWatch};

use crate::codec::ardrone::at::CTRL_ACK_CONTROL_MODE;
use crate::codec::ardrone::{
    ctrl_state, encode_datagram, parse_navdata, pcmd_from_paper, state_bits, AtCommand, AtKind, Navdata, PaperDemo, Pcmd, AT_PORT,
    NAVDATA_PORT, REF_CONSTANT_BITS, REF_EMERGENCY, REF_TAKEOFF,
};
use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, watch};
use tokio::time::{Instant, MissedTickBehavior};

/// The SDK's command period.
pub const COMMAND_PERIOD: Duration = Duration::from_millis(30);
/// Datagrams sent with the emergency bit set, so that one loss does not hide the edge.
pub const EMERGENCY_SENDS: u32 = 5;

/// Multiconfig ids (8 hex digits each in the SDK).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigIds {
    pub session: String,
    pub profile: String,
    pub application: String,
}

#[derive(Debug, Clone)]
pub struct ClientConfig {
    pub at_addr: SocketAddr,
    pub navdata_addr: SocketAddr,
    pub command_period: Duration,
    /// `general:navdata_demo`: demo (~15 Hz) or full (~200 Hz) navdata.
    pub navdata_demo: bool,
    /// Multiconfig ids to claim before configuring; `None` = single config.
    pub ids: Option<ConfigIds>,
    /// How long the first navdata and each config acknowledgement may take.
    pub timeout: Duration,
}

impl ClientConfig {
    /// The drone at `host` on its standard ports, demo navdata, no multiconfig.
    pub fn new(host: IpAddr) -> ClientConfig {
        ClientConfig {
            at_addr: SocketAddr::new(host, AT_PORT),
            navdata_addr: SocketAddr::new(host, NAVDATA_PORT),
            command_period: COMMAND_PERIOD,
            navdata_demo: true,
            ids: None,
            timeout: Duration::from_secs(5),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("AR.Drone socket: {0}")]
    Io(#[from] std::io::Error),
    #[error("AR.Drone: no {what} within {timeout:?}")]
    Timeout { what: String, timeout: Duration },
    #[error("AR.Drone client stopped")]
    Closed,
    #[error("AR.Drone: {0}")]
    Encode(#[from] crate::codec::ardrone::AtError),
}

/// One decoded navdata datagram and when it arrived.
#[derive(Debug, Clone)]
pub struct NavdataSample {
    pub navdata: Navdata,
    pub received: Instant,
}

impl NavdataSample {
    /// The control state (high half of the demo option's word), if sent.
    pub fn control_state(&self) -> Option<u32> {
        self.navdata.demo.map(|d| ctrl_state::major(d.ctrl_state))
    }

    /// Altitude, heading and body velocity in the paper's frames; `None`
    /// without a demo option or with a non-finite value in it.
    pub fn paper(&self) -> Option<PaperDemo> {
        self.navdata.demo.and_then(|d| d.paper())
    }
}

/// Counters of both tasks.
#[derive(Debug, Default)]
pub struct ClientStats {
    pub at_datagrams: AtomicU64,
    pub navdata: AtomicU64,
    pub navdata_errors: AtomicU64,
    pub navdata_out_of_order: AtomicU64,
    /// Navdata asked for again because the drone reported COM_LOST.
    pub navdata_requests: AtomicU64,
    pub send_errors: AtomicU64,
}

#[derive(Debug, Clone, Copy)]
struct Intent {
    takeoff: bool,
    emergency_sends: u32,
    pcmd: Pcmd,
}

pub struct ArDroneClient {
    config: ClientConfig,
    intent: Arc<Mutex<Intent>>,
    oneshot: mpsc::UnboundedSender<Vec<AtKind>>,
    navdata: watch::Receiver<Option<NavdataSample>>,
    stats: Arc<ClientStats>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

fn any_addr(like: &SocketAddr) -> SocketAddr {
    if like.is_ipv4() {
        SocketAddr::from(([0, 0, 0, 0], 0))
    } else {
        SocketAddr::from(([0u16; 8], 0))
    }
}

impl ArDroneClient {
    /// Opens both sockets and starts the sender and the receiver; no
    /// bootstrap yet (see [`ArDroneClient::connect`]).
    pub async fn start(config: ClientConfig) -> Result<ArDroneClient, ClientError> {
        let at = UdpSocket::bind(any_addr(&config.at_addr)).await?;
        at.connect(config.at_addr).await?;
        let nav = UdpSocket::bind(any_addr(&config.navdata_addr)).await?;
        nav.connect(config.navdata_addr).await?;
        let intent = Arc::new(Mutex::new(Intent {
            takeoff: false,
            emergency_sends: 0,
            pcmd: Pcmd::HOVER,
        }));
        let (oneshot, oneshot_rx) = mpsc::unbounded_channel();
        let (nav_tx, navdata) = watch::channel(None);
        let stats = Arc::new(ClientStats::default());
        let tasks = vec![
            tokio::spawn(send_loop(at, config.command_period, intent.clone(), oneshot_rx, stats.clone())),
            tokio::spawn(receive_loop(nav, nav_tx, oneshot.clone(), stats.clone())),
        ];
        Ok(ArDroneClient {
            config,
            intent,
            oneshot,
            navdata,
            stats,
            tasks,
        })
    }

    /// [`start`](Self::start), then [`bootstrap`](Self::bootstrap).
    pub async fn connect(config: ClientConfig) -> Result<ArDroneClient, ClientError> {
        let client = ArDroneClient::start(config).await?;
        client.bootstrap().await?;
        Ok(client)
    }

    /// The navdata bootstrap: first navdata, multiconfig ids if
    /// configured, `general:navdata_demo`, and navdata with options.
    pub async fn bootstrap(&self) -> Result<(), ClientError> {
        let client = self;
        client.wait_for("navdata", |_| true).await?;
        if let Some(ids) = client.config.ids.clone() {
            client.configure("custom:session_id", &ids.session).await?;
            client.configure("custom:profile_id", &ids.profile).await?;
            client.configure("custom:application_id", &ids.application).await?;
        }
        let demo = if client.config.navdata_demo { "TRUE" } else { "FALSE" };
        client.configure("general:navdata_demo", demo).await?;
        client
            .wait_for("navdata options after the bootstrap", |s| {
                !s.navdata.has(state_bits::NAVDATA_BOOTSTRAP) && s.navdata.demo.is_some()
            })
            .await?;
        Ok(())
    }

    /// The newest navdata and its arrival instant.
    pub fn navdata(&self) -> watch::Receiver<Option<NavdataSample>> {
        self.navdata.clone()
    }

    pub fn stats(&self) -> &ClientStats {
        &self.stats
    }

    /// Waits until a navdata datagram satisfies `pred`.
    pub async fn wait_for(&self, what: &str, pred: impl Fn(&NavdataSample) -> bool) -> Result<NavdataSample, ClientError> {
        let mut rx = self.navdata.clone();
        let timeout = self.config.timeout;
        let found = tokio::time::timeout(timeout, async {
            loop {
                if let Some(s) = rx.borrow_and_update().as_ref() {
                    if pred(s) {
                        return Ok(s.clone());
                    }
                }
                rx.changed().await.map_err(|_| ClientError::Closed)?;
            }
        })
        .await;
        match found {
            Ok(r) => r,
            Err(_) => Err(ClientError::Timeout {
                what: what.to_string(),
                timeout,
            }),
        }
    }

    fn queue(&self, cmds: Vec<AtKind>) -> Result<(), ClientError> {
        self.oneshot.send(cmds).map_err(|_| ClientError::Closed)
    }

    fn config_commands(&self, key: &str, value: &str) -> Vec<AtKind> {
        let mut cmds = Vec::new();
        if let Some(ids) = &self.config.ids {
            cmds.push(AtKind::ConfigIds {
                session: ids.session.clone(),
                profile: ids.profile.clone(),
                application: ids.application.clone(),
            });
        }
        cmds.push(AtKind::Config {
            key: key.to_string(),
            value: value.to_string(),
        });
        cmds
    }

    /// Sets one configuration key and waits for its acknowledgement (state
    /// bit 6), then clears it with `AT*CTRL=seq,5,0`. Resent every 250 ms
    /// while unanswered: UDP may lose it.
    pub async fn configure(&self, key: &str, value: &str) -> Result<(), ClientError> {
        let ctrl = vec![AtKind::Ctrl {
            mode: CTRL_ACK_CONTROL_MODE,
            arg: 0,
        }];
        // A stale ack from an earlier config would answer for this one.
        self.retry_until(ctrl.clone(), "a cleared config ack", |s| !s.navdata.has(state_bits::COMMAND_ACK))
            .await?;
        let cmds = self.config_commands(key, value);
        self.retry_until(cmds, &format!("ack of {key}={value}"), |s| s.navdata.has(state_bits::COMMAND_ACK))
            .await?;
        self.retry_until(ctrl, "a cleared config ack", |s| !s.navdata.has(state_bits::COMMAND_ACK))
            .await?;
        Ok(())
    }

    async fn retry_until(&self, cmds: Vec<AtKind>, what: &str, pred: impl Fn(&NavdataSample) -> bool) -> Result<(), ClientError> {
        let deadline = Instant::now() + self.config.timeout;
        let mut rx = self.navdata.clone();
        // Only navdata that arrives after the command was sent can answer it.
        rx.borrow_and_update();
        loop {
            self.queue(cmds.clone())?;
            let resend = Instant::now() + Duration::from_millis(250);
            loop {
                let wait_until = resend.min(deadline);
                match tokio::time::timeout_at(wait_until, rx.changed()).await {
                    Ok(Ok(())) => {
                        if rx.borrow_and_update().as_ref().is_some_and(&pred) {
                            return Ok(());
                        }
                    }
                    Ok(Err(_)) => return Err(ClientError::Closed),
                    Err(_) => break,
                }
            }
            if Instant::now() >= deadline {
                return Err(ClientError::Timeout {
                    what: what.to_string(),
                    timeout: self.config.timeout,
                });
            }
        }
    }

    fn with_intent(&self, f: impl FnOnce(&mut Intent)) {
        match self.intent.lock() {
            Ok(mut i) => f(&mut i),
            Err(p) => f(&mut p.into_inner()),
        }
    }

    /// `AT*FTRIM` (flat trim; the drone takes it on the ground only).
    pub fn flat_trim(&self) -> Result<(), ClientError> {
        self.queue(vec![AtKind::Ftrim])
    }

    /// Holds the take-off bit from the next command on; the drone climbs
    /// and hovers.
    pub fn take_off(&self) {
        self.with_intent(|i| {
            i.takeoff = true;
            i.pcmd = Pcmd::HOVER;
        });
    }

    /// Clears the take-off bit: the drone lands.
    pub fn land(&self) {
        self.with_intent(|i| {
            i.takeoff = false;
            i.pcmd = Pcmd::HOVER;
        });
    }

    /// A rising edge of the emergency bit: motors cut in flight, or an
    /// emergency latched on the ground is reset.
    pub fn emergency(&self) {
        self.with_intent(|i| {
            i.takeoff = false;
            i.pcmd = Pcmd::HOVER;
            i.emergency_sends = EMERGENCY_SENDS;
        });
    }

    /// The paper's command `u` (body x forward, y left, z up, yaw CCW;
    /// [-1, 1]), repeated every 30 ms until replaced.
    pub fn set_command(&self, u: [f64; 4]) {
        let p = pcmd_from_paper(u);
        self.with_intent(|i| i.pcmd = p);
    }

    /// Flag 0: the firmware holds position.
    pub fn hover(&self) {
        self.with_intent(|i| i.pcmd = Pcmd::HOVER);
    }

    /// Stops both tasks (the drone's watchdog then hovers it after 2 s).
    pub async fn shutdown(mut self) {
        for t in self.tasks.drain(..) {
            t.abort();
            let _ = t.await;
        }
    }
}

impl Drop for ArDroneClient {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

async fn send_loop(
    sock: UdpSocket,
    period: Duration,
    intent: Arc<Mutex<Intent>>,
    mut oneshot: mpsc::UnboundedReceiver<Vec<AtKind>>,
    stats: Arc<ClientStats>,
) {
    // 1 resets the drone's counter, whatever an earlier client left there.
    let mut seq: u32 = 1;
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(MissedTickBehavior::Delay);
    loop {
        let extra = tokio::select! {
            _ = tick.tick() => Vec::new(),
            m = oneshot.recv() => match m {
                Some(cmds) => cmds,
                None => return,
            },
        };
        let snapshot = {
            let mut guard = match intent.lock() {
                Ok(g) => g,
                Err(p) => p.into_inner(),
            };
            let i = *guard;
            if guard.emergency_sends > 0 {
                guard.emergency_sends -= 1;
            }
            i
        };
        let mut bits = REF_CONSTANT_BITS;
        if snapshot.takeoff {
            bits |= REF_TAKEOFF;
        }
        if snapshot.emergency_sends > 0 {
            bits |= REF_EMERGENCY;
        }
        // One-shots first: a FTRIM queued before take-off must reach the
        // drone while it is still on the ground.
        let mut kinds = extra;
        kinds.push(AtKind::Ref { bits });
        kinds.push(AtKind::Pcmd(snapshot.pcmd));
        let cmds: Vec<AtCommand> = kinds
            .into_iter()
            .map(|k| {
                let c = AtCommand::new(seq, k);
                // After a wrap, 1 resets the drone's counter.
                seq = seq.wrapping_add(1).max(1);
                c
            })
            .collect();
        match encode_datagram(&cmds) {
            Ok(bytes) => match sock.send(&bytes).await {
                Ok(_) => {
                    stats.at_datagrams.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    stats.send_errors.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!(%e, "AT send failed");
                }
            },
            Err(e) => tracing::warn!(%e, "AT commands not encodable, dropped"),
        }
    }
}

async fn receive_loop(
    sock: UdpSocket,
    tx: watch::Sender<Option<NavdataSample>>,
    oneshot: mpsc::UnboundedSender<Vec<AtKind>>,
    stats: Arc<ClientStats>,
) {
    const START: [u8; 4] = [1, 0, 0, 0];
    // Re-ask for navdata when none came for this long (the drone may have
    // missed the first request, or restarted).
    const STALL: Duration = Duration::from_millis(200);
    let mut buf = vec![0u8; 4096];
    let mut last_seq: Option<u32> = None;
    let mut last_rx = Instant::now();
    let mut watchdog_reported = false;
    let mut com_lost_reported = false;
    let _ = sock.send(&START).await;
    let mut last_request = Instant::now();
    loop {
        let r = tokio::time::timeout_at(last_rx + STALL, sock.recv(&mut buf)).await;
        let n = match r {
            Err(_) => {
                let _ = sock.send(&START).await;
                last_rx = Instant::now();
                last_request = last_rx;
                continue;
            }
            // ICMP "port unreachable" while the drone is not up yet.
            Ok(Err(e)) => {
                tracing::debug!(%e, "navdata receive error");
                tokio::time::sleep(Duration::from_millis(20)).await;
                continue;
            }
            Ok(Ok(n)) => n,
        };
        let received = Instant::now();
        match parse_navdata(&buf[..n]) {
            Ok(nav) => {
                // A sequence far below the last is a restarted drone, not a late datagram.
                let fresh = match last_seq {
                    None => true,
                    Some(last) => nav.sequence > last || last.wrapping_sub(nav.sequence) > 10_000,
                };
                if !fresh {
                    stats.navdata_out_of_order.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                last_seq = Some(nav.sequence);
                last_rx = received;
                stats.navdata.fetch_add(1, Ordering::Relaxed);
                // The SDK resets the communication watchdog with AT*COMWDG.
                let watchdog = nav.has(state_bits::COM_WATCHDOG);
                if watchdog && !watchdog_reported {
                    let _ = oneshot.send(vec![AtKind::Comwdg]);
                }
                watchdog_reported = watchdog;
                // COM_LOST: the drone saw the link go; the SDK's clients
                // ask for navdata again (Developer Guide, navdata state):
                // here as the bit rises, then at most once per stall
                // period while it stays up.
                let com_lost = nav.has(state_bits::COM_LOST);
                let rising = com_lost && !com_lost_reported;
                if rising {
                    tracing::warn!("navdata reports COM_LOST: asking for navdata again");
                }
                com_lost_reported = com_lost;
                if rising || (com_lost && received.duration_since(last_request) >= STALL) {
                    stats.navdata_requests.fetch_add(1, Ordering::Relaxed);
                    let _ = sock.send(&START).await;
                    last_request = received;
                }
                if tx.send(Some(NavdataSample { navdata: nav, received })).is_err() {
                    return;
                }
            }
            Err(e) => {
                stats.navdata_errors.fetch_add(1, Ordering::Relaxed);
                tracing::debug!(%e, "navdata refused");
            }
        }
    }
}
