//! The SITL's I/O: UDP endpoints, the real-time physics tick and the fault
//! layer around the pure [`Vehicle`]. The only module with sockets and a clock.
//!
//! One tokio task owns everything: a fixed-rate interval steps the physics
//! (catching up with whole steps when the task was late), sends the streams
//! that are due, and releases delayed datagrams; received datagrams are
//! decoded and handled at once (or queued when uplink faults delay them).

use super::telemetry::{Scheduler, ARDUPILOT_DEFAULTS, PX4_NORMAL_DEFAULTS, PX4_ONBOARD_DEFAULTS};
use super::vehicle::{Vehicle, VehicleStats, AUTOPILOT_COMPONENT};
use crate::codec::mavlink::{decode_datagram, encode_into, encode_unknown_command_ack, DecodeStats, Frame, FrameDecoder};
use crate::core::model::{VehicleState, Xi};
use crate::sitl::faults::{Direction, LinkFaultStats, LinkFaults};
use crate::sitl::{AutopilotKind, SitlError, SitlOptions};
use mavlink::dialects::common::{MavMessage, MavResult};
use mavlink::{MavHeader, MavlinkVersion};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, oneshot};
use tokio::time::{Instant, MissedTickBehavior};

/// Largest datagram the SITL sends (several messages packed, as PX4 does).
const MAX_DATAGRAM: usize = 1200;
/// At most this many physics steps to catch up after a stall; beyond, time slips.
const MAX_CATCH_UP: u32 = 50;
/// A latched client silent this long gives way to a new one (s).
const PEER_STALE_S: f64 = 5.0;

/// Counters of one SITL instance.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SitlStats {
    pub sim_time_s: f64,
    pub physics_steps: u64,
    /// Ticks that needed more than one step (the task ran late).
    pub late_ticks: u64,
    /// Simulated time dropped after stalls longer than the catch-up limit (s).
    pub slipped_s: f64,
    pub datagrams_in: u64,
    pub datagrams_out: u64,
    pub recv_errors: u64,
    pub send_errors: u64,
    pub decode: DecodeStats,
    pub vehicle: VehicleStats,
    pub uplink_faults: LinkFaultStats,
    pub downlink_faults: LinkFaultStats,
}

impl SitlStats {
    /// Input refused for any reason: undecodable bytes, wrong target ids,
    /// bad setpoints (NaN, unsupported frame).
    pub fn rejected_input(&self) -> u64 {
        self.decode.rejected() + self.vehicle.wrong_target + self.vehicle.setpoints_invalid + self.vehicle.setpoints_bad_frame
    }
}

#[derive(Debug, Clone)]
struct Snapshot {
    truth: VehicleState,
    xi: Xi,
    mode: &'static str,
    armed: bool,
    stats: SitlStats,
}

enum Control {
    SetMode(String, oneshot::Sender<bool>),
    /// The estimator steps its position (ENU, m) and counts a reset.
    ShiftEstimate([f64; 3]),
    /// The GNSS fix is lost (`true`) or back.
    GnssLost(bool),
    Shutdown,
}

/// A running SITL vehicle.
pub struct SitlHandle {
    api_local: SocketAddr,
    gcs_local: Option<SocketAddr>,
    shared: Arc<Mutex<Snapshot>>,
    control: mpsc::Sender<Control>,
    task: tokio::task::JoinHandle<()>,
}

impl SitlHandle {
    pub fn api_local_addr(&self) -> SocketAddr {
        self.api_local
    }

    pub fn gcs_local_addr(&self) -> Option<SocketAddr> {
        self.gcs_local
    }

    fn snapshot(&self) -> Snapshot {
        match self.shared.lock() {
            Ok(s) => s.clone(),
            // A panic in the task poisons the lock; the data is still the last written.
            Err(p) => p.into_inner().clone(),
        }
    }

