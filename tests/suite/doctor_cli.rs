//! `quadapt doctor` against `quadapt sitl` processes: one deliberately bad
//! setting per case FAILs the right check with the right fix, the good
//! profiles PASS everything. The cases run in parallel, each with its own
//! SITL on an OS-chosen port; the wrong-baud case runs over a pty pair.
use crate::common;

use common::*;
use std::io::{Read, Write};
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Start a SITL of `vehicle` with `faults` (a file under sitl/faults) and
/// `api` (`udpin:127.0.0.1:0`, or `udpout:` to a test socket); returns it and its API address.
fn sitl(vehicle: &str, faults: Option<&str>, api: &str) -> (Reaped, String) {
    let mut args = vec!["sitl", "--vehicle", vehicle, "--gcs", "none", "--duration", "60", "--api", api];
    if api.starts_with("udpout") {
        args.extend(["--api-bind", "127.0.0.1:0"]);
    }
    let faults = faults.map(|f| root().join(f));
    if let Some(f) = &faults {
        args.extend(["--faults", f.to_str().expect("a UTF-8 path")]);
    }
    let p = spawn_sitl(&args, Stdio::null());
    let addr = p.field("api=").to_string();
    (Reaped(p.child), addr)
}

/// Run doctor; (exit success, parsed JSON report).
fn doctor(config: &str, connect: &str, extra: &[&str]) -> (bool, serde_json::Value) {
    let out = Command::new(quadapt_bin())
        .current_dir(root())
        .args([
            "doctor",
            "--json",
            "--config",
            config,
            "--connect",
            connect,
            "--wait",
            "4",
            "--window",
            "1.5",
        ])
        .args(extra)
        .output()
        .expect("run quadapt doctor");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let json: serde_json::Value = serde_json::from_str(&stdout).unwrap_or_else(|e| {
        panic!(
            "doctor printed no JSON ({e}): {stdout}\nstderr: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out.status.success(), json)
}

fn check<'a>(report: &'a serde_json::Value, id: &str) -> &'a serde_json::Value {
    report["checks"]
        .as_array()
        .expect("checks")
        .iter()
        .find(|c| c["id"] == id)
        .unwrap_or_else(|| panic!("no check {id} in {report:#}"))
}

fn failed(report: &serde_json::Value) -> Vec<String> {
    report["checks"]
        .as_array()
        .expect("checks")
        .iter()
        .filter(|c| c["verdict"] == "FAIL")
        .map(|c| c["id"].as_str().unwrap_or("?").to_string())
        .collect()
}

/// The case: `id` FAILs and its fix contains `fix`; the exit code says failure.
fn expect_fail(name: &str, ok: bool, report: &serde_json::Value, id: &str, fix: &str) {
    let c = check(report, id);
    assert_eq!(c["verdict"], "FAIL", "{name}: {id} should FAIL: {report:#}");
    let f = c["fix"].as_str().unwrap_or("");
    assert!(f.contains(fix), "{name}: {id}'s fix {f:?} should name {fix:?}");
    assert!(!ok, "{name}: doctor exited 0 with a FAIL");
}

fn expect_all_pass(name: &str, ok: bool, report: &serde_json::Value, at_least: usize) {
    let bad: Vec<String> = report["checks"]
        .as_array()
        .expect("checks")
        .iter()
        .filter(|c| c["verdict"] != "PASS")
        .map(|c| format!("{} {}: {} / {}", c["verdict"], c["id"], c["detail"], c["fix"]))
        .collect();
    assert!(bad.is_empty(), "{name}: not every check passed: {bad:#?}");
    assert!(ok, "{name}: doctor exited non-zero with every check passing");
    assert!(
        report["checks"].as_array().unwrap().len() >= at_least,
        "{name}: too few checks: {report:#}"
    );
}

/// What a UART receiving at `rx_baud` makes of `bytes` sent at `tx_baud`
/// (8N1, the line idle high between datagrams): it finds a start bit at
/// each falling level and samples the eight data bits mid-bit at its own rate.
fn at_wrong_baud(bytes: &[u8], tx_baud: f64, rx_baud: f64) -> Vec<u8> {
    let mut bits = Vec::with_capacity(bytes.len() * 10);
    for b in bytes {
        bits.push(false);
        for k in 0..8 {
            bits.push(b >> k & 1 == 1);
        }
        bits.push(true);
    }
    let level = |t: f64| bits.get((t * tx_baud) as usize).copied().unwrap_or(true);
    let mut out = Vec::new();
    let mut t = 0.0f64;
    loop {
        let mut i = (t * tx_baud).ceil() as usize;
        while i < bits.len() && bits[i] {
            i += 1;
        }
        if i >= bits.len() {
            return out;
        }
        let start = i as f64 / tx_baud;
        let mut byte = 0u8;
        for k in 0..8 {
            if level(start + (k as f64 + 1.5) / rx_baud) {
                byte |= 1 << k;
            }
        }
        out.push(byte);
        t = start + 9.5 / rx_baud;
    }
}

#[test]
fn uart_model_is_exact_at_the_same_baud_and_garbles_at_another() {
    let data: Vec<u8> = (0..=255).collect();
    assert_eq!(at_wrong_baud(&data, 57_600.0, 57_600.0), data);
    let garbled = at_wrong_baud(&data, 921_600.0, 57_600.0);
    assert!(!garbled.is_empty() && garbled.len() < data.len() / 4, "{}", garbled.len());
}

/// The SITL's downlink through a wrong-baud UART onto a pty; what the
/// doctor writes reaches the SITL just as garbled.
fn wrong_baud_case() -> (bool, serde_json::Value) {
    let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
    let relay_addr = udp.local_addr().unwrap();
    let (_sitl, sitl_addr) = sitl("px4", None, &format!("udpout:{relay_addr}"));
    let (master, _slave, path) = pty();
    let stop = Arc::new(AtomicBool::new(false));
    let down = {
        let udp = udp.try_clone().unwrap();
        let mut master = master.try_clone().unwrap();
        let stop = stop.clone();
        std::thread::spawn(move || {
            udp.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
            let mut buf = [0u8; 65536];
            while !stop.load(Ordering::Relaxed) {
                if let Ok((n, _)) = udp.recv_from(&mut buf) {
                    // The autopilot's TELEM2 at 921600, the companion at 57600.
                    let _ = master.write_all(&at_wrong_baud(&buf[..n], 921_600.0, 57_600.0));
                }
            }
        })
    };
    let up = {
        let mut master = master.try_clone().unwrap();
        let stop = stop.clone();
        let to: std::net::SocketAddr = sitl_addr.parse().unwrap();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while !stop.load(Ordering::Relaxed) {
                use std::os::fd::AsRawFd;
                let mut fds = libc::pollfd {
                    fd: master.as_raw_fd(),
                    events: libc::POLLIN,
                    revents: 0,
                };
                // SAFETY: one valid pollfd for the duration of the call.
                if unsafe { libc::poll(&mut fds, 1, 50) } <= 0 {
                    continue;
                }
                match master.read(&mut buf) {
                    Ok(n) if n > 0 => {
                        let _ = udp.send_to(&at_wrong_baud(&buf[..n], 57_600.0, 921_600.0), to);
                    }
                    _ => return,
                }
            }
        })
    };
    let r = doctor("config/px4-serial.toml", &format!("serial:{path}:57600"), &[]);
    stop.store(true, Ordering::Relaxed);
    let _ = down.join();
    let _ = up.join();
    r
}

