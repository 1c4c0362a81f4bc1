//! `quadapt sitl` against third-party MAVLink clients: MAVSDK-Python (PX4
//! and ArduPilot flavours) and pymavlink, plus the CLI's port layout and the
//! CPU use of one instance.

use crate::common;

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A `quadapt sitl` child process, killed when dropped.
struct Sitl {
    child: Child,
    api: SocketAddr,
}

impl Sitl {
    /// Start with `--api udpout:127.0.0.1:PORT` on an ephemeral local port.
    fn start(vehicle: &str, client_port: u16, extra: &[&str]) -> Sitl {
        let api = format!("udpout:127.0.0.1:{client_port}");
        let mut args = vec![
            "sitl",
            "--vehicle",
            vehicle,
            "--api",
            &api,
            "--api-bind",
            "127.0.0.1:0",
            "--gcs",
            "none",
        ];
        args.extend_from_slice(extra);
        Sitl::spawn(&args)
    }

    /// Start with `--api udpin:127.0.0.1:0`: it binds a port the OS
    /// chooses, says it on its first line, and answers the client that
    /// speaks to it first.
    fn listening(vehicle: &str) -> Sitl {
        Sitl::spawn(&["sitl", "--vehicle", vehicle, "--api", "udpin:127.0.0.1:0", "--gcs", "none"])
    }

    fn spawn(args: &[&str]) -> Sitl {
        let mut child = Command::new(common::quadapt_bin())
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start quadapt sitl");
        let stdout = child.stdout.take().expect("stdout");
        let mut line = String::new();
        BufReader::new(stdout).read_line(&mut line).expect("read the first line");
        let api = line
            .split_whitespace()
            .find_map(|w| w.strip_prefix("api="))
            .unwrap_or_else(|| panic!("no api= in {line:?}"))
            .parse()
            .expect("api address");
        Sitl { child, api }
    }

    /// CPU seconds (user + system) the process has used so far (Linux).
    fn cpu_seconds(&self) -> f64 {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.child.id())).expect("read /proc/PID/stat");
        // Fields after the parenthesised command name; utime and stime are 14 and 15.
        let rest = &stat[stat.rfind(')').expect("stat format") + 2..];
        let f: Vec<&str> = rest.split_whitespace().collect();
        let ticks: f64 = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
        // USER_HZ is 100 on every Linux configuration we run on.
        ticks / 100.0
    }
}

