//! The bridge's configuration file (`config/*.toml`): raw serde structs with
//! `deny_unknown_fields`, validated once into [`CompanionConfig`]. An invalid
//! file is refused with the key, the value and the reason.

use crate::config::{
    duration_in, ensure, ensure_abs_at_most, ensure_in, ensure_mav_id, ensure_speed_scale, limits, parse_toml, read_toml, ConfigError,
    ControllerFile, Invalid,
};
use crate::core::control::{ControllerCase, ControllerConfig};
use crate::link::{ArDroneAddr, LinkUrl, VehicleUrl};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Which autopilot the bridge drives (`autopilot = "px4"` / `"ardupilot"`).
pub use crate::core::autopilot::AutopilotKind;

/// Frame of the velocity setpoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SetpointFrame {
    /// MAV_FRAME_LOCAL_NED: world north-east-down velocity.
    #[default]
    LocalNed,
    /// MAV_FRAME_BODY_NED: velocity in the body frame (forward-right-down).
    BodyNed,
}

/// What the bridge asks the autopilot to do when it gives up control.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StopAction {
    /// PX4 AUTO.LOITER / ArduPilot LOITER: hover in place.
    #[default]
    Hold,
    /// PX4 AUTO.LAND / ArduPilot LAND.
    Land,
}

/// `flight.approach`: who flies the transfer to the start pose and holds it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ApproachLaw {
    /// The autopilot's own position controller, given the transfer's
    /// position, velocity and acceleration (a vehicle without position
    /// targets, or BODY_NED setpoints, falls back to `kinematic`).
    #[default]
    Position,
    /// The kinematic law (eq. 6) closed around the autopilot's velocity loop.
    Kinematic,
}

impl StopAction {
    pub fn name(self) -> &'static str {
        match self {
            StopAction::Hold => "hold",
            StopAction::Land => "land",
        }
    }
}

/// `[connection]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConnectionFile {
    pub url: String,
    #[serde(default)]
    pub autopilot: AutopilotKind,
    /// Autopilot system id; absent = taken from the first autopilot HEARTBEAT.
    pub system_id: Option<u8>,
    #[serde(default = "default_autopilot_component")]
    pub component_id: u8,
    #[serde(default = "default_own_component")]
    pub own_component_id: u8,
    #[serde(default = "default_heartbeat_hz")]
    pub heartbeat_hz: f64,
    #[serde(default = "default_command_timeout")]
    pub command_timeout_s: f64,
    #[serde(default = "default_command_attempts")]
    pub command_attempts: u32,
    #[serde(default = "default_in_progress_timeout")]
    pub in_progress_timeout_s: f64,
    /// How long to wait for the autopilot's heartbeat and a valid local
    /// position; 0 = wait forever (a real EKF can take tens of seconds).
    #[serde(default)]
    pub wait_timeout_s: f64,
    /// AR.Drone only (`url = "ardrone:HOST"`): where the external pose
    /// stream (MAVLink ATT_POS_MOCAP, VISION_POSITION_ESTIMATE or ODOMETRY) arrives.
    pub pose_url: Option<String>,
    /// AR.Drone only: demo navdata (~15 Hz, default true) or full (~200 Hz).
    #[serde(default = "default_navdata_demo")]
    pub navdata_demo: bool,
}

fn default_navdata_demo() -> bool {
    true
}

/// Where the AR.Drone is: `ardrone:HOST`, its standard ports (AT 5556,
/// navdata 5554) overridable as `ardrone:HOST?at=PORT&navdata=PORT`.
#[derive(Debug, Clone, PartialEq)]
pub struct ArDroneConnection {
    pub host: std::net::IpAddr,
    pub at_port: u16,
    pub navdata_port: u16,
    pub navdata_demo: bool,
    /// No pose stream (`connection.pose_url` absent): the pose is
    /// dead-reckoned from navdata, and `client.url` is not used.
    pub dead_reckoning: bool,
}

impl ArDroneConnection {
    /// The drone at `addr` ([`VehicleUrl::parse`] reads `ardrone:` URLs),
    /// demo navdata, with a pose stream.
    pub fn at(addr: ArDroneAddr) -> ArDroneConnection {
        ArDroneConnection {
            host: addr.host,
            at_port: addr.at_port,
            navdata_port: addr.navdata_port,
            navdata_demo: true,
            dead_reckoning: false,
        }
    }
}

fn default_autopilot_component() -> u8 {
    1
}
fn default_own_component() -> u8 {
    191
}
fn default_heartbeat_hz() -> f64 {
    1.0
}
fn default_command_timeout() -> f64 {
    0.5
}
fn default_command_attempts() -> u32 {
    4
}
fn default_in_progress_timeout() -> f64 {
    5.0
}

/// `[streams]`: telemetry rates requested with MAV_CMD_SET_MESSAGE_INTERVAL.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamsFile {
    /// Hz; absent = the control rate (the controller steps on each new position).
    pub local_position_hz: Option<f64>,
    /// Hz; absent = twice the control rate (yaw is fresh when the position lands).
    pub attitude_hz: Option<f64>,
    /// Hz of the message that carries the flight mode (ArduPilot: HEARTBEAT;
    /// PX4: CURRENT_MODE); absent = the control rate, so that a pilot's
    /// mode switch stops the setpoints within about one tick.
    pub mode_hz: Option<f64>,
}

/// `[command]`: full-scale values for `u = +-1`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandFile {
    pub v_max_mps: f64,
    pub vz_max_mps: f64,
    pub yaw_rate_max_radps: f64,
    #[serde(default)]
    pub frame: SetpointFrame,
}

