//! The AR.Drone as the runtime's [`Vehicle`](crate::backend::Vehicle):
//! the AT/navdata client plus the external pose stream, fused.
//!
//! State published to the runtime, one per pose datagram (so the control
//! loop runs at the motion-capture rate, with the pose's arrival instant):
//! position and yaw from the pose stream (the drone has no position, and
//! its own heading drifts by degrees a minute), body velocity from the
//! newest navdata (the drone's optical-flow and IMU estimate, in the
//! paper's body frame), yaw rate from successive pose yaws. A pose with no
//! navdata younger than [`NAVDATA_FRESH`] is not published: the runtime
//! then sees stale telemetry and hovers, then lands or holds.
//!
//! The command: the paper's `u` (fractions of the firmware's full tilt,
//! climb rate and yaw rate) is the body velocity the runtime sends divided
//! by the configured full scale, mapped to PCMD by the codec (pitch = -u_x,
//! roll = -u_y, gaz = u_z, yaw = -u_psi); zero is the firmware's hover
//! (PCMD flag 0). The AT stream repeats the newest command every 30 ms.

use super::dead_reckoning::DeadReckoner;
use super::pose::pose_of;
use super::{ArDroneClient, ClientConfig, ClientError, NavdataSample};
use crate::backend::{BackendError, Command, FrameTap, ReadyOptions, StatusLine, TakeoffStyle, Telemetry, VehicleStatus};
use crate::codec::ardrone::{ctrl_state, state_bits};
use crate::config::companion::{ArDroneConnection, StopAction};
use crate::core::frames::{pose_from_ned, wrap_pi, Vec4};
use crate::core::model::VehicleState;
use crate::link::{FrameHandler, Handled, Link, LinkUrl};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// Navdata older than this does not vouch for a pose's velocity.
pub const NAVDATA_FRESH: Duration = Duration::from_millis(300);
/// The period of our HEARTBEAT on the pose link.
pub const POSE_LINK_HEARTBEAT: Duration = Duration::from_secs(1);
/// How long the take-off may take to reach the hover.
pub const TAKEOFF_TIMEOUT: Duration = Duration::from_secs(15);

/// Said when a flight starts without a pose stream.
pub const DEAD_RECKONING_WARNING: &str = "no pose stream (connection.pose_url): the pose is dead-reckoned from navdata \
     velocity and yaw, and its horizontal position drifts without bound (see README, AR.Drone)";

/// Counters of the pose stream.
#[derive(Debug, Default)]
pub struct PoseStats {
    pub poses: AtomicU64,
    /// Poses dropped for want of fresh navdata.
    pub without_navdata: AtomicU64,
    /// States dropped for a non-finite value.
    pub non_finite: AtomicU64,
}

/// The AR.Drone and its pose stream.
pub struct ArDroneVehicle {
    client: ArDroneClient,
    pose: PoseSource,
    telemetry: watch::Receiver<Option<Telemetry>>,
    /// We hold the take-off bit (the drone flies for us).
    takeoff: Arc<AtomicBool>,
    scale: [f64; 4],
    states: Arc<AtomicU64>,
    pub pose_stats: Arc<PoseStats>,
}

/// Where the pose comes from.
enum PoseSource {
    /// Motion capture (or any MAVLink pose) on a link, fused with navdata,
    /// with our HEARTBEAT going out on it (aborted on drop).
    Stream(Link, tokio::task::JoinHandle<()>),
    /// Navdata alone, integrated by a task (aborted on drop).
    DeadReckoning(tokio::task::JoinHandle<()>),
}

impl PoseSource {
    fn describe(&self) -> String {
        match self {
            PoseSource::Stream(link, _) => format!("the pose stream on {}", link.url()),
            PoseSource::DeadReckoning(_) => "dead reckoning from navdata".to_string(),
        }
    }
}

impl Drop for PoseSource {
    fn drop(&mut self) {
        match self {
            PoseSource::Stream(_, task) | PoseSource::DeadReckoning(task) => task.abort(),
        }
    }
}

