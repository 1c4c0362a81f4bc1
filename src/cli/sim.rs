//! `quadapt sim`, `quadapt check-config`, `quadapt plot`.

use crate::config::{load_profile, Profile};
use crate::core::control::ControllerCase;
use crate::log::{CsvLog, LogRow, Summary};
use crate::plot::RunTraces;
use crate::sim::{sweep_with, RowSink, RunSpec};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Controller case: kinematic, fixed, adaptive, identified, feedforward, autopilot or all (the paper four and both baselines).
    #[arg(long, default_value = "all")]
    pub case: String,
    /// Angular rates of the figure-eight (rad/s), comma-separated; default: the scenario's list.
    #[arg(long, value_delimiter = ',')]
    pub omega: Vec<f64>,
    /// Length of each run (s); default: the scenario's.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Scenario / vehicle profile.
    #[arg(long, default_value = "sitl/paper-sim.toml")]
    pub scenario: PathBuf,
    /// Output directory (default `runs/sim-<unix time>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace a previous run in `--out` (refused otherwise).
    #[arg(long)]
    pub overwrite: bool,
    /// Print summary.json to stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Skip the SVG plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Write every N-th control step to log.csv (the first step always);
    /// summary.json and the figures still use every step.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub log_every: u64,
}

#[derive(Debug, clap::Args)]
pub struct CheckConfigArgs {
    /// A vehicle profile / scenario (`sitl/*.toml`), bridge config or mission file.
    pub file: PathBuf,
}

#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    /// A run directory holding `log.csv` files (directly or one level down).
    pub run_dir: PathBuf,
    /// Draw |e(t)| (fig3) on a log10 axis.
    #[arg(long)]
    pub log_error: bool,
}

/// Parse `--case`.
/// `all` means every case that applies to the vehicle (`applicable`).
pub fn parse_cases(s: &str, applicable: &[ControllerCase]) -> Result<Vec<ControllerCase>> {
    if s == "all" {
        return Ok(applicable.to_vec());
    }
    s.split(',')
        .map(|c| {
            let case = ControllerCase::parse(c.trim())
                .with_context(|| format!("--case {c}: expected kinematic, fixed, adaptive, identified, feedforward, autopilot or all"))?;
            if !applicable.contains(&case) {
                bail!(
                    "--case {c}: does not apply to this vehicle (it takes {})",
                    applicable.iter().map(|c| c.name()).collect::<Vec<_>>().join(", ")
                );
            }
            Ok(case)
        })
        .collect()
}

/// A fresh run directory name under `runs/`.
pub fn default_run_dir(kind: &str) -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    PathBuf::from("runs").join(format!("{kind}-{secs}"))
}

/// The runs `a` asks for on `profile`, every option checked first.
pub fn plan(a: &SimArgs, profile: &Profile) -> Result<Vec<RunSpec>> {
    let cases = parse_cases(&a.case, &profile.cases())?;
    let omegas = if a.omega.is_empty() {
        profile.sim.omegas.clone()
    } else {
        a.omega.clone()
    };
    let max_w = crate::config::MAX_OMEGA_RADPS;
    if let Some(bad) = omegas.iter().find(|w| !(w.is_finite() && **w > 0.0 && **w <= max_w)) {
        bail!("--omega {bad}: must be in (0, {max_w}] rad/s");
    }
    let duration_s = a.duration.unwrap_or(profile.sim.duration_s);
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= crate::config::limits::MAX_DURATION_S) {
        bail!("--duration {duration_s}: must be in (0, 86400] s");
    }
    if a.threads > 1024 {
        bail!("--threads {}: at most 1024 (0 = all cores)", a.threads);
    }
    Ok(cases
        .iter()
        .flat_map(|&case| omegas.iter().map(move |&omega| RunSpec { case, omega, duration_s }))
        .collect())
}

