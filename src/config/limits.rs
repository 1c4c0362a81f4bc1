//! Documented ranges shared by every loader (profiles, bridge configs,
//! missions, fault files) and the command line. A value outside them is a
//! unit slip or a typo, refused with the key, the value and the reason.

/// Longest duration any key or option takes (s): one day. It also keeps
/// every duration far inside what `std::time::Duration` holds.
pub const MAX_DURATION_S: f64 = 86_400.0;
/// Fastest horizontal speed a multicopter is asked for (m/s).
pub const MAX_SPEED_MPS: f64 = 25.0;
/// Fastest vertical speed (m/s).
pub const MAX_VERTICAL_SPEED_MPS: f64 = 10.0;
/// Highest acceleration a trajectory may demand (m/s^2, about 2 g).
pub const MAX_ACCEL_MPS2: f64 = 20.0;
/// Fastest yaw rate (rad/s, one turn a second).
pub const MAX_YAW_RATE_RADPS: f64 = std::f64::consts::TAU;
/// Largest distance from the origin a position may have (m).
pub const MAX_EXTENT_M: f64 = 10_000.0;
/// Largest gain, model coefficient or adaptation weight (dimensionless
/// or per second): far beyond any tuning, short of overflowing a step.
pub const MAX_GAIN: f64 = 1e6;
/// Strongest wind or gust (m/s).
pub const MAX_WIND_MPS: f64 = 30.0;
/// Largest jump gate (m/s): past it a reset is flown rather than seen.
pub const MAX_JUMP_GATE_MPS: f64 = 50.0;
