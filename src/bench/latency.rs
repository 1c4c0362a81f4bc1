//! `quadapt bench latency`: state -> setpoint latency of `quadapt fly`
//! measured from outside its process.
//!
//! A stand-in autopilot on a plain blocking UDP socket (no tokio, its own
//! thread) plays a PX4 that answers every COMMAND_LONG: HEARTBEAT at 1 Hz
//! (and at once when its mode or arming changes), ATTITUDE and
//! LOCAL_POSITION_NED at the control rate, half a period apart, a vehicle
//! that moves by the velocity setpoints it receives. `quadapt fly` runs as a
//! child process with `--connect udpout:` to it. Once the child has taken
//! OFFBOARD and armed, every LOCAL_POSITION_NED is timed from just before
//! its `send_to` to the receipt of the next SET_POSITION_TARGET_LOCAL_NED
//! (one setpoint answers every state sent before it). The instants are
//! the stand-in's own (`std::time::Instant`, the machine's monotonic clock).

use crate::codec::mavlink::{decode_datagram, encode, FrameDecoder};
use ::mavlink::dialects::common::*;
use ::mavlink::{MavHeader, MavlinkVersion, Message as _};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Why a latency measurement could not be made.
#[derive(Debug, thiserror::Error)]
pub enum LatencyError {
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}")]
    Flight(String),
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> LatencyError {
    let what = what.into();
    move |source| LatencyError::Io { what, source }
}

/// One measurement.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LatencyRun {
    pub rate_hz: f64,
    /// States timed (sent while OFFBOARD and armed, answered).
    pub samples: usize,
    /// States sent while OFFBOARD and armed.
    pub states_sent: u64,
    /// Setpoints received while OFFBOARD and armed.
    pub setpoints_received: u64,
    /// States a newer state overtook before any setpoint came (each is
    /// timed to the setpoint that finally came).
    pub overtaken: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// Whether `quadapt fly` read its link on a receive thread of its own
    /// (the hot path), as /proc shows its threads' names; `None` where
    /// there is no /proc.
    pub receive_thread: Option<bool>,
    /// "quiet" or "flood" with a ground-station endpoint; `None` without.
    pub ground: Option<String>,
    pub flood: Option<FloodReport>,
}

/// Whether process `pid` has a thread named `name` (Linux /proc).
fn has_thread(pid: u32, name: &str) -> Option<bool> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    Some(
        tasks
            .flatten()
            .any(|t| std::fs::read_to_string(t.path().join("comm")).is_ok_and(|c| c.trim_end() == name)),
    )
}

/// Percentile `q` (0..1) of sorted `v`, nearest rank.
fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[k - 1]
}

/// The PX4 the stand-in plays: OFFBOARD is main mode 6.
const OFFBOARD: u32 = 6 << 16;
const SYSTEM: u8 = 1;
const COMPONENT: u8 = 1;

struct StandIn {
    socket: UdpSocket,
    bridge: Option<SocketAddr>,
    sequence: u8,
    custom_mode: u32,
    armed: bool,
    /// NED position and velocity of the stand-in vehicle.
    pos: [f32; 3],
    vel: [f32; 3],
    boot: Instant,
    decoder: FrameDecoder,
    frames: Vec<crate::codec::mavlink::Frame>,
    buf: Vec<u8>,
    next_heartbeat: Instant,
}

impl StandIn {
    fn new(socket: UdpSocket) -> StandIn {
        let now = Instant::now();
        StandIn {
            socket,
            bridge: None,
            sequence: 0,
            custom_mode: 0,
            armed: false,
            pos: [0.0; 3],
            vel: [0.0; 3],
            boot: now,
            decoder: FrameDecoder::new(),
            frames: Vec::new(),
            buf: vec![0u8; 65_536],
            next_heartbeat: now,
        }
    }

    fn send(&mut self, msg: &MavMessage) {
        let Some(to) = self.bridge else { return };
        let raw = encode(
            MavlinkVersion::V2,
            MavHeader {
                sequence: self.sequence,
                system_id: SYSTEM as u32,
                component_id: COMPONENT,
            },
            msg,
        );
        self.sequence = self.sequence.wrapping_add(1);
        // A full socket buffer on loopback is not expected; a lost frame is
        // what a real link does too.
        let _ = self.socket.send_to(&raw, to);
    }

