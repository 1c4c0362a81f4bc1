//! Fixed-precision float formatting for `log.csv`, about ten times faster
//! than `core::fmt` and byte for byte what `format!("{v:.N$}")` prints.
//!
//! The decimal value is computed exactly from the IEEE-754 bits (mantissa
//! times a power of two, scaled by 10^N in 128-bit integers) and rounded
//! half to even, as the standard library does; values the fast path cannot
//! hold (non-finite, |v| >= 1e12) go through `core::fmt`, so the output is
//! the same for every input.

use std::io::Write as _;

/// Most digits after the point the fast path handles (10^9 < 2^30 keeps the
/// product of a 53-bit mantissa and the scale inside 83 bits).
pub const MAX_DECIMALS: usize = 9;

/// Magnitudes from here on are printed by `core::fmt`.
const FAST_LIMIT: f64 = 1e12;

const POW10: [u64; MAX_DECIMALS + 1] = [
    1,
    10,
    100,
    1_000,
    10_000,
    100_000,
    1_000_000,
    10_000_000,
    100_000_000,
    1_000_000_000,
];

/// "00", "01", ... "99".
const PAIRS: &[u8; 200] = b"0001020304050607080910111213141516171819\
2021222324252627282930313233343536373839\
4041424344454647484950515253545556575859\
6061626364656667686970717273747576777879\
8081828384858687888990919293949596979899";

/// Append `v` with `decimals` digits after the point (`decimals` is capped at
/// [`MAX_DECIMALS`]).
#[inline]
pub fn push_fixed(out: &mut Vec<u8>, v: f64, decimals: usize) {
    let decimals = decimals.min(MAX_DECIMALS);
    if !fits_fast(v) {
        // NaN, infinities and huge values: rare, and std is exact there too.
        let _ = write!(out, "{v:.decimals$}");
        return;
    }
    let bits = v.to_bits();
    let biased_exp = ((bits >> 52) & 0x7ff) as i32;
    let fraction = bits & ((1u64 << 52) - 1);
    // v = mantissa * 2^-shift; below 1e12 the exponent is always negative.
    let (mantissa, shift) = if biased_exp == 0 {
        (fraction, 1074u32)
    } else {
        (fraction | (1u64 << 52), (1075 - biased_exp) as u32)
    };
    let scaled = mantissa as u128 * POW10[decimals] as u128;
    let units = if shift >= 128 {
        // scaled < 2^83, far below half of 2^shift: rounds to zero.
        0u128
    } else {
        let q = scaled >> shift;
        let rem = scaled & ((1u128 << shift) - 1);
        let half = 1u128 << (shift - 1);
        let round_up = rem > half || (rem == half && q & 1 == 1);
        q + round_up as u128
    };
    let Ok(units) = u64::try_from(units) else {
        // More than 19 digits in all (|v| near 1e12 at 8 or 9 decimals).
        let _ = write!(out, "{v:.decimals$}");
        return;
    };
    if bits >> 63 == 1 {
        out.push(b'-');
    }
    let int_part = units / POW10[decimals];
    push_u64(out, int_part);
    if decimals > 0 {
        out.push(b'.');
        push_padded(out, units % POW10[decimals], decimals);
    }
}

/// Longest field [`write_fast`] writes: sign, 12 integer digits, point, 6
/// decimals.
pub const FAST_FIELD_MAX: usize = 20;

/// Whether [`write_fast`] can print `v` (finite and below 1e12 in magnitude).
#[inline]
pub fn fits_fast(v: f64) -> bool {
    v.abs() < FAST_LIMIT
}

