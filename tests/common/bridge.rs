//! Shared helpers of the bridge tests (included by them with `#[path]`, so
//! that this file is not a test crate of its own):
//! configs with the test's ports, `quadapt sitl` / `quadapt fly` processes
//! with deadlines, a UDP relay that can black out the downlink, and tlog
//! analysis.
#![allow(dead_code)]

use quadapt::codec::mavlink::Frame;
use quadapt::core::frames::pose_from_ned;
use quadapt::log::tlog::read_tlog;
use quadapt::sitl::{self, AutopilotKind, SitlHandle, SitlOptions};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use ::mavlink::dialects::common::MavMessage;

/// Root of the repository (the tests run from anywhere).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_quadapt"))
}

/// A config file from `config/NAME` with each `(from, to)` line replaced;
/// panics when a `from` is not there (so a renamed key cannot pass silently).
pub fn config_with(dir: &Path, name: &str, replace: &[(&str, &str)]) -> PathBuf {
    let mut text = std::fs::read_to_string(root().join("config").join(name)).expect("read config");
    for (from, to) in replace {
        assert!(text.contains(from), "{name} has no {from:?}");
        text = text.replacen(from, to, 1);
    }
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write config");
    path
}

/// A mission file for `duration_s` of the figure-eight with extra trajectory keys.
pub fn mission(dir: &Path, duration_s: f64, end: &str) -> PathBuf {
    let path = dir.join("mission.toml");
    std::fs::write(
        &path,
        format!("name = \"figure8\"\nduration_s = {duration_s}\nend = \"{end}\"\n[trajectory]\nkind = \"figure8\"\nomega = 1.0\n"),
    )
    .expect("write mission");
    path
}

