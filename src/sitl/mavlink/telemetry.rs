//! Telemetry streams of one link: a message id per stream, its default
//! interval and the one set by MAV_CMD_SET_MESSAGE_INTERVAL. Pure: time is
//! passed in.

/// Message ids the SITL can stream.
pub mod ids {
    pub const HEARTBEAT: u32 = 0;
    pub const SYS_STATUS: u32 = 1;
    pub const GPS_RAW_INT: u32 = 24;
    pub const ATTITUDE: u32 = 30;
    pub const ATTITUDE_QUATERNION: u32 = 31;
    pub const LOCAL_POSITION_NED: u32 = 32;
    pub const GLOBAL_POSITION_INT: u32 = 33;
    /// On request only (REQUEST_MESSAGE): present once the EKF has an origin.
    pub const GPS_GLOBAL_ORIGIN: u32 = 49;
    /// The simulator's ground truth, on request only: PX4 SIH's
    /// HIL_STATE_QUATERNION and ArduPilot SITL's SIM_STATE.
    pub const SIM_STATE: u32 = 108;
    pub const TIMESYNC: u32 = 111;
    pub const HIL_STATE_QUATERNION: u32 = 115;
    pub const AUTOPILOT_VERSION: u32 = 148;
    pub const HOME_POSITION: u32 = 242;
    pub const EXTENDED_SYS_STATE: u32 = 245;
    pub const ODOMETRY: u32 = 331;
    /// The flight mode (PX4 1.15 and later); PX4 refuses a HEARTBEAT
    /// interval, so a companion asks for this one to learn a mode change fast.
    pub const CURRENT_MODE: u32 = 436;
}

/// Default stream rates (Hz) of PX4's onboard link profile; 0 = on request only.
pub const PX4_ONBOARD_DEFAULTS: &[(u32, f64)] = &[
    (ids::HEARTBEAT, 1.0),
    (ids::SYS_STATUS, 5.0),
    (ids::GPS_RAW_INT, 1.0),
    (ids::ATTITUDE, 100.0),
    (ids::ATTITUDE_QUATERNION, 0.0),
    (ids::LOCAL_POSITION_NED, 30.0),
    (ids::GLOBAL_POSITION_INT, 50.0),
    (ids::TIMESYNC, 10.0),
    (ids::AUTOPILOT_VERSION, 0.0),
    (ids::HOME_POSITION, 0.5),
    (ids::EXTENDED_SYS_STATE, 5.0),
    (ids::ODOMETRY, 30.0),
    (ids::CURRENT_MODE, 0.0),
    (ids::HIL_STATE_QUATERNION, 0.0),
];

/// PX4's "normal" link profile (the ground-station instance): lower rates.
pub const PX4_NORMAL_DEFAULTS: &[(u32, f64)] = &[
    (ids::HEARTBEAT, 1.0),
    (ids::SYS_STATUS, 1.0),
    (ids::GPS_RAW_INT, 1.0),
    (ids::ATTITUDE, 15.0),
    (ids::ATTITUDE_QUATERNION, 0.0),
    (ids::LOCAL_POSITION_NED, 1.0),
    (ids::GLOBAL_POSITION_INT, 5.0),
    (ids::TIMESYNC, 0.0),
    (ids::AUTOPILOT_VERSION, 0.0),
    (ids::HOME_POSITION, 0.5),
    (ids::EXTENDED_SYS_STATE, 1.0),
    (ids::ODOMETRY, 0.0),
    (ids::CURRENT_MODE, 0.0),
];

/// ArduPilot Copter SITL's default stream rates (SRx_ parameters, roughly):
/// it streams fewer messages and no ODOMETRY unless asked.
pub const ARDUPILOT_DEFAULTS: &[(u32, f64)] = &[
    (ids::HEARTBEAT, 1.0),
    (ids::SYS_STATUS, 2.0),
    (ids::GPS_RAW_INT, 2.0),
    (ids::ATTITUDE, 10.0),
    (ids::ATTITUDE_QUATERNION, 0.0),
    (ids::LOCAL_POSITION_NED, 10.0),
    (ids::GLOBAL_POSITION_INT, 10.0),
    (ids::TIMESYNC, 0.0),
    (ids::AUTOPILOT_VERSION, 0.0),
    (ids::HOME_POSITION, 0.5),
    (ids::EXTENDED_SYS_STATE, 2.0),
    (ids::ODOMETRY, 0.0),
    (ids::SIM_STATE, 0.0),
];

#[derive(Debug, Clone, Copy)]
struct Stream {
    id: u32,
    default_interval_s: Option<f64>,
    interval_s: Option<f64>,
    next_due: f64,
    sent: u64,
}

/// The streams of one link.
#[derive(Debug, Clone)]
pub struct Scheduler {
    streams: Vec<Stream>,
}

/// Result of a SET_MESSAGE_INTERVAL request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntervalResult {
    Accepted,
    /// Not a message this vehicle can stream.
    Unsupported,
    /// A negative interval other than -1, or NaN.
    Denied,
}

fn interval_of(hz: f64) -> Option<f64> {
    (hz > 0.0).then(|| 1.0 / hz)
}

impl Scheduler {
    pub fn new(defaults: &[(u32, f64)]) -> Scheduler {
        Scheduler {
            streams: defaults
                .iter()
                .map(|&(id, hz)| Stream {
                    id,
                    default_interval_s: interval_of(hz),
                    interval_s: interval_of(hz),
                    next_due: 0.0,
                    sent: 0,
                })
                .collect(),
        }
    }

