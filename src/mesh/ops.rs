//! Whole-mesh operations: bounds and scale, linear transforms, merging.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::math::{Mat3, Vec3};
use crate::mesh::{Mesh, PAR_MIN_LEN};

impl Mesh {
    /// The axis-aligned bounding box `(min, max)` of the positions triangles use.
    ///
    /// ```
    /// use lensfit::mesh::Mesh;
    /// use lensfit::math::Vec3;
    /// let m = Mesh::new(
    ///     vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(3.0, 0.0, 0.0), Vec3::new(0.0, 4.0, 0.0),
    ///          Vec3::new(100.0, 100.0, 100.0)], // used by no triangle
    ///     vec![[0, 1, 2]],
    /// ).unwrap();
    /// assert_eq!(m.bounds(), (Vec3::zeros(), Vec3::new(3.0, 4.0, 0.0)));
    /// assert_eq!(m.scale(), 5.0);
    /// ```
    pub fn bounds(&self) -> (Vec3, Vec3) {
        let p = self.positions();
        self.triangles()
            .par_iter()
            .with_min_len(PAR_MIN_LEN)
            .fold(
                || (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY)),
                |(lo, hi), t| {
                    t.iter().fold((lo, hi), |(lo, hi), &i| {
                        let q = &p[i as usize];
                        (lo.inf(q), hi.sup(q))
                    })
                },
            )
            .reduce(
                || (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY)),
                |a, b| (a.0.inf(&b.0), a.1.sup(&b.1)),
            )
    }

    /// The length of the bounding box's diagonal: the mesh's size, for scale-relative tolerances.
    pub fn scale(&self) -> f64 {
        let (lo, hi) = self.bounds();
        (hi - lo).norm()
    }

    /// The mesh mapped by `p ↦ scale · (linear · p) + translation`. `linear` is
    /// normally a rotation; any invertible matrix works. File normals follow (by the
    /// inverse transpose); a mirroring map (negative determinant) reverses the
    /// winding so that outward stays outward. The result is validated again, so a
    /// map that collapses the mesh is [`Error::NoTriangles`] and one that overflows
    /// is [`Error::NonFiniteVertex`]; a `scale` that is not finite is [`Error::InvalidParameter`].
    ///
    /// ```
    /// use lensfit::mesh::Mesh;
    /// use lensfit::math::{Mat3, Vec3};
    /// let m = Mesh::new(
    ///     vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)],
    ///     vec![[0, 1, 2]],
    /// ).unwrap();
    /// let moved = m.transformed(&Mat3::identity(), &Vec3::new(0.0, 0.0, 5.0), 2.0).unwrap();
    /// assert_eq!(moved.positions()[1], Vec3::new(2.0, 0.0, 5.0));
    /// ```
    pub fn transformed(&self, linear: &Mat3, translation: &Vec3, scale: f64) -> Result<Mesh> {
        if !scale.is_finite() {
            return Err(Error::invalid("scale", format!("{scale} is not finite")));
        }
        let m = linear * scale;
        let det = m.determinant();
        let positions: Vec<Vec3> = self
            .positions()
            .par_iter()
            .with_min_len(PAR_MIN_LEN)
            .map(|p| m * p + translation)
            .collect();
        let flip = det < 0.0;
        let triangles: Vec<[u32; 3]> = self
            .triangles()
            .iter()
            .map(|&[a, b, c]| if flip { [a, c, b] } else { [a, b, c] })
            .collect();
        // Inverse transpose up to a positive factor.
        let (c0, c1, c2) = (m.column(0), m.column(1), m.column(2));
        let normal_map =
            Mat3::from_columns(&[c1.cross(&c2), c2.cross(&c0), c0.cross(&c1)]) * det.signum();
        let map_normal = |n: &Vec3| normal_map * n;
        let corner_normals = self.corner_normals().map(|cs| {
            cs.par_iter()
                .map(|c| {
                    let [a, b, d] = c.each_ref().map(map_normal);
                    if flip { [a, d, b] } else { [a, b, d] }
                })
                .collect()
        });
        let mut mesh = Mesh::build(positions, triangles, corner_normals)?;
        if let Some(ns) = self.normals() {
            mesh = mesh.with_normals(ns.par_iter().map(map_normal).collect());
        }
        mesh.dropped_degenerate += self.dropped_degenerate;
        Ok(mesh.with_ior(self.ior))
    }

    /// Several meshes as one (several glass solids in one scene): positions and
    /// triangles concatenated in order, triangle indices offset. File normals are kept
    /// when every part has them (per vertex when all parts have them per vertex,
    /// otherwise per corner); the index of refraction is the first part's that has one.
    ///
    /// Errors: [`Error::EmptyMesh`] for no parts, [`Error::TooLarge`] past `u32::MAX` vertices.
    ///
    /// ```
    /// use lensfit::mesh::Mesh;
    /// use lensfit::math::{Mat3, Vec3};
    /// let a = Mesh::new(
    ///     vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)],
    ///     vec![[0, 1, 2]],
    /// ).unwrap();
    /// let b = a.transformed(&Mat3::identity(), &Vec3::new(5.0, 0.0, 0.0), 1.0).unwrap();
    /// let both = Mesh::merge(&[a, b]).unwrap();
    /// assert_eq!(both.triangles(), &[[0, 1, 2], [3, 4, 5]]);
    /// ```
    pub fn merge(parts: &[Mesh]) -> Result<Mesh> {
        if parts.is_empty() {
            return Err(Error::EmptyMesh);
        }
        let total: usize = parts.iter().map(|m| m.positions.len()).sum();
        if u32::try_from(total).is_err() {
            return Err(Error::TooLarge {
                what: "vertices",
                got: total as u64,
                limit: u64::from(u32::MAX),
            });
        }
        let mut positions = Vec::with_capacity(total);
        let mut triangles = Vec::with_capacity(parts.iter().map(|m| m.triangles.len()).sum());
        for m in parts {
            let base = positions.len() as u32;
            positions.extend_from_slice(&m.positions);
            triangles.extend(m.triangles.iter().map(|t| t.map(|i| i + base)));
        }
        let all_vertex = parts.iter().all(|m| m.normals.is_some());
        let all_some = parts
            .iter()
            .all(|m| m.normals.is_some() || m.corner_normals.is_some());
        let mut mesh = if all_some && !all_vertex {
            let corners = parts
                .iter()
                .flat_map(|m| {
                    let per_corner: Vec<[Vec3; 3]> = match (&m.normals, &m.corner_normals) {
                        (Some(n), _) => m
                            .triangles
                            .iter()
                            .map(|t| t.map(|i| n[i as usize]))
                            .collect(),
                        (None, Some(c)) => c.clone(),
                        (None, None) => Vec::new(),
                    };
                    per_corner
                })
                .collect();
            Mesh::build(positions, triangles, Some(corners))?
        } else {
            Mesh::build(positions, triangles, None)?
        };
        if all_vertex {
            let normals = parts
                .iter()
                .flat_map(|m| m.normals.iter().flatten().copied())
                .collect();
            mesh = mesh.with_normals(normals);
        }
        mesh.dropped_degenerate = parts.iter().map(|m| m.dropped_degenerate).sum();
        Ok(mesh.with_ior(parts.iter().find_map(|m| m.ior)))
    }
}
