//! Triangle meshes: the validated [`Mesh`] every later stage takes, and the loaders.
//!
//! Owns: parsing OBJ ([`obj`]), glTF 2.0 and PLY into `f64` positions and `u32`
//! triangles; validation (non-finite coordinates, out-of-range indices, empty
//! meshes and meshes without triangles are typed errors; zero-area triangles are
//! counted and dropped); statistics. Loaders take bytes; [`load_path`] is the only
//! place that touches the file system.
//!
//! Contact points: [`crate::fit`] reads [`Mesh::positions`] and [`Mesh::triangles`];
//! the renderer also reads [`Mesh::normals`].

pub mod r#gen;
pub mod obj;
pub mod stats;
pub mod write;

pub use stats::MeshStats;

use std::path::Path;

use crate::error::{Error, Result};
use crate::math::Vec3;

/// A validated triangle mesh: finite `f64` positions, in-range `u32` triangles,
/// no zero-area triangles.
///
/// ```
/// use lensfit::mesh::Mesh;
/// use lensfit::math::Vec3;
/// let m = Mesh::new(
///     vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)],
///     vec![[0, 1, 2], [0, 0, 1]],
/// ).unwrap();
/// assert_eq!(m.triangles().len(), 1);
/// assert_eq!(m.dropped_degenerate(), 1);
/// ```
#[derive(Clone, Debug)]
pub struct Mesh {
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    normals: Option<Vec<Vec3>>,
    ior: Option<f64>,
    dropped_degenerate: usize,
}

impl Mesh {
    /// Validates positions and triangles into a mesh.
    ///
    /// Errors: [`Error::EmptyMesh`] without vertices, [`Error::NonFiniteVertex`],
    /// [`Error::IndexOutOfRange`], [`Error::NoTriangles`] when no triangle is given
    /// or none has a non-zero area. Zero-area triangles (repeated indices or exactly
    /// collinear corners) are dropped and counted in [`Mesh::dropped_degenerate`].
    pub fn new(positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> Result<Mesh> {
        if positions.is_empty() {
            return Err(Error::EmptyMesh);
        }
        for (index, p) in positions.iter().enumerate() {
            if let Some(&value) = p.iter().find(|c| !c.is_finite()) {
                return Err(Error::NonFiniteVertex { index, value });
            }
        }
        if triangles.is_empty() {
            return Err(Error::NoTriangles(""));
        }
        let count = positions.len();
        let mut kept = Vec::with_capacity(triangles.len());
        let mut dropped = 0usize;
        for (t, tri) in triangles.iter().enumerate() {
            for &i in tri {
                if i as usize >= count {
                    return Err(Error::IndexOutOfRange {
                        triangle: t,
                        index: u64::from(i),
                        count,
                    });
                }
            }
            if is_degenerate(&positions, *tri) {
                dropped += 1;
            } else {
                kept.push(*tri);
            }
        }
        if kept.is_empty() {
            return Err(Error::NoTriangles(" with a non-zero area"));
        }
        Ok(Mesh {
            positions,
            triangles: kept,
            normals: None,
            ior: None,
            dropped_degenerate: dropped,
        })
    }

    /// Attaches per-vertex shading normals (one per position, as read from a file).
    /// Normals that are not finite or have zero length make the whole set be ignored,
    /// since a partial set cannot be trusted.
    pub fn with_normals(mut self, normals: Vec<Vec3>) -> Mesh {
        let ok = normals.len() == self.positions.len()
            && normals
                .iter()
                .all(|n| n.iter().all(|c| c.is_finite()) && n.norm_squared() > 0.0);
        self.normals = ok.then(|| normals.into_iter().map(|n| n.normalize()).collect());
        self
    }

    /// Sets the default index of refraction read from the file's material.
    pub fn with_ior(mut self, ior: Option<f64>) -> Mesh {
        self.ior = ior.filter(|v| v.is_finite() && *v > 0.0);
        self
    }

    /// Vertex positions.
    pub fn positions(&self) -> &[Vec3] {
        &self.positions
    }

    /// Triangles, each three indices into [`Mesh::positions`], all in range, none degenerate.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Per-vertex normals from the file, if it had a complete, usable set.
    pub fn normals(&self) -> Option<&[Vec3]> {
        self.normals.as_deref()
    }

    /// The index of refraction named by the file's material (`KHR_materials_ior`), if any.
    pub fn ior(&self) -> Option<f64> {
        self.ior
    }

    /// How many zero-area triangles validation dropped.
    pub fn dropped_degenerate(&self) -> usize {
        self.dropped_degenerate
    }

    /// The three corners of triangle `t`.
    ///
    /// # Panics
    /// If `t` is out of range (indices inside a validated mesh never are).
    pub fn corners(&self, t: usize) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[t];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }
}

/// A triangle is degenerate when two indices coincide or its corners are collinear to
/// the last bit (`|e1 × e2|` vanishes relative to `|e1|·|e2|`).
fn is_degenerate(positions: &[Vec3], [a, b, c]: [u32; 3]) -> bool {
    if a == b || b == c || a == c {
        return true;
    }
    let (pa, pb, pc) = (
        positions[a as usize],
        positions[b as usize],
        positions[c as usize],
    );
    let (e1, e2) = (pb - pa, pc - pa);
    let cross = e1.cross(&e2).norm();
    cross <= f64::EPSILON * e1.norm() * e2.norm()
}

/// A mesh file format lensfit reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// Wavefront OBJ text.
    Obj,
}

impl Format {
    /// The format named by a file extension (case-insensitive), if lensfit reads it.
    pub fn from_extension(ext: &str) -> Option<Format> {
        match ext.to_ascii_lowercase().as_str() {
            "obj" => Some(Format::Obj),
            _ => None,
        }
    }
}

/// Parses a mesh from bytes in the given format. Never touches the file system:
/// OBJ material libraries and external glTF buffers are refused or ignored.
pub fn load_bytes(bytes: &[u8], format: Format) -> Result<Mesh> {
    match format {
        Format::Obj => obj::load_bytes(bytes),
    }
}

/// Loads a mesh file, choosing the format by extension.
pub fn load_path(path: &Path) -> Result<Mesh> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    let format = Format::from_extension(ext).ok_or_else(|| {
        Error::UnsupportedFormat(format!(
            "{}: unknown mesh extension {ext:?}",
            path.display()
        ))
    })?;
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    load_bytes(&bytes, format)
}
