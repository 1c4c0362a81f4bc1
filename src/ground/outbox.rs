//! The bridge's own frames to the ground stations (HEARTBEAT, STATUSTEXT,
//! COMMAND_ACK, telemetry): in the autopilot's system id and the bridge's
//! component, numbered, signed when signing is on, and sent where their
//! target is heard (every endpoint for a broadcast).

use super::endpoints::Endpoints;
use super::router::GcsRouter;
use super::signing::Signer;
use crate::backend::RawFramePort;
use crate::codec::mavlink::encode;
use crate::log::tlog::unix_micros_now;
use ::mavlink::dialects::common::*;
use ::mavlink::{MavHeader, MavlinkVersion, Message};
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex};

/// Who the bridge is on the ground-station links.
#[derive(Clone)]
pub(super) struct Identity {
    /// The autopilot's link: its system id is ours once heard.
    pub(super) port: Arc<dyn RawFramePort>,
    /// Our system id until the autopilot is heard.
    pub(super) fallback_system: u8,
    pub(super) own_component: u8,
}

impl Identity {
    pub(super) fn system(&self) -> u8 {
        self.port.vehicle_system().unwrap_or(self.fallback_system)
    }

    /// (system, component) of the bridge.
    pub(super) fn own(&self) -> (u8, u8) {
        (self.system(), self.own_component)
    }

    /// Whether `target` is the bridge's component (of our system or any).
    pub(super) fn is_ours(&self, target: Option<(u8, u8)>) -> bool {
        let own = self.own();
        target.is_some_and(|(s, c)| c == own.1 && (s == own.0 || s == 0))
    }
}

/// Sends what the bridge itself says.
pub(super) struct Outbox {
    identity: Identity,
    endpoints: Arc<Endpoints>,
    router: Arc<Mutex<GcsRouter>>,
    sequence: AtomicU8,
    signer: Option<Mutex<Signer>>,
}

impl Outbox {
    pub(super) fn new(identity: Identity, endpoints: Arc<Endpoints>, router: Arc<Mutex<GcsRouter>>, signer: Option<Signer>) -> Outbox {
        Outbox {
            identity,
            endpoints,
            router,
            sequence: AtomicU8::new(0),
            signer: signer.map(Mutex::new),
        }
    }

    pub(super) fn identity(&self) -> &Identity {
        &self.identity
    }

    /// The next sequence number of our frames.
    pub(super) fn next_sequence(&self) -> u8 {
        self.sequence.fetch_add(1, Ordering::Relaxed)
    }

    /// Sign a frame in our name, when signing is on.
    pub(super) fn sign(&self, frame: &mut Vec<u8>) {
        if let Some(s) = &self.signer {
            s.lock().unwrap_or_else(|p| p.into_inner()).sign(frame, unix_micros_now());
        }
    }

    /// Our own message to the ground stations (`to`: where a targeted one goes).
    pub(super) fn emit(&self, msg: &MavMessage, to: Option<(u8, u8)>) {
        let header = MavHeader {
            system_id: self.identity.system() as _,
            component_id: self.identity.own_component,
            sequence: self.next_sequence(),
        };
        let mut bytes = encode(MavlinkVersion::V2, header, msg);
        self.sign(&mut bytes);
        let all = self.endpoints.indices();
        let dests = match to {
            None => all,
            Some(t) => {
                let d = self
                    .router
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .table
                    .destinations(usize::MAX, Some(t), &all);
                if d.is_empty() {
                    all
                } else {
                    d
                }
            }
        };
        for d in dests {
            self.endpoints.send(d, msg.message_id(), &bytes, to);
        }
    }

    /// A STATUSTEXT to every ground station; longer than its 50 characters,
    /// in chunks of one id.
    pub(super) fn statustext(&self, text: &str, severity: MavSeverity) {
        tracing::info!("to ground stations: {text}");
        let bytes = text.as_bytes();
        let chunks: Vec<&[u8]> = if bytes.is_empty() {
            vec![&[][..]]
        } else {
            bytes.chunks(50).collect()
        };
        let id = if chunks.len() > 1 {
            (self.sequence.load(Ordering::Relaxed) as u16) | 1
        } else {
            0
        };
        for (i, c) in chunks.iter().enumerate() {
            let mut text = [0u8; 50];
            text[..c.len()].copy_from_slice(c);
            self.emit(
                &MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                    severity,
                    text: text.into(),
                    id,
                    chunk_seq: i as u8,
                }),
                None,
            );
        }
    }

    pub(super) fn ack(&self, command: MavCmd, result: MavResult, progress: u8, to: (u8, u8)) {
        self.emit(
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command,
                result,
                progress,
                result_param2: 0,
                target_system: to.0,
                target_component: to.1,
            }),
            Some(to),
        );
    }
}
