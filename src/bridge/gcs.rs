//! The ground-station side of the bridge: routing between `[[gcs]]`
//! endpoints and the autopilot (`link::router`), commands to the bridge's
//! own component by COMMAND_LONG, STATUSTEXT, and live telemetry.
//!
//! Command mapping (COMMAND_LONG to the vehicle's system id, component 191;
//! each answered with COMMAND_ACK to the sender):
//!
//! | command | id | params | answer |
//! | --- | --- | --- | --- |
//! | MAV_CMD_USER_1 start mission | 31010 | param1 = index in the mission list | IN_PROGRESS (progress 0), then ACCEPTED when it completes or FAILED when it is aborted; DENIED while one flies |
//! | MAV_CMD_USER_2 abort | 31011 | - | ACCEPTED (zero velocity, then hold); DENIED when idle |
//! | MAV_CMD_USER_3 adaptation | 31012 | param1 = 1 on, 0 off | ACCEPTED; DENIED when idle |
//! | MAV_CMD_USER_4 save xi_hat | 31013 | - | ACCEPTED, STATUSTEXT with the file; DENIED before any flight |
//! | MAV_CMD_USER_5 status | 31014 | param1 = 0 status, 1 list missions | ACCEPTED, STATUSTEXT lines |
//!
//! Refusals (DENIED) carry a STATUSTEXT saying why. A command from a
//! system id not in `ground.allowed_system_ids`, or (with signing on) one
//! unsigned, badly signed or replayed, is refused, counted and logged, and
//! never acted on; the count is in every status answer.

use crate::backend::{FrameTap, Vehicle};
use crate::bridge::control::FlightControlHandle;
use crate::bridge::mission::Mission;
use crate::bridge::signing::{Signer, Verdict, Verifier};
use crate::bridge::Progress;
use crate::codec::mavlink::{decode_datagram, encode, Frame, FrameDecoder};
use crate::config::ground::{GcsEndpoint, GroundConfig};
use crate::link::router::{RoutingTable, UdpEndpoint};
use crate::link::router_tcp::{TcpEndpoint, TcpFrame};
use crate::link::LinkUrl;
use ::mavlink::dialects::common::*;
use ::mavlink::{MavHeader, MavlinkVersion, Message};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};

/// The commands of the table above.
pub const CMD_START: MavCmd = MavCmd::MAV_CMD_USER_1;
pub const CMD_ABORT: MavCmd = MavCmd::MAV_CMD_USER_2;
pub const CMD_ADAPTATION: MavCmd = MavCmd::MAV_CMD_USER_3;
pub const CMD_SAVE_XI: MavCmd = MavCmd::MAV_CMD_USER_4;
pub const CMD_STATUS: MavCmd = MavCmd::MAV_CMD_USER_5;

