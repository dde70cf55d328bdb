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
    let n = mesh.positions().len() as u32;
    weld_map(mesh.positions()).unwrap_or_else(|| (0..n).collect())
}

/// The exact position key of a point: its coordinates' bits, `-0.0` read as `0.0`.
#[inline]
fn position_key(p: &Vec3) -> [u64; 3] {
    let bits = |x: f64| if x == 0.0 { 0 } else { x.to_bits() };
    [bits(p.x), bits(p.y), bits(p.z)]
}

/// A 64-bit mix of a position key (equal keys, equal hashes).
#[inline]
fn position_hash(k: [u64; 3]) -> u64 {
    let mut h = k[0].wrapping_mul(0x9E37_79B9_7F4A_7C15);
    h = (h.rotate_left(29) ^ k[1]).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h = (h.rotate_left(29) ^ k[2]).wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^ (h >> 31)
}

/// [`weld_by_position`] of `positions`, or `None` when all of them are distinct (the
/// weld is the identity).
///
/// The positions are first partitioned by the top bits of their hash (a counting sort
/// that keeps index order within each part); each part then gets its own small
/// open-addressing table (linear probing, load at most one half, 32 hash bits beside
/// each index so that positions are compared only when those agree), which stays in
/// cache where one table for the whole mesh would miss on nearly every insertion.
pub(crate) fn weld_map(positions: &[Vec3]) -> Option<Vec<u32>> {
    const EMPTY: u64 = u64::MAX;
    /// About this many positions per part.
    const PART: usize = 4096;
    let n = positions.len();
    let part_bits = (n / PART).next_power_of_two().trailing_zeros().clamp(1, 16);
    let hashes: Vec<u64> = positions
        .par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|p| position_hash(position_key(p)))
        .collect();
    let part_of = |h: u64| (h >> (64 - part_bits)) as usize;
    let mut start = vec![0usize; (1 << part_bits) + 1];
    for &h in &hashes {
        start[part_of(h) + 1] += 1;
    }
    for k in 1..start.len() {
        start[k] += start[k - 1];
    }
    // (low 32 hash bits, index), part by part, indices ascending within a part.
    let mut fill = start.clone();
    let mut parted = vec![0u64; n];
    for (i, &h) in hashes.iter().enumerate() {
        let at = &mut fill[part_of(h)];
        parted[*at] = (h << 32) | i as u64;
        *at += 1;
    }
    drop(hashes);
    let mut weld: Option<Vec<u32>> = None;
    let mut table = Vec::new();
    for w in start.windows(2) {
        let part = &parted[w[0]..w[1]];
        let bits = (2 * part.len())
            .next_power_of_two()
            .max(16)
            .trailing_zeros();
        let mask = (1usize << bits) - 1;
        table.clear();
        table.resize(1 << bits, EMPTY);
        for &entry in part {
            let (tag, i) = (entry >> 32, entry as u32 as usize);
            let mut slot = (tag as usize) & mask;
            let first = loop {
                let held = table[slot];
                if held == EMPTY {
                    table[slot] = entry;
                    break None;
                }
                if held >> 32 == tag {
                    let j = held as u32 as usize;
                    if position_key(&positions[j]) == position_key(&positions[i]) {
                        break Some(j as u32);
                    }
                }
                slot = (slot + 1) & mask;
            };
            // Indices come in increasing order within a part (and equal positions share
            // a part), so the entry found is the smallest index of that position.
            if let Some(j) = first {
                weld.get_or_insert_with(|| (0..n as u32).collect())[i] = j;
            }
        }
    }
    weld
}

/// The undirected edges of a mesh: each triangle edge slot `3·t + k` (corner `k` to
/// corner `k+1 mod 3` of triangle `t`) grouped with the slots sharing its welded
/// endpoints, visited by [`EdgeGroups::for_each`].
pub(crate) struct EdgeGroups {
    /// Bucket boundaries into `packed` by lower welded endpoint.
    start: Vec<u32>,
    /// `hi << 32 | slot`, bucketed by lower endpoint, sorted within each bucket.
    packed: Vec<u64>,
}

