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
use std::collections::VecDeque;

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
    /// The commands of the last steps (model frame) with how long each was
    /// held, newest last: what the model predictor drives the model with.
    sent: VecDeque<(f64, Vec4)>,
    /// The sum of `sent`'s hold times (s).
    sent_span_s: f64,
    /// The command of the last step (model frame), until the next step says
    /// how long it was held.
    last_sent: Option<Vec4>,
    rls: RlsState,
    /// The command (model frame, normalised) and feed-forward this law
    /// produced on its last step; `None` until it has produced one since
    /// it started or lost the state stream. Before that the vehicle flew
    /// someone else's commands (the transfer's, the runtime's zero while
    /// stale), which the least squares must not take for this law's.
    last_command: Option<(Vec4, Vec4)>,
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

/// The longest span of commands the model predictor keeps (s): the
/// horizon's bound (1 s) plus the state age's (1 s).
const MAX_PREDICTION_S: f64 = 2.0;

/// The model's velocity after holding command `u` for `h` s from `v`, on
/// one axis of `u = xi_a vdot + xi_b v`: a first-order lag of time constant
/// `xi_a / xi_b` towards `u / xi_b` (a pure integrator when `xi_b` is 0).
/// A degenerate model (`xi_a <= 0`) holds the velocity.
fn held_response(v: f64, u: f64, xi_a: f64, xi_b: f64, h: f64) -> f64 {
    if !(xi_a > 0.0 && xi_a.is_finite() && xi_b.is_finite()) {
        return v;
    }
    if xi_b > 0.0 {
        let target = u / xi_b;
        target + (v - target) * (-h * xi_b / xi_a).exp()
    } else {
        v + u / xi_a * h
    }
}

