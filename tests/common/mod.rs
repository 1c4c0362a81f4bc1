//! Shared helpers of the integration tests: the binary under test, the
//! Python virtual environment with the third-party clients, the SITL children.
#![allow(dead_code)]

pub mod faults;
pub mod firmware;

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

/// `quadapt ARGS` run to its end from the repository root (the shipped
/// configs and profiles are found by relative path).
pub fn quadapt(args: &[&str]) -> std::process::Output {
    Command::new(quadapt_bin())
        .current_dir(root())
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run quadapt {args:?}: {e}"))
}

/// [`quadapt`]'s exit code and stderr.
pub fn quadapt_stderr(args: &[&str]) -> (Option<i32>, String) {
    let out = quadapt(args);
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

/// A pty pair in raw mode (no echo of what a peer writes back to it):
/// (master, slave (keep it open while the pty is in use), slave path).
pub fn pty() -> (std::fs::File, std::os::fd::OwnedFd, String) {
    use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
    use std::os::unix::fs::OpenOptionsExt;
    // Both ends close-on-exec from the start: the tests share one process,
    // and a child another test spawns meanwhile must not inherit them (an
    // inherited master keeps an "unplugged" device alive). openpty(3) gives
    // fds without the flag, so the pair is made by hand.
    // SAFETY: posix_openpt returns a new fd or -1; nothing else is touched.
    let master = unsafe { libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY | libc::O_CLOEXEC) };
    assert!(master >= 0, "posix_openpt: {}", std::io::Error::last_os_error());
    // SAFETY: the fd was just returned by posix_openpt and is owned here only.
    let master = unsafe { std::fs::File::from_raw_fd(master) };
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: a valid master fd; ptsname_r writes at most name.len() bytes.
    unsafe {
        assert_eq!(libc::grantpt(master.as_raw_fd()), 0, "grantpt: {}", std::io::Error::last_os_error());
        assert_eq!(
            libc::unlockpt(master.as_raw_fd()),
            0,
            "unlockpt: {}",
            std::io::Error::last_os_error()
        );
        assert_eq!(libc::ptsname_r(master.as_raw_fd(), name.as_mut_ptr(), name.len()), 0, "ptsname_r");
    }
    // SAFETY: ptsname_r wrote a NUL-terminated path into name.
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }.to_string_lossy().into_owned();
    // std opens with O_CLOEXEC; O_NOCTTY keeps it from becoming our terminal.
    let slave: OwnedFd = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(libc::O_NOCTTY)
        .open(&path)
        .unwrap_or_else(|e| panic!("open {path}: {e}"))
        .into();
    // SAFETY: termios is plain data; the fd is valid for the calls.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        assert_eq!(libc::tcgetattr(slave.as_raw_fd(), &mut t), 0);
        libc::cfmakeraw(&mut t);
        assert_eq!(libc::tcsetattr(slave.as_raw_fd(), libc::TCSANOW, &t), 0);
    }
    (master, slave, path)
}

/// Python interpreter of a virtual environment holding
/// `tests/python/requirements.txt`. Uses `$QUADAPT_PYTHON` when set (CI
/// prepares it); otherwise creates `target/py-venv` once, under a file lock
/// so parallel test processes do not race. Panics with the install command
/// when that fails; tests call [`python_ready`] first.
pub fn python() -> PathBuf {
    try_python().unwrap_or_else(|e| panic!("{e}\n{}", install_hint(PYTHON_INSTALL)))
}

/// How to give this machine the tests' Python environment.
pub const PYTHON_INSTALL: &str = "sudo apt-get install python3-venv && python3 -m venv target/py-venv && target/py-venv/bin/pip install -r tests/python/requirements.txt (then QUADAPT_PYTHON=target/py-venv/bin/python)";

