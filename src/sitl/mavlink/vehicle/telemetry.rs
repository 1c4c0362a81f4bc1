//! The telemetry messages built from the vehicle's measured state (the
//! rates at which they go out are `sitl::mavlink::telemetry`'s).

use super::Vehicle;
use crate::core::frames::{body_velocity_to_ned, enu_to_ned, flu_to_frd, yaw_enu_to_ned};
use crate::sitl::mavlink::telemetry::ids;
use crate::sitl::sim_vehicle::Behaviour;
use crate::sitl::AutopilotKind;
use mavlink::dialects::common::*;

/// Where the local origin sits on Earth (PX4 SITL's default home, Zurich).
const HOME_LAT_DEG: f64 = 47.397742;
const HOME_LON_DEG: f64 = 8.545594;
pub(super) const HOME_ALT_M: f64 = 488.0;

impl Vehicle {
    // ------------------------------------------------------------------
    // Telemetry
    // ------------------------------------------------------------------
    pub(super) fn landed_state(&self) -> MavLandedState {
        if self.sim.landed() {
            MavLandedState::MAV_LANDED_STATE_ON_GROUND
        } else {
            match self.sim.behaviour() {
                Behaviour::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                Behaviour::Land => MavLandedState::MAV_LANDED_STATE_LANDING,
                _ => MavLandedState::MAV_LANDED_STATE_IN_AIR,
            }
        }
    }

    /// Latitude, longitude (degE7) and altitude (mm AMSL) of a local ENU
    /// point: flat earth with the WGS-84 radii of curvature at home, the
    /// projection the bridge reads the ground truth back with.
    pub(super) fn global(&self, enu: [f64; 3]) -> (i32, i32, i32) {
        const A: f64 = 6_378_137.0;
        const E2: f64 = 6.694_379_990_14e-3;
        let phi = HOME_LAT_DEG.to_radians();
        let w = (1.0 - E2 * phi.sin() * phi.sin()).sqrt();
        let r_meridian = A * (1.0 - E2) / (w * w * w);
        let r_normal = A / w;
        let lat = HOME_LAT_DEG + (enu[1] / r_meridian).to_degrees();
        let lon = HOME_LON_DEG + (enu[0] / (r_normal * phi.cos())).to_degrees();
        (
            (lat * 1e7).round() as i32,
            (lon * 1e7).round() as i32,
            ((HOME_ALT_M + enu[2]) * 1000.0).round() as i32,
        )
    }

    /// What every message is built from at `t`: the measured state (with
    /// an injected estimator offset) in the wire's frames.
    fn snapshot(&self, t: f64) -> Snapshot {
        let mut m = self.sim.measured();
        for (p, o) in m.pose.iter_mut().zip(self.estimate_offset) {
            *p += o;
        }
        let psi = m.pose[3];
        let (vel_ned, yaw_rate_ned) = body_velocity_to_ned(&m.vel_body, psi);
        let yaw_ned = yaw_enu_to_ned(psi);
        let (tilt, tilt_rate) = self.sim.tilt();
        Snapshot {
            m,
            pos_ned: enu_to_ned([m.pose[0], m.pose[1], m.pose[2]]),
            vel_ned,
            yaw_rate_ned,
            yaw_ned,
            time_boot_ms: (t * 1000.0) as u32,
            time_usec: (t * 1e6) as u64,
            tilt,
            tilt_rate: tilt_rate.map(|r| r as f32),
            q: quaternion(tilt, yaw_ned),
        }
    }

