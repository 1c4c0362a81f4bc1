//! How multicopter autopilots follow offboard setpoints: pure models of
//! PX4's and ArduPilot's position/velocity controllers around a vehicle
//! whose acceleration answers the controller through an attitude lag and a
//! transport delay. Used by `sim` (autopilot profiles) and by the SITL
//! vehicle; no I/O, no clock: time advances only through `step`.
//!
//! Both autopilots close their loops in the world frame: a velocity setpoint
//! stays fixed in the world while the vehicle yaws (unlike the paper's
//! body-frame model, which remains the AR.Drone's plant).
//!
//! PX4 (`mc_pos_control/PositionControl`): velocity setpoint = position
//! error x MPC_XY_P + the setpoint's velocity; acceleration = velocity error
//! x MPC_XY_VEL_P_ACC + the setpoint's acceleration (`addIfNotNanVector3f`:
//! PX4 adds an acceleration feed-forward to velocity setpoints too); the
//! velocity loop is kept first order (`1 / MPC_XY_VEL_P_ACC` = its time
//! constant), horizontal acceleration limited by MPC_TILTMAX_AIR and
//! MPC_ACC_HOR_MAX.
//!
//! ArduPilot Copter GUIDED (`AC_PosControl::input_vel_accel_xy`,
//! `AP_Math/control.cpp`): the velocity setpoint is shaped by a square-root
//! controller of gain PSC_JERK_XY / WPNAV_ACCEL whose correction is limited
//! to WPNAV_ACCEL and jerk-limited by PSC_JERK_XY; the setpoint's
//! acceleration is added before the jerk limit. The shaped velocity is
//! integrated into a position target that the position controller holds
//! (PSC_POSXY_P; GUID_OPTIONS leaves position stabilisation on by default),
//! then a velocity PID (PSC_VELXY_P/I/D) adds the shaped acceleration.
//! Position setpoints are shaped the same way with `shape_pos_vel_accel`.
//! Vertically the same with WPNAV_ACCEL_Z, PSC_JERK_Z, PSC_POSZ_P, PSC_VELZ_P.

use crate::core::frames::{wrap_pi, PerAxis, Vec4};
use crate::core::model::VehicleState;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Standard gravity (m/s^2).
pub const G: f64 = 9.80665;

/// Which autopilot: the one the bridge drives (`autopilot = "px4"` or
/// `"ardupilot"` in a config file), the one a SITL impersonates, and whose
/// setpoint handling a model follows. The one type for the idea, here at the
/// bottom so that every layer can name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AutopilotKind {
    /// PX4: OFFBOARD mode.
    #[default]
    Px4,
    /// ArduPilot Copter: GUIDED mode.
    #[serde(rename = "ardupilot")]
    ArduPilot,
}

impl AutopilotKind {
    /// The config-file spelling (`autopilot = "px4"`), also the prefix of
    /// the doctor's check ids.
    pub fn name(self) -> &'static str {
        match self {
            AutopilotKind::Px4 => "px4",
            AutopilotKind::ArduPilot => "ardupilot",
        }
    }
}

impl std::fmt::Display for AutopilotKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            AutopilotKind::Px4 => "PX4",
            AutopilotKind::ArduPilot => "ArduPilot",
        })
    }
}

/// A setpoint as the autopilot takes it, in the paper's world frame (ENU,
/// yaw CCW). `None` = the field is ignored (its type_mask bit set).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Setpoint {
    pub pos: [Option<f64>; 3],
    pub vel: [Option<f64>; 3],
    pub acc: [Option<f64>; 3],
    pub yaw: Option<f64>,
    pub yaw_rate: Option<f64>,
}

impl Setpoint {
    /// Hold `pose` (position and yaw).
    pub fn hold(pose: &Vec4) -> Setpoint {
        Setpoint {
            pos: [Some(pose[0]), Some(pose[1]), Some(pose[2])],
            yaw: Some(pose[3]),
            ..Setpoint::default()
        }
    }

    /// World velocity and yaw rate, with an optional acceleration feed-forward.
    pub fn velocity(v: [f64; 3], yaw_rate: f64, acc: Option<[f64; 3]>) -> Setpoint {
        Setpoint {
            vel: v.map(Some),
            acc: acc.map(|a| a.map(Some)).unwrap_or_default(),
            yaw_rate: Some(yaw_rate),
            ..Setpoint::default()
        }
    }

    pub fn has_velocity(&self) -> bool {
        self.vel.iter().any(Option::is_some)
    }

    /// Every given field is finite.
    pub fn is_finite(&self) -> bool {
        self.pos
            .iter()
            .chain(&self.vel)
            .chain(&self.acc)
            .chain([&self.yaw, &self.yaw_rate])
            .all(|v| v.is_none_or(f64::is_finite))
    }
}

