//! The doctor's rules: an [`Observation`] (with the config and the
//! mission) to one [`Check`] per line. Pure.

use super::probe::{Observation, Peer};
use super::{Check, Report, Verdict};
use crate::codec::words;
use crate::config::companion::{AutopilotKind, CompanionConfig};
use crate::core::autopilot::AutopilotParams;
use crate::core::feasibility::{self, Severity};
use crate::core::frames::Vec4;
use crate::link::LinkUrl;
use crate::mission::{Mission, PlacedMission};

/// Bad-CRC share above which the line is called noisy.
pub const BAD_CRC_WARN: f64 = 0.01;
/// Round trip above which the link, not the controller, limits tracking (ms).
pub const RTT_WARN_MS: f64 = 50.0;
/// A stream below this share of its requested rate is a warning, below
/// `STREAM_FAIL_SHARE` of the control rate a failure.
pub const STREAM_WARN_SHARE: f64 = 0.8;
pub const STREAM_FAIL_SHARE: f64 = 0.5;

/// Every check of the observation, the config and the mission.
pub fn evaluate(obs: &Observation, cfg: &CompanionConfig, mission: Option<&Mission>) -> Report {
    let mut checks = link_checks(obs, cfg);
    if obs.autopilot.is_some() {
        match obs.kind.unwrap_or(cfg.autopilot) {
            AutopilotKind::Px4 => checks.extend(px4_checks(obs, cfg)),
            AutopilotKind::ArduPilot => checks.extend(ardupilot_checks(obs, cfg)),
        }
        checks.extend(stream_checks(obs, cfg));
        checks.push(super::truth::truth_check(obs, cfg));
        checks.push(arming_check(obs, cfg));
    }
    if let Some(m) = mission {
        checks.extend(mission_checks(obs, cfg, m, true));
    }
    Report { checks }
}

/// Would the vehicle arm now? SYS_STATUS's pre-arm bit, and the reasons it
/// gives: PX4's arming-check events, ArduPilot's "PreArm:" texts. A vehicle
/// that is not ready yet is a warning, not a failure: right after boot PX4
/// refuses for its first seconds, and `fly` asks again until
/// `flight.arm_timeout_s`.
pub fn arming_check(obs: &Observation, cfg: &CompanionConfig) -> Check {
    let mut reasons: Vec<String> = obs
        .statustexts
        .iter()
        .map(|(_, t)| t)
        .filter(|t| crate::backend::mavlink::is_prearm_text(t) || t.starts_with("Preflight Fail") || t.starts_with("Arming denied"))
        .cloned()
        .collect();
    reasons.extend(obs.events.iter().cloned());
    reasons.dedup();
    let said = if reasons.is_empty() {
        "it gave no reason".to_string()
    } else {
        format!("it says \"{}\"", reasons.join("\"; \""))
    };
    let wait = cfg.arm_timeout.as_secs_f64();
    match obs.prearm_ok {
        Some(true) => Check::pass("vehicle.armable", "pre-arm checks pass (SYS_STATUS)"),
        Some(false) => Check::warn(
            "vehicle.armable",
            format!("not ready to arm yet (SYS_STATUS pre-arm checks failing); {said}"),
            format!("wait for the estimator to settle (PX4: ~15 s after boot), or fix what it names; `fly` asks again for up to flight.arm_timeout_s = {wait:.0} s"),
        ),
        // The reasons alone say the vehicle is not ready (this PX4 build's
        // SYS_STATUS carries no pre-arm bit the common dialect decodes).
        None if !reasons.is_empty() => Check::warn(
            "vehicle.armable",
            format!("not ready to arm yet: {said}"),
            format!("wait for the estimator to settle (PX4: seconds after boot), or fix what it names; `fly` asks again for up to flight.arm_timeout_s = {wait:.0} s"),
        ),
        None => Check::warn(
            "vehicle.armable",
            "no SYS_STATUS with the pre-arm check bit and no arming-check message in the window: readiness unknown",
            "check that SYS_STATUS streams on this link (PX4 and ArduPilot send it by default)",
        ),
    }
}

fn param(obs: &Observation, name: &str) -> Option<f64> {
    obs.params.get(name).copied().filter(|v| v.is_finite())
}

fn int(obs: &Observation, name: &str) -> Option<i64> {
    param(obs, name).map(|v| v.round() as i64)
}

fn missing(id: &str, name: &str) -> Check {
    Check::warn(
        id,
        format!("{name} could not be read (no PARAM_VALUE after 3 requests)"),
        format!("check the firmware has {name}; read it by hand (QGroundControl parameters, or `param show {name}` in the PX4 shell)"),
    )
}

pub fn link_checks(obs: &Observation, cfg: &CompanionConfig) -> Vec<Check> {
    let serial = matches!(cfg.client.url, LinkUrl::Serial { .. });
    let Some(ap) = obs.autopilot.as_ref() else {
        return vec![no_autopilot_check(obs, cfg, serial)];
    };
    let mut out = vec![frames_check(obs, serial), version_check(obs), heartbeat_check(ap, cfg)];
    out.extend(autopilot_kind_check(obs, ap, cfg));
    out.push(peers_check(obs, ap, cfg));
    out.push(timesync_check(obs));
    out.push(rtt_check(obs, cfg));
    out
}