/// A child process killed on drop (a failed assertion must not leave it running).
pub struct Proc {
    pub child: Child,
    pub name: &'static str,
    /// Its stderr file, shown when it runs over.
    pub log: Option<PathBuf>,
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Proc {
    /// Wait at most `limit`; panics (after killing it) when it runs over.
    pub fn wait_for(&mut self, limit: Duration) -> ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().expect("try_wait") {
                return s;
            }
            if t0.elapsed() > limit {
                let _ = self.child.kill();
                let log = self.log.as_deref().map(read).unwrap_or_default();
                panic!("{} ran longer than {limit:?}:\n{log}", self.name);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The address `quadapt fly` bound its vehicle link on (its status line
    /// `link bound on ADDR` in the stderr file): start it on port 0, read the
    /// port back, then point the vehicle at it. Panics when it exits first
    /// or has not bound within `limit`.
    pub fn link_addr(&mut self, limit: Duration) -> SocketAddr {
        let log = self.log.clone().expect("a process with a stderr file");
        let t0 = Instant::now();
        loop {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            if let Some(addr) = text.lines().find_map(|l| l.split("link bound on ").nth(1)) {
                return addr.trim().parse().unwrap_or_else(|e| panic!("bound address {addr:?}: {e}"));
            }
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                panic!("{} exited ({status}) before binding its link:\n{text}", self.name);
            }
            assert!(
                t0.elapsed() < limit,
                "{} did not bind its link within {limit:?}:\n{text}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// A vehicle link URL that lets the OS choose the port (read it back with
/// [`Proc::link_addr`]).
pub const UDPIN_ANY_PORT: &str = "udpin:127.0.0.1:0";

/// How long `quadapt fly` may take to bind its link (process start and
/// config parsing, on a loaded machine).
pub const BIND_LIMIT: Duration = Duration::from_secs(20);

/// `quadapt sitl` sending its API endpoint to `api_target`.
pub fn sitl_process(vehicle: &str, api_target: &str, dir: &Path) -> Proc {
    sitl_process_with(vehicle, api_target, dir, &[])
}

/// `quadapt sitl` with `extra` options (a fault file, say).
pub fn sitl_process_with(vehicle: &str, api_target: &str, dir: &Path, extra: &[&str]) -> Proc {
    let log = std::fs::File::create(dir.join(format!("sitl-{vehicle}.stderr"))).expect("sitl log");
    let child = Command::new(bin())
        .args(["sitl", "--vehicle", vehicle, "--api", api_target, "--api-bind", "127.0.0.1:0"])
        .args(["--gcs", "none", "--duration", "120"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .expect("spawn quadapt sitl");
    Proc {
        child,
        name: "quadapt sitl",
        log: Some(dir.join(format!("sitl-{vehicle}.stderr"))),
    }
}

/// A tokio runtime with one worker for an in-process SITL.
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .expect("tokio runtime")
}

/// A SITL of `flavour` (the x500 profile) in this process, on `rt`,
/// sending its API stream to `api_target` (the bridge's bound address:
/// start the bridge first, [`Proc::link_addr`]).
pub fn spawn_sitl_in_process(rt: &tokio::runtime::Runtime, flavour: AutopilotKind, api_target: SocketAddr) -> SitlHandle {
    rt.block_on(sitl::spawn(x500_options(flavour, api_target))).expect("SITL starts")
}

/// [`spawn_sitl_in_process`] (PX4) with a ground-station link bound on `gcs.0`
/// and sending to `gcs.1`.
pub fn spawn_sitl_with_gcs(rt: &tokio::runtime::Runtime, api_target: SocketAddr, gcs: (SocketAddr, SocketAddr)) -> SitlHandle {
    let mut opts = x500_options(AutopilotKind::Px4, api_target);
    opts.gcs_bind = Some(gcs.0);
    opts.gcs_target = Some(gcs.1);
    rt.block_on(sitl::spawn(opts)).expect("SITL starts")
}

fn x500_options(flavour: AutopilotKind, api_target: SocketAddr) -> SitlOptions {
    let profile = quadapt::config::load_profile(&root().join("sitl/px4-x500.toml")).expect("sitl/px4-x500.toml");
    SitlOptions::new(flavour, profile, api_target)
}

/// `quadapt fly --config CFG --mission MISSION --connect URL --out OUT` plus
/// `extra` arguments; output goes to `dir/fly.{stdout,stderr}`.
pub fn fly_mission(cfg: &Path, mission: &Path, url: &str, out: &Path, extra: &[&str], dir: &Path) -> Proc {
    let mut args = vec![
        "--config",
        path_str(cfg),
        "--mission",
        path_str(mission),
        "--connect",
        url,
        "--out",
        path_str(out),
    ];
    args.extend_from_slice(extra);
    fly_process(&args, dir)
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("test paths are UTF-8")
}

/// `quadapt sitl --vehicle px4` with its API on an OS-chosen port and its
/// ground-station link at `gcs` (`udpin:127.0.0.1:0`, or `none`), for
/// `duration_s`; read the ports back with `addr("api=")`, `addr("gcs=")`.
pub fn px4_sitl_port0(gcs: &str, duration_s: u32) -> crate::common::SitlProcess {
    let duration = duration_s.to_string();
    let args = [
        "sitl",
        "--vehicle",
        "px4",
        "--api",
        "udpin:127.0.0.1:0",
        "--gcs",
        gcs,
        "--duration",
        &duration,
    ];
    crate::common::spawn_sitl(&args, Stdio::null())
}

/// `config/px4-sitl.toml` in `dir` with its link sending to `api`
/// (`udpout:`) and `sections` (`[[gcs]]`, `[ground]`, ...) appended.
pub fn px4_config_to(dir: &Path, api: SocketAddr, sections: &str) -> PathBuf {
    let cfg = config_with(
        dir,
        "px4-sitl.toml",
        &[("url = \"udpin:127.0.0.1:14540\"", &format!("url = \"udpout:{api}\""))],
    );
    let mut text = std::fs::read_to_string(&cfg).expect("read the config");
    text.push_str(sections);
    std::fs::write(&cfg, text).expect("write the config");
    cfg
}

pub fn fly_process(args: &[&str], dir: &Path) -> Proc {
    let err = std::fs::File::create(dir.join("fly.stderr")).expect("fly stderr");
    let out = std::fs::File::create(dir.join("fly.stdout")).expect("fly stdout");
    let child = Command::new(bin())
        .arg("fly")
        .args(args)
        .env("RUST_LOG", "quadapt=info")
        .stdout(out)
        .stderr(err)
        .spawn()
        .expect("spawn quadapt fly");
    Proc {
        child,
        name: "quadapt fly",
        log: Some(dir.join("fly.stderr")),
    }
}

pub fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()))
}

/// Everything a flight's directory holds, parsed.
pub struct FlightLogs {
    pub summary: serde_json::Value,
    pub rows: Vec<quadapt::log::LogRow>,
    pub tlog: Vec<(u64, Frame)>,
}

impl FlightLogs {
    pub fn load(dir: &Path) -> FlightLogs {
        let summary: serde_json::Value = serde_json::from_str(&read(&dir.join("summary.json"))).expect("summary.json parses");
        FlightLogs {
            summary,
            rows: quadapt::log::read_csv(&dir.join("log.csv")).expect("log.csv"),
            tlog: read_tlog(&dir.join("flight.tlog")).expect("flight.tlog parses"),
        }
    }

    pub fn run(&self) -> &serde_json::Value {
        &self.summary["runs"][0]
    }

    pub fn failsafes(&self) -> Vec<String> {
        self.run()["failsafes"]
            .as_array()
            .expect("failsafes")
            .iter()
            .map(|v| v.as_str().unwrap_or_default().to_string())
            .collect()
    }

    /// RMS of `e` over mission rows with `t >= from`.
    pub fn rms_from(&self, from: f64) -> f64 {
        let e: Vec<f64> = self.rows.iter().filter(|r| r.t >= from).map(|r| r.e).collect();
        assert!(!e.is_empty(), "no rows after t = {from}");
        (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
    }

    /// Frames we sent (component 191).
    pub fn ours(&self) -> impl Iterator<Item = &(u64, Frame)> {
        self.tlog.iter().filter(|(_, f)| f.header.component_id == 191)
    }

    /// Frames the autopilot sent (component 1).
    pub fn theirs(&self) -> impl Iterator<Item = &(u64, Frame)> {
        self.tlog.iter().filter(|(_, f)| f.header.component_id == 1)
    }

    /// Our setpoints: (timestamp, vx, vy, vz, yaw_rate).
    pub fn setpoints(&self) -> Vec<(u64, [f32; 4])> {
        self.ours()
            .filter_map(|(t, f)| match &f.message {
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => Some((*t, [s.vx, s.vy, s.vz, s.yaw_rate])),
                _ => None,
            })
            .collect()
    }

    /// Our COMMAND_LONGs: (timestamp, command id, params 1-3, confirmation).
    pub fn commands(&self) -> Vec<(u64, u32, [f32; 3], u8)> {
        self.ours()
            .filter_map(|(t, f)| match &f.message {
                MavMessage::COMMAND_LONG(c) => Some((*t, c.command as u32, [c.param1, c.param2, c.param3], c.confirmation)),
                _ => None,
            })
            .collect()
    }

    /// Autopilot LOCAL_POSITION_NED as (timestamp, ENU position).
    pub fn positions(&self) -> Vec<(u64, [f64; 3])> {
        self.theirs()
            .filter_map(|(t, f)| match &f.message {
                MavMessage::LOCAL_POSITION_NED(p) => {
                    let pose = pose_from_ned([p.x as f64, p.y as f64, p.z as f64], 0.0);
                    Some((*t, [pose[0], pose[1], pose[2]]))
                }
                _ => None,
            })
            .collect()
    }

    /// Autopilot LOCAL_POSITION_NED velocities as (timestamp, ENU velocity), index-aligned with `positions`.
    pub fn velocities(&self) -> Vec<(u64, [f64; 3])> {
        self.theirs()
            .filter_map(|(t, f)| match &f.message {
                MavMessage::LOCAL_POSITION_NED(p) => Some((*t, quadapt::core::frames::ned_to_enu([p.vx as f64, p.vy as f64, p.vz as f64]))),
                _ => None,
            })
            .collect()
    }

    /// Autopilot HEARTBEAT custom modes: (timestamp, custom_mode).
    pub fn modes(&self) -> Vec<(u64, u32)> {
        self.theirs()
            .filter_map(|(t, f)| match &f.message {
                MavMessage::HEARTBEAT(h) => Some((*t, h.custom_mode)),
                _ => None,
            })
            .collect()
    }

    /// Checks every flight must pass: our identity, finite setpoints with
    /// the velocity + yaw-rate mask (or, for the transfer, the full position
    /// target), commands only with ACK-able ids.
    pub fn assert_wire_invariants(&self) {
        let mut heartbeats = 0;
        for (_, f) in self.ours() {
            match &f.message {
                MavMessage::HEARTBEAT(h) => {
                    heartbeats += 1;
                    assert_eq!(h.mavtype as u32, 18, "MAV_TYPE_ONBOARD_CONTROLLER");
                    assert_eq!(h.autopilot as u32, 8, "MAV_AUTOPILOT_INVALID");
                    assert_eq!(f.header.system_id, 1, "the autopilot's system id");
                }
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => match s.type_mask.bits() {
                    0x05C7 => {
                        for v in [s.vx, s.vy, s.vz, s.yaw_rate] {
                            assert!(v.is_finite(), "non-finite setpoint {s:?}");
                        }
                    }
                    // The transfer to the start pose by the autopilot's
                    // position controller (`flight.approach = "position"`):
                    // position, velocity, acceleration and yaw.
                    0x0800 => {
                        for v in [s.x, s.y, s.z, s.vx, s.vy, s.vz, s.afx, s.afy, s.afz, s.yaw] {
                            assert!(v.is_finite(), "non-finite position setpoint {s:?}");
                        }
                    }
                    other => panic!("setpoint with type_mask {other:#06x}: {s:?}"),
                },
                _ => {}
            }
        }
        assert!(heartbeats >= 5, "only {heartbeats} HEARTBEATs of ours in the tlog");
    }
}

/// PX4 `custom_mode` of (main, sub).
pub fn px4_mode(main: u32, sub: u32) -> u32 {
    main << 16 | sub << 24
}

/// A UDP relay between a SITL and the bridge: the SITL sends to
/// `vehicle_side`, the relay forwards to the bridge and back. The downlink
/// (vehicle to bridge) can be blacked out.
pub struct Relay {
    pub vehicle_side: SocketAddr,
    pub blackout: Arc<AtomicBool>,
    /// Drop LOCAL_POSITION_NED only (an EKF without a position yet).
    pub hide_position: Arc<AtomicBool>,
    pub dropped: Arc<AtomicU64>,
    /// COMMAND_LONG SET_MESSAGE_INTERVAL frames the bridge sent up.
    pub intervals_up: Arc<AtomicU64>,
    /// Where the downlink goes; nothing is forwarded before it is set.
    bridge: Arc<std::sync::Mutex<Option<SocketAddr>>>,
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Relay {
    pub fn start(bridge: SocketAddr) -> Relay {
        let relay = Relay::start_unrouted();
        relay.route_to(bridge);
        relay
    }

    /// Forward the downlink to `bridge` from now on (a bridge started after
    /// the vehicle, on a port the OS chose: [`Proc::link_addr`]).
    pub fn route_to(&self, bridge: SocketAddr) {
        *self.bridge.lock().unwrap() = Some(bridge);
    }

    /// A relay whose vehicle side is bound but whose bridge is not known yet.
    pub fn start_unrouted() -> Relay {
        let a = UdpSocket::bind("127.0.0.1:0").expect("relay vehicle side");
        let b = UdpSocket::bind("127.0.0.1:0").expect("relay bridge side");
        for s in [&a, &b] {
            s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        }
        let vehicle_side = a.local_addr().unwrap();
        let blackout = Arc::new(AtomicBool::new(false));
        let hide_position = Arc::new(AtomicBool::new(false));
        let dropped = Arc::new(AtomicU64::new(0));
        let intervals_up = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let sitl_addr = Arc::new(std::sync::Mutex::new(None::<SocketAddr>));
        let bridge = Arc::new(std::sync::Mutex::new(None::<SocketAddr>));
        let (a2, b2) = (a.try_clone().unwrap(), b.try_clone().unwrap());
        let down = {
            let (blackout, hide, dropped, stop, sitl_addr, bridge) = (
                blackout.clone(),
                hide_position.clone(),
                dropped.clone(),
                stop.clone(),
                sitl_addr.clone(),
                bridge.clone(),
            );
            std::thread::spawn(move || {
                let mut buf = [0u8; 65536];
                let mut dec = quadapt::codec::mavlink::FrameDecoder::new();
                let mut frames = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    if let Ok((n, from)) = a.recv_from(&mut buf) {
                        *sitl_addr.lock().unwrap() = Some(from);
                        let Some(bridge) = *bridge.lock().unwrap() else { continue };
                        if blackout.load(Ordering::Relaxed) {
                            dropped.fetch_add(1, Ordering::Relaxed);
                        } else if hide.load(Ordering::Relaxed) {
                            quadapt::codec::mavlink::decode_datagram(&mut dec, &buf[..n], &mut frames);
                            for f in frames.drain(..) {
                                if matches!(f.message, MavMessage::LOCAL_POSITION_NED(_)) {
                                    dropped.fetch_add(1, Ordering::Relaxed);
                                } else {
                                    b.send_to(&f.raw, bridge).expect("relay to the bridge");
                                }
                            }
                        } else {
                            b.send_to(&buf[..n], bridge).expect("relay to the bridge");
                        }
                    }
                }
            })
        };
        let up = {
            let (stop, intervals_up) = (stop.clone(), intervals_up.clone());
            std::thread::spawn(move || {
                let mut buf = [0u8; 65536];
                let mut dec = quadapt::codec::mavlink::FrameDecoder::new();
                let mut frames = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    if let Ok((n, _)) = b2.recv_from(&mut buf) {
                        quadapt::codec::mavlink::decode_datagram(&mut dec, &buf[..n], &mut frames);
                        for f in frames.drain(..) {
                            if let MavMessage::COMMAND_LONG(c) = f.message {
                                if c.command == ::mavlink::dialects::common::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
                                    intervals_up.fetch_add(1, Ordering::Relaxed);
                                }
                            }
                        }
                        if let Some(to) = *sitl_addr.lock().unwrap() {
                            a2.send_to(&buf[..n], to).expect("relay to the SITL");
                        }
                    }
                }
            })
        };
        Relay {
            vehicle_side,
            blackout,
            hide_position,
            dropped,
            intervals_up,
            bridge,
            stop,
            threads: vec![down, up],
        }
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Wait until the flight writing `out/log.csv` has flown `t_s` of its
/// mission (the last row written out; the log is written out every 32 rows,
/// so the flight may be up to that many rows further): "N s into the
/// mission" on the flight's own clock, however slowly a loaded machine
/// started it. Panics after `limit`, with the last mission time seen.
pub fn wait_mission_time(out: &Path, t_s: f64, limit: Duration) {
    let csv = out.join("log.csv");
    let mut last = None;
    let reached = try_wait_until(limit, || {
        // A log being created (no header yet) reads as an error: not yet.
        last = quadapt::log::read_csv(&csv).ok().and_then(|rows| rows.last().map(|r| r.t)).or(last);
        last.is_some_and(|t| t >= t_s)
    });
    assert!(
        reached,
        "the flight did not reach {t_s} s of its mission within {limit:?} (last row written: {last:?} s, {})",
        csv.display()
    );
}

// The bridge tests wait as the others do (each test uses some of these).
#[allow(unused_imports)]
pub use crate::common::{try_wait_until, wait_until};

pub fn ms(us: u64) -> f64 {
    us as f64 / 1000.0
}

/// The address of the first ground-station endpoint `quadapt fly` logged
/// (`udpin:127.0.0.1:0` binds where the OS says).
pub fn gcs_endpoint_addr(dir: &Path) -> SocketAddr {
    gcs_endpoint_addr_for(dir, "")
}

/// The bound address of the first ground-station endpoint whose URL starts
/// with `scheme` (e.g. `"tcpin:"`).
pub fn gcs_endpoint_addr_for(dir: &Path, scheme: &str) -> SocketAddr {
    let mut found = None;
    let url = format!("url={scheme}");
    wait_until(Duration::from_secs(20), "the ground-station endpoint in fly.stderr", || {
        let log = read(&dir.join("fly.stderr"));
        found = log
            .lines()
            .find(|l| l.contains("ground-station endpoint open") && l.contains(&url))
            .and_then(|l| l.split("local=").nth(1))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok());
        found.is_some()
    });
    found.expect("found")
}

/// A signing key file `signing.key` in `dir` holding `contents`, mode 600
/// (the bridge refuses a key others can read).
pub fn signing_key(dir: &Path, contents: impl AsRef<[u8]>) -> PathBuf {
    let key = dir.join("signing.key");
    std::fs::write(&key, contents).expect("write the signing key");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).expect("key mode 600");
    }
    key
}

/// The JSON a pymavlink script printed on stdout, after asserting it
/// exited cleanly (its output and `fly`'s log in the message otherwise).
pub fn python_json(py: &std::process::Output, fly_log: &str) -> serde_json::Value {
    assert!(
        py.status.success(),
        "pymavlink: {}\n{}\nfly:\n{fly_log}",
        String::from_utf8_lossy(&py.stdout),
        String::from_utf8_lossy(&py.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&py.stdout).expect("JSON from the pymavlink script");
    eprintln!("{r}");
    r
}
