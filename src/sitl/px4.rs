//! PX4's conventions: flight modes as `custom_mode = main << 16 | sub << 24`,
//! the parameters the SITL honours, and how DO_SET_MODE's floats become
//! mode bytes.

use super::params::{ParamDef, ParamKind};

/// PX4 main modes (`PX4_CUSTOM_MAIN_MODE_*`).
pub mod main_mode {
    pub const MANUAL: u8 = 1;
    pub const ALTCTL: u8 = 2;
    pub const POSCTL: u8 = 3;
    pub const AUTO: u8 = 4;
    pub const ACRO: u8 = 5;
    pub const OFFBOARD: u8 = 6;
    pub const STABILIZED: u8 = 7;
}

/// PX4 AUTO sub modes (`PX4_CUSTOM_SUB_MODE_AUTO_*`).
pub mod auto_sub {
    pub const READY: u8 = 1;
    pub const TAKEOFF: u8 = 2;
    pub const LOITER: u8 = 3;
    pub const MISSION: u8 = 4;
    pub const RTL: u8 = 5;
    pub const LAND: u8 = 6;
}

/// The PX4 modes this SITL flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Px4Mode {
    Posctl,
    Takeoff,
    Loiter,
    Land,
    Offboard,
}

/// What a (main, sub) pair asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModeRequest {
    Mode(Px4Mode),
    /// Main mode 0: PX4 acknowledges without changing anything.
    NoChange,
    /// A PX4 mode that needs what the SITL lacks (RC sticks, a mission).
    NotAvailable,
    /// Not a PX4 mode.
    Invalid,
}

impl Px4Mode {
    pub fn main_sub(self) -> (u8, u8) {
        match self {
            Px4Mode::Posctl => (main_mode::POSCTL, 0),
            Px4Mode::Takeoff => (main_mode::AUTO, auto_sub::TAKEOFF),
            Px4Mode::Loiter => (main_mode::AUTO, auto_sub::LOITER),
            Px4Mode::Land => (main_mode::AUTO, auto_sub::LAND),
            Px4Mode::Offboard => (main_mode::OFFBOARD, 0),
        }
    }

    /// HEARTBEAT.custom_mode.
    pub fn custom_mode(self) -> u32 {
        let (main, sub) = self.main_sub();
        (main as u32) << 16 | (sub as u32) << 24
    }

    pub fn name(self) -> &'static str {
        match self {
            Px4Mode::Posctl => "POSCTL",
            Px4Mode::Takeoff => "AUTO.TAKEOFF",
            Px4Mode::Loiter => "AUTO.LOITER",
            Px4Mode::Land => "AUTO.LAND",
            Px4Mode::Offboard => "OFFBOARD",
        }
    }

    pub fn from_name(name: &str) -> Option<Px4Mode> {
        let n = name.trim().to_ascii_uppercase();
        Some(match n.as_str() {
            "POSCTL" | "POSITION" => Px4Mode::Posctl,
            "AUTO.TAKEOFF" | "TAKEOFF" => Px4Mode::Takeoff,
            "AUTO.LOITER" | "LOITER" | "HOLD" => Px4Mode::Loiter,
            "AUTO.LAND" | "LAND" => Px4Mode::Land,
            "OFFBOARD" => Px4Mode::Offboard,
            _ => return None,
        })
    }

    /// Decode a (main, sub) pair.
    pub fn request(main: u8, sub: u8) -> ModeRequest {
        use main_mode::*;
        match (main, sub) {
            (0, _) => ModeRequest::NoChange,
            (POSCTL, _) => ModeRequest::Mode(Px4Mode::Posctl),
            (OFFBOARD, _) => ModeRequest::Mode(Px4Mode::Offboard),
            (AUTO, auto_sub::TAKEOFF) => ModeRequest::Mode(Px4Mode::Takeoff),
            (AUTO, auto_sub::LOITER) => ModeRequest::Mode(Px4Mode::Loiter),
            (AUTO, auto_sub::LAND) => ModeRequest::Mode(Px4Mode::Land),
            (AUTO, auto_sub::READY | auto_sub::MISSION | auto_sub::RTL) => ModeRequest::NotAvailable,
            (MANUAL | ALTCTL | ACRO | STABILIZED, _) => ModeRequest::NotAvailable,
            _ => ModeRequest::Invalid,
        }
    }

    /// Decode HEARTBEAT/SET_MODE custom_mode.
    pub fn request_custom(custom_mode: u32) -> ModeRequest {
        Px4Mode::request((custom_mode >> 16) as u8, (custom_mode >> 24) as u8)
    }
}

/// PX4 casts DO_SET_MODE's float params to bytes: the C conversion goes
/// through a 32-bit integer and keeps the low byte, so the packed word
/// 0x60000 sent as param2 becomes main mode 0. Rust's `as u8` saturates
/// instead, hence this helper.
pub fn param_to_byte(p: f32) -> u8 {
    if p.is_finite() {
        (p as i64) as u8
    } else {
        0
    }
}

