//! The vehicle's side of the MAVLink mission protocol, so that a ground
//! station routed through the bridge can upload, download and clear a plan
//! as it does with PX4 or ArduPilot (QGroundControl reads the plan on every
//! connection; MAVProxy's `wp` and pymavlink scripts do the same by hand).
//!
//! The SITL stores plans (mission, fence, rally) and does not fly them: the
//! bridge flies its own missions in offboard/GUIDED. Pure: messages in,
//! replies out, time passed in; no socket and no clock.
//!
//! Upload: MISSION_COUNT -> MISSION_REQUEST_INT(0) -> MISSION_ITEM_INT(0) ->
//! ... -> MISSION_ACK. A request unanswered for [`ITEM_TIMEOUT_S`] is sent
//! again, [`ITEM_RETRIES`] times, then the upload is cancelled
//! (MAV_MISSION_OPERATION_CANCELLED) and the stored plan is kept. One upload
//! at a time: another system asking meanwhile gets MAV_MISSION_DENIED.
//! Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then one item per
//! MISSION_REQUEST_INT (or the float MISSION_REQUEST / MISSION_ITEM pair
//! older scripts use). MISSION_CLEAR_ALL empties one plan, or all three.

// MISSION_ITEM and MISSION_REQUEST are deprecated in favour of their _INT
// forms, but scripts still send them, and a vehicle answers them.
#![allow(deprecated)]

use mavlink::dialects::common::{
    MavFrame, MavMessage, MavMissionResult, MavMissionType, MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA,
    MISSION_REQUEST_INT_DATA,
};

/// Most items a plan may hold (PX4 boards hold about 500 on an SD card).
pub const MAX_ITEMS: u16 = 500;
/// A request for the next item is sent again after this long (s).
pub const ITEM_TIMEOUT_S: f64 = 1.0;
/// Requests sent again before the upload is given up.
pub const ITEM_RETRIES: u32 = 5;

/// Who sent a message: (system, component).
pub type Peer = (u8, u8);

#[derive(Debug, Clone)]
struct Upload {
    peer: Peer,
    kind: MavMissionType,
    count: u16,
    items: Vec<MISSION_ITEM_INT_DATA>,
    requested_at: f64,
    retries: u32,
}

/// Stored plans and the upload in progress.
#[derive(Debug, Clone)]
pub struct MissionServer {
    own: Peer,
    plans: [Vec<MISSION_ITEM_INT_DATA>; 3],
    upload: Option<Upload>,
}

fn slot(kind: MavMissionType) -> Option<usize> {
    match kind {
        MavMissionType::MAV_MISSION_TYPE_MISSION => Some(0),
        MavMissionType::MAV_MISSION_TYPE_FENCE => Some(1),
        MavMissionType::MAV_MISSION_TYPE_RALLY => Some(2),
        MavMissionType::MAV_MISSION_TYPE_ALL => None,
    }
}

fn is_global(frame: MavFrame) -> bool {
    let global = matches!(
        frame,
        MavFrame::MAV_FRAME_GLOBAL
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MavFrame::MAV_FRAME_GLOBAL_INT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    );
    global
}

/// MISSION_ITEM_INT's integer x/y: degrees x 1e7 in global frames, metres x
/// 1e4 in the others (the MAVLink definition of the message).
fn coordinate_scale(frame: MavFrame) -> f64 {
    if is_global(frame) {
        1e7
    } else {
        1e4
    }
}

fn to_int_coordinate(v: f32, scale: f64) -> Option<i32> {
    let x = (v as f64 * scale).round();
    (x.is_finite() && x >= i32::MIN as f64 && x <= i32::MAX as f64).then_some(x as i32)
}

fn item_from_float(m: &MISSION_ITEM_DATA) -> Option<MISSION_ITEM_INT_DATA> {
    let scale = coordinate_scale(m.frame);
    Some(MISSION_ITEM_INT_DATA {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x: to_int_coordinate(m.x, scale)?,
        y: to_int_coordinate(m.y, scale)?,
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: m.frame,
        current: m.current,
        autocontinue: m.autocontinue,
        mission_type: m.mission_type,
    })
}

