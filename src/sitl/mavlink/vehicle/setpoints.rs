//! SET_POSITION_TARGET_LOCAL_NED: the frame and type mask checked, NED/FRD
//! turned into the paper frame, and the target handed to the vehicle.

use super::replies::statustext;
use super::Vehicle;
use crate::core::frames::{body_to_world, body_velocity_from_ned, frd_to_flu, ned_to_enu, yaw_ned_to_enu, Vec4};
use crate::sitl::sim_vehicle::Target;
use crate::sitl::AutopilotKind;
use mavlink::dialects::common::*;

impl Vehicle {
    pub(super) fn setpoint(&mut self, t: f64, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA, out: &mut Vec<MavMessage>) {
        use MavFrame::*;
        if self.sim.ignores_setpoints_in_this_mode() {
            self.stats.setpoints_wrong_mode += 1;
            return;
        }
        // PX4's mavlink receiver drops external setpoints unless MAV_FWDEXTSP = 1.
        let flavour = self.sim.flavour();
        if flavour == AutopilotKind::Px4 && self.sim.params().get("MAV_FWDEXTSP") != 1.0 {
            self.stats.setpoints_not_forwarded += 1;
            return;
        }
        let frame = sp.coordinate_frame;
        let frame_ok = match flavour {
            AutopilotKind::Px4 => matches!(frame, MAV_FRAME_LOCAL_NED | MAV_FRAME_BODY_NED),
            AutopilotKind::ArduPilot => matches!(
                frame,
                MAV_FRAME_LOCAL_NED | MAV_FRAME_LOCAL_OFFSET_NED | MAV_FRAME_BODY_NED | MAV_FRAME_BODY_OFFSET_NED
            ),
        };
        if !frame_ok {
            self.stats.setpoints_bad_frame += 1;
            out.push(statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("SET_POSITION_TARGET_LOCAL_NED: frame {} unsupported", frame as u32),
            ));
            return;
        }
        let mask = sp.type_mask.bits();
        let used = |bit: u16| mask & bit == 0;
        let pos_used = [used(1), used(2), used(4)];
        let mut vel_used = [used(8), used(16), used(32)];
        let acc_used = used(64) || used(128) || used(256);
        let yaw_used = used(1024);
        let rate_used = used(2048);
        let body = matches!(frame, MAV_FRAME_BODY_NED | MAV_FRAME_BODY_OFFSET_NED);
        if flavour == AutopilotKind::Px4 && body && vel_used.iter().any(|u| !u) {
            // PX4 rotates the whole body velocity or none of it.
            vel_used = [false; 3];
        }
        let pos_raw = [sp.x, sp.y, sp.z];
        let vel_raw = [sp.vx, sp.vy, sp.vz];
        let finite = (0..3).all(|i| (!pos_used[i] || pos_raw[i].is_finite()) && (!vel_used[i] || vel_raw[i].is_finite()))
            && (!yaw_used || sp.yaw.is_finite())
            && (!rate_used || sp.yaw_rate.is_finite())
            && (!acc_used || (sp.afx.is_finite() && sp.afy.is_finite() && sp.afz.is_finite()));
        let any_motion = pos_used.iter().chain(vel_used.iter()).any(|u| *u);
        if !finite || !any_motion {
            // NaN never reaches the plant; yaw-only or acceleration-only is not a setpoint here.
            self.stats.setpoints_invalid += 1;
            tracing::debug!(mask, finite, "setpoint ignored");
            return;
        }
        let s = self.sim.truth();
        let psi = s.pose[3];
        let pick = |used: [bool; 3], raw: [f32; 3]| -> [Option<f64>; 3] { std::array::from_fn(|i| used[i].then_some(raw[i] as f64)) };
        let pos_in = pick(pos_used, pos_raw);
        let vel_in = pick(vel_used, vel_raw);
        let acc_in = pick([acc_used; 3], [sp.afx, sp.afy, sp.afz]);
        let (pos, vel, acc) = if body {
            // Body FRD -> FLU -> ENU world by the heading (attitude is yaw-only here).
            let rot = |v: [Option<f64>; 3]| -> [Option<f64>; 3] {
                let b = frd_to_flu(v.map(|x| x.unwrap_or(0.0)));
                let w = body_to_world(psi, &Vec4::new(b[0], b[1], b[2], 0.0));
                // Forward and right mix into north and east: either makes both.
                let xy = v[0].is_some() || v[1].is_some();
                [xy.then_some(w[0]), xy.then_some(w[1]), v[2].map(|_| w[2])]
            };
            let dp = rot(pos_in);
            let pos = std::array::from_fn(|i| dp[i].map(|d| s.pose[i] + d));
            (pos, rot(vel_in), rot(acc_in))
        } else {
            let p = enu_from_ned_axes(pos_in);
            let pos = if frame == MAV_FRAME_LOCAL_OFFSET_NED {
                std::array::from_fn(|i| p[i].map(|d| s.pose[i] + d))
            } else {
                p
            };
            (pos, enu_from_ned_axes(vel_in), enu_from_ned_axes(acc_in))
        };
        let yaw = yaw_used.then(|| yaw_ned_to_enu(sp.yaw as f64));
        let yaw_rate = rate_used.then(|| body_velocity_from_ned([0.0; 3], sp.yaw_rate as f64, 0.0)[3]);
        self.sim.set_target(
            t,
            Target {
                pos,
                vel,
                acc,
                yaw,
                yaw_rate,
            },
        );
        self.stats.setpoints_accepted += 1;
    }
}

/// ENU index of each NED axis, derived from the frame module (not by hand).
pub(super) fn enu_from_ned_axes(v: [Option<f64>; 3]) -> [Option<f64>; 3] {
    let vals = ned_to_enu(v.map(|x| x.unwrap_or(0.0)));
    let flags = ned_to_enu([1.0, 2.0, 3.0]).map(|i| v[i.abs() as usize - 1].is_some());
    std::array::from_fn(|i| flags[i].then_some(vals[i]))
}
