//! Frames not taken: refused at the signing gate, for their system id, or
//! as spoofs. Each is counted (per endpoint and per cause), logged once per
//! source and at most [`REFUSAL_LOGS_PER_S`] a second, and a refusal by
//! policy is answered so that the client reports it instead of timing out.

use super::counters::CommandCounters;
use super::endpoints::Endpoints;
use super::frame::AnyFrame;
use super::outbox::Outbox;
use super::signing::Verdict;
use crate::codec::mavlink::{encode, encode_unknown_command_ack, UnknownCommand};
use ::mavlink::dialects::common::*;
use ::mavlink::MavHeader;
use std::collections::HashSet;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Sources whose refusals are logged one by one; beyond, one line says so.
const REFUSALS_LOGGED: usize = 1024;
/// Refusal log lines a second at most (a flood of new sources).
pub(super) const REFUSAL_LOGS_PER_S: u32 = 10;
/// The endpoint index of refusals that belong to no endpoint (commands to the bridge).
pub(super) const ANY_ENDPOINT: usize = usize::MAX;

/// Counts, logs and answers refusals.
pub(super) struct Refusals {
    counters: Arc<CommandCounters>,
    endpoints: Arc<Endpoints>,
    outbox: Arc<Outbox>,
    /// Refusals already logged: (endpoint, system, component, cause).
    logged: Mutex<HashSet<(usize, u8, u8, &'static str)>>,
    /// Refusal log lines in the current second: (second's start, lines).
    rate: Mutex<(Instant, u32)>,
}

impl Refusals {
    pub(super) fn new(counters: Arc<CommandCounters>, endpoints: Arc<Endpoints>, outbox: Arc<Outbox>) -> Refusals {
        Refusals {
            counters,
            endpoints,
            outbox,
            logged: Mutex::new(HashSet::new()),
            rate: Mutex::new((crate::clock::now(), 0)),
        }
    }

    /// Log a refusal once per (endpoint, source, cause), and at most
    /// [`REFUSAL_LOGS_PER_S`] a second however many sources there are.
    pub(super) fn first(&self, k: usize, from: (u8, u8), cause: &'static str) -> bool {
        let mut seen = self.logged.lock().unwrap_or_else(|p| p.into_inner());
        if seen.len() >= REFUSALS_LOGGED || seen.contains(&(k, from.0, from.1, cause)) {
            return false;
        }
        {
            let mut rate = self.rate.lock().unwrap_or_else(|p| p.into_inner());
            let now = crate::clock::now();
            if now.saturating_duration_since(rate.0) >= std::time::Duration::from_secs(1) {
                *rate = (now, 0);
            }
            if rate.1 >= REFUSAL_LOGS_PER_S {
                // Not marked as logged: a later refusal from it may be.
                return false;
            }
            rate.1 += 1;
        }
        let first = seen.insert((k, from.0, from.1, cause));
        if seen.len() == REFUSALS_LOGGED {
            tracing::warn!("{REFUSALS_LOGGED} ground-station sources refused; further ones are counted, not logged");
        }
        first
    }

    /// A frame from the ground in the autopilot's name or ours: dropped,
    /// counted on its endpoint, logged once per source.
    pub(super) fn spoofed(&self, k: usize, from: (u8, u8), msg_id: u32) {
        if let Some(st) = self.endpoints.stats(k) {
            st.rx_spoofed.fetch_add(1, Ordering::Relaxed);
        }
        if self.first(k, from, "spoofed") {
            tracing::warn!(
                endpoint = k,
                system_id = from.0,
                component_id = from.1,
                msg_id,
                "frame from a ground station in the autopilot's (or the bridge's) system id dropped (logged once per source; counted)"
            );
        }
    }

    /// A frame to the autopilot from a system id not allowed.
    pub(super) fn system_id(&self, k: usize, from: (u8, u8), msg_id: u32) {
        let n = self.counters.refused_system_id.fetch_add(1, Ordering::Relaxed) + 1;
        if let Some(st) = self.endpoints.stats(k) {
            st.rx_refused_system_id.fetch_add(1, Ordering::Relaxed);
        }
        if self.first(k, from, "system id") {
            tracing::warn!(
                endpoint = k,
                system_id = from.0,
                component_id = from.1,
                msg_id,
                refused = n,
                "frame to the autopilot from a system id not in ground.allowed_system_ids refused (logged once per source; counted)"
            );
        }
    }

    /// Answer a frame refused for its system id ([`refusal_answer`]), back
    /// to the endpoint it came from; a message without a refusal of its own
    /// gets a STATUSTEXT, once per source.
    pub(super) fn answer(&self, k: usize, f: &AnyFrame) {
        let as_target = (self.outbox.identity().system(), 1);
        match refusal_answer(f, as_target, self.outbox.next_sequence()) {
            Some(mut bytes) => {
                self.outbox.sign(&mut bytes);
                let id = if f.command_id().is_some() { 77 } else { 47 };
                self.endpoints.send(k + 1, id, &bytes, Some(f.source()));
            }
            None => {
                if self.first(k, f.source(), "system id answered") {
                    self.outbox.statustext(
                        &format!("refused: system {} may only observe (ground.allowed_system_ids)", f.source().0),
                        MavSeverity::MAV_SEVERITY_WARNING,
                    );
                }
            }
        }
    }

