//! Scoring a render against a reference: PSNR on the object region and angular error
//! of exit directions, exactly as `renders/README.md` and `bench/score_render.py`
//! define them.
//!
//! Owns: the object [`Mask`] and its one-pixel erosion (the 4-neighbour cross of
//! `scipy.ndimage.binary_erosion`, pixels outside the image counting as background),
//! [`psnr`] on sRGB values in `[0, 1]` over all three channels, [`ssim`] (Wang et al.
//! 2004) on the same values, [`angle_between`] as
//! `2·asin(|a − b|/2)` of the normalised vectors in `f64` (an `acos` of a rounded dot
//! product has a false floor near 0.03°), and [`AngleStats`] with NumPy's linear
//! percentile. No IO: callers decode PNG and `.npy` themselves.
//!
//! ```
//! use lensfit::render::score::{psnr, Mask};
//! let mask = Mask::new(1, 1, vec![true]).unwrap();
//! let p = psnr(&[[0.5, 0.5, 0.5]], &[[0.6, 0.5, 0.4]], &mask).unwrap();
//! // MSE = (0.01 + 0 + 0.01) / 3.
//! assert!((p.db - 10.0 * (3.0f64 / 0.02).log10()).abs() < 1e-9);
//! ```

use crate::error::{Error, Result};

/// A boolean image: which pixels belong to the scored region.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mask {
    width: usize,
    height: usize,
    data: Vec<bool>,
}

impl Mask {
    /// A mask of `width × height` pixels in row-major order (row 0 at the top).
    ///
    /// Errors: [`Error::InvalidParameter`] when `data.len() != width · height`.
    pub fn new(width: usize, height: usize, data: Vec<bool>) -> Result<Mask> {
        if width.checked_mul(height) != Some(data.len()) {
            return Err(Error::invalid(
                "mask",
                format!("{} values for a {width}×{height} mask", data.len()),
            ));
        }
        Ok(Mask {
            width,
            height,
            data,
        })
    }

    /// The mask of an 8-bit grey image: a pixel is set when its value exceeds 127
    /// (how the reference `*_mask.png` files are read).
    pub fn from_luma8(width: usize, height: usize, luma: &[u8]) -> Result<Mask> {
        Mask::new(width, height, luma.iter().map(|&v| v > 127).collect())
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The values in row-major order.
    pub fn as_slice(&self) -> &[bool] {
        &self.data
    }

    /// Whether pixel `(x, y)` is set; `false` outside the image.
    pub fn get(&self, x: isize, y: isize) -> bool {
        if x < 0 || y < 0 {
            return false;
        }
        let (x, y) = (x as usize, y as usize);
        x < self.width && y < self.height && self.data[y * self.width + x]
    }

    /// How many pixels are set.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&v| v).count()
    }

    /// One step of binary erosion with the 4-neighbour cross: a pixel stays set when it
    /// and its left, right, upper and lower neighbours are all set (outside = unset).
    pub fn eroded(&self) -> Mask {
        let mut data = Vec::with_capacity(self.data.len());
        for y in 0..self.height as isize {
            for x in 0..self.width as isize {
                data.push(
                    self.get(x, y)
                        && self.get(x - 1, y)
                        && self.get(x + 1, y)
                        && self.get(x, y - 1)
                        && self.get(x, y + 1),
                );
            }
        }
        Mask {
            width: self.width,
            height: self.height,
            data,
        }
    }

    /// The pixels set in both masks.
    ///
    /// Errors: [`Error::InvalidParameter`] when the sizes differ.
    pub fn and(&self, other: &Mask) -> Result<Mask> {
        self.same_size(other.width, other.height, "mask")?;
        Ok(Mask {
            width: self.width,
            height: self.height,
            data: self
                .data
                .iter()
                .zip(&other.data)
                .map(|(a, b)| *a && *b)
                .collect(),
        })
    }

    fn same_size(&self, width: usize, height: usize, what: &'static str) -> Result<()> {
        if (width, height) != (self.width, self.height) {
            return Err(Error::invalid(
                what,
                format!(
                    "{width}×{height} does not match the {}×{} mask",
                    self.width, self.height
                ),
            ));
        }
        Ok(())
    }

