//! `quadapt identify`: least-squares identification of xi from a run's
//! `log.csv` (src/identify.rs), compared with the run's final xi_hat and,
//! when the run's summary knows it, the true xi; writes `identified.json`.

use crate::core::control::ModelFrame;
use crate::core::identify::{identify, AxisFit, Identification, IdentifyOptions, Sample};
use crate::log::Summary;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct IdentifyArgs {
    #[command(subcommand)]
    pub what: Option<IdentifyWhat>,
    /// A run directory (from `sim`, `fly` or `demo`) or its `log.csv`.
    #[arg(required = true)]
    pub run: Option<PathBuf>,
    /// Print identified.json to stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// The frame the run's model was in: body (the paper's, AR.Drone) or
    /// world (profiles with `frame = "world"`: PX4, ArduPilot).
    #[arg(long, value_enum, default_value = "body")]
    pub frame: FrameArg,
    /// Cut-off of the Butterworth low-pass applied to u and v alike (Hz).
    #[arg(long, default_value_t = crate::core::identify::DEFAULT_CUTOFF_HZ)]
    pub cutoff_hz: f64,
    /// Longest command-to-response delay scanned (s).
    #[arg(long, default_value_t = crate::core::identify::DEFAULT_MAX_DELAY_S)]
    pub max_delay: f64,
    /// Use only rows from this time on (s).
    #[arg(long)]
    pub from: Option<f64>,
    /// Use only rows up to this time (s).
    #[arg(long)]
    pub to: Option<f64>,
    /// Which run of a sweep directory holding several (its sub-directory name).
    #[arg(long)]
    pub run_name: Option<String>,
}

/// What else `identify` measures besides xi.
#[derive(Debug, clap::Subcommand)]
pub enum IdentifyWhat {
    /// The firmware's estimate against its simulator's truth over flights'
    /// missions, and the `[plant.estimate_error]` it gives (docs/estimate-model.md).
    EstimateError(crate::cli::estimate_error::EstimateErrorArgs),
    /// A flight's tracking error split into the mission's own frequencies
    /// and the rest, and the estimate's distance from the truth likewise
    /// (docs/airframes.md, "Where the adaptive error is left").
    MissionLines(crate::cli::mission_lines::MissionLinesArgs),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FrameArg {
    Body,
    World,
}

impl FrameArg {
    fn model_frame(self) -> ModelFrame {
        match self {
            FrameArg::Body => ModelFrame::Body,
            FrameArg::World => ModelFrame::World,
        }
    }

    fn name(self) -> &'static str {
        match self {
            FrameArg::Body => "body",
            FrameArg::World => "world",
        }
    }
}

const AXES: [&str; 4] = ["x", "y", "z", "psi"];

/// The `log.csv` that `path` names: the file itself, the directory's own,
/// or the one run directory below it (`--run-name` picks among several).
pub fn locate_log(path: &Path, run_name: Option<&str>) -> Result<PathBuf> {
    if path.is_file() {
        return Ok(path.to_path_buf());
    }
    if !path.is_dir() {
        bail!("{}: no such file or directory", path.display());
    }
    if let Some(name) = run_name {
        let p = path.join(name).join("log.csv");
        if p.is_file() {
            return Ok(p);
        }
        bail!("{}: no run {name} with a log.csv", path.display());
    }
    let own = path.join("log.csv");
    if own.is_file() {
        return Ok(own);
    }
    let mut runs: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| format!("read {}", path.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.path().join("log.csv"))
        .filter(|p| p.is_file())
        .collect();
    runs.sort();
    match runs.len() {
        0 => bail!("{}: no log.csv in it or one level down", path.display()),
        1 => Ok(runs.remove(0)),
        _ => {
            let names: Vec<String> = runs
                .iter()
                .filter_map(|p| p.parent()?.file_name().map(|n| n.to_string_lossy().into_owned()))
                .collect();
            bail!(
                "{} holds {} runs ({}): pick one with --run-name",
                path.display(),
                runs.len(),
                names.join(", ")
            )
        }
    }
}

/// A log row as identify reads it, with the log's own xi_hat.
#[derive(Debug)]
struct LogSamples {
    samples: Vec<Sample>,
    xi_hat_final: Option<[f64; 8]>,
    skipped_tail: bool,
}