/// The AR.Drone emulator, with its motion-capture stream when `mocap`;
/// doctor with a config pointing at both.
fn ardrone_case(mocap: bool) -> (bool, serde_json::Value) {
    // The emulator serves its pose stream on a port of the OS's choosing
    // and sends to whoever calls: the doctor's HEARTBEAT on its udpout link.
    let mut args = [&ARDRONE_EMULATOR[..], &["--duration", "60"]].concat();
    if mocap {
        args.extend(["--mocap", "udpin:127.0.0.1:0"]);
    }
    let p = spawn_sitl(&args, Stdio::null());
    let (at, navdata) = (p.port("at="), p.port("navdata="));
    let pose_url = if mocap {
        format!("udpout:127.0.0.1:{}", p.port("mocap="))
    } else {
        "udpin:127.0.0.1:0".to_string()
    };
    let _emulator = Reaped(p.child);
    let dir = tempfile::tempdir().unwrap();
    let mut text = std::fs::read_to_string(root().join("config/ardrone.toml")).unwrap();
    for (from, to) in ardrone_loopback_edits(at, navdata, &pose_url) {
        text = text.replacen(from, &to, 1);
    }
    assert!(
        text.contains(&format!("at={at}")) && text.contains(&pose_url),
        "config/ardrone.toml changed its keys"
    );
    let cfg = dir.path().join("ardrone.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = Command::new(quadapt_bin())
        .current_dir(root())
        .args(["doctor", "--json", "--window", "1.5", "--config"])
        .arg(&cfg)
        .output()
        .expect("run quadapt doctor");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let json =
        serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("no JSON ({e}): {stdout}\n{}", String::from_utf8_lossy(&out.stderr)));
    (out.status.success(), json)
}

