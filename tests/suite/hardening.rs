//! Issue 12, row by row: values that panicked or slipped through, a run
//! directory destroyed by a new start, a stranger on the udpin port steering
//! the setpoints, a pilot's mode switch seen a second late, colour codes in
//! files and OS errors said twice; plus what a SIGKILL costs the logs.
use crate::common;
use crate::support;

use ::mavlink::dialects::common::*;
use quadapt::sitl::AutopilotKind;
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use support::*;

/// The mode reaches the bridge in a frame streamed at the control rate, not
/// in the 1 Hz HEARTBEAT: well inside half of its period. (Milliseconds on a
/// shared machine's wall clock are not asserted; the setpoints after the
/// switch are counted in ticks.)
const MODE_SEEN_MS: f64 = 500.0;

fn wait_for_line(dir: &Path, needle: &str, limit: Duration) {
    wait_until(limit, needle, || {
        std::fs::read_to_string(dir.join("fly.stderr"))
            .map(|s| s.contains(needle))
            .unwrap_or(false)
    });
}

fn signal(p: &Proc, sig: i32) {
    // SAFETY: kill(2) on the pid of a child this test spawned and still owns.
    assert_eq!(unsafe { libc::kill(p.pid() as i32, sig) }, 0);
}

#[test]
fn values_that_panicked_or_slipped_through_are_refused_with_key_value_and_reason() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for (from, to, key) in [
        ("wait_timeout_s = 0.0", "wait_timeout_s = 1e20", "connection.wait_timeout_s"),
        (
            "in_progress_timeout_s = 5.0",
            "in_progress_timeout_s = 1e20",
            "connection.in_progress_timeout_s",
        ),
        ("landing_timeout_s = 30.0", "landing_timeout_s = 1e20", "flight.landing_timeout_s"),
        ("url = \"udpin:127.0.0.1:14540\"", "url = \"udpout:127.0.0.1:0\"", "port 0"),
        (
            "url = \"udpin:127.0.0.1:14540\"",
            "url = \"serial:/dev/ttyS0:fast\"",
            "\"fast\" is not a number",
        ),
        ("v_max_mps = 5.0", "v_max_mps = 1e300", "command.v_max_mps"),
        ("own_component_id = 191", "own_component_id = 0", "connection.own_component_id"),
        ("min = [-5.0, -5.0, -0.5]", "min = [1.0, 1.0, 0.5]", "must contain the start point"),
    ] {
        let cfg = config_with(d, "px4-sitl.toml", &[(from, to)]);
        let (code, err) = common::quadapt_stderr(&["check-config", cfg.to_str().unwrap()]);
        assert_eq!(code, Some(1), "check-config with {to}: {err}");
        assert!(err.contains(key) && !err.contains("panicked"), "{to}: {err}");
        // fly refuses it before it opens a socket (it used to panic after LAND).
        let (code, err) = common::quadapt_stderr(&["fly", "--config", cfg.to_str().unwrap(), "--duration", "2"]);
        assert_eq!(code, Some(1), "fly with {to}: {err}");
        assert!(err.contains(key), "{to}: {err}");
    }
    for (traj, what) in [
        ("kind = \"figure8\"\nomega = 1e6\n", "horizontal speed"),
        ("kind = \"figure8\"\nrho = 1e308\n", "speed"),
    ] {
        let m = d.join("m.toml");
        std::fs::write(&m, format!("duration_s = 10.0\n[trajectory]\n{traj}")).unwrap();
        let (code, err) = common::quadapt_stderr(&["check-config", m.to_str().unwrap()]);
        assert_eq!(code, Some(1), "{traj}: {err}");
        assert!(err.contains("trajectory") && err.contains(what), "{traj}: {err}");
    }
}

#[test]
fn sitl_duration_out_of_range_is_refused_at_once() {
    for bad in ["1e20", "-5", "nan", "inf", "0"] {
        let dir = tempfile::tempdir().unwrap();
        let err = std::fs::File::create(dir.path().join("fly.stderr")).unwrap();
        let child = Command::new(bin())
            .args(["sitl", "--gcs", "none", "--api", "udpout:127.0.0.1:9", "--api-bind", "127.0.0.1:0"])
            .arg(format!("--duration={bad}"))
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .unwrap();
        let mut p = Proc {
            child,
            name: "quadapt sitl",
            log: Some(dir.path().join("fly.stderr")),
        };
        // It used to panic (1e20) or run until interrupted (-5, nan).
        let status = p.wait_for(Duration::from_secs(10));
        let err = read(&dir.path().join("fly.stderr"));
        assert_eq!(status.code(), Some(1), "--duration {bad}: {err}");
        assert!(err.contains("--duration") && err.contains("86400"), "--duration {bad}: {err}");
    }
}

