//! [`MavClient`]: the MAVLink client, its link, its receive side and
//! sending one message.

use super::heartbeat::heartbeat_loop;
use super::receiver::Receiver;
use super::shared::{FrameObserver, Shared};
use super::status::AutopilotStatus;
use super::ClientConfig;
use crate::backend::{BackendError, FrameTap, StateHook, Telemetry};
use crate::codec::mavlink::encode;
use crate::link::{FrameHandler, Link, LinkTx, Sent};
use ::mavlink::dialects::common::*;
use ::mavlink::{MavHeader, MavlinkVersion};
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// The MAVLink side of the bridge.
pub struct MavClient {
    pub(super) link: Link,
    pub(super) tx: LinkTx,
    pub(super) cfg: ClientConfig,
    pub(super) shared: Arc<Shared>,
    pub(super) tap: FrameTap,
    pub(super) status: watch::Receiver<AutopilotStatus>,
    pub(super) telemetry: watch::Receiver<Option<Telemetry>>,
    pub(super) heartbeat: tokio::task::JoinHandle<()>,
}

impl Drop for MavClient {
    fn drop(&mut self) {
        self.heartbeat.abort();
    }
}

impl MavClient {
    /// Open the link, start receiving and sending our HEARTBEAT.
    pub async fn connect(cfg: ClientConfig, tap: FrameTap) -> Result<MavClient, BackendError> {
        let shared = Arc::new(Shared::new(cfg.system_id));
        let (status_tx, status) = watch::channel(AutopilotStatus::default());
        let (telemetry_tx, telemetry) = watch::channel(None);
        let mut rx = Receiver {
            cfg: cfg.clone(),
            shared: shared.clone(),
            tap: tap.clone(),
            status: status_tx,
            telemetry: telemetry_tx,
            attitude: None,
            health: Default::default(),
            reset_counter: None,
            truth_origin: None,
        };
        let handler: FrameHandler = Box::new(move |f, at| rx.on_frame(f, at));
        let link = Link::open(&cfg.url, handler).await?;
        let tx = link.tx();
        let heartbeat = tokio::spawn(heartbeat_loop(tx.clone(), shared.clone(), cfg.clone(), tap.clone()));
        Ok(MavClient {
            link,
            tx,
            cfg,
            shared,
            tap,
            status,
            telemetry,
            heartbeat,
        })
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.link.local_addr()
    }

    pub fn link(&self) -> &Link {
        &self.link
    }

    /// Hand each new state to `hook` in the receive path (`None` removes
    /// it; a hook running now finishes first).
    pub fn set_state_hook(&self, hook: Option<StateHook>) {
        let old = std::mem::replace(&mut *self.shared.state_hook.lock().unwrap_or_else(|p| p.into_inner()), hook);
        // Dropped outside the lock: the hook may own what the caller waits for.
        drop(old);
    }

    /// Route every frame read from the autopilot's link to `observer` too.
    pub fn set_observer(&self, observer: FrameObserver) {
        *self.shared.observer.lock().unwrap_or_else(|p| p.into_inner()) = Some(observer);
    }

    /// Stop handing frames to the observer.
    pub fn clear_observer(&self) {
        *self.shared.observer.lock().unwrap_or_else(|p| p.into_inner()) = None;
    }

    /// Write a frame as it is (a ground station's, routed) to the autopilot.
    pub fn send_raw(&self, frame: &[u8]) -> Result<Sent, crate::link::LinkError> {
        self.tx.send(frame)
    }

    pub fn status(&self) -> watch::Receiver<AutopilotStatus> {
        self.status.clone()
    }

    pub fn telemetry(&self) -> watch::Receiver<Option<Telemetry>> {
        self.telemetry.clone()
    }

    /// The simulator's ground truth (`truth.rs`); never set by a real vehicle.
    pub fn truth(&self) -> watch::Receiver<Option<crate::backend::Truth>> {
        self.shared.truth.subscribe()
    }

    pub fn states_received(&self) -> u64 {
        self.shared.states.load(Ordering::Relaxed)
    }

    pub fn non_finite_states(&self) -> u64 {
        self.shared.non_finite_states.load(Ordering::Relaxed)
    }

    /// Link round trips measured by TIMESYNC so far (ms).
    pub fn rtt_samples(&self) -> Vec<f64> {
        self.shared.rtt_ms.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Autopilot system id, 0 while unknown.
    pub fn target_system(&self) -> u8 {
        self.shared.target_system.load(Ordering::Acquire)
    }

    /// Send one message now (never waits). Returns what became of it and
    /// the instant the socket write returned.
    pub fn send(&self, msg: &MavMessage) -> Result<(Sent, Instant), BackendError> {
        send_with(&self.tx, &self.shared, &self.cfg, &self.tap, msg)
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL for message `id` at `hz`.
    pub async fn set_message_interval(&self, id: u32, hz: f64) -> Result<(), BackendError> {
        let interval_us = (1e6 / hz).round() as f32;
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await
    }

    /// Wait until the status satisfies `ok`, or `timeout` (None = forever).
    pub async fn wait_status(
        &self,
        timeout: Option<Duration>,
        what: &str,
        ok: impl FnMut(&AutopilotStatus) -> bool,
    ) -> Result<AutopilotStatus, BackendError> {
        let mut rx = self.status.clone();
        let fut = async move { rx.wait_for(ok).await.map(|s| s.clone()).map_err(|_| BackendError::Closed) };
        match timeout {
            None => fut.await,
            Some(t) => tokio::time::timeout(t, fut).await.map_err(|_| BackendError::Timeout {
                after: t,
                what: what.to_string(),
            })?,
        }
    }
}

pub(super) fn send_with(
    tx: &LinkTx,
    shared: &Shared,
    cfg: &ClientConfig,
    tap: &FrameTap,
    msg: &MavMessage,
) -> Result<(Sent, Instant), BackendError> {
    // Our frames carry the autopilot's system id (a companion is part of
    // the vehicle); 1 until it is known.
    let sys = match shared.target_system.load(Ordering::Acquire) {
        0 => cfg.system_id.unwrap_or(1),
        s => s,
    };
    let header = MavHeader {
        system_id: sys as _,
        component_id: cfg.own_component_id,
        sequence: shared.sequence.fetch_add(1, Ordering::Relaxed),
    };
    let bytes = encode(MavlinkVersion::V2, header, msg);
    let _order = shared.log_order.lock().unwrap_or_else(|p| p.into_inner());
    let sent = tx.send(&bytes)?;
    let at = crate::clock::now();
    if sent == Sent::Written {
        tap(&bytes);
    }
    Ok((sent, at))
}
