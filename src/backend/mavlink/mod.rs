//! The MAVLink vehicle (PX4, ArduPilot): what differs between autopilots is a small pure trait
//! ([`Backend`]: mode numbers, mode names, who takes off); what they share is
//! the MAVLink client ([`MavClient`]): identity (HEARTBEAT as an onboard
//! controller), discovery of the autopilot, telemetry decoding into the
//! paper's frame, COMMAND_LONG with ACK matching and retries, and the
//! non-blocking setpoint path. [`MavVehicle`] is the async glue of the two
//! and the MAVLink side of the seam ([`crate::backend::Vehicle`]).
//!
//! The receive side runs inside the link's reader (no queue in between):
//! each LOCAL_POSITION_NED becomes a [`Telemetry`] published on a
//! `tokio::sync::watch`, with the instant its datagram was read, so the
//! control loop always sees the newest state and can measure its latency;
//! then it is handed to the state hook ([`MavClient::set_state_hook`]),
//! where the control loop steps and sends the setpoint in the same thread.

pub mod ardupilot;
pub mod offline;
pub mod px4;
pub mod setpoint;

use super::{BackendError, Command, FrameTap, ReadyOptions, SetpointExtras, StateHook, StatusLine, TakeoffStyle, Telemetry, VehicleStatus};
use crate::codec::mavlink::{command_long, encode, Frame};
use crate::config::companion::{AutopilotKind, SetpointFrame, StopAction};
use crate::core::frames::{body_velocity_from_ned, pose_from_ned};
use crate::core::model::VehicleState;
use crate::link::{FrameHandler, Handled, Link, LinkTx, Sent};
use ::mavlink::dialects::common::*;
use ::mavlink::{MavHeader, MavlinkVersion};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};

/// The autopilot's state as its HEARTBEAT and EXTENDED_SYS_STATE tell it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AutopilotStatus {
    pub last_heartbeat: Option<Instant>,
    pub heartbeats: u64,
    pub system_id: u8,
    pub custom_mode: u32,
    pub base_mode: u8,
    pub armed: bool,
    pub landed: Option<MavLandedState>,
    /// Mode commands (DO_SET_MODE, LAND, RTL, ...) the autopilot ACCEPTED
    /// from someone else, as far as their ACKs reach this link: each one
    /// means the mode has probably left ours before a HEARTBEAT says so.
    pub foreign_mode_commands: u64,
    /// What the last of them was, for the failsafe's message.
    pub foreign_mode_command: Option<String>,
}

impl AutopilotStatus {
    pub fn on_ground(&self) -> bool {
        self.landed == Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND)
    }
}

/// Modes the bridge asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// OFFBOARD (PX4) or GUIDED (ArduPilot): the bridge's setpoints fly.
    Control,
    Hold,
    Land,
}

/// What differs between autopilots. Pure: no I/O.
pub trait Backend: Send + Sync + 'static {
    fn kind(&self) -> AutopilotKind;
    /// DO_SET_MODE params 1..3 for `mode` (`armed` sets the 128 flag where needed).
    fn set_mode_params(&self, mode: Mode, armed: bool) -> [f32; 3];
    /// Whether HEARTBEAT's `custom_mode` is `mode`.
    fn is_mode(&self, custom_mode: u32, mode: Mode) -> bool;
    /// Human name of a `custom_mode`.
    fn mode_name(&self, custom_mode: u32) -> String;
    /// `Some(params)` when the autopilot takes off by command (ArduPilot's
    /// NAV_TAKEOFF to `height_m`); `None` when the setpoints climb (PX4).
    fn takeoff_params(&self, height_m: f64) -> Option<[f32; 7]>;
    /// The message carrying the flight mode whose rate this autopilot lets
    /// a client raise (SET_MESSAGE_INTERVAL).
    fn mode_message_id(&self) -> u32;
}

/// Build the backend for `kind`.
pub fn backend_for(kind: AutopilotKind) -> Box<dyn Backend> {
    match kind {
        AutopilotKind::Px4 => Box::new(px4::Px4),
        AutopilotKind::ArduPilot => Box::new(ardupilot::ArduPilot),
    }
}

/// Identity and command timing of the client (part of the bridge config).
pub use crate::config::companion::ClientConfig;

type AckWaiters = Mutex<HashMap<u32, mpsc::UnboundedSender<COMMAND_ACK_DATA>>>;

struct Shared {
    /// Autopilot system id; 0 until configured or discovered.
    target_system: AtomicU8,
    sequence: AtomicU8,
    acks: AckWaiters,
    states: AtomicU64,
    non_finite_states: AtomicU64,
    /// Sees every checked frame read from the autopilot's link (the
    /// ground-station router, `link::router`); set once routing starts.
    observer: Mutex<Option<FrameObserver>>,
    /// TIMESYNC: our requests' ts1 (ns since `epoch`) and the round trips (ms).
    epoch: Instant,
    timesync_out: Mutex<std::collections::VecDeque<i64>>,
    rtt_ms: Mutex<Vec<f64>>,
    /// Recent STATUSTEXTs of the autopilot, to explain a refusal.
    /// (arrival, text, whether it is a PX4 event rather than a STATUSTEXT).
    texts: Mutex<std::collections::VecDeque<(Instant, String, bool)>>,
    /// The control loop's hot path, handed each new state where it is read.
    state_hook: Mutex<Option<StateHook>>,
    /// Held while a frame is written and logged, and while a received one
    /// is logged: the receive thread runs beside the writers, and an
    /// autopilot's answer must not reach the `.tlog` before the frame it
    /// answers.
    log_order: Mutex<()>,
}

impl Shared {
    /// Keep one of the autopilot's messages (STATUSTEXT or event) to explain a refusal.
    fn remember_text(&self, at: Instant, text: String, event: bool) {
        let mut texts = self.texts.lock().unwrap_or_else(|p| p.into_inner());
        // PX4 repeats a failing check on every arming attempt: keep one copy, the newest.
        texts.retain(|(_, t, _)| *t != text);
        if texts.len() == RECENT_TEXTS {
            texts.pop_front();
        }
        texts.push_back((at, text, event));
    }
}

/// Called with every checked frame the autopilot's link delivers.
pub type FrameObserver = Arc<dyn Fn(&Frame) + Send + Sync>;

/// STATUSTEXTs kept to explain a refused command.
const RECENT_TEXTS: usize = 16;
/// How long before a command the autopilot's messages may explain its refusal.
pub const REFUSAL_LOOKBACK: Duration = Duration::from_secs(3);
/// How long after a refusal the autopilot's explanation may still arrive.
pub const REFUSAL_TEXT_WAIT: Duration = Duration::from_millis(150);

/// Receive-side state, run inside the link's reader.
struct Receiver {
    cfg: ClientConfig,
    shared: Arc<Shared>,
    tap: FrameTap,
    status: watch::Sender<AutopilotStatus>,
    telemetry: watch::Sender<Option<Telemetry>>,
    attitude: Option<(f32, f32)>,
}

