//! Mesh statistics: counts, bounds, and whether the surface is closed.
//!
//! Closedness is judged on the surface, not on the index buffer: vertices at exactly
//! the same position are welded first (see [`crate::mesh::weld_by_position`]), so a
//! sphere split along a UV seam is still watertight.

use rayon::prelude::*;

use crate::math::Vec3;
use crate::mesh::topology::{EdgeGroups, slot, weld_by_position};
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
    /// Counts, bounds and closedness, in time linear in the mesh size (plus the
    /// parallel sort that welds vertices by position).
    pub fn stats(&self) -> MeshStats {
        let n = self.positions().len();
        let tris = self.triangles();
        let weld = weld_by_position(self);
        let edges = EdgeGroups::new(tris, &weld);
        let (mut boundary, mut nonmanifold, mut misoriented) = (0usize, 0usize, 0usize);
        edges.for_each(|lo, _, group| match group {
            [_] => boundary += 1,
            [s, t] => {
                // Consistent winding: the two triangles run the edge in opposite directions.
                let forward = |e: u64| {
                    let s = slot(e);
                    weld[tris[s / 3][s % 3] as usize] == lo
                };
                if forward(*s) == forward(*t) {
                    misoriented += 1;
                }
            }
            _ => nonmanifold += 1,
        });
        let mut used = vec![false; n];
        for t in tris {
            for &i in t {
                used[i as usize] = true;
            }
        }
        let mut representative = vec![false; n];
        for (i, _) in used.iter().enumerate().filter(|(_, u)| **u) {
            representative[weld[i] as usize] = true;
        }
        let welded = representative.iter().filter(|&&r| r).count();
        let (min, max, referenced) = self
            .positions()
            .par_iter()
            .with_min_len(PAR_MIN_LEN)
            .zip(used.par_iter())
            .enumerate()
            .filter(|(_, (_, u))| **u)
            .map(|(_, (p, _))| (*p, *p, 1usize))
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
        let watertight = boundary == 0 && nonmanifold == 0;
        MeshStats {
            vertices: n,
            referenced_vertices: referenced,
            welded_vertices: welded,
            triangles: tris.len(),
            dropped_degenerate: self.dropped_degenerate(),
            watertight,
            oriented: watertight && misoriented == 0,
            boundary_edges: boundary,
            nonmanifold_edges: nonmanifold,
            min,
            max,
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
