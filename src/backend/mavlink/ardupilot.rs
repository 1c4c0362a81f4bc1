//! ArduPilot Copter: GUIDED mode (PROTOCOLS.md). `custom_mode` is the mode
//! number; DO_SET_MODE takes it in param 2 with param 1 = 1 (custom mode).
//! Take-off is the autopilot's (NAV_TAKEOFF after arming in GUIDED); velocity
//! setpoints must be re-sent inside GUID_TIMEOUT (3 s): the bridge sends one
//! every control tick.

use super::{Backend, Mode};
use crate::config::companion::AutopilotKind;

pub const STABILIZE: u32 = 0;
pub const ALT_HOLD: u32 = 2;
pub const AUTO: u32 = 3;
pub const GUIDED: u32 = 4;
pub const LOITER: u32 = 5;
pub const RTL: u32 = 6;
pub const LAND: u32 = 9;
pub const BRAKE: u32 = 17;

#[derive(Debug, Clone, Copy, Default)]
pub struct ArduPilot;

impl ArduPilot {
    fn number(mode: Mode) -> u32 {
        match mode {
            Mode::Control => GUIDED,
            // BRAKE, not LOITER: LOITER flies the pilot's sticks, and with
            // the throttle low (or no RC at all, as in ArduCopter SITL) it
            // descends into the ground (docs/faults-firmware.md). BRAKE holds
            // the position on its own.
            Mode::Hold => BRAKE,
            Mode::Land => LAND,
        }
    }
}

impl Backend for ArduPilot {
    fn kind(&self) -> AutopilotKind {
        AutopilotKind::ArduPilot
    }

    fn set_mode_params(&self, mode: Mode, _armed: bool) -> [f32; 3] {
        [1.0, ArduPilot::number(mode) as f32, 0.0]
    }

    fn is_mode(&self, custom_mode: u32, mode: Mode) -> bool {
        custom_mode == ArduPilot::number(mode)
    }

    fn mode_name(&self, custom_mode: u32) -> String {
        match custom_mode {
            STABILIZE => "STABILIZE".into(),
            ALT_HOLD => "ALT_HOLD".into(),
            AUTO => "AUTO".into(),
            GUIDED => "GUIDED".into(),
            LOITER => "LOITER".into(),
            RTL => "RTL".into(),
            LAND => "LAND".into(),
            BRAKE => "BRAKE".into(),
            n => format!("mode {n}"),
        }
    }

    fn takeoff_params(&self, height_m: f64) -> Option<[f32; 7]> {
        Some([0.0, 0.0, 0.0, f32::NAN, 0.0, 0.0, height_m as f32])
    }

    /// HEARTBEAT: ArduPilot takes an interval for it like any message.
    fn mode_message_id(&self) -> u32 {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn guided_loiter_land_numbers() {
        let a = ArduPilot;
        assert_eq!(a.set_mode_params(Mode::Control, true), [1.0, 4.0, 0.0]);
        assert_eq!(a.set_mode_params(Mode::Land, true), [1.0, 9.0, 0.0]);
        assert_eq!(a.set_mode_params(Mode::Hold, false), [1.0, 17.0, 0.0]);
        assert!(a.is_mode(4, Mode::Control));
        assert!(!a.is_mode(5, Mode::Control));
        assert_eq!(a.mode_name(9), "LAND");
        assert_eq!(a.takeoff_params(2.5).unwrap()[6], 2.5);
    }
}
