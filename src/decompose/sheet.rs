//! The way out of a solid through its lens domains: `exact-lens` through a mesh.
//!
//! A ray that has entered a glass mesh (at the point and shading normal the z-buffer
//! gives) leaves it through its lens domains. Each domain's faces lie on one or two
//! **sheets**: the faces whose outward normals point against the domain's axis and
//! those that point along it; a shell has one. A sheet has a cap — the quadric height
//! field fitted to its faces in the domain's lens frame, a cap with two principal
//! curvatures (`Cap`) — over a grid of its faces across the lens plane. The cap says
//! *where* a ray meets the sheet; the faces listed in the grid cell there (and, a step
//! or two on, where the plane of the face under the point leads) are tested exactly, so
//! the ray leaves through a face of the mesh, bent at its interpolated shading normal,
//! the one the renderer shades with. A cap that lies close to its faces brings the ray
//! to the right cell at once; a coarse one (one lens over a folded solid) may not, and
//! then the search walks the cells along the band around the cap that holds every
//! face, for a few cells, before it gives up.
//!
//! [`Sheets::leave`] follows a ray inside the glass from sheet to sheet in the order it
//! meets them: out of the glass where it crosses a face along its outward normal, back
//! in where it crosses one against it, reflected where total internal reflection holds
//! it in, until it is in the air with nothing ahead. A ray inside that finds no way out
//! or takes more than the event limit is [`Carried::No`]: the caps cannot carry it, and
//! it is counted apart.
//!
//! Owns [`Sheets`] and [`SheetTrace`]; the optics are [`crate::optics::snell`]'s.
//! Does no IO.

use std::sync::Arc;
use std::time::Duration;

use glam::Vec3A;
use obvhs::BvhBuildParams;
use obvhs::aabb::Aabb;
use obvhs::cwbvh::CwBvh;
use obvhs::cwbvh::builder::build_cwbvh;

use crate::fit::Lens;
use crate::math::{Mat3, Vec3};
use crate::mesh::Mesh;
use crate::optics::snell::{Refraction, refract};

use super::{Decomposition, DomainKind};

/// One side of a domain: its cap and the faces under it, gridded across the lens plane.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Sheet {
    /// The domain it belongs to.
    domain: u32,
    /// World → lens frame.
    rotation: Mat3,
    /// The origin of the sheet's frame in the world (the lens frame moved to the
    /// sheet's centroid).
    vertex: Vec3,
    /// The cap, in the sheet's frame.
    cap: Cap,
    /// Every face lies within this distance of the cap along the frame's `z`.
    band: f64,
    /// World bounds of the faces, padded by `slack`.
    lo: Vec3,
    hi: Vec3,
    /// A cone holding every face's outward geometric normal: its unit axis and the
    /// sine of its half-angle (above 1 when the cone is wider than a hemisphere).
    cone: (Vec3, f64),
    /// The grid across the lens plane (in the frame with the cap's vertex at the origin).
    grid: Grid,
    /// The sheet's triangles.
    tris: Vec<SheetTri>,
    /// What the exact ray test reads of each, in the same order, packed apart from the
    /// rest so that a cell's faces are tested from fewer cache lines.
    tests: Vec<FaceTest>,
}

/// A sheet triangle as the ray test reads it (Baldwin & Weber, "Fast ray-triangle
/// intersections by coordinate transformation", JCGT 2016): the rows of the affine map
/// taking the sheet frame to the triangle's own, where its corners are `(0,0,0)`,
/// `(1,0,0)` and `(0,1,0)` and its plane is `z = 0`. A ray's `z` there gives the ray
/// parameter at the plane, so a face behind the ray or beyond the best hit is dropped
/// before its barycentrics are worked out; the `z` row is signed so that `z` grows
/// along the face's outward geometric normal.
#[derive(Clone, Copy, Debug, PartialEq)]
struct FaceTest {
    /// Rows for the barycentrics of the second and third corners, and for `z` (up to
    /// a positive factor); each `[a, b, c, d]` reads `a·x + b·y + c·z + d`.
    rows: [[f64; 4]; 3],
}

impl FaceTest {
    /// The test of `t`, whose outward geometric normal (world) `rotation` takes into the
    /// sheet's frame. A degenerate face gets all-zero rows, which no ray crosses.
    fn of(t: &SheetTri, rotation: &Mat3) -> FaceTest {
        let [p0, p1, p2] = t.p;
        let degenerate = FaceTest {
            rows: [[0.0; 4]; 3],
        };
        // The edges scaled to about one, so that nothing underflows at tiny sizes.
        let s = (p1 - p0).amax().max((p2 - p0).amax());
        if !(s > 0.0 && s.is_finite()) {
            return degenerate;
        }
        let (e1, e2) = ((p1 - p0) / s, (p2 - p0) / s);
        let n = e1.cross(&e2);
        let nn = n.norm_squared();
        if !(nn > 0.0 && nn.is_finite()) {
            return degenerate;
        }
        let row = |r: Vec3| [r.x, r.y, r.z, -r.dot(&p0)];
        // The barycentric rows are exact; the `z` row only needs its sign and the ratio
        // of the ray's origin to its direction.
        let side = if n.dot(&(rotation * t.ng)) < 0.0 {
            -1.0
        } else {
            1.0
        };
        FaceTest {
            rows: [
                row(e2.cross(&n) / (s * nn)),
                row(n.cross(&e1) / (s * nn)),
                row(n * side),
            ],
        }
    }
}

