//! A vehicle profile (`sitl/*.toml`) as a whole: its file, the command
//! scale, the autopilot it names, and [`Profile`], validated.

use super::controller::ControllerFile;
use super::error::{
    ensure, ensure_abs_at_most, ensure_flyable, ensure_non_negative, ensure_positive, ensure_positive_at_most, ConfigError, Invalid,
};
use super::files::{parse_toml, read_toml};
use super::plant::{validate_estimate_error, validate_param_step, validate_wind, PlantFile};
use super::{embedded, limits};
use crate::core::autopilot::{AutopilotKind, AutopilotParams};
use crate::core::control::{ControllerCase, ControllerConfig};
use crate::core::model::ModelGains;
use crate::core::plant::PlantConfig;
use crate::core::trajectory::Trajectory;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `[sim]`: what `quadapt sim` runs by default with this scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimFile {
    #[serde(default = "default_duration")]
    pub duration_s: f64,
    #[serde(default = "default_omegas")]
    pub omegas: Vec<f64>,
}

impl Default for SimFile {
    fn default() -> Self {
        SimFile {
            duration_s: default_duration(),
            omegas: default_omegas(),
        }
    }
}

fn default_duration() -> f64 {
    420.0
}

fn default_omegas() -> Vec<f64> {
    vec![0.25, 0.5, 0.75, 1.0]
}

/// A whole profile file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub plant: PlantFile,
    pub command: Option<CommandScale>,
    #[serde(default)]
    pub controller: ControllerFile,
    /// Reference trajectory; the figure-eight's `omega` is replaced by `--omega`.
    pub reference: Option<Trajectory>,
    #[serde(default)]
    pub sim: SimFile,
    /// The vehicle flies under an autopilot (`kind = "px4" | "ardupilot"` and
    /// its parameters; unset keys take that autopilot's defaults).
    pub autopilot: Option<toml::Table>,
}

/// `[command]`: full-scale values mapping `u` in [-1, 1] to body velocity
/// and yaw rate (u = +-1 is +-v_max).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandScale {
    pub v_max_mps: f64,
    pub vz_max_mps: f64,
    pub yaw_rate_max_radps: f64,
}

impl CommandScale {
    /// Per-axis scale `[x, y, z, yaw]`.
    pub fn per_axis(&self) -> [f64; 4] {
        [self.v_max_mps, self.v_max_mps, self.vz_max_mps, self.yaw_rate_max_radps]
    }

    pub fn validate(&self, prefix: &str) -> Result<(), Invalid> {
        ensure_speed_scale(prefix, self.v_max_mps, self.vz_max_mps, self.yaw_rate_max_radps)
    }
}

/// Full-scale speeds within what a multicopter can do: `PREFIX.v_max_mps`,
/// `PREFIX.vz_max_mps`, `PREFIX.yaw_rate_max_radps`.
pub fn ensure_speed_scale(prefix: &str, v_max: f64, vz_max: f64, yaw_rate_max: f64) -> Result<(), Invalid> {
    use limits::*;
    ensure_positive_at_most(&format!("{prefix}.v_max_mps"), &[v_max], MAX_SPEED_MPS)?;
    ensure_positive_at_most(&format!("{prefix}.vz_max_mps"), &[vz_max], MAX_VERTICAL_SPEED_MPS)?;
    ensure_positive_at_most(&format!("{prefix}.yaw_rate_max_radps"), &[yaw_rate_max], MAX_YAW_RATE_RADPS)
}

/// A validated profile: the plant, the command scale, the controller
/// template and the default reference.
#[derive(Debug, Clone)]
pub struct Profile {
    pub name: String,
    pub description: String,
    pub plant: PlantConfig,
    pub command: CommandScale,
    pub controller: ControllerFile,
    pub rate_hz: f64,
    pub reference: Trajectory,
    pub sim: SimFile,
    pub source: PathBuf,
    /// `u` is a velocity setpoint of full scale `command` (a velocity-loop
    /// or autopilot profile), not the paper's normalised thrust command.
    pub velocity_commands: bool,
    /// The run starts at rest at the reference's first pose (`plant.start_on_reference`).
    pub start_on_reference: bool,
}

impl Profile {
    /// Read and validate a profile file.
    pub fn load(path: &Path) -> Result<Profile, ConfigError> {
        let raw: ProfileFile = read_toml(path)?;
        Profile::from_file(raw, path).map_err(|e| e.in_file(path))
    }

