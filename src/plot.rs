//! Figures like the paper's, as self-contained SVG: |e(t)| of every case
//! (Fig. 3, on a linear or a log10 axis), xi_hat(t) (Fig. 4; and one panel
//! per parameter with the plant's true xi and an identified xi beside it,
//! `fig4_xi_panels*.svg`) and the XY path against the reference (Fig. 5).
//! Written by hand rather than through a plotting crate: line charts are
//! all we need, and SVG needs no fonts or system libraries.

use crate::log::{for_each_csv_row, LogRow, Summary};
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

/// How a chart draws its y axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum YScale {
    #[default]
    Linear,
    /// log10: values at or below zero are gaps; ticks at the decades.
    Log,
}

/// Which figures a run gets beyond the default ones.
#[derive(Debug, Clone, Copy, Default)]
pub struct PlotOptions {
    /// Fig. 3, |e(t)|, on a log10 axis (small errors late in a run show).
    pub log_error: bool,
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

/// Points a time series keeps in a figure: two per horizontal pixel of the
/// plot area, more than a line can show.
pub const SERIES_POINTS: usize = 1200;
/// Points an XY path keeps: paths fold over themselves (one loop per
/// period), so they get more.
pub const PATH_POINTS: usize = 3000;

/// Largest-triangle-three-buckets (Steinarsson, "Downsampling Time Series
/// for Visual Representation", 2013): keeps the first and last point and,
/// from each of `threshold - 2` equal buckets of the rest, the point that
/// spans the largest triangle with the point kept before it and the mean of
/// the next bucket, so peaks and turns survive where even spacing loses
/// them. Points must be finite (see [`decimate`] for series with gaps).
pub fn lttb(points: &[(f64, f64)], threshold: usize) -> Vec<(f64, f64)> {
    let n = points.len();
    if n <= threshold || n <= 2 {
        return points.to_vec();
    }
    if threshold < 3 {
        return vec![points[0], points[n - 1]];
    }
    let every = (n - 2) as f64 / (threshold - 2) as f64;
    let mut out = Vec::with_capacity(threshold);
    out.push(points[0]);
    let mut a = points[0];
    for i in 0..threshold - 2 {
        let start = (i as f64 * every) as usize + 1;
        let end = (((i + 1) as f64 * every) as usize + 1).min(n - 1);
        let next_end = (((i + 2) as f64 * every) as usize + 1).min(n);
        let next = &points[end..next_end];
        let (mut mx, mut my) = (0.0, 0.0);
        for &(x, y) in next {
            mx += x;
            my += y;
        }
        let k = next.len().max(1) as f64;
        let (mx, my) = (mx / k, my / k);
        let mut best = points[start];
        let mut best_area = -1.0;
        for &p in &points[start..end.max(start + 1)] {
            // Twice the triangle's area; the factor does not change the pick.
            let area = ((a.0 - mx) * (p.1 - a.1) - (a.0 - p.0) * (my - a.1)).abs();
            if area > best_area {
                best_area = area;
                best = p;
            }
        }
        out.push(best);
        a = best;
    }
    out.push(points[n - 1]);
    out
}

/// At most about `max` points of `points` for a chart: [`lttb`] on each
/// run of finite points, each run getting a share of `max` by its length;
/// a non-finite point between runs is kept as one `(NaN, NaN)` (the chart
/// lifts the pen there).
pub fn decimate(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    let finite = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let total = points.iter().filter(|p| finite(p)).count();
    if total <= max {
        return points.to_vec();
    }
    let mut out = Vec::with_capacity(max + 16);
    let mut first_run = true;
    for run in points.split(|p| !finite(p)).filter(|r| !r.is_empty()) {
        if !first_run {
            out.push((f64::NAN, f64::NAN));
        }
        first_run = false;
        let share = ((max as f64 * run.len() as f64 / total as f64).round() as usize).max(2);
        out.extend(lttb(run, share));
    }
    out
}

/// A point of a stream, with its position in it.
#[derive(Debug, Clone, Copy)]
struct Sample {
    seq: u64,
    x: f64,
    y: f64,
}

/// What a bucket of consecutive samples keeps: its first and last point
/// and its extremes on both axes (for a time series, min and max of y: the
/// M4 aggregation, which draws the same pixels as every sample would at
/// one bucket per pixel column), and where it first lost the signal.
#[derive(Debug, Clone, Copy)]
struct Bucket {
    first: Sample,
    last: Sample,
    min_x: Sample,
    max_x: Sample,
    min_y: Sample,
    max_y: Sample,
}

impl Bucket {
    fn of(s: Sample) -> Bucket {
        Bucket {
            first: s,
            last: s,
            min_x: s,
            max_x: s,
            min_y: s,
            max_y: s,
        }
    }

