//! `quadapt fly` refusing what it cannot fly, before and without a vehicle:
//! invalid configs and missions named by key, value and reason; a bad URL;
//! a missing xi.json; and no autopilot within `wait_timeout_s`.
use crate::common;
use crate::support;

use std::process::Command;
use support::*;

fn fly(args: &[&str]) -> (bool, String) {
    let out = Command::new(common::quadapt_bin())
        .arg("fly")
        .args(args)
        .output()
        .expect("run quadapt fly");
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn invalid_inputs_are_refused_with_key_value_and_reason() {
    let dir = tempfile::tempdir().unwrap();
    let mission = mission(dir.path(), 10.0, "land");
    let m = mission.to_str().unwrap();
    let bad = config_with(dir.path(), "px4-sitl.toml", &[("stale_ms = 300.0", "stale_ms = 5.0")]);
    let (ok, err) = fly(&["--config", bad.to_str().unwrap(), "--mission", m]);
    assert!(
        !ok && err.contains("failsafe.stale_ms") && err.contains("5.0") && err.contains("[20, 10000]"),
        "{err}"
    );
    let bad = config_with(dir.path(), "px4-sitl.toml", &[("v_max_mps = 5.0", "v_max_mps = -5.0")]);
    let (ok, err) = fly(&["--config", bad.to_str().unwrap(), "--mission", m]);
    assert!(!ok && err.contains("command.v_max_mps") && err.contains("-5.0"), "{err}");
    let bad = config_with(
        dir.path(),
        "px4-sitl.toml",
        &[("case = \"adaptive\"", "case = \"adaptive\"\nbogus_key = 1")],
    );
    let (ok, err) = fly(&["--config", bad.to_str().unwrap(), "--mission", m]);
    assert!(!ok && err.contains("bogus_key"), "{err}");
    let good = config_with(dir.path(), "px4-sitl.toml", &[]);
    let g = good.to_str().unwrap();
    let (ok, err) = fly(&["--config", g, "--mission", m, "--connect", "udp-in:127.0.0.1:1"]);
    assert!(!ok && err.contains("unknown scheme"), "{err}");
    let (ok, err) = fly(&["--config", g, "--mission", m, "--case", "clever"]);
    assert!(!ok && err.contains("--case"), "{err}");
    let (ok, err) = fly(&["--config", g, "--mission", m, "--xi-init", "/nonexistent/xi.json"]);
    assert!(!ok && err.contains("--xi-init"), "{err}");
    let bad_mission = dir.path().join("bad.toml");
    std::fs::write(&bad_mission, "duration_s = 10.0\n[trajectory]\nkind = \"figure8\"\nomega = -1.0\n").unwrap();
    let (ok, err) = fly(&["--config", g, "--mission", bad_mission.to_str().unwrap()]);
    assert!(!ok && err.contains("trajectory.omega"), "{err}");
}

#[test]
fn no_autopilot_within_wait_timeout_fails_after_status_lines() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), "px4-sitl.toml", &[("wait_timeout_s = 0.0", "wait_timeout_s = 6.0")]);
    let mission = mission(dir.path(), 10.0, "land");
    // Nobody sends to it: any port the OS gives.
    let url = UDPIN_ANY_PORT;
    let out = dir.path().join("run");
    let t0 = std::time::Instant::now();
    let (ok, err) = fly(&[
        "--config",
        cfg.to_str().unwrap(),
        "--mission",
        mission.to_str().unwrap(),
        "--connect",
        url,
        "--out",
        out.to_str().unwrap(),
    ]);
    let took = t0.elapsed().as_secs_f64();
    assert!(!ok, "{err}");
    assert!(
        err.contains("still waiting for the autopilot's HEARTBEAT"),
        "no status line while waiting:\n{err}"
    );
    assert!(err.contains("timed out") && err.contains("HEARTBEAT"), "{err}");
    assert!((5.5..15.0).contains(&took), "gave up after {took:.1} s");
    // Nothing heard, nothing sent (udpin, no peer): nothing written, not even the directory.
    assert!(!out.exists(), "a run directory from a flight that never started");
}

#[test]
fn a_mission_faster_than_the_command_scale_is_refused_before_connecting() {
    let dir = tempfile::tempdir().unwrap();
    let mission = mission(dir.path(), 10.0, "land");
    let cfg = config_with(dir.path(), "px4-sitl.toml", &[]);
    let out = dir.path().join("run");
    // omega 3: 6.2 m/s peak against v_max_mps = 5 (and 17 m/s^2).
    let (ok, err) = fly(&[
        "--config",
        cfg.to_str().unwrap(),
        "--mission",
        mission.to_str().unwrap(),
        "--omega",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("not feasible") && err.contains("command.v_max_mps"), "{err}");
    assert!(err.contains("MPC_ACC_HOR_MAX"), "no acceleration warning:\n{err}");
    assert!(!out.exists(), "a refused flight leaves no run directory");
}
