//! Continuity blends: the quintic that leaves one full state (pose,
//! velocity, acceleration) and arrives at another in a given time. Missions
//! insert one between segments that do not meet in pose and velocity, so the
//! reference the controller tracks never jumps. Pure: no I/O, no clock.

use crate::core::frames::{wrap_pi, Vec4};
use crate::core::trajectory::Reference;

/// Pose, velocity and acceleration (`[x, y, z, psi]` and derivatives).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    pub pose: [f64; 4],
    pub vel: [f64; 4],
    pub acc: [f64; 4],
}

impl State {
    pub fn new(pose: [f64; 4], vel: [f64; 4], acc: [f64; 4]) -> State {
        State { pose, vel, acc }
    }

    pub fn of(r: &Reference) -> State {
        State {
            pose: r.pose.into(),
            vel: r.vel.into(),
            acc: r.acc.into(),
        }
    }
}

/// Upper bounds of |position|, |velocity| and |acceleration| per axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub pos: [f64; 4],
    pub vel: [f64; 4],
    pub acc: [f64; 4],
}

/// `p(t) = sum c_k t^k`, k = 0..5, per axis, over `[0, duration]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quintic {
    coeffs: [[f64; 6]; 4],
    duration: f64,
}

impl Quintic {
    /// The quintic meeting `from` at 0 and `to` at `duration` (> 0) in pose,
    /// velocity and acceleration; yaw takes the short way round.
    pub fn new(from: &State, to: &State, duration: f64) -> Quintic {
        let t = duration;
        let mut coeffs = [[0.0; 6]; 4];
        for (i, c) in coeffs.iter_mut().enumerate() {
            let (p0, v0, a0) = (from.pose[i], from.vel[i], from.acc[i]);
            let p1 = if i == 3 { p0 + wrap_pi(to.pose[3] - p0) } else { to.pose[i] };
            let (v1, a1) = (to.vel[i], to.acc[i]);
            let h = p1 - p0 - v0 * t - 0.5 * a0 * t * t;
            let dv = v1 - v0 - a0 * t;
            let da = a1 - a0;
            *c = [
                p0,
                v0,
                0.5 * a0,
                (10.0 * h - 4.0 * dv * t + 0.5 * da * t * t) / t.powi(3),
                (-15.0 * h + 7.0 * dv * t - da * t * t) / t.powi(4),
                (6.0 * h - 3.0 * dv * t + 0.5 * da * t * t) / t.powi(5),
            ];
        }
        Quintic { coeffs, duration }
    }

    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// Reference at `t`, clamped to `[0, duration]`, then held at rest in the
    /// final pose's velocity (a blend is always followed by the segment it leads into).
    pub fn sample(&self, t: f64) -> Reference {
        let t = if t.is_finite() { t.clamp(0.0, self.duration) } else { 0.0 };
        let mut pose = Vec4::zeros();
        let mut vel = Vec4::zeros();
        let mut acc = Vec4::zeros();
        for (i, c) in self.coeffs.iter().enumerate() {
            pose[i] = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))));
            vel[i] = c[1] + t * (2.0 * c[2] + t * (3.0 * c[3] + t * (4.0 * c[4] + t * 5.0 * c[5])));
            acc[i] = 2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5]));
        }
        pose[3] = wrap_pi(pose[3]);
        Reference { pose, vel, acc }
    }

    /// Upper bounds of |pose|, |velocity| and |acceleration| per axis over
    /// the blend: the maximum over 1000 samples plus what the next
    /// derivative can add between two samples (its own sampled maximum plus
    /// the coefficient-sum bound of the one after, times the half step), so
    /// never below the true peak and within a fraction of a percent of it.
    pub fn bounds(&self) -> Bounds {
        const N: usize = 1000;
        let t_end = self.duration;
        let h = t_end / N as f64;
        let mut b = Bounds {
            pos: [0.0; 4],
            vel: [0.0; 4],
            acc: [0.0; 4],
        };
        let mut jerk = [0.0f64; 4];
        for (i, c) in self.coeffs.iter().enumerate() {
            jerk[i] = (3..6)
                .map(|k| (k * (k - 1) * (k - 2)) as f64 * c[k].abs() * t_end.powi(k as i32 - 3))
                .sum();
        }
        for k in 0..=N {
            let t = k as f64 * h;
            for (i, c) in self.coeffs.iter().enumerate() {
                let p = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))));
                let v = c[1] + t * (2.0 * c[2] + t * (3.0 * c[3] + t * (4.0 * c[4] + t * 5.0 * c[5])));
                let a = 2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5]));
                b.pos[i] = b.pos[i].max(p.abs());
                b.vel[i] = b.vel[i].max(v.abs());
                b.acc[i] = b.acc[i].max(a.abs());
            }
        }
        for (i, j) in jerk.iter().enumerate() {
            let acc = b.acc[i] + 0.5 * h * j;
            b.pos[i] += 0.5 * h * (b.vel[i] + 0.5 * h * acc);
            b.vel[i] += 0.5 * h * acc;
            b.acc[i] = acc;
        }
        // Yaw is wrapped into [-pi, pi] whatever the polynomial does.
        b.pos[3] = b.pos[3].min(std::f64::consts::PI);
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Vec4, b: &[f64; 4], tol: f64) -> bool {
        (0..4).all(|i| (a[i] - b[i]).abs() < tol)
    }

    #[test]
    fn meets_both_states_in_pose_velocity_and_acceleration() {
        let from = State::new([0.0, 1.0, 1.0, 3.0], [0.5, 0.0, -0.2, 0.1], [0.0, 0.3, 0.0, 0.0]);
        let to = State::new([2.0, -1.0, 1.5, -3.0], [1.75, -0.1, 0.5, 0.45], [-0.2, 0.0, 0.1, 0.0]);
        let q = Quintic::new(&from, &to, 4.0);
        let a = q.sample(0.0);
        let b = q.sample(4.0);
        assert!(close(&a.pose, &from.pose, 1e-12) && close(&a.vel, &from.vel, 1e-12) && close(&a.acc, &from.acc, 1e-12));
        assert!(close(&b.vel, &to.vel, 1e-9) && close(&b.acc, &to.acc, 1e-9));
        assert!(close(
            &Vec4::new(b.pose[0], b.pose[1], b.pose[2], 0.0),
            &[2.0, -1.0, 1.5, 0.0],
            1e-9
        ));
        assert!((wrap_pi(b.pose[3] - (-3.0))).abs() < 1e-9, "yaw {}", b.pose[3]);
        // Yaw went through pi (0.28 rad), not the long way (6 rad).
        let mid = q.sample(2.0).pose[3];
        assert!(mid.abs() > 2.9, "{mid}");
    }

    #[test]
    fn derivatives_are_consistent_and_bounded() {
        let from = State::new([0.0; 4], [0.0; 4], [0.0; 4]);
        let to = State::new([1.0, 2.0, 0.5, 0.3], [1.0, -0.5, 0.2, 0.1], [0.0; 4]);
        let q = Quintic::new(&from, &to, 3.0);
        let b = q.bounds();
        let h = 1e-6;
        let mut t = 0.01;
        while t < 2.99 {
            let r = q.sample(t);
            let (lo, hi) = (q.sample(t - h), q.sample(t + h));
            for i in 0..3 {
                assert!(((hi.pose[i] - lo.pose[i]) / (2.0 * h) - r.vel[i]).abs() < 1e-5);
                assert!(((hi.vel[i] - lo.vel[i]) / (2.0 * h) - r.acc[i]).abs() < 1e-4);
                assert!(r.vel[i].abs() <= b.vel[i] + 1e-12 && r.acc[i].abs() <= b.acc[i] + 1e-12);
                assert!(r.pose[i].abs() <= b.pos[i] + 1e-12);
            }
            t += 0.01;
        }
    }
}
