//! [`ArDroneVehicle`] as the vehicle seam ([`crate::backend::Vehicle`] and
//! its capabilities): each trait method is the vehicle's own step of the
//! same name. It has no state hook (its states are fused on the pose
//! link and only watched), no round-trip measure and no MAVLink frames.

use super::vehicle::{ArDroneVehicle, ArStatusWatch};
use crate::backend::{
    BackendError, BackendFuture, Capabilities, Command, ModeControl, PoseSource, ReadyOptions, SetpointSink, StatusLine, StatusSource,
    StatusWatch, Telemetry, Vehicle, VehicleStatus,
};
use crate::config::companion::StopAction;
use std::net::SocketAddr;
use std::time::{Duration, Instant};
use tokio::sync::watch;

impl StatusSource for ArStatusWatch {
    fn current(&self) -> VehicleStatus {
        ArStatusWatch::current(self)
    }

    fn changed(&mut self) -> BackendFuture<'_, ()> {
        Box::pin(ArStatusWatch::changed(self))
    }

    fn mark_seen(&mut self) {
        ArStatusWatch::mark_seen(self)
    }
}

impl PoseSource for ArDroneVehicle {
    fn telemetry(&self) -> watch::Receiver<Option<Telemetry>> {
        ArDroneVehicle::telemetry(self)
    }

    fn status(&self) -> StatusWatch {
        StatusWatch::new(self.status_watch())
    }

    fn states_received(&self) -> u64 {
        ArDroneVehicle::states_received(self)
    }
}

impl SetpointSink for ArDroneVehicle {
    fn send_command(&self, cmd: &Command) -> Result<Option<Instant>, BackendError> {
        ArDroneVehicle::send_command(self, cmd)
    }

    fn send_hover(&self, psi: f64, time_boot_ms: u32) -> Result<Option<Instant>, BackendError> {
        ArDroneVehicle::send_hover(self, psi, time_boot_ms)
    }
}

impl ModeControl for ArDroneVehicle {
    fn wait_ready<'a>(&'a self, opts: ReadyOptions, say: StatusLine<'a>) -> BackendFuture<'a, Telemetry> {
        Box::pin(ArDroneVehicle::wait_ready(self, opts, say))
    }

    fn take_control(&self) -> BackendFuture<'_, String> {
        Box::pin(ArDroneVehicle::take_control(self))
    }

    fn arm(&self) -> BackendFuture<'_, ()> {
        Box::pin(ArDroneVehicle::arm(self))
    }

    fn wait_armed(&self) -> BackendFuture<'_, ()> {
        Box::pin(ArDroneVehicle::wait_armed(self))
    }

    fn take_off(&self, height_m: f64) -> BackendFuture<'_, bool> {
        Box::pin(ArDroneVehicle::take_off(self, height_m))
    }

    fn request_stop(&self, action: StopAction) -> BackendFuture<'_, ()> {
        Box::pin(ArDroneVehicle::request_stop(self, action))
    }

    fn wait_stop(&self, action: StopAction) -> BackendFuture<'_, String> {
        Box::pin(ArDroneVehicle::wait_stop(self, action))
    }

    fn wait_landed(&self, timeout: Duration) -> BackendFuture<'_, VehicleStatus> {
        Box::pin(ArDroneVehicle::wait_landed(self, timeout))
    }

    fn disarm(&self) -> BackendFuture<'_, ()> {
        Box::pin(ArDroneVehicle::disarm(self))
    }

    fn emergency(&self) -> BackendFuture<'_, ()> {
        Box::pin(ArDroneVehicle::emergency(self))
    }
}

impl Vehicle for ArDroneVehicle {
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            velocity_setpoints: false,
            acceleration_feedforward: false,
            position_setpoints: false,
            state_hook: false,
            round_trip_time: false,
            takeoff: ArDroneVehicle::takeoff_style(self),
        }
    }

    fn local_addr(&self) -> Option<SocketAddr> {
        ArDroneVehicle::local_addr(self)
    }
}
