//! Cube maps: six square faces with a mip chain, each level stored with a one-texel
//! border filled from the neighbouring faces so that a bilinear look-up never needs
//! to know about seams.

use std::sync::{Arc, OnceLock};

use glam::{Vec3, Vec3A};

use super::{
    FaceImage, Limits, axis_of, clamp_nan_low, fastmath, grid, mirror, sanitize, unit_normal,
};
use crate::error::{Error, Result};

/// A cube face, in the OpenGL order `px nx py ny pz nz`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Face {
    /// +X.
    Px = 0,
    /// −X.
    Nx = 1,
    /// +Y.
    Py = 2,
    /// −Y.
    Ny = 3,
    /// +Z.
    Pz = 4,
    /// −Z.
    Nz = 5,
}

impl Face {
    /// All faces in order.
    pub const ALL: [Face; 6] = [Face::Px, Face::Nx, Face::Py, Face::Ny, Face::Pz, Face::Nz];

    /// The face's position in [`Face::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The face at a position in [`Face::ALL`].
    pub fn from_index(index: usize) -> Option<Face> {
        Face::ALL.get(index).copied()
    }

    /// The face's file-name stem: `px`, `nx`, `py`, `ny`, `pz` or `nz`.
    pub fn name(self) -> &'static str {
        ["px", "nx", "py", "ny", "pz", "nz"][self.index()]
    }

    /// The major axis (0 = x, 1 = y, 2 = z).
    pub fn axis(self) -> usize {
        self.index() / 2
    }

    /// Whether the face looks down the positive half of its axis.
    pub fn is_positive(self) -> bool {
        self.index() % 2 == 0
    }
}

/// The face a direction falls on and the face coordinates `(s, t)` in `[0, 1]²`
/// (`s` the column from the left, `t` the row from the top), by the OpenGL table.
///
/// Ties between faces go to x before y before z. Returns `None` for a zero or
/// non-finite direction.
///
/// ```
/// use lensfit::envmap::{face_coords, Face};
/// use glam::{Vec3, Vec3A};
/// // +X: (sc, tc, ma) = (−z, −y, x).
/// let (face, s, t) = face_coords(Vec3::new(2.0, -1.0, 0.5)).unwrap();
/// assert_eq!(face, Face::Px);
/// assert_eq!((s, t), ((-0.25 + 1.0) / 2.0, (0.5 + 1.0) / 2.0));
/// ```
pub fn face_coords(dir: Vec3) -> Option<(Face, f32, f32)> {
    if !dir.is_finite() || dir == Vec3::ZERO {
        return None;
    }
    let (f, a, b) = project(dir);
    Some((Face::from_index(f)?, (a + 1.0) * 0.5, (b + 1.0) * 0.5))
}

/// The point of face `face` at face coordinates `(s, t)`: a direction (not unit) whose
/// major component is ±1. The inverse of [`face_coords`].
pub fn face_direction(face: Face, s: f32, t: f32) -> Vec3 {
    plane_point(face.index(), 2.0 * s - 1.0, 2.0 * t - 1.0)
}

/// `N` × the half-angle of the narrowest cone that reads a coarser level than 0 anywhere
/// on a face: where the level is `log2(half_angle · N · (1 + a² + b²)^{3/4})`, largest at
/// a face's corners (`a² + b² = 2`), `3^{-3/4}`.
pub(super) const NARROWEST_TEXEL: f32 = 0.438_691_34;

/// The fractional mip level [`CubeMap::sample_cone`] uses for a cone about `dir` on a map
/// of `n`² texels per face (≤ 0: level 0), without the map.
pub(super) fn cone_lod_at(n: usize, dir: Vec3, half_angle: f32) -> f32 {
    let (_, a, b) = project(dir);
    lod_at(n, half_angle, a, b)
}

/// `log2(half_angle · N · (1 + a² + b²)^{3/4})`: the cone's diameter in level-0 texels
/// at face-plane point `(a, b)` of a map of `N`² texels per face.
#[inline(always)]
fn lod_at(n: usize, half_angle: f32, a: f32, b: f32) -> f32 {
    let r = (1.0 + a * a + b * b).sqrt();
    fastmath::log2(half_angle * n as f32 * r * r.sqrt())
}

/// `(face, sc/|ma|, tc/|ma|)` of a direction. A zero or NaN direction gives NaN
/// coordinates, which the samplers clamp to a valid texel.
#[inline(always)]
fn project(d: Vec3) -> (usize, f32, f32) {
    let (ax, ay, az) = (d.x.abs(), d.y.abs(), d.z.abs());
    if ax >= ay && ax >= az {
        let inv = 1.0 / ax;
        if d.x > 0.0 {
            (0, -d.z * inv, -d.y * inv)
        } else {
            (1, d.z * inv, -d.y * inv)
        }
    } else if ay >= az {
        let inv = 1.0 / ay;
        if d.y > 0.0 {
            (2, d.x * inv, d.z * inv)
        } else {
            (3, d.x * inv, -d.z * inv)
        }
    } else {
        let inv = 1.0 / az;
        if d.z > 0.0 {
            (4, d.x * inv, -d.y * inv)
        } else {
            (5, -d.x * inv, -d.y * inv)
        }
    }
}