impl Receiver {
    /// Handle one frame: urgent when it published a new state or a mode;
    /// from the peer when the autopilot sent it.
    fn on_frame(&mut self, f: Frame, at: Instant) -> Handled {
        // Logged first (a copy on the logger's channel, which never blocks):
        // the `.tlog` then holds each frame before anything it caused, the
        // setpoint that answers a state, or the step an ACK lets proceed.
        {
            let _order = self.shared.log_order.lock().unwrap_or_else(|p| p.into_inner());
            (self.tap)(&f.raw);
        }
        let urgent = self.dispatch(&f, at);
        if let Some(o) = self.shared.observer.lock().unwrap_or_else(|p| p.into_inner()).as_ref() {
            o(&f);
        }
        let target = self.shared.target_system.load(Ordering::Acquire);
        let from_peer = target != 0 && f.header.system_id as u8 == target && f.header.component_id == self.cfg.component_id;
        Handled { urgent, from_peer }
    }

    fn dispatch(&mut self, f: &Frame, at: Instant) -> bool {
        let sys = f.header.system_id as u8;
        let comp = f.header.component_id;
        let mut target = self.shared.target_system.load(Ordering::Acquire);
        if let MavMessage::HEARTBEAT(hb) = &f.message {
            let is_autopilot = comp == self.cfg.component_id && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID;
            if target == 0 && is_autopilot && !matches!(self.cfg.system_id, Some(id) if id != sys) {
                tracing::info!(system_id = sys, "autopilot discovered");
                self.shared.target_system.store(sys, Ordering::Release);
                target = sys;
            }
        }
        if target == 0 || sys != target || comp != self.cfg.component_id {
            return false;
        }
        match &f.message {
            MavMessage::HEARTBEAT(hb) => {
                let mut changed = false;
                self.status.send_modify(|s| {
                    let armed = hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                    changed = s.custom_mode != hb.custom_mode || s.armed != armed;
                    s.last_heartbeat = Some(at);
                    s.heartbeats += 1;
                    s.system_id = sys;
                    s.custom_mode = hb.custom_mode;
                    s.base_mode = hb.base_mode.bits();
                    s.armed = armed;
                });
                // A mode change wakes the tick before anything else is read.
                return changed;
            }
            MavMessage::CURRENT_MODE(m) => {
                // Only once a HEARTBEAT has been seen (the status is whole then).
                return self.status.send_if_modified(|s| {
                    let changed = s.last_heartbeat.is_some() && s.custom_mode != m.custom_mode;
                    if changed {
                        s.custom_mode = m.custom_mode;
                    }
                    changed
                });
            }
            MavMessage::EXTENDED_SYS_STATE(e) => {
                self.status.send_if_modified(|s| {
                    let changed = s.landed != Some(e.landed_state);
                    s.landed = Some(e.landed_state);
                    changed
                });
            }
            MavMessage::ATTITUDE(a) => self.attitude = Some((a.yaw, a.yawspeed)),
            MavMessage::LOCAL_POSITION_NED(p) => {
                // Without a heading the body velocity cannot be formed.
                let Some((yaw, yaw_rate)) = self.attitude else { return false };
                let pose = pose_from_ned([p.x as f64, p.y as f64, p.z as f64], yaw as f64);
                let vel_body = body_velocity_from_ned([p.vx as f64, p.vy as f64, p.vz as f64], yaw_rate as f64, pose[3]);
                let state = VehicleState { pose, vel_body };
                if !state.is_finite() {
                    self.shared.non_finite_states.fetch_add(1, Ordering::Relaxed);
                    return false;
                }
                let seq = self.shared.states.fetch_add(1, Ordering::Relaxed) + 1;
                let t = Telemetry {
                    state,
                    arrival: at,
                    seq,
                    time_boot_ms: p.time_boot_ms,
                };
                self.telemetry.send_replace(Some(t));
                // The hot path: the control step answers the state here,
                // before anything else is read or logged.
                if let Some(hook) = self.shared.state_hook.lock().unwrap_or_else(|p| p.into_inner()).as_mut() {
                    hook(&t);
                }
                return true;
            }
            MavMessage::COMMAND_ACK(ack) => {
                // ACKs addressed to someone else (a ground station's command)
                // are not ours; an accepted mode command among them means
                // the pilot has taken over.
                if ack.target_component != 0 && ack.target_component != self.cfg.own_component_id {
                    if ack.result == MavResult::MAV_RESULT_ACCEPTED && changes_mode(ack.command) {
                        let what = format!(
                            "{:?} accepted for system {} component {}",
                            ack.command, ack.target_system, ack.target_component
                        );
                        self.status.send_modify(|s| {
                            s.foreign_mode_commands += 1;
                            s.foreign_mode_command = Some(what);
                        });
                        return true;
                    }
                    return false;
                }
                let waiters = self.shared.acks.lock().unwrap_or_else(|p| p.into_inner());
                if let Some(w) = waiters.get(&(ack.command as u32)) {
                    // The waiter may have just given up; nothing to report then.
                    let _ = w.send(ack.clone());
                }
            }
            MavMessage::STATUSTEXT(t) => {
                let text = t.text.to_str().unwrap_or("<not UTF-8>").trim_end_matches('\0');
                tracing::info!(severity = ?t.severity, "autopilot: {text}");
                self.shared.remember_text(at, text.to_string(), false);
            }
            MavMessage::EVENT(e) => {
                // PX4's health and arming checks speak through events; the
                // text comes from the build's event metadata. Only errors
                // (external log level <= 3: what blocks arming) explain a
                // refusal; warnings and notes are logged.
                let text = crate::codec::px4_events::describe(e.id, &e.arguments);
                let level = e.log_levels & 0x0f;
                if crate::codec::px4_events::is_error(e.log_levels) {
                    tracing::info!(id = e.id, level, "autopilot event: {text}");
                    self.shared.remember_text(at, text, true);
                } else {
                    tracing::debug!(id = e.id, level, "autopilot event: {text}");
                }
            }
            MavMessage::TIMESYNC(ts) if ts.tc1 != 0 => {
                let mut out = self.shared.timesync_out.lock().unwrap_or_else(|p| p.into_inner());
                if let Some(i) = out.iter().position(|x| *x == ts.ts1) {
                    out.remove(i);
                    let now_ns = at.saturating_duration_since(self.shared.epoch).as_nanos() as i64;
                    let rtt = (now_ns - ts.ts1) as f64 / 1e6;
                    if rtt.is_finite() && rtt >= 0.0 {
                        self.shared.rtt_ms.lock().unwrap_or_else(|p| p.into_inner()).push(rtt);
                    }
                }
            }
            _ => {}
        }
        false
    }
}

/// ArduPilot's reasons for refusing to arm ("PreArm: Gyros inconsistent",
/// "Arm: Throttle too high"): checks that pass once the vehicle is ready.
pub fn is_prearm_text(text: &str) -> bool {
    text.starts_with("PreArm:") || text.starts_with("Arm:")
}

