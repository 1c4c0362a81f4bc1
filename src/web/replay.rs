//! A finished run directory as the page's data: `log.csv` thinned to at
//! most [`REPLAY_MAX_SAMPLES`] samples, the true xi from `summary.json`, the
//! identified xi from `identified.json`, and the event timeline from
//! `events.jsonl` when the run has one.

use super::feed::{LiveDelta, LiveEvent, LiveSample};
use super::WebInfo;
use crate::log::{for_each_csv_row, Summary};
use std::io::BufRead;
use std::path::{Path, PathBuf};

/// Samples sent to the page at most; a longer log is thinned evenly.
pub const REPLAY_MAX_SAMPLES: usize = 20_000;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{0}: no log.csv (a run directory of fly, demo or sim holds one)")]
    NoLog(PathBuf),
    #[error("read {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}: log.csv holds no row")]
    Empty(PathBuf),
}

/// The page's info and data for `dir` (a run directory or its `log.csv`).
pub fn load(path: &Path) -> Result<(WebInfo, LiveDelta), ReplayError> {
    let (dir, log) = if path.is_file() {
        (path.parent().unwrap_or(Path::new(".")).to_path_buf(), path.to_path_buf())
    } else {
        (path.to_path_buf(), path.join("log.csv"))
    };
    if !log.is_file() {
        return Err(ReplayError::NoLog(path.to_path_buf()));
    }
    let read_err = |p: &Path| {
        let p = p.to_path_buf();
        move |source| ReplayError::Read { path: p, source }
    };
    // Two passes: the row count picks the stride, so memory stays at the
    // samples kept whatever the log's length.
    let rows = for_each_csv_row(&log, |_| {}).map_err(read_err(&log))?;
    if rows == 0 {
        return Err(ReplayError::Empty(log));
    }
    let stride = (rows as usize).div_ceil(REPLAY_MAX_SAMPLES).max(1);
    let mut samples = Vec::with_capacity((rows as usize / stride) + 2);
    let mut k = 0usize;
    let mut last = None;
    for_each_csv_row(&log, |r| {
        if k.is_multiple_of(stride) {
            samples.push(LiveSample::from_row(r));
            last = None;
        } else {
            last = Some(LiveSample::from_row(r));
        }
        k += 1;
    })
    .map_err(read_err(&log))?;
    // The final row always: the run's end state.
    samples.extend(last);
    let summary = Summary::read(&dir.join("summary.json")).ok();
    let run = summary.as_ref().and_then(|s| s.runs.first().cloned());
    let xi_identified = read_identified(&dir.join("identified.json"));
    let events = read_events(&dir.join("events.jsonl"));
    let title = match &run {
        Some(r) => format!("{} ({}), {}", r.name, r.case, dir.display()),
        None => dir.display().to_string(),
    };
    let info = WebInfo {
        mode: "replay",
        title,
        source: "run directory".into(),
        xi_true: run.as_ref().and_then(|r| r.xi_true),
        xi_identified,
        duration_s: run.as_ref().map(|r| r.duration_s),
    };
    let n = samples.len() as u64;
    let ne = events.len() as u64;
    let phase = match &run {
        Some(r) if r.failsafes.is_empty() => "finished".to_string(),
        Some(r) => format!("finished; failsafes: {}", r.failsafes.join("; ")),
        None => "finished (no summary.json)".to_string(),
    };
    Ok((
        info,
        LiveDelta {
            phase,
            from: 0,
            samples,
            events_from: 0,
            events,
            closed: true,
            next_sample: n,
            next_event: ne,
        },
    ))
}

/// `xi` of an `identified.json` (or an `xi.json`), when present and whole.
fn read_identified(path: &Path) -> Option<[f64; 8]> {
    let text = std::fs::read_to_string(path).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let xi = v.get("xi")?.as_array()?;
    let vals: Vec<f64> = xi.iter().filter_map(|x| x.as_f64()).collect();
    <[f64; 8]>::try_from(vals).ok()
}

/// One timeline entry per line of `events.jsonl`: its `t` (or `t_s`),
/// `kind` (or `type`) and the rest of the line as text. Lines that are not
/// JSON objects are skipped.
fn read_events(path: &Path) -> Vec<LiveEvent> {
    let Ok(f) = std::fs::File::open(path) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for line in std::io::BufReader::new(f).lines().map_while(Result::ok) {
        let Ok(serde_json::Value::Object(mut m)) = serde_json::from_str::<serde_json::Value>(&line) else {
            continue;
        };
        let t_s = ["t", "t_s", "time_s"]
            .iter()
            .find_map(|k| m.remove(*k).and_then(|v| v.as_f64()))
            .unwrap_or(f64::NAN);
        let kind = ["kind", "type", "event"]
            .iter()
            .find_map(|k| m.remove(*k).and_then(|v| v.as_str().map(str::to_string)))
            .unwrap_or_else(|| "event".into());
        let text = serde_json::Value::Object(m).to_string();
        out.push(LiveEvent { t_s, kind, text });
        if out.len() >= super::feed::EVENTS_CAP {
            break;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::frames::Vec4;
    use crate::log::{CsvLog, LogRow};

    #[test]
    fn a_long_log_is_thinned_and_keeps_its_last_row() {
        let dir = tempfile::tempdir().unwrap();
        let mut csv = CsvLog::create(&dir.path().join("log.csv")).unwrap();
        let n = REPLAY_MAX_SAMPLES * 3 + 7;
        for k in 0..n {
            let t = k as f64 / 30.0;
            csv.write(&LogRow {
                t,
                pose: Vec4::new(t, 0.0, 1.0, 0.0),
                reference: Vec4::zeros(),
                vel_body: Vec4::zeros(),
                u: Vec4::zeros(),
                xi: crate::core::model::Xi::repeat(0.5),
                e: 0.25,
                truth: None,
            })
            .unwrap();
        }
        csv.flush().unwrap();
        std::fs::write(dir.path().join("identified.json"), r#"{"xi":[1,2,3,4,5,6,7,8]}"#).unwrap();
        std::fs::write(
            dir.path().join("events.jsonl"),
            "{\"t\":1.5,\"kind\":\"failsafe\",\"what\":\"x\"}\nnot json\n",
        )
        .unwrap();
        let (info, d) = load(dir.path()).unwrap();
        assert_eq!(info.mode, "replay");
        assert!(d.samples.len() <= REPLAY_MAX_SAMPLES + 1, "{}", d.samples.len());
        assert!(d.samples.len() > REPLAY_MAX_SAMPLES / 2);
        assert_eq!(d.samples.last().unwrap().t, ((n - 1) as f64 / 30.0 * 1e4).round() / 1e4);
        assert_eq!(info.xi_identified, Some([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]));
        assert_eq!(d.events.len(), 1);
        assert_eq!(d.events[0].kind, "failsafe");
        assert!(d.closed);
    }

    #[test]
    fn a_directory_without_a_log_is_refused_clearly() {
        let dir = tempfile::tempdir().unwrap();
        let e = load(dir.path()).unwrap_err();
        assert!(e.to_string().contains("no log.csv"), "{e}");
    }
}
