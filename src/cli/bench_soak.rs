//! `quadapt bench soak` (one long flight with noise, wind and delay) and
//! `quadapt bench scale` (how many SITL + bridge pairs one machine serves).

use super::bench::out_dir;
use crate::bench::flight::{fly, fly_async, ClockKind, FlightResult, FlightSpec};
use crate::sitl::faults::FaultConfig;
use anyhow::{bail, Context};
use std::path::{Path, PathBuf};

/// The soak's faults: gusty wind, a little loss, delay with jitter (the
/// profile's sensor noise stays on).
pub const SOAK_FAULTS: &str = "seed = 11
[uplink]
loss_pct = 2.0
delay_ms = 20.0
jitter_ms = 10.0
[downlink]
loss_pct = 2.0
delay_ms = 20.0
jitter_ms = 10.0
[plant.wind]
mean_mps = [0.8, 0.4, 0.0]
gust_std_mps = 0.5
gust_tau_s = 2.0
";

#[derive(Debug, clap::Args)]
pub struct SoakArgs {
    /// Mission length (s): an hour by default.
    #[arg(long, default_value_t = 3600.0)]
    pub duration: f64,
    /// Seconds between samples of memory, rate and estimates.
    #[arg(long, default_value_t = 60.0)]
    pub sample_every: f64,
    /// Fly on the machine's clock (the 10-minute form: --duration 600).
    #[arg(long)]
    pub real_time: bool,
    /// Exit non-zero when an invariant breaks (bounds, NaN, rate drift, memory growth).
    #[arg(long)]
    pub check: bool,
    #[arg(long)]
    pub json: bool,
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// What the soak shows, from its samples.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SoakReport {
    pub flight: FlightResult,
    /// Setpoints accepted per second of SITL time, per sample window: min and max.
    pub rate_min_hz: f64,
    pub rate_max_hz: f64,
    /// RSS at the first sample after the mission began and at the last (kB).
    pub rss_start_kb: u64,
    pub rss_end_kb: u64,
    /// Wall time per simulated second in the first and last quarters (ms):
    /// a loop that slows as it runs shows here.
    pub wall_ms_per_s_first_quarter: f64,
    pub wall_ms_per_s_last_quarter: f64,
    /// Largest |xi_hat_j| over the samples.
    pub xi_abs_max: f64,
}

pub fn soak_report(flight: FlightResult) -> SoakReport {
    let s: Vec<_> = flight.samples.iter().filter(|s| s.mission_s >= 0.0).cloned().collect();
    let mut rates = Vec::new();
    for w in s.windows(2) {
        let dt = w[1].sim_s - w[0].sim_s;
        if dt > 0.0 {
            rates.push((w[1].setpoints_accepted - w[0].setpoints_accepted) as f64 / dt);
        }
    }
    let quarter = |from: usize, to: usize| -> f64 {
        let w = &s[from.min(s.len())..to.min(s.len())];
        match (w.first(), w.last()) {
            (Some(a), Some(b)) if b.sim_s > a.sim_s => (b.wall_s - a.wall_s) / (b.sim_s - a.sim_s) * 1e3,
            _ => f64::NAN,
        }
    };
    let n = s.len();
    SoakReport {
        rate_min_hz: rates.iter().copied().fold(f64::INFINITY, f64::min),
        rate_max_hz: rates.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        rss_start_kb: s.first().map_or(0, |x| x.rss_kb),
        rss_end_kb: s.last().map_or(0, |x| x.rss_kb),
        wall_ms_per_s_first_quarter: quarter(0, n / 4 + 1),
        wall_ms_per_s_last_quarter: quarter(n - n / 4 - 1, n),
        xi_abs_max: s.iter().flat_map(|x| x.xi_hat).map(f64::abs).fold(0.0, f64::max),
        flight,
    }
}