/// A triangle of a sheet: its corners in the sheet's frame and its shading normals.
#[derive(Clone, Copy, Debug, PartialEq)]
struct SheetTri {
    /// Corners, sheet frame (cap vertex at the origin).
    p: [Vec3; 3],
    /// Unit shading normals at the corners, world, outward.
    n: [Vec3; 3],
    /// Unit outward geometric normal, world.
    ng: Vec3,
    /// The mesh's triangle.
    face: u32,
}

/// Cells across the lens plane, each listing the triangles whose projection may cover it.
#[derive(Clone, Debug, PartialEq)]
struct Grid {
    lo: [f64; 2],
    inv_cell: [f64; 2],
    n: [usize; 2],
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Grid {
    /// A grid of about two triangles a cell over the projections `(x, y)` of `tris`.
    fn new(tris: &[SheetTri]) -> Grid {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for t in tris {
            for p in &t.p {
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
        }
        let w = [(hi[0] - lo[0]).max(0.0), (hi[1] - lo[1]).max(0.0)];
        let cells = (tris.len() as f64 / 2.0).max(1.0);
        let side = ((w[0] * w[1]) / cells).sqrt();
        let count = |wk: f64| -> usize {
            if side > 0.0 && side.is_finite() {
                ((wk / side).ceil() as usize).clamp(1, MAX_CELLS)
            } else {
                1
            }
        };
        let n = [count(w[0]), count(w[1])];
        let inv_cell = [
            if w[0] > 0.0 { n[0] as f64 / w[0] } else { 0.0 },
            if w[1] > 0.0 { n[1] as f64 / w[1] } else { 0.0 },
        ];
        let mut grid = Grid {
            lo,
            inv_cell,
            n,
            start: vec![0; n[0] * n[1] + 1],
            items: Vec::new(),
        };
        // Two passes: count, then fill (compressed rows).
        let ranges: Vec<[usize; 4]> = tris.iter().map(|t| grid.cover(t)).collect();
        for r in &ranges {
            for j in r[2]..=r[3] {
                for i in r[0]..=r[1] {
                    grid.start[j * n[0] + i + 1] += 1;
                }
            }
        }
        for k in 1..grid.start.len() {
            grid.start[k] += grid.start[k - 1];
        }
        let mut fill = grid.start.clone();
        grid.items = vec![0; grid.start.last().copied().unwrap_or(0) as usize];
        for (t, r) in ranges.iter().enumerate() {
            for j in r[2]..=r[3] {
                for i in r[0]..=r[1] {
                    let c = j * n[0] + i;
                    if let Some(slot) = fill.get_mut(c) {
                        if let Some(item) = grid.items.get_mut(*slot as usize) {
                            *item = t as u32;
                        }
                        *slot += 1;
                    }
                }
            }
        }
        grid
    }

    /// The cell column or row of coordinate `v` along axis `k`, clamped to the grid.
    fn index(&self, v: f64, k: usize) -> usize {
        let u = (v - self.lo[k]) * self.inv_cell[k];
        if u.is_nan() || u <= 0.0 {
            0
        } else {
            (u as usize).min(self.n[k] - 1)
        }
    }

    /// The cells `[i0, i1, j0, j1]` a triangle's projected bounds overlap.
    fn cover(&self, t: &SheetTri) -> [usize; 4] {
        let xs = t.p.map(|p| p.x);
        let ys = t.p.map(|p| p.y);
        let min = |v: [f64; 3]| v[0].min(v[1]).min(v[2]);
        let max = |v: [f64; 3]| v[0].max(v[1]).max(v[2]);
        [
            self.index(min(xs), 0),
            self.index(max(xs), 0),
            self.index(min(ys), 1),
            self.index(max(ys), 1),
        ]
    }

    /// The cell of `(x, y)` (clamped to the grid).
    fn cell(&self, x: f64, y: f64) -> usize {
        self.index(y, 1) * self.n[0] + self.index(x, 0)
    }

    /// The triangles listed in cell `c` (row-major).
    fn items_of(&self, c: usize) -> &[u32] {
        match (self.start.get(c), self.start.get(c + 1)) {
            (Some(&a), Some(&b)) => self.items.get(a as usize..b as usize).unwrap_or(&[]),
            _ => &[],
        }
    }

    /// Whether `(x, y)` lies over the grid.
    fn covers(&self, x: f64, y: f64) -> bool {
        let inside = |v: f64, k: usize| {
            let u = (v - self.lo[k]) * self.inv_cell[k];
            u >= 0.0 && (u < self.n[k] as f64 || (self.inv_cell[k] == 0.0 && v == self.lo[k]))
        };
        inside(x, 0) && inside(y, 1)
    }

    /// The triangles listed in the cell of `(x, y)`; none outside the grid.
    fn at(&self, x: f64, y: f64) -> &[u32] {
        if !self.covers(x, y) {
            return &[];
        }
        let c = self.index(y, 1) * self.n[0] + self.index(x, 0);
        match (self.start.get(c), self.start.get(c + 1)) {
            (Some(&a), Some(&b)) => self.items.get(a as usize..b as usize).unwrap_or(&[]),
            _ => &[],
        }
    }
}

/// Cells along a side of a sheet's grid, at most.
const MAX_CELLS: usize = 1024;

impl Sheet {
    /// The face under the sheet-frame point `q` (its projection across the lens plane):
    /// of the faces whose projection holds it, the one nearest `q` along the axis (its
    /// index in the sheet's list).
    fn look_up(&self, q: &Vec3) -> Option<usize> {
        let mut best: Option<(f64, usize)> = None;
        for &k in self.grid.at(q.x, q.y) {
            let Some(t) = self.tris.get(k as usize) else {
                continue;
            };
            let [a, b, c] = &t.p;
            let e = |p: &Vec3, r: &Vec3| (r.x - p.x) * (q.y - p.y) - (r.y - p.y) * (q.x - p.x);
            let (w0, w1, w2) = (e(b, c), e(c, a), e(a, b));
            let sum = w0 + w1 + w2;
            // Inside, with a rounding margin on each edge function.
            let margin = -1e-12 * sum.abs();
            let inside = if sum > 0.0 {
                w0 >= margin && w1 >= margin && w2 >= margin
            } else if sum < 0.0 {
                w0 <= -margin && w1 <= -margin && w2 <= -margin
            } else {
                false
            };
            if !inside {
                continue;
            }
            let z = (a.z * w0 + b.z * w1 + c.z * w2) / sum;
            let gap = (z - q.z).abs();
            if best.is_none_or(|(g, _)| gap < g) {
                best = Some((gap, k as usize));
            }
        }
        best.map(|(_, k)| k)
    }

    /// The ray from world `o` along unit `d` in the sheet's frame, with where it meets
    /// the cap ahead: `None` when no face of the sheet faces the way the ray must cross
    /// it (out of the glass when `leaving`), or it neither starts within the sheet's
    /// band (every face lies within `band` of the cap) nor meets the cap ahead.
    fn approach(&self, o: &Vec3, d: &Vec3, leaving: bool) -> Option<Approach> {
        if !self.faces_way(d, leaving) {
            return None;
        }
        let q = self.rotation * (o - self.vertex);
        let u = self.rotation * d;
        let (fa, fb, fc) = self.cap.along(&q, &u);
        // Starting within the band and over the faces: the far side of a thin wall.
        let near = fc.abs() <= self.band && self.grid.covers(q.x, q.y);
        let roots = quadratic(fa, fb, fc).map(|t| {
            let x = q + u * t;
            if t >= 0.0 && self.grid.covers(x.x, x.y) {
                t
            } else {
                f64::NAN
            }
        });
        let first = if near { 0.0 } else { roots[0].min(roots[1]) };
        (near || !roots[0].is_nan() || !roots[1].is_nan()).then_some(Approach {
            q,
            u,
            near,
            roots,
            bound: first,
        })
    }

    /// Whether some face of the sheet may face the way a ray along `d` must cross it
    /// (out of the glass when `leaving`: along its outward normal).
    fn faces_way(&self, d: &Vec3, leaving: bool) -> bool {
        let along = d.dot(&self.cone.0);
        if leaving {
            along >= -self.cone.1
        } else {
            along <= self.cone.1
        }
    }

    /// The first face the ray from world `o` along `d` crosses the right way with
    /// `from ≤ t < until`, found by walking the grid's cells along the stretches of the
    /// ray within the sheet's band (every face lies within `band` of the cap), for at
    /// most `cells` cells, each cell's faces tested exactly: the search of last resort
    /// for a ray inside the glass that [`Sheet::event`] found no way out for.
    fn walk(&self, o: &Vec3, d: &Vec3, from: f64, until: f64, cells: usize) -> Option<Event> {
        let q = self.rotation * (o - self.vertex);
        let u = self.rotation * d;
        let (fa, fb, fc) = self.cap.along(&q, &u);
        let w = self.band;
        let f = |t: f64| (fa * t + fb) * t + fc;
        // Where the ray enters and leaves the band ahead: the roots of f = ±w.
        let mut cuts = [0.0; 5];
        let mut n = 1;
        for c in [fc - w, fc + w] {
            for t in quadratic(fa, fb, c) {
                if t > 0.0 && n < cuts.len() {
                    cuts[n] = t;
                    n += 1;
                }
            }
        }
        let cuts = &mut cuts[..n];
        cuts.sort_unstable_by(f64::total_cmp);
        let g = &self.grid;
        let mut best: Option<Event> = None;
        let mut budget = cells;
        for k in 0..n {
            let t0 = cuts[k];
            let t1 = cuts.get(k + 1).copied().unwrap_or(f64::INFINITY);
            let limit = best.map_or(until, |b| b.t);
            if t0 >= limit || budget == 0 {
                break;
            }
            let mid = if t1.is_finite() {
                0.5 * (t0 + t1)
            } else {
                t0 + 1.0 + t0.abs()
            };
            if f(mid).abs() > w {
                continue;
            }
            // The stretch clipped to the grid's rectangle.
            let (mut lo, mut hi) = (t0, t1.min(limit));
            for axis in 0..2 {
                let size = if g.inv_cell[axis] > 0.0 {
                    1.0 / g.inv_cell[axis]
                } else {
                    0.0
                };
                let (g0, g1) = (g.lo[axis], g.lo[axis] + g.n[axis] as f64 * size);
                let (o, v) = (q[axis], u[axis]);
                if v == 0.0 {
                    if o < g0 || o > g1 {
                        hi = f64::NEG_INFINITY;
                    }
                } else {
                    let (ta, tb) = ((g0 - o) / v, (g1 - o) / v);
                    lo = lo.max(ta.min(tb));
                    hi = hi.min(ta.max(tb));
                }
            }
            if lo.is_nan() || hi.is_nan() || lo > hi {
                continue;
            }
            // The cells from `lo` to `hi` in order (Amanatides & Woo).
            let start = q + u * lo;
            let mut cell = [g.index(start.x, 0), g.index(start.y, 1)];
            let mut next = [f64::INFINITY; 2];
            let mut delta = [f64::INFINITY; 2];
            let mut step = [0isize; 2];
            for axis in 0..2 {
                if u[axis] != 0.0 && g.inv_cell[axis] > 0.0 {
                    let size = 1.0 / g.inv_cell[axis];
                    let side = if u[axis] > 0.0 { 1.0 } else { 0.0 };
                    let edge = g.lo[axis] + (cell[axis] as f64 + side) * size;
                    next[axis] = lo + (edge - start[axis]) / u[axis];
                    delta[axis] = size / u[axis].abs();
                    step[axis] = if u[axis] > 0.0 { 1 } else { -1 };
                }
            }
            loop {
                let c = cell[1] * g.n[0] + cell[0];
                let limit = best.map_or(until, |b| b.t);
                if let Some(e) = self.cross_cell(g.items_of(c), &q, &u, true, from, limit) {
                    best = Some(e);
                }
                budget -= 1;
                let exit = next[0].min(next[1]);
                if best.is_some_and(|b| b.t <= exit) || exit > hi || budget == 0 {
                    break;
                }
                let axis = usize::from(next[1] < next[0]);
                let Some(moved) = cell[axis]
                    .checked_add_signed(step[axis])
                    .filter(|&v| v < g.n[axis])
                else {
                    break;
                };
                cell[axis] = moved;
                next[axis] += delta[axis];
            }
        }
        best
    }

    /// Where the ray of `a` crosses one of the sheet's faces the right way with
    /// `from ≤ t < until`: the faces of the cell where it starts (when it starts near
    /// them), then of the cell where it meets the cap; from there, the plane of the
    /// face under the point moves it on toward the faces, for at most [`STEPS`] cells.
    fn event(&self, a: &Approach, leaving: bool, from: f64, until: f64) -> Option<Event> {
        let (q, u) = (&a.q, &a.u);
        let g = &self.grid;
        // The cells tested so far: a cell that let nothing out once lets nothing out again.
        let mut tested = [usize::MAX; 1 + 2 * STEPS];
        let mut count = 0;
        let mut test = |x: &Vec3| -> Option<Event> {
            if !g.covers(x.x, x.y) {
                return None;
            }
            let c = g.cell(x.x, x.y);
            if tested[..count].contains(&c) {
                return None;
            }
            if let Some(slot) = tested.get_mut(count) {
                *slot = c;
                count += 1;
            }
            self.cross_cell(g.items_of(c), q, u, leaving, from, until)
        };
        if a.near {
            if let Some(hit) = test(q) {
                return Some(hit);
            }
        }
        for t0 in a.roots {
            if t0.is_nan() || t0 >= until + self.band {
                continue;
            }
            let mut x = q + u * t0;
            for _ in 0..STEPS {
                if let Some(hit) = test(&x) {
                    return Some(hit);
                }
                let Some(tri) = self.look_up(&x).and_then(|k| self.tris.get(k)) else {
                    break;
                };
                let [a, b, c] = &tri.p;
                let np = (b - a).cross(&(c - a));
                let tp = np.dot(&(a - q)) / np.dot(u);
                let next = q + u * tp;
                if !tp.is_finite() || g.cell(next.x, next.y) == g.cell(x.x, x.y) {
                    break;
                }
                x = next;
            }
        }
        None
    }

    /// The first of the faces `items` (a cell's) that the ray
    /// `q + t·u` crosses with `from ≤ t < until`, the right way (out of the glass when
    /// `leaving`: along the face's outward geometric normal): its `t` and unit outward
    /// shading normal (world) there.
    fn cross_cell(
        &self,
        items: &[u32],
        q: &Vec3,
        u: &Vec3,
        leaving: bool,
        from: f64,
        until: f64,
    ) -> Option<Event> {
        let mut best: Option<(f64, f64, f64, usize)> = None;
        for &k in items {
            let Some(f) = self.tests.get(k as usize) else {
                continue;
            };
            let limit = best.map_or(until, |b| b.0);
            let Some((t, b1, b2)) = ray_triangle(q, u, f, leaving, from, limit) else {
                continue;
            };
            best = Some((t, b1, b2, k as usize));
        }
        let (t, b1, b2, k) = best?;
        let tri = self.tris.get(k)?;
        let n = tri.n[0] * (1.0 - b1 - b2) + tri.n[1] * b1 + tri.n[2] * b2;
        let n = n.try_normalize(0.0).unwrap_or(tri.ng);
        Some(Event {
            t,
            normal: if n.dot(&tri.ng) < 0.0 { -n } else { n },
            face: tri.face,
            domain: self.domain,
        })
    }
}

/// A ray about to meet a sheet (see [`Sheet::approach`]).
#[derive(Clone, Copy, Debug)]
struct Approach {
    /// The ray's origin and direction in the sheet's frame.
    q: Vec3,
    u: Vec3,
    /// It starts within the sheet's band, over its faces.
    near: bool,
    /// Where it meets the cap ahead, over the faces (`NaN`: not there).
    roots: [f64; 2],
    /// No crossing of the sheet lies before this parameter.
    bound: f64,
}

/// Where a ray crosses a face of a sheet.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Event {
    /// The ray parameter.
    t: f64,
    /// Unit outward shading normal there, world.
    normal: Vec3,
    /// The mesh's triangle.
    face: u32,
    /// Its domain.
    domain: u32,
}

/// One search's candidate sheets (the earliest crossing their caps allow, the sheet, how
/// the ray meets it) and the sheets of its last resort.
type Candidates = (Vec<(f64, u32, Approach)>, Vec<u32>);

thread_local! {
    /// The candidate sheets of one search, kept from search to search.
    static CANDIDATES: std::cell::RefCell<Candidates> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
}

/// Cells the search of last resort walks through each sheet, at most.
const WALK: usize = 16;

/// Cells a search tries from each place the ray meets a sheet's cap, at most: a cap
/// that lies close to its faces brings the ray to them at once; a coarse one may not.
const STEPS: usize = 2;

/// Where the ray `q + t·u` (sheet frame) crosses face `f` the right way (out of the
/// glass when `leaving`: along its outward geometric normal) with `from ≤ t < until`:
/// `(t, b1, b2)`, the barycentrics of its second and third corners. In `f64`, with a
/// margin of rounding on the edges so that a ray through an edge meets one side.
#[inline]
fn ray_triangle(
    q: &Vec3,
    u: &Vec3,
    f: &FaceTest,
    leaving: bool,
    from: f64,
    until: f64,
) -> Option<(f64, f64, f64)> {
    let [r1, r2, r3] = &f.rows;
    let dot = |r: &[f64; 4], v: &Vec3| r[0] * v.x + r[1] * v.y + r[2] * v.z;
    let dz = dot(r3, u);
    if dz == 0.0 || (dz > 0.0) != leaving {
        return None;
    }
    let t = -(dot(r3, q) + r3[3]) / dz;
    if !(t >= from && t < until) {
        return None;
    }
    let m = -1e-12;
    let b1 = dot(r1, q) + r1[3] + t * dot(r1, u);
    if !(b1 >= m && b1 <= 1.0 - m) {
        return None;
    }
    let b2 = dot(r2, q) + r2[3] + t * dot(r2, u);
    if !(b2 >= m && b1 + b2 <= 1.0 - m) {
        return None;
    }
    Some((t, b1, b2))
}

/// The caps of every domain of a decomposition as sheets, ready to let rays out.
#[derive(Clone, Debug, PartialEq)]
pub struct Sheets {
    sheets: Vec<Arc<Sheet>>,
    /// A BVH over the sheets' bounds (none while there are no sheets).
    bvh: Option<SheetBvh>,
    ior: f64,
    /// The scene's scale (the largest extent of the faces): "ahead" allows for the
    /// rounding of a point on a surface relative to it.
    scale: f64,
}

/// A BVH over the sheets' padded bounds, in `f32` in a frame centred on the object and
/// scaled to it (so its box tests see numbers of order one); traversal only finds the
/// candidates, every event is worked out in `f64`.
#[derive(Clone, Debug)]
struct SheetBvh {
    bvh: CwBvh,
    center: Vec3,
    scale: f64,
}

impl PartialEq for SheetBvh {
    /// The BVH follows from the sheets; two equal sets of sheets have equal BVHs.
    fn eq(&self, other: &Self) -> bool {
        self.center == other.center && self.scale == other.scale
    }
}

impl SheetBvh {
    fn new(sheets: &[Arc<Sheet>]) -> Option<SheetBvh> {
        let mut lo = Vec3::repeat(f64::INFINITY);
        let mut hi = Vec3::repeat(f64::NEG_INFINITY);
        for s in sheets {
            lo = lo.inf(&s.lo);
            hi = hi.sup(&s.hi);
        }
        let center = (lo + hi) * 0.5;
        let scale = 0.5 * (hi - lo).amax();
        if sheets.is_empty() || !(scale > 0.0 && scale.is_finite()) {
            return None;
        }
        let to = |v: &Vec3| {
            let q = (v - center) / scale;
            Vec3A::new(q.x as f32, q.y as f32, q.z as f32)
        };
        let pad = Vec3A::splat(1e-4);
        let boxes: Vec<Aabb> = sheets
            .iter()
            .map(|s| Aabb::new(to(&s.lo) - pad, to(&s.hi) + pad))
            .collect();
        let bvh = build_cwbvh(
            &boxes,
            BvhBuildParams::fast_build(),
            &mut Duration::default(),
        );
        Some(SheetBvh { bvh, center, scale })
    }
}

/// Whether the caps carried a ray out of the glass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Carried {
    /// It left through the caps: [`SheetTrace::direction`] is where it goes.
    Yes,
    /// No sheet ahead let it out, or it took more than the event limit: its
    /// [`SheetTrace::direction`] is where it last travelled inside.
    No,
}

