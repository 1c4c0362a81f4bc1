//! Offline least-squares identification of the model parameters `xi` from a
//! flight's samples, through the linear parametrisation of eq. 5:
//! `u_i = xi_i a_i + xi_{i+4} v_i` per axis i (x, y, z, psi).
//!
//! The acceleration is never differentiated from raw samples. Command and
//! velocity pass through the *same* low-pass filter F (a second-order
//! Butterworth, run forward and backward so it adds no phase lag: the log is
//! offline). F is linear and time-invariant, so it commutes with the model:
//! `F u = xi_a d/dt(F v) + xi_b F v` holds exactly for the filtered signals,
//! and the regression needs only the first difference of the (smooth)
//! filtered velocity. Over one tick, with the command held,
//! `v_{k+1} - v_k = Ku u_k T - Kv integral(v)`; the integral is taken by the
//! trapezoid `T (v_k + v_{k+1}) / 2`, so a noise-free first-order plant is
//! recovered to the trapezoid's error, `(Kv T)^2 / 12` relative (6e-4 on
//! the paper's z axis at 30 Hz, below 1e-4 on the others).
//!
//! The command reaches the vehicle late (link, estimator, attitude loop):
//! each axis is fitted for every candidate delay `0..max_delay_s` in quarter
//! ticks (the filtered command interpolated linearly) and keeps the one with
//! the smallest residual.
//!
//! Confidence intervals: filtered residuals are not white (neighbouring
//! samples share the filter's memory, and a model error is correlated over
//! seconds), so the textbook `s^2 (Phi' Phi)^-1` is far too narrow. The
//! intervals use the Newey-West (Bartlett) covariance
//! `(Phi' Phi)^-1 S (Phi' Phi)^-1`, S summing the residual-weighted regressor
//! products over the lags the residuals stay correlated; the textbook
//! interval is reported beside it. At low frequency a short lag and a
//! longer delay look alike, so the intervals are widened by how far the
//! estimate moves over the delays the log cannot tell from the best at
//! 95 % (profile likelihood). They measure the estimate's spread, not
//! three biases: the trapezoid's above; noise in the measured velocity enters
//! the regressors (errors in variables: the gains come out low, by a share
//! growing as the cut-off cubed), and a vehicle that is not first order
//! (an autopilot's attitude lag, a PI vertical loop) has no true xi, only a
//! best first-order fit.
//!
//! Pure: no I/O, no clock; the CLI (`quadapt identify`) reads the log.

use crate::core::control::ModelFrame;
use crate::core::frames::{body_to_world, Vec4};

/// One log row as the identification needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time (s).
    pub t: f64,
    /// Yaw (rad), to rotate the body velocity when the model is in the world frame.
    pub psi: f64,
    /// `[vx_b, vy_b, vz, psidot]` (body frame, as `log.csv`).
    pub vel_body: Vec4,
    /// The command `u1..u4` sent at `t` (in the model's frame).
    pub u: Vec4,
}

/// Settings of the identification.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentifyOptions {
    /// The frame the run's model (and so `u`) was in.
    pub frame: ModelFrame,
    /// Cut-off of the Butterworth low-pass applied to `u` and `v` (Hz).
    pub cutoff_hz: f64,
    /// Longest command-to-response delay scanned (s).
    pub max_delay_s: f64,
}

impl Default for IdentifyOptions {
    fn default() -> IdentifyOptions {
        IdentifyOptions {
            frame: ModelFrame::Body,
            cutoff_hz: DEFAULT_CUTOFF_HZ,
            max_delay_s: DEFAULT_MAX_DELAY_S,
        }
    }
}

