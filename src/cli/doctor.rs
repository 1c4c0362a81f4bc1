//! `quadapt doctor`: preflight checks of a vehicle and a config, each with its fix.

use crate::cli::fly::{load_config, load_mission};
use crate::doctor::{self, ProbeOptions};
use anyhow::{bail, Context};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct DoctorArgs {
    /// Bridge configuration (TOML), as `quadapt fly` takes it (default config/px4-sitl.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Connection URL, overriding the config's `connection.url`.
    #[arg(long)]
    pub connect: Option<String>,
    /// Mission to check against the geofence, the command scale and the
    /// autopilot's limits (default the paper's figure-eight).
    #[arg(long)]
    pub mission: Option<PathBuf>,
    /// Angular rate of a figure-eight or circle mission (rad/s), as for `fly`.
    #[arg(long)]
    pub omega: Option<f64>,
    /// Print the checks as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// How long to wait for the autopilot's first HEARTBEAT (s).
    #[arg(long, default_value_t = 5.0)]
    pub wait: f64,
    /// How long to measure stream rates and the round trip (s).
    #[arg(long, default_value_t = 2.0)]
    pub window: f64,
    /// PX4: MAVLink instance of the companion's link (MAV_<N>_MODE; TELEM2 is usually 1).
    #[arg(long, default_value_t = 1)]
    pub mav_instance: u8,
    /// ArduPilot without GPS: send SET_GPS_GLOBAL_ORIGIN `LAT,LON,ALT_M` (degrees, metres) first.
    #[arg(long)]
    pub set_origin: Option<String>,
}

fn parse_origin(s: &str) -> anyhow::Result<[f64; 3]> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--set-origin {s:?}: give LAT,LON,ALT_M as numbers"))?;
    match v[..] {
        [lat, lon, alt] if (-90.0..=90.0).contains(&lat) && (-180.0..=180.0).contains(&lon) && (-500.0..=9000.0).contains(&alt) => {
            Ok([lat, lon, alt])
        }
        _ => bail!("--set-origin {s:?}: LAT in [-90, 90], LON in [-180, 180], ALT_M in [-500, 9000]"),
    }
}

pub fn run(args: DoctorArgs) -> anyhow::Result<()> {
    let config = args.config.clone().unwrap_or_else(|| PathBuf::from("config/px4-sitl.toml"));
    let mut cfg = load_config(&config)?;
    if let Some(url) = &args.connect {
        cfg = crate::cli::fly::with_connect(cfg, url)?;
    }
    for (name, v, max) in [("--wait", args.wait, 600.0), ("--window", args.window, 60.0)] {
        if !(v.is_finite() && v >= 0.2 && v <= max) {
            bail!("{name} {v}: must be in [0.2, {max}] s");
        }
    }
    let mission_path = args
        .mission
        .clone()
        .unwrap_or_else(|| PathBuf::from("config/missions/figure8.toml"));
    let mut mission = load_mission(&mission_path)?;
    if let Some(w) = args.omega {
        if !(w.is_finite() && w > 0.0 && w <= crate::config::MAX_OMEGA_RADPS) {
            bail!("--omega {w}: must be in (0, {}] rad/s", crate::config::MAX_OMEGA_RADPS);
        }
        mission = mission
            .with_omega(w)
            .map_err(|e| anyhow::anyhow!("--omega: {} = {}: {}", e.key, e.value, e.reason))?;
    }
    let opts = ProbeOptions {
        heartbeat_timeout: Duration::from_secs_f64(args.wait),
        window: Duration::from_secs_f64(args.window),
        mav_instance: args.mav_instance,
        set_origin: args.set_origin.as_deref().map(parse_origin).transpose()?,
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    let report = match cfg.ardrone.clone() {
        Some(conn) => {
            eprintln!("doctor: AR.Drone at {}, poses on {} (never takes off)", conn.host, cfg.client.url);
            let obs = rt.block_on(doctor::ardrone::probe(&cfg, &conn, opts.window))?;
            let mut report = doctor::ardrone::evaluate(&obs, &cfg, &conn);
            report.checks.extend(doctor::checks::mission_checks(
                &doctor::Observation::default(),
                &cfg,
                &mission,
                false,
            ));
            report
        }
        None => {
            eprintln!("doctor: connecting to {} (never arms, never changes modes)", cfg.client.url);
            let obs = rt.block_on(doctor::probe(&cfg, &opts))?;
            doctor::evaluate(&obs, &cfg, Some(&mission))
        }
    };
    if args.json {
        println!("{}", report.to_json());
        eprint!("{}", report.to_text());
    } else {
        print!("{}", report.to_text());
    }
    if report.failed() > 0 {
        bail!("doctor: {} check(s) FAILED; fix them before flying", report.failed());
    }
    Ok(())
}
