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
    if !(v.abs() < FAST_LIMIT) {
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

/// Append the decimal digits of `n`.
#[inline]
fn push_u64(out: &mut Vec<u8>, mut n: u64) {
    let mut buf = [0u8; 20];
    let mut i = buf.len();
    while n >= 100 {
        let pair = (n % 100) as usize * 2;
        n /= 100;
        i -= 2;
        buf[i..i + 2].copy_from_slice(&PAIRS[pair..pair + 2]);
    }
    if n >= 10 {
        let pair = n as usize * 2;
        i -= 2;
        buf[i..i + 2].copy_from_slice(&PAIRS[pair..pair + 2]);
    } else {
        i -= 1;
        buf[i] = b'0' + n as u8;
    }
    out.extend_from_slice(&buf[i..]);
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

    fn check_one(v: f64, d: usize) {
        assert_eq!(fast(v, d), format!("{v:.d$}"), "v = {v:e} ({:#x}), {d} decimals", v.to_bits());
    }
}
