//! The bridge's control loop: newest state, step, send, failsafes, logs.
//!
//! It drives a [`Vehicle`] (the seam in `backend`) and knows nothing of the
//! wire: the same loop flies PX4, ArduPilot and the AR.Drone.
//!
//! The control step, a task and a logging thread:
//! - the **tick** steps the controller. Its hot path runs where a state is
//!   received: the vehicle hands each new state to the tick's state hook
//!   ([`Vehicle::set_state_hook`]; MAVLink: on the link's receive thread),
//!   which steps and writes the setpoint right there, with no channel or
//!   task wake-up in between; a state is answered when it arrives
//!   ([`Schedule`] only decimates a stream faster than `rate_hz`). Its
//!   async side (a task) runs the timer, which covers missing states only,
//!   so that stale telemetry is noticed and zero velocity (the vehicle's
//!   hover) goes out at once, and stops the setpoints on a mode change.
//!   A vehicle without the hook (the AR.Drone) has its states stepped by
//!   that task from the telemetry watch. Both sides share the tick behind
//!   a mutex; commands go out through the vehicle's non-blocking path.
//! - the **sequencer** walks the flight (wait, stream, mode, arm, climb,
//!   mission, land, disarm) with async commands, and tells the tick what to
//!   send through a watch of [`Phase`]; the tick reports back through events.
//! - the **logger** thread owns `log.csv` and the `.tlog`, fed by a channel,
//!   so no file write ever happens on the tick or in the receive path.

pub mod control;
pub mod display;
pub mod events;
pub mod gcs;
pub mod mission;
pub mod segments;
pub mod signing;

use crate::backend::{BackendError, Command, FrameTap, ReadyOptions, StatusWatch, TakeoffStyle, Telemetry, Vehicle};
use crate::bridge::mission::{Mission, MissionEnd, PlacedMission};
use crate::config::companion::{CompanionConfig, Geofence, StopAction};
use crate::core::control::{Controller, ControllerCase, ControllerConfig, StepFlags};
use crate::core::frames::{body_to_world, world_to_body, Vec4};
use crate::core::model::Xi;
use crate::core::trajectory::{Reference, Trajectory};
use crate::log::timing::TimingSamples;
use crate::log::tlog::{unix_micros_now, TlogWriter};
use crate::log::{CsvLog, LatencyStats, LogRow, Metrics, RunSummary, Summary};
use display::{DisplaySlot, FlightDisplay};
use events::{EventKind, EventLog};
use std::io;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};

/// Why a flight could not run.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error(transparent)]
    Backend(#[from] BackendError),
    #[error("{what} {path}: {source}")]
    Io {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("the control loop stopped unexpectedly")]
    TickGone,
    #[error("{path} holds a previous run ({found}); give another --out or --overwrite")]
    PreviousRun { path: PathBuf, found: String },
}

/// The files a flight writes into its run directory.
pub const RUN_FILES: [&str; 5] = ["log.csv", "flight.tlog", "summary.json", "xi.json", "events.jsonl"];

/// How often the logger flushes `log.csv` and `flight.tlog` to the file
/// system: a crash or SIGKILL loses at most this much of a flight's logs
/// (plus the rows of the current 20 ms poll).
pub const FLUSH_INTERVAL: Duration = Duration::from_secs(1);

/// A flight's output directory. Nothing is created until the flight has
/// something to write; a directory holding a previous run is refused
/// unless `overwrite`, and then that run's files are removed only when the
/// new flight writes its first file, so an aborted start destroys nothing.
#[derive(Debug)]
pub struct RunDir {
    path: PathBuf,
    overwrite: bool,
    cleared: std::sync::Mutex<bool>,
}

