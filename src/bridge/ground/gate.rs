//! The signing gate's and the system-id check's refusals: counted per
//! endpoint and logged once per source.

use super::signing::Verdict;
use super::station::{unix_micros, Inner};
use crate::link::router::AnyFrame;
use crate::link::router::EndpointStats;
use ::mavlink::dialects::common::*;
use std::sync::atomic::Ordering;

/// Sources whose refusals are logged one by one; beyond, one line says so.
const REFUSALS_LOGGED: usize = 1024;
/// Refusal log lines a second at most (a flood of new sources).
pub(super) const REFUSAL_LOGS_PER_S: u32 = 10;

impl Inner {
    pub(super) fn endpoint_stats(&self, k: usize) -> Option<&EndpointStats> {
        self.endpoints.get(k).map(|(e, _)| e.stats())
    }

    /// Log a refusal once per (endpoint, source, cause), and at most
    /// [`REFUSAL_LOGS_PER_S`] a second however many sources there are.
    pub(super) fn first_refusal(&self, k: usize, from: (u8, u8), cause: &'static str) -> bool {
        let mut seen = self.refusals_logged.lock().unwrap_or_else(|p| p.into_inner());
        if seen.len() >= REFUSALS_LOGGED || seen.contains(&(k, from.0, from.1, cause)) {
            return false;
        }
        {
            let mut rate = self.refusal_rate.lock().unwrap_or_else(|p| p.into_inner());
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
    /// counted with the system-id refusals, logged once per source.
    pub(super) fn refuse_spoofed(&self, k: usize, from: (u8, u8), msg_id: u32) {
        if let Some(st) = self.endpoint_stats(k) {
            st.rx_spoofed.fetch_add(1, Ordering::Relaxed);
        }
        if self.first_refusal(k, from, "spoofed") {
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
    pub(super) fn refuse_system_id(&self, k: usize, from: (u8, u8), msg_id: u32) {
        let n = self.counters.refused_system_id.fetch_add(1, Ordering::Relaxed) + 1;
        if let Some(st) = self.endpoint_stats(k) {
            st.rx_refused_system_id.fetch_add(1, Ordering::Relaxed);
        }
        if self.first_refusal(k, from, "system id") {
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

    /// Answer a frame refused for its system id (see
    /// [`super::router::refusal_answer`]), back to the endpoint it came from;
    /// a message without a refusal of its own gets a STATUSTEXT, once per source.
    pub(super) fn answer_refusal(&self, k: usize, f: &AnyFrame) {
        let as_target = (self.own_system(), 1);
        let seq = self.sequence.fetch_add(1, Ordering::Relaxed);
        match super::router::refusal_answer(f, as_target, seq) {
            Some(mut bytes) => {
                if let Some(s) = &self.signer {
                    s.lock().unwrap_or_else(|p| p.into_inner()).sign(&mut bytes, unix_micros());
                }
                let id = if f.command_id().is_some() { 77 } else { 47 };
                self.send_to_endpoint(k + 1, id, &bytes, Some(f.source()));
            }
            None => {
                if self.first_refusal(k, f.source(), "system id answered") {
                    self.statustext(
                        &format!("refused: system {} may only observe (ground.allowed_system_ids)", f.source().0),
                        MavSeverity::MAV_SEVERITY_WARNING,
                    );
                }
            }
        }
    }

    /// A frame the gate drops (signing on): counted on its endpoint, logged
    /// once per source; a command to the bridge is also counted as one.
    pub(super) fn refuse_at_gate(&self, k: usize, from: (u8, u8), msg_id: u32, verdict: Verdict, command: Option<&COMMAND_LONG_DATA>) {
        let (what, cause) = match verdict {
            Verdict::Valid => return,
            Verdict::Unsigned => ("unsigned", "unsigned"),
            Verdict::BadSignature => ("badly signed", "bad signature"),
            Verdict::Replayed => ("replayed", "replayed"),
        };
        if let Some(st) = self.endpoint_stats(k) {
            let c = match verdict {
                Verdict::Unsigned => &st.rx_unsigned,
                Verdict::BadSignature => &st.rx_bad_signature,
                _ => &st.rx_replayed,
            };
            c.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(c) = command {
            self.refuse_command(from, c.command, verdict);
        }
        if self.first_refusal(k, from, cause) {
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
    pub(super) fn refuse_command(&self, from: (u8, u8), command: MavCmd, verdict: Verdict) {
        let (counter, what) = match verdict {
            Verdict::Valid => return,
            Verdict::Unsigned => (&self.counters.refused_unsigned, "unsigned"),
            Verdict::BadSignature => (&self.counters.refused_bad_signature, "badly signed"),
            Verdict::Replayed => (&self.counters.refused_replay, "replayed"),
        };
        let n = counter.fetch_add(1, Ordering::Relaxed) + 1;
        // No ACK: an unauthenticated sender learns nothing, and a replay gets no echo.
        if self.first_refusal(usize::MAX, from, what) {
            tracing::warn!(system_id = from.0, command = ?command, refused = n, "{what} command refused (logged once per source; counted)");
        }
    }
}
