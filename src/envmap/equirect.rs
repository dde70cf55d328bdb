//! Equirectangular (latitude–longitude) environment maps.

use super::cube::Built;
use std::f32::consts::{PI, TAU};
use std::sync::OnceLock;

use glam::Vec3;

use super::{
    CubeMap, Limits, LinearImage, axis_of, clamp_nan_low, fastmath, mirror, sanitize, unit_normal,
};
use crate::error::{Error, Result};

/// A latitude–longitude map in the reference renderer's convention: direction
/// `(x, y, z)` ↦ `u = atan2(x, −z)/2π` (wrapped to `[0, 1)`), `v = acos(y)/π`; column `i`
/// at `u = (i + 0.5)/W`, row `j` at `v = j/(H − 1)` (rows 0 and `H − 1` on the poles).
///
/// [`Equirect::sample`] interpolates the image bilinearly (wrapping in `u`). Prefiltered
/// look-ups ([`Equirect::sample_cone`]) go through a mip-mapped cube map resampled from
/// the image on first use (a lat–long image's texels shrink towards the poles, so its own
/// mips would blur unevenly); [`Equirect::prefilter`] builds it ahead of time.
///
/// ```
/// use lensfit::envmap::Equirect;
/// use glam::Vec3;
/// let e = Equirect::from_fn(64, 33, |d| Vec3::splat(0.5 + 0.5 * d.y)).unwrap();
/// assert!((e.sample(Vec3::Y).x - 1.0).abs() < 1e-6); // row 0 lies on the pole
/// assert!((Equirect::direction(0.0, 0.5) - Vec3::NEG_Z).length() < 1e-6); // u = 0 looks down −z
/// ```
#[derive(Clone, Debug)]
pub struct Equirect {
    width: usize,
    height: usize,
    texels: Vec<Vec3>,
    prefiltered: OnceLock<CubeMap>,
}

impl Equirect {
    /// What of its filtering cube has been built ([`CubeMap::built`]; nothing before the
    /// first filtered look-up).
    pub fn prefiltered_built(&self) -> Built {
        self.prefiltered
            .get()
            .map_or_else(Built::default, CubeMap::built)
    }

    /// An equirectangular map from a linear image, with the default [`Limits`].
    ///
    /// Errors: [`Error::Image`] for a height below 2 (the rows span pole to pole),
    /// [`Error::TooLarge`] above the limits.
    pub fn new(image: LinearImage) -> Result<Equirect> {
        Equirect::new_with(image, &Limits::default())
    }

    /// [`Equirect::new`] with explicit limits.
    pub fn new_with(image: LinearImage, limits: &Limits) -> Result<Equirect> {
        check_size(image.width(), image.height(), limits)?;
        Ok(Equirect {
            width: image.width(),
            height: image.height(),
            texels: image.into_texels(),
            prefiltered: OnceLock::new(),
        })
    }

    /// A `width×height` map whose texel is `f` of the unit direction through its centre.
    ///
    /// Errors: as [`Equirect::new`], and [`Error::Image`] for a zero width.
    pub fn from_fn(width: usize, height: usize, f: impl Fn(Vec3) -> Vec3) -> Result<Equirect> {
        check_size(width, height, &Limits::default())?;
        let image = LinearImage::from_fn(width, height, |i, j| {
            f(Equirect::direction(
                (i as f32 + 0.5) / width as f32,
                j as f32 / (height - 1) as f32,
            ))
        })?;
        Equirect::new(image)
    }

    /// Width in texels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in texels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Texel `(column, row)`, or `None` out of range.
    pub fn texel(&self, column: usize, row: usize) -> Option<Vec3> {
        if column >= self.width || row >= self.height {
            return None;
        }
        self.texels.get(row * self.width + column).copied()
    }

    /// The unit direction at map coordinates `(u, v)`.
    pub fn direction(u: f32, v: f32) -> Vec3 {
        let (sin_p, cos_p) = (TAU * u).sin_cos();
        let (sin_t, cos_t) = (PI * v).sin_cos();
        Vec3::new(sin_t * sin_p, cos_t, -sin_t * cos_p)
    }

    /// The map coordinates `(u, v)` of a direction (any length), or `None` for a zero or
    /// non-finite one. On the poles `u` is 0.
    pub fn coords(dir: Vec3) -> Option<(f32, f32)> {
        let len = dir.length();
        if len.is_nan() || len <= 0.0 || len.is_infinite() {
            return None;
        }
        let (u, v) = uv(dir);
        // On the poles u is undefined (NaN from atan2(0, 0)); call it 0.
        Some((if u.is_nan() { 0.0 } else { u }, v))
    }