/// Write `v` with `D` (at most 6) decimals at `buf[pos..]`, returning the
/// position after it; `v` must pass [`fits_fast`] and `buf` must have
/// [`FAST_FIELD_MAX`] bytes from `pos`. The same bytes as [`push_fixed`],
/// with the divisions by constants and no call per field.
#[inline]
pub fn write_fast<const D: usize>(buf: &mut [u8], mut pos: usize, v: f64) -> usize {
    const { assert!(D <= 6) };
    debug_assert!(fits_fast(v));
    let bits = v.to_bits();
    let scale = POW10[D];
    let units = match rounded_by_float(v.abs(), scale) {
        Some(units) => units,
        None => exact_units(bits, scale),
    };
    if bits >> 63 == 1 {
        buf[pos] = b'-';
        pos += 1;
    }
    pos = write_u64(buf, pos, units / scale);
    if D > 0 {
        buf[pos] = b'.';
        pos += 1;
        let mut frac = units % scale;
        let mut i = pos + D;
        let end = i;
        while i >= pos + 2 {
            let pair = (frac % 100) as usize * 2;
            frac /= 100;
            i -= 2;
            buf[i] = PAIRS[pair];
            buf[i + 1] = PAIRS[pair + 1];
        }
        if i > pos {
            buf[pos] = b'0' + (frac % 10) as u8;
        }
        pos = end;
    }
    pos
}

/// `round_half_even(a * scale)` for finite `a >= 0` by one float multiply, when that is
/// provably the exact decimal rounding: `a * scale` is below 2^40, so the
/// product's error (half an ulp, at most 2^-13) cannot move the fraction
/// across one half unless it lies within 2^-10 of it. None otherwise.
#[inline]
fn rounded_by_float(a: f64, scale: u64) -> Option<u64> {
    const FLOAT_LIMIT: f64 = (1u64 << 40) as f64;
    let scaled = a * scale as f64;
    if scaled >= FLOAT_LIMIT {
        return None;
    }
    let floor = scaled.floor();
    let frac = scaled - floor;
    if (frac - 0.5).abs() <= 1.0 / 1024.0 {
        return None;
    }
    Some(floor as u64 + (frac > 0.5) as u64)
}

/// `round_half_even(v * scale)` for |v| < 1e12, exactly, from the bits.
#[inline]
fn exact_units(bits: u64, scale: u64) -> u64 {
    let biased_exp = ((bits >> 52) & 0x7ff) as i32;
    let fraction = bits & ((1u64 << 52) - 1);
    let (mantissa, shift) = if biased_exp == 0 {
        (fraction, 1074u32)
    } else {
        (fraction | (1u64 << 52), (1075 - biased_exp) as u32)
    };
    if shift >= 128 {
        return 0;
    }
    let scaled = mantissa as u128 * scale as u128;
    let q = scaled >> shift;
    let rem = scaled & ((1u128 << shift) - 1);
    let half = 1u128 << (shift - 1);
    // Below 1e12 * 1e6 < 2^63: the quotient fits.
    (q + (rem > half || (rem == half && q & 1 == 1)) as u128) as u64
}

/// Write the decimal digits of `n` at `buf[pos..]`; returns the end.
/// Digits go straight to their place, back to front (no copy).
#[inline]
fn write_u64(buf: &mut [u8], pos: usize, n: u64) -> usize {
    if n < 10 {
        buf[pos] = b'0' + n as u8;
        return pos + 1;
    }
    let digits = n.ilog10() as usize + 1;
    let end = pos + digits;
    let mut i = end;
    let mut n = n;
    while n >= 100 {
        let pair = (n % 100) as usize * 2;
        n /= 100;
        i -= 2;
        buf[i] = PAIRS[pair];
        buf[i + 1] = PAIRS[pair + 1];
    }
    if n >= 10 {
        let pair = n as usize * 2;
        buf[i - 2] = PAIRS[pair];
        buf[i - 1] = PAIRS[pair + 1];
    } else {
        buf[i - 1] = b'0' + n as u8;
    }
    end
}

/// Append the decimal digits of `n`.
#[inline]
fn push_u64(out: &mut Vec<u8>, n: u64) {
    let mut buf = [0u8; 20];
    let end = write_u64(&mut buf, 0, n);
    out.extend_from_slice(&buf[..end]);
}