    /// xi of the plant's current gains.
    pub fn true_xi(&self) -> Xi {
        self.snapshot().xi
    }

    /// True state in the paper frame.
    pub fn truth(&self) -> VehicleState {
        self.snapshot().truth
    }

    /// Flight mode name, e.g. "OFFBOARD", "AUTO.LOITER", "GUIDED".
    pub fn flight_mode(&self) -> String {
        self.snapshot().mode.to_string()
    }

    pub fn armed(&self) -> bool {
        self.snapshot().armed
    }

    pub fn stats(&self) -> SitlStats {
        self.snapshot().stats
    }

    /// Switch mode as a pilot or ground station would (same rules as
    /// DO_SET_MODE); returns whether the vehicle accepted.
    pub async fn set_mode_external(&self, mode: &str) -> bool {
        let (tx, rx) = oneshot::channel();
        if self.control.send(Control::SetMode(mode.to_string(), tx)).await.is_err() {
            return false;
        }
        rx.await.unwrap_or(false)
    }

    /// The vehicle's estimate steps by `delta` (ENU, m) without the vehicle
    /// moving, as an estimator reset or a GNSS jump does.
    pub async fn shift_estimate(&self, delta: [f64; 3]) {
        let _ = self.control.send(Control::ShiftEstimate(delta)).await;
    }

    /// The GNSS fix is lost (`true`) or back; lost for a second in the
    /// external-control mode, the vehicle's failsafe lands it.
    pub async fn set_gnss_lost(&self, lost: bool) {
        let _ = self.control.send(Control::GnssLost(lost)).await;
    }

    /// Stop the vehicle and wait for its task.
    pub async fn shutdown(self) {
        let _ = self.control.send(Control::Shutdown).await;
        if let Err(e) = self.task.await {
            tracing::warn!(%e, "SITL task ended abnormally");
        }
    }
}

/// One MAVLink endpoint of the vehicle.
struct Link {
    name: &'static str,
    target: Option<SocketAddr>,
    peer: Option<(SocketAddr, f64)>,
    decoder: FrameDecoder,
    sched: Scheduler,
    seq: u8,
    up: LinkFaults,
    down: LinkFaults,
    /// Encoded messages waiting for this tick's datagram.
    pending: Vec<u8>,
    /// What the peers spoke: a link answers in MAVLink 1 only to a peer that
    /// never sent MAVLink 2 (PX4's MAV_PROTO_VER = 0 behaviour).
    heard_v1: bool,
    heard_v2: bool,
}

impl Link {
    fn new(index: usize, target: Option<SocketAddr>, opts: &SitlOptions) -> Link {
        let gcs = index == 1;
        Link {
            name: if gcs { "gcs" } else { "api" },
            target: target.filter(|a| a.port() != 0),
            peer: None,
            decoder: FrameDecoder::new(),
            // PX4 runs the API instance in onboard mode, the GCS one in normal mode.
            sched: Scheduler::new(match (opts.flavour, gcs) {
                (AutopilotKind::Px4, false) => PX4_ONBOARD_DEFAULTS,
                (AutopilotKind::Px4, true) => PX4_NORMAL_DEFAULTS,
                (AutopilotKind::ArduPilot, _) => ARDUPILOT_DEFAULTS,
            }),
            seq: 0,
            up: LinkFaults::for_stream(&opts.faults, Direction::Uplink, index as u64),
            down: LinkFaults::for_stream(&opts.faults, Direction::Downlink, index as u64),
            pending: Vec::with_capacity(MAX_DATAGRAM),
            heard_v1: false,
            heard_v2: false,
        }
    }

    fn version(&self) -> MavlinkVersion {
        if self.heard_v1 && !self.heard_v2 {
            MavlinkVersion::V1
        } else {
            MavlinkVersion::V2
        }
    }

