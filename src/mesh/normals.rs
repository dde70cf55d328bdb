//! Per-corner shading normals for the renderer.
//!
//! [`NormalMode::Auto`] takes the file's normals when it has them (per vertex or per
//! corner) and otherwise computes smooth normals that do not cross creases:
//! vertices are welded by exact position (so UV seams are smoothed across), and the
//! corners around a vertex share one normal when they are joined through edges whose
//! dihedral angle is at most the crease angle. Each shared normal is the
//! corner-angle-weighted (or area-weighted) mean of its triangles' normals. Boundary edges,
//! non-manifold edges (three or more triangles) and edges between triangles wound
//! against each other are creases. [`NormalMode::Faceted`] gives every corner its
//! triangle's normal. Linear time.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::math::Vec3;
#[cfg(test)]
use crate::mesh::topology::{EdgeGroups, UnionFind, slot};
use crate::mesh::topology::{cross, unit, weld_by_position};
use crate::mesh::{Mesh, PAR_MIN_LEN};

/// Where shading normals come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NormalMode {
    /// The file's normals when it has them, otherwise [`NormalMode::Smooth`].
    #[default]
    Auto,
    /// Computed smooth normals that do not cross creases, ignoring the file's normals.
    Smooth,
    /// Each corner gets its triangle's normal.
    Faceted,
}

/// How the triangles around a vertex weigh in its smooth normal.
///
/// On a 64 × 128 UV sphere the worst corner normal is 0.022° from radial with
/// [`NormalWeighting::Angle`] and 0.47° with [`NormalWeighting::Area`] (at the ring
/// next to each pole, where thin cap triangles meet wide band quads), hence the default.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NormalWeighting {
    /// By the triangle's angle at the corner: insensitive to how a surface is cut into triangles.
    #[default]
    Angle,
    /// By triangle area.
    Area,
}

/// Options of [`shading_normals`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalOptions {
    /// Where normals come from.
    pub mode: NormalMode,
    /// Edges whose two triangles' normals differ by more than this many degrees are
    /// creases, never smoothed across; in `[0, 180]`. Default 60.
    pub crease_angle_deg: f64,
    /// How smooth normals are weighted.
    pub weighting: NormalWeighting,
}

impl Default for NormalOptions {
    fn default() -> Self {
        NormalOptions {
            mode: NormalMode::Auto,
            crease_angle_deg: 60.0,
            weighting: NormalWeighting::Angle,
        }
    }
}

/// Unit shading normals for every triangle corner: `result[t][k]` belongs to corner
/// `k` of triangle `t`.
///
/// Errors: [`Error::InvalidParameter`] when `crease_angle_deg` is not in `[0, 180]`.
///
/// ```
/// use lensfit::mesh::{shading_normals, Mesh, NormalOptions};
/// use lensfit::math::Vec3;
/// // Two faces of a cube meeting at a right angle keep their own normals.
/// let p = Vec3::new;
/// let m = Mesh::new(
///     vec![p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0), p(1.0, 1.0, 0.0), p(0.0, 1.0, 0.0),
///          p(0.0, 0.0, 1.0), p(1.0, 0.0, 1.0)],
///     vec![[0, 2, 1], [0, 3, 2], [0, 1, 5], [0, 5, 4]],
/// ).unwrap();
/// let n = shading_normals(&m, &NormalOptions::default()).unwrap();
/// assert_eq!(n[0][0], Vec3::new(0.0, 0.0, -1.0));
/// assert_eq!(n[2][0], Vec3::new(0.0, -1.0, 0.0));
/// ```
pub fn shading_normals(mesh: &Mesh, options: &NormalOptions) -> Result<Vec<[Vec3; 3]>> {
    let crease = options.crease_angle_deg;
    if !(0.0..=180.0).contains(&crease) {
        return Err(Error::invalid(
            "crease_angle_deg",
            format!("{crease} is not in [0, 180] degrees"),
        ));
    }
    let tris = mesh.triangles();
    match options.mode {
        NormalMode::Auto if mesh.corner_normals().is_some() => {
            Ok(mesh.corner_normals().map(<[_]>::to_vec).unwrap_or_default())
        }
        NormalMode::Auto if mesh.normals().is_some() => {
            let n = mesh.normals().unwrap_or_default();
            Ok(tris
                .par_iter()
                .with_min_len(PAR_MIN_LEN)
                .map(|t| t.map(|i| n[i as usize]))
                .collect())
        }
        NormalMode::Faceted => Ok(tris
            .par_iter()
            .with_min_len(PAR_MIN_LEN)
            .map(|&t| [unit(cross(mesh, t)); 3])
            .collect()),
        NormalMode::Auto | NormalMode::Smooth => {
            Ok(smooth(mesh, crease.to_radians().cos(), options.weighting))
        }
    }
}

