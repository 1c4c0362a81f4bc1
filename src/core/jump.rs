//! Steps in the autopilot's position estimate that the vehicle did not fly:
//! an estimator reset, a GNSS glitch taken in or let go, a lane switch.
//!
//! Between two samples the position should move by the integral of the
//! velocity (the mean of the two samples' velocities times their interval).
//! What it moves beyond that is unexplained: a drift of the estimates
//! against each other leaves centimetres per sample (PX4 SIH's worst,
//! 0.7 m/s at 30 Hz, is 2.3 cm), a reset leaves the reset. A step over the
//! gate is a jump; so is any step over [`RESET_STEP_M`] in the samples
//! just after the autopilot has counted a reset (PX4's ODOMETRY
//! `reset_counter`), which may arrive a sample before or after its step.
//! The runtime then shifts the reference by the jump, as the autopilots'
//! own position controllers shift their setpoints by a reset's delta,
//! instead of flying the vehicle the jump's distance. Pure: no clock.

use crate::core::frames::Vec4;

/// Past a counted reset, the smallest unexplained step taken as its delta (m).
pub const RESET_STEP_M: f64 = 0.05;
/// Samples after a counted reset in which its step is looked for.
const RESET_WINDOW_SAMPLES: u32 = 15;
/// The longest interval between samples judged (s): over a longer gap the
/// velocity between them is unknown.
const MAX_INTERVAL_S: f64 = 1.0;

/// What showed the jump.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JumpSource {
    /// The autopilot counted a reset (PX4's ODOMETRY `reset_counter`).
    ResetCounter,
    /// A step of the position the velocity does not explain.
    JumpGate,
}

impl JumpSource {
    pub fn name(self) -> &'static str {
        match self {
            JumpSource::ResetCounter => "reset_counter",
            JumpSource::JumpGate => "jump_gate",
        }
    }
}

/// A jump of the estimate: by how much (world frame, x, y, z; yaw 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jump {
    pub delta: Vec4,
    pub source: JumpSource,
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    pose: Vec4,
    vel_world: Vec4,
    time_ms: u32,
}

/// The gate: one per flight, fed every fresh state.
#[derive(Debug, Clone)]
pub struct JumpGate {
    /// An unexplained step over this is a jump (m); 0 turns the gate off
    /// (a counted reset is still seen).
    threshold_m: f64,
    last: Option<Sample>,
    reset_counter: Option<u8>,
    /// Samples left in which a counted reset's step is looked for.
    reset_window: u32,
}

impl JumpGate {
    pub fn new(threshold_m: f64) -> JumpGate {
        JumpGate {
            threshold_m: if threshold_m.is_finite() { threshold_m.max(0.0) } else { 0.0 },
            last: None,
            reset_counter: None,
            reset_window: 0,
        }
    }

    /// Forget the last sample (a gap): the next one only primes the gate.
    pub fn restart(&mut self) {
        self.last = None;
    }

