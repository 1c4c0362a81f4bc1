//! `quadapt sitl`: the SITL vehicle in real time behind MAVLink endpoints,
//! or the AR.Drone 2.0 emulator behind AT / navdata (`--vehicle ardrone`).

use crate::config::load_profile;
use crate::sitl::ardrone::{self, ArDroneOptions, MocapStream};
use crate::sitl::{self, parse_udp_url, px4_ports, AutopilotKind, FaultConfig, SitlOptions, SitlUdpAddr};
use anyhow::{bail, Context};
use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum VehicleArg {
    Px4,
    Ardupilot,
    /// Parrot AR.Drone 2.0: AT commands on UDP 5556, navdata on 5554.
    Ardrone,
}

#[derive(Debug, clap::Args)]
pub struct SitlArgs {
    /// Which autopilot to impersonate.
    #[arg(long, value_enum, default_value = "px4")]
    pub vehicle: VehicleArg,
    /// Vehicle profile (TOML); shipped profiles work from anywhere
    /// (default sitl/px4-x500.toml, sitl/ardupilot-copter.toml for
    /// ardupilot, sitl/ardrone2.toml for ardrone).
    #[arg(long)]
    pub profile: Option<PathBuf>,
    /// Fault profile (TOML), e.g. sitl/faults/lossy.toml.
    #[arg(long)]
    pub faults: Option<PathBuf>,
    /// Offboard-API endpoint: `udpout:HOST:PORT` sends there (default
    /// 127.0.0.1:14540+N), `udpin:HOST:PORT` binds there and waits.
    #[arg(long, visible_alias = "listen")]
    pub api: Option<String>,
    /// Local address of the API endpoint for `udpout` (default 0.0.0.0:14580+N).
    #[arg(long)]
    pub api_bind: Option<SocketAddr>,
    /// Ground-station endpoint (default udpout:127.0.0.1:14550), or `none`.
    #[arg(long)]
    pub gcs: Option<String>,
    /// Local address of the ground-station endpoint (default 0.0.0.0:18570+N).
    #[arg(long)]
    pub gcs_bind: Option<SocketAddr>,
    /// Instance number: offsets the ports as PX4 SITL does; system id N+1.
    #[arg(long, default_value_t = 0)]
    pub instance: u16,
    /// MAVLink system id (default instance + 1).
    #[arg(long)]
    pub sysid: Option<u8>,
    /// Physics rate (Hz).
    #[arg(long, default_value_t = 250.0)]
    pub physics_hz: f64,
    /// Stop after this many seconds (default: run until interrupted).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Print the final counters as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// ardrone: local address of the AT command socket (port 0 = any free one).
    #[arg(long, default_value = "127.0.0.1:5556")]
    pub at_bind: SocketAddr,
    /// ardrone: local address of the navdata socket (port 0 = any free one).
    #[arg(long, default_value = "127.0.0.1:5554")]
    pub navdata_bind: SocketAddr,
    /// ardrone: the true pose as MAVLink ATT_POS_MOCAP at 30 Hz, as a
    /// motion-capture bridge sends it: `udpout:HOST:PORT` sends there;
    /// `udpin:HOST:PORT` binds there (port 0: the OS picks, printed as
    /// `mocap=` on the first stdout line) and sends to whoever last sent a
    /// datagram to it (the bridge's HEARTBEAT on a `udpout:` pose_url).
    #[arg(long)]
    pub mocap: Option<String>,
    #[command(flatten)]
    pub web: super::web::WebArgs,
}

/// (bind, target) of an endpoint from its URL and an explicit bind address.
fn endpoint(url: &str, bind: Option<SocketAddr>, default_bind: SocketAddr) -> anyhow::Result<(SocketAddr, SocketAddr)> {
    match parse_udp_url(url)? {
        SitlUdpAddr::Out(target) => Ok((bind.unwrap_or(default_bind), target)),
        SitlUdpAddr::In(local) => {
            if bind.is_some() {
                bail!("{url}: a listening URL (udpin:, udp:) already names the local address; drop the --*-bind option");
            }
            Ok((local, SocketAddr::from(([0, 0, 0, 0], 0))))
        }
    }
}

