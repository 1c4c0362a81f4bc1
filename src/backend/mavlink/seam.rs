//! [`MavVehicle`] and [`MavClient`] as the vehicle seam
//! ([`crate::backend::Vehicle`] and its capabilities): each trait method is
//! the vehicle's own step of the same name.

use super::client::MavClient;
use super::status::MavStatusWatch;
use super::vehicle::MavVehicle;
use crate::backend::{
    BackendError, BackendFuture, Capabilities, Command, ModeControl, PoseSource, RawFrameIn, RawFrameObserver, RawFramePort, ReadyOptions,
    SetpointSink, StateHook, StatusLine, StatusSource, StatusWatch, Telemetry, Truth, Vehicle, VehicleStatus,
};
use crate::codec::mavlink::{Frame, RawFrame};
use crate::config::companion::{SetpointFrame, StopAction};
use ::mavlink::Message;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;

impl StatusSource for MavStatusWatch {
    fn current(&self) -> VehicleStatus {
        MavStatusWatch::current(self)
    }

    fn changed(&mut self) -> BackendFuture<'_, ()> {
        Box::pin(MavStatusWatch::changed(self))
    }

    fn mark_seen(&mut self) {
        MavStatusWatch::mark_seen(self)
    }
}

impl PoseSource for MavVehicle {
    fn telemetry(&self) -> watch::Receiver<Option<Telemetry>> {
        self.client.telemetry()
    }

    fn truth(&self) -> watch::Receiver<Option<Truth>> {
        self.client.truth()
    }

    fn set_state_hook(&self, hook: Option<StateHook>) -> bool {
        self.client.set_state_hook(hook);
        true
    }

    fn status(&self) -> StatusWatch {
        StatusWatch::new(self.status_watch())
    }

    fn states_received(&self) -> u64 {
        self.client.states_received()
    }
}

impl SetpointSink for MavVehicle {
    fn send_command(&self, cmd: &Command) -> Result<Option<Instant>, BackendError> {
        MavVehicle::send_command(self, cmd)
    }

    fn send_hover(&self, psi: f64, time_boot_ms: u32) -> Result<Option<Instant>, BackendError> {
        MavVehicle::send_hover(self, psi, time_boot_ms)
    }
}

impl ModeControl for MavVehicle {
    fn wait_ready<'a>(&'a self, opts: ReadyOptions, say: StatusLine<'a>) -> BackendFuture<'a, Telemetry> {
        Box::pin(MavVehicle::wait_ready(self, opts, say))
    }

    fn take_control(&self) -> BackendFuture<'_, String> {
        Box::pin(MavVehicle::take_control(self))
    }

    fn arm(&self) -> BackendFuture<'_, ()> {
        Box::pin(MavVehicle::arm(self))
    }

    fn wait_armed(&self) -> BackendFuture<'_, ()> {
        Box::pin(MavVehicle::wait_armed(self))
    }

    fn take_off(&self, height_m: f64) -> BackendFuture<'_, bool> {
        Box::pin(MavVehicle::take_off(self, height_m))
    }

    fn request_stop(&self, action: StopAction) -> BackendFuture<'_, ()> {
        Box::pin(MavVehicle::request_stop(self, action))
    }

    fn wait_stop(&self, action: StopAction) -> BackendFuture<'_, String> {
        Box::pin(MavVehicle::wait_stop(self, action))
    }

    fn wait_landed(&self, timeout: Duration) -> BackendFuture<'_, VehicleStatus> {
        Box::pin(MavVehicle::wait_landed(self, timeout))
    }

    fn disarm(&self) -> BackendFuture<'_, ()> {
        Box::pin(MavVehicle::disarm(self))
    }

    fn emergency(&self) -> BackendFuture<'_, ()> {
        Box::pin(MavVehicle::emergency(self))
    }
}

impl Vehicle for MavVehicle {
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            velocity_setpoints: true,
            acceleration_feedforward: true,
            position_setpoints: self.setpoint_frame() == SetpointFrame::LocalNed,
            state_hook: true,
            round_trip_time: true,
            takeoff: MavVehicle::takeoff_style(self),
        }
    }

    fn local_addr(&self) -> Option<SocketAddr> {
        self.client.local_addr()
    }

    fn link_rtt_ms(&self) -> Vec<f64> {
        self.client.rtt_samples()
    }

    fn raw_frames(&self) -> Option<Arc<dyn RawFramePort>> {
        Some(self.client.clone())
    }
}

impl RawFramePort for MavClient {
    fn observe(&self, observer: Option<RawFrameObserver>) {
        match observer {
            None => {
                self.clear_observer();
                self.link().set_unknown_observer(None);
            }
            Some(obs) => {
                let known = obs.clone();
                self.set_observer(Arc::new(move |f: &Frame| {
                    known(&RawFrameIn {
                        raw: &f.raw,
                        source: (f.header.system_id as u8, f.header.component_id),
                        msg_id: f.message.message_id(),
                        target: crate::codec::targets::message_target(&f.message),
                    })
                }));
                // Ids our dialect does not know (ArduPilot's EKF_STATUS_REPORT...):
                // their target from the dialect's offsets.
                self.link().set_unknown_observer(Some(Arc::new(move |f: &RawFrame| {
                    obs(&RawFrameIn {
                        raw: &f.raw,
                        source: (f.header.system_id as u8, f.header.component_id),
                        msg_id: f.msg_id,
                        target: crate::codec::targets::raw_target(f.msg_id, &f.raw),
                    })
                })));
            }
        }
    }

    fn send_raw(&self, raw: &[u8]) -> Result<(), BackendError> {
        MavClient::send_raw(self, raw).map(|_| ()).map_err(BackendError::from)
    }

    fn vehicle_system(&self) -> Option<u8> {
        Some(self.target_system()).filter(|s| *s != 0)
    }
}
