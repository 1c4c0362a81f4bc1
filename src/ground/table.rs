//! MAVLink routing between endpoints, as mavlink-router does it.
//!
//! Every endpoint (the autopilot's link, each ground-station endpoint, the
//! bridge itself) is a number. The table learns which systems and
//! components are heard on which endpoint; a frame then goes
//! - to every endpoint that has heard its target system (and component,
//!   when the target component is not 0), when it has a target;
//! - to every endpoint, when it is a broadcast (no target, or target 0);
//! - never back to the endpoint it came from, and at most once to each
//!   (so no loops and no duplicates). A frame whose target nobody has
//!   heard yet is not sent anywhere (mavlink-router's behaviour: the
//!   target will be heard before it is expected to answer).
//!
//! The table is pure (no I/O, no clock: the caller passes the time for
//! expiry).

use std::collections::HashMap;
use std::time::{Duration, Instant};

/// Which endpoints hear which (system, component).
#[derive(Debug, Default, Clone)]
pub struct RoutingTable {
    /// (system, component) -> endpoint -> last heard.
    seen: HashMap<(u8, u8), HashMap<usize, Instant>>,
}

/// How long a (system, component) stays routed to an endpoint without being heard.
pub const ROUTE_EXPIRY: Duration = Duration::from_secs(10);

impl RoutingTable {
    pub fn new() -> RoutingTable {
        RoutingTable::default()
    }

    /// `endpoint` has just heard (system, component).
    pub fn learn(&mut self, endpoint: usize, system: u8, component: u8, now: Instant) {
        self.seen.entry((system, component)).or_default().insert(endpoint, now);
    }

    /// Forget routes not heard for [`ROUTE_EXPIRY`] (an endpoint that went away).
    pub fn expire(&mut self, now: Instant) {
        for eps in self.seen.values_mut() {
            eps.retain(|_, at| now.saturating_duration_since(*at) < ROUTE_EXPIRY);
        }
        self.seen.retain(|_, eps| !eps.is_empty());
    }

    /// Whether (system, component) has been heard on `endpoint`.
    pub fn heard_on(&self, endpoint: usize, system: u8, component: u8) -> bool {
        self.seen.get(&(system, component)).is_some_and(|e| e.contains_key(&endpoint))
    }

    /// Whether any component of `system` has been heard on `endpoint`.
    pub fn system_heard_on(&self, endpoint: usize, system: u8) -> bool {
        self.seen.iter().any(|((s, _), eps)| *s == system && eps.contains_key(&endpoint))
    }

    /// [`RoutingTable::destinations`] of a frame sent by `sender`: never to
    /// an endpoint that has heard `sender` (a ground station reachable over
    /// two endpoints does not get its own frames back, as in mavlink-router).
    pub fn destinations_from(&self, source: usize, sender: (u8, u8), target: Option<(u8, u8)>, all: &[usize]) -> Vec<usize> {
        let mut out = self.destinations(source, target, all);
        out.retain(|ep| !self.heard_on(*ep, sender.0, sender.1));
        out
    }

    /// The endpoints out of `all` a frame from `source` addressed to
    /// (`target_system`, `target_component`) goes to (0 = broadcast),
    /// each once, never `source`.
    pub fn destinations(&self, source: usize, target: Option<(u8, u8)>, all: &[usize]) -> Vec<usize> {
        let mut out: Vec<usize> = match target {
            None | Some((0, _)) => all.to_vec(),
            Some((sys, comp)) => all
                .iter()
                .copied()
                .filter(|ep| {
                    self.seen
                        .iter()
                        .any(|((s, c), eps)| *s == sys && (comp == 0 || *c == comp) && eps.contains_key(ep))
                })
                .collect(),
        };
        out.retain(|ep| *ep != source);
        out.sort_unstable();
        out.dedup();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const AUTOPILOT: usize = 0;
    const BRIDGE: usize = 1;
    const QGC: usize = 2;
    const MAVPROXY: usize = 3;
    const ALL: [usize; 4] = [AUTOPILOT, BRIDGE, QGC, MAVPROXY];

    fn table() -> RoutingTable {
        let t0 = Instant::now();
        let mut t = RoutingTable::new();
        t.learn(AUTOPILOT, 1, 1, t0);
        t.learn(BRIDGE, 1, 191, t0);
        t.learn(QGC, 255, 190, t0);
        t.learn(MAVPROXY, 254, 190, t0);
        t
    }

    #[test]
    fn broadcasts_reach_everyone_but_the_sender_once() {
        let t = table();
        assert_eq!(t.destinations(AUTOPILOT, None, &ALL), vec![BRIDGE, QGC, MAVPROXY]);
        assert_eq!(t.destinations(QGC, Some((0, 0)), &ALL), vec![AUTOPILOT, BRIDGE, MAVPROXY]);
        // The same endpoint listed twice is still sent to once.
        assert_eq!(t.destinations(QGC, None, &[AUTOPILOT, AUTOPILOT, QGC]), vec![AUTOPILOT]);
    }

    #[test]
    fn targeted_frames_go_only_where_the_target_was_heard() {
        let t = table();
        // A ground station's PARAM_SET to the autopilot.
        assert_eq!(t.destinations(QGC, Some((1, 1)), &ALL), vec![AUTOPILOT]);
        // A command to the bridge's component stays local.
        assert_eq!(t.destinations(QGC, Some((1, 191)), &ALL), vec![BRIDGE]);
        // Component 0: every component of the system.
        assert_eq!(t.destinations(QGC, Some((1, 0)), &ALL), vec![AUTOPILOT, BRIDGE]);
        // The autopilot's ACK to one ground station does not reach the other.
        assert_eq!(t.destinations(AUTOPILOT, Some((255, 190)), &ALL), vec![QGC]);
        // Nobody has heard system 42: nowhere.
        assert!(t.destinations(QGC, Some((42, 1)), &ALL).is_empty());
        // Never back where it came from, even when the target was heard there.
        assert!(t.destinations(AUTOPILOT, Some((1, 1)), &ALL).is_empty());
    }

    #[test]
    fn a_ground_station_on_two_endpoints_does_not_get_its_own_frames_back() {
        let mut t = table();
        // QGroundControl (255, 190) is heard on MAVPROXY's endpoint too.
        t.learn(MAVPROXY, 255, 190, Instant::now());
        assert_eq!(t.destinations_from(QGC, (255, 190), None, &ALL), vec![AUTOPILOT, BRIDGE]);
        assert_eq!(t.destinations_from(AUTOPILOT, (1, 1), None, &ALL), vec![BRIDGE, QGC, MAVPROXY]);
        assert!(t.system_heard_on(AUTOPILOT, 1) && !t.system_heard_on(QGC, 1));
    }

    #[test]
    fn routes_expire_when_an_endpoint_goes_quiet() {
        let t0 = Instant::now();
        let mut t = RoutingTable::new();
        t.learn(QGC, 255, 190, t0);
        t.learn(MAVPROXY, 255, 190, t0 + Duration::from_secs(8));
        t.expire(t0 + Duration::from_secs(12));
        assert!(!t.heard_on(QGC, 255, 190));
        assert!(t.heard_on(MAVPROXY, 255, 190));
        assert_eq!(t.destinations(AUTOPILOT, Some((255, 190)), &ALL), vec![MAVPROXY]);
    }
}
