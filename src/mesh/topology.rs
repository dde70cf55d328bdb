//! Mesh topology: welding vertices by exact position, the undirected edges shared by
//! triangles, connected components, face adjacency, and per-triangle areas and normals.
//!
//! Everything here looks through vertex splits that do not change the surface: two
//! vertices at exactly the same position (UV or normal seams, glTF primitives laid
//! side by side) count as one, so a seam neither cuts a component nor stops adjacency.
//! All functions run in time linear in the mesh size (plus a parallel sort of the
//! vertices for welding) and are deterministic.

use rayon::prelude::*;

use crate::math::Vec3;
use crate::mesh::{Mesh, PAR_MIN_LEN};

/// For each vertex, the smallest index of a vertex at exactly the same position
/// (`-0.0` and `0.0` are the same position). Vertices at distinct positions map to themselves.
///
/// ```
/// use lensfit::mesh::{weld_by_position, Mesh};
/// use lensfit::math::Vec3;
/// let p = |x: f64, y: f64| Vec3::new(x, y, 0.0);
/// let m = Mesh::new(
///     vec![p(0.0, 0.0), p(1.0, 0.0), p(0.0, 1.0), p(1.0, 0.0), p(1.0, 1.0), p(-0.0, 1.0)],
///     vec![[0, 1, 2], [3, 4, 5]],
/// ).unwrap();
/// assert_eq!(weld_by_position(&m), vec![0, 1, 2, 1, 4, 2]);
/// ```
pub fn weld_by_position(mesh: &Mesh) -> Vec<u32> {
    let positions = mesh.positions();
    let bits = |x: f64| if x == 0.0 { 0 } else { x.to_bits() };
    let mut keys: Vec<([u64; 3], u32)> = positions
        .par_iter()
        .with_min_len(PAR_MIN_LEN)
        .enumerate()
        .map(|(i, p)| ([bits(p.x), bits(p.y), bits(p.z)], i as u32))
        .collect();
    keys.par_sort_unstable();
    let mut weld = vec![0u32; positions.len()];
    let mut first = 0usize;
    for i in 0..keys.len() {
        if keys[i].0 != keys[first].0 {
            first = i;
        }
        // Sorted by (position, index): the run's first entry has the smallest index.
        weld[keys[i].1 as usize] = keys[first].1;
    }
    weld
}

/// The undirected edges of a mesh, each triangle edge slot `3·t + k` (corner `k` to
/// corner `k+1 mod 3` of triangle `t`) grouped with the slots sharing its welded endpoints.
pub(crate) struct EdgeGroups {
    /// Slots, grouped: group `g` is `slots[starts[g]..starts[g + 1]]`, in increasing slot order.
    pub slots: Vec<u32>,
    /// Group boundaries into `slots` (one more than the number of groups).
    pub starts: Vec<u32>,
    /// The welded endpoints `(lo, hi)`, `lo < hi`, of each group.
    pub ends: Vec<(u32, u32)>,
}

impl EdgeGroups {
    /// Groups the edges of `triangles`, with vertex ids mapped through `weld`.
    pub fn new(triangles: &[[u32; 3]], weld: &[u32]) -> EdgeGroups {
        let n = weld.len();
        let slot_ends = |s: usize| -> (u32, u32) {
            let t = &triangles[s / 3];
            let k = s % 3;
            let (a, b) = (weld[t[k] as usize], weld[t[(k + 1) % 3] as usize]);
            (a.min(b), a.max(b))
        };
        // Counting sort of the slots by their lower endpoint...
        let mut start = vec![0u32; n + 1];
        for s in 0..triangles.len() * 3 {
            start[slot_ends(s).0 as usize + 1] += 1;
        }
        for i in 0..n {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut slots = vec![0u32; triangles.len() * 3];
        for s in 0..triangles.len() * 3 {
            let lo = slot_ends(s).0 as usize;
            slots[fill[lo] as usize] = s as u32;
            fill[lo] += 1;
        }
        drop(fill);
        // ...then, within each bucket (a handful of slots), by the upper endpoint.
        let mut rest: &mut [u32] = &mut slots;
        let mut buckets = Vec::with_capacity(n);
        for w in start.windows(2) {
            let (bucket, tail) = rest.split_at_mut((w[1] - w[0]) as usize);
            buckets.push(bucket);
            rest = tail;
        }
        buckets
            .par_iter_mut()
            .with_min_len(PAR_MIN_LEN)
            .for_each(|b| b.sort_unstable_by_key(|&s| (slot_ends(s as usize).1, s)));
        let mut starts = Vec::with_capacity(triangles.len() * 3 / 2 + 1);
        let mut ends = Vec::with_capacity(triangles.len() * 3 / 2);
        let mut prev = None;
        for (i, &s) in slots.iter().enumerate() {
            let e = slot_ends(s as usize);
            if prev != Some(e) {
                starts.push(i as u32);
                ends.push(e);
                prev = Some(e);
            }
        }
        starts.push(slots.len() as u32);
        EdgeGroups {
            slots,
            starts,
            ends,
        }
    }

    /// Number of distinct undirected edges.
    pub fn len(&self) -> usize {
        self.ends.len()
    }

    /// The slots of group `g`.
    pub fn group(&self, g: usize) -> &[u32] {
        &self.slots[self.starts[g] as usize..self.starts[g + 1] as usize]
    }
}

/// A disjoint-set forest with path halving and union by index (the smaller index
/// becomes the root, which keeps labels deterministic).
pub(crate) struct UnionFind {
    parent: Vec<u32>,
}

impl UnionFind {
    pub fn new(n: usize) -> UnionFind {
        UnionFind {
            parent: (0..n as u32).collect(),
        }
    }