    fn check_len(&self, len: usize, what: &'static str) -> Result<()> {
        if len != self.data.len() {
            return Err(Error::invalid(
                what,
                format!(
                    "{len} pixels do not match the {}×{} mask",
                    self.width, self.height
                ),
            ));
        }
        Ok(())
    }
}

/// Peak signal-to-noise ratio over a region.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Psnr {
    /// `10·log10(1 / mse)` in decibels; `+∞` when the images agree exactly.
    pub db: f64,
    /// Mean squared difference over the region's pixels and all three channels.
    pub mse: f64,
    /// Pixels in the region.
    pub pixels: usize,
}

/// PSNR of `got` against `reference` (both sRGB in `[0, 1]`, row-major, one
/// `[r, g, b]` per pixel) over the set pixels of `region` — pass the mask already
/// [`eroded`](Mask::eroded) to score the way the references are scored.
///
/// Errors: [`Error::InvalidParameter`] when a length does not match the mask or the
/// region is empty.
pub fn psnr(reference: &[[f64; 3]], got: &[[f64; 3]], region: &Mask) -> Result<Psnr> {
    region.check_len(reference.len(), "reference image")?;
    region.check_len(got.len(), "image")?;
    let mut sum = 0.0f64;
    let mut pixels = 0usize;
    for ((r, g), &inside) in reference.iter().zip(got).zip(&region.data) {
        if inside {
            sum += (0..3).map(|c| (r[c] - g[c]).powi(2)).sum::<f64>();
            pixels += 1;
        }
    }
    if pixels == 0 {
        return Err(Error::invalid("mask", "the scored region is empty"));
    }
    let mse = sum / (3 * pixels) as f64;
    let db = if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (1.0 / mse).log10()
    };
    Ok(Psnr { db, mse, pixels })
}

/// The SSIM window: an 11-tap Gaussian of σ = 1.5 (Wang et al. 2004), normalised.
fn ssim_window() -> [f64; 11] {
    let mut w = [0.0; 11];
    for (i, v) in w.iter_mut().enumerate() {
        let x = i as f64 - 5.0;
        *v = (-x * x / (2.0 * 1.5 * 1.5)).exp();
    }
    let sum: f64 = w.iter().sum();
    w.map(|v| v / sum)
}

/// `img` (one value per pixel, row-major, `w × h`) filtered by the separable window, the
/// window cut at the image's edges and renormalised over the pixels inside.
fn gaussian_blur(img: &[f64], w: usize, h: usize, win: &[f64; 11]) -> Vec<f64> {
    let pass = |src: &[f64], horizontal: bool| -> Vec<f64> {
        let mut out = vec![0.0; src.len()];
        for y in 0..h {
            for x in 0..w {
                let (mut acc, mut norm) = (0.0, 0.0);
                for (k, wk) in win.iter().enumerate() {
                    let (xx, yy) = if horizontal {
                        ((x + k).checked_sub(5), Some(y))
                    } else {
                        (Some(x), (y + k).checked_sub(5))
                    };
                    if let (Some(xx), Some(yy)) = (xx, yy)
                        && xx < w
                        && yy < h
                    {
                        acc += wk * src[yy * w + xx];
                        norm += wk;
                    }
                }
                out[y * w + x] = acc / norm;
            }
        }
        out
    };
    pass(&pass(img, true), false)
}

