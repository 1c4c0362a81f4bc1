//! The telemetry receiver, run inside the link's reader: each frame from
//! the autopilot into status, telemetry (with its arrival instant), ACKs,
//! texts and the state hook.

use super::health::{Health, HealthNews};
use super::shared::Shared;
use super::status::AutopilotStatus;
use super::ClientConfig;
use crate::backend::{FrameTap, Telemetry};
use crate::codec::mavlink::Frame;
use crate::core::frames::{body_velocity_from_ned, pose_from_ned};
use crate::core::model::VehicleState;
use crate::link::Handled;
use ::mavlink::dialects::common::*;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;
use tokio::sync::watch;

/// Receive-side state, run inside the link's reader.
pub(super) struct Receiver {
    pub(super) cfg: ClientConfig,
    pub(super) shared: Arc<Shared>,
    pub(super) tap: FrameTap,
    pub(super) status: watch::Sender<AutopilotStatus>,
    pub(super) telemetry: watch::Sender<Option<Telemetry>>,
    pub(super) attitude: Option<(f32, f32)>,
    /// The position's footing and the autopilot's restarts.
    pub(super) health: Health,
    /// The estimator's reset counter (PX4's ODOMETRY), carried on each state.
    pub(super) reset_counter: Option<u8>,
    /// The origin of the autopilot's local frame, which places the
    /// simulator's truth (`truth.rs`).
    pub(super) truth_origin: Option<super::truth::GeoOrigin>,
}

impl Receiver {
    /// Handle one frame: urgent when it published a new state or a mode;
    /// from the peer when the autopilot sent it.
    pub(super) fn on_frame(&mut self, f: Frame, at: Instant) -> Handled {
        // Logged first (a copy on the logger's channel, which never blocks):
        // the `.tlog` then holds each frame before anything it caused, the
        // setpoint that answers a state, or the step an ACK lets proceed.
        {
            let _order = self.shared.log_order.lock().unwrap_or_else(|p| p.into_inner());
            (self.tap)(&f.raw);
        }
        let urgent = self.dispatch(&f, at);
        if let Some(o) = self.shared.observer.lock().unwrap_or_else(|p| p.into_inner()).as_ref() {
            o(&f);
        }
        let target = self.shared.target_system.load(Ordering::Acquire);
        let from_peer = target != 0 && f.header.system_id as u8 == target && f.header.component_id == self.cfg.component_id;
        Handled { urgent, from_peer }
    }