impl RunDir {
    pub fn new(path: &Path, overwrite: bool) -> Result<RunDir, RuntimeError> {
        let found: Vec<&str> = RUN_FILES.iter().copied().filter(|f| path.join(f).exists()).collect();
        if !found.is_empty() && !overwrite {
            return Err(RuntimeError::PreviousRun {
                path: path.to_path_buf(),
                found: found.join(", "),
            });
        }
        if path.exists() && !path.is_dir() {
            return Err(RuntimeError::Io {
                what: "use as a run directory",
                path: path.to_path_buf(),
                source: io::Error::new(io::ErrorKind::AlreadyExists, "not a directory"),
            });
        }
        Ok(RunDir {
            path: path.to_path_buf(),
            overwrite,
            cleared: std::sync::Mutex::new(false),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The path of `name`, with the directory created (and, the first time,
    /// a previous run's files removed when overwriting).
    pub fn file(&self, name: &str) -> io::Result<PathBuf> {
        let mut cleared = self.cleared.lock().unwrap_or_else(|p| p.into_inner());
        if !*cleared {
            std::fs::create_dir_all(&self.path)?;
            if self.overwrite {
                for f in RUN_FILES {
                    match std::fs::remove_file(self.path.join(f)) {
                        Err(e) if e.kind() != io::ErrorKind::NotFound => return Err(e),
                        _ => {}
                    }
                }
            }
            *cleared = true;
        }
        Ok(self.path.join(name))
    }
}

fn io_err<'a>(what: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> RuntimeError + 'a {
    move |source| RuntimeError::Io {
        what,
        path: path.to_path_buf(),
        source,
    }
}

// ---------------------------------------------------------------- pure parts

/// When to step. A state is answered when it arrives (the controller takes
/// its dt from the samples' own clock), unless the stream runs faster than
/// the control rate: then a credit of steps, earned at `rate_hz` and held
/// up to [`Schedule::BURST`], decimates it. An early state under jitter is
/// answered from the credit, never deferred. The timer covers missing
/// states only: it fires 1.5 periods after the last step, then every period.
#[derive(Debug, Clone, Copy)]
pub struct Schedule {
    period: Duration,
    /// Steps the rate allows now (in steps; may dip to `1 - SLACK - 1`).
    credit: f64,
    credited_at: Instant,
    deadline: Instant,
}

impl Schedule {
    /// Steps the credit holds at most: a jittered stream at the control
    /// rate keeps it full and every state is answered while the jitter stays
    /// under about three quarters of a period.
    pub const BURST: f64 = 2.0;
    /// A state is answered with this much credit short of a whole step.
    const SLACK: f64 = 0.5;

    pub fn new(rate_hz: f64, now: Instant) -> Schedule {
        let period = Duration::from_secs_f64(1.0 / rate_hz);
        Schedule {
            period,
            credit: 1.0,
            credited_at: now,
            deadline: now + period / 2,
        }
    }

    fn earn(&mut self, now: Instant) {
        let earned = now.saturating_duration_since(self.credited_at).as_secs_f64() / self.period.as_secs_f64();
        self.credit = (self.credit + earned).min(Self::BURST);
        self.credited_at = self.credited_at.max(now);
    }

    /// A new state arrived at `now`: step?
    pub fn on_state(&mut self, now: Instant) -> bool {
        self.earn(now);
        if self.credit < 1.0 - Self::SLACK {
            return false;
        }
        self.credit -= 1.0;
        self.deadline = now + self.period + self.period / 2;
        true
    }

    /// The timer fired at `now` (no state for 1.5 periods): always step.
    /// It takes no credit: a state arriving just after is answered too.
    pub fn on_timer(&mut self, now: Instant) {
        self.earn(now);
        self.deadline = now + self.period;
    }

    /// When the timer should fire if no state comes.
    pub fn deadline(&self) -> Instant {
        self.deadline
    }
}

/// Clamp a world (ENU) velocity command `v` so that the predicted position
/// `p + v_meas * brake_s + v * lookahead_s` stays in the box: the braking
/// term is how far the vehicle still travels while its velocity loop
/// follows the new setpoint, without it a fast vehicle overshoots the wall
/// by tens of centimetres. Outside the box the command points back in.
/// Returns whether it changed.
pub fn geofence_clamp(fence: &Geofence, p: &Vec4, v_meas: &Vec4, v: &mut Vec4) -> bool {
    let mut changed = false;
    let l = fence.lookahead_s;
    for i in 0..3 {
        let coast = p[i] + v_meas[i] * fence.brake_s;
        let hi = (fence.max[i] - coast) / l;
        let lo = (fence.min[i] - coast) / l;
        let c = v[i].clamp(lo.min(hi), hi.max(lo));
        if c != v[i] {
            v[i] = c;
            changed = true;
        }
    }
    changed
}

pub use crate::backend::SetpointExtras;

/// The setpoint itself when every value is finite, else zero velocity
/// (and `false`): no NaN or Inf ever reaches the autopilot.
pub fn finite_or_zero(v: [f64; 3], yaw_rate: f64) -> ([f64; 3], f64, bool) {
    if v.iter().all(|x| x.is_finite()) && yaw_rate.is_finite() {
        (v, yaw_rate, true)
    } else {
        ([0.0; 3], 0.0, false)
    }
}

// ---------------------------------------------------------------- logging

enum LogMsg {
    Frame(u64, Vec<u8>),
    Row(LogRow),
    Flush,
    Close,
}

/// The logging thread: `log.csv` and the `.tlog`, each created with its
/// first record, flushed every [`FLUSH_INTERVAL`], on request and at the end.
struct Logger {
    tx: std::sync::mpsc::Sender<LogMsg>,
    thread: Option<std::thread::JoinHandle<io::Result<u64>>>,
}

/// A log file opened with its first record.
struct Lazy<W> {
    name: &'static str,
    open: fn(&Path) -> io::Result<W>,
    file: Option<W>,
}

impl<W> Lazy<W> {
    fn get(&mut self, dir: &RunDir) -> io::Result<&mut W> {
        if self.file.is_none() {
            let path = dir.file(self.name)?;
            self.file = Some((self.open)(&path).map_err(|e| io::Error::new(e.kind(), format!("create {}: {e}", path.display())))?);
        }
        Ok(self.file.as_mut().expect("just opened"))
    }
}

impl Logger {
    /// `live`: the flight's display, offered every row from this thread.
    fn start(dir: Arc<RunDir>, live: DisplaySlot) -> Result<Logger, RuntimeError> {
        let mut csv = Lazy {
            name: "log.csv",
            open: CsvLog::create,
            file: None,
        };
        let mut tlog = Lazy {
            name: "flight.tlog",
            open: TlogWriter::create,
            file: None,
        };
        let spawn_path = dir.path().to_path_buf();
        let (tx, rx) = std::sync::mpsc::channel::<LogMsg>();
        let thread = std::thread::Builder::new()
            .name("flight-log".into())
            .spawn(move || -> io::Result<u64> {
                let mut first_error: Option<io::Error> = None;
                let mut keep = |r: io::Result<()>| {
                    if let Err(e) = r {
                        if first_error.is_none() {
                            tracing::error!(error = %e, "flight log write failed");
                            first_error = Some(e);
                        }
                    }
                };
                // Polled, not blocking: a sender never has to wake this
                // thread (a futex call per frame on the control path).
                let mut last_flush = Instant::now();
                let flush = |csv: &mut Lazy<CsvLog>, tlog: &mut Lazy<TlogWriter>| -> [io::Result<()>; 2] {
                    [
                        tlog.file.as_mut().map_or(Ok(()), |f| f.flush()),
                        csv.file.as_mut().map_or(Ok(()), |f| f.flush()),
                    ]
                };
                'run: loop {
                    std::thread::sleep(Duration::from_millis(20));
                    loop {
                        match rx.try_recv() {
                            Ok(LogMsg::Frame(ts, bytes)) => keep(tlog.get(&dir).and_then(|f| f.write(ts, &bytes))),
                            Ok(LogMsg::Row(r)) => {
                                live.offer_row(&r);
                                keep(csv.get(&dir).and_then(|f| f.write(&r)))
                            }
                            Ok(LogMsg::Flush) => flush(&mut csv, &mut tlog).into_iter().for_each(&mut keep),
                            Ok(LogMsg::Close) | Err(std::sync::mpsc::TryRecvError::Disconnected) => break 'run,
                            Err(std::sync::mpsc::TryRecvError::Empty) => break,
                        }
                    }
                    live.poll(Instant::now());
                    if last_flush.elapsed() >= FLUSH_INTERVAL {
                        last_flush = Instant::now();
                        flush(&mut csv, &mut tlog).into_iter().for_each(&mut keep);
                    }
                }
                flush(&mut csv, &mut tlog).into_iter().for_each(&mut keep);
                match first_error {
                    Some(e) => Err(e),
                    None => Ok(tlog.file.as_ref().map_or(0, |f| f.frames())),
                }
            })
            .map_err(io_err("spawn the log thread for", &spawn_path))?;
        Ok(Logger { tx, thread: Some(thread) })
    }

    fn tap(&self) -> FrameTap {
        let tx = self.tx.clone();
        // After Close the thread is gone and late frames (a heartbeat in the
        // last instant) have nowhere to go; that is the end of the log.
        Arc::new(move |raw: &[u8]| {
            let _ = tx.send(LogMsg::Frame(unix_micros_now(), raw.to_vec()));
        })
    }

    fn rows(&self) -> std::sync::mpsc::Sender<LogMsg> {
        self.tx.clone()
    }

    fn flush(&self) {
        let _ = self.tx.send(LogMsg::Flush);
    }

    /// Flush and stop; returns the tlog's frame count or the first write error.
    fn close(&mut self, dir: &Path) -> Result<u64, RuntimeError> {
        let _ = self.tx.send(LogMsg::Close);
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| RuntimeError::Io {
                    what: "log thread panicked writing",
                    path: dir.to_path_buf(),
                    source: io::Error::other("panic"),
                })?
                .map_err(io_err("write logs in", dir)),
            None => Ok(0),
        }
    }
}

impl Drop for Logger {
    fn drop(&mut self) {
        let _ = self.tx.send(LogMsg::Close);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

// ---------------------------------------------------------------- tick

/// What the tick sends, set by the sequencer.
#[derive(Debug, Clone)]
enum Phase {
    /// Nothing. `guarded`: the autopilot must stay in the control mode.
    Silent { guarded: bool },
    /// Zero velocity (proof of life before OFFBOARD, hover while commanding).
    Zero { guarded: bool },
    /// Kinematic tracking of a transfer segment (not logged), then `settle_s` hover.
    Approach {
        trajectory: Arc<Trajectory>,
        t0: Instant,
        done_after: f64,
    },
    /// The mission with the configured controller case, logged.
    Mission { placed: Arc<PlacedMission>, t0: Instant },
    /// The tick task ends.
    Done,
}

impl Phase {
    /// What the web view shows.
    fn name(&self) -> &'static str {
        match self {
            Phase::Silent { guarded: false } => "waiting",
            Phase::Silent { guarded: true } => "silent",
            Phase::Zero { .. } => "hover",
            Phase::Approach { .. } => "approach",
            Phase::Mission { .. } => "mission",
            Phase::Done => "done",
        }
    }

    fn guarded(&self) -> bool {
        match self {
            Phase::Silent { guarded } | Phase::Zero { guarded } => *guarded,
            Phase::Approach { .. } | Phase::Mission { .. } => true,
            Phase::Done => false,
        }
    }
}

/// What the tick reports.
#[derive(Debug, Clone, PartialEq)]
enum TickEvent {
    ApproachDone,
    MissionDone,
    /// The autopilot left the control mode (or disarmed) by someone else's hand.
    ControlLost(String),
    /// Telemetry stale for longer than `hold_after_s`.
    StaleHold,
}

/// A progress sample for displays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Mission time (s); negative before the mission starts.
    pub t: f64,
    pub duration_s: f64,
    pub e: f64,
    pub xi_hat: [f64; 8],
    pub pose: [f64; 4],
    /// The reference pose at `t` (the pose itself before the mission).
    pub reference: [f64; 4],
}

struct TickResult {
    metrics: Metrics,
    mission_rows: u64,
    latencies_us: Vec<f64>,
    setpoints: u64,
    failsafes: Vec<String>,
    xi_hat: Xi,
    mission_time: f64,
    stale_reactions_ms: Vec<f64>,
    timing: TimingSamples,
}

/// How often the tick reports live timing on the timeline.
const TIMING_EVERY: Duration = Duration::from_secs(5);

struct Tick {
    timeline: EventLog,
    timing: TimingSamples,
    last_timing: Instant,
    vehicle: Arc<Vehicle>,
    status: StatusWatch,
    cfg: CompanionConfig,
    controller: Controller,
    approach: Controller,
    phase: watch::Receiver<Phase>,
    events: mpsc::UnboundedSender<TickEvent>,
    rows: std::sync::mpsc::Sender<LogMsg>,
    progress: watch::Sender<Option<Progress>>,
    metrics: Metrics,
    latencies_us: Vec<f64>,
    setpoints: u64,
    failsafes: Vec<String>,
    stopped: bool,
    stale_since: Option<Instant>,
    stale_hold_sent: bool,
    last_seq: u64,
    last_mission_step: Option<Instant>,
    /// The mission's clock: the phase's start, the vehicle's `time_boot_ms`
    /// at the first state of the phase and the wall time then (s).
    mission_clock: Option<(Instant, u32, f64)>,
    /// This step's log row and progress sample, written after the setpoint.
    pending: Option<(LogRow, Progress)>,
    last_sample_ms: Option<u32>,
    last_sample_seq: u64,
    mission_time: f64,
    approach_done_sent: bool,
    mission_done_sent: bool,
    /// The geofence in the local frame, once home is known.
    fence: Arc<OnceLock<Geofence>>,
    /// Setpoints written and whether the last was zero velocity (the
    /// sequencer waits for a zero one before it changes mode).
    zeros_sent: watch::Sender<(u64, bool)>,
    geofence_reported: bool,
    non_finite_reported: bool,
    send_error_reported: bool,
    stale_reactions_ms: Vec<f64>,
    /// Foreign mode commands seen before the guard began.
    foreign_seen: u64,
    /// Mission steps logged.
    mission_rows: u64,
    /// The mission's timeline and a ground station's overrides (`bridge::control`).
    cursor: control::TimelineCursor,
    flight_control: Option<control::FlightControl>,
    announce: Option<control::Announce>,
    schedule: Schedule,
    /// The source clock of the last state the hot path answered.
    last_answered_ms: Option<u32>,
}

impl Tick {
    fn failsafe(&mut self, what: String) {
        tracing::warn!("failsafe: {what}");
        self.failsafes.push(what);
    }