    #[inline]
    fn add(&mut self, s: Sample) {
        self.last = s;
        if s.x < self.min_x.x {
            self.min_x = s;
        }
        if s.x > self.max_x.x {
            self.max_x = s;
        }
        if s.y < self.min_y.y {
            self.min_y = s;
        }
        if s.y > self.max_y.y {
            self.max_y = s;
        }
    }

    /// `self` then `later`; ties keep the earlier point.
    fn merge(mut self, later: &Bucket) -> Bucket {
        self.last = later.last;
        if later.min_x.x < self.min_x.x {
            self.min_x = later.min_x;
        }
        if later.max_x.x > self.max_x.x {
            self.max_x = later.max_x;
        }
        if later.min_y.y < self.min_y.y {
            self.min_y = later.min_y;
        }
        if later.max_y.y > self.max_y.y {
            self.max_y = later.max_y;
        }
        self
    }
}

/// One slot of a [`Decimator`]: the bucket's points (none if every sample
/// was non-finite) and the first non-finite sample in it.
#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    points: Option<Bucket>,
    gap_at: Option<u64>,
}

impl Slot {
    fn merge(self, later: &Slot) -> Slot {
        Slot {
            points: match (self.points, later.points) {
                (Some(a), Some(b)) => Some(a.merge(&b)),
                (a, b) => a.or(b),
            },
            gap_at: self.gap_at.or(later.gap_at),
        }
    }
}

/// Slots a [`Decimator`] of a time series holds at most; when full,
/// neighbours merge in pairs and the bucket width doubles.
const SLOTS: usize = 1024;
/// Slots for an XY path: its kept points are LTTB's only candidates, and a
/// path folds over itself, so it needs narrower buckets to stay smooth.
const PATH_SLOTS: usize = 4096;

/// A series of any length reduced, as it streams past, to at most
/// [`SLOTS`] buckets of equal width, so what it holds is bounded whatever
/// the run's duration; [`Decimator::points`] then hands the survivors to
/// [`decimate`].
#[derive(Debug, Clone)]
pub struct Decimator {
    slots: Vec<Slot>,
    /// Most slots before a merge.
    max_slots: usize,
    open: Slot,
    /// Samples per slot.
    width: u64,
    in_open: u64,
    seq: u64,
}

impl Default for Decimator {
    fn default() -> Self {
        Decimator::new()
    }
}

impl Decimator {
    pub fn new() -> Decimator {
        Decimator::with_expected(0)
    }

    /// For a series of about `n` samples: buckets start wide enough that
    /// they never need merging (any `n` is fine; it only saves work).
    pub fn with_expected(n: u64) -> Decimator {
        Decimator::sized(n, SLOTS)
    }

    /// For an XY path of about `n` samples (more, narrower buckets).
    pub fn path_with_expected(n: u64) -> Decimator {
        Decimator::sized(n, PATH_SLOTS)
    }

    fn sized(n: u64, max_slots: usize) -> Decimator {
        let width = n.div_ceil(max_slots as u64 - 1).max(1);
        Decimator {
            max_slots,
            slots: Vec::with_capacity((n / width) as usize),
            open: Slot::default(),
            width,
            in_open: 0,
            seq: 0,
        }
    }

    /// Samples seen.
    pub fn len(&self) -> u64 {
        self.seq
    }

    pub fn is_empty(&self) -> bool {
        self.seq == 0
    }

    #[inline]
    pub fn push(&mut self, x: f64, y: f64) {
        let s = Sample { seq: self.seq, x, y };
        self.seq += 1;
        if x.is_finite() && y.is_finite() {
            match &mut self.open.points {
                Some(b) => b.add(s),
                None => self.open.points = Some(Bucket::of(s)),
            }
        } else if self.open.gap_at.is_none() {
            self.open.gap_at = Some(s.seq);
        }
        self.in_open += 1;
        if self.in_open == self.width {
            self.slots.push(std::mem::take(&mut self.open));
            self.in_open = 0;
            if self.slots.len() == self.max_slots {
                self.compact();
            }
        }
    }