/// Invariants of a soak; empty when they held.
pub fn soak_violations(r: &SoakReport, rate_hz: f64) -> Vec<String> {
    let mut v = Vec::new();
    let f = &r.flight;
    if f.non_finite_setpoints > 0 {
        v.push(format!("{} non-finite setpoints", f.non_finite_setpoints));
    }
    if !f.xi_in_bounds {
        v.push("xi_hat left its bounds".into());
    }
    if f.ended != "completed" {
        v.push(format!("the flight ended: {}", f.ended));
    }
    // 2 % loss each way: about 96 % of the setpoints arrive; a drifting
    // loop would leave this band.
    if !(r.rate_min_hz >= 0.85 * rate_hz && r.rate_max_hz <= 1.1 * rate_hz) {
        v.push(format!(
            "setpoint rate left [{:.1}, {:.1}] Hz: {:.2}..{:.2} Hz",
            0.85 * rate_hz,
            1.1 * rate_hz,
            r.rate_min_hz,
            r.rate_max_hz
        ));
    }
    // Memory: the preallocated metrics aside, nothing grows with time.
    if r.rss_end_kb > r.rss_start_kb + 16 * 1024 {
        v.push(format!("RSS grew from {} kB to {} kB", r.rss_start_kb, r.rss_end_kb));
    }
    v
}

pub fn soak_spec(duration: f64, sample_every: f64) -> anyhow::Result<FlightSpec> {
    let mut spec = FlightSpec::new("soak", duration);
    spec.faults = FaultConfig::parse(SOAK_FAULTS, Path::new("soak faults"))?;
    spec.sample_every_s = Some(sample_every);
    Ok(spec)
}

