//! Shared helpers of the integration tests: the binary under test, the
//! Python virtual environment with the third-party clients, free ports.
#![allow(dead_code)]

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
