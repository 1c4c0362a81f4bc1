//! Flight modes on request: by mode, by name, and by MAVLink's custom mode
//! (PX4's main and sub mode, ArduPilot's copter mode number).

use super::replies::result;
use super::Vehicle;
use crate::sitl::ardupilot::CopterMode;
use crate::sitl::px4::{ModeRequest, Px4Mode};
use crate::sitl::sim_vehicle::Mode;
use crate::sitl::{px4, AutopilotKind};
use mavlink::dialects::common::*;

impl Vehicle {
    /// Enter `mode` if the flavour's rules allow it now.
    pub fn request_mode(&mut self, t: f64, mode: Mode) -> MavResult {
        result(self.sim.request_mode(t, mode))
    }

    /// Mode by name, as a pilot or ground station would pick it.
    pub fn request_mode_by_name(&mut self, t: f64, name: &str) -> MavResult {
        result(self.sim.request_mode_by_name(t, name))
    }

    pub(super) fn request_custom_mode(&mut self, t: f64, base_mode: u8, custom_main: f32, custom_sub: f32) -> MavResult {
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
}