/// Parameters of an autopilot model, named after the firmware's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotParams {
    pub kind: AutopilotKind,
    /// Time constants `[x, y, z]` of the vehicle's acceleration answering the
    /// controller's (attitude and thrust loops), s.
    pub accel_lag_s: [f64; 3],
    /// Yaw-rate response time constant, s.
    pub yaw_rate_tau_s: f64,
    /// Transport delay of the controller's output per axis `[x, y, z, yaw]`
    /// (estimator, attitude loop, bus), s. A profile gives one value for
    /// every axis or four: PX4 SIH answers a horizontal setpoint 0.2 s late
    /// and a vertical one at once (docs/estimate-model.md).
    #[serde(deserialize_with = "PerAxis::deserialize_axes")]
    pub delay_s: [f64; 4],
    /// Largest tilt in flight (PX4 MPC_TILTMAX_AIR; ArduPilot ANGLE_MAX), deg.
    pub tilt_max_deg: f64,
    /// Horizontal speed limit (PX4 MPC_XY_VEL_MAX; ArduPilot WPNAV_SPEED/100), m/s.
    pub vel_max_xy: f64,
    /// Climb and descent limits, m/s.
    pub vel_max_up: f64,
    pub vel_max_down: f64,
    /// Position P gains (PX4 MPC_XY_P, MPC_Z_P; ArduPilot PSC_POSXY_P, PSC_POSZ_P), 1/s.
    pub pos_p_xy: f64,
    pub pos_p_z: f64,
    /// Velocity loop P gains (PX4 MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC;
    /// ArduPilot PSC_VELXY_P, PSC_VELZ_P), 1/s.
    pub vel_p_xy: f64,
    pub vel_p_z: f64,
    /// Velocity loop I gains (PX4 MPC_XY_VEL_I_ACC, MPC_Z_VEL_I_ACC;
    /// ArduPilot PSC_VELXY_I, PSC_VELZ_I), 1/s^2.
    pub vel_i_xy: f64,
    pub vel_i_z: f64,
    /// Velocity loop D gain (PX4 MPC_XY_VEL_D_ACC, on the measured
    /// acceleration; ArduPilot PSC_VELXY_D, on the error), s.
    pub vel_d_xy: f64,
    /// Horizontal and vertical acceleration limits (PX4 MPC_ACC_HOR_MAX,
    /// MPC_ACC_UP_MAX; ArduPilot WPNAV_ACCEL/100, WPNAV_ACCEL_Z/100), m/s^2.
    pub acc_max_xy: f64,
    pub acc_max_z: f64,
    /// Jerk limits of ArduPilot's setpoint shaping (PSC_JERK_XY, PSC_JERK_Z), m/s^3.
    pub jerk_max_xy: f64,
    pub jerk_max_z: f64,
    /// Yaw: angle P gain (1/s) and rate limit (rad/s).
    pub yaw_p: f64,
    pub yaw_rate_max: f64,
    /// Drag of the air-relative velocity (wind acts through it), 1/s.
    pub drag_per_s: f64,
}

impl AutopilotParams {
    /// PX4 v1.14+ multicopter defaults (MPC_*), with an x500-class response.
    pub const PX4: AutopilotParams = AutopilotParams {
        kind: AutopilotKind::Px4,
        accel_lag_s: [0.08, 0.08, 0.08],
        yaw_rate_tau_s: 0.25,
        delay_s: [0.02; 4],
        tilt_max_deg: 45.0,
        vel_max_xy: 12.0,
        vel_max_up: 3.0,
        vel_max_down: 1.5,
        pos_p_xy: 0.95,
        pos_p_z: 1.0,
        vel_p_xy: 1.8,
        vel_p_z: 4.0,
        vel_i_xy: 0.4,
        vel_i_z: 2.0,
        vel_d_xy: 0.0,
        acc_max_xy: 5.0,
        acc_max_z: 4.0,
        jerk_max_xy: 0.0,
        jerk_max_z: 0.0,
        yaw_p: 2.8,
        yaw_rate_max: 3.49,
        drag_per_s: 0.25,
    };

    /// ArduPilot Copter 4.x defaults (PSC_*, WPNAV_*, ANGLE_MAX). The lag and
    /// delay are calibrated against Copter's own SITL (tests/suite/autopilot_calibration.rs):
    /// the attitude loop's feed-forward makes the acceleration answer within
    /// about 50 ms, and that SITL adds no measurable transport delay.
    pub const ARDUPILOT: AutopilotParams = AutopilotParams {
        kind: AutopilotKind::ArduPilot,
        accel_lag_s: [0.05, 0.05, 0.1],
        yaw_rate_tau_s: 0.2,
        delay_s: [0.0; 4],
        tilt_max_deg: 30.0,
        vel_max_xy: 10.0,
        vel_max_up: 2.5,
        vel_max_down: 1.5,
        pos_p_xy: 1.0,
        pos_p_z: 1.0,
        vel_p_xy: 2.0,
        vel_p_z: 5.0,
        vel_i_xy: 1.0,
        vel_i_z: 0.0,
        vel_d_xy: 0.5,
        acc_max_xy: 2.5,
        acc_max_z: 1.0,
        jerk_max_xy: 5.0,
        jerk_max_z: 5.0,
        yaw_p: 4.5,
        yaw_rate_max: 1.57,
        drag_per_s: 0.25,
    };

    pub fn defaults(kind: AutopilotKind) -> AutopilotParams {
        match kind {
            AutopilotKind::Px4 => AutopilotParams::PX4,
            AutopilotKind::ArduPilot => AutopilotParams::ARDUPILOT,
        }
    }