/// What a ray did through the sheets.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SheetTrace {
    /// Carried out or not.
    pub carried: Carried,
    /// The final direction (world, unit).
    pub direction: Vec3,
    /// The domain of the first sheet the ray left the glass by (`None` when it never left).
    pub first_exit: Option<u32>,
    /// Refractions and reflections at the sheets.
    pub events: u32,
    /// The mesh's triangles met, in order (the first [`TRACE_FACES`]; `u32::MAX` after
    /// the last).
    pub faces: [u32; TRACE_FACES],
}

/// Triangles a [`SheetTrace`] records.
pub const TRACE_FACES: usize = 16;

/// What the sheets are built from: the mesh, its shading normals, its winding.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Source<'a> {
    pub(crate) mesh: &'a Mesh,
    /// Unit corner shading normals, one triple per triangle.
    pub(crate) normals: &'a [[Vec3; 3]],
    /// The winding makes normals point out of the solid (else every face is flipped).
    pub(crate) outward: bool,
}

impl<'a> Source<'a> {
    /// `mesh` with its shading `normals`; a mesh whose winding encloses a negative
    /// volume is taken as wound inward.
    pub(crate) fn new(mesh: &'a Mesh, normals: &'a [[Vec3; 3]]) -> Source<'a> {
        let (lo, hi) = mesh.bounds();
        let mid = (lo + hi) * 0.5;
        let (pos, tris) = (mesh.positions(), mesh.triangles());
        let volume: f64 = tris
            .iter()
            .filter_map(|t| {
                let [a, b, c] = t.map(|i| pos.get(i as usize).map(|p| p - mid));
                Some(a?.dot(&b?.cross(&c?)))
            })
            .sum();
        Source {
            mesh,
            normals,
            outward: volume >= 0.0,
        }
    }

    /// The sheets of one domain: its faces `faces`, its lens, its kind, and (for a
    /// shell) whether its outward side is along the axis.
    pub(crate) fn domain(
        &self,
        id: u32,
        faces: &[u32],
        lens: &Lens,
        kind: DomainKind,
        along: bool,
    ) -> Vec<Sheet> {
        // Whether each sheet holds the faces whose outward normals point along the axis.
        let sides: &[bool] = match kind {
            DomainKind::Lens => &[false, true],
            DomainKind::Shell => &[along],
        };
        let shell = kind == DomainKind::Shell;
        sides
            .iter()
            .filter_map(|&side| sheet(self, faces, lens, id, side, shell))
            .collect()
    }
}

