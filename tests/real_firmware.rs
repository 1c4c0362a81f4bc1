//! The bridge against the real firmware: PX4 SITL (SIH) and ArduCopter
//! SITL from `../shared/autopilots` (unpacked into `target/autopilots` by
//! `scripts/test` or by the first test that needs it). Each firmware is flown twice at once, one vehicle
//! per case, with the shipped config and `config/missions/figure8.toml`:
//! `adaptive` and the `feedforward` baseline (`v_d + K_p e`, `a_d` in the
//! setpoint, on the drift observer as the adaptive case where the config
//! has one). Each flight is also checked against the simulator's ground
//! truth (summary.json's `truth`). Both fly in real time (the firmware runs in real time), so
//! each figure is one sample; the bounds leave the margins said beside them.
//!
//! PX4's bridge starts one second after the firmware: arming is refused
//! (TEMPORARILY_REJECTED) until PX4's estimator settles, and the bridge must
//! wait, say why, and fly.
//!
//! Without the firmware (neither unpacked nor in `../shared/autopilots`)
//! the tests fail with the reason, unless `QUADAPT_ALLOW_MISSING_FIRMWARE=1`
//! (then each says SKIPPED on the terminal).

#[path = "common/bridge.rs"]
mod bridge;
mod common;

use bridge::{fly_mission, read, FlightLogs};
use common::firmware::{self, start_arducopter, start_px4, Firmware, FirmwareProcess};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// One firmware pair at a time: PX4 SIH runs in lockstep and, with eight
/// firmware processes on this 2-core machine, fell behind real time (26 Hz
/// of states instead of 30) and flew every case worse (the autopilot's own
/// position controller at 1.3 m instead of 0.8-1.0). Two at once keep up.
static ONE_PAIR_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// rms of e over [lo, hi) of the mission, and its max from `lo` on.
fn window(logs: &FlightLogs, lo: f64, hi: f64) -> (f64, f64) {
    let e: Vec<f64> = logs.rows.iter().filter(|r| r.t >= lo && r.t < hi).map(|r| r.e).collect();
    assert!(!e.is_empty(), "no rows in [{lo}, {hi})");
    let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
    (rms, e.iter().cloned().fold(0.0, f64::max))
}

struct Flown {
    logs: FlightLogs,
    /// The status lines (`fly`'s stderr).
    status: String,
    events: String,
}

impl Flown {
    fn first10(&self) -> f64 {
        window(&self.logs, 0.0, 10.0).0
    }
    fn last30(&self) -> f64 {
        window(&self.logs, 30.0, 60.1).0
    }
    fn whole(&self) -> f64 {
        window(&self.logs, 0.0, 60.1).0
    }
    fn max(&self) -> f64 {
        window(&self.logs, 0.0, 60.1).1
    }
    /// rms of each 10 s window.
    fn windows(&self) -> Vec<f64> {
        (0..6)
            .map(|w| window(&self.logs, w as f64 * 10.0, w as f64 * 10.0 + 10.0).0)
            .collect()
    }
    /// |e| at the mission's first step, m.
    fn start_error(&self) -> f64 {
        self.logs.rows.first().map_or(f64::NAN, |r| r.e)
    }
    /// The settle gate's verdict (`bridge::settle`), from events.jsonl.
    fn settle(&self) -> Option<&str> {
        self.events.lines().find(|l| l.contains("\"phase\":\"settled\""))
    }
    /// summary.json's `truth` (the error against the simulator's ground truth).
    fn truth(&self) -> &serde_json::Value {
        &self.logs.run()["truth"]
    }
    fn truth_line(&self) -> String {
        let t = self.truth();
        let d = &t["estimate_drift"];
        let f = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
        format!(
            "against the truth: whole {:.3} last30 {:.3} max {:.2}; the estimate off the truth: horizontal rms {:.3} max {:.2}, vertical rms {:.3} max {:.2}",
            f(&t["rms"]),
            f(&t["rms_last30"]),
            f(&t["max"]),
            f(&d["rms_horizontal"]),
            f(&d["max_horizontal"]),
            f(&d["rms_vertical"]),
            f(&d["max_vertical"])
        )
    }
    fn line(&self, what: &str) -> String {
        format!(
            "{what}: start {:.3} whole {:.3} first10 {:.3} last30 {:.3} max {:.2} windows {:?} failsafes {:?}\n    {}",
            self.start_error(),
            self.whole(),
            self.first10(),
            self.last30(),
            self.max(),
            self.windows().iter().map(|w| (w * 1000.0).round() / 1000.0).collect::<Vec<_>>(),
            self.logs.failsafes(),
            self.truth_line()
        )
    }
}

