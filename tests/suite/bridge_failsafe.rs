//! Each failsafe of the bridge, against the SITL over loopback UDP: a
//! telemetry blackout (reaction time measured from the tlog), a pilot's mode
//! switch from a pymavlink ground station, the geofence box, SIGTERM and SIGINT.
//! The SITL runs in this process (its truth and mode are checked); the bridge
//! is the `quadapt fly` binary.
use crate::common;
use crate::support;

use ::mavlink::dialects::common::MavMessage;
use quadapt::sitl::AutopilotKind;
use std::net::SocketAddr;
use std::path::Path;
use std::time::{Duration, Instant};
use support::*;

/// `hold_after_s` in the blackout test. The reaction within one control
/// period is a timing claim held by `quadapt bench faults` on the simulated
/// clock; here, on a shared machine's wall clock, the order of events is.
const HOLD_AFTER_MS: f64 = 500.0;

fn wait_for_mission(dir: &Path, limit: Duration) -> Instant {
    wait_until(limit, "the mission to start", || {
        std::fs::read_to_string(dir.join("fly.stderr"))
            .map(|s| s.contains("mission figure8"))
            .unwrap_or(false)
    });
    Instant::now()
}

fn now_us() -> u64 {
    quadapt::log::tlog::unix_micros_now()
}

