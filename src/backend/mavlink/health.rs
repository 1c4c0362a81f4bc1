//! What the autopilot's messages say about the flight's footing, beyond
//! its mode: whether its position can be flown on (the GNSS fix, the
//! estimator's own flags) and whether it has rebooted (its clock went
//! back, its HEARTBEAT came back after a silence with the vehicle
//! disarmed). Pure: every input comes with the instant it was seen.

use std::time::{Duration, Instant};

/// GPS_RAW_INT's `fix_type` from which a position is absolute (3D fix).
const FIX_3D: u8 = 3;
/// ESTIMATOR_STATUS flags: a relative or absolute horizontal position.
const ESTIMATOR_POS_HORIZ_REL: u16 = 8;
const ESTIMATOR_POS_HORIZ_ABS: u16 = 16;
/// A clock that goes back by more than this is a restart, not the jitter
/// between two messages' stamps.
const CLOCK_BACK_MS: u32 = 1000;
/// The shortest GNSS silence that counts as its loss; a slower stream
/// gets ten of its own intervals. A lossy link must not look like a lost
/// receiver: at 30 % loss and 5 Hz, ten messages in a row go missing once
/// in about 170 000 (in the bench's lossy flights, a limit of four
/// intervals tripped).
const GNSS_SILENCE_MIN: Duration = Duration::from_secs(2);
const GNSS_SILENCE_INTERVALS: u32 = 10;
/// MAV_STATE values: booting (BOOT) and up (STANDBY and later). UNINIT is
/// not a sign of a restart: PX4 sends it whenever it is disarmed and not
/// ready to arm, e.g. once it has disarmed itself after a landing.
const MAV_STATE_BOOT: u8 = 1;
const MAV_STATE_STANDBY: u8 = 3;
/// A HEARTBEAT silence after which a disarmed vehicle, armed before it,
/// is taken as rebooted (HEARTBEAT comes at 1 Hz).
const HEARTBEAT_SILENCE: Duration = Duration::from_secs(3);

/// What changed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum HealthNews {
    /// The position cannot be flown on now, and why.
    PositionInvalid(String),
    /// It can again.
    PositionValid,
    /// The autopilot restarted, and what showed it.
    Rebooted(String),
}

/// The tracker. The GNSS receiver's silence is judged when asked
/// ([`Health::position_problem`]): no message announces it.
#[derive(Debug, Clone, Default)]
pub(super) struct Health {
    /// A 3D fix has been seen: from then on, its loss matters (a vehicle
    /// flying on vision or motion capture never has one, and never loses it).
    had_fix: bool,
    /// The last GPS_RAW_INT with a 3D fix, and the usual interval between
    /// them (a running mean).
    last_fix: Option<Instant>,
    fix_interval: Option<Duration>,
    /// The fix type of the last GPS_RAW_INT, when it is below 3D.
    fix_lost: Option<u8>,
    /// The estimator's flags say it has no horizontal position.
    estimator_lost: bool,
    /// Whether `invalid_reason` was `Some` at the last news.
    reported_invalid: bool,
    last_clock_ms: Option<u32>,
    last_heartbeat: Option<Instant>,
    armed: bool,
    /// A HEARTBEAT has shown the system up (STANDBY or later).
    was_up: bool,
}

impl Health {
    /// GPS_RAW_INT's `fix_type`.
    pub(super) fn on_gnss(&mut self, fix_type: u8, at: Instant) -> Option<HealthNews> {
        if fix_type >= FIX_3D {
            self.had_fix = true;
            if let Some(gap) = self.last_fix.map(|t| at.saturating_duration_since(t)) {
                self.fix_interval = Some(match self.fix_interval {
                    Some(mean) => mean.mul_f64(0.9) + gap.mul_f64(0.1),
                    None => gap,
                });
            }
            self.last_fix = Some(at);
            self.fix_lost = None;
        } else if self.had_fix {
            self.fix_lost = Some(fix_type);
        }
        self.news()
    }

    /// ESTIMATOR_STATUS's `flags` (PX4).
    pub(super) fn on_estimator_flags(&mut self, flags: u16) -> Option<HealthNews> {
        self.estimator_lost = flags & (ESTIMATOR_POS_HORIZ_REL | ESTIMATOR_POS_HORIZ_ABS) == 0;
        self.news()
    }

    /// A message's `time_boot_ms`.
    pub(super) fn on_clock(&mut self, time_boot_ms: u32) -> Option<HealthNews> {
        let last = self.last_clock_ms.replace(time_boot_ms);
        let back = last?.checked_sub(time_boot_ms)?;
        // Within a minute of u32's wrap (49.7 days) it is the wrap.
        if back > CLOCK_BACK_MS && last? < u32::MAX - 60_000 {
            return Some(self.rebooted(format!("its clock went back from {} ms to {time_boot_ms} ms since boot", last?)));
        }
        None
    }

