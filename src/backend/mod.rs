//! The vehicle seam: the traits the runtime drives, whatever the wire.
//!
//! [`Vehicle`] is what the bridge's control loop and sequencer hold (as
//! `Arc<dyn Vehicle>`), made of capabilities:
//! - [`PoseSource`]: a telemetry watch in the paper's frame with the
//!   instant each state arrived, the hook that hands each state to the
//!   control step where it is received, and a status watch
//!   ([`StatusWatch`], [`VehicleStatus`]);
//! - [`SetpointSink`]: the velocity command in the paper's body frame
//!   ([`Command`]) and the hover, never waiting;
//! - [`ModeControl`]: the steps of a flight (wait until ready, take
//!   control, arm, take off, hold, land, disarm, emergency);
//! - [`RawFramePort`] (optional, [`Vehicle::raw_frames`]): the link's
//!   frames as bytes, for the ground-station router that shares it.
//!
//! The runtime imports no wire type. Adding a vehicle: a folder under
//! `backend/` whose type implements these traits, and a line in
//! [`connect`]. Implementations, one folder each:
//! - [`mavlink`]: PX4 and ArduPilot (the MAVLink client, mode numbers,
//!   COMMAND_ACK, SET_POSITION_TARGET_LOCAL_NED);
//! - [`ardrone`]: the Parrot AR.Drone 2.0 (AT commands every 30 ms,
//!   navdata, an external pose stream).

pub mod ardrone;
pub mod mavlink;

use crate::config::companion::{CompanionConfig, StopAction};
use crate::core::frames::Vec4;
use crate::core::model::VehicleState;
use crate::link::LinkError;
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// Why a backend operation failed.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The vehicle never answered the command (MAVLink: no COMMAND_ACK).
    #[error("{command}: no answer from the vehicle after {attempts} attempts (no COMMAND_ACK)")]
    NoAnswer { command: String, attempts: u32 },
    #[error("{command}: refused by the autopilot ({result})")]
    Refused {
        command: String,
        result: String,
        /// The vehicle says "not yet" (PX4's TEMPORARILY_REJECTED while its
        /// estimator settles, ArduPilot's failing "PreArm:" checks): the
        /// same command may be accepted later.
        not_ready: bool,
    },
    #[error("timed out after {:.1} s waiting for {what}", .after.as_secs_f64())]
    Timeout { after: Duration, what: String },
    #[error("the link's receiver stopped")]
    Closed,
    #[error(transparent)]
    ArDrone(#[from] ardrone::ClientError),
    #[error("{0}")]
    Unsupported(String),
}

/// The newest state in the paper's frame, with the instant its bytes arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Telemetry {
    pub state: VehicleState,
    pub arrival: Instant,
    /// Count of states published so far (1 for the first).
    pub seq: u64,
    /// The source's own clock for the state, ms (autopilot `time_boot_ms`,
    /// motion-capture time stamp): the control step's dt comes from it.
    pub time_boot_ms: u32,
    /// The estimator's own count of its resets (PX4's ODOMETRY
    /// `reset_counter`), when the vehicle reports one: a change means the
    /// position estimate may have stepped without the vehicle moving.
    pub reset_counter: Option<u8>,
}

/// The simulator's ground truth of the vehicle (a SITL only: PX4 SIH's
/// HIL_STATE_QUATERNION, ArduPilot's SIM_STATE), in the paper's frame and
/// the local frame of the autopilot's own position estimate, with the
/// instant it arrived: the simulator's stamps are not on the vehicle's
/// clock (PX4 sends 0), so it is aligned with a state by arrival.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// x, y, z (ENU, m) and psi (rad, CCW from east).
    pub pose: Vec4,
    /// World velocity (ENU, m/s).
    pub vel_world: [f64; 3],
    pub arrival: Instant,
    /// Count of truths published so far (1 for the first).
    pub seq: u64,
}