    /// Build message `id` from the current (measured) state, if this
    /// vehicle produces it; the ground truth from the true state.
    pub fn message(&self, t: f64, id: u32) -> Option<MavMessage> {
        let position_message = matches!(
            id,
            ids::LOCAL_POSITION_NED
                | ids::GLOBAL_POSITION_INT
                | ids::ODOMETRY
                | ids::HOME_POSITION
                | ids::GPS_GLOBAL_ORIGIN
                | ids::HIL_STATE_QUATERNION
                | ids::SIM_STATE
        );
        if position_message && !self.sim.has_position() {
            return None;
        }
        let s = self.snapshot(t);
        match id {
            ids::HEARTBEAT | ids::CURRENT_MODE | ids::SYS_STATUS | ids::EXTENDED_SYS_STATE | ids::TIMESYNC => {
                Some(self.system_message(t, id))
            }
            ids::AUTOPILOT_VERSION => Some(self.autopilot_version()),
            ids::GPS_GLOBAL_ORIGIN | ids::GPS_RAW_INT | ids::GLOBAL_POSITION_INT | ids::HOME_POSITION => Some(self.global_message(&s, id)),
            ids::ATTITUDE | ids::ATTITUDE_QUATERNION | ids::LOCAL_POSITION_NED | ids::ODOMETRY => Some(self.local_message(&s, id)),
            ids::HIL_STATE_QUATERNION | ids::SIM_STATE => self.truth_message(id),
            _ => None,
        }
    }

    /// The ground truth, as the flavour's simulator sends it: PX4 SIH's
    /// HIL_STATE_QUATERNION (with `time_usec` 0, as PX4 stamps it) or
    /// ArduPilot SITL's SIM_STATE (degE7 in its float `lat` / `lon` too,
    /// as ArduPilot fills them).
    fn truth_message(&self, id: u32) -> Option<MavMessage> {
        let truth = self.sim.truth();
        let psi = truth.pose[3];
        let (vel_ned, _) = body_velocity_to_ned(&truth.vel_body, psi);
        let yaw_ned = yaw_enu_to_ned(psi);
        let (tilt, _) = self.sim.tilt();
        let (lat, lon, alt_mm) = self.global([truth.pose[0], truth.pose[1], truth.pose[2]]);
        let q = quaternion(tilt, yaw_ned);
        match (id, self.sim.flavour()) {
            (ids::HIL_STATE_QUATERNION, AutopilotKind::Px4) => {
                let cm = |v: f64| (v * 100.0).round().clamp(i16::MIN as f64, i16::MAX as f64) as i16;
                Some(MavMessage::HIL_STATE_QUATERNION(HIL_STATE_QUATERNION_DATA {
                    time_usec: 0,
                    attitude_quaternion: q,
                    lat,
                    lon,
                    alt: alt_mm,
                    vx: cm(vel_ned[0]),
                    vy: cm(vel_ned[1]),
                    vz: cm(vel_ned[2]),
                    ..Default::default()
                }))
            }
            (ids::SIM_STATE, AutopilotKind::ArduPilot) => Some(MavMessage::SIM_STATE(SIM_STATE_DATA {
                q1: q[0],
                q2: q[1],
                q3: q[2],
                q4: q[3],
                roll: tilt[0] as f32,
                pitch: tilt[1] as f32,
                yaw: yaw_ned as f32,
                lat: lat as f32,
                lon: lon as f32,
                alt: (alt_mm as f64 * 1e-3) as f32,
                vn: vel_ned[0] as f32,
                ve: vel_ned[1] as f32,
                vd: vel_ned[2] as f32,
                lat_int: lat,
                lon_int: lon,
                ..Default::default()
            })),
            _ => None,
        }
    }