pub fn run(a: SimArgs) -> Result<()> {
    let profile = load_profile(&a.scenario)?;
    let specs = plan(&a, &profile)?;
    if profile.velocity_commands {
        // Offline the flight runs anyway: say what a real one would refuse.
        let mut omegas: Vec<f64> = specs.iter().map(|s| s.omega).collect();
        omegas.dedup();
        for w in omegas {
            let peak = profile.reference.with_omega(w).peak_kinematics();
            for f in crate::core::feasibility::check(&peak, &profile.command.per_axis(), profile.plant.autopilot.as_ref()) {
                eprintln!("warning: omega {w}: {f}");
            }
        }
    }
    let out = a.out.clone().unwrap_or_else(|| default_run_dir("sim"));
    if out.join("summary.json").exists() && !a.overwrite {
        bail!(
            "{} holds a previous run (summary.json); give another --out or --overwrite",
            out.display()
        );
    }
    std::fs::create_dir_all(&out).with_context(|| format!("create {}", out.display()))?;

    // Runs done and the time left: live on a terminal, a plain line every
    // 10 % or 5 s otherwise (none for a run of a second or two).
    let counter = super::progress::RunCounter::new(specs.len() as u64, "runs");
    let progress = |done: usize| counter.done(done as u64);
    // Which traces the figures draw: xi_hat(t) of the adaptive runs, the
    // reference of the first run of each omega.
    let traces_of = |i: usize| {
        let spec = &specs[i];
        let rows = (spec.duration_s * profile.rate_hz).round() as u64;
        let t = RunTraces::with_expected_rows(spec.name(), spec.case.name().to_string(), Some(spec.omega), rows);
        let t = if RunTraces::shows_xi(spec.case.name()) { t } else { t.without_xi() };
        let first_of_omega = specs.iter().position(|s| format!("{}", s.omega) == format!("{}", spec.omega)) == Some(i);
        if first_of_omega {
            t
        } else {
            t.without_reference()
        }
    };
    let make_recorder = |i: usize| RunRecorder::open(&out, &specs[i], a.log_every, (!a.no_plots).then(|| traces_of(i)));
    let outcomes = sweep_with(&profile, &specs, a.threads, &make_recorder, &progress);
    let took = counter.finish();
    if specs.len() > 1 {
        super::progress::line(&format!("  {} runs in {:.2} s", specs.len(), took.as_secs_f64()));
    }
    let mut summary = Summary { runs: Vec::new() };
    let mut traces = Vec::new();
    for (outcome, recorder) in outcomes {
        let xi_true = outcome.summary.xi_true;
        traces.extend(recorder.finish()?.into_iter().map(|mut t| {
            t.xi_true = xi_true;
            t
        }));
        summary.runs.push(outcome.summary);
    }
    // The order `quadapt plot` finds them in (run directories by name), so
    // both draw each case in the same colour.
    traces.sort_by(|a, b| a.name.cmp(&b.name));
    summary
        .write(&out.join("summary.json"))
        .with_context(|| format!("write {}", out.join("summary.json").display()))?;
    let plots = if a.no_plots {
        Vec::new()
    } else {
        crate::plot::render_traces(&out, &traces).with_context(|| format!("plots in {}", out.display()))?
    };
    if a.json {
        println!("{}", summary.to_json());
    } else {
        print_table(&profile, &summary);
        println!(
            "logs, summary.json{} in {}",
            if plots.is_empty() { "" } else { " and plots" },
            out.display()
        );
    }
    Ok(())
}

/// One run's sink: its `log.csv` (every `log_every`-th row, written as the
/// run goes) and its figures' traces. A write error is kept and reported
/// after the sweep; the run itself carries on (its summary is still good).
struct RunRecorder {
    path: PathBuf,
    csv: Option<CsvLog>,
    /// What failed ("create" or "write") and how.
    error: Option<(&'static str, std::io::Error)>,
    log_every: u64,
    seen: u64,
    traces: Option<RunTraces>,
}

impl RunRecorder {
    fn open(out: &Path, spec: &RunSpec, log_every: u64, traces: Option<RunTraces>) -> RunRecorder {
        let dir = out.join(spec.name());
        let path = dir.join("log.csv");
        let (csv, error) = match std::fs::create_dir_all(&dir).and_then(|()| CsvLog::create_bulk(&path)) {
            Ok(csv) => (Some(csv), None),
            Err(e) => (None, Some(("create", e))),
        };
        RunRecorder {
            path,
            csv,
            error,
            log_every,
            seen: 0,
            traces,
        }
    }