/// Our HEARTBEAT on the pose link, once a second, as every MAVLink
/// component sends it. A pose source that serves whoever calls (the
/// emulator's `--mocap udpin:`, mavlink-router's UDP server endpoints)
/// learns from it where to stream; on `udpin:` it goes to the source once
/// one has spoken, and before that it is dropped.
async fn pose_link_heartbeat(tx: crate::link::LinkTx, tap: FrameTap) {
    let header = ::mavlink::MavHeader {
        system_id: 1,
        component_id: ::mavlink::dialects::common::MavComponent::MAV_COMP_ID_ONBOARD_COMPUTER as u8,
        sequence: 0,
    };
    let msg = crate::codec::mavlink::companion_heartbeat();
    let mut tick = tokio::time::interval(POSE_LINK_HEARTBEAT);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut sequence = 0u8;
    loop {
        tick.tick().await;
        let bytes = crate::codec::mavlink::encode(::mavlink::MavlinkVersion::V2, ::mavlink::MavHeader { sequence, ..header }, &msg);
        sequence = sequence.wrapping_add(1);
        match tx.send(&bytes) {
            Ok(crate::link::Sent::Written) => tap(&bytes),
            Ok(_) => {}
            Err(e) => tracing::debug!(error = %e, "pose link HEARTBEAT not sent"),
        }
    }
}

/// Publishes a dead-reckoned state for every fresh navdata sample.
async fn dead_reckon(
    mut nav: watch::Receiver<Option<NavdataSample>>,
    tx: watch::Sender<Option<Telemetry>>,
    states: Arc<AtomicU64>,
    stats: Arc<PoseStats>,
) {
    let start = crate::clock::now();
    let mut dr = DeadReckoner::new();
    while nav.changed().await.is_ok() {
        let Some((at, demo)) = nav
            .borrow_and_update()
            .as_ref()
            .and_then(|s| s.paper().map(|d| (s.received.into_std(), d)))
        else {
            continue;
        };
        let t = at.saturating_duration_since(start).as_secs_f64();
        let Some(state) = dr.update(t, &demo) else {
            stats.non_finite.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        stats.poses.fetch_add(1, Ordering::Relaxed);
        let seq = states.fetch_add(1, Ordering::Relaxed) + 1;
        tx.send_replace(Some(Telemetry {
            state,
            arrival: at,
            seq,
            time_boot_ms: at.saturating_duration_since(start).as_millis() as u32,
            reset_counter: None,
        }));
    }
}

/// The navdata watch seen as the seam's [`VehicleStatus`].
pub struct ArStatusWatch {
    nav: watch::Receiver<Option<NavdataSample>>,
    takeoff: Arc<AtomicBool>,
}

fn state_name(major: Option<u32>) -> &'static str {
    match major {
        Some(ctrl_state::LANDED) => "landed",
        Some(ctrl_state::FLYING) => "flying",
        Some(ctrl_state::HOVERING) => "hovering",
        Some(ctrl_state::TAKEOFF) => "taking off",
        Some(ctrl_state::LANDING) => "landing",
        Some(ctrl_state::GOTOFIX) => "go to fix",
        Some(ctrl_state::INIT) => "init",
        Some(_) => "other",
        None => "no demo navdata",
    }
}

/// The status a navdata datagram and our take-off intent make.
pub fn status_of(sample: Option<&NavdataSample>, takeoff_held: bool) -> VehicleStatus {
    let Some(s) = sample else {
        return VehicleStatus::default();
    };
    let flying = s.navdata.has(state_bits::FLYING);
    let emergency = s.navdata.has(state_bits::EMERGENCY);
    let major = s.control_state();
    let mode = if emergency {
        "emergency".to_string()
    } else {
        state_name(major).to_string()
    };
    VehicleStatus {
        heard: true,
        armed: flying || (takeoff_held && !emergency),
        in_control: takeoff_held && !emergency && (flying || major == Some(ctrl_state::TAKEOFF)),
        on_ground: !flying,
        mode,
        mode_changes_by_others: 0,
        last_mode_change_by_other: None,
        ..VehicleStatus::default()
    }
}

impl ArStatusWatch {
    pub fn current(&self) -> VehicleStatus {
        status_of(self.nav.borrow().as_ref(), self.takeoff.load(Ordering::Acquire))
    }

    pub async fn changed(&mut self) -> Result<(), BackendError> {
        self.nav.changed().await.map_err(|_| BackendError::Closed)
    }

