//! The paper's controller: kinematic law (eq. 6), dynamic compensator
//! (eqs. 10-14) and gradient adaptation (eq. 23), with the robust options the
//! paper lacks, a faster estimator on the same parametrisation, and the two
//! baselines users already have. Pure: every call takes `dt`; no clock, no I/O.
//!
//! The hot path avoids 4 x 8 products: every regressor here is two diagonals,
//! so `G xi` and `G' e` are done per axis, and the estimator is four
//! independent two-parameter least-squares problems.

use crate::core::frames::{body_to_world, world_to_body, wrap_pi, Vec4};
use crate::core::model::{apply_diag_pair, VehicleState, Xi};
use crate::core::trajectory::Reference;
use serde::{Deserialize, Serialize};

/// The controller cases: the paper's four and two baselines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerCase {
    /// Case 1: `u = u_k`, the kinematic controller alone.
    Kinematic,
    /// Case 2: compensator with `xi_hat` fixed at `xi_init` (all ones by default).
    Fixed,
    /// Case 3: compensator with adaptation from `xi_init`.
    Adaptive,
    /// Case 4: compensator with the identified `xi`, no adaptation.
    Identified,
    /// Baseline: velocity `v_d + K_p e` with the reference acceleration as
    /// the setpoint's feed-forward (or folded in as `K_a a_d`), what a careful
    /// MAVSDK script sends.
    Feedforward,
    /// Baseline: the reference's position, velocity and acceleration to the
    /// autopilot's own position controller.
    Autopilot,
}

impl ControllerCase {
    /// The paper's four cases.
    pub const ALL: [ControllerCase; 4] = [
        ControllerCase::Kinematic,
        ControllerCase::Fixed,
        ControllerCase::Adaptive,
        ControllerCase::Identified,
    ];
    /// The paper's cases and the baselines.
    pub const WITH_BASELINES: [ControllerCase; 6] = [
        ControllerCase::Kinematic,
        ControllerCase::Fixed,
        ControllerCase::Adaptive,
        ControllerCase::Identified,
        ControllerCase::Feedforward,
        ControllerCase::Autopilot,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ControllerCase::Kinematic => "kinematic",
            ControllerCase::Fixed => "fixed",
            ControllerCase::Adaptive => "adaptive",
            ControllerCase::Identified => "identified",
            ControllerCase::Feedforward => "feedforward",
            ControllerCase::Autopilot => "autopilot",
        }
    }

    pub fn parse(s: &str) -> Option<ControllerCase> {
        ControllerCase::WITH_BASELINES.into_iter().find(|c| c.name() == s)
    }

    /// Uses the dynamic compensator (and so `xi_hat`).
    pub fn compensated(self) -> bool {
        matches!(self, ControllerCase::Fixed | ControllerCase::Adaptive | ControllerCase::Identified)
    }
}

impl std::fmt::Display for ControllerCase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How `d/dt u_k` is obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Derivative {
    /// Backward difference of successive `u_k` (the authors' code). Zero on the first step.
    #[default]
    BackwardDifference,
    /// Analytic, from the reference's acceleration and the measured velocity.
    Analytic,
}

/// The frame of the compensator's model (`u = D xddot + eta`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ModelFrame {
    /// The paper's: body velocity, rotating with yaw (the AR.Drone's own
    /// velocity loop).
    #[default]
    Body,
    /// World velocity: PX4 and ArduPilot close their velocity loops in the
    /// local frame, so a setpoint does not turn with the vehicle.
    World,
}

/// Which law updates `xi_hat`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorKind {
    /// Eq. 23: `xi_dot = gamma^-1 G' (u_k - v)`, driven by the tracking error.
    #[default]
    Gradient,
    /// Recursive least squares on the prediction error of the filtered model
    /// `u_f = xi_a a_f + xi_b v_f` per axis, with forgetting.
    Rls,
    /// Both: the gradient term of eq. 23 plus the least-squares correction.
    Composite,
}

/// Options of the least-squares estimator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RlsConfig {
    /// Forgetting factor per second (0.9 = data 1 s old weigh 0.9); memory
    /// is about `-1 / ln(forgetting)` s.
    pub forgetting_per_s: f64,
    /// Initial covariance (per parameter) and the bound on its trace per axis.
    pub p0: f64,
    pub trace_max: f64,
    /// Time constant of the filter applied alike to the command, the
    /// velocity and (as its derivative) the acceleration, s.
    pub filter_tau_s: f64,
    /// Delay from a command to the vehicle's response, aligned before the
    /// regression (the autopilot's lag and transport delay), s.
    pub command_delay_s: f64,
    /// No update while the filtered regressor's norm is below this, per axis
    /// (m/s and m/s^2 alike): data without excitation teach nothing but noise.
    pub min_excitation: [f64; 4],
}

impl Default for RlsConfig {
    fn default() -> Self {
        RlsConfig {
            forgetting_per_s: 0.9,
            p0: 10.0,
            trace_max: 100.0,
            filter_tau_s: 0.1,
            command_delay_s: 0.0,
            min_excitation: [0.05; 4],
        }
    }
}

/// Options of the adaptation law. Defaults: the paper's law plus projection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptationConfig {
    /// Adaptation starts at this controller time (s); before it, `xi_hat` stays
    /// at its initial value (the paper's flight switches it on at 37.64 s).
    pub enable_after_s: f64,
    /// Clamp each `xi_hat_j` to `[xi_min_j, xi_max_j]` after every update. Keeps
    /// `D > 0` (xi1..xi4 > 0), which the Lyapunov proof needs, whatever the noise.
    pub projection: bool,
    pub xi_min: [f64; 8],
    pub xi_max: [f64; 8],
    /// Leakage (sigma-modification) rate `s`: adds `-s (xi_hat - xi_prior)` to the
    /// law. Bounds the drift under noise and poor excitation at the cost of a
    /// small bias towards the prior. 0 = off (the paper's law).
    pub leakage: f64,
    /// Prior for leakage; defaults to the initial `xi_hat` when absent.
    pub xi_prior: Option<[f64; 8]>,
    /// Dead zone on the velocity error: no update while `|e| < dead_zone`
    /// (per axis, body units). Stops noise from integrating into drift. 0 = off.
    pub dead_zone: [f64; 4],
    /// Freeze the update on a step whose command saturated (|u_i| >= 1): the
    /// plant did not receive the command the law assumes.
    pub freeze_on_saturation: bool,
    /// With `freeze_on_saturation`, per axis, learn nothing (neither term)
    /// for this long after the command acting on the axis was clipped
    /// (composite and rls estimators; 0 = off). A clipped command asks for
    /// more than full scale, where an autopilot's own acceleration and jerk
    /// limits shape the response and the first-order model does not hold:
    /// what follows for about the autopilot's response time teaches wrong
    /// parameters, and they take the forgetting time to unlearn.
    pub clip_holdoff_s: f64,
    /// ... unless the axis has been clipped for longer than this (net of
    /// the time unclipped): then the model is too wrong for its commands to
    /// fit, and least squares on the commands actually sent is how a poor
    /// initial guess gets out of saturation.
    pub clip_escape_s: f64,
    /// Which law (default: eq. 23).
    pub estimator: EstimatorKind,
    pub rls: RlsConfig,
}

