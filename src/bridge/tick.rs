//! The tick: the control step on each state (the hot path, in the link's
//! receive path when the vehicle offers a state hook), the timer for
//! missing states, and the failsafes the step itself decides (stale
//! telemetry, control taken over, geofence, non-finite commands, ground
//! contact).

use super::events::{EventKind, EventLog};
use super::logger::LogMsg;
use super::safety::{finite_or_zero, geofence_clamp};
use super::schedule::Schedule;
use super::settle::{Settle, SettleGate, SettleRule};
use super::SetpointExtras;
use crate::backend::{Capabilities, Command, StatusWatch, Telemetry, Vehicle, VehicleStatus};
use crate::config::companion::{ApproachLaw, CompanionConfig, Geofence};
use crate::core::control::{Controller, ControllerCase, ControllerConfig, StepFlags};
use crate::core::frames::{body_to_world, world_to_body, Vec4};
use crate::core::jump::JumpGate;
use crate::core::model::Xi;
use crate::core::trajectory::{Reference, Trajectory};
use crate::log::timing::TimingSamples;
use crate::log::{LogRow, Metrics};
use crate::mission::control;
use crate::mission::{PlacedMission, Progress};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};

/// What the tick sends, set by the sequencer.
#[derive(Debug, Clone)]
pub(super) enum Phase {
    /// Nothing. `guarded`: the autopilot must stay in the control mode.
    Silent { guarded: bool },
    /// Zero velocity (proof of life before OFFBOARD, hover while commanding).
    Zero { guarded: bool },
    /// Kinematic tracking of a transfer segment (not logged), then a hover
    /// until the vehicle has settled at its end (`bridge::settle`).
    Approach {
        trajectory: Arc<Trajectory>,
        t0: Instant,
        segment_s: f64,
    },
    /// The mission with the configured controller case, logged.
    Mission { placed: Arc<PlacedMission>, t0: Instant },
    /// The tick task ends.
    Done,
}

