//! Where the target system and component sit in the payload of every
//! message of the ardupilotmega dialect (common included) that carries
//! them, so that a frame is forwarded by its header and payload bytes
//! whether or not our dialect decodes it, as mavlink-router does: an
//! ardupilotmega-only message, or a known one with a value outside the
//! common dialect (COMMAND_LONG with MAV_CMD_DO_START_MAG_CAL). Generated
//! from the dialect's definitions (wire order: fields sorted by size,
//! extensions last). Pure.

/// (message id, target_system offset, target_component offset or 255 for none).
pub const TARGET_OFFSETS: &[(u32, u8, u8)] = &[
    (4, 12, 13),     // PING
    (5, 0, 255),     // CHANGE_OPERATOR_CONTROL
    (11, 4, 255),    // SET_MODE
    (20, 2, 3),      // PARAM_REQUEST_READ
    (21, 0, 1),      // PARAM_REQUEST_LIST
    (23, 4, 5),      // PARAM_SET
    (37, 4, 5),      // MISSION_REQUEST_PARTIAL_LIST
    (38, 4, 5),      // MISSION_WRITE_PARTIAL_LIST
    (39, 32, 33),    // MISSION_ITEM
    (40, 2, 3),      // MISSION_REQUEST
    (41, 2, 3),      // MISSION_SET_CURRENT
    (43, 0, 1),      // MISSION_REQUEST_LIST
    (44, 2, 3),      // MISSION_COUNT
    (45, 0, 1),      // MISSION_CLEAR_ALL
    (47, 0, 1),      // MISSION_ACK
    (48, 12, 255),   // SET_GPS_GLOBAL_ORIGIN
    (50, 18, 19),    // PARAM_MAP_RC
    (51, 2, 3),      // MISSION_REQUEST_INT
    (54, 24, 25),    // SAFETY_SET_ALLOWED_AREA
    (66, 2, 3),      // REQUEST_DATA_STREAM
    (69, 10, 255),   // MANUAL_CONTROL (its field is `target`)
    (70, 16, 17),    // RC_CHANNELS_OVERRIDE
    (73, 32, 33),    // MISSION_ITEM_INT
    (75, 30, 31),    // COMMAND_INT
    (76, 30, 31),    // COMMAND_LONG
    (77, 8, 9),      // COMMAND_ACK
    (82, 36, 37),    // SET_ATTITUDE_TARGET
    (84, 50, 51),    // SET_POSITION_TARGET_LOCAL_NED
    (86, 50, 51),    // SET_POSITION_TARGET_GLOBAL_INT
    (110, 1, 2),     // FILE_TRANSFER_PROTOCOL
    (117, 4, 5),     // LOG_REQUEST_LIST
    (119, 10, 11),   // LOG_REQUEST_DATA
    (121, 0, 1),     // LOG_ERASE
    (122, 0, 1),     // LOG_REQUEST_END
    (123, 0, 1),     // GPS_INJECT_DATA
    (139, 41, 42),   // SET_ACTUATOR_CONTROL_TARGET
    (151, 6, 7),     // SET_MAG_OFFSETS
    (154, 6, 7),     // DIGICAM_CONFIGURE
    (155, 4, 5),     // DIGICAM_CONTROL
    (156, 0, 1),     // MOUNT_CONFIGURE
    (157, 12, 13),   // MOUNT_CONTROL
    (158, 12, 13),   // MOUNT_STATUS
    (160, 8, 9),     // FENCE_POINT
    (161, 0, 1),     // FENCE_FETCH_POINT
    (175, 14, 15),   // RALLY_POINT
    (176, 0, 1),     // RALLY_FETCH_POINT
    (179, 26, 255),  // CAMERA_STATUS
    (180, 42, 255),  // CAMERA_FEEDBACK
    (183, 0, 1),     // AUTOPILOT_VERSION_REQUEST
    (184, 4, 5),     // REMOTE_LOG_DATA_BLOCK
    (185, 4, 5),     // REMOTE_LOG_BLOCK_STATUS
    (186, 0, 1),     // LED_CONTROL
    (200, 40, 41),   // GIMBAL_REPORT
    (201, 12, 13),   // GIMBAL_CONTROL
    (214, 6, 7),     // GIMBAL_TORQUE_CMD_REPORT
    (216, 0, 1),     // GOPRO_GET_REQUEST
    (218, 0, 1),     // GOPRO_SET_REQUEST
    (243, 52, 255),  // SET_HOME_POSITION
    (248, 3, 4),     // V2_EXTENSION
    (256, 8, 9),     // SETUP_SIGNING
    (258, 0, 1),     // PLAY_TUNE
    (266, 2, 3),     // LOGGING_DATA
    (267, 2, 3),     // LOGGING_DATA_ACKED
    (268, 2, 3),     // LOGGING_ACK
    (282, 32, 33),   // GIMBAL_MANAGER_SET_ATTITUDE
    (284, 30, 31),   // GIMBAL_DEVICE_SET_ATTITUDE
    (285, 38, 39),   // GIMBAL_DEVICE_ATTITUDE_STATUS
    (286, 50, 51),   // AUTOPILOT_STATE_FOR_GIMBAL_DEVICE
    (287, 20, 21),   // GIMBAL_MANAGER_SET_PITCHYAW
    (288, 20, 21),   // GIMBAL_MANAGER_SET_MANUAL_CONTROL
    (296, 36, 37),   // GLOBAL_POSITION_SENSOR
    (320, 2, 3),     // PARAM_EXT_REQUEST_READ
    (321, 0, 1),     // PARAM_EXT_REQUEST_LIST
    (323, 0, 1),     // PARAM_EXT_SET
    (345, 2, 3),     // PARAM_ERROR
    (385, 2, 3),     // TUNNEL
    (386, 4, 5),     // CAN_FRAME
    (387, 4, 5),     // CANFD_FRAME
    (388, 32, 33),   // CAN_FILTER_MODIFY
    (11000, 4, 5),   // DEVICE_OP_READ
    (11002, 4, 5),   // DEVICE_OP_WRITE
    (11004, 8, 9),   // SECURE_COMMAND
    (11033, 16, 17), // OSD_PARAM_CONFIG
    (11035, 4, 5),   // OSD_PARAM_SHOW_CONFIG
    (12900, 0, 1),   // OPEN_DRONE_ID_BASIC_ID
    (12901, 30, 31), // OPEN_DRONE_ID_LOCATION
    (12902, 4, 5),   // OPEN_DRONE_ID_AUTHENTICATION
    (12903, 0, 1),   // OPEN_DRONE_ID_SELF_ID
    (12904, 28, 29), // OPEN_DRONE_ID_SYSTEM
    (12905, 0, 1),   // OPEN_DRONE_ID_OPERATOR_ID
    (12915, 0, 1),   // OPEN_DRONE_ID_MESSAGE_PACK
    (12919, 16, 17), // OPEN_DRONE_ID_SYSTEM_UPDATE
    (50004, 8, 9),   // CUBEPILOT_FIRMWARE_UPDATE_START
    (50005, 4, 5),   // CUBEPILOT_FIRMWARE_UPDATE_RESP
];

