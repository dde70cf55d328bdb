//! The z-buffer rasterizer: triangles of every object, perspective-correct, parallel over
//! tiles.
//!
//! Owns: [`Geometry`] (all triangles of a frame with their object id, lens domain id and
//! per-corner shading normals), near-plane clipping, triangle setup, binning of triangles
//! to square tiles, and the per-tile z-buffer. For every sample of every pixel it hands the
//! nearest surface — a [`Fragment`]: triangle, object, lens domain, perspective-correct
//! barycentrics, camera depth and the interpolated shading normal — or `None`, to a caller's
//! shading closure, which accumulates into the caller's pixel type. Tiles are processed in
//! parallel bands with rayon; each band owns its slice of the output, so no locks and no
//! per-pixel allocation.
//!
//! Conventions: screen coordinates in pixels from the film's top-left corner (those of
//! [`Camera::project`]); sample `s` of pixel `(x, y)` lies at `(x + ox_s, y + oy_s)`; depth
//! is the camera-space distance along [`Camera::forward`]; 1/depth is interpolated linearly
//! on the screen (perspective-correct), the nearer surface wins and exact ties keep the
//! triangle met first (deterministic). Pixels on a shared edge belong to exactly one of the
//! two triangles (top-left rule).

use glam::Vec3 as V3;
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::{Mesh, NormalOptions, shading_normals};
use crate::render::camera::Camera;

/// All triangles of a frame, in world coordinates.
#[derive(Clone, Debug, Default)]
pub struct Geometry {
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    normals: Vec<[V3; 3]>,
    face_normals: Vec<V3>,
    tri_object: Vec<u32>,
    tri_domain: Vec<u32>,
    /// By object id: whether it is closed (for back-face culling) and its bounds.
    objects: Vec<ObjectInfo>,
    /// Runs of triangles added by [`Geometry::add_deferred`], whose shading normals are
    /// computed on first use; `normals` holds the others' only, and `runs` says where.
    deferred: Vec<Deferred>,
    /// Every added run of triangles in order, once any is deferred (empty otherwise:
    /// then `normals[t]` belongs to triangle `t`).
    runs: Vec<Run>,
}

/// Where one added run of triangles keeps its shading normals.
#[derive(Clone, Copy, Debug)]
struct Run {
    /// Its first triangle.
    start: usize,
    /// Its first triangle's normals in `normals`, or its index in `deferred`.
    normals: RunNormals,
}

#[derive(Clone, Copy, Debug)]
enum RunNormals {
    Stored(usize),
    Deferred(usize),
}

/// The shading normals of one object's triangles, computed on first use: those that
/// [`crate::mesh::shading_normals`] gives the mesh of its positions and triangles.
#[derive(Clone, Debug)]
struct Deferred {
    /// The object's triangles in the geometry.
    triangles: std::ops::Range<usize>,
    /// Its vertices in the geometry (the whole vertex list it was added with).
    vertices: std::ops::Range<usize>,
    options: NormalOptions,
    /// Per triangle of the object, as [`Geometry::add`] would have stored them.
    normals: std::sync::OnceLock<Vec<[V3; 3]>>,
}

/// Whether an object's triangles bound a solid, and which way they are wound.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Closure {
    /// Not known to be closed: every triangle is rasterised.
    #[default]
    Open,
    /// Closed, edge-manifold and wound with outward normals: from outside, triangles
    /// facing away from the eye are hidden behind others and are culled.
    Outward,
    /// Closed and consistently wound with inward normals.
    Inward,
}

#[derive(Clone, Copy, Debug)]
struct ObjectInfo {
    closure: Closure,
    lo: Vec3,
    hi: Vec3,
}

impl Default for ObjectInfo {
    fn default() -> Self {
        ObjectInfo {
            closure: Closure::Open,
            lo: Vec3::repeat(f64::INFINITY),
            hi: Vec3::repeat(f64::NEG_INFINITY),
        }
    }
}

impl Geometry {
    /// An empty geometry.
    pub fn new() -> Geometry {
        Geometry::default()
    }

    /// Adds one object's triangles. `corner_normals` has one entry per triangle (unit
    /// shading normals at its corners, any orientation); `domains` has one lens domain id
    /// per triangle, or is empty for "domain 0 everywhere".
    ///
    /// Errors when the arrays disagree in length, an index is out of range or the total
    /// exceeds `u32` indices.
    pub fn add(
        &mut self,
        positions: &[Vec3],
        triangles: &[[u32; 3]],
        corner_normals: &[[Vec3; 3]],
        object: u32,
        domains: &[u32],
    ) -> Result<()> {
        if corner_normals.len() != triangles.len() {
            return Err(Error::invalid(
                "geometry",
                format!(
                    "{} triangles with {} normal triples",
                    triangles.len(),
                    corner_normals.len(),
                ),
            ));
        }
        self.push(positions, triangles, Some(corner_normals), object, domains)
    }

    /// Adds one object's triangles as [`Geometry::add`] does, with the shading normals
    /// that [`crate::mesh::shading_normals`] under `options` gives the mesh of
    /// `positions` and `triangles` (a validated mesh's own, so the same normals to the
    /// bit), computed only when [`Geometry::shading_normal`] first asks for one of them.
    /// For a frame that needs them at a few samples or none (the lens models, which need
    /// a normal only to mirror a ray that cannot leave), this saves the whole mesh's
    /// normals. An object may be added once this way.
    ///
    /// Errors: as [`Geometry::add`].
    pub fn add_deferred(
        &mut self,
        positions: &[Vec3],
        triangles: &[[u32; 3]],
        options: &NormalOptions,
        object: u32,
        domains: &[u32],
    ) -> Result<()> {
        let (v0, t0) = (self.positions.len(), self.triangles.len());
        self.push(positions, triangles, None, object, domains)?;
        let d = Deferred {
            triangles: t0..self.triangles.len(),
            vertices: v0..self.positions.len(),
            options: *options,
            normals: std::sync::OnceLock::new(),
        };
        if self.runs.is_empty() {
            // Until now every run's normals were stored, aligned with the triangles.
            self.runs.push(Run {
                start: 0,
                normals: RunNormals::Stored(0),
            });
        }
        self.runs.push(Run {
            start: t0,
            normals: RunNormals::Deferred(self.deferred.len()),
        });
        self.deferred.push(d);
        Ok(())
    }

