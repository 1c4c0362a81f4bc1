//! The simulated autopilot, protocol-free: flight modes and their rules,
//! arming, take-off, hold, land, offboard/guided setpoints, the failsafes
//! and auto-disarm, around the plant. Pure: every call takes the time; only
//! typed inputs come in (arm, take off, a target in the paper frame, a mode)
//! and typed outcomes, notices and state go out. It knows the firmware's
//! behaviour (PX4 or ArduPilot Copter: modes, parameters), never a byte or
//! a message of the wire; the MAVLink front-end ([`super::mavlink`]) turns
//! messages into these inputs and the state into messages.
//!
//! Frames: the paper frame throughout (ENU world, z up, yaw CCW, body FLU).

use super::ardupilot::{self, CopterMode};
use super::params::{ParamError, Params};
use super::px4::{self, Px4Mode};
use crate::config::CommandScale;
use crate::core::autopilot::{AutopilotKind, AutopilotParams};
use crate::core::frames::{flu_to_frd, wrap_pi, Vec4};
use crate::core::model::{VehicleState, Xi};
use crate::core::plant::{Plant, PlantConfig};

/// Height below which a vehicle on its way down counts as landed (m).
const TAKEOFF_DONE_M: f64 = 0.1;

/// A flight mode of either flavour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Px4(Px4Mode),
    Copter(CopterMode),
}

/// What the vehicle does in a mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Behaviour {
    Hold,
    Takeoff,
    Land,
    External,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Px4(m) => m.name(),
            Mode::Copter(m) => m.name(),
        }
    }

    /// The firmware's mode number (PX4: `main << 16 | sub << 24`).
    pub fn custom_mode(self) -> u32 {
        match self {
            Mode::Px4(m) => m.custom_mode(),
            Mode::Copter(m) => m.number(),
        }
    }

    fn behaviour(self) -> Behaviour {
        match self {
            Mode::Px4(Px4Mode::Posctl | Px4Mode::Loiter) => Behaviour::Hold,
            Mode::Px4(Px4Mode::Takeoff) => Behaviour::Takeoff,
            Mode::Px4(Px4Mode::Land) | Mode::Copter(CopterMode::Land) => Behaviour::Land,
            Mode::Px4(Px4Mode::Offboard) | Mode::Copter(CopterMode::Guided) => Behaviour::External,
            Mode::Copter(CopterMode::Stabilize | CopterMode::AltHold | CopterMode::Loiter | CopterMode::Brake) => Behaviour::Hold,
        }
    }
}

/// An accepted setpoint in the paper frame (a front-end converts it at
/// reception: PX4 rotates body-frame setpoints with the attitude of that
/// moment).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Target {
    /// ENU position per axis.
    pub pos: [Option<f64>; 3],
    /// ENU world velocity per axis.
    pub vel: [Option<f64>; 3],
    /// ENU world acceleration feed-forward per axis.
    pub acc: [Option<f64>; 3],
    /// ENU yaw (CCW from east).
    pub yaw: Option<f64>,
    /// Paper yaw rate (CCW).
    pub yaw_rate: Option<f64>,
}

impl Target {
    fn has_velocity(&self) -> bool {
        self.vel.iter().any(Option::is_some)
    }
}

/// How the vehicle answers a request (a front-end maps it onto its
/// protocol's result codes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Accepted,
    /// Not now (state), maybe later.
    TemporarilyRejected,
    Denied,
    Failed,
    /// Not something this vehicle does.
    Unsupported,
}

/// How serious a notice is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Severity {
    Critical,
    Warning,
    Info,
}

/// What the firmware tells its operators (failsafes, refusals, pre-arm).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Notice {
    pub severity: Severity,
    pub text: String,
}

/// What the vehicle's own logic did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SimCounters {
    pub failsafes: u64,
    pub auto_disarms: u64,
}

/// The simulated vehicle. `Clone` lets many runs start from one built
/// vehicle (the fuzz targets reset to a fresh one per input) without
/// filling the parameter table again.
#[derive(Debug, Clone)]
pub struct SimVehicle {
    flavour: AutopilotKind,
    plant: Plant,
    scale: [f64; 4],
    params: Params,
    mode: Mode,
    armed: bool,
    armed_at: f64,
    flown: bool,
    landed_since: Option<f64>,
    target: Option<Target>,
    last_setpoint_t: f64,
    hold: Vec4,
    takeoff_alt: f64,
    guided_takeoff: bool,
    meas: VehicleState,
    /// Roll and pitch (FRD, rad) a multicopter needs for the plant's
    /// acceleration, and their rates: the plant has no attitude of its own.
    tilt: [f64; 2],
    tilt_rate: [f64; 2],
    prev_vel: Vec4,
    notices: Vec<Notice>,
    counters: SimCounters,
    t: f64,
    /// Set-up faults (`[vehicle]` of a fault file).
    position_estimate: bool,
    ekf_origin: bool,
    prearm_failures: Vec<String>,
    last_prearm_t: f64,
}

