//! The simulator's ground truth on the MAVLink wire: PX4 SIH's
//! HIL_STATE_QUATERNION (115) and ArduPilot SITL's SIM_STATE (108), both
//! of the common dialect, decoded and placed in the frame of the
//! autopilot's local position by its GPS_GLOBAL_ORIGIN (49). Pure.
//!
//! Both carry a geodetic position, a NED velocity and the attitude; neither
//! carries a local position, so the truth is projected from the origin the
//! autopilot's estimator uses for LOCAL_POSITION_NED.
//!
//! Measured on the firmware of `../shared/autopilots`: ArduCopter SITL
//! sends SIM_STATE with `lat_int` / `lon_int` and puts degE7 in the float
//! `lat` / `lon` fields, which the spec gives in degrees.

use crate::core::frames::{pose_from_ned, Vec4};
use ::mavlink::dialects::common::{GPS_GLOBAL_ORIGIN_DATA, HIL_STATE_QUATERNION_DATA, SIM_STATE_DATA};

pub const HIL_STATE_QUATERNION_ID: u32 = 115;
pub const SIM_STATE_ID: u32 = 108;
pub const GPS_GLOBAL_ORIGIN_ID: u32 = 49;

/// The geodetic origin of the autopilot's local frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoOrigin {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// AMSL, m.
    pub alt_m: f64,
}

/// One truth sample as sent: geodetic position, NED velocity, NED yaw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoFix {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
    pub vel_ned: [f64; 3],
    /// rad, clockwise from north.
    pub yaw_ned: f64,
}

fn valid_lat_lon(lat: f64, lon: f64) -> bool {
    // (0, 0) is what a simulator sends before its position is set.
    lat.is_finite() && lon.is_finite() && lat.abs() <= 90.0 && lon.abs() <= 180.0 && !(lat == 0.0 && lon == 0.0)
}

impl GeoOrigin {
    pub fn from_message(m: &GPS_GLOBAL_ORIGIN_DATA) -> Option<GeoOrigin> {
        let (lat, lon) = (m.latitude as f64 * 1e-7, m.longitude as f64 * 1e-7);
        valid_lat_lon(lat, lon).then_some(GeoOrigin {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: m.altitude as f64 * 1e-3,
        })
    }

    /// NED (m) of a geodetic point: flat earth with the WGS-84 radii of
    /// curvature at the origin's latitude, which is within millimetres of
    /// the ellipsoid over the few hundred metres a flight spans.
    pub fn ned_of(&self, lat_deg: f64, lon_deg: f64, alt_m: f64) -> [f64; 3] {
        const A: f64 = 6_378_137.0;
        const E2: f64 = 6.694_379_990_14e-3;
        let phi = self.lat_deg.to_radians();
        let s = phi.sin();
        let w = (1.0 - E2 * s * s).sqrt();
        let r_meridian = A * (1.0 - E2) / (w * w * w);
        let r_normal = A / w;
        let mut dlon = lon_deg - self.lon_deg;
        // Across the antimeridian.
        if dlon > 180.0 {
            dlon -= 360.0;
        } else if dlon < -180.0 {
            dlon += 360.0;
        }
        [
            (lat_deg - self.lat_deg).to_radians() * r_meridian,
            dlon.to_radians() * r_normal * phi.cos(),
            -(alt_m - self.alt_m),
        ]
    }
}

