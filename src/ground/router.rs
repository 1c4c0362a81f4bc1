//! Routing by header between the autopilot and the ground-station
//! endpoints: the pure decision ([`GcsRouter`]); `forward.rs` acts on it.

use super::allowlist::observer_may_send;
use super::frame::AnyFrame;
use super::signing::{Guard, Verdict};
use super::table::RoutingTable;
use ::mavlink::dialects::common::*;
use std::time::Instant;

/// Routing index of the autopilot's link; ground-station endpoint `k` is `k + 1`.
pub const AUTOPILOT: usize = 0;

/// What becomes of a frame from a ground station: the pure part of routing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GcsDecision {
    /// Dropped at the gate (signing on): unsigned, badly signed or replayed.
    Refused(Verdict),
    /// Dropped: from the ground, yet in the name of the autopilot's system
    /// (heard on its link) or ours: a spoof, or our own signed frames
    /// reflected back.
    Spoofed,
    /// A COMMAND_LONG to the bridge's own component, with its signature's
    /// verdict when signing is on.
    Command(Option<Verdict>),
    /// Something else for the bridge's component: nowhere to route it.
    OwnComponent,
    /// Out to these routing indices ([`AUTOPILOT`], then endpoint `k` as
    /// `k + 1`). `refused_system_id`: a frame from a system id not allowed
    /// beyond what an observer may send, held back from the autopilot (and
    /// answered, see `Refusals::answer`).
    Forward { dests: Vec<usize>, refused_system_id: bool },
}

/// The routing state of the ground-station side (the table, the signing
/// gate, who may act on the autopilot). Pure: no I/O; the caller passes
/// the time. The runtime and the fuzz target (fuzz/fuzz_targets/router_signing.rs) share it.
#[derive(Debug, Clone)]
pub struct GcsRouter {
    pub table: RoutingTable,
    guard: Option<Guard>,
    allowed_system_ids: Vec<u8>,
    endpoints: usize,
}

impl GcsRouter {
    /// `guard`: with signing on; `endpoints`: how many ground-station endpoints.
    pub fn new(guard: Option<Guard>, allowed_system_ids: Vec<u8>, endpoints: usize) -> GcsRouter {
        GcsRouter {
            table: RoutingTable::new(),
            guard,
            allowed_system_ids,
            endpoints,
        }
    }

    fn gcs_indices(&self) -> Vec<usize> {
        (1..=self.endpoints).collect()
    }

    /// Our clock as a signing timestamp (`None` before 2015), for the
    /// signing gate's replay window (see `Verifier::set_clock`).
    pub fn set_signing_clock(&mut self, now: Option<u64>) {
        if let Some(g) = &mut self.guard {
            g.set_clock(now);
        }
    }

    /// The ground-station endpoints a frame from the autopilot goes to.
    pub fn from_autopilot(&mut self, source: (u8, u8), target: Option<(u8, u8)>, now: Instant) -> Vec<usize> {
        self.table.learn(AUTOPILOT, source.0, source.1, now);
        self.table.destinations_from(AUTOPILOT, source, target, &self.gcs_indices())
    }

