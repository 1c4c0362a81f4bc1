//! Steps in the autopilot's position estimate that the vehicle did not fly:
//! an estimator reset, a GNSS glitch taken in or let go, a lane switch.
//!
//! Between two samples the position should move by the integral of the
//! velocity (the mean of the two samples' velocities times their interval).
//! What it moves beyond that is unexplained. The estimates' slow drift
//! against each other leaves little; a reset leaves the reset in one
//! sample (PX4's EKF2, our SITL); a GNSS glitch on ArduCopter walks the
//! estimate to the offset with the position running ahead of its velocity
//! for about a second, and PX4's EKF2 takes a returning GNSS in over a
//! similar time (the rates and durations, measured on the firmware:
//! docs/faults-firmware.md, "Position jump"). So the gate is on speed: over the last [`WINDOW_SAMPLES`] samples, unexplained
//! motion faster than the gate is a jump, and all of it in the window that
//! was not taken yet is taken. A reset the autopilot counts (PX4's
//! ODOMETRY `reset_counter`) takes any step over [`RESET_STEP_M`] in the
//! samples around it. The runtime then shifts the reference by the jump,
//! as the autopilots' own position controllers shift their setpoints by a
//! reset's delta, instead of flying the vehicle the jump's distance. Pure:
//! no clock.

use crate::core::frames::Vec4;

/// Past a counted reset, the smallest unexplained step taken as its delta (m).
pub const RESET_STEP_M: f64 = 0.05;
/// Samples after a counted reset in which its step is looked for.
const RESET_WINDOW_SAMPLES: u32 = 15;
/// The longest interval between samples judged (s): over a longer gap the
/// velocity between them is unknown.
const MAX_INTERVAL_S: f64 = 1.0;
/// Samples over which the unexplained speed is judged (at 30 Hz, 0.17 s:
/// one noisy sample alone does not open the gate).
pub const WINDOW_SAMPLES: usize = 5;

/// What showed the jump.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JumpSource {
    /// The autopilot counted a reset (PX4's ODOMETRY `reset_counter`).
    ResetCounter,
    /// Motion of the position the velocity does not explain, over the gate.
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

#[derive(Debug, Clone, Copy, Default)]
struct Step {
    unexplained: Vec4,
    untaken: Vec4,
    dt: f64,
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
    /// Unexplained motion faster than this (m/s) is a jump; 0 turns the
    /// gate off (a reset the autopilot counts is still seen).
    gate_mps: f64,
    last: Option<Sample>,
    /// The last samples' unexplained steps, what of each is not taken yet,
    /// and their intervals.
    window: [Step; WINDOW_SAMPLES],
    filled: usize,
    /// The gate opened and the newest steps still run faster than it.
    open: bool,
    reset_counter: Option<u8>,
    /// Samples left in which a counted reset's step is looked for.
    reset_window: u32,
}

impl JumpGate {
    pub fn new(gate_mps: f64) -> JumpGate {
        JumpGate {
            gate_mps: if gate_mps.is_finite() { gate_mps.max(0.0) } else { 0.0 },
            last: None,
            window: [Step::default(); WINDOW_SAMPLES],
            filled: 0,
            open: false,
            reset_counter: None,
            reset_window: 0,
        }
    }

    /// Whether the gate is open (a ramp running): the runtime reports one
    /// jump per opening, the sum of what it took.
    pub fn is_open(&self) -> bool {
        self.open
    }

    /// Forget the last samples (a gap): the next one only primes the gate.
    pub fn restart(&mut self) {
        self.last = None;
        self.filled = 0;
        self.open = false;
    }

