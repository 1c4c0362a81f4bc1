//! Missions as sequences of segments (`[[segment]]` in a mission file):
//! take off, hover, go to, figure-eight, circle, waypoints, land; each may
//! set the controller case, switch adaptation on or off, and bound speed and
//! position. The loader resolves them into one [`Trajectory::Sequence`] (so
//! everything that flies or checks a trajectory takes a segment mission
//! unchanged) and a [`Timeline`] of what applies when, inserting a
//! continuity blend wherever two segments do not meet in pose and velocity.
//!
//! ```toml
//! [[segment]]
//! kind = "takeoff"          # first, if present: the bridge climbs there
//! height_m = 1.0            # before the mission clock starts
//! [[segment]]
//! kind = "figure8"
//! omega = 0.5
//! duration_s = 37.64
//! adaptation = false
//! [[segment]]
//! kind = "figure8"
//! omega = 0.5
//! continue = true           # carry on where the previous figure-eight stopped
//! duration_s = 82.36
//! adaptation = true
//! [[segment]]
//! kind = "land"             # last, if present: land and disarm (else hold)
//! ```

use crate::config::{ensure, ensure_flyable, Invalid};
use crate::core::blend::{Quintic, State};
use crate::core::control::ControllerCase;
use crate::core::frames::wrap_pi;
use crate::core::trajectory::{Piece, Trajectory};
use serde::{Deserialize, Serialize};

/// What a segment is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SegmentKind {
    Takeoff,
    Hover,
    Goto,
    Figure8,
    Circle,
    Waypoints,
    Land,
}

impl SegmentKind {
    pub fn name(self) -> &'static str {
        match self {
            SegmentKind::Takeoff => "takeoff",
            SegmentKind::Hover => "hover",
            SegmentKind::Goto => "goto",
            SegmentKind::Figure8 => "figure8",
            SegmentKind::Circle => "circle",
            SegmentKind::Waypoints => "waypoints",
            SegmentKind::Land => "land",
        }
    }
}

/// `[geofence]` of a segment: a box (mission frame, metres) its reference must stay in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentFence {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// One `[[segment]]` as written. Which keys a kind takes is checked when
/// the mission is resolved (a key another kind uses is refused by name).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentFile {
    pub kind: Option<SegmentKind>,
    /// Shown in the timeline and in STATUSTEXT phase changes.
    pub label: Option<String>,
    pub duration_s: Option<f64>,
    // takeoff
    pub height_m: Option<f64>,
    // goto
    pub pose: Option<[f64; 4]>,
    pub speed_mps: Option<f64>,
    // figure8 / circle
    pub rho: Option<f64>,
    pub omega: Option<f64>,
    pub center: Option<[f64; 3]>,
    pub y_scale: Option<f64>,
    pub z_amp: Option<f64>,
    pub yaw_amp: Option<f64>,
    pub radius: Option<f64>,
    pub yaw: Option<f64>,
    pub face_tangent: Option<bool>,
    pub cycles: Option<f64>,
    #[serde(rename = "continue")]
    pub continue_: Option<bool>,
    // waypoints
    pub points: Option<Vec<[f64; 4]>>,
    pub leg_s: Option<f64>,
    pub hold_s: Option<f64>,
    // every kind
    pub case: Option<String>,
    pub adaptation: Option<bool>,
    pub max_speed_mps: Option<f64>,
    pub geofence: Option<SegmentFence>,
    /// Blend into this segment (s): default chosen from distance and speed.
    pub blend_s: Option<f64>,
}

/// One entry of the resolved timeline (mission time).
#[derive(Debug, Clone, PartialEq)]
pub struct TimelineEntry {
    pub start_s: f64,
    pub duration_s: f64,
    /// `figure8`, `hover`, ..., or `blend` for an inserted blend.
    pub kind: String,
    pub label: String,
    /// Index of the `[[segment]]` (0-based) this entry comes from.
    pub segment: usize,
    /// Controller case in force (None: the bridge config's).
    pub case: Option<ControllerCase>,
    /// Adaptation in force (None: as the case and config say).
    pub adaptation: Option<bool>,
    pub max_speed_mps: Option<f64>,
    pub geofence: Option<SegmentFence>,
    /// Peak horizontal speed of the reference in this entry (m/s).
    pub peak_speed_mps: f64,
}

/// What applies when, over the mission.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Timeline {
    pub entries: Vec<TimelineEntry>,
    /// Height of the take-off segment, if any (the bridge climbs there before t = 0).
    pub takeoff_height_m: Option<f64>,
    /// The last segment is `land`.
    pub lands: bool,
    /// Blends the loader inserted, for the user to see.
    pub blends: Vec<String>,
}

