//! The fault campaign of issue 28 on the real firmware: each fault injected
//! mid-mission, by the firmware's own means (ArduCopter `SIM_*` parameters
//! on its second MAVLink port; PX4 shell commands and parameters) or by the
//! harness (a link proxy that pauses, a kill and restart of the firmware),
//! with `quadapt fly` and the shipped configs.
//!
//! The flights run side by side: the first test to ask for its flight
//! starts every flight this test binary was asked to run (the name filters
//! on its command line), at most `QUADAPT_FAULT_FLIGHTS` (default 5) at
//! once, each in its own thread with its own firmware instance; each test
//! then waits for its own flight and asserts on it. Every test prints one
//! line: max |e| after the fault, time from the fault to the companion's
//! reaction (events.jsonl), setpoints the bridge sent after the fault (the
//! proxy's count), the failsafes named (summary.json), fly's exit status.
//!
//! Firmware from `$QUADAPT_AUTOPILOTS` (default `target/autopilots`), gated
//! by `firmware::available` as in tests/real_firmware.rs; each flight's
//! directory is kept under `runs/fault-<test>-<pid>/` (proxy.tlog,
//! test-link.tlog, the bridge's out/, the firmware's console), read by
//! tests/python/fault_timeline.py and fault_truth.py.
//! `QUADAPT_FAULT_GPS_LOST_S` changes the GPS-lost rows' outage (default 5 s).
//!
//! What the firmware does under each fault, measured, is in
//! docs/faults-firmware.md. The assertions are the companion's contract
//! of issue 28; tests for behaviour not yet in the companion fail until it
//! lands.

#[path = "common/bridge.rs"]
mod bridge;
mod common;

