//! Run logs: `log.csv` (one row per control step), `summary.json`, and the
//! error metrics of DESIGN.md.

pub mod fixed;
pub mod reader;
pub mod timing;
pub mod tlog;
pub mod truth;
pub mod xi;

use crate::core::frames::Vec4;
use crate::core::model::Xi;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::fs::File;
use std::io::{self, Write};
use std::path::Path;

/// Columns every `log.csv` has; the column order is part of the output
/// contract. A log written now has [`truth::CSV_TRUTH_COLUMNS`] after them
/// ([`csv_header`]); a reader asks only for these.
pub const CSV_HEADER: &str = "t,x,y,z,psi,x_d,y_d,z_d,psi_d,vx_b,vy_b,vz_b,psidot,u1,u2,u3,u4,xi1,xi2,xi3,xi4,xi5,xi6,xi7,xi8,e";

/// One control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogRow {
    pub t: f64,
    pub pose: Vec4,
    pub reference: Vec4,
    pub vel_body: Vec4,
    pub u: Vec4,
    pub xi: Xi,
    pub e: f64,
    /// The simulator's ground truth at this step, when there is one.
    pub truth: Option<truth::TruthRow>,
}

/// The header line a `log.csv` is written with: [`CSV_HEADER`], then the truth columns.
pub fn csv_header() -> String {
    format!("{CSV_HEADER},{}", truth::CSV_TRUTH_COLUMNS)
}

/// The truth columns of a row (empty cells without a truth).
#[inline]
fn push_truth_cells(out: &mut Vec<u8>, truth: Option<&truth::TruthRow>) {
    match truth {
        None => out.extend_from_slice(b",,,,,"),
        Some(t) => {
            for v in t.pose.iter().chain(std::iter::once(&t.e)) {
                out.push(b',');
                fixed::push_fixed(out, *v, CSV_DECIMALS);
            }
        }
    }
}

/// Digits after the point in `log.csv`: `t` to 0.1 ms, every other column
/// to 1e-6 (1 um, 1 urad, 1e-6 of a command or a model parameter); the
/// column's unit and meaning are those of DESIGN.md.
pub const CSV_T_DECIMALS: usize = 4;
pub const CSV_DECIMALS: usize = 6;

/// Longest line the fast path of [`push_csv_row`] writes.
const FAST_ROW_MAX: usize = 26 * (fixed::FAST_FIELD_MAX + 1);

/// The 26 numbers of a row in `CSV_HEADER` order.
#[inline]
fn csv_values(r: &LogRow) -> [f64; 26] {
    let mut v = [0.0; 26];
    v[0] = r.t;
    for i in 0..4 {
        v[1 + i] = r.pose[i];
        v[5 + i] = r.reference[i];
        v[9 + i] = r.vel_body[i];
        v[13 + i] = r.u[i];
    }
    for (slot, x) in v[17..25].iter_mut().zip(r.xi.iter()) {
        *slot = *x;
    }
    v[25] = r.e;
    v
}

/// Append one `log.csv` line (with its newline) for `r` to `out`.
#[inline]
pub fn push_csv_row(out: &mut Vec<u8>, r: &LogRow) {
    let values = csv_values(r);
    if !values.iter().all(|v| fixed::fits_fast(*v)) {
        // NaN, infinities or huge values: the general (slower) formatter.
        for (i, v) in values.iter().enumerate() {
            if i > 0 {
                out.push(b',');
            }
            fixed::push_fixed(out, *v, if i == 0 { CSV_T_DECIMALS } else { CSV_DECIMALS });
        }
        push_truth_cells(out, r.truth.as_ref());
        out.push(b'\n');
        return;
    }
    // One copy per row from a stack buffer: no call and no capacity check per field.
    let mut line = [0u8; FAST_ROW_MAX];
    let mut pos = fixed::write_fast::<CSV_T_DECIMALS>(&mut line, 0, values[0]);
    for v in &values[1..] {
        line[pos] = b',';
        pos = fixed::write_fast::<CSV_DECIMALS>(&mut line, pos + 1, *v);
    }
    out.extend_from_slice(&line[..pos]);
    push_truth_cells(out, r.truth.as_ref());
    out.push(b'\n');
}

/// `log.csv` writer. Whole rows only ever reach the file. A flight log
/// ([`CsvLog::create`]) is written out every `FLUSH_EVERY` rows and on
/// [`CsvLog::flush`] and drop, so a crash loses at most a second or so of
/// rows; a bulk log ([`CsvLog::create_bulk`], offline runs) is written out
/// in large blocks, at disk speed.
pub struct CsvLog {
    file: File,
    buf: Vec<u8>,
    /// Rows between write-outs; 0 = only when `buf` reaches `block`.
    flush_every: usize,
    block: usize,
    rows_since_flush: usize,
}