/// Frames received and the share with a bad CRC.
struct FrameCounts {
    frames: u64,
    bad: u64,
    crc_share: f64,
}

fn frame_counts(obs: &Observation) -> FrameCounts {
    let frames = obs.frames_v1 + obs.frames_v2;
    let bad = obs.link.rx_bad_crc;
    let crc_share = if frames + bad > 0 {
        bad as f64 / (frames + bad) as f64
    } else {
        0.0
    };
    FrameCounts { frames, bad, crc_share }
}

/// No autopilot heard: why, from what did arrive (nothing, bytes, frames).
fn no_autopilot_check(obs: &Observation, cfg: &CompanionConfig, serial: bool) -> Check {
    let l = &obs.link;
    let FrameCounts { frames, bad, .. } = frame_counts(obs);
    let secs = obs.elapsed_s;
    let (detail, fix) = if l.rx_bytes == 0 {
        (
            format!("no bytes at all in {secs:.1} s on {}", cfg.client.url),
            if serial {
                "nothing arrives: check the wiring (the companion's TX to the autopilot's RX and RX to TX, common ground), that the port is enabled (PX4: MAV_1_CONFIG = TELEM2; ArduPilot: SERIALn_PROTOCOL = 2) and that no other program (a serial console, getty, ModemManager) holds the device".to_string()
            } else {
                "nothing arrives: the autopilot sends elsewhere. PX4 SITL's offboard link sends to port 14540: connect with udpin:0.0.0.0:14540; on hardware check the companion's IP in the autopilot's MAVLink/UDP setup and the firewall".to_string()
            },
        )
    } else if frames == 0 {
        (
            format!(
                "{} bytes but no valid MAVLink frame in {secs:.1} s ({} frames with a bad CRC, {} stray bytes)",
                l.rx_bytes, bad, l.rx_garbage_bytes
            ),
            if serial {
                "bytes but no frames: the baud rates differ (set the URL's baud to the autopilot's SER_TEL2_BAUD / SERIALn_BAUD, e.g. serial:/dev/ttyAMA0:921600) or the port speaks another protocol (PX4 MAV_1_CONFIG, ArduPilot SERIALn_PROTOCOL = 2)".to_string()
            } else {
                "bytes but no frames: the sender is not MAVLink (another service on this port?) or MAVLink 2 signing is on".to_string()
            },
        )
    } else {
        (
            format!(
                "{frames} frames but no autopilot HEARTBEAT from component {} (heard: {})",
                cfg.client.component_id,
                peers_text(obs)
            ),
            format!(
                "the autopilot is component {} with an autopilot type; set [connection] component_id / system_id to what the autopilot uses",
                cfg.client.component_id
            ),
        )
    };
    Check::fail("link.frames", detail, fix)
}

fn frames_check(obs: &Observation, serial: bool) -> Check {
    let l = &obs.link;
    let FrameCounts { frames, bad, crc_share } = frame_counts(obs);
    let detail = format!(
        "{} bytes, {frames} frames in {:.1} s; bad CRC {:.2} % ({bad}), {} stray bytes",
        l.rx_bytes,
        obs.elapsed_s,
        crc_share * 100.0,
        l.rx_garbage_bytes
    );
    if crc_share > BAD_CRC_WARN {
        Check::warn(
            "link.frames",
            detail,
            if serial {
                "a noisy line: shorten or shield the cable, check the common ground, or lower the baud rate on both ends"
            } else {
                "frames arrive damaged: another sender shares the port, or the network corrupts datagrams"
            },
        )
    } else {
        Check::pass("link.frames", detail)
    }
}

fn version_check(obs: &Observation) -> Check {
    if obs.frames_v2 == 0 {
        Check::warn(
            "link.version",
            format!(
                "MAVLink 1 only ({} frames): no message id above 255 (ODOMETRY, CURRENT_MODE)",
                obs.frames_v1
            ),
            "switch the link to MAVLink 2: PX4 MAV_PROTO_VER = 2, ArduPilot SERIALn_PROTOCOL = 2",
        )
    } else {
        Check::pass(
            "link.version",
            format!("MAVLink 2 ({} frames; {} MAVLink 1)", obs.frames_v2, obs.frames_v1),
        )
    }
}

fn heartbeat_check(ap: &Peer, cfg: &CompanionConfig) -> Check {
    match cfg.client.system_id {
        Some(id) if id != ap.system_id => Check::fail(
            "link.heartbeat",
            format!("the autopilot is system {} but the config expects {id}", ap.system_id),
            format!("set [connection] system_id = {} (or leave it out to discover it)", ap.system_id),
        ),
        _ => Check::pass(
            "link.heartbeat",
            format!(
                "autopilot {} {} at system {} component {}; we speak as {}.{} (onboard controller)",
                ap.autopilot, ap.mav_type, ap.system_id, ap.component_id, ap.system_id, cfg.client.own_component_id
            ),
        ),
    }
}

