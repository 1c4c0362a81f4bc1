//! `quadapt bench`: medians of the controller step, the paper sweep as a
//! whole process, and real-time flights at 30/50/250 Hz (state -> setpoint
//! latency inside the bridge, CPU and RSS of the process holding bridge and
//! SITL), optionally the pairs one machine serves; and `quadapt bench
//! latency`, the state -> setpoint latency of `quadapt fly` timed from
//! outside its process by a stand-in autopilot (`bench::latency`).

use super::bench::out_dir;
use crate::bench::flight::{fly, ClockKind, FlightSpec};
use crate::bench::latency::{measure, GroundCase, LatencyOptions, LatencyRun};
use crate::bench::{cpu_s, median, rss_kb};
use crate::config::Profile;
use crate::core::control::{Controller, ControllerCase, StepFlags};
use crate::core::model::VehicleState;
use crate::core::trajectory::Trajectory;
use anyhow::{bail, Context};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Nanoseconds per adaptive controller step (one median-able sample).
pub fn controller_step_ns(steps: u32) -> anyhow::Result<f64> {
    let profile = Profile::parse(crate::config::embedded::PAPER_SIM, Path::new("paper-sim.toml"))?;
    let mut ctl = Controller::new(profile.controller_config(ControllerCase::Adaptive));
    let traj = Trajectory::paper_figure8(1.0);
    let dt = 1.0 / profile.rate_hz;
    let mut state = VehicleState::at_rest(traj.sample(0.0).pose);
    let t0 = Instant::now();
    let mut sink = 0.0;
    for k in 0..steps {
        let t = k as f64 * dt;
        let r = traj.sample(t);
        let out = ctl.step(dt, &state, &r, StepFlags::default());
        // Follow the reference loosely so the law sees a moving error.
        state.pose = r.pose + out.u * 1e-3;
        sink += out.u[0];
    }
    let ns = t0.elapsed().as_secs_f64() * 1e9 / steps as f64;
    std::hint::black_box(sink);
    Ok(ns)
}

