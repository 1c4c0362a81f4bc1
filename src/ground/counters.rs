//! What the ground-station side counts: refusals per endpoint, commands
//! accepted and refused by cause.

use std::sync::atomic::{AtomicU64, Ordering};

/// Counters of one ground-station endpoint.
#[derive(Debug, Default)]
pub struct EndpointStats {
    pub rx_frames: AtomicU64,
    pub tx_frames: AtomicU64,
    pub tx_errors: AtomicU64,
    pub peers: AtomicU64,
    /// Frames dropped before routing (signing on): no signature.
    pub rx_unsigned: AtomicU64,
    /// ... a signature not made with our key (or a corrupted frame).
    pub rx_bad_signature: AtomicU64,
    /// ... a valid signature, timestamp not newer than its stream's.
    pub rx_replayed: AtomicU64,
    /// Frames to the autopilot from a system id not in
    /// `ground.allowed_system_ids` beyond what an observer may send
    /// ([`super::allowlist::observer_may_send`]), not routed to the autopilot.
    pub rx_refused_system_id: AtomicU64,
    /// Frames in the autopilot's (or the bridge's) system id from the ground.
    pub rx_spoofed: AtomicU64,
    /// Senders not served: the endpoint served its cap of peers or clients.
    pub peers_refused: AtomicU64,
}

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

    /// Commands refused, every cause.
    pub fn refused(&self) -> u64 {
        let s = self.snapshot();
        s.refused_system_id + s.refused_unsigned + s.refused_bad_signature + s.refused_replay
    }
}
