//! config/ardrone.toml flown against the AR.Drone emulator.
//!
//! On the simulated clock, the emulator and the bridge in this process
//! over loopback (what a flight does, not when): the figure-eight
//! (adaptive, omega = 1, 30 s) tracks as the offline `sim` of the same
//! profile does; without a pose stream the bridge dead-reckons and its
//! drift is measured; `quadapt demo --vehicle ardrone`.
//!
//! In real time, `quadapt fly` against `quadapt sitl --vehicle ardrone
//! --mocap ...`, both real processes: a 2 s cut of the pose stream makes the
//! bridge hover, then land or (with a longer `hold_after_s`) resume the
//! mission; a second SIGINT cuts the motors.
//!
//! Measured on this machine: rms |e| over t in [15, 30] s = 0.402 m flown
//! on the simulated clock (0.403-0.409 m in real time) against 0.407 m offline (the sim starts on the ground 2.2 m from the
//! reference, the flight at the start pose: the first half differs).
use crate::common;
use crate::support;

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;
use support::*;

const MISSION_S: f64 = 30.0;
/// The window compared with the sim: after both transients.
const FROM_S: f64 = 15.0;

/// The emulator with its pose stream sent to `mocap`; returns it and its AT
/// and navdata addresses (its first stdout line).
fn emulator(mocap: SocketAddr, dir: &Path) -> (Proc, SocketAddr, SocketAddr) {
    let (p, at, navdata, _) = emulator_with(mocap, dir, &[]);
    (p, at, navdata)
}

/// [`emulator`] with `extra` arguments; also returns the rest of its stdout.
fn emulator_with(mocap: SocketAddr, dir: &Path, extra: &[&str]) -> (Proc, SocketAddr, SocketAddr, BufReader<std::process::ChildStdout>) {
    let log = std::fs::File::create(dir.join("sitl.stderr")).unwrap();
    let mocap = format!("udpout:{mocap}");
    let args = [&common::ARDRONE_EMULATOR[..], &["--mocap", &mocap, "--duration", "150"], extra].concat();
    let p = common::spawn_sitl(&args, Stdio::from(log));
    let (at, navdata) = (p.addr("at="), p.addr("navdata="));
    let common::SitlProcess { child, stdout, .. } = p;
    let p = Proc {
        child,
        name: "quadapt sitl --vehicle ardrone",
        log: Some(dir.join("sitl.stderr")),
    };
    (p, at, navdata, stdout)
}

/// config/ardrone.toml pointed at the emulator, the pose stream on a port
/// the OS chooses (the test reads it back from `link bound on`).
fn config(dir: &Path, at: SocketAddr, navdata: SocketAddr, hold_after_s: &str) -> PathBuf {
    let [url, pose] = common::ardrone_loopback_edits(at.port(), navdata.port(), "udpin:127.0.0.1:0");
    config_with(
        dir,
        "ardrone.toml",
        &[
            (url.0, &url.1),
            (pose.0, &pose.1),
            ("wait_timeout_s = 0.0", "wait_timeout_s = 20.0"),
            ("hold_after_s = 1.5", &format!("hold_after_s = {hold_after_s}")),
        ],
    )
}

fn fly(cfg: &Path, dir: &Path) -> Proc {
    let mission = mission(dir, MISSION_S, "land");
    let out = dir.join("run");
    fly_process(
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--mission",
            mission.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--case",
            "adaptive",
        ],
        dir,
    )
}

