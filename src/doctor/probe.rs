//! The doctor's MAVLink session: connect as the bridge would, ask what a
//! preflight check needs (parameters, AUTOPILOT_VERSION, stream rates,
//! TIMESYNC, pre-arm checks, the EKF origin), listen, and never arm or
//! change a mode.

use crate::codec::mavlink::param_name;
use crate::codec::mavlink::{command_long, encode, Frame};
use crate::config::companion::{AutopilotKind, CompanionConfig};
use crate::link::{Handled, Link, LinkCounters, LinkError, LinkTx};
use ::mavlink::dialects::common::*;
use ::mavlink::{MavHeader, MavlinkVersion};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// LOCAL_POSITION_NED, ATTITUDE, GPS_GLOBAL_ORIGIN, AUTOPILOT_VERSION.
const LOCAL_POSITION_NED_ID: u32 = 32;
const ATTITUDE_ID: u32 = 30;
const GPS_GLOBAL_ORIGIN_ID: u32 = 49;
const AUTOPILOT_VERSION_ID: u32 = 148;

/// How long the probe waits and listens.
#[derive(Debug, Clone)]
pub struct ProbeOptions {
    /// How long to wait for the autopilot's first HEARTBEAT.
    pub heartbeat_timeout: Duration,
    /// How long streams are measured after they were requested.
    pub window: Duration,
    /// PX4: the MAVLink instance of the companion's link (`MAV_<n>_MODE`).
    pub mav_instance: u8,
    /// ArduPilot without GPS: send SET_GPS_GLOBAL_ORIGIN here (lat, lon deg; alt m).
    pub set_origin: Option<[f64; 3]>,
}

impl Default for ProbeOptions {
    fn default() -> ProbeOptions {
        ProbeOptions {
            heartbeat_timeout: Duration::from_secs(5),
            window: Duration::from_secs(2),
            mav_instance: 1,
            set_origin: None,
        }
    }
}

/// A sender of HEARTBEATs heard on the link.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Peer {
    pub system_id: u8,
    pub component_id: u8,
    pub mav_type: String,
    pub autopilot: String,
    pub is_autopilot: bool,
    pub is_gcs: bool,
}

/// What a stream request got: the ACK and the rate measured after it.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamResult {
    pub message_id: u32,
    pub name: &'static str,
    pub requested_hz: f64,
    /// `None`: no ACK.
    pub ack: Option<String>,
    pub measured_hz: f64,
}

/// Everything the probe saw.
#[derive(Debug, Clone, Default)]
pub struct Observation {
    pub link: LinkCounters,
    pub elapsed_s: f64,
    pub frames_v1: u64,
    pub frames_v2: u64,
    /// The autopilot (first HEARTBEAT of a component 1 with an autopilot type).
    pub autopilot: Option<Peer>,
    pub kind: Option<AutopilotKind>,
    /// Every HEARTBEAT sender, the autopilot included.
    pub peers: Vec<Peer>,
    /// Senders of TIMESYNC requests other than us and the autopilot.
    pub timesync_peers: Vec<(u8, u8)>,
    pub rtt_ms: Vec<f64>,
    pub timesync_sent: u32,
    pub firmware: Option<u32>,
    pub params: BTreeMap<String, f64>,
    pub missing_params: Vec<String>,
    pub streams: Vec<StreamResult>,
    /// The simulator's ground-truth stream (`doctor::truth`), asked for at
    /// the local position's rate.
    pub truth: Option<StreamResult>,
    pub local_positions: u64,
    /// ArduPilot: GPS_GLOBAL_ORIGIN heard.
    pub origin_known: bool,
    /// SET_GPS_GLOBAL_ORIGIN sent (`--set-origin`).
    pub origin_sent: bool,
    /// Every STATUSTEXT: (severity name, text).
    pub statustexts: Vec<(String, String)>,
    /// PX4's error-level events (EVENT, id 410) in words, oldest first, each once.
    pub events: Vec<String>,
    /// SYS_STATUS's pre-arm check bit: None until a SYS_STATUS that
    /// reports it; then whether the checks pass (the newest one).
    pub prearm_ok: Option<bool>,
    pub acks: BTreeMap<u32, String>,
    pub mav_instance: u8,
}