    /// The log written out to its end, then the traces.
    fn finish(mut self) -> Result<Option<RunTraces>> {
        if let Some(mut csv) = self.csv.take() {
            if let Err(e) = csv.flush() {
                self.error.get_or_insert(("write", e));
            }
        }
        match self.error {
            Some((what, e)) => Err(e).with_context(|| format!("{what} {}", self.path.display())),
            None => Ok(self.traces),
        }
    }
}

impl RowSink for RunRecorder {
    #[inline]
    fn push(&mut self, row: &LogRow) {
        if self.seen.is_multiple_of(self.log_every) {
            if let Some(csv) = &mut self.csv {
                if let Err(e) = csv.write(row) {
                    self.error = Some(("write", e));
                    self.csv = None;
                }
            }
        }
        self.seen += 1;
        if let Some(t) = &mut self.traces {
            t.push(row);
        }
    }
}

/// The comparison table: IAE and rms_last60 per case and omega.
pub fn print_table(profile: &Profile, s: &Summary) {
    println!("scenario {} ({} Hz)", profile.name, profile.rate_hz);
    println!("{:<28} {:>10} {:>8} {:>11} {:>8}", "run", "IAE", "rms", "rms_last60", "max");
    for r in &s.runs {
        println!(
            "{:<28} {:>10.3} {:>8.4} {:>11.4} {:>8.4}",
            r.name, r.iae, r.rms, r.rms_last60, r.max
        );
    }
    for r in s.runs.iter().filter(|r| r.case == "adaptive") {
        let fmt = |v: &[f64; 8]| v.iter().map(|x| format!("{x:7.4}")).collect::<Vec<_>>().join(" ");
        println!("xi_final {:<19} {}", r.name, fmt(&r.xi_final));
        if let Some(t) = &r.xi_true {
            println!("xi_true  {:<19} {}", "", fmt(t));
        }
    }
}

pub fn check_config(a: CheckConfigArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.file).with_context(|| format!("read {}", a.file.display()))?;
    let table: toml::Table = toml::from_str(&text).with_context(|| format!("{}: not valid TOML", a.file.display()))?;
    if table.contains_key("plant") {
        let p = Profile::parse(&text, &a.file)?;
        println!("profile {} ({})", p.name, a.file.display());
        println!("plant:      {:?}", p.plant);
        println!("true xi:    {:?}", p.plant.gains.to_xi().as_slice());
        println!("command:    {:?}", p.command);
        println!(
            "controller: {:?} at {} Hz",
            p.controller_config(ControllerCase::Adaptive),
            p.rate_hz
        );
        println!("reference:  {:?}", p.reference);
        println!("sim:        {:?}", p.sim);
        return Ok(());
    }
    if table.contains_key("connection") {
        let c = crate::config::companion::CompanionConfig::parse(&text, &a.file)?;
        println!("bridge config ({})", a.file.display());
        println!("{c:#?}");
        return Ok(());
    }
    if table.contains_key("trajectory") || table.contains_key("segment") {
        let m = crate::mission::Mission::parse(&text, &a.file)?;
        println!("mission {} ({})", m.name, a.file.display());
        match &m.timeline {
            Some(tl) => {
                println!(
                    "{:.2} s, origin {:?}, end {:?}; timeline (mission time):",
                    m.duration_s, m.origin, m.end
                );
                print!("{}", tl.render());
            }
            None => println!("{m:#?}"),
        }
        return Ok(());
    }
    bail!(
        "{}: neither a vehicle profile ([plant]), a bridge config ([connection]) nor a mission ([trajectory] or [[segment]])",
        a.file.display()
    )
}

pub fn plot(a: PlotArgs) -> Result<()> {
    let opts = crate::plot::PlotOptions { log_error: a.log_error };
    let files = crate::plot::render_run_with(&a.run_dir, opts).with_context(|| format!("plots in {}", a.run_dir.display()))?;
    for f in files {
        println!("{}", f.display());
    }
    Ok(())
}
