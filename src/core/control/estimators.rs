//! The estimators of `xi_hat`: the paper's gradient law (eq. 23) with the
//! robust options, and least squares on the filtered model's prediction
//! error (the composite estimator runs both).

use super::{Controller, EstimatorKind, StepFlags};
use crate::core::frames::Vec4;
use crate::core::model::Xi;

/// Second-order filters (two first-order stages in series) of the command,
/// velocity and feed-forward of one axis, and the two-parameter
/// least-squares state. The velocity's derivative is read off the filter
/// itself (`(v_1 - v_f) / tau`, exact for the continuous cascade) rather
/// than differenced: a first-order stage's derivative passes white velocity
/// noise at 1/tau (0.1 m/s^2 at 0.03 m/s, over `min_excitation`), the
/// cascade's at about a quarter of that.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct AxisRls {
    pub(super) u_1: f64,
    pub(super) v_1: f64,
    pub(super) ff_1: f64,
    pub(super) u_f: f64,
    pub(super) v_f: f64,
    pub(super) ff_f: f64,
    pub(super) p: [[f64; 2]; 2],
    /// The least squares' own estimate `[xi_a, xi_b]` (`rls.gradient_relax_s`
    /// above 0), from the filters' start on.
    pub(super) theta: [f64; 2],
    /// Time since the command acting on this axis was last clipped (s).
    pub(super) since_clipped_s: f64,
    /// Time clipped, less the time unclipped since, floored at 0 (s).
    pub(super) clipped_for_s: f64,
    /// The prediction error's running mean square on the steps the
    /// unexplained-error gate passed, and how long it has been taken (s).
    pub(super) pe_ms: f64,
    pub(super) pe_age_s: f64,
    /// Time since the prediction error last left its running level (s),
    /// and how long the gate has held without a pause (s).
    pub(super) unexplained_since_s: f64,
    pub(super) unexplained_for_s: f64,
    /// The gate holds the gradient term on this axis.
    pub(super) unexplained: bool,
}

impl AxisRls {
    /// Start the covariance over: `p0` on both parameters, uncorrelated.
    pub(super) fn restart_covariance(&mut self, p0: f64) {
        self.p = [[p0, 0.0], [0.0, p0]];
    }

    /// Account one step of the command acting on the axis.
    pub(super) fn track_clipping(&mut self, u_applied: f64, dt: f64) {
        if u_applied.abs() >= CLIPPED {
            self.since_clipped_s = 0.0;
            self.clipped_for_s += dt;
        } else {
            self.since_clipped_s += dt;
            self.clipped_for_s = (self.clipped_for_s - dt).max(0.0);
        }
    }

    /// Within the hold-off after a clipped command, and not persistently clipped.
    pub(super) fn held_off(&self, holdoff_s: f64, escape_s: f64) -> bool {
        self.since_clipped_s < holdoff_s && self.clipped_for_s <= escape_s
    }

    /// Account one step's prediction error `err` for the unexplained-error
    /// gate (`AdaptationConfig::unexplained_factor`): it holds from an error
    /// beyond `factor` times the running rms until `hold_s` after the last
    /// one. The running level is taken only from passed steps, so the
    /// disturbance does not raise the bar it is measured against, except
    /// after a hold of more than `memory_s`: then the new level is the
    /// vehicle's and is learned, so the gate cannot hold for good.
    pub(super) fn track_prediction_error(&mut self, err: f64, dt: f64, factor: f64, hold_s: f64, memory_s: f64) {
        if !(err.is_finite() && dt > 0.0) {
            return;
        }
        let ready = self.pe_age_s >= memory_s;
        if ready && err * err > factor * factor * self.pe_ms {
            self.unexplained_since_s = 0.0;
        } else {
            self.unexplained_since_s += dt;
        }
        self.unexplained = ready && self.unexplained_since_s < hold_s;
        self.unexplained_for_s = if self.unexplained { self.unexplained_for_s + dt } else { 0.0 };
        if !self.unexplained || self.unexplained_for_s > memory_s {
            self.pe_age_s += dt;
            // A plain mean over the first memory, exponential after it.
            let w = (dt / memory_s.min(self.pe_age_s)).min(1.0);
            self.pe_ms += w * (err * err - self.pe_ms);
        }
    }
}

