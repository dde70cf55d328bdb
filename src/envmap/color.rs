//! sRGB transfer functions: linear light ↔ sRGB-encoded values.
//!
//! Owns the exact piecewise curve of IEC 61966-2-1 (in `f32` and `f64`), the
//! 256-entry decode table for 8-bit input, and the fast encoder the renderer uses
//! to write 8-bit PNGs. Everything inside lensfit is linear-light `f32` RGB;
//! these functions are the only place where the sRGB curve is applied.
//!
//! The fast encoder [`linear_to_srgb8`] is *correctly rounded*: it returns
//! exactly `round(255 · encode(x))` of the exact curve evaluated in `f64`, so
//! its error against the unquantised exact value is the quantisation itself,
//! at most 0.5 code values. It does so with one table look-up indexed by the
//! float's exponent and top mantissa bits, then at most a few comparisons
//! against the exact rounding thresholds.

use std::sync::LazyLock;

/// Linear value at or below which the sRGB encode is the linear segment `12.92·x`.
pub const LINEAR_KNEE: f64 = 0.003_130_8;
/// Encoded value at or below which the sRGB decode is the linear segment `c/12.92`.
pub const ENCODED_KNEE: f64 = 0.040_45;

/// Exact sRGB decode (encoded value in `[0, 1]` → linear light), in `f64`.
///
/// Values outside `[0, 1]` follow the same formula, mirrored for negatives.
///
/// ```
/// use lensfit::envmap::color::srgb_to_linear_f64;
/// assert!((srgb_to_linear_f64(0.5) - 0.214_041_140_482_232_5).abs() < 1e-15);
/// ```
pub fn srgb_to_linear_f64(c: f64) -> f64 {
    let a = c.abs();
    let l = if a <= ENCODED_KNEE {
        a / 12.92
    } else {
        ((a + 0.055) / 1.055).powf(2.4)
    };
    l.copysign(c)
}

/// Exact sRGB encode (linear light → encoded value), in `f64`.
///
/// Values outside `[0, 1]` follow the same formula, mirrored for negatives.
///
/// ```
/// use lensfit::envmap::color::linear_to_srgb_f64;
/// assert!((linear_to_srgb_f64(0.18) - 0.461_356_129_500_441_9).abs() < 1e-12);
/// ```
pub fn linear_to_srgb_f64(l: f64) -> f64 {
    let a = l.abs();
    let c = if a <= LINEAR_KNEE {
        12.92 * a
    } else {
        1.055 * a.powf(1.0 / 2.4) - 0.055
    };
    c.copysign(l)
}

/// Exact sRGB decode in `f32` (the `f64` curve, rounded once).
pub fn srgb_to_linear(c: f32) -> f32 {
    srgb_to_linear_f64(f64::from(c)) as f32
}

/// Exact sRGB encode in `f32` (the `f64` curve, rounded once).
pub fn linear_to_srgb(l: f32) -> f32 {
    linear_to_srgb_f64(f64::from(l)) as f32
}

/// Linear value of an 8-bit sRGB code (exact curve, from a 256-entry table).
///
/// ```
/// use lensfit::envmap::color::srgb8_to_linear;
/// assert_eq!(srgb8_to_linear(0), 0.0);
/// assert_eq!(srgb8_to_linear(255), 1.0);
/// ```
#[inline]
pub fn srgb8_to_linear(code: u8) -> f32 {
    DECODE8[usize::from(code)]
}

/// Reference 8-bit encoder: the exact curve in `f64`, rounded to the nearest code.
///
/// NaN and values `≤ 0` give 0, values `≥ 1` give 255. Slow (a `powf` per call);
/// [`linear_to_srgb8`] gives the same answer quickly.
pub fn linear_to_srgb8_exact(l: f32) -> u8 {
    if l.is_nan() || l <= 0.0 {
        return 0;
    }
    if l >= 1.0 {
        return 255;
    }
    let code = (255.0 * linear_to_srgb_f64(f64::from(l)) + 0.5).floor();
    // `code` lies in [0, 255] because the encode maps (0, 1) into (0, 1).
    code.clamp(0.0, 255.0) as u8
}