/// Wall time (s) of `quadapt sim` for the paper's 16 runs, logs and figures
/// included, as a whole process.
pub fn paper_sweep_s(dir: &Path) -> anyhow::Result<f64> {
    let exe = std::env::current_exe().context("where is quadapt")?;
    let t0 = Instant::now();
    let out = std::process::Command::new(exe)
        .args(["sim", "--overwrite", "--out"])
        .arg(dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .output()
        .context("run quadapt sim")?;
    let s = t0.elapsed().as_secs_f64();
    if !out.status.success() {
        bail!("quadapt sim failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    Ok(s)
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct RatePoint {
    pub rate_hz: f64,
    pub flights: usize,
    /// Medians over the flights of each flight's p50, p99 and max (us).
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub latency_max_us: f64,
    /// CPU of the process (bridge + SITL) over the flight, % of one core.
    pub cpu_pct: f64,
    pub rss_kb: u64,
    pub missed_ticks: u64,
    /// From outside: `quadapt fly` against the stand-in autopilot, medians
    /// over the runs of each run's p50, p99 and max (us).
    pub outside: OutsideLatency,
}

/// Medians of repeated from-outside measurements at one rate.
#[derive(Debug, Clone, serde::Serialize)]
pub struct OutsideLatency {
    pub rate_hz: f64,
    pub runs: usize,
    pub samples_per_run: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// Load average (1 min) before and after, as /proc/loadavg tells it.
    pub load_before: Option<f64>,
    pub load_after: Option<f64>,
    pub each: Vec<LatencyRun>,
}

/// The 1-minute load average.
pub fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// `runs` from-outside measurements of `samples` states each at `rate_hz`.
pub fn outside_latency(rate_hz: f64, runs: usize, samples: usize, dir: &Path, say: &dyn Fn(&str)) -> anyhow::Result<OutsideLatency> {
    let exe = std::env::current_exe().context("where is quadapt")?;
    let opts = LatencyOptions {
        exe,
        rate_hz,
        samples,
        timeout: Duration::from_secs_f64(samples as f64 / rate_hz + 60.0),
        ground: None,
    };
    let load_before = load_average();
    let mut each = Vec::new();
    for k in 0..runs {
        let r = measure(&opts, &dir.join(format!("outside{rate_hz}-{k}")))?;
        say(&format!(
            "    {:>3.0} Hz run {}: p50 {:.0} us, p99 {:.0} us, max {:.0} us ({} states, {} setpoints, {} overtaken)",
            rate_hz, k, r.p50_us, r.p99_us, r.max_us, r.states_sent, r.setpoints_received, r.overtaken
        ));
        each.push(r);
    }
    let med = |f: fn(&LatencyRun) -> f64| median(&mut each.iter().map(f).collect::<Vec<_>>());
    Ok(OutsideLatency {
        rate_hz,
        runs,
        samples_per_run: samples,
        p50_us: med(|r| r.p50_us),
        p99_us: med(|r| r.p99_us),
        max_us: med(|r| r.max_us),
        load_before,
        load_after: load_average(),
        each,
    })
}

/// The same flight with a quiet and with a flooded ground-station endpoint,
/// pair by pair.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FloodComparison {
    pub rate_hz: f64,
    pub pairs: usize,
    pub samples_per_run: usize,
    pub frames_per_s: f64,
    /// Medians over the runs of each run's p50, p99 and max (us).
    pub quiet: [f64; 3],
    pub flood: [f64; 3],
    /// flood / quiet of each median.
    pub ratio: [f64; 3],
    pub load_before: Option<f64>,
    pub load_after: Option<f64>,
    /// In flight order: quiet, flood, quiet, flood, ...
    pub each: Vec<LatencyRun>,
}

/// `pairs` x (quiet, flooded) from-outside measurements at `rate_hz`,
/// alternating (ABAB) so that both cases see the same machine.
pub fn flood_comparison(
    rate_hz: f64,
    pairs: usize,
    samples: usize,
    frames_per_s: f64,
    dir: &Path,
    say: &dyn Fn(&str),
) -> anyhow::Result<FloodComparison> {
    let exe = std::env::current_exe().context("where is quadapt")?;
    let load_before = load_average();
    let mut each = Vec::new();
    for k in 0..pairs {
        for case in [GroundCase::Quiet, GroundCase::Flood { frames_per_s }] {
            let opts = LatencyOptions {
                exe: exe.clone(),
                rate_hz,
                samples,
                timeout: Duration::from_secs_f64(samples as f64 / rate_hz + 60.0),
                ground: Some(case),
            };
            let name = if case == GroundCase::Quiet { "quiet" } else { "flood" };
            let r = measure(&opts, &dir.join(format!("gcs{rate_hz}-{k}-{name}")))?;
            let flood = r.flood.as_ref().map_or(String::new(), |f| {
                format!(
                    "; flood sent {}, datagrams to the flooder {}, refused unsigned/badsig/replay/sysid {:?}/{:?}/{:?}/{:?}, kernel drops {:?}",
                    f.sent_total,
                    f.received,
                    f.refused_unsigned,
                    f.refused_bad_signature,
                    f.refused_replay,
                    f.refused_system_id,
                    f.kernel_dropped
                )
            });
            say(&format!(
                "    {rate_hz:>3.0} Hz pair {k} {name}: p50 {:.0} us, p99 {:.0} us, max {:.0} us ({} states, {} setpoints){flood}",
                r.p50_us, r.p99_us, r.max_us, r.states_sent, r.setpoints_received
            ));
            each.push(r);
        }
    }
    let med = |flooded: bool, f: fn(&LatencyRun) -> f64| {
        median(&mut each.iter().filter(|r| r.flood.is_some() == flooded).map(f).collect::<Vec<_>>())
    };
    let quiet = [med(false, |r| r.p50_us), med(false, |r| r.p99_us), med(false, |r| r.max_us)];
    let flood = [med(true, |r| r.p50_us), med(true, |r| r.p99_us), med(true, |r| r.max_us)];
    Ok(FloodComparison {
        rate_hz,
        pairs,
        samples_per_run: samples,
        frames_per_s,
        quiet,
        flood,
        ratio: std::array::from_fn(|i| flood[i] / quiet[i]),
        load_before,
        load_after: load_average(),
        each,
    })
}

fn print_flood_table(points: &[FloodComparison]) {
    println!("| rate | ground station | p50 / p99 / max (median of runs) | runs x states | load average before / after |\n| --- | --- | --- | --- | --- |");
    let load = |l: Option<f64>| l.map_or("?".into(), |l| format!("{l:.2}"));
    for p in points {
        let [a, b, c] = p.quiet;
        let [d, e, f] = p.flood;
        let [x, y, z] = p.ratio;
        let (lb, la) = (load(p.load_before), load(p.load_after));
        println!(
            "| {:.0} Hz | endpoint open, quiet | {a:.0} / {b:.0} / {c:.0} us | {} x {} | {lb} / {la} |",
            p.rate_hz, p.pairs, p.samples_per_run
        );
        println!(
            "| {:.0} Hz | flooding, {:.0} frames/s | {d:.0} / {e:.0} / {f:.0} us | {} x {} | |",
            p.rate_hz, p.frames_per_s, p.pairs, p.samples_per_run
        );
        println!("| {:.0} Hz | ratio flood / quiet | {x:.2} / {y:.2} / {z:.2} | | |", p.rate_hz);
    }
}

#[derive(Debug, clap::Args)]
pub struct LatencyArgs {
    /// Control (and stream) rates (Hz).
    #[arg(long, value_delimiter = ',', default_values_t = vec![30.0, 50.0, 250.0])]
    pub rates: Vec<f64>,
    /// States timed per run once the bridge is in control.
    #[arg(long, default_value_t = 600)]
    pub samples: usize,
    /// Runs per rate (medians are printed).
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Where the runs' directories go (default: a temporary directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Instead: a `[[gcs]]` endpoint with signing on, quiet against flooded
    /// by a ground station (signed, unsigned, badly signed and replayed
    /// frames, commands outside the dialect, garbage), `--repeats` pairs
    /// flown alternately.
    #[arg(long)]
    pub gcs_flood: bool,
    /// Frames per second of the flood.
    #[arg(long, default_value_t = 5000.0)]
    pub flood_rate: f64,
}

pub fn latency(a: LatencyArgs) -> anyhow::Result<()> {
    if a.repeats == 0 || a.repeats > 100 {
        bail!("--repeats {} must be in [1, 100]", a.repeats);
    }
    if !(10..=100_000).contains(&a.samples) {
        bail!("--samples {} must be in [10, 100000]", a.samples);
    }
    if let Some(hz) = a.rates.iter().find(|h| !(h.is_finite() && (1.0..=250.0).contains(*h))) {
        bail!("--rates: {hz} Hz must be in [1, 250]");
    }
    let (root, _keep) = out_dir(&a.out)?;
    let json = a.json;
    let say = |s: &str| {
        if !json {
            eprintln!("{s}");
        }
    };
    if a.gcs_flood {
        if !(a.flood_rate.is_finite() && (1.0..=1e6).contains(&a.flood_rate)) {
            bail!("--flood-rate {} must be in [1, 1000000] frames/s", a.flood_rate);
        }
        let mut points = Vec::new();
        for &hz in &a.rates {
            points.push(flood_comparison(hz, a.repeats, a.samples, a.flood_rate, &root, &say)?);
        }
        if json {
            println!("{}", serde_json::to_string_pretty(&points)?);
        } else {
            print_flood_table(&points);
        }
        return Ok(());
    }
    let mut points = Vec::new();
    for &hz in &a.rates {
        points.push(outside_latency(hz, a.repeats, a.samples, &root, &say)?);
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&points)?);
    } else {
        println!("| rate | p50 / p99 / max (median of runs) | runs x states | load average before / after |\n| --- | --- | --- | --- |");
        for p in &points {
            println!(
                "| {:.0} Hz | {:.0} / {:.0} / {:.0} us | {} x {} | {} / {} |",
                p.rate_hz,
                p.p50_us,
                p.p99_us,
                p.max_us,
                p.runs,
                p.samples_per_run,
                p.load_before.map_or("?".into(), |l| format!("{l:.2}")),
                p.load_after.map_or("?".into(), |l| format!("{l:.2}"))
            );
        }
    }
    Ok(())
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct PerfReport {
    pub controller_step_ns: f64,
    pub paper_sweep_s: f64,
    pub rates: Vec<RatePoint>,
    pub repeats: usize,
    pub cores: usize,
}

pub fn perf_with(repeats: usize, json: bool, out: &Option<PathBuf>, rates: &[f64], flight_s: f64) -> anyhow::Result<()> {
    if repeats == 0 || repeats > 100 {
        bail!("--repeats {repeats} must be in [1, 100]");
    }
    let (root, _keep) = out_dir(out)?;
    let say = |s: &str| {
        if !json {
            eprintln!("{s}");
        }
    };
    let mut step: Vec<f64> = (0..repeats).map(|_| controller_step_ns(200_000)).collect::<anyhow::Result<_>>()?;
    let step = median(&mut step);
    say(&format!("  controller step      {step:.0} ns (median of {repeats})"));
    let mut sweep: Vec<f64> = (0..repeats)
        .map(|k| paper_sweep_s(&root.join(format!("sweep{k}"))))
        .collect::<anyhow::Result<_>>()?;
    let sweep = median(&mut sweep);
    say(&format!("  paper sweep          {sweep:.3} s whole process (median of {repeats})"));
    let mut points = Vec::new();
    for &hz in rates {
        let (mut p50, mut p99, mut max, mut cpu) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut rss = 0;
        let mut missed = 0;
        let flights = repeats.min(3);
        for k in 0..flights {
            let mut spec = FlightSpec::new(&format!("rate{hz}"), flight_s);
            spec.rate_hz = Some(hz);
            let c0 = cpu_s().unwrap_or(0.0);
            let r = fly(&spec, ClockKind::RealTime, &root.join(format!("rate{hz}-{k}")))?;
            let c1 = cpu_s().unwrap_or(0.0);
            p50.push(r.latency_us[0]);
            p99.push(r.latency_us[1]);
            max.push(r.latency_us[2]);
            cpu.push((c1 - c0) / r.wall_s * 100.0);
            rss = rss.max(rss_kb().unwrap_or(0));
            missed += r.missed_ticks;
        }
        let outside = outside_latency(hz, flights, 600, &root, &say)?;
        let p = RatePoint {
            rate_hz: hz,
            flights,
            latency_p50_us: median(&mut p50),
            latency_p99_us: median(&mut p99),
            latency_max_us: median(&mut max),
            cpu_pct: median(&mut cpu),
            rss_kb: rss,
            missed_ticks: missed,
            outside,
        };
        say(&format!(
            "  {:>3.0} Hz              latency p50 {:.0} us, p99 {:.0} us, max {:.0} us; CPU {:.1} %; RSS {} kB; missed ticks {} ({} flights)",
            hz, p.latency_p50_us, p.latency_p99_us, p.latency_max_us, p.cpu_pct, p.rss_kb, p.missed_ticks, flights
        ));
        points.push(p);
    }
    let report = PerfReport {
        controller_step_ns: step,
        paper_sweep_s: sweep,
        rates: points,
        repeats,
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("| measurement | median |\n| --- | --- |");
        println!("| controller step (adaptive) | {:.0} ns |", report.controller_step_ns);
        println!(
            "| paper sweep, 16 runs, logs + figures, whole process | {:.3} s |",
            report.paper_sweep_s
        );
        for p in &report.rates {
            println!(
                "| {:.0} Hz: latency p50 / p99 / max (inside the bridge) | {:.0} / {:.0} / {:.0} us |\n| {:.0} Hz: latency p50 / p99 / max (from outside, `quadapt fly` and a stand-in autopilot) | {:.0} / {:.0} / {:.0} us |\n| {:.0} Hz: CPU (bridge + SITL, one process) / RSS | {:.1} % / {} kB |",
                p.rate_hz,
                p.latency_p50_us,
                p.latency_p99_us,
                p.latency_max_us,
                p.rate_hz,
                p.outside.p50_us,
                p.outside.p99_us,
                p.outside.max_us,
                p.rate_hz,
                p.cpu_pct,
                p.rss_kb
            );
        }
        println!("(pairs per machine: quadapt bench scale)");
    }
    Ok(())
}