/// Commands after whose acceptance the autopilot is no longer in the mode
/// our setpoints fly (or no longer flying at all).
fn changes_mode(command: MavCmd) -> bool {
    matches!(
        command,
        MavCmd::MAV_CMD_DO_SET_MODE
            | MavCmd::MAV_CMD_NAV_LAND
            | MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH
            | MavCmd::MAV_CMD_NAV_LOITER_UNLIM
            | MavCmd::MAV_CMD_NAV_TAKEOFF
            | MavCmd::MAV_CMD_DO_REPOSITION
            | MavCmd::MAV_CMD_MISSION_START
            | MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
            | MavCmd::MAV_CMD_DO_FLIGHTTERMINATION
    )
}

/// Removes a command's ACK waiter however the wait ends.
struct AckGuard<'a> {
    acks: &'a AckWaiters,
    id: u32,
}

impl Drop for AckGuard<'_> {
    fn drop(&mut self) {
        self.acks.lock().unwrap_or_else(|p| p.into_inner()).remove(&self.id);
    }
}

/// The MAVLink side of the bridge.
pub struct MavClient {
    link: Link,
    tx: LinkTx,
    cfg: ClientConfig,
    shared: Arc<Shared>,
    tap: FrameTap,
    status: watch::Receiver<AutopilotStatus>,
    telemetry: watch::Receiver<Option<Telemetry>>,
    heartbeat: tokio::task::JoinHandle<()>,
}

impl Drop for MavClient {
    fn drop(&mut self) {
        self.heartbeat.abort();
    }
}

impl Shared {
    /// Nothing heard yet; `system_id`: the vehicle's, when configured.
    fn new(system_id: Option<u8>) -> Shared {
        Shared {
            target_system: AtomicU8::new(system_id.unwrap_or(0)),
            sequence: AtomicU8::new(0),
            acks: Mutex::new(HashMap::new()),
            states: AtomicU64::new(0),
            non_finite_states: AtomicU64::new(0),
            observer: Mutex::new(None),
            epoch: crate::clock::now(),
            timesync_out: Mutex::new(std::collections::VecDeque::new()),
            rtt_ms: Mutex::new(Vec::new()),
            texts: Mutex::new(std::collections::VecDeque::new()),
            state_hook: Mutex::new(None),
            log_order: Mutex::new(()),
        }
    }
}

impl MavClient {
    /// Open the link, start receiving and sending our HEARTBEAT.
    pub async fn connect(cfg: ClientConfig, tap: FrameTap) -> Result<MavClient, BackendError> {
        let shared = Arc::new(Shared::new(cfg.system_id));
        let (status_tx, status) = watch::channel(AutopilotStatus::default());
        let (telemetry_tx, telemetry) = watch::channel(None);
        let mut rx = Receiver {
            cfg: cfg.clone(),
            shared: shared.clone(),
            tap: tap.clone(),
            status: status_tx,
            telemetry: telemetry_tx,
            attitude: None,
        };
        let handler: FrameHandler = Box::new(move |f, at| rx.on_frame(f, at));
        let link = Link::open(&cfg.url, handler).await?;
        let tx = link.tx();
        let heartbeat = tokio::spawn(heartbeat_loop(tx.clone(), shared.clone(), cfg.clone(), tap.clone()));
        Ok(MavClient {
            link,
            tx,
            cfg,
            shared,
            tap,
            status,
            telemetry,
            heartbeat,
        })
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.link.local_addr()
    }

    pub fn link(&self) -> &Link {
        &self.link
    }

    /// Hand each new state to `hook` in the receive path (`None` removes
    /// it; a hook running now finishes first).
    pub fn set_state_hook(&self, hook: Option<StateHook>) {
        let old = std::mem::replace(&mut *self.shared.state_hook.lock().unwrap_or_else(|p| p.into_inner()), hook);
        // Dropped outside the lock: the hook may own what the caller waits for.
        drop(old);
    }

    /// Route every frame read from the autopilot's link to `observer` too.
    pub fn set_observer(&self, observer: FrameObserver) {
        *self.shared.observer.lock().unwrap_or_else(|p| p.into_inner()) = Some(observer);
    }

    /// Write a frame as it is (a ground station's, routed) to the autopilot.
    pub fn send_raw(&self, frame: &[u8]) -> Result<Sent, crate::link::LinkError> {
        self.tx.send(frame)
    }

    pub fn status(&self) -> watch::Receiver<AutopilotStatus> {
        self.status.clone()
    }

    pub fn telemetry(&self) -> watch::Receiver<Option<Telemetry>> {
        self.telemetry.clone()
    }

    pub fn states_received(&self) -> u64 {
        self.shared.states.load(Ordering::Relaxed)
    }

    pub fn non_finite_states(&self) -> u64 {
        self.shared.non_finite_states.load(Ordering::Relaxed)
    }

