//! Real autopilot firmware in the loop: PX4 SITL (SIH) and ArduCopter SITL,
//! unpacked into `target/autopilots/` from `../shared/autopilots/` by
//! `scripts/test`, or by the first test that needs it.
//!
//! Each started firmware gets its own working directory (parameters,
//! dataman, eeprom, logs) and its own instance number, taken under a file
//! lock so that test binaries running side by side never share ports. The
//! process is killed when its handle drops.
#![allow(dead_code)]

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use super::{root, Reaped};

/// Which firmware.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Firmware {
    Px4,
    ArduPilot,
}

impl Firmware {
    pub fn name(self) -> &'static str {
        match self {
            Firmware::Px4 => "PX4 SITL (SIH)",
            Firmware::ArduPilot => "ArduCopter SITL",
        }
    }

    fn binary(self) -> PathBuf {
        match self {
            Firmware::Px4 => autopilots_dir().join("px4/bin/px4"),
            Firmware::ArduPilot => autopilots_dir().join("arducopter"),
        }
    }
}

/// `target/autopilots`, or `$QUADAPT_AUTOPILOTS` when set.
pub fn autopilots_dir() -> PathBuf {
    std::env::var_os("QUADAPT_AUTOPILOTS")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target/autopilots"))
}

/// The variable that lets a machine without the firmware skip the firmware
/// tests instead of failing them (named in the README).
pub const ALLOW_MISSING_FIRMWARE: &str = "QUADAPT_ALLOW_MISSING_FIRMWARE";

/// Where the packed firmware comes from: `$QUADAPT_FIRMWARE_SRC`, or
/// `../shared/autopilots` beside the clone.
pub fn firmware_source() -> PathBuf {
    std::env::var_os("QUADAPT_FIRMWARE_SRC")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("../shared/autopilots"))
}

/// The packed files [`unpack`] reads from [`firmware_source`].
const PACKED: [&str; 3] = ["arducopter.xz", "copter.parm", "px4-sitl.tar.xz"];

/// What is missing for `fw` in [`autopilots_dir`] (empty when unpacked).
fn missing(fw: Firmware) -> Vec<String> {
    let mut missing = vec![];
    let bin = fw.binary();
    if !bin.is_file() {
        missing.push(bin.display().to_string());
    }
    let parm = autopilots_dir().join("copter.parm");
    if fw == Firmware::ArduPilot && !parm.is_file() {
        missing.push(parm.display().to_string());
    }
    missing
}

/// Whether `packed` is newer than what was unpacked from it (`unpacked`
/// missing counts as older), so a new `../shared/autopilots` is unpacked again.
fn stale(packed: &Path, unpacked: &Path) -> bool {
    let time = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    match (time(packed), time(unpacked)) {
        (Some(src), Some(dst)) => src > dst,
        _ => true,
    }
}