    /// The shading normals of a deferred object.
    ///
    /// Worked out before the cell is set, not inside `get_or_init`: the work is parallel,
    /// and while this thread waits for it rayon may run another tile here that needs the
    /// same normals (a re-entrant `get_or_init` would deadlock). Such a tile, or another
    /// thread, may work them out too; every result is the same, and the first one set is
    /// kept.
    fn deferred_normals<'a>(&'a self, d: &'a Deferred) -> &'a [[V3; 3]] {
        if let Some(n) = d.normals.get() {
            return n;
        }
        let normals = {
            let faces = self.face_normals.get(d.triangles.clone()).unwrap_or(&[]);
            let base = d.vertices.start as u32;
            let mesh = Mesh::new(
                self.positions
                    .get(d.vertices.clone())
                    .unwrap_or(&[])
                    .to_vec(),
                self.triangles
                    .get(d.triangles.clone())
                    .unwrap_or(&[])
                    .iter()
                    .map(|t| t.map(|i| i - base))
                    .collect(),
            );
            let corners = mesh.and_then(|m| shading_normals(&m, &d.options));
            match corners {
                // The mesh's own triangles, none of them degenerate: one triple each.
                Ok(c) if c.len() == faces.len() => c
                    .par_iter()
                    .zip(faces.par_iter())
                    .with_min_len(4096)
                    .map(|(corners, &f)| shading_triple(corners, f))
                    .collect(),
                // Unreachable for a mesh that was validated before: faceted shading.
                _ => faces.iter().map(|&f| [f; 3]).collect(),
            }
        };
        d.normals.get_or_init(|| normals)
    }
    /// [`Geometry::add`] with the corner normals checked, or with the face normals for
    /// now (`None`: a deferred object).
    fn push(
        &mut self,
        positions: &[Vec3],
        triangles: &[[u32; 3]],
        corner_normals: Option<&[[Vec3; 3]]>,
        object: u32,
        domains: &[u32],
    ) -> Result<()> {
        if !(domains.is_empty() || domains.len() == triangles.len()) {
            return Err(Error::invalid(
                "geometry",
                format!(
                    "{} triangles with {} domain ids",
                    triangles.len(),
                    domains.len()
                ),
            ));
        }
        let base = u32::try_from(self.positions.len())
            .ok()
            .filter(|b| b.checked_add(positions.len() as u32).is_some())
            .ok_or_else(|| Error::invalid("geometry", "more than 2³² vertices"))?;
        let count = positions.len();
        let out_of_range = |tri: &[u32; 3]| tri.iter().find(|&&i| i as usize >= count).copied();
        if let Some(t) =
            crate::mesh::par_position_first(triangles, |tri| out_of_range(tri).is_some())
        {
            return Err(Error::IndexOutOfRange {
                triangle: t,
                index: triangles.get(t).and_then(out_of_range).map_or(0, u64::from),
                count,
            });
        }
        // Every copy below is an indexed parallel extend: written in place, the fresh
        // pages faulted in by both cores.
        self.positions.par_extend(positions.par_iter().copied());
        // The bounds of the corners (indices checked above), in parallel.
        let empty = || (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY));
        let (lo, hi) = triangles
            .par_iter()
            .with_min_len(4096)
            .fold(empty, |(lo, hi), tri| {
                tri.iter().fold((lo, hi), |(lo, hi), &i| {
                    let p = &positions[i as usize];
                    (lo.inf(p), hi.sup(p))
                })
            })
            .reduce(empty, |a, b| (a.0.inf(&b.0), a.1.sup(&b.1)));
        let info = self.info_mut(object);
        info.lo = info.lo.inf(&lo);
        info.hi = info.hi.sup(&hi);
        // Face normals and f32 shading normals, per triangle in parallel (indices were
        // checked above).
        let face_normal = |tri: &[u32; 3]| {
            let [a, b, c] = tri.map(|i| positions[i as usize]);
            let n = (b - a).cross(&(c - a));
            to_v3(&n.try_normalize(0.0).unwrap_or_else(Vec3::z))
        };
        let (face, shading): (Vec<V3>, Vec<[V3; 3]>) = match corner_normals {
            Some(corner_normals) => triangles
                .par_iter()
                .zip(corner_normals.par_iter())
                .with_min_len(4096)
                .map(|(tri, corners)| {
                    let fnrm = face_normal(tri);
                    (fnrm, shading_triple(corners, fnrm))
                })
                .unzip(),
            None => (
                triangles
                    .par_iter()
                    .with_min_len(4096)
                    .map(face_normal)
                    .collect(),
                Vec::new(),
            ),
        };
        if !self.runs.is_empty() && corner_normals.is_some() {
            self.runs.push(Run {
                start: self.triangles.len(),
                normals: RunNormals::Stored(self.normals.len()),
            });
        }
        self.triangles
            .par_extend(triangles.par_iter().map(|tri| tri.map(|i| i + base)));
        if self.face_normals.is_empty() {
            self.face_normals = face;
        } else {
            self.face_normals.par_extend(face.into_par_iter());
        }
        if self.normals.is_empty() {
            self.normals = shading;
        } else {
            self.normals.par_extend(shading.into_par_iter());
        }
        self.tri_object
            .par_extend(rayon::iter::repeat_n(object, triangles.len()));
        self.tri_domain.par_extend(
            (0..triangles.len())
                .into_par_iter()
                .map(|t| domains.get(t).copied().unwrap_or(0)),
        );
        Ok(())
    }

    /// Declares whether object `object`'s triangles bound a solid (see [`Closure`]): a
    /// closed object is rasterised without the triangles that face away from the eye,
    /// whenever the eye is outside its bounding box. The caller vouches for the closure.
    pub fn set_closure(&mut self, object: u32, closure: Closure) {
        self.info_mut(object).closure = closure;
    }

    /// The bounding box of every triangle added, `None` before the first.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        let empty = (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY));
        let (lo, hi) = self
            .objects
            .iter()
            .fold(empty, |(lo, hi), o| (lo.inf(&o.lo), hi.sup(&o.hi)));
        (lo.iter().chain(hi.iter()).all(|v| v.is_finite())).then_some((lo, hi))
    }

    fn info_mut(&mut self, object: u32) -> &mut ObjectInfo {
        let i = object as usize;
        if self.objects.len() <= i {
            self.objects.resize(i + 1, ObjectInfo::default());
        }
        &mut self.objects[i]
    }

    /// Per object id, the winding sign of the triangles to cull for an eye at `eye`
    /// (`1`: cull `n·(p − eye) > 0`, `−1`: cull `n·(p − eye) < 0`, `0`: cull nothing).
    fn cull_signs(&self, eye: &Vec3) -> Vec<i8> {
        self.objects
            .iter()
            .map(|o| {
                let outside = (0..3).any(|k| eye[k] < o.lo[k] || eye[k] > o.hi[k]);
                match (o.closure, outside) {
                    (Closure::Outward, true) => 1,
                    (Closure::Inward, true) => -1,
                    _ => 0,
                }
            })
            .collect()
    }

    /// The entry point of a fragment: the surface point under its sample (world, from
    /// the perspective-correct barycentrics).
    pub fn entry_point(&self, f: &Fragment) -> Vec3 {
        let [i0, i1, i2] = self.triangles[f.triangle as usize];
        let b = f.bary.map(f64::from);
        self.positions[i0 as usize] * b[0]
            + self.positions[i1 as usize] * b[1]
            + self.positions[i2 as usize] * b[2]
    }

    /// The world point of a fragment: its triangle's corners weighted by its
    /// barycentrics (the origin for a triangle out of range).
    pub fn point(&self, f: &Fragment) -> Vec3 {
        let corners = self
            .triangles
            .get(f.triangle as usize)
            .map(|t| t.map(|i| self.positions.get(i as usize).copied().unwrap_or_default()));
        let Some([a, b, c]) = corners else {
            return Vec3::zeros();
        };
        let w = f.bary.map(f64::from);
        a * w[0] + b * w[1] + c * w[2]
    }

    /// The interpolated unit shading normal of a fragment (world, as stored: not turned
    /// toward the eye); the face normal where the corners' normals cancel.
    #[inline]
    pub fn shading_normal(&self, f: &Fragment) -> V3 {
        let t = f.triangle as usize;
        let n = if self.runs.is_empty() {
            self.normals[t]
        } else {
            self.corner_normals(t)
        };
        let b = f.bary;
        (n[0] * b[0] + n[1] * b[1] + n[2] * b[2])
            .try_normalize()
            .unwrap_or(self.face_normals[t])
    }

    /// The shading normals of triangle `t` when some run's are deferred (its face
    /// normal at each corner for an index out of range).
    fn corner_normals(&self, t: usize) -> [V3; 3] {
        let face = self.face_normals.get(t).copied().unwrap_or(V3::Z);
        let Some(run) = self
            .runs
            .get(self.runs.partition_point(|r| r.start <= t).wrapping_sub(1))
        else {
            return [face; 3];
        };
        let k = t - run.start;
        match run.normals {
            RunNormals::Stored(first) => self.normals.get(first + k).copied(),
            RunNormals::Deferred(d) => self
                .deferred
                .get(d)
                .and_then(|d| self.deferred_normals(d).get(k).copied()),
        }
        .unwrap_or([face; 3])
    }

    /// The unit geometric normal of a fragment's triangle (world, from its winding).
    pub fn face_normal(&self, f: &Fragment) -> V3 {
        self.face_normals[f.triangle as usize]
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// The object id of triangle `t`.
    pub fn object_of(&self, t: u32) -> Option<u32> {
        self.tri_object.get(t as usize).copied()
    }
}