/// Fast 8-bit sRGB encoder, correctly rounded (equal to [`linear_to_srgb8_exact`]).
///
/// NaN and values `≤ 0` give 0, values `≥ 1` give 255. Allocation-free; one table
/// look-up plus at most a few comparisons.
///
/// ```
/// use lensfit::envmap::color::{linear_to_srgb8, linear_to_srgb8_exact};
/// for x in [0.0, 1e-4, 0.0031308, 0.18, 0.5, 0.99, 1.0, 7.0, f32::NAN] {
///     assert_eq!(linear_to_srgb8(x), linear_to_srgb8_exact(x));
/// }
/// ```
#[inline]
pub fn linear_to_srgb8(l: f32) -> u8 {
    // NaN ends here; below 2^MIN_EXP every value encodes to
    // code 0 (the first threshold, decode(0.5/255) ≈ 1.52e-4, lies above it).
    if l.is_nan() || l < MIN_BUCKETED {
        return 0;
    }
    if l >= 1.0 {
        return 255;
    }
    let t = &*ENCODE8;
    let bits = l.to_bits();
    // l ∈ [2^MIN_EXP, 1): the biased exponent lies in [127 + MIN_EXP, 126].
    let octave = ((bits >> 23) as usize).saturating_sub((127 + MIN_EXP) as usize);
    let bucket =
        (octave << MANTISSA_BITS) | ((bits >> (23 - MANTISSA_BITS)) as usize & BUCKET_MASK);
    let mut code = usize::from(t.bucket_start.get(bucket).copied().unwrap_or(0));
    while code < 255 && l >= t.thresholds[code] {
        code += 1;
    }
    code as u8
}

/// Encodes a linear RGB colour as 8-bit sRGB with [`linear_to_srgb8`] (clamping to `[0, 1]`).
#[inline]
pub fn encode_rgb8(rgb: glam::Vec3) -> [u8; 3] {
    [
        linear_to_srgb8(rgb.x),
        linear_to_srgb8(rgb.y),
        linear_to_srgb8(rgb.z),
    ]
}

/// Decodes an 8-bit sRGB colour to linear RGB.
#[inline]
pub fn decode_rgb8(rgb: [u8; 3]) -> glam::Vec3 {
    glam::Vec3::new(
        srgb8_to_linear(rgb[0]),
        srgb8_to_linear(rgb[1]),
        srgb8_to_linear(rgb[2]),
    )
}

// --- tables --------------------------------------------------------------------------------

static DECODE8: LazyLock<[f32; 256]> = LazyLock::new(|| {
    let mut t = [0.0f32; 256];
    for (code, v) in t.iter_mut().enumerate() {
        *v = srgb_to_linear_f64(code as f64 / 255.0) as f32;
    }
    t
});

/// Smallest exponent that has buckets; below `2^MIN_EXP` the answer is 0 or 1.
const MIN_EXP: i32 = -13;
const MIN_BUCKETED: f32 = 1.0 / 8192.0; // 2^MIN_EXP
/// Mantissa bits per bucket index: 64 buckets per octave.
const MANTISSA_BITS: u32 = 6;
const BUCKET_MASK: usize = (1 << MANTISSA_BITS) - 1;
const BUCKETS: usize = ((-MIN_EXP) as usize) << MANTISSA_BITS;

struct Encode8 {
    /// `thresholds[k]`: the smallest `f32` whose exact encode rounds to code `k + 1` or more
    /// (index 255 is a sentinel above 1).
    thresholds: [f32; 256],
    /// The code of the lower bound of each bucket.
    bucket_start: [u8; BUCKETS],
}

static ENCODE8: LazyLock<Encode8> = LazyLock::new(|| {
    let mut thresholds = [f32::INFINITY; 256];
    for (k, slot) in thresholds.iter_mut().enumerate().take(255) {
        let target = k as u8 + 1;
        let guess = srgb_to_linear_f64((k as f64 + 0.5) / 255.0) as f32;
        *slot = smallest_reaching(guess, target);
    }
    let mut bucket_start = [0u8; BUCKETS];
    for (b, slot) in bucket_start.iter_mut().enumerate() {
        let exp = (b >> MANTISSA_BITS) as i32 + MIN_EXP;
        let mant = (b & BUCKET_MASK) as u32;
        let bits = (((exp + 127) as u32) << 23) | (mant << (23 - MANTISSA_BITS));
        *slot = linear_to_srgb8_exact(f32::from_bits(bits));
    }
    Encode8 {
        thresholds,
        bucket_start,
    }
});