    fn heartbeat(&mut self) {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: base,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        self.send(&hb);
    }

    fn boot_ms(&self) -> u32 {
        self.boot.elapsed().as_millis() as u32
    }

    fn in_control(&self) -> bool {
        self.armed && self.custom_mode & 0xFF_0000 == OFFBOARD
    }

    /// Read what is there until `until`; returns the setpoints received
    /// (with their receipt instants).
    fn receive_until(&mut self, until: Instant, setpoints: &mut Vec<Instant>) -> Result<(), LatencyError> {
        loop {
            let now = Instant::now();
            if now >= until {
                return Ok(());
            }
            self.socket
                .set_read_timeout(Some((until - now).max(Duration::from_micros(50))))
                .map_err(io("set the stand-in's read timeout"))?;
            let (n, from) = match self.socket.recv_from(&mut self.buf) {
                Ok(x) => x,
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => continue,
                Err(e) => return Err(io("stand-in receive")(e)),
            };
            let at = Instant::now();
            self.bridge.get_or_insert(from);
            let mut frames = std::mem::take(&mut self.frames);
            decode_datagram(&mut self.decoder, &self.buf[..n], &mut frames);
            for f in frames.drain(..) {
                match f.message {
                    MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                        setpoints.push(at);
                        if sp.vx.is_finite() && sp.vy.is_finite() && sp.vz.is_finite() {
                            self.vel = [sp.vx, sp.vy, sp.vz];
                        }
                    }
                    MavMessage::COMMAND_LONG(c) => {
                        let changed = match c.command {
                            MavCmd::MAV_CMD_DO_SET_MODE => {
                                self.custom_mode = (c.param2 as u32) << 16 | (c.param3 as u32) << 24;
                                true
                            }
                            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                                self.armed = c.param1 == 1.0;
                                true
                            }
                            _ => false,
                        };
                        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                            command: c.command,
                            result: MavResult::MAV_RESULT_ACCEPTED,
                            target_system: f.header.system_id as u8,
                            target_component: f.header.component_id,
                            ..Default::default()
                        });
                        self.send(&ack);
                        if changed {
                            self.heartbeat();
                        }
                    }
                    _ => {}
                }
            }
            self.frames = frames;
        }
    }
}

/// What to measure.
#[derive(Debug, Clone)]
pub struct LatencyOptions {
    /// The `quadapt` executable to run as `quadapt fly`.
    pub exe: PathBuf,
    pub rate_hz: f64,
    /// States to time once the bridge is in control.
    pub samples: usize,
    /// Give up after this long in all.
    pub timeout: Duration,
    /// A `[[gcs]]` endpoint (signing on), flooded or quiet; `None`: no
    /// ground-station side at all.
    pub ground: Option<GroundCase>,
}

/// The ground-station side of a measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GroundCase {
    /// The endpoint open, nobody sending to it.
    Quiet,
    /// A ground station floods the endpoint at this many frames a second
    /// while the states are timed ([`flood`]).
    Flood { frames_per_s: f64 },
}

/// The bridge's config: the shipped PX4 one at `rate_hz`, streams requested at it.
fn config_text(rate_hz: f64) -> String {
    crate::config::companion::embedded::PX4_SITL
        .replace("\nrate_hz = 30.0", &format!("\nrate_hz = {rate_hz:.1}"))
        .replace("\nlocal_position_hz = 30.0", &format!("\nlocal_position_hz = {rate_hz:.1}"))
        .replace("\nattitude_hz = 60.0", &format!("\nattitude_hz = {rate_hz:.1}"))
}

/// The `[[gcs]]` endpoint and `[ground]` table a ground case adds.
fn ground_text(port: u16, key_file: &Path) -> String {
    format!(
        "\n[[gcs]]\nurl = \"udpin:127.0.0.1:{port}\"\n\n[ground]\nsigning_key_file = \"{}\"\n",
        key_file.display()
    )
}

struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

/// Where the ground side of a run is: the endpoint's port, the key.
struct GroundSetup {
    port: u16,
    key: [u8; 32],
}

