//! Reading `log.csv` back: one typed reader for plots, replays, `identify`
//! and the demo's table. Columns are found by their names in the header
//! (the writer's [`super::CSV_HEADER`]), so a file with columns added after
//! ours (the contract extends, never renames) still reads, and one that lacks
//! a column is refused by name.
//!
//! A last line without its newline was torn by a crash mid-write: it is
//! left out and said so ([`ReadStats::torn_tail`]). Any other line that does
//! not parse is an error with its line number and column.

use super::LogRow;
use crate::core::frames::Vec4;
use crate::core::model::Xi;
use serde::Deserialize;
use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// One `log.csv` line, field for field as the header names them.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct CsvRow {
    pub t: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub psi: f64,
    pub x_d: f64,
    pub y_d: f64,
    pub z_d: f64,
    pub psi_d: f64,
    pub vx_b: f64,
    pub vy_b: f64,
    pub vz_b: f64,
    pub psidot: f64,
    pub u1: f64,
    pub u2: f64,
    pub u3: f64,
    pub u4: f64,
    pub xi1: f64,
    pub xi2: f64,
    pub xi3: f64,
    pub xi4: f64,
    pub xi5: f64,
    pub xi6: f64,
    pub xi7: f64,
    pub xi8: f64,
    pub e: f64,
    /// The truth columns (`log::truth`): absent in logs written before
    /// them, empty on a row without truth.
    #[serde(default)]
    pub x_true: Option<f64>,
    #[serde(default)]
    pub y_true: Option<f64>,
    #[serde(default)]
    pub z_true: Option<f64>,
    #[serde(default)]
    pub psi_true: Option<f64>,
    #[serde(default)]
    pub e_true: Option<f64>,
}

impl CsvRow {
    pub fn pose(&self) -> Vec4 {
        Vec4::new(self.x, self.y, self.z, self.psi)
    }

    pub fn reference(&self) -> Vec4 {
        Vec4::new(self.x_d, self.y_d, self.z_d, self.psi_d)
    }

    pub fn vel_body(&self) -> Vec4 {
        Vec4::new(self.vx_b, self.vy_b, self.vz_b, self.psidot)
    }

    pub fn u(&self) -> Vec4 {
        Vec4::new(self.u1, self.u2, self.u3, self.u4)
    }

    /// The truth of the row, when all its columns are there.
    pub fn truth(&self) -> Option<crate::log::truth::TruthRow> {
        Some(crate::log::truth::TruthRow {
            pose: Vec4::new(self.x_true?, self.y_true?, self.z_true?, self.psi_true?),
            e: self.e_true?,
        })
    }

    pub fn xi(&self) -> [f64; 8] {
        [self.xi1, self.xi2, self.xi3, self.xi4, self.xi5, self.xi6, self.xi7, self.xi8]
    }
}

impl From<&CsvRow> for LogRow {
    fn from(r: &CsvRow) -> LogRow {
        LogRow {
            t: r.t,
            pose: r.pose(),
            reference: r.reference(),
            vel_body: r.vel_body(),
            u: r.u(),
            xi: Xi::from(r.xi()),
            e: r.e,
            truth: r.truth(),
        }
    }
}

/// Why a `log.csv` cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum LogReadError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error(
        "{path}: not a quadapt log.csv: the header (line 1) has no column `{column}` (expected {})",
        super::CSV_HEADER
    )]
    MissingColumn { path: PathBuf, column: &'static str },
    #[error("{path}: not a quadapt log.csv: the header (line 1) {reason}")]
    Header { path: PathBuf, reason: String },
    #[error("{path} line {line}: {reason}")]
    Row { path: PathBuf, line: u64, reason: String },
}

impl From<LogReadError> for io::Error {
    fn from(e: LogReadError) -> io::Error {
        let kind = match &e {
            LogReadError::Io { source, .. } => source.kind(),
            _ => io::ErrorKind::InvalidData,
        };
        io::Error::new(kind, e.to_string())
    }
}

/// What a read found besides the rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReadStats {
    /// Rows handed to the caller.
    pub rows: u64,
    /// A last line without its newline (a crash mid-write) was left out.
    pub torn_tail: bool,
}

/// The column names of [`CsvRow`], in the writer's order.
pub fn columns() -> impl Iterator<Item = &'static str> {
    super::CSV_HEADER.split(',')
}

/// Bytes of `file` up to and including its last newline: where whole rows
/// end. The file's length when it ends in a newline or has none at all
/// (then it is at most a header, which the header check judges).
fn whole_lines_len(file: &mut File) -> io::Result<(u64, bool)> {
    let len = file.metadata()?.len();
    const CHUNK: u64 = 4096;
    let mut end = len;
    let mut buf = [0u8; CHUNK as usize];
    while end > 0 {
        let start = end.saturating_sub(CHUNK);
        file.seek(SeekFrom::Start(start))?;
        let n = (end - start) as usize;
        file.read_exact(&mut buf[..n])?;
        if let Some(i) = buf[..n].iter().rposition(|b| *b == b'\n') {
            file.seek(SeekFrom::Start(0))?;
            let whole = start + i as u64 + 1;
            return Ok((whole, whole < len));
        }
        end = start;
    }
    file.seek(SeekFrom::Start(0))?;
    Ok((len, false))
}

