//! Command-line interface: the only place that maps errors to exit codes.

use clap::{Parser, Subcommand};

pub mod demo;
pub mod fly;
pub mod sim;
pub mod sitl;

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
    /// Validate a profile, config or mission file and print the resolved values.
    CheckConfig(sim::CheckConfigArgs),
    /// Render the plots of a run directory from its logs.
    Plot(sim::PlotArgs),
}

/// Parse the command line, run, and turn the outcome into an exit code.
pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Command::Demo(a) => demo::run(a),
        Command::Sim(a) => sim::run(a),
        Command::Sitl(a) => sitl::run(a),
        Command::Fly(a) => fly::run(a),
        Command::CheckConfig(a) => sim::check_config(a),
        Command::Plot(a) => sim::plot(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(1)
        }
    }
}
