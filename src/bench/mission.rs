//! A mission flown by the real bridge against the in-process SITL
//! (`quadapt bench mission NAME`), on the simulated clock by default, and
//! what its error did before and after adaptation was switched on: the
//! paper's flight experiment (adaptation on at 37.64 s) end to end in CI.

use super::flight::{fly, BenchError, ClockKind, FlightResult, FlightSpec};
use crate::mission::segments::Timeline;
use crate::mission::Mission;
use serde::Serialize;
use std::path::Path;

/// The error `e` (DESIGN.md: the position error norm, m) over one span of mission time.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorWindow {
    pub name: String,
    pub from_s: f64,
    pub to_s: f64,
    pub samples: usize,
    pub mean_m: f64,
    /// Variance of `e` about its mean over the window (m^2).
    pub variance_m2: f64,
    pub rms_m: f64,
}

/// The flight and its error windows.
#[derive(Debug, Clone, Serialize)]
pub struct MissionBench {
    pub mission: String,
    /// Mission time adaptation is switched on (the first timeline entry
    /// with adaptation on after one with it off), if it is.
    pub adaptation_on_s: Option<f64>,
    /// `before` (0 .. switch), `after` (switch .. end of the adapting
    /// entries) and `last` (the last `tail_s` of them), or `all` when
    /// the mission never switches.
    pub windows: Vec<ErrorWindow>,
    pub flight: FlightResult,
}

impl MissionBench {
    pub fn window(&self, name: &str) -> Option<&ErrorWindow> {
        self.windows.iter().find(|w| w.name == name)
    }
}

/// Statistics of `e` over the samples with `from <= t < to`; `None` when empty.
pub fn error_window(name: &str, samples: &[(f64, f64)], from_s: f64, to_s: f64) -> Option<ErrorWindow> {
    let e: Vec<f64> = samples
        .iter()
        .filter(|(t, e)| *t >= from_s && *t < to_s && e.is_finite())
        .map(|(_, e)| *e)
        .collect();
    if e.is_empty() {
        return None;
    }
    let n = e.len() as f64;
    let mean = e.iter().sum::<f64>() / n;
    let variance = e.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    let rms = (e.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
    Some(ErrorWindow {
        name: name.to_string(),
        from_s,
        to_s,
        samples: e.len(),
        mean_m: mean,
        variance_m2: variance,
        rms_m: rms,
    })
}

/// Where adaptation comes on, and where the adapting stretch ends: the
/// first entry with adaptation on after one with it off, up to the next
/// entry that is not an adapting segment of the file (the blend to rest
/// the loader appends and the landing are not the tracking measured).
pub fn adaptation_switch(timeline: &Timeline) -> Option<(f64, f64)> {
    let entries = &timeline.entries;
    let on = (1..entries.len()).find(|&i| entries[i].adaptation == Some(true) && entries[i - 1].adaptation == Some(false))?;
    let mut end = entries[on].start_s + entries[on].duration_s;
    for e in &entries[on + 1..] {
        if e.adaptation != Some(true) || e.kind == "blend" || e.kind == "land" {
            break;
        }
        end = e.start_s + e.duration_s;
    }
    Some((entries[on].start_s, end))
}

/// The windows of [`MissionBench`] from `(t, e)` samples.
pub fn error_windows(samples: &[(f64, f64)], timeline: Option<&Timeline>, tail_s: f64) -> (Option<f64>, Vec<ErrorWindow>) {
    match timeline.and_then(adaptation_switch) {
        Some((on, end)) => {
            let windows = [
                error_window("before", samples, 0.0, on),
                error_window("after", samples, on, end),
                error_window("last", samples, (end - tail_s).max(on), end),
            ];
            (Some(on), windows.into_iter().flatten().collect())
        }
        None => (None, error_window("all", samples, 0.0, f64::INFINITY).into_iter().collect()),
    }
}

/// A shipped mission by name, or a mission file.
pub fn find_mission(name_or_path: &str) -> Result<Mission, BenchError> {
    let path = Path::new(name_or_path);
    if path.is_file() {
        return Mission::load(path).map_err(|e| BenchError::Setup(e.to_string()));
    }
    let all = crate::mission::mission_catalogue(None);
    all.iter()
        .find(|m| m.name == name_or_path)
        .map(|m| m.mission.clone())
        .ok_or_else(|| {
            let names: Vec<&str> = all.iter().map(|m| m.name.as_str()).collect();
            BenchError::Setup(format!("no mission {name_or_path:?}: give a file or one of {}", names.join(", ")))
        })
}

/// Fly `mission` on `clock` with its logs in `out`.
pub fn fly_mission(mission: Mission, clock: ClockKind, tail_s: f64, out: &Path) -> Result<MissionBench, BenchError> {
    let mut spec = FlightSpec::new(&mission.name, mission.duration_s);
    let timeline = mission.timeline.clone();
    let name = mission.name.clone();
    spec.mission = Some(mission);
    let flight = fly(&spec, clock, out)?;
    let rows = crate::log::read_csv(&out.join("log.csv")).map_err(|source| BenchError::Io {
        what: format!("read {}", out.join("log.csv").display()),
        source,
    })?;
    let samples: Vec<(f64, f64)> = rows.iter().map(|r| (r.t, r.e)).collect();
    let (adaptation_on_s, windows) = error_windows(&samples, timeline.as_ref(), tail_s);
    Ok(MissionBench {
        mission: name,
        adaptation_on_s,
        windows,
        flight,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_split_at_the_switch_and_measure_the_spread() {
        let m = find_mission("paper-flight-experiment").unwrap();
        let tl = m.timeline.as_ref().unwrap();
        let (on, end) = adaptation_switch(tl).unwrap();
        assert!((on - 37.64).abs() < 1e-9 && (end - 90.0).abs() < 1e-9, "{on} {end}");
        // e alternates 0.1 +- 0.05 before, is 0.02 flat after.
        let samples: Vec<(f64, f64)> = (0..900)
            .map(|k| {
                let t = k as f64 * 0.1;
                (
                    t,
                    if t < on {
                        0.1 + if k % 2 == 0 { 0.05 } else { -0.05 }
                    } else {
                        0.02
                    },
                )
            })
            .collect();
        let (switch, w) = error_windows(&samples, Some(tl), 30.0);
        assert_eq!(switch, Some(on));
        let by = |n: &str| w.iter().find(|x| x.name == n).unwrap();
        assert!((by("before").variance_m2 - 0.0025).abs() < 1e-4, "{:?}", by("before"));
        assert!((by("before").mean_m - 0.1).abs() < 1e-3);
        assert!(by("after").variance_m2 < 1e-12 && (by("after").rms_m - 0.02).abs() < 1e-12);
        assert_eq!((by("last").from_s, by("last").to_s, by("last").samples), (60.0, 90.0, 300));
        // A mission that never switches: one window; nothing to measure: none.
        let plain = Mission::figure8(1.0, 10.0);
        assert_eq!(error_windows(&samples, plain.timeline.as_ref(), 30.0).1[0].name, "all");
        assert!(error_window("x", &samples, 100.0, 200.0).is_none());
        assert!(find_mission("no-such-mission")
            .unwrap_err()
            .to_string()
            .contains("paper-flight-experiment"));
    }
}