    fn destinations(&self) -> impl Iterator<Item = SocketAddr> + '_ {
        let peer = self.peer.map(|(a, _)| a);
        self.target.into_iter().chain(peer.filter(|p| Some(*p) != self.target))
    }

    fn note_sender(&mut self, from: SocketAddr, t: f64) {
        match &mut self.peer {
            Some((addr, seen)) if *addr == from => *seen = t,
            // PX4 latches the first client; a silent one gives way.
            Some((_, seen)) if t - *seen < PEER_STALE_S => {}
            _ => {
                tracing::debug!(link = self.name, %from, "client latched");
                self.peer = Some((from, t));
            }
        }
    }
}

struct Core {
    vehicle: Vehicle,
    links: Vec<Link>,
    sysid: u8,
    stats: SitlStats,
    scratch: Vec<u8>,
    frames: Vec<Frame>,
    replies: Vec<MavMessage>,
    ids: Vec<u32>,
    datagrams: Vec<Vec<u8>>,
    /// Datagrams ready to go out: (link index, bytes).
    outbox: Vec<(usize, Vec<u8>)>,
}

impl Core {
    fn header(&mut self, link: usize) -> MavHeader {
        let l = &mut self.links[link];
        let h = MavHeader {
            system_id: self.sysid as _,
            component_id: AUTOPILOT_COMPONENT,
            sequence: l.seq,
        };
        l.seq = l.seq.wrapping_add(1);
        h
    }

    /// Queue `msg` on `link`, packing messages into datagrams.
    fn queue(&mut self, link: usize, msg: &MavMessage, t: f64) {
        let version = self.links[link].version();
        if version == MavlinkVersion::V1 && mavlink::Message::message_id(msg) > 255 {
            // MAVLink 1 has no room for the id (ODOMETRY): PX4 skips such streams too.
            return;
        }
        let h = self.header(link);
        encode_into(version, h, msg, &mut self.scratch);
        self.queue_scratch(link, t);
    }

    /// Append the frame in `scratch` to the link's datagram being built.
    fn queue_scratch(&mut self, link: usize, t: f64) {
        let l = &mut self.links[link];
        if l.pending.len() + self.scratch.len() > MAX_DATAGRAM {
            let d = std::mem::take(&mut l.pending);
            l.down.push(t, d);
        }
        l.pending.extend_from_slice(&self.scratch);
    }

    /// Close this tick's datagram of every link and collect what is due.
    fn flush(&mut self, t: f64) {
        for (i, l) in self.links.iter_mut().enumerate() {
            if !l.pending.is_empty() {
                let d = std::mem::replace(&mut l.pending, Vec::with_capacity(MAX_DATAGRAM));
                l.down.push(t, d);
            }
            self.datagrams.clear();
            l.down.due(t, &mut self.datagrams);
            for d in self.datagrams.drain(..) {
                self.outbox.push((i, d));
            }
        }
    }

    fn on_datagram(&mut self, link: usize, from: SocketAddr, bytes: Vec<u8>, t: f64) {
        self.stats.datagrams_in += 1;
        let l = &mut self.links[link];
        if l.up.is_transparent() {
            self.datagrams.clear();
            self.datagrams.push(bytes);
        } else {
            l.up.push(t, bytes);
            return;
        }
        let ds = std::mem::take(&mut self.datagrams);
        for d in &ds {
            self.handle_datagram(link, from, d, t);
        }
        self.datagrams = ds;
    }

    /// Datagrams the uplink fault layer releases now.
    fn release_uplink(&mut self, t: f64, from_of: &[Option<SocketAddr>]) {
        for (link, from) in from_of.iter().enumerate().take(self.links.len()) {
            let mut ds = Vec::new();
            self.links[link].up.due(t, &mut ds);
            let Some(from) = *from else { continue };
            for d in &ds {
                self.handle_datagram(link, from, d, t);
            }
        }
    }

