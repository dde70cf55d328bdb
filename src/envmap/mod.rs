//! Environment maps: where refracted and reflected rays find their colour.
//!
//! Owns: cube maps ([`CubeMap`], six square faces in the OpenGL order and
//! orientation `px nx py ny pz nz`), equirectangular maps ([`Equirect`]), the
//! procedural default [`CubeMap::grid`], decoding PNG / JPEG / Radiance HDR / OpenEXR bytes
//! ([`load_cube_images`], [`load_equirect_image`]), bilinear sampling that is
//! continuous across cube seams and corners, prefiltered (trilinear, mip-mapped)
//! look-ups for a cone of directions, resampling to another resolution (the map
//! resolutions of the paper's Fig. 4), and the pre-inversion of Sec. 6
//! ([`Environment::inverted`]: `E'(d) = E(M_u d)` with `M_u = I − 2uuᵀ`), which lets
//! refraction reuse reflection machinery. The sRGB curve lives in [`color`].
//!
//! Colour is linear-light `f32` RGB everywhere in this module: sRGB PNG/JPEG input
//! is decoded with the exact piecewise curve, HDR input is kept linear, and every
//! stored texel is finite and non-negative (NaN becomes 0, negatives 0, huge values
//! are clamped to [`MAX_RADIANCE`]), so no look-up returns NaN.
//!
//! Conventions (the reference renderer's, see `renders/README.md` of the shared
//! reference data):
//! - Cube face table, major axis and `(sc, tc, ma)`: +X `(−z, −y, x)`, −X `(+z, −y, x)`,
//!   +Y `(+x, +z, y)`, −Y `(+x, −z, y)`, +Z `(+x, −y, z)`, −Z `(−x, −y, z)`;
//!   `s = (sc/|ma| + 1)/2` is the image column from the left, `t = (tc/|ma| + 1)/2`
//!   the row from the top; texel `(i, j)` has its centre at `((i+0.5)/N, (j+0.5)/N)`.
//! - Equirect: `u = atan2(x, −z)/2π` wrapped to `[0, 1)`, `v = acos(y)/π`; columns at
//!   `(i + 0.5)/W`, rows at `j/(H − 1)` (the first and last rows lie on the poles).
//!
//! Contact points: the renderer calls [`Environment::sample`] /
//! [`Environment::sample_cone`] in its hot loop (allocation-free), builds the `scene`
//! environment with [`CubeMap::from_faces`], and writes PNGs with
//! [`color::linear_to_srgb8`]. The library reads bytes only; the CLI reads files.

pub mod color;
mod cube;
mod equirect;
mod fastmath;
mod grid;
mod load;

pub use cube::{Built, CubeMap, Face, face_coords, face_direction};
pub use equirect::Equirect;
pub use load::{
    decode_image, image_size, load_cube_images, load_cube_images_with, load_equirect_image,
    load_equirect_image_with,
};

use glam::Vec3;

use crate::error::{Error, Result};

/// The largest radiance a texel may hold; larger values (and `+∞`) are clamped to it
/// on construction, so that sums of a few weighted texels stay finite.
pub const MAX_RADIANCE: f32 = 1.0e30;

/// The map resolutions compared in Fig. 4 of the paper (`N×N` per cube face).
pub const FIG4_RESOLUTIONS: [usize; 4] = [50, 100, 200, 400];

/// Size limits applied to images before they are decoded or built.
///
/// ```
/// use lensfit::envmap::Limits;
/// let server = Limits { max_face_size: 1024, ..Limits::default() };
/// assert_eq!(Limits::default().max_face_size, 8192);
/// assert!(server.max_face_size < Limits::default().max_face_size);
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Largest side of a cube face, in texels (default 8192).
    pub max_face_size: u32,
    /// Largest width of an equirectangular map (default 16384).
    pub max_equirect_width: u32,
    /// Largest height of an equirectangular map (default 8192).
    pub max_equirect_height: u32,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_face_size: 8192,
            max_equirect_width: 16384,
            max_equirect_height: 8192,
        }
    }
}

/// A linear-light RGB image with finite, non-negative `f32` texels, row 0 at the top.
///
/// Cube faces ([`FaceImage`]) and decoded equirectangular maps are both this type.
///
/// ```
/// use lensfit::envmap::LinearImage;
/// let img = LinearImage::new(2, 1, vec![0.0, 0.5, 1.0, f32::NAN, -1.0, 2.0]).unwrap();
/// assert_eq!(img.get(1, 0), Some(glam::Vec3::new(0.0, 0.0, 2.0))); // NaN, −1 → 0
/// assert!(LinearImage::new(2, 2, vec![0.0; 3]).is_err());
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct LinearImage {
    width: usize,
    height: usize,
    texels: Vec<Vec3>,
}

/// One cube face: a square [`LinearImage`].
pub type FaceImage = LinearImage;

