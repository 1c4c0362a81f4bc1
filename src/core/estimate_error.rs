//! The autopilot's state estimate as a wrong but slow copy of the truth.
//!
//! A real autopilot flies on its estimator's output, and on PX4 SIH that
//! output is off the truth by tenths of metres and tenths of metres per
//! second, slowly (docs/estimate-model.md has the measurement). Two things
//! follow that a plant reporting its own truth cannot show: the autopilot's
//! velocity loop regulates the *estimated* velocity, so the vehicle really
//! flies `setpoint - velocity error`; and the position estimate does not
//! follow the integral of the velocity estimate exactly, because the
//! estimator pulls it back towards its position fixes, so the companion sees
//! a position that moves unlike the velocity it is told (what the drift
//! observer of `core::control` exists for).
//!
//! Per world axis (x, y, z; yaw has none):
//!
//! ```text
//! b  = mean + g,   g  smooth Gauss-Markov (vel_std, vel_tau)
//! q' = follow * b - leak * q          (the part of the velocity error the position keeps)
//! w                smooth Gauss-Markov (pos_std, pos_tau), bounded
//! velocity estimate = v + b,   position estimate = p + q + w
//! ```
//!
//! With `follow = 1, leak = 0` the position estimate is the integral of the
//! velocity estimate; `follow < 1` or `leak > 0` is the disagreement the
//! drift observer measures.
//!
//! "Smooth": a first-order Gauss-Markov process passed through a first-order
//! low-pass of the same time constant (autocorrelation `(1 + u) exp(-u)`,
//! `u = |lag| / tau_inner`), not the first-order process alone. Both have the
//! configured rms and 1/e correlation time, but a first-order path is
//! rough: its change over 0.1 s grows as the square root of the interval.
//! PX4's estimate error is smooth, as an estimator's output is: on PX4 SIH
//! its position error changed by 0.009-0.012 m rms over 0.1 s, against
//! 0.025-0.055 m for a first-order process of the measured rms and
//! correlation time (docs/estimate-model.md), and the companion's position
//! loop chases that roughness. The inner process steps in its exact
//! discrete form (`a = exp(-dt / tau)`, innovation `std * sqrt(1 - a^2)`),
//! the low-pass on the step's mean input. Pure: time advances only through
//! [`EstimateError::advance`], the generator is seeded ChaCha of its own
//! (the plant's measurement noise keeps its stream).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// `[plant.estimate_error]` of a profile: every entry per world axis
/// `[x, y, z]` (ENU), every default zero (no error on that part).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimateErrorConfig {
    /// Stationary rms of the velocity error's random part (m/s).
    pub vel_std_mps: [f64; 3],
    /// Its correlation time (s).
    pub vel_tau_s: [f64; 3],
    /// A constant velocity error (m/s).
    pub vel_mean_mps: [f64; 3],
    /// How much of the velocity error the position estimate integrates (1 = all).
    pub pos_follow: [f64; 3],
    /// How fast the estimator pulls that integral back (1/s; 0 = never).
    pub pos_leak_per_s: [f64; 3],
    /// Stationary rms of a position error of its own, bounded (m).
    pub pos_std_m: [f64; 3],
    /// Its correlation time (s).
    pub pos_tau_s: [f64; 3],
    /// Seed of the error's own generator.
    pub seed: u64,
}

impl Default for EstimateErrorConfig {
    fn default() -> Self {
        EstimateErrorConfig {
            vel_std_mps: [0.0; 3],
            vel_tau_s: [1.0; 3],
            vel_mean_mps: [0.0; 3],
            pos_follow: [0.0; 3],
            pos_leak_per_s: [0.0; 3],
            pos_std_m: [0.0; 3],
            pos_tau_s: [1.0; 3],
            seed: 0,
        }
    }
}

/// Longest correlation time accepted (s): beyond it the process is a
/// constant over any flight, which `vel_mean_mps` says directly.
pub const MAX_TAU_S: f64 = 3600.0;

