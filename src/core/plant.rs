//! The simulated vehicle: the paper's first-order model (eqs. 1-2) plus the
//! effects the model leaves out, each off by default.
//!
//! Pure: time advances only through `step(u, dt)`; noise comes from a seeded
//! generator owned by the plant, so a run is reproducible bit for bit.
//!
//! Integration: with no extras the model is linear per body axis with the
//! command held over the step, so velocities and yaw have a closed form and
//! only the horizontal position needs a quadrature (3-point Gauss-Legendre of
//! the rotated exact velocity; test `exact_matches_fine_rk4`: within 1e-3 m of
//! RK4 at 200 sub-steps after 300 ticks and 60 m of travel). With lag, delay
//! or wind the plant falls back to RK4 with `substeps` sub-steps.

use crate::core::autopilot::{AutopilotParams, AutopilotVehicle, Setpoint};
use crate::core::estimate_error::{EstimateError, EstimateErrorConfig};
use crate::core::frames::{body_to_world, world_to_body, wrap_pi, Vec4};
use crate::core::model::{ModelGains, VehicleState};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Gaussian measurement noise (standard deviations, per axis).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Pose noise `[m, m, m, rad]`.
    pub pose_std: [f64; 4],
    /// Body velocity noise `[m/s, m/s, m/s, rad/s]`.
    pub vel_std: [f64; 4],
    /// Seed of the noise generator (same seed, same run).
    pub seed: u64,
}

/// Wind as an air velocity in the world frame; drag acts on the velocity
/// relative to the air, so a vehicle commanded to zero drifts with the wind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WindConfig {
    /// Mean wind `[east, north, up]` in m/s.
    pub mean_mps: [f64; 3],
    /// Gust standard deviation per horizontal axis (m/s), Ornstein-Uhlenbeck.
    pub gust_std_mps: f64,
    /// Gust correlation time (s).
    pub gust_tau_s: f64,
}

impl Default for WindConfig {
    fn default() -> Self {
        WindConfig {
            mean_mps: [0.0; 3],
            gust_std_mps: 0.0,
            gust_tau_s: 2.0,
        }
    }
}

impl WindConfig {
    fn is_calm(&self) -> bool {
        self.mean_mps.iter().all(|w| *w == 0.0) && self.gust_std_mps == 0.0
    }
}

/// A step change of the model at `t_s` (a payload picked up, say).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamStep {
    pub t_s: f64,
    pub ku: [f64; 4],
    pub kv: [f64; 4],
}

/// A payload picked up at `t_s`: the mass grows by `mass_ratio`, so the same
/// command gives `1 / mass_ratio` of the acceleration (both Ku and Kv of the
/// paper's model scale by it; under an autopilot its integrators must catch up).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PayloadStep {
    pub t_s: f64,
    pub mass_ratio: f64,
}

/// Which integrator `step` uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Integrator {
    /// Closed form when no lag, delay or wind is configured, RK4 otherwise.
    #[default]
    Auto,
    /// Always RK4 with `substeps` sub-steps.
    Rk4,
}

/// Everything that defines a simulated vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantConfig {
    pub gains: ModelGains,
    pub integrator: Integrator,
    /// RK4 sub-steps per `step` when extras are on (ignored on the exact path).
    pub substeps: u32,
    /// First-order lag of the command per axis (s); `None` = no lag.
    pub lag_tau_s: Option<[f64; 4]>,
    /// Transport delay of the command (s).
    pub delay_s: f64,
    pub noise: NoiseConfig,
    /// The autopilot's estimate off the truth (slow; the white `noise`
    /// comes on top of it); `None` = the estimate is the truth.
    pub estimate_error: Option<EstimateErrorConfig>,
    pub wind: WindConfig,
    pub param_step: Option<ParamStep>,
    pub payload_step: Option<PayloadStep>,
    /// The vehicle flies under an autopilot's position/velocity controller
    /// (world frame) instead of the paper's body-frame model; it takes
    /// setpoints through [`Plant::step_setpoint`].
    pub autopilot: Option<AutopilotParams>,
    /// No flight below z = 0: the vehicle sits on the ground until commanded up.
    pub ground_contact: bool,
    pub initial_pose: [f64; 4],
}