/// Why the ground-station side cannot start.
#[derive(Debug, thiserror::Error)]
pub enum GcsError {
    #[error("ground-station endpoint {url}: {source}")]
    Bind {
        url: String,
        #[source]
        source: std::io::Error,
    },
    #[error("ground-station routing needs a MAVLink autopilot link")]
    NotMavlink,
    #[error(transparent)]
    Signing(#[from] crate::bridge::signing::SigningError),
}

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

/// A mission a ground station can start.
#[derive(Debug, Clone)]
pub struct CatalogueEntry {
    pub name: String,
    pub mission: Mission,
}

/// The shipped missions, then every valid `*.toml` of `dir` (a file with
/// a shipped name replaces it), sorted by name: the index a start command
/// gives. Files that do not load are skipped with a warning.
pub fn mission_catalogue(dir: Option<&Path>) -> Vec<CatalogueEntry> {
    let mut out: Vec<CatalogueEntry> = Vec::new();
    for (file, text) in crate::bridge::mission::embedded::ALL {
        match Mission::parse(text, Path::new(file)) {
            Ok(m) => out.push(CatalogueEntry {
                name: m.name.clone(),
                mission: m,
            }),
            Err(e) => tracing::warn!("shipped mission {file}: {e}"),
        }
    }
    if let Some(dir) = dir {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map(|rd| rd.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        files.sort();
        for f in files.into_iter().filter(|f| f.extension().is_some_and(|e| e == "toml")) {
            match Mission::load(&f) {
                Ok(m) => {
                    out.retain(|e| e.name != m.name);
                    out.push(CatalogueEntry {
                        name: m.name.clone(),
                        mission: m,
                    });
                }
                Err(e) => tracing::warn!("mission {} not offered: {e}", f.display()),
            }
        }
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    out
}

/// A start the runtime is asked to fly.
#[derive(Debug, Clone)]
pub struct StartRequest {
    pub index: usize,
    pub from: (u8, u8),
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

    fn refused(&self) -> u64 {
        let s = self.snapshot();
        s.refused_system_id + s.refused_unsigned + s.refused_bad_signature + s.refused_replay
    }
}

struct Flying {
    name: String,
    handle: FlightControlHandle,
    starter: (u8, u8),
}

struct State {
    flying: Option<Flying>,
    last_xi: Option<[f64; 8]>,
}

/// Routing index of the autopilot's link; ground-station endpoint `k` is `k + 1`.
const AUTOPILOT: usize = 0;

struct Inner {
    cfg: GroundConfig,
    own_component: u8,
    fallback_system: u8,
    vehicle: Arc<Vehicle>,
    endpoints: Vec<(Endpoint, GcsEndpoint)>,
    table: Mutex<RoutingTable>,
    sequence: AtomicU8,
    requests: mpsc::UnboundedSender<StartRequest>,
    state: Mutex<State>,
    counters: CommandCounters,
    missions: Vec<CatalogueEntry>,
    out_root: PathBuf,
    t0: Instant,
    signer: Option<Mutex<Signer>>,
    verifier: Option<Mutex<Verifier>>,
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
        let Vehicle::Mavlink(_) = &*vehicle else {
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
                LinkUrl::UdpIn(a) => Endpoint::Udp(UdpEndpoint::open(*a, true).map_err(bind_err)?),
                LinkUrl::UdpOut(a) => Endpoint::Udp(UdpEndpoint::open(*a, false).map_err(bind_err)?),
                LinkUrl::TcpIn(a) | LinkUrl::TcpOut(a) => {
                    let (ep, rx) = TcpEndpoint::open(*a, matches!(e.url, LinkUrl::TcpIn(_))).await.map_err(bind_err)?;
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
            endpoints.push((ep, e.clone()));
        }
        let (signer, verifier) = match &cfg.signing_key_file {
            None => (None, None),
            Some(path) => {
                let key = crate::bridge::signing::read_key(path)?;
                (
                    Some(Mutex::new(Signer::new(key, cfg.signing_link_id))),
                    Some(Mutex::new(Verifier::new(key))),
                )
            }
        };
        let (requests, rx) = mpsc::unbounded_channel();
        let inner = Arc::new(Inner {
            cfg,
            own_component,
            fallback_system,
            vehicle: vehicle.clone(),
            endpoints,
            table: Mutex::new(RoutingTable::new()),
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
            verifier,
        });
        if let Vehicle::Mavlink(v) = &*vehicle {
            let weak = Arc::downgrade(&inner);
            v.client.set_observer(Arc::new(move |f: &Frame| {
                if let Some(inner) = weak.upgrade() {
                    inner.route_from_autopilot(f);
                }
            }));
        }
        let mut tasks = Vec::new();
        for k in 0..inner.endpoints.len() {
            if let Endpoint::Udp(ep) = &inner.endpoints[k].0 {
                tasks.push(tokio::spawn(receive_loop(inner.clone(), k, ep.clone())));
            }
        }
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
    fn own_system(&self) -> u8 {
        match &*self.vehicle {
            Vehicle::Mavlink(v) => match v.client.target_system() {
                0 => self.fallback_system,
                s => s,
            },
            Vehicle::ArDrone(_) => self.fallback_system,
        }
    }

    fn gcs_indices(&self) -> Vec<usize> {
        (1..=self.endpoints.len()).collect()
    }

    fn send_to_endpoint(&self, index: usize, msg_id: u32, raw: &[u8], target: Option<(u8, u8)>) {
        if let Some((ep, cfg)) = self.endpoints.get(index.wrapping_sub(1)) {
            if cfg.passes(msg_id) {
                match target {
                    Some(t) => ep.send_to(raw, t),
                    None => ep.send(raw),
                }
            }
        }
    }

    /// A frame read from the autopilot's link: to the ground stations it is for.
    fn route_from_autopilot(&self, f: &Frame) {
        let now = crate::clock::now();
        let target = target_of(&f.message);
        let dests = {
            let mut t = self.table.lock().unwrap_or_else(|p| p.into_inner());
            t.learn(AUTOPILOT, f.header.system_id as u8, f.header.component_id, now);
            t.destinations(AUTOPILOT, target, &self.gcs_indices())
        };
        let id = f.message.message_id();
        for d in dests {
            self.send_to_endpoint(d, id, &f.raw, target);
        }
    }

    /// A frame from ground-station endpoint `k`: ours to handle, or routed on.
    /// With signing on, only frames signed with our key may teach routes.
    fn trusted(&self, f: &Frame) -> bool {
        self.verifier
            .as_ref()
            .is_none_or(|v| v.lock().unwrap_or_else(|p| p.into_inner()).authentic(&f.raw))
    }

    fn route_from_gcs(&self, k: usize, f: Frame, trusted: bool) {
        let index = k + 1;
        let now = crate::clock::now();
        let sys = f.header.system_id as u8;
        let comp = f.header.component_id;
        let own = self.own_system();
        if let MavMessage::COMMAND_LONG(c) = &f.message {
            if c.target_component == self.own_component && (c.target_system == own || c.target_system == 0) {
                if trusted {
                    self.table.lock().unwrap_or_else(|p| p.into_inner()).learn(index, sys, comp, now);
                }
                self.command(&f, c);
                return;
            }
        }
        let target = target_of(&f.message);
        if target.is_some_and(|(s, c)| c == self.own_component && (s == own || s == 0)) {
            // Something else for our component: nothing to route it to.
            return;
        }
        let mut all = vec![AUTOPILOT];
        all.extend(self.gcs_indices());
        let dests = {
            let mut t = self.table.lock().unwrap_or_else(|p| p.into_inner());
            if trusted {
                t.learn(index, sys, comp, now);
            }
            t.expire(now);
            t.destinations(index, target, &all)
        };
        let id = f.message.message_id();
        for d in dests {
            if d == AUTOPILOT {
                if let Vehicle::Mavlink(v) = &*self.vehicle {
                    if let Err(e) = v.client.send_raw(&f.raw) {
                        tracing::debug!(error = %e, "routed frame not written to the autopilot");
                    }
                }
            } else {
                self.send_to_endpoint(d, id, &f.raw, target);
            }
        }
    }

    fn next_header(&self) -> MavHeader {
        MavHeader {
            system_id: self.own_system() as _,
            component_id: self.own_component,
            sequence: self.sequence.fetch_add(1, Ordering::Relaxed),
        }
    }

    /// Our own message to the ground stations (`to`: where a targeted one goes).
    fn emit(&self, msg: &MavMessage, to: Option<(u8, u8)>) {
        let header = self.next_header();
        let mut bytes = encode(MavlinkVersion::V2, header, msg);
        if let Some(s) = &self.signer {
            s.lock().unwrap_or_else(|p| p.into_inner()).sign(&mut bytes, unix_micros());
        }
        let dests = match to {
            None => self.gcs_indices(),
            Some(t) => {
                let d = self
                    .table
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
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

    fn statustext(&self, text: &str, severity: MavSeverity) {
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

    fn ack(&self, command: MavCmd, result: MavResult, progress: u8, to: (u8, u8)) {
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

    fn deny(&self, command: MavCmd, to: (u8, u8), why: &str) {
        self.counters.denied.fetch_add(1, Ordering::Relaxed);
        self.statustext(&format!("denied: {why}"), MavSeverity::MAV_SEVERITY_WARNING);
        self.ack(command, MavResult::MAV_RESULT_DENIED, 0, to);
    }

    /// Who may command, then what the command does.
    fn command(&self, f: &Frame, c: &COMMAND_LONG_DATA) {
        let from = (f.header.system_id as u8, f.header.component_id);
        if !self.cfg.allowed_system_ids.contains(&from.0) {
            let n = self.counters.refused_system_id.fetch_add(1, Ordering::Relaxed) + 1;
            tracing::warn!(system_id = from.0, command = ?c.command, refused = n, "command from a system id not in ground.allowed_system_ids refused");
            self.statustext(
                &format!("refused: system {} may not command", from.0),
                MavSeverity::MAV_SEVERITY_WARNING,
            );
            self.ack(c.command, MavResult::MAV_RESULT_DENIED, 0, from);
            return;
        }
        if let Some(v) = &self.verifier {
            let verdict = v.lock().unwrap_or_else(|p| p.into_inner()).check(&f.raw);
            let (counter, what) = match verdict {
                Verdict::Valid => (None, ""),
                Verdict::Unsigned => (Some(&self.counters.refused_unsigned), "unsigned"),
                Verdict::BadSignature => (Some(&self.counters.refused_bad_signature), "badly signed"),
                Verdict::Replayed => (Some(&self.counters.refused_replay), "replayed"),
            };
            if let Some(counter) = counter {
                let n = counter.fetch_add(1, Ordering::Relaxed) + 1;
                tracing::warn!(system_id = from.0, command = ?c.command, refused = n, "{what} command refused");
                // No ACK: an unauthenticated sender learns nothing, and a replay gets no echo.
                return;
            }
        }
        self.counters.accepted.fetch_add(1, Ordering::Relaxed);
        let flying = self
            .state
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .flying
            .as_ref()
            .map(|f| f.name.clone());
        match c.command {
            CMD_START => {
                if let Some(name) = flying {
                    return self.deny(c.command, from, &format!("mission {name} is flying"));
                }
                let i = c.param1;
                if !(i.is_finite() && i >= 0.0 && (i as usize) < self.missions.len() && i.fract() == 0.0) {
                    return self.deny(
                        c.command,
                        from,
                        &format!("no mission {i}; 0..{} (status 1 lists them)", self.missions.len()),
                    );
                }
                let index = i as usize;
                if self.requests.send(StartRequest { index, from }).is_err() {
                    return self.deny(c.command, from, "the bridge is shutting down");
                }
                // Marked flying now, so a second start is refused at once.
                let (handle, _) = crate::bridge::control::FlightControl::new();
                self.state.lock().unwrap_or_else(|p| p.into_inner()).flying = Some(Flying {
                    name: self.missions[index].name.clone(),
                    handle,
                    starter: from,
                });
                self.statustext(
                    &format!("starting mission {}", self.missions[index].name),
                    MavSeverity::MAV_SEVERITY_INFO,
                );
                self.ack(c.command, MavResult::MAV_RESULT_IN_PROGRESS, 0, from);
            }
            CMD_ABORT => {
                let sent = {
                    let s = self.state.lock().unwrap_or_else(|p| p.into_inner());
                    s.flying.as_ref().map(|f| f.handle.abort.send(true).is_ok())
                };
                match sent {
                    Some(true) => {
                        self.statustext("abort: zero velocity, then hold", MavSeverity::MAV_SEVERITY_WARNING);
                        self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED, 0, from);
                    }
                    Some(false) => self.deny(c.command, from, "the mission is still starting; retry"),
                    None => self.deny(c.command, from, "no mission is flying"),
                }
            }
            CMD_ADAPTATION => {
                let on = c.param1 >= 0.5;
                let sent = {
                    let s = self.state.lock().unwrap_or_else(|p| p.into_inner());
                    s.flying.as_ref().map(|f| f.handle.adaptation.send(Some(on)).is_ok())
                };
                match sent {
                    Some(true) => {
                        self.statustext(
                            &format!("adaptation {}", if on { "on" } else { "off" }),
                            MavSeverity::MAV_SEVERITY_INFO,
                        );
                        self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED, 0, from);
                    }
                    Some(false) => self.deny(c.command, from, "the mission is still starting; retry"),
                    None => self.deny(c.command, from, "no mission is flying"),
                }
            }
            CMD_SAVE_XI => {
                let xi = self.state.lock().unwrap_or_else(|p| p.into_inner()).last_xi;
                let Some(xi) = xi else {
                    return self.deny(c.command, from, "no xi_hat yet (no mission flown)");
                };
                let path = self.out_root.join("xi-saved.json");
                let written = std::fs::create_dir_all(&self.out_root).and_then(|_| crate::bridge::write_xi(&path, &xi));
                match written {
                    Ok(()) => {
                        self.statustext(&format!("xi_hat saved to {}", path.display()), MavSeverity::MAV_SEVERITY_INFO);
                        self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED, 0, from);
                    }
                    Err(e) => {
                        tracing::error!(error = %e, "save xi_hat");
                        self.statustext(&format!("xi_hat not saved: {e}"), MavSeverity::MAV_SEVERITY_ERROR);
                        self.ack(c.command, MavResult::MAV_RESULT_FAILED, 0, from);
                    }
                }
            }
            CMD_STATUS => {
                if c.param1 >= 0.5 {
                    for (i, m) in self.missions.iter().enumerate() {
                        self.statustext(
                            &format!("mission {i}: {} ({:.0} s)", m.name, m.mission.duration_s),
                            MavSeverity::MAV_SEVERITY_INFO,
                        );
                    }
                } else {
                    let n = self.counters.refused();
                    let text = match flying {
                        Some(name) => format!("status: flying {name}; refused {n}"),
                        None => format!("status: idle; refused {n}"),
                    };
                    self.statustext(&text, MavSeverity::MAV_SEVERITY_INFO);
                }
                self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED, 0, from);
            }
            other => {
                self.counters.accepted.fetch_sub(1, Ordering::Relaxed);
                self.ack(other, MavResult::MAV_RESULT_UNSUPPORTED, 0, from);
            }
        }
    }

    fn flying(&self) -> bool {
        self.state.lock().unwrap_or_else(|p| p.into_inner()).flying.is_some()
    }
}

fn unix_micros() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

/// The (system, component) a message is addressed to; `None` for broadcasts.
fn target_of(m: &MavMessage) -> Option<(u8, u8)> {
    m.target_system_id().map(|s| (s, m.target_component_id().unwrap_or(0)))
}

async fn receive_loop(inner: Arc<Inner>, k: usize, ep: Arc<UdpEndpoint>) {
    let mut buf = vec![0u8; 65_536];
    let mut decoder = FrameDecoder::new();
    let mut frames = Vec::new();
    loop {
        match ep.recv(&mut buf).await {
            Ok((n, from)) => {
                decode_datagram(&mut decoder, &buf[..n], &mut frames);
                for f in frames.drain(..) {
                    ep.stats.rx_frames.fetch_add(1, Ordering::Relaxed);
                    let trusted = inner.trusted(&f);
                    if trusted {
                        ep.learn_peer(f.header.system_id as u8, f.header.component_id, from);
                    }
                    inner.route_from_gcs(k, f, trusted);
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

/// Frames from the clients of TCP endpoint `k` (read by its own tasks).
async fn tcp_receive_loop(inner: Arc<Inner>, k: usize, mut frames: mpsc::UnboundedReceiver<TcpFrame>) {
    while let Some(TcpFrame { frame, client }) = frames.recv().await {
        let trusted = inner.trusted(&frame);
        if trusted {
            if let Endpoint::Tcp(ep) = &inner.endpoints[k].0 {
                ep.learn_peer(frame.header.system_id as u8, frame.header.component_id, client);
            }
        }
        inner.route_from_gcs(k, frame, trusted);
    }
}

/// A ground-station endpoint: UDP datagrams or TCP streams.
enum Endpoint {
    Udp(Arc<UdpEndpoint>),
    Tcp(TcpEndpoint),
}

impl Endpoint {
    fn send(&self, raw: &[u8]) {
        match self {
            Endpoint::Udp(e) => e.send(raw),
            Endpoint::Tcp(e) => e.send(raw),
        }
    }

    fn send_to(&self, raw: &[u8], target: (u8, u8)) {
        match self {
            Endpoint::Udp(e) => e.send_to(raw, target),
            Endpoint::Tcp(e) => e.send_to(raw, target),
        }
    }

    fn local_addr(&self) -> Option<std::net::SocketAddr> {
        match self {
            Endpoint::Udp(e) => e.local_addr(),
            Endpoint::Tcp(e) => e.local_addr(),
        }
    }
}

async fn heartbeat_loop(inner: Arc<Inner>) {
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
async fn telemetry_loop(inner: Arc<Inner>, mut progress: watch::Receiver<Option<Progress>>) {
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
