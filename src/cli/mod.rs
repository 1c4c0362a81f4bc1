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
    // Colour only on a terminal: a file or a pipe gets plain text.
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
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
