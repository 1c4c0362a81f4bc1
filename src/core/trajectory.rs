//! Reference trajectories: pose, velocity and acceleration in the paper's
//! world frame (z up, yaw CCW) as functions of time. Pure: `sample(t)`.

use crate::core::frames::{wrap_pi, Vec4};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// One sample of a reference: pose `x_d`, velocity `xdot_d`, acceleration
/// `xddot_d`, all in the world frame (`[x, y, z, psi]` and derivatives).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    pub pose: Vec4,
    pub vel: Vec4,
    pub acc: Vec4,
}

impl Reference {
    /// A reference standing still at `pose`.
    pub fn hold(pose: Vec4) -> Reference {
        Reference {
            pose,
            vel: Vec4::zeros(),
            acc: Vec4::zeros(),
        }
    }

    /// The reference `h` s later, continued at constant acceleration: what
    /// a state predicted `h` s ahead is to be compared with. Over the
    /// fractions of a second a prediction spans, the jerk it leaves out is
    /// sub-millimetre on the shipped missions.
    pub fn ahead(&self, h: f64) -> Reference {
        if !(h > 0.0 && h.is_finite()) {
            return *self;
        }
        let mut pose = self.pose + self.vel * h + self.acc * (0.5 * h * h);
        pose[3] = wrap_pi(pose[3]);
        Reference {
            pose,
            vel: self.vel + self.acc * h,
            acc: self.acc,
        }
    }

    /// [`Reference::ahead`] per axis: axis `i` `h[i]` s later.
    pub fn ahead_per_axis(&self, h: &Vec4) -> Reference {
        Reference::per_axis(h, |hi| self.ahead(hi))
    }

    /// Axis `i` of `sample(h[i])`, sampling again only where an axis's
    /// horizon differs from the axis before it: the reference each axis's
    /// prediction is compared with.
    pub fn per_axis(h: &Vec4, sample: impl Fn(f64) -> Reference) -> Reference {
        let mut out = sample(h[0]);
        let mut last = (h[0], out);
        for i in 1..4 {
            if h[i] != last.0 {
                last = (h[i], sample(h[i]));
            }
            out.pose[i] = last.1.pose[i];
            out.vel[i] = last.1.vel[i];
            out.acc[i] = last.1.acc[i];
        }
        out
    }

    /// Shift the position part by `offset` (`[dx, dy, dz]`) and yaw by `dpsi`.
    pub fn shifted(mut self, offset: [f64; 3], dpsi: f64) -> Reference {
        for (i, o) in offset.iter().enumerate() {
            self.pose[i] += o;
        }
        self.pose[3] = wrap_pi(self.pose[3] + dpsi);
        self
    }
}

fn default_rho() -> f64 {
    1.75
}
fn default_omega() -> f64 {
    1.0
}
fn default_center() -> [f64; 3] {
    [0.1, -0.2, 1.0]
}
fn default_y_scale() -> f64 {
    1.25
}
fn default_z_amp() -> f64 {
    0.5
}
fn default_yaw_amp() -> f64 {
    PI / 6.0
}