    pub fn mark_seen(&mut self) {
        self.nav.borrow_and_update();
    }
}

/// Fuses each pose with the newest navdata (runs in the pose link's reader).
struct Fusion {
    nav: watch::Receiver<Option<NavdataSample>>,
    tx: watch::Sender<Option<Telemetry>>,
    tap: FrameTap,
    states: Arc<AtomicU64>,
    stats: Arc<PoseStats>,
    start: Instant,
    /// Previous pose: (time, psi) for the yaw rate.
    previous: Option<(f64, f64)>,
}

impl Fusion {
    fn on_frame(&mut self, f: crate::codec::mavlink::Frame, at: Instant) -> Handled {
        (self.tap)(&f.raw);
        let not_ours = Handled {
            urgent: false,
            from_peer: false,
        };
        let Some(p) = pose_of(&f.message) else { return not_ours };
        self.stats.poses.fetch_add(1, Ordering::Relaxed);
        // A pose makes its sender the stream's source, published or not.
        let not_published = Handled {
            urgent: false,
            from_peer: true,
        };
        let pose = pose_from_ned(p.p_ned, p.yaw_ned);
        // The source's clock when it has one: network jitter stays out of dt.
        let t = if p.time_us > 0 {
            p.time_us as f64 * 1e-6
        } else {
            at.saturating_duration_since(self.start).as_secs_f64()
        };
        let yaw_rate = match self.previous {
            Some((t0, psi0)) if t > t0 && t - t0 < 0.5 => wrap_pi(pose[3] - psi0) / (t - t0),
            _ => 0.0,
        };
        self.previous = Some((t, pose[3]));
        let vel = {
            let nav = self.nav.borrow();
            nav.as_ref()
                .filter(|s| at.saturating_duration_since(s.received.into_std()) <= NAVDATA_FRESH)
                .and_then(|s| s.paper())
                .map(|d| d.vel_body_mps)
        };
        let Some(v) = vel else {
            self.stats.without_navdata.fetch_add(1, Ordering::Relaxed);
            return not_published;
        };
        let state = VehicleState {
            pose,
            vel_body: Vec4::new(v[0], v[1], v[2], yaw_rate),
        };
        if !state.is_finite() {
            self.stats.non_finite.fetch_add(1, Ordering::Relaxed);
            return not_published;
        }
        let seq = self.states.fetch_add(1, Ordering::Relaxed) + 1;
        self.tx.send_replace(Some(Telemetry {
            state,
            arrival: at,
            seq,
            // Wraps like an autopilot's time_boot_ms (the runtime takes differences).
            time_boot_ms: if p.time_us > 0 {
                (p.time_us / 1000) as u32
            } else {
                at.saturating_duration_since(self.start).as_millis() as u32
            },
            reset_counter: None,
        }));
        Handled {
            urgent: true,
            from_peer: true,
        }
    }
}

impl ArDroneVehicle {
    /// Open the AT and navdata sockets (the AT stream starts: landed,
    /// hover) and the pose stream's socket, or without one start dead
    /// reckoning from navdata; no bootstrap yet.
    pub async fn connect(
        conn: &ArDroneConnection,
        pose_url: Option<&LinkUrl>,
        scale: [f64; 4],
        tap: FrameTap,
    ) -> Result<ArDroneVehicle, BackendError> {
        let mut config = ClientConfig::new(conn.host);
        config.at_addr.set_port(conn.at_port);
        config.navdata_addr.set_port(conn.navdata_port);
        config.navdata_demo = conn.navdata_demo;
        let client = ArDroneClient::start(config).await?;
        let (tx, telemetry) = watch::channel(None);
        let states = Arc::new(AtomicU64::new(0));
        let pose_stats = Arc::new(PoseStats::default());
        let pose = match pose_url {
            Some(url) => {
                let hello_tap = tap.clone();
                let mut fusion = Fusion {
                    nav: client.navdata(),
                    tx,
                    tap,
                    states: states.clone(),
                    stats: pose_stats.clone(),
                    start: crate::clock::now(),
                    previous: None,
                };
                let handler: FrameHandler = Box::new(move |f, at| fusion.on_frame(f, at));
                let link = Link::open(url, handler).await?;
                let hello = tokio::spawn(pose_link_heartbeat(link.tx(), hello_tap));
                PoseSource::Stream(link, hello)
            }
            None => PoseSource::DeadReckoning(tokio::spawn(dead_reckon(client.navdata(), tx, states.clone(), pose_stats.clone()))),
        };
        Ok(ArDroneVehicle {
            client,
            pose,
            telemetry,
            takeoff: Arc::new(AtomicBool::new(false)),
            scale,
            states,
            pose_stats,
        })
    }

