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
//! | MAV_CMD_USER_5 status | 31014 | param1 = 0 status, 1 list missions, 2 refusals per endpoint | ACCEPTED, STATUSTEXT lines |
//!
//! Refusals (DENIED) carry a STATUSTEXT saying why. A command from a
//! system id not in `ground.allowed_system_ids`, or (with signing on) one
//! unsigned, badly signed or replayed, is refused, counted and logged, and
//! never acted on; the count is in every status answer.
//!
//! Routing is by header: frames of ids our dialect does not know (every
//! ardupilotmega-only message) go through as broadcasts; known ones go
//! where their target fields say. With signing on, every frame from a
//! ground-station endpoint passes [`Guard`] first: unsigned, badly signed
//! or replayed ones are dropped before routing (unless
//! `ground.allow_unsigned`), counted per endpoint ([`EndpointRefusals`],
//! status param1 = 2) and logged once per source; the autopilot's frames
//! go out signed by us. Acting frames ([`is_acting`]) from a system id not
//! in `ground.allowed_system_ids` never reach the autopilot.

use crate::backend::{FrameTap, Vehicle};
use crate::bridge::control::FlightControlHandle;
use crate::bridge::mission::Mission;
use crate::bridge::signing::{Guard, Signer, Verdict};
use crate::bridge::Progress;
use crate::codec::mavlink::{decode_datagram, encode, Frame, FrameDecoder, RawFrame};
use crate::config::ground::{GcsEndpoint, GroundConfig};
use crate::link::router::{is_acting, AnyFrame, EndpointStats, RoutingTable, UdpEndpoint};
use crate::link::router_tcp::{TcpEndpoint, TcpFrame};
use crate::link::LinkUrl;
use ::mavlink::dialects::common::*;
use ::mavlink::{MavHeader, MavlinkVersion, Message};
use std::collections::HashSet;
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

/// What becomes of a frame from a ground station: the pure part of routing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GcsDecision {
    /// Dropped at the gate (signing on): unsigned, badly signed or replayed.
    Refused(Verdict),
    /// A COMMAND_LONG to the bridge's own component, with its signature's
    /// verdict when signing is on.
    Command(Option<Verdict>),
    /// Something else for the bridge's component: nowhere to route it.
    OwnComponent,
    /// Out to these routing indices ([`AUTOPILOT`], then endpoint `k` as
    /// `k + 1`). `refused_system_id`: an acting frame from a system id not
    /// allowed, held back from the autopilot.
    Forward { dests: Vec<usize>, refused_system_id: bool },
}

/// The routing state of the ground-station side (the table, the signing
/// gate, who may act on the autopilot). Pure: no I/O; the caller passes
/// the time. The runtime and the fuzz target (fuzz/fuzz_targets/router_signing.rs) share it.
#[derive(Debug, Clone)]
pub struct GcsRouter {
    pub table: RoutingTable,
    guard: Option<Guard>,
    allowed_system_ids: Vec<u8>,
    endpoints: usize,
}

impl GcsRouter {
    /// `guard`: with signing on; `endpoints`: how many ground-station endpoints.
    pub fn new(guard: Option<Guard>, allowed_system_ids: Vec<u8>, endpoints: usize) -> GcsRouter {
        GcsRouter {
            table: RoutingTable::new(),
            guard,
            allowed_system_ids,
            endpoints,
        }
    }

    fn gcs_indices(&self) -> Vec<usize> {
        (1..=self.endpoints).collect()
    }

    /// The ground-station endpoints a frame from the autopilot goes to.
    pub fn from_autopilot(&mut self, source: (u8, u8), target: Option<(u8, u8)>, now: Instant) -> Vec<usize> {
        self.table.learn(AUTOPILOT, source.0, source.1, now);
        self.table.destinations(AUTOPILOT, target, &self.gcs_indices())
    }