impl Drop for Sitl {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn json_line(out: &str) -> serde_json::Value {
    let line = out
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON in output:\n{out}"));
    serde_json::from_str(line).expect("JSON result line")
}

#[test]
fn mavsdk_flies_px4_offboard_velocity() {
    if !common::python_ready("sitl_interop::mavsdk_flies_px4_offboard_velocity") {
        return;
    }
    let sitl = Sitl::listening("px4");
    let out = common::run_python("sitl_mavsdk.py", &["--connect", &sitl.api.to_string(), "--vehicle", "px4"]);
    let r = json_line(&out);
    eprintln!("{r}");
    // The script fails on its own checks; these restate the key numbers.
    let v = r["mean_velocity_ned"].as_array().expect("velocity");
    assert!((v[0].as_f64().unwrap() - 1.0).abs() < 0.15, "{r}");
    assert!((v[1].as_f64().unwrap() - 0.5).abs() < 0.15, "{r}");
    assert_eq!(r["mode_after_takeoff"], "HOLD");
    assert_eq!(r["mode_after_offboard_stop"], "HOLD");
    assert_eq!(r["home_ok"], true);
}

#[test]
fn mavsdk_flies_ardupilot_guided_velocity() {
    if !common::python_ready("sitl_interop::mavsdk_flies_ardupilot_guided_velocity") {
        return;
    }
    let sitl = Sitl::listening("ardupilot");
    let out = common::run_python("sitl_mavsdk.py", &["--connect", &sitl.api.to_string(), "--vehicle", "ardupilot"]);
    let r = json_line(&out);
    eprintln!("{r}");
    let v = r["mean_velocity_ned"].as_array().expect("velocity");
    assert!((v[0].as_f64().unwrap() - 1.0).abs() < 0.15, "{r}");
    assert!((v[1].as_f64().unwrap() - 0.5).abs() < 0.15, "{r}");
}

#[test]
fn pymavlink_checks_px4_messages_rates_and_failsafe() {
    if !common::python_ready("sitl_interop::pymavlink_checks_px4_messages_rates_and_failsafe") {
        return;
    }
    let client = common::PythonListener::start("sitl_pymavlink.py", &["--port", "0"]);
    let _sitl = Sitl::start("px4", client.addr.port(), &[]);
    let out = client.finish();
    let r = json_line(&out);
    eprintln!("{r}");
    let fs = r["offboard_loss_statustext_s"].as_f64().unwrap();
    assert!((0.95..=1.3).contains(&fs), "{r}");
    assert_eq!(r["rate_after_interval_hz"]["ATTITUDE"], 0.0);
}

#[test]
fn pymavlink_checks_ardupilot_copter_conventions() {
    if !common::python_ready("sitl_interop::pymavlink_checks_ardupilot_copter_conventions") {
        return;
    }
    let client = common::PythonListener::start("sitl_pymavlink_ardupilot.py", &["--port", "0"]);
    let _sitl = Sitl::start("ardupilot", client.addr.port(), &[]);
    let out = client.finish();
    let r = json_line(&out);
    eprintln!("{r}");
    let stop = r["guided_stop_after_s"].as_f64().unwrap();
    assert!((3.0..=4.5).contains(&stop), "{r}");
}

/// Default ports follow PX4 SITL: instance N binds 14580+N, sends to 14540+N.
#[test]
fn instance_offsets_ports_and_system_id() {
    // Instance 37 keeps clear of a PX4 or another test on the usual ports.
    let client = std::net::UdpSocket::bind("127.0.0.1:14577").expect("bind 14540+37");
    client.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    let sitl = Sitl::spawn(&["sitl", "--instance", "37", "--gcs", "none"]);
    assert_eq!(sitl.api.port(), 14617);
    let mut buf = [0u8; 2048];
    let (n, from) = client.recv_from(&mut buf).expect("PX4 SITL sends unasked");
    assert_eq!(from.port(), 14617);
    let mut d = quadapt::codec::mavlink::FrameDecoder::new();
    let mut frames = Vec::new();
    quadapt::codec::mavlink::decode_datagram(&mut d, &buf[..n], &mut frames);
    assert!(!frames.is_empty());
    assert_eq!(frames[0].header.system_id, 38);
}

/// One instance at 250 Hz physics with the default streams; the target is
/// 2 % of a core, the bound leaves room for two shared, noisy cores.
#[test]
fn cpu_use_of_one_instance_is_small() {
    // Bound first, so no other test's ephemeral port can take it meanwhile.
    let sink = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind sink");
    let port = sink.local_addr().unwrap().port();
    sink.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
    let sitl = Sitl::start("px4", port, &[]);
    // Started (its start-up is not what is measured) once it streams.
    let mut buf = [0u8; 2048];
    let started = Instant::now();
    while sink.recv_from(&mut buf).is_err() {
        assert!(started.elapsed() < Duration::from_secs(20), "the SITL sent nothing within 20 s");
    }
    let (c0, t0) = (sitl.cpu_seconds(), Instant::now());
    // Drain what it sends so the socket buffer never fills.
    let mut datagrams = 0u64;
    while t0.elapsed() < Duration::from_secs(10) {
        if sink.recv_from(&mut buf).is_ok() {
            datagrams += 1;
        }
    }
    let pct = 100.0 * (sitl.cpu_seconds() - c0) / t0.elapsed().as_secs_f64();
    eprintln!("quadapt sitl: {pct:.2} % of a core, {datagrams} datagrams in 10 s");
    assert!(datagrams > 1000, "{datagrams}");
    assert!(pct < 10.0, "{pct:.2} % of a core");
}

/// Bad options end with exit code 1 and a message naming what is wrong.
#[test]
fn bad_options_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let faults = dir.path().join("f.toml");
    std::fs::write(&faults, "[uplink]\nloss_pct = 150.0\n").unwrap();
    let faults = faults.to_str().unwrap().to_string();
    for (args, needle) in [
        (vec!["sitl", "--api", "tcpout:127.0.0.1:5760"], "udpout"),
        (vec!["sitl", "--gcs", "none", "--faults", faults.as_str()], "uplink.loss_pct"),
        (
            vec!["sitl", "--gcs", "none", "--physics-hz", "10", "--api-bind", "127.0.0.1:0"],
            "physics_hz",
        ),
        (vec!["sitl", "--profile", "no/such/profile.toml"], "cannot read"),
    ] {
        let out = Command::new(common::quadapt_bin()).args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}
