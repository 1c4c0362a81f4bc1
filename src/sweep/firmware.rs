//! Firmware campaigns: a matrix of real-time flights against ArduCopter
//! SITL and PX4 SIH, vehicles x cases x repeats, flown by `quadapt fly`
//! (this same binary) against one firmware process each, with its own
//! instance number ([`crate::firmware`]).
//!
//! Run `i` is (vehicle, case, repeat) in a fixed order, the repeats of a
//! case innermost, then the cases, then the vehicles, so shard `k/N` (the
//! runs with `i % N == k`) flies exactly the rows the whole campaign would.
//! A flight that fails is a row that says why, never a missing row, so the
//! merge of every shard is always the whole matrix.

use super::{invalid, Shard, SweepError};
use crate::config::companion::CompanionConfig;
use crate::core::autopilot::AutopilotKind;
use crate::core::control::ControllerCase;
use crate::firmware::Firmware;
use crate::mission::Mission;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The value of `kind` that makes a campaign file a firmware campaign.
pub const KIND: &str = "firmware";

/// A firmware campaign file (`examples/campaigns/firmware-*.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FirmwareCampaign {
    pub name: String,
    /// Always `"firmware"`.
    pub kind: String,
    /// Controller cases (`adaptive`, `feedforward`, `autopilot`, ...): each
    /// vehicle flies each, the config's `case` replaced per run.
    pub cases: Vec<String>,
    /// Flights of each vehicle and case (the firmware is not seeded: each
    /// repeat is one more real-time sample).
    #[serde(default = "one")]
    pub repeats: u32,
    /// Wall seconds a flight may take beyond its mission's duration
    /// (boot, EKF alignment, take-off, landing); default 240.
    #[serde(default = "default_margin")]
    pub margin_s: f64,
    #[serde(rename = "vehicle")]
    pub vehicles: Vec<VehicleSpec>,
}

fn one() -> u32 {
    1
}

fn default_margin() -> f64 {
    240.0
}

/// One `[[vehicle]]`: a firmware, its airframe or physics, the shipped
/// config it flies and the mission.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    pub name: String,
    /// `arducopter` or `px4`.
    pub firmware: String,
    /// ArduCopter's `--model` (`quad`, `hexa`, `octa`, `y6`, `octa-quad`,
    /// `x`, ...); default `quad`. Not for PX4.
    #[serde(default)]
    pub model: Option<String>,
    /// ArduCopter: `NAME = value` into a defaults file (`FRAME_CLASS`,
    /// `FRAME_TYPE`, `SIM_*`); PX4: `param set` after boot (`SIH_MASS`,
    /// `SIH_KDV`, `SIH_IXX`, ...).
    #[serde(default)]
    pub params: BTreeMap<String, f64>,
    /// The bridge config flown (`config/ardupilot-sitl.toml`,
    /// `config/px4-sitl.toml`), its path from where `quadapt sweep` runs.
    pub config: PathBuf,
    pub mission: PathBuf,
    /// The firmware's reference vehicle: the table's `adaptive / nominal`
    /// ratio divides by its adaptive figure. At most one per firmware.
    #[serde(default)]
    pub nominal: bool,
}

impl VehicleSpec {
    /// The firmware named by `firmware` (checked by validation).
    pub fn firmware(&self) -> Firmware {
        Firmware::from_key(&self.firmware).unwrap_or(Firmware::Px4)
    }

    /// The parameters as `NAME VALUE` text pairs (`{}` of an f64: `2` for 2.0).
    pub fn param_pairs(&self) -> Vec<(String, String)> {
        self.params.iter().map(|(k, v)| (k.clone(), v.to_string())).collect()
    }
}

/// One run of a firmware campaign.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightPlan {
    pub index: u64,
    pub vehicle: VehicleSpec,
    pub case: String,
    pub repeat: u32,
    /// The mission's duration (s), for the flight's time limit.
    pub mission_s: f64,
}

