//! The sequencer walks the flight (wait, stream, mode, arm, climb,
//! mission, land, disarm) with async commands and tells the tick what to
//! send through a watch of [`Phase`].

use super::events::{EventKind, EventLog};
use super::tick::{Phase, TickEvent};
use super::RuntimeError;
use crate::backend::{BackendError, ReadyOptions, TakeoffStyle, Telemetry, Vehicle};
use crate::config::companion::{CompanionConfig, Geofence, StopAction};
use crate::core::frames::Vec4;
use crate::core::trajectory::Trajectory;
use crate::mission::{Mission, MissionEnd, PlacedMission};
use std::sync::{Arc, OnceLock};
use std::time::Duration;
use tokio::sync::{mpsc, watch};

/// Rounds of command attempts the hand-over to HOLD or LAND gets.
const STOP_ROUNDS: u32 = 3;

pub(super) enum Ending {
    Completed,
    /// A ground station's abort command: zero velocity, then hold.
    Abort,
    ControlLost(String),
    StaleHold,
    /// The position cannot be flown on (GNSS lost): the tick went silent.
    PositionInvalid(String),
    /// The autopilot rebooted: nothing more is commanded.
    Rebooted(String),
    Signal(&'static str),
}

/// The tick's events that end the flight, as its ending.
fn ending_of(event: &TickEvent) -> Option<Ending> {
    match event {
        TickEvent::ControlLost(why) => Some(Ending::ControlLost(why.clone())),
        TickEvent::StaleHold => Some(Ending::StaleHold),
        TickEvent::PositionInvalid(why) => Some(Ending::PositionInvalid(why.clone())),
        TickEvent::Rebooted(why) => Some(Ending::Rebooted(why.clone())),
        TickEvent::ApproachDone | TickEvent::MissionDone => None,
    }
}

pub(super) struct Sequencer<'a> {
    pub(super) cfg: &'a CompanionConfig,
    pub(super) vehicle: &'a dyn Vehicle,
    pub(super) phase: &'a watch::Sender<Phase>,
    pub(super) say: &'a (dyn Fn(&str) + Send + Sync),
    pub(super) fence: &'a OnceLock<Geofence>,
    pub(super) zeros: watch::Receiver<(u64, bool)>,
    pub(super) timeline: &'a EventLog,
}

/// Pause between arm attempts while the vehicle is not ready.
const ARM_RETRY: Duration = Duration::from_secs(1);

/// A failsafe event cut a step of the sequence short.
enum Interrupt {
    Ending(Ending),
    Error(BackendError),
}

impl From<BackendError> for Interrupt {
    fn from(e: BackendError) -> Interrupt {
        Interrupt::Error(e)
    }
}

