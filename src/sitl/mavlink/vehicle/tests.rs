//! The MAVLink vehicle against its messages, step by step.

use super::*;
use crate::config::{embedded, Profile};
use crate::sitl::mavlink::telemetry::PX4_ONBOARD_DEFAULTS;
use crate::sitl::mavlink::telemetry::{ids, Scheduler};
use crate::sitl::px4;
use mavlink::MavHeader;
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