/// A trajectory description, as written in scenario and mission files
/// (`kind = "figure8" | "circle" | "hover" | "segment" | "waypoints" | "sequence"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Trajectory {
    /// Eq. 31: `x = rho sin(wt) + cx`, `y = y_scale rho cos(wt/2) + cy`,
    /// `z = cz + z_amp sin(wt)`, `psi = yaw_amp sin(wt)`. Defaults are the paper's.
    Figure8 {
        #[serde(default = "default_rho")]
        rho: f64,
        #[serde(default = "default_omega")]
        omega: f64,
        #[serde(default = "default_center")]
        center: [f64; 3],
        #[serde(default = "default_y_scale")]
        y_scale: f64,
        #[serde(default = "default_z_amp")]
        z_amp: f64,
        #[serde(default = "default_yaw_amp")]
        yaw_amp: f64,
    },
    /// Horizontal circle of `radius` about `center` at angular rate `omega`;
    /// yaw fixed at `yaw` or, with `face_tangent`, along the direction of travel.
    Circle {
        center: [f64; 3],
        radius: f64,
        omega: f64,
        #[serde(default)]
        yaw: f64,
        #[serde(default)]
        face_tangent: bool,
    },
    /// Stand still at `pose` (`[x, y, z, psi]`).
    Hover { pose: [f64; 4] },
    /// From `from` to `to` in `duration_s` with minimum-jerk timing (rest to rest).
    Segment { from: [f64; 4], to: [f64; 4], duration_s: f64 },
    /// Rest-to-rest minimum-jerk legs through `points`, each leg taking
    /// `leg_s` seconds followed by `hold_s` seconds of hover.
    Waypoints {
        points: Vec<[f64; 4]>,
        leg_s: f64,
        #[serde(default)]
        hold_s: f64,
    },
    /// Pieces flown one after the other; each piece's own time starts at 0.
    Sequence { pieces: Vec<Piece> },
    /// Quintic from one full state (pose, velocity, acceleration) to
    /// another in `duration_s`: the continuity blend missions insert between
    /// segments that do not meet in pose and velocity (`core::blend`).
    Blend {
        from: [f64; 4],
        from_vel: [f64; 4],
        from_acc: [f64; 4],
        to: [f64; 4],
        to_vel: [f64; 4],
        to_acc: [f64; 4],
        duration_s: f64,
    },
    /// `trajectory` started `phase_s` seconds into its own clock, so that a
    /// figure-eight split into segments (the paper's experiment switches
    /// adaptation on at 37.64 s) carries on where the previous piece stopped.
    Phased { phase_s: f64, trajectory: Box<Trajectory> },
    /// `trajectory` entered from hover: its clock runs at a rate that rises
    /// smoothly (cubic smoothstep) from 0 to 1 over `ramp_s`, so speed and
    /// acceleration start at zero instead of jumping to the pattern's
    /// (the figure-eight starts at 1.75 m/s). After the ramp the pattern
    /// runs `ramp_s / 2` behind its own clock. Missions set it with `ramp_in_s`.
    RampIn { ramp_s: f64, trajectory: Box<Trajectory> },
}

/// Clock of a ramp-in at time `t`: the inner trajectory's time `phi`, its
/// rate `phi'` and the rate's derivative `phi''`.
fn ramp_clock(t: f64, ramp_s: f64) -> (f64, f64, f64) {
    if ramp_s.is_nan() || ramp_s <= 0.0 || t >= ramp_s {
        return (t - 0.5 * ramp_s.max(0.0), 1.0, 0.0);
    }
    let x = (t / ramp_s).max(0.0);
    let phi = ramp_s * (x * x * x - 0.5 * x * x * x * x);
    let rate = 3.0 * x * x - 2.0 * x * x * x;
    let rate_dot = 6.0 * x * (1.0 - x) / ramp_s;
    (phi, rate, rate_dot)
}

/// One piece of a [`Trajectory::Sequence`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Piece {
    pub duration_s: f64,
    pub trajectory: Trajectory,
}

/// Why a trajectory description is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("trajectory: {key} = {value}: {reason}")]
pub struct TrajectoryError {
    pub key: String,
    pub value: String,
    pub reason: String,
}

