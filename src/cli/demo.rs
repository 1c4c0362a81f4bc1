//! `quadapt demo`: the SITL vehicle and the bridge in one process, over real
//! loopback UDP, flying the paper's figure-eight; live progress, a summary
//! table (flight vs the offline simulation of the same profile), logs and plots.

use super::fly::{apply_overrides, print_report, status_printer, timestamp};
use super::sitl::VehicleArg;
use crate::bridge::{Bridge, FlightOptions, FlightReport, Outcome};
use crate::clock::ClockKind;
use crate::config::companion::{embedded, CompanionConfig};
use crate::config::load_profile;
use crate::core::control::ControllerCase;
use crate::link::LinkUrl;
use crate::log::{read_csv, CsvLog, LogRow};
use crate::mission::Mission;
use crate::sim::{self, RunSpec};
use crate::sitl::{self, AutopilotKind, SitlOptions};
use anyhow::{bail, Context};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Length of the figure-eight (s).
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// Angular rate of the figure-eight (rad/s).
    #[arg(long, default_value_t = 1.0)]
    pub omega: f64,
    /// Controller case: kinematic | fixed | adaptive | identified | feedforward | autopilot.
    #[arg(long, default_value = "adaptive")]
    pub case: String,
    /// Autopilot the SITL impersonates.
    #[arg(long, value_enum, default_value = "px4")]
    pub vehicle: VehicleArg,
    /// Vehicle profile of the SITL (shipped profiles work from anywhere;
    /// default sitl/px4-x500.toml, sitl/ardupilot-copter.toml for ardupilot).
    #[arg(long)]
    pub profile: Option<PathBuf>,
    /// Start xi_hat from a previous flight's xi.json.
    #[arg(long)]
    pub xi_init: Option<PathBuf>,
    /// Output directory (default runs/demo-<time>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Skip the SVG plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Print summary.json to stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Fly only the chosen case, not also the feedforward and autopilot
    /// baselines beside it (each on its own SITL vehicle of the same profile).
    #[arg(long)]
    pub no_baselines: bool,
    /// Replace the previous run in `--out` (refused otherwise).
    #[arg(long)]
    pub overwrite: bool,
    /// Print every timeline event on the console, the live timing every 5 s
    /// included (always in the run's events.jsonl and the web view).
    #[arg(long, short)]
    pub verbose: bool,
    /// The clock the SITL and the bridge keep. `simulated`: as fast as the
    /// CPU allows, the same flight on every run (every vehicle; no web
    /// view, whose page runs on the wall clock).
    #[arg(long, value_enum, default_value = "real-time")]
    pub clock: ClockKind,
    #[command(flatten)]
    pub web: super::web::WebArgs,
}

