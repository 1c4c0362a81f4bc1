//! Firmware campaigns without the firmware: the shipped files parse and
//! their configs and missions check; the run order, the sharding (the
//! shards' union is the whole campaign, and they are disjoint), the merge
//! of hand-written shard tables and its refusals, the row of a failed
//! flight, the markdown table; and `quadapt sweep` of a firmware campaign
//! on a machine without the firmware fails before anything flies, saying why.
use crate::common;

use quadapt::sweep::firmware::{FirmwareCampaign, FlightRow, HEADER};
use quadapt::sweep::{merge, preamble_of, AnyCampaign, Shard};
use std::path::Path;

fn shipped(name: &str) -> (String, FirmwareCampaign) {
    let path = common::root().join("examples/campaigns").join(name);
    let text = std::fs::read_to_string(&path).unwrap();
    match AnyCampaign::parse(&text, &path).unwrap() {
        AnyCampaign::Firmware(c) => (text, c),
        AnyCampaign::Offline(_) => panic!("{name} parsed as an offline campaign"),
    }
}

fn parse(text: &str) -> Result<FirmwareCampaign, String> {
    match AnyCampaign::parse(text, Path::new("c.toml")).map_err(|e| e.to_string())? {
        AnyCampaign::Firmware(c) => Ok(c),
        AnyCampaign::Offline(_) => Err("offline".into()),
    }
}

#[test]
fn the_shipped_firmware_campaigns_parse_and_their_files_check() {
    let (_, ci) = shipped("firmware-ci.toml");
    assert_eq!(ci.total_runs(), 10);
    let (_, frames) = shipped("firmware-frames.toml");
    assert_eq!(frames.total_runs(), 15 * 3);
    assert_eq!(frames.vehicles.iter().filter(|v| v.nominal).count(), 2, "one nominal per firmware");
    // From the repository root, where cargo runs the tests: every config
    // and mission is there, valid, and drives its firmware.
    assert_eq!(ci.check_files().unwrap(), vec![60.0; 5]);
    assert_eq!(frames.check_files().unwrap().len(), 15);
    // The PX4 half of the matrix, three flights per cell.
    let (_, repeats) = shipped("firmware-px4-repeats.toml");
    assert_eq!(repeats.total_runs(), 9 * 3 * 3);
    assert_eq!(repeats.vehicles.iter().filter(|v| v.nominal).count(), 1);
    assert_eq!(repeats.check_files().unwrap(), vec![60.0; 9]);
    // Where the adaptive error is left (docs/airframes.md): three vehicles, one nominal per firmware.
    let (_, residual) = shipped("firmware-residual.toml");
    assert_eq!(residual.total_runs(), 3 * 2 * 2);
    assert_eq!(residual.vehicles.iter().filter(|v| v.nominal).count(), 2);
    assert_eq!(residual.check_files().unwrap(), vec![60.0; 3]);
    // The offline campaign still parses as one.
    let mc = common::root().join("examples/campaigns/mc-1000.toml");
    assert!(matches!(
        AnyCampaign::parse(&std::fs::read_to_string(&mc).unwrap(), &mc).unwrap(),
        AnyCampaign::Offline(_)
    ));
}

#[test]
fn runs_are_ordered_repeats_innermost_and_shards_split_them_exactly() {
    let (text, _) = shipped("firmware-ci.toml");
    let c = parse(&text.replace("repeats = 1", "repeats = 3")).unwrap();
    assert_eq!(c.total_runs(), 5 * 2 * 3);
    let order: Vec<(usize, usize, u32)> = (0..c.total_runs()).map(|i| c.run_of(i)).collect();
    assert_eq!(
        &order[..7],
        &[(0, 0, 0), (0, 0, 1), (0, 0, 2), (0, 1, 0), (0, 1, 1), (0, 1, 2), (1, 0, 0)]
    );
    let mut sorted = order.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted.len(), order.len(), "every (vehicle, case, repeat) once");
    for n in 1..=7 {
        let mut all: Vec<u64> = (0..n).flat_map(|k| c.shard_runs(Shard { index: k, count: n })).collect();
        let len = all.len();
        all.sort();
        all.dedup();
        assert_eq!(all.len(), len, "shards of {n} overlap");
        assert_eq!(all, (0..c.total_runs()).collect::<Vec<_>>(), "shards of {n} miss runs");
    }
    // Two shards of the CI campaign: every adaptive run in one, every
    // feedforward run in the other, so each vehicle's pair flies at once.
    let (_, ci) = shipped("firmware-ci.toml");
    for k in 0..2 {
        let cases: Vec<usize> = ci
            .shard_runs(Shard { index: k, count: 2 })
            .iter()
            .map(|&i| ci.run_of(i).1)
            .collect();
        assert_eq!(cases, vec![k as usize; 5]);
    }
}