impl EdgeGroups {
    /// Groups the edges of `triangles`, with vertex ids mapped through `weld`.
    pub fn new(triangles: &[[u32; 3]], weld: &[u32]) -> EdgeGroups {
        let n = weld.len();
        let ends_of = |t: &[u32; 3], k: usize| {
            let (a, b) = (weld[t[k] as usize], weld[t[(k + 1) % 3] as usize]);
            (a.min(b), a.max(b))
        };
        // Counting sort of the slots by their lower endpoint...
        let mut start = vec![0u32; n + 1];
        for t in triangles {
            for k in 0..3 {
                start[ends_of(t, k).0 as usize + 1] += 1;
            }
        }
        for i in 0..n {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut packed = vec![0u64; triangles.len() * 3];
        for (t, tri) in triangles.iter().enumerate() {
            for k in 0..3 {
                let (lo, hi) = ends_of(tri, k);
                let at = &mut fill[lo as usize];
                packed[*at as usize] = (u64::from(hi) << 32) | (3 * t + k) as u64;
                *at += 1;
            }
        }
        drop(fill);
        // ...then, within each bucket (a handful of slots), by upper endpoint and slot.
        let mut rest: &mut [u64] = &mut packed;
        let mut buckets = Vec::with_capacity(n);
        for w in start.windows(2) {
            let (bucket, tail) = rest.split_at_mut((w[1] - w[0]) as usize);
            if bucket.len() > 1 {
                buckets.push(bucket);
            }
            rest = tail;
        }
        buckets
            .par_iter_mut()
            .with_min_len(PAR_MIN_LEN)
            .for_each(|b| b.sort_unstable());
        drop(buckets);
        EdgeGroups { start, packed }
    }

    /// Calls `f(lo, hi, group)` for every undirected edge between welded vertices
    /// `lo < hi`, `group` holding its slots (`entry as u32`) in increasing order.
    /// Edges come in increasing `(lo, hi)` order.
    pub fn for_each(&self, mut f: impl FnMut(u32, u32, &[u64])) {
        for (lo, w) in self.start.windows(2).enumerate() {
            let bucket = &self.packed[w[0] as usize..w[1] as usize];
            let mut i = 0;
            while i < bucket.len() {
                let hi = bucket[i] >> 32;
                let mut j = i + 1;
                while j < bucket.len() && bucket[j] >> 32 == hi {
                    j += 1;
                }
                f(lo as u32, hi as u32, &bucket[i..j]);
                i = j;
            }
        }
    }
}

/// The triangle edge slot of a packed [`EdgeGroups`] entry.
pub(crate) fn slot(entry: u64) -> usize {
    entry as u32 as usize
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
    edges.for_each(|_, _, group| {
        if let Some((&first, rest)) = group.split_first() {
            for &e in rest {
                uf.union((slot(first) / 3) as u32, (slot(e) / 3) as u32);
            }
        }
    });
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
    edges.for_each(|_, _, group| {
        let k = group.len();
        for (i, &e) in group.iter().enumerate() {
            count[slot(e) + 1] = if k <= MAX_ALL_TO_ALL {
                (k - 1) as u32
            } else {
                u32::from(i > 0) + u32::from(i + 1 < k)
            };
        }
    });
    for s in 0..slots {
        count[s + 1] += count[s];
    }
    let offsets = count;
    let mut neighbors = vec![0u32; offsets[slots] as usize];
    let tri = |e: u64| (slot(e) / 3) as u32;
    edges.for_each(|_, _, group| {
        let k = group.len();
        for (i, &e) in group.iter().enumerate() {
            let at = offsets[slot(e)] as usize;
            if k <= MAX_ALL_TO_ALL {
                let others = group.iter().filter(|&&o| o != e).map(|&o| tri(o));
                for (j, t) in others.enumerate() {
                    neighbors[at + j] = t;
                }
            } else {
                let mut j = at;
                if i > 0 {
                    neighbors[j] = tri(group[i - 1]);
                    j += 1;
                }
                if i + 1 < k {
                    neighbors[j] = tri(group[i + 1]);
                }
            }
        }
    });
    Adjacency { offsets, neighbors }
}

/// The area of each triangle.
pub fn triangle_areas(mesh: &Mesh) -> Vec<f64> {
    mesh.triangles()
        .par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|&t| area(cross(mesh, t)))
        .collect()
}

/// Half the length of `v`, formed at any magnitude (scaled to unit size first, so a
/// tiny triangle's squares do not underflow to a zero area).
fn area(v: Vec3) -> f64 {
    let m = v.amax();
    if !(m.is_finite() && m > 0.0) || (1e-150..1e150).contains(&m) {
        return 0.5 * v.norm();
    }
    0.5 * (v / m).norm() * m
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
    // Scaled to its largest component first: the squares of a tiny triangle's cross
    // product underflow, those of a huge one's overflow.
    let m = v.amax();
    if !(m.is_finite() && m > 0.0) {
        return Vec3::zeros();
    }
    let v = if (1e-150..1e150).contains(&m) {
        v
    } else {
        v / m
    };
    v.try_normalize(0.0).unwrap_or_else(Vec3::zeros)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edge_groups_pair_shared_edges() {
        // A tetrahedron: 6 edges, each in exactly 2 slots, visited in (lo, hi) order.
        let tris = [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]];
        let weld = [0, 1, 2, 3];
        let e = EdgeGroups::new(&tris, &weld);
        let mut seen = Vec::new();
        e.for_each(|lo, hi, group| {
            assert_eq!(group.len(), 2);
            assert!(slot(group[0]) < slot(group[1]));
            seen.push((lo, hi));
        });
        assert_eq!(seen, vec![(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]);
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