impl Sequencer<'_> {
    pub(super) fn set_phase(&self, p: Phase) {
        // The tick holds a receiver until the end; a send error means it is gone.
        let _ = self.phase.send(p);
    }

    pub(super) async fn run(&self, mission: &Mission, events: &mut mpsc::UnboundedReceiver<TickEvent>) -> Result<Ending, RuntimeError> {
        match self.sequence(mission, events).await {
            Ok(()) => Ok(Ending::Completed),
            Err(Interrupt::Ending(e)) => Ok(e),
            Err(Interrupt::Error(e)) => Err(e.into()),
        }
    }

    /// Run `fut` unless a tick event ends the flight first; `want` is the
    /// event that completes it instead (if any).
    async fn guarded<T>(
        &self,
        events: &mut mpsc::UnboundedReceiver<TickEvent>,
        fut: impl std::future::Future<Output = Result<T, BackendError>>,
    ) -> Result<T, Interrupt> {
        tokio::pin!(fut);
        loop {
            tokio::select! {
                r = &mut fut => return r.map_err(Interrupt::Error),
                ev = events.recv() => match ev {
                    Some(e) => match ending_of(&e) {
                        Some(ending) => return Err(Interrupt::Ending(ending)),
                        None => tracing::debug!(?e, "event ignored in this step"),
                    },
                    None => return Err(Interrupt::Error(BackendError::Closed)),
                }
            }
        }
    }

    /// Arm, asking again every [`ARM_RETRY`] while the vehicle answers "not
    /// yet" (PX4 right after boot: TEMPORARILY_REJECTED until its heading
    /// estimate settles), for at most `flight.arm_timeout_s`. Each new reason
    /// is shown once on the status line and logged as an `arm_waiting` event.
    async fn arm_when_ready(&self) -> Result<(), BackendError> {
        let t0 = crate::clock::now();
        let mut last_reason: Option<String> = None;
        loop {
            match self.vehicle.arm().await {
                Err(BackendError::Refused {
                    command,
                    result,
                    not_ready: true,
                }) if crate::clock::since(t0) < self.cfg.arm_timeout => {
                    let waited_s = crate::clock::since(t0).as_secs_f64();
                    if last_reason.as_deref() != Some(result.as_str()) {
                        (self.say)(&format!(
                            "vehicle not ready to arm ({result}); asking again every {:.0} s for up to {:.0} s",
                            ARM_RETRY.as_secs_f64(),
                            self.cfg.arm_timeout.as_secs_f64()
                        ));
                        self.timeline.emit(EventKind::ArmWaiting {
                            command,
                            reason: result.clone(),
                            waited_s,
                        });
                        last_reason = Some(result);
                    }
                    tokio::time::sleep(ARM_RETRY).await;
                }
                // Over a lossy link the vehicle's answer (a refusal: PX4
                // refuses OFFBOARD arming while the setpoints it got are
                // stale) may be lost four times, and the HEARTBEAT then
                // shows it unarmed: ask again, as for "not yet".
                Err(e @ (BackendError::NoAnswer { .. } | BackendError::Timeout { .. }))
                    if crate::clock::since(t0) < self.cfg.arm_timeout =>
                {
                    tracing::warn!(error = %e, "arming unconfirmed; asking again");
                    tokio::time::sleep(ARM_RETRY).await;
                }
                Err(BackendError::Refused {
                    command,
                    result,
                    not_ready: true,
                }) => {
                    return Err(BackendError::Refused {
                        command,
                        result: format!(
                            "{result}; still not ready after {:.0} s (flight.arm_timeout_s)",
                            crate::clock::since(t0).as_secs_f64()
                        ),
                        not_ready: true,
                    })
                }
                other => return other,
            }
        }
    }

    async fn wait_event(&self, events: &mut mpsc::UnboundedReceiver<TickEvent>, want: TickEvent) -> Result<(), Interrupt> {
        loop {
            match events.recv().await {
                Some(e) if e == want => return Ok(()),
                Some(e) => match ending_of(&e) {
                    Some(ending) => return Err(Interrupt::Ending(ending)),
                    None => tracing::debug!(?e, "event ignored while waiting"),
                },
                None => return Err(Interrupt::Error(BackendError::Closed)),
            }
        }
    }

    fn newest(&self) -> Option<Telemetry> {
        *self.vehicle.telemetry().borrow()
    }

    async fn sequence(&self, mission: &Mission, events: &mut mpsc::UnboundedReceiver<TickEvent>) -> Result<(), Interrupt> {
        let (home, placed) = self.link_up(mission).await?;
        let start = placed.start_pose();
        let style = self.vehicle.takeoff_style();
        self.take_control(style).await?;
        self.arm(events).await?;
        match style {
            TakeoffStyle::OwnHover => self.own_hover(events, start[2] - home[2]).await?,
            TakeoffStyle::ToHeight => self.take_off_to_height(events, home[2], (start[2] - home[2]).max(0.5)).await?,
            TakeoffStyle::Setpoints => {}
        }
        self.climb_to_start(events, home, start).await?;
        self.fly_mission(events, mission, placed).await?;
        let action = match mission.end {
            MissionEnd::Land => StopAction::Land,
            MissionEnd::Hold => StopAction::Hold,
        };
        self.set_phase(Phase::Zero { guarded: true });
        self.stop(action).await.map_err(Interrupt::Error)?;
        Ok(())
    }

    /// Wait for the vehicle and its first state; place the mission and the
    /// geofence where it stands.
    async fn link_up(&self, mission: &Mission) -> Result<(Vec4, Arc<PlacedMission>), Interrupt> {
        let ready = ReadyOptions {
            timeout: self.cfg.wait_timeout,
            position_hz: self.cfg.local_position_hz,
            attitude_hz: self.cfg.attitude_hz,
            mode_hz: self.cfg.mode_hz,
        };
        let first = self.vehicle.wait_ready(ready, self.say).await?;
        let home = first.state.pose;
        let status = self.vehicle.current_status();
        self.timeline.emit(EventKind::LinkUp {
            detail: format!(
                "vehicle heard in mode {}, first state at ({:.2}, {:.2}, {:.2}) m",
                status.mode, home[0], home[1], home[2]
            ),
        });
        let placed = Arc::new(PlacedMission::new(mission, &home));
        if let Some(f) = self.cfg.geofence {
            // The box is written relative to the start point, like the mission.
            let local = Geofence {
                min: std::array::from_fn(|i| f.min[i] + home[i]),
                max: std::array::from_fn(|i| f.max[i] + home[i]),
                lookahead_s: f.lookahead_s,
                brake_s: f.brake_s,
            };
            let _ = self.fence.set(local);
        }
        let start = placed.start_pose();
        (self.say)(&format!(
            "home at ({:.2}, {:.2}, {:.2}) m, yaw {:.0} deg; mission start at ({:.2}, {:.2}, {:.2}) m",
            home[0],
            home[1],
            home[2],
            home[3].to_degrees(),
            start[0],
            start[1],
            start[2]
        ));
        Ok((home, placed))
    }

    /// The control mode, after the setpoint stream a vehicle that climbs on
    /// setpoints needs first (PX4 refuses OFFBOARD without one).
    async fn take_control(&self, style: TakeoffStyle) -> Result<(), Interrupt> {
        if style == TakeoffStyle::Setpoints {
            self.set_phase(Phase::Zero { guarded: false });
            self.timeline.emit(EventKind::StreamStarted { rate_hz: self.cfg.rate_hz });
            (self.say)(&format!("streaming setpoints for {:.1} s", self.cfg.flight.preflight_stream_s));
            tokio::time::sleep(self.cfg.preflight_stream).await;
        }
        let mode = self.vehicle.take_control().await?;
        (self.say)(&format!("mode {mode}"));
        self.timeline.emit(EventKind::ModeConfirmed { mode });
        Ok(())
    }

    /// Arm, or wait for the pilot to.
    async fn arm(&self, events: &mut mpsc::UnboundedReceiver<TickEvent>) -> Result<(), Interrupt> {
        let say = self.say;
        if self.cfg.flight.arm {
            self.guarded(events, self.arm_when_ready()).await?;
            say("armed");
            self.timeline.emit(EventKind::Armed { by: "the bridge".into() });
        } else if !self.vehicle.current_status().armed {
            say("waiting for the pilot to arm");
            self.vehicle.wait_armed().await?;
            say("armed by the pilot");
            self.timeline.emit(EventKind::Armed { by: "the pilot".into() });
        }
        Ok(())
    }

    /// AR.Drone: its own take-off to its own hover height (the firmware
    /// holds it while the take-off bit is set).
    async fn own_hover(&self, events: &mut mpsc::UnboundedReceiver<TickEvent>, height_m: f64) -> Result<(), Interrupt> {
        self.set_phase(Phase::Zero { guarded: false });
        (self.say)("taking off");
        self.timeline.emit(EventKind::TakeOff { height_m });
        self.guarded(events, self.vehicle.take_off(height_m)).await?;
        (self.say)("hovering");
        Ok(())
    }

    /// ArduPilot: its own take-off, silent until 90 % of the height
    /// (setpoints now would cancel it).
    async fn take_off_to_height(&self, events: &mut mpsc::UnboundedReceiver<TickEvent>, home_z: f64, height: f64) -> Result<(), Interrupt> {
        self.set_phase(Phase::Silent { guarded: true });
        self.guarded(events, self.vehicle.take_off(height)).await?;
        (self.say)(&format!("taking off to {height:.2} m"));
        self.timeline.emit(EventKind::TakeOff { height_m: height });
        let mut telemetry = self.vehicle.telemetry();
        let target = home_z + 0.9 * height;
        let reached = self.guarded(events, async {
            tokio::time::timeout(
                Duration::from_secs(30),
                telemetry.wait_for(|t| t.is_some_and(|t| t.state.pose[2] >= target)),
            )
            .await
            .map_err(|_| BackendError::Timeout {
                after: Duration::from_secs(30),
                what: "the take-off height".into(),
            })?
            .map_err(|_| BackendError::Closed)
            .map(|_| ())
        });
        reached.await
    }

    /// Transfer to the start pose with the kinematic law, then settle.
    async fn climb_to_start(&self, events: &mut mpsc::UnboundedReceiver<TickEvent>, home: Vec4, start: Vec4) -> Result<(), Interrupt> {
        let from = self.newest().map(|t| t.state.pose).unwrap_or(home);
        let dist = ((start[0] - from[0]).powi(2) + (start[1] - from[1]).powi(2) + (start[2] - from[2]).powi(2)).sqrt();
        let duration = (dist / self.cfg.flight.approach_speed_mps).max(2.0);
        let segment = Trajectory::Segment {
            from: from.into(),
            to: start.into(),
            duration_s: duration,
        };
        (self.say)(&format!("climbing to the start pose ({dist:.2} m in {duration:.1} s)"));
        self.timeline.emit(EventKind::Phase {
            phase: "climb".into(),
            detail: format!("to the start pose, {dist:.2} m in {duration:.1} s"),
        });
        self.set_phase(Phase::Approach {
            trajectory: Arc::new(segment),
            t0: crate::clock::now(),
            segment_s: duration,
        });
        self.wait_event(events, TickEvent::ApproachDone).await
    }

    /// The mission itself, from its start pose to its end.
    async fn fly_mission(
        &self,
        events: &mut mpsc::UnboundedReceiver<TickEvent>,
        mission: &Mission,
        placed: Arc<PlacedMission>,
    ) -> Result<(), Interrupt> {
        let what = format!("{} ({:.0} s, case {})", mission.name, mission.duration_s, self.cfg.case);
        (self.say)(&format!("mission {what}"));
        self.set_phase(Phase::Mission {
            placed,
            t0: crate::clock::now(),
        });
        self.timeline.emit(EventKind::Phase {
            phase: "mission".into(),
            detail: what,
        });
        self.wait_event(events, TickEvent::MissionDone).await?;
        (self.say)("mission complete");
        self.timeline.emit(EventKind::Phase {
            phase: "mission_complete".into(),
            detail: mission.name.clone(),
        });
        Ok(())
    }

    /// Hand over to HOLD or LAND (setpoints stop; no mode guard any more);
    /// after LAND wait for touchdown and disarm.
    pub(super) async fn stop(&self, action: StopAction) -> Result<(), BackendError> {
        let (before, already_zero) = *self.zeros.borrow();
        self.set_phase(Phase::Zero { guarded: false });
        // Zero velocity on the wire before the mode changes. The tick steps
        // at least once per period; without telemetry it cannot, and the
        // mode change must not wait for it.
        let mut zeros = self.zeros.clone();
        let wait = Duration::from_secs_f64(3.0 / self.cfg.rate_hz);
        if !already_zero {
            let _ = tokio::time::timeout(wait, zeros.wait_for(|(n, zero)| *n > before && *zero)).await;
        }
        // The stop is the one command that must get through: over a lossy
        // link a round of attempts may all go unanswered, and the vehicle,
        // without setpoints, would be left to its own failsafe. Zero
        // setpoints keep flowing meanwhile.
        let mut round = 1;
        loop {
            match self.vehicle.request_stop(action).await {
                Err(BackendError::NoAnswer { .. }) if round < STOP_ROUNDS => {
                    tracing::warn!(round, "the stop command went unanswered; asking again");
                    round += 1;
                }
                r => break r?,
            }
        }
        // Accepted: our setpoints have no say any more.
        self.set_phase(Phase::Silent { guarded: false });
        let mode = self.vehicle.wait_stop(action).await?;
        (self.say)(&format!("mode {mode}"));
        self.timeline.emit(EventKind::Stopping { mode });
        if action == StopAction::Hold {
            return Ok(());
        }
        let landed = self.vehicle.wait_landed(self.cfg.landing_timeout).await?;
        (self.say)("landed");
        self.timeline.emit(EventKind::Landed);
        if landed.armed && self.cfg.flight.disarm_on_ground {
            match self.vehicle.disarm().await {
                Ok(()) => {
                    (self.say)("disarmed");
                    self.timeline.emit(EventKind::Disarmed { by: "the bridge".into() });
                }
                // It may have disarmed itself meanwhile (PX4 COM_DISARM_LAND).
                Err(e) if !self.vehicle.current_status().armed => tracing::debug!(error = %e, "disarm raced the autopilot's own"),
                Err(e) => return Err(e),
            }
        } else if !landed.armed {
            (self.say)("disarmed by the vehicle");
            self.timeline.emit(EventKind::Disarmed { by: "the vehicle".into() });
        }
        Ok(())
    }
}
