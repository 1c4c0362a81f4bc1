//! The paper's body-frame command as SET_POSITION_TARGET_LOCAL_NED fields.

use crate::backend::SetpointExtras;
use crate::config::companion::SetpointFrame;
use crate::core::frames::{body_velocity_to_ned, flu_to_frd, world_to_body, Vec4};

/// A position target in NED (m) and its yaw (rad, NED).
pub type PositionTargetNed = ([f64; 3], f64);

/// Body velocity command (FLU, m/s and rad/s) to the setpoint's fields in
/// `frame`: `([vx, vy, vz], yaw_rate)` in NED (LOCAL_NED) or FRD (BODY_NED).
pub fn setpoint_fields(frame: SetpointFrame, v_body: &Vec4, psi: f64) -> ([f64; 3], f64) {
    match frame {
        SetpointFrame::LocalNed => body_velocity_to_ned(v_body, psi),
        SetpointFrame::BodyNed => {
            let (_, yaw_rate) = body_velocity_to_ned(&Vec4::new(0.0, 0.0, 0.0, v_body[3]), psi);
            (flu_to_frd([v_body[0], v_body[1], v_body[2]]), yaw_rate)
        }
    }
}

/// The setpoint's acceleration fields in `frame` and, in LOCAL_NED only,
/// its position (NED) and yaw; anything non-finite is left out.
pub fn extras_fields(extras: &SetpointExtras, frame: SetpointFrame, psi: f64) -> (Option<[f64; 3]>, Option<PositionTargetNed>) {
    let acc = extras.acc_world.and_then(|a| {
        let body = world_to_body(psi, &Vec4::new(a[0], a[1], a[2], 0.0));
        let (f, _) = setpoint_fields(frame, &body, psi);
        f.iter().all(|x| x.is_finite()).then_some(f)
    });
    let position = match (frame, extras.position) {
        (SetpointFrame::LocalNed, Some(p)) if p.iter().all(|x| x.is_finite()) => Some((
            crate::core::frames::enu_to_ned([p[0], p[1], p[2]]),
            crate::core::frames::yaw_enu_to_ned(p[3]),
        )),
        _ => None,
    };
    (acc, position)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn setpoint_fields_go_through_the_frame_module() {
        // Facing north (psi = pi/2), forward 1 m/s, left 0.5, up 0.2, CCW yaw 0.1.
        let v = Vec4::new(1.0, 0.5, 0.2, 0.1);
        let psi = std::f64::consts::FRAC_PI_2;
        let (ned, yr) = setpoint_fields(SetpointFrame::LocalNed, &v, psi);
        // Forward = north, left = west (-east), up = -down; CCW = negative NED rate.
        assert!((ned[0] - 1.0).abs() < 1e-12 && (ned[1] + 0.5).abs() < 1e-12 && (ned[2] + 0.2).abs() < 1e-12);
        assert!((yr + 0.1).abs() < 1e-12);
        let (frd, yr) = setpoint_fields(SetpointFrame::BodyNed, &v, psi);
        assert_eq!(frd, [1.0, -0.5, -0.2]);
        assert!((yr + 0.1).abs() < 1e-12);
    }

    #[test]
    fn extras_keep_finite_values_and_position_only_in_local_ned() {
        let x = SetpointExtras {
            acc_world: Some([1.0, 0.0, 0.0]),
            position: Some(Vec4::new(1.0, 2.0, 3.0, 0.0)),
        };
        let (acc, pos) = extras_fields(&x, SetpointFrame::LocalNed, 0.3);
        // East 1 m/s^2 is NED (0, 1, 0).
        let a = acc.unwrap();
        assert!(a[0].abs() < 1e-12 && (a[1] - 1.0).abs() < 1e-12 && a[2].abs() < 1e-12);
        assert_eq!(pos.unwrap().0, [2.0, 1.0, -3.0]);
        assert!(extras_fields(&x, SetpointFrame::BodyNed, 0.3).1.is_none());
        let bad = SetpointExtras {
            acc_world: Some([f64::NAN, 0.0, 0.0]),
            position: Some(Vec4::new(f64::INFINITY, 0.0, 0.0, 0.0)),
        };
        assert_eq!(extras_fields(&bad, SetpointFrame::LocalNed, 0.0), (None, None));
    }
}