fn clamp_norm2(v: &mut [f64; 3], max: f64) {
    let n = v[0].hypot(v[1]);
    if max.is_finite() && max >= 0.0 && n > max {
        let k = max / n;
        v[0] *= k;
        v[1] *= k;
    }
}

/// The autopilot model's parameters and the firmware parameters that carry
/// them: `(name, field, firmware units per model unit)`.
fn model_params(flavour: AutopilotKind, p: &mut AutopilotParams) -> Vec<(&'static str, &mut f64, f64)> {
    match flavour {
        AutopilotKind::Px4 => vec![
            ("MPC_XY_VEL_P_ACC", &mut p.vel_p_xy, 1.0),
            ("MPC_XY_VEL_I_ACC", &mut p.vel_i_xy, 1.0),
            ("MPC_Z_VEL_P_ACC", &mut p.vel_p_z, 1.0),
            ("MPC_Z_VEL_I_ACC", &mut p.vel_i_z, 1.0),
            ("MPC_TILTMAX_AIR", &mut p.tilt_max_deg, 1.0),
            ("MPC_ACC_HOR_MAX", &mut p.acc_max_xy, 1.0),
            ("MPC_XY_P", &mut p.pos_p_xy, 1.0),
            ("MPC_Z_P", &mut p.pos_p_z, 1.0),
            ("MPC_XY_VEL_MAX", &mut p.vel_max_xy, 1.0),
            ("MPC_Z_VEL_MAX_UP", &mut p.vel_max_up, 1.0),
            ("MPC_Z_VEL_MAX_DN", &mut p.vel_max_down, 1.0),
            ("MC_YAW_P", &mut p.yaw_p, 1.0),
        ],
        AutopilotKind::ArduPilot => vec![
            ("WPNAV_ACCEL", &mut p.acc_max_xy, 100.0),
            ("WPNAV_ACCEL_Z", &mut p.acc_max_z, 100.0),
            ("PSC_JERK_XY", &mut p.jerk_max_xy, 1.0),
            ("PSC_JERK_Z", &mut p.jerk_max_z, 1.0),
            ("PSC_POSXY_P", &mut p.pos_p_xy, 1.0),
            ("PSC_POSZ_P", &mut p.pos_p_z, 1.0),
            ("PSC_VELXY_P", &mut p.vel_p_xy, 1.0),
            ("PSC_VELXY_I", &mut p.vel_i_xy, 1.0),
            ("PSC_VELXY_D", &mut p.vel_d_xy, 1.0),
            ("PSC_VELZ_P", &mut p.vel_p_z, 1.0),
            ("ANGLE_MAX", &mut p.tilt_max_deg, 100.0),
            ("WPNAV_SPEED", &mut p.vel_max_xy, 100.0),
            ("WPNAV_SPEED_UP", &mut p.vel_max_up, 100.0),
            ("WPNAV_SPEED_DN", &mut p.vel_max_down, 100.0),
            ("ATC_ANG_YAW_P", &mut p.yaw_p, 1.0),
        ],
    }
}

