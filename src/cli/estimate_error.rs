//! `quadapt identify estimate-error RUN_DIR...`: how far a firmware's
//! estimate was from its simulator's truth over a flight's mission, and the
//! `[plant.estimate_error]` of a profile that these numbers give.
//!
//! The velocity error is `LOCAL_POSITION_NED`'s velocity minus the newest
//! `HIL_STATE_QUATERNION` velocity received before it (PX4 SIH stamps the
//! truth `time_usec` 0, so the two are aligned by arrival in `flight.tlog`);
//! the position error is `log.csv`'s pose minus its truth columns. Per world
//! axis: rms, mean, 1/e correlation time, the share of the variance below
//! 0.2 Hz, and how the position error follows the integral of the velocity
//! error (`q' = follow b - leak q`, least squares on the integrated form).

use crate::codec::truth::from_hil_state_quaternion;
use crate::core::estimate_error::EstimateErrorConfig;
use crate::log::{read_csv, tlog::read_tlog, LogRow, Summary};
use ::mavlink::dialects::common::MavMessage;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct EstimateErrorArgs {
    /// Flight directories (`fly --out`, or the directory holding its `out/`)
    /// with `flight.tlog`, `log.csv` (with truth columns), `events.jsonl`
    /// and `summary.json`.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Print the per-flight figures and the mean as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Frequencies below this carry "most" of a slow error (issue 30: "mostly below 0.2 Hz").
const LOW_HZ: f64 = 0.2;
/// The interval of [`SeriesStats::change`] (s).
const CHANGE_S: f64 = 0.1;
/// A truth sample older than this at a position's arrival is not its truth.
const MAX_TRUTH_AGE_S: f64 = 0.1;

/// Statistics of one error series on one axis.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct SeriesStats {
    pub rms: f64,
    pub mean: f64,
    /// Lag where the autocovariance of the de-meaned series falls below 1/e (s).
    pub tau_s: f64,
    /// Share of the de-meaned variance below [`LOW_HZ`].
    pub low_share: f64,
    /// rms of the change over [`CHANGE_S`]: how smooth the series is.
    pub change: f64,
}

/// How the position error follows the velocity error on one axis.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct FollowFit {
    pub follow: f64,
    pub leak_per_s: f64,
    /// Share of the position error's variance the fit explains.
    pub r2: f64,
    /// What is left (`position error - kept integral`): its rms and correlation time.
    pub rest: SeriesStats,
}

/// One flight's figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FlightEstimateError {
    pub run: String,
    pub case: String,
    pub e_rms: f64,
    pub e_rms_last30: f64,
    pub e_true_rms: f64,
    pub drift_rms_horizontal: f64,
    pub velocity: [SeriesStats; 3],
    pub position: [SeriesStats; 3],
    pub follow: [FollowFit; 3],
}

/// The mission's start on the Unix clock (s), from `events.jsonl`.
fn mission_start_unix_s(out: &Path) -> Result<f64> {
    let path = out.join("events.jsonl");
    let text = std::fs::read_to_string(&path).with_context(|| format!("read {}", path.display()))?;
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        if v["event"] == "phase" && v["phase"] == "mission" {
            if let Some(ms) = v["unix_ms"].as_f64() {
                return Ok(ms / 1000.0);
            }
        }
    }
    bail!("{}: no mission phase", path.display())
}

/// `(mission time, velocity error ENU)` at each LOCAL_POSITION_NED of the mission.
fn velocity_errors(out: &Path, t0: f64, duration: f64) -> Result<Vec<(f64, [f64; 3])>> {
    let path = out.join("flight.tlog");
    let frames = read_tlog(&path).with_context(|| format!("read {}", path.display()))?;
    let mut truth: Option<(f64, [f64; 3])> = None;
    let mut out_v = Vec::new();
    for (ts, frame) in &frames {
        let t = *ts as f64 * 1e-6 - t0;
        match &frame.message {
            MavMessage::HIL_STATE_QUATERNION(m) => {
                if let Some(fix) = from_hil_state_quaternion(m) {
                    truth = Some((t, fix.vel_ned));
                }
            }
            MavMessage::LOCAL_POSITION_NED(p) if (0.0..=duration).contains(&t) => {
                let Some((tt, v)) = truth else { continue };
                if t - tt > MAX_TRUTH_AGE_S {
                    continue;
                }
                let d = [p.vx as f64 - v[0], p.vy as f64 - v[1], p.vz as f64 - v[2]];
                // NED to the paper's ENU.
                out_v.push((t, [d[1], d[0], -d[2]]));
            }
            _ => {}
        }
    }
    if out_v.len() < 100 {
        bail!(
            "{}: {} positions with a truth in the mission (no HIL_STATE_QUATERNION?)",
            path.display(),
            out_v.len()
        );
    }
    Ok(out_v)
}