    /// Link round trips measured by TIMESYNC so far (ms).
    pub fn rtt_samples(&self) -> Vec<f64> {
        self.shared.rtt_ms.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// The autopilot's STATUSTEXTs since `since`.
    pub fn texts_since(&self, since: Instant) -> Vec<String> {
        let texts = self.shared.texts.lock().unwrap_or_else(|p| p.into_inner());
        texts.iter().filter(|(at, _, _)| *at >= since).map(|(_, t, _)| t.clone()).collect()
    }

    /// What explains a command sent at `sent`: STATUSTEXTs since then, and
    /// PX4's error events since [`REFUSAL_LOOKBACK`] before it (PX4 reports
    /// a failing check when it changes, not with each refusal).
    pub fn texts_explaining(&self, sent: Instant) -> Vec<String> {
        let events_from = sent.checked_sub(REFUSAL_LOOKBACK).unwrap_or(sent);
        let texts = self.shared.texts.lock().unwrap_or_else(|p| p.into_inner());
        texts
            .iter()
            .filter(|(at, _, event)| *at >= if *event { events_from } else { sent })
            .map(|(_, t, _)| t.clone())
            .collect()
    }

    /// Autopilot system id, 0 while unknown.
    pub fn target_system(&self) -> u8 {
        self.shared.target_system.load(Ordering::Acquire)
    }

    /// Send one message now (never waits). Returns what became of it and
    /// the instant the socket write returned.
    pub fn send(&self, msg: &MavMessage) -> Result<(Sent, Instant), BackendError> {
        send_with(&self.tx, &self.shared, &self.cfg, &self.tap, msg)
    }

    /// A velocity + yaw-rate setpoint (type_mask 0x05C7) in `frame`.
    pub fn velocity_setpoint(&self, frame: SetpointFrame, v: [f64; 3], yaw_rate: f64, time_boot_ms: u32) -> MavMessage {
        self.setpoint(frame, v, yaw_rate, None, None, time_boot_ms)
    }

    /// A velocity setpoint with, optionally, an acceleration feed-forward
    /// (type_mask 0x0407) and a position + yaw target instead of the yaw
    /// rate (0x0800, or 0x09C0 without acceleration).
    pub fn setpoint(
        &self,
        frame: SetpointFrame,
        v: [f64; 3],
        yaw_rate: f64,
        acc: Option<[f64; 3]>,
        position: Option<([f64; 3], f64)>,
        time_boot_ms: u32,
    ) -> MavMessage {
        let mut mask = VELOCITY_YAW_RATE_MASK;
        let a = acc.unwrap_or([0.0; 3]);
        if acc.is_some() {
            mask &= !ACCELERATION_IGNORE;
        }
        let (p, yaw) = position.unwrap_or(([0.0; 3], 0.0));
        if position.is_some() {
            mask &= !(POSITION_IGNORE | YAW_IGNORE);
            mask |= YAW_RATE_IGNORE;
        }
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms,
            x: p[0] as f32,
            y: p[1] as f32,
            z: p[2] as f32,
            vx: v[0] as f32,
            vy: v[1] as f32,
            vz: v[2] as f32,
            afx: a[0] as f32,
            afy: a[1] as f32,
            afz: a[2] as f32,
            yaw: yaw as f32,
            yaw_rate: if position.is_some() { 0.0 } else { yaw_rate as f32 },
            type_mask: PositionTargetTypemask::from_bits_truncate(mask),
            target_system: self.target_system(),
            target_component: self.cfg.component_id,
            coordinate_frame: match frame {
                SetpointFrame::LocalNed => MavFrame::MAV_FRAME_LOCAL_NED,
                // Frame 8, the number PX4 and ArduPilot take for body velocity.
                #[allow(deprecated)]
                SetpointFrame::BodyNed => MavFrame::MAV_FRAME_BODY_NED,
            },
        })
    }

    /// COMMAND_LONG with ACK: resent after `command_timeout` with
    /// `confirmation` incremented, `command_attempts` sends in all; after
    /// MAV_RESULT_IN_PROGRESS it waits `in_progress_timeout` without resending.
    pub async fn command(&self, command: MavCmd, params: [f32; 7]) -> Result<(), BackendError> {
        let id = command as u32;
        let name = format!("{command:?}");
        let (tx, mut rx) = mpsc::unbounded_channel();
        self.shared.acks.lock().unwrap_or_else(|p| p.into_inner()).insert(id, tx);
        let _guard = AckGuard {
            acks: &self.shared.acks,
            id,
        };
        let started = crate::clock::now();
        for attempt in 0..self.cfg.command_attempts {
            let target = (self.target_system(), self.cfg.component_id);
            let msg = command_long(command, params, target, attempt.min(255) as u8);
            self.send(&msg)?;
            let mut deadline = tokio::time::Instant::now() + self.cfg.command_timeout;
            let mut in_progress = false;
            loop {
                match tokio::time::timeout_at(deadline, rx.recv()).await {
                    Ok(Some(ack)) => match ack.result {
                        MavResult::MAV_RESULT_ACCEPTED => return Ok(()),
                        MavResult::MAV_RESULT_IN_PROGRESS => {
                            in_progress = true;
                            deadline = tokio::time::Instant::now() + self.cfg.in_progress_timeout;
                        }
                        r => {
                            // The autopilot says why in a STATUSTEXT sent with
                            // (or just after) the ACK.
                            tokio::time::sleep(REFUSAL_TEXT_WAIT).await;
                            // PX4 reports its failing checks as they change,
                            // often just before the command it refuses.
                            let texts = self.texts_explaining(started);
                            let code = format!("{r:?}");
                            let mut result = format!(
                                "{}: {}",
                                code.trim_start_matches("MAV_RESULT_"),
                                crate::codec::words::command_result(&code)
                            );
                            if !texts.is_empty() {
                                result.push_str(&format!("; the autopilot said \"{}\"", texts.join("\"; \"")));
                            }
                            let not_ready = r == MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                                || (r == MavResult::MAV_RESULT_FAILED && texts.iter().any(|t| is_prearm_text(t)));
                            return Err(BackendError::Refused {
                                command: name,
                                result,
                                not_ready,
                            });
                        }
                    },
                    Ok(None) => return Err(BackendError::Closed),
                    Err(_) if in_progress => {
                        return Err(BackendError::Timeout {
                            after: self.cfg.in_progress_timeout,
                            what: format!("{name} to finish after IN_PROGRESS"),
                        })
                    }
                    Err(_) => break,
                }
            }
            tracing::debug!(command = %name, attempt, "no ACK; resending");
        }
        Err(BackendError::NoAnswer {
            command: name,
            attempts: self.cfg.command_attempts,
        })
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL for message `id` at `hz`.
    pub async fn set_message_interval(&self, id: u32, hz: f64) -> Result<(), BackendError> {
        let interval_us = (1e6 / hz).round() as f32;
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await
    }

    /// Wait until the status satisfies `ok`, or `timeout` (None = forever).
    pub async fn wait_status(
        &self,
        timeout: Option<Duration>,
        what: &str,
        ok: impl FnMut(&AutopilotStatus) -> bool,
    ) -> Result<AutopilotStatus, BackendError> {
        let mut rx = self.status.clone();
        let fut = async move { rx.wait_for(ok).await.map(|s| s.clone()).map_err(|_| BackendError::Closed) };
        match timeout {
            None => fut.await,
            Some(t) => tokio::time::timeout(t, fut).await.map_err(|_| BackendError::Timeout {
                after: t,
                what: what.to_string(),
            })?,
        }
    }
}

/// Velocity + yaw rate: position, acceleration and yaw bits set (ignored).
pub const VELOCITY_YAW_RATE_MASK: u16 = 0x05C7;
/// type_mask bits that ignore the position, the acceleration, the yaw and the yaw rate.
pub const POSITION_IGNORE: u16 = 0x0007;
pub const ACCELERATION_IGNORE: u16 = 0x01C0;
pub const YAW_IGNORE: u16 = 0x0400;
pub const YAW_RATE_IGNORE: u16 = 0x0800;

fn send_with(tx: &LinkTx, shared: &Shared, cfg: &ClientConfig, tap: &FrameTap, msg: &MavMessage) -> Result<(Sent, Instant), BackendError> {
    // Our frames carry the autopilot's system id (a companion is part of
    // the vehicle); 1 until it is known.
    let sys = match shared.target_system.load(Ordering::Acquire) {
        0 => cfg.system_id.unwrap_or(1),
        s => s,
    };
    let header = MavHeader {
        system_id: sys as _,
        component_id: cfg.own_component_id,
        sequence: shared.sequence.fetch_add(1, Ordering::Relaxed),
    };
    let bytes = encode(MavlinkVersion::V2, header, msg);
    let _order = shared.log_order.lock().unwrap_or_else(|p| p.into_inner());
    let sent = tx.send(&bytes)?;
    let at = crate::clock::now();
    if sent == Sent::Written {
        tap(&bytes);
    }
    Ok((sent, at))
}

async fn heartbeat_loop(tx: LinkTx, shared: Arc<Shared>, cfg: ClientConfig, tap: FrameTap) {
    let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    let mut tick = tokio::time::interval(cfg.heartbeat_period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        if let Err(e) = send_with(&tx, &shared, &cfg, &tap, &msg) {
            tracing::warn!(error = %e, "HEARTBEAT not sent");
        }
        // A TIMESYNC request with each HEARTBEAT: the link's round trip.
        let target = shared.target_system.load(Ordering::Acquire);
        if target != 0 {
            let ts1 = (shared.epoch.elapsed().as_nanos() as i64).max(1);
            {
                let mut out = shared.timesync_out.lock().unwrap_or_else(|p| p.into_inner());
                if out.len() == 8 {
                    out.pop_front();
                }
                out.push_back(ts1);
            }
            let req = MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1,
                target_system: target,
                target_component: cfg.component_id,
            });
            if let Err(e) = send_with(&tx, &shared, &cfg, &tap, &req) {
                tracing::debug!(error = %e, "TIMESYNC not sent");
            }
        }
    }
}