/// Write the config (and key) into `dir` and start `quadapt fly` on `autopilot`.
fn spawn_fly(opts: &LatencyOptions, dir: &Path, autopilot: SocketAddr) -> Result<(ChildGuard, Option<GroundSetup>), LatencyError> {
    std::fs::create_dir_all(dir).map_err(io(format!("create {}", dir.display())))?;
    let cfg_path = dir.join("bridge.toml");
    let mut cfg = config_text(opts.rate_hz);
    let ground = match opts.ground {
        None => None,
        Some(_) => {
            let key_file = dir.join("signing.key");
            // A key of this run's own: not secret, only the bench knows it.
            let key: [u8; 32] = std::array::from_fn(|i| (i as u8).wrapping_mul(37) ^ 0x5a);
            write_key(&key_file, &key)?;
            // A free port, released for the bridge to bind (loopback, at once).
            let port = UdpSocket::bind("127.0.0.1:0")
                .and_then(|s| s.local_addr())
                .map_err(io("find a free port for the ground-station endpoint"))?
                .port();
            cfg.push_str(&ground_text(port, &key_file));
            Some(GroundSetup { port, key })
        }
    };
    std::fs::write(&cfg_path, cfg).map_err(io(format!("write {}", cfg_path.display())))?;
    // Long enough for the samples after take-off and climb; stopped early.
    let duration_s = opts.samples as f64 / opts.rate_hz + 30.0;
    let log = std::fs::File::create(dir.join("fly.log")).map_err(io("create fly.log"))?;
    let mut cmd = Command::new(&opts.exe);
    cmd.arg("fly").arg("--config").arg(&cfg_path);
    if ground.is_some() {
        // With a ground-station endpoint the bridge would wait for a start command.
        cmd.args(["--mission", "figure8.toml"]);
    }
    let child = cmd
        .arg("--connect")
        .arg(format!("udpout:{autopilot}"))
        .arg("--out")
        .arg(dir.join("run"))
        .arg("--overwrite")
        .arg("--duration")
        .arg(format!("{duration_s:.0}"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .map_err(io(format!("run {} fly", opts.exe.display())))?;
    Ok((ChildGuard(child), ground))
}

/// The key file, mode 600 as the bridge requires.
fn write_key(path: &Path, key: &[u8; 32]) -> Result<(), LatencyError> {
    std::fs::write(path, key).map_err(io(format!("write {}", path.display())))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).map_err(io(format!("chmod {}", path.display())))?;
    }
    Ok(())
}

/// The timed flight's counts, as it goes.
#[derive(Default)]
struct Timing {
    pending: Vec<Instant>,
    setpoints: Vec<Instant>,
    latencies: Vec<f64>,
    states_sent: u64,
    setpoints_received: u64,
    overtaken: u64,
}

impl Timing {
    /// The setpoints received since the last call answer every pending state
    /// (in control), or none counts (out of it).
    fn settle(&mut self, in_control: bool) {
        if in_control {
            self.setpoints_received += self.setpoints.len() as u64;
            if let Some(&first) = self.setpoints.first() {
                self.overtaken += self.pending.len().saturating_sub(1) as u64;
                self.latencies.extend(self.pending.iter().map(|t| (first - *t).as_secs_f64() * 1e6));
                self.pending.clear();
            }
        } else {
            self.pending.clear();
        }
        self.setpoints.clear();
    }
}

/// One control period of the stand-in: ATTITUDE half a period before the
/// state, the state at `at`, its answer awaited until half a period after.
fn period_step(s: &mut StandIn, t: &mut Timing, at: Instant, period: Duration) -> Result<(), LatencyError> {
    // ATTITUDE half a period before the state, outside the timed window.
    s.receive_until(at - period / 2, &mut t.setpoints)?;
    let yaw = MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: s.boot_ms(),
        ..Default::default()
    });
    s.send(&yaw);
    if Instant::now() >= s.next_heartbeat {
        s.next_heartbeat += Duration::from_secs(1);
        s.heartbeat();
    }
    s.receive_until(at, &mut t.setpoints)?;
    t.settle(s.in_control());
    // The vehicle moves by the last setpoint (NED), one period on.
    let dt = period.as_secs_f32();
    for i in 0..3 {
        s.pos[i] += s.vel[i] * dt;
    }
    // Stamped with its place on the stream's grid, as an autopilot's
    // estimator stamps its samples: distinct even when this thread
    // runs late and sends two in the same millisecond.
    let state = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: at.saturating_duration_since(s.boot).as_millis() as u32,
        x: s.pos[0],
        y: s.pos[1],
        z: s.pos[2],
        vx: s.vel[0],
        vy: s.vel[1],
        vz: s.vel[2],
    });
    let sent_at = Instant::now();
    s.send(&state);
    if s.in_control() && s.bridge.is_some() {
        t.pending.push(sent_at);
        t.states_sent += 1;
    }
    // Time each state against the setpoints received before the next state.
    s.receive_until(at + period / 2, &mut t.setpoints)?;
    let in_control = s.in_control();
    if in_control {
        t.settle(true);
    }
    t.setpoints.clear();
    Ok(())
}