    /// Whether the autopilot is still ours to command; when a guarded phase
    /// finds it is not (a HEARTBEAT or CURRENT_MODE with another mode, a
    /// disarm, an accepted mode command from someone else), stop at once
    /// and never take it back.
    fn still_ours(&mut self, phase: &Phase) -> bool {
        let status = self.status.current();
        if !phase.guarded() {
            self.foreign_seen = status.foreign_mode_commands;
            return true;
        }
        let foreign = status.foreign_mode_commands > self.foreign_seen;
        if !foreign && status.in_control && status.armed {
            return true;
        }
        self.stopped = true;
        let why = if foreign {
            format!(
                "mode command from the pilot or ground station ({})",
                status.foreign_mode_command.as_deref().unwrap_or("?")
            )
        } else if status.armed {
            format!("mode switched to {} by the pilot or ground station", status.mode)
        } else {
            "vehicle disarmed by the pilot or ground station".to_string()
        };
        self.failsafe(format!("control_lost: {why}"));
        self.timeline.emit(EventKind::PilotTakeover { why: why.clone() });
        let _ = self.events.send(TickEvent::ControlLost(why));
        false
    }

    fn step(&mut self, now: Instant, telemetry: Option<Telemetry>) {
        let phase = self.phase.borrow().clone();
        if self.stopped || matches!(phase, Phase::Done) {
            return;
        }
        if !self.still_ours(&phase) {
            return;
        }
        if let Phase::Silent { .. } = phase {
            return;
        }
        let Some(tel) = telemetry else { return };
        let fresh = tel.seq != self.last_seq;
        self.last_seq = tel.seq;
        let age = now.saturating_duration_since(tel.arrival);
        if age > self.cfg.stale {
            let since = *self.stale_since.get_or_insert_with(|| {
                // Reaction time: from the moment the state became stale to now.
                let reaction = age.saturating_sub(self.cfg.stale).as_secs_f64() * 1e3;
                self.stale_reactions_ms.push(reaction);
                now
            });
            if since == now {
                self.failsafe(format!(
                    "telemetry_stale: no state for {:.0} ms; zero velocity, adaptation frozen",
                    age.as_secs_f64() * 1e3
                ));
                self.timeline.emit(EventKind::Failsafe {
                    cause: format!(
                        "telemetry stale: no state for {:.0} ms (stale_ms {:.0})",
                        age.as_secs_f64() * 1e3,
                        self.cfg.stale.as_secs_f64() * 1e3
                    ),
                    reaction: "zero velocity, adaptation frozen".into(),
                    reaction_ms: self.stale_reactions_ms.last().copied(),
                });
            }
            if !self.stale_hold_sent && now.saturating_duration_since(since) >= self.cfg.hold_after {
                self.stale_hold_sent = true;
                let _ = self.events.send(TickEvent::StaleHold);
            }
            self.controller.reset_derivative();
            self.approach.reset_derivative();
            // Time still passes for the mission clock; the loss of it is the failsafe's cost.
            self.last_mission_step = None;
            self.last_sample_ms = None;
            // Exactly zero: the fence must not steer by a position that old.
            self.send_velocity(Vec4::zeros(), SetpointExtras::default(), &tel, false, false);
            return;
        }
        if let Some(since) = self.stale_since.take() {
            tracing::info!("telemetry back");
            let stale_ms = (now.saturating_duration_since(since) + self.cfg.stale).as_secs_f64() * 1e3;
            self.timeline.emit(EventKind::TelemetryBack { stale_ms });
        }
        self.timing.on_state_used(age.as_secs_f64() * 1e3);
        if now.saturating_duration_since(self.last_timing) >= TIMING_EVERY {
            self.last_timing = now;
            if let Some(live) = self.timing.window(self.vehicle.link_rtt_ms().last().copied()) {
                self.timeline.emit(live.into());
            }
        }
        let mut extras = SetpointExtras::default();
        let v_body = match &phase {
            Phase::Zero { .. } => Vec4::zeros(),
            Phase::Approach {
                trajectory,
                t0,
                done_after,
            } => {
                let t = now.saturating_duration_since(*t0).as_secs_f64();
                if t >= *done_after && !self.approach_done_sent {
                    self.approach_done_sent = true;
                    let _ = self.events.send(TickEvent::ApproachDone);
                }
                let reference = trajectory.sample(t);
                // The transfer treats the autopilot as a velocity follower:
                // u_k is the velocity (m/s) itself, within the full scale.
                let (u_k, err) = self.approach.kinematic(&tel.state, &reference);
                let _ = self.progress.send(Some(Progress {
                    t: -1.0,
                    duration_s: 0.0,
                    e: err.norm(),
                    xi_hat: (*self.controller.xi_hat()).into(),
                    pose: tel.state.pose.into(),
                    reference: reference.pose.into(),
                }));
                Vec4::from_fn(|i, _| u_k[i].clamp(-self.cfg.scale[i], self.cfg.scale[i]))
            }
            Phase::Mission { placed, t0 } => {
                let (v, x) = self.mission_step(now, placed, *t0, &tel);
                extras = x;
                v
            }
            Phase::Silent { .. } | Phase::Done => return,
        };
        self.send_velocity(v_body, extras, &tel, fresh, true);
        if let Some((row, progress)) = self.pending.take() {
            // The logger outlives the tick; a send error means it died, which close() reports.
            let _ = self.rows.send(LogMsg::Row(row));
            let _ = self.progress.send(Some(progress));
        }
    }

    /// Mission time (s) on the vehicle's own clock (its states'
    /// `time_boot_ms`), started at the wall time the phase began. On a real
    /// vehicle the two clocks agree; a simulator that runs slower than real
    /// time under load (PX4 SIH in lockstep, ArduPilot SITL) moves the
    /// reference with its physics instead of ahead of it. A clock that goes
    /// back (an autopilot reboot) restarts from the wall time.
    fn mission_clock_s(&mut self, now: Instant, t0: Instant, tel: &Telemetry) -> f64 {
        let wall = now.saturating_duration_since(t0).as_secs_f64();
        match self.mission_clock {
            Some((start, boot0, base)) if start == t0 => {
                let ms = tel.time_boot_ms.wrapping_sub(boot0);
                let vehicle = base + ms as f64 / 1000.0;
                // A clock that does not run (a stand-in that stamps nothing)
                // or runs at under half or over twice real time is no clock.
                let plausible = (0.5 * wall - 1.0..=2.0 * wall + 1.0).contains(&vehicle);
                if ms < u32::MAX / 2 {
                    return if plausible { vehicle } else { wall };
                }
                self.mission_clock = Some((t0, tel.time_boot_ms, wall));
                wall
            }
            _ => {
                self.mission_clock = Some((t0, tel.time_boot_ms, wall));
                wall
            }
        }
    }

    fn mission_step(&mut self, now: Instant, placed: &PlacedMission, t0: Instant, tel: &Telemetry) -> (Vec4, SetpointExtras) {
        let period = 1.0 / self.cfg.rate_hz;
        // dt between the samples themselves (the autopilot's clock) when the
        // state is new: the wall-clock gap between ticks carries the network's
        // jitter, which the backward difference of u_k would turn into noise.
        let sample_dt = match self.last_sample_ms {
            Some(prev) if tel.seq != self.last_sample_seq => Some(tel.time_boot_ms.wrapping_sub(prev) as f64 / 1000.0),
            _ => None,
        };
        let dt = match (sample_dt, self.last_mission_step) {
            (Some(d), _) if (0.25 * period..=4.0 * period).contains(&d) => d,
            (_, Some(prev)) => now.saturating_duration_since(prev).as_secs_f64().clamp(0.25 * period, 4.0 * period),
            (_, None) => period,
        };
        self.last_mission_step = Some(now);
        self.last_sample_ms = Some(tel.time_boot_ms);
        self.last_sample_seq = tel.seq;
        let t = self.mission_clock_s(now, t0, tel);
        self.mission_time = t.min(placed.duration_s);
        let reference: Reference = placed.sample(t.min(placed.duration_s));
        let speed_limit = self.cursor.apply(
            t,
            placed.timeline.as_deref(),
            self.cfg.case,
            &mut self.controller,
            self.flight_control.as_ref(),
            self.announce.as_ref(),
        );
        let flags = StepFlags {
            stale: false,
            state_age_s: now.saturating_duration_since(tel.arrival).as_secs_f64(),
        };
        let out = self.controller.step(dt, &tel.state, &reference, flags);
        let xi = *self.controller.xi_hat();
        if t <= placed.duration_s {
            self.metrics.push(t, out.error_norm);
            self.mission_rows += 1;
            let row = LogRow {
                t,
                pose: tel.state.pose,
                reference: reference.pose,
                vel_body: tel.state.vel_body,
                u: out.u,
                xi,
                e: out.error_norm,
            };
            // Logged after the setpoint is on the wire (see `step`).
            self.pending = Some((
                row,
                Progress {
                    t,
                    duration_s: placed.duration_s,
                    e: out.error_norm,
                    xi_hat: xi.into(),
                    pose: tel.state.pose.into(),
                    reference: reference.pose.into(),
                },
            ));
        } else if !self.mission_done_sent {
            self.mission_done_sent = true;
            let _ = self.events.send(TickEvent::MissionDone);
        }
        let psi = tel.state.pose[3];
        let u_body = out.u_body(psi);
        let extras = SetpointExtras {
            acc_world: out.acc_ff,
            position: out.position,
        };
        let mut v = Vec4::from_fn(|i, _| u_body[i] * self.cfg.scale[i]);
        if let Some(max) = speed_limit {
            // The segment's limit, on the horizontal speed (the same in body and world frames).
            let mut xy = [v[0], v[1]];
            if control::limit_horizontal_speed(&mut xy, max) {
                v[0] = xy[0];
                v[1] = xy[1];
            }
        }
        (v, extras)
    }

