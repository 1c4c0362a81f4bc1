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
//!
//! One concept a file: `tick` (the step and its failsafes), `schedule`
//! (when to step), `safety` (geofence, finiteness), `sequencer` (the
//! flight's steps), `logger`, `run_dir` (the run's files and `xi.json`),
//! `signals`; `mission/` (mission files and their segments), `ground/`
//! (ground stations: routing, commands, signing, a flight's controls);
//! this file wires them into [`Bridge::fly`].

pub mod display;
pub mod events;
mod logger;
pub mod run_dir;
pub mod safety;
pub mod schedule;
mod sequencer;
pub mod settle;
mod signals;
mod tick;

pub use crate::backend::SetpointExtras;
pub use crate::log::xi::{read_xi, write_xi};
pub use crate::mission::Progress;
pub use logger::FLUSH_INTERVAL;
pub use run_dir::{adapted, RunDir, RUN_FILES};
pub use safety::{finite_or_zero, geofence_clamp};
pub use schedule::Schedule;

// The tick and the flight take a ground station's controls as `control`.
use crate::mission::control;

use crate::backend::{BackendError, Vehicle};
use crate::config::companion::{CompanionConfig, StopAction};
use crate::log::{LatencyStats, RunSummary, Summary};
use crate::mission::Mission;
use display::{DisplaySlot, FlightDisplay};
use events::{EventKind, EventLog};
use logger::Logger;
use run_dir::io_err;
use sequencer::{Ending, Sequencer};
use signals::shutdown_signal;
use std::io;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use tick::{Phase, Tick, TickEvent, TickResult, TickWiring};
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

/// How a flight ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// The mission ran to its end and the end behaviour (land/hold) was done.
    Completed,
    /// A failsafe or the operator ended it early (the reason).
    Aborted(String),
}

impl Outcome {
    /// As the `ended` event and the live view say it.
    pub fn describe(&self) -> String {
        match self {
            Outcome::Completed => "completed".into(),
            Outcome::Aborted(why) => format!("aborted: {why}"),
        }
    }
}

/// How the flight was wound down: its outcome, the failsafes the winding
/// down added, and the error to return once the logs are written.
struct WoundDown {
    outcome: Outcome,
    failsafes: Vec<String>,
    failure: Option<RuntimeError>,
}

/// Run the sequence until it ends, a signal arrives or a ground station aborts.
async fn fly_until_ended(
    seq: &Sequencer<'_>,
    mission: &Mission,
    events: &mut mpsc::UnboundedReceiver<TickEvent>,
    opts: &FlightOptions,
) -> Result<Ending, RuntimeError> {
    let flight = seq.run(mission, events);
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
    /// A ground station's abort and adaptation switch (`mission::control`).
    pub control: Option<control::FlightControl>,
    /// Every timeline event on the status lines, timing included (`--verbose`).
    pub verbose_events: bool,
}

