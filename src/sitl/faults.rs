//! Fault injection between the wire and the vehicle: per direction loss,
//! delay and jitter, duplication, reordering, corrupted bytes and a blackout
//! window; plus overrides of the plant's own faults (wind, payload step).
//!
//! Pure and seeded: time is passed in, randomness comes from a ChaCha
//! generator per direction, so the same file and seed drop the same packets.

use crate::config::limits::MAX_DURATION_S;
use crate::config::{ensure, ensure_in, validate_param_step, validate_wind, ConfigError};
use crate::core::plant::{ParamStep, WindConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Faults of one direction of the link.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkFaultConfig {
    /// Datagrams dropped (%).
    pub loss_pct: f64,
    /// Fixed delay added to every datagram (ms).
    pub delay_ms: f64,
    /// Uniform extra delay in [0, jitter_ms] (ms); can reorder by itself.
    pub jitter_ms: f64,
    /// Datagrams sent twice (%).
    pub duplicate_pct: f64,
    /// Datagrams held back by `reorder_hold_ms` so later ones overtake them (%).
    pub reorder_pct: f64,
    /// How long a reordered datagram is held (ms).
    pub reorder_hold_ms: f64,
    /// Datagrams with one byte flipped (%): the receiver's CRC check must catch it.
    pub corrupt_pct: f64,
}

impl LinkFaultConfig {
    pub fn is_none(&self) -> bool {
        self.loss_pct == 0.0
            && self.delay_ms == 0.0
            && self.jitter_ms == 0.0
            && self.duplicate_pct == 0.0
            && self.reorder_pct == 0.0
            && self.corrupt_pct == 0.0
    }

    fn validate(&self, prefix: &str) -> Result<(), crate::config::Invalid> {
        for (k, v) in [
            ("loss_pct", self.loss_pct),
            ("duplicate_pct", self.duplicate_pct),
            ("reorder_pct", self.reorder_pct),
            ("corrupt_pct", self.corrupt_pct),
        ] {
            ensure(
                v.is_finite() && (0.0..=100.0).contains(&v),
                &format!("{prefix}.{k}"),
                v,
                "must be in [0, 100] %",
            )?;
        }
        for (k, v) in [
            ("delay_ms", self.delay_ms),
            ("jitter_ms", self.jitter_ms),
            ("reorder_hold_ms", self.reorder_hold_ms),
        ] {
            ensure(
                v.is_finite() && (0.0..=10_000.0).contains(&v),
                &format!("{prefix}.{k}"),
                v,
                "must be in [0, 10000] ms",
            )?;
        }
        Ok(())
    }
}

/// Which directions a blackout silences.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Towards the vehicle (commands, setpoints).
    Uplink,
    /// From the vehicle (telemetry, ACKs).
    Downlink,
    #[default]
    Both,
}

/// Nothing gets through between `start_s` and `start_s + duration_s` (SITL time).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Blackout {
    pub start_s: f64,
    pub duration_s: f64,
    #[serde(default)]
    pub direction: Direction,
}

impl Blackout {
    fn covers(&self, t: f64, dir: Direction) -> bool {
        let dir_ok = self.direction == Direction::Both || self.direction == dir;
        dir_ok && t >= self.start_s && t < self.start_s + self.duration_s
    }
}

/// Plant faults that replace the profile's when given.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantFaults {
    pub wind: Option<WindConfig>,
    pub param_step: Option<ParamStep>,
}

/// The autopilot's own set-up faults: what `quadapt doctor` must find
/// before a flight (`[vehicle]` of a fault file). `Default` is a vehicle
/// ready for offboard work with the autopilot's default parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleFaults {
    /// Parameters set at boot, as a saved parameter file would (name = value;
    /// integers as plain numbers). Unknown names and out-of-range values are
    /// refused when the SITL starts.
    pub params: std::collections::BTreeMap<String, f64>,
    /// false: the estimator has no position (no GPS, no vision): no
    /// LOCAL_POSITION_NED, and PX4 refuses OFFBOARD.
    pub position_estimate: bool,
    /// ArduPilot: the EKF has an origin at boot. false: no local position
    /// until a SET_GPS_GLOBAL_ORIGIN arrives (indoor flight without GPS).
    pub ekf_origin: bool,
    /// Pre-arm failures, each announced as a STATUSTEXT every 5 s and
    /// refusing arming ("PreArm: ..." as ArduPilot words them).
    pub prearm_failures: Vec<String>,
}