/// A MAVLink parameter name: 1-16 of `A-Z`, `0-9`, `_`.
fn param_name_ok(name: &str) -> bool {
    (1..=16).contains(&name.len()) && name.bytes().all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_')
}

/// A name a run directory and a table line can carry as they are.
fn plain_name_ok(name: &str) -> bool {
    !name.is_empty() && name.len() <= 64 && name.bytes().all(|b| b.is_ascii_alphanumeric() || b"._-+".contains(&b))
}

impl FirmwareCampaign {
    /// Parse and check the file's own values (no file is opened: see
    /// [`FirmwareCampaign::check_files`]).
    pub fn parse(text: &str, path: &Path) -> Result<FirmwareCampaign, SweepError> {
        let c: FirmwareCampaign = crate::config::parse_toml(text, path)?;
        c.validate()?;
        Ok(c)
    }

    fn validate(&self) -> Result<(), SweepError> {
        if !plain_name_ok(&self.name) {
            return Err(invalid("name", format!("{:?}: 1-64 of A-Z a-z 0-9 . _ - +", self.name)));
        }
        if self.kind != KIND {
            return Err(invalid(
                "kind",
                format!("{:?}: a firmware campaign says kind = \"{KIND}\"", self.kind),
            ));
        }
        if self.cases.is_empty() {
            return Err(invalid("cases", "give at least one controller case"));
        }
        for c in &self.cases {
            ControllerCase::parse(c).ok_or_else(|| invalid("cases", format!("{c:?} is not a controller case")))?;
        }
        if self.repeats == 0 || self.repeats > 1000 {
            return Err(invalid("repeats", format!("{} must be in [1, 1000]", self.repeats)));
        }
        if !(self.margin_s.is_finite() && (10.0..=3600.0).contains(&self.margin_s)) {
            return Err(invalid("margin_s", format!("{} must be in [10, 3600] s", self.margin_s)));
        }
        if self.vehicles.is_empty() {
            return Err(invalid("vehicle", "give at least one [[vehicle]]"));
        }
        let mut nominal = std::collections::BTreeSet::new();
        for (k, v) in self.vehicles.iter().enumerate() {
            let key = |field: &str| format!("vehicle[{k}] ({}).{field}", v.name);
            if !plain_name_ok(&v.name) {
                return Err(invalid(&key("name"), "1-64 of A-Z a-z 0-9 . _ - +"));
            }
            if self.vehicles[..k].iter().any(|o| o.name == v.name) {
                return Err(invalid(&key("name"), "named twice"));
            }
            let fw = Firmware::from_key(&v.firmware)
                .ok_or_else(|| invalid(&key("firmware"), format!("{:?} is not a firmware: arducopter | px4", v.firmware)))?;
            match (&v.model, fw) {
                (Some(_), Firmware::Px4) => return Err(invalid(&key("model"), "PX4 SIH has no model: change its SIH_* params")),
                (Some(m), _) if !plain_name_ok(m) => return Err(invalid(&key("model"), format!("{m:?} is not a model name"))),
                _ => {}
            }
            for (p, value) in &v.params {
                if !param_name_ok(p) {
                    return Err(invalid(
                        &key("params"),
                        format!("{p:?} is not a parameter name (1-16 of A-Z 0-9 _)"),
                    ));
                }
                if !value.is_finite() {
                    return Err(invalid(&key("params"), format!("{p} = {value} is not a number")));
                }
            }
            if v.nominal && !nominal.insert(fw) {
                return Err(invalid(&key("nominal"), format!("a second nominal {} vehicle", fw.key())));
            }
        }
        Ok(())
    }

    /// Total runs: vehicles x cases x repeats.
    pub fn total_runs(&self) -> u64 {
        self.vehicles.len() as u64 * self.cases.len() as u64 * self.repeats as u64
    }