/// Append `n` (< 10^width) as exactly `width` digits, zero-padded.
#[inline]
fn push_padded(out: &mut Vec<u8>, mut n: u64, width: usize) {
    let mut buf = [b'0'; MAX_DECIMALS];
    let mut i = width;
    while i >= 2 {
        let pair = (n % 100) as usize * 2;
        n /= 100;
        i -= 2;
        buf[i..i + 2].copy_from_slice(&PAIRS[pair..pair + 2]);
    }
    if i == 1 {
        buf[0] = b'0' + (n % 10) as u8;
    }
    out.extend_from_slice(&buf[..width]);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn fast(v: f64, d: usize) -> String {
        let mut out = Vec::new();
        push_fixed(&mut out, v, d);
        String::from_utf8(out).unwrap()
    }

    fn check(v: f64) {
        for d in 0..=MAX_DECIMALS {
            assert_eq!(fast(v, d), format!("{v:.d$}"), "v = {v:e} ({:#x}), {d} decimals", v.to_bits());
        }
    }

    #[test]
    fn special_values_and_exact_ties_match_std() {
        for v in [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.5,
            1.5,
            2.5,
            -2.5,
            0.0078125, // 1/128: a tie at 6 decimals (0.007812|5)
            0.0234375,
            0.03125,
            1e-7,
            -1e-9,
            4e-7,
            5e-7,
            9.9999995,
            999_999.999_999_5,
            1e12 - 1e-3,
            1e12,
            -3e15,
            f64::MIN_POSITIVE,
            5e-324,
            f64::MAX,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            std::f64::consts::PI,
            1.0 / 30.0,
            419.966_666_666_666_7,
        ] {
            check(v);
        }
        // Every multiple of 2^-10 in [-4, 4]: many exact ties at 0..9 decimals.
        for k in -4096..=4096 {
            check(k as f64 / 1024.0);
        }
    }

    #[test]
    fn random_values_match_std() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200_000 {
            // Log-uniform magnitudes from 1e-12 to 1e13, both signs.
            let v = 10f64.powf(rng.gen_range(-12.0..13.0)) * if rng.gen() { 1.0 } else { -1.0 };
            let d = rng.gen_range(0..=MAX_DECIMALS);
            assert_eq!(fast(v, d), format!("{v:.d$}"), "v = {v:e}, {d} decimals");
        }
        for _ in 0..100_000 {
            let v = f64::from_bits(rng.gen());
            check_one(v, rng.gen_range(0..=MAX_DECIMALS));
        }
    }

    fn fast_field<const D: usize>(v: f64) -> String {
        let mut buf = [0u8; FAST_FIELD_MAX];
        let end = write_fast::<D>(&mut buf, 0, v);
        String::from_utf8(buf[..end].to_vec()).unwrap()
    }

    #[test]
    fn the_field_writer_matches_std() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut values: Vec<f64> = (-4096..=4096).map(|k| k as f64 / 1024.0).collect();
        values.extend([0.0, -0.0, 5e-324, -1e-9, 0.0078125, 999_999_999_999.999_9, -999_999_999_999.5]);
        values.extend((0..200_000).map(|_| 10f64.powf(rng.gen_range(-12.0..12.0)) * if rng.gen() { 1.0 } else { -1.0 }));
        for v in values.into_iter().filter(|v| fits_fast(*v)) {
            assert_eq!(fast_field::<0>(v), format!("{v:.0}"), "{v:e}");
            assert_eq!(fast_field::<1>(v), format!("{v:.1}"), "{v:e}");
            assert_eq!(fast_field::<4>(v), format!("{v:.4}"), "{v:e}");
            assert_eq!(fast_field::<6>(v), format!("{v:.6}"), "{v:e}");
            assert!(fast_field::<6>(v).len() <= FAST_FIELD_MAX);
        }
        assert!(!fits_fast(f64::NAN) && !fits_fast(1e12) && !fits_fast(f64::NEG_INFINITY));
    }

    fn check_one(v: f64, d: usize) {
        assert_eq!(fast(v, d), format!("{v:.d$}"), "v = {v:e} ({:#x}), {d} decimals", v.to_bits());
    }
}