    /// A fresh state: its world pose and velocity, its time stamp (ms, the
    /// vehicle's clock) and the autopilot's reset counter, when it has one.
    /// While the gate is open, each sample returns what it adds.
    pub fn observe(&mut self, pose: &Vec4, vel_world: &Vec4, time_ms: u32, reset_counter: Option<u8>) -> Option<Jump> {
        if let (Some(before), Some(now)) = (self.reset_counter, reset_counter) {
            if before != now {
                self.reset_window = RESET_WINDOW_SAMPLES;
            }
        }
        if reset_counter.is_some() {
            self.reset_counter = reset_counter;
        }
        if !pose.iter().chain(vel_world.iter()).all(|x| x.is_finite()) {
            self.restart();
            return None;
        }
        let sample = Sample {
            pose: *pose,
            vel_world: *vel_world,
            time_ms,
        };
        let Some(last) = self.last.replace(sample) else {
            self.filled = 0;
            return None;
        };
        let ms = time_ms.wrapping_sub(last.time_ms);
        let dt = ms as f64 / 1000.0;
        if ms == 0 || ms > u32::MAX / 2 || dt > MAX_INTERVAL_S {
            self.filled = 0;
            return None;
        }
        let mut step = Vec4::zeros();
        for i in 0..3 {
            let flown = 0.5 * (last.vel_world[i] + vel_world[i]) * dt;
            step[i] = pose[i] - last.pose[i] - flown;
        }
        self.window.rotate_right(1);
        self.window[0] = Step {
            unexplained: step,
            untaken: step,
            dt,
        };
        self.filled = (self.filled + 1).min(WINDOW_SAMPLES);
        let counted = self.reset_window > 0;
        self.reset_window = self.reset_window.saturating_sub(1);
        if counted && step.norm() > RESET_STEP_M {
            self.reset_window = 0;
            return Some(self.take(JumpSource::ResetCounter, 1));
        }
        if self.gate_mps <= 0.0 || self.filled < WINDOW_SAMPLES {
            return None;
        }
        if self.open {
            // It stays open while each new step runs faster than the gate
            // (a ramp); once one does not, what the window saw is spent,
            // so that it does not open again on the same steps.
            if step.norm() > self.gate_mps * dt {
                return Some(self.take(JumpSource::JumpGate, 1));
            }
            self.open = false;
            for s in self.window.iter_mut() {
                s.unexplained = Vec4::zeros();
            }
            return None;
        }
        let (moved, span) = self
            .window
            .iter()
            .fold((Vec4::zeros(), 0.0), |(m, t), s| (m + s.unexplained, t + s.dt));
        if moved.norm() <= self.gate_mps * span {
            return None;
        }
        // Opening: everything the window holds.
        self.open = true;
        Some(self.take(JumpSource::JumpGate, WINDOW_SAMPLES))
    }

    /// The jump made of the newest `n` samples' untaken steps, taken.
    fn take(&mut self, source: JumpSource, n: usize) -> Jump {
        let mut delta = Vec4::zeros();
        for s in self.window.iter_mut().take(n) {
            delta += s.untaken;
            s.untaken = Vec4::zeros();
        }
        Jump { delta, source }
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
        let mut g = JumpGate::new(1.0);
        assert!(fly(&mut g, Vec4::zeros(), None).is_empty());
        // A slow drift between the estimates, as large as PX4 SIH's worst
        // (docs/faults.md): none either.
        let mut g = JumpGate::new(1.0);
        let v = Vec4::new(1.0, 0.0, 0.0, 0.0);
        for k in 0..300u32 {
            let p = Vec4::new(1.7 * (k * 33) as f64 / 1000.0, 0.0, 1.0, 0.0);
            assert_eq!(g.observe(&p, &v, k * 33, None), None, "sample {k}");
        }
    }

    #[test]
    fn a_step_is_a_jump_by_its_size_at_once() {
        let mut g = JumpGate::new(1.0);
        let jumps = fly(&mut g, Vec4::new(-3.0, 1.0, 0.0, 0.0), None);
        assert_eq!(jumps.len(), 1, "{jumps:?}");
        let (k, j) = jumps[0];
        assert_eq!(k, 30);
        assert_eq!(j.source, JumpSource::JumpGate);
        assert!((j.delta - Vec4::new(-3.0, 1.0, 0.0, 0.0)).norm() < 1e-9, "{:?}", j.delta);
    }