/// Mean structural similarity (SSIM, Wang et al. 2004) of `got` against `reference`
/// (both sRGB in `[0, 1]`, row-major, one `[r, g, b]` per pixel) over the set pixels of
/// `region`: each channel's SSIM map with local statistics weighted by an 11-tap
/// Gaussian window of σ = 1.5 (cut at the image's edges and renormalised), `K1 = 0.01`,
/// `K2 = 0.03`, `L = 1`; the mean over the three channels at each pixel, averaged over
/// the region. 1 for identical images.
///
/// ```
/// use lensfit::render::score::{ssim, Mask};
/// let mask = Mask::new(2, 2, vec![true; 4]).unwrap();
/// let img = [[0.2, 0.4, 0.6], [0.3, 0.5, 0.7], [0.1, 0.1, 0.1], [0.9, 0.8, 0.7]];
/// assert!((ssim(&img, &img, &mask).unwrap() - 1.0).abs() < 1e-12);
/// ```
///
/// Errors: [`Error::InvalidParameter`] when a length does not match the mask or the
/// region is empty.
pub fn ssim(reference: &[[f64; 3]], got: &[[f64; 3]], region: &Mask) -> Result<f64> {
    region.check_len(reference.len(), "reference image")?;
    region.check_len(got.len(), "image")?;
    let pixels = region.count();
    if pixels == 0 {
        return Err(Error::invalid("mask", "the scored region is empty"));
    }
    const C1: f64 = 0.01 * 0.01;
    const C2: f64 = 0.03 * 0.03;
    let (w, h) = (region.width, region.height);
    let win = ssim_window();
    let mut map = vec![0.0f64; w * h];
    for c in 0..3 {
        let x: Vec<f64> = reference.iter().map(|p| p[c]).collect();
        let y: Vec<f64> = got.iter().map(|p| p[c]).collect();
        let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
        let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
        let xy: Vec<f64> = x.iter().zip(&y).map(|(a, b)| a * b).collect();
        let [mx, my, sxx, syy, sxy] = [&x, &y, &xx, &yy, &xy].map(|v| gaussian_blur(v, w, h, &win));
        for (i, m) in map.iter_mut().enumerate() {
            let (ux, uy) = (mx[i], my[i]);
            let vx = (sxx[i] - ux * ux).max(0.0);
            let vy = (syy[i] - uy * uy).max(0.0);
            let cov = sxy[i] - ux * uy;
            *m += ((2.0 * ux * uy + C1) * (2.0 * cov + C2))
                / ((ux * ux + uy * uy + C1) * (vx + vy + C2))
                / 3.0;
        }
    }
    let sum: f64 = map
        .iter()
        .zip(&region.data)
        .filter(|(_, inside)| **inside)
        .map(|(v, _)| v)
        .sum();
    Ok(sum / pixels as f64)
}

/// 8-bit RGB bytes (`[r, g, b, r, g, b, …]`) as values in `[0, 1]`, `v / 255`.
///
/// Errors: [`Error::InvalidParameter`] when the length is not a multiple of 3.
pub fn unit_rgb8(bytes: &[u8]) -> Result<Vec<[f64; 3]>> {
    if bytes.len() % 3 != 0 {
        return Err(Error::invalid(
            "image",
            format!("{} bytes is not a whole number of RGB pixels", bytes.len()),
        ));
    }
    Ok(bytes
        .chunks_exact(3)
        .map(|p| [0, 1, 2].map(|c| f64::from(p[c]) / 255.0))
        .collect())
}

/// The angle in radians between the directions of `a` and `b`, as
/// `2·asin(|â − b̂|/2)` in `f64`; `None` when either is zero or not finite.
///
/// ```
/// use lensfit::render::score::angle_between;
/// let a = angle_between([1.0, 0.0, 0.0], [0.0, 3.0, 0.0]).unwrap();
/// assert!((a - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
/// ```
pub fn angle_between(a: [f64; 3], b: [f64; 3]) -> Option<f64> {
    let unit = |v: [f64; 3]| {
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        (n.is_finite() && n > 0.0).then(|| v.map(|c| c / n))
    };
    let (a, b) = (unit(a)?, unit(b)?);
    let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    Some(2.0 * (d / 2.0).clamp(0.0, 1.0).asin())
}

/// Summary of angular errors, in degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AngleStats {
    /// Number of direction pairs measured.
    pub count: usize,
    /// Mean error.
    pub mean_deg: f64,
    /// Median (NumPy's default linear interpolation).
    pub p50_deg: f64,
    /// 95th percentile (NumPy's default linear interpolation).
    pub p95_deg: f64,
    /// Largest error.
    pub max_deg: f64,
}