    /// A frame from ground-station endpoint `k` (0-based), the bridge being
    /// `own` (system, component). Also returns whether the frame may teach
    /// where its sender is (signed with our key, with signing on).
    pub fn from_gcs(&mut self, k: usize, f: &AnyFrame, own: (u8, u8), now: Instant) -> (GcsDecision, bool) {
        let admission = self.guard.as_mut().map(|g| g.admit(f.raw()));
        let index = k + 1;
        let (sys, comp) = f.source();
        let target = f.target();
        let ours = target.is_some_and(|(s, c)| c == own.1 && (s == own.0 || s == 0));
        if let Some(a) = admission.filter(|a| !a.route) {
            return (GcsDecision::Refused(a.verdict), false);
        }
        // Only frames signed with our key (with signing on) teach routes, so
        // that a stranger using a ground station's ids cannot draw its traffic.
        let trusted = admission.is_none_or(|a| a.trusted);
        if trusted {
            self.table.learn(index, sys, comp, now);
        }
        if ours {
            return match f.message() {
                Some(MavMessage::COMMAND_LONG(_)) => (GcsDecision::Command(admission.map(|a| a.verdict)), trusted),
                _ => (GcsDecision::OwnComponent, trusted),
            };
        }
        let mut all = vec![AUTOPILOT];
        all.extend(self.gcs_indices());
        self.table.expire(now);
        let mut dests = self.table.destinations(index, target, &all);
        let refused_system_id = dests.contains(&AUTOPILOT) && is_acting(f.msg_id()) && !self.allowed_system_ids.contains(&sys);
        if refused_system_id {
            dests.retain(|d| *d != AUTOPILOT);
        }
        (GcsDecision::Forward { dests, refused_system_id }, trusted)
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
pub const AUTOPILOT: usize = 0;

struct Inner {
    cfg: GroundConfig,
    own_component: u8,
    fallback_system: u8,
    vehicle: Arc<Vehicle>,
    endpoints: Vec<(Endpoint, GcsEndpoint)>,
    router: Mutex<GcsRouter>,
    sequence: AtomicU8,
    requests: mpsc::UnboundedSender<StartRequest>,
    state: Mutex<State>,
    counters: CommandCounters,
    missions: Vec<CatalogueEntry>,
    out_root: PathBuf,
    t0: Instant,
    signer: Option<Mutex<Signer>>,
    /// Refusals already logged: (endpoint, system, component, cause).
    refusals_logged: Mutex<HashSet<(usize, u8, u8, &'static str)>>,
}

/// Sources whose refusals are logged one by one; beyond, one line says so.
const REFUSALS_LOGGED: usize = 1024;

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
                let key = crate::bridge::signing::read_key(path)?;
                if cfg.allow_unsigned {
                    tracing::warn!(
                        "ground.allow_unsigned: unsigned and badly signed frames from ground stations are routed \
                         to the autopilot and to the other ground stations; only the bridge's own commands need a signature"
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
        });
        {
            let weak = Arc::downgrade(&inner);
            link.set_observer(Arc::new(move |f: &Frame| {
                if let Some(inner) = weak.upgrade() {
                    inner.route_from_autopilot(
                        f.raw.clone(),
                        f.header.system_id as u8,
                        f.header.component_id,
                        f.message.message_id(),
                        target_of(&f.message),
                    );
                }
            }));
            // Ids our dialect does not know (ArduPilot's EKF_STATUS_REPORT...):
            // forwarded by their header, as broadcasts.
            let weak = Arc::downgrade(&inner);
            link.link().set_unknown_observer(Some(Arc::new(move |f: &RawFrame| {
                if let Some(inner) = weak.upgrade() {
                    inner.route_from_autopilot(f.raw.clone(), f.header.system_id as u8, f.header.component_id, f.msg_id, None);
                }
            })));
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
    fn own_system(&self) -> u8 {
        match self.vehicle.mavlink_link().map(|l| l.target_system()) {
            None | Some(0) => self.fallback_system,
            Some(s) => s,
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

    /// A frame read from the autopilot's link: to the ground stations it is
    /// for, signed by us when signing is on (as our own frames are), so that
    /// a ground station that requires signatures takes it.
    fn route_from_autopilot(&self, mut raw: Vec<u8>, sys: u8, comp: u8, msg_id: u32, target: Option<(u8, u8)>) {
        let now = crate::clock::now();
        let dests = self
            .router
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .from_autopilot((sys, comp), target, now);
        if dests.is_empty() {
            return;
        }
        if let Some(s) = &self.signer {
            s.lock().unwrap_or_else(|p| p.into_inner()).sign(&mut raw, unix_micros());
        }
        for d in dests {
            self.send_to_endpoint(d, msg_id, &raw, target);
        }
    }

    /// What to do with a frame from ground-station endpoint `k`, and whether
    /// it may teach the endpoint where its sender is.
    fn decide(&self, k: usize, f: &AnyFrame) -> (GcsDecision, bool) {
        let own = (self.own_system(), self.own_component);
        self.router
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .from_gcs(k, f, own, crate::clock::now())
    }

    fn endpoint_stats(&self, k: usize) -> Option<&EndpointStats> {
        self.endpoints.get(k).map(|(e, _)| e.stats())
    }

    /// Log a refusal once per (endpoint, source, cause).
    fn first_refusal(&self, k: usize, from: (u8, u8), cause: &'static str) -> bool {
        let mut seen = self.refusals_logged.lock().unwrap_or_else(|p| p.into_inner());
        if seen.len() >= REFUSALS_LOGGED {
            return false;
        }
        let first = seen.insert((k, from.0, from.1, cause));
        if seen.len() == REFUSALS_LOGGED {
            tracing::warn!("{REFUSALS_LOGGED} ground-station sources refused; further ones are counted, not logged");
        }
        first
    }

    /// Act on the decision about a frame from ground-station endpoint `k`.
    fn route_from_gcs(&self, k: usize, f: AnyFrame, decision: GcsDecision) {
        let (sys, comp) = f.source();
        let id = f.msg_id();
        let target = f.target();
        let command = match f.message() {
            Some(MavMessage::COMMAND_LONG(c)) => Some(c),
            _ => None,
        };
        let dests = match decision {
            GcsDecision::Refused(verdict) => {
                let to_us = command.filter(|_| {
                    let own = (self.own_system(), self.own_component);
                    target.is_some_and(|(s, c)| c == own.1 && (s == own.0 || s == 0))
                });
                return self.refuse_at_gate(k, (sys, comp), id, verdict, to_us);
            }
            GcsDecision::OwnComponent => return,
            GcsDecision::Command(verdict) => {
                if let Some(c) = command {
                    self.command((sys, comp), c, verdict);
                }
                return;
            }
            GcsDecision::Forward { dests, refused_system_id } => {
                if refused_system_id {
                    self.refuse_system_id(k, (sys, comp), id);
                }
                dests
            }
        };
        for d in dests {
            if d == AUTOPILOT {
                if let Some(link) = self.vehicle.mavlink_link() {
                    if let Err(e) = link.send_raw(f.raw()) {
                        tracing::debug!(error = %e, "routed frame not written to the autopilot");
                    }
                }
            } else {
                self.send_to_endpoint(d, id, f.raw(), target);
            }
        }
    }

    /// An acting frame to the autopilot from a system id not allowed.
    fn refuse_system_id(&self, k: usize, from: (u8, u8), msg_id: u32) {
        let n = self.counters.refused_system_id.fetch_add(1, Ordering::Relaxed) + 1;
        if let Some(st) = self.endpoint_stats(k) {
            st.rx_refused_system_id.fetch_add(1, Ordering::Relaxed);
        }
        if self.first_refusal(k, from, "system id") {
            tracing::warn!(
                endpoint = k,
                system_id = from.0,
                component_id = from.1,
                msg_id,
                refused = n,
                "frame to the autopilot from a system id not in ground.allowed_system_ids refused (logged once per source; counted)"
            );
        }
    }

    /// A frame the gate drops (signing on): counted on its endpoint, logged
    /// once per source; a command to the bridge is also counted as one.
    fn refuse_at_gate(&self, k: usize, from: (u8, u8), msg_id: u32, verdict: Verdict, command: Option<&COMMAND_LONG_DATA>) {
        let (what, cause) = match verdict {
            Verdict::Valid => return,
            Verdict::Unsigned => ("unsigned", "unsigned"),
            Verdict::BadSignature => ("badly signed", "bad signature"),
            Verdict::Replayed => ("replayed", "replayed"),
        };
        if let Some(st) = self.endpoint_stats(k) {
            let c = match verdict {
                Verdict::Unsigned => &st.rx_unsigned,
                Verdict::BadSignature => &st.rx_bad_signature,
                _ => &st.rx_replayed,
            };
            c.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(c) = command {
            self.refuse_command(from, c.command, verdict);
        }
        if self.first_refusal(k, from, cause) {
            tracing::warn!(
                endpoint = k,
                system_id = from.0,
                component_id = from.1,
                msg_id,
                "{what} frame from a ground station dropped before routing (logged once per source; counted)"
            );
        }
    }

    /// Count and log a command to the bridge refused for its signature.
    fn refuse_command(&self, from: (u8, u8), command: MavCmd, verdict: Verdict) {
        let (counter, what) = match verdict {
            Verdict::Valid => return,
            Verdict::Unsigned => (&self.counters.refused_unsigned, "unsigned"),
            Verdict::BadSignature => (&self.counters.refused_bad_signature, "badly signed"),
            Verdict::Replayed => (&self.counters.refused_replay, "replayed"),
        };
        let n = counter.fetch_add(1, Ordering::Relaxed) + 1;
        // No ACK: an unauthenticated sender learns nothing, and a replay gets no echo.
        tracing::warn!(system_id = from.0, command = ?command, refused = n, "{what} command refused");
    }

    fn endpoint_refusals(&self) -> Vec<EndpointRefusals> {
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

    /// Who may command, then what the command does. `verdict`: the
    /// signature's, with signing on (with `ground.allow_unsigned` an
    /// unsigned command reaches here, and is refused).
    fn command(&self, from: (u8, u8), c: &COMMAND_LONG_DATA, verdict: Option<Verdict>) {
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
        if let Some(v) = verdict.filter(|v| *v != Verdict::Valid) {
            self.refuse_command(from, c.command, v);
            return;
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
                if c.param1 >= 1.5 {
                    for (i, r) in self.endpoint_refusals().iter().enumerate() {
                        self.statustext(
                            &format!(
                                "gcs{i} refused: unsigned {} badsig {} replay {} sysid {}",
                                r.unsigned, r.bad_signature, r.replayed, r.system_id
                            ),
                            MavSeverity::MAV_SEVERITY_INFO,
                        );
                    }
                } else if c.param1 >= 0.5 {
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
                    let (decision, trusted) = inner.decide(k, &f);
                    if trusted {
                        let (s, c) = f.source();
                        ep.learn_peer(s, c, from);
                    }
                    inner.route_from_gcs(k, f, decision);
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
        let (decision, trusted) = inner.decide(k, &frame);
        if trusted {
            if let Endpoint::Tcp(ep) = &inner.endpoints[k].0 {
                let (s, c) = frame.source();
                ep.learn_peer(s, c, client);
            }
        }
        inner.route_from_gcs(k, frame, decision);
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

    fn stats(&self) -> &EndpointStats {
        match self {
            Endpoint::Udp(e) => &e.stats,
            Endpoint::Tcp(e) => e.stats(),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::mavlink::command_long;

    const KEY: [u8; 32] = [3u8; 32];
    const BRIDGE: (u8, u8) = (1, 191);

    fn frame(sys: u8, msg: &MavMessage, signed: bool) -> AnyFrame {
        let mut raw = encode(
            MavlinkVersion::V2,
            MavHeader {
                system_id: sys as _,
                component_id: 190,
                sequence: 0,
            },
            msg,
        );
        if signed {
            // Each frame a later timestamp (10 us apart), as a signing ground station sends.
            static T: AtomicU64 = AtomicU64::new(1_700_000_000_000_000);
            Signer::new(KEY, 1).sign(&mut raw, T.fetch_add(10, Ordering::Relaxed));
        }
        let mut d = FrameDecoder::new();
        let mut out = Vec::new();
        decode_datagram(&mut d, &raw, &mut out);
        AnyFrame::Known(out.remove(0))
    }

    fn param_set(sys: u8, signed: bool) -> AnyFrame {
        let p = PARAM_SET_DATA {
            target_system: 1,
            target_component: 1,
            param_value: 1.0,
            ..Default::default()
        };
        frame(sys, &MavMessage::PARAM_SET(p), signed)
    }

    fn router(signing: bool) -> GcsRouter {
        let mut r = GcsRouter::new(signing.then(|| Guard::new(KEY, false)), vec![255], 2);
        r.from_autopilot((1, 1), None, Instant::now());
        r
    }

    #[test]
    fn with_signing_only_valid_frames_are_routed_and_unlisted_ids_do_not_act() {
        let now = Instant::now();
        let mut r = router(true);
        assert_eq!(
            r.from_gcs(0, &param_set(255, false), BRIDGE, now),
            (GcsDecision::Refused(Verdict::Unsigned), false)
        );
        let (d, trusted) = r.from_gcs(0, &param_set(255, true), BRIDGE, now);
        assert!(trusted);
        assert_eq!(
            d,
            GcsDecision::Forward {
                dests: vec![AUTOPILOT],
                refused_system_id: false
            }
        );
        // Signed, but a system id not allowed: held back from the autopilot.
        let (d, _) = r.from_gcs(1, &param_set(77, true), BRIDGE, now);
        assert_eq!(
            d,
            GcsDecision::Forward {
                dests: vec![],
                refused_system_id: true
            }
        );
        // A command to the bridge carries its verdict.
        let cmd = command_long(CMD_STATUS, [0.0; 7], BRIDGE, 0);
        assert_eq!(
            r.from_gcs(0, &frame(255, &cmd, true), BRIDGE, now).0,
            GcsDecision::Command(Some(Verdict::Valid))
        );
        // An id our dialect does not know: a broadcast, to the autopilot and the other endpoint.
        let mut raw = vec![0xFD, 3, 0, 0, 0, 255, 190, 176, 0, 0, 1, 1, 7, 0, 0];
        Signer::new(KEY, 1).sign(&mut raw, 1_800_000_000_000_000);
        let unknown = AnyFrame::Unknown(RawFrame {
            header: MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: 0,
            },
            version: MavlinkVersion::V2,
            msg_id: 176,
            raw,
        });
        assert_eq!(
            r.from_gcs(0, &unknown, BRIDGE, now).0,
            GcsDecision::Forward {
                dests: vec![AUTOPILOT, 2],
                refused_system_id: false
            }
        );
    }

    #[test]
    fn without_signing_everything_is_routed_as_before() {
        let now = Instant::now();
        let mut r = router(false);
        assert_eq!(
            r.from_gcs(0, &param_set(255, false), BRIDGE, now),
            (
                GcsDecision::Forward {
                    dests: vec![AUTOPILOT],
                    refused_system_id: false
                },
                true
            )
        );
        let cmd = command_long(CMD_STATUS, [0.0; 7], (0, 191), 0);
        assert_eq!(r.from_gcs(0, &frame(255, &cmd, false), BRIDGE, now).0, GcsDecision::Command(None));
    }
}