    pub fn supports(&self, id: u32) -> bool {
        self.streams.iter().any(|s| s.id == id)
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 disables, 0 restores the
    /// default, > 0 is the interval in microseconds.
    pub fn set_interval_us(&mut self, t: f64, id: u32, interval_us: f64) -> IntervalResult {
        let Some(s) = self.streams.iter_mut().find(|s| s.id == id) else {
            return IntervalResult::Unsupported;
        };
        if !interval_us.is_finite() {
            return IntervalResult::Denied;
        }
        let us = interval_us.round();
        s.interval_s = if us == -1.0 {
            None
        } else if us == 0.0 {
            s.default_interval_s
        } else if us > 0.0 {
            Some(us * 1e-6)
        } else {
            return IntervalResult::Denied;
        };
        s.next_due = t;
        IntervalResult::Accepted
    }

    /// Interval in microseconds as MESSAGE_INTERVAL reports it (-1 off, 0 unknown id).
    pub fn interval_us(&self, id: u32) -> i32 {
        match self.streams.iter().find(|s| s.id == id) {
            Some(Stream { interval_s: Some(i), .. }) => (i * 1e6).round() as i32,
            Some(_) => -1,
            None => 0,
        }
    }

    /// Ids of the streams due at `t`, each advanced to its next slot.
    pub fn due(&mut self, t: f64, out: &mut Vec<u32>) {
        for s in &mut self.streams {
            let Some(iv) = s.interval_s else { continue };
            if t + 1e-9 >= s.next_due {
                out.push(s.id);
                s.sent += 1;
                // Keep the long-run rate exact; after a stall, do not burst.
                s.next_due += iv;
                if s.next_due < t {
                    s.next_due = t + iv;
                }
            }
        }
    }

    /// ArduPilot's REQUEST_DATA_STREAM: set every stream of a group (0 =
    /// all but HEARTBEAT) to `rate_hz`, or stop them.
    pub fn set_group_rate(&mut self, t: f64, group: &[u32], rate_hz: f64, start: bool) {
        for s in &mut self.streams {
            let in_group = if group.is_empty() {
                s.id != ids::HEARTBEAT
            } else {
                group.contains(&s.id)
            };
            if in_group {
                s.interval_s = if start { interval_of(rate_hz) } else { None };
                s.next_due = t;
            }
        }
    }

    /// Messages sent so far on stream `id`.
    pub fn sent(&self, id: u32) -> u64 {
        self.streams.iter().find(|s| s.id == id).map_or(0, |s| s.sent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(s: &mut Scheduler, id: u32, from: f64, to: f64, dt: f64) -> usize {
        let mut n = 0;
        let mut out = Vec::new();
        let mut t = from;
        while t < to {
            out.clear();
            s.due(t, &mut out);
            n += out.iter().filter(|i| **i == id).count();
            t += dt;
        }
        n
    }

    #[test]
    fn default_rates_hold_at_the_physics_tick() {
        let mut s = Scheduler::new(PX4_ONBOARD_DEFAULTS);
        // 10 s at 250 Hz.
        let n = count(&mut s.clone(), ids::HEARTBEAT, 0.0, 9.998, 0.004);
        assert_eq!(n, 10);
        let n = count(&mut s, ids::ATTITUDE, 0.0, 9.998, 0.004);
        assert!((999..=1001).contains(&n), "{n}");
        let n = count(&mut s.clone(), ids::AUTOPILOT_VERSION, 0.0, 10.0, 0.004);
        assert_eq!(n, 0, "on request only");
    }

    #[test]
    fn set_interval_changes_disables_and_restores() {
        let mut s = Scheduler::new(PX4_ONBOARD_DEFAULTS);
        assert_eq!(s.set_interval_us(0.0, ids::LOCAL_POSITION_NED, 100_000.0), IntervalResult::Accepted);
        assert_eq!(s.interval_us(ids::LOCAL_POSITION_NED), 100_000);
        let n = count(&mut s, ids::LOCAL_POSITION_NED, 0.0, 5.0, 0.004);
        assert!((49..=51).contains(&n), "{n}");
        s.set_interval_us(5.0, ids::LOCAL_POSITION_NED, -1.0);
        assert_eq!(s.interval_us(ids::LOCAL_POSITION_NED), -1);
        assert_eq!(count(&mut s, ids::LOCAL_POSITION_NED, 5.0, 7.0, 0.004), 0);
        s.set_interval_us(7.0, ids::LOCAL_POSITION_NED, 0.0);
        assert_eq!(s.interval_us(ids::LOCAL_POSITION_NED), 33_333);
        assert_eq!(s.set_interval_us(0.0, 9999, 1000.0), IntervalResult::Unsupported);
        assert_eq!(s.set_interval_us(0.0, ids::ATTITUDE, -5.0), IntervalResult::Denied);
        assert_eq!(s.set_interval_us(0.0, ids::ATTITUDE, f64::NAN), IntervalResult::Denied);
        assert_eq!(s.interval_us(9999), 0);
    }

    #[test]
    fn data_stream_groups() {
        let mut s = Scheduler::new(ARDUPILOT_DEFAULTS);
        s.set_group_rate(0.0, &[], 4.0, true);
        assert_eq!(s.interval_us(ids::ODOMETRY), 250_000);
        assert_eq!(s.interval_us(ids::HEARTBEAT), 1_000_000);
        s.set_group_rate(0.0, &[ids::ATTITUDE], 0.0, false);
        assert_eq!(s.interval_us(ids::ATTITUDE), -1);
        assert_eq!(s.interval_us(ids::ODOMETRY), 250_000);
    }

    #[test]
    fn a_stall_does_not_burst() {
        let mut s = Scheduler::new(&[(ids::ATTITUDE, 100.0)]);
        let mut out = Vec::new();
        s.due(0.0, &mut out);
        out.clear();
        s.due(1.0, &mut out);
        assert_eq!(out.len(), 1);
        out.clear();
        s.due(1.001, &mut out);
        assert!(out.is_empty());
    }
}