fn to_v3(v: &Vec3) -> V3 {
    V3::new(v.x as f32, v.y as f32, v.z as f32)
}

/// A triangle's stored shading normals: its unit corner normals in `f32`, the face
/// normal `face` where a corner's vanishes.
#[inline]
fn shading_triple(corners: &[Vec3; 3], face: V3) -> [V3; 3] {
    corners.map(|m| {
        let v = to_v3(&m).normalize_or_zero();
        if v == V3::ZERO { face } else { v }
    })
}

/// The nearest surface at one sample. Its entry point and normals are derived on demand
/// from the barycentrics ([`Geometry::entry_point`], [`Geometry::shading_normal`],
/// [`Geometry::face_normal`]), so models that need only the object and lens domain pay
/// nothing for them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fragment {
    /// Triangle index in the [`Geometry`].
    pub triangle: u32,
    /// Object id given to [`Geometry::add`].
    pub object: u32,
    /// Lens domain id of the triangle.
    pub domain: u32,
    /// Perspective-correct barycentrics over the triangle's corners.
    pub bary: [f32; 3],
    /// Camera-space depth along the view axis.
    pub depth: f64,
}

/// Where a sample lies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelSample {
    /// Pixel column.
    pub x: u32,
    /// Pixel row (0 at the top).
    pub y: u32,
    /// Index into the offsets given to [`rasterize`].
    pub sample: usize,
    /// Film position in pixels from the top-left corner.
    pub film: (f64, f64),
}

/// Rasterizer settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RasterOptions {
    /// Tile edge in pixels.
    pub tile: u32,
    /// Near clipping distance (camera depth); geometry nearer than this is cut away.
    pub near: f64,
    /// An object left out of the frame (the `scene` environment's views leave out the
    /// object they are rendered for).
    pub exclude_object: Option<u32>,
}

impl Default for RasterOptions {
    fn default() -> Self {
        RasterOptions {
            tile: 32,
            near: 1e-6,
            exclude_object: None,
        }
    }
}

/// One edge of a screen triangle, stored canonically so that the two triangles sharing
/// it evaluate exactly negated edge functions (no cracks, no double hits): `a` is the
/// lexicographically smaller endpoint, `d = b − a`, and `sign` (±1) orients the function
/// positive inside this triangle.
#[derive(Clone, Copy)]
struct Edge {
    ax: f64,
    ay: f64,
    dx: f64,
    dy: f64,
    sign: f64,
    /// Top-left rule: whether a sample exactly on the edge belongs to this triangle.
    owns: bool,
}

impl Edge {
    /// The row term `dx·(py − ay)` of the edge function at sample row `py`.
    #[inline(always)]
    fn row(&self, py: f64) -> f64 {
        self.dx * (py - self.ay)
    }

    /// The edge function `sign·(dx·(py − ay) − dy·(px − ax))` at column `px` of the row
    /// whose [`Edge::row`] term is `row`.
    #[inline(always)]
    fn at(&self, row: f64, px: f64) -> f64 {
        self.sign * (row - self.dy * (px - self.ax))
    }
}

/// A triangle after clipping and projection: its screen vertices, kept compact (the
/// edge functions are rebuilt per tile visit, which costs less than storing them for
/// every triangle of a frame). Edge `k` is opposite vertex `k`; its edge function divided
/// by the triangle's doubled area is the barycentric `λ_k`.
struct SetupTri {
    p: [(f64, f64); 3],
    /// `1 / |doubled area|`.
    inv_area: f64,
    /// The sign of the doubled area (the screen winding).
    orient: f64,
    inv_z: [f64; 3],
    bbox: [u32; 4],
    tri: u32,
}

/// For a near-clipped piece, the barycentrics of each screen vertex over the original
/// triangle's corners.
type ClipBary = [[f64; 3]; 3];

impl SetupTri {
    #[inline(always)]
    fn edges(&self) -> [Edge; 3] {
        let p = &self.p;
        [
            make_edge(p[1], p[2], self.orient),
            make_edge(p[2], p[0], self.orient),
            make_edge(p[0], p[1], self.orient),
        ]
    }
}

/// The canonical edge from `u` to `v` of a triangle whose doubled area has sign `orient`.
#[inline(always)]
fn make_edge(u: (f64, f64), v: (f64, f64), orient: f64) -> Edge {
    let (a, b, flip) = if (u.0, u.1) <= (v.0, v.1) {
        (u, v, 1.0)
    } else {
        (v, u, -1.0)
    };
    let sign = flip * orient;
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    // Inward gradient of the edge function: sign·(−dy, dx). Top-left: the interior lies to
    // the right (gradient x > 0), or the edge is horizontal with the interior below.
    let (gx, gy) = (-dy * sign, dx * sign);
    Edge {
        ax: a.0,
        ay: a.1,
        dx,
        dy,
        sign,
        owns: gx > 0.0 || (gx == 0.0 && gy > 0.0),
    }
}

/// Rasterizes `geometry` seen by `camera` at every sample offset of every pixel and calls
/// `shade(&mut out[y·W + x], sample, fragment)` for each, band by band in parallel.
///
/// `offsets` are sub-pixel positions in `[0, 1)²` (see
/// [`crate::render::camera::sample_offsets`]); `out` must hold `width × height` pixels.
pub fn rasterize<P, F>(
    geometry: &Geometry,
    camera: &Camera,
    offsets: &[(f64, f64)],
    options: &RasterOptions,
    out: &mut [P],
    shade: F,
) -> Result<()>
where
    P: Send,
    F: Fn(&mut P, PixelSample, Option<&Fragment>) + Sync,
{
    rasterize_with_progress(geometry, camera, offsets, options, out, shade, &|_| {})
}

/// [`rasterize`], calling `progress(rows)` as each band of `rows` pixel rows completes.
pub fn rasterize_with_progress<P, F>(
    geometry: &Geometry,
    camera: &Camera,
    offsets: &[(f64, f64)],
    options: &RasterOptions,
    out: &mut [P],
    shade: F,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<()>
where
    P: Send,
    F: Fn(&mut P, PixelSample, Option<&Fragment>) + Sync,
{
    rasterize_rows(
        geometry,
        camera,
        offsets,
        options,
        out,
        |span, row, frags| {
            let (ox, oy) = span.offset;
            for (k, (px, f)) in row.iter_mut().zip(frags).enumerate() {
                let x = span.x0 + k as u32;
                let ps = PixelSample {
                    x,
                    y: span.y,
                    sample: span.sample,
                    film: (f64::from(x) + ox, f64::from(span.y) + oy),
                };
                shade(px, ps, f.as_ref());
            }
        },
        progress,
    )
}

/// A run of consecutive pixels of one row, all at the same sample offset: what
/// [`rasterize_rows`] hands its shading closure at once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RowSpan {
    /// Pixel row (0 at the top).
    pub y: u32,
    /// Column of the first pixel of the run.
    pub x0: u32,
    /// Index into the offsets given to [`rasterize_rows`].
    pub sample: usize,
    /// That sample's sub-pixel offset: pixel `x` of the run is sampled at film position
    /// `(x + offset.0, y + offset.1)`.
    pub offset: (f64, f64),
}