impl Timeline {
    /// The entry in force at mission time `t` (the last one after the end).
    pub fn at(&self, t: f64) -> Option<(usize, &TimelineEntry)> {
        let i = self.entries.iter().rposition(|e| e.start_s <= t).unwrap_or(0);
        self.entries.get(i).map(|e| (i, e))
    }

    pub fn duration_s(&self) -> f64 {
        self.entries.last().map_or(0.0, |e| e.start_s + e.duration_s)
    }

    /// One line per entry, as `check-config` prints it.
    pub fn render(&self) -> String {
        let mut out = String::new();
        if let Some(h) = self.takeoff_height_m {
            out.push_str(&format!(
                "  before t=0  takeoff      climb to {h:.2} m above the start (the bridge's climb)\n"
            ));
        }
        for e in &self.entries {
            let mut extra = Vec::new();
            if let Some(c) = e.case {
                extra.push(format!("case {}", c.name()));
            }
            if let Some(a) = e.adaptation {
                extra.push(format!("adaptation {}", if a { "on" } else { "off" }));
            }
            if let Some(v) = e.max_speed_mps {
                extra.push(format!("max speed {v:.2} m/s"));
            }
            if let Some(g) = e.geofence {
                extra.push(format!("fence {:?}..{:?}", g.min, g.max));
            }
            out.push_str(&format!(
                "  {:8.2} s - {:8.2} s  {:<10} {:<24} peak {:.2} m/s{}{}\n",
                e.start_s,
                e.start_s + e.duration_s,
                e.kind,
                e.label,
                e.peak_speed_mps,
                if extra.is_empty() { "" } else { "; " },
                extra.join(", ")
            ));
        }
        out.push_str(&format!(
            "  {:8.2} s  end: {}\n",
            self.duration_s(),
            if self.lands { "land" } else { "hold" }
        ));
        for b in &self.blends {
            out.push_str(&format!("  note: {b}\n"));
        }
        out
    }
}

/// Pose and velocity gaps below these are continuous (m, m/s).
const POSE_TOL: f64 = 1e-3;
const VEL_TOL: f64 = 1e-3;
/// Default speed a blend or a goto aims at (m/s), when no limit is given.
const DEFAULT_SPEED_MPS: f64 = 1.0;
/// Shortest blend (s).
const MIN_BLEND_S: f64 = 1.5;

fn key(i: usize, k: &str) -> String {
    format!("segment[{i}].{k}")
}

/// Keys each kind accepts besides the common ones.
fn allowed(kind: SegmentKind) -> &'static [&'static str] {
    match kind {
        SegmentKind::Takeoff => &["height_m"],
        SegmentKind::Hover => &["duration_s", "pose"],
        SegmentKind::Goto => &["pose", "speed_mps", "duration_s"],
        SegmentKind::Figure8 => &[
            "rho",
            "omega",
            "center",
            "y_scale",
            "z_amp",
            "yaw_amp",
            "cycles",
            "duration_s",
            "continue",
        ],
        SegmentKind::Circle => &[
            "center",
            "radius",
            "omega",
            "yaw",
            "face_tangent",
            "cycles",
            "duration_s",
            "continue",
        ],
        SegmentKind::Waypoints => &["points", "leg_s", "hold_s", "speed_mps"],
        SegmentKind::Land => &[],
    }
}

fn present(s: &SegmentFile) -> Vec<&'static str> {
    let mut v = Vec::new();
    macro_rules! p {
        ($($f:ident => $n:literal),*) => { $( if s.$f.is_some() { v.push($n); } )* };
    }
    p!(duration_s => "duration_s", height_m => "height_m", pose => "pose", speed_mps => "speed_mps",
       rho => "rho", omega => "omega", center => "center", y_scale => "y_scale", z_amp => "z_amp",
       yaw_amp => "yaw_amp", radius => "radius", yaw => "yaw", face_tangent => "face_tangent",
       cycles => "cycles", continue_ => "continue", points => "points", leg_s => "leg_s", hold_s => "hold_s");
    v
}

/// The lowest take-off height (m): below it the vehicle is still in ground effect.
const MIN_TAKEOFF_M: f64 = 0.3;

/// A positive number of at most a mission's length (s, cycles, m/s):
/// a mission is at most [`crate::mission::MAX_DURATION_S`] long anyway.
fn positive(k: String, v: f64) -> Result<f64, Invalid> {
    let max = crate::mission::MAX_DURATION_S;
    ensure(
        v.is_finite() && v > 0.0 && v <= max,
        &k,
        v,
        &format!("must be finite, > 0 and at most {max}"),
    )?;
    Ok(v)
}