fn autopilot_kind_check(obs: &Observation, ap: &Peer, cfg: &CompanionConfig) -> Option<Check> {
    obs.kind.filter(|k| *k != cfg.autopilot).map(|kind| {
        Check::fail(
            "link.autopilot",
            format!("the config says {} but the vehicle is {}", cfg.autopilot, ap.autopilot),
            format!(
                "set autopilot = \"{}\" in the config",
                match kind {
                    AutopilotKind::Px4 => "px4",
                    AutopilotKind::ArduPilot => "ardupilot",
                }
            ),
        )
    })
}

fn peers_check(obs: &Observation, ap: &Peer, cfg: &CompanionConfig) -> Check {
    let others: Vec<_> = obs.peers.iter().filter(|p| !p.is_autopilot).collect();
    let rival = others
        .iter()
        .find(|p| p.system_id == ap.system_id && p.component_id == cfg.client.own_component_id);
    if let Some(r) = rival {
        Check::fail(
            "link.peers",
            format!(
                "another {} already uses {}.{}, our identity",
                r.mav_type, r.system_id, r.component_id
            ),
            "stop the other companion program (MAVROS, MAVSDK server, a second quadapt) or give this one another own_component_id",
        )
    } else if others.is_empty() {
        Check::pass("link.peers", "no other component or ground station on this link")
    } else {
        Check::pass("link.peers", format!("also on this link: {}", peers_text_of(&others)))
    }
}

fn timesync_check(obs: &Observation) -> Check {
    if obs.timesync_peers.is_empty() {
        Check::pass("link.timesync", "no other TIMESYNC requester")
    } else {
        let who: Vec<String> = obs.timesync_peers.iter().map(|(s, c)| format!("{s}.{c}")).collect();
        Check::warn(
            "link.timesync",
            format!("competing TIMESYNC requesters: {}", who.join(", ")),
            "two time-sync peers make the autopilot's offset jump: disable it in the other (MAVROS: timesync_rate 0; MAVSDK: one connection only)",
        )
    }
}

fn rtt_check(obs: &Observation, cfg: &CompanionConfig) -> Check {
    let mut rtt = obs.rtt_ms.clone();
    rtt.sort_by(|a, b| a.total_cmp(b));
    if rtt.is_empty() {
        Check::warn(
            "link.rtt",
            format!("no TIMESYNC answer to {} requests", obs.timesync_sent),
            "the round trip is unknown: PX4 answers TIMESYNC always, ArduPilot from 4.1; update the firmware",
        )
    } else {
        let p50 = rtt[rtt.len() / 2];
        let max = rtt[rtt.len() - 1];
        let detail = format!(
            "round trip p50 {p50:.1} ms, max {max:.1} ms ({} of {} TIMESYNC answered)",
            rtt.len(),
            obs.timesync_sent
        );
        let period_ms = 1e3 / cfg.rate_hz;
        if p50 > RTT_WARN_MS || p50 > period_ms {
            Check::warn(
                "link.rtt",
                detail,
                format!(
                    "the link, not the controller, limits tracking (control period {period_ms:.0} ms): use a wired or faster link, raise the baud rate, or lower the stream load"
                ),
            )
        } else {
            Check::pass("link.rtt", detail)
        }
    }
}

fn peers_text(obs: &Observation) -> String {
    let all: Vec<_> = obs.peers.iter().collect();
    if all.is_empty() {
        "no HEARTBEAT".into()
    } else {
        peers_text_of(&all)
    }
}