/// `(sc/|ma|, tc/|ma|)` of a direction on a given face (whether or not it is the major one).
fn project_on(face: usize, d: Vec3) -> (f32, f32) {
    let (sc, tc, ma) = match face {
        0 => (-d.z, -d.y, d.x),
        1 => (d.z, -d.y, d.x),
        2 => (d.x, d.z, d.y),
        3 => (d.x, -d.z, d.y),
        4 => (d.x, -d.y, d.z),
        _ => (-d.x, -d.y, d.z),
    };
    (sc / ma.abs(), tc / ma.abs())
}

/// The point `(sc, tc) = (a, b)` on the plane `|ma| = 1` of a face.
#[inline]
fn plane_point(face: usize, a: f32, b: f32) -> Vec3 {
    match face {
        0 => Vec3::new(1.0, -b, -a),
        1 => Vec3::new(-1.0, -b, a),
        2 => Vec3::new(a, 1.0, b),
        3 => Vec3::new(a, -1.0, -b),
        4 => Vec3::new(a, -b, 1.0),
        _ => Vec3::new(-a, -b, -1.0),
    }
}

/// Face-plane coordinate (`2s − 1`) of the centre of texel `i` of `n`.
#[inline]
fn centre(i: usize, n: usize) -> f32 {
    (2.0 * i as f32 + 1.0) / n as f32 - 1.0
}

/// One mip level: six `n×n` faces, each stored `(n+2)×(n+2)` with its border, as
/// 16-byte-aligned texels so a bilinear look-up is four aligned loads and SIMD lerps.
///
/// A level of the procedural grid builds each face on its first look-up (with its border,
/// from the grid's texels along the neighbouring faces' edges): a frame reads only the
/// faces its rays point at, often one. Every other level has all six from the start.
#[derive(Clone, Debug)]
struct Level {
    n: usize,
    faces: [OnceLock<Box<[Vec3A]>>; 6],
    /// Where a face not built yet comes from (`None`: every face is built).
    source: Option<Arc<grid::GridRows>>,
}

impl Level {
    /// The procedural grid ([`grid::GridRows`]), each face built on first use.
    fn grid(n: usize) -> Level {
        Level {
            n,
            faces: Default::default(),
            source: Some(Arc::new(grid::GridRows::new(n))),
        }
    }

    /// A level from six interior faces (`6·n·n` texels, face-major, row-major), borders filled.
    fn from_interior(n: usize, interior: &[Vec3]) -> Level {
        let s = n + 2;
        // Serial: this also builds levels on first use, from within a frame's tiles (a
        // parallel fill there could run another tile on this thread while it waits).
        let mut blocks: [Box<[Vec3A]>; 6] = std::array::from_fn(|f| {
            let mut block = vec![Vec3A::ZERO; s * s].into_boxed_slice();
            for j in 0..n {
                let src = interior
                    .get((f * n + j) * n..(f * n + j + 1) * n)
                    .unwrap_or(&[]);
                let dst = (j + 1) * s + 1;
                for (d, &v) in block[dst..dst + n].iter_mut().zip(src) {
                    *d = v.into();
                }
            }
            block
        });
        for f in 0..6 {
            let border = border_texels(n, f, |g, i, j| {
                blocks[g]
                    .get((j + 1) * s + i + 1)
                    .map_or(Vec3::ZERO, |&t| t.into())
            });
            for (k, v) in border {
                blocks[f][k] = v.into();
            }
        }
        Level {
            n,
            faces: blocks.map(OnceLock::from),
            source: None,
        }
    }

    /// Face `face`'s `(n+2)²` block, built now if it is not yet.
    #[inline(always)]
    fn block(&self, face: usize) -> &[Vec3A] {
        match self.faces.get(face) {
            Some(cell) => match cell.get() {
                Some(block) => block,
                None => self.build(face, cell),
            },
            None => &[],
        }
    }