/// A segment's trajectory and validation errors keyed by the segment.
fn keyed(i: usize) -> impl Fn(crate::core::trajectory::TrajectoryError) -> Invalid {
    move |e| Invalid {
        key: key(i, &e.key),
        value: e.value,
        reason: e.reason,
    }
}

fn distance(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt()
}

/// What every segment may carry besides its curve.
struct Common {
    case: Option<ControllerCase>,
    label: String,
    /// The speed a segment without its own is timed for (m/s).
    speed_goal: f64,
}

/// The segment's kind, its keys for that kind, and what every segment may carry.
fn check_common(i: usize, s: &SegmentFile) -> Result<(SegmentKind, Common), Invalid> {
    let kind = s.kind.ok_or_else(|| {
        Invalid::new(
            &key(i, "kind"),
            "absent",
            "give takeoff, hover, goto, figure8, circle, waypoints or land",
        )
    })?;
    for k in present(s) {
        ensure(
            allowed(kind).contains(&k),
            &key(i, k),
            kind.name(),
            &format!("not a key of a {} segment (it takes {:?})", kind.name(), allowed(kind)),
        )?;
    }
    let case = match &s.case {
        None => None,
        Some(c) => Some(ControllerCase::parse(c).ok_or_else(|| {
            Invalid::new(
                &key(i, "case"),
                c,
                "must be kinematic, fixed, adaptive, identified, feedforward or autopilot",
            )
        })?),
    };
    if let Some(v) = s.max_speed_mps {
        let max = crate::config::limits::MAX_SPEED_MPS;
        ensure(
            v.is_finite() && v > 0.0 && v <= max,
            &key(i, "max_speed_mps"),
            v,
            &format!("must be in (0, {max}] m/s"),
        )?;
    }
    if let Some(g) = s.geofence {
        ensure(
            g.min.iter().chain(g.max.iter()).all(|x| x.is_finite()) && (0..3).all(|a| g.min[a] < g.max[a]),
            &key(i, "geofence"),
            (g.min, g.max),
            "min must be below max on every axis, all finite",
        )?;
    }
    let common = Common {
        case,
        label: s.label.clone().unwrap_or_else(|| kind.name().to_string()),
        speed_goal: s.max_speed_mps.unwrap_or(DEFAULT_SPEED_MPS),
    };
    Ok((kind, common))
}

/// A figure-eight or circle segment's curve: the paper's figure-eight (or
/// a unit circle) with the segment's keys.
fn periodic_curve(kind: SegmentKind, s: &SegmentFile) -> Trajectory {
    if kind == SegmentKind::Figure8 {
        let Trajectory::Figure8 {
            rho,
            center,
            y_scale,
            z_amp,
            yaw_amp,
            ..
        } = Trajectory::paper_figure8(1.0)
        else {
            unreachable!("paper_figure8 is a figure8")
        };
        Trajectory::Figure8 {
            rho: s.rho.unwrap_or(rho),
            omega: s.omega.unwrap_or(1.0),
            center: s.center.unwrap_or(center),
            y_scale: s.y_scale.unwrap_or(y_scale),
            z_amp: s.z_amp.unwrap_or(z_amp),
            yaw_amp: s.yaw_amp.unwrap_or(yaw_amp),
        }
    } else {
        Trajectory::Circle {
            center: s.center.unwrap_or([0.0, 0.0, 1.0]),
            radius: s.radius.unwrap_or(1.0),
            omega: s.omega.unwrap_or(0.5),
            yaw: s.yaw.unwrap_or(0.0),
            face_tangent: s.face_tangent.unwrap_or(false),
        }
    }
}

/// The geofence of a segment holds its whole reference, sampled at 20 Hz
/// (a loader check; the bridge's own fence still clamps in flight).
fn check_fence(i: usize, g: &SegmentFence, trajectory: &Trajectory, duration: f64) -> Result<(), Invalid> {
    let steps = (duration * 20.0).ceil().min(2e6) as usize;
    for k in 0..=steps {
        let p = trajectory.sample(k as f64 / 20.0).pose;
        if !(0..3).all(|a| (g.min[a]..=g.max[a]).contains(&p[a])) {
            return Err(Invalid::new(
                &key(i, "geofence"),
                (g.min, g.max),
                &format!(
                    "the segment's reference leaves the box at {:.2} s ({:.2}, {:.2}, {:.2})",
                    k as f64 / 20.0,
                    p[0],
                    p[1],
                    p[2]
                ),
            ));
        }
    }
    Ok(())
}

