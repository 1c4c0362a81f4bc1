//! Profiles shipped in `sitl/`, embedded so the binary runs from anywhere.

pub const PAPER_SIM: &str = include_str!("../../sitl/paper-sim.toml");
pub const ARDRONE2: &str = include_str!("../../sitl/ardrone2.toml");
pub const PX4_X500: &str = include_str!("../../sitl/px4-x500.toml");
pub const PX4_SIH: &str = include_str!("../../sitl/px4-sih.toml");
pub const ARDUPILOT_COPTER: &str = include_str!("../../sitl/ardupilot-copter.toml");
pub const PAPER_RAW: &str = include_str!("../../sitl/paper-raw.toml");

/// Text of a shipped profile by its file path (`sitl/NAME.toml`), if it is one.
pub fn by_path(path: &std::path::Path) -> Option<&'static str> {
    match path.file_name()?.to_str()? {
        "paper-sim.toml" => Some(PAPER_SIM),
        "ardrone2.toml" => Some(ARDRONE2),
        "px4-x500.toml" => Some(PX4_X500),
        "px4-sih.toml" => Some(PX4_SIH),
        "ardupilot-copter.toml" => Some(ARDUPILOT_COPTER),
        "paper-raw.toml" => Some(PAPER_RAW),
        _ => None,
    }
}
