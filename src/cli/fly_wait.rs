//! `quadapt fly` with ground stations: the vehicle stays connected, MAVLink is
//! routed between `[[gcs]]` endpoints and the autopilot, and missions start
//! by command (no `--mission`) or once (`--mission`), one run directory each.

use super::fly::{apply_overrides, print_report, status_printer, timestamp, FlyArgs};
use crate::bridge::{Bridge, FlightOptions, Outcome, SayFn};
use crate::config::companion::CompanionConfig;
use crate::ground::{GroundStation, StationSetup, TapSlot};
use crate::mission::control::FlightControl;
use crate::mission::{mission_catalogue, Mission};
use ::mavlink::dialects::common::MavSeverity;
use anyhow::{bail, Context};
use std::path::PathBuf;
use std::sync::Arc;
use tokio::sync::watch;

/// Resolves on SIGINT or SIGTERM.
async fn shutdown() -> &'static str {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match (signal(SignalKind::interrupt()), signal(SignalKind::terminate())) {
            (Ok(mut i), Ok(mut t)) => tokio::select! {
                _ = i.recv() => "SIGINT",
                _ = t.recv() => "SIGTERM",
            },
            _ => std::future::pending().await,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
        "Ctrl-C"
    }
}

pub fn run(args: FlyArgs, cfg: CompanionConfig, once: Option<Mission>) -> anyhow::Result<()> {
    let out_root = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/fly-{}", timestamp())));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    let print = status_printer();
    rt.block_on(async move {
        let tap = TapSlot::new();
        let vehicle = crate::backend::connect(&cfg, tap.tap()).await?;
        if let Some(a) = vehicle.local_addr() {
            print(&format!("link bound on {a}"));
        }
        let (progress_tx, progress_rx) = watch::channel(None);
        let dir = cfg
            .ground
            .missions_dir
            .clone()
            .or_else(|| Some(PathBuf::from("config/missions")).filter(|d| d.is_dir()));
        let missions = mission_catalogue(dir.as_deref());
        let setup = StationSetup {
            own_component: cfg.client.own_component_id,
            fallback_system: cfg.client.system_id.unwrap_or(1),
            missions,
            out_root: out_root.clone(),
        };
        let (gs, mut starts) = GroundStation::start(cfg.ground.clone(), setup, &*vehicle, progress_rx).await?;
        let gs = Arc::new(gs);
        for (e, a) in cfg.ground.endpoints.iter().zip(gs.local_addrs()) {
            print(&match a {
                Some(a) => format!("ground-station endpoint {} on {a}", e.url),
                // tcpout: no socket of ours until it connects.
                None => format!("ground-station endpoint {} (connecting)", e.url),
            });
        }
        let say: SayFn = {
            let gs = gs.clone();
            let print = print.clone();
            Arc::new(move |s: &str| {
                print(s);
                gs.say(s, MavSeverity::MAV_SEVERITY_INFO);
            })
        };
        let single = once.is_some();
        let mut once = once;
        let mut flights = 0u32;
        loop {
            let (mission, starter) = match once.take() {
                Some(m) => (m, (0u8, 0u8)),
                None if single => return Ok(()),
                None => {
                    print(&format!(
                        "waiting for a start command (MAV_CMD_USER_1, {} missions offered)",
                        gs.missions().len()
                    ));
                    tokio::select! {
                        r = starts.recv() => match r {
                            Some(r) => (gs.missions()[r.index].mission.clone(), r.from),
                            None => return Ok(()),
                        },
                        s = shutdown() => {
                            print(&format!("{s}: the bridge stops"));
                            return Ok(());
                        }
                    }
                }
            };
            let name = mission.name.clone();
            let (fcfg, mission) = match apply_overrides(
                cfg.clone(),
                mission,
                args.case.as_deref(),
                args.duration,
                args.omega,
                args.xi_init.as_deref(),
            ) {
                Ok(x) => x,
                Err(e) if !single => {
                    gs.flight_ended(false, &format!("mission {name} refused: {e}"), None);
                    continue;
                }
                Err(e) => return Err(e),
            };
            flights += 1;
            let dir = if single {
                out_root.clone()
            } else {
                out_root.join(format!("{flights:02}-{name}"))
            };
            let (handle, control) = FlightControl::new();
            gs.flight_started(&name, starter, handle);
            let bridge = Bridge::attach(fcfg, vehicle.clone(), &tap, progress_tx.clone(), &dir, args.overwrite)?;
            // The same progress line as a single `fly`, for this flight only
            // (not the last flight's final state).
            progress_tx.send_replace(None);
            let line = super::progress::FlightProgress::start(progress_tx.subscribe());
            let report = bridge
                .fly(
                    mission,
                    FlightOptions {
                        xi_true: None,
                        handle_signals: true,
                        say: Some(say.clone()),
                        control: Some(control),
                        verbose_events: args.verbose,
                    },
                )
                .await;
            line.stop();
            tap.set(None);
            match report {
                Ok(r) => {
                    print_report(&r);
                    let s = &r.summary;
                    let completed = r.outcome == Outcome::Completed;
                    // One STATUSTEXT (50 characters) for a short name; the why was said before.
                    let how = if completed { "completed" } else { "aborted" };
                    gs.flight_ended(
                        completed,
                        &format!("result {name} {how}: rms {:.3} m IAE {:.2}", s.rms, s.iae),
                        Some(s.xi_final),
                    );
                    if args.json {
                        println!("{}", crate::log::Summary { runs: vec![s.clone()] }.to_json());
                    }
                    let signalled = matches!(&r.outcome, Outcome::Aborted(w) if w.starts_with("interrupted"));
                    if single || signalled {
                        return match r.outcome {
                            Outcome::Completed => Ok(()),
                            Outcome::Aborted(why) => bail!("flight aborted: {why} (logs in {})", r.out_dir.display()),
                        };
                    }
                }
                Err(e) => {
                    gs.flight_ended(false, &format!("result {name} failed: {e}"), None);
                    if single {
                        return Err(e.into());
                    }
                    print(&format!("flight failed: {e}; waiting again"));
                }
            }
        }
    })
}
