//! The flight's timing telemetry (`timing` in `summary.json`, live as
//! timeline events): achieved setpoint rate and jitter, the age of the
//! state each control step used, and the link's round trip, so a user sees
//! when the link, not the controller, limits tracking.

use super::LatencyStats;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// The flight's timing in `summary.json` (`timing`): whether the link or
/// the controller limits tracking.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Timing {
    /// Setpoints written per second while streaming.
    pub setpoint_rate_hz: f64,
    /// Intervals between consecutive setpoints (ms).
    pub setpoint_interval_ms: LatencyStats,
    /// Standard deviation of those intervals (ms).
    pub setpoint_jitter_ms: f64,
    /// Age of the state each control step used, from its arrival (ms).
    pub state_age_ms: LatencyStats,
    /// Link round trip by TIMESYNC (ms); zero samples when unanswered.
    pub link_rtt_ms: LatencyStats,
    pub link_rtt_samples: u64,
}

/// The timing since the previous window, for the live timeline (the bridge
/// emits it as its `timing` event).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimingWindow {
    pub setpoint_hz: f64,
    pub setpoint_jitter_ms: f64,
    pub state_age_ms_p50: f64,
    pub state_age_ms_max: f64,
    /// The latest link round trip (ms), when one was measured.
    pub rtt_ms: Option<f64>,
}

/// Samples the tick collects, reduced to [`Timing`].
#[derive(Debug, Clone, Default)]
pub struct TimingSamples {
    last_send: Option<Instant>,
    pub intervals_ms: Vec<f64>,
    pub state_age_ms: Vec<f64>,
    /// Index where the live window began.
    window_start: (usize, usize),
}

/// An interval longer than this is a pause of the stream (a phase without
/// setpoints), not jitter.
const PAUSE_MS: f64 = 500.0;

impl TimingSamples {
    pub fn on_send(&mut self, at: Instant) {
        if let Some(prev) = self.last_send {
            let ms = at.saturating_duration_since(prev).as_secs_f64() * 1e3;
            if ms < PAUSE_MS {
                self.intervals_ms.push(ms);
            }
        }
        self.last_send = Some(at);
    }

    pub fn on_state_used(&mut self, age_ms: f64) {
        if age_ms.is_finite() {
            self.state_age_ms.push(age_ms);
        }
    }

    /// Live numbers since the last call; `None` when nothing was sent.
    pub fn window(&mut self, rtt_ms: Option<f64>) -> Option<TimingWindow> {
        let (i0, a0) = self.window_start;
        self.window_start = (self.intervals_ms.len(), self.state_age_ms.len());
        let iv = &self.intervals_ms[i0.min(self.intervals_ms.len())..];
        let mut ages = self.state_age_ms[a0.min(self.state_age_ms.len())..].to_vec();
        if iv.is_empty() {
            return None;
        }
        let (mean, sd) = mean_sd(iv);
        let age = LatencyStats::from_samples(&mut ages);
        Some(TimingWindow {
            setpoint_hz: if mean > 0.0 { 1e3 / mean } else { 0.0 },
            setpoint_jitter_ms: sd,
            state_age_ms_p50: age.p50,
            state_age_ms_max: age.max,
            rtt_ms,
        })
    }

    pub fn finish(&self, rtt_ms: &[f64]) -> Timing {
        let (mean, sd) = mean_sd(&self.intervals_ms);
        let mut iv = self.intervals_ms.clone();
        let mut ages = self.state_age_ms.clone();
        let mut rtt = rtt_ms.to_vec();
        Timing {
            setpoint_rate_hz: if mean > 0.0 { 1e3 / mean } else { 0.0 },
            setpoint_interval_ms: LatencyStats::from_samples(&mut iv),
            setpoint_jitter_ms: sd,
            state_age_ms: LatencyStats::from_samples(&mut ages),
            link_rtt_ms: LatencyStats::from_samples(&mut rtt),
            link_rtt_samples: rtt_ms.len() as u64,
        }
    }
}

fn mean_sd(x: &[f64]) -> (f64, f64) {
    if x.is_empty() {
        return (0.0, 0.0);
    }
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn timing_reduces_rate_jitter_and_ages() {
        let t0 = Instant::now();
        let mut s = TimingSamples::default();
        for k in 0..=100u64 {
            // 20 ms +- 2 ms alternating: 50 Hz, jitter 2 ms.
            let jitter = if k % 2 == 0 { 0 } else { 2 };
            s.on_send(t0 + Duration::from_millis(20 * k + jitter));
            s.on_state_used(5.0);
        }
        // A pause is not jitter.
        s.on_send(t0 + Duration::from_secs(10));
        let t = s.finish(&[1.0, 3.0, 2.0]);
        assert!((t.setpoint_rate_hz - 50.0).abs() < 0.5, "{t:?}");
        assert!((t.setpoint_jitter_ms - 2.0).abs() < 0.1, "{t:?}");
        assert_eq!(t.state_age_ms.p50, 5.0);
        assert_eq!((t.link_rtt_ms.p50, t.link_rtt_samples), (2.0, 3));
        let live = s.window(Some(2.0)).unwrap();
        assert!((live.setpoint_hz - 50.0).abs() < 0.5, "{live:?}");
        assert_eq!(live.rtt_ms, Some(2.0));
        assert!(s.window(None).is_none(), "nothing new since");
        assert_eq!(TimingSamples::default().finish(&[]), Timing::default());
    }
}
