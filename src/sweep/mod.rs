//! Campaigns: a grid or Monte Carlo set of offline runs (the sim engine,
//! [`crate::sim`]) over controller case, omega, wind, gusts, a payload step,
//! model error and noise seed, or a matrix of flights against the real
//! firmware ([`firmware`]: vehicles x cases x repeats), split into shards
//! that merge into one table.
//!
//! Run `i`'s parameters depend only on the campaign and `i` (its own ChaCha
//! stream), so shard `k/N` (the runs with `i % N == k`) computes exactly the
//! rows the whole campaign would, and the merge is the unsharded table byte
//! for byte. Nothing here schedules machines: a Slurm job array or a
//! Kubernetes indexed Job hands each process its shard index.

use crate::config::{ConfigError, Profile};
use crate::core::control::ControllerCase;
use crate::core::plant::{PayloadStep, WindConfig};
use crate::sim::{self, RunSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub mod firmware;
mod flight;
pub mod table;

/// A closed range `[lo, hi]` drawn uniformly (Monte Carlo) or split into
/// `steps` values (grid).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Range {
    pub lo: f64,
    pub hi: f64,
    /// Grid points (grid mode; 1 = `lo` only).
    #[serde(default = "one")]
    pub steps: u32,
}

fn one() -> u32 {
    1
}

/// Grid (every combination) or Monte Carlo (`runs` random draws).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    Grid,
    MonteCarlo,
}

/// A campaign file (`examples/campaigns/*.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Campaign {
    pub name: String,
    pub mode: Mode,
    /// Shipped profile name (`px4-x500`, `paper-sim`, ...) or a path.
    #[serde(default = "default_profile")]
    pub profile: String,
    pub duration_s: f64,
    /// Controller cases; every run flies each of them (same draw).
    pub cases: Vec<String>,
    /// Monte Carlo draws (ignored in grid mode).
    #[serde(default)]
    pub runs: u32,
    #[serde(default)]
    pub seed: u64,
    pub omega: Range,
    /// Mean wind speed (m/s), in a direction drawn uniformly.
    #[serde(default)]
    pub wind_mps: Option<Range>,
    #[serde(default)]
    pub gust_std_mps: Option<Range>,
    /// Payload mass ratio picked up halfway (1 = none).
    #[serde(default)]
    pub payload_ratio: Option<Range>,
    /// Model error: the plant's Ku and Kv scaled by this factor.
    #[serde(default)]
    pub gain_scale: Option<Range>,
}

fn default_profile() -> String {
    "paper-sim".into()
}

/// Why a campaign cannot run or merge.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Firmware(#[from] crate::firmware::FirmwareError),
    #[error("campaign {key}: {reason}")]
    Invalid { key: String, reason: String },
    #[error("--shard {0}: expected I/N with 0 <= I < N (N >= 1)")]
    Shard(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("merge: {0}")]
    Merge(String),
}

fn invalid(key: &str, reason: impl Into<String>) -> SweepError {
    SweepError::Invalid {
        key: key.into(),
        reason: reason.into(),
    }
}

/// Which part of a campaign a process runs: runs with `index % count == index_of_shard`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl Shard {
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    pub fn parse(text: &str) -> Result<Shard, SweepError> {
        let err = || SweepError::Shard(text.to_string());
        let (i, n) = text.split_once('/').ok_or_else(err)?;
        let index: u32 = i.trim().parse().map_err(|_| err())?;
        let count: u32 = n.trim().parse().map_err(|_| err())?;
        if count == 0 || index >= count {
            return Err(err());
        }
        Ok(Shard { index, count })
    }

    pub fn holds(&self, run: u64) -> bool {
        run % self.count as u64 == self.index as u64
    }
}

/// A campaign file of either kind: offline runs (no `kind` key, as every
/// campaign before the firmware ones) or firmware flights (`kind = "firmware"`).
#[derive(Debug, Clone, PartialEq)]
pub enum AnyCampaign {
    Offline(Campaign),
    Firmware(firmware::FirmwareCampaign),
}

