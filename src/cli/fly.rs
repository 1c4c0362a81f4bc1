//! `quadapt fly`: the companion-computer bridge.

use crate::bridge::{read_xi, Bridge, FlightReport, Outcome};
use crate::config::companion::{embedded as cfg_embedded, ArDroneConnection, CompanionConfig};
use crate::core::control::ControllerCase;
use crate::link::VehicleUrl;
use crate::mission::{embedded as mission_embedded, Mission};
use anyhow::{bail, Context};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct FlyArgs {
    /// Bridge configuration (TOML), e.g. config/px4-sitl.toml.
    #[arg(long)]
    pub config: PathBuf,
    /// Mission file (TOML). Without it: with `[[gcs]]` endpoints configured the
    /// bridge waits for a ground station's start command; otherwise it flies
    /// the paper's figure-eight (config/missions/figure8.toml).
    #[arg(long)]
    pub mission: Option<PathBuf>,
    /// Connection URL, overriding the config's `connection.url`.
    #[arg(long)]
    pub connect: Option<String>,
    /// Run directory for log.csv, summary.json, flight.tlog, xi.json (default runs/fly-<time>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Mission duration in seconds, overriding the mission file.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Angular rate of a figure-eight or circle mission (rad/s).
    #[arg(long)]
    pub omega: Option<f64>,
    /// Controller case, overriding the config: kinematic | fixed | adaptive | identified | feedforward | autopilot.
    #[arg(long)]
    pub case: Option<String>,
    /// Start xi_hat from a previous flight's xi.json.
    #[arg(long)]
    pub xi_init: Option<PathBuf>,
    /// Print summary.json to stdout.
    #[arg(long)]
    pub json: bool,
    /// Replace the previous run in `--out` (refused otherwise); its files
    /// go only when this flight writes its first one.
    #[arg(long)]
    pub overwrite: bool,
    /// Print every timeline event on the console, the live timing every 5 s
    /// included (always in the run's events.jsonl and the web view).
    #[arg(long, short)]
    pub verbose: bool,
    #[command(flatten)]
    pub web: super::web::WebArgs,
}