impl Default for AdaptationConfig {
    fn default() -> Self {
        AdaptationConfig {
            enable_after_s: 0.0,
            projection: true,
            // xi5..xi8 = Kv/Ku >= 0: no vehicle has negative damping. Bounding
            // them at 0 keeps noise from driving the damping estimate negative
            // (measured: IAE -16 % on the paper plant at omega = 1).
            xi_min: [1e-3, 1e-3, 1e-3, 1e-3, 0.0, 0.0, 0.0, 0.0],
            xi_max: [20.0, 20.0, 20.0, 20.0, 20.0, 20.0, 20.0, 20.0],
            leakage: 0.0,
            xi_prior: None,
            dead_zone: [0.0; 4],
            freeze_on_saturation: false,
            clip_holdoff_s: 0.0,
            clip_escape_s: 2.0,
            estimator: EstimatorKind::Gradient,
            rls: RlsConfig::default(),
        }
    }
}

/// Gains of the `feedforward` baseline.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeedforwardGains {
    /// Position gain per axis `[x, y, z, yaw]`, 1/s.
    pub kp: [f64; 4],
    /// Acceleration folded into the velocity (`K_a a_d`, s) when the vehicle
    /// does not take it in the setpoint.
    pub ka: [f64; 4],
    /// Send `a_d` in the setpoint's acceleration fields (PX4 and ArduPilot
    /// take them) instead of folding it in.
    pub accel_in_setpoint: bool,
}

impl Default for FeedforwardGains {
    fn default() -> Self {
        FeedforwardGains {
            kp: [2.0; 4],
            ka: [0.0; 4],
            accel_in_setpoint: true,
        }
    }
}

/// Gains and options of the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    pub case: ControllerCase,
    pub kappa1: [f64; 4],
    pub kappa2: [f64; 4],
    pub kd: [f64; 4],
    /// Diagonal of gamma (the law uses gamma^-1: large entries adapt slowly).
    pub gamma: [f64; 8],
    /// Initial `xi_hat` for the fixed and adaptive cases.
    pub xi_init: [f64; 8],
    /// Parameters of the identified case.
    pub xi_identified: [f64; 8],
    pub derivative: Derivative,
    pub adaptation: AdaptationConfig,
    pub frame: ModelFrame,
    /// `Some(full scale)` when `u` is a velocity setpoint (`u = v / scale`,
    /// per axis): the kinematic and baseline cases then send velocities in
    /// those units. `None` for the paper's plant, where `u` is the command itself.
    pub velocity_scale: Option<[f64; 4]>,
    /// The vehicle takes an acceleration feed-forward in the setpoint: the
    /// compensated cases send `d/dt u_k` there and keep only the feedback part
    /// of sigma (`u = D Kd e + eta`); the feedforward case sends `a_d`.
    pub accel_feedforward: bool,
    /// Predict the state this far ahead (s) before the law, plus the state's
    /// age the runtime passes in: the vehicle's lag and delay.
    pub predict_s: f64,
    pub feedforward: FeedforwardGains,
}

impl ControllerConfig {
    /// The authors' gains (PAPER.md) for `case`.
    pub fn paper(case: ControllerCase) -> ControllerConfig {
        ControllerConfig {
            case,
            kappa1: [1.2; 4],
            kappa2: [1.2; 4],
            kd: [1.2; 4],
            gamma: [13.0, 12.4, 0.1, 0.1, 2.0, 2.3, 0.8, 0.5],
            xi_init: [1.0; 8],
            xi_identified: crate::core::model::ModelGains::ARDRONE2.to_xi().into(),
            derivative: Derivative::BackwardDifference,
            adaptation: AdaptationConfig::default(),
            frame: ModelFrame::Body,
            velocity_scale: None,
            accel_feedforward: false,
            predict_s: 0.0,
            feedforward: FeedforwardGains::default(),
        }
    }
}

/// Per-step flags from the runtime.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepFlags {
    /// The state is older than the staleness limit: command nothing new to learn from.
    pub stale: bool,
    /// Age of the state at this step (s): added to the prediction horizon.
    pub state_age_s: f64,
    /// The autopilot reports the vehicle on the ground: the ground, not the
    /// model, takes up the commands, so nothing is learned from them.
    pub grounded: bool,
}

/// What one controller step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Command in [-1, 1] per axis, always finite, in `frame`.
    pub u: Vec4,
    /// The frame `u` is expressed in (yaw rate is the same in both).
    pub frame: ModelFrame,
    /// Acceleration feed-forward for the setpoint, world ENU (m/s^2), finite.
    pub acc_ff: Option<[f64; 3]>,
    /// Position and yaw setpoint (world), for the autopilot case.
    pub position: Option<Vec4>,
    /// Kinematic command `u_k` (velocity reference in `frame`).
    pub u_k: Vec4,
    /// Pose error `x_d - x` (yaw wrapped).
    pub pose_error: Vec4,
    /// `|e|` of the paper's metric.
    pub error_norm: f64,
    /// Some component of the unclamped command was outside [-1, 1].
    pub saturated: bool,
    /// The adaptation law moved `xi_hat` on this step.
    pub adapted: bool,
}

impl ControlOutput {
    fn zero(frame: ModelFrame) -> ControlOutput {
        ControlOutput {
            u: Vec4::zeros(),
            frame,
            acc_ff: None,
            position: None,
            u_k: Vec4::zeros(),
            pose_error: Vec4::zeros(),
            error_norm: f64::NAN,
            saturated: false,
            adapted: false,
        }
    }

    /// `u` in the body frame, at yaw `psi`.
    pub fn u_body(&self, psi: f64) -> Vec4 {
        match self.frame {
            ModelFrame::Body => self.u,
            ModelFrame::World => world_to_body(psi, &self.u),
        }
    }

    /// The setpoint an autopilot receives for this output (world ENU), with
    /// `u` scaled by the full-scale velocities `scale` `[x, y, z, yaw]`.
    pub fn setpoint(&self, scale: &[f64; 4], psi: f64) -> crate::core::autopilot::Setpoint {
        let w = self.u_world(psi);
        let v = [w[0] * scale[0], w[1] * scale[1], w[2] * scale[2]];
        match self.position {
            Some(p) => crate::core::autopilot::Setpoint {
                pos: [Some(p[0]), Some(p[1]), Some(p[2])],
                vel: v.map(Some),
                acc: self.acc_ff.map(|a| a.map(Some)).unwrap_or_default(),
                yaw: Some(p[3]),
                yaw_rate: None,
            },
            None => crate::core::autopilot::Setpoint::velocity(v, w[3] * scale[3], self.acc_ff),
        }
    }

