//! The real autopilot firmware as processes: ArduCopter SITL and PX4 SITL
//! with SIH, unpacked from `../shared/autopilots` into `target/autopilots`
//! (or `$QUADAPT_AUTOPILOTS`), each started in its own working directory
//! with its own instance number (its ports), taken under a file lock in
//! `AUTOPILOTS/instances/` so that every test binary and campaign on one
//! machine draws from the same numbers. A started firmware is killed when
//! its handle drops, whatever became of the flight.
//!
//! I/O only: no bridge, no config; the campaign and the tests decide what
//! to fly against it.

mod instance;
mod process;
mod start;

pub use instance::{InstanceLock, FIRST_INSTANCE, LAST_INSTANCE};
pub use process::{exit_with_parent, FirmwareProcess};
pub use start::{px4_bridge_url, ArduCopterStart, Px4Start, PX4_BOOTED};

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Which firmware.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub enum Firmware {
    #[serde(rename = "px4")]
    Px4,
    #[serde(rename = "arducopter")]
    ArduPilot,
}

impl Firmware {
    /// In words, for messages.
    pub fn name(self) -> &'static str {
        match self {
            Firmware::Px4 => "PX4 SITL (SIH)",
            Firmware::ArduPilot => "ArduCopter SITL",
        }
    }

    /// As a campaign file and a table name it.
    pub fn key(self) -> &'static str {
        match self {
            Firmware::Px4 => "px4",
            Firmware::ArduPilot => "arducopter",
        }
    }

    pub fn from_key(key: &str) -> Option<Firmware> {
        [Firmware::ArduPilot, Firmware::Px4].into_iter().find(|f| f.key() == key)
    }
}

/// Why a firmware could not be found, unpacked, started or talked to.
#[derive(Debug, thiserror::Error)]
pub enum FirmwareError {
    #[error("{firmware} is not unpacked in {dir} and cannot be: {reason}")]
    Missing {
        firmware: &'static str,
        dir: PathBuf,
        reason: String,
    },
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error("no free firmware instance number in {FIRST_INSTANCE}..={LAST_INSTANCE} (locks in {0})")]
    NoInstance(PathBuf),
    #[error("{firmware} (instance {instance}) {what}; console tail:\n{console}")]
    Failed {
        firmware: &'static str,
        instance: u32,
        what: String,
        console: String,
    },
    #[error("{0}")]
    Command(String),
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> FirmwareError {
    let what = what.into();
    move |source| FirmwareError::Io { what, source }
}

/// The variable naming the unpacked firmware's directory.
pub const AUTOPILOTS_VAR: &str = "QUADAPT_AUTOPILOTS";
/// The variable naming where the packed firmware comes from.
pub const SOURCE_VAR: &str = "QUADAPT_FIRMWARE_SRC";

/// The packed files [`Autopilots::unpack`] reads.
const PACKED: [&str; 3] = ["arducopter.xz", "copter.parm", "px4-sitl.tar.xz"];

/// Where the firmware is unpacked (`dir`) and where it is unpacked from
/// (`source`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Autopilots {
    pub dir: PathBuf,
    pub source: PathBuf,
}

impl Autopilots {
    /// `$QUADAPT_AUTOPILOTS`, else `ROOT/target/autopilots`; from
    /// `$QUADAPT_FIRMWARE_SRC`, else `ROOT/../shared/autopilots`. `root` is
    /// the clone (the tests) or the directory a command runs in.
    pub fn from_env(root: &Path) -> Autopilots {
        let var = |name: &str| std::env::var_os(name).filter(|v| !v.is_empty()).map(PathBuf::from);
        Autopilots {
            dir: var(AUTOPILOTS_VAR).unwrap_or_else(|| root.join("target/autopilots")),
            source: var(SOURCE_VAR).unwrap_or_else(|| root.join("../shared/autopilots")),
        }
    }

    pub fn binary(&self, fw: Firmware) -> PathBuf {
        match fw {
            Firmware::Px4 => self.dir.join("px4/bin/px4"),
            Firmware::ArduPilot => self.dir.join("arducopter"),
        }
    }

    /// ArduPilot's own SITL defaults, the first of ArduCopter's defaults files.
    pub fn copter_parm(&self) -> PathBuf {
        self.dir.join("copter.parm")
    }

    /// What is missing for `fw` (empty when it is unpacked).
    pub fn missing(&self, fw: Firmware) -> Vec<PathBuf> {
        let mut need = vec![self.binary(fw)];
        if fw == Firmware::ArduPilot {
            need.push(self.copter_parm());
        }
        need.into_iter().filter(|p| !p.is_file()).collect()
    }