    /// A command id outside the dialect gets COMMAND_ACK UNSUPPORTED, as PX4
    /// and ArduPilot answer commands they do not implement.
    fn answer_unknown_commands(&mut self, link: usize, t: f64) {
        let mut unknown = Vec::new();
        self.links[link].decoder.take_unknown_commands(&mut unknown);
        for cmd in unknown {
            if cmd.target_system != 0 && cmd.target_system != self.sysid {
                continue;
            }
            tracing::debug!(command = cmd.command, "unknown command id: UNSUPPORTED");
            let h = self.header(link);
            encode_unknown_command_ack(h, &cmd, MavResult::MAV_RESULT_UNSUPPORTED as u8, &mut self.scratch);
            self.queue_scratch(link, t);
        }
    }

    fn handle_datagram(&mut self, link: usize, from: SocketAddr, bytes: &[u8], t: f64) {
        let before = self.links[link].decoder.stats();
        self.frames.clear();
        decode_datagram(&mut self.links[link].decoder, bytes, &mut self.frames);
        self.answer_unknown_commands(link, t);
        let after = self.links[link].decoder.stats();
        if after.rejected() > before.rejected() {
            tracing::debug!(
                link = self.links[link].name,
                %from,
                rejected = after.rejected() - before.rejected(),
                "undecodable input ignored"
            );
        }
        if self.frames.is_empty() {
            return;
        }
        self.links[link].note_sender(from, t);
        for f in &self.frames {
            match f.version {
                MavlinkVersion::V1 => self.links[link].heard_v1 = true,
                MavlinkVersion::V2 => self.links[link].heard_v2 = true,
            }
        }
        let frames = std::mem::take(&mut self.frames);
        for f in &frames {
            self.replies.clear();
            let Link { sched, .. } = &mut self.links[link];
            self.vehicle.handle(t, sched, &f.header, &f.message, &mut self.replies);
            let replies = std::mem::take(&mut self.replies);
            for r in &replies {
                self.queue(link, r, t);
            }
            self.replies = replies;
        }
        self.frames = frames;
        // Replies go out now rather than at the next tick.
        self.flush(t);
    }

    fn telemetry(&mut self, t: f64) {
        self.replies.clear();
        self.vehicle.take_events(&mut self.replies);
        let events = std::mem::take(&mut self.replies);
        for link in 0..self.links.len() {
            for e in &events {
                self.queue(link, e, t);
            }
            self.ids.clear();
            let mut ids = std::mem::take(&mut self.ids);
            self.links[link].sched.due(t, &mut ids);
            for id in &ids {
                if let Some(m) = self.vehicle.message(t, *id) {
                    self.queue(link, &m, t);
                }
            }
            self.ids = ids;
        }
        self.replies = events;
        self.flush(t);
    }

    fn snapshot(&self) -> Snapshot {
        let mut stats = self.stats;
        stats.vehicle = self.vehicle.stats();
        stats.decode = DecodeStats::default();
        stats.uplink_faults = LinkFaultStats::default();
        stats.downlink_faults = LinkFaultStats::default();
        for l in &self.links {
            let d = l.decoder.stats();
            stats.decode.frames += d.frames;
            stats.decode.garbage_bytes += d.garbage_bytes;
            stats.decode.bad_crc += d.bad_crc;
            stats.decode.unknown_message += d.unknown_message;
            stats.decode.bad_payload += d.bad_payload;
            add_fault_stats(&mut stats.uplink_faults, l.up.stats());
            add_fault_stats(&mut stats.downlink_faults, l.down.stats());
        }
        Snapshot {
            truth: self.vehicle.truth(),
            xi: self.vehicle.true_xi(),
            mode: self.vehicle.mode_name(),
            armed: self.vehicle.armed(),
            stats,
        }
    }
}

fn add_fault_stats(a: &mut LinkFaultStats, b: LinkFaultStats) {
    a.passed += b.passed;
    a.dropped += b.dropped;
    a.blacked_out += b.blacked_out;
    a.duplicated += b.duplicated;
    a.reordered += b.reordered;
    a.corrupted += b.corrupted;
}

