//! `quadapt bench mission NAME`: a shipped mission (or a mission file)
//! flown by the real bridge against the in-process SITL, on the simulated
//! clock unless `--real-time`, and the error before and after adaptation
//! is switched on.

use super::bench::out_dir;
use crate::bench::flight::ClockKind;
use crate::bench::mission::{find_mission, fly_mission};
use anyhow::bail;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct MissionArgs {
    /// A shipped mission's name (`paper-flight-experiment`) or a mission file.
    pub mission: String,
    /// Fly on the machine's clock instead of the simulated one.
    #[arg(long)]
    pub real_time: bool,
    /// Length of the `last` window: the end of the adapting stretch (s).
    #[arg(long, default_value_t = 30.0)]
    pub tail: f64,
    #[arg(long)]
    pub json: bool,
    /// Where the flight's logs go (default: a temporary directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn mission(a: MissionArgs) -> anyhow::Result<()> {
    if !(a.tail.is_finite() && a.tail > 0.0) {
        bail!("--tail {} must be a positive number of seconds", a.tail);
    }
    let mission = find_mission(&a.mission)?;
    let (root, _keep) = out_dir(&a.out)?;
    let clock = if a.real_time { ClockKind::RealTime } else { ClockKind::Simulated };
    let r = fly_mission(mission, clock, a.tail, &root.join("flight"))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!(
        "mission {} ({} clock): {}, rms {:.4} m, {} rows, {:.1} s wall",
        r.mission,
        clock.name(),
        r.flight.ended,
        r.flight.rms,
        r.flight.rows,
        r.flight.wall_s
    );
    match r.adaptation_on_s {
        Some(t) => println!("adaptation switched on at {t:.2} s"),
        None => println!("adaptation is not switched during this mission"),
    }
    println!("  window       from      to   samples   mean e (m)   var e (m^2)   rms (m)");
    for w in &r.windows {
        println!(
            "  {:<8} {:>7.2} {:>7.2} {:>9} {:>12.5} {:>13.6} {:>9.5}",
            w.name, w.from_s, w.to_s, w.samples, w.mean_m, w.variance_m2, w.rms_m
        );
    }
    Ok(())
}
