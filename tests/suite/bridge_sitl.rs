//! The bridge (`quadapt fly`) against the SITL (`quadapt sitl`) over real
//! loopback UDP, PX4 and ArduPilot flavours: the whole sequence from waiting
//! for the autopilot to disarming on the ground, tracking error bounded near
//! the offline simulation's, and a tlog that pymavlink reads.
use crate::common;
use crate::support;

use std::time::Duration;
use support::*;

/// A loose bound that catches a broken loop on both autopilots over an
/// 18 s mission: on PX4 the flight tracks at about 0.03 m by then, on
/// ArduPilot the estimates are still converging from all ones (they need
/// about 30 s there). The controller's figures are held by tests/suite/tracking.rs
/// (offline) and tests/suite/demo_cli.rs (the cases ranked in flight).
const RMS_BOUND_M: f64 = 0.65;
const MISSION_S: f64 = 18.0;

fn fly_against_sitl(vehicle: &str, config: &str) -> (tempfile::TempDir, FlightLogs, String) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), config, &[]);
    let mission = mission(dir.path(), MISSION_S, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, UDPIN_ANY_PORT, &out, &["--json"], dir.path());
    let _sitl = sitl_process(vehicle, &format!("udpout:{}", fly.link_addr(BIND_LIMIT)), dir.path());
    let status = fly.wait_for(Duration::from_secs(75));
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(status.success(), "quadapt fly failed ({status}):\n{stderr}");
    // --json prints the same summary as summary.json.
    let printed: serde_json::Value = serde_json::from_str(&read(&dir.path().join("fly.stdout"))).expect("--json output");
    let logs = FlightLogs::load(&out);
    assert_eq!(printed, logs.summary);
    (dir, logs, stderr)
}

