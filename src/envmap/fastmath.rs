//! Fast, branch-light `f32` approximations for the look-up hot paths, with their accuracy
//! measured in the tests below.

use std::f32::consts::{FRAC_PI_2, PI};

/// `atan2(y, x)` with an absolute error below 3e-6 rad (a thousandth of a texel of a
/// 2048-wide equirect). `(0, 0)` gives NaN; a NaN input gives an unspecified value or NaN.
#[inline(always)]
pub(super) fn atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let a = ax.min(ay) / ax.max(ay);
    let s = a * a;
    // Minimax polynomial for atan on [0, 1] (odd, degree 11).
    let mut r = a
        * (0.999_977_26
            + s * (-0.332_623_47
                + s * (0.193_543_46
                    + s * (-0.116_432_87 + s * (0.052_653_32 + s * -0.011_721_2)))));
    if ay > ax {
        r = FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = PI - r;
    }
    if y < 0.0 { -r } else { r }
}

/// `log2(x)` for finite `x > 0` with an absolute error below 5e-5 (used to pick mip
/// levels, where 1e-3 is invisible). `+∞` gives about 128, subnormals about −127.
#[inline(always)]
pub(super) fn log2(x: f32) -> f32 {
    let bits = x.to_bits();
    let e = ((bits >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // mantissa in [1, 2)
    let t = m - 1.0;
    // Near-minimax fit of log2(1 + t) on [0, 1] (degree 5, error 1.4e-5).
    let p = t
        * (1.441_965_6
            + t * (-0.709_662_9 + t * (0.417_596_08 + t * (-0.196_270_06 + t * 0.046_385_56))));
    e as f32 + p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atan2_is_accurate_everywhere() {
        let mut worst = 0.0f64;
        for i in 0..20_000 {
            let phi = -PI + (i as f32 + 0.5) * (2.0 * PI / 20_000.0);
            for r in [1e-30f32, 1e-3, 1.0, 7.5, 1e30] {
                let (y, x) = (r * phi.sin(), r * phi.cos());
                let err = (f64::from(atan2(y, x)) - f64::from(y).atan2(f64::from(x))).abs();
                worst = worst.max(err);
            }
        }
        // Axes exactly.
        for (y, x) in [
            (0.0f32, 1.0f32),
            (1.0, 0.0),
            (0.0, -1.0),
            (-1.0, 0.0),
            (-2.0, -2.0),
        ] {
            let err = (f64::from(atan2(y, x)) - f64::from(y).atan2(f64::from(x))).abs();
            worst = worst.max(err);
        }
        assert!(worst < 3e-6, "atan2 error {worst:e}");
        assert!(atan2(0.0, 0.0).is_nan());
    }

    #[test]
    fn log2_is_accurate_over_the_whole_range() {
        let mut worst = 0.0f64;
        let mut x = 1e-30f32;
        while x < 1e30 {
            let err = (f64::from(log2(x)) - f64::from(x).log2()).abs();
            worst = worst.max(err);
            x *= 1.000_37;
        }
        assert!(worst < 5e-5, "log2 error {worst:e}");
        assert_eq!(log2(1.0), 0.0);
        assert_eq!(log2(8.0), 3.0);
        assert!((log2(2.0f32.next_down()) - 1.0).abs() < 5e-5);
        assert!(log2(f32::INFINITY) >= 128.0);
    }
}