impl AngleStats {
    /// Statistics of a set of angles given in degrees.
    ///
    /// Errors: [`Error::InvalidParameter`] when `angles_deg` is empty or holds a NaN.
    pub fn from_degrees(mut angles_deg: Vec<f64>) -> Result<AngleStats> {
        if angles_deg.is_empty() {
            return Err(Error::invalid("directions", "no directions to compare"));
        }
        if angles_deg.iter().any(|a| a.is_nan()) {
            return Err(Error::invalid("directions", "an angle is NaN"));
        }
        angles_deg.sort_by(f64::total_cmp);
        let count = angles_deg.len();
        let mean_deg = angles_deg.iter().sum::<f64>() / count as f64;
        Ok(AngleStats {
            count,
            mean_deg,
            p50_deg: percentile_sorted(&angles_deg, 50.0),
            p95_deg: percentile_sorted(&angles_deg, 95.0),
            max_deg: angles_deg[count - 1],
        })
    }
}

/// The `q`-th percentile (`0 ≤ q ≤ 100`) of sorted, non-empty values with NumPy's
/// default (`linear`) rule: position `q/100 · (n − 1)`, interpolated between neighbours.
/// Returns NaN for an empty slice.
pub fn percentile_sorted(sorted: &[f64], q: f64) -> f64 {
    let Some(last) = sorted.len().checked_sub(1) else {
        return f64::NAN;
    };
    let pos = (q.clamp(0.0, 100.0) / 100.0) * last as f64;
    let lo = (pos.floor() as usize).min(last);
    let hi = (lo + 1).min(last);
    let frac = pos - lo as f64;
    sorted[lo] + (sorted[hi] - sorted[lo]) * frac
}

