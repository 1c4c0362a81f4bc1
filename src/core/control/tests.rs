use super::estimators::AxisRls;
use super::*;
use crate::core::model::ModelGains;
use crate::core::plant::{NoiseConfig, Plant, PlantConfig};
use crate::core::trajectory::Trajectory;
use proptest::prelude::*;

fn state(pose: [f64; 4], vel: [f64; 4]) -> VehicleState {
    VehicleState {
        pose: Vec4::from(pose),
        vel_body: Vec4::from(vel),
    }
}

#[test]
fn clip_hold_off_ends_after_its_time_or_when_clipping_persists() {
    let dt = 0.1;
    let mut ax = AxisRls {
        since_clipped_s: f64::INFINITY,
        ..AxisRls::default()
    };
    assert!(!ax.held_off(1.0, 2.0), "never clipped");
    for _ in 0..5 {
        ax.track_clipping(1.0, dt);
    }
    assert!(ax.held_off(1.0, 2.0), "just clipped");
    for _ in 0..9 {
        ax.track_clipping(0.5, dt);
    }
    assert!(ax.held_off(1.0, 2.0), "0.9 s after");
    ax.track_clipping(-0.5, dt);
    ax.track_clipping(-0.5, dt);
    assert!(!ax.held_off(1.0, 2.0), "1.1 s after");
    for _ in 0..25 {
        ax.track_clipping(-1.0, dt);
    }
    assert!(!ax.held_off(1.0, 2.0), "clipped 2.5 s: learn to get out");
    for _ in 0..3 {
        ax.track_clipping(0.0, dt);
    }
    assert!(!ax.held_off(1.0, 2.0), "2.2 s net clipped: still escaping");
    for _ in 0..3 {
        ax.track_clipping(0.0, dt);
    }
    assert!(ax.held_off(1.0, 2.0), "1.9 s net, 0.6 s after: held off again");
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
    let expect = crate::core::frames::f_inverse(0.5) * world;
    assert!((u_k - expect).norm() < 1e-12);
    assert!((err - Vec4::new(1.0, 0.0, 0.0, 0.0)).norm() < 1e-12);
}

/// A vehicle whose velocity is the command minus a bias of 0.3 m/s on x
/// (what an autopilot does when the velocity it regulates is off from the
/// motion): the end pose error of the kinematic law after 60 s at rest on the
/// reference.
fn standing_error_under_a_velocity_bias(ki: f64, i_limit: f64) -> f64 {
    let mut cfg = ControllerConfig::paper(ControllerCase::Kinematic);
    cfg.ki = [ki; 4];
    cfg.i_limit = [i_limit; 4];
    let mut c = Controller::new(cfg);
    let r = Reference {
        pose: Vec4::new(0.0, 0.0, 1.0, 0.0),
        vel: Vec4::zeros(),
        acc: Vec4::zeros(),
    };
    let dt = 0.02;
    let mut s = state([0.0, 0.0, 1.0, 0.0], [0.0; 4]);
    for _ in 0..3000 {
        let out = c.step(dt, &s, &r, StepFlags::default());
        let v = Vec4::new(out.u[0] - 0.3, out.u[1], out.u[2], out.u[3]);
        s.pose += v * dt;
        s.vel_body = v;
    }
    (r.pose - s.pose).norm()
}

#[test]
fn the_integral_term_takes_out_a_velocity_bias_within_its_bound() {
    // The paper's law (ki = 0): tanh(1.2 e) * 1.2 = 0.3, e = 0.213 m.
    let p = standing_error_under_a_velocity_bias(0.0, 0.5);
    assert!((p - (0.25f64).atanh() / 1.2).abs() < 1e-3, "{p}");
    let i = standing_error_under_a_velocity_bias(0.5, 0.5);
    assert!(i < 0.01, "with the integral: {i}");
    // Bounded at 0.1 m/s, it takes out 0.1 of the 0.3: e = atanh(0.2 / 1.2) / 1.2.
    let b = standing_error_under_a_velocity_bias(0.5, 0.1);
    assert!((b - (0.2f64 / 1.2).atanh() / 1.2).abs() < 2e-3, "bounded: {b}");
}

/// A vehicle whose velocity estimate follows the command exactly while its
/// position estimate moves at that velocity plus a drift that wanders
/// (0.4 m/s at 0.05 Hz, PX4 SIH's order; its size there: docs/firmware.md):
/// the rms pose error of the kinematic law on x over 60 s at rest on the
/// reference.
fn rms_error_under_a_wandering_drift(ki: f64, drift_observer: f64) -> f64 {
    let mut cfg = ControllerConfig::paper(ControllerCase::Kinematic);
    cfg.ki = [ki; 4];
    cfg.i_limit = [1.0; 4];
    cfg.drift_observer = [drift_observer; 4];
    let mut c = Controller::new(cfg);
    let r = Reference::hold(Vec4::new(0.0, 0.0, 1.0, 0.0));
    let dt = 1.0 / 30.0;
    let mut s = state([0.0, 0.0, 1.0, 0.0], [0.0; 4]);
    let mut sum = 0.0;
    let n = 1800;
    for k in 0..n {
        let t = k as f64 * dt;
        let out = c.step(dt, &s, &r, StepFlags::default());
        let drift = 0.4 * (2.0 * std::f64::consts::PI * 0.05 * t).sin();
        s.vel_body = out.u;
        s.pose += (out.u + Vec4::new(drift, 0.0, 0.0, 0.0)) * dt;
        sum += (r.pose[0] - s.pose[0]).powi(2);
    }
    (sum / n as f64).sqrt()
}

