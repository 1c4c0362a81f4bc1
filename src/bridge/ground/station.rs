//! The running ground-station side: the endpoints opened and the tasks
//! started, the state they share, and our own frames out (HEARTBEAT,
//! STATUSTEXT, COMMAND_ACK).

use super::catalogue::CatalogueEntry;
use super::commands::{StartRequest, CMD_START};
use super::control::FlightControlHandle;
use super::counters::{CommandCounters, CommandCounts, EndpointRefusals};
use super::endpoints::{receive_loop, tcp_receive_loop, Endpoint};
use super::router::{target_of, GcsRouter};
use super::signing::{Guard, Signer};
use super::telemetry::{heartbeat_loop, telemetry_loop};
use super::GcsError;
use crate::backend::{FrameTap, Vehicle};
use crate::bridge::Progress;
use crate::codec::mavlink::{encode, Frame, RawFrame};
use crate::config::ground::{GcsEndpoint, GroundConfig};
use crate::link::router::UdpEndpoint;
use crate::link::router_tcp::{TcpEndpoint, TcpLimits};
use crate::link::LinkUrl;
use ::mavlink::dialects::common::*;
use ::mavlink::{MavHeader, MavlinkVersion, Message};
use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tokio::sync::{mpsc, watch};

/// A frame tap the flight of the moment can take over (the vehicle stays
/// connected between flights; each flight has its own `.tlog`).
#[derive(Clone, Default)]
pub struct TapSlot(Arc<Mutex<Option<FrameTap>>>);

impl TapSlot {
    pub fn new() -> TapSlot {
        TapSlot::default()
    }

    /// The tap to give the vehicle: forwards to whatever is set.
    pub fn tap(&self) -> FrameTap {
        let slot = self.0.clone();
        Arc::new(move |raw: &[u8]| {
            if let Some(t) = slot.lock().unwrap_or_else(|p| p.into_inner()).as_ref() {
                t(raw);
            }
        })
    }

    pub fn set(&self, tap: Option<FrameTap>) {
        *self.0.lock().unwrap_or_else(|p| p.into_inner()) = tap;
    }
}

pub(super) struct Flying {
    pub(super) name: String,
    pub(super) handle: FlightControlHandle,
    pub(super) starter: (u8, u8),
}

pub(super) struct State {
    pub(super) flying: Option<Flying>,
    pub(super) last_xi: Option<[f64; 8]>,
}