#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    #[error(transparent)]
    Link(#[from] LinkError),
}

struct Session {
    link: Link,
    tx: LinkTx,
    rx: mpsc::UnboundedReceiver<(Frame, Instant)>,
    obs: Observation,
    sysid: u8,
    own_comp: u8,
    ap_comp: u8,
    seq: u8,
    t0: Instant,
    /// TIMESYNC ts1 values we sent (ns since t0).
    timesync_out: Vec<i64>,
    /// The measurement window: frames arriving inside it are counted per id.
    counting: Option<(Instant, Instant)>,
    counts: BTreeMap<u32, u64>,
}

impl Session {
    fn send(&mut self, msg: &MavMessage) {
        let header = MavHeader {
            system_id: self.sysid as _,
            component_id: self.own_comp,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let bytes = encode(MavlinkVersion::V2, header, msg);
        if let Err(e) = self.tx.send(&bytes) {
            tracing::warn!(error = %e, "doctor: send failed");
        }
    }

    fn heartbeat(&mut self) {
        self.send(&crate::codec::mavlink::companion_heartbeat());
    }

    fn command(&mut self, command: MavCmd, params: [f32; 7], confirmation: u8) {
        self.send(&command_long(command, params, (self.sysid, self.ap_comp), confirmation));
    }

    fn timesync(&mut self) {
        let ts1 = (self.t0.elapsed().as_nanos() as i64).max(1);
        self.timesync_out.push(ts1);
        self.obs.timesync_sent += 1;
        self.send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1,
            target_system: self.sysid,
            target_component: self.ap_comp,
        }));
    }

    fn is_autopilot(&self, h: &MavHeader) -> bool {
        self.obs
            .autopilot
            .as_ref()
            .is_some_and(|a| a.system_id == h.system_id as u8 && a.component_id == h.component_id)
    }

    fn record(&mut self, f: Frame, at: Instant) {
        match f.version {
            MavlinkVersion::V1 => self.obs.frames_v1 += 1,
            MavlinkVersion::V2 => self.obs.frames_v2 += 1,
        }
        let sys = f.header.system_id as u8;
        let comp = f.header.component_id;
        if let MavMessage::HEARTBEAT(hb) = &f.message {
            let is_gcs = hb.mavtype == MavType::MAV_TYPE_GCS;
            let is_autopilot = hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID && !is_gcs && comp == self.ap_comp;
            if !self.obs.peers.iter().any(|p| p.system_id == sys && p.component_id == comp) {
                self.obs.peers.push(Peer {
                    system_id: sys,
                    component_id: comp,
                    mav_type: format!("{:?}", hb.mavtype).trim_start_matches("MAV_TYPE_").to_string(),
                    autopilot: format!("{:?}", hb.autopilot).trim_start_matches("MAV_AUTOPILOT_").to_string(),
                    is_autopilot,
                    is_gcs,
                });
            }
            if is_autopilot && self.obs.autopilot.is_none() {
                self.obs.autopilot = self.obs.peers.last().cloned();
                self.sysid = sys;
                self.obs.kind = match hb.autopilot {
                    MavAutopilot::MAV_AUTOPILOT_PX4 => Some(AutopilotKind::Px4),
                    MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Some(AutopilotKind::ArduPilot),
                    _ => None,
                };
            }
            return;
        }
        if let MavMessage::TIMESYNC(ts) = &f.message {
            if ts.tc1 == 0 {
                let ours = sys == self.sysid && comp == self.own_comp;
                if !ours && !self.is_autopilot(&f.header) && !self.obs.timesync_peers.contains(&(sys, comp)) {
                    self.obs.timesync_peers.push((sys, comp));
                }
            } else if self.is_autopilot(&f.header) && self.timesync_out.contains(&ts.ts1) {
                let now_ns = at.duration_since(self.t0).as_nanos() as i64;
                self.obs.rtt_ms.push((now_ns - ts.ts1) as f64 / 1e6);
                self.timesync_out.retain(|t| *t != ts.ts1);
            }
            return;
        }
        if !self.is_autopilot(&f.header) {
            return;
        }
        if let Some((start, end)) = self.counting {
            if at >= start && at < end {
                *self.counts.entry(::mavlink::Message::message_id(&f.message)).or_default() += 1;
            }
        }
        match &f.message {
            MavMessage::PARAM_VALUE(p) => {
                let name = param_name(&p.param_id[..]);
                let int = matches!(
                    p.param_type,
                    MavParamType::MAV_PARAM_TYPE_INT32
                        | MavParamType::MAV_PARAM_TYPE_UINT32
                        | MavParamType::MAV_PARAM_TYPE_INT16
                        | MavParamType::MAV_PARAM_TYPE_UINT16
                        | MavParamType::MAV_PARAM_TYPE_INT8
                        | MavParamType::MAV_PARAM_TYPE_UINT8
                );
                // PX4 carries integers bytewise in the float; ArduPilot casts.
                let value = if int && self.obs.kind == Some(AutopilotKind::Px4) {
                    i32::from_le_bytes(p.param_value.to_le_bytes()) as f64
                } else {
                    p.param_value as f64
                };
                self.obs.params.insert(name, value);
            }
            MavMessage::AUTOPILOT_VERSION(v) => self.obs.firmware = Some(v.flight_sw_version),
            MavMessage::LOCAL_POSITION_NED(_) => self.obs.local_positions += 1,
            MavMessage::GPS_GLOBAL_ORIGIN(_) => self.obs.origin_known = true,
            MavMessage::COMMAND_ACK(a) => {
                self.obs.acks.insert(a.command as u32, format!("{:?}", a.result));
            }
            MavMessage::SYS_STATUS(st) => {
                let bit = MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
                if st.onboard_control_sensors_present.contains(bit) {
                    self.obs.prearm_ok = Some(st.onboard_control_sensors_health.contains(bit));
                }
            }
            // Errors only (external log level <= 3): the checks that block
            // arming; PX4's notes and summaries are not reasons.
            MavMessage::EVENT(e) if crate::codec::px4_events::is_error(e.log_levels) => {
                let text = crate::codec::px4_events::describe(e.id, &e.arguments);
                if !self.obs.events.contains(&text) {
                    self.obs.events.push(text);
                }
            }
            MavMessage::STATUSTEXT(t) => {
                let text = t.text.to_str().unwrap_or("<not UTF-8>").trim_end_matches('\0').to_string();
                let sev = format!("{:?}", t.severity).trim_start_matches("MAV_SEVERITY_").to_string();
                self.obs.statustexts.push((sev, text));
            }
            _ => {}
        }
    }

    /// Take in frames until `done` or `deadline`; a HEARTBEAT of ours every second.
    async fn pump_until(&mut self, deadline: Instant, mut done: impl FnMut(&Observation) -> bool) {
        let mut beat = tokio::time::interval(Duration::from_secs(1));
        beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        beat.tick().await;
        while !done(&self.obs) {
            let until = tokio::time::Instant::from_std(deadline);
            tokio::select! {
                f = self.rx.recv() => match f {
                    Some((f, at)) => self.record(f, at),
                    None => return,
                },
                _ = beat.tick() => self.heartbeat(),
                _ = tokio::time::sleep_until(until) => return,
            }
        }
    }

    /// A command with retries; returns the ACK's result name.
    async fn command_acked(&mut self, command: MavCmd, params: [f32; 7]) -> Option<String> {
        let id = command as u32;
        self.obs.acks.remove(&id);
        for attempt in 0..3u8 {
            self.command(command, params, attempt);
            let deadline = Instant::now() + Duration::from_millis(500);
            self.pump_until(deadline, |o| o.acks.contains_key(&id)).await;
            if let Some(r) = self.obs.acks.get(&id) {
                return Some(r.clone());
            }
        }
        None
    }

    /// Read `names` (three rounds) and `optional` (asked along, never
    /// waited for: a firmware may not have them).
    async fn read_params(&mut self, names: &[String], optional: &[&str]) {
        for round in 0..3 {
            let mut missing: Vec<String> = names.iter().filter(|n| !self.obs.params.contains_key(*n)).cloned().collect();
            if missing.is_empty() {
                break;
            }
            let want: Vec<String> = missing.clone();
            if round == 0 {
                missing.extend(optional.iter().map(|s| s.to_string()));
            }
            for n in &missing {
                self.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: self.sysid,
                    target_component: self.ap_comp,
                    param_id: n.as_str().into(),
                }));
            }
            self.pump_until(Instant::now() + Duration::from_millis(600), |o| {
                want.iter().all(|n| o.params.contains_key(n))
            })
            .await;
        }
        self.obs.missing_params = names.iter().filter(|n| !self.obs.params.contains_key(*n)).cloned().collect();
    }
}