    /// A HEARTBEAT from the autopilot: armed or not, and its
    /// `system_status` (MAV_STATE: 0 UNINIT, 1 BOOT, 3 STANDBY, 4 ACTIVE...).
    pub(super) fn on_heartbeat(&mut self, armed: bool, system_status: u8, at: Instant) -> Option<HealthNews> {
        let silence = self.last_heartbeat.map(|t| at.saturating_duration_since(t));
        let was_armed = self.armed;
        self.last_heartbeat = Some(at);
        self.armed = armed;
        let booting = system_status == MAV_STATE_BOOT;
        if booting && self.was_up {
            // ArduCopter's first HEARTBEAT after a restart says BOOT (1.8 s
            // after the kill, before its clock shows anywhere); PX4's
            // restart shows in its clock going back.
            self.was_up = false;
            return Some(self.rebooted(format!("its HEARTBEAT says it is booting (system_status {system_status})")));
        }
        self.was_up |= system_status >= MAV_STATE_STANDBY;
        match silence {
            Some(s) if s >= HEARTBEAT_SILENCE && was_armed && !armed => Some(self.rebooted(format!(
                "its HEARTBEAT came back after {:.1} s of silence with the vehicle disarmed",
                s.as_secs_f64()
            ))),
            _ => None,
        }
    }

    /// The GNSS receiver, once it had a fix, sent none for ten of its
    /// usual intervals (at least [`GNSS_SILENCE_MIN`]): the autopilot may
    /// stop streaming it with the fix (PX4 streams GPS_RAW_INT on new data).
    fn gnss_silent(&self, now: Instant) -> Option<String> {
        let last = self.last_fix?;
        let limit = self
            .fix_interval
            .map_or(GNSS_SILENCE_MIN, |i| (i * GNSS_SILENCE_INTERVALS).max(GNSS_SILENCE_MIN));
        let quiet = now.saturating_duration_since(last);
        (self.fix_lost.is_none() && quiet > limit).then(|| format!("no GNSS fix reported for {:.1} s", quiet.as_secs_f64()))
    }

    /// Why the position cannot be flown on at `now`: the messages' word,
    /// or the GNSS receiver's silence.
    pub(super) fn position_problem(&self, now: Instant) -> Option<String> {
        self.invalid_reason().or_else(|| self.gnss_silent(now))
    }

    /// Why the position cannot be flown on, from the messages alone.
    pub(super) fn invalid_reason(&self) -> Option<String> {
        match (self.fix_lost, self.estimator_lost) {
            (Some(fix), _) => Some(format!("GNSS fix lost in flight (GPS_RAW_INT fix type {fix})")),
            (None, true) => Some("the estimator reports no horizontal position (ESTIMATOR_STATUS)".into()),
            (None, false) => None,
        }
    }

    fn news(&mut self) -> Option<HealthNews> {
        let reason = self.invalid_reason();
        match (reason, self.reported_invalid) {
            (Some(why), false) => {
                self.reported_invalid = true;
                Some(HealthNews::PositionInvalid(why))
            }
            (None, true) => {
                self.reported_invalid = false;
                Some(HealthNews::PositionValid)
            }
            _ => None,
        }
    }

