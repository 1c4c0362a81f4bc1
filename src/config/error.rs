//! The loaders' errors and the checks they share: each refusal names the
//! key, the value and the reason.

use super::limits;
use crate::core::trajectory::Trajectory;
use std::path::{Path, PathBuf};

/// Why a configuration is refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {key} = {value}: {reason}")]
    Invalid {
        path: PathBuf,
        key: String,
        value: String,
        reason: String,
    },
}

/// A failed check before the file name is known.
#[derive(Debug, Clone, PartialEq)]
pub struct Invalid {
    pub key: String,
    pub value: String,
    pub reason: String,
}

impl Invalid {
    pub fn new(key: &str, value: impl std::fmt::Debug, reason: &str) -> Invalid {
        Invalid {
            key: key.to_string(),
            value: format!("{value:?}"),
            reason: reason.to_string(),
        }
    }

    pub fn in_file(self, path: &Path) -> ConfigError {
        ConfigError::Invalid {
            path: path.to_path_buf(),
            key: self.key,
            value: self.value,
            reason: self.reason,
        }
    }
}

/// `Ok` when `ok`, else an [`Invalid`] naming the key and value.
pub fn ensure(ok: bool, key: &str, value: impl std::fmt::Debug, reason: &str) -> Result<(), Invalid> {
    if ok {
        Ok(())
    } else {
        Err(Invalid::new(key, value, reason))
    }
}

/// Every entry finite and > 0.
pub fn ensure_positive(key: &str, v: &[f64]) -> Result<(), Invalid> {
    ensure(
        v.iter().all(|x| x.is_finite() && *x > 0.0),
        key,
        v,
        "every entry must be finite and > 0",
    )
}

/// Every entry finite, > 0 and at most `max`.
pub fn ensure_positive_at_most(key: &str, v: &[f64], max: f64) -> Result<(), Invalid> {
    ensure(
        v.iter().all(|x| x.is_finite() && *x > 0.0 && *x <= max),
        key,
        v,
        &format!("every entry must be > 0 and at most {max}"),
    )
}

/// Every entry finite with magnitude at most `max`.
pub fn ensure_abs_at_most(key: &str, v: &[f64], max: f64) -> Result<(), Invalid> {
    ensure(
        v.iter().all(|x| x.is_finite() && x.abs() <= max),
        key,
        v,
        &format!("every entry must be finite and within +-{max}"),
    )
}

/// Every entry finite and >= 0.
pub fn ensure_non_negative(key: &str, v: &[f64]) -> Result<(), Invalid> {
    ensure(
        v.iter().all(|x| x.is_finite() && *x >= 0.0),
        key,
        v,
        "every entry must be finite and >= 0",
    )
}

/// Every entry finite.
pub fn ensure_finite(key: &str, v: &[f64]) -> Result<(), Invalid> {
    ensure(v.iter().all(|x| x.is_finite()), key, v, "every entry must be finite")
}

/// `v` finite and in `[lo, hi]`; `unit` completes the reason.
pub fn ensure_in(key: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), Invalid> {
    ensure(
        v.is_finite() && (lo..=hi).contains(&v),
        key,
        v,
        &format!("must be in [{lo}, {hi}]{unit}"),
    )
}

/// A duration key in seconds, in `[lo_s, hi_s]` (`hi_s` at most
/// [`limits::MAX_DURATION_S`]), converted without a panic.
pub fn duration_in(key: &str, seconds: f64, lo_s: f64, hi_s: f64) -> Result<std::time::Duration, Invalid> {
    let hi_s = hi_s.min(limits::MAX_DURATION_S);
    ensure_in(key, seconds, lo_s, hi_s, " s")?;
    std::time::Duration::try_from_secs_f64(seconds).map_err(|e| Invalid::new(key, seconds, &e.to_string()))
}

/// A MAVLink system or component id: 1..255 (0 is the broadcast address).
pub fn ensure_mav_id(key: &str, id: u8) -> Result<(), Invalid> {
    ensure(id != 0, key, id, "must be in 1..255 (0 is the broadcast id)")
}

/// A trajectory a multicopter can fly: its peak speeds, acceleration, yaw
/// rate and extent within [`limits`]. `key` names the trajectory's table.
pub fn ensure_flyable(key: &str, trajectory: &Trajectory) -> Result<(), Invalid> {
    let p = trajectory.peak_kinematics();
    use limits::*;
    for (what, v, max, unit) in [
        ("horizontal speed", p.speed_xy, MAX_SPEED_MPS, "m/s"),
        ("vertical speed", p.speed_z, MAX_VERTICAL_SPEED_MPS, "m/s"),
        ("acceleration", p.accel, MAX_ACCEL_MPS2, "m/s^2"),
        ("yaw rate", p.yaw_rate, MAX_YAW_RATE_RADPS, "rad/s"),
        ("distance from the origin", p.extent, MAX_EXTENT_M, "m"),
    ] {
        if !(v.is_finite() && v <= max) {
            return Err(Invalid {
                key: key.to_string(),
                value: format!("{trajectory:?}"),
                reason: format!("demands a {what} of {v:.4e} {unit}; a multicopter flies at most {max} {unit}"),
            });
        }
    }
    Ok(())
}