    /// A frame from ground-station endpoint `k` (0-based), the bridge being
    /// `own` (system, component). Also returns whether the frame may teach
    /// where its sender is (signed with our key, with signing on).
    pub fn from_gcs(&mut self, k: usize, f: &AnyFrame, own: (u8, u8), now: Instant) -> (GcsDecision, bool) {
        let index = k + 1;
        let (sys, comp) = f.source();
        if sys == own.0 || self.table.system_heard_on(AUTOPILOT, sys) {
            return (GcsDecision::Spoofed, false);
        }
        let admission = self.guard.as_mut().map(|g| g.admit(f.raw()));
        let target = f.target();
        let ours = target.is_some_and(|(s, c)| c == own.1 && (s == own.0 || s == 0));
        if let Some(a) = admission.filter(|a| !a.route) {
            return (GcsDecision::Refused(a.verdict), false);
        }
        // Only frames signed with our key (with signing on) teach routes, so
        // that a stranger using a ground station's ids cannot draw its traffic.
        let trusted = admission.is_none_or(|a| a.trusted);
        if trusted {
            self.table.learn(index, sys, comp, now);
        }
        if ours {
            return match f.message() {
                Some(MavMessage::COMMAND_LONG(_)) => (GcsDecision::Command(admission.map(|a| a.verdict)), trusted),
                _ => (GcsDecision::OwnComponent, trusted),
            };
        }
        let mut all = vec![AUTOPILOT];
        all.extend(self.gcs_indices());
        self.table.expire(now);
        let mut dests = self.table.destinations_from(index, (sys, comp), target, &all);
        let refused_system_id = dests.contains(&AUTOPILOT) && !self.allowed_system_ids.contains(&sys) && !observer_may_send(f);
        if refused_system_id {
            dests.retain(|d| *d != AUTOPILOT);
        }
        (GcsDecision::Forward { dests, refused_system_id }, trusted)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::mavlink::command_long;
    use crate::codec::mavlink::{decode_datagram, encode, FrameDecoder, RawFrame};
    use crate::ground::commands::CMD_STATUS;
    use crate::ground::refusals::refusal_answer;
    use crate::ground::signing::Signer;
    use ::mavlink::{MavHeader, MavlinkVersion};
    use std::sync::atomic::{AtomicU64, Ordering};

    const KEY: [u8; 32] = [3u8; 32];
    const BRIDGE: (u8, u8) = (1, 191);

    fn frame(sys: u8, msg: &MavMessage, signed: bool) -> AnyFrame {
        let mut raw = encode(
            MavlinkVersion::V2,
            MavHeader {
                system_id: sys as _,
                component_id: 190,
                sequence: 0,
            },
            msg,
        );
        if signed {
            // Each frame a later timestamp (10 us apart), as a signing ground station sends.
            static T: AtomicU64 = AtomicU64::new(1_700_000_000_000_000);
            Signer::new(KEY, 1).sign(&mut raw, T.fetch_add(10, Ordering::Relaxed));
        }
        let mut d = FrameDecoder::new();
        let mut out = Vec::new();
        decode_datagram(&mut d, &raw, &mut out);
        AnyFrame::Known(out.remove(0))
    }

    fn param_set(sys: u8, signed: bool) -> AnyFrame {
        let p = PARAM_SET_DATA {
            target_system: 1,
            target_component: 1,
            param_value: 1.0,
            ..Default::default()
        };
        frame(sys, &MavMessage::PARAM_SET(p), signed)
    }

    fn router(signing: bool) -> GcsRouter {
        let mut r = GcsRouter::new(signing.then(|| Guard::new(KEY, false)), vec![255], 2);
        r.from_autopilot((1, 1), None, Instant::now());
        r
    }

    #[test]
    fn with_signing_only_valid_frames_are_routed_and_unlisted_ids_do_not_act() {
        let now = Instant::now();
        let mut r = router(true);
        assert_eq!(
            r.from_gcs(0, &param_set(255, false), BRIDGE, now),
            (GcsDecision::Refused(Verdict::Unsigned), false)
        );
        let (d, trusted) = r.from_gcs(0, &param_set(255, true), BRIDGE, now);
        assert!(trusted);
        assert_eq!(
            d,
            GcsDecision::Forward {
                dests: vec![AUTOPILOT],
                refused_system_id: false
            }
        );
        // Signed, but a system id not allowed: held back from the autopilot.
        let (d, _) = r.from_gcs(1, &param_set(77, true), BRIDGE, now);
        assert_eq!(
            d,
            GcsDecision::Forward {
                dests: vec![],
                refused_system_id: true
            }
        );
        // A command to the bridge carries its verdict.
        let cmd = command_long(CMD_STATUS, [0.0; 7], BRIDGE, 0);
        assert_eq!(
            r.from_gcs(0, &frame(255, &cmd, true), BRIDGE, now).0,
            GcsDecision::Command(Some(Verdict::Valid))
        );
        // An id our dialect does not know (ArduPilot's RALLY_FETCH_POINT, 176)
        // to (1, 1): by its target offsets, to the autopilot alone.
        let mut raw = vec![0xFD, 3, 0, 0, 0, 255, 190, 176, 0, 0, 1, 1, 7, 0, 0];
        Signer::new(KEY, 1).sign(&mut raw, 1_800_000_000_000_000);
        let unknown = AnyFrame::Unknown(RawFrame {
            header: MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: 0,
            },
            version: MavlinkVersion::V2,
            msg_id: 176,
            raw,
        });
        assert_eq!(
            r.from_gcs(0, &unknown, BRIDGE, now).0,
            GcsDecision::Forward {
                dests: vec![AUTOPILOT],
                refused_system_id: false
            }
        );
    }