fn check_tracking_and_wire(logs: &FlightLogs, stderr: &str) {
    logs.assert_wire_invariants();
    let run = logs.run();
    assert!(logs.failsafes().is_empty(), "failsafes: {:?}\n{stderr}", logs.failsafes());
    assert!((run["duration_s"].as_f64().unwrap() - MISSION_S).abs() < 0.2, "{run}");
    let rms = logs.rms_from(MISSION_S - 10.0);
    assert!(rms < RMS_BOUND_M, "rms over the last 10 s = {rms:.3} m (bound {RMS_BOUND_M})");
    assert!(rms > 0.01, "rms {rms}: a flight cannot track perfectly; the log is wrong");
    // One row per control step at 30 Hz (the position stream is asked at 30 Hz).
    let n = logs.rows.len() as f64;
    assert!(n > 0.85 * 30.0 * MISSION_S && n < 1.1 * 30.0 * MISSION_S, "{n} rows");
    assert!(run["loop_latency_us"]["p50"].as_f64().unwrap() > 0.0);
    assert!(run["setpoints_sent"].as_u64().unwrap() as f64 > 30.0 * MISSION_S);
    assert!(run["states_received"].as_u64().unwrap() as f64 > 30.0 * MISSION_S);
    let xi: Vec<f64> = run["xi_final"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!(
        xi.iter().all(|x| x.is_finite()) && xi != vec![1.0; 8],
        "adaptation did not move: {xi:?}"
    );
    // The SITL sends its truth: nearly every step carries it, and the estimate
    // differs from it by the sensors' noise alone.
    let truth = &run["truth"];
    assert!(truth["samples"].as_f64().unwrap() > 0.9 * n, "{truth}");
    assert!(logs.rows.iter().filter(|r| r.truth.is_some()).count() as f64 > 0.9 * n);
    assert!(truth["estimate_drift"]["max_horizontal"].as_f64().unwrap() < 0.1, "{truth}");
    for line in ["local position valid", "armed", "mission complete", "landed"] {
        assert!(stderr.contains(line), "no {line:?} in the status lines:\n{stderr}");
    }
}

/// pymavlink reads the tlog and finds our HEARTBEATs and setpoints, as many as we count.
fn check_tlog_with_pymavlink(dir: &std::path::Path, logs: &FlightLogs) {
    check_tlog_frames(dir, logs, 1);
}

fn check_tlog_frames(dir: &std::path::Path, logs: &FlightLogs, frame: u32) {
    if !common::python_ready("bridge_sitl: the tlog read by pymavlink") {
        return;
    }
    let tlog = dir.join("run").join("flight.tlog");
    let out = common::run_python("bridge_tlog.py", &[tlog.to_str().unwrap()]);
    let py: serde_json::Value = serde_json::from_str(out.trim()).expect("bridge_tlog.py JSON");
    assert_eq!(py["bad"], 0, "{py}");
    assert_eq!(py["setpoints"].as_u64().unwrap() as usize, logs.setpoints().len(), "{py}");
    // Velocity + yaw rate (0x05C7); the position-controlled transfer to the
    // start pose adds the full position target (0x0800).
    let masks = py["setpoint_masks"].as_array().expect("setpoint_masks");
    assert!(masks.contains(&serde_json::json!(1479)), "{py}");
    assert!(masks.iter().all(|m| m == 1479 || m == 2048), "{py}");
    assert_eq!(py["setpoint_frames"], serde_json::json!([frame]), "{py}");
    assert!(py["heartbeats_ours"].as_u64().unwrap() >= 20, "{py}");
    assert!(py["heartbeats_autopilot"].as_u64().unwrap() >= 20, "{py}");
    assert_eq!(py["messages"].as_u64().unwrap() as usize, logs.tlog.len(), "{py}");
    // Timestamps are microseconds since the epoch (pymavlink gives seconds).
    let first = py["first_ts"].as_f64().unwrap();
    assert!((first - logs.tlog[0].0 as f64 / 1e6).abs() < 1e-3, "{py}");
}

#[test]
fn px4_whole_sequence_over_udp_against_quadapt_sitl() {
    let (dir, logs, stderr) = fly_against_sitl("px4", "px4-sitl.toml");
    check_tracking_and_wire(&logs, &stderr);
    let cmds = logs.commands();
    let find = |id: u32, p: [f32; 3]| cmds.iter().find(|c| c.1 == id && c.2 == p).map(|c| c.0);
    // Streams requested first.
    let first_interval = cmds.iter().position(|c| c.1 == 511).expect("SET_MESSAGE_INTERVAL");
    assert_eq!(first_interval, 0, "{cmds:?}");
    // OFFBOARD as main mode 6 in param2, after at least 1 s of setpoints.
    let offboard = find(176, [1.0, 6.0, 0.0])
        .or(find(176, [129.0, 6.0, 0.0]))
        .expect("DO_SET_MODE OFFBOARD");
    let sp = logs.setpoints();
    let before: Vec<_> = sp.iter().filter(|s| s.0 < offboard).collect();
    assert!(
        !before.is_empty() && offboard - before[0].0 >= 1_000_000,
        "setpoints streamed for less than 1 s before OFFBOARD"
    );
    assert!(before.len() >= 25, "{} setpoints before OFFBOARD", before.len());
    let arm = cmds.iter().find(|c| c.1 == 400 && c.2[0] == 1.0).expect("arm").0;
    assert!(arm > offboard);
    let land = find(176, [129.0, 4.0, 6.0]).expect("DO_SET_MODE AUTO.LAND (4, 6) while armed");
    assert!(land > arm);
    // Setpoints stop once PX4 lands by itself.
    assert!(sp.iter().all(|s| s.0 < land + 100_000), "setpoints after LAND");
    // Disarmed on the ground: by our command or PX4's COM_DISARM_LAND.
    let modes = logs.modes();
    assert!(modes.iter().any(|m| m.1 == px4_mode(6, 0)), "never in OFFBOARD");
    let last = logs
        .theirs()
        .filter_map(|(_, f)| match &f.message {
            ::mavlink::dialects::common::MavMessage::HEARTBEAT(h) => Some(h.base_mode.bits()),
            _ => None,
        })
        .last()
        .unwrap();
    assert_eq!(last & 128, 0, "still armed at the end");
    assert!(stderr.contains("disarmed"), "{stderr}");
    check_tlog_with_pymavlink(dir.path(), &logs);
}

#[test]
fn ardupilot_whole_sequence_over_udp_against_quadapt_sitl() {
    let (dir, logs, stderr) = fly_against_sitl("ardupilot", "ardupilot-sitl.toml");
    check_tracking_and_wire(&logs, &stderr);
    let cmds = logs.commands();
    let at = |id: u32, p1: f32, p2: f32| cmds.iter().find(|c| c.1 == id && c.2[0] == p1 && c.2[1] == p2).map(|c| c.0);
    let guided = at(176, 1.0, 4.0).expect("DO_SET_MODE GUIDED (1, 4)");
    let arm = at(400, 1.0, 0.0).expect("arm");
    let takeoff = cmds.iter().find(|c| c.1 == 22).expect("NAV_TAKEOFF").0;
    let land = at(176, 1.0, 9.0).expect("DO_SET_MODE LAND (1, 9)");
    assert!(guided < arm && arm < takeoff && takeoff < land, "{cmds:?}");
    // No setpoint while the autopilot's own take-off runs (it would cancel it);
    // then one every tick, far inside GUID_TIMEOUT (3 s).
    let sp = logs.setpoints();
    let flying: Vec<u64> = sp.iter().map(|s| s.0).filter(|t| *t > takeoff && *t < land).collect();
    assert!(sp.iter().all(|s| s.0 > takeoff), "setpoints before NAV_TAKEOFF");
    let worst_gap = flying.windows(2).map(|w| w[1] - w[0]).max().unwrap();
    assert!(worst_gap < 500_000, "setpoint gap {} ms", ms(worst_gap));
    assert!(logs.modes().iter().any(|m| m.1 == 4), "never in GUIDED");
    assert!(stderr.contains("disarm"), "{stderr}");
    check_tlog_with_pymavlink(dir.path(), &logs);
}

#[test]
fn px4_body_ned_setpoints_fly_the_same_figure() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), "px4-sitl.toml", &[("frame = \"local_ned\"", "frame = \"body_ned\"")]);
    let mission = mission(dir.path(), 14.0, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, UDPIN_ANY_PORT, &out, &[], dir.path());
    let _sitl = sitl_process("px4", &format!("udpout:{}", fly.link_addr(BIND_LIMIT)), dir.path());
    let status = fly.wait_for(Duration::from_secs(60));
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(status.success(), "{stderr}");
    let logs = FlightLogs::load(&out);
    logs.assert_wire_invariants();
    assert!(logs.failsafes().is_empty(), "{:?}", logs.failsafes());
    let rms = logs.rms_from(6.0);
    assert!(rms < RMS_BOUND_M, "rms {rms:.3} m with BODY_NED setpoints");
    // MAV_FRAME_BODY_NED = 8.
    check_tlog_frames(dir.path(), &logs, 8);
}

