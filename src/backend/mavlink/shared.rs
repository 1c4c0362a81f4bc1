//! The state the client's senders and its receive path share: the
//! autopilot's system id, ACK waiters, counters, TIMESYNC, recent texts.

use crate::backend::StateHook;
use crate::codec::mavlink::Frame;
use ::mavlink::dialects::common::*;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, AtomicU8};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tokio::sync::mpsc;
use tokio::sync::watch;

pub(super) type AckWaiters = Mutex<HashMap<u32, mpsc::UnboundedSender<COMMAND_ACK_DATA>>>;

pub(super) struct Shared {
    /// Autopilot system id; 0 until configured or discovered.
    pub(super) target_system: AtomicU8,
    pub(super) sequence: AtomicU8,
    pub(super) acks: AckWaiters,
    pub(super) states: AtomicU64,
    pub(super) non_finite_states: AtomicU64,
    /// Sees every checked frame read from the autopilot's link (the
    /// ground-station router, `ground`); set once routing starts.
    pub(super) observer: Mutex<Option<FrameObserver>>,
    /// TIMESYNC: our requests' ts1 (ns since `epoch`) and the round trips (ms).
    pub(super) epoch: Instant,
    pub(super) timesync_out: Mutex<std::collections::VecDeque<i64>>,
    pub(super) rtt_ms: Mutex<Vec<f64>>,
    /// Recent STATUSTEXTs of the autopilot, to explain a refusal.
    /// (arrival, text, whether it is a PX4 event rather than a STATUSTEXT).
    pub(super) texts: Mutex<std::collections::VecDeque<(Instant, String, bool)>>,
    /// The control loop's hot path, handed each new state where it is read.
    pub(super) state_hook: Mutex<Option<StateHook>>,
    /// Held while a frame is written and logged, and while a received one
    /// is logged: the receive thread runs beside the writers, and an
    /// autopilot's answer must not reach the `.tlog` before the frame it
    /// answers.
    pub(super) log_order: Mutex<()>,
    /// The simulator's ground truth (`truth.rs`), when it sends one.
    pub(super) truth: watch::Sender<Option<crate::backend::Truth>>,
}

impl Shared {
    /// Nothing heard yet; `system_id`: the vehicle's, when configured.
    pub(super) fn new(system_id: Option<u8>) -> Shared {
        Shared {
            target_system: AtomicU8::new(system_id.unwrap_or(0)),
            sequence: AtomicU8::new(0),
            acks: Mutex::new(HashMap::new()),
            states: AtomicU64::new(0),
            non_finite_states: AtomicU64::new(0),
            observer: Mutex::new(None),
            epoch: crate::clock::now(),
            timesync_out: Mutex::new(std::collections::VecDeque::new()),
            rtt_ms: Mutex::new(Vec::new()),
            texts: Mutex::new(std::collections::VecDeque::new()),
            state_hook: Mutex::new(None),
            log_order: Mutex::new(()),
            truth: watch::Sender::new(None),
        }
    }
}

impl Shared {
    /// Keep one of the autopilot's messages (STATUSTEXT or event) to explain a refusal.
    pub(super) fn remember_text(&self, at: Instant, text: String, event: bool) {
        let mut texts = self.texts.lock().unwrap_or_else(|p| p.into_inner());
        // PX4 repeats a failing check on every arming attempt: keep one copy, the newest.
        texts.retain(|(_, t, _)| *t != text);
        if texts.len() == RECENT_TEXTS {
            texts.pop_front();
        }
        texts.push_back((at, text, event));
    }
}

/// Called with every checked frame the autopilot's link delivers.
pub type FrameObserver = Arc<dyn Fn(&Frame) + Send + Sync>;

/// STATUSTEXTs kept to explain a refused command.
pub(super) const RECENT_TEXTS: usize = 16;