    /// Mode, health, landed state and clock.
    fn system_message(&self, t: f64, id: u32) -> MavMessage {
        match id {
            ids::HEARTBEAT => {
                let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
                if self.sim.armed() {
                    base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                }
                MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: self.sim.mode().custom_mode(),
                    mavtype: MavType::MAV_TYPE_QUADROTOR,
                    autopilot: match self.sim.flavour() {
                        AutopilotKind::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                        AutopilotKind::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    },
                    base_mode: base,
                    system_status: if self.sim.armed() {
                        MavState::MAV_STATE_ACTIVE
                    } else {
                        MavState::MAV_STATE_STANDBY
                    },
                    mavlink_version: 3,
                })
            }
            ids::CURRENT_MODE => MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
                custom_mode: self.sim.mode().custom_mode(),
                intended_custom_mode: self.sim.mode().custom_mode(),
                standard_mode: MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
            }),
            ids::SYS_STATUS => {
                use MavSysStatusSensor as S;
                let sensors = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | S::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | S::MAV_SYS_STATUS_SENSOR_GPS
                    | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION
                    | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                    | S::MAV_SYS_STATUS_SENSOR_BATTERY
                    | S::MAV_SYS_STATUS_PREARM_CHECK;
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: sensors,
                    load: 50,
                    voltage_battery: 16_200,
                    current_battery: if self.sim.armed() { 1200 } else { 50 },
                    battery_remaining: 100,
                    ..Default::default()
                })
            }
            ids::EXTENDED_SYS_STATE => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: self.landed_state(),
            }),
            _ => MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1: (t * 1e9) as i64,
                target_system: 0,
                target_component: 0,
            }),
        }
    }

    fn autopilot_version(&self) -> MavMessage {
        use MavProtocolCapability as C;
        let mut caps = C::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | C::MAV_PROTOCOL_CAPABILITY_MISSION_INT;
        let version = match self.sim.flavour() {
            AutopilotKind::Px4 => {
                caps |= C::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE;
                // v1.15.0, official release.
                0x010F_00FF
            }
            AutopilotKind::ArduPilot => {
                caps |= C::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST;
                // v4.5.0, official release.
                0x0405_00FF
            }
        };
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: caps,
            uid: 0x5141_4450_0000_0000 | self.sysid as u64,
            flight_sw_version: version,
            middleware_sw_version: version,
            os_sw_version: 0,
            board_version: 0,
            vendor_id: 0,
            product_id: 0,
            flight_custom_version: *b"quadapt\0",
            middleware_custom_version: [0; 8],
            os_custom_version: [0; 8],
            uid2: [0; 18],
        })
    }

    /// The messages in geodetic coordinates: origin, GNSS, global position, home.
    fn global_message(&self, s: &Snapshot, id: u32) -> MavMessage {
        let (m, vel_ned, time_usec) = (&s.m, s.vel_ned, s.time_usec);
        match id {
            ids::GPS_GLOBAL_ORIGIN => {
                let (latitude, longitude, altitude) = self.global([0.0; 3]);
                MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                    latitude,
                    longitude,
                    altitude,
                    time_usec,
                })
            }
            ids::GPS_RAW_INT => {
                let (lat, lon, alt) = self.global([m.pose[0], m.pose[1], m.pose[2]]);
                let ground = vel_ned[0].hypot(vel_ned[1]);
                MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                    time_usec,
                    lat,
                    lon,
                    alt,
                    eph: 80,
                    epv: 120,
                    vel: (ground * 100.0) as u16,
                    cog: ((vel_ned[1].atan2(vel_ned[0]).to_degrees().rem_euclid(360.0)) * 100.0) as u16,
                    fix_type: if self.gnss_lost_since.is_some() {
                        GpsFixType::GPS_FIX_TYPE_NO_FIX
                    } else {
                        GpsFixType::GPS_FIX_TYPE_3D_FIX
                    },
                    satellites_visible: if self.gnss_lost_since.is_some() { 0 } else { 12 },
                    alt_ellipsoid: alt,
                    h_acc: 500,
                    v_acc: 800,
                    vel_acc: 200,
                    hdg_acc: 0,
                    yaw: 0,
                })
            }
            ids::GLOBAL_POSITION_INT => {
                let (lat, lon, alt) = self.global([m.pose[0], m.pose[1], m.pose[2]]);
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: s.time_boot_ms,
                    lat,
                    lon,
                    alt,
                    relative_alt: (m.pose[2] * 1000.0).round() as i32,
                    vx: (vel_ned[0] * 100.0).round() as i16,
                    vy: (vel_ned[1] * 100.0).round() as i16,
                    vz: (vel_ned[2] * 100.0).round() as i16,
                    hdg: ((s.yaw_ned.to_degrees().rem_euclid(360.0)) * 100.0).round() as u16 % 36000,
                })
            }
            _ => {
                let (lat, lon, alt) = self.global([0.0; 3]);
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: lat,
                    longitude: lon,
                    altitude: alt,
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    q: [1.0, 0.0, 0.0, 0.0],
                    approach_x: 0.0,
                    approach_y: 0.0,
                    approach_z: 0.0,
                    time_usec,
                })
            }
        }
    }

    /// The attitude and the local position estimate.
    fn local_message(&self, s: &Snapshot, id: u32) -> MavMessage {
        let (m, pos_ned, vel_ned, q) = (&s.m, s.pos_ned, s.vel_ned, s.q);
        let [roll_rate, pitch_rate] = s.tilt_rate;
        match id {
            ids::ATTITUDE => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: s.time_boot_ms,
                roll: s.tilt[0] as f32,
                pitch: s.tilt[1] as f32,
                yaw: s.yaw_ned as f32,
                rollspeed: roll_rate,
                pitchspeed: pitch_rate,
                yawspeed: s.yaw_rate_ned as f32,
            }),
            ids::ATTITUDE_QUATERNION => MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: s.time_boot_ms,
                q1: q[0],
                q2: q[1],
                q3: q[2],
                q4: q[3],
                rollspeed: roll_rate,
                pitchspeed: pitch_rate,
                yawspeed: s.yaw_rate_ned as f32,
                repr_offset_q: [0.0; 4],
            }),
            ids::LOCAL_POSITION_NED => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: s.time_boot_ms,
                x: pos_ned[0] as f32,
                y: pos_ned[1] as f32,
                z: pos_ned[2] as f32,
                vx: vel_ned[0] as f32,
                vy: vel_ned[1] as f32,
                vz: vel_ned[2] as f32,
            }),
            _ => {
                let vb = flu_to_frd([m.vel_body[0], m.vel_body[1], m.vel_body[2]]);
                let mut pose_cov = [0.0f32; 21];
                let mut vel_cov = [0.0f32; 21];
                // NaN first element: covariance unknown (MAVLink convention).
                pose_cov[0] = f32::NAN;
                vel_cov[0] = f32::NAN;
                MavMessage::ODOMETRY(ODOMETRY_DATA {
                    time_usec: s.time_usec,
                    x: pos_ned[0] as f32,
                    y: pos_ned[1] as f32,
                    z: pos_ned[2] as f32,
                    q,
                    vx: vb[0] as f32,
                    vy: vb[1] as f32,
                    vz: vb[2] as f32,
                    rollspeed: roll_rate,
                    pitchspeed: pitch_rate,
                    yawspeed: s.yaw_rate_ned as f32,
                    pose_covariance: pose_cov,
                    velocity_covariance: vel_cov,
                    frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                    child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                    reset_counter: self.reset_counter,
                    estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_GPS_INS,
                    quality: 100,
                })
            }
        }
    }
}