/// Called with each new state in the receive path itself (the link's
/// receive thread), right after it is published: the control loop's hot
/// path (`bridge`), which steps and answers it there. It must not block.
pub type StateHook = Box<dyn FnMut(&Telemetry) + Send>;

/// Sees every frame in and out (raw bytes), e.g. to write a `.tlog`.
pub type FrameTap = Arc<dyn Fn(&[u8]) + Send + Sync>;

/// Progress messages for a human (status lines while waiting).
pub type StatusLine<'a> = &'a (dyn Fn(&str) + Send + Sync);

/// What the runtime knows of the vehicle, whatever the wire.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VehicleStatus {
    /// The vehicle has been heard at all (a HEARTBEAT, a navdata datagram).
    pub heard: bool,
    /// Motors armed (MAVLink) or flying / taking off (AR.Drone).
    pub armed: bool,
    /// Our commands fly it (OFFBOARD, GUIDED; an AR.Drone flying without emergency).
    pub in_control: bool,
    /// Touched down.
    pub on_ground: bool,
    /// Human name of the flight mode or control state.
    pub mode: String,
    /// Mode changes someone else (a pilot, a ground station) made the
    /// vehicle accept, as far as this link sees them.
    pub mode_changes_by_others: u64,
    /// What the last of them was, for the failsafe's message.
    pub last_mode_change_by_other: Option<String>,
    /// Why the position estimate cannot be flown on now (the GNSS fix
    /// lost in flight, the estimator reporting no horizontal position), or
    /// `None` while it can; with the instant it was seen.
    pub position_invalid: Option<(String, Instant)>,
    /// Autopilot reboots seen (its clock went back; its HEARTBEAT came back
    /// after a silence with the vehicle disarmed), and what showed the last.
    pub reboots: u64,
    pub last_reboot: Option<String>,
    /// When the vehicle's last HEARTBEAT came (MAVLink; `None` elsewhere).
    pub last_heartbeat: Option<Instant>,
    /// In the mode the bridge's `hold` / `land` stop asks for.
    pub holding: bool,
    pub landing: bool,
}

impl VehicleStatus {
    /// In the mode `action` asks for.
    pub fn in_stop_mode(&self, action: StopAction) -> bool {
        match action {
            StopAction::Hold => self.holding,
            StopAction::Land => self.landing,
        }
    }
}

/// A velocity command in the paper's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Body velocity (FLU: forward, left, up, m/s; yaw rate CCW, rad/s);
    /// every value finite (the runtime checks).
    pub v_body: Vec4,
    pub extras: SetpointExtras,
    /// Heading of the state the command was computed from (rad, CCW from east).
    pub psi: f64,
    /// The state's own clock, ms.
    pub time_boot_ms: u32,
}

/// What a setpoint may carry besides velocity: an acceleration feed-forward
/// (world ENU, m/s^2) and a position/yaw target (world ENU, the autopilot case).
/// A vehicle that cannot take them ignores them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SetpointExtras {
    pub acc_world: Option<[f64; 3]>,
    pub position: Option<Vec4>,
}

/// How a vehicle gets off the ground.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TakeoffStyle {
    /// The setpoints climb (PX4); the control mode needs a setpoint stream first.
    Setpoints,
    /// A take-off command to a height, silent until it is reached (ArduPilot).
    ToHeight,
    /// A take-off command to the vehicle's own hover height, which
    /// [`Vehicle::take_off`] waits for (AR.Drone).
    OwnHover,
}

/// Rates and patience of [`Vehicle::wait_ready`].
#[derive(Debug, Clone, Copy)]
pub struct ReadyOptions {
    /// `None` = wait forever.
    pub timeout: Option<Duration>,
    pub position_hz: f64,
    pub attitude_hz: f64,
    pub mode_hz: f64,
}

/// A vehicle step under way; the traits return it boxed so that the
/// runtime can hold any vehicle as `dyn Vehicle`.
pub type BackendFuture<'a, T> = Pin<Box<dyn Future<Output = Result<T, BackendError>> + Send + 'a>>;