/// The (target system, target component) a decoded message is addressed
/// to (a component 0 when it names none); `None` for a broadcast.
pub fn message_target(m: &::mavlink::dialects::common::MavMessage) -> Option<(u8, u8)> {
    use ::mavlink::Message;
    m.target_system_id().map(|s| (s, m.target_component_id().unwrap_or(0)))
}

/// The (target system, target component) of a whole frame of message
/// `msg_id`, read from its payload ([`TARGET_OFFSETS`]; a component 0 when
/// the message has none); `None` for a message without a target (a
/// broadcast) or bytes that are not one frame. MAVLink 2 trims trailing
/// zero bytes, so a field past the payload's end reads 0.
pub fn raw_target(msg_id: u32, raw: &[u8]) -> Option<(u8, u8)> {
    let i = TARGET_OFFSETS.binary_search_by_key(&msg_id, |(id, _, _)| *id).ok()?;
    let (_, ts, tc) = TARGET_OFFSETS[i];
    let payload = super::mavlink::raw_payload(raw)?;
    let at = |o: u8| {
        if o == 255 {
            0
        } else {
            payload.get(o as usize).copied().unwrap_or(0)
        }
    };
    Some((at(ts), at(tc)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::mavlink::encode;
    use ::mavlink::dialects::common::*;
    use ::mavlink::{MavHeader, MavlinkVersion, Message};

    #[test]
    fn the_table_is_sorted_and_agrees_with_the_common_dialect() {
        assert!(TARGET_OFFSETS.windows(2).all(|w| w[0].0 < w[1].0));
        // Every common message with a target: encoded by the crate with
        // targets 42 / 43, read back by offset.
        let mut checked = 0;
        for (id, _, tc) in TARGET_OFFSETS {
            let Some(mut m) = MavMessage::default_message_from_id(*id) else {
                continue;
            };
            let Some(ts) = m.target_system_id_mut() else { continue };
            *ts = 42;
            if let Some(c) = m.target_component_id_mut() {
                *c = 43;
            }
            let h = MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: 0,
            };
            // MAVLink 2: with the extension fields (COMMAND_ACK's targets are extensions).
            let raw = encode(MavlinkVersion::V2, h, &m);
            let want = (42, if *tc == 255 { 0 } else { 43 });
            assert_eq!(raw_target(*id, &raw), Some(want), "{}", m.message_name());
            checked += 1;
        }
        assert!(checked > 60, "{checked}");
        // ArduPilot's own: DEVICE_OP_WRITE (11002) to (1, 1).
        let mut raw = vec![0xFD, 6, 0, 0, 0, 255, 190, 0xFA, 0x2A, 0];
        raw.extend([0, 0, 0, 0, 1, 1]);
        raw.extend([0, 0]);
        assert_eq!(raw_target(11002, &raw), Some((1, 1)));
        assert_eq!(raw_target(0, &raw), None, "HEARTBEAT has no target");
        assert_eq!(raw_target(11002, &raw[..3]), None);
    }
}
