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
//! 10040, SIH_KDV 1; the shipped config of 8d5c4ea7, 5 m/s full scale; one
//! real-time sample each on this 2-core machine with other firmware
//! running, two PX4 processes per pair), flown 2026-12-24 06:30-06:34 UTC
//! with `QUADAPT_REQUIRE_FIRMWARE=1 cargo test --release --test
//! real_firmware px4 -- --nocapture`, run directories
//! `target/autopilots/runs/px4-{adaptive,feedforward}-N` for the N below,
//! figures by `quadapt identify estimate-error`. The calibration flights
//! are other pairs (docs/estimate-model.md): none is held out.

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

/// Held-out adaptive flights: pairs 1711 (06:31 UTC), 3675 (06:33), 4656 (06:34).
const HELD_OUT_ADAPTIVE: &[(&str, Figures)] = &[
    ("1711", fig(0.128, 0.082, 0.216, 0.478)),
    ("3675", fig(0.095, 0.079, 0.255, 0.340)),
    ("4656", fig(0.095, 0.076, 0.202, 0.288)),
];
/// Held-out feedforward flights (beside the adaptive ones).
// Measured figures (0.318 m), not an approximation of 1/pi.
#[allow(clippy::approx_constant)]
const HELD_OUT_FEEDFORWARD: &[(&str, Figures)] = &[
    ("1711", fig(0.311, 0.318, 0.264, 0.480)),
    ("3675", fig(0.314, 0.333, 0.238, 0.547)),
    ("4656", fig(0.311, 0.320, 0.287, 0.532)),
];

/// The estimate's drift (rms horizontal, m) on the first held-out set:
/// pairs 24584 (05:43 UTC), 25747 (05:44) and 26564 (05:45), adaptive then
/// feedforward, flown with the config before 8d5c4ea7 (3 m/s full scale).
/// The drift is PX4's estimator's, not the law's (the two laws flown side
/// by side drift alike, and the model's error does not depend on the
/// motion), so these count for it; their e, of another config, does not.
// Measured figures (0.318 m), not an approximation of 1/pi.
#[allow(clippy::approx_constant)]
const HELD_OUT_EARLIER_DRIFT: &[(&str, f64)] = &[
    ("24584 adaptive", 0.269),
    ("24584 feedforward", 0.235),
    ("25747 adaptive", 0.214),
    ("25747 feedforward", 0.216),
    ("26564 adaptive", 0.318),
    ("26564 feedforward", 0.316),
];

fn mean(xs: impl Iterator<Item = Figures>) -> Figures {
    let v: Vec<Figures> = xs.collect();
    let n = v.len().max(1) as f64;
    let m = |f: fn(&Figures) -> f64| v.iter().map(f).sum::<f64>() / n;
    fig(m(|f| f.e), m(|f| f.e_last30), m(|f| f.drift), m(|f| f.e_true))
}

/// sitl/px4-sih.toml's vehicle under config/px4-sitl.toml's controller and
/// full scale (`[command]`), on the outdoor mission's reference.
fn shipped_px4_profile() -> Profile {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let vehicle = std::fs::read_to_string(root.join("sitl/px4-sih.toml")).expect("read the profile");
    let config = std::fs::read_to_string(root.join("config/px4-sitl.toml")).expect("read the config");
    let plant = &vehicle[..vehicle.find("\n[controller]").expect("the profile has [controller]")];
    let table: toml::Table = config.parse().expect("the config is TOML");
    let scale = |key: &str| table["command"][key].as_float().expect("a full scale in [command]");
    let command = format!(
        "\n[command]\nv_max_mps = {}\nvz_max_mps = {}\nyaw_rate_max_radps = {}\n",
        scale("v_max_mps"),
        scale("vz_max_mps"),
        scale("yaw_rate_max_radps")
    );
    let from = config.find("\n[controller]").expect("the config has [controller]");
    let to = config[from..].find("\n# Ground stations").map_or(config.len(), |i| from + i);
    let reference = "\n[reference]\nkind = \"ramp_in\"\nramp_s = 5.0\n\
                     trajectory = { kind = \"figure8\", omega = 1.0, center = [0.1, -0.2, 2.5] }\n";
    let text = format!("{plant}\n{command}{}{reference}", &config[from..to]);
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

/// The model's mean figures against `flights`: `(model, the line)`.
fn compare(case: ControllerCase, flights: &[(&str, Figures)]) -> (Figures, String) {
    let m = model(case);
    let fw = mean(flights.iter().map(|h| h.1));
    let within = |model: f64, real: f64| (model - real).abs() <= 0.25 * real;
    let verdict = |ok: bool| if ok { "within 25 %" } else { "OFF" };
    let line = format!(
        "{case} (model: mean of {SEEDS} seeds; firmware: mean of {} held-out flights):\n  \
         e {:.3} / last 30 s {:.3} m against {:.3} / {:.3} {}; drift {:.3} m against {:.3} {}; \
         e_true {:.3} m against {:.3} {}\n",
        flights.len(),
        m.e,
        m.e_last30,
        fw.e,
        fw.e_last30,
        verdict(within(m.e, fw.e) && within(m.e_last30, fw.e_last30)),
        m.drift,
        fw.drift,
        verdict(within(m.drift, fw.drift)),
        m.e_true,
        fw.e_true,
        verdict(within(m.e_true, fw.e_true)),
    );
    (m, line)
}

/// Asserted: the estimate's drift from the truth within 25 % of the mean
/// over every held-out flight (both laws, both sets: it is the estimator's).
/// Reported, not asserted: the figures per law, and e, which the model
/// does not predict within 25 %, and not because of the estimate error.
/// The profile's vehicle flies the shipped controller far worse than the
/// firmware with no estimate error at all (adaptive 0.321 m, feedforward
/// 0.402, against the firmware's 0.11 and 0.31 with its error; the model's
/// adaptive y and z axes oscillate), and the adaptive figure swings with
/// `[autopilot] delay_s`, which the scripted-law calibration fixed at 0.2 s
/// (0.1 s: 0.069 m; 0.15 s: 0.068; 0.25 s: 0.406). The numbers and what the
/// vehicle model lacks: docs/estimate-model.md.
#[test]
fn px4_sih_estimate_error_predicts_the_shipped_config_on_held_out_flights() {
    let (adaptive, a) = compare(ControllerCase::Adaptive, HELD_OUT_ADAPTIVE);
    let (_, f) = compare(ControllerCase::Feedforward, HELD_OUT_FEEDFORWARD);
    let drifts: Vec<f64> = HELD_OUT_ADAPTIVE
        .iter()
        .chain(HELD_OUT_FEEDFORWARD)
        .map(|h| h.1.drift)
        .chain(HELD_OUT_EARLIER_DRIFT.iter().map(|h| h.1))
        .collect();
    let firmware = drifts.iter().sum::<f64>() / drifts.len() as f64;
    let report = format!(
        "{a}{f}drift over all {} held-out flights: model {:.3} m against {firmware:.3}\n",
        drifts.len(),
        adaptive.drift
    );
    println!("{report}");
    assert!((adaptive.drift - firmware).abs() <= 0.25 * firmware, "{report}");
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
