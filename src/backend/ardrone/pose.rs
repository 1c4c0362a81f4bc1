//! The external pose stream: motion capture forwarded as MAVLink.
//!
//! The AR.Drone knows no position. Labs forward their motion-capture pose
//! the way PX4 and ArduPilot take it, as one of three MAVLink messages on
//! UDP; each becomes a [`PoseSample`] in NED (x north, y east, z down) with
//! a NED yaw, turned into the paper's frame by the vehicle.

use ::mavlink::dialects::common::MavMessage;

/// One external pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    /// The source's time stamp, us (0 when the source sends none).
    pub time_us: u64,
    pub p_ned: [f64; 3],
    pub yaw_ned: f64,
}

/// Yaw (rad, NED) of a quaternion `[w, x, y, z]` (FRD body to NED).
pub fn yaw_of_quaternion(q: [f32; 4]) -> f64 {
    let [w, x, y, z] = q.map(|v| v as f64);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// The pose a message carries: ATT_POS_MOCAP, VISION_POSITION_ESTIMATE or
/// ODOMETRY; `None` for any other message or a non-finite value.
pub fn pose_of(msg: &MavMessage) -> Option<PoseSample> {
    let s = match msg {
        MavMessage::ATT_POS_MOCAP(m) => PoseSample {
            time_us: m.time_usec,
            p_ned: [m.x as f64, m.y as f64, m.z as f64],
            yaw_ned: yaw_of_quaternion(m.q),
        },
        MavMessage::VISION_POSITION_ESTIMATE(m) => PoseSample {
            time_us: m.usec,
            p_ned: [m.x as f64, m.y as f64, m.z as f64],
            yaw_ned: m.yaw as f64,
        },
        MavMessage::ODOMETRY(m) => PoseSample {
            time_us: m.time_usec,
            p_ned: [m.x as f64, m.y as f64, m.z as f64],
            yaw_ned: yaw_of_quaternion(m.q),
        },
        _ => return None,
    };
    (s.p_ned.iter().all(|v| v.is_finite()) && s.yaw_ned.is_finite()).then_some(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::mavlink::dialects::common::*;

    #[test]
    fn the_three_pose_messages_decode_and_nan_is_refused() {
        // Yaw 90 deg (east) about z: q = (cos 45, 0, 0, sin 45).
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let mocap = MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
            time_usec: 5_000,
            q: [h, 0.0, 0.0, h],
            x: 1.0,
            y: 2.0,
            z: -1.5,
            ..Default::default()
        });
        let p = pose_of(&mocap).unwrap();
        assert_eq!(p.p_ned, [1.0, 2.0, -1.5]);
        assert!((p.yaw_ned - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        assert_eq!(p.time_us, 5_000);
        let vision = MavMessage::VISION_POSITION_ESTIMATE(VISION_POSITION_ESTIMATE_DATA {
            usec: 7,
            x: 0.5,
            yaw: -0.25,
            ..Default::default()
        });
        let v = pose_of(&vision).unwrap();
        assert_eq!((v.time_us, v.p_ned[0], v.yaw_ned), (7, 0.5, -0.25));
        let odom = MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: 9,
            q: [1.0, 0.0, 0.0, 0.0],
            z: -2.0,
            ..Default::default()
        });
        let o = pose_of(&odom).unwrap();
        assert_eq!((o.p_ned[2], o.yaw_ned), (-2.0, 0.0));
        let bad = MavMessage::VISION_POSITION_ESTIMATE(VISION_POSITION_ESTIMATE_DATA {
            x: f32::NAN,
            ..Default::default()
        });
        assert!(pose_of(&bad).is_none());
        assert!(pose_of(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())).is_none());
    }
}