impl EstimateErrorConfig {
    /// The first entry out of range: `(key, value, reason)`.
    pub fn check(&self) -> Result<(), (&'static str, f64, &'static str)> {
        let groups: [(&'static str, &[f64; 3], f64, f64, &'static str); 7] = [
            ("vel_std_mps", &self.vel_std_mps, 0.0, 10.0, "must be in [0, 10] m/s"),
            ("vel_tau_s", &self.vel_tau_s, 1e-3, MAX_TAU_S, "must be in [0.001, 3600] s"),
            ("vel_mean_mps", &self.vel_mean_mps, -10.0, 10.0, "must be in [-10, 10] m/s"),
            ("pos_follow", &self.pos_follow, 0.0, 2.0, "must be in [0, 2]"),
            ("pos_leak_per_s", &self.pos_leak_per_s, 0.0, 100.0, "must be in [0, 100] 1/s"),
            ("pos_std_m", &self.pos_std_m, 0.0, 100.0, "must be in [0, 100] m"),
            ("pos_tau_s", &self.pos_tau_s, 1e-3, MAX_TAU_S, "must be in [0.001, 3600] s"),
        ];
        for (key, values, lo, hi, reason) in groups {
            if let Some(v) = values.iter().find(|v| !(v.is_finite() && (lo..=hi).contains(*v))) {
                return Err((key, *v, reason));
            }
        }
        Ok(())
    }
}

/// `u` where `(1 + u) exp(-u) = 1/e`: the 1/e lag of the smooth process in
/// units of its inner time constant.
const SMOOTH_TAU_RATIO: f64 = 2.146_193_220_620_582_6;

/// A smooth Gauss-Markov process: `inner`, first-order with time constant
/// `tau / SMOOTH_TAU_RATIO` and rms `std sqrt 2`, low-passed into `value`
/// with the same time constant, so that `value` has rms `std` and 1/e
/// correlation time `tau`.
#[derive(Debug, Clone, Copy, Default)]
struct Smooth {
    inner: f64,
    value: f64,
}

impl Smooth {
    /// A draw from the stationary distribution: `Var value = std^2`,
    /// `Var inner = 2 std^2`, `Cov = std^2`.
    fn stationary(std: f64, n1: f64, n2: f64) -> Smooth {
        let value = std * n1;
        Smooth {
            inner: value + std * n2,
            value,
        }
    }

    fn step(&mut self, std: f64, tau: f64, dt: f64, n: f64) {
        let a = (-dt * SMOOTH_TAU_RATIO / tau).exp();
        let before = self.inner;
        self.inner = a * before + std * std::f64::consts::SQRT_2 * (1.0 - a * a).sqrt() * n;
        self.value = a * self.value + (1.0 - a) * 0.5 * (before + self.inner);
    }
}

/// The error process's state.
#[derive(Debug, Clone)]
pub struct EstimateError {
    cfg: EstimateErrorConfig,
    rng: ChaCha8Rng,
    /// Random part of the velocity error.
    vel_random: [Smooth; 3],
    /// The kept integral of the velocity error.
    pos_integral: [f64; 3],
    /// The bounded position error.
    pos_random: [Smooth; 3],
}

impl EstimateError {
    /// Starts in its stationary distribution (a flight starts long after
    /// the estimator did), the integral at zero.
    pub fn new(cfg: EstimateErrorConfig) -> EstimateError {
        let mut e = EstimateError {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            vel_random: [Smooth::default(); 3],
            pos_integral: [0.0; 3],
            pos_random: [Smooth::default(); 3],
        };
        for i in 0..3 {
            let (n1, n2) = (e.gaussian(), e.gaussian());
            e.vel_random[i] = Smooth::stationary(cfg.vel_std_mps[i], n1, n2);
            let (n1, n2) = (e.gaussian(), e.gaussian());
            e.pos_random[i] = Smooth::stationary(cfg.pos_std_m[i], n1, n2);
        }
        e
    }

