//! SET_POSITION_TARGET_LOCAL_NED's type_mask bits and the setpoint messages
//! built with them.

use super::client::MavClient;
use crate::config::companion::SetpointFrame;
use ::mavlink::dialects::common::*;

/// Velocity + yaw rate: position, acceleration and yaw bits set (ignored).
pub const VELOCITY_YAW_RATE_MASK: u16 = 0x05C7;

/// type_mask bits that ignore the position, the acceleration, the yaw and the yaw rate.
pub const POSITION_IGNORE: u16 = 0x0007;
pub const ACCELERATION_IGNORE: u16 = 0x01C0;
pub const YAW_IGNORE: u16 = 0x0400;
pub const YAW_RATE_IGNORE: u16 = 0x0800;

impl MavClient {
    /// A velocity + yaw-rate setpoint (type_mask 0x05C7) in `frame`.
    pub fn velocity_setpoint(&self, frame: SetpointFrame, v: [f64; 3], yaw_rate: f64, time_boot_ms: u32) -> MavMessage {
        self.setpoint(frame, v, yaw_rate, None, None, time_boot_ms)
    }

    /// A velocity setpoint with, optionally, an acceleration feed-forward
    /// (type_mask 0x0407) and a position + yaw target instead of the yaw
    /// rate (0x0800, or 0x09C0 without acceleration).
    pub fn setpoint(
        &self,
        frame: SetpointFrame,
        v: [f64; 3],
        yaw_rate: f64,
        acc: Option<[f64; 3]>,
        position: Option<([f64; 3], f64)>,
        time_boot_ms: u32,
    ) -> MavMessage {
        let mut mask = VELOCITY_YAW_RATE_MASK;
        let a = acc.unwrap_or([0.0; 3]);
        if acc.is_some() {
            mask &= !ACCELERATION_IGNORE;
        }
        let (p, yaw) = position.unwrap_or(([0.0; 3], 0.0));
        if position.is_some() {
            mask &= !(POSITION_IGNORE | YAW_IGNORE);
            mask |= YAW_RATE_IGNORE;
        }
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms,
            x: p[0] as f32,
            y: p[1] as f32,
            z: p[2] as f32,
            vx: v[0] as f32,
            vy: v[1] as f32,
            vz: v[2] as f32,
            afx: a[0] as f32,
            afy: a[1] as f32,
            afz: a[2] as f32,
            yaw: yaw as f32,
            yaw_rate: if position.is_some() { 0.0 } else { yaw_rate as f32 },
            type_mask: PositionTargetTypemask::from_bits_truncate(mask),
            target_system: self.target_system(),
            target_component: self.cfg.component_id,
            coordinate_frame: match frame {
                SetpointFrame::LocalNed => MavFrame::MAV_FRAME_LOCAL_NED,
                // Frame 8, the number PX4 and ArduPilot take for body velocity.
                #[allow(deprecated)]
                SetpointFrame::BodyNed => MavFrame::MAV_FRAME_BODY_NED,
            },
        })
    }
}