/// Ask the bridge to stop (SIGTERM: zero velocity, then HOLD) and keep
/// answering its commands while it does; killed on drop if it does not stop.
fn stop(mut child: ChildGuard, s: &mut StandIn) -> Result<(), LatencyError> {
    // (kill(1): the crate links no libc binding; the pid is our own
    // child's, not yet waited for.)
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(child.0.id().to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
    let stop_by = Instant::now() + Duration::from_secs(5);
    let mut setpoints = Vec::new();
    while Instant::now() < stop_by {
        if let Ok(Some(_)) = child.0.try_wait() {
            break;
        }
        s.receive_until(Instant::now() + Duration::from_millis(20), &mut setpoints)?;
        setpoints.clear();
    }
    drop(child);
    Ok(())
}

/// Fly `quadapt fly` against the stand-in and time `samples` states; the
/// bridge's run directory and its stderr (`fly.log`) go into `dir`.
pub fn measure(opts: &LatencyOptions, dir: &Path) -> Result<LatencyRun, LatencyError> {
    let socket = UdpSocket::bind("127.0.0.1:0").map_err(io("bind the stand-in autopilot"))?;
    let addr = socket.local_addr().map_err(io("stand-in address"))?;
    let period = Duration::from_secs_f64(1.0 / opts.rate_hz);
    let (mut child, ground) = spawn_fly(opts, dir, addr)?;
    let mut s = StandIn::new(socket);
    let start = Instant::now();
    let mut next_state = start;
    let mut t = Timing {
        latencies: Vec::with_capacity(opts.samples),
        ..Timing::default()
    };
    let mut receive_thread = None;
    let mut flooder: Option<Flooder> = None;
    let failed = |what: String| LatencyError::Flight(format!("{what} (see {})", dir.join("fly.log").display()));
    while t.latencies.len() < opts.samples {
        if start.elapsed() > opts.timeout {
            let n = t.latencies.len();
            return Err(failed(format!(
                "{n} of {} states timed after {:.0} s",
                opts.samples,
                opts.timeout.as_secs_f64()
            )));
        }
        if let Ok(Some(status)) = child.0.try_wait() {
            return Err(failed(format!(
                "quadapt fly exited ({status}) after {} of {} states",
                t.latencies.len(),
                opts.samples
            )));
        }
        period_step(&mut s, &mut t, next_state, period)?;
        if s.in_control() && receive_thread.is_none() {
            receive_thread = Some(has_thread(child.0.id(), "udp-rx"));
            // The flood starts once the bridge flies, so that every timed state has it.
            if let (Some(GroundCase::Flood { frames_per_s }), Some(g)) = (opts.ground, &ground) {
                flooder = Some(Flooder::start(g.port, g.key, frames_per_s).map_err(io("start the flooding ground station"))?);
            }
        }
        next_state += period;
    }
    let flood = match (flooder, &ground) {
        (Some(f), Some(g)) => Some(f.finish(g.port)),
        _ => None,
    };
    stop(child, &mut s)?;
    let mut sorted = t.latencies;
    sorted.truncate(opts.samples);
    sorted.sort_by(|a, b| a.total_cmp(b));
    Ok(LatencyRun {
        rate_hz: opts.rate_hz,
        samples: sorted.len(),
        states_sent: t.states_sent,
        setpoints_received: t.setpoints_received,
        overtaken: t.overtaken,
        p50_us: percentile(&sorted, 0.50),
        p99_us: percentile(&sorted, 0.99),
        max_us: sorted.last().copied().unwrap_or(f64::NAN),
        receive_thread: receive_thread.flatten(),
        ground: opts.ground.map(|g| match g {
            GroundCase::Quiet => "quiet".to_string(),
            GroundCase::Flood { .. } => "flood".to_string(),
        }),
        flood,
    })
}

/// What the flooding ground station sent, and what became of it.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct FloodReport {
    pub frames_per_s: f64,
    /// Frames (and garbage datagrams) sent, by kind, in the order of [`FLOOD_KINDS`].
    pub sent: Vec<(String, u64)>,
    pub sent_total: u64,
    /// Datagrams the bridge sent to the flooder (it is an admitted peer: its
    /// signed frames are valid).
    pub received: u64,
    /// The bridge's own refusal counters for the endpoint (MAV_CMD_USER_5,
    /// param1 = 2), read after the timed states; `None` when no answer came.
    pub refused_unsigned: Option<u64>,
    pub refused_bad_signature: Option<u64>,
    pub refused_replay: Option<u64>,
    pub refused_system_id: Option<u64>,
    /// Datagrams the kernel dropped at the bridge's endpoint socket (its
    /// receive buffer full), from /proc/net/udp; `None` where there is none.
    pub kernel_dropped: Option<u64>,
}

