//! Acting on the routing decision ([`super::router::GcsRouter`]): frames
//! from the ground-station endpoints to the autopilot, the other ground
//! stations or the bridge's commands, and the autopilot's frames out to
//! the ground stations from a task of their own.

use super::commands::Commands;
use super::counters::CommandCounters;
use super::endpoints::{Endpoints, TcpFrames};
use super::frame::AnyFrame;
use super::outbox::Outbox;
use super::refusals::Refusals;
use super::router::{GcsDecision, GcsRouter, AUTOPILOT};
use super::tcp::TcpFrame;
use super::udp::UdpEndpoint;
use crate::backend::{RawFrameIn, RawFramePort};
use crate::codec::mavlink::{decode_datagram, FrameDecoder};
use crate::log::tlog::unix_micros_now;
use ::mavlink::dialects::common::*;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, Weak};
use std::time::Duration;
use tokio::sync::mpsc;

/// Routes frames both ways.
pub(super) struct Forwarder {
    pub(super) router: Arc<Mutex<GcsRouter>>,
    pub(super) port: Arc<dyn RawFramePort>,
    pub(super) endpoints: Arc<Endpoints>,
    pub(super) outbox: Arc<Outbox>,
    pub(super) refusals: Arc<Refusals>,
    pub(super) commands: Arc<Commands>,
    pub(super) counters: Arc<CommandCounters>,
}

/// A frame read on the autopilot's link, for the ground stations.
pub(super) struct FromAutopilot {
    raw: Vec<u8>,
    source: (u8, u8),
    msg_id: u32,
    target: Option<(u8, u8)>,
}

impl Forwarder {
    fn router(&self) -> std::sync::MutexGuard<'_, GcsRouter> {
        self.router.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A frame read from the autopilot's link: to the ground stations it is
    /// for, signed by us when signing is on (as our own frames are), so that
    /// a ground station that requires signatures takes it.
    fn route_from_autopilot(&self, f: FromAutopilot) {
        let FromAutopilot {
            mut raw,
            source,
            msg_id,
            target,
        } = f;
        let dests = self.router().from_autopilot(source, target, crate::clock::now());
        if dests.is_empty() {
            return;
        }
        // Only the autopilot's own frames go out in our name (signed); a
        // frame of another system heard on its link goes on as it came.
        if source.0 == self.outbox.identity().system() {
            self.outbox.sign(&mut raw);
        }
        for d in dests {
            self.endpoints.send(d, msg_id, &raw, target);
        }
    }

    /// What to do with a frame from ground-station endpoint `k`, and whether
    /// it may teach the endpoint where its sender is.
    fn decide(&self, k: usize, f: &AnyFrame) -> (GcsDecision, bool) {
        let own = self.outbox.identity().own();
        let mut router = self.router();
        router.set_signing_clock(super::signing::clock_timestamp(unix_micros_now()));
        router.from_gcs(k, f, own, crate::clock::now())
    }

    /// Act on the decision about a frame from ground-station endpoint `k`;
    /// `trusted`: validly signed, or signing off (only such a sender gets
    /// an answer to a refusal: with `ground.allow_unsigned` an unsigned one
    /// is routed, but not answered).
    fn route_from_gcs(&self, k: usize, f: AnyFrame, decision: GcsDecision, trusted: bool) {
        let from = f.source();
        let id = f.msg_id();
        let command = match f.message() {
            Some(MavMessage::COMMAND_LONG(c)) => Some(c),
            _ => None,
        };
        let dests = match decision {
            GcsDecision::Refused(verdict) => {
                let to_us = command.filter(|_| self.outbox.identity().is_ours(f.target()));
                return self.refusals.at_gate(k, from, id, verdict, to_us.map(|c| c.command));
            }
            GcsDecision::OwnComponent => return,
            GcsDecision::Spoofed => return self.refusals.spoofed(k, from, id),
            GcsDecision::Command(verdict) => {
                if let Some(c) = command {
                    self.commands.handle(from, c, verdict);
                }
                return;
            }
            GcsDecision::Forward { dests, refused_system_id } => {
                if refused_system_id {
                    self.refusals.system_id(k, from, id);
                    if trusted {
                        self.refusals.answer(k, &f);
                    }
                }
                dests
            }
        };
        for d in dests {
            if d == AUTOPILOT {
                if let Err(e) = self.port.send_raw(f.raw()) {
                    tracing::debug!(error = %e, "routed frame not written to the autopilot");
                }
            } else {
                self.endpoints.send(d, id, f.raw(), f.target());
            }
        }
    }
}