/// The segments resolved so far: the pieces, the timeline, where the
/// reference ends and when.
#[derive(Default)]
struct Resolver {
    timeline: Timeline,
    pieces: Vec<Piece>,
    /// Where the reference is at the end of what is resolved so far (mission frame).
    cursor: Option<State>,
    t: f64,
    /// The last periodic segment: its curve and its phase at its end, for `continue`.
    last_periodic: Option<(Trajectory, f64)>,
}

impl Resolver {
    /// A take-off: the bridge climbs to its height before t = 0, so no piece.
    fn takeoff(&mut self, i: usize, s: &SegmentFile) -> Result<(), Invalid> {
        ensure(i == 0, &key(i, "kind"), "takeoff", "a takeoff must be the first segment")?;
        let h = s.height_m.unwrap_or(1.0);
        let max = crate::config::limits::MAX_EXTENT_M;
        ensure(
            h.is_finite() && (MIN_TAKEOFF_M..=max).contains(&h),
            &key(i, "height_m"),
            h,
            &format!("must be in [{MIN_TAKEOFF_M}, {max}] m"),
        )?;
        self.timeline.takeoff_height_m = Some(h);
        self.cursor = Some(State::new([0.0, 0.0, h, 0.0], [0.0; 4], [0.0; 4]));
        Ok(())
    }

    fn hover(&self, i: usize, s: &SegmentFile) -> Result<(Trajectory, f64), Invalid> {
        let d = positive(key(i, "duration_s"), s.duration_s.unwrap_or(f64::NAN)).map_err(|e| Invalid {
            reason: "a hover needs duration_s > 0".into(),
            ..e
        })?;
        let pose = s.pose.or(self.cursor.map(|c| c.pose)).unwrap_or([0.0, 0.0, 1.0, 0.0]);
        Ok((Trajectory::Hover { pose }, d))
    }

    fn goto(&self, i: usize, s: &SegmentFile, speed_goal: f64) -> Result<(Trajectory, f64), Invalid> {
        let to = s
            .pose
            .ok_or_else(|| Invalid::new(&key(i, "pose"), "absent", "a goto needs pose = [x, y, z, yaw]"))?;
        let from = self.cursor.map(|c| c.pose).unwrap_or(to);
        let d = match (s.duration_s, s.speed_mps) {
            (Some(d), None) => positive(key(i, "duration_s"), d)?,
            (None, speed) => {
                let v = positive(key(i, "speed_mps"), speed.unwrap_or(speed_goal))?;
                // Minimum-jerk peaks at 1.875 x the average speed.
                (1.875 * distance(&from, &to) / v)
                    .max(1.875 * wrap_pi(to[3] - from[3]).abs() / 0.5)
                    .max(1.0)
            }
            (Some(_), Some(_)) => return Err(Invalid::new(&key(i, "speed_mps"), "both", "give speed_mps or duration_s, not both")),
        };
        Ok((Trajectory::Segment { from, to, duration_s: d }, d))
    }

    fn periodic(&mut self, i: usize, kind: SegmentKind, s: &SegmentFile) -> Result<(Trajectory, f64), Invalid> {
        let base = periodic_curve(kind, s);
        base.validate().map_err(keyed(i))?;
        let omega = match &base {
            Trajectory::Figure8 { omega, .. } | Trajectory::Circle { omega, .. } => omega.abs(),
            _ => 1.0,
        };
        // One cycle of the figure-eight is 4 pi / omega (y runs at omega / 2).
        let period = if kind == SegmentKind::Figure8 { 4.0 } else { 2.0 } * std::f64::consts::PI / omega;
        let d = match (s.duration_s, s.cycles) {
            (Some(d), None) => positive(key(i, "duration_s"), d)?,
            (None, Some(c)) => positive(key(i, "cycles"), c)? * period,
            (None, None) => return Err(Invalid::new(&key(i, "duration_s"), "absent", "give duration_s or cycles")),
            (Some(_), Some(_)) => return Err(Invalid::new(&key(i, "cycles"), "both", "give duration_s or cycles, not both")),
        };
        let phase = match (s.continue_ == Some(true), &self.last_periodic) {
            (false, _) => 0.0,
            (true, Some((prev, phase_end))) if *prev == base => *phase_end,
            (true, _) => {
                return Err(Invalid::new(
                    &key(i, "continue"),
                    true,
                    "continue needs the segment just before to be the same curve (same kind and keys)",
                ))
            }
        };
        self.last_periodic = Some((base.clone(), phase + d));
        let tr = if phase > 0.0 {
            Trajectory::Phased {
                phase_s: phase,
                trajectory: Box::new(base),
            }
        } else {
            base
        };
        Ok((tr, d))
    }