const FLUSH_EVERY: usize = 32;
/// Write-out size of a bulk log: large enough that the system calls cost
/// nothing next to the formatting.
const BULK_BLOCK: usize = 256 * 1024;

impl CsvLog {
    /// Create (truncate) `path` and write the header; written out every
    /// `FLUSH_EVERY` rows.
    pub fn create(path: &Path) -> io::Result<CsvLog> {
        CsvLog::open(path, FLUSH_EVERY, 8 * 1024)
    }

    /// Create (truncate) `path` and write the header; rows are written out
    /// in blocks of `BULK_BLOCK` bytes and at [`CsvLog::flush`] or drop.
    pub fn create_bulk(path: &Path) -> io::Result<CsvLog> {
        CsvLog::open(path, 0, BULK_BLOCK)
    }

    fn open(path: &Path, flush_every: usize, block: usize) -> io::Result<CsvLog> {
        let mut file = File::create(path)?;
        file.write_all(csv_header().as_bytes())?;
        file.write_all(b"\n")?;
        Ok(CsvLog {
            file,
            // Room for one more row past the block, so a row never reallocates.
            buf: Vec::with_capacity(block + 1024),
            flush_every,
            block,
            rows_since_flush: 0,
        })
    }

    pub fn write(&mut self, r: &LogRow) -> io::Result<()> {
        push_csv_row(&mut self.buf, r);
        self.rows_since_flush += 1;
        if (self.flush_every > 0 && self.rows_since_flush >= self.flush_every) || self.buf.len() >= self.block {
            self.flush()?;
        }
        Ok(())
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.rows_since_flush = 0;
        let result = self.file.write_all(&self.buf);
        // Dropped either way: after an error the file's tail is unknown, and
        // keeping the rows would only grow the buffer without bound.
        self.buf.clear();
        result
    }
}

impl Drop for CsvLog {
    fn drop(&mut self) {
        let _ = self.flush();
    }
}

/// Read a `log.csv` back (for plots and tables); see [`reader`].
pub fn read_csv(path: &Path) -> io::Result<Vec<LogRow>> {
    let mut rows = Vec::new();
    for_each_csv_row(path, |r| rows.push(*r))?;
    Ok(rows)
}

/// Stream the rows of a `log.csv` to `f` without holding the file in
/// memory; returns how many rows it read. A last line torn by a crash (no
/// newline) is left out; a bad header or line is an error naming the column
/// and the line ([`reader::for_each_row`]).
pub fn for_each_csv_row(path: &Path, mut f: impl FnMut(&LogRow)) -> io::Result<u64> {
    Ok(reader::for_each_row(path, |r| f(&LogRow::from(r)))?.rows)
}

/// Error metrics of a run (DESIGN.md).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ErrorMetrics {
    /// Integral of `e(t) dt`.
    pub iae: f64,
    /// RMS of `e` over the whole run.
    pub rms: f64,
    /// RMS of `e` over the last 60 s (the whole run if shorter).
    pub rms_last60: f64,
    pub max: f64,
}

/// Length of the window of `rms_last60` (s).
const LAST_WINDOW_S: f64 = 60.0;

/// Accumulates `e(t)` samples at the control ticks, in memory that does not
/// grow with the run: running sums for IAE, RMS and max, and the samples of
/// the last 60 s for `rms_last60`. The sums are taken in the order the
/// samples came, so the results are those of summing the whole series.
/// Samples are expected in non-decreasing `t` (a sample older than the
/// window's start when it arrives never counts as "last 60 s").
#[derive(Debug, Clone, Default)]
pub struct Metrics {
    count: usize,
    sum: f64,
    sum_sq: f64,
    max: f64,
    t_last: f64,
    /// `(t, e)` with `t > t_newest - 60`.
    last_window: VecDeque<(f64, f64)>,
}

impl Metrics {
    pub fn new() -> Metrics {
        Metrics::default()
    }

    /// RMS of the samples in the last `window_s` s (at most 60: the
    /// samples kept), 0 without samples.
    pub fn rms_last(&self, window_s: f64) -> f64 {
        let cutoff = self.t_last - window_s.min(LAST_WINDOW_S);
        let (mut sq, mut n) = (0.0, 0usize);
        for &(_, e) in self.last_window.iter().filter(|(t, _)| *t > cutoff) {
            sq += e * e;
            n += 1;
        }
        if n > 0 {
            (sq / n as f64).sqrt()
        } else {
            0.0
        }
    }