impl Sheets {
    /// The sheets of the domains of `d`, a decomposition of `mesh`, whose faces have
    /// the unit corner shading normals `normals` (one triple per triangle, as the
    /// renderer shades them; each is turned to its face's outward side), for glass of
    /// index `ior`. A mesh whose winding encloses a negative volume is taken as wound
    /// inward.
    pub fn new(mesh: &Mesh, d: &Decomposition, normals: &[[Vec3; 3]], ior: f64) -> Sheets {
        let src = Source::new(mesh, normals);
        let mut out = Sheets::empty(mesh, ior);
        for dom in &d.domains {
            let kind = dom.kind;
            let sheets = src.domain(
                dom.id as u32,
                &dom.faces,
                &dom.fit.lens,
                kind,
                dom.outward_along_axis,
            );
            out.sheets.extend(sheets.into_iter().map(Arc::new));
        }
        out.bvh = SheetBvh::new(&out.sheets);
        out
    }

    /// No sheets yet, for glass of index `ior` around `mesh`.
    pub(crate) fn empty(mesh: &Mesh, ior: f64) -> Sheets {
        let (lo, hi) = mesh.bounds();
        Sheets {
            sheets: Vec::new(),
            bvh: None,
            ior,
            scale: (hi - lo).amax().max(f64::MIN_POSITIVE),
        }
    }

