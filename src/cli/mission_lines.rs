//! `quadapt identify mission-lines LOG...`: a flight's tracking error split
//! into the mission's own frequencies and the rest (docs/airframes.md,
//! "Where the adaptive error is left").
//!
//! Each `log.csv` (of `quadapt fly` or `quadapt sim`) is resampled to a
//! uniform 30 Hz grid over a whole number of the mission's periods, so that
//! its lines fall on the transform's own frequencies. The figure-eight flies
//! x, z and yaw at omega and y at omega / 2, so it repeats every 4 pi /
//! omega and its lines are the harmonics of omega / 2. For x + y + z, the
//! mean square of the pose's error against the reference is split into the
//! mission's lines (k x omega / 2 for k = 1..8, up to 4 omega, each the
//! one bin of its frequency: where the tracking error of the reference
//! falls, with the share of any disturbance at those frequencies), the
//! rest below 0.7 Hz (the law's answer to everything else: the autopilot's estimate moving, wind, the adaptation's
//! transients) and what is above (noise); where every row has the
//! simulator's truth, the estimate's own distance from it likewise.

use super::estimate_error::{bin_mean_square, interpolate};
use crate::log::{read_csv, LogRow};
use anyhow::{bail, Context, Result};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct MissionLinesArgs {
    /// `log.csv` files, or flight directories holding one.
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// The mission's rate, rad/s (the figure-eights of config/missions fly 1:
    /// x, z and yaw at omega, y at omega / 2).
    #[arg(long, default_value_t = 1.0)]
    pub omega: f64,
    /// Use only rows from this mission time on (s). The figure-eights of
    /// config/missions speed their clock up over the first 5 s (`ramp_in_s`),
    /// which smears their lines into the bins beside them: `--from 5`.
    #[arg(long)]
    pub from: Option<f64>,
    /// Use only rows up to this mission time (s).
    #[arg(long)]
    pub to: Option<f64>,
}

/// Grid the logs are resampled to (Hz).
const RATE_HZ: f64 = 30.0;
/// Harmonics of the fundamental omega / 2 that are lines (up to 4 omega).
const LINES: usize = 8;

/// The figure-eight's fundamental, rad/s: y's rate, half of x's.
fn fundamental(omega: f64) -> f64 {
    0.5 * omega
}
/// Where "elsewhere" ends and noise begins (Hz).
const SPLIT_HZ: f64 = 0.7;

/// rms (m) on the mission's lines, elsewhere below [`SPLIT_HZ`], and above it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LineSplit {
    pub lines: f64,
    pub elsewhere: f64,
    pub above: f64,
}

/// Mean squares of the series `x`, sampled at [`RATE_HZ`], on the lines of
/// the figure-eight of rate `omega`, elsewhere below [`SPLIT_HZ`], and above it.
fn mean_squares(x: &[f64], omega: f64) -> [f64; 3] {
    let n = x.len();
    if n < 2 {
        return [0.0; 3];
    }
    let mean = x.iter().sum::<f64>() / n as f64;
    let d: Vec<f64> = x.iter().map(|v| v - mean).collect();
    let var = d.iter().map(|v| v * v).sum::<f64>() / n as f64;
    let hz_of = |k: usize| k as f64 * RATE_HZ / n as f64;
    // Over whole periods each line is one bin of the transform: the bin of
    // its own frequency, nothing either side (a slow disturbance's share of
    // the lines is then the share of its bins, not a band).
    let line_hz = fundamental(omega) / std::f64::consts::TAU;
    let line_bins: Vec<usize> = (1..=LINES)
        .map(|k| (k as f64 * line_hz * n as f64 / RATE_HZ).round() as usize)
        .collect();
    let (mut lines, mut elsewhere) = (0.0, 0.0);
    for k in (1..n.div_ceil(2)).take_while(|&k| hz_of(k) < SPLIT_HZ) {
        let m = bin_mean_square(&d, k);
        if line_bins.contains(&k) {
            lines += m;
        } else {
            elsewhere += m;
        }
    }
    [lines, elsewhere, (var - lines - elsewhere).max(0.0)]
}

/// The split of `series` (three axes) resampled to the grid from `t0`:
/// x + y + z, and each axis.
fn split(series: &[(f64, [f64; 3])], t0: f64, samples: usize, omega: f64) -> AxesSplit {
    let per_axis: [[f64; 3]; 3] = std::array::from_fn(|axis| {
        let x: Vec<f64> = (0..samples).map(|i| interpolate(series, t0 + i as f64 / RATE_HZ, axis)).collect();
        mean_squares(&x, omega)
    });
    let rms = |m: [f64; 3]| LineSplit {
        lines: m[0].sqrt(),
        elsewhere: m[1].sqrt(),
        above: m[2].sqrt(),
    };
    AxesSplit {
        total: rms(std::array::from_fn(|part| per_axis.iter().map(|m| m[part]).sum())),
        axes: per_axis.map(rms),
    }
}

/// A [`LineSplit`] of x + y + z and of each axis.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxesSplit {
    pub total: LineSplit,
    pub axes: [LineSplit; 3],
}

