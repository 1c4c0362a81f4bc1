//! The PX4 SIH profile's estimate error (`[plant.estimate_error]` of
//! sitl/px4-sih.toml) against the firmware: the shipped PX4 config's
//! controller (config/px4-sitl.toml: drift observer, integral, xi_hat
//! bounds) flown offline on the profile's vehicle, the outdoor eight of
//! config/missions/figure8-outdoor.toml, on the simulated clock, and its
//! figures against flights held out of the calibration: the rms of e over
//! the whole mission and its last 30 s (on the estimate, as the bridge
//! measures it), the estimate's horizontal rms distance from the truth, and
//! the error against the truth (`e_true`).
//!
//! The model is stochastic, as the firmware's estimator is: each figure is
//! the mean over [`SEEDS`] seeds of the error process, against the mean
//! over the held-out flights.
//!
//! Held-out flights (PX4 main 2026-03-02, `px4_sitl_default` SIH, airframe
//! 10040, SIH_KDV 1; the bridge built from 54f64398 with the shipped
//! config; one real-time sample each on this 2-core machine with
//! other firmware running, two PX4 processes per pair), flown 2026-12-24
//! 05:41-05:46 UTC with `QUADAPT_REQUIRE_FIRMWARE=1 cargo test --release
//! --test real_firmware px4 -- --nocapture`, run directories
//! `target/autopilots/runs/px4-{adaptive,feedforward}-N` for the N below,
//! figures by `quadapt identify estimate-error` (docs/estimate-model.md).
//! The calibration flights (their figures below are printed beside the
//! model's, not asserted) are other pairs: none is held out.

use quadapt::config::Profile;
use quadapt::core::control::ControllerCase;
use quadapt::sim::{run, RunSpec};
use std::path::Path;

/// Seeds of the error process the model's figures are averaged over.
const SEEDS: u64 = 8;

/// One flight's figures (m): e whole, e last 30 s, estimate drift rms
/// horizontal, e against the truth.
#[derive(Debug, Clone, Copy)]
struct Figures {
    e: f64,
    e_last30: f64,
    drift: f64,
    e_true: f64,
}

const fn fig(e: f64, e_last30: f64, drift: f64, e_true: f64) -> Figures {
    Figures {
        e,
        e_last30,
        drift,
        e_true,
    }
}

/// Held-out adaptive flights: pairs 24584 (05:43 UTC), 25747 (05:44), 26564 (05:45).
// Measured figures (0.318 m), not an approximation of 1/pi.
#[allow(clippy::approx_constant)]
const HELD_OUT_ADAPTIVE: &[(&str, Figures)] = &[
    ("24584", fig(0.132, 0.095, 0.269, 0.734)),
    ("25747", fig(0.105, 0.088, 0.214, 0.446)),
    ("26564", fig(0.131, 0.109, 0.318, 0.553)),
];
/// Held-out feedforward flights (beside the adaptive ones).
const HELD_OUT_FEEDFORWARD: &[(&str, Figures)] = &[
    ("24584", fig(0.324, 0.333, 0.235, 0.512)),
    ("25747", fig(0.302, 0.309, 0.216, 0.569)),
    ("26564", fig(0.353, 0.354, 0.316, 0.584)),
];

/// The calibration flights' figures, printed beside the model's (the
/// parameters were measured on these flights' estimate errors, not on these
/// figures): pairs 21469 (2026-12-24 03:24 UTC), 26102 (04:30), 28199
/// (05:47) and 29924 (05:49).
const CALIBRATION_ADAPTIVE: &[(&str, Figures)] = &[
    ("21469", fig(0.110, 0.083, 0.250, 0.549)),
    ("26102", fig(0.131, 0.129, 0.286, 0.453)),
    ("28199", fig(0.125, 0.111, 0.253, 0.520)),
    ("29924", fig(0.135, 0.119, 0.236, 0.459)),
];
// Measured figures (0.318 m), not an approximation of 1/pi.
#[allow(clippy::approx_constant)]
const CALIBRATION_FEEDFORWARD: &[(&str, Figures)] = &[
    ("21469", fig(0.318, 0.333, 0.273, 0.484)),
    ("26102", fig(0.342, 0.339, 0.288, 0.567)),
    ("28199", fig(0.311, 0.313, 0.241, 0.539)),
    ("29924", fig(0.323, 0.338, 0.258, 0.562)),
];

fn mean(xs: impl Iterator<Item = Figures>) -> Figures {
    let v: Vec<Figures> = xs.collect();
    let n = v.len().max(1) as f64;
    let m = |f: fn(&Figures) -> f64| v.iter().map(f).sum::<f64>() / n;
    fig(m(|f| f.e), m(|f| f.e_last30), m(|f| f.drift), m(|f| f.e_true))
}

