//! The last checks before a setpoint leaves: the geofence and finiteness.
//! Pure functions of the command and the state.

use crate::config::companion::Geofence;
use crate::core::frames::Vec4;

/// Clamp a world (ENU) velocity command `v` so that the predicted position
/// `p + v_meas * brake_s + v * lookahead_s` stays in the box: the braking
/// term is how far the vehicle still travels while its velocity loop
/// follows the new setpoint, without it a fast vehicle overshoots the wall
/// by tens of centimetres. Outside the box the command points back in.
/// Returns whether it changed.
pub fn geofence_clamp(fence: &Geofence, p: &Vec4, v_meas: &Vec4, v: &mut Vec4) -> bool {
    let mut changed = false;
    let l = fence.lookahead_s;
    for i in 0..3 {
        let coast = p[i] + v_meas[i] * fence.brake_s;
        let hi = (fence.max[i] - coast) / l;
        let lo = (fence.min[i] - coast) / l;
        let c = v[i].clamp(lo.min(hi), hi.max(lo));
        if c != v[i] {
            v[i] = c;
            changed = true;
        }
    }
    changed
}

/// The setpoint itself when every value is finite, else zero velocity
/// (and `false`): no NaN or Inf ever reaches the autopilot.
pub fn finite_or_zero(v: [f64; 3], yaw_rate: f64) -> ([f64; 3], f64, bool) {
    if v.iter().all(|x| x.is_finite()) && yaw_rate.is_finite() {
        (v, yaw_rate, true)
    } else {
        ([0.0; 3], 0.0, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fence() -> Geofence {
        Geofence {
            min: [-1.0, -1.0, 0.0],
            max: [1.0, 1.0, 2.0],
            lookahead_s: 0.5,
            brake_s: 0.0,
        }
    }

    #[test]
    fn geofence_keeps_the_prediction_inside_and_pushes_back_from_outside() {
        let f = fence();
        // Inside, slow: untouched.
        let still = Vec4::zeros();
        let mut v = Vec4::new(0.5, -0.5, 0.2, 0.3);
        assert!(!geofence_clamp(&f, &Vec4::new(0.0, 0.0, 1.0, 0.0), &still, &mut v));
        // Heading for the wall: clamped so p + v L lands on it.
        let p = Vec4::new(0.8, 0.0, 1.0, 0.0);
        let mut v = Vec4::new(3.0, 0.0, 0.0, 0.3);
        assert!(geofence_clamp(&f, &p, &still, &mut v));
        assert!((p[0] + v[0] * 0.5 - 1.0).abs() < 1e-12);
        assert_eq!(v[3], 0.3, "yaw rate is not fenced");
        // Outside: the velocity points back in.
        let p = Vec4::new(1.5, -2.0, 2.5, 0.0);
        let mut v = Vec4::new(1.0, -1.0, 1.0, 0.0);
        geofence_clamp(&f, &p, &still, &mut v);
        assert!(v[0] < 0.0 && v[1] > 0.0 && v[2] < 0.0, "{v}");
        // Moving fast towards the wall: braking starts before the wall is near.
        let braking = Geofence { brake_s: 0.6, ..f };
        let mut v = Vec4::new(2.0, 0.0, 0.0, 0.0);
        assert!(geofence_clamp(
            &braking,
            &Vec4::new(0.0, 0.0, 1.0, 0.0),
            &Vec4::new(2.0, 0.0, 0.0, 0.0),
            &mut v
        ));
        assert!(v[0] < 0.0, "{v}");
        // Property: for any p inside and any v, the prediction stays inside.
        let mut x: u64 = 7;
        let mut r = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % 10_000) as f64 / 10_000.0
        };
        let f = Geofence { brake_s: 0.6, ..f };
        for _ in 0..10_000 {
            let p = Vec4::new(r() * 2.0 - 1.0, r() * 2.0 - 1.0, r() * 2.0, 0.0);
            let vm = Vec4::new(r() * 6.0 - 3.0, r() * 6.0 - 3.0, r() * 6.0 - 3.0, 0.0);
            let mut v = Vec4::new(r() * 20.0 - 10.0, r() * 20.0 - 10.0, r() * 20.0 - 10.0, 0.0);
            geofence_clamp(&f, &p, &vm, &mut v);
            for i in 0..3 {
                let q = p[i] + vm[i] * 0.6 + v[i] * 0.5;
                assert!(q >= f.min[i] - 1e-9 && q <= f.max[i] + 1e-9);
            }
        }
    }

    #[test]
    fn non_finite_setpoints_become_zero() {
        assert_eq!(finite_or_zero([1.0, -2.0, 0.5], 0.1), ([1.0, -2.0, 0.5], 0.1, true));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(finite_or_zero([1.0, bad, 0.5], 0.1), ([0.0; 3], 0.0, false));
            assert_eq!(finite_or_zero([1.0, 2.0, 0.5], bad), ([0.0; 3], 0.0, false));
        }
    }
}