    /// A fresh state: its world pose and velocity, its time stamp (ms, the
    /// vehicle's clock) and the autopilot's reset counter, when it has one.
    pub fn observe(&mut self, pose: &Vec4, vel_world: &Vec4, time_ms: u32, reset_counter: Option<u8>) -> Option<Jump> {
        if let (Some(before), Some(now)) = (self.reset_counter, reset_counter) {
            if before != now {
                self.reset_window = RESET_WINDOW_SAMPLES;
            }
        }
        if reset_counter.is_some() {
            self.reset_counter = reset_counter;
        }
        let sample = Sample {
            pose: *pose,
            vel_world: *vel_world,
            time_ms,
        };
        if !pose.iter().chain(vel_world.iter()).all(|x| x.is_finite()) {
            self.last = None;
            return None;
        }
        let last = self.last.replace(sample)?;
        let ms = time_ms.wrapping_sub(last.time_ms);
        let dt = ms as f64 / 1000.0;
        if ms == 0 || ms > u32::MAX / 2 || dt > MAX_INTERVAL_S {
            return None;
        }
        let mut step = Vec4::zeros();
        for i in 0..3 {
            let flown = 0.5 * (last.vel_world[i] + vel_world[i]) * dt;
            step[i] = pose[i] - last.pose[i] - flown;
        }
        let size = step.norm();
        let counted = self.reset_window > 0;
        self.reset_window = self.reset_window.saturating_sub(1);
        let source = if counted && size > RESET_STEP_M {
            JumpSource::ResetCounter
        } else if self.threshold_m > 0.0 && size > self.threshold_m {
            JumpSource::JumpGate
        } else {
            return None;
        };
        self.reset_window = 0;
        Some(Jump { delta: step, source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 30 Hz samples of a vehicle flying 2 m/s east, its estimate stepping
    /// by `step` at sample 30, the counter (if any) counting at `count_at`.
    fn fly(gate: &mut JumpGate, step: Vec4, count_at: Option<u32>) -> Vec<(u32, Jump)> {
        let v = Vec4::new(2.0, 0.0, 0.0, 0.0);
        let mut jumps = vec![];
        for k in 0..60u32 {
            let t_ms = 1_000 + k * 33;
            let mut p = v * ((k * 33) as f64 / 1000.0);
            if k >= 30 {
                p += step;
            }
            let counter = count_at.map(|c| u8::from(k >= c));
            if let Some(j) = gate.observe(&p, &v, t_ms, counter) {
                jumps.push((k, j));
            }
        }
        jumps
    }

    #[test]
    fn motion_the_velocity_explains_is_no_jump() {
        let mut g = JumpGate::new(0.3);
        assert!(fly(&mut g, Vec4::zeros(), None).is_empty());
        // A drift of 0.7 m/s between the estimates (2.3 cm a sample): none either.
        let mut g = JumpGate::new(0.3);
        let v = Vec4::new(1.0, 0.0, 0.0, 0.0);
        for k in 0..300u32 {
            let p = Vec4::new(1.7 * (k * 33) as f64 / 1000.0, 0.0, 1.0, 0.0);
            assert_eq!(g.observe(&p, &v, k * 33, None), None, "sample {k}");
        }
    }

    #[test]
    fn a_step_over_the_gate_is_a_jump_by_its_size() {
        let mut g = JumpGate::new(0.3);
        let jumps = fly(&mut g, Vec4::new(-3.0, 1.0, 0.0, 0.0), None);
        assert_eq!(jumps.len(), 1, "{jumps:?}");
        let (k, j) = jumps[0];
        assert_eq!(k, 30);
        assert_eq!(j.source, JumpSource::JumpGate);
        assert!((j.delta - Vec4::new(-3.0, 1.0, 0.0, 0.0)).norm() < 1e-9, "{:?}", j.delta);
    }

    #[test]
    fn a_counted_reset_takes_a_small_step_the_gate_would_pass() {
        // 0.2 m: under the gate, but the counter says a reset happened a
        // sample before its step showed.
        let mut g = JumpGate::new(0.3);
        let jumps = fly(&mut g, Vec4::new(0.0, 0.2, 0.0, 0.0), Some(29));
        assert_eq!(jumps.len(), 1, "{jumps:?}");
        assert_eq!(jumps[0].1.source, JumpSource::ResetCounter);
        assert!((jumps[0].1.delta[1] - 0.2).abs() < 1e-9);
        // Without the count it passes.
        let mut g = JumpGate::new(0.3);
        assert!(fly(&mut g, Vec4::new(0.0, 0.2, 0.0, 0.0), None).is_empty());
        // A count with no step (a reset of the velocity or the height
        // alone) takes nothing; the window then closes.
        let mut g = JumpGate::new(0.3);
        assert!(fly(&mut g, Vec4::zeros(), Some(10)).is_empty());
    }

    #[test]
    fn a_gap_or_a_clock_going_back_is_not_judged() {
        let mut g = JumpGate::new(0.3);
        let v = Vec4::zeros();
        g.observe(&Vec4::zeros(), &v, 10_000, None);
        // 2 s later and 5 m away: the gap says nothing.
        assert_eq!(g.observe(&Vec4::new(5.0, 0.0, 0.0, 0.0), &v, 12_000, None), None);
        // A reboot's clock.
        assert_eq!(g.observe(&Vec4::new(9.0, 0.0, 0.0, 0.0), &v, 500, None), None);
        // Non-finite: forgotten, then primed again.
        assert_eq!(g.observe(&Vec4::new(f64::NAN, 0.0, 0.0, 0.0), &v, 533, None), None);
        assert_eq!(g.observe(&Vec4::new(20.0, 0.0, 0.0, 0.0), &v, 566, None), None);
        assert!(g.observe(&Vec4::new(21.0, 0.0, 0.0, 0.0), &v, 600, None).is_some());
    }

    #[test]
    fn a_zero_gate_sees_only_counted_resets() {
        let mut g = JumpGate::new(0.0);
        assert!(fly(&mut g, Vec4::new(3.0, 0.0, 0.0, 0.0), None).is_empty());
        let mut g = JumpGate::new(0.0);
        assert_eq!(fly(&mut g, Vec4::new(3.0, 0.0, 0.0, 0.0), Some(30)).len(), 1);
    }
}