    /// Geofence (when `fence`), finiteness, frame change, encode, write.
    fn send_velocity(&mut self, mut v_body: Vec4, mut extras: SetpointExtras, tel: &Telemetry, fresh: bool, fence: bool) {
        let psi = tel.state.pose[3];
        if let Some(fence) = self.fence.get().copied().filter(|_| fence) {
            let mut v_world = body_to_world(psi, &v_body);
            let v_meas = body_to_world(psi, &tel.state.vel_body);
            let target_outside = extras
                .position
                .is_some_and(|p| (0..3).any(|i| !(fence.min[i]..=fence.max[i]).contains(&p[i])));
            if geofence_clamp(&fence, &tel.state.pose, &v_meas, &mut v_world) || target_outside {
                v_body = world_to_body(psi, &v_world);
                // The fence steers by velocity alone: no position target or
                // feed-forward may pull the vehicle past it.
                extras = SetpointExtras::default();
                if !self.geofence_reported {
                    self.geofence_reported = true;
                    self.failsafe("geofence: velocity clamped to keep the predicted position inside the box".into());
                    self.timeline.emit(EventKind::Failsafe {
                        cause: "geofence: the predicted position would leave the box".into(),
                        reaction: "velocity clamped (reported once)".into(),
                        reaction_ms: None,
                    });
                }
            }
        }
        let (v, yaw_rate, finite) = finite_or_zero([v_body[0], v_body[1], v_body[2]], v_body[3]);
        if !finite {
            extras = SetpointExtras::default();
            if !self.non_finite_reported {
                self.non_finite_reported = true;
                self.failsafe("non_finite_command: zero velocity sent instead".into());
                self.timeline.emit(EventKind::Failsafe {
                    cause: "non-finite command from the controller".into(),
                    reaction: "zero velocity sent instead (reported once)".into(),
                    reaction_ms: None,
                });
            }
        }
        let cmd = Command {
            v_body: Vec4::new(v[0], v[1], v[2], yaw_rate),
            extras,
            psi,
            time_boot_ms: tel.time_boot_ms,
        };
        let zero = v == [0.0; 3] && yaw_rate == 0.0;
        // Zero velocity is the vehicle's hold: the AR.Drone's own hover.
        let sent = if zero && extras == SetpointExtras::default() {
            self.vehicle.send_hover(psi, tel.time_boot_ms)
        } else {
            self.vehicle.send_command(&cmd)
        };
        match sent {
            Ok(Some(at)) => {
                self.setpoints += 1;
                self.timing.on_send(at);
                self.zeros_sent.send_modify(|(n, last_zero)| {
                    *n += 1;
                    *last_zero = zero;
                });
                if fresh {
                    self.latencies_us
                        .push(at.saturating_duration_since(tel.arrival).as_secs_f64() * 1e6);
                }
            }
            Ok(None) => {}
            Err(e) => {
                if !self.send_error_reported {
                    self.send_error_reported = true;
                    tracing::warn!(error = %e, "setpoint not sent (reported once; counted in the link stats)");
                }
            }
        }
    }

    /// The hot path: a new state, handed over by the receive path itself
    /// (the link's receive thread), stepped and answered right here.
    fn on_state_received(&mut self, tel: Telemetry) {
        // The same sample again (a duplicated datagram) has nothing new to answer.
        if self.last_answered_ms == Some(tel.time_boot_ms) {
            return;
        }
        let now = crate::clock::now();
        if self.schedule.on_state(now) {
            self.last_answered_ms = Some(tel.time_boot_ms);
            self.step(now, Some(tel));
        }
    }

    fn finish(&mut self) -> TickResult {
        TickResult {
            mission_rows: self.mission_rows,
            metrics: std::mem::replace(&mut self.metrics, Metrics::with_capacity(0)),
            latencies_us: std::mem::take(&mut self.latencies_us),
            setpoints: self.setpoints,
            failsafes: std::mem::take(&mut self.failsafes),
            xi_hat: *self.controller.xi_hat(),
            mission_time: self.mission_time,
            stale_reactions_ms: std::mem::take(&mut self.stale_reactions_ms),
            timing: std::mem::take(&mut self.timing),
        }
    }

    /// The loop's async side: the timer (missing states), phase and mode
    /// changes. New states are stepped where they are received when the
    /// vehicle takes a state hook (MAVLink); otherwise (AR.Drone) this
    /// task wakes on the telemetry watch and steps them.
    async fn run(self) -> TickResult {
        fn lock(t: &std::sync::Mutex<Tick>) -> std::sync::MutexGuard<'_, Tick> {
            t.lock().unwrap_or_else(|p| p.into_inner())
        }
        let vehicle = self.vehicle.clone();
        let mut telemetry = vehicle.telemetry();
        let mut phase = self.phase.clone();
        let mut status = vehicle.status();
        let tick = Arc::new(std::sync::Mutex::new(self));
        let hot = {
            let tick = tick.clone();
            vehicle.set_state_hook(Some(Box::new(move |t: &Telemetry| {
                tick.lock().unwrap_or_else(|p| p.into_inner()).on_state_received(*t)
            })))
        };
        loop {
            if matches!(*phase.borrow_and_update(), Phase::Done) {
                break;
            }
            let deadline = tokio::time::Instant::from_std(lock(&tick).schedule.deadline());
            tokio::select! {
                biased;
                r = telemetry.changed(), if !hot => {
                    if r.is_err() {
                        break;
                    }
                    let now = crate::clock::now();
                    let mut k = lock(&tick);
                    if k.schedule.on_state(now) {
                        let t = *telemetry.borrow_and_update();
                        k.step(now, t);
                    }
                }
                _ = tokio::time::sleep_until(deadline) => {
                    let now = crate::clock::now();
                    let mut k = lock(&tick);
                    // The hot path may have stepped meanwhile, moving the deadline on.
                    if now >= k.schedule.deadline() {
                        k.schedule.on_timer(now);
                        let t = *telemetry.borrow_and_update();
                        k.step(now, t);
                    }
                }
                r = phase.changed() => {
                    if r.is_err() {
                        break;
                    }
                }
                // A mode change stops the setpoints now, not at the next tick.
                r = status.changed() => {
                    if r.is_err() {
                        break;
                    }
                    status.mark_seen();
                    let mut k = lock(&tick);
                    let p = k.phase.borrow().clone();
                    if !k.stopped && !matches!(p, Phase::Done) {
                        k.still_ours(&p);
                    }
                }
            }
        }
        if hot {
            // Waits for a step in progress; no state reaches this tick after.
            vehicle.set_state_hook(None);
        }
        let result = lock(&tick).finish();
        result
    }
}

// ---------------------------------------------------------------- flight

/// Rounds of command attempts the hand-over to HOLD or LAND gets.
const STOP_ROUNDS: u32 = 3;

/// How a flight ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// The mission ran to its end and the end behaviour (land/hold) was done.
    Completed,
    /// A failsafe or the operator ended it early (the reason).
    Aborted(String),
}

/// What a flight produced.
#[derive(Debug, Clone)]
pub struct FlightReport {
    pub outcome: Outcome,
    pub summary: RunSummary,
    pub out_dir: PathBuf,
    /// Reaction times (ms) from telemetry going stale to the zero setpoint.
    pub stale_reactions_ms: Vec<f64>,
    pub tlog_frames: u64,
}

/// Where status lines for a human go.
pub type SayFn = Arc<dyn Fn(&str) + Send + Sync>;

/// Options of one flight beyond the config and the mission.
#[derive(Clone, Default)]
pub struct FlightOptions {
    /// The plant's true xi, when known (SITL), for the summary.
    pub xi_true: Option<[f64; 8]>,
    /// React to SIGINT/SIGTERM (zero velocity, stop action, logs flushed).
    pub handle_signals: bool,
    /// Status lines for a human.
    pub say: Option<SayFn>,
    /// A ground station's abort and adaptation switch (`bridge::control`).
    pub control: Option<control::FlightControl>,
    /// Every timeline event on the status lines, timing included (`--verbose`).
    pub verbose_events: bool,
}

/// A connected bridge, ready to fly.
pub struct Bridge {
    cfg: CompanionConfig,
    vehicle: Arc<Vehicle>,
    logger: Logger,
    run_dir: Arc<RunDir>,
    out_dir: PathBuf,
    progress_tx: watch::Sender<Option<Progress>>,
    progress: watch::Receiver<Option<Progress>>,
    live: DisplaySlot,
    timeline: EventLog,
}

