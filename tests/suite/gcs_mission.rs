//! Ground stations through the bridge: `quadapt sitl` + `quadapt fly --config F`
//! (no mission: it waits), a pymavlink ground station on the routed endpoint
//! (tests/python/gcs_routed.py), then `quadapt mission` doing the same
//! (`mission watch` to an aborted and to a completed end); and pymavlink
//! ground stations on TCP endpoints (tests/python/gcs_tcp.py).

use crate::common;
use crate::support;

use std::process::Command;
use std::time::Duration;
use support::*;

const MISSION: &str = "name = \"gcs-test\"\n\
[[segment]]\nkind = \"takeoff\"\nheight_m = 1.0\n\
[[segment]]\nkind = \"hover\"\nduration_s = 1.0\n\
[[segment]]\nkind = \"figure8\"\nomega = 1.0\nduration_s = 12.0\n\
[[segment]]\nkind = \"land\"\n";

fn quadapt_mission(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(bin()).arg("mission").args(args).output().expect("run quadapt mission");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_ground_station_commands_the_autopilot_and_the_bridge_through_the_router() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Both ports from the OS: the bridge binds port 0 and names them.
    let missions = d.join("missions");
    std::fs::create_dir_all(&missions).unwrap();
    std::fs::write(missions.join("gcs-test.toml"), MISSION).unwrap();
    let key = d.join("signing.key");
    std::fs::write(&key, "6b6579206f66207468652067726f756e642073746174696f6e2074657374732e\n").unwrap();
    // World-readable first: refused at start-up with the reason.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    }
    let cfg = config_with(
        d,
        "px4-sitl.toml",
        &[("url = \"udpin:127.0.0.1:14540\"", "url = \"udpin:127.0.0.1:0\"")],
    );
    let mut text = std::fs::read_to_string(&cfg).unwrap();
    text.push_str(&format!(
        "\n[[gcs]]\nurl = \"udpin:127.0.0.1:0\"\n\n[ground]\nallowed_system_ids = [255]\ntelemetry_hz = 5.0\nsigning_key_file = \"{}\"\nmissions_dir = \"{}\"\n",
        key.display(),
        missions.display()
    ));
    std::fs::write(&cfg, text).unwrap();
    let out = d.join("runs");
    let mut refused = fly_process(&["--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()], d);
    let status = refused.wait_for(Duration::from_secs(10));
    let err = read(&d.join("fly.stderr"));
    assert!(!status.success() && err.contains("chmod 600"), "{err}");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    }

    let mut fly = fly_process(&["--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()], d);
    let api = fly.link_addr(Duration::from_secs(20));
    let gcs = gcs_endpoint_addr(d).port();
    let sitl = sitl_process("px4", &format!("udpout:{api}"), d);
    let py = Command::new(common::python())
        .arg(root().join("tests/python/gcs_routed.py"))
        .args(["--connect", &format!("udpout:127.0.0.1:{gcs}"), "--mission", "gcs-test", "--key"])
        .arg(&key)
        .output()
        .expect("run the pymavlink ground station");
    let fly_log = read(&d.join("fly.stderr"));
    let r = python_json(&py, &fly_log);
    // Through the router: the autopilot's frames, parameters, arming.
    assert_eq!(r["bridge_type"], 18, "MAV_TYPE_ONBOARD_CONTROLLER");
    assert_eq!(r["local_position"], true);
    assert_eq!(r["param_before"], 1.0);
    assert_eq!(r["param_after"], 1.5);
    // The mission protocol through the router: uploaded, read back the same, cleared.
    assert_eq!(r["plan_upload"], 0, "MAV_MISSION_ACCEPTED");
    assert_eq!(r["plan_readback"], r["plan_sent"], "{r}");
    assert_eq!(r["plan_clear"], 0);
    assert_eq!(r["plan_after_clear"], 0);
    assert_eq!(r["arm_ack"], 0);
    assert_eq!(r["disarm_ack"], 0);
    // Who may command: refused, counted, never acted on; a signed one accepted.
    assert_eq!(r["unlisted_ack"], 2, "MAV_RESULT_DENIED to an unlisted system id");
    assert!(
        r["unsigned_ack"].is_null() && r["wrong_key_ack"].is_null() && r["replayed_ack"].is_null(),
        "{r}"
    );
    // Sent once, answered once (no resend): the script keeps its own link read
    // while the other ground stations speak, as a ground station does; an
    // unread socket overflows with the routed telemetry and the kernel drops
    // the ACK on the ground station's side (its drop count says so).
    assert_eq!(
        r["signed_ack"], 0,
        "one signed command, one ACKed; socket drops over the exchange: {}\n{fly_log}",
        r["signed_exchange_socket_drops"]
    );
    assert_eq!(r["status"], "status: idle; refused 4");
    for what in [
        "system id not in ground.allowed_system_ids",
        "unsigned command refused",
        "badly signed command refused",
        "replayed command refused",
    ] {
        assert!(fly_log.contains(what), "{what} not logged:\n{fly_log}");
    }
    // A mission by command, its telemetry, the abort and the hold.
    assert_eq!(r["start_ack"], 5, "IN_PROGRESS");
    let names: Vec<String> = r["named_values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    for n in ["err", "xi1", "xi2", "xi3", "xi4", "xi5", "xi6", "xi7", "xi8", "DEBUG_VECT:pos_err"] {
        assert!(names.contains(&n.to_string()), "{n} missing: {names:?}");
    }
    assert_eq!(r["abort_ack"], 0);
    assert_eq!(r["hold_armed"], true, "holding in the air");
    assert!(r["result"].as_str().unwrap().contains("aborted"), "{r}");

    // The autopilot reboots (a new process, from another port); the waiting
    // bridge flies the next mission on it. `quadapt mission` does the same, signed.
    drop(sitl);
    // The reboot's dead time is the test's subject: the autopilot is gone
    // for a moment before the new process speaks.
    std::thread::sleep(Duration::from_millis(500));
    let _sitl = sitl_process("px4", &format!("udpout:{api}"), d);
    let url = format!("udpout:127.0.0.1:{gcs}");
    let k = key.to_str().unwrap();
    let (ok, stdout, stderr) = quadapt_mission(&["list", "--connect", &url, "--key-file", k]);
    assert!(ok && stdout.contains(": gcs-test ("), "{stdout}{stderr}");
    // MAVProxy without the key on the same routed endpoint during the second
    // flight (headless; its own mav.tlog records what it received): with
    // signing on it is a stranger, and a stranger receives nothing, no
    // telemetry and no ACK, however long it listens (issue 29, item 3).
    let mavproxy_dir = d.join("mavproxy");
    std::fs::create_dir_all(&mavproxy_dir).unwrap();
    let mut mavproxy = Proc {
        child: Command::new(common::python())
            .args(["-m", "MAVProxy.mavproxy", "--non-interactive", "--nowait", "--source-system", "254"])
            .arg(format!("--master=udpout:127.0.0.1:{gcs}"))
            .current_dir(&mavproxy_dir)
            .stdin(std::process::Stdio::null())
            .stdout(std::fs::File::create(d.join("mavproxy.out")).unwrap())
            .stderr(std::fs::File::create(d.join("mavproxy.err")).unwrap())
            .spawn()
            .expect("spawn MAVProxy (pip MAVProxy, tests/python/requirements.txt)"),
        name: "MAVProxy",
        log: Some(d.join("mavproxy.err")),
    };
    let (ok, stdout, stderr) = quadapt_mission(&["start", "gcs-test", "--connect", &url, "--key-file", k]);
    assert!(ok && stdout.contains("started gcs-test"), "{stdout}{stderr}");
    let (ok, stdout, stderr) = quadapt_mission(&["status", "--connect", &url, "--key-file", k]);
    assert!(ok && stdout.contains("status: flying gcs-test"), "{stdout}{stderr}");
    // `mission watch` (no name: the mission flying) prints err and xi_hat
    // live and exits with the mission's result: this one is aborted.
    let mut watch = Command::new(bin())
        .args(["mission", "watch", "--connect", &url, "--key-file", k])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn quadapt mission watch");
    // Its output read as it comes, so the abort waits for live lines.
    let seen = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let reader = {
        let (seen, out) = (seen.clone(), watch.stdout.take().expect("watch stdout"));
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
                let mut s = seen.lock().unwrap();
                s.push_str(&line);
                s.push('\n');
            }
        })
    };
    let errors = {
        let mut err = watch.stderr.take().expect("watch stderr");
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = std::io::Read::read_to_string(&mut err, &mut s);
            s
        })
    };
    // Five err and five xi_hat lines are what assert_watched asks of it.
    let live = |prefix: &str| seen.lock().unwrap().lines().filter(|l| l.starts_with(prefix)).count();
    let streamed = try_wait_until(Duration::from_secs(30), || live("err ") >= 5 && live("xi_hat ") >= 5);
    if !streamed {
        let _ = watch.kill();
    }
    assert!(
        streamed,
        "mission watch printed no live telemetry in 30 s:\n{}",
        seen.lock().unwrap()
    );
    let (ok, stdout, stderr) = quadapt_mission(&["abort", "--connect", &url, "--key-file", k]);
    assert!(ok, "{stdout}{stderr}");
    let status = watch.wait().expect("quadapt mission watch");
    reader.join().expect("the watch reader");
    let w_out = seen.lock().unwrap().clone();
    let w_err = errors.join().expect("the watch stderr reader");
    assert!(!status.success() && w_err.contains("did not complete"), "{w_out}{w_err}");
    assert_watched(&w_out, "aborted");
    // MAVProxy heard neither the autopilot nor the bridge.
    let _ = mavproxy.child.kill();
    let _ = mavproxy.child.wait();
    let said = read(&d.join("mavproxy.out"));
    assert!(
        !said.contains("Detected vehicle"),
        "MAVProxy without the key was served:\n{said}\n{}",
        read(&d.join("mavproxy.err"))
    );
    // Its log also records what it sent (system 254).
    let tlog = quadapt::log::tlog::read_tlog(&mavproxy_dir.join("mav.tlog")).unwrap_or_default();
    let received = tlog.iter().filter(|(_, f)| f.header.system_id != 254).count();
    assert_eq!(received, 0, "a stranger received frames with signing on");

    // A third flight started and watched to its end: the exit says it completed.
    let (ok, stdout, stderr) = quadapt_mission(&["watch", "gcs-test", "--connect", &url, "--key-file", k]);
    assert!(ok && stdout.contains("started gcs-test"), "{stdout}{stderr}");
    assert_watched(&stdout, "completed");

    // Unsigned from the same tool: not served at all (with signing on a
    // client that has not signed receives nothing, the bridge's heartbeat
    // included), so no answer either.
    let (ok, _, stderr) = quadapt_mission(&["status", "--connect", &url, "--timeout", "3"]);
    assert!(!ok && stderr.contains("no bridge HEARTBEAT"), "{stderr}");
    // The third flight's run directory is complete before the bridge stops.
    let third_summary = out.join("03-gcs-test").join("summary.json");
    wait_until(Duration::from_secs(20), "the third flight's summary.json", || {
        std::fs::read_to_string(&third_summary).is_ok_and(|s| serde_json::from_str::<serde_json::Value>(&s).is_ok())
    });
    let _ = fly.child.kill();
    let _ = fly.child.wait();
    let fly_log = read(&d.join("fly.stderr"));
    assert_eq!(fly_log.matches("] abort by command").count(), 2, "{fly_log}");
    // Found at each of the three flights' start: the second after the reboot.
    assert_eq!(
        fly_log.matches("] autopilot px4 found").count(),
        3,
        "found again after the reboot: {fly_log}"
    );
    // Each flight has its own run directory with its summary.
    for run in ["01-gcs-test", "02-gcs-test"] {
        let s: serde_json::Value = serde_json::from_str(&read(&out.join(run).join("summary.json"))).unwrap();
        assert!(s["runs"][0]["failsafes"].to_string().contains("abort"), "{s}");
    }
    let third: serde_json::Value = serde_json::from_str(&read(&out.join("03-gcs-test").join("summary.json"))).unwrap();
    assert!(!third["runs"][0]["failsafes"].to_string().contains("abort"), "{third}");
}