/// `COM_OBL_RC_ACT`: what offboard loss does (no RC here, so every
/// position-type choice ends in hold, as PX4 does without sticks).
pub fn offboard_loss_action_is_land(com_obl_rc_act: f64) -> bool {
    com_obl_rc_act.round() as i64 == 4
}

/// The parameters the PX4 flavour uses, with PX4's defaults.
pub const PARAMS: &[ParamDef] = &[
    ParamDef::float("COM_OF_LOSS_T", 1.0, 0.0, 60.0),
    ParamDef::int("COM_OBL_RC_ACT", 0.0, 0.0, 7.0),
    ParamDef::float("COM_DISARM_LAND", 2.0, -1.0, 20.0),
    ParamDef::float("COM_DISARM_PRFLT", 10.0, -1.0, 60.0),
    ParamDef::float("MIS_TAKEOFF_ALT", 2.5, 0.0, 100.0),
    ParamDef::float("MPC_TKO_SPEED", 1.5, 0.2, 5.0),
    ParamDef::float("MPC_LAND_SPEED", 0.7, 0.2, 5.0),
    ParamDef::float("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0),
    ParamDef::float("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0),
    ParamDef::float("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0),
    ParamDef::float("MPC_XY_P", 0.95, 0.0, 2.0),
    ParamDef::float("MPC_Z_P", 1.0, 0.0, 1.5),
    ParamDef::float("MC_YAW_P", 2.8, 0.0, 5.0),
    ParamDef::float("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0),
    ParamDef::float("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0),
    ParamDef::float("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0),
    ParamDef::float("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0),
    ParamDef::float("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0),
    ParamDef::float("MPC_ACC_HOR_MAX", 5.0, 2.0, 15.0),
    // What `quadapt doctor` reads (PX4's defaults): 0 drops every
    // SET_POSITION_TARGET_* from a companion.
    ParamDef::int("MAV_FWDEXTSP", 1.0, 0.0, 1.0),
    // Instance 0 is the ground-station link (Normal), 1 the companion's (Onboard).
    ParamDef::int("MAV_0_MODE", 0.0, 0.0, 13.0),
    ParamDef::int("MAV_1_MODE", 2.0, 0.0, 13.0),
    ParamDef::int("MAV_0_FORWARD", 1.0, 0.0, 1.0),
    ParamDef::int("MAV_1_FORWARD", 0.0, 0.0, 1.0),
    // Bits: 1 mission, 2 hold, 4 offboard (exempt from the RC / data-link loss failsafe).
    ParamDef::int("COM_RCL_EXCEPT", 0.0, 0.0, 7.0),
    ParamDef::int("COM_DLL_EXCEPT", 0.0, 0.0, 7.0),
    ParamDef::int("COM_RC_IN_MODE", 3.0, 0.0, 4.0),
    ParamDef::int("NAV_RCL_ACT", 2.0, 0.0, 6.0),
    ParamDef::int("NAV_DLL_ACT", 0.0, 0.0, 6.0),
    ParamDef {
        name: "MAV_SYS_ID",
        default: 1.0,
        kind: ParamKind::Int,
        min: 1.0,
        max: 250.0,
        read_only: true,
    },
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn custom_mode_encoding_round_trips() {
        for m in [Px4Mode::Posctl, Px4Mode::Takeoff, Px4Mode::Loiter, Px4Mode::Land, Px4Mode::Offboard] {
            assert_eq!(Px4Mode::request_custom(m.custom_mode()), ModeRequest::Mode(m));
            assert_eq!(Px4Mode::from_name(m.name()), Some(m));
        }
        assert_eq!(Px4Mode::Offboard.custom_mode(), 0x0006_0000);
        assert_eq!(Px4Mode::Loiter.custom_mode(), 0x0304_0000);
        assert_eq!(Px4Mode::Land.custom_mode(), 0x0604_0000);
    }

    #[test]
    fn set_mode_params_are_cast_like_px4() {
        assert_eq!(param_to_byte(6.0), 6);
        assert_eq!(param_to_byte(0x60000 as f32), 0);
        assert_eq!(param_to_byte(f32::NAN), 0);
        assert_eq!(Px4Mode::request(param_to_byte(393216.0), 0), ModeRequest::NoChange);
        assert_eq!(Px4Mode::request(1, 0), ModeRequest::NotAvailable);
        assert_eq!(Px4Mode::request(4, 4), ModeRequest::NotAvailable);
        assert_eq!(Px4Mode::request(42, 0), ModeRequest::Invalid);
        assert_eq!(Px4Mode::request(4, 9), ModeRequest::Invalid);
    }
}