    fn compact(&mut self) {
        let merged: Vec<Slot> = self
            .slots
            .chunks(2)
            .map(|p| if p.len() == 2 { p[0].merge(&p[1]) } else { p[0] })
            .collect();
        self.slots = merged;
        self.width *= 2;
    }

    /// The kept points in stream order, gaps as `(NaN, NaN)`, decimated to
    /// at most about `max`.
    pub fn points(&self, max: usize) -> Vec<(f64, f64)> {
        let mut out: Vec<(f64, f64)> = Vec::with_capacity(6 * (self.slots.len() + 1));
        let mut kept: Vec<Sample> = Vec::with_capacity(7);
        for slot in self.slots.iter().chain(std::iter::once(&self.open)) {
            kept.clear();
            if let Some(b) = slot.points {
                kept.extend([b.first, b.min_x, b.max_x, b.min_y, b.max_y, b.last]);
            }
            if let Some(at) = slot.gap_at {
                kept.push(Sample {
                    seq: at,
                    x: f64::NAN,
                    y: f64::NAN,
                });
            }
            kept.sort_by_key(|s| s.seq);
            kept.dedup_by_key(|s| s.seq);
            for s in &kept {
                let gap = !(s.x.is_finite() && s.y.is_finite());
                // One pen lift per gap.
                if gap && out.last().is_some_and(|p| !p.0.is_finite()) {
                    continue;
                }
                out.push((s.x, s.y));
            }
        }
        decimate(&out, max)
    }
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
    chart(title, xlabel, ylabel, series, equal_aspect, YScale::Linear)
}

/// `10^k` as a tick label: plain where short (0.001, 100), else 1e-5.
fn fmt_decade(k: f64) -> String {
    let k = k.round() as i32;
    if (-4..=5).contains(&k) {
        fmt_tick(10f64.powi(k)).trim_end_matches('.').to_string()
    } else {
        format!("1e{k}")
    }
}