    fn waypoints(&self, i: usize, s: &SegmentFile, speed_goal: f64) -> Result<(Trajectory, f64), Invalid> {
        let points = s.points.clone().unwrap_or_default();
        ensure(
            !points.is_empty(),
            &key(i, "points"),
            points.len(),
            "needs at least one [x, y, z, yaw]",
        )?;
        let hold_s = s.hold_s.unwrap_or(0.0);
        ensure(hold_s.is_finite() && hold_s >= 0.0, &key(i, "hold_s"), hold_s, "must be >= 0 s")?;
        let leg_s = match (s.leg_s, s.speed_mps) {
            (Some(l), None) => positive(key(i, "leg_s"), l)?,
            (None, speed) => {
                let v = positive(key(i, "speed_mps"), speed.unwrap_or(speed_goal))?;
                let longest = points.windows(2).map(|w| distance(&w[0], &w[1])).fold(0.0, f64::max);
                (1.875 * longest / v).max(1.0)
            }
            (Some(_), Some(_)) => return Err(Invalid::new(&key(i, "speed_mps"), "both", "give speed_mps or leg_s, not both")),
        };
        let tr = Trajectory::Waypoints { points, leg_s, hold_s };
        let d = tr.duration().unwrap_or(0.0).max(leg_s);
        Ok((tr, d))
    }

    /// A timeline entry of segment `i` from now on: `what` (kind, label),
    /// `span` (duration s, peak horizontal speed m/s).
    fn entry(&self, i: usize, s: &SegmentFile, common: &Common, what: (&str, String), span: (f64, f64)) -> TimelineEntry {
        let ((kind, label), (duration_s, peak)) = (what, span);
        TimelineEntry {
            start_s: self.t,
            duration_s,
            kind: kind.into(),
            label,
            segment: i,
            case: common.case,
            adaptation: s.adaptation,
            max_speed_mps: s.max_speed_mps,
            geofence: s.geofence,
            peak_speed_mps: peak,
        }
    }

    fn push(&mut self, entry: TimelineEntry, trajectory: Trajectory) {
        self.t += entry.duration_s;
        self.pieces.push(Piece {
            duration_s: entry.duration_s,
            trajectory,
        });
        self.timeline.entries.push(entry);
    }

    /// Continuity: blend from where the reference is into where segment `i` starts.
    fn blend_into(&mut self, i: usize, s: &SegmentFile, kind: SegmentKind, common: &Common, start: &State) -> Result<(), Invalid> {
        let Some(c) = self.cursor else { return Ok(()) };
        let gap_pose = distance(&c.pose, &start.pose);
        let gap_yaw = wrap_pi(start.pose[3] - c.pose[3]).abs();
        let gap_vel = (0..4).map(|a| (start.vel[a] - c.vel[a]).powi(2)).sum::<f64>().sqrt();
        if gap_pose <= POSE_TOL && gap_yaw <= POSE_TOL && gap_vel <= VEL_TOL {
            return Ok(());
        }
        let blend = blend_between(&c, start, s.blend_s, common.speed_goal)
            .map_err(|reason| Invalid::new(&key(i, "blend_s"), s.blend_s, &reason))?;
        let bt = Trajectory::Blend {
            from: c.pose,
            from_vel: c.vel,
            from_acc: c.acc,
            to: start.pose,
            to_vel: start.vel,
            to_acc: start.acc,
            duration_s: blend.duration(),
        };
        self.timeline.blends.push(format!(
            "blend of {:.2} s inserted before segment[{i}] ({}): {gap_pose:.2} m, {:.2} rad and {gap_vel:.2} m/s apart",
            blend.duration(),
            kind.name(),
            gap_yaw,
        ));
        let peak = bt.peak_kinematics().speed_xy;
        let entry = self.entry(i, s, common, ("blend", format!("into {}", common.label)), (blend.duration(), peak));
        self.push(entry, bt);
        Ok(())
    }

    /// Segment `i`'s curve, checked (finite, flyable, within its speed
    /// limit and its fence), after a blend into it if it starts elsewhere.
    fn add(&mut self, i: usize, s: &SegmentFile, kind: SegmentKind, common: Common, tr: (Trajectory, f64)) -> Result<(), Invalid> {
        let (trajectory, duration) = tr;
        if kind != SegmentKind::Figure8 && kind != SegmentKind::Circle {
            self.last_periodic = None;
        }
        trajectory.validate().map_err(keyed(i))?;
        ensure_flyable(&key(i, "kind"), &trajectory)?;
        let start = State::of(&trajectory.sample(0.0));
        self.blend_into(i, s, kind, &common, &start)?;
        let peak = trajectory.peak_kinematics().speed_xy;
        if let Some(v) = s.max_speed_mps {
            ensure(
                peak <= v * (1.0 + 1e-9),
                &key(i, "max_speed_mps"),
                v,
                &format!("the segment's reference peaks at {peak:.2} m/s; slow it down or raise the limit"),
            )?;
        }
        if let Some(g) = &s.geofence {
            check_fence(i, g, &trajectory, duration)?;
        }
        self.cursor = Some(State::of(&trajectory.sample(duration)));
        let label = common.label.clone();
        let entry = self.entry(i, s, &common, (kind.name(), label), (duration, peak));
        self.push(entry, trajectory);
        Ok(())
    }

