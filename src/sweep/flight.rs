//! One firmware flight of a campaign: the firmware started under an
//! instance lock, `quadapt fly` (this same binary) against it with its
//! `--out` in the run's directory, and the row read back from the run's
//! `summary.json` and `log.csv`. Every process is killed when its handle
//! drops (and, on Linux, when the worker thread that started it ends), so
//! a failed or killed flight leaves nothing running.

use super::firmware::{FlightPlan, FlightRow};
use super::SweepError;
use crate::firmware::{px4_bridge_url, ArduCopterStart, Autopilots, Firmware, FirmwareProcess, Px4Start};
use crate::log::{read_csv, Metrics};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// How long PX4 may take to boot and `fly` to bind its link.
const BOOT_LIMIT: Duration = Duration::from_secs(90);
const BIND_LIMIT: Duration = Duration::from_secs(30);

/// What every flight of a shard shares.
pub(super) struct FlightEnv {
    autopilots: Autopilots,
    /// This binary, whose `fly` flies each run.
    quadapt: PathBuf,
    runs: PathBuf,
    margin_s: f64,
}

/// A `quadapt fly` child, killed on drop.
struct FlyChild {
    child: Child,
    stderr: PathBuf,
}

impl Drop for FlyChild {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl FlyChild {
    /// The address `fly` bound its link on (`link bound on ADDR` in its stderr).
    fn link_addr(&mut self, limit: Duration) -> Result<SocketAddr, String> {
        let t0 = Instant::now();
        loop {
            let text = std::fs::read_to_string(&self.stderr).unwrap_or_default();
            if let Some(addr) = text.lines().find_map(|l| l.split("link bound on ").nth(1)) {
                return addr.trim().parse().map_err(|e| format!("fly's bound address {addr:?}: {e}"));
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                return Err(format!("fly exited ({status}) before binding its link: {}", last_line(&text)));
            }
            if t0.elapsed() > limit {
                return Err(format!("fly did not bind its link within {limit:?}"));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

/// The last line of `text` that says something.
fn last_line(text: &str) -> String {
    text.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("").trim().to_string()
}

impl FlightEnv {
    pub(super) fn new(runs: &Path, margin_s: f64) -> Result<FlightEnv, SweepError> {
        let here = std::env::current_dir().map_err(|source| SweepError::Io {
            path: PathBuf::from("."),
            source,
        })?;
        let quadapt = std::env::current_exe().map_err(|source| SweepError::Io {
            path: PathBuf::from("/proc/self/exe"),
            source,
        })?;
        Ok(FlightEnv {
            autopilots: Autopilots::from_env(&here),
            quadapt,
            runs: runs.to_path_buf(),
            margin_s,
        })
    }

    fn run_dir(&self, plan: &FlightPlan) -> PathBuf {
        self.runs.join(format!(
            "run-{:04}-{}-{}-r{}",
            plan.index, plan.vehicle.name, plan.case, plan.repeat
        ))
    }

    /// Before anything flies: the firmware the shard needs is there (or is
    /// unpacked now), and no run would write over an earlier one's logs.
    pub(super) fn check(&self, plans: &[FlightPlan]) -> Result<(), SweepError> {
        let mut needed: Vec<Firmware> = plans.iter().map(|p| p.vehicle.firmware()).collect();
        needed.sort();
        needed.dedup();
        for fw in needed {
            self.autopilots.ensure(fw)?;
        }
        for p in plans {
            let dir = self.run_dir(p);
            if dir.exists() {
                return Err(super::invalid(
                    "--runs",
                    format!(
                        "{} exists: its logs are an earlier flight's evidence (give another --runs, or remove it)",
                        dir.display()
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Fly `plans`, `parallel` at once, each on a worker thread of its own
    /// (which its processes die with); the rows in the plans' order.
    pub(super) fn fly_all(&self, plans: &[FlightPlan], parallel: usize, on_done: &(dyn Fn(u64) + Sync)) -> Vec<FlightRow> {
        let next = AtomicUsize::new(0);
        let done = AtomicU64::new(0);
        let rows: Mutex<Vec<Option<FlightRow>>> = Mutex::new(vec![None; plans.len()]);
        std::thread::scope(|s| {
            for _ in 0..parallel.min(plans.len()) {
                s.spawn(|| loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(plan) = plans.get(k) else { break };
                    let row = self.fly_one(plan);
                    rows.lock().unwrap_or_else(|p| p.into_inner())[k] = Some(row);
                    on_done(done.fetch_add(1, Ordering::Relaxed) + 1);
                });
            }
        });
        let rows = rows.into_inner().unwrap_or_else(|p| p.into_inner());
        // A worker that panicked left its run empty: a row that says so.
        rows.into_iter()
            .zip(plans)
            .map(|(r, p)| r.unwrap_or_else(|| FlightRow::failed(p, "the flight's worker panicked")))
            .collect()
    }

    /// Fly `plan`; its row whatever happened.
    fn fly_one(&self, plan: &FlightPlan) -> FlightRow {
        let t0 = Instant::now();
        let dir = self.run_dir(plan);
        let mut row = FlightRow::failed(plan, "");
        row.run_dir = dir.display().to_string();
        let flown = std::fs::create_dir_all(&dir)
            .map_err(|e| format!("create {}: {e}", dir.display()))
            .and_then(|()| self.fly(plan, &dir, &mut row));
        row.wall_s = (t0.elapsed().as_secs_f64() * 10.0).round() / 10.0;
        fill_figures(&mut row, &dir.join("fly"));
        match flown {
            Ok(()) => row.completed = true,
            Err(reason) => row.reason = reason,
        }
        row
    }

    fn spawn_fly(&self, plan: &FlightPlan, dir: &Path, url: &str) -> Result<FlyChild, String> {
        let file = |name: &str| std::fs::File::create(dir.join(name)).map_err(|e| format!("create {name}: {e}"));
        let mut cmd = Command::new(&self.quadapt);
        cmd.arg("fly")
            .arg("--config")
            .arg(&plan.vehicle.config)
            .arg("--mission")
            .arg(&plan.vehicle.mission)
            .args(["--case", &plan.case, "--connect", url, "--out"])
            .arg(dir.join("fly"))
            .stdin(Stdio::null())
            .stdout(file("fly.stdout")?)
            .stderr(file("fly.stderr")?);
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "quadapt=info");
        }
        crate::firmware::exit_with_parent(&mut cmd);
        let child = cmd.spawn().map_err(|e| format!("cannot start {}: {e}", self.quadapt.display()))?;
        Ok(FlyChild {
            child,
            stderr: dir.join("fly.stderr"),
        })
    }

    /// Start the firmware and `fly` in the order each needs (ArduCopter
    /// sends to where the bridge already listens; the bridge listens where
    /// PX4 sends), then wait for the flight.
    fn fly(&self, plan: &FlightPlan, dir: &Path, row: &mut FlightRow) -> Result<(), String> {
        let params = plan.vehicle.param_pairs();
        let (fly, fw) = match plan.vehicle.firmware() {
            Firmware::ArduPilot => {
                let mut fly = self.spawn_fly(plan, dir, "udpin:127.0.0.1:0")?;
                let addr = fly.link_addr(BIND_LIMIT)?;
                let spec = ArduCopterStart {
                    model: plan.vehicle.model.clone().unwrap_or_else(|| "quad".into()),
                    params,
                    exit_with_parent: true,
                    ..ArduCopterStart::quad(addr)
                };
                let fw = self
                    .autopilots
                    .start_arducopter(dir, "arducopter", &spec)
                    .map_err(|e| e.to_string())?;
                row.instance = Some(fw.instance);
                (fly, fw)
            }
            Firmware::Px4 => {
                let spec = Px4Start { exit_with_parent: true };
                let mut fw = self.autopilots.start_px4(dir, "px4", &spec).map_err(|e| e.to_string())?;
                row.instance = Some(fw.instance);
                self.autopilots
                    .px4_boot_with(&mut fw, &params, BOOT_LIMIT)
                    .map_err(|e| e.to_string())?;
                (self.spawn_fly(plan, dir, &px4_bridge_url(fw.instance))?, fw)
            }
        };
        let limit = Duration::from_secs_f64(plan.mission_s + self.margin_s);
        wait_flight(fly, fw, limit)
    }
}

/// Until `fly` exits: Ok when it flew its mission, the reason otherwise
/// (its exit and last line, the firmware gone, the time limit).
fn wait_flight(mut fly: FlyChild, mut fw: FirmwareProcess, limit: Duration) -> Result<(), String> {
    let t0 = Instant::now();
    loop {
        if let Ok(Some(status)) = fly.child.try_wait() {
            if status.success() {
                return Ok(());
            }
            let text = std::fs::read_to_string(&fly.stderr).unwrap_or_default();
            return Err(format!("fly exited ({status}): {}", last_line(&text)));
        }
        // ArduPilot's PANIC (a defaults file it cannot read, say) leaves the
        // process up, trying to dump its stack.
        if !fw.is_running() || fw.console_text().contains("PANIC:") {
            return Err(format!(
                "{} (instance {}) exited during the flight: {}",
                fw.firmware.name(),
                fw.instance,
                last_line(&fw.console_text())
            ));
        }
        if t0.elapsed() > limit {
            return Err(format!("the flight ran over {:.0} s", limit.as_secs_f64()));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The figures of the run in `out` (its summary.json and log.csv), as far
/// as they are there.
fn fill_figures(row: &mut FlightRow, out: &Path) {
    let summary: Option<serde_json::Value> = std::fs::read_to_string(out.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    if let Some(run) = summary.as_ref().map(|s| &s["runs"][0]) {
        let num = |v: &serde_json::Value| v.as_f64().filter(|x| x.is_finite());
        row.e_rms = num(&run["rms"]);
        row.e_max = num(&run["max"]);
        row.truth_rms = num(&run["truth"]["rms"]);
        row.truth_rms_last30 = num(&run["truth"]["rms_last30"]);
        row.drift_rms_h = num(&run["truth"]["estimate_drift"]["rms_horizontal"]);
        row.drift_rms_v = num(&run["truth"]["estimate_drift"]["rms_vertical"]);
        row.estimator_resets = run["estimator_resets"].as_u64();
        let failsafes: Vec<&str> = run["failsafes"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|v| v.as_str())
            .collect();
        row.failsafes = failsafes.join("; ");
    }
    let Ok(log) = read_csv(&out.join("log.csv")) else {
        return;
    };
    let (mut e, mut yaw) = (Metrics::new(), Metrics::new());
    for r in &log {
        e.push(r.t, r.e);
        yaw.push(r.t, crate::core::frames::wrap_pi(r.reference[3] - r.pose[3]));
    }
    if !e.is_empty() {
        row.e_rms_last30 = Some(e.rms_last(30.0));
        row.yaw_rms = Some(yaw.finish(0.0).rms);
    }
}