/// Fake files of an earlier flight, with their contents.
fn previous_run(dir: &Path) -> Vec<(std::path::PathBuf, Vec<u8>)> {
    std::fs::create_dir_all(dir).unwrap();
    let files = [
        ("log.csv", vec![b'1'; 144_000]),
        ("flight.tlog", vec![0xFD; 48_800]),
        ("summary.json", b"{\"runs\": []}\n".to_vec()),
        ("xi.json", b"{\"xi\":[0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8]}\n".to_vec()),
    ];
    files
        .into_iter()
        .map(|(name, bytes)| {
            let p = dir.join(name);
            std::fs::write(&p, &bytes).unwrap();
            (p, bytes)
        })
        .collect()
}

fn unchanged(files: &[(std::path::PathBuf, Vec<u8>)]) {
    for (p, bytes) in files {
        assert_eq!(&std::fs::read(p).unwrap(), bytes, "{} changed", p.display());
    }
}

#[test]
fn a_previous_run_is_never_destroyed_by_a_start_that_flies_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = config_with(d, "px4-sitl.toml", &[]);
    let mission = mission(d, 10.0, "land");
    let out = d.join("run");
    let files = previous_run(&out);
    let url = UDPIN_ANY_PORT;
    // 1. Without --overwrite: refused before anything is opened.
    let mut fly = fly_mission(&cfg, &mission, url, &out, &[], d);
    let status = fly.wait_for(Duration::from_secs(10));
    let err = read(&d.join("fly.stderr"));
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("holds a previous run") && err.contains("--overwrite"), "{err}");
    unchanged(&files);
    // 2. With --overwrite, Ctrl-C while waiting for the autopilot: nothing
    // was flown, so nothing is written and the old run stays. A stranger's
    // datagram meanwhile gives a WARN line, which in a file has no colour.
    let mut fly = fly_mission(&cfg, &mission, url, &out, &["--overwrite"], d);
    let link = fly.link_addr(BIND_LIMIT);
    wait_for_line(d, "waiting for the autopilot's HEARTBEAT", Duration::from_secs(10));
    let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
    stranger.send_to(b"hello, anyone?", link).unwrap();
    wait_for_line(d, "not from the autopilot", Duration::from_secs(5));
    signal(&fly, libc::SIGINT);
    fly.wait_for(Duration::from_secs(10));
    let err = read(&d.join("fly.stderr"));
    assert!(err.contains("WARN"), "{err}");
    assert!(!err.contains('\x1b'), "ANSI codes in a file:\n{err:?}");
    unchanged(&files);
    // 3. A fresh directory and the same: it is not even created.
    let fresh = d.join("fresh");
    let mut fly = fly_mission(&cfg, &mission, url, &fresh, &[], d);
    wait_for_line(d, "waiting for the autopilot's HEARTBEAT", Duration::from_secs(10));
    signal(&fly, libc::SIGINT);
    fly.wait_for(Duration::from_secs(10));
    assert!(!fresh.exists(), "{} created by a flight that flew nothing", fresh.display());
}

#[test]
fn a_bind_error_says_its_os_error_once() {
    let dir = tempfile::tempdir().unwrap();
    let taken = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let cfg = config_with(dir.path(), "px4-sitl.toml", &[]);
    let out = Command::new(bin())
        .args(["fly", "--config", cfg.to_str().unwrap(), "--out"])
        .arg(dir.path().join("run"))
        .args(["--connect", &format!("udpin:127.0.0.1:{port}")])
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.matches("(os error").count(), 1, "{err}");
    assert!(err.contains("bind UDP"), "{err}");
    assert!(!err.contains('\x1b'), "{err:?}");
}

/// Floods `target` from one socket with garbage and with valid MAVLink from
/// the wrong system and from the right system's wrong component, until
/// `stop`; counts what it sent and what came back to it.
fn stranger(target: SocketAddr, stop: Arc<AtomicBool>, sent: Arc<AtomicU64>, answered: Arc<AtomicU64>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        s.set_nonblocking(true).unwrap();
        let frame = |sys: u8, comp: u8, msg: MavMessage| {
            quadapt::codec::mavlink::encode(
                ::mavlink::MavlinkVersion::V2,
                ::mavlink::MavHeader {
                    sequence: 0,
                    system_id: sys as _,
                    component_id: comp,
                },
                &msg,
            )
        };
        let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            custom_mode: 6 << 16,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            ..Default::default()
        });
        let position = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            x: 50.0,
            z: -20.0,
            ..Default::default()
        });
        let datagrams = [
            b"\x00\x01garbage that is not MAVLink".to_vec(),
            frame(42, 1, heartbeat.clone()),
            frame(42, 1, position.clone()),
            frame(1, 7, heartbeat),
            frame(1, 7, position),
            vec![0xFD; 300],
        ];
        let mut buf = [0u8; 2048];
        let mut k = 0usize;
        while !stop.load(Ordering::Relaxed) {
            for _ in 0..8 {
                if s.send_to(&datagrams[k % datagrams.len()], target).is_ok() {
                    sent.fetch_add(1, Ordering::Relaxed);
                }
                k += 1;
            }
            while s.recv_from(&mut buf).is_ok() {
                answered.fetch_add(1, Ordering::Relaxed);
            }
            // The flood's pacing (8 datagrams every 2 ms), not a wait.
            std::thread::sleep(Duration::from_millis(2));
        }
    })
}