/// The parameters doctor reads from each autopilot.
pub fn wanted_params(kind: AutopilotKind, mav_instance: u8) -> Vec<String> {
    let list: &[&str] = match kind {
        AutopilotKind::Px4 => &[
            "MAV_FWDEXTSP",
            "COM_OF_LOSS_T",
            "COM_OBL_RC_ACT",
            "COM_RCL_EXCEPT",
            "COM_DLL_EXCEPT",
            "COM_RC_IN_MODE",
            "MPC_XY_VEL_MAX",
            "MPC_ACC_HOR_MAX",
            "MPC_TILTMAX_AIR",
            "MPC_Z_VEL_MAX_UP",
            "MPC_Z_VEL_MAX_DN",
        ],
        AutopilotKind::ArduPilot => &[
            "GUID_TIMEOUT",
            "GUID_OPTIONS",
            "FS_GCS_ENABLE",
            "WPNAV_ACCEL",
            "WPNAV_SPEED",
            "PSC_JERK_XY",
            "ANGLE_MAX",
        ],
    };
    let mut v: Vec<String> = list.iter().map(|s| s.to_string()).collect();
    if kind == AutopilotKind::Px4 {
        v.push(format!("MAV_{mav_instance}_MODE"));
        v.push(format!("MAV_{mav_instance}_FORWARD"));
    }
    v
}