#[test]
fn telemetry_blackout_of_2_s_zero_velocity_at_once_adaptation_frozen_then_hold() {
    let dir = tempfile::tempdir().unwrap();
    let rt = runtime();
    let cfg = config_with(dir.path(), "px4-sitl.toml", &[("hold_after_s = 1.5", "hold_after_s = 0.5")]);
    let mission = mission(dir.path(), 25.0, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, UDPIN_ANY_PORT, &out, &[], dir.path());
    let relay = Relay::start(fly.link_addr(BIND_LIMIT));
    let handle = spawn_sitl_in_process(&rt, AutopilotKind::Px4, relay.vehicle_side);
    wait_for_mission(dir.path(), Duration::from_secs(30));
    wait_mission_time(&out, 4.0, Duration::from_secs(30));
    let blackout_start = now_us();
    relay.blackout.store(true, std::sync::atomic::Ordering::SeqCst);
    // The blackout's length is the test's subject: a 2 s gap in telemetry.
    std::thread::sleep(Duration::from_secs(2));
    relay.blackout.store(false, std::sync::atomic::Ordering::SeqCst);
    let blackout_end = now_us();
    let status = fly.wait_for(Duration::from_secs(30));
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(!status.success(), "a flight ended by the failsafe must not exit 0:\n{stderr}");
    // The HOLD the bridge commanded last reaches the vehicle (or the test fails below).
    let _ = try_wait_until(Duration::from_secs(3), || handle.flight_mode() == "AUTO.LOITER");
    let mode = handle.flight_mode();
    rt.block_on(handle.shutdown());

    let logs = FlightLogs::load(&out);
    logs.assert_wire_invariants();
    let fs = logs.failsafes();
    assert!(fs.iter().any(|f| f.starts_with("telemetry_stale")), "{fs:?}");
    assert!(fs.iter().any(|f| f.starts_with("stale_hold")), "{fs:?}");
    // The last state before the blackout.
    let last_state = logs.positions().iter().map(|p| p.0).filter(|t| *t < blackout_end).max().unwrap();
    assert!(last_state >= blackout_start - 100_000 && last_state <= blackout_start + 50_000);
    let stale_at = last_state + 300_000; // stale_ms
    let sp = logs.setpoints();
    let first_zero = sp
        .iter()
        .find(|s| s.0 > stale_at && s.1 == [0.0; 4])
        .expect("a zero setpoint after the state went stale");
    let reaction_ms = ms(first_zero.0 - stale_at);
    println!("stale reaction: {reaction_ms:.1} ms after stale_ms (300 ms) expired");
    assert!(
        reaction_ms < HOLD_AFTER_MS,
        "zero velocity {reaction_ms:.1} ms after going stale: not before the hand-over to HOLD"
    );
    // Nothing but zero between then and the hand-over to HOLD.
    let cmds = logs.commands();
    let holds: Vec<_> = cmds.iter().filter(|c| c.1 == 176 && c.2 == [129.0, 4.0, 3.0]).collect();
    assert!(!holds.is_empty(), "no DO_SET_MODE HOLD in {cmds:?}");
    let hold_at = holds[0].0;
    let hold_after_ms = ms(hold_at - stale_at);
    println!("HOLD commanded {hold_after_ms:.0} ms after going stale (hold_after_s = 0.5)");
    assert!(
        (HOLD_AFTER_MS - 5.0..=2.0 * HOLD_AFTER_MS).contains(&hold_after_ms),
        "{hold_after_ms}"
    );
    // Zero velocity until HOLD is confirmed (its ACK was lost in the blackout,
    // so that is after the resends), then nothing.
    let last_hold = holds.last().unwrap().0;
    assert!(
        sp.iter().filter(|s| s.0 >= first_zero.0).all(|s| s.1 == [0.0; 4]),
        "a non-zero setpoint after going stale"
    );
    assert!(sp.iter().all(|s| s.0 < last_hold + 200_000), "setpoints after HOLD was accepted");
    // The ACKs were lost in the blackout: resent with the confirmation counter.
    let confirmations: Vec<u8> = holds.iter().map(|c| c.3).collect();
    assert_eq!(
        confirmations,
        (0..confirmations.len() as u8).collect::<Vec<_>>(),
        "{confirmations:?}"
    );
    assert!(confirmations.len() >= 2, "{confirmations:?}");
    assert_eq!(mode, "AUTO.LOITER");
    // Adaptation frozen: no row during the blackout, and xi_final is the last row's.
    let gap: Vec<_> = logs.rows.windows(2).map(|w| w[1].t - w[0].t).collect();
    assert!(gap.iter().all(|g| *g < 0.2), "rows continue across the stale period");
    let last = logs.rows.last().unwrap();
    let xi_final: Vec<f64> = logs.run()["xi_final"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (j, (a, b)) in last.xi.iter().zip(xi_final.iter()).enumerate() {
        assert!((a - b).abs() < 1e-5, "xi{} moved while stale: {a} vs {b}", j + 1);
    }
    assert!(relay.dropped.load(std::sync::atomic::Ordering::SeqCst) > 50);
    // The timeline explains it: the failsafe with its cause and reaction time, in order.
    let events: Vec<serde_json::Value> = read(&out.join("events.jsonl"))
        .lines()
        .map(|l| serde_json::from_str(l).expect("events.jsonl: one JSON object a line"))
        .collect();
    let kinds: Vec<&str> = events.iter().map(|e| e["event"].as_str().unwrap_or("?")).collect();
    let at = |k: &str| kinds.iter().position(|x| *x == k).unwrap_or_else(|| panic!("no {k} in {kinds:?}"));
    assert!(
        at("link_up") < at("stream_started") && at("stream_started") < at("mode_confirmed"),
        "{kinds:?}"
    );
    assert!(
        at("mode_confirmed") < at("armed") && at("armed") < at("phase") && at("phase") < at("failsafe"),
        "{kinds:?}"
    );
    let stale = events
        .iter()
        .find(|e| e["event"] == "failsafe" && e["cause"].as_str().unwrap_or("").starts_with("telemetry stale: no state"))
        .unwrap_or_else(|| panic!("no stale failsafe in {kinds:?}"));
    let reaction = stale["reaction_ms"].as_f64().expect("a reaction time");
    println!("events.jsonl: {} -> {} in {reaction:.1} ms", stale["cause"], stale["reaction"]);
    assert!((0.0..HOLD_AFTER_MS).contains(&reaction), "{stale}");
    assert!(stale["reaction"].as_str().unwrap().contains("zero velocity"), "{stale}");
    let hold = events
        .iter()
        .find(|e| e["event"] == "failsafe" && e["cause"].as_str().unwrap_or("").contains("hold_after_s"))
        .unwrap_or_else(|| panic!("no hold failsafe in {kinds:?}"));
    assert!(hold["reaction"].as_str().unwrap().contains("hold"), "{hold}");
    assert!(hold["reaction_ms"].as_f64().is_some_and(|r| r >= 0.0), "{hold}");
    assert!(at("failsafe") < at("ended"), "{kinds:?}");
    assert!(
        events.windows(2).all(|w| w[0]["t_s"].as_f64() <= w[1]["t_s"].as_f64()),
        "time goes forward"
    );
    // Timing telemetry in the summary: the setpoint stream and the link's round trip.
    let timing = &logs.run()["timing"];
    let rate = timing["setpoint_rate_hz"].as_f64().expect("timing.setpoint_rate_hz");
    assert!((20.0..=40.0).contains(&rate), "{timing}");
    assert!(timing["link_rtt_samples"].as_u64().unwrap() >= 3, "{timing}");
    // The median state is fresh (younger than stale_ms, 300 ms); how fresh is bench's.
    assert!(timing["state_age_ms"]["p50"].as_f64().unwrap() < 300.0, "{timing}");
}

#[test]
fn a_pilot_switching_out_of_offboard_stops_the_bridge_within_one_tick() {
    if !common::python_ready("bridge_failsafe::a_pilot_switching_out_of_offboard_stops_the_bridge_within_one_tick") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let rt = runtime();
    let cfg = config_with(dir.path(), "px4-sitl.toml", &[]);
    let mission = mission(dir.path(), 40.0, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, UDPIN_ANY_PORT, &out, &[], dir.path());
    let link = fly.link_addr(BIND_LIMIT);
    let pilot = common::PythonListener::start(
        "bridge_pilot.py",
        &["--listen", "udpin:127.0.0.1:0", "--delay", "6", "--watch", "3"],
    );
    let handle = spawn_sitl_with_gcs(&rt, link, (SocketAddr::from(([127, 0, 0, 1], 0)), pilot.addr));
    let pilot: serde_json::Value = serde_json::from_str(&pilot.finish()).expect("pilot JSON");
    let status = fly.wait_for(Duration::from_secs(20));
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(!status.success(), "{stderr}");
    let mode = handle.flight_mode();
    rt.block_on(handle.shutdown());
    assert_eq!(mode, "POSCTL", "the bridge switched the vehicle back or elsewhere");
    // The ground station never saw OFFBOARD again.
    let posctl = pilot["posctl"].as_u64().unwrap();
    assert!(
        pilot["modes_after"].as_array().unwrap().iter().all(|m| m.as_u64() == Some(posctl)),
        "{pilot}"
    );

    let logs = FlightLogs::load(&out);
    logs.assert_wire_invariants();
    let fs = logs.failsafes();
    assert!(fs.iter().any(|f| f.starts_with("control_lost") && f.contains("POSCTL")), "{fs:?}");
    // The first frame that told the bridge: CURRENT_MODE (asked for at the
    // control rate) or a HEARTBEAT.
    let told = logs
        .theirs()
        .find(|(_, f)| match &f.message {
            MavMessage::HEARTBEAT(h) => h.custom_mode == px4_mode(3, 0),
            MavMessage::CURRENT_MODE(c) => c.custom_mode == px4_mode(3, 0),
            _ => false,
        })
        .expect("a frame showing POSCTL")
        .0;
    let after: Vec<u64> = logs.setpoints().iter().map(|s| s.0).filter(|t| *t >= told).collect();
    println!("setpoints after the POSCTL frame: {after:?} (frame at {told})");
    // Counted in ticks, not wall-clock milliseconds: at most the one in flight.
    assert!(after.len() <= 1, "{} setpoints after the mode switch", after.len());
    let cmds = logs.commands();
    assert!(
        !cmds.iter().any(|c| c.0 >= told && c.1 == 176),
        "the bridge commanded a mode after the pilot took over: {cmds:?}"
    );
    // The mission was cut short and its log says so.
    assert!(logs.run()["duration_s"].as_f64().unwrap() < 40.0);
    assert!(stderr.contains("control lost"), "{stderr}");
}

#[test]
fn geofence_box_clamps_every_setpoint_and_the_vehicle_stays_inside() {
    let dir = tempfile::tempdir().unwrap();
    let rt = runtime();
    // The figure-eight spans x in [-1.65, 1.85]: a box of +-1 m in x cuts it.
    let cfg = config_with(
        dir.path(),
        "px4-sitl.toml",
        &[
            ("min = [-5.0, -5.0, -0.5]", "min = [-1.0, -5.0, -0.5]"),
            ("max = [5.0, 5.0, 4.0]", "max = [1.0, 5.0, 4.0]"),
        ],
    );
    let mission = mission(dir.path(), 20.0, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, UDPIN_ANY_PORT, &out, &[], dir.path());
    let handle = std::sync::Arc::new(spawn_sitl_in_process(&rt, AutopilotKind::Px4, fly.link_addr(BIND_LIMIT)));
    let start = handle.truth().pose;
    let mut worst = (f64::INFINITY, f64::NEG_INFINITY);
    let t0 = Instant::now();
    while fly.child.try_wait().unwrap().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(60), "the flight did not end");
        let x = handle.truth().pose[0] - start[0];
        worst = (worst.0.min(x), worst.1.max(x));
        // The sampling period of the true position (a wait on the flight's end).
        std::thread::sleep(Duration::from_millis(10));
    }
    let status = fly.wait_for(Duration::from_secs(1));
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(status.success(), "{stderr}");
    let h = std::sync::Arc::try_unwrap(handle).ok().expect("one handle");
    rt.block_on(h.shutdown());
    println!("true x stayed in [{:.3}, {:.3}] m (box +-1.0)", worst.0, worst.1);
    // Measurement noise and the loop's lag: 10 cm of margin.
    assert!(worst.0 > -1.1 && worst.1 < 1.1, "{worst:?}");
    assert!(worst.1 > 0.8, "the box was never approached: {worst:?}");

    let logs = FlightLogs::load(&out);
    logs.assert_wire_invariants();
    assert!(logs.failsafes().iter().any(|f| f.starts_with("geofence")), "{:?}", logs.failsafes());
    // Every setpoint: the newest state before it, coasting for brake_s, plus
    // the setpoint for lookahead_s, inside the box (x is east; NED vy is east).
    let pos = logs.positions();
    let vel = logs.velocities();
    let home_x = pos[0].1[0];
    let mut checked = 0;
    for (t, v) in logs.setpoints() {
        let Some(k) = pos.iter().rposition(|p| p.0 <= t) else { continue };
        let q = pos[k].1[0] - home_x + vel[k].1[0] * 0.6 + v[1] as f64 * 0.5;
        // Home is the first fix the bridge took, within the noise of this one.
        assert!((-1.0 - 0.05..=1.0 + 0.05).contains(&q), "setpoint at {t} predicts x = {q:.3}");
        checked += 1;
    }
    assert!(checked > 500, "{checked}");
}

