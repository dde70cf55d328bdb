//! Probe rays: the exact paths through a mesh that the lens domains are judged on.
//!
//! A domain's optical error is measured, not modelled: a grid of rays from the view
//! the domains serve (a camera's eye, or parallel rays along a direction) is traced
//! exactly through the mesh itself — its triangles in a BVH
//! ([`crate::mesh::bvh::TriangleMesh`]), exact Snell at the shading normals, total
//! internal reflection as a mirror, as the ground truth renders it — and each probe
//! keeps where it entered, the direction it took inside, the faces it met after that
//! and the direction it finally left in. The domains' caps then let the same inner
//! ray out ([`super::sheet::Sheets::leave`]), and the angle between the two final
//! directions is that probe's error.
//!
//! Owns [`View`] and `Probe`. Does no IO.

use rayon::prelude::*;

use crate::math::Vec3;
use crate::mesh::Mesh;
use crate::mesh::bvh::{Ray, TriangleMesh, float::offset_ray_origin};
use crate::optics::snell::{Refraction, refract};

/// Where the probe rays come from.
#[derive(Clone, Debug, PartialEq)]
pub enum View {
    /// From a camera at this point, toward the mesh.
    Eye(Vec3),
    /// Parallel rays along each of these directions (unit or not), over the whole mesh.
    Along(Vec<Vec3>),
    /// Parallel rays along each direction over the ball `(centre, radius)` it goes
    /// with (each solid's own axis over that solid).
    Over(Vec<(Vec3, Vec3, f64)>),
}

/// One exact path through the mesh.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Probe {
    /// The ray as it started, toward the mesh: origin and unit direction.
    pub(crate) origin: Vec3,
    pub(crate) dir: Vec3,
    /// The face it entered the glass by.
    pub(crate) entry_face: u32,
    /// Where it entered the glass (on the surface).
    pub(crate) entry: Vec3,
    /// Its unit direction inside after the entry refraction.
    pub(crate) inside: Vec3,
    /// The unit direction it finally left the mesh in.
    pub(crate) truth: Vec3,
    /// The triangles it met after the entry, in order (at most [`MAX_EVENTS`]).
    pub(crate) faces: Vec<u32>,
    /// Which set of the view it belongs to (its direction, in [`View`]'s order).
    pub(crate) set: u32,
}

/// Probe rays across each side of the grid.
pub(crate) const GRID: usize = 128;
/// Surface interactions a probe may take after its entry; longer paths are dropped.
pub(crate) const MAX_EVENTS: usize = 8;

/// The probes of `mesh` (traced as `tm`, glass of index `ior`) seen from `view`: grids
/// of rays (about [`GRID`]² in all) over the disc that bounds the mesh (or the ball of
/// the set) as seen along each direction, keeping those that enter the glass and leave
/// it within [`MAX_EVENTS`].
pub(crate) fn probes(mesh: &Mesh, tm: &TriangleMesh, view: &View, ior: f64) -> Vec<Probe> {
    let (lo, hi) = mesh.bounds();
    let centre = (lo + hi) * 0.5;
    let radius = 0.5 * (hi - lo).norm() * 1.02;
    if !(radius.is_finite() && radius > 0.0) {
        return Vec::new();
    }
    // Each set of rays: an origin rule, the grid's plane normal, centre and radius.
    let sets: Vec<(Option<Vec3>, Vec3, Vec3, f64)> = match view {
        View::Eye(eye) => {
            let d = centre - eye;
            match d.try_normalize(0.0) {
                Some(d) => vec![(Some(*eye), d, centre, radius)],
                None => Vec::new(),
            }
        }
        View::Along(dirs) => dirs
            .iter()
            .filter_map(|d| d.try_normalize(0.0))
            .map(|d| (None, d, centre, radius))
            .collect(),
        View::Over(sets) => sets
            .iter()
            .filter_map(|(d, c, r)| Some((None, d.try_normalize(0.0)?, *c, *r * 1.02)))
            .filter(|s| s.3.is_finite() && s.3 > 0.0)
            .collect(),
    };
    // About [`GRID`]² rays in all.
    let grid = ((GRID as f64 / (sets.len().max(1) as f64).sqrt()).round() as usize).clamp(16, GRID);
    sets.iter()
        .enumerate()
        .flat_map(|(set, &(eye, d, centre, radius))| {
            let (e1, e2) = basis(&d);
            (0..grid * grid)
                .into_par_iter()
                .filter_map(|k| {
                    let (i, j) = (k % grid, k / grid);
                    let s = |v: usize| ((v as f64 + 0.5) / grid as f64 * 2.0 - 1.0) * radius;
                    let target = centre + e1 * s(i) + e2 * s(j);
                    let (origin, dir) = match eye {
                        Some(e) => (e, (target - e).try_normalize(0.0)?),
                        None => (target - d * (2.0 * radius), d),
                    };
                    trace(tm, origin, dir, ior).map(|p| Probe {
                        set: set as u32,
                        ..p
                    })
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

/// Two unit vectors completing `d` to a right-handed orthonormal basis.
fn basis(d: &Vec3) -> (Vec3, Vec3) {
    let helper = if d.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let e1 = d.cross(&helper).normalize();
    (e1, d.cross(&e1))
}

/// The exact path of the ray from `origin` along unit `dir` through `tm`: `None` when
/// it misses, meets the mesh from inside first, or takes more than [`MAX_EVENTS`]
/// interactions after its entry.
fn trace(tm: &TriangleMesh, origin: Vec3, dir: Vec3, ior: f64) -> Option<Probe> {
    let first = tm.intersect(&Ray::new(origin, dir), f64::INFINITY)?;
    if dir.dot(&first.ng) >= 0.0 {
        return None;
    }
    let inside = match refract(&dir, &first.ns, 1.0, ior) {
        Refraction::Refracted(t) => t.normalize(),
        Refraction::TotalInternalReflection(_) => return None,
    };
    let mut ray = Ray::new(
        offset_ray_origin(&first.p, &first.p_err, &first.ng, &inside),
        inside,
    );
    let mut faces = Vec::new();
    loop {
        let Some(hit) = tm.intersect(&ray, f64::INFINITY) else {
            return Some(Probe {
                origin,
                dir,
                entry_face: first.part,
                entry: first.p,
                inside,
                truth: ray.dir,
                faces,
                set: 0,
            });
        };
        if faces.len() >= MAX_EVENTS {
            return None;
        }
        faces.push(hit.part);
        let entering = ray.dir.dot(&hit.ng) < 0.0;
        let (from, to) = if entering { (1.0, ior) } else { (ior, 1.0) };
        let next = match refract(&ray.dir, &hit.ns, from, to) {
            Refraction::Refracted(t) | Refraction::TotalInternalReflection(t) => t.normalize(),
        };
        ray = Ray::new(offset_ray_origin(&hit.p, &hit.p_err, &hit.ng, &next), next);
    }
}
