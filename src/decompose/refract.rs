//! Refraction through several lens domains (Sec. 6, Fig. 6 of the paper): a ray
//! through a multi-domain object crosses the domains it meets, in the order it meets
//! them. A lens domain is crossed by Procedure 1
//! ([`crate::optics::mirror::procedure1`]): the exit ray of one lens is the incident
//! ray of the next, and the `M_u` mirrors about the lens planes compose along the way.
//! A shell domain is one refracting surface ([`crate::optics::trace::refract_surface`]):
//! the ray enters the glass there where it meets the shell's outward side and leaves it
//! where it meets the inner one, so that two shells of a closed solid met one after the
//! other (its front and its back) act as the thick lens they bound, the path between
//! them in the glass.
//!
//! A domain's caps extend over its whole aperture disc, but the pieces of a solid split
//! finely cover wedges and rings of theirs. [`DomainLenses::with_footprints`] clips each
//! domain to the [`Footprint`] of its faces across its lens plane, so that a ray passing
//! through the rest of the disc does not meet it, and takes a shell's outward side from
//! the faces where the ray meets it (the exact model; the paraxial one, which acts at the
//! vertex plane, from the shell's faces as a whole).
//!
//! Owns [`DomainLenses`] (the placed domains of a [`Decomposition`]) and
//! [`MultiRefraction`] (what a ray did). The optics — exact Snell or the paraxial
//! transfer of eq. 7–8, the mirrors — are [`crate::optics`]'s; this module only decides
//! which domain comes next: of the domains not crossed yet, the one the ray meets
//! first ahead of its current point, and in which medium the ray travels.

use crate::fit::Lens;
use crate::math::{Mat3, Vec2, Vec3};
use crate::mesh::Mesh;
use crate::optics::mirror::{PlacedLens, Procedure1, procedure1};
use crate::optics::snell::{Refraction, refract};
use crate::optics::trace::{
    Model, Status, SurfaceStep, TraceOptions, refract_surface, sphere_roots,
};

use super::{Decomposition, DomainKind};

/// The domains of a decomposition placed in the world, ready to refract rays.
#[derive(Clone, Debug, PartialEq)]
pub struct DomainLenses {
    /// Per domain, its lens as [`crate::optics`] places it (vertex 1 as origin); a
    /// shell's surface is its surface 1.
    placed: Vec<PlacedLens>,
    /// Per domain, lens or shell.
    kinds: Vec<DomainKind>,
    /// Per domain, whether its outward side is along its axis (`+z` of its frame):
    /// which way a shell is crossed, into the glass or out of it.
    outward: Vec<bool>,
    /// Per domain, a sphere (centre, radius) around its caps: a ray that misses it
    /// misses the domain, without a trace.
    bounds: Vec<(Vec3, f64)>,
    /// Per domain, where its faces lie across its lens plane ([`Footprint`]); `None`:
    /// the whole aperture.
    footprints: Vec<Option<Footprint>>,
}

/// Where a domain's faces lie across its lens plane: a grid of
/// [`Footprint::CELLS`]² cells over the square `[−aperture, aperture]²` of the lens
/// frame's `(x, y)`, each marked when a face projected onto the plane comes within a
/// cell's half-diagonal of its centre. A domain's caps stand for its faces only there:
/// a domain that covers a wedge or a ring of its aperture disc (as the pieces of a solid
/// split finely do) does not refract rays that pass through the rest of the disc.
#[derive(Clone, Debug, PartialEq)]
pub struct Footprint {
    aperture: f64,
    /// Cells of faces on the vertex half of the surface's sphere, then of faces beyond
    /// its equator (a shell that wraps round a bulb): `2 × CELLS²`; per cell, 0 when no
    /// face is there, else the side the faces there face (their outward normals, by
    /// the winding, area-weighted): `1` along the sphere's normal field
    /// `(−ρx, −ρy, 1 − ρw)`, `−1` against it.
    cells: Vec<i8>,
}

impl Footprint {
    /// Cells along each side of the grid.
    pub const CELLS: usize = 64;

