//! What the ground-station side counts: refusals per endpoint, commands
//! accepted and refused by cause.

use super::station::Inner;
use std::sync::atomic::{AtomicU64, Ordering};

/// Frames one endpoint's ground stations sent that were not routed, by cause.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct EndpointRefusals {
    pub url: String,
    pub unsigned: u64,
    pub bad_signature: u64,
    pub replayed: u64,
    /// Acting frames to the autopilot from a system id not allowed.
    pub system_id: u64,
}

/// Commands refused and accepted, by cause.
#[derive(Debug, Default)]
pub struct CommandCounters {
    pub accepted: AtomicU64,
    pub denied: AtomicU64,
    pub refused_system_id: AtomicU64,
    pub refused_unsigned: AtomicU64,
    pub refused_bad_signature: AtomicU64,
    pub refused_replay: AtomicU64,
    /// The autopilot's frames not sent to the ground stations: the fan-out
    /// queue was full.
    pub fanout_dropped: AtomicU64,
}

/// A snapshot of [`CommandCounters`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct CommandCounts {
    pub accepted: u64,
    pub denied: u64,
    pub refused_system_id: u64,
    pub refused_unsigned: u64,
    pub refused_bad_signature: u64,
    pub refused_replay: u64,
}

impl CommandCounters {
    pub fn snapshot(&self) -> CommandCounts {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        CommandCounts {
            accepted: g(&self.accepted),
            denied: g(&self.denied),
            refused_system_id: g(&self.refused_system_id),
            refused_unsigned: g(&self.refused_unsigned),
            refused_bad_signature: g(&self.refused_bad_signature),
            refused_replay: g(&self.refused_replay),
        }
    }

    pub(super) fn refused(&self) -> u64 {
        let s = self.snapshot();
        s.refused_system_id + s.refused_unsigned + s.refused_bad_signature + s.refused_replay
    }
}

impl Inner {
    pub(super) fn endpoint_refusals(&self) -> Vec<EndpointRefusals> {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        self.endpoints
            .iter()
            .map(|(e, cfg)| {
                let st = e.stats();
                EndpointRefusals {
                    url: cfg.url.to_string(),
                    unsigned: g(&st.rx_unsigned),
                    bad_signature: g(&st.rx_bad_signature),
                    replayed: g(&st.rx_replayed),
                    system_id: g(&st.rx_refused_system_id),
                }
            })
            .collect()
    }
}
