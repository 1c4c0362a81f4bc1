//! Figures like the paper's, as self-contained SVG: |e(t)| of every case
//! (Fig. 3, on a linear or a log10 axis), xi_hat(t) (Fig. 4; and one panel
//! per parameter with the plant's true xi and an identified xi beside it,
//! `fig4_xi_panels*.svg`) and the XY path against the reference (Fig. 5).
//! Written by hand rather than through a plotting crate: line charts are
//! all we need, and SVG needs no fonts or system libraries.

mod charts;
mod decimate;
mod discover;
mod traces;

pub use charts::{chart, line_chart, xi_panels, Series, YScale};
pub use decimate::{decimate, lttb, Decimator, PATH_POINTS, SERIES_POINTS};
pub use traces::RunTraces;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}: no log.csv found (looked in the directory and one level down)")]
    NoLogs(PathBuf),
}

/// Which figures a run gets beyond the default ones.
#[derive(Debug, Clone, Copy, Default)]
pub struct PlotOptions {
    /// Fig. 3, |e(t)|, on a log10 axis (small errors late in a run show).
    pub log_error: bool,
}

/// Render Fig. 3-5 style plots for the run directory `dir` from its
/// `log.csv` files; returns the files written.
pub fn render_run(dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    render_run_with(dir, PlotOptions::default())
}

/// [`render_run`] with options.
pub fn render_run_with(dir: &Path, opts: PlotOptions) -> Result<Vec<PathBuf>, PlotError> {
    let runs = discover::find_runs(dir)?;
    render_traces_with(dir, &runs, opts)
}

/// Render Fig. 3-5 style plots of `runs` into `dir`; returns the files written.
pub fn render_traces(dir: &Path, runs: &[RunTraces]) -> Result<Vec<PathBuf>, PlotError> {
    render_traces_with(dir, runs, PlotOptions::default())
}

/// [`render_traces`] with options.
pub fn render_traces_with(dir: &Path, runs: &[RunTraces], opts: PlotOptions) -> Result<Vec<PathBuf>, PlotError> {
    // Group by omega (as text, so 0.25 and 0.250 do not split); unknown omega in one group.
    let mut groups: BTreeMap<String, Vec<&RunTraces>> = BTreeMap::new();
    for r in runs {
        let key = r.omega.map(|w| format!("w{w}")).unwrap_or_default();
        groups.entry(key).or_default().push(r);
    }
    let groups: Vec<(String, Vec<&RunTraces>)> = groups.into_iter().collect();
    // Groups are independent: render them over the cores; collected in
    // group order, so the file list is the same at any core count.
    use rayon::prelude::*;
    let results: Vec<Result<Vec<PathBuf>, PlotError>> = groups.par_iter().map(|(key, group)| render_group(dir, key, group, opts)).collect();
    let mut written = Vec::new();
    for r in results {
        written.extend(r?);
    }
    Ok(written)
}