    /// Ends moving (a figure-eight's last point): come to rest where it is.
    fn come_to_rest(&mut self) -> Result<(), Invalid> {
        let Some(c) = self.cursor else { return Ok(()) };
        let speed = (0..4).map(|a| c.vel[a].powi(2)).sum::<f64>().sqrt();
        if speed <= VEL_TOL {
            return Ok(());
        }
        let rest = State::new(std::array::from_fn(|a| c.pose[a] + 0.5 * c.vel[a]), [0.0; 4], [0.0; 4]);
        let blend = blend_between(&c, &rest, None, DEFAULT_SPEED_MPS.max(speed)).map_err(|r| Invalid::new("segment", "end", &r))?;
        let bt = Trajectory::Blend {
            from: c.pose,
            from_vel: c.vel,
            from_acc: c.acc,
            to: rest.pose,
            to_vel: [0.0; 4],
            to_acc: [0.0; 4],
            duration_s: blend.duration(),
        };
        self.timeline.blends.push(format!(
            "blend of {:.2} s appended to come to rest from {speed:.2} m/s",
            blend.duration()
        ));
        // The rest keeps what the last segment set.
        let last = self.timeline.entries.last().cloned();
        let entry = TimelineEntry {
            start_s: self.t,
            duration_s: blend.duration(),
            kind: "blend".into(),
            label: "to rest".into(),
            segment: last.as_ref().map_or(0, |e| e.segment),
            case: last.as_ref().and_then(|e| e.case),
            adaptation: last.as_ref().and_then(|e| e.adaptation),
            max_speed_mps: last.as_ref().and_then(|e| e.max_speed_mps),
            geofence: last.as_ref().and_then(|e| e.geofence),
            peak_speed_mps: bt.peak_kinematics().speed_xy,
        };
        self.push(entry, bt);
        Ok(())
    }
}

/// Resolve `segments` into the trajectory and its timeline.
pub fn resolve(segments: &[SegmentFile]) -> Result<(Trajectory, Timeline), Invalid> {
    ensure(!segments.is_empty(), "segment", 0, "a mission needs at least one segment")?;
    let mut r = Resolver::default();
    let n = segments.len();
    for (i, s) in segments.iter().enumerate() {
        let (kind, common) = check_common(i, s)?;
        let tr = match kind {
            SegmentKind::Takeoff => {
                r.takeoff(i, s)?;
                continue;
            }
            SegmentKind::Land => {
                ensure(i == n - 1, &key(i, "kind"), "land", "a land must be the last segment")?;
                r.timeline.lands = true;
                break;
            }
            SegmentKind::Hover => r.hover(i, s)?,
            SegmentKind::Goto => r.goto(i, s, common.speed_goal)?,
            SegmentKind::Figure8 | SegmentKind::Circle => r.periodic(i, kind, s)?,
            SegmentKind::Waypoints => r.waypoints(i, s, common.speed_goal)?,
        };
        r.add(i, s, kind, common, tr)?;
    }
    ensure(
        !r.pieces.is_empty(),
        "segment",
        segments.len(),
        "nothing to fly: give at least one hover, goto, figure8, circle or waypoints segment",
    )?;
    r.come_to_rest()?;
    let trajectory = Trajectory::Sequence { pieces: r.pieces };
    trajectory
        .validate()
        .map_err(|e| Invalid::new(&format!("segment.{}", e.key), e.value, &e.reason))?;
    ensure_flyable("segment", &trajectory)?;
    Ok((trajectory, r.timeline))
}

