//! `quadapt identify mission-lines`: the split of a flight's e into the
//! mission's own lines and the rest, on a synthetic `log.csv` whose parts
//! are known.
use crate::common;
use std::fmt::Write as _;
use std::process::Command;

#[test]
fn the_split_recovers_a_line_and_an_off_line_tone_and_the_truth() {
    // 60 s at 30 Hz of the figure-eight (x at omega, y at omega / 2): x
    // misses the reference by 0.1 m at omega (its line), y by 0.04 m at
    // omega / 2 (its line) and 0.05 m at 6.5 x omega / 2 (off the lines), z
    // by 0.02 m at 2 Hz; the estimate is off the truth by 0.03 m at 6.5 x
    // omega / 2 in x.
    let omega = 1.0_f64;
    let tau = std::f64::consts::TAU;
    let off_line = 3.25 * omega;
    let mut log = quadapt::log::csv_header();
    log.push('\n');
    for i in 0..1800 {
        let t = i as f64 / 30.0;
        let (ex, ey, ez) = (
            0.1 * (omega * t).sin(),
            0.04 * (0.5 * omega * t).cos() + 0.05 * (off_line * t).sin(),
            0.02 * (tau * 2.0 * t).sin(),
        );
        let n = 0.03 * (off_line * t).cos();
        let (xd, yd, zd) = (1.75 * (omega * t).sin(), 2.19 * (0.5 * omega * t).cos(), 2.5);
        let (x, y, z) = (xd + ex, yd + ey, zd + ez);
        // t, pose, reference, then body velocity, command, xi and e at zero;
        // the truth's pose and e.
        write!(log, "{t},{x},{y},{z},0,{xd},{yd},{zd},0").unwrap();
        log.push_str(&",0".repeat(4 + 4 + 8 + 1));
        writeln!(log, ",{},{y},{z},0,0", x - n).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("log.csv");
    std::fs::write(&path, log).unwrap();
    let o = Command::new(common::quadapt_bin())
        .args(["identify", "mission-lines"])
        .arg(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    let row = stdout.lines().find(|l| l.contains("log.csv")).expect("a row for the log");
    // The three figures (x + y + z) of each part: e, then the estimate's.
    let numbers: Vec<f64> = row
        .split('|')
        .skip(1)
        .flat_map(|part| part.split_whitespace().take(3).map(|v| v.parse::<f64>().unwrap()))
        .collect();
    // A sine of amplitude a has rms a / sqrt 2; the split runs over whole
    // periods of the figure-eight (4 pi / omega), so the tones leak a
    // little at its edges.
    let rms = |a: f64| a / 2f64.sqrt();
    let expected = [rms(0.1f64.hypot(0.04)), rms(0.05), rms(0.02), 0.0, rms(0.03), 0.0];
    assert_eq!(numbers.len(), expected.len(), "{row}");
    for (got, want) in numbers.iter().zip(expected) {
        assert!((got - want).abs() <= 0.004, "{row}: {got} against {want}");
    }
    // y's own line is y's: its error's lines / elsewhere, per axis.
    let y_axis = row
        .split(" y ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .expect("y's figures");
    let y: Vec<f64> = y_axis.split('/').map(|v| v.parse().unwrap()).collect();
    assert!((y[0] - rms(0.04)).abs() <= 0.004 && (y[1] - rms(0.05)).abs() <= 0.004, "{row}");
    // Bad input: a clear error, not a panic.
    let o = Command::new(common::quadapt_bin())
        .args(["identify", "mission-lines", "--omega=-1"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("omega"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
