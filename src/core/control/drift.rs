//! The drift observer: how fast the vehicle's position estimate moves away
//! from the integral of its velocity estimate.
//!
//! An autopilot regulates its own velocity estimate, but the tracking error
//! is measured on its position estimate. When the two disagree (PX4 SIH's
//! velocity estimate runs off the truth for seconds at a time while its
//! position stays near it; by how much: docs/firmware.md), the
//! position drifts from what the commanded velocity should give, and the
//! kinematic law only sees that once a position error has built up.
//!
//! This observer estimates that drift `d = d/dt p - v` per axis with a
//! second-order Luenberger observer on `(p_hat, d)`, driven by the measured
//! velocity and corrected by the measured position:
//!
//! ```text
//! p_hat' = v + d + 2 w (p - p_hat)
//! d'     =       w^2 (p - p_hat)
//! ```
//!
//! (both poles at `-w`). It differentiates nothing, so the position's noise
//! reaches `d` only through the low-pass of bandwidth `w`. The controller
//! asks the autopilot for `u_k - d`, so the motion the position shows is the
//! `u_k` the kinematic law wants. Pure: no clock, no I/O.

use crate::core::frames::{wrap_pi, Vec4};

/// Largest `w h` of one observer step: its poles are then 0.59 and 0.85
/// against the continuous double pole's exp(-0.25) = 0.78.
const MAX_W_DT: f64 = 0.25;
/// Sub-steps of one update at most: up to w dt = 10 each stays within
/// MAX_W_DT.
const MAX_SUBSTEPS: f64 = 40.0;
/// The longest interval between two samples the observer spans (s): over a
/// longer gap the velocity between them is unknown, so the pose it moved
/// says nothing about the drift, and the observer starts afresh.
pub(super) const MAX_SPAN_S: f64 = 1.0;
/// The low-pass of the drift's rate (s): the observer's own rate, `w^2`
/// times its innovation, passes the position's noise and the samples'
/// timing jitter at a flat gain of `w^2` (25 s^-2 at w = 5); the drift
/// itself is slow (PX4 SIH's spectrum: docs/firmware.md).
const RATE_TAU_S: f64 = 1.0;

/// Observer state, world frame (x, y, z, yaw).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct DriftObserver {
    /// The estimated pose at the last sample; `None` until the first fresh
    /// state, and after a gap.
    p_hat: Option<Vec4>,
    /// The pose and velocity of the last sample: the measurement of a split
    /// step moves from the one to the new pose, and the prediction over the
    /// interval uses the mean of the two velocities.
    last_pose: Vec4,
    last_vel: Vec4,
    /// The estimated drift, m/s (rad/s for yaw), within its bound.
    drift: Vec4,
    /// `d/dt drift`, low-passed over [`RATE_TAU_S`] (zero at the bound).
    rate: Vec4,
}

impl DriftObserver {
    pub(super) fn drift(&self) -> Vec4 {
        self.drift
    }

    pub(super) fn rate(&self) -> Vec4 {
        self.rate
    }

    /// Forget the estimated pose (a gap in the state stream, or a held
    /// step): the next update starts from the measured pose, keeping the drift.
    pub(super) fn restart(&mut self) {
        self.p_hat = None;
        self.rate = Vec4::zeros();
    }

    /// The autopilot moved its estimate by `delta` (an estimator reset, a
    /// GNSS jump): the observer's pose moves with it, so the step is not
    /// read as drift.
    pub(super) fn shift(&mut self, delta: &Vec4) {
        if let Some(p) = self.p_hat.as_mut() {
            *p += delta;
            p[3] = wrap_pi(p[3]);
        }
        self.last_pose += delta;
        self.last_pose[3] = wrap_pi(self.last_pose[3]);
    }