/// Read `log.csv` ([`crate::log::reader`]): a missing column or a
/// malformed line is an error naming it, except an unfinished last line (a
/// flight cut short), which is skipped.
fn read_log(path: &Path, from: f64, to: f64) -> Result<LogSamples> {
    let mut samples = Vec::new();
    let mut xi_hat_final = None;
    let stats = crate::log::reader::for_each_row(path, |r| {
        // The flight's final estimate whatever the window.
        xi_hat_final = Some(r.xi());
        if r.t < from || r.t > to {
            return;
        }
        samples.push(Sample {
            t: r.t,
            psi: r.psi,
            vel_body: r.vel_body(),
            u: r.u(),
        });
    })?;
    Ok(LogSamples {
        samples,
        xi_hat_final,
        skipped_tail: stats.torn_tail,
    })
}

/// The run's entry of `summary.json`, in the log's directory (a flight or
/// a demo) or its parent (a sweep: the run named as the log's directory).
fn find_summary(log: &Path) -> Option<crate::log::RunSummary> {
    let dir = log.parent()?;
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned());
    let read = |p: PathBuf| -> Option<Summary> { serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok() };
    if let Some(s) = read(dir.join("summary.json")) {
        // A flight's own summary: its run first (a demo adds its offline
        // twin after it, whose log is in a sub-directory).
        return s.runs.iter().find(|r| Some(&r.name) == name.as_ref()).or(s.runs.first()).cloned();
    }
    let s = read(dir.parent()?.join("summary.json"))?;
    s.runs.into_iter().find(|r| Some(&r.name) == name.as_ref())
}

pub fn run(a: IdentifyArgs) -> Result<()> {
    let run = match (a.what, &a.run) {
        (Some(IdentifyWhat::EstimateError(e)), _) => return crate::cli::estimate_error::run(e),
        (Some(IdentifyWhat::MissionLines(m)), _) => return crate::cli::mission_lines::run(m),
        (None, Some(run)) => run.clone(),
        (None, None) => bail!("identify: give a run directory"),
    };
    let from = a.from.unwrap_or(f64::NEG_INFINITY);
    let to = a.to.unwrap_or(f64::INFINITY);
    if from.is_nan() || to.is_nan() || from >= to {
        bail!("--from {from} --to {to}: need from < to");
    }
    let opts = IdentifyOptions {
        frame: a.frame.model_frame(),
        cutoff_hz: a.cutoff_hz,
        max_delay_s: a.max_delay,
    };
    opts.check()?;
    let log = locate_log(&run, a.run_name.as_deref())?;
    let read = read_log(&log, from, to)?;
    if read.skipped_tail {
        tracing::warn!(log = %log.display(), "the last line is unfinished; skipped");
    }
    let id = identify(&read.samples, &opts).with_context(|| format!("identify {}", log.display()))?;
    let summary = find_summary(&log);
    let xi_hat = read.xi_hat_final.or(summary.as_ref().map(|s| s.xi_final));
    let xi_true = summary.as_ref().and_then(|s| s.xi_true);
    let report = report_json(&log, &id, a.frame, read.samples.len(), xi_hat.as_ref(), xi_true.as_ref());
    let dir = log.parent().unwrap_or(Path::new("."));
    let out = dir.join("identified.json");
    write_atomic(&out, &report).with_context(|| format!("write {}", out.display()))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&log, &id, a.frame, read.samples.len(), xi_hat.as_ref(), xi_true.as_ref());
        println!("identified.json in {}", dir.display());
    }
    Ok(())
}