/// Fig. 3-5 of one omega group (`key` = "w1", or "" when omega is unknown).
fn render_group(dir: &Path, key: &str, group: &[&RunTraces], opts: PlotOptions) -> Result<Vec<PathBuf>, PlotError> {
    let mut written = Vec::new();
    let mut write = |file: String, svg: String| -> Result<(), PlotError> {
        let path = dir.join(file);
        std::fs::write(&path, svg).map_err(|source| PlotError::Io {
            path: path.clone(),
            source,
        })?;
        written.push(path);
        Ok(())
    };
    let suffix = if key.is_empty() { String::new() } else { format!("_{key}") };
    let label = if key.is_empty() {
        String::new()
    } else {
        format!(" (omega = {} rad/s)", &key[1..])
    };
    // Each run's error on its estimate, and against the truth (dashed) where the simulator sent one.
    let errors: Vec<Series> = group
        .iter()
        .flat_map(|r| {
            let truth = r.has_truth().then(|| Series {
                name: format!("{} (truth)", r.case),
                points: r.truth_error.points(SERIES_POINTS),
                dashed: true,
            });
            std::iter::once(Series {
                name: r.case.clone(),
                points: r.error.points(SERIES_POINTS),
                dashed: false,
            })
            .chain(truth)
        })
        .collect();
    let (scale, scale_label) = if opts.log_error {
        (YScale::Log, ", log scale")
    } else {
        (YScale::Linear, "")
    };
    write(
        format!("fig3_error{suffix}.svg"),
        chart(
            &format!("Tracking error |e(t)|{label}{scale_label}"),
            "t [s]",
            "|e| [m, rad]",
            &errors,
            false,
            scale,
        ),
    )?;

    if let Some((adaptive, xi)) = group
        .iter()
        .filter(|r| RunTraces::shows_xi(&r.case))
        .find_map(|r| r.xi.as_ref().map(|xi| (r, xi)))
    {
        let xi_points: Vec<Vec<(f64, f64)>> = xi.iter().map(|d| d.points(SERIES_POINTS)).collect();
        let truth = adaptive.xi_true.or_else(|| group.iter().find_map(|r| r.xi_true));
        write(
            format!("fig4_xi_panels{suffix}.svg"),
            xi_panels(
                &format!("xi_hat(t) beside the true and identified xi, {}{label}", adaptive.name),
                &xi_points,
                truth.as_ref(),
                adaptive.xi_identified.as_ref(),
            ),
        )?;
        let xi: Vec<Series> = xi_points
            .into_iter()
            .enumerate()
            .map(|(j, points)| Series {
                name: format!("xi{}", j + 1),
                points,
                dashed: false,
            })
            .collect();
        write(
            format!("fig4_xi{suffix}.svg"),
            line_chart(
                &format!("Adapted parameters xi_hat(t), {}{label}", adaptive.name),
                "t [s]",
                "xi_hat",
                &xi,
                false,
            ),
        )?;
    }

    let mut paths: Vec<Series> = group
        .iter()
        .find_map(|r| r.reference.as_ref())
        .map(|reference| Series {
            name: "reference".to_string(),
            points: reference.points(PATH_POINTS),
            dashed: true,
        })
        .into_iter()
        .collect();
    paths.extend(group.iter().map(|r| Series {
        name: r.case.clone(),
        points: r.path.points(PATH_POINTS),
        dashed: false,
    }));
    paths.extend(group.iter().filter(|r| r.has_truth()).map(|r| Series {
        name: format!("{} (truth)", r.case),
        points: r.truth_path.points(PATH_POINTS),
        dashed: true,
    }));
    write(
        format!("fig5_xy{suffix}.svg"),
        line_chart(&format!("XY path{label}"), "x [m]", "y [m]", &paths, true),
    )?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::{LogRow, Summary};

    #[test]
    fn a_run_directory_gets_its_true_and_identified_xi_drawn() {
        let dir = tempfile::tempdir().unwrap();
        let mut csv = crate::log::CsvLog::create(&dir.path().join("log.csv")).unwrap();
        for k in 0..300 {
            let t = k as f64 / 30.0;
            csv.write(&LogRow {
                t,
                pose: crate::core::frames::Vec4::new(t.cos(), t.sin(), 1.0, 0.0),
                reference: crate::core::frames::Vec4::new(t.cos(), t.sin(), 1.0, 0.0),
                vel_body: crate::core::frames::Vec4::zeros(),
                u: crate::core::frames::Vec4::zeros(),
                xi: crate::core::model::Xi::repeat(1.0 - 0.002 * k as f64),
                e: 0.5 * (-t).exp(),
                // The simulator's truth from 5 s on.
                truth: (k >= 150).then(|| crate::log::truth::TruthRow {
                    pose: crate::core::frames::Vec4::new(t.cos() + 0.1, t.sin(), 1.0, 0.0),
                    e: 0.1,
                }),
            })
            .unwrap();
        }
        csv.flush().unwrap();
        let mut run = crate::log::RunSummary::new("flight1".into(), "flight", 1.0, 10.0, 30.0, Default::default(), [0.4; 8]);
        run.xi_true = Some([0.25; 8]);
        Summary { runs: vec![run] }.write(&dir.path().join("summary.json")).unwrap();
        std::fs::write(dir.path().join("identified.json"), r#"{"xi":[0.3,0.3,0.3,0.3,0.3,0.3,0.3,0.3]}"#).unwrap();
        let files = render_run_with(dir.path(), PlotOptions { log_error: true }).unwrap();
        let names: Vec<String> = files
            .iter()
            .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert!(names.contains(&"fig4_xi_panels_w1.svg".to_string()), "{names:?}");
        let panels = std::fs::read_to_string(dir.path().join("fig4_xi_panels_w1.svg")).unwrap();
        assert!(panels.contains("true 0.25") && panels.contains("identified 0.3"));
        let fig3 = std::fs::read_to_string(dir.path().join("fig3_error_w1.svg")).unwrap();
        assert!(fig3.contains("log scale") && fig3.contains(">0.01<"), "the log-scale |e(t)|");
        // Against the truth too, dashed, in the error and the path.
        assert!(fig3.contains(">flight (truth)<") && fig3.contains("stroke-dasharray"), "{fig3}");
        let fig5 = std::fs::read_to_string(dir.path().join("fig5_xy_w1.svg")).unwrap();
        assert!(fig5.contains(">flight (truth)<"));
    }
}
