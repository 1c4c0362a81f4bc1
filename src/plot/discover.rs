//! Finding a run directory's logs: its own `log.csv` or one per
//! subdirectory, with what `summary.json` and `identified.json` add.

use super::{PlotError, RunTraces};
use crate::log::{for_each_csv_row, Summary};
use std::path::{Path, PathBuf};

pub(super) fn find_runs(dir: &Path) -> Result<Vec<RunTraces>, PlotError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| PlotError::Io { path, source }
    };
    let summary = Summary::read(&dir.join("summary.json")).ok();
    let meta = |name: &str| {
        summary
            .as_ref()
            .and_then(|s| s.runs.iter().find(|r| r.name == name).map(|r| (r.case.clone(), Some(r.omega))))
    };
    let read = |name: String, case: String, omega: Option<f64>, csv: &Path| -> Result<RunTraces, PlotError> {
        let mut traces = RunTraces::new(name, case, omega);
        traces.xi_true = summary
            .as_ref()
            .and_then(|s| s.runs.iter().find(|r| r.name == traces.name).and_then(|r| r.xi_true));
        traces.xi_identified = csv.parent().and_then(|d| read_identified(&d.join("identified.json")));
        for_each_csv_row(csv, |r| traces.push(r)).map_err(io(csv))?;
        Ok(traces)
    };
    let mut runs = Vec::new();
    let direct = dir.join("log.csv");
    if direct.is_file() {
        let name = summary
            .as_ref()
            .and_then(|s| s.runs.first().map(|r| r.name.clone()))
            .unwrap_or_else(|| "flight".to_string());
        let (case, omega) = meta(&name).unwrap_or(("flight".to_string(), None));
        runs.push(read(name, case, omega, &direct)?);
    }
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    entries.sort();
    for sub in entries {
        let csv = sub.join("log.csv");
        if !csv.is_file() {
            continue;
        }
        let name = sub.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let (case, omega) = meta(&name).unwrap_or_else(|| (name.split('_').next().unwrap_or("run").to_string(), None));
        runs.push(read(name, case, omega, &csv)?);
    }
    if runs.is_empty() {
        return Err(PlotError::NoLogs(dir.to_path_buf()));
    }
    Ok(runs)
}

/// `xi` of an `identified.json` (identify's output), when present and whole.
fn read_identified(path: &Path) -> Option<[f64; 8]> {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    let xi: Vec<f64> = v.get("xi")?.as_array()?.iter().filter_map(|x| x.as_f64()).collect();
    <[f64; 8]>::try_from(xi).ok()
}