/// A shipped config or mission when `path` does not exist but names one.
fn read_or_embedded(path: &Path, shipped: &[(&str, &'static str)]) -> anyhow::Result<String> {
    if !path.exists() {
        if let Some(name) = path.file_name().and_then(|n| n.to_str()) {
            if let Some((_, text)) = shipped.iter().find(|(n, _)| *n == name) {
                return Ok(text.to_string());
            }
        }
    }
    std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}

/// `cfg` pointed at `url` (`--connect`): an AR.Drone or a MAVLink link.
pub fn with_connect(cfg: CompanionConfig, url: &str) -> anyhow::Result<CompanionConfig> {
    Ok(match VehicleUrl::parse(url)? {
        VehicleUrl::ArDrone(a) => cfg
            .with_ardrone(ArDroneConnection::at(a))
            .map_err(|e| anyhow::anyhow!("--connect {url}: {} = {}: {}", e.key, e.value, e.reason))?,
        VehicleUrl::Link(u) => cfg.with_url(u),
    })
}

pub fn load_config(path: &Path) -> anyhow::Result<CompanionConfig> {
    let text = read_or_embedded(
        path,
        &[
            ("px4-sitl.toml", cfg_embedded::PX4_SITL),
            ("px4-serial.toml", cfg_embedded::PX4_SERIAL),
            ("ardupilot-sitl.toml", cfg_embedded::ARDUPILOT_SITL),
            ("ardrone.toml", cfg_embedded::ARDRONE),
        ],
    )?;
    Ok(CompanionConfig::parse(&text, path)?)
}

pub fn load_mission(path: &Path) -> anyhow::Result<Mission> {
    let text = read_or_embedded(path, &[("figure8.toml", mission_embedded::FIGURE8)])?;
    Ok(Mission::parse(&text, path)?)
}

/// `YYYYMMDD-HHMMSS` (UTC) for default run directory names.
pub fn timestamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + if m <= 2 { 1 } else { 0 };
    format!("{y:04}{m:02}{d:02}-{:02}{:02}{:02}", rem / 3600, rem / 60 % 60, rem % 60)
}

/// Status lines on stderr with the time since start, below the live
/// progress line when there is one ([`super::progress`]).
pub fn status_printer() -> crate::bridge::SayFn {
    let t0 = Instant::now();
    Arc::new(move |s: &str| super::progress::line(&format!("[{:6.1} s] {s}", t0.elapsed().as_secs_f64())))
}

/// Apply the command-line overrides shared by `fly` and `demo`.
pub fn apply_overrides(
    mut cfg: CompanionConfig,
    mut mission: Mission,
    case: Option<&str>,
    duration: Option<f64>,
    omega: Option<f64>,
    xi_init: Option<&Path>,
) -> anyhow::Result<(CompanionConfig, Mission)> {
    if let Some(c) = case {
        let case = ControllerCase::parse(c)
            .with_context(|| format!("--case {c:?}: use kinematic, fixed, adaptive, identified, feedforward or autopilot"))?;
        cfg = cfg
            .with_case(case)
            .map_err(|e| anyhow::anyhow!("--case: {} = {}: {}", e.key, e.value, e.reason))?;
    }
    if let Some(d) = duration {
        if !(d.is_finite() && d > 0.0 && d <= crate::mission::MAX_DURATION_S) {
            bail!("--duration {d}: must be in (0, 3600] s");
        }
        mission.duration_s = d;
    }
    if let Some(w) = omega {
        if !(w.is_finite() && w > 0.0 && w <= crate::config::MAX_OMEGA_RADPS) {
            bail!("--omega {w}: must be in (0, {}] rad/s", crate::config::MAX_OMEGA_RADPS);
        }
    }
    if let Some(w) = omega {
        mission = mission
            .with_omega(w)
            .map_err(|e| anyhow::anyhow!("{} = {}: {}", e.key, e.value, e.reason))?;
    }
    // The fence contains the start point (checked with the config); the
    // mission's own start must be inside it too, or the climb to it is
    // clamped at the wall.
    if let (Some(g), crate::mission::MissionOrigin::Start) = (cfg.geofence, mission.origin) {
        let p = mission.trajectory.start_pose();
        if !(0..3).all(|i| (g.min[i]..=g.max[i]).contains(&p[i])) {
            bail!(
                "mission {} starts at [{:.2}, {:.2}, {:.2}] m from the start point, outside geofence [{:?}, {:?}]",
                mission.name,
                p[0],
                p[1],
                p[2],
                g.min,
                g.max
            );
        }
    }
    // What the mission demands against the command scale and the autopilot's
    // default limits (the bridge does not read its parameters before flight).
    let autopilot = crate::core::autopilot::AutopilotParams::defaults(cfg.autopilot);
    let findings = crate::core::feasibility::check(&mission.trajectory.peak_kinematics(), &cfg.scale, Some(&autopilot));
    for f in findings.iter().filter(|f| f.severity == crate::core::feasibility::Severity::Warn) {
        tracing::warn!("mission {}: {f} (default limits assumed)", mission.name);
    }
    if let Some(f) = findings.iter().find(|f| f.severity == crate::core::feasibility::Severity::Refuse) {
        bail!("mission {} is not feasible: {f}", mission.name);
    }
    if let Some(p) = xi_init {
        let xi = read_xi(p).with_context(|| format!("--xi-init {}", p.display()))?;
        cfg = cfg
            .with_xi_init(xi)
            .map_err(|e| anyhow::anyhow!("{} = {}: {}", e.key, e.value, e.reason))?;
    }
    Ok((cfg, mission))
}

/// One line per number of the flight's summary.
/// The flight's `summary.json` record on stdout (`--json`).
pub fn print_summary_json(report: &FlightReport) {
    let summary = crate::log::Summary {
        runs: vec![report.summary.clone()],
    };
    println!("{}", summary.to_json());
}

pub fn print_report(r: &FlightReport) {
    let s = &r.summary;
    eprintln!(
        "{}: {:.1} s flown, rms {:.3} m, rms_last60 {:.3} m, max {:.3} m, IAE {:.2}; latency p50 {:.0} us p99 {:.0} us; {} setpoints, {} states; failsafes: {}",
        s.name,
        s.duration_s,
        s.rms,
        s.rms_last60,
        s.max,
        s.iae,
        s.loop_latency_us.p50,
        s.loop_latency_us.p99,
        s.setpoints_sent,
        s.states_received,
        if s.failsafes.is_empty() { "none".to_string() } else { s.failsafes.join("; ") }
    );
    eprintln!("logs in {}", r.out_dir.display());
}

pub fn run(args: FlyArgs) -> anyhow::Result<()> {
    args.web.check()?;
    let mut cfg = load_config(&args.config)?;
    if let Some(url) = &args.connect {
        cfg = with_connect(cfg, url)?;
    }
    // With ground stations configured the vehicle stays connected and
    // routed; without --mission the bridge waits for a start command.
    if !cfg.ground.endpoints.is_empty() {
        let once = match &args.mission {
            Some(p) => Some(load_mission(p)?),
            None => None,
        };
        return super::fly_wait::run(args, cfg, once);
    }
    let mission_path = args
        .mission
        .clone()
        .unwrap_or_else(|| PathBuf::from("config/missions/figure8.toml"));
    let mission = load_mission(&mission_path)?;
    let (cfg, mission) = apply_overrides(
        cfg,
        mission,
        args.case.as_deref(),
        args.duration,
        args.omega,
        args.xi_init.as_deref(),
    )?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/fly-{}", timestamp())));
    // One thread: the receive task wakes the tick on the same thread (no
    // cross-thread wake-up on the control path), and the bridge stays at a
    // percent of a core. Serial I/O has its own threads.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    let say = status_printer();
    let report = rt.block_on(async {
        let bridge = Bridge::connect(cfg, &out, args.overwrite).await?;
        if let Some(a) = bridge.local_addr() {
            say(&format!("link bound on {a}"));
        }
        let _web = args
            .web
            .start_for_bridge(&bridge, format!("fly {}", out.display()), None, mission.duration_s)?;
        let report = super::progress::fly_with_progress(bridge, mission, None, say.clone(), args.verbose).await;
        anyhow::Ok(report?)
    })?;
    if args.json {
        print_summary_json(&report);
    }
    print_report(&report);
    match &report.outcome {
        Outcome::Completed => Ok(()),
        Outcome::Aborted(why) => bail!("flight aborted: {why} (logs in {})", report.out_dir.display()),
    }
}