/// A connected bridge, ready to fly.
pub struct Bridge {
    cfg: CompanionConfig,
    vehicle: Arc<dyn Vehicle>,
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
        vehicle: Arc<dyn Vehicle>,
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
        let vehicle = crate::backend::connect(&cfg, run.logger.tap()).await?;
        let (progress_tx, progress) = watch::channel(None);
        run.into_bridge(cfg, vehicle, out_dir, progress_tx, progress)
    }

    /// A bridge for one flight on a vehicle that stays connected between
    /// flights (`quadapt fly` waiting for a ground station's start): the
    /// flight's logger takes over `tap`, its progress goes to `progress`.
    pub fn attach(
        cfg: CompanionConfig,
        vehicle: Arc<dyn Vehicle>,
        tap: &crate::ground::TapSlot,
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
        let say = self.status_lines(&opts);
        let timeline = self.timeline.clone();
        let (phase_tx, phase_rx) = watch::channel(Phase::Silent { guarded: false });
        let phase_follower = tokio::spawn(follow_phase(phase_rx.clone(), self.live.clone()));
        let (events_tx, mut events) = mpsc::unbounded_channel();
        let fence = Arc::new(OnceLock::new());
        let (zeros_tx, zeros_rx) = watch::channel((0u64, false));
        let tick = tokio::spawn(
            Tick::new(TickWiring {
                timeline: timeline.clone(),
                vehicle: self.vehicle.clone(),
                cfg: self.cfg.clone(),
                phase: phase_rx,
                events: events_tx,
                rows: self.logger.rows(),
                progress: self.progress_tx.clone(),
                fence: fence.clone(),
                zeros_sent: zeros_tx,
                flight_control: opts.control.clone(),
                announce: opts.say.clone(),
                duration_s: mission.duration_s,
            })
            .run(),
        );
        let seq = Sequencer {
            cfg: &self.cfg,
            vehicle: &*self.vehicle,
            phase: &phase_tx,
            say: &*say,
            fence: &fence,
            zeros: zeros_rx,
            timeline: &timeline,
        };
        let ending = fly_until_ended(&seq, &mission, &mut events, &opts).await;
        let wound = self.wind_down(ending, &seq, &say, &opts).await;
        let _ = phase_tx.send(Phase::Done);
        let result = tick.await.map_err(|_| RuntimeError::TickGone)?;
        let stale_reactions_ms = result.stale_reactions_ms.clone();
        let mission_rows = result.mission_rows;
        let summary = self.summarize(&mission, &opts, result, wound.failsafes);
        self.write_results(&summary, &wound.outcome, mission_rows)?;
        let tlog_frames = self.logger.close(&self.out_dir)?;
        phase_follower.abort();
        self.live.set_phase(&wound.outcome.describe());
        self.live.close();
        timeline.close().map_err(io_err("write events.jsonl in", &self.out_dir))?;
        if let Some(e) = wound.failure {
            return Err(e);
        }
        Ok(FlightReport {
            outcome: wound.outcome,
            summary,
            out_dir: self.out_dir.clone(),
            stale_reactions_ms,
            tlog_frames,
        })
    }

    /// Status lines for a human, mirrored on the live view's timeline; the
    /// timeline's events printed with them (timing only when verbose).
    fn status_lines(&self, opts: &FlightOptions) -> SayFn {
        let say: SayFn = opts.say.clone().unwrap_or_else(|| Arc::new(|s: &str| tracing::info!("{s}")));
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
        say
    }

    /// After the sequence ended: whatever ended it, leave the vehicle safe
    /// (zero velocity, then the configured stop) and say what happened.
    async fn wind_down(&self, ending: Result<Ending, RuntimeError>, seq: &Sequencer<'_>, say: &SayFn, opts: &FlightOptions) -> WoundDown {
        let mut failsafes = Vec::new();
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
                failsafes.push("abort: ground-station command; zero velocity, then hold".into());
                say("abort by command: zero velocity, commanding hold");
                self.hold_if_flying(seq, say, &mut failsafes).await;
                Outcome::Aborted("aborted by command".into())
            }
            Ok(Ending::StaleHold) => {
                self.stop_on_stale(seq, say, &mut failsafes).await;
                match self.rebooted() {
                    Some(why) => {
                        // The silence was a restart: named as one, whether
                        // the tick saw it before it went quiet or not.
                        failsafes.push(format!("autopilot_reboot: {why}; nothing more commanded"));
                        Outcome::Aborted(format!("autopilot rebooted: {why}"))
                    }
                    None => Outcome::Aborted("telemetry stale".into()),
                }
            }
            Ok(Ending::PositionInvalid(why)) => {
                say(&format!(
                    "position invalid: {why}; the bridge has stopped commanding and leaves the vehicle to the autopilot's failsafe"
                ));
                self.after_position_loss(seq, say, &mut failsafes).await;
                Outcome::Aborted(format!("position invalid: {why}"))
            }
            Ok(Ending::Rebooted(why)) => {
                say(&format!(
                    "the autopilot rebooted ({why}): the bridge commands nothing more and will not re-arm"
                ));
                self.logger.flush();
                Outcome::Aborted(format!("autopilot rebooted: {why}"))
            }
            Ok(Ending::Signal(name)) => {
                self.stop_on_signal(name, seq, say, opts, &mut failsafes).await;
                Outcome::Aborted(format!("interrupted by {name}"))
            }
            Err(e) => {
                if let RuntimeError::Backend(BackendError::Refused { command, result, .. }) = &e {
                    self.timeline.emit(events::refusal(command, result));
                }
                // Leave the vehicle in a safe mode if we were flying it.
                let status = self.vehicle.current_status();
                if status.armed && status.in_control {
                    seq.set_phase(Phase::Zero { guarded: false });
                    if let Err(e2) = seq.stop(StopAction::Hold).await {
                        tracing::error!(error = %e2, "hold after a failed flight step");
                    }
                }
                // What was flown is still written (summary, xi) before the error is returned.
                failsafes.push(format!("error: {e}"));
                failure = Some(e);
                Outcome::Aborted("flight step failed".into())
            }
        };
        WoundDown {
            outcome,
            failsafes,
            failure,
        }
    }

    /// Zero velocity, then HOLD, when the bridge is flying the vehicle.
    async fn hold_if_flying(&self, seq: &Sequencer<'_>, say: &SayFn, failsafes: &mut Vec<String>) {
        let status = self.vehicle.current_status();
        if status.armed && status.in_control {
            seq.set_phase(Phase::Zero { guarded: false });
            if let Err(e) = seq.stop(StopAction::Hold).await {
                say(&format!("hold command failed: {e}"));
                failsafes.push(format!("stop_command_failed: {e}"));
            }
        }
    }

    /// A reboot seen on the link, with what showed it.
    fn rebooted(&self) -> Option<String> {
        let s = self.vehicle.current_status();
        (s.reboots > 0).then(|| s.last_reboot.unwrap_or_else(|| "reboot".into()))
    }

    /// The stop command, unless the vehicle reboots meanwhile (a restarted
    /// autopilot is commanded nothing) or its own failsafe takes it (a mode
    /// neither ours nor the stop's, heard after the stop began: PX4's RTL
    /// on offboard loss), which the bridge then leaves it to.
    async fn guarded_stop(&self, seq: &Sequencer<'_>, action: StopAction) -> GuardedStop {
        let mut status = self.vehicle.status();
        let start = status.current();
        let stop = seq.stop(action);
        tokio::pin!(stop);
        loop {
            tokio::select! {
                r = &mut stop => return GuardedStop::Done(r),
                c = status.changed() => {
                    let now = status.current();
                    if c.is_err() || now.reboots > start.reboots {
                        seq.set_phase(Phase::Silent { guarded: false });
                        return GuardedStop::Rebooted;
                    }
                    let heard_since = now.last_heartbeat.is_some_and(|t| start.last_heartbeat.is_none_or(|s| t > s));
                    if heard_since && !now.in_control && !now.in_stop_mode(action) {
                        seq.set_phase(Phase::Silent { guarded: false });
                        return GuardedStop::TakenOver(now.mode);
                    }
                }
            }
        }
    }

    /// What a guarded stop's caller tells the timeline.
    fn stop_reaction(action: StopAction, stopped: &GuardedStop) -> String {
        match stopped {
            GuardedStop::Done(Ok(())) => format!("{} commanded and confirmed", action.name()),
            GuardedStop::Done(Err(e)) => format!("{} command failed: {e}", action.name()),
            GuardedStop::Rebooted => format!("the autopilot rebooted: {} abandoned, nothing more commanded", action.name()),
            GuardedStop::TakenOver(mode) => format!(
                "the autopilot's failsafe took the vehicle (mode {mode}): {} abandoned, left to it",
                action.name()
            ),
        }
    }

    /// The position became invalid and the tick went silent: leave the
    /// vehicle to the autopilot's failsafe for `failsafe.position_wait_s`.
    /// If the autopilot takes it (another mode, disarmed), that is the
    /// end; if it reboots, nothing more is commanded; if it is still in the
    /// mode the bridge left it in once the position is back, or after the
    /// wait, the bridge commands `stale_action` there.
    async fn after_position_loss(&self, seq: &Sequencer<'_>, say: &SayFn, failsafes: &mut Vec<String>) {
        let mut status = self.vehicle.status();
        let start = status.current();
        let t0 = crate::clock::now();
        let why = loop {
            let now = status.current();
            if now.reboots > start.reboots {
                failsafes.push(format!(
                    "autopilot_reboot: {}; nothing more commanded",
                    now.last_reboot.unwrap_or_default()
                ));
                return;
            }
            if !(now.armed && now.in_control) {
                let what = if now.armed {
                    format!("the autopilot's failsafe took the vehicle (mode {})", now.mode)
                } else {
                    "the vehicle disarmed".to_string()
                };
                say(&format!("{what}: left to it"));
                self.timeline.emit(EventKind::Failsafe {
                    cause: "position invalid".into(),
                    reaction: format!("{what}; the bridge left it to the autopilot"),
                    reaction_ms: Some(crate::clock::since(t0).as_secs_f64() * 1e3),
                });
                return;
            }
            if now.position_invalid.is_none() {
                break "the position is valid again";
            }
            let left = self.cfg.position_wait.saturating_sub(crate::clock::since(t0));
            if left.is_zero() {
                break "the autopilot's failsafe did not act within failsafe.position_wait_s";
            }
            // A timeout is judged at the top of the loop; a vehicle gone ends the wait.
            if let Ok(Err(_)) = tokio::time::timeout(left, status.changed()).await {
                return;
            }
        };
        let action = self.cfg.stale_action;
        say(&format!(
            "{why}, and the vehicle is still in the mode the bridge left: commanding {}",
            action.name()
        ));
        let asked = crate::clock::now();
        let stopped = self.guarded_stop(seq, action).await;
        self.timeline.emit(EventKind::Failsafe {
            cause: format!("position invalid; {why}"),
            reaction: Self::stop_reaction(action, &stopped),
            reaction_ms: Some(crate::clock::since(asked).as_secs_f64() * 1e3),
        });
        if let GuardedStop::Done(Err(e)) = stopped {
            failsafes.push(format!("stop_command_failed: {e}"));
        }
    }

    /// Telemetry stayed stale past `hold_after_s`: the configured stop
    /// action, in the mode the bridge left the vehicle in. A vehicle the
    /// autopilot's own failsafe has taken (another mode: PX4's offboard
    /// loss) is left to it, and a rebooted one is commanded nothing.
    async fn stop_on_stale(&self, seq: &Sequencer<'_>, say: &SayFn, failsafes: &mut Vec<String>) {
        let action = self.cfg.stale_action;
        failsafes.push(format!(
            "stale_{}: telemetry stale longer than {:.1} s",
            action.name(),
            self.cfg.hold_after.as_secs_f64()
        ));
        let status = self.vehicle.current_status();
        if status.reboots > 0 || !(status.armed && status.in_control) {
            let what = if status.reboots > 0 {
                format!("the autopilot rebooted ({})", status.last_reboot.unwrap_or_default())
            } else {
                format!("the autopilot's failsafe has the vehicle (mode {})", status.mode)
            };
            say(&format!("telemetry lost; {what}: not commanding {}", action.name()));
            seq.set_phase(Phase::Silent { guarded: false });
            self.timeline.emit(EventKind::Failsafe {
                cause: format!(
                    "telemetry stale for longer than hold_after_s = {:.1} s",
                    self.cfg.hold_after.as_secs_f64()
                ),
                reaction: format!("{what}: left to it, {} not commanded", action.name()),
                reaction_ms: None,
            });
            return;
        }
        say(&format!("telemetry lost: commanding {}", action.name()));
        let asked = crate::clock::now();
        let stopped = self.guarded_stop(seq, action).await;
        let reaction = Self::stop_reaction(action, &stopped);
        if !matches!(stopped, GuardedStop::Done(Ok(()))) {
            say(&reaction);
        }
        self.timeline.emit(EventKind::Failsafe {
            cause: format!(
                "telemetry stale for longer than hold_after_s = {:.1} s",
                self.cfg.hold_after.as_secs_f64()
            ),
            reaction,
            reaction_ms: Some(crate::clock::since(asked).as_secs_f64() * 1e3),
        });
        if let GuardedStop::Done(Err(e)) = stopped {
            failsafes.push(format!("stop_command_failed: {e}"));
        }
    }

    /// SIGINT/SIGTERM: zero velocity, then the signal's stop action; a
    /// second signal while stopping means motors off (emergency).
    async fn stop_on_signal(&self, name: &str, seq: &Sequencer<'_>, say: &SayFn, opts: &FlightOptions, failsafes: &mut Vec<String>) {
        let action = self.cfg.signal_action;
        failsafes.push(format!("signal: {name}; zero velocity, then {}", action.name()));
        // A start that heard nothing writes nothing (see RunDir).
        if self.vehicle.current_status().heard {
            self.timeline.emit(EventKind::Failsafe {
                cause: format!("operator {name}"),
                reaction: format!("zero velocity, then {}", action.name()),
                reaction_ms: None,
            });
        }
        say(&format!("{name}: zero velocity, commanding {}", action.name()));
        self.logger.flush();
        let status = self.vehicle.current_status();
        if !(status.armed && status.in_control) {
            return;
        }
        // Zero velocity at once (the tick sends it on its next step).
        seq.set_phase(Phase::Zero { guarded: false });
        let stopped = {
            let stop = seq.stop(action);
            tokio::pin!(stop);
            tokio::select! {
                r = &mut stop => Some(r),
                s = shutdown_signal(opts.handle_signals) => {
                    failsafes.push(format!("signal: second {s}; emergency"));
                    say(&format!("second {s}: emergency"));
                    if let Err(e) = self.vehicle.emergency().await {
                        say(&format!("emergency refused: {e}"));
                        failsafes.push(format!("emergency_failed: {e}"));
                    }
                    None
                }
            }
        };
        if let Some(Err(e)) = stopped {
            say(&format!("{} command failed: {e}", action.name()));
            failsafes.push(format!("stop_command_failed: {e}"));
        }
    }

    /// The flight's `summary.json` record from what the tick measured.
    fn summarize(&self, mission: &Mission, opts: &FlightOptions, result: TickResult, more_failsafes: Vec<String>) -> RunSummary {
        let mut failsafes = result.failsafes;
        failsafes.extend(more_failsafes);
        // A cause is named once, by whichever side saw it first.
        let mut named = std::collections::HashSet::new();
        failsafes.retain(|f| !f.starts_with("autopilot_reboot:") || named.insert("autopilot_reboot"));
        let metrics = result.metrics.finish(1.0 / self.cfg.rate_hz);
        let mut summary = RunSummary::new(
            format!("{}_{}", mission.name, self.cfg.case),
            self.cfg.case.name(),
            mission.omega(),
            result.mission_time,
            self.cfg.rate_hz,
            metrics,
            result.xi_hat.into(),
        );
        let mut lat = result.latencies_us;
        summary.loop_latency_us = LatencyStats::from_samples(&mut lat);
        summary.setpoints_sent = result.setpoints;
        summary.states_received = self.vehicle.states_received();
        summary.failsafes = failsafes;
        summary.estimator_resets = result.estimator_resets;
        summary.truth = result.truth;
        summary.xi_true = opts.xi_true;
        summary.timing = Some(result.timing.finish(&self.vehicle.link_rtt_ms()));
        summary
    }

    /// `summary.json` and the `ended` event when the vehicle was heard at
    /// all (a start aborted while waiting leaves the directory as it was);
    /// `xi.json` when the flight adapted.
    fn write_results(&self, summary: &RunSummary, outcome: &Outcome, mission_rows: u64) -> Result<(), RuntimeError> {
        let heard = self.vehicle.current_status().heard || summary.states_received > 0;
        if heard {
            self.timeline.emit(EventKind::Ended {
                outcome: outcome.describe(),
            });
            let summary_path = self.run_dir.file("summary.json").map_err(io_err("create", &self.out_dir))?;
            Summary {
                runs: vec![summary.clone()],
            }
            .write(&summary_path)
            .map_err(io_err("write", &summary_path))?;
        }
        // Only a flight that adapted has something to teach the next one.
        if adapted(mission_rows, &self.cfg.controller.xi_init, &summary.xi_final) {
            let xi_path = self.run_dir.file("xi.json").map_err(io_err("create", &self.out_dir))?;
            write_xi(&xi_path, &summary.xi_final).map_err(io_err("write", &xi_path))?;
        }
        Ok(())
    }
}

/// How a guarded stop ended.
enum GuardedStop {
    Done(Result<(), BackendError>),
    Rebooted,
    /// The autopilot's own failsafe took the vehicle, in this mode.
    TakenOver(String),
}
