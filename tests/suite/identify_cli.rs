//! `quadapt identify` on logs of known plants: the paper's simulation (a
//! first-order plant: exact) and the PX4 SITL vehicle (not first order:
//! what holds is the steady-state part of the model).

use crate::common;

use common::quadapt;
use serde_json::Value;
use std::path::Path;

fn sim(out: &Path, scenario: &str, duration: &str) -> Value {
    let o = quadapt(&[
        "sim",
        "--scenario",
        scenario,
        "--case",
        "adaptive",
        "--omega",
        "1",
        "--duration",
        duration,
        "--no-plots",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "sim: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap()
}

/// `identify` with `--json`: its stdout, checked to be identified.json.
fn identify(args: &[&str]) -> Value {
    let o = quadapt(&[&["identify", "--json"], args].concat());
    assert!(o.status.success(), "identify: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

#[test]
fn the_paper_run_is_identified_exactly_and_agrees_with_the_adaptive_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let summary = sim(dir.path(), "sitl/paper-sim.toml", "420");
    let run = &summary["runs"][0];
    let (xi_final, xi_true) = (floats(&run["xi_final"]), floats(&run["xi_true"]));
    // The sweep directory holds one run: identify finds it.
    let id = identify(&[dir.path().to_str().unwrap()]);
    let xi = floats(&id["xi"]);
    let ci = floats(&id["ci95"]);
    assert_eq!(floats(&id["xi_true"]), xi_true);
    assert_eq!(
        floats(&id["xi_hat_final"]),
        xi_final.iter().map(|x| (x * 1e6).round() / 1e6).collect::<Vec<_>>()
    );
    for j in 0..8 {
        // The plant is the model (no noise, no delay): within 0.5 % of the
        // truth (measured: 0.057 % on xi3, the trapezoid's (Kv T)^2 / 12;
        // 0.007 % at most on the others).
        assert!(
            (xi[j] - xi_true[j]).abs() < 0.005 * xi_true[j],
            "xi{}: {} vs true {}",
            j + 1,
            xi[j],
            xi_true[j]
        );
        // And within 10 % of what adaptation reached in 420 s (measured:
        // 4.9 % at most, xi6; the estimate still converging).
        assert!(
            (xi[j] - xi_final[j]).abs() < 0.10 * xi_final[j],
            "xi{}: {} vs xi_final {}",
            j + 1,
            xi[j],
            xi_final[j]
        );
        assert!(ci[j] < 0.01 * xi[j], "xi{} +- {}", j + 1, ci[j]);
    }
    for (d, fit) in floats(&id["delay_s"]).iter().zip(floats(&id["fit"])) {
        assert_eq!(*d, 0.0);
        assert!(fit > 0.9999, "{fit}");
    }
    // identified.json beside the log, the same as stdout, and usable as --xi-init.
    let file = dir.path().join("adaptive_w1").join("identified.json");
    let written: Value = serde_json::from_slice(&std::fs::read(&file).unwrap()).unwrap();
    assert_eq!(written, id);
    assert_eq!(quadapt::bridge::read_xi(&file).unwrap().to_vec(), xi);
    // And as a profile's xi_identified.
    let text = std::fs::read_to_string(common::root().join("sitl/paper-sim.toml")).unwrap();
    let line = text.lines().find(|l| l.starts_with("xi_identified")).unwrap();
    let replaced = text.replace(line, &format!("xi_identified = {}", serde_json::to_string(&xi).unwrap()));
    quadapt::config::Profile::parse(&replaced, Path::new("identified.toml")).unwrap();
    // The table names the filter and the comparison columns.
    let o = quadapt(&["identify", dir.path().join("adaptive_w1/log.csv").to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success());
    assert!(
        text.contains("Butterworth") && text.contains("xi_hat") && text.contains("xi_true"),
        "{text}"
    );
}

#[test]
fn the_px4_vehicle_gives_its_velocity_scale_in_the_world_frame() {
    let dir = tempfile::tempdir().unwrap();
    let summary = sim(dir.path(), "sitl/px4-x500.toml", "60");
    let xi_true = floats(&summary["runs"][0]["xi_true"]);
    let world = identify(&[dir.path().to_str().unwrap(), "--frame", "world"]);
    let xi = floats(&world["xi"]);
    let delay = floats(&world["delay_s"]);
    // xi5..xi8 = 1 / full-scale velocity: a loop with unity DC gain has it
    // exactly, whatever its order. Measured: xi5 +2.7 %, xi6 +2.5 %,
    // xi8 -0.1 %; xi7 -7.4 % (the vertical loop is PI, not first order).
    for (j, tol) in [(4, 0.06), (5, 0.06), (6, 0.15), (7, 0.02)] {
        assert!(
            (xi[j] - xi_true[j]).abs() < tol * xi_true[j],
            "xi{}: {} vs nominal {}",
            j + 1,
            xi[j],
            xi_true[j]
        );
    }
    // xi1, xi2 split the loop's 0.45 s time constant between a first-order
    // lag (xi_i / xi_{i+4}) and the scanned delay (the attitude loop's lag
    // and the link): measured 0.35 s + 0.10 s and 0.39 s + 0.07 s.
    for i in 0..2 {
        let lag = xi[i] / xi[i + 4] + delay[i];
        assert!((lag - 0.45).abs() < 0.045, "axis {i}: {} s + {} s", xi[i] / xi[i + 4], delay[i]);
        assert!(delay[i] > 0.03, "axis {i}: no delay found");
    }
    // In the body frame the horizontal fit is worse: the vehicle yaws and
    // the world-frame command does not turn with it.
    let body = identify(&[dir.path().to_str().unwrap()]);
    let (fw, fb) = (floats(&world["fit"]), floats(&body["fit"]));
    for i in 0..2 {
        assert!(1.0 - fb[i] > 10.0 * (1.0 - fw[i]), "axis {i}: fit body {} world {}", fb[i], fw[i]);
    }
}

#[test]
fn bad_logs_are_refused_with_a_reason() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("log.csv");
    let cases: [(&str, String); 4] = [
        ("not a quadapt log.csv", "a,b,c\n1,2,3\n".into()),
        ("too short", format!("{}\n{}\n", quadapt::log::CSV_HEADER, ["0"; 26].join(","))),
        (
            "not a finite number",
            format!(
                "{}\n{}",
                quadapt::log::CSV_HEADER,
                (0..400)
                    .map(|k| {
                        let mut v = vec![format!("{:.4}", k as f64 / 30.0)];
                        v.extend((1..26).map(|c| {
                            if k == 200 && c == 13 {
                                "NaN".to_string()
                            } else {
                                format!("{}", (k as f64 * 0.01 * c as f64).sin())
                            }
                        }));
                        v.join(",") + "\n"
                    })
                    .collect::<String>()
            ),
        ),
        ("no log.csv", String::new()),
    ];
    for (expect, text) in cases {
        let target = if expect == "no log.csv" {
            std::fs::remove_file(&p).unwrap();
            dir.path().to_path_buf()
        } else {
            std::fs::write(&p, text).unwrap();
            p.clone()
        };
        let o = quadapt(&["identify", target.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{expect}: {err}");
        assert!(err.contains(expect), "{expect}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    for bad in [
        ["--cutoff-hz", "0"],
        ["--cutoff-hz", "nan"],
        ["--max-delay", "-1"],
        ["--from", "nan"],
    ] {
        let o = quadapt(&[&["identify", dir.path().to_str().unwrap()], &bad[..]].concat());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.code().is_some_and(|c| c > 0), "{bad:?}");
        assert!(!err.contains("panicked") && !err.contains("no log.csv"), "{bad:?}: {err}");
    }
}

#[test]
fn a_flight_directory_is_identified_in_place() {
    // A flight through MAVLink (the embedded PX4 SITL and the bridge, on
    // the simulated clock): its run directory holds log.csv and
    // summary.json directly.
    let dir = tempfile::tempdir().unwrap();
    let flight = dir.path().join("flight");
    let o = quadapt(&[
        "demo",
        "--clock",
        "simulated",
        "--duration",
        "30",
        "--no-plots",
        "--out",
        flight.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "demo: {}", String::from_utf8_lossy(&o.stderr));
    let id = identify(&[flight.to_str().unwrap(), "--frame", "world"]);
    assert!(flight.join("identified.json").is_file());
    let xi_true = floats(&id["xi_true"]);
    assert_eq!(floats(&id["xi_hat_final"]).len(), 8);
    let xi = floats(&id["xi_fitted"]);
    // Measured (simulated clock): xi5 +2.1 %, xi6 +3.6 %, xi7 -7.0 %, xi8
    // +2.7 % (in real time: +3.3, +3.4, -6.6, +2.9 %). The split of
    // the lag between xi1..xi4 and the delay is not determined by 30 s at
    // omega = 1 (their intervals say so; xi3 even came out negative, so
    // `xi` kept the flight's xi3, xi7).
    for (j, tol) in [(4, 0.05), (5, 0.06), (6, 0.10), (7, 0.05)] {
        assert!(
            (xi[j] - xi_true[j]).abs() < tol * xi_true[j],
            "xi{}: {} vs nominal {}",
            j + 1,
            xi[j],
            xi_true[j]
        );
    }
    let usable = quadapt::bridge::read_xi(&flight.join("identified.json")).unwrap();
    assert_eq!(usable.to_vec(), floats(&id["xi"]));
    assert!(usable[..4].iter().all(|x| *x > 0.0), "{usable:?}");
}