impl SitlArgs {
    /// Check the numbers the SITL itself does not (it refuses a bad
    /// `--physics-hz` and `--sysid`): `--duration` as a `Duration` (None =
    /// until interrupted) and `--instance`.
    pub fn check(&self) -> anyhow::Result<Option<std::time::Duration>> {
        if self.instance > 100 {
            bail!("--instance {}: at most 100", self.instance);
        }
        match self.duration {
            None => Ok(None),
            Some(d) if d > 0.0 => crate::config::duration_in("--duration", d, 0.001, crate::config::limits::MAX_DURATION_S)
                .map(Some)
                .map_err(|e| anyhow::anyhow!("{} {}: {}", e.key, e.value, e.reason)),
            Some(d) => bail!("--duration {d}: must be in [0.001, 86400] s (leave it out to run until interrupted)"),
        }
    }
}

pub fn run(args: SitlArgs) -> anyhow::Result<()> {
    if args.vehicle == VehicleArg::Ardrone {
        return run_ardrone(args);
    }
    args.web.check()?;
    if args.mocap.is_some() {
        bail!("--mocap: only with --vehicle ardrone (the MAVLink vehicles report their own position)");
    }
    let run_for = args.check()?;
    let (api_port, api_target_port, gcs_port, gcs_target_port) = px4_ports(args.instance);
    let any = |port: u16| SocketAddr::from(([0, 0, 0, 0], port));
    let api_url = args.api.clone().unwrap_or_else(|| format!("udpout:127.0.0.1:{api_target_port}"));
    let (api_bind, api_target) = endpoint(&api_url, args.api_bind, any(api_port)).with_context(|| "--api")?;
    let gcs_url = args.gcs.clone().unwrap_or_else(|| format!("udpout:127.0.0.1:{gcs_target_port}"));
    let gcs = if gcs_url == "none" {
        None
    } else {
        Some(endpoint(&gcs_url, args.gcs_bind, any(gcs_port)).with_context(|| "--gcs")?)
    };
    let default_profile = match args.vehicle {
        VehicleArg::Ardupilot => "sitl/ardupilot-copter.toml",
        _ => "sitl/px4-x500.toml",
    };
    let profile = load_profile(args.profile.as_deref().unwrap_or(Path::new(default_profile)))?;
    let faults = match &args.faults {
        Some(p) => FaultConfig::load(p)?,
        None => FaultConfig::default(),
    };
    let flavour = match args.vehicle {
        VehicleArg::Px4 => AutopilotKind::Px4,
        VehicleArg::Ardupilot => AutopilotKind::ArduPilot,
        VehicleArg::Ardrone => unreachable!("handled by run_ardrone"),
    };
    let sysid = match args.sysid {
        Some(s) => s,
        None => u8::try_from(args.instance + 1).context("--instance too large for a system id")?,
    };
    let mut opts = SitlOptions::new(flavour, profile, api_target);
    opts.api_bind = api_bind;
    opts.faults = faults;
    opts.gcs_bind = gcs.map(|g| g.0);
    opts.gcs_target = gcs.map(|g| g.1);
    opts.physics_hz = args.physics_hz;
    opts.system_id = sysid;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    rt.block_on(async move {
        let handle = sitl::spawn(opts).await?;
        // First stdout line: where to reach the vehicle (tests read it).
        let mut out = std::io::stdout().lock();
        match handle.gcs_local_addr() {
            Some(g) => writeln!(out, "sitl api={} gcs={}", handle.api_local_addr(), g)?,
            None => writeln!(out, "sitl api={}", handle.api_local_addr())?,
        }
        out.flush()?;
        drop(out);
        eprintln!(
            "quadapt sitl: {:?} sysid {sysid}, api {} -> {api_url}",
            flavour,
            handle.api_local_addr()
        );
        // The vehicle's truth on the web view: what the bridge cannot see.
        let feed = args.web.web.map(|_| crate::web::LiveFeed::new());
        let _web = match &feed {
            Some(f) => args.web.start(
                crate::web::WebInfo {
                    mode: "live",
                    title: format!("{flavour} SITL sysid {sysid}, api {}", handle.api_local_addr()),
                    source: "sitl truth".into(),
                    xi_true: Some(handle.true_xi().into()),
                    xi_identified: None,
                    duration_s: None,
                },
                crate::web::WebSource::Live(f.clone()),
            )?,
            None => None,
        };
        let truth = super::web::publish_truth(&handle, feed);
        match run_for {
            Some(d) => {
                tokio::select! {
                    _ = tokio::time::sleep(d) => {}
                    r = tokio::signal::ctrl_c() => r.context("waiting for Ctrl-C")?,
                    _ = truth => {}
                }
            }
            None => tokio::select! {
                r = tokio::signal::ctrl_c() => r.context("waiting for Ctrl-C")?,
                _ = truth => {}
            },
        }
        let stats = handle.stats();
        handle.shutdown().await;
        if args.json {
            println!("{}", serde_json::to_string(&stats)?);
        }
        eprintln!(
            "quadapt sitl: {:.1} s simulated, {} datagrams in, {} out, {} inputs rejected",
            stats.sim_time_s,
            stats.datagrams_in,
            stats.datagrams_out,
            stats.rejected_input()
        );
        anyhow::Ok(())
    })
}