    pub fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let grand = self.parent[self.parent[x as usize] as usize];
            self.parent[x as usize] = grand;
            x = grand;
        }
        x
    }

    pub fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            self.parent[hi as usize] = lo;
        }
    }
}

/// Connected components: triangles joined through shared edges (vertices welded by
/// exact position, so UV-seam splits do not separate a component; touching at a
/// single vertex does not join). Each component lists its triangle indices in
/// increasing order; components are ordered by their first triangle.
///
/// ```
/// use lensfit::mesh::{components, Mesh};
/// use lensfit::math::Vec3;
/// let p = |x: f64, y: f64| Vec3::new(x, y, 0.0);
/// // Two triangles sharing an edge, and one far away.
/// let m = Mesh::new(
///     vec![p(0.0, 0.0), p(1.0, 0.0), p(0.0, 1.0), p(1.0, 1.0), p(5.0, 5.0), p(6.0, 5.0), p(5.0, 6.0)],
///     vec![[0, 1, 2], [4, 5, 6], [1, 3, 2]],
/// ).unwrap();
/// assert_eq!(components(&m), vec![vec![0, 2], vec![1]]);
/// ```
pub fn components(mesh: &Mesh) -> Vec<Vec<u32>> {
    let tris = mesh.triangles();
    let weld = weld_by_position(mesh);
    let edges = EdgeGroups::new(tris, &weld);
    let mut uf = UnionFind::new(tris.len());
    for g in 0..edges.len() {
        let group = edges.group(g);
        if let Some((&first, rest)) = group.split_first() {
            for &s in rest {
                uf.union(first / 3, s / 3);
            }
        }
    }
    let mut label = vec![u32::MAX; tris.len()];
    let mut out: Vec<Vec<u32>> = Vec::new();
    for t in 0..tris.len() as u32 {
        let root = uf.find(t) as usize;
        // Roots are the smallest member, so a root is met before the rest of its set.
        if label[root] == u32::MAX {
            label[root] = out.len() as u32;
            out.push(Vec::new());
        }
        out[label[root] as usize].push(t);
    }
    out
}

/// Above this many triangles on one edge, [`adjacency`] links them in a chain instead
/// of all to all, so that memory stays linear on pathological fans.
const MAX_ALL_TO_ALL: usize = 8;

/// Face adjacency: for each triangle edge, the triangles across it.
///
/// Built by [`adjacency`]. Vertices are welded by exact position, so triangles meet
/// across UV seams.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Adjacency {
    /// `neighbors[offsets[3t + k]..offsets[3t + k + 1]]` are the triangles across edge `k` of `t`.
    offsets: Vec<u32>,
    neighbors: Vec<u32>,
}

impl Adjacency {
    /// Number of triangles.
    pub fn len(&self) -> usize {
        (self.offsets.len() - 1) / 3
    }

    /// Whether there are no triangles (never, for a validated mesh).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The triangles across edge `k` (corner `k` to corner `k+1 mod 3`) of triangle
    /// `t`, in increasing order: none on a boundary, one on a manifold edge, several on
    /// a non-manifold edge (up to 8 sharing an edge see each other; beyond that each
    /// sees its neighbours in index order, which keeps them connected).
    ///
    /// # Panics
    /// If `t` or `k` is out of range.
    pub fn edge_neighbors(&self, t: usize, k: usize) -> &[u32] {
        assert!(k < 3, "a triangle has edges 0, 1 and 2");
        let s = 3 * t + k;
        &self.neighbors[self.offsets[s] as usize..self.offsets[s + 1] as usize]
    }

    /// All triangles across any edge of triangle `t`, edge by edge (a triangle meeting
    /// `t` along two edges appears twice).
    ///
    /// # Panics
    /// If `t` is out of range.
    pub fn neighbors(&self, t: usize) -> &[u32] {
        &self.neighbors[self.offsets[3 * t] as usize..self.offsets[3 * t + 3] as usize]
    }
}