/// A MAVLink autopilot and its client: the async operations of a flight.
pub struct MavVehicle {
    pub client: MavClient,
    pub backend: Arc<dyn Backend>,
    frame: SetpointFrame,
}

/// [`AutopilotStatus`] seen through the seam's [`VehicleStatus`].
pub struct MavStatusWatch {
    rx: watch::Receiver<AutopilotStatus>,
    backend: Arc<dyn Backend>,
}

impl MavStatusWatch {
    pub fn current(&self) -> VehicleStatus {
        vehicle_status(&self.rx.borrow(), &*self.backend)
    }

    pub async fn changed(&mut self) -> Result<(), BackendError> {
        self.rx.changed().await.map_err(|_| BackendError::Closed)
    }

    pub fn mark_seen(&mut self) {
        self.rx.borrow_and_update();
    }
}

fn vehicle_status(s: &AutopilotStatus, backend: &dyn Backend) -> VehicleStatus {
    VehicleStatus {
        heard: s.heartbeats > 0,
        armed: s.armed,
        in_control: s.last_heartbeat.is_some() && backend.is_mode(s.custom_mode, Mode::Control),
        on_ground: s.on_ground(),
        mode: backend.mode_name(s.custom_mode),
        mode_changes_by_others: s.foreign_mode_commands,
        last_mode_change_by_other: s.foreign_mode_command.clone(),
    }
}

fn stop_mode(action: StopAction) -> Mode {
    match action {
        StopAction::Hold => Mode::Hold,
        StopAction::Land => Mode::Land,
    }
}

impl MavVehicle {
    pub fn new(client: MavClient, backend: Box<dyn Backend>, frame: SetpointFrame) -> MavVehicle {
        MavVehicle {
            client,
            backend: Arc::from(backend),
            frame,
        }
    }

    pub fn mode_name(&self, s: &AutopilotStatus) -> String {
        self.backend.mode_name(s.custom_mode)
    }

    /// The autopilot is in the mode where our setpoints fly it.
    pub fn in_control_mode(&self, s: &AutopilotStatus) -> bool {
        s.last_heartbeat.is_some() && self.backend.is_mode(s.custom_mode, Mode::Control)
    }

    // ------------------------------------------------------------ the seam

    pub fn telemetry(&self) -> watch::Receiver<Option<Telemetry>> {
        self.client.telemetry()
    }

    pub fn status_watch(&self) -> MavStatusWatch {
        MavStatusWatch {
            rx: self.client.status(),
            backend: self.backend.clone(),
        }
    }

    pub fn states_received(&self) -> u64 {
        self.client.states_received()
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.client.local_addr()
    }

    /// The frame its velocity setpoints go in (position targets only in LOCAL_NED).
    pub fn setpoint_frame(&self) -> SetpointFrame {
        self.frame
    }

    pub fn takeoff_style(&self) -> TakeoffStyle {
        match self.backend.takeoff_params(1.0) {
            Some(_) => TakeoffStyle::ToHeight,
            None => TakeoffStyle::Setpoints,
        }
    }

    pub async fn wait_ready(&self, opts: ReadyOptions, say: StatusLine<'_>) -> Result<Telemetry, BackendError> {
        self.wait_ready_with(opts.timeout, opts.position_hz, opts.attitude_hz, opts.mode_hz, say)
            .await
    }

    /// OFFBOARD or GUIDED, confirmed by the HEARTBEAT.
    pub async fn take_control(&self) -> Result<String, BackendError> {
        let s = self.set_mode(Mode::Control).await?;
        Ok(self.mode_name(&s))
    }

    pub async fn wait_armed(&self) -> Result<(), BackendError> {
        self.client.wait_status(None, "armed", |s| s.armed).await.map(|_| ())
    }

    pub async fn take_off(&self, height_m: f64) -> Result<bool, BackendError> {
        self.takeoff(height_m).await
    }

    pub async fn request_stop(&self, action: StopAction) -> Result<(), BackendError> {
        self.request_mode(stop_mode(action)).await
    }

    pub async fn wait_stop(&self, action: StopAction) -> Result<String, BackendError> {
        let s = self.wait_mode(stop_mode(action)).await?;
        Ok(self.mode_name(&s))
    }

    pub async fn wait_landed(&self, timeout: Duration) -> Result<VehicleStatus, BackendError> {
        let s = self
            .client
            .wait_status(Some(timeout), "touchdown", |s| s.on_ground() || !s.armed)
            .await?;
        Ok(vehicle_status(&s, &*self.backend))
    }

    /// Not offered on MAVLink: flight termination drops the vehicle, and
    /// the autopilot's own failsafes are the better answer to an operator
    /// who interrupts twice.
    pub async fn emergency(&self) -> Result<(), BackendError> {
        Err(BackendError::Unsupported(
            "no emergency motor cut on a MAVLink autopilot; it holds or lands by its own failsafes".into(),
        ))
    }

    /// SET_POSITION_TARGET_LOCAL_NED in the configured frame, non-blocking.
    pub fn send_command(&self, cmd: &Command) -> Result<Option<Instant>, BackendError> {
        let (v, yaw_rate) = setpoint::setpoint_fields(self.frame, &cmd.v_body, cmd.psi);
        let (acc, position) = setpoint::extras_fields(&cmd.extras, self.frame, cmd.psi);
        let msg = self.client.setpoint(self.frame, v, yaw_rate, acc, position, cmd.time_boot_ms);
        match self.client.send(&msg)? {
            (Sent::Written, at) => Ok(Some(at)),
            (Sent::Dropped, _) => Ok(None),
        }
    }

    /// Zero velocity.
    pub fn send_hover(&self, psi: f64, time_boot_ms: u32) -> Result<Option<Instant>, BackendError> {
        self.send_command(&Command {
            v_body: crate::core::frames::Vec4::zeros(),
            extras: SetpointExtras::default(),
            psi,
            time_boot_ms,
        })
    }