    /// These sheets with those of the domains `changes` (their ids and new sheets)
    /// replaced.
    pub(crate) fn with(&self, changes: Vec<(u32, Vec<Sheet>)>) -> Sheets {
        let mut sheets: Vec<Arc<Sheet>> = self
            .sheets
            .iter()
            .filter(|s| changes.iter().all(|(id, _)| *id != s.domain))
            .cloned()
            .collect();
        for (_, new) in changes {
            sheets.extend(new.into_iter().map(Arc::new));
        }
        let bvh = SheetBvh::new(&sheets);
        Sheets {
            sheets,
            bvh,
            ior: self.ior,
            scale: self.scale,
        }
    }

    /// The first event ahead of `p` (beyond `eps`) along `d` over every sheet: the
    /// sheets whose bounds the ray crosses, tried in the order of the earliest crossing
    /// their caps allow, until the next could only come after the best found.
    fn next_event(&self, p: &Vec3, d: &Vec3, inside: bool, eps: f64) -> Option<Event> {
        let b = self.bvh.as_ref()?;
        let o = (p - b.center) / b.scale;
        let ray = obvhs::ray::Ray::new(
            Vec3A::new(o.x as f32, o.y as f32, o.z as f32),
            Vec3A::new(d.x as f32, d.y as f32, d.z as f32),
            0.0,
            f32::INFINITY,
        );
        CANDIDATES.with_borrow_mut(|(found, rest)| {
            found.clear();
            let mut record = obvhs::ray::RayHit::none();
            b.bvh.ray_traverse(ray, &mut record, |_, id| {
                if let Some(k) = b.bvh.primitive_indices.get(id) {
                    if let Some(s) = self.sheets.get(*k as usize) {
                        if let Some(a) = s.approach(p, d, inside) {
                            found.push((a.bound, *k, a));
                        }
                    }
                }
                f32::INFINITY
            });
            found.sort_unstable_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
            let mut best: Option<Event> = None;
            for (bound, k, a) in found.iter() {
                let until = best.map_or(f64::INFINITY, |e| e.t);
                if *bound >= until + self.sheets.get(*k as usize).map_or(0.0, |s| s.band) {
                    break;
                }
                if let Some(e) = self
                    .sheets
                    .get(*k as usize)
                    .and_then(|s| s.event(a, inside, eps, until))
                {
                    best = Some(e);
                }
            }
            // No way out found from inside: walk the cells of every sheet the ray
            // passes whose faces could let it out, along its band.
            if best.is_none() && inside {
                rest.clear();
                b.bvh.ray_traverse(ray, &mut record, |_, id| {
                    if let Some(&k) = b.bvh.primitive_indices.get(id) {
                        if self
                            .sheets
                            .get(k as usize)
                            .is_some_and(|s| s.faces_way(d, true))
                        {
                            rest.push(k);
                        }
                    }
                    f32::INFINITY
                });
                rest.sort_unstable();
                for &k in rest.iter() {
                    let until = best.map_or(f64::INFINITY, |e| e.t);
                    if let Some(e) = self
                        .sheets
                        .get(k as usize)
                        .and_then(|s| s.walk(p, d, eps, until, WALK))
                    {
                        best = Some(e);
                    }
                }
            }
            best
        })
    }