/// The least-squares memory for a forgetting factor per second, s: the
/// time constant of its exponential weighting, within [1, 60] s.
fn memory_s(forgetting_per_s: f64) -> f64 {
    let ln = forgetting_per_s.ln();
    if ln < 0.0 {
        (-1.0 / ln).clamp(1.0, 60.0)
    } else {
        60.0
    }
}

/// The point of `{xi_b >= kd xi_a}` within the box `bounds` (`[min_a,
/// min_b], [max_a, max_b]`) nearest `(xi_a, xi_b)`: unchanged inside it,
/// else moved along the half-plane's normal, then back into the box along
/// its edge. A box wholly outside the half-plane is left to the box.
pub(super) fn guard_inner_loop(xi_a: f64, xi_b: f64, kd: f64, bounds: ([f64; 2], [f64; 2])) -> (f64, f64) {
    let ([min_a, min_b], [max_a, max_b]) = bounds;
    let excess = kd * xi_a - xi_b;
    // NaN compares false: a non-finite xi passes through to the caller's check.
    let inside = excess.is_nan() || excess <= 0.0;
    if inside || kd.is_nan() || kd <= 0.0 || kd * min_a > max_b {
        return (xi_a, xi_b);
    }
    let n2 = kd * kd + 1.0;
    let b = (xi_b + excess / n2).clamp(min_b, max_b);
    let a = (xi_a - kd * excess / n2).clamp(min_a, max_a);
    // On the clamped edge, the largest xi_a the half-plane allows.
    (a.min(b / kd).max(min_a), b.max(kd * min_a))
}

impl Controller {
    /// Within `adaptation.reset_hold_s` of the last estimate jump: its
    /// motion is still the estimator's, not the vehicle's.
    fn estimate_settling(&self) -> bool {
        let hold = self.cfg.adaptation.reset_hold_s;
        self.estimate_shifted_at.is_some_and(|t0| self.t - t0 < hold)
    }

    /// Within one least-squares memory of the last estimate jump.
    pub(super) fn estimate_recently_shifted(&self) -> bool {
        let memory = memory_s(self.cfg.adaptation.rls.forgetting_per_s);
        self.estimate_shifted_at.is_some_and(|t0| self.t - t0 < memory)
    }
}