fn try_python() -> Result<PathBuf, String> {
    static PY: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    PY.get_or_init(|| {
        if let Ok(p) = std::env::var("QUADAPT_PYTHON") {
            return Ok(PathBuf::from(p));
        }
        let venv = root().join("target").join("py-venv");
        std::fs::create_dir_all(root().join("target")).map_err(|e| format!("create target/: {e}"))?;
        let lock = std::fs::File::create(root().join("target").join("py-venv.lock")).map_err(|e| format!("lock file: {e}"))?;
        lock.lock().map_err(|e| format!("lock the venv: {e}"))?;
        let reqs = root().join("tests/python/requirements.txt");
        let wanted = std::fs::read_to_string(&reqs).map_err(|e| format!("read requirements.txt: {e}"))?;
        let stamp = venv.join("quadapt-requirements.txt");
        let py = venv.join("bin").join("python");
        if std::fs::read_to_string(&stamp).ok().as_deref() != Some(wanted.as_str()) {
            try_run(Command::new("python3").args(["-m", "venv"]).arg(&venv))?;
            try_run(
                Command::new(&py)
                    .args(["-m", "pip", "install", "--quiet", "--disable-pip-version-check", "-r"])
                    .arg(&reqs),
            )?;
            std::fs::write(&stamp, &wanted).map_err(|e| format!("write venv stamp: {e}"))?;
        }
        Ok(py)
    })
    .clone()
}