#[test]
fn sigterm_sends_zero_velocity_holds_and_flushes_the_logs() {
    signal_sends_zero_velocity_holds_and_flushes_the_logs(libc::SIGTERM, "SIGTERM");
}

#[test]
fn sigint_sends_zero_velocity_holds_and_flushes_the_logs() {
    signal_sends_zero_velocity_holds_and_flushes_the_logs(libc::SIGINT, "SIGINT");
}

fn signal_sends_zero_velocity_holds_and_flushes_the_logs(signal: libc::c_int, name: &str) {
    let dir = tempfile::tempdir().unwrap();
    let rt = runtime();
    let cfg = config_with(dir.path(), "px4-sitl.toml", &[]);
    let mission = mission(dir.path(), 40.0, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, UDPIN_ANY_PORT, &out, &[], dir.path());
    let handle = spawn_sitl_in_process(&rt, AutopilotKind::Px4, fly.link_addr(BIND_LIMIT));
    wait_for_mission(dir.path(), Duration::from_secs(30));
    wait_mission_time(&out, 3.0, Duration::from_secs(30));
    let killed_at = now_us();
    // SAFETY: kill(2) on our own child's pid with a valid signal number.
    let r = unsafe { libc::kill(fly.pid() as libc::pid_t, signal) };
    assert_eq!(r, 0, "kill: {}", std::io::Error::last_os_error());
    let status = fly.wait_for(Duration::from_secs(10));
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(!status.success(), "{stderr}");
    assert!(
        status.code().is_some(),
        "the bridge died of the signal instead of handling it: {status}"
    );
    // The HOLD the bridge commanded last reaches the vehicle (or the test fails below).
    let _ = try_wait_until(Duration::from_secs(3), || handle.flight_mode() == "AUTO.LOITER");
    let mode = handle.flight_mode();
    let armed = handle.armed();
    rt.block_on(handle.shutdown());
    assert_eq!(mode, "AUTO.LOITER");
    assert!(armed, "HOLD keeps it flying");

    let logs = FlightLogs::load(&out);
    logs.assert_wire_invariants();
    assert!(
        logs.failsafes().iter().any(|f| f.starts_with(&format!("signal: {name}"))),
        "{:?}",
        logs.failsafes()
    );
    let hold = logs
        .commands()
        .iter()
        .find(|c| c.1 == 176 && c.2 == [129.0, 4.0, 3.0])
        .expect("HOLD after the signal")
        .0;
    assert!(hold > killed_at);
    let sp = logs.setpoints();
    let last_before_hold = sp.iter().rfind(|s| s.0 < hold).unwrap();
    assert_eq!(last_before_hold.1, [0.0; 4], "the last setpoint before HOLD is zero velocity");
    assert!(last_before_hold.0 > killed_at);
    // Logs flushed: every row of the 3 s flown is there, and the tlog reaches the ACK of HOLD.
    let t_last = logs.rows.last().unwrap().t;
    assert!(t_last > 2.5, "rows up to t = {t_last}");
    let csv = read(&out.join("log.csv"));
    assert_eq!(csv.lines().count() - 1, logs.rows.len(), "a partial row in log.csv");
    assert!(logs
        .theirs()
        .any(|(t, f)| *t > hold && matches!(&f.message, MavMessage::COMMAND_ACK(a) if a.command as u32 == 176)));
    assert!(out.join("xi.json").is_file());
}
