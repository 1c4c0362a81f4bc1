//! A started firmware: its process, working directory, console and
//! instance number. Dropping it kills the process and waits for it, so a
//! failed flight, an early return or a panic leaves nothing running.

use super::{io, tail, Firmware, FirmwareError, InstanceLock};
use std::ffi::OsString;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A running firmware. Killed on drop; its console is kept in `console`.
#[derive(Debug)]
pub struct FirmwareProcess {
    pub firmware: Firmware,
    pub instance: u32,
    pub dir: PathBuf,
    pub console: PathBuf,
    pub started: Instant,
    child: Child,
    /// How it was started, for [`FirmwareProcess::restart`].
    program: OsString,
    args: Vec<OsString>,
    envs: Vec<(OsString, OsString)>,
    exit_with_parent: bool,
    /// Starts so far (1 + restarts).
    pub starts: u32,
    _lock: InstanceLock,
}

impl Drop for FirmwareProcess {
    fn drop(&mut self) {
        self.kill();
    }
}

/// `cmd` killed by the kernel when the thread that starts it ends (Linux;
/// nothing elsewhere), so that a campaign killed outright leaves no
/// firmware or bridge behind. Its handle must then live on that thread.
pub fn exit_with_parent(cmd: &mut Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: prctl(PR_SET_PDEATHSIG) is async-signal-safe and touches
        // only the child's own state between fork and exec.
        unsafe {
            cmd.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = cmd;
}

/// Start `cmd` in `dir`, stdout and stderr into `console`.
fn spawn(mut cmd: Command, dir: &Path, console: &Path, exit_with_parent: bool) -> Result<Child, FirmwareError> {
    let out = File::create(console).map_err(io(format!("create {}", console.display())))?;
    let err = out.try_clone().map_err(io("clone the console file"))?;
    cmd.current_dir(dir).stdin(Stdio::null()).stdout(out).stderr(err);
    if exit_with_parent {
        self::exit_with_parent(&mut cmd);
    }
    cmd.spawn()
        .map_err(|e| FirmwareError::Command(format!("cannot start {cmd:?}: {e}")))
}

impl FirmwareProcess {
    /// Start `cmd` (built for `lock`'s instance) in `dir`, its console in
    /// `dir/console.log`.
    pub(super) fn launch(
        firmware: Firmware,
        lock: InstanceLock,
        dir: PathBuf,
        cmd: Command,
        exit_with_parent: bool,
    ) -> Result<FirmwareProcess, FirmwareError> {
        let program = cmd.get_program().to_os_string();
        let args = cmd.get_args().map(|a| a.to_os_string()).collect();
        let envs = cmd
            .get_envs()
            .filter_map(|(k, v)| Some((k.to_os_string(), v?.to_os_string())))
            .collect();
        let console = dir.join("console.log");
        let child = spawn(cmd, &dir, &console, exit_with_parent)?;
        Ok(FirmwareProcess {
            firmware,
            instance: lock.n,
            dir,
            console,
            started: Instant::now(),
            child,
            program,
            args,
            envs,
            exit_with_parent,
            starts: 1,
            _lock: lock,
        })
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Kill the process (SIGKILL: a power cut, no shutdown) and wait for it
    /// to be gone; the instance number stays taken.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// A reboot: kill it, then start the same command again in the same
    /// working directory with the same instance (same ports). ArduCopter
    /// restarts without `-w`, so it keeps its parameters as a real
    /// autopilot does across a reboot. The console of this start goes to
    /// `console.N.log` (`console` is updated).
    pub fn restart(&mut self) -> Result<(), FirmwareError> {
        self.kill();
        let mut cmd = Command::new(&self.program);
        let wipe = self.firmware == Firmware::ArduPilot;
        cmd.args(self.args.iter().filter(|a| !(wipe && a.to_str() == Some("-w"))));
        for (k, v) in &self.envs {
            cmd.env(k, v);
        }
        self.starts += 1;
        let console = self.dir.join(format!("console.{}.log", self.starts));
        self.child = spawn(cmd, &self.dir, &console, self.exit_with_parent)?;
        self.console = console;
        self.started = Instant::now();
        Ok(())
    }

    /// The console so far (stdout and stderr).
    pub fn console_text(&self) -> String {
        std::fs::read_to_string(&self.console).unwrap_or_default()
    }

    /// A failure of this process, with the end of its console.
    pub fn failure(&self, what: impl Into<String>) -> FirmwareError {
        FirmwareError::Failed {
            firmware: self.firmware.name(),
            instance: self.instance,
            what: what.into(),
            console: tail(&self.console_text(), 30),
        }
    }

    /// Wait until the console shows `needle` (PX4's "Startup script
    /// returned successfully", say); the console's tail in the error when
    /// the process exits or `limit` passes first.
    pub fn wait_console(&mut self, needle: &str, limit: Duration) -> Result<(), FirmwareError> {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            if self.console_text().contains(needle) {
                return Ok(());
            }
            if !self.is_running() {
                return Err(self.failure(format!("exited before printing {needle:?}")));
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        Err(self.failure(format!("did not print {needle:?} within {limit:?}")))
    }
}