    /// Run `i`'s (vehicle, case, repeat): repeats innermost, then cases.
    pub fn run_of(&self, i: u64) -> (usize, usize, u32) {
        let repeats = self.repeats as u64;
        let cases = self.cases.len() as u64;
        let repeat = (i % repeats) as u32;
        let case = ((i / repeats) % cases) as usize;
        let vehicle = (i / repeats / cases) as usize;
        (vehicle, case, repeat)
    }

    /// The runs of `shard`, in run order.
    pub fn shard_runs(&self, shard: Shard) -> Vec<u64> {
        (0..self.total_runs()).filter(|i| shard.holds(*i)).collect()
    }

    /// Every vehicle's config and mission read and checked: the files are
    /// there, valid, and the config drives the vehicle's firmware. Returns
    /// each vehicle's mission duration (s).
    pub fn check_files(&self) -> Result<Vec<f64>, SweepError> {
        let mut durations = Vec::new();
        for (k, v) in self.vehicles.iter().enumerate() {
            let key = |field: &str| format!("vehicle[{k}] ({}).{field}", v.name);
            let exists = |p: &Path, field: &str| {
                if p.is_file() {
                    Ok(())
                } else {
                    Err(invalid(
                        &key(field),
                        format!("{} is not a file (paths are from the directory quadapt sweep runs in)", p.display()),
                    ))
                }
            };
            exists(&v.config, "config")?;
            exists(&v.mission, "mission")?;
            let cfg = CompanionConfig::load(&v.config)?;
            let wants = match v.firmware() {
                Firmware::Px4 => AutopilotKind::Px4,
                Firmware::ArduPilot => AutopilotKind::ArduPilot,
            };
            if cfg.autopilot != wants || cfg.ardrone.is_some() {
                return Err(invalid(
                    &key("config"),
                    format!("{} does not fly {} (connection.autopilot)", v.config.display(), v.firmware().name()),
                ));
            }
            durations.push(Mission::load(&v.mission)?.duration_s);
        }
        Ok(durations)
    }

    /// The plans of `runs`, with the missions' durations of [`FirmwareCampaign::check_files`].
    pub fn plans(&self, runs: &[u64], durations: &[f64]) -> Vec<FlightPlan> {
        runs.iter()
            .map(|&i| {
                let (v, c, r) = self.run_of(i);
                FlightPlan {
                    index: i,
                    vehicle: self.vehicles[v].clone(),
                    case: self.cases[c].clone(),
                    repeat: r,
                    mission_s: durations.get(v).copied().unwrap_or(60.0),
                }
            })
            .collect()
    }
}

/// The header of a firmware campaign's table ([`FlightRow`]'s fields).
pub const HEADER: &str = "run,vehicle,firmware,nominal,case,repeat,instance,completed,reason,e_rms,e_rms_last30,e_max,yaw_rms,truth_rms,truth_rms_last30,drift_rms_h,drift_rms_v,estimator_resets,failsafes,wall_s,run_dir";

/// One flight of a firmware campaign, a line of its table. Figures are
/// empty where the flight did not give them (no truth, no log); a flight
/// that did not complete says why in `reason`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightRow {
    pub run: u64,
    pub vehicle: String,
    /// `arducopter` | `px4`.
    pub firmware: String,
    pub nominal: bool,
    pub case: String,
    pub repeat: u32,
    /// The firmware's instance number (none when it never started).
    pub instance: Option<u32>,
    /// The mission flown and `fly` exited 0.
    pub completed: bool,
    pub reason: String,
    /// rms of e (the autopilot's estimate against the reference), whole mission (m).
    pub e_rms: Option<f64>,
    pub e_rms_last30: Option<f64>,
    pub e_max: Option<f64>,
    /// rms of the yaw error (rad).
    pub yaw_rms: Option<f64>,
    /// rms of e against the simulator's ground truth, whole / last 30 s (m).
    pub truth_rms: Option<f64>,
    pub truth_rms_last30: Option<f64>,
    /// The estimate's distance from the truth, rms horizontal / vertical (m).
    pub drift_rms_h: Option<f64>,
    pub drift_rms_v: Option<f64>,
    pub estimator_resets: Option<u64>,
    /// The summary's failsafes, `; `-separated.
    pub failsafes: String,
    pub wall_s: f64,
    /// The run's directory (logs, the firmware's console).
    pub run_dir: String,
}