fn run(cmd: &mut Command) -> Result<(), String> {
    let out = cmd.output().map_err(|e| format!("cannot run {cmd:?}: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{cmd:?} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Unpack the firmware from [`firmware_source`] into [`autopilots_dir`] (the
/// steps `scripts/test` takes), under a file lock so that test binaries
/// starting side by side unpack it once. Leaves an up-to-date unpack alone.
pub fn unpack() -> Result<(), String> {
    let src = firmware_source();
    let absent: Vec<String> = PACKED
        .iter()
        .map(|f| src.join(f))
        .filter(|p| !p.is_file())
        .map(|p| p.display().to_string())
        .collect();
    if !absent.is_empty() {
        return Err(format!(
            "the packed firmware is not there either (missing {}; clone beside ../shared or set QUADAPT_FIRMWARE_SRC)",
            absent.join(", ")
        ));
    }
    let dir = autopilots_dir();
    std::fs::create_dir_all(&dir).map_err(|e| format!("create {}: {e}", dir.display()))?;
    let lock = File::create(dir.join("unpack.lock")).map_err(|e| format!("unpack lock file: {e}"))?;
    lock.lock().map_err(|e| format!("lock {}: {e}", dir.display()))?;
    if run(Command::new("xz").arg("--version")).is_err() {
        return Err("xz is missing (install with: sudo apt-get install xz-utils)".to_string());
    }
    let copter = dir.join("arducopter");
    if stale(&src.join("arducopter.xz"), &copter) {
        // Into a part file first: a test starting meanwhile never runs half a binary.
        let part = dir.join("arducopter.part");
        let out = File::create(&part).map_err(|e| format!("create {}: {e}", part.display()))?;
        run(Command::new("xz").arg("-dc").arg(src.join("arducopter.xz")).stdout(out))?;
        run(Command::new("chmod").arg("+x").arg(&part))?;
        std::fs::rename(&part, &copter).map_err(|e| format!("rename {}: {e}", part.display()))?;
    }
    // Only when out of date: a test that took the lock after another one
    // unpacked must not rewrite a file a running ArduCopter is reading.
    if stale(&src.join("copter.parm"), &dir.join("copter.parm")) {
        std::fs::copy(src.join("copter.parm"), dir.join("copter.parm")).map_err(|e| format!("copy copter.parm: {e}"))?;
    }
    if stale(&src.join("px4-sitl.tar.xz"), &Firmware::Px4.binary()) {
        let _ = std::fs::remove_dir_all(dir.join("px4"));
        // -m: the files take the time of unpacking, which `stale` compares.
        run(Command::new("tar")
            .arg("-C")
            .arg(&dir)
            .arg("-xmJf")
            .arg(src.join("px4-sitl.tar.xz")))?;
    }
    Ok(())
}

/// Whether `fw` can run. When it is not unpacked in [`autopilots_dir`] it is
/// unpacked from [`firmware_source`]; when that fails the test fails with the
/// reason, unless `QUADAPT_ALLOW_MISSING_FIRMWARE=1`: then it says SKIPPED on
/// the terminal (not in the captured output, so `cargo test` shows it) and
/// the caller returns. Missing firmware never passes silently.
pub fn available(fw: Firmware, test: &str) -> bool {
    if missing(fw).is_empty() {
        return true;
    }
    let reason = match unpack() {
        Ok(()) if missing(fw).is_empty() => return true,
        Ok(()) => format!("unpacking left {} missing", missing(fw).join(", ")),
        Err(e) => e,
    };
    let msg = format!(
        "{test}: {} is not unpacked in {} and cannot be: {reason}",
        fw.name(),
        autopilots_dir().display()
    );
    if std::env::var(ALLOW_MISSING_FIRMWARE).as_deref() != Ok("1") {
        panic!("{msg}\n(or set {ALLOW_MISSING_FIRMWARE}=1 to skip the firmware tests)");
    }
    // Straight to the terminal: the test harness captures only print! macros.
    let _ = writeln!(std::io::stderr(), "\n!!!!! SKIPPED ({ALLOW_MISSING_FIRMWARE}=1) {msg}\n");
    false
}

/// One instance number, held for as long as the lock file is open.
struct InstanceLock {
    n: u32,
    _file: File,
}

fn take_instance() -> InstanceLock {
    let dir = autopilots_dir().join("instances");
    std::fs::create_dir_all(&dir).expect("create target/autopilots/instances");
    // Instances 1..: 0 is what a user starts by hand (PX4's 14540, Copter's 5760).
    for n in 1..20 {
        let f = File::create(dir.join(format!("{n}.lock"))).expect("instance lock file");
        if f.try_lock().is_ok() {
            return InstanceLock { n, _file: f };
        }
    }
    panic!("no free firmware instance number in 1..20");
}

/// A running firmware. Killed on drop; its console is kept in `console`.
pub struct FirmwareProcess {
    pub firmware: Firmware,
    pub instance: u32,
    pub dir: PathBuf,
    pub console: PathBuf,
    pub started: Instant,
    child: Reaped,
    /// How it was started, for [`FirmwareProcess::restart`].
    program: std::ffi::OsString,
    args: Vec<std::ffi::OsString>,
    envs: Vec<(std::ffi::OsString, std::ffi::OsString)>,
    /// Starts so far (1 + restarts).
    pub starts: u32,
    _lock: InstanceLock,
}

impl FirmwareProcess {
    pub fn pid(&self) -> u32 {
        self.child.0.id()
    }

    pub fn is_running(&mut self) -> bool {
        matches!(self.child.0.try_wait(), Ok(None))
    }

    /// Kill the process (SIGKILL: a power cut, no shutdown) and wait for it
    /// to be gone; the instance number stays taken.
    pub fn kill(&mut self) {
        let _ = self.child.0.kill();
        let _ = self.child.0.wait();
    }

    /// A reboot: kill it, then start the same command again in the same
    /// working directory with the same instance (same ports). ArduCopter
    /// restarts without `-w`, so it keeps its parameters as a real
    /// autopilot does across a reboot. The console of this start goes to
    /// `console.N.log` (`console` is updated).
    pub fn restart(&mut self) {
        self.kill();
        let mut cmd = Command::new(&self.program);
        let wipe = self.firmware == Firmware::ArduPilot;
        cmd.args(self.args.iter().filter(|a| !(wipe && a.to_str() == Some("-w"))));
        for (k, v) in &self.envs {
            cmd.env(k, v);
        }
        self.starts += 1;
        let console = self.dir.join(format!("console.{}.log", self.starts));
        let (child, _) = spawn_logged_to(cmd, &self.dir, &console);
        self.child = Reaped(child);
        self.console = console;
        self.started = Instant::now();
    }

    /// The console so far (stdout and stderr).
    pub fn console_text(&self) -> String {
        std::fs::read_to_string(&self.console).unwrap_or_default()
    }

    /// Wait until the console shows `needle` (PX4's "Startup script
    /// returned successfully", say); panics with the console after `limit`.
    pub fn wait_console(&mut self, needle: &str, limit: Duration) {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            if self.console_text().contains(needle) {
                return;
            }
            assert!(self.is_running(), "{} exited:\n{}", self.firmware.name(), self.console_text());
            std::thread::sleep(Duration::from_millis(100));
        }
        panic!(
            "{} did not print {needle:?} within {limit:?}:\n{}",
            self.firmware.name(),
            self.console_text()
        );
    }
}

fn spawn_logged(cmd: Command, dir: &Path) -> (Child, PathBuf) {
    spawn_logged_to(cmd, dir, &dir.join("console.log"))
}

fn spawn_logged_to(mut cmd: Command, dir: &Path, console: &Path) -> (Child, PathBuf) {
    let console = console.to_path_buf();
    let out = File::create(&console).expect("console log");
    let err = out.try_clone().expect("clone console log");
    let child = cmd
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {cmd:?}: {e}"));
    (child, console)
}

/// A fresh working directory under `target/autopilots/runs`, kept after the
/// test for its logs.
fn work_dir(tag: &str, instance: u32) -> PathBuf {
    let dir = autopilots_dir()
        .join("runs")
        .join(format!("{tag}-{instance}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("firmware working directory");
    dir
}

/// Take an instance number and a working directory, and start the
/// command `build` makes for them, its console logged there.
fn launch(firmware: Firmware, tag: &str, build: impl FnOnce(u32, &Path) -> Command) -> FirmwareProcess {
    let lock = take_instance();
    let n = lock.n;
    let dir = work_dir(tag, n);
    let cmd = build(n, &dir);
    let program = cmd.get_program().to_os_string();
    let args = cmd.get_args().map(|a| a.to_os_string()).collect();
    let envs = cmd
        .get_envs()
        .filter_map(|(k, v)| Some((k.to_os_string(), v?.to_os_string())))
        .collect();
    let (child, console) = spawn_logged(cmd, &dir);
    FirmwareProcess {
        firmware,
        instance: n,
        dir,
        console,
        started: Instant::now(),
        child: Reaped(child),
        program,
        args,
        envs,
        starts: 1,
        _lock: lock,
    }
}

/// PX4 SITL with SIH (airframe 10040), instance N: its onboard link sends
/// to UDP 14540 + N from 14580 + N, so the bridge listens on
/// `px4_bridge_url(N)`.
pub fn start_px4(tag: &str) -> FirmwareProcess {
    launch(Firmware::Px4, &format!("px4-{tag}"), |n, dir| {
        let mut cmd = Command::new(Firmware::Px4.binary());
        cmd.env("PX4_SYS_AUTOSTART", "10040")
            .env("PX4_SIMULATOR", "sihsim")
            .env("PX4_SIM_MODEL", "sihsim_quadx")
            .arg("-d")
            .arg("-i")
            .arg(n.to_string())
            .arg("-w")
            .arg(dir)
            .arg(autopilots_dir().join("px4/etc"));
        cmd
    })
}

/// Where the bridge listens for PX4 instance `n`.
pub fn px4_bridge_url(n: u32) -> String {
    format!("udpin:127.0.0.1:{}", 14540 + n)
}

/// ArduCopter SITL (quad, ArduPilot's SITL defaults, wiped parameters),
/// its SERIAL0 sending MAVLink to `bridge` (`127.0.0.1:PORT`, where the
/// bridge already listens: the port comes from the bridge).
pub fn start_arducopter(tag: &str, bridge: std::net::SocketAddr) -> FirmwareProcess {
    start_arducopter_with(tag, bridge, None, None)
}

/// [`start_arducopter`] with a second MAVLink port, SERIAL1 sending to
/// `serial1` (a socket the test bound), and a second defaults file
/// (`NAME VALUE` lines) after ArduPilot's own.
pub fn start_arducopter_with(
    tag: &str,
    bridge: std::net::SocketAddr,
    serial1: Option<std::net::SocketAddr>,
    extra_defaults: Option<&Path>,
) -> FirmwareProcess {
    launch(Firmware::ArduPilot, &format!("arducopter-{tag}"), |n, _| {
        let mut defaults = autopilots_dir().join("copter.parm").into_os_string();
        if let Some(extra) = extra_defaults {
            defaults.push(",");
            defaults.push(extra);
        }
        let mut cmd = Command::new(Firmware::ArduPilot.binary());
        cmd.args(["--model", "quad", "--defaults"])
            .arg(defaults)
            .args(["-w", "-I", &n.to_string()])
            .arg("--serial0")
            .arg(format!("udpclient:{}:{}", bridge.ip(), bridge.port()))
            .arg("--serial1")
            .arg(serial1.map_or("none".to_string(), |a| format!("udpclient:{}:{}", a.ip(), a.port())))
            .args(["--serial2", "none"]);
        cmd
    })
}

/// ArduCopter SITL of another frame (`--model hexa|y6|octa|...`), with
/// `frame_params` (`NAME VALUE` lines: the `FRAME_CLASS` / `FRAME_TYPE`
/// the model needs, as ArduPilot's `Tools/autotest` pairs them) in a
/// defaults file after ArduPilot's own; otherwise as [`start_arducopter`].
pub fn start_arducopter_frame(tag: &str, bridge: std::net::SocketAddr, model: &str, frame_params: &str) -> FirmwareProcess {
    let model = model.to_string();
    let frame_params = frame_params.to_string();
    launch(Firmware::ArduPilot, &format!("arducopter-{tag}"), move |n, dir| {
        let extra = dir.join("frame.parm");
        std::fs::write(&extra, frame_params).expect("frame defaults file");
        let mut defaults = autopilots_dir().join("copter.parm").into_os_string();
        defaults.push(",");
        defaults.push(&extra);
        let mut cmd = Command::new(Firmware::ArduPilot.binary());
        cmd.args(["--model", &model, "--defaults"])
            .arg(defaults)
            .args(["-w", "-I", &n.to_string()])
            .arg("--serial0")
            .arg(format!("udpclient:{}:{}", bridge.ip(), bridge.port()))
            .args(["--serial1", "none", "--serial2", "none"]);
        cmd
    })
}