    pub fn config(&self) -> &EstimateErrorConfig {
        &self.cfg
    }

    fn gaussian(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    /// Advance by `dt` seconds; a non-positive or non-finite `dt` is ignored.
    pub fn advance(&mut self, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let c = self.cfg;
        for i in 0..3 {
            let b0 = self.velocity()[i];
            let (nv, np) = (self.gaussian(), self.gaussian());
            self.vel_random[i].step(c.vel_std_mps[i], c.vel_tau_s[i], dt, nv);
            self.pos_random[i].step(c.pos_std_m[i], c.pos_tau_s[i], dt, np);
            // The velocity error's mean over the step drives the integral
            // (trapezoid), decaying at the leak: exact for a linear b.
            let b = 0.5 * (b0 + self.velocity()[i]);
            let leak = c.pos_leak_per_s[i];
            let decay = (-leak * dt).exp();
            let gain = if leak * dt > 1e-9 { (1.0 - decay) / leak } else { dt };
            self.pos_integral[i] = decay * self.pos_integral[i] + c.pos_follow[i] * b * gain;
        }
    }

    /// The velocity estimate minus the truth, world frame (m/s).
    pub fn velocity(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.cfg.vel_mean_mps[i] + self.vel_random[i].value)
    }

    /// The position estimate minus the truth, world frame (m).
    pub fn position(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.pos_integral[i] + self.pos_random[i].value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// rms and 1/e correlation time of a long series sampled every `dt`.
    fn rms_and_tau(xs: &[f64], dt: f64) -> (f64, f64) {
        let n = xs.len() as f64;
        let var = xs.iter().map(|x| x * x).sum::<f64>() / n;
        let mut lag = 1;
        loop {
            let c = xs.iter().zip(&xs[lag..]).map(|(a, b)| a * b).sum::<f64>() / (n - lag as f64);
            if c < var * (-1.0f64).exp() || lag > xs.len() / 4 {
                return (var.sqrt(), lag as f64 * dt);
            }
            lag += 1;
        }
    }

    fn sample(cfg: EstimateErrorConfig, dt: f64, steps: usize) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
        let mut e = EstimateError::new(cfg);
        let mut v = Vec::with_capacity(steps);
        let mut p = Vec::with_capacity(steps);
        for _ in 0..steps {
            e.advance(dt);
            v.push(e.velocity());
            p.push(e.position());
        }
        (v, p)
    }

    #[test]
    fn velocity_error_has_its_configured_rms_and_correlation_time() {
        let cfg = EstimateErrorConfig {
            vel_std_mps: [0.2, 0.3, 0.1],
            vel_tau_s: [2.0, 4.0, 1.0],
            seed: 11,
            ..EstimateErrorConfig::default()
        };
        // 20 000 s at 30 Hz: 5 000 correlation times of the slowest axis.
        let dt = 1.0 / 30.0;
        let (v, p) = sample(cfg, dt, 600_000);
        for i in 0..3 {
            let xs: Vec<f64> = v.iter().map(|s| s[i]).collect();
            let (rms, tau) = rms_and_tau(&xs, dt);
            assert!((rms - cfg.vel_std_mps[i]).abs() < 0.05 * cfg.vel_std_mps[i], "axis {i}: rms {rms}");
            assert!((tau - cfg.vel_tau_s[i]).abs() < 0.1 * cfg.vel_tau_s[i], "axis {i}: tau {tau}");
        }
        // No position part configured: the position estimate is the truth.
        assert!(p.iter().all(|s| *s == [0.0; 3]));
    }

