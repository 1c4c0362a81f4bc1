//! Autopilot parameter values and command results, said in words: the
//! doctor explains parameters with them, the backend a refused command. Pure.

/// `COM_OBL_RC_ACT`: what PX4 does when the offboard setpoints stop.
pub fn px4_offboard_loss_action(v: i64) -> &'static str {
    match v {
        0 => "Position mode",
        1 => "Altitude mode",
        2 => "Manual mode",
        3 => "Return",
        4 => "Land",
        5 => "Hold",
        6 => "Terminate (motors off, in the air)",
        7 => "Disarm (motors off, in the air)",
        _ => "an unknown action",
    }
}

/// The modes whose bits `COM_RCL_EXCEPT` / `COM_DLL_EXCEPT` carry.
pub const EXCEPTION_BITS: [(i64, &str); 3] = [(1, "Mission"), (2, "Hold"), (4, "Offboard")];

/// The bit of the offboard mode in `COM_RCL_EXCEPT` / `COM_DLL_EXCEPT`.
pub const OFFBOARD_EXCEPTION_BIT: i64 = 4;

/// A failsafe exception mask in words: "Hold, Offboard" or "none".
pub fn exception_bits(v: i64) -> String {
    let names: Vec<&str> = EXCEPTION_BITS.iter().filter(|(b, _)| v & b != 0).map(|(_, n)| *n).collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
    }
}

/// `COM_RC_IN_MODE`.
pub fn px4_rc_in_mode(v: i64) -> &'static str {
    match v {
        0 => "RC transmitter only",
        1 => "joystick (MAVLink MANUAL_CONTROL) only",
        2 => "RC and joystick with fallback",
        3 => "RC or joystick, whichever comes first",
        4 => "stick input disabled (no RC needed)",
        _ => "unknown",
    }
}

/// PX4 `MAV_x_MODE`.
pub fn px4_mavlink_mode(v: i64) -> &'static str {
    match v {
        0 => "Normal",
        1 => "Custom",
        2 => "Onboard",
        3 => "OSD",
        4 => "Magic",
        5 => "Config",
        7 => "Minimal",
        8 => "External Vision",
        10 => "Gimbal",
        11 => "Onboard Low Bandwidth",
        12 => "uAvionix",
        13 => "Low Bandwidth",
        _ => "unknown",
    }
}

/// ArduPilot `GUID_OPTIONS` bits in words.
pub fn guid_options(v: i64) -> String {
    const BITS: [(i64, &str); 8] = [
        (1, "allow arming from the transmitter"),
        (4, "ignore pilot yaw"),
        (8, "thrust instead of climb rate in SET_ATTITUDE_TARGET"),
        (16, "do not stabilise position XY"),
        (32, "do not stabilise velocity XY"),
        (64, "waypoint navigation for position targets"),
        (128, "allow weathervaning"),
        (256, "use SCurves for position targets"),
    ];
    let names: Vec<&str> = BITS.iter().filter(|(b, _)| v & b != 0).map(|(_, n)| *n).collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
    }
}

/// ArduPilot `FS_GCS_ENABLE`.
pub fn fs_gcs_enable(v: i64) -> &'static str {
    match v {
        0 => "disabled",
        1 => "RTL",
        2 => "RTL, or continue an AUTO mission",
        3 => "SmartRTL, else RTL",
        4 => "SmartRTL, else Land",
        5 => "Land",
        6 => "Auto DO_LAND_START, else RTL",
        7 => "Brake, else Land",
        _ => "unknown",
    }
}

/// A MAVLink version word (`major << 24 | minor << 16 | patch << 8 | type`).
pub fn firmware_version(v: u32) -> String {
    let kind = match v & 0xFF {
        0 => "dev",
        64 => "alpha",
        128 => "beta",
        192 => "rc",
        255 => "official",
        _ => "custom",
    };
    format!("{}.{}.{} {kind}", v >> 24, (v >> 16) & 0xFF, (v >> 8) & 0xFF)
}

/// What a COMMAND_ACK result means, in words a pilot understands.
pub fn command_result(result: &str) -> &'static str {
    match result.trim_start_matches("MAV_RESULT_") {
        "ACCEPTED" => "accepted",
        "TEMPORARILY_REJECTED" => "refused for now: the vehicle is not ready (a check failed; see its message)",
        "DENIED" => "denied: not allowed in this state or with these parameters",
        "UNSUPPORTED" => "not supported by this autopilot or firmware",
        "FAILED" => "tried and failed (see the vehicle's message)",
        "IN_PROGRESS" => "still in progress",
        "CANCELLED" => "cancelled",
        "COMMAND_LONG_ONLY" => "only accepted as COMMAND_LONG",
        "COMMAND_INT_ONLY" => "only accepted as COMMAND_INT",
        "COMMAND_UNSUPPORTED_MAV_FRAME" => "the frame is not supported",
        _ => "an unknown result",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_in_words() {
        assert_eq!(exception_bits(0), "none");
        assert_eq!(exception_bits(2), "Hold");
        assert_eq!(exception_bits(6), "Hold, Offboard");
        assert_eq!(px4_offboard_loss_action(0), "Position mode");
        assert_eq!(px4_offboard_loss_action(5), "Hold");
        assert_eq!(firmware_version(0x010F_00FF), "1.15.0 official");
        assert_eq!(firmware_version(0x0405_00FF), "4.5.0 official");
        assert_eq!(guid_options(0), "none");
        assert!(guid_options(48).contains("velocity XY"));
        assert!(command_result("MAV_RESULT_TEMPORARILY_REJECTED").starts_with("refused for now"));
        assert_eq!(command_result("nonsense"), "an unknown result");
        assert_eq!(px4_mavlink_mode(2), "Onboard");
    }
}
