//! With signing on, the bridge is the gate to the autopilot: issue 20's
//! probe. `quadapt sitl --vehicle px4` (its own ground-station port for
//! reading back), `quadapt fly` waiting with a signing key and a routed
//! `udpin` endpoint, and pymavlink ground stations
//! (tests/python/gcs_signing_guard.py): PARAM_SET MPC_XY_VEL_MAX, arm and
//! DO_SET_MODE from an unsigned stranger, a wrongly signed one and a signed
//! one with a system id not allowed change nothing; from the signed ground
//! station they do. The refusals are counted per endpoint and logged once
//! per source.

use crate::common;
use crate::support;

use std::time::Duration;
use support::*;

const HOLD: u64 = (4 << 16) | (3 << 24);
const POSCTL: u64 = 3 << 16;

#[test]
fn only_the_signed_ground_station_changes_the_autopilot_through_the_bridge() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let key = signing_key(d, "d1ce0fba5e5a11ed0fba5e5a11ed0fba5e5a11ed0fba5e5a11ed0fba5e5a11ed\n");
    let sitl = px4_sitl_port0("udpin:127.0.0.1:0", 120);
    let (sitl_api, sitl_gcs) = (sitl.addr("api="), sitl.addr("gcs="));
    let _sitl = common::Reaped(sitl.child);
    let cfg = px4_config_to(
        d,
        sitl_api,
        &format!(
            "\n[[gcs]]\nurl = \"udpin:127.0.0.1:0\"\n\n[ground]\nallowed_system_ids = [255]\nsigning_key_file = \"{}\"\n",
            key.display()
        ),
    );
    let out = d.join("runs");
    let mut fly = fly_process(&["--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()], d);
    let bridge = gcs_endpoint_addr(d);
    let py = std::process::Command::new(common::python())
        .arg(root().join("tests/python/gcs_signing_guard.py"))
        .args(["--bridge", &format!("udpout:{bridge}")])
        .args(["--sitl-gcs", &format!("udpout:{sitl_gcs}")])
        .arg("--key")
        .arg(&key)
        .output()
        .expect("run the pymavlink ground stations");
    let _ = fly.child.kill();
    let _ = fly.child.wait();
    let fly_log = read(&d.join("fly.stderr"));
    let r = python_json(&py, &fly_log);
    assert_eq!(r["autopilot_through_bridge"], true, "{r}");
    let base = &r["baseline"];
    assert_eq!(base["param"], 12.0, "PX4's default MPC_XY_VEL_MAX: {r}");
    assert_eq!(base["armed"], false);
    let asked = r["mode_asked"].as_u64().unwrap();
    assert!(asked == HOLD || asked == POSCTL);
    assert_ne!(base["custom_mode"].as_u64(), Some(asked));
    for who in ["unsigned", "wrong_key", "unlisted_signed"] {
        assert_eq!(&r[who], base, "{who} changed the autopilot through the bridge: {r}\n{fly_log}");
    }
    let signed = &r["signed"];
    assert_eq!(signed["param"], 1.0, "the signed PARAM_SET: {r}\n{fly_log}");
    assert_eq!(signed["armed"], true, "the signed arm: {r}");
    assert_eq!(signed["custom_mode"].as_u64(), Some(asked), "the signed DO_SET_MODE: {r}");
    // Counted on the endpoint: each attacker sent 2 x (HEARTBEAT, PARAM_SET,
    // arm, DO_SET_MODE), all dropped.
    let text = r["refusals"].as_str().unwrap_or_else(|| panic!("no refusal counters: {r}"));
    let count = |name: &str| -> u64 {
        let words: Vec<&str> = text.split_whitespace().collect();
        let at = words.iter().position(|w| *w == name).unwrap_or_else(|| panic!("{name} in {text}"));
        words[at + 1].parse().unwrap()
    };
    assert_eq!(count("unsigned"), 8, "{text}");
    assert_eq!(count("badsig"), 8, "{text}");
    assert_eq!(count("replay"), 0, "{text}");
    // The unlisted system's PARAM_SET, arm and mode, twice each.
    assert_eq!(count("sysid"), 6, "{text}");
    // Logged once per source and cause (not once per frame).
    for (what, times) in [
        ("unsigned frame from a ground station dropped before routing", 1),
        ("badly signed frame from a ground station dropped before routing", 1),
        (
            "frame to the autopilot from a system id not in ground.allowed_system_ids refused",
            1,
        ),
    ] {
        let n = fly_log.matches(what).count();
        assert_eq!(n, times, "{what:?} logged {n} times:\n{fly_log}");
    }
    assert!(
        !fly_log.contains("ground.allow_unsigned"),
        "no allow_unsigned warning without the key set"
    );
}

/// With `ground.allow_unsigned = true` the bridge says so at start.
#[test]
fn allow_unsigned_is_warned_about_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let key = signing_key(d, [7u8; 32]);
    let sitl = px4_sitl_port0("none", 60);
    let sitl_api = sitl.addr("api=");
    let _sitl = common::Reaped(sitl.child);
    let cfg = px4_config_to(
        d,
        sitl_api,
        &format!(
            "\n[[gcs]]\nurl = \"udpin:127.0.0.1:0\"\n\n[ground]\nsigning_key_file = \"{}\"\nallow_unsigned = true\n",
            key.display()
        ),
    );
    let out = d.join("runs");
    let mut fly = fly_process(&["--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()], d);
    gcs_endpoint_addr(d);
    wait_until(Duration::from_secs(10), "the allow_unsigned warning", || {
        read(&d.join("fly.stderr")).contains("ground.allow_unsigned: unsigned frames from ground stations are routed")
    });
    let _ = fly.child.kill();
    let _ = fly.child.wait();
}