impl Session {
    /// ArduPilot: the origin set when asked, read back, and its pre-arm
    /// checks run (they report through STATUSTEXT).
    async fn ardupilot_origin_and_prearm(&mut self, set_origin: Option<[f64; 3]>) {
        if let Some([lat, lon, alt]) = set_origin {
            // ArduPilot 4.5 takes the message (the command that supersedes it is newer).
            #[allow(deprecated)]
            self.send(&MavMessage::SET_GPS_GLOBAL_ORIGIN(SET_GPS_GLOBAL_ORIGIN_DATA {
                latitude: (lat * 1e7).round() as i32,
                longitude: (lon * 1e7).round() as i32,
                altitude: (alt * 1e3).round() as i32,
                target_system: self.sysid,
                time_usec: 0,
            }));
            self.obs.origin_sent = true;
        }
        self.command_acked(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [GPS_GLOBAL_ORIGIN_ID as f32, 0., 0., 0., 0., 0., 0.],
        )
        .await;
        self.command_acked(MavCmd::MAV_CMD_RUN_PREARM_CHECKS, [0.0; 7]).await;
    }

    /// Ask for the streams the bridge asks for (and the simulator's truth),
    /// at its rates, then count what comes over `window`, a TIMESYNC every 200 ms.
    async fn measure_streams(&mut self, cfg: &CompanionConfig, window: Duration) {
        let mut streams = Vec::new();
        for (id, name, hz) in [
            (LOCAL_POSITION_NED_ID, "LOCAL_POSITION_NED", cfg.local_position_hz),
            (ATTITUDE_ID, "ATTITUDE", cfg.attitude_hz),
        ] {
            let interval_us = (1e6 / hz).round() as f32;
            let ack = self
                .command_acked(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [id as f32, interval_us, 0., 0., 0., 0., 0.])
                .await;
            streams.push((id, name, hz, ack));
        }
        let (truth_id, truth_name) = crate::backend::mavlink::truth::truth_message(self.obs.kind.unwrap_or_default());
        let truth_us = (1e6 / cfg.local_position_hz).round() as f32;
        let truth_ack = self
            .command_acked(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [truth_id as f32, truth_us, 0., 0., 0., 0., 0.],
            )
            .await;
        let start = Instant::now() + Duration::from_millis(200);
        let end = start + window;
        self.counting = Some((start, end));
        while Instant::now() < end {
            self.timesync();
            let next = (Instant::now() + Duration::from_millis(200)).min(end);
            self.pump_until(next, |_| false).await;
        }
        // Late TIMESYNC replies.
        self.pump_until(Instant::now() + Duration::from_millis(200), |_| false).await;
        let window = window.as_secs_f64();
        let measured = |counts: &BTreeMap<u32, u64>, id: u32| *counts.get(&id).unwrap_or(&0) as f64 / window;
        self.obs.streams = streams
            .into_iter()
            .map(|(id, name, hz, ack)| StreamResult {
                message_id: id,
                name,
                requested_hz: hz,
                ack,
                measured_hz: measured(&self.counts, id),
            })
            .collect();
        self.obs.truth = Some(StreamResult {
            message_id: truth_id,
            name: truth_name,
            requested_hz: cfg.local_position_hz,
            ack: truth_ack,
            measured_hz: measured(&self.counts, truth_id),
        });
    }
}

