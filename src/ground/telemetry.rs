//! What the bridge sends ground stations unasked: its HEARTBEAT and, while
//! a mission flies, its tracking error and xi_hat.

use super::flight::FlightSlot;
use super::outbox::Outbox;
use crate::mission::Progress;
use ::mavlink::dialects::common::*;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;

pub(super) async fn heartbeat_loop(outbox: Arc<Outbox>, flight: Arc<FlightSlot>) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        let status = if flight.is_flying() {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        };
        outbox.emit(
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
/// minus pose, ENU metres) while a mission flies, at `hz`; times from `t0`.
pub(super) async fn telemetry_loop(
    outbox: Arc<Outbox>,
    flight: Arc<FlightSlot>,
    mut progress: watch::Receiver<Option<Progress>>,
    hz: f64,
    t0: Instant,
) {
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / hz));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last_t = f64::NAN;
    loop {
        tick.tick().await;
        let p = *progress.borrow_and_update();
        let Some(p) = p else { continue };
        if !flight.is_flying() || p.t == last_t {
            continue;
        }
        last_t = p.t;
        flight.set_last_xi(p.xi_hat);
        let time_boot_ms = crate::clock::since(t0).as_millis() as u32;
        let send = |name: &str, value: f64| {
            outbox.emit(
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
        outbox.emit(
            &MavMessage::DEBUG_VECT(DEBUG_VECT_DATA {
                time_usec: crate::clock::since(t0).as_micros() as u64,
                x: (p.reference[0] - p.pose[0]) as f32,
                y: (p.reference[1] - p.pose[1]) as f32,
                z: (p.reference[2] - p.pose[2]) as f32,
                name: "pos_err".into(),
            }),
            None,
        );
    }
}
