//! Mission files: the trajectory a flight follows, how long, in which frame,
//! and what the vehicle does after it (`config/missions/*.toml`).
//!
//! ```toml
//! name = "figure8"
//! duration_s = 60.0      # s of trajectory tracking
//! origin = "start"       # positions relative to where the vehicle stood
//! end = "land"           # land | hold
//! [trajectory]
//! kind = "figure8"
//! omega = 1.0
//! ```

pub mod catalogue;
pub mod control;
pub mod progress;
pub mod segments;

pub use catalogue::{mission_catalogue, CatalogueEntry};
pub use progress::Progress;

use crate::config::{ensure, ensure_flyable, parse_toml, ConfigError, Invalid};
use crate::core::frames::Vec4;
use crate::core::trajectory::{Reference, Trajectory};
use segments::{SegmentFile, Timeline};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Frame the mission's positions are given in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MissionOrigin {
    /// Offsets from the vehicle's position and heading when the bridge took
    /// its first valid fix (on the ground, before take-off): the usual case,
    /// since a local NED origin is wherever the EKF started.
    #[default]
    Start,
    /// The autopilot's local frame itself (ENU of its NED origin).
    Local,
}

/// What follows the trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MissionEnd {
    /// Land, then disarm on the ground.
    #[default]
    Land,
    /// Hand over to the autopilot's hold/loiter mode, still flying.
    Hold,
}

/// The file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionFile {
    #[serde(default = "default_name")]
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Seconds of tracking; default the trajectory's own length (required
    /// for the periodic ones: figure8, circle, hover).
    pub duration_s: Option<f64>,
    #[serde(default)]
    pub origin: MissionOrigin,
    /// `land | hold`; a segment mission ends as its last segment says
    /// (`land`, or hold), and an `end` that contradicts it is refused.
    pub end: Option<MissionEnd>,
    /// Enter the trajectory from hover over this many seconds (its clock
    /// speeds up smoothly from 0; default 0, the pattern from its first
    /// instant). Counted in `duration_s`. Single-trajectory form only.
    #[serde(default)]
    pub ramp_in_s: f64,
    /// The single-trajectory form; or give `[[segment]]`s instead.
    pub trajectory: Option<Trajectory>,
    /// The segment form (`mission::segments`).
    #[serde(default)]
    pub segment: Vec<SegmentFile>,
}

fn default_name() -> String {
    "flight".into()
}

/// A validated mission.
#[derive(Debug, Clone, PartialEq)]
pub struct Mission {
    pub name: String,
    pub description: String,
    pub duration_s: f64,
    pub origin: MissionOrigin,
    pub end: MissionEnd,
    pub trajectory: Trajectory,
    /// What applies when (segment missions; `None` for the single-trajectory form).
    pub timeline: Option<Timeline>,
    pub source: PathBuf,
}

/// A [`MissionFile`] with its form resolved.
struct ResolvedFile {
    name: String,
    description: String,
    duration_s: Option<f64>,
    origin: MissionOrigin,
    end: MissionEnd,
    trajectory: Trajectory,
    timeline: Option<Timeline>,
}

/// The line (1-based) of `segment[i]`'s `key` in `text`, or of its
/// `[[segment]]` header, for keys the segment loader names.
fn segment_line(text: &str, key: &str) -> Option<usize> {
    let rest = key.strip_prefix("segment[")?;
    let (index, field) = rest.split_once(']')?;
    let index: usize = index.parse().ok()?;
    let field = field.trim_start_matches('.');
    let headers: Vec<usize> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| l.trim_start().starts_with("[[segment]]"))
        .map(|(n, _)| n)
        .collect();
    let start = *headers.get(index)?;
    let end = headers.get(index + 1).copied().unwrap_or(usize::MAX);
    let found = text
        .lines()
        .enumerate()
        .skip(start + 1)
        .take_while(|(n, _)| *n < end)
        .find(|(_, l)| {
            let l = l.trim_start();
            !field.is_empty() && l.starts_with(field) && l[field.len()..].trim_start().starts_with('=')
        });
    Some(found.map_or(start, |(n, _)| n) + 1)
}

/// Longest mission accepted (s): a day's battery many times over; catches unit slips.
pub const MAX_DURATION_S: f64 = 3600.0;