impl PlantConfig {
    /// The ideal model with `gains`, starting at rest at `initial_pose`.
    pub fn ideal(gains: ModelGains, initial_pose: [f64; 4]) -> PlantConfig {
        PlantConfig {
            gains,
            integrator: Integrator::Auto,
            substeps: 10,
            lag_tau_s: None,
            delay_s: 0.0,
            noise: NoiseConfig::default(),
            estimate_error: None,
            wind: WindConfig::default(),
            param_step: None,
            payload_step: None,
            autopilot: None,
            ground_contact: false,
            initial_pose,
        }
    }

    fn is_ideal(&self) -> bool {
        self.integrator == Integrator::Auto
            && self.lag_tau_s.is_none()
            && self.delay_s == 0.0
            && self.wind.is_calm()
            && self.payload_step.is_none()
    }
}

/// Per-step constants of the exact path, recomputed when `dt` or the gains change.
#[derive(Debug, Clone)]
struct ExactCache {
    dt: f64,
    gains: ModelGains,
    /// `exp(-kv dt)`.
    decay_end: [f64; 4],
    /// `(1 - exp(-kv dt)) / kv`.
    integral_end: [f64; 4],
    /// Gauss-Legendre node times, weights and `exp(-kv tau)` / `(1-exp(-kv tau))/kv` there.
    node_w: [f64; 3],
    decay_node: [[f64; 4]; 3],
    integral_node: [f64; 3],
    node_t: [f64; 3],
}

impl ExactCache {
    fn new(dt: f64, gains: ModelGains) -> ExactCache {
        let x = (3.0f64 / 5.0).sqrt();
        let node_t = [0.5 * dt * (1.0 - x), 0.5 * dt, 0.5 * dt * (1.0 + x)];
        let node_w = [5.0 / 18.0 * dt, 8.0 / 18.0 * dt, 5.0 / 18.0 * dt];
        let decay_end = std::array::from_fn(|i| (-gains.kv[i] * dt).exp());
        let integral_end = std::array::from_fn(|i| (1.0 - decay_end[i]) / gains.kv[i]);
        let decay_node = std::array::from_fn(|n| std::array::from_fn(|i| (-gains.kv[i] * node_t[n]).exp()));
        let integral_node = std::array::from_fn(|n| (1.0 - decay_node[n][3]) / gains.kv[3]);
        ExactCache {
            dt,
            gains,
            decay_end,
            integral_end,
            node_w,
            decay_node,
            integral_node,
            node_t,
        }
    }
}

/// The simulated vehicle.
#[derive(Debug, Clone)]
pub struct Plant {
    config: PlantConfig,
    gains: ModelGains,
    t: f64,
    pose: Vec4,
    vel_body: Vec4,
    /// Command after the lag filter.
    u_effective: Vec4,
    /// Commands waiting out the transport delay: (time sent, command).
    delay_line: VecDeque<(f64, Vec4)>,
    u_delayed: Vec4,
    gust: [f64; 2],
    rng: ChaCha8Rng,
    cache: Option<ExactCache>,
    autopilot: Option<AutopilotVehicle>,
    payload_applied: bool,
    estimate_error: Option<EstimateError>,
}

impl Plant {
    pub fn new(config: PlantConfig) -> Plant {
        let pose = Vec4::from(config.initial_pose);
        Plant {
            gains: config.gains,
            t: 0.0,
            pose,
            vel_body: Vec4::zeros(),
            u_effective: Vec4::zeros(),
            delay_line: VecDeque::new(),
            u_delayed: Vec4::zeros(),
            gust: [0.0; 2],
            rng: ChaCha8Rng::seed_from_u64(config.noise.seed),
            cache: None,
            autopilot: config
                .autopilot
                .map(|p| AutopilotVehicle::new(p, config.initial_pose, config.ground_contact)),
            payload_applied: false,
            estimate_error: config.estimate_error.map(EstimateError::new),
            config,
        }
    }

