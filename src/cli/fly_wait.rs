//! `quadapt fly` with ground stations: the vehicle stays connected, MAVLink is
//! routed between `[[gcs]]` endpoints and the autopilot, and missions start
//! by command (no `--mission`) or once (`--mission`), one run directory each.

use super::fly::{apply_overrides, print_report, status_printer, timestamp, FlyArgs};
use crate::backend::Vehicle;
use crate::bridge::{Bridge, FlightOptions, FlightReport, Outcome, SayFn};
use crate::config::companion::CompanionConfig;
use crate::ground::{GroundStation, StartRequest, StationSetup, TapSlot};
use crate::mission::control::FlightControl;
use crate::mission::{mission_catalogue, Mission, Progress};
use ::mavlink::dialects::common::MavSeverity;
use anyhow::Context;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tokio::sync::{mpsc, watch};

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
        let (gs, mut starts) = start_station(&cfg, &*vehicle, progress_rx, &out_root, &print).await?;
        let session = Session {
            say: station_say(&gs, &print),
            args: &args,
            cfg: &cfg,
            single: once.is_some(),
            out_root,
            vehicle,
            tap,
            progress_tx,
            gs,
            print,
        };
        let mut once = once;
        let mut flights = 0u32;
        loop {
            let (mission, starter) = match once.take() {
                Some(m) => (m, (0u8, 0u8)),
                None if session.single => return Ok(()),
                None => match session.wait_for_start(&mut starts).await {
                    Some(next) => next,
                    None => return Ok(()),
                },
            };
            if let Some(done) = session.fly(mission, starter, &mut flights).await {
                return done;
            }
        }
    })
}

/// The ground station on `cfg`'s endpoints, offering the mission catalogue;
/// each endpoint's address printed.
async fn start_station(
    cfg: &CompanionConfig,
    vehicle: &dyn Vehicle,
    progress_rx: watch::Receiver<Option<Progress>>,
    out_root: &Path,
    print: &SayFn,
) -> anyhow::Result<(Arc<GroundStation>, mpsc::UnboundedReceiver<StartRequest>)> {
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
        out_root: out_root.to_path_buf(),
    };
    let (gs, starts) = GroundStation::start(cfg.ground.clone(), setup, vehicle, progress_rx).await?;
    for (e, a) in cfg.ground.endpoints.iter().zip(gs.local_addrs()) {
        print(&match a {
            Some(a) => format!("ground-station endpoint {} on {a}", e.url),
            // tcpout: no socket of ours until it connects.
            None => format!("ground-station endpoint {} (connecting)", e.url),
        });
    }
    Ok((Arc::new(gs), starts))
}

/// Status lines on the console and, as STATUSTEXT, to the ground stations.
fn station_say(gs: &Arc<GroundStation>, print: &SayFn) -> SayFn {
    let gs = gs.clone();
    let print = print.clone();
    Arc::new(move |s: &str| {
        print(s);
        gs.say(s, MavSeverity::MAV_SEVERITY_INFO);
    })
}

/// The vehicle, the ground station and what every flight of this `fly` shares.
struct Session<'a> {
    args: &'a FlyArgs,
    cfg: &'a CompanionConfig,
    /// `--mission`: one flight, then the command ends.
    single: bool,
    out_root: PathBuf,
    vehicle: Arc<dyn Vehicle>,
    tap: TapSlot,
    progress_tx: watch::Sender<Option<Progress>>,
    gs: Arc<GroundStation>,
    say: SayFn,
    print: SayFn,
}

impl Session<'_> {
    /// The next start command's mission and who sent it; `None` when the
    /// ground station is gone or a signal stops the bridge.
    async fn wait_for_start(&self, starts: &mut mpsc::UnboundedReceiver<StartRequest>) -> Option<(Mission, (u8, u8))> {
        (self.print)(&format!(
            "waiting for a start command (MAV_CMD_USER_1, {} missions offered)",
            self.gs.missions().len()
        ));
        tokio::select! {
            r = starts.recv() => r.map(|r| (self.gs.missions()[r.index].mission.clone(), r.from)),
            s = shutdown() => {
                (self.print)(&format!("{s}: the bridge stops"));
                None
            }
        }
    }

    /// Fly `mission` (started by `starter`) into a run directory of its
    /// own. `Some`: the command ends with this result; `None`: wait for the
    /// next start.
    async fn fly(&self, mission: Mission, starter: (u8, u8), flights: &mut u32) -> Option<anyhow::Result<()>> {
        let args = self.args;
        let name = mission.name.clone();
        let (fcfg, mission) = match apply_overrides(
            self.cfg.clone(),
            mission,
            args.case.as_deref(),
            args.duration,
            args.omega,
            args.xi_init.as_deref(),
        ) {
            Ok(x) => x,
            Err(e) if !self.single => {
                self.gs.flight_ended(false, &format!("mission {name} refused: {e}"), None);
                return None;
            }
            Err(e) => return Some(Err(e)),
        };
        *flights += 1;
        let dir = if self.single {
            self.out_root.clone()
        } else {
            self.out_root.join(format!("{flights:02}-{name}"))
        };
        let (handle, control) = FlightControl::new();
        self.gs.flight_started(&name, starter, handle);
        let bridge = match Bridge::attach(
            fcfg,
            self.vehicle.clone(),
            &self.tap,
            self.progress_tx.clone(),
            &dir,
            args.overwrite,
        ) {
            Ok(b) => b,
            Err(e) => return Some(Err(e.into())),
        };
        // The same progress line as a single `fly`, for this flight only
        // (not the last flight's final state).
        self.progress_tx.send_replace(None);
        let line = super::progress::FlightProgress::start(self.progress_tx.subscribe());
        let report = bridge
            .fly(
                mission,
                FlightOptions {
                    xi_true: None,
                    handle_signals: true,
                    say: Some(self.say.clone()),
                    control: Some(control),
                    verbose_events: args.verbose,
                },
            )
            .await;
        line.stop();
        self.tap.set(None);
        match report {
            Ok(r) => self.flown(&name, r),
            Err(e) => {
                self.gs.flight_ended(false, &format!("result {name} failed: {e}"), None);
                if self.single {
                    return Some(Err(e.into()));
                }
                (self.print)(&format!("flight failed: {e}; waiting again"));
                None
            }
        }
    }

    /// A flight that ran: its report, the ground stations told. `Some`
    /// ends the command (a single flight, or a signal).
    fn flown(&self, name: &str, r: FlightReport) -> Option<anyhow::Result<()>> {
        print_report(&r);
        let s = &r.summary;
        let completed = r.outcome == Outcome::Completed;
        // One STATUSTEXT (50 characters) for a short name; the why was said before.
        let how = if completed { "completed" } else { "aborted" };
        self.gs.flight_ended(
            completed,
            &format!("result {name} {how}: rms {:.3} m IAE {:.2}", s.rms, s.iae),
            Some(s.xi_final),
        );
        if self.args.json {
            println!("{}", crate::log::Summary { runs: vec![s.clone()] }.to_json());
        }
        let signalled = matches!(&r.outcome, Outcome::Aborted(w) if w.starts_with("interrupted"));
        if !(self.single || signalled) {
            return None;
        }
        Some(match r.outcome {
            Outcome::Completed => Ok(()),
            Outcome::Aborted(why) => Err(anyhow::anyhow!("flight aborted: {why} (logs in {})", r.out_dir.display())),
        })
    }
}