    #[test]
    fn the_error_is_smooth_as_an_estimator_output_is() {
        // rms change over h of the smooth process: sigma * sqrt(2 (1 - (1 + u) e^-u)),
        // u = h * SMOOTH_TAU_RATIO / tau (about sigma * u for a short h),
        // where a first-order process moves by sigma * sqrt(2 h / tau).
        let cfg = EstimateErrorConfig {
            pos_std_m: [0.15, 0.0, 0.0],
            pos_tau_s: [3.0, 1.0, 1.0],
            seed: 13,
            ..EstimateErrorConfig::default()
        };
        let dt = 0.02;
        let (_, p) = sample(cfg, dt, 500_000);
        let lag = 5;
        let n = (p.len() - lag) as f64;
        let change = (p.iter().zip(&p[lag..]).map(|(a, b)| (b[0] - a[0]).powi(2)).sum::<f64>() / n).sqrt();
        let u = lag as f64 * dt * SMOOTH_TAU_RATIO / 3.0;
        let expected = 0.15 * (2.0 * (1.0 - (1.0 + u) * (-u).exp())).sqrt();
        assert!((change - expected).abs() < 0.1 * expected, "{change} vs {expected}");
        assert!(change < 0.35 * 0.15 * (2.0 * 0.1 / 3.0f64).sqrt(), "{change}");
    }

    #[test]
    fn bounded_position_error_has_its_configured_rms_and_correlation_time() {
        let cfg = EstimateErrorConfig {
            pos_std_m: [0.15, 0.0, 0.3],
            pos_tau_s: [3.0, 1.0, 6.0],
            seed: 12,
            ..EstimateErrorConfig::default()
        };
        let dt = 0.05;
        let (_, p) = sample(cfg, dt, 600_000);
        for i in [0, 2] {
            let xs: Vec<f64> = p.iter().map(|s| s[i]).collect();
            let (rms, tau) = rms_and_tau(&xs, dt);
            assert!((rms - cfg.pos_std_m[i]).abs() < 0.05 * cfg.pos_std_m[i], "axis {i}: rms {rms}");
            assert!((tau - cfg.pos_tau_s[i]).abs() < 0.1 * cfg.pos_tau_s[i], "axis {i}: tau {tau}");
        }
    }

    #[test]
    fn the_position_keeps_the_leaky_integral_of_the_velocity_error() {
        // A constant velocity error: the kept integral settles at
        // follow * mean / leak, and without a leak it grows as follow * mean * t.
        let cfg = EstimateErrorConfig {
            vel_mean_mps: [0.1, -0.2, 0.0],
            pos_follow: [0.5, 1.0, 1.0],
            pos_leak_per_s: [0.25, 0.0, 0.0],
            ..EstimateErrorConfig::default()
        };
        let mut e = EstimateError::new(cfg);
        for _ in 0..3000 {
            e.advance(0.01);
        }
        let p = e.position();
        assert!((p[0] - 0.5 * 0.1 / 0.25).abs() < 1e-3, "{p:?}");
        assert!((p[1] + 0.2 * 30.0).abs() < 1e-9, "{p:?}");
        assert_eq!(p[2], 0.0);
        assert_eq!(e.velocity(), [0.1, -0.2, 0.0]);
    }

    #[test]
    fn seeded_steps_of_any_size_stay_finite() {
        let cfg = EstimateErrorConfig {
            vel_std_mps: [0.3; 3],
            pos_follow: [1.0; 3],
            pos_leak_per_s: [0.5; 3],
            pos_std_m: [0.1; 3],
            seed: 3,
            ..EstimateErrorConfig::default()
        };
        let mut a = EstimateError::new(cfg);
        let mut b = EstimateError::new(cfg);
        for dt in [1e-6, 0.01, 1.0, 1e4, f64::NAN, -1.0, f64::INFINITY] {
            a.advance(dt);
            b.advance(dt);
            assert!(a.velocity().iter().chain(&a.position()).all(|v| v.is_finite()), "dt {dt}");
        }
        assert_eq!((a.velocity(), a.position()), (b.velocity(), b.position()));
        assert!(cfg.check().is_ok());
        let bad = EstimateErrorConfig {
            vel_tau_s: [1.0, 0.0, 1.0],
            ..cfg
        };
        assert_eq!(bad.check().map_err(|e| e.0), Err("vel_tau_s"));
    }
}
