//! Command-line interface: the only place that maps errors to exit codes.

use clap::{Parser, Subcommand};

pub mod bench;
pub mod bench_mission;
pub mod bench_perf;
pub mod bench_soak;
pub mod demo;
pub mod doctor;
pub mod estimate_error;
pub mod fly;
mod fly_wait;
pub mod identify;
pub mod mission;
pub mod mission_lines;
pub mod progress;
pub mod sim;
pub mod sitl;
pub mod sweep;
pub mod web;

/// Adaptive dynamic trajectory tracking for quadrotors.
#[derive(Debug, Parser)]
#[command(name = "quadapt", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Embedded SITL vehicle + bridge over loopback UDP, flying the figure-eight.
    Demo(demo::DemoArgs),
    /// Offline closed loop of the paper's four cases, no sockets.
    Sim(sim::SimArgs),
    /// Run the SITL vehicle in real time behind a MAVLink endpoint.
    Sitl(sitl::SitlArgs),
    /// The companion-computer bridge: fly a mission through an autopilot.
    Fly(fly::FlyArgs),
    /// Ground-station side: list, start, abort, status or watch a mission on a running bridge.
    Mission(mission::MissionArgs),
    /// Preflight checks of a vehicle and a config, each with its fix (never arms).
    Doctor(doctor::DoctorArgs),
    /// Validate a profile, config or mission file and print the resolved values.
    CheckConfig(sim::CheckConfigArgs),
    /// Render the plots of a run directory from its logs.
    Plot(sim::PlotArgs),
    /// Least-squares identification of xi from a run's log.csv.
    Identify(identify::IdentifyArgs),
    /// Serve the web view of a finished run directory (replay).
    View(web::ViewArgs),
    /// Measurements: medians of speed and resources; `faults`, `soak`, `scale`.
    Bench(bench::BenchArgs),
    /// A campaign of offline runs (grid or Monte Carlo) or of firmware flights, shardable; `sweep merge` joins the shards.
    Sweep(sweep::SweepArgs),
}

impl Cli {
    /// Parse `args` (without the program name).
    pub fn try_parse_from_args(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("quadapt").chain(args.iter().copied()))
    }
}

/// Parse the command line, run, and turn the outcome into an exit code.
pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    // Colour only on a terminal: a file or a pipe gets plain text.
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        // Through the console, so a warning never breaks the live progress line.
        .with_writer(progress::ConsoleWriter::default)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let result = match cli.command {
        Command::Demo(a) => demo::run(a),
        Command::Sim(a) => sim::run(a),
        Command::Sitl(a) => sitl::run(a),
        Command::Fly(a) => fly::run(a),
        Command::Mission(a) => mission::run(a),
        Command::Doctor(a) => doctor::run(a),
        Command::CheckConfig(a) => sim::check_config(a),
        Command::Plot(a) => sim::plot(a),
        Command::Identify(a) => identify::run(a),
        Command::View(a) => web::view(a),
        Command::Bench(a) => bench::run(a),
        Command::Sweep(a) => sweep::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            std::process::ExitCode::from(1)
        }
    }
}

