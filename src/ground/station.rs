//! The running ground-station side: the endpoints opened, the parts wired
//! (outbox, refusals, commands, forwarding, telemetry) and their tasks
//! started; what the runtime asks of it while flights come and go.

use super::commands::{Commands, StartRequest, CMD_START};
use super::counters::{CommandCounters, CommandCounts, EndpointRefusals};
use super::endpoints::{Endpoints, TcpFrames};
use super::flight::FlightSlot;
use super::forward::{fanout_loop, observe_autopilot, tcp_receive_loop, udp_receive_loop, Forwarder};
use super::outbox::{Identity, Outbox};
use super::refusals::Refusals;
use super::router::GcsRouter;
use super::signing::{Guard, Signer};
use super::telemetry::{heartbeat_loop, telemetry_loop};
use super::GcsError;
use crate::backend::{FrameTap, Vehicle};
use crate::config::ground::GroundConfig;
use crate::log::tlog::unix_micros_now;
use crate::mission::control::FlightControlHandle;
use crate::mission::{CatalogueEntry, Progress};
use ::mavlink::dialects::common::*;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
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

/// Who the bridge is and what it offers, for [`GroundStation::start`].
pub struct StationSetup {
    /// The bridge's component id on the ground-station links.
    pub own_component: u8,
    /// Our system id until the autopilot is heard.
    pub fallback_system: u8,
    /// The missions a start command may name, by index.
    pub missions: Vec<CatalogueEntry>,
    /// Where the save command writes `xi-saved.json`.
    pub out_root: PathBuf,
}

/// The running ground-station side; dropping it stops its tasks.
pub struct GroundStation {
    endpoints: Arc<Endpoints>,
    outbox: Arc<Outbox>,
    flight: Arc<FlightSlot>,
    counters: Arc<CommandCounters>,
    missions: Arc<Vec<CatalogueEntry>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Drop for GroundStation {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// The signing side of `cfg`: our signer and the gate, with signing on.
fn signing(cfg: &GroundConfig) -> Result<(Option<Signer>, Option<Guard>), GcsError> {
    let Some(path) = &cfg.signing_key_file else {
        return Ok((None, None));
    };
    let key = super::signing::read_key(path)?;
    if super::signing::clock_timestamp(unix_micros_now()).is_none() {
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
    Ok((
        Some(Signer::new(key, cfg.signing_link_id)),
        Some(Guard::new(key, cfg.allow_unsigned)),
    ))
}

impl GroundStation {
    /// Open the endpoints and start routing, commands and telemetry; the
    /// autopilot is reached only through the vehicle's raw frames. Start
    /// requests arrive on the returned receiver.
    pub async fn start(
        cfg: GroundConfig,
        setup: StationSetup,
        vehicle: &dyn Vehicle,
        progress: watch::Receiver<Option<Progress>>,
    ) -> Result<(GroundStation, mpsc::UnboundedReceiver<StartRequest>), GcsError> {
        let port = vehicle.raw_frames().ok_or(GcsError::NotMavlink)?;
        let (endpoints, tcp_frames) = Endpoints::open(&cfg).await?;
        let endpoints = Arc::new(endpoints);
        let (signer, guard) = signing(&cfg)?;
        let router = Arc::new(Mutex::new(GcsRouter::new(guard, cfg.allowed_system_ids.clone(), endpoints.len())));
        let identity = Identity {
            port: port.clone(),
            fallback_system: setup.fallback_system,
            own_component: setup.own_component,
        };
        let outbox = Arc::new(Outbox::new(identity, endpoints.clone(), router.clone(), signer));
        let counters = Arc::new(CommandCounters::default());
        let refusals = Arc::new(Refusals::new(counters.clone(), endpoints.clone(), outbox.clone()));
        let flight = Arc::new(FlightSlot::default());
        let missions = Arc::new(setup.missions);
        let (requests, rx) = mpsc::unbounded_channel();
        let commands = Arc::new(Commands {
            outbox: outbox.clone(),
            refusals: refusals.clone(),
            counters: counters.clone(),
            endpoints: endpoints.clone(),
            flight: flight.clone(),
            missions: missions.clone(),
            requests,
            out_root: setup.out_root,
            allowed_system_ids: cfg.allowed_system_ids.clone(),
        });
        let forwarder = Arc::new(Forwarder {
            router,
            port,
            endpoints: endpoints.clone(),
            outbox: outbox.clone(),
            refusals,
            commands,
            counters: counters.clone(),
        });
        let station = GroundStation {
            endpoints,
            outbox,
            flight,
            counters,
            missions,
            tasks: Vec::new(),
        };
        Ok((station.spawn(&cfg, forwarder, tcp_frames, progress), rx))
    }

    /// Start the tasks: fan-out, one receive loop per endpoint, heartbeat, telemetry.
    fn spawn(
        mut self,
        cfg: &GroundConfig,
        forwarder: Arc<Forwarder>,
        tcp_frames: Vec<TcpFrames>,
        progress: watch::Receiver<Option<Progress>>,
    ) -> GroundStation {
        let fanout = observe_autopilot(&forwarder, cfg.fanout_queue);
        for k in 0..self.endpoints.len() {
            if let Some(ep) = self.endpoints.udp(k) {
                self.tasks.push(tokio::spawn(udp_receive_loop(forwarder.clone(), k, ep.clone())));
            }
        }
        for tcp in tcp_frames {
            self.tasks.push(tokio::spawn(tcp_receive_loop(forwarder.clone(), tcp)));
        }
        self.tasks.push(tokio::spawn(fanout_loop(forwarder, fanout)));
        self.tasks
            .push(tokio::spawn(heartbeat_loop(self.outbox.clone(), self.flight.clone())));
        if cfg.telemetry_hz > 0.0 {
            self.tasks.push(tokio::spawn(telemetry_loop(
                self.outbox.clone(),
                self.flight.clone(),
                progress,
                cfg.telemetry_hz,
                crate::clock::now(),
            )));
        }
        self
    }

    /// Local addresses of the endpoints (for `udpin:...:0`).
    pub fn local_addrs(&self) -> Vec<Option<std::net::SocketAddr>> {
        self.endpoints.local_addrs()
    }

    pub fn missions(&self) -> &[CatalogueEntry] {
        &self.missions
    }

    pub fn counts(&self) -> CommandCounts {
        self.counters.snapshot()
    }

    /// Refusals before routing, per endpoint (in `[[gcs]]` order).
    pub fn endpoint_refusals(&self) -> Vec<EndpointRefusals> {
        self.endpoints.refusals()
    }

    /// A STATUSTEXT to every ground station.
    pub fn say(&self, text: &str, severity: MavSeverity) {
        self.outbox.statustext(text, severity);
    }

    /// A flight of `name` has started, answering the start from `starter`.
    pub fn flight_started(&self, name: &str, starter: (u8, u8), handle: FlightControlHandle) {
        self.flight.started(name, starter, handle);
    }

    /// The flight ended: the final ACK to its starter and the result.
    pub fn flight_ended(&self, completed: bool, result: &str, xi: Option<[f64; 8]>) {
        let starter = self.flight.ended(xi);
        let severity = if completed {
            MavSeverity::MAV_SEVERITY_INFO
        } else {
            MavSeverity::MAV_SEVERITY_WARNING
        };
        self.outbox.statustext(result, severity);
        if let Some(starter) = starter.filter(|s| s.0 != 0) {
            let r = if completed {
                MavResult::MAV_RESULT_ACCEPTED
            } else {
                MavResult::MAV_RESULT_FAILED
            };
            self.outbox.ack(CMD_START, r, 100, starter);
        }
    }
}