fn median_interval(t: &[f64]) -> f64 {
    let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).filter(|d| *d > 0.0).collect();
    d.sort_by(f64::total_cmp);
    d.get(d.len() / 2).copied().unwrap_or(1.0 / 30.0)
}

/// rms, mean, correlation time and low-frequency share of `x` sampled every `dt`.
pub fn series_stats(x: &[f64], dt: f64) -> SeriesStats {
    let n = x.len();
    if n < 2 {
        return SeriesStats::default();
    }
    let nf = n as f64;
    let mean = x.iter().sum::<f64>() / nf;
    let rms = (x.iter().map(|v| v * v).sum::<f64>() / nf).sqrt();
    let d: Vec<f64> = x.iter().map(|v| v - mean).collect();
    let var = d.iter().map(|v| v * v).sum::<f64>() / nf;
    let mut tau_s = (n - 1) as f64 * dt;
    for lag in 1..n {
        let c = d.iter().zip(&d[lag..]).map(|(a, b)| a * b).sum::<f64>() / nf;
        if c < var * (-1.0f64).exp() {
            tau_s = lag as f64 * dt;
            break;
        }
    }
    // The DFT bins below LOW_HZ (k / (n dt) < LOW_HZ) against the whole variance.
    let bins = (LOW_HZ * nf * dt).ceil() as usize;
    let low: f64 = (1..bins.min(n / 2)).map(|k| bin_mean_square(&d, k)).sum();
    let low_share = if var > 0.0 { low / var } else { 0.0 };
    let lag = ((CHANGE_S / dt).round() as usize).clamp(1, n - 1);
    let change = (x.iter().zip(&x[lag..]).map(|(a, b)| (b - a).powi(2)).sum::<f64>() / (n - lag) as f64).sqrt();
    SeriesStats {
        rms,
        mean,
        tau_s,
        low_share,
        change,
    }
}

/// What DFT bin `k` (0 < k < n / 2) of the de-meaned series `d` holds of its
/// mean square, counted twice for its negative frequency (Parseval: the
/// bins add up to the variance).
pub(crate) fn bin_mean_square(d: &[f64], k: usize) -> f64 {
    let nf = d.len() as f64;
    let w = 2.0 * std::f64::consts::PI * k as f64 / nf;
    let (re, im) = d.iter().enumerate().fold((0.0, 0.0), |(re, im), (j, v)| {
        let (s, c) = (w * j as f64).sin_cos();
        (re + v * c, im - v * s)
    });
    2.0 * (re * re + im * im) / (nf * nf)
}

/// Linear interpolation of `(t, v)` samples at `t`.
pub(crate) fn interpolate(samples: &[(f64, [f64; 3])], t: f64, axis: usize) -> f64 {
    let i = samples.partition_point(|s| s.0 <= t);
    match (i.checked_sub(1).map(|j| samples[j]), samples.get(i)) {
        (Some(a), Some(b)) if b.0 > a.0 => a.1[axis] + (b.1[axis] - a.1[axis]) * (t - a.0) / (b.0 - a.0),
        (Some(a), _) => a.1[axis],
        (None, Some(b)) => b.1[axis],
        (None, None) => 0.0,
    }
}

/// Least squares of `y = follow * ib - leak * ip`, or of `y = follow * ib`
/// without the leak; `(follow, leak, residual sum of squares)`.
fn solve_follow(y: &[f64], ib: &[f64], ip: &[f64], with_leak: bool) -> Option<(f64, f64, f64)> {
    let dot = |a: &[f64], c: &[f64]| a.iter().zip(c).map(|(x, z)| x * z).sum::<f64>();
    let (follow, leak) = if with_leak {
        let (a11, a12, a22) = (dot(ib, ib), -dot(ib, ip), dot(ip, ip));
        let (r1, r2) = (dot(ib, y), -dot(ip, y));
        let det = a11 * a22 - a12 * a12;
        if det.abs() < 1e-12 {
            return None;
        }
        ((r1 * a22 - r2 * a12) / det, (a11 * r2 - a12 * r1) / det)
    } else {
        let a = dot(ib, ib);
        if a < 1e-12 {
            return None;
        }
        (dot(ib, y) / a, 0.0)
    };
    let ss: f64 = (0..y.len()).map(|k| (y[k] - follow * ib[k] + leak * ip[k]).powi(2)).sum();
    Some((follow, leak, ss))
}

