//! PX4: OFFBOARD mode (PROTOCOLS.md). `custom_mode = main << 16 | sub << 24`;
//! DO_SET_MODE takes the main and sub modes as small numbers in params 2 and 3
//! (PX4 casts each to a byte, so the packed word would be read as 0).

use super::{Backend, Mode};
use crate::config::companion::AutopilotKind;

/// Main modes.
pub const MAIN_POSCTL: u8 = 3;
pub const MAIN_AUTO: u8 = 4;
pub const MAIN_OFFBOARD: u8 = 6;
/// AUTO sub modes.
pub const SUB_AUTO_LOITER: u8 = 3;
pub const SUB_AUTO_LAND: u8 = 6;

/// Base-mode flags of DO_SET_MODE param 1.
const CUSTOM_MODE_ENABLED: f32 = 1.0;
const ARMED: f32 = 128.0;

/// `(main, sub)` of a HEARTBEAT `custom_mode`.
pub fn split(custom_mode: u32) -> (u8, u8) {
    (((custom_mode >> 16) & 0xFF) as u8, ((custom_mode >> 24) & 0xFF) as u8)
}

/// `custom_mode` of `(main, sub)`.
pub fn pack(main: u8, sub: u8) -> u32 {
    (main as u32) << 16 | (sub as u32) << 24
}

#[derive(Debug, Clone, Copy, Default)]
pub struct Px4;

impl Backend for Px4 {
    fn kind(&self) -> AutopilotKind {
        AutopilotKind::Px4
    }

    fn set_mode_params(&self, mode: Mode, armed: bool) -> [f32; 3] {
        let base = CUSTOM_MODE_ENABLED + if armed { ARMED } else { 0.0 };
        let (main, sub) = match mode {
            Mode::Control => (MAIN_OFFBOARD, 0),
            Mode::Hold => (MAIN_AUTO, SUB_AUTO_LOITER),
            Mode::Land => (MAIN_AUTO, SUB_AUTO_LAND),
        };
        [base, main as f32, sub as f32]
    }

    fn is_mode(&self, custom_mode: u32, mode: Mode) -> bool {
        let (main, sub) = split(custom_mode);
        match mode {
            Mode::Control => main == MAIN_OFFBOARD,
            Mode::Hold => main == MAIN_AUTO && sub == SUB_AUTO_LOITER,
            Mode::Land => main == MAIN_AUTO && sub == SUB_AUTO_LAND,
        }
    }

    fn mode_name(&self, custom_mode: u32) -> String {
        let (main, sub) = split(custom_mode);
        let name = match main {
            1 => "MANUAL",
            2 => "ALTCTL",
            3 => "POSCTL",
            4 => match sub {
                1 => "AUTO.READY",
                2 => "AUTO.TAKEOFF",
                3 => "AUTO.LOITER",
                4 => "AUTO.MISSION",
                5 => "AUTO.RTL",
                6 => "AUTO.LAND",
                _ => "AUTO",
            },
            5 => "ACRO",
            6 => "OFFBOARD",
            7 => "STABILIZED",
            _ => return format!("custom_mode 0x{custom_mode:08X}"),
        };
        name.to_string()
    }

    fn takeoff_params(&self, _height_m: f64) -> Option<[f32; 7]> {
        // The velocity setpoints climb in OFFBOARD; PX4's own take-off would
        // use MIS_TAKEOFF_ALT and leave OFFBOARD.
        None
    }

    /// CURRENT_MODE: PX4 refuses a HEARTBEAT interval
    /// (`MavlinkReceiver::set_message_interval`) but streams CURRENT_MODE
    /// (1.15 and later) at the rate asked, on each vehicle_status update.
    fn mode_message_id(&self) -> u32 {
        436
    }

    /// Besides the fix: EKF2's flags (a horizontal position or none) and
    /// ODOMETRY, whose `reset_counter` counts its resets.
    fn health_streams(&self) -> &'static [(u32, f64, &'static str)] {
        &[(24, 10.0, "GPS_RAW_INT"), (230, 5.0, "ESTIMATOR_STATUS"), (331, 10.0, "ODOMETRY")]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_switch_params_are_small_numbers() {
        let p = Px4;
        assert_eq!(p.set_mode_params(Mode::Control, false), [1.0, 6.0, 0.0]);
        assert_eq!(p.set_mode_params(Mode::Control, true), [129.0, 6.0, 0.0]);
        assert_eq!(p.set_mode_params(Mode::Hold, true), [129.0, 4.0, 3.0]);
        assert_eq!(p.set_mode_params(Mode::Land, true), [129.0, 4.0, 6.0]);
    }

    #[test]
    fn heartbeat_modes_decode() {
        let p = Px4;
        assert!(p.is_mode(pack(6, 0), Mode::Control));
        assert!(!p.is_mode(pack(3, 0), Mode::Control));
        assert!(p.is_mode(pack(4, 3), Mode::Hold));
        assert!(!p.is_mode(pack(4, 6), Mode::Hold));
        assert!(p.is_mode(pack(4, 6), Mode::Land));
        assert_eq!(p.mode_name(pack(4, 3)), "AUTO.LOITER");
        assert_eq!(p.mode_name(pack(6, 0)), "OFFBOARD");
        assert_eq!(p.mode_name(pack(3, 0)), "POSCTL");
        assert_eq!(split(0x0306_0000), (6, 3));
        assert!(p.takeoff_params(1.0).is_none());
    }
}
