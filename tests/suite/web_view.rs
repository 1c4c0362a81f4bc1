//! The web view in a real browser and over plain HTTP.
//!
//! - headless Chromium (the distribution's package, installed by `scripts/test`)
//!   driven by puppeteer-core (npm, installed into `target/js` by `scripts/test`
//!   or here on first use) opens the page of `quadapt demo --web
//!   127.0.0.1:0` during its SITL flight, samples it twice and sees the
//!   plots' data and values move, finds no console or page error and no
//!   failed request, and saves a screenshot under `target/web-view/`; then
//!   `quadapt view` replays the finished run directory in the same browser;
//! - `quadapt sitl --web` streams the vehicle's truth (server-sent events
//!   read over a raw TCP socket);
//! - a non-loopback `--web` is refused unless `--web-allow-remote`.
//!
//! A machine without `chromium` (or `node`) fails the browser test with the
//! install command, unless `QUADAPT_ALLOW_MISSING_DEPS=1` (then it says
//! SKIPPED on the terminal).

use crate::common;

use common::Reaped;
use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// The puppeteer-core release `scripts/test` installs.
const PUPPETEER_CORE: &str = "puppeteer-core@24.43.1";

fn works(cmd: &Path, arg: &str) -> bool {
    Command::new(cmd)
        .arg(arg)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// `name`'s full path on `PATH` (the browser launcher wants one).
fn on_path(name: &str) -> Option<PathBuf> {
    std::env::split_paths(&std::env::var_os("PATH")?)
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

/// What is missing and the command that installs it.
type Missing = (&'static str, &'static str);

/// (chromium, puppeteer-core's package dir). A missing browser or node
/// fails the test with the install command, or, with
/// `QUADAPT_ALLOW_MISSING_DEPS=1`, says SKIPPED and gives `None`.
fn browser(test: &str) -> Option<(PathBuf, PathBuf)> {
    static FOUND: OnceLock<Result<(PathBuf, PathBuf), Missing>> = OnceLock::new();
    let found = FOUND.get_or_init(|| {
        let chromium = std::env::var_os("QUADAPT_CHROMIUM")
            .map(PathBuf::from)
            .into_iter()
            .chain(["chromium", "chromium-browser"].iter().filter_map(|n| on_path(n)))
            .find(|c| works(c, "--version"))
            .ok_or(("chromium (or $QUADAPT_CHROMIUM)", "sudo apt-get install chromium"))?;
        let (_, module) = common::node_package("puppeteer-core", PUPPETEER_CORE).ok_or(("node", common::NODE_INSTALL))?;
        Ok((chromium, module))
    });
    match found {
        Ok(f) => Some(f.clone()),
        Err((what, install)) => {
            common::missing_dependency(test, what, install);
            None
        }
    }
}

/// Lines of a child's stream, read on a thread.
fn lines_of(stream: impl Read + Send + 'static) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// Wait for the `web view: http://...` line; returns the URL and the lines seen.
fn web_url(lines: &mpsc::Receiver<String>, within: Duration) -> (String, Vec<String>) {
    let deadline = Instant::now() + within;
    let mut seen = Vec::new();
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        match lines.recv_timeout(left) {
            Ok(l) => {
                if let Some(rest) = l.strip_prefix("web view: ") {
                    let url = rest.split_whitespace().next().unwrap_or("").to_string();
                    return (url, seen);
                }
                seen.push(l);
            }
            Err(_) => break,
        }
    }
    panic!("no `web view:` line within {within:?}; saw:\n{}", seen.join("\n"));
}

/// Run the page script: two samples `gap_ms` apart, the errors, a screenshot.
fn sample_page(chromium: &Path, puppeteer: &Path, url: &str, shot: &Path, gap_ms: u64) -> Value {
    let out = Command::new("node")
        .arg(common::root().join("tests/js/web_view.js"))
        .arg(url)
        .arg(shot)
        .arg(gap_ms.to_string())
        .env("QUADAPT_PUPPETEER", puppeteer)
        .env("QUADAPT_CHROMIUM", chromium)
        .stderr(Stdio::inherit())
        .output()
        .expect("run node");
    let v: Value =
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("web_view.js: {e}: {}", String::from_utf8_lossy(&out.stdout)));
    assert!(v.get("fatal").is_none(), "web_view.js failed: {}", v["fatal"]);
    assert!(out.status.success(), "web_view.js exit {:?}", out.status);
    assert_eq!(v["errors"], Value::Array(vec![]), "the page reported errors: {:#}", v["errors"]);
    let png = std::fs::read(shot).expect("the screenshot");
    assert!(
        png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 20_000,
        "a screenshot of {} bytes",
        png.len()
    );
    v
}

fn xi(v: &Value) -> Vec<f64> {
    v["xi"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default()
}

#[test]
fn the_live_page_updates_during_a_sitl_flight_and_replays_the_run() {
    let Some((chromium, puppeteer)) = browser("web_view::the_live_page_updates_during_a_sitl_flight_and_replays_the_run") else {
        return;
    };
    let shots = common::root().join("target").join("web-view");
    std::fs::create_dir_all(&shots).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut demo = Reaped(
        Command::new(common::quadapt_bin())
            .args([
                "demo",
                "--no-baselines",
                "--no-plots",
                "--duration",
                "25",
                "--web",
                "127.0.0.1:0",
                "--out",
            ])
            .arg(&run)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start quadapt demo"),
    );
    let lines = lines_of(demo.0.stderr.take().unwrap());
    let (url, _) = web_url(&lines, Duration::from_secs(20));
    assert!(url.starts_with("http://127.0.0.1:"), "{url}");

    let live = sample_page(&chromium, &puppeteer, &url, &shots.join("live.png"), 1500);
    let (a, b) = (&live["first"], &live["second"]);
    assert_eq!(a["mode"], "live");
    assert_eq!(b["phase"], "mission", "{b:#}");
    let (na, nb) = (a["samples"].as_u64().unwrap(), b["samples"].as_u64().unwrap());
    // 10 Hz for 1.5 s: at least a few more samples, however loaded the machine.
    assert!(nb >= na + 3, "samples {na} -> {nb}");
    assert!(
        b["t"].as_f64().unwrap() > a["t"].as_f64().unwrap() + 0.3,
        "t {} -> {}",
        a["t"],
        b["t"]
    );
    assert!(
        b["redraws"].as_u64().unwrap() > a["redraws"].as_u64().unwrap(),
        "the plots were not redrawn"
    );
    assert_ne!(xi(a), xi(b), "xi_hat did not move between samples");
    assert_eq!(xi(b).len(), 8);
    assert_ne!(a["readout_t"], b["readout_t"], "the shown time did not change");
    // 1 XY canvas + altitude + error + 8 xi charts (each uPlot draws one canvas).
    assert!(b["canvases"].as_u64().unwrap() >= 11, "{}", b["canvases"]);
    // xi_hat beside the SITL plant's true xi: no cell left empty.
    let cells: Vec<&str> = b["xi_cells"].as_array().unwrap().iter().filter_map(Value::as_str).collect();
    assert_eq!(cells.len(), 16);
    assert!(cells.iter().all(|c| c.parse::<f64>().is_ok()), "{cells:?}");
    assert!(b["events"].as_u64().unwrap() >= 5, "the timeline holds the flight's status lines");

    // The flight ends by itself; the run directory is complete.
    let deadline = Instant::now() + Duration::from_secs(90);
    let status = loop {
        if let Some(s) = demo.0.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "demo did not finish");
        std::thread::sleep(Duration::from_millis(200));
    };
    let rest: Vec<String> = lines.try_iter().collect();
    assert!(status.success(), "demo failed: {}", rest.join("\n"));

    let mut view = Reaped(
        Command::new(common::quadapt_bin())
            .args(["view", "--web", "127.0.0.1:0", "--duration", "60"])
            .arg(&run)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start quadapt view"),
    );
    let vlines = lines_of(view.0.stderr.take().unwrap());
    let (vurl, _) = web_url(&vlines, Duration::from_secs(10));
    let replay = sample_page(&chromium, &puppeteer, &vurl, &shots.join("replay.png"), 300);
    let r = &replay["second"];
    assert_eq!(r["mode"], "replay");
    assert_eq!(r["closed"], true);
    let log = std::fs::read_to_string(run.join("log.csv")).unwrap();
    let rows = log.lines().count() as u64 - 1;
    assert_eq!(r["samples"].as_u64().unwrap(), rows, "every row of a short log is replayed");
    // xi1..xi8 are columns 17..25 of the last row.
    let last: Vec<f64> = log.lines().last().unwrap().split(',').map(|c| c.parse().unwrap()).collect();
    assert_eq!(xi(r).len(), 8);
    for (shown, logged) in xi(r).iter().zip(&last[17..25]) {
        assert!((shown - logged).abs() < 1e-9, "replayed xi {shown} vs the log's {logged}");
    }
    let _ = view.0.kill();
}

/// Up to `n` SSE `data:` payloads from `url`'s `/api/stream`, over a raw socket.
fn sse_payloads(addr: &str, n: usize, within: Duration) -> Vec<Value> {
    let mut s = std::net::TcpStream::connect(addr).expect("connect to the web view");
    s.set_read_timeout(Some(Duration::from_millis(500))).unwrap();
    // HTTP/1.0: the stream comes unchunked, one `data:` line per event.
    s.write_all(b"GET /api/stream HTTP/1.0\r\nHost: test\r\n\r\n").unwrap();
    let deadline = Instant::now() + within;
    let mut text = String::new();
    let mut buf = [0u8; 65536];
    let mut out = Vec::new();
    while out.len() < n && Instant::now() < deadline {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(k) => text.push_str(&String::from_utf8_lossy(&buf[..k])),
            Err(_) => {}
        }
        while let Some(end) = text.find('\n') {
            let line: String = text.drain(..=end).collect();
            if let Some(data) = line.trim_end().strip_prefix("data: ") {
                out.push(serde_json::from_str(data).expect("an SSE payload is JSON"));
            }
        }
    }
    out
}