async fn bind(addr: SocketAddr) -> Result<UdpSocket, SitlError> {
    UdpSocket::bind(addr).await.map_err(|source| SitlError::Bind { addr, source })
}

/// Start a SITL vehicle (inside a tokio runtime).
pub async fn spawn(opts: SitlOptions) -> Result<SitlHandle, SitlError> {
    if !(opts.physics_hz.is_finite() && (50.0..=2000.0).contains(&opts.physics_hz)) {
        return Err(SitlError::Option {
            key: "physics_hz",
            value: opts.physics_hz.to_string(),
            reason: "must be in [50, 2000] Hz",
        });
    }
    if opts.system_id == 0 {
        return Err(SitlError::Option {
            key: "system_id",
            value: "0".into(),
            reason: "0 is the broadcast id",
        });
    }
    if let Err(e) = opts.faults.validate() {
        return Err(SitlError::Option {
            key: "faults",
            value: format!("{} = {}", e.key, e.value),
            reason: "invalid fault configuration",
        });
    }
    let api = bind(opts.api_bind).await?;
    let api_local = api.local_addr().map_err(|source| SitlError::Bind {
        addr: opts.api_bind,
        source,
    })?;
    let gcs = match opts.gcs_bind {
        Some(a) => Some(bind(a).await?),
        None => None,
    };
    let gcs_local = match &gcs {
        Some(s) => Some(s.local_addr().map_err(|source| SitlError::Bind {
            addr: opts.gcs_bind.unwrap_or(api_local),
            source,
        })?),
        None => None,
    };
    let mut plant = opts.profile.plant.clone();
    if let Some(w) = opts.faults.plant.wind {
        plant.wind = w;
    }
    if let Some(s) = opts.faults.plant.param_step {
        plant.param_step = Some(s);
    }
    let mut vehicle = Vehicle::new(opts.flavour, plant, opts.profile.command, opts.system_id);
    if let Err(e) = vehicle.apply_faults(&opts.faults.vehicle) {
        return Err(SitlError::Option {
            key: "faults.vehicle.params",
            value: e.to_string(),
            reason: "not a parameter of this autopilot flavour, or out of its range",
        });
    }
    let mut links = vec![Link::new(0, Some(opts.api_target), &opts)];
    if gcs.is_some() {
        links.push(Link::new(1, opts.gcs_target, &opts));
    }
    let core = Core {
        vehicle,
        links,
        sysid: opts.system_id,
        stats: SitlStats::default(),
        scratch: Vec::with_capacity(300),
        frames: Vec::new(),
        replies: Vec::new(),
        ids: Vec::new(),
        datagrams: Vec::new(),
        outbox: Vec::new(),
    };
    let shared = Arc::new(Mutex::new(core.snapshot()));
    let (control, rx) = mpsc::channel(8);
    tracing::info!(
        flavour = ?opts.flavour,
        api = %api_local,
        api_target = %opts.api_target,
        gcs = ?gcs_local,
        "SITL vehicle up"
    );
    let task = tokio::spawn(run(core, api, gcs, opts.physics_hz, shared.clone(), rx));
    Ok(SitlHandle {
        api_local,
        gcs_local,
        shared,
        control,
        task,
    })
}

async fn recv_opt(sock: Option<&UdpSocket>, buf: &mut [u8]) -> std::io::Result<(usize, SocketAddr)> {
    match sock {
        Some(s) => s.recv_from(buf).await,
        None => std::future::pending().await,
    }
}

fn send_all(core: &mut Core, sockets: [Option<&UdpSocket>; 2]) {
    for (link, d) in core.outbox.drain(..) {
        let Some(sock) = sockets.get(link).copied().flatten() else {
            continue;
        };
        for dest in core.links[link].destinations() {
            match sock.try_send_to(&d, dest) {
                Ok(_) => core.stats.datagrams_out += 1,
                Err(e) => {
                    core.stats.send_errors += 1;
                    tracing::debug!(link = core.links[link].name, %dest, %e, "send failed");
                }
            }
        }
    }
}