/// The status side of a vehicle, as a watch: what [`StatusWatch`] wraps.
pub trait StatusSource: Send + Sync {
    /// The status now.
    fn current(&self) -> VehicleStatus;
    /// Resolves when the status may have changed; `Err` when the vehicle is gone.
    fn changed(&mut self) -> BackendFuture<'_, ()>;
    /// Marks the current status seen.
    fn mark_seen(&mut self);
}

/// Status updates of a vehicle, as a watch.
pub struct StatusWatch(Box<dyn StatusSource>);

impl StatusWatch {
    pub fn new(source: impl StatusSource + 'static) -> StatusWatch {
        StatusWatch(Box::new(source))
    }

    /// The status now.
    pub fn current(&self) -> VehicleStatus {
        self.0.current()
    }

    /// Resolves when the status may have changed; `Err` when the vehicle is gone.
    pub async fn changed(&mut self) -> Result<(), BackendError> {
        self.0.changed().await
    }

    /// Marks the current status seen.
    pub fn mark_seen(&mut self) {
        self.0.mark_seen()
    }
}

/// What a vehicle offers the bridge, in the bridge's terms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Capabilities {
    /// It takes `u` as a velocity setpoint (an autopilot's velocity loop:
    /// u = +-1 is the full-scale speed); otherwise the paper's normalised
    /// command itself (the AR.Drone's tilt, climb and yaw rate).
    pub velocity_setpoints: bool,
    /// Its setpoints carry an acceleration feed-forward.
    pub acceleration_feedforward: bool,
    /// Its setpoints may carry a position target that its own position
    /// controller holds ([`SetpointExtras::position`]).
    pub position_setpoints: bool,
    /// It hands each new state to a hook where it is received
    /// ([`PoseSource::set_state_hook`]); otherwise states are only watched.
    pub state_hook: bool,
    /// It measures the link's round trip ([`Vehicle::link_rtt_ms`]).
    pub round_trip_time: bool,
    /// How it leaves the ground.
    pub takeoff: TakeoffStyle,
}

/// Where the vehicle's state comes from.
pub trait PoseSource: Send + Sync {
    /// The newest state and its arrival instant.
    fn telemetry(&self) -> watch::Receiver<Option<Telemetry>>;

    /// The newest ground truth, when the vehicle is a simulator that sends
    /// it (never set otherwise).
    fn truth(&self) -> watch::Receiver<Option<Truth>> {
        watch::channel(None).1
    }

    /// Install (or, with `None`, remove) the hook each new state is handed
    /// to where it is received. Returns whether this vehicle calls it; a
    /// vehicle that does not (the AR.Drone) has its states only watched.
    fn set_state_hook(&self, hook: Option<StateHook>) -> bool {
        drop(hook);
        false
    }

    fn status(&self) -> StatusWatch;

    fn current_status(&self) -> VehicleStatus {
        self.status().current()
    }

    /// States published so far.
    fn states_received(&self) -> u64;
}

/// Where the commands go; neither call waits.
pub trait SetpointSink: Send + Sync {
    /// Send one command now: the instant it was written, or `None` when
    /// the link dropped it.
    fn send_command(&self, cmd: &Command) -> Result<Option<Instant>, BackendError>;

    /// The command that holds the vehicle still (zero velocity; the
    /// AR.Drone's own hover).
    fn send_hover(&self, psi: f64, time_boot_ms: u32) -> Result<Option<Instant>, BackendError>;
}

/// The steps of a flight.
pub trait ModeControl: Send + Sync {
    /// Wait until the vehicle is heard and a state is published; a status
    /// line every 5 s while waiting.
    fn wait_ready<'a>(&'a self, opts: ReadyOptions, say: StatusLine<'a>) -> BackendFuture<'a, Telemetry>;

    /// Put the vehicle where our commands fly it; returns the mode's name.
    fn take_control(&self) -> BackendFuture<'_, String>;

    fn arm(&self) -> BackendFuture<'_, ()>;