/// RMS of `e` over rows with `t >= from`.
fn rms_from(rows: &[LogRow], from: f64) -> f64 {
    let e: Vec<f64> = rows.iter().filter(|r| r.t >= from && r.e.is_finite()).map(|r| r.e).collect();
    if e.is_empty() {
        return f64::NAN;
    }
    (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
}

/// Run `futures` concurrently on this task, results in order.
async fn futures_join_all<F: std::future::Future>(futures: impl IntoIterator<Item = F>) -> Vec<F::Output> {
    let mut pinned: Vec<std::pin::Pin<Box<F>>> = futures.into_iter().map(Box::pin).collect();
    let mut out: Vec<Option<F::Output>> = (0..pinned.len()).map(|_| None).collect();
    std::future::poll_fn(|cx| {
        let mut pending = false;
        for (i, f) in pinned.iter_mut().enumerate() {
            if out[i].is_none() {
                match f.as_mut().poll(cx) {
                    std::task::Poll::Ready(v) => out[i] = Some(v),
                    std::task::Poll::Pending => pending = true,
                }
            }
        }
        if pending {
            std::task::Poll::Pending
        } else {
            std::task::Poll::Ready(())
        }
    })
    .await;
    out.into_iter().flatten().collect()
}

/// One baseline flight: its own SITL vehicle of `profile` and its own
/// bridge, quietly, into `out`.
async fn fly_baseline(
    cfg: CompanionConfig,
    profile: &crate::config::Profile,
    flavour: AutopilotKind,
    mission: Mission,
    out: PathBuf,
    overwrite: bool,
) -> anyhow::Result<FlightReport> {
    let bridge = Bridge::connect(cfg, &out, overwrite).await?;
    let addr = bridge.local_addr().context("the bridge's UDP socket has no local address")?;
    let handle = sitl::spawn(SitlOptions::new(flavour, profile.clone(), addr)).await?;
    let xi_true: [f64; 8] = handle.true_xi().into();
    let report = bridge
        .fly(
            mission,
            FlightOptions {
                control: None,
                xi_true: Some(xi_true),
                handle_signals: false,
                say: None,
                ..Default::default()
            },
        )
        .await;
    handle.shutdown().await;
    Ok(report?)
}

/// The baselines' flights, in case order.
type Baselines = Vec<(ControllerCase, anyhow::Result<FlightReport>)>;

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    args.web.check()?;
    if args.clock == ClockKind::Simulated {
        // The web view follows the wall clock.
        if args.web.web.is_some() {
            bail!("--clock simulated has no web view (the page follows the wall clock); drop --web or fly in real time");
        }
    }
    let profile_path = args.profile.clone().unwrap_or_else(|| {
        PathBuf::from(match args.vehicle {
            VehicleArg::Ardupilot => "sitl/ardupilot-copter.toml",
            VehicleArg::Ardrone => "sitl/ardrone2.toml",
            VehicleArg::Px4 => "sitl/px4-x500.toml",
        })
    });
    let profile = load_profile(&profile_path)?;
    // `None`: the AR.Drone emulator, flown over AT/navdata with its
    // motion-capture pose stream sent to the bridge.
    let (flavour, text, name) = match args.vehicle {
        VehicleArg::Px4 => (Some(AutopilotKind::Px4), embedded::PX4_SITL, "px4-sitl.toml"),
        VehicleArg::Ardupilot => (Some(AutopilotKind::ArduPilot), embedded::ARDUPILOT_SITL, "ardupilot-sitl.toml"),
        VehicleArg::Ardrone => (None, embedded::ARDRONE, "ardrone.toml"),
    };
    let vehicle_name = match flavour {
        Some(f) => format!("{f} SITL"),
        None => "AR.Drone 2.0 emulator".to_string(),
    };
    // The bridge listens on a port the OS picks; the SITL is told to send there.
    let cfg = CompanionConfig::parse(text, Path::new(name))?
        .with_url(LinkUrl::LOOPBACK_ANY)
        .with_profile(&profile)
        .map_err(|e| anyhow::anyhow!("{}: {} = {}: {}", profile_path.display(), e.key, e.value, e.reason))?;
    let mission = Mission::figure8(args.omega, args.duration);
    let (cfg, mission) = apply_overrides(
        cfg,
        mission,
        Some(&args.case),
        Some(args.duration),
        Some(args.omega),
        args.xi_init.as_deref(),
    )?;
    let case = cfg.case;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/demo-{}", timestamp())));
    let demo = Demo {
        args: &args,
        profile: &profile,
        out: &out,
        say: status_printer(),
    };
    // The AR.Drone takes no baselines (no acceleration field, no position controller).
    let baselines = match flavour {
        Some(_) => baseline_configs(&args, &cfg)?,
        None => Vec::new(),
    };
    let flights = async {
        match flavour {
            None => demo.fly_ardrone(cfg, mission).await,
            Some(flavour) => demo.fly_sitl(cfg, mission, flavour, baselines).await,
        }
    };
    let (report, link_addr, baselines): (FlightReport, String, Baselines) =
        args.clock.block_on(flights).context("cannot start the tokio runtime")??;
    finish(&args, &profile, case, &vehicle_name, &out, report, link_addr, &baselines)
}