/// Fit `p - p0 = follow * int(b) - leak * int(p)` over the mission, with
/// neither negative (a negative leak is an integral that runs away, a
/// negative follow a position error against its velocity error: neither is
/// an estimator; the best fit within the bounds is taken, at worst none).
/// The rest is the position error minus the kept integral run from zero.
pub fn follow_fit(t: &[f64], p: &[f64], b: &[f64], dt: f64) -> FollowFit {
    let n = t.len();
    if n < 3 {
        return FollowFit::default();
    }
    let (mut ib, mut ip) = (vec![0.0; n], vec![0.0; n]);
    for k in 1..n {
        let h = t[k] - t[k - 1];
        ib[k] = ib[k - 1] + 0.5 * h * (b[k] + b[k - 1]);
        ip[k] = ip[k - 1] + 0.5 * h * (p[k] + p[k - 1]);
    }
    let y: Vec<f64> = p.iter().map(|v| v - p[0]).collect();
    let none = (0.0, 0.0, y.iter().map(|v| v * v).sum::<f64>());
    let (follow, leak, ss_res) = [solve_follow(&y, &ib, &ip, true), solve_follow(&y, &ib, &ip, false)]
        .into_iter()
        .flatten()
        .filter(|(f, l, _)| *f >= 0.0 && *l >= 0.0)
        .chain([none])
        .min_by(|a, c| a.2.total_cmp(&c.2))
        .unwrap_or(none);
    let mean_y = y.iter().sum::<f64>() / n as f64;
    let ss_tot: f64 = y.iter().map(|v| (v - mean_y).powi(2)).sum();
    let mut q = 0.0;
    let mut rest = Vec::with_capacity(n);
    for k in 0..n {
        if k > 0 {
            let h = t[k] - t[k - 1];
            q += h * (follow * 0.5 * (b[k] + b[k - 1]) - leak * q);
        }
        rest.push(p[k] - q);
    }
    FollowFit {
        follow,
        leak_per_s: leak,
        r2: if ss_tot > 0.0 { 1.0 - ss_res / ss_tot } else { 0.0 },
        rest: series_stats(&rest, dt),
    }
}

fn rms_of(rows: &[LogRow], keep: impl Fn(&LogRow) -> Option<f64>) -> f64 {
    let xs: Vec<f64> = rows.iter().filter_map(keep).collect();
    (xs.iter().map(|v| v * v).sum::<f64>() / xs.len().max(1) as f64).sqrt()
}

/// Everything about one flight.
pub fn analyse(dir: &Path) -> Result<FlightEstimateError> {
    let out = if dir.join("out").join("flight.tlog").is_file() {
        dir.join("out")
    } else {
        dir.to_path_buf()
    };
    let summary = Summary::read(&out.join("summary.json")).with_context(|| format!("read {}/summary.json", out.display()))?;
    let run = summary.runs.first().context("summary.json has no run")?.clone();
    let t0 = mission_start_unix_s(&out)?;
    let vel = velocity_errors(&out, t0, run.duration_s)?;
    let rows: Vec<LogRow> = read_csv(&out.join("log.csv"))
        .with_context(|| format!("read {}/log.csv", out.display()))?
        .into_iter()
        .filter(|r| r.truth.is_some())
        .collect();
    if rows.len() < 100 {
        bail!("{}: {} rows with truth in log.csv", out.display(), rows.len());
    }
    let vt: Vec<f64> = vel.iter().map(|s| s.0).collect();
    let vdt = median_interval(&vt);
    let t: Vec<f64> = rows.iter().map(|r| r.t).collect();
    let dt = median_interval(&t);
    let velocity = std::array::from_fn(|i| series_stats(&vel.iter().map(|s| s.1[i]).collect::<Vec<_>>(), vdt));
    let pos_err = |i: usize| -> Vec<f64> { rows.iter().filter_map(|r| r.truth.map(|tr| r.pose[i] - tr.pose[i])).collect() };
    let position = std::array::from_fn(|i| series_stats(&pos_err(i), dt));
    let follow = std::array::from_fn(|i| {
        let b: Vec<f64> = t.iter().map(|tk| interpolate(&vel, *tk, i)).collect();
        follow_fit(&t, &pos_err(i), &b, dt)
    });
    let end = t.last().copied().unwrap_or(0.0);
    let drift: Vec<f64> = rows
        .iter()
        .filter_map(|r| r.truth.map(|tr| (r.pose[0] - tr.pose[0]).hypot(r.pose[1] - tr.pose[1])))
        .collect();
    Ok(FlightEstimateError {
        run: dir.display().to_string(),
        case: run.case.clone(),
        e_rms: rms_of(&rows, |r| Some(r.e)),
        e_rms_last30: rms_of(&rows, |r| (r.t >= end - 30.0).then_some(r.e)),
        e_true_rms: rms_of(&rows, |r| r.truth.map(|tr| tr.e)),
        drift_rms_horizontal: (drift.iter().map(|d| d * d).sum::<f64>() / drift.len().max(1) as f64).sqrt(),
        velocity,
        position,
        follow,
    })
}