    /// Largest horizontal acceleration the vehicle will produce, m/s^2.
    pub fn horizontal_accel_limit(&self) -> f64 {
        let tilt = self.tilt_max_deg.to_radians().tan() * G;
        match self.kind {
            AutopilotKind::Px4 => tilt.min(self.acc_max_xy),
            // The shaping limit applies to the shaped setpoint; the lean
            // angle limit to everything the PID adds.
            AutopilotKind::ArduPilot => tilt,
        }
    }

    /// `(key, value, reason)` of the first out-of-range entry.
    pub fn check(&self) -> Result<(), (&'static str, f64, &'static str)> {
        let positive = [
            ("accel_lag_s[0]", self.accel_lag_s[0]),
            ("accel_lag_s[1]", self.accel_lag_s[1]),
            ("accel_lag_s[2]", self.accel_lag_s[2]),
            ("yaw_rate_tau_s", self.yaw_rate_tau_s),
            ("vel_max_xy", self.vel_max_xy),
            ("vel_max_up", self.vel_max_up),
            ("vel_max_down", self.vel_max_down),
            ("vel_p_xy", self.vel_p_xy),
            ("vel_p_z", self.vel_p_z),
            ("acc_max_xy", self.acc_max_xy),
            ("acc_max_z", self.acc_max_z),
            ("yaw_p", self.yaw_p),
            ("yaw_rate_max", self.yaw_rate_max),
        ];
        for (k, v) in positive {
            if !(v.is_finite() && v > 0.0 && v < 1e3) {
                return Err((k, v, "must be finite, > 0 and < 1000"));
            }
        }
        let non_negative = [
            ("delay_s[0]", self.delay_s[0]),
            ("delay_s[1]", self.delay_s[1]),
            ("delay_s[2]", self.delay_s[2]),
            ("delay_s[3]", self.delay_s[3]),
            ("pos_p_xy", self.pos_p_xy),
            ("pos_p_z", self.pos_p_z),
            ("vel_i_xy", self.vel_i_xy),
            ("vel_i_z", self.vel_i_z),
            ("vel_d_xy", self.vel_d_xy),
            ("jerk_max_xy", self.jerk_max_xy),
            ("jerk_max_z", self.jerk_max_z),
            ("drag_per_s", self.drag_per_s),
        ];
        for (k, v) in non_negative {
            if !(v.is_finite() && (0.0..1e3).contains(&v)) {
                return Err((k, v, "must be finite, >= 0 and < 1000"));
            }
        }
        if let Some(&d) = self.delay_s.iter().find(|d| **d > 2.0) {
            return Err(("delay_s", d, "must be at most 2 s"));
        }
        if !(self.tilt_max_deg.is_finite() && self.tilt_max_deg > 1.0 && self.tilt_max_deg < 89.0) {
            return Err(("tilt_max_deg", self.tilt_max_deg, "must be in (1, 89) deg"));
        }
        if self.kind == AutopilotKind::ArduPilot && (self.jerk_max_xy <= 0.0 || self.jerk_max_z <= 0.0) {
            return Err(("jerk_max_xy", self.jerk_max_xy, "ArduPilot shapes with a jerk limit: must be > 0"));
        }
        Ok(())
    }
}

impl Default for AutopilotParams {
    fn default() -> Self {
        AutopilotParams::PX4
    }
}

/// ArduPilot's square-root controller (`sqrt_controller`): linear `p * error`
/// near zero, `sqrt(2 a (|e| - a / 2p^2))` beyond, never overshooting in `dt`.
pub fn sqrt_controller(error: f64, p: f64, second_ord_lim: f64, dt: f64) -> f64 {
    if !(error.is_finite() && p.is_finite() && second_ord_lim.is_finite()) {
        // No correction from a value that is not a number.
        return 0.0;
    }
    let rate = if second_ord_lim <= 0.0 {
        error * p
    } else if p == 0.0 {
        error.signum() * (2.0 * second_ord_lim * error.abs()).sqrt()
    } else {
        let linear_dist = second_ord_lim / (p * p);
        if error.abs() > linear_dist {
            error.signum() * (2.0 * second_ord_lim * (error.abs() - linear_dist / 2.0)).sqrt()
        } else {
            error * p
        }
    };
    if dt > 0.0 {
        // Never overshoot the error within one step.
        rate.max(-error.abs() / dt).min(error.abs() / dt)
    } else {
        rate
    }
}

/// The 2D form: the same law along the error vector.
fn sqrt_controller_2d(error: [f64; 2], p: f64, second_ord_lim: f64, dt: f64) -> [f64; 2] {
    let n = error[0].hypot(error[1]);
    if n <= 0.0 {
        return [0.0; 2];
    }
    let r = sqrt_controller(n, p, second_ord_lim, dt);
    [error[0] / n * r, error[1] / n * r]
}

fn limit_norm2(v: &mut [f64; 2], max: f64) {
    let n = v[0].hypot(v[1]);
    if n > max && n > 0.0 {
        v[0] *= max / n;
        v[1] *= max / n;
    }
}