/// Yaw (NED, rad) of the quaternion `[w, x, y, z]` (body to NED).
fn yaw_of_quaternion(q: [f32; 4]) -> f64 {
    let [w, x, y, z] = q.map(|v| v as f64);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// PX4 SIH's HIL_STATE_QUATERNION: lat / lon degE7, alt mm, velocity cm/s.
pub fn from_hil_state_quaternion(m: &HIL_STATE_QUATERNION_DATA) -> Option<GeoFix> {
    let fix = GeoFix {
        lat_deg: m.lat as f64 * 1e-7,
        lon_deg: m.lon as f64 * 1e-7,
        alt_m: m.alt as f64 * 1e-3,
        vel_ned: [m.vx as f64 * 0.01, m.vy as f64 * 0.01, m.vz as f64 * 0.01],
        yaw_ned: yaw_of_quaternion(m.attitude_quaternion),
    };
    fix.is_valid().then_some(fix)
}

/// ArduPilot's SIM_STATE: `lat_int` / `lon_int` (degE7) when set, else the
/// float fields (degrees by the spec, degE7 as ArduPilot fills them: a
/// magnitude past 180 can only be the latter); alt m, velocity m/s.
pub fn from_sim_state(m: &SIM_STATE_DATA) -> Option<GeoFix> {
    let (lat, lon) = if m.lat_int != 0 || m.lon_int != 0 {
        (m.lat_int as f64 * 1e-7, m.lon_int as f64 * 1e-7)
    } else {
        let deg = |v: f32| if (v as f64).abs() > 180.0 { v as f64 * 1e-7 } else { v as f64 };
        (deg(m.lat), deg(m.lon))
    };
    let fix = GeoFix {
        lat_deg: lat,
        lon_deg: lon,
        alt_m: m.alt as f64,
        vel_ned: [m.vn as f64, m.ve as f64, m.vd as f64],
        yaw_ned: m.yaw as f64,
    };
    fix.is_valid().then_some(fix)
}

impl GeoFix {
    fn is_valid(&self) -> bool {
        valid_lat_lon(self.lat_deg, self.lon_deg)
            && self.alt_m.is_finite()
            && self.yaw_ned.is_finite()
            && self.vel_ned.iter().all(|v| v.is_finite())
    }

    /// The fix in the paper's frame from `origin`: the pose (ENU, psi CCW
    /// from east) and the world velocity (ENU); `None` if not finite.
    pub fn local(&self, origin: &GeoOrigin) -> Option<(Vec4, [f64; 3])> {
        let ned = origin.ned_of(self.lat_deg, self.lon_deg, self.alt_m);
        let pose = pose_from_ned(ned, self.yaw_ned);
        let [vn, ve, vd] = self.vel_ned;
        pose.iter().all(|v| v.is_finite()).then_some((pose, [ve, vn, -vd]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ORIGIN: GPS_GLOBAL_ORIGIN_DATA = GPS_GLOBAL_ORIGIN_DATA {
        // PX4 SIH's origin, as measured on the firmware.
        latitude: 473_977_429,
        longitude: 85_455_961,
        altitude: 489_516,
        time_usec: 780_000,
    };

    #[test]
    fn a_hil_state_quaternion_is_placed_in_the_local_enu_frame() {
        let origin = GeoOrigin::from_message(&ORIGIN).unwrap();
        // 1e-5 deg of latitude north (1.11 m), 2e-5 deg of longitude east
        // (1.50 m at 47.4 deg), 2 m up; facing east (NED yaw pi/2); moving
        // north 1 m/s and climbing 0.5 m/s.
        let (s, c) = (std::f32::consts::FRAC_PI_4.sin(), std::f32::consts::FRAC_PI_4.cos());
        let m = HIL_STATE_QUATERNION_DATA {
            attitude_quaternion: [c, 0.0, 0.0, s],
            lat: ORIGIN.latitude + 100,
            lon: ORIGIN.longitude + 200,
            alt: ORIGIN.altitude + 2000,
            vx: 100,
            vz: -50,
            ..Default::default()
        };
        let fix = from_hil_state_quaternion(&m).unwrap();
        let t = fix.local(&origin).unwrap();
        // ENU: x east, y north.
        assert!((t.0[0] - 1.5088).abs() < 2e-3, "{}", t.0);
        assert!((t.0[1] - 1.1119).abs() < 2e-3, "{}", t.0);
        assert!((t.0[2] - 2.0).abs() < 1e-9, "{}", t.0);
        // Facing east is psi = 0 in the paper's frame.
        assert!(t.0[3].abs() < 1e-6, "{}", t.0);
        assert_eq!(t.1, [0.0, 1.0, 0.5]);
    }

    #[test]
    fn sim_state_prefers_the_integer_position_and_reads_deg_e7_floats() {
        let origin = GeoOrigin {
            lat_deg: -35.363_262_1,
            lon_deg: 149.165_237_4,
            alt_m: 584.09,
        };
        // As ArduCopter SITL sent it (measured): degE7 in the float fields too.
        let m = SIM_STATE_DATA {
            yaw: -0.122_173_14,
            lat: -353_632_608.0,
            lon: 1_491_652_352.0,
            alt: 584.09,
            lat_int: -353_632_621,
            lon_int: 1_491_652_374,
            ve: 0.5,
            ..Default::default()
        };
        let t = from_sim_state(&m).unwrap().local(&origin).unwrap();
        // The altitude is a float: some 1e-5 m here.
        assert!(t.0.fixed_rows::<3>(0).norm() < 1e-4, "{}", t.0);
        assert!((t.0[3] - (std::f64::consts::FRAC_PI_2 + 0.122_173_14)).abs() < 1e-6);
        assert_eq!(t.1, [0.5, 0.0, -0.0]);
        // Without the integer fields the floats are read as degE7: the
        // float's 24-bit mantissa is some decimetres here.
        let floats = SIM_STATE_DATA {
            lat_int: 0,
            lon_int: 0,
            ..m
        };
        let t = from_sim_state(&floats).unwrap().local(&origin).unwrap();
        assert!(t.0.fixed_rows::<3>(0).norm() < 1.0, "{}", t.0);
        // Floats in degrees, as the spec has them.
        let degrees = SIM_STATE_DATA {
            lat: -35.363_262,
            lon: 149.165_24,
            ..floats
        };
        let t = from_sim_state(&degrees).unwrap().local(&origin).unwrap();
        assert!(t.0.fixed_rows::<3>(0).norm() < 2.0, "{}", t.0);
    }

    #[test]
    fn no_position_yet_or_garbage_is_no_truth() {
        assert!(from_hil_state_quaternion(&HIL_STATE_QUATERNION_DATA::default()).is_none());
        assert!(from_sim_state(&SIM_STATE_DATA::default()).is_none());
        let nan = SIM_STATE_DATA {
            lat_int: 1,
            lon_int: 1,
            alt: f32::NAN,
            ..Default::default()
        };
        assert!(from_sim_state(&nan).is_none());
        let far = GPS_GLOBAL_ORIGIN_DATA {
            latitude: 950_000_000,
            ..ORIGIN
        };
        assert!(GeoOrigin::from_message(&far).is_none());
        assert!(GeoOrigin::from_message(&GPS_GLOBAL_ORIGIN_DATA::default()).is_none());
    }
}