/// Render a line chart with the y axis on `y_scale`.
pub fn chart(title: &str, xlabel: &str, ylabel: &str, series: &[Series], equal_aspect: bool, y_scale: YScale) -> String {
    let logged: Vec<Series>;
    let series = match y_scale {
        YScale::Linear => series,
        YScale::Log => {
            logged = series
                .iter()
                .map(|s| Series {
                    name: s.name.clone(),
                    points: s
                        .points
                        .iter()
                        .map(|&(x, y)| (x, if y > 0.0 && y.is_finite() { y.log10() } else { f64::NAN }))
                        .collect(),
                    dashed: s.dashed,
                })
                .collect();
            &logged
        }
    };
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
    let y_ticks = match y_scale {
        YScale::Linear => nice_ticks(y0, y1, 6),
        YScale::Log => {
            // The decades, thinned to at most 8; minor lines at 2..9 of each.
            let (lo, hi) = (y0.ceil() as i64, y1.floor() as i64);
            let every = ((hi - lo) / 8 + 1).max(1);
            for k in (y0.floor() as i64)..=(hi.max(lo)) {
                for m in 2..10 {
                    let v = k as f64 + (m as f64).log10();
                    if (y0..=y1).contains(&v) {
                        let _ = writeln!(
                            svg,
                            r##"<line x1="{LEFT}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#f3f3f3"/>"##,
                            sy(v),
                            LEFT + pw,
                            sy(v)
                        );
                    }
                }
            }
            let decades: Vec<f64> = (lo..=hi).filter(|k| (k - lo) % every == 0).map(|k| k as f64).collect();
            if decades.len() >= 2 {
                decades
            } else {
                nice_ticks(y0, y1, 4)
            }
        }
    };
    for t in y_ticks {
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
            match y_scale {
                YScale::Linear => fmt_tick(t),
                YScale::Log if (t - t.round()).abs() < 1e-9 => fmt_decade(t),
                YScale::Log => fmt_tick(10f64.powf(t)),
            }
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
        let mut d: Vec<u8> = Vec::new();
        let mut pen_down = false;
        for &(x, y) in &decimate(&s.points, PATH_POINTS) {
            if !(x.is_finite() && y.is_finite()) {
                pen_down = false;
                continue;
            }
            d.push(if pen_down { b'L' } else { b'M' });
            push_coordinate(&mut d, sx(x));
            d.push(b',');
            push_coordinate(&mut d, sy(y));
            d.push(b' ');
            pen_down = true;
        }
        let d = String::from_utf8_lossy(&d);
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

/// An SVG coordinate to 0.1 px (what `{:.1}` prints, without its cost).
fn push_coordinate(out: &mut Vec<u8>, v: f64) {
    if crate::log::fixed::fits_fast(v) {
        let mut buf = [0u8; crate::log::fixed::FAST_FIELD_MAX];
        let end = crate::log::fixed::write_fast::<1>(&mut buf, 0, v);
        out.extend_from_slice(&buf[..end]);
    } else {
        crate::log::fixed::push_fixed(out, v, 1);
    }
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

/// One panel per parameter, two columns: xi_hat_j(t) with the plant's true
/// xi_j and an identified xi_j beside it as dashed lines, each on its own
/// scale (the eight span two decades).
pub fn xi_panels(title: &str, xi_hat: &[Vec<(f64, f64)>], xi_true: Option<&[f64; 8]>, xi_identified: Option<&[f64; 8]>) -> String {
    const COLS: usize = 2;
    let rows = xi_hat.len().div_ceil(COLS);
    let (width, height) = (COLS as f64 * W, 40.0 + rows as f64 * H);
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(svg, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        svg,
        r#"<text x="{}" y="26" text-anchor="middle" font-size="18">{}</text>"#,
        width / 2.0,
        escape(title)
    );
    for (j, hat) in xi_hat.iter().enumerate() {
        let finite_t = || hat.iter().map(|p| p.0).filter(|t| t.is_finite());
        let (t0, t1) = (
            finite_t().fold(f64::INFINITY, f64::min),
            finite_t().fold(f64::NEG_INFINITY, f64::max),
        );
        let constant = |name: &str, v: f64| Series {
            name: format!("{name} {}", fmt_tick(v)),
            points: if t0 <= t1 { vec![(t0, v), (t1, v)] } else { Vec::new() },
            dashed: true,
        };
        let mut series = vec![Series {
            name: format!("xi{}_hat", j + 1),
            points: hat.clone(),
            dashed: false,
        }];
        series.extend(xi_true.map(|x| constant("true", x[j])));
        series.extend(xi_identified.map(|x| constant("identified", x[j])));
        let panel = line_chart(&format!("xi{}", j + 1), "t [s]", &format!("xi{}", j + 1), &series, false);
        let (x, y) = ((j % COLS) as f64 * W, 40.0 + (j / COLS) as f64 * H);
        svg.push_str(&panel.replacen(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" ",
            &format!("<svg x=\"{x}\" y=\"{y}\" "),
            1,
        ));
    }
    svg.push_str("</svg>\n");
    svg
}

/// The figures' series of one run, decimated as its rows stream past (from
/// a simulation or from a `log.csv`), in memory that does not grow with the
/// run's duration.
#[derive(Debug, Clone)]
pub struct RunTraces {
    pub name: String,
    pub case: String,
    pub omega: Option<f64>,
    error: Decimator,
    /// None when the run's figures do not show them (see [`RunTraces::without_xi`]).
    xi: Option<Box<[Decimator; 8]>>,
    path: Decimator,
    reference: Option<Decimator>,
    /// The plant's true xi (summary.json), drawn beside xi_hat.
    pub xi_true: Option<[f64; 8]>,
    /// An identified xi (identified.json beside the log), drawn beside xi_hat.
    pub xi_identified: Option<[f64; 8]>,
}

impl RunTraces {
    pub fn new(name: String, case: String, omega: Option<f64>) -> RunTraces {
        RunTraces::with_expected_rows(name, case, omega, 0)
    }

    /// For a run of about `rows` rows (see [`Decimator::with_expected`]).
    pub fn with_expected_rows(name: String, case: String, omega: Option<f64>, rows: u64) -> RunTraces {
        let d = Decimator::with_expected(rows);
        let path = Decimator::path_with_expected(rows);
        RunTraces {
            name,
            case,
            omega,
            error: d.clone(),
            xi: Some(Box::new(std::array::from_fn(|_| d.clone()))),
            path: path.clone(),
            reference: Some(path),
            xi_true: None,
            xi_identified: None,
        }
    }

    /// Skip xi_hat(t): Fig. 4 shows it for the adaptive run (or a flight) only.
    pub fn without_xi(mut self) -> RunTraces {
        self.xi = None;
        self
    }

    /// Skip the reference path: Fig. 5 draws it from one run per omega.
    pub fn without_reference(mut self) -> RunTraces {
        self.reference = None;
        self
    }

    /// Whether Fig. 4 takes xi_hat(t) from a run of this case.
    pub fn shows_xi(case: &str) -> bool {
        case == "adaptive" || case == "flight"
    }

    #[inline]
    pub fn push(&mut self, r: &LogRow) {
        self.error.push(r.t, r.e);
        if let Some(xi) = &mut self.xi {
            for (d, v) in xi.iter_mut().zip(r.xi.iter()) {
                d.push(r.t, *v);
            }
        }
        self.path.push(r.pose[0], r.pose[1]);
        if let Some(reference) = &mut self.reference {
            reference.push(r.reference[0], r.reference[1]);
        }
    }

    /// Rows seen.
    pub fn len(&self) -> u64 {
        self.error.len()
    }

    pub fn is_empty(&self) -> bool {
        self.error.is_empty()
    }
}

impl crate::sim::RowSink for RunTraces {
    #[inline]
    fn push(&mut self, row: &LogRow) {
        RunTraces::push(self, row);
    }
}

fn find_runs(dir: &Path) -> Result<Vec<RunTraces>, PlotError> {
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
    let read = |name: String, case: String, omega: Option<f64>, csv: &Path| -> Result<RunTraces, PlotError> {
        let mut traces = RunTraces::new(name, case, omega);
        traces.xi_true = summary
            .as_ref()
            .and_then(|s| s.runs.iter().find(|r| r.name == traces.name).and_then(|r| r.xi_true));
        traces.xi_identified = csv.parent().and_then(|d| read_identified(&d.join("identified.json")));
        for_each_csv_row(csv, |r| traces.push(r)).map_err(io(csv))?;
        Ok(traces)
    };
    let mut runs = Vec::new();
    let direct = dir.join("log.csv");
    if direct.is_file() {
        let name = summary
            .as_ref()
            .and_then(|s| s.runs.first().map(|r| r.name.clone()))
            .unwrap_or_else(|| "flight".to_string());
        let (case, omega) = meta(&name).unwrap_or(("flight".to_string(), None));
        runs.push(read(name, case, omega, &direct)?);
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
        runs.push(read(name, case, omega, &csv)?);
    }
    if runs.is_empty() {
        return Err(PlotError::NoLogs(dir.to_path_buf()));
    }
    Ok(runs)
}

/// `xi` of an `identified.json` (identify's output), when present and whole.
fn read_identified(path: &Path) -> Option<[f64; 8]> {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    let xi: Vec<f64> = v.get("xi")?.as_array()?.iter().filter_map(|x| x.as_f64()).collect();
    <[f64; 8]>::try_from(xi).ok()
}

/// Render Fig. 3-5 style plots for the run directory `dir` from its
/// `log.csv` files; returns the files written.
pub fn render_run(dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    render_run_with(dir, PlotOptions::default())
}

/// [`render_run`] with options.
pub fn render_run_with(dir: &Path, opts: PlotOptions) -> Result<Vec<PathBuf>, PlotError> {
    let runs = find_runs(dir)?;
    render_traces_with(dir, &runs, opts)
}

/// Render Fig. 3-5 style plots of `runs` into `dir`; returns the files written.
pub fn render_traces(dir: &Path, runs: &[RunTraces]) -> Result<Vec<PathBuf>, PlotError> {
    render_traces_with(dir, runs, PlotOptions::default())
}

/// [`render_traces`] with options.
pub fn render_traces_with(dir: &Path, runs: &[RunTraces], opts: PlotOptions) -> Result<Vec<PathBuf>, PlotError> {
    // Group by omega (as text, so 0.25 and 0.250 do not split); unknown omega in one group.
    let mut groups: BTreeMap<String, Vec<&RunTraces>> = BTreeMap::new();
    for r in runs {
        let key = r.omega.map(|w| format!("w{w}")).unwrap_or_default();
        groups.entry(key).or_default().push(r);
    }
    let groups: Vec<(String, Vec<&RunTraces>)> = groups.into_iter().collect();
    // Groups are independent: render them over the cores; collected in
    // group order, so the file list is the same at any core count.
    use rayon::prelude::*;
    let results: Vec<Result<Vec<PathBuf>, PlotError>> = groups.par_iter().map(|(key, group)| render_group(dir, key, group, opts)).collect();
    let mut written = Vec::new();
    for r in results {
        written.extend(r?);
    }
    Ok(written)
}

/// Fig. 3-5 of one omega group (`key` = "w1", or "" when omega is unknown).
fn render_group(dir: &Path, key: &str, group: &[&RunTraces], opts: PlotOptions) -> Result<Vec<PathBuf>, PlotError> {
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
            points: r.error.points(SERIES_POINTS),
            dashed: false,
        })
        .collect();
    let (scale, scale_label) = if opts.log_error {
        (YScale::Log, ", log scale")
    } else {
        (YScale::Linear, "")
    };
    write(
        format!("fig3_error{suffix}.svg"),
        chart(
            &format!("Tracking error |e(t)|{label}{scale_label}"),
            "t [s]",
            "|e| [m, rad]",
            &errors,
            false,
            scale,
        ),
    )?;

    if let Some((adaptive, xi)) = group
        .iter()
        .filter(|r| RunTraces::shows_xi(&r.case))
        .find_map(|r| r.xi.as_ref().map(|xi| (r, xi)))
    {
        let xi_points: Vec<Vec<(f64, f64)>> = xi.iter().map(|d| d.points(SERIES_POINTS)).collect();
        let truth = adaptive.xi_true.or_else(|| group.iter().find_map(|r| r.xi_true));
        write(
            format!("fig4_xi_panels{suffix}.svg"),
            xi_panels(
                &format!("xi_hat(t) beside the true and identified xi, {}{label}", adaptive.name),
                &xi_points,
                truth.as_ref(),
                adaptive.xi_identified.as_ref(),
            ),
        )?;
        let xi: Vec<Series> = xi_points
            .into_iter()
            .enumerate()
            .map(|(j, points)| Series {
                name: format!("xi{}", j + 1),
                points,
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

    let mut paths: Vec<Series> = group
        .iter()
        .find_map(|r| r.reference.as_ref())
        .map(|reference| Series {
            name: "reference".to_string(),
            points: reference.points(PATH_POINTS),
            dashed: true,
        })
        .into_iter()
        .collect();
    paths.extend(group.iter().map(|r| Series {
        name: r.case.clone(),
        points: r.path.points(PATH_POINTS),
        dashed: false,
    }));
    write(
        format!("fig5_xy{suffix}.svg"),
        line_chart(&format!("XY path{label}"), "x [m]", "y [m]", &paths, true),
    )?;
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
    fn a_log_axis_labels_the_decades_and_leaves_gaps_for_non_positive_values() {
        let s = vec![Series {
            name: "|e|".into(),
            points: vec![(0.0, 2.0), (1.0, 0.0), (2.0, 0.004), (3.0, -1.0), (4.0, 0.05), (5.0, f64::INFINITY)],
            dashed: false,
        }];
        let svg = chart("e", "t", "|e|", &s, false, YScale::Log);
        for label in [">0.01<", ">0.1<", ">1<"] {
            assert!(svg.contains(label), "{label} missing:\n{svg}");
        }
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
        // Three finite positive points, each alone between gaps: three pen-downs.
        let path = svg.lines().find(|l| l.starts_with("<path")).unwrap();
        assert_eq!(path.matches('M').count(), 3, "{path}");
        assert_eq!(path.matches('L').count(), 0, "{path}");
        assert_eq!(fmt_decade(-3.0), "0.001");
        assert_eq!(fmt_decade(2.0), "100");
        assert_eq!(fmt_decade(-7.0), "1e-7");
        // The linear chart of the same data is what line_chart draws.
        assert_eq!(
            chart("e", "t", "|e|", &s, false, YScale::Linear),
            line_chart("e", "t", "|e|", &s, false)
        );
    }

    #[test]
    fn xi_panels_draw_each_estimate_beside_the_true_and_identified_value() {
        let hat: Vec<Vec<(f64, f64)>> = (0..8).map(|j| vec![(0.0, 1.0), (10.0, 0.1 * (j + 1) as f64)]).collect();
        let truth = [0.15, 0.15, 0.2, 0.142857, 0.333333, 0.333333, 0.666667, 0.571429];
        let ident = [0.16; 8];
        let svg = xi_panels("xi", &hat, Some(&truth), Some(&ident));
        assert_eq!(svg.matches("<svg").count(), 9, "one outer and eight panels");
        assert_eq!(svg.matches("<path").count(), 24, "xi_hat, true and identified in each");
        assert!(svg.contains("true 0.667") && svg.contains("identified 0.16"));
        assert_eq!(svg.matches("stroke-dasharray").count(), 2 * 2 * 8, "dashed line and legend swatch");
        let bare = xi_panels("xi", &hat, None, None);
        assert_eq!(bare.matches("<path").count(), 8);
    }

    #[test]
    fn a_run_directory_gets_its_true_and_identified_xi_drawn() {
        let dir = tempfile::tempdir().unwrap();
        let mut csv = crate::log::CsvLog::create(&dir.path().join("log.csv")).unwrap();
        for k in 0..300 {
            let t = k as f64 / 30.0;
            csv.write(&LogRow {
                t,
                pose: crate::core::frames::Vec4::new(t.cos(), t.sin(), 1.0, 0.0),
                reference: crate::core::frames::Vec4::new(t.cos(), t.sin(), 1.0, 0.0),
                vel_body: crate::core::frames::Vec4::zeros(),
                u: crate::core::frames::Vec4::zeros(),
                xi: crate::core::model::Xi::repeat(1.0 - 0.002 * k as f64),
                e: 0.5 * (-t).exp(),
            })
            .unwrap();
        }
        csv.flush().unwrap();
        let mut run = crate::log::RunSummary::new("flight1".into(), "flight", 1.0, 10.0, 30.0, Default::default(), [0.4; 8]);
        run.xi_true = Some([0.25; 8]);
        Summary { runs: vec![run] }.write(&dir.path().join("summary.json")).unwrap();
        std::fs::write(dir.path().join("identified.json"), r#"{"xi":[0.3,0.3,0.3,0.3,0.3,0.3,0.3,0.3]}"#).unwrap();
        let files = render_run_with(dir.path(), PlotOptions { log_error: true }).unwrap();
        let names: Vec<String> = files
            .iter()
            .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert!(names.contains(&"fig4_xi_panels_w1.svg".to_string()), "{names:?}");
        let panels = std::fs::read_to_string(dir.path().join("fig4_xi_panels_w1.svg")).unwrap();
        assert!(panels.contains("true 0.25") && panels.contains("identified 0.3"));
        let fig3 = std::fs::read_to_string(dir.path().join("fig3_error_w1.svg")).unwrap();
        assert!(fig3.contains("log scale") && fig3.contains(">0.01<"), "the log-scale |e(t)|");
    }

    #[test]
    fn lttb_picks_the_largest_triangles() {
        // Worked by hand: every = 2; bucket 1 = {(1,1), (2,0)} against the
        // mean (3.5, 2.5) of the next: areas 1 and 5 -> (2,0); bucket 2 =
        // {(3,5), (4,0)} against (5,0): areas 15 and 0 -> (3,5).
        let p = [(0.0, 0.0), (1.0, 1.0), (2.0, 0.0), (3.0, 5.0), (4.0, 0.0), (5.0, 0.0)];
        assert_eq!(lttb(&p, 4), vec![(0.0, 0.0), (2.0, 0.0), (3.0, 5.0), (5.0, 0.0)]);
        assert_eq!(lttb(&p, 6), p.to_vec());
        assert_eq!(lttb(&p, 100), p.to_vec());
        assert_eq!(lttb(&p, 2), vec![(0.0, 0.0), (5.0, 0.0)]);
        assert!(lttb(&[], 10).is_empty());
    }

    #[test]
    fn lttb_keeps_a_spike_that_even_spacing_drops() {
        let mut p: Vec<(f64, f64)> = (0..10_000).map(|k| (k as f64, (k as f64 * 0.01).sin())).collect();
        p[4567].1 = 10.0;
        let kept = lttb(&p, 200);
        assert_eq!(kept.len(), 200);
        assert_eq!(kept.first(), p.first());
        assert_eq!(kept.last(), p.last());
        assert!(kept.windows(2).all(|w| w[0].0 < w[1].0), "in order, no repeats");
        assert!(kept.iter().all(|k| p[k.0 as usize] == *k), "only input points");
        assert!(kept.contains(&(4567.0, 10.0)), "the spike survives");
        // Evenly spaced picks (what the figures used before) miss it.
        assert!(!(0..200).any(|i| i * 50 == 4567));
    }

    #[test]
    fn decimate_lifts_the_pen_once_per_gap() {
        let mut p: Vec<(f64, f64)> = (0..5000).map(|k| (k as f64, (k % 7) as f64)).collect();
        for q in &mut p[2000..2010] {
            q.1 = f64::NAN;
        }
        let d = decimate(&p, 500);
        assert_eq!(d.iter().filter(|q| q.1.is_nan()).count(), 1);
        assert!(d.len() <= 520, "{}", d.len());
        let gap = d.iter().position(|q| q.1.is_nan()).unwrap();
        assert_eq!(d[gap - 1], p[1999]);
        assert_eq!(d[gap + 1], p[2010]);
        assert_eq!(decimate(&p[..100], 500), p[..100].to_vec());
    }

    #[test]
    fn streaming_decimator_is_bounded_and_keeps_what_a_figure_shows() {
        // Short series pass through untouched.
        let mut short = Decimator::new();
        let pts: Vec<(f64, f64)> = (0..500).map(|k| (k as f64, (k as f64).sqrt())).collect();
        for &(x, y) in &pts {
            short.push(x, y);
        }
        assert_eq!(short.points(SERIES_POINTS), pts);

        // A day at 30 Hz: bounded slots; first, last, extremes kept; in order.
        let n = 86_400 * 30;
        let mut d = Decimator::new();
        for k in 0..n {
            let t = k as f64 / 30.0;
            let y = match k {
                1_000_003 => 7.5,
                2_000_011 => -7.5,
                _ => (t * 0.3).sin(),
            };
            d.push(t, if (1_500_000..1_500_100).contains(&k) { f64::NAN } else { y });
        }
        assert_eq!(d.len(), n);
        assert!(d.slots.len() < SLOTS, "{} slots", d.slots.len());
        // Sized from the start, the buckets never merge and keep as much.
        let mut sized = Decimator::with_expected(n);
        for k in 0..n {
            sized.push(k as f64, if k == 1_000_003 { 7.5 } else { 0.0 });
        }
        assert_eq!(sized.width, n.div_ceil(SLOTS as u64 - 1), "never merged");
        assert_eq!(sized.slots.len() as u64, n / sized.width);
        assert!(sized.points(SERIES_POINTS).contains(&(1_000_003.0, 7.5)));
        let out = d.points(SERIES_POINTS);
        assert!(out.len() <= SERIES_POINTS + 8, "{}", out.len());
        assert_eq!(out.first(), Some(&(0.0, 0.0)));
        assert_eq!(out.last().map(|p| p.0), Some((n - 1) as f64 / 30.0));
        assert!(out.contains(&(1_000_003.0 / 30.0, 7.5)), "the maximum survives");
        assert!(out.contains(&(2_000_011.0 / 30.0, -7.5)), "the minimum survives");
        assert_eq!(out.iter().filter(|p| p.1.is_nan()).count(), 1, "one pen lift for the gap");
        let finite: Vec<f64> = out.iter().filter(|p| p.0.is_finite()).map(|p| p.0).collect();
        assert!(finite.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        let t = nice_ticks(0.0, 420.0, 8);
        assert_eq!(t.first(), Some(&0.0));
        assert!(t.iter().all(|v| (v / 50.0).fract().abs() < 1e-9), "{t:?}");
    }
}