/// The frames of the flood, sent in turn: what a ground-station network
/// carries (its own signed traffic) and what an attacker on it adds.
pub const FLOOD_KINDS: [&str; 9] = [
    "HEARTBEAT signed",
    "HEARTBEAT unsigned",
    "COMMAND_LONG 42424 (outside the dialect) signed",
    "COMMAND_LONG 42424 unsigned",
    "PARAM_REQUEST_LIST signed",
    "PARAM_REQUEST_LIST unsigned, system 77",
    "garbage (40 bytes)",
    "COMMAND_LONG signed with another key",
    "HEARTBEAT signed, replayed",
];

/// Our ground station's ids (pymavlink and MAVProxy's default).
const GCS: (u8, u8) = (255, 190);
const CMD_STATUS: u16 = 31014;

/// A COMMAND_LONG with any command id (the dialect's enum holds only its own).
fn command_long(from: (u8, u8), seq: u8, command: u16, params: [f32; 7], target: (u8, u8)) -> Vec<u8> {
    let mut payload = Vec::with_capacity(33);
    for p in params {
        payload.extend_from_slice(&p.to_le_bytes());
    }
    payload.extend_from_slice(&command.to_le_bytes());
    payload.extend_from_slice(&[target.0, target.1, 0]);
    raw_v2(from, seq, 76, &payload)
}

/// An unsigned MAVLink 2 frame of a message in the common dialect.
fn raw_v2(from: (u8, u8), seq: u8, msg_id: u32, payload: &[u8]) -> Vec<u8> {
    let mut f = vec![0xFD, payload.len() as u8, 0, 0, seq, from.0, from.1];
    f.extend_from_slice(&msg_id.to_le_bytes()[..3]);
    f.extend_from_slice(payload);
    let crc = ::mavlink::calculate_crc(&f[1..], MavMessage::extra_crc(msg_id));
    f.extend_from_slice(&crc.to_le_bytes());
    f
}

fn unix_micros() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// The flooding ground station: its own thread, a plain UDP socket.
/// Dropped without [`Flooder::finish`] (a flight that failed), it stops.
struct Flooder {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<FloodState>>,
}

impl Drop for Flooder {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

struct FloodState {
    socket: UdpSocket,
    bridge: SocketAddr,
    signer: crate::ground::signing::Signer,
    report: FloodReport,
    seq: u8,
    last_signed: Vec<u8>,
}

impl FloodState {
    fn signed(&mut self, mut frame: Vec<u8>) -> Vec<u8> {
        self.signer.sign(&mut frame, unix_micros());
        frame
    }

    /// Frame `k` of [`FLOOD_KINDS`].
    fn frame(&mut self, k: usize, wrong: &mut crate::ground::signing::Signer) -> Vec<u8> {
        self.seq = self.seq.wrapping_add(1);
        let seq = self.seq;
        let heartbeat = raw_v2(GCS, seq, 0, &[0, 0, 0, 0, 6, 8, 0, 0, 3]);
        let odd = command_long(GCS, seq, 42424, [0.0; 7], (SYSTEM, COMPONENT));
        let params = |from| raw_v2(from, seq, 21, &[SYSTEM, COMPONENT]);
        match k {
            0 => {
                let f = self.signed(heartbeat);
                self.last_signed.clone_from(&f);
                f
            }
            1 => heartbeat,
            2 => self.signed(odd),
            3 => odd,
            4 => self.signed(params(GCS)),
            5 => params((77, 190)),
            6 => (0..40u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8 ^ seq).collect(),
            7 => {
                let mut f = command_long(GCS, seq, 400, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], (SYSTEM, COMPONENT));
                wrong.sign(&mut f, unix_micros());
                f
            }
            _ => self.last_signed.clone(),
        }
    }