#[test]
fn doctor_fails_each_bad_setting_with_its_fix_and_passes_the_good_profiles() {
    type Case = (&'static str, Box<dyn FnOnce() -> (bool, serde_json::Value) + Send>);
    fn against(
        vehicle: &'static str,
        faults: Option<&'static str>,
        config: &'static str,
        extra: &'static [&'static str],
    ) -> Box<dyn FnOnce() -> (bool, serde_json::Value) + Send> {
        Box::new(move || {
            let (_s, addr) = sitl(vehicle, faults, "udpin:127.0.0.1:0");
            doctor(config, &format!("udpout:{addr}"), extra)
        })
    }
    let cases: Vec<Case> = vec![
        ("px4-good", against("px4", None, "config/px4-sitl.toml", &[])),
        ("ardupilot-good", against("ardupilot", None, "config/ardupilot-sitl.toml", &[])),
        (
            "setpoints-dropped",
            against(
                "px4",
                Some("sitl/faults/setup/px4-setpoints-dropped.toml"),
                "config/px4-sitl.toml",
                &[],
            ),
        ),
        (
            "rc-exception",
            against(
                "px4",
                Some("sitl/faults/setup/px4-rc-exception-wrong.toml"),
                "config/px4-sitl.toml",
                &[],
            ),
        ),
        (
            "no-position",
            against("px4", Some("sitl/faults/setup/px4-no-position.toml"), "config/px4-sitl.toml", &[]),
        ),
        (
            "no-ekf-origin",
            against(
                "ardupilot",
                Some("sitl/faults/setup/ardupilot-no-ekf-origin.toml"),
                "config/ardupilot-sitl.toml",
                &[],
            ),
        ),
        (
            "ekf-origin-offered",
            against(
                "ardupilot",
                Some("sitl/faults/setup/ardupilot-no-ekf-origin.toml"),
                "config/ardupilot-sitl.toml",
                &["--set-origin", "47.397742,8.545594,488"],
            ),
        ),
        (
            "prearm",
            against(
                "ardupilot",
                Some("sitl/faults/setup/ardupilot-prearm.toml"),
                "config/ardupilot-sitl.toml",
                &[],
            ),
        ),
        ("mission-too-fast", against("px4", None, "config/px4-sitl.toml", &["--omega", "3"])),
        ("wrong-baud", Box::new(wrong_baud_case)),
        ("ardrone-good", Box::new(|| ardrone_case(true))),
        ("ardrone-no-pose", Box::new(|| ardrone_case(false))),
    ];
    let handles: Vec<_> = cases.into_iter().map(|(name, f)| (name, std::thread::spawn(f))).collect();
    for (name, h) in handles {
        let (ok, r) = h.join().unwrap_or_else(|_| panic!("case {name} panicked"));
        match name {
            "px4-good" | "ardupilot-good" | "ekf-origin-offered" => expect_all_pass(name, ok, &r, 15),
            "ardrone-good" => expect_all_pass(name, ok, &r, 6),
            "ardrone-no-pose" => {
                expect_fail(name, ok, &r, "ardrone.pose", "--mocap");
                assert_eq!(failed(&r), ["ardrone.pose"], "{name}: only the pose stream fails");
            }
            "setpoints-dropped" => {
                expect_fail(name, ok, &r, "px4.MAV_FWDEXTSP", "param set MAV_FWDEXTSP 1");
                assert_eq!(failed(&r), ["px4.MAV_FWDEXTSP"], "{name}: only that check fails");
            }
            "rc-exception" => {
                expect_fail(name, ok, &r, "px4.COM_RCL_EXCEPT", "param set COM_RCL_EXCEPT 6");
                assert!(check(&r, "px4.COM_RCL_EXCEPT")["detail"].as_str().unwrap().contains("Hold"));
                assert_eq!(failed(&r), ["px4.COM_RCL_EXCEPT"], "{name}: only that check fails");
            }
            "no-position" => {
                expect_fail(name, ok, &r, "px4.position", "EKF2_EV_CTRL");
                assert_eq!(check(&r, "px4.MAV_FWDEXTSP")["verdict"], "PASS");
            }
            "no-ekf-origin" => {
                expect_fail(name, ok, &r, "ardupilot.ekf_origin", "SET_GPS_GLOBAL_ORIGIN");
                assert!(check(&r, "ardupilot.ekf_origin")["fix"].as_str().unwrap().contains("--set-origin"));
            }
            "prearm" => {
                expect_fail(name, ok, &r, "ardupilot.prearm", "ARMING_CHECK");
                assert!(check(&r, "ardupilot.prearm")["detail"]
                    .as_str()
                    .unwrap()
                    .contains("Compass not calibrated"));
            }
            "mission-too-fast" => {
                expect_fail(name, ok, &r, "mission.limits", "command.v_max_mps");
                assert_eq!(failed(&r), ["mission.limits"], "{name}: only the mission fails");
            }
            "wrong-baud" => {
                expect_fail(name, ok, &r, "link.frames", "baud");
                let d = check(&r, "link.frames")["detail"].as_str().unwrap().to_string();
                assert!(d.contains("bytes but no valid MAVLink frame"), "{d}");
            }
            other => unreachable!("{other}"),
        }
    }
}