#[test]
fn a_flood_from_a_second_socket_never_steers_the_setpoints_away_from_the_autopilot() {
    let dir = tempfile::tempdir().unwrap();
    let rt = runtime();
    // The autopilot's system id configured: a stranger's HEARTBEAT claiming
    // to be an autopilot cannot win the first-heard discovery either.
    let cfg = config_with(dir.path(), "px4-sitl.toml", &[("# system_id = 1", "system_id = 1")]);
    let mission = mission(dir.path(), 8.0, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, UDPIN_ANY_PORT, &out, &[], dir.path());
    let link = fly.link_addr(BIND_LIMIT);
    wait_for_line(dir.path(), "waiting for the autopilot's HEARTBEAT", Duration::from_secs(10));
    // The stranger speaks first, and all through the flight.
    let (stop, sent, answered) = (
        Arc::new(AtomicBool::new(false)),
        Arc::new(AtomicU64::new(0)),
        Arc::new(AtomicU64::new(0)),
    );
    let flood = stranger(link, stop.clone(), sent.clone(), answered.clone());
    wait_for_line(dir.path(), "not from the autopilot", Duration::from_secs(10));
    let handle = spawn_sitl_in_process(&rt, AutopilotKind::Px4, link);
    let status = fly.wait_for(Duration::from_secs(60));
    stop.store(true, Ordering::Relaxed);
    flood.join().unwrap();
    let stats = handle.stats();
    rt.block_on(handle.shutdown());
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(status.success(), "the flight failed under the flood:\n{stderr}");
    let sent = sent.load(Ordering::Relaxed);
    let answered = answered.load(Ordering::Relaxed);
    println!(
        "flood: {sent} datagrams from the stranger, {answered} answered; the SITL accepted {} setpoints",
        stats.vehicle.setpoints_accepted
    );
    assert!(sent > 3000, "the flood was too thin to tell: {sent}");
    assert_eq!(answered, 0, "the bridge sent {answered} datagrams to the stranger");
    let logs = FlightLogs::load(&out);
    let ours = logs.setpoints().len() as u64;
    // Every setpoint written reached the autopilot (loopback loses none).
    assert!(
        stats.vehicle.setpoints_accepted + stats.vehicle.setpoints_wrong_mode + stats.vehicle.setpoints_invalid >= ours * 99 / 100,
        "{ours} setpoints sent, {:?} at the SITL",
        stats.vehicle
    );
    assert!(
        stderr.contains("not from the autopilot"),
        "the stranger was not reported:\n{stderr}"
    );
}

/// A ground station's mode switch, made inside the SITL: the setpoints
/// after it, the delay of the last one, and when the bridge first read a
/// frame showing the new mode.
fn setpoints_after_a_mode_switch(flavour: AutopilotKind, config: &str, mode: &str) -> (usize, f64, f64) {
    let dir = tempfile::tempdir().unwrap();
    let rt = runtime();
    let cfg = config_with(dir.path(), config, &[]);
    let mission = mission(dir.path(), 30.0, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, UDPIN_ANY_PORT, &out, &[], dir.path());
    let handle = spawn_sitl_in_process(&rt, flavour, fly.link_addr(BIND_LIMIT));
    wait_for_line(dir.path(), "mission figure8", Duration::from_secs(60));
    wait_mission_time(&out, 3.0, Duration::from_secs(30));
    let switched = quadapt::log::tlog::unix_micros_now();
    assert!(rt.block_on(handle.set_mode_external(mode)), "{mode} refused");
    let status = fly.wait_for(Duration::from_secs(20));
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(!status.success(), "{stderr}");
    let now_mode = handle.flight_mode();
    rt.block_on(handle.shutdown());
    assert_eq!(now_mode, mode, "the bridge took the vehicle back");
    let logs = FlightLogs::load(&out);
    logs.assert_wire_invariants();
    assert!(
        logs.failsafes().iter().any(|f| f.starts_with("control_lost")),
        "{:?}",
        logs.failsafes()
    );
    let after: Vec<u64> = logs.setpoints().iter().map(|s| s.0).filter(|t| *t >= switched).collect();
    let delay_ms = after.last().map_or(0.0, |t| ms(t - switched));
    let before = logs
        .theirs()
        .filter(|(t, _)| *t < switched)
        .filter_map(|(_, f)| mode_of(&f.message))
        .last();
    let seen = logs
        .theirs()
        .filter(|(t, _)| *t >= switched)
        .find(|(_, f)| mode_of(&f.message).is_some_and(|m| Some(m) != before))
        .expect("a frame with the new mode")
        .0;
    (after.len(), delay_ms, ms(seen - switched))
}

