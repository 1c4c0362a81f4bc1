//! The flight against the simulator's ground truth: the truth columns of
//! `log.csv` and the `truth` record of `summary.json`. The tracking error
//! the bridge flies on (`e`) is measured on the autopilot's estimate; the
//! same error against the truth (`e_true`) and the estimate's own distance
//! from the truth (`estimate_drift`) tell tracking error from estimator
//! error. Pure.

use super::{ErrorMetrics, Metrics};
use crate::core::frames::{wrap_pi, Vec4};
use serde::{Deserialize, Serialize};

/// Columns appended to `log.csv` after [`super::CSV_HEADER`], empty on a
/// row without truth (a vehicle that sends none, a truth too far in time
/// from the state).
pub const CSV_TRUTH_COLUMNS: &str = "x_true,y_true,z_true,psi_true,e_true";

/// The truth beside one control step: its pose (the paper's frame, the
/// estimate's local frame) and the tracking error measured on it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthRow {
    pub pose: Vec4,
    /// `|x_d - x_true|` with the yaw error wrapped, as `e` is on the estimate.
    pub e: f64,
}

impl TruthRow {
    /// The truth `pose` against the mission's `reference` pose.
    pub fn new(pose: Vec4, reference: &Vec4) -> TruthRow {
        let mut err = reference - pose;
        err[3] = wrap_pi(err[3]);
        TruthRow { pose, e: err.norm() }
    }
}

/// How far the autopilot's estimate was from the truth over the mission.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct EstimateDrift {
    /// Horizontal distance (m).
    pub rms_horizontal: f64,
    pub max_horizontal: f64,
    /// Height difference (m).
    pub rms_vertical: f64,
    pub max_vertical: f64,
    /// Heading difference, wrapped (rad).
    pub rms_yaw: f64,
}

/// `summary.json`'s `truth`: the tracking error against the simulator's
/// ground truth, beside the estimate's (`rms`, `max` of the run), over the
/// mission steps that had a truth.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TruthSummary {
    /// Mission steps with a truth, and all mission steps.
    pub samples: u64,
    pub steps: u64,
    pub rms: f64,
    pub rms_last30: f64,
    pub rms_last60: f64,
    pub max: f64,
    /// The estimate's own error over the same last 30 s (the run's
    /// `rms_last60` is over 60 s).
    pub estimate_rms_last30: f64,
    pub estimate_drift: EstimateDrift,
}

/// Accumulates the truth's side of a run, in memory that does not grow
/// with it (as [`Metrics`]).
#[derive(Debug, Clone, Default)]
pub struct TruthMetrics {
    steps: u64,
    tracking: Metrics,
    /// The estimate's error on the steps that had a truth, for the same windows.
    estimate: Metrics,
    n: u64,
    sq_h: f64,
    sq_v: f64,
    sq_yaw: f64,
    max_h: f64,
    max_v: f64,
}

impl TruthMetrics {
    pub fn new() -> TruthMetrics {
        TruthMetrics::default()
    }

    /// One mission step at `t`: the estimate's pose and error, and the truth
    /// when there was one. Non-finite values are left out.
    pub fn push(&mut self, t: f64, estimate: &Vec4, e: f64, truth: Option<&TruthRow>) {
        self.steps += 1;
        let Some(truth) = truth else { return };
        let d = estimate - truth.pose;
        if !(t.is_finite() && truth.e.is_finite() && d.iter().all(|v| v.is_finite())) {
            return;
        }
        self.tracking.push(t, truth.e);
        self.estimate.push(t, e);
        let h = d[0].hypot(d[1]);
        let v = d[2].abs();
        let yaw = wrap_pi(d[3]);
        self.n += 1;
        self.sq_h += h * h;
        self.sq_v += v * v;
        self.sq_yaw += yaw * yaw;
        self.max_h = self.max_h.max(h);
        self.max_v = self.max_v.max(v);
    }

    /// `None` when no step had a truth: the summary then has no `truth`.
    pub fn finish(&self, dt: f64) -> Option<TruthSummary> {
        if self.n == 0 {
            return None;
        }
        let m: ErrorMetrics = self.tracking.finish(dt);
        let n = self.n as f64;
        Some(TruthSummary {
            samples: self.n,
            steps: self.steps,
            rms: m.rms,
            rms_last30: self.tracking.rms_last(30.0),
            rms_last60: m.rms_last60,
            max: m.max,
            estimate_rms_last30: self.estimate.rms_last(30.0),
            estimate_drift: EstimateDrift {
                rms_horizontal: (self.sq_h / n).sqrt(),
                max_horizontal: self.max_h,
                rms_vertical: (self.sq_v / n).sqrt(),
                max_vertical: self.max_v,
                rms_yaw: (self.sq_yaw / n).sqrt(),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_error_and_estimate_drift_of_a_known_offset() {
        let mut m = TruthMetrics::new();
        let reference = Vec4::new(0.0, 0.0, 1.0, 0.0);
        // 90 s at 10 Hz: the estimate sits on the reference (e = 0) while the
        // truth is 0.3 m east and 0.4 m low for the first 60 s, then 0.1 m
        // east; every other step has no truth.
        for k in 0..900 {
            let t = k as f64 * 0.1;
            let off = if t < 60.0 {
                Vec4::new(0.3, 0.0, -0.4, 0.0)
            } else {
                Vec4::new(0.1, 0.0, 0.0, 0.0)
            };
            let truth = (k % 2 == 0).then(|| TruthRow::new(reference + off, &reference));
            m.push(t, &reference, 0.0, truth.as_ref());
        }
        let s = m.finish(0.1).unwrap();
        assert_eq!((s.samples, s.steps), (450, 900));
        assert!((s.max - 0.5).abs() < 1e-12);
        assert!((s.rms_last30 - 0.1).abs() < 1e-12, "{}", s.rms_last30);
        let whole = ((300.0 * 0.25 + 150.0 * 0.01) / 450.0f64).sqrt();
        assert!((s.rms - whole).abs() < 1e-12, "{} {whole}", s.rms);
        assert_eq!(s.estimate_rms_last30, 0.0);
        let d = s.estimate_drift;
        assert!((d.max_horizontal - 0.3).abs() < 1e-12 && (d.max_vertical - 0.4).abs() < 1e-12);
        assert!((d.rms_vertical - (300.0 * 0.16 / 450.0f64).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn no_truth_is_no_summary_and_yaw_wraps() {
        let mut m = TruthMetrics::new();
        m.push(0.0, &Vec4::zeros(), 0.1, None);
        let bad = TruthRow {
            pose: Vec4::new(f64::NAN, 0.0, 0.0, 0.0),
            e: 0.0,
        };
        m.push(0.1, &Vec4::zeros(), 0.1, Some(&bad));
        assert!(m.finish(0.1).is_none());
        // Headings either side of +-pi are 0.2 rad apart, not 2 pi - 0.2.
        let r = TruthRow::new(Vec4::new(0.0, 0.0, 0.0, 3.04), &Vec4::new(0.0, 0.0, 0.0, -3.04));
        assert!((r.e - (2.0 * std::f64::consts::PI - 6.08)).abs() < 1e-9, "{}", r.e);
        m.push(0.2, &Vec4::new(0.0, 0.0, 0.0, -3.04), 0.0, Some(&r));
        let s = m.finish(0.1).unwrap();
        assert!((s.estimate_drift.rms_yaw - r.e).abs() < 1e-9);
    }
}
