//! The paper's controller: kinematic law (eq. 6), dynamic compensator
//! (eqs. 10-14) and gradient adaptation (eq. 23), with the robust options the
//! paper lacks. Pure: every call takes `dt`; no clock, no I/O.
//!
//! The hot path avoids 4 x 8 products: every regressor here is two diagonals,
//! so `G xi` and `G' e` are done per axis.

use crate::frames::{body_to_world, world_to_body, wrap_pi, Vec4};
use crate::model::{apply_diag_pair, VehicleState, Xi};
use crate::trajectory::Reference;
use serde::{Deserialize, Serialize};

/// The four controller cases the paper compares.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerCase {
    /// Case 1: `u = u_k`, the kinematic controller alone.
    Kinematic,
    /// Case 2: compensator with `xi_hat` fixed at `xi_init` (all ones by default).
    Fixed,
    /// Case 3: compensator with adaptation from `xi_init`.
    Adaptive,
    /// Case 4: compensator with the identified `xi`, no adaptation.
    Identified,
}

impl ControllerCase {
    pub const ALL: [ControllerCase; 4] = [
        ControllerCase::Kinematic,
        ControllerCase::Fixed,
        ControllerCase::Adaptive,
        ControllerCase::Identified,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ControllerCase::Kinematic => "kinematic",
            ControllerCase::Fixed => "fixed",
            ControllerCase::Adaptive => "adaptive",
            ControllerCase::Identified => "identified",
        }
    }

    pub fn parse(s: &str) -> Option<ControllerCase> {
        ControllerCase::ALL.into_iter().find(|c| c.name() == s)
    }
}

impl std::fmt::Display for ControllerCase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How `d/dt u_k` is obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Derivative {
    /// Backward difference of successive `u_k` (the authors' code). Zero on the first step.
    #[default]
    BackwardDifference,
    /// Analytic, from the reference's acceleration and the measured velocity.
    Analytic,
}

/// Options of the adaptation law. Defaults: the paper's law plus projection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptationConfig {
    /// Adaptation starts at this controller time (s); before it, `xi_hat` stays
    /// at its initial value (the paper's flight switches it on at 37.64 s).
    pub enable_after_s: f64,
    /// Clamp each `xi_hat_j` to `[xi_min_j, xi_max_j]` after every update. Keeps
    /// `D > 0` (xi1..xi4 > 0), which the Lyapunov proof needs, whatever the noise.
    pub projection: bool,
    pub xi_min: [f64; 8],
    pub xi_max: [f64; 8],
    /// Leakage (sigma-modification) rate `s`: adds `-s (xi_hat - xi_prior)` to the
    /// law. Bounds the drift under noise and poor excitation at the cost of a
    /// small bias towards the prior. 0 = off (the paper's law).
    pub leakage: f64,
    /// Prior for leakage; defaults to the initial `xi_hat` when absent.
    pub xi_prior: Option<[f64; 8]>,
    /// Dead zone on the velocity error: no update while `|e| < dead_zone`
    /// (per axis, body units). Stops noise from integrating into drift. 0 = off.
    pub dead_zone: [f64; 4],
    /// Freeze the update on a step whose command saturated (|u_i| >= 1): the
    /// plant did not receive the command the law assumes.
    pub freeze_on_saturation: bool,
}

impl Default for AdaptationConfig {
    fn default() -> Self {
        AdaptationConfig {
            enable_after_s: 0.0,
            projection: true,
            // xi5..xi8 = Kv/Ku >= 0: no vehicle has negative damping. Bounding
            // them at 0 keeps noise from driving the damping estimate negative
            // (measured: IAE -16 % on the paper plant at omega = 1).
            xi_min: [1e-3, 1e-3, 1e-3, 1e-3, 0.0, 0.0, 0.0, 0.0],
            xi_max: [20.0, 20.0, 20.0, 20.0, 20.0, 20.0, 20.0, 20.0],
            leakage: 0.0,
            xi_prior: None,
            dead_zone: [0.0; 4],
            freeze_on_saturation: false,
        }
    }
}