/// Shipped missions, embedded so the demo runs from any directory.
pub mod embedded {
    pub const FIGURE8: &str = include_str!("../../config/missions/figure8.toml");
    pub const FIGURE8_OUTDOOR: &str = include_str!("../../config/missions/figure8-outdoor.toml");
    pub const FIGURE8_W025: &str = include_str!("../../config/missions/paper-figure8-w025.toml");
    pub const FIGURE8_W05: &str = include_str!("../../config/missions/paper-figure8-w05.toml");
    pub const FIGURE8_W1: &str = include_str!("../../config/missions/paper-figure8-w1.toml");
    pub const FLIGHT_EXPERIMENT: &str = include_str!("../../config/missions/paper-flight-experiment.toml");
    pub const TOUR: &str = include_str!("../../config/missions/segments-tour.toml");
    /// Every shipped mission by file name (what `mission list` and a
    /// start-by-name on a waiting bridge offer when no directory is given).
    pub const ALL: [(&str, &str); 7] = [
        ("figure8.toml", FIGURE8),
        ("figure8-outdoor.toml", FIGURE8_OUTDOOR),
        ("paper-figure8-w025.toml", FIGURE8_W025),
        ("paper-figure8-w05.toml", FIGURE8_W05),
        ("paper-figure8-w1.toml", FIGURE8_W1),
        ("paper-flight-experiment.toml", FLIGHT_EXPERIMENT),
        ("segments-tour.toml", TOUR),
    ];
}

impl Mission {
    pub fn load(path: &Path) -> Result<Mission, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Mission::parse(&text, path)
    }

    /// Parse a mission; a refused segment is named with its line (`FILE:LINE`).
    pub fn parse(text: &str, path: &Path) -> Result<Mission, ConfigError> {
        let raw: MissionFile = parse_toml(text, path)?;
        Mission::from_file(raw, path).map_err(|e| {
            let at = segment_line(text, &e.key).map(|l| PathBuf::from(format!("{}:{l}", path.display())));
            e.in_file(at.as_deref().unwrap_or(path))
        })
    }

    pub fn from_file(raw: MissionFile, path: &Path) -> Result<Mission, Invalid> {
        ensure(
            raw.ramp_in_s.is_finite() && (0.0..=600.0).contains(&raw.ramp_in_s),
            "ramp_in_s",
            raw.ramp_in_s,
            "must be in 0..600 s",
        )?;
        let (trajectory, timeline) = match (raw.trajectory, raw.segment.is_empty()) {
            (Some(t), true) => (t.ramped_in(raw.ramp_in_s), None),
            (None, false) => {
                ensure(
                    raw.ramp_in_s == 0.0,
                    "ramp_in_s",
                    raw.ramp_in_s,
                    "segment missions blend between their segments; give ramp_in_s only with [trajectory]",
                )?;
                ensure(
                    raw.duration_s.is_none(),
                    "duration_s",
                    raw.duration_s,
                    "a segment mission takes its length from its segments",
                )?;
                let (t, tl) = segments::resolve(&raw.segment)?;
                (t, Some(tl))
            }
            (Some(_), false) => {
                return Err(Invalid::new(
                    "segment",
                    "with [trajectory]",
                    "give [trajectory] or [[segment]]s, not both",
                ))
            }
            (None, true) => return Err(Invalid::new("trajectory", "absent", "give a [trajectory] table or [[segment]]s")),
        };
        let end = match (&timeline, raw.end) {
            (None, e) => e.unwrap_or_default(),
            (Some(tl), e) => {
                let said = if tl.lands { MissionEnd::Land } else { MissionEnd::Hold };
                ensure(
                    e.is_none_or(|e| e == said),
                    "end",
                    e,
                    "a segment mission ends as its last segment says: land, or hold without one",
                )?;
                said
            }
        };
        let raw = ResolvedFile {
            name: raw.name,
            description: raw.description,
            duration_s: raw.duration_s,
            origin: raw.origin,
            end,
            trajectory,
            timeline,
        };
        raw.trajectory.validate().map_err(|e| Invalid {
            key: format!("trajectory.{}", e.key),
            value: e.value,
            reason: e.reason,
        })?;
        ensure_flyable("trajectory", &raw.trajectory)?;
        let duration_s = match (raw.duration_s, raw.trajectory.duration()) {
            (Some(d), _) => d,
            (None, Some(d)) => d,
            (None, None) => {
                return Err(Invalid::new(
                    "duration_s",
                    "absent",
                    "a periodic trajectory (figure8, circle, hover) needs duration_s",
                ))
            }
        };
        ensure(
            duration_s.is_finite() && duration_s > 0.0 && duration_s <= MAX_DURATION_S,
            "duration_s",
            duration_s,
            "must be in (0, 3600] s",
        )?;
        Ok(Mission {
            name: raw.name,
            description: raw.description,
            duration_s,
            origin: raw.origin,
            end: raw.end,
            trajectory: raw.trajectory,
            timeline: raw.timeline,
            source: path.to_path_buf(),
        })
    }

    /// The paper's figure-eight at `omega` for `duration_s`, 1 m above the start, then land.
    pub fn figure8(omega: f64, duration_s: f64) -> Mission {
        Mission {
            name: "figure8".into(),
            description: "the paper's figure-eight (eq. 31)".into(),
            duration_s,
            origin: MissionOrigin::Start,
            end: MissionEnd::Land,
            trajectory: Trajectory::paper_figure8(omega),
            timeline: None,
            source: PathBuf::from("figure8"),
        }
    }

    /// Angular rate of a figure-eight or circle (for summaries); 0 otherwise.
    pub fn omega(&self) -> f64 {
        let inner = match &self.trajectory {
            Trajectory::RampIn { trajectory, .. } => trajectory.as_ref(),
            t => t,
        };
        match inner {
            Trajectory::Figure8 { omega, .. } | Trajectory::Circle { omega, .. } => *omega,
            _ => 0.0,
        }
    }

    /// Replace the omega of a figure-eight or circle (`--omega`).
    pub fn with_omega(mut self, w: f64) -> Result<Mission, Invalid> {
        if self.omega() == 0.0 {
            return Err(Invalid::new("--omega", w, "only figure8 and circle trajectories have an omega"));
        }
        self.trajectory = self.trajectory.with_omega(w);
        self.trajectory.validate().map_err(|e| Invalid::new("--omega", w, &e.reason))?;
        ensure_flyable("--omega", &self.trajectory).map_err(|e| Invalid::new("--omega", w, &e.reason))?;
        Ok(self)
    }
}