pub(super) struct Inner {
    pub(super) cfg: GroundConfig,
    pub(super) own_component: u8,
    pub(super) fallback_system: u8,
    pub(super) vehicle: Arc<Vehicle>,
    pub(super) endpoints: Vec<(Endpoint, GcsEndpoint)>,
    pub(super) router: Mutex<GcsRouter>,
    pub(super) sequence: AtomicU8,
    pub(super) requests: mpsc::UnboundedSender<StartRequest>,
    pub(super) state: Mutex<State>,
    pub(super) counters: CommandCounters,
    pub(super) missions: Vec<CatalogueEntry>,
    pub(super) out_root: PathBuf,
    pub(super) t0: Instant,
    pub(super) signer: Option<Mutex<Signer>>,
    /// Refusals already logged: (endpoint, system, component, cause).
    pub(super) refusals_logged: Mutex<HashSet<(usize, u8, u8, &'static str)>>,
    /// Refusal log lines in the current second: (second's start, lines).
    pub(super) refusal_rate: Mutex<(Instant, u32)>,
}

/// The running ground-station side; dropping it stops its tasks.
pub struct GroundStation {
    inner: Arc<Inner>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Drop for GroundStation {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

impl GroundStation {
    /// Open the endpoints and start routing, commands and telemetry.
    /// Start requests arrive on the returned receiver.
    pub async fn start(
        cfg: GroundConfig,
        own_component: u8,
        fallback_system: u8,
        vehicle: Arc<Vehicle>,
        progress: watch::Receiver<Option<Progress>>,
        missions: Vec<CatalogueEntry>,
        out_root: PathBuf,
    ) -> Result<(GroundStation, mpsc::UnboundedReceiver<StartRequest>), GcsError> {
        let Some(link) = vehicle.mavlink_link() else {
            return Err(GcsError::NotMavlink);
        };
        let mut endpoints = Vec::new();
        let mut tcp_frames = Vec::new();
        for e in &cfg.endpoints {
            let bind_err = |source| GcsError::Bind {
                url: e.url.to_string(),
                source,
            };
            let ep = match &e.url {
                LinkUrl::UdpIn(a) => Endpoint::Udp(UdpEndpoint::open(*a, true, cfg.max_udp_peers).map_err(bind_err)?),
                LinkUrl::UdpOut(a) => Endpoint::Udp(UdpEndpoint::open(*a, false, 1).map_err(bind_err)?),
                LinkUrl::TcpIn(a) | LinkUrl::TcpOut(a) => {
                    let limits = TcpLimits {
                        max_clients: cfg.max_tcp_clients,
                        rx_queue: cfg.tcp_rx_queue,
                        // With signing on, a client is sent to once it has signed.
                        admit_on_connect: cfg.signing_key_file.is_none(),
                    };
                    let (ep, rx) = TcpEndpoint::open(*a, matches!(e.url, LinkUrl::TcpIn(_)), limits)
                        .await
                        .map_err(bind_err)?;
                    tcp_frames.push((endpoints.len(), rx));
                    Endpoint::Tcp(ep)
                }
                other => {
                    return Err(GcsError::Bind {
                        url: other.to_string(),
                        source: std::io::Error::other("ground-station endpoints are UDP or TCP"),
                    })
                }
            };
            // The bound address, for `udpin:HOST:0` / `tcpin:HOST:0` (the OS chose the port).
            match ep.local_addr() {
                Some(local) => tracing::info!(url = %e.url, %local, "ground-station endpoint open"),
                None => tracing::info!(url = %e.url, "ground-station endpoint open"),
            }
            endpoints.push((ep, e.clone()));
        }
        let (signer, guard) = match &cfg.signing_key_file {
            None => (None, None),
            Some(path) => {
                let key = super::signing::read_key(path)?;
                if super::signing::clock_timestamp(unix_micros()).is_none() {
                    tracing::warn!(
                        "the system clock is before 2015 (never set?): signed frames are checked against the newest \
                         timestamp seen, not the clock, so a capture may replay after a restart; set the clock (NTP, GPS)"
                    );
                }
                if cfg.allow_unsigned {
                    tracing::warn!(
                        "ground.allow_unsigned: unsigned frames from ground stations are routed to the autopilot and to the \
                         other ground stations (badly signed and replayed ones are still dropped); only the bridge's own \
                         commands need a signature"
                    );
                }
                (
                    Some(Mutex::new(Signer::new(key, cfg.signing_link_id))),
                    Some(Guard::new(key, cfg.allow_unsigned)),
                )
            }
        };
        let router = GcsRouter::new(guard, cfg.allowed_system_ids.clone(), endpoints.len());
        let (requests, rx) = mpsc::unbounded_channel();
        let inner = Arc::new(Inner {
            cfg,
            own_component,
            fallback_system,
            vehicle: vehicle.clone(),
            endpoints,
            router: Mutex::new(router),
            sequence: AtomicU8::new(0),
            requests,
            state: Mutex::new(State {
                flying: None,
                last_xi: None,
            }),
            counters: CommandCounters::default(),
            missions,
            out_root,
            t0: crate::clock::now(),
            signer,
            refusals_logged: Mutex::new(HashSet::new()),
            refusal_rate: Mutex::new((crate::clock::now(), 0)),
        });
        // The autopilot's frames go to the ground stations from a task of
        // their own, through a bounded queue: the link's reader (the control
        // loop's input) only queues, never signs nor sends, and never waits.
        let (fanout, fanout_rx) = mpsc::channel(inner.cfg.fanout_queue);
        {
            let (tx, weak) = (fanout.clone(), Arc::downgrade(&inner));
            link.set_observer(Arc::new(move |f: &Frame| {
                let item = FromAutopilot {
                    raw: f.raw.clone(),
                    source: (f.header.system_id as u8, f.header.component_id),
                    msg_id: f.message.message_id(),
                    target: target_of(&f.message),
                };
                offer(&tx, item, &weak);
            }));
            // Ids our dialect does not know (ArduPilot's EKF_STATUS_REPORT...):
            // forwarded by their header.
            let (tx, weak) = (fanout, Arc::downgrade(&inner));
            link.link().set_unknown_observer(Some(Arc::new(move |f: &RawFrame| {
                let item = FromAutopilot {
                    raw: f.raw.clone(),
                    source: (f.header.system_id as u8, f.header.component_id),
                    msg_id: f.msg_id,
                    target: crate::codec::targets::raw_target(f.msg_id, &f.raw),
                };
                offer(&tx, item, &weak);
            })));
        }
        let mut tasks = Vec::new();
        for k in 0..inner.endpoints.len() {
            if let Endpoint::Udp(ep) = &inner.endpoints[k].0 {
                tasks.push(tokio::spawn(receive_loop(inner.clone(), k, ep.clone())));
            }
        }
        tasks.push(tokio::spawn(fanout_loop(inner.clone(), fanout_rx)));
        for (k, rx) in tcp_frames {
            tasks.push(tokio::spawn(tcp_receive_loop(inner.clone(), k, rx)));
        }
        tasks.push(tokio::spawn(heartbeat_loop(inner.clone())));
        if inner.cfg.telemetry_hz > 0.0 {
            tasks.push(tokio::spawn(telemetry_loop(inner.clone(), progress)));
        }
        Ok((GroundStation { inner, tasks }, rx))
    }

    /// Local addresses of the endpoints (for `udpin:...:0`).
    pub fn local_addrs(&self) -> Vec<Option<std::net::SocketAddr>> {
        self.inner.endpoints.iter().map(|(e, _)| e.local_addr()).collect()
    }

    pub fn missions(&self) -> &[CatalogueEntry] {
        &self.inner.missions
    }

    pub fn counts(&self) -> CommandCounts {
        self.inner.counters.snapshot()
    }

    /// Refusals before routing, per endpoint (in `[[gcs]]` order).
    pub fn endpoint_refusals(&self) -> Vec<EndpointRefusals> {
        self.inner.endpoint_refusals()
    }

    /// A STATUSTEXT to every ground station.
    pub fn say(&self, text: &str, severity: MavSeverity) {
        self.inner.statustext(text, severity);
    }

    /// A flight of `name` has started, answering the start from `starter`.
    pub fn flight_started(&self, name: &str, starter: (u8, u8), handle: FlightControlHandle) {
        self.inner.state.lock().unwrap_or_else(|p| p.into_inner()).flying = Some(Flying {
            name: name.to_string(),
            handle,
            starter,
        });
    }

    /// The flight ended: the final ACK to its starter and the result.
    pub fn flight_ended(&self, completed: bool, result: &str, xi: Option<[f64; 8]>) {
        let flying = {
            let mut s = self.inner.state.lock().unwrap_or_else(|p| p.into_inner());
            if xi.is_some() {
                s.last_xi = xi;
            }
            s.flying.take()
        };
        self.inner.statustext(
            result,
            if completed {
                MavSeverity::MAV_SEVERITY_INFO
            } else {
                MavSeverity::MAV_SEVERITY_WARNING
            },
        );
        if let Some(f) = flying {
            if f.starter.0 != 0 {
                let r = if completed {
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_FAILED
                };
                self.inner.ack(CMD_START, r, 100, f.starter);
            }
        }
    }
}

impl Inner {
    pub(super) fn own_system(&self) -> u8 {
        match self.vehicle.mavlink_link().map(|l| l.target_system()) {
            None | Some(0) => self.fallback_system,
            Some(s) => s,
        }
    }

    pub(super) fn gcs_indices(&self) -> Vec<usize> {
        (1..=self.endpoints.len()).collect()
    }

    pub(super) fn next_header(&self) -> MavHeader {
        MavHeader {
            system_id: self.own_system() as _,
            component_id: self.own_component,
            sequence: self.sequence.fetch_add(1, Ordering::Relaxed),
        }
    }

    /// Our own message to the ground stations (`to`: where a targeted one goes).
    pub(super) fn emit(&self, msg: &MavMessage, to: Option<(u8, u8)>) {
        let header = self.next_header();
        let mut bytes = encode(MavlinkVersion::V2, header, msg);
        if let Some(s) = &self.signer {
            s.lock().unwrap_or_else(|p| p.into_inner()).sign(&mut bytes, unix_micros());
        }
        let dests = match to {
            None => self.gcs_indices(),
            Some(t) => {
                let d = self
                    .router
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .table
                    .destinations(usize::MAX, Some(t), &self.gcs_indices());
                if d.is_empty() {
                    self.gcs_indices()
                } else {
                    d
                }
            }
        };
        for d in dests {
            self.send_to_endpoint(d, msg.message_id(), &bytes, to);
        }
    }

    pub(super) fn statustext(&self, text: &str, severity: MavSeverity) {
        tracing::info!("to ground stations: {text}");
        // STATUSTEXT carries 50 characters; longer lines go out in chunks.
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

    pub(super) fn flying(&self) -> bool {
        self.state.lock().unwrap_or_else(|p| p.into_inner()).flying.is_some()
    }
}

/// A frame read on the autopilot's link, for the ground stations.
pub(super) struct FromAutopilot {
    pub(super) raw: Vec<u8>,
    pub(super) source: (u8, u8),
    pub(super) msg_id: u32,
    pub(super) target: Option<(u8, u8)>,
}

/// Queue a frame for the fan-out without waiting: a full queue (ground
/// stations slower than the autopilot) drops it, counted.
fn offer(tx: &mpsc::Sender<FromAutopilot>, item: FromAutopilot, inner: &std::sync::Weak<Inner>) {
    if tx.try_send(item).is_err() {
        if let Some(inner) = inner.upgrade() {
            if inner.counters.fanout_dropped.fetch_add(1, Ordering::Relaxed) == 0 {
                tracing::warn!("ground-station fan-out behind the autopilot; frames dropped (counted; ground.fanout_queue)");
            }
        }
    }
}

async fn fanout_loop(inner: Arc<Inner>, mut rx: mpsc::Receiver<FromAutopilot>) {
    while let Some(f) = rx.recv().await {
        inner.route_from_autopilot(f.raw, f.source.0, f.source.1, f.msg_id, f.target);
    }
}

pub(super) fn unix_micros() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}
