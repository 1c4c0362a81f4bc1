//! `quadapt sitl --vehicle ardrone` at the command line: options of the
//! MAVLink vehicles and bad addresses are refused with the reason, and the
//! `--json` counters come out at the end of `--duration`.

use crate::common;

use std::process::Command;

#[test]
fn bad_options_are_refused_with_the_reason() {
    let ardrone = common::ARDRONE_EMULATOR;
    for (extra, needle) in [
        (vec!["--faults", "sitl/faults/lossy.toml"], "--faults"),
        (vec!["--gcs", "none"], "--gcs"),
        (vec!["--instance", "2"], "--instance"),
        (vec!["--mocap", "udpin:127.0.0.1:99999"], "--mocap"),
        (vec!["--mocap", "tcpout:127.0.0.1:5760"], "--mocap"),
        (vec!["--physics-hz", "10"], "physics_hz"),
        (vec!["--profile", "no/such/profile.toml"], "cannot read"),
    ] {
        let out = Command::new(common::quadapt_bin())
            .args(ardrone)
            .args(&extra)
            .current_dir(common::root())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{extra:?}: {err}");
        assert!(err.contains(needle), "{extra:?}: {err}");
    }
    // --mocap belongs to the AR.Drone emulator only.
    let out = Command::new(common::quadapt_bin())
        .args(["sitl", "--mocap", "udpout:127.0.0.1:14560", "--gcs", "none"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--mocap"));
}

#[test]
fn runs_for_its_duration_and_prints_its_counters() {
    // The mocap stream's receiver, held for the whole run.
    let sink = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = sink.local_addr().unwrap().port();
    let out = Command::new(common::quadapt_bin())
        .args(common::ARDRONE_EMULATOR)
        .args(["--mocap", &format!("udpout:127.0.0.1:{port}"), "--duration", "0.5", "--json"])
        .current_dir(common::root())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let mut lines = stdout.lines();
    let first = lines.next().unwrap();
    assert!(
        first.starts_with("sitl at=127.0.0.1:") && first.contains(" navdata=127.0.0.1:"),
        "{first}"
    );
    let stats: serde_json::Value = serde_json::from_str(lines.next().unwrap()).unwrap();
    assert_eq!(stats["phase"], "Landed");
    assert!(stats["sim_time_s"].as_f64().unwrap() > 0.3);
    assert!(stats["mocap_sent"].as_u64().unwrap() >= 1);
    // No client yet: bootstrap, and the watchdog bit for a drone nobody commands.
    assert_eq!(stats["navdata_demo"], serde_json::Value::Null);
    assert_eq!(stats["watchdog"], true);
}

/// `--mocap udpin:127.0.0.1:0`: the emulator binds the pose socket, names it
/// (`mocap=`), sends nothing until someone calls, then streams ATT_POS_MOCAP
/// to the caller.
#[test]
fn a_served_pose_stream_goes_to_whoever_calls() {
    use quadapt::codec::mavlink::{decode_datagram, FrameDecoder};
    use std::time::Duration;
    let p = common::spawn_sitl(
        &[&common::ARDRONE_EMULATOR[..], &["--mocap", "udpin:127.0.0.1:0", "--duration", "20"]].concat(),
        std::process::Stdio::null(),
    );
    let served = p.addr("mocap=");
    let _emulator = common::Reaped(p.child);
    let caller = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    caller.set_read_timeout(Some(Duration::from_millis(300))).unwrap();
    let mut buf = [0u8; 512];
    assert!(caller.recv_from(&mut buf).is_err(), "a pose before anyone called");
    // Any datagram will do; the bridge sends its HEARTBEAT.
    caller.send_to(b"hello", served).unwrap();
    caller.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let (mut dec, mut frames) = (FrameDecoder::new(), Vec::new());
    for _ in 0..3 {
        let (n, from) = caller.recv_from(&mut buf).expect("the pose stream after the call");
        assert_eq!(from, served);
        frames.clear();
        decode_datagram(&mut dec, &buf[..n], &mut frames);
        assert!(
            frames
                .iter()
                .any(|f| quadapt::backend::ardrone::pose::pose_of(&f.message).is_some()),
            "{n} bytes, no pose"
        );
    }
}