/// Passes the figure-eight's harmonics and the closed loop's transients
/// (below 1 Hz at the paper's gains) and keeps the velocity noise out of the
/// differenced velocity: that noise biases the gains xi1..xi4 low by a share
/// growing as the cube of the cut-off (test `noisy_velocity_stays_within_tolerance`).
pub const DEFAULT_CUTOFF_HZ: f64 = 1.0;
pub const DEFAULT_MAX_DELAY_S: f64 = 0.3;
/// Candidate delays per tick.
const DELAY_STEPS_PER_TICK: usize = 4;
/// Fewest regression rows (after trimming the filter's edges and the delay).
pub const MIN_ROWS: usize = 60;
/// A gap between rows longer than this many mean periods is refused.
const MAX_GAP_PERIODS: f64 = 3.0;
/// Two regressors this correlated cannot be told apart.
const MAX_REGRESSOR_CORRELATION: f64 = 0.999;
/// Below these rms values an axis carries no information (command units, m/s^2, m/s).
const MIN_COMMAND_RMS: f64 = 1e-4;
const MIN_ACCEL_RMS: f64 = 1e-4;
const MIN_VELOCITY_RMS: f64 = 1e-4;
/// Two-sided 95 % normal quantile (the rows number in the hundreds at least).
const Z95: f64 = 1.959_964;
/// 95 % quantile of the chi-square distribution with one degree of freedom.
const CHI2_1_95: f64 = 3.841_459;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum IdentifyError {
    #[error("{what} = {value}: {reason}")]
    BadOption { what: &'static str, value: f64, reason: String },
    #[error("{rows} rows: too short to identify (needs {needed} after trimming {trim_s:.2} s of filter edges at each end and the {max_delay_s} s delay scan)")]
    TooShort {
        rows: usize,
        needed: usize,
        trim_s: f64,
        max_delay_s: f64,
    },
    #[error("row {row} (t = {t}): {column} is not a finite number")]
    NotFinite { row: usize, t: f64, column: &'static str },
    #[error("row {row}: t = {t} does not increase (previous {previous})")]
    TimeNotIncreasing { row: usize, t: f64, previous: f64 },
    #[error("gap of {gap_s:.3} s in the log at t = {t:.3} (period {period_s:.4} s): pick a contiguous window with --from/--to")]
    Gap { t: f64, gap_s: f64, period_s: f64 },
}

/// The fit of one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisFit {
    /// `[xi_i, xi_{i+4}]`.
    pub xi: [f64; 2],
    /// Half-widths of the 95 % intervals: Newey-West at the chosen delay,
    /// widened by how far the estimate moves over `delay_range_s`.
    pub ci95: [f64; 2],
    /// Half-widths of the textbook intervals (white residuals, delay known).
    pub ci95_white: [f64; 2],
    /// Lags of the Newey-West sum.
    pub hac_lags: usize,
    /// The command-to-response delay with the smallest residual (s).
    pub delay_s: f64,
    /// The delays the data cannot tell from it at 95 % (s); `ci95` covers
    /// the estimates over them.
    pub delay_range_s: [f64; 2],
    /// RMS of the residual `u_f - Phi xi` (command units).
    pub residual_rms: f64,
    /// RMS of the filtered command, for scale.
    pub command_rms: f64,
    /// `1 - RSS / sum(u_f^2)`: the share of the filtered command explained.
    pub fit: f64,
    /// Correlation of the two regressors (near +-1: the axis is not excited
    /// enough to separate `xi_i` from `xi_{i+4}`).
    pub regressor_correlation: f64,
    pub rows: usize,
}

impl AxisFit {
    /// A parameter counts as determined when its interval is narrower than
    /// half its size.
    pub fn determined(&self) -> [bool; 2] {
        std::array::from_fn(|j| self.ci95[j] < 0.5 * self.xi[j].abs())
    }

    /// Usable as a controller's initial guess: the gain `xi_i` positive
    /// (the compensator's `D > 0`) and both finite.
    pub fn physical(&self) -> bool {
        self.xi[0] > 0.0 && self.xi.iter().all(|x| x.is_finite())
    }
}

/// Why an axis was not fitted.
#[derive(Debug, Clone, PartialEq)]
pub struct NotIdentified {
    pub reason: String,
}

/// The identification of a log.
#[derive(Debug, Clone, PartialEq)]
pub struct Identification {
    pub axes: [Result<AxisFit, NotIdentified>; 4],
    /// Mean sample period of the log (s).
    pub period_s: f64,
    /// Seconds dropped at each end (filter edges).
    pub trim_s: f64,
    pub options: IdentifyOptions,
}

impl Identification {
    /// The 8 parameters in the paper's order; an axis not identified takes
    /// `fallback`'s two values.
    pub fn xi_or(&self, fallback: &[f64; 8]) -> [f64; 8] {
        let mut xi = *fallback;
        for (i, a) in self.axes.iter().enumerate() {
            if let Ok(f) = a {
                if f.physical() {
                    xi[i] = f.xi[0];
                    xi[i + 4] = f.xi[1];
                }
            }
        }
        xi
    }
}

/// The velocity in the model's frame.
pub fn model_velocity(frame: ModelFrame, psi: f64, vel_body: &Vec4) -> Vec4 {
    match frame {
        ModelFrame::Body => *vel_body,
        ModelFrame::World => body_to_world(psi, vel_body),
    }
}

impl IdentifyOptions {
    /// The checks that need no samples (the cut-off is checked against the
    /// log's rate by [`identify`]).
    pub fn check(&self) -> Result<(), IdentifyError> {
        if !(self.max_delay_s.is_finite() && (0.0..=2.0).contains(&self.max_delay_s)) {
            return Err(IdentifyError::BadOption {
                what: "max delay (s)",
                value: self.max_delay_s,
                reason: "must be in [0, 2] s".into(),
            });
        }
        if !(self.cutoff_hz.is_finite() && self.cutoff_hz > 0.0) {
            return Err(IdentifyError::BadOption {
                what: "cut-off (Hz)",
                value: self.cutoff_hz,
                reason: "must be a positive frequency".into(),
            });
        }
        Ok(())
    }
}

/// Identify `xi` from `samples` (time order, one per control tick).
pub fn identify(samples: &[Sample], opts: &IdentifyOptions) -> Result<Identification, IdentifyError> {
    opts.check()?;
    check_samples(samples)?;
    let n = samples.len();
    let too_short = |trim_s: f64| IdentifyError::TooShort {
        rows: n,
        needed: MIN_ROWS,
        trim_s,
        max_delay_s: opts.max_delay_s,
    };
    if n < MIN_ROWS {
        return Err(too_short(0.0));
    }
    let period = (samples[n - 1].t - samples[0].t) / (n - 1) as f64;
    for w in samples.windows(2) {
        let gap = w[1].t - w[0].t;
        if gap > MAX_GAP_PERIODS * period {
            return Err(IdentifyError::Gap {
                t: w[0].t,
                gap_s: gap,
                period_s: period,
            });
        }
    }
    let nyquist = 0.5 / period;
    if opts.cutoff_hz >= 0.8 * nyquist {
        return Err(IdentifyError::BadOption {
            what: "cut-off (Hz)",
            value: opts.cutoff_hz,
            reason: format!("must be below 0.8 x the Nyquist frequency of the log ({:.2} Hz)", 0.8 * nyquist),
        });
    }
    // The Butterworth's impulse response falls below 1e-3 of its peak
    // within 1.6 / fc: samples nearer the ends than that carry the filter's
    // start-up (the run before the log is unknown).
    let trim_s = 1.6 / opts.cutoff_hz;
    let trim = (trim_s / period).ceil() as usize;
    let max_delay_ticks = opts.max_delay_s / period;
    let delay_lead = (max_delay_ticks.ceil() as usize).saturating_add(1);
    // Saturating: a log of absurd time stamps makes these huge, not wrapped.
    let start = trim.saturating_add(delay_lead);
    // Regression rows k in start..end use v_f[k + 1].
    let end = n.saturating_sub(trim.saturating_add(1));
    if end <= start || end - start < MIN_ROWS {
        return Err(too_short(trim_s));
    }

    let grid = resample(samples, period, opts.frame);
    let filter = Biquad::butterworth_lowpass(opts.cutoff_hz, 1.0 / period);
    let delays: Vec<f64> = (0..)
        .map(|j| j as f64 / DELAY_STEPS_PER_TICK as f64)
        .take_while(|d| *d <= max_delay_ticks + 1e-9)
        .collect();
    let axes = std::array::from_fn(|axis| {
        let u: Vec<f64> = grid.iter().map(|g| g.1[axis]).collect();
        let v: Vec<f64> = grid.iter().map(|g| g.0[axis]).collect();
        let uf = filter.filtfilt(&u);
        let vf = filter.filtfilt(&v);
        let accel: Vec<f64> = (start..end).map(|k| (vf[k + 1] - vf[k]) / period).collect();
        let vel: Vec<f64> = (start..end).map(|k| 0.5 * (vf[k] + vf[k + 1])).collect();
        fit_axis(&uf, &accel, &vel, start, &delays, period)
    });
    Ok(Identification {
        axes,
        period_s: period,
        trim_s,
        options: *opts,
    })
}

fn check_samples(samples: &[Sample]) -> Result<(), IdentifyError> {
    const VEL: [&str; 4] = ["vx_b", "vy_b", "vz_b", "psidot"];
    const U: [&str; 4] = ["u1", "u2", "u3", "u4"];
    let mut previous = f64::NEG_INFINITY;
    for (row, s) in samples.iter().enumerate() {
        let bad = |column| Err(IdentifyError::NotFinite { row, t: s.t, column });
        if !s.t.is_finite() {
            return bad("t");
        }
        if !s.psi.is_finite() {
            return bad("psi");
        }
        for i in 0..4 {
            if !s.vel_body[i].is_finite() {
                return bad(VEL[i]);
            }
            if !s.u[i].is_finite() {
                return bad(U[i]);
            }
        }
        if s.t <= previous {
            return Err(IdentifyError::TimeNotIncreasing { row, t: s.t, previous });
        }
        previous = s.t;
    }
    Ok(())
}

/// `(v, u)` in the model frame on the uniform grid `t_0 + k T`: velocity
/// interpolated linearly, the command held from the row that sent it
/// (a row counts from a quarter period before its time stamp, so the
/// stamps' rounding never moves a command to the next tick).
fn resample(samples: &[Sample], period: f64, frame: ModelFrame) -> Vec<(Vec4, Vec4)> {
    let n = samples.len();
    let vel: Vec<Vec4> = samples.iter().map(|s| model_velocity(frame, s.psi, &s.vel_body)).collect();
    let t0 = samples[0].t;
    let mut j = 0;
    (0..n)
        .map(|k| {
            let t = t0 + k as f64 * period;
            while j + 1 < n && samples[j + 1].t <= t + 0.25 * period {
                j += 1;
            }
            let u = samples[j].u;
            // Interpolate v between the rows around t.
            let (a, b) = if samples[j].t <= t || j == 0 {
                (j, (j + 1).min(n - 1))
            } else {
                (j - 1, j)
            };
            let v = if a == b {
                vel[a]
            } else {
                let w = ((t - samples[a].t) / (samples[b].t - samples[a].t)).clamp(0.0, 1.0);
                vel[a] * (1.0 - w) + vel[b] * w
            };
            (v, u)
        })
        .collect()
}

fn fit_axis(uf: &[f64], accel: &[f64], vel: &[f64], start: usize, delays: &[f64], period: f64) -> Result<AxisFit, NotIdentified> {
    let rows = accel.len();
    let rms = |x: &[f64]| (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt();
    let (accel_rms, vel_rms) = (rms(accel), rms(vel));
    let command_rms = rms(&uf[start..start + rows]);
    if command_rms < MIN_COMMAND_RMS || accel_rms < MIN_ACCEL_RMS || vel_rms < MIN_VELOCITY_RMS {
        return Err(NotIdentified {
            reason: format!("not excited: rms command {command_rms:.2e}, acceleration {accel_rms:.2e}, velocity {vel_rms:.2e}"),
        });
    }
    let (saa, sav, svv) = dot3(accel, vel);
    let correlation = sav / (saa * svv).sqrt();
    if correlation.abs() > MAX_REGRESSOR_CORRELATION {
        return Err(NotIdentified {
            reason: format!(
                "acceleration and velocity move together (correlation {correlation:.4}): the two parameters cannot be separated"
            ),
        });
    }
    let det = saa * svv - sav * sav;
    let inv = [[svv / det, -sav / det], [-sav / det, saa / det]];
    // The delayed filtered command for row r: u_f at index start + r - d.
    let delayed = |d: f64| -> Vec<f64> {
        let whole = d.floor() as usize;
        let frac = d - whole as f64;
        (0..rows)
            .map(|r| {
                let k = start + r - whole;
                if frac == 0.0 {
                    uf[k]
                } else {
                    uf[k] * (1.0 - frac) + uf[k - 1] * frac
                }
            })
            .collect()
    };
    let solve = |y: &[f64]| -> ([f64; 2], Vec<f64>) {
        let (sa_y, sv_y) = accel
            .iter()
            .zip(vel)
            .zip(y)
            .fold((0.0, 0.0), |(p, q), ((a, v), y)| (p + a * y, q + v * y));
        let xi = [inv[0][0] * sa_y + inv[0][1] * sv_y, inv[1][0] * sa_y + inv[1][1] * sv_y];
        let res: Vec<f64> = (0..rows).map(|r| y[r] - xi[0] * accel[r] - xi[1] * vel[r]).collect();
        (xi, res)
    };
    // (delay, rss, xi) of every candidate.
    let scan: Vec<(f64, f64, [f64; 2])> = delays
        .iter()
        .map(|&d| {
            let (xi, res) = solve(&delayed(d));
            (d, res.iter().map(|e| e * e).sum::<f64>(), xi)
        })
        .collect();
    // The first of the smallest finite residuals.
    let Some(&(d, _, _)) = scan.iter().filter(|c| c.1.is_finite()).reduce(|b, c| if c.1 < b.1 { c } else { b }) else {
        return Err(NotIdentified {
            reason: "no candidate delay gives a finite residual".into(),
        });
    };
    let y = delayed(d);
    let (xi, res) = solve(&y);
    let rss: f64 = res.iter().map(|e| e * e).sum();
    let syy: f64 = y.iter().map(|v| v * v).sum();
    let dof = rows.saturating_sub(2).max(1) as f64;
    let s2 = rss / dof;
    let ci95_white = [Z95 * (s2 * inv[0][0]).sqrt(), Z95 * (s2 * inv[1][1]).sqrt()];
    let (hac, hac_lags, inflation) = newey_west(accel, vel, &res, &inv);
    // The delays the data cannot tell from the best (profile likelihood:
    // N_eff ln(RSS_d / RSS_min) within the 95 % chi-square of one degree of
    // freedom, N_eff the rows over the residuals' variance inflation). A
    // short lag and a longer delay look alike at low frequency, so the
    // intervals widen by how far xi moves over those delays.
    let n_eff = rows as f64 / inflation;
    let plausible_rss = rss * (CHI2_1_95 / n_eff).exp();
    let plausible: Vec<&(f64, f64, [f64; 2])> = scan.iter().filter(|c| c.1 <= plausible_rss).collect();
    let delay_range_s = [
        plausible.iter().map(|c| c.0).fold(d, f64::min) * period,
        plausible.iter().map(|c| c.0).fold(d, f64::max) * period,
    ];
    let spread: [f64; 2] = std::array::from_fn(|j| plausible.iter().map(|c| (c.2[j] - xi[j]).abs()).fold(0.0, f64::max));
    let ci95 = [Z95 * hac[0].sqrt() + spread[0], Z95 * hac[1].sqrt() + spread[1]];
    let residual_rms = (rss / rows as f64).sqrt();
    let fit = if syy > 0.0 { 1.0 - rss / syy } else { 0.0 };
    let scalars = [residual_rms, fit, command_rms, correlation];
    if !(xi.iter().chain(&ci95).chain(&ci95_white).chain(&scalars).all(|x| x.is_finite())) {
        return Err(NotIdentified {
            reason: "the least-squares solution is not finite (regressors degenerate)".into(),
        });
    }
    Ok(AxisFit {
        xi,
        ci95,
        ci95_white,
        hac_lags,
        delay_s: d * period,
        delay_range_s,
        residual_rms,
        command_rms,
        fit,
        regressor_correlation: correlation,
        rows,
    })
}

fn dot3(a: &[f64], b: &[f64]) -> (f64, f64, f64) {
    a.iter()
        .zip(b)
        .fold((0.0, 0.0, 0.0), |(aa, ab, bb), (x, y)| (aa + x * x, ab + x * y, bb + y * y))
}

/// Diagonal of the Newey-West covariance of the two estimates, the lags
/// used (as many as the residuals' autocorrelation stays above 0.05: at
/// least 1, at most a tenth of the rows), and the residuals' variance
/// inflation `1 + 2 sum w_l rho_l` over those lags (Bartlett weights).
fn newey_west(accel: &[f64], vel: &[f64], res: &[f64], inv: &[[f64; 2]; 2]) -> ([f64; 2], usize, f64) {
    let n = res.len();
    let r0: f64 = res.iter().map(|e| e * e).sum();
    let max_lags = (n / 10).max(1);
    let mut lags = max_lags;
    let mut rho = Vec::new();
    if r0 > 0.0 {
        for l in 1..=max_lags {
            let rl: f64 = (l..n).map(|k| res[k] * res[k - l]).sum();
            rho.push(rl / r0);
            if rl / r0 < 0.05 {
                lags = l;
                break;
            }
        }
    }
    let inflation = 1.0
        + 2.0
            * rho
                .iter()
                .enumerate()
                .map(|(i, r)| (1.0 - (i + 1) as f64 / (lags as f64 + 1.0)) * r)
                .sum::<f64>();
    let inflation = if inflation.is_finite() { inflation.max(1.0) } else { 1.0 };
    // Scores h_k = phi_k e_k.
    let h: Vec<[f64; 2]> = (0..n).map(|k| [accel[k] * res[k], vel[k] * res[k]]).collect();
    let mut s = [[0.0; 2]; 2];
    for l in 0..=lags {
        let w = if l == 0 { 1.0 } else { 1.0 - l as f64 / (lags as f64 + 1.0) };
        let mut g = [[0.0; 2]; 2];
        for k in l..n {
            for (p, gp) in g.iter_mut().enumerate() {
                for (q, gpq) in gp.iter_mut().enumerate() {
                    *gpq += h[k][p] * h[k - l][q];
                }
            }
        }
        for p in 0..2 {
            for q in 0..2 {
                s[p][q] += if l == 0 { g[p][q] } else { w * (g[p][q] + g[q][p]) };
            }
        }
    }
    // The rows' degrees of freedom, as in the textbook interval.
    let scale = n as f64 / (n.saturating_sub(2).max(1)) as f64;
    let var = |j: usize| {
        let row = inv[j];
        let mut acc = 0.0;
        for p in 0..2 {
            for q in 0..2 {
                acc += row[p] * s[p][q] * row[q];
            }
        }
        (acc * scale).max(0.0)
    };
    ([var(0), var(1)], lags, inflation)
}

/// A second-order section `y = (b0 x + b1 x' + b2 x'') - a1 y' - a2 y''`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
}

impl Biquad {
    /// Butterworth low-pass (Q = 1/sqrt 2) by the bilinear transform with
    /// the cut-off pre-warped; unity gain at DC.
    fn butterworth_lowpass(cutoff_hz: f64, sample_hz: f64) -> Biquad {
        let w0 = 2.0 * std::f64::consts::PI * cutoff_hz / sample_hz;
        let (sin, cos) = w0.sin_cos();
        let alpha = sin / std::f64::consts::SQRT_2;
        let a0 = 1.0 + alpha;
        let b1 = (1.0 - cos) / a0;
        Biquad {
            b: [0.5 * b1, b1, 0.5 * b1],
            a: [-2.0 * cos / a0, (1.0 - alpha) / a0],
        }
    }

    /// One causal pass, starting in the steady state of the first input.
    fn pass(&self, x: impl Iterator<Item = f64>, first: f64) -> Vec<f64> {
        let (mut x1, mut x2, mut y1, mut y2) = (first, first, first, first);
        x.map(|x0| {
            let y0 = self.b[0] * x0 + self.b[1] * x1 + self.b[2] * x2 - self.a[0] * y1 - self.a[1] * y2;
            (x2, x1, y2, y1) = (x1, x0, y1, y0);
            y0
        })
        .collect()
    }

    /// Forward then backward: zero phase, the magnitude squared.
    fn filtfilt(&self, x: &[f64]) -> Vec<f64> {
        let Some(&first) = x.first() else {
            return Vec::new();
        };
        let forward = self.pass(x.iter().copied(), first);
        let last = forward[forward.len() - 1];
        let mut back = self.pass(forward.iter().rev().copied(), last);
        back.reverse();
        back
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::model::ModelGains;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    /// A first-order plant `dv/dt = Ku u(t - delay) - Kv v` under held commands
    /// at `rate_hz`, integrated exactly between ticks, logged like `log.csv`
    /// (the command sent at t, the velocity measured at t). The commands: a
    /// sum of sines per axis with random steps on top, so both regressors
    /// are excited. `yaw_rate` turns the body (psi = yaw_rate t).
    fn flight(gains: &ModelGains, rate_hz: f64, seconds: f64, delay_ticks: usize, vel_noise: f64, seed: u64) -> Vec<Sample> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, 1.0).unwrap();
        let dt = 1.0 / rate_hz;
        let n = (seconds * rate_hz) as usize;
        let mut v = Vec4::zeros();
        let mut step = Vec4::zeros();
        let mut sent: Vec<Vec4> = Vec::with_capacity(n);
        let mut out = Vec::with_capacity(n);
        for k in 0..n {
            let t = k as f64 * dt;
            if k % 45 == 0 {
                step = Vec4::from_fn(|_, _| rng.gen_range(-0.3..0.3));
            }
            let u = Vec4::from_fn(|i, _| {
                let f = 0.2 + 0.15 * i as f64;
                0.5 * (f * t).sin() + 0.2 * (3.1 * f * t + i as f64).sin() + step[i]
            });
            sent.push(u);
            let measured = v + Vec4::from_fn(|_, _| vel_noise * noise.sample(&mut rng));
            out.push(Sample {
                t: (t * 1e4).round() / 1e4,
                psi: 0.0,
                vel_body: measured,
                u,
            });
            let applied = if k >= delay_ticks { sent[k - delay_ticks] } else { Vec4::zeros() };
            for i in 0..4 {
                let vss = gains.ku[i] / gains.kv[i] * applied[i];
                v[i] = vss + (v[i] - vss) * (-gains.kv[i] * dt).exp();
            }
        }
        out
    }

    fn assert_recovers(id: &Identification, xi: &crate::core::model::Xi, rel_tol: f64) {
        for i in 0..4 {
            let f = id.axes[i].as_ref().unwrap_or_else(|e| panic!("axis {i}: {}", e.reason));
            for (j, p) in [i, i + 4].into_iter().enumerate() {
                let err = (f.xi[j] - xi[p]).abs() / xi[p];
                assert!(err < rel_tol, "xi{} = {} vs {} (rel {err:.2e})", p + 1, f.xi[j], xi[p]);
            }
        }
    }

    #[test]
    fn noise_free_first_order_plant_is_recovered_exactly() {
        let g = ModelGains::ARDRONE2;
        let samples = flight(&g, 30.0, 120.0, 0, 0.0, 1);
        let id = identify(&samples, &IdentifyOptions::default()).unwrap();
        assert_recovers(&id, &g.to_xi(), 1e-3);
        for a in &id.axes {
            let f = a.as_ref().unwrap();
            assert_eq!(f.delay_s, 0.0);
            assert!(f.fit > 0.999_99, "{f:?}");
            assert!(f.residual_rms < 1e-3 * f.command_rms, "{f:?}");
        }
    }

    #[test]
    fn the_delay_is_found_and_does_not_bias_the_estimate() {
        let g = ModelGains {
            ku: [6.7, 6.7, 5.0, 7.0],
            kv: [2.2, 2.2, 3.3, 4.0],
        };
        // 3 ticks at 30 Hz = 0.1 s.
        let samples = flight(&g, 30.0, 120.0, 3, 0.0, 2);
        let id = identify(&samples, &IdentifyOptions::default()).unwrap();
        assert_recovers(&id, &g.to_xi(), 2e-3);
        for a in &id.axes {
            let f = a.as_ref().unwrap();
            assert!((f.delay_s - 0.1).abs() < 1e-6, "{}", f.delay_s);
        }
        // Without the scan the fit is biased and worse.
        let no_scan = identify(
            &samples,
            &IdentifyOptions {
                max_delay_s: 0.0,
                ..IdentifyOptions::default()
            },
        )
        .unwrap();
        let (with, without) = (id.axes[0].as_ref().unwrap(), no_scan.axes[0].as_ref().unwrap());
        assert!(without.residual_rms > 10.0 * with.residual_rms, "{with:?} {without:?}");
    }

    #[test]
    fn noisy_velocity_stays_within_tolerance() {
        let g = ModelGains::ARDRONE2;
        let xi = g.to_xi();
        // 0.03 m/s white velocity noise, as the PX4 profile's estimator.
        let samples = flight(&g, 30.0, 300.0, 0, 0.03, 3);
        // At the default 1 Hz every parameter is within 5 % (xi3, the least
        // excited, the furthest off; the figures: docs/tracking.md, "Figures
        // behind the code's defaults"). The noise in the differenced
        // velocity biases the gains low, growing as the cube of the cut-off.
        let id = identify(&samples, &IdentifyOptions::default()).unwrap();
        assert_recovers(&id, &xi, 0.05);
        // At 0.5 Hz the bias is gone and the intervals cover the truth.
        let slow = IdentifyOptions {
            cutoff_hz: 0.5,
            ..IdentifyOptions::default()
        };
        let id = identify(&samples, &slow).unwrap();
        assert_recovers(&id, &xi, 0.01);
        for i in 0..4 {
            let f = id.axes[i].as_ref().unwrap();
            for (j, p) in [i, i + 4].into_iter().enumerate() {
                // 3 half-widths: a 95 % interval misses one in twenty.
                assert!(
                    (f.xi[j] - xi[p]).abs() < 3.0 * f.ci95[j],
                    "xi{}: {} +- {} vs {}",
                    p + 1,
                    f.xi[j],
                    f.ci95[j],
                    xi[p]
                );
                // The filtered residuals are correlated: wider than the textbook interval.
                assert!(f.ci95[j] > f.ci95_white[j], "{f:?}");
            }
            assert!(f.determined().iter().all(|d| *d), "{f:?}");
        }
    }

    #[test]
    fn world_frame_rotates_the_body_velocity() {
        // A world-frame plant flown while yawing: identified in the world
        // frame it is exact; in the body frame it is not.
        let g = ModelGains {
            ku: [6.7, 6.7, 5.0, 7.0],
            kv: [2.2, 2.2, 3.3, 4.0],
        };
        let world = flight(&g, 30.0, 120.0, 0, 0.0, 4);
        let samples: Vec<Sample> = world
            .iter()
            .map(|s| {
                let psi = 0.4 * s.t;
                Sample {
                    psi,
                    vel_body: crate::core::frames::world_to_body(psi, &s.vel_body),
                    ..*s
                }
            })
            .collect();
        let in_world = identify(
            &samples,
            &IdentifyOptions {
                frame: ModelFrame::World,
                ..IdentifyOptions::default()
            },
        )
        .unwrap();
        assert_recovers(&in_world, &g.to_xi(), 2e-3);
        let in_body = identify(&samples, &IdentifyOptions::default()).unwrap();
        let fit = |id: &Identification| id.axes[0].as_ref().map(|f| f.fit).unwrap_or(0.0);
        assert!(fit(&in_body) < 0.9 * fit(&in_world), "{} vs {}", fit(&in_body), fit(&in_world));
    }

    #[test]
    fn bad_input_is_an_error_never_a_panic() {
        let g = ModelGains::ARDRONE2;
        let good = flight(&g, 30.0, 30.0, 0, 0.0, 5);
        let opts = IdentifyOptions::default();
        assert!(matches!(identify(&[], &opts), Err(IdentifyError::TooShort { .. })));
        assert!(matches!(identify(&good[..40], &opts), Err(IdentifyError::TooShort { .. })));
        // Long enough in rows but not after trimming the edges.
        assert!(matches!(identify(&good[..100], &opts), Err(IdentifyError::TooShort { .. })));
        let mut nan = good.clone();
        nan[200].vel_body[2] = f64::NAN;
        assert_eq!(
            identify(&nan, &opts).unwrap_err(),
            IdentifyError::NotFinite {
                row: 200,
                t: nan[200].t,
                column: "vz_b"
            }
        );
        let mut inf = good.clone();
        inf[3].u[0] = f64::INFINITY;
        assert!(matches!(identify(&inf, &opts), Err(IdentifyError::NotFinite { column: "u1", .. })));
        let mut back = good.clone();
        back[10].t = back[9].t;
        assert!(matches!(
            identify(&back, &opts),
            Err(IdentifyError::TimeNotIncreasing { row: 10, .. })
        ));
        // Stamps 1e-20 s apart: the filter's edges span more rows than
        // usize holds (once an index overflow).
        let tiny: Vec<Sample> = good.iter().enumerate().map(|(k, s)| Sample { t: k as f64 * 1e-20, ..*s }).collect();
        for max_delay_s in [0.0, 0.3] {
            let o = IdentifyOptions { max_delay_s, ..opts };
            assert!(matches!(identify(&tiny, &o), Err(IdentifyError::TooShort { .. })));
        }
        let mut gap = good.clone();
        gap.drain(300..400);
        assert!(matches!(identify(&gap, &opts), Err(IdentifyError::Gap { .. })));
        for cutoff in [0.0, -1.0, f64::NAN, 14.0, f64::INFINITY] {
            let o = IdentifyOptions { cutoff_hz: cutoff, ..opts };
            assert!(matches!(identify(&good, &o), Err(IdentifyError::BadOption { .. })), "{cutoff}");
        }
        for d in [-0.1, f64::NAN, 5.0] {
            let o = IdentifyOptions { max_delay_s: d, ..opts };
            assert!(matches!(identify(&good, &o), Err(IdentifyError::BadOption { .. })), "{d}");
        }
    }

    #[test]
    fn an_axis_without_excitation_is_reported_not_fitted() {
        let g = ModelGains::ARDRONE2;
        let mut samples = flight(&g, 30.0, 60.0, 0, 0.0, 6);
        for s in &mut samples {
            s.u[2] = 0.0;
            s.vel_body[2] = 0.0;
        }
        let id = identify(&samples, &IdentifyOptions::default()).unwrap();
        let e = id.axes[2].as_ref().unwrap_err();
        assert!(e.reason.contains("not excited"), "{}", e.reason);
        assert!(id.axes[0].is_ok());
        let fallback = [9.0; 8];
        let xi = id.xi_or(&fallback);
        assert_eq!((xi[2], xi[6]), (9.0, 9.0));
        assert!((xi[0] - g.to_xi()[0]).abs() < 1e-3);
    }

    #[test]
    fn jittered_time_stamps_are_resampled() {
        // Stamps off by up to 20 % of a tick, as a loaded companion computer
        // logs them: the estimate stays within 2 %.
        let g = ModelGains::ARDRONE2;
        let mut samples = flight(&g, 30.0, 120.0, 0, 0.0, 7);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        for s in samples.iter_mut().skip(1) {
            s.t += rng.gen_range(-0.2..0.2) / 30.0;
        }
        let id = identify(&samples, &IdentifyOptions::default()).unwrap();
        assert_recovers(&id, &g.to_xi(), 0.02);
    }

    /// A number a corrupt log might hold.
    fn any_value() -> impl proptest::strategy::Strategy<Value = f64> {
        use proptest::prelude::*;
        prop_oneof![
            8 => -2.0f64..2.0,
            1 => prop::sample::select(vec![f64::NAN, f64::INFINITY, -f64::INFINITY, 1e300, -1e300, 0.0, 1e-310]),
            1 => any::<f64>(),
        ]
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(300))]
        #[test]
        fn any_input_is_a_result_never_a_panic(
            rows in proptest::collection::vec((0.0f64..0.1, any_value(), any_value(), any_value()), 0..500),
            dt_odd in any_value(),
            cutoff in any_value(),
            delay in any_value(),
            clean in proptest::bool::ANY,
        ) {
            // Half the cases finite throughout (huge values kept), so the
            // fit itself runs on garbage too.
            let f = |v: f64| if clean && !v.is_finite() { 0.5 } else { v };
            let rows: Vec<(f64, f64, f64, f64)> = rows.iter().map(|&(dt, a, b, c)| (dt, f(a), f(b), f(c))).collect();
            let mut t = 0.0;
            let samples: Vec<Sample> = rows
                .iter()
                .enumerate()
                .map(|(k, &(dt, a, b, c))| {
                    t += if k == 7 { f(dt_odd) } else { dt };
                    Sample { t, psi: c, vel_body: Vec4::new(a, b, a * b, c), u: Vec4::new(b, a, c, a - c) }
                })
                .collect();
            for opts in [
                IdentifyOptions::default(),
                IdentifyOptions { cutoff_hz: cutoff.abs(), max_delay_s: delay.abs(), frame: ModelFrame::World },
            ] {
                if let Ok(id) = identify(&samples, &opts) {
                    for f in id.axes.iter().flatten() {
                        proptest::prop_assert!(f.xi.iter().chain(&f.ci95).all(|x| x.is_finite()));
                        proptest::prop_assert!(f.residual_rms.is_finite() && f.fit.is_finite());
                        proptest::prop_assert!(f.delay_s >= 0.0 && f.delay_s <= opts.max_delay_s + 1e-9);
                    }
                }
            }
        }
    }

    #[test]
    fn the_filter_has_unity_dc_gain_and_zero_phase() {
        let f = Biquad::butterworth_lowpass(2.0, 30.0);
        let flat = f.filtfilt(&[3.0; 50]);
        assert!(flat.iter().all(|y| (y - 3.0).abs() < 1e-12));
        // A slow sine comes through unshifted.
        let x: Vec<f64> = (0..600).map(|k| (0.5 * k as f64 / 30.0).sin()).collect();
        let y = f.filtfilt(&x);
        let err = (100..500).map(|k| (y[k] - x[k]).abs()).fold(0.0, f64::max);
        assert!(err < 1e-3, "{err}");
        assert!(f.filtfilt(&[]).is_empty());
    }
}
