//! How each firmware is started: ArduCopter SITL with a model and
//! defaults files, PX4 SITL with SIH (airframe 10040) and `param set`
//! through its shell once booted.

use super::{io, Autopilots, Firmware, FirmwareError, FirmwareProcess};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// What PX4 prints when its start script has run: its shell answers from here on.
pub const PX4_BOOTED: &str = "Startup script returned successfully";

/// An ArduCopter SITL start.
#[derive(Debug, Clone, PartialEq)]
pub struct ArduCopterStart {
    /// `--model`: `quad`, `hexa`, `octa`, `y6`, `octa-quad`, `x`, ...
    pub model: String,
    /// Where SERIAL0 sends MAVLink (the bridge listens there first).
    pub serial0: SocketAddr,
    /// A second MAVLink port (a test's own link), or none.
    pub serial1: Option<SocketAddr>,
    /// A defaults file after ArduPilot's own.
    pub extra_defaults: Option<PathBuf>,
    /// `NAME VALUE` parameters (`FRAME_CLASS`, `SIM_*`), written into a
    /// defaults file of the working directory after the others.
    pub params: Vec<(String, String)>,
    /// Killed by the kernel when the starting thread ends (see [`FirmwareProcess`]).
    pub exit_with_parent: bool,
}

impl ArduCopterStart {
    /// ArduPilot's `quad` sending to `serial0`, nothing else.
    pub fn quad(serial0: SocketAddr) -> ArduCopterStart {
        ArduCopterStart {
            model: "quad".into(),
            serial0,
            serial1: None,
            extra_defaults: None,
            params: Vec::new(),
            exit_with_parent: false,
        }
    }
}

/// A PX4 SIH start.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Px4Start {
    /// Killed by the kernel when the starting thread ends (see [`FirmwareProcess`]).
    pub exit_with_parent: bool,
}

/// Where the bridge listens for PX4 instance `n`: its onboard link sends
/// to UDP 14540 + N.
pub fn px4_bridge_url(n: u32) -> String {
    format!("udpin:127.0.0.1:{}", 14540 + n)
}

fn udp_client(a: SocketAddr) -> String {
    format!("udpclient:{}:{}", a.ip(), a.port())
}

impl Autopilots {
    /// A fresh working directory `ROOT/TAG-N-PID` (kept afterwards for its logs).
    fn work_dir(root: &Path, tag: &str, instance: u32) -> Result<PathBuf, FirmwareError> {
        // Absolute: the firmware runs in it, and reads the files named here from there.
        let root = std::path::absolute(root).map_err(io(format!("the absolute path of {}", root.display())))?;
        let dir = root.join(format!("{tag}-{instance}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).map_err(io(format!("create {}", dir.display())))?;
        Ok(dir)
    }

    /// ArduCopter SITL as `spec` says, wiped parameters (`-w`), its
    /// working directory under `work_root`.
    pub fn start_arducopter(&self, work_root: &Path, tag: &str, spec: &ArduCopterStart) -> Result<FirmwareProcess, FirmwareError> {
        self.ensure(Firmware::ArduPilot)?;
        let lock = self.take_instance()?;
        let n = lock.n;
        let dir = Self::work_dir(work_root, tag, n)?;
        let mut defaults = self.copter_parm().into_os_string();
        if let Some(extra) = &spec.extra_defaults {
            defaults.push(",");
            defaults.push(extra);
        }
        if !spec.params.is_empty() {
            let file = dir.join("extra.parm");
            let text: String = spec.params.iter().map(|(k, v)| format!("{k} {v}\n")).collect();
            std::fs::write(&file, text).map_err(io(format!("write {}", file.display())))?;
            defaults.push(",");
            defaults.push(&file);
        }
        let mut cmd = Command::new(self.binary(Firmware::ArduPilot));
        cmd.args(["--model", &spec.model, "--defaults"])
            .arg(defaults)
            .args(["-w", "-I", &n.to_string()])
            .arg("--serial0")
            .arg(udp_client(spec.serial0))
            .arg("--serial1")
            .arg(spec.serial1.map_or("none".to_string(), udp_client))
            .args(["--serial2", "none"]);
        FirmwareProcess::launch(Firmware::ArduPilot, lock, dir, cmd, spec.exit_with_parent)
    }

    /// PX4 SITL with SIH (airframe 10040), its working directory under
    /// `work_root`; it sends to [`px4_bridge_url`] of its instance.
    pub fn start_px4(&self, work_root: &Path, tag: &str, spec: &Px4Start) -> Result<FirmwareProcess, FirmwareError> {
        self.ensure(Firmware::Px4)?;
        let lock = self.take_instance()?;
        let n = lock.n;
        let dir = Self::work_dir(work_root, tag, n)?;
        let mut cmd = Command::new(self.binary(Firmware::Px4));
        cmd.env("PX4_SYS_AUTOSTART", "10040")
            .env("PX4_SIMULATOR", "sihsim")
            .env("PX4_SIM_MODEL", "sihsim_quadx")
            .arg("-d")
            .arg("-i")
            .arg(n.to_string())
            .arg("-w")
            .arg(&dir)
            .arg(self.dir.join("px4/etc"));
        FirmwareProcess::launch(Firmware::Px4, lock, dir, cmd, spec.exit_with_parent)
    }

    /// `px4-<cmd> --instance N ARGS` (the PX4 shell's client for that
    /// instance's server): its exit success and its output.
    pub fn px4_shell(&self, instance: u32, cmd: &str, args: &[&str]) -> Result<(bool, String), FirmwareError> {
        let bin = self.dir.join("px4/bin").join(format!("px4-{cmd}"));
        let out = Command::new(&bin)
            .arg("--instance")
            .arg(instance.to_string())
            .args(args)
            .output()
            .map_err(io(format!("run {}", bin.display())))?;
        let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        Ok((out.status.success(), text))
    }

    /// `param set NAME VALUE` on PX4 instance `n`, checked with `param show`.
    pub fn px4_param_set(&self, instance: u32, name: &str, value: &str) -> Result<(), FirmwareError> {
        let (ok, text) = self.px4_shell(instance, "param", &["set", name, value])?;
        if !ok {
            return Err(FirmwareError::Command(format!("px4-param set {name} {value}: {}", text.trim())));
        }
        let (_, shown) = self.px4_shell(instance, "param", &["show", name])?;
        if !shown.contains(name) {
            return Err(FirmwareError::Command(format!("px4-param show {name}: {}", shown.trim())));
        }
        Ok(())
    }

    /// Wait for `px4` to boot (within `limit`), then set `params`. SIH
    /// reads its parameters again when one changes: the vehicle is the
    /// changed one from then on.
    pub fn px4_boot_with(&self, px4: &mut FirmwareProcess, params: &[(String, String)], limit: Duration) -> Result<(), FirmwareError> {
        px4.wait_console(PX4_BOOTED, limit)?;
        for (name, value) in params {
            self.px4_param_set(px4.instance, name, value)?;
        }
        Ok(())
    }
}
