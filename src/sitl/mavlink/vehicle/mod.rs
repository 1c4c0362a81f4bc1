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
//!
//! One concept a file: this one the vehicle, its counters and its physics
//! step; `messages.rs` (incoming messages), `commands.rs` (COMMAND_LONG and
//! COMMAND_INT), `modes.rs` (mode requests), `setpoints.rs` (position
//! targets), `telemetry.rs` (the messages built from the state),
//! `replies.rs` (COMMAND_ACK, STATUSTEXT), and `tests.rs`.

// PX4 and MAVSDK still speak what the dialect marks deprecated (PING,
// SET_MODE, MAV_FRAME_BODY_NED, GET_MESSAGE_INTERVAL): a stand-in must too.
#![allow(deprecated)]

mod commands;
mod messages;
mod modes;
mod replies;
mod setpoints;
mod telemetry;
#[cfg(test)]
mod tests;

pub use replies::statustext;

use crate::config::CommandScale;
use crate::core::model::{VehicleState, Xi};
use crate::core::plant::PlantConfig;
use crate::sitl::mavlink::mission_server::MissionServer;
use crate::sitl::mavlink::params::ParamEncoding;
use crate::sitl::params::{ParamError, Params};
use crate::sitl::sim_vehicle::{Mode, Notice, SimVehicle, Target};
use crate::sitl::AutopilotKind;
use mavlink::dialects::common::*;
use replies::severity;

/// Component id of the autopilot.
pub const AUTOPILOT_COMPONENT: u8 = 1;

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
    /// Estimator faults a test injects: the reported position's offset from
    /// the truth (ENU, m: a reset or a GNSS jump), the resets counted (PX4's
    /// ODOMETRY `reset_counter`), and since when the GNSS fix is lost.
    estimate_offset: [f64; 3],
    reset_counter: u8,
    gnss_lost_since: Option<f64>,
    gnss_failsafe_done: bool,
}

/// How long a lost GNSS fix lasts before the vehicle's own failsafe lands
/// it from the external-control mode (PX4's and ArduPilot's act within
/// seconds, by their estimators' timeouts; one second here).
const GNSS_FAILSAFE_S: f64 = 1.0;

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
            estimate_offset: [0.0; 3],
            reset_counter: 0,
            gnss_lost_since: None,
            gnss_failsafe_done: false,
        }
    }

    /// The estimator steps its position by `delta` (ENU, m) without the
    /// vehicle moving, and counts a reset.
    pub fn shift_estimate(&mut self, delta: [f64; 3]) {
        for (o, d) in self.estimate_offset.iter_mut().zip(delta) {
            *o += d;
        }
        self.reset_counter = self.reset_counter.wrapping_add(1);
    }

    /// The GNSS fix is lost (`true`) or back, at time `t`.
    pub fn set_gnss_lost(&mut self, t: f64, lost: bool) {
        self.gnss_lost_since = if lost { self.gnss_lost_since.or(Some(t)) } else { None };
        if !lost {
            self.gnss_failsafe_done = false;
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
        let gnss_lost_long = self.gnss_lost_since.is_some_and(|since| t - since >= GNSS_FAILSAFE_S);
        if gnss_lost_long && !self.gnss_failsafe_done && self.sim.armed() && self.sim.in_external_control() {
            self.gnss_failsafe_done = true;
            let land = match self.flavour() {
                AutopilotKind::Px4 => "AUTO.LAND",
                AutopilotKind::ArduPilot => "LAND",
            };
            tracing::info!(t, "GNSS lost: the vehicle's failsafe lands it");
            self.sim.request_mode_by_name(t, land);
        }
        self.mission_retries.extend(self.missions.poll(t).into_iter().map(|(_, m)| m));
    }

    /// The stored plan of one kind, as uploaded by a ground station.
    pub fn mission_plan(&self, kind: MavMissionType) -> &[MISSION_ITEM_INT_DATA] {
        self.missions.plan(kind)
    }

    fn for_us(&self, system: u8, component: u8) -> bool {
        (system == 0 || system == self.sysid) && (component == 0 || component == AUTOPILOT_COMPONENT)
    }
}
