//! What differs between autopilots ([`Backend`], pure) and the modes the
//! bridge asks them for.

use crate::config::companion::{AutopilotKind, StopAction};

/// Modes the bridge asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// OFFBOARD (PX4) or GUIDED (ArduPilot): the bridge's setpoints fly.
    Control,
    Hold,
    Land,
}

/// What differs between autopilots. Pure: no I/O.
pub trait Backend: Send + Sync + 'static {
    fn kind(&self) -> AutopilotKind;
    /// DO_SET_MODE params 1..3 for `mode` (`armed` sets the 128 flag where needed).
    fn set_mode_params(&self, mode: Mode, armed: bool) -> [f32; 3];
    /// Whether HEARTBEAT's `custom_mode` is `mode`.
    fn is_mode(&self, custom_mode: u32, mode: Mode) -> bool;
    /// Human name of a `custom_mode`.
    fn mode_name(&self, custom_mode: u32) -> String;
    /// `Some(params)` when the autopilot takes off by command (ArduPilot's
    /// NAV_TAKEOFF to `height_m`); `None` when the setpoints climb (PX4).
    fn takeoff_params(&self, height_m: f64) -> Option<[f32; 7]>;
    /// The message carrying the flight mode whose rate this autopilot lets
    /// a client raise (SET_MESSAGE_INTERVAL).
    fn mode_message_id(&self) -> u32;
    /// Messages the bridge asks for (id, Hz, name) to judge the position
    /// and see estimator resets: GPS_RAW_INT's fix on every autopilot.
    fn health_streams(&self) -> &'static [(u32, f64, &'static str)] {
        &[(24, 10.0, "GPS_RAW_INT")]
    }
}

/// Build the backend for `kind`.
pub fn backend_for(kind: AutopilotKind) -> Box<dyn Backend> {
    match kind {
        AutopilotKind::Px4 => Box::new(super::px4::Px4),
        AutopilotKind::ArduPilot => Box::new(super::ardupilot::ArduPilot),
    }
}

pub(super) fn stop_mode(action: StopAction) -> Mode {
    match action {
        StopAction::Hold => Mode::Hold,
        StopAction::Land => Mode::Land,
    }
}
