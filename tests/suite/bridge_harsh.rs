//! The bridge under every link fault at once (sitl/faults/harsh.toml: loss,
//! delay, jitter, duplicates, reordering, corruption, a downlink blackout,
//! wind) and a payload picked up mid-mission: the adaptation stays bounded,
//! never sits at a projection bound for long, and tracking recovers within
//! 13 s of the step.
//!
//! What is under test is what the loop does, not when: the flight runs on
//! the simulated clock (`quadapt::clock::ClockKind::Simulated`), the SITL
//! vehicle and the bridge in one paused runtime over loopback UDP, with the
//! same link, fault layer, codec, backend and SITL handlers as `quadapt fly`
//! against `quadapt sitl --faults` (tests/suite/bridge_sitl.rs flies those two
//! processes in real time).
use crate::support;

use quadapt::bench::flight::{fly, ClockKind, FlightSpec};
use quadapt::mission::Mission;
use quadapt::sitl::faults::FaultConfig;
use support::*;

const MISSION_S: f64 = 40.0;
/// SITL times of the blackout and the payload, moved inside a short mission.
const BLACKOUT_SITL_S: f64 = 20.0;
const PAYLOAD_SITL_S: f64 = 25.0;

#[test]
fn harsh_link_and_a_payload_step_keep_the_estimates_bounded_and_tracking_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let faults_path = root().join("sitl/faults/harsh.toml");
    let text = read(&faults_path)
        .replace("t_s = 60.0", &format!("t_s = {PAYLOAD_SITL_S:.1}"))
        .replace("start_s = 90.0", &format!("start_s = {BLACKOUT_SITL_S:.1}"));
    let mut spec = FlightSpec::new("harsh", MISSION_S);
    spec.faults = FaultConfig::parse(&text, &faults_path).expect("harsh.toml parses");
    assert_eq!(spec.faults.plant.param_step.map(|s| s.t_s), Some(PAYLOAD_SITL_S));
    spec.mission = Some(Mission::load(&mission(dir.path(), MISSION_S, "land")).expect("mission"));
    let out = dir.path().join("run");
    let r = fly(&spec, ClockKind::Simulated, &out).expect("the flight starts");
    assert_eq!(r.ended, "completed", "{r:#?}");
    assert!(
        r.downlink.dropped > 0 && r.uplink.dropped > 0 && r.downlink.blacked_out > 0,
        "the faults were not applied: {r:#?}"
    );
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
    // Mission times of the blackout and the payload, from where the SITL
    // clock stood when the mission began (the bridge takes 7 to 9 s to find
    // the autopilot, arm and climb).
    let start = r.mission_start_sitl_s.expect("the mission started");
    let (blackout, payload) = (BLACKOUT_SITL_S - start, PAYLOAD_SITL_S - start);
    assert!(
        blackout > 6.0 && payload + 13.0 < MISSION_S - 5.0,
        "the faults fall outside the windows compared (mission began at SITL {start:.1} s)"
    );
    let rms = |from: f64, to: f64| {
        let e: Vec<f64> = rows.iter().filter(|r| r.t >= from && r.t < to).map(|r| r.e).collect();
        assert!(!e.is_empty(), "no rows in [{from}, {to})");
        (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
    };
    // 13 s after the payload the error is back near where it was before the
    // blackout and the payload (offline, without the link faults: 0.03 m
    // before, 0.05 m after).
    let (before, after) = (rms(4.0, blackout - 1.0), rms(payload + 13.0, MISSION_S));
    println!(
        "mission began at SITL {start:.2} s; rms {before:.3} m before the blackout, {after:.3} m 13 s after the payload; xi_final {:?}",
        r.xi_final
    );
    assert!(
        after < 0.25 && after < 3.0 * before.max(0.05),
        "rms {before:.3} m before the blackout, {after:.3} m after the payload"
    );
}
