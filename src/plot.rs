//! Figures like the paper's, as self-contained SVG: |e(t)| of every case
//! (Fig. 3), xi_hat(t) (Fig. 4) and the XY path against the reference
//! (Fig. 5). Written by hand rather than through a plotting crate: line
//! charts are all we need, and SVG needs no fonts or system libraries.

use crate::log::{read_csv, LogRow, Summary};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}: no log.csv found (looked in the directory and one level down)")]
    NoLogs(PathBuf),
}

/// One line of a chart.
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub dashed: bool,
}

const COLORS: [&str; 9] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf", "#7f7f7f",
];
const W: f64 = 760.0;
const H: f64 = 460.0;
const LEFT: f64 = 70.0;
const RIGHT: f64 = 170.0;
const TOP: f64 = 40.0;
const BOTTOM: f64 = 55.0;

/// Keep at most `max` points, evenly spaced (plots of 12 600-row logs stay small).
fn thin(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    if points.len() <= max {
        return points.to_vec();
    }
    let step = points.len() as f64 / max as f64;
    let mut out: Vec<(f64, f64)> = (0..max).map(|i| points[(i as f64 * step) as usize]).collect();
    if let Some(last) = points.last() {
        out.push(*last);
    }
    out
}

fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / n as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(raw);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + 1e-9 * span && out.len() < 50 {
        out.push(if t.abs() < 1e-12 * step { 0.0 } else { t });
        t += step;
    }
    out
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// Render a line chart. With `equal_aspect`, x and y share one scale (paths).
pub fn line_chart(title: &str, xlabel: &str, ylabel: &str, series: &[Series], equal_aspect: bool) -> String {
    let pts = || {
        series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|(x, y)| x.is_finite() && y.is_finite())
    };
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in pts() {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 - x0 < 1e-9 {
        x1 = x0 + 1.0;
    }
    if y1 - y0 < 1e-9 {
        y0 -= 0.5;
        y1 += 0.5;
    }
    let pad = 0.04 * (y1 - y0);
    y0 -= pad;
    y1 += pad;
    let (pw, ph) = (W - LEFT - RIGHT, H - TOP - BOTTOM);
    if equal_aspect {
        let scale = ((x1 - x0) / pw).max((y1 - y0) / ph);
        let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
        (x0, x1) = (cx - 0.5 * scale * pw, cx + 0.5 * scale * pw);
        (y0, y1) = (cy - 0.5 * scale * ph, cy + 0.5 * scale * ph);
    }
    let sx = |x: f64| LEFT + (x - x0) / (x1 - x0) * pw;
    let sy = |y: f64| TOP + ph - (y - y0) / (y1 - y0) * ph;
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(svg, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        svg,
        r#"<text x="{}" y="22" text-anchor="middle" font-size="15">{}</text>"#,
        LEFT + pw / 2.0,
        escape(title)
    );
    for t in nice_ticks(x0, x1, 8) {
        let x = sx(t);
        let _ = writeln!(
            svg,
            r##"<line x1="{x:.1}" y1="{TOP}" x2="{x:.1}" y2="{:.1}" stroke="#e6e6e6"/>"##,
            TOP + ph
        );
        let _ = writeln!(
            svg,
            r#"<text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            TOP + ph + 16.0,
            fmt_tick(t)
        );
    }
    for t in nice_ticks(y0, y1, 6) {
        let y = sy(t);
        let _ = writeln!(
            svg,
            r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e6e6e6"/>"##,
            LEFT + pw
        );
        let _ = writeln!(
            svg,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
            LEFT - 6.0,
            y + 4.0,
            fmt_tick(t)
        );
    }
    let _ = writeln!(
        svg,
        r##"<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="none" stroke="#333"/>"##
    );
    let _ = writeln!(
        svg,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
        LEFT + pw / 2.0,
        H - 14.0,
        escape(xlabel)
    );
    let _ = writeln!(
        svg,
        r#"<text x="18" y="{:.1}" text-anchor="middle" transform="rotate(-90 18 {:.1})">{}</text>"#,
        TOP + ph / 2.0,
        TOP + ph / 2.0,
        escape(ylabel)
    );
    for (i, s) in series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let mut d = String::new();
        let mut pen_down = false;
        for &(x, y) in &thin(&s.points, 3000) {
            if !(x.is_finite() && y.is_finite()) {
                pen_down = false;
                continue;
            }
            let _ = write!(d, "{}{:.1},{:.1} ", if pen_down { "L" } else { "M" }, sx(x), sy(y));
            pen_down = true;
        }
        let dash = if s.dashed { r#" stroke-dasharray="6 4""# } else { "" };
        let _ = writeln!(svg, r#"<path d="{d}" fill="none" stroke="{color}" stroke-width="1.4"{dash}/>"#);
        let ly = TOP + 14.0 + 18.0 * i as f64;
        let lx = LEFT + pw + 12.0;
        let _ = writeln!(
            svg,
            r#"<line x1="{lx}" y1="{ly}" x2="{}" y2="{ly}" stroke="{color}" stroke-width="2"{dash}/>"#,
            lx + 22.0
        );
        let _ = writeln!(svg, r#"<text x="{}" y="{}">{}</text>"#, lx + 28.0, ly + 4.0, escape(&s.name));
    }
    svg.push_str("</svg>\n");
    svg
}

fn fmt_tick(t: f64) -> String {
    let s = format!("{t:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_string()
    } else {
        s.to_string()
    }
}

/// A run found on disk: its name, omega and case (from summary.json when
/// present) and its rows.
struct RunLog {
    name: String,
    case: String,
    omega: Option<f64>,
    rows: Vec<LogRow>,
}

fn find_runs(dir: &Path) -> Result<Vec<RunLog>, PlotError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| PlotError::Io { path, source }
    };
    let summary = Summary::read(&dir.join("summary.json")).ok();
    let meta = |name: &str| {
        summary
            .as_ref()
            .and_then(|s| s.runs.iter().find(|r| r.name == name).map(|r| (r.case.clone(), Some(r.omega))))
    };
    let mut runs = Vec::new();
    let direct = dir.join("log.csv");
    if direct.is_file() {
        let name = summary
            .as_ref()
            .and_then(|s| s.runs.first().map(|r| r.name.clone()))
            .unwrap_or_else(|| "flight".to_string());
        let (case, omega) = meta(&name).unwrap_or(("flight".to_string(), None));
        runs.push(RunLog {
            name,
            case,
            omega,
            rows: read_csv(&direct).map_err(io(&direct))?,
        });
    }
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    entries.sort();
    for sub in entries {
        let csv = sub.join("log.csv");
        if !csv.is_file() {
            continue;
        }
        let name = sub.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let (case, omega) = meta(&name).unwrap_or_else(|| (name.split('_').next().unwrap_or("run").to_string(), None));
        runs.push(RunLog {
            name,
            case,
            omega,
            rows: read_csv(&csv).map_err(io(&csv))?,
        });
    }
    if runs.is_empty() {
        return Err(PlotError::NoLogs(dir.to_path_buf()));
    }
    Ok(runs)
}