/// The smallest positive `f32` whose exact 8-bit code is at least `target`, searched
/// from `guess` (which is within a few ulps of it).
fn smallest_reaching(guess: f32, target: u8) -> f32 {
    let mut x = guess;
    while linear_to_srgb8_exact(x) < target {
        x = x.next_up();
    }
    loop {
        let below = x.next_down();
        if linear_to_srgb8_exact(below) >= target {
            x = below;
        } else {
            return x;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curve_is_continuous_at_the_knees() {
        // The two segments of the standard curve meet within 1e-7 (the published
        // constants are rounded; the mismatch is documented at ~3e-8 in encoded units).
        let lo = 12.92 * LINEAR_KNEE;
        let hi = 1.055 * LINEAR_KNEE.powf(1.0 / 2.4) - 0.055;
        assert!((lo - hi).abs() < 1e-7, "{lo} vs {hi}");
        let lo = ENCODED_KNEE / 12.92;
        let hi = ((ENCODED_KNEE + 0.055) / 1.055).powf(2.4);
        assert!((lo - hi).abs() < 1e-8, "{lo} vs {hi}");
    }

    #[test]
    fn round_trip_f64() {
        for i in 0..=1000 {
            let c = f64::from(i) / 1000.0;
            let back = linear_to_srgb_f64(srgb_to_linear_f64(c));
            assert!((back - c).abs() < 1e-12, "{c} -> {back}");
        }
    }

    #[test]
    fn decode_table_matches_formula_and_codes_round_trip() {
        for code in 0..=255u8 {
            let exact = srgb_to_linear_f64(f64::from(code) / 255.0);
            assert!((f64::from(srgb8_to_linear(code)) - exact).abs() <= exact * 6e-8);
            assert_eq!(linear_to_srgb8(srgb8_to_linear(code)), code);
        }
    }

    #[test]
    fn fast_encoder_is_exact_at_every_threshold() {
        let t = &*ENCODE8;
        for k in 0..255 {
            let x = t.thresholds[k];
            let below = x.next_down();
            assert_eq!(linear_to_srgb8(x), k as u8 + 1, "at threshold {k}");
            assert_eq!(linear_to_srgb8(below), k as u8, "below threshold {k}");
            assert_eq!(linear_to_srgb8_exact(x), k as u8 + 1);
            assert_eq!(linear_to_srgb8_exact(below), k as u8);
        }
    }

    #[test]
    fn bucket_start_never_overshoots() {
        // The scan only moves up, so a bucket's start code must not exceed the code of
        // any value in it: check the last float of each bucket too.
        let t = &*ENCODE8;
        for b in 0..BUCKETS {
            let exp = (b >> MANTISSA_BITS) as i32 + MIN_EXP;
            let mant = (b & BUCKET_MASK) as u32;
            let first = (((exp + 127) as u32) << 23) | (mant << (23 - MANTISSA_BITS));
            let last = first + (1 << (23 - MANTISSA_BITS)) - 1;
            let x = f32::from_bits(last);
            assert!(t.bucket_start[b] <= linear_to_srgb8_exact(x));
            assert_eq!(linear_to_srgb8(x), linear_to_srgb8_exact(x));
        }
    }

    #[test]
    fn first_threshold_lies_above_the_bucketed_range() {
        assert!(ENCODE8.thresholds[0] > MIN_BUCKETED);
        assert_eq!(linear_to_srgb8_exact(MIN_BUCKETED), 0);
    }

    #[test]
    fn special_inputs() {
        assert_eq!(linear_to_srgb8(f32::NAN), 0);
        assert_eq!(linear_to_srgb8(-1.0), 0);
        assert_eq!(linear_to_srgb8(f32::NEG_INFINITY), 0);
        assert_eq!(linear_to_srgb8(f32::INFINITY), 255);
        assert_eq!(linear_to_srgb8(1.0), 255);
        assert_eq!(linear_to_srgb8(f32::MIN_POSITIVE), 0);
        assert_eq!(linear_to_srgb8(1e-30), 0);
    }
}