    /// The footprint of the triangles `faces` of `mesh` on the plane of `lens`, each
    /// on the half of the sphere of surface 1 (`rho1` at vertex 1) its centroid lies on.
    pub fn new(mesh: &Mesh, faces: &[u32], lens: &Lens) -> Footprint {
        let n = Footprint::CELLS;
        let a = lens.aperture.abs().max(f64::MIN_POSITIVE);
        let cell = 2.0 * a / n as f64;
        let reach = 0.5 * std::f64::consts::SQRT_2 * cell;
        let mut flux = vec![0.0f64; 2 * n * n];
        let mut cells = vec![0i8; 2 * n * n];
        let to_grid = |v: f64| ((v + a) / cell).floor();
        for &f in faces {
            let Some(corners) = corners_in_frame(mesh, f, lens) else {
                continue;
            };
            let [q0, q1, q2] = corners.map(|c| c.xy());
            let (q0, q1, q2) = (&q0, &q1, &q2);
            let centroid = (corners[0] + corners[1] + corners[2]) / 3.0;
            let half = usize::from(beyond_equator(lens.rho1, centroid.z - lens.v1)) * n * n;
            let facing = facing_on_sphere(&corners, lens);
            let lo = |k: usize| q0[k].min(q1[k]).min(q2[k]) - reach;
            let hi = |k: usize| q0[k].max(q1[k]).max(q2[k]) + reach;
            let clamp = |v: f64| v.clamp(0.0, (n - 1) as f64) as usize;
            let (i0, i1) = (clamp(to_grid(lo(0))), clamp(to_grid(hi(0))));
            let (j0, j1) = (clamp(to_grid(lo(1))), clamp(to_grid(hi(1))));
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let c = Vec2::new(-a + (i as f64 + 0.5) * cell, -a + (j as f64 + 0.5) * cell);
                    if triangle_distance(&c, q0, q1, q2) <= reach {
                        let k = half + j * n + i;
                        flux[k] += facing;
                        cells[k] = if flux[k] >= 0.0 { 1 } else { -1 };
                    }
                }
            }
        }
        Footprint { aperture: a, cells }
    }

    /// Whether the lens-frame point `(x, y)` on the vertex half of the sphere (or beyond
    /// its equator, `far`) lies on a marked cell (outside the grid: no).
    pub fn covers(&self, x: f64, y: f64, far: bool) -> bool {
        self.side(x, y, far).is_some()
    }

    /// Which way the faces at `(x, y)` (on the vertex half, or beyond the equator when
    /// `far`) face: `Some(true)` along the sphere's normal field, `Some(false)` against
    /// it, `None` where there are none.
    pub fn side(&self, x: f64, y: f64, far: bool) -> Option<bool> {
        let n = Footprint::CELLS as f64;
        let a = self.aperture;
        let (u, v) = ((x + a) / (2.0 * a) * n, (y + a) / (2.0 * a) * n);
        if !(u >= 0.0 && v >= 0.0 && u < n && v < n) {
            return None;
        }
        let half = usize::from(far) * Footprint::CELLS * Footprint::CELLS;
        match self
            .cells
            .get(half + v as usize * Footprint::CELLS + u as usize)
        {
            Some(1) => Some(true),
            Some(-1) => Some(false),
            _ => None,
        }
    }
}

/// Whether the point at height `w` above the vertex of a surface of curvature `rho`
/// (on its sphere) lies beyond the sphere's equator: the normal `(−ρx, −ρy, 1 − ρw)`
/// has turned past the plane.
fn beyond_equator(rho: f64, w: f64) -> bool {
    1.0 - rho * w < 0.0
}

/// Whether the faces' outward normals (by their winding, area-weighted) point along the
/// normal field `(−ρx, −ρy, 1 − ρw)` of the sphere of `lens`'s surface 1 at them.
fn outward_on_sphere(mesh: &Mesh, faces: &[u32], lens: &Lens) -> bool {
    let flux: f64 = faces
        .iter()
        .filter_map(|&f| corners_in_frame(mesh, f, lens))
        .map(|c| facing_on_sphere(&c, lens))
        .sum();
    flux > 0.0
}

/// The corners of triangle `f` of `mesh` in the frame of `lens`; `None` for an index
/// out of range.
fn corners_in_frame(mesh: &Mesh, f: u32, lens: &Lens) -> Option<[Vec3; 3]> {
    let (p, t) = (mesh.positions(), mesh.triangles());
    let [a, b, c] = t.get(f as usize)?.map(|i| p.get(i as usize).copied());
    Some([a?, b?, c?].map(|v| lens.rotation * (v - lens.center)))
}

