//! SITL vehicles: the plant behind the autopilots' wire protocols, so that
//! the bridge, the demo and the tests fly a real closed loop over UDP.
//!
//! - [`sim_vehicle`]: the simulated autopilot, protocol-free (modes,
//!   arming, take-off, hold, land, offboard/guided targets, failsafes,
//!   auto-disarm over the plant), stepped with explicit time;
//! - [`mavlink`]: its PX4 / ArduPilot front-end: [`mavlink::vehicle`] (the
//!   autopilot as its messages show it), [`mavlink::params`] (PARAM_VALUE
//!   encodings), [`mavlink::telemetry`] (per-link stream scheduler,
//!   SET_MESSAGE_INTERVAL) and [`mavlink::server`] (the only part with
//!   sockets and a clock, tokio UDP);
//! - [`px4`] / [`ardupilot`]: each firmware's modes and parameters;
//!   [`params`]: the parameter store;
//! - [`faults`]: seeded link faults and plant fault overrides;
//! - [`ardrone`]: the AR.Drone 2.0 emulator (AT / navdata), its own front-end
//!   over the same plant.
//!
//! Message set (MAVLink 2 out, MAVLink 1 and 2 in):
//! - handled: HEARTBEAT (peers, ignored), COMMAND_LONG, COMMAND_INT,
//!   SET_POSITION_TARGET_LOCAL_NED, SET_MODE, PARAM_REQUEST_LIST,
//!   PARAM_REQUEST_READ, PARAM_SET, TIMESYNC, PING, REQUEST_DATA_STREAM
//!   (ArduPilot only), the mission protocol (MISSION_COUNT, _ITEM_INT,
//!   _ITEM, _REQUEST_LIST, _REQUEST_INT, _REQUEST, _CLEAR_ALL, _ACK: plans
//!   are stored, not flown); anything else is counted and ignored;
//! - commands: DO_SET_MODE, COMPONENT_ARM_DISARM, NAV_TAKEOFF, NAV_LAND,
//!   SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
//!   REQUEST_AUTOPILOT_CAPABILITIES; others get COMMAND_ACK UNSUPPORTED;
//! - sent: HEARTBEAT, SYS_STATUS, GPS_RAW_INT, ATTITUDE, ATTITUDE_QUATERNION
//!   (on request), LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ODOMETRY,
//!   EXTENDED_SYS_STATE, HOME_POSITION, AUTOPILOT_VERSION (on request),
//!   TIMESYNC, COMMAND_ACK, PARAM_VALUE, MESSAGE_INTERVAL, PING, STATUSTEXT.

pub mod ardrone;
pub mod ardupilot;
pub mod faults;
pub mod mavlink;
pub mod params;
pub mod px4;
pub mod sim_vehicle;
pub mod url;

pub use self::mavlink::server::{spawn, SitlHandle, SitlStats};
pub use faults::FaultConfig;
pub use url::{parse_udp_url, px4_ports, SitlUdpAddr, UrlError};

use crate::config::Profile;

/// Replace the snapshot the servers share with their handles; a poisoned
/// lock (a panicked reader) is overwritten all the same.
pub(crate) fn store<T>(shared: &std::sync::Mutex<T>, value: T) {
    match shared.lock() {
        Ok(mut s) => *s = value,
        Err(p) => *p.into_inner() = value,
    }
}
use std::net::SocketAddr;

/// Which autopilot the SITL impersonates.
pub use crate::core::autopilot::AutopilotKind;

/// Everything a SITL instance needs.
#[derive(Debug, Clone)]
pub struct SitlOptions {
    pub flavour: AutopilotKind,
    pub profile: Profile,
    pub faults: FaultConfig,
    /// Local address of the offboard-API endpoint (PX4: 14580 + instance).
    pub api_bind: SocketAddr,
    /// Where the API endpoint sends before anyone speaks (PX4: 14540 + instance);
    /// port 0 = send nowhere until a client speaks (`udpin`).
    pub api_target: SocketAddr,
    /// Ground-station endpoint (PX4: binds 18570 + instance, sends to 14550).
    pub gcs_bind: Option<SocketAddr>,
    pub gcs_target: Option<SocketAddr>,
    /// Physics rate (Hz), at least 50.
    pub physics_hz: f64,
    pub system_id: u8,
}

impl SitlOptions {
    /// API endpoint on `127.0.0.1:0` sending to `api_target`, no ground
    /// station, 250 Hz physics, system id 1, no faults.
    pub fn new(flavour: AutopilotKind, profile: Profile, api_target: SocketAddr) -> SitlOptions {
        SitlOptions {
            flavour,
            profile,
            faults: FaultConfig::default(),
            api_bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            api_target,
            gcs_bind: None,
            gcs_target: None,
            physics_hz: 250.0,
            system_id: 1,
        }
    }
}

/// Why a SITL cannot start.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    #[error("cannot bind UDP {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("invalid SITL option {key} = {value}: {reason}")]
    Option {
        key: &'static str,
        value: String,
        reason: &'static str,
    },
}