impl FlightRow {
    /// The row of `plan` before anything flew: not completed, because `reason`.
    pub fn failed(plan: &FlightPlan, reason: impl Into<String>) -> FlightRow {
        FlightRow {
            run: plan.index,
            vehicle: plan.vehicle.name.clone(),
            firmware: plan.vehicle.firmware.clone(),
            nominal: plan.vehicle.nominal,
            case: plan.case.clone(),
            repeat: plan.repeat,
            instance: None,
            completed: false,
            reason: reason.into(),
            e_rms: None,
            e_rms_last30: None,
            e_max: None,
            yaw_rms: None,
            truth_rms: None,
            truth_rms_last30: None,
            drift_rms_h: None,
            drift_rms_v: None,
            estimator_resets: None,
            failsafes: String::new(),
            wall_s: 0.0,
            run_dir: String::new(),
        }
    }

    /// One table line (no newline): quoted where a field needs it, the
    /// reason on one line.
    pub fn line(&self) -> String {
        let mut row = self.clone();
        row.reason = one_line(&row.reason);
        row.failsafes = one_line(&row.failsafes);
        let mut w = csv::WriterBuilder::new().has_headers(false).from_writer(Vec::new());
        // A Vec never fails to take bytes, and every field serializes.
        let _ = w.serialize(&row);
        let bytes = w.into_inner().unwrap_or_default();
        String::from_utf8_lossy(&bytes).trim_end().to_string()
    }
}

fn one_line(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The rows of a firmware campaign's table (a shard's or the merge's; the
/// `# campaign` line is skipped).
pub fn read_rows(text: &str) -> Result<Vec<FlightRow>, SweepError> {
    let body: String = text.lines().filter(|l| !l.starts_with('#')).map(|l| format!("{l}\n")).collect();
    if body.lines().next() != Some(HEADER) {
        return Err(SweepError::Merge("not a firmware campaign's table (its header differs)".into()));
    }
    let mut reader = csv::ReaderBuilder::new().has_headers(true).from_reader(body.as_bytes());
    reader
        .deserialize()
        .enumerate()
        .map(|(k, r)| r.map_err(|e| SweepError::Merge(format!("row {}: {e}", k + 1))))
        .collect()
}

/// Fly the runs of `shard`, up to `parallel` at once, the run directories
/// under `runs`; the table's lines in run order, the header first.
/// `on_done` hears the count of flights finished.
pub fn run_shard(
    campaign: &FirmwareCampaign,
    shard: Shard,
    parallel: usize,
    runs: &Path,
    on_done: &(dyn Fn(u64) + Sync),
) -> Result<String, SweepError> {
    let durations = campaign.check_files()?;
    let plans = campaign.plans(&campaign.shard_runs(shard), &durations);
    let env = super::flight::FlightEnv::new(runs, campaign.margin_s)?;
    env.check(&plans)?;
    let rows = env.fly_all(&plans, parallel.max(1), on_done);
    let mut out = String::from(HEADER);
    out.push('\n');
    for r in rows {
        out.push_str(&r.line());
        out.push('\n');
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_names_the_rows_fields_in_order() {
        let mut w = csv::Writer::from_writer(Vec::new());
        let plan = FlightPlan {
            index: 3,
            vehicle: VehicleSpec {
                name: "v".into(),
                firmware: "px4".into(),
                model: None,
                params: BTreeMap::new(),
                config: "c.toml".into(),
                mission: "m.toml".into(),
                nominal: false,
            },
            case: "adaptive".into(),
            repeat: 0,
            mission_s: 60.0,
        };
        w.serialize(FlightRow::failed(&plan, "why")).unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        assert_eq!(text.lines().next(), Some(HEADER));
    }
}
