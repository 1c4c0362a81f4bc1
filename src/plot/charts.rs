//! The SVG line charts the figures are drawn with: one chart with a
//! linear or log10 y axis, and the panel grid of xi_hat(t).

use super::decimate::{decimate, PATH_POINTS};
use std::fmt::Write as _;

/// How a chart draws its y axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum YScale {
    #[default]
    Linear,
    /// log10: values at or below zero are gaps; ticks at the decades.
    Log,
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
            logged = series.iter().map(log10_series).collect();
            &logged
        }
    };
    let area = Area::fit(series, equal_aspect);
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(svg, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        svg,
        r#"<text x="{}" y="22" text-anchor="middle" font-size="15">{}</text>"#,
        LEFT + area.pw / 2.0,
        escape(title)
    );
    area.draw_x_grid(&mut svg);
    area.draw_y_grid(&mut svg, y_scale);
    area.draw_frame(&mut svg, xlabel, ylabel);
    for (i, s) in series.iter().enumerate() {
        area.draw_series(&mut svg, i, s);
    }
    svg.push_str("</svg>\n");
    svg
}

/// `s` with each y as its log10 (a gap where it is not positive).
fn log10_series(s: &Series) -> Series {
    Series {
        name: s.name.clone(),
        points: s
            .points
            .iter()
            .map(|&(x, y)| (x, if y > 0.0 && y.is_finite() { y.log10() } else { f64::NAN }))
            .collect(),
        dashed: s.dashed,
    }
}

/// The plotting area: the data range it shows and its size in pixels.
struct Area {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    pw: f64,
    ph: f64,
}

impl Area {
    /// The range of every finite point, padded; with `equal_aspect`, one
    /// scale for x and y.
    fn fit(series: &[Series], equal_aspect: bool) -> Area {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for &(x, y) in series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|(x, y)| x.is_finite() && y.is_finite())
        {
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
        Area { x0, x1, y0, y1, pw, ph }
    }

    fn sx(&self, x: f64) -> f64 {
        LEFT + (x - self.x0) / (self.x1 - self.x0) * self.pw
    }

    fn sy(&self, y: f64) -> f64 {
        TOP + self.ph - (y - self.y0) / (self.y1 - self.y0) * self.ph
    }

    fn draw_x_grid(&self, svg: &mut String) {
        for t in nice_ticks(self.x0, self.x1, 8) {
            let x = self.sx(t);
            let _ = writeln!(
                svg,
                r##"<line x1="{x:.1}" y1="{TOP}" x2="{x:.1}" y2="{:.1}" stroke="#e6e6e6"/>"##,
                TOP + self.ph
            );
            let _ = writeln!(
                svg,
                r#"<text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                TOP + self.ph + 16.0,
                fmt_tick(t)
            );
        }
    }

    /// The y ticks: round values, or the decades of a log axis (thinned
    /// to at most 8, minor lines at 2..9 of each).
    fn y_ticks(&self, svg: &mut String, y_scale: YScale) -> Vec<f64> {
        let (y0, y1) = (self.y0, self.y1);
        match y_scale {
            YScale::Linear => nice_ticks(y0, y1, 6),
            YScale::Log => {
                let (lo, hi) = (y0.ceil() as i64, y1.floor() as i64);
                let every = ((hi - lo) / 8 + 1).max(1);
                for k in (y0.floor() as i64)..=(hi.max(lo)) {
                    for m in 2..10 {
                        let v = k as f64 + (m as f64).log10();
                        if (y0..=y1).contains(&v) {
                            let _ = writeln!(
                                svg,
                                r##"<line x1="{LEFT}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#f3f3f3"/>"##,
                                self.sy(v),
                                LEFT + self.pw,
                                self.sy(v)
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
        }
    }

    fn draw_y_grid(&self, svg: &mut String, y_scale: YScale) {
        for t in self.y_ticks(svg, y_scale) {
            let y = self.sy(t);
            let _ = writeln!(
                svg,
                r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e6e6e6"/>"##,
                LEFT + self.pw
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
    }

    fn draw_frame(&self, svg: &mut String, xlabel: &str, ylabel: &str) {
        let (pw, ph) = (self.pw, self.ph);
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
    }

    /// Series `i`: its path (a gap at each non-finite point) and its legend entry.
    fn draw_series(&self, svg: &mut String, i: usize, s: &Series) {
        let color = COLORS[i % COLORS.len()];
        let mut d: Vec<u8> = Vec::new();
        let mut pen_down = false;
        for &(x, y) in &decimate(&s.points, PATH_POINTS) {
            if !(x.is_finite() && y.is_finite()) {
                pen_down = false;
                continue;
            }
            d.push(if pen_down { b'L' } else { b'M' });
            push_coordinate(&mut d, self.sx(x));
            d.push(b',');
            push_coordinate(&mut d, self.sy(y));
            d.push(b' ');
            pen_down = true;
        }
        let d = String::from_utf8_lossy(&d);
        let dash = if s.dashed { r#" stroke-dasharray="6 4""# } else { "" };
        let _ = writeln!(svg, r#"<path d="{d}" fill="none" stroke="{color}" stroke-width="1.4"{dash}/>"#);
        let ly = TOP + 14.0 + 18.0 * i as f64;
        let lx = LEFT + self.pw + 12.0;
        let _ = writeln!(
            svg,
            r#"<line x1="{lx}" y1="{ly}" x2="{}" y2="{ly}" stroke="{color}" stroke-width="2"{dash}/>"#,
            lx + 22.0
        );
        let _ = writeln!(svg, r#"<text x="{}" y="{}">{}</text>"#, lx + 28.0, ly + 4.0, escape(&s.name));
    }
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
    fn ticks_are_round_and_cover_the_range() {
        let t = nice_ticks(0.0, 420.0, 8);
        assert_eq!(t.first(), Some(&0.0));
        assert!(t.iter().all(|v| (v / 50.0).fract().abs() < 1e-9), "{t:?}");
    }
}