#[test]
fn bad_firmware_campaigns_are_refused_by_key() {
    let (text, _) = shipped("firmware-ci.toml");
    for (from, to, says) in [
        (
            "firmware = \"px4\"",
            "firmware = \"betaflight\"",
            "not a firmware: arducopter | px4",
        ),
        ("kind = \"firmware\"", "kind = \"gazebo\"", "kind"),
        ("repeats = 1", "repeats = 0", "repeats"),
        (
            "cases = [\"adaptive\", \"feedforward\"]",
            "cases = [\"magic\"]",
            "not a controller case",
        ),
        ("params = { SIH_MASS = 1.3 }", "model = \"quad\"", "PX4 SIH has no model"),
        ("SIH_KDV = 2.0", "sih_kdv = 2.0", "not a parameter name"),
        ("name = \"px4-kdv2\"", "name = \"px4-mass1.3\"", "named twice"),
        ("name = \"firmware-ci\"", "name = \"firmware ci\"", "name"),
    ] {
        assert!(text.contains(from), "{from}");
        let e = parse(&text.replacen(from, to, 1)).unwrap_err();
        assert!(e.contains(says), "{to}: {e}");
    }
    let two_nominal = text.replace(
        "mission = \"config/missions/figure8-outdoor.toml\"",
        "mission = \"config/missions/figure8-outdoor.toml\"\nnominal = true",
    );
    assert!(parse(&two_nominal).unwrap_err().contains("a second nominal px4 vehicle"));
    let missing = parse(&text.replacen("config = \"config/px4-sitl.toml\"", "config = \"config/nope.toml\"", 1)).unwrap();
    let e = missing.check_files().unwrap_err().to_string();
    assert!(
        e.contains("vehicle[2] (px4-mass1.3).config") && e.contains("config/nope.toml is not a file"),
        "{e}"
    );
    let wrong = parse(&text.replacen("config = \"config/px4-sitl.toml\"", "config = \"config/ardupilot-sitl.toml\"", 1)).unwrap();
    let e = wrong.check_files().unwrap_err().to_string();
    assert!(e.contains("does not fly PX4 SITL (SIH)"), "{e}");
}

/// A flown row of `c`'s run `i` with figure `e`.
fn row(c: &FirmwareCampaign, i: u64, e: f64) -> FlightRow {
    let plan = c.plans(&[i], &[60.0; 16]).remove(0);
    FlightRow {
        instance: Some(1 + i as u32),
        completed: true,
        e_rms: Some(e),
        e_rms_last30: Some(e * 0.9),
        e_max: Some(e * 3.0),
        yaw_rms: Some(0.02),
        truth_rms: Some(e + 0.02),
        truth_rms_last30: Some(e + 0.01),
        drift_rms_h: Some(0.03),
        drift_rms_v: Some(0.01),
        estimator_resets: Some(0),
        wall_s: 118.5,
        run_dir: format!("runs/ci/run-{i:04}"),
        ..FlightRow::failed(&plan, "")
    }
}

/// Shard `k/n`'s table as `quadapt sweep` writes it, with `rows` for its runs.
fn shard_table(text: &str, c: &FirmwareCampaign, k: u32, n: u32, rows: &dyn Fn(u64) -> FlightRow) -> String {
    let shard = Shard { index: k, count: n };
    let mut t = preamble_of(&c.name, text, c.total_runs(), shard) + HEADER + "\n";
    for i in c.shard_runs(shard) {
        t.push_str(&rows(i).line());
        t.push('\n');
    }
    t
}

#[test]
fn firmware_shards_merge_like_offline_ones_and_a_failed_flight_is_a_row() {
    let (text, c) = shipped("firmware-ci.toml");
    let failed_run = 5;
    let rows = |i: u64| {
        if i == failed_run {
            let plan = c.plans(&[i], &[60.0; 5]).remove(0);
            FlightRow::failed(&plan, "fly exited (exit status: 1): flight aborted: geofence, \"x\"\nsecond line")
        } else {
            row(&c, i, 0.05 + i as f64 / 100.0)
        }
    };
    let whole = shard_table(&text, &c, 0, 1, &rows);
    let parts: Vec<(String, String)> = (0..3).map(|k| (format!("p{k}"), shard_table(&text, &c, k, 3, &rows))).collect();
    let mut reversed = parts.clone();
    reversed.reverse();
    assert_eq!(merge(&reversed).unwrap(), whole);
    assert!(merge(&parts[..2]).unwrap_err().to_string().contains("missing"));
    let mut twice = parts.clone();
    twice.push(parts[1].clone());
    assert!(merge(&twice).unwrap_err().to_string().contains("twice"));
    let other_text = text.replace("repeats = 1", "repeats = 1 # another");
    let mut mixed = parts[1..].to_vec();
    mixed.push(("other".into(), shard_table(&other_text, &c, 0, 3, &rows)));
    assert!(merge(&mixed).unwrap_err().to_string().contains("different campaigns"));
    // An offline campaign's part beside firmware parts: refused too.
    let offline = format!(
        "{}{}\n",
        preamble_of(&c.name, &text, c.total_runs(), Shard { index: 0, count: 3 }),
        quadapt::sweep::HEADER
    );
    let mut kinds = parts[1..].to_vec();
    kinds.push(("offline".into(), offline));
    assert!(merge(&kinds).unwrap_err().to_string().contains("different campaigns"));
    // The failed flight: its row is there, says so and why, on one line.
    let back = quadapt::sweep::firmware::read_rows(&whole).unwrap();
    assert_eq!(back.len(), 10);
    let f = &back[failed_run as usize];
    assert!(!f.completed && f.e_rms.is_none() && f.instance.is_none());
    assert_eq!(f.reason, "fly exited (exit status: 1): flight aborted: geofence, \"x\" second line");
    assert_eq!(back[2], rows(2));
    // A figure that is not a number is refused by line and column.
    let bad = whole.replacen(",0.05,", ",zz,", 1);
    let e = merge(&[("bad".into(), bad)]).unwrap_err().to_string();
    assert!(e.contains("bad: line 3: column `e_rms`"), "{e}");
}

