//! Incoming messages: commands, setpoints, mode requests, parameters,
//! TIMESYNC and PING, data-stream rates and the mission protocol, each
//! into the vehicle's typed inputs, with direct replies.

use super::replies::statustext;
use super::Vehicle;
use crate::codec::mavlink::param_name;
use crate::sitl::mavlink::telemetry::{ids, Scheduler};
use crate::sitl::AutopilotKind;
use mavlink::dialects::common::*;
use mavlink::MavHeader;

impl Vehicle {
    /// Act on one message from `sender`; direct replies go into `out`.
    pub fn handle(&mut self, t: f64, sched: &mut Scheduler, sender: &MavHeader, msg: &MavMessage, out: &mut Vec<MavMessage>) {
        self.stats.messages += 1;
        match msg {
            MavMessage::COMMAND_LONG(c) => {
                if self.addressed(c.target_system, c.target_component) {
                    let p = [c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7];
                    self.command(t, sched, sender, c.command, p, out);
                }
            }
            MavMessage::COMMAND_INT(c) => {
                if self.addressed(c.target_system, c.target_component) {
                    let p = [c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z];
                    self.command(t, sched, sender, c.command, p, out);
                }
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                if self.addressed(sp.target_system, sp.target_component) {
                    self.setpoint(t, sp, out);
                }
            }
            MavMessage::SET_MODE(m) => self.on_set_mode(t, m),
            MavMessage::PARAM_REQUEST_LIST(r) => {
                if self.addressed(r.target_system, r.target_component) {
                    self.send_all_params(out);
                }
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                if self.addressed(r.target_system, r.target_component) {
                    self.on_param_read(r, out);
                }
            }
            MavMessage::PARAM_SET(s) => {
                if self.addressed(s.target_system, s.target_component) {
                    self.on_param_set(s, out);
                }
            }
            MavMessage::TIMESYNC(ts) => out.extend(timesync_reply(t, sender, ts)),
            MavMessage::PING(p) => out.extend(ping_reply(sender, p)),
            MavMessage::REQUEST_DATA_STREAM(r) if self.sim.flavour() == AutopilotKind::ArduPilot => {
                if self.addressed(r.target_system, r.target_component) {
                    self.on_stream_request(t, sched, r);
                }
            }
            MavMessage::SET_GPS_GLOBAL_ORIGIN(o) if self.sim.flavour() == AutopilotKind::ArduPilot => {
                if o.target_system != 0 && o.target_system != self.sysid {
                    self.stats.wrong_target += 1;
                } else if self.sim.set_ekf_origin() {
                    out.push(statustext(MavSeverity::MAV_SEVERITY_INFO, "EKF3 IMU0 origin set"));
                }
            }
            #[allow(deprecated)] // MISSION_ITEM and MISSION_REQUEST: scripts still send them.
            MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_ITEM_INT(_)
            | MavMessage::MISSION_ITEM(_)
            | MavMessage::MISSION_REQUEST_LIST(_)
            | MavMessage::MISSION_REQUEST_INT(_)
            | MavMessage::MISSION_REQUEST(_)
            | MavMessage::MISSION_CLEAR_ALL(_) => {
                out.extend(self.missions.handle(t, (sender.system_id as u8, sender.component_id), msg));
            }
            // The end of a download, or of a plan we sent: nothing to do.
            MavMessage::MISSION_ACK(_) => {}
            MavMessage::HEARTBEAT(_) => {}
            _ => self.stats.ignored += 1,
        }
    }

    /// Whether a message to `system`.`component` is ours; one that is not
    /// is counted.
    fn addressed(&mut self, system: u8, component: u8) -> bool {
        let ours = self.for_us(system, component);
        if !ours {
            self.stats.wrong_target += 1;
        }
        ours
    }