/// Watch the autopilot's link for the ground stations: its reader (the
/// control loop's input) only queues, never signs nor sends, and never
/// waits; a full queue (ground stations slower than the autopilot) drops
/// the frame, counted. Returns the queue's consumer side, for
/// [`fanout_loop`].
pub(super) fn observe_autopilot(fwd: &Arc<Forwarder>, queue: usize) -> mpsc::Receiver<FromAutopilot> {
    let (tx, rx) = mpsc::channel(queue);
    let counters: Weak<CommandCounters> = Arc::downgrade(&fwd.counters);
    fwd.port.observe(Some(Arc::new(move |f: &RawFrameIn<'_>| {
        let item = FromAutopilot {
            raw: f.raw.to_vec(),
            source: f.source,
            msg_id: f.msg_id,
            target: f.target,
        };
        if tx.try_send(item).is_err() {
            if let Some(c) = counters.upgrade() {
                if c.fanout_dropped.fetch_add(1, Ordering::Relaxed) == 0 {
                    tracing::warn!("ground-station fan-out behind the autopilot; frames dropped (counted; ground.fanout_queue)");
                }
            }
        }
    })));
    rx
}

pub(super) async fn fanout_loop(fwd: Arc<Forwarder>, mut rx: mpsc::Receiver<FromAutopilot>) {
    while let Some(f) = rx.recv().await {
        fwd.route_from_autopilot(f);
    }
}

/// Frames from UDP endpoint `k`, whatever our dialect knows of their ids.
pub(super) async fn udp_receive_loop(fwd: Arc<Forwarder>, k: usize, ep: Arc<UdpEndpoint>) {
    let mut buf = vec![0u8; 65_536];
    let mut decoder = FrameDecoder::new();
    // Every frame is routed, whether our dialect knows its id or not.
    decoder.keep_unknown(true);
    let mut frames = Vec::new();
    let mut unknown = Vec::new();
    loop {
        match ep.recv(&mut buf).await {
            Ok((n, from)) => {
                decode_datagram(&mut decoder, &buf[..n], &mut frames);
                decoder.take_unknown_frames(&mut unknown);
                let all = frames
                    .drain(..)
                    .map(AnyFrame::Known)
                    .chain(unknown.drain(..).map(AnyFrame::Unknown));
                for f in all {
                    ep.stats.rx_frames.fetch_add(1, Ordering::Relaxed);
                    let (decision, trusted) = fwd.decide(k, &f);
                    // Served from now on only when the router took the frame
                    // (with signing on: validly signed), and only while the
                    // endpoint has room; a mere datagram enrols nobody.
                    if trusted && ep.admit_peer(from) {
                        let (s, c) = f.source();
                        ep.learn_peer(s, c, from);
                    }
                    fwd.route_from_gcs(k, f, decision, trusted);
                }
            }
            Err(e) => {
                // ICMP port unreachable from a peer that left, a transient ENOBUFS: retried.
                tracing::debug!(error = %e, "ground-station endpoint receive failed");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    }
}

/// Frames from the clients of a TCP endpoint (read by its own tasks).
pub(super) async fn tcp_receive_loop(fwd: Arc<Forwarder>, tcp: TcpFrames) {
    let TcpFrames { endpoint: k, mut frames } = tcp;
    while let Some(TcpFrame { frame, client }) = frames.recv().await {
        let (decision, trusted) = fwd.decide(k, &frame);
        if trusted {
            if let Some(ep) = fwd.endpoints.tcp(k) {
                let (s, c) = frame.source();
                ep.admit_client(client);
                ep.learn_peer(s, c, client);
            }
        }
        fwd.route_from_gcs(k, frame, decision, trusted);
    }
}