impl AnyCampaign {
    pub fn parse(text: &str, path: &Path) -> Result<AnyCampaign, SweepError> {
        let table: toml::Table = crate::config::parse_toml(text, path)?;
        match table.get("kind") {
            None => Ok(AnyCampaign::Offline(Campaign::parse(text, path)?)),
            Some(toml::Value::String(k)) if k == firmware::KIND => {
                Ok(AnyCampaign::Firmware(firmware::FirmwareCampaign::parse(text, path)?))
            }
            Some(other) => Err(invalid(
                "kind",
                format!(
                    "{other}: \"{}\" for a firmware campaign; an offline campaign has no kind",
                    firmware::KIND
                ),
            )),
        }
    }
}

/// The largest campaign one file may describe.
pub const MAX_RUNS: u64 = 10_000_000;

impl Campaign {
    pub fn parse(text: &str, path: &Path) -> Result<Campaign, SweepError> {
        let c: Campaign = crate::config::parse_toml(text, path)?;
        c.validate()?;
        Ok(c)
    }

    pub fn load(path: &Path) -> Result<Campaign, SweepError> {
        let text = std::fs::read_to_string(path).map_err(|source| SweepError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Campaign::parse(&text, path)
    }

    fn validate(&self) -> Result<(), SweepError> {
        if !(self.duration_s.is_finite() && self.duration_s > 0.0 && self.duration_s <= crate::config::limits::MAX_DURATION_S) {
            return Err(invalid("duration_s", format!("{} must be in (0, 86400] s", self.duration_s)));
        }
        if self.cases.is_empty() {
            return Err(invalid("cases", "give at least one controller case"));
        }
        for c in &self.cases {
            ControllerCase::parse(c).ok_or_else(|| invalid("cases", format!("{c:?} is not a controller case")))?;
        }
        let check = |key: &str, r: &Range, lo: f64, hi: f64| -> Result<(), SweepError> {
            if !(r.lo.is_finite() && r.hi.is_finite() && lo <= r.lo && r.lo <= r.hi && r.hi <= hi) {
                return Err(invalid(key, format!("[{}, {}] must lie in [{lo}, {hi}] with lo <= hi", r.lo, r.hi)));
            }
            if r.steps == 0 || r.steps > 10_000 {
                return Err(invalid(key, "steps must be in [1, 10000]"));
            }
            Ok(())
        };
        check("omega", &self.omega, 1e-3, crate::config::MAX_OMEGA_RADPS)?;
        if let Some(r) = &self.wind_mps {
            check("wind_mps", r, 0.0, crate::config::limits::MAX_WIND_MPS)?;
        }
        if let Some(r) = &self.gust_std_mps {
            check("gust_std_mps", r, 0.0, 10.0)?;
        }
        if let Some(r) = &self.payload_ratio {
            check("payload_ratio", r, 1.0, 5.0)?;
        }
        if let Some(r) = &self.gain_scale {
            check("gain_scale", r, 0.2, 5.0)?;
        }
        if self.mode == Mode::MonteCarlo && self.runs == 0 {
            return Err(invalid("runs", "a Monte Carlo campaign needs runs >= 1"));
        }
        let n = self.draws();
        if n == 0 || n.saturating_mul(self.cases.len() as u64) > MAX_RUNS {
            return Err(invalid(
                "runs",
                format!("{n} draws x {} cases: at most {MAX_RUNS} runs", self.cases.len()),
            ));
        }
        Ok(())
    }

    fn ranges(&self) -> [Option<Range>; 5] {
        [
            Some(self.omega),
            self.wind_mps,
            self.gust_std_mps,
            self.payload_ratio,
            self.gain_scale,
        ]
    }

    /// Parameter draws (each flown by every case).
    pub fn draws(&self) -> u64 {
        match self.mode {
            Mode::MonteCarlo => self.runs as u64,
            Mode::Grid => self.ranges().iter().flatten().fold(1u64, |n, r| n.saturating_mul(r.steps as u64)),
        }
    }

    /// Total runs: draws x cases.
    pub fn total_runs(&self) -> u64 {
        self.draws() * self.cases.len() as u64
    }

    /// The parameters of run `i` (pure in the campaign and `i`).
    pub fn run_params(&self, i: u64) -> RunParams {
        let ncases = self.cases.len() as u64;
        let (draw, case) = (i / ncases, (i % ncases) as usize);
        let mut v = [0.0f64; 5];
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(draw);
        let defaults = [1.0, 0.0, 0.0, 1.0, 1.0];
        match self.mode {
            Mode::MonteCarlo => {
                for (k, r) in self.ranges().iter().enumerate() {
                    v[k] = match r {
                        Some(r) if r.hi > r.lo => rng.gen_range(r.lo..=r.hi),
                        Some(r) => r.lo,
                        None => defaults[k],
                    };
                }
            }
            Mode::Grid => {
                let mut rest = draw;
                for (k, r) in self.ranges().iter().enumerate() {
                    v[k] = match r {
                        Some(r) => {
                            let s = r.steps as u64;
                            let j = rest % s;
                            rest /= s;
                            if s == 1 {
                                r.lo
                            } else {
                                r.lo + (r.hi - r.lo) * j as f64 / (s - 1) as f64
                            }
                        }
                        None => defaults[k],
                    };
                }
            }
        }
        let wind_dir = rng.gen_range(0.0..std::f64::consts::TAU);
        RunParams {
            index: i,
            case: self.cases[case].clone(),
            omega: v[0],
            wind_mps: v[1],
            wind_dir_rad: wind_dir,
            gust_std_mps: v[2],
            payload_ratio: v[3],
            gain_scale: v[4],
            noise_seed: rng.gen(),
        }
    }
}

/// One run's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct RunParams {
    pub index: u64,
    pub case: String,
    pub omega: f64,
    pub wind_mps: f64,
    pub wind_dir_rad: f64,
    pub gust_std_mps: f64,
    pub payload_ratio: f64,
    pub gain_scale: f64,
    pub noise_seed: u64,
}