/// [`rasterize_with_progress`], shading a run of pixels at a time:
/// `shade_row(span, &mut out[y·W + x0 ..][..n], &fragments[..n])` with the nearest surface
/// of each of the run's `n` pixels at sample `span.sample` (a tile's width at most), so
/// the caller can compute per-sample quantities such as camera rays for the whole run in
/// one vectorisable loop.
pub fn rasterize_rows<P, F>(
    geometry: &Geometry,
    camera: &Camera,
    offsets: &[(f64, f64)],
    options: &RasterOptions,
    out: &mut [P],
    shade_row: F,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<()>
where
    P: Send,
    F: Fn(RowSpan, &mut [P], &[Option<Fragment>]) + Sync,
{
    rasterize_tiles(
        geometry,
        camera,
        offsets,
        options,
        out,
        |tile, mut pixels, frags| {
            for k in 0..tile.height {
                let span = RowSpan {
                    y: tile.y0 + k,
                    x0: tile.x0,
                    sample: tile.sample,
                    offset: tile.offset,
                };
                let w = tile.width as usize;
                let lo = k as usize * w;
                shade_row(span, pixels.row(k), frags.get(lo..lo + w).unwrap_or(&[]));
            }
        },
        progress,
    )
}

/// A tile of pixels, all at the same sample offset: what [`rasterize_tiles`] hands its
/// shading closure at once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TileSpan {
    /// Column of the tile's first pixel.
    pub x0: u32,
    /// Row of the tile's first pixel (0 at the top).
    pub y0: u32,
    /// Pixels per row of the tile (the frame's edge tiles are narrower).
    pub width: u32,
    /// Rows of the tile (the frame's bottom tiles are shorter).
    pub height: u32,
    /// Index into the offsets given to [`rasterize_tiles`].
    pub sample: usize,
    /// That sample's sub-pixel offset: pixel `(x, y)` of the tile is sampled at film
    /// position `(x + offset.0, y + offset.1)`.
    pub offset: (f64, f64),
}

/// The output pixels of one tile, row by row (a view into the frame's band of rows).
pub struct TilePixels<'a, P> {
    band: &'a mut [P],
    stride: usize,
    x0: usize,
    width: usize,
}

impl<P> TilePixels<'_, P> {
    /// Row `k` of the tile (`k` < its height; an empty slice past it).
    #[inline]
    pub fn row(&mut self, k: u32) -> &mut [P] {
        let lo = k as usize * self.stride + self.x0;
        self.band.get_mut(lo..lo + self.width).unwrap_or(&mut [])
    }
}

