//! [`Geometry`]: every triangle of a frame with its object, lens domain, face normal and
//! shading normals (stored, or computed on the first look-up for a deferred mesh), and
//! the closures and bounds of its objects. The rasterizer reads its arrays directly.

use glam::Vec3 as V3;
use rayon::prelude::*;

use super::Fragment;
use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::{Mesh, NormalOptions, shading_normals};

/// All triangles of a frame, in world coordinates.
#[derive(Clone, Debug, Default)]
pub struct Geometry {
    pub(super) positions: Vec<Vec3>,
    pub(super) triangles: Vec<[u32; 3]>,
    normals: Vec<[V3; 3]>,
    pub(super) face_normals: Vec<V3>,
    pub(super) tri_object: Vec<u32>,
    pub(super) tri_domain: Vec<u32>,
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
    pub(super) fn cull_signs(&self, eye: &Vec3) -> Vec<i8> {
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