/// A blend from `a` to `b`: `given` seconds, or the shortest time from
/// [`MIN_BLEND_S`] up whose peak speed stays near `speed` m/s (and never
/// above the faster of both ends and `speed`).
fn blend_between(a: &State, b: &State, given: Option<f64>, speed: f64) -> Result<Quintic, String> {
    if let Some(d) = given {
        if !(d.is_finite() && d > 0.0 && d <= 600.0) {
            return Err("must be in (0, 600] s".into());
        }
        return Ok(Quintic::new(a, b, d));
    }
    let end_speed = |s: &State| s.vel[0].hypot(s.vel[1]).hypot(s.vel[2]);
    let limit = speed.max(end_speed(a)).max(end_speed(b)) * 1.25;
    let dist = ((b.pose[0] - a.pose[0]).powi(2) + (b.pose[1] - a.pose[1]).powi(2) + (b.pose[2] - a.pose[2]).powi(2)).sqrt();
    let mut d = (1.875 * dist / speed).max(MIN_BLEND_S);
    for _ in 0..40 {
        let q = Quintic::new(a, b, d);
        // Sampled, like the timeline's peak: the closed-form bound is loose by design.
        let peak = (0..=200)
            .map(|k| {
                let r = q.sample(d * k as f64 / 200.0);
                r.vel[0].hypot(r.vel[1]).hypot(r.vel[2])
            })
            .fold(0.0, f64::max);
        if peak <= limit {
            return Ok(q);
        }
        d *= 1.25;
    }
    Err(format!("no blend under {limit:.2} m/s within 600 s; give blend_s"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<(Trajectory, Timeline), Invalid> {
        #[derive(Deserialize)]
        struct F {
            segment: Vec<SegmentFile>,
        }
        let f: F = toml::from_str(text).expect("toml");
        resolve(&f.segment)
    }

    /// GIVEN any resolved mission WHEN it is sampled finely THEN pose and
    /// velocity never jump (blends fill every gap).
    fn assert_continuous(tr: &Trajectory) {
        let d = tr.duration().unwrap();
        let h = 0.005;
        let mut prev = tr.sample(0.0);
        let mut t = h;
        while t <= d {
            let r = tr.sample(t);
            for a in 0..3 {
                assert!(
                    (r.pose[a] - prev.pose[a]).abs() < 0.05,
                    "pose jump at {t}: {:?} -> {:?}",
                    prev.pose,
                    r.pose
                );
                assert!(
                    (r.vel[a] - prev.vel[a]).abs() < 0.1,
                    "velocity jump at {t}: {:?} -> {:?}",
                    prev.vel,
                    r.vel
                );
            }
            prev = r;
            t += h;
        }
    }

    #[test]
    fn limit_messages_name_the_limits_they_check() {
        let max_extent = crate::config::limits::MAX_EXTENT_M;
        let e = parse(&format!(
            "[[segment]]\nkind = \"takeoff\"\nheight_m = {}\n[[segment]]\nkind = \"hover\"\nduration_s = 5.0\n",
            max_extent + 1.0
        ))
        .unwrap_err();
        assert!(e.reason.contains(&format!("[{MIN_TAKEOFF_M}, {max_extent}]")), "{}", e.reason);
        let max_speed = crate::config::limits::MAX_SPEED_MPS;
        let e = parse(&format!(
            "[[segment]]\nkind = \"hover\"\nduration_s = 5.0\nmax_speed_mps = {}\n",
            max_speed * 2.0
        ))
        .unwrap_err();
        assert!(e.reason.contains(&format!("(0, {max_speed}]")), "{}", e.reason);
        let max_s = crate::mission::MAX_DURATION_S;
        let e = parse(&format!("[[segment]]\nkind = \"hover\"\nduration_s = {}\n", max_s + 1.0)).unwrap_err();
        assert!(
            e.reason.contains(&format!("{max_s}")) || e.reason.contains("hover needs"),
            "{}",
            e.reason
        );
        let e = parse(&format!(
            "[[segment]]\nkind = \"goto\"\npose = [1.0, 0.0, 1.0, 0.0]\nduration_s = {}\n",
            max_s + 1.0
        ))
        .unwrap_err();
        assert!(e.reason.contains(&format!("at most {max_s}")), "{}", e.reason);
    }

    #[test]
    fn segments_resolve_into_a_continuous_sequence_with_blends_said() {
        let (tr, tl) = parse(
            "[[segment]]\nkind = \"takeoff\"\nheight_m = 1.0\n\
             [[segment]]\nkind = \"hover\"\nduration_s = 2.0\n\
             [[segment]]\nkind = \"goto\"\npose = [1.0, 0.5, 1.2, 0.0]\nspeed_mps = 0.8\n\
             [[segment]]\nkind = \"figure8\"\nomega = 0.5\ncycles = 1.0\nadaptation = false\ncase = \"adaptive\"\n\
             [[segment]]\nkind = \"circle\"\ncenter = [0.0, 0.0, 1.0]\nradius = 1.0\nomega = 0.4\nduration_s = 10.0\nmax_speed_mps = 0.5\n\
             [[segment]]\nkind = \"waypoints\"\npoints = [[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 1.0, 0.0]]\nleg_s = 3.0\n\
             [[segment]]\nkind = \"land\"\n",
        )
        .unwrap();
        assert_continuous(&tr);
        assert!(tl.lands);
        assert_eq!(tl.takeoff_height_m, Some(1.0));
        // The hover starts at the take-off pose: no blend; the figure-eight
        // starts elsewhere and moving: blended, and said.
        assert_eq!(tl.entries[0].kind, "hover");
        assert_eq!(tl.entries[0].start_s, 0.0);
        assert!(tl.entries.iter().any(|e| e.kind == "blend" && e.label == "into figure8"));
        assert!(tl.blends.iter().any(|b| b.contains("segment[3] (figure8)")), "{:?}", tl.blends);
        let f8 = tl.entries.iter().find(|e| e.kind == "figure8").unwrap();
        assert!((f8.duration_s - 4.0 * std::f64::consts::PI / 0.5).abs() < 1e-9);
        assert_eq!(f8.adaptation, Some(false));
        assert_eq!(f8.case, Some(ControllerCase::Adaptive));
        assert!((tl.duration_s() - tr.duration().unwrap()).abs() < 1e-9);
        // The timeline and the trajectory agree on when each entry starts.
        let (i, e) = tl.at(f8.start_s + 1.0).unwrap();
        assert_eq!(e.kind, "figure8");
        assert_eq!(tl.entries[i].segment, 3);
        assert!(tl.render().contains("adaptation off"));
    }

    #[test]
    fn a_continued_figure8_carries_on_without_a_blend() {
        let (tr, tl) = parse(
            "[[segment]]\nkind = \"figure8\"\nomega = 1.0\nduration_s = 37.64\nadaptation = false\n\
             [[segment]]\nkind = \"figure8\"\nomega = 1.0\nduration_s = 20.0\ncontinue = true\nadaptation = true\n",
        )
        .unwrap();
        // Two figure-eight entries back to back, then the come-to-rest blend.
        assert_eq!(tl.entries[0].kind, "figure8");
        assert_eq!(tl.entries[1].kind, "figure8");
        assert!((tl.entries[1].start_s - 37.64).abs() < 1e-12);
        let paper = Trajectory::paper_figure8(1.0);
        for t in [0.0, 10.0, 37.63, 37.65, 50.0] {
            let (a, b) = (tr.sample(t), paper.sample(t));
            assert!((a.pose - b.pose).norm() < 1e-9 && (a.vel - b.vel).norm() < 1e-9, "at {t}");
        }
        assert_continuous(&tr);
        assert_eq!(tl.entries.last().unwrap().kind, "blend");
    }

    #[test]
    fn bad_segments_are_refused_with_the_key_and_why() {
        for (text, key, why) in [
            ("[[segment]]\nkind = \"hover\"\n", "segment[0].duration_s", "duration_s"),
            (
                "[[segment]]\nkind = \"hover\"\nduration_s = 1.0\nomega = 2.0\n",
                "segment[0].omega",
                "not a key of a hover",
            ),
            (
                "[[segment]]\nkind = \"hover\"\nduration_s = 1.0\n[[segment]]\nkind = \"takeoff\"\n",
                "segment[1].kind",
                "first",
            ),
            (
                "[[segment]]\nkind = \"land\"\n[[segment]]\nkind = \"hover\"\nduration_s = 1.0\n",
                "segment[0].kind",
                "last",
            ),
            ("[[segment]]\nkind = \"figure8\"\n", "segment[0].duration_s", "cycles"),
            (
                "[[segment]]\nkind = \"figure8\"\nduration_s = 5.0\ncontinue = true\n",
                "segment[0].continue",
                "same curve",
            ),
            (
                "[[segment]]\nkind = \"figure8\"\nduration_s = 5.0\nmax_speed_mps = 0.5\n",
                "segment[0].max_speed_mps",
                "peaks",
            ),
            (
                "[[segment]]\nkind = \"figure8\"\nduration_s = 5.0\ngeofence = { min = [-1.0, -1.0, 0.0], max = [1.0, 1.0, 2.0] }\n",
                "segment[0].geofence",
                "leaves the box",
            ),
            ("[[segment]]\nkind = \"goto\"\n", "segment[0].pose", "needs pose"),
            (
                "[[segment]]\nkind = \"hover\"\nduration_s = 1.0\ncase = \"magic\"\n",
                "segment[0].case",
                "must be",
            ),
            ("[[segment]]\nkind = \"land\"\n", "segment", "nothing to fly"),
            (
                "[[segment]]\nkind = \"figure8\"\nomega = 1e6\nduration_s = 5.0\n",
                "segment[0].kind",
                "at most",
            ),
        ] {
            let e = parse(text).unwrap_err();
            assert_eq!(e.key, key, "{text}: {e:?}");
            assert!(e.reason.contains(why), "{text}: {e:?}");
        }
    }
}