impl Default for VehicleFaults {
    fn default() -> VehicleFaults {
        VehicleFaults {
            params: Default::default(),
            position_estimate: true,
            ekf_origin: true,
            prearm_failures: Vec::new(),
        }
    }
}

/// A fault profile (`sitl/faults/*.toml`). `Default` injects nothing.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultConfig {
    pub seed: u64,
    pub uplink: LinkFaultConfig,
    pub downlink: LinkFaultConfig,
    pub blackout: Vec<Blackout>,
    pub plant: PlantFaults,
    pub vehicle: VehicleFaults,
}

impl FaultConfig {
    /// Read and validate a fault file.
    pub fn load(path: &Path) -> Result<FaultConfig, ConfigError> {
        let f: FaultConfig = crate::config::read_toml(path)?;
        f.validate().map_err(|e| e.in_file(path))?;
        Ok(f)
    }

    /// Parse and validate fault text (`path` names it in errors).
    pub fn parse(text: &str, path: &Path) -> Result<FaultConfig, ConfigError> {
        let f: FaultConfig = crate::config::parse_toml(text, path)?;
        f.validate().map_err(|e| e.in_file(path))?;
        Ok(f)
    }

    pub fn validate(&self) -> Result<(), crate::config::Invalid> {
        self.uplink.validate("uplink")?;
        self.downlink.validate("downlink")?;
        for (i, b) in self.blackout.iter().enumerate() {
            ensure_in(&format!("blackout[{i}].start_s"), b.start_s, 0.0, MAX_DURATION_S, " s")?;
            ensure(
                b.duration_s.is_finite() && b.duration_s > 0.0 && b.duration_s <= MAX_DURATION_S,
                &format!("blackout[{i}].duration_s"),
                b.duration_s,
                "must be in (0, 86400] s",
            )?;
        }
        if let Some(w) = &self.plant.wind {
            validate_wind("plant.wind", w)?;
        }
        if let Some(s) = &self.plant.param_step {
            validate_param_step("plant.param_step", s)?;
        }
        for (name, v) in &self.vehicle.params {
            ensure(v.is_finite(), &format!("vehicle.params.{name}"), *v, "must be a finite number")?;
        }
        for (i, text) in self.vehicle.prearm_failures.iter().enumerate() {
            ensure(
                !text.is_empty() && text.len() <= 50,
                &format!("vehicle.prearm_failures[{i}]"),
                text.len() as f64,
                "must be 1 to 50 characters (one STATUSTEXT)",
            )?;
        }
        Ok(())
    }

    /// True when no link fault is configured (plant overrides aside).
    pub fn link_is_clean(&self) -> bool {
        self.uplink.is_none() && self.downlink.is_none() && self.blackout.is_empty()
    }
}

/// Counters of what the fault layer did to one direction.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LinkFaultStats {
    pub passed: u64,
    pub dropped: u64,
    pub blacked_out: u64,
    pub duplicated: u64,
    pub reordered: u64,
    pub corrupted: u64,
}

/// One direction of the link with its faults: datagrams in, datagrams with
/// release times out.
#[derive(Debug)]
pub struct LinkFaults {
    cfg: LinkFaultConfig,
    dir: Direction,
    blackouts: Vec<Blackout>,
    rng: ChaCha8Rng,
    /// Pending datagrams, sorted by release time.
    queue: Vec<(f64, u64, Vec<u8>)>,
    order: u64,
    stats: LinkFaultStats,
}

impl LinkFaults {
    pub fn new(cfg: &FaultConfig, dir: Direction) -> LinkFaults {
        LinkFaults::for_stream(cfg, dir, 0)
    }

    /// Faults of endpoint `stream` (each endpoint draws its own sequence).
    pub fn for_stream(cfg: &FaultConfig, dir: Direction, stream: u64) -> LinkFaults {
        let (link, salt) = match dir {
            Direction::Uplink => (cfg.uplink, 0x5550_4c49_4e4b),
            _ => (cfg.downlink, 0x444f_574e_4c4b),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ salt);
        rng.set_stream(stream);
        LinkFaults {
            cfg: link,
            dir,
            blackouts: cfg.blackout.clone(),
            rng,
            queue: Vec::new(),
            order: 0,
            stats: LinkFaultStats::default(),
        }
    }

    pub fn stats(&self) -> LinkFaultStats {
        self.stats
    }

