//! A refused OFFBOARD explained on the flight's timeline: the SITL drops
//! every setpoint (PX4's MAV_FWDEXTSP = 0), so PX4 refuses OFFBOARD and says
//! why; `quadapt fly` fails, and events.jsonl and its stderr carry the ACK's
//! result in words with the vehicle's STATUSTEXT.
use crate::support;

use std::time::Duration;
use support::*;

#[test]
fn a_refused_offboard_is_decoded_with_the_vehicles_message() {
    let dir = tempfile::tempdir().unwrap();
    let faults = root().join("sitl/faults/setup/px4-setpoints-dropped.toml");
    let cfg = config_with(dir.path(), "px4-sitl.toml", &[]);
    let mission = mission(dir.path(), 10.0, "land");
    let out = dir.path().join("run");
    let mut fly = fly_mission(&cfg, &mission, UDPIN_ANY_PORT, &out, &[], dir.path());
    let link = fly.link_addr(BIND_LIMIT);
    let _sitl = sitl_process_with(
        "px4",
        &format!("udpout:{link}"),
        dir.path(),
        &["--faults", faults.to_str().unwrap()],
    );
    let status = fly.wait_for(Duration::from_secs(30));
    let stderr = read(&dir.path().join("fly.stderr"));
    assert!(!status.success(), "a refused OFFBOARD must fail the flight:\n{stderr}");
    let events: Vec<serde_json::Value> = read(&out.join("events.jsonl"))
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object a line"))
        .collect();
    let refused = events
        .iter()
        .find(|e| e["event"] == "refused")
        .unwrap_or_else(|| panic!("no refused event in {events:#?}"));
    println!("{refused}");
    assert_eq!(refused["command"], "MAV_CMD_DO_SET_MODE");
    assert_eq!(refused["result"], "TEMPORARILY_REJECTED");
    assert!(refused["meaning"].as_str().unwrap().contains("not ready"), "{refused}");
    let said: Vec<&str> = refused["statustext"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|t| t.as_str())
        .collect();
    assert!(said.iter().any(|t| t.contains("no offboard signal")), "{refused}");
    // The same words reach the operator.
    assert!(
        stderr.contains("no offboard signal") && stderr.contains("refused for now"),
        "{stderr}"
    );
    // The stream started before the refusal, and the flight's end is recorded.
    let kinds: Vec<&str> = events.iter().map(|e| e["event"].as_str().unwrap()).collect();
    let at = |k: &str| kinds.iter().position(|x| *x == k).unwrap_or_else(|| panic!("no {k} in {kinds:?}"));
    assert!(at("link_up") < at("stream_started") && at("stream_started") < at("refused") && at("refused") < at("ended"));
    assert!(!kinds.contains(&"mode_confirmed"), "{kinds:?}");
}