/// `[failsafe]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FailsafeFile {
    #[serde(default = "default_stale_ms")]
    pub stale_ms: f64,
    #[serde(default = "default_hold_after")]
    pub hold_after_s: f64,
    #[serde(default)]
    pub stale_action: StopAction,
    #[serde(default)]
    pub signal_action: StopAction,
    /// Motion of the position estimate the velocity does not explain,
    /// faster than this (m/s, over a few samples), is an estimator reset or
    /// a GNSS jump: the reference and the drift observer shift by it instead
    /// of the vehicle flying it. 0 = off (a reset the autopilot counts,
    /// PX4's, is still seen). Above the drift between the estimates the
    /// drift observer is for (how much PX4 SIH's drift: docs/firmware.md;
    /// the gate must not take a slow drift for a jump).
    #[serde(default = "default_jump_gate_mps")]
    pub jump_gate_mps: f64,
    /// After the position became invalid (the GNSS fix lost in flight), how
    /// long the bridge, silent, leaves the vehicle to the autopilot's own
    /// failsafe before it commands `stale_action` in the mode it left (s).
    #[serde(default = "default_position_wait_s")]
    pub position_wait_s: f64,
}

impl Default for FailsafeFile {
    fn default() -> Self {
        FailsafeFile {
            stale_ms: default_stale_ms(),
            hold_after_s: default_hold_after(),
            stale_action: StopAction::Hold,
            signal_action: StopAction::Hold,
            jump_gate_mps: default_jump_gate_mps(),
            position_wait_s: default_position_wait_s(),
        }
    }
}

fn default_jump_gate_mps() -> f64 {
    1.0
}
fn default_position_wait_s() -> f64 {
    10.0
}

fn default_stale_ms() -> f64 {
    300.0
}
fn default_hold_after() -> f64 {
    1.5
}

/// `[geofence]`: an axis-aligned box in the mission frame (ENU, metres,
/// relative to where the vehicle stood at the start).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeofenceFile {
    pub min: [f64; 3],
    pub max: [f64; 3],
    #[serde(default = "default_lookahead")]
    pub lookahead_s: f64,
    #[serde(default = "default_brake")]
    pub brake_s: f64,
}

fn default_lookahead() -> f64 {
    0.5
}
fn default_brake() -> f64 {
    0.6
}

/// `[flight]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlightFile {
    #[serde(default = "default_true")]
    pub arm: bool,
    #[serde(default = "default_true")]
    pub disarm_on_ground: bool,
    #[serde(default = "default_preflight")]
    pub preflight_stream_s: f64,
    #[serde(default = "default_approach_speed")]
    pub approach_speed_mps: f64,
    #[serde(default)]
    pub approach: ApproachLaw,
    #[serde(default = "default_settle")]
    pub settle_s: f64,
    /// The start pose counts as reached within this distance, m.
    #[serde(default = "default_settle_radius")]
    pub settle_radius_m: f64,
    /// ... and below this speed, m/s.
    #[serde(default = "default_settle_speed")]
    pub settle_speed_mps: f64,
    /// The mission starts anyway (with a warning) this long after the
    /// transfer ended without a settled hover, s.
    #[serde(default = "default_settle_timeout")]
    pub settle_timeout_s: f64,
    #[serde(default = "default_landing_timeout")]
    pub landing_timeout_s: f64,
    /// Keep asking to arm while the autopilot answers "not yet"
    /// (TEMPORARILY_REJECTED, ArduPilot's "PreArm:"), this long, s.
    #[serde(default = "default_arm_timeout")]
    pub arm_timeout_s: f64,
}

impl Default for FlightFile {
    fn default() -> Self {
        FlightFile {
            arm: true,
            disarm_on_ground: true,
            preflight_stream_s: default_preflight(),
            approach_speed_mps: default_approach_speed(),
            approach: ApproachLaw::default(),
            settle_s: default_settle(),
            settle_radius_m: default_settle_radius(),
            settle_speed_mps: default_settle_speed(),
            settle_timeout_s: default_settle_timeout(),
            landing_timeout_s: default_landing_timeout(),
            arm_timeout_s: default_arm_timeout(),
        }
    }
}

fn default_true() -> bool {
    true
}
fn default_preflight() -> f64 {
    1.2
}
fn default_approach_speed() -> f64 {
    0.6
}
fn default_settle() -> f64 {
    1.0
}
fn default_settle_radius() -> f64 {
    0.1
}
fn default_settle_speed() -> f64 {
    0.15
}
fn default_settle_timeout() -> f64 {
    10.0
}
fn default_arm_timeout() -> f64 {
    60.0
}
fn default_landing_timeout() -> f64 {
    30.0
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CompanionFile {
    pub connection: ConnectionFile,
    /// `kinematic | fixed | adaptive | identified`.
    #[serde(default = "default_case")]
    pub case: String,
    #[serde(default)]
    pub streams: Option<StreamsFile>,
    pub command: CommandFile,
    #[serde(default)]
    pub failsafe: FailsafeFile,
    pub geofence: Option<GeofenceFile>,
    #[serde(default)]
    pub flight: FlightFile,
    #[serde(default)]
    pub controller: ControllerFile,
    /// Ground-station endpoints the bridge routes to (`config::ground`).
    #[serde(default)]
    pub gcs: Vec<crate::config::ground::GcsEndpointFile>,
    #[serde(default)]
    pub ground: crate::config::ground::GroundFile,
}

fn default_case() -> String {
    "adaptive".into()
}

/// Validated geofence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geofence {
    pub min: [f64; 3],
    pub max: [f64; 3],
    pub lookahead_s: f64,
    pub brake_s: f64,
}

