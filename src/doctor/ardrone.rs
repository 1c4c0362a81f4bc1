//! The doctor for a Parrot AR.Drone 2.0: navdata heard and at what rate,
//! the configuration acknowledged (the navdata bootstrap), the battery, the
//! emergency flag, and the motion-capture pose stream. Sends only what the
//! bridge sends before take-off (the AT stream landed and hovering, the
//! bootstrap's AT*CONFIG); never takes off.

use super::{Check, Report};
use crate::backend::ardrone::ArDroneVehicle;
use crate::backend::BackendError;
use crate::codec::ardrone::navdata::state_bits;
use crate::config::companion::{ArDroneConnection, CompanionConfig};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// What the AR.Drone probe saw.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ArObservation {
    pub navdata_heard: bool,
    /// `None`: acknowledged; else why the bootstrap failed.
    pub bootstrap_error: Option<String>,
    pub navdata_hz: f64,
    pub navdata_errors: u64,
    pub battery_percent: Option<u32>,
    pub emergency: bool,
    pub low_battery_flag: bool,
    pub poses_hz: f64,
    pub window_s: f64,
}

/// Connect as the bridge would and measure for `window`.
pub async fn probe(cfg: &CompanionConfig, conn: &ArDroneConnection, window: Duration) -> Result<ArObservation, BackendError> {
    let tap: crate::backend::FrameTap = std::sync::Arc::new(|_: &[u8]| {});
    let v = ArDroneVehicle::connect(conn, (!conn.dead_reckoning).then_some(&cfg.client.url), cfg.scale, tap).await?;
    let mut obs = ArObservation {
        window_s: window.as_secs_f64(),
        ..Default::default()
    };
    let client = v.client();
    obs.navdata_heard = client.wait_for("navdata", |_| true).await.is_ok();
    if obs.navdata_heard {
        if let Err(e) = client.bootstrap().await {
            obs.bootstrap_error = Some(e.to_string());
        }
    }
    let nav0 = client.stats().navdata.load(Ordering::Relaxed);
    let poses0 = v.states_received();
    let t0 = Instant::now();
    tokio::time::sleep(window).await;
    let secs = t0.elapsed().as_secs_f64();
    obs.navdata_hz = (client.stats().navdata.load(Ordering::Relaxed) - nav0) as f64 / secs;
    obs.navdata_errors = client.stats().navdata_errors.load(Ordering::Relaxed);
    obs.poses_hz = (v.states_received() - poses0) as f64 / secs;
    if let Some(s) = client.navdata().borrow().as_ref() {
        obs.battery_percent = s.navdata.demo.as_ref().map(|d| d.battery_percent);
        obs.emergency = s.navdata.has(state_bits::EMERGENCY);
        obs.low_battery_flag = s.navdata.has(state_bits::LOW_BATTERY);
    }
    client.hover();
    Ok(obs)
}

/// Battery below this refuses a flight (%); below `BATTERY_WARN` warns.
pub const BATTERY_FAIL: u32 = 20;
pub const BATTERY_WARN: u32 = 40;

