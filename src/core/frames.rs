//! Frame conventions and conversions.
//!
//! The paper works in a world frame with z **up** and yaw counter-clockwise
//! (ENU-like), and a body frame rotated by yaw only (FLU). MAVLink autopilots
//! report NED positions, FRD bodies and clockwise yaw from north. Every
//! conversion between the two lives here, so that no other module flips a
//! sign by hand.
//!
//! Mapping used (the standard ENU <-> NED swap):
//! `x_ned = y_enu`, `y_ned = x_enu`, `z_ned = -z_enu`, `yaw_ned = pi/2 - yaw_enu`.
//! Body: `x_frd = x_flu`, `y_frd = -y_flu`, `z_frd = -z_flu`, yaw rate negated.

use nalgebra::{Matrix4, Vector4};
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// A value for every axis, or one per axis `[x, y, z, yaw]`, as a file gives
/// it (`0.2` or `[0.2, 0.2, 0.0, 0.35]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PerAxis {
    All(f64),
    Each([f64; 4]),
}

impl Default for PerAxis {
    fn default() -> Self {
        PerAxis::All(0.0)
    }
}

impl PerAxis {
    pub fn axes(&self) -> [f64; 4] {
        match *self {
            PerAxis::All(v) => [v; 4],
            PerAxis::Each(v) => v,
        }
    }

    /// `deserialize_with` for an `[f64; 4]` field a file may give as one
    /// value or four.
    pub fn deserialize_axes<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 4], D::Error> {
        PerAxis::deserialize(d)
            .map(|p| p.axes())
            .map_err(|_| serde::de::Error::custom("expected one number (every axis) or four [x, y, z, yaw]"))
    }
}

/// Pose `[x, y, z, psi]` or velocity `[vx, vy, vz, psidot]` as a 4-vector.
pub type Vec4 = Vector4<f64>;

/// Wraps an angle to `(-pi, pi]`.
#[inline]
pub fn wrap_pi(a: f64) -> f64 {
    if !a.is_finite() {
        return a;
    }
    if a > -PI && a <= PI {
        return a;
    }
    let w = a.rem_euclid(TAU); // [0, 2pi)
    if w > PI {
        w - TAU
    } else {
        w
    }
}

/// The paper's `F(psi)` (eq. 1): body velocity -> world velocity.
#[inline]
pub fn f_matrix(psi: f64) -> Matrix4<f64> {
    let (s, c) = psi.sin_cos();
    Matrix4::new(
        c, -s, 0.0, 0.0, //
        s, c, 0.0, 0.0, //
        0.0, 0.0, 1.0, 0.0, //
        0.0, 0.0, 0.0, 1.0,
    )
}

/// `F(psi)^-1 = F(-psi) = F(psi)^T`: world velocity -> body velocity.
#[inline]
pub fn f_inverse(psi: f64) -> Matrix4<f64> {
    f_matrix(psi).transpose()
}

/// `F(psi) v` without building the matrix (hot path).
#[inline]
pub fn body_to_world(psi: f64, v_body: &Vec4) -> Vec4 {
    let (s, c) = psi.sin_cos();
    rotate(s, c, v_body)
}

/// `F(psi)^-1 v` without building the matrix (hot path).
#[inline]
pub fn world_to_body(psi: f64, v_world: &Vec4) -> Vec4 {
    let (s, c) = psi.sin_cos();
    rotate(-s, c, v_world)
}

#[inline]
fn rotate(s: f64, c: f64, v: &Vec4) -> Vec4 {
    Vec4::new(c * v[0] - s * v[1], s * v[0] + c * v[1], v[2], v[3])
}

/// ENU position -> NED position (`[north, east, down]`).
#[inline]
pub fn enu_to_ned(p: [f64; 3]) -> [f64; 3] {
    [p[1], p[0], -p[2]]
}

/// NED position -> ENU position. The swap is its own inverse up to the sign of z.
#[inline]
pub fn ned_to_enu(p: [f64; 3]) -> [f64; 3] {
    [p[1], p[0], -p[2]]
}

/// ENU yaw (CCW from east) -> NED yaw (CW from north), wrapped to (-pi, pi].
#[inline]
pub fn yaw_enu_to_ned(yaw: f64) -> f64 {
    wrap_pi(FRAC_PI_2 - yaw)
}

/// NED yaw -> ENU yaw, wrapped to (-pi, pi].
#[inline]
pub fn yaw_ned_to_enu(yaw: f64) -> f64 {
    wrap_pi(FRAC_PI_2 - yaw)
}