/// ArduPilot's kinematic shaping state of one axis group: the position
/// target, the shaped (desired) velocity and acceleration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Shaper {
    pos: [f64; 3],
    vel: [f64; 3],
    acc: [f64; 3],
}

/// The vehicle under its autopilot: world position and velocity, yaw and
/// yaw rate, the autopilot's internal states.
#[derive(Debug, Clone)]
pub struct AutopilotVehicle {
    params: AutopilotParams,
    t: f64,
    pos: [f64; 3],
    vel: [f64; 3],
    /// Acceleration the vehicle produces (after lag), excluding drag.
    acc: [f64; 3],
    /// The vehicle's whole acceleration over the last step, drag included
    /// (what PX4's velocity D term sees as the velocity's derivative).
    acc_total: [f64; 3],
    yaw: f64,
    yaw_rate: f64,
    /// Controller outputs waiting out the transport delay: (time,
    /// `[acc x, acc y, acc z, yaw rate]`).
    delay_line: VecDeque<(f64, [f64; 4])>,
    /// The delayed output per axis (zero before anything arrives).
    delayed: [f64; 4],
    shaper: Shaper,
    /// The setpoint as the autopilot integrates it between updates.
    input: Setpoint,
    vel_int: [f64; 3],
    prev_vel_err: [f64; 2],
    /// Produced acceleration per unit commanded (1 / mass ratio of a payload).
    accel_gain: f64,
    on_ground: bool,
    ground_contact: bool,
}

impl AutopilotVehicle {
    /// At rest at `pose` (world, z up); `ground_contact` keeps it above z = 0.
    pub fn new(params: AutopilotParams, pose: [f64; 4], ground_contact: bool) -> AutopilotVehicle {
        let pos = [pose[0], pose[1], pose[2]];
        AutopilotVehicle {
            params,
            t: 0.0,
            pos,
            vel: [0.0; 3],
            acc: [0.0; 3],
            acc_total: [0.0; 3],
            yaw: wrap_pi(pose[3]),
            yaw_rate: 0.0,
            delay_line: VecDeque::new(),
            delayed: [0.0; 4],
            shaper: Shaper { pos, ..Shaper::default() },
            input: Setpoint::hold(&Vec4::from(pose)),
            vel_int: [0.0; 3],
            prev_vel_err: [0.0; 2],
            accel_gain: 1.0,
            on_ground: ground_contact && pose[2] <= 0.0,
            ground_contact,
        }
    }

    pub fn params(&self) -> &AutopilotParams {
        &self.params
    }

    /// Change parameters in flight (PARAM_SET); states are kept.
    pub fn set_params(&mut self, params: AutopilotParams) {
        if params.check().is_ok() {
            self.params = params;
        }
    }

    /// A payload changes the mass by `ratio`: the same thrust gives `1 / ratio`
    /// of the acceleration until the autopilot's integrators catch up.
    pub fn set_mass_ratio(&mut self, ratio: f64) {
        if ratio.is_finite() && ratio > 0.1 {
            self.accel_gain = 1.0 / ratio;
        }
    }

    pub fn time(&self) -> f64 {
        self.t
    }

    /// True state in the controller's form (pose, body velocity).
    pub fn state(&self) -> VehicleState {
        let world = Vec4::new(self.vel[0], self.vel[1], self.vel[2], self.yaw_rate);
        VehicleState {
            pose: Vec4::new(self.pos[0], self.pos[1], self.pos[2], self.yaw),
            vel_body: crate::core::frames::world_to_body(self.yaw, &world),
        }
    }

    /// World velocity `[vx, vy, vz]`.
    pub fn velocity_world(&self) -> [f64; 3] {
        self.vel
    }

    /// Acceleration the vehicle produces, world frame.
    pub fn acceleration_world(&self) -> [f64; 3] {
        self.acc
    }

    /// Resting on the ground.
    pub fn on_ground(&self) -> bool {
        self.on_ground
    }

    /// Place the vehicle at rest at `pose` and reset the controller there.
    pub fn reset(&mut self, pose: [f64; 4]) {
        *self = AutopilotVehicle {
            accel_gain: self.accel_gain,
            ..AutopilotVehicle::new(self.params, pose, self.ground_contact)
        };
    }

    /// A new setpoint arrived. Non-finite setpoints are refused (false).
    pub fn set_setpoint(&mut self, sp: Setpoint) -> bool {
        if !sp.is_finite() {
            return false;
        }
        let was_velocity = self.input.has_velocity() && self.input.pos.iter().all(Option::is_none);
        let is_velocity = sp.has_velocity() && sp.pos.iter().all(Option::is_none);
        if was_velocity != is_velocity {
            // A change of control form starts the shaping from the vehicle's state.
            self.shaper = Shaper {
                pos: self.pos,
                vel: self.vel,
                acc: self.shaper.acc,
            };
        }
        self.input = sp;
        true
    }

    pub fn setpoint(&self) -> &Setpoint {
        &self.input
    }

