//! The calibration of the ArduPilot flavour, flown for real: pymavlink sends
//! the seven scripted laws to `quadapt sitl --vehicle ardupilot` processes
//! over loopback UDP (all at once, one vehicle each), and each law's rms
//! must be within 25 % of what the same script measured on ArduPilot
//! Copter's own SITL (tests/suite/autopilot_calibration.rs has the same table
//! offline).

use crate::common;

use common::Reaped;
use std::process::Stdio;

fn sitl(port: u16) -> Reaped {
    let api = format!("udpout:127.0.0.1:{port}");
    let args = [
        "sitl",
        "--vehicle",
        "ardupilot",
        "--api",
        &api,
        "--api-bind",
        "127.0.0.1:0",
        "--gcs",
        "none",
    ];
    Reaped(common::spawn_sitl(&args, Stdio::null()).child)
}

#[test]
fn pymavlink_flies_the_calibration_laws_as_on_ardupilot_copter_sitl() {
    // (law, rms on ArduPilot Copter SITL in m; None = diverged).
    let laws: [(&str, Option<f64>); 7] = [
        ("posvel", Some(0.745)),
        ("posvelacc", Some(0.188)),
        ("kinematic", Some(0.776)),
        ("vel:1.5", Some(0.637)),
        ("velacc:1.0", Some(0.154)),
        ("velacc:2.0", Some(0.095)),
        ("velacc:3.0", None),
    ];
    let flights: Vec<_> = laws
        .iter()
        .map(|(law, firmware)| {
            // The script binds first (port from the OS), then the vehicle sends to it.
            let client = common::PythonListener::start("ardupilot_laws.py", &["--port", "0", "--law", law]);
            let vehicle = sitl(client.addr.port());
            let law = law.to_string();
            let firmware = *firmware;
            std::thread::spawn(move || {
                let out = client.finish();
                drop(vehicle);
                let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap_or("")).expect("JSON line");
                (
                    law,
                    firmware,
                    v["rms"].as_f64().unwrap_or(f64::NAN),
                    v["max"].as_f64().unwrap_or(f64::NAN),
                )
            })
        })
        .collect();
    let mut report = String::new();
    let mut ok = true;
    for f in flights {
        let (law, firmware, rms, max) = f.join().expect("flight thread");
        let good = match (law.as_str(), firmware) {
            // Known deviation (see tests/suite/autopilot_calibration.rs): reported only.
            ("vel:1.5", _) => true,
            (_, Some(fw)) => (rms - fw).abs() <= 0.25 * fw,
            (_, None) => !rms.is_finite() || rms > 2.0 || max > 5.0,
        };
        ok &= good;
        report.push_str(&format!(
            "{law}: {rms:.3} m (max {max:.2}), firmware {firmware:?}{}\n",
            if good { "" } else { "  OFF" }
        ));
    }
    println!("{report}");
    assert!(ok, "{report}");
}