/// Gains and options of the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    pub case: ControllerCase,
    pub kappa1: [f64; 4],
    pub kappa2: [f64; 4],
    pub kd: [f64; 4],
    /// Diagonal of gamma (the law uses gamma^-1: large entries adapt slowly).
    pub gamma: [f64; 8],
    /// Initial `xi_hat` for the fixed and adaptive cases.
    pub xi_init: [f64; 8],
    /// Parameters of the identified case.
    pub xi_identified: [f64; 8],
    pub derivative: Derivative,
    pub adaptation: AdaptationConfig,
}

impl ControllerConfig {
    /// The authors' gains (PAPER.md) for `case`.
    pub fn paper(case: ControllerCase) -> ControllerConfig {
        ControllerConfig {
            case,
            kappa1: [1.2; 4],
            kappa2: [1.2; 4],
            kd: [1.2; 4],
            gamma: [13.0, 12.4, 0.1, 0.1, 2.0, 2.3, 0.8, 0.5],
            xi_init: [1.0; 8],
            xi_identified: crate::model::ModelGains::ARDRONE2.to_xi().into(),
            derivative: Derivative::BackwardDifference,
            adaptation: AdaptationConfig::default(),
        }
    }
}

/// Per-step flags from the runtime.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepFlags {
    /// The state is older than the staleness limit: command nothing new to learn from.
    pub stale: bool,
}

/// What one controller step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Command in [-1, 1] per axis, always finite.
    pub u: Vec4,
    /// Kinematic command `u_k` (body velocity reference).
    pub u_k: Vec4,
    /// Pose error `x_d - x` (yaw wrapped).
    pub pose_error: Vec4,
    /// `|e|` of the paper's metric.
    pub error_norm: f64,
    /// Some component of the unclamped command was outside [-1, 1].
    pub saturated: bool,
    /// The adaptation law moved `xi_hat` on this step.
    pub adapted: bool,
}

/// The paper's controller with its state (`xi_hat`, previous `u_k`, time).
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: ControllerConfig,
    xi_hat: Xi,
    xi_prior: Xi,
    gamma_inv: Xi,
    prev_u_k: Option<Vec4>,
    t: f64,
}

impl Controller {
    pub fn new(cfg: ControllerConfig) -> Controller {
        let xi_hat = match cfg.case {
            ControllerCase::Identified => Xi::from(cfg.xi_identified),
            _ => Xi::from(cfg.xi_init),
        };
        let xi_prior = cfg.adaptation.xi_prior.map(Xi::from).unwrap_or(xi_hat);
        Controller {
            gamma_inv: Xi::from_fn(|j, _| 1.0 / cfg.gamma[j]),
            cfg,
            xi_hat,
            xi_prior,
            prev_u_k: None,
            t: 0.0,
        }
    }

    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    pub fn xi_hat(&self) -> &Xi {
        &self.xi_hat
    }

    /// Controller time (s): the sum of the `dt`s stepped so far.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Forget the previous `u_k` (after a gap in the state stream), so the
    /// backward difference does not see a jump as a derivative.
    pub fn reset_derivative(&mut self) {
        self.prev_u_k = None;
    }

    /// The kinematic law (eq. 6): `u_k = F^-1 (xdot_d + kappa1 tanh(kappa2 xtilde))`.
    #[inline]
    pub fn kinematic(&self, state: &VehicleState, reference: &Reference) -> (Vec4, Vec4) {
        let mut err = reference.pose - state.pose;
        err[3] = wrap_pi(err[3]);
        let k1 = &self.cfg.kappa1;
        let k2 = &self.cfg.kappa2;
        let world = Vec4::from_fn(|i, _| reference.vel[i] + k1[i] * (k2[i] * err[i]).tanh());
        (world_to_body(state.pose[3], &world), err)
    }

