//! `quadapt bench faults --short` and a short soak, both on the simulated
//! clock: every cell holds the invariants (no NaN/Inf setpoint, xi_hat in
//! its bounds, a zero setpoint within a period of the state going stale),
//! ends the way its fault calls for, and repeats exactly; one real-time
//! cell agrees with its simulated twin.
use crate::common;

use std::process::Command;

fn bench(args: &[&str]) -> serde_json::Value {
    let out = Command::new(common::quadapt_bin())
        .arg("bench")
        .args(args)
        .output()
        .expect("run quadapt bench");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "quadapt bench {args:?} failed:\n{stderr}");
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)))
}

#[test]
fn the_short_fault_matrix_holds_its_invariants_repeats_exactly_and_agrees_with_real_time() {
    // --check fails the command on a broken invariant, --repeat-check on a
    // simulated cell that does not repeat; the real-time cell is the clean one.
    let cells = bench(&[
        "faults",
        "--short",
        "--duration",
        "20",
        "--repeat-check",
        "--check",
        "--real-time-cell",
        "clean",
        "--json",
    ]);
    let cells = cells.as_array().expect("one result per cell");
    let by = |name: &str, clock: &str| {
        cells
            .iter()
            .find(|c| c["name"] == name && c["clock"] == clock)
            .unwrap_or_else(|| panic!("no {clock} cell {name}"))
    };
    for c in cells {
        assert_eq!(c["non_finite_setpoints"], 0, "{c}");
        assert_eq!(c["xi_in_bounds"], true, "{c}");
        assert!(c["setpoints_sent"].as_u64().unwrap() > 100, "{c}");
    }
    for name in ["clean", "loss30", "delay150", "corrupt"] {
        assert_eq!(by(name, "simulated")["ended"], "completed", "{name}");
    }
    // Corrupted datagrams are caught by the CRC check, not acted on.
    let corrupt = by("corrupt", "simulated");
    assert!(corrupt["uplink"]["corrupted"].as_u64().unwrap() > 10, "{corrupt}");
    assert!(corrupt["vehicle_rejected_input"].as_u64().unwrap() > 0, "{corrupt}");
    // The blackout: stale, zero velocity, then HOLD after hold_after_s.
    let b = by("blackout2s", "simulated");
    assert_eq!(b["ended"], "aborted: telemetry stale", "{b}");
    assert!(b["stale_events"].as_u64().unwrap() >= 1, "{b}");
    assert_eq!(b["final_mode"], "AUTO.LOITER", "{b}");
    // The reboot: the fresh autopilot is disarmed on the ground, its clock
    // back at zero; the bridge names the reboot, stops commanding and
    // never takes it back (it is left disarmed).
    let r = by("reboot", "simulated");
    assert!(r["ended"].as_str().unwrap().starts_with("aborted: autopilot rebooted"), "{r}");
    assert!(r["stale_events"].as_u64().unwrap() >= 1, "{r}");
    let named = r["failsafes"]
        .as_array()
        .unwrap()
        .iter()
        .any(|f| f.as_str().unwrap().starts_with("autopilot_reboot:"));
    assert!(named, "{r}");
    assert_eq!(r["armed_at_end"], false, "{r}");
    // The estimate steps 3.2 m and back 5 s later: both steps are shifted
    // out of the reference, so the flight is the clean one's (measured:
    // rms 0.097 and max 0.533 m in both), with no geofence clamp.
    let (j, clean) = (by("jump3m", "simulated"), by("clean", "simulated"));
    assert_eq!(j["ended"], "completed", "{j}");
    assert_eq!(j["estimator_resets"], 2, "{j}");
    let f = |c: &serde_json::Value, k: &str| c[k].as_f64().unwrap();
    assert!(f(j, "max_e") <= 1.1 * f(clean, "max_e"), "{j}\n{clean}");
    assert!(f(j, "rms") <= 1.05 * f(clean, "rms"), "{j}\n{clean}");
    assert!(j["failsafes"].as_array().unwrap().is_empty(), "{j}");
    // The GNSS fix lost: the bridge stops commanding once GPS_RAW_INT
    // (10 Hz) says so, and leaves the vehicle to its own failsafe (LAND);
    // at 30 Hz, at most 0.1 s of setpoints (measured: 3) after the loss.
    let g = by("gnss_loss", "simulated");
    assert!(g["ended"].as_str().unwrap().starts_with("aborted: position invalid"), "{g}");
    assert!(g["setpoints_after_event"].as_u64().unwrap() <= 4, "{g}");
    assert_eq!(g["final_mode"], "AUTO.LAND", "{g}");
    let named = g["failsafes"]
        .as_array()
        .unwrap()
        .iter()
        .any(|f| f.as_str().unwrap().starts_with("position_invalid:"));
    assert!(named, "{g}");
    // Real time and simulated time fly the same flight: same ending, the
    // same number of mission steps within 3 %, rms within a factor of 1.5
    // (a loaded 2-core machine adds its own delays to the real one).
    let (sim, rt) = (by("clean", "simulated"), by("clean", "real-time"));
    assert_eq!(sim["ended"], rt["ended"]);
    let rows = |c: &serde_json::Value| c["rows"].as_f64().unwrap();
    assert!((rows(rt) / rows(sim) - 1.0).abs() < 0.03, "rows {} vs {}", rows(rt), rows(sim));
    let rms = |c: &serde_json::Value| c["rms"].as_f64().unwrap();
    assert!(
        rms(rt) / rms(sim) < 1.5 && rms(sim) / rms(rt) < 1.5,
        "rms {} vs {}",
        rms(rt),
        rms(sim)
    );
}