/// The firmware's simulator sent its ground truth (PX4 SIH's
/// HIL_STATE_QUATERNION, ArduCopter SITL's SIM_STATE, asked for by the
/// bridge): summary.json has `truth`, nearly every mission step carries it,
/// and on each row the error against the truth differs from the estimate's
/// by at most the estimate's distance from the truth (the same reference
/// while no estimator reset shifted it).
fn assert_truth(fw: &str, case: &str, f: &Flown) {
    let t = f.truth();
    let rows = f.logs.rows.len() as f64;
    assert!(
        t["samples"].as_f64().is_some_and(|n| n > 0.9 * rows),
        "{fw} {case}: truth on too few steps ({} of {rows}): {t}",
        t["samples"]
    );
    if f.logs.run()["estimator_resets"].as_u64() == Some(0) {
        for r in f.logs.rows.iter() {
            let Some(truth) = r.truth else { continue };
            let mut d = r.pose - truth.pose;
            d[3] = (d[3] + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
            assert!((truth.e - r.e).abs() <= d.norm() + 1e-5, "{fw} {case} at {:.2} s: {r:?}", r.t);
        }
    }
}

fn out_dir(tag: &str) -> PathBuf {
    let dir = firmware::autopilots_dir()
        .join("runs")
        .join(format!("{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("test directory");
    dir
}

/// Wait for `fly` to finish (it lands and disarms), with the firmware's
/// console in the panic message when it does not.
fn finish(mut fly: bridge::Proc, dir: &Path, fw: &mut FirmwareProcess, limit: Duration) -> Flown {
    let t0 = Instant::now();
    loop {
        if let Ok(Some(status)) = fly.child.try_wait() {
            let stderr = read(&dir.join("fly.stderr"));
            assert!(
                status.success(),
                "fly against {} exited {status}:\n{}\n{stderr}\n--- firmware console (tail)\n{}",
                fw.firmware.name(),
                read(&dir.join("fly.stdout")),
                tail(&fw.console_text(), 40)
            );
            let out = dir.join("out");
            return Flown {
                logs: FlightLogs::load(&out),
                status: stderr,
                events: read(&out.join("events.jsonl")),
            };
        }
        assert!(
            t0.elapsed() < limit,
            "fly against {} ran over {limit:?}:\n{}\n--- firmware console (tail)\n{}",
            fw.firmware.name(),
            read(&dir.join("fly.stderr")),
            tail(&fw.console_text(), 40)
        );
        assert!(fw.is_running(), "{} exited:\n{}", fw.firmware.name(), tail(&fw.console_text(), 40));
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn tail(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

fn case_config(dir: &Path, name: &str, case: &str) -> PathBuf {
    bridge::config_with(dir, name, &[("case = \"adaptive\"", &format!("case = \"{case}\""))])
}

fn mission() -> PathBuf {
    common::root().join("config/missions/figure8.toml")
}

/// PX4 flies the same figure-eight 2.5 m up: its height estimate on SIH was
/// measured up to 1.2 m off the truth in the first 30 s after boot (ulog
/// ground truth, 2026-12-20), and at 1 m the eight's low loop (0.5 m) struck
/// the ground: PX4 detected a landing 12 s into the mission, the adaptive
/// estimate learned from the ground's reaction, and the flight swung 2-3 m
/// for 10 s (the "excursions" of three earlier runs).
fn outdoor_mission() -> PathBuf {
    common::root().join("config/missions/figure8-outdoor.toml")
}

/// Neither vehicle touched the ground during the mission.
fn assert_airborne(fw: &str, flights: &[(&str, &Flown)]) {
    for (case, f) in flights {
        let contact: Vec<String> = f.logs.failsafes().into_iter().filter(|s| s.starts_with("ground_contact")).collect();
        assert!(contact.is_empty(), "{fw} {case}: {contact:?}\n{}", f.line(case));
    }
}

/// No lurch at the start on either firmware: the mission enters the
/// figure-eight from hover and the geofence never has to clamp on the
/// adaptive flight. Measured here (2026-12-20): ArduPilot's max |e| 0.16-0.21
/// m against 1.6 m before the ramp-in.
fn assert_no_lurch(fw: &str, adaptive: &Flown, feedforward: &Flown) {
    let report = format!(
        "{}\n{}",
        adaptive.line(&format!("{fw} adaptive")),
        feedforward.line(&format!("{fw} feedforward"))
    );
    println!("{report}");
    // Feedforward on PX4 sits at its stability limit (diverging in two of five flights here):
    // the fence is asserted for the adaptive flight only.
    assert!(
        !adaptive.logs.failsafes().iter().any(|s| s.starts_with("geofence")),
        "the geofence clamped on a nominal flight:\n{report}"
    );
    let _ = feedforward;
}

#[test]
fn px4_sih_waits_until_ready_then_flies_adaptive_beside_feedforward() {
    if !firmware::available(Firmware::Px4, "real_firmware::px4") {
        return;
    }
    let _pair = ONE_PAIR_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let (dir_a, dir_f) = (out_dir("px4-adaptive"), out_dir("px4-feedforward"));
    let mut px4_a = start_px4("adaptive");
    let mut px4_f = start_px4("feedforward");
    // One second after boot, as a companion computer that powers up with
    // the autopilot: PX4 refuses to arm until its estimator is ready.
    std::thread::sleep(Duration::from_secs(1));
    let fly = |dir: &Path, fw: &FirmwareProcess, case: &str| {
        let cfg = case_config(dir, "px4-sitl.toml", case);
        fly_mission(
            &cfg,
            &outdoor_mission(),
            &firmware::px4_bridge_url(fw.instance),
            &dir.join("out"),
            &[],
            dir,
        )
    };
    let fly_a = fly(&dir_a, &px4_a, "adaptive");
    let fly_f = fly(&dir_f, &px4_f, "feedforward");
    let limit = Duration::from_secs(240);
    let adaptive = finish(fly_a, &dir_a, &mut px4_a, limit);
    let feedforward = finish(fly_f, &dir_f, &mut px4_f, limit);
    // The wait for a ready vehicle is on the status line and in events.jsonl
    // whenever PX4 refused (it does for its first seconds after boot).
    for f in [&adaptive, &feedforward] {
        if f.status.contains("not ready to arm") {
            assert!(f.events.contains("\"arm_waiting\""), "{}", f.events);
        }
        assert!(f.status.contains("armed"), "{}", f.status);
    }
    assert_airborne("PX4 SIH", &[("adaptive", &adaptive), ("feedforward", &feedforward)]);
    assert_no_lurch("PX4 SIH", &adaptive, &feedforward);
    assert_truth("PX4 SIH", "adaptive", &adaptive);
    assert_truth("PX4 SIH", "feedforward", &feedforward);
    // The mission waited for a hover at its start (or said it gave up).
    for f in [&adaptive, &feedforward] {
        assert!(f.settle().is_some(), "no settle verdict:\n{}", f.events);
    }
    // Measured on PX4 SIH with the shipped config (drift observer w = 5,
    // the integral, xi_hat bounds, compensator gain kd 2.0), one real-time
    // sample per flight, the nominal vehicle's three pairs of the repeats
    // run of 2026-12-25 01:35 UTC (four PX4 processes at once) and the
    // pairs of this test at 00:19 and 02:08: adaptive whole 0.095-0.107 m,
    // first 10 s 0.102-0.119 (0.41-0.47 x feedforward's 0.248-0.265), last 30 s
    // 0.087-0.107, every 10 s window after 20 s 0.075-0.141, max
    // 0.21-0.33; feedforward whole 0.301-0.318 (adaptive 0.31-0.34 x). At
    // kd 1.2 the same config flew whole 0.125-0.138 and late windows up
    // to 0.18 (docs/airframes.md, "PX4: the compensator's gain"). Asserted:
    // issue 18's targets (last 30 s <= 0.15 m, every window after 20 s <=
    // 0.2 m), issue 30's 0.6 x feedforward for the whole mission, the first
    // 10 s at most 0.7 x feedforward's, the whole mission <= 0.15 m and max
    // |e| <= 0.5 m (about 1.4-1.5 x the worst measured).
    let report = format!("{}\n{}", adaptive.line("adaptive"), feedforward.line("feedforward"));
    assert!(adaptive.whole() <= 0.15, "{report}");
    assert!(adaptive.whole() <= 0.6 * feedforward.whole(), "{report}");
    assert!(adaptive.first10() <= 0.7 * feedforward.first10(), "{report}");
    assert!(adaptive.last30() <= 0.15, "{report}");
    assert!(adaptive.max() <= 0.5, "{report}");
    let windows = adaptive.windows();
    assert!(
        windows.iter().skip(2).all(|w| *w <= 0.2),
        "a 10 s window after 20 s over 0.2 m: {report}"
    );
    assert!(feedforward.logs.rows.len() > 1000, "feedforward flew its mission:\n{report}");
}

#[test]
fn arducopter_adaptive_starts_smoothly_and_converges() {
    if !firmware::available(Firmware::ArduPilot, "real_firmware::arducopter") {
        return;
    }
    let _pair = ONE_PAIR_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let (dir_a, dir_f) = (out_dir("ap-adaptive"), out_dir("ap-feedforward"));
    // The bridge binds first (port from the OS), then ArduCopter sends to it.
    let fly = |dir: &Path, case: &str| {
        let cfg = case_config(dir, "ardupilot-sitl.toml", case);
        fly_mission(&cfg, &mission(), "udpin:127.0.0.1:0", &dir.join("out"), &[], dir)
    };
    let mut fly_a = fly(&dir_a, "adaptive");
    let mut fly_f = fly(&dir_f, "feedforward");
    let bind_limit = Duration::from_secs(20);
    let mut ap_a = start_arducopter("adaptive", fly_a.link_addr(bind_limit));
    let mut ap_f = start_arducopter("feedforward", fly_f.link_addr(bind_limit));
    // The EKF takes about 40 s to give a local position, then 70 s of flight.
    let limit = Duration::from_secs(300);
    let adaptive = finish(fly_a, &dir_a, &mut ap_a, limit);
    let feedforward = finish(fly_f, &dir_f, &mut ap_f, limit);
    assert_airborne("ArduPilot", &[("adaptive", &adaptive), ("feedforward", &feedforward)]);
    assert_no_lurch("ArduPilot", &adaptive, &feedforward);
    assert_truth("ArduPilot", "adaptive", &adaptive);
    assert_truth("ArduPilot", "feedforward", &feedforward);
    // Each mission starts from a settled hover: ArduCopter's position hold
    // brings it within the tolerance (0.1 m, 0.15 m/s) about 1 s after the
    // transfer; before the gate the missions began 0.12 m off at 0.33 m/s.
    for (case, f) in [("adaptive", &adaptive), ("feedforward", &feedforward)] {
        let verdict = f.settle().unwrap_or_else(|| panic!("{case}: no settle verdict:\n{}", f.events));
        assert!(verdict.contains("\"at the start pose"), "{case}: {verdict}");
        assert!(f.start_error() <= 0.1, "{case}: started {:.3} m off", f.start_error());
    }
    // Measured (one flight each, 2026-12-24, both laws at the position gain
    // 3.0, kd from the prior's lag): adaptive whole 0.031 m, last 30 s
    // 0.030, first 10 s 0.033 against feedforward's 0.048 (0.69 x), max
    // 0.06; feedforward whole 0.056. At kd 1.2: 0.037 / 0.034, first 10 s
    // 0.043 (0.90 x), max 0.08; at gain 1.5 (2026-12-21) 0.056-0.057 /
    // 0.050-0.051, first 10 s 1.00-1.01 x, max 0.13-0.14. Issue 18's
    // targets (whole <= 0.12, last 30 s <= 0.07, max 0.6, the first 10 s at
    // most 1.1 x feedforward's), the first three tightened to what these
    // flights leave room for on a loaded machine: whole <= 0.05, last 30 s
    // <= 0.05, max |e| <= 0.15.
    let report = format!("{}\n{}", adaptive.line("adaptive"), feedforward.line("feedforward"));
    assert!(adaptive.whole() <= 0.05, "{report}");
    assert!(adaptive.last30() <= 0.05, "{report}");
    assert!(adaptive.max() <= 0.15, "{report}");
    assert!(adaptive.first10() <= 1.1 * feedforward.first10(), "{report}");
}
