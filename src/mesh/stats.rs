//! Mesh statistics: counts, bounds, and whether the surface is closed.

use crate::math::Vec3;
use crate::mesh::Mesh;

/// What a user wants to know about a mesh before trusting a fit of it.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshStats {
    /// Number of vertex positions (including any no triangle refers to).
    pub vertices: usize,
    /// Number of triangles kept after validation.
    pub triangles: usize,
    /// Zero-area triangles that validation dropped.
    pub dropped_degenerate: usize,
    /// Closed and edge-manifold: every edge is shared by exactly two triangles.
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
    /// Counts, bounds and closedness, in time linear in the mesh size.
    pub fn stats(&self) -> MeshStats {
        let n = self.positions().len();
        let tris = self.triangles();
        // Directed edges bucketed by source vertex (compressed sparse rows).
        let mut start = vec![0u32; n + 1];
        for t in tris {
            for &a in t {
                start[a as usize + 1] += 1;
            }
        }
        for i in 0..n {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut targets = vec![0u32; tris.len() * 3];
        for &[a, b, c] in tris {
            for (s, d) in [(a, b), (b, c), (c, a)] {
                let slot = &mut fill[s as usize];
                targets[*slot as usize] = d;
                *slot += 1;
            }
        }
        let out = |v: u32| &targets[start[v as usize] as usize..start[v as usize + 1] as usize];
        let (mut boundary, mut nonmanifold, mut misoriented) = (0usize, 0usize, 0usize);
        for a in 0..n as u32 {
            for (k, &b) in out(a).iter().enumerate() {
                let forward = out(a).iter().filter(|&&x| x == b).count();
                let backward = out(b).iter().filter(|&&x| x == a).count();
                // Count each undirected edge once: at its first directed occurrence
                // from the smaller vertex, or from the only side that has it.
                let first_here = out(a)[..k].iter().all(|&x| x != b);
                if !first_here || (backward > 0 && b < a) {
                    continue;
                }
                match forward + backward {
                    1 => boundary += 1,
                    2 if forward == 1 => {}
                    2 => misoriented += 1,
                    _ => nonmanifold += 1,
                }
            }
        }
        let (mut min, mut max) = (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY));
        let mut used = vec![false; n];
        for t in tris {
            for &i in t {
                used[i as usize] = true;
            }
        }
        for (p, _) in self.positions().iter().zip(&used).filter(|(_, u)| **u) {
            min = min.inf(p);
            max = max.sup(p);
        }
        let watertight = boundary == 0 && nonmanifold == 0;
        MeshStats {
            vertices: n,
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
