//! Run logs: `log.csv` (one row per control step), `summary.json`, and the
//! error metrics of DESIGN.md.

pub mod tlog;

use crate::frames::Vec4;
use crate::model::Xi;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

/// Header of `log.csv`; the column order is part of the output contract.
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
}

/// `log.csv` writer. Buffered, flushed every `FLUSH_EVERY` rows and on drop,
/// so a crash loses at most a second or so of rows.
pub struct CsvLog {
    out: BufWriter<File>,
    rows_since_flush: usize,
    line: String,
}

const FLUSH_EVERY: usize = 32;

impl CsvLog {
    /// Create (truncate) `path` and write the header.
    pub fn create(path: &Path) -> io::Result<CsvLog> {
        let mut out = BufWriter::new(File::create(path)?);
        writeln!(out, "{CSV_HEADER}")?;
        out.flush()?;
        Ok(CsvLog {
            out,
            rows_since_flush: 0,
            line: String::with_capacity(512),
        })
    }

    pub fn write(&mut self, r: &LogRow) -> io::Result<()> {
        use std::fmt::Write as _;
        self.line.clear();
        let _ = write!(self.line, "{:.4}", r.t);
        for v in r.pose.iter().chain(r.reference.iter()).chain(r.vel_body.iter()).chain(r.u.iter()) {
            let _ = write!(self.line, ",{v:.6}");
        }
        for v in r.xi.iter() {
            let _ = write!(self.line, ",{v:.6}");
        }
        let _ = writeln!(self.line, ",{:.6}", r.e);
        self.out.write_all(self.line.as_bytes())?;
        self.rows_since_flush += 1;
        if self.rows_since_flush >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.rows_since_flush = 0;
        self.out.flush()
    }
}

impl Drop for CsvLog {
    fn drop(&mut self) {
        let _ = self.out.flush();
    }
}

/// Read a `log.csv` back (for plots). Rows that do not parse are skipped.
pub fn read_csv(path: &Path) -> io::Result<Vec<LogRow>> {
    let text = std::fs::read_to_string(path)?;
    let mut rows = Vec::new();
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').filter_map(|s| s.trim().parse().ok()).collect();
        if v.len() != 26 {
            continue;
        }
        let v4 = |i: usize| Vec4::new(v[i], v[i + 1], v[i + 2], v[i + 3]);
        rows.push(LogRow {
            t: v[0],
            pose: v4(1),
            reference: v4(5),
            vel_body: v4(9),
            u: v4(13),
            xi: Xi::from_fn(|j, _| v[17 + j]),
            e: v[25],
        });
    }
    Ok(rows)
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

/// Accumulates `e(t)` samples at the control ticks.
#[derive(Debug, Clone, Default)]
pub struct Metrics {
    samples: Vec<(f64, f64)>,
}

impl Metrics {
    pub fn new() -> Metrics {
        Metrics::default()
    }

    pub fn with_capacity(n: usize) -> Metrics {
        Metrics {
            samples: Vec::with_capacity(n),
        }
    }

    /// Record `e` at time `t`; non-finite samples are ignored.
    #[inline]
    pub fn push(&mut self, t: f64, e: f64) {
        if e.is_finite() && t.is_finite() {
            self.samples.push((t, e));
        }
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Metrics with each sample weighted by the tick length `dt`.
    pub fn finish(&self, dt: f64) -> ErrorMetrics {
        let Some(&(t_end, _)) = self.samples.last() else {
            return ErrorMetrics::default();
        };
        let (mut sum, mut sq, mut max) = (0.0, 0.0, 0.0f64);
        let (mut sq_last, mut n_last) = (0.0, 0usize);
        let cutoff = t_end - 60.0;
        for &(t, e) in &self.samples {
            sum += e;
            sq += e * e;
            max = max.max(e);
            if t > cutoff {
                sq_last += e * e;
                n_last += 1;
            }
        }
        let n = self.samples.len() as f64;
        ErrorMetrics {
            iae: sum * dt,
            rms: (sq / n).sqrt(),
            rms_last60: if n_last > 0 { (sq_last / n_last as f64).sqrt() } else { 0.0 },
            max,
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