fn finite_reference(r: &Reference) -> bool {
    r.pose.iter().chain(r.vel.iter()).chain(r.acc.iter()).all(|v| v.is_finite())
}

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
            sent: VecDeque::new(),
            sent_span_s: 0.0,
            last_sent: None,
            last_command: None,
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
        self.sent.clear();
        self.sent_span_s = 0.0;
        self.last_sent = None;
        self.rls.primed = false;
        self.rls.history.clear();
        self.last_command = None;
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

    /// The state with each axis `horizons[i]` s ahead: a prediction per
    /// distinct horizon, each axis's pose and model-frame velocity taken
    /// from its own (an autopilot's horizontal loop lags its attitude loop;
    /// its vertical and yaw loops do not).
    fn predicted_per_axis(&self, state: &VehicleState, horizons: &Vec4) -> VehicleState {
        if horizons.iter().all(|h| *h <= 0.0) {
            return *state;
        }
        let mut pose = state.pose;
        let mut v = self.model_velocity(state);
        let mut done: [Option<(f64, VehicleState)>; 4] = [None; 4];
        for i in 0..4 {
            let h = horizons[i];
            let ahead = match done.iter().flatten().find(|(k, _)| *k == h) {
                Some((_, s)) => *s,
                None => self.predicted(state, h),
            };
            done[i] = Some((h, ahead));
            pose[i] = ahead.pose[i];
            v[i] = self.model_velocity(&ahead)[i];
        }
        self.state_from_model(pose, &v)
    }

    /// The state of pose `pose` and model-frame velocity `v`.
    fn state_from_model(&self, pose: Vec4, v: &Vec4) -> VehicleState {
        VehicleState {
            pose,
            vel_body: match self.cfg.frame {
                ModelFrame::Body => *v,
                ModelFrame::World => world_to_body(pose[3], v),
            },
        }
    }

    /// The state `horizon` s ahead, by the configured predictor.
    fn predicted(&self, state: &VehicleState, horizon: f64) -> VehicleState {
        if !(horizon > 0.0 && horizon.is_finite()) {
            return *state;
        }
        let out = match self.cfg.predictor {
            Predictor::Acceleration => self.predicted_by_acceleration(state, horizon),
            Predictor::Model => self.predicted_by_model(state, horizon),
        };
        if out.is_finite() {
            out
        } else {
            *state
        }
    }

    /// Remember how long the last command was held (`dt`), keeping what
    /// the longest horizon (1 s ahead plus 1 s of age) can use.
    fn record_sent(&mut self, dt: f64) {
        if let Some(u) = self.last_sent.take() {
            if dt > 0.0 {
                self.sent.push_back((dt, u));
                self.sent_span_s += dt;
            }
        }
        while self.sent_span_s > MAX_PREDICTION_S {
            match self.sent.pop_front() {
                Some((h, _)) => self.sent_span_s -= h,
                None => {
                    self.sent_span_s = 0.0;
                    break;
                }
            }
        }
    }

    /// The model predictor is on: only then are the commands recorded.
    fn predicts_by_model(&self) -> bool {
        self.cfg.predictor == Predictor::Model && self.cfg.predict_s.iter().any(|h| *h > 0.0)
    }

    /// The command `out` in the model frame, for the model predictor.
    fn remember_sent(&mut self, out: &ControlOutput, psi: f64) {
        self.last_sent = match (out.position, out.frame, self.cfg.frame) {
            // The autopilot's own controller flies a position: no model.
            (Some(_), _, _) => None,
            (None, ModelFrame::World, ModelFrame::Body) => Some(world_to_body(psi, &out.u)),
            (None, _, _) => Some(out.u),
        };
    }

    /// The state `horizon` s ahead under the estimated model (`xi_hat`)
    /// driven by the commands sent within the horizon, oldest first: the
    /// measured state has not seen them yet. Where the record is shorter
    /// than the horizon (the first steps), the velocity is held. Each
    /// command is held exactly (a first-order lag per axis); the pose
    /// moves by the mean velocity of each interval, plus the drift.
    fn predicted_by_model(&self, state: &VehicleState, horizon: f64) -> VehicleState {
        let mut v = self.model_velocity(state);
        let mut pose = state.pose;
        let to_world = |psi: f64, v: &Vec4| match self.cfg.frame {
            ModelFrame::World => *v,
            ModelFrame::Body => body_to_world(psi, v),
        };
        // The newest commands that cover the horizon; the oldest of them
        // was held partly before it.
        let mut start = self.sent.len();
        let mut covered = 0.0;
        while start > 0 && covered < horizon {
            start -= 1;
            covered += self.sent[start].0;
        }
        pose += to_world(pose[3], &v) * (horizon - covered).max(0.0);
        let mut before_horizon = (covered - horizon).max(0.0);
        for (held, u) in self.sent.iter().skip(start) {
            let h = held - before_horizon;
            before_horizon = 0.0;
            let next = Vec4::from_fn(|i, _| held_response(v[i], u[i], self.xi_hat[i], self.xi_hat[i + 4], h));
            let mid_psi = pose[3] + 0.25 * (v[3] + next[3]) * h;
            pose += to_world(mid_psi, &((v + next) * 0.5)) * h;
            v = next;
        }
        pose += self.drift.drift() * horizon;
        pose[3] = wrap_pi(pose[3]);
        self.state_from_model(pose, &v)
    }

    /// The state `horizon` s ahead under the estimated acceleration.
    fn predicted_by_acceleration(&self, state: &VehicleState, horizon: f64) -> VehicleState {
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
        VehicleState {
            pose,
            vel_body: world_to_body(pose[3], &v_next),
        }
    }

    /// How far ahead the law looks at this step, per axis (s): `predict_s`
    /// plus the state's age, 0 on an axis whose prediction is off. A
    /// caller that has the trajectory gives [`Controller::step_ahead`] the
    /// reference this much later ([`Controller::reference_ahead`]).
    pub fn prediction_horizons(&self, flags: &StepFlags) -> Vec4 {
        let age = if flags.state_age_s.is_finite() {
            flags.state_age_s.clamp(0.0, 1.0)
        } else {
            0.0
        };
        Vec4::from_fn(|i, _| {
            if self.cfg.predict_s[i] > 0.0 {
                self.cfg.predict_s[i] + age
            } else {
                0.0
            }
        })
    }

    /// The reference each axis's prediction is compared with: axis `i` of
    /// `sample(h)` at its horizon `h` ([`Controller::prediction_horizons`]).
    /// `None` while prediction is off.
    pub fn reference_ahead(&self, flags: &StepFlags, sample: impl Fn(f64) -> Reference) -> Option<Reference> {
        let horizons = self.prediction_horizons(flags);
        if horizons.iter().all(|h| *h <= 0.0) {
            return None;
        }
        Some(Reference::per_axis(&horizons, sample))
    }

    /// One control step of length `dt` (s). Returns a finite command in [-1, 1].
    /// A non-finite state yields a zero command and leaves `xi_hat` untouched.
    /// With prediction on, the reference over each axis's horizon is
    /// extrapolated at constant acceleration; [`Controller::step_ahead`]
    /// takes it from the trajectory instead.
    pub fn step(&mut self, dt: f64, state: &VehicleState, reference: &Reference, flags: StepFlags) -> ControlOutput {
        self.step_ahead(dt, state, reference, None, flags)
    }

    /// [`Controller::step`] with `ahead`, the reference over the prediction
    /// horizons ([`Controller::reference_ahead`]; ignored while prediction
    /// is off, and a non-finite one is extrapolated from `reference`).
    pub fn step_ahead(
        &mut self,
        dt: f64,
        state: &VehicleState,
        reference: &Reference,
        ahead: Option<&Reference>,
        flags: StepFlags,
    ) -> ControlOutput {
        let dt = if dt.is_finite() && dt > 0.0 { dt } else { 0.0 };
        self.t += dt;
        let frame = match self.cfg.case {
            ControllerCase::Feedforward | ControllerCase::Autopilot => ModelFrame::World,
            _ => self.cfg.frame,
        };
        if !state.is_finite() || !finite_reference(reference) {
            self.reset_derivative();
            return ControlOutput::zero(frame);
        }
        self.observe_drift(dt, state, flags);
        let by_model = self.predicts_by_model();
        if by_model {
            self.record_sent(dt);
        }
        let v_meas = self.model_velocity(state);
        // Prediction (and the acceleration estimate it needs) only when asked
        // for: the state's age alone is microseconds on a companion computer.
        let horizons = self.prediction_horizons(&flags);
        let predicting = horizons.iter().any(|h| *h > 0.0);
        if predicting && self.cfg.predictor == Predictor::Acceleration {
            self.filter_velocity(dt, &v_meas);
        }
        let control_state = self.predicted_per_axis(state, &horizons);
        let control_reference = match ahead {
            Some(r) if predicting && finite_reference(r) => *r,
            _ => reference.ahead_per_axis(&horizons),
        };
        // The paper's metric uses the measured pose, not the prediction.
        let err_now = pose_error(state, reference);
        let error_norm = err_now.norm();
        let out = match self.cfg.case {
            // Neither has the integral: nothing to unwind.
            ControllerCase::Feedforward => {
                self.windup = Vec4::zeros();
                self.feedforward(&control_state, &control_reference)
            }
            // The firmware's own controller flies the reference as it is.
            ControllerCase::Autopilot => {
                self.windup = Vec4::zeros();
                self.autopilot(reference)
            }
            _ => self.compensated(dt, &control_state, &control_reference, flags, &v_meas),
        };
        if by_model {
            self.remember_sent(&out, state.pose[3]);
        }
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
        self.last_command = Some((u, ff_model));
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