/// The `[plant.estimate_error]` these flights give: each number the mean
/// over the flights (the velocity error's random part its rms about the
/// mean).
pub fn profile_of(flights: &[FlightEstimateError]) -> EstimateErrorConfig {
    let n = flights.len().max(1) as f64;
    let mean = |f: &dyn Fn(&FlightEstimateError, usize) -> f64| -> [f64; 3] {
        std::array::from_fn(|i| flights.iter().map(|fl| f(fl, i)).sum::<f64>() / n)
    };
    let round = |v: [f64; 3], k: f64| v.map(|x| (x * k).round() / k);
    EstimateErrorConfig {
        vel_std_mps: round(
            mean(&|f, i| (f.velocity[i].rms.powi(2) - f.velocity[i].mean.powi(2)).max(0.0).sqrt()),
            1000.0,
        ),
        vel_tau_s: round(mean(&|f, i| f.velocity[i].tau_s), 100.0),
        vel_mean_mps: round(mean(&|f, i| f.velocity[i].mean), 1000.0),
        pos_follow: round(mean(&|f, i| f.follow[i].follow), 100.0),
        pos_leak_per_s: round(mean(&|f, i| f.follow[i].leak_per_s), 100.0),
        pos_std_m: round(mean(&|f, i| f.follow[i].rest.rms), 1000.0),
        pos_tau_s: round(mean(&|f, i| f.follow[i].rest.tau_s), 100.0),
        seed: 0,
    }
}

fn print_flight(f: &FlightEstimateError) {
    println!(
        "{} ({}): e {:.3} / last 30 s {:.3} m, e_true {:.3} m, estimate drift {:.3} m rms horizontal",
        f.run, f.case, f.e_rms, f.e_rms_last30, f.e_true_rms, f.drift_rms_horizontal
    );
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        let (v, p, fit) = (f.velocity[i], f.position[i], f.follow[i]);
        println!(
            "  {axis}: velocity error rms {:.3} m/s (mean {:+.3}), tau {:.2} s, {:.0} % below {LOW_HZ} Hz; \
             position error rms {:.3} m (mean {:+.3}), tau {:.2} s, change over {CHANGE_S} s {:.3} m; \
             follow {:.2}, leak {:.2} 1/s (R2 {:.2}), rest {:.3} m, tau {:.2} s",
            v.rms,
            v.mean,
            v.tau_s,
            100.0 * v.low_share,
            p.rms,
            p.mean,
            p.tau_s,
            p.change,
            fit.follow,
            fit.leak_per_s,
            fit.r2,
            fit.rest.rms,
            fit.rest.tau_s
        );
    }
}

pub fn run(a: EstimateErrorArgs) -> Result<()> {
    let flights = a.runs.iter().map(|d| analyse(d)).collect::<Result<Vec<_>>>()?;
    let profile = profile_of(&flights);
    if a.json {
        let v = serde_json::json!({ "flights": flights, "estimate_error": profile });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    for f in &flights {
        print_flight(f);
    }
    println!("\n# the mean over {} flights\n[plant.estimate_error]", flights.len());
    let table = toml::to_string(&profile).context("format the table")?;
    print!("{table}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_a_slow_sine_and_of_a_known_leaky_integral() {
        // 0.05 Hz sine of amplitude 0.3 over 60 s at 30 Hz: rms 0.3 / sqrt 2,
        // all of it below 0.2 Hz.
        let dt = 1.0 / 30.0;
        let t: Vec<f64> = (0..1800).map(|k| k as f64 * dt).collect();
        let b: Vec<f64> = t.iter().map(|t| 0.3 * (2.0 * std::f64::consts::PI * 0.05 * t).sin()).collect();
        let s = series_stats(&b, dt);
        assert!((s.rms - 0.3 / 2f64.sqrt()).abs() < 1e-3, "{s:?}");
        assert!(s.low_share > 0.95, "{s:?}");
        // p' = 0.6 b - 0.5 p: the fit finds both.
        let mut p = vec![0.0; t.len()];
        for k in 1..t.len() {
            p[k] = p[k - 1] + dt * (0.6 * 0.5 * (b[k] + b[k - 1]) - 0.5 * p[k - 1]);
        }
        let fit = follow_fit(&t, &p, &b, dt);
        assert!((fit.follow - 0.6).abs() < 0.02 && (fit.leak_per_s - 0.5).abs() < 0.03, "{fit:?}");
        assert!(fit.r2 > 0.99 && fit.rest.rms < 0.01, "{fit:?}");
    }
}