    /// Ask the bridge for its refusal counters and wait (up to 3 s) for them.
    fn read_refusals(&mut self) {
        let mut decoder = FrameDecoder::new();
        let mut frames = Vec::new();
        let mut buf = vec![0u8; 65_536];
        let _ = self.socket.set_read_timeout(Some(Duration::from_millis(50)));
        let until = Instant::now() + Duration::from_secs(3);
        let mut next_ask = Instant::now();
        let mut chunks: std::collections::HashMap<u16, String> = std::collections::HashMap::new();
        while Instant::now() < until {
            if Instant::now() >= next_ask {
                next_ask += Duration::from_millis(500);
                let seq = self.seq.wrapping_add(1);
                self.seq = seq;
                let ask = command_long(GCS, seq, CMD_STATUS, [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], (SYSTEM, 191));
                let ask = self.signed(ask);
                let _ = self.socket.send_to(&ask, self.bridge);
            }
            let Ok(n) = self.socket.recv(&mut buf) else { continue };
            decode_datagram(&mut decoder, &buf[..n], &mut frames);
            for f in frames.drain(..) {
                let MavMessage::STATUSTEXT(t) = f.message else { continue };
                let chunk = t.text.to_str().unwrap_or("").trim_end_matches('\0');
                // Lines longer than 50 characters come in chunks of one id.
                let line = chunks.entry(t.id).or_default();
                line.push_str(chunk);
                if t.id != 0 && chunk.len() == 50 {
                    continue;
                }
                let text = chunks.remove(&t.id).unwrap_or_default();
                if let Some(rest) = text.strip_prefix("gcs0 refused: ") {
                    let words: Vec<&str> = rest.split_whitespace().collect();
                    let count = |name: &str| words.iter().position(|w| *w == name).and_then(|i| words.get(i + 1)?.parse().ok());
                    self.report.refused_unsigned = count("unsigned");
                    self.report.refused_bad_signature = count("badsig");
                    self.report.refused_replay = count("replay");
                    self.report.refused_system_id = count("sysid");
                    return;
                }
            }
        }
    }
}

/// Datagrams dropped at the UDP socket bound to 127.0.0.1:`port` (/proc/net/udp's last column).
fn udp_drops(port: u16) -> Option<u64> {
    let table = std::fs::read_to_string("/proc/net/udp").ok()?;
    let local = format!("0100007F:{port:04X}");
    let line = table.lines().find(|l| l.split_whitespace().nth(1) == Some(local.as_str()))?;
    line.split_whitespace().last()?.parse().ok()
}

impl Flooder {
    fn start(port: u16, key: [u8; 32], frames_per_s: f64) -> std::io::Result<Flooder> {
        use crate::ground::signing::Signer;
        let socket = UdpSocket::bind("127.0.0.1:0")?;
        socket.set_nonblocking(true)?;
        let mut st = FloodState {
            socket,
            bridge: SocketAddr::from(([127, 0, 0, 1], port)),
            signer: Signer::new(key, 7),
            report: FloodReport {
                frames_per_s,
                sent: FLOOD_KINDS.iter().map(|k| (k.to_string(), 0)).collect(),
                ..FloodReport::default()
            },
            seq: 0,
            last_signed: Vec::new(),
        };
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stopped = stop.clone();
        let thread = std::thread::Builder::new().name("gcs-flood".into()).spawn(move || {
            let mut wrong = Signer::new([0xEE; 32], 7);
            let mut buf = vec![0u8; 65_536];
            let t0 = Instant::now();
            let mut k = 0usize;
            // Steady: each millisecond, the frames due by then.
            while !stopped.load(std::sync::atomic::Ordering::Relaxed) {
                let due = (t0.elapsed().as_secs_f64() * frames_per_s) as u64;
                while st.report.sent_total < due {
                    let f = st.frame(k, &mut wrong);
                    // A full socket buffer drops it, as a real network would.
                    let _ = st.socket.send_to(&f, st.bridge);
                    st.report.sent[k].1 += 1;
                    st.report.sent_total += 1;
                    k = (k + 1) % FLOOD_KINDS.len();
                }
                while st.socket.recv(&mut buf).is_ok() {
                    st.report.received += 1;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            let _ = st.socket.set_nonblocking(false);
            st
        })?;
        Ok(Flooder {
            stop,
            thread: Some(thread),
        })
    }

    /// Stop flooding; the bridge's counters for the endpoint.
    fn finish(mut self, port: u16) -> FloodReport {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let Some(Ok(mut st)) = self.thread.take().map(|t| t.join()) else {
            return FloodReport::default();
        };
        st.report.kernel_dropped = udp_drops(port);
        st.read_refusals();
        st.report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), 50.0);
        assert_eq!(percentile(&v, 0.99), 99.0);
        assert_eq!(percentile(&v, 1.0), 100.0);
        assert!(percentile(&[], 0.5).is_nan());
    }