    /// Bilinear look-up (wrapping in `u`, clamped at the poles). Any `dir` is accepted:
    /// its length does not matter, and a zero or non-finite direction returns some texel's
    /// value (never NaN). Allocation-free.
    #[inline]
    pub fn sample(&self, dir: Vec3) -> Vec3 {
        let (u, v) = uv(dir);
        let (w, h) = (self.width, self.height);
        // Column coordinate plus one, ≥ 0.5 for u ∈ [0, 1): truncation is floor (and
        // `f32::floor` would be a libm call on baseline x86-64). NaN casts to 0.
        let cx1 = u * w as f32 + 0.5;
        let i1 = cx1 as usize;
        let fx = clamp_nan_low(cx1 - i1 as f32, 0.0, 1.0); // NaN → 0
        // i1 = 0 is column −1, which wraps to the last one.
        let x0 = if i1 == 0 { w - 1 } else { (i1 - 1).min(w - 1) };
        let x1 = if x0 + 1 >= w { 0 } else { x0 + 1 };
        let cy = clamp_nan_low(v * (h - 1) as f32, 0.0, (h - 1) as f32);
        let y0 = (cy as usize).min(h - 2);
        let fy = cy - y0 as f32;
        let r0 = y0 * w;
        let r1 = r0 + w;
        // x0, x1 < w and y0 + 1 < h, so every index is in range.
        let t = &self.texels;
        let top = t[r0 + x0].lerp(t[r0 + x1], fx);
        let bottom = t[r1 + x0].lerp(t[r1 + x1], fx);
        top.lerp(bottom, fy)
    }

    /// Prefiltered look-up over a cone of half-angle `half_angle` radians about `dir`.
    ///
    /// Cones up to about a third of an image row use [`Equirect::sample`]; wider ones the
    /// prefiltered cube map's trilinear look-up ([`CubeMap::sample_cone`]), blended over
    /// one octave so the transition is smooth. The first call builds the cube map (see
    /// [`Equirect::prefilter`]).
    #[inline]
    pub fn sample_cone(&self, dir: Vec3, half_angle: f32) -> Vec3 {
        // The level is known before the cube map is: a cone this narrow never builds it
        // (below level −1 everywhere, or NaN).
        if half_angle.is_nan() || half_angle <= self.unfiltered_below() {
            return self.sample(dir);
        }
        let lod = super::cube::cone_lod_at(self.prefilter_resolution(), dir, half_angle);
        if lod.is_nan() || lod <= -1.0 {
            return self.sample(dir);
        }
        let cube = self.prefilter();
        if lod < 0.0 {
            self.sample(dir).lerp(cube.sample(dir), lod + 1.0)
        } else {
            cube.sample_level(dir, lod)
        }
    }

    /// The mip-mapped cube map behind [`Equirect::sample_cone`], built on first use: the
    /// next power of two at or above `min((H − 1)/2, W/4)` texels per face (a level-0 texel spans
    /// about 1.3 image rows), each texel the mean of 2×2 image samples (4×4 on the polar
    /// faces, where the image's columns crowd together).
    pub fn prefilter(&self) -> &CubeMap {
        self.prefiltered
            .get_or_init(|| self.cube(self.prefilter_resolution(), 2, 4))
    }

    /// The half-angle at or below which [`Equirect::sample_cone`] is [`Equirect::sample`]
    /// wherever the cone points.
    pub fn unfiltered_below(&self) -> f32 {
        0.5 * super::cube::NARROWEST_TEXEL / self.prefilter_resolution() as f32
    }

    /// Texels per face of [`Equirect::prefilter`]'s map: as many as the image has rows
    /// or columns per 90° (a face spans `(H − 1)/2` rows and `W/4` columns), whichever
    /// is fewer, so that a map of extreme aspect (1 × 8192) does not make a huge cube.
    fn prefilter_resolution(&self) -> usize {
        ((self.height - 1) / 2)
            .min(self.width / 4)
            .max(1)
            .next_power_of_two()
    }