    /// SET_MODE: the autopilot's custom mode, spelled its way.
    fn on_set_mode(&mut self, t: f64, m: &SET_MODE_DATA) {
        if m.target_system != self.sysid {
            self.stats.wrong_target += 1;
            return;
        }
        let base = m.base_mode.bits();
        let r = match self.sim.flavour() {
            AutopilotKind::Px4 => {
                let (main, sub) = ((m.custom_mode >> 16) as u8, (m.custom_mode >> 24) as u8);
                self.request_custom_mode(t, base, main as f32, sub as f32)
            }
            AutopilotKind::ArduPilot => self.request_custom_mode(t, base, m.custom_mode as f32, 0.0),
        };
        if r != MavResult::MAV_RESULT_ACCEPTED {
            self.stats.commands_refused += 1;
        }
    }

    /// PARAM_REQUEST_LIST: every parameter, in index order.
    fn send_all_params(&self, out: &mut Vec<MavMessage>) {
        for i in 0..self.sim.params().len() {
            if let Some(v) = self.encoding.value_message(self.sim.params(), i) {
                out.push(MavMessage::PARAM_VALUE(v));
            }
        }
    }

    /// PARAM_REQUEST_READ: one parameter by index, or by name when the index is negative.
    fn on_param_read(&mut self, r: &PARAM_REQUEST_READ_DATA, out: &mut Vec<MavMessage>) {
        let index = if r.param_index >= 0 {
            Some(r.param_index as usize)
        } else {
            self.sim.params().index_of(&param_name(&r.param_id[..]))
        };
        match index.and_then(|i| self.encoding.value_message(self.sim.params(), i)) {
            Some(v) => out.push(MavMessage::PARAM_VALUE(v)),
            None => self.stats.ignored += 1,
        }
    }

    /// PARAM_SET: the new value echoed, or a warning and the value in force.
    fn on_param_set(&mut self, s: &PARAM_SET_DATA, out: &mut Vec<MavMessage>) {
        let name = param_name(&s.param_id[..]);
        let set = self
            .encoding
            .decode(self.sim.params(), &name, s.param_value)
            .and_then(|v| self.sim.set_param(&name, v));
        match set {
            Ok(i) => {
                if let Some(v) = self.encoding.value_message(self.sim.params(), i) {
                    out.push(MavMessage::PARAM_VALUE(v));
                }
            }
            Err(e) => {
                tracing::debug!(%e, "PARAM_SET refused");
                out.push(statustext(MavSeverity::MAV_SEVERITY_WARNING, &e.to_string()));
                // Echo the value in force so the client sees the refusal.
                if let Some(v) = self
                    .sim
                    .params()
                    .index_of(&name)
                    .and_then(|i| self.encoding.value_message(self.sim.params(), i))
                {
                    out.push(MavMessage::PARAM_VALUE(v));
                }
            }
        }
    }

    /// REQUEST_DATA_STREAM: ArduPilot's stream groups (PX4 ignores this message).
    fn on_stream_request(&mut self, t: f64, sched: &mut Scheduler, r: &REQUEST_DATA_STREAM_DATA) {
        let group: &[u32] = match r.req_stream_id as u32 {
            0 => &[],
            2 => &[ids::SYS_STATUS, ids::GPS_RAW_INT],
            6 => &[ids::LOCAL_POSITION_NED, ids::GLOBAL_POSITION_INT],
            10 => &[ids::ATTITUDE],
            12 => &[ids::EXTENDED_SYS_STATE, ids::HOME_POSITION],
            _ => {
                self.stats.ignored += 1;
                return;
            }
        };
        sched.set_group_rate(t, group, r.req_message_rate as f64, r.start_stop != 0);
    }
}

/// The answer to a TIMESYNC request (tc1 = 0): our clock, their ts1 echoed.
fn timesync_reply(t: f64, sender: &MavHeader, ts: &TIMESYNC_DATA) -> Option<MavMessage> {
    (ts.tc1 == 0).then_some(MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: (t * 1e9) as i64,
        ts1: ts.ts1,
        target_system: sender.system_id as u8,
        target_component: sender.component_id,
    }))
}

/// The answer to a PING request (target 0); a reply to a ping of ours gets none.
fn ping_reply(sender: &MavHeader, p: &PING_DATA) -> Option<MavMessage> {
    (p.target_system == 0 && p.target_component == 0).then_some(MavMessage::PING(PING_DATA {
        time_usec: p.time_usec,
        seq: p.seq,
        target_system: sender.system_id as u8,
        target_component: sender.component_id,
    }))
}
