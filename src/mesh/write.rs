//! Mesh writers: Wavefront OBJ text and binary glTF (GLB), to bytes in memory.
//!
//! Owns [`write_glb`] and [`write_glass_glb`] (a minimal valid GLB: one JSON chunk,
//! built with the `gltf` crate's JSON types, and one BIN chunk holding `f32` positions
//! and `u32` indices, `POSITION` with its `min`/`max`, and the mesh's index of
//! refraction as `KHR_materials_ior` when it has one), and the GLB container itself
//! (`glb_container`). Writing files is the caller's business; nothing here touches the
//! file system. [`write_obj`] (positions at full `f64` round-trip precision) is the OBJ
//! loader's counterpart in [`crate::mesh::obj`], re-exported here.

use ::gltf::json as gj;
use gj::validation::{Checked, USize64};

use crate::mesh::Mesh;

/// The mesh as OBJ text, every `f64` in its shortest round-trip form (the OBJ writer of
/// [`crate::mesh::obj`], here beside the GLB writer).
pub use crate::mesh::obj::write_obj;

const GLB_MAGIC: u32 = 0x4654_6C67; // "glTF"
const CHUNK_JSON: u32 = 0x4E4F_534A; // "JSON"
const CHUNK_BIN: u32 = 0x004E_4942; // "BIN\0"

/// The mesh as a binary glTF 2.0 file: one scene, one node, one triangle primitive.
///
/// Positions are stored as `f32` (the only type glTF allows for `POSITION`), so
/// coordinates keep about 7 significant digits; write OBJ when every digit matters.
/// The accessor's `min`/`max` are the exact bounds of the stored `f32` values. The
/// primitive has a material only when the mesh names an index of refraction
/// (`KHR_materials_ior`, with glTF's default surface otherwise).
///
/// ```
/// use lensfit::mesh::{r#gen, write::write_glb};
/// let glb = write_glb(&r#gen::sphere(1.0, 4, 8).unwrap());
/// assert_eq!(&glb[0..4], b"glTF");
/// assert_eq!(u32::from_le_bytes([glb[8], glb[9], glb[10], glb[11]]) as usize, glb.len());
/// ```
pub fn write_glb(mesh: &Mesh) -> Vec<u8> {
    let material = mesh.ior().map(|ior| gj::Material {
        extensions: Some(gj::extensions::material::Material {
            ior: Some(ior_extension(ior)),
            ..Default::default()
        }),
        ..Default::default()
    });
    glb_of(mesh, material)
}

/// The mesh as a GLB whose one material is clear glass for the glTF transmission
/// viewers: `KHR_materials_transmission` at 1, metallic 0, roughness 0, and the mesh's
/// index of refraction (`KHR_materials_ior`) when it has one. The thickness
/// (`KHR_materials_volume`) is the fit's to write ([`crate::api::gltf`]).
pub fn write_glass_glb(mesh: &Mesh) -> Vec<u8> {
    use gj::extensions::material as ext;
    let material = gj::Material {
        name: Some("lensfit glass".to_string()),
        pbr_metallic_roughness: gj::material::PbrMetallicRoughness {
            metallic_factor: gj::material::StrengthFactor(0.0),
            roughness_factor: gj::material::StrengthFactor(0.0),
            ..Default::default()
        },
        extensions: Some(ext::Material {
            transmission: Some(ext::Transmission {
                transmission_factor: ext::TransmissionFactor(1.0),
                ..Default::default()
            }),
            ior: mesh.ior().map(ior_extension),
            ..Default::default()
        }),
        ..Default::default()
    };
    glb_of(mesh, Some(material))
}

/// `KHR_materials_ior` with the index `ior`.
pub(crate) fn ior_extension(ior: f64) -> gj::extensions::material::Ior {
    gj::extensions::material::Ior {
        ior: gj::extensions::material::IndexOfRefraction(ior as f32),
        ..Default::default()
    }
}

