//! `quadapt demo`: the embedded SITL and the bridge over loopback UDP, from
//! the command line as a user runs it; and `--xi-init` carrying xi_hat from
//! one flight to the next.
use crate::common;

use std::path::Path;
use std::process::Command;

fn demo(args: &[&str]) -> (String, String) {
    let out = Command::new(common::quadapt_bin())
        .arg("demo")
        .args(args)
        .output()
        .expect("run quadapt demo");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "quadapt demo {args:?} failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    (stdout, stderr)
}

fn second_half_rms(log: &Path, from: f64) -> f64 {
    let rows = quadapt::log::read_csv(log).unwrap_or_else(|e| panic!("{}: {e}", log.display()));
    let e: Vec<f64> = rows.iter().filter(|r| r.t >= from).map(|r| r.e).collect();
    assert!(!e.is_empty(), "{}: no rows after {from} s", log.display());
    (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
}

fn xi_of(path: &Path) -> Vec<f64> {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    v["xi"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

#[test]
fn demo_flies_the_figure_eight_then_xi_init_starts_the_next_flight_from_its_xi() {
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("first");
    let (stdout, stderr) = demo(&["--duration", "14", "--out", first.to_str().unwrap()]);
    // The summary table: flight vs offline sim, xi_hat vs the plant's true xi.
    for needle in ["IAE", "rms |e|", "offline sim", "loop latency", "xi_true", "xi8", "failsafes: none"] {
        assert!(stdout.contains(needle), "no {needle:?} in the table:\n{stdout}");
    }
    // Not a terminal: sparse progress lines on stderr beside the status
    // lines, no carriage-return display; stdout holds only the table.
    assert!(!stdout.contains('\r') && !stderr.contains('\r'), "{stdout}\n{stderr}");
    assert!(stderr.contains("t = "), "no progress line:\n{stderr}");
    assert!(!stdout.contains("t = "), "a progress line among the table:\n{stdout}");
    // The phases, not the 5 s timing (events.jsonl has it).
    assert!(stderr.contains("mission complete"), "{stderr}");
    assert!(!stderr.contains("timing:"), "a timing line on the console:\n{stderr}");
    assert!(std::fs::read_to_string(first.join("events.jsonl"))
        .unwrap()
        .contains("\"event\":\"timing\""));
    for f in [
        "log.csv",
        "summary.json",
        "flight.tlog",
        "xi.json",
        "fig3_error_w1.svg",
        "fig4_xi_w1.svg",
        "fig5_xy_w1.svg",
    ] {
        assert!(first.join(f).is_file(), "{f} missing; stderr:\n{stderr}");
    }
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(first.join("summary.json")).unwrap()).unwrap();
    let runs = summary["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 4, "the flight, its offline twin and the two baselines");
    assert_eq!(runs[2]["case"], "feedforward");
    assert_eq!(runs[3]["case"], "autopilot");
    for needle in ["flown at the same time", "feedforward", "autopilot"] {
        assert!(stdout.contains(needle), "no {needle:?} in the table:\n{stdout}");
    }
    // The same ordering as offline: adaptation beats the autopilot's own
    // position controller over the second half (offline 0.03 against 0.18 m).
    let half = |dir: &Path| second_half_rms(&dir.join("log.csv"), 7.0);
    let (a, q) = (half(&first), half(&first.join("autopilot")));
    assert!(a < q, "adaptive {a} m, autopilot {q} m over the second half");
    let flight = &runs[0];
    assert_eq!(flight["case"], "adaptive");
    assert_eq!(flight["omega"], 1.0);
    let xi_true = flight["xi_true"].as_array().expect("xi_true from the SITL's plant");
    assert_eq!(xi_true.len(), 8);
    let rms = flight["rms"].as_f64().unwrap();
    assert!(rms > 0.01 && rms < 1.0, "rms {rms}");
    let xi1 = xi_of(&first.join("xi.json"));
    assert_eq!(
        xi1,
        flight["xi_final"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect::<Vec<_>>()
    );
    assert!(xi1.iter().any(|x| (x - 1.0).abs() > 0.2), "adaptation did not move xi: {xi1:?}");

    // The paper's "initial guess for other experiments".
    let second = dir.path().join("second");
    let xi_file = first.join("xi.json");
    // On the simulated clock: what is checked is the start from xi_init.
    demo(&[
        "--clock",
        "simulated",
        "--duration",
        "5",
        "--no-plots",
        "--no-baselines",
        "--xi-init",
        xi_file.to_str().unwrap(),
        "--out",
        second.to_str().unwrap(),
    ]);
    let rows = quadapt::log::read_csv(&second.join("log.csv")).unwrap();
    let start = rows.first().expect("rows").xi;
    for j in 0..8 {
        // One adaptation step separates the first row from xi_init.
        let tol = 0.05 * xi1[j].abs().max(1.0);
        assert!(
            (start[j] - xi1[j]).abs() < tol,
            "xi{} starts at {} instead of {}",
            j + 1,
            start[j],
            xi1[j]
        );
    }
}

#[test]
fn on_the_ardupilot_vehicle_the_demo_ranks_the_cases_as_the_offline_sim_does() {
    // Offline (sitl/ardupilot-copter.toml, 60 s): adaptive 0.05 m over the
    // second half, feedforward 0.09, autopilot 0.15. From all ones the
    // estimates need about 30 s to settle on this vehicle (the compensator
    // with xi = 1 is unstable under ArduPilot's shaping): compare after that.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ap");
    // The ranking, not real-time behaviour, is under test: the simulated
    // clock flies the three 45 s flights in about a second.
    let (stdout, _) = demo(&[
        "--clock",
        "simulated",
        "--vehicle",
        "ardupilot",
        "--duration",
        "45",
        "--no-plots",
        "--out",
        out.to_str().unwrap(),
    ]);
    let a = second_half_rms(&out.join("log.csv"), 32.0);
    let f = second_half_rms(&out.join("feedforward").join("log.csv"), 32.0);
    let q = second_half_rms(&out.join("autopilot").join("log.csv"), 32.0);
    assert!(a < f && a < q, "adaptive {a}, feedforward {f}, autopilot {q}:\n{stdout}");
}

#[test]
fn on_the_simulated_clock_the_demo_repeats_exactly_and_refuses_the_web_view() {
    let dir = tempfile::tempdir().unwrap();
    // The PX4 SITL and the AR.Drone emulator (AT/navdata, and the
    // pose stream it serves to the bridge).
    for vehicle in ["px4", "ardrone"] {
        let logs: Vec<Vec<u8>> = ["a", "b"]
            .iter()
            .map(|name| {
                let out = dir.path().join(format!("{vehicle}-{name}"));
                let args = [
                    "--vehicle",
                    vehicle,
                    "--clock",
                    "simulated",
                    "--duration",
                    "8",
                    "--no-plots",
                    "--no-baselines",
                    "--out",
                ];
                let (stdout, _) = demo(&[&args[..], &[out.to_str().unwrap()]].concat());
                assert!(stdout.contains("simulated clock") && stdout.contains("n/a (simulated)"), "{stdout}");
                std::fs::read(out.join("log.csv")).expect("log.csv")
            })
            .collect();
        // 8 s at 30 Hz (AR.Drone) or 50 Hz: rows of about 200 bytes.
        assert!(logs[0].len() > 8 * 30 * 150, "{vehicle}: {} bytes of log", logs[0].len());
        assert!(logs[0] == logs[1], "{vehicle}: two flights on the simulated clock differ");
    }
    // The web view follows the wall clock: refused with the reason.
    let out = Command::new(common::quadapt_bin())
        .args(["demo", "--clock", "simulated", "--duration", "5", "--web", "127.0.0.1:0"])
        .output()
        .expect("run quadapt demo");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("no web view"), "{stderr}");
}