    pub fn client(&self) -> &ArDroneClient {
        &self.client
    }

    pub fn telemetry(&self) -> watch::Receiver<Option<Telemetry>> {
        self.telemetry.clone()
    }

    pub fn status_watch(&self) -> ArStatusWatch {
        ArStatusWatch {
            nav: self.client.navdata(),
            takeoff: self.takeoff.clone(),
        }
    }

    pub fn states_received(&self) -> u64 {
        self.states.load(Ordering::Relaxed)
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        match &self.pose {
            PoseSource::Stream(link, _) => link.local_addr(),
            PoseSource::DeadReckoning(_) => None,
        }
    }

    pub fn takeoff_style(&self) -> TakeoffStyle {
        TakeoffStyle::OwnHover
    }

    /// The navdata bootstrap, then the first fused state; a status line every 5 s.
    pub async fn wait_ready(&self, opts: ReadyOptions, say: StatusLine<'_>) -> Result<Telemetry, BackendError> {
        let start = crate::clock::now();
        let expired = || opts.timeout.is_some_and(|t| crate::clock::since(start) >= t);
        say("waiting for the AR.Drone's navdata");
        loop {
            match self.client.bootstrap().await {
                Ok(()) => break,
                Err(ClientError::Timeout { what, .. }) if !expired() => say(&format!(
                    "still waiting for the AR.Drone ({what}; {:.0} s)",
                    crate::clock::since(start).as_secs_f64()
                )),
                Err(e) => return Err(e.into()),
            }
        }
        let battery = self
            .client
            .navdata()
            .borrow()
            .as_ref()
            .and_then(|s| s.navdata.demo.map(|d| d.battery_percent));
        say(&format!(
            "AR.Drone navdata up ({}, battery {} %)",
            self.status_watch().current().mode,
            battery.map_or("?".to_string(), |b| b.to_string())
        ));
        if let PoseSource::DeadReckoning(_) = self.pose {
            say(DEAD_RECKONING_WARNING);
        }
        say(&format!("waiting for {}", self.pose.describe()));
        let mut telemetry = self.telemetry.clone();
        loop {
            if let Some(t) = *telemetry.borrow_and_update() {
                say(&format!("first state from {}", self.pose.describe()));
                return Ok(t);
            }
            if expired() {
                return Err(BackendError::Timeout {
                    after: opts.timeout.unwrap_or_default(),
                    what: format!("a state from {} with fresh navdata", self.pose.describe()),
                });
            }
            match tokio::time::timeout(Duration::from_secs(5), telemetry.changed()).await {
                Ok(Ok(())) => {}
                Ok(Err(_)) => return Err(BackendError::Closed),
                Err(_) => say(&format!(
                    "no state yet from {} ({} poses without fresh navdata)",
                    self.pose.describe(),
                    self.pose_stats.without_navdata.load(Ordering::Relaxed)
                )),
            }
        }
    }

    /// Flat trim on the ground (the drone ignores it in flight).
    pub async fn take_control(&self) -> Result<String, BackendError> {
        let status = self.status_watch().current();
        if status.on_ground {
            self.client.flat_trim()?;
            return Ok(format!("{} (flat trim)", status.mode));
        }
        Ok(status.mode)
    }

    /// Nothing to arm: the take-off starts the motors.
    pub async fn arm(&self) -> Result<(), BackendError> {
        Ok(())
    }

    pub async fn wait_armed(&self) -> Result<(), BackendError> {
        Ok(())
    }