/// The baselines users already have, flown at the same time on vehicles
/// of the same profile: the comparison comes from one run.
fn baseline_configs(args: &DemoArgs, cfg: &CompanionConfig) -> anyhow::Result<Vec<(ControllerCase, CompanionConfig)>> {
    if args.no_baselines || !cfg.case.compensated() {
        return Ok(Vec::new());
    }
    [ControllerCase::Feedforward, ControllerCase::Autopilot]
        .into_iter()
        .map(|c| {
            let bcfg = cfg.clone().with_case(c).map_err(|e| anyhow::anyhow!("{}: {}", e.key, e.reason))?;
            Ok((c, bcfg))
        })
        .collect()
}

/// What every flight of one demo shares.
struct Demo<'a> {
    args: &'a DemoArgs,
    profile: &'a crate::config::Profile,
    out: &'a Path,
    say: crate::bridge::SayFn,
}

impl Demo<'_> {
    /// The AR.Drone emulator and the bridge: the flight and the link's description.
    async fn fly_ardrone(&self, cfg: CompanionConfig, mission: Mission) -> anyhow::Result<(FlightReport, String, Baselines)> {
        let (args, profile, out, say) = (self.args, self.profile, self.out, &self.say);
        // The emulator serves its pose stream on a port the OS picks;
        // the bridge dials it, and its HEARTBEAT tells the emulator
        // where to send.
        let mut opts = sitl::ardrone::ArDroneOptions::loopback(profile.clone());
        opts.mocap = Some(sitl::ardrone::MocapStream::Serve(std::net::SocketAddr::from(([127, 0, 0, 1], 0))));
        let handle = sitl::ardrone::spawn(opts).await?;
        let pose = handle
            .mocap_local_addr()
            .context("the emulator's pose socket has no local address")?;
        let conn = crate::config::companion::ArDroneConnection {
            host: handle.at_local_addr().ip(),
            at_port: handle.at_local_addr().port(),
            navdata_port: handle.navdata_local_addr().port(),
            navdata_demo: true,
            dead_reckoning: false,
        };
        let cfg = cfg
            .with_url(LinkUrl::UdpOut(pose))
            .with_ardrone(conn.clone())
            .map_err(|e| anyhow::anyhow!("{} = {}: {}", e.key, e.value, e.reason))?;
        let bridge = Bridge::connect(cfg, out, args.overwrite).await?;
        say(&format!(
            "AR.Drone emulator ({}) AT {} navdata {}, ATT_POS_MOCAP served on {pose} -> bridge on udpout:{pose}",
            profile.name,
            handle.at_local_addr(),
            handle.navdata_local_addr()
        ));
        let _web = args
            .web
            .start_for_bridge(&bridge, format!("demo {}", out.display()), None, mission.duration_s)?;
        let report = super::progress::fly_with_progress(bridge, mission, None, say.clone(), args.verbose).await;
        handle.shutdown().await;
        Ok((report?, format!("ardrone:{} + udpout:{pose}", handle_addr_text(&conn)), Vec::new()))
    }

    /// The MAVLink SITL and the bridge, with the baselines beside them on
    /// vehicles of their own.
    async fn fly_sitl(
        &self,
        cfg: CompanionConfig,
        mission: Mission,
        flavour: AutopilotKind,
        baseline_cfgs: Vec<(ControllerCase, CompanionConfig)>,
    ) -> anyhow::Result<(FlightReport, String, Baselines)> {
        let (args, profile, out, say) = (self.args, self.profile, self.out, &self.say);
        let bridge = Bridge::connect(cfg, out, args.overwrite).await?;
        let addr = bridge.local_addr().context("the bridge's UDP socket has no local address")?;
        let handle = sitl::spawn(SitlOptions::new(flavour, profile.clone(), addr)).await?;
        say(&format!(
            "SITL {flavour} ({}) on {} -> bridge on udpin:{addr}",
            profile.name,
            handle.api_local_addr()
        ));
        let xi_true: [f64; 8] = handle.true_xi().into();
        let _web = args
            .web
            .start_for_bridge(&bridge, format!("demo {}", out.display()), Some(xi_true), mission.duration_s)?;
        let baseline_flights = futures_join_all(baseline_cfgs.into_iter().map(|(c, bcfg)| {
            let mission = mission.clone();
            let dir = out.join(c.name());
            async move { (c, fly_baseline(bcfg, profile, flavour, mission, dir, args.overwrite).await) }
        }));
        let main_flight = super::progress::fly_with_progress(bridge, mission.clone(), Some(xi_true), say.clone(), args.verbose);
        let (report, baselines) = tokio::join!(main_flight, baseline_flights);
        handle.shutdown().await;
        Ok((report?, format!("udpin:{addr}"), baselines))
    }
}

