//! The simulator's ground truth for the bridge: which message carries it
//! on each autopilot, and its alignment with a state. The decoding and the
//! projection into the local frame are the codec's (`codec::truth`).
//!
//! Measured on the firmware of `../shared/autopilots`: PX4 SIH accepts
//! MAV_CMD_SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION on the offboard
//! link (no shell `mavlink stream` needed) and stamps `time_usec` 0, so
//! the truth is aligned with a state by arrival.

use crate::backend::Truth;
pub use crate::codec::truth::*;
use crate::config::companion::AutopilotKind;
use crate::core::frames::Vec4;
use std::time::Instant;

/// Truth older or newer than this beside a state is not aligned with it
/// (a stream that stopped, a burst after a stall): several periods of the
/// slowest rate asked for.
pub const MAX_ALIGN_S: f64 = 0.25;

/// The message that carries the simulator's truth on `kind`, and its name.
pub fn truth_message(kind: AutopilotKind) -> (u32, &'static str) {
    match kind {
        AutopilotKind::Px4 => (HIL_STATE_QUATERNION_ID, "HIL_STATE_QUATERNION"),
        AutopilotKind::ArduPilot => (SIM_STATE_ID, "SIM_STATE"),
    }
}

/// `fix` placed from `origin` as the seam's [`Truth`], arrived at `arrival`.
pub fn place(fix: &GeoFix, origin: &GeoOrigin, arrival: Instant, seq: u64) -> Option<Truth> {
    let (pose, vel_world) = fix.local(origin)?;
    Some(Truth {
        pose,
        vel_world,
        arrival,
        seq,
    })
}

impl Truth {
    /// The truth's pose at `at` (a state's arrival), moved along its
    /// velocity by the time between the two arrivals: at 2 m/s a 30 Hz
    /// stream is up to 7 cm behind otherwise. `None` when they are more
    /// than [`MAX_ALIGN_S`] apart.
    pub fn pose_at(&self, at: Instant) -> Option<Vec4> {
        let dt = if at >= self.arrival {
            (at - self.arrival).as_secs_f64()
        } else {
            -(self.arrival - at).as_secs_f64()
        };
        if dt.abs() > MAX_ALIGN_S {
            return None;
        }
        let mut p = self.pose;
        for i in 0..3 {
            p[i] += self.vel_world[i] * dt;
        }
        Some(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn the_truth_is_moved_to_the_state_arrival_and_refused_when_far() {
        let t0 = Instant::now();
        let t = Truth {
            pose: Vec4::new(1.0, 2.0, 3.0, 0.5),
            vel_world: [2.0, -1.0, 0.0],
            arrival: t0,
            seq: 1,
        };
        let later = t.pose_at(t0 + Duration::from_millis(20)).unwrap();
        assert!((later - Vec4::new(1.04, 1.98, 3.0, 0.5)).norm() < 1e-9, "{later}");
        let earlier = t.pose_at(t0.checked_sub(Duration::from_millis(10)).unwrap_or(t0)).unwrap();
        assert!(earlier[0] <= 1.0);
        assert!(t.pose_at(t0 + Duration::from_millis(300)).is_none());
    }
}