/// Identity and command timing of the MAVLink client: the part of
/// `[connection]` the link and the command protocol need.
#[derive(Debug, Clone)]
pub struct ClientConfig {
    pub url: LinkUrl,
    pub system_id: Option<u8>,
    pub component_id: u8,
    pub own_component_id: u8,
    pub heartbeat_period: Duration,
    pub command_timeout: Duration,
    pub command_attempts: u32,
    pub in_progress_timeout: Duration,
}

/// The validated configuration.
#[derive(Debug, Clone)]
pub struct CompanionConfig {
    pub client: ClientConfig,
    pub autopilot: AutopilotKind,
    /// `Some` when `connection.url` is `ardrone:HOST`; `client.url` is then
    /// the pose stream's.
    pub ardrone: Option<ArDroneConnection>,
    pub wait_timeout: Option<Duration>,
    pub local_position_hz: f64,
    pub attitude_hz: f64,
    /// Rate asked for the autopilot's mode (HEARTBEAT on ArduPilot,
    /// CURRENT_MODE on PX4, which refuses a HEARTBEAT interval).
    pub mode_hz: f64,
    pub case: ControllerCase,
    pub controller: ControllerConfig,
    pub controller_file: ControllerFile,
    pub rate_hz: f64,
    /// `[x, y, z, yaw]` full scale for `u = +-1`.
    pub scale: [f64; 4],
    pub frame: SetpointFrame,
    pub stale: Duration,
    pub hold_after: Duration,
    pub stale_action: StopAction,
    pub signal_action: StopAction,
    /// `failsafe.jump_gate_mps` (0 = off).
    pub jump_gate_mps: f64,
    /// `failsafe.position_wait_s`, checked.
    pub position_wait: Duration,
    pub geofence: Option<Geofence>,
    pub flight: FlightFile,
    /// `flight.preflight_stream_s` and `flight.landing_timeout_s`, checked.
    pub preflight_stream: Duration,
    pub landing_timeout: Duration,
    /// `flight.arm_timeout_s`, checked (0 = one attempt, no retry).
    pub arm_timeout: Duration,
    /// Ground-station routing, commands and telemetry (`[[gcs]]`, `[ground]`).
    pub ground: crate::config::ground::GroundConfig,
    pub source: PathBuf,
}

/// Highest control rate the bridge accepts (Hz).
pub const MAX_RATE_HZ: f64 = 250.0;
/// Highest rate a stream may be asked at (Hz).
pub const MAX_STREAM_HZ: f64 = 500.0;
/// Most times a command is sent before it counts as unanswered.
pub const MAX_COMMAND_ATTEMPTS: u32 = 20;
/// Longest wait after MAV_RESULT_IN_PROGRESS (s).
pub const MAX_IN_PROGRESS_S: f64 = 600.0;
/// Longest time arming is retried while the autopilot is not ready (s).
pub const MAX_ARM_WAIT_S: f64 = 3600.0;
/// Longest wait for touchdown after LAND (s).
pub const MAX_LANDING_S: f64 = 600.0;

impl CompanionConfig {
    pub fn load(path: &Path) -> Result<CompanionConfig, ConfigError> {
        let raw: CompanionFile = read_toml(path)?;
        CompanionConfig::from_file(raw, path).map_err(|e| e.in_file(path))
    }

    pub fn parse(text: &str, path: &Path) -> Result<CompanionConfig, ConfigError> {
        let raw: CompanionFile = parse_toml(text, path)?;
        CompanionConfig::from_file(raw, path).map_err(|e| e.in_file(path))
    }

    pub fn from_file(raw: CompanionFile, path: &Path) -> Result<CompanionConfig, Invalid> {
        let c = &raw.connection;
        let (ardrone, url) = vehicle_urls(c)?;
        let client = client_config(c, url)?;
        let wait_timeout = duration_in("connection.wait_timeout_s", c.wait_timeout_s, 0.0, limits::MAX_DURATION_S)?;
        let case = ControllerCase::parse(&raw.case).ok_or_else(|| {
            Invalid::new(
                "case",
                &raw.case,
                "must be kinematic, fixed, adaptive, identified, feedforward or autopilot",
            )
        })?;
        let (controller, rate_hz) = resolve_controller(&raw.controller, case)?;
        let streams = StreamRates::check(raw.streams.as_ref(), rate_hz)?;
        let cmd = &raw.command;
        ensure_speed_scale("command", cmd.v_max_mps, cmd.vz_max_mps, cmd.yaw_rate_max_radps)?;
        let f = &raw.failsafe;
        let failsafe = FailsafeTimes::check(f, streams.local_position_hz)?;
        let geofence = raw.geofence.as_ref().map(check_geofence).transpose()?;
        let fl = &raw.flight;
        let flight = FlightTimes::check(fl, cmd.v_max_mps)?;
        let ground = crate::config::ground::GroundConfig::from_file(&raw.gcs, &raw.ground)?;
        if ardrone.is_some() && !ground.endpoints.is_empty() {
            return Err(Invalid::new(
                "gcs",
                raw.gcs.len(),
                "ground-station routing needs a MAVLink autopilot, not an AR.Drone",
            ));
        }
        Ok(CompanionConfig {
            client,
            autopilot: c.autopilot,
            ardrone,
            wait_timeout: (!wait_timeout.is_zero()).then_some(wait_timeout),
            local_position_hz: streams.local_position_hz,
            attitude_hz: streams.attitude_hz,
            mode_hz: streams.mode_hz,
            case,
            controller,
            controller_file: raw.controller.clone(),
            rate_hz,
            scale: [cmd.v_max_mps, cmd.v_max_mps, cmd.vz_max_mps, cmd.yaw_rate_max_radps],
            frame: cmd.frame,
            stale: failsafe.stale,
            hold_after: failsafe.hold_after,
            stale_action: f.stale_action,
            signal_action: f.signal_action,
            jump_gate_mps: f.jump_gate_mps,
            position_wait: failsafe.position_wait,
            geofence,
            flight: *fl,
            preflight_stream: flight.preflight_stream,
            landing_timeout: flight.landing_timeout,
            arm_timeout: flight.arm_timeout,
            ground,
            source: path.to_path_buf(),
        })
    }

