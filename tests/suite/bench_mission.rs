//! The paper's flight experiment end to end: `quadapt bench mission
//! paper-flight-experiment` flies the shipped mission (figure-eight at
//! omega = 1, adaptation switched on at 37.64 s) with the real bridge and
//! the SITL over loopback UDP on the simulated clock, and the error
//! settles once adaptation is on.
use crate::common;

use std::process::Command;

#[test]
fn the_flight_experiment_error_variance_drops_after_adaptation_is_switched_on() {
    let out = Command::new(common::quadapt_bin())
        .args(["bench", "mission", "paper-flight-experiment", "--json"])
        .output()
        .expect("run quadapt bench mission");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "quadapt bench mission failed:\n{stderr}");
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let f = &r["flight"];
    assert_eq!(f["ended"], "completed", "{f}");
    assert_eq!(f["non_finite_setpoints"], 0);
    assert_eq!(f["xi_in_bounds"], true);
    assert!((r["adaptation_on_s"].as_f64().unwrap() - 37.64).abs() < 1e-9, "{r}");
    let window = |name: &str| {
        r["windows"]
            .as_array()
            .unwrap()
            .iter()
            .find(|w| w["name"] == name)
            .unwrap_or_else(|| panic!("no window {name}: {r}"))
            .clone()
    };
    let (before, after, last) = (window("before"), window("after"), window("last"));
    let var = |w: &serde_json::Value| w["variance_m2"].as_f64().unwrap();
    eprintln!(
        "error variance: before {:.6} m^2, after {:.6} m^2, last 30 s {:.6} m^2",
        var(&before),
        var(&after),
        var(&last)
    );
    // Every window is well sampled at the 30 Hz control rate.
    assert!(before["samples"].as_u64().unwrap() > 1000, "{before}");
    assert!(last["samples"].as_u64().unwrap() > 800, "{last}");
    assert_eq!((last["from_s"].as_f64(), last["to_s"].as_f64()), (Some(60.0), Some(90.0)), "{last}");
    // Measured 0.0067 m^2 before and 0.00013 m^2 over 60-90 s (a factor of
    // about 50): the margin asks for a factor of 10, and less error too.
    assert!(var(&last) < var(&before) / 10.0, "before {before}\nlast {last}");
    assert!(var(&after) < var(&before), "before {before}\nafter {after}");
    assert!(
        last["rms_m"].as_f64().unwrap() < 0.5 * before["rms_m"].as_f64().unwrap(),
        "{before}\n{last}"
    );
}