impl LinearImage {
    /// An image from interleaved linear RGB (`rgb.len() == 3·width·height`), row-major from
    /// the top row.
    ///
    /// Errors: [`Error::Image`] for a zero width or height, [`Error::InvalidParameter`]
    /// when the buffer length does not match. Non-finite or negative values are made
    /// finite and non-negative (see the module docs).
    pub fn new(width: usize, height: usize, rgb: Vec<f32>) -> Result<LinearImage> {
        let count = checked_area(width, height)?;
        if Some(rgb.len()) != count.checked_mul(3) {
            return Err(Error::invalid(
                "rgb",
                format!(
                    "a {width}×{height} RGB image needs {} floats, got {}",
                    count.saturating_mul(3),
                    rgb.len()
                ),
            ));
        }
        let texels = rgb
            .chunks_exact(3)
            .map(|c| sanitize(Vec3::new(c[0], c[1], c[2])))
            .collect();
        Ok(LinearImage {
            width,
            height,
            texels,
        })
    }

    /// An image from row-major texels.
    ///
    /// Errors as [`LinearImage::new`].
    pub fn from_texels(width: usize, height: usize, mut texels: Vec<Vec3>) -> Result<LinearImage> {
        let count = checked_area(width, height)?;
        if texels.len() != count {
            return Err(Error::invalid(
                "texels",
                format!(
                    "a {width}×{height} image needs {count} texels, got {}",
                    texels.len()
                ),
            ));
        }
        texels.iter_mut().for_each(|t| *t = sanitize(*t));
        Ok(LinearImage {
            width,
            height,
            texels,
        })
    }

    /// An image whose texel `(column, row)` is `f(column, row)`.
    ///
    /// Errors: [`Error::Image`] for a zero width or height, [`Error::TooLarge`] when
    /// `width·height` overflows.
    pub fn from_fn(
        width: usize,
        height: usize,
        mut f: impl FnMut(usize, usize) -> Vec3,
    ) -> Result<LinearImage> {
        let count = checked_area(width, height)?;
        let mut texels = Vec::with_capacity(count);
        for j in 0..height {
            for i in 0..width {
                texels.push(sanitize(f(i, j)));
            }
        }
        Ok(LinearImage {
            width,
            height,
            texels,
        })
    }

    /// Width in texels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in texels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The texels, row-major from the top row.
    pub fn texels(&self) -> &[Vec3] {
        &self.texels
    }

    /// The texel at `(column, row)`, or `None` outside the image.
    pub fn get(&self, column: usize, row: usize) -> Option<Vec3> {
        if column >= self.width || row >= self.height {
            return None;
        }
        self.texels.get(row * self.width + column).copied()
    }

    /// The texels, row-major from the top row, consuming the image.
    pub fn into_texels(self) -> Vec<Vec3> {
        self.texels
    }

    /// Encodes the image as 8-bit sRGB, interleaved RGB, row-major (for writing a PNG).
    pub fn to_srgb8(&self) -> Vec<u8> {
        self.texels
            .iter()
            .flat_map(|&t| color::encode_rgb8(t))
            .collect()
    }
}

fn checked_area(width: usize, height: usize) -> Result<usize> {
    if width == 0 || height == 0 {
        return Err(Error::Image {
            what: "image".into(),
            message: format!("has zero size ({width}×{height})"),
        });
    }
    width.checked_mul(height).ok_or(Error::TooLarge {
        what: "pixels",
        got: u64::MAX,
        limit: usize::MAX as u64,
    })
}

/// Makes a texel finite and non-negative: NaN → 0, negatives → 0, above
/// [`MAX_RADIANCE`] (including `+∞`) → [`MAX_RADIANCE`].
#[inline]
pub(crate) fn sanitize(v: Vec3) -> Vec3 {
    Vec3::new(
        clamp_nan_low(v.x, 0.0, MAX_RADIANCE),
        clamp_nan_low(v.y, 0.0, MAX_RADIANCE),
        clamp_nan_low(v.z, 0.0, MAX_RADIANCE),
    )
}

/// `x` clamped to `[lo, hi]`, with NaN mapped to `lo` (unlike `f32::clamp`, which keeps
/// NaN): what turns any input into a valid texel coordinate. Needs `lo ≤ hi`.
#[inline(always)]
#[allow(clippy::manual_clamp)] // `f32::max` returns the non-NaN operand; `clamp` would keep NaN.
pub(crate) fn clamp_nan_low(x: f32, lo: f32, hi: f32) -> f32 {
    x.max(lo).min(hi)
}

/// The mirror `M_u d = d − 2(u·d)u` for a unit `u`.
#[inline]
pub fn mirror(d: Vec3, u: Vec3) -> Vec3 {
    d - 2.0 * u.dot(d) * u
}

/// Validates a plane normal for [`Environment::inverted`]: finite and non-zero, returned
/// unit length.
fn unit_normal(u: Vec3) -> Result<Vec3> {
    if !u.is_finite() {
        return Err(Error::invalid("normal", format!("must be finite, got {u}")));
    }
    u.try_normalize()
        .ok_or_else(|| Error::invalid("normal", format!("must be non-zero, got {u}")))
}