/// The shipped profile `name` or the file at `name`.
pub fn resolve_profile(name: &str) -> Result<Profile, SweepError> {
    use crate::config::embedded as e;
    let text = match name {
        "paper-sim" => Some(e::PAPER_SIM),
        "paper-raw" => Some(e::PAPER_RAW),
        "px4-x500" => Some(e::PX4_X500),
        "ardupilot-copter" => Some(e::ARDUPILOT_COPTER),
        "ardrone2" => Some(e::ARDRONE2),
        _ => None,
    };
    Ok(match text {
        Some(t) => Profile::parse(t, Path::new(name))?,
        None => crate::config::load_profile(Path::new(name))?,
    })
}

/// The header of a campaign table.
pub const HEADER: &str =
    "run,case,omega,wind_mps,wind_dir_rad,gust_std_mps,payload_ratio,gain_scale,noise_seed,iae,rms,rms_last60,max,xi1,xi2,xi3,xi4,xi5,xi6,xi7,xi8";

/// Fly run `p` of `campaign` on `profile`; one table line (no newline).
pub fn fly_run(campaign: &Campaign, profile: &Profile, p: &RunParams) -> Result<String, SweepError> {
    let mut prof = profile.clone();
    let plant = &mut prof.plant;
    plant.noise.seed = p.noise_seed;
    plant.wind = WindConfig {
        mean_mps: [p.wind_mps * p.wind_dir_rad.cos(), p.wind_mps * p.wind_dir_rad.sin(), 0.0],
        gust_std_mps: p.gust_std_mps,
        gust_tau_s: plant.wind.gust_tau_s.max(0.5),
    };
    plant.gains.ku = plant.gains.ku.map(|k| k * p.gain_scale);
    plant.gains.kv = plant.gains.kv.map(|k| k * p.gain_scale);
    if p.payload_ratio > 1.0 {
        plant.payload_step = Some(PayloadStep {
            t_s: campaign.duration_s / 2.0,
            mass_ratio: p.payload_ratio,
        });
    }
    let case = ControllerCase::parse(&p.case).ok_or_else(|| invalid("cases", format!("{:?} is not a controller case", p.case)))?;
    let spec = RunSpec {
        case,
        omega: p.omega,
        duration_s: campaign.duration_s,
    };
    let s = sim::run(&prof, spec, false).summary;
    let mut line = String::with_capacity(256);
    // `{}` of an f64 is the shortest text that reads back as the same
    // number: the table is exact and the same on every machine.
    let _ = write!(
        line,
        "{},{},{},{},{},{},{},{},{},{},{},{},{}",
        p.index,
        p.case,
        p.omega,
        p.wind_mps,
        p.wind_dir_rad,
        p.gust_std_mps,
        p.payload_ratio,
        p.gain_scale,
        p.noise_seed,
        s.iae,
        s.rms,
        s.rms_last60,
        s.max
    );
    for x in s.xi_final {
        let _ = write!(line, ",{x}");
    }
    Ok(line)
}

