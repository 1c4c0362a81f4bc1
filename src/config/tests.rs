//! The profile loader against the full template, out-of-range values and
//! every shipped profile.

use super::*;
use crate::core::control::{ControllerCase, Predictor};
use proptest::prelude::*;
use std::path::Path;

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
    for bad in ["-1.0", "nan", "1e9"] {
        let e = refuse(&format!("{base}[controller.adaptation.rls]\ngradient_relax_s = {bad}\n"));
        assert!(e.contains("rls.gradient_relax_s") && e.contains("[0, 600] s"), "{bad}: {e}");
    }
}

#[test]
fn the_prediction_horizon_is_one_for_every_axis_or_one_per_axis() {
    let base = "name = \"t\"\n[plant]\nku = [1.0, 1.0, 1.0, 1.0]\nkv = [1.0, 1.0, 1.0, 1.0]\n";
    let horizons = |text: &str| {
        let p = Profile::parse(&format!("{base}[controller]\n{text}\n"), Path::new("t.toml")).unwrap();
        let c = p.controller_config(ControllerCase::Adaptive);
        (c.predict_s, c.predictor)
    };
    assert_eq!(horizons(""), ([0.0; 4], Predictor::Acceleration));
    assert_eq!(horizons("predict_s = 0.2"), ([0.2; 4], Predictor::Acceleration));
    assert_eq!(
        horizons("predict_s = [0.2, 0.2, 0.0, 0.0]\npredictor = \"model\""),
        ([0.2, 0.2, 0.0, 0.0], Predictor::Model)
    );
    for bad in ["predict_s = 1.5", "predict_s = [0.2, -0.1, 0.0, 0.0]", "predict_s = nan"] {
        let e = refuse(&format!("{base}[controller]\n{bad}\n"));
        assert!(e.contains("controller.predict_s") && e.contains("[0, 1] s"), "{bad}: {e}");
    }
    let e = refuse(&format!("{base}[controller.adaptation]\nrelearn_on_unexplained = true\n"));
    assert!(e.contains("relearn_on_unexplained") && e.contains("unexplained_factor > 0"), "{e}");
    let e = refuse(&format!("{base}[controller]\npredictor = \"smith\"\n"));
    assert!(e.contains("predictor") || e.contains("smith"), "{e}");
}

#[test]
fn a_limits_message_names_the_constants_value() {
    let e = refuse(&format!("{KU_KV_PROFILE}[sim]\nduration_s = 1e9\n"));
    assert!(
        e.contains("sim.duration_s") && e.contains(&format!("(0, {}]", limits::MAX_DURATION_S)),
        "{e}"
    );
    let e = refuse(&format!("{KU_KV_PROFILE}[controller.adaptation.rls]\ntrace_max = 1e9\n"));
    assert!(e.contains("rls.p0") && e.contains(&format!("[p0, {:e}]", limits::MAX_GAIN)), "{e}");
}