#[test]
fn sitl_web_streams_the_vehicle_truth() {
    let mut sitl = Reaped(
        Command::new(common::quadapt_bin())
            .args([
                "sitl",
                "--api",
                "udpin:127.0.0.1:0",
                "--gcs",
                "none",
                "--duration",
                "20",
                "--web",
                "127.0.0.1:0",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start quadapt sitl"),
    );
    let lines = lines_of(sitl.0.stderr.take().unwrap());
    let (url, _) = web_url(&lines, Duration::from_secs(10));
    let addr = url.trim_start_matches("http://").trim_end_matches('/').to_string();
    let events = sse_payloads(&addr, 6, Duration::from_secs(10));
    assert!(events.len() >= 6, "{} SSE events", events.len());
    let samples: Vec<&Value> = events.iter().flat_map(|e| e["samples"].as_array().into_iter().flatten()).collect();
    assert!(samples.len() >= 4, "{} samples", samples.len());
    let ts: Vec<f64> = samples.iter().filter_map(|s| s["t"].as_f64()).collect();
    assert!(ts.windows(2).all(|w| w[1] > w[0]), "simulated time moves on: {ts:?}");
    let last = samples.last().unwrap();
    assert_eq!(last["pose"].as_array().unwrap().len(), 4);
    assert_eq!(last["reference"], Value::Null, "the SITL knows no reference");
    let xi_true = last["xi_true"].as_array().expect("the true xi");
    assert!((xi_true[0].as_f64().unwrap() - 0.15).abs() < 1e-9, "{xi_true:?}");
    let phase = events.last().unwrap()["phase"].as_str().unwrap().to_string();
    assert!(phase.contains("disarmed"), "{phase}");
    let _ = sitl.0.kill();
}

#[test]
fn a_non_loopback_web_address_is_refused_without_the_explicit_option() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = Command::new(common::quadapt_bin())
        .args(["demo", "--no-baselines", "--duration", "5", "--web", "0.0.0.0:0", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("not a loopback address") && err.contains("--web-allow-remote"),
        "{err}"
    );
    assert!(!out.exists(), "nothing started, nothing written");
    let o = Command::new(common::quadapt_bin())
        .args(["view", "--web", "0.0.0.0:0"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--web-allow-remote"));
    // `--web-allow-remote` alone means nothing: clap refuses it without --web.
    let o = Command::new(common::quadapt_bin())
        .args(["fly", "--config", "config/px4-sitl.toml", "--web-allow-remote"])
        .current_dir(common::root())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
}