/// Run the runs of `shard`, over `threads` workers (0 = all cores); the
/// table's lines in run order, the header first.
pub fn run_shard(campaign: &Campaign, shard: Shard, threads: usize, on_done: &(dyn Fn(u64) + Sync)) -> Result<String, SweepError> {
    let profile = resolve_profile(&campaign.profile)?;
    let mine: Vec<u64> = (0..campaign.total_runs()).filter(|i| shard.holds(*i)).collect();
    let done = std::sync::atomic::AtomicU64::new(0);
    let lines: Vec<Result<String, SweepError>> = crate::pool::in_pool(threads, || {
        use rayon::prelude::*;
        // Collected in run order whichever worker flew a run: the table is
        // the same at any thread count.
        mine.par_iter()
            .with_max_len(1)
            .map(|&i| {
                let r = fly_run(campaign, &profile, &campaign.run_params(i));
                on_done(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
                r
            })
            .collect()
    });
    let mut out = String::with_capacity(mine.len() * 200 + HEADER.len() + 1);
    out.push_str(HEADER);
    out.push('\n');
    for l in lines {
        out.push_str(&l?);
        out.push('\n');
    }
    Ok(out)
}

/// The `# campaign` line that heads every shard's table: what it is a
/// part of, so that the merge refuses parts of different campaigns.
pub fn preamble(campaign: &Campaign, campaign_text: &str, shard: Shard) -> String {
    preamble_of(&campaign.name, campaign_text, campaign.total_runs(), shard)
}

/// The `# campaign` line of campaign `name` of `runs` runs (any kind).
pub fn preamble_of(name: &str, campaign_text: &str, runs: u64, shard: Shard) -> String {
    format!(
        "# campaign {name} fingerprint {:016x} runs {runs} shard {}/{}\n",
        fingerprint(campaign_text),
        shard.index,
        shard.count
    )
}

/// FNV-1a of the campaign text (stable across machines and Rust versions).
pub fn fingerprint(text: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.as_bytes() {
        h ^= *b as u64;
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    h
}

/// One line of a campaign table, by [`HEADER`]'s names: read to check
/// every field, so the merge passes on only whole, well-formed runs.
#[derive(Debug, Deserialize)]
#[allow(dead_code)] // Every field is parsed to be checked; the merge reads `run`.
struct TableRow {
    run: u64,
    case: String,
    omega: f64,
    wind_mps: f64,
    wind_dir_rad: f64,
    gust_std_mps: f64,
    payload_ratio: f64,
    gain_scale: f64,
    noise_seed: u64,
    iae: f64,
    rms: f64,
    rms_last60: f64,
    max: f64,
    xi1: f64,
    xi2: f64,
    xi3: f64,
    xi4: f64,
    xi5: f64,
    xi6: f64,
    xi7: f64,
    xi8: f64,
}

/// A field of a table line that did not parse, named by its column of `header`.
fn table_field_reason(e: &csv::Error, header: &str) -> String {
    match e.kind() {
        csv::ErrorKind::Deserialize { err, .. } => {
            let column = err.field().and_then(|i| header.split(',').nth(i as usize)).unwrap_or("?");
            format!("column `{column}`: {}", err.kind())
        }
        _ => e.to_string(),
    }
}

struct Part {
    /// The table's header: an offline campaign's or a firmware campaign's.
    header: &'static str,
    campaign: String,
    fingerprint: String,
    runs: u64,
    shard: Shard,
    lines: Vec<(u64, String)>,
}

fn parse_part(name: &str, text: &str) -> Result<Part, SweepError> {
    let bad = |why: &str| SweepError::Merge(format!("{name}: {why}"));
    let mut it = text.lines();
    let pre = it.next().ok_or_else(|| bad("empty"))?;
    let f: Vec<&str> = pre.split_whitespace().collect();
    if f.len() != 9 || f[0] != "#" || f[1] != "campaign" || f[3] != "fingerprint" || f[5] != "runs" || f[7] != "shard" {
        return Err(bad("no `# campaign` line: not a shard written by quadapt sweep"));
    }
    let runs: u64 = f[6].parse().map_err(|_| bad("bad run count"))?;
    let shard = Shard::parse(f[8]).map_err(|_| bad("bad shard"))?;
    // The rest is the table: read typed, by column name, so a line with a
    // field out of place or not a number is refused by line and column; the
    // merge keeps each line's own text, so the merged table is the shards'
    // bytes.
    let body: Vec<&str> = it.collect();
    let header = [HEADER, firmware::HEADER]
        .into_iter()
        .find(|h| body.first() == Some(h))
        .ok_or_else(|| bad("the table header differs"))?;
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_reader(text.as_bytes()[pre.len()..].trim_ascii_start());
    let headers = reader.byte_headers().map_err(|e| bad(&format!("line 2: {e}")))?.clone();
    let mut lines = Vec::new();
    let mut record = csv::ByteRecord::new();
    loop {
        let more = reader.read_byte_record(&mut record).map_err(|e| {
            let line = e.position().map_or(0, |p| p.line() + 1);
            match e.kind() {
                csv::ErrorKind::UnequalLengths { len, .. } => bad(&format!("line {line}: {len} fields, not {}", header.split(',').count())),
                _ => bad(&format!("line {line}: {e}")),
            }
        })?;
        if !more {
            break;
        }
        // Line numbers of the file: the `# campaign` line is line 1.
        let csv_line = record.position().map_or(0, |p| p.line());
        let field_error = |e: csv::Error| bad(&format!("line {}: {}", csv_line + 1, table_field_reason(&e, header)));
        let run = if header == HEADER {
            record.deserialize::<TableRow>(Some(&headers)).map_err(field_error)?.run
        } else {
            record.deserialize::<firmware::FlightRow>(Some(&headers)).map_err(field_error)?.run
        };
        let text = (csv_line as usize)
            .checked_sub(1)
            .and_then(|k| body.get(k))
            .ok_or_else(|| bad(&format!("line {}: not one run per line", csv_line + 1)))?;
        lines.push((run, text.to_string()));
    }
    Ok(Part {
        header,
        campaign: f[2].to_string(),
        fingerprint: f[4].to_string(),
        runs,
        shard,
        lines,
    })
}

/// Merge shard tables into the table of the whole campaign (as
/// `--shard 0/1` writes it): every run exactly once, one campaign.
pub fn merge(parts: &[(String, String)]) -> Result<String, SweepError> {
    let parts: Vec<Part> = parts.iter().map(|(n, t)| parse_part(n, t)).collect::<Result<_, _>>()?;
    let first = parts.first().ok_or_else(|| SweepError::Merge("nothing to merge".into()))?;
    for p in &parts {
        if p.header != first.header || p.campaign != first.campaign || p.fingerprint != first.fingerprint || p.runs != first.runs {
            return Err(SweepError::Merge(format!(
                "parts of different campaigns ({} {} and {} {})",
                first.campaign, first.fingerprint, p.campaign, p.fingerprint
            )));
        }
    }
    let mut all: Vec<(u64, String)> = parts.iter().flat_map(|p| p.lines.iter().cloned()).collect();
    all.sort_by_key(|(i, _)| *i);
    for w in all.windows(2) {
        if w[0].0 == w[1].0 {
            return Err(SweepError::Merge(format!("run {} appears twice (a shard given twice?)", w[0].0)));
        }
    }
    if all.len() as u64 != first.runs || all.last().map(|l| l.0 + 1) != Some(first.runs) {
        let have: std::collections::BTreeSet<u64> = all.iter().map(|l| l.0).collect();
        let missing: Vec<u64> = (0..first.runs).filter(|i| !have.contains(i)).take(5).collect();
        let shards: std::collections::BTreeSet<u32> = parts.iter().map(|p| p.shard.index).collect();
        return Err(SweepError::Merge(format!(
            "{} of {} runs present (shards {:?} of {}); missing runs {:?}...",
            all.len(),
            first.runs,
            shards,
            first.shard.count,
            missing
        )));
    }
    let mut out = format!(
        "# campaign {} fingerprint {} runs {} shard 0/1\n{}\n",
        first.campaign, first.fingerprint, first.runs, first.header
    );
    for (_, l) in all {
        out.push_str(&l);
        out.push('\n');
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = r#"
name = "small"
mode = "monte-carlo"
profile = "paper-sim"
duration_s = 6.0
cases = ["adaptive", "fixed"]
runs = 10
seed = 5
omega = { lo = 0.5, hi = 1.0 }
wind_mps = { lo = 0.0, hi = 1.5 }
gust_std_mps = { lo = 0.0, hi = 0.5 }
payload_ratio = { lo = 1.0, hi = 1.5 }
gain_scale = { lo = 0.8, hi = 1.2 }
"#;

    fn run(text: &str, shard: Shard) -> String {
        let c = Campaign::parse(text, Path::new("c.toml")).unwrap();
        preamble(&c, text, shard) + &run_shard(&c, shard, 2, &|_| {}).unwrap()
    }

    #[test]
    fn four_shards_merge_into_the_unsharded_table_byte_for_byte() {
        let whole = run(SMALL, Shard::WHOLE);
        assert_eq!(whole.lines().count(), 2 + 20);
        let parts: Vec<(String, String)> = (0..4)
            .map(|k| (format!("s{k}"), run(SMALL, Shard { index: k, count: 4 })))
            .collect();
        // Any order of the parts.
        let mut reversed = parts.clone();
        reversed.reverse();
        assert_eq!(merge(&reversed).unwrap(), whole);
        // A missing part, a part given twice, a part of another campaign: refused.
        assert!(merge(&parts[..3]).unwrap_err().to_string().contains("missing"));
        let mut twice = parts.clone();
        twice.push(parts[0].clone());
        assert!(merge(&twice).unwrap_err().to_string().contains("twice"));
        let other = run(&SMALL.replace("seed = 5", "seed = 6"), Shard { index: 0, count: 4 });
        let mut mixed = parts[1..].to_vec();
        mixed.push(("other".into(), other));
        assert!(merge(&mixed).unwrap_err().to_string().contains("different campaigns"));
        // Runs differ from each other (the draws are used).
        let rms: std::collections::BTreeSet<&str> = whole.lines().skip(2).map(|l| l.split(',').nth(10).unwrap()).collect();
        assert!(rms.len() > 15, "{rms:?}");
    }

    #[test]
    fn a_shard_line_with_a_bad_field_is_refused_by_line_and_column() {
        let small = SMALL.replace("runs = 10", "runs = 2");
        let whole = run(&small, Shard::WHOLE);
        assert!(merge(&[("w".into(), whole.clone())]).is_ok());
        // Line 3 is the first run: its rms (column 11) made garbage.
        let mut lines: Vec<String> = whole.lines().map(str::to_string).collect();
        let mut fields: Vec<&str> = lines[2].split(',').collect();
        fields[10] = "zz";
        lines[2] = fields.join(",");
        let e = merge(&[("w".into(), lines.join("\n") + "\n")]).unwrap_err().to_string();
        assert!(e.contains("w: line 3: column `rms`"), "{e}");
        // A field short on line 4.
        let mut lines: Vec<String> = whole.lines().map(str::to_string).collect();
        lines[3] = lines[3].rsplit_once(',').unwrap().0.to_string();
        let e = merge(&[("w".into(), lines.join("\n") + "\n")]).unwrap_err().to_string();
        assert!(e.contains("w: line 4: 20 fields, not 21"), "{e}");
    }

    #[test]
    fn grid_covers_every_combination_and_bad_campaigns_are_named() {
        let grid = r#"
name = "g"
mode = "grid"
duration_s = 5.0
cases = ["adaptive"]
omega = { lo = 0.5, hi = 1.0, steps = 3 }
wind_mps = { lo = 0.0, hi = 2.0, steps = 2 }
"#;
        let c = Campaign::parse(grid, Path::new("g.toml")).unwrap();
        assert_eq!(c.total_runs(), 6);
        let pts: Vec<(f64, f64)> = (0..6).map(|i| c.run_params(i)).map(|p| (p.omega, p.wind_mps)).collect();
        assert_eq!(pts, vec![(0.5, 0.0), (0.75, 0.0), (1.0, 0.0), (0.5, 2.0), (0.75, 2.0), (1.0, 2.0)]);
        for (from, to, key) in [
            ("duration_s = 5.0", "duration_s = -1.0", "duration_s"),
            ("cases = [\"adaptive\"]", "cases = [\"magic\"]", "cases"),
            ("cases = [\"adaptive\"]", "cases = []", "cases"),
            ("lo = 0.5, hi = 1.0, steps = 3", "lo = 1.0, hi = 0.5, steps = 3", "omega"),
            ("lo = 0.5, hi = 1.0, steps = 3", "lo = 0.5, hi = nan, steps = 3", "omega"),
            ("steps = 2", "steps = 0", "wind_mps"),
        ] {
            let e = Campaign::parse(&grid.replace(from, to), Path::new("g.toml")).unwrap_err();
            assert!(e.to_string().contains(key), "{to}: {e}");
        }
        for bad in ["", "1", "4/4", "a/b", "1/0", "-1/4"] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(Shard::parse("3/4").unwrap(), Shard { index: 3, count: 4 });
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(500))]
        #[test]
        fn a_campaign_file_is_refused_or_accepted_never_a_panic(
            text in crate::config::fuzz::mutated(SMALL)
        ) {
            if let Ok(c) = Campaign::parse(&text, Path::new("c.toml")) {
                // Accepted: its parameters are in range and the shards cover it.
                let n = c.total_runs().min(50);
                for i in 0..n {
                    let p = c.run_params(i);
                    proptest::prop_assert!(p.omega.is_finite() && p.omega > 0.0);
                    proptest::prop_assert!(p.gain_scale >= 0.2 && p.payload_ratio >= 1.0);
                }
            }
        }
    }
}