#[test]
fn the_markdown_table_takes_medians_and_ratios_per_vehicle_and_case() {
    let (text, _) = shipped("firmware-frames.toml");
    let c = parse(&text.replace("repeats = 1", "repeats = 3")).unwrap();
    // Run i of vehicle v, case k (0 adaptive, 1 feedforward, 2 autopilot),
    // repeat r: adaptive 0.05 + v/100 + r/1000, the others twice and thrice that.
    let rows: Vec<FlightRow> = (0..c.total_runs())
        .map(|i| {
            let (v, k, r) = c.run_of(i);
            let e = (0.05 + v as f64 / 100.0 + r as f64 / 1000.0) * (k + 1) as f64;
            row(&c, i, e)
        })
        .collect();
    let md = quadapt::sweep::table::markdown(&rows);
    let line = |start: &str| {
        md.lines()
            .find(|l| l.starts_with(start))
            .unwrap_or_else(|| panic!("no {start:?} in\n{md}"))
    };
    // The nominal quad: median of 0.050, 0.051, 0.052, its range; 1.00 of itself.
    assert_eq!(
        line("| arducopter-quad (nominal) | adaptive |")
            .split(" | ")
            .take(4)
            .collect::<Vec<_>>(),
        [
            "| arducopter-quad (nominal)",
            "adaptive",
            "3 / 3",
            "0.051 (0.050-0.052) / 0.046 (0.045-0.047)"
        ]
    );
    assert!(
        line("| arducopter-quad (nominal) | adaptive |").ends_with("| 0.50 | 1.00 |"),
        "{md}"
    );
    // The hexa (vehicle 1): 0.061 against the quad's 0.051.
    assert!(
        line("| arducopter-hexa | adaptive |").ends_with(&format!("| 0.50 | {:.2} |", 0.061 / 0.051)),
        "{md}"
    );
    assert!(line("| arducopter-hexa | feedforward |").ends_with("| - | - |"));
    // PX4 under its own heading, against its own nominal (vehicle 6).
    let px4 = md.find("\npx4:").unwrap();
    assert!(md.find("arducopter:").unwrap() < px4 && md.find("| px4-nominal (nominal)").unwrap() > px4);
    assert!(
        line("| px4-kdv2 | adaptive |").ends_with(&format!("| 0.50 | {:.2} |", 0.161 / 0.111)),
        "{md}"
    );
    assert_eq!(
        md.lines()
            .filter(|l| l.starts_with("| arducopter-") || l.starts_with("| px4-"))
            .count(),
        45
    );
    // A failed flight is counted, left out of the figures, and listed.
    let mut some_failed = rows.clone();
    some_failed[0] = FlightRow::failed(&c.plans(&[0], &[60.0; 15]).remove(0), "PX4 did not boot");
    let md = quadapt::sweep::table::markdown(&some_failed);
    assert!(
        md.contains("| arducopter-quad (nominal) | adaptive | 2 / 3 | 0.052 (0.051-0.052)"),
        "{md}"
    );
    assert!(md.contains("- run 0 (arducopter-quad adaptive repeat 0): PX4 did not boot"), "{md}");
}

#[test]
fn sweep_of_a_firmware_campaign_without_the_firmware_fails_before_flying() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let out = std::process::Command::new(common::quadapt_bin())
        .current_dir(common::root())
        .args(["sweep", "examples/campaigns/firmware-ci.toml", "--shard", "1/2", "--runs"])
        .arg(&runs)
        .env("QUADAPT_AUTOPILOTS", dir.path().join("autopilots"))
        .env("QUADAPT_FIRMWARE_SRC", dir.path().join("packed"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("PX4 SITL (SIH) is not unpacked in") && err.contains("the packed firmware is not there either"),
        "{err}"
    );
    assert!(!runs.exists(), "nothing flew, no run directory");
    // Each kind refuses the other's flags.
    let (code, err) = common::quadapt_stderr(&["sweep", "examples/campaigns/firmware-ci.toml", "--threads", "2"]);
    assert_ne!(code, Some(0));
    assert!(err.contains("a firmware campaign takes --parallel"), "{err}");
    let (code, err) = common::quadapt_stderr(&["sweep", "examples/campaigns/mc-1000.toml", "--parallel", "2"]);
    assert_ne!(code, Some(0));
    assert!(err.contains("--parallel and --runs are for firmware campaigns"), "{err}");
}