    /// Fly the AR.Drone at `conn` instead (`--connect ardrone:HOST`); the
    /// config must name the pose stream (`connection.pose_url`).
    pub fn with_ardrone(mut self, conn: ArDroneConnection) -> Result<CompanionConfig, Invalid> {
        let demo = self.ardrone.as_ref().is_none_or(|a| a.navdata_demo);
        if self.ardrone.is_none() {
            return Err(Invalid::new(
                "connection.pose_url",
                "(missing)",
                "an AR.Drone needs an AR.Drone config: url = \"ardrone:HOST\" (and pose_url for motion capture)",
            ));
        }
        let dead_reckoning = self.ardrone.as_ref().is_some_and(|a| a.dead_reckoning);
        self.ardrone = Some(ArDroneConnection {
            navdata_demo: demo,
            dead_reckoning,
            ..conn
        });
        Ok(self)
    }

    /// Replace the connection URL (`--connect`).
    pub fn with_url(mut self, url: LinkUrl) -> CompanionConfig {
        self.client.url = url;
        self
    }

    /// Fly with other gains (the demo takes the SITL profile's, so that the
    /// flight and the offline simulation run the same controller).
    pub fn with_controller(mut self, file: ControllerFile) -> Result<CompanionConfig, Invalid> {
        let (controller, rate_hz) = resolve_controller(&file, self.case)?;
        self.controller = controller;
        self.controller_file = file;
        self.rate_hz = rate_hz;
        Ok(self)
    }

    /// Fly a SITL profile's own controller at the profile's own command
    /// scale. The profile's `xi_init`, `xi_min`, `xi_max` and `gamma` are in
    /// units of its full scale (xi5 = 1 / v_max), so they hold only at that
    /// scale: the shipped bridge config may choose another (config/px4-sitl.toml
    /// flies 5 m/s for headroom, the profiles' vehicles 3 m/s).
    pub fn with_profile(self, profile: &crate::config::Profile) -> Result<CompanionConfig, Invalid> {
        let mut cfg = self.with_controller(profile.controller.clone())?;
        if profile.velocity_commands {
            cfg.scale = profile.command.per_axis();
        }
        Ok(cfg)
    }

    /// Fly another controller case (`--case`), same gains.
    pub fn with_case(mut self, case: ControllerCase) -> Result<CompanionConfig, Invalid> {
        let (controller, _) = self.controller_file.resolve(case)?;
        self.case = case;
        self.controller = controller;
        Ok(self)
    }

    /// Start the fixed and adaptive cases from `xi` (a previous flight's `xi.json`).
    pub fn with_xi_init(mut self, xi: [f64; 8]) -> Result<CompanionConfig, Invalid> {
        let mut file = self.controller_file.clone();
        file.xi_init = xi;
        let (controller, _) = file
            .resolve(self.case)
            .map_err(|e| Invalid::new("--xi-init", xi, &format!("{}: {}", e.key, e.reason)))?;
        self.controller = controller;
        self.controller_file = file;
        Ok(self)
    }
}

/// The AR.Drone (when `connection.url` names one) and the MAVLink URL of
/// the link: the autopilot's, or the AR.Drone's pose stream.
fn vehicle_urls(c: &ConnectionFile) -> Result<(Option<ArDroneConnection>, LinkUrl), Invalid> {
    let vehicle = VehicleUrl::parse(&c.url).map_err(|e| Invalid::new("connection.url", &c.url, &e.to_string()))?;
    let (addr, url) = match (vehicle, &c.pose_url) {
        (VehicleUrl::Link(u), None) => (None, u),
        (VehicleUrl::Link(_), Some(p)) => return Err(Invalid::new("connection.pose_url", p, "only with url = \"ardrone:HOST\"")),
        // Dead reckoning: no socket is opened for the pose.
        (VehicleUrl::ArDrone(a), None) => (Some(a), LinkUrl::LOOPBACK_ANY),
        (VehicleUrl::ArDrone(a), Some(p)) => match LinkUrl::parse(p).map_err(|e| Invalid::new("connection.pose_url", p, &e.to_string()))? {
            // udpout: a source that serves whoever calls (our HEARTBEAT).
            u @ (LinkUrl::UdpIn(_) | LinkUrl::UdpOut(_)) => (Some(a), u),
            _ => {
                return Err(Invalid::new(
                    "connection.pose_url",
                    p,
                    "the pose stream comes over UDP: give udpin:HOST:PORT (listen) or udpout:HOST:PORT (dial a source that serves whoever calls)",
                ))
            }
        },
    };
    let ardrone = addr.map(|a| ArDroneConnection {
        navdata_demo: c.navdata_demo,
        dead_reckoning: c.pose_url.is_none(),
        ..ArDroneConnection::at(a)
    });
    Ok((ardrone, url))
}

