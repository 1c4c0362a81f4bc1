//! The paper's controller: kinematic law (eq. 6), dynamic compensator
//! (eqs. 10-14) and gradient adaptation (eq. 23), with the robust options the
//! paper lacks, a faster estimator on the same parametrisation, and the two
//! baselines users already have. Pure: every call takes `dt`; no clock, no I/O.
//!
//! The hot path avoids 4 x 8 products: every regressor here is two diagonals,
//! so `G xi` and `G' e` are done per axis, and the estimator is four
//! independent two-parameter least-squares problems.
//!
//! One concept a file: `config` (cases, options, gains, flags, outputs),
//! this file (the controller: the kinematic law and the compensator),
//! `estimators` (gradient and least squares), `baselines` (feedforward,
//! the autopilot's own controller).

mod baselines;
mod config;
mod drift;
mod estimators;
#[cfg(test)]
mod tests;

pub use config::*;
use drift::{DriftObserver, MAX_SPAN_S};
use estimators::RlsState;

use crate::core::frames::{body_to_world, world_to_body, wrap_pi, Vec4};
use crate::core::model::{apply_diag_pair, VehicleState, Xi};
use crate::core::trajectory::Reference;

/// The controller with its state (`xi_hat`, previous `u_k`, time, filters).
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: ControllerConfig,
    xi_hat: Xi,
    xi_prior: Xi,
    gamma_inv: Xi,
    prev_u_k: Option<Vec4>,
    t: f64,
    /// Controller time of the last [`Controller::shift_estimate`]: the
    /// unexplained-error gate stands aside for a least-squares memory after
    /// it (the error it sees then is the estimator's, not the vehicle's).
    estimate_shifted_at: Option<f64>,
    /// Filtered velocity (model frame) and its derivative, the acceleration
    /// estimate used for prediction.
    vel_f: Option<Vec4>,
    acc_est: Vec4,
    rls: RlsState,
    last_u: Vec4,
    last_ff: Vec4,
    /// Adaptation allowed (a mission segment or a ground station may hold it).
    adaptation_on: bool,
    /// `int(xtilde) dt` of the kinematic law's integral term (world frame),
    /// held within `i_limit / ki`.
    err_int: Vec4,
    /// The velocity (world frame, m/s and rad/s) the last step asked for
    /// beyond what reached the vehicle, per axis: its own clip and the
    /// runtime's clamps after it (geofence, segment speed limits). The
    /// integral unwinds by it (back-calculation).
    windup: Vec4,
    /// How fast the position estimate leaves the velocity estimate's integral.
    drift: DriftObserver,
}

/// The back-calculation's tracking time (s): a command clipped by `x` m/s
/// takes `x / T` m/s^2 off the integral term, so a sustained clip unwinds
/// it within about `T` rather than holding it where it wound up; a clip
/// then settles where the excess is `ki |xtilde| T` (0.2 m/s at 2 m off
/// with ki = 1).
const ANTI_WINDUP_TRACKING_S: f64 = 0.1;