fn publish(core: &Core, shared: &Mutex<Snapshot>) {
    crate::sitl::store(shared, core.snapshot());
}

async fn run(
    mut core: Core,
    api: UdpSocket,
    gcs: Option<UdpSocket>,
    physics_hz: f64,
    shared: Arc<Mutex<Snapshot>>,
    mut control: mpsc::Receiver<Control>,
) {
    let dt = 1.0 / physics_hz;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(dt));
    tick.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let start = Instant::now();
    let mut sim_t = 0.0f64;
    let mut slipped = 0.0f64;
    let mut buf_api = vec![0u8; 65_536];
    let mut buf_gcs = vec![0u8; 65_536];
    // Last sender per link, to attribute datagrams the uplink faults delayed.
    let mut last_from: [Option<SocketAddr>; 2] = [None, None];
    core.telemetry(0.0);
    send_all(&mut core, [Some(&api), gcs.as_ref()]);
    loop {
        tokio::select! {
            _ = tick.tick() => {
                let now = start.elapsed().as_secs_f64() - slipped;
                let mut n = 0;
                while sim_t + dt <= now + 1e-9 && n < MAX_CATCH_UP {
                    sim_t += dt;
                    core.vehicle.step(sim_t, dt);
                    n += 1;
                }
                core.stats.physics_steps += n as u64;
                if n > 1 {
                    core.stats.late_ticks += 1;
                }
                if n == MAX_CATCH_UP && now - sim_t > dt {
                    // Stalled for longer than we catch up: let real time move on.
                    slipped += now - sim_t;
                    core.stats.slipped_s = slipped;
                }
                core.stats.sim_time_s = sim_t;
                core.release_uplink(sim_t, &last_from[..core.links.len()]);
                core.telemetry(sim_t);
                send_all(&mut core, [Some(&api), gcs.as_ref()]);
                publish(&core, &shared);
            }
            r = api.recv_from(&mut buf_api) => match r {
                Ok((n, from)) => {
                    last_from[0] = Some(from);
                    core.on_datagram(0, from, buf_api[..n].to_vec(), sim_t);
                    send_all(&mut core, [Some(&api), gcs.as_ref()]);
                    // An ACKed command shows in the handle at once.
                    publish(&core, &shared);
                }
                Err(e) => {
                    core.stats.recv_errors += 1;
                    tracing::debug!(%e, "api receive error");
                }
            },
            r = recv_opt(gcs.as_ref(), &mut buf_gcs) => match r {
                Ok((n, from)) => {
                    last_from[1] = Some(from);
                    core.on_datagram(1, from, buf_gcs[..n].to_vec(), sim_t);
                    send_all(&mut core, [Some(&api), gcs.as_ref()]);
                    publish(&core, &shared);
                }
                Err(e) => {
                    core.stats.recv_errors += 1;
                    tracing::debug!(%e, "gcs receive error");
                }
            },
            c = control.recv() => match c {
                Some(Control::SetMode(name, reply)) => {
                    let r = core.vehicle.request_mode_by_name(sim_t, &name);
                    let ok = r == mavlink::dialects::common::MavResult::MAV_RESULT_ACCEPTED;
                    if !ok {
                        tracing::info!(mode = %name, ?r, "external mode change refused");
                    }
                    publish(&core, &shared);
                    let _ = reply.send(ok);
                }
                Some(Control::ShiftEstimate(delta)) => core.vehicle.shift_estimate(delta),
                Some(Control::GnssLost(lost)) => core.vehicle.set_gnss_lost(sim_t, lost),
                Some(Control::Shutdown) | None => break,
            },
        }
    }
    tracing::info!(sim_t, "SITL vehicle down");
}