/// `--vehicle ardrone`: the AR.Drone emulator until `--duration` or Ctrl-C.
fn run_ardrone(args: SitlArgs) -> anyhow::Result<()> {
    let mavlink_only = [
        ("--faults", args.faults.is_some()),
        ("--api", args.api.is_some()),
        ("--api-bind", args.api_bind.is_some()),
        ("--gcs", args.gcs.is_some()),
        ("--gcs-bind", args.gcs_bind.is_some()),
        ("--sysid", args.sysid.is_some()),
        ("--instance", args.instance != 0),
    ];
    if args.web.web.is_some() {
        bail!("--web: the AR.Drone emulator does not publish its truth to the view yet; `quadapt demo --vehicle ardrone --web ADDR` shows its flight");
    }
    if let Some((flag, _)) = mavlink_only.iter().find(|(_, set)| *set) {
        bail!("{flag}: a MAVLink vehicle option; the AR.Drone emulator takes --at-bind, --navdata-bind and --mocap");
    }
    let profile = load_profile(args.profile.as_deref().unwrap_or(Path::new("sitl/ardrone2.toml")))?;
    let mocap = match &args.mocap {
        None => None,
        Some(url) => match parse_udp_url(url).with_context(|| "--mocap")? {
            SitlUdpAddr::Out(target) => Some(MocapStream::To(target)),
            SitlUdpAddr::In(at) => Some(MocapStream::Serve(at)),
        },
    };
    let mut opts = ArDroneOptions::loopback(profile);
    opts.at_bind = args.at_bind;
    opts.navdata_bind = args.navdata_bind;
    opts.mocap = mocap;
    opts.physics_hz = args.physics_hz;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    rt.block_on(async move {
        let handle = ardrone::spawn(opts).await?;
        // First stdout line: where to reach the drone (tests read it).
        let mut out = std::io::stdout().lock();
        write!(out, "sitl at={} navdata={}", handle.at_local_addr(), handle.navdata_local_addr())?;
        if let Some(m) = handle.mocap_local_addr() {
            write!(out, " mocap={m}")?;
        }
        writeln!(out)?;
        out.flush()?;
        drop(out);
        eprintln!(
            "quadapt sitl: AR.Drone 2.0, AT {} navdata {}{}",
            handle.at_local_addr(),
            handle.navdata_local_addr(),
            match (mocap, handle.mocap_local_addr()) {
                (Some(MocapStream::To(t)), _) => format!(", ATT_POS_MOCAP -> {t}"),
                (Some(MocapStream::Serve(_)), Some(at)) => format!(", ATT_POS_MOCAP served on {at} (to whoever sends to it)"),
                _ => String::new(),
            }
        );
        match args.duration {
            Some(d) if d.is_finite() && d > 0.0 => {
                tokio::select! {
                    _ = tokio::time::sleep(std::time::Duration::from_secs_f64(d)) => {}
                    r = tokio::signal::ctrl_c() => r.context("waiting for Ctrl-C")?,
                }
            }
            _ => tokio::signal::ctrl_c().await.context("waiting for Ctrl-C")?,
        }
        let stats = handle.stats();
        handle.shutdown().await;
        if args.json {
            println!("{}", serde_json::to_string(&stats)?);
        }
        eprintln!(
            "quadapt sitl: {:.1} s simulated, {} AT commands, {} refused, {} out of sequence, {} navdata sent",
            stats.sim_time_s, stats.frontend.commands, stats.frontend.rejected, stats.frontend.out_of_sequence, stats.frontend.navdata_sent
        );
        anyhow::Ok(())
    })
}