    /// Builds a grid face and its border (serially: this runs within a frame's tiles, see
    /// [`Level::from_interior`]). Tiles that want it meanwhile wait for it.
    #[cold]
    #[inline(never)]
    fn build<'a>(&'a self, face: usize, cell: &'a OnceLock<Box<[Vec3A]>>) -> &'a [Vec3A] {
        cell.get_or_init(|| {
            let (n, s) = (self.n, self.n + 2);
            let mut block = vec![Vec3A::ZERO; s * s].into_boxed_slice();
            let Some(rows) = &self.source else {
                return block;
            };
            for j in 0..n {
                let dst = (j + 1) * s + 1;
                rows.row(face, j, 0, &mut block[dst..dst + n]);
            }
            // The neighbours' texels that the border interpolates, texel by texel: the
            // same values their own faces hold (a texel of the grid does not depend on
            // the rest of its row).
            let border = border_texels(n, face, |g, i, j| {
                let mut t = [Vec3::ZERO];
                rows.row(g, j, i, &mut t);
                t[0]
            });
            for (k, v) in border {
                block[k] = v.into();
            }
            block
        })
    }

    /// Interior texel `(i, j)`, `i, j < n`.
    #[inline]
    fn interior(&self, face: usize, i: usize, j: usize) -> Vec3 {
        let s = self.n + 2;
        self.block(face)[(j + 1) * s + i + 1].into()
    }

    /// The interior texels of all faces, face-major, row-major.
    fn interior_texels(&self) -> Vec<Vec3> {
        let n = self.n;
        let mut out = Vec::with_capacity(6 * n * n);
        for f in 0..6 {
            out.extend(self.face_texels(f));
        }
        out
    }

    /// The interior texels of one face, row-major.
    fn face_texels(&self, face: usize) -> impl Iterator<Item = Vec3> + '_ {
        let (n, s) = (self.n, self.n + 2);
        let block = self.block(face);
        (0..n).flat_map(move |j| {
            let start = (j + 1) * s + 1;
            block[start..start + n].iter().map(|&t| Vec3::from(t))
        })
    }

    /// Bilinear look-up at face-plane coordinates `(a, b)` using the borders: continuous
    /// across seams. Any input, NaN included, lands on valid texels.
    #[inline(always)]
    fn bilinear(&self, face: usize, a: f32, b: f32) -> Vec3 {
        let n = self.n as f32;
        // Padded texel coordinates: interior texel i has its centre at i + 1.5. NaN → 0.
        let x = clamp_nan_low((a + 1.0) * (0.5 * n) + 0.5, 0.0, n + 1.0);
        let y = clamp_nan_low((b + 1.0) * (0.5 * n) + 0.5, 0.0, n + 1.0);
        let x0 = (x as usize).min(self.n);
        let y0 = (y as usize).min(self.n);
        let fx = x - x0 as f32;
        let fy = y - y0 as f32;
        let s = self.n + 2;
        let texels = self.block(face);
        let base = y0 * s + x0;
        // x0, y0 ≤ n, so base + s + 1 stays within the face's (n+2)² block.
        let top = &texels[base..base + 2];
        let bottom = &texels[base + s..base + s + 2];
        let top = top[0].lerp(top[1], fx);
        let bottom = bottom[0].lerp(bottom[1], fx);
        top.lerp(bottom, fy).into()
    }
    /// The next coarser level (`max(1, n/2)` per side), by area averaging in face-plane
    /// coordinates (exact 2×2 means for even sizes).
    fn downsampled(&self) -> Level {
        let n = self.n;
        let m = (n / 2).max(1);
        let weights = area_weights(n, m);
        let mut interior = Vec::with_capacity(6 * m * m);
        let mut rows = vec![[0.0f64; 3]; m * n]; // (output column, input row)
        for f in 0..6 {
            for j in 0..n {
                for (k, w) in weights.iter().enumerate() {
                    let mut acc = [0.0f64; 3];
                    for &(i, wi) in w {
                        let t = self.interior(f, i, j);
                        acc[0] += wi * f64::from(t.x);
                        acc[1] += wi * f64::from(t.y);
                        acc[2] += wi * f64::from(t.z);
                    }
                    rows[k * n + j] = acc;
                }
            }
            for w in &weights {
                for k in 0..m {
                    let mut acc = [0.0f64; 3];
                    for &(j, wj) in w {
                        let r = rows[k * n + j];
                        acc[0] += wj * r[0];
                        acc[1] += wj * r[1];
                        acc[2] += wj * r[2];
                    }
                    interior.push(Vec3::new(acc[0] as f32, acc[1] as f32, acc[2] as f32));
                }
            }
        }
        Level::from_interior(m, &interior)
    }
}

/// Bilinear look-up within one face's interior, clamping at its edges, of the texels
/// `interior(face, i, j)` of an `n`-texel face (what fills the borders, which it never
/// reads).
fn bilinear_interior(
    n: usize,
    face: usize,
    a: f32,
    b: f32,
    interior: &impl Fn(usize, usize, usize) -> Vec3,
) -> Vec3 {
    let hi = (n - 1) as f32;
    let x = clamp_nan_low((a + 1.0) * 0.5 * n as f32 - 0.5, 0.0, hi);
    let y = clamp_nan_low((b + 1.0) * 0.5 * n as f32 - 0.5, 0.0, hi);
    let x0 = (x as usize).min(n.saturating_sub(2));
    let y0 = (y as usize).min(n.saturating_sub(2));
    let x1 = (x0 + 1).min(n - 1);
    let y1 = (y0 + 1).min(n - 1);
    let fx = x - x0 as f32;
    let fy = y - y0 as f32;
    let top = interior(face, x0, y0).lerp(interior(face, x1, y0), fx);
    let bottom = interior(face, x0, y1).lerp(interior(face, x1, y1), fx);
    top.lerp(bottom, fy)
}

