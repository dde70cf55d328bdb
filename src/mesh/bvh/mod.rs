//! Triangle meshes for ray tracing (the ground truth's tracer, and the lens domains' probes): an `obvhs` compressed wide BVH for traversal
//! and pbrt's watertight ray–triangle test in `f64` for the hits themselves.
//!
//! The BVH works in `f32` in a normalised frame (mesh bounds centred on the origin,
//! half-extent 1) on boxes padded by `BOX_PAD` (10⁻⁴), and each ray is first clipped to the
//! mesh bounds in `f64`, so the `f32` box tests see numbers of order one whatever
//! the scene's scale or the ray origin's distance: they can only add candidates,
//! never lose a hit. Hits, barycentrics, error bounds and the conservative `t > δt`
//! test are all `f64` on the original positions.

use std::time::Duration;

use glam::Vec3A;
use obvhs::BvhBuildParams;
use obvhs::aabb::Aabb;
use obvhs::cwbvh::CwBvh;
use obvhs::cwbvh::builder::build_cwbvh;

use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::{Mesh, NormalOptions, shading_normals};
use float::{difference_of_products, gamma};

pub(crate) mod float;

/// A ray: origin and unit direction, in world units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Where the ray starts.
    pub origin: Vec3,
    /// Unit direction.
    pub dir: Vec3,
}

impl Ray {
    /// The ray from `origin` along unit `dir`.
    pub fn new(origin: Vec3, dir: Vec3) -> Ray {
        Ray { origin, dir }
    }
}

/// A ray–surface intersection, with what the next ray needs to leave it safely.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceHit {
    /// Ray parameter of the hit.
    pub t: f64,
    /// The hit point (on the surface to within `p_err`).
    pub p: Vec3,
    /// Per-component absolute error bound of `p`.
    pub p_err: Vec3,
    /// Unit outward geometric normal.
    pub ng: Vec3,
    /// Unit shading normal, on the same side as `ng`.
    pub ns: Vec3,
    /// Which part of the shape was hit (triangle index, or cap/rim of a lens).
    pub part: u32,
}

/// Padding of every BVH box in the normalised frame (mesh half-extent = 1): three
/// orders of magnitude above the `f32` rounding of coordinates of order one.
const BOX_PAD: f32 = 1e-4;

/// A triangle mesh ready for ray tracing: positions, outward geometric normals,
/// per-corner unit shading normals, and a BVH.
pub struct TriangleMesh {
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    corner_normals: Vec<[Vec3; 3]>,
    face_normals: Vec<Vec3>,
    bvh: CwBvh,
    lo: Vec3,
    hi: Vec3,
    center: Vec3,
    scale: f64,
    flipped: bool,
}

impl std::fmt::Debug for TriangleMesh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TriangleMesh")
            .field("triangles", &self.triangles.len())
            .field("bounds", &(self.lo, self.hi))
            .field("flipped", &self.flipped)
            .finish_non_exhaustive()
    }
}

/// How many triangles a mesh may have for the tracer (`u32` primitive ids).
const MAX_TRIANGLES: usize = (u32::MAX - 1) as usize;