impl Phase {
    /// What the web view shows.
    pub(super) fn name(&self) -> &'static str {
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
pub(super) enum TickEvent {
    ApproachDone,
    MissionDone,
    /// The autopilot left the control mode (or disarmed) by someone else's hand.
    ControlLost(String),
    /// Telemetry stale for longer than `hold_after_s`.
    StaleHold,
    /// The position cannot be flown on (the GNSS fix lost in flight): the
    /// tick has stopped commanding.
    PositionInvalid(String),
    /// The autopilot rebooted: the tick has stopped commanding.
    Rebooted(String),
}

pub(super) struct TickResult {
    pub(super) metrics: Metrics,
    pub(super) mission_rows: u64,
    pub(super) latencies_us: Vec<f64>,
    pub(super) setpoints: u64,
    pub(super) failsafes: Vec<String>,
    pub(super) xi_hat: Xi,
    pub(super) mission_time: f64,
    pub(super) stale_reactions_ms: Vec<f64>,
    pub(super) timing: TimingSamples,
    pub(super) estimator_resets: u64,
    /// Against the simulator's ground truth, when it sent one.
    pub(super) truth: Option<crate::log::truth::TruthSummary>,
}

/// A HEARTBEAT silence (they come at 1 Hz) after which a stale vehicle is
/// taken as gone: the zero setpoints of the stale failsafe stop.
const HEARTBEAT_SILENT: Duration = Duration::from_secs(2);

/// How often the tick reports live timing on the timeline.
const TIMING_EVERY: Duration = Duration::from_secs(5);

pub(super) struct Tick {
    /// What the vehicle offers (velocity setpoints, feed-forward, ...).
    caps: Capabilities,
    timeline: EventLog,
    timing: TimingSamples,
    last_timing: Instant,
    vehicle: Arc<dyn Vehicle>,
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
    /// The tolerances of the settle gate, from `[flight]`.
    settle_rule: SettleRule,
    /// The settle gate of the current transfer, by its start (it reports once).
    settle: Option<(Instant, SettleGate)>,
    mission_done_sent: bool,
    /// The geofence in the local frame, once home is known.
    fence: Arc<OnceLock<Geofence>>,
    /// Setpoints written and whether the last was zero velocity (the
    /// sequencer waits for a zero one before it changes mode).
    zeros_sent: watch::Sender<(u64, bool)>,
    geofence_reported: bool,
    /// The autopilot reported the vehicle on the ground during the mission.
    ground_contact: bool,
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
    /// The mission step's command (body velocity) before the runtime's
    /// limits: what the controller asked for.
    asked_body: Vec4,
    /// Steps of the position estimate the vehicle did not fly.
    jump_gate: JumpGate,
    /// Their sum (world, m): added to the reference and the geofence, so
    /// that the law sees the error the vehicle has, not the estimate's step.
    estimate_offset: Vec4,
    estimator_resets: u64,
    /// A jump being taken (the gate open on a ramp): its sum so far, its
    /// source and the mission time it began, reported once it closes.
    open_jump: Option<(Vec4, &'static str, f64)>,
    /// Reboots already seen when the flight began.
    reboots_seen: Option<u64>,
    /// The simulator's ground truth (never set on a real vehicle) and the
    /// mission's error against it.
    truth_rx: watch::Receiver<Option<crate::backend::Truth>>,
    truth_metrics: crate::log::truth::TruthMetrics,
}

/// What a tick is connected to: the flight's channels and shared state.
pub(super) struct TickWiring {
    pub timeline: EventLog,
    pub vehicle: Arc<dyn Vehicle>,
    pub cfg: CompanionConfig,
    pub phase: watch::Receiver<Phase>,
    pub events: mpsc::UnboundedSender<TickEvent>,
    pub rows: std::sync::mpsc::Sender<LogMsg>,
    pub progress: watch::Sender<Option<Progress>>,
    pub fence: Arc<OnceLock<Geofence>>,
    pub zeros_sent: watch::Sender<(u64, bool)>,
    pub flight_control: Option<control::FlightControl>,
    pub announce: Option<control::Announce>,
    /// The mission's length (s), to size the buffers once.
    pub duration_s: f64,
}

impl Tick {
    pub(super) fn new(w: TickWiring) -> Tick {
        let cfg = w.cfg;
        let caps = w.vehicle.capabilities();
        let mut approach_cfg: ControllerConfig = cfg.controller;
        approach_cfg.case = ControllerCase::Kinematic;
        // On an autopilot u is always a velocity setpoint of full scale
        // `scale`; the AR.Drone takes the paper's u itself.
        let controller = Controller::new(ControllerConfig {
            velocity_scale: if caps.velocity_setpoints {
                Some(cfg.scale)
            } else {
                cfg.controller.velocity_scale
            },
            ..cfg.controller
        });
        let steps = (w.duration_s * cfg.rate_hz) as usize + 16;
        let now = crate::clock::now();
        Tick {
            timeline: w.timeline,
            caps,
            timing: TimingSamples::default(),
            last_timing: now,
            status: w.vehicle.status(),
            truth_rx: w.vehicle.truth(),
            truth_metrics: Default::default(),
            vehicle: w.vehicle,
            controller,
            approach: Controller::new(approach_cfg),
            phase: w.phase,
            events: w.events,
            rows: w.rows,
            progress: w.progress,
            metrics: Metrics::with_capacity(steps),
            latencies_us: Vec::with_capacity(steps + steps / 2),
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
            settle_rule: SettleRule {
                hold_s: cfg.flight.settle_s,
                radius_m: cfg.flight.settle_radius_m,
                speed_mps: cfg.flight.settle_speed_mps,
                timeout_s: cfg.flight.settle_timeout_s,
            },
            settle: None,
            mission_done_sent: false,
            fence: w.fence,
            zeros_sent: w.zeros_sent,
            geofence_reported: false,
            ground_contact: false,
            non_finite_reported: false,
            send_error_reported: false,
            stale_reactions_ms: Vec::new(),
            foreign_seen: 0,
            mission_rows: 0,
            cursor: control::TimelineCursor::default(),
            flight_control: w.flight_control,
            announce: w.announce,
            schedule: Schedule::new(cfg.rate_hz, now),
            last_answered_ms: None,
            asked_body: Vec4::zeros(),
            jump_gate: JumpGate::new(cfg.jump_gate_mps),
            estimate_offset: Vec4::zeros(),
            estimator_resets: 0,
            open_jump: None,
            reboots_seen: None,
            cfg,
        }
    }

    fn failsafe(&mut self, what: String) {
        tracing::warn!("failsafe: {what}");
        self.failsafes.push(what);
    }