    /// True when datagrams pass straight through (no queue needed).
    pub fn is_transparent(&self) -> bool {
        self.cfg.is_none() && self.blackouts.is_empty()
    }

    fn chance(&mut self, pct: f64) -> bool {
        pct > 0.0 && self.rng.gen::<f64>() * 100.0 < pct
    }

    /// Offer a datagram at time `t` (s); it comes out of [`LinkFaults::due`].
    pub fn push(&mut self, t: f64, mut datagram: Vec<u8>) {
        if self.blackouts.iter().any(|b| b.covers(t, self.dir)) {
            self.stats.blacked_out += 1;
            return;
        }
        if self.chance(self.cfg.loss_pct) {
            self.stats.dropped += 1;
            return;
        }
        if !datagram.is_empty() && self.chance(self.cfg.corrupt_pct) {
            let i = self.rng.gen_range(0..datagram.len());
            let flip: u8 = self.rng.gen_range(1..=255);
            datagram[i] ^= flip;
            self.stats.corrupted += 1;
        }
        let mut delay = self.cfg.delay_ms;
        if self.cfg.jitter_ms > 0.0 {
            delay += self.rng.gen::<f64>() * self.cfg.jitter_ms;
        }
        if self.chance(self.cfg.reorder_pct) {
            delay += self.cfg.reorder_hold_ms.max(1.0);
            self.stats.reordered += 1;
        }
        let release = t + delay * 1e-3;
        if self.chance(self.cfg.duplicate_pct) {
            self.stats.duplicated += 1;
            self.enqueue(release, datagram.clone());
        }
        self.enqueue(release, datagram);
    }

    fn enqueue(&mut self, release: f64, datagram: Vec<u8>) {
        self.order += 1;
        let key = (release, self.order);
        let at = self.queue.partition_point(|(r, o, _)| (*r, *o) <= (key.0, key.1));
        self.queue.insert(at, (release, self.order, datagram));
    }

    /// Datagrams whose release time is at or before `t`, in order.
    pub fn due(&mut self, t: f64, out: &mut Vec<Vec<u8>>) {
        let n = self.queue.partition_point(|(r, _, _)| *r <= t);
        for (_, _, d) in self.queue.drain(..n) {
            self.stats.passed += 1;
            out.push(d);
        }
    }