/// Face adjacency of a mesh (see [`Adjacency`]).
///
/// ```
/// use lensfit::mesh::{adjacency, Mesh};
/// use lensfit::math::Vec3;
/// let p = |x: f64, y: f64| Vec3::new(x, y, 0.0);
/// let m = Mesh::new(
///     vec![p(0.0, 0.0), p(1.0, 0.0), p(0.0, 1.0), p(1.0, 1.0)],
///     vec![[0, 1, 2], [1, 3, 2]],
/// ).unwrap();
/// let adj = adjacency(&m);
/// assert_eq!(adj.edge_neighbors(0, 1), &[1]); // edge 1 -> 2 of triangle 0
/// assert_eq!(adj.neighbors(1), &[0]);
/// ```
pub fn adjacency(mesh: &Mesh) -> Adjacency {
    let tris = mesh.triangles();
    let weld = weld_by_position(mesh);
    let edges = EdgeGroups::new(tris, &weld);
    let slots = tris.len() * 3;
    let mut count = vec![0u32; slots + 1];
    for g in 0..edges.len() {
        let group = edges.group(g);
        let k = group.len();
        for (i, &s) in group.iter().enumerate() {
            count[s as usize + 1] = if k <= MAX_ALL_TO_ALL {
                (k - 1) as u32
            } else {
                u32::from(i > 0) + u32::from(i + 1 < k)
            };
        }
    }
    for s in 0..slots {
        count[s + 1] += count[s];
    }
    let offsets = count;
    let mut neighbors = vec![0u32; offsets[slots] as usize];
    for g in 0..edges.len() {
        let group = edges.group(g);
        let k = group.len();
        for (i, &s) in group.iter().enumerate() {
            let at = offsets[s as usize] as usize;
            if k <= MAX_ALL_TO_ALL {
                let others = group.iter().filter(|&&o| o != s).map(|&o| o / 3);
                for (j, t) in others.enumerate() {
                    neighbors[at + j] = t;
                }
            } else {
                let mut j = at;
                if i > 0 {
                    neighbors[j] = group[i - 1] / 3;
                    j += 1;
                }
                if i + 1 < k {
                    neighbors[j] = group[i + 1] / 3;
                }
            }
        }
    }
    Adjacency { offsets, neighbors }
}

/// The area of each triangle.
pub fn triangle_areas(mesh: &Mesh) -> Vec<f64> {
    mesh.triangles()
        .par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|&t| 0.5 * cross(mesh, t).norm())
        .collect()
}

/// The unit normal of each triangle, by the right-hand rule on its winding.
pub fn triangle_normals(mesh: &Mesh) -> Vec<Vec3> {
    mesh.triangles()
        .par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|&t| unit(cross(mesh, t)))
        .collect()
}

/// `(b − a) × (c − a)` for triangle `[a, b, c]`: twice its area along its normal.
pub(crate) fn cross(mesh: &Mesh, [a, b, c]: [u32; 3]) -> Vec3 {
    let p = mesh.positions();
    let (pa, pb, pc) = (p[a as usize], p[b as usize], p[c as usize]);
    (pb - pa).cross(&(pc - pa))
}

/// A unit vector along `v`, or zero when `v` has no direction (validated triangles
/// always have one).
pub(crate) fn unit(v: Vec3) -> Vec3 {
    v.try_normalize(0.0).unwrap_or_else(Vec3::zeros)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edge_groups_pair_shared_edges() {
        // A tetrahedron: 6 edges, each in exactly 2 slots.
        let tris = [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]];
        let weld = [0, 1, 2, 3];
        let e = EdgeGroups::new(&tris, &weld);
        assert_eq!(e.len(), 6);
        for g in 0..6 {
            assert_eq!(e.group(g).len(), 2);
        }
        let mut ends = e.ends.clone();
        ends.sort_unstable();
        assert_eq!(ends, vec![(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]);
    }

    #[test]
    fn long_fans_stay_linear_and_connected() {
        // 20 triangles on one edge (0, 1).
        let mut p = vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0)];
        let mut t = Vec::new();
        for i in 0..20 {
            let a = f64::from(i) * 0.3;
            p.push(Vec3::new(0.5, a.cos(), a.sin()));
            t.push([0, 1, i + 2]);
        }
        let m = Mesh::new(p, t).unwrap();
        let adj = adjacency(&m);
        assert_eq!(adj.edge_neighbors(0, 0), &[1]);
        assert_eq!(adj.edge_neighbors(5, 0), &[4, 6]);
        assert_eq!(components(&m).len(), 1);
    }
}