fn check(ok: bool, key: &str, value: impl std::fmt::Debug, reason: &str) -> Result<(), TrajectoryError> {
    if ok {
        Ok(())
    } else {
        Err(TrajectoryError {
            key: key.to_string(),
            value: format!("{value:?}"),
            reason: reason.to_string(),
        })
    }
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl Trajectory {
    /// The paper's figure-eight (eq. 31) at angular rate `omega`.
    pub fn paper_figure8(omega: f64) -> Trajectory {
        Trajectory::Figure8 {
            rho: default_rho(),
            omega,
            center: default_center(),
            y_scale: default_y_scale(),
            z_amp: default_z_amp(),
            yaw_amp: default_yaw_amp(),
        }
    }

    /// The same trajectory flown at angular rate `omega` (figure-eight and
    /// circle); other kinds have no rate and are returned unchanged.
    pub fn with_omega(&self, new_omega: f64) -> Trajectory {
        let mut t = self.clone();
        match &mut t {
            Trajectory::Figure8 { omega, .. } | Trajectory::Circle { omega, .. } => *omega = new_omega,
            Trajectory::RampIn { trajectory, .. } | Trajectory::Phased { trajectory, .. } => {
                **trajectory = trajectory.with_omega(new_omega)
            }
            _ => {}
        }
        t
    }

    /// This trajectory entered from hover over `ramp_s` (unchanged for 0).
    pub fn ramped_in(self, ramp_s: f64) -> Trajectory {
        if ramp_s > 0.0 {
            Trajectory::RampIn {
                ramp_s,
                trajectory: Box::new(self),
            }
        } else {
            self
        }
    }

    /// Check every number; refuse NaN/Inf, non-positive durations and empty lists.
    pub fn validate(&self) -> Result<(), TrajectoryError> {
        match self {
            Trajectory::Figure8 {
                rho,
                omega,
                center,
                y_scale,
                z_amp,
                yaw_amp,
            } => {
                check(
                    finite(&[*rho, *y_scale, *z_amp, *yaw_amp]),
                    "figure8",
                    (rho, y_scale, z_amp, yaw_amp),
                    "must be finite",
                )?;
                check(omega.is_finite() && *omega > 0.0, "omega", omega, "must be finite and > 0 rad/s")?;
                check(finite(center), "center", center, "must be finite")
            }
            Trajectory::Circle {
                center,
                radius,
                omega,
                yaw,
                ..
            } => {
                check(finite(center) && yaw.is_finite(), "center", center, "must be finite")?;
                check(radius.is_finite() && *radius > 0.0, "radius", radius, "must be > 0 m")?;
                check(omega.is_finite() && *omega != 0.0, "omega", omega, "must be finite and non-zero")
            }
            Trajectory::Hover { pose } => check(finite(pose), "pose", pose, "must be finite"),
            Trajectory::Segment { from, to, duration_s } => {
                check(finite(from) && finite(to), "from/to", (from, to), "must be finite")?;
                check(
                    duration_s.is_finite() && *duration_s > 0.0,
                    "duration_s",
                    duration_s,
                    "must be > 0 s",
                )
            }
            Trajectory::Waypoints { points, leg_s, hold_s } => {
                check(!points.is_empty(), "points", points, "needs at least one point")?;
                check(points.iter().all(|p| finite(p)), "points", points, "must be finite")?;
                check(leg_s.is_finite() && *leg_s > 0.0, "leg_s", leg_s, "must be > 0 s")?;
                check(hold_s.is_finite() && *hold_s >= 0.0, "hold_s", hold_s, "must be >= 0 s")
            }
            Trajectory::Sequence { pieces } => {
                check(!pieces.is_empty(), "pieces", pieces.len(), "needs at least one piece")?;
                for p in pieces {
                    check(
                        p.duration_s.is_finite() && p.duration_s > 0.0,
                        "duration_s",
                        p.duration_s,
                        "must be > 0 s",
                    )?;
                    p.trajectory.validate()?;
                }
                Ok(())
            }
            Trajectory::Blend {
                from,
                from_vel,
                from_acc,
                to,
                to_vel,
                to_acc,
                duration_s,
            } => {
                check(
                    [from, from_vel, from_acc, to, to_vel, to_acc].iter().all(|v| finite(&v[..])),
                    "blend",
                    (from, to),
                    "must be finite",
                )?;
                check(
                    duration_s.is_finite() && *duration_s > 0.0,
                    "duration_s",
                    duration_s,
                    "must be > 0 s",
                )
            }
            Trajectory::Phased { phase_s, trajectory } => {
                check(
                    phase_s.is_finite() && *phase_s >= 0.0,
                    "phase_s",
                    phase_s,
                    "must be finite and >= 0 s",
                )?;
                trajectory.validate()
            }
            Trajectory::RampIn { ramp_s, trajectory } => {
                check(
                    ramp_s.is_finite() && (0.0..=600.0).contains(ramp_s),
                    "ramp_s",
                    ramp_s,
                    "must be in 0..600 s",
                )?;
                trajectory.validate()
            }
        }
    }

    /// Natural length of the trajectory, if it has one (segments, waypoints, sequences).
    pub fn duration(&self) -> Option<f64> {
        match self {
            Trajectory::Segment { duration_s, .. } => Some(*duration_s),
            Trajectory::Waypoints { points, leg_s, hold_s } => Some((points.len().saturating_sub(1)) as f64 * (leg_s + hold_s)),
            Trajectory::Sequence { pieces } => Some(pieces.iter().map(|p| p.duration_s).sum()),
            Trajectory::Blend { duration_s, .. } => Some(*duration_s),
            Trajectory::Phased { phase_s, trajectory } => trajectory.duration().map(|d| (d - phase_s).max(0.0)),
            Trajectory::RampIn { ramp_s, trajectory } => trajectory.duration().map(|d| d + 0.5 * ramp_s),
            _ => None,
        }
    }

    /// Reference at time `t` (s). Before 0 it is the pose at 0 at rest;
    /// finite trajectories hold their last pose after they end.
    pub fn sample(&self, t: f64) -> Reference {
        let t = if t.is_finite() { t.max(0.0) } else { 0.0 };
        match self {
            Trajectory::Figure8 {
                rho,
                omega,
                center,
                y_scale,
                z_amp,
                yaw_amp,
            } => {
                let w = *omega;
                let (s1, c1) = (w * t).sin_cos();
                let (sh, ch) = (0.5 * w * t).sin_cos();
                let ry = y_scale * rho;
                Reference {
                    pose: Vec4::new(rho * s1 + center[0], ry * ch + center[1], center[2] + z_amp * s1, yaw_amp * s1),
                    vel: Vec4::new(rho * w * c1, -0.5 * ry * w * sh, z_amp * w * c1, yaw_amp * w * c1),
                    acc: Vec4::new(
                        -rho * w * w * s1,
                        -0.25 * ry * w * w * ch,
                        -z_amp * w * w * s1,
                        -yaw_amp * w * w * s1,
                    ),
                }
            }
            Trajectory::Circle {
                center,
                radius,
                omega,
                yaw,
                face_tangent,
            } => {
                let (s, c) = (omega * t).sin_cos();
                let (r, w) = (*radius, *omega);
                let (psi, psidot) = if *face_tangent {
                    (wrap_pi(omega * t + w.signum() * PI / 2.0), w)
                } else {
                    (*yaw, 0.0)
                };
                Reference {
                    pose: Vec4::new(center[0] + r * c, center[1] + r * s, center[2], psi),
                    vel: Vec4::new(-r * w * s, r * w * c, 0.0, psidot),
                    acc: Vec4::new(-r * w * w * c, -r * w * w * s, 0.0, 0.0),
                }
            }
            Trajectory::Hover { pose } => Reference::hold(Vec4::from(*pose)),
            Trajectory::Segment { from, to, duration_s } => min_jerk(from, to, *duration_s, t),
            Trajectory::Waypoints { points, leg_s, hold_s } => {
                if points.len() == 1 {
                    return Reference::hold(Vec4::from(points[0]));
                }
                let period = leg_s + hold_s;
                let leg = ((t / period).floor() as usize).min(points.len() - 2);
                let local = t - leg as f64 * period;
                min_jerk(&points[leg], &points[leg + 1], *leg_s, local)
            }
            Trajectory::Sequence { pieces } => {
                let mut start = 0.0;
                for (i, p) in pieces.iter().enumerate() {
                    if t < start + p.duration_s || i == pieces.len() - 1 {
                        let local = (t - start).min(p.duration_s);
                        let r = p.trajectory.sample(local);
                        // After the last piece ends, hold its final pose.
                        return if t >= start + p.duration_s { Reference::hold(r.pose) } else { r };
                    }
                    start += p.duration_s;
                }
                unreachable_hold()
            }
            Trajectory::Blend {
                from,
                from_vel,
                from_acc,
                to,
                to_vel,
                to_acc,
                duration_s,
            } => crate::core::blend::Quintic::new(
                &crate::core::blend::State::new(*from, *from_vel, *from_acc),
                &crate::core::blend::State::new(*to, *to_vel, *to_acc),
                *duration_s,
            )
            .sample(t),
            Trajectory::Phased { phase_s, trajectory } => trajectory.sample(t + phase_s),
            Trajectory::RampIn { ramp_s, trajectory } => {
                let (phi, rate, rate_dot) = ramp_clock(t, *ramp_s);
                let r = trajectory.sample(phi.max(0.0));
                Reference {
                    pose: r.pose,
                    vel: r.vel * rate,
                    acc: r.acc * (rate * rate) + r.vel * rate_dot,
                }
            }
        }
    }

    /// Pose at `t = 0`, where a flight should start the trajectory.
    pub fn start_pose(&self) -> Vec4 {
        self.sample(0.0).pose
    }
}

/// Upper bounds of what a trajectory demands, in closed form (a sampled
/// maximum would miss the peaks of a fast figure-eight).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PeakKinematics {
    /// Horizontal speed (m/s).
    pub speed_xy: f64,
    /// Vertical speed (m/s).
    pub speed_z: f64,
    /// Acceleration magnitude (m/s^2).
    pub accel: f64,
    /// Yaw rate (rad/s).
    pub yaw_rate: f64,
    /// Distance of any position from the origin (m).
    pub extent: f64,
}

