//! Decimation: how many points a figure keeps of a series, and which
//! (LTTB on finite runs; a streaming bucket reducer of bounded memory).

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