#[test]
fn the_drift_observer_takes_out_a_drift_the_integral_lags() {
    let paper = rms_error_under_a_wandering_drift(0.0, 0.0);
    let integral = rms_error_under_a_wandering_drift(1.0, 0.0);
    let observer = rms_error_under_a_wandering_drift(0.0, 2.0);
    let both = rms_error_under_a_wandering_drift(1.0, 2.0);
    // The four values: docs/tracking.md, "Figures behind the code's
    // defaults". The paper's law keeps e = atanh(d / 1.2) / 1.2.
    assert!(paper > 0.15, "paper {paper}");
    assert!(integral < 0.5 * paper, "integral {integral} paper {paper}");
    // The observer sees the drift without waiting for an error to build,
    // but lags it by about 2 / w (1 s); the integral takes out what is left.
    assert!(observer < 0.8 * integral, "observer {observer} integral {integral}");
    assert!(both < 0.45 * integral, "both {both} integral {integral}");
}

/// The feedforward baseline (`v_d + kp e`) on the vehicle of
/// [`rms_error_under_a_wandering_drift`], with the drift observer beneath
/// it or without: the rms pose error on x over 60 s at rest.
fn feedforward_rms_under_a_wandering_drift(observer: bool) -> f64 {
    let mut cfg = ControllerConfig::paper(ControllerCase::Feedforward);
    cfg.drift_observer = [5.0, 5.0, 5.0, 0.0];
    cfg.drift_limit = [2.0; 4];
    cfg.feedforward.kp = [2.0; 4];
    cfg.feedforward.observer = observer;
    let mut c = Controller::new(cfg);
    let r = Reference::hold(Vec4::new(0.0, 0.0, 1.0, 0.0));
    let dt = 1.0 / 30.0;
    let mut s = state([0.0, 0.0, 1.0, 0.0], [0.0; 4]);
    let mut sum = 0.0;
    let n = 1800;
    for k in 0..n {
        let t = k as f64 * dt;
        let out = c.step(dt, &s, &r, StepFlags::default());
        let drift = 0.4 * (2.0 * std::f64::consts::PI * 0.05 * t).sin();
        // World frame at yaw 0: the body velocity is the command.
        s.vel_body = out.u;
        s.pose += (out.u + Vec4::new(drift, 0.0, 0.0, 0.0)) * dt;
        sum += (r.pose[0] - s.pose[0]).powi(2);
    }
    (sum / n as f64).sqrt()
}

#[test]
fn the_feedforward_baseline_flies_on_the_drift_observer_too() {
    let bare = feedforward_rms_under_a_wandering_drift(false);
    let observed = feedforward_rms_under_a_wandering_drift(true);
    // Without it the drift stands as e = d / kp (0.2 m at its peak, 0.14 rms);
    // the observer takes out all but its lag.
    assert!(bare > 0.1, "bare {bare}");
    assert!(observed < 0.5 * bare, "observed {observed} bare {bare}");
    // It is on unless a config turns it off.
    assert!(FeedforwardGains::default().observer);
}

/// The drift observer after 6 s of a pose moving at 0.3 m/s on x while the
/// velocity reads 0; with `gaps`, every tenth sample is missing: the timer
/// steps again on the old state (`repeated`), and the next sample's dt spans
/// the gap.
fn drift_after_samples(gaps: bool) -> f64 {
    let mut cfg = ControllerConfig::paper(ControllerCase::Kinematic);
    cfg.drift_observer = [3.0, 3.0, 3.0, 0.0];
    let mut c = Controller::new(cfg);
    let r = Reference::hold(Vec4::new(0.0, 0.0, 1.0, 0.0));
    let dt = 1.0 / 30.0;
    let mut since_last = 0.0;
    let mut last = state([0.0, 0.0, 1.0, 0.0], [0.0; 4]);
    for k in 0..180 {
        let s = state([0.3 * k as f64 * dt, 0.0, 1.0, 0.0], [0.0; 4]);
        since_last += dt;
        if gaps && k % 10 == 5 {
            let repeated = StepFlags {
                repeated: true,
                ..StepFlags::default()
            };
            c.step(dt, &last, &r, repeated);
            continue;
        }
        c.step(since_last, &s, &r, StepFlags::default());
        since_last = 0.0;
        last = s;
    }
    c.drift()[0]
}

#[test]
fn a_timer_step_on_an_old_state_does_not_move_the_drift() {
    let every = drift_after_samples(false);
    let gaps = drift_after_samples(true);
    assert!((every - 0.3).abs() < 0.01, "{every}");
    assert!((gaps - every).abs() < 0.005, "with gaps {gaps}, without {every}");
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
    let out = ctl.step(
        0.6,
        &s,
        &r,
        StepFlags {
            stale: true,
            ..StepFlags::default()
        },
    );
    assert!(!out.adapted);
    let before = *ctl.xi_hat();
    let out = ctl.step(
        0.1,
        &s,
        &r,
        StepFlags {
            grounded: true,
            ..StepFlags::default()
        },
    );
    assert!(!out.adapted, "learned while the vehicle was on the ground");
    assert_eq!(*ctl.xi_hat(), before);
    let out = ctl.step(0.1, &s, &r, StepFlags::default());
    assert!(out.adapted);
    assert_ne!(*ctl.xi_hat(), Xi::from([1.0; 8]));
}

#[test]
fn nothing_is_learned_for_reset_hold_s_after_an_estimate_jump() {
    let s = state([0.0; 4], [0.1, 0.0, 0.0, 0.0]);
    let r = Reference::hold(Vec4::new(0.5, 0.2, 0.1, 0.0));
    let jump = Vec4::new(0.0, 3.0, 0.0, 0.0);
    let mut ctl = Controller::new(ControllerConfig::paper(ControllerCase::Adaptive));
    assert_eq!(ctl.config().adaptation.reset_hold_s, 5.0, "the default");
    assert!(ctl.step(0.1, &s, &r, StepFlags::default()).adapted);
    ctl.shift_estimate(&jump);
    let before = *ctl.xi_hat();
    // 4.9 s of steps after the shift: held.
    for _ in 0..49 {
        assert!(
            !ctl.step(0.1, &s, &r, StepFlags::default()).adapted,
            "learned from a settling estimate"
        );
    }
    assert_eq!(*ctl.xi_hat(), before);
    ctl.step(0.1, &s, &r, StepFlags::default());
    assert!(
        ctl.step(0.1, &s, &r, StepFlags::default()).adapted,
        "still held 5.1 s after the shift"
    );
    // A shift that is not finite is not a jump; 0 turns the hold off.
    ctl.shift_estimate(&Vec4::new(f64::NAN, 0.0, 0.0, 0.0));
    assert!(ctl.step(0.1, &s, &r, StepFlags::default()).adapted);
    let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
    cfg.adaptation.reset_hold_s = 0.0;
    let mut off = Controller::new(cfg);
    off.shift_estimate(&jump);
    assert!(off.step(0.1, &s, &r, StepFlags::default()).adapted);
}

