//! The bridge's own commands (COMMAND_LONG to component 191, the table in
//! the module's documentation): who may command, then what each does.

use super::signing::Verdict;
use super::station::{Flying, Inner};
use ::mavlink::dialects::common::*;
use std::sync::atomic::Ordering;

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

impl Inner {
    pub(super) fn deny(&self, command: MavCmd, to: (u8, u8), why: &str) {
        self.counters.denied.fetch_add(1, Ordering::Relaxed);
        self.statustext(&format!("denied: {why}"), MavSeverity::MAV_SEVERITY_WARNING);
        self.ack(command, MavResult::MAV_RESULT_DENIED, 0, to);
    }

    /// Who may command, then what the command does. `verdict`: the
    /// signature's, with signing on (with `ground.allow_unsigned` an
    /// unsigned command reaches here, and is refused).
    pub(super) fn command(&self, from: (u8, u8), c: &COMMAND_LONG_DATA, verdict: Option<Verdict>) {
        // The signature first: an unsigned sender gets no answer at all.
        if let Some(v) = verdict.filter(|v| *v != Verdict::Valid) {
            self.refuse_command(from, c.command, v);
            return;
        }
        if !self.cfg.allowed_system_ids.contains(&from.0) {
            let n = self.counters.refused_system_id.fetch_add(1, Ordering::Relaxed) + 1;
            if self.first_refusal(usize::MAX, from, "command system id") {
                tracing::warn!(system_id = from.0, command = ?c.command, refused = n, "command from a system id not in ground.allowed_system_ids refused (logged once per source; counted)");
            }
            self.statustext(
                &format!("refused: system {} may not command", from.0),
                MavSeverity::MAV_SEVERITY_WARNING,
            );
            self.ack(c.command, MavResult::MAV_RESULT_DENIED, 0, from);
            return;
        }
        self.counters.accepted.fetch_add(1, Ordering::Relaxed);
        let flying = self
            .state
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .flying
            .as_ref()
            .map(|f| f.name.clone());
        match c.command {
            CMD_START => {
                if let Some(name) = flying {
                    return self.deny(c.command, from, &format!("mission {name} is flying"));
                }
                let i = c.param1;
                if !(i.is_finite() && i >= 0.0 && (i as usize) < self.missions.len() && i.fract() == 0.0) {
                    return self.deny(
                        c.command,
                        from,
                        &format!("no mission {i}; 0..{} (status 1 lists them)", self.missions.len()),
                    );
                }
                let index = i as usize;
                if self.requests.send(StartRequest { index, from }).is_err() {
                    return self.deny(c.command, from, "the bridge is shutting down");
                }
                // Marked flying now, so a second start is refused at once.
                let (handle, _) = super::control::FlightControl::new();
                self.state.lock().unwrap_or_else(|p| p.into_inner()).flying = Some(Flying {
                    name: self.missions[index].name.clone(),
                    handle,
                    starter: from,
                });
                self.statustext(
                    &format!("starting mission {}", self.missions[index].name),
                    MavSeverity::MAV_SEVERITY_INFO,
                );
                self.ack(c.command, MavResult::MAV_RESULT_IN_PROGRESS, 0, from);
            }
            CMD_ABORT => {
                let sent = {
                    let s = self.state.lock().unwrap_or_else(|p| p.into_inner());
                    s.flying.as_ref().map(|f| f.handle.abort.send(true).is_ok())
                };
                match sent {
                    Some(true) => {
                        self.statustext("abort: zero velocity, then hold", MavSeverity::MAV_SEVERITY_WARNING);
                        self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED, 0, from);
                    }
                    Some(false) => self.deny(c.command, from, "the mission is still starting; retry"),
                    None => self.deny(c.command, from, "no mission is flying"),
                }
            }
            CMD_ADAPTATION => {
                let on = c.param1 >= 0.5;
                let sent = {
                    let s = self.state.lock().unwrap_or_else(|p| p.into_inner());
                    s.flying.as_ref().map(|f| f.handle.adaptation.send(Some(on)).is_ok())
                };
                match sent {
                    Some(true) => {
                        self.statustext(
                            &format!("adaptation {}", if on { "on" } else { "off" }),
                            MavSeverity::MAV_SEVERITY_INFO,
                        );
                        self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED, 0, from);
                    }
                    Some(false) => self.deny(c.command, from, "the mission is still starting; retry"),
                    None => self.deny(c.command, from, "no mission is flying"),
                }
            }
            CMD_SAVE_XI => {
                let xi = self.state.lock().unwrap_or_else(|p| p.into_inner()).last_xi;
                let Some(xi) = xi else {
                    return self.deny(c.command, from, "no xi_hat yet (no mission flown)");
                };
                let path = self.out_root.join("xi-saved.json");
                let written = std::fs::create_dir_all(&self.out_root).and_then(|_| crate::bridge::write_xi(&path, &xi));
                match written {
                    Ok(()) => {
                        self.statustext(&format!("xi_hat saved to {}", path.display()), MavSeverity::MAV_SEVERITY_INFO);
                        self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED, 0, from);
                    }
                    Err(e) => {
                        tracing::error!(error = %e, "save xi_hat");
                        self.statustext(&format!("xi_hat not saved: {e}"), MavSeverity::MAV_SEVERITY_ERROR);
                        self.ack(c.command, MavResult::MAV_RESULT_FAILED, 0, from);
                    }
                }
            }
            CMD_STATUS => {
                if c.param1 >= 1.5 {
                    for (i, r) in self.endpoint_refusals().iter().enumerate() {
                        self.statustext(
                            &format!(
                                "gcs{i} refused: unsigned {} badsig {} replay {} sysid {}",
                                r.unsigned, r.bad_signature, r.replayed, r.system_id
                            ),
                            MavSeverity::MAV_SEVERITY_INFO,
                        );
                    }
                } else if c.param1 >= 0.5 {
                    for (i, m) in self.missions.iter().enumerate() {
                        self.statustext(
                            &format!("mission {i}: {} ({:.0} s)", m.name, m.mission.duration_s),
                            MavSeverity::MAV_SEVERITY_INFO,
                        );
                    }
                } else {
                    let n = self.counters.refused();
                    let text = match flying {
                        Some(name) => format!("status: flying {name}; refused {n}"),
                        None => format!("status: idle; refused {n}"),
                    };
                    self.statustext(&text, MavSeverity::MAV_SEVERITY_INFO);
                }
                self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED, 0, from);
            }
            other => {
                self.counters.accepted.fetch_sub(1, Ordering::Relaxed);
                self.ack(other, MavResult::MAV_RESULT_UNSUPPORTED, 0, from);
            }
        }
    }
}