/// The coordinate axis (0, 1, 2) a unit normal lies along, if its other two components
/// are below `1e-6` — close enough that the exact face permutation differs from the
/// true mirror by under `2e-6` rad, far below a texel.
fn axis_of(u: Vec3) -> Option<usize> {
    const TOL: f32 = 1.0e-6;
    let a = u.abs();
    if a.y <= TOL && a.z <= TOL {
        Some(0)
    } else if a.x <= TOL && a.z <= TOL {
        Some(1)
    } else if a.x <= TOL && a.y <= TOL {
        Some(2)
    } else {
        None
    }
}

/// An environment map: a cube map or an equirectangular image.
///
/// ```
/// use lensfit::envmap::{CubeMap, Environment};
/// use glam::Vec3;
/// let env = Environment::Cube(CubeMap::from_fn(16, |d| Vec3::splat(0.5 + 0.5 * d.y)).unwrap());
/// let up = env.sample(Vec3::Y);
/// assert!((up.x - 1.0).abs() < 0.01);
/// // Pre-inverted about the plane y = 0, "up" looks down.
/// let inv = env.inverted(Vec3::Y).unwrap();
/// assert!((inv.sample(Vec3::Y) - env.sample(-Vec3::Y)).abs().max_element() < 1e-6);
/// ```
#[derive(Clone, Debug)]
pub enum Environment {
    /// Six square faces, `px nx py ny pz nz`.
    Cube(CubeMap),
    /// A latitude–longitude image.
    Equirect(Equirect),
}

impl Default for Environment {
    /// The procedural [`CubeMap::grid`] at 256×256 per face.
    fn default() -> Self {
        Environment::Cube(CubeMap::default())
    }
}

impl Environment {
    /// What of its cube has been built so far ([`CubeMap::built`]): the cube map's own,
    /// or the filtering cube of an equirectangular image (nothing until the first
    /// filtered look-up).
    pub fn built(&self) -> Built {
        match self {
            Environment::Cube(c) => c.built(),
            Environment::Equirect(e) => e.prefiltered_built(),
        }
    }

    /// Bilinear look-up at the finest level: the linear RGB radiance arriving from
    /// direction `dir` (any length; a zero or non-finite direction gives some texel's
    /// value, never NaN). Allocation-free.
    #[inline]
    pub fn sample(&self, dir: Vec3) -> Vec3 {
        match self {
            Environment::Cube(c) => c.sample(dir),
            Environment::Equirect(e) => e.sample(dir),
        }
    }

    /// Prefiltered look-up: the mean radiance over a cone of half-angle `half_angle`
    /// (radians) about `dir`, approximated trilinearly from mip levels. A half-angle at or
    /// below a texel's gives [`Environment::sample`].
    #[inline]
    pub fn sample_cone(&self, dir: Vec3, half_angle: f32) -> Vec3 {
        match self {
            Environment::Cube(c) => c.sample_cone(dir, half_angle),
            Environment::Equirect(e) => e.sample_cone(dir, half_angle),
        }
    }

    /// The half-angle at or below which [`Environment::sample_cone`] reads the finest
    /// level wherever the cone points (it is then [`Environment::sample`], bit for bit).
    pub fn unfiltered_below(&self) -> f32 {
        match self {
            Environment::Cube(c) => cube::NARROWEST_TEXEL / c.resolution() as f32,
            Environment::Equirect(e) => e.unfiltered_below(),
        }
    }

    /// Builds whatever [`Environment::sample_cone`] builds on first use (a cube map's mip
    /// chain, an equirect's prefiltered cube map), so that the first look-ups of a
    /// parallel render do not wait on it.
    pub fn prepare(&self) {
        match self {
            Environment::Cube(c) => c.prepare(),
            Environment::Equirect(e) => {
                e.prefilter().prepare();
            }
        }
    }

    /// Builds now what the first finest-level look-ups toward `dirs` would build (a
    /// procedural cube map's faces: [`CubeMap::prepare_faces`]); nothing for the others.
    pub fn prepare_toward(&self, dirs: impl IntoIterator<Item = Vec3>) {
        if let Environment::Cube(c) = self {
            c.prepare_faces(dirs);
        }
    }

    /// The pre-inverted environment `E'(d) = E(M_u d)`, `M_u = I − 2uuᵀ` (Sec. 6).
    ///
    /// Exact (a permutation of texels) when `u` is a coordinate axis; resampled
    /// otherwise. `u` need not be unit length. Errors: [`Error::InvalidParameter`] for a
    /// zero or non-finite `u`.
    pub fn inverted(&self, u: Vec3) -> Result<Environment> {
        Ok(match self {
            Environment::Cube(c) => Environment::Cube(c.inverted(u)?),
            Environment::Equirect(e) => Environment::Equirect(e.inverted(u)?),
        })
    }
}