/// The error's split and, with the truth in every row, the estimate's.
pub fn analyse(rows: &[LogRow], omega: f64) -> Result<(AxesSplit, Option<AxesSplit>)> {
    if !(omega.is_finite() && omega > 0.0) {
        bail!("--omega must be a positive rate in rad/s, not {omega}");
    }
    let (Some(first), Some(last)) = (rows.first(), rows.last()) else {
        bail!("no rows");
    };
    let period_s = std::f64::consts::TAU / fundamental(omega);
    let periods = ((last.t - first.t) / period_s).floor();
    if periods < 1.0 {
        bail!("shorter than one period of the mission ({period_s:.1} s)");
    }
    let samples = (periods * period_s * RATE_HZ).round() as usize;
    let error: Vec<(f64, [f64; 3])> = rows
        .iter()
        .map(|r| (r.t, std::array::from_fn(|i| r.pose[i] - r.reference[i])))
        .collect();
    let drift: Option<Vec<(f64, [f64; 3])>> = rows
        .iter()
        .map(|r| r.truth.map(|tr| (r.t, std::array::from_fn(|i| r.pose[i] - tr.pose[i]))))
        .collect();
    Ok((
        split(&error, first.t, samples, omega),
        drift.map(|d| split(&d, first.t, samples, omega)),
    ))
}

fn three(s: &LineSplit) -> String {
    format!("{:.3} {:.3} {:.3}", s.lines, s.elsewhere, s.above)
}

/// x + y + z, then each axis's lines / elsewhere.
fn show(s: &AxesSplit) -> String {
    let axes: Vec<String> = s
        .axes
        .iter()
        .zip("xyz".chars())
        .map(|(a, n)| format!("{n} {:.3}/{:.3}", a.lines, a.elsewhere))
        .collect();
    format!("{} ({})", three(&s.total), axes.join(" "))
}

pub fn run(a: MissionLinesArgs) -> Result<()> {
    println!(
        "log | e on the lines, elsewhere below 0.7 Hz, above (m; per axis: lines/elsewhere) | estimate off the truth, the same split (m)"
    );
    for path in &a.logs {
        let file = if path.is_dir() { path.join("log.csv") } else { path.clone() };
        let (from, to) = (a.from.unwrap_or(f64::NEG_INFINITY), a.to.unwrap_or(f64::INFINITY));
        let mut rows = read_csv(&file).with_context(|| format!("read {}", file.display()))?;
        rows.retain(|r| (from..=to).contains(&r.t));
        let (e, truth) = analyse(&rows, a.omega).with_context(|| file.display().to_string())?;
        let truth = truth.as_ref().map_or("no truth".to_string(), show);
        println!("{} | {} | {truth}", file.display(), show(&e));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const TAU: f64 = std::f64::consts::TAU;

    fn rms(a: f64) -> f64 {
        a / 2f64.sqrt()
    }

    #[test]
    fn a_line_an_off_line_tone_and_noise_land_each_in_their_own_part() {
        // Four periods of the figure-eight of omega 1 (4 pi s each) at 30 Hz:
        // 0.1 m at omega (x's line) and 0.04 m at omega / 2 (y's), 0.05 m
        // halfway between the lines 6 and 7 (6.5 x omega / 2, off the lines),
        // 0.02 m at 2 Hz (above).
        let n = (8.0 * TAU * RATE_HZ).round() as usize;
        let x: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 / RATE_HZ;
                0.1 * t.sin() + 0.04 * (0.5 * t).cos() + 0.05 * (3.25 * t).sin() + 0.02 * (TAU * 2.0 * t).sin()
            })
            .collect();
        let [lines, elsewhere, above] = mean_squares(&x, 1.0).map(f64::sqrt);
        assert!((lines - rms(0.1f64.hypot(0.04))).abs() < 0.002, "{lines}");
        assert!((elsewhere - rms(0.05)).abs() < 0.002, "{elsewhere}");
        assert!((above - rms(0.02)).abs() < 0.002, "{above}");
    }

    #[test]
    fn the_parts_add_up_to_the_variance_and_a_constant_is_no_error() {
        let x: Vec<f64> = (0..1000).map(|i| ((i * 7919) % 101) as f64 / 100.0).collect();
        let mean = x.iter().sum::<f64>() / 1000.0;
        let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 1000.0;
        let parts: f64 = mean_squares(&x, 1.0).iter().sum();
        assert!((parts - var).abs() < 1e-9 * var.max(1.0), "{parts} against {var}");
        assert_eq!(mean_squares(&[2.5; 600], 1.0), [0.0; 3]);
        assert_eq!(mean_squares(&[1.0], 1.0), [0.0; 3]);
    }

    #[test]
    fn too_short_and_bad_omega_are_refused() {
        let row = |t: f64| LogRow {
            t,
            pose: Default::default(),
            reference: Default::default(),
            vel_body: Default::default(),
            u: Default::default(),
            xi: Default::default(),
            e: 0.0,
            truth: None,
        };
        let short: Vec<LogRow> = (0..60).map(|i| row(i as f64 / 30.0)).collect();
        assert!(analyse(&short, 1.0).unwrap_err().to_string().contains("period"));
        assert!(analyse(&short, f64::NAN).unwrap_err().to_string().contains("omega"));
        assert!(analyse(&short, -1.0).is_err());
        assert!(analyse(&[], 1.0).is_err());
        let long: Vec<LogRow> = (0..400).map(|i| row(i as f64 / 30.0)).collect();
        let (e, truth) = analyse(&long, 1.0).unwrap();
        assert_eq!((e, truth), (AxesSplit::default(), None));
    }
}
