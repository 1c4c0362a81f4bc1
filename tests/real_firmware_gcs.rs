//! MAVSDK flies real PX4 (SIH) through the companion's router, as a new
//! user would (issue 29, item 0): `quadapt fly` with the shipped
//! `config/px4-sitl.toml`, one `[[gcs]] udpin` endpoint and no other key
//! (no signing, the default `ground.allowed_system_ids`), waiting for a
//! start; MAVSDK-Python (system id 245) connects to that endpoint and
//! connects, checks health, arms, takes off, flies offboard velocity, holds
//! and lands (tests/python/sitl_mavsdk.py). One flight, in real time: about
//! a minute of wall time here.
//!
//! And ArduPilot's compass calibration through the router to real
//! ArduCopter SITL (issue 29, item 7): a pymavlink ground station in the
//! ardupilotmega dialect sends MAV_CMD_DO_START_MAG_CAL (42424, outside the
//! common dialect the bridge decodes) through `quadapt fly`'s `[[gcs]]`
//! endpoint and receives ArduCopter's COMMAND_ACK and its MAG_CAL_PROGRESS
//! frames back through the router, then cancels (MAV_CMD_DO_CANCEL_MAG_CAL)
//! and receives that ACK (tests/python/gcs_magcal.py).
//!
//! Without the firmware or the Python environment the tests fail in CI and
//! say SKIPPED elsewhere.

#[path = "common/bridge.rs"]
mod bridge;
mod common;

use common::firmware::{self, start_arducopter, start_px4, Firmware};
use std::io::Write;
use std::process::Command;
use std::time::Duration;

/// One MAVSDK flight of a new PX4 SIH through a new `quadapt fly`.
struct MavsdkFlight {
    flown: std::process::Output,
    fly_log: String,
    px4_console: String,
    px4_running: bool,
}

impl MavsdkFlight {
    /// PX4 SIH's own simulated sensors timed out (the firmware's console):
    /// the simulator failed under the flight, not the path under test.
    fn simulator_lost_its_sensors(&self) -> bool {
        !self.flown.status.success() && self.px4_console.contains("No valid data from")
    }
}