/// Connect with `cfg`'s link and identity and gather an observation.
pub async fn probe(cfg: &CompanionConfig, opts: &ProbeOptions) -> Result<Observation, ProbeError> {
    let (ftx, rx) = mpsc::unbounded_channel();
    let ap_comp = cfg.client.component_id;
    let handler: crate::link::FrameHandler = Box::new(move |f: Frame, at: Instant| {
        let from_peer = f.header.component_id == ap_comp && matches!(f.message, MavMessage::HEARTBEAT(_));
        let _ = ftx.send((f, at));
        Handled { urgent: false, from_peer }
    });
    let link = Link::open(&cfg.client.url, handler).await?;
    let tx = link.tx();
    let t0 = Instant::now();
    let mut s = Session {
        link,
        tx,
        rx,
        obs: Observation {
            mav_instance: opts.mav_instance,
            ..Default::default()
        },
        sysid: cfg.client.system_id.unwrap_or(1),
        own_comp: cfg.client.own_component_id,
        ap_comp,
        seq: 0,
        t0,
        timesync_out: Vec::new(),
        counting: None,
        counts: BTreeMap::new(),
    };
    s.heartbeat();
    s.pump_until(t0 + opts.heartbeat_timeout, |o| o.autopilot.is_some()).await;
    if s.obs.autopilot.is_none() {
        s.obs.link = s.link.stats();
        s.obs.elapsed_s = t0.elapsed().as_secs_f64();
        return Ok(s.obs);
    }
    let kind = s.obs.kind.unwrap_or(cfg.autopilot);
    s.timesync();
    let ver = s
        .command_acked(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [AUTOPILOT_VERSION_ID as f32, 0., 0., 0., 0., 0., 0.],
        )
        .await;
    if ver.is_some() && s.obs.firmware.is_none() {
        s.pump_until(Instant::now() + Duration::from_millis(300), |o| o.firmware.is_some())
            .await;
    }
    let names = wanted_params(kind, opts.mav_instance);
    // ArduPilot's ground-station id: MAV_GCS_SYSID from 4.7, SYSID_MYGCS before.
    let optional: &[&str] = match kind {
        AutopilotKind::ArduPilot => &["MAV_GCS_SYSID", "SYSID_MYGCS"],
        AutopilotKind::Px4 => &[],
    };
    s.read_params(&names, optional).await;
    if kind == AutopilotKind::ArduPilot {
        s.ardupilot_origin_and_prearm(opts.set_origin).await;
    }
    s.measure_streams(cfg, opts.window).await;
    // A request read before the autopilot's first HEARTBEAT may be its own.
    if let Some(ap) = &s.obs.autopilot {
        let me = (ap.system_id, ap.component_id);
        s.obs.timesync_peers.retain(|p| *p != me);
    }
    s.obs.link = s.link.stats();
    s.obs.elapsed_s = t0.elapsed().as_secs_f64();
    Ok(s.obs)
}
