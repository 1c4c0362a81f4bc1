//! Other airframes on the real firmware, flown through the campaign
//! machinery as a cluster would fly the whole matrix: the CI subset of
//! issue 30's matrix (`examples/campaigns/firmware-ci.toml`: ArduCopter
//! SITL's `hexa` and `y6`, PX4 SIH with 30 % more mass, twice the drag
//! and twice the roll and pitch inertia, each `adaptive` and `feedforward` with the one shipped config of its
//! firmware, not retuned) as two shards side by side, each a `quadapt
//! sweep --shard k/2 --parallel 2` process (four firmware processes at a
//! time at most), then `quadapt sweep merge` and `quadapt sweep table`.
//!
//! Run i is (vehicle, case): shard 0 flies the adaptive runs, shard 1 the
//! feedforward ones, so every vehicle's pair flies at the same time, and
//! the two ArduCopter vehicles fly before the three PX4 ones. Each figure is
//! one real-time sample on a shared machine (docs/airframes.md keeps the
//! table with the command that flew it).

mod common;

use common::firmware::{self, Firmware};
use quadapt::sweep::firmware::{read_rows, FlightRow};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn test_dir() -> PathBuf {
    let dir = firmware::autopilots_dir()
        .join("runs")
        .join(format!("frames-campaign-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("test directory");
    dir
}

/// `quadapt ARGS` from the repository root (the campaign's paths are from
/// there), pointed at the same firmware and instance locks as this test.
fn quadapt(args: &[&str]) -> Command {
    let a = firmware::autopilots();
    let mut cmd = Command::new(common::quadapt_bin());
    cmd.current_dir(common::root())
        .args(args)
        .env("QUADAPT_AUTOPILOTS", &a.dir)
        .env("QUADAPT_FIRMWARE_SRC", &a.source);
    cmd
}

fn path(p: &Path) -> &str {
    p.to_str().expect("test paths are UTF-8")
}

/// Both shards side by side; each one's stderr in `dir/shard-K.stderr`.
fn fly_shards(dir: &Path, limit: Duration) {
    let campaign = "examples/campaigns/firmware-ci.toml";
    let runs = dir.join("runs");
    let mut shards: Vec<(u32, common::Reaped)> = (0..2)
        .map(|k| {
            let err = std::fs::File::create(dir.join(format!("shard-{k}.stderr"))).expect("stderr file");
            let child = quadapt(&["sweep", campaign, "--shard", &format!("{k}/2"), "--parallel", "2"])
                .args(["--runs", path(&runs), "--out", path(&dir.join(format!("part-{k}.csv")))])
                .stdout(Stdio::null())
                .stderr(err)
                .spawn()
                .expect("start quadapt sweep");
            (k, common::Reaped(child))
        })
        .collect();
    let t0 = Instant::now();
    while !shards.is_empty() {
        let stderr = |k: u32| std::fs::read_to_string(dir.join(format!("shard-{k}.stderr"))).unwrap_or_default();
        for (k, s) in &mut shards {
            if let Ok(Some(status)) = s.0.try_wait() {
                assert!(status.success(), "shard {k}/2 exited {status}:\n{}", stderr(*k));
            }
        }
        shards.retain_mut(|(_, s)| matches!(s.0.try_wait(), Ok(None)));
        assert!(t0.elapsed() < limit, "the shards ran over {limit:?}");
        std::thread::sleep(Duration::from_millis(500));
    }
}

/// When a run's flight began and ended (Unix ms of its first and last
/// timeline events): runs whose windows overlap flew at the same time.
fn flight_window(r: &FlightRow) -> (u64, u64) {
    let text = std::fs::read_to_string(Path::new(&r.run_dir).join("fly/events.jsonl")).unwrap_or_default();
    let ms: Vec<u64> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|e| e["unix_ms"].as_u64())
        .collect();
    (ms.first().copied().unwrap_or(0), ms.last().copied().unwrap_or(0))
}

/// Every run once, completed, with an instance number of its own among
/// the runs flying beside it and its firmware's directory named by it.
fn assert_every_run_once_on_its_own_instance(rows: &[FlightRow], table: &str) {
    let runs: Vec<u64> = rows.iter().map(|r| r.run).collect();
    assert_eq!(runs, (0..10).collect::<Vec<u64>>(), "the merge holds every run once\n{table}");
    for r in rows {
        assert!(
            r.completed,
            "run {} ({} {}) did not complete: {}\n{table}",
            r.run, r.vehicle, r.case, r.reason
        );
        let n = r.instance.unwrap_or_else(|| panic!("run {}: no instance\n{table}", r.run));
        let prefix = format!("{}-{n}-", if r.firmware == "px4" { "px4" } else { "arducopter" });
        let named = std::fs::read_dir(&r.run_dir)
            .expect("run directory")
            .filter_map(Result::ok)
            .any(|e| e.file_name().to_string_lossy().starts_with(&prefix));
        assert!(named, "run {}: no {prefix}* firmware directory in {}", r.run, r.run_dir);
    }
    for (k, a) in rows.iter().enumerate() {
        for b in &rows[k + 1..] {
            let (wa, wb) = (flight_window(a), flight_window(b));
            if wa.0 < wb.1 && wb.0 < wa.1 {
                assert_ne!(
                    a.instance, b.instance,
                    "runs {} and {} flew at once on one instance\n{table}",
                    a.run, b.run
                );
            }
        }
    }
}

/// Every flight flew its mission, on the truth as well as the estimate,
/// without touching the ground or taking an estimator reset (no fault is
/// injected: a reset here is a motion the vehicle flew, which the jump
/// gate would shift out of the reference), and on every vehicle the
/// adaptive law's error is at most 0.7 x the feed-forward baseline's
/// flown beside it (one sample per vehicle; measured in the repeats and
/// frames runs: ArduCopter `hexa` and `y6` 0.56-0.57 x, PX4 `SIH_MASS` 1.3
/// 0.45-0.53 x, `SIH_KDV` 2 0.20-0.21 x, inertia 2 x 0.34-0.38 x;
/// docs/airframes.md). Issue 30's 0.6 x is a target for the medians of
/// the full matrix, which docs/airframes.md reports.
fn assert_flown(rows: &[FlightRow], table: &str) {
    for pair in rows.chunks(2) {
        let [a, f] = pair else { panic!("an odd row count\n{table}") };
        assert!(
            a.case == "adaptive" && f.case == "feedforward" && a.vehicle == f.vehicle,
            "rows out of order\n{table}"
        );
        let (ea, ef) = (a.e_rms.unwrap_or(f64::NAN), f.e_rms.unwrap_or(f64::NAN));
        assert!(
            ea <= 0.7 * ef,
            "{}: adaptive {ea:.3} m against feedforward {ef:.3} m\n{table}",
            a.vehicle
        );
    }
    for r in rows {
        let log = std::fs::read_to_string(Path::new(&r.run_dir).join("fly/log.csv")).unwrap_or_default();
        assert!(
            log.lines().count() > 1000,
            "{} {}: {} log rows\n{table}",
            r.vehicle,
            r.case,
            log.lines().count()
        );
        assert!(
            r.truth_rms.is_some_and(f64::is_finite),
            "{} {}: no truth\n{table}",
            r.vehicle,
            r.case
        );
        assert!(
            !r.failsafes.contains("ground_contact"),
            "{} {} touched the ground\n{table}",
            r.vehicle,
            r.case
        );
        assert_eq!(
            r.estimator_resets,
            Some(0),
            "{} {}: estimator resets taken without a fault\n{table}",
            r.vehicle,
            r.case
        );
    }
}

#[test]
fn the_ci_matrix_flies_as_two_shards_side_by_side_and_merges() {
    if !firmware::available(Firmware::ArduPilot, "real_firmware_frames") || !firmware::available(Firmware::Px4, "real_firmware_frames") {
        return;
    }
    let dir = test_dir();
    fly_shards(&dir, Duration::from_secs(900));
    let merged = dir.join("merged.csv");
    let out = quadapt(&[
        "sweep",
        "merge",
        path(&dir.join("part-0.csv")),
        path(&dir.join("part-1.csv")),
        "--out",
        path(&merged),
    ])
    .output()
    .expect("run quadapt sweep merge");
    assert!(out.status.success(), "merge: {}", String::from_utf8_lossy(&out.stderr));
    let out = quadapt(&["sweep", "table", path(&merged)])
        .output()
        .expect("run quadapt sweep table");
    assert!(out.status.success(), "table: {}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8_lossy(&out.stdout).into_owned();
    println!("firmware-ci, shipped configs, one real-time flight each:\n\n{table}");
    let rows = read_rows(&std::fs::read_to_string(&merged).expect("merged table")).expect("merged rows");
    assert_every_run_once_on_its_own_instance(&rows, &table);
    assert_flown(&rows, &table);
}