pub fn soak(a: SoakArgs) -> anyhow::Result<()> {
    if !(a.duration.is_finite() && (10.0..=86_400.0).contains(&a.duration)) {
        bail!("--duration {} must be in [10, 86400] s", a.duration);
    }
    if !(a.sample_every.is_finite() && a.sample_every >= 1.0 && a.sample_every <= a.duration / 2.0) {
        bail!("--sample-every {} must be in [1, duration / 2] s", a.sample_every);
    }
    let (root, _keep) = out_dir(&a.out)?;
    let clock = if a.real_time { ClockKind::RealTime } else { ClockKind::Simulated };
    let spec = soak_spec(a.duration, a.sample_every)?;
    let flight = fly(&spec, clock, &root.join("soak"))?;
    let report = soak_report(flight);
    let rate_hz = crate::bench::flight::px4_setup(None)?.1.rate_hz;
    let problems = soak_violations(&report, rate_hz);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let f = &report.flight;
        println!(
            "soak: {:.0} s mission on the {} clock, {:.1} s wall",
            f.mission_time_s,
            clock.name(),
            f.wall_s
        );
        println!("  ended             {}", f.ended);
        println!("  NaN/Inf setpoints {}", f.non_finite_setpoints);
        println!(
            "  xi_hat            in bounds: {}, |xi|max {:.3}, on a bound {:.1} % of rows",
            f.xi_in_bounds,
            report.xi_abs_max,
            f.xi_on_bound_frac * 100.0
        );
        println!(
            "  setpoint rate     {:.2} .. {:.2} Hz per {:.0} s window",
            report.rate_min_hz, report.rate_max_hz, a.sample_every
        );
        println!("  RSS               {} kB -> {} kB", report.rss_start_kb, report.rss_end_kb);
        println!(
            "  wall per sim s    {:.2} ms (first quarter) -> {:.2} ms (last quarter)",
            report.wall_ms_per_s_first_quarter, report.wall_ms_per_s_last_quarter
        );
        println!(
            "  rms               {:.3} m (last half {:.3} m); missed ticks {}; latency p50/p99/max {:.0}/{:.0}/{:.0} us",
            f.rms, f.rms_last_half, f.missed_ticks, f.latency_us[0], f.latency_us[1], f.latency_us[2]
        );
    }
    for p in &problems {
        eprintln!("VIOLATION {p}");
    }
    if a.check && !problems.is_empty() {
        bail!("{} invariant(s) broken", problems.len());
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct ScaleArgs {
    /// Largest number of pairs tried (doubling from 1).
    #[arg(long, default_value_t = 64)]
    pub max: usize,
    /// Mission length per pair (s).
    #[arg(long, default_value_t = 20.0)]
    pub duration: f64,
    /// Worker threads of the runtime (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
    #[arg(long)]
    pub json: bool,
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// One step of the scale search.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ScaleStep {
    pub pairs: usize,
    pub completed: usize,
    pub missed_ticks: u64,
    pub sitl_late_ticks: u64,
    pub latency_p99_us_max: f64,
    pub cpu_s: f64,
    pub wall_s: f64,
    pub rss_kb: u64,
}

pub fn scale(a: ScaleArgs) -> anyhow::Result<()> {
    if !(a.duration.is_finite() && (5.0..=600.0).contains(&a.duration)) {
        bail!("--duration {} must be in [5, 600] s", a.duration);
    }
    let (root, _keep) = out_dir(&a.out)?;
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()));
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(threads)
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    let mut steps = Vec::new();
    let mut pairs = 1;
    while pairs <= a.max {
        let spec = FlightSpec::new("pair", a.duration);
        let dir = root.join(format!("n{pairs}"));
        let cpu0 = crate::bench::cpu_s().unwrap_or(0.0);
        let wall0 = std::time::Instant::now();
        let results: Vec<anyhow::Result<FlightResult>> = rt.block_on(async {
            let mut tasks = Vec::new();
            for i in 0..pairs {
                let spec = spec.clone();
                let d = dir.join(format!("p{i}"));
                tasks.push(tokio::spawn(async move { fly_async(&spec, ClockKind::RealTime, &d).await }));
            }
            let mut out = Vec::new();
            for t in tasks {
                out.push(match t.await {
                    Ok(r) => r.map_err(anyhow::Error::from),
                    Err(e) => Err(anyhow::anyhow!("pair task: {e}")),
                });
            }
            out
        });
        let ok: Vec<&FlightResult> = results.iter().filter_map(|r| r.as_ref().ok()).collect();
        let step = ScaleStep {
            pairs,
            completed: ok.iter().filter(|r| r.ended == "completed").count(),
            missed_ticks: ok.iter().map(|r| r.missed_ticks).sum(),
            sitl_late_ticks: ok.iter().map(|r| r.sitl_late_ticks).sum(),
            latency_p99_us_max: ok.iter().map(|r| r.latency_us[1]).fold(0.0, f64::max),
            cpu_s: crate::bench::cpu_s().unwrap_or(0.0) - cpu0,
            wall_s: wall0.elapsed().as_secs_f64(),
            rss_kb: crate::bench::rss_kb().unwrap_or(0),
        };
        if !a.json {
            eprintln!(
                "  {:>3} pairs: {}/{} completed, {} missed ticks, {} late SITL ticks, p99 {:.0} us, CPU {:.1} s in {:.1} s",
                step.pairs,
                step.completed,
                pairs,
                step.missed_ticks,
                step.sitl_late_ticks,
                step.latency_p99_us_max,
                step.cpu_s,
                step.wall_s
            );
        }
        let clean = step.completed == pairs && step.missed_ticks == 0;
        steps.push(step);
        // Clear the directory as we go: 64 pairs of logs add up.
        let _ = std::fs::remove_dir_all(&dir);
        if !clean {
            break;
        }
        pairs *= 2;
    }
    let best = steps
        .iter()
        .filter(|s| s.completed == s.pairs && s.missed_ticks == 0)
        .map(|s| s.pairs)
        .max()
        .unwrap_or(0);
    if a.json {
        println!(
            "{}",
            serde_json::json!({ "pairs_without_missed_tick": best, "steps": steps, "threads": threads })
        );
    } else {
        println!(
            "{best} SITL + bridge pairs at 30 Hz with no missed tick ({threads} worker threads; doubling, so the true figure is in [{best}, {}))",
            best * 2
        );
    }
    Ok(())
}