/// Show each phase on the display until the flight ends.
async fn follow_phase(mut phase: watch::Receiver<Phase>, live: DisplaySlot) {
    loop {
        let name = phase.borrow_and_update().name();
        live.set_phase(name);
        if phase.changed().await.is_err() {
            break;
        }
    }
}

/// A flight's run directory and its writers, before the vehicle joins.
struct RunStart {
    run_dir: Arc<RunDir>,
    live: DisplaySlot,
    logger: Logger,
}

impl RunStart {
    fn open(out_dir: &Path, overwrite: bool) -> Result<RunStart, RuntimeError> {
        let run_dir = Arc::new(RunDir::new(out_dir, overwrite)?);
        // Shown only once a display attaches (`Bridge::show_on`).
        let live = DisplaySlot::default();
        let logger = Logger::start(run_dir.clone(), live.clone())?;
        Ok(RunStart { run_dir, live, logger })
    }

    fn into_bridge(
        self,
        cfg: CompanionConfig,
        vehicle: Arc<Vehicle>,
        out_dir: &Path,
        progress_tx: watch::Sender<Option<Progress>>,
        progress: watch::Receiver<Option<Progress>>,
    ) -> Result<Bridge, RuntimeError> {
        let timeline = EventLog::start(self.run_dir.clone()).map_err(io_err("start the event log for", out_dir))?;
        Ok(Bridge {
            cfg,
            vehicle,
            logger: self.logger,
            run_dir: self.run_dir,
            out_dir: out_dir.to_path_buf(),
            progress_tx,
            progress,
            live: self.live,
            timeline,
        })
    }
}

impl Bridge {
    /// Open the link (nothing is sent to the autopilot yet besides our
    /// HEARTBEAT); the run directory's files appear with their first
    /// record. A directory holding a previous run is refused unless
    /// `overwrite` (see [`RunDir`]).
    pub async fn connect(cfg: CompanionConfig, out_dir: &Path, overwrite: bool) -> Result<Bridge, RuntimeError> {
        let run = RunStart::open(out_dir, overwrite)?;
        let vehicle = Arc::new(Vehicle::connect(&cfg, run.logger.tap()).await?);
        let (progress_tx, progress) = watch::channel(None);
        run.into_bridge(cfg, vehicle, out_dir, progress_tx, progress)
    }

    /// A bridge for one flight on a vehicle that stays connected between
    /// flights (`quadapt fly` waiting for a ground station's start): the
    /// flight's logger takes over `tap`, its progress goes to `progress`.
    pub fn attach(
        cfg: CompanionConfig,
        vehicle: Arc<Vehicle>,
        tap: &gcs::TapSlot,
        progress_tx: watch::Sender<Option<Progress>>,
        out_dir: &Path,
        overwrite: bool,
    ) -> Result<Bridge, RuntimeError> {
        let run = RunStart::open(out_dir, overwrite)?;
        tap.set(Some(run.logger.tap()));
        let progress = progress_tx.subscribe();
        run.into_bridge(cfg, vehicle, out_dir, progress_tx, progress)
    }

    /// The flight's timeline: subscribe for live events (`events.jsonl` gets them all).
    pub fn events(&self) -> EventLog {
        self.timeline.clone()
    }

