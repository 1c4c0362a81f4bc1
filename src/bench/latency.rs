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
use ::mavlink::{MavHeader, MavlinkVersion};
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
}

impl StandIn {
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
}

/// The bridge's config: the shipped PX4 one at `rate_hz`, streams requested at it.
fn config_text(rate_hz: f64) -> String {
    crate::config::companion::embedded::PX4_SITL
        .replace("\nrate_hz = 30.0", &format!("\nrate_hz = {rate_hz:.1}"))
        .replace("\nlocal_position_hz = 30.0", &format!("\nlocal_position_hz = {rate_hz:.1}"))
        .replace("\nattitude_hz = 60.0", &format!("\nattitude_hz = {rate_hz:.1}"))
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

/// Fly `quadapt fly` against the stand-in and time `samples` states; the
/// bridge's run directory and its stderr (`fly.log`) go into `dir`.
pub fn measure(opts: &LatencyOptions, dir: &Path) -> Result<LatencyRun, LatencyError> {
    std::fs::create_dir_all(dir).map_err(io(format!("create {}", dir.display())))?;
    let cfg_path = dir.join("bridge.toml");
    std::fs::write(&cfg_path, config_text(opts.rate_hz)).map_err(io(format!("write {}", cfg_path.display())))?;
    let socket = UdpSocket::bind("127.0.0.1:0").map_err(io("bind the stand-in autopilot"))?;
    let addr = socket.local_addr().map_err(io("stand-in address"))?;
    let period = Duration::from_secs_f64(1.0 / opts.rate_hz);
    // Long enough for the samples after take-off and climb; stopped early.
    let duration_s = opts.samples as f64 / opts.rate_hz + 30.0;
    let log = std::fs::File::create(dir.join("fly.log")).map_err(io("create fly.log"))?;
    let child = Command::new(&opts.exe)
        .arg("fly")
        .arg("--config")
        .arg(&cfg_path)
        .arg("--connect")
        .arg(format!("udpout:{addr}"))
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
    let mut child = ChildGuard(child);
    let mut s = StandIn {
        socket,
        bridge: None,
        sequence: 0,
        custom_mode: 0,
        armed: false,
        pos: [0.0; 3],
        vel: [0.0; 3],
        boot: Instant::now(),
        decoder: FrameDecoder::new(),
        frames: Vec::new(),
        buf: vec![0u8; 65_536],
    };
    let start = Instant::now();
    let mut next_state = start;
    let mut next_heartbeat = start;
    let mut pending: Vec<Instant> = Vec::new();
    let mut setpoints = Vec::new();
    let mut latencies = Vec::with_capacity(opts.samples);
    let (mut states_sent, mut setpoints_received, mut overtaken) = (0u64, 0u64, 0u64);
    let mut receive_thread = None;
    while latencies.len() < opts.samples {
        if start.elapsed() > opts.timeout {
            return Err(LatencyError::Flight(format!(
                "{} of {} states timed after {:.0} s (see {})",
                latencies.len(),
                opts.samples,
                opts.timeout.as_secs_f64(),
                dir.join("fly.log").display()
            )));
        }
        if let Ok(Some(status)) = child.0.try_wait() {
            return Err(LatencyError::Flight(format!(
                "quadapt fly exited ({status}) after {} of {} states (see {})",
                latencies.len(),
                opts.samples,
                dir.join("fly.log").display()
            )));
        }
        // ATTITUDE half a period before the state, outside the timed window.
        s.receive_until(next_state - period / 2, &mut setpoints)?;
        let yaw = MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: s.boot_ms(),
            ..Default::default()
        });
        s.send(&yaw);
        if Instant::now() >= next_heartbeat {
            next_heartbeat += Duration::from_secs(1);
            s.heartbeat();
        }
        s.receive_until(next_state, &mut setpoints)?;
        let in_control = s.in_control();
        if in_control && receive_thread.is_none() {
            receive_thread = Some(has_thread(child.0.id(), "udp-rx"));
        }
        let answered = setpoints.len();
        if in_control {
            setpoints_received += answered as u64;
            if let Some(&first) = setpoints.first() {
                overtaken += pending.len().saturating_sub(1) as u64;
                latencies.extend(pending.iter().map(|t| (first - *t).as_secs_f64() * 1e6));
                pending.clear();
            }
        } else {
            pending.clear();
        }
        setpoints.clear();
        // The vehicle moves by the last setpoint (NED), one period on.
        let dt = period.as_secs_f32();
        for i in 0..3 {
            s.pos[i] += s.vel[i] * dt;
        }
        // Stamped with its place on the stream's grid, as an autopilot's
        // estimator stamps its samples: distinct even when this thread
        // runs late and sends two in the same millisecond.
        let state = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: next_state.saturating_duration_since(s.boot).as_millis() as u32,
            x: s.pos[0],
            y: s.pos[1],
            z: s.pos[2],
            vx: s.vel[0],
            vy: s.vel[1],
            vz: s.vel[2],
        });
        let sent_at = Instant::now();
        s.send(&state);
        if in_control && s.bridge.is_some() {
            pending.push(sent_at);
            states_sent += 1;
        }
        // Time each state against the setpoints received before the next state.
        s.receive_until(next_state + period / 2, &mut setpoints)?;
        if s.in_control() {
            setpoints_received += setpoints.len() as u64;
            if let Some(&first) = setpoints.first() {
                overtaken += pending.len().saturating_sub(1) as u64;
                latencies.extend(pending.iter().map(|t| (first - *t).as_secs_f64() * 1e6));
                pending.clear();
            }
        }
        setpoints.clear();
        next_state += period;
    }
    latencies.truncate(opts.samples);
    // Ask the bridge to stop (SIGTERM: zero velocity, then HOLD) and keep
    // answering its commands while it does.
    // (kill(1): the crate links no libc binding; the pid is our own
    // child's, not yet waited for.) Killed on drop if it does not stop.
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(child.0.id().to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
    let stop_by = Instant::now() + Duration::from_secs(5);
    while Instant::now() < stop_by {
        if let Ok(Some(_)) = child.0.try_wait() {
            break;
        }
        s.receive_until(Instant::now() + Duration::from_millis(20), &mut setpoints)?;
        setpoints.clear();
    }
    drop(child);
    let mut sorted = latencies.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    Ok(LatencyRun {
        rate_hz: opts.rate_hz,
        samples: sorted.len(),
        states_sent,
        setpoints_received,
        overtaken,
        p50_us: percentile(&sorted, 0.50),
        p99_us: percentile(&sorted, 0.99),
        max_us: sorted.last().copied().unwrap_or(f64::NAN),
        receive_thread: receive_thread.flatten(),
    })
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
    fn the_config_asks_for_the_rate_everywhere() {
        let text = config_text(250.0);
        let cfg = crate::config::companion::CompanionConfig::parse(&text, Path::new("bridge.toml")).unwrap();
        assert_eq!(cfg.rate_hz, 250.0);
        assert_eq!(cfg.local_position_hz, 250.0);
    }
}