/// Face `f`'s one-texel border of an `n`-texel level whose interior texels are
/// `interior(face, i, j)`, as (index in the face's `(n+2)²` block, value): an edge texel
/// takes the value of the neighbouring face at the direction through its (virtual) centre
/// on the extended face plane; a corner texel the mean of the two other faces at the
/// direction through its virtual centre (which lies on their shared seam).
fn border_texels(
    n: usize,
    f: usize,
    interior: impl Fn(usize, usize, usize) -> Vec3,
) -> Vec<(usize, Vec3)> {
    let s = n + 2;
    let nf = n as f32;
    // Padded coordinate p ↦ face-plane coordinate of its centre: 2(p − 0.5)/n − 1.
    let plane = |p: usize| (2.0 * p as f32 - 1.0) / nf - 1.0;
    let mut out = Vec::with_capacity(4 * n + 4);
    for k in 1..=n {
        for (x, y) in [(k, 0), (k, n + 1), (0, k), (n + 1, k)] {
            let d = plane_point(f, plane(x), plane(y));
            let (g, a, b) = project(d);
            out.push((y * s + x, bilinear_interior(n, g, a, b, &interior)));
        }
    }
    for (x, y) in [(0, 0), (n + 1, 0), (0, n + 1), (n + 1, n + 1)] {
        // The virtual corner centre lies on the seam of the two other faces that meet at
        // this cube corner, half a texel from the corner: take the mean of both faces
        // there (each clamped to its edge, so the two half-texel offsets cancel to first
        // order).
        let (a, b) = (plane(x), plane(y));
        let p = plane_point(f, a, b);
        let c = plane_point(f, a.signum(), b.signum());
        let mut sum = Vec3::ZERO;
        for axis in (0..3).filter(|&k| k != f / 2) {
            let g = 2 * axis + usize::from(c[axis] < 0.0);
            let (ga, gb) = project_on(g, p);
            sum += bilinear_interior(n, g, ga, gb, &interior);
        }
        out.push((y * s + x, sum * 0.5));
    }
    out
}

/// Box-filter weights from `n` cells to `m ≤ n` cells covering the same interval: for each
/// output cell, the input cells it overlaps and the overlap as a fraction of its width.
fn area_weights(n: usize, m: usize) -> Vec<Vec<(usize, f64)>> {
    let r = n as f64 / m as f64;
    (0..m)
        .map(|k| {
            let lo = k as f64 * r;
            let hi = (k + 1) as f64 * r;
            let first = lo.floor() as usize;
            let last = (hi.ceil() as usize).min(n);
            (first..last)
                .filter_map(|i| {
                    let overlap = hi.min(i as f64 + 1.0) - lo.max(i as f64);
                    (overlap > 1e-12).then_some((i, overlap / r))
                })
                .collect()
        })
        .collect()
}

/// What part of a cube map has been built ([`CubeMap::built`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Built {
    /// Faces of level 0 (of 6).
    pub faces: usize,
    /// Mip levels below level 0.
    pub mip_levels: usize,
}

/// A cube map: six square faces (`px nx py ny pz nz`, OpenGL table) of linear RGB, with
/// a mip chain down to 1×1 per face (built on first use, see [`CubeMap::prepare`]).
///
/// ```
/// use lensfit::envmap::CubeMap;
/// use glam::{Vec3, Vec3A};
/// let map = CubeMap::grid(64).unwrap();
/// assert_eq!(map.resolution(), 64);
/// assert_eq!(map.levels(), 7); // 64, 32, …, 1
/// let c = map.sample(Vec3::new(0.3, -0.2, 1.0));
/// assert!(c.is_finite());
/// ```
#[derive(Clone, Debug)]
pub struct CubeMap {
    /// Level 0.
    base: Level,
    /// Levels 1.. (each `max(1, n/2)` of the previous), down to 1×1, built on first use:
    /// only the prefiltered look-ups read them, and a frame that makes none (every
    /// refraction model's hot loop samples level 0) does not pay for them.
    mips: std::sync::OnceLock<Vec<Level>>,
}

impl Default for CubeMap {
    /// The procedural [`CubeMap::grid`] at 256×256 per face.
    fn default() -> Self {
        CubeMap {
            base: Level::grid(256),
            mips: std::sync::OnceLock::new(),
        }
    }
}