impl SimVehicle {
    /// A vehicle of `flavour` around a plant (ground contact is forced on:
    /// the SITL never flies below z = 0).
    pub fn new(flavour: AutopilotKind, mut plant: PlantConfig, scale: CommandScale) -> SimVehicle {
        plant.ground_contact = true;
        if plant.initial_pose[2] < 0.0 {
            plant.initial_pose[2] = 0.0;
        }
        // Every SITL flavour flies under its autopilot's own controller; a
        // profile written for the other autopilot keeps only its response.
        let mut model = match plant.autopilot {
            Some(p) if p.kind == flavour => p,
            Some(p) => AutopilotParams {
                accel_lag_s: p.accel_lag_s,
                delay_s: p.delay_s,
                yaw_rate_tau_s: p.yaw_rate_tau_s,
                ..AutopilotParams::defaults(flavour)
            },
            None => AutopilotParams::defaults(flavour),
        };
        plant.autopilot = Some(model);
        let mut plant = Plant::new(plant);
        let meas = plant.measure();
        let (params, mode) = match flavour {
            AutopilotKind::Px4 => (Params::new(px4::PARAMS), Mode::Px4(Px4Mode::Loiter)),
            AutopilotKind::ArduPilot => (Params::new(ardupilot::PARAMS), Mode::Copter(CopterMode::Stabilize)),
        };
        let mut v = SimVehicle {
            flavour,
            hold: plant.true_state().pose,
            plant,
            scale: scale.per_axis(),
            params,
            mode,
            armed: false,
            armed_at: 0.0,
            flown: false,
            landed_since: None,
            target: None,
            last_setpoint_t: f64::NEG_INFINITY,
            takeoff_alt: 0.0,
            guided_takeoff: false,
            meas,
            tilt: [0.0; 2],
            tilt_rate: [0.0; 2],
            prev_vel: Vec4::zeros(),
            notices: Vec::new(),
            counters: SimCounters::default(),
            t: 0.0,
            position_estimate: true,
            ekf_origin: true,
            prearm_failures: Vec::new(),
            last_prearm_t: f64::NEG_INFINITY,
        };
        // The firmware parameters start at the profile's vehicle.
        for (name, field, k) in model_params(flavour, &mut model) {
            v.params.force(name, *field * k);
        }
        v
    }

    /// Apply a fault file's `[vehicle]` section: parameters, estimator and
    /// pre-arm state.
    pub fn apply_faults(&mut self, f: &crate::sitl::faults::VehicleFaults) -> Result<(), ParamError> {
        for (name, value) in &f.params {
            self.params.set(name, *value)?;
        }
        self.sync_model_params();
        self.position_estimate = f.position_estimate;
        self.ekf_origin = f.ekf_origin;
        self.prearm_failures = f.prearm_failures.clone();
        Ok(())
    }

    /// The estimator has a local position (ArduPilot: and an EKF origin).
    pub fn has_position(&self) -> bool {
        self.position_estimate && (self.flavour == AutopilotKind::Px4 || self.ekf_origin)
    }

    /// The EKF gets its origin (ArduPilot); true when it had none before.
    pub fn set_ekf_origin(&mut self) -> bool {
        let was = self.ekf_origin;
        self.ekf_origin = true;
        !was
    }

    /// Set a parameter by value; the autopilot model follows it.
    pub fn set_param(&mut self, name: &str, value: f64) -> Result<usize, ParamError> {
        let i = self.params.set(name, value)?;
        self.sync_model_params();
        Ok(i)
    }

    /// Overwrite a read-only parameter (the vehicle's own system id).
    pub fn force_param(&mut self, name: &str, value: f64) {
        self.params.force(name, value);
    }

    /// The autopilot model as the parameters now set it (after PARAM_SET).
    fn sync_model_params(&mut self) {
        let Some(mut model) = self.plant.autopilot().map(|a| *a.params()) else {
            return;
        };
        for (name, field, k) in model_params(self.flavour, &mut model) {
            *field = self.params.get(name) / k;
        }
        self.plant.set_autopilot_params(model);
    }