/// `xtilde = x_d - x`, the yaw error wrapped to (-pi, pi].
fn pose_error(state: &VehicleState, reference: &Reference) -> Vec4 {
    let mut err = reference.pose - state.pose;
    err[3] = wrap_pi(err[3]);
    err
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
            estimate_shifted_at: None,
            vel_f: None,
            acc_est: Vec4::zeros(),
            last_u: Vec4::zeros(),
            last_ff: Vec4::zeros(),
            adaptation_on: true,
            err_int: Vec4::zeros(),
            windup: Vec4::zeros(),
            drift: DriftObserver::default(),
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
            self.err_int = Vec4::zeros();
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
        self.drift.restart();
    }

    /// The drift observer's estimate (world frame, m/s and rad/s): the
    /// velocity the position estimate shows beyond the velocity estimate.
    pub fn drift(&self) -> Vec4 {
        self.drift.drift()
    }

    /// The autopilot moved its position estimate by `delta` (world frame):
    /// an estimator reset or a GNSS jump. The drift observer moves with it,
    /// so the step is not read as drift; the runtime shifts the reference
    /// by the same delta, so it is not flown either.
    pub fn shift_estimate(&mut self, delta: &Vec4) {
        if delta.iter().all(|x| x.is_finite()) {
            self.drift.shift(delta);
            self.estimate_shifted_at = Some(self.t);
        }
    }

    /// The runtime limited the last command after the controller (geofence,
    /// a segment's speed limit): `asked` is the world velocity the
    /// controller's command stood for, `sent` what went out. The integral
    /// unwinds by the difference on each axis.
    pub fn limited_after(&mut self, asked: &Vec4, sent: &Vec4) {
        let excess = asked - sent;
        if excess.iter().all(|x| x.is_finite()) {
            self.windup += excess;
        }
    }

    /// The same in the body frame of yaw `psi`, beside a body velocity.
    pub fn drift_body(&self, psi: f64) -> Vec4 {
        world_to_body(psi, &self.drift.drift())
    }

    /// The kinematic law (eq. 6): `u_k = F^-1 (xdot_d + kappa1 tanh(kappa2 xtilde))`,
    /// in the body frame.
    #[inline]
    pub fn kinematic(&self, state: &VehicleState, reference: &Reference) -> (Vec4, Vec4) {
        let (world, err) = self.kinematic_world(state, reference);
        (world_to_body(state.pose[3], &world), err)
    }

    fn kinematic_world(&self, state: &VehicleState, reference: &Reference) -> (Vec4, Vec4) {
        let err = pose_error(state, reference);
        (self.kinematic_law_world(reference, &err), err)
    }

    /// Eq. 6 in the world frame for the pose error `err`, plus the integral term.
    fn kinematic_law_world(&self, reference: &Reference, err: &Vec4) -> Vec4 {
        let k1 = &self.cfg.kappa1;
        let k2 = &self.cfg.kappa2;
        let int = self.integral_term();
        Vec4::from_fn(|i, _| reference.vel[i] + k1[i] * (k2[i] * err[i]).tanh() + int[i])
    }

    /// `ki * int(xtilde)`, world frame (zero with the paper's `ki = 0`).
    fn integral_term(&self) -> Vec4 {
        Vec4::from_fn(|i, _| self.cfg.ki[i] * self.err_int[i])
    }

    /// The interval a fresh state covers on the vehicle's clock (the
    /// step's `dt` when the runtime does not say); `None` for a repeated
    /// state, which covers nothing the next fresh one will not.
    fn sample_interval(dt: f64, flags: StepFlags) -> Option<f64> {
        if flags.repeated {
            return None;
        }
        Some(flags.sample_dt_s.filter(|d| !d.is_nan()).unwrap_or(dt)).filter(|d| *d > 0.0)
    }

    /// Integrate the pose error over the sample's interval, unless the
    /// state is stale, grounded or repeated (the next fresh sample spans
    /// that time), or the interval is a gap; per axis, back-calculation
    /// takes out what the last command asked beyond what reached the
    /// vehicle (`windup`), so an axis that clips unwinds while clipped and
    /// the others integrate on. Bound to `i_limit`.
    fn integrate_error(&mut self, dt: f64, err: &Vec4, flags: StepFlags) {
        let windup = std::mem::take(&mut self.windup);
        let Some(h) = Self::sample_interval(dt, flags) else { return };
        if flags.stale || flags.grounded || h > MAX_SPAN_S {
            return;
        }
        for i in 0..4 {
            let ki = self.cfg.ki[i];
            if ki > 0.0 && err[i].is_finite() {
                let bound = self.cfg.i_limit[i] / ki;
                // Unwind the share `h / T` of the integral that the excess
                // velocity stands for (all of it within one step at most:
                // past that, a long interval would overshoot).
                let unwind = (h / ANTI_WINDUP_TRACKING_S).min(1.0) * windup[i] / ki;
                self.err_int[i] = (self.err_int[i] + err[i] * h - unwind).clamp(-bound, bound);
            }
        }
    }

    /// Analytic `d/dt` of the world-frame velocity asked of the autopilot
    /// (`u_k - d`) along the measured motion: the pose moves at `v + d`.
    /// The drift's rate is the observer's, low-passed (`drift::RATE_TAU_S`):
    /// unfiltered it passes the position's noise at a flat gain of `w^2`.
    fn kinematic_rate_world(&self, state: &VehicleState, reference: &Reference, err: &Vec4) -> Vec4 {
        let drift_rate = self.drift.rate();
        let xdot_w = body_to_world(state.pose[3], &state.vel_body) + self.drift.drift();
        let k1 = &self.cfg.kappa1;
        let k2 = &self.cfg.kappa2;
        let int = self.integral_term();
        Vec4::from_fn(|i, _| {
            let th = (k2[i] * err[i]).tanh();
            let err_rate = reference.vel[i] - xdot_w[i];
            // d/dt (ki int) = ki xtilde while the integral is inside its bound.
            let int_rate = if int[i].abs() < self.cfg.i_limit[i] {
                self.cfg.ki[i] * err[i]
            } else {
                0.0
            };
            reference.acc[i] + k1[i] * k2[i] * (1.0 - th * th) * err_rate + int_rate - drift_rate[i]
        })
    }

    /// Analytic `d/dt u_k` in the body frame, for the world-frame velocity
    /// `world` asked of the autopilot.
    fn kinematic_rate(&self, state: &VehicleState, reference: &Reference, err: &Vec4, world: &Vec4) -> Vec4 {
        let psi = state.pose[3];
        let psidot = state.vel_body[3];
        let world_rate = self.kinematic_rate_world(state, reference, err);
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
        self.observe_drift(dt, state, flags);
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
        let err_now = pose_error(state, reference);
        let error_norm = err_now.norm();
        let out = match self.cfg.case {
            // Neither has the integral: nothing to unwind.
            ControllerCase::Feedforward => {
                self.windup = Vec4::zeros();
                self.feedforward(&control_state, reference)
            }
            ControllerCase::Autopilot => {
                self.windup = Vec4::zeros();
                self.autopilot(reference)
            }
            _ => self.compensated(dt, &control_state, reference, flags, &v_meas),
        };
        ControlOutput {
            frame,
            pose_error: err_now,
            error_norm,
            ..out
        }
    }

    /// Update the drift observer on fresh, airborne states; otherwise it
    /// holds its estimate and restarts from the next pose. `step` does this
    /// itself; a runtime calls it while another law flies (a transfer).
    pub fn observe_drift(&mut self, dt: f64, state: &VehicleState, flags: StepFlags) {
        let omega = self.cfg.drift_observer;
        if omega.iter().all(|w| *w <= 0.0) {
            return;
        }
        if flags.stale || flags.grounded {
            self.drift.restart();
            return;
        }
        let Some(h) = Self::sample_interval(dt, flags) else { return };
        let v_w = body_to_world(state.pose[3], &state.vel_body);
        self.drift.update(h, &state.pose, &v_w, &omega, &self.cfg.drift_limit);
    }

    /// What the clip took off the command, as a world velocity (the full
    /// scale's units; the paper's normalized command without one).
    fn clip_excess_world(&self, psi: f64, raw: &Vec4, clipped: &Vec4) -> Vec4 {
        let scale = self.cfg.velocity_scale.unwrap_or([1.0; 4]);
        let excess = Vec4::from_fn(|i, _| {
            if raw[i].is_finite() {
                (raw[i] - clipped[i]) * scale[i]
            } else {
                0.0
            }
        });
        match self.cfg.frame {
            ModelFrame::World => excess,
            ModelFrame::Body => body_to_world(psi, &excess),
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

    fn compensated(&mut self, dt: f64, state: &VehicleState, reference: &Reference, flags: StepFlags, v_meas: &Vec4) -> ControlOutput {
        let err = pose_error(state, reference);
        self.integrate_error(dt, &err, flags);
        // The velocity asked of the autopilot: what the law wants the pose to
        // do, less the drift between the autopilot's two estimates.
        let u_k_world = self.kinematic_law_world(reference, &err) - self.drift.drift();
        let world = self.cfg.frame == ModelFrame::World;
        let u_k = if world {
            u_k_world
        } else {
            world_to_body(state.pose[3], &u_k_world)
        };
        let v = self.model_velocity(state);
        let u_k_rate = match (self.cfg.derivative, self.prev_u_k) {
            (Derivative::Analytic, _) if world => self.kinematic_rate_world(state, reference, &err),
            (Derivative::Analytic, _) => self.kinematic_rate(state, reference, &err, &u_k_world),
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
        self.windup += self.clip_excess_world(state.pose[3], &raw, &u);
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
}