impl CubeMap {
    /// What has been built so far: level 0's faces (a procedural grid builds a face on
    /// its first look-up) and the mip levels below it (built on the first filtered
    /// look-up, all at once).
    pub fn built(&self) -> Built {
        Built {
            faces: self.base.faces.iter().filter(|f| f.get().is_some()).count(),
            mip_levels: self.mips.get().map_or(0, Vec::len),
        }
    }

    /// A cube map from six faces in the order `px nx py ny pz nz` (linear RGB), with the
    /// default [`Limits`].
    ///
    /// Errors: [`Error::Image`] when a face is not square or the faces differ in size
    /// (the message names the face), [`Error::TooLarge`] above the limit.
    pub fn from_faces(faces: [FaceImage; 6]) -> Result<CubeMap> {
        CubeMap::from_faces_with(faces, &Limits::default())
    }

    /// [`CubeMap::from_faces`] with explicit limits.
    pub fn from_faces_with(faces: [FaceImage; 6], limits: &Limits) -> Result<CubeMap> {
        let n = check_faces(
            faces
                .iter()
                .map(|f| (f.width(), f.height()))
                .collect::<Vec<_>>()
                .as_slice(),
            limits,
        )?;
        let mut interior = Vec::with_capacity(6 * n * n);
        for face in faces {
            interior.extend(face.into_texels());
        }
        Ok(CubeMap::build(n, interior))
    }

    /// A cube map of `resolution`² texels per face whose texel `(i, j)` of each face is
    /// `f` of the unit direction through its centre (point sampling).
    ///
    /// Errors: [`Error::InvalidParameter`] for a resolution of 0 or above the default
    /// [`Limits::max_face_size`].
    ///
    /// ```
    /// use lensfit::envmap::CubeMap;
    /// use glam::{Vec3, Vec3A};
    /// let sky = CubeMap::from_fn(32, |d| Vec3::new(0.2, 0.4, 1.0) * d.y.max(0.0)).unwrap();
    /// assert!(sky.sample(Vec3::Y).z > 0.99);
    /// assert_eq!(sky.sample(-Vec3::Y), Vec3::ZERO);
    /// ```
    pub fn from_fn(resolution: usize, f: impl Fn(Vec3) -> Vec3) -> Result<CubeMap> {
        let n = check_resolution(resolution)?;
        let mut interior = Vec::with_capacity(6 * n * n);
        for face in 0..6 {
            for j in 0..n {
                for i in 0..n {
                    let d = plane_point(face, centre(i, n), centre(j, n)).normalize();
                    interior.push(sanitize(f(d)));
                }
            }
        }
        Ok(CubeMap::build(n, interior))
    }

    /// The procedural default environment: each face its own colour with an 8×8 grid of
    /// alternating light and dark cells and white lines, an upright letter "F" near its
    /// top-left corner (asymmetric, so any flip or rotation of a face shows) and, along the
    /// bottom, one white dot per face index (`px` 1 … `nz` 6). Anti-aliased (4×4
    /// supersampled per texel up to 1024², 2×2 above). Each face is built on its first
    /// look-up, or by [`CubeMap::prepare_faces`]: a frame pays only for the faces it reads.
    ///
    /// Errors: as [`CubeMap::from_fn`].
    pub fn grid(resolution: usize) -> Result<CubeMap> {
        let n = check_resolution(resolution)?;
        Ok(CubeMap {
            base: Level::grid(n),
            mips: std::sync::OnceLock::new(),
        })
    }

    fn build(n: usize, interior: Vec<Vec3>) -> CubeMap {
        CubeMap {
            base: Level::from_interior(n, &interior),
            mips: std::sync::OnceLock::new(),
        }
    }

    /// Builds now, one task a face, the level-0 faces that `dirs` point at (the
    /// procedural grid's faces are otherwise built by their first look-up, which makes
    /// the other tiles that want the face wait). Any other map has them all already.
    pub fn prepare_faces(&self, dirs: impl IntoIterator<Item = Vec3>) {
        use rayon::prelude::*;
        let mut wanted = [false; 6];
        for d in dirs {
            if let Some(w) = wanted.get_mut(project(d).0) {
                *w = true;
            }
        }
        (0..6usize)
            .into_par_iter()
            .filter(|&f| wanted[f])
            .for_each(|f| {
                self.base.block(f);
            });
    }

    /// Builds the mip chain now (it is otherwise built by the first look-up that needs
    /// it: [`CubeMap::sample_level`], [`CubeMap::sample_cone`], [`CubeMap::levels`]).
    pub fn prepare(&self) {
        self.mips();
    }

