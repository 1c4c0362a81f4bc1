//! The controller's cases, options and gains, the runtime's per-step
//! flags, and what one step outputs.

use crate::core::frames::{body_to_world, world_to_body, Vec4};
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

/// How the state is carried over the prediction horizon (`predict_s` plus
/// the state's age) before the law sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Predictor {
    /// Constant acceleration, from the filtered velocity's derivative.
    #[default]
    Acceleration,
    /// The estimated model (`xi_hat`) driven by the commands already sent
    /// within the horizon: those the measured state cannot show yet. A
    /// velocity-setpoint autopilot's delay is then outside the loop the law
    /// closes (a Smith predictor on the adapted model).
    Model,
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
    /// Composite only. 0: one estimate, which the gradient term moves and
    /// the least squares corrects (its prediction error then includes the
    /// gradient's steps). Above 0: the least squares keeps its own estimate
    /// from its own data, and `xi_hat` (its estimate plus what the gradient
    /// term added) relaxes to it with this time constant, s.
    pub gradient_relax_s: f64,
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
            gradient_relax_s: 0.0,
        }
    }
}

impl AdaptationConfig {
    /// The least squares keeps its own estimate, which `xi_hat` relaxes to
    /// (`rls.gradient_relax_s` above 0, composite estimator only).
    pub fn least_squares_own_estimate(&self) -> bool {
        self.estimator == EstimatorKind::Composite && self.rls.gradient_relax_s > 0.0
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
    /// Composite estimator only: hold the gradient term on an axis while the
    /// least-squares prediction error there is more than this many times its
    /// running rms, and for `unexplained_hold_s` after (0 = off). The
    /// gradient law reads every velocity error as a parameter error; a
    /// disturbance the model does not describe (an autopilot's own loops
    /// retrimming after a change of the vehicle, a gust) drives it through
    /// the regressor's sign changes into swings of xi_hat that outlast the
    /// disturbance. Least squares keeps learning meanwhile, so a lasting
    /// change is still learned, and once its model explains the data again
    /// the gradient term resumes. The running rms has the least-squares
    /// memory (`-1 / ln forgetting_per_s`, 1..60 s), is taken from the steps
    /// the gate passes, and the gate opens only after one memory of them; a
    /// hold longer than one memory takes the new level as the normal one.
    pub unexplained_factor: f64,
    pub unexplained_hold_s: f64,
    /// With the gate: when it first holds an axis, restart that axis's
    /// least-squares covariance at `rls.p0`, so the new vehicle is learned
    /// within seconds rather than over the forgetting memory (covariance
    /// resetting). Not after an estimate jump (a GNSS glitch is not a new
    /// vehicle). Default false.
    pub relearn_on_unexplained: bool,
    /// After the runtime shifts an estimate jump out (`shift_estimate`: an
    /// estimator reset the autopilot counts or the jump gate sees), learn
    /// nothing for this long after the last shift, s (0 = off; default 5).
    /// An EKF that stepped walks the rest of the way over seconds, its
    /// velocity and position disagreeing meanwhile, and a model learned
    /// from that motion is not the vehicle's (ArduCopter SITL's 3 m GPS
    /// glitch: docs/faults-firmware.md). The law flies on with the
    /// parameters it has.
    pub reset_hold_s: f64,
    /// Which law (default: eq. 23).
    pub estimator: EstimatorKind,
    pub rls: RlsConfig,
    /// With `projection`, also keep each axis's `xi_b >= kd * xi_a` (xi5 >=
    /// kd1 xi1, ...): the command `xi_a (u_k' + kd u_k) + (xi_b - kd xi_a) v`
    /// then never feeds the measured velocity back negatively, so the
    /// compensator never raises the gain of the autopilot's own velocity
    /// loop. A model learned with a time constant above 1 / kd does raise
    /// it, and with the attitude lag the model leaves out, the two loops
    /// can oscillate, which teaches a still slower model (measured: PX4 SIH
    /// with more roll and pitch inertia, docs/airframes.md). The set is a
    /// half-plane, so the projection keeps the law's Lyapunov argument.
    /// Default false: the paper's law.
    pub guard_inner_loop: bool,
}

impl Default for AdaptationConfig {
    fn default() -> Self {
        AdaptationConfig {
            enable_after_s: 0.0,
            projection: true,
            // xi5..xi8 = Kv/Ku >= 0: no vehicle has negative damping. Bounding
            // them at 0 keeps noise from driving the damping estimate negative
            // (what that gains: docs/tracking.md, "Figures behind the code's defaults").
            xi_min: [1e-3, 1e-3, 1e-3, 1e-3, 0.0, 0.0, 0.0, 0.0],
            xi_max: [20.0, 20.0, 20.0, 20.0, 20.0, 20.0, 20.0, 20.0],
            leakage: 0.0,
            xi_prior: None,
            dead_zone: [0.0; 4],
            freeze_on_saturation: false,
            clip_holdoff_s: 0.0,
            clip_escape_s: 2.0,
            unexplained_factor: 0.0,
            unexplained_hold_s: 2.0,
            relearn_on_unexplained: false,
            reset_hold_s: 5.0,
            estimator: EstimatorKind::Gradient,
            rls: RlsConfig::default(),
            guard_inner_loop: false,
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
    /// Ask for `v - d`, where `d` is the drift observer's estimate
    /// (`drift_observer`; nothing while its bandwidth is 0), as the
    /// compensated cases do: the observer corrects the autopilot's
    /// estimate, not the law, so a comparison of laws has it under both.
    /// `false` is the bare baseline, `v_d + kp e` as users fly it.
    pub observer: bool,
}

impl Default for FeedforwardGains {
    fn default() -> Self {
        FeedforwardGains {
            kp: [2.0; 4],
            ka: [0.0; 4],
            accel_in_setpoint: true,
            observer: true,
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
    /// Integral gain on the pose error in the kinematic law (1/s^2): `u_k`
    /// gains `ki * int(xtilde)`. 0 is the paper's law. It takes out a bias
    /// between the velocity an autopilot regulates (its own estimate) and
    /// the motion its position estimate shows, which a proportional law
    /// leaves as a standing error of bias / (kappa1 kappa2).
    pub ki: [f64; 4],
    /// The integral term's bound per axis (m/s, rad/s): `|ki * int| <= i_limit`.
    pub i_limit: [f64; 4],
    /// Bandwidth of the drift observer per axis (rad/s; 0, the paper's law,
    /// turns it off): the autopilot is asked for `u_k - d`, where `d` is how
    /// fast its position estimate leaves the integral of its velocity
    /// estimate (`drift`).
    pub drift_observer: [f64; 4],
    /// The drift's bound per axis (m/s, rad/s).
    pub drift_limit: [f64; 4],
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
    /// Predict the state this far ahead (s) per axis before the law, plus
    /// the state's age the runtime passes in: the vehicle's delay (0: off).
    pub predict_s: [f64; 4],
    pub predictor: Predictor,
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
            ki: [0.0; 4],
            i_limit: [0.5; 4],
            drift_observer: [0.0; 4],
            drift_limit: [1.0; 4],
            gamma: [13.0, 12.4, 0.1, 0.1, 2.0, 2.3, 0.8, 0.5],
            xi_init: [1.0; 8],
            xi_identified: crate::core::model::ModelGains::ARDRONE2.to_xi().into(),
            derivative: Derivative::BackwardDifference,
            adaptation: AdaptationConfig::default(),
            frame: ModelFrame::Body,
            velocity_scale: None,
            accel_feedforward: false,
            predict_s: [0.0; 4],
            predictor: Predictor::Acceleration,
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
    /// The state is the one the last step already had (a timer step while a
    /// sample is missing): the drift observer waits for the next sample,
    /// whose dt then spans the gap.
    pub repeated: bool,
    /// The time from the previous fresh state to this one on the vehicle's
    /// own clock (s), when the runtime knows it: the drift observer and the
    /// kinematic integral integrate over it, since a step's `dt` is bounded
    /// to a few control periods and a gap in the samples is longer. `None`:
    /// the step's `dt` (an offline run, where each step is a sample).
    pub sample_dt_s: Option<f64>,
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
    pub(super) fn zero(frame: ModelFrame) -> ControlOutput {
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