/// Stream the rows of the `log.csv` at `path` to `f`, without holding the
/// file in memory.
pub fn for_each_row(path: &Path, mut f: impl FnMut(&CsvRow)) -> Result<ReadStats, LogReadError> {
    let io_err = |source| LogReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut file = File::open(path).map_err(io_err)?;
    let (whole, torn_tail) = whole_lines_len(&mut file).map_err(io_err)?;
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .buffer_capacity(256 * 1024)
        .from_reader(io::BufReader::with_capacity(256 * 1024, file.take(whole)));
    let headers = reader.headers().map_err(|e| LogReadError::Header {
        path: path.to_path_buf(),
        reason: csv_reason(&e),
    })?;
    if headers.is_empty() || (headers.len() == 1 && headers[0].is_empty()) {
        return Err(LogReadError::Header {
            path: path.to_path_buf(),
            reason: "is empty".into(),
        });
    }
    if let Some(column) = columns().find(|c| !headers.iter().any(|h| h == *c)) {
        return Err(LogReadError::MissingColumn {
            path: path.to_path_buf(),
            column,
        });
    }
    let headers = headers.clone();
    let byte_headers = headers.as_byte_record().clone();
    let mut record = csv::ByteRecord::new();
    let mut stats = ReadStats { rows: 0, torn_tail };
    loop {
        match reader.read_byte_record(&mut record) {
            Ok(false) => return Ok(stats),
            Ok(true) => {}
            Err(e) => {
                return Err(LogReadError::Row {
                    path: path.to_path_buf(),
                    line: e.position().map_or(0, |p| p.line()),
                    reason: csv_reason(&e),
                })
            }
        }
        let row: CsvRow = record.deserialize(Some(&byte_headers)).map_err(|e| LogReadError::Row {
            path: path.to_path_buf(),
            line: record.position().map_or(0, |p| p.line()),
            reason: field_reason(&e, &headers),
        })?;
        f(&row);
        stats.rows += 1;
    }
}

/// A csv error in words, without the position (the caller gives the line).
fn csv_reason(e: &csv::Error) -> String {
    match e.kind() {
        csv::ErrorKind::UnequalLengths { expected_len, len, .. } => {
            format!("{len} fields, the header has {expected_len}")
        }
        csv::ErrorKind::Utf8 { err, .. } => format!("not UTF-8 text (field {})", err.field() + 1),
        csv::ErrorKind::Io(io) => io.to_string(),
        other => format!("{other:?}"),
    }
}