/// The error and its causes joined by ": ", each said once: an error whose
/// message already ends with its source's text (`bind UDP ...: Address
/// already in use (os error 98)`) does not repeat it.
pub fn error_chain(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A number as a user might type it: random, extreme, or not a number.
    fn typed_number() -> impl Strategy<Value = String> {
        prop_oneof![
            prop::sample::select(vec![
                "nan",
                "NaN",
                "inf",
                "-inf",
                "1e20",
                "-5",
                "0",
                "-0",
                "1e308",
                "1e-320",
                "86400",
                "86400.5",
                "3600",
                "3600.01",
                "4294967296",
                "99999999999999999999",
                "fast",
                "",
            ])
            .prop_map(str::to_string),
            any::<f64>().prop_map(|x| x.to_string()),
            (-1e5f64..1e5).prop_map(|x| x.to_string()),
            any::<i64>().prop_map(|x| x.to_string()),
        ]
    }

    /// Property-test cases per command (listed in the closing note of issue 12).
    const CLI_CASES: u32 = 2000;

    fn parse(args: &[&str]) -> Option<Command> {
        // clap refuses what is not a number of the option's type; that is a refusal too.
        Cli::try_parse_from(std::iter::once("quadapt").chain(args.iter().copied()))
            .ok()
            .map(|c| c.command)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(CLI_CASES))]
        #[test]
        fn sitl_options_are_refused_or_accepted_never_a_panic(
            d in typed_number(), hz in typed_number(), inst in typed_number(), sys in typed_number()
        ) {
            // --physics-hz and --sysid are the SITL's own to refuse (sitl::spawn,
            // tested in tests/suite/sitl_interop.rs); here they must only parse or not.
            for args in [
                vec!["sitl", "--duration", &d],
                vec!["sitl", "--physics-hz", &hz],
                vec!["sitl", "--instance", &inst, "--sysid", &sys],
            ] {
                if let Some(Command::Sitl(a)) = parse(&args) {
                    if let Ok(Some(t)) = a.check() {
                        prop_assert!(t > std::time::Duration::ZERO && t.as_secs_f64() <= crate::config::limits::MAX_DURATION_S);
                    }
                }
            }
        }

        #[test]
        fn fly_and_demo_options_are_refused_or_accepted_never_a_panic(d in typed_number(), w in typed_number()) {
            let cfg = crate::config::companion::CompanionConfig::parse(
                crate::config::companion::embedded::PX4_SITL,
                std::path::Path::new("px4-sitl.toml"),
            )
            .unwrap();
            let mission = crate::mission::Mission::figure8(1.0, 60.0);
            for args in [vec!["fly", "--config", "c.toml", "--duration", &d, "--omega", &w], vec!["demo", "--duration", &d, "--omega", &w]] {
                let (duration, omega) = match parse(&args) {
                    Some(Command::Fly(a)) => (a.duration, a.omega),
                    Some(Command::Demo(a)) => (Some(a.duration), Some(a.omega)),
                    _ => continue,
                };
                if let Ok((_, m)) = fly::apply_overrides(cfg.clone(), mission.clone(), None, duration, omega, None) {
                    prop_assert!(m.duration_s > 0.0 && m.duration_s <= crate::mission::MAX_DURATION_S);
                    prop_assert!(m.omega() > 0.0 && m.omega() <= crate::config::MAX_OMEGA_RADPS);
                }
            }
        }

        #[test]
        fn sim_options_are_refused_or_accepted_never_a_panic(d in typed_number(), w in typed_number(), threads in typed_number()) {
            let profile = crate::config::Profile::parse(crate::config::embedded::PAPER_SIM, std::path::Path::new("paper-sim.toml")).unwrap();
            if let Some(Command::Sim(a)) = parse(&["sim", "--duration", &d, "--omega", &w, "--threads", &threads]) {
                if let Ok(specs) = sim::plan(&a, &profile) {
                    for s in specs {
                        prop_assert!(s.duration_s > 0.0 && s.duration_s <= crate::config::limits::MAX_DURATION_S);
                        prop_assert!(s.omega > 0.0 && s.omega <= crate::config::MAX_OMEGA_RADPS);
                    }
                }
            }
        }
    }

    #[test]
    fn a_mission_starting_outside_the_geofence_is_refused() {
        let text = crate::config::companion::embedded::PX4_SITL.replace("max = [5.0, 5.0, 4.0]", "max = [5.0, 1.0, 4.0]");
        let cfg = crate::config::companion::CompanionConfig::parse(&text, std::path::Path::new("c.toml")).unwrap();
        // The paper's figure-eight starts 1.99 m along y from the start point.
        let mission = crate::mission::Mission::figure8(1.0, 60.0);
        let e = fly::apply_overrides(cfg.clone(), mission.clone(), None, None, None, None).unwrap_err();
        assert!(e.to_string().contains("outside geofence"), "{e}");
        let ok =
            crate::config::companion::CompanionConfig::parse(crate::config::companion::embedded::PX4_SITL, std::path::Path::new("c.toml"))
                .unwrap();
        assert!(fly::apply_overrides(ok, mission, None, None, None, None).is_ok());
    }

    #[test]
    fn an_os_error_is_said_once() {
        let taken = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = taken.local_addr().unwrap();
        let source = std::net::UdpSocket::bind(addr).unwrap_err();
        let os = source.to_string();
        let e = anyhow::Error::new(crate::link::LinkError::Io {
            what: format!("bind UDP {addr}"),
            source,
        })
        .context("the bridge cannot start");
        let text = error_chain(&e);
        assert_eq!(text.matches(&os).count(), 1, "{text}");
        assert!(text.starts_with("the bridge cannot start: bind UDP"), "{text}");
        // Causes that add something are kept.
        let e = anyhow::anyhow!("inner").context("outer");
        assert_eq!(error_chain(&e), "outer: inner");
    }
}