    /// `u` in the world frame, at yaw `psi`.
    pub fn u_world(&self, psi: f64) -> Vec4 {
        match self.frame {
            ModelFrame::Body => body_to_world(psi, &self.u),
            ModelFrame::World => self.u,
        }
    }
}

/// Second-order filters (two first-order stages in series) of the command,
/// velocity and feed-forward of one axis, and the two-parameter
/// least-squares state. The velocity's derivative is read off the filter
/// itself (`(v_1 - v_f) / tau`, exact for the continuous cascade) rather
/// than differenced: a first-order stage's derivative passes white velocity
/// noise at 1/tau (0.1 m/s^2 at 0.03 m/s, over `min_excitation`), the
/// cascade's at about a quarter of that.
#[derive(Debug, Clone, Copy, Default)]
struct AxisRls {
    u_1: f64,
    v_1: f64,
    ff_1: f64,
    u_f: f64,
    v_f: f64,
    ff_f: f64,
    p: [[f64; 2]; 2],
    /// Time since the command acting on this axis was last clipped (s).
    since_clipped_s: f64,
    /// Time clipped, less the time unclipped since, floored at 0 (s).
    clipped_for_s: f64,
}

impl AxisRls {
    /// Account one step of the command acting on the axis.
    fn track_clipping(&mut self, u_applied: f64, dt: f64) {
        if u_applied.abs() >= CLIPPED {
            self.since_clipped_s = 0.0;
            self.clipped_for_s += dt;
        } else {
            self.since_clipped_s += dt;
            self.clipped_for_s = (self.clipped_for_s - dt).max(0.0);
        }
    }

    /// Within the hold-off after a clipped command, and not persistently clipped.
    fn held_off(&self, holdoff_s: f64, escape_s: f64) -> bool {
        self.since_clipped_s < holdoff_s && self.clipped_for_s <= escape_s
    }
}

/// |u_i| of a command that was clipped to the normalised range.
const CLIPPED: f64 = 1.0;

/// The estimator's memory: filters, covariances and the command history
/// that aligns commands with the response they caused.
#[derive(Debug, Clone)]
struct RlsState {
    axes: [AxisRls; 4],
    /// Past commands (model-frame, normalised) and feed-forwards, newest last.
    history: std::collections::VecDeque<(Vec4, Vec4)>,
    primed: bool,
    /// `forgetting_per_s ^ dt` for the last `dt` (a `powf` per step otherwise).
    lambda: (f64, f64),
}

impl RlsState {
    fn new(p0: f64) -> RlsState {
        let mut axes = [AxisRls::default(); 4];
        for a in &mut axes {
            a.p = [[p0, 0.0], [0.0, p0]];
            a.since_clipped_s = f64::INFINITY;
        }
        RlsState {
            axes,
            history: std::collections::VecDeque::new(),
            primed: false,
            lambda: (f64::NAN, 1.0),
        }
    }
}

/// The controller with its state (`xi_hat`, previous `u_k`, time, filters).
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: ControllerConfig,
    xi_hat: Xi,
    xi_prior: Xi,
    gamma_inv: Xi,
    prev_u_k: Option<Vec4>,
    t: f64,
    /// Filtered velocity (model frame) and its derivative, the acceleration
    /// estimate used for prediction.
    vel_f: Option<Vec4>,
    acc_est: Vec4,
    rls: RlsState,
    last_u: Vec4,
    last_ff: Vec4,
    /// Adaptation allowed (a mission segment or a ground station may hold it).
    adaptation_on: bool,
}

impl Controller {
    pub fn new(cfg: ControllerConfig) -> Controller {
        let xi_hat = match cfg.case {
            ControllerCase::Identified => Xi::from(cfg.xi_identified),
            _ => Xi::from(cfg.xi_init),
        };
        let xi_prior = cfg.adaptation.xi_prior.map(Xi::from).unwrap_or(xi_hat);
        Controller {
            gamma_inv: Xi::from_fn(|j, _| 1.0 / cfg.gamma[j]),
            rls: RlsState::new(cfg.adaptation.rls.p0),
            cfg,
            xi_hat,
            xi_prior,
            prev_u_k: None,
            t: 0.0,
            vel_f: None,
            acc_est: Vec4::zeros(),
            last_u: Vec4::zeros(),
            last_ff: Vec4::zeros(),
            adaptation_on: true,
        }
    }

    /// Switch the controller case in flight (a mission segment): `xi_hat`
    /// carries over, except that the identified case flies `xi_identified`.
    pub fn set_case(&mut self, case: ControllerCase) {
        if case == ControllerCase::Identified && self.cfg.case != ControllerCase::Identified {
            self.xi_hat = Xi::from(self.cfg.xi_identified);
        }
        if case != self.cfg.case {
            // The old case's commands are not this one's: its filter history
            // and command queue would regress the new law on the old.
            self.reset_derivative();
        }
        self.cfg.case = case;
    }

    /// Allow or hold adaptation (the adaptive case then flies with `xi_hat`
    /// frozen where it is; the least-squares filters keep running, so they
    /// are settled when it is allowed again).
    pub fn set_adaptation(&mut self, on: bool) {
        self.adaptation_on = on;
    }

    pub fn adaptation_on(&self) -> bool {
        self.adaptation_on
    }

    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    pub fn xi_hat(&self) -> &Xi {
        &self.xi_hat
    }

    /// Controller time (s): the sum of the `dt`s stepped so far.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Forget the previous `u_k` and the filters (after a gap in the state
    /// stream), so neither the backward difference nor the estimator sees
    /// a jump as a derivative.
    pub fn reset_derivative(&mut self) {
        self.prev_u_k = None;
        self.vel_f = None;
        self.rls.primed = false;
        self.rls.history.clear();
    }

    /// The kinematic law (eq. 6): `u_k = F^-1 (xdot_d + kappa1 tanh(kappa2 xtilde))`,
    /// in the body frame.
    #[inline]
    pub fn kinematic(&self, state: &VehicleState, reference: &Reference) -> (Vec4, Vec4) {
        let (world, err) = self.kinematic_world(state, reference);
        (world_to_body(state.pose[3], &world), err)
    }

    fn kinematic_world(&self, state: &VehicleState, reference: &Reference) -> (Vec4, Vec4) {
        let mut err = reference.pose - state.pose;
        err[3] = wrap_pi(err[3]);
        let k1 = &self.cfg.kappa1;
        let k2 = &self.cfg.kappa2;
        (Vec4::from_fn(|i, _| reference.vel[i] + k1[i] * (k2[i] * err[i]).tanh()), err)
    }

