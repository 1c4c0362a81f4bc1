//! `quadapt sim` and `quadapt check-config` from the command line: the
//! paper's claims, the output contract, and refusal of bad input.

use crate::common;

use serde_json::Value;
use std::process::Command;

fn sim(args: &[&str]) -> (Value, tempfile::TempDir) {
    let out = tempfile::tempdir().unwrap();
    let o = Command::new(common::quadapt_bin())
        .current_dir(common::root())
        .args(["sim", "--out"])
        .arg(out.path())
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "sim failed: {}", String::from_utf8_lossy(&o.stderr));
    let summary: Value = serde_json::from_slice(&std::fs::read(out.path().join("summary.json")).unwrap()).unwrap();
    (summary, out)
}

fn run<'a>(s: &'a Value, name: &str) -> &'a Value {
    s["runs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["name"] == name)
        .unwrap_or_else(|| panic!("no run {name}"))
}

#[test]
fn paper_claims_hold_over_420_s() {
    let (s, dir) = sim(&["--duration", "420", "--json"]);
    let runs = s["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 16);
    for w in ["0.25", "0.5", "0.75", "1"] {
        let f = |case: &str| run(&s, &format!("{case}_w{w}"))["iae"].as_f64().unwrap();
        // Claim 1: adaptation always beats the fixed all-ones guess.
        assert!(
            f("adaptive") < f("fixed"),
            "w = {w}: adaptive {} vs fixed {}",
            f("adaptive"),
            f("fixed")
        );
    }
    // Claim 2: at w = 1 adaptation beats the (wrong) identified model too, but not at small w.
    let a1 = run(&s, "adaptive_w1");
    let i1 = run(&s, "identified_w1");
    assert!(a1["iae"].as_f64().unwrap() < i1["iae"].as_f64().unwrap());
    assert!(a1["rms_last60"].as_f64().unwrap() < 0.5 * i1["rms_last60"].as_f64().unwrap());
    assert!(run(&s, "identified_w0.25")["iae"].as_f64().unwrap() < run(&s, "adaptive_w0.25")["iae"].as_f64().unwrap());
    // Claim 3: at w = 1 the controller identifies the plant (xi1 = 1/14.72, not the guess 0.2119).
    let xi = a1["xi_final"].as_array().unwrap();
    let truth = a1["xi_true"].as_array().unwrap();
    for j in [0, 1, 2, 3, 6, 7] {
        let (a, t) = (xi[j].as_f64().unwrap(), truth[j].as_f64().unwrap());
        assert!((a - t).abs() < 0.1 * t, "xi{}: {a} vs {t}", j + 1);
    }
    // The output contract: one log.csv per run with the documented header, and figures.
    let csv = std::fs::read_to_string(dir.path().join("adaptive_w1/log.csv")).unwrap();
    assert!(csv.starts_with("t,x,y,z,psi,x_d,y_d,z_d,psi_d,vx_b,vy_b,vz_b,psidot,u1,u2,u3,u4,xi1,"));
    assert_eq!(csv.lines().count(), 1 + 420 * 30);
    for f in ["fig3_error_w1.svg", "fig4_xi_w1.svg", "fig5_xy_w1.svg"] {
        let svg = std::fs::read_to_string(dir.path().join(f)).unwrap();
        assert!(svg.contains("<path"), "{f} has no lines");
    }
}

#[test]
fn single_case_and_omega_list() {
    let (s, _dir) = sim(&["--case", "adaptive", "--omega", "0.5,1.0", "--duration", "30", "--no-plots"]);
    let runs = s["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    for r in runs {
        assert_eq!(r["case"], "adaptive");
        assert_eq!(r["duration_s"], 30.0);
        assert_eq!(r["rate_hz"], 30.0);
        for key in [
            "iae",
            "rms",
            "rms_last60",
            "max",
            "xi_final",
            "loop_latency_us",
            "setpoints_sent",
            "states_received",
            "failsafes",
        ] {
            assert!(r.get(key).is_some(), "missing {key}");
        }
    }
}

#[test]
fn plot_command_rerenders_a_run() {
    let (_s, dir) = sim(&["--case", "fixed", "--omega", "1", "--duration", "10", "--no-plots"]);
    assert!(!dir.path().join("fig3_error_w1.svg").exists());
    let o = Command::new(common::quadapt_bin()).arg("plot").arg(dir.path()).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(dir.path().join("fig3_error_w1.svg").exists());
}

#[test]
fn bad_input_is_refused_with_key_value_and_reason() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        "name = \"x\"\n[plant]\nku = [1.0, 1.0, 0.0, 1.0]\nkv = [1.0, 1.0, 1.0, 1.0]\n",
    )
    .unwrap();
    for args in [
        vec!["check-config", bad.to_str().unwrap()],
        vec!["sim", "--scenario", bad.to_str().unwrap(), "--out", dir.path().to_str().unwrap()],
    ] {
        let o = Command::new(common::quadapt_bin()).args(&args).output().unwrap();
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("plant.ku") && err.contains("0.0") && err.contains("> 0"), "{err}");
    }
    for args in [["sim", "--omega", "nan"], ["sim", "--case", "nope"], ["sim", "--duration", "-1"]] {
        let o = Command::new(common::quadapt_bin())
            .args(args)
            .arg("--out")
            .arg(dir.path())
            .output()
            .unwrap();
        assert!(!o.status.success(), "{args:?} was accepted");
        assert!(!String::from_utf8_lossy(&o.stderr).contains("panicked"));
    }
    let o = Command::new(common::quadapt_bin())
        .current_dir(common::root())
        .args(["check-config", "sitl/paper-sim.toml"])
        .output()
        .unwrap();
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("14.72"));
}