    /// Parse and validate profile text (`path` names it in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Profile, ConfigError> {
        let raw: ProfileFile = parse_toml(text, path)?;
        Profile::from_file(raw, path).map_err(|e| e.in_file(path))
    }

    /// The cases that apply to this vehicle: the paper's four, the
    /// `feedforward` baseline on velocity-setpoint vehicles and the
    /// `autopilot` baseline where an autopilot's position controller exists.
    pub fn cases(&self) -> Vec<ControllerCase> {
        ControllerCase::WITH_BASELINES
            .into_iter()
            .filter(|c| match c {
                ControllerCase::Feedforward => self.velocity_commands,
                ControllerCase::Autopilot => self.plant.autopilot.is_some(),
                _ => true,
            })
            .collect()
    }

    /// The controller configuration for `case`.
    pub fn controller_config(&self, case: ControllerCase) -> ControllerConfig {
        // Validated in `from_file`; resolving again cannot fail.
        let mut c = match self.controller.resolve(case) {
            Ok((c, _)) => c,
            Err(_) => ControllerConfig::paper(case),
        };
        if self.velocity_commands {
            c.velocity_scale = Some(self.command.per_axis());
        }
        c
    }

    pub fn from_file(raw: ProfileFile, path: &Path) -> Result<Profile, Invalid> {
        let p = &raw.plant;
        let autopilot = match &raw.autopilot {
            Some(t) => Some(resolve_autopilot(t)?),
            None => None,
        };
        check_plant_steps(p, autopilot.is_some())?;
        let (gains, derived_scale) = model_gains(p)?;
        check_plant_numbers(p)?;
        let command = command_scale(raw.command, derived_scale, &gains)?;
        let (_, rate_hz) = raw.controller.resolve(ControllerCase::Adaptive)?;
        let reference = check_reference_and_sim(&raw)?;
        Ok(Profile {
            name: raw.name,
            description: raw.description,
            plant: PlantConfig {
                gains,
                integrator: p.integrator,
                substeps: p.substeps,
                lag_tau_s: p.lag_tau_s,
                delay_s: p.delay_s,
                noise: p.noise,
                estimate_error: p.estimate_error,
                wind: p.wind,
                param_step: p.param_step,
                payload_step: p.payload_step,
                autopilot,
                ground_contact: p.ground_contact,
                initial_pose: p.initial_pose,
            },
            command,
            controller: raw.controller,
            rate_hz,
            reference,
            sim: raw.sim,
            source: path.to_path_buf(),
            velocity_commands: p.velocity_loop.is_some() || autopilot.is_some(),
            start_on_reference: p.start_on_reference,
        })
    }
}

/// The lag and delay under an autopilot, and `plant.payload_step`.
fn check_plant_steps(p: &PlantFile, under_autopilot: bool) -> Result<(), Invalid> {
    if under_autopilot {
        ensure(
            p.lag_tau_s.is_none() && p.delay_s == 0.0,
            "plant.lag_tau_s",
            (p.lag_tau_s, p.delay_s),
            "under an autopilot the lag and delay are [autopilot] accel_lag_s and delay_s",
        )?;
    }
    if let Some(s) = p.payload_step {
        ensure(s.t_s.is_finite() && s.t_s >= 0.0, "plant.payload_step.t_s", s.t_s, "must be >= 0 s")?;
        ensure(
            s.mass_ratio.is_finite() && (0.2..=5.0).contains(&s.mass_ratio),
            "plant.payload_step.mass_ratio",
            s.mass_ratio,
            "must be in [0.2, 5]",
        )?;
    }
    Ok(())
}

/// The model's gains from exactly one of `ku` + `kv`, `xi` or
/// `[plant.velocity_loop]` (which also gives the command scale).
fn model_gains(p: &PlantFile) -> Result<(ModelGains, Option<CommandScale>), Invalid> {
    Ok(match (p.ku, p.kv, p.xi, p.velocity_loop) {
        (Some(ku), Some(kv), None, None) => {
            ensure_positive_at_most("plant.ku", &ku, limits::MAX_GAIN)?;
            ensure_positive_at_most("plant.kv", &kv, limits::MAX_GAIN)?;
            (ModelGains { ku, kv }, None)
        }
        (None, None, Some(xi), None) => {
            ensure_abs_at_most("plant.xi", &xi, limits::MAX_GAIN)?;
            let g = ModelGains::from_xi(&xi.into()).ok_or_else(|| Invalid::new("plant.xi", xi, "xi1..xi4 must be > 0"))?;
            ensure_positive("plant.xi[4..8]", &xi[4..])?;
            (g, None)
        }
        (None, None, None, Some(vl)) => {
            let scale = CommandScale {
                v_max_mps: vl.v_max_mps,
                vz_max_mps: vl.vz_max_mps,
                yaw_rate_max_radps: vl.yaw_rate_max_radps,
            };
            scale.validate("plant.velocity_loop")?;
            ensure(
                vl.tau_s.iter().all(|t| t.is_finite() && (1e-3..=100.0).contains(t)),
                "plant.velocity_loop.tau_s",
                vl.tau_s,
                "every entry must be in [0.001, 100] s",
            )?;
            let s = scale.per_axis();
            (
                ModelGains {
                    ku: std::array::from_fn(|i| s[i] / vl.tau_s[i]),
                    kv: std::array::from_fn(|i| 1.0 / vl.tau_s[i]),
                },
                Some(scale),
            )
        }
        _ => {
            return Err(Invalid::new(
                "plant",
                "ku/kv/xi/velocity_loop",
                "give exactly one of: ku and kv, xi, or [plant.velocity_loop]",
            ))
        }
    })
}