    /// Analytic `d/dt u_k` along the measured motion, in the world frame,
    /// with the world-frame `u_k`.
    fn kinematic_rate_world(&self, state: &VehicleState, reference: &Reference, err: &Vec4) -> (Vec4, Vec4) {
        let xdot_w = body_to_world(state.pose[3], &state.vel_body);
        let k1 = &self.cfg.kappa1;
        let k2 = &self.cfg.kappa2;
        let mut world = Vec4::zeros();
        let mut world_rate = Vec4::zeros();
        for i in 0..4 {
            let th = (k2[i] * err[i]).tanh();
            world[i] = reference.vel[i] + k1[i] * th;
            let err_rate = reference.vel[i] - xdot_w[i];
            world_rate[i] = reference.acc[i] + k1[i] * k2[i] * (1.0 - th * th) * err_rate;
        }
        (world, world_rate)
    }

    /// Analytic `d/dt u_k` in the body frame.
    fn kinematic_rate(&self, state: &VehicleState, reference: &Reference, err: &Vec4) -> Vec4 {
        let psi = state.pose[3];
        let psidot = state.vel_body[3];
        let (world, world_rate) = self.kinematic_rate_world(state, reference, err);
        // d/dt [F(-psi) w] = F(-psi) wdot + psidot dF(-psi)/dpsi w.
        let (s, c) = psi.sin_cos();
        let mut r = world_to_body(psi, &world_rate);
        r[0] += psidot * (-s * world[0] + c * world[1]);
        r[1] += psidot * (-c * world[0] - s * world[1]);
        r
    }

    /// Velocity in the model frame.
    fn model_velocity(&self, state: &VehicleState) -> Vec4 {
        match self.cfg.frame {
            ModelFrame::Body => state.vel_body,
            ModelFrame::World => body_to_world(state.pose[3], &state.vel_body),
        }
    }

    /// Update the filtered velocity and the acceleration estimate (model frame).
    fn filter_velocity(&mut self, dt: f64, v: &Vec4) {
        let tau = self.cfg.adaptation.rls.filter_tau_s;
        match self.vel_f {
            Some(prev) if dt > 0.0 => {
                let k = dt / (tau + dt);
                let next = prev + (v - prev) * k;
                self.acc_est = (v - next) / tau;
                self.vel_f = Some(next);
            }
            Some(_) => {}
            None => {
                self.vel_f = Some(*v);
                self.acc_est = Vec4::zeros();
            }
        }
    }

    /// The state `horizon` s ahead under the estimated acceleration.
    fn predicted(&self, state: &VehicleState, horizon: f64) -> VehicleState {
        if !(horizon > 0.0 && horizon.is_finite()) {
            return *state;
        }
        let psi = state.pose[3];
        let acc_w = match self.cfg.frame {
            ModelFrame::World => self.acc_est,
            ModelFrame::Body => body_to_world(psi, &self.acc_est),
        };
        let v_w = body_to_world(psi, &state.vel_body);
        let pose = state.pose + v_w * horizon + acc_w * (0.5 * horizon * horizon);
        let v_next = v_w + acc_w * horizon;
        let mut pose = pose;
        pose[3] = wrap_pi(pose[3]);
        let out = VehicleState {
            pose,
            vel_body: world_to_body(pose[3], &v_next),
        };
        if out.is_finite() {
            out
        } else {
            *state
        }
    }

    /// One control step of length `dt` (s). Returns a finite command in [-1, 1].
    /// A non-finite state yields a zero command and leaves `xi_hat` untouched.
    pub fn step(&mut self, dt: f64, state: &VehicleState, reference: &Reference, flags: StepFlags) -> ControlOutput {
        let dt = if dt.is_finite() && dt > 0.0 { dt } else { 0.0 };
        self.t += dt;
        let frame = match self.cfg.case {
            ControllerCase::Feedforward | ControllerCase::Autopilot => ModelFrame::World,
            _ => self.cfg.frame,
        };
        if !state.is_finite()
            || !reference
                .pose
                .iter()
                .chain(reference.vel.iter())
                .chain(reference.acc.iter())
                .all(|v| v.is_finite())
        {
            self.reset_derivative();
            return ControlOutput::zero(frame);
        }
        let v_meas = self.model_velocity(state);
        // Prediction (and the acceleration estimate it needs) only when asked
        // for: the state's age alone is microseconds on a companion computer.
        let horizon = if self.cfg.predict_s > 0.0 {
            self.filter_velocity(dt, &v_meas);
            let age = if flags.state_age_s.is_finite() {
                flags.state_age_s.clamp(0.0, 1.0)
            } else {
                0.0
            };
            self.cfg.predict_s + age
        } else {
            0.0
        };
        let control_state = self.predicted(state, horizon);
        // The paper's metric uses the measured pose, not the prediction.
        let mut err_now = reference.pose - state.pose;
        err_now[3] = wrap_pi(err_now[3]);
        let error_norm = err_now.norm();
        let out = match self.cfg.case {
            ControllerCase::Feedforward => self.feedforward(&control_state, reference),
            ControllerCase::Autopilot => self.autopilot(reference),
            _ => self.compensated(dt, &control_state, reference, flags, &v_meas),
        };
        ControlOutput {
            frame,
            pose_error: err_now,
            error_norm,
            ..out
        }
    }

    fn scale_down(&self, v: &Vec4) -> Vec4 {
        match self.cfg.velocity_scale {
            Some(s) => Vec4::from_fn(|i, _| v[i] / s[i]),
            None => *v,
        }
    }

    fn clamp_command(raw: &Vec4) -> (Vec4, bool) {
        let saturated = raw.iter().any(|v| v.abs() > 1.0);
        (
            Vec4::from_fn(|i, _| if raw[i].is_finite() { raw[i].clamp(-1.0, 1.0) } else { 0.0 }),
            saturated,
        )
    }

    fn finite_acc(a: [f64; 3]) -> Option<[f64; 3]> {
        a.iter().all(|x| x.is_finite()).then_some(a)
    }

    fn feedforward(&self, state: &VehicleState, reference: &Reference) -> ControlOutput {
        let g = &self.cfg.feedforward;
        let mut err = reference.pose - state.pose;
        err[3] = wrap_pi(err[3]);
        let fold = !g.accel_in_setpoint;
        let v = Vec4::from_fn(|i, _| reference.vel[i] + g.kp[i] * err[i] + if fold { g.ka[i] * reference.acc[i] } else { 0.0 });
        let (u, saturated) = Self::clamp_command(&self.scale_down(&v));
        ControlOutput {
            u,
            acc_ff: if fold {
                None
            } else {
                Self::finite_acc([reference.acc[0], reference.acc[1], reference.acc[2]])
            },
            u_k: v,
            saturated,
            ..ControlOutput::zero(ModelFrame::World)
        }
    }