#[test]
fn adaptation_held_and_case_switched_in_flight() {
    let mut ctl = Controller::new(ControllerConfig::paper(ControllerCase::Adaptive));
    let s = state([0.0; 4], [0.1, 0.0, 0.0, 0.0]);
    let r = Reference::hold(Vec4::new(0.5, 0.2, 0.1, 0.0));
    ctl.set_adaptation(false);
    assert!(!ctl.step(0.1, &s, &r, StepFlags::default()).adapted);
    assert_eq!(*ctl.xi_hat(), Xi::from([1.0; 8]), "held");
    ctl.set_adaptation(true);
    assert!(ctl.step(0.1, &s, &r, StepFlags::default()).adapted);
    let learned = *ctl.xi_hat();
    ctl.set_case(ControllerCase::Fixed);
    assert!(!ctl.step(0.1, &s, &r, StepFlags::default()).adapted);
    assert_eq!(*ctl.xi_hat(), learned, "fixed keeps what was learned");
    ctl.set_case(ControllerCase::Identified);
    assert_eq!(*ctl.xi_hat(), Xi::from(ctl.config().xi_identified));
}

fn rls_config() -> ControllerConfig {
    let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
    cfg.adaptation.estimator = EstimatorKind::Rls;
    cfg
}

#[test]
fn least_squares_covariance_moves_only_on_steps_it_learns_from() {
    let mut ctl = Controller::new(rls_config());
    let r = Reference::hold(Vec4::new(0.5, 0.2, 0.1, 0.0));
    ctl.set_adaptation(false);
    let p0 = ctl.rls.axes[0].p;
    for k in 0..60 {
        let v = 0.3 * (k as f64 * 0.3).sin();
        ctl.step(1.0 / 30.0, &state([0.0; 4], [v, v, v, v]), &r, StepFlags::default());
    }
    assert_eq!(ctl.rls.axes[0].p, p0, "held: the covariance is not spent on unused data");
    assert!(ctl.rls.primed, "the filters still run while held");
    ctl.set_adaptation(true);
    for k in 60..120 {
        let v = 0.3 * (k as f64 * 0.3).sin();
        ctl.step(1.0 / 30.0, &state([0.0; 4], [v, v, v, v]), &r, StepFlags::default());
    }
    assert_ne!(ctl.rls.axes[0].p, p0, "learning shrinks it");
}

#[test]
fn white_velocity_noise_at_rest_does_not_pass_the_excitation_gate() {
    use rand::{Rng, SeedableRng};
    let mut cfg = rls_config();
    cfg.adaptation.rls.filter_tau_s = 0.3; // the shipped profiles'
    let mut ctl = Controller::new(cfg);
    let r = Reference::hold(Vec4::zeros());
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    // Hovering on the reference: 0.03 m/s of white velocity noise (the
    // profiles' vel_std) and nothing else to learn from. A first-order
    // filter's difference (the old a_f, 0.1 m/s^2 rms here) passed the
    // 0.05 gate on most steps.
    let mut learned = 0;
    for _ in 0..900 {
        let n: f64 = (rng.gen::<f64>() - 0.5) * 0.03 * 12f64.sqrt();
        let before = ctl.rls.axes[0].p;
        ctl.step(1.0 / 30.0, &state([0.0; 4], [n, 0.0, 0.0, 0.0]), &r, StepFlags::default());
        learned += usize::from(ctl.rls.axes[0].p != before);
    }
    assert!(learned < 900 / 50, "noise counted as excitation on {learned} of 900 steps");
}

/// Climb at `v0` on a law whose every command is the one the prior model
/// says holds `v0`, from the first step; the least-squares estimate after
/// `steps` steps of 1/30 s.
fn least_squares_after_a_steady_climb(v0: f64, steps: usize) -> Xi {
    let mut ctl = Controller::new(rls_config());
    let dt = 1.0 / 30.0;
    for k in 0..steps {
        let t = k as f64 * dt;
        let pose = Vec4::new(0.0, 0.0, v0 * t, 0.0);
        let r = Reference {
            pose,
            vel: Vec4::new(0.0, 0.0, v0, 0.0),
            acc: Vec4::zeros(),
        };
        ctl.step(dt, &state(pose.into(), [0.0, 0.0, v0, 0.0]), &r, StepFlags::default());
    }
    *ctl.xi_hat()
}

#[test]
fn a_mission_that_begins_in_motion_teaches_the_least_squares_nothing_false() {
    // On the reference at 0.3 m/s the paper's law with xi = 1 asks for
    // exactly 0.3 m/s: the prior explains everything, so the estimate must
    // stay. Filters primed on the command at rest (zero before the law's
    // first command; or the command while the vehicle still decelerated)
    // read the climb as a velocity no command caused: xi7 fell to 0.36.
    let xi = least_squares_after_a_steady_climb(0.3, 90);
    for (j, x) in xi.iter().enumerate() {
        assert!((x - 1.0).abs() < 1e-3, "xi{} moved to {x} on data the prior explains", j + 1);
    }
}