    /// Wait for the autopilot's HEARTBEAT, request the streams, then wait for
    /// a position; a status line every 5 s while waiting. `timeout` None = forever.
    pub async fn wait_ready_with(
        &self,
        timeout: Option<Duration>,
        local_position_hz: f64,
        attitude_hz: f64,
        mode_hz: f64,
        say: StatusLine<'_>,
    ) -> Result<Telemetry, BackendError> {
        let start = crate::clock::now();
        let deadline = timeout.map(|t| start + t);
        let left = |what: &str| -> Result<Duration, BackendError> {
            match deadline {
                None => Ok(Duration::from_secs(5)),
                Some(d) => {
                    let now = crate::clock::now();
                    if now >= d {
                        Err(BackendError::Timeout {
                            after: timeout.unwrap_or_default(),
                            what: what.to_string(),
                        })
                    } else {
                        Ok((d - now).min(Duration::from_secs(5)))
                    }
                }
            }
        };
        say(&format!("waiting for the autopilot's HEARTBEAT on {}", self.client.link().url()));
        loop {
            let wait = left("the autopilot's HEARTBEAT")?;
            match self
                .client
                .wait_status(Some(wait), "heartbeat", |s| s.last_heartbeat.is_some())
                .await
            {
                Ok(s) => {
                    say(&format!(
                        "autopilot {} found (system {}, mode {})",
                        self.backend.kind().name(),
                        s.system_id,
                        self.mode_name(&s)
                    ));
                    break;
                }
                Err(BackendError::Timeout { .. }) => say(&format!(
                    "still waiting for the autopilot's HEARTBEAT ({:.0} s)",
                    crate::clock::since(start).as_secs_f64()
                )),
                Err(e) => return Err(e),
            }
        }
        let mode_id = self.backend.mode_message_id();
        let mode_name = if mode_id == 0 { "HEARTBEAT" } else { "CURRENT_MODE" };
        let request = || async {
            for (id, hz, name) in [
                (ATTITUDE_ID, attitude_hz, "ATTITUDE"),
                (LOCAL_POSITION_NED_ID, local_position_hz, "LOCAL_POSITION_NED"),
                // A pilot's mode switch is then seen within about one tick.
                (mode_id, mode_hz, mode_name),
            ] {
                if let Err(e) = self.client.set_message_interval(id, hz).await {
                    // Not fatal: the default streams may do; the wait below tells.
                    tracing::warn!(error = %e, "SET_MESSAGE_INTERVAL {name} {hz} Hz");
                }
            }
        };
        request().await;
        let mut telemetry = self.client.telemetry();
        let mut last_request = crate::clock::now();
        loop {
            if let Some(t) = *telemetry.borrow_and_update() {
                say("local position valid");
                return Ok(t);
            }
            let wait = left("a valid local position")?;
            match tokio::time::timeout(wait, telemetry.changed()).await {
                Ok(Ok(())) => {}
                Ok(Err(_)) => return Err(BackendError::Closed),
                Err(_) => {
                    say(&format!(
                        "waiting for a valid local position (EKF): no LOCAL_POSITION_NED yet after {:.0} s",
                        crate::clock::since(start).as_secs_f64()
                    ));
                    // ArduPilot streams only when asked and may have been
                    // rebooting when we asked: ask again now and then.
                    if crate::clock::since(last_request) >= Duration::from_secs(10) {
                        request().await;
                        last_request = crate::clock::now();
                    }
                }
            }
        }
    }

    /// DO_SET_MODE, then wait until the HEARTBEAT shows the mode (`STATUS_WAIT`).
    pub async fn set_mode(&self, mode: Mode) -> Result<AutopilotStatus, BackendError> {
        self.request_mode(mode).await?;
        self.wait_mode(mode).await
    }

    /// DO_SET_MODE until ACKed.
    pub async fn request_mode(&self, mode: Mode) -> Result<(), BackendError> {
        let armed = self.client.status.borrow().armed;
        let p = self.backend.set_mode_params(mode, armed);
        let sent = self
            .client
            .command(MavCmd::MAV_CMD_DO_SET_MODE, [p[0], p[1], p[2], 0.0, 0.0, 0.0, 0.0])
            .await;
        self.confirmed_by_heartbeat(sent, |s| self.backend.is_mode(s.custom_mode, mode))
            .await
    }

    /// A command whose every ACK was lost may still have been carried out:
    /// the HEARTBEAT is the autopilot's own word on the mode and the arming
    /// state. After `NoAnswer`, wait one more HEARTBEAT period for it to show
    /// the wanted state and count that as accepted (on a link losing 30 %
    /// each way, four round trips all fail 7 % of the time; the HEARTBEAT
    /// settles it). Any other outcome is returned as it is.
    async fn confirmed_by_heartbeat(
        &self,
        sent: Result<(), BackendError>,
        done: impl FnMut(&AutopilotStatus) -> bool,
    ) -> Result<(), BackendError> {
        match sent {
            Err(e @ BackendError::NoAnswer { .. }) => match self.client.wait_status(Some(HEARTBEAT_CONFIRM_WAIT), "", done).await {
                Ok(_) => {
                    tracing::info!(error = %e, "no COMMAND_ACK came back, but the HEARTBEAT shows it done");
                    Ok(())
                }
                Err(_) => Err(e),
            },
            other => other,
        }
    }

    /// Wait until the HEARTBEAT shows `mode` (see [`STATUS_WAIT`]).
    pub async fn wait_mode(&self, mode: Mode) -> Result<AutopilotStatus, BackendError> {
        self.client
            .wait_status(Some(STATUS_WAIT), &format!("the HEARTBEAT to show {mode:?}"), |s| {
                self.backend.is_mode(s.custom_mode, mode)
            })
            .await
    }

    pub async fn arm(&self) -> Result<(), BackendError> {
        let sent = self
            .client
            .command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            .await;
        self.confirmed_by_heartbeat(sent, |s| s.armed).await?;
        self.client
            .wait_status(Some(STATUS_WAIT), "the HEARTBEAT to show armed", |s| s.armed)
            .await
            .map(|_| ())
    }

    pub async fn disarm(&self) -> Result<(), BackendError> {
        let sent = self
            .client
            .command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            .await;
        self.confirmed_by_heartbeat(sent, |s| !s.armed).await?;
        self.client
            .wait_status(Some(STATUS_WAIT), "the HEARTBEAT to show disarmed", |s| !s.armed)
            .await
            .map(|_| ())
    }

    /// The autopilot's own take-off, if it has one (ArduPilot). Returns whether one was commanded.
    pub async fn takeoff(&self, height_m: f64) -> Result<bool, BackendError> {
        match self.backend.takeoff_params(height_m) {
            None => Ok(false),
            Some(p) => {
                self.client.command(MavCmd::MAV_CMD_NAV_TAKEOFF, p).await?;
                Ok(true)
            }
        }
    }
}

/// How long an accepted arm, disarm or mode command may take to show in the
/// HEARTBEAT. Autopilots send it at 1 Hz, so this is five of them: over a link
/// that loses 30 % of the downlink, three in a row go missing 2.7 % of the
/// time, five 0.2 %.
const STATUS_WAIT: Duration = Duration::from_secs(5);

/// After a command's ACKs were all lost: one HEARTBEAT period and a half.
const HEARTBEAT_CONFIRM_WAIT: Duration = Duration::from_millis(1500);