    /// A frame the gate drops (signing on): counted on its endpoint, logged
    /// once per source; a command to the bridge is also counted as one.
    pub(super) fn at_gate(&self, k: usize, from: (u8, u8), msg_id: u32, verdict: Verdict, command: Option<MavCmd>) {
        let (what, cause) = match verdict {
            Verdict::Valid => return,
            Verdict::Unsigned => ("unsigned", "unsigned"),
            Verdict::BadSignature => ("badly signed", "bad signature"),
            Verdict::Replayed => ("replayed", "replayed"),
        };
        if let Some(st) = self.endpoints.stats(k) {
            let c = match verdict {
                Verdict::Unsigned => &st.rx_unsigned,
                Verdict::BadSignature => &st.rx_bad_signature,
                _ => &st.rx_replayed,
            };
            c.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(c) = command {
            self.command(from, c, verdict);
        }
        if self.first(k, from, cause) {
            tracing::warn!(
                endpoint = k,
                system_id = from.0,
                component_id = from.1,
                msg_id,
                "{what} frame from a ground station dropped before routing (logged once per source; counted)"
            );
        }
    }

    /// Count and log a command to the bridge refused for its signature.
    pub(super) fn command(&self, from: (u8, u8), command: MavCmd, verdict: Verdict) {
        let (counter, what) = match verdict {
            Verdict::Valid => return,
            Verdict::Unsigned => (&self.counters.refused_unsigned, "unsigned"),
            Verdict::BadSignature => (&self.counters.refused_bad_signature, "badly signed"),
            Verdict::Replayed => (&self.counters.refused_replay, "replayed"),
        };
        let n = counter.fetch_add(1, Ordering::Relaxed) + 1;
        // No ACK: an unauthenticated sender learns nothing, and a replay gets no echo.
        if self.first(ANY_ENDPOINT, from, what) {
            tracing::warn!(system_id = from.0, command = ?command, refused = n, "{what} command refused (logged once per source; counted)");
        }
    }

    /// A command to the bridge from a system id not allowed to command:
    /// counted, logged once per source, answered DENIED with a STATUSTEXT.
    pub(super) fn command_system_id(&self, from: (u8, u8), command: MavCmd) {
        let n = self.counters.refused_system_id.fetch_add(1, Ordering::Relaxed) + 1;
        if self.first(ANY_ENDPOINT, from, "command system id") {
            tracing::warn!(system_id = from.0, command = ?command, refused = n, "command from a system id not in ground.allowed_system_ids refused (logged once per source; counted)");
        }
        self.outbox.statustext(
            &format!("refused: system {} may not command", from.0),
            MavSeverity::MAV_SEVERITY_WARNING,
        );
        self.outbox.ack(command, MavResult::MAV_RESULT_DENIED, 0, from);
    }
}

/// The answer to a frame refused by policy (a system id not allowed), so
/// that the client reports a refusal instead of retrying until it times
/// out: COMMAND_ACK DENIED for a command (whatever its id), MISSION_ACK
/// DENIED for a mission upload or change. Sent in the name of the target
/// (`as_target`: the autopilot when the frame was a broadcast), as the
/// client matches the answer by its sender. `None`: the message has no
/// refusal of its own (a STATUSTEXT says it once per source).
#[allow(deprecated)] // MISSION_ITEM and MISSION_SET_CURRENT: still sent by older ground stations
pub fn refusal_answer(f: &AnyFrame, as_target: (u8, u8), sequence: u8) -> Option<Vec<u8>> {
    let to = f.source();
    let (sys, comp) = match f.target() {
        Some((s, c)) if s != 0 => (s, if c == 0 { as_target.1 } else { c }),
        _ => as_target,
    };
    let header = MavHeader {
        system_id: sys as _,
        component_id: comp,
        sequence,
    };
    let version = match f {
        AnyFrame::Known(k) => k.version,
        AnyFrame::Unknown(u) => u.version,
    };
    let mission = |mission_type: MavMissionType| {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: to.0,
            target_component: to.1,
            mavtype: MavMissionResult::MAV_MISSION_DENIED,
            mission_type,
            opaque_id: 0,
        })
    };
    let msg = match f.message() {
        Some(MavMessage::COMMAND_LONG(c)) => command_denied(c.command, to),
        Some(MavMessage::COMMAND_INT(c)) => command_denied(c.command, to),
        Some(MavMessage::MISSION_COUNT(m)) => mission(m.mission_type),
        Some(MavMessage::MISSION_ITEM(m)) => mission(m.mission_type),
        Some(MavMessage::MISSION_ITEM_INT(m)) => mission(m.mission_type),
        Some(MavMessage::MISSION_CLEAR_ALL(m)) => mission(m.mission_type),
        Some(MavMessage::MISSION_WRITE_PARTIAL_LIST(m)) => mission(m.mission_type),
        Some(MavMessage::MISSION_SET_CURRENT(_)) => mission(MavMissionType::MAV_MISSION_TYPE_MISSION),
        Some(_) => return None,
        None => {
            // A command id outside the dialect (or a COMMAND_LONG that does not decode).
            let command = f.command_id()?;
            let mut out = Vec::new();
            let cmd = UnknownCommand {
                header: MavHeader {
                    system_id: to.0 as _,
                    component_id: to.1,
                    sequence: 0,
                },
                version,
                command,
                target_system: sys,
                target_component: comp,
            };
            encode_unknown_command_ack(header, &cmd, MavResult::MAV_RESULT_DENIED as u8, &mut out);
            return Some(out);
        }
    };
    Some(encode(version, header, &msg))
}

fn command_denied(command: MavCmd, to: (u8, u8)) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result: MavResult::MAV_RESULT_DENIED,
        progress: 0,
        result_param2: 0,
        target_system: to.0,
        target_component: to.1,
    })
}