/// Render Fig. 3-5 style plots for the run directory `dir`; returns the files written.
pub fn render_run(dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let runs = find_runs(dir)?;
    // Group by omega (as text, so 0.25 and 0.250 do not split); unknown omega in one group.
    let mut groups: BTreeMap<String, Vec<&RunLog>> = BTreeMap::new();
    for r in &runs {
        let key = r.omega.map(|w| format!("w{w}")).unwrap_or_default();
        groups.entry(key).or_default().push(r);
    }
    let mut written = Vec::new();
    let mut write = |file: String, svg: String| -> Result<(), PlotError> {
        let path = dir.join(file);
        std::fs::write(&path, svg).map_err(|source| PlotError::Io {
            path: path.clone(),
            source,
        })?;
        written.push(path);
        Ok(())
    };
    for (key, group) in &groups {
        let suffix = if key.is_empty() { String::new() } else { format!("_{key}") };
        let label = if key.is_empty() {
            String::new()
        } else {
            format!(" (omega = {} rad/s)", &key[1..])
        };
        let errors: Vec<Series> = group
            .iter()
            .map(|r| Series {
                name: r.case.clone(),
                points: r.rows.iter().map(|x| (x.t, x.e)).collect(),
                dashed: false,
            })
            .collect();
        write(
            format!("fig3_error{suffix}.svg"),
            line_chart(&format!("Tracking error |e(t)|{label}"), "t [s]", "|e| [m, rad]", &errors, false),
        )?;

        if let Some(adaptive) = group.iter().find(|r| r.case == "adaptive" || r.case == "flight") {
            let xi: Vec<Series> = (0..8)
                .map(|j| Series {
                    name: format!("xi{}", j + 1),
                    points: adaptive.rows.iter().map(|x| (x.t, x.xi[j])).collect(),
                    dashed: false,
                })
                .collect();
            write(
                format!("fig4_xi{suffix}.svg"),
                line_chart(
                    &format!("Adapted parameters xi_hat(t), {}{label}", adaptive.name),
                    "t [s]",
                    "xi_hat",
                    &xi,
                    false,
                ),
            )?;
        }

        let mut paths = vec![Series {
            name: "reference".to_string(),
            points: group[0].rows.iter().map(|x| (x.reference[0], x.reference[1])).collect(),
            dashed: true,
        }];
        paths.extend(group.iter().map(|r| Series {
            name: r.case.clone(),
            points: r.rows.iter().map(|x| (x.pose[0], x.pose[1])).collect(),
            dashed: false,
        }));
        write(
            format!("fig5_xy{suffix}.svg"),
            line_chart(&format!("XY path{label}"), "x [m]", "y [m]", &paths, true),
        )?;
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chart_contains_every_series_and_survives_nan() {
        let s = vec![
            Series {
                name: "a<b".into(),
                points: vec![(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0)],
                dashed: false,
            },
            Series {
                name: "ref".into(),
                points: vec![(0.0, 0.0), (2.0, 2.0)],
                dashed: true,
            },
        ];
        let svg = line_chart("t", "x", "y", &s, true);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<path").count(), 2);
        assert!(svg.contains("a&lt;b"));
        assert!(!svg.contains("NaN"));
        let empty = line_chart("t", "x", "y", &[], false);
        assert!(empty.contains("</svg>"));
    }

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        let t = nice_ticks(0.0, 420.0, 8);
        assert_eq!(t.first(), Some(&0.0));
        assert!(t.iter().all(|v| (v / 50.0).fract().abs() < 1e-9), "{t:?}");
    }
}
