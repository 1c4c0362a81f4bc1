//! When the transfer to the mission's start pose is over.
//!
//! The transfer segment ends at rest, but an autopilot's velocity loop
//! (ArduPilot's setpoint shaping, PX4's lag behind its estimator) is still
//! moving the vehicle when the reference stops: flown on the firmware, every
//! mission used to start off the start pose and still moving
//! (docs/tracking.md). The adaptive law then learns from a motion that no command
//! of its own caused. The gate holds the mission back until the vehicle has
//! hovered inside a tolerance for the settle time, and gives up (the mission
//! starts anyway, with a warning) after a timeout. Pure: the caller passes
//! the time.

/// The gate's tolerances, from `[flight]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SettleRule {
    /// Hover this long inside the tolerance, s (`settle_s`).
    pub hold_s: f64,
    /// Position error to the start pose, m.
    pub radius_m: f64,
    /// Speed, m/s.
    pub speed_mps: f64,
    /// Give up this long after the transfer segment ended, past `hold_s`, s.
    pub timeout_s: f64,
}

/// Where the gate stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Settle {
    /// Still transferring, or not yet settled.
    Pending,
    /// Inside the tolerance for `hold_s`; `after_s` since the segment ended.
    Settled { after_s: f64 },
    /// The timeout passed; the last error and speed seen.
    TimedOut { error_m: f64, speed_mps: f64 },
}

/// The gate of one transfer.
#[derive(Debug, Clone)]
pub struct SettleGate {
    rule: SettleRule,
    segment_s: f64,
    /// Since when (phase time, s) the vehicle has been inside the tolerance.
    inside_since: Option<f64>,
    done: bool,
}

impl SettleGate {
    pub fn new(rule: SettleRule, segment_s: f64) -> SettleGate {
        SettleGate {
            rule,
            segment_s,
            inside_since: None,
            done: false,
        }
    }

    /// One state at phase time `t` (s): its distance to the start pose (m)
    /// and its speed (m/s). Reports `Settled` or `TimedOut` once, then
    /// `Pending` again. A non-finite sample counts as outside.
    pub fn step(&mut self, t: f64, error_m: f64, speed_mps: f64) -> Settle {
        // NaN time counts as still transferring.
        if self.done || t.is_nan() || t < self.segment_s {
            return Settle::Pending;
        }
        let inside = error_m <= self.rule.radius_m && speed_mps <= self.rule.speed_mps;
        if inside {
            // Hovering counts only from the segment's end: during the
            // transfer the reference itself still moves.
            let since = *self.inside_since.get_or_insert(t);
            if t - since >= self.rule.hold_s {
                self.done = true;
                return Settle::Settled {
                    after_s: t - self.segment_s,
                };
            }
        } else {
            self.inside_since = None;
        }
        if t - self.segment_s >= self.rule.hold_s + self.rule.timeout_s {
            self.done = true;
            return Settle::TimedOut { error_m, speed_mps };
        }
        Settle::Pending
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RULE: SettleRule = SettleRule {
        hold_s: 1.0,
        radius_m: 0.1,
        speed_mps: 0.15,
        timeout_s: 10.0,
    };

    /// Steps at 10 Hz from `from` to `to` (s) with one sample per step.
    fn run(gate: &mut SettleGate, from: f64, to: f64, sample: impl Fn(f64) -> (f64, f64)) -> Vec<(f64, Settle)> {
        let mut out = Vec::new();
        let mut k = 0;
        loop {
            let t = from + 0.1 * k as f64;
            if t > to + 1e-9 {
                return out;
            }
            let (e, v) = sample(t);
            let s = gate.step(t, e, v);
            if s != Settle::Pending {
                out.push((t, s));
            }
            k += 1;
        }
    }

    #[test]
    fn a_vehicle_at_rest_on_the_pose_settles_after_the_hold() {
        let mut gate = SettleGate::new(RULE, 4.0);
        let got = run(&mut gate, 0.0, 20.0, |_| (0.02, 0.03));
        assert_eq!(got.len(), 1, "{got:?}");
        let (t, s) = got[0];
        assert!((t - 5.0).abs() < 1e-6, "{t}");
        assert!(matches!(s, Settle::Settled { after_s } if (after_s - 1.0).abs() < 1e-6), "{s:?}");
    }

    #[test]
    fn still_moving_after_the_segment_delays_the_start_until_it_has_hovered_for_the_hold() {
        let mut gate = SettleGate::new(RULE, 4.0);
        // Off the pose and moving until 6.5 s, then at rest.
        let got = run(&mut gate, 0.0, 20.0, |t| if t < 6.5 { (0.2, 0.4) } else { (0.03, 0.05) });
        assert_eq!(got.len(), 1, "{got:?}");
        let (t, s) = got[0];
        assert!((t - 7.5).abs() < 1e-6, "{t}");
        assert!(matches!(s, Settle::Settled { after_s } if (after_s - 3.5).abs() < 1e-6), "{s:?}");
    }

    #[test]
    fn leaving_the_tolerance_restarts_the_hold() {
        let mut gate = SettleGate::new(RULE, 0.0);
        // Inside, one sample too fast at 0.8 s, inside again.
        let got = run(
            &mut gate,
            0.0,
            5.0,
            |t| if (t - 0.8).abs() < 0.05 { (0.02, 0.3) } else { (0.02, 0.02) },
        );
        let (t, _) = got[0];
        assert!((t - 1.9).abs() < 1e-6, "{t}");
    }

    #[test]
    fn a_vehicle_that_never_settles_times_out_once_with_its_last_error() {
        let mut gate = SettleGate::new(RULE, 2.0);
        let got = run(&mut gate, 0.0, 30.0, |_| (0.3, f64::NAN));
        assert_eq!(got.len(), 1, "{got:?}");
        let (t, s) = got[0];
        assert!((t - 13.0).abs() < 1e-6, "{t}");
        match s {
            Settle::TimedOut { error_m, speed_mps } => {
                assert_eq!(error_m, 0.3);
                assert!(speed_mps.is_nan());
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn nothing_is_reported_during_the_segment_even_at_rest() {
        let mut gate = SettleGate::new(RULE, 8.0);
        assert!(run(&mut gate, 0.0, 7.95, |_| (0.0, 0.0)).is_empty());
        assert_eq!(gate.step(f64::NAN, 0.0, 0.0), Settle::Pending);
    }
}
