//! `quadapt sim` runs in memory that does not grow with its duration: rows
//! stream to log.csv and the figures' traces as they are made.
//!
//! A file of its own, with one test: a child's peak RSS (ru_maxrss) starts
//! from the high-water mark of the process that spawned it, so the test
//! process must stay small and run nothing else meanwhile.

mod common;

use std::process::Command;

/// Peak resident set (kB) of one `quadapt sim` run, from the kernel's
/// accounting of that child alone (wait4), and its output directory.
fn sim_peak_rss_kb(args: &[&str]) -> (i64, tempfile::TempDir) {
    let out = tempfile::tempdir().unwrap();
    // Reaped by wait4 below, which also reports the child's rusage.
    #[allow(clippy::zombie_processes)]
    let child = Command::new(common::quadapt_bin())
        .current_dir(common::root())
        .args(["sim", "--out"])
        .arg(out.path())
        .args(args)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: rusage is plain data; wait4 fills it for the child we started and reaps it.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let reaped = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(reaped, pid, "wait4: {}", std::io::Error::last_os_error());
    assert!(
        libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
        "sim {args:?} failed: status {status}"
    );
    // Linux reports ru_maxrss in kilobytes.
    (usage.ru_maxrss, out)
}

fn csv_rows(path: &std::path::Path) -> usize {
    use std::io::Read;
    let mut f = std::fs::File::open(path).unwrap();
    let mut buf = vec![0u8; 1 << 20];
    let mut lines = 0;
    loop {
        let n = f.read(&mut buf).unwrap();
        if n == 0 {
            return lines - 1;
        }
        lines += buf[..n].iter().filter(|&&b| b == b'\n').count();
    }
}

#[test]
fn memory_does_not_grow_with_duration() {
    // One hour and eight hours of one run, with its log and figures. Rows
    // held in memory would take 208 B each: 180 MB more for the long run.
    let (short_kb, _short) = sim_peak_rss_kb(&["--case", "adaptive", "--omega", "1", "--duration", "3600"]);
    let (long_kb, long) = sim_peak_rss_kb(&["--case", "adaptive", "--omega", "1", "--duration", "28800"]);
    eprintln!("peak RSS: 1 h {short_kb} kB, 8 h {long_kb} kB");
    assert!(long_kb < 64 * 1024, "8 h run peaked at {long_kb} kB");
    assert!(
        long_kb < short_kb + 16 * 1024,
        "peak RSS grew from {short_kb} kB (1 h) to {long_kb} kB (8 h)"
    );
    // Every row still reached the log, and the figures were drawn.
    assert_eq!(csv_rows(&long.path().join("adaptive_w1/log.csv")), 28_800 * 30);
    let svg = std::fs::read_to_string(long.path().join("fig3_error_w1.svg")).unwrap();
    assert!(svg.contains("<path"));
}
