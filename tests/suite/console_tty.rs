//! The console on a terminal: `quadapt demo` and `quadapt sim` under a
//! pseudo-terminal redraw their progress line in place (carriage return,
//! clear line), print the flight's phases and the summary, and no timing
//! lines; every status line clears the live line first, so a terminal shows
//! no half-overwritten line. (The same commands without a terminal are in
//! demo_cli.rs and cli_sim.rs.)
use crate::common;

use std::io::Read;
use std::process::{Command, Stdio};

const CLEAR_LINE: &str = "\r\x1b[2K";

/// Run quadapt with stdout and stderr on one terminal; (success, what the
/// terminal received).
fn on_terminal(args: &[&str]) -> (bool, String) {
    // Raw mode: no "\n" -> "\r\n" translation, so every carriage return
    // read is one the program wrote.
    let (mut master, slave, _) = common::pty();
    let mut cmd = Command::new(common::quadapt_bin());
    cmd.args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::from(slave.try_clone().expect("dup the pty slave")))
        .stderr(Stdio::from(slave));
    let mut child = cmd.spawn().expect("run quadapt");
    // Our copies of the slave closed: the master reads EOF (EIO) when the
    // child exits.
    drop(cmd);
    // Read while it runs: a full pty buffer would block the child.
    let reader = std::thread::spawn(move || {
        let mut out = Vec::new();
        let mut buf = [0u8; 4096];
        loop {
            match master.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => out.extend_from_slice(&buf[..n]),
            }
        }
        out
    });
    let status = child.wait().expect("wait for quadapt");
    let out = reader.join().expect("pty reader");
    (status.success(), String::from_utf8_lossy(&out).into_owned())
}

/// What a terminal shows after `text`: "\r" back to the line's start,
/// ESC[2K erases the line, other characters overwrite at the cursor.
fn screen(text: &str) -> Vec<String> {
    let mut lines = vec![Vec::<char>::new()];
    let mut col = 0;
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        let line = lines.last_mut().unwrap();
        match c {
            '\r' => col = 0,
            '\n' => {
                lines.push(Vec::new());
                col = 0;
            }
            '\x1b' => {
                // CSI: ESC [ params final-byte; only EL2 (erase line) is expected.
                let mut seq = String::new();
                for d in chars.by_ref() {
                    seq.push(d);
                    if d.is_ascii_alphabetic() {
                        break;
                    }
                }
                assert_eq!(seq, "[2K", "an escape other than erase-line: {seq:?}");
                line.clear();
            }
            c => {
                if col < line.len() {
                    line[col] = c;
                } else {
                    line.push(c);
                }
                col += 1;
            }
        }
    }
    lines.into_iter().map(|l| l.into_iter().collect()).collect()
}

#[test]
fn demo_on_a_terminal_redraws_its_progress_in_place_and_shows_no_timing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let (ok, text) = on_terminal(&[
        "demo",
        "--duration",
        "12",
        "--no-baselines",
        "--no-plots",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "demo failed:\n{text}");
    // The live line, redrawn in place many times (10 Hz over a 12 s mission).
    let redraws = text.matches(&format!("{CLEAR_LINE}t = ")).count();
    assert!(redraws >= 20, "{redraws} in-place redraws of the progress line:\n{text:?}");
    // The flight's phases and the summary.
    for needle in [
        "mode OFFBOARD",
        "armed",
        "mission complete",
        "IAE",
        "rms |e|",
        "failsafes: none",
        "logs in",
    ] {
        assert!(text.contains(needle), "no {needle:?}:\n{text}");
    }
    // The 5 s timing is for events.jsonl and the web view only.
    assert!(!text.contains("timing:"), "a timing line on the console:\n{text}");
    let events = std::fs::read_to_string(out.join("events.jsonl")).unwrap();
    assert!(events.contains("\"event\":\"timing\""), "events.jsonl lacks the timing:\n{events}");
    // What the terminal shows: each line is one thing, never a status line
    // written over a half-erased progress line.
    let shown = screen(&text);
    for l in &shown {
        let progress = l.contains("|e| =");
        let status = l.starts_with('[');
        assert!(!(progress && status), "a mixed line on screen: {l:?}\n{shown:#?}");
        if progress {
            assert!(
                l.starts_with("t = ") || l.starts_with("climbing"),
                "a progress line with something before it: {l:?}"
            );
        }
    }
    // The live line is erased when the flight ends: no progress line stays
    // on screen above the summary.
    assert!(
        !shown.iter().any(|l| l.contains("|e| =")),
        "a progress line left on screen:\n{shown:#?}"
    );
    assert!(
        shown.iter().any(|l| l.starts_with("[") && l.contains("mission complete")),
        "{shown:#?}"
    );
}

#[test]
fn sim_on_a_terminal_counts_its_runs_in_place_with_the_time_left() {
    let dir = tempfile::tempdir().unwrap();
    let (ok, text) = on_terminal(&[
        "sim",
        "--case",
        "adaptive,fixed",
        "--omega",
        "0.25,0.5,0.75,1",
        "--duration",
        "60",
        "--threads",
        "1",
        "--no-plots",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(ok, "sim failed:\n{text}");
    // Drawn in place from the first finished run on.
    assert!(text.contains(&format!("{CLEAR_LINE}  1/8 runs (12 %)")), "{text:?}");
    assert!(text.contains("left"), "no time left shown:\n{text:?}");
    let shown = screen(&text);
    assert!(shown.iter().any(|l| l.starts_with("  8 runs in ")), "{shown:#?}");
    assert!(
        !shown.iter().any(|l| l.contains("/8 runs (")),
        "the live line stayed on screen:\n{shown:#?}"
    );
    assert!(shown.iter().any(|l| l.starts_with("adaptive_w0.25")), "no table:\n{shown:#?}");
}