impl PeakKinematics {
    fn max(self, o: PeakKinematics) -> PeakKinematics {
        PeakKinematics {
            speed_xy: self.speed_xy.max(o.speed_xy),
            speed_z: self.speed_z.max(o.speed_z),
            accel: self.accel.max(o.accel),
            yaw_rate: self.yaw_rate.max(o.yaw_rate),
            extent: self.extent.max(o.extent),
        }
    }

    /// Minimum-jerk rest-to-rest from `a` to `b` in `t` s: peak speed
    /// 1.875 d / t, peak acceleration 10 / sqrt(3) d / t^2.
    fn min_jerk(a: &[f64; 4], b: &[f64; 4], t: f64) -> PeakKinematics {
        let dxy = (b[0] - a[0]).hypot(b[1] - a[1]);
        let dz = (b[2] - a[2]).abs();
        let d = dxy.hypot(dz);
        let dpsi = wrap_pi(b[3] - a[3]).abs();
        let norm3 = |p: &[f64; 4]| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        PeakKinematics {
            speed_xy: 1.875 * dxy / t,
            speed_z: 1.875 * dz / t,
            accel: 10.0 / 3f64.sqrt() * d / (t * t),
            yaw_rate: 1.875 * dpsi / t,
            extent: norm3(a).max(norm3(b)),
        }
    }
}