fn mode_of(m: &MavMessage) -> Option<u32> {
    match m {
        MavMessage::HEARTBEAT(h) => Some(h.custom_mode),
        MavMessage::CURRENT_MODE(c) => Some(c.custom_mode),
        _ => None,
    }
}

#[test]
fn a_mode_switch_stops_the_setpoints_within_a_tick_on_px4() {
    let (n, delay, seen) = setpoints_after_a_mode_switch(AutopilotKind::Px4, "px4-sitl.toml", "POSCTL");
    println!("PX4 (CURRENT_MODE at the control rate): mode seen {seen:.1} ms after the switch; {n} setpoints after it, the last at {delay:.1} ms");
    assert!(
        seen <= MODE_SEEN_MS,
        "the new mode reached the bridge {seen:.1} ms after the switch"
    );
    assert!(n <= 2, "{n} setpoints, the last {delay:.1} ms after the switch");
}

#[test]
fn a_mode_switch_stops_the_setpoints_within_a_tick_on_ardupilot() {
    let (n, delay, seen) = setpoints_after_a_mode_switch(AutopilotKind::ArduPilot, "ardupilot-sitl.toml", "LOITER");
    println!("ArduPilot (HEARTBEAT at the control rate): mode seen {seen:.1} ms after the switch; {n} setpoints after it, the last at {delay:.1} ms");
    assert!(
        seen <= MODE_SEEN_MS,
        "the new mode reached the bridge {seen:.1} ms after the switch"
    );
    assert!(n <= 2, "{n} setpoints, the last {delay:.1} ms after the switch");
}

#[test]
fn sigkill_loses_at_most_the_flush_interval_of_the_logs() {
    let dir = tempfile::tempdir().unwrap();
    let rt = runtime();
    let cfg = config_with(dir.path(), "px4-sitl.toml", &[]);
    let mission = mission(dir.path(), 30.0, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, UDPIN_ANY_PORT, &out, &[], dir.path());
    let handle = spawn_sitl_in_process(&rt, AutopilotKind::Px4, fly.link_addr(BIND_LIMIT));
    wait_for_line(dir.path(), "mission figure8", Duration::from_secs(60));
    let mission_seen = Instant::now();
    // The kill's moment is the test's subject: a wall-clock instant in the
    // flight, off the log's write-out boundaries, measured against the rows
    // on disk.
    std::thread::sleep(Duration::from_millis(4300));
    let killed_us = quadapt::log::tlog::unix_micros_now();
    let flown = mission_seen.elapsed().as_secs_f64();
    signal(&fly, libc::SIGKILL);
    fly.wait_for(Duration::from_secs(5));
    rt.block_on(handle.shutdown());
    // Complete rows of log.csv (a torn last line is the crash's, not a row).
    let csv = read(&out.join("log.csv"));
    let last_t = csv
        .lines()
        .skip(1)
        .filter(|l| l.split(',').count() > 20)
        .filter_map(|l| l.split(',').next()?.parse::<f64>().ok())
        .last()
        .expect("rows flushed before the kill");
    let tlog = quadapt::log::tlog::read_tlog(&out.join("flight.tlog")).expect("the tlog reads up to its torn end");
    let last_frame_us = tlog.last().expect("frames").0;
    let csv_lost = flown - last_t;
    let tlog_lost = (killed_us - last_frame_us) as f64 / 1e6;
    let flush = quadapt::bridge::FLUSH_INTERVAL.as_secs_f64();
    println!(
        "SIGKILL after {flown:.2} s of mission: log.csv lost {csv_lost:.3} s, flight.tlog lost {tlog_lost:.3} s (flush every {flush} s)"
    );
    // The stderr poll that timed the mission start is 20 ms coarse.
    assert!(csv_lost <= flush + 0.1, "log.csv lost {csv_lost:.3} s");
    assert!(tlog_lost <= flush + 0.1, "flight.tlog lost {tlog_lost:.3} s");
    // No summary or xi.json from a killed flight: only what was flushed.
    assert!(!out.join("xi.json").exists());
}
