//! [`MavVehicle`]: a MAVLink autopilot and its client, the flight's steps
//! (wait ready, take control, arm, take off, stop, land, emergency).

use super::autopilot::{stop_mode, Backend, Mode};
use super::client::MavClient;
use super::status::{vehicle_status, AutopilotStatus, MavStatusWatch};
use crate::backend::{BackendError, Command, ReadyOptions, SetpointExtras, StatusLine, TakeoffStyle, Telemetry, VehicleStatus};
use crate::config::companion::{SetpointFrame, StopAction};
use crate::link::Sent;
use ::mavlink::dialects::common::*;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// A MAVLink autopilot and its client: the async operations of a flight.
pub struct MavVehicle {
    pub client: Arc<MavClient>,
    pub backend: Arc<dyn Backend>,
    frame: SetpointFrame,
}

impl MavVehicle {
    pub fn new(client: MavClient, backend: Box<dyn Backend>, frame: SetpointFrame) -> MavVehicle {
        MavVehicle {
            client: Arc::new(client),
            backend: Arc::from(backend),
            frame,
        }
    }

    pub fn mode_name(&self, s: &AutopilotStatus) -> String {
        self.backend.mode_name(s.custom_mode)
    }

    /// The autopilot is in the mode where our setpoints fly it.
    pub fn in_control_mode(&self, s: &AutopilotStatus) -> bool {
        s.last_heartbeat.is_some() && self.backend.is_mode(s.custom_mode, Mode::Control)
    }

    // ------------------------------------------------------------ the seam
    pub fn telemetry(&self) -> watch::Receiver<Option<Telemetry>> {
        self.client.telemetry()
    }

    pub fn status_watch(&self) -> MavStatusWatch {
        MavStatusWatch {
            rx: self.client.status(),
            backend: self.backend.clone(),
        }
    }

    pub fn states_received(&self) -> u64 {
        self.client.states_received()
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.client.local_addr()
    }

    /// The frame its velocity setpoints go in (position targets only in LOCAL_NED).
    pub fn setpoint_frame(&self) -> SetpointFrame {
        self.frame
    }

    pub fn takeoff_style(&self) -> TakeoffStyle {
        match self.backend.takeoff_params(1.0) {
            Some(_) => TakeoffStyle::ToHeight,
            None => TakeoffStyle::Setpoints,
        }
    }

    pub async fn wait_ready(&self, opts: ReadyOptions, say: StatusLine<'_>) -> Result<Telemetry, BackendError> {
        self.wait_ready_with(opts.timeout, opts.position_hz, opts.attitude_hz, opts.mode_hz, say)
            .await
    }

    /// OFFBOARD or GUIDED, confirmed by the HEARTBEAT.
    pub async fn take_control(&self) -> Result<String, BackendError> {
        let s = self.set_mode(Mode::Control).await?;
        Ok(self.mode_name(&s))
    }

    pub async fn wait_armed(&self) -> Result<(), BackendError> {
        self.client.wait_status(None, "armed", |s| s.armed).await.map(|_| ())
    }

    pub async fn take_off(&self, height_m: f64) -> Result<bool, BackendError> {
        self.takeoff(height_m).await
    }

    pub async fn request_stop(&self, action: StopAction) -> Result<(), BackendError> {
        self.request_mode(stop_mode(action)).await
    }

    pub async fn wait_stop(&self, action: StopAction) -> Result<String, BackendError> {
        let s = self.wait_mode(stop_mode(action)).await?;
        Ok(self.mode_name(&s))
    }

    pub async fn wait_landed(&self, timeout: Duration) -> Result<VehicleStatus, BackendError> {
        let s = self
            .client
            .wait_status(Some(timeout), "touchdown", |s| s.on_ground() || !s.armed)
            .await?;
        Ok(vehicle_status(&s, &*self.backend))
    }

    /// Not offered on MAVLink: flight termination drops the vehicle, and
    /// the autopilot's own failsafes are the better answer to an operator
    /// who interrupts twice.
    pub async fn emergency(&self) -> Result<(), BackendError> {
        Err(BackendError::Unsupported(
            "no emergency motor cut on a MAVLink autopilot; it holds or lands by its own failsafes".into(),
        ))
    }

    /// SET_POSITION_TARGET_LOCAL_NED in the configured frame, non-blocking.
    pub fn send_command(&self, cmd: &Command) -> Result<Option<Instant>, BackendError> {
        let (v, yaw_rate) = super::setpoint::setpoint_fields(self.frame, &cmd.v_body, cmd.psi);
        let (acc, position) = super::setpoint::extras_fields(&cmd.extras, self.frame, cmd.psi);
        let msg = self.client.setpoint(self.frame, v, yaw_rate, acc, position, cmd.time_boot_ms);
        match self.client.send(&msg)? {
            (Sent::Written, at) => Ok(Some(at)),
            (Sent::Dropped, _) => Ok(None),
        }
    }