#[test]
fn check_config_reads_every_shipped_file_and_refuses_a_bad_one() {
    for f in [
        "sitl/paper-sim.toml",
        "sitl/ardrone2.toml",
        "sitl/px4-x500.toml",
        "config/px4-sitl.toml",
        "config/px4-serial.toml",
        "config/ardupilot-sitl.toml",
        "config/missions/figure8.toml",
    ] {
        let o = Command::new(common::quadapt_bin())
            .current_dir(common::root())
            .args(["check-config", f])
            .output()
            .unwrap();
        assert!(o.status.success(), "{f}: {}", String::from_utf8_lossy(&o.stderr));
    }
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("mission.toml");
    std::fs::write(&bad, "duration_s = -5.0\n[trajectory]\nkind = \"figure8\"\n").unwrap();
    let o = Command::new(common::quadapt_bin()).arg("check-config").arg(&bad).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("duration_s"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn log_every_thins_the_log_but_not_the_summary() {
    let args = ["--case", "adaptive,fixed", "--omega", "1", "--duration", "60", "--no-plots"];
    let (full, full_dir) = sim(&args);
    let (thin, thin_dir) = sim(&[&args[..], &["--log-every", "30"]].concat());
    assert_eq!(full, thin, "summary.json depends on every step, not on what is logged");
    for run in ["adaptive_w1", "fixed_w1"] {
        let full_rows = quadapt::log::read_csv(&full_dir.path().join(run).join("log.csv")).unwrap();
        let thin_rows = quadapt::log::read_csv(&thin_dir.path().join(run).join("log.csv")).unwrap();
        assert_eq!(full_rows.len(), 1800);
        assert_eq!(thin_rows.len(), 60);
        // Steps 0, 30, 60, ...: the same rows, in order.
        let every_30th: Vec<_> = full_rows.iter().step_by(30).copied().collect();
        assert_eq!(thin_rows, every_30th);
    }
    let dir = tempfile::tempdir().unwrap();
    for bad in ["0", "-1", "x"] {
        let o = Command::new(common::quadapt_bin())
            .args(["sim", "--duration", "1", &format!("--log-every={bad}"), "--out"])
            .arg(dir.path())
            .output()
            .unwrap();
        assert!(!o.status.success(), "--log-every {bad} was accepted");
        assert!(String::from_utf8_lossy(&o.stderr).contains("--log-every"));
    }
}

#[test]
fn a_log_that_cannot_be_written_is_an_error_not_a_panic() {
    let out = tempfile::tempdir().unwrap();
    // A full disk: log.csv of the run is /dev/full.
    std::fs::create_dir(out.path().join("adaptive_w1")).unwrap();
    std::os::unix::fs::symlink("/dev/full", out.path().join("adaptive_w1/log.csv")).unwrap();
    // No directory for the other run: a file stands where it would go.
    std::fs::write(out.path().join("fixed_w1"), b"").unwrap();
    let o = Command::new(common::quadapt_bin())
        .current_dir(common::root())
        .args(["sim", "--case", "adaptive,fixed", "--omega", "1", "--duration", "5", "--out"])
        .arg(out.path())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("adaptive_w1/log.csv") && err.contains("No space left on device"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        !out.path().join("summary.json").exists(),
        "no summary for runs whose logs were lost"
    );
}

#[test]
fn a_previous_run_is_kept_unless_overwrite_is_given() {
    let (_, dir) = sim(&["--case", "adaptive", "--omega", "1", "--duration", "5", "--no-plots"]);
    let summary = dir.path().join("summary.json");
    let before = std::fs::read(&summary).unwrap();
    let again = |extra: &[&str]| {
        Command::new(common::quadapt_bin())
            .current_dir(common::root())
            .args(["sim", "--case", "fixed", "--omega", "1", "--duration", "5", "--no-plots", "--out"])
            .arg(dir.path())
            .args(extra)
            .output()
            .unwrap()
    };
    let o = again(&[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("previous run") && err.contains("--overwrite"),
        "{err}"
    );
    assert_eq!(std::fs::read(&summary).unwrap(), before, "the refused run touched summary.json");
    let o = again(&["--overwrite"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_ne!(std::fs::read(&summary).unwrap(), before);
}