impl TriangleMesh {
    /// Prepares a validated mesh for tracing.
    ///
    /// `corner_normals` gives, per triangle, the shading normal at each of its three
    /// corners (in the mesh's corner order); without them they come from
    /// [`shading_normals`] with its defaults: the file's normals when it has them,
    /// otherwise area-weighted smooth normals that do not cross creases.
    /// A closed mesh wound inward (negative signed volume) is re-wound so that the
    /// geometric normal — which alone decides inside from outside — points out.
    ///
    /// Errors: [`Error::InvalidParameter`] when `corner_normals` does not hold one
    /// finite, non-zero triple per triangle; [`Error::TooLarge`] beyond `u32` ids.
    pub fn new(mesh: &Mesh, corner_normals: Option<Vec<[Vec3; 3]>>) -> Result<TriangleMesh> {
        let positions = mesh.positions().to_vec();
        let mut triangles = mesh.triangles().to_vec();
        if triangles.len() > MAX_TRIANGLES {
            return Err(Error::TooLarge {
                what: "triangles",
                got: triangles.len() as u64,
                limit: MAX_TRIANGLES as u64,
            });
        }
        let normals = match corner_normals {
            Some(n) => n,
            None => shading_normals(mesh, &NormalOptions::default())?,
        };
        if normals.len() != triangles.len() {
            return Err(Error::invalid(
                "shading normals",
                format!(
                    "{} triples for {} triangles",
                    normals.len(),
                    triangles.len()
                ),
            ));
        }
        let mut corner_normals = Vec::with_capacity(normals.len());
        for (t, corners) in normals.iter().enumerate() {
            let mut out = [Vec3::zeros(); 3];
            for (k, n) in corners.iter().enumerate() {
                let len = n.norm();
                if !(len.is_finite() && len > 0.0) {
                    return Err(Error::invalid(
                        "shading normals",
                        format!("corner {k} of triangle {t} is zero or not finite"),
                    ));
                }
                out[k] = n / len;
            }
            corner_normals.push(out);
        }

        // Orientation: flip a closed mesh whose signed volume is negative.
        let (lo, hi) = bounds(&positions);
        let center = (lo + hi) * 0.5;
        let flipped =
            mesh.stats().watertight && signed_volume(&positions, &triangles, &center) < 0.0;
        if flipped {
            for t in &mut triangles {
                t.swap(1, 2);
            }
            for n in &mut corner_normals {
                n.swap(1, 2);
            }
        }
        let face_normals: Vec<Vec3> = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| positions[i as usize]);
                (b - a).cross(&(c - a)).normalize()
            })
            .collect();

        let half = (hi - lo).max() * 0.5;
        let scale = if half > 0.0 { half } else { 1.0 };
        let aabbs: Vec<Aabb> = triangles
            .iter()
            .map(|t| {
                let corners = t.map(|i| to_f32(&((positions[i as usize] - center) / scale)));
                let mut b = Aabb::from_points(&corners);
                b.min -= Vec3A::splat(BOX_PAD);
                b.max += Vec3A::splat(BOX_PAD);
                b
            })
            .collect();
        let bvh = build_cwbvh(
            &aabbs,
            BvhBuildParams::medium_build(),
            &mut Duration::default(),
        );
        let pad = Vec3::repeat(f64::from(BOX_PAD) * scale);
        Ok(TriangleMesh {
            positions,
            triangles,
            corner_normals,
            face_normals,
            bvh,
            lo: lo - pad,
            hi: hi + pad,
            center,
            scale,
            flipped,
        })
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    /// Whether the mesh has no triangles (never, for a validated mesh).
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// Whether construction re-wound the triangles to make normals point outward.
    pub fn was_flipped(&self) -> bool {
        self.flipped
    }

    /// The outward unit geometric normal of triangle `t`, if it exists.
    pub fn face_normal(&self, t: usize) -> Option<Vec3> {
        self.face_normals.get(t).copied()
    }

    /// The nearest hit with `0 < t < t_max`, if any.
    pub fn intersect(&self, ray: &Ray, t_max: f64) -> Option<SurfaceHit> {
        let (t_in, t_out) = clip_to_box(ray, &self.lo, &self.hi)?;
        let t_lo = t_in.max(0.0);
        let t_hi = t_out.min(t_max);
        if t_lo > t_hi {
            return None;
        }
        let o = (ray.origin + ray.dir * t_lo - self.center) / self.scale;
        let local = obvhs::ray::Ray::new(to_f32(&o), to_f32(&ray.dir), 0.0, f32::INFINITY);
        let mut best: Option<(f64, usize, [f64; 3])> = None;
        let mut limit = t_max;
        let mut record = obvhs::ray::RayHit::none();
        self.bvh.ray_traverse(local, &mut record, |_, id| {
            let Some(&tri) = self.bvh.primitive_indices.get(id) else {
                return f32::INFINITY;
            };
            let tri = tri as usize;
            match self.intersect_triangle(ray, tri, limit) {
                Some((t, b)) => {
                    limit = t;
                    best = Some((t, tri, b));
                    // Rounded up so the f32 traversal never prunes a closer box.
                    let tl = (t - t_lo) / self.scale;
                    (tl.max(0.0) as f32).next_up()
                }
                None => f32::INFINITY,
            }
        });
        let (t, tri, b) = best?;
        self.surface_hit(t, tri, b)
    }

    /// The hit of the ray on triangle `tri` alone, with `0 < t < t_max`, if it meets it:
    /// the hit [`TriangleMesh::intersect`] gives when that triangle is the nearest (a
    /// renderer that knows the triangle from its z-buffer skips the traversal).
    pub fn intersect_triangle_at(&self, ray: &Ray, tri: usize, t_max: f64) -> Option<SurfaceHit> {
        let (t, b) = self.intersect_triangle(ray, tri, t_max)?;
        self.surface_hit(t, tri, b)
    }

    /// The hit at `t` on triangle `tri` with barycentrics `b`: the point, its error bound,
    /// and the normals.
    fn surface_hit(&self, t: f64, tri: usize, b: [f64; 3]) -> Option<SurfaceHit> {
        let [i0, i1, i2] = self.triangles.get(tri)?.map(|i| i as usize);
        let (p0, p1, p2) = (
            *self.positions.get(i0)?,
            *self.positions.get(i1)?,
            *self.positions.get(i2)?,
        );
        let p = p0 * b[0] + p1 * b[1] + p2 * b[2];
        let p_err = ((p0 * b[0]).abs() + (p1 * b[1]).abs() + (p2 * b[2]).abs()) * gamma(7);
        let ng = *self.face_normals.get(tri)?;
        let [n0, n1, n2] = *self.corner_normals.get(tri)?;
        let mut ns = n0 * b[0] + n1 * b[1] + n2 * b[2];
        let len = ns.norm();
        ns = if len > 0.0 && len.is_finite() {
            ns / len
        } else {
            ng
        };
        if ns.dot(&ng) < 0.0 {
            ns = -ns;
        }
        Some(SurfaceHit {
            t,
            p,
            p_err,
            ng,
            ns,
            part: tri as u32,
        })
    }

    /// pbrt-v4's watertight ray–triangle test (Woop et al.) in `f64`: `(t, barycentrics)`
    /// for a hit with `δt < t < t_max`, where `δt` bounds the rounding error of `t` so
    /// a ray leaving the triangle's surface cannot hit it again.
    fn intersect_triangle(&self, ray: &Ray, tri: usize, t_max: f64) -> Option<(f64, [f64; 3])> {
        let [i0, i1, i2] = self.triangles.get(tri)?.map(|i| i as usize);
        let (o, d) = (ray.origin, ray.dir);
        let mut p0t = self.positions[i0] - o;
        let mut p1t = self.positions[i1] - o;
        let mut p2t = self.positions[i2] - o;
        let kz = d.abs().imax();
        let kx = (kz + 1) % 3;
        let ky = (kx + 1) % 3;
        let permute = |v: Vec3| Vec3::new(v[kx], v[ky], v[kz]);
        let dp = permute(d);
        p0t = permute(p0t);
        p1t = permute(p1t);
        p2t = permute(p2t);
        let sx = -dp.x / dp.z;
        let sy = -dp.y / dp.z;
        let sz = 1.0 / dp.z;
        for p in [&mut p0t, &mut p1t, &mut p2t] {
            p.x += sx * p.z;
            p.y += sy * p.z;
        }
        let e0 = difference_of_products(p1t.x, p2t.y, p1t.y, p2t.x);
        let e1 = difference_of_products(p2t.x, p0t.y, p2t.y, p0t.x);
        let e2 = difference_of_products(p0t.x, p1t.y, p0t.y, p1t.x);
        if (e0 < 0.0 || e1 < 0.0 || e2 < 0.0) && (e0 > 0.0 || e1 > 0.0 || e2 > 0.0) {
            return None;
        }
        let det = e0 + e1 + e2;
        if det == 0.0 {
            return None;
        }
        p0t.z *= sz;
        p1t.z *= sz;
        p2t.z *= sz;
        let t_scaled = e0 * p0t.z + e1 * p1t.z + e2 * p2t.z;
        if det < 0.0 && (t_scaled >= 0.0 || t_scaled < t_max * det) {
            return None;
        }
        if det > 0.0 && (t_scaled <= 0.0 || t_scaled > t_max * det) {
            return None;
        }
        let inv_det = 1.0 / det;
        let b = [e0 * inv_det, e1 * inv_det, e2 * inv_det];
        let t = t_scaled * inv_det;
        if t >= t_max {
            return None;
        }

        // Conservative t > 0 (pbrt-v4, "Triangle::Intersect", error bounds of t).
        let max_zt = p0t.z.abs().max(p1t.z.abs()).max(p2t.z.abs());
        let delta_z = gamma(3) * max_zt;
        let max_xt = p0t.x.abs().max(p1t.x.abs()).max(p2t.x.abs());
        let max_yt = p0t.y.abs().max(p1t.y.abs()).max(p2t.y.abs());
        let delta_x = gamma(5) * (max_xt + max_zt);
        let delta_y = gamma(5) * (max_yt + max_zt);
        let delta_e = 2.0 * (gamma(2) * max_xt * max_yt + delta_y * max_xt + delta_x * max_yt);
        let max_e = e0.abs().max(e1.abs()).max(e2.abs());
        let delta_t =
            3.0 * (gamma(3) * max_e * max_zt + delta_e * max_zt + delta_z * max_e) * inv_det.abs();
        if t <= delta_t {
            return None;
        }
        Some((t, b))
    }
}