    /// Zero velocity.
    pub fn send_hover(&self, psi: f64, time_boot_ms: u32) -> Result<Option<Instant>, BackendError> {
        self.send_command(&Command {
            v_body: crate::core::frames::Vec4::zeros(),
            extras: SetpointExtras::default(),
            psi,
            time_boot_ms,
        })
    }

    /// Ask for the simulator's ground truth (`truth.rs`) at `hz` and for the
    /// origin that places it. Only a SITL has it: a real autopilot refuses
    /// the stream or never sends it, and the summary then has no truth.
    async fn request_truth(&self, hz: f64) {
        let (id, name) = super::truth::truth_message(self.backend.kind());
        if let Err(e) = self.client.set_message_interval(id, hz).await {
            tracing::debug!(error = %e, "SET_MESSAGE_INTERVAL {name} {hz} Hz: no ground truth from this autopilot");
        }
        self.request_truth_origin().await;
    }

    async fn request_truth_origin(&self) {
        let params = [super::truth::GPS_GLOBAL_ORIGIN_ID as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        if let Err(e) = self.client.command(MavCmd::MAV_CMD_REQUEST_MESSAGE, params).await {
            tracing::debug!(error = %e, "REQUEST_MESSAGE GPS_GLOBAL_ORIGIN");
        }
    }

    /// Wait for the autopilot's HEARTBEAT, request the streams, then wait for
    /// a position; a status line every 5 s while waiting. `timeout` None = forever.
    pub async fn wait_ready_with(
        &self,
        timeout: Option<Duration>,
        local_position_hz: f64,
        attitude_hz: f64,
        mode_hz: f64,
        say: StatusLine<'_>,
    ) -> Result<Telemetry, BackendError> {
        let start = crate::clock::now();
        let deadline = timeout.map(|t| start + t);
        let left = |what: &str| -> Result<Duration, BackendError> {
            match deadline {
                None => Ok(Duration::from_secs(5)),
                Some(d) => {
                    let now = crate::clock::now();
                    if now >= d {
                        Err(BackendError::Timeout {
                            after: timeout.unwrap_or_default(),
                            what: what.to_string(),
                        })
                    } else {
                        Ok((d - now).min(Duration::from_secs(5)))
                    }
                }
            }
        };
        say(&format!("waiting for the autopilot's HEARTBEAT on {}", self.client.link().url()));
        loop {
            let wait = left("the autopilot's HEARTBEAT")?;
            match self
                .client
                .wait_status(Some(wait), "heartbeat", |s| s.last_heartbeat.is_some())
                .await
            {
                Ok(s) => {
                    say(&format!(
                        "autopilot {} found (system {}, mode {})",
                        self.backend.kind().name(),
                        s.system_id,
                        self.mode_name(&s)
                    ));
                    break;
                }
                Err(BackendError::Timeout { .. }) => say(&format!(
                    "still waiting for the autopilot's HEARTBEAT ({:.0} s)",
                    crate::clock::since(start).as_secs_f64()
                )),
                Err(e) => return Err(e),
            }
        }
        let mode_id = self.backend.mode_message_id();
        let mode_name = if mode_id == 0 { "HEARTBEAT" } else { "CURRENT_MODE" };
        let request = || async {
            for (id, hz, name) in [
                (ATTITUDE_ID, attitude_hz, "ATTITUDE"),
                (LOCAL_POSITION_NED_ID, local_position_hz, "LOCAL_POSITION_NED"),
                // A pilot's mode switch is then seen within about one tick.
                (mode_id, mode_hz, mode_name),
            ] {
                if let Err(e) = self.client.set_message_interval(id, hz).await {
                    // Not fatal: the default streams may do; the wait below tells.
                    tracing::warn!(error = %e, "SET_MESSAGE_INTERVAL {name} {hz} Hz");
                }
            }
            for &(id, hz, name) in self.backend.health_streams() {
                // Without them the position's loss is seen only through the
                // autopilot's own failsafe.
                if let Err(e) = self.client.set_message_interval(id, hz).await {
                    tracing::info!(error = %e, "SET_MESSAGE_INTERVAL {name} {hz} Hz");
                }
            }
            self.request_truth(local_position_hz).await;
        };
        request().await;
        let mut telemetry = self.client.telemetry();
        let mut last_request = crate::clock::now();
        loop {
            let newest = *telemetry.borrow_and_update();
            if let Some(t) = newest {
                say("local position valid");
                // The estimator's origin is set by now (ArduPilot sets it
                // with its first GNSS fix, after the first request).
                self.request_truth_origin().await;
                return Ok(t);
            }
            let wait = left("a valid local position")?;
            match tokio::time::timeout(wait, telemetry.changed()).await {
                Ok(Ok(())) => {}
                Ok(Err(_)) => return Err(BackendError::Closed),
                Err(_) => {
                    say(&format!(
                        "waiting for a valid local position (EKF): no LOCAL_POSITION_NED yet after {:.0} s",
                        crate::clock::since(start).as_secs_f64()
                    ));
                    // ArduPilot streams only when asked and may have been
                    // rebooting when we asked: ask again now and then.
                    if crate::clock::since(last_request) >= Duration::from_secs(10) {
                        request().await;
                        last_request = crate::clock::now();
                    }
                }
            }
        }
    }

    /// DO_SET_MODE, then wait until the HEARTBEAT shows the mode (`STATUS_WAIT`).
    pub async fn set_mode(&self, mode: Mode) -> Result<AutopilotStatus, BackendError> {
        self.request_mode(mode).await?;
        self.wait_mode(mode).await
    }

    /// DO_SET_MODE until ACKed.
    pub async fn request_mode(&self, mode: Mode) -> Result<(), BackendError> {
        let armed = self.client.status.borrow().armed;
        let p = self.backend.set_mode_params(mode, armed);
        let sent = self
            .client
            .command(MavCmd::MAV_CMD_DO_SET_MODE, [p[0], p[1], p[2], 0.0, 0.0, 0.0, 0.0])
            .await;
        self.confirmed_by_heartbeat(sent, |s| self.backend.is_mode(s.custom_mode, mode))
            .await
    }

    /// A command whose every ACK was lost may still have been carried out:
    /// the HEARTBEAT is the autopilot's own word on the mode and the arming
    /// state. After `NoAnswer`, wait one more HEARTBEAT period for it to show
    /// the wanted state and count that as accepted (on a link losing 30 %
    /// each way, four round trips all fail 7 % of the time; the HEARTBEAT
    /// settles it). Any other outcome is returned as it is.
    async fn confirmed_by_heartbeat(
        &self,
        sent: Result<(), BackendError>,
        done: impl FnMut(&AutopilotStatus) -> bool,
    ) -> Result<(), BackendError> {
        match sent {
            Err(e @ BackendError::NoAnswer { .. }) => match self.client.wait_status(Some(HEARTBEAT_CONFIRM_WAIT), "", done).await {
                Ok(_) => {
                    tracing::info!(error = %e, "no COMMAND_ACK came back, but the HEARTBEAT shows it done");
                    Ok(())
                }
                Err(_) => Err(e),
            },
            other => other,
        }
    }

    /// Wait until the HEARTBEAT shows `mode` (see [`STATUS_WAIT`]).
    pub async fn wait_mode(&self, mode: Mode) -> Result<AutopilotStatus, BackendError> {
        self.client
            .wait_status(Some(STATUS_WAIT), &format!("the HEARTBEAT to show {mode:?}"), |s| {
                self.backend.is_mode(s.custom_mode, mode)
            })
            .await
    }

    pub async fn arm(&self) -> Result<(), BackendError> {
        let sent = self
            .client
            .command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            .await;
        self.confirmed_by_heartbeat(sent, |s| s.armed).await?;
        self.client
            .wait_status(Some(STATUS_WAIT), "the HEARTBEAT to show armed", |s| s.armed)
            .await
            .map(|_| ())
    }

    pub async fn disarm(&self) -> Result<(), BackendError> {
        let sent = self
            .client
            .command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            .await;
        self.confirmed_by_heartbeat(sent, |s| !s.armed).await?;
        self.client
            .wait_status(Some(STATUS_WAIT), "the HEARTBEAT to show disarmed", |s| !s.armed)
            .await
            .map(|_| ())
    }

    /// The autopilot's own take-off, if it has one (ArduPilot). Returns whether one was commanded.
    pub async fn takeoff(&self, height_m: f64) -> Result<bool, BackendError> {
        match self.backend.takeoff_params(height_m) {
            None => Ok(false),
            Some(p) => {
                self.client.command(MavCmd::MAV_CMD_NAV_TAKEOFF, p).await?;
                Ok(true)
            }
        }
    }
}

/// How long an accepted arm, disarm or mode command may take to show in the
/// HEARTBEAT. Autopilots send it at 1 Hz, so this is five of them: over a link
/// that loses 30 % of the downlink, three in a row go missing 2.7 % of the
/// time, five 0.2 %.
const STATUS_WAIT: Duration = Duration::from_secs(5);

/// After a command's ACKs were all lost: one HEARTBEAT period and a half.
const HEARTBEAT_CONFIRM_WAIT: Duration = Duration::from_millis(1500);

const ATTITUDE_ID: u32 = 30;
const LOCAL_POSITION_NED_ID: u32 = 32;
