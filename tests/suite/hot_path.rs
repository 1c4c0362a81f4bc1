//! The hot path seen from outside: `quadapt bench latency` runs `quadapt
//! fly` against its stand-in autopilot over loopback UDP. The bridge must
//! read its link on a receive thread of its own and answer every state
//! with a setpoint. No wall-clock figure is asserted (a shared 2-core
//! machine); only counts.

use std::process::Command;

#[test]
fn quadapt_fly_answers_every_state_on_its_receive_thread() {
    let out = Command::new(env!("CARGO_BIN_EXE_quadapt"))
        .args(["bench", "latency", "--rates", "50", "--samples", "150", "--repeats", "1", "--json"])
        .output()
        .expect("run quadapt bench latency");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let run = &v[0]["each"][0];
    assert_eq!(run["samples"], 150, "{run}");
    if cfg!(target_os = "linux") {
        assert_eq!(run["receive_thread"], true, "{run}");
    }
    let states = run["states_sent"].as_u64().unwrap();
    let setpoints = run["setpoints_received"].as_u64().unwrap();
    // One setpoint per state; a few may be merged when the machine stalls
    // the bridge for longer than a period (counted as overtaken).
    let overtaken = run["overtaken"].as_u64().unwrap();
    assert!(setpoints + overtaken >= states, "{run}");
    assert!(
        overtaken * 20 <= states,
        "more than 5 % of the states were not answered on their own: {run}"
    );
    for k in ["p50_us", "p99_us", "max_us"] {
        assert!(run[k].as_f64().is_some_and(|x| x.is_finite() && x > 0.0), "{k}: {run}");
    }
}