    /// `n` is the expected number of samples: only the last 60 s of them are
    /// kept, so it bounds what is reserved, never what is used.
    pub fn with_capacity(n: usize) -> Metrics {
        Metrics {
            last_window: VecDeque::with_capacity(n.min(4096)),
            ..Metrics::default()
        }
    }

    /// Record `e` at time `t`; non-finite samples are ignored.
    #[inline]
    pub fn push(&mut self, t: f64, e: f64) {
        if !(e.is_finite() && t.is_finite()) {
            return;
        }
        self.count += 1;
        self.sum += e;
        self.sum_sq += e * e;
        self.max = self.max.max(e);
        self.t_last = t;
        let cutoff = t - LAST_WINDOW_S;
        while self.last_window.front().is_some_and(|&(t0, _)| t0 <= cutoff) {
            self.last_window.pop_front();
        }
        self.last_window.push_back((t, e));
    }

    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Metrics with each sample weighted by the tick length `dt`.
    pub fn finish(&self, dt: f64) -> ErrorMetrics {
        if self.count == 0 {
            return ErrorMetrics::default();
        }
        let cutoff = self.t_last - LAST_WINDOW_S;
        let (mut sq_last, mut n_last) = (0.0, 0usize);
        for &(_, e) in self.last_window.iter().filter(|(t, _)| *t > cutoff) {
            sq_last += e * e;
            n_last += 1;
        }
        let n = self.count as f64;
        ErrorMetrics {
            iae: self.sum * dt,
            rms: (self.sum_sq / n).sqrt(),
            rms_last60: if n_last > 0 { (sq_last / n_last as f64).sqrt() } else { 0.0 },
            max: self.max,
        }
    }
}

/// Percentiles of the loop latency (microseconds).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LatencyStats {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl LatencyStats {
    /// From latency samples in microseconds (sorted in place).
    pub fn from_samples(samples: &mut [f64]) -> LatencyStats {
        if samples.is_empty() {
            return LatencyStats::default();
        }
        samples.sort_by(|a, b| a.total_cmp(b));
        let pick = |q: f64| samples[((samples.len() - 1) as f64 * q).round() as usize];
        LatencyStats {
            p50: pick(0.5),
            p99: pick(0.99),
            max: samples[samples.len() - 1],
        }
    }
}

/// One run of `summary.json`. Field names are stable: add, never rename.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub name: String,
    pub case: String,
    pub omega: f64,
    pub duration_s: f64,
    pub rate_hz: f64,
    pub iae: f64,
    pub rms: f64,
    pub rms_last60: f64,
    pub max: f64,
    pub xi_final: [f64; 8],
    pub loop_latency_us: LatencyStats,
    pub setpoints_sent: u64,
    pub states_received: u64,
    pub failsafes: Vec<String>,
    /// The simulated plant's true xi at the end of the run, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub xi_true: Option<[f64; 8]>,
    /// Flights: setpoint rate and jitter, state age, link round trip.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timing: Option<timing::Timing>,
    /// Steps of the autopilot's position estimate the vehicle did not fly
    /// (estimator resets, GNSS jumps), shifted out of the reference; each
    /// one is an `estimator_reset` event in events.jsonl.
    #[serde(default)]
    pub estimator_resets: u64,
    /// The tracking error against the simulator's ground truth and the
    /// estimate's distance from it; absent when the vehicle sent no truth
    /// (a real vehicle, the offline simulation whose state is its truth).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<truth::TruthSummary>,
}

