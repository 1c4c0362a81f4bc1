//! ArduPilot Copter's conventions: custom_mode is the mode number, and the
//! parameters the SITL honours.

use super::params::ParamDef;

/// The Copter modes this SITL flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CopterMode {
    Stabilize,
    AltHold,
    Guided,
    Loiter,
    Land,
    Brake,
}

impl CopterMode {
    pub fn number(self) -> u32 {
        match self {
            CopterMode::Stabilize => 0,
            CopterMode::AltHold => 2,
            CopterMode::Guided => 4,
            CopterMode::Loiter => 5,
            CopterMode::Land => 9,
            CopterMode::Brake => 17,
        }
    }

    pub fn from_number(n: u32) -> Option<CopterMode> {
        Some(match n {
            0 => CopterMode::Stabilize,
            2 => CopterMode::AltHold,
            4 => CopterMode::Guided,
            5 => CopterMode::Loiter,
            9 => CopterMode::Land,
            17 => CopterMode::Brake,
            _ => return None,
        })
    }

    /// Copter modes that exist but need what the SITL lacks (a mission, a
    /// rally point, RC sticks).
    pub fn exists(n: u32) -> bool {
        matches!(n, 0..=7 | 9 | 11 | 13..=28)
    }

    pub fn name(self) -> &'static str {
        match self {
            CopterMode::Stabilize => "STABILIZE",
            CopterMode::AltHold => "ALT_HOLD",
            CopterMode::Guided => "GUIDED",
            CopterMode::Loiter => "LOITER",
            CopterMode::Land => "LAND",
            CopterMode::Brake => "BRAKE",
        }
    }

    pub fn from_name(name: &str) -> Option<CopterMode> {
        let n = name.trim().to_ascii_uppercase();
        [
            CopterMode::Stabilize,
            CopterMode::AltHold,
            CopterMode::Guided,
            CopterMode::Loiter,
            CopterMode::Land,
            CopterMode::Brake,
        ]
        .into_iter()
        .find(|m| m.name() == n)
    }
}

/// The parameters the ArduPilot flavour uses, with Copter's defaults
/// (speeds in cm/s as ArduPilot keeps them).
pub const PARAMS: &[ParamDef] = &[
    ParamDef::float("GUID_TIMEOUT", 3.0, 0.1, 5.0),
    ParamDef::float("LAND_SPEED", 50.0, 30.0, 200.0),
    ParamDef::float("WPNAV_SPEED", 1000.0, 20.0, 2000.0),
    ParamDef::float("WPNAV_SPEED_UP", 250.0, 10.0, 1000.0),
    ParamDef::float("WPNAV_SPEED_DN", 150.0, 10.0, 500.0),
    ParamDef::float("PSC_POSXY_P", 1.0, 0.5, 2.0),
    ParamDef::float("PSC_POSZ_P", 1.0, 1.0, 3.0),
    ParamDef::float("ATC_ANG_YAW_P", 4.5, 1.0, 10.0),
    ParamDef::float("WPNAV_ACCEL", 250.0, 50.0, 500.0),
    ParamDef::float("WPNAV_ACCEL_Z", 100.0, 50.0, 500.0),
    ParamDef::float("PSC_JERK_XY", 5.0, 1.0, 20.0),
    ParamDef::float("PSC_JERK_Z", 5.0, 5.0, 50.0),
    ParamDef::float("PSC_VELXY_P", 2.0, 0.1, 6.0),
    ParamDef::float("PSC_VELXY_I", 1.0, 0.02, 1.0),
    ParamDef::float("PSC_VELXY_D", 0.5, 0.0, 1.0),
    ParamDef::float("PSC_VELZ_P", 5.0, 1.0, 8.0),
    ParamDef::float("ANGLE_MAX", 3000.0, 1000.0, 8000.0),
    ParamDef::int("DISARM_DELAY", 10.0, 0.0, 127.0),
    ParamDef::float("PILOT_TKOFF_ALT", 0.0, 0.0, 1000.0),
    // What `quadapt doctor` reads (Copter 4.5's defaults; 4.7 renames
    // SYSID_MYGCS to MAV_GCS_SYSID).
    ParamDef::int("GUID_OPTIONS", 0.0, 0.0, 255.0),
    ParamDef::int("FS_GCS_ENABLE", 0.0, 0.0, 7.0),
    ParamDef::float("FS_GCS_TIMEOUT", 5.0, 2.0, 120.0),
    ParamDef::int("SYSID_MYGCS", 255.0, 1.0, 255.0),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_numbers_round_trip() {
        for n in 0..30 {
            if let Some(m) = CopterMode::from_number(n) {
                assert_eq!(m.number(), n);
                assert_eq!(CopterMode::from_name(m.name()), Some(m));
                assert!(CopterMode::exists(n));
            }
        }
        assert_eq!(CopterMode::Guided.number(), 4);
        assert_eq!(CopterMode::Loiter.number(), 5);
        assert_eq!(CopterMode::Land.number(), 9);
        assert!(!CopterMode::exists(8));
        assert!(CopterMode::exists(6) && CopterMode::from_number(6).is_none());
    }
}