/// Body FLU vector -> body FRD vector (also works FRD -> FLU).
#[inline]
pub fn flu_to_frd(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// Body FRD vector -> body FLU vector.
#[inline]
pub fn frd_to_flu(v: [f64; 3]) -> [f64; 3] {
    flu_to_frd(v)
}

/// Paper pose `[x, y, z, psi]` (ENU) from a NED position and NED yaw.
#[inline]
pub fn pose_from_ned(p_ned: [f64; 3], yaw_ned: f64) -> Vec4 {
    let p = ned_to_enu(p_ned);
    Vec4::new(p[0], p[1], p[2], yaw_ned_to_enu(yaw_ned))
}

/// Paper body velocity `[vx_b, vy_b, vz, psidot]` from a NED world velocity
/// and the NED yaw rate, at paper yaw `psi`.
#[inline]
pub fn body_velocity_from_ned(v_ned: [f64; 3], yaw_rate_ned: f64, psi: f64) -> Vec4 {
    let v = ned_to_enu(v_ned);
    world_to_body(psi, &Vec4::new(v[0], v[1], v[2], -yaw_rate_ned))
}

/// NED world velocity and NED yaw rate from a paper body velocity at yaw `psi`.
#[inline]
pub fn body_velocity_to_ned(v_body: &Vec4, psi: f64) -> ([f64; 3], f64) {
    let w = body_to_world(psi, v_body);
    (enu_to_ned([w[0], w[1], w[2]]), -w[3])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn wrap_keeps_range_and_angle() {
        for k in -50..=50 {
            let a = k as f64 * 0.37;
            let w = wrap_pi(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            let turns = (a - w) / TAU;
            assert!((turns - turns.round()).abs() < 1e-9, "{a} -> {w}");
        }
        assert_eq!(wrap_pi(PI), PI);
        assert!(close(wrap_pi(-PI), PI));
        assert!(close(wrap_pi(3.0 * PI), PI));
    }

    #[test]
    fn f_inverse_is_inverse() {
        for k in 0..20 {
            let psi = -3.0 + k as f64 * 0.31;
            let prod = f_matrix(psi) * f_inverse(psi);
            assert!((prod - Matrix4::identity()).norm() < 1e-12);
            let v = Vec4::new(0.3, -1.2, 0.5, 0.1);
            let w = body_to_world(psi, &v);
            assert!((w - f_matrix(psi) * v).norm() < 1e-12);
            assert!((world_to_body(psi, &w) - v).norm() < 1e-12);
        }
    }

    #[test]
    fn enu_ned_positions_round_trip_and_axes() {
        // East 1 m, north 2 m, up 3 m.
        let ned = enu_to_ned([1.0, 2.0, 3.0]);
        assert_eq!(ned, [2.0, 1.0, -3.0]);
        assert_eq!(ned_to_enu(ned), [1.0, 2.0, 3.0]);
    }

    #[test]
    fn yaw_conventions() {
        // Facing north: ENU yaw pi/2, NED yaw 0. Facing east: ENU 0, NED pi/2.
        assert!(close(yaw_enu_to_ned(FRAC_PI_2), 0.0));
        assert!(close(yaw_enu_to_ned(0.0), FRAC_PI_2));
        for k in -20..20 {
            let y = k as f64 * 0.29;
            assert!(close(wrap_pi(yaw_ned_to_enu(yaw_enu_to_ned(y)) - y), 0.0));
        }
    }

    #[test]
    fn body_frames_round_trip() {
        let v = [0.5, 0.25, -1.0];
        assert_eq!(frd_to_flu(flu_to_frd(v)), v);
        assert_eq!(flu_to_frd(v), [0.5, -0.25, 1.0]);
    }

    #[test]
    fn velocity_ned_round_trip() {
        for k in 0..16 {
            let psi = wrap_pi(k as f64 * 0.5);
            let vb = Vec4::new(0.7, -0.2, 0.4, 0.3);
            let (vn, r) = body_velocity_to_ned(&vb, psi);
            let back = body_velocity_from_ned(vn, r, psi);
            assert!((back - vb).norm() < 1e-12);
        }
        // Moving forward while facing north (ENU yaw pi/2) is +north in NED.
        let (vn, r) = body_velocity_to_ned(&Vec4::new(1.0, 0.0, 1.0, 0.5), FRAC_PI_2);
        assert!(close(vn[0], 1.0) && close(vn[1], 0.0) && close(vn[2], -1.0));
        assert!(close(r, -0.5));
    }

    #[test]
    fn pose_from_ned_matches_parts() {
        let p = pose_from_ned([2.0, 1.0, -3.0], 0.0);
        assert!((p - Vec4::new(1.0, 2.0, 3.0, FRAC_PI_2)).norm() < 1e-12);
    }
}