/// `identified.json`: `xi` as in `xi.json` (so it serves as `--xi-init`),
/// then the intervals, residuals and delays per axis. An axis that could not
/// be identified (or whose gain came out non-positive) keeps the flight's
/// final xi_hat in `xi` and is listed in `not_identified`; `xi_fitted` has
/// the least-squares values as they came (null where there is no fit).
pub fn report_json(
    log: &Path,
    id: &Identification,
    frame: FrameArg,
    rows: usize,
    xi_hat: Option<&[f64; 8]>,
    xi_true: Option<&[f64; 8]>,
) -> serde_json::Value {
    use serde_json::{json, Value};
    let fallback = xi_hat.copied().unwrap_or([1.0; 8]);
    let xi = id.xi_or(&fallback);
    let per_param = |f: &dyn Fn(&AxisFit) -> [f64; 2]| -> Vec<Value> {
        let mut out = vec![Value::Null; 8];
        for (i, a) in id.axes.iter().enumerate() {
            if let Ok(fit) = a {
                let p = f(fit);
                out[i] = json!(p[0]);
                out[i + 4] = json!(p[1]);
            }
        }
        out
    };
    let per_axis = |f: &dyn Fn(&AxisFit) -> f64| -> Vec<Value> {
        id.axes
            .iter()
            .map(|a| a.as_ref().map_or(Value::Null, |fit| json!(f(fit))))
            .collect()
    };
    let determined = {
        let mut out = vec![false; 8];
        for (i, a) in id.axes.iter().enumerate() {
            if let Ok(fit) = a {
                let d = fit.determined();
                out[i] = d[0] && fit.physical();
                out[i + 4] = d[1] && fit.physical();
            }
        }
        out
    };
    let not_identified: Vec<Value> = id
        .axes
        .iter()
        .enumerate()
        .filter_map(|(i, a)| match a {
            Err(e) => Some(json!({ "axis": AXES[i], "reason": e.reason })),
            Ok(f) if !f.physical() => {
                Some(json!({ "axis": AXES[i], "reason": format!("xi{} = {} is not positive: kept the flight's value", i + 1, f.xi[0]) }))
            }
            Ok(_) => None,
        })
        .collect();
    let mut v = json!({
        "xi": xi,
        "xi_fitted": per_param(&|f| f.xi),
        "ci95": per_param(&|f| f.ci95),
        "ci95_white": per_param(&|f| f.ci95_white),
        "determined": determined,
        "delay_s": per_axis(&|f| f.delay_s),
        "delay_range_s": id.axes.iter().map(|a| a.as_ref().map_or(Value::Null, |f| json!(f.delay_range_s))).collect::<Vec<_>>(),
        "residual_rms": per_axis(&|f| f.residual_rms),
        "command_rms": per_axis(&|f| f.command_rms),
        "fit": per_axis(&|f| f.fit),
        "regressor_correlation": per_axis(&|f| f.regressor_correlation),
        "hac_lags": per_axis(&|f| f.hac_lags as f64),
        "not_identified": not_identified,
        "log": log.display().to_string(),
        "rows": rows,
        "period_s": id.period_s,
        "frame": frame.name(),
        "filter": {
            "kind": "butterworth2_forward_backward",
            "cutoff_hz": id.options.cutoff_hz,
            "trimmed_s": id.trim_s,
        },
        "max_delay_s": id.options.max_delay_s,
    });
    if let Some(x) = xi_hat {
        v["xi_hat_final"] = json!(x);
    }
    if let Some(x) = xi_true {
        v["xi_true"] = json!(x);
    }
    v
}

fn write_atomic(path: &Path, v: &serde_json::Value) -> std::io::Result<()> {
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, format!("{}\n", serde_json::to_string_pretty(v)?))?;
    std::fs::rename(&tmp, path)
}