    /// Number of sheets.
    pub fn len(&self) -> usize {
        self.sheets.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.sheets.is_empty()
    }

    /// The ray inside the glass at `point` (on its surface), travelling along unit
    /// `dir`, followed out through the sheets (see the module docs), for at most
    /// `max_events` refractions and reflections.
    pub fn leave(&self, point: &Vec3, dir: &Vec3, max_events: u32) -> SheetTrace {
        let mut p = *point;
        let mut d = *dir;
        let mut inside = true;
        let mut out = SheetTrace {
            carried: Carried::No,
            direction: d,
            first_exit: None,
            events: 0,
            faces: [u32::MAX; TRACE_FACES],
        };
        let eps = 1e-9 * (self.scale + p.amax());
        while out.events < max_events {
            let best = self.next_event(&p, &d, inside, eps);
            let Some(Event {
                t,
                normal: n,
                face,
                domain,
            }) = best
            else {
                out.carried = if inside { Carried::No } else { Carried::Yes };
                out.direction = d;
                return out;
            };
            p += d * t.max(0.0);
            if let Some(slot) = out.faces.get_mut(out.events as usize) {
                *slot = face;
            }
            out.events += 1;
            let (from, to) = if inside {
                (self.ior, 1.0)
            } else {
                (1.0, self.ior)
            };
            // Snell with the normal facing the incoming ray.
            let m = if d.dot(&n) > 0.0 { -n } else { n };
            match refract(&d, &m, from, to) {
                Refraction::Refracted(v) => {
                    if inside && out.first_exit.is_none() {
                        out.first_exit = Some(domain);
                    }
                    inside = !inside;
                    d = v.normalize();
                }
                Refraction::TotalInternalReflection(v) => d = v.normalize(),
            }
        }
        out.carried = Carried::No;
        out.direction = d;
        out
    }
}