    /// Levels 1.., built on first use.
    fn mips(&self) -> &[Level] {
        self.mips.get_or_init(|| {
            let mut mips: Vec<Level> = Vec::new();
            loop {
                let prev = mips.last().unwrap_or(&self.base);
                if prev.n <= 1 {
                    break;
                }
                let next = prev.downsampled();
                mips.push(next);
            }
            mips
        })
    }

    /// Texels per face side at level 0.
    pub fn resolution(&self) -> usize {
        self.base.n
    }

    /// Number of mip levels, level 0 included.
    pub fn levels(&self) -> usize {
        1 + self.mips().len()
    }

    /// Texels per face side at `level`, or `None` past the last level.
    pub fn level_resolution(&self, level: usize) -> Option<usize> {
        self.level(level).map(|l| l.n)
    }

    fn level(&self, level: usize) -> Option<&Level> {
        match level {
            0 => Some(&self.base),
            k => self.mips().get(k - 1),
        }
    }

    fn coarsest(&self) -> &Level {
        self.mips().last().unwrap_or(&self.base)
    }

    /// Texel `(i, j)` (column, row) of `face` at level 0, or `None` out of range.
    pub fn texel(&self, face: Face, i: usize, j: usize) -> Option<Vec3> {
        self.level_texel(0, face, i, j)
    }

    /// Texel `(i, j)` of `face` at mip `level`, or `None` out of range.
    pub fn level_texel(&self, level: usize, face: Face, i: usize, j: usize) -> Option<Vec3> {
        let l = self.level(level)?;
        (i < l.n && j < l.n).then(|| l.interior(face.index(), i, j))
    }

    /// One face of level 0 as an image (e.g. to write it as a PNG).
    pub fn face_image(&self, face: Face) -> FaceImage {
        let n = self.base.n;
        let texels = self.base.face_texels(face.index()).collect();
        FaceImage {
            width: n,
            height: n,
            texels,
        }
    }

    /// Bilinear look-up at level 0, continuous across seams and corners. Any `dir` is
    /// accepted: its length does not matter, and a zero or non-finite direction returns
    /// some texel's value (never NaN). Allocation-free.
    #[inline]
    pub fn sample(&self, dir: Vec3) -> Vec3 {
        let (f, a, b) = project(dir);
        self.base.bilinear(f, a, b)
    }

    /// Trilinear look-up at a fractional mip level `lod` (0 = finest; clamped to the
    /// available levels).
    #[inline]
    pub fn sample_level(&self, dir: Vec3, lod: f32) -> Vec3 {
        let (f, a, b) = project(dir);
        self.trilinear(f, a, b, lod)
    }

    /// Prefiltered look-up over a cone of half-angle `half_angle` radians about `dir`.
    ///
    /// The mip level is chosen so that one texel spans the cone's diameter, from the
    /// local texel size (a texel at face coordinates `(a, b)` subtends about
    /// `(2/N)/(1 + a² + b²)^{3/4}` radians); adjacent levels are blended (trilinear).
    /// A cone no wider than a texel gives [`CubeMap::sample`]; one wider than a face
    /// gives the 1×1 level, i.e. the face means, blended bilinearly across faces.
    #[inline]
    pub fn sample_cone(&self, dir: Vec3, half_angle: f32) -> Vec3 {
        let (f, a, b) = project(dir);
        // A cone this narrow reads level 0 wherever it points (a NaN one too): its level
        // is not worked out.
        if half_angle.is_nan() || half_angle * self.base.n as f32 <= NARROWEST_TEXEL {
            return self.base.bilinear(f, a, b);
        }
        let lod = self.lod(half_angle, a, b);
        self.trilinear(f, a, b, lod)
    }

    #[inline]
    fn trilinear(&self, f: usize, a: f32, b: f32, lod: f32) -> Vec3 {
        if lod.is_nan() || lod <= 0.0 {
            return self.base.bilinear(f, a, b);
        }
        let top = self.mips().len() as f32;
        if lod >= top {
            return self.coarsest().bilinear(f, a, b);
        }
        let l0 = lod as usize; // floor, lod > 0
        let frac = lod - l0 as f32;
        let (Some(fine), Some(coarse)) = (self.level(l0), self.level(l0 + 1)) else {
            return self.coarsest().bilinear(f, a, b);
        };
        fine.bilinear(f, a, b).lerp(coarse.bilinear(f, a, b), frac)
    }