    /// The take-off bit, held; waits until the drone hovers.
    pub async fn take_off(&self, _height_m: f64) -> Result<bool, BackendError> {
        self.takeoff.store(true, Ordering::Release);
        self.client.take_off();
        self.wait_navdata(TAKEOFF_TIMEOUT, "the hover after take-off", |s| {
            s.navdata.has(state_bits::FLYING) && matches!(s.control_state(), Some(ctrl_state::HOVERING) | Some(ctrl_state::FLYING))
        })
        .await?;
        Ok(true)
    }

    /// Hold: the firmware's hover (PCMD flag 0); land: the take-off bit cleared.
    pub async fn request_stop(&self, action: StopAction) -> Result<(), BackendError> {
        match action {
            StopAction::Hold => self.client.hover(),
            StopAction::Land => {
                self.takeoff.store(false, Ordering::Release);
                self.client.land();
            }
        }
        Ok(())
    }

    pub async fn wait_stop(&self, action: StopAction) -> Result<String, BackendError> {
        if action == StopAction::Land {
            self.wait_navdata(Duration::from_secs(3), "the landing to begin", |s| {
                !s.navdata.has(state_bits::FLYING) || matches!(s.control_state(), Some(ctrl_state::LANDING) | Some(ctrl_state::LANDED))
            })
            .await?;
        }
        Ok(match action {
            StopAction::Hold => "hover (flag 0)".into(),
            StopAction::Land => self.status_watch().current().mode,
        })
    }

    pub async fn wait_landed(&self, timeout: Duration) -> Result<VehicleStatus, BackendError> {
        self.wait_navdata(timeout, "touchdown", |s| !s.navdata.has(state_bits::FLYING))
            .await?;
        Ok(self.status_watch().current())
    }

    /// Nothing to disarm: the motors stop on touchdown.
    pub async fn disarm(&self) -> Result<(), BackendError> {
        Ok(())
    }