    fn autopilot(&self, reference: &Reference) -> ControlOutput {
        let (u, saturated) = Self::clamp_command(&self.scale_down(&reference.vel));
        ControlOutput {
            u,
            acc_ff: Self::finite_acc([reference.acc[0], reference.acc[1], reference.acc[2]]),
            position: Some(reference.pose),
            u_k: reference.vel,
            saturated,
            ..ControlOutput::zero(ModelFrame::World)
        }
    }

    fn compensated(&mut self, dt: f64, state: &VehicleState, reference: &Reference, flags: StepFlags, v_meas: &Vec4) -> ControlOutput {
        let (u_k_world, err) = self.kinematic_world(state, reference);
        let world = self.cfg.frame == ModelFrame::World;
        let u_k = if world {
            u_k_world
        } else {
            world_to_body(state.pose[3], &u_k_world)
        };
        let v = self.model_velocity(state);
        let u_k_rate = match (self.cfg.derivative, self.prev_u_k) {
            (Derivative::Analytic, _) if world => self.kinematic_rate_world(state, reference, &err).1,
            (Derivative::Analytic, _) => self.kinematic_rate(state, reference, &err),
            (Derivative::BackwardDifference, Some(prev)) if dt > 0.0 => (u_k - prev) / dt,
            _ => Vec4::zeros(),
        };
        self.prev_u_k = Some(u_k);
        let ff_model = if self.cfg.accel_feedforward { u_k_rate } else { Vec4::zeros() };
        let (raw, acc_ff) = if self.cfg.case == ControllerCase::Kinematic {
            (self.scale_down(&u_k), None)
        } else {
            let e = u_k - v;
            let sigma = Vec4::from_fn(|i, _| u_k_rate[i] - ff_model[i] + self.cfg.kd[i] * e[i]);
            let acc_ff = self.cfg.accel_feedforward.then(|| {
                let w = if world { ff_model } else { body_to_world(state.pose[3], &ff_model) };
                [w[0], w[1], w[2]]
            });
            (apply_diag_pair(&sigma, &v, &self.xi_hat), acc_ff.and_then(Self::finite_acc))
        };
        let (u, saturated) = Self::clamp_command(&raw);
        let adapted = self.cfg.case == ControllerCase::Adaptive
            && dt > 0.0
            && self.adapt(dt, &v, &u_k, &u_k_rate, &ff_model, saturated, flags, v_meas);
        self.last_u = u;
        self.last_ff = ff_model;
        ControlOutput {
            u,
            acc_ff,
            u_k,
            saturated,
            adapted,
            ..ControlOutput::zero(self.cfg.frame)
        }
    }

    /// The configured law, with the robust options.
    #[allow(clippy::too_many_arguments)]
    fn adapt(
        &mut self,
        dt: f64,
        v: &Vec4,
        u_k: &Vec4,
        u_k_rate: &Vec4,
        ff: &Vec4,
        saturated: bool,
        flags: StepFlags,
        v_meas: &Vec4,
    ) -> bool {
        let a = self.cfg.adaptation;
        // The least-squares filters run on every step so that they are
        // settled when adaptation starts.
        let learn = !(self.t < a.enable_after_s || flags.stale || flags.grounded || !self.adaptation_on);
        let rls_step = match a.estimator {
            EstimatorKind::Gradient => None,
            _ => Some(self.rls_update(dt, v_meas, learn)),
        };
        if !learn {
            return false;
        }
        // A clipped command is not the one the gradient law assumes; the
        // least-squares term regresses on the command actually sent, so it
        // keeps learning (and is how a vehicle saturated by a poor initial
        // guess gets out of it).
        let gradient_frozen = a.freeze_on_saturation && saturated;
        if gradient_frozen && a.estimator == EstimatorKind::Gradient {
            return false;
        }
        let mut next = self.xi_hat;
        if a.estimator != EstimatorKind::Rls && !gradient_frozen {
            let mut e = u_k - v;
            for i in 0..4 {
                if e[i].abs() < a.dead_zone[i] {
                    e[i] = 0.0;
                }
            }
            // G' e, column by column: row i of G has sigma_i at i and v_i at i + 4.
            for i in 0..4 {
                if a.freeze_on_saturation
                    && a.clip_holdoff_s > 0.0
                    && a.estimator != EstimatorKind::Gradient
                    && self.rls.axes[i].held_off(a.clip_holdoff_s, a.clip_escape_s)
                {
                    continue;
                }
                let sigma = u_k_rate[i] - ff[i] + self.cfg.kd[i] * (u_k[i] - v[i]);
                next[i] += dt * self.gamma_inv[i] * sigma * e[i];
                next[i + 4] += dt * self.gamma_inv[i + 4] * v[i] * e[i];
            }
        }
        if let Some(Some(delta)) = rls_step {
            next += delta;
        }
        if a.leakage > 0.0 {
            next -= (self.xi_hat - self.xi_prior) * (a.leakage * dt);
        }
        if a.projection {
            for j in 0..8 {
                next[j] = next[j].clamp(a.xi_min[j], a.xi_max[j]);
            }
        }
        if next.iter().all(|v| v.is_finite()) && next != self.xi_hat {
            self.xi_hat = next;
            true
        } else {
            false
        }
    }