/// The plant's integration, lag, delay, noise, wind and parameter step.
fn check_plant_numbers(p: &PlantFile) -> Result<(), Invalid> {
    ensure(
        (1..=10_000).contains(&p.substeps),
        "plant.substeps",
        p.substeps,
        "must be in [1, 10000]",
    )?;
    ensure_abs_at_most("plant.initial_pose", &p.initial_pose, limits::MAX_EXTENT_M)?;
    if let Some(lag) = p.lag_tau_s {
        ensure_positive_at_most("plant.lag_tau_s", &lag, 100.0)?;
    }
    ensure(
        p.delay_s.is_finite() && (0.0..=2.0).contains(&p.delay_s),
        "plant.delay_s",
        p.delay_s,
        "must be in [0, 2] s",
    )?;
    ensure_non_negative("plant.noise.pose_std", &p.noise.pose_std)?;
    ensure_abs_at_most("plant.noise.pose_std", &p.noise.pose_std, 10.0)?;
    ensure_non_negative("plant.noise.vel_std", &p.noise.vel_std)?;
    ensure_abs_at_most("plant.noise.vel_std", &p.noise.vel_std, 10.0)?;
    validate_wind("plant.wind", &p.wind)?;
    if let Some(e) = &p.estimate_error {
        validate_estimate_error("plant.estimate_error", e)?;
    }
    if let Some(step) = p.param_step {
        validate_param_step("plant.param_step", &step)?;
    }
    Ok(())
}

/// `[command]`, or the scale the velocity loop or the gains imply.
fn command_scale(file: Option<CommandScale>, derived_scale: Option<CommandScale>, gains: &ModelGains) -> Result<CommandScale, Invalid> {
    Ok(match (file, derived_scale) {
        (Some(c), _) => {
            c.validate("command")?;
            c
        }
        (None, Some(s)) => s,
        // The steady-state speed at full command; x and y share the smaller.
        (None, None) => {
            let s = gains.steady_state_speed();
            // A normalised model (the paper's) may be faster than a
            // real vehicle; it only has to be a number.
            ensure_positive("plant.ku / plant.kv (speed at full command)", &s)?;
            CommandScale {
                v_max_mps: s[0].min(s[1]),
                vz_max_mps: s[2],
                yaw_rate_max_radps: s[3],
            }
        }
    })
}

/// The reference (the paper's figure eight by default) and `[sim]`, checked.
fn check_reference_and_sim(raw: &ProfileFile) -> Result<Trajectory, Invalid> {
    let reference = raw.reference.clone().unwrap_or_else(|| Trajectory::paper_figure8(1.0));
    reference.validate().map_err(|e| Invalid {
        key: format!("reference.{}", e.key),
        value: e.value,
        reason: e.reason,
    })?;
    ensure_flyable("reference", &reference)?;
    ensure(
        raw.sim.duration_s.is_finite() && raw.sim.duration_s > 0.0 && raw.sim.duration_s <= limits::MAX_DURATION_S,
        "sim.duration_s",
        raw.sim.duration_s,
        &format!("must be in (0, {}] s", limits::MAX_DURATION_S),
    )?;
    ensure(
        !raw.sim.omegas.is_empty(),
        "sim.omegas",
        &raw.sim.omegas,
        "needs at least one value",
    )?;
    ensure_positive_at_most("sim.omegas", &raw.sim.omegas, MAX_OMEGA_RADPS)?;
    for w in &raw.sim.omegas {
        ensure_flyable("sim.omegas", &reference.with_omega(*w))?;
    }
    Ok(reference)
}

/// `[autopilot]`: the named autopilot's defaults with the file's keys over them.
pub fn resolve_autopilot(table: &toml::Table) -> Result<AutopilotParams, Invalid> {
    let kind = match table.get("kind").and_then(|v| v.as_str()) {
        Some("px4") => AutopilotKind::Px4,
        Some("ardupilot") => AutopilotKind::ArduPilot,
        other => return Err(Invalid::new("autopilot.kind", other, "must be \"px4\" or \"ardupilot\"")),
    };
    let defaults = AutopilotParams::defaults(kind);
    let mut merged = toml::Table::try_from(defaults).map_err(|e| Invalid::new("autopilot", "", &e.to_string()))?;
    for (k, v) in table {
        merged.insert(k.clone(), v.clone());
    }
    let params: AutopilotParams = merged
        .try_into()
        .map_err(|e: toml::de::Error| Invalid::new("autopilot", "", e.message()))?;
    params
        .check()
        .map_err(|(k, v, why)| Invalid::new(&format!("autopilot.{k}"), v, why))?;
    Ok(params)
}

/// Highest figure-eight or circle rate a sweep or `--omega` takes (rad/s).
pub const MAX_OMEGA_RADPS: f64 = 10.0;

/// Load a profile from `path`; when the file does not exist and names a
/// shipped profile (`sitl/paper-sim.toml`, ...), use the embedded copy.
pub fn load_profile(path: &Path) -> Result<Profile, ConfigError> {
    if !path.exists() {
        if let Some(text) = embedded::by_path(path) {
            return Profile::parse(text, path);
        }
    }
    Profile::load(path)
}
