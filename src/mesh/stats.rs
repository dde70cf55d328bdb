//! Mesh statistics: counts, bounds, and whether the surface is closed.
//!
//! Closedness is judged on the surface, not on the index buffer: vertices at exactly
//! the same position are welded first (see [`crate::mesh::weld_by_position`]), so a
//! sphere split along a UV seam is still watertight.
//!
//! The edges are counted without materialising them: each triangle edge goes into the
//! bucket of its lower welded endpoint as `upper endpoint, direction` packed in one
//! integer (a counting sort), and each bucket — a handful of entries — is sorted and
//! read while it is in cache.

use rayon::prelude::*;

use crate::math::Vec3;
use crate::mesh::topology::weld_map;
use crate::mesh::{Mesh, PAR_MIN_LEN};

/// What a user wants to know about a mesh before trusting a fit of it.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshStats {
    /// Number of vertex positions, as the file wrote them (including any no triangle uses).
    pub vertices: usize,
    /// Number of positions some triangle uses.
    pub referenced_vertices: usize,
    /// Number of distinct positions among the referenced ones (vertices welded by position).
    pub welded_vertices: usize,
    /// Number of triangles kept after validation.
    pub triangles: usize,
    /// Zero-area triangles that validation dropped.
    pub dropped_degenerate: usize,
    /// Closed and edge-manifold: every edge (between welded vertices) is shared by
    /// exactly two triangles.
    pub watertight: bool,
    /// Watertight and every edge is traversed once in each direction (consistent winding).
    pub oriented: bool,
    /// Edges used by exactly one triangle (the rims of holes).
    pub boundary_edges: usize,
    /// Edges used by three or more triangles.
    pub nonmanifold_edges: usize,
    /// Component-wise minimum of the referenced positions.
    pub min: Vec3,
    /// Component-wise maximum of the referenced positions.
    pub max: Vec3,
}

impl Mesh {
    /// Counts, bounds and closedness, in time linear in the mesh size (one hashed pass
    /// welds vertices by position, two passes over the triangles count the edges).
    pub fn stats(&self) -> MeshStats {
        let n = self.positions().len();
        let tris = self.triangles();
        let weld = weld_map(self.positions());
        // Positions are at most u32::MAX, so `hi << 1 | forward` fits a u32 below 2^31.
        let census = match (&weld, n <= 1 << 31) {
            (None, true) => EdgeCensus::of::<u32>(tris, n, |i| i),
            (None, false) => EdgeCensus::of::<u64>(tris, n, |i| i),
            (Some(w), true) => EdgeCensus::of::<u32>(tris, n, |i| w[i as usize]),
            (Some(w), false) => EdgeCensus::of::<u64>(tris, n, |i| w[i as usize]),
        };
        let used = census.used;
        let welded = match &weld {
            None => used.iter().filter(|&&u| u).count(),
            Some(w) => {
                let mut representative = vec![false; n];
                for (i, _) in used.iter().enumerate().filter(|(_, u)| **u) {
                    representative[w[i] as usize] = true;
                }
                representative.iter().filter(|&&r| r).count()
            }
        };
        let (min, max, referenced) = self
            .positions()
            .par_iter()
            .with_min_len(PAR_MIN_LEN)
            .zip(used.par_iter())
            .filter(|(_, u)| **u)
            .map(|(p, _)| (*p, *p, 1usize))
            .reduce(
                || {
                    (
                        Vec3::repeat(f64::INFINITY),
                        Vec3::repeat(f64::NEG_INFINITY),
                        0,
                    )
                },
                |a, b| (a.0.inf(&b.0), a.1.sup(&b.1), a.2 + b.2),
            );
        let watertight = census.boundary == 0 && census.nonmanifold == 0;
        MeshStats {
            vertices: n,
            referenced_vertices: referenced,
            welded_vertices: welded,
            triangles: tris.len(),
            dropped_degenerate: self.dropped_degenerate(),
            watertight,
            oriented: watertight && census.misoriented == 0,
            boundary_edges: census.boundary,
            nonmanifold_edges: census.nonmanifold,
            min,
            max,
        }
    }
}

/// A triangle edge in the bucket of its lower endpoint: the upper endpoint and
/// whether the triangle runs the edge from the lower endpoint to the upper one.
trait EdgeEntry: Copy + Default + Ord {
    fn pack(hi: u32, forward: bool) -> Self;
    /// The upper endpoint (the entry without its direction bit).
    fn hi(self) -> u64;
    fn forward(self) -> bool;
}

impl EdgeEntry for u32 {
    #[inline]
    fn pack(hi: u32, forward: bool) -> u32 {
        (hi << 1) | u32::from(forward)
    }
    #[inline]
    fn hi(self) -> u64 {
        u64::from(self >> 1)
    }
    #[inline]
    fn forward(self) -> bool {
        self & 1 == 1
    }
}