/// The state of one [`Vehicle::message`] call in the wire's frames.
struct Snapshot {
    m: crate::core::model::VehicleState,
    pos_ned: [f64; 3],
    vel_ned: [f64; 3],
    yaw_rate_ned: f64,
    yaw_ned: f64,
    time_boot_ms: u32,
    time_usec: u64,
    tilt: [f64; 2],
    tilt_rate: [f32; 2],
    q: [f32; 4],
}

/// ZYX Euler angles (roll, pitch; NED yaw) to a quaternion (w, x, y, z),
/// as MAVLink carries it.
fn quaternion(tilt: [f64; 2], yaw_ned: f64) -> [f32; 4] {
    let [roll, pitch] = tilt;
    let (sr, cr) = (0.5 * roll).sin_cos();
    let (sp, cp) = (0.5 * pitch).sin_cos();
    let (sy, cy) = (0.5 * yaw_ned).sin_cos();
    [
        (cr * cp * cy + sr * sp * sy) as f32,
        (sr * cp * cy - cr * sp * sy) as f32,
        (cr * sp * cy + sr * cp * sy) as f32,
        (cr * cp * sy - sr * sp * cy) as f32,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::truth::{from_hil_state_quaternion, from_sim_state, GeoOrigin};
    use crate::config::{embedded, Profile};

    fn vehicle(flavour: AutopilotKind) -> Vehicle {
        let p = Profile::parse(embedded::PX4_X500, std::path::Path::new("px4-x500.toml")).unwrap();
        let mut v = Vehicle::new(flavour, p.plant, p.command, 1);
        // Past the estimator's start-up, when a position (and the origin) exist.
        for k in 1..=5000 {
            v.step(k as f64 * 0.004, 0.004);
        }
        v
    }

    #[test]
    fn the_geodetic_projection_is_the_one_the_bridge_reads_back() {
        let v = vehicle(AutopilotKind::Px4);
        let Some(MavMessage::GPS_GLOBAL_ORIGIN(o)) = v.message(20.0, ids::GPS_GLOBAL_ORIGIN) else {
            panic!("no origin")
        };
        let origin = GeoOrigin::from_message(&o).unwrap();
        for enu in [[12.0, -7.5, 3.25], [-150.0, 240.0, 30.0]] {
            let (lat, lon, alt) = v.global(enu);
            let ned = origin.ned_of(lat as f64 * 1e-7, lon as f64 * 1e-7, alt as f64 * 1e-3);
            // Within the degE7 quantum (1.1 cm of latitude, 0.75 cm of longitude here).
            assert!(
                (ned[0] - enu[1]).abs() < 6e-3 && (ned[1] - enu[0]).abs() < 4e-3,
                "{enu:?} -> {ned:?}"
            );
            assert!((ned[2] + enu[2]).abs() < 1e-3);
        }
    }

    #[test]
    fn each_flavour_sends_its_simulator_truth_from_the_true_state() {
        for flavour in [AutopilotKind::Px4, AutopilotKind::ArduPilot] {
            let mut v = vehicle(flavour);
            // An estimator jump moves the estimate, never the truth.
            v.estimate_offset = [0.5, -0.25, 0.0];
            let Some(MavMessage::GPS_GLOBAL_ORIGIN(o)) = v.message(20.0, ids::GPS_GLOBAL_ORIGIN) else {
                panic!("no origin")
            };
            let origin = GeoOrigin::from_message(&o).unwrap();
            let fix = match (flavour, v.message(20.0, ids::HIL_STATE_QUATERNION), v.message(20.0, ids::SIM_STATE)) {
                (AutopilotKind::Px4, Some(MavMessage::HIL_STATE_QUATERNION(m)), None) => {
                    assert_eq!(m.time_usec, 0, "PX4 stamps it 0");
                    from_hil_state_quaternion(&m)
                }
                (AutopilotKind::ArduPilot, None, Some(MavMessage::SIM_STATE(m))) => {
                    assert!(m.lat.abs() > 180.0, "degE7 in the floats, as ArduPilot sends them");
                    from_sim_state(&m)
                }
                other => panic!("{flavour:?}: {other:?}"),
            };
            let (pose, _) = fix.unwrap().local(&origin).unwrap();
            let want = v.sim.truth().pose;
            let d = pose - want;
            assert!(d.fixed_rows::<3>(0).norm() < 0.01, "{flavour:?}: {pose} vs {want}");
            assert!(crate::core::frames::wrap_pi(d[3]).abs() < 1e-4, "{flavour:?}");
        }
    }
}
