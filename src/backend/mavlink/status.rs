//! The autopilot's state as its HEARTBEAT tells it, and that state seen
//! through the seam's [`VehicleStatus`].

use super::autopilot::{Backend, Mode};
use crate::backend::{BackendError, VehicleStatus};
use ::mavlink::dialects::common::*;
use std::sync::Arc;
use std::time::Instant;
use tokio::sync::watch;

/// The autopilot's state as its HEARTBEAT and EXTENDED_SYS_STATE tell it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AutopilotStatus {
    pub last_heartbeat: Option<Instant>,
    pub heartbeats: u64,
    pub system_id: u8,
    pub custom_mode: u32,
    pub base_mode: u8,
    pub armed: bool,
    pub landed: Option<MavLandedState>,
    /// Mode commands (DO_SET_MODE, LAND, RTL, ...) the autopilot ACCEPTED
    /// from someone else, as far as their ACKs reach this link: each one
    /// means the mode has probably left ours before a HEARTBEAT says so.
    pub foreign_mode_commands: u64,
    /// What the last of them was, for the failsafe's message.
    pub foreign_mode_command: Option<String>,
    /// Why the position cannot be flown on now (see `receiver::Health`).
    pub position_invalid: Option<(String, Instant)>,
    /// Reboots seen and what showed the last.
    pub reboots: u64,
    pub last_reboot: Option<String>,
}

impl AutopilotStatus {
    pub fn on_ground(&self) -> bool {
        self.landed == Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND)
    }
}

/// [`AutopilotStatus`] seen through the seam's [`VehicleStatus`].
pub struct MavStatusWatch {
    pub(super) rx: watch::Receiver<AutopilotStatus>,
    pub(super) backend: Arc<dyn Backend>,
}

impl MavStatusWatch {
    pub fn current(&self) -> VehicleStatus {
        vehicle_status(&self.rx.borrow(), &*self.backend)
    }

    pub async fn changed(&mut self) -> Result<(), BackendError> {
        self.rx.changed().await.map_err(|_| BackendError::Closed)
    }

    pub fn mark_seen(&mut self) {
        self.rx.borrow_and_update();
    }
}

pub(super) fn vehicle_status(s: &AutopilotStatus, backend: &dyn Backend) -> VehicleStatus {
    VehicleStatus {
        heard: s.heartbeats > 0,
        armed: s.armed,
        in_control: s.last_heartbeat.is_some() && backend.is_mode(s.custom_mode, Mode::Control),
        on_ground: s.on_ground(),
        mode: backend.mode_name(s.custom_mode),
        mode_changes_by_others: s.foreign_mode_commands,
        last_mode_change_by_other: s.foreign_mode_command.clone(),
        position_invalid: s.position_invalid.clone(),
        reboots: s.reboots,
        last_reboot: s.last_reboot.clone(),
        last_heartbeat: s.last_heartbeat,
        holding: s.last_heartbeat.is_some() && backend.is_mode(s.custom_mode, Mode::Hold),
        landing: s.last_heartbeat.is_some() && backend.is_mode(s.custom_mode, Mode::Land),
    }
}