/// Angular errors between two direction images (row-major, one vector per pixel) over
/// the set pixels of `region`.
///
/// Errors: [`Error::InvalidParameter`] when a length does not match the mask, the
/// region is empty, or a direction in the region is zero or not finite.
pub fn angular_error(
    got: &[[f64; 3]],
    reference: &[[f64; 3]],
    region: &Mask,
) -> Result<AngleStats> {
    region.check_len(got.len(), "directions")?;
    region.check_len(reference.len(), "reference directions")?;
    let mut angles = Vec::new();
    for (i, ((a, b), &inside)) in got.iter().zip(reference).zip(&region.data).enumerate() {
        if inside {
            let angle = angle_between(*a, *b).ok_or_else(|| {
                Error::invalid(
                    "directions",
                    format!(
                        "pixel ({}, {}) holds a zero or non-finite direction",
                        i % region.width,
                        i / region.width
                    ),
                )
            })?;
            angles.push(angle.to_degrees());
        }
    }
    AngleStats::from_degrees(angles)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erosion_is_the_four_neighbour_cross_with_empty_border() {
        // A full 4×3 mask keeps only its interior (2×1); the border is eroded
        // because outside pixels count as unset.
        let m = Mask::new(4, 3, vec![true; 12]).unwrap();
        let e = m.eroded();
        let kept: Vec<usize> = (0..12).filter(|&i| e.as_slice()[i]).collect();
        assert_eq!(kept, vec![5, 6]);
        // A plus sign erodes to its centre; a 3×3 square with a diagonal gap stays
        // set at the centre because diagonals do not count.
        #[rustfmt::skip]
        let square = vec![
            false, false, false, false, false,
            false, true,  true,  false, false,
            false, true,  true,  true,  false,
            false, true,  true,  true,  false,
            false, false, false, false, false,
        ];
        let e = Mask::new(5, 5, square).unwrap().eroded();
        assert_eq!(e.count(), 1);
        assert!(e.get(2, 2));
    }

    #[test]
    fn psnr_of_known_differences() {
        let mask = Mask::new(2, 1, vec![true, false]).unwrap();
        let reference = [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]];
        // Outside the mask nothing counts.
        let got = [[0.1, 0.1, 0.1], [0.0, 0.0, 0.0]];
        let p = psnr(&reference, &got, &mask).unwrap();
        assert_eq!(p.pixels, 1);
        assert!((p.mse - 0.01).abs() < 1e-15);
        assert!((p.db - 20.0).abs() < 1e-9);
        let same = psnr(&reference, &reference, &mask).unwrap();
        assert_eq!(same.db, f64::INFINITY);
        let empty = Mask::new(2, 1, vec![false, false]).unwrap();
        assert!(psnr(&reference, &got, &empty).is_err());
        assert!(psnr(&reference[..1], &got, &mask).is_err());
    }

    #[test]
    fn angles_are_accurate_near_zero() {
        // 1e-9 rad apart: acos of the dot product would return 0 or ~2e-8.
        let t = 1e-9f64;
        let a = angle_between([1.0, 0.0, 0.0], [t.cos(), t.sin(), 0.0]).unwrap();
        assert!((a - t).abs() < 1e-22, "{a}");
        // Antiparallel and non-unit inputs.
        let pi = angle_between([0.0, 0.0, 2.0], [0.0, 0.0, -0.5]).unwrap();
        assert!((pi - std::f64::consts::PI).abs() < 1e-15);
        assert!(angle_between([0.0; 3], [1.0, 0.0, 0.0]).is_none());
        assert!(angle_between([f64::NAN, 0.0, 1.0], [1.0, 0.0, 0.0]).is_none());
    }

    #[test]
    fn percentile_matches_numpy_linear() {
        // numpy.percentile([1, 2, 3, 4], 95) = 3.85; of 0..=99 → 94.05.
        assert!((percentile_sorted(&[1.0, 2.0, 3.0, 4.0], 95.0) - 3.85).abs() < 1e-12);
        let v: Vec<f64> = (0..100).map(f64::from).collect();
        assert!((percentile_sorted(&v, 95.0) - 94.05).abs() < 1e-12);
        assert_eq!(percentile_sorted(&[7.0], 95.0), 7.0);
        assert!(percentile_sorted(&[], 95.0).is_nan());
        let s = AngleStats::from_degrees(vec![3.0, 1.0, 2.0]).unwrap();
        assert_eq!((s.count, s.mean_deg, s.max_deg), (3, 2.0, 3.0));
        assert!(AngleStats::from_degrees(vec![]).is_err());
    }

    #[test]
    fn angular_error_over_region() {
        let mask = Mask::new(2, 1, vec![true, false]).unwrap();
        let a = [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]];
        let b = [[0.0, 1.0, 1.0], [1.0, 0.0, 0.0]];
        let s = angular_error(&a, &b, &mask).unwrap();
        assert_eq!(s.count, 1);
        assert!((s.mean_deg - 45.0).abs() < 1e-12);
        // A zero direction inside the region is an error that names the pixel.
        let all = Mask::new(2, 1, vec![true, true]).unwrap();
        let err = angular_error(&a, &b, &all).unwrap_err().to_string();
        assert!(err.contains("(1, 0)"), "{err}");
    }

    #[test]
    fn ssim_of_identical_and_offset_images() {
        // A textured 13×9 image against itself: 1 everywhere.
        let (w, h) = (13, 9);
        let img: Vec<[f64; 3]> = (0..w * h)
            .map(|i| {
                let v = ((i * 37) % 17) as f64 / 16.0;
                [v, 1.0 - v, 0.5 * v]
            })
            .collect();
        let all = Mask::new(w, h, vec![true; w * h]).unwrap();
        assert!((ssim(&img, &img, &all).unwrap() - 1.0).abs() < 1e-12);
        // Constant images a and a + c: σ = 0 and μ exact, so SSIM is the luminance term
        // (2a(a+c) + C1) / (a² + (a+c)² + C1), the same at every pixel.
        let (a, c) = (0.3, 0.1);
        let x = vec![[a; 3]; w * h];
        let y = vec![[a + c; 3]; w * h];
        let c1 = 0.01f64.powi(2);
        let expected = (2.0 * a * (a + c) + c1) / (a * a + (a + c) * (a + c) + c1);
        let got = ssim(&x, &y, &all).unwrap();
        assert!((got - expected).abs() < 1e-9, "{got} vs {expected}");
        // Only the region counts, and an empty one is an error.
        let mut left = vec![false; w * h];
        left[0] = true;
        let one = Mask::new(w, h, left).unwrap();
        assert!((ssim(&x, &y, &one).unwrap() - expected).abs() < 1e-9);
        assert!(ssim(&x, &y, &Mask::new(w, h, vec![false; w * h]).unwrap()).is_err());
        assert!(ssim(&x[..3], &y, &all).is_err());
    }

    #[test]
    fn unit_rgb8_scales_and_checks_length() {
        assert_eq!(unit_rgb8(&[0, 255, 51]).unwrap(), vec![[0.0, 1.0, 0.2]]);
        assert!(unit_rgb8(&[0, 1]).is_err());
    }
}