/// The sheet of `domain`'s faces on one side of its lens: `(along, rho, z0)` picks the
/// faces whose outward normals point along the axis (or against it) and the cap
/// (curvature, vertex `z`); a shell takes all its faces. `None` when no face is there.
fn sheet(
    src: &Source<'_>,
    faces: &[u32],
    lens: &Lens,
    domain: u32,
    along: bool,
    shell: bool,
) -> Option<Sheet> {
    let (mesh, normals, outward) = (src.mesh, src.normals, src.outward);
    let axis = lens.axis();
    let (pos, tris) = (mesh.positions(), mesh.triangles());
    // The sheet's faces, in the lens frame about the lens centre.
    let mut out = Vec::new();
    let mut lo = Vec3::repeat(f64::INFINITY);
    let mut hi = Vec3::repeat(f64::NEG_INFINITY);
    let (mut sum, mut total) = (Vec3::zeros(), 0.0);
    for &f in faces {
        let Some(tri) = tris.get(f as usize) else {
            continue;
        };
        let [Some(a), Some(b), Some(c)] = tri.map(|i| pos.get(i as usize).copied()) else {
            continue;
        };
        let cross = (b - a).cross(&(c - a));
        let Some(ng) = cross.try_normalize(0.0) else {
            continue;
        };
        let ng = if outward { ng } else { -ng };
        if !shell && (ng.dot(&axis) > 0.0) != along {
            continue;
        }
        let Some(n) = normals.get(f as usize) else {
            continue;
        };
        let n = n.map(|v| if v.dot(&ng) < 0.0 { -v } else { v });
        let p = [a, b, c].map(|v| lens.rotation * (v - lens.center));
        for v in [a, b, c] {
            lo = lo.inf(&v);
            hi = hi.sup(&v);
        }
        let w = 0.5 * cross.norm();
        sum += (p[0] + p[1] + p[2]) * (w / 3.0);
        total += w;
        out.push(SheetTri { p, n, ng, face: f });
    }
    if out.is_empty() || total.is_nan() || total <= 0.0 {
        return None;
    }
    // The sheet's frame: the lens frame, moved to the sheet's centroid.
    let mid = sum / total;
    for t in &mut out {
        for p in &mut t.p {
            *p -= mid;
        }
    }
    let vertex = lens.center + lens.rotation.transpose() * mid;
    let cap = Cap::fit(&out, &lens.rotation);
    // The vertices' distance to the cap, and the sag of the cap over each flat face:
    // a bound on how far any point of a face lies from the cap.
    let curvature = cap.curvature();
    let band = out
        .iter()
        .map(|t| {
            let edge = (0..3)
                .map(|k| (t.p[k] - t.p[(k + 1) % 3]).xy().norm_squared())
                .fold(0.0f64, f64::max);
            t.p.iter().map(|q| cap.distance(q)).fold(0.0f64, f64::max) + 0.25 * curvature * edge
        })
        .fold(0.0f64, f64::max)
        * (1.0 + 1e-9)
        + 1e-9 * (hi - lo).amax();
    let pad = Vec3::repeat(1e-9 * (hi - lo).amax());
    Some(Sheet {
        domain,
        rotation: lens.rotation,
        vertex,
        cap,
        band,
        lo: lo - pad,
        hi: hi + pad,
        cone: normal_cone(&out),
        grid: Grid::new(&out),
        tests: out
            .iter()
            .map(|t| FaceTest::of(t, &lens.rotation))
            .collect(),
        tris: out,
    })
}

/// A cone around the faces' outward geometric normals: the area-weighted mean
/// direction, and the sine of the largest angle from it (a tight bound needs no
/// more: it only lets [`Sheet::event`] skip sheets no ray can cross the right way).
fn normal_cone(tris: &[SheetTri]) -> (Vec3, f64) {
    let mean: Vec3 = tris.iter().map(|t| t.ng * area(t)).sum();
    let Some(axis) = mean.try_normalize(0.0) else {
        return (Vec3::z(), 2.0);
    };
    // With every normal within α ≤ 90° of the axis, some face has d·n > 0 only if
    // d·axis > −sin α (and d·n < 0 only if d·axis < sin α).
    let min_cos = tris.iter().map(|t| t.ng.dot(&axis)).fold(1.0f64, f64::min);
    let sin = if min_cos >= 0.0 {
        (1.0 - min_cos * min_cos).max(0.0).sqrt()
    } else {
        2.0
    };
    // Rounding margin.
    (axis, sin + 1e-9)
}