/// Smooth normals, one vertex fan at a time.
///
/// The corners around each welded vertex (its fan, listed in increasing corner index by
/// a counting sort) are joined across the fan's smooth edges: an edge from the vertex to
/// `x` lies in exactly the fan's corners whose triangle holds `x`, so whether it has
/// exactly two triangles, and whether their normals are within the crease angle, is
/// known inside the fan. A small union–find per fan (the smallest corner the root) then
/// sums each group's corner weights in increasing corner order. This is the same
/// relation and the same sums, bit for bit, as one union–find over all corners of the
/// mesh joined edge by edge (the test below checks it against that), with all the work
/// in cache-sized, independent pieces that run in parallel.
fn smooth(mesh: &Mesh, cos_crease: f64, weighting: NormalWeighting) -> Vec<[Vec3; 3]> {
    let tris = mesh.triangles();
    let weld = weld_by_position(mesh);
    let units: Vec<Vec3> = tris
        .par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|&t| unit(cross(mesh, t)))
        .collect();
    let fans = Fans::of(tris, &weld);
    let smoothing = Smoothing {
        tris,
        weld: &weld,
        units: &units,
        cos_crease,
        weights: CornerWeights::new(mesh, &units, weighting),
    };
    let normals = smoothing.fan_normals(&fans);
    fans.pos
        .par_chunks(3)
        .with_min_len(PAR_MIN_LEN)
        .map(|p| [0, 1, 2].map(|k| normals[p[k] as usize]))
        .collect()
}

/// Corners by welded vertex: `fan[start[v]..start[v + 1]]`, increasing; `pos[c]` is
/// where corner `c` sits in `fan`.
struct Fans {
    start: Vec<u32>,
    fan: Vec<u32>,
    pos: Vec<u32>,
}

impl Fans {
    /// The fans of the welded vertices `weld`, by a counting sort of the corners.
    fn of(tris: &[[u32; 3]], weld: &[u32]) -> Fans {
        let nv = weld.len();
        let mut start = vec![0u32; nv + 1];
        for t in tris {
            for &i in t {
                start[weld[i as usize] as usize + 1] += 1;
            }
        }
        for v in 0..nv {
            start[v + 1] += start[v];
        }
        let mut fill = start.clone();
        let mut fan = vec![0u32; tris.len() * 3];
        let mut pos = vec![0u32; tris.len() * 3];
        for (c, &i) in tris.iter().flatten().enumerate() {
            let at = &mut fill[weld[i as usize] as usize];
            fan[*at as usize] = c as u32;
            pos[c] = *at;
            *at += 1;
        }
        Fans { start, fan, pos }
    }

    /// How many welded vertices there are.
    fn vertices(&self) -> usize {
        self.start.len() - 1
    }
}

/// The weight of each corner in its group's sum.
struct CornerWeights<'a> {
    mesh: &'a Mesh,
    units: &'a [Vec3],
    weighting: NormalWeighting,
    /// Each triangle's interior angles (under [`NormalWeighting::Angle`] only).
    angles: Vec<[f64; 3]>,
}

impl<'a> CornerWeights<'a> {
    fn new(mesh: &'a Mesh, units: &'a [Vec3], weighting: NormalWeighting) -> Self {
        let angles = match weighting {
            NormalWeighting::Area => Vec::new(),
            NormalWeighting::Angle => mesh
                .triangles()
                .par_iter()
                .with_min_len(PAR_MIN_LEN)
                .map(|&t| corner_angles(mesh.positions(), t))
                .collect(),
        };
        CornerWeights {
            mesh,
            units,
            weighting,
            angles,
        }
    }

    /// The weight of corner `c = 3t + k`.
    fn of(&self, c: usize) -> Vec3 {
        let t = c / 3;
        match self.weighting {
            NormalWeighting::Area => cross(self.mesh, self.mesh.triangles()[t]),
            NormalWeighting::Angle => self.units[t] * self.angles.get(t).map_or(0.0, |a| a[c % 3]),
        }
    }
}

/// Per-fan buffers, reused from fan to fan: (other vertex, fan index) pairs, union–find
/// parents, group sums.
#[derive(Default)]
struct FanScratch {
    ends: Vec<(u32, u32)>,
    parent: Vec<u32>,
    sums: Vec<Vec3>,
}