    /// Analytic `d/dt u_k` along the measured motion.
    fn kinematic_rate(&self, state: &VehicleState, reference: &Reference, err: &Vec4) -> Vec4 {
        let psi = state.pose[3];
        let psidot = state.vel_body[3];
        let xdot_w = body_to_world(psi, &state.vel_body);
        let k1 = &self.cfg.kappa1;
        let k2 = &self.cfg.kappa2;
        let mut world = Vec4::zeros();
        let mut world_rate = Vec4::zeros();
        for i in 0..4 {
            let th = (k2[i] * err[i]).tanh();
            world[i] = reference.vel[i] + k1[i] * th;
            let err_rate = reference.vel[i] - xdot_w[i];
            world_rate[i] = reference.acc[i] + k1[i] * k2[i] * (1.0 - th * th) * err_rate;
        }
        // d/dt [F(-psi) w] = F(-psi) wdot + psidot dF(-psi)/dpsi w.
        let (s, c) = psi.sin_cos();
        let mut r = world_to_body(psi, &world_rate);
        r[0] += psidot * (-s * world[0] + c * world[1]);
        r[1] += psidot * (-c * world[0] - s * world[1]);
        r
    }

    /// One control step of length `dt` (s). Returns a finite command in [-1, 1].
    /// A non-finite state yields a zero command and leaves `xi_hat` untouched.
    pub fn step(&mut self, dt: f64, state: &VehicleState, reference: &Reference, flags: StepFlags) -> ControlOutput {
        let dt = if dt.is_finite() && dt > 0.0 { dt } else { 0.0 };
        self.t += dt;
        if !state.is_finite() || !reference.pose.iter().chain(reference.vel.iter()).all(|v| v.is_finite()) {
            self.prev_u_k = None;
            return ControlOutput {
                u: Vec4::zeros(),
                u_k: Vec4::zeros(),
                pose_error: Vec4::zeros(),
                error_norm: f64::NAN,
                saturated: false,
                adapted: false,
            };
        }
        let (u_k, err) = self.kinematic(state, reference);
        let error_norm = err.norm();
        let u_k_rate = match (self.cfg.derivative, self.prev_u_k) {
            (Derivative::Analytic, _) => self.kinematic_rate(state, reference, &err),
            (Derivative::BackwardDifference, Some(prev)) if dt > 0.0 => (u_k - prev) / dt,
            _ => Vec4::zeros(),
        };
        self.prev_u_k = Some(u_k);

        let raw = if self.cfg.case == ControllerCase::Kinematic {
            u_k
        } else {
            let e = u_k - state.vel_body;
            let sigma = Vec4::from_fn(|i, _| u_k_rate[i] + self.cfg.kd[i] * e[i]);
            apply_diag_pair(&sigma, &state.vel_body, &self.xi_hat)
        };
        let saturated = raw.iter().any(|v| v.abs() > 1.0);
        let u = Vec4::from_fn(|i, _| if raw[i].is_finite() { raw[i].clamp(-1.0, 1.0) } else { 0.0 });

        let adapted = self.cfg.case == ControllerCase::Adaptive && dt > 0.0 && self.adapt(dt, state, &u_k, &u_k_rate, saturated, flags);
        ControlOutput {
            u,
            u_k,
            pose_error: err,
            error_norm,
            saturated,
            adapted,
        }
    }