/// The surface that stands for a sheet's faces, in the sheet's frame: the height field
/// `z = k0 x² + k1 xy + k2 y² + k3 x + k4 y + k5`, a cap with two principal curvatures
/// (the paper's Weingarten analysis, Sec. 3), where a sphere cannot follow a
/// cylinder-like part.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Cap([f64; 6]);

impl Cap {
    /// The least-squares quadric height field through the corners of `tris` (their
    /// positions, and the slopes of their shading normals where those are not steep),
    /// each corner weighted by a third of its face's area; `rotation` takes the world
    /// normals into the sheet's frame. The coordinates are scaled to the sheet's RMS
    /// radius before the 6×6 system is solved (by SVD, small singular values cut), so
    /// the fit is as well conditioned at 1e-5 units as at 1e5.
    fn fit(tris: &[SheetTri], rotation: &Mat3) -> Cap {
        let (mut r2, mut wsum) = (0.0, 0.0);
        for t in tris {
            let w = area(t);
            for p in &t.p {
                r2 += w * (p.x * p.x + p.y * p.y);
                wsum += w;
            }
        }
        let scale = if wsum > 0.0 { (r2 / wsum).sqrt() } else { 0.0 };
        if !(scale > 0.0 && scale.is_finite()) {
            return Cap([0.0; 6]);
        }
        let mut m = nalgebra::Matrix6::<f64>::zeros();
        let mut v = nalgebra::Vector6::<f64>::zeros();
        let mut add = |row: nalgebra::Vector6<f64>, target: f64, w: f64| {
            m += row * row.transpose() * w;
            v += row * (target * w);
        };
        for t in tris {
            let w = area(t) / 3.0;
            for (p, n) in t.p.iter().zip(&t.n) {
                let (x, y, z) = (p.x / scale, p.y / scale, p.z / scale);
                add(nalgebra::Vector6::new(x * x, x * y, y * y, x, y, 1.0), z, w);
                let nl = rotation * n;
                if nl.z.abs() >= STEEP {
                    let (gx, gy) = (-nl.x / nl.z, -nl.y / nl.z);
                    add(
                        nalgebra::Vector6::new(2.0 * x, y, 0.0, 1.0, 0.0, 0.0),
                        gx,
                        w,
                    );
                    add(
                        nalgebra::Vector6::new(0.0, x, 2.0 * y, 0.0, 1.0, 0.0),
                        gy,
                        w,
                    );
                }
            }
        }
        let Some(svd) = nalgebra::SVD::try_new(m, true, true, f64::EPSILON, 200) else {
            return Cap([0.0; 6]);
        };
        let cut = svd.singular_values.max() * 1e-12;
        let Ok(k) = svd.solve(&v, cut) else {
            return Cap([0.0; 6]);
        };
        if k.iter().any(|c| !c.is_finite()) {
            return Cap([0.0; 6]);
        }
        // Back from the scaled frame: z = s·Z(x/s, y/s).
        Cap([
            k[0] / scale,
            k[1] / scale,
            k[2] / scale,
            k[3],
            k[4],
            k[5] * scale,
        ])
    }

    /// `(a, b, c)` with the cap's height above the ray `q + t·u` less the ray's own
    /// height equal to `a t² + b t + c`.
    fn along(&self, q: &Vec3, u: &Vec3) -> (f64, f64, f64) {
        let k = &self.0;
        let a = k[0] * u.x * u.x + k[1] * u.x * u.y + k[2] * u.y * u.y;
        let b = 2.0 * k[0] * q.x * u.x
            + k[1] * (q.x * u.y + q.y * u.x)
            + 2.0 * k[2] * q.y * u.y
            + k[3] * u.x
            + k[4] * u.y
            - u.z;
        (a, b, self.height(q.x, q.y) - q.z)
    }

    /// The cap's height over `(x, y)`.
    fn height(&self, x: f64, y: f64) -> f64 {
        let k = &self.0;
        k[0] * x * x + k[1] * x * y + k[2] * y * y + k[3] * x + k[4] * y + k[5]
    }

    /// How far the point `q` lies from the cap along the frame's `z`.
    fn distance(&self, q: &Vec3) -> f64 {
        (q.z - self.height(q.x, q.y)).abs()
    }

    /// A bound on the cap's second derivative along any direction of the plane, halved:
    /// `|k0| + |k1| + |k2|`.
    fn curvature(&self) -> f64 {
        self.0[0].abs() + self.0[1].abs() + self.0[2].abs()
    }
}

/// Shading normals closer than this cosine to the lens plane give the quadric fit no
/// slope (their slope would be large and unreliable).
const STEEP: f64 = 0.25;

/// A triangle's area.
fn area(t: &SheetTri) -> f64 {
    0.5 * (t.p[1] - t.p[0]).cross(&(t.p[2] - t.p[0])).norm()
}

/// The real roots of `a t² + b t + c = 0`, ascending, `NaN` where there is none;
/// stable when `a` is small (the linear root) or when the roots cancel.
fn quadratic(a: f64, b: f64, c: f64) -> [f64; 2] {
    let mut r = [f64::NAN; 2];
    if a.abs() <= 1e-12 * b.abs() || a == 0.0 {
        if b != 0.0 {
            r[0] = -c / b;
        }
        return r;
    }
    let disc = b * b - 4.0 * a * c;
    if disc.is_nan() || disc < 0.0 {
        return r;
    }
    let big = -0.5 * (b + disc.sqrt().copysign(b));
    r = [big / a, if big != 0.0 { c / big } else { f64::NAN }];
    if r[1] < r[0] {
        r.swap(0, 1);
    }
    r
}