/// How much the triangle with lens-frame `corners` faces along the normal field
/// `(−ρx, −ρy, 1 − ρw)` of the sphere of `lens`'s surface 1 at its centroid: twice its
/// area times the cosine, by its winding.
fn facing_on_sphere(corners: &[Vec3; 3], lens: &Lens) -> f64 {
    let [a, b, c] = corners;
    let g = (a + b + c) / 3.0;
    let rho = lens.rho1;
    let m = Vec3::new(-rho * g.x, -rho * g.y, 1.0 - rho * (g.z - lens.v1));
    (b - a).cross(&(c - a)).dot(&m)
}

/// Distance from `c` to the triangle `(a, b, d)` in the plane (0 inside).
fn triangle_distance(c: &Vec2, a: &Vec2, b: &Vec2, d: &Vec2) -> f64 {
    let cross = |o: &Vec2, p: &Vec2, q: &Vec2| (p - o).perp(&(q - o));
    let (s1, s2, s3) = (cross(a, b, c), cross(b, d, c), cross(d, a, c));
    let inside = (s1 >= 0.0 && s2 >= 0.0 && s3 >= 0.0) || (s1 <= 0.0 && s2 <= 0.0 && s3 <= 0.0);
    if inside {
        return 0.0;
    }
    let seg = |p: &Vec2, q: &Vec2| {
        let e = q - p;
        let t = if e.norm_squared() > 0.0 {
            ((c - p).dot(&e) / e.norm_squared()).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (c - (p + e * t)).norm()
    };
    seg(a, b).min(seg(b, d)).min(seg(d, a))
}

/// A sphere around the caps of `lens` (within its aperture): centred midway between the
/// vertices, its radius the aperture plus the half-thickness plus both sags (a cap
/// beyond its sphere's equator bulges by at most the sphere's radius).
fn bounds(lens: &Lens) -> (Vec3, f64) {
    let a = lens.aperture.abs();
    let sag = |rho: f64| {
        let r = 1.0 / rho.abs();
        if a < r { r - (r * r - a * a).sqrt() } else { r }
    };
    let mid = lens.center + lens.axis() * (lens.v1 + 0.5 * lens.thickness);
    let radius = a + 0.5 * lens.thickness.abs() + sag(lens.rho1) + sag(lens.rho2);
    (mid, radius * (1.0 + 1e-9))
}

/// Whether the ray from `p` along unit `d` meets the ball `(c, r)` ahead of `p` (or
/// starts in it).
fn meets(p: &Vec3, d: &Vec3, (c, r): &(Vec3, f64)) -> bool {
    let o = c - p;
    let along = o.dot(d);
    let miss2 = (o - d * along).norm_squared();
    miss2 <= r * r && (along >= 0.0 || o.norm_squared() <= r * r)
}

/// What a ray did through the domains.
#[derive(Clone, Debug, PartialEq)]
pub struct MultiRefraction {
    /// [`Status::Ok`] when the ray left every domain it met ([`Status::Miss`] is never
    /// answered: a ray that meets no domain is `Ok` with nothing crossed);
    /// [`Status::Tir`] when total internal reflection stopped it at the last domain of
    /// `crossed`.
    pub status: Status,
    /// The domains crossed, in order (for `Tir`, the last one is where it stopped).
    pub crossed: Vec<usize>,
    /// The last point where a domain acted on the ray (world); the starting point when
    /// nothing was crossed.
    pub point: Vec3,
    /// The final direction (world, unit): the refracted direction after the last
    /// domain, the reflected direction for `Tir`.
    pub direction: Vec3,
    /// `M_un ⋯ M_u1` over the domains crossed (not the one that stopped a `Tir`): the
    /// mirrors about their planes in the order applied (the identity when nothing was
    /// crossed).
    pub mirrors: Mat3,
    /// The ray ended inside the glass: it entered through a shell and met no surface
    /// to leave by (the shells it met do not close around it).
    pub inside: bool,
}

/// A lens placed for [`crate::optics::mirror`].
fn placed(lens: &Lens) -> PlacedLens {
    PlacedLens {
        rotation: lens.rotation,
        origin: lens.vertex1(),
        lens: lens.prescription(),
    }
}

/// One step: a lens by Procedure 1, or a surface (and whether the ray enters the
/// glass there).
enum Step {
    Lens(Procedure1),
    Surface(SurfaceStep, bool),
}

impl DomainLenses {
    /// The lens or surface of every domain of `d`, indexed by domain id, each standing
    /// for its whole aperture disc.
    pub fn new(d: &Decomposition) -> DomainLenses {
        let parts: Vec<(Lens, DomainKind)> = d
            .domains
            .iter()
            .map(|dom| (dom.fit.lens, dom.kind))
            .collect();
        let mut out = DomainLenses::from_parts(&parts);
        out.outward = d.domains.iter().map(|dom| dom.outward_along_axis).collect();
        out
    }

    /// [`DomainLenses::new`] with each domain clipped to the [`Footprint`] of its faces
    /// of `mesh` (the mesh `d` was made from): what a renderer needs when the domains
    /// of a solid do not each cover their aperture disc.
    pub fn with_footprints(d: &Decomposition, mesh: &Mesh) -> DomainLenses {
        use rayon::prelude::*;
        let mut out = DomainLenses::new(d);
        out.footprints = d
            .domains
            .par_iter()
            .map(|dom| Some(Footprint::new(mesh, &dom.faces, &dom.fit.lens)))
            .collect();
        // A shell's outward side, against its sphere's normal field rather than the axis
        // alone (its faces may lie beyond the sphere's equator).
        out.outward = d
            .domains
            .par_iter()
            .map(|dom| match dom.kind {
                DomainKind::Lens => dom.outward_along_axis,
                DomainKind::Shell => outward_on_sphere(mesh, &dom.faces, &dom.fit.lens),
            })
            .collect();
        out
    }

    /// One domain: the faces `faces` of `mesh` with their lens, kind and (for a shell)
    /// outward side along the axis, clipped to their footprint as
    /// [`DomainLenses::with_footprints`] clips each domain.
    pub(crate) fn one(mesh: &Mesh, faces: &[u32], lens: &Lens, kind: DomainKind) -> DomainLenses {
        let mut out = DomainLenses::from_parts(&[(*lens, kind)]);
        out.footprints = vec![Some(Footprint::new(mesh, faces, lens))];
        out.outward = vec![match kind {
            DomainKind::Lens => {
                // Whether the faces, by their winding, face along the axis on the whole.
                let axis = lens.axis();
                let (p, t) = (mesh.positions(), mesh.triangles());
                let flux: f64 = faces
                    .iter()
                    .filter_map(|&f| {
                        let [a, b, c] = t.get(f as usize)?.map(|i| p.get(i as usize).copied());
                        let (a, b, c) = (a?, b?, c?);
                        Some((b - a).cross(&(c - a)).dot(&axis))
                    })
                    .sum();
                flux > 0.0
            }
            DomainKind::Shell => outward_on_sphere(mesh, faces, lens),
        }];
        out
    }

    /// Puts the one domain of `one` at index `i` (replacing what is there, or after the
    /// last when `i` is the count).
    pub(crate) fn set(&mut self, i: usize, mut one: DomainLenses) {
        let n = self.placed.len();
        if i > n || one.placed.is_empty() {
            return;
        }
        macro_rules! put {
            ($f:ident) => {
                if let Some(v) = one.$f.pop() {
                    if i == n {
                        self.$f.push(v);
                    } else if let Some(slot) = self.$f.get_mut(i) {
                        *slot = v;
                    }
                }
            };
        }
        put!(placed);
        put!(kinds);
        put!(outward);
        put!(bounds);
        put!(footprints);
    }

    /// Lens domains given directly (domain `i` is `lenses[i]`).
    pub fn from_lenses(lenses: &[Lens]) -> DomainLenses {
        let parts: Vec<(Lens, DomainKind)> =
            lenses.iter().map(|l| (*l, DomainKind::Lens)).collect();
        DomainLenses::from_parts(&parts)
    }

    /// Domains given directly: a lens, or a shell whose surface is the lens's surface 1
    /// (`rho1` at vertex 1, within `aperture`) facing outward against the axis (the
    /// front of a solid whose axis points into it; [`DomainLenses::with_outward`]
    /// turns a shell round).
    pub fn from_parts(parts: &[(Lens, DomainKind)]) -> DomainLenses {
        DomainLenses {
            placed: parts.iter().map(|(l, _)| placed(l)).collect(),
            kinds: parts.iter().map(|(_, k)| *k).collect(),
            outward: vec![false; parts.len()],
            bounds: parts.iter().map(|(l, _)| bounds(l)).collect(),
            footprints: vec![None; parts.len()],
        }
    }

    /// The same domains, with domain `i`'s outward side along its axis when
    /// `outward[i]` (a shell then takes light along its axis out of the glass).
    pub fn with_outward(mut self, outward: &[bool]) -> DomainLenses {
        for (o, &w) in self.outward.iter_mut().zip(outward) {
            *o = w;
        }
        self
    }

    /// The placed lens of each domain.
    pub fn placed(&self) -> &[PlacedLens] {
        &self.placed
    }

    /// The ray from `point` along unit `dir` (world) through the domains it meets, in
    /// order (a shell takes it into the glass or out of it by the side it meets), by `model` (exact Snell or the paraxial transfer)
    /// with `opts` (for the lenses' internal reflections). Each domain is crossed at
    /// most once; the ray goes on from each one until no domain left is ahead of it.
    pub fn refract(
        &self,
        point: &Vec3,
        dir: &Vec3,
        model: Model,
        opts: &TraceOptions,
    ) -> MultiRefraction {
        let mut out = MultiRefraction {
            status: Status::Ok,
            crossed: Vec::new(),
            point: *point,
            direction: *dir,
            mirrors: Mat3::identity(),
            inside: false,
        };
        let mut done = vec![false; self.placed.len()];
        for _ in 0..self.placed.len() {
            let Some((i, step)) = self.next(&out.point, &out.direction, &done, model, opts) else {
                break;
            };
            done[i] = true;
            out.crossed.push(i);
            let p = &self.placed[i];
            let status = match step {
                Step::Lens(s) => {
                    out.point = s.exit_point;
                    out.direction = s.refracted;
                    s.status
                }
                Step::Surface(s, entering) => {
                    out.point = p.to_world_point(&s.point);
                    out.direction = p.rotation.transpose() * s.direction;
                    if s.status == Status::Ok {
                        out.inside = entering;
                    }
                    s.status
                }
            };
            if status != Status::Ok {
                out.status = status;
                break;
            }
            out.mirrors = p.mirror() * out.mirrors;
        }
        out
    }

    /// Shell `i` (placed as `p`) crossed by the ray from `point` along `dir`: into the
    /// glass where the ray meets its outward side, out of it where it meets the inner
    /// one (the side is that of the cap's normal at the hit, or of the axis for the
    /// paraxial model's vertex plane); with whether it enters. `None` on a miss.
    fn cross_surface(
        &self,
        i: usize,
        p: &PlacedLens,
        point: &Vec3,
        dir: &Vec3,
        model: Model,
    ) -> Option<(SurfaceStep, bool)> {
        let q = p.to_lens_point(point);
        let d = p.rotation * dir;
        let outward = if self.outward.get(i).copied().unwrap_or(false) {
            1.0
        } else {
            -1.0
        };
        let nu = p.lens.ior;
        let rho = p.lens.rho1;
        let cross = |entering: bool| {
            let (from, to) = if entering { (1.0, nu) } else { (nu, 1.0) };
            refract_surface(rho, p.lens.aperture, from, to, &q, &d, model)
        };
        match model {
            Model::Paraxial => {
                let entering = d.z * outward < 0.0;
                let s = cross(entering);
                (s.status != Status::Miss).then_some((s, entering))
            }
            Model::Exact if matches!(self.footprints.get(i), Some(Some(_))) => {
                let Some(Some(fp)) = self.footprints.get(i) else {
                    return None;
                };
                // The whole sphere, clipped to where the faces are on each half of it.
                let eps = 1e-9 * (1.0 + q.norm());
                let (t, along) = sphere_roots(rho, &q, &d).into_iter().find_map(|t| {
                    let h = q + d * t;
                    if beyond_equator(rho, h.z) {
                        return None;
                    }
                    let side = fp.side(h.x, h.y, false)?;
                    (t > eps).then_some((t, side))
                })?;
                let h = q + d * t;
                let m = Vec3::new(-rho * h.x, -rho * h.y, 1.0 - rho * h.z).normalize();
                // The faces there say which side is outside.
                let entering = (d.dot(&m) < 0.0) == along;
                let (from, to) = if entering { (1.0, nu) } else { (nu, 1.0) };
                let (status, direction) = match refract(&d, &m, from, to) {
                    Refraction::Refracted(v) => (Status::Ok, v),
                    Refraction::TotalInternalReflection(v) => (Status::Tir, v),
                };
                Some((
                    SurfaceStep {
                        status,
                        miss: None,
                        point: h,
                        direction,
                        distance: t,
                    },
                    entering,
                ))
            }
            Model::Exact => {
                let s = cross(true);
                if s.status == Status::Miss {
                    return None;
                }
                // The cap's normal at the hit, along +z at the vertex.
                let h = s.point;
                let m = Vec3::new(-rho * h.x, -rho * h.y, 1.0 - rho * h.z);
                let entering = d.dot(&m) * outward < 0.0;
                if entering {
                    Some((s, true))
                } else {
                    let s = cross(false);
                    (s.status != Status::Miss).then_some((s, false))
                }
            }
        }
    }

    /// Whether domain `i`'s footprint (if it has one) covers the lens-frame `(x, y)`.
    fn covered(&self, i: usize, x: f64, y: f64) -> bool {
        match self.footprints.get(i) {
            Some(Some(f)) => f.covers(x, y, false) || f.covers(x, y, true),
            _ => true,
        }
    }

    /// Of the domains not `done`, the one the ray from `point` along `dir` meets first
    /// (strictly ahead of `point`), with its step.
    fn next(
        &self,
        point: &Vec3,
        dir: &Vec3,
        done: &[bool],
        model: Model,
        opts: &TraceOptions,
    ) -> Option<(usize, Step)> {
        // A ray leaving one domain starts on its surface: "ahead" allows for the
        // rounding of that point, relative to the scene's scale.
        let eps = 1e-9 * (1.0 + point.norm());
        let mut best: Option<(f64, usize, Step)> = None;
        for (i, p) in self.placed.iter().enumerate() {
            if done.get(i).copied().unwrap_or(true)
                || self.bounds.get(i).is_some_and(|b| !meets(point, dir, b))
            {
                continue;
            }
            let (t, step) = match self.kinds.get(i) {
                Some(DomainKind::Shell) => {
                    let Some(s) = self.cross_surface(i, p, point, dir, model) else {
                        continue;
                    };
                    if !self.covered(i, s.0.point.x, s.0.point.y) {
                        continue;
                    }
                    (s.0.distance, Step::Surface(s.0, s.1))
                }
                _ => {
                    let s = procedure1(p, point, dir, model, opts);
                    let e = s.trace.entry_point;
                    if s.status == Status::Miss || !self.covered(i, e.x, e.y) {
                        continue;
                    }
                    let entry = p.to_world_point(&s.trace.entry_point);
                    ((entry - point).dot(dir), Step::Lens(s))
                }
            };
            if t > eps && best.as_ref().is_none_or(|(b, _, _)| t < *b) {
                best = Some((t, i, step));
            }
        }
        best.map(|(_, i, s)| (i, s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decompose::DomainKind;
    use crate::optics::mirror::procedure1_chain;

    fn lens_at(center: Vec3, rho1: f64, rho2: f64, thickness: f64, aperture: f64) -> Lens {
        Lens {
            center,
            rotation: Mat3::identity(),
            rho1,
            rho2,
            v1: -0.5 * thickness,
            thickness,
            aperture,
            ior: 1.5,
        }
    }

    /// Two lenses one behind the other on the z axis, given in the wrong order: the
    /// ray crosses them front to back, and the result is optics' own chain in that
    /// order (exact and paraxial alike).
    #[test]
    fn lenses_are_crossed_in_the_order_met() {
        let front = lens_at(Vec3::new(0.0, 0.0, 0.0), 0.5, -0.5, 0.4, 1.0);
        let back = lens_at(Vec3::new(0.0, 0.0, 2.0), 0.3, -0.2, 0.3, 1.0);
        let lenses = DomainLenses::from_lenses(&[back, front]);
        let start = Vec3::new(0.2, -0.1, -3.0);
        let dir = Vec3::new(0.02, 0.01, 1.0).normalize();
        let opts = TraceOptions::default();
        for model in [Model::Exact, Model::Paraxial] {
            let got = lenses.refract(&start, &dir, model, &opts);
            assert_eq!(got.crossed, vec![1, 0], "{model:?}");
            assert_eq!(got.status, Status::Ok);
            let want =
                procedure1_chain(&[placed(&front), placed(&back)], &start, &dir, model, &opts);
            assert_eq!(want.status, Status::Ok);
            assert!((got.direction - want.direction).norm() < 1e-15, "{model:?}");
            assert!((got.point - want.point).norm() < 1e-15, "{model:?}");
            assert!((got.mirrors - want.mirrors).norm() < 1e-15, "{model:?}");
            // Each lens bends the ray: the result differs from either alone.
            let one = lenses.placed()[1];
            let alone = procedure1(&one, &start, &dir, model, &opts);
            assert!((alone.refracted - got.direction).norm() > 1e-3, "{model:?}");
        }
        // Travelling the other way, the order reverses.
        let back_dir = -dir;
        let from = Vec3::new(0.2, -0.1, 5.0);
        let got = lenses.refract(&from, &back_dir, Model::Exact, &opts);
        assert_eq!(got.crossed, vec![0, 1]);
        assert_eq!(got.status, Status::Ok);
    }

    /// A ray that meets no lens goes on unchanged; one that meets only one crosses
    /// only that one.
    #[test]
    fn only_the_lenses_met_are_crossed() {
        let a = lens_at(Vec3::new(-2.0, 0.0, 0.0), 0.5, -0.5, 0.4, 0.8);
        let b = lens_at(Vec3::new(2.0, 0.0, 0.0), 0.5, -0.5, 0.4, 0.8);
        let lenses = DomainLenses::from_lenses(&[a, b]);
        let opts = TraceOptions::default();
        let none = lenses.refract(&Vec3::new(0.0, 0.0, -3.0), &Vec3::z(), Model::Exact, &opts);
        assert!(none.crossed.is_empty() && none.status == Status::Ok);
        assert_eq!(none.direction, Vec3::z());
        assert_eq!(none.mirrors, Mat3::identity());
        let start = Vec3::new(2.3, 0.0, -3.0);
        let one = lenses.refract(&start, &Vec3::z(), Model::Exact, &opts);
        assert_eq!(one.crossed, vec![1]);
        let want = procedure1(&placed(&b), &start, &Vec3::z(), Model::Exact, &opts);
        assert!((one.direction - want.refracted).norm() < 1e-15);
        // Off axis, the converging lens bends the ray towards its axis.
        assert!(one.direction.x < -1e-3);
    }

    /// A thick lens given as its two surfaces — two shells, front and back, as a closed
    /// solid split into lens domains has them — refracts as the lens: exact traces
    /// agree to rounding, in either direction; paraxial ones to the small-angle terms
    /// the line between the surfaces keeps and eq. 8's translation drops.
    #[test]
    fn the_two_shells_of_a_solid_act_as_its_lens() {
        let (a, b, c) = (0.3f64, -0.2f64, 0.1f64);
        let rotation = *nalgebra::Rotation3::from_euler_angles(a, b, c).matrix();
        let mut lens = lens_at(Vec3::new(0.1, -0.2, 0.3), 0.5, -0.4, 0.6, 1.0);
        lens.rotation = rotation;
        let front = Lens {
            rho2: lens.rho1,
            thickness: 0.0,
            ..lens
        };
        let back = Lens {
            rho1: lens.rho2,
            v1: lens.v2(),
            thickness: 0.0,
            ..lens
        };
        // The back surface faces outward along the axis.
        let shells =
            DomainLenses::from_parts(&[(back, DomainKind::Shell), (front, DomainKind::Shell)])
                .with_outward(&[true, false]);
        let solid = DomainLenses::from_lenses(&[lens]);
        let opts = TraceOptions::default();
        let axis = lens.axis();
        let (e1, e2) = (rotation.row(0).transpose(), rotation.row(1).transpose());
        let mut checked = 0;
        for (h1, h2, t1, t2) in [
            (0.0, 0.0, 0.0, 0.0),
            (0.3, -0.1, 0.02, 0.01),
            (-0.5, 0.4, -0.05, 0.03),
            (0.1, 0.6, 0.0, -0.08),
        ] {
            for sign in [1.0, -1.0] {
                let dir = (axis * sign + e1 * t1 + e2 * t2).normalize();
                let start = lens.center + e1 * h1 + e2 * h2 - dir * 4.0;
                let want = solid.refract(&start, &dir, Model::Exact, &opts);
                let got = shells.refract(&start, &dir, Model::Exact, &opts);
                assert_eq!(want.status, Status::Ok);
                assert_eq!(got.status, Status::Ok);
                assert!(!got.inside);
                let order = if sign > 0.0 { vec![1, 0] } else { vec![0, 1] };
                assert_eq!(got.crossed, order, "{h1} {h2} {sign}");
                assert!(
                    (got.direction - want.direction).norm() < 1e-12,
                    "{h1} {h2} {sign}: {} vs {}",
                    got.direction,
                    want.direction
                );
                assert!((got.point - want.point).norm() < 1e-12);
                // The converging lens bends off-axis rays.
                if h1 != 0.0 {
                    assert!((got.direction - dir).norm() > 1e-2);
                }
                let want = solid.refract(&start, &dir, Model::Paraxial, &opts);
                let got = shells.refract(&start, &dir, Model::Paraxial, &opts);
                assert_eq!(got.status, Status::Ok);
                assert!(!got.inside);
                let off = got.direction.cross(&want.direction).norm();
                assert!(off < 1e-3, "{h1} {h2} {sign}: paraxial {off}");
                checked += 1;
            }
        }
        assert_eq!(checked, 8);
        // Through the front surface alone, the ray stays in the glass.
        let one = DomainLenses::from_parts(&[(front, DomainKind::Shell)]);
        let start = lens.center - axis * 4.0 + e1 * 0.3;
        let got = one.refract(&start, &axis, Model::Exact, &opts);
        assert!(got.inside && got.crossed == vec![0]);
        // From inside, steeply at the back surface: total internal reflection stops it.
        let back_only =
            DomainLenses::from_parts(&[(back, DomainKind::Shell)]).with_outward(&[true]);
        let from = lens.center + e1 * 0.2;
        let steep = (axis * 0.5 + e1 * 0.9).normalize();
        let inside = back_only.refract(&from, &steep, Model::Exact, &opts);
        assert_eq!(inside.status, Status::Tir);
    }

    /// A footprint marks where the faces are across the lens plane, and which way they
    /// face: half a lens's front covers its half of the disc only, facing against the
    /// sphere's normal field (outward, toward the incoming light).
    #[test]
    fn a_footprint_covers_its_faces_only() {
        let spec = crate::mesh::r#gen::LensSpec {
            rho1: 0.5,
            rho2: -0.5,
            thickness: 0.6,
            aperture: 1.0,
        };
        let mesh = crate::mesh::r#gen::lens(&spec, 16, 48).unwrap();
        let (p, t) = (mesh.positions(), mesh.triangles());
        // The front faces (z < −0.1, wound outward toward −z) with x > 0.
        let half: Vec<u32> = (0..t.len() as u32)
            .filter(|&f| {
                let c = t[f as usize].iter().map(|&i| p[i as usize]).sum::<Vec3>() / 3.0;
                c.x > 0.0 && c.z < -0.1
            })
            .collect();
        let lens = lens_at(Vec3::zeros(), 0.5, 0.5, 0.0, 1.0);
        let lens = Lens { v1: -0.3, ..lens };
        let fp = Footprint::new(&mesh, &half, &lens);
        assert_eq!(fp.side(0.5, 0.1, false), Some(false));
        assert_eq!(fp.side(0.05, -0.6, false), Some(false));
        assert_eq!(fp.side(-0.5, 0.1, false), None);
        assert_eq!(fp.side(-0.2, -0.6, false), None);
        assert!(!fp.covers(0.5, 0.1, true));
        assert!(!fp.covers(2.0, 0.0, false));
    }
}