impl Trajectory {
    /// Upper bounds of speed, acceleration, yaw rate and extent (NaN or Inf
    /// when the description is itself unbounded: callers refuse those).
    pub fn peak_kinematics(&self) -> PeakKinematics {
        let norm = |c: &[f64]| c.iter().map(|x| x * x).sum::<f64>().sqrt();
        match self {
            Trajectory::Figure8 {
                rho,
                omega,
                center,
                y_scale,
                z_amp,
                yaw_amp,
            } => {
                let (w, ry) = (omega.abs(), (y_scale * rho).abs());
                PeakKinematics {
                    speed_xy: (rho * w).hypot(ry * w / 2.0),
                    speed_z: (z_amp * w).abs(),
                    accel: norm(&[rho * w * w, ry * w * w / 4.0, z_amp * w * w]),
                    yaw_rate: (yaw_amp * w).abs(),
                    extent: norm(center) + norm(&[*rho, ry, *z_amp]),
                }
            }
            Trajectory::Circle {
                center,
                radius,
                omega,
                face_tangent,
                ..
            } => PeakKinematics {
                speed_xy: (radius * omega).abs(),
                speed_z: 0.0,
                accel: (radius * omega * omega).abs(),
                yaw_rate: if *face_tangent { omega.abs() } else { 0.0 },
                extent: norm(center) + radius.abs(),
            },
            Trajectory::Hover { pose } => PeakKinematics {
                extent: norm(&pose[..3]),
                ..Default::default()
            },
            Trajectory::Segment { from, to, duration_s } => PeakKinematics::min_jerk(from, to, *duration_s),
            Trajectory::Waypoints { points, leg_s, .. } => {
                let first = points.first().map(|p| PeakKinematics::min_jerk(p, p, *leg_s)).unwrap_or_default();
                points
                    .windows(2)
                    .map(|w| PeakKinematics::min_jerk(&w[0], &w[1], *leg_s))
                    .fold(first, PeakKinematics::max)
            }
            Trajectory::Sequence { pieces } => pieces
                .iter()
                .map(|p| p.trajectory.peak_kinematics())
                .fold(PeakKinematics::default(), PeakKinematics::max),
            Trajectory::Blend {
                from,
                from_vel,
                from_acc,
                to,
                to_vel,
                to_acc,
                duration_s,
            } => {
                let q = crate::core::blend::Quintic::new(
                    &crate::core::blend::State::new(*from, *from_vel, *from_acc),
                    &crate::core::blend::State::new(*to, *to_vel, *to_acc),
                    *duration_s,
                );
                let b = q.bounds();
                PeakKinematics {
                    speed_xy: b.vel[0].hypot(b.vel[1]),
                    speed_z: b.vel[2],
                    accel: norm(&b.acc[..3]),
                    yaw_rate: b.vel[3],
                    extent: norm(&b.pos[..3]),
                }
            }
            // Its phase only moves where the periodic pattern starts.
            Trajectory::Phased { trajectory, .. } => trajectory.peak_kinematics(),
            // acc = a rate^2 + v rate': bounded by A rate(x)^2 + V rate'(x)
            // at each point x of the ramp, with the pattern's peaks A and V.
            Trajectory::RampIn { ramp_s, trajectory } => {
                let p = trajectory.peak_kinematics();
                let speed = p.speed_xy.hypot(p.speed_z);
                let accel = (0..=200)
                    .map(|k| {
                        let (_, rate, rate_dot) = ramp_clock(k as f64 / 200.0 * ramp_s, *ramp_s);
                        p.accel * rate * rate + speed * rate_dot
                    })
                    .fold(p.accel, f64::max);
                PeakKinematics { accel, ..p }
            }
        }
    }
}