impl RunSummary {
    /// A summary with the metrics filled in and the I/O counters at zero.
    pub fn new(name: String, case: &str, omega: f64, duration_s: f64, rate_hz: f64, m: ErrorMetrics, xi_final: [f64; 8]) -> RunSummary {
        RunSummary {
            name,
            case: case.to_string(),
            omega,
            duration_s,
            rate_hz,
            iae: m.iae,
            rms: m.rms,
            rms_last60: m.rms_last60,
            max: m.max,
            xi_final,
            loop_latency_us: LatencyStats::default(),
            setpoints_sent: 0,
            states_received: 0,
            failsafes: Vec::new(),
            xi_true: None,
            timing: None,
            estimator_resets: 0,
            truth: None,
        }
    }
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Summary {
    pub runs: Vec<RunSummary>,
}

impl Summary {
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|_| "{\"runs\": []}".to_string())
    }

    /// Write `summary.json` atomically (temp file + rename), so a reader
    /// never sees half a file.
    pub fn write(&self, path: &Path) -> io::Result<()> {
        let tmp = path.with_extension("json.tmp");
        {
            let mut f = File::create(&tmp)?;
            f.write_all(self.to_json().as_bytes())?;
            f.write_all(b"\n")?;
            f.sync_all()?;
        }
        std::fs::rename(tmp, path)
    }

    pub fn read(path: &Path) -> io::Result<Summary> {
        let text = std::fs::read_to_string(path)?;
        serde_json::from_str(&text).map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_last_row_torn_by_a_crash_is_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.csv");
        let row: Vec<String> = (0..26).map(|i| format!("{i}.5")).collect();
        let whole = row.join(",");
        // The torn row still has 26 numbers: only its missing newline tells.
        std::fs::write(&p, format!("{CSV_HEADER}\n{whole}\n{whole}\n{}", &whole[..whole.len() - 1])).unwrap();
        let rows = read_csv(&p).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].e, 25.5);
    }

    #[test]
    fn metrics_of_a_known_signal() {
        let mut m = Metrics::new();
        // e = 1 for 100 s then 2 for 60 s, at 10 Hz.
        for k in 0..1600 {
            let t = k as f64 * 0.1;
            m.push(t, if t < 100.0 { 1.0 } else { 2.0 });
        }
        m.push(1.0, f64::NAN);
        let r = m.finish(0.1);
        assert!((r.iae - (100.0 + 120.0)).abs() < 1e-6, "{}", r.iae);
        assert!((r.rms_last60 - 2.0).abs() < 1e-12);
        assert_eq!(r.max, 2.0);
        assert!((r.rms - ((1000.0 + 4.0 * 600.0) / 1600.0f64).sqrt()).abs() < 1e-12);
    }

    /// The whole-series algorithm `Metrics` replaced (every sample kept).
    fn metrics_of_the_whole_series(samples: &[(f64, f64)], dt: f64) -> ErrorMetrics {
        let samples: Vec<(f64, f64)> = samples.iter().copied().filter(|(t, e)| t.is_finite() && e.is_finite()).collect();
        let Some(&(t_end, _)) = samples.last() else {
            return ErrorMetrics::default();
        };
        let (mut sum, mut sq, mut max) = (0.0, 0.0, 0.0f64);
        let (mut sq_last, mut n_last) = (0.0, 0usize);
        let cutoff = t_end - 60.0;
        for &(t, e) in &samples {
            sum += e;
            sq += e * e;
            max = max.max(e);
            if t > cutoff {
                sq_last += e * e;
                n_last += 1;
            }
        }
        let n = samples.len() as f64;
        ErrorMetrics {
            iae: sum * dt,
            rms: (sq / n).sqrt(),
            rms_last60: if n_last > 0 { (sq_last / n_last as f64).sqrt() } else { 0.0 },
            max,
        }
    }

    #[test]
    fn bounded_metrics_equal_the_whole_series_bit_for_bit() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for (rate_hz, duration_s) in [
            (30.0, 0.5),
            (30.0, 59.9),
            (30.0, 60.0),
            (30.0, 61.0),
            (30.0, 420.0),
            (250.0, 300.0),
            (7.0, 1000.0),
        ] {
            let dt = 1.0 / rate_hz;
            let ticks = (duration_s * rate_hz) as usize;
            let samples: Vec<(f64, f64)> = (0..ticks)
                .map(|k| {
                    let e = match rng.gen_range(0..100) {
                        0 => f64::NAN,
                        1 => f64::INFINITY,
                        _ => rng.gen_range(0.0..3.0f64).powi(3),
                    };
                    (k as f64 * dt, e)
                })
                .collect();
            let mut m = Metrics::with_capacity(ticks);
            for &(t, e) in &samples {
                m.push(t, e);
            }
            let (got, want) = (m.finish(dt), metrics_of_the_whole_series(&samples, dt));
            for (a, b) in [
                (got.iae, want.iae),
                (got.rms, want.rms),
                (got.rms_last60, want.rms_last60),
                (got.max, want.max),
            ] {
                assert_eq!(a.to_bits(), b.to_bits(), "{rate_hz} Hz, {duration_s} s: {got:?} vs {want:?}");
            }
            // Only the last 60 s are held, however long the run.
            assert!(m.last_window.len() <= (60.0 * rate_hz) as usize + 1, "{}", m.last_window.len());
        }
        assert_eq!(Metrics::new().finish(0.1), ErrorMetrics::default());
    }

    #[test]
    fn csv_rows_are_what_core_fmt_printed() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut v4 = || Vec4::from_fn(|_, _| rng.gen_range(-50.0..50.0));
        for k in 0..2000 {
            let r = LogRow {
                t: k as f64 / 30.0,
                pose: v4(),
                reference: v4(),
                vel_body: v4(),
                // Odd rows take the fast path, even rows the general one (NaN).
                u: Vec4::new(-0.0, 1e-9, if k % 2 == 0 { f64::NAN } else { -3.25 }, 0.0078125),
                xi: Xi::from_fn(|j, _| 1.0 / (j as f64 + 14.72)),
                e: k as f64 * 1e-3,
                truth: None,
            };
            // The formatting `log.csv` had before the fixed-point writer.
            let mut want = format!("{:.4}", r.t);
            for v in r
                .pose
                .iter()
                .chain(r.reference.iter())
                .chain(r.vel_body.iter())
                .chain(r.u.iter())
                .chain(r.xi.iter())
            {
                want.push_str(&format!(",{v:.6}"));
            }
            // No truth: its columns empty.
            want.push_str(&format!(",{:.6},,,,,\n", r.e));
            let mut got = Vec::new();
            push_csv_row(&mut got, &r);
            assert_eq!(String::from_utf8(got).unwrap(), want);
        }
    }

    #[test]
    fn flight_log_reaches_the_file_in_whole_rows_every_32() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.csv");
        let row = |k: usize| LogRow {
            t: k as f64,
            pose: Vec4::new(1.0, 2.0, 3.0, 0.5),
            reference: Vec4::zeros(),
            vel_body: Vec4::zeros(),
            u: Vec4::zeros(),
            xi: Xi::from_element(1.0),
            e: 0.25,
            truth: None,
        };
        let mut log = CsvLog::create(&path).unwrap();
        let lines = || std::fs::read_to_string(&path).unwrap().lines().count();
        assert_eq!(lines(), 1, "the header is on disk at once");
        for k in 0..40 {
            log.write(&row(k)).unwrap();
        }
        assert_eq!(lines(), 1 + 32);
        log.flush().unwrap();
        assert_eq!(lines(), 1 + 40);
        let mut bulk = CsvLog::create_bulk(&path).unwrap();
        for k in 0..100 {
            bulk.write(&row(k)).unwrap();
        }
        assert_eq!(lines(), 1, "a bulk log writes in blocks");
        drop(bulk);
        let back = read_csv(&path).unwrap();
        assert_eq!(back.len(), 100);
        assert_eq!(back[99], row(99));
    }

    #[test]
    fn latency_percentiles() {
        let mut v: Vec<f64> = (1..=100).rev().map(|x| x as f64).collect();
        let s = LatencyStats::from_samples(&mut v);
        assert_eq!((s.p50, s.p99, s.max), (51.0, 99.0, 100.0));
        assert_eq!(LatencyStats::from_samples(&mut []), LatencyStats::default());
    }

    #[test]
    fn csv_round_trip_and_summary_fields() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.csv");
        let row = LogRow {
            t: 1.5,
            pose: Vec4::new(1.0, 2.0, 3.0, 0.5),
            reference: Vec4::new(1.1, 2.1, 3.1, 0.6),
            vel_body: Vec4::new(0.1, 0.2, 0.3, 0.4),
            u: Vec4::new(-1.0, 1.0, 0.0, 0.25),
            xi: Xi::from([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]),
            e: 0.2,
            truth: None,
        };
        {
            let mut log = CsvLog::create(&path).unwrap();
            log.write(&row).unwrap();
        }
        let back = read_csv(&path).unwrap();
        assert_eq!(back.len(), 1);
        assert!((back[0].pose - row.pose).norm() < 1e-9 && (back[0].e - 0.2).abs() < 1e-9);
        let s = Summary {
            runs: vec![RunSummary::new(
                "adaptive_w1".into(),
                "adaptive",
                1.0,
                420.0,
                30.0,
                ErrorMetrics::default(),
                [0.0; 8],
            )],
        };
        let json: serde_json::Value = serde_json::from_str(&s.to_json()).unwrap();
        let run = &json["runs"][0];
        for key in [
            "name",
            "case",
            "omega",
            "duration_s",
            "rate_hz",
            "iae",
            "rms",
            "rms_last60",
            "max",
            "xi_final",
            "loop_latency_us",
            "setpoints_sent",
            "states_received",
            "failsafes",
        ] {
            assert!(run.get(key).is_some(), "summary.json lacks {key}");
        }
        for key in ["p50", "p99", "max"] {
            assert!(run["loop_latency_us"].get(key).is_some());
        }
        s.write(&dir.path().join("summary.json")).unwrap();
        assert_eq!(Summary::read(&dir.path().join("summary.json")).unwrap(), s);
    }
}