    pub fn flavour(&self) -> AutopilotKind {
        self.flavour
    }
    pub fn mode(&self) -> Mode {
        self.mode
    }
    pub fn mode_name(&self) -> &'static str {
        self.mode.name()
    }
    pub fn armed(&self) -> bool {
        self.armed
    }
    pub fn truth(&self) -> VehicleState {
        self.plant.true_state()
    }
    /// The state as the sensors measured it at the last step.
    pub fn measured(&self) -> VehicleState {
        self.meas
    }
    /// Roll and pitch (FRD, rad) and their rates.
    pub fn tilt(&self) -> ([f64; 2], [f64; 2]) {
        (self.tilt, self.tilt_rate)
    }
    pub fn true_xi(&self) -> Xi {
        self.plant.gains().to_xi()
    }
    pub fn counters(&self) -> SimCounters {
        self.counters
    }
    pub fn params(&self) -> &Params {
        &self.params
    }
    pub fn time(&self) -> f64 {
        self.t
    }
    pub fn target(&self) -> Option<Target> {
        self.target
    }

    /// Notices for every operator (failsafes, refusals); drained by the caller.
    pub fn take_notices(&mut self, out: &mut Vec<Notice>) {
        out.append(&mut self.notices);
    }

    fn notice(&mut self, severity: Severity, text: &str) {
        self.notices.push(Notice {
            severity,
            text: text.to_string(),
        });
    }

    pub fn landed(&self) -> bool {
        self.plant.on_ground()
    }

    /// What the vehicle does now (a guided take-off counts as take-off).
    /// In the mode external setpoints fly (OFFBOARD, GUIDED).
    pub fn in_external_control(&self) -> bool {
        self.mode.behaviour() == Behaviour::External
    }

    pub fn behaviour(&self) -> Behaviour {
        match (self.mode.behaviour(), self.guided_takeoff) {
            (Behaviour::External, true) => Behaviour::Takeoff,
            (b, _) => b,
        }
    }

    fn capture_hold(&mut self) {
        let mut p = self.plant.true_state().pose;
        p[2] = p[2].max(0.0);
        self.hold = p;
    }

    fn setpoint_fresh(&self, t: f64) -> bool {
        t - self.last_setpoint_t <= self.params.get("COM_OF_LOSS_T")
    }

    // ------------------------------------------------------------------
    // Modes
    // ------------------------------------------------------------------

    /// Enter `mode` if the flavour's rules allow it now.
    pub fn request_mode(&mut self, t: f64, mode: Mode) -> Outcome {
        if mode == self.mode {
            return Outcome::Accepted;
        }
        match mode {
            // PX4's offboardCheck: a setpoint younger than COM_OF_LOSS_T
            // whose estimate (position or velocity) is valid; PX4 says why.
            Mode::Px4(Px4Mode::Offboard) if !self.has_position() => {
                self.notice(Severity::Critical, "Offboard not available: no local position");
                return Outcome::TemporarilyRejected;
            }
            Mode::Px4(Px4Mode::Offboard) if self.target.is_none() || !self.setpoint_fresh(t) => {
                self.notice(Severity::Critical, "Offboard not available: no offboard signal");
                return Outcome::TemporarilyRejected;
            }
            Mode::Copter(CopterMode::Guided) if !self.has_position() => {
                self.notice(Severity::Warning, "Mode change to GUIDED failed: requires position");
                return Outcome::Failed;
            }
            Mode::Px4(Px4Mode::Takeoff) => {
                if !self.armed {
                    return Outcome::TemporarilyRejected;
                }
                self.takeoff_alt = self.params.get("MIS_TAKEOFF_ALT");
            }
            Mode::Copter(CopterMode::Guided) => {
                // Stale setpoints from before do not fly the vehicle away.
                self.target = None;
            }
            _ => {}
        }
        self.set_mode(mode);
        Outcome::Accepted
    }

    fn set_mode(&mut self, mode: Mode) {
        tracing::debug!(from = self.mode.name(), to = mode.name(), "mode change");
        self.mode = mode;
        self.guided_takeoff = false;
        self.capture_hold();
    }

    /// Mode by name, as a pilot or ground station would pick it.
    pub fn request_mode_by_name(&mut self, t: f64, name: &str) -> Outcome {
        let mode = match self.flavour {
            AutopilotKind::Px4 => Px4Mode::from_name(name).map(Mode::Px4),
            AutopilotKind::ArduPilot => CopterMode::from_name(name).map(Mode::Copter),
        };
        match mode {
            Some(m) => self.request_mode(t, m),
            None => Outcome::Unsupported,
        }
    }

    // ------------------------------------------------------------------
    // Commands
    // ------------------------------------------------------------------

    /// Arm; `force` skips the checks (as the firmware's magic force does).
    pub fn arm(&mut self, t: f64, force: bool) -> Outcome {
        if self.armed {
            return Outcome::Accepted;
        }
        if self.behaviour() == Behaviour::Land && !force {
            return Outcome::Denied;
        }
        if !self.prearm_failures.is_empty() && !force {
            let text = self.prearm_failures[0].clone();
            self.notice(Severity::Critical, &text);
            return Outcome::Denied;
        }
        if let Mode::Px4(Px4Mode::Offboard) = self.mode {
            if !self.setpoint_fresh(t) && !force {
                return Outcome::Denied;
            }
        }
        self.armed = true;
        self.armed_at = t;
        self.flown = false;
        self.landed_since = None;
        self.capture_hold();
        Outcome::Accepted
    }

    /// Disarm; in the air only with `force`.
    pub fn request_disarm(&mut self, force: bool) -> Outcome {
        if !self.armed {
            return Outcome::Accepted;
        }
        if !self.landed() && !force {
            return Outcome::Denied;
        }
        self.disarm();
        Outcome::Accepted
    }

    fn disarm(&mut self) {
        self.armed = false;
        self.guided_takeoff = false;
        self.landed_since = None;
    }

    /// Take off to `altitude` above home (m), or to the firmware's default
    /// take-off height when `None` (PX4 MIS_TAKEOFF_ALT, Copter
    /// PILOT_TKOFF_ALT).
    pub fn takeoff(&mut self, t: f64, altitude: Option<f64>) -> Outcome {
        match self.flavour {
            AutopilotKind::Px4 => {
                if !self.armed {
                    return Outcome::TemporarilyRejected;
                }
                let alt = altitude.unwrap_or_else(|| self.params.get("MIS_TAKEOFF_ALT"));
                let r = self.request_mode(t, Mode::Px4(Px4Mode::Takeoff));
                self.takeoff_alt = alt;
                r
            }
            AutopilotKind::ArduPilot => {
                // Copter: GUIDED, armed, on the ground.
                if self.mode != Mode::Copter(CopterMode::Guided) || !self.armed || !self.landed() {
                    return Outcome::Failed;
                }
                let alt = match altitude {
                    Some(alt) => alt,
                    None => {
                        let cm = self.params.get("PILOT_TKOFF_ALT");
                        if cm > 0.0 {
                            cm / 100.0
                        } else {
                            return Outcome::Failed;
                        }
                    }
                };
                self.capture_hold();
                self.takeoff_alt = alt;
                self.guided_takeoff = true;
                Outcome::Accepted
            }
        }
    }

    /// Land where it is (armed only).
    pub fn land(&mut self, t: f64) -> Outcome {
        if !self.armed {
            return Outcome::TemporarilyRejected;
        }
        let m = match self.flavour {
            AutopilotKind::Px4 => Mode::Px4(Px4Mode::Land),
            AutopilotKind::ArduPilot => Mode::Copter(CopterMode::Land),
        };
        self.request_mode(t, m)
    }

    /// Run the pre-arm checks: each failure becomes a notice.
    pub fn run_prearm_checks(&mut self) {
        for text in self.prearm_failures.clone() {
            self.notice(Severity::Critical, &text);
        }
    }

    /// Copter outside GUIDED ignores external setpoints.
    pub fn ignores_setpoints_in_this_mode(&self) -> bool {
        self.flavour == AutopilotKind::ArduPilot && self.mode != Mode::Copter(CopterMode::Guided)
    }

    /// An external setpoint (already checked finite and converted to the
    /// paper frame by the front-end) arrives at `t`.
    pub fn set_target(&mut self, t: f64, target: Target) {
        self.target = Some(target);
        self.last_setpoint_t = t;
    }

    // ------------------------------------------------------------------
    // Physics and automatic transitions
    // ------------------------------------------------------------------

    /// Advance by `dt` to time `t` (the end of the step).
    pub fn step(&mut self, t: f64, dt: f64) {
        self.failsafes(t - dt);
        if self.plant.autopilot().is_some() {
            match self.autopilot_setpoint() {
                Some(sp) => self.plant.step_setpoint(&sp, dt),
                None => self.plant.idle(dt),
            }
        } else {
            let u = self.command_u();
            self.plant.step(&u, dt);
        }
        self.t = t;
        self.after_step(t);
        self.update_tilt(dt);
        self.meas = self.plant.measure();
    }

    fn failsafes(&mut self, t: f64) {
        match self.mode {
            Mode::Px4(Px4Mode::Offboard) if !self.setpoint_fresh(t) => {
                self.counters.failsafes += 1;
                let land = px4::offboard_loss_action_is_land(self.params.get("COM_OBL_RC_ACT"));
                let (next, what) = if land {
                    (Px4Mode::Land, "landing")
                } else {
                    (Px4Mode::Loiter, "holding")
                };
                tracing::info!(t, "offboard loss: {what}");
                self.set_mode(Mode::Px4(next));
                self.notice(Severity::Warning, &format!("Failsafe: offboard control lost, {what}"));
            }
            Mode::Copter(CopterMode::Guided) => {
                let timeout = self.params.get("GUID_TIMEOUT");
                if let Some(tg) = self.target {
                    if tg.has_velocity() && t - self.last_setpoint_t > timeout {
                        // Copter stops when velocity commands stop.
                        self.target = None;
                        self.capture_hold();
                    }
                }
            }
            _ => {}
        }
    }

    /// World ENU velocity and yaw rate the autopilot asks of its velocity loop.
    fn desired(&self) -> (f64, [f64; 3], f64) {
        let s = self.plant.true_state();
        let p = s.pose;
        let (kxy, kz, kyaw, vxy_max, vz_up, vz_dn) = match self.flavour {
            AutopilotKind::Px4 => (
                self.params.get("MPC_XY_P"),
                self.params.get("MPC_Z_P"),
                self.params.get("MC_YAW_P"),
                self.params.get("MPC_XY_VEL_MAX"),
                self.params.get("MPC_Z_VEL_MAX_UP"),
                self.params.get("MPC_Z_VEL_MAX_DN"),
            ),
            AutopilotKind::ArduPilot => (
                self.params.get("PSC_POSXY_P"),
                self.params.get("PSC_POSZ_P"),
                self.params.get("ATC_ANG_YAW_P"),
                self.params.get("WPNAV_SPEED") / 100.0,
                self.params.get("WPNAV_SPEED_UP") / 100.0,
                self.params.get("WPNAV_SPEED_DN") / 100.0,
            ),
        };
        let hold_pos = |target: [f64; 3]| -> [f64; 3] { [kxy * (target[0] - p[0]), kxy * (target[1] - p[1]), kz * (target[2] - p[2])] };
        let yaw_to = |yaw: f64| kyaw * wrap_pi(yaw - p[3]);
        let hold3 = [self.hold[0], self.hold[1], self.hold[2]];
        let (mut v, r) = match self.behaviour() {
            Behaviour::Hold => (hold_pos(hold3), yaw_to(self.hold[3])),
            Behaviour::Takeoff => {
                let speed = match self.flavour {
                    AutopilotKind::Px4 => self.params.get("MPC_TKO_SPEED"),
                    AutopilotKind::ArduPilot => self.params.get("WPNAV_SPEED_UP") / 100.0,
                };
                let mut v = hold_pos([self.hold[0], self.hold[1], self.takeoff_alt]);
                // At least 0.3 m/s so that the climb ends instead of creeping up.
                v[2] = v[2].clamp(0.3f64.min(speed), speed);
                (v, yaw_to(self.hold[3]))
            }
            Behaviour::Land => {
                let speed = match self.flavour {
                    AutopilotKind::Px4 => self.params.get("MPC_LAND_SPEED"),
                    AutopilotKind::ArduPilot => self.params.get("LAND_SPEED") / 100.0,
                };
                let mut v = hold_pos(hold3);
                v[2] = -speed;
                (v, yaw_to(self.hold[3]))
            }
            Behaviour::External => match self.target {
                Some(tg) => {
                    let mut v = [0.0; 3];
                    for i in 0..3 {
                        let ff = tg.vel[i].unwrap_or(0.0);
                        let fb = match tg.pos[i] {
                            Some(x) => (if i < 2 { kxy } else { kz }) * (x - p[i]),
                            None => 0.0,
                        };
                        v[i] = ff + fb;
                    }
                    let r = match (tg.yaw_rate, tg.yaw) {
                        (Some(r), _) => r,
                        (None, Some(y)) => yaw_to(y),
                        (None, None) => 0.0,
                    };
                    (v, r)
                }
                None => (hold_pos(hold3), yaw_to(self.hold[3])),
            },
        };
        clamp_norm2(&mut v, vxy_max);
        v[2] = v[2].clamp(-vz_dn, vz_up);
        (p[3], v, r)
    }

    /// What the vehicle's own position/velocity controller is asked to
    /// follow (autopilot plants); `None` while it rests on the ground.
    fn autopilot_setpoint(&self) -> Option<crate::core::autopilot::Setpoint> {
        use crate::core::autopilot::Setpoint;
        if !self.armed {
            // Motors off: a vehicle still in the air falls.
            return (!self.landed()).then(|| Setpoint::velocity([0.0, 0.0, -5.0], 0.0, None));
        }
        let (_, v, r) = self.desired();
        if self.landed() && v[2] <= 0.05 {
            // On the ground and not climbing: no sliding, no spinning.
            return None;
        }
        let h = self.hold;
        let hold_xy_yaw = |vz: f64| Setpoint {
            pos: [Some(h[0]), Some(h[1]), None],
            vel: [None, None, Some(vz)],
            yaw: Some(h[3]),
            ..Setpoint::default()
        };
        Some(match self.behaviour() {
            Behaviour::Hold => Setpoint::hold(&h),
            // PX4 climbs at MPC_TKO_SPEED; Copter climbs to a position
            // target, which its shaping reaches without overshoot.
            Behaviour::Takeoff if self.flavour == AutopilotKind::Px4 => hold_xy_yaw(v[2]),
            Behaviour::Takeoff => Setpoint::hold(&Vec4::new(h[0], h[1], self.takeoff_alt, h[3])),
            Behaviour::Land => hold_xy_yaw(v[2]),
            Behaviour::External => match self.target {
                Some(tg) => Setpoint {
                    pos: tg.pos,
                    vel: tg.vel,
                    acc: tg.acc,
                    yaw: tg.yaw,
                    yaw_rate: tg.yaw_rate.or(if tg.yaw.is_none() { Some(r) } else { None }),
                },
                None => Setpoint::hold(&h),
            },
        })
    }

    /// The plant command: the velocity loop's setpoint scaled per axis
    /// (u = v_body / v_max), clamped to [-1, 1].
    fn command_u(&self) -> Vec4 {
        if !self.armed {
            // Motors off: a vehicle still in the air falls.
            return if self.landed() {
                Vec4::zeros()
            } else {
                Vec4::new(0.0, 0.0, -1.0, 0.0)
            };
        }
        let (psi, v, r) = self.desired();
        if self.landed() && v[2] <= 0.05 {
            // On the ground and not climbing: no sliding, no spinning.
            return Vec4::zeros();
        }
        let body = crate::core::frames::world_to_body(psi, &Vec4::new(v[0], v[1], v[2], r));
        Vec4::from_fn(|i, _| (body[i] / self.scale[i]).clamp(-1.0, 1.0))
    }

    fn after_step(&mut self, t: f64) {
        if !self.prearm_failures.is_empty() && !self.armed && t - self.last_prearm_t >= 5.0 {
            self.last_prearm_t = t;
            self.run_prearm_checks();
        }
        let z = self.plant.true_state().pose[2];
        if self.behaviour() == Behaviour::Takeoff && z >= self.takeoff_alt - TAKEOFF_DONE_M {
            match self.flavour {
                AutopilotKind::Px4 => {
                    self.set_mode(Mode::Px4(Px4Mode::Loiter));
                    self.hold[2] = self.takeoff_alt;
                }
                AutopilotKind::ArduPilot => {
                    self.guided_takeoff = false;
                    self.capture_hold();
                    self.hold[2] = self.takeoff_alt;
                }
            }
        }
        if !self.armed {
            return;
        }
        if !self.landed() {
            self.flown = true;
            self.landed_since = None;
            return;
        }
        let since = *self.landed_since.get_or_insert(t);
        let (after_flight, before_flight) = match self.flavour {
            AutopilotKind::Px4 => (self.params.get("COM_DISARM_LAND"), self.params.get("COM_DISARM_PRFLT")),
            // Copter disarms as LAND completes and after DISARM_DELAY otherwise.
            AutopilotKind::ArduPilot => (
                if self.behaviour() == Behaviour::Land {
                    0.5
                } else {
                    self.params.get("DISARM_DELAY")
                },
                self.params.get("DISARM_DELAY"),
            ),
        };
        let disarm = if self.flown {
            after_flight > 0.0 && t - since >= after_flight
        } else {
            before_flight > 0.0 && t - self.armed_at >= before_flight && self.behaviour() != Behaviour::Takeoff
        };
        if disarm {
            tracing::info!(t, "auto-disarm on the ground");
            self.counters.auto_disarms += 1;
            self.disarm();
        }
    }

    /// Tilt from the body acceleration (including the turn's centripetal
    /// part): pitch down to speed up forward, roll right to go right;
    /// low-passed over 50 ms as an attitude loop would.
    fn update_tilt(&mut self, dt: f64) {
        const G: f64 = 9.81;
        const TAU_S: f64 = 0.05;
        let v = self.plant.true_state().vel_body;
        let dv = (v - self.prev_vel) / dt;
        self.prev_vel = v;
        let (ax, ay_left) = if self.landed() {
            (0.0, 0.0)
        } else {
            (dv[0] - v[3] * v[1], dv[1] + v[3] * v[0])
        };
        let a_frd = flu_to_frd([ax, ay_left, 0.0]);
        let target = [a_frd[1].atan2(G), -a_frd[0].atan2(G)];
        let k = dt / (TAU_S + dt);
        for (i, target) in target.iter().enumerate() {
            let next = self.tilt[i] + k * (target - self.tilt[i]);
            self.tilt_rate[i] = (next - self.tilt[i]) / dt;
            self.tilt[i] = next;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{embedded, Profile};
    use std::path::Path;

    const DT: f64 = 0.004;

    fn vehicle(flavour: AutopilotKind) -> SimVehicle {
        let p = Profile::parse(embedded::PX4_X500, Path::new("px4-x500.toml")).unwrap();
        SimVehicle::new(flavour, p.plant, p.command)
    }

    fn run(v: &mut SimVehicle, t: &mut f64, seconds: f64, target: Option<Target>) {
        let n = (seconds / DT).round() as usize;
        for k in 0..n {
            if let (Some(tg), 0) = (target, k % 12) {
                v.set_target(*t, tg);
            }
            *t += DT;
            v.step(*t, DT);
        }
    }

    fn east(speed: f64) -> Target {
        Target {
            vel: [Some(speed), Some(0.0), Some(0.0)],
            yaw: Some(0.0),
            ..Target::default()
        }
    }

    #[test]
    fn typed_inputs_fly_take_off_offboard_and_the_loss_failsafe() {
        let mut v = vehicle(AutopilotKind::Px4);
        let mut t = 0.0;
        assert_eq!(v.takeoff(t, None), Outcome::TemporarilyRejected);
        assert_eq!(v.arm(t, false), Outcome::Accepted);
        assert_eq!(v.takeoff(t, Some(3.0)), Outcome::Accepted);
        run(&mut v, &mut t, 6.0, None);
        assert!((v.truth().pose[2] - 3.0).abs() < 0.15, "{}", v.truth().pose);
        assert_eq!(v.mode(), Mode::Px4(Px4Mode::Loiter));
        // Offboard needs a fresh target first, and says why.
        assert_eq!(v.request_mode(t, Mode::Px4(Px4Mode::Offboard)), Outcome::TemporarilyRejected);
        let mut notices = Vec::new();
        v.take_notices(&mut notices);
        assert_eq!(notices[0].text, "Offboard not available: no offboard signal");
        v.set_target(t, east(1.0));
        assert_eq!(v.request_mode(t, Mode::Px4(Px4Mode::Offboard)), Outcome::Accepted);
        let x0 = v.truth().pose[0];
        run(&mut v, &mut t, 4.0, Some(east(1.0)));
        assert!(v.truth().pose[0] - x0 > 3.0, "flew east: {}", v.truth().pose);
        // Silence: COM_OF_LOSS_T later it holds and counts a failsafe.
        run(&mut v, &mut t, 1.2, None);
        assert_eq!(v.mode(), Mode::Px4(Px4Mode::Loiter));
        assert_eq!(v.counters().failsafes, 1);
        v.take_notices(&mut notices);
        assert_eq!(notices.last().map(|n| n.severity), Some(Severity::Warning));
        assert_eq!(v.request_disarm(false), Outcome::Denied);
        assert_eq!(v.land(t), Outcome::Accepted);
        run(&mut v, &mut t, 8.0, None);
        assert!(v.landed() && !v.armed());
        assert_eq!(v.counters().auto_disarms, 1);
    }

    #[test]
    fn copter_takeoff_rules_and_guided_velocity_timeout() {
        let mut v = vehicle(AutopilotKind::ArduPilot);
        let mut t = 0.0;
        assert!(v.ignores_setpoints_in_this_mode());
        assert_eq!(v.request_mode_by_name(t, "GUIDED"), Outcome::Accepted);
        assert_eq!(v.takeoff(t, Some(2.0)), Outcome::Failed, "disarmed");
        assert_eq!(v.arm(t, false), Outcome::Accepted);
        assert_eq!(v.takeoff(t, None), Outcome::Failed, "PILOT_TKOFF_ALT 0: no default height");
        assert_eq!(v.takeoff(t, Some(2.0)), Outcome::Accepted);
        run(&mut v, &mut t, 6.0, None);
        assert!(v.truth().pose[2] > 0.5);
        v.set_target(t, east(1.0));
        run(&mut v, &mut t, 2.9, None);
        assert!(v.target().is_some());
        run(&mut v, &mut t, 0.2, None);
        assert!(v.target().is_none(), "GUID_TIMEOUT stops it");
        assert_eq!(v.request_mode_by_name(t, "NOPE"), Outcome::Unsupported);
    }
}