/// What the smoothing of every fan reads.
struct Smoothing<'a> {
    tris: &'a [[u32; 3]],
    weld: &'a [u32],
    units: &'a [Vec3],
    cos_crease: f64,
    weights: CornerWeights<'a>,
}

impl Smoothing<'_> {
    /// Per fan position, its corner's normal; fans are cut into runs of vertices, each
    /// run a contiguous share of the result, the runs in parallel.
    fn fan_normals(&self, fans: &Fans) -> Vec<Vec3> {
        const RUN: usize = 2048;
        let nv = fans.vertices();
        let start = &fans.start;
        let mut normals = vec![Vec3::zeros(); fans.fan.len()];
        let mut shares: Vec<(usize, &mut [Vec3])> = Vec::with_capacity(nv.div_ceil(RUN));
        let mut rest: &mut [Vec3] = &mut normals;
        for v0 in (0..nv).step_by(RUN) {
            let v1 = (v0 + RUN).min(nv);
            let len = (start[v1] - start[v0]) as usize;
            let (share, tail) = rest.split_at_mut(len);
            shares.push((v0, share));
            rest = tail;
        }
        let run = |(v0, share): (usize, &mut [Vec3])| {
            let base = start[v0] as usize;
            let mut scratch = FanScratch::default();
            for v in v0..(v0 + RUN).min(nv) {
                let (lo, hi) = (start[v] as usize, start[v + 1] as usize);
                self.join_fan(
                    &fans.fan[lo..hi],
                    &mut scratch,
                    &mut share[lo - base..hi - base],
                );
            }
        };
        if shares.len() == 1 {
            shares.into_iter().for_each(run);
        } else {
            shares.into_par_iter().for_each(run);
        }
        normals
    }

    /// The normals of one vertex's fan `corners` into `out`: the corners joined across
    /// the fan's smooth edges, each group's weights summed in increasing corner order.
    fn join_fan(&self, corners: &[u32], scratch: &mut FanScratch, out: &mut [Vec3]) {
        let FanScratch { ends, parent, sums } = scratch;
        let (tris, weld, units) = (self.tris, self.weld, self.units);
        let m = corners.len();
        ends.clear();
        for (i, &c) in corners.iter().enumerate() {
            let (t, k) = (c as usize / 3, c as usize % 3);
            let tri = tris[t];
            ends.push((weld[tri[(k + 1) % 3] as usize], i as u32));
            ends.push((weld[tri[(k + 2) % 3] as usize], i as u32));
        }
        ends.sort_unstable();
        parent.clear();
        parent.extend(0..m as u32);
        let find = |parent: &mut Vec<u32>, mut x: u32| {
            while parent[x as usize] != x {
                let grand = parent[parent[x as usize] as usize];
                parent[x as usize] = grand;
                x = grand;
            }
            x
        };
        let mut j = 0;
        while j < ends.len() {
            let x = ends[j].0;
            let mut e = j + 1;
            while e < ends.len() && ends[e].0 == x {
                e += 1;
            }
            // The edge (v, x) is smooth when exactly two triangles share it and their
            // normals lie within the crease angle.
            if e - j == 2 {
                let (a, b) = (ends[j].1, ends[j + 1].1);
                let (ta, tb) = (corners[a as usize] / 3, corners[b as usize] / 3);
                if units[ta as usize].dot(&units[tb as usize]) >= self.cos_crease {
                    let (ra, rb) = (find(parent, a), find(parent, b));
                    if ra != rb {
                        parent[ra.max(rb) as usize] = ra.min(rb);
                    }
                }
            }
            j = e;
        }
        sums.clear();
        sums.resize(m, Vec3::zeros());
        for (i, &c) in corners.iter().enumerate() {
            let r = find(parent, i as u32) as usize;
            sums[r] += self.weights.of(c as usize);
        }
        for s in sums.iter_mut() {
            *s = unit(*s);
        }
        for (i, &c) in corners.iter().enumerate() {
            let s = sums[find(parent, i as u32) as usize];
            // A group whose weights cancel (a needle fan) falls back to the face normal.
            out[i] = if s == Vec3::zeros() {
                units[c as usize / 3]
            } else {
                s
            };
        }
    }
}

