//! When the tick steps: on each state as it arrives, decimated to the
//! control rate, with a timer for missing states. Pure: the caller passes
//! the time.

use std::time::{Duration, Instant};

/// When to step. A state is answered when it arrives (the controller takes
/// its dt from the samples' own clock), unless the stream runs faster than
/// the control rate: then a credit of steps, earned at `rate_hz` and held
/// up to [`Schedule::BURST`], decimates it. An early state under jitter is
/// answered from the credit, never deferred. The timer covers missing
/// states only: it fires 1.5 periods after the last step, then every period.
#[derive(Debug, Clone, Copy)]
pub struct Schedule {
    period: Duration,
    /// Steps the rate allows now (in steps; may dip to `1 - SLACK - 1`).
    credit: f64,
    credited_at: Instant,
    deadline: Instant,
}

impl Schedule {
    /// Steps the credit holds at most: a jittered stream at the control
    /// rate keeps it full and every state is answered while the jitter stays
    /// under about three quarters of a period.
    pub const BURST: f64 = 2.0;
    /// A state is answered with this much credit short of a whole step.
    const SLACK: f64 = 0.5;

    pub fn new(rate_hz: f64, now: Instant) -> Schedule {
        let period = Duration::from_secs_f64(1.0 / rate_hz);
        Schedule {
            period,
            credit: 1.0,
            credited_at: now,
            deadline: now + period / 2,
        }
    }

    fn earn(&mut self, now: Instant) {
        let earned = now.saturating_duration_since(self.credited_at).as_secs_f64() / self.period.as_secs_f64();
        self.credit = (self.credit + earned).min(Self::BURST);
        self.credited_at = self.credited_at.max(now);
    }

    /// A new state arrived at `now`: step?
    pub fn on_state(&mut self, now: Instant) -> bool {
        self.earn(now);
        if self.credit < 1.0 - Self::SLACK {
            return false;
        }
        self.credit -= 1.0;
        self.deadline = now + self.period + self.period / 2;
        true
    }

    /// The timer fired at `now` (no state for 1.5 periods): always step.
    /// It takes no credit: a state arriving just after is answered too.
    pub fn on_timer(&mut self, now: Instant) {
        self.earn(now);
        self.deadline = now + self.period;
    }

    /// When the timer should fire if no state comes.
    pub fn deadline(&self) -> Instant {
        self.deadline
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_steps_at_the_rate_whatever_the_stream_rate() {
        let t0 = Instant::now();
        let ms = |x: u64| t0 + Duration::from_millis(x);
        // 50 Hz stream, 30 Hz control: about 30 steps a second.
        let mut s = Schedule::new(30.0, t0);
        let steps = (0..500u64).filter(|k| s.on_state(ms(k * 20))).count();
        assert!((295..=305).contains(&steps), "{steps}");
        // Equal rates: every state steps.
        let mut s = Schedule::new(30.0, t0);
        let steps = (0..300u64).filter(|k| s.on_state(t0 + Duration::from_micros(k * 33_333))).count();
        assert_eq!(steps, 300);
        // No stream: the timer fires 1.5 periods after the last step, then every period.
        let mut s = Schedule::new(50.0, t0);
        assert!(s.on_state(t0));
        assert_eq!(s.deadline(), ms(30));
        s.on_timer(ms(30));
        assert_eq!(s.deadline(), ms(50));
        // A state just after a timer step is answered too.
        assert!(s.on_state(ms(31)));
        // After a long gap a burst of queued states steps at most BURST times.
        let mut s = Schedule::new(50.0, t0);
        let burst = (0..10u64).filter(|k| s.on_state(ms(5000) + Duration::from_micros(k * 100))).count();
        assert_eq!(burst, Schedule::BURST as usize);
    }

    /// The finding of docs/RELIABILITY.md: with jitter, a state that came
    /// early was deferred to the timer (up to a period late). Every state
    /// of a jittered stream at the control rate is now answered on arrival.
    #[test]
    fn schedule_answers_every_state_of_a_jittered_stream() {
        let t0 = Instant::now();
        for hz in [30.0, 50.0, 250.0] {
            let period_us = 1e6 / hz;
            let mut s = Schedule::new(hz, t0);
            let mut x: u64 = 11;
            let mut answered = 0;
            let n = 5_000u64;
            for k in 0..n {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                // Jitter up to +-0.7 of a period, arrivals kept in order.
                let jitter = ((x % 1_000) as f64 / 1_000.0 - 0.5) * 1.4 * period_us;
                let at = t0 + Duration::from_micros((period_us * (k as f64 + 1.0) + jitter).max(0.0) as u64);
                answered += s.on_state(at) as u64;
            }
            assert_eq!(answered, n, "{hz} Hz");
        }
    }
}
