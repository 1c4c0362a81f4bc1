//! `quadapt sim`, `quadapt check-config`, `quadapt plot`.

use crate::config::{load_profile, Profile};
use crate::control::ControllerCase;
use crate::log::{CsvLog, Summary};
use crate::sim::{sweep, RunOutcome, RunSpec};
use anyhow::{bail, Context, Result};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Controller case: kinematic, fixed, adaptive, identified or all.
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
    /// Print summary.json to stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Skip the SVG plots.
    #[arg(long)]
    pub no_plots: bool,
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
    let out = a.out.clone().unwrap_or_else(|| default_run_dir("sim"));
    std::fs::create_dir_all(&out).with_context(|| format!("create {}", out.display()))?;

    let show_progress = std::io::stderr().is_terminal() && specs.len() > 1;
    let total = specs.len();
    let progress = move |done: usize| {
        if show_progress {
            eprint!("\r  {done}/{total} runs");
            let _ = std::io::stderr().flush();
        }
    };
    let started = std::time::Instant::now();
    let outcomes = sweep(&profile, &specs, true, a.threads, &progress);
    if show_progress {
        eprintln!("\r  {total}/{total} runs in {:.2} s", started.elapsed().as_secs_f64());
    }
    write_run_logs(&out, &outcomes)?;
    let summary = Summary {
        runs: outcomes.iter().map(|o| o.summary.clone()).collect(),
    };
    summary
        .write(&out.join("summary.json"))
        .with_context(|| format!("write {}", out.join("summary.json").display()))?;
    let plots = if a.no_plots {
        Vec::new()
    } else {
        crate::plot::render_run(&out).with_context(|| format!("plots in {}", out.display()))?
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

fn write_run_logs(out: &Path, outcomes: &[RunOutcome]) -> Result<()> {
    for o in outcomes {
        let dir = out.join(&o.summary.name);
        std::fs::create_dir_all(&dir).with_context(|| format!("create {}", dir.display()))?;
        let path = dir.join("log.csv");
        let mut log = CsvLog::create(&path).with_context(|| format!("create {}", path.display()))?;
        for r in &o.rows {
            log.write(r).with_context(|| format!("write {}", path.display()))?;
        }
        log.flush().with_context(|| format!("write {}", path.display()))?;
    }
    Ok(())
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
        let c = crate::companion_config::CompanionConfig::parse(&text, &a.file)?;
        println!("bridge config ({})", a.file.display());
        println!("{c:#?}");
        return Ok(());
    }
    if table.contains_key("trajectory") {
        let m = crate::mission::Mission::parse(&text, &a.file)?;
        println!("mission {} ({})", m.name, a.file.display());
        println!("{m:#?}");
        return Ok(());
    }
    bail!(
        "{}: neither a vehicle profile ([plant]), a bridge config ([connection]) nor a mission ([trajectory])",
        a.file.display()
    )
}

pub fn plot(a: PlotArgs) -> Result<()> {
    let files = crate::plot::render_run(&a.run_dir).with_context(|| format!("plots in {}", a.run_dir.display()))?;
    for f in files {
        println!("{}", f.display());
    }
    Ok(())
}