/// A composite controller hovering on its reference (nothing for the least
/// squares to learn from) whose `xi5` the gradient term raised by `kick`,
/// after `seconds`: `(xi5, the least squares' own xi5)`.
fn a_gradient_kick_after(relax_s: f64, kick: f64, seconds: f64) -> (f64, f64) {
    let mut cfg = rls_config();
    cfg.adaptation.estimator = EstimatorKind::Composite;
    cfg.adaptation.dead_zone = [1e3; 4]; // no gradient step of its own
    cfg.adaptation.rls.gradient_relax_s = relax_s;
    let mut ctl = Controller::new(cfg);
    let r = Reference::hold(Vec4::zeros());
    let dt = 1.0 / 30.0;
    let hover = state([0.0; 4], [0.0; 4]);
    for _ in 0..10 {
        ctl.step(dt, &hover, &r, StepFlags::default());
    }
    ctl.xi_hat[4] += kick;
    for _ in 0..(seconds / dt).round() as usize {
        ctl.step(dt, &hover, &r, StepFlags::default());
    }
    (ctl.xi_hat[4], ctl.rls.axes[0].theta[1])
}

#[test]
fn what_the_gradient_added_relaxes_to_the_least_squares_own_estimate() {
    let (xi5, own) = a_gradient_kick_after(2.0, 0.1, 2.0);
    assert_eq!(own, 1.0, "the least squares' estimate is its own data's");
    // One time constant: e^-1 of the kick left ((1 - dt / T)^(T / dt) at 30 Hz).
    let left = (xi5 - own) / 0.1;
    assert!(
        (left - (-1.0f64).exp()).abs() < 0.01,
        "{left} of the kick left after one time constant"
    );
    let (xi5, _) = a_gradient_kick_after(2.0, 0.1, 20.0);
    assert!((xi5 - 1.0).abs() < 1e-5, "gone after ten: {xi5}");
    // Off (the default): a kick stays until data say otherwise.
    let (xi5, _) = a_gradient_kick_after(0.0, 0.1, 20.0);
    assert!((xi5 - 1.1).abs() < 1e-12, "{xi5}");
}

