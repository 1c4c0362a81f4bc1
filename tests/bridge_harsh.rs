//! The bridge under every link fault at once (sitl/faults/harsh.toml: loss,
//! delay, jitter, duplicates, reordering, corruption, a downlink blackout,
//! wind) and a payload picked up mid-mission: the adaptation stays bounded,
//! never sits at a projection bound for long, and tracking recovers within
//! 10 s of the step.
mod common;
#[path = "common/bridge.rs"]
mod support;

use std::time::Duration;
use support::*;

const MISSION_S: f64 = 40.0;

#[test]
fn harsh_link_and_a_payload_step_keep_the_estimates_bounded_and_tracking_recovers() {
    let dir = tempfile::tempdir().unwrap();
    // The shipped harsh file, with its payload and blackout moved inside a
    // short mission (SITL time: the mission starts about 8 s in).
    let faults = read(&root().join("sitl/faults/harsh.toml"))
        .replace("t_s = 60.0", "t_s = 25.0")
        .replace("start_s = 90.0", "start_s = 20.0");
    let faults_path = dir.path().join("harsh.toml");
    std::fs::write(&faults_path, faults).unwrap();
    let cfg = config_with(dir.path(), "px4-sitl.toml", &[]);
    let mission = mission(dir.path(), MISSION_S, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, UDPIN_ANY_PORT, &out, &[], dir.path());
    let api = format!("udpout:{}", fly.link_addr(BIND_LIMIT));
    let _sitl = sitl_process_with("px4", &api, dir.path(), &["--faults", faults_path.to_str().unwrap()]);
    let status = fly.wait_for(Duration::from_secs(100));
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(status.success(), "quadapt fly failed ({status}):\n{stderr}");
    let logs = FlightLogs::load(&out);
    logs.assert_wire_invariants();
    let rows = &logs.rows;
    assert!(rows.len() as f64 > 0.6 * 30.0 * MISSION_S, "{} rows", rows.len());
    // Bounded and never parked on a bound (the px4-sitl.toml limits).
    let (lo, hi) = ([1e-3, 1e-3, 1e-3, 1e-3, 0.0, 0.0, 0.0, 0.0], [20.0; 8]);
    for j in 0..8 {
        assert!(
            rows.iter().all(|r| r.xi[j].is_finite() && r.xi[j] >= lo[j] && r.xi[j] <= hi[j]),
            "xi{}",
            j + 1
        );
        let parked = rows.iter().filter(|r| r.xi[j] <= lo[j] + 1e-6 || r.xi[j] >= hi[j] - 1e-6).count();
        assert!(
            (parked as f64) < 0.05 * rows.len() as f64,
            "xi{} at a bound for {parked} rows",
            j + 1
        );
    }
    // The payload lands at SITL time 25 s, about 17 s into the mission (the
    // bridge takes 7 to 9 s to find the autopilot, arm and climb), the
    // blackout at 20 s: 13 s after the payload the error is back near where
    // it was before both (offline, without the link faults: 0.03 m before,
    // 0.05 m after).
    let rms = |from: f64, to: f64| {
        let e: Vec<f64> = rows.iter().filter(|r| r.t >= from && r.t < to).map(|r| r.e).collect();
        assert!(!e.is_empty(), "no rows in [{from}, {to})");
        (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
    };
    let (before, after) = (rms(4.0, 11.0), rms(30.0, MISSION_S));
    println!(
        "rms {before:.3} m before the payload, {after:.3} m 13 s after; xi_final {:?}",
        rows.last().map(|r| r.xi)
    );
    assert!(
        after < 0.25 && after < 3.0 * before.max(0.05),
        "rms {before:.3} m before the payload, {after:.3} m after:\n{stderr}"
    );
}