    /// Filter the (delayed) command and the response alike and take one
    /// least-squares step per axis on `u_f = xi_a (a_f - ff_f) + xi_b v_f`.
    /// Returns the change of `xi_hat`, or `None` while the filters prime.
    fn rls_update(&mut self, dt: f64, v_meas: &Vec4, learn: bool) -> Option<Xi> {
        let c = self.cfg.adaptation.rls;
        let a = self.cfg.adaptation;
        let (holdoff, escape) = if a.freeze_on_saturation {
            (a.clip_holdoff_s, a.clip_escape_s)
        } else {
            (0.0, 0.0)
        };
        // The command that acts now was sent `command_delay_s` ago.
        self.rls.history.push_back((self.last_u, self.last_ff));
        let lag = (c.command_delay_s / dt).round().clamp(0.0, 1000.0) as usize + 1;
        while self.rls.history.len() > lag {
            self.rls.history.pop_front();
        }
        let (u_applied, ff_applied) = *self.rls.history.front()?;
        let k = dt / (c.filter_tau_s + dt);
        if !self.rls.primed {
            for i in 0..4 {
                let ax = &mut self.rls.axes[i];
                (ax.u_1, ax.u_f) = (u_applied[i], u_applied[i]);
                (ax.v_1, ax.v_f) = (v_meas[i], v_meas[i]);
                (ax.ff_1, ax.ff_f) = (ff_applied[i], ff_applied[i]);
            }
            self.rls.primed = true;
            return None;
        }
        if self.rls.lambda.0 != dt {
            self.rls.lambda = (dt, c.forgetting_per_s.powf(dt));
        }
        let lambda = self.rls.lambda.1;
        let mut delta = Xi::zeros();
        for i in 0..4 {
            let ax = &mut self.rls.axes[i];
            ax.u_1 += k * (u_applied[i] - ax.u_1);
            ax.v_1 += k * (v_meas[i] - ax.v_1);
            ax.ff_1 += k * (ff_applied[i] - ax.ff_1);
            ax.u_f += k * (ax.u_1 - ax.u_f);
            ax.v_f += k * (ax.v_1 - ax.v_f);
            ax.ff_f += k * (ax.ff_1 - ax.ff_f);
            let a_f = (ax.v_1 - ax.v_f) / c.filter_tau_s;
            ax.track_clipping(u_applied[i], dt);
            // The filters run on every step (settled when learning starts);
            // the covariance and the estimate move only on steps the law uses.
            if !learn || (holdoff > 0.0 && ax.held_off(holdoff, escape)) {
                continue;
            }
            let phi = [a_f - ax.ff_f, ax.v_f];
            if phi[0].hypot(phi[1]) < c.min_excitation[i] {
                continue;
            }
            let theta = [self.xi_hat[i], self.xi_hat[i + 4]];
            let err = ax.u_f - (theta[0] * phi[0] + theta[1] * phi[1]);
            let p = ax.p;
            let pphi = [p[0][0] * phi[0] + p[0][1] * phi[1], p[1][0] * phi[0] + p[1][1] * phi[1]];
            let denom = lambda + phi[0] * pphi[0] + phi[1] * pphi[1];
            if !(denom.is_finite() && denom > 0.0) {
                continue;
            }
            let gain = [pphi[0] / denom, pphi[1] / denom];
            let mut np = [[0.0; 2]; 2];
            for r in 0..2 {
                for col in 0..2 {
                    np[r][col] = (p[r][col] - gain[r] * pphi[col]) / lambda;
                }
            }
            // Symmetric, and bounded so that a quiet stretch cannot wind the
            // covariance up into a burst of gain when excitation returns.
            let off = 0.5 * (np[0][1] + np[1][0]);
            np[0][1] = off;
            np[1][0] = off;
            let trace = np[0][0] + np[1][1];
            if trace > c.trace_max {
                let s = c.trace_max / trace;
                np.iter_mut().flatten().for_each(|x| *x *= s);
            }
            if np.iter().flatten().all(|x| x.is_finite()) && np[0][0] > 0.0 && np[1][1] > 0.0 {
                ax.p = np;
                delta[i] = gain[0] * err;
                delta[i + 4] = gain[1] * err;
            }
        }
        Some(delta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::model::ModelGains;
    use crate::core::plant::{NoiseConfig, Plant, PlantConfig};
    use crate::core::trajectory::Trajectory;
    use proptest::prelude::*;

    fn state(pose: [f64; 4], vel: [f64; 4]) -> VehicleState {
        VehicleState {
            pose: Vec4::from(pose),
            vel_body: Vec4::from(vel),
        }
    }

    #[test]
    fn clip_hold_off_ends_after_its_time_or_when_clipping_persists() {
        let dt = 0.1;
        let mut ax = AxisRls {
            since_clipped_s: f64::INFINITY,
            ..AxisRls::default()
        };
        assert!(!ax.held_off(1.0, 2.0), "never clipped");
        for _ in 0..5 {
            ax.track_clipping(1.0, dt);
        }
        assert!(ax.held_off(1.0, 2.0), "just clipped");
        for _ in 0..9 {
            ax.track_clipping(0.5, dt);
        }
        assert!(ax.held_off(1.0, 2.0), "0.9 s after");
        ax.track_clipping(-0.5, dt);
        ax.track_clipping(-0.5, dt);
        assert!(!ax.held_off(1.0, 2.0), "1.1 s after");
        for _ in 0..25 {
            ax.track_clipping(-1.0, dt);
        }
        assert!(!ax.held_off(1.0, 2.0), "clipped 2.5 s: learn to get out");
        for _ in 0..3 {
            ax.track_clipping(0.0, dt);
        }
        assert!(!ax.held_off(1.0, 2.0), "2.2 s net clipped: still escaping");
        for _ in 0..3 {
            ax.track_clipping(0.0, dt);
        }
        assert!(ax.held_off(1.0, 2.0), "1.9 s net, 0.6 s after: held off again");
    }

    #[test]
    fn kinematic_law_is_eq6() {
        let c = Controller::new(ControllerConfig::paper(ControllerCase::Kinematic));
        let s = state([0.0, 0.0, 1.0, 0.5], [0.0; 4]);
        let r = Reference {
            pose: Vec4::new(1.0, 0.0, 1.0, 0.5),
            vel: Vec4::new(0.1, 0.2, 0.0, 0.0),
            acc: Vec4::zeros(),
        };
        let (u_k, err) = c.kinematic(&s, &r);
        let world = Vec4::new(0.1 + 1.2 * (1.2f64).tanh(), 0.2, 0.0, 0.0);
        let expect = crate::core::frames::f_inverse(0.5) * world;
        assert!((u_k - expect).norm() < 1e-12);
        assert!((err - Vec4::new(1.0, 0.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn yaw_error_is_wrapped() {
        let c = Controller::new(ControllerConfig::paper(ControllerCase::Kinematic));
        let s = state([0.0, 0.0, 0.0, 3.1], [0.0; 4]);
        let r = Reference::hold(Vec4::new(0.0, 0.0, 0.0, -3.1));
        let (_, err) = c.kinematic(&s, &r);
        assert!((err[3] - (2.0 * std::f64::consts::PI - 6.2)).abs() < 1e-12);
    }

    #[test]
    fn compensator_with_true_parameters_gives_exponential_velocity_error() {
        // With xi = true xi, analytic du_k/dt and a fine step, e' = -Kd e.
        let gains = ModelGains::ARDRONE2;
        let mut cfg = ControllerConfig::paper(ControllerCase::Fixed);
        cfg.xi_init = gains.to_xi().into();
        cfg.derivative = Derivative::Analytic;
        cfg.kappa1 = [0.3; 4]; // keeps u inside [-1, 1]: no saturation in this test
        cfg.kd = [1.5, 1.0, 2.0, 0.8];
        let mut ctl = Controller::new(cfg);
        let traj = Trajectory::paper_figure8(0.3);
        let mut plant = Plant::new(PlantConfig::ideal(gains, [0.4, 1.7, 0.9, 0.1]));
        let dt = 1e-3;
        let mut e0: Option<Vec4> = None;
        for k in 0..3000 {
            let t = k as f64 * dt;
            let s = plant.true_state();
            let out = ctl.step(dt, &s, &traj.sample(t), StepFlags::default());
            assert!(!out.saturated);
            let e = out.u_k - s.vel_body;
            match e0 {
                None => e0 = Some(e),
                Some(e0) => {
                    for i in 0..4 {
                        let expect = e0[i] * (-cfg.kd[i] * (t - dt)).exp();
                        assert!(
                            (e[i] - expect).abs() < 2e-3 * e0[i].abs().max(0.05),
                            "axis {i} t {t}: {} vs {expect}",
                            e[i]
                        );
                    }
                }
            }
            plant.step(&out.u, dt);
        }
    }

    #[test]
    fn lyapunov_function_does_not_increase_on_the_exact_model() {
        let gains = ModelGains::ARDRONE2;
        let xi_true = gains.to_xi();
        let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
        cfg.derivative = Derivative::Analytic;
        cfg.kappa1 = [0.3; 4];
        cfg.gamma = [2.0; 8];
        cfg.xi_init = (xi_true * 1.5).into();
        cfg.adaptation.projection = false;
        let mut ctl = Controller::new(cfg);
        let traj = Trajectory::paper_figure8(0.5);
        let mut plant = Plant::new(PlantConfig::ideal(gains, [0.1, 1.9, 1.0, 0.0]));
        let dt = 2e-4;
        let lyap = |e: &Vec4, xi_hat: &Xi| {
            let mut v = 0.0;
            for i in 0..4 {
                v += 0.5 * xi_true[i] * e[i] * e[i];
            }
            for j in 0..8 {
                let d = xi_hat[j] - xi_true[j];
                v += 0.5 * cfg.gamma[j] * d * d;
            }
            v
        };
        let mut prev = f64::INFINITY;
        let first = {
            let s = plant.true_state();
            let (u_k, _) = ctl.kinematic(&s, &traj.sample(0.0));
            lyap(&(u_k - s.vel_body), ctl.xi_hat())
        };
        let mut last = first;
        for k in 0..50_000 {
            let t = k as f64 * dt;
            let s = plant.true_state();
            let xi_before = *ctl.xi_hat();
            let out = ctl.step(dt, &s, &traj.sample(t), StepFlags::default());
            assert!(!out.saturated);
            let v = lyap(&(out.u_k - s.vel_body), &xi_before);
            assert!(v <= prev + 1e-6 * (1.0 + prev.abs()), "V rose at t = {t}: {prev} -> {v}");
            prev = v;
            last = v;
            plant.step(&out.u, dt);
        }
        assert!(last < first, "V did not decrease: {first} -> {last}");
    }

    #[test]
    fn adaptation_identifies_the_plant_with_rich_excitation() {
        let gains = ModelGains {
            ku: [3.0, 4.0, 2.5, 2.0],
            kv: [0.8, 1.0, 2.0, 1.5],
        };
        let xi_true = gains.to_xi();
        let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
        cfg.derivative = Derivative::Analytic;
        cfg.gamma = [0.05; 8];
        cfg.xi_init = [1.0; 8];
        let mut ctl = Controller::new(cfg);
        // Several incommensurate frequencies per axis: persistently exciting.
        let traj = |t: f64| {
            let f = |a: f64, w1: f64, w2: f64, w3: f64| {
                (
                    a * ((w1 * t).sin() + 0.6 * (w2 * t).sin() + 0.3 * (w3 * t).cos()),
                    a * (w1 * (w1 * t).cos() + 0.6 * w2 * (w2 * t).cos() - 0.3 * w3 * (w3 * t).sin()),
                    a * (-w1 * w1 * (w1 * t).sin() - 0.6 * w2 * w2 * (w2 * t).sin() - 0.3 * w3 * w3 * (w3 * t).cos()),
                )
            };
            let ax = [
                f(0.4, 0.5, 1.3, 2.1),
                f(0.4, 0.6, 1.7, 2.3),
                f(0.2, 0.7, 1.9, 0.4),
                f(0.2, 0.4, 1.1, 1.9),
            ];
            Reference {
                pose: Vec4::from_fn(|i, _| ax[i].0),
                vel: Vec4::from_fn(|i, _| ax[i].1),
                acc: Vec4::from_fn(|i, _| ax[i].2),
            }
        };
        let mut plant = Plant::new(PlantConfig::ideal(gains, [0.0; 4]));
        let dt = 0.005;
        for k in 0..(400.0 / dt) as usize {
            let t = k as f64 * dt;
            let s = plant.true_state();
            let out = ctl.step(dt, &s, &traj(t), StepFlags::default());
            plant.step(&out.u, dt);
        }
        for j in 0..8 {
            let rel = (ctl.xi_hat()[j] - xi_true[j]).abs() / xi_true[j];
            assert!(
                rel < 0.05,
                "xi{}: {} vs {} ({:.1} %)",
                j + 1,
                ctl.xi_hat()[j],
                xi_true[j],
                rel * 100.0
            );
        }
    }

    #[test]
    fn projection_keeps_inertia_terms_positive_under_noise_and_delay() {
        let mut pc = PlantConfig::ideal(ModelGains::ARDRONE2, [0.0, 0.0, 1.0, 0.0]);
        pc.delay_s = 0.1;
        pc.lag_tau_s = Some([0.15; 4]);
        pc.noise = NoiseConfig {
            pose_std: [0.02, 0.02, 0.02, 0.02],
            vel_std: [0.3; 4],
            seed: 3,
        };
        let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
        cfg.gamma = [0.01; 8]; // aggressive: the unprotected law drifts here
        let mut ctl = Controller::new(cfg);
        let mut plant = Plant::new(pc);
        let traj = Trajectory::paper_figure8(1.0);
        let mut min_seen = f64::INFINITY;
        for k in 0..(120.0 * 30.0) as usize {
            let t = k as f64 / 30.0;
            let s = plant.measure();
            let out = ctl.step(1.0 / 30.0, &s, &traj.sample(t), StepFlags::default());
            assert!(out.u.iter().all(|v| v.is_finite() && v.abs() <= 1.0));
            for i in 0..4 {
                min_seen = min_seen.min(ctl.xi_hat()[i]);
            }
            plant.step(&out.u, 1.0 / 30.0);
        }
        assert!(min_seen > 0.0, "xi1..4 reached {min_seen}");
    }

    #[test]
    fn freezing_options_hold_xi() {
        let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
        cfg.adaptation.enable_after_s = 1.0;
        let mut ctl = Controller::new(cfg);
        let s = state([0.0; 4], [0.1, 0.0, 0.0, 0.0]);
        let r = Reference::hold(Vec4::new(0.5, 0.2, 0.1, 0.0));
        let out = ctl.step(0.5, &s, &r, StepFlags::default());
        assert!(!out.adapted);
        let out = ctl.step(
            0.6,
            &s,
            &r,
            StepFlags {
                stale: true,
                ..StepFlags::default()
            },
        );
        assert!(!out.adapted);
        let before = *ctl.xi_hat();
        let out = ctl.step(
            0.1,
            &s,
            &r,
            StepFlags {
                grounded: true,
                ..StepFlags::default()
            },
        );
        assert!(!out.adapted, "learned while the vehicle was on the ground");
        assert_eq!(*ctl.xi_hat(), before);
        let out = ctl.step(0.1, &s, &r, StepFlags::default());
        assert!(out.adapted);
        assert_ne!(*ctl.xi_hat(), Xi::from([1.0; 8]));
    }

    #[test]
    fn adaptation_held_and_case_switched_in_flight() {
        let mut ctl = Controller::new(ControllerConfig::paper(ControllerCase::Adaptive));
        let s = state([0.0; 4], [0.1, 0.0, 0.0, 0.0]);
        let r = Reference::hold(Vec4::new(0.5, 0.2, 0.1, 0.0));
        ctl.set_adaptation(false);
        assert!(!ctl.step(0.1, &s, &r, StepFlags::default()).adapted);
        assert_eq!(*ctl.xi_hat(), Xi::from([1.0; 8]), "held");
        ctl.set_adaptation(true);
        assert!(ctl.step(0.1, &s, &r, StepFlags::default()).adapted);
        let learned = *ctl.xi_hat();
        ctl.set_case(ControllerCase::Fixed);
        assert!(!ctl.step(0.1, &s, &r, StepFlags::default()).adapted);
        assert_eq!(*ctl.xi_hat(), learned, "fixed keeps what was learned");
        ctl.set_case(ControllerCase::Identified);
        assert_eq!(*ctl.xi_hat(), Xi::from(ctl.config().xi_identified));
    }

    fn rls_config() -> ControllerConfig {
        let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
        cfg.adaptation.estimator = EstimatorKind::Rls;
        cfg
    }

    #[test]
    fn least_squares_covariance_moves_only_on_steps_it_learns_from() {
        let mut ctl = Controller::new(rls_config());
        let r = Reference::hold(Vec4::new(0.5, 0.2, 0.1, 0.0));
        ctl.set_adaptation(false);
        let p0 = ctl.rls.axes[0].p;
        for k in 0..60 {
            let v = 0.3 * (k as f64 * 0.3).sin();
            ctl.step(1.0 / 30.0, &state([0.0; 4], [v, v, v, v]), &r, StepFlags::default());
        }
        assert_eq!(ctl.rls.axes[0].p, p0, "held: the covariance is not spent on unused data");
        assert!(ctl.rls.primed, "the filters still run while held");
        ctl.set_adaptation(true);
        for k in 60..120 {
            let v = 0.3 * (k as f64 * 0.3).sin();
            ctl.step(1.0 / 30.0, &state([0.0; 4], [v, v, v, v]), &r, StepFlags::default());
        }
        assert_ne!(ctl.rls.axes[0].p, p0, "learning shrinks it");
    }

    #[test]
    fn white_velocity_noise_at_rest_does_not_pass_the_excitation_gate() {
        use rand::{Rng, SeedableRng};
        let mut cfg = rls_config();
        cfg.adaptation.rls.filter_tau_s = 0.3; // the shipped profiles'
        let mut ctl = Controller::new(cfg);
        let r = Reference::hold(Vec4::zeros());
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        // Hovering on the reference: 0.03 m/s of white velocity noise (the
        // profiles' vel_std) and nothing else to learn from. A first-order
        // filter's difference (the old a_f, 0.1 m/s^2 rms here) passed the
        // 0.05 gate on most steps.
        let mut learned = 0;
        for _ in 0..900 {
            let n: f64 = (rng.gen::<f64>() - 0.5) * 0.03 * 12f64.sqrt();
            let before = ctl.rls.axes[0].p;
            ctl.step(1.0 / 30.0, &state([0.0; 4], [n, 0.0, 0.0, 0.0]), &r, StepFlags::default());
            learned += usize::from(ctl.rls.axes[0].p != before);
        }
        assert!(learned < 900 / 50, "noise counted as excitation on {learned} of 900 steps");
    }

    #[test]
    fn switching_case_starts_the_estimator_filters_afresh() {
        let mut ctl = Controller::new(rls_config());
        let r = Reference::hold(Vec4::new(0.5, 0.2, 0.1, 0.0));
        ctl.step(0.1, &state([0.0; 4], [0.2, 0.0, 0.0, 0.0]), &r, StepFlags::default());
        ctl.step(0.1, &state([0.0; 4], [0.2, 0.0, 0.0, 0.0]), &r, StepFlags::default());
        assert!(ctl.rls.primed && !ctl.rls.history.is_empty());
        ctl.set_case(ControllerCase::Fixed);
        assert!(!ctl.rls.primed && ctl.rls.history.is_empty());
        // The same case again changes nothing.
        ctl.step(0.1, &state([0.0; 4], [0.2, 0.0, 0.0, 0.0]), &r, StepFlags::default());
        ctl.set_case(ControllerCase::Fixed);
        assert!(ctl.prev_u_k.is_some());
    }

    #[test]
    fn dead_zone_ignores_small_errors() {
        let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
        cfg.adaptation.dead_zone = [10.0; 4];
        let mut ctl = Controller::new(cfg);
        let s = state([0.0; 4], [0.0; 4]);
        ctl.step(0.1, &s, &Reference::hold(Vec4::new(0.5, 0.2, 0.1, 0.0)), StepFlags::default());
        assert_eq!(*ctl.xi_hat(), Xi::from([1.0; 8]));
    }

    #[test]
    fn non_finite_state_gives_zero_command() {
        let mut ctl = Controller::new(ControllerConfig::paper(ControllerCase::Adaptive));
        let s = state([f64::NAN, 0.0, 0.0, 0.0], [0.0; 4]);
        let out = ctl.step(0.03, &s, &Reference::hold(Vec4::zeros()), StepFlags::default());
        assert_eq!(out.u, Vec4::zeros());
        assert_eq!(*ctl.xi_hat(), Xi::from([1.0; 8]));
    }

    fn finite_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            -1e6f64..1e6,
            -10.0f64..10.0,
            Just(0.0),
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(1e300),
        ]
    }

    proptest! {
        #[test]
        fn command_is_always_finite_and_bounded(
            pose in prop::array::uniform4(finite_f64()),
            vel in prop::array::uniform4(finite_f64()),
            rpose in prop::array::uniform4(-100.0f64..100.0),
            dt in prop_oneof![0.0f64..1.0, Just(f64::NAN), Just(-1.0)],
            case in 0usize..4,
            steps in 1usize..5,
        ) {
            let mut ctl = Controller::new(ControllerConfig::paper(ControllerCase::ALL[case]));
            let s = state(pose, vel);
            for _ in 0..steps {
                let out = ctl.step(dt, &s, &Reference::hold(Vec4::from(rpose)), StepFlags::default());
                prop_assert!(out.u.iter().all(|v| v.is_finite() && v.abs() <= 1.0), "{:?}", out.u);
                prop_assert!(ctl.xi_hat().iter().all(|v| v.is_finite()));
                prop_assert!((0..4).all(|i| ctl.xi_hat()[i] > 0.0));
            }
        }
    }
}
