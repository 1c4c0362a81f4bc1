//! The markdown table of a firmware campaign's merged rows: one row per
//! vehicle and case, the repeats' median (and range), grouped by
//! firmware, with the ratios that answer issue 30's question: adaptive
//! against the feed-forward baseline on the same vehicle, and against the
//! firmware's nominal vehicle.

use super::firmware::FlightRow;
use std::fmt::Write as _;

/// The median of `v` (finite values only; none when there are none).
fn median(v: &[f64]) -> Option<f64> {
    let mut v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 })
}

/// The median of `v` at `digits` decimals, with the range when more than
/// one value; `-` without any.
fn stat(v: &[f64], digits: usize) -> String {
    let finite: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    let Some(m) = median(&finite) else {
        return "-".into();
    };
    if finite.len() < 2 {
        return format!("{m:.digits$}");
    }
    let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    format!("{m:.digits$} ({lo:.digits$}-{hi:.digits$})")
}

/// The rows of one vehicle and case.
struct Cell<'a> {
    vehicle: &'a str,
    firmware: &'a str,
    nominal: bool,
    case: &'a str,
    rows: Vec<&'a FlightRow>,
}

impl Cell<'_> {
    /// A figure of the completed flights.
    fn values(&self, f: impl Fn(&FlightRow) -> Option<f64>) -> Vec<f64> {
        self.rows.iter().filter(|r| r.completed).filter_map(|r| f(r)).collect()
    }

    fn e_rms(&self) -> Option<f64> {
        median(&self.values(|r| r.e_rms))
    }
}

/// The cells in the table's order: firmware, then vehicles and cases in
/// the order the campaign lists them (their first run).
fn cells(rows: &[FlightRow]) -> Vec<Cell<'_>> {
    let mut sorted: Vec<&FlightRow> = rows.iter().collect();
    sorted.sort_by_key(|r| r.run);
    let mut cells: Vec<Cell> = Vec::new();
    for r in sorted {
        match cells.iter_mut().find(|c| c.vehicle == r.vehicle && c.case == r.case) {
            Some(c) => c.rows.push(r),
            None => cells.push(Cell {
                vehicle: &r.vehicle,
                firmware: &r.firmware,
                nominal: r.nominal,
                case: &r.case,
                rows: vec![r],
            }),
        }
    }
    let firmware_order: Vec<&str> = cells.iter().map(|c| c.firmware).fold(Vec::new(), |mut v, f| {
        if !v.contains(&f) {
            v.push(f);
        }
        v
    });
    // A stable sort: within a firmware the campaign's order stays.
    cells.sort_by_key(|c| firmware_order.iter().position(|f| *f == c.firmware));
    cells
}

fn ratio(a: Option<f64>, b: Option<f64>) -> String {
    match (a, b) {
        (Some(a), Some(b)) if b > 0.0 => format!("{:.2}", a / b),
        _ => "-".into(),
    }
}

/// The table (markdown) of `rows`: a heading per firmware and a line per
/// vehicle and case.
pub fn markdown(rows: &[FlightRow]) -> String {
    let cells = cells(rows);
    let adaptive_of = |vehicle: &str| {
        cells
            .iter()
            .find(|c| c.vehicle == vehicle && c.case == "adaptive")
            .and_then(Cell::e_rms)
    };
    let feedforward_of = |vehicle: &str| {
        cells
            .iter()
            .find(|c| c.vehicle == vehicle && c.case == "feedforward")
            .and_then(Cell::e_rms)
    };
    let nominal_of = |firmware: &str| cells.iter().find(|c| c.firmware == firmware && c.nominal).map(|c| c.vehicle);
    let mut out = String::new();
    let mut current = "";
    for c in &cells {
        if c.firmware != current {
            current = c.firmware;
            let _ = write!(
                out,
                "{}{current}:\n\n\
                 | vehicle | case | flown | e rms whole / last 30 s (m) | max (m) | yaw rms (rad) | against the truth, whole / last 30 s (m) | estimate off the truth, rms horizontal / vertical (m) | estimator resets | failsafes | adaptive / feedforward | adaptive / nominal |\n\
                 | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
                if out.is_empty() { "" } else { "\n" }
            );
        }
        let completed = c.rows.iter().filter(|r| r.completed).count();
        let failsafes: Vec<&str> = c.rows.iter().map(|r| r.failsafes.as_str()).filter(|f| !f.is_empty()).collect();
        let (to_ff, to_nominal) = if c.case == "adaptive" {
            let nominal = nominal_of(c.firmware).and_then(adaptive_of);
            (ratio(c.e_rms(), feedforward_of(c.vehicle)), ratio(c.e_rms(), nominal))
        } else {
            ("-".into(), "-".into())
        };
        let _ = writeln!(
            out,
            "| {}{} | {} | {completed} / {} | {} / {} | {} | {} | {} / {} | {} / {} | {} | {} | {to_ff} | {to_nominal} |",
            c.vehicle,
            if c.nominal { " (nominal)" } else { "" },
            c.case,
            c.rows.len(),
            stat(&c.values(|r| r.e_rms), 3),
            stat(&c.values(|r| r.e_rms_last30), 3),
            stat(&c.values(|r| r.e_max), 2),
            stat(&c.values(|r| r.yaw_rms), 3),
            stat(&c.values(|r| r.truth_rms), 3),
            stat(&c.values(|r| r.truth_rms_last30), 3),
            stat(&c.values(|r| r.drift_rms_h), 3),
            stat(&c.values(|r| r.drift_rms_v), 3),
            stat(&c.values(|r| r.estimator_resets.map(|n| n as f64)), 0),
            if failsafes.is_empty() {
                "-".to_string()
            } else {
                // A `|` of a failsafe's text would end the cell.
                failsafes.join("; ").replace('|', "/")
            },
        );
    }
    let failed: Vec<&FlightRow> = rows.iter().filter(|r| !r.completed).collect();
    if !failed.is_empty() {
        out.push_str("\nFlights that did not complete (their figures are left out above):\n\n");
        for r in failed {
            let _ = writeln!(
                out,
                "- run {} ({} {} repeat {}): {} ({})",
                r.run, r.vehicle, r.case, r.repeat, r.reason, r.run_dir
            );
        }
    }
    out
}
