//! The drift observer: how fast the vehicle's position estimate moves away
//! from the integral of its velocity estimate.
//!
//! An autopilot regulates its own velocity estimate, but the tracking error
//! is measured on its position estimate. When the two disagree (on PX4 SIH
//! the velocity estimate was measured 0.2 m/s rms off the truth, up to
//! 0.7 m/s for seconds at a time, while the position stays near it), the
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
/// MAX_W_DT (the bridge's dt is at most four control periods).
const MAX_SUBSTEPS: f64 = 40.0;

/// Observer state, world frame (x, y, z, yaw).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct DriftObserver {
    /// The predicted pose; `None` until the first fresh state, and after a gap.
    p_hat: Option<Vec4>,
    /// The pose of the last update (where a split step's measurement starts).
    last_pose: Vec4,
    /// The estimated drift, m/s (rad/s for yaw), within its bound.
    drift: Vec4,
    /// `d/dt drift` at the last update (zero while held or at the bound).
    rate: Vec4,
}

impl DriftObserver {
    pub(super) fn drift(&self) -> Vec4 {
        self.drift
    }

    pub(super) fn rate(&self) -> Vec4 {
        self.rate
    }

    /// Forget the predicted pose (a gap in the state stream, or a held
    /// step): the next update starts from the measured pose, keeping the drift.
    pub(super) fn restart(&mut self) {
        self.p_hat = None;
        self.rate = Vec4::zeros();
    }

    /// One step of `dt` with the measured world pose and world velocity.
    /// Axes with `omega <= 0` stay at zero; `|drift| <= limit`.
    pub(super) fn update(&mut self, dt: f64, pose: &Vec4, vel_world: &Vec4, omega: &[f64; 4], limit: &[f64; 4]) {
        let usable = dt.is_finite() && dt > 0.0 && pose.iter().chain(vel_world.iter()).all(|x| x.is_finite());
        if !usable {
            self.restart();
            return;
        }
        let Some(mut p_hat) = self.p_hat else {
            self.p_hat = Some(*pose);
            self.last_pose = *pose;
            self.rate = Vec4::zeros();
            return;
        };
        for i in 0..4 {
            let w = omega[i];
            if w.is_nan() || w <= 0.0 {
                self.drift[i] = 0.0;
                self.rate[i] = 0.0;
                p_hat[i] = pose[i];
                continue;
            }
            // The semi-implicit step below is stable only for w h < 2 (sqrt 2
            // - 1) = 0.83; a long dt (a gap, spanned by the next sample) is
            // split so that w h <= 0.25, the measurement moving linearly from
            // the last pose to this one (held, it would bias the drift 10 %
            // at w dt = 1).
            let n = (w * dt / MAX_W_DT).ceil().clamp(1.0, MAX_SUBSTEPS);
            let h = dt / n;
            let mut moved = pose[i] - self.last_pose[i];
            if i == 3 {
                moved = wrap_pi(moved);
            }
            for j in 1..=n as usize {
                let measured = pose[i] - moved * (1.0 - j as f64 / n);
                let mut innovation = measured - p_hat[i];
                if i == 3 {
                    innovation = wrap_pi(innovation);
                }
                // Semi-implicit: the drift first, then the pose with it.
                let rate = w * w * innovation;
                let next = (self.drift[i] + rate * h).clamp(-limit[i], limit[i]);
                self.rate[i] = if next.abs() < limit[i] { rate } else { 0.0 };
                self.drift[i] = next;
                p_hat[i] += (vel_world[i] + next + 2.0 * w * innovation) * h;
                if i == 3 {
                    p_hat[i] = wrap_pi(p_hat[i]);
                }
            }
        }
        self.p_hat = Some(p_hat);
        self.last_pose = *pose;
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
        let mut p = Vec4::new(1.0, -2.0, 3.0, 0.5);
        let n = (seconds / dt).round() as usize;
        for k in 0..n {
            let t = k as f64 * dt;
            let v = Vec4::new(1.5 * t.cos(), -0.8 * (2.0 * t).sin(), 0.2, 0.0);
            o.update(dt, &p, &v, &W, &limit);
            p += (v + bias) * dt;
        }
        o
    }

    #[test]
    fn it_finds_a_constant_drift_while_the_vehicle_moves() {
        let bias = Vec4::new(0.3, -0.2, 0.1, 0.0);
        let o = run(bias, 10.0, LIMIT);
        assert!((o.drift() - bias).norm() < 0.02, "{:?}", o.drift());
        // Settled: it no longer moves.
        assert!(o.rate().norm() < 0.05, "{:?}", o.rate());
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
        assert_eq!(o.rate()[0], 0.0);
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
}
