//! Tracking on autopilot vehicles, offline (simulated clock, so the bounds
//! are about the controller, never about the machine): the adaptive case
//! against the baselines users already have, on the nominal vehicle and off
//! it, and the paper reproduction on the raw eq. 23.

use quadapt::config::{load_profile, Profile};
use quadapt::core::control::ControllerCase;
use quadapt::sim::{run, RunOutcome, RunSpec};
use std::path::Path;

fn profile(name: &str) -> Profile {
    load_profile(Path::new(name)).unwrap_or_else(|e| panic!("{e}"))
}

/// A shipped profile with `edit` applied to its text.
fn variant(name: &str, edit: impl Fn(String) -> String) -> Profile {
    let text = quadapt::config::embedded::by_path(Path::new(name)).expect("shipped profile");
    Profile::parse(&edit(text.to_string()), Path::new(name)).unwrap_or_else(|e| panic!("{e}"))
}

fn fly(p: &Profile, case: ControllerCase, duration_s: f64) -> RunOutcome {
    run(
        p,
        RunSpec {
            case,
            omega: 1.0,
            duration_s,
        },
        true,
    )
}

fn rms_from(o: &RunOutcome, from: f64) -> f64 {
    let e: Vec<f64> = o.rows.iter().filter(|r| r.t >= from).map(|r| r.e).collect();
    (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
}

#[test]
fn on_the_px4_vehicle_adaptive_beats_both_baselines_and_identifies_xi() {
    let p = profile("sitl/px4-x500.toml");
    let adaptive = fly(&p, ControllerCase::Adaptive, 60.0);
    let ff = fly(&p, ControllerCase::Feedforward, 60.0);
    let ap = fly(&p, ControllerCase::Autopilot, 60.0);
    let half = |o: &RunOutcome| rms_from(o, 30.0);
    let (a, f, q) = (half(&adaptive), half(&ff), half(&ap));
    // Measured 0.029 / 0.052 / 0.177 m over the second half.
    assert!(a <= 0.08, "adaptive second half {a}");
    assert!(a < 0.8 * f && a < 0.5 * q, "adaptive {a}, feedforward {f}, autopilot {q}");
    // Over the whole minute, from the ground 2.2 m away: measured 0.265
    // against 0.563 for the paper's law on this vehicle before.
    assert!(adaptive.summary.rms <= 0.6 * 0.563, "{}", adaptive.summary.rms);
    assert!(
        adaptive.summary.rms <= 1.02 * ff.summary.rms,
        "{} vs {}",
        adaptive.summary.rms,
        ff.summary.rms
    );
    // The estimates land on the vehicle's first-order equivalent where the
    // figure-eight excites it (x, yaw and the damping terms; z and y inertia
    // are excited less and absorb the attitude lag).
    let xi = adaptive.summary.xi_final;
    let truth = adaptive.summary.xi_true.unwrap();
    for j in [0, 3, 4, 5, 7] {
        assert!(
            (xi[j] - truth[j]).abs() <= 0.1 * truth[j],
            "xi{} = {} vs {}",
            j + 1,
            xi[j],
            truth[j]
        );
    }
}

/// ArduPilot's shaped velocity loop is not first order; with the clip
/// hold-off adaptation settles within about 10 s and tracks best.
#[test]
fn on_the_ardupilot_vehicle_adaptive_tracks_best_once_converged() {
    let p = profile("sitl/ardupilot-copter.toml");
    let (a, f, q) = (
        fly(&p, ControllerCase::Adaptive, 60.0).summary.rms,
        fly(&p, ControllerCase::Feedforward, 60.0).summary.rms,
        fly(&p, ControllerCase::Autopilot, 60.0).summary.rms,
    );
    assert!(a <= 1.02 * f && a <= q, "whole 60 s: adaptive {a}, feedforward {f}, autopilot {q}");
    // From the paper's all-ones start the commands clip for seconds: the
    // hold-off must not keep it there (it escapes after 2 s of clipping).
    let ones = variant("ardupilot-copter.toml", |s| {
        let i = s.find("\nxi_init = ").expect("xi_init in the profile") + 1;
        let j = i + s[i..].find('\n').unwrap();
        format!("{}xi_init = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]{}", &s[..i], &s[j..])
    });
    let from_ones = rms_from(&fly(&ones, ControllerCase::Adaptive, 60.0), 30.0);
    assert!(from_ones <= 0.08, "from xi = 1, second half {from_ones}");
    let adaptive = fly(&p, ControllerCase::Adaptive, 300.0);
    let ff = fly(&p, ControllerCase::Feedforward, 300.0);
    let ap = fly(&p, ControllerCase::Autopilot, 300.0);
    let second_half = |o: &RunOutcome| rms_from(o, 150.0);
    let (a, f, q) = (second_half(&adaptive), second_half(&ff), second_half(&ap));
    assert!(a <= 0.08, "adaptive second half {a}");
    assert!(a <= 0.7 * f.min(q), "adaptive {a}, feedforward {f}, autopilot {q}");
    let (a, f, q) = (adaptive.summary.rms, ff.summary.rms, ap.summary.rms);
    assert!(a <= f && a <= q, "whole 300 s: adaptive {a}, feedforward {f}, autopilot {q}");
    // The estimates settle (not a random walk): the last minute moves less
    // than 10 % of each value. They are not compared with the profile's
    // first-order equivalent, which the shaped loop is not.
    let at = |t: f64| adaptive.rows.iter().find(|r| r.t >= t).map(|r| r.xi).unwrap();
    let (early, late) = (at(240.0), at(299.0));
    for j in 0..8 {
        assert!(
            (late[j] - early[j]).abs() <= 0.1 * late[j].abs(),
            "xi{} moved from {} to {} in the last minute",
            j + 1,
            early[j],
            late[j]
        );
        assert!(late[j].is_finite() && late[j] > 0.0, "xi{} = {}", j + 1, late[j]);
    }
}

#[test]
fn off_nominal_the_adaptive_case_earns_its_keep() {
    // The baselines keep their nominal tuning: the vehicle changed, not the law.
    let slow = variant("px4-x500.toml", |s| {
        s.replace("vel_p_xy = 2.2222", "vel_p_xy = 1.1111")
            .replace("vel_p_z = 3.3333", "vel_p_z = 1.6667")
    });
    let payload = variant("px4-x500.toml", |s| {
        s.replace(
            "[plant.noise]",
            "[plant.payload_step]\nt_s = 30.0\nmass_ratio = 1.5\n\n[plant.noise]",
        )
    });
    let wind = variant("px4-x500.toml", |s| {
        s.replace(
            "[plant.noise]",
            "[plant.wind]\nmean_mps = [1.5, 0.5, 0.0]\ngust_std_mps = 0.7\ngust_tau_s = 2.0\n\n[plant.noise]",
        )
    });
    // Measured: 0.023 / 0.086 (slow), 0.119 / 0.188 (payload), 0.037 / 0.062 (wind).
    for (what, p, ratio) in [
        ("velocity loop twice as slow", slow, 0.7),
        ("50 % payload at 30 s", payload, 0.7),
        ("1.6 m/s wind with 0.7 m/s gusts", wind, 0.7),
    ] {
        let a = rms_from(&fly(&p, ControllerCase::Adaptive, 60.0), 30.0);
        let best = [ControllerCase::Feedforward, ControllerCase::Autopilot]
            .into_iter()
            .map(|c| rms_from(&fly(&p, c, 60.0), 30.0))
            .fold(f64::INFINITY, f64::min);
        assert!(a <= ratio * best, "{what}: adaptive {a} vs best baseline {best}");
    }
}

#[test]
fn a_payload_step_is_recovered_within_ten_seconds_with_bounded_estimates() {
    let p = variant("px4-x500.toml", |s| {
        s.replace(
            "[plant.noise]",
            "[plant.payload_step]\nt_s = 30.0\nmass_ratio = 1.5\n\n[plant.noise]",
        )
    });
    let o = fly(&p, ControllerCase::Adaptive, 60.0);
    let before = o
        .rows
        .iter()
        .filter(|r| (20.0..30.0).contains(&r.t))
        .map(|r| r.e)
        .fold(0.0, f64::max);
    let after = o.rows.iter().filter(|r| r.t >= 40.0).map(|r| r.e).fold(0.0, f64::max);
    assert!(
        after <= 2.0 * before.max(0.05),
        "peak error 10 s after the step {after}, before it {before}"
    );
    let a = p.controller.adaptation;
    for j in 0..8 {
        let at_bound = o
            .rows
            .iter()
            .filter(|r| r.xi[j] <= a.xi_min[j] + 1e-9 || r.xi[j] >= a.xi_max[j] - 1e-9)
            .count();
        assert!(
            (at_bound as f64) < 0.05 * o.rows.len() as f64,
            "xi{} at a bound for {at_bound} steps",
            j + 1
        );
    }
}

#[test]
fn the_kinematic_case_sends_velocities_in_the_vehicles_units() {
    // On a velocity-loop vehicle u = u_k / v_max: the vehicle is asked for
    // u_k m/s, not v_max times it. At rest on the reference, u_k = v_d.
    let p = profile("sitl/px4-x500.toml");
    let mut ctl = quadapt::core::control::Controller::new(p.controller_config(ControllerCase::Kinematic));
    let traj = p.reference.with_omega(1.0);
    let r = traj.sample(0.0);
    let state = quadapt::core::model::VehicleState::at_rest(r.pose);
    let out = ctl.step(1.0 / 30.0, &state, &r, Default::default());
    let scale = p.command.per_axis();
    for (i, s) in scale.iter().enumerate() {
        let asked = out.u[i] * s;
        assert!((asked - r.vel[i]).abs() < 1e-9, "axis {i}: {asked} vs {}", r.vel[i]);
    }
}

#[test]
fn paper_raw_reproduces_eq_23_without_projection() {
    let p = profile("sitl/paper-raw.toml");
    for (omega, iae) in [(0.25, 22.9), (0.5, 66.2), (0.75, 125.1), (1.0, 106.5)] {
        let s = run(
            &p,
            RunSpec {
                case: ControllerCase::Adaptive,
                omega,
                duration_s: 420.0,
            },
            false,
        )
        .summary;
        assert!((s.iae - iae).abs() <= 0.02 * iae, "omega {omega}: IAE {} vs {iae}", s.iae);
    }
}

#[test]
fn baselines_apply_where_the_vehicle_takes_them() {
    assert_eq!(profile("sitl/paper-sim.toml").cases(), ControllerCase::ALL.to_vec());
    assert_eq!(profile("sitl/px4-x500.toml").cases(), ControllerCase::WITH_BASELINES.to_vec());
}