/// One least-squares step of a two-parameter covariance `p` on the
/// regressor `phi` with forgetting `lambda`: the next covariance and the
/// gain, or `None` when the step is not a valid one (a non-positive or
/// non-finite denominator or diagonal).
fn covariance_step(p: &[[f64; 2]; 2], phi: &[f64; 2], lambda: f64, trace_max: f64) -> Option<([[f64; 2]; 2], [f64; 2])> {
    let pphi = [p[0][0] * phi[0] + p[0][1] * phi[1], p[1][0] * phi[0] + p[1][1] * phi[1]];
    let denom = lambda + phi[0] * pphi[0] + phi[1] * pphi[1];
    if !(denom.is_finite() && denom > 0.0) {
        return None;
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
    if trace > trace_max {
        let s = trace_max / trace;
        np.iter_mut().flatten().for_each(|x| *x *= s);
    }
    (np.iter().flatten().all(|x| x.is_finite()) && np[0][0] > 0.0 && np[1][1] > 0.0).then_some((np, gain))
}

/// |u_i| of a command that was clipped to the normalised range.
const CLIPPED: f64 = 1.0;

/// The estimator's memory: filters, covariances and the command history
/// that aligns commands with the response they caused.
#[derive(Debug, Clone)]
pub(super) struct RlsState {
    pub(super) axes: [AxisRls; 4],
    /// Past commands (model-frame, normalised) and feed-forwards, newest
    /// last; `None` for a step before the law's first command.
    pub(super) history: std::collections::VecDeque<Option<(Vec4, Vec4)>>,
    pub(super) primed: bool,
    /// `forgetting_per_s ^ dt` for the last `dt` (a `powf` per step otherwise).
    pub(super) lambda: (f64, f64),
}

impl RlsState {
    pub(super) fn new(p0: f64) -> RlsState {
        let mut axes = [AxisRls::default(); 4];
        for a in &mut axes {
            a.restart_covariance(p0);
            a.since_clipped_s = f64::INFINITY;
            a.unexplained_since_s = f64::INFINITY;
        }
        RlsState {
            axes,
            history: std::collections::VecDeque::new(),
            primed: false,
            lambda: (f64::NAN, 1.0),
        }
    }
}

impl Controller {
    /// The configured law, with the robust options.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn adapt(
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
        let learn = !(self.t < a.enable_after_s || flags.stale || flags.grounded || self.estimate_settling() || !self.adaptation_on);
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
                // After an estimate jump the model's misfit is the
                // estimator's walk (a GNSS glitch), not a change of the
                // vehicle: there the gradient term is what keeps the
                // tracking (measured on ArduCopter's 3 m glitch: max |e|
                // 0.461 m with the gate holding it, 0.285 m without).
                if a.estimator == EstimatorKind::Composite && self.rls.axes[i].unexplained && !self.estimate_recently_shifted() {
                    continue;
                }
                let sigma = u_k_rate[i] - ff[i] + self.cfg.kd[i] * (u_k[i] - v[i]);
                next[i] += dt * self.gamma_inv[i] * sigma * e[i];
                next[i + 4] += dt * self.gamma_inv[i + 4] * v[i] * e[i];
            }
        }
        if let Some(Some(delta)) = rls_step {
            next += delta;
            if a.least_squares_own_estimate() {
                // What the gradient term added decays; the least squares'
                // estimate stays.
                let k = (dt / a.rls.gradient_relax_s).min(1.0);
                for i in 0..4 {
                    let theta = self.rls.axes[i].theta;
                    next[i] -= k * (self.xi_hat[i] - theta[0]);
                    next[i + 4] -= k * (self.xi_hat[i + 4] - theta[1]);
                }
            }
        }
        if a.leakage > 0.0 {
            next -= (self.xi_hat - self.xi_prior) * (a.leakage * dt);
        }
        if a.projection {
            for j in 0..8 {
                next[j] = next[j].clamp(a.xi_min[j], a.xi_max[j]);
            }
            if a.guard_inner_loop {
                for i in 0..4 {
                    let bounds = ([a.xi_min[i], a.xi_min[i + 4]], [a.xi_max[i], a.xi_max[i + 4]]);
                    (next[i], next[i + 4]) = guard_inner_loop(next[i], next[i + 4], self.cfg.kd[i], bounds);
                }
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
    pub(super) fn rls_update(&mut self, dt: f64, v_meas: &Vec4, learn: bool) -> Option<Xi> {
        let c = self.cfg.adaptation.rls;
        let a = self.cfg.adaptation;
        let (holdoff, escape) = if a.freeze_on_saturation {
            (a.clip_holdoff_s, a.clip_escape_s)
        } else {
            (0.0, 0.0)
        };
        // The command that acts now was sent `command_delay_s` ago; the
        // filters start once the first of this law's own commands acts.
        self.rls.history.push_back(self.last_command);
        let lag = (c.command_delay_s / dt).round().clamp(0.0, 1000.0) as usize + 1;
        while self.rls.history.len() > lag {
            self.rls.history.pop_front();
        }
        let (u_applied, ff_applied) = (*self.rls.history.front()?)?;
        let k = dt / (c.filter_tau_s + dt);
        if !self.rls.primed {
            // The filters start at rest on the velocity now and on the
            // command the current model says holds it (`xi_b v`), not the
            // command that acts: the vehicle is rarely at rest on the
            // command when a law takes over (the transfer's deceleration,
            // the estimate's own drift), and a filter primed at rest on
            // both reads the difference as the steady state, a gain far
            // from the vehicle's. Thirty PX4 SIH flight logs, least squares
            // replayed on them alone: primed on the command (zero, before
            // the law's first), 14 put xi7 within 0.1 of its floor in the
            // first 4 s (a vertical gain of 2 against the firmware's 0.95);
            // primed on the model, none did (lowest 0.58).
            for i in 0..4 {
                let ax = &mut self.rls.axes[i];
                let held = self.xi_hat[i + 4] * v_meas[i];
                (ax.u_1, ax.u_f) = (held, held);
                ax.theta = [self.xi_hat[i], self.xi_hat[i + 4]];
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
        let gate = (a.unexplained_factor > 0.0 && a.estimator == EstimatorKind::Composite)
            .then(|| (a.unexplained_factor, a.unexplained_hold_s, memory_s(c.forgetting_per_s)));
        let relearn = a.relearn_on_unexplained && !self.estimate_recently_shifted();
        let own_estimate = a.least_squares_own_estimate();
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
            let phi = [a_f - ax.ff_f, ax.v_f];
            let theta = if own_estimate {
                ax.theta
            } else {
                [self.xi_hat[i], self.xi_hat[i + 4]]
            };
            let err = ax.u_f - (theta[0] * phi[0] + theta[1] * phi[1]);
            if let (Some((factor, hold_s, memory)), true) = (gate, learn) {
                let held = ax.unexplained;
                ax.track_prediction_error(err, dt, factor, hold_s, memory);
                if relearn && ax.unexplained && !held {
                    ax.restart_covariance(c.p0.min(0.5 * c.trace_max));
                }
            }
            // The filters run on every step (settled when learning starts);
            // the covariance and the estimate move only on steps the law uses.
            if !learn || (holdoff > 0.0 && ax.held_off(holdoff, escape)) {
                continue;
            }
            if phi[0].hypot(phi[1]) < c.min_excitation[i] {
                continue;
            }
            let Some((np, gain)) = covariance_step(&ax.p, &phi, lambda, c.trace_max) else {
                continue;
            };
            ax.p = np;
            if own_estimate {
                let next = [
                    (theta[0] + gain[0] * err).clamp(a.xi_min[i], a.xi_max[i]),
                    (theta[1] + gain[1] * err).clamp(a.xi_min[i + 4], a.xi_max[i + 4]),
                ];
                if next.iter().all(|x| x.is_finite()) {
                    delta[i] = next[0] - theta[0];
                    delta[i + 4] = next[1] - theta[1];
                    ax.theta = next;
                }
            } else {
                delta[i] = gain[0] * err;
                delta[i + 4] = gain[1] * err;
            }
        }
        Some(delta)
    }
}

#[cfg(test)]
mod guard_tests {
    use super::guard_inner_loop;

    const BOX: ([f64; 2], [f64; 2]) = ([0.03, 0.1], [0.6, 0.4]);

    #[test]
    fn a_model_inside_the_half_plane_is_left_alone() {
        assert_eq!(guard_inner_loop(0.1, 0.2, 1.2, BOX), (0.1, 0.2));
        assert_eq!(guard_inner_loop(0.5, 0.6, 1.2, BOX), (0.5, 0.6), "the box is the box's business");
    }

    #[test]
    fn a_slow_high_gain_model_is_moved_onto_the_boundary_nearest_it() {
        // What PX4 SIH with twice the inertia taught: xi1 0.35, xi5 0.10.
        let (a, b) = guard_inner_loop(0.35, 0.10, 1.2, BOX);
        assert!((b - 1.2 * a).abs() < 1e-12, "on the boundary: {a} {b}");
        // The nearest point of the line is along its normal (1.2, -1).
        let (da, db) = (a - 0.35, b - 0.10);
        assert!((da * 1.0 + db * 1.2).abs() < 1e-12, "moved along the normal: {da} {db}");
        assert!(a >= BOX.0[0] && a <= BOX.1[0] && b >= BOX.0[1] && b <= BOX.1[1]);
    }

    #[test]
    fn the_result_stays_in_the_box_and_in_the_half_plane_everywhere() {
        for ia in 0..=40 {
            for ib in 0..=40 {
                let (xa, xb) = (0.03 + 0.57 * ia as f64 / 40.0, 0.1 + 0.3 * ib as f64 / 40.0);
                let (a, b) = guard_inner_loop(xa, xb, 1.2, BOX);
                assert!(a >= BOX.0[0] - 1e-12 && a <= BOX.1[0] + 1e-12, "{xa} {xb} -> {a}");
                assert!(b >= BOX.0[1] - 1e-12 && b <= BOX.1[1] + 1e-12, "{xa} {xb} -> {b}");
                assert!(b >= 1.2 * a - 1e-12, "{xa} {xb} -> {a} {b}");
            }
        }
    }

    #[test]
    fn nan_and_an_infeasible_box_pass_through_unharmed() {
        let (a, b) = guard_inner_loop(f64::NAN, 0.2, 1.2, BOX);
        assert!(a.is_nan() && b == 0.2, "the caller refuses a non-finite xi");
        // kd * min_a > max_b: no point of the box satisfies the guard.
        assert_eq!(guard_inner_loop(0.5, 0.2, 100.0, BOX), (0.5, 0.2));
    }
}
