//! Other airframes on the real firmware, each flown with the one shipped
//! config of its firmware (not retuned): ArduCopter SITL's `hexa`
//! (`FRAME_CLASS` 2, `FRAME_TYPE` 0) and `y6` (`FRAME_CLASS` 5, `FRAME_TYPE` 0), PX4 SIH
//! with 30 % more mass (`SIH_MASS` 1.3) and twice the drag (`SIH_KDV` 2).
//! Every frame flies `adaptive` and the `feedforward` baseline side by
//! side, one firmware process each, and the table of both against the
//! estimate and against the simulator's ground truth is printed
//! (docs/airframes.md keeps it with the command that flew it).
//!
//! The two firmware take turns (four processes at a time), so that this
//! file fits beside tests/real_firmware.rs, which flies its own pairs.
//! Each figure is one real-time sample on a shared machine.

#[path = "common/bridge.rs"]
mod bridge;
mod common;

use bridge::{fly_mission, read, FlightLogs};
use common::faults::px4_param_set;
use common::firmware::{self, start_arducopter_frame, start_px4, Firmware, FirmwareProcess};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

static ONE_FIRMWARE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

const CASES: [&str; 2] = ["adaptive", "feedforward"];

fn out_dir(tag: &str) -> PathBuf {
    let dir = firmware::autopilots_dir()
        .join("runs")
        .join(format!("frames-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("test directory");
    dir
}

fn case_config(dir: &Path, name: &str, case: &str) -> PathBuf {
    bridge::config_with(dir, name, &[("case = \"adaptive\"", &format!("case = \"{case}\""))])
}

fn tail(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// Wait for `fly` to land and exit; the firmware's console in the panic message otherwise.
fn finish(mut fly: bridge::Proc, dir: &Path, fw: &mut FirmwareProcess, limit: Duration) -> FlightLogs {
    let t0 = Instant::now();
    loop {
        if let Ok(Some(status)) = fly.child.try_wait() {
            assert!(
                status.success(),
                "fly against {} exited {status}:\n{}\n--- firmware console (tail)\n{}",
                fw.firmware.name(),
                read(&dir.join("fly.stderr")),
                tail(&fw.console_text(), 40)
            );
            return FlightLogs::load(&dir.join("out"));
        }
        assert!(
            t0.elapsed() < limit,
            "fly against {} ran over {limit:?}:\n{}",
            fw.firmware.name(),
            read(&dir.join("fly.stderr"))
        );
        assert!(fw.is_running(), "{} exited:\n{}", fw.firmware.name(), tail(&fw.console_text(), 40));
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// rms of `f(row)` over rows with `lo <= t < hi`.
fn rms(logs: &FlightLogs, lo: f64, hi: f64, f: impl Fn(&quadapt::log::LogRow) -> Option<f64>) -> f64 {
    let v: Vec<f64> = logs.rows.iter().filter(|r| r.t >= lo && r.t < hi).filter_map(f).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// One row of the table: the estimate's error whole / last 30 s / max and
/// its yaw rms, the same against the truth, and the estimate's horizontal
/// distance from the truth.
struct Row {
    frame: String,
    case: &'static str,
    whole: f64,
    last30: f64,
    max: f64,
    yaw: f64,
    truth_whole: f64,
    truth_last30: f64,
    drift_h: f64,
    drift_v: f64,
    failsafes: Vec<String>,
}

impl Row {
    fn of(frame: &str, case: &'static str, logs: &FlightLogs) -> Row {
        let end = logs.rows.last().map_or(0.0, |r| r.t) + 0.1;
        let t = &logs.run()["truth"];
        Row {
            frame: frame.to_string(),
            case,
            whole: rms(logs, 0.0, end, |r| Some(r.e)),
            last30: rms(logs, end - 30.1, end, |r| Some(r.e)),
            max: logs.rows.iter().map(|r| r.e).fold(0.0, f64::max),
            yaw: rms(logs, 0.0, end, |r| {
                let d = r.reference[3] - r.pose[3];
                Some((d + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI)
            }),
            truth_whole: rms(logs, 0.0, end, |r| r.truth.map(|t| t.e)),
            truth_last30: rms(logs, end - 30.1, end, |r| r.truth.map(|t| t.e)),
            drift_h: t["estimate_drift"]["rms_horizontal"].as_f64().unwrap_or(f64::NAN),
            drift_v: t["estimate_drift"]["rms_vertical"].as_f64().unwrap_or(f64::NAN),
            failsafes: logs.failsafes(),
        }
    }

    fn line(&self) -> String {
        format!(
            "| {} | {} | {:.3} / {:.3} | {:.2} | {:.3} | {:.3} / {:.3} | {:.3} / {:.3} | {} |",
            self.frame,
            self.case,
            self.whole,
            self.last30,
            self.max,
            self.yaw,
            self.truth_whole,
            self.truth_last30,
            self.drift_h,
            self.drift_v,
            if self.failsafes.is_empty() {
                "-".to_string()
            } else {
                self.failsafes.join("; ")
            }
        )
    }
}

fn print_table(fw: &str, rows: &[Row]) -> String {
    let mut t = format!(
        "{fw}, shipped config, one real-time flight each:\n\
         | frame | case | e rms whole / last 30 s (m) | max (m) | yaw rms (rad) | against the truth: whole / last 30 s (m) | estimate off the truth, rms horizontal / vertical (m) | failsafes |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- |\n"
    );
    for r in rows {
        t.push_str(&r.line());
        t.push('\n');
    }
    println!("{t}");
    t
}

/// Every flight flew its mission, on the truth as well as the estimate,
/// and on every frame the adaptive law tracks the estimate closer than the
/// feed-forward baseline flown beside it (measured 1.5-3 x closer,
/// docs/airframes.md).
fn assert_flown(table: &str, rows: &[Row], logs: &[FlightLogs]) {
    for pair in rows.chunks(2) {
        if let [a, f] = pair {
            assert!(a.case == "adaptive" && f.case == "feedforward", "rows out of order\n{table}");
            assert!(
                a.whole < f.whole,
                "{}: adaptive {:.3} m against feedforward {:.3} m\n{table}",
                a.frame,
                a.whole,
                f.whole
            );
        }
    }
    for (r, l) in rows.iter().zip(logs) {
        assert!(l.rows.len() > 1000, "{} {}: {} rows\n{table}", r.frame, r.case, l.rows.len());
        assert!(
            r.whole.is_finite() && r.truth_whole.is_finite(),
            "{} {}: no truth\n{table}",
            r.frame,
            r.case
        );
        assert!(
            !r.failsafes.iter().any(|f| f.starts_with("ground_contact")),
            "{} {} touched the ground\n{table}",
            r.frame,
            r.case
        );
        // No fault is injected: a reset taken here is a motion the vehicle
        // flew, which the jump gate would shift out of the reference (it did
        // on PX4 SIH before the gate read the observed drift: 1-6 a flight).
        let resets = l.summary["runs"][0]["estimator_resets"].as_u64().unwrap_or(0);
        assert_eq!(
            resets, 0,
            "{} {}: {resets} estimator resets taken without a fault\n{table}",
            r.frame, r.case
        );
    }
}

#[test]
fn arducopter_hexa_and_y6_fly_on_the_shipped_config() {
    if !firmware::available(Firmware::ArduPilot, "real_firmware_frames::arducopter") {
        return;
    }
    let _turn = ONE_FIRMWARE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    // The frame class and type ArduPilot's Tools/autotest gives these
    // models (default_params/copter-hexa.parm, copter-y6.parm; FRAME_TYPE
    // 0 as copter.parm sets it: SITL's `quad` and `hexa` are + frames),
    // without the attitude tuning those files add: the firmware's own
    // loops stay as copter.parm sets them for the quad. Measured here, a
    // type that does not match the model mixes its motors wrongly: `y6`
    // with FRAME_TYPE 10 struck the ground again and again after take-off,
    // `hexa` with FRAME_TYPE 1 (X) flew with a standing yaw error
    // (docs/airframes.md).
    let frames = [("hexa", "FRAME_CLASS 2\nFRAME_TYPE 0\n"), ("y6", "FRAME_CLASS 5\nFRAME_TYPE 0\n")];
    let mission = common::root().join("config/missions/figure8.toml");
    let mut running = Vec::new();
    for (model, params) in frames {
        for case in CASES {
            let dir = out_dir(&format!("ap-{model}-{case}"));
            let cfg = case_config(&dir, "ardupilot-sitl.toml", case);
            let mut fly = fly_mission(&cfg, &mission, "udpin:127.0.0.1:0", &dir.join("out"), &[], &dir);
            let fw = start_arducopter_frame(&format!("{model}-{case}"), fly.link_addr(Duration::from_secs(20)), model, params);
            running.push((model, case, dir, fly, fw));
        }
    }
    let mut rows = Vec::new();
    let mut logs = Vec::new();
    for (model, case, dir, fly, mut fw) in running {
        let l = finish(fly, &dir, &mut fw, Duration::from_secs(300));
        rows.push(Row::of(&format!("ArduCopter `{model}`"), case, &l));
        logs.push(l);
    }
    let table = print_table("ArduCopter SITL", &rows);
    assert_flown(&table, &rows, &logs);
}

#[test]
fn px4_sih_heavier_and_draggier_fly_on_the_shipped_config() {
    if !firmware::available(Firmware::Px4, "real_firmware_frames::px4") {
        return;
    }
    let _turn = ONE_FIRMWARE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let variants = [("SIH_MASS", "1.3"), ("SIH_KDV", "2.0")];
    let mission = common::root().join("config/missions/figure8-outdoor.toml");
    let mut running = Vec::new();
    for (name, value) in variants {
        for case in CASES {
            let dir = out_dir(&format!("px4-{name}-{case}"));
            let mut fw = start_px4(&format!("{name}-{case}"));
            fw.wait_console("Startup script returned successfully", Duration::from_secs(30));
            // SIH reads its parameters again when one changes: the vehicle
            // is the changed one from here on, before the bridge connects.
            px4_param_set(fw.instance, name, value);
            let cfg = case_config(&dir, "px4-sitl.toml", case);
            let fly = fly_mission(&cfg, &mission, &firmware::px4_bridge_url(fw.instance), &dir.join("out"), &[], &dir);
            running.push((name, value, case, dir, fly, fw));
        }
    }
    let mut rows = Vec::new();
    let mut logs = Vec::new();
    for (name, value, case, dir, fly, mut fw) in running {
        let l = finish(fly, &dir, &mut fw, Duration::from_secs(240));
        rows.push(Row::of(&format!("PX4 SIH, `{name}` {value}"), case, &l));
        logs.push(l);
    }
    let table = print_table("PX4 SIH", &rows);
    assert_flown(&table, &rows, &logs);
}