impl EdgeEntry for u64 {
    #[inline]
    fn pack(hi: u32, forward: bool) -> u64 {
        (u64::from(hi) << 1) | u64::from(forward)
    }
    #[inline]
    fn hi(self) -> u64 {
        self >> 1
    }
    #[inline]
    fn forward(self) -> bool {
        self & 1 == 1
    }
}

/// Sorts a bucket: by insertion when it is short (the usual handful of entries, where
/// a general sort's set-up costs more than the sorting).
#[inline]
fn sort_small<E: Ord + Copy>(bucket: &mut [E]) {
    if bucket.len() > 16 {
        bucket.sort_unstable();
        return;
    }
    for i in 1..bucket.len() {
        let x = bucket[i];
        let mut j = i;
        while j > 0 && bucket[j - 1] > x {
            bucket[j] = bucket[j - 1];
            j -= 1;
        }
        bucket[j] = x;
    }
}

/// How the undirected edges between welded vertices are shared.
struct EdgeCensus {
    /// Edges of one triangle.
    boundary: usize,
    /// Edges of three or more triangles.
    nonmanifold: usize,
    /// Edges of two triangles that run them in the same direction.
    misoriented: usize,
    /// Which (unwelded) vertices some triangle uses.
    used: Vec<bool>,
}

impl EdgeCensus {
    /// Counts the edges of `tris`, whose `n` vertex ids are mapped through `weld`
    /// (every id and every welded id below `n`, and `n` small enough for `E`).
    fn of<E: EdgeEntry>(tris: &[[u32; 3]], n: usize, weld: impl Fn(u32) -> u32) -> EdgeCensus {
        let mut used = vec![false; n];
        // end[lo] counts, then (prefix sums) ends, then (filled backwards) starts
        // the bucket of each lower endpoint `lo`.
        let mut end = vec![0u32; n + 1];
        for t in tris {
            let w = t.map(&weld);
            for k in 0..3 {
                used[t[k] as usize] = true;
                end[w[k].min(w[(k + 1) % 3]) as usize] += 1;
            }
        }
        let mut sum = 0u32;
        for e in end.iter_mut() {
            sum += *e;
            *e = sum;
        }
        let mut entries = vec![E::default(); tris.len() * 3];
        for t in tris {
            let w = t.map(&weld);
            for k in 0..3 {
                let (a, b) = (w[k], w[(k + 1) % 3]);
                let at = &mut end[a.min(b) as usize];
                *at -= 1;
                // Forward: the triangle runs the edge from its lower endpoint (`a ≤ b`).
                entries[*at as usize] = E::pack(a.max(b), a <= b);
            }
        }
        let (mut boundary, mut nonmanifold, mut misoriented) = (0, 0, 0);
        let mut start = 0usize;
        for &stop in &end[1..] {
            let bucket = &mut entries[start..stop as usize];
            start = stop as usize;
            sort_small(bucket);
            let mut i = 0;
            while let Some(&first) = bucket.get(i) {
                let mut j = i + 1;
                while bucket.get(j).is_some_and(|e| e.hi() == first.hi()) {
                    j += 1;
                }
                match j - i {
                    1 => boundary += 1,
                    // Consistent winding: the two triangles run the edge in opposite directions.
                    2 => misoriented += usize::from(bucket[i + 1].forward() == first.forward()),
                    _ => nonmanifold += 1,
                }
                i = j;
            }
        }
        EdgeCensus {
            boundary,
            nonmanifold,
            misoriented,
            used,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetra(flip_one: bool) -> Mesh {
        let p = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
        ];
        let mut t = vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]];
        if flip_one {
            t[3] = [0, 2, 3];
        }
        Mesh::new(p, t).unwrap()
    }

    #[test]
    fn closed_tetrahedron_is_watertight_and_oriented() {
        let s = tetra(false).stats();
        assert!(s.watertight && s.oriented);
        assert_eq!((s.boundary_edges, s.nonmanifold_edges), (0, 0));
        assert_eq!(s.min, Vec3::zeros());
        assert_eq!(s.max, Vec3::new(1.0, 1.0, 1.0));
    }

    #[test]
    fn flipped_face_is_closed_but_not_oriented() {
        let s = tetra(true).stats();
        assert!(s.watertight && !s.oriented);
    }

    #[test]
    fn open_and_nonmanifold_edges_are_counted() {
        let p = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, -1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
        ];
        // Three triangles on edge 0-1: non-manifold; everything else is boundary.
        let m = Mesh::new(p, vec![[0, 1, 2], [1, 0, 3], [0, 1, 4]]).unwrap();
        let s = m.stats();
        assert!(!s.watertight);
        assert_eq!(s.nonmanifold_edges, 1);
        assert_eq!(s.boundary_edges, 6);
    }
}
