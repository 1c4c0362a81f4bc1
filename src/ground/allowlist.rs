//! Who may act on the autopilot: what a system id outside
//! `ground.allowed_system_ids` may still send (a read-only observer's needs).

use super::frame::AnyFrame;

/// What a system id not in `ground.allowed_system_ids` may send to the
/// autopilot: what a read-only observer needs (its heartbeat, reading
/// parameters, downloading the mission, asking for telemetry streams and
/// message intervals, time sync). Everything else from such a system is
/// held back from the autopilot (an allowlist: ids of other dialects, the
/// PX4 shell, signing setup, log erase, RTK and vision inputs included).
pub const OBSERVER_MESSAGES: &[(u32, &str)] = &[
    (0, "HEARTBEAT"),
    (2, "SYSTEM_TIME"),
    (20, "PARAM_REQUEST_READ"),
    (21, "PARAM_REQUEST_LIST"),
    (40, "MISSION_REQUEST"),
    (43, "MISSION_REQUEST_LIST"),
    (47, "MISSION_ACK"),
    (51, "MISSION_REQUEST_INT"),
    (66, "REQUEST_DATA_STREAM"),
    (111, "TIMESYNC"),
];

/// The commands (COMMAND_LONG or COMMAND_INT) an observer may send: they
/// only ask for messages.
pub const OBSERVER_COMMANDS: &[(u16, &str)] = &[
    (511, "MAV_CMD_SET_MESSAGE_INTERVAL"),
    (512, "MAV_CMD_REQUEST_MESSAGE"),
    (519, "MAV_CMD_REQUEST_PROTOCOL_VERSION"),
    (520, "MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES"),
];

/// Whether a system id not allowed to act may send `f` to the autopilot
/// (see [`OBSERVER_MESSAGES`], [`OBSERVER_COMMANDS`]).
pub fn observer_may_send(f: &AnyFrame) -> bool {
    match f.command_id() {
        Some(c) => OBSERVER_COMMANDS.iter().any(|(i, _)| *i == c),
        None => OBSERVER_MESSAGES.iter().any(|(i, _)| *i == f.msg_id()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observer_messages_are_named_as_the_dialect_names_them() {
        use ::mavlink::dialects::common::{MavCmd, MavMessage};
        use ::mavlink::Message;
        for (id, name) in OBSERVER_MESSAGES {
            let m = MavMessage::default_message_from_id(*id).unwrap();
            assert_eq!(m.message_name(), *name, "{id}");
        }
        for (id, name) in OBSERVER_COMMANDS {
            let c = <MavCmd as num_traits::FromPrimitive>::from_u16(*id).unwrap();
            assert_eq!(format!("{c:?}"), *name, "{id}");
        }
    }
}
