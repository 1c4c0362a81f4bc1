//! The MAVLink front-end of the simulated autopilot: messages in, replies
//! and telemetry out, over the protocol-free [`SimVehicle`]. It decodes
//! commands, setpoints, mode requests and parameters into the vehicle's
//! typed inputs, answers with COMMAND_ACK, PARAM_VALUE and STATUSTEXT, and
//! builds the telemetry messages from the vehicle's state. Pure: every call
//! takes the time; only `server` touches sockets and the clock.
//!
//! Frames: the vehicle works in the paper frame (ENU world, z up, yaw CCW,
//! body FLU); everything on the wire is NED/FRD. All conversions go through
//! `crate::core::frames`.

// PX4 and MAVSDK still speak what the dialect marks deprecated (PING,
// SET_MODE, MAV_FRAME_BODY_NED, GET_MESSAGE_INTERVAL): a stand-in must too.
#![allow(deprecated)]

use super::mission_server::MissionServer;
use super::params::ParamEncoding;
use super::telemetry::{ids, IntervalResult, Scheduler};
use crate::codec::mavlink::param_name;
use crate::config::CommandScale;
use crate::core::frames::{
    body_to_world, body_velocity_from_ned, body_velocity_to_ned, enu_to_ned, flu_to_frd, frd_to_flu, ned_to_enu, yaw_enu_to_ned,
    yaw_ned_to_enu, Vec4,
};
use crate::core::model::{VehicleState, Xi};
use crate::core::plant::PlantConfig;
use crate::sitl::ardupilot::CopterMode;
use crate::sitl::params::{ParamError, Params};
use crate::sitl::px4::{self, ModeRequest, Px4Mode};
use crate::sitl::sim_vehicle::{Behaviour, Mode, Notice, Outcome, Severity, SimVehicle, Target};
use crate::sitl::AutopilotKind;
use mavlink::dialects::common::*;
use mavlink::MavHeader;

/// Component id of the autopilot.
pub const AUTOPILOT_COMPONENT: u8 = 1;
/// Where the local origin sits on Earth (PX4 SITL's default home, Zurich).
const HOME_LAT_DEG: f64 = 47.397742;
const HOME_LON_DEG: f64 = 8.545594;
const HOME_ALT_M: f64 = 488.0;
const EARTH_RADIUS_M: f64 = 6_371_000.0;

/// Counters of what the vehicle accepted and refused.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct VehicleStats {
    pub messages: u64,
    pub commands: u64,
    pub commands_refused: u64,
    pub setpoints_accepted: u64,
    /// Frames other than those the flavour accepts.
    pub setpoints_bad_frame: u64,
    /// NaN/inf in a used field, nothing usable, or acceleration-only.
    pub setpoints_invalid: u64,
    /// ArduPilot outside GUIDED ignores setpoints.
    pub setpoints_wrong_mode: u64,
    /// Addressed to another system or component.
    pub wrong_target: u64,
    /// Messages this vehicle does not act on.
    pub ignored: u64,
    /// PX4 with MAV_FWDEXTSP = 0 drops setpoints before the controller.
    pub setpoints_not_forwarded: u64,
    pub failsafes: u64,
    pub auto_disarms: u64,
}

/// The vehicle as its MAVLink link shows it. A clone of a fresh vehicle is
/// in the state `new` builds: the cheap reset for runs from one start.
#[derive(Debug, Clone)]
pub struct Vehicle {
    sim: SimVehicle,
    sysid: u8,
    encoding: ParamEncoding,
    /// The wire's counters; `failsafes` and `auto_disarms` come from the
    /// vehicle's own.
    stats: VehicleStats,
    notices: Vec<Notice>,
    /// Stored plans; the SITL keeps them for ground stations, it does not fly them.
    missions: MissionServer,
    /// Mission requests sent again on a timeout, for every link.
    mission_retries: Vec<MavMessage>,
}

/// The MAVLink result for a vehicle's outcome.
fn result(outcome: Outcome) -> MavResult {
    match outcome {
        Outcome::Accepted => MavResult::MAV_RESULT_ACCEPTED,
        Outcome::TemporarilyRejected => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        Outcome::Denied => MavResult::MAV_RESULT_DENIED,
        Outcome::Failed => MavResult::MAV_RESULT_FAILED,
        Outcome::Unsupported => MavResult::MAV_RESULT_UNSUPPORTED,
    }
}

fn severity(s: Severity) -> MavSeverity {
    match s {
        Severity::Critical => MavSeverity::MAV_SEVERITY_CRITICAL,
        Severity::Warning => MavSeverity::MAV_SEVERITY_WARNING,
        Severity::Info => MavSeverity::MAV_SEVERITY_INFO,
    }
}

/// Build a COMMAND_ACK to `sender`.
fn ack(command: MavCmd, result: MavResult, sender: &MavHeader) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: sender.system_id as u8,
        target_component: sender.component_id,
    })
}

/// A STATUSTEXT (text cut to the 50 bytes MAVLink carries).
pub fn statustext(severity: MavSeverity, text: &str) -> MavMessage {
    let mut bytes = [0u8; 50];
    let src = text.as_bytes();
    let n = src.len().min(50);
    bytes[..n].copy_from_slice(&src[..n]);
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: bytes.into(),
        id: 0,
        chunk_seq: 0,
    })
}

/// ENU index of each NED axis, derived from the frame module (not by hand).
fn enu_from_ned_axes(v: [Option<f64>; 3]) -> [Option<f64>; 3] {
    let vals = ned_to_enu(v.map(|x| x.unwrap_or(0.0)));
    let flags = ned_to_enu([1.0, 2.0, 3.0]).map(|i| v[i.abs() as usize - 1].is_some());
    std::array::from_fn(|i| flags[i].then_some(vals[i]))
}

impl Vehicle {
    /// A vehicle of `flavour` around a plant (ground contact is forced on:
    /// the SITL never flies below z = 0), system id `sysid`.
    pub fn new(flavour: AutopilotKind, plant: PlantConfig, scale: CommandScale, sysid: u8) -> Vehicle {
        let mut sim = SimVehicle::new(flavour, plant, scale);
        sim.force_param("MAV_SYS_ID", sysid as f64);
        let encoding = match flavour {
            AutopilotKind::Px4 => ParamEncoding::Bytewise,
            AutopilotKind::ArduPilot => ParamEncoding::CCast,
        };
        Vehicle {
            sim,
            sysid,
            encoding,
            stats: VehicleStats::default(),
            notices: Vec::new(),
            missions: MissionServer::new((sysid, AUTOPILOT_COMPONENT)),
            mission_retries: Vec::new(),
        }
    }

    /// Apply a fault file's `[vehicle]` section: parameters, estimator and
    /// pre-arm state.
    pub fn apply_faults(&mut self, f: &crate::sitl::faults::VehicleFaults) -> Result<(), ParamError> {
        self.sim.apply_faults(f)
    }

    /// The protocol-free vehicle underneath.
    pub fn sim(&self) -> &SimVehicle {
        &self.sim
    }
    pub fn sim_mut(&mut self) -> &mut SimVehicle {
        &mut self.sim
    }