    /// Advance by `dt` (s) in a world wind `wind` (m/s, ENU).
    pub fn step(&mut self, dt: f64, wind: [f64; 3]) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let (acc_cmd, yaw_rate_cmd) = match self.params.kind {
            AutopilotKind::Px4 => self.px4_control(dt),
            AutopilotKind::ArduPilot => self.ardupilot_control(dt),
        };
        let (acc_cmd, yaw_rate_cmd) = self.delay((acc_cmd, yaw_rate_cmd));
        let p = self.params;
        // Attitude/thrust response: first order towards the command.
        for (i, cmd) in acc_cmd.iter().enumerate() {
            let k = 1.0 - (-dt / p.accel_lag_s[i]).exp();
            self.acc[i] += k * (cmd - self.acc[i]);
        }
        let k = 1.0 - (-dt / p.yaw_rate_tau_s).exp();
        self.yaw_rate += k * (yaw_rate_cmd - self.yaw_rate);
        // Thrust acts on the payload's mass; gravity does not scale.
        let produced = [
            self.accel_gain * self.acc[0],
            self.accel_gain * self.acc[1],
            self.accel_gain * (self.acc[2] + G) - G,
        ];
        for i in 0..3 {
            let a = produced[i] + p.drag_per_s * (wind[i] - self.vel[i]);
            self.acc_total[i] = a;
            self.pos[i] += self.vel[i] * dt + 0.5 * a * dt * dt;
            self.vel[i] += a * dt;
        }
        self.yaw = wrap_pi(self.yaw + self.yaw_rate * dt);
        self.t += dt;
        if self.ground_contact && self.pos[2] <= 0.0 {
            self.pos[2] = 0.0;
            if self.vel[2] <= 0.0 {
                self.vel = [0.0; 3];
                self.yaw_rate = 0.0;
                self.on_ground = true;
            }
        } else {
            self.on_ground = false;
        }
    }

    fn delay(&mut self, out: ([f64; 3], f64)) -> ([f64; 3], f64) {
        let delays = self.params.delay_s;
        let longest = delays.iter().copied().fold(0.0, f64::max);
        if longest <= 0.0 {
            return out;
        }
        self.delay_line.push_back((self.t, [out.0[0], out.0[1], out.0[2], out.1]));
        // No axis reads older than the newest output due for the longest delay.
        let oldest_due = self.t - longest + 1e-12;
        while self.delay_line.len() > 1 && self.delay_line[1].0 <= oldest_due {
            self.delay_line.pop_front();
        }
        // Axes with the delay of the axis before them (one value in the
        // profile: every axis) share its search.
        let mut searched: Option<(f64, usize)> = None;
        for (i, d) in delays.iter().enumerate() {
            let sent = match searched {
                Some((prev, n)) if prev == *d => n,
                _ => {
                    let due = self.t - d.max(0.0) + 1e-12;
                    self.delay_line.partition_point(|e| e.0 <= due)
                }
            };
            searched = Some((*d, sent));
            if sent > 0 {
                self.delayed[i] = self.delay_line[sent - 1].1[i];
            }
        }
        let d = self.delayed;
        ([d[0], d[1], d[2]], d[3])
    }

    fn yaw_rate_command(&self) -> f64 {
        let p = &self.params;
        let r = match (self.input.yaw_rate, self.input.yaw) {
            (Some(r), _) => r,
            (None, Some(y)) => p.yaw_p * wrap_pi(y - self.yaw),
            (None, None) => 0.0,
        };
        r.clamp(-p.yaw_rate_max, p.yaw_rate_max)
    }

    /// Integrate the setpoint's velocity and acceleration between updates,
    /// as both autopilots do for a setpoint held over their faster loop.
    fn advance_input(&mut self, dt: f64) {
        for i in 0..3 {
            if let (Some(v), Some(a)) = (self.input.vel[i], self.input.acc[i]) {
                if let Some(x) = self.input.pos[i] {
                    self.input.pos[i] = Some(x + v * dt + 0.5 * a * dt * dt);
                }
                self.input.vel[i] = Some(v + a * dt);
            } else if let (Some(x), Some(v)) = (self.input.pos[i], self.input.vel[i]) {
                self.input.pos[i] = Some(x + v * dt);
            }
        }
    }

    fn px4_control(&mut self, dt: f64) -> ([f64; 3], f64) {
        let p = self.params;
        let sp = self.input;
        let mut vel_sp: [f64; 3] = std::array::from_fn(|i| {
            let kp = if i < 2 { p.pos_p_xy } else { p.pos_p_z };
            let fb = sp.pos[i].map(|x| kp * (x - self.pos[i])).unwrap_or(0.0);
            fb + sp.vel[i].unwrap_or(0.0)
        });
        let mut xy = [vel_sp[0], vel_sp[1]];
        limit_norm2(&mut xy, p.vel_max_xy);
        vel_sp[0] = xy[0];
        vel_sp[1] = xy[1];
        vel_sp[2] = vel_sp[2].clamp(-p.vel_max_down, p.vel_max_up);
        let mut acc = [0.0; 3];
        for i in 0..3 {
            let (kp, ki) = if i < 2 { (p.vel_p_xy, p.vel_i_xy) } else { (p.vel_p_z, p.vel_i_z) };
            let err = vel_sp[i] - self.vel[i];
            // MPC_XY_VEL_D_ACC acts on the measured velocity's derivative.
            let kd = if i < 2 { p.vel_d_xy } else { 0.0 };
            acc[i] = kp * err + self.vel_int[i] + sp.acc[i].unwrap_or(0.0) - kd * self.acc_total[i];
            self.vel_int[i] = (self.vel_int[i] + ki * err * dt).clamp(-G, G);
        }
        let mut xy = [acc[0], acc[1]];
        limit_norm2(&mut xy, p.horizontal_accel_limit());
        acc[0] = xy[0];
        acc[1] = xy[1];
        // Thrust-to-weight 2: at most 1 g up (MPC_ACC_UP_MAX bounds PX4's
        // own trajectories, not the thrust an offboard setpoint may ask for).
        acc[2] = acc[2].clamp(-G, G);
        self.advance_input(dt);
        (acc, self.yaw_rate_command())
    }

    fn ardupilot_control(&mut self, dt: f64) -> ([f64; 3], f64) {
        let p = self.params;
        let sp = self.input;
        let s = &mut self.shaper;
        // Move the shaped targets forward (update_pos_vel_accel).
        for i in 0..3 {
            s.pos[i] += s.vel[i] * dt + 0.5 * s.acc[i] * dt * dt;
            s.vel[i] += s.acc[i] * dt;
        }
        let pos_given = sp.pos.iter().any(Option::is_some);
        let vel_in = sp.vel.map(|v| v.unwrap_or(0.0));
        let acc_in = sp.acc.map(|a| a.unwrap_or(0.0));
        // Horizontal shaping.
        // Horizontal shaping (Copter 4.x `shape_pos_vel_accel_xy` and
        // `shape_vel_accel_xy`): a position error becomes a velocity
        // correction of gain PSC_JERK_XY / (2 WPNAV_ACCEL), braking limited to
        // WPNAV_ACCEL / sqrt(2) for corners; the velocity error becomes an
        // acceleration of gain PSC_JERK_XY / WPNAV_ACCEL, limited to WPNAV_ACCEL.
        let kpa = p.jerk_max_xy / p.acc_max_xy;
        let mut vel_target = [vel_in[0], vel_in[1]];
        if pos_given {
            let pos_in = [sp.pos[0].unwrap_or(s.pos[0]), sp.pos[1].unwrap_or(s.pos[1])];
            let mut corr = sqrt_controller_2d(
                [pos_in[0] - s.pos[0], pos_in[1] - s.pos[1]],
                0.5 * kpa,
                p.acc_max_xy * std::f64::consts::FRAC_1_SQRT_2,
                dt,
            );
            limit_norm2(&mut corr, p.vel_max_xy);
            vel_target[0] += corr[0];
            vel_target[1] += corr[1];
        }
        let mut a = sqrt_controller_2d([vel_target[0] - s.vel[0], vel_target[1] - s.vel[1]], kpa, p.jerk_max_xy, dt);
        limit_norm2(&mut a, p.acc_max_xy);
        let target_acc_xy = [a[0] + acc_in[0], a[1] + acc_in[1]];
        // shape_accel_xy: jerk limit.
        let mut da = [target_acc_xy[0] - s.acc[0], target_acc_xy[1] - s.acc[1]];
        limit_norm2(&mut da, p.jerk_max_xy * dt);
        s.acc[0] += da[0];
        s.acc[1] += da[1];
        // Vertical shaping.
        let kpa_z = p.jerk_max_z / p.acc_max_z;
        let vel_target_z = vel_in[2]
            + sp.pos[2]
                .map(|z| sqrt_controller(z - s.pos[2], 0.5 * kpa_z, p.acc_max_z * std::f64::consts::FRAC_1_SQRT_2, dt))
                .unwrap_or(0.0);
        let target_acc_z = sqrt_controller(vel_target_z - s.vel[2], kpa_z, p.jerk_max_z, dt).clamp(-p.acc_max_z, p.acc_max_z) + acc_in[2];
        s.acc[2] += (target_acc_z - s.acc[2]).clamp(-p.jerk_max_z * dt, p.jerk_max_z * dt);
        let shaper = *s;
        // Position controller (update_xy_controller / update_z_controller).
        let pos_err_xy = [shaper.pos[0] - self.pos[0], shaper.pos[1] - self.pos[1]];
        let corr = sqrt_controller_2d(pos_err_xy, p.pos_p_xy, p.acc_max_xy, dt);
        let vel_target = [
            corr[0] + shaper.vel[0],
            corr[1] + shaper.vel[1],
            sqrt_controller(shaper.pos[2] - self.pos[2], p.pos_p_z, p.acc_max_z, dt) + shaper.vel[2],
        ];
        let mut acc = [0.0; 3];
        for i in 0..2 {
            let err = vel_target[i] - self.vel[i];
            let d = if dt > 0.0 { (err - self.prev_vel_err[i]) / dt } else { 0.0 };
            self.prev_vel_err[i] = err;
            acc[i] = p.vel_p_xy * err + self.vel_int[i] + p.vel_d_xy * d + shaper.acc[i];
            self.vel_int[i] = (self.vel_int[i] + p.vel_i_xy * err * dt).clamp(-p.acc_max_xy, p.acc_max_xy);
        }
        let err_z = vel_target[2] - self.vel[2];
        acc[2] = p.vel_p_z * err_z + self.vel_int[2] + shaper.acc[2];
        self.vel_int[2] = (self.vel_int[2] + p.vel_i_z * err_z * dt).clamp(-G, G);
        let mut xy = [acc[0], acc[1]];
        limit_norm2(&mut xy, p.horizontal_accel_limit());
        acc[0] = xy[0];
        acc[1] = xy[1];
        acc[2] = acc[2].clamp(-G, G);
        self.advance_input(dt);
        (acc, self.yaw_rate_command())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kind_is_spelled_as_config_files_and_the_cli_write_it() {
        for (kind, name, shown) in [
            (AutopilotKind::Px4, "px4", "PX4"),
            (AutopilotKind::ArduPilot, "ardupilot", "ArduPilot"),
        ] {
            assert_eq!(kind.name(), name);
            assert_eq!(kind.to_string(), shown);
            assert_eq!(serde_json::to_string(&kind).unwrap(), format!("\"{name}\""));
            assert_eq!(serde_json::from_str::<AutopilotKind>(&format!("\"{name}\"")).unwrap(), kind);
        }
        assert!(serde_json::from_str::<AutopilotKind>("\"ArduPilot\"").is_err(), "one spelling");
        assert_eq!(AutopilotKind::default(), AutopilotKind::Px4);
    }

    fn fly(params: AutopilotParams, sp: Setpoint, seconds: f64) -> AutopilotVehicle {
        let mut v = AutopilotVehicle::new(params, [0.0, 0.0, 5.0, 0.0], false);
        v.set_setpoint(sp);
        let dt = 1.0 / 250.0;
        for _ in 0..(seconds / dt) as usize {
            v.step(dt, [0.0; 3]);
        }
        v
    }

    #[test]
    fn both_reach_a_velocity_setpoint_in_the_world_frame_while_turning() {
        for params in [AutopilotParams::PX4, AutopilotParams::ARDUPILOT] {
            // MAVSDK's set_velocity_ned(1, 0, 0) with a turn to north:
            // east velocity must stay zero whatever the yaw does.
            let v = fly(
                params,
                Setpoint {
                    vel: [Some(0.0), Some(1.0), Some(0.0)],
                    yaw: Some(std::f64::consts::FRAC_PI_2),
                    ..Setpoint::default()
                },
                8.0,
            );
            let w = v.velocity_world();
            assert!((w[1] - 1.0).abs() < 0.02, "{:?}: {w:?}", params.kind);
            assert!(
                w[0].abs() < 0.02 && v.state().pose[0].abs() < 0.05,
                "{:?}: drift {w:?} {:?}",
                params.kind,
                v.state().pose
            );
        }
    }

    #[test]
    fn each_axis_waits_out_its_own_delay() {
        let mut p = AutopilotParams::PX4;
        p.delay_s = [0.2, 0.2, 0.0, 0.35];
        let sp = Setpoint::velocity([1.0, 0.0, 0.5], 0.0, None);
        let sp = Setpoint { yaw_rate: Some(1.0), ..sp };
        // Before the horizontal delay has passed only z moves.
        let early = fly(p, sp, 0.15);
        assert_eq!(early.velocity_world()[0], 0.0);
        assert!(early.velocity_world()[2] > 0.05, "{:?}", early.velocity_world());
        assert_eq!(early.yaw_rate, 0.0);
        // Past it x moves; yaw still waits out its longer delay.
        let later = fly(p, sp, 0.3);
        assert!(later.velocity_world()[0] > 0.01, "{:?}", later.velocity_world());
        assert_eq!(later.yaw_rate, 0.0);
        assert!(fly(p, sp, 0.45).yaw_rate > 0.1);
        // One delay for every axis (a profile's scalar) holds z back too.
        p.delay_s = [0.2; 4];
        assert_eq!(fly(p, sp, 0.15).velocity_world()[2], 0.0);
    }

    #[test]
    fn a_profile_gives_one_delay_or_four() {
        let one: AutopilotParams = toml::from_str("delay_s = 0.1").expect("one value");
        assert_eq!(one.delay_s, [0.1; 4]);
        let four: AutopilotParams = toml::from_str("delay_s = [0.2, 0.2, 0.0, 0.35]").expect("four values");
        assert_eq!(four.delay_s, [0.2, 0.2, 0.0, 0.35]);
        let err = toml::from_str::<AutopilotParams>("delay_s = [0.2, 0.2]").expect_err("two values");
        assert!(err.to_string().contains("[x, y, z, yaw]"), "{err}");
        let mut bad = AutopilotParams::PX4;
        bad.delay_s[3] = 2.5;
        assert_eq!(bad.check().map_err(|e| e.0), Err("delay_s"));
        bad.delay_s[3] = f64::NAN;
        assert_eq!(bad.check().map_err(|e| e.0), Err("delay_s[3]"));
    }

    #[test]
    fn px4_first_order_loop_has_its_time_constant() {
        let mut p = AutopilotParams::PX4;
        p.vel_i_xy = 0.0;
        p.accel_lag_s = [1e-3; 3];
        p.delay_s = [0.0; 4];
        p.drag_per_s = 0.0;
        let tau = 1.0 / p.vel_p_xy;
        let v = fly(p, Setpoint::velocity([1.0, 0.0, 0.0], 0.0, None), tau);
        let expected = 1.0 - (-1.0f64).exp();
        assert!((v.velocity_world()[0] - expected).abs() < 0.01, "{:?}", v.velocity_world());
    }

    #[test]
    fn ardupilot_shapes_with_its_acceleration_and_jerk_limits() {
        let p = AutopilotParams::ARDUPILOT;
        let mut v = AutopilotVehicle::new(p, [0.0, 0.0, 5.0, 0.0], false);
        v.set_setpoint(Setpoint::velocity([5.0, 0.0, 0.0], 0.0, None));
        let dt = 1.0 / 400.0;
        let mut peak_acc: f64 = 0.0;
        let mut prev = 0.0;
        let mut peak_jerk: f64 = 0.0;
        for _ in 0..(3.0 / dt) as usize {
            v.step(dt, [0.0; 3]);
            let a = v.shaper.acc[0];
            peak_acc = peak_acc.max(a);
            peak_jerk = peak_jerk.max(((a - prev) / dt).abs());
            prev = a;
        }
        assert!(peak_acc <= 2.5 + 1e-9, "{peak_acc}");
        assert!(peak_jerk <= 5.0 + 1e-6, "{peak_jerk}");
        // The ramp at 2.5 m/s^2 takes 2 s plus the jerk phases: not there yet after 1.5 s,
        // there within 0.2 m/s after 3 s.
        assert!((v.shaper.vel[0] - 5.0).abs() < 0.2, "{}", v.shaper.vel[0]);
    }

    #[test]
    fn acceleration_feed_forward_is_taken_by_both() {
        for params in [AutopilotParams::PX4, AutopilotParams::ARDUPILOT] {
            // A constant-acceleration ramp given with its acceleration is
            // followed with less lag than the same velocity ramp without it.
            let run = |with_acc: bool| {
                let mut v = AutopilotVehicle::new(params, [0.0, 0.0, 5.0, 0.0], false);
                let dt = 1.0 / 250.0;
                let mut err = 0.0;
                for k in 0..500 {
                    let t = k as f64 * dt;
                    let acc = with_acc.then_some([1.0, 0.0, 0.0]);
                    v.set_setpoint(Setpoint::velocity([t, 0.0, 0.0], 0.0, acc));
                    v.step(dt, [0.0; 3]);
                    err = (t + dt - v.velocity_world()[0]).abs();
                }
                err
            };
            let (without, with) = (run(false), run(true));
            assert!(with < 0.5 * without, "{:?}: {with} vs {without}", params.kind);
        }
    }

    #[test]
    fn position_setpoints_are_held_and_non_finite_ones_refused() {
        for params in [AutopilotParams::PX4, AutopilotParams::ARDUPILOT] {
            let mut v = fly(params, Setpoint::hold(&Vec4::new(2.0, -1.0, 3.0, 1.0)), 15.0);
            let s = v.state();
            assert!(
                (s.pose[0] - 2.0).abs() < 0.02 && (s.pose[1] + 1.0).abs() < 0.02,
                "{:?} {s:?}",
                params.kind
            );
            assert!(
                (s.pose[2] - 3.0).abs() < 0.02 && (s.pose[3] - 1.0).abs() < 0.02,
                "{:?} {s:?}",
                params.kind
            );
            assert!(!v.set_setpoint(Setpoint::velocity([f64::NAN, 0.0, 0.0], 0.0, None)));
            assert!(v.setpoint().pos[0].is_some());
        }
    }

    #[test]
    fn a_payload_sags_then_the_integrators_recover() {
        let mut v = AutopilotVehicle::new(AutopilotParams::PX4, [0.0, 0.0, 5.0, 0.0], false);
        v.set_setpoint(Setpoint::hold(&Vec4::new(0.0, 0.0, 5.0, 0.0)));
        v.set_mass_ratio(1.5);
        let dt = 1.0 / 250.0;
        let mut lowest: f64 = 5.0;
        for _ in 0..(20.0 / dt) as usize {
            v.step(dt, [0.0; 3]);
            lowest = lowest.min(v.state().pose[2]);
        }
        assert!(lowest < 4.9, "{lowest}");
        assert!((v.state().pose[2] - 5.0).abs() < 0.05, "{:?}", v.state().pose);
    }

    #[test]
    fn sqrt_controller_is_linear_near_zero_and_never_overshoots() {
        assert!((sqrt_controller(0.1, 2.0, 5.0, 0.0) - 0.2).abs() < 1e-12);
        let far = sqrt_controller(10.0, 2.0, 5.0, 0.0);
        assert!((far - (2.0f64 * 5.0 * (10.0 - 0.625)).sqrt()).abs() < 1e-9);
        assert_eq!(sqrt_controller(0.01, 1000.0, 0.0, 0.01), 1.0);
        assert_eq!(sqrt_controller(f64::NAN, 1.0, 1.0, 0.01), 0.0);
        assert_eq!(sqrt_controller(1.0, f64::INFINITY, 1.0, 0.01), 0.0);
    }
}