    /// After a restart nothing said before holds: the fix, the flags and
    /// the clock start over.
    fn rebooted(&mut self, why: String) -> HealthNews {
        let (clock, heartbeat, armed, was_up) = (self.last_clock_ms, self.last_heartbeat, self.armed, self.was_up);
        *self = Health {
            last_clock_ms: clock,
            last_heartbeat: heartbeat,
            armed,
            was_up,
            ..Health::default()
        };
        HealthNews::Rebooted(why)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lost_fix_is_news_once_and_its_return_too() {
        let t = Instant::now();
        let mut h = Health::default();
        // No fix yet (on the ground, or indoors on vision): nothing lost.
        assert_eq!(h.on_gnss(0, t), None);
        assert_eq!(h.on_gnss(3, t), None);
        assert_eq!(h.on_gnss(6, t), None);
        let lost = h.on_gnss(1, t);
        assert!(
            matches!(&lost, Some(HealthNews::PositionInvalid(w)) if w.contains("fix type 1")),
            "{lost:?}"
        );
        assert_eq!(h.on_gnss(0, t), None, "reported once");
        assert_eq!(h.on_gnss(3, t), Some(HealthNews::PositionValid));
        assert_eq!(h.invalid_reason(), None);
    }

    #[test]
    fn the_estimators_flags_and_a_silent_receiver_invalidate_the_position() {
        let t = Instant::now();
        let mut h = Health::default();
        assert_eq!(h.on_estimator_flags(ESTIMATOR_POS_HORIZ_ABS | 1), None);
        assert!(matches!(h.on_estimator_flags(1 | 2), Some(HealthNews::PositionInvalid(_))));
        assert_eq!(h.on_estimator_flags(ESTIMATOR_POS_HORIZ_REL), Some(HealthNews::PositionValid));
        // A receiver never heard is never silent; one with a fix is, once it stops.
        assert_eq!(h.position_problem(t + Duration::from_secs(9)), None);
        h.on_gnss(3, t);
        assert_eq!(h.position_problem(t + Duration::from_millis(1_900)), None);
        let silent = h.position_problem(t + Duration::from_millis(2_100));
        assert!(silent.is_some_and(|w| w.contains("2.1 s")));
        // At 1 Hz, ten seconds are the limit.
        let mut slow = Health::default();
        for k in 0..5 {
            slow.on_gnss(3, t + Duration::from_secs(k));
        }
        assert_eq!(slow.position_problem(t + Duration::from_secs(13)), None);
        assert!(slow.position_problem(t + Duration::from_millis(14_100)).is_some());
    }

    #[test]
    fn a_clock_that_goes_back_is_a_reboot_and_jitter_or_the_wrap_is_not() {
        let mut h = Health::default();
        assert_eq!(h.on_clock(50_000), None);
        // ATTITUDE and LOCAL_POSITION_NED stamped a few ms apart, out of order.
        assert_eq!(h.on_clock(49_990), None);
        assert_eq!(h.on_clock(50_020), None);
        let r = h.on_clock(1_200);
        assert!(
            matches!(&r, Some(HealthNews::Rebooted(w)) if w.contains("50020 ms to 1200 ms")),
            "{r:?}"
        );
        assert_eq!(h.on_clock(1_230), None);
        // u32 milliseconds wrap after 49.7 days.
        let mut h = Health::default();
        h.on_clock(u32::MAX - 10);
        assert_eq!(h.on_clock(20), None);
    }

    #[test]
    fn a_heartbeat_back_disarmed_after_a_silence_is_a_reboot() {
        let t = Instant::now();
        let mut h = Health::default();
        h.on_heartbeat(true, 4, t);
        assert_eq!(h.on_heartbeat(true, 4, t + Duration::from_secs(1)), None);
        // A disarm while the link is up is the pilot's, not a reboot.
        assert_eq!(h.on_heartbeat(false, 3, t + Duration::from_secs(2)), None);
        h.on_heartbeat(true, 4, t + Duration::from_secs(3));
        // Armed after a silence (a link gap): no reboot either.
        assert_eq!(h.on_heartbeat(true, 4, t + Duration::from_secs(8)), None);
        let r = h.on_heartbeat(false, 3, t + Duration::from_secs(12));
        assert!(matches!(&r, Some(HealthNews::Rebooted(w)) if w.contains("4.0 s")), "{r:?}");
    }

    #[test]
    fn a_heartbeat_that_says_booting_after_one_that_was_up_is_a_reboot() {
        let t = Instant::now();
        let mut h = Health::default();
        // A start: UNINIT, BOOT, then STANDBY: nothing restarted.
        assert_eq!(h.on_heartbeat(false, 0, t), None);
        assert_eq!(h.on_heartbeat(false, 1, t), None);
        assert_eq!(h.on_heartbeat(false, 3, t), None);
        assert_eq!(h.on_heartbeat(true, 4, t), None);
        // 1.8 s later, BOOT: the restart, reported once.
        let r = h.on_heartbeat(false, 1, t + Duration::from_millis(1_800));
        assert!(matches!(&r, Some(HealthNews::Rebooted(w)) if w.contains("booting")), "{r:?}");
        assert_eq!(h.on_heartbeat(false, 1, t + Duration::from_millis(2_800)), None);
        assert_eq!(h.on_heartbeat(false, 3, t + Duration::from_millis(3_800)), None);
    }

    #[test]
    fn uninit_after_a_landing_is_not_a_reboot() {
        // PX4 SIH once it has disarmed itself on the ground: UNINIT (not
        // ready to arm) a second after STANDBY, no silence, its clock going on.
        let t = Instant::now();
        let mut h = Health::default();
        assert_eq!(h.on_heartbeat(true, 4, t), None);
        assert_eq!(h.on_heartbeat(false, 4, t + Duration::from_secs(1)), None);
        assert_eq!(h.on_heartbeat(false, 0, t + Duration::from_secs(2)), None);
        assert_eq!(h.on_heartbeat(false, 0, t + Duration::from_secs(3)), None);
    }

    #[test]
    fn after_a_reboot_the_fix_starts_over() {
        let t = Instant::now();
        let mut h = Health::default();
        h.on_gnss(3, t);
        h.on_clock(90_000);
        h.on_gnss(0, t);
        assert!(h.invalid_reason().is_some());
        assert!(matches!(h.on_clock(300), Some(HealthNews::Rebooted(_))));
        // The restarted autopilot has no fix yet: that is not a loss.
        assert_eq!(h.invalid_reason(), None);
        assert_eq!(h.on_gnss(0, t), None);
    }
}