/// A field that did not parse, named by its column.
fn field_reason(e: &csv::Error, headers: &csv::StringRecord) -> String {
    match e.kind() {
        csv::ErrorKind::Deserialize { err, .. } => {
            let column = err
                .field()
                .and_then(|i| headers.get(i as usize))
                .map_or_else(|| "a column".to_string(), |c| format!("column `{c}`"));
            let what = match err.kind() {
                csv::DeserializeErrorKind::ParseFloat(_) => "is not a number".to_string(),
                other => other.to_string(),
            };
            format!("{column} {what}")
        }
        _ => csv_reason(e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::{CsvLog, CSV_HEADER};

    fn row_text(k: usize) -> String {
        (0..26).map(|c| format!("{}.25", k * 100 + c)).collect::<Vec<_>>().join(",")
    }

    fn read(text: &[u8]) -> (Result<ReadStats, LogReadError>, Vec<CsvRow>) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.csv");
        std::fs::write(&p, text).unwrap();
        let mut rows = Vec::new();
        let r = for_each_row(&p, |r| rows.push(*r));
        (r, rows)
    }

    #[test]
    fn every_column_is_read_by_its_name() {
        let (r, rows) = read(format!("{CSV_HEADER}\n{}\n{}\n", row_text(0), row_text(1)).as_bytes());
        assert_eq!(r.unwrap(), ReadStats { rows: 2, torn_tail: false });
        let r = &rows[1];
        assert_eq!(
            (r.t, r.x, r.psi, r.x_d, r.vx_b, r.psidot),
            (100.25, 101.25, 104.25, 105.25, 109.25, 112.25)
        );
        assert_eq!((r.u1, r.u4, r.xi1, r.xi8, r.e), (113.25, 116.25, 117.25, 124.25, 125.25));
        // Columns are found by name: another order, and an extra column, read the same.
        let mut names: Vec<&str> = CSV_HEADER.split(',').collect();
        let mut values: Vec<String> = row_text(1).split(',').map(str::to_string).collect();
        names.reverse();
        values.reverse();
        names.push("battery_v");
        values.push("12.5".into());
        let (r2, rows2) = read(format!("{}\n{}\n", names.join(","), values.join(",")).as_bytes());
        assert_eq!(r2.unwrap().rows, 1);
        assert_eq!(rows2[0], rows[1]);
    }

    #[test]
    fn what_the_writer_writes_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.csv");
        let written = LogRow {
            t: 2.5,
            pose: Vec4::new(1.0, -2.0, 3.5, 0.25),
            reference: Vec4::new(1.5, -2.5, 3.0, -0.5),
            vel_body: Vec4::new(0.125, 0.25, -0.375, 0.5),
            u: Vec4::new(-1.0, 0.75, 0.0, 0.5),
            xi: Xi::from([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]),
            e: 0.625,
            truth: None,
        };
        // A row with the simulator's truth, and one without (its cells empty).
        let with_truth = LogRow {
            t: 2.75,
            truth: Some(crate::log::truth::TruthRow {
                pose: Vec4::new(1.25, -2.125, 3.25, 0.375),
                e: 0.5,
            }),
            ..written
        };
        {
            let mut log = CsvLog::create(&p).unwrap();
            log.write(&written).unwrap();
            log.write(&with_truth).unwrap();
        }
        let mut back = Vec::new();
        for_each_row(&p, |r| back.push(LogRow::from(r))).unwrap();
        // Every value above is exact in the writer's 4 / 6 decimals.
        assert_eq!(back, vec![written, with_truth]);
    }

    #[test]
    fn a_missing_column_is_named() {
        let header = CSV_HEADER.replace(",xi3", "");
        let row: Vec<String> = (0..25).map(|c| c.to_string()).collect();
        let (r, rows) = read(format!("{header}\n{}\n", row.join(",")).as_bytes());
        let e = r.unwrap_err().to_string();
        assert!(e.contains("no column `xi3`") && e.contains("line 1"), "{e}");
        assert!(rows.is_empty());
        let (r, _) = read(b"");
        assert!(r.unwrap_err().to_string().contains("empty"));
        let (r, _) = read(b"a,b\n1,2\n");
        assert!(r.unwrap_err().to_string().contains("no column `t`"));
        let (r, _) = read(&[0xff, 0xfe, 0x00, b'\n']);
        assert!(r.unwrap_err().to_string().contains("not UTF-8"));
    }

    #[test]
    fn a_garbage_row_is_an_error_with_its_line_and_column() {
        let bad = row_text(1).replacen("105.25", "zz", 1);
        let (r, _) = read(format!("{CSV_HEADER}\n{}\n{bad}\n{}\n", row_text(0), row_text(2)).as_bytes());
        let e = r.unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("column `x_d` is not a number"), "{e}");
        let (r, _) = read(format!("{CSV_HEADER}\n{}\n1,2,3\n{}\n", row_text(0), row_text(2)).as_bytes());
        let e = r.unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("3 fields, the header has 26"), "{e}");
    }

    #[test]
    fn nan_and_infinities_read_as_such() {
        let row = row_text(0)
            .replacen("25.25", "NaN", 1)
            .replacen("0.25", "inf", 1)
            .replacen("3.25", "-inf", 1);
        let (r, rows) = read(format!("{CSV_HEADER}\n{row}\n").as_bytes());
        assert_eq!(r.unwrap().rows, 1);
        assert!(rows[0].e.is_nan());
        assert_eq!((rows[0].t, rows[0].z), (f64::INFINITY, f64::NEG_INFINITY));
        // The writer's own NaN reads back too.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.csv");
        {
            let mut log = CsvLog::create(&p).unwrap();
            let mut r = LogRow::from(&rows[0]);
            r.e = f64::NAN;
            r.t = 1.0;
            log.write(&r).unwrap();
        }
        let mut e = Vec::new();
        for_each_row(&p, |r| e.push(r.e)).unwrap();
        assert!(e.len() == 1 && e[0].is_nan(), "{e:?}");
    }

    #[test]
    fn a_torn_last_line_is_left_out_and_said() {
        let whole = row_text(0);
        // Still 26 fields: only the missing newline tells.
        let torn = &whole[..whole.len() - 1];
        let (r, rows) = read(format!("{CSV_HEADER}\n{whole}\n{whole}\n{torn}").as_bytes());
        assert_eq!(r.unwrap(), ReadStats { rows: 2, torn_tail: true });
        assert_eq!(rows.len(), 2);
        // Torn after three fields: the same.
        let (r, _) = read(format!("{CSV_HEADER}\n{whole}\n1,2,").as_bytes());
        assert_eq!(r.unwrap(), ReadStats { rows: 1, torn_tail: true });
        // A header alone, with or without its newline: no rows.
        let (r, _) = read(format!("{CSV_HEADER}\n").as_bytes());
        assert_eq!(r.unwrap().rows, 0);
        let (r, _) = read(CSV_HEADER.as_bytes());
        assert_eq!(r.unwrap(), ReadStats { rows: 0, torn_tail: false });
    }
}