    /// One interval of `dt` (s, the time between the last sample and this
    /// one on the vehicle's clock) ending at the measured world pose and
    /// world velocity. Axes with `omega <= 0` stay at zero; `|drift| <= limit`.
    /// An interval over [`MAX_SPAN_S`] (infinite: the last sample is not
    /// known) restarts the observer from this sample.
    pub(super) fn update(&mut self, dt: f64, pose: &Vec4, vel_world: &Vec4, omega: &[f64; 4], limit: &[f64; 4]) {
        let usable = dt > 0.0 && pose.iter().chain(vel_world.iter()).all(|x| x.is_finite());
        if !usable {
            self.restart();
            return;
        }
        let p_hat = match self.p_hat {
            Some(p) if dt <= MAX_SPAN_S => p,
            _ => {
                self.p_hat = Some(*pose);
                self.last_pose = *pose;
                self.last_vel = *vel_world;
                return;
            }
        };
        let mut p_hat = p_hat;
        for i in 0..4 {
            let w = omega[i];
            if w.is_nan() || w <= 0.0 {
                self.drift[i] = 0.0;
                self.rate[i] = 0.0;
                p_hat[i] = pose[i];
                continue;
            }
            // The step below is stable only for w h < 2 (sqrt 2 - 1) = 0.83;
            // a long dt is split so that w h <= 0.25, the measurement moving
            // linearly from the last pose to this one (held, it would bias
            // the drift 10 % at w dt = 1).
            let n = (w * dt / MAX_W_DT).ceil().clamp(1.0, MAX_SUBSTEPS);
            let h = dt / n;
            let mut moved = pose[i] - self.last_pose[i];
            if i == 3 {
                moved = wrap_pi(moved);
            }
            // Over this interval (not the last one: the samples' spacing
            // jitters) the velocity is taken as the mean of its two ends.
            let v = 0.5 * (self.last_vel[i] + vel_world[i]);
            for j in 1..=n as usize {
                let measured = pose[i] - moved * (1.0 - j as f64 / n);
                // Predict to the sample, then correct by the innovation there.
                let predicted = p_hat[i] + (v + self.drift[i]) * h;
                let mut innovation = measured - predicted;
                if i == 3 {
                    innovation = wrap_pi(innovation);
                }
                let next = (self.drift[i] + w * w * innovation * h).clamp(-limit[i], limit[i]);
                let raw = if next.abs() < limit[i] { w * w * innovation } else { 0.0 };
                self.rate[i] += (raw - self.rate[i]) * (h / RATE_TAU_S).min(1.0);
                self.drift[i] = next;
                p_hat[i] = predicted + 2.0 * w * innovation * h;
                if i == 3 {
                    p_hat[i] = wrap_pi(p_hat[i]);
                }
            }
        }
        self.p_hat = Some(p_hat);
        self.last_pose = *pose;
        self.last_vel = *vel_world;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: [f64; 4] = [2.0, 2.0, 2.0, 0.0];
    const LIMIT: [f64; 4] = [1.0; 4];

    /// A position that moves at `v + bias` while the velocity says `v`.
    fn run(bias: Vec4, seconds: f64, limit: [f64; 4]) -> DriftObserver {
        let mut o = DriftObserver::default();
        let dt = 1.0 / 30.0;
        let n = (seconds / dt).round() as usize;
        for k in 0..n {
            let t = k as f64 * dt;
            // The velocity and its exact integral.
            let v = Vec4::new(1.5 * t.cos(), -0.8 * (2.0 * t).sin(), 0.2, 0.0);
            let p = Vec4::new(1.0 + 1.5 * t.sin(), -2.4 + 0.4 * (2.0 * t).cos(), 3.0 + 0.2 * t, 0.5) + bias * t;
            o.update(dt, &p, &v, &W, &limit);
        }
        o
    }

    #[test]
    fn it_finds_a_constant_drift_while_the_vehicle_moves() {
        let bias = Vec4::new(0.3, -0.2, 0.1, 0.0);
        let o = run(bias, 10.0, LIMIT);
        assert!((o.drift() - bias).norm() < 0.02, "{:?}", o.drift());
    }

    #[test]
    fn consistent_estimates_give_no_drift() {
        let o = run(Vec4::zeros(), 10.0, LIMIT);
        assert!(o.drift().norm() < 1e-3, "{:?}", o.drift());
    }

    #[test]
    fn it_settles_in_about_its_time_constant() {
        // Two poles at -2 rad/s: 90 % of a step within 2 s, not within 0.5 s.
        let bias = Vec4::new(0.5, 0.0, 0.0, 0.0);
        let early = run(bias, 0.5, LIMIT).drift()[0];
        let settled = run(bias, 2.0, LIMIT).drift()[0];
        assert!(early < 0.45 * 0.5, "{early}");
        assert!(settled > 0.9 * 0.45, "{settled}");
    }

    #[test]
    fn the_drift_stays_within_its_bound_and_off_axes_stay_zero() {
        let o = run(Vec4::new(2.0, 0.0, 0.0, 0.3), 10.0, [0.4; 4]);
        assert!((o.drift()[0] - 0.4).abs() < 1e-12, "{:?}", o.drift());
        // Yaw has omega 0: nothing estimated.
        assert_eq!(o.drift()[3], 0.0);
    }

    #[test]
    fn long_steps_are_split_and_stay_stable() {
        // w dt = 1.0 (w 5 rad/s, 0.2 s samples): one semi-implicit step there
        // has a pole at -1.6; split, it converges to the drift as at 30 Hz.
        let mut o = DriftObserver::default();
        let w = [5.0; 4];
        let bias = 0.3;
        let mut p = Vec4::zeros();
        for _ in 0..100 {
            o.update(0.2, &p, &Vec4::zeros(), &w, &LIMIT);
            p[0] += bias * 0.2;
        }
        assert!((o.drift()[0] - bias).abs() < 0.01, "{:?}", o.drift());
    }

    #[test]
    fn a_non_finite_state_restarts_without_corrupting_the_drift() {
        let mut o = run(Vec4::new(0.3, 0.0, 0.0, 0.0), 10.0, LIMIT);
        let before = o.drift();
        o.update(0.033, &Vec4::new(f64::NAN, 0.0, 0.0, 0.0), &Vec4::zeros(), &W, &LIMIT);
        assert_eq!(o.drift(), before);
        // The first step after the gap only primes the predicted pose.
        o.update(0.033, &Vec4::new(50.0, 0.0, 0.0, 0.0), &Vec4::zeros(), &W, &LIMIT);
        assert_eq!(o.drift(), before);
        assert!(o.drift().iter().all(|x| x.is_finite()));
    }

    /// A vehicle at 2 m/s whose samples come 20 ms and 46 ms apart in turn
    /// (a 30 Hz stream with jitter), the position consistent with the
    /// velocity: the largest |drift| over 10 s after the first 2.
    fn drift_under_jitter(w: f64) -> f64 {
        let mut o = DriftObserver::default();
        let mut p = Vec4::zeros();
        let mut worst: f64 = 0.0;
        let v = Vec4::new(2.0, 0.0, 0.0, 0.0);
        for k in 0..360 {
            let dt = if k % 2 == 0 { 0.020 } else { 0.046 };
            p += v * dt;
            o.update(dt, &p, &v, &[w, w, w, 0.0], &LIMIT);
            if k > 60 {
                worst = worst.max(o.drift().norm());
            }
        }
        worst
    }

    #[test]
    fn the_forecast_spans_this_interval_so_jitter_is_not_drift() {
        // Predicting each sample over the interval that ends there, the
        // jitter cancels exactly; predicting it over the interval before
        // (the observer's first form) reads 2 m/s x 26 ms, 5 cm, as an
        // innovation at every step.
        let worst = drift_under_jitter(5.0);
        assert!(worst < 1e-6, "{worst}");
    }

    /// A vehicle flying 1 m/s east whose estimate jumps 3 m after 1 s:
    /// the largest |drift| over 3 s, the jump told to the observer or not.
    fn drift_through_a_jump(told: bool) -> f64 {
        let mut o = DriftObserver::default();
        let dt = 1.0 / 30.0;
        let v = Vec4::new(1.0, 0.0, 0.0, 0.0);
        let mut offset = Vec4::zeros();
        let mut worst: f64 = 0.0;
        for k in 0..90 {
            if k == 30 {
                let delta = Vec4::new(3.0, 0.0, 0.0, 0.0);
                offset += delta;
                if told {
                    o.shift(&delta);
                }
            }
            let p = v * (k as f64 * dt) + offset;
            o.update(dt, &p, &v, &W, &LIMIT);
            worst = worst.max(o.drift().norm());
        }
        worst
    }

    #[test]
    fn an_estimate_shifted_by_a_reset_is_not_drift() {
        let told = drift_through_a_jump(true);
        assert!(told < 1e-9, "{told}");
        // Untold, the same step is read as drift up to its bound.
        let untold = drift_through_a_jump(false);
        assert!(untold > 0.9, "{untold}");
    }

    #[test]
    fn an_interval_over_the_span_limit_restarts_instead_of_integrating() {
        let mut o = run(Vec4::new(0.2, 0.0, 0.0, 0.0), 10.0, LIMIT);
        let before = o.drift();
        // 3 s without a sample, the vehicle moved 6 m while its last
        // velocity said 0: nothing to learn from; the drift is kept.
        o.update(3.0, &Vec4::new(100.0, 0.0, 3.0, 0.5), &Vec4::zeros(), &W, &LIMIT);
        assert_eq!(o.drift(), before);
    }
}