/// rms |e| of `quadapt sim` on sitl/ardrone2.toml with the flight's
/// controller (adaptation from t = 0, as config/ardrone.toml has it) over
/// the same window; and of the profile as shipped (adaptation switched on
/// at 37.64 s as in the paper's flight, so never within 30 s).
fn sim_rms(dir: &Path) -> (f64, f64) {
    let shipped = read(&root().join("sitl/ardrone2.toml"));
    let from_start = shipped.replace("enable_after_s = 37.64", "enable_after_s = 0.0");
    assert_ne!(shipped, from_start, "sitl/ardrone2.toml no longer sets enable_after_s = 37.64");
    let mut rms = Vec::new();
    for (name, text) in [("from_start", from_start), ("shipped", shipped)] {
        let scenario = dir.join(format!("ardrone2-{name}.toml"));
        std::fs::write(&scenario, text).unwrap();
        let out = dir.join(format!("sim-{name}"));
        let st = Command::new(bin())
            .args([
                "sim",
                "--scenario",
                scenario.to_str().unwrap(),
                "--case",
                "adaptive",
                "--omega",
                "1",
            ])
            .args(["--duration", &MISSION_S.to_string(), "--no-plots", "--out", out.to_str().unwrap()])
            .stdout(Stdio::null())
            .status()
            .unwrap();
        assert!(st.success());
        let rows = quadapt::log::read_csv(&out.join("adaptive_w1/log.csv")).unwrap();
        let e: Vec<f64> = rows.iter().filter(|r| r.t >= FROM_S).map(|r| r.e).collect();
        rms.push((e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt());
    }
    (rms[0], rms[1])
}

/// What an in-process flight left: the bridge's report, its status lines,
/// the emulator's counters at the end.
struct InProcess {
    report: quadapt::bridge::FlightReport,
    said: String,
    emulator: quadapt::sitl::ardrone::ArDroneStats,
}

impl InProcess {
    /// The mission completed, and the status lines said each of `needles`.
    fn assert_completed_saying(&self, needles: &[&str]) {
        let said = &self.said;
        assert!(
            matches!(self.report.outcome, quadapt::bridge::Outcome::Completed),
            "{:?}: {said}",
            self.report.outcome
        );
        for needle in needles {
            assert!(said.contains(needle), "{needle}: {said}");
        }
    }
}

/// config/ardrone.toml (the 30 s figure-eight, then land) against the
/// emulator, both in this process on the simulated clock. With `pose` the
/// emulator serves its motion-capture stream and the bridge dials it
/// (`pose_url = "udpout:..."`: its HEARTBEAT names where to send); without,
/// the config has no `pose_url` and the bridge dead-reckons.
fn fly_in_process(dir: &Path, pose: bool) -> InProcess {
    use quadapt::bridge::{Bridge, FlightOptions, SayFn};
    use quadapt::config::companion::CompanionConfig;
    use quadapt::mission::Mission;
    use quadapt::sitl::ardrone::{self, ArDroneOptions, MocapStream};
    use std::sync::{Arc, Mutex};
    let profile = quadapt::config::load_profile(&root().join("sitl/ardrone2.toml")).unwrap();
    let shipped = read(&root().join("config/ardrone.toml"));
    let mission = Mission::load(&mission(dir, MISSION_S, "land")).unwrap();
    let said = Arc::new(Mutex::new(String::new()));
    let say: SayFn = {
        let said = said.clone();
        Arc::new(move |line: &str| {
            let mut s = said.lock().unwrap();
            s.push_str(line);
            s.push('\n');
        })
    };
    let out = dir.join("run");
    let (report, emulator) = quadapt::clock::ClockKind::Simulated
        .block_on(async move {
            let mut opts = ArDroneOptions::loopback(profile);
            if pose {
                opts.mocap = Some(MocapStream::Serve(SocketAddr::from(([127, 0, 0, 1], 0))));
            }
            let emu = ardrone::spawn(opts).await.expect("the emulator starts");
            let pose_url = emu.mocap_local_addr().map(|a| format!("udpout:{a}"));
            let [url, pose_edit] = common::ardrone_loopback_edits(
                emu.at_local_addr().port(),
                emu.navdata_local_addr().port(),
                pose_url.as_deref().unwrap_or(""),
            );
            let mut text = shipped.replacen(url.0, &url.1, 1);
            text = match &pose_url {
                Some(_) => text.replacen(pose_edit.0, &pose_edit.1, 1),
                None => text.replacen(pose_edit.0, "", 1),
            };
            assert_ne!(text, shipped, "config/ardrone.toml changed its keys");
            let cfg = CompanionConfig::parse(&text, Path::new("ardrone.toml")).unwrap_or_else(|e| panic!("{e}"));
            let bridge = Bridge::connect(cfg, &out, false).await.expect("the bridge connects");
            let report = bridge
                .fly(
                    mission,
                    FlightOptions {
                        say: Some(say),
                        ..Default::default()
                    },
                )
                .await
                .expect("the flight runs");
            // The landing finishes on the emulator's side (simulated time).
            let t0 = tokio::time::Instant::now();
            while emu.stats().phase != quadapt::sitl::ardrone::Phase::Landed {
                assert!(
                    t0.elapsed() < Duration::from_secs(20),
                    "the emulated drone did not land: {:?}",
                    emu.stats()
                );
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            let stats = emu.stats();
            emu.shutdown().await;
            (report, stats)
        })
        .expect("a simulated-clock runtime");
    let said = said.lock().unwrap().clone();
    InProcess { report, said, emulator }
}

#[test]
fn figure_eight_tracks_as_the_offline_sim() {
    let dir = tempfile::tempdir().unwrap();
    let flight = fly_in_process(dir.path(), true);
    flight.assert_completed_saying(&["flat trim", "hovering", "mission figure8", "mission complete", "landed"]);
    let logs = FlightLogs::load(&dir.path().join("run"));
    assert_eq!(logs.failsafes(), Vec::<String>::new());
    // One state per pose at 30 Hz: the mission steps at the pose rate.
    let rows = logs.rows.len() as f64;
    assert!(rows > 0.8 * MISSION_S * 30.0 && rows < 1.1 * MISSION_S * 30.0, "{rows} rows");
    let flown = logs.rms_from(FROM_S);
    let (offline, shipped) = sim_rms(dir.path());
    eprintln!(
        "rms |e| over t >= {FROM_S} s: flown {flown:.3} m, offline sim {offline:.3} m (profile as shipped, no adaptation before 37.64 s: {shipped:.3} m)"
    );
    assert!(
        (flown - offline).abs() <= 0.25 * offline,
        "flown {flown:.3} m vs offline {offline:.3} m: more than 25 % apart"
    );
    // The emulator's own account: every AT command taken, landed.
    let fe = flight.emulator.frontend;
    assert!(fe.commands > 1000 && fe.rejected == 0, "{fe:?}");
    assert_eq!(
        flight.emulator.phase,
        quadapt::sitl::ardrone::Phase::Landed,
        "{:?}",
        flight.emulator
    );
}

/// The pose stream cut for 2 s, 6 s into the mission, through a relay.
fn fly_with_a_cut(hold_after_s: &str) -> (tempfile::TempDir, std::process::ExitStatus, String) {
    let dir = tempfile::tempdir().unwrap();
    let relay = Relay::start_unrouted();
    let (_sitl, at, navdata) = emulator(relay.vehicle_side, dir.path());
    let cfg = config(dir.path(), at, navdata, hold_after_s);
    let mut bridge = fly(&cfg, dir.path());
    relay.route_to(bridge.link_addr(BIND_LIMIT));
    let stderr_path = dir.path().join("fly.stderr");
    wait_until(Duration::from_secs(60), "the mission to start", || {
        std::fs::read_to_string(&stderr_path)
            .unwrap_or_default()
            .contains("mission figure8")
    });
    wait_mission_time(&dir.path().join("run"), 6.0, Duration::from_secs(30));
    relay.blackout.store(true, std::sync::atomic::Ordering::Relaxed);
    // The cut's length is the test's subject: 2 s without a pose.
    std::thread::sleep(Duration::from_secs(2));
    relay.blackout.store(false, std::sync::atomic::Ordering::Relaxed);
    assert!(
        relay.dropped.load(std::sync::atomic::Ordering::Relaxed) >= 45,
        "the cut dropped too few poses"
    );
    let st = bridge.wait_for(Duration::from_secs(120));
    let stderr = read(&stderr_path);
    (dir, st, stderr)
}

#[test]
fn a_pose_cut_hovers_then_lands() {
    let (dir, st, stderr) = fly_with_a_cut("1.5");
    assert!(!st.success(), "{stderr}");
    assert!(stderr.contains("flight aborted: telemetry stale"), "{stderr}");
    assert!(
        stderr.contains("telemetry lost: commanding land") && stderr.contains("landed"),
        "{stderr}"
    );
    let logs = FlightLogs::load(&dir.path().join("run"));
    let f = logs.failsafes();
    assert!(f.iter().any(|s| s.starts_with("telemetry_stale")), "{f:?}");
    assert!(f.iter().any(|s| s.starts_with("stale_land")), "{f:?}");
    // The mission stopped within the cut: nothing logged after it.
    let last = logs.rows.last().map_or(0.0, |r| r.t);
    assert!(last > 5.0 && last < 9.0, "last mission row at {last:.2} s");
}

#[test]
fn a_pose_cut_shorter_than_hold_after_resumes_the_mission() {
    let (dir, st, stderr) = fly_with_a_cut("3.0");
    assert!(st.success(), "{stderr}");
    assert!(stderr.contains("mission complete"), "{stderr}");
    let logs = FlightLogs::load(&dir.path().join("run"));
    let f = logs.failsafes();
    assert_eq!(f.len(), 1, "{f:?}");
    assert!(f[0].starts_with("telemetry_stale"), "{f:?}");
    // Steps stopped during the cut and came back after it.
    let gap = logs.rows.windows(2).map(|w| w[1].t - w[0].t).fold(0.0f64, f64::max);
    assert!((1.5..3.0).contains(&gap), "longest gap between mission rows {gap:.2} s");
    assert!(logs.rows.last().unwrap().t > MISSION_S - 1.0);
}

/// `quadapt demo --vehicle ardrone`: the emulator and the bridge in one
/// process, the profile's own controller, the flight beside its offline
/// twin; on the simulated clock (what it flies, not when), with the pose
/// stream served by the emulator and dialled by the bridge.
#[test]
fn demo_flies_the_emulator_beside_its_offline_twin() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let run = Command::new(bin())
        .args([
            "demo",
            "--vehicle",
            "ardrone",
            "--clock",
            "simulated",
            "--duration",
            "20",
            "--no-plots",
            "--out",
            out.to_str().unwrap(),
        ])
        .current_dir(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stdout}\n{stderr}");
    for needle in [
        "AR.Drone 2.0 emulator",
        "offline sim",
        "xi_true",
        "failsafes: none",
        "simulated clock",
    ] {
        assert!(stdout.contains(needle), "{needle}: {stdout}");
    }
    let summary: serde_json::Value = serde_json::from_str(&read(&out.join("summary.json"))).unwrap();
    assert_eq!(summary["runs"].as_array().unwrap().len(), 2);
    let sim_dir = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.file_name().unwrap().to_string_lossy().starts_with("sim-"))
        .expect("the offline twin's directory");
    let rms = |p: &Path| {
        let rows = quadapt::log::read_csv(&p.join("log.csv")).unwrap();
        let e: Vec<f64> = rows.iter().filter(|r| r.t >= 10.0).map(|r| r.e).collect();
        (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
    };
    let (flown, offline) = (rms(&out), rms(&sim_dir));
    eprintln!("demo: rms |e| over t >= 10 s flown {flown:.3} m, offline {offline:.3} m");
    assert!(
        (flown - offline).abs() <= 0.25 * offline,
        "flown {flown:.3} m vs offline {offline:.3} m"
    );
}

fn interrupt(pid: u32) {
    let st = Command::new("kill").args(["-INT", &pid.to_string()]).status().unwrap();
    assert!(st.success());
}

/// SIGINT: hover, then land; a second SIGINT while landing: the emergency
/// bit, and the emulated drone's motors stop.
#[test]
fn a_second_sigint_cuts_the_motors() {
    let dir = tempfile::tempdir().unwrap();
    let relay = Relay::start_unrouted();
    let (mut sitl, at, navdata, mut sitl_out) = emulator_with(relay.vehicle_side, dir.path(), &["--json"]);
    let cfg = config(dir.path(), at, navdata, "1.5");
    let mut bridge = fly(&cfg, dir.path());
    relay.route_to(bridge.link_addr(BIND_LIMIT));
    let stderr_path = dir.path().join("fly.stderr");
    wait_until(Duration::from_secs(60), "the mission to start", || {
        std::fs::read_to_string(&stderr_path)
            .unwrap_or_default()
            .contains("mission figure8")
    });
    wait_mission_time(&dir.path().join("run"), 2.0, Duration::from_secs(30));
    interrupt(bridge.pid());
    wait_until(Duration::from_secs(5), "the first SIGINT's land", || {
        std::fs::read_to_string(&stderr_path)
            .unwrap_or_default()
            .contains("SIGINT: zero velocity, commanding land")
    });
    interrupt(bridge.pid());
    let st = bridge.wait_for(Duration::from_secs(30));
    let stderr = read(&stderr_path);
    assert!(!st.success(), "{stderr}");
    assert!(stderr.contains("second SIGINT: emergency"), "{stderr}");
    let logs = FlightLogs::load(&dir.path().join("run"));
    let f = logs.failsafes();
    assert!(f.iter().any(|s| s == "signal: second SIGINT; emergency"), "{f:?}");
    // The emulator's own account: motors cut.
    interrupt(sitl.pid());
    sitl.wait_for(Duration::from_secs(10));
    let mut json = String::new();
    sitl_out.read_line(&mut json).unwrap();
    let stats: serde_json::Value = serde_json::from_str(&json).unwrap_or_else(|e| panic!("{e}: {json:?}"));
    assert_eq!(stats["phase"], "Emergency", "{stats}");
}

/// Without a pose stream the bridge dead-reckons from navdata: it flies the
/// figure-eight and lands, and its drift is measured against the emulator's
/// true pose.
#[test]
fn without_a_pose_stream_it_dead_reckons_and_the_drift_is_measured() {
    let dir = tempfile::tempdir().unwrap();
    let flight = fly_in_process(dir.path(), false);
    flight.assert_completed_saying(&["dead-reckoned from navdata", "mission complete", "landed"]);
    // No MAVLink flows without a pose stream, so no flight.tlog is written.
    let run = dir.path().join("run");
    assert!(!run.join("flight.tlog").exists());
    let logs = FlightLogs {
        summary: serde_json::from_str(&read(&run.join("summary.json"))).unwrap(),
        rows: quadapt::log::read_csv(&run.join("log.csv")).unwrap(),
        tlog: Vec::new(),
    };
    assert_eq!(logs.failsafes(), Vec::<String>::new());
    // Landed in place: the last estimate against where the drone really is
    // (the emulator's true pose, in the paper's frame).
    let truth = flight.emulator.pose;
    let last = logs.rows.last().expect("mission rows");
    let drift = ((last.pose[0] - truth[0]).powi(2) + (last.pose[1] - truth[1]).powi(2)).sqrt();
    let flown = logs.rms_from(FROM_S);
    eprintln!(
        "dead reckoning: horizontal drift {drift:.3} m after {:.0} s of mission (rms |e| of the estimate {flown:.3} m)",
        last.t
    );
    assert!(drift.is_finite() && drift < 1.0, "drift {drift:.3} m");
    assert_eq!(
        flight.emulator.phase,
        quadapt::sitl::ardrone::Phase::Landed,
        "{:?}",
        flight.emulator
    );
}