/// The mission placed in the autopilot's local frame (paper ENU).
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedMission {
    pub trajectory: Trajectory,
    pub offset: [f64; 3],
    pub yaw_offset: f64,
    pub duration_s: f64,
    /// What applies when (segment missions).
    pub timeline: Option<std::sync::Arc<Timeline>>,
}

impl PlacedMission {
    /// Place `mission` given the vehicle's pose at the start.
    pub fn new(mission: &Mission, start_pose: &Vec4) -> PlacedMission {
        let (offset, yaw_offset) = match mission.origin {
            MissionOrigin::Start => ([start_pose[0], start_pose[1], start_pose[2]], start_pose[3]),
            MissionOrigin::Local => ([0.0; 3], 0.0),
        };
        PlacedMission {
            trajectory: mission.trajectory.clone(),
            offset,
            yaw_offset,
            duration_s: mission.duration_s,
            timeline: mission.timeline.clone().map(std::sync::Arc::new),
        }
    }

    /// Reference at mission time `t` in the local frame.
    #[inline]
    pub fn sample(&self, t: f64) -> Reference {
        self.trajectory.sample(t).shifted(self.offset, self.yaw_offset)
    }

    /// Where the mission starts, in the local frame.
    pub fn start_pose(&self) -> Vec4 {
        self.sample(0.0).pose
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_figure8_is_the_papers_at_one_metre() {
        let m = Mission::parse(embedded::FIGURE8, Path::new("figure8.toml")).unwrap();
        assert_eq!(m.duration_s, 60.0);
        assert_eq!(m.omega(), 1.0);
        // Entered from hover over 5 s (no jump to the pattern's 1.75 m/s).
        assert_eq!(m.trajectory, Trajectory::paper_figure8(1.0).ramped_in(5.0));
        assert_eq!(m.trajectory.sample(0.0).vel, Vec4::zeros());
        assert_eq!(m.end, MissionEnd::Land);
        // Placed at a vehicle standing at (5, -3, 0.1) facing north (psi = pi/2).
        let start = Vec4::new(5.0, -3.0, 0.1, std::f64::consts::FRAC_PI_2);
        let p = PlacedMission::new(&m, &start);
        let s = p.start_pose();
        assert!((s[2] - 1.1).abs() < 1e-12, "1 m above the start: {s}");
        assert!((s[0] - 5.1).abs() < 1e-12);
        assert!((s[3] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn ramp_in_is_checked_and_only_for_a_single_trajectory() {
        let with = |ramp: &str| format!("duration_s = 30.0\nramp_in_s = {ramp}\n[trajectory]\nkind = \"figure8\"\n");
        assert!(Mission::parse(&with("3.0"), Path::new("m.toml")).is_ok());
        for bad in ["-1.0", "nan", "1e9"] {
            let e = Mission::parse(&with(bad), Path::new("m.toml")).unwrap_err().to_string();
            assert!(e.contains("ramp_in_s"), "{bad}: {e}");
        }
        let seg = "ramp_in_s = 2.0\n[[segment]]\nkind = \"figure8\"\nduration_s = 3.0\n";
        let e = Mission::parse(seg, Path::new("m.toml")).unwrap_err().to_string();
        assert!(e.contains("ramp_in_s"), "{e}");
        // --omega reaches the pattern inside the ramp.
        let m = Mission::parse(&with("3.0"), Path::new("m.toml")).unwrap().with_omega(0.5).unwrap();
        assert_eq!(m.omega(), 0.5);
    }

    /// Every numeric key of each trajectory kind, for the property test.
    const MISSIONS: [&str; 7] = [
        "duration_s = 60.0\n[trajectory]\nkind = \"figure8\"\nrho = 1.75\nomega = 1.0\ncenter = [0.1, -0.2, 1.0]\ny_scale = 1.25\nz_amp = 0.5\nyaw_amp = 0.5\n",
        "duration_s = 60.0\n[trajectory]\nkind = \"circle\"\ncenter = [0.0, 0.0, 1.0]\nradius = 1.5\nomega = 0.5\nyaw = 0.3\n",
        "duration_s = 10.0\n[trajectory]\nkind = \"hover\"\npose = [0.0, 0.0, 1.0, 0.0]\n",
        "[trajectory]\nkind = \"segment\"\nfrom = [0.0, 0.0, 1.0, 0.0]\nto = [2.0, 1.0, 1.5, 0.5]\nduration_s = 4.0\n",
        "[trajectory]\nkind = \"waypoints\"\npoints = [[0.0, 0.0, 1.0, 0.0], [1.0, 1.0, 1.0, 0.0], [2.0, 0.0, 2.0, 1.0]]\nleg_s = 3.0\nhold_s = 1.0\n",
        "duration_s = 20.0\n[trajectory]\nkind = \"sequence\"\n[[trajectory.pieces]]\nduration_s = 5.0\n[trajectory.pieces.trajectory]\nkind = \"hover\"\npose = [0.0, 0.0, 1.0, 0.0]\n[[trajectory.pieces]]\nduration_s = 8.0\n[trajectory.pieces.trajectory]\nkind = \"circle\"\ncenter = [0.0, 0.0, 1.0]\nradius = 1.0\nomega = 0.8\n",
        "[[segment]]\nkind = \"takeoff\"\nheight_m = 1.0\n[[segment]]\nkind = \"hover\"\nduration_s = 1.0\n[[segment]]\nkind = \"goto\"\npose = [1.0, 0.5, 1.2, 0.3]\nspeed_mps = 0.8\n[[segment]]\nkind = \"figure8\"\nomega = 0.5\ncycles = 0.5\nmax_speed_mps = 2.0\n[[segment]]\nkind = \"circle\"\ncenter = [0.0, 0.0, 1.0]\nradius = 1.0\nomega = 0.4\nduration_s = 5.0\ngeofence = { min = [-2.0, -2.0, 0.0], max = [2.0, 2.0, 3.0] }\n[[segment]]\nkind = \"waypoints\"\npoints = [[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 1.0, 0.0]]\nleg_s = 2.0\nhold_s = 0.5\nblend_s = 2.0\n[[segment]]\nkind = \"land\"\n",
    ];

    /// Property-test cases per trajectory kind (listed in the closing note of issue 12).
    const MISSION_CASES: u32 = 2000;

    fn mission_never_panics(text: &str) {
        match Mission::parse(text, Path::new("m.toml")) {
            Ok(m) => {
                // Accepted: it places and samples to finite references.
                let p = PlacedMission::new(&m, &Vec4::new(1.0, 2.0, 0.0, 0.3));
                for t in [0.0, 0.5 * m.duration_s, m.duration_s] {
                    let r = p.sample(t);
                    assert!(
                        r.pose.iter().chain(r.vel.iter()).chain(r.acc.iter()).all(|x| x.is_finite()),
                        "{m:?}"
                    );
                }
            }
            Err(e) => crate::config::fuzz::assert_refusal_is_explained(&e),
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(MISSION_CASES))]
        #[test]
        fn every_mission_number_is_refused_or_accepted_never_a_panic(
            a in crate::config::fuzz::mutated(MISSIONS[0]),
            b in crate::config::fuzz::mutated(MISSIONS[1]),
            c in crate::config::fuzz::mutated(MISSIONS[2]),
            d in crate::config::fuzz::mutated(MISSIONS[3]),
            e in crate::config::fuzz::mutated(MISSIONS[4]),
            f in crate::config::fuzz::mutated(MISSIONS[5]),
            g in crate::config::fuzz::mutated(MISSIONS[6]),
        ) {
            for text in [a, b, c, d, e, f, g] {
                mission_never_panics(&text);
            }
        }
    }

    #[test]
    fn every_template_is_a_valid_mission() {
        for m in MISSIONS {
            Mission::parse(m, Path::new("m.toml")).unwrap_or_else(|e| panic!("{m}: {e}"));
        }
    }

    #[test]
    fn trajectories_no_multicopter_can_fly_are_refused() {
        for (traj, what) in [
            ("kind = \"figure8\"\nomega = 1e6\n", "horizontal speed"),
            ("kind = \"figure8\"\nrho = 1e308\n", "speed"),
            (
                "kind = \"circle\"\ncenter = [0.0, 0.0, 1.0]\nradius = 3.0\nomega = 5.0\n",
                "a multicopter flies at most",
            ),
        ] {
            let text = format!("duration_s = 10.0\n[trajectory]\n{traj}");
            let e = Mission::parse(&text, Path::new("m.toml")).unwrap_err().to_string();
            assert!(e.contains("trajectory") && e.contains(what), "{e}");
        }
        let m = Mission::figure8(1.0, 10.0);
        let e = m.with_omega(1e6).unwrap_err();
        assert!(e.key == "--omega" && e.reason.contains("at most"), "{e:?}");
    }

    #[test]
    fn a_refused_segment_is_named_with_file_line_key_and_reason() {
        let text =
            "name = \"m\"\n[[segment]]\nkind = \"hover\"\nduration_s = 2.0\n[[segment]]\nkind = \"figure8\"\nomega = 1.0\ncycles = -1.0\n";
        let e = Mission::parse(text, Path::new("m.toml")).unwrap_err().to_string();
        assert!(e.starts_with("m.toml:8: segment[1].cycles = -1.0: "), "{e}");
        let m = Mission::parse(&text.replace("-1.0", "1.0"), Path::new("m.toml")).unwrap();
        assert_eq!(m.end, MissionEnd::Hold, "no land segment: hold");
        assert!(m.timeline.is_some());
        let e = Mission::parse(&format!("end = \"land\"\n{}", text.replace("-1.0", "1.0")), Path::new("m.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("end") && e.contains("last segment"), "{e}");
        let e = Mission::parse("duration_s = 3.0\n", Path::new("m.toml")).unwrap_err().to_string();
        assert!(e.contains("[[segment]]"), "{e}");
    }

    #[test]
    fn every_shipped_mission_loads() {
        for (name, text) in embedded::ALL {
            let m = Mission::parse(text, Path::new(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(m.duration_s > 0.0);
        }
        let m = Mission::parse(embedded::FLIGHT_EXPERIMENT, Path::new("x.toml")).unwrap();
        let tl = m.timeline.unwrap();
        let on = tl.entries.iter().find(|e| e.adaptation == Some(true)).unwrap();
        assert!((on.start_s - 37.64).abs() < 1e-9, "{}", tl.render());
    }

    #[test]
    fn invalid_missions_are_refused_with_key_value_reason() {
        let e = Mission::parse("[trajectory]\nkind = \"figure8\"\n", Path::new("m.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("duration_s") && e.contains("periodic"), "{e}");
        let e = Mission::parse("duration_s = -1.0\n[trajectory]\nkind = \"figure8\"\n", Path::new("m.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("duration_s") && e.contains("-1.0"), "{e}");
        let e = Mission::parse(
            "duration_s = 5.0\nbogus = 1\n[trajectory]\nkind = \"figure8\"\n",
            Path::new("m.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("bogus"), "{e}");
        let seg = "[trajectory]\nkind = \"segment\"\nfrom = [0.0, 0.0, 1.0, 0.0]\nto = [1.0, 0.0, 1.0, 0.0]\nduration_s = 4.0\n";
        assert_eq!(Mission::parse(seg, Path::new("m.toml")).unwrap().duration_s, 4.0);
        assert!(Mission::parse(seg, Path::new("m.toml")).unwrap().with_omega(2.0).is_err());
    }
}