    /// The emergency bit's rising edge: motors cut. Returns once the
    /// datagrams carrying it are out (the process may exit right after).
    pub async fn emergency(&self) -> Result<(), BackendError> {
        self.takeoff.store(false, Ordering::Release);
        let before = self.client.stats().at_datagrams.load(Ordering::Relaxed);
        self.client.emergency();
        let sent = tokio::time::timeout(Duration::from_secs(1), async {
            while self.client.stats().at_datagrams.load(Ordering::Relaxed) < before + u64::from(super::EMERGENCY_SENDS) {
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        })
        .await;
        sent.map_err(|_| BackendError::Timeout {
            after: Duration::from_secs(1),
            what: "the emergency datagrams to go out".into(),
        })
    }

    /// `u = v / scale` as PCMD (clamped to [-1, 1] by the codec).
    pub fn send_command(&self, cmd: &Command) -> Result<Option<Instant>, BackendError> {
        let u: [f64; 4] = std::array::from_fn(|i| cmd.v_body[i] / self.scale[i]);
        self.client.set_command(u);
        Ok(Some(crate::clock::now()))
    }

    pub fn send_hover(&self, _psi: f64, _time_boot_ms: u32) -> Result<Option<Instant>, BackendError> {
        self.client.hover();
        Ok(Some(crate::clock::now()))
    }

    async fn wait_navdata(&self, timeout: Duration, what: &str, pred: impl Fn(&NavdataSample) -> bool) -> Result<(), BackendError> {
        let mut rx = self.client.navdata();
        let found = tokio::time::timeout(timeout, async {
            loop {
                if rx.borrow_and_update().as_ref().is_some_and(&pred) {
                    return Ok(());
                }
                rx.changed().await.map_err(|_| BackendError::Closed)?;
            }
        })
        .await;
        found.unwrap_or_else(|_| {
            Err(BackendError::Timeout {
                after: timeout,
                what: what.to_string(),
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::ardrone::{DemoOption, Navdata};

    fn sample(state: u32, major: u32) -> NavdataSample {
        NavdataSample {
            navdata: Navdata {
                state,
                demo: Some(DemoOption {
                    ctrl_state: ctrl_state::word(major),
                    ..Default::default()
                }),
                ..Default::default()
            },
            received: tokio::time::Instant::now(),
        }
    }

    fn mocap_frame(time_usec: u64, x: f32, yaw_ned: f32) -> crate::codec::mavlink::Frame {
        use ::mavlink::dialects::common::{MavMessage, ATT_POS_MOCAP_DATA};
        let (s, c) = (yaw_ned * 0.5).sin_cos();
        let msg = MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
            time_usec,
            q: [c, 0.0, 0.0, s],
            x,
            ..Default::default()
        });
        let header = ::mavlink::MavHeader {
            system_id: 1,
            component_id: 197,
            sequence: 0,
        };
        let raw = crate::codec::mavlink::encode(::mavlink::MavlinkVersion::V2, header, &msg);
        let mut d = crate::codec::mavlink::FrameDecoder::new();
        d.push(&raw);
        d.next_frame().expect("a frame")
    }

    #[tokio::test]
    async fn each_pose_is_fused_with_fresh_navdata_or_not_published() {
        let (nav_tx, nav) = watch::channel(None);
        let (tx, telemetry) = watch::channel(None);
        let stats = Arc::new(PoseStats::default());
        let mut fusion = Fusion {
            nav,
            tx,
            tap: Arc::new(|_| {}),
            states: Arc::new(AtomicU64::new(0)),
            stats: stats.clone(),
            start: Instant::now(),
            previous: None,
        };
        // No navdata yet: the pose names its source but is not published.
        let h = fusion.on_frame(mocap_frame(1_000_000, 1.0, 0.0), Instant::now());
        assert!(h.from_peer && !h.urgent);
        assert!(telemetry.borrow().is_none());
        assert_eq!(stats.without_navdata.load(Ordering::Relaxed), 1);
        // Navdata: forward 0.5 m/s (mm/s in the demo option).
        let mut s = sample(state_bits::FLYING, ctrl_state::FLYING);
        if let Some(d) = s.navdata.demo.as_mut() {
            d.vx_mmps = 500.0;
        }
        nav_tx.send_replace(Some(s));
        // 0.1 s later (source clock) the NED yaw is 0.05 rad more: CCW rate -0.5 rad/s.
        assert!(fusion.on_frame(mocap_frame(1_100_000, 2.0, 0.05), Instant::now()).urgent);
        let t = telemetry.borrow().expect("published");
        // NED x north is ENU y; NED yaw 0.05 is paper psi pi/2 - 0.05.
        assert!((t.state.pose[1] - 2.0).abs() < 1e-6);
        assert!((t.state.pose[3] - (std::f64::consts::FRAC_PI_2 - 0.05)).abs() < 1e-5);
        assert!((t.state.vel_body[0] - 0.5).abs() < 1e-9);
        assert!((t.state.vel_body[3] + 0.5).abs() < 1e-3, "{}", t.state.vel_body[3]);
        assert_eq!((t.seq, t.time_boot_ms), (1, 1100));
        // Navdata older than NAVDATA_FRESH no longer vouches for the velocity.
        let late = Instant::now() + NAVDATA_FRESH + Duration::from_millis(50);
        assert!(!fusion.on_frame(mocap_frame(1_200_000, 2.0, 0.05), late).urgent);
        assert_eq!(telemetry.borrow().unwrap().seq, 1);
        assert_eq!(stats.without_navdata.load(Ordering::Relaxed), 2);
    }

    #[test]
    fn status_follows_the_flying_bit_our_take_off_and_the_emergency() {
        assert!(!status_of(None, true).heard);
        let landed = status_of(Some(&sample(0, ctrl_state::LANDED)), false);
        assert!(landed.heard && landed.on_ground && !landed.armed && !landed.in_control);
        assert_eq!(landed.mode, "landed");
        // Taking off at our request: ours before the flying bit.
        let rising = status_of(Some(&sample(0, ctrl_state::TAKEOFF)), true);
        assert!(rising.armed && rising.in_control);
        let hovering = status_of(Some(&sample(state_bits::FLYING, ctrl_state::HOVERING)), true);
        assert!(hovering.in_control && !hovering.on_ground);
        // Flying without our take-off bit (another client's): not ours.
        assert!(!status_of(Some(&sample(state_bits::FLYING, ctrl_state::FLYING)), false).in_control);
        let cut = status_of(Some(&sample(state_bits::FLYING | state_bits::EMERGENCY, ctrl_state::FLYING)), true);
        assert!(!cut.in_control);
        assert_eq!(cut.mode, "emergency");
    }
}
