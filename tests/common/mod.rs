//! Shared helpers of the integration tests: the binary under test, the
//! Python virtual environment with the third-party clients, free ports.
#![allow(dead_code)]

pub mod firmware;

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The `quadapt` binary built for this test run.
pub fn quadapt_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_quadapt"))
}

/// Repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A UDP port that was free a moment ago on 127.0.0.1 (the OS chose it).
pub fn free_udp_port() -> u16 {
    let s = UdpSocket::bind("127.0.0.1:0").expect("bind an ephemeral UDP port");
    s.local_addr().expect("local addr").port()
}

/// A TCP port that was free a moment ago on 127.0.0.1.
pub fn free_tcp_port() -> u16 {
    let s = std::net::TcpListener::bind("127.0.0.1:0").expect("bind an ephemeral TCP port");
    s.local_addr().expect("local addr").port()
}

/// Python interpreter of a virtual environment holding
/// `tests/python/requirements.txt`. Uses `$QUADAPT_PYTHON` when set (CI
/// prepares it); otherwise creates `target/py-venv` once, under a file lock
/// so parallel test processes do not race.
pub fn python() -> PathBuf {
    static PY: OnceLock<PathBuf> = OnceLock::new();
    PY.get_or_init(|| {
        if let Ok(p) = std::env::var("QUADAPT_PYTHON") {
            return PathBuf::from(p);
        }
        let venv = root().join("target").join("py-venv");
        std::fs::create_dir_all(root().join("target")).expect("create target/");
        let lock = std::fs::File::create(root().join("target").join("py-venv.lock")).expect("lock file");
        lock.lock().expect("lock the venv");
        let reqs = root().join("tests/python/requirements.txt");
        let wanted = std::fs::read_to_string(&reqs).expect("read requirements.txt");
        let stamp = venv.join("quadapt-requirements.txt");
        let py = venv.join("bin").join("python");
        if std::fs::read_to_string(&stamp).ok().as_deref() != Some(wanted.as_str()) {
            run(Command::new("python3").args(["-m", "venv"]).arg(&venv));
            run(Command::new(&py)
                .args(["-m", "pip", "install", "--quiet", "--disable-pip-version-check", "-r"])
                .arg(&reqs));
            std::fs::write(&stamp, &wanted).expect("write venv stamp");
        }
        py
    })
    .clone()
}

fn run(cmd: &mut Command) {
    let out = cmd.output().unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Run a script under `tests/python/` with `args`; panics with its output
/// unless it exits 0. Returns its standard output.
pub fn run_python(script: &str, args: &[&str]) -> String {
    let path: &Path = &root().join("tests/python").join(script);
    let out = Command::new(python())
        .arg(path)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {script}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{script} {args:?} failed ({}):\n--- stdout\n{stdout}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// A child process killed (and reaped) when dropped, so that a failed
/// assertion leaves nothing running.
pub struct Reaped(pub std::process::Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A started `quadapt sitl` and the first line of its stdout, which names
/// its endpoints (`sitl api=ADDR ...`, `sitl at=ADDR navdata=ADDR ...`).
pub struct SitlProcess {
    pub child: std::process::Child,
    pub first_line: String,
    /// The rest of its stdout (the `--json` counters at exit, say).
    pub stdout: std::io::BufReader<std::process::ChildStdout>,
}

impl SitlProcess {
    /// The value of `key` (`api=`, `at=`, `navdata=`) in the first line.
    pub fn field(&self, key: &str) -> &str {
        self.first_line
            .split_whitespace()
            .find_map(|w| w.strip_prefix(key))
            .unwrap_or_else(|| panic!("no {key} in {:?}", self.first_line))
    }

    pub fn addr(&self, key: &str) -> std::net::SocketAddr {
        let v = self.field(key);
        v.parse().unwrap_or_else(|e| panic!("{key}{v}: {e}"))
    }

    pub fn port(&self, key: &str) -> u16 {
        self.addr(key).port()
    }
}

/// `quadapt ARGS` (a `sitl` command) run from the repository root, its
/// stderr to `stderr`; returns once it printed its first line.
pub fn spawn_sitl<S: AsRef<std::ffi::OsStr>>(args: &[S], stderr: std::process::Stdio) -> SitlProcess {
    use std::io::BufRead;
    let mut child = Command::new(quadapt_bin())
        .args(args)
        .current_dir(root())
        .stdout(std::process::Stdio::piped())
        .stderr(stderr)
        .spawn()
        .expect("start quadapt sitl");
    let mut stdout = std::io::BufReader::new(child.stdout.take().expect("stdout"));
    let mut first_line = String::new();
    if stdout.read_line(&mut first_line).map_or(true, |n| n == 0) {
        let _ = child.kill();
        let _ = child.wait();
        panic!("quadapt sitl printed no first line");
    }
    SitlProcess { child, first_line, stdout }
}

/// `quadapt sitl --vehicle ardrone` on OS-chosen loopback ports (add
/// `--mocap`, `--duration`, ... after these).
pub const ARDRONE_EMULATOR: [&str; 7] = [
    "sitl",
    "--vehicle",
    "ardrone",
    "--at-bind",
    "127.0.0.1:0",
    "--navdata-bind",
    "127.0.0.1:0",
];

/// The edits that point `config/ardrone.toml` at an emulator on loopback
/// (AT and navdata ports) and its pose stream at `pose_port`.
pub fn ardrone_loopback_edits(at_port: u16, navdata_port: u16, pose_port: u16) -> [(&'static str, String); 2] {
    [
        (
            "url = \"ardrone:192.168.1.1\"",
            format!("url = \"ardrone:127.0.0.1?at={at_port}&navdata={navdata_port}\""),
        ),
        (
            "pose_url = \"udpin:0.0.0.0:14560\"",
            format!("pose_url = \"udpin:127.0.0.1:{pose_port}\""),
        ),
    ]
}

/// `node` and the npm package `package` in `target/js/node_modules`,
/// installed there with `npm install SPEC` on first use (under a file lock,
/// so parallel test processes do not race; `.ci/run` installs it before);
/// `None` when `node` is not on this machine (the caller says what it skips).
pub fn node_package(package: &str, spec: &str) -> Option<(PathBuf, PathBuf)> {
    let node = PathBuf::from("node");
    if !Command::new(&node).arg("--version").output().is_ok_and(|o| o.status.success()) {
        return None;
    }
    let prefix = root().join("target").join("js");
    let module = prefix.join("node_modules").join(package);
    if !module.join("package.json").exists() {
        std::fs::create_dir_all(&prefix).expect("create target/js");
        let lock = std::fs::File::create(root().join("target").join("js.lock")).expect("lock file");
        lock.lock().expect("lock target/js");
        if !module.join("package.json").exists() {
            let st = Command::new("npm")
                .args(["install", "--no-audit", "--no-fund", "--prefix"])
                .arg(&prefix)
                .arg(spec)
                .status()
                .expect("run npm (node is installed, npm must be too)");
            assert!(st.success(), "npm install {spec} failed");
        }
    }
    Some((node, module))
}
