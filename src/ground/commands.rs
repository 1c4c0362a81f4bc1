//! The bridge's own commands (COMMAND_LONG to component 191, the table in
//! the module's documentation): who may command, then what each does.

use super::counters::CommandCounters;
use super::endpoints::Endpoints;
use super::flight::{Delivery, FlightSlot};
use super::outbox::Outbox;
use super::refusals::Refusals;
use super::signing::Verdict;
use crate::mission::CatalogueEntry;
use ::mavlink::dialects::common::*;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use tokio::sync::mpsc;

/// The commands of the table above.
pub const CMD_START: MavCmd = MavCmd::MAV_CMD_USER_1;
pub const CMD_ABORT: MavCmd = MavCmd::MAV_CMD_USER_2;
pub const CMD_ADAPTATION: MavCmd = MavCmd::MAV_CMD_USER_3;
pub const CMD_SAVE_XI: MavCmd = MavCmd::MAV_CMD_USER_4;
pub const CMD_STATUS: MavCmd = MavCmd::MAV_CMD_USER_5;

/// A start the runtime is asked to fly.
#[derive(Debug, Clone)]
pub struct StartRequest {
    pub index: usize,
    pub from: (u8, u8),
}

/// Takes the bridge's commands and answers each.
pub(super) struct Commands {
    pub(super) outbox: Arc<Outbox>,
    pub(super) refusals: Arc<Refusals>,
    pub(super) counters: Arc<CommandCounters>,
    pub(super) endpoints: Arc<Endpoints>,
    pub(super) flight: Arc<FlightSlot>,
    pub(super) missions: Arc<Vec<CatalogueEntry>>,
    pub(super) requests: mpsc::UnboundedSender<StartRequest>,
    /// Where `xi-saved.json` goes.
    pub(super) out_root: PathBuf,
    pub(super) allowed_system_ids: Vec<u8>,
}

impl Commands {
    fn deny(&self, command: MavCmd, to: (u8, u8), why: &str) {
        self.counters.denied.fetch_add(1, Ordering::Relaxed);
        self.outbox.statustext(&format!("denied: {why}"), MavSeverity::MAV_SEVERITY_WARNING);
        self.outbox.ack(command, MavResult::MAV_RESULT_DENIED, 0, to);
    }

    fn accept(&self, command: MavCmd, to: (u8, u8)) {
        self.outbox.ack(command, MavResult::MAV_RESULT_ACCEPTED, 0, to);
    }

    /// Who may command, then what the command does. `verdict`: the
    /// signature's, with signing on (with `ground.allow_unsigned` an
    /// unsigned command reaches here, and is refused).
    pub(super) fn handle(&self, from: (u8, u8), c: &COMMAND_LONG_DATA, verdict: Option<Verdict>) {
        // The signature first: an unsigned sender gets no answer at all.
        if let Some(v) = verdict.filter(|v| *v != Verdict::Valid) {
            self.refusals.command(from, c.command, v);
            return;
        }
        if !self.allowed_system_ids.contains(&from.0) {
            self.refusals.command_system_id(from, c.command);
            return;
        }
        self.counters.accepted.fetch_add(1, Ordering::Relaxed);
        match c.command {
            CMD_START => self.start(from, c.param1),
            CMD_ABORT => self.control(from, c.command, self.flight.abort(), "abort: zero velocity, then hold"),
            CMD_ADAPTATION => {
                let on = c.param1 >= 0.5;
                let said = format!("adaptation {}", if on { "on" } else { "off" });
                self.control(from, c.command, self.flight.adaptation(on), &said)
            }
            CMD_SAVE_XI => self.save_xi(from),
            CMD_STATUS => self.status(from, c.param1),
            other => {
                self.counters.accepted.fetch_sub(1, Ordering::Relaxed);
                self.outbox.ack(other, MavResult::MAV_RESULT_UNSUPPORTED, 0, from);
            }
        }
    }

    fn start(&self, from: (u8, u8), index: f32) {
        if let Some(name) = self.flight.flying() {
            return self.deny(CMD_START, from, &format!("mission {name} is flying"));
        }
        let n = self.missions.len();
        if !(index.is_finite() && index >= 0.0 && (index as usize) < n && index.fract() == 0.0) {
            return self.deny(CMD_START, from, &format!("no mission {index}; 0..{n} (status 1 lists them)"));
        }
        let index = index as usize;
        if self.requests.send(StartRequest { index, from }).is_err() {
            return self.deny(CMD_START, from, "the bridge is shutting down");
        }
        // Marked flying now, so a second start is refused at once.
        let name = &self.missions[index].name;
        self.flight.requested(name, from);
        self.outbox
            .statustext(&format!("starting mission {name}"), MavSeverity::MAV_SEVERITY_INFO);
        self.outbox.ack(CMD_START, MavResult::MAV_RESULT_IN_PROGRESS, 0, from);
    }

    /// Abort or adaptation: delivered to the flight, or why not.
    fn control(&self, from: (u8, u8), command: MavCmd, delivery: Delivery, said: &str) {
        match delivery {
            Delivery::Sent => {
                let severity = if command == CMD_ABORT {
                    MavSeverity::MAV_SEVERITY_WARNING
                } else {
                    MavSeverity::MAV_SEVERITY_INFO
                };
                self.outbox.statustext(said, severity);
                self.accept(command, from);
            }
            Delivery::Starting => self.deny(command, from, "the mission is still starting; retry"),
            Delivery::NotFlying => self.deny(command, from, "no mission is flying"),
        }
    }

    fn save_xi(&self, from: (u8, u8)) {
        let Some(xi) = self.flight.last_xi() else {
            return self.deny(CMD_SAVE_XI, from, "no xi_hat yet (no mission flown)");
        };
        let path = self.out_root.join("xi-saved.json");
        let written = std::fs::create_dir_all(&self.out_root).and_then(|_| crate::log::xi::write_xi(&path, &xi));
        match written {
            Ok(()) => {
                self.outbox
                    .statustext(&format!("xi_hat saved to {}", path.display()), MavSeverity::MAV_SEVERITY_INFO);
                self.accept(CMD_SAVE_XI, from);
            }
            Err(e) => {
                tracing::error!(error = %e, "save xi_hat");
                self.outbox
                    .statustext(&format!("xi_hat not saved: {e}"), MavSeverity::MAV_SEVERITY_ERROR);
                self.outbox.ack(CMD_SAVE_XI, MavResult::MAV_RESULT_FAILED, 0, from);
            }
        }
    }

    /// param1: 0 status, 1 the missions, 2 refusals per endpoint.
    fn status(&self, from: (u8, u8), what: f32) {
        let info = |text: &str| self.outbox.statustext(text, MavSeverity::MAV_SEVERITY_INFO);
        if what >= 1.5 {
            for (i, r) in self.endpoints.refusals().iter().enumerate() {
                info(&format!(
                    "gcs{i} refused: unsigned {} badsig {} replay {} sysid {}",
                    r.unsigned, r.bad_signature, r.replayed, r.system_id
                ));
            }
        } else if what >= 0.5 {
            for (i, m) in self.missions.iter().enumerate() {
                info(&format!("mission {i}: {} ({:.0} s)", m.name, m.mission.duration_s));
            }
        } else {
            let n = self.counters.refused();
            match self.flight.flying() {
                Some(name) => info(&format!("status: flying {name}; refused {n}")),
                None => info(&format!("status: idle; refused {n}")),
            }
        }
        self.accept(CMD_STATUS, from);
    }
}