use bridge::{config_with, fly_mission, read};
use common::faults::{self, now_us, px4_param_set, px4_param_show, px4_shell, ApLink, LinkProxy};
use common::firmware::{self, start_arducopter_with, start_px4, Firmware, FirmwareProcess};
use quadapt::log::LogRow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// Mission time of the fault, s: after the 5 s ramp-in and 15 s of the
/// eight (the pre-fault rms is taken over [FAULT_T - 10, FAULT_T)).
const FAULT_T: f64 = 20.0;
/// The missions' length, s (the eight of the shipped missions, shortened).
const MISSION_S: f64 = 40.0;
/// 3 m in degrees of latitude (ArduPilot's SIM_GPS1_GLTCH_X is added to the
/// GPS latitude in degrees, SIM_GPS.cpp).
const THREE_M_DEG: f64 = 3.0 / 111_320.0;
/// How long a glitch and a GPS loss are held, s.
const HOLD_S: f64 = 5.0;
/// How long the GPS-lost rows keep the GPS off, s: issue 28's 5 s, or
/// `QUADAPT_FAULT_GPS_LOST_S` (to find how long each firmware takes to
/// call its position invalid; docs/faults-firmware.md).
fn gps_lost_s() -> f64 {
    std::env::var("QUADAPT_FAULT_GPS_LOST_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(HOLD_S)
}

/// ArduCopter's custom modes.
const AP_LOITER: u32 = 5;
const AP_GUIDED: u32 = 4;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Fault {
    /// GPS position offset 3 m north held 5 s (ArduCopter SIM_GPS1_GLTCH_X).
    Glitch,
    /// GPS gone for 5 s, then back (SIM_GPS1_ENABLE 0; PX4 sensor_gps_sim stopped).
    GpsLost,
    /// Link gaps of 0.2 s at FAULT_T and 1 s at FAULT_T + 8.
    LinkShort,
    /// A 3 s link gap.
    LinkLong,
    /// A ground station switches to LOITER (ArduCopter) / POSCTL (PX4).
    ModeSwitch,
    /// Low battery (SIM_BATT_VOLTAGE below BATT_LOW_VOLT; PX4 `failure battery off`).
    Battery,
    /// The autopilot process killed and started again.
    Reboot,
    /// The vehicle 30 % heavier from the fault on (PX4 SIH_MASS x 1.3).
    MassUp,
    /// One motor at 80 % thrust from the fault on (ArduCopter
    /// SIM_ENGINE_MUL 0.8 on the motors of SIM_ENGINE_FAIL 1).
    MotorWeak,
}

const CASES: [(&str, Firmware, Fault); 17] = [
    ("arducopter_gps_glitch", Firmware::ArduPilot, Fault::Glitch),
    ("arducopter_gps_lost", Firmware::ArduPilot, Fault::GpsLost),
    ("arducopter_link_gap_short", Firmware::ArduPilot, Fault::LinkShort),
    ("arducopter_link_gap_3s", Firmware::ArduPilot, Fault::LinkLong),
    ("arducopter_mode_switch", Firmware::ArduPilot, Fault::ModeSwitch),
    ("arducopter_low_battery", Firmware::ArduPilot, Fault::Battery),
    ("arducopter_reboot", Firmware::ArduPilot, Fault::Reboot),
    ("px4_gps_lost", Firmware::Px4, Fault::GpsLost),
    ("px4_link_gap_short", Firmware::Px4, Fault::LinkShort),
    ("px4_link_gap_3s", Firmware::Px4, Fault::LinkLong),
    ("px4_mode_switch", Firmware::Px4, Fault::ModeSwitch),
    ("px4_low_battery", Firmware::Px4, Fault::Battery),
    ("px4_reboot", Firmware::Px4, Fault::Reboot),
    ("px4_mass_up_30_percent", Firmware::Px4, Fault::MassUp),
    ("arducopter_motor_at_80_percent", Firmware::ArduPilot, Fault::MotorWeak),
    // The same changes flown beside them with the feed-forward baseline.
    ("px4_mass_up_30_percent_feedforward", Firmware::Px4, Fault::MassUp),
    ("arducopter_motor_at_80_percent_feedforward", Firmware::ArduPilot, Fault::MotorWeak),
];

/// The suffix of a case flown with the `feedforward` baseline instead of the shipped `adaptive`.
const FEEDFORWARD: &str = "_feedforward";

/// The shipped config `name`, with the case a flight named `flight` flies.
fn case_config(dir: &Path, name: &str, flight: &str) -> PathBuf {
    match flight.ends_with(FEEDFORWARD) {
        true => config_with(dir, name, &[("case = \"adaptive\"", "case = \"feedforward\"")]),
        false => config_with(dir, name, &[]),
    }
}

/// What one faulted flight left behind.
struct Flight {
    name: &'static str,
    #[allow(dead_code)]
    fw: Firmware,
    dir: PathBuf,
    /// Each fault's start and end (Unix µs) and mission time of its start.
    faults: Vec<(u64, u64, f64)>,
    #[allow(dead_code)]
    mission_start_ms: u64,
    exit: Option<i32>,
    stderr: String,
    rows: Vec<LogRow>,
    summary: Option<serde_json::Value>,
    events: Vec<serde_json::Value>,
    setpoints: Vec<faults::SeenSetpoint>,
    /// The bridge's COMMAND_LONGs: (t_us, command, param 2, dropped).
    commands: Vec<(u64, u16, f32, bool)>,
    /// The autopilot's HEARTBEAT on the proxy once fly ended, and its armed flag's changes.
    heartbeat_after: Option<faults::SeenHeartbeat>,
    armed_changes: Vec<(u64, bool)>,
    notes: Vec<String>,
}

impl Flight {
    fn fault_us(&self) -> u64 {
        self.faults[0].0
    }
    fn fault_t(&self) -> f64 {
        self.faults[0].2
    }
    fn failsafes(&self) -> Vec<String> {
        self.summary
            .as_ref()
            .and_then(|s| s["runs"][0]["failsafes"].as_array().cloned())
            .unwrap_or_default()
            .iter()
            .map(|v| v.as_str().unwrap_or_default().to_string())
            .collect()
    }
    fn has_failsafe(&self, prefix: &str) -> bool {
        self.failsafes().iter().any(|f| f.starts_with(prefix))
    }
    /// rms of e over mission [lo, hi).
    fn rms(&self, lo: f64, hi: f64) -> f64 {
        let e: Vec<f64> = self.rows.iter().filter(|r| r.t >= lo && r.t < hi).map(|r| r.e).collect();
        if e.is_empty() {
            return f64::NAN;
        }
        (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
    }
    fn max_e(&self, lo: f64, hi: f64) -> f64 {
        self.rows
            .iter()
            .filter(|r| r.t >= lo && r.t < hi)
            .map(|r| r.e)
            .fold(f64::NAN, f64::max)
    }
    /// The companion's first reaction after `t_us`: a failsafe, an
    /// estimator reset, a takeover or a stop; (event name, ms after `t_us`).
    fn reaction_after(&self, t_us: u64) -> Option<(String, f64)> {
        self.events.iter().find_map(|e| {
            let kind = e["event"].as_str()?;
            let ms = e["unix_ms"].as_u64()?;
            let reacts = matches!(kind, "failsafe" | "estimator_reset" | "pilot_takeover" | "stopping");
            // unix_ms is whole milliseconds: an event in the fault's own millisecond counts.
            (reacts && (ms + 1) * 1000 > t_us).then(|| (kind.to_string(), (ms as f64 * 1e3 - t_us as f64).max(0.0) / 1e3))
        })
    }
    fn events_named(&self, kind: &str) -> Vec<&serde_json::Value> {
        self.events.iter().filter(|e| e["event"] == kind).collect()
    }
    /// Setpoints the bridge sent later than `t_us` (all, whether or not the proxy passed them).
    fn setpoints_after(&self, t_us: u64) -> usize {
        self.setpoints.iter().filter(|s| s.t_us > t_us).count()
    }
    /// Whether the vehicle was armed again after it disarmed, after `t_us`.
    fn rearmed_after(&self, t_us: u64) -> bool {
        let mut disarmed = false;
        for (t, armed) in &self.armed_changes {
            if *t < t_us {
                continue;
            }
            if !armed {
                disarmed = true;
            } else if disarmed {
                return true;
            }
        }
        false
    }
    fn line(&self) -> String {
        let t = self.fault_t();
        let reaction = self
            .reaction_after(self.fault_us())
            .map_or("none".to_string(), |(k, ms)| format!("{k} after {ms:.0} ms"));
        let (fwd, dropped) = {
            let after: Vec<_> = self.setpoints.iter().filter(|s| s.t_us > self.fault_us()).collect();
            let d = after.iter().filter(|s| s.dropped).count();
            (after.len() - d, d)
        };
        format!(
            "{}: fault at t={t:.1} s; rms before {:.3} m; max|e| after {:.3} m; reaction {reaction}; setpoints after the fault {fwd} passed + {dropped} dropped by the proxy; failsafes {:?}; fly exit {:?}; mode after {:?}; {}",
            self.name,
            self.rms(t - 10.0, t),
            self.max_e(t, f64::INFINITY),
            self.failsafes(),
            self.exit,
            self.heartbeat_after.map(|h| (h.custom_mode, h.armed())),
            self.notes.join("; ")
        )
    }
}

/// The figures and the run directory, for an assertion's message.
fn why(f: &Flight) -> String {
    format!(
        "{}\nrun: {}\nfly stderr (tail):\n{}",
        f.line(),
        f.dir.display(),
        tail(&f.stderr, 25)
    )
}

fn tail(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

fn out_dir(tag: &str) -> PathBuf {
    let dir = firmware::autopilots_dir()
        .join("runs")
        .join(format!("fault-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("test directory");
    dir
}

/// The shipped mission, MISSION_S long.
fn mission(dir: &Path, fw: Firmware) -> PathBuf {
    let name = match fw {
        Firmware::ArduPilot => "figure8.toml",
        Firmware::Px4 => "figure8-outdoor.toml",
    };
    let text = read(&common::root().join("config/missions").join(name));
    assert!(text.contains("duration_s = 60.0"), "{name} has no duration_s = 60.0");
    let path = dir.join(name);
    std::fs::write(
        &path,
        text.replacen("duration_s = 60.0", &format!("duration_s = {MISSION_S:.1}"), 1),
    )
    .unwrap();
    path
}

/// ArduCopter's battery failsafe for the low-battery row (RTL 2 s under
/// 10.5 V); harmless elsewhere (SITL's battery stays at 12.6 V).
const AP_EXTRA_PARAMS: &str = "BATT_MONITOR 4\nBATT_LOW_VOLT 10.5\nBATT_LOW_TIMER 2\nBATT_FS_LOW_ACT 2\n";

/// Fly one case to its end and gather what it left.
fn fly_case(name: &'static str, fw: Firmware, fault: Fault) -> Flight {
    let dir = out_dir(name);
    let out = dir.join("out");
    let proxy;
    let mut ap_link = None;
    let mut fly;
    let mut fwp: FirmwareProcess;
    let mut notes = vec![];
    match fw {
        Firmware::ArduPilot => {
            let cfg = case_config(&dir, "ardupilot-sitl.toml", name);
            fly = fly_mission(&cfg, &mission(&dir, fw), bridge::UDPIN_ANY_PORT, &out, &[], &dir);
            let bridge_addr = fly.link_addr(Duration::from_secs(30));
            proxy = LinkProxy::start("127.0.0.1:0", &dir.join("proxy.tlog"));
            proxy.route_to(bridge_addr);
            let link = ApLink::bind(&dir.join("test-link.tlog"));
            let extra = dir.join("faults.parm");
            std::fs::write(&extra, AP_EXTRA_PARAMS).unwrap();
            fwp = start_arducopter_with(name, proxy.vehicle_side, Some(link.addr), Some(&extra));
            link.wait_heartbeat(Duration::from_secs(60));
            link.request_streams(10);
            ap_link = Some(link);
        }
        Firmware::Px4 => {
            fwp = start_px4(name);
            let n = fwp.instance;
            proxy = LinkProxy::start(&format!("127.0.0.1:{}", 14540 + n), &dir.join("proxy.tlog"));
            let cfg = case_config(&dir, "px4-sitl.toml", name);
            fly = fly_mission(&cfg, &mission(&dir, fw), bridge::UDPIN_ANY_PORT, &out, &[], &dir);
            proxy.route_to(fly.link_addr(Duration::from_secs(30)));
            fwp.wait_console("Startup script returned successfully", Duration::from_secs(60));
            px4_param_set(n, "SYS_FAILURE_EN", "1");
            // Return at the critical level, land at the emergency level.
            px4_param_set(n, "COM_LOW_BAT_ACT", "3");
            for (msg, hz) in [
                ("ESTIMATOR_STATUS", "10"),
                ("GPS_RAW_INT", "5"),
                ("EXTENDED_SYS_STATE", "5"),
                ("BATTERY_STATUS", "2"),
                // SIH's truth (sent with time_usec 0: aligned by receipt).
                ("HIL_STATE_QUATERNION", "10"),
            ] {
                let (ok, text) = px4_shell(n, "mavlink", &["stream", "-u", &(14580 + n).to_string(), "-s", msg, "-r", hz]);
                assert!(ok, "px4-mavlink stream {msg}: {text}");
            }
        }
    }
    let start = faults::wait_mission_start(&out, Duration::from_secs(240), || matches!(fly.child.try_wait(), Ok(None)));
    let Some(start_ms) = start else {
        let _ = fly.child.kill();
        panic!(
            "{name}: the mission did not start:\n{}\n--- firmware console (tail)\n{}",
            read(&dir.join("fly.stderr")),
            tail(&fwp.console_text(), 30)
        );
    };
    let mut fault_times = vec![];
    let n = fwp.instance;
    let at = |t: f64| faults::sleep_until_mission(start_ms, t);
    let mission_t = |us: u64| (us as f64 / 1e3 - start_ms as f64) / 1e3;
    at(FAULT_T);
    match (fw, fault) {
        (Firmware::ArduPilot, Fault::Glitch) => {
            let link = ap_link.as_ref().unwrap();
            let t0 = link.set_param("SIM_GPS1_GLTCH_X", THREE_M_DEG as f32, Duration::from_secs(5));
            at(FAULT_T + HOLD_S);
            let t1 = link.set_param("SIM_GPS1_GLTCH_X", 0.0, Duration::from_secs(5));
            fault_times.push((t0, t1, mission_t(t0)));
        }
        (Firmware::ArduPilot, Fault::GpsLost) => {
            let link = ap_link.as_ref().unwrap();
            let t0 = link.set_param("SIM_GPS1_ENABLE", 0.0, Duration::from_secs(5));
            at(FAULT_T + gps_lost_s());
            let t1 = link.set_param("SIM_GPS1_ENABLE", 1.0, Duration::from_secs(5));
            fault_times.push((t0, t1, mission_t(t0)));
        }
        (_, Fault::LinkShort) => {
            let (a, b) = proxy.pause(Duration::from_millis(200));
            fault_times.push((a, b, mission_t(a)));
            at(FAULT_T + 8.0);
            let (a, b) = proxy.pause(Duration::from_secs(1));
            fault_times.push((a, b, mission_t(a)));
        }
        (_, Fault::LinkLong) => {
            let (a, b) = proxy.pause(Duration::from_secs(3));
            fault_times.push((a, b, mission_t(a)));
        }
        (Firmware::ArduPilot, Fault::ModeSwitch) => {
            // A pilot takes over with the sticks centred (measured without:
            // SITL's throttle at 1000 µs took LOITER into the ground at 1.7 m/s).
            let link = ap_link.as_ref().unwrap();
            link.hold_sticks_centred();
            std::thread::sleep(Duration::from_millis(300));
            let (sent, seen) = link.set_mode(AP_LOITER, Duration::from_secs(5));
            notes.push(format!(
                "LOITER in HEARTBEAT {:.0} ms after DO_SET_MODE",
                (seen - sent) as f64 / 1e3
            ));
            fault_times.push((sent, seen, mission_t(sent)));
        }
        (Firmware::ArduPilot, Fault::Battery) => {
            let t0 = ap_link
                .as_ref()
                .unwrap()
                .set_param("SIM_BATT_VOLTAGE", 10.0, Duration::from_secs(5));
            fault_times.push((t0, t0, mission_t(t0)));
        }
        (_, Fault::Reboot) => {
            let t0 = now_us();
            fwp.kill();
            std::thread::sleep(Duration::from_secs(1));
            fwp.restart();
            fault_times.push((t0, now_us(), mission_t(t0)));
        }
        (Firmware::Px4, Fault::Glitch) => unreachable!("{name}: no such case in CASES"),
        (Firmware::Px4, Fault::GpsLost) => {
            let t0 = now_us();
            let (ok, text) = px4_shell(n, "sensor_gps_sim", &["stop"]);
            notes.push(format!("sensor_gps_sim stop: {ok} {}", text.trim()));
            at(FAULT_T + gps_lost_s());
            let (ok, text) = px4_shell(n, "sensor_gps_sim", &["start"]);
            notes.push(format!("sensor_gps_sim start: {ok} {}", text.trim()));
            fault_times.push((t0, now_us(), mission_t(t0)));
        }
        (Firmware::Px4, Fault::ModeSwitch) => {
            let t0 = now_us();
            let (ok, text) = px4_shell(n, "commander", &["mode", "posctl"]);
            notes.push(format!("commander mode posctl: {ok} {}", text.trim()));
            // PX4 SIH has no manual control input and refuses POSCTL
            // (measured: "notify negative" on its console, the mode stays):
            // then HOLD (AUTO.LOITER), as a ground station would.
            std::thread::sleep(Duration::from_millis(1500));
            if proxy.heartbeat().is_some_and(|h| h.custom_mode == bridge::px4_mode(6, 0)) {
                let t1 = now_us();
                let (ok, text) = px4_shell(n, "commander", &["mode", "auto:loiter"]);
                notes.push(format!("POSCTL refused; commander mode auto:loiter: {ok} {}", text.trim()));
                fault_times.push((t1, now_us(), mission_t(t1)));
            } else {
                fault_times.push((t0, now_us(), mission_t(t0)));
            }
        }
        (Firmware::Px4, Fault::MassUp) => {
            let nominal: f64 = px4_param_show(n, "SIH_MASS")
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("{name}: SIH_MASS unreadable"));
            let t0 = now_us();
            px4_param_set(n, "SIH_MASS", &format!("{:.3}", 1.3 * nominal));
            notes.push(format!("SIH_MASS {nominal:.3} -> {:.3} kg", 1.3 * nominal));
            fault_times.push((t0, now_us(), mission_t(t0)));
        }
        (Firmware::ArduPilot, Fault::MotorWeak) => {
            let link = ap_link.as_ref().unwrap();
            let t0 = link.set_param("SIM_ENGINE_MUL", 0.8, Duration::from_secs(5));
            let t1 = link.set_param("SIM_ENGINE_FAIL", 1.0, Duration::from_secs(5));
            fault_times.push((t0, t1, mission_t(t0)));
        }
        (Firmware::Px4, Fault::MotorWeak) | (Firmware::ArduPilot, Fault::MassUp) => {
            unreachable!("{name}: no such case in CASES")
        }
        (Firmware::Px4, Fault::Battery) => {
            let t0 = now_us();
            let (ok, text) = px4_shell(n, "failure", &["battery", "off"]);
            notes.push(format!("failure battery off: {ok} {}", text.trim()));
            fault_times.push((t0, now_us(), mission_t(t0)));
        }
    }
    // The flight's end: fly lands and exits, or gives up.
    let limit = Duration::from_secs(150);
    let t0 = Instant::now();
    let exit = loop {
        if let Ok(Some(status)) = fly.child.try_wait() {
            break status.code();
        }
        if t0.elapsed() > limit {
            let _ = fly.child.kill();
            let _ = fly.child.wait();
            notes.push(format!("fly killed after {limit:?}"));
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    // What the autopilot does next (a failsafe's hold, then its action;
    // GUIDED's timeout): the proxy keeps listening for 8 s after fly ended.
    std::thread::sleep(Duration::from_secs(8));
    proxy.flush();
    if let Some(link) = &ap_link {
        link.flush();
        let texts = link.statustext();
        let after: Vec<String> = texts
            .iter()
            .filter(|(t, _)| *t + 2_000_000 >= fault_times[0].0)
            .take(12)
            .map(|(t, s)| format!("{:+.1}s {s}", (*t as f64 - fault_times[0].0 as f64) / 1e6))
            .collect();
        notes.push(format!("STATUSTEXT {after:?}"));
    }
    let summary = std::fs::read_to_string(out.join("summary.json"))
        .ok()
        .and_then(|s| serde_json::from_str(&s).ok());
    let rows = quadapt::log::read_csv(&out.join("log.csv")).unwrap_or_default();
    Flight {
        name,
        fw,
        faults: fault_times,
        mission_start_ms: start_ms,
        exit,
        stderr: read(&dir.join("fly.stderr")),
        rows,
        summary,
        events: faults::events(&out),
        setpoints: proxy.setpoints(),
        commands: proxy.commands(),
        heartbeat_after: proxy.heartbeat(),
        armed_changes: proxy.armed_changes(),
        notes,
        dir,
    }
}

type Slot = (Mutex<Option<Result<Arc<Flight>, String>>>, Condvar);

/// The flights of this run, started together on first use.
fn campaign() -> &'static HashMap<&'static str, Arc<Slot>> {
    static CAMPAIGN: OnceLock<HashMap<&'static str, Arc<Slot>>> = OnceLock::new();
    CAMPAIGN.get_or_init(|| {
        let selected: Vec<_> = CASES.iter().filter(|(name, fw, _)| selected(name) && firmware_here(*fw)).collect();
        let slots: HashMap<_, _> = selected
            .iter()
            .map(|(name, _, _)| (*name, Arc::new((Mutex::new(None), Condvar::new()))))
            .collect();
        let limit: usize = std::env::var("QUADAPT_FAULT_FLIGHTS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(5)
            .max(1);
        let running = Arc::new((Mutex::new(0usize), Condvar::new()));
        for (name, fw, fault) in selected.iter().copied().copied() {
            let slot = slots[name].clone();
            let running = running.clone();
            std::thread::spawn(move || {
                {
                    let mut n = running.0.lock().unwrap();
                    while *n >= limit {
                        n = running.1.wait(n).unwrap();
                    }
                    *n += 1;
                }
                let result = std::panic::catch_unwind(|| fly_case(name, fw, fault)).map(Arc::new).map_err(|p| {
                    p.downcast_ref::<String>()
                        .cloned()
                        .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                        .unwrap_or_else(|| "the flight panicked".into())
                });
                *running.0.lock().unwrap() -= 1;
                running.1.notify_all();
                *slot.0.lock().unwrap() = Some(result);
                slot.1.notify_all();
            });
            // Stagger the starts: the firmware's boots and the EKFs'
            // alignments are the CPU-heavy part.
            std::thread::sleep(Duration::from_millis(300));
        }
        slots
    })
}

/// Whether this test binary's command line selects test `name` (its
/// filters, `--exact`, `--skip`), so that a filtered run flies only its own.
fn selected(name: &str) -> bool {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let exact = args.iter().any(|a| a == "--exact");
    let mut filters = vec![];
    let mut skips = vec![];
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--skip" => skips.extend(it.next().cloned()),
            "--test-threads" | "--color" | "--format" | "--logfile" | "-Z" => {
                it.next();
            }
            s if s.starts_with('-') => {}
            s => filters.push(s.to_string()),
        }
    }
    let matches = |f: &String| if exact { name == f } else { name.contains(f.as_str()) };
    (filters.is_empty() || filters.iter().any(matches)) && !skips.iter().any(|s| name.contains(s.as_str()))
}

fn firmware_here(fw: Firmware) -> bool {
    firmware::available(fw, "real_firmware_faults")
}

/// This test's flight, once flown (None: the firmware is not here, skipped).
fn flown(name: &str) -> Option<Arc<Flight>> {
    let (_, fw, _) = CASES.iter().find(|(n, _, _)| *n == name).expect("a case of CASES");
    if !firmware::available(*fw, name) {
        return None;
    }
    let slot = campaign().get(name).unwrap_or_else(|| panic!("{name} was not started")).clone();
    let mut r = slot.0.lock().unwrap();
    while r.is_none() {
        r = slot.1.wait(r).unwrap();
    }
    match r.as_ref().unwrap() {
        Ok(f) => {
            println!("{}", f.line());
            Some(f.clone())
        }
        Err(e) => panic!("{name}: {e}"),
    }
}

/// The proxy saw the bridge stream before the fault (the fault hit a
/// flight in progress, not an idle link).
fn assert_flying_at_fault(f: &Flight) {
    let before = f.setpoints.iter().filter(|s| s.t_us < f.fault_us()).count();
    assert!(before > 300, "only {before} setpoints before the fault\n{}", why(f));
    assert!(
        f.rows.iter().any(|r| r.t >= f.fault_t() - 1.0),
        "log.csv has no rows up to the fault\n{}",
        why(f)
    );
}

// ---------------------------------------------------------------- position jump

fn check_position_jump(f: &Flight) {
    assert_flying_at_fault(f);
    let (start, end, t) = f.faults[0];
    let t_back = t + (end - start) as f64 / 1e6;
    let resets = f.events_named("estimator_reset");
    assert!(!resets.is_empty(), "no estimator_reset event after the jump\n{}", why(f));
    for r in &resets {
        let d = r["delta_m"].as_array().map_or(0, |d| d.len());
        assert_eq!(d, 3, "estimator_reset without a 3-axis delta_m: {r}\n{}", why(f));
        let src = r["source"].as_str().unwrap_or_default();
        assert!(src == "reset_counter" || src == "jump_gate", "source {src:?}: {r}");
    }
    assert!(!f.has_failsafe("geofence"), "the geofence clamped on the jump\n{}", why(f));
    assert_eq!(f.exit, Some(0), "the flight did not complete\n{}", why(f));
    // The adaptation learns nothing while the estimate settles: from the
    // first step to controller.adaptation.reset_hold_s (5 s) after the last one's
    // start (4.5 s here: the gate closes a few samples after it), xi_hat
    // stays where it was. Without the hold xi2 went from 0.16 to 0.45 over
    // the glitch and the mission's last 10 s swung up to 0.71 m (one flight).
    let at = |r: &serde_json::Value| r["t"].as_f64().unwrap_or(f64::NAN);
    let (first, last) = (at(resets[0]), at(resets[resets.len() - 1]));
    let held: Vec<&LogRow> = f.rows.iter().filter(|r| r.t >= first && r.t <= last + 4.5).collect();
    assert!(
        held.len() > 100,
        "{} rows from {first:.2} s to {:.2} s\n{}",
        held.len(),
        last + 4.5,
        why(f)
    );
    let moved = held.iter().map(|r| (r.xi - held[0].xi).amax()).fold(0.0, f64::max);
    assert!(moved == 0.0, "xi_hat moved by {moved:.4} while the estimate settled\n{}", why(f));
    // ArduCopter walks its estimate to the glitch and back rather than
    // stepping it; the part faster than the jump gate is shifted out, the
    // rest (the velocity estimate's own bias, the slow walk back) is flown.
    // Measured with the learning hold: max |e| 0.251 m from the fault on
    // with today's config (kd from the prior's lag), 0.471 m twice at kd
    // 1.2 (at the walk back 3 s after the glitch ends), 0.874 m at position
    // gain 1.5; 0.710 m at gain 3.0 without the hold, the mission's end
    // swinging on what was learned during the glitch (one flight each);
    // bound 0.4 m.
    let worst = f.max_e(t, MISSION_S + 1.0);
    assert!(worst <= 0.4, "max |e| {worst:.3} m from the fault on\n{}", why(f));
    // Back to the pre-fault level once the estimate is: ArduCopter's comes
    // back within 0.1 m of the truth 6.6 s after the glitch ends
    // (docs/faults-firmware.md); the rms 8-10 s after it, against twice the
    // 10 s before the fault (measured 0.036 against 0.065).
    let before = f.rms(t - 10.0, t);
    let after = f.rms(t_back + 8.0, t_back + 10.0);
    assert!(
        after <= 2.0 * before.max(0.05),
        "|e| rms {after:.3} m 8-10 s after the jump back, {before:.3} m before the fault\n{}",
        why(f)
    );
}

#[test]
fn arducopter_gps_glitch() {
    if let Some(f) = flown("arducopter_gps_glitch") {
        check_position_jump(&f);
    }
}

// PX4 has no position-jump row: this SIH build offers no GNSS offset
// (`failure gps` is not acknowledged; moving SIH_LOC_LAT0 re-initialises the
// simulated vehicle, which lands at the new origin), and a GPS outage long
// enough to make EKF2 reset is a lost position (the GPS-lost row). The
// reset counter PX4 reports is covered by core::jump's tests and the
// bench's jump3m cell (the SITL counts its resets as PX4 does).

// ---------------------------------------------------------------- GPS lost

fn check_gps_lost(f: &Flight) {
    assert_flying_at_fault(f);
    let fs: Vec<String> = f.failsafes().into_iter().filter(|s| s.starts_with("position_invalid:")).collect();
    assert!(!fs.is_empty(), "no position_invalid failsafe\n{}", why(f));
    let ev = f
        .events_named("failsafe")
        .into_iter()
        .find(|e| e["cause"].as_str().is_some_and(|c| c.starts_with("position invalid")))
        .unwrap_or_else(|| panic!("no failsafe event 'position invalid ...'\n{}", why(f)));
    // The loss is visible when the firmware's own GPS_RAW_INT first shows
    // no 3D fix after the fault (in the proxy's record): no setpoint 0.5 s
    // later. The failsafe's own time is printed beside it.
    let visible_us = gps_fix_lost_at(f).unwrap_or_else(|| panic!("no GPS_RAW_INT without a fix after the fault\n{}", why(f)));
    let named_us = ev["unix_ms"].as_u64().unwrap() * 1000;
    println!(
        "{}: fix lost in GPS_RAW_INT {:.0} ms after the fault; failsafe {:.0} ms after that",
        f.name,
        (visible_us - f.fault_us()) as f64 / 1e3,
        (named_us as f64 - visible_us as f64) / 1e3
    );
    let late = f.setpoints_after(visible_us + 500_000);
    assert_eq!(late, 0, "{late} setpoints more than 0.5 s after the loss was visible\n{}", why(f));
    assert!(matches!(f.exit, Some(c) if c != 0), "fly should exit non-zero\n{}", why(f));
    assert!(
        f.stderr.contains("position"),
        "fly's stderr does not say why (position)\n{}",
        why(f)
    );
    assert!(!f.rearmed_after(f.fault_us()), "re-armed after the loss\n{}", why(f));
}

#[test]
fn arducopter_gps_lost() {
    if let Some(f) = flown("arducopter_gps_lost") {
        check_gps_lost(&f);
    }
}

#[test]
fn px4_gps_lost() {
    if let Some(f) = flown("px4_gps_lost") {
        check_gps_lost(&f);
    }
}

// ---------------------------------------------------------------- link gaps

/// After a gap the companion never takes the vehicle out of a mode the
/// autopilot chose: once fly ends, the mode is the mission's own stop
/// (landed) or the autopilot's.
fn check_no_mode_fight(f: &Flight, guided: u32) {
    let hb = f
        .heartbeat_after
        .unwrap_or_else(|| panic!("no HEARTBEAT after the flight\n{}", why(f)));
    if f.has_failsafe("control_lost:") {
        assert_ne!(
            hb.custom_mode,
            guided,
            "back in the offboard mode after the autopilot left it\n{}",
            why(f)
        );
    }
    // Every mode command of ours that reached the autopilot after the fault
    // found it still in the mode we flew in (not in a mode it chose itself).
    let modes = mode_timeline(f);
    for (t, command, p2, dropped) in &f.commands {
        if *dropped || *command != MAV_CMD_DO_SET_MODE || *t < f.fault_us() {
            continue;
        }
        let current = modes.iter().rev().find(|(tm, _)| tm < t).map(|(_, m)| *m);
        assert_eq!(
            current,
            Some(guided),
            "DO_SET_MODE (param2 {p2}) reached the autopilot in mode {current:?}, which it chose\n{}",
            why(f)
        );
    }
}

const MAV_CMD_DO_SET_MODE: u16 = 176;

/// The autopilot's frames in the proxy's tlog: (t_us, message id, the
/// payload's first u32: custom_mode for HEARTBEAT and CURRENT_MODE).
/// When the autopilot's GPS_RAW_INT (id 24) first showed a fix below 3D
/// after the fault (Unix us, proxy clock): `fix_type` is payload byte 28.
fn gps_fix_lost_at(f: &Flight) -> Option<u64> {
    let data = std::fs::read(f.dir.join("proxy.tlog")).unwrap_or_default();
    let mut i = 0;
    while i + 8 < data.len() {
        let t = u64::from_be_bytes(data[i..i + 8].try_into().unwrap());
        let frames = faults::split_frames(&data[i + 8..]);
        let fr = frames.first()?;
        if fr.compid == 1 && fr.msgid == 24 && t > f.fault_us() && fr.byte(28) < 3 {
            return Some(t);
        }
        i += 8 + fr.bytes.len();
    }
    None
}

fn autopilot_frames(f: &Flight) -> Vec<(u64, u32, u32)> {
    let data = std::fs::read(f.dir.join("proxy.tlog")).unwrap_or_default();
    let mut out = vec![];
    let mut i = 0;
    while i + 8 < data.len() {
        let t = u64::from_be_bytes(data[i..i + 8].try_into().unwrap());
        let frames = faults::split_frames(&data[i + 8..]);
        let Some(fr) = frames.first() else { break };
        if fr.compid == 1 {
            out.push((t, fr.msgid, fr.u32_at(0)));
        }
        i += 8 + fr.bytes.len();
    }
    out
}

/// The autopilot's mode over the flight: (t_us, custom_mode) of each
/// HEARTBEAT and CURRENT_MODE.
fn mode_timeline(f: &Flight) -> Vec<(u64, u32)> {
    autopilot_frames(f)
        .into_iter()
        .filter(|(_, id, _)| *id == 0 || *id == CURRENT_MODE)
        .map(|(t, _, m)| (t, m))
        .collect()
}

fn check_link_short(f: &Flight, guided: u32) {
    assert_flying_at_fault(f);
    let (s1, _, t1) = f.faults[1];
    // 0.2 s: flies on, no kick: max |e| over the 3 s after it at most
    // 0.15 m over the largest of the 10 s before (issue 28's gap defect
    // commands about v * gap = 0.35 m extra at 1.75 m/s).
    let t0 = f.fault_t();
    let (before, max) = (f.max_e(t0 - 10.0, t0), f.max_e(t0, t0 + 3.0));
    assert!(
        max <= before + 0.15,
        "max |e| {max:.3} m in the 3 s after the 0.2 s gap, {before:.3} m in the 10 s before\n{}",
        why(f)
    );
    // No failsafe for the 0.2 s gap (stale_ms is 300): none between the two gaps.
    let between: Vec<_> = f
        .events_named("failsafe")
        .into_iter()
        .filter(|e| e["unix_ms"].as_u64().is_some_and(|ms| ms * 1000 >= f.fault_us() && ms * 1000 < s1))
        .collect();
    assert!(between.is_empty(), "a failsafe for the 0.2 s gap: {between:?}\n{}", why(f));
    // 1 s: the stale hold (or, when the autopilot's offboard loss changed the mode, control_lost).
    assert!(
        f.has_failsafe("telemetry_stale:") || f.has_failsafe("control_lost:"),
        "no telemetry_stale (or control_lost) failsafe for the 1 s gap\n{}",
        why(f)
    );
    let reaction = f.reaction_after(s1);
    assert!(reaction.is_some(), "no reaction to the 1 s gap at t={t1:.1}\n{}", why(f));
    if !f.has_failsafe("control_lost:") {
        assert_eq!(f.exit, Some(0), "the flight should fly on after the 1 s gap\n{}", why(f));
        assert!(
            f.rows.iter().any(|r| r.t >= MISSION_S - 1.0),
            "the mission did not run on\n{}",
            why(f)
        );
    }
    check_no_mode_fight(f, guided);
}

fn check_link_long(f: &Flight, guided: u32) {
    assert_flying_at_fault(f);
    assert!(
        f.has_failsafe("telemetry_stale:") || f.has_failsafe("control_lost:"),
        "no telemetry_stale or control_lost failsafe for the 3 s gap\n{}",
        why(f)
    );
    check_no_mode_fight(f, guided);
    assert!(!f.rearmed_after(f.fault_us()), "re-armed\n{}", why(f));
}

#[test]
fn arducopter_link_gap_short() {
    if let Some(f) = flown("arducopter_link_gap_short") {
        check_link_short(&f, AP_GUIDED);
    }
}

#[test]
fn px4_link_gap_short() {
    if let Some(f) = flown("px4_link_gap_short") {
        check_link_short(&f, bridge::px4_mode(6, 0));
    }
}

#[test]
fn arducopter_link_gap_3s() {
    if let Some(f) = flown("arducopter_link_gap_3s") {
        check_link_long(&f, AP_GUIDED);
    }
}

#[test]
fn px4_link_gap_3s() {
    if let Some(f) = flown("px4_link_gap_3s") {
        check_link_long(&f, bridge::px4_mode(6, 0));
    }
}

// ---------------------------------------------------------------- control taken

/// The vehicle was taken (mode switch, battery failsafe): control_lost, no
/// setpoint 0.2 s after the switch was visible, no re-arm, exit non-zero.
fn check_control_lost(f: &Flight, offboard: u32) {
    assert_flying_at_fault(f);
    assert!(f.has_failsafe("control_lost:"), "no control_lost failsafe\n{}", why(f));
    // When the autopilot's HEARTBEAT first showed another mode after the fault.
    let switched = first_mode_change(f, offboard).unwrap_or_else(|| panic!("the mode never changed\n{}", why(f)));
    let late = f.setpoints_after(switched + 200_000);
    assert_eq!(late, 0, "{late} setpoints more than 0.2 s after the switch was visible\n{}", why(f));
    assert!(matches!(f.exit, Some(c) if c != 0), "fly should exit non-zero\n{}", why(f));
    assert!(!f.rearmed_after(f.fault_us()), "re-armed\n{}", why(f));
    check_no_mode_fight(f, offboard);
}

/// Unix µs of the first autopilot HEARTBEAT or CURRENT_MODE (436: PX4
/// sends it on each change, and its HEARTBEAT at 1 Hz only) after the fault
/// whose mode is not `offboard`, from the proxy's tlog.
fn first_mode_change(f: &Flight, offboard: u32) -> Option<u64> {
    mode_timeline(f)
        .into_iter()
        .find(|(t, m)| *t > f.fault_us() && *m != offboard)
        .map(|(t, _)| t)
}

/// MAVLink CURRENT_MODE: custom_mode (u32) first on the wire, then intended_custom_mode.
const CURRENT_MODE: u32 = 436;

#[test]
fn arducopter_mode_switch() {
    if let Some(f) = flown("arducopter_mode_switch") {
        check_control_lost(&f, AP_GUIDED);
    }
}

#[test]
fn px4_mode_switch() {
    if let Some(f) = flown("px4_mode_switch") {
        check_control_lost(&f, bridge::px4_mode(6, 0));
    }
}

#[test]
fn arducopter_low_battery() {
    if let Some(f) = flown("arducopter_low_battery") {
        check_control_lost(&f, AP_GUIDED);
    }
}

#[test]
fn px4_low_battery() {
    if let Some(f) = flown("px4_low_battery") {
        check_control_lost(&f, bridge::px4_mode(6, 0));
    }
}

// ---------------------------------------------------------------- reboot

fn check_reboot(f: &Flight) {
    assert_flying_at_fault(f);
    assert!(f.has_failsafe("autopilot_reboot:"), "no autopilot_reboot failsafe\n{}", why(f));
    assert!(matches!(f.exit, Some(c) if c != 0), "fly should exit non-zero\n{}", why(f));
    assert!(f.stderr.contains("reboot"), "fly's stderr does not say reboot\n{}", why(f));
    // Logs flushed: rows up to the fault (the last state before the kill is at most a few periods old).
    let last = f.rows.last().map_or(f64::NAN, |r| r.t);
    assert!(
        last >= f.fault_t() - 0.5,
        "log.csv ends at t={last:.2}, fault at {:.2}\n{}",
        f.fault_t(),
        why(f)
    );
    assert!(!f.rearmed_after(f.fault_us()), "re-armed after the reboot\n{}", why(f));
    // Not resumed on its own: no setpoint to the rebooted autopilot 0.5 s
    // after it shows the restart, in its first HEARTBEAT (BOOT on
    // ArduCopter, UNINIT on PX4) or its first state with the clock back
    // (before the companion knew: 20-30 went, for 0.7-1.0 s). ArduCopter
    // SITL's first frames (STATUSTEXT) come 0.5 s before its HEARTBEAT,
    // and show nothing of a restart by themselves.
    let restarted = f.faults[0].1;
    let first = autopilot_frames(f)
        .into_iter()
        .find(|(t, id, _)| *t > restarted && (*id == 0 || *id == 32))
        .map(|(t, _, _)| t);
    let first = first.unwrap_or_else(|| panic!("no HEARTBEAT or state from the restarted firmware\n{}", why(f)));
    let late = f.setpoints_after(first + 500_000);
    assert_eq!(late, 0, "{late} setpoints to the rebooted autopilot\n{}", why(f));
    // The restarted firmware is disarmed and was not armed by us.
    if let Some(hb) = f.heartbeat_after {
        assert!(!hb.armed(), "armed after the reboot\n{}", why(f));
    }
}

#[test]
fn arducopter_reboot() {
    if let Some(f) = flown("arducopter_reboot") {
        check_reboot(&f);
    }
}

#[test]
fn px4_reboot() {
    if let Some(f) = flown("px4_reboot") {
        check_reboot(&f);
    }
}

// ---------------------------------------------------------------- the model changes in flight

/// How long the error stays back under the bound before it counts as recovered, s.
const RECOVERED_FOR_S: f64 = 5.0;
/// The rolling window of the error's rms, s.
const WINDOW_S: f64 = 2.0;

/// The time from the change until the 2 s rolling rms of e is back under
/// `bound` and stays there for [`RECOVERED_FOR_S`], stepping 0.25 s; `None`
/// if it never is before the mission ends.
fn recovery_s(f: &Flight, t: f64, bound: f64) -> Option<f64> {
    let end = MISSION_S - WINDOW_S;
    let under = |a: f64| f.rms(a, a + WINDOW_S) <= bound;
    (0..)
        .map(|k| k as f64 * 0.25)
        .take_while(|tau| t + tau + RECOVERED_FOR_S <= end)
        .find(|tau| {
            let from = t + tau;
            (0..=(RECOVERED_FOR_S / 0.25) as usize).all(|j| under(from + j as f64 * 0.25))
        })
}

/// Error against time around the change: an SVG beside the flight's logs.
fn change_figure(f: &Flight, t: f64, bound: f64) -> PathBuf {
    use quadapt::plot::{line_chart, Series};
    let e: Vec<(f64, f64)> = f.rows.iter().filter(|r| r.t >= 0.0).map(|r| (r.t - t, r.e)).collect();
    let rolling: Vec<(f64, f64)> = (0..)
        .map(|k| k as f64 * 0.25)
        .take_while(|a| *a + WINDOW_S <= MISSION_S)
        .map(|a| (a + WINDOW_S - t, f.rms(a, a + WINDOW_S)))
        .collect();
    let (lo, hi) = (e.first().map_or(-t, |p| p.0), e.last().map_or(0.0, |p| p.0));
    let series = [
        Series {
            name: "|e|".into(),
            points: e,
            dashed: false,
        },
        Series {
            name: "2 s rms".into(),
            points: rolling,
            dashed: false,
        },
        Series {
            name: "1.5 x converged".into(),
            points: vec![(lo, bound), (hi, bound)],
            dashed: true,
        },
    ];
    let svg = line_chart(
        &format!("{}: |e| around the change (t = 0)", f.name),
        "t - t_change (s)",
        "|e| (m)",
        &series,
        false,
    );
    let path = f.dir.join(format!("{}.svg", f.name));
    std::fs::write(&path, svg).expect("write the figure");
    path
}

/// The change's figures of one flight: (converged rms, recovery s, rms from 10 s after on), printed.
fn change_line(f: &Flight) -> (f64, Option<f64>, f64) {
    let t = f.fault_t();
    let converged = f.rms(t - 10.0, t);
    let bound = 1.5 * converged;
    let figure = change_figure(f, t, bound);
    let recovered = recovery_s(f, t, bound);
    let after = f.rms(t + 10.0, MISSION_S);
    println!(
        "{}: converged rms {converged:.3} m; peak |e| after {:.3} m; 2 s rms back under 1.5 x converged ({bound:.3} m) after {}; rms from 10 s after the change to the end {after:.3} m; figure {}",
        f.name,
        f.max_e(t, MISSION_S),
        recovered.map_or("never".to_string(), |s| format!("{s:.2} s")),
        figure.display()
    );
    (converged, recovered, after)
}

/// What an adaptive flight must show after a change of the vehicle (issue
/// 30's target): the 2 s rms of e back under 1.5 x its converged value
/// within 10 s and under it from 10 s after the change on, and peak |e|
/// after the change under `peak_limit_m`. Its feed-forward twin (flown
/// beside it) is printed for comparison.
fn check_model_change(f: &Flight, twin: Option<Arc<Flight>>, peak_limit_m: f64) {
    assert_flying_at_fault(f);
    if let Some(b) = &twin {
        change_line(b);
    }
    let (converged, recovered, after) = change_line(f);
    let bound = 1.5 * converged;
    assert!(!f.has_failsafe("geofence"), "the geofence clamped after the change\n{}", why(f));
    // Nothing else either (a landing's disarm once read as a reboot on PX4).
    assert!(
        f.failsafes().is_empty(),
        "failsafes {:?} after the change\n{}",
        f.failsafes(),
        why(f)
    );
    assert_eq!(f.exit, Some(0), "the flight did not complete\n{}", why(f));
    let peak = f.max_e(f.fault_t(), MISSION_S);
    assert!(
        peak < peak_limit_m,
        "peak |e| {peak:.3} m after the change, against {peak_limit_m} m\n{}",
        why(f)
    );
    assert!(
        recovered.is_some_and(|s| s <= 10.0),
        "the error was not back under 1.5 x its converged value within 10 s (recovered after {recovered:?})\n{}",
        why(f)
    );
    assert!(
        after <= bound,
        "rms {after:.3} m from 10 s after the change on, against 1.5 x converged {bound:.3} m\n{}",
        why(f)
    );
}

/// The feed-forward twin of `name`, when this run flies it.
fn twin(name: &str) -> Option<Arc<Flight>> {
    let twin = format!("{name}{FEEDFORWARD}");
    campaign().contains_key(twin.as_str()).then(|| flown(&twin)).flatten()
}

#[test]
fn px4_mass_up_30_percent() {
    if let Some(f) = flown("px4_mass_up_30_percent") {
        // Today's config (kd 2.0), two flights: converged 0.110 and 0.092
        // m, peak 0.240 and 0.198, back under 1.5 x after 0.50 and 7.00 s
        // (at kd 1.2: 0.108, peak 0.206, never above 1.5 x);
        // docs/model-change.md.
        check_model_change(&f, twin(f.name), 0.45);
    }
}

#[test]
fn arducopter_motor_at_80_percent() {
    if let Some(f) = flown("arducopter_motor_at_80_percent") {
        // docs/model-change.md: today's config (position gain 3.0, kd from
        // the prior's lag) peaked at 0.151 and 0.159 m in two flights, back
        // under 1.5 x after 7.25 s; feedforward beside it 0.383 m. At gain
        // 1.5 the peaks were 0.37-0.39 m (four flights), 0.72-0.80 m before
        // the gradient term held while the least squares did not explain
        // the data.
        check_model_change(&f, twin(f.name), 0.3);
    }
}

#[test]
fn px4_mass_up_30_percent_feedforward() {
    // Flown for the comparison; its figures print with the adaptive flight's.
    if let Some(f) = flown("px4_mass_up_30_percent_feedforward") {
        assert_flying_at_fault(&f);
    }
}

#[test]
fn arducopter_motor_at_80_percent_feedforward() {
    if let Some(f) = flown("arducopter_motor_at_80_percent_feedforward") {
        assert_flying_at_fault(&f);
    }
}