    fn forward_to_autopilot(r: &mut GcsRouter, f: &AnyFrame) -> bool {
        match r.from_gcs(0, f, BRIDGE, Instant::now()).0 {
            GcsDecision::Forward { dests, refused_system_id } => {
                assert_eq!(dests.contains(&AUTOPILOT), !refused_system_id, "{dests:?}");
                !refused_system_id
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn the_default_allowlist_lets_sdks_and_ground_stations_act_and_others_observe() {
        let allowed = crate::config::ground::GroundConfig::default().allowed_system_ids;
        let mut r = GcsRouter::new(None, allowed, 2);
        r.from_autopilot((1, 1), None, Instant::now());
        let arm = command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0., 0., 0., 0., 0., 0.], (1, 1), 0);
        // MAVSDK (245), QGroundControl / MAVProxy / pymavlink (255).
        for sys in [245, 250, 255] {
            assert!(forward_to_autopilot(&mut r, &frame(sys, &arm, false)), "system {sys}");
            assert!(forward_to_autopilot(&mut r, &param_set(sys, false)), "system {sys}");
        }
        // Any other id: what a read-only observer needs, nothing else.
        let interval = command_long(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [33.0, 1e5, 0., 0., 0., 0., 0.], (1, 1), 0);
        let observer = [
            MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
            MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
            }),
            MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                ..Default::default()
            }),
            interval,
        ];
        for m in &observer {
            assert!(forward_to_autopilot(&mut r, &frame(77, m, false)), "{m:?}");
        }
        let serial = MavMessage::SERIAL_CONTROL(SERIAL_CONTROL_DATA {
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        let signing = MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        let erase = MavMessage::LOG_ERASE(LOG_ERASE_DATA {
            target_system: 1,
            target_component: 1,
        });
        for m in [arm, serial, signing, erase] {
            assert!(!forward_to_autopilot(&mut r, &frame(77, &m, false)), "{m:?}");
        }
    }

    #[test]
    fn a_refusal_by_policy_is_answered_in_the_targets_name() {
        let decode = |raw: Vec<u8>| {
            let mut d = FrameDecoder::new();
            let mut out = Vec::new();
            decode_datagram(&mut d, &raw, &mut out);
            out.remove(0)
        };
        let arm = command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0., 0., 0., 0., 0., 0.], (1, 1), 0);
        let ack = decode(refusal_answer(&frame(77, &arm, false), (1, 1), 0).unwrap());
        assert_eq!((ack.header.system_id, ack.header.component_id), (1, 1));
        match ack.message {
            MavMessage::COMMAND_ACK(a) => {
                assert_eq!(a.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
                assert_eq!(a.result, MavResult::MAV_RESULT_DENIED);
                assert_eq!((a.target_system, a.target_component), (77, 190));
            }
            other => panic!("{other:?}"),
        }
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            target_system: 1,
            target_component: 1,
            count: 3,
            ..Default::default()
        });
        match decode(refusal_answer(&frame(77, &count, false), (1, 1), 0).unwrap()).message {
            MavMessage::MISSION_ACK(a) => assert_eq!(a.mavtype, MavMissionResult::MAV_MISSION_DENIED),
            other => panic!("{other:?}"),
        }
        assert!(refusal_answer(&param_set(77, false), (1, 1), 0).is_none());
    }

    #[test]
    fn frames_from_the_ground_in_the_autopilots_name_or_ours_are_refused() {
        for signing in [false, true] {
            let mut r = router(signing);
            let now = Instant::now();
            // The autopilot's system id (heard on its link), signed or not:
            // a spoof, or our own signed frame sent back to us.
            let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
            assert_eq!(r.from_gcs(0, &frame(1, &hb, signing), BRIDGE, now), (GcsDecision::Spoofed, false));
            assert_eq!(r.from_gcs(0, &param_set(1, signing), BRIDGE, now).0, GcsDecision::Spoofed);
            // Nothing was learnt from it: the autopilot's frames still go to every ground station.
            assert_eq!(r.from_autopilot((1, 1), None, now), vec![1, 2]);
            assert!(!r.table.heard_on(1, 1, 190));
        }
        // Our own system id before the autopilot is heard.
        let mut r = GcsRouter::new(None, vec![255], 1);
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        assert_eq!(
            r.from_gcs(0, &frame(BRIDGE.0, &hb, false), BRIDGE, Instant::now()).0,
            GcsDecision::Spoofed
        );
    }

    fn raw(sys: u8, msg_id: u32, payload: &[u8]) -> AnyFrame {
        let mut raw = vec![0xFD, payload.len() as u8, 0, 0, 0, sys, 190];
        raw.extend(&msg_id.to_le_bytes()[..3]);
        raw.extend(payload);
        raw.extend([0, 0]);
        AnyFrame::Unknown(RawFrame {
            header: MavHeader {
                system_id: sys as _,
                component_id: 190,
                sequence: 0,
            },
            version: MavlinkVersion::V2,
            msg_id,
            raw,
        })
    }

    #[test]
    fn frames_the_dialect_does_not_decode_go_where_their_target_says() {
        let mut r = router(false);
        // MAV_CMD_DO_START_MAG_CAL (42424) in a COMMAND_LONG to (1, 1): to
        // the autopilot only, not broadcast to the other ground station.
        let mut p = [0u8; 33];
        p[28..30].copy_from_slice(&42424u16.to_le_bytes());
        p[30] = 1;
        p[31] = 1;
        let mag_cal = raw(255, 76, &p);
        assert_eq!(mag_cal.target(), Some((1, 1)));
        assert!(forward_to_autopilot(&mut r, &mag_cal));
        match r.from_gcs(0, &mag_cal, BRIDGE, Instant::now()).0 {
            GcsDecision::Forward { dests, .. } => assert_eq!(dests, vec![AUTOPILOT]),
            other => panic!("{other:?}"),
        }
        // From an unlisted id it is refused (not an observer's command) and answered.
        let from_stranger = raw(77, 76, &p);
        assert!(!forward_to_autopilot(&mut r, &from_stranger));
        assert!(refusal_answer(&from_stranger, (1, 1), 0).is_some());
        // ArduPilot's DEVICE_OP_WRITE (11002) to (1, 1): targeted, and not an observer's.
        let op = raw(255, 11002, &[0, 0, 0, 0, 1, 1]);
        match r.from_gcs(0, &op, BRIDGE, Instant::now()).0 {
            GcsDecision::Forward { dests, .. } => assert_eq!(dests, vec![AUTOPILOT]),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn without_signing_everything_is_routed_as_before() {
        let now = Instant::now();
        let mut r = router(false);
        assert_eq!(
            r.from_gcs(0, &param_set(255, false), BRIDGE, now),
            (
                GcsDecision::Forward {
                    dests: vec![AUTOPILOT],
                    refused_system_id: false
                },
                true
            )
        );
        let cmd = command_long(CMD_STATUS, [0.0; 7], (0, 191), 0);
        assert_eq!(r.from_gcs(0, &frame(255, &cmd, false), BRIDGE, now).0, GcsDecision::Command(None));
    }
}