fn try_run(cmd: &mut Command) -> Result<(), String> {
    let out = cmd.output().map_err(|e| format!("cannot run {cmd:?}: {e}"))?;
    if out.status.success() {
        return Ok(());
    }
    Err(format!(
        "{cmd:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    ))
}

/// Whether the tests' Python environment (pymavlink, MAVSDK) is here. When
/// it is not, the test fails with the install command, or with
/// `QUADAPT_ALLOW_MISSING_DEPS=1` says SKIPPED and the caller returns.
pub fn python_ready(test: &str) -> bool {
    let checked = try_python().and_then(|py| {
        try_run(Command::new(&py).args(["-c", "import pymavlink, mavsdk"]))
            .map_err(|e| format!("{} lacks pymavlink or mavsdk: {e}", py.display()))
    });
    match checked {
        Ok(()) => true,
        Err(e) => missing_dependency(test, &format!("the Python environment ({e})"), PYTHON_INSTALL),
    }
}

/// The variable that lets a machine without a test's external dependency
/// skip that test instead of failing it (named in the README).
pub const ALLOW_MISSING_DEPS: &str = "QUADAPT_ALLOW_MISSING_DEPS";

fn install_hint(install: &str) -> String {
    format!("install with: {install}\n(or set {ALLOW_MISSING_DEPS}=1 to skip the tests that need it)")
}

/// `test` cannot run: `what` is missing. Fails the test with `install`
/// (the exact command), unless `QUADAPT_ALLOW_MISSING_DEPS=1`: then it says
/// SKIPPED where a person sees it (the terminal, past the test harness's
/// capture; stderr's file descriptor without one) and returns false, so
/// that the caller returns. A missing dependency never passes silently.
pub fn missing_dependency(test: &str, what: &str, install: &str) -> bool {
    if std::env::var(ALLOW_MISSING_DEPS).as_deref() != Ok("1") {
        panic!("{test}: {what} is missing\n{}", install_hint(install));
    }
    let line = format!("\n!!!!! SKIPPED: {test}: {what} is missing ({ALLOW_MISSING_DEPS}=1); install with: {install}\n");
    use std::io::Write;
    match std::fs::OpenOptions::new().write(true).open("/dev/tty") {
        Ok(mut tty) => {
            let _ = tty.write_all(line.as_bytes());
        }
        Err(_) => {
            // No terminal (CI logs): the harness captures eprintln!, not
            // writes to the stderr handle itself.
            let _ = std::io::stderr().write_all(line.as_bytes());
        }
    }
    false
}

/// How to give this machine node and npm (the npm packages install themselves).
pub const NODE_INSTALL: &str = "sudo apt-get install nodejs npm";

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

/// A script under `tests/python/` started with `args` that says where it
/// listens in its first stderr line (`... bound on ADDR`): start it on port
/// 0, read the port here, point the vehicle at it.
pub struct PythonListener {
    child: Reaped,
    script: String,
    pub addr: std::net::SocketAddr,
    stderr: Option<std::thread::JoinHandle<String>>,
}

impl PythonListener {
    pub fn start(script: &str, args: &[&str]) -> PythonListener {
        use std::io::BufRead;
        let mut child = Command::new(python())
            .arg(root().join("tests/python").join(script))
            .args(args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot run {script}: {e}"));
        let mut err = std::io::BufReader::new(child.stderr.take().expect("stderr"));
        let mut first = String::new();
        let _ = err.read_line(&mut first);
        let addr = first.split(" bound on ").nth(1).and_then(|a| a.trim().parse().ok());
        let rest = std::thread::spawn(move || {
            let mut rest = String::new();
            let _ = std::io::Read::read_to_string(&mut err, &mut rest);
            rest
        });
        let Some(addr) = addr else {
            let _ = child.kill();
            let rest = rest.join().unwrap_or_default();
            panic!("{script} did not say where it listens: {first:?}\n{rest}");
        };
        PythonListener {
            child: Reaped(child),
            script: script.to_string(),
            addr,
            stderr: Some(rest),
        }
    }

    /// Wait for it; panics with its output unless it exits 0. Returns its stdout.
    pub fn finish(mut self) -> String {
        let mut stdout = String::new();
        if let Some(mut out) = self.child.0.stdout.take() {
            let _ = std::io::Read::read_to_string(&mut out, &mut stdout);
        }
        let status = self.child.0.wait().expect("wait for the script");
        let stderr = self.stderr.take().and_then(|t| t.join().ok()).unwrap_or_default();
        assert!(
            status.success(),
            "{} failed ({status}):\n--- stdout\n{stdout}\n--- stderr\n{stderr}",
            self.script
        );
        stdout
    }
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
/// (AT and navdata ports) and its pose stream at `pose_url`.
pub fn ardrone_loopback_edits(at_port: u16, navdata_port: u16, pose_url: &str) -> [(&'static str, String); 2] {
    [
        (
            "url = \"ardrone:192.168.1.1\"",
            format!("url = \"ardrone:127.0.0.1?at={at_port}&navdata={navdata_port}\""),
        ),
        ("pose_url = \"udpin:0.0.0.0:14560\"", format!("pose_url = \"{pose_url}\"")),
    ]
}

/// `node` and the npm package `package` in `target/js/node_modules`,
/// installed there with `npm install SPEC` on first use (under a file lock,
/// so parallel test processes do not race; `scripts/test` installs it before);
/// `None` when `node` is not on this machine (the caller passes that to
/// [`missing_dependency`] with [`NODE_INSTALL`]).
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

/// Poll `f` every 20 ms until it holds; panics naming `what` when `limit`
/// passes first. For waiting on something to happen instead of sleeping a
/// fixed time and hoping it did.
pub fn wait_until(limit: std::time::Duration, what: &str, f: impl FnMut() -> bool) {
    assert!(try_wait_until(limit, f), "timed out after {limit:?} waiting for {what}");
}

/// [`wait_until`] that returns whether `f` held within `limit` (the caller
/// asserts on the outcome with a message of its own).
pub fn try_wait_until(limit: std::time::Duration, mut f: impl FnMut() -> bool) -> bool {
    let t0 = std::time::Instant::now();
    loop {
        if f() {
            return true;
        }
        if t0.elapsed() >= limit {
            return false;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// [`wait_until`] for async tests: polls every 20 ms without blocking the
/// runtime's worker (an in-process SITL runs on the same runtime).
pub async fn wait_until_async(limit: std::time::Duration, what: &str, mut f: impl FnMut() -> bool) {
    let t0 = std::time::Instant::now();
    while !f() {
        assert!(t0.elapsed() < limit, "timed out after {limit:?} waiting for {what}");
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}