/// [`rasterize_rows`], shading a tile at a time: `shade_tile(tile, pixels, fragments)`
/// with the nearest surface of each of the tile's pixels at sample `tile.sample`,
/// row-major (`fragments[k·width + i]` is pixel `(x0 + i, y0 + k)`), so the caller can
/// compare neighbouring pixels in both directions (screen-space derivatives).
pub fn rasterize_tiles<P, F>(
    geometry: &Geometry,
    camera: &Camera,
    offsets: &[(f64, f64)],
    options: &RasterOptions,
    out: &mut [P],
    shade_tile: F,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<()>
where
    P: Send,
    F: Fn(TileSpan, TilePixels<'_, P>, &[Option<Fragment>]) + Sync,
{
    let w = camera.width as usize;
    let h = camera.height as usize;
    if out.len() != w * h {
        return Err(Error::invalid(
            "raster output",
            format!("{} pixels for a {w}×{h} frame", out.len()),
        ));
    }
    if options.tile == 0 || !(options.near.is_finite() && options.near > 0.0) {
        return Err(Error::invalid("raster options", "tile ≥ 1 and near > 0"));
    }
    if w == 0 || h == 0 {
        return Ok(());
    }
    let cam_pos: Vec<Vec3> = geometry
        .positions
        .par_iter()
        .map(|p| camera.to_camera(p))
        .collect();
    // Screen positions of the vertices in front of the near plane, once per vertex (and
    // so bit-identical for every triangle that shares one).
    let screen: Vec<(f64, f64)> = cam_pos
        .par_iter()
        .map(|c| {
            if c.z >= options.near {
                camera.project(c)
            } else {
                (f64::NAN, f64::NAN)
            }
        })
        .collect();
    let n = geometry.triangles.len();
    let cull = geometry.cull_signs(&camera.origin);
    let keep = |t: usize| {
        let sign = cull
            .get(geometry.tri_object[t] as usize)
            .copied()
            .unwrap_or(0);
        if sign == 0 {
            return true;
        }
        let a = geometry.positions[geometry.triangles[t][0] as usize] - camera.origin;
        let n = geometry.face_normals[t];
        let facing = f64::from(n.x) * a.x + f64::from(n.y) * a.y + f64::from(n.z) * a.z;
        facing * f64::from(sign) <= 0.0
    };
    // The pieces of the triangles the near plane leaves whole, in triangle order (culled
    // and off-screen ones dropped, so the frame's set-up stays compact), chunk by chunk of
    // triangles, each chunk's pieces written once where they stay (a flat filtered
    // collect would write them all twice); then those of the few it cuts.
    let first: Vec<Vec<SetupTri>> = (0..n.div_ceil(Pieces::CHUNK))
        .into_par_iter()
        .map(|c| {
            let ts = c * Pieces::CHUNK..((c + 1) * Pieces::CHUNK).min(n);
            let mut pieces = Vec::with_capacity(ts.len());
            pieces.extend(ts.filter_map(|t| {
                if keep(t) {
                    setup_triangle(geometry, &cam_pos, &screen, camera, options, t)
                } else {
                    None
                }
            }));
            pieces
        })
        .collect();
    let any_behind = cam_pos.par_iter().any(|p| p.z < options.near);
    let second: Vec<(SetupTri, ClipBary)> = (0..if any_behind { n } else { 0 })
        .into_par_iter()
        .filter(|&t| {
            let z = geometry.triangles[t].map(|i| cam_pos[i as usize].z >= options.near);
            z.iter().any(|&b| b) && !z.iter().all(|&b| b) && keep(t)
        })
        .flat_map_iter(|t| {
            let cam_pos = &cam_pos;
            (0..2).filter_map(move |piece| {
                clipped_piece(geometry, cam_pos, camera, options, t, piece)
            })
        })
        .collect();
    let setup = Pieces { first, second };

    let tile = options.tile as usize;
    let tiles_x = w.div_ceil(tile);
    let tiles_y = h.div_ceil(tile);
    let bins = bin(&setup, tile, tiles_x, tiles_y);

    out.par_chunks_mut(w * tile)
        .enumerate()
        .for_each(|(ty, band)| {
            let band_h = band.len() / w;
            let mut zbuf = vec![0f64; tile * tile];
            let mut hit = vec![(u32::MAX, [0f64; 2]); tile * tile];
            let mut frags: Vec<Option<Fragment>> = vec![None; tile * tile];
            for tx in 0..tiles_x {
                let x0 = tx * tile;
                let x1 = (x0 + tile).min(w);
                let y0 = ty * tile;
                let y1 = y0 + band_h;
                let run = x1 - x0;
                let items = bins.tile(ty * tiles_x + tx);
                for (s, &(ox, oy)) in offsets.iter().enumerate() {
                    let span = TileSpan {
                        x0: x0 as u32,
                        y0: y0 as u32,
                        width: run as u32,
                        height: band_h as u32,
                        sample: s,
                        offset: (ox, oy),
                    };
                    let pixels = TilePixels {
                        band: &mut *band,
                        stride: w,
                        x0,
                        width: run,
                    };
                    let frags = &mut frags[..run * band_h];
                    if items.is_empty() {
                        // Nothing covers this tile: every sample sees the background.
                        frags.fill(None);
                        shade_tile(span, pixels, frags);
                        continue;
                    }
                    zbuf.fill(0.0);
                    hit.fill((u32::MAX, [0.0; 2]));
                    for &i in items {
                        if let Some(st) = setup.tri(i as usize) {
                            raster_one(
                                st,
                                i,
                                (x0, x1, y0, y1),
                                (ox, oy),
                                tile,
                                &mut zbuf,
                                &mut hit,
                            );
                        }
                    }
                    for (k, row) in frags.chunks_mut(run).enumerate() {
                        for (i, slot) in row.iter_mut().enumerate() {
                            let l = k * tile + i;
                            let (si, l01) = hit[l];
                            let (l0, l1) = (l01[0], l01[1]);
                            let lam = [l0, l1, 1.0 - l0 - l1];
                            *slot = if si == u32::MAX {
                                None
                            } else {
                                setup
                                    .get(si as usize)
                                    .map(|(st, clip)| fragment(geometry, st, clip, lam, zbuf[l]))
                            };
                        }
                    }
                    shade_tile(span, pixels, frags);
                }
            }
            progress(band_h);
        });
    Ok(())
}

/// The set-up pieces of a frame: those of the triangles the near plane does not cut
/// (`first`, chunk by chunk of [`Pieces::CHUNK`] triangles, each chunk's culled and
/// off-screen ones dropped), then the pieces of the triangles it cuts (`second`, with
/// their barycentric maps). Piece `i` below `first.len() · CHUNK` is entry `i % CHUNK` of
/// chunk `i / CHUNK`, which is a hole past that chunk's kept pieces; piece
/// `first.len() · CHUNK + k` is `second[k]`. Indices keep triangle order.
struct Pieces {
    first: Vec<Vec<SetupTri>>,
    second: Vec<(SetupTri, ClipBary)>,
}

impl Pieces {
    const SHIFT: u32 = 10;
    const CHUNK: usize = 1 << Self::SHIFT;

    /// One past the largest piece index (holes included).
    fn index_end(&self) -> usize {
        (self.first.len() << Self::SHIFT) + self.second.len()
    }

    #[inline]
    fn tri(&self, i: usize) -> Option<&SetupTri> {
        self.get(i).map(|(p, _)| p)
    }

    #[inline]
    fn get(&self, i: usize) -> Option<(&SetupTri, Option<&ClipBary>)> {
        let firsts = self.first.len() << Self::SHIFT;
        if i < firsts {
            self.first
                .get(i >> Self::SHIFT)?
                .get(i & (Self::CHUNK - 1))
                .map(|p| (p, None))
        } else {
            self.second.get(i - firsts).map(|(p, c)| (p, Some(c)))
        }
    }
}

/// Piece indices per tile, in piece order (empty boxes belong to no tile).
struct Bins {
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Bins {
    fn tile(&self, t: usize) -> &[u32] {
        let lo = self.start[t] as usize;
        let hi = self.start[t + 1] as usize;
        &self.items[lo..hi]
    }
}

fn bin(pieces: &Pieces, tile: usize, tiles_x: usize, tiles_y: usize) -> Bins {
    // Tile ranges `(x0, x1, y0, y1)` inclusive, or `None` for an empty box.
    let range = |i: usize| {
        let b = pieces.tri(i)?.bbox;
        (b[2] > b[0] && b[3] > b[1]).then(|| {
            (
                b[0] as usize / tile,
                ((b[2] as usize - 1) / tile).min(tiles_x - 1),
                b[1] as usize / tile,
                ((b[3] as usize - 1) / tile).min(tiles_y - 1),
            )
        })
    };
    let n = tiles_x * tiles_y;
    // Consecutive runs of pieces are binned in parallel, each into its own per-tile lists;
    // concatenating the runs' lists tile by tile keeps every tile's pieces in piece order.
    const RUN: usize = 8192;
    let end = pieces.index_end();
    let runs: Vec<Vec<Vec<u32>>> = (0..end.div_ceil(RUN))
        .into_par_iter()
        .map(|r| {
            let mut lists = vec![Vec::new(); n];
            for i in r * RUN..((r + 1) * RUN).min(end) {
                if let Some((a, b, c, d)) = range(i) {
                    for ty in c..=d {
                        for tx in a..=b {
                            lists[ty * tiles_x + tx].push(i as u32);
                        }
                    }
                }
            }
            lists
        })
        .collect();
    let mut start = Vec::with_capacity(n + 1);
    let total: usize = runs.iter().flatten().map(Vec::len).sum();
    let mut items = Vec::with_capacity(total);
    start.push(0);
    for t in 0..n {
        for run in &runs {
            items.extend_from_slice(&run[t]);
        }
        start.push(items.len() as u32);
    }
    Bins { start, items }
}

fn raster_one(
    s: &SetupTri,
    index: u32,
    (x0, x1, y0, y1): (usize, usize, usize, usize),
    (ox, oy): (f64, f64),
    tile: usize,
    zbuf: &mut [f64],
    hit: &mut [(u32, [f64; 2])],
) {
    let [bx0, by0, bx1, by1] = s.bbox.map(|v| v as usize);
    let (xa, xb) = (bx0.max(x0), bx1.min(x1));
    let (ya, yb) = (by0.max(y0), by1.min(y1));
    if xa >= xb || ya >= yb {
        return;
    }
    let [e0, e1, e2] = s.edges();
    // The three edge functions are tested without early exits: the small triangles of a
    // dense mesh cover a pixel or two of their box, and data-dependent branches per edge
    // would mostly mispredict.
    let ins = |l: f64, e: &Edge| l > 0.0 || (l == 0.0 && e.owns);
    for y in ya..yb {
        let py = y as f64 + oy;
        let (r0, r1, r2) = (e0.row(py), e1.row(py), e2.row(py));
        let row = (y - y0) * tile;
        for x in xa..xb {
            let px = x as f64 + ox;
            let (l0, l1, l2) = (e0.at(r0, px), e1.at(r1, px), e2.at(r2, px));
            let inside = ins(l0, &e0) & ins(l1, &e1) & ins(l2, &e2);
            let lam = [l0 * s.inv_area, l1 * s.inv_area, l2 * s.inv_area];
            let iz = lam[0] * s.inv_z[0] + lam[1] * s.inv_z[1] + lam[2] * s.inv_z[2];
            let l = row + (x - x0);
            if let (Some(z), Some(h)) = (zbuf.get_mut(l), hit.get_mut(l))
                && inside
                && iz > *z
            {
                *z = iz;
                *h = (index, [lam[0], lam[1]]);
            }
        }
    }
}

fn fragment(
    g: &Geometry,
    s: &SetupTri,
    clip: Option<&ClipBary>,
    lam: [f64; 3],
    inv_z: f64,
) -> Fragment {
    // Perspective-correct weights over the screen vertices.
    let w = [
        lam[0] * s.inv_z[0],
        lam[1] * s.inv_z[1],
        lam[2] * s.inv_z[2],
    ];
    let sum = w[0] + w[1] + w[2];
    let mut b = [w[0] / sum, w[1] / sum, w[2] / sum];
    if let Some(c) = clip {
        let mut o = [0f64; 3];
        for (k, bk) in b.iter().enumerate() {
            for j in 0..3 {
                o[j] += bk * c[k][j];
            }
        }
        b = o;
    }
    let t = s.tri as usize;
    Fragment {
        triangle: s.tri,
        object: g.tri_object[t],
        domain: g.tri_domain[t],
        bary: b.map(|v| v as f32),
        depth: 1.0 / inv_z,
    }
}

/// Clips triangle `t` against the near plane, projects it and sets up its barycentric
/// planes: 0, 1 or 2 screen triangles.
/// Projects triangle `t` when the near plane leaves it whole (`None` when it cuts it,
/// when the triangle lies behind it, or when its object is excluded).
fn setup_triangle(
    g: &Geometry,
    cam_pos: &[Vec3],
    screen: &[(f64, f64)],
    camera: &Camera,
    options: &RasterOptions,
    t: usize,
) -> Option<SetupTri> {
    if options.exclude_object == Some(g.tri_object[t]) {
        return None;
    }
    let idx = g.triangles[t];
    let c = idx.map(|i| cam_pos[i as usize]);
    if c.iter().all(|p| p.z >= options.near) {
        setup_screen(camera, idx.map(|i| screen[i as usize]), c, t as u32)
    } else {
        None
    }
}

/// Piece `piece` (0 or 1) of triangle `t` clipped against the near plane
/// (Sutherland–Hodgman, carrying barycentrics: a triangle or a quadrilateral, fanned).
fn clipped_piece(
    g: &Geometry,
    cam_pos: &[Vec3],
    camera: &Camera,
    options: &RasterOptions,
    t: usize,
    piece: usize,
) -> Option<(SetupTri, ClipBary)> {
    if options.exclude_object == Some(g.tri_object[t]) {
        return None;
    }
    let idx = g.triangles[t];
    let c = idx.map(|i| cam_pos[i as usize]);
    let near = options.near;
    let ident = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let mut poly = [(Vec3::zeros(), [0.0; 3]); 4];
    let mut len = 0;
    for k in 0..3 {
        let (p, bp) = (c[k], ident[k]);
        let (q, bq) = (c[(k + 1) % 3], ident[(k + 1) % 3]);
        if p.z >= near && len < 4 {
            poly[len] = (p, bp);
            len += 1;
        }
        if (p.z >= near) != (q.z >= near) && len < 4 {
            // Interpolate from the endpoint with the smaller vertex index, so the
            // triangle on the other side of this edge gets the same point.
            let ((p0, b0), (p1, b1)) = if idx[k] <= idx[(k + 1) % 3] {
                ((p, bp), (q, bq))
            } else {
                ((q, bq), (p, bp))
            };
            let s = (near - p0.z) / (p1.z - p0.z);
            let mut x = p0 + (p1 - p0) * s;
            x.z = near;
            let bx = [
                b0[0] + (b1[0] - b0[0]) * s,
                b0[1] + (b1[1] - b0[1]) * s,
                b0[2] + (b1[2] - b0[2]) * s,
            ];
            poly[len] = (x, bx);
            len += 1;
        }
    }
    let k = piece + 1;
    if k + 1 >= len {
        return None;
    }
    let (a, b, c2) = (poly[0], poly[k], poly[k + 1]);
    project(camera, [a.0, b.0, c2.0], t as u32).map(|s| (s, [a.1, b.1, c2.1]))
}

fn project(camera: &Camera, c: [Vec3; 3], tri: u32) -> Option<SetupTri> {
    setup_screen(camera, c.map(|v| camera.project(&v)), c, tri)
}

/// Sets up a triangle from its screen positions `p` and camera-space corners `c`.
fn setup_screen(camera: &Camera, p: [(f64, f64); 3], c: [Vec3; 3], tri: u32) -> Option<SetupTri> {
    // Doubled signed area from edge 0's function at vertex 0.
    let raw = |a: (f64, f64), b: (f64, f64), q: (f64, f64)| {
        (b.0 - a.0) * (q.1 - a.1) - (b.1 - a.1) * (q.0 - a.0)
    };
    let area = raw(p[1], p[2], p[0]);
    if !(area.is_finite() && area != 0.0) {
        return None;
    }
    let orient = area.signum();
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let min_x = p.iter().map(|q| q.0).fold(f64::INFINITY, f64::min);
    let max_x = p.iter().map(|q| q.0).fold(f64::NEG_INFINITY, f64::max);
    let min_y = p.iter().map(|q| q.1).fold(f64::INFINITY, f64::min);
    let max_y = p.iter().map(|q| q.1).fold(f64::NEG_INFINITY, f64::max);
    if max_x < 0.0 || max_y < 0.0 || min_x >= w || min_y >= h {
        return None;
    }
    // Sample `x + ox`, `ox ∈ [0, 1)`, can reach `min_x` only from pixel `floor(min_x)` on.
    let x0 = min_x.floor().max(0.0) as u32;
    let y0 = min_y.floor().max(0.0) as u32;
    let x1 = (max_x.floor() + 1.0).min(w) as u32;
    let y1 = (max_y.floor() + 1.0).min(h) as u32;
    if x0 >= x1 || y0 >= y1 {
        return None;
    }
    Some(SetupTri {
        p,
        inv_area: 1.0 / area.abs(),
        orient,
        inv_z: c.map(|v| 1.0 / v.z),
        bbox: [x0, y0, x1, y1],
        tri,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::scene::CameraSpec;

    /// Deferred shading normals are those of an eagerly added object, bit for bit, for
    /// deferred runs first, last and between stored ones, and the stored runs around them
    /// keep theirs.
    #[test]
    fn deferred_normals_equal_the_eager_ones() {
        use crate::mesh::r#gen::{self, LensSpec};
        let lens = r#gen::lens(
            &LensSpec {
                rho1: 0.6,
                rho2: -0.4,
                thickness: 0.8,
                aperture: 1.0,
            },
            8,
            24,
        )
        .unwrap();
        let ball = r#gen::sphere(0.7, 10, 20).unwrap();
        let opts = NormalOptions::default();
        let normals = |m: &Mesh| shading_normals(m, &opts).unwrap();
        let fragments = |g: &Geometry| -> Vec<V3> {
            (0..g.triangle_count() as u32)
                .flat_map(|t| {
                    [[1.0, 0.0, 0.0], [0.2, 0.3, 0.5], [0.0, 0.0, 1.0]].map(|bary| {
                        g.shading_normal(&Fragment {
                            triangle: t,
                            object: 0,
                            domain: 0,
                            bary,
                            depth: 1.0,
                        })
                    })
                })
                .collect()
        };
        let meshes = [&lens, &ball, &lens];
        let mut eager = Geometry::new();
        for (i, m) in meshes.iter().enumerate() {
            eager
                .add(m.positions(), m.triangles(), &normals(m), i as u32, &[])
                .unwrap();
        }
        let want = fragments(&eager);
        for deferred in [
            [true, false, false],
            [false, true, false],
            [false, true, true],
        ] {
            let mut g = Geometry::new();
            for (i, (m, d)) in meshes.iter().zip(deferred).enumerate() {
                if d {
                    g.add_deferred(m.positions(), m.triangles(), &opts, i as u32, &[])
                        .unwrap();
                } else {
                    g.add(m.positions(), m.triangles(), &normals(m), i as u32, &[])
                        .unwrap();
                }
            }
            assert_eq!(fragments(&g), want, "{deferred:?}");
            assert_eq!(g.face_normals, eager.face_normals);
        }
    }

    fn camera(w: u32, h: u32) -> Camera {
        Camera::new(&CameraSpec {
            position: Vec3::new(0.0, 0.0, 5.0),
            look_at: Vec3::zeros(),
            up: Vec3::y(),
            fov_y_deg: 40.0,
            width: w,
            height: h,
        })
    }

    fn quad(corners: [Vec3; 4]) -> (Vec<Vec3>, Vec<[u32; 3]>, Vec<[Vec3; 3]>) {
        let n = (corners[1] - corners[0])
            .cross(&(corners[2] - corners[0]))
            .normalize();
        (
            corners.to_vec(),
            vec![[0, 1, 2], [0, 2, 3]],
            vec![[n; 3], [n; 3]],
        )
    }

    /// Every pixel of a frame covered by a tilted plane gets the analytic depth of the
    /// camera ray's hit with that plane: perspective-correct interpolation.
    #[test]
    fn depth_and_barycentrics_are_perspective_correct() {
        let cam = camera(64, 48);
        // A plane tilted 60° about the x axis, much larger than the view.
        let c = [
            Vec3::new(-20.0, -20.0, -15.0),
            Vec3::new(20.0, -20.0, -15.0),
            Vec3::new(20.0, 20.0, 8.0),
            Vec3::new(-20.0, 20.0, 8.0),
        ];
        let (p, t, n) = quad(c);
        let mut g = Geometry::new();
        g.add(&p, &t, &n, 7, &[]).unwrap();
        let normal = (c[1] - c[0]).cross(&(c[2] - c[0])).normalize();
        let mut out = vec![(0.0f64, 0u32, [0f32; 3], 0u32); 64 * 48];
        rasterize(
            &g,
            &cam,
            &[(0.5, 0.5)],
            &RasterOptions::default(),
            &mut out,
            |px, s, f| {
                let f = f.expect("plane covers the frame");
                assert_eq!(f.object, 7);
                // Analytic hit along the pixel's ray.
                let d = cam.pixel_direction(s.film.0, s.film.1);
                let tt = (c[0] - cam.origin).dot(&normal) / d.dot(&normal);
                let hitp = cam.origin + d * tt;
                let depth = (hitp - cam.origin).dot(&cam.forward);
                // Tolerance: the part of the plane behind the camera is clipped at near = 1e-6,
                // which puts clipped vertices ~1e7 pixels off screen; f64 edge functions then
                // keep ~9 digits, far beyond the f32 the shading uses.
                assert!(
                    (f.depth - depth).abs() < 1e-7 * depth,
                    "{} {}",
                    f.depth,
                    depth
                );
                let entry = g.entry_point(f);
                assert!((entry - hitp).norm() < 1e-4 * depth, "{entry} {hitp}");
                // Barycentrics reproduce the hit point.
                let tri = g.triangles[f.triangle as usize].map(|i| g.positions[i as usize]);
                let q = tri[0] * f64::from(f.bary[0])
                    + tri[1] * f64::from(f.bary[1])
                    + tri[2] * f64::from(f.bary[2]);
                assert!((q - hitp).norm() < 1e-4 * depth, "{q} {hitp}");
                *px = (f.depth, f.triangle, f.bary, px.3 + 1);
            },
        )
        .unwrap();
        assert!(out.iter().all(|p| p.3 == 1));
    }

    /// Two triangles sharing an edge, and a fan around a vertex: every sample is covered
    /// exactly once (top-left rule), at many sub-pixel offsets.
    #[test]
    fn shared_edges_cover_each_sample_once() {
        let cam = camera(40, 40);
        let mut g = Geometry::new();
        // A fan of 7 triangles around an off-centre vertex, covering a square.
        let centre = Vec3::new(0.13, -0.07, 0.0);
        let ring: Vec<Vec3> = (0..7)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 7.0;
                Vec3::new(1.2 * a.cos(), 1.2 * a.sin(), 0.0)
            })
            .collect();
        let mut pos = vec![centre];
        pos.extend(&ring);
        let tris: Vec<[u32; 3]> = (0..7).map(|k| [0, 1 + k, 1 + (k + 1) % 7]).collect();
        let norms = vec![[Vec3::z(); 3]; 7];
        g.add(&pos, &tris, &norms, 0, &[]).unwrap();
        let offsets = crate::render::camera::sample_offsets(16);
        let mut hits = vec![[0u8; 16]; 40 * 40];
        // Rasterise each triangle on its own and count how often each sample is covered.
        for k in 0..7 {
            let mut gk = Geometry::new();
            gk.add(&pos, &tris[k..k + 1], &norms[k..k + 1], 0, &[])
                .unwrap();
            rasterize(
                &gk,
                &cam,
                &offsets,
                &RasterOptions {
                    tile: 8,
                    ..Default::default()
                },
                &mut hits,
                |px, s, f| {
                    if f.is_some() {
                        px[s.sample] += 1;
                    }
                },
            )
            .unwrap();
        }
        // Inside the polygon every sample is hit exactly once; outside never more than once.
        let mut covered = 0;
        for (i, h) in hits.iter().enumerate() {
            for (s, &c) in h.iter().enumerate() {
                assert!(c <= 1, "pixel {i} sample {s} hit {c} times");
                covered += c as usize;
            }
        }
        assert!(covered > 1000, "{covered}");
        // Samples well inside the fan (near its centre) are all covered.
        let (cx, cy) = cam.project(&cam.to_camera(&centre));
        let (ix, iy) = (cx as usize, cy as usize);
        for dy in 0..3 {
            for dx in 0..3 {
                assert!(
                    hits[(iy - 1 + dy) * 40 + ix - 1 + dx]
                        .iter()
                        .all(|&c| c == 1)
                );
            }
        }
    }

    /// The nearer of two overlapping objects wins; an excluded object is invisible; a
    /// triangle crossing the near plane is clipped, not dropped or inverted.
    #[test]
    fn z_test_exclusion_and_near_clipping() {
        let cam = camera(32, 32);
        let (p1, t1, n1) = quad([
            Vec3::new(-5.0, -5.0, 0.0),
            Vec3::new(5.0, -5.0, 0.0),
            Vec3::new(5.0, 5.0, 0.0),
            Vec3::new(-5.0, 5.0, 0.0),
        ]);
        let (p2, t2, n2) = quad([
            Vec3::new(-0.5, -0.5, 1.0),
            Vec3::new(0.5, -0.5, 1.0),
            Vec3::new(0.5, 0.5, 1.0),
            Vec3::new(-0.5, 0.5, 1.0),
        ]);
        let mut g = Geometry::new();
        g.add(&p2, &t2, &n2, 1, &[]).unwrap();
        g.add(&p1, &t1, &n1, 0, &[]).unwrap();
        let run = |opts: RasterOptions| {
            let mut out = vec![u32::MAX; 32 * 32];
            rasterize(&g, &cam, &[(0.5, 0.5)], &opts, &mut out, |px, _, f| {
                *px = f.map_or(u32::MAX, |f| f.object)
            })
            .unwrap();
            out
        };
        let all = run(RasterOptions::default());
        assert_eq!(all[16 * 32 + 16], 1);
        assert_eq!(all[2 * 32 + 2], 0);
        let ex = run(RasterOptions {
            exclude_object: Some(1),
            ..Default::default()
        });
        assert_eq!(ex[16 * 32 + 16], 0);

        // A floor crossing the camera plane: the visible part must be rendered with
        // correct depths.
        let floor = [
            Vec3::new(-50.0, -1.0, -50.0),
            Vec3::new(50.0, -1.0, -50.0),
            Vec3::new(50.0, -1.0, 50.0),
            Vec3::new(-50.0, -1.0, 50.0),
        ];
        let (pf, tf, nf) = quad(floor);
        let mut g = Geometry::new();
        g.add(&pf, &tf, &nf, 0, &[]).unwrap();
        let mut out = vec![None; 32 * 32];
        rasterize(
            &g,
            &cam,
            &[(0.5, 0.5)],
            &RasterOptions::default(),
            &mut out,
            |px, s, f| {
                *px = f.map(|f| (f.depth, s.film));
            },
        )
        .unwrap();
        let mut n = 0;
        for (i, p) in out.iter().enumerate() {
            let y = i / 32;
            if y >= 17 {
                let (depth, film) = p.expect("lower half sees the floor");
                let d = cam.pixel_direction(film.0, film.1);
                let t = -1.0 / d.y;
                let expect = (d * t).dot(&cam.forward);
                // Same tolerance and reason as in the tilted-plane test.
                assert!((depth - expect).abs() < 1e-7 * expect, "{depth} {expect}");
                n += 1;
            } else if y < 15 {
                assert!(p.is_none(), "upper half must see no floor");
            }
        }
        assert!(n > 400);
    }

    /// Regression: edge functions of the two triangles sharing an edge were evaluated from
    /// different base vertices, so a pixel centre within rounding of the edge could fail
    /// both (a crack: 5 interior pixels of a 256² view of the reference biconvex lens showed
    /// the background). With canonical edges every pixel inside the silhouette of a closed
    /// tessellated lens or sphere is covered, from several viewpoints.
    #[test]
    fn no_cracks_between_adjacent_triangles() {
        use crate::render::scene::{LensShape, Shape, SphereShape};
        let shapes = [
            Shape::Lens(LensShape {
                rho1: 1.0 / 3.0,
                rho2: -1.0 / 3.0,
                thickness: 0.6,
                aperture: 1.0,
                center: Vec3::zeros(),
                axis: Vec3::new(0.0, 0.0, -1.0),
            }),
            Shape::Sphere(SphereShape {
                center: Vec3::zeros(),
                radius: 1.0,
            }),
        ];
        for shape in &shapes {
            let (p, t, n) = crate::render::tessellate(shape, (48, 128)).unwrap();
            let mut g = Geometry::new();
            g.add(&p, &t, &n, 0, &[]).unwrap();
            for pos in [
                Vec3::new(0.0, 0.0, 5.0),
                Vec3::new(3.0, 2.0, 3.5),
                Vec3::new(-0.5, -4.0, 1.0),
            ] {
                let cam = Camera::new(&CameraSpec {
                    position: pos,
                    look_at: Vec3::zeros(),
                    up: Vec3::y(),
                    fov_y_deg: 30.0,
                    width: 256,
                    height: 256,
                });
                let mut covered = vec![false; 256 * 256];
                rasterize(
                    &g,
                    &cam,
                    &[(0.5, 0.5)],
                    &RasterOptions::default(),
                    &mut covered,
                    |px, _, f| {
                        *px = f.is_some();
                    },
                )
                .unwrap();
                // Pixels whose four neighbours are all covered must be covered too: the
                // silhouette is convex, so an uncovered pixel inside it is a crack.
                for y in 1..255 {
                    for x in 1..255 {
                        let c = |dx: isize, dy: isize| {
                            covered[(y as isize + dy) as usize * 256 + (x as isize + dx) as usize]
                        };
                        if c(-1, 0) && c(1, 0) && c(0, -1) && c(0, 1) {
                            assert!(c(0, 0), "crack at pixel ({x}, {y}) from {pos}");
                        }
                    }
                }
                assert!(covered.iter().filter(|&&c| c).count() > 5000);
            }
        }
    }

    /// Back-face culling of a closed object changes nothing visible from outside (every
    /// pixel keeps the same nearest triangle); declaring the wrong winding culls the front
    /// and shows the far side; from inside the bounding box nothing is culled.
    #[test]
    fn culling_closed_objects_is_invisible() {
        use crate::render::scene::{Shape, SphereShape};
        let shape = Shape::Sphere(SphereShape {
            center: Vec3::zeros(),
            radius: 1.0,
        });
        let (p, t, n) = crate::render::tessellate(&shape, (24, 64)).unwrap();
        let run = |closure: Closure, eye: Vec3| {
            let mut g = Geometry::new();
            g.add(&p, &t, &n, 0, &[]).unwrap();
            g.set_closure(0, closure);
            let cam = Camera::new(&CameraSpec {
                position: eye,
                look_at: Vec3::new(0.0, 0.0, -0.1),
                up: Vec3::y(),
                fov_y_deg: 60.0,
                width: 64,
                height: 64,
            });
            let mut out = vec![(u32::MAX, 0.0); 64 * 64];
            rasterize(
                &g,
                &cam,
                &[(0.5, 0.5)],
                &RasterOptions::default(),
                &mut out,
                |px, _, f| {
                    if let Some(f) = f {
                        *px = (f.triangle, f.depth);
                    }
                },
            )
            .unwrap();
            out
        };
        let eye = Vec3::new(0.3, 0.4, 4.0);
        let open = run(Closure::Open, eye);
        assert!(open.iter().filter(|p| p.0 != u32::MAX).count() > 500);
        assert_eq!(run(Closure::Outward, eye), open);
        let wrong = run(Closure::Inward, eye);
        let mut farther = 0;
        for (a, b) in open.iter().zip(&wrong) {
            if a.0 != u32::MAX {
                assert!(b.1 >= a.1);
                farther += usize::from(b.1 > a.1 + 0.5);
            }
        }
        assert!(farther > 500, "{farther}");
        // Inside the bounding box (here inside the ball) nothing is culled.
        let inside = Vec3::new(0.0, 0.0, 0.5);
        assert_eq!(run(Closure::Outward, inside), run(Closure::Open, inside));
    }

    #[test]
    fn bad_inputs_are_errors() {
        let mut g = Geometry::new();
        let p = vec![Vec3::zeros(), Vec3::x(), Vec3::y()];
        assert!(g.add(&p, &[[0, 1, 3]], &[[Vec3::z(); 3]], 0, &[]).is_err());
        assert!(g.add(&p, &[[0, 1, 2]], &[], 0, &[]).is_err());
        assert!(
            g.add(&p, &[[0, 1, 2]], &[[Vec3::z(); 3]], 0, &[1, 2])
                .is_err()
        );
        g.add(&p, &[[0, 1, 2]], &[[Vec3::z(); 3]], 0, &[]).unwrap();
        let cam = camera(4, 4);
        let mut small = vec![0u8; 3];
        assert!(
            rasterize(
                &g,
                &cam,
                &[(0.5, 0.5)],
                &RasterOptions::default(),
                &mut small,
                |_, _, _| {}
            )
            .is_err()
        );
    }
}