/// What `quadapt mission watch` printed: live err and xi_hat lines with
/// finite numbers, then the bridge's result line.
fn assert_watched(stdout: &str, result: &str) {
    let errs: Vec<f64> = stdout
        .lines()
        .filter_map(|l| l.strip_prefix("err "))
        .map(|v| v.trim().parse().expect("err value"))
        .collect();
    assert!(errs.len() >= 5 && errs.iter().all(|e| e.is_finite() && *e >= 0.0), "{stdout}");
    let xi_lines: Vec<Vec<f64>> = stdout
        .lines()
        .filter_map(|l| l.strip_prefix("xi_hat "))
        .map(|l| l.split_whitespace().map(|v| v.parse().expect("xi value")).collect())
        .collect();
    assert!(xi_lines.len() >= 5, "{stdout}");
    assert!(
        xi_lines.iter().all(|x| x.len() == 8 && x.iter().all(|v: &f64| v.is_finite())),
        "{stdout}"
    );
    let last = stdout.lines().last().unwrap_or("");
    assert!(last.starts_with("bridge: result gcs-test") && last.contains(result), "{stdout}");
}

/// TCP ground stations, as QGroundControl and MAVProxy connect: a pymavlink
/// `tcp:` client of the bridge's `tcpin` endpoint and a pymavlink `tcpin:`
/// server its `tcpout` endpoint connects to both see the autopilot and the
/// bridge through the router and read a parameter through it. Every port
/// is chosen by the OS where it is bound: the pymavlink server's, then the
/// bridge's link and `tcpin` endpoint, each read back from who bound it.
#[test]
fn tcp_ground_stations_see_the_autopilot_and_the_bridge_through_the_router() {
    use std::io::{BufRead, BufReader, Read, Write};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut py = Command::new(common::python())
        .arg(root().join("tests/python/gcs_tcp.py"))
        .args(["--server-at", "127.0.0.1:0"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run the pymavlink TCP ground stations");
    let mut py_out = BufReader::new(py.stdout.take().expect("stdout"));
    let mut first = String::new();
    py_out.read_line(&mut first).expect("the server's address");
    let server: serde_json::Value = serde_json::from_str(&first).unwrap_or_else(|e| panic!("{e}: {first:?}"));
    let connect = server["server_at"].as_str().expect("server_at").to_string();
    let cfg = config_with(
        d,
        "px4-sitl.toml",
        &[("url = \"udpin:127.0.0.1:14540\"", "url = \"udpin:127.0.0.1:0\"")],
    );
    let mut text = std::fs::read_to_string(&cfg).unwrap();
    text.push_str(&format!(
        "\n[[gcs]]\nurl = \"tcpin:127.0.0.1:0\"\n\n[[gcs]]\nurl = \"tcp:{connect}\"\n\n[ground]\nallowed_system_ids = [255]\n"
    ));
    std::fs::write(&cfg, text).unwrap();
    let out = d.join("runs");
    let mut fly = fly_process(&["--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()], d);
    let api = fly.link_addr(Duration::from_secs(20));
    let listen = gcs_endpoint_addr_for(d, "tcpin:");
    let _sitl = sitl_process("px4", &format!("udpout:{api}"), d);
    writeln!(py.stdin.take().expect("stdin"), "{listen}").expect("tell the client where to connect");
    let mut stdout = Vec::new();
    py_out.read_to_end(&mut stdout).expect("the ground stations' JSON");
    let mut stderr = Vec::new();
    py.stderr.take().expect("stderr").read_to_end(&mut stderr).expect("stderr");
    let status = py.wait().expect("wait for pymavlink");
    let _ = fly.child.kill();
    let _ = fly.child.wait();
    let fly_log = read(&d.join("fly.stderr"));
    let r = python_json(&std::process::Output { status, stdout, stderr }, &fly_log);
    for side in ["client", "server"] {
        let s = &r[side];
        assert_eq!(s["autopilot"], 12, "{side}: PX4's HEARTBEAT through the router: {r}\n{fly_log}");
        assert_eq!(s["bridge"], 18, "{side}: the bridge's HEARTBEAT: {r}");
        assert_eq!(s["param"], 1.0, "{side}: PARAM_VALUE through the router: {r}");
    }
    assert!(fly_log.contains("TCP ground station connected"), "{fly_log}");
    assert!(fly_log.contains("connected to the TCP ground station"), "{fly_log}");
}