    /// Bound local address (UDP in/out, TCP in).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.vehicle.local_addr()
    }

    /// Live progress samples.
    pub fn progress(&self) -> watch::Receiver<Option<Progress>> {
        self.progress.clone()
    }

    /// Show the flight on `display` (the web view) from this call on: the
    /// logged rows, the phase, the status lines. `false` when a display is
    /// already attached (one per flight).
    #[must_use]
    pub fn show_on(&self, display: Arc<dyn FlightDisplay>) -> bool {
        self.live.attach(display)
    }

    /// Fly `mission`; write `summary.json` and `xi.json`; flush the logs.
    pub async fn fly(mut self, mission: Mission, opts: FlightOptions) -> Result<FlightReport, RuntimeError> {
        let say: SayFn = opts.say.clone().unwrap_or_else(|| Arc::new(|s: &str| tracing::info!("{s}")));
        // Status lines are the live view's event timeline too.
        let say: SayFn = {
            let live = self.live.clone();
            Arc::new(move |s: &str| {
                live.status(s);
                say(s)
            })
        };
        {
            let say = say.clone();
            self.timeline
                .print_with(Arc::new(move |s: &str| say(&format!("event: {s}"))), opts.verbose_events);
        }
        let timeline = self.timeline.clone();
        let (phase_tx, phase_rx) = watch::channel(Phase::Silent { guarded: false });
        let phase_follower = tokio::spawn(follow_phase(phase_rx.clone(), self.live.clone()));
        let (events_tx, mut events) = mpsc::unbounded_channel();
        let fence = Arc::new(OnceLock::new());
        let (zeros_tx, zeros_rx) = watch::channel((0u64, false));
        let mut approach_cfg: ControllerConfig = self.cfg.controller;
        approach_cfg.case = ControllerCase::Kinematic;
        let tick = Tick {
            timeline: timeline.clone(),
            timing: TimingSamples::default(),
            last_timing: crate::clock::now(),
            vehicle: self.vehicle.clone(),
            status: self.vehicle.status(),
            cfg: self.cfg.clone(),
            // On an autopilot u is always a velocity setpoint of full scale
            // `scale`; the AR.Drone takes the paper's u itself.
            controller: Controller::new(ControllerConfig {
                velocity_scale: if self.vehicle.command_is_velocity() {
                    Some(self.cfg.scale)
                } else {
                    self.cfg.controller.velocity_scale
                },
                ..self.cfg.controller
            }),
            approach: Controller::new(approach_cfg),
            phase: phase_rx,
            events: events_tx,
            rows: self.logger.rows(),
            progress: self.progress_tx.clone(),
            metrics: Metrics::with_capacity((mission.duration_s * self.cfg.rate_hz) as usize + 16),
            latencies_us: Vec::with_capacity((mission.duration_s * self.cfg.rate_hz * 1.5) as usize + 16),
            setpoints: 0,
            failsafes: Vec::new(),
            stopped: false,
            stale_since: None,
            stale_hold_sent: false,
            last_seq: 0,
            last_mission_step: None,
            mission_clock: None,
            pending: None,
            last_sample_ms: None,
            last_sample_seq: 0,
            mission_time: 0.0,
            approach_done_sent: false,
            mission_done_sent: false,
            fence: fence.clone(),
            zeros_sent: zeros_tx,
            geofence_reported: false,
            non_finite_reported: false,
            send_error_reported: false,
            stale_reactions_ms: Vec::new(),
            foreign_seen: 0,
            mission_rows: 0,
            cursor: control::TimelineCursor::default(),
            flight_control: opts.control.clone(),
            announce: opts.say.clone(),
            schedule: Schedule::new(self.cfg.rate_hz, crate::clock::now()),
            last_answered_ms: None,
        };
        let tick = tokio::spawn(tick.run());

        let seq = Sequencer {
            cfg: &self.cfg,
            vehicle: &self.vehicle,
            phase: &phase_tx,
            say: &*say,
            fence: &fence,
            zeros: zeros_rx,
            timeline: &timeline,
        };
        let ending = {
            let flight = seq.run(&mission, &mut events);
            tokio::pin!(flight);
            let mut abort = opts.control.as_ref().map(|c| c.abort.clone());
            let aborted = async {
                match abort.as_mut() {
                    Some(a) => {
                        if a.wait_for(|on| *on).await.is_err() {
                            std::future::pending::<()>().await
                        }
                    }
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                r = &mut flight => r,
                s = shutdown_signal(opts.handle_signals) => Ok(Ending::Signal(s)),
                _ = aborted => Ok(Ending::Abort),
            }
        };
        let mut extra_failsafes = Vec::new();
        let mut failure = None;
        let outcome = match ending {
            Ok(Ending::Completed) => Outcome::Completed,
            Ok(Ending::ControlLost(why)) => {
                say(&format!(
                    "control lost: {why}; the bridge has stopped commanding and will not take it back"
                ));
                Outcome::Aborted(format!("control lost: {why}"))
            }
            Ok(Ending::Abort) => {
                extra_failsafes.push("abort: ground-station command; zero velocity, then hold".into());
                say("abort by command: zero velocity, commanding hold");
                let status = self.vehicle.current_status();
                if status.armed && status.in_control {
                    let _ = phase_tx.send(Phase::Zero { guarded: false });
                    if let Err(e) = seq.stop(StopAction::Hold).await {
                        say(&format!("hold command failed: {e}"));
                        extra_failsafes.push(format!("stop_command_failed: {e}"));
                    }
                }
                Outcome::Aborted("aborted by command".into())
            }
            Ok(Ending::StaleHold) => {
                let action = self.cfg.stale_action;
                extra_failsafes.push(format!(
                    "stale_{}: telemetry stale longer than {:.1} s",
                    action.name(),
                    self.cfg.hold_after.as_secs_f64()
                ));
                say(&format!("telemetry lost: commanding {}", action.name()));
                let asked = crate::clock::now();
                let stopped = seq.stop(action).await;
                timeline.emit(EventKind::Failsafe {
                    cause: format!(
                        "telemetry stale for longer than hold_after_s = {:.1} s",
                        self.cfg.hold_after.as_secs_f64()
                    ),
                    reaction: match &stopped {
                        Ok(()) => format!("{} commanded and confirmed", action.name()),
                        Err(e) => format!("{} command failed: {e}", action.name()),
                    },
                    reaction_ms: Some(crate::clock::since(asked).as_secs_f64() * 1e3),
                });
                if let Err(e) = stopped {
                    say(&format!("{} command failed: {e}", action.name()));
                    extra_failsafes.push(format!("stop_command_failed: {e}"));
                }
                Outcome::Aborted("telemetry stale".into())
            }
            Ok(Ending::Signal(name)) => {
                let action = self.cfg.signal_action;
                extra_failsafes.push(format!("signal: {name}; zero velocity, then {}", action.name()));
                // A start that heard nothing writes nothing (see RunDir).
                if self.vehicle.current_status().heard {
                    timeline.emit(EventKind::Failsafe {
                        cause: format!("operator {name}"),
                        reaction: format!("zero velocity, then {}", action.name()),
                        reaction_ms: None,
                    });
                }
                say(&format!("{name}: zero velocity, commanding {}", action.name()));
                self.logger.flush();
                let status = self.vehicle.current_status();
                if status.armed && status.in_control {
                    // Zero velocity at once (the tick sends it on its next step).
                    let _ = phase_tx.send(Phase::Zero { guarded: false });
                    // A second interrupt while stopping: the operator wants the motors off.
                    let stopped = {
                        let stop = seq.stop(action);
                        tokio::pin!(stop);
                        tokio::select! {
                            r = &mut stop => Some(r),
                            s = shutdown_signal(opts.handle_signals) => {
                                extra_failsafes.push(format!("signal: second {s}; emergency"));
                                say(&format!("second {s}: emergency"));
                                if let Err(e) = self.vehicle.emergency().await {
                                    say(&format!("emergency refused: {e}"));
                                    extra_failsafes.push(format!("emergency_failed: {e}"));
                                }
                                None
                            }
                        }
                    };
                    if let Some(Err(e)) = stopped {
                        say(&format!("{} command failed: {e}", action.name()));
                        extra_failsafes.push(format!("stop_command_failed: {e}"));
                    }
                }
                Outcome::Aborted(format!("interrupted by {name}"))
            }
            Err(e) => {
                if let RuntimeError::Backend(BackendError::Refused { command, result, .. }) = &e {
                    timeline.emit(events::refusal(command, result));
                }
                // Leave the vehicle in a safe mode if we were flying it.
                let status = self.vehicle.current_status();
                if status.armed && status.in_control {
                    let _ = phase_tx.send(Phase::Zero { guarded: false });
                    if let Err(e2) = seq.stop(StopAction::Hold).await {
                        tracing::error!(error = %e2, "hold after a failed flight step");
                    }
                }
                // What was flown is still written (summary, xi) before the error is returned.
                extra_failsafes.push(format!("error: {e}"));
                failure = Some(e);
                Outcome::Aborted("flight step failed".into())
            }
        };
        let _ = phase_tx.send(Phase::Done);
        let result = tick.await.map_err(|_| RuntimeError::TickGone)?;
        let mut failsafes = result.failsafes;
        failsafes.extend(extra_failsafes);
        let metrics_rows = result.mission_rows;
        let metrics = result.metrics.finish(1.0 / self.cfg.rate_hz);
        let xi_final: [f64; 8] = result.xi_hat.into();
        let mut summary = RunSummary::new(
            format!("{}_{}", mission.name, self.cfg.case),
            self.cfg.case.name(),
            mission.omega(),
            result.mission_time,
            self.cfg.rate_hz,
            metrics,
            xi_final,
        );
        let mut lat = result.latencies_us;
        summary.loop_latency_us = LatencyStats::from_samples(&mut lat);
        summary.setpoints_sent = result.setpoints;
        summary.states_received = self.vehicle.states_received();
        summary.failsafes = failsafes;
        summary.xi_true = opts.xi_true;
        summary.timing = Some(result.timing.finish(&self.vehicle.link_rtt_ms()));
        // Nothing to write when the autopilot was never heard: a start
        // aborted while waiting leaves the directory as it was.
        let heard = self.vehicle.current_status().heard || summary.states_received > 0;
        if heard {
            timeline.emit(EventKind::Ended {
                outcome: match &outcome {
                    Outcome::Completed => "completed".into(),
                    Outcome::Aborted(why) => format!("aborted: {why}"),
                },
            });
            let summary_path = self.run_dir.file("summary.json").map_err(io_err("create", &self.out_dir))?;
            Summary {
                runs: vec![summary.clone()],
            }
            .write(&summary_path)
            .map_err(io_err("write", &summary_path))?;
        }
        // Only a flight that adapted has something to teach the next one.
        if adapted(metrics_rows, &self.cfg.controller.xi_init, &xi_final) {
            let xi_path = self.run_dir.file("xi.json").map_err(io_err("create", &self.out_dir))?;
            write_xi(&xi_path, &xi_final).map_err(io_err("write", &xi_path))?;
        }
        let tlog_frames = self.logger.close(&self.out_dir)?;
        phase_follower.abort();
        self.live.set_phase(
            match &outcome {
                Outcome::Completed => "completed".to_string(),
                Outcome::Aborted(why) => format!("aborted: {why}"),
            }
            .as_str(),
        );
        self.live.close();
        timeline.close().map_err(io_err("write events.jsonl in", &self.out_dir))?;
        if let Some(e) = failure {
            return Err(e);
        }
        Ok(FlightReport {
            outcome,
            summary,
            out_dir: self.out_dir.clone(),
            stale_reactions_ms: result.stale_reactions_ms,
            tlog_frames,
        })
    }
}

/// Whether a flight adapted: it logged mission steps and xi_hat moved
/// from where it started (every finite).
pub fn adapted(mission_rows: u64, xi_init: &[f64; 8], xi_final: &[f64; 8]) -> bool {
    mission_rows > 0 && xi_final.iter().all(|x| x.is_finite()) && xi_final != xi_init
}

/// `xi.json`: `{"xi": [8 floats]}`, written atomically (a temporary file
/// in the same directory, synced, then renamed over the old one), so a
/// crash leaves the old file or the new one, never half of either.
pub fn write_xi(path: &Path, xi: &[f64; 8]) -> io::Result<()> {
    use std::io::Write;
    let text = serde_json::json!({ "xi": xi }).to_string();
    let tmp = path.with_extension("json.tmp");
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.write_all(b"\n")?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)
}

/// Read `xi.json` written by [`write_xi`].
pub fn read_xi(path: &Path) -> io::Result<[f64; 8]> {
    #[derive(serde::Deserialize)]
    struct XiFile {
        xi: [f64; 8],
    }
    let text = std::fs::read_to_string(path)?;
    let f: XiFile = serde_json::from_str(&text).map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
    Ok(f.xi)
}

/// Resolves on SIGINT or SIGTERM (never when `enabled` is false).
async fn shutdown_signal(enabled: bool) -> &'static str {
    if !enabled {
        return std::future::pending().await;
    }
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match (signal(SignalKind::interrupt()), signal(SignalKind::terminate())) {
            (Ok(mut int), Ok(mut term)) => tokio::select! {
                _ = int.recv() => "SIGINT",
                _ = term.recv() => "SIGTERM",
            },
            (Err(e), _) | (_, Err(e)) => {
                tracing::error!(error = %e, "cannot install signal handlers; Ctrl-C will kill the bridge");
                std::future::pending().await
            }
        }
    }
    #[cfg(not(unix))]
    {
        match tokio::signal::ctrl_c().await {
            Ok(()) => "Ctrl-C",
            Err(_) => std::future::pending().await,
        }
    }
}

enum Ending {
    Completed,
    /// A ground station's abort command: zero velocity, then hold.
    Abort,
    ControlLost(String),
    StaleHold,
    Signal(&'static str),
}

struct Sequencer<'a> {
    cfg: &'a CompanionConfig,
    vehicle: &'a Vehicle,
    phase: &'a watch::Sender<Phase>,
    say: &'a (dyn Fn(&str) + Send + Sync),
    fence: &'a OnceLock<Geofence>,
    zeros: watch::Receiver<(u64, bool)>,
    timeline: &'a EventLog,
}

/// Pause between arm attempts while the vehicle is not ready.
const ARM_RETRY: Duration = Duration::from_secs(1);

/// A failsafe event cut a step of the sequence short.
enum Interrupt {
    Ending(Ending),
    Error(BackendError),
}

impl From<BackendError> for Interrupt {
    fn from(e: BackendError) -> Interrupt {
        Interrupt::Error(e)
    }
}

