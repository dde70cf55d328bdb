//! Mesh writers: Wavefront OBJ text and binary glTF (GLB), to bytes in memory.
//!
//! Owns [`write_glb`] (a minimal valid GLB written by hand: one JSON chunk and one BIN chunk holding
//! `f32` positions and `u32` indices, `POSITION` with its `min`/`max`, and the mesh's
//! index of refraction as `KHR_materials_ior` when it has one). Writing files is the
//! caller's business; nothing here touches the file system. [`write_obj`] (positions
//! at full `f64` round-trip precision) is the OBJ loader's counterpart in
//! [`crate::mesh::obj`], re-exported here.

use crate::mesh::Mesh;

/// The mesh as OBJ text, every `f64` in its shortest round-trip form (the OBJ writer of
/// [`crate::mesh::obj`], here beside the GLB writer).
pub use crate::mesh::obj::write_obj;

const GLB_MAGIC: u32 = 0x4654_6C67; // "glTF"
const CHUNK_JSON: u32 = 0x4E4F_534A; // "JSON"
const CHUNK_BIN: u32 = 0x004E_4942; // "BIN\0"
const FLOAT: u32 = 5126;
const UNSIGNED_INT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;

/// The mesh as a binary glTF 2.0 file: one scene, one node, one triangle primitive.
///
/// Positions are stored as `f32` (the only type glTF allows for `POSITION`), so
/// coordinates keep about 7 significant digits; write OBJ when every digit matters.
/// The accessor's `min`/`max` are the exact bounds of the stored `f32` values.
///
/// ```
/// use lensfit::mesh::{r#gen, write::write_glb};
/// let glb = write_glb(&r#gen::sphere(1.0, 4, 8).unwrap());
/// assert_eq!(&glb[0..4], b"glTF");
/// assert_eq!(u32::from_le_bytes([glb[8], glb[9], glb[10], glb[11]]) as usize, glb.len());
/// ```
pub fn write_glb(mesh: &Mesh) -> Vec<u8> {
    let positions: Vec<[f32; 3]> = mesh
        .positions()
        .iter()
        .map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect();
    let (mut min, mut max) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in &positions {
        for k in 0..3 {
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    let mut bin = Vec::with_capacity(positions.len() * 12 + mesh.triangles().len() * 12);
    for p in &positions {
        for c in p {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    let position_bytes = bin.len();
    for t in mesh.triangles() {
        for i in t {
            bin.extend_from_slice(&i.to_le_bytes());
        }
    }
    let index_bytes = bin.len() - position_bytes;
    let list = |v: [f32; 3]| format!("[{},{},{}]", v[0], v[1], v[2]);
    let (material, materials) = match mesh.ior() {
        Some(ior) => (
            ",\"material\":0".to_string(),
            format!(
                ",\"materials\":[{{\"extensions\":{{\"KHR_materials_ior\":{{\"ior\":{ior}}}}}}}],\
                 \"extensionsUsed\":[\"KHR_materials_ior\"]"
            ),
        ),
        None => (String::new(), String::new()),
    };
    let json = format!(
        "{{\"asset\":{{\"version\":\"2.0\",\"generator\":\"lensfit\"}},\
         \"scene\":0,\"scenes\":[{{\"nodes\":[0]}}],\"nodes\":[{{\"mesh\":0}}],\
         \"meshes\":[{{\"primitives\":[{{\"attributes\":{{\"POSITION\":0}},\"indices\":1,\"mode\":4{material}}}]}}],\
         \"buffers\":[{{\"byteLength\":{total}}}],\
         \"bufferViews\":[\
         {{\"buffer\":0,\"byteOffset\":0,\"byteLength\":{position_bytes},\"byteStride\":12,\"target\":{ARRAY_BUFFER}}},\
         {{\"buffer\":0,\"byteOffset\":{position_bytes},\"byteLength\":{index_bytes},\"target\":{ELEMENT_ARRAY_BUFFER}}}],\
         \"accessors\":[\
         {{\"bufferView\":0,\"componentType\":{FLOAT},\"count\":{vertices},\"type\":\"VEC3\",\"min\":{min},\"max\":{max}}},\
         {{\"bufferView\":1,\"componentType\":{UNSIGNED_INT},\"count\":{indices},\"type\":\"SCALAR\"}}]\
         {materials}}}",
        total = bin.len(),
        vertices = positions.len(),
        indices = mesh.triangles().len() * 3,
        min = list(min),
        max = list(max),
    );
    let mut json = json.into_bytes();
    while json.len() % 4 != 0 {
        json.push(b' ');
    }
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    for word in [GLB_MAGIC, 2, total as u32, json.len() as u32, CHUNK_JSON] {
        out.extend_from_slice(&word.to_le_bytes());
    }
    out.extend_from_slice(&json);
    for word in [bin.len() as u32, CHUNK_BIN] {
        out.extend_from_slice(&word.to_le_bytes());
    }
    out.extend_from_slice(&bin);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{Format, r#gen as generator, load_bytes};

    #[test]
    fn obj_round_trips_every_bit() {
        let mut m = generator::lens(
            &generator::LensSpec {
                rho1: 0.37,
                rho2: -0.11,
                thickness: 0.7,
                aperture: 1.3,
            },
            5,
            9,
        )
        .unwrap();
        // Offsets where f32 text would lose digits.
        let shifted: Vec<_> = m
            .positions()
            .iter()
            .map(|p| p * 1e-3 + crate::math::Vec3::new(1e6, -2e5, 3.0))
            .collect();
        m = Mesh::new(shifted, m.triangles().to_vec()).unwrap();
        let back = load_bytes(write_obj(&m).as_bytes(), Format::Obj).unwrap();
        // The loader may renumber vertices; the triangles' corners must match bit for bit.
        assert_eq!(back.triangles().len(), m.triangles().len());
        for t in 0..m.triangles().len() {
            assert_eq!(back.corners(t), m.corners(t), "triangle {t}");
        }
    }

    /// The GLB is checked by an independent reader: the `gltf` crate's validator and
    /// accessor readers.
    #[test]
    fn glb_is_valid_for_an_independent_reader() {
        let m = generator::sphere(2.5, 6, 8).unwrap().with_ior(Some(1.61));
        let bytes = write_glb(&m);
        let (doc, buffers, _) = gltf::import_slice(&bytes).unwrap();
        let mesh = doc.meshes().next().unwrap();
        let prim = mesh.primitives().next().unwrap();
        let reader = prim.reader(|b| Some(&buffers[b.index()]));
        let pos: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
        let idx: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
        assert_eq!(pos.len(), m.positions().len());
        for (p, q) in pos.iter().zip(m.positions()) {
            for k in 0..3 {
                assert_eq!(p[k], q[k] as f32);
            }
        }
        let flat: Vec<u32> = m.triangles().iter().flatten().copied().collect();
        assert_eq!(idx, flat);
        let bb = prim.bounding_box();
        assert_eq!(bb.min, [-2.5, -2.5, -2.5]);
        assert_eq!(bb.max, [2.5, 2.5, 2.5]);
        assert_eq!(prim.material().ior(), Some(1.61_f32));
    }
}