fn fly_mavsdk(d: &std::path::Path) -> MavsdkFlight {
    let mut px4 = start_px4("mavsdk-router");
    let cfg = bridge::config_with(
        d,
        "px4-sitl.toml",
        &[(
            "url = \"udpin:127.0.0.1:14540\"",
            &format!("url = \"{}\"", firmware::px4_bridge_url(px4.instance)),
        )],
    );
    let mut text = std::fs::read_to_string(&cfg).unwrap();
    text.push_str("\n[[gcs]]\nurl = \"udpin:127.0.0.1:0\"\n");
    std::fs::write(&cfg, text).unwrap();
    let out = d.join("runs");
    let mut fly = bridge::fly_process(&["--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()], d);
    let endpoint = bridge::gcs_endpoint_addr(d);
    let flown = Command::new(common::python())
        .arg(common::root().join("tests/python/sitl_mavsdk.py"))
        // The velocity checks are MAVSDK's offboard and hold reaching the
        // vehicle. The mean is of PX4's own velocity over the window, not
        // distance over wall time (PX4 SIH's lockstep runs below real time
        // on a loaded machine). Real PX4 flies 0.82-0.86, 0.40-0.43 m/s of
        // 1.0, 0.5 over the window (its velocity loop still converging), brakes to a
        // stop in HOLD within 0.9-1.3 s, then creeps back at up to 0.68 m/s
        // as its estimator moves the held position on; it drifts 0.4 m in
        // altitude meanwhile. The emulator does none of this.
        .args(["--connect", &endpoint.to_string(), "--vehicle", "px4"])
        .args(["--tolerance", "0.3", "--hold-s", "8", "--hold-creep", "1.0", "--alt-tol", "0.8"])
        .output()
        .expect("run MAVSDK");
    let _ = fly.child.kill();
    let _ = fly.child.wait();
    MavsdkFlight {
        flown,
        fly_log: bridge::read(&d.join("fly.stderr")),
        px4_console: px4.console_text(),
        px4_running: px4.is_running(),
    }
}

#[test]
fn mavsdk_flies_px4_sih_through_the_router_with_the_shipped_config() {
    if !firmware::available(Firmware::Px4, "real_firmware_gcs::mavsdk") || !common::python_ready("real_firmware_gcs::mavsdk") {
        return;
    }
    let first = tempfile::tempdir().unwrap();
    let mut f = fly_mavsdk(first.path());
    // In a fresh-clone run of the whole suite (never in 20 runs of this
    // binary alone, nor in the same clone afterwards, nor after the frames
    // binary) SIH's GPS, baro,
    // magnetometer and battery all timed out a second after arming ("No
    // valid data from Baro 0", "GNSS fix lost", PX4's blind-land failsafe)
    // while its IMU went on, and the take-off never reached 2.5 m. That is
    // the simulator failing under the test: fly once more on a new PX4
    // instance, and say so. Any other failure fails the test.
    if f.simulator_lost_its_sensors() {
        // Straight to the terminal, so that a passing run's log shows it
        // too (the harness captures only the print macros).
        let _ = writeln!(
            std::io::stderr(),
            "\n!!!!! PX4 SIH lost its simulated sensors during the MAVSDK flight; flying again on a new instance.\n--- PX4 console\n{}",
            f.px4_console
        );
        let retry = tempfile::tempdir().unwrap();
        f = fly_mavsdk(retry.path());
    }
    assert!(f.px4_running, "PX4 exited:\n{}", f.px4_console);
    assert!(
        f.flown.status.success(),
        "MAVSDK through the router:\n{}\n{}\n--- fly\n{}\n--- PX4 console\n{}",
        String::from_utf8_lossy(&f.flown.stdout),
        String::from_utf8_lossy(&f.flown.stderr),
        f.fly_log,
        f.px4_console
    );
    assert!(
        !f.fly_log.contains("allowed_system_ids"),
        "the router refused MAVSDK's frames:\n{}",
        f.fly_log
    );
    // The script checks its own bounds; the log keeps what it measured.
    let measured: serde_json::Value = serde_json::from_slice(&f.flown.stdout).expect("JSON from the MAVSDK script");
    eprintln!("MAVSDK through the router measured: {measured}");
}

#[test]
fn arducopter_compass_calibration_passes_through_the_router() {
    if !firmware::available(Firmware::ArduPilot, "real_firmware_gcs::magcal") || !common::python_ready("real_firmware_gcs::magcal") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = bridge::config_with(
        d,
        "ardupilot-sitl.toml",
        &[("url = \"udpin:127.0.0.1:14550\"", &format!("url = \"{}\"", bridge::UDPIN_ANY_PORT))],
    );
    let mut text = std::fs::read_to_string(&cfg).unwrap();
    text.push_str("\n[[gcs]]\nurl = \"udpin:127.0.0.1:0\"\n");
    std::fs::write(&cfg, text).unwrap();
    let out = d.join("runs");
    // Waiting for a start command: the vehicle stays disarmed on the ground,
    // where ArduPilot calibrates.
    let mut fly = bridge::fly_process(&["--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()], d);
    let mut ap = start_arducopter("magcal", fly.link_addr(Duration::from_secs(20)));
    let endpoint = bridge::gcs_endpoint_addr(d);
    let py = Command::new(common::python())
        .arg(common::root().join("tests/python/gcs_magcal.py"))
        .args(["--connect", &format!("udpout:{endpoint}"), "--watch-s", "8"])
        .output()
        .expect("run the pymavlink ground station");
    let _ = fly.child.kill();
    let _ = fly.child.wait();
    let fly_log = bridge::read(&d.join("fly.stderr"));
    let console = ap.console_text();
    assert!(ap.is_running(), "ArduCopter exited:\n{console}");
    let r = bridge::python_json(&py, &fly_log);
    assert_eq!(
        r["autopilot_heartbeat"], true,
        "no ArduCopter HEARTBEAT through the router: {r}\n{fly_log}"
    );
    assert_eq!(r["autopilot_type"], 3, "MAV_AUTOPILOT_ARDUPILOTMEGA: {r}");
    // MAV_RESULT_ACCEPTED (0) for the start, from ArduCopter itself (after
    // FAILED answers while its sensors come up, each one back through the router).
    let acks = r["start_acks"].as_array().unwrap();
    assert_eq!(
        acks.last(),
        Some(&serde_json::json!(0)),
        "DO_START_MAG_CAL through the router: {r}\n{fly_log}"
    );
    assert!(
        r["progress"].as_u64().unwrap() > 0,
        "no MAG_CAL_PROGRESS back through the router: {r}"
    );
    assert_eq!(r["cancel_acks"][0], 0, "DO_CANCEL_MAG_CAL through the router: {r}\n{fly_log}");
    // One path, in order: no progress after the cancel's ACK.
    assert_eq!(r["progress_after_cancel"], 0, "{r}");
    assert!(
        !fly_log.contains("allowed_system_ids"),
        "the router refused the ground station's frames:\n{fly_log}"
    );
}
