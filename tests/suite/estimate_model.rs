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
//! 10040, SIH_KDV 1; the shipped config of 2026-12-24, with its model
//! predictor; one real-time sample each on this 2-core machine, four PX4
//! processes at once), set C of docs/estimate-model.md: flown 2026-12-24
//! 11:45-11:48 UTC as one campaign of three adaptive and three feedforward
//! flights (`quadapt sweep` of a campaign with the one nominal PX4
//! vehicle, `repeats = 3`, `--parallel 4`), figures by `quadapt identify
//! estimate-error`. Neither the estimate error (calibrated on other
//! flights) nor the vehicle's response per axis (matched to a first-order-
//! plus-delay fit of an earlier flight, the drag to the scripted laws) was
//! fitted to them (docs/estimate-model.md says what was seen of them when).
//! Set D: the nominal vehicle's six flights of the PX4 repeats run of
//! 16:31-17:01 UTC, the config with `rls.gradient_relax_s`, flown after the
//! model was last changed. Set E: the same six of the repeats run of
//! 2026-12-25 01:35-02:05 UTC, the config with compensator gain kd 2.0.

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

/// Held-out adaptive flights of set C (runs 0-2 of the campaign).
const HELD_OUT_ADAPTIVE: &[(&str, Figures)] = &[
    ("C run 0", fig(0.146, 0.122, 0.256, 0.486)),
    ("C run 1", fig(0.115, 0.107, 0.258, 0.373)),
    ("C run 2", fig(0.118, 0.113, 0.265, 0.336)),
];
/// Held-out feedforward flights of set C (runs 3-5, beside the adaptive ones).
// Measured figures (0.318 m), not an approximation of 1/pi.
#[allow(clippy::approx_constant)]
const HELD_OUT_FEEDFORWARD: &[(&str, Figures)] = &[
    ("C run 3", fig(0.314, 0.326, 0.247, 0.453)),
    ("C run 4", fig(0.306, 0.318, 0.263, 0.457)),
    ("C run 5", fig(0.302, 0.319, 0.249, 0.468)),
];

/// Held-out adaptive flights of set D: the nominal vehicle's three
/// adaptive flights of the repeats run of 2026-12-24 16:31-17:01 UTC (today's config, with
/// `rls.gradient_relax_s` 5 s), flown four at a time beside the other
/// vehicles (`examples/campaigns/firmware-px4-repeats.toml`).
const HELD_OUT_D_ADAPTIVE: &[(&str, Figures)] = &[
    ("D run 0", fig(0.135, 0.118, 0.235, 0.431)),
    ("D run 1", fig(0.128, 0.114, 0.258, 0.543)),
    ("D run 2", fig(0.126, 0.108, 0.210, 0.509)),
];
/// Held-out feedforward flights of set D (runs 3-5 of the same run).
const HELD_OUT_D_FEEDFORWARD: &[(&str, Figures)] = &[
    ("D run 3", fig(0.317, 0.338, 0.227, 0.496)),
    ("D run 4", fig(0.312, 0.336, 0.241, 0.531)),
    ("D run 5", fig(0.315, 0.327, 0.252, 0.462)),
];

/// Held-out adaptive flights of set E: the nominal vehicle's three
/// adaptive flights of the repeats run of 2026-12-25 01:35-02:05 UTC, the
/// config with compensator gain kd 2.0 (four at a time beside the other
/// vehicles, `examples/campaigns/firmware-px4-repeats.toml`), flown after
/// the model was last changed.
const HELD_OUT_E_ADAPTIVE: &[(&str, Figures)] = &[
    ("E run 0", fig(0.107, 0.107, 0.259, 0.360)),
    ("E run 1", fig(0.095, 0.087, 0.254, 0.307)),
    ("E run 2", fig(0.099, 0.090, 0.217, 0.459)),
];
/// Held-out feedforward flights of set E (runs 3-5 of the same run; kd is
/// not in the feed-forward law, so these fly the config sets C and D did).
// Measured figures (0.318 m), not an approximation of 1/pi.
#[allow(clippy::approx_constant)]
const HELD_OUT_E_FEEDFORWARD: &[(&str, Figures)] = &[
    ("E run 3", fig(0.318, 0.338, 0.241, 0.511)),
    ("E run 4", fig(0.301, 0.316, 0.253, 0.531)),
    ("E run 5", fig(0.309, 0.325, 0.293, 0.560)),
];