    /// This map resampled onto a cube map of `resolution`² texels per face, each texel the
    /// mean of `k×k` bilinear image samples over its area (`k` enough for two samples per
    /// image row, doubled on the polar faces; at most 16).
    ///
    /// Errors: [`Error::InvalidParameter`] for a resolution of 0 or above the default
    /// [`Limits::max_face_size`].
    pub fn to_cube(&self, resolution: usize) -> Result<CubeMap> {
        let max = Limits::default().max_face_size as usize;
        if resolution == 0 || resolution > max {
            return Err(Error::invalid(
                "resolution",
                format!("a cube face must be 1 to {max} texels wide, got {resolution}"),
            ));
        }
        // A face-centre cube texel spans 2/n rad, an image row π/(H − 1).
        let rows_per_texel = 2.0 * (self.height - 1) as f32 / (PI * resolution as f32);
        let k = ((2.0 * rows_per_texel).ceil() as usize).clamp(1, 8);
        Ok(self.cube(resolution, k, 2 * k))
    }

    fn cube(&self, n: usize, k_side: usize, k_polar: usize) -> CubeMap {
        CubeMap::from_area_fn(n, |face, a0, a1, b0, b1| {
            let k = if face == 2 || face == 3 {
                k_polar
            } else {
                k_side
            };
            let mut acc = Vec3::ZERO;
            for q in 0..k {
                let b = b0 + (b1 - b0) * (q as f32 + 0.5) / k as f32;
                for p in 0..k {
                    let a = a0 + (a1 - a0) * (p as f32 + 0.5) / k as f32;
                    acc += self.sample(CubeMap::plane_direction(face, a, b));
                }
            }
            acc / (k * k) as f32
        })
    }

    /// The pre-inverted map `E'(d) = E(M_u d)`, `M_u = I − 2uuᵀ` (see
    /// [`CubeMap::inverted`]).
    ///
    /// Exact (a permutation of texels) for `u = ±y` (rows reversed), `u = ±x` (columns
    /// reversed) and `u = ±z` with an even width (columns shifted by half a turn and
    /// reversed); resampled bilinearly at each texel centre otherwise.
    ///
    /// Errors: [`Error::InvalidParameter`] for a zero or non-finite `u`.
    pub fn inverted(&self, u: Vec3) -> Result<Equirect> {
        let u = unit_normal(u)?;
        let (w, h) = (self.width, self.height);
        let exact_axis = match axis_of(u) {
            Some(2) if w % 2 == 1 => None,
            other => other,
        };
        let mut texels = Vec::with_capacity(w * h);
        for j in 0..h {
            for i in 0..w {
                let texel = match exact_axis {
                    // x ↦ −x: u ↦ 1 − u, column i ↦ W − 1 − i.
                    Some(0) => self.texels[j * w + (w - 1 - i)],
                    // y ↦ −y: v ↦ 1 − v, row j ↦ H − 1 − j.
                    Some(1) => self.texels[(h - 1 - j) * w + i],
                    // z ↦ −z: u ↦ 1/2 − u, column i ↦ W/2 − 1 − i (mod W), W even.
                    Some(_) => self.texels[j * w + (w + w / 2 - 1 - i) % w],
                    None => {
                        let d = Equirect::direction(
                            (i as f32 + 0.5) / w as f32,
                            j as f32 / (h - 1) as f32,
                        );
                        sanitize(self.sample(mirror(d, u)))
                    }
                };
                texels.push(texel);
            }
        }
        Ok(Equirect {
            width: w,
            height: h,
            texels,
            prefiltered: OnceLock::new(),
        })
    }
}

/// `(u, v)` of a direction of any length; a zero or NaN direction gives NaN `u` (and
/// any `v`), which the sampler maps to a valid texel.
#[inline(always)]
fn uv(dir: Vec3) -> (f32, f32) {
    // Scale so the largest component is 1: no overflow or underflow in the hypotenuse.
    let d = dir / dir.abs().max_element();
    let mut u = fastmath::atan2(d.x, -d.z) * (1.0 / TAU);
    if u < 0.0 {
        u += 1.0;
    }
    if u >= 1.0 {
        u = 0.0;
    }
    let v = fastmath::atan2((d.x * d.x + d.z * d.z).sqrt(), d.y) * (1.0 / PI);
    (u, v)
}

fn check_size(width: usize, height: usize, limits: &Limits) -> Result<()> {
    if width == 0 || height < 2 {
        return Err(Error::Image {
            what: "equirect".into(),
            message: format!(
                "is {width}×{height}; an equirectangular map needs a width of 1 or more and a height of 2 or more"
            ),
        });
    }
    if width > limits.max_equirect_width as usize {
        return Err(Error::TooLarge {
            what: "equirect width",
            got: width as u64,
            limit: u64::from(limits.max_equirect_width),
        });
    }
    if height > limits.max_equirect_height as usize {
        return Err(Error::TooLarge {
            what: "equirect height",
            got: height as u64,
            limit: u64::from(limits.max_equirect_height),
        });
    }
    Ok(())
}