    /// Whether the autopilot is still ours to command; when a guarded phase
    /// finds it is not (a HEARTBEAT or CURRENT_MODE with another mode, a
    /// disarm, an accepted mode command from someone else), stop at once
    /// and never take it back.
    fn still_ours(&mut self, phase: &Phase, status: &VehicleStatus) -> bool {
        let reboots_seen = *self.reboots_seen.get_or_insert(status.reboots);
        if status.reboots > reboots_seen {
            // Whatever the phase: nothing the bridge knew of the vehicle holds.
            let why = status.last_reboot.clone().unwrap_or_else(|| "reboot".into());
            self.stopped = true;
            self.failsafe(format!(
                "autopilot_reboot: {why}; the bridge stopped commanding and will neither re-arm nor resume"
            ));
            self.timeline.emit(EventKind::Failsafe {
                cause: format!("autopilot reboot: {why}"),
                reaction: "setpoints stopped; no command to the vehicle from here on".into(),
                reaction_ms: None,
            });
            let _ = self.events.send(TickEvent::Rebooted(why));
            return false;
        }
        if !phase.guarded() {
            self.foreign_seen = status.mode_changes_by_others;
            return true;
        }
        if let Some((why, seen)) = &status.position_invalid {
            self.stopped = true;
            let reaction_ms = crate::clock::now().saturating_duration_since(*seen).as_secs_f64() * 1e3;
            self.failsafe(format!(
                "position_invalid: {why}; setpoints stopped, adaptation frozen, the autopilot's failsafe left to act"
            ));
            self.timeline.emit(EventKind::Failsafe {
                cause: format!("position invalid: {why}"),
                reaction: "setpoints stopped, adaptation frozen; the autopilot's own failsafe acts".into(),
                reaction_ms: Some(reaction_ms),
            });
            let _ = self.events.send(TickEvent::PositionInvalid(why.clone()));
            return false;
        }
        let foreign = status.mode_changes_by_others > self.foreign_seen;
        if !foreign && status.in_control && status.armed {
            return true;
        }
        self.stopped = true;
        let why = if foreign {
            format!(
                "mode command from the pilot or ground station ({})",
                status.last_mode_change_by_other.as_deref().unwrap_or("?")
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
        // Read once a step: the status carries strings, a copy allocates.
        let status = self.status.current();
        if !self.still_ours(&phase, &status) {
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
            self.hold_on_stale(now, age, &tel, &status);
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
            Phase::Approach { trajectory, t0, segment_s } => {
                let t = now.saturating_duration_since(*t0).as_secs_f64();
                self.watch_jumps(&tel, fresh, -1.0);
                let reference = self.shifted(trajectory.sample(t));
                // The transfer treats the autopilot as a velocity follower:
                // u_k is the velocity (m/s) itself, within the full scale.
                let (u_k, err) = self.approach.kinematic(&tel.state, &reference);
                // The mission's controller watches the drift between the
                // autopilot's estimates from the transfer on, so that the
                // mission starts with it known; the transfer asks for the
                // velocity that gives u_k once the drift is taken out.
                let (dt, sample_dt_s) = self.step_dt(now, &tel);
                let flags = StepFlags {
                    stale: false,
                    state_age_s: 0.0,
                    grounded: status.on_ground,
                    repeated: !fresh,
                    sample_dt_s,
                };
                self.controller.observe_drift(dt, &tel.state, flags);
                let u_k = u_k - self.controller.drift_body(tel.state.pose[3]);
                self.check_settled(*t0, *segment_s, t, &tel, &reference);
                let _ = self.progress.send(Some(Progress {
                    t: -1.0,
                    duration_s: 0.0,
                    e: err.norm(),
                    xi_hat: (*self.controller.xi_hat()).into(),
                    pose: tel.state.pose.into(),
                    reference: reference.pose.into(),
                }));
                let u = if self.caps.position_setpoints && self.cfg.flight.approach == ApproachLaw::Position {
                    // The autopilot's own position controller flies the
                    // transfer and holds the start pose (on ArduCopter SITL:
                    // settled 1.0 s after the transfer, where the kinematic
                    // law took 2.6 s).
                    extras = SetpointExtras {
                        acc_world: self
                            .caps
                            .acceleration_feedforward
                            .then(|| [reference.acc[0], reference.acc[1], reference.acc[2]]),
                        position: Some(reference.pose),
                    };
                    world_to_body(tel.state.pose[3], &reference.vel)
                } else {
                    u_k
                };
                Vec4::from_fn(|i, _| u[i].clamp(-self.cfg.scale[i], self.cfg.scale[i]))
            }
            Phase::Mission { placed, t0 } => {
                let (v, x) = self.mission_step(now, placed, *t0, &tel, status.on_ground, fresh);
                extras = x;
                v
            }
            Phase::Silent { .. } | Phase::Done => return,
        };
        let sent = self.send_velocity(v_body, extras, &tel, fresh, true);
        if let Phase::Mission { .. } = phase {
            // What the fence and the segment's limit took off the command,
            // for the integral's anti-windup.
            let psi = tel.state.pose[3];
            self.controller
                .limited_after(&body_to_world(psi, &self.asked_body), &body_to_world(psi, &sent));
        }
        if let Some((row, progress)) = self.pending.take() {
            // The logger outlives the tick; a send error means it died, which close() reports.
            let _ = self.rows.send(LogMsg::Row(row));
            let _ = self.progress.send(Some(progress));
        }
    }

    /// Feed the jump gate a fresh state; on a step of the estimate the
    /// vehicle did not fly, shift the reference, the fence and the drift
    /// observer by it (PX4's and ArduPilot's position controllers shift
    /// their setpoints by a reset's delta the same way) and say so.
    fn watch_jumps(&mut self, tel: &Telemetry, fresh: bool, mission_t: f64) {
        if !fresh {
            return;
        }
        // The motion the vehicle's estimates explain: the velocity estimate
        // plus the drift observed between it and the position (the observer's
        // value before this state). Without the drift, a fast stretch where
        // PX4's velocity estimate lags its position was taken for a jump and
        // the reference shifted by a motion the vehicle really flew.
        let v_world = body_to_world(tel.state.pose[3], &tel.state.vel_body) + self.controller.drift();
        let seen = self
            .jump_gate
            .observe(&tel.state.pose, &v_world, tel.time_boot_ms, tel.reset_counter);
        if let Some(jump) = seen {
            self.estimate_offset += jump.delta;
            self.controller.shift_estimate(&jump.delta);
            let open = self.open_jump.get_or_insert((Vec4::zeros(), jump.source.name(), mission_t));
            open.0 += jump.delta;
        }
        if self.jump_gate.is_open() {
            return;
        }
        // Closed: one report for the whole jump (a step, or a ramp taken
        // sample by sample).
        let Some((delta, source, t)) = self.open_jump.take() else { return };
        self.estimator_resets += 1;
        let d = [delta[0], delta[1], delta[2]];
        tracing::warn!(
            "the position estimate stepped by ({:.2}, {:.2}, {:.2}) m ({source}): reference shifted, not flown",
            d[0],
            d[1],
            d[2]
        );
        self.timeline.emit(EventKind::EstimatorReset {
            t,
            delta_m: d,
            source: source.into(),
        });
    }

    /// The simulator's truth beside `tel`, against the mission's own
    /// reference: the jump gate's shift follows the estimate, which the
    /// truth does not.
    fn truth_beside(&self, tel: &Telemetry, reference: &Reference) -> Option<crate::log::truth::TruthRow> {
        let pose = self.truth_rx.borrow().as_ref()?.pose_at(tel.arrival)?;
        let mut mission = reference.pose;
        for i in 0..3 {
            mission[i] -= self.estimate_offset[i];
        }
        Some(crate::log::truth::TruthRow::new(pose, &mission))
    }

    /// A reference in the estimate's frame: moved by the steps shifted out.
    fn shifted(&self, mut reference: Reference) -> Reference {
        for i in 0..3 {
            reference.pose[i] += self.estimate_offset[i];
        }
        reference
    }

    fn shifted_fence(&self, fence: &Geofence) -> Geofence {
        let mut f = *fence;
        for i in 0..3 {
            f.min[i] += self.estimate_offset[i];
            f.max[i] += self.estimate_offset[i];
        }
        f
    }

    /// The state is older than `stale_ms`: the failsafe once (its reaction
    /// time measured), the stale hold after `hold_after_s`, estimators and
    /// the jump gate restarted, zero velocity.
    fn hold_on_stale(&mut self, now: Instant, age: Duration, tel: &Telemetry, status: &VehicleStatus) {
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
        self.jump_gate.restart();
        // Time still passes for the mission clock; the loss of it is the failsafe's cost.
        self.last_mission_step = None;
        self.last_sample_ms = None;
        // Exactly zero: the fence must not steer by a position that old.
        // Unless the autopilot's HEARTBEAT is silent too: then nobody
        // listens, and an autopilot that restarts meanwhile must not
        // find setpoints waiting (ArduCopter SITL sends its first
        // frames 1.8 s after a kill, its BOOT HEARTBEAT 0.5 s later).
        let gone = status
            .last_heartbeat
            .is_some_and(|t| now.saturating_duration_since(t) > HEARTBEAT_SILENT);
        if !gone {
            self.send_velocity(Vec4::zeros(), SetpointExtras::default(), tel, false, false);
        }
    }

    /// Steps the settle gate of the transfer that began at `t0`; once it
    /// opens, tells the sequencer and the timeline.
    fn check_settled(&mut self, t0: Instant, segment_s: f64, t: f64, tel: &Telemetry, reference: &Reference) {
        let rule = self.settle_rule;
        let gate = match &mut self.settle {
            Some((start, gate)) if *start == t0 => gate,
            slot => &mut slot.insert((t0, SettleGate::new(rule, segment_s))).1,
        };
        let error_m = (reference.pose - tel.state.pose).fixed_rows::<3>(0).norm();
        // The speed the position shows: the velocity estimate plus the
        // drift observed between the two (PX4 SIH's velocity estimate reads
        // a speed while the position holds; docs/tracking.md, "Figures
        // behind the code's defaults").
        let shown = tel.state.vel_body + self.controller.drift_body(tel.state.pose[3]);
        let speed_mps = shown.fixed_rows::<3>(0).norm();
        let detail = match gate.step(t, error_m, speed_mps) {
            Settle::Pending => return,
            Settle::Settled { after_s } => format!(
                "at the start pose {after_s:.1} s after the transfer (within {:.2} m and {:.2} m/s for {:.1} s)",
                rule.radius_m, rule.speed_mps, rule.hold_s
            ),
            Settle::TimedOut { error_m, speed_mps } => {
                let why = format!(
                    "not settled at the start pose {:.0} s after the transfer ({error_m:.2} m off, {speed_mps:.2} m/s; \
                     tolerance {:.2} m, {:.2} m/s): the mission starts anyway",
                    rule.hold_s + rule.timeout_s,
                    rule.radius_m,
                    rule.speed_mps
                );
                tracing::warn!("{why}");
                why
            }
        };
        self.timeline.emit(EventKind::Phase {
            phase: "settled".into(),
            detail,
        });
        let _ = self.events.send(TickEvent::ApproachDone);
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

    /// The control step's dt, and the time since the previous fresh
    /// sample on the vehicle's clock. The step's dt is between the samples
    /// themselves when the state is new and the interval is near a period,
    /// since the wall-clock gap between ticks carries the network's jitter,
    /// which the backward difference of u_k would turn into noise; else the
    /// wall time since the last step, within a few periods. The sample
    /// interval is the vehicle's own whatever its length (infinite when the
    /// previous sample is not known): the drift observer and the integral
    /// span a gap with it, or start afresh past their limit.
    fn step_dt(&mut self, now: Instant, tel: &Telemetry) -> (f64, Option<f64>) {
        let period = 1.0 / self.cfg.rate_hz;
        let fresh = tel.seq != self.last_sample_seq;
        let sample_dt = match self.last_sample_ms {
            Some(prev) if fresh => {
                let ms = tel.time_boot_ms.wrapping_sub(prev);
                // A clock that went back (a reboot) is no interval.
                Some(if ms < u32::MAX / 2 { ms as f64 / 1000.0 } else { f64::INFINITY })
            }
            None if fresh => Some(f64::INFINITY),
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
        (dt, sample_dt)
    }

    fn mission_step(
        &mut self,
        now: Instant,
        placed: &PlacedMission,
        t0: Instant,
        tel: &Telemetry,
        grounded: bool,
        fresh: bool,
    ) -> (Vec4, SetpointExtras) {
        let (dt, sample_dt_s) = self.step_dt(now, tel);
        let t = self.mission_clock_s(now, t0, tel);
        self.mission_time = t.min(placed.duration_s);
        self.watch_jumps(tel, fresh, t);
        let reference: Reference = self.shifted(placed.sample(t.min(placed.duration_s)));
        let speed_limit = self.cursor.apply(
            t,
            placed.timeline.as_deref(),
            self.cfg.case,
            &mut self.controller,
            self.flight_control.as_ref(),
            self.announce.as_ref(),
        );
        self.report_ground_contact(grounded, t);
        let flags = StepFlags {
            stale: false,
            state_age_s: now.saturating_duration_since(tel.arrival).as_secs_f64(),
            grounded,
            repeated: !fresh,
            sample_dt_s,
        };
        // The law's prediction looks ahead: it is given the mission then.
        let ahead = self
            .controller
            .reference_ahead(&flags, |h| self.shifted(placed.sample((t + h).min(placed.duration_s))));
        let out = self.controller.step_ahead(dt, &tel.state, &reference, ahead.as_ref(), flags);
        let xi = *self.controller.xi_hat();
        if t <= placed.duration_s {
            self.metrics.push(t, out.error_norm);
            self.mission_rows += 1;
            let truth = self.truth_beside(tel, &reference);
            self.truth_metrics.push(t, &tel.state.pose, out.error_norm, truth.as_ref());
            let row = LogRow {
                t,
                pose: tel.state.pose,
                reference: reference.pose,
                vel_body: tel.state.vel_body,
                u: out.u,
                xi,
                e: out.error_norm,
                truth,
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
            // A vehicle without the feed-forward field gets none.
            acc_world: out.acc_ff.filter(|_| self.caps.acceleration_feedforward),
            position: out.position,
        };
        let mut v = Vec4::from_fn(|i, _| u_body[i] * self.cfg.scale[i]);
        self.asked_body = v;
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

    /// The autopilot says the vehicle is on the ground in the middle of the
    /// mission: a low pass of the pattern met the real ground (PX4 SIH's
    /// height estimate is off by more than the figure-eight's low loop in
    /// the first half minute after boot; docs/tracking.md). Each contact is on
    /// the timeline; the summary's failsafes name the first. Adaptation
    /// stays frozen while it lasts (`StepFlags::grounded`).
    fn report_ground_contact(&mut self, grounded: bool, mission_t: f64) {
        if grounded == self.ground_contact {
            return;
        }
        self.ground_contact = grounded;
        if !grounded {
            tracing::info!("the autopilot reports the vehicle in the air again at {mission_t:.1} s");
            return;
        }
        let cause = format!("the autopilot reports the vehicle on the ground {mission_t:.1} s into the mission");
        if !self.failsafes.iter().any(|f| f.starts_with("ground_contact")) {
            self.failsafe(format!("ground_contact: {cause}; adaptation frozen while it lasts"));
        }
        self.timeline.emit(EventKind::Failsafe {
            cause,
            reaction: "adaptation frozen until it reports the vehicle in the air".into(),
            reaction_ms: None,
        });
    }

    /// Geofence (when `fence`), finiteness, frame change, encode, write.
    /// Returns the body velocity (and yaw rate) the setpoint carried.
    fn send_velocity(&mut self, mut v_body: Vec4, mut extras: SetpointExtras, tel: &Telemetry, fresh: bool, fence: bool) -> Vec4 {
        let psi = tel.state.pose[3];
        if let Some(fence) = self.fence.get().map(|f| self.shifted_fence(f)).filter(|_| fence) {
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
        let sent_body = Vec4::new(v[0], v[1], v[2], yaw_rate);
        let cmd = Command {
            v_body: sent_body,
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
        sent_body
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
            estimator_resets: self.estimator_resets,
            truth: self.truth_metrics.finish(1.0 / self.cfg.rate_hz),
        }
    }

    /// The loop's async side: the timer (missing states), phase and mode
    /// changes. New states are stepped where they are received when the
    /// vehicle takes a state hook (MAVLink); otherwise (AR.Drone) this
    /// task wakes on the telemetry watch and steps them.
    pub(super) async fn run(self) -> TickResult {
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
                        let now = k.status.current();
                        k.still_ours(&p, &now);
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
