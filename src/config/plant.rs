//! A profile's `[plant]` and `[velocity_loop]` tables, and the wind and
//! parameter-step checks shared with the fault files.

use super::error::{ensure, ensure_abs_at_most, ensure_in, ensure_positive_at_most, Invalid};
use super::limits;
use crate::core::estimate_error::EstimateErrorConfig;
use crate::core::plant::{Integrator, NoiseConfig, ParamStep, PayloadStep, WindConfig};
use serde::{Deserialize, Serialize};

/// A PX4-style velocity loop: `Ku = v_max / tau`, `Kv = 1 / tau` per axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VelocityLoopFile {
    pub v_max_mps: f64,
    pub vz_max_mps: f64,
    pub yaw_rate_max_radps: f64,
    /// Time constants `[x, y, z, yaw]` of the closed velocity loop (s).
    pub tau_s: [f64; 4],
}

/// `[plant]` of a profile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantFile {
    /// Model gains; give either `ku` + `kv`, `xi`, or `velocity_loop`.
    pub ku: Option<[f64; 4]>,
    pub kv: Option<[f64; 4]>,
    pub xi: Option<[f64; 8]>,
    pub velocity_loop: Option<VelocityLoopFile>,
    #[serde(default)]
    pub integrator: Integrator,
    #[serde(default = "default_substeps")]
    pub substeps: u32,
    #[serde(default)]
    pub initial_pose: [f64; 4],
    /// Start hovering at rest at the reference's first pose instead of at
    /// `initial_pose`: how `fly` starts a mission, after its take-off and
    /// approach, so that `sim` compares laws on the flight users fly.
    #[serde(default)]
    pub start_on_reference: bool,
    pub lag_tau_s: Option<[f64; 4]>,
    #[serde(default)]
    pub delay_s: f64,
    #[serde(default)]
    pub ground_contact: bool,
    #[serde(default)]
    pub noise: NoiseConfig,
    /// The autopilot's estimate off the truth, slowly (absent: the
    /// estimate is the truth, plus `noise`).
    pub estimate_error: Option<EstimateErrorConfig>,
    #[serde(default)]
    pub wind: WindConfig,
    pub param_step: Option<ParamStep>,
    /// A payload picked up in flight (mass ratio at a time).
    pub payload_step: Option<PayloadStep>,
}

fn default_substeps() -> u32 {
    10
}

/// `[plant.wind]` of a profile or a fault file.
pub fn validate_wind(prefix: &str, w: &WindConfig) -> Result<(), Invalid> {
    ensure_abs_at_most(&format!("{prefix}.mean_mps"), &w.mean_mps, limits::MAX_WIND_MPS)?;
    ensure_in(&format!("{prefix}.gust_std_mps"), w.gust_std_mps, 0.0, limits::MAX_WIND_MPS, " m/s")?;
    ensure(
        w.gust_tau_s.is_finite() && w.gust_tau_s > 0.0 && w.gust_tau_s <= 3600.0,
        &format!("{prefix}.gust_tau_s"),
        w.gust_tau_s,
        "must be in (0, 3600] s",
    )
}

/// `[plant.param_step]` of a profile or a fault file.
pub fn validate_param_step(prefix: &str, step: &ParamStep) -> Result<(), Invalid> {
    ensure_in(&format!("{prefix}.t_s"), step.t_s, 0.0, limits::MAX_DURATION_S, " s")?;
    ensure_positive_at_most(&format!("{prefix}.ku"), &step.ku, limits::MAX_GAIN)?;
    ensure_positive_at_most(&format!("{prefix}.kv"), &step.kv, limits::MAX_GAIN)
}

/// `[plant.estimate_error]` of a profile.
pub fn validate_estimate_error(prefix: &str, e: &EstimateErrorConfig) -> Result<(), Invalid> {
    e.check()
        .map_err(|(key, value, reason)| Invalid::new(&format!("{prefix}.{key}"), value, reason))
}

#[cfg(test)]
mod tests {
    use crate::config::{embedded, Profile};
    use std::path::Path;

    #[test]
    fn an_estimate_error_out_of_range_is_refused_with_its_key() {
        let good = Profile::parse(embedded::PX4_SIH, Path::new("px4-sih.toml")).expect("the shipped profile");
        assert!(good.plant.estimate_error.is_some());
        for (from, to, key) in [
            ("vel_tau_s = [4.06,", "vel_tau_s = [0.0,", "plant.estimate_error.vel_tau_s"),
            ("pos_follow = [0.35,", "pos_follow = [-0.35,", "plant.estimate_error.pos_follow"),
            ("pos_std_m = [0.099,", "pos_std_m = [nan,", "plant.estimate_error.pos_std_m"),
        ] {
            assert!(embedded::PX4_SIH.contains(from), "{from}");
            let text = embedded::PX4_SIH.replace(from, to);
            let err = Profile::parse(&text, Path::new("px4-sih.toml")).unwrap_err().to_string();
            assert!(err.contains(key), "{err}");
        }
        let unknown = embedded::PX4_SIH.replace("seed = 30", "seed = 30\nwobble = 1.0");
        assert!(Profile::parse(&unknown, Path::new("px4-sih.toml")).is_err());
    }
}