#[test]
fn ten_simulated_minutes_of_soak_keep_rate_memory_and_estimates_steady() {
    let r = bench(&["soak", "--duration", "600", "--sample-every", "30", "--check", "--json"]);
    let f = &r["flight"];
    assert_eq!(f["ended"], "completed", "{r}");
    assert_eq!(f["non_finite_setpoints"], 0);
    let samples = f["samples"].as_array().unwrap();
    assert!(samples.len() >= 19, "{r}");
    // Each sample reads the flight as it is then: mission time moves on
    // between samples (it once froze at the first progress seen).
    let t: Vec<f64> = samples
        .iter()
        .map(|s| s["mission_s"].as_f64().unwrap())
        .filter(|t| *t >= 0.0)
        .collect();
    assert!(t.len() >= 15 && t.windows(2).all(|w| w[1] > w[0] + 20.0), "mission_s {t:?}");
    // --check held the rate band and the memory bound; say what was seen.
    println!(
        "rate {}..{} Hz, RSS {} -> {} kB",
        r["rate_min_hz"], r["rate_max_hz"], r["rss_start_kb"], r["rss_end_kb"]
    );
}

#[test]
fn thirty_percent_loss_each_way_still_ends_every_flight_landed() {
    // Every hand-over command (arm, mode, land, disarm) crosses the lossy
    // link: four attempts all go unanswered 7 % of the time. Twelve seeds
    // draw twelve different loss patterns; each flight must still reach
    // AUTO.LAND and end completed (an ACK lost is settled by the HEARTBEAT,
    // the stop is asked for again), never strand the vehicle in its own
    // failsafe.
    for seed in 1..=12 {
        let seed = seed.to_string();
        let cells = bench(&["faults", "--cells", "loss30", "--duration", "20", "--seed", &seed, "--json"]);
        let c = cells
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == "loss30")
            .expect("the loss30 cell")
            .clone();
        assert_eq!(c["ended"], "completed", "seed {seed}: {c}");
        assert_eq!(c["final_mode"], "AUTO.LAND", "seed {seed}");
        assert_eq!(c["non_finite_setpoints"], 0, "seed {seed}");
    }
}