/// A real ArduPilot streams LOCAL_POSITION_NED only once its EKF has a
/// position, tens of seconds after boot: the bridge waits, says so, and flies.
#[test]
fn ardupilot_without_a_position_yet_waits_with_a_status_line_then_flies() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), "ardupilot-sitl.toml", &[]);
    let mission = mission(dir.path(), 6.0, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, UDPIN_ANY_PORT, &out, &[], dir.path());
    let relay = Relay::start(fly.link_addr(BIND_LIMIT));
    relay.hide_position.store(true, std::sync::atomic::Ordering::SeqCst);
    let _sitl = sitl_process("ardupilot", &format!("udpout:{}", relay.vehicle_side), dir.path());
    // No position (an EKF converging) until the bridge said it waits and
    // asked for the streams again (a second burst of SET_MESSAGE_INTERVAL
    // after the first, seen on the relay's uplink).
    let stderr_path = dir.path().join("fly.stderr");
    wait_until(Duration::from_secs(30), "the bridge to say it waits for a position", || {
        read(&stderr_path).contains("waiting for a valid local position (EKF)")
    });
    let first_burst = relay.intervals_up.load(std::sync::atomic::Ordering::SeqCst);
    assert!(first_burst > 0, "no SET_MESSAGE_INTERVAL before the bridge waited");
    wait_until(Duration::from_secs(30), "the bridge to ask for the streams again", || {
        relay.intervals_up.load(std::sync::atomic::Ordering::SeqCst) > first_burst
    });
    relay.hide_position.store(false, std::sync::atomic::Ordering::SeqCst);
    let status = fly.wait_for(Duration::from_secs(50));
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(status.success(), "{stderr}");
    assert!(stderr.contains("waiting for a valid local position (EKF)"), "{stderr}");
    assert!(relay.dropped.load(std::sync::atomic::Ordering::SeqCst) > 50);
    let logs = FlightLogs::load(&out);
    logs.assert_wire_invariants();
    // Asked for the streams, and asked again while waiting.
    let intervals = logs.commands().iter().filter(|c| c.1 == 511).count();
    assert!(intervals >= 4, "{intervals} SET_MESSAGE_INTERVAL");
    assert!(logs.failsafes().is_empty(), "{:?}", logs.failsafes());
    assert!(stderr.contains("landed"), "{stderr}");
}