fn glb_of(mesh: &Mesh, material: Option<gj::Material>) -> Vec<u8> {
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

    let mut root = gj::Root {
        asset: gj::Asset {
            generator: Some("lensfit".to_string()),
            ..Default::default()
        },
        ..Default::default()
    };
    let buffer = root.push(gj::Buffer {
        byte_length: USize64::from(bin.len()),
        name: None,
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    let view = |root: &mut gj::Root, offset: usize, length: usize, stride, target| {
        root.push(gj::buffer::View {
            buffer,
            byte_length: USize64::from(length),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: stride,
            name: None,
            target: Some(Checked::Valid(target)),
            extensions: None,
            extras: Default::default(),
        })
    };
    let position_view = view(
        &mut root,
        0,
        position_bytes,
        Some(gj::buffer::Stride(12)),
        gj::buffer::Target::ArrayBuffer,
    );
    let index_view = view(
        &mut root,
        position_bytes,
        index_bytes,
        None,
        gj::buffer::Target::ElementArrayBuffer,
    );
    let accessor =
        |view, count: usize, component, ty, bounds: Option<([f32; 3], [f32; 3])>| gj::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64::from(count),
            component_type: Checked::Valid(gj::accessor::GenericComponentType(component)),
            extensions: None,
            extras: Default::default(),
            type_: Checked::Valid(ty),
            min: bounds.map(|(lo, _)| gj::Value::from(lo.to_vec())),
            max: bounds.map(|(_, hi)| gj::Value::from(hi.to_vec())),
            name: None,
            normalized: false,
            sparse: None,
        };
    let position = root.push(accessor(
        position_view,
        positions.len(),
        gj::accessor::ComponentType::F32,
        gj::accessor::Type::Vec3,
        Some((min, max)),
    ));
    let indices = root.push(accessor(
        index_view,
        mesh.triangles().len() * 3,
        gj::accessor::ComponentType::U32,
        gj::accessor::Type::Scalar,
        None,
    ));
    let material = material.map(|m| {
        let used: Vec<String> = m
            .extensions
            .iter()
            .flat_map(|e| {
                let mut names = Vec::new();
                if e.transmission.is_some() {
                    names.push("KHR_materials_transmission".to_string());
                }
                if e.ior.is_some() {
                    names.push("KHR_materials_ior".to_string());
                }
                names
            })
            .collect();
        root.extensions_used.extend(used);
        root.push(m)
    });
    let primitive = gj::mesh::Primitive {
        attributes: [(Checked::Valid(gj::mesh::Semantic::Positions), position)].into(),
        extensions: None,
        extras: Default::default(),
        indices: Some(indices),
        material,
        mode: Checked::Valid(gj::mesh::Mode::Triangles),
        targets: None,
    };
    let gl_mesh = root.push(gj::Mesh {
        extensions: None,
        extras: Default::default(),
        name: None,
        primitives: vec![primitive],
        weights: None,
    });
    let node = root.push(gj::Node {
        mesh: Some(gl_mesh),
        ..Default::default()
    });
    let scene = root.push(gj::Scene {
        extensions: None,
        extras: Default::default(),
        name: None,
        nodes: vec![node],
    });
    root.scene = Some(scene);
    // Every value above is finite (f32 positions of a validated mesh), which is all
    // the serialiser can refuse.
    let json = root.to_vec().unwrap_or_default();
    glb_container(&json, Some(&bin))
}

/// A GLB container: the JSON chunk padded with spaces and the optional BIN chunk padded
/// with zeros to four bytes, as the specification requires.
pub(crate) fn glb_container(json: &[u8], bin: Option<&[u8]>) -> Vec<u8> {
    let pad = |n: usize| (4 - n % 4) % 4;
    let json_len = json.len() + pad(json.len());
    let bin_len = bin.map(|b| b.len() + pad(b.len()));
    let total = 12 + 8 + json_len + bin_len.map_or(0, |n| 8 + n);
    let mut out = Vec::with_capacity(total);
    for word in [GLB_MAGIC, 2, total as u32, json_len as u32, CHUNK_JSON] {
        out.extend_from_slice(&word.to_le_bytes());
    }
    out.extend_from_slice(json);
    out.resize(out.len() + pad(json.len()), b' ');
    if let (Some(bin), Some(bin_len)) = (bin, bin_len) {
        for word in [bin_len as u32, CHUNK_BIN] {
            out.extend_from_slice(&word.to_le_bytes());
        }
        out.extend_from_slice(bin);
        out.resize(out.len() + pad(bin.len()), 0);
    }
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