fn to_f32(v: &Vec3) -> Vec3A {
    Vec3A::new(v.x as f32, v.y as f32, v.z as f32)
}

fn bounds(points: &[Vec3]) -> (Vec3, Vec3) {
    let mut lo = Vec3::repeat(f64::INFINITY);
    let mut hi = Vec3::repeat(f64::NEG_INFINITY);
    for p in points {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    (lo, hi)
}

/// Six times the signed volume enclosed by the triangles, about `origin`.
fn signed_volume(positions: &[Vec3], triangles: &[[u32; 3]], origin: &Vec3) -> f64 {
    triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| positions[i as usize] - origin);
            a.dot(&b.cross(&c))
        })
        .sum()
}

/// The slab test in `f64`: the parameter interval inside the box, if any.
fn clip_to_box(ray: &Ray, lo: &Vec3, hi: &Vec3) -> Option<(f64, f64)> {
    let mut t0 = f64::NEG_INFINITY;
    let mut t1 = f64::INFINITY;
    for i in 0..3 {
        let inv = 1.0 / ray.dir[i];
        let mut a = (lo[i] - ray.origin[i]) * inv;
        let mut b = (hi[i] - ray.origin[i]) * inv;
        if a > b {
            std::mem::swap(&mut a, &mut b);
        }
        if a.is_nan() || b.is_nan() {
            // Direction component 0 with the origin exactly on a slab plane.
            if ray.origin[i] < lo[i] || ray.origin[i] > hi[i] {
                return None;
            }
            continue;
        }
        // Widen by the rounding of the two operations (pbrt's 1 + 2γ(3)).
        a -= a.abs() * 2.0 * gamma(3);
        b += b.abs() * 2.0 * gamma(3);
        t0 = t0.max(a);
        t1 = t1.min(b);
    }
    (t0 <= t1).then_some((t0, t1))
}