    /// This map resampled to `resolution`² texels per face, e.g. the 50, 100, 200 and 400
    /// of the paper's Fig. 4 ([`super::FIG4_RESOLUTIONS`]).
    ///
    /// Each new texel is the mean of `k×k` bilinear samples spread over its area, with
    /// `k = ⌈N_old / N_new⌉` (1 when enlarging, at most 16): an area average when
    /// shrinking, so the smaller maps do not alias.
    ///
    /// Errors: as [`CubeMap::from_fn`].
    pub fn resampled(&self, resolution: usize) -> Result<CubeMap> {
        let m = check_resolution(resolution)?;
        let k = self.base.n.div_ceil(m).clamp(1, 16);
        let inv = 1.0 / (k * k) as f32;
        Ok(CubeMap::from_area_fn(m, |f, a0, a1, b0, b1| {
            let mut acc = Vec3::ZERO;
            for q in 0..k {
                let b = b0 + (b1 - b0) * (q as f32 + 0.5) / k as f32;
                for p in 0..k {
                    let a = a0 + (a1 - a0) * (p as f32 + 0.5) / k as f32;
                    acc += self.base.bilinear(f, a, b);
                }
            }
            acc * inv
        }))
    }

    /// A map of `n`² texels per face (`n ≥ 1`) whose texel covering the face-plane
    /// rectangle `[a0, a1] × [b0, b1]` of face `f` is `texel(f, a0, a1, b0, b1)`.
    pub(super) fn from_area_fn(
        n: usize,
        texel: impl Fn(usize, f32, f32, f32, f32) -> Vec3,
    ) -> CubeMap {
        let edge = |i: usize| 2.0 * i as f32 / n as f32 - 1.0;
        let mut interior = Vec::with_capacity(6 * n * n);
        for f in 0..6 {
            for j in 0..n {
                for i in 0..n {
                    interior.push(sanitize(texel(
                        f,
                        edge(i),
                        edge(i + 1),
                        edge(j),
                        edge(j + 1),
                    )));
                }
            }
        }
        CubeMap::build(n, interior)
    }

    /// The (non-unit) direction through face-plane point `(a, b)` = `(2s − 1, 2t − 1)` of
    /// face index `f`.
    pub(super) fn plane_direction(f: usize, a: f32, b: f32) -> Vec3 {
        plane_point(f, a, b)
    }

    #[inline(always)]
    fn lod(&self, half_angle: f32, a: f32, b: f32) -> f32 {
        lod_at(self.base.n, half_angle, a, b)
    }

    /// The pre-inverted map `E'(d) = E(M_u d)`, `M_u = I − 2uuᵀ` (Sec. 6 of the paper), so
    /// that a refraction `s' = M_u s'_r` can be looked up as `E'(s'_r)`.
    ///
    /// For `u = ±x, ±y, ±z` this is exact: a permutation and flip of faces, texel for
    /// texel, at every mip level (for `±y`, `py` and `ny` swap and every face is flipped
    /// vertically). For any other `u` each level-0 texel is a bilinear look-up of this map
    /// at the mirrored direction of its centre, and the mips are rebuilt. (A mirror is an
    /// isometry: texel sizes differ only by the cube's own distortion, at most 2.3× between a
    /// face's centre and its corners, so point sampling does not alias; on the sharp `grid`
    /// it keeps ~30% less error than a texel-sized prefilter.) `u` need not be unit length.
    ///
    /// Errors: [`Error::InvalidParameter`] for a zero or non-finite `u`.
    pub fn inverted(&self, u: Vec3) -> Result<CubeMap> {
        let u = unit_normal(u)?;
        if let Some(axis) = axis_of(u) {
            let permute = |level: &Level| {
                let n = level.n;
                let mut interior = Vec::with_capacity(6 * n * n);
                for f in 0..6 {
                    for j in 0..n {
                        for i in 0..n {
                            let mut d = plane_point(f, centre(i, n), centre(j, n));
                            d[axis] = -d[axis];
                            let (g, a, b) = project(d);
                            // (a, b) is a texel centre of face g, exactly or within an ulp.
                            let gi = (((a + 1.0) * 0.5 * n as f32) as usize).min(n - 1);
                            let gj = (((b + 1.0) * 0.5 * n as f32) as usize).min(n - 1);
                            interior.push(level.interior(g, gi, gj));
                        }
                    }
                }
                Level::from_interior(n, &interior)
            };
            return Ok(CubeMap {
                base: permute(&self.base),
                mips: self.mips().iter().map(permute).collect::<Vec<_>>().into(),
            });
        }
        let n = self.base.n;
        let mut interior = Vec::with_capacity(6 * n * n);
        for f in 0..6 {
            for j in 0..n {
                for i in 0..n {
                    let d = plane_point(f, centre(i, n), centre(j, n));
                    interior.push(self.sample(mirror(d, u)));
                }
            }
        }
        Ok(CubeMap::build(n, interior))
    }

    /// All level-0 texels, face-major (`px nx py ny pz nz`), row-major within a face.
    pub fn texels(&self) -> Vec<Vec3> {
        self.base.interior_texels()
    }
}

fn check_resolution(resolution: usize) -> Result<usize> {
    let max = Limits::default().max_face_size as usize;
    if resolution == 0 || resolution > max {
        return Err(Error::invalid(
            "resolution",
            format!("a cube face must be 1 to {max} texels wide, got {resolution}"),
        ));
    }
    Ok(resolution)
}