    /// The estimator has a local position (ArduPilot: and an EKF origin).
    pub fn has_position(&self) -> bool {
        self.sim.has_position()
    }
    pub fn flavour(&self) -> AutopilotKind {
        self.sim.flavour()
    }
    pub fn mode(&self) -> Mode {
        self.sim.mode()
    }
    pub fn mode_name(&self) -> &'static str {
        self.sim.mode_name()
    }
    pub fn armed(&self) -> bool {
        self.sim.armed()
    }
    pub fn truth(&self) -> VehicleState {
        self.sim.truth()
    }
    pub fn true_xi(&self) -> Xi {
        self.sim.true_xi()
    }
    pub fn stats(&self) -> VehicleStats {
        let c = self.sim.counters();
        VehicleStats {
            failsafes: c.failsafes,
            auto_disarms: c.auto_disarms,
            ..self.stats
        }
    }
    pub fn params(&self) -> &Params {
        self.sim.params()
    }
    pub fn time(&self) -> f64 {
        self.sim.time()
    }
    pub fn target(&self) -> Option<Target> {
        self.sim.target()
    }

    /// Messages for every link (failsafe notices); drained by the caller.
    pub fn take_events(&mut self, out: &mut Vec<MavMessage>) {
        self.sim.take_notices(&mut self.notices);
        out.extend(self.notices.drain(..).map(|n| statustext(severity(n.severity), &n.text)));
        out.append(&mut self.mission_retries);
    }

    /// Advance by `dt` to time `t` (the end of the step).
    pub fn step(&mut self, t: f64, dt: f64) {
        self.sim.step(t, dt);
        self.mission_retries.extend(self.missions.poll(t).into_iter().map(|(_, m)| m));
    }

    /// The stored plan of one kind, as uploaded by a ground station.
    pub fn mission_plan(&self, kind: MavMissionType) -> &[MISSION_ITEM_INT_DATA] {
        self.missions.plan(kind)
    }

    fn for_us(&self, system: u8, component: u8) -> bool {
        (system == 0 || system == self.sysid) && (component == 0 || component == AUTOPILOT_COMPONENT)
    }

    // ------------------------------------------------------------------
    // Modes
    // ------------------------------------------------------------------

    /// Enter `mode` if the flavour's rules allow it now.
    pub fn request_mode(&mut self, t: f64, mode: Mode) -> MavResult {
        result(self.sim.request_mode(t, mode))
    }

    /// Mode by name, as a pilot or ground station would pick it.
    pub fn request_mode_by_name(&mut self, t: f64, name: &str) -> MavResult {
        result(self.sim.request_mode_by_name(t, name))
    }

    fn request_custom_mode(&mut self, t: f64, base_mode: u8, custom_main: f32, custom_sub: f32) -> MavResult {
        if base_mode & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() == 0 {
            return MavResult::MAV_RESULT_UNSUPPORTED;
        }
        match self.sim.flavour() {
            AutopilotKind::Px4 => {
                let main = px4::param_to_byte(custom_main);
                let sub = px4::param_to_byte(custom_sub);
                match Px4Mode::request(main, sub) {
                    ModeRequest::Mode(m) => self.request_mode(t, Mode::Px4(m)),
                    ModeRequest::NoChange => MavResult::MAV_RESULT_ACCEPTED,
                    ModeRequest::NotAvailable => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                    ModeRequest::Invalid => MavResult::MAV_RESULT_DENIED,
                }
            }
            AutopilotKind::ArduPilot => {
                let n = if custom_main.is_finite() && custom_main >= 0.0 {
                    custom_main as u32
                } else {
                    u32::MAX
                };
                match CopterMode::from_number(n) {
                    Some(m) => self.request_mode(t, Mode::Copter(m)),
                    None if CopterMode::exists(n) => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                    None => MavResult::MAV_RESULT_FAILED,
                }
            }
        }
    }

    // ------------------------------------------------------------------
    // Incoming messages
    // ------------------------------------------------------------------

    /// Act on one message from `sender`; direct replies go into `out`.
    pub fn handle(&mut self, t: f64, sched: &mut Scheduler, sender: &MavHeader, msg: &MavMessage, out: &mut Vec<MavMessage>) {
        self.stats.messages += 1;
        match msg {
            MavMessage::COMMAND_LONG(c) => {
                if !self.for_us(c.target_system, c.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
                let p = [c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7];
                self.command(t, sched, sender, c.command, p, out);
            }
            MavMessage::COMMAND_INT(c) => {
                if !self.for_us(c.target_system, c.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
                let p = [c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z];
                self.command(t, sched, sender, c.command, p, out);
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                if !self.for_us(sp.target_system, sp.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
                self.setpoint(t, sp, out);
            }
            MavMessage::SET_MODE(m) => {
                if m.target_system != self.sysid {
                    self.stats.wrong_target += 1;
                    return;
                }
                let base = m.base_mode.bits();
                let r = match self.sim.flavour() {
                    AutopilotKind::Px4 => {
                        let (main, sub) = ((m.custom_mode >> 16) as u8, (m.custom_mode >> 24) as u8);
                        self.request_custom_mode(t, base, main as f32, sub as f32)
                    }
                    AutopilotKind::ArduPilot => self.request_custom_mode(t, base, m.custom_mode as f32, 0.0),
                };
                if r != MavResult::MAV_RESULT_ACCEPTED {
                    self.stats.commands_refused += 1;
                }
            }
            MavMessage::PARAM_REQUEST_LIST(r) => {
                if !self.for_us(r.target_system, r.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
                for i in 0..self.sim.params().len() {
                    if let Some(v) = self.encoding.value_message(self.sim.params(), i) {
                        out.push(MavMessage::PARAM_VALUE(v));
                    }
                }
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                if !self.for_us(r.target_system, r.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
                let index = if r.param_index >= 0 {
                    Some(r.param_index as usize)
                } else {
                    self.sim.params().index_of(&param_name(&r.param_id[..]))
                };
                match index.and_then(|i| self.encoding.value_message(self.sim.params(), i)) {
                    Some(v) => out.push(MavMessage::PARAM_VALUE(v)),
                    None => self.stats.ignored += 1,
                }
            }
            MavMessage::PARAM_SET(s) => {
                if !self.for_us(s.target_system, s.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
                let name = param_name(&s.param_id[..]);
                let set = self
                    .encoding
                    .decode(self.sim.params(), &name, s.param_value)
                    .and_then(|v| self.sim.set_param(&name, v));
                match set {
                    Ok(i) => {
                        if let Some(v) = self.encoding.value_message(self.sim.params(), i) {
                            out.push(MavMessage::PARAM_VALUE(v));
                        }
                    }
                    Err(e) => {
                        tracing::debug!(%e, "PARAM_SET refused");
                        out.push(statustext(MavSeverity::MAV_SEVERITY_WARNING, &e.to_string()));
                        // Echo the value in force so the client sees the refusal.
                        if let Some(v) = self
                            .sim
                            .params()
                            .index_of(&name)
                            .and_then(|i| self.encoding.value_message(self.sim.params(), i))
                        {
                            out.push(MavMessage::PARAM_VALUE(v));
                        }
                    }
                }
            }
            MavMessage::TIMESYNC(ts) => {
                // A request carries tc1 = 0; answer with our clock, echo ts1.
                if ts.tc1 == 0 {
                    out.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                        tc1: (t * 1e9) as i64,
                        ts1: ts.ts1,
                        target_system: sender.system_id as u8,
                        target_component: sender.component_id,
                    }));
                }
            }
            MavMessage::PING(p) => {
                // target 0 = a request; otherwise a reply to a ping of ours.
                if p.target_system == 0 && p.target_component == 0 {
                    out.push(MavMessage::PING(PING_DATA {
                        time_usec: p.time_usec,
                        seq: p.seq,
                        target_system: sender.system_id as u8,
                        target_component: sender.component_id,
                    }));
                }
            }
            MavMessage::REQUEST_DATA_STREAM(r) if self.sim.flavour() == AutopilotKind::ArduPilot => {
                if !self.for_us(r.target_system, r.target_component) {
                    self.stats.wrong_target += 1;
                    return;
                }
                // ArduPilot's stream groups (PX4 ignores this message).
                let group: &[u32] = match r.req_stream_id as u32 {
                    0 => &[],
                    2 => &[ids::SYS_STATUS, ids::GPS_RAW_INT],
                    6 => &[ids::LOCAL_POSITION_NED, ids::GLOBAL_POSITION_INT],
                    10 => &[ids::ATTITUDE],
                    12 => &[ids::EXTENDED_SYS_STATE, ids::HOME_POSITION],
                    _ => {
                        self.stats.ignored += 1;
                        return;
                    }
                };
                sched.set_group_rate(t, group, r.req_message_rate as f64, r.start_stop != 0);
            }
            MavMessage::SET_GPS_GLOBAL_ORIGIN(o) if self.sim.flavour() == AutopilotKind::ArduPilot => {
                if o.target_system != 0 && o.target_system != self.sysid {
                    self.stats.wrong_target += 1;
                    return;
                }
                if self.sim.set_ekf_origin() {
                    out.push(statustext(MavSeverity::MAV_SEVERITY_INFO, "EKF3 IMU0 origin set"));
                }
            }
            #[allow(deprecated)] // MISSION_ITEM and MISSION_REQUEST: scripts still send them.
            MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_ITEM_INT(_)
            | MavMessage::MISSION_ITEM(_)
            | MavMessage::MISSION_REQUEST_LIST(_)
            | MavMessage::MISSION_REQUEST_INT(_)
            | MavMessage::MISSION_REQUEST(_)
            | MavMessage::MISSION_CLEAR_ALL(_) => {
                out.extend(self.missions.handle(t, (sender.system_id as u8, sender.component_id), msg));
            }
            // The end of a download, or of a plan we sent: nothing to do.
            MavMessage::MISSION_ACK(_) => {}
            MavMessage::HEARTBEAT(_) => {}
            _ => self.stats.ignored += 1,
        }
    }

    fn command(&mut self, t: f64, sched: &mut Scheduler, sender: &MavHeader, cmd: MavCmd, p: [f32; 7], out: &mut Vec<MavMessage>) {
        self.stats.commands += 1;
        tracing::debug!(?cmd, ?p, from = sender.system_id, "command");
        let mut follow_up: Option<MavMessage> = None;
        let result = match cmd {
            MavCmd::MAV_CMD_DO_SET_MODE => self.request_custom_mode(t, px4::param_to_byte(p[0]), p[1], p[2]),
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.arm_disarm(t, p[0], p[1]),
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.takeoff(t, p[6]),
            MavCmd::MAV_CMD_NAV_LAND => result(self.sim.land(t)),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = if p[0].is_finite() && p[0] >= 0.0 { p[0] as u32 } else { u32::MAX };
                match sched.set_interval_us(t, id, p[1] as f64) {
                    IntervalResult::Accepted => MavResult::MAV_RESULT_ACCEPTED,
                    IntervalResult::Unsupported => MavResult::MAV_RESULT_UNSUPPORTED,
                    IntervalResult::Denied => MavResult::MAV_RESULT_DENIED,
                }
            }
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => {
                let id = if p[0].is_finite() && p[0] >= 0.0 { p[0] as u32 } else { u32::MAX };
                if sched.supports(id) {
                    follow_up = Some(MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                        interval_us: sched.interval_us(id),
                        message_id: id as u16,
                    }));
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_UNSUPPORTED
                }
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = if p[0].is_finite() && p[0] >= 0.0 { p[0] as u32 } else { u32::MAX };
                match self.message(t, id) {
                    Some(m) => {
                        follow_up = Some(m);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => MavResult::MAV_RESULT_UNSUPPORTED,
                }
            }
            MavCmd::MAV_CMD_RUN_PREARM_CHECKS => {
                // The result of each check comes as a STATUSTEXT.
                self.sim.run_prearm_checks();
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                follow_up = self.message(t, ids::AUTOPILOT_VERSION);
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        if result != MavResult::MAV_RESULT_ACCEPTED {
            self.stats.commands_refused += 1;
            tracing::debug!(?cmd, ?result, "command refused");
        }
        out.push(ack(cmd, result, sender));
        if let Some(m) = follow_up {
            out.push(m);
        }
    }

    /// COMPONENT_ARM_DISARM: param1 1 arms, 0 disarms; param2 21196 forces.
    fn arm_disarm(&mut self, t: f64, p1: f32, p2: f32) -> MavResult {
        let force = p2 == 21196.0;
        if p1 == 1.0 {
            result(self.sim.arm(t, force))
        } else if p1 == 0.0 {
            result(self.sim.request_disarm(force))
        } else {
            MavResult::MAV_RESULT_DENIED
        }
    }

    /// NAV_TAKEOFF: param7 is AMSL for PX4 (MAVSDK sends NaN and PX4 then
    /// uses MIS_TAKEOFF_ALT) and the height for Copter.
    fn takeoff(&mut self, t: f64, p7: f32) -> MavResult {
        let altitude = match self.sim.flavour() {
            AutopilotKind::Px4 => (p7.is_finite() && (p7 as f64) > HOME_ALT_M).then_some(p7 as f64 - HOME_ALT_M),
            AutopilotKind::ArduPilot => (p7.is_finite() && p7 > 0.0).then_some(p7 as f64),
        };
        result(self.sim.takeoff(t, altitude))
    }

    fn setpoint(&mut self, t: f64, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA, out: &mut Vec<MavMessage>) {
        use MavFrame::*;
        if self.sim.ignores_setpoints_in_this_mode() {
            self.stats.setpoints_wrong_mode += 1;
            return;
        }
        // PX4's mavlink receiver drops external setpoints unless MAV_FWDEXTSP = 1.
        let flavour = self.sim.flavour();
        if flavour == AutopilotKind::Px4 && self.sim.params().get("MAV_FWDEXTSP") != 1.0 {
            self.stats.setpoints_not_forwarded += 1;
            return;
        }
        let frame = sp.coordinate_frame;
        let frame_ok = match flavour {
            AutopilotKind::Px4 => matches!(frame, MAV_FRAME_LOCAL_NED | MAV_FRAME_BODY_NED),
            AutopilotKind::ArduPilot => matches!(
                frame,
                MAV_FRAME_LOCAL_NED | MAV_FRAME_LOCAL_OFFSET_NED | MAV_FRAME_BODY_NED | MAV_FRAME_BODY_OFFSET_NED
            ),
        };
        if !frame_ok {
            self.stats.setpoints_bad_frame += 1;
            out.push(statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("SET_POSITION_TARGET_LOCAL_NED: frame {} unsupported", frame as u32),
            ));
            return;
        }
        let mask = sp.type_mask.bits();
        let used = |bit: u16| mask & bit == 0;
        let pos_used = [used(1), used(2), used(4)];
        let mut vel_used = [used(8), used(16), used(32)];
        let acc_used = used(64) || used(128) || used(256);
        let yaw_used = used(1024);
        let rate_used = used(2048);
        let body = matches!(frame, MAV_FRAME_BODY_NED | MAV_FRAME_BODY_OFFSET_NED);
        if flavour == AutopilotKind::Px4 && body && vel_used.iter().any(|u| !u) {
            // PX4 rotates the whole body velocity or none of it.
            vel_used = [false; 3];
        }
        let pos_raw = [sp.x, sp.y, sp.z];
        let vel_raw = [sp.vx, sp.vy, sp.vz];
        let finite = (0..3).all(|i| (!pos_used[i] || pos_raw[i].is_finite()) && (!vel_used[i] || vel_raw[i].is_finite()))
            && (!yaw_used || sp.yaw.is_finite())
            && (!rate_used || sp.yaw_rate.is_finite())
            && (!acc_used || (sp.afx.is_finite() && sp.afy.is_finite() && sp.afz.is_finite()));
        let any_motion = pos_used.iter().chain(vel_used.iter()).any(|u| *u);
        if !finite || !any_motion {
            // NaN never reaches the plant; yaw-only or acceleration-only is not a setpoint here.
            self.stats.setpoints_invalid += 1;
            tracing::debug!(mask, finite, "setpoint ignored");
            return;
        }
        let s = self.sim.truth();
        let psi = s.pose[3];
        let pick = |used: [bool; 3], raw: [f32; 3]| -> [Option<f64>; 3] { std::array::from_fn(|i| used[i].then_some(raw[i] as f64)) };
        let pos_in = pick(pos_used, pos_raw);
        let vel_in = pick(vel_used, vel_raw);
        let acc_in = pick([acc_used; 3], [sp.afx, sp.afy, sp.afz]);
        let (pos, vel, acc) = if body {
            // Body FRD -> FLU -> ENU world by the heading (attitude is yaw-only here).
            let rot = |v: [Option<f64>; 3]| -> [Option<f64>; 3] {
                let b = frd_to_flu(v.map(|x| x.unwrap_or(0.0)));
                let w = body_to_world(psi, &Vec4::new(b[0], b[1], b[2], 0.0));
                // Forward and right mix into north and east: either makes both.
                let xy = v[0].is_some() || v[1].is_some();
                [xy.then_some(w[0]), xy.then_some(w[1]), v[2].map(|_| w[2])]
            };
            let dp = rot(pos_in);
            let pos = std::array::from_fn(|i| dp[i].map(|d| s.pose[i] + d));
            (pos, rot(vel_in), rot(acc_in))
        } else {
            let p = enu_from_ned_axes(pos_in);
            let pos = if frame == MAV_FRAME_LOCAL_OFFSET_NED {
                std::array::from_fn(|i| p[i].map(|d| s.pose[i] + d))
            } else {
                p
            };
            (pos, enu_from_ned_axes(vel_in), enu_from_ned_axes(acc_in))
        };
        let yaw = yaw_used.then(|| yaw_ned_to_enu(sp.yaw as f64));
        let yaw_rate = rate_used.then(|| body_velocity_from_ned([0.0; 3], sp.yaw_rate as f64, 0.0)[3]);
        self.sim.set_target(
            t,
            Target {
                pos,
                vel,
                acc,
                yaw,
                yaw_rate,
            },
        );
        self.stats.setpoints_accepted += 1;
    }

    // ------------------------------------------------------------------
    // Telemetry
    // ------------------------------------------------------------------

    fn landed_state(&self) -> MavLandedState {
        if self.sim.landed() {
            MavLandedState::MAV_LANDED_STATE_ON_GROUND
        } else {
            match self.sim.behaviour() {
                Behaviour::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                Behaviour::Land => MavLandedState::MAV_LANDED_STATE_LANDING,
                _ => MavLandedState::MAV_LANDED_STATE_IN_AIR,
            }
        }
    }

    fn global(&self, enu: [f64; 3]) -> (i32, i32, i32) {
        let lat = HOME_LAT_DEG + (enu[1] / EARTH_RADIUS_M).to_degrees();
        let lon = HOME_LON_DEG + (enu[0] / (EARTH_RADIUS_M * HOME_LAT_DEG.to_radians().cos())).to_degrees();
        (
            (lat * 1e7).round() as i32,
            (lon * 1e7).round() as i32,
            ((HOME_ALT_M + enu[2]) * 1000.0).round() as i32,
        )
    }

    /// Build message `id` from the current (measured) state, if this vehicle produces it.
    pub fn message(&self, t: f64, id: u32) -> Option<MavMessage> {
        let m = &self.sim.measured();
        let (tilt, tilt_rate) = self.sim.tilt();
        let psi = m.pose[3];
        let pos_ned = enu_to_ned([m.pose[0], m.pose[1], m.pose[2]]);
        let (vel_ned, yaw_rate_ned) = body_velocity_to_ned(&m.vel_body, psi);
        let yaw_ned = yaw_enu_to_ned(psi);
        let time_boot_ms = (t * 1000.0) as u32;
        let time_usec = (t * 1e6) as u64;
        let [roll, pitch] = tilt;
        let [roll_rate, pitch_rate] = tilt_rate.map(|r| r as f32);
        let (sr, cr) = (0.5 * roll).sin_cos();
        let (sp, cp) = (0.5 * pitch).sin_cos();
        let (sy, cy) = (0.5 * yaw_ned).sin_cos();
        // ZYX Euler angles to a quaternion (w, x, y, z), as MAVLink carries it.
        let q = [
            (cr * cp * cy + sr * sp * sy) as f32,
            (sr * cp * cy - cr * sp * sy) as f32,
            (cr * sp * cy + sr * cp * sy) as f32,
            (cr * cp * sy - sr * sp * cy) as f32,
        ];
        let position_message = matches!(
            id,
            ids::LOCAL_POSITION_NED | ids::GLOBAL_POSITION_INT | ids::ODOMETRY | ids::HOME_POSITION | ids::GPS_GLOBAL_ORIGIN
        );
        if position_message && !self.sim.has_position() {
            return None;
        }
        Some(match id {
            ids::GPS_GLOBAL_ORIGIN => {
                let (latitude, longitude, altitude) = self.global([0.0; 3]);
                MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                    latitude,
                    longitude,
                    altitude,
                    time_usec,
                })
            }
            ids::HEARTBEAT => {
                let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
                if self.sim.armed() {
                    base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                }
                MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: self.sim.mode().custom_mode(),
                    mavtype: MavType::MAV_TYPE_QUADROTOR,
                    autopilot: match self.sim.flavour() {
                        AutopilotKind::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                        AutopilotKind::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    },
                    base_mode: base,
                    system_status: if self.sim.armed() {
                        MavState::MAV_STATE_ACTIVE
                    } else {
                        MavState::MAV_STATE_STANDBY
                    },
                    mavlink_version: 3,
                })
            }
            ids::CURRENT_MODE => MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
                custom_mode: self.sim.mode().custom_mode(),
                intended_custom_mode: self.sim.mode().custom_mode(),
                standard_mode: MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
            }),
            ids::SYS_STATUS => {
                use MavSysStatusSensor as S;
                let sensors = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | S::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | S::MAV_SYS_STATUS_SENSOR_GPS
                    | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION
                    | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                    | S::MAV_SYS_STATUS_SENSOR_BATTERY
                    | S::MAV_SYS_STATUS_PREARM_CHECK;
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: sensors,
                    load: 50,
                    voltage_battery: 16_200,
                    current_battery: if self.sim.armed() { 1200 } else { 50 },
                    battery_remaining: 100,
                    ..Default::default()
                })
            }
            ids::GPS_RAW_INT => {
                let (lat, lon, alt) = self.global([m.pose[0], m.pose[1], m.pose[2]]);
                let ground = vel_ned[0].hypot(vel_ned[1]);
                MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                    time_usec,
                    lat,
                    lon,
                    alt,
                    eph: 80,
                    epv: 120,
                    vel: (ground * 100.0) as u16,
                    cog: ((vel_ned[1].atan2(vel_ned[0]).to_degrees().rem_euclid(360.0)) * 100.0) as u16,
                    fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
                    satellites_visible: 12,
                    alt_ellipsoid: alt,
                    h_acc: 500,
                    v_acc: 800,
                    vel_acc: 200,
                    hdg_acc: 0,
                    yaw: 0,
                })
            }
            ids::ATTITUDE => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms,
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw_ned as f32,
                rollspeed: roll_rate,
                pitchspeed: pitch_rate,
                yawspeed: yaw_rate_ned as f32,
            }),
            ids::ATTITUDE_QUATERNION => MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms,
                q1: q[0],
                q2: q[1],
                q3: q[2],
                q4: q[3],
                rollspeed: roll_rate,
                pitchspeed: pitch_rate,
                yawspeed: yaw_rate_ned as f32,
                repr_offset_q: [0.0; 4],
            }),
            ids::LOCAL_POSITION_NED => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms,
                x: pos_ned[0] as f32,
                y: pos_ned[1] as f32,
                z: pos_ned[2] as f32,
                vx: vel_ned[0] as f32,
                vy: vel_ned[1] as f32,
                vz: vel_ned[2] as f32,
            }),
            ids::GLOBAL_POSITION_INT => {
                let (lat, lon, alt) = self.global([m.pose[0], m.pose[1], m.pose[2]]);
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms,
                    lat,
                    lon,
                    alt,
                    relative_alt: (m.pose[2] * 1000.0).round() as i32,
                    vx: (vel_ned[0] * 100.0).round() as i16,
                    vy: (vel_ned[1] * 100.0).round() as i16,
                    vz: (vel_ned[2] * 100.0).round() as i16,
                    hdg: ((yaw_ned.to_degrees().rem_euclid(360.0)) * 100.0).round() as u16 % 36000,
                })
            }
            ids::ODOMETRY => {
                let vb = flu_to_frd([m.vel_body[0], m.vel_body[1], m.vel_body[2]]);
                let mut pose_cov = [0.0f32; 21];
                let mut vel_cov = [0.0f32; 21];
                // NaN first element: covariance unknown (MAVLink convention).
                pose_cov[0] = f32::NAN;
                vel_cov[0] = f32::NAN;
                MavMessage::ODOMETRY(ODOMETRY_DATA {
                    time_usec,
                    x: pos_ned[0] as f32,
                    y: pos_ned[1] as f32,
                    z: pos_ned[2] as f32,
                    q,
                    vx: vb[0] as f32,
                    vy: vb[1] as f32,
                    vz: vb[2] as f32,
                    rollspeed: roll_rate,
                    pitchspeed: pitch_rate,
                    yawspeed: yaw_rate_ned as f32,
                    pose_covariance: pose_cov,
                    velocity_covariance: vel_cov,
                    frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                    child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                    reset_counter: 0,
                    estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_GPS_INS,
                    quality: 100,
                })
            }
            ids::EXTENDED_SYS_STATE => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: self.landed_state(),
            }),
            ids::HOME_POSITION => {
                let (lat, lon, alt) = self.global([0.0; 3]);
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: lat,
                    longitude: lon,
                    altitude: alt,
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    q: [1.0, 0.0, 0.0, 0.0],
                    approach_x: 0.0,
                    approach_y: 0.0,
                    approach_z: 0.0,
                    time_usec,
                })
            }
            ids::AUTOPILOT_VERSION => {
                use MavProtocolCapability as C;
                let mut caps = C::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | C::MAV_PROTOCOL_CAPABILITY_MISSION_INT;
                let version = match self.sim.flavour() {
                    AutopilotKind::Px4 => {
                        caps |= C::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE;
                        // v1.15.0, official release.
                        0x010F_00FF
                    }
                    AutopilotKind::ArduPilot => {
                        caps |= C::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST;
                        // v4.5.0, official release.
                        0x0405_00FF
                    }
                };
                MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                    capabilities: caps,
                    uid: 0x5141_4450_0000_0000 | self.sysid as u64,
                    flight_sw_version: version,
                    middleware_sw_version: version,
                    os_sw_version: 0,
                    board_version: 0,
                    vendor_id: 0,
                    product_id: 0,
                    flight_custom_version: *b"quadapt\0",
                    middleware_custom_version: [0; 8],
                    os_custom_version: [0; 8],
                    uid2: [0; 18],
                })
            }
            ids::TIMESYNC => MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1: (t * 1e9) as i64,
                target_system: 0,
                target_component: 0,
            }),
            _ => return None,
        })
    }
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{embedded, Profile};
    use crate::sitl::mavlink::telemetry::PX4_ONBOARD_DEFAULTS;
    use std::path::Path;

    const DT: f64 = 0.004;

    fn profile() -> Profile {
        Profile::parse(embedded::PX4_X500, Path::new("px4-x500.toml")).unwrap()
    }

    struct Rig {
        v: Vehicle,
        sched: Scheduler,
        t: f64,
        out: Vec<MavMessage>,
    }

    fn gcs() -> MavHeader {
        MavHeader {
            system_id: 245,
            component_id: 190,
            sequence: 0,
        }
    }

    impl Rig {
        fn new(flavour: AutopilotKind) -> Rig {
            let p = profile();
            Rig {
                v: Vehicle::new(flavour, p.plant, p.command, 1),
                sched: Scheduler::new(PX4_ONBOARD_DEFAULTS),
                t: 0.0,
                out: Vec::new(),
            }
        }

        fn send(&mut self, m: MavMessage) -> Vec<MavMessage> {
            self.out.clear();
            self.v.handle(self.t, &mut self.sched, &gcs(), &m, &mut self.out);
            self.out.clone()
        }

        fn cmd(&mut self, command: MavCmd, p: [f32; 7]) -> MavResult {
            let r = self.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p[0],
                param2: p[1],
                param3: p[2],
                param4: p[3],
                param5: p[4],
                param6: p[5],
                param7: p[6],
                command,
                target_system: 1,
                target_component: 1,
                confirmation: 0,
            }));
            match r.first() {
                Some(MavMessage::COMMAND_ACK(a)) => {
                    assert_eq!(a.command, command);
                    assert_eq!(a.target_system, 245);
                    assert_eq!(a.target_component, 190);
                    a.result
                }
                other => panic!("no ACK: {other:?}"),
            }
        }

        fn run(&mut self, seconds: f64) {
            let n = (seconds / DT).round() as usize;
            for _ in 0..n {
                self.t += DT;
                self.v.step(self.t, DT);
            }
        }

        fn run_streaming(&mut self, seconds: f64, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
            let n = (seconds / DT).round() as usize;
            for k in 0..n {
                if k % 12 == 0 {
                    self.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp.clone()));
                }
                self.t += DT;
                self.v.step(self.t, DT);
            }
        }

        /// Airborne for PX4 (take-off); ArduPilot stays on the ground.
        fn takeoff_or_skip(&mut self) {
            if self.v.flavour() == AutopilotKind::Px4 {
                self.takeoff_and_hover();
            }
        }

        fn set_mode(&mut self, main: f32, sub: f32) -> MavResult {
            self.cmd(MavCmd::MAV_CMD_DO_SET_MODE, [129.0, main, sub, 0.0, 0.0, 0.0, 0.0])
        }

        fn arm(&mut self) -> MavResult {
            self.cmd(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        }

        fn takeoff_and_hover(&mut self) {
            assert_eq!(self.arm(), MavResult::MAV_RESULT_ACCEPTED);
            let nan = f32::NAN;
            assert_eq!(
                self.cmd(MavCmd::MAV_CMD_NAV_TAKEOFF, [nan, 0.0, 0.0, nan, nan, nan, nan]),
                MavResult::MAV_RESULT_ACCEPTED
            );
            assert_eq!(self.v.mode_name(), "AUTO.TAKEOFF");
            self.run(5.0);
        }
    }

    fn velocity_sp(vn: f32, ve: f32, vd: f32, yaw: f32) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
        SET_POSITION_TARGET_LOCAL_NED_DATA {
            vx: vn,
            vy: ve,
            vz: vd,
            yaw,
            type_mask: PositionTargetTypemask::from_bits_truncate(0x09C7),
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }
    }

    #[test]
    fn given_ground_when_takeoff_then_climbs_to_mis_takeoff_alt_and_holds() {
        let mut r = Rig::new(AutopilotKind::Px4);
        assert_eq!(r.v.landed_state(), MavLandedState::MAV_LANDED_STATE_ON_GROUND);
        r.takeoff_and_hover();
        let s = r.v.truth();
        assert!((s.pose[2] - 2.5).abs() < 0.15, "{}", s.pose);
        assert_eq!(r.v.mode_name(), "AUTO.LOITER");
        assert_eq!(r.v.landed_state(), MavLandedState::MAV_LANDED_STATE_IN_AIR);
        match r.v.message(r.t, ids::HEARTBEAT) {
            Some(MavMessage::HEARTBEAT(h)) => {
                assert_eq!(h.custom_mode, 4 << 16 | 3 << 24);
                assert!(h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
                assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn offboard_needs_a_fresh_setpoint_and_follows_velocity() {
        let mut r = Rig::new(AutopilotKind::Px4);
        r.takeoff_and_hover();
        assert_eq!(r.set_mode(6.0, 0.0), MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        // One setpoint is enough (MAVSDK sends one, then asks).
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(velocity_sp(0.0, 0.0, 0.0, 0.0)));
        r.run(0.5);
        assert_eq!(r.set_mode(6.0, 0.0), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(r.v.mode_name(), "OFFBOARD");
        let start = r.v.truth().pose;
        // 1 m/s north, 0.5 m/s east, 0.2 m/s up, keeping the boot heading (east).
        r.run_streaming(6.0, &velocity_sp(1.0, 0.5, -0.2, std::f32::consts::FRAC_PI_2));
        let end = r.v.truth().pose;
        let d_east = end[0] - start[0];
        let d_north = end[1] - start[1];
        let d_up = end[2] - start[2];
        // 6 s minus about one time constant of build-up (0.45 s + lag).
        assert!((d_north - 5.45).abs() < 0.3, "north {d_north}");
        assert!((d_east - 2.72).abs() < 0.2, "east {d_east}");
        assert!((d_up - 1.1).abs() < 0.15, "up {d_up}");
        assert!(end[3].abs() < 0.02, "yaw {}", end[3]);
        match r.v.message(r.t, ids::LOCAL_POSITION_NED) {
            Some(MavMessage::LOCAL_POSITION_NED(l)) => {
                assert!(
                    (l.vx - 1.0).abs() < 0.15 && (l.vy - 0.5).abs() < 0.15 && (l.vz + 0.2).abs() < 0.15,
                    "{l:?}"
                );
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn yaw_setpoint_turns_the_vehicle() {
        let mut r = Rig::new(AutopilotKind::Px4);
        r.takeoff_and_hover();
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(velocity_sp(0.0, 0.0, 0.0, 0.0)));
        assert_eq!(r.set_mode(6.0, 0.0), MavResult::MAV_RESULT_ACCEPTED);
        r.run_streaming(4.0, &velocity_sp(0.0, 0.0, 0.0, 0.0));
        // NED yaw 0 (north) is ENU yaw pi/2.
        let yaw = r.v.truth().pose[3];
        assert!((yaw - std::f64::consts::FRAC_PI_2).abs() < 0.05, "yaw {yaw}");
        match r.v.message(r.t, ids::ATTITUDE) {
            Some(MavMessage::ATTITUDE(a)) => assert!(a.yaw.abs() < 0.05, "{a:?}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn attitude_tilts_to_accelerate_and_levels_in_steady_flight() {
        let mut r = Rig::new(AutopilotKind::Px4);
        r.takeoff_and_hover();
        let att = |r: &Rig| match r.v.message(r.t, ids::ATTITUDE) {
            Some(MavMessage::ATTITUDE(a)) => a,
            other => panic!("{other:?}"),
        };
        assert!(att(&r).pitch.abs() < 0.01 && att(&r).roll.abs() < 0.01);
        // Facing east: east is forward, so speeding up pitches the nose down.
        let east = velocity_sp(0.0, 2.0, 0.0, std::f32::consts::FRAC_PI_2);
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(east.clone()));
        assert_eq!(r.set_mode(6.0, 0.0), MavResult::MAV_RESULT_ACCEPTED);
        r.run_streaming(0.3, &east);
        let a = att(&r);
        assert!(a.pitch < -0.1 && a.roll.abs() < 0.01, "{a:?}");
        r.run_streaming(5.0, &east);
        let a = att(&r);
        assert!(a.pitch.abs() < 0.01, "{a:?}");
        // North is to the left: rolling left (negative) to speed up that way.
        let north = velocity_sp(2.0, 2.0, 0.0, std::f32::consts::FRAC_PI_2);
        r.run_streaming(0.3, &north);
        let a = att(&r);
        assert!(a.roll < -0.1, "{a:?}");
        match r.v.message(r.t, ids::ATTITUDE_QUATERNION) {
            Some(MavMessage::ATTITUDE_QUATERNION(q)) => {
                let n = q.q1 * q.q1 + q.q2 * q.q2 + q.q3 * q.q3 + q.q4 * q.q4;
                assert!((n - 1.0).abs() < 1e-5, "{q:?}");
                // The x part carries the (negative) roll.
                assert!(q.q2 < 0.0, "{q:?}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn offboard_loss_holds_after_com_of_loss_t() {
        let mut r = Rig::new(AutopilotKind::Px4);
        r.takeoff_and_hover();
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(velocity_sp(0.5, 0.0, 0.0, 0.0)));
        assert_eq!(r.set_mode(6.0, 0.0), MavResult::MAV_RESULT_ACCEPTED);
        r.run(0.96);
        assert_eq!(r.v.mode_name(), "OFFBOARD");
        r.run(0.1);
        assert_eq!(r.v.mode_name(), "AUTO.LOITER");
        let mut ev = Vec::new();
        r.v.take_events(&mut ev);
        assert!(matches!(ev.first(), Some(MavMessage::STATUSTEXT(_))));
        // Hold: the vehicle stops near where it was.
        let p = r.v.truth().pose;
        r.run(4.0);
        let q = r.v.truth().pose;
        assert!((q - p).norm() < 0.6, "{p} -> {q}");
        // COM_OBL_RC_ACT = 4 lands instead.
        let mut r = Rig::new(AutopilotKind::Px4);
        r.v.sim_mut().set_param("COM_OBL_RC_ACT", 4.0).unwrap();
        r.takeoff_and_hover();
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(velocity_sp(0.0, 0.0, 0.0, 0.0)));
        assert_eq!(r.set_mode(6.0, 0.0), MavResult::MAV_RESULT_ACCEPTED);
        r.run(1.1);
        assert_eq!(r.v.mode_name(), "AUTO.LAND");
    }

    #[test]
    fn hold_land_and_auto_disarm() {
        let mut r = Rig::new(AutopilotKind::Px4);
        r.takeoff_and_hover();
        assert_eq!(r.set_mode(4.0, 3.0), MavResult::MAV_RESULT_ACCEPTED);
        // Disarm in the air is refused.
        assert_eq!(r.cmd(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7]), MavResult::MAV_RESULT_DENIED);
        assert_eq!(
            r.cmd(MavCmd::MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, f32::NAN, 0.0, 0.0, 0.0]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(r.v.mode_name(), "AUTO.LAND");
        assert_eq!(r.v.landed_state(), MavLandedState::MAV_LANDED_STATE_LANDING);
        r.run(4.5);
        assert!(r.v.sim().landed());
        assert_eq!(r.v.truth().pose[2], 0.0);
        assert!(r.v.armed(), "disarms COM_DISARM_LAND after touchdown");
        r.run(2.5);
        assert!(!r.v.armed());
        assert_eq!(
            r.cmd(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7]),
            MavResult::MAV_RESULT_ACCEPTED
        );
    }

    #[test]
    fn command_results() {
        let mut r = Rig::new(AutopilotKind::Px4);
        let nan = f32::NAN;
        // Take-off while disarmed; an unknown main mode; a mode needing RC.
        assert_eq!(
            r.cmd(MavCmd::MAV_CMD_NAV_TAKEOFF, [nan; 7]),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        assert_eq!(r.set_mode(42.0, 0.0), MavResult::MAV_RESULT_DENIED);
        assert_eq!(r.set_mode(1.0, 0.0), MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        // The packed word in param2 is cast to 0 and changes nothing.
        assert_eq!(r.set_mode(393216.0, 0.0), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(r.v.mode_name(), "AUTO.LOITER");
        assert_eq!(r.set_mode(3.0, 0.0), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(r.v.mode_name(), "POSCTL");
        assert_eq!(r.cmd(MavCmd::MAV_CMD_DO_REPOSITION, [0.0; 7]), MavResult::MAV_RESULT_UNSUPPORTED);
        assert_eq!(
            r.cmd(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [32.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(r.sched.interval_us(32), 100_000);
        assert_eq!(
            r.cmd(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [9999.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            MavResult::MAV_RESULT_UNSUPPORTED
        );
        let out = r.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 148.0,
            command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }));
        assert!(matches!(out.get(1), Some(MavMessage::AUTOPILOT_VERSION(_))), "{out:?}");
        let out = r.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 242.0,
            command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }));
        assert!(matches!(out.get(1), Some(MavMessage::HOME_POSITION(_))), "{out:?}");
        // Not for us: no reply at all.
        let out = r.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            param1: 1.0,
            target_system: 7,
            target_component: 1,
            ..Default::default()
        }));
        assert!(out.is_empty());
        assert!(!r.v.armed());
        assert_eq!(r.v.stats().wrong_target, 1);
    }

    #[test]
    fn bad_setpoints_never_reach_the_plant() {
        let mut r = Rig::new(AutopilotKind::Px4);
        r.takeoff_and_hover();
        let mut sp = velocity_sp(f32::NAN, 0.0, 0.0, 0.0);
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp.clone()));
        assert_eq!(r.v.stats().setpoints_invalid, 1);
        assert!(r.v.target().is_none());
        // Yaw only.
        sp.type_mask = PositionTargetTypemask::from_bits_truncate(0x0BFF);
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp.clone()));
        assert_eq!(r.v.stats().setpoints_invalid, 2);
        // Another frame: refused with a STATUSTEXT.
        let mut sp = velocity_sp(1.0, 0.0, 0.0, 0.0);
        sp.coordinate_frame = MavFrame::MAV_FRAME_LOCAL_ENU;
        let out = r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp));
        assert!(matches!(out.first(), Some(MavMessage::STATUSTEXT(_))));
        assert_eq!(r.v.stats().setpoints_bad_frame, 1);
        assert!(r.v.target().is_none());
        // Masked NaN fields are fine (MAVSDK leaves positions NaN).
        let mut sp = velocity_sp(1.0, 0.0, 0.0, 0.0);
        sp.x = f32::NAN;
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp));
        assert!(r.v.target().is_some());
        assert!(r.v.truth().is_finite());
    }

    #[test]
    fn body_ned_velocity_is_rotated_by_heading() {
        let mut r = Rig::new(AutopilotKind::Px4);
        r.takeoff_and_hover();
        // Heading at boot: ENU yaw 0 (facing east). Forward 1 m/s in FRD = east.
        let sp = SET_POSITION_TARGET_LOCAL_NED_DATA {
            vx: 1.0,
            type_mask: PositionTargetTypemask::from_bits_truncate(0x0DC7),
            coordinate_frame: MavFrame::MAV_FRAME_BODY_NED,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        };
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp.clone()));
        let tg = r.v.target().unwrap();
        assert!((tg.vel[0].unwrap() - 1.0).abs() < 1e-6 && tg.vel[1].unwrap().abs() < 1e-6, "{tg:?}");
        // A partly masked body velocity is dropped whole (PX4).
        let mut sp2 = sp;
        sp2.type_mask = PositionTargetTypemask::from_bits_truncate(0x0DC7 | 32);
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp2));
        assert_eq!(r.v.stats().setpoints_invalid, 1);
    }

    #[test]
    fn position_setpoints_are_flown() {
        let mut r = Rig::new(AutopilotKind::Px4);
        r.takeoff_and_hover();
        let sp = SET_POSITION_TARGET_LOCAL_NED_DATA {
            x: 3.0,
            y: -2.0,
            z: -4.0,
            type_mask: PositionTargetTypemask::from_bits_truncate(0x0DF8),
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        };
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp.clone()));
        assert_eq!(r.set_mode(6.0, 0.0), MavResult::MAV_RESULT_ACCEPTED);
        r.run_streaming(12.0, &sp);
        let p = r.v.truth().pose;
        // NED (3, -2, -4) is ENU (-2, 3, 4).
        assert!(
            (p[0] + 2.0).abs() < 0.1 && (p[1] - 3.0).abs() < 0.1 && (p[2] - 4.0).abs() < 0.1,
            "{p}"
        );
    }

    #[test]
    fn params_and_timesync_and_ping() {
        let mut r = Rig::new(AutopilotKind::Px4);
        let out = r.send(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }));
        assert_eq!(out.len(), px4::PARAMS.len());
        let out = r.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 2.0,
            target_system: 1,
            target_component: 1,
            param_id: "COM_OF_LOSS_T".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        assert!(matches!(&out[0], MavMessage::PARAM_VALUE(v) if v.param_value == 2.0));
        assert_eq!(r.v.params().get("COM_OF_LOSS_T"), 2.0);
        let out = r.send(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: "MIS_TAKEOFF_ALT".into(),
        }));
        assert!(matches!(&out[0], MavMessage::PARAM_VALUE(v) if v.param_value == 2.5));
        r.t = 3.0;
        let out = r.send(MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1: 12345,
            target_system: 0,
            target_component: 0,
        }));
        assert!(matches!(&out[0], MavMessage::TIMESYNC(ts) if ts.ts1 == 12345 && ts.tc1 == 3_000_000_000));
        let out = r.send(MavMessage::PING(PING_DATA {
            time_usec: 77,
            seq: 5,
            target_system: 0,
            target_component: 0,
        }));
        assert!(matches!(&out[0], MavMessage::PING(p) if p.seq == 5 && p.target_system == 245));
    }

    #[test]
    fn ardupilot_guided_takeoff_velocity_timeout_and_land() {
        let mut r = Rig::new(AutopilotKind::ArduPilot);
        assert_eq!(r.v.mode_name(), "STABILIZE");
        // Setpoints outside GUIDED are ignored.
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(velocity_sp(1.0, 0.0, 0.0, 0.0)));
        assert_eq!(r.v.stats().setpoints_wrong_mode, 1);
        assert_eq!(r.set_mode(4.0, 0.0), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(r.v.mode().custom_mode(), 4);
        assert_eq!(
            r.cmd(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0]),
            MavResult::MAV_RESULT_FAILED
        );
        assert_eq!(r.arm(), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(
            r.cmd(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        r.run(6.0);
        assert!((r.v.truth().pose[2] - 3.0).abs() < 0.15, "{}", r.v.truth().pose);
        assert_eq!(r.v.mode_name(), "GUIDED");
        // One velocity command, then silence: it flies for GUID_TIMEOUT, then stops.
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(velocity_sp(1.0, 0.0, 0.0, 0.0)));
        r.run(2.9);
        assert!(r.v.target().is_some());
        r.run(0.2);
        assert!(r.v.target().is_none());
        let p = r.v.truth().pose;
        r.run(3.0);
        let q = r.v.truth().pose;
        assert!((q[1] - p[1]).abs() < 0.6, "stops: {p} -> {q}");
        assert!(p[1] > 2.0, "flew north first: {p}");
        // Body frames the Copter accepts; others refused.
        let mut sp = velocity_sp(1.0, 0.0, 0.0, 0.0);
        sp.coordinate_frame = MavFrame::MAV_FRAME_BODY_OFFSET_NED;
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp.clone()));
        assert_eq!(r.v.stats().setpoints_bad_frame, 0);
        sp.coordinate_frame = MavFrame::MAV_FRAME_LOCAL_ENU;
        r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp));
        assert_eq!(r.v.stats().setpoints_bad_frame, 1);
        assert_eq!(r.set_mode(9.0, 0.0), MavResult::MAV_RESULT_ACCEPTED);
        r.run(8.0);
        assert!(!r.v.armed());
        assert_eq!(r.set_mode(6.0, 0.0), MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        assert_eq!(r.set_mode(8.0, 0.0), MavResult::MAV_RESULT_FAILED);
        match r.v.message(r.t, ids::HEARTBEAT) {
            Some(MavMessage::HEARTBEAT(h)) => {
                assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
                assert_eq!(h.custom_mode, 9);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn ardupilot_request_data_stream_sets_rates() {
        let mut r = Rig::new(AutopilotKind::ArduPilot);
        r.send(MavMessage::REQUEST_DATA_STREAM(REQUEST_DATA_STREAM_DATA {
            req_message_rate: 20,
            target_system: 1,
            target_component: 1,
            req_stream_id: MavDataStream::MAV_DATA_STREAM_POSITION,
            start_stop: 1,
        }));
        assert_eq!(r.sched.interval_us(ids::LOCAL_POSITION_NED), 50_000);
        // PX4 does not know the message.
        let mut p = Rig::new(AutopilotKind::Px4);
        p.send(MavMessage::REQUEST_DATA_STREAM(REQUEST_DATA_STREAM_DATA {
            req_message_rate: 20,
            target_system: 1,
            target_component: 1,
            req_stream_id: MavDataStream::MAV_DATA_STREAM_POSITION,
            start_stop: 1,
        }));
        assert_eq!(p.sched.interval_us(ids::LOCAL_POSITION_NED), 33_333);
        assert_eq!(p.v.stats().ignored, 1);
    }

    #[test]
    fn every_message_of_the_dialect_is_survived() {
        use mavlink::Message;
        for flavour in [AutopilotKind::Px4, AutopilotKind::ArduPilot] {
            let mut r = Rig::new(flavour);
            r.takeoff_or_skip();
            for id in 0..20_000u32 {
                if let Some(m) = MavMessage::default_message_from_id(id) {
                    r.send(m);
                    r.t += DT;
                    r.v.step(r.t, DT);
                }
            }
            assert!(r.v.truth().is_finite());
            assert!(r.v.truth().pose[2] >= 0.0);
            for id in 0..20_000u32 {
                let _ = r.v.message(r.t, id);
            }
        }
    }

    #[test]
    fn preflight_disarm_after_com_disarm_prflt() {
        let mut r = Rig::new(AutopilotKind::Px4);
        assert_eq!(r.arm(), MavResult::MAV_RESULT_ACCEPTED);
        r.run(9.9);
        assert!(r.v.armed());
        r.run(0.2);
        assert!(!r.v.armed());
    }

    /// The fuzz targets reset to one fresh vehicle per input with
    /// `clone_from`: after a flight, a parameter change and a mission, the
    /// reset vehicle must fly exactly as one just built.
    #[test]
    fn a_vehicle_reset_from_a_fresh_clone_flies_as_a_new_one() {
        let mut used = Rig::new(AutopilotKind::Px4);
        let fresh = used.v.clone();
        used.takeoff_and_hover();
        used.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 1.0,
            target_system: 1,
            target_component: 1,
            param_id: "MPC_XY_VEL_MAX".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        assert_eq!(used.v.params().get("MPC_XY_VEL_MAX"), 1.0);
        assert!(used.v.armed());

        used.v.clone_from(&fresh);
        used.sched = Scheduler::new(PX4_ONBOARD_DEFAULTS);
        used.t = 0.0;
        let mut new = Rig::new(AutopilotKind::Px4);
        assert!(!used.v.armed());
        assert_eq!(used.v.time(), 0.0);
        assert_eq!(used.v.mode_name(), new.v.mode_name());
        assert_eq!(used.v.stats(), new.v.stats());
        assert_eq!(used.v.params().get("MPC_XY_VEL_MAX"), new.v.params().get("MPC_XY_VEL_MAX"));
        assert_eq!(used.v.truth(), new.v.truth());

        // The same flight on both: the same state to the bit.
        for r in [&mut used, &mut new] {
            r.takeoff_and_hover();
            r.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(velocity_sp(0.0, 0.0, 0.0, 0.0)));
            assert_eq!(r.set_mode(6.0, 0.0), MavResult::MAV_RESULT_ACCEPTED);
            r.run_streaming(2.0, &velocity_sp(3.0, 0.0, 0.0, 0.0));
        }
        assert_eq!(used.v.truth(), new.v.truth());
        assert_eq!(used.v.stats(), new.v.stats());
        assert_eq!(used.v.mode_name(), "OFFBOARD");
    }
}