/// `[connection]`'s identity and command timing, checked.
fn client_config(c: &ConnectionFile, url: LinkUrl) -> Result<ClientConfig, Invalid> {
    if let Some(id) = c.system_id {
        ensure(
            id != 0,
            "connection.system_id",
            id,
            "0 is the broadcast id; give 1..255 or leave it out",
        )?;
    }
    ensure_mav_id("connection.component_id", c.component_id)?;
    ensure_mav_id("connection.own_component_id", c.own_component_id)?;
    ensure(
        c.own_component_id != c.component_id,
        "connection.own_component_id",
        c.own_component_id,
        "must differ from connection.component_id (the autopilot's)",
    )?;
    ensure_in("connection.heartbeat_hz", c.heartbeat_hz, 0.2, 10.0, " Hz")?;
    let heartbeat_period = duration_in("connection.heartbeat_hz", 1.0 / c.heartbeat_hz, 0.1, 5.0)?;
    let command_timeout = duration_in("connection.command_timeout_s", c.command_timeout_s, 0.05, 10.0)?;
    ensure(
        (1..=MAX_COMMAND_ATTEMPTS).contains(&c.command_attempts),
        "connection.command_attempts",
        c.command_attempts,
        &format!("must be in [1, {MAX_COMMAND_ATTEMPTS}]"),
    )?;
    let in_progress_timeout = duration_in(
        "connection.in_progress_timeout_s",
        c.in_progress_timeout_s,
        c.command_timeout_s,
        MAX_IN_PROGRESS_S,
    )?;
    Ok(ClientConfig {
        url,
        system_id: c.system_id,
        component_id: c.component_id,
        own_component_id: c.own_component_id,
        heartbeat_period,
        command_timeout,
        command_attempts: c.command_attempts,
        in_progress_timeout,
    })
}

/// The controller of `case` from `[controller]`, and its rate, at most
/// [`MAX_RATE_HZ`].
fn resolve_controller(file: &ControllerFile, case: ControllerCase) -> Result<(ControllerConfig, f64), Invalid> {
    let (controller, rate_hz) = file.resolve(case)?;
    ensure(
        rate_hz <= MAX_RATE_HZ,
        "controller.rate_hz",
        rate_hz,
        &format!("the bridge runs at most {MAX_RATE_HZ} Hz"),
    )?;
    Ok((controller, rate_hz))
}

/// The stream rates asked of the autopilot (`[streams]`, defaults from the
/// control rate), checked.
struct StreamRates {
    local_position_hz: f64,
    attitude_hz: f64,
    mode_hz: f64,
}

impl StreamRates {
    fn check(streams: Option<&StreamsFile>, rate_hz: f64) -> Result<StreamRates, Invalid> {
        let r = StreamRates {
            local_position_hz: streams.and_then(|s| s.local_position_hz).unwrap_or(rate_hz),
            attitude_hz: streams.and_then(|s| s.attitude_hz).unwrap_or((2.0 * rate_hz).min(MAX_RATE_HZ)),
            mode_hz: streams.and_then(|s| s.mode_hz).unwrap_or(rate_hz),
        };
        for (k, v) in [
            ("streams.local_position_hz", r.local_position_hz),
            ("streams.attitude_hz", r.attitude_hz),
            ("streams.mode_hz", r.mode_hz),
        ] {
            ensure_in(k, v, 1.0, MAX_STREAM_HZ, " Hz")?;
        }
        Ok(r)
    }
}

/// `[failsafe]`'s durations, checked.
struct FailsafeTimes {
    stale: Duration,
    hold_after: Duration,
    position_wait: Duration,
}

impl FailsafeTimes {
    fn check(f: &FailsafeFile, local_position_hz: f64) -> Result<FailsafeTimes, Invalid> {
        ensure_in("failsafe.stale_ms", f.stale_ms, 20.0, 10_000.0, " ms")?;
        ensure(
            f.stale_ms >= 2000.0 / local_position_hz,
            "failsafe.stale_ms",
            f.stale_ms,
            "must cover at least two position periods, or every late sample trips it",
        )?;
        let stale = duration_in("failsafe.stale_ms", f.stale_ms / 1000.0, 0.02, 10.0)?;
        let hold_after = duration_in("failsafe.hold_after_s", f.hold_after_s, 0.0, 60.0)?;
        ensure_in("failsafe.jump_gate_mps", f.jump_gate_mps, 0.0, limits::MAX_JUMP_GATE_MPS, " m/s")?;
        let position_wait = duration_in("failsafe.position_wait_s", f.position_wait_s, 0.0, 120.0)?;
        Ok(FailsafeTimes {
            stale,
            hold_after,
            position_wait,
        })
    }
}

/// `[geofence]`, checked: a box around the start point.
fn check_geofence(g: &GeofenceFile) -> Result<Geofence, Invalid> {
    ensure_abs_at_most("geofence.min", &g.min, limits::MAX_EXTENT_M)?;
    ensure_abs_at_most("geofence.max", &g.max, limits::MAX_EXTENT_M)?;
    ensure(
        (0..3).all(|i| g.min[i] < g.max[i]),
        "geofence.min",
        g.min,
        "must be below geofence.max on every axis",
    )?;
    // The box is relative to the start point: a box without it
    // would clamp every setpoint from the first one on.
    ensure(
        (0..3).all(|i| g.min[i] <= 0.0 && 0.0 <= g.max[i]),
        "geofence",
        (g.min, g.max),
        "must contain the start point [0, 0, 0] (the box is relative to where the vehicle stands)",
    )?;
    ensure(
        g.lookahead_s.is_finite() && (0.05..=5.0).contains(&g.lookahead_s),
        "geofence.lookahead_s",
        g.lookahead_s,
        "must be in [0.05, 5] s",
    )?;
    ensure(
        g.brake_s.is_finite() && (0.0..=5.0).contains(&g.brake_s),
        "geofence.brake_s",
        g.brake_s,
        "must be in [0, 5] s",
    )?;
    Ok(Geofence {
        min: g.min,
        max: g.max,
        lookahead_s: g.lookahead_s,
        brake_s: g.brake_s,
    })
}