    #[test]
    fn the_ground_case_adds_a_signed_udpin_endpoint() {
        let text = config_text(30.0) + &ground_text(14_777, Path::new("/tmp/k.key"));
        let cfg = crate::config::companion::CompanionConfig::parse(&text, Path::new("bridge.toml")).unwrap();
        assert_eq!(cfg.ground.endpoints.len(), 1);
        assert_eq!(cfg.ground.endpoints[0].url.to_string(), "udpin:127.0.0.1:14777");
        assert_eq!(cfg.ground.signing_key_file.as_deref(), Some(Path::new("/tmp/k.key")));
        assert!(!cfg.ground.allow_unsigned);
    }

    /// The flood sends what its kinds say, as the bridge's verifier sees them.
    #[test]
    fn each_flood_frame_is_what_its_kind_says() {
        use crate::ground::signing::{clock_timestamp, Signer, Verdict, Verifier};
        let key = [9u8; 32];
        let mut st = FloodState {
            socket: UdpSocket::bind("127.0.0.1:0").unwrap(),
            bridge: SocketAddr::from(([127, 0, 0, 1], 9)),
            signer: Signer::new(key, 7),
            report: FloodReport::default(),
            seq: 0,
            last_signed: Vec::new(),
        };
        let mut wrong = Signer::new([0xEE; 32], 7);
        let mut verifier = Verifier::new(key);
        verifier.set_clock(clock_timestamp(unix_micros()));
        let mut decoder = FrameDecoder::new();
        decoder.keep_unknown(true);
        let want = [
            Some(Verdict::Valid),
            Some(Verdict::Unsigned),
            Some(Verdict::Valid),
            Some(Verdict::Unsigned),
            Some(Verdict::Valid),
            Some(Verdict::Unsigned),
            None,
            Some(Verdict::BadSignature),
            Some(Verdict::Replayed),
        ];
        for _round in 0..2 {
            for (k, want) in want.iter().enumerate() {
                let f = st.frame(k, &mut wrong);
                let (mut known, mut unknown) = (Vec::new(), Vec::new());
                decode_datagram(&mut decoder, &f, &mut known);
                decoder.take_unknown_frames(&mut unknown);
                let raws: Vec<Vec<u8>> = known
                    .iter()
                    .map(|f| f.raw.clone())
                    .chain(unknown.into_iter().map(|f| f.raw))
                    .collect();
                match want {
                    None => assert!(raws.is_empty(), "{}: {raws:02x?}", FLOOD_KINDS[k]),
                    Some(v) => {
                        assert_eq!(raws.len(), 1, "{}: {f:02x?}", FLOOD_KINDS[k]);
                        assert_eq!(verifier.check(&raws[0]), *v, "{}", FLOOD_KINDS[k]);
                    }
                }
            }
        }
    }

    #[test]
    fn the_config_asks_for_the_rate_everywhere() {
        let text = config_text(250.0);
        let cfg = crate::config::companion::CompanionConfig::parse(&text, Path::new("bridge.toml")).unwrap();
        assert_eq!(cfg.rate_hz, 250.0);
        assert_eq!(cfg.local_position_hz, 250.0);
    }
}