    pub(super) fn dispatch(&mut self, f: &Frame, at: Instant) -> bool {
        let sys = f.header.system_id as u8;
        let comp = f.header.component_id;
        let mut target = self.shared.target_system.load(Ordering::Acquire);
        if let MavMessage::HEARTBEAT(hb) = &f.message {
            let is_autopilot = comp == self.cfg.component_id && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID;
            if target == 0 && is_autopilot && !matches!(self.cfg.system_id, Some(id) if id != sys) {
                tracing::info!(system_id = sys, "autopilot discovered");
                self.shared.target_system.store(sys, Ordering::Release);
                target = sys;
            }
        }
        if target == 0 || sys != target || comp != self.cfg.component_id {
            return false;
        }
        match &f.message {
            MavMessage::HEARTBEAT(hb) => return self.on_heartbeat(hb, sys, at),
            MavMessage::CURRENT_MODE(m) => {
                // Only once a HEARTBEAT has been seen (the status is whole then).
                return self.status.send_if_modified(|s| {
                    let changed = s.last_heartbeat.is_some() && s.custom_mode != m.custom_mode;
                    if changed {
                        s.custom_mode = m.custom_mode;
                    }
                    changed
                });
            }
            MavMessage::EXTENDED_SYS_STATE(e) => {
                self.status.send_if_modified(|s| {
                    let changed = s.landed != Some(e.landed_state);
                    s.landed = Some(e.landed_state);
                    changed
                });
            }
            MavMessage::ATTITUDE(a) => {
                self.attitude = Some((a.yaw, a.yawspeed));
                let news = self.health.on_clock(a.time_boot_ms);
                return self.apply(news, at);
            }
            MavMessage::GPS_RAW_INT(g) => {
                let news = self.health.on_gnss(g.fix_type as u8, at);
                return self.apply(news, at);
            }
            MavMessage::ESTIMATOR_STATUS(e) => {
                let news = self.health.on_estimator_flags(e.flags.bits());
                return self.apply(news, at);
            }
            MavMessage::ODOMETRY(o) => self.reset_counter = Some(o.reset_counter),
            MavMessage::LOCAL_POSITION_NED(p) => return self.on_local_position(p, at),
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                if let Some(origin) = super::truth::GeoOrigin::from_message(o) {
                    self.truth_origin = Some(origin);
                }
            }
            MavMessage::HIL_STATE_QUATERNION(m) => self.on_truth(super::truth::from_hil_state_quaternion(m), at),
            MavMessage::SIM_STATE(m) => self.on_truth(super::truth::from_sim_state(m), at),
            MavMessage::COMMAND_ACK(ack) => {
                // ACKs addressed to someone else (a ground station's command)
                // are not ours; an accepted mode command among them means
                // the pilot has taken over.
                if ack.target_component != 0 && ack.target_component != self.cfg.own_component_id {
                    if ack.result == MavResult::MAV_RESULT_ACCEPTED && changes_mode(ack.command) {
                        let what = format!(
                            "{:?} accepted for system {} component {}",
                            ack.command, ack.target_system, ack.target_component
                        );
                        self.status.send_modify(|s| {
                            s.foreign_mode_commands += 1;
                            s.foreign_mode_command = Some(what);
                        });
                        return true;
                    }
                    return false;
                }
                let waiters = self.shared.acks.lock().unwrap_or_else(|p| p.into_inner());
                if let Some(w) = waiters.get(&(ack.command as u32)) {
                    // The waiter may have just given up; nothing to report then.
                    let _ = w.send(ack.clone());
                }
            }
            MavMessage::STATUSTEXT(t) => {
                let text = t.text.to_str().unwrap_or("<not UTF-8>").trim_end_matches('\0');
                tracing::info!(severity = ?t.severity, "autopilot: {text}");
                self.shared.remember_text(at, text.to_string(), false);
            }
            MavMessage::EVENT(e) => {
                // PX4's health and arming checks speak through events; the
                // text comes from the build's event metadata. Only errors
                // (external log level <= 3: what blocks arming) explain a
                // refusal; warnings and notes are logged.
                let text = crate::codec::px4_events::describe(e.id, &e.arguments);
                let level = e.log_levels & 0x0f;
                if crate::codec::px4_events::is_error(e.log_levels) {
                    tracing::info!(id = e.id, level, "autopilot event: {text}");
                    self.shared.remember_text(at, text, true);
                } else {
                    tracing::debug!(id = e.id, level, "autopilot event: {text}");
                }
            }
            MavMessage::TIMESYNC(ts) if ts.tc1 != 0 => {
                let mut out = self.shared.timesync_out.lock().unwrap_or_else(|p| p.into_inner());
                if let Some(i) = out.iter().position(|x| *x == ts.ts1) {
                    out.remove(i);
                    let now_ns = at.saturating_duration_since(self.shared.epoch).as_nanos() as i64;
                    let rtt = (now_ns - ts.ts1) as f64 / 1e6;
                    if rtt.is_finite() && rtt >= 0.0 {
                        self.shared.rtt_ms.lock().unwrap_or_else(|p| p.into_inner()).push(rtt);
                    }
                }
            }
            _ => {}
        }
        false
    }
}

impl Receiver {
    /// The autopilot's HEARTBEAT: mode, arming, restarts. Urgent when the
    /// mode or arming changed (it wakes the tick before anything else is read).
    fn on_heartbeat(&mut self, hb: &HEARTBEAT_DATA, sys: u8, at: Instant) -> bool {
        let mut changed = false;
        let armed = hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        let news = self.health.on_heartbeat(armed, hb.system_status as u8, at);
        changed |= self.apply(news, at);
        self.status.send_modify(|s| {
            changed |= s.custom_mode != hb.custom_mode || s.armed != armed;
            s.last_heartbeat = Some(at);
            s.heartbeats += 1;
            s.system_id = sys;
            s.custom_mode = hb.custom_mode;
            s.base_mode = hb.base_mode.bits();
            s.armed = armed;
        });
        changed
    }