/// The estimate's drift (rms horizontal, m) on the earlier held-out sets,
/// flown with earlier configs: set A, pairs 24584 (05:43 UTC), 25747
/// (05:44) and 26564 (05:45), and set B, pairs 1711 (06:31), 3675 (06:33)
/// and 4656 (06:34), adaptive then feedforward. The drift is PX4's
/// estimator's, not the law's (the two laws flown side by side drift
/// alike, and the model's error does not depend on the motion), so these
/// count for it; their e, of other configs, does not.
// Measured figures (0.318 m), not an approximation of 1/pi.
#[allow(clippy::approx_constant)]
const HELD_OUT_EARLIER_DRIFT: &[(&str, f64)] = &[
    ("A 24584 adaptive", 0.269),
    ("A 24584 feedforward", 0.235),
    ("A 25747 adaptive", 0.214),
    ("A 25747 feedforward", 0.216),
    ("A 26564 adaptive", 0.318),
    ("A 26564 feedforward", 0.316),
    ("B 1711 adaptive", 0.216),
    ("B 1711 feedforward", 0.264),
    ("B 3675 adaptive", 0.255),
    ("B 3675 feedforward", 0.238),
    ("B 4656 adaptive", 0.202),
    ("B 4656 feedforward", 0.287),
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

/// The shipped config as a held-out set flew it: set C before
/// `rls.gradient_relax_s` (0) and at compensator gain kd 1.2, set D with
/// the relaxation at kd 1.2, set E today's (kd 2.0).
#[derive(Debug, Clone, Copy)]
enum ConfigOf {
    SetC,
    SetD,
    Shipped,
}

/// Each held-out set with the config it flew and its adaptive and
/// feed-forward flights: what the check compares, and the flights whose
/// drift it pools.
type HeldOutSet = (ConfigOf, &'static [(&'static str, Figures)], &'static [(&'static str, Figures)]);
const HELD_OUT_SETS: &[HeldOutSet] = &[
    (ConfigOf::SetC, HELD_OUT_ADAPTIVE, HELD_OUT_FEEDFORWARD),
    (ConfigOf::SetD, HELD_OUT_D_ADAPTIVE, HELD_OUT_D_FEEDFORWARD),
    (ConfigOf::Shipped, HELD_OUT_E_ADAPTIVE, HELD_OUT_E_FEEDFORWARD),
];

/// The compensator gain sets C and D flew with (every axis).
const KD_OF_SETS_C_AND_D: f64 = 1.2;

fn model(case: ControllerCase, config: ConfigOf) -> Figures {
    let mut profile = shipped_px4_profile();
    if let ConfigOf::SetC = config {
        profile.controller.adaptation.rls.gradient_relax_s = 0.0;
    }
    if let ConfigOf::SetC | ConfigOf::SetD = config {
        profile.controller.kd = [KD_OF_SETS_C_AND_D; 4];
    }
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

/// Within 25 % of the firmware's figure.
fn within(model: f64, firmware: f64) -> bool {
    (model - firmware).abs() <= 0.25 * firmware
}

/// The model's mean figures against `flights`: `(model, firmware, the line)`.
fn compare(case: ControllerCase, flights: &[(&str, Figures)], config: ConfigOf) -> (Figures, Figures, String) {
    let m = model(case, config);
    let fw = mean(flights.iter().map(|h| h.1));
    let verdict = |ok: bool| if ok { "within 25 %" } else { "OFF" };
    let line = format!(
        "{case}, {config:?} (model: mean of {SEEDS} seeds; firmware: mean of {} held-out flights):\n  \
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
    (m, fw, line)
}

/// Asserted, each within 25 % of the mean over the held-out flights:
/// - the shipped config's e, whole mission and last 30 s, adaptive and
///   feedforward, on set C (flown before `rls.gradient_relax_s` and at kd
///   1.2: the model flies it so), set D (kd 1.2) and set E (today's
///   config);
/// - the estimate's drift from the truth, over every held-out flight (both
///   laws, all five sets: it is the estimator's).
///
/// Reported, not asserted: e against the truth. The model's truth is
/// further from the reference than the firmware's (adaptive 1.24 x,
/// feedforward 1.30 x on set C when this was written): its estimate error
/// and its tracking error add more than the firmware's do
/// (docs/estimate-model.md).
#[test]
fn px4_sih_estimate_error_predicts_the_shipped_config_on_held_out_flights() {
    let mut report = String::new();
    let mut pairs = Vec::new();
    let mut adaptive_drift = Vec::new();
    for &(config, adaptive, feedforward) in HELD_OUT_SETS {
        let (a, a_fw, a_line) = compare(ControllerCase::Adaptive, adaptive, config);
        let (f, f_fw, f_line) = compare(ControllerCase::Feedforward, feedforward, config);
        report.push_str(&a_line);
        report.push_str(&f_line);
        pairs.extend([(a, a_fw), (f, f_fw)]);
        adaptive_drift.push(a.drift);
    }
    let drifts: Vec<f64> = HELD_OUT_SETS
        .iter()
        .flat_map(|&(_, adaptive, feedforward)| adaptive.iter().chain(feedforward).map(|h| h.1.drift))
        .chain(HELD_OUT_EARLIER_DRIFT.iter().map(|h| h.1))
        .collect();
    let firmware = drifts.iter().sum::<f64>() / drifts.len() as f64;
    let model_drift = adaptive_drift.iter().sum::<f64>() / adaptive_drift.len() as f64;
    report.push_str(&format!(
        "drift over all {} held-out flights: model {model_drift:.3} m against {firmware:.3}\n",
        drifts.len()
    ));
    println!("{report}");
    for (m, fw) in pairs {
        assert!(within(m.e, fw.e) && within(m.e_last30, fw.e_last30), "{report}");
    }
    assert!(within(model_drift, firmware), "{report}");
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