    /// `fw` ready to start: unpacked already, or unpacked now; the reason
    /// otherwise.
    pub fn ensure(&self, fw: Firmware) -> Result<(), FirmwareError> {
        if self.missing(fw).is_empty() {
            return Ok(());
        }
        let reason = match self.unpack() {
            Ok(()) if self.missing(fw).is_empty() => return Ok(()),
            Ok(()) => format!("unpacking left {} missing", join_paths(&self.missing(fw))),
            Err(e) => e.to_string(),
        };
        Err(FirmwareError::Missing {
            firmware: fw.name(),
            dir: self.dir.clone(),
            reason,
        })
    }

    /// Unpack the firmware from `source` into `dir` (the steps
    /// `scripts/test` takes), under a file lock so that processes starting
    /// side by side unpack it once. Leaves an up-to-date unpack alone.
    pub fn unpack(&self) -> Result<(), FirmwareError> {
        let src = &self.source;
        let absent: Vec<PathBuf> = PACKED.iter().map(|f| src.join(f)).filter(|p| !p.is_file()).collect();
        if !absent.is_empty() {
            return Err(FirmwareError::Command(format!(
                "the packed firmware is not there either (missing {}; clone beside ../shared or set {SOURCE_VAR})",
                join_paths(&absent)
            )));
        }
        let dir = &self.dir;
        std::fs::create_dir_all(dir).map_err(io(format!("create {}", dir.display())))?;
        let lock = File::create(dir.join("unpack.lock")).map_err(io("unpack lock file"))?;
        lock.lock().map_err(io(format!("lock {}", dir.display())))?;
        if run(Command::new("xz").arg("--version")).is_err() {
            return Err(FirmwareError::Command(
                "xz is missing (install with: sudo apt-get install xz-utils)".into(),
            ));
        }
        let copter = self.binary(Firmware::ArduPilot);
        if stale(&src.join("arducopter.xz"), &copter) {
            // Into a part file first: a process starting meanwhile never runs half a binary.
            let part = dir.join("arducopter.part");
            let out = File::create(&part).map_err(io(format!("create {}", part.display())))?;
            run(Command::new("xz").arg("-dc").arg(src.join("arducopter.xz")).stdout(out))?;
            run(Command::new("chmod").arg("+x").arg(&part))?;
            std::fs::rename(&part, &copter).map_err(io(format!("rename {}", part.display())))?;
        }
        // Only when out of date: a process that took the lock after another
        // one unpacked must not rewrite a file a running ArduCopter reads.
        if stale(&src.join("copter.parm"), &self.copter_parm()) {
            std::fs::copy(src.join("copter.parm"), self.copter_parm()).map_err(io("copy copter.parm"))?;
        }
        if stale(&src.join("px4-sitl.tar.xz"), &self.binary(Firmware::Px4)) {
            let _ = std::fs::remove_dir_all(dir.join("px4"));
            // -m: the files take the time of unpacking, which `stale` compares.
            run(Command::new("tar").arg("-C").arg(dir).arg("-xmJf").arg(src.join("px4-sitl.tar.xz")))?;
        }
        Ok(())
    }

    /// Take a free instance number (see [`InstanceLock`]).
    pub fn take_instance(&self) -> Result<InstanceLock, FirmwareError> {
        InstanceLock::take(&self.dir.join("instances"))
    }
}

fn join_paths(paths: &[PathBuf]) -> String {
    paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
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

fn run(cmd: &mut Command) -> Result<(), FirmwareError> {
    let out = cmd
        .output()
        .map_err(|e| FirmwareError::Command(format!("cannot run {cmd:?}: {e}")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(FirmwareError::Command(format!(
            "{cmd:?} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )))
    }
}

/// The last `n` lines of `text`.
pub fn tail(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn firmware_keys_read_back_and_an_empty_directory_says_what_is_missing() {
        for fw in [Firmware::ArduPilot, Firmware::Px4] {
            assert_eq!(Firmware::from_key(fw.key()), Some(fw));
        }
        assert_eq!(Firmware::from_key("betaflight"), None);
        let empty = tempfile::tempdir().unwrap();
        let a = Autopilots {
            dir: empty.path().join("unpacked"),
            source: empty.path().join("packed"),
        };
        assert_eq!(a.missing(Firmware::ArduPilot).len(), 2);
        let e = a.ensure(Firmware::Px4).unwrap_err().to_string();
        assert!(e.contains("PX4 SITL (SIH) is not unpacked") && e.contains("px4-sitl.tar.xz"), "{e}");
    }
}