    /// Eq. 23 by explicit Euler, with the configured robust options.
    fn adapt(&mut self, dt: f64, state: &VehicleState, u_k: &Vec4, u_k_rate: &Vec4, saturated: bool, flags: StepFlags) -> bool {
        let a = &self.cfg.adaptation;
        if self.t < a.enable_after_s || flags.stale || (a.freeze_on_saturation && saturated) {
            return false;
        }
        let mut e = u_k - state.vel_body;
        for i in 0..4 {
            if e[i].abs() < a.dead_zone[i] {
                e[i] = 0.0;
            }
        }
        // G' e, column by column: row i of G has sigma_i at i and v_i at i + 4.
        let mut next = self.xi_hat;
        for i in 0..4 {
            let sigma = u_k_rate[i] + self.cfg.kd[i] * (u_k[i] - state.vel_body[i]);
            next[i] += dt * self.gamma_inv[i] * sigma * e[i];
            next[i + 4] += dt * self.gamma_inv[i + 4] * state.vel_body[i] * e[i];
        }
        if a.leakage > 0.0 {
            next -= (self.xi_hat - self.xi_prior) * (a.leakage * dt);
        }
        if a.projection {
            for j in 0..8 {
                next[j] = next[j].clamp(a.xi_min[j], a.xi_max[j]);
            }
        }
        if next.iter().all(|v| v.is_finite()) {
            self.xi_hat = next;
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelGains;
    use crate::plant::{NoiseConfig, Plant, PlantConfig};
    use crate::trajectory::Trajectory;
    use proptest::prelude::*;

    fn state(pose: [f64; 4], vel: [f64; 4]) -> VehicleState {
        VehicleState {
            pose: Vec4::from(pose),
            vel_body: Vec4::from(vel),
        }
    }

    #[test]
    fn kinematic_law_is_eq6() {
        let c = Controller::new(ControllerConfig::paper(ControllerCase::Kinematic));
        let s = state([0.0, 0.0, 1.0, 0.5], [0.0; 4]);
        let r = Reference {
            pose: Vec4::new(1.0, 0.0, 1.0, 0.5),
            vel: Vec4::new(0.1, 0.2, 0.0, 0.0),
            acc: Vec4::zeros(),
        };
        let (u_k, err) = c.kinematic(&s, &r);
        let world = Vec4::new(0.1 + 1.2 * (1.2f64).tanh(), 0.2, 0.0, 0.0);
        let expect = crate::frames::f_inverse(0.5) * world;
        assert!((u_k - expect).norm() < 1e-12);
        assert!((err - Vec4::new(1.0, 0.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn yaw_error_is_wrapped() {
        let c = Controller::new(ControllerConfig::paper(ControllerCase::Kinematic));
        let s = state([0.0, 0.0, 0.0, 3.1], [0.0; 4]);
        let r = Reference::hold(Vec4::new(0.0, 0.0, 0.0, -3.1));
        let (_, err) = c.kinematic(&s, &r);
        assert!((err[3] - (2.0 * std::f64::consts::PI - 6.2)).abs() < 1e-12);
    }

    #[test]
    fn compensator_with_true_parameters_gives_exponential_velocity_error() {
        // With xi = true xi, analytic du_k/dt and a fine step, e' = -Kd e.
        let gains = ModelGains::ARDRONE2;
        let mut cfg = ControllerConfig::paper(ControllerCase::Fixed);
        cfg.xi_init = gains.to_xi().into();
        cfg.derivative = Derivative::Analytic;
        cfg.kappa1 = [0.3; 4]; // keeps u inside [-1, 1]: no saturation in this test
        cfg.kd = [1.5, 1.0, 2.0, 0.8];
        let mut ctl = Controller::new(cfg);
        let traj = Trajectory::paper_figure8(0.3);
        let mut plant = Plant::new(PlantConfig::ideal(gains, [0.4, 1.7, 0.9, 0.1]));
        let dt = 1e-3;
        let mut e0: Option<Vec4> = None;
        for k in 0..3000 {
            let t = k as f64 * dt;
            let s = plant.true_state();
            let out = ctl.step(dt, &s, &traj.sample(t), StepFlags::default());
            assert!(!out.saturated);
            let e = out.u_k - s.vel_body;
            match e0 {
                None => e0 = Some(e),
                Some(e0) => {
                    for i in 0..4 {
                        let expect = e0[i] * (-cfg.kd[i] * (t - dt)).exp();
                        assert!(
                            (e[i] - expect).abs() < 2e-3 * e0[i].abs().max(0.05),
                            "axis {i} t {t}: {} vs {expect}",
                            e[i]
                        );
                    }
                }
            }
            plant.step(&out.u, dt);
        }
    }

    #[test]
    fn lyapunov_function_does_not_increase_on_the_exact_model() {
        let gains = ModelGains::ARDRONE2;
        let xi_true = gains.to_xi();
        let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
        cfg.derivative = Derivative::Analytic;
        cfg.kappa1 = [0.3; 4];
        cfg.gamma = [2.0; 8];
        cfg.xi_init = (xi_true * 1.5).into();
        cfg.adaptation.projection = false;
        let mut ctl = Controller::new(cfg);
        let traj = Trajectory::paper_figure8(0.5);
        let mut plant = Plant::new(PlantConfig::ideal(gains, [0.1, 1.9, 1.0, 0.0]));
        let dt = 2e-4;
        let lyap = |e: &Vec4, xi_hat: &Xi| {
            let mut v = 0.0;
            for i in 0..4 {
                v += 0.5 * xi_true[i] * e[i] * e[i];
            }
            for j in 0..8 {
                let d = xi_hat[j] - xi_true[j];
                v += 0.5 * cfg.gamma[j] * d * d;
            }
            v
        };
        let mut prev = f64::INFINITY;
        let first = {
            let s = plant.true_state();
            let (u_k, _) = ctl.kinematic(&s, &traj.sample(0.0));
            lyap(&(u_k - s.vel_body), ctl.xi_hat())
        };
        let mut last = first;
        for k in 0..50_000 {
            let t = k as f64 * dt;
            let s = plant.true_state();
            let xi_before = *ctl.xi_hat();
            let out = ctl.step(dt, &s, &traj.sample(t), StepFlags::default());
            assert!(!out.saturated);
            let v = lyap(&(out.u_k - s.vel_body), &xi_before);
            assert!(v <= prev + 1e-6 * (1.0 + prev.abs()), "V rose at t = {t}: {prev} -> {v}");
            prev = v;
            last = v;
            plant.step(&out.u, dt);
        }
        assert!(last < first, "V did not decrease: {first} -> {last}");
    }

    #[test]
    fn adaptation_identifies_the_plant_with_rich_excitation() {
        let gains = ModelGains {
            ku: [3.0, 4.0, 2.5, 2.0],
            kv: [0.8, 1.0, 2.0, 1.5],
        };
        let xi_true = gains.to_xi();
        let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
        cfg.derivative = Derivative::Analytic;
        cfg.gamma = [0.05; 8];
        cfg.xi_init = [1.0; 8];
        let mut ctl = Controller::new(cfg);
        // Several incommensurate frequencies per axis: persistently exciting.
        let traj = |t: f64| {
            let f = |a: f64, w1: f64, w2: f64, w3: f64| {
                (
                    a * ((w1 * t).sin() + 0.6 * (w2 * t).sin() + 0.3 * (w3 * t).cos()),
                    a * (w1 * (w1 * t).cos() + 0.6 * w2 * (w2 * t).cos() - 0.3 * w3 * (w3 * t).sin()),
                    a * (-w1 * w1 * (w1 * t).sin() - 0.6 * w2 * w2 * (w2 * t).sin() - 0.3 * w3 * w3 * (w3 * t).cos()),
                )
            };
            let ax = [
                f(0.4, 0.5, 1.3, 2.1),
                f(0.4, 0.6, 1.7, 2.3),
                f(0.2, 0.7, 1.9, 0.4),
                f(0.2, 0.4, 1.1, 1.9),
            ];
            Reference {
                pose: Vec4::from_fn(|i, _| ax[i].0),
                vel: Vec4::from_fn(|i, _| ax[i].1),
                acc: Vec4::from_fn(|i, _| ax[i].2),
            }
        };
        let mut plant = Plant::new(PlantConfig::ideal(gains, [0.0; 4]));
        let dt = 0.005;
        for k in 0..(400.0 / dt) as usize {
            let t = k as f64 * dt;
            let s = plant.true_state();
            let out = ctl.step(dt, &s, &traj(t), StepFlags::default());
            plant.step(&out.u, dt);
        }
        for j in 0..8 {
            let rel = (ctl.xi_hat()[j] - xi_true[j]).abs() / xi_true[j];
            assert!(
                rel < 0.05,
                "xi{}: {} vs {} ({:.1} %)",
                j + 1,
                ctl.xi_hat()[j],
                xi_true[j],
                rel * 100.0
            );
        }
    }

    #[test]
    fn projection_keeps_inertia_terms_positive_under_noise_and_delay() {
        let mut pc = PlantConfig::ideal(ModelGains::ARDRONE2, [0.0, 0.0, 1.0, 0.0]);
        pc.delay_s = 0.1;
        pc.lag_tau_s = Some([0.15; 4]);
        pc.noise = NoiseConfig {
            pose_std: [0.02, 0.02, 0.02, 0.02],
            vel_std: [0.3; 4],
            seed: 3,
        };
        let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
        cfg.gamma = [0.01; 8]; // aggressive: the unprotected law drifts here
        let mut ctl = Controller::new(cfg);
        let mut plant = Plant::new(pc);
        let traj = Trajectory::paper_figure8(1.0);
        let mut min_seen = f64::INFINITY;
        for k in 0..(120.0 * 30.0) as usize {
            let t = k as f64 / 30.0;
            let s = plant.measure();
            let out = ctl.step(1.0 / 30.0, &s, &traj.sample(t), StepFlags::default());
            assert!(out.u.iter().all(|v| v.is_finite() && v.abs() <= 1.0));
            for i in 0..4 {
                min_seen = min_seen.min(ctl.xi_hat()[i]);
            }
            plant.step(&out.u, 1.0 / 30.0);
        }
        assert!(min_seen > 0.0, "xi1..4 reached {min_seen}");
    }

    #[test]
    fn freezing_options_hold_xi() {
        let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
        cfg.adaptation.enable_after_s = 1.0;
        let mut ctl = Controller::new(cfg);
        let s = state([0.0; 4], [0.1, 0.0, 0.0, 0.0]);
        let r = Reference::hold(Vec4::new(0.5, 0.2, 0.1, 0.0));
        let out = ctl.step(0.5, &s, &r, StepFlags::default());
        assert!(!out.adapted);
        let out = ctl.step(0.6, &s, &r, StepFlags { stale: true });
        assert!(!out.adapted);
        let out = ctl.step(0.1, &s, &r, StepFlags::default());
        assert!(out.adapted);
        assert_ne!(*ctl.xi_hat(), Xi::from([1.0; 8]));
    }

    #[test]
    fn dead_zone_ignores_small_errors() {
        let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
        cfg.adaptation.dead_zone = [10.0; 4];
        let mut ctl = Controller::new(cfg);
        let s = state([0.0; 4], [0.0; 4]);
        ctl.step(0.1, &s, &Reference::hold(Vec4::new(0.5, 0.2, 0.1, 0.0)), StepFlags::default());
        assert_eq!(*ctl.xi_hat(), Xi::from([1.0; 8]));
    }

    #[test]
    fn non_finite_state_gives_zero_command() {
        let mut ctl = Controller::new(ControllerConfig::paper(ControllerCase::Adaptive));
        let s = state([f64::NAN, 0.0, 0.0, 0.0], [0.0; 4]);
        let out = ctl.step(0.03, &s, &Reference::hold(Vec4::zeros()), StepFlags::default());
        assert_eq!(out.u, Vec4::zeros());
        assert_eq!(*ctl.xi_hat(), Xi::from([1.0; 8]));
    }

    fn finite_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            -1e6f64..1e6,
            -10.0f64..10.0,
            Just(0.0),
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(1e300),
        ]
    }

    proptest! {
        #[test]
        fn command_is_always_finite_and_bounded(
            pose in prop::array::uniform4(finite_f64()),
            vel in prop::array::uniform4(finite_f64()),
            rpose in prop::array::uniform4(-100.0f64..100.0),
            dt in prop_oneof![0.0f64..1.0, Just(f64::NAN), Just(-1.0)],
            case in 0usize..4,
            steps in 1usize..5,
        ) {
            let mut ctl = Controller::new(ControllerConfig::paper(ControllerCase::ALL[case]));
            let s = state(pose, vel);
            for _ in 0..steps {
                let out = ctl.step(dt, &s, &Reference::hold(Vec4::from(rpose)), StepFlags::default());
                prop_assert!(out.u.iter().all(|v| v.is_finite() && v.abs() <= 1.0), "{:?}", out.u);
                prop_assert!(ctl.xi_hat().iter().all(|v| v.is_finite()));
                prop_assert!((0..4).all(|i| ctl.xi_hat()[i] > 0.0));
            }
        }
    }
}