/// The interior angles of triangle `t` at its three corners: two by the arc cosine of
/// their edges' cosine (three edge lengths per triangle, each shared by two corners), the
/// third as what is left of π (never below 0).
#[inline]
fn corner_angles(positions: &[Vec3], t: [u32; 3]) -> [f64; 3] {
    let [a, b, c] = t.map(|i| positions[i as usize]);
    let (ab, bc, ca) = (b - a, c - b, a - c);
    let (lab, lbc, lca) = (ab.norm(), bc.norm(), ca.norm());
    let angle = |dot: f64, l: f64| {
        if l > 0.0 {
            (dot / l).clamp(-1.0, 1.0).acos()
        } else {
            0.0
        }
    };
    let at_a = angle(-ab.dot(&ca), lab * lca);
    let at_b = angle(-bc.dot(&ab), lbc * lab);
    [at_a, at_b, (std::f64::consts::PI - at_a - at_b).max(0.0)]
}

/// The smooth normals by one union–find over every corner of the mesh, joined edge by
/// edge: the definition [`smooth`] is checked against.
#[cfg(test)]
fn smooth_by_edges(mesh: &Mesh, cos_crease: f64, weighting: NormalWeighting) -> Vec<[Vec3; 3]> {
    let tris = mesh.triangles();
    let positions = mesh.positions();
    let weld = weld_by_position(mesh);
    let edges = EdgeGroups::new(tris, &weld);
    let crosses: Vec<Vec3> = tris
        .par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|&t| cross(mesh, t))
        .collect();
    let units: Vec<Vec3> = crosses.par_iter().map(|&c| unit(c)).collect();

    // Corners 3t + k around one welded vertex are joined across smooth edges.
    let mut corners = UnionFind::new(tris.len() * 3);
    let corner_at = |t: usize, w: u32| -> u32 {
        let k = (0..3)
            .find(|&k| weld[tris[t][k] as usize] == w)
            .unwrap_or(0);
        (3 * t + k) as u32
    };
    edges.for_each(|lo, hi, group| {
        let &[s, r] = group else { return };
        let (t1, t2) = (slot(s) / 3, slot(r) / 3);
        if units[t1].dot(&units[t2]) < cos_crease {
            return;
        }
        corners.union(corner_at(t1, lo), corner_at(t2, lo));
        corners.union(corner_at(t1, hi), corner_at(t2, hi));
    });

    // Each corner's weight (the costly part, an arc cosine per corner) in parallel; the
    // sums below add them in corner order, so the result does not depend on threads.
    let weights: Vec<[Vec3; 3]> = (0..tris.len())
        .into_par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|t| match weighting {
            NormalWeighting::Area => [crosses[t]; 3],
            NormalWeighting::Angle => corner_angles(positions, tris[t]).map(|a| units[t] * a),
        })
        .collect();
    let mut sums = vec![Vec3::zeros(); tris.len() * 3];
    let mut roots = vec![0u32; tris.len() * 3];
    for (c, root) in roots.iter_mut().enumerate() {
        *root = corners.find(c as u32);
        sums[*root as usize] += weights[c / 3][c % 3];
    }
    let sums: Vec<Vec3> = sums.into_par_iter().map(unit).collect();
    (0..tris.len())
        .into_par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|t| {
            let n = |k: usize| {
                let s = sums[roots[3 * t + k] as usize];
                // A group whose weights cancel (a needle fan) falls back to the face normal.
                if s == Vec3::zeros() { units[t] } else { s }
            };
            [n(0), n(1), n(2)]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::r#gen::{self, LensSpec};

    /// Meshes that exercise every branch of the grouping: a closed UV sphere (poles with
    /// long fans), a lens (rim creases), a cube split at its seams (welding), a
    /// non-manifold fin (three triangles on an edge), a pair wound against each other,
    /// an open fan and a jittered sheet.
    fn meshes() -> Vec<Mesh> {
        let p = Vec3::new;
        let mut out = vec![
            r#gen::sphere(1.3, 12, 40).unwrap(),
            r#gen::lens(
                &LensSpec {
                    rho1: 0.5,
                    rho2: -0.3,
                    thickness: 0.6,
                    aperture: 1.0,
                },
                6,
                24,
            )
            .unwrap(),
        ];
        // A unit cube, each face with its own four vertices.
        let mut pos = Vec::new();
        let mut tri = Vec::new();
        for axis in 0..3 {
            for side in [0.0, 1.0] {
                let b = pos.len() as u32;
                for (u, v) in [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)] {
                    let mut c = [0.0; 3];
                    c[axis] = side;
                    c[(axis + 1) % 3] = u;
                    c[(axis + 2) % 3] = v;
                    pos.push(p(c[0], c[1], c[2]));
                }
                if side == 0.0 {
                    tri.extend([[b, b + 2, b + 1], [b, b + 3, b + 2]]);
                } else {
                    tri.extend([[b, b + 1, b + 2], [b, b + 2, b + 3]]);
                }
            }
        }
        out.push(Mesh::new(pos, tri).unwrap());
        // A fin: three triangles on the edge 0–1, plus a neighbour of one of them.
        out.push(
            Mesh::new(
                vec![
                    p(0.0, 0.0, 0.0),
                    p(1.0, 0.0, 0.0),
                    p(0.5, 1.0, 0.0),
                    p(0.5, -1.0, 0.1),
                    p(0.5, 0.0, 1.0),
                    p(1.5, 1.0, 0.05),
                ],
                vec![[0, 1, 2], [1, 0, 3], [0, 1, 4], [1, 5, 2]],
            )
            .unwrap(),
        );
        // Two triangles sharing an edge but wound against each other.
        out.push(
            Mesh::new(
                vec![
                    p(0.0, 0.0, 0.0),
                    p(1.0, 0.0, 0.0),
                    p(0.0, 1.0, 0.0),
                    p(1.0, 1.0, 0.2),
                ],
                vec![[0, 1, 2], [1, 2, 3]],
            )
            .unwrap(),
        );
        // A jittered 9 × 9 sheet with a fold along one row.
        let n = 9;
        let mut pos = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let h = ((i * 7 + j * 13) % 5) as f64 * 0.03;
                let fold = if j > 4 { (j - 4) as f64 * 0.9 } else { 0.0 };
                pos.push(p(i as f64, j as f64, h + fold));
            }
        }
        let mut tri = Vec::new();
        for j in 0..n - 1 {
            for i in 0..n - 1 {
                let a = (j * n + i) as u32;
                tri.extend([
                    [a, a + 1, a + n as u32 + 1],
                    [a, a + n as u32 + 1, a + n as u32],
                ]);
            }
        }
        out.push(Mesh::new(pos, tri).unwrap());
        out
    }

    /// The fan-by-fan grouping gives the normals of the edge-by-edge definition bit for
    /// bit, for every weighting and crease angle from 0 (every edge a crease) to 180.
    #[test]
    fn fans_give_the_edge_union_find_normals_bit_for_bit() {
        for (k, m) in meshes().iter().enumerate() {
            for weighting in [NormalWeighting::Angle, NormalWeighting::Area] {
                for deg in [0.0, 10.0, 45.0, 60.0, 89.0, 120.0, 180.0] {
                    let cos = f64::to_radians(deg).cos();
                    assert_eq!(
                        smooth(m, cos, weighting),
                        smooth_by_edges(m, cos, weighting),
                        "mesh {k}, {weighting:?}, {deg}°"
                    );
                }
            }
        }
    }

    /// The corner angles are the angles between each corner's edges (nalgebra's
    /// `angle`, to 1e-7 rad at the needle's tiny corner where an arc cosine near 1 has
    /// few digits, 1e-14 elsewhere) and add up to π.
    #[test]
    fn corner_angles_are_the_interior_angles() {
        let p = Vec3::new;
        let pts = vec![
            p(0.0, 0.0, 0.0),
            p(1.0, 0.0, 0.0),
            p(0.0, 1.0, 0.0),
            p(0.3, -0.2, 2.0),
            p(1e3, 1e-3, 0.0),
            p(-4.0, 2.5, 1.0),
        ];
        for (t, tol) in [
            ([0, 1, 2], 1e-14),
            ([1, 3, 5], 1e-14),
            ([0, 4, 1], 1e-7),
            ([5, 2, 3], 1e-14),
        ] {
            let a = corner_angles(&pts, t);
            for k in 0..3 {
                let q = |j: usize| pts[t[(k + j) % 3] as usize];
                let want = (q(1) - q(0)).angle(&(q(2) - q(0)));
                assert!((a[k] - want).abs() <= tol, "{t:?} {k}: {} vs {want}", a[k]);
            }
            assert!((a.iter().sum::<f64>() - std::f64::consts::PI).abs() < 1e-15);
        }
    }

    /// A mesh large enough to be cut into several runs of fans (and to run in parallel)
    /// gives the same normals too.
    #[test]
    fn many_runs_of_fans_agree_with_the_definition() {
        let m = r#gen::sphere(2.0, 60, 200).unwrap();
        let cos = 60f64.to_radians().cos();
        assert!(m.positions().len() > 4 * 2048);
        assert_eq!(
            smooth(&m, cos, NormalWeighting::Angle),
            smooth_by_edges(&m, cos, NormalWeighting::Angle)
        );
    }
}