fn unreachable_hold() -> Reference {
    // Sequences are validated non-empty; an empty one holds the origin.
    Reference::hold(Vec4::zeros())
}

/// Minimum-jerk rest-to-rest motion; yaw takes the short way round.
fn min_jerk(from: &[f64; 4], to: &[f64; 4], duration: f64, t: f64) -> Reference {
    let tau = (t / duration).clamp(0.0, 1.0);
    let (t2, t3) = (tau * tau, tau * tau * tau);
    let s = t3 * (10.0 - 15.0 * tau + 6.0 * t2);
    let ds = 30.0 * t2 * (1.0 - tau) * (1.0 - tau) / duration;
    let dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (duration * duration);
    let mut delta = Vec4::from_fn(|i, _| to[i] - from[i]);
    delta[3] = wrap_pi(delta[3]);
    let mut pose = Vec4::from(*from) + delta * s;
    pose[3] = wrap_pi(pose[3]);
    Reference {
        pose,
        vel: delta * ds,
        acc: delta * dds,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn ramp_in_starts_from_hover_and_joins_the_pattern_smoothly() {
        let inner = Trajectory::paper_figure8(1.0);
        let tr = inner.clone().ramped_in(4.0);
        tr.validate().unwrap();
        let r0 = tr.sample(0.0);
        assert_eq!(r0.pose, inner.sample(0.0).pose);
        assert!(r0.vel.norm() < 1e-12 && r0.acc.norm() < 1e-12, "{r0:?}");
        // Velocity and acceleration are the derivatives of what is sampled.
        let h = 1e-5;
        for &t in &[0.3, 1.7, 3.2, 3.99, 4.0, 6.0] {
            let (a, b) = (tr.sample(t - h), tr.sample(t + h));
            let r = tr.sample(t);
            assert!(((b.pose - a.pose) / (2.0 * h) - r.vel).norm() < 1e-4, "vel at {t}");
            assert!(((b.vel - a.vel) / (2.0 * h) - r.acc).norm() < 1e-3, "acc at {t}");
        }
        // After the ramp: the pattern, half the ramp behind.
        let late = tr.sample(10.0);
        let want = inner.sample(8.0);
        assert!((late.pose - want.pose).norm() < 1e-12 && (late.vel - want.vel).norm() < 1e-12);
        assert!(tr.peak_kinematics().accel >= inner.peak_kinematics().accel);
        assert!(inner.clone().ramped_in(f64::NAN).validate().is_ok(), "NaN is no ramp");
        let bad = Trajectory::RampIn {
            ramp_s: f64::NAN,
            trajectory: Box::new(inner),
        };
        assert!(bad.validate().is_err());
    }

    use super::*;

    /// The closed-form bounds hold what sampling finds, and are close to it.
    #[test]
    fn peak_kinematics_bound_the_sampled_motion() {
        let cases = [
            Trajectory::paper_figure8(1.0),
            Trajectory::paper_figure8(0.3),
            Trajectory::Circle {
                center: [1.0, 2.0, 1.5],
                radius: 2.0,
                omega: -0.7,
                yaw: 0.0,
                face_tangent: true,
            },
            Trajectory::Segment {
                from: [0.0, 0.0, 0.0, 0.0],
                to: [3.0, -4.0, 2.0, 1.0],
                duration_s: 5.0,
            },
        ];
        for tr in cases {
            let p = tr.peak_kinematics();
            let (mut vxy, mut vz, mut acc, mut yr, mut ext) = (0f64, 0f64, 0f64, 0f64, 0f64);
            for k in 0..20_000 {
                let r = tr.sample(k as f64 * 0.001);
                vxy = vxy.max(r.vel[0].hypot(r.vel[1]));
                vz = vz.max(r.vel[2].abs());
                acc = acc.max((r.acc[0].powi(2) + r.acc[1].powi(2) + r.acc[2].powi(2)).sqrt());
                yr = yr.max(r.vel[3].abs());
                ext = ext.max((r.pose[0].powi(2) + r.pose[1].powi(2) + r.pose[2].powi(2)).sqrt());
            }
            for (what, bound, seen) in [
                ("speed_xy", p.speed_xy, vxy),
                ("speed_z", p.speed_z, vz),
                ("accel", p.accel, acc),
                ("yaw_rate", p.yaw_rate, yr),
                ("extent", p.extent, ext),
            ] {
                assert!(seen <= bound * (1.0 + 1e-9) + 1e-9, "{tr:?} {what}: {seen} > {bound}");
                assert!(bound <= 1.6 * seen + 1e-9, "{tr:?} {what}: bound {bound} far above {seen}");
            }
        }
    }

    /// Central differences of the pose and velocity match the analytic derivatives.
    fn check_derivatives(tr: &Trajectory, t_end: f64) {
        let h = 1e-5;
        let mut t = 0.05;
        while t < t_end {
            let r = tr.sample(t);
            let (a, b) = (tr.sample(t - h), tr.sample(t + h));
            let mut dpose = (b.pose - a.pose) / (2.0 * h);
            dpose[3] = wrap_pi(b.pose[3] - a.pose[3]) / (2.0 * h);
            let dvel = (b.vel - a.vel) / (2.0 * h);
            assert!((dpose - r.vel).norm() < 1e-5, "{tr:?} vel at {t}: {dpose} vs {}", r.vel);
            assert!((dvel - r.acc).norm() < 1e-4, "{tr:?} acc at {t}: {dvel} vs {}", r.acc);
            t += 0.173;
        }
    }

    #[test]
    fn figure8_is_eq31() {
        let tr = Trajectory::paper_figure8(1.0);
        let r = tr.sample(0.0);
        assert!((r.pose - Vec4::new(0.1, 1.25 * 1.75 - 0.2, 1.0, 0.0)).norm() < 1e-12);
        let t = 2.0f64;
        let r = tr.sample(t);
        let expect = Vec4::new(
            1.75 * t.sin() + 0.1,
            1.25 * 1.75 * (0.5 * t).cos() - 0.2,
            1.0 + 0.5 * t.sin(),
            PI / 6.0 * t.sin(),
        );
        assert!((r.pose - expect).norm() < 1e-12);
        check_derivatives(&tr, 20.0);
    }

    #[test]
    fn circle_and_segment_derivatives() {
        check_derivatives(
            &Trajectory::Circle {
                center: [0.0, 0.0, 2.0],
                radius: 1.5,
                omega: 0.4,
                yaw: 0.3,
                face_tangent: true,
            },
            20.0,
        );
        check_derivatives(
            &Trajectory::Segment {
                from: [0.0, 0.0, 1.0, 3.0],
                to: [2.0, -1.0, 2.0, -3.0],
                duration_s: 4.0,
            },
            4.0,
        );
    }

    #[test]
    fn segment_is_rest_to_rest_and_short_way_round() {
        let tr = Trajectory::Segment {
            from: [0.0, 0.0, 1.0, 3.0],
            to: [2.0, -1.0, 2.0, -3.0],
            duration_s: 4.0,
        };
        let a = tr.sample(0.0);
        let b = tr.sample(4.0);
        assert!(a.vel.norm() < 1e-12 && b.vel.norm() < 1e-12);
        assert!(a.acc.norm() < 1e-12 && b.acc.norm() < 1e-12);
        assert!((b.pose - Vec4::new(2.0, -1.0, 2.0, -3.0)).norm() < 1e-9);
        // 3 -> -3 rad is 0.28 rad through pi, not 6 rad the long way.
        let mid = tr.sample(2.0).pose[3];
        assert!(mid.abs() > 3.0, "yaw went the long way: {mid}");
    }

    #[test]
    fn sequence_and_waypoints_chain_and_hold() {
        let tr = Trajectory::Sequence {
            pieces: vec![
                Piece {
                    duration_s: 3.0,
                    trajectory: Trajectory::Segment {
                        from: [0.0, 0.0, 0.0, 0.0],
                        to: [0.0, 0.0, 1.0, 0.0],
                        duration_s: 3.0,
                    },
                },
                Piece {
                    duration_s: 2.0,
                    trajectory: Trajectory::Hover {
                        pose: [0.0, 0.0, 1.0, 0.0],
                    },
                },
            ],
        };
        tr.validate().unwrap();
        assert_eq!(tr.duration(), Some(5.0));
        assert!((tr.sample(3.5).pose[2] - 1.0).abs() < 1e-12);
        assert!((tr.sample(100.0).pose[2] - 1.0).abs() < 1e-12);
        let wp = Trajectory::Waypoints {
            points: vec![[0.0; 4], [1.0, 0.0, 1.0, 0.0], [1.0, 1.0, 1.0, 0.0]],
            leg_s: 2.0,
            hold_s: 1.0,
        };
        assert_eq!(wp.duration(), Some(6.0));
        assert!((wp.sample(2.5).pose - Vec4::new(1.0, 0.0, 1.0, 0.0)).norm() < 1e-12);
        assert!((wp.sample(50.0).pose - Vec4::new(1.0, 1.0, 1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn validation_refuses_bad_numbers() {
        assert!(Trajectory::paper_figure8(f64::NAN).validate().is_err());
        assert!(Trajectory::paper_figure8(-1.0).validate().is_err());
        let e = Trajectory::Segment {
            from: [0.0; 4],
            to: [0.0; 4],
            duration_s: 0.0,
        }
        .validate()
        .unwrap_err();
        assert_eq!(e.key, "duration_s");
    }

    #[test]
    fn parses_from_toml() {
        let tr: Trajectory = toml::from_str("kind = \"figure8\"\nomega = 0.5\n").unwrap();
        assert_eq!(tr, Trajectory::paper_figure8(0.5));
        assert!(toml::from_str::<Trajectory>("kind = \"figure8\"\nomegaa = 0.5\n").is_err());
    }

    #[test]
    fn a_reference_ahead_matches_the_trajectory_over_a_prediction_horizon() {
        let tr = Trajectory::paper_figure8(0.5);
        for i in 0..200 {
            let t = i as f64 * 0.37;
            for h in [0.05, 0.2, 0.3] {
                let ahead = tr.sample(t).ahead(h);
                let later = tr.sample(t + h);
                let mut d = ahead.pose - later.pose;
                d[3] = wrap_pi(d[3]);
                assert!(d.norm() < 2e-3, "t {t} h {h}: {d:?}");
                assert!((ahead.vel - later.vel).norm() < 2e-2, "t {t} h {h}");
            }
        }
        let r = tr.sample(1.0);
        for h in [0.0, -1.0, f64::NAN] {
            assert_eq!(r.ahead(h), r);
        }
    }
}