impl Sequencer<'_> {
    fn set_phase(&self, p: Phase) {
        // The tick holds a receiver until the end; a send error means it is gone.
        let _ = self.phase.send(p);
    }

    async fn run(&self, mission: &Mission, events: &mut mpsc::UnboundedReceiver<TickEvent>) -> Result<Ending, RuntimeError> {
        match self.sequence(mission, events).await {
            Ok(()) => Ok(Ending::Completed),
            Err(Interrupt::Ending(e)) => Ok(e),
            Err(Interrupt::Error(e)) => Err(e.into()),
        }
    }

    /// Run `fut` unless a tick event ends the flight first; `want` is the
    /// event that completes it instead (if any).
    async fn guarded<T>(
        &self,
        events: &mut mpsc::UnboundedReceiver<TickEvent>,
        fut: impl std::future::Future<Output = Result<T, BackendError>>,
    ) -> Result<T, Interrupt> {
        tokio::pin!(fut);
        loop {
            tokio::select! {
                r = &mut fut => return r.map_err(Interrupt::Error),
                ev = events.recv() => match ev {
                    Some(TickEvent::ControlLost(why)) => return Err(Interrupt::Ending(Ending::ControlLost(why))),
                    Some(TickEvent::StaleHold) => return Err(Interrupt::Ending(Ending::StaleHold)),
                    Some(other) => tracing::debug!(?other, "event ignored in this step"),
                    None => return Err(Interrupt::Error(BackendError::Closed)),
                }
            }
        }
    }

    /// Arm, asking again every [`ARM_RETRY`] while the vehicle answers "not
    /// yet" (PX4 right after boot: TEMPORARILY_REJECTED until its heading
    /// estimate settles), for at most `flight.arm_timeout_s`. Each new reason
    /// is shown once on the status line and logged as an `arm_waiting` event.
    async fn arm_when_ready(&self) -> Result<(), BackendError> {
        let t0 = crate::clock::now();
        let mut last_reason: Option<String> = None;
        loop {
            match self.vehicle.arm().await {
                Err(BackendError::Refused {
                    command,
                    result,
                    not_ready: true,
                }) if crate::clock::since(t0) < self.cfg.arm_timeout => {
                    let waited_s = crate::clock::since(t0).as_secs_f64();
                    if last_reason.as_deref() != Some(result.as_str()) {
                        (self.say)(&format!(
                            "vehicle not ready to arm ({result}); asking again every {:.0} s for up to {:.0} s",
                            ARM_RETRY.as_secs_f64(),
                            self.cfg.arm_timeout.as_secs_f64()
                        ));
                        self.timeline.emit(EventKind::ArmWaiting {
                            command,
                            reason: result.clone(),
                            waited_s,
                        });
                        last_reason = Some(result);
                    }
                    tokio::time::sleep(ARM_RETRY).await;
                }
                Err(BackendError::Refused {
                    command,
                    result,
                    not_ready: true,
                }) => {
                    return Err(BackendError::Refused {
                        command,
                        result: format!(
                            "{result}; still not ready after {:.0} s (flight.arm_timeout_s)",
                            crate::clock::since(t0).as_secs_f64()
                        ),
                        not_ready: true,
                    })
                }
                other => return other,
            }
        }
    }

    async fn wait_event(&self, events: &mut mpsc::UnboundedReceiver<TickEvent>, want: TickEvent) -> Result<(), Interrupt> {
        loop {
            match events.recv().await {
                Some(e) if e == want => return Ok(()),
                Some(TickEvent::ControlLost(why)) => return Err(Interrupt::Ending(Ending::ControlLost(why))),
                Some(TickEvent::StaleHold) => return Err(Interrupt::Ending(Ending::StaleHold)),
                Some(other) => tracing::debug!(?other, "event ignored while waiting"),
                None => return Err(Interrupt::Error(BackendError::Closed)),
            }
        }
    }

    fn newest(&self) -> Option<Telemetry> {
        *self.vehicle.telemetry().borrow()
    }

    async fn sequence(&self, mission: &Mission, events: &mut mpsc::UnboundedReceiver<TickEvent>) -> Result<(), Interrupt> {
        let say = self.say;
        let ready = ReadyOptions {
            timeout: self.cfg.wait_timeout,
            position_hz: self.cfg.local_position_hz,
            attitude_hz: self.cfg.attitude_hz,
            mode_hz: self.cfg.mode_hz,
        };
        let first = self.vehicle.wait_ready(ready, say).await?;
        let home = first.state.pose;
        let status = self.vehicle.current_status();
        self.timeline.emit(EventKind::LinkUp {
            detail: format!(
                "vehicle heard in mode {}, first state at ({:.2}, {:.2}, {:.2}) m",
                status.mode, home[0], home[1], home[2]
            ),
        });
        let placed = Arc::new(PlacedMission::new(mission, &home));
        if let Some(f) = self.cfg.geofence {
            // The box is written relative to the start point, like the mission.
            let local = Geofence {
                min: std::array::from_fn(|i| f.min[i] + home[i]),
                max: std::array::from_fn(|i| f.max[i] + home[i]),
                lookahead_s: f.lookahead_s,
                brake_s: f.brake_s,
            };
            let _ = self.fence.set(local);
        }
        let start = placed.start_pose();
        say(&format!(
            "home at ({:.2}, {:.2}, {:.2}) m, yaw {:.0} deg; mission start at ({:.2}, {:.2}, {:.2}) m",
            home[0],
            home[1],
            home[2],
            home[3].to_degrees(),
            start[0],
            start[1],
            start[2]
        ));
        let style = self.vehicle.takeoff_style();
        // Proof of life: PX4 refuses OFFBOARD without a recent setpoint stream.
        if style == TakeoffStyle::Setpoints {
            self.set_phase(Phase::Zero { guarded: false });
            self.timeline.emit(EventKind::StreamStarted { rate_hz: self.cfg.rate_hz });
            say(&format!("streaming setpoints for {:.1} s", self.cfg.flight.preflight_stream_s));
            tokio::time::sleep(self.cfg.preflight_stream).await;
        }
        let mode = self.vehicle.take_control().await?;
        say(&format!("mode {mode}"));
        self.timeline.emit(EventKind::ModeConfirmed { mode });
        if self.cfg.flight.arm {
            self.guarded(events, self.arm_when_ready()).await?;
            say("armed");
            self.timeline.emit(EventKind::Armed { by: "the bridge".into() });
        } else if !self.vehicle.current_status().armed {
            say("waiting for the pilot to arm");
            self.vehicle.wait_armed().await?;
            say("armed by the pilot");
            self.timeline.emit(EventKind::Armed { by: "the pilot".into() });
        }
        if style == TakeoffStyle::OwnHover {
            // AR.Drone: its own take-off to its own hover height (the
            // firmware holds it while the take-off bit is set).
            self.set_phase(Phase::Zero { guarded: false });
            say("taking off");
            self.timeline.emit(EventKind::TakeOff {
                height_m: start[2] - home[2],
            });
            self.guarded(events, self.vehicle.take_off(start[2] - home[2])).await?;
            say("hovering");
        }
        if style == TakeoffStyle::ToHeight {
            // ArduPilot: its own take-off; setpoints now would cancel it.
            self.set_phase(Phase::Silent { guarded: true });
            let height = (start[2] - home[2]).max(0.5);
            self.guarded(events, self.vehicle.take_off(height)).await?;
            say(&format!("taking off to {height:.2} m"));
            self.timeline.emit(EventKind::TakeOff { height_m: height });
            let mut telemetry = self.vehicle.telemetry();
            let target = home[2] + 0.9 * height;
            let reached = self.guarded(events, async {
                tokio::time::timeout(
                    Duration::from_secs(30),
                    telemetry.wait_for(|t| t.is_some_and(|t| t.state.pose[2] >= target)),
                )
                .await
                .map_err(|_| BackendError::Timeout {
                    after: Duration::from_secs(30),
                    what: "the take-off height".into(),
                })?
                .map_err(|_| BackendError::Closed)
                .map(|_| ())
            });
            reached.await?;
        }
        // Transfer to the start pose with the kinematic law, then settle.
        let from = self.newest().map(|t| t.state.pose).unwrap_or(home);
        let dist = ((start[0] - from[0]).powi(2) + (start[1] - from[1]).powi(2) + (start[2] - from[2]).powi(2)).sqrt();
        let duration = (dist / self.cfg.flight.approach_speed_mps).max(2.0);
        let segment = Trajectory::Segment {
            from: from.into(),
            to: start.into(),
            duration_s: duration,
        };
        say(&format!("climbing to the start pose ({dist:.2} m in {duration:.1} s)"));
        self.timeline.emit(EventKind::Phase {
            phase: "climb".into(),
            detail: format!("to the start pose, {dist:.2} m in {duration:.1} s"),
        });
        self.set_phase(Phase::Approach {
            trajectory: Arc::new(segment),
            t0: crate::clock::now(),
            done_after: duration + self.cfg.flight.settle_s,
        });
        self.wait_event(events, TickEvent::ApproachDone).await?;
        say(&format!(
            "mission {} ({:.0} s, case {})",
            mission.name, mission.duration_s, self.cfg.case
        ));
        self.set_phase(Phase::Mission {
            placed: placed.clone(),
            t0: crate::clock::now(),
        });
        self.timeline.emit(EventKind::Phase {
            phase: "mission".into(),
            detail: format!("{} ({:.0} s, case {})", mission.name, mission.duration_s, self.cfg.case),
        });
        self.wait_event(events, TickEvent::MissionDone).await?;
        say("mission complete");
        self.timeline.emit(EventKind::Phase {
            phase: "mission_complete".into(),
            detail: mission.name.clone(),
        });
        let action = match mission.end {
            MissionEnd::Land => StopAction::Land,
            MissionEnd::Hold => StopAction::Hold,
        };
        self.set_phase(Phase::Zero { guarded: true });
        self.stop(action).await.map_err(Interrupt::Error)?;
        Ok(())
    }

    /// Hand over to HOLD or LAND (setpoints stop; no mode guard any more);
    /// after LAND wait for touchdown and disarm.
    async fn stop(&self, action: StopAction) -> Result<(), BackendError> {
        let (before, already_zero) = *self.zeros.borrow();
        self.set_phase(Phase::Zero { guarded: false });
        // Zero velocity on the wire before the mode changes. The tick steps
        // at least once per period; without telemetry it cannot, and the
        // mode change must not wait for it.
        let mut zeros = self.zeros.clone();
        let wait = Duration::from_secs_f64(3.0 / self.cfg.rate_hz);
        if !already_zero {
            let _ = tokio::time::timeout(wait, zeros.wait_for(|(n, zero)| *n > before && *zero)).await;
        }
        // The stop is the one command that must get through: over a lossy
        // link a round of attempts may all go unanswered, and the vehicle,
        // without setpoints, would be left to its own failsafe. Zero
        // setpoints keep flowing meanwhile.
        let mut round = 1;
        loop {
            match self.vehicle.request_stop(action).await {
                Err(BackendError::NoAck { .. }) if round < STOP_ROUNDS => {
                    tracing::warn!(round, "the stop command went unanswered; asking again");
                    round += 1;
                }
                r => break r?,
            }
        }
        // Accepted: our setpoints have no say any more.
        self.set_phase(Phase::Silent { guarded: false });
        let mode = self.vehicle.wait_stop(action).await?;
        (self.say)(&format!("mode {mode}"));
        self.timeline.emit(EventKind::Stopping { mode });
        if action == StopAction::Hold {
            return Ok(());
        }
        let landed = self.vehicle.wait_landed(self.cfg.landing_timeout).await?;
        (self.say)("landed");
        self.timeline.emit(EventKind::Landed);
        if landed.armed && self.cfg.flight.disarm_on_ground {
            match self.vehicle.disarm().await {
                Ok(()) => {
                    (self.say)("disarmed");
                    self.timeline.emit(EventKind::Disarmed { by: "the bridge".into() });
                }
                // It may have disarmed itself meanwhile (PX4 COM_DISARM_LAND).
                Err(e) if !self.vehicle.current_status().armed => tracing::debug!(error = %e, "disarm raced the autopilot's own"),
                Err(e) => return Err(e),
            }
        } else if !landed.armed {
            (self.say)("disarmed by the vehicle");
            self.timeline.emit(EventKind::Disarmed { by: "the vehicle".into() });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_steps_at_the_rate_whatever_the_stream_rate() {
        let t0 = Instant::now();
        let ms = |x: u64| t0 + Duration::from_millis(x);
        // 50 Hz stream, 30 Hz control: about 30 steps a second.
        let mut s = Schedule::new(30.0, t0);
        let steps = (0..500u64).filter(|k| s.on_state(ms(k * 20))).count();
        assert!((295..=305).contains(&steps), "{steps}");
        // Equal rates: every state steps.
        let mut s = Schedule::new(30.0, t0);
        let steps = (0..300u64).filter(|k| s.on_state(t0 + Duration::from_micros(k * 33_333))).count();
        assert_eq!(steps, 300);
        // No stream: the timer fires 1.5 periods after the last step, then every period.
        let mut s = Schedule::new(50.0, t0);
        assert!(s.on_state(t0));
        assert_eq!(s.deadline(), ms(30));
        s.on_timer(ms(30));
        assert_eq!(s.deadline(), ms(50));
        // A state just after a timer step is answered too.
        assert!(s.on_state(ms(31)));
        // After a long gap a burst of queued states steps at most BURST times.
        let mut s = Schedule::new(50.0, t0);
        let burst = (0..10u64).filter(|k| s.on_state(ms(5000) + Duration::from_micros(k * 100))).count();
        assert_eq!(burst, Schedule::BURST as usize);
    }

    /// The finding of docs/RELIABILITY.md: with jitter, a state that came
    /// early was deferred to the timer (up to a period late). Every state
    /// of a jittered stream at the control rate is now answered on arrival.
    #[test]
    fn schedule_answers_every_state_of_a_jittered_stream() {
        let t0 = Instant::now();
        for hz in [30.0, 50.0, 250.0] {
            let period_us = 1e6 / hz;
            let mut s = Schedule::new(hz, t0);
            let mut x: u64 = 11;
            let mut answered = 0;
            let n = 5_000u64;
            for k in 0..n {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                // Jitter up to +-0.7 of a period, arrivals kept in order.
                let jitter = ((x % 1_000) as f64 / 1_000.0 - 0.5) * 1.4 * period_us;
                let at = t0 + Duration::from_micros((period_us * (k as f64 + 1.0) + jitter).max(0.0) as u64);
                answered += s.on_state(at) as u64;
            }
            assert_eq!(answered, n, "{hz} Hz");
        }
    }

    fn fence() -> Geofence {
        Geofence {
            min: [-1.0, -1.0, 0.0],
            max: [1.0, 1.0, 2.0],
            lookahead_s: 0.5,
            brake_s: 0.0,
        }
    }

    #[test]
    fn geofence_keeps_the_prediction_inside_and_pushes_back_from_outside() {
        let f = fence();
        // Inside, slow: untouched.
        let still = Vec4::zeros();
        let mut v = Vec4::new(0.5, -0.5, 0.2, 0.3);
        assert!(!geofence_clamp(&f, &Vec4::new(0.0, 0.0, 1.0, 0.0), &still, &mut v));
        // Heading for the wall: clamped so p + v L lands on it.
        let p = Vec4::new(0.8, 0.0, 1.0, 0.0);
        let mut v = Vec4::new(3.0, 0.0, 0.0, 0.3);
        assert!(geofence_clamp(&f, &p, &still, &mut v));
        assert!((p[0] + v[0] * 0.5 - 1.0).abs() < 1e-12);
        assert_eq!(v[3], 0.3, "yaw rate is not fenced");
        // Outside: the velocity points back in.
        let p = Vec4::new(1.5, -2.0, 2.5, 0.0);
        let mut v = Vec4::new(1.0, -1.0, 1.0, 0.0);
        geofence_clamp(&f, &p, &still, &mut v);
        assert!(v[0] < 0.0 && v[1] > 0.0 && v[2] < 0.0, "{v}");
        // Moving fast towards the wall: braking starts before the wall is near.
        let braking = Geofence { brake_s: 0.6, ..f };
        let mut v = Vec4::new(2.0, 0.0, 0.0, 0.0);
        assert!(geofence_clamp(
            &braking,
            &Vec4::new(0.0, 0.0, 1.0, 0.0),
            &Vec4::new(2.0, 0.0, 0.0, 0.0),
            &mut v
        ));
        assert!(v[0] < 0.0, "{v}");
        // Property: for any p inside and any v, the prediction stays inside.
        let mut x: u64 = 7;
        let mut r = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % 10_000) as f64 / 10_000.0
        };
        let f = Geofence { brake_s: 0.6, ..f };
        for _ in 0..10_000 {
            let p = Vec4::new(r() * 2.0 - 1.0, r() * 2.0 - 1.0, r() * 2.0, 0.0);
            let vm = Vec4::new(r() * 6.0 - 3.0, r() * 6.0 - 3.0, r() * 6.0 - 3.0, 0.0);
            let mut v = Vec4::new(r() * 20.0 - 10.0, r() * 20.0 - 10.0, r() * 20.0 - 10.0, 0.0);
            geofence_clamp(&f, &p, &vm, &mut v);
            for i in 0..3 {
                let q = p[i] + vm[i] * 0.6 + v[i] * 0.5;
                assert!(q >= f.min[i] - 1e-9 && q <= f.max[i] + 1e-9);
            }
        }
    }

    #[test]
    fn non_finite_setpoints_become_zero() {
        assert_eq!(finite_or_zero([1.0, -2.0, 0.5], 0.1), ([1.0, -2.0, 0.5], 0.1, true));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(finite_or_zero([1.0, bad, 0.5], 0.1), ([0.0; 3], 0.0, false));
            assert_eq!(finite_or_zero([1.0, 2.0, 0.5], bad), ([0.0; 3], 0.0, false));
        }
    }

    #[test]
    fn xi_json_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("xi.json");
        let xi = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8];
        write_xi(&p, &xi).unwrap();
        assert_eq!(read_xi(&p).unwrap(), xi);
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with("{\"xi\":["), "{text}");
        std::fs::write(&p, "{\"xi\": [1, 2]}").unwrap();
        assert!(read_xi(&p).is_err());
    }
}
