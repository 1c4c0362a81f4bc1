//! Vehicle profiles and scenarios (`sitl/*.toml`): raw serde structs with
//! `deny_unknown_fields`, validated once into the typed values the core uses.
//! An invalid file is refused with the key, the value and the reason.

use crate::core::autopilot::{AutopilotKind, AutopilotParams};
use crate::core::control::{AdaptationConfig, ControllerCase, ControllerConfig, Derivative, FeedforwardGains, ModelFrame};
use crate::core::model::ModelGains;
use crate::core::plant::{Integrator, NoiseConfig, ParamStep, PayloadStep, PlantConfig, WindConfig};
use crate::core::trajectory::Trajectory;
use serde::{Deserialize, Serialize};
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

/// Documented ranges shared by every loader (profiles, bridge configs,
/// missions, fault files) and the command line. A value outside them is a
/// unit slip or a typo, refused with the key, the value and the reason.
pub mod companion;
pub mod ground;

pub mod limits {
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

/// Read and parse a TOML file into `T` (unknown keys are errors).
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_toml(&text, path)
}

/// Parse TOML text; `path` names the source in errors.
pub fn parse_toml<T: serde::de::DeserializeOwned>(text: &str, path: &Path) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError::Parse {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().replace('\n', " | "),
    })
}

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
    #[serde(default)]
    pub wind: WindConfig,
    pub param_step: Option<ParamStep>,
    /// A payload picked up in flight (mass ratio at a time).
    pub payload_step: Option<PayloadStep>,
}

fn default_substeps() -> u32 {
    10
}

/// `[controller]`: gains and options (the case is chosen per run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerFile {
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    #[serde(default = "default_gain")]
    pub kappa1: [f64; 4],
    #[serde(default = "default_gain")]
    pub kappa2: [f64; 4],
    #[serde(default = "default_gain")]
    pub kd: [f64; 4],
    #[serde(default = "default_gamma")]
    pub gamma: [f64; 8],
    #[serde(default = "default_xi_init")]
    pub xi_init: [f64; 8],
    /// Guess used by the identified case; default: the identified AR.Drone 2.0 model.
    pub xi_identified: Option<[f64; 8]>,
    #[serde(default)]
    pub derivative: Derivative,
    #[serde(default)]
    pub adaptation: AdaptationConfig,
    /// Frame of the compensator's model: body (the paper's) or world
    /// (autopilots' velocity loops).
    #[serde(default)]
    pub frame: ModelFrame,
    /// Send an acceleration feed-forward in the setpoint (autopilots that take it).
    #[serde(default)]
    pub accel_feedforward: bool,
    /// Prediction horizon before the law, s (the vehicle's lag and delay).
    #[serde(default)]
    pub predict_s: f64,
    /// Gains of the `feedforward` baseline.
    #[serde(default)]
    pub feedforward: FeedforwardGains,
}

impl Default for ControllerFile {
    fn default() -> Self {
        ControllerFile {
            rate_hz: default_rate(),
            kappa1: default_gain(),
            kappa2: default_gain(),
            kd: default_gain(),
            gamma: default_gamma(),
            xi_init: default_xi_init(),
            xi_identified: None,
            derivative: Derivative::default(),
            adaptation: AdaptationConfig::default(),
            frame: ModelFrame::default(),
            accel_feedforward: false,
            predict_s: 0.0,
            feedforward: FeedforwardGains::default(),
        }
    }
}

fn default_rate() -> f64 {
    30.0
}
fn default_gain() -> [f64; 4] {
    [1.2; 4]
}
fn default_gamma() -> [f64; 8] {
    [13.0, 12.4, 0.1, 0.1, 2.0, 2.3, 0.8, 0.5]
}
fn default_xi_init() -> [f64; 8] {
    [1.0; 8]
}

