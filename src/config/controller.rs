//! A profile's `[controller]` table, resolved into the core's
//! [`ControllerConfig`].

use super::error::{ensure, ensure_abs_at_most, ensure_in, ensure_non_negative, ensure_positive, ensure_positive_at_most, Invalid};
use super::limits;
use crate::core::control::{
    AdaptationConfig, ControllerCase, ControllerConfig, Derivative, EstimatorKind, FeedforwardGains, ModelFrame, Predictor, RlsConfig,
};
use crate::core::frames::PerAxis;
use crate::core::model::ModelGains;
use serde::{Deserialize, Serialize};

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
    /// Integral gain on the pose error (1/s^2); 0, the paper's law, by default.
    #[serde(default)]
    pub ki: [f64; 4],
    /// Bound of the integral term (m/s, rad/s).
    #[serde(default = "default_i_limit")]
    pub i_limit_mps: [f64; 4],
    /// Bandwidth of the drift observer (rad/s); 0, the paper's law, by default.
    #[serde(default)]
    pub drift_observer_radps: [f64; 4],
    /// Bound of the drift (m/s, rad/s).
    #[serde(default = "default_drift_limit")]
    pub drift_limit_mps: [f64; 4],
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
    /// Prediction horizon before the law, s: one for every axis or one
    /// per axis `[x, y, z, yaw]` (the vehicle's delay; 0 is off).
    #[serde(default)]
    pub predict_s: PerAxis,
    /// How the state is carried over that horizon: acceleration | model.
    #[serde(default)]
    pub predictor: Predictor,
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
            ki: [0.0; 4],
            i_limit_mps: default_i_limit(),
            drift_observer_radps: [0.0; 4],
            drift_limit_mps: default_drift_limit(),
            gamma: default_gamma(),
            xi_init: default_xi_init(),
            xi_identified: None,
            derivative: Derivative::default(),
            adaptation: AdaptationConfig::default(),
            frame: ModelFrame::default(),
            accel_feedforward: false,
            predict_s: PerAxis::All(0.0),
            predictor: Predictor::default(),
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

fn default_i_limit() -> [f64; 4] {
    [0.5; 4]
}

fn default_drift_limit() -> [f64; 4] {
    [1.0; 4]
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
        let xi_identified = self.check_gains()?;
        let a = &self.adaptation;
        self.check_adaptation()?;
        check_rls(&a.rls)?;
        let predict_s = self.predict_s.axes();
        ensure(
            predict_s.iter().all(|h| h.is_finite() && (0.0..=1.0).contains(h)),
            "controller.predict_s",
            predict_s,
            "every entry must be in [0, 1] s",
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
                ki: self.ki,
                i_limit: self.i_limit_mps,
                drift_observer: self.drift_observer_radps,
                drift_limit: self.drift_limit_mps,
                gamma: self.gamma,
                xi_init: self.xi_init,
                xi_identified,
                derivative: self.derivative,
                adaptation: *a,
                frame: self.frame,
                velocity_scale: None,
                accel_feedforward: self.accel_feedforward,
                predict_s,
                predictor: self.predictor,
                feedforward: self.feedforward,
            },
            self.rate_hz,
        ))
    }

    /// The gains, limits and initial parameters; the identified model's
    /// parameters (the AR.Drone 2.0's unless given).
    fn check_gains(&self) -> Result<[f64; 8], Invalid> {
        let max = limits::MAX_GAIN;
        ensure_positive_at_most("controller.kappa1", &self.kappa1, max)?;
        ensure_positive_at_most("controller.kappa2", &self.kappa2, max)?;
        ensure_positive_at_most("controller.kd", &self.kd, max)?;
        ensure_non_negative("controller.ki", &self.ki)?;
        ensure_abs_at_most("controller.ki", &self.ki, max)?;
        ensure_non_negative("controller.i_limit_mps", &self.i_limit_mps)?;
        ensure_abs_at_most("controller.i_limit_mps", &self.i_limit_mps, 10.0)?;
        ensure_non_negative("controller.drift_observer_radps", &self.drift_observer_radps)?;
        // At most a third of the control rate in rad/s: faster, the observer follows
        // the pose from sample to sample. (Long steps are split: it is stable at any dt.)
        ensure_abs_at_most("controller.drift_observer_radps", &self.drift_observer_radps, self.rate_hz / 3.0)?;
        ensure_non_negative("controller.drift_limit_mps", &self.drift_limit_mps)?;
        ensure_abs_at_most("controller.drift_limit_mps", &self.drift_limit_mps, 10.0)?;
        ensure_positive_at_most("controller.gamma", &self.gamma, max)?;
        ensure_abs_at_most("controller.xi_init", &self.xi_init, max)?;
        ensure_positive("controller.xi_init[0..4]", &self.xi_init[..4])?;
        let xi_identified = self.xi_identified.unwrap_or_else(|| ModelGains::ARDRONE2.to_xi().into());
        ensure_abs_at_most("controller.xi_identified", &xi_identified, max)?;
        ensure_positive("controller.xi_identified[0..4]", &xi_identified[..4])?;
        Ok(xi_identified)
    }

    /// `[controller.adaptation]` but its `rls` table.
    fn check_adaptation(&self) -> Result<(), Invalid> {
        let max = limits::MAX_GAIN;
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
        ensure(
            a.unexplained_factor == 0.0 || (a.unexplained_factor >= 1.0 && a.unexplained_factor <= 100.0),
            "controller.adaptation.unexplained_factor",
            a.unexplained_factor,
            "must be 0 (off) or in [1, 100]",
        )?;
        ensure(
            a.unexplained_factor == 0.0 || a.estimator == EstimatorKind::Composite,
            "controller.adaptation.unexplained_factor",
            a.unexplained_factor,
            "holds the gradient term by the least-squares prediction error: needs estimator = \"composite\"",
        )?;
        ensure_in("controller.adaptation.unexplained_hold_s", a.unexplained_hold_s, 0.0, 60.0, " s")?;
        ensure_in("controller.adaptation.reset_hold_s", a.reset_hold_s, 0.0, 60.0, " s")?;
        ensure(
            !a.relearn_on_unexplained || a.unexplained_factor > 0.0,
            "controller.adaptation.relearn_on_unexplained",
            a.relearn_on_unexplained,
            "restarts the covariance when the unexplained-error gate holds: needs unexplained_factor > 0",
        )?;
        Ok(())
    }
}

/// `[controller.adaptation.rls]`.
fn check_rls(r: &RlsConfig) -> Result<(), Invalid> {
    ensure(
        r.forgetting_per_s.is_finite() && r.forgetting_per_s > 0.0 && r.forgetting_per_s <= 1.0,
        "controller.adaptation.rls.forgetting_per_s",
        r.forgetting_per_s,
        "must be in (0, 1]",
    )?;
    ensure(
        r.p0.is_finite() && r.p0 > 0.0 && r.trace_max.is_finite() && r.trace_max >= r.p0 && r.trace_max <= limits::MAX_GAIN,
        "controller.adaptation.rls.p0",
        [r.p0, r.trace_max],
        &format!("p0 must be > 0 and trace_max in [p0, {:e}]", limits::MAX_GAIN),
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
        r.gradient_relax_s.is_finite() && (0.0..=600.0).contains(&r.gradient_relax_s),
        "controller.adaptation.rls.gradient_relax_s",
        r.gradient_relax_s,
        "must be in [0, 600] s (0: one shared estimate)",
    )?;
    Ok(())
}