/// The AR.Drone checks. Pure.
pub fn evaluate(obs: &ArObservation, cfg: &CompanionConfig, conn: &ArDroneConnection) -> Report {
    let mut checks = Vec::new();
    if !obs.navdata_heard {
        checks.push(Check::fail(
            "ardrone.navdata",
            format!("no navdata from {}:{}", conn.host, conn.navdata_port),
            "join the drone's Wi-Fi (ardrone2_XXXXXX; the drone is 192.168.1.1) and check nothing else holds UDP 5554/5556 (another client, the FreeFlight app)",
        ));
        return Report { checks };
    }
    match &obs.bootstrap_error {
        None => checks.push(Check::pass(
            "ardrone.config",
            "configuration acknowledged (navdata bootstrap done, general:navdata_demo set)",
        )),
        Some(e) => checks.push(Check::fail(
            "ardrone.config",
            format!("the configuration was not acknowledged: {e}"),
            "the firmware ignores AT*CONFIG without the multiconfig ids once a session is set: send AT*CONFIG_IDS (session, profile, application) before each AT*CONFIG, or reboot the drone to clear the session",
        )),
    }
    let demo_hz = if conn.navdata_demo { 15.0 } else { 200.0 };
    let detail = format!(
        "{:.1} Hz navdata ({} undecodable datagrams; {} mode sends about {demo_hz:.0} Hz)",
        obs.navdata_hz,
        obs.navdata_errors,
        if conn.navdata_demo { "demo" } else { "full" }
    );
    if obs.navdata_hz < 0.5 * demo_hz {
        checks.push(Check::fail(
            "ardrone.navdata",
            detail,
            "the Wi-Fi drops most navdata: move closer, change the Wi-Fi channel, or stop other traffic on it",
        ));
    } else {
        checks.push(Check::pass("ardrone.navdata", detail));
    }
    match obs.battery_percent {
        Some(b) if b < BATTERY_FAIL || obs.low_battery_flag => checks.push(Check::fail(
            "ardrone.battery",
            format!("battery {b} %{}", if obs.low_battery_flag { " (low-battery flag set)" } else { "" }),
            "charge or swap the battery: the firmware refuses to take off below about 20 %",
        )),
        Some(b) if b < BATTERY_WARN => checks.push(Check::warn(
            "ardrone.battery",
            format!("battery {b} %"),
            "a mission of a few minutes may end early: charge the battery",
        )),
        Some(b) => checks.push(Check::pass("ardrone.battery", format!("battery {b} %"))),
        None => checks.push(Check::warn(
            "ardrone.battery",
            "no demo option in the navdata: battery unknown",
            "set navdata_demo = true in [connection]",
        )),
    }
    if obs.emergency {
        checks.push(Check::fail(
            "ardrone.emergency",
            "the emergency flag is set: the drone refuses to take off",
            "clear it with the emergency toggle (AT*REF bit 8) once the cause (a crash, a motor) is dealt with, or power-cycle the drone",
        ));
    } else {
        checks.push(Check::pass("ardrone.emergency", "no emergency"));
    }
    let rate = cfg.rate_hz;
    let detail = format!("{:.1} Hz motion-capture poses on {}", obs.poses_hz, cfg.client.url);
    if conn.dead_reckoning {
        checks.push(Check::warn(
            "ardrone.pose",
            format!(
                "no pose stream: the pose is dead-reckoned from navdata ({:.1} Hz states), and its horizontal position drifts without bound",
                obs.poses_hz
            ),
            "for tracking figures, forward motion capture as ATT_POS_MOCAP, VISION_POSITION_ESTIMATE or ODOMETRY and set connection.pose_url = \"udpin:HOST:PORT\"",
        ));
    } else if obs.poses_hz < 0.5 * rate {
        checks.push(Check::fail(
            "ardrone.pose",
            format!("{detail}: below half the control rate {rate:.0} Hz"),
            format!(
                "start the motion-capture bridge sending ATT_POS_MOCAP to {} (the emulator: quadapt sitl --vehicle ardrone --mocap udpout:HOST:PORT)",
                cfg.client.url
            ),
        ));
    } else {
        checks.push(Check::pass("ardrone.pose", detail));
    }
    Report { checks }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_ardrone_fault_fails_its_check() {
        let cfg = crate::config::companion::CompanionConfig::parse(
            crate::config::companion::embedded::ARDRONE,
            std::path::Path::new("ardrone.toml"),
        )
        .unwrap();
        let conn = cfg.ardrone.clone().unwrap();
        let good = ArObservation {
            navdata_heard: true,
            navdata_hz: 15.0,
            battery_percent: Some(80),
            poses_hz: 30.0,
            window_s: 2.0,
            ..Default::default()
        };
        let r = evaluate(&good, &cfg, &conn);
        assert_eq!(r.failed() + r.warned(), 0, "{}", r.to_text());
        let silent = ArObservation::default();
        assert_eq!(
            evaluate(&silent, &cfg, &conn).get("ardrone.navdata").unwrap().verdict,
            super::super::Verdict::Fail
        );
        for (bad, id) in [
            (
                ArObservation {
                    bootstrap_error: Some("timed out".into()),
                    ..good.clone()
                },
                "ardrone.config",
            ),
            (
                ArObservation {
                    battery_percent: Some(10),
                    ..good.clone()
                },
                "ardrone.battery",
            ),
            (
                ArObservation {
                    emergency: true,
                    ..good.clone()
                },
                "ardrone.emergency",
            ),
            (
                ArObservation {
                    poses_hz: 0.0,
                    ..good.clone()
                },
                "ardrone.pose",
            ),
            (
                ArObservation {
                    navdata_hz: 2.0,
                    ..good.clone()
                },
                "ardrone.navdata",
            ),
        ] {
            let r = evaluate(&bad, &cfg, &conn);
            assert_eq!(r.get(id).unwrap().verdict, super::super::Verdict::Fail, "{id}: {}", r.to_text());
            assert_eq!(r.failed(), 1, "{id}: {}", r.to_text());
        }
        // Dead reckoning (no pose_url) flies, with a warning that names the fix.
        let dr = ArDroneConnection {
            dead_reckoning: true,
            ..conn.clone()
        };
        let r = evaluate(&good, &cfg, &dr);
        let pose = r.get("ardrone.pose").unwrap();
        assert_eq!(pose.verdict, super::super::Verdict::Warn, "{}", r.to_text());
        assert_eq!(r.failed(), 0, "{}", r.to_text());
    }
}
