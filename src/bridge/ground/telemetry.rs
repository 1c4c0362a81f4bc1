//! What the bridge sends ground stations unasked: its HEARTBEAT and, while
//! a mission flies, its tracking error and xi_hat.

use super::station::Inner;
use crate::bridge::Progress;
use ::mavlink::dialects::common::*;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;

pub(super) async fn heartbeat_loop(inner: Arc<Inner>) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        let status = if inner.flying() {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        };
        inner.emit(
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: status,
                mavlink_version: 3,
            }),
            None,
        );
    }
}

/// NAMED_VALUE_FLOAT `err`, `xi1`..`xi8` and DEBUG_VECT `pos_err` (reference
/// minus pose, ENU metres) while a mission flies.
pub(super) async fn telemetry_loop(inner: Arc<Inner>, mut progress: watch::Receiver<Option<Progress>>) {
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / inner.cfg.telemetry_hz));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last_t = f64::NAN;
    loop {
        tick.tick().await;
        let p = *progress.borrow_and_update();
        let Some(p) = p else { continue };
        if !inner.flying() || p.t == last_t {
            continue;
        }
        last_t = p.t;
        {
            let mut s = inner.state.lock().unwrap_or_else(|p| p.into_inner());
            s.last_xi = Some(p.xi_hat);
        }
        let time_boot_ms = crate::clock::since(inner.t0).as_millis() as u32;
        let send = |name: &str, value: f64| {
            inner.emit(
                &MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                    time_boot_ms,
                    value: if value.is_finite() { value as f32 } else { f32::NAN },
                    name: name.into(),
                }),
                None,
            );
        };
        send("err", p.e);
        for (i, x) in p.xi_hat.iter().enumerate() {
            send(&format!("xi{}", i + 1), *x);
        }
        inner.emit(
            &MavMessage::DEBUG_VECT(DEBUG_VECT_DATA {
                time_usec: crate::clock::since(inner.t0).as_micros() as u64,
                x: (p.reference[0] - p.pose[0]) as f32,
                y: (p.reference[1] - p.pose[1]) as f32,
                z: (p.reference[2] - p.pose[2]) as f32,
                name: "pos_err".into(),
            }),
            None,
        );
    }
}