fn item_to_float(m: &MISSION_ITEM_INT_DATA) -> MISSION_ITEM_DATA {
    let scale = coordinate_scale(m.frame);
    MISSION_ITEM_DATA {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x: (m.x as f64 / scale) as f32,
        y: (m.y as f64 / scale) as f32,
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: m.frame,
        current: m.current,
        autocontinue: m.autocontinue,
        mission_type: m.mission_type,
    }
}

impl MissionServer {
    /// A server answering as `own` (the autopilot's system and component).
    pub fn new(own: Peer) -> MissionServer {
        MissionServer {
            own,
            plans: Default::default(),
            upload: None,
        }
    }

    /// The stored plan of one kind (`MAV_MISSION_TYPE_ALL` has none).
    pub fn plan(&self, kind: MavMissionType) -> &[MISSION_ITEM_INT_DATA] {
        slot(kind).map_or(&[], |i| &self.plans[i])
    }

    /// Whether an upload is in progress.
    pub fn uploading(&self) -> bool {
        self.upload.is_some()
    }

    fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == self.own.0 || target_system == 0) && (target_component == self.own.1 || target_component == 0)
    }

    fn ack(to: Peer, kind: MavMissionType, result: MavMissionResult) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: to.0,
            target_component: to.1,
            mavtype: result,
            mission_type: kind,
            opaque_id: 0,
        })
    }

    fn request(to: Peer, kind: MavMissionType, seq: u16) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: to.0,
            target_component: to.1,
            mission_type: kind,
        })
    }

    /// Handle one message from `from` at time `t` (s); the replies to send
    /// back to it. Messages of other protocols, or for another vehicle, give
    /// none.
    pub fn handle(&mut self, t: f64, from: Peer, msg: &MavMessage) -> Vec<MavMessage> {
        use MavMissionResult::*;
        match msg {
            MavMessage::MISSION_COUNT(m) if self.for_us(m.target_system, m.target_component) => {
                let Some(i) = slot(m.mission_type) else {
                    return vec![Self::ack(from, m.mission_type, MAV_MISSION_UNSUPPORTED)];
                };
                if let Some(u) = &self.upload {
                    if u.peer != from {
                        return vec![Self::ack(from, m.mission_type, MAV_MISSION_DENIED)];
                    }
                }
                if m.count > MAX_ITEMS {
                    self.upload = None;
                    return vec![Self::ack(from, m.mission_type, MAV_MISSION_NO_SPACE)];
                }
                if m.count == 0 {
                    self.upload = None;
                    self.plans[i].clear();
                    return vec![Self::ack(from, m.mission_type, MAV_MISSION_ACCEPTED)];
                }
                self.upload = Some(Upload {
                    peer: from,
                    kind: m.mission_type,
                    count: m.count,
                    items: Vec::with_capacity(m.count as usize),
                    requested_at: t,
                    retries: 0,
                });
                vec![Self::request(from, m.mission_type, 0)]
            }
            MavMessage::MISSION_ITEM_INT(m) if self.for_us(m.target_system, m.target_component) => self.receive_item(t, from, m.clone()),
            MavMessage::MISSION_ITEM(m) if self.for_us(m.target_system, m.target_component) => match item_from_float(m) {
                Some(item) => self.receive_item(t, from, item),
                None => self.cancel_upload(from, MAV_MISSION_INVALID_PARAM5_X),
            },
            MavMessage::MISSION_REQUEST_LIST(m) if self.for_us(m.target_system, m.target_component) => {
                let count = self.plan(m.mission_type).len() as u16;
                if slot(m.mission_type).is_none() {
                    return vec![Self::ack(from, m.mission_type, MAV_MISSION_UNSUPPORTED)];
                }
                vec![MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count,
                    target_system: from.0,
                    target_component: from.1,
                    mission_type: m.mission_type,
                    opaque_id: 0,
                })]
            }
            MavMessage::MISSION_REQUEST_INT(m) if self.for_us(m.target_system, m.target_component) => {
                match self.plan(m.mission_type).get(m.seq as usize) {
                    Some(item) => vec![MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
                        target_system: from.0,
                        target_component: from.1,
                        ..item.clone()
                    })],
                    None => vec![Self::ack(from, m.mission_type, MAV_MISSION_INVALID_SEQUENCE)],
                }
            }
            MavMessage::MISSION_REQUEST(m) if self.for_us(m.target_system, m.target_component) => {
                match self.plan(m.mission_type).get(m.seq as usize) {
                    Some(item) => vec![MavMessage::MISSION_ITEM(MISSION_ITEM_DATA {
                        target_system: from.0,
                        target_component: from.1,
                        ..item_to_float(item)
                    })],
                    None => vec![Self::ack(from, m.mission_type, MAV_MISSION_INVALID_SEQUENCE)],
                }
            }
            MavMessage::MISSION_CLEAR_ALL(m) if self.for_us(m.target_system, m.target_component) => {
                match slot(m.mission_type) {
                    Some(i) => self.plans[i].clear(),
                    None => self.plans.iter_mut().for_each(Vec::clear),
                }
                vec![Self::ack(from, m.mission_type, MAV_MISSION_ACCEPTED)]
            }
            _ => Vec::new(),
        }
    }

    fn receive_item(&mut self, t: f64, from: Peer, item: MISSION_ITEM_INT_DATA) -> Vec<MavMessage> {
        let Some(u) = self.upload.as_mut() else {
            // No upload open (or it was given up): nothing to add it to.
            return Vec::new();
        };
        if u.peer != from || item.mission_type != u.kind {
            return Vec::new();
        }
        let next = u.items.len() as u16;
        if item.seq != next {
            // A duplicate or a gap: ask again for the one we need.
            u.requested_at = t;
            return vec![Self::request(from, u.kind, next)];
        }
        // NaN means "the default" in these fields; infinity means nothing.
        if [item.param1, item.param2, item.param3, item.param4, item.z]
            .iter()
            .any(|v| v.is_infinite())
        {
            return self.cancel_upload(from, MavMissionResult::MAV_MISSION_INVALID);
        }
        u.items.push(item);
        u.retries = 0;
        u.requested_at = t;
        if u.items.len() as u16 == u.count {
            let done = self.upload.take().expect("upload checked above");
            if let Some(i) = slot(done.kind) {
                self.plans[i] = done.items;
            }
            return vec![Self::ack(from, done.kind, MavMissionResult::MAV_MISSION_ACCEPTED)];
        }
        vec![Self::request(from, u.kind, next + 1)]
    }

    fn cancel_upload(&mut self, from: Peer, result: MavMissionResult) -> Vec<MavMessage> {
        match self.upload.take() {
            Some(u) if u.peer == from => vec![Self::ack(from, u.kind, result)],
            other => {
                self.upload = other;
                Vec::new()
            }
        }
    }

    /// Time passes: the request for the next item is sent again after
    /// [`ITEM_TIMEOUT_S`], and the upload is given up after
    /// [`ITEM_RETRIES`] of them. Returns the messages and whom they go to.
    pub fn poll(&mut self, t: f64) -> Vec<(Peer, MavMessage)> {
        let Some(u) = self.upload.as_mut() else {
            return Vec::new();
        };
        if t - u.requested_at < ITEM_TIMEOUT_S {
            return Vec::new();
        }
        if u.retries >= ITEM_RETRIES {
            let u = self.upload.take().expect("upload checked above");
            return vec![(u.peer, Self::ack(u.peer, u.kind, MavMissionResult::MAV_MISSION_OPERATION_CANCELLED))];
        }
        u.retries += 1;
        u.requested_at = t;
        vec![(u.peer, Self::request(u.peer, u.kind, u.items.len() as u16))]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{MavCmd, MISSION_CLEAR_ALL_DATA, MISSION_REQUEST_LIST_DATA};

    const GCS: Peer = (255, 190);
    const OTHER: Peer = (77, 190);

    fn count(n: u16, kind: MavMissionType) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: n,
            target_system: 1,
            target_component: 1,
            mission_type: kind,
            opaque_id: 0,
        })
    }

    fn item(seq: u16, north_m: f32) -> MISSION_ITEM_INT_DATA {
        MISSION_ITEM_INT_DATA {
            seq,
            x: (north_m * 1e4) as i32,
            y: 0,
            z: -2.0,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_LOCAL_NED,
            autocontinue: 1,
            ..Default::default()
        }
    }

    fn requested(out: &[MavMessage]) -> Option<u16> {
        match out {
            [MavMessage::MISSION_REQUEST_INT(r)] => Some(r.seq),
            _ => None,
        }
    }

    fn acked(out: &[MavMessage]) -> Option<MavMissionResult> {
        match out {
            [MavMessage::MISSION_ACK(a)] => Some(a.mavtype),
            _ => None,
        }
    }

    #[test]
    fn upload_then_download_returns_the_same_plan() {
        let mut s = MissionServer::new((1, 1));
        let kind = MavMissionType::MAV_MISSION_TYPE_MISSION;
        assert_eq!(requested(&s.handle(0.0, GCS, &count(3, kind))), Some(0));
        for seq in 0..3u16 {
            let out = s.handle(0.1, GCS, &MavMessage::MISSION_ITEM_INT(item(seq, seq as f32)));
            if seq < 2 {
                assert_eq!(requested(&out), Some(seq + 1));
            } else {
                assert_eq!(acked(&out), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
            }
        }
        assert_eq!(s.plan(kind).len(), 3);
        let list = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: kind,
        });
        match &s.handle(1.0, GCS, &list)[..] {
            [MavMessage::MISSION_COUNT(c)] => assert_eq!((c.count, c.target_system), (3, 255)),
            other => panic!("{other:?}"),
        }
        let req = |seq| {
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: 1,
                target_component: 1,
                mission_type: kind,
            })
        };
        match &s.handle(1.1, GCS, &req(2))[..] {
            [MavMessage::MISSION_ITEM_INT(i)] => assert_eq!((i.seq, i.x, i.target_system), (2, 20_000, 255)),
            other => panic!("{other:?}"),
        }
        assert_eq!(
            acked(&s.handle(1.2, GCS, &req(3))),
            Some(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)
        );
    }

    #[test]
    fn lost_items_are_requested_again_and_a_silent_upload_is_given_up() {
        let mut s = MissionServer::new((1, 1));
        let kind = MavMissionType::MAV_MISSION_TYPE_MISSION;
        s.handle(0.0, GCS, &count(2, kind));
        s.handle(0.1, GCS, &MavMessage::MISSION_ITEM_INT(item(0, 1.0)));
        // Item 1 is lost; a duplicate of 0 arrives: item 1 is asked for again.
        assert_eq!(requested(&s.handle(0.2, GCS, &MavMessage::MISSION_ITEM_INT(item(0, 1.0)))), Some(1));
        assert!(s.poll(0.5).is_empty(), "not timed out yet");
        let again = s.poll(1.3);
        assert!(
            matches!(&again[..], [(GCS, MavMessage::MISSION_REQUEST_INT(r))] if r.seq == 1),
            "{again:?}"
        );
        let mut t = 1.3;
        for _ in 1..ITEM_RETRIES {
            t += ITEM_TIMEOUT_S + 0.01;
            assert_eq!(s.poll(t).len(), 1);
        }
        t += ITEM_TIMEOUT_S + 0.01;
        let given_up = s.poll(t);
        assert!(
            matches!(&given_up[..], [(GCS, MavMessage::MISSION_ACK(a))] if a.mavtype == MavMissionResult::MAV_MISSION_OPERATION_CANCELLED),
            "{given_up:?}"
        );
        assert!(!s.uploading());
        assert!(s.plan(kind).is_empty(), "a cancelled upload leaves the old plan");
    }

    #[test]
    fn one_upload_at_a_time_limits_and_clear() {
        let mut s = MissionServer::new((1, 1));
        let kind = MavMissionType::MAV_MISSION_TYPE_FENCE;
        s.handle(0.0, GCS, &count(2, kind));
        assert_eq!(
            acked(&s.handle(0.1, OTHER, &count(1, kind))),
            Some(MavMissionResult::MAV_MISSION_DENIED)
        );
        // An item from the other system is not taken into our upload.
        assert!(s.handle(0.2, OTHER, &MavMessage::MISSION_ITEM_INT(item(0, 1.0))).is_empty());
        assert_eq!(
            acked(&s.handle(0.3, GCS, &count(MAX_ITEMS + 1, kind))),
            Some(MavMissionResult::MAV_MISSION_NO_SPACE)
        );
        assert_eq!(
            acked(&s.handle(0.4, GCS, &count(1, MavMissionType::MAV_MISSION_TYPE_ALL))),
            Some(MavMissionResult::MAV_MISSION_UNSUPPORTED)
        );
        // Messages for another vehicle are not ours to answer.
        let mut for_2 = count(1, kind);
        if let MavMessage::MISSION_COUNT(c) = &mut for_2 {
            c.target_system = 2;
        }
        assert!(s.handle(0.5, GCS, &for_2).is_empty());
        // A rally plan, then clear all.
        let rally = MavMissionType::MAV_MISSION_TYPE_RALLY;
        s.handle(1.0, GCS, &count(1, rally));
        let mut it = item(0, 3.0);
        it.mission_type = rally;
        assert_eq!(
            acked(&s.handle(1.1, GCS, &MavMessage::MISSION_ITEM_INT(it))),
            Some(MavMissionResult::MAV_MISSION_ACCEPTED)
        );
        assert_eq!(s.plan(rally).len(), 1);
        let clear = MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_ALL,
        });
        assert_eq!(acked(&s.handle(1.2, GCS, &clear)), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        assert!(s.plan(rally).is_empty());
    }

    #[test]
    fn float_items_convert_both_ways_and_bad_numbers_cancel() {
        let mut s = MissionServer::new((1, 1));
        let kind = MavMissionType::MAV_MISSION_TYPE_MISSION;
        s.handle(0.0, GCS, &count(2, kind));
        let global = MISSION_ITEM_DATA {
            seq: 0,
            x: 47.397_742,
            y: 8.545_594,
            z: 10.0,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        };
        assert_eq!(requested(&s.handle(0.1, GCS, &MavMessage::MISSION_ITEM(global.clone()))), Some(1));
        // f32 degrees carry about 4e-6 deg (0.4 m) at this latitude.
        assert!((s.upload.as_ref().unwrap().items[0].x - 473_977_420).abs() < 100);
        let bad = MISSION_ITEM_DATA {
            seq: 1,
            x: f32::INFINITY,
            ..global.clone()
        };
        assert_eq!(
            acked(&s.handle(0.2, GCS, &MavMessage::MISSION_ITEM(bad))),
            Some(MavMissionResult::MAV_MISSION_INVALID_PARAM5_X)
        );
        assert!(!s.uploading());
        let back = item_to_float(&item_from_float(&global).unwrap());
        assert!((back.x - global.x).abs() < 1e-5 && (back.y - global.y).abs() < 1e-5);
        let mut inf_z = item(0, 1.0);
        inf_z.z = f32::INFINITY;
        s.handle(1.0, GCS, &count(1, kind));
        assert_eq!(
            acked(&s.handle(1.1, GCS, &MavMessage::MISSION_ITEM_INT(inf_z))),
            Some(MavMissionResult::MAV_MISSION_INVALID)
        );
    }
}
