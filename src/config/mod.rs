//! Vehicle profiles and scenarios (`sitl/*.toml`): raw serde structs with
//! `deny_unknown_fields`, validated once into the typed values the core uses.
//! An invalid file is refused with the key, the value and the reason.
//!
//! One concept a file: `error.rs` (the error type and the checks every
//! loader shares), `limits.rs` (the documented ranges), `files.rs` (TOML
//! in), `plant.rs`, `controller.rs` and `profile.rs` (a profile's tables and
//! the whole), `embedded.rs` (the shipped profiles), `companion.rs` and
//! `ground.rs` (the bridge's config), `fuzz.rs` (property-test support).

pub mod companion;
mod controller;
pub mod embedded;
mod error;
mod files;
#[cfg(test)]
pub(crate) mod fuzz;
pub mod ground;
pub mod limits;
mod plant;
mod profile;
#[cfg(test)]
mod tests;

pub use controller::ControllerFile;
pub use error::{
    duration_in, ensure, ensure_abs_at_most, ensure_finite, ensure_flyable, ensure_in, ensure_mav_id, ensure_non_negative, ensure_positive,
    ensure_positive_at_most, ConfigError, Invalid,
};
pub use files::{parse_toml, read_toml};
pub use plant::{validate_param_step, validate_wind, PlantFile, VelocityLoopFile};
pub use profile::{ensure_speed_scale, load_profile, resolve_autopilot, CommandScale, Profile, ProfileFile, SimFile, MAX_OMEGA_RADPS};
