//! COMMAND_LONG and COMMAND_INT: arming, take-off, modes, message rates
//! and the rest, each answered with a COMMAND_ACK.

use super::replies::{ack, result};
use super::telemetry::HOME_ALT_M;
use super::Vehicle;
use crate::sitl::mavlink::telemetry::{ids, IntervalResult, Scheduler};
use crate::sitl::{px4, AutopilotKind};
use mavlink::dialects::common::*;
use mavlink::MavHeader;

impl Vehicle {
    pub(super) fn command(
        &mut self,
        t: f64,
        sched: &mut Scheduler,
        sender: &MavHeader,
        cmd: MavCmd,
        p: [f32; 7],
        out: &mut Vec<MavMessage>,
    ) {
        self.stats.commands += 1;
        tracing::debug!(?cmd, ?p, from = sender.system_id, "command");
        let mut follow_up: Option<MavMessage> = None;
        let result = match cmd {
            MavCmd::MAV_CMD_DO_SET_MODE => self.request_custom_mode(t, px4::param_to_byte(p[0]), p[1], p[2]),
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.arm_disarm(t, p[0], p[1]),
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.takeoff(t, p[6]),
            MavCmd::MAV_CMD_NAV_LAND => result(self.sim.land(t)),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = if p[0].is_finite() && p[0] >= 0.0 { p[0] as u32 } else { u32::MAX };
                match sched.set_interval_us(t, id, p[1] as f64) {
                    IntervalResult::Accepted => MavResult::MAV_RESULT_ACCEPTED,
                    IntervalResult::Unsupported => MavResult::MAV_RESULT_UNSUPPORTED,
                    IntervalResult::Denied => MavResult::MAV_RESULT_DENIED,
                }
            }
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => {
                let id = if p[0].is_finite() && p[0] >= 0.0 { p[0] as u32 } else { u32::MAX };
                if sched.supports(id) {
                    follow_up = Some(MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                        interval_us: sched.interval_us(id),
                        message_id: id as u16,
                    }));
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_UNSUPPORTED
                }
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = if p[0].is_finite() && p[0] >= 0.0 { p[0] as u32 } else { u32::MAX };
                match self.message(t, id) {
                    Some(m) => {
                        follow_up = Some(m);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => MavResult::MAV_RESULT_UNSUPPORTED,
                }
            }
            MavCmd::MAV_CMD_RUN_PREARM_CHECKS => {
                // The result of each check comes as a STATUSTEXT.
                self.sim.run_prearm_checks();
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                follow_up = self.message(t, ids::AUTOPILOT_VERSION);
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        if result != MavResult::MAV_RESULT_ACCEPTED {
            self.stats.commands_refused += 1;
            tracing::debug!(?cmd, ?result, "command refused");
        }
        out.push(ack(cmd, result, sender));
        if let Some(m) = follow_up {
            out.push(m);
        }
    }

    /// COMPONENT_ARM_DISARM: param1 1 arms, 0 disarms; param2 21196 forces.
    pub(super) fn arm_disarm(&mut self, t: f64, p1: f32, p2: f32) -> MavResult {
        let force = p2 == 21196.0;
        if p1 == 1.0 {
            result(self.sim.arm(t, force))
        } else if p1 == 0.0 {
            result(self.sim.request_disarm(force))
        } else {
            MavResult::MAV_RESULT_DENIED
        }
    }

    /// NAV_TAKEOFF: param7 is AMSL for PX4 (MAVSDK sends NaN and PX4 then
    /// uses MIS_TAKEOFF_ALT) and the height for Copter.
    pub(super) fn takeoff(&mut self, t: f64, p7: f32) -> MavResult {
        let altitude = match self.sim.flavour() {
            AutopilotKind::Px4 => (p7.is_finite() && (p7 as f64) > HOME_ALT_M).then_some(p7 as f64 - HOME_ALT_M),
            AutopilotKind::ArduPilot => (p7.is_finite() && p7 > 0.0).then_some(p7 as f64),
        };
        result(self.sim.takeoff(t, altitude))
    }
}