fn peers_text_of(peers: &[&Peer]) -> String {
    peers
        .iter()
        .map(|p| {
            format!(
                "{} {}.{}{}",
                p.mav_type,
                p.system_id,
                p.component_id,
                if p.is_gcs { " (ground station)" } else { "" }
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

fn firmware_check(obs: &Observation, id: &str) -> Check {
    match obs.firmware {
        Some(v) => Check::pass(id, format!("firmware {} (AUTOPILOT_VERSION)", words::firmware_version(v))),
        None => Check::warn(
            id,
            "no AUTOPILOT_VERSION answer to REQUEST_MESSAGE",
            "the firmware is older than MAVLink's REQUEST_MESSAGE (PX4 < 1.10, ArduPilot < 4.0): update it",
        ),
    }
}

pub fn px4_checks(obs: &Observation, cfg: &CompanionConfig) -> Vec<Check> {
    let rc_mode = int(obs, "COM_RC_IN_MODE");
    vec![
        firmware_check(obs, "px4.firmware"),
        px4_setpoint_forwarding(obs),
        px4_link_mode(obs),
        px4_link_forwarding(obs),
        px4_offboard_loss(obs, cfg),
        px4_rc_loss_exceptions(obs, rc_mode),
        px4_link_loss_exceptions(obs),
        px4_rc_in_mode(rc_mode),
        px4_position(obs),
    ]
}

/// MAV_FWDEXTSP: are the companion's setpoints passed on at all.
fn px4_setpoint_forwarding(obs: &Observation) -> Check {
    match int(obs, "MAV_FWDEXTSP") {
        Some(1) => Check::pass("px4.MAV_FWDEXTSP", "1: external setpoints are forwarded to the controller"),
        Some(v) => Check::fail(
            "px4.MAV_FWDEXTSP",
            format!("{v}: PX4 drops every SET_POSITION_TARGET_LOCAL_NED from the companion; OFFBOARD never sees a setpoint"),
            "param set MAV_FWDEXTSP 1",
        ),
        None => missing("px4.MAV_FWDEXTSP", "MAV_FWDEXTSP"),
    }
}

/// MAV_n_MODE of the companion's link: the Onboard stream profile.
fn px4_link_mode(obs: &Observation) -> Check {
    let n = obs.mav_instance;
    let mode_name = format!("MAV_{n}_MODE");
    match int(obs, &mode_name) {
        Some(2) | Some(11) => Check::pass(
            format!("px4.{mode_name}"),
            format!(
                "{}: the companion's link streams at onboard rates",
                words::px4_mavlink_mode(int(obs, &mode_name).unwrap_or(2))
            ),
        ),
        Some(v) => Check::warn(
            format!("px4.{mode_name}"),
            format!(
                "{v} ({}): not the Onboard profile, so LOCAL_POSITION_NED and ATTITUDE stream slowly unless requested",
                words::px4_mavlink_mode(v)
            ),
            format!("param set {mode_name} 2 (Onboard), then reboot"),
        ),
        None => missing(&format!("px4.{mode_name}"), &mode_name),
    }
}

/// MAV_n_FORWARD: does a ground station see the companion.
fn px4_link_forwarding(obs: &Observation) -> Check {
    let fwd_name = format!("MAV_{}_FORWARD", obs.mav_instance);
    match int(obs, &fwd_name) {
        Some(0) if obs.peers.iter().any(|p| p.is_gcs) => Check::warn(
            format!("px4.{fwd_name}"),
            "0: this link's messages are not forwarded, yet a ground station is present",
            format!("param set {fwd_name} 1 so the ground station sees the companion"),
        ),
        Some(v) => Check::pass(
            format!("px4.{fwd_name}"),
            if v == 0 {
                "0: the companion's messages stay on this link (set 1 for a ground station on TELEM1 to see them)".to_string()
            } else {
                "1: forwarded to the other links".to_string()
            },
        ),
        None => missing(&format!("px4.{fwd_name}"), &fwd_name),
    }
}

/// COM_OF_LOSS_T / COM_OBL_RC_ACT: how soon and how OFFBOARD ends when setpoints stop.
fn px4_offboard_loss(obs: &Observation, cfg: &CompanionConfig) -> Check {
    match (param(obs, "COM_OF_LOSS_T"), int(obs, "COM_OBL_RC_ACT")) {
        (Some(t), Some(act)) => {
            let action = words::px4_offboard_loss_action(act);
            let detail = format!("offboard loss after {t:.2} s of no setpoint (COM_OF_LOSS_T) -> {action} (COM_OBL_RC_ACT {act})");
            let period = 1.0 / cfg.rate_hz;
            if t < 3.0 * period {
                Check::fail(
                    "px4.COM_OF_LOSS_T",
                    format!("{detail}: shorter than three control periods ({:.3} s)", 3.0 * period),
                    format!("param set COM_OF_LOSS_T {:.1}", (5.0 * period).max(0.5)),
                )
            } else if act == 6 || act == 7 {
                Check::warn(
                    "px4.COM_OF_LOSS_T",
                    detail,
                    "param set COM_OBL_RC_ACT 5 (Hold) or 4 (Land): a lost companion should not cut the motors",
                )
            } else {
                Check::pass("px4.COM_OF_LOSS_T", detail)
            }
        }
        _ => missing("px4.COM_OF_LOSS_T", "COM_OF_LOSS_T / COM_OBL_RC_ACT"),
    }
}

/// COM_RCL_EXCEPT: does an RC loss end an offboard flight.
fn px4_rc_loss_exceptions(obs: &Observation, rc_mode: Option<i64>) -> Check {
    match int(obs, "COM_RCL_EXCEPT") {
        Some(v) => {
            let detail = format!("{v} ({}): modes exempt from the RC-loss failsafe", words::exception_bits(v));
            if rc_mode == Some(4) {
                Check::pass("px4.COM_RCL_EXCEPT", format!("{detail}; stick input is disabled, so no RC loss"))
            } else if v != 0 && v & words::OFFBOARD_EXCEPTION_BIT == 0 {
                Check::fail(
                    "px4.COM_RCL_EXCEPT",
                    format!("{detail}, but not Offboard: without an RC link an offboard flight ends in the RC-loss failsafe"),
                    format!(
                        "param set COM_RCL_EXCEPT {} (Offboard is bit 2, value 4; {} is value {})",
                        v | words::OFFBOARD_EXCEPTION_BIT,
                        words::exception_bits(v),
                        v
                    ),
                )
            } else if v & words::OFFBOARD_EXCEPTION_BIT != 0 {
                Check::pass("px4.COM_RCL_EXCEPT", format!("{detail}: an RC loss does not end OFFBOARD"))
            } else {
                Check::pass(
                    "px4.COM_RCL_EXCEPT",
                    format!("{detail}: an RC loss in OFFBOARD triggers the RC-loss failsafe (keep the transmitter on, or set 4)"),
                )
            }
        }
        None => missing("px4.COM_RCL_EXCEPT", "COM_RCL_EXCEPT"),
    }
}

/// COM_DLL_EXCEPT: does a ground-station link loss end an offboard flight.
fn px4_link_loss_exceptions(obs: &Observation) -> Check {
    match int(obs, "COM_DLL_EXCEPT") {
        Some(v) if v != 0 && v & words::OFFBOARD_EXCEPTION_BIT == 0 => Check::warn(
            "px4.COM_DLL_EXCEPT",
            format!(
                "{v} ({}): exempt from the ground-station link-loss failsafe, but not Offboard",
                words::exception_bits(v)
            ),
            format!(
                "param set COM_DLL_EXCEPT {} (Offboard is value 4)",
                v | words::OFFBOARD_EXCEPTION_BIT
            ),
        ),
        Some(v) => Check::pass(
            "px4.COM_DLL_EXCEPT",
            format!(
                "{v} ({}): modes exempt from the ground-station link-loss failsafe",
                words::exception_bits(v)
            ),
        ),
        None => missing("px4.COM_DLL_EXCEPT", "COM_DLL_EXCEPT"),
    }
}

/// COM_RC_IN_MODE, for the record.
fn px4_rc_in_mode(rc_mode: Option<i64>) -> Check {
    match rc_mode {
        Some(v) => Check::pass("px4.COM_RC_IN_MODE", format!("{v}: {}", words::px4_rc_in_mode(v))),
        None => missing("px4.COM_RC_IN_MODE", "COM_RC_IN_MODE"),
    }
}

/// A local position estimate, without which PX4 refuses OFFBOARD.
fn px4_position(obs: &Observation) -> Check {
    if obs.local_positions > 0 {
        Check::pass(
            "px4.position",
            format!("valid local position ({} LOCAL_POSITION_NED)", obs.local_positions),
        )
    } else {
        Check::fail(
            "px4.position",
            "no LOCAL_POSITION_NED: PX4 has no valid local position estimate, and refuses OFFBOARD without one",
            "give EKF2 a position: a GPS fix outdoors, or indoors vision/motion capture as VISION_POSITION_ESTIMATE or ODOMETRY with EKF2_EV_CTRL = 15 (EKF2_HGT_REF = 3)",
        )
    }
}

pub fn ardupilot_checks(obs: &Observation, cfg: &CompanionConfig) -> Vec<Check> {
    let mut out = vec![firmware_check(obs, "ardupilot.firmware")];
    match param(obs, "GUID_TIMEOUT") {
        Some(t) => {
            let detail = format!("{t:.2} s: GUIDED stops when velocity setpoints stop for that long");
            if t < 3.0 / cfg.rate_hz {
                out.push(Check::fail(
                    "ardupilot.GUID_TIMEOUT",
                    format!("{detail}: shorter than three control periods"),
                    "param set GUID_TIMEOUT 3",
                ));
            } else {
                out.push(Check::pass("ardupilot.GUID_TIMEOUT", detail));
            }
        }
        None => out.push(missing("ardupilot.GUID_TIMEOUT", "GUID_TIMEOUT")),
    }
    match int(obs, "GUID_OPTIONS") {
        Some(v) if v & (16 | 32) != 0 => out.push(Check::warn(
            "ardupilot.GUID_OPTIONS",
            format!(
                "{v} ({}): velocity setpoints are flown without the position/velocity loop",
                words::guid_options(v)
            ),
            format!("param set GUID_OPTIONS {}", v & !(16 | 32)),
        )),
        Some(v) => out.push(Check::pass("ardupilot.GUID_OPTIONS", format!("{v} ({})", words::guid_options(v)))),
        None => out.push(missing("ardupilot.GUID_OPTIONS", "GUID_OPTIONS")),
    }
    if obs.origin_known || obs.local_positions > 0 {
        out.push(Check::pass(
            "ardupilot.ekf_origin",
            format!(
                "the EKF has an origin{} ({} LOCAL_POSITION_NED)",
                if obs.origin_sent { " (set by --set-origin)" } else { "" },
                obs.local_positions
            ),
        ));
    } else {
        out.push(Check::fail(
            "ardupilot.ekf_origin",
            "no EKF origin (no GPS_GLOBAL_ORIGIN, no LOCAL_POSITION_NED): GUIDED needs a position and the local frame has no origin",
            "outdoors wait for a GPS fix; indoors send SET_GPS_GLOBAL_ORIGIN: rerun with --set-origin LAT,LON,ALT_M (your site, e.g. --set-origin 47.397742,8.545594,488), or from MAVProxy `module load message; message SET_GPS_GLOBAL_ORIGIN ...`",
        ));
    }
    let (gcs_name, gcs_id) = match (int(obs, "MAV_GCS_SYSID"), int(obs, "SYSID_MYGCS")) {
        (Some(v), _) => ("MAV_GCS_SYSID", Some(v)),
        (None, Some(v)) => ("SYSID_MYGCS", Some(v)),
        _ => ("SYSID_MYGCS", None),
    };
    let vehicle_id = obs.autopilot.as_ref().map(|a| a.system_id as i64).unwrap_or(1);
    match (int(obs, "FS_GCS_ENABLE"), gcs_id) {
        (Some(fs), Some(id)) => {
            let detail = format!(
                "FS_GCS_ENABLE {fs} ({}), ground station = system {id} ({gcs_name})",
                words::fs_gcs_enable(fs)
            );
            let gcs_heard = obs.peers.iter().any(|p| p.system_id as i64 == id);
            if id == vehicle_id {
                out.push(Check::fail(
                    "ardupilot.FS_GCS_ENABLE",
                    format!("{detail}: the companion speaks as system {vehicle_id}, so its heartbeats count as the ground station's"),
                    format!("param set {gcs_name} 255 (the ground station's id, not the vehicle's)"),
                ));
            } else if fs != 0 && !gcs_heard {
                out.push(Check::pass(
                    "ardupilot.FS_GCS_ENABLE",
                    format!("{detail}; no ground station heard on this link (the failsafe starts once one is heard)"),
                ));
            } else {
                out.push(Check::pass("ardupilot.FS_GCS_ENABLE", detail));
            }
        }
        _ => out.push(missing("ardupilot.FS_GCS_ENABLE", "FS_GCS_ENABLE / SYSID_MYGCS")),
    }
    let prearm: Vec<&String> = obs
        .statustexts
        .iter()
        .map(|(_, t)| t)
        .filter(|t| t.to_ascii_lowercase().starts_with("prearm"))
        .collect();
    if prearm.is_empty() {
        out.push(Check::pass(
            "ardupilot.prearm",
            format!(
                "no pre-arm failure reported (MAV_CMD_RUN_PREARM_CHECKS {})",
                obs.acks
                    .get(&(::mavlink::dialects::common::MavCmd::MAV_CMD_RUN_PREARM_CHECKS as u32))
                    .map_or("unanswered", |s| s.trim_start_matches("MAV_RESULT_"))
            ),
        ));
    } else {
        let mut uniq: Vec<&String> = Vec::new();
        for p in prearm {
            if !uniq.contains(&p) {
                uniq.push(p);
            }
        }
        out.push(Check::fail(
            "ardupilot.prearm",
            format!("the autopilot will refuse to arm: {}", uniq.iter().map(|s| format!("\"{s}\"")).collect::<Vec<_>>().join(", ")),
            "fix what each message names (calibration, GPS, EKF, battery, RC); ARMING_CHECK selects the checks, never disable them for flight",
        ));
    }
    out
}

pub fn stream_checks(obs: &Observation, cfg: &CompanionConfig) -> Vec<Check> {
    let mut out = Vec::new();
    let prefix = obs.kind.unwrap_or(cfg.autopilot).name();
    for s in &obs.streams {
        let id = format!("{prefix}.stream.{}", s.name);
        let ack = s.ack.as_deref().map(|a| a.trim_start_matches("MAV_RESULT_")).unwrap_or("no ACK");
        let detail = format!(
            "SET_MESSAGE_INTERVAL {:.0} Hz: {ack}; measured {:.1} Hz",
            s.requested_hz, s.measured_hz
        );
        let needed = if s.message_id == 32 { cfg.rate_hz } else { s.requested_hz };
        if s.measured_hz < STREAM_FAIL_SHARE * needed {
            let fix = if s.message_id == 32 && obs.local_positions == 0 {
                "no local position at all: see the position / EKF origin check".to_string()
            } else {
                format!(
                    "the link cannot carry {:.0} Hz: raise the baud rate (921600), use the Onboard link mode, or lower [control] rate_hz to {:.0}",
                    s.requested_hz,
                    (s.measured_hz * 0.9).floor().max(1.0)
                )
            };
            out.push(Check::fail(
                id,
                format!("{detail}: below half the control rate {:.0} Hz", needed),
                fix,
            ));
        } else if s.measured_hz < STREAM_WARN_SHARE * s.requested_hz {
            out.push(Check::warn(
                id,
                detail,
                "the autopilot does not reach the requested rate: lower the rate asked for or raise the link's capacity",
            ));
        } else {
            out.push(Check::pass(id, detail));
        }
    }
    out
}

/// The autopilot model with the limits the vehicle reported.
fn limits_from(obs: &Observation, kind: AutopilotKind) -> AutopilotParams {
    let mut ap = AutopilotParams::defaults(kind);
    match kind {
        AutopilotKind::Px4 => {
            if let Some(v) = param(obs, "MPC_XY_VEL_MAX") {
                ap.vel_max_xy = v;
            }
            if let Some(v) = param(obs, "MPC_ACC_HOR_MAX") {
                ap.acc_max_xy = v;
            }
            if let Some(v) = param(obs, "MPC_TILTMAX_AIR") {
                ap.tilt_max_deg = v;
            }
        }
        AutopilotKind::ArduPilot => {
            if let Some(v) = param(obs, "WPNAV_SPEED") {
                ap.vel_max_xy = v / 100.0;
            }
            if let Some(v) = param(obs, "WPNAV_ACCEL") {
                ap.acc_max_xy = v / 100.0;
            }
            if let Some(v) = param(obs, "PSC_JERK_XY") {
                ap.jerk_max_xy = v;
            }
            if let Some(v) = param(obs, "ANGLE_MAX") {
                ap.tilt_max_deg = v / 100.0;
            }
        }
    }
    ap
}

/// Peak horizontal jerk of the mission (m/s^3), by differences of its acceleration.
pub fn peak_jerk_xy(placed: &PlacedMission) -> f64 {
    let dt = 0.01;
    let steps = (placed.duration_s / dt).ceil() as usize;
    let mut prev: Option<Vec4> = None;
    let mut peak: f64 = 0.0;
    for k in 0..=steps {
        let a = placed.sample(k as f64 * dt).acc;
        if let Some(p) = prev {
            let j = ((a[0] - p[0]).powi(2) + (a[1] - p[1]).powi(2)).sqrt() / dt;
            if j.is_finite() {
                peak = peak.max(j);
            }
        }
        prev = Some(a);
    }
    peak
}

/// `autopilot`: check against an autopilot's limits too (not for the AR.Drone).
pub fn mission_checks(obs: &Observation, cfg: &CompanionConfig, mission: &Mission, autopilot: bool) -> Vec<Check> {
    let mut out = Vec::new();
    let kind = obs.kind.unwrap_or(cfg.autopilot);
    let read = !obs.params.is_empty();
    let ap = limits_from(obs, kind);
    let peak = mission.trajectory.peak_kinematics();
    let findings = feasibility::check(&peak, &cfg.scale, Some(&ap).filter(|_| autopilot));
    let source = match (autopilot, read) {
        (false, _) => "no autopilot limits",
        (true, true) => "the vehicle's parameters",
        (true, false) => "default limits",
    };
    let id = "mission.limits";
    let summary = format!(
        "{}: peak {:.2} m/s horizontal, {:.2} m/s vertical, {:.2} m/s^2, {:.2} rad/s yaw against command scale {:?} and {source}",
        mission.name, peak.speed_xy, peak.speed_z, peak.accel, peak.yaw_rate, cfg.scale
    );
    match findings.iter().max_by_key(|f| f.severity == Severity::Refuse) {
        Some(f) if f.severity == Severity::Refuse => out.push(Check::fail(id, format!("{summary}: {}", f.what), f.fix.clone())),
        Some(f) => out.push(Check::warn(id, format!("{summary}: {}", f.what), f.fix.clone())),
        None => out.push(Check::pass(id, summary)),
    }
    // The setpoint shaping: ArduPilot jerk-limits every velocity change.
    let placed = PlacedMission::new(mission, &Vec4::zeros());
    if autopilot && kind == AutopilotKind::ArduPilot {
        let jerk = peak_jerk_xy(&placed);
        let detail = format!(
            "peak jerk {jerk:.2} m/s^3 against PSC_JERK_XY {:.2} m/s^3; peak acceleration {:.2} m/s^2 against WPNAV_ACCEL {:.0} cm/s^2",
            ap.jerk_max_xy,
            peak.accel,
            ap.acc_max_xy * 100.0
        );
        if jerk > ap.jerk_max_xy || peak.accel > ap.acc_max_xy {
            out.push(Check::warn(
                "mission.shaping",
                format!("{detail}: GUIDED's shaping will lag the reference"),
                format!(
                    "param set PSC_JERK_XY {:.1} and WPNAV_ACCEL {:.0}, or slow the mission",
                    (jerk * 1.25).max(ap.jerk_max_xy),
                    (peak.accel * 125.0).max(ap.acc_max_xy * 100.0)
                ),
            ));
        } else {
            out.push(Check::pass("mission.shaping", detail));
        }
    }
    match cfg.geofence {
        None => out.push(Check::pass("mission.geofence", "no geofence configured")),
        Some(f) => {
            let dt = 0.05;
            let steps = (mission.duration_s / dt).ceil() as usize;
            let mut worst: Option<(f64, [f64; 3])> = None;
            for k in 0..=steps {
                let t = k as f64 * dt;
                let p = placed.sample(t).pose;
                let out_by = (0..3)
                    .map(|i| (f.min[i] - p[i]).max(p[i] - f.max[i]))
                    .fold(f64::NEG_INFINITY, f64::max);
                if out_by > 0.0 && worst.is_none_or(|(w, _)| out_by > w) {
                    worst = Some((out_by, [p[0], p[1], p[2]]));
                }
            }
            match worst {
                Some((by, p)) => out.push(Check::fail(
                    "mission.geofence",
                    format!(
                        "the mission leaves the geofence [{:?}, {:?}] by {by:.2} m (at [{:.2}, {:.2}, {:.2}] m from the start point)",
                        f.min, f.max, p[0], p[1], p[2]
                    ),
                    "widen [geofence] min/max or shrink the mission",
                )),
                None => out.push(Check::pass(
                    "mission.geofence",
                    format!("the mission stays inside the geofence [{:?}, {:?}]", f.min, f.max),
                )),
            }
        }
    }
    out
}

/// Whether the report allows a flight (exit code 0).
pub fn flight_allowed(report: &Report) -> bool {
    !report.checks.iter().any(|c| c.verdict == Verdict::Fail)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::companion::embedded;
    use crate::link::LinkCounters;

    fn serial_cfg() -> CompanionConfig {
        CompanionConfig::parse(embedded::PX4_SERIAL, std::path::Path::new("px4-serial.toml")).unwrap()
    }

    #[test]
    fn silence_is_wiring_and_bytes_without_frames_is_the_baud_rate() {
        let cfg = serial_cfg();
        let silent = Observation {
            elapsed_s: 5.0,
            ..Default::default()
        };
        let c = &link_checks(&silent, &cfg)[0];
        assert_eq!((c.id.as_str(), c.verdict), ("link.frames", Verdict::Fail));
        assert!(c.fix.as_deref().unwrap().contains("TX"), "{c:?}");
        let noise = Observation {
            link: LinkCounters {
                rx_bytes: 4000,
                rx_garbage_bytes: 3900,
                ..Default::default()
            },
            elapsed_s: 5.0,
            ..Default::default()
        };
        let c = &link_checks(&noise, &cfg)[0];
        assert_eq!(c.verdict, Verdict::Fail);
        assert!(c.detail.contains("4000 bytes but no valid MAVLink frame"), "{c:?}");
        assert!(c.fix.as_deref().unwrap().contains("baud"), "{c:?}");
    }

    #[test]
    fn rc_exception_bits_decide_the_verdict() {
        let cfg = serial_cfg();
        let with = |bits: f64, rc_mode: f64| {
            let mut obs = Observation::default();
            obs.params.insert("COM_RCL_EXCEPT".into(), bits);
            obs.params.insert("COM_RC_IN_MODE".into(), rc_mode);
            px4_checks(&obs, &cfg).into_iter().find(|c| c.id == "px4.COM_RCL_EXCEPT").unwrap()
        };
        assert_eq!(with(0.0, 3.0).verdict, Verdict::Pass);
        assert_eq!(with(4.0, 3.0).verdict, Verdict::Pass);
        assert_eq!(with(6.0, 3.0).verdict, Verdict::Pass);
        let wrong = with(2.0, 3.0);
        assert_eq!(wrong.verdict, Verdict::Fail);
        assert!(wrong.fix.unwrap().starts_with("param set COM_RCL_EXCEPT 6"));
        // No sticks at all: no RC loss to be exempt from.
        assert_eq!(with(2.0, 4.0).verdict, Verdict::Pass);
    }

    #[test]
    fn armable_says_why_a_vehicle_is_not_ready_and_never_fails() {
        let cfg = serial_cfg();
        let ready = Observation {
            prearm_ok: Some(true),
            ..Default::default()
        };
        assert_eq!(arming_check(&ready, &cfg).verdict, Verdict::Pass);
        // PX4 right after boot: its error events name the failing checks.
        let px4 = Observation {
            events: vec!["Heading estimate not stable".into()],
            ..Default::default()
        };
        let c = arming_check(&px4, &cfg);
        assert_eq!(c.verdict, Verdict::Warn);
        assert!(
            c.detail.contains("not ready to arm yet") && c.detail.contains("Heading estimate"),
            "{c:?}"
        );
        assert!(c.fix.as_deref().unwrap().contains("arm_timeout_s = 60"), "{c:?}");
        // ArduPilot: its PreArm text with the pre-arm bit clear; other texts are not reasons.
        let ap = Observation {
            prearm_ok: Some(false),
            statustexts: vec![
                ("CRITICAL".into(), "PreArm: Gyros inconsistent".into()),
                ("INFO".into(), "EKF3 IMU0 is using GPS".into()),
            ],
            ..Default::default()
        };
        let c = arming_check(&ap, &cfg);
        assert_eq!(c.verdict, Verdict::Warn);
        assert!(
            c.detail.contains("PreArm: Gyros inconsistent") && !c.detail.contains("EKF3"),
            "{c:?}"
        );
        let unknown = arming_check(&Observation::default(), &cfg);
        assert!(
            unknown.verdict == Verdict::Warn && unknown.detail.contains("readiness unknown"),
            "{unknown:?}"
        );
    }
}
