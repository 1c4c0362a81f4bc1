//! Our HEARTBEAT (as an onboard controller) and, with each, a TIMESYNC
//! request that measures the link's round trip.

use super::client::send_with;
use super::shared::Shared;
use super::ClientConfig;
use crate::backend::FrameTap;
use crate::link::LinkTx;
use ::mavlink::dialects::common::*;
use std::sync::atomic::Ordering;
use std::sync::Arc;

pub(super) async fn heartbeat_loop(tx: LinkTx, shared: Arc<Shared>, cfg: ClientConfig, tap: FrameTap) {
    let msg = crate::codec::mavlink::companion_heartbeat();
    let mut tick = tokio::time::interval(cfg.heartbeat_period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        if let Err(e) = send_with(&tx, &shared, &cfg, &tap, &msg) {
            tracing::warn!(error = %e, "HEARTBEAT not sent");
        }
        // A TIMESYNC request with each HEARTBEAT: the link's round trip.
        let target = shared.target_system.load(Ordering::Acquire);
        if target != 0 {
            let ts1 = (shared.epoch.elapsed().as_nanos() as i64).max(1);
            {
                let mut out = shared.timesync_out.lock().unwrap_or_else(|p| p.into_inner());
                if out.len() == 8 {
                    out.pop_front();
                }
                out.push_back(ts1);
            }
            let req = MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1,
                target_system: target,
                target_component: cfg.component_id,
            });
            if let Err(e) = send_with(&tx, &shared, &cfg, &tap, &req) {
                tracing::debug!(error = %e, "TIMESYNC not sent");
            }
        }
    }
}