/// `[flight]`'s durations, checked (with its other numbers).
struct FlightTimes {
    preflight_stream: Duration,
    landing_timeout: Duration,
    arm_timeout: Duration,
}

impl FlightTimes {
    fn check(fl: &FlightFile, v_max_mps: f64) -> Result<FlightTimes, Invalid> {
        ensure(
            fl.preflight_stream_s.is_finite() && (1.0..=10.0).contains(&fl.preflight_stream_s),
            "flight.preflight_stream_s",
            fl.preflight_stream_s,
            "must be in [1, 10] s (PX4 wants setpoints for about 1 s before OFFBOARD)",
        )?;
        let preflight_stream = duration_in("flight.preflight_stream_s", fl.preflight_stream_s, 1.0, 10.0)?;
        ensure(
            fl.approach_speed_mps.is_finite() && fl.approach_speed_mps >= 0.05,
            "flight.approach_speed_mps",
            fl.approach_speed_mps,
            "must be at least 0.05 m/s",
        )?;
        ensure(
            fl.approach_speed_mps <= v_max_mps,
            "flight.approach_speed_mps",
            fl.approach_speed_mps,
            "must not exceed command.v_max_mps",
        )?;
        ensure_in("flight.settle_s", fl.settle_s, 0.0, 30.0, " s")?;
        ensure_in("flight.settle_radius_m", fl.settle_radius_m, 0.01, 5.0, " m")?;
        ensure_in("flight.settle_speed_mps", fl.settle_speed_mps, 0.01, 5.0, " m/s")?;
        ensure_in("flight.settle_timeout_s", fl.settle_timeout_s, 0.0, 120.0, " s")?;
        Ok(FlightTimes {
            preflight_stream,
            landing_timeout: duration_in("flight.landing_timeout_s", fl.landing_timeout_s, 1.0, MAX_LANDING_S)?,
            arm_timeout: duration_in("flight.arm_timeout_s", fl.arm_timeout_s, 0.0, MAX_ARM_WAIT_S)?,
        })
    }
}