    /// Release time of the next pending datagram, if any.
    pub fn next_release(&self) -> Option<f64> {
        self.queue.first().map(|(r, _, _)| *r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Property-test cases (listed in the closing note of issue 12).
    const FAULT_CASES: u32 = 3000;

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(FAULT_CASES))]
        #[test]
        fn every_fault_number_is_refused_or_accepted_never_a_panic(
            text in crate::config::fuzz::mutated(include_str!("../../sitl/faults/harsh.toml"))
        ) {
            match FaultConfig::parse(&text, Path::new("f.toml")) {
                Ok(cfg) => {
                    // Accepted: both directions run on it.
                    for dir in [Direction::Uplink, Direction::Downlink] {
                        let (out, stats) = run(&cfg, dir, 50);
                        assert!(out.len() as u64 <= stats.passed);
                    }
                }
                Err(e) => crate::config::fuzz::assert_refusal_is_explained(&e),
            }
        }
    }

    fn run(cfg: &FaultConfig, dir: Direction, n: usize) -> (Vec<Vec<u8>>, LinkFaultStats) {
        let mut l = LinkFaults::new(cfg, dir);
        let mut out = Vec::new();
        for k in 0..n {
            let t = k as f64 * 0.01;
            l.push(t, vec![k as u8, (k >> 8) as u8, 0xAA, 0x55]);
            l.due(t, &mut out);
        }
        l.due(1e9, &mut out);
        (out, l.stats())
    }

    #[test]
    fn no_faults_is_transparent_and_ordered() {
        let cfg = FaultConfig::default();
        let (out, s) = run(&cfg, Direction::Uplink, 100);
        assert_eq!(out.len(), 100);
        assert!(out.windows(2).all(|w| w[0][0] < w[1][0] || w[1][0] == 0));
        assert_eq!(s.passed, 100);
        assert!(LinkFaults::new(&cfg, Direction::Uplink).is_transparent());
    }

    #[test]
    fn loss_rate_is_close_and_seeded() {
        let mut cfg = FaultConfig::default();
        cfg.uplink.loss_pct = 30.0;
        cfg.seed = 42;
        let (a, sa) = run(&cfg, Direction::Uplink, 10_000);
        let (b, _) = run(&cfg, Direction::Uplink, 10_000);
        assert_eq!(a, b, "same seed, same drops");
        let rate = sa.dropped as f64 / 10_000.0;
        assert!((rate - 0.30).abs() < 0.02, "{rate}");
        // The other direction is clean.
        let (c, _) = run(&cfg, Direction::Downlink, 1000);
        assert_eq!(c.len(), 1000);
        cfg.seed = 43;
        let (d, _) = run(&cfg, Direction::Uplink, 10_000);
        assert_ne!(a, d);
    }

    #[test]
    fn endpoints_draw_their_own_sequences() {
        let mut cfg = FaultConfig::default();
        cfg.uplink.loss_pct = 50.0;
        let mut a = LinkFaults::for_stream(&cfg, Direction::Uplink, 0);
        let mut b = LinkFaults::for_stream(&cfg, Direction::Uplink, 1);
        let (mut oa, mut ob) = (Vec::new(), Vec::new());
        for k in 0..200u8 {
            a.push(0.0, vec![k]);
            b.push(0.0, vec![k]);
        }
        a.due(1.0, &mut oa);
        b.due(1.0, &mut ob);
        assert_ne!(oa, ob);
    }

    #[test]
    fn delay_holds_datagrams_back() {
        let mut cfg = FaultConfig::default();
        cfg.downlink.delay_ms = 50.0;
        let mut l = LinkFaults::new(&cfg, Direction::Downlink);
        let mut out = Vec::new();
        l.push(1.0, vec![1]);
        l.due(1.049, &mut out);
        assert!(out.is_empty());
        assert!((l.next_release().unwrap() - 1.05).abs() < 1e-9);
        l.due(1.05, &mut out);
        assert_eq!(out, vec![vec![1]]);
    }

    #[test]
    fn reordering_lets_later_datagrams_overtake() {
        let mut cfg = FaultConfig::default();
        cfg.uplink.reorder_pct = 20.0;
        cfg.uplink.reorder_hold_ms = 25.0;
        let (out, s) = run(&cfg, Direction::Uplink, 1000);
        assert_eq!(out.len(), 1000);
        assert!(s.reordered > 100);
        let seq: Vec<u16> = out.iter().map(|d| d[0] as u16 | (d[1] as u16) << 8).collect();
        assert!(seq.windows(2).any(|w| w[1] < w[0]));
    }

    #[test]
    fn duplication_and_corruption_are_counted() {
        let mut cfg = FaultConfig::default();
        cfg.uplink.duplicate_pct = 10.0;
        cfg.uplink.corrupt_pct = 10.0;
        let (out, s) = run(&cfg, Direction::Uplink, 1000);
        assert_eq!(out.len() as u64, 1000 + s.duplicated);
        assert!(s.duplicated > 50 && s.corrupted > 50);
        let changed = out.iter().filter(|d| d[2] != 0xAA || d[3] != 0x55).count();
        assert!(changed > 0);
    }

    #[test]
    fn blackout_silences_the_window_only() {
        let mut cfg = FaultConfig::default();
        cfg.blackout.push(Blackout {
            start_s: 2.0,
            duration_s: 1.5,
            direction: Direction::Uplink,
        });
        let mut l = LinkFaults::new(&cfg, Direction::Uplink);
        let mut out = Vec::new();
        for (t, expect) in [(1.99, 1), (2.0, 0), (3.49, 0), (3.5, 1)] {
            l.push(t, vec![0]);
            out.clear();
            l.due(t, &mut out);
            assert_eq!(out.len(), expect, "t = {t}");
        }
        let mut down = LinkFaults::new(&cfg, Direction::Downlink);
        down.push(2.5, vec![0]);
        out.clear();
        down.due(2.5, &mut out);
        assert_eq!(out.len(), 1, "uplink blackout leaves the downlink alone");
    }

    #[test]
    fn sample_files_parse_and_bad_values_are_named() {
        for name in ["lossy.toml", "blackout.toml", "harsh.toml"] {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/faults").join(name);
            FaultConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
        }
        let e = FaultConfig::parse("[uplink]\nloss_pct = 120.0\n", Path::new("f.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("uplink.loss_pct") && e.contains("120"), "{e}");
        let e = FaultConfig::parse("[uplink]\nlos_pct = 1.0\n", Path::new("f.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("los_pct"), "{e}");
    }
}