    /// ArduCopter's GNSS glitch (its shape: docs/faults-firmware.md,
    /// "Position jump"): the position runs `ahead` m/s ahead of the
    /// velocity for 1.3 s. What the gate takes, and the first
    /// and last sample it takes at.
    fn ramp(ahead: f64) -> (f64, Option<u32>, Option<u32>) {
        let mut g = JumpGate::new(1.0);
        let v = Vec4::new(0.0, 1.5, 0.0, 0.0);
        let mut p = Vec4::new(0.0, 0.0, 1.0, 0.0);
        let (mut taken, mut first, mut last) = (0.0, None, None);
        for k in 0..150u32 {
            let dt = 0.033;
            p += v * dt;
            if (30..69).contains(&k) {
                p[0] += ahead * dt;
            }
            if let Some(j) = g.observe(&p, &v, k * 33, None) {
                taken += j.delta[0];
                first = first.or(Some(k));
                last = Some(k);
            }
        }
        (taken, first, last)
    }

    #[test]
    fn a_ramp_faster_than_the_gate_is_taken_as_it_runs() {
        let (taken, first, last) = ramp(1.8);
        let ran = 1.8 * 39.0 * 0.033;
        // All of it: the gate opens on its third sample (three of the
        // window's five run ahead by more than the gate), takes the window,
        // then each sample to its end.
        assert!((taken - ran).abs() < 1e-9, "took {taken} of {ran}");
        assert_eq!(first, Some(32));
        assert_eq!(last, Some(68));
        // Under the gate, it is the drift observer's to see, not a jump.
        assert_eq!(ramp(0.9).0, 0.0);
    }

    #[test]
    fn a_counted_reset_takes_a_small_step_the_gate_would_pass() {
        // 4 cm over a window at 2 m/s: under the gate, but the counter
        // says a reset happened a sample before its step showed.
        let mut g = JumpGate::new(1.0);
        let jumps = fly(&mut g, Vec4::new(0.0, 0.1, 0.0, 0.0), Some(29));
        assert_eq!(jumps.len(), 1, "{jumps:?}");
        assert_eq!(jumps[0].1.source, JumpSource::ResetCounter);
        assert!((jumps[0].1.delta[1] - 0.1).abs() < 1e-9);
        // Without the count it passes.
        let mut g = JumpGate::new(1.0);
        assert!(fly(&mut g, Vec4::new(0.0, 0.1, 0.0, 0.0), None).is_empty());
        // A count with no step (a reset of the velocity or the height
        // alone) takes nothing; the window then closes.
        let mut g = JumpGate::new(1.0);
        assert!(fly(&mut g, Vec4::zeros(), Some(10)).is_empty());
    }

    #[test]
    fn a_gap_or_a_clock_going_back_is_not_judged() {
        let mut g = JumpGate::new(1.0);
        let v = Vec4::zeros();
        let at = |g: &mut JumpGate, x: f64, ms: u32| g.observe(&Vec4::new(x, 0.0, 0.0, 0.0), &v, ms, None);
        for k in 0..10 {
            at(&mut g, 0.0, 10_000 + k * 33);
        }
        // 2 s later and 5 m away: the gap says nothing, and the window starts over.
        assert_eq!(at(&mut g, 5.0, 12_300), None);
        // A reboot's clock.
        assert_eq!(at(&mut g, 9.0, 500), None);
        // Non-finite: forgotten, then primed again.
        assert_eq!(g.observe(&Vec4::new(f64::NAN, 0.0, 0.0, 0.0), &v, 533, None), None);
        for k in 0..6 {
            assert_eq!(at(&mut g, 20.0, 566 + k * 33), None);
        }
        assert!(at(&mut g, 21.0, 566 + 6 * 33).is_some());
    }

    #[test]
    fn a_zero_gate_sees_only_counted_resets() {
        let mut g = JumpGate::new(0.0);
        assert!(fly(&mut g, Vec4::new(3.0, 0.0, 0.0, 0.0), None).is_empty());
        let mut g = JumpGate::new(0.0);
        assert_eq!(fly(&mut g, Vec4::new(3.0, 0.0, 0.0, 0.0), Some(30)).len(), 1);
    }
}