    /// Wait (forever) until someone else arms it.
    fn wait_armed(&self) -> BackendFuture<'_, ()>;

    /// The vehicle's own take-off, if it has one. Returns whether one was commanded.
    fn take_off(&self, height_m: f64) -> BackendFuture<'_, bool>;

    /// Ask for HOLD or LAND (our commands stop counting once accepted).
    fn request_stop(&self, action: StopAction) -> BackendFuture<'_, ()>;

    /// Wait until the vehicle shows HOLD or LAND; returns the mode's name.
    fn wait_stop(&self, action: StopAction) -> BackendFuture<'_, String>;

    /// Wait until it has touched down (or disarmed).
    fn wait_landed(&self, timeout: Duration) -> BackendFuture<'_, VehicleStatus>;

    fn disarm(&self) -> BackendFuture<'_, ()>;

    /// Cut the motors now (the operator's second interrupt).
    fn emergency(&self) -> BackendFuture<'_, ()>;
}

/// A frame read on the vehicle's link, as bytes, for the ground-station
/// router: where it came from and where its header and payload say it goes.
#[derive(Debug, Clone, Copy)]
pub struct RawFrameIn<'a> {
    /// The whole frame, signature included.
    pub raw: &'a [u8],
    /// (system, component) of the sender.
    pub source: (u8, u8),
    pub msg_id: u32,
    /// (system, component) it is addressed to; `None` for a broadcast.
    pub target: Option<(u8, u8)>,
}

/// Called with every frame read on the vehicle's link, on the link's
/// receive path: it must not block.
pub type RawFrameObserver = Arc<dyn Fn(&RawFrameIn<'_>) + Send + Sync>;

/// The vehicle's link as frames of bytes: what the ground station routes
/// through. Only a vehicle whose link carries MAVLink offers it.
pub trait RawFramePort: Send + Sync {
    /// Every frame read from the vehicle's link goes to `observer` (`None` stops it).
    fn observe(&self, observer: Option<RawFrameObserver>);
    /// Write a frame to the vehicle as it is.
    fn send_raw(&self, raw: &[u8]) -> Result<(), BackendError>;
    /// The vehicle's system id, once heard.
    fn vehicle_system(&self) -> Option<u8>;
}

/// The vehicle the bridge flies: its capabilities and what it offers.
pub trait Vehicle: PoseSource + SetpointSink + ModeControl {
    /// What this vehicle offers the bridge; the bridge asks this instead
    /// of asking which kind of vehicle it is.
    fn capabilities(&self) -> Capabilities;

    /// Bound local address of the link (or of the pose stream).
    fn local_addr(&self) -> Option<SocketAddr>;

    /// Link round trips measured so far (ms; none where the link has no
    /// round-trip measure).
    fn link_rtt_ms(&self) -> Vec<f64> {
        Vec::new()
    }

    /// The link as raw frames, for a ground-station router that shares it;
    /// `None` for a vehicle whose link carries no MAVLink.
    fn raw_frames(&self) -> Option<Arc<dyn RawFramePort>> {
        None
    }

    fn takeoff_style(&self) -> TakeoffStyle {
        self.capabilities().takeoff
    }
}

/// Open the link `cfg` names (nothing is sent to the vehicle yet but a
/// MAVLink HEARTBEAT); every frame in and out goes to `tap`.
pub async fn connect(cfg: &CompanionConfig, tap: FrameTap) -> Result<Arc<dyn Vehicle>, BackendError> {
    if let Some(conn) = &cfg.ardrone {
        let v = ardrone::ArDroneVehicle::connect(conn, (!conn.dead_reckoning).then_some(&cfg.client.url), cfg.scale, tap).await?;
        return Ok(Arc::new(v));
    }
    let client = mavlink::MavClient::connect(cfg.client.clone(), tap).await?;
    Ok(Arc::new(mavlink::MavVehicle::new(
        client,
        mavlink::backend_for(cfg.autopilot),
        cfg.frame,
    )))
}