/// sitl/px4-sih.toml's vehicle under config/px4-sitl.toml's controller,
/// on the outdoor mission's reference.
fn shipped_px4_profile() -> Profile {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let vehicle = std::fs::read_to_string(root.join("sitl/px4-sih.toml")).expect("read the profile");
    let config = std::fs::read_to_string(root.join("config/px4-sitl.toml")).expect("read the config");
    let plant = &vehicle[..vehicle.find("\n[controller]").expect("the profile has [controller]")];
    let from = config.find("\n[controller]").expect("the config has [controller]");
    let to = config[from..].find("\n# Ground stations").map_or(config.len(), |i| from + i);
    let reference = "\n[reference]\nkind = \"ramp_in\"\nramp_s = 5.0\n\
                     trajectory = { kind = \"figure8\", omega = 1.0, center = [0.1, -0.2, 2.5] }\n";
    let text = format!("{plant}\n{}{reference}", &config[from..to]);
    Profile::parse(&text, Path::new("px4-sih+px4-sitl.toml")).expect("the spliced profile parses")
}

fn model(case: ControllerCase) -> Figures {
    let mut profile = shipped_px4_profile();
    let spec = RunSpec {
        case,
        omega: 1.0,
        duration_s: 60.0,
    };
    mean((0..SEEDS).map(|seed| {
        if let Some(e) = profile.plant.estimate_error.as_mut() {
            e.seed = seed;
        }
        let s = run(&profile, spec, false).summary;
        let truth = s.truth.expect("the estimate error puts the truth in the summary");
        fig(s.rms, truth.estimate_rms_last30, truth.estimate_drift.rms_horizontal, truth.rms)
    }))
}

/// The model against `flights`: `(drift within 25 %, e within 25 %, the line)`.
fn check(case: ControllerCase, flights: &[(&str, Figures)], set: &str) -> (bool, bool, String) {
    let m = model(case);
    let fw = mean(flights.iter().map(|h| h.1));
    let within = |model: f64, real: f64| (model - real).abs() <= 0.25 * real;
    let drift_ok = within(m.drift, fw.drift);
    let e_ok = within(m.e, fw.e) && within(m.e_last30, fw.e_last30);
    let verdict = |ok: bool| if ok { "ok" } else { "OFF" };
    let line = format!(
        "{case} ({set}, model: mean of {SEEDS} seeds; firmware: mean of {} flights):\n  \
         e {:.3} / last 30 s {:.3} m against {:.3} / {:.3} {}; drift {:.3} m against {:.3} {}; \
         e_true {:.3} m against {:.3}\n",
        flights.len(),
        m.e,
        m.e_last30,
        fw.e,
        fw.e_last30,
        verdict(e_ok),
        m.drift,
        fw.drift,
        verdict(drift_ok),
        m.e_true,
        fw.e_true,
    );
    (drift_ok, e_ok, line)
}

/// Asserted: the estimate's drift from the truth within 25 % of the
/// held-out flights'. Reported, not asserted: e, which the model does not
/// predict within 25 %, and not because of the estimate error. The
/// profile's vehicle flies the shipped controller far worse than the
/// firmware with no estimate error at all (adaptive 0.326 m, feedforward
/// 0.421, against the firmware's 0.12 and 0.32 with its error; the model's
/// adaptive y and z axes oscillate), and the adaptive figure swings with
/// `[autopilot] delay_s`, which the scripted-law calibration fixed at 0.2 s
/// (0.1 s: 0.076 m; 0.15 s: 0.071; 0.25 s: 0.403). The numbers and what the
/// vehicle model lacks: docs/estimate-model.md.
#[test]
fn px4_sih_estimate_error_predicts_the_shipped_config_on_held_out_flights() {
    let mut report = String::new();
    let mut ok = true;
    for (case, calibration, held_out) in [
        (ControllerCase::Adaptive, CALIBRATION_ADAPTIVE, HELD_OUT_ADAPTIVE),
        (ControllerCase::Feedforward, CALIBRATION_FEEDFORWARD, HELD_OUT_FEEDFORWARD),
    ] {
        report.push_str(&check(case, calibration, "calibration").2);
        let (drift_ok, _, line) = check(case, held_out, "held out");
        report.push_str(&line);
        ok &= drift_ok;
    }
    println!("{report}");
    assert!(ok, "{report}");
}

#[test]
fn without_the_estimate_error_the_estimate_is_the_truth() {
    let mut profile = shipped_px4_profile();
    assert!(
        profile.plant.estimate_error.is_some(),
        "sitl/px4-sih.toml has [plant.estimate_error]"
    );
    profile.plant.estimate_error = None;
    let spec = RunSpec {
        case: ControllerCase::Adaptive,
        omega: 1.0,
        duration_s: 20.0,
    };
    let out = run(&profile, spec, true);
    assert!(out.summary.truth.is_none());
    assert!(out.rows.iter().all(|r| r.truth.is_none()));
}