    /// The autopilot model, when the vehicle flies under one.
    pub fn autopilot(&self) -> Option<&AutopilotVehicle> {
        self.autopilot.as_ref()
    }

    /// Change the autopilot's parameters in flight (PARAM_SET).
    pub fn set_autopilot_params(&mut self, params: AutopilotParams) {
        if let Some(a) = self.autopilot.as_mut() {
            a.set_params(params);
        }
    }

    /// Advance by `dt` seconds under the autopilot holding setpoint `sp`
    /// (a vehicle without an autopilot model ignores it). A non-finite
    /// setpoint is refused and the previous one kept.
    pub fn step_setpoint(&mut self, sp: &Setpoint, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) || self.autopilot.is_none() {
            return;
        }
        self.apply_model_steps(dt);
        self.advance_gust(dt);
        let wind = self.wind_world();
        let n = self.config.substeps.max(1);
        let h = dt / n as f64;
        let sp = self.setpoint_on_truth(sp);
        if let Some(e) = self.estimate_error.as_mut() {
            e.advance(dt);
        }
        if let Some(a) = self.autopilot.as_mut() {
            a.set_setpoint(sp);
            for _ in 0..n {
                a.step(h, wind);
            }
            let s = a.state();
            self.pose = s.pose;
            self.vel_body = s.vel_body;
        }
        self.t += dt;
    }

    /// The setpoint as the autopilot's loops act on the true state: they
    /// regulate the estimate, so a velocity setpoint `v` is flown as `v - b`
    /// (velocity error `b`) and a position setpoint `p` as `p - e_p`.
    /// A field the setpoint leaves out stays out: a position-only setpoint
    /// is flown on the estimated position, its velocity loop on the truth.
    fn setpoint_on_truth(&self, sp: &Setpoint) -> Setpoint {
        let Some(e) = &self.estimate_error else { return *sp };
        let (b, ep) = (e.velocity(), e.position());
        let mut out = *sp;
        for i in 0..3 {
            out.vel[i] = sp.vel[i].map(|v| v - b[i]);
            out.pos[i] = sp.pos[i].map(|p| p - ep[i]);
        }
        out
    }

    /// Time passes under the autopilot with the vehicle resting (motors
    /// idle on the ground): steps of the model still happen on time.
    pub fn idle(&mut self, dt: f64) {
        if dt.is_finite() && dt > 0.0 {
            self.apply_model_steps(dt);
            if let Some(e) = self.estimate_error.as_mut() {
                e.advance(dt);
            }
            self.t += dt;
        }
    }

    fn apply_model_steps(&mut self, dt: f64) {
        self.apply_payload(dt);
        if let Some(step) = self.config.param_step {
            let stepped = ModelGains { ku: step.ku, kv: step.kv };
            if self.t + 0.5 * dt >= step.t_s && self.gains != stepped {
                // Under an autopilot the model's step is a change of the
                // thrust per command: the response scales by the new Ku.
                // (A payload after it is overridden, as the step says the
                // model is this from now on.)
                let ratio = self.config.gains.ku[0] / step.ku[0];
                self.gains = stepped;
                if let Some(a) = self.autopilot.as_mut() {
                    a.set_mass_ratio(ratio);
                }
            }
        }
    }

    fn apply_payload(&mut self, dt: f64) {
        let Some(step) = self.config.payload_step else { return };
        if self.payload_applied || self.t + 0.5 * dt < step.t_s {
            return;
        }
        self.payload_applied = true;
        let r = step.mass_ratio;
        self.gains = ModelGains {
            ku: self.gains.ku.map(|k| k / r),
            kv: self.gains.kv.map(|k| k / r),
        };
        if let Some(a) = self.autopilot.as_mut() {
            a.set_mass_ratio(r);
        }
    }

    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The model currently in force (changes at a parameter step).
    pub fn gains(&self) -> ModelGains {
        self.gains
    }

    /// True state, without measurement noise.
    pub fn true_state(&self) -> VehicleState {
        VehicleState {
            pose: self.pose,
            vel_body: self.vel_body,
        }
    }

    /// Place the vehicle (at rest) somewhere else, as a reset would.
    pub fn set_pose(&mut self, pose: Vec4) {
        self.pose = pose;
        self.vel_body = Vec4::zeros();
        if let Some(a) = self.autopilot.as_mut() {
            a.reset(pose.into());
        }
    }

    /// True when the vehicle rests on the ground (only with ground contact).
    pub fn on_ground(&self) -> bool {
        if let Some(a) = &self.autopilot {
            return a.on_ground();
        }
        self.config.ground_contact && self.pose[2] <= 0.0 && self.vel_body[2] <= 0.0
    }

    /// The autopilot's estimate without the white noise: the true state
    /// plus the estimate error (the true state when there is none).
    pub fn estimate(&self) -> VehicleState {
        let mut s = self.true_state();
        if let Some(e) = &self.estimate_error {
            let (b, ep) = (e.velocity(), e.position());
            s.pose += Vec4::new(ep[0], ep[1], ep[2], 0.0);
            s.vel_body += world_to_body(s.pose[3], &Vec4::new(b[0], b[1], b[2], 0.0));
        }
        s
    }

    /// The estimate error is on: [`Plant::estimate`] differs from the truth.
    pub fn has_estimate_error(&self) -> bool {
        self.estimate_error.is_some()
    }

    /// What a sensor would report: the estimate plus seeded Gaussian noise.
    pub fn measure(&mut self) -> VehicleState {
        let mut s = self.estimate();
        let n = self.config.noise;
        for i in 0..4 {
            if n.pose_std[i] > 0.0 {
                s.pose[i] += n.pose_std[i] * self.gaussian();
            }
            if n.vel_std[i] > 0.0 {
                s.vel_body[i] += n.vel_std[i] * self.gaussian();
            }
        }
        s.pose[3] = wrap_pi(s.pose[3]);
        s
    }

    fn gaussian(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    /// Advance by `dt` seconds holding command `u` (clamped to [-1, 1];
    /// non-finite entries count as 0). A non-positive or non-finite `dt` is ignored.
    pub fn step(&mut self, u: &Vec4, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let u = Vec4::from_fn(|i, _| if u[i].is_finite() { u[i].clamp(-1.0, 1.0) } else { 0.0 });
        self.apply_model_steps(dt);
        if let Some(e) = self.estimate_error.as_mut() {
            e.advance(dt);
        }
        if self.config.is_ideal() {
            self.step_exact(&u, dt);
        } else {
            self.step_rk4(&u, dt);
        }
        self.t += dt;
        self.pose[3] = wrap_pi(self.pose[3]);
        self.apply_ground();
    }

    fn step_exact(&mut self, u: &Vec4, dt: f64) {
        let stale = match &self.cache {
            Some(c) => c.dt != dt || c.gains != self.gains,
            None => true,
        };
        if stale {
            self.cache = Some(ExactCache::new(dt, self.gains));
        }
        let Some(c) = self.cache.as_ref() else { return };
        let g = &self.gains;
        let v0 = self.vel_body;
        let vss: [f64; 4] = std::array::from_fn(|i| g.ku[i] * u[i] / g.kv[i]);
        // Horizontal position: integrate F(psi(tau)) v_b(tau) at the nodes.
        let (mut dx, mut dy) = (0.0, 0.0);
        for n in 0..3 {
            let d = &c.decay_node[n];
            let vx = vss[0] + (v0[0] - vss[0]) * d[0];
            let vy = vss[1] + (v0[1] - vss[1]) * d[1];
            let psi = self.pose[3] + vss[3] * c.node_t[n] + (v0[3] - vss[3]) * c.integral_node[n];
            let (s, co) = psi.sin_cos();
            dx += c.node_w[n] * (co * vx - s * vy);
            dy += c.node_w[n] * (s * vx + co * vy);
        }
        self.pose[0] += dx;
        self.pose[1] += dy;
        for i in 2..4 {
            self.pose[i] += vss[i] * dt + (v0[i] - vss[i]) * c.integral_end[i];
        }
        for i in 0..4 {
            self.vel_body[i] = vss[i] + (v0[i] - vss[i]) * c.decay_end[i];
        }
        self.u_effective = *u;
    }

    fn step_rk4(&mut self, u: &Vec4, dt: f64) {
        let n = self.config.substeps.max(1);
        let h = dt / n as f64;
        if self.config.delay_s > 0.0 {
            self.delay_line.push_back((self.t, *u));
        }
        self.advance_gust(dt);
        let wind = self.wind_world();
        for k in 0..n {
            let tk = self.t + k as f64 * h;
            let cmd = if self.config.delay_s > 0.0 { self.delayed_command(tk) } else { *u };
            let x0 = PlantVector {
                pose: self.pose,
                vel: self.vel_body,
                u_eff: self.u_effective,
            };
            let f = |x: &PlantVector| self.derivative(x, &cmd, &wind);
            let k1 = f(&x0);
            let k2 = f(&x0.add(&k1, 0.5 * h));
            let k3 = f(&x0.add(&k2, 0.5 * h));
            let k4 = f(&x0.add(&k3, h));
            let x1 = x0.add(&k1, h / 6.0).add(&k2, h / 3.0).add(&k3, h / 3.0).add(&k4, h / 6.0);
            self.pose = x1.pose;
            self.vel_body = x1.vel;
            self.u_effective = if self.config.lag_tau_s.is_some() { x1.u_eff } else { cmd };
            self.apply_ground();
        }
    }

    /// The command sent `delay_s` before `t` (zero before anything arrives).
    fn delayed_command(&mut self, t: f64) -> Vec4 {
        let due = t - self.config.delay_s + 1e-12;
        while let Some(&(ts, u)) = self.delay_line.front() {
            if ts <= due {
                self.u_delayed = u;
                self.delay_line.pop_front();
            } else {
                break;
            }
        }
        self.u_delayed
    }

    fn advance_gust(&mut self, dt: f64) {
        let w = self.config.wind;
        if w.gust_std_mps <= 0.0 {
            return;
        }
        let a = (-dt / w.gust_tau_s.max(1e-3)).exp();
        let b = w.gust_std_mps * (1.0 - a * a).sqrt();
        for i in 0..2 {
            let n = self.gaussian();
            self.gust[i] = a * self.gust[i] + b * n;
        }
    }

    fn wind_world(&self) -> [f64; 3] {
        let m = self.config.wind.mean_mps;
        [m[0] + self.gust[0], m[1] + self.gust[1], m[2]]
    }

    fn derivative(&self, x: &PlantVector, cmd: &Vec4, wind: &[f64; 3]) -> PlantVector {
        let g = &self.gains;
        let u_eff_dot = match self.config.lag_tau_s {
            Some(tau) => Vec4::from_fn(|i, _| (cmd[i] - x.u_eff[i]) / tau[i].max(1e-4)),
            None => Vec4::zeros(),
        };
        let u = if self.config.lag_tau_s.is_some() { x.u_eff } else { *cmd };
        // Air velocity in the body frame (yaw rotation only, as the model).
        let (s, c) = x.pose[3].sin_cos();
        let air = Vec4::new(c * wind[0] + s * wind[1], -s * wind[0] + c * wind[1], wind[2], 0.0);
        let acc = Vec4::from_fn(|i, _| g.ku[i] * u[i] - g.kv[i] * (x.vel[i] - air[i]));
        PlantVector {
            pose: body_to_world(x.pose[3], &x.vel),
            vel: acc,
            u_eff: u_eff_dot,
        }
    }

    fn apply_ground(&mut self) {
        if self.config.ground_contact && self.pose[2] <= 0.0 {
            self.pose[2] = 0.0;
            if self.vel_body[2] <= 0.0 {
                // Resting on the ground: no sinking, no sliding, no spinning.
                self.vel_body = Vec4::zeros();
            }
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct PlantVector {
    pose: Vec4,
    vel: Vec4,
    u_eff: Vec4,
}

impl PlantVector {
    fn add(&self, d: &PlantVector, h: f64) -> PlantVector {
        PlantVector {
            pose: self.pose + d.pose * h,
            vel: self.vel + d.vel * h,
            u_eff: self.u_eff + d.u_eff * h,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ideal() -> PlantConfig {
        PlantConfig::ideal(ModelGains::ARDRONE2, [0.0, 0.0, 1.0, 0.0])
    }

    #[test]
    fn exact_matches_fine_rk4() {
        let mut exact = Plant::new(ideal());
        let mut cfg = ideal();
        cfg.substeps = 200;
        cfg.integrator = Integrator::Rk4;
        let mut rk = Plant::new(cfg);
        for k in 0..300 {
            let t = k as f64 / 30.0;
            let u = Vec4::new((0.7 * t).sin(), (0.3 * t).cos(), 0.5 * (1.1 * t).sin(), 0.8 * (0.5 * t).cos());
            exact.step(&u, 1.0 / 30.0);
            rk.step(&u, 1.0 / 30.0);
        }
        let (a, b) = (exact.true_state(), rk.true_state());
        assert!((a.pose - b.pose).norm() < 1e-3, "{} vs {}", a.pose, b.pose);
        assert!((a.vel_body - b.vel_body).norm() < 1e-3);
    }

    #[test]
    fn constant_command_reaches_steady_speed() {
        let mut p = Plant::new(ideal());
        for _ in 0..3000 {
            p.step(&Vec4::new(0.5, 0.0, 0.0, 0.0), 0.01);
        }
        let v = p.true_state().vel_body[0];
        assert!((v - 0.5 * 4.72 / 0.28).abs() < 0.05, "{v}");
    }

    #[test]
    fn command_is_clamped_and_sanitised() {
        let mut a = Plant::new(ideal());
        let mut b = Plant::new(ideal());
        a.step(&Vec4::new(5.0, -9.0, f64::NAN, f64::INFINITY), 0.1);
        b.step(&Vec4::new(1.0, -1.0, 0.0, 0.0), 0.1);
        assert_eq!(a.true_state(), b.true_state());
        a.step(&Vec4::zeros(), f64::NAN);
        assert!(a.true_state().is_finite());
    }

    #[test]
    fn delay_postpones_the_response() {
        let mut cfg = ideal();
        cfg.delay_s = 0.1;
        let mut p = Plant::new(cfg);
        for _ in 0..9 {
            p.step(&Vec4::new(1.0, 0.0, 0.0, 0.0), 0.01);
        }
        assert_eq!(p.true_state().vel_body[0], 0.0);
        for _ in 0..5 {
            p.step(&Vec4::new(1.0, 0.0, 0.0, 0.0), 0.01);
        }
        assert!(p.true_state().vel_body[0] > 0.0);
    }

    #[test]
    fn lag_slows_the_response() {
        let mut cfg = ideal();
        cfg.lag_tau_s = Some([0.3; 4]);
        let mut lagged = Plant::new(cfg);
        let mut plain = Plant::new(ideal());
        for _ in 0..10 {
            lagged.step(&Vec4::new(1.0, 0.0, 0.0, 0.0), 0.01);
            plain.step(&Vec4::new(1.0, 0.0, 0.0, 0.0), 0.01);
        }
        let (a, b) = (lagged.true_state().vel_body[0], plain.true_state().vel_body[0]);
        assert!(a > 0.0 && a < 0.5 * b, "lagged {a}, plain {b}");
    }

    #[test]
    fn wind_pushes_a_hovering_vehicle() {
        let mut cfg = ideal();
        cfg.wind.mean_mps = [1.0, 0.0, 0.0];
        let mut p = Plant::new(cfg);
        for _ in 0..2000 {
            p.step(&Vec4::zeros(), 0.01);
        }
        let s = p.true_state();
        assert!(s.pose[0] > 5.0, "{}", s.pose);
        assert!((s.vel_body[0] - 1.0).abs() < 0.05);
    }

    #[test]
    fn noise_is_seeded() {
        let mut cfg = ideal();
        cfg.noise = NoiseConfig {
            pose_std: [0.01; 4],
            vel_std: [0.05; 4],
            seed: 7,
        };
        let mut a = Plant::new(cfg.clone());
        let mut b = Plant::new(cfg.clone());
        let (ma, mb) = (a.measure(), b.measure());
        assert_eq!(ma, mb);
        assert_ne!(ma, a.true_state());
        cfg.noise.seed = 8;
        assert_ne!(Plant::new(cfg).measure(), ma);
    }

    #[test]
    fn parameter_step_changes_the_model() {
        let mut cfg = ideal();
        cfg.param_step = Some(ParamStep {
            t_s: 1.0,
            ku: [2.0; 4],
            kv: [1.0; 4],
        });
        let mut p = Plant::new(cfg);
        p.step(&Vec4::zeros(), 0.5);
        assert_eq!(p.gains(), ModelGains::ARDRONE2);
        p.step(&Vec4::zeros(), 0.4);
        assert_eq!(p.gains(), ModelGains::ARDRONE2);
        p.step(&Vec4::zeros(), 0.2);
        assert_eq!(p.gains().ku, [2.0; 4]);
    }

    proptest::proptest! {
        #[test]
        fn state_stays_finite_for_any_command(
            u in proptest::array::uniform4(proptest::prop_oneof![-1e9f64..1e9, proptest::strategy::Just(f64::NAN), proptest::strategy::Just(f64::INFINITY)]),
            dt in proptest::prop_oneof![0.0f64..0.5, proptest::strategy::Just(f64::NAN), proptest::strategy::Just(-1.0)],
            extras in proptest::bool::ANY,
        ) {
            let mut cfg = ideal();
            if extras {
                cfg.lag_tau_s = Some([0.05; 4]);
                cfg.delay_s = 0.05;
                cfg.wind.gust_std_mps = 1.0;
                cfg.noise.vel_std = [0.1; 4];
                cfg.ground_contact = true;
            }
            let mut p = Plant::new(cfg);
            for _ in 0..20 {
                p.step(&Vec4::from(u), dt);
                proptest::prop_assert!(p.true_state().is_finite());
                proptest::prop_assert!(p.measure().is_finite());
            }
        }
    }

    #[test]
    fn ground_stops_the_fall() {
        let mut cfg = ideal();
        cfg.ground_contact = true;
        cfg.initial_pose = [0.0, 0.0, 0.2, 0.0];
        let mut p = Plant::new(cfg);
        for _ in 0..200 {
            p.step(&Vec4::new(0.5, 0.0, -1.0, 0.0), 0.01);
        }
        assert!(p.on_ground());
        let s = p.true_state();
        assert_eq!(s.pose[2], 0.0);
        assert_eq!(s.vel_body, Vec4::zeros());
        for _ in 0..100 {
            p.step(&Vec4::new(0.0, 0.0, 1.0, 0.0), 0.01);
        }
        assert!(p.true_state().pose[2] > 0.1);
    }
}