/// Shipped sample configs, embedded so `check-config` and the tests need no
/// working directory.
pub mod embedded {
    pub const PX4_SITL: &str = include_str!("../../config/px4-sitl.toml");
    pub const PX4_SERIAL: &str = include_str!("../../config/px4-serial.toml");
    pub const ARDUPILOT_SITL: &str = include_str!("../../config/ardupilot-sitl.toml");
    pub const ARDRONE: &str = include_str!("../../config/ardrone.toml");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ardrone_urls_ports_and_the_pose_stream() {
        let drone = |url: &str| match VehicleUrl::parse(url) {
            Ok(VehicleUrl::ArDrone(a)) => ArDroneConnection::at(a),
            other => panic!("{url}: {other:?}"),
        };
        let c = drone("ardrone:192.168.1.1");
        assert_eq!(
            (c.at_port, c.navdata_port, c.navdata_demo, c.dead_reckoning),
            (5556, 5554, true, false)
        );
        let e = CompanionConfig::parse(
            &embedded::ARDRONE.replace("url = \"ardrone:192.168.1.1\"", "url = \"ardrone:drone.local\""),
            Path::new("a.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("connection.url") && e.contains("IP address"), "{e}");
        let shipped = CompanionConfig::parse(embedded::ARDRONE, Path::new("ardrone.toml")).unwrap();
        let a = shipped.ardrone.as_ref().expect("an AR.Drone");
        assert!(a.navdata_demo);
        assert_eq!(shipped.client.url, LinkUrl::parse("udpin:0.0.0.0:14560").unwrap());
        assert!(!a.dead_reckoning);
        // Without a pose stream the pose is dead-reckoned; the stream is
        // UDP (listened for, or dialled), and only for an AR.Drone.
        let without = embedded::ARDRONE.replace("pose_url = \"udpin:0.0.0.0:14560\"", "");
        let dr = CompanionConfig::parse(&without, Path::new("a.toml")).unwrap();
        assert!(dr.ardrone.unwrap().dead_reckoning);
        let dialled = embedded::ARDRONE.replace("pose_url = \"udpin:0.0.0.0:14560\"", "pose_url = \"udpout:127.0.0.1:14560\"");
        let d = CompanionConfig::parse(&dialled, Path::new("a.toml")).unwrap();
        assert_eq!(d.client.url, LinkUrl::parse("udpout:127.0.0.1:14560").unwrap());
        let tcp = embedded::ARDRONE.replace("pose_url = \"udpin:0.0.0.0:14560\"", "pose_url = \"tcp:127.0.0.1:5760\"");
        let e = CompanionConfig::parse(&tcp, Path::new("a.toml")).unwrap_err().to_string();
        assert!(
            e.contains("connection.pose_url") && e.contains("udpin:HOST:PORT") && e.contains("udpout:HOST:PORT"),
            "{e}"
        );
        let mavlink = embedded::ARDRONE.replace("url = \"ardrone:192.168.1.1\"", "url = \"udpin:127.0.0.1:14540\"");
        let e = CompanionConfig::parse(&mavlink, Path::new("a.toml")).unwrap_err().to_string();
        assert!(e.contains("only with"), "{e}");
        // --connect ardrone:... keeps the pose stream; a MAVLink config has none.
        let moved = shipped.with_ardrone(drone("ardrone:127.0.0.1?at=1&navdata=2"));
        assert_eq!(moved.unwrap().ardrone.unwrap().navdata_port, 2);
        let px4 = CompanionConfig::parse(embedded::PX4_SITL, Path::new("px4-sitl.toml")).unwrap();
        assert!(px4.ardrone.is_none());
        assert!(px4.with_ardrone(drone("ardrone:127.0.0.1")).is_err());
    }

    #[test]
    fn shipped_configs_are_valid() {
        for (name, text) in [
            ("px4-sitl.toml", embedded::PX4_SITL),
            ("px4-serial.toml", embedded::PX4_SERIAL),
            ("ardupilot-sitl.toml", embedded::ARDUPILOT_SITL),
        ] {
            let c = CompanionConfig::parse(text, Path::new(name)).unwrap_or_else(|e| panic!("{e}"));
            assert!(c.rate_hz >= 30.0, "{name}");
        }
        let px4 = CompanionConfig::parse(embedded::PX4_SITL, Path::new("px4-sitl.toml")).unwrap();
        assert_eq!(px4.client.url, LinkUrl::parse("udpin:127.0.0.1:14540").unwrap());
        assert_eq!(px4.client.own_component_id, 191);
        assert_eq!(px4.client.command_attempts, 4);
        let serial = CompanionConfig::parse(embedded::PX4_SERIAL, Path::new("px4-serial.toml")).unwrap();
        assert!(matches!(serial.client.url, LinkUrl::Serial { baud: 921_600, .. }));
        let ap = CompanionConfig::parse(embedded::ARDUPILOT_SITL, Path::new("ardupilot-sitl.toml")).unwrap();
        assert_eq!(ap.autopilot, AutopilotKind::ArduPilot);
    }

    #[test]
    fn px4_serial_flies_the_px4_sitl_law_word_for_word() {
        // One config per firmware: the serial companion differs from SITL's
        // in its link alone, so a figure flown on SITL is the serial law's.
        let below_connection = |text: &'static str| &text[text.find("[streams]").expect("a [streams] table")..];
        assert_eq!(below_connection(embedded::PX4_SERIAL), below_connection(embedded::PX4_SITL));
        // And above it (the case): the parsed configs differ in the link alone.
        let mut serial = CompanionConfig::parse(embedded::PX4_SERIAL, Path::new("px4.toml")).unwrap();
        let sitl = CompanionConfig::parse(embedded::PX4_SITL, Path::new("px4.toml")).unwrap();
        assert_ne!(serial.client.url, sitl.client.url);
        serial.client = sitl.client.clone();
        assert_eq!(format!("{serial:?}"), format!("{sitl:?}"));
    }

    fn refuse(extra: &str) -> String {
        let text = format!(
            "case = \"adaptive\"\n[connection]\nurl = \"udpin:127.0.0.1:14540\"\n[command]\nv_max_mps = 3.0\nvz_max_mps = 1.5\nyaw_rate_max_radps = 1.75\n{extra}"
        );
        match CompanionConfig::parse(&text, Path::new("c.toml")) {
            Ok(_) => String::new(),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn invalid_values_name_key_value_and_reason() {
        assert_eq!(refuse(""), "");
        let e = refuse("[failsafe]\nstale_ms = 5.0\n");
        assert!(e.contains("failsafe.stale_ms") && e.contains("5.0"), "{e}");
        let e = refuse("[geofence]\nmin = [0.0, 0.0, 0.0]\nmax = [1.0, -1.0, 1.0]\n");
        assert!(e.contains("geofence.min") && e.contains("below"), "{e}");
        let e = refuse("[controller]\nrate_hz = 400.0\n");
        assert!(e.contains("controller.rate_hz") && e.contains("250"), "{e}");
        let e = refuse("[flight]\nbogus = 1\n");
        assert!(e.contains("bogus"), "{e}");
        let e = refuse("[command.extra]\n");
        assert!(e.contains("extra"), "{e}");
        let text = "case = \"fast\"\n[connection]\nurl = \"udpin:127.0.0.1:14540\"\n[command]\nv_max_mps = 3.0\nvz_max_mps = 1.5\nyaw_rate_max_radps = 1.75\n";
        let e = CompanionConfig::parse(text, Path::new("c.toml")).unwrap_err().to_string();
        assert!(e.contains("case") && e.contains("fast"), "{e}");
        let text = "[connection]\nurl = \"udp:nowhere\"\n[command]\nv_max_mps = 3.0\nvz_max_mps = 1.5\nyaw_rate_max_radps = 1.75\n";
        let e = CompanionConfig::parse(text, Path::new("c.toml")).unwrap_err().to_string();
        assert!(e.contains("connection.url"), "{e}");
    }

    #[test]
    fn a_limits_message_names_the_constants_value() {
        for (extra, key, limit) in [
            ("[controller]\nrate_hz = 400.0\n", "controller.rate_hz", MAX_RATE_HZ.to_string()),
            ("[streams]\nattitude_hz = 900.0\n", "streams.attitude_hz", MAX_STREAM_HZ.to_string()),
            (
                "[flight]\nlanding_timeout_s = 1e5\n",
                "flight.landing_timeout_s",
                MAX_LANDING_S.to_string(),
            ),
            (
                "[flight]\narm_timeout_s = 1e5\n",
                "flight.arm_timeout_s",
                MAX_ARM_WAIT_S.to_string(),
            ),
            (
                "[failsafe]\njump_gate_mps = 1e3\n",
                "failsafe.jump_gate_mps",
                limits::MAX_JUMP_GATE_MPS.to_string(),
            ),
        ] {
            let e = refuse(extra);
            assert!(e.contains(key) && e.contains(&limit), "{key}: {e}");
        }
        let attempts = MAX_COMMAND_ATTEMPTS + 1;
        let text = format!(
            "[connection]\nurl = \"udpin:127.0.0.1:14540\"\ncommand_attempts = {attempts}\n[command]\nv_max_mps = 3.0\nvz_max_mps = 1.5\nyaw_rate_max_radps = 1.75\n"
        );
        let e = CompanionConfig::parse(&text, Path::new("c.toml")).unwrap_err().to_string();
        assert!(e.contains(&format!("[1, {MAX_COMMAND_ATTEMPTS}]")), "{e}");
        let text = "[connection]\nurl = \"udpin:127.0.0.1:14540\"\nin_progress_timeout_s = 1e4\n[command]\nv_max_mps = 3.0\nvz_max_mps = 1.5\nyaw_rate_max_radps = 1.75\n";
        let e = CompanionConfig::parse(text, Path::new("c.toml")).unwrap_err().to_string();
        assert!(e.contains(&MAX_IN_PROGRESS_S.to_string()), "{e}");
    }

    /// Every numeric key of a bridge config (the PX4 sample plus the keys
    /// it leaves at their defaults).
    fn full_config() -> &'static str {
        static TEXT: std::sync::OnceLock<String> = std::sync::OnceLock::new();
        TEXT.get_or_init(|| {
            embedded::PX4_SITL
                .replace("# system_id = 1", "system_id = 1")
                .replace("attitude_hz = 60.0", "attitude_hz = 60.0\nmode_hz = 30.0")
        })
    }

    /// Property-test cases (listed in the closing note of issue 12).
    const CONFIG_CASES: u32 = 5000;

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(CONFIG_CASES))]
        #[test]
        fn every_config_number_is_refused_or_accepted_never_a_panic(
            text in crate::config::fuzz::mutated(full_config())
        ) {
            match CompanionConfig::parse(&text, Path::new("c.toml")) {
                Ok(c) => {
                    // Accepted: every duration, rate and id is usable as it stands.
                    assert!(c.client.command_timeout <= c.client.in_progress_timeout);
                    assert!(c.landing_timeout >= Duration::from_secs(1));
                    assert!(c.client.component_id != 0 && c.client.own_component_id != 0);
                    assert!(c.scale.iter().all(|v| v.is_finite() && *v > 0.0 && *v <= limits::MAX_SPEED_MPS));
                    assert!((1.0..=500.0).contains(&c.mode_hz));
                    if let Some(g) = c.geofence {
                        assert!((0..3).all(|i| g.min[i] <= 0.0 && g.max[i] >= 0.0));
                    }
                }
                Err(e) => crate::config::fuzz::assert_refusal_is_explained(&e),
            }
        }
    }

