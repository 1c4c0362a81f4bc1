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
                if !self.for_us(c.target_system, c.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
                let p = [c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7];
                self.command(t, sched, sender, c.command, p, out);
            }
            MavMessage::COMMAND_INT(c) => {
                if !self.for_us(c.target_system, c.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
                let p = [c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z];
                self.command(t, sched, sender, c.command, p, out);
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                if !self.for_us(sp.target_system, sp.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
                self.setpoint(t, sp, out);
            }
            MavMessage::SET_MODE(m) => {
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
            MavMessage::PARAM_REQUEST_LIST(r) => {
                if !self.for_us(r.target_system, r.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
                for i in 0..self.sim.params().len() {
                    if let Some(v) = self.encoding.value_message(self.sim.params(), i) {
                        out.push(MavMessage::PARAM_VALUE(v));
                    }
                }
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                if !self.for_us(r.target_system, r.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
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
            MavMessage::PARAM_SET(s) => {
                if !self.for_us(s.target_system, s.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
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
            MavMessage::TIMESYNC(ts) => {
                // A request carries tc1 = 0; answer with our clock, echo ts1.
                if ts.tc1 == 0 {
                    out.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                        tc1: (t * 1e9) as i64,
                        ts1: ts.ts1,
                        target_system: sender.system_id as u8,
                        target_component: sender.component_id,
                    }));
                }
            }
            MavMessage::PING(p) => {
                // target 0 = a request; otherwise a reply to a ping of ours.
                if p.target_system == 0 && p.target_component == 0 {
                    out.push(MavMessage::PING(PING_DATA {
                        time_usec: p.time_usec,
                        seq: p.seq,
                        target_system: sender.system_id as u8,
                        target_component: sender.component_id,
                    }));
                }
            }
            MavMessage::REQUEST_DATA_STREAM(r) if self.sim.flavour() == AutopilotKind::ArduPilot => {
                if !self.for_us(r.target_system, r.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
                // ArduPilot's stream groups (PX4 ignores this message).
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
            MavMessage::SET_GPS_GLOBAL_ORIGIN(o) if self.sim.flavour() == AutopilotKind::ArduPilot => {
                if o.target_system != 0 && o.target_system != self.sysid {
                    self.stats.wrong_target += 1;
                    return;
                }
                if self.sim.set_ekf_origin() {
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
}
