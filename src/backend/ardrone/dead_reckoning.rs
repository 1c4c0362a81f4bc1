//! Pose from navdata alone, for a lab without motion capture: the drone's
//! body velocity (its optical-flow and inertial estimate) rotated by its yaw
//! and integrated, the altitude from its ultrasound, the yaw its own.
//!
//! Pure: the caller passes each sample's time. The horizontal position
//! drifts without bound (every velocity error is integrated), which is why
//! the backend says so when it starts and why a pose stream is preferred.

use crate::codec::ardrone::navdata::PaperDemo;
use crate::core::frames::{wrap_pi, Vec4};
use crate::core::model::VehicleState;

/// Longest gap integrated across (s): a longer one means lost navdata, and
/// integrating the last velocity over it would only add error.
pub const MAX_GAP_S: f64 = 0.5;

/// Integrates navdata into a paper-frame pose (ENU, yaw CCW).
#[derive(Debug, Clone, Default)]
pub struct DeadReckoner {
    /// x, y, and the time and (yaw, world velocity) of the previous sample.
    xy: [f64; 2],
    previous: Option<(f64, f64, [f64; 2])>,
    gaps: u64,
}

impl DeadReckoner {
    /// Starts at x = y = 0 (where the drone was when navdata began).
    pub fn new() -> DeadReckoner {
        DeadReckoner::default()
    }

    /// Gaps longer than [`MAX_GAP_S`] skipped so far.
    pub fn gaps(&self) -> u64 {
        self.gaps
    }

    /// One navdata sample at `t_s`; `None` for a sample out of time order
    /// (its time is not after the previous one).
    pub fn update(&mut self, t_s: f64, d: &PaperDemo) -> Option<VehicleState> {
        let finite = [t_s, d.psi_rad, d.altitude_m].iter().chain(&d.vel_body_mps).all(|v| v.is_finite());
        if !finite {
            return None;
        }
        let psi = d.psi_rad;
        let (s, c) = psi.sin_cos();
        let [vx, vy, vz] = d.vel_body_mps;
        let world = [c * vx - s * vy, s * vx + c * vy];
        let mut yaw_rate = 0.0;
        match self.previous {
            Some((t0, _, _)) if t_s <= t0 => return None,
            Some((t0, psi0, w0)) if t_s - t0 <= MAX_GAP_S => {
                let dt = t_s - t0;
                // Trapezoid: the velocity is sampled, the path between is not.
                self.xy[0] += 0.5 * (w0[0] + world[0]) * dt;
                self.xy[1] += 0.5 * (w0[1] + world[1]) * dt;
                yaw_rate = wrap_pi(psi - psi0) / dt;
            }
            Some(_) => self.gaps += 1,
            None => {}
        }
        self.previous = Some((t_s, psi, world));
        let state = VehicleState {
            pose: Vec4::new(self.xy[0], self.xy[1], d.altitude_m, psi),
            vel_body: Vec4::new(vx, vy, vz, yaw_rate),
        };
        state.is_finite().then_some(state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo(psi: f64, v: [f64; 3], alt: f64) -> PaperDemo {
        PaperDemo {
            altitude_m: alt,
            psi_rad: psi,
            vel_body_mps: v,
            phi_rad: 0.0,
            theta_rad: 0.0,
        }
    }

    #[test]
    fn straight_flight_integrates_the_velocity_in_the_world_frame() {
        let mut dr = DeadReckoner::new();
        let north = std::f64::consts::FRAC_PI_2;
        let mut last = None;
        for k in 0..=100 {
            last = dr.update(k as f64 * 0.01, &demo(north, [1.0, 0.0, 0.0], 1.2));
        }
        let s = last.unwrap();
        assert!((s.pose[0]).abs() < 1e-9 && (s.pose[1] - 1.0).abs() < 1e-9, "{}", s.pose);
        assert_eq!(s.pose[2], 1.2);
        assert_eq!(s.pose[3], north);
    }

    #[test]
    fn turning_at_constant_speed_closes_the_circle() {
        // 1 m/s forward, 1 rad/s yaw: a circle of radius 1 in 2 pi s.
        let mut dr = DeadReckoner::new();
        let n = 2000;
        let period = std::f64::consts::TAU;
        let mut last = None;
        for k in 0..=n {
            let t = k as f64 * period / n as f64;
            last = dr.update(t, &demo(wrap_pi(t), [1.0, 0.0, 0.0], 1.0));
        }
        let s = last.unwrap();
        assert!(s.pose.xy().norm() < 1e-3, "back where it started: {}", s.pose);
        assert!((s.vel_body[3] - 1.0).abs() < 1e-6, "yaw rate {}", s.vel_body[3]);
    }

    #[test]
    fn gaps_late_samples_and_bad_values_are_not_integrated() {
        let mut dr = DeadReckoner::new();
        dr.update(0.0, &demo(0.0, [1.0, 0.0, 0.0], 1.0)).unwrap();
        // Lost navdata for 2 s: not integrated, counted.
        let s = dr.update(2.0, &demo(0.0, [1.0, 0.0, 0.0], 1.0)).unwrap();
        assert_eq!(s.pose[0], 0.0);
        assert_eq!(dr.gaps(), 1);
        assert!(dr.update(1.5, &demo(0.0, [1.0, 0.0, 0.0], 1.0)).is_none(), "out of order");
        assert!(dr.update(f64::NAN, &demo(0.0, [1.0, 0.0, 0.0], 1.0)).is_none());
        assert!(dr.update(2.1, &demo(0.0, [f64::INFINITY, 0.0, 0.0], 1.0)).is_none());
        let s = dr.update(2.2, &demo(0.0, [1.0, 0.0, 0.0], 1.0)).unwrap();
        assert!((s.pose[0] - 0.2).abs() < 1e-9, "the bad sample left no trace: {}", s.pose);
    }
}