#[test]
fn switching_case_starts_the_estimator_filters_afresh() {
    let mut ctl = Controller::new(rls_config());
    let r = Reference::hold(Vec4::new(0.5, 0.2, 0.1, 0.0));
    ctl.step(0.1, &state([0.0; 4], [0.2, 0.0, 0.0, 0.0]), &r, StepFlags::default());
    ctl.step(0.1, &state([0.0; 4], [0.2, 0.0, 0.0, 0.0]), &r, StepFlags::default());
    assert!(ctl.rls.primed && !ctl.rls.history.is_empty());
    ctl.set_case(ControllerCase::Fixed);
    assert!(!ctl.rls.primed && ctl.rls.history.is_empty());
    // The same case again changes nothing.
    ctl.step(0.1, &state([0.0; 4], [0.2, 0.0, 0.0, 0.0]), &r, StepFlags::default());
    ctl.set_case(ControllerCase::Fixed);
    assert!(ctl.prev_u_k.is_some());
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

/// A vehicle moving steadily at 1.75 m/s on x, its position consistent with
/// its velocity, sampled at 30 Hz with one gap of 200 ms after 3 s: the
/// largest |drift| over the second after the gap. The step's dt at the gap
/// is what the runtime gives the law (at most four periods); the observer
/// spans the gap by `sample_dt_s` when it is given.
fn drift_after_a_gap(vehicle_clock: bool) -> f64 {
    let mut cfg = ControllerConfig::paper(ControllerCase::Kinematic);
    cfg.drift_observer = [5.0, 5.0, 5.0, 0.0];
    cfg.drift_limit = [2.0; 4];
    let mut c = Controller::new(cfg);
    let period = 1.0 / 30.0;
    let v = 1.75;
    let mut t = 0.0;
    let mut worst: f64 = 0.0;
    for k in 0..150 {
        let interval = if k == 90 { 0.2 } else { period };
        t += interval;
        let s = state([v * t, 0.0, 1.0, 0.0], [v, 0.0, 0.0, 0.0]);
        let r = Reference::hold(Vec4::new(v * t, 0.0, 1.0, 0.0));
        let flags = StepFlags {
            sample_dt_s: vehicle_clock.then_some(interval),
            ..StepFlags::default()
        };
        c.step(interval.min(period), &s, &r, flags);
        if k >= 90 {
            worst = worst.max(c.drift().norm());
        }
    }
    worst
}

#[test]
fn the_observer_spans_a_gap_on_the_vehicles_clock() {
    let spanned = drift_after_a_gap(true);
    // Integrated over the step's 33 ms while the pose moved over 200 ms,
    // the 0.29 m between is read as drift.
    let stepped = drift_after_a_gap(false);
    assert!(spanned < 0.01, "{spanned}");
    assert!(stepped > 0.3, "{stepped}");
}

/// The acceleration feed-forward of the kinematic law's analytic rate at
/// rest on the reference, under 1 cm of white noise on the position (seeded):
/// its rms over 20 s, with the drift observer at 5 rad/s.
fn feedforward_noise_under_position_noise() -> f64 {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
    cfg.drift_observer = [5.0, 5.0, 5.0, 0.0];
    cfg.accel_feedforward = true;
    cfg.derivative = Derivative::Analytic;
    cfg.velocity_scale = Some([3.0; 4]);
    let mut c = Controller::new(cfg);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let noise = Normal::new(0.0, 0.01).unwrap();
    let r = Reference::hold(Vec4::new(0.0, 0.0, 1.0, 0.0));
    let dt = 1.0 / 30.0;
    let (mut sum, mut n) = (0.0, 0);
    for k in 0..600 {
        let s = state(
            [noise.sample(&mut rng), noise.sample(&mut rng), 1.0 + noise.sample(&mut rng), 0.0],
            [0.0; 4],
        );
        let out = c.step(dt, &s, &r, StepFlags::default());
        if k > 60 {
            let a = out.acc_ff.expect("feed-forward");
            sum += a[0] * a[0] + a[1] * a[1];
            n += 1;
        }
    }
    (sum / n as f64).sqrt()
}

#[test]
fn the_analytic_rate_does_not_pass_position_noise_through_the_observer() {
    // The observer's rate, w^2 times its innovation (25 s^-2 at w = 5),
    // would pass about w^2 x 1 cm = 0.25 m/s^2 per axis of this noise into
    // the feed-forward; low-passed over 1 s, a seventh of that is left.
    let rms = feedforward_noise_under_position_noise();
    assert!(rms < 0.08, "{rms}");
}

/// A kinematic law with the integral on x and y, at rest 2 m off the
/// reference on x and 0.2 m on y, the vehicle not moving: the integral
/// after `steps` steps.
fn integral_while_x_clips(steps: usize) -> Controller {
    let mut cfg = ControllerConfig::paper(ControllerCase::Kinematic);
    cfg.ki = [1.0, 1.0, 0.0, 0.0];
    cfg.i_limit = [1.0; 4];
    cfg.velocity_scale = Some([1.0; 4]);
    let mut c = Controller::new(cfg);
    let s = state([0.0, 0.0, 1.0, 0.0], [0.0; 4]);
    let r = Reference::hold(Vec4::new(2.0, 0.2, 1.0, 0.0));
    for _ in 0..steps {
        c.step(0.1, &s, &r, StepFlags::default());
    }
    c
}

#[test]
fn a_clip_on_one_axis_unwinds_that_axis_and_leaves_the_others_integrating() {
    // x asks 1.2 tanh(2.4) + ki int > 1 (full scale 1 m/s): clipped from
    // the first step; y (0.2 m off) is not.
    let c = integral_while_x_clips(20);
    // y integrated 0.2 m for the 2 s.
    assert!((c.err_int[1] - 0.2 * 2.0).abs() < 1e-9, "{:?}", c.err_int);
    // x: the clip takes the integral's own growth back; it stays near the
    // level where the command meets the full scale (the law's 1.18 alone
    // clips, so near zero), not at its bound of 1.
    assert!(c.err_int[0].abs() < 0.1, "{:?}", c.err_int);
}

#[test]
fn the_runtimes_clamp_after_the_controller_unwinds_the_integral() {
    let mut cfg = ControllerConfig::paper(ControllerCase::Kinematic);
    cfg.ki = [1.0, 0.0, 0.0, 0.0];
    cfg.i_limit = [1.0; 4];
    cfg.velocity_scale = Some([3.0; 4]);
    let mut c = Controller::new(cfg);
    let s = state([0.0, 0.0, 1.0, 0.0], [0.0; 4]);
    let r = Reference::hold(Vec4::new(0.3, 0.0, 1.0, 0.0));
    for _ in 0..10 {
        c.step(0.1, &s, &r, StepFlags::default());
    }
    let free = c.err_int[0];
    assert!((free - 0.3 * 1.0).abs() < 1e-9, "{free}");
    // A geofence then holds x at zero velocity: the command asked
    // (0.35 m/s + the integral) never reaches the vehicle.
    for _ in 0..30 {
        let out = c.step(0.1, &s, &r, StepFlags::default());
        let asked = out.u * 3.0;
        c.limited_after(&asked, &Vec4::zeros());
    }
    assert!(c.err_int[0] < 0.5 * free, "{} (free {free})", c.err_int[0]);
}

#[test]
fn a_repeated_step_does_not_integrate_the_time_twice() {
    let run = |timer_step: bool| {
        let mut cfg = ControllerConfig::paper(ControllerCase::Kinematic);
        cfg.ki = [1.0; 4];
        cfg.i_limit = [10.0; 4];
        let mut c = Controller::new(cfg);
        let s = state([0.0, 0.0, 1.0, 0.0], [0.0; 4]);
        let r = Reference::hold(Vec4::new(0.1, 0.0, 1.0, 0.0));
        let fresh = |dt: f64| StepFlags {
            sample_dt_s: Some(dt),
            ..StepFlags::default()
        };
        c.step(0.05, &s, &r, fresh(0.05));
        if timer_step {
            // A sample is late: the timer steps on the old state...
            let repeated = StepFlags {
                repeated: true,
                ..StepFlags::default()
            };
            c.step(0.033, &s, &r, repeated);
        }
        // ...and the next sample's interval spans the whole 0.1 s.
        c.step(0.067, &s, &r, fresh(0.1));
        c.err_int[0]
    };
    assert!((run(true) - run(false)).abs() < 1e-12, "{} {}", run(true), run(false));
    assert!((run(true) - 0.1 * 0.15).abs() < 1e-12, "{}", run(true));
}

#[test]
fn a_reset_shifted_out_of_the_observer_and_reference_does_not_kick() {
    let mut cfg = ControllerConfig::paper(ControllerCase::Kinematic);
    cfg.drift_observer = [5.0, 5.0, 5.0, 0.0];
    cfg.drift_limit = [2.0; 4];
    cfg.velocity_scale = Some([3.0; 4]);
    let run = |shift: bool| {
        let mut c = Controller::new(cfg);
        let dt = 1.0 / 30.0;
        let mut offset = Vec4::zeros();
        let mut worst: f64 = 0.0;
        for k in 0..120 {
            let t = k as f64 * dt;
            if k == 60 {
                let delta = Vec4::new(3.0, -1.0, 0.0, 0.0);
                offset += delta;
                if shift {
                    c.shift_estimate(&delta);
                }
            }
            let s = state([t + offset[0], offset[1], 1.0, 0.0], [1.0, 0.0, 0.0, 0.0]);
            let r_offset = if shift { offset } else { Vec4::zeros() };
            let r = Reference {
                pose: Vec4::new(t, 0.0, 1.0, 0.0) + r_offset,
                vel: Vec4::new(1.0, 0.0, 0.0, 0.0),
                acc: Vec4::zeros(),
            };
            let out = c.step(dt, &s, &r, StepFlags::default());
            if k >= 60 {
                worst = worst.max((out.u * 3.0 - Vec4::new(1.0, 0.0, 0.0, 0.0)).norm());
            }
        }
        worst
    };
    let shifted = run(true);
    let flown = run(false);
    assert!(shifted < 0.01, "{shifted}");
    assert!(flown > 1.0, "{flown}");
}

/// A velocity follower like ArduCopter's GUIDED as the shipped config models
/// it (xi about [0.2, 0.2, 0.12, 0.08, 0.3, 0.33, 0.64, 0.55]).
const GUIDED_LIKE: ModelGains = ModelGains {
    ku: [5.0, 5.0, 8.33, 12.5],
    kv: [1.5, 1.65, 5.33, 6.875],
};

/// The adaptive case on the GUIDED-like plant's true model with the
/// composite estimator and config/ardupilot-sitl.toml's kinematic gains:
/// what the gate and relearning scenarios below change one option of.
fn composite_on_guided() -> ControllerConfig {
    let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
    cfg.xi_init = GUIDED_LIKE.to_xi().into();
    cfg.derivative = Derivative::Analytic;
    cfg.kappa1 = [1.5; 4];
    cfg.kappa2 = [1.0; 4];
    cfg.adaptation.estimator = EstimatorKind::Composite;
    cfg
}

/// The composite estimator of config/ardupilot-sitl.toml flying the eight
/// on its true model, with `input(t, u)` what reaches the plant instead of
/// `u`; returns the mean of |xi_hat - xi_true| / xi_true over xi1 and xi5
/// from `from_s` to the end (60 s), and the final xi_hat.
fn composite_excursion(unexplained_factor: f64, input: impl Fn(f64, Vec4) -> Vec4, from_s: f64) -> (f64, Xi) {
    let xi_true = GUIDED_LIKE.to_xi();
    let mut cfg = composite_on_guided();
    cfg.gamma = [13.0, 12.4, 2.0, 2.0, 2.0, 2.3, 0.8, 0.5];
    let a = &mut cfg.adaptation;
    a.dead_zone = [0.05; 4];
    a.freeze_on_saturation = true;
    a.clip_holdoff_s = 1.0;
    a.rls = RlsConfig {
        p0: 1.0,
        filter_tau_s: 1.5,
        command_delay_s: 0.0,
        ..RlsConfig::default()
    };
    a.unexplained_factor = unexplained_factor;
    let (mut sum, mut n) = (0.0, 0);
    let ctl = fly_guided_eight(cfg, input, 60.0, |t, ctl| {
        if t >= from_s {
            sum += [0, 4]
                .iter()
                .map(|&j| (ctl.xi_hat()[j] - xi_true[j]).abs() / xi_true[j])
                .sum::<f64>()
                / 2.0;
            n += 1;
        }
    });
    (sum / n.max(1) as f64, *ctl.xi_hat())
}

/// Fly the paper's eight (omega 1, 30 Hz) for `seconds` on the ideal
/// GUIDED-like plant, `input(t, u)` reaching the plant instead of `u`;
/// `each(t, controller)` after every step. Returns the controller.
fn fly_guided_eight(
    cfg: ControllerConfig,
    input: impl Fn(f64, Vec4) -> Vec4,
    seconds: f64,
    mut each: impl FnMut(f64, &Controller),
) -> Controller {
    let mut ctl = Controller::new(cfg);
    let traj = Trajectory::paper_figure8(1.0);
    let mut plant = Plant::new(PlantConfig::ideal(GUIDED_LIKE, [0.0; 4]));
    let dt = 1.0 / 30.0;
    for k in 0..(seconds / dt) as usize {
        let t = k as f64 * dt;
        let out = ctl.step(dt, &plant.true_state(), &traj.sample(t), StepFlags::default());
        plant.step(&input(t, out.u), dt);
        each(t, &ctl);
    }
    ctl
}

/// An input disturbance on x of `amp` (normalised command) from 30 s,
/// fading out over 3 s: an autopilot's own loops retrimming.
fn retrim(amp: f64) -> impl Fn(f64, Vec4) -> Vec4 {
    move |t: f64, u: Vec4| {
        let mut u = u;
        if (30.0..33.0).contains(&t) {
            u[0] += amp * (1.0 - (t - 30.0) / 3.0);
        }
        u
    }
}

/// Steps of the eight (from 10 s on) on which the gate held the x axis's
/// gradient term, before the disturbance at 30 s and during its 3 s.
fn gate_holds(input: impl Fn(f64, Vec4) -> Vec4) -> (usize, usize) {
    let mut cfg = composite_on_guided();
    cfg.adaptation.rls.filter_tau_s = 1.5;
    cfg.adaptation.unexplained_factor = 3.0;
    let (mut before, mut during) = (0, 0);
    fly_guided_eight(cfg, input, 33.0, |t, ctl| {
        let held = usize::from(ctl.rls.axes[0].unexplained);
        match t {
            t if (10.0..30.0).contains(&t) => before += held,
            t if t >= 30.0 => during += held,
            _ => {}
        }
    });
    (before, during)
}

#[test]
fn the_gradient_term_holds_while_the_model_does_not_explain_the_data() {
    // GIVEN the composite estimator on its true model with the
    // unexplained-error gate, WHEN nothing disturbs it, THEN the gate never
    // holds; WHEN an input disturbance hits (an autopilot retrimming), THEN
    // it holds, and xi_hat strays no further than without it.
    let (before, during) = gate_holds(retrim(0.2));
    assert_eq!(before, 0, "held on {before} undisturbed steps");
    assert!(during > 0, "never held during the disturbance");
    let (with, _) = composite_excursion(3.0, retrim(0.2), 30.0);
    let (without, _) = composite_excursion(0.0, retrim(0.2), 30.0);
    assert!(with <= without, "xi1/xi5 {with:.3} off with the gate, {without:.3} without");
}

#[test]
fn a_lasting_change_is_still_learned_with_the_gate() {
    // GIVEN the gate, WHEN the vehicle's actuators lose 20 % for good, THEN
    // xi_hat still goes to the new model: least squares learns on, and the
    // gradient term resumes once the model explains the data again.
    let weak = |t: f64, u: Vec4| if t >= 20.0 { u * 0.8 } else { u };
    let xi_new = GUIDED_LIKE.to_xi() / 0.8;
    let (_, xi) = composite_excursion(3.0, weak, 20.0);
    for j in [0, 4] {
        let off = (xi[j] - xi_new[j]).abs() / xi_new[j];
        assert!(off < 0.05, "xi{} {:.3} against the new model's {:.3}", j + 1, xi[j], xi_new[j]);
    }
}

#[test]
fn the_gate_ignores_prediction_errors_until_it_has_their_level() {
    // A hold before one memory of data would measure the error against
    // nothing; a hold longer than one memory takes the new level.
    let mut ax = AxisRls {
        unexplained_since_s: f64::INFINITY,
        ..AxisRls::default()
    };
    let dt = 0.1;
    for k in 0..50 {
        ax.track_prediction_error(if k % 10 == 9 { 1.0 } else { 0.01 }, dt, 3.0, 2.0, 10.0);
        assert!(!ax.unexplained, "held before its level was known");
    }
    for _ in 0..100 {
        ax.track_prediction_error(0.01, dt, 3.0, 2.0, 10.0);
    }
    ax.track_prediction_error(1.0, dt, 3.0, 2.0, 10.0);
    assert!(ax.unexplained, "a 100-fold error passed");
    let mut held_for = 0.0;
    while ax.unexplained && held_for < 60.0 {
        ax.track_prediction_error(1.0, dt, 3.0, 2.0, 10.0);
        held_for += dt;
    }
    assert!(held_for < 30.0, "still held after {held_for:.1} s of the new level");
    let before = ax.pe_ms;
    ax.track_prediction_error(f64::NAN, dt, 3.0, 2.0, 10.0);
    assert_eq!(ax.pe_ms, before, "a NaN error is ignored");
}

#[test]
fn after_an_estimate_jump_the_unexplained_gate_stands_aside_for_one_memory() {
    let mut cfg = ControllerConfig::paper(ControllerCase::Adaptive);
    cfg.adaptation.estimator = EstimatorKind::Composite;
    cfg.adaptation.unexplained_factor = 3.0;
    let memory = -1.0 / cfg.adaptation.rls.forgetting_per_s.ln();
    let mut ctl = Controller::new(cfg);
    assert!(!ctl.estimate_recently_shifted(), "no jump yet");
    ctl.shift_estimate(&Vec4::new(0.0, f64::NAN, 0.0, 0.0));
    assert!(!ctl.estimate_recently_shifted(), "a non-finite shift is refused");
    ctl.t = 5.0;
    ctl.shift_estimate(&Vec4::new(0.0, 3.0, 0.0, 0.0));
    assert!(ctl.estimate_recently_shifted());
    ctl.t = 5.0 + memory - 0.1;
    assert!(ctl.estimate_recently_shifted(), "still within the memory ({memory:.1} s)");
    ctl.t = 5.0 + memory + 0.1;
    assert!(!ctl.estimate_recently_shifted(), "the gate is back one memory after");
}

#[test]
fn a_held_command_moves_the_velocity_along_the_first_order_lag() {
    // tau = xi_a / xi_b = 0.5 s towards u / xi_b = 2 m/s.
    let v = held_response(0.0, 0.4, 0.1, 0.2, 0.5);
    assert!((v - 2.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-12, "{v}");
    // No damping: an integrator of u / xi_a.
    assert!((held_response(1.0, 0.3, 0.1, 0.0, 0.2) - 1.6).abs() < 1e-12);
    // A degenerate model holds the velocity rather than inventing one.
    for xi_a in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert_eq!(held_response(0.7, 1.0, xi_a, 0.2, 0.1), 0.7);
    }
    assert_eq!(held_response(0.7, 1.0, 0.1, f64::NAN, 0.1), 0.7);
}

/// A delayed first-order world-frame plant flown by `case` with the
/// PX4 config's command scale and `xi_hat` the plant's own: the largest
/// distance between the predictor's pose `delay_steps * dt` ahead and the
/// pose the plant then has, the largest distance the plant moves over that
/// span, and the rms tracking error after the first 10 s.
fn fly_over_a_delay(case: ControllerCase, predictor: Predictor, delay_steps: usize, predict: bool) -> (f64, f64, f64) {
    let dt = 1.0 / 30.0;
    let xi = [0.06, 0.06, 0.2, 0.171429, 0.2, 0.2, 0.666667, 0.571429];
    let mut cfg = ControllerConfig::paper(case);
    cfg.frame = ModelFrame::World;
    cfg.derivative = Derivative::Analytic;
    cfg.velocity_scale = Some([5.0, 5.0, 1.5, 1.75]);
    cfg.xi_init = xi;
    cfg.predict_s = [if predict { delay_steps as f64 * dt } else { 0.0 }; 4];
    cfg.predictor = predictor;
    let mut c = Controller::new(cfg);
    let traj = Trajectory::paper_figure8(1.0);
    let mut pose = traj.start_pose();
    let mut vel = Vec4::zeros();
    let mut in_flight: VecDeque<Vec4> = std::iter::repeat_n(Vec4::zeros(), delay_steps).collect();
    let mut predictions: Vec<(usize, Vec4)> = Vec::new();
    let mut poses = Vec::new();
    let (mut sq, mut n) = (0.0, 0);
    for k in 0..1200 {
        let measured = VehicleState {
            pose,
            vel_body: world_to_body(pose[3], &vel),
        };
        poses.push(pose);
        let t = k as f64 * dt;
        let flags = StepFlags::default();
        let ahead = c.reference_ahead(&flags, |h| traj.sample(t + h));
        let out = c.step_ahead(dt, &measured, &traj.sample(t), ahead.as_ref(), flags);
        if k >= 300 {
            sq += out.error_norm * out.error_norm;
            n += 1;
        }
        predictions.push((k + delay_steps, c.predicted(&measured, delay_steps as f64 * dt).pose));
        in_flight.push_back(out.u);
        let u = in_flight.pop_front().unwrap();
        let next = Vec4::from_fn(|i, _| held_response(vel[i], u[i], xi[i], xi[i + 4], dt));
        pose += (vel + next) * (0.5 * dt);
        vel = next;
    }
    let mut worst = 0.0f64;
    let mut moved = 0.0f64;
    for (k, predicted) in predictions.iter().skip(30) {
        if let Some(actual) = poses.get(*k) {
            worst = worst.max((predicted - actual).fixed_rows::<3>(0).norm());
            moved = moved.max((actual - poses[k - delay_steps]).fixed_rows::<3>(0).norm());
        }
    }
    (worst, moved, (sq / n as f64).sqrt())
}

#[test]
fn the_model_predictor_sees_the_commands_in_flight_over_a_delay() {
    // 0.2 s of delay (PX4 SIH measured 0.19-0.22 s from a velocity setpoint
    // to its local position): over that the vehicle moves tens of cm.
    let (error, moved, _) = fly_over_a_delay(ControllerCase::Feedforward, Predictor::Model, 6, true);
    assert!(moved > 0.2, "the plant moved {moved} m over the delay");
    assert!(
        error < 1e-3,
        "predicted {error} m off the pose the delayed plant reached (moved {moved} m)"
    );
    // Constant acceleration from the filtered velocity cannot know them.
    let (by_acceleration, _, _) = fly_over_a_delay(ControllerCase::Feedforward, Predictor::Acceleration, 6, true);
    assert!(
        by_acceleration > 10.0 * error.max(1e-4),
        "acceleration {by_acceleration} m, model {error} m"
    );
}

#[test]
fn predicting_over_the_delay_takes_it_out_of_the_compensated_loop() {
    // The compensator with the plant's own model: without the delay it
    // tracks the eight exactly but for the start; with 0.3 s of delay its
    // error grows, and predicting over the delay (against the reference as
    // far ahead) brings it back to the undelayed figure.
    let (_, _, undelayed) = fly_over_a_delay(ControllerCase::Fixed, Predictor::Model, 0, false);
    let (_, _, delayed) = fly_over_a_delay(ControllerCase::Fixed, Predictor::Model, 9, false);
    let (_, _, predicted) = fly_over_a_delay(ControllerCase::Fixed, Predictor::Model, 9, true);
    assert!(delayed > 10.0 * undelayed, "delay costs: {delayed} against {undelayed}");
    assert!(
        (predicted - undelayed).abs() < 0.05 * undelayed,
        "predicted {predicted} against {undelayed} undelayed"
    );
}

#[test]
fn an_axis_without_a_horizon_keeps_its_measured_state_and_reference() {
    let mut cfg = ControllerConfig::paper(ControllerCase::Fixed);
    cfg.frame = ModelFrame::World;
    cfg.predict_s = [0.2, 0.2, 0.0, 0.0];
    cfg.predictor = Predictor::Model;
    let mut c = Controller::new(cfg);
    let moving = state([0.0, 0.0, 1.0, 0.3], [1.0, -0.5, 0.4, 0.2]);
    let r = Reference {
        pose: Vec4::new(0.0, 0.0, 1.0, 0.3),
        vel: Vec4::new(1.0, 0.5, -0.2, 0.1),
        acc: Vec4::zeros(),
    };
    for _ in 0..10 {
        c.step(0.05, &moving, &r, StepFlags::default());
    }
    let h = c.prediction_horizons(&StepFlags::default());
    assert_eq!(h, Vec4::new(0.2, 0.2, 0.0, 0.0));
    let ahead = c.predicted_per_axis(&moving, &h);
    assert!((ahead.pose[0] - moving.pose[0]).abs() > 0.05, "x moves: {ahead:?}");
    assert_eq!(ahead.pose[2], moving.pose[2]);
    assert_eq!(ahead.pose[3], moving.pose[3]);
    let v_now = c.model_velocity(&moving);
    let v_ahead = c.model_velocity(&ahead);
    assert!((v_ahead[2] - v_now[2]).abs() < 1e-12 && (v_ahead[3] - v_now[3]).abs() < 1e-12);
    let reference = c.reference_ahead(&StepFlags::default(), |h| r.ahead(h)).unwrap();
    assert!((reference.pose[0] - 0.2).abs() < 1e-12 && (reference.pose[1] - 0.1).abs() < 1e-12);
    assert_eq!((reference.pose[2], reference.pose[3]), (1.0, 0.3));
    // The state's age lengthens only the axes that predict.
    let aged = StepFlags {
        state_age_s: 0.05,
        ..StepFlags::default()
    };
    assert_eq!(c.prediction_horizons(&aged), Vec4::new(0.25, 0.25, 0.0, 0.0));
}

/// Seconds after x's command authority falls to 80 % at 30 s until the x
/// axis's xi (1 and 5) stay within 5 % of the new vehicle's, or `None`
/// within the 40 s after: the composite estimator with the gate, and the
/// covariance restarted when it first holds (`relearn`) or not.
fn relearning_time(relearn: bool) -> Option<f64> {
    let mut cfg = composite_on_guided();
    cfg.adaptation.rls.filter_tau_s = 1.5;
    cfg.adaptation.rls.forgetting_per_s = 0.9;
    cfg.adaptation.rls.p0 = 1.0;
    cfg.adaptation.unexplained_factor = 3.0;
    cfg.adaptation.relearn_on_unexplained = relearn;
    let after = GUIDED_LIKE.to_xi() / 0.8;
    let mut settled_at: Option<f64> = None;
    let weak = |t: f64, u: Vec4| {
        let mut u = u;
        if t >= 30.0 {
            u[0] *= 0.8;
        }
        u
    };
    fly_guided_eight(cfg, weak, 70.0, |t, ctl| {
        if t < 30.0 {
            return;
        }
        let xi = ctl.xi_hat();
        let near = [0, 4].iter().all(|&j| (xi[j] - after[j]).abs() <= 0.05 * after[j]);
        match (near, settled_at) {
            (true, None) => settled_at = Some(t - 30.0),
            (false, Some(_)) => settled_at = None,
            _ => {}
        }
    });
    settled_at
}

#[test]
fn restarting_the_covariance_when_the_gate_holds_learns_a_new_vehicle_sooner() {
    let without = relearning_time(false);
    let with = relearning_time(true);
    // Measured: 7.8 s without, 3.5 s with.
    let with = with.expect("relearned within 40 s");
    assert!(without.is_none_or(|w| with < 0.5 * w), "with {with} s against without {without:?}");
}