const ATTITUDE_ID: u32 = 30;
const LOCAL_POSITION_NED_ID: u32 = 32;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::mavlink::FrameDecoder;

    fn frame(sys: u8, comp: u8, msg: MavMessage) -> Frame {
        let raw = encode(
            MavlinkVersion::V2,
            MavHeader {
                sequence: 0,
                system_id: sys as _,
                component_id: comp,
            },
            &msg,
        );
        let mut d = FrameDecoder::new();
        d.push(&raw);
        d.next_frame().expect("frame")
    }

    fn px4_heartbeat(custom_mode: u32, armed: bool) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: base,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn receiver(
        system_id: Option<u8>,
    ) -> (
        Receiver,
        watch::Receiver<AutopilotStatus>,
        watch::Receiver<Option<Telemetry>>,
        Arc<Shared>,
    ) {
        let shared = Arc::new(Shared::new(system_id));
        let (stx, srx) = watch::channel(AutopilotStatus::default());
        let (ttx, trx) = watch::channel(None);
        let cfg = ClientConfig {
            url: crate::link::LinkUrl::parse("udpin:127.0.0.1:0").unwrap(),
            system_id,
            component_id: 1,
            own_component_id: 191,
            heartbeat_period: Duration::from_secs(1),
            command_timeout: Duration::from_millis(500),
            command_attempts: 4,
            in_progress_timeout: Duration::from_secs(5),
        };
        (
            Receiver {
                cfg,
                shared: shared.clone(),
                tap: Arc::new(|_| {}),
                status: stx,
                telemetry: ttx,
                attitude: None,
            },
            srx,
            trx,
            shared,
        )
    }

    #[test]
    fn discovers_the_autopilot_and_ignores_other_systems() {
        let (mut rx, status, telemetry, shared) = receiver(None);
        let now = Instant::now();
        // A ground station (autopilot INVALID) is not an autopilot.
        let gcs = HEARTBEAT_DATA {
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            ..Default::default()
        };
        rx.on_frame(frame(255, 1, MavMessage::HEARTBEAT(gcs)), now);
        assert_eq!(shared.target_system.load(Ordering::Relaxed), 0);
        rx.on_frame(frame(7, 1, px4_heartbeat(6 << 16, true)), now);
        assert_eq!(shared.target_system.load(Ordering::Relaxed), 7);
        assert!(status.borrow().armed);
        assert_eq!(status.borrow().custom_mode, 6 << 16);
        // Another vehicle's mode change is not ours.
        rx.on_frame(frame(8, 1, px4_heartbeat(4 << 16 | 3 << 24, false)), now);
        assert!(status.borrow().armed);
        // Position needs a heading first.
        let lpn = LOCAL_POSITION_NED_DATA {
            time_boot_ms: 10,
            x: 1.0,
            y: 2.0,
            z: -3.0,
            vx: 0.5,
            vy: 0.0,
            vz: -0.25,
        };
        rx.on_frame(frame(7, 1, MavMessage::LOCAL_POSITION_NED(lpn.clone())), now);
        assert!(telemetry.borrow().is_none());
        let att = ATTITUDE_DATA {
            yaw: 0.0, // north
            yawspeed: 0.1,
            ..Default::default()
        };
        rx.on_frame(frame(7, 1, MavMessage::ATTITUDE(att)), now);
        rx.on_frame(frame(7, 1, MavMessage::LOCAL_POSITION_NED(lpn)), now);
        let t = telemetry.borrow().expect("telemetry");
        // NED (1, 2, -3) is ENU (2, 1, 3); facing north is psi = pi/2.
        assert!((t.state.pose[0] - 2.0).abs() < 1e-6 && (t.state.pose[1] - 1.0).abs() < 1e-6);
        assert!((t.state.pose[2] - 3.0).abs() < 1e-6);
        assert!((t.state.pose[3] - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        // Moving north at 0.5 m/s while facing north: forward body speed 0.5;
        // climbing at 0.25 m/s; NED yaw rate 0.1 is CCW -0.1.
        assert!((t.state.vel_body[0] - 0.5).abs() < 1e-6, "{}", t.state.vel_body);
        assert!((t.state.vel_body[2] - 0.25).abs() < 1e-6);
        assert!((t.state.vel_body[3] + 0.1).abs() < 1e-6);
        assert_eq!(t.seq, 1);
    }

    #[test]
    fn configured_system_id_wins_and_non_finite_states_are_dropped() {
        let (mut rx, _status, telemetry, shared) = receiver(Some(3));
        let now = Instant::now();
        rx.on_frame(frame(1, 1, px4_heartbeat(0, false)), now);
        assert_eq!(shared.target_system.load(Ordering::Relaxed), 3);
        rx.on_frame(frame(3, 1, MavMessage::ATTITUDE(ATTITUDE_DATA::default())), now);
        let lpn = LOCAL_POSITION_NED_DATA {
            x: f32::NAN,
            ..Default::default()
        };
        rx.on_frame(frame(3, 1, MavMessage::LOCAL_POSITION_NED(lpn)), now);
        assert!(telemetry.borrow().is_none());
        assert_eq!(shared.non_finite_states.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn mode_news_is_urgent_and_a_foreign_mode_command_is_counted() {
        let (mut rx, status, _telemetry, _shared) = receiver(Some(1));
        let now = Instant::now();
        let offboard = 6 << 16;
        assert!(rx.on_frame(frame(1, 1, px4_heartbeat(offboard, true)), now).urgent);
        assert!(!rx.on_frame(frame(1, 1, px4_heartbeat(offboard, true)), now).urgent, "no news");
        // CURRENT_MODE carries a mode change before the next HEARTBEAT.
        let posctl = MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
            custom_mode: 3 << 16,
            intended_custom_mode: 3 << 16,
            standard_mode: MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
        });
        let h = rx.on_frame(frame(1, 1, posctl.clone()), now);
        assert!(h.urgent && h.from_peer);
        assert_eq!(status.borrow().custom_mode, 3 << 16);
        // The same from another component is not the autopilot's word.
        assert!(!rx.on_frame(frame(1, 7, posctl), now).from_peer);
        // A ground station's accepted DO_SET_MODE: counted; ours (191) and refused ones are not.
        let ack = |target_component: u8, result: MavResult| {
            MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_DO_SET_MODE,
                result,
                target_system: 255,
                target_component,
                ..Default::default()
            })
        };
        assert!(rx.on_frame(frame(1, 1, ack(190, MavResult::MAV_RESULT_ACCEPTED)), now).urgent);
        rx.on_frame(frame(1, 1, ack(191, MavResult::MAV_RESULT_ACCEPTED)), now);
        rx.on_frame(frame(1, 1, ack(190, MavResult::MAV_RESULT_DENIED)), now);
        assert_eq!(status.borrow().foreign_mode_commands, 1);
        assert!(status.borrow().foreign_mode_command.as_deref().unwrap().contains("DO_SET_MODE"));
    }

    /// A fake autopilot on a plain socket: answers COMMAND_LONGs as told.
    fn fake_autopilot() -> std::net::UdpSocket {
        let s = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
        s
    }

    fn next_command(s: &std::net::UdpSocket) -> (COMMAND_LONG_DATA, std::net::SocketAddr) {
        let mut buf = [0u8; 512];
        loop {
            let (n, from) = s.recv_from(&mut buf).expect("a datagram from the client");
            let mut d = FrameDecoder::new();
            d.push(&buf[..n]);
            while let Some(f) = d.next_frame() {
                if let MavMessage::COMMAND_LONG(c) = f.message {
                    return (c, from);
                }
            }
        }
    }

    fn ack(s: &std::net::UdpSocket, to: std::net::SocketAddr, command: MavCmd, result: MavResult) {
        let msg = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            target_system: 1,
            target_component: 191,
            ..Default::default()
        });
        let raw = encode(
            MavlinkVersion::V2,
            MavHeader {
                sequence: 0,
                system_id: 1,
                component_id: 1,
            },
            &msg,
        );
        s.send_to(&raw, to).unwrap();
    }

    /// A client of system 1 sending to the fake autopilot `ap`.
    async fn client_of(ap: &std::net::UdpSocket, command_timeout: Duration, command_attempts: u32) -> Arc<MavClient> {
        let cfg = ClientConfig {
            url: crate::link::LinkUrl::UdpOut(ap.local_addr().unwrap()),
            system_id: Some(1),
            component_id: 1,
            own_component_id: 191,
            heartbeat_period: Duration::from_secs(10),
            command_timeout,
            command_attempts,
            in_progress_timeout: Duration::from_secs(2),
        };
        Arc::new(MavClient::connect(cfg, Arc::new(|_| {})).await.unwrap())
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn commands_resend_with_confirmation_wait_out_in_progress_and_report_refusal() {
        let ap = fake_autopilot();
        let client = client_of(&ap, Duration::from_millis(200), 4).await;
        let cmd = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
        // 1: no answer to the first two sends, ACCEPTED to the third.
        let c = client.clone();
        let t = tokio::spawn(async move { c.command(cmd, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await });
        let ap = tokio::task::spawn_blocking(move || {
            let mut seen = Vec::new();
            let mut from = None;
            for _ in 0..3 {
                let (c, f) = next_command(&ap);
                seen.push(c.confirmation);
                from = Some(f);
            }
            ack(&ap, from.unwrap(), cmd, MavResult::MAV_RESULT_ACCEPTED);
            (ap, seen)
        })
        .await
        .unwrap();
        let (ap, seen) = ap;
        t.await.unwrap().expect("accepted on the third send");
        assert_eq!(seen, vec![0, 1, 2]);
        // 2: IN_PROGRESS then ACCEPTED after 0.6 s: no resend meanwhile.
        let c = client.clone();
        let t0 = Instant::now();
        let t = tokio::spawn(async move { c.command(cmd, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await });
        let ap = tokio::task::spawn_blocking(move || {
            let (c, from) = next_command(&ap);
            assert_eq!(c.confirmation, 0);
            ack(&ap, from, cmd, MavResult::MAV_RESULT_IN_PROGRESS);
            ap.set_read_timeout(Some(Duration::from_millis(600))).unwrap();
            let mut buf = [0u8; 512];
            assert!(ap.recv_from(&mut buf).is_err(), "resent during IN_PROGRESS");
            ack(&ap, from, cmd, MavResult::MAV_RESULT_ACCEPTED);
            ap.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
            ap
        })
        .await
        .unwrap();
        t.await.unwrap().expect("accepted after IN_PROGRESS");
        assert!(t0.elapsed() >= Duration::from_millis(600));
        // 3: DENIED is an error naming the command and the result.
        let c = client.clone();
        let t = tokio::spawn(async move { c.command(cmd, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await });
        let ap = tokio::task::spawn_blocking(move || {
            let (_, from) = next_command(&ap);
            ack(&ap, from, cmd, MavResult::MAV_RESULT_DENIED);
            ap
        })
        .await
        .unwrap();
        let e = t.await.unwrap().unwrap_err().to_string();
        assert!(e.contains("ARM_DISARM") && e.contains("DENIED"), "{e}");
        // 4: silence: NoAnswer after all the attempts.
        let e = client.command(cmd, [0.0; 7]).await.unwrap_err();
        assert!(matches!(e, BackendError::NoAnswer { attempts: 4, .. }), "{e}");
        drop(ap);
    }

    fn send_frame(s: &std::net::UdpSocket, to: std::net::SocketAddr, msg: &MavMessage) {
        let header = MavHeader {
            sequence: 0,
            system_id: 1,
            component_id: 1,
        };
        s.send_to(&encode(MavlinkVersion::V2, header, msg), to).unwrap();
    }

    fn statustext(text: &str) -> MavMessage {
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_CRITICAL,
            text: text.into(),
            ..Default::default()
        })
    }

    fn event(id: u32, log_levels: u8) -> MavMessage {
        MavMessage::EVENT(EVENT_DATA {
            id,
            log_levels,
            ..Default::default()
        })
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_refusal_says_whether_the_vehicle_is_only_not_ready_yet_and_why() {
        let ap = fake_autopilot();
        let client = client_of(&ap, Duration::from_millis(300), 2).await;
        let cmd = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
        let arm = |c: Arc<MavClient>| tokio::spawn(async move { c.command(cmd, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await });
        // PX4 right after boot: TEMPORARILY_REJECTED with its STATUSTEXT.
        let t = arm(client.clone());
        let (ap, from) = tokio::task::spawn_blocking(move || {
            let (_, from) = next_command(&ap);
            let text = "Arming denied: Resolve system health failures first";
            send_frame(&ap, from, &statustext(text));
            ack(&ap, from, cmd, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
            (ap, from)
        })
        .await
        .unwrap();
        match t.await.unwrap() {
            Err(BackendError::Refused { not_ready, result, .. }) => {
                assert!(not_ready, "{result}");
                assert!(result.contains("Resolve system health failures"), "{result}");
            }
            other => panic!("{other:?}"),
        }
        // PX4's failing check, reported as an error-level event a second
        // before the command, explains the next refusal; a notice does not.
        send_frame(&ap, from, &event(0x01fd_f2ed, 3));
        send_frame(&ap, from, &event(0x0105_c2d9, 6));
        tokio::time::sleep(Duration::from_millis(300)).await;
        let t = arm(client.clone());
        let ap = tokio::task::spawn_blocking(move || {
            let (_, from) = next_command(&ap);
            ack(&ap, from, cmd, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
            ap
        })
        .await
        .unwrap();
        let e = t.await.unwrap().unwrap_err().to_string();
        assert!(e.contains("Heading estimate not stable"), "{e}");
        assert!(!e.contains("No valid mission"), "{e}");
        // ArduPilot: FAILED with a "PreArm:" text is not ready yet; DENIED is final.
        for (result, text, want) in [
            (MavResult::MAV_RESULT_FAILED, "PreArm: Gyros inconsistent", true),
            (MavResult::MAV_RESULT_DENIED, "", false),
        ] {
            let t = arm(client.clone());
            let ap2 = ap.try_clone().unwrap();
            tokio::task::spawn_blocking(move || {
                let (_, from) = next_command(&ap2);
                if !text.is_empty() {
                    send_frame(&ap2, from, &statustext(text));
                }
                ack(&ap2, from, cmd, result);
            })
            .await
            .unwrap();
            match t.await.unwrap() {
                Err(BackendError::Refused { not_ready, result: r, .. }) => assert_eq!(not_ready, want, "{r}"),
                other => panic!("{other:?}"),
            }
        }
    }
}