fn handle_addr_text(c: &crate::config::companion::ArDroneConnection) -> String {
    format!("{}?at={}&navdata={}", c.host, c.at_port, c.navdata_port)
}

/// The offline simulation of the same profile, the table, the plots.
#[allow(clippy::too_many_arguments)]
fn finish(
    args: &DemoArgs,
    profile: &crate::config::Profile,
    case: ControllerCase,
    vehicle_name: &str,
    out: &Path,
    report: FlightReport,
    link_addr: String,
    baselines: &[(ControllerCase, anyhow::Result<FlightReport>)],
) -> anyhow::Result<()> {
    // The same profile, case, omega and duration in the offline simulation.
    let spec = RunSpec {
        case,
        omega: args.omega,
        duration_s: args.duration,
    };
    let offline = sim::run(profile, spec, true);
    write_offline(out, &offline, spec)?;
    write_summary(out, &report, &offline, spec, baselines)?;
    let flight_rows = read_csv(&out.join("log.csv")).context("read the flight's log.csv")?;
    if args.json {
        super::fly::print_summary_json(&report);
    } else {
        let table = Comparison {
            args,
            profile,
            case,
            flight: &report.summary,
            offline: &offline,
            flight_rows: &flight_rows,
            half: args.duration / 2.0,
        };
        table.print(vehicle_name, &link_addr);
        table.print_baselines(out, baselines);
    }
    if !args.no_plots {
        let files = crate::plot::render_run(out).context("render the plots")?;
        eprintln!(
            "plots: {}",
            files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    print_report(&report);
    match &report.outcome {
        Outcome::Completed => Ok(()),
        Outcome::Aborted(why) => bail!("demo flight aborted: {why}"),
    }
}

/// The offline run's log.csv in `out/sim-<spec>/`.
fn write_offline(out: &Path, offline: &sim::RunOutcome, spec: RunSpec) -> anyhow::Result<()> {
    let sim_dir = out.join(format!("sim-{}", spec.name()));
    std::fs::create_dir_all(&sim_dir).with_context(|| format!("create {}", sim_dir.display()))?;
    let p = sim_dir.join("log.csv");
    let mut csv = CsvLog::create(&p).with_context(|| format!("create {}", p.display()))?;
    for r in &offline.rows {
        csv.write(r).with_context(|| format!("write {}", p.display()))?;
    }
    csv.flush().with_context(|| format!("write {}", p.display()))?;
    Ok(())
}

/// Every run in summary.json (flight, offline sim, baselines), so the plots overlay them.
fn write_summary(
    out: &Path,
    report: &FlightReport,
    offline: &sim::RunOutcome,
    spec: RunSpec,
    baselines: &[(ControllerCase, anyhow::Result<FlightReport>)],
) -> anyhow::Result<()> {
    let mut sim_summary = offline.summary.clone();
    sim_summary.name = format!("sim-{}", spec.name());
    // The plots label series by case: keep the two apart.
    sim_summary.case = format!("sim-{}", spec.case);
    let summary_path = out.join("summary.json");
    let mut runs = vec![report.summary.clone(), sim_summary];
    runs.extend(baselines.iter().filter_map(|(_, r)| r.as_ref().ok()).map(|r| r.summary.clone()));
    crate::log::Summary { runs }
        .write(&summary_path)
        .with_context(|| format!("write {}", summary_path.display()))
}

/// The flight beside the offline simulation of the same profile.
struct Comparison<'a> {
    args: &'a DemoArgs,
    profile: &'a crate::config::Profile,
    case: ControllerCase,
    flight: &'a crate::log::RunSummary,
    offline: &'a sim::RunOutcome,
    flight_rows: &'a [LogRow],
    /// The second half starts here (s).
    half: f64,
}

impl Comparison<'_> {
    /// The table: errors, latency, counts, parameters, failsafes.
    fn print(&self, vehicle_name: &str, link_addr: &str) {
        let (args, s, o, half) = (self.args, self.flight, &self.offline.summary, self.half);
        println!();
        println!(
            "quadapt demo: {vehicle_name} ({}) + bridge over {link_addr}, case {}, omega {} rad/s, {:.0} s at {:.0} Hz{}",
            self.profile.name,
            self.case,
            args.omega,
            args.duration,
            s.rate_hz,
            if args.clock == ClockKind::Simulated {
                ", simulated clock"
            } else {
                ""
            }
        );
        println!("{:<28} {:>12} {:>14}", "", "flight", "offline sim");
        println!("{:<28} {:>12.3} {:>14.3}", "IAE (m s)", s.iae, o.iae);
        println!("{:<28} {:>12.4} {:>14.4}", "rms |e| (m)", s.rms, o.rms);
        println!(
            "{:<28} {:>12.4} {:>14.4}",
            format!("rms |e|, t >= {half:.0} s (m)"),
            rms_from(self.flight_rows, half),
            rms_from(&self.offline.rows, half)
        );
        println!("{:<28} {:>12.4} {:>14.4}", "rms_last60 (m)", s.rms_last60, o.rms_last60);
        println!("{:<28} {:>12.4} {:>14.4}", "max |e| (m)", s.max, o.max);
        let latency = if args.clock == ClockKind::Simulated {
            // Simulated time stands still while the bridge computes.
            "n/a (simulated)".to_string()
        } else {
            format!(
                "{:.0}/{:.0}/{:.0} us",
                s.loop_latency_us.p50, s.loop_latency_us.p99, s.loop_latency_us.max
            )
        };
        println!("{:<28} {:>12}", "loop latency p50/p99/max", latency);
        println!("{:<28} {:>12}", "setpoints sent", s.setpoints_sent);
        println!("{:<28} {:>12}", "states received", s.states_received);
        self.print_xi();
        println!(
            "failsafes: {}",
            if s.failsafes.is_empty() {
                "none".to_string()
            } else {
                s.failsafes.join("; ")
            }
        );
        if !self.profile.start_on_reference {
            println!("(the offline sim starts on the ground at the origin, the flight at the start pose: compare the second half)");
        }
    }

    /// The parameter estimates of the flight and the sim, beside the truth.
    fn print_xi(&self) {
        let (s, o) = (self.flight, &self.offline.summary);
        println!("{:<6} {:>12} {:>12} {:>14}", "", "xi_hat", "xi_true", "sim xi_hat");
        // The emulator does not report its plant; the sim of the same profile does.
        let xt = s.xi_true.or(o.xi_true).unwrap_or([f64::NAN; 8]);
        for (j, ((hat, truth), sim)) in s.xi_final.iter().zip(xt.iter()).zip(o.xi_final.iter()).enumerate() {
            println!("{:<6} {:>12.4} {:>12.4} {:>14.4}", format!("xi{}", j + 1), hat, truth, sim);
        }
    }

    /// The baselines flown beside the flight, from their logs under `out`.
    fn print_baselines(&self, out: &Path, baselines: &[(ControllerCase, anyhow::Result<FlightReport>)]) {
        if baselines.is_empty() {
            return;
        }
        let half = self.half;
        println!();
        println!("flown at the same time, each on its own SITL vehicle of this profile:");
        println!("{:<16} {:>10} {:>18}", "case", "rms (m)", format!("rms t >= {half:.0} s (m)"));
        println!(
            "{:<16} {:>10.4} {:>18.4}",
            self.case.name(),
            self.flight.rms,
            rms_from(self.flight_rows, half)
        );
        for (c, r) in baselines {
            match r {
                Ok(r) => {
                    let rows = read_csv(&out.join(c.name()).join("log.csv")).unwrap_or_default();
                    println!("{:<16} {:>10.4} {:>18.4}", c.name(), r.summary.rms, rms_from(&rows, half));
                }
                Err(e) => println!("{:<16} failed: {e:#}", c.name()),
            }
        }
    }
}
