//! Wavefront OBJ through `tobj` (with `f64` positions): every object merged, n-gons
//! triangulated, material libraries ignored (a missing or present MTL never matters
//! to the geometry, and uploaded OBJ must not open files).

use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::Mesh;

/// Parses OBJ text into one merged mesh.
pub fn load_bytes(bytes: &[u8]) -> Result<Mesh> {
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
    };
    let mut reader = std::io::BufReader::new(bytes);
    let (models, _materials) = tobj::load_obj_buf(&mut reader, &options, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .map_err(|e| Error::Parse {
        format: "OBJ",
        message: e.to_string(),
    })?;

    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    let mut normals: Vec<Vec3> = Vec::new();
    let mut normals_complete = true;
    for model in &models {
        let m = &model.mesh;
        let base = u32::try_from(positions.len()).map_err(|_| Error::TooLarge {
            what: "vertices",
            got: positions.len() as u64,
            limit: u64::from(u32::MAX),
        })?;
        let count = m.positions.len() / 3;
        positions.extend(
            m.positions
                .chunks_exact(3)
                .map(|c| Vec3::new(c[0], c[1], c[2])),
        );
        // tobj indexes normals separately from positions; a vertex's shading normal is the
        // mean of the normals its corners name (a vertex split only by UVs keeps its normal).
        if !m.normals.is_empty() && m.normal_indices.len() == m.indices.len() {
            let mut per_vertex = vec![Vec3::zeros(); count];
            for (&vi, &ni) in m.indices.iter().zip(&m.normal_indices) {
                let ni = ni as usize * 3;
                if let (Some(slot), Some(n)) =
                    (per_vertex.get_mut(vi as usize), m.normals.get(ni..ni + 3))
                {
                    *slot += Vec3::new(n[0], n[1], n[2]);
                }
            }
            normals.extend(per_vertex);
        } else if m.normals.len() == m.positions.len() {
            normals.extend(
                m.normals
                    .chunks_exact(3)
                    .map(|c| Vec3::new(c[0], c[1], c[2])),
            );
        } else {
            normals_complete = false;
        }
        for tri in m.indices.chunks_exact(3) {
            let mut t = [0u32; 3];
            for (slot, &i) in t.iter_mut().zip(tri) {
                *slot = base.checked_add(i).ok_or(Error::TooLarge {
                    what: "vertex index",
                    got: u64::from(base) + u64::from(i),
                    limit: u64::from(u32::MAX),
                })?;
            }
            triangles.push(t);
        }
    }
    let mesh = Mesh::new(positions, triangles)?;
    Ok(if normals_complete && !normals.is_empty() {
        mesh.with_normals(normals)
    } else {
        mesh
    })
}