    /// A LOCAL_POSITION_NED: the state in the paper's frame, published and
    /// handed to the hot path; urgent when published (or when its clock
    /// shows a restart).
    fn on_local_position(&mut self, p: &LOCAL_POSITION_NED_DATA, at: Instant) -> bool {
        let news = self.health.on_clock(p.time_boot_ms);
        // A restart or a lost position: the tick hears it before this state.
        if self.apply(news, at) {
            return true;
        }
        // Without a heading the body velocity cannot be formed.
        let Some((yaw, yaw_rate)) = self.attitude else { return false };
        let pose = pose_from_ned([p.x as f64, p.y as f64, p.z as f64], yaw as f64);
        let vel_body = body_velocity_from_ned([p.vx as f64, p.vy as f64, p.vz as f64], yaw_rate as f64, pose[3]);
        let state = VehicleState { pose, vel_body };
        if !state.is_finite() {
            self.shared.non_finite_states.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        let seq = self.shared.states.fetch_add(1, Ordering::Relaxed) + 1;
        let t = Telemetry {
            state,
            arrival: at,
            seq,
            time_boot_ms: p.time_boot_ms,
            reset_counter: self.reset_counter,
        };
        self.telemetry.send_replace(Some(t));
        // The hot path: the control step answers the state here,
        // before anything else is read or logged.
        if let Some(hook) = self.shared.state_hook.lock().unwrap_or_else(|p| p.into_inner()).as_mut() {
            hook(&t);
        }
        true
    }

    /// A truth sample from the simulator: published once the local frame's
    /// origin is known. Never urgent: nothing is flown on it.
    fn on_truth(&mut self, fix: Option<super::truth::GeoFix>, at: Instant) {
        let (Some(fix), Some(origin)) = (fix, self.truth_origin) else {
            return;
        };
        let seq = self.shared.truth.borrow().map_or(0, |t| t.seq) + 1;
        if let Some(t) = super::truth::place(&fix, &origin, at, seq) {
            self.shared.truth.send_replace(Some(t));
        }
    }

    /// Bring the status up to date with the health tracker: a restart,
    /// and the position's footing (a GNSS silence needs no message to
    /// begin, so it is judged at every call). Whether anything changed.
    fn apply(&mut self, news: Option<HealthNews>, at: Instant) -> bool {
        let problem = self.health.position_problem(at);
        self.status.send_if_modified(|s| {
            let mut changed = false;
            if let Some(HealthNews::Rebooted(why)) = &news {
                tracing::warn!("the autopilot rebooted: {why}");
                s.reboots += 1;
                s.last_reboot = Some(why.clone());
                changed = true;
            }
            match (&problem, &s.position_invalid) {
                (Some(why), None) => {
                    tracing::warn!("position not to be flown on: {why}");
                    s.position_invalid = Some((why.clone(), at));
                    changed = true;
                }
                (None, Some(_)) => {
                    tracing::info!("position valid again");
                    s.position_invalid = None;
                    changed = true;
                }
                _ => {}
            }
            changed
        })
    }
}

/// Commands after whose acceptance the autopilot is no longer in the mode
/// our setpoints fly (or no longer flying at all).
fn changes_mode(command: MavCmd) -> bool {
    matches!(
        command,
        MavCmd::MAV_CMD_DO_SET_MODE
            | MavCmd::MAV_CMD_NAV_LAND
            | MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH
            | MavCmd::MAV_CMD_NAV_LOITER_UNLIM
            | MavCmd::MAV_CMD_NAV_TAKEOFF
            | MavCmd::MAV_CMD_DO_REPOSITION
            | MavCmd::MAV_CMD_MISSION_START
            | MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
            | MavCmd::MAV_CMD_DO_FLIGHTTERMINATION
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::mavlink::encode;
    use crate::codec::mavlink::FrameDecoder;
    use ::mavlink::{MavHeader, MavlinkVersion};
    use std::time::Duration;

    fn frame(sys: u8, comp: u8, msg: MavMessage) -> Frame {
        let raw = encode(
            MavlinkVersion::V2,
            MavHeader {
                sequence: 0,
                system_id: sys as _,
                component_id: comp,
            },
            &msg,
        );
        let mut d = FrameDecoder::new();
        d.push(&raw);
        d.next_frame().expect("frame")
    }

    fn px4_heartbeat(custom_mode: u32, armed: bool) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: base,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn receiver(
        system_id: Option<u8>,
    ) -> (
        Receiver,
        watch::Receiver<AutopilotStatus>,
        watch::Receiver<Option<Telemetry>>,
        Arc<Shared>,
    ) {
        let shared = Arc::new(Shared::new(system_id));
        let (stx, srx) = watch::channel(AutopilotStatus::default());
        let (ttx, trx) = watch::channel(None);
        let cfg = ClientConfig {
            url: crate::link::LinkUrl::parse("udpin:127.0.0.1:0").unwrap(),
            system_id,
            component_id: 1,
            own_component_id: 191,
            heartbeat_period: Duration::from_secs(1),
            command_timeout: Duration::from_millis(500),
            command_attempts: 4,
            in_progress_timeout: Duration::from_secs(5),
        };
        (
            Receiver {
                cfg,
                shared: shared.clone(),
                tap: Arc::new(|_| {}),
                status: stx,
                telemetry: ttx,
                attitude: None,
                health: Health::default(),
                reset_counter: None,
                truth_origin: None,
            },
            srx,
            trx,
            shared,
        )
    }

    #[test]
    fn discovers_the_autopilot_and_ignores_other_systems() {
        let (mut rx, status, telemetry, shared) = receiver(None);
        let now = Instant::now();
        // A ground station (autopilot INVALID) is not an autopilot.
        let gcs = HEARTBEAT_DATA {
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            ..Default::default()
        };
        rx.on_frame(frame(255, 1, MavMessage::HEARTBEAT(gcs)), now);
        assert_eq!(shared.target_system.load(Ordering::Relaxed), 0);
        rx.on_frame(frame(7, 1, px4_heartbeat(6 << 16, true)), now);
        assert_eq!(shared.target_system.load(Ordering::Relaxed), 7);
        assert!(status.borrow().armed);
        assert_eq!(status.borrow().custom_mode, 6 << 16);
        // Another vehicle's mode change is not ours.
        rx.on_frame(frame(8, 1, px4_heartbeat(4 << 16 | 3 << 24, false)), now);
        assert!(status.borrow().armed);
        // Position needs a heading first.
        let lpn = LOCAL_POSITION_NED_DATA {
            time_boot_ms: 10,
            x: 1.0,
            y: 2.0,
            z: -3.0,
            vx: 0.5,
            vy: 0.0,
            vz: -0.25,
        };
        rx.on_frame(frame(7, 1, MavMessage::LOCAL_POSITION_NED(lpn.clone())), now);
        assert!(telemetry.borrow().is_none());
        let att = ATTITUDE_DATA {
            yaw: 0.0, // north
            yawspeed: 0.1,
            ..Default::default()
        };
        rx.on_frame(frame(7, 1, MavMessage::ATTITUDE(att)), now);
        rx.on_frame(frame(7, 1, MavMessage::LOCAL_POSITION_NED(lpn)), now);
        let t = telemetry.borrow().expect("telemetry");
        // NED (1, 2, -3) is ENU (2, 1, 3); facing north is psi = pi/2.
        assert!((t.state.pose[0] - 2.0).abs() < 1e-6 && (t.state.pose[1] - 1.0).abs() < 1e-6);
        assert!((t.state.pose[2] - 3.0).abs() < 1e-6);
        assert!((t.state.pose[3] - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        // Moving north at 0.5 m/s while facing north: forward body speed 0.5;
        // climbing at 0.25 m/s; NED yaw rate 0.1 is CCW -0.1.
        assert!((t.state.vel_body[0] - 0.5).abs() < 1e-6, "{}", t.state.vel_body);
        assert!((t.state.vel_body[2] - 0.25).abs() < 1e-6);
        assert!((t.state.vel_body[3] + 0.1).abs() < 1e-6);
        assert_eq!(t.seq, 1);
    }

    #[test]
    fn configured_system_id_wins_and_non_finite_states_are_dropped() {
        let (mut rx, _status, telemetry, shared) = receiver(Some(3));
        let now = Instant::now();
        rx.on_frame(frame(1, 1, px4_heartbeat(0, false)), now);
        assert_eq!(shared.target_system.load(Ordering::Relaxed), 3);
        rx.on_frame(frame(3, 1, MavMessage::ATTITUDE(ATTITUDE_DATA::default())), now);
        let lpn = LOCAL_POSITION_NED_DATA {
            x: f32::NAN,
            ..Default::default()
        };
        rx.on_frame(frame(3, 1, MavMessage::LOCAL_POSITION_NED(lpn)), now);
        assert!(telemetry.borrow().is_none());
        assert_eq!(shared.non_finite_states.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn mode_news_is_urgent_and_a_foreign_mode_command_is_counted() {
        let (mut rx, status, _telemetry, _shared) = receiver(Some(1));
        let now = Instant::now();
        let offboard = 6 << 16;
        assert!(rx.on_frame(frame(1, 1, px4_heartbeat(offboard, true)), now).urgent);
        assert!(!rx.on_frame(frame(1, 1, px4_heartbeat(offboard, true)), now).urgent, "no news");
        // CURRENT_MODE carries a mode change before the next HEARTBEAT.
        let posctl = MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
            custom_mode: 3 << 16,
            intended_custom_mode: 3 << 16,
            standard_mode: MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
        });
        let h = rx.on_frame(frame(1, 1, posctl.clone()), now);
        assert!(h.urgent && h.from_peer);
        assert_eq!(status.borrow().custom_mode, 3 << 16);
        // The same from another component is not the autopilot's word.
        assert!(!rx.on_frame(frame(1, 7, posctl), now).from_peer);
        // A ground station's accepted DO_SET_MODE: counted; ours (191) and refused ones are not.
        let ack = |target_component: u8, result: MavResult| {
            MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_DO_SET_MODE,
                result,
                target_system: 255,
                target_component,
                ..Default::default()
            })
        };
        assert!(rx.on_frame(frame(1, 1, ack(190, MavResult::MAV_RESULT_ACCEPTED)), now).urgent);
        rx.on_frame(frame(1, 1, ack(191, MavResult::MAV_RESULT_ACCEPTED)), now);
        rx.on_frame(frame(1, 1, ack(190, MavResult::MAV_RESULT_DENIED)), now);
        assert_eq!(status.borrow().foreign_mode_commands, 1);
        assert!(status.borrow().foreign_mode_command.as_deref().unwrap().contains("DO_SET_MODE"));
    }
}