    /// The rows of issue 12's table that concern the bridge config: each
    /// was accepted (or panicked) and is now refused with its key.
    #[test]
    fn values_that_panicked_or_slipped_through_are_refused_with_their_key() {
        for (from, to, key) in [
            ("wait_timeout_s = 0.0", "wait_timeout_s = 1e20", "connection.wait_timeout_s"),
            (
                "in_progress_timeout_s = 5.0",
                "in_progress_timeout_s = 1e20",
                "connection.in_progress_timeout_s",
            ),
            ("landing_timeout_s = 30.0", "landing_timeout_s = 1e20", "flight.landing_timeout_s"),
            ("arm_timeout_s = 60.0", "arm_timeout_s = -1", "flight.arm_timeout_s"),
            ("arm_timeout_s = 60.0", "arm_timeout_s = 1e9", "flight.arm_timeout_s"),
            ("url = \"udpin:127.0.0.1:14540\"", "url = \"udpout:127.0.0.1:0\"", "port 0"),
            (
                "url = \"udpin:127.0.0.1:14540\"",
                "url = \"serial:/dev/ttyS0:fast\"",
                "\"fast\" is not a number",
            ),
            ("v_max_mps = 5.0", "v_max_mps = 1e300", "command.v_max_mps"),
            ("own_component_id = 191", "own_component_id = 0", "connection.own_component_id"),
            ("reset_hold_s = 5.0", "reset_hold_s = -1.0", "controller.adaptation.reset_hold_s"),
            ("reset_hold_s = 5.0", "reset_hold_s = nan", "controller.adaptation.reset_hold_s"),
            ("reset_hold_s = 5.0", "reset_hold_s = 1e9", "controller.adaptation.reset_hold_s"),
            (
                "min = [-5.0, -5.0, -0.5]",
                "min = [1.0, -5.0, -0.5]",
                "must contain the start point",
            ),
        ] {
            assert!(embedded::PX4_SITL.contains(from), "{from}");
            let text = embedded::PX4_SITL.replacen(from, to, 1);
            let r = std::panic::catch_unwind(|| CompanionConfig::parse(&text, Path::new("c.toml")));
            let e = r.unwrap_or_else(|_| panic!("{to}: panicked")).err().map(|e| e.to_string());
            let e = e.unwrap_or_else(|| panic!("{to}: accepted"));
            assert!(e.contains(key), "{to}: {e}");
        }
    }

    #[test]
    fn xi_init_override_reaches_the_controller() {
        let c = CompanionConfig::parse(embedded::PX4_SITL, Path::new("px4-sitl.toml")).unwrap();
        let xi = [0.2, 0.2, 0.2, 0.2, 0.4, 0.4, 0.7, 0.6];
        let c = c.with_xi_init(xi).unwrap();
        assert_eq!(c.controller.xi_init, xi);
        let bad = CompanionConfig::parse(embedded::PX4_SITL, Path::new("px4-sitl.toml")).unwrap();
        assert!(bad.clone().with_xi_init([f64::NAN; 8]).is_err());
        // Outside the profile's projection bounds (xi7 at least 1/3 there): refused, saying why.
        let e = bad.with_xi_init([0.2; 8]).unwrap_err();
        assert!(e.reason.contains("xi_min"), "{e:?}");
    }
}
