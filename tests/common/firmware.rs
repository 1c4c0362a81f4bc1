//! Real autopilot firmware in the loop: PX4 SITL (SIH) and ArduCopter SITL,
//! started by the library's launcher (`quadapt::firmware`: unpacking, the
//! instance locks that `quadapt sweep` shares, kill on drop), with the
//! tests' own rule on top: a missing firmware fails the test with the
//! reason, or is a loud skip with `QUADAPT_ALLOW_MISSING_FIRMWARE=1`.
#![allow(dead_code)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use super::root;
// Not every test binary that includes this file names both.
#[allow(unused_imports)]
pub use quadapt::firmware::{px4_bridge_url, Firmware};
use quadapt::firmware::{ArduCopterStart, Autopilots, Px4Start};

/// Where the firmware is unpacked and unpacked from, as the library finds
/// it from this clone.
pub fn autopilots() -> Autopilots {
    Autopilots::from_env(&root())
}

/// `target/autopilots`, or `$QUADAPT_AUTOPILOTS` when set.
pub fn autopilots_dir() -> PathBuf {
    autopilots().dir
}

/// The variable that lets a machine without the firmware skip the firmware
/// tests instead of failing them (named in the README).
pub const ALLOW_MISSING_FIRMWARE: &str = "QUADAPT_ALLOW_MISSING_FIRMWARE";

/// Where the packed firmware comes from: `$QUADAPT_FIRMWARE_SRC`, or
/// `../shared/autopilots` beside the clone.
pub fn firmware_source() -> PathBuf {
    autopilots().source
}

/// Unpack the firmware (see [`Autopilots::unpack`]).
pub fn unpack() -> Result<(), String> {
    autopilots().unpack().map_err(|e| e.to_string())
}

/// Whether `fw` can run. When it is not unpacked it is unpacked; when that
/// fails the test fails with the reason, unless
/// `QUADAPT_ALLOW_MISSING_FIRMWARE=1`: then it says SKIPPED on the terminal
/// (not in the captured output, so `cargo test` shows it) and the caller
/// returns. Missing firmware never passes silently.
pub fn available(fw: Firmware, test: &str) -> bool {
    let Err(e) = autopilots().ensure(fw) else {
        return true;
    };
    let msg = format!("{test}: {e}");
    if std::env::var(ALLOW_MISSING_FIRMWARE).as_deref() != Ok("1") {
        panic!("{msg}\n(or set {ALLOW_MISSING_FIRMWARE}=1 to skip the firmware tests)");
    }
    // Straight to the terminal: the test harness captures only print! macros.
    let _ = writeln!(std::io::stderr(), "\n!!!!! SKIPPED ({ALLOW_MISSING_FIRMWARE}=1) {msg}\n");
    false
}

/// A running firmware, killed on drop; the library's process with the
/// waits that fail the test instead of returning an error.
pub struct FirmwareProcess(quadapt::firmware::FirmwareProcess);

impl std::ops::Deref for FirmwareProcess {
    type Target = quadapt::firmware::FirmwareProcess;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl std::ops::DerefMut for FirmwareProcess {
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.0
    }
}

impl FirmwareProcess {
    /// Wait until the console shows `needle`; panics with the console after `limit`.
    pub fn wait_console(&mut self, needle: &str, limit: Duration) {
        if let Err(e) = self.0.wait_console(needle, limit) {
            panic!("{e}");
        }
    }

    /// A reboot on the same instance (see the library's `restart`).
    pub fn restart(&mut self) {
        if let Err(e) = self.0.restart() {
            panic!("{e}");
        }
    }
}

/// Working directories under `target/autopilots/runs`, kept after the test for their logs.
fn runs_dir() -> PathBuf {
    autopilots_dir().join("runs")
}

fn started(what: &str, r: Result<quadapt::firmware::FirmwareProcess, quadapt::firmware::FirmwareError>) -> FirmwareProcess {
    FirmwareProcess(r.unwrap_or_else(|e| panic!("start {what}: {e}")))
}

/// PX4 SITL with SIH (airframe 10040), instance N: its onboard link sends
/// to UDP 14540 + N from 14580 + N, so the bridge listens on
/// `px4_bridge_url(N)`.
pub fn start_px4(tag: &str) -> FirmwareProcess {
    started(
        "PX4",
        autopilots().start_px4(&runs_dir(), &format!("px4-{tag}"), &Px4Start::default()),
    )
}

/// ArduCopter SITL (quad, ArduPilot's SITL defaults, wiped parameters),
/// its SERIAL0 sending MAVLink to `bridge` (`127.0.0.1:PORT`, where the
/// bridge already listens: the port comes from the bridge).
pub fn start_arducopter(tag: &str, bridge: std::net::SocketAddr) -> FirmwareProcess {
    start_arducopter_with(tag, bridge, None, None)
}

fn start_copter(tag: &str, spec: &ArduCopterStart) -> FirmwareProcess {
    started(
        "ArduCopter",
        autopilots().start_arducopter(&runs_dir(), &format!("arducopter-{tag}"), spec),
    )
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
    let spec = ArduCopterStart {
        serial1,
        extra_defaults: extra_defaults.map(Path::to_path_buf),
        ..ArduCopterStart::quad(bridge)
    };
    start_copter(tag, &spec)
}

/// ArduCopter SITL of another frame (`--model hexa|y6|octa|...`), with
/// `frame_params` (`NAME VALUE` lines: the `FRAME_CLASS` / `FRAME_TYPE`
/// the model needs, as ArduPilot's `Tools/autotest` pairs them) in a
/// defaults file after ArduPilot's own; otherwise as [`start_arducopter`].
pub fn start_arducopter_frame(tag: &str, bridge: std::net::SocketAddr, model: &str, frame_params: &str) -> FirmwareProcess {
    let params = frame_params
        .lines()
        .filter_map(|l| l.split_once(char::is_whitespace))
        .map(|(k, v)| (k.to_string(), v.trim().to_string()))
        .collect();
    let spec = ArduCopterStart {
        model: model.to_string(),
        params,
        ..ArduCopterStart::quad(bridge)
    };
    start_copter(tag, &spec)
}