/// Checks six face sizes: square, equal, within the limit. Returns the side.
pub(super) fn check_faces(sizes: &[(usize, usize)], limits: &Limits) -> Result<usize> {
    let Some(&(n, _)) = sizes.first() else {
        return Err(Error::invalid("faces", "a cube map needs six faces"));
    };
    if sizes.len() != 6 {
        return Err(Error::invalid(
            "faces",
            format!("a cube map needs six faces, got {}", sizes.len()),
        ));
    }
    for (face, &(w, h)) in Face::ALL.iter().zip(sizes) {
        let what = format!("face {}", face.name());
        if w == 0 || h == 0 {
            return Err(Error::Image {
                what,
                message: format!("has zero size ({w}×{h})"),
            });
        }
        if w != h {
            return Err(Error::Image {
                what,
                message: format!("is {w}×{h}; cube faces must be square"),
            });
        }
        if w > limits.max_face_size as usize {
            return Err(Error::TooLarge {
                what: "cube face side",
                got: w as u64,
                limit: u64::from(limits.max_face_size),
            });
        }
        if w != n {
            return Err(Error::Image {
                what,
                message: format!(
                    "is {w}×{w} but face px is {n}×{n}; all faces must be the same size"
                ),
            });
        }
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn built_faces(level: &Level) -> usize {
        level.faces.iter().filter(|f| f.get().is_some()).count()
    }

    /// The grid's faces, built one by one on first use with their borders, are the
    /// grid's faces put between borders, bit for bit, whichever face is built first.
    #[test]
    fn grid_faces_built_on_use_equal_the_whole_level() {
        for n in [1, 2, 5, 64, 256] {
            let whole = Level::from_interior(n, &grid::grid_faces(n));
            for first in 0..6 {
                let lazy = Level::grid(n);
                assert_eq!(built_faces(&lazy), 0);
                let _ = lazy.bilinear(first, 0.3, -0.2);
                assert_eq!(built_faces(&lazy), 1, "n = {n}");
                for f in (0..6).map(|k| (first + k) % 6) {
                    assert!(lazy.block(f) == whole.block(f), "n = {n}, face {f}");
                }
                assert_eq!(built_faces(&lazy), 6);
            }
        }
    }

    /// A frame looking down one face's axis, through a narrow cone, builds that face alone.
    #[test]
    fn a_look_up_builds_only_the_face_it_reads() {
        let map = CubeMap::grid(64).unwrap_or_else(|e| panic!("{e}"));
        for k in 0..100 {
            let t = k as f32 / 100.0 - 0.5;
            let _ = map.sample_cone(Vec3::new(t, 0.7 * t, -1.0), 0.001);
        }
        assert_eq!(built_faces(&map.base), 1);
        assert!(map.base.faces[5].get().is_some());
        map.prepare_faces([Vec3::X, Vec3::new(0.1, 0.0, -2.0), Vec3::NEG_Y]);
        let built: Vec<bool> = map.base.faces.iter().map(|f| f.get().is_some()).collect();
        assert_eq!(built, [true, false, false, true, false, true]);
    }

    #[test]
    fn area_weights_partition_unity() {
        for n in 1..40 {
            let m = (n / 2).max(1);
            let w = area_weights(n, m);
            assert_eq!(w.len(), m);
            for cell in &w {
                let sum: f64 = cell.iter().map(|&(_, x)| x).sum();
                assert!((sum - 1.0).abs() < 1e-12, "n={n}: {sum}");
            }
            // Every input cell is used with total weight m/n·... i.e. the mean is preserved.
            let mut per_input = vec![0.0; n];
            for cell in &w {
                for &(i, x) in cell {
                    per_input[i] += x;
                }
            }
            for p in per_input {
                assert!((p - m as f64 / n as f64).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn plane_point_inverts_project() {
        for f in 0..6 {
            for (a, b) in [(-0.9, 0.3), (0.0, 0.0), (0.7, -0.99), (0.999, 0.999)] {
                let (g, a2, b2) = project(plane_point(f, a, b));
                assert_eq!(g, f);
                assert_eq!((a2, b2), (a, b));
                assert_eq!(project_on(f, plane_point(f, a, b)), (a, b));
            }
        }
    }

    #[test]
    fn one_texel_faces_work() {
        let m = CubeMap::from_fn(1, |d| d.abs()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.levels(), 1);
        // At a face centre the face's one texel; elsewhere a blend with the neighbours.
        assert_eq!(m.sample(Vec3::X), Vec3::X);
        let v = m.sample(Vec3::new(1.0, 0.2, 0.1));
        assert!(
            v.x > 0.8 && v.y > 0.0 && v.z > 0.0 && (v.element_sum() - 1.0).abs() < 1e-6,
            "{v}"
        );
    }
}