impl ControllerFile {
    /// Validate into a controller configuration for `case` and the control rate.
    pub fn resolve(&self, case: ControllerCase) -> Result<(ControllerConfig, f64), Invalid> {
        ensure(
            self.rate_hz.is_finite() && (1.0..=1000.0).contains(&self.rate_hz),
            "controller.rate_hz",
            self.rate_hz,
            "must be in [1, 1000] Hz",
        )?;
        let max = limits::MAX_GAIN;
        ensure_positive_at_most("controller.kappa1", &self.kappa1, max)?;
        ensure_positive_at_most("controller.kappa2", &self.kappa2, max)?;
        ensure_positive_at_most("controller.kd", &self.kd, max)?;
        ensure_positive_at_most("controller.gamma", &self.gamma, max)?;
        ensure_abs_at_most("controller.xi_init", &self.xi_init, max)?;
        ensure_positive("controller.xi_init[0..4]", &self.xi_init[..4])?;
        let xi_identified = self.xi_identified.unwrap_or_else(|| ModelGains::ARDRONE2.to_xi().into());
        ensure_abs_at_most("controller.xi_identified", &xi_identified, max)?;
        ensure_positive("controller.xi_identified[0..4]", &xi_identified[..4])?;
        let a = &self.adaptation;
        ensure_in(
            "controller.adaptation.enable_after_s",
            a.enable_after_s,
            0.0,
            limits::MAX_DURATION_S,
            " s",
        )?;
        ensure_abs_at_most("controller.adaptation.xi_min", &a.xi_min, max)?;
        ensure_abs_at_most("controller.adaptation.xi_max", &a.xi_max, max)?;
        ensure(
            (0..8).all(|j| a.xi_min[j] < a.xi_max[j]),
            "controller.adaptation.xi_min",
            a.xi_min,
            "must be below xi_max entry by entry",
        )?;
        ensure_positive("controller.adaptation.xi_min[0..4]", &a.xi_min[..4])?;
        if a.projection {
            ensure(
                (0..8).all(|j| (a.xi_min[j]..=a.xi_max[j]).contains(&self.xi_init[j])),
                "controller.xi_init",
                self.xi_init,
                "must lie inside [xi_min, xi_max] when projection is on",
            )?;
        }
        ensure_in("controller.adaptation.leakage", a.leakage, 0.0, max, " 1/s")?;
        if let Some(p) = a.xi_prior {
            ensure_abs_at_most("controller.adaptation.xi_prior", &p, max)?;
        }
        ensure_non_negative("controller.adaptation.dead_zone", &a.dead_zone)?;
        ensure_in("controller.adaptation.clip_holdoff_s", a.clip_holdoff_s, 0.0, 10.0, " s")?;
        ensure(
            a.clip_escape_s.is_finite() && a.clip_escape_s > 0.0 && a.clip_escape_s <= 60.0,
            "controller.adaptation.clip_escape_s",
            a.clip_escape_s,
            "must be in (0, 60] s",
        )?;
        let r = &a.rls;
        ensure(
            r.forgetting_per_s.is_finite() && r.forgetting_per_s > 0.0 && r.forgetting_per_s <= 1.0,
            "controller.adaptation.rls.forgetting_per_s",
            r.forgetting_per_s,
            "must be in (0, 1]",
        )?;
        ensure(
            r.p0.is_finite() && r.p0 > 0.0 && r.trace_max.is_finite() && r.trace_max >= r.p0 && r.trace_max <= 1e6,
            "controller.adaptation.rls.p0",
            [r.p0, r.trace_max],
            "p0 must be > 0 and trace_max in [p0, 1e6]",
        )?;
        ensure(
            r.filter_tau_s.is_finite() && (1e-3..=10.0).contains(&r.filter_tau_s),
            "controller.adaptation.rls.filter_tau_s",
            r.filter_tau_s,
            "must be in [0.001, 10] s",
        )?;
        ensure(
            r.command_delay_s.is_finite() && (0.0..=2.0).contains(&r.command_delay_s),
            "controller.adaptation.rls.command_delay_s",
            r.command_delay_s,
            "must be in [0, 2] s",
        )?;
        ensure_non_negative("controller.adaptation.rls.min_excitation", &r.min_excitation)?;
        ensure(
            self.predict_s.is_finite() && (0.0..=1.0).contains(&self.predict_s),
            "controller.predict_s",
            self.predict_s,
            "must be in [0, 1] s",
        )?;
        ensure_non_negative("controller.feedforward.kp", &self.feedforward.kp)?;
        ensure_non_negative("controller.feedforward.ka", &self.feedforward.ka)?;
        ensure_abs_at_most("controller.adaptation.dead_zone", &a.dead_zone, 10.0)?;
        Ok((
            ControllerConfig {
                case,
                kappa1: self.kappa1,
                kappa2: self.kappa2,
                kd: self.kd,
                gamma: self.gamma,
                xi_init: self.xi_init,
                xi_identified,
                derivative: self.derivative,
                adaptation: *a,
                frame: self.frame,
                velocity_scale: None,
                accel_feedforward: self.accel_feedforward,
                predict_s: self.predict_s,
                feedforward: self.feedforward,
            },
            self.rate_hz,
        ))
    }
}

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
        if autopilot.is_some() {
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
        let (gains, derived_scale) = match (p.ku, p.kv, p.xi, p.velocity_loop) {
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
        };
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
        if let Some(step) = p.param_step {
            validate_param_step("plant.param_step", &step)?;
        }
        let command = match (raw.command, derived_scale) {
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
        };
        let (_, rate_hz) = raw.controller.resolve(ControllerCase::Adaptive)?;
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
            "must be in (0, 86400] s",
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

/// Profiles shipped in `sitl/`, embedded so the binary runs from anywhere.
pub mod embedded {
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
}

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

/// Property-test support shared by the loaders' tests: every numeric leaf
/// of a TOML template, replaced by random and extreme values.
#[cfg(test)]
pub(crate) mod fuzz {
    use proptest::prelude::*;
    use toml::Value;

    /// Paths (`["plant", "ku", "2"]`) of every number in `t`.
    pub fn numeric_leaves(t: &toml::Table) -> Vec<Vec<String>> {
        fn walk(v: &Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
            match v {
                Value::Integer(_) | Value::Float(_) => out.push(path.clone()),
                Value::Array(a) => {
                    for (i, x) in a.iter().enumerate() {
                        path.push(i.to_string());
                        walk(x, path, out);
                        path.pop();
                    }
                }
                Value::Table(t) => {
                    for (k, x) in t {
                        path.push(k.clone());
                        walk(x, path, out);
                        path.pop();
                    }
                }
                _ => {}
            }
        }
        let mut out = Vec::new();
        walk(&Value::Table(t.clone()), &mut Vec::new(), &mut out);
        out
    }

    /// Replace the leaf at `path` by `v`.
    pub fn set_leaf(t: &mut toml::Table, path: &[String], v: Value) {
        let mut cur: &mut Value = t.get_mut(&path[0]).expect("leaf path");
        for k in &path[1..] {
            cur = match cur {
                Value::Table(t) => t.get_mut(k).expect("leaf path"),
                Value::Array(a) => &mut a[k.parse::<usize>().expect("index")],
                _ => unreachable!("a leaf has no children"),
            };
        }
        *cur = v;
    }

    /// Random and extreme numbers, as a float or an integer.
    pub fn number() -> impl Strategy<Value = Value> {
        prop_oneof![
            prop::sample::select(vec![
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                0.0,
                -0.0,
                1e20,
                -1e20,
                1e300,
                -1e300,
                f64::MAX,
                f64::MIN,
                f64::MIN_POSITIVE,
                5e-324,
                1e-9,
                -1.0,
                0.5,
                1.0,
                2.0,
                1e6,
                86_400.0,
                86_400.000_001,
            ])
            .prop_map(Value::Float),
            any::<f64>().prop_map(Value::Float),
            (-1e4f64..1e4).prop_map(Value::Float),
            prop::sample::select(vec![0i64, -1, 1, 255, 256, 65_535, 65_536, u32::MAX as i64 + 1, i64::MAX, i64::MIN])
                .prop_map(Value::Integer),
            (-300i64..300).prop_map(Value::Integer),
        ]
    }

    /// `template` with one to three numeric leaves replaced.
    pub fn mutated(template: &'static str) -> impl Strategy<Value = String> {
        let base: toml::Table = toml::from_str(template).expect("template parses");
        let leaves = numeric_leaves(&base);
        assert!(!leaves.is_empty());
        prop::collection::vec((0..leaves.len(), number()), 1..=3).prop_map(move |edits| {
            let mut t = base.clone();
            for (i, v) in edits {
                set_leaf(&mut t, &leaves[i], v);
            }
            toml::to_string(&t).expect("a table serialises")
        })
    }

    /// A refusal names the key, the value and the reason (parse errors,
    /// such as a float for an integer key, quote the line that holds it).
    pub fn assert_refusal_is_explained(e: &super::ConfigError) {
        match e {
            super::ConfigError::Invalid { key, value, reason, .. } => {
                assert!(!key.is_empty() && !value.is_empty() && !reason.is_empty(), "{e}")
            }
            super::ConfigError::Parse { message, .. } => assert!(!message.is_empty(), "{e}"),
            super::ConfigError::Read { .. } => panic!("no file is read here: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Every key of a profile, for the property test.
    const FULL_PROFILE: &str = r#"
name = "all-keys"
[plant]
initial_pose = [0.0, 0.0, 0.0, 0.0]
lag_tau_s = [0.08, 0.08, 0.08, 0.05]
delay_s = 0.02
substeps = 10
[plant.velocity_loop]
v_max_mps = 3.0
vz_max_mps = 1.5
yaw_rate_max_radps = 1.75
tau_s = [0.45, 0.45, 0.3, 0.25]
[plant.noise]
pose_std = [0.01, 0.01, 0.01, 0.003]
vel_std = [0.03, 0.03, 0.03, 0.01]
seed = 500
[plant.wind]
mean_mps = [1.0, 0.5, 0.0]
gust_std_mps = 0.3
gust_tau_s = 2.0
[plant.param_step]
t_s = 60.0
ku = [5.5, 5.5, 4.0, 6.0]
kv = [2.2, 2.2, 3.3, 4.0]
[command]
v_max_mps = 3.0
vz_max_mps = 1.5
yaw_rate_max_radps = 1.75
[controller]
rate_hz = 30.0
kappa1 = [1.2, 1.2, 1.2, 1.2]
kappa2 = [1.2, 1.2, 1.2, 1.2]
kd = [1.2, 1.2, 1.2, 1.2]
gamma = [13.0, 12.4, 2.0, 2.0, 2.0, 2.3, 0.8, 0.5]
xi_init = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
xi_identified = [0.15, 0.15, 0.2, 0.142857, 0.333333, 0.333333, 0.666667, 0.571429]
[controller.adaptation]
enable_after_s = 0.0
xi_min = [0.01, 0.01, 0.01, 0.01, -20.0, -20.0, -20.0, -20.0]
xi_max = [20.0, 20.0, 20.0, 20.0, 20.0, 20.0, 20.0, 20.0]
leakage = 0.0
xi_prior = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
dead_zone = [0.05, 0.05, 0.05, 0.05]
[reference]
kind = "figure8"
rho = 1.75
omega = 1.0
center = [0.1, -0.2, 1.0]
y_scale = 1.25
z_amp = 0.5
yaw_amp = 0.5
[sim]
duration_s = 60.0
omegas = [0.25, 1.0]
"#;

    /// The same with the plant as `ku`/`kv` and `xi` (the other two forms).
    const KU_KV_PROFILE: &str = "name = \"k\"\n[plant]\nku = [1.0, 1.0, 1.0, 1.0]\nkv = [1.0, 1.0, 1.0, 1.0]\n";
    const XI_PROFILE: &str = "name = \"x\"\n[plant]\nxi = [0.5, 0.5, 0.5, 0.5, 0.2, 0.2, 0.2, 0.2]\n";

    /// Property-test cases per template (listed in the closing note of issue 12).
    pub const PROFILE_CASES: u32 = 3000;

    fn profile_never_panics(text: &str) {
        match Profile::parse(text, Path::new("p.toml")) {
            Ok(p) => {
                // Accepted: the values are usable as they stand.
                assert!(p.rate_hz.is_finite() && p.rate_hz > 0.0);
                assert!(p.command.per_axis().iter().all(|v| v.is_finite() && *v > 0.0));
                let c = p.controller_config(ControllerCase::Adaptive);
                let _ = crate::core::control::Controller::new(c);
                assert!(p.reference.sample(1.0).pose.iter().all(|x| x.is_finite()));
            }
            Err(e) => fuzz::assert_refusal_is_explained(&e),
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(PROFILE_CASES))]
        #[test]
        fn every_profile_number_is_refused_or_accepted_never_a_panic(
            full in fuzz::mutated(FULL_PROFILE),
            kukv in fuzz::mutated(KU_KV_PROFILE),
            xi in fuzz::mutated(XI_PROFILE),
        ) {
            profile_never_panics(&full);
            profile_never_panics(&kukv);
            profile_never_panics(&xi);
        }
    }

    #[test]
    fn the_full_template_is_valid_and_covers_every_section() {
        let p = Profile::parse(FULL_PROFILE, Path::new("p.toml")).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(p.sim.omegas, vec![0.25, 1.0]);
        let t: toml::Table = toml::from_str(FULL_PROFILE).unwrap();
        assert!(fuzz::numeric_leaves(&t).len() > 80);
    }

    #[test]
    fn out_of_range_values_name_the_key() {
        let base = "name = \"t\"\n[plant]\nku = [1.0, 1.0, 1.0, 1.0]\nkv = [1.0, 1.0, 1.0, 1.0]\n";
        for (extra, key) in [
            (
                "[command]\nv_max_mps = 1e300\nvz_max_mps = 1.0\nyaw_rate_max_radps = 1.0\n",
                "command.v_max_mps",
            ),
            ("[sim]\nduration_s = 1e20\n", "sim.duration_s"),
            ("[reference]\nkind = \"figure8\"\nomega = 1e6\n", "reference"),
            ("[reference]\nkind = \"figure8\"\nrho = 1e308\n", "reference"),
            (
                "[controller.adaptation]\nenable_after_s = 1e20\n",
                "controller.adaptation.enable_after_s",
            ),
        ] {
            let e = refuse(&format!("{base}{extra}"));
            assert!(e.contains(key), "{extra}: {e}");
        }
    }

    #[test]
    fn shipped_profiles_are_valid() {
        for (name, text) in [
            ("paper-sim.toml", embedded::PAPER_SIM),
            ("ardrone2.toml", embedded::ARDRONE2),
            ("px4-x500.toml", embedded::PX4_X500),
            ("ardupilot-copter.toml", embedded::ARDUPILOT_COPTER),
            ("paper-raw.toml", embedded::PAPER_RAW),
        ] {
            let p = Profile::parse(text, Path::new(name)).unwrap_or_else(|e| panic!("{e}"));
            assert!(p.rate_hz > 0.0);
        }
        let paper = Profile::parse(embedded::PAPER_SIM, Path::new("paper-sim.toml")).unwrap();
        assert_eq!(paper.plant.gains.ku[0], 14.72);
        assert_eq!(paper.rate_hz, 30.0);
        let x500 = Profile::parse(embedded::PX4_X500, Path::new("px4-x500.toml")).unwrap();
        let ss = x500.plant.gains.steady_state_speed();
        assert!((ss[0] - x500.command.v_max_mps).abs() < 1e-12);
    }

    fn refuse(text: &str) -> String {
        Profile::parse(text, Path::new("t.toml")).unwrap_err().to_string()
    }

    #[test]
    fn invalid_files_name_key_value_and_reason() {
        let base = "name = \"t\"\n[plant]\nku = [1.0, 1.0, 1.0, 1.0]\nkv = [1.0, 1.0, 1.0, 1.0]\n";
        assert!(Profile::parse(base, Path::new("t.toml")).is_ok());
        let e = refuse("name = \"t\"\n[plant]\nku = [1.0, -1.0, 1.0, 1.0]\nkv = [1.0, 1.0, 1.0, 1.0]\n");
        assert!(e.contains("plant.ku") && e.contains("-1.0") && e.contains("> 0"), "{e}");
        let e = refuse(&format!("{base}[controller]\nrate_hz = 0.0\n"));
        assert!(e.contains("controller.rate_hz") && e.contains("0.0"), "{e}");
        let e = refuse(&format!("{base}[controller]\nkappa1 = [1.0, 1.0, nan, 1.0]\n"));
        assert!(e.contains("controller.kappa1"), "{e}");
        let e = refuse(&format!("{base}bogus = 3\n"));
        assert!(e.contains("bogus"), "{e}");
        let e = refuse("name = \"t\"\n[plant]\nku = [1.0, 1.0, 1.0, 1.0]\n");
        assert!(e.contains("exactly one"), "{e}");
        let e = refuse(&format!(
            "{base}[controller.adaptation]\nxi_min = [0.0, 0.1, 0.1, 0.1, 0, 0, 0, 0]\n"
        ));
        assert!(e.contains("xi_min"), "{e}");
    }
}
