//! The vehicle's answers in MAVLink terms: COMMAND_ACK, STATUSTEXT and the
//! result and severity of the protocol-free vehicle's outcomes.

use crate::sitl::sim_vehicle::{Outcome, Severity};
use mavlink::dialects::common::*;
use mavlink::MavHeader;

/// The MAVLink result for a vehicle's outcome.
pub(super) fn result(outcome: Outcome) -> MavResult {
    match outcome {
        Outcome::Accepted => MavResult::MAV_RESULT_ACCEPTED,
        Outcome::TemporarilyRejected => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        Outcome::Denied => MavResult::MAV_RESULT_DENIED,
        Outcome::Failed => MavResult::MAV_RESULT_FAILED,
        Outcome::Unsupported => MavResult::MAV_RESULT_UNSUPPORTED,
    }
}

pub(super) fn severity(s: Severity) -> MavSeverity {
    match s {
        Severity::Critical => MavSeverity::MAV_SEVERITY_CRITICAL,
        Severity::Warning => MavSeverity::MAV_SEVERITY_WARNING,
        Severity::Info => MavSeverity::MAV_SEVERITY_INFO,
    }
}

/// Build a COMMAND_ACK to `sender`.
pub(super) fn ack(command: MavCmd, result: MavResult, sender: &MavHeader) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: sender.system_id as u8,
        target_component: sender.component_id,
    })
}

/// A STATUSTEXT (text cut to the 50 bytes MAVLink carries).
pub fn statustext(severity: MavSeverity, text: &str) -> MavMessage {
    let mut bytes = [0u8; 50];
    let src = text.as_bytes();
    let n = src.len().min(50);
    bytes[..n].copy_from_slice(&src[..n]);
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: bytes.into(),
        id: 0,
        chunk_seq: 0,
    })
}