fn print_table(log: &Path, id: &Identification, frame: FrameArg, rows: usize, xi_hat: Option<&[f64; 8]>, xi_true: Option<&[f64; 8]>) {
    println!(
        "{}: {rows} rows at {:.1} Hz, {} frame; u and v low-passed alike (Butterworth 2nd order, {} Hz, forward-backward), {:.2} s trimmed at each end",
        log.display(),
        1.0 / id.period_s,
        frame.name(),
        id.options.cutoff_hz,
        id.trim_s
    );
    let opt = |x: Option<&[f64; 8]>, p: usize| x.map_or("-".to_string(), |x| format!("{:.4}", x[p]));
    println!(
        "{:<4} {:<5} {:>10} {:>9} {:>10} {:>9} {:>9} {:>10} {:>8}",
        "axis", "param", "identified", "+-95%", "xi_hat", "xi_true", "delay_s", "resid_rms", "fit"
    );
    for (i, a) in id.axes.iter().enumerate() {
        match a {
            Ok(f) => {
                for (j, p) in [i, i + 4].into_iter().enumerate() {
                    let (delay, resid, fit) = if j == 0 {
                        (
                            format!("{:.3}", f.delay_s),
                            format!("{:.2e}", f.residual_rms),
                            format!("{:.2}%", 100.0 * f.fit),
                        )
                    } else if f.delay_range_s[1] > f.delay_range_s[0] {
                        (
                            format!("{:.2}-{:.2}", f.delay_range_s[0], f.delay_range_s[1]),
                            String::new(),
                            String::new(),
                        )
                    } else {
                        Default::default()
                    };
                    let flag = if f.determined()[j] && f.physical() { "" } else { " ?" };
                    println!(
                        "{:<4} xi{:<3} {:>10.4} {:>9.1e} {:>10} {:>9} {:>9} {:>10} {:>8}{flag}",
                        if j == 0 { AXES[i] } else { "" },
                        p + 1,
                        f.xi[j],
                        f.ci95[j],
                        opt(xi_hat, p),
                        opt(xi_true, p),
                        delay,
                        resid,
                        fit
                    );
                }
            }
            Err(e) => println!("{:<4} not identified: {}", AXES[i], e.reason),
        }
    }
    if id
        .axes
        .iter()
        .flatten()
        .any(|f| !(f.determined().iter().all(|d| *d) && f.physical()))
    {
        println!("? : interval wider than half the value, or a non-positive gain: not determined by this flight");
    }
    if id.axes.iter().flatten().any(|f| f.delay_range_s[1] > f.delay_range_s[0]) {
        println!("delay a-b: the delays the log cannot tell apart at 95 %; the intervals cover the estimates over them");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::CSV_HEADER;

    #[test]
    fn a_sweep_directory_with_several_runs_asks_which() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["adaptive_w1", "fixed_w1"] {
            std::fs::create_dir(dir.path().join(name)).unwrap();
            std::fs::write(dir.path().join(name).join("log.csv"), format!("{CSV_HEADER}\n")).unwrap();
        }
        let e = locate_log(dir.path(), None).unwrap_err().to_string();
        assert!(e.contains("adaptive_w1, fixed_w1") && e.contains("--run-name"), "{e}");
        let p = locate_log(dir.path(), Some("fixed_w1")).unwrap();
        assert!(p.ends_with("fixed_w1/log.csv"));
        assert!(locate_log(dir.path(), Some("nope")).is_err());
        assert!(locate_log(&dir.path().join("missing"), None).is_err());
    }

    #[test]
    fn a_time_window_keeps_the_flights_final_estimate() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.csv");
        let rows: String = (0..10)
            .map(|k| {
                let mut v = vec![format!("{k}.0")];
                v.extend((1..26).map(|c| format!("{}", k * 100 + c)));
                v.join(",") + "\n"
            })
            .collect();
        std::fs::write(&p, format!("{CSV_HEADER}\n{rows}")).unwrap();
        let r = read_log(&p, 2.0, 5.0).unwrap();
        assert_eq!(r.samples.iter().map(|s| s.t).collect::<Vec<_>>(), [2.0, 3.0, 4.0, 5.0]);
        assert_eq!(r.samples[0].u[0], 213.0);
        assert_eq!(r.xi_hat_final.unwrap()[0], 917.0);
    }

    #[test]
    fn a_malformed_line_is_an_error_an_unfinished_tail_is_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.csv");
        let row = (0..26).map(|i| format!("{i}.0")).collect::<Vec<_>>().join(",");
        std::fs::write(&p, format!("{CSV_HEADER}\n{row}\n1,2,3")).unwrap();
        let r = read_log(&p, f64::NEG_INFINITY, f64::INFINITY).unwrap();
        assert_eq!(r.samples.len(), 1);
        assert!(r.skipped_tail);
        std::fs::write(&p, format!("{CSV_HEADER}\n1,2,3\n{row}\n")).unwrap();
        let e = read_log(&p, f64::NEG_INFINITY, f64::INFINITY).unwrap_err().to_string();
        assert!(e.contains("line 2"), "{e}");
        std::fs::write(&p, format!("{CSV_HEADER}\n{}\n", row.replace("5.0", "zz"))).unwrap();
        assert!(read_log(&p, f64::NEG_INFINITY, f64::INFINITY).is_err());
        std::fs::write(&p, "a,b\n").unwrap();
        assert!(read_log(&p, f64::NEG_INFINITY, f64::INFINITY)
            .unwrap_err()
            .to_string()
            .contains("not a quadapt log.csv"));
        std::fs::write(&p, [0xff, 0xfe, 0x00]).unwrap();
        assert!(read_log(&p, f64::NEG_INFINITY, f64::INFINITY).is_err());
    }
}
