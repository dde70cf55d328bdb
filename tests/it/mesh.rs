//! Mesh loading, validation, statistics, normals and topology, checked against the
//! counts trimesh/libigl measured on the shared meshes (`meshes/LICENSES.md`), an
//! independent OBJ parser (`tobj`), analytic constructions, and property tests.

use std::path::PathBuf;
use std::sync::OnceLock;

use lensfit::Error;
use lensfit::math::{Mat3, Vec3};
use lensfit::mesh::{
    Format, LoadLimits, Mesh, NormalMode, NormalOptions, NormalWeighting, adjacency, components,
    load_bytes, load_bytes_with, load_path, shading_normals, triangle_areas, triangle_normals,
    write_obj,
};
use proptest::prelude::*;

use crate::common;

fn mesh_file(rel: &str) -> Option<PathBuf> {
    common::shared_file(&format!("meshes/{rel}"))
}

fn load_shared(rel: &str) -> Option<Mesh> {
    let path = mesh_file(rel)?;
    Some(load_path(&path).unwrap_or_else(|e| panic!("{rel}: {e}")))
}

fn obj(text: &str) -> lensfit::Result<Mesh> {
    load_bytes(text.as_bytes(), Format::Obj)
}

/// Signed volume enclosed by a closed mesh (positive when wound outward), with
/// coordinates taken from a vertex of the mesh so that offsets do not cancel digits.
fn signed_volume(m: &Mesh) -> f64 {
    let o = m.corners(0)[0];
    (0..m.triangles().len())
        .map(|t| {
            let [a, b, c] = m.corners(t).map(|p| p - o);
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum()
}

fn angle_deg(a: &Vec3, b: &Vec3) -> f64 {
    a.angle(b).to_degrees()
}

// --- the shared meshes ---------------------------------------------------------------------------

#[test]
fn bunny_counts_match_trimesh_and_libigl() {
    let Some(m) = load_shared("stanford-bunny.obj") else {
        return;
    };
    let s = m.stats();
    // libigl keeps the 35,947 `v` lines as written; trimesh keeps the 34,834 referenced.
    assert_eq!(s.vertices, 35_947);
    assert_eq!(s.referenced_vertices, 34_834);
    assert_eq!(s.triangles + s.dropped_degenerate, 69_451);
    assert_eq!(s.dropped_degenerate, 0);
    // 5 holes, 223 boundary edges: not watertight.
    assert_eq!(s.boundary_edges, 223);
    assert!(!s.watertight);
}

#[test]
fn teapot_is_open_and_has_four_pieces_after_welding() {
    let Some(m) = load_shared("teapot.obj") else {
        return;
    };
    let s = m.stats();
    assert_eq!(s.vertices, 3_644);
    assert_eq!(s.triangles + s.dropped_degenerate, 6_320);
    assert_eq!(s.boundary_edges, 160);
    assert!(!s.watertight);
    // 19 pieces as written; coincident vertices welded by position leave 4.
    assert_eq!(components(&m).len(), 4);
}

#[test]
fn suzanne_quads_triangulate_and_her_normals_are_kept() {
    let Some(m) = load_shared("suzanne.obj") else {
        return;
    };
    let s = m.stats();
    assert_eq!(s.vertices, 507);
    assert_eq!(s.triangles + s.dropped_degenerate, 968);
    assert!(!s.watertight);
    assert_eq!(s.nonmanifold_edges, 1, "{s:?}");
    // lensfit joins triangles across every shared edge: 3 components. trimesh joins
    // only across edges with exactly two faces, which leaves the duplicated face on its
    // own: 4. Both, from the same adjacency:
    assert_eq!(components(&m).len(), 3);
    let adj = adjacency(&m);
    let mut label: Vec<usize> = (0..adj.len()).collect();
    fn root(label: &mut [usize], mut x: usize) -> usize {
        while label[x] != x {
            x = label[x];
        }
        x
    }
    for t in 0..adj.len() {
        for k in 0..3 {
            if let [u] = adj.edge_neighbors(t, k) {
                let (a, b) = (root(&mut label, t), root(&mut label, *u as usize));
                label[a.max(b)] = a.min(b);
            }
        }
    }
    let trimesh_like = (0..adj.len()).filter(|&t| root(&mut label, t) == t).count();
    assert_eq!(trimesh_like, 4);
    // `f a//a`: one normal per vertex, consistent, so per-vertex normals.
    assert_eq!(m.normals().map(<[_]>::len), Some(507));
    assert!(m.corner_normals().is_none());
}

#[test]
fn spot_is_watertight_genus_zero_as_written() {
    let Some(m) = load_shared("spot.obj") else {
        return;
    };
    let s = m.stats();
    // The OBJ's 2,930 `v` lines are the welded vertices trimesh finds after merging UV seams.
    assert_eq!(s.vertices, 2_930);
    assert_eq!(s.welded_vertices, 2_930);
    assert_eq!(s.triangles, 5_856);
    assert!(s.watertight && s.oriented);
    // Euler characteristic V − E + F = 2 for genus 0 (E = 3F/2 on a closed manifold).
    assert_eq!(
        s.vertices as i64 - (3 * s.triangles / 2) as i64 + s.triangles as i64,
        2
    );
    assert_eq!(components(&m).len(), 1);
    assert!(signed_volume(&m) > 0.0);
}

#[test]
fn ogre_drops_its_zero_area_faces() {
    let Some(m) = load_shared("ogre.obj") else {
        return;
    };
    let s = m.stats();
    assert_eq!(s.vertices, 62_194);
    assert_eq!(s.dropped_degenerate, 4);
    assert_eq!(s.triangles, 124_008 - 4);
    // trimesh counts 200 boundary edges with the 4 zero-area faces kept; dropping them
    // opens the 3 edges each of them closed (200 + 12, checked by hand with and without).
    assert_eq!(s.boundary_edges, 212);
    assert_eq!(components(&m).len(), 44);
}

#[test]
fn nefertiti_and_igea_are_closed_manifolds() {
    for (file, vertices) in [("nefertiti.obj", 49_971), ("igea.ply", 134_345)] {
        let Some(m) = load_shared(file) else {
            return;
        };
        let s = m.stats();
        assert_eq!(s.vertices, vertices, "{file}");
        assert!(s.watertight, "{file}: {s:?}");
        // Closed genus-0 manifold: F = 2V − 4 for the vertices in use.
        assert_eq!(s.triangles, 2 * s.referenced_vertices - 4, "{file}");
        assert_eq!(components(&m).len(), 1, "{file}");
    }
}

#[test]
fn igea_tristrips_keep_one_orientation() {
    // trimesh loads igea's binary tristrips as an empty mesh; the strips alternate
    // winding, and reading them right gives a consistently oriented closed surface.
    let Some(m) = load_shared("igea.ply") else {
        return;
    };
    let s = m.stats();
    assert!(s.triangles > 250_000);
    assert!(s.oriented, "{s:?}");
    assert!(signed_volume(&m).abs() > 0.0);
}

#[test]
fn glass_teapot_is_double_walled_and_closed() {
    // Euler: F = 2V + 4(g − 1) on a closed triangulated surface of genus g.
    for (file, vertices, faces, genus) in [
        ("glass-teapot-body.ply", 39_086usize, 78_176usize, 2i64),
        ("glass-teapot-lid.ply", 23_938, 47_872, 0),
    ] {
        let Some(m) = load_shared(file) else {
            return;
        };
        let s = m.stats();
        assert_eq!(s.vertices, vertices, "{file}");
        assert_eq!(s.triangles + s.dropped_degenerate, faces, "{file}");
        assert!(s.watertight && s.oriented, "{file}: {s:?}");
        assert_eq!(
            s.triangles as i64,
            2 * s.welded_vertices as i64 + 4 * (genus - 1),
            "{file}"
        );
        assert_eq!(m.normals().map(<[_]>::len), Some(vertices), "{file}");
    }
}

#[test]
fn gltf_samples_load_with_their_index_of_refraction() {
    // (file, default index): TransmissionRoughnessTest's first transmissive material is
    // Mat_IOR_1.0; the others declare no KHR_materials_ior, so glTF's 1.5 applies.
    for (file, ior) in [
        (
            "gltf/TransmissionRoughnessTest/TransmissionRoughnessTest.glb",
            1.0,
        ),
        ("gltf/AttenuationTest/AttenuationTest.glb", 1.5),
        ("gltf/GlassVaseFlowers/GlassVaseFlowers.glb", 1.5),
        ("gltf/TransmissionTest/glTF/TransmissionTest.gltf", 1.5),
    ] {
        let Some(m) = load_shared(file) else {
            return;
        };
        assert!(m.triangles().len() > 100, "{file}");
        assert_eq!(m.ior(), Some(ior), "{file}");
        let (lo, hi) = m.bounds();
        assert!(lo.iter().chain(hi.iter()).all(|v| v.is_finite()), "{file}");
        assert!(m.scale() > 0.0, "{file}");
    }
}

#[test]
fn glass_vase_has_a_closed_component() {
    let Some(m) = load_shared("gltf/GlassVaseFlowers/GlassVaseFlowers.glb") else {
        return;
    };
    let closed = components(&m).into_iter().any(|c| {
        let tris = c.iter().map(|&t| m.triangles()[t as usize]).collect();
        let part = Mesh::new(m.positions().to_vec(), tris).unwrap();
        let s = part.stats();
        s.watertight && s.triangles > 1_000
    });
    assert!(closed);
}

#[test]
fn every_shared_mesh_loads_the_same_from_bytes_and_path() {
    let Some(dir) = mesh_file("") else {
        return;
    };
    let files = common::mesh_files_under(&dir);
    assert!(files.len() >= 13, "{files:?}");
    for path in files {
        let from_path = load_path(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(!from_path.triangles().is_empty());
        let bytes = std::fs::read(&path).unwrap();
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        let format = Format::from_extension(ext).unwrap();
        assert_eq!(Format::sniff(&bytes), Some(format), "{}", path.display());
        match load_bytes(&bytes, format) {
            Ok(from_bytes) => {
                assert_eq!(from_bytes.positions(), from_path.positions());
                assert_eq!(from_bytes.triangles(), from_path.triangles());
                assert_eq!(from_bytes.normals(), from_path.normals());
                assert_eq!(from_bytes.ior(), from_path.ior());
            }
            // Only the .gltf with a side-car buffer needs the file system.
            Err(Error::ExternalReference(msg)) => {
                assert_eq!(ext, "gltf", "{msg}");
                assert!(msg.contains("TransmissionTest_binary.bin"), "{msg}");
            }
            Err(e) => panic!("{}: {e}", path.display()),
        }
    }
}

/// tobj, an independent parser, gives the same triangles corner for corner (after
/// dropping the same zero-area ones). tobj renumbers vertices per object, so
/// positions are compared, not indices.
#[test]
fn obj_triangles_match_tobj() {
    for file in [
        "stanford-bunny.obj",
        "teapot.obj",
        "suzanne.obj",
        "spot.obj",
        "ogre.obj",
        "nefertiti.obj",
    ] {
        let Some(path) = mesh_file(file) else {
            return;
        };
        let ours = load_path(&path).unwrap();
        let options = tobj::LoadOptions {
            triangulate: true,
            single_index: false,
            ignore_points: true,
            ignore_lines: true,
        };
        let (models, _) = tobj::load_obj(&path, &options).unwrap();
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for model in &models {
            let base = positions.len() as u32;
            positions.extend(
                model
                    .mesh
                    .positions
                    .chunks_exact(3)
                    .map(|c| Vec3::new(c[0], c[1], c[2])),
            );
            triangles.extend(
                model
                    .mesh
                    .indices
                    .chunks_exact(3)
                    .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
            );
        }
        let theirs = Mesh::new(positions, triangles).unwrap();
        assert_eq!(ours.triangles().len(), theirs.triangles().len(), "{file}");
        for t in 0..ours.triangles().len() {
            assert_eq!(ours.corners(t), theirs.corners(t), "{file}: triangle {t}");
        }
    }
}

// --- formats -------------------------------------------------------------------------------------

#[test]
fn formats_from_extensions_mimes_and_bytes() {
    for (ext, f) in [
        ("obj", Format::Obj),
        ("OBJ", Format::Obj),
        ("gltf", Format::Gltf),
        ("glb", Format::Glb),
        ("Ply", Format::Ply),
    ] {
        assert_eq!(Format::from_extension(ext), Some(f));
    }
    assert_eq!(Format::from_extension("stl"), None);
    for (mime, f) in [
        ("model/obj", Some(Format::Obj)),
        ("text/plain; charset=utf-8", Some(Format::Obj)),
        ("model/gltf+json", Some(Format::Gltf)),
        ("model/gltf-binary", Some(Format::Glb)),
        ("model/ply", Some(Format::Ply)),
        ("application/ply", Some(Format::Ply)),
        ("application/octet-stream", None),
        ("image/png", None),
    ] {
        assert_eq!(Format::from_mime(mime), f, "{mime}");
    }
    let glb = b"glTF\x02\0\0\0";
    assert_eq!(
        Format::detect(Some("application/octet-stream"), glb).unwrap(),
        Format::Glb
    );
    assert_eq!(
        Format::detect(None, b"ply\r\nformat ascii 1.0\n").unwrap(),
        Format::Ply
    );
    assert_eq!(Format::detect(Some("model/obj"), glb).unwrap(), Format::Obj);
    assert!(matches!(
        Format::detect(Some("image/png"), b"v 0 0 0\n"),
        Err(Error::UnsupportedFormat(_))
    ));
    assert!(matches!(
        Format::detect(None, b"\x89PNG\r\n\x1a\n"),
        Err(Error::UnsupportedFormat(_))
    ));
    assert_eq!(
        Format::sniff(b"\xEF\xBB\xBF\n  {\"asset\": {}}"),
        Some(Format::Gltf)
    );
    assert_eq!(Format::sniff(b"# only a comment\n"), Some(Format::Obj));
    assert_eq!(
        Format::sniff(b"mtllib a.mtl\no cube\nv 0 0 0\n"),
        Some(Format::Obj)
    );
    assert_eq!(Format::sniff(b"hello world\nv 0 0 0\n"), None);
    assert_eq!(Format::sniff(b"v 0 0 0\0"), None);
    assert_eq!(Format::sniff(b""), None);
}

// --- validation errors ---------------------------------------------------------------------------

#[test]
fn obj_errors_are_typed() {
    let tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
    assert!(matches!(
        obj("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"),
        Err(Error::NonFiniteVertex { index: 1, .. })
    ));
    assert!(matches!(
        obj("v 0 0 0\nv 1 0 0\nv 0 inf 0\nf 1 2 3\n"),
        Err(Error::NonFiniteVertex { index: 2, value }) if value == f64::INFINITY
    ));
    assert!(matches!(
        obj("v 0 0 0\nv 1e999 0 0\nv 0 1 0\nf 1 2 3\n"),
        Err(Error::NonFiniteVertex { index: 1, .. })
    ));
    assert!(matches!(
        obj(&format!("{tri}f 1 2 3\nf 1 2 9\n")),
        Err(Error::IndexOutOfRange {
            triangle: 1,
            index: 8,
            count: 3
        })
    ));
    assert!(matches!(obj(""), Err(Error::EmptyMesh)));
    assert!(matches!(obj("# nothing\n\n"), Err(Error::EmptyMesh)));
    assert!(matches!(obj(tri), Err(Error::NoTriangles(_))));
    assert!(matches!(
        obj("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 2\n"),
        Err(Error::NoTriangles(_))
    ));
    for (text, needle) in [
        (format!("{tri}f 1 2 0\n"), "line 4: index 0"),
        (format!("{tri}f -1 -2 -4\n"), "line 4: relative index -4"),
        (format!("{tri}f 1 2\n"), "line 4: a face needs at least 3"),
        (format!("{tri}f 1 2 x\n"), "line 4: cannot read the index"),
        ("v 0 0\n".to_string(), "line 1: `v` needs 3 coordinates"),
        (
            "v 0 zero 0\n".to_string(),
            "line 1: cannot read the coordinate",
        ),
        (
            format!("{tri}vn 0 0 1\nf 1//1 2//2 3//1\n"),
            "line 5: normal index 2",
        ),
        (
            "\u{0}\u{1}garbage\n".to_string(),
            "line 1: not an OBJ statement",
        ),
    ] {
        match obj(&text) {
            Err(Error::Parse {
                format: "OBJ",
                message,
            }) => {
                assert!(message.starts_with(needle), "{message:?} for {text:?}")
            }
            other => panic!("{text:?}: {other:?}"),
        }
    }
}

#[test]
fn obj_accepts_the_usual_variations() {
    // CRLF, BOM, comments, groups, texture/normal indices, relative and forward
    // indices, a continuation line, a pentagon, free-form statements ignored.
    let text = "\u{feff}# header\r\nmtllib missing.mtl\r\no a\r\nv 0 0 0\r\nv 1 0 0 1.0\r\n\
                vt 0 0\r\nvn 0 0 1\r\ng g1\r\nusemtl m\r\ns 1\r\nf 1/1/1 2/1/1 \\\r\n  -1/1/1\r\n\
                v 0 1 0 # trailing comment\r\nv 1 1 0\r\nv 2 0.5 0\r\nf 2 5 4 3 1\r\nl 1 2\r\n\
                p 1\r\ncstype bezier\r\n";
    let m = obj(text).unwrap();
    assert_eq!(m.positions().len(), 5);
    assert_eq!(m.positions()[4], Vec3::new(2.0, 0.5, 0.0));
    // `f 1/1/1 2/1/1 -1` when two vertices exist: -1 is vertex 2 (index 1), so the
    // first face is degenerate and dropped; the pentagon becomes a fan of three.
    assert_eq!(m.dropped_degenerate(), 1);
    assert_eq!(m.triangles(), &[[1, 4, 3], [1, 3, 2], [1, 2, 0]]);
    // Not every corner names a normal: no file normals.
    assert!(m.normals().is_none() && m.corner_normals().is_none());
}

#[test]
fn obj_hard_edges_give_per_corner_normals() {
    let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvn 0 0 -1\nvn 0 -1 0\n\
                f 1//1 3//1 2//1\nf 1//2 2//2 4//2\n";
    let m = obj(text).unwrap();
    assert!(m.normals().is_none());
    let c = m.corner_normals().unwrap();
    assert_eq!(c[0], [Vec3::new(0.0, 0.0, -1.0); 3]);
    assert_eq!(c[1], [Vec3::new(0.0, -1.0, 0.0); 3]);
    assert_eq!(
        shading_normals(&m, &NormalOptions::default()).unwrap(),
        c.to_vec()
    );
}

#[test]
fn gltf_errors_are_typed() {
    let Some(glb_path) = mesh_file("gltf/AttenuationTest/AttenuationTest.glb") else {
        return;
    };
    let glb = std::fs::read(glb_path).unwrap();
    for cut in [0, 4, 11, 12, 19, 20, 100, glb.len() / 2, glb.len() - 1] {
        let r = load_bytes(&glb[..cut], Format::Glb);
        assert!(matches!(r, Err(Error::Parse { .. })), "cut at {cut}: {r:?}");
    }
    // A header whose length is smaller than the header itself.
    let mut bad = glb.clone();
    bad[8..12].copy_from_slice(&4u32.to_le_bytes());
    assert!(matches!(
        load_bytes(&bad, Format::Glb),
        Err(Error::Parse { .. })
    ));
    let mut v1 = glb.clone();
    v1[4] = 1;
    assert!(matches!(
        load_bytes(&v1, Format::Glb),
        Err(Error::Parse { .. })
    ));
    assert!(matches!(
        load_bytes(b"{\"asset\": ", Format::Gltf),
        Err(Error::Parse { .. })
    ));
    assert!(matches!(
        load_bytes(b"{\"asset\": {\"version\": \"2.0\"}}", Format::Gltf),
        Err(Error::EmptyMesh)
    ));
    let external = triangle_gltf(&GltfCase {
        uri: Some("tri.bin".to_string()),
        ..GltfCase::default()
    });
    assert!(matches!(
        load_bytes(external.as_bytes(), Format::Gltf),
        Err(Error::ExternalReference(_))
    ));
    // Accessors that do not fit their views, or views their buffers, are refused
    // before any read (the gltf crate's own reader would panic on some of these).
    let good = triangle_gltf(&GltfCase::default());
    let position_view = r#"{"buffer": 0, "byteOffset": 0, "byteLength": 36}"#;
    for (from, to) in [
        (
            r#""count": 3, "type": "VEC3",
      "min""#,
            r#""count": 4, "type": "VEC3",
      "min""#,
        ),
        (
            position_view,
            r#"{"buffer": 0, "byteOffset": 0, "byteLength": 36, "byteStride": 4}"#,
        ),
        (
            position_view,
            r#"{"buffer": 0, "byteOffset": 60, "byteLength": 36}"#,
        ),
        (
            position_view,
            r#"{"buffer": 0, "byteOffset": 0, "byteLength": 1000000000000000}"#,
        ),
        (
            r#"{"bufferView": 0, "componentType""#,
            r#"{"bufferView": 0, "byteOffset": 4000000000, "componentType""#,
        ),
        (
            r#"{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3","#,
            r#"{"componentType": 5126, "count": 3000000000, "type": "VEC3",
                "sparse": {"count": 1, "indices": {"bufferView": 0, "componentType": 5125},
                           "values": {"bufferView": 1}},"#,
        ),
        (
            // The sparse index is the bit pattern of 1.0f32: far out of range.
            r#"{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3","#,
            r#"{"componentType": 5126, "count": 3, "type": "VEC3",
                "sparse": {"count": 1,
                           "indices": {"bufferView": 0, "byteOffset": 12, "componentType": 5125},
                           "values": {"bufferView": 1}},"#,
        ),
    ] {
        assert!(good.contains(from), "{from}");
        let doc = good.replacen(from, to, 1);
        let r = load_bytes(doc.as_bytes(), Format::Gltf);
        assert!(matches!(r, Err(Error::Parse { .. })), "{to}: {r:?}");
    }
    let empty = good.replacen(
        r#""count": 3, "type": "VEC3",
      "min""#,
        r#""count": 0, "type": "VEC3",
      "min""#,
        1,
    );
    assert!(load_bytes(empty.as_bytes(), Format::Gltf).is_err());
    // Percent-encoding that decodes to invalid UTF-8 must not reach the gltf crate's importer.
    let odd = triangle_gltf(&GltfCase {
        uri: Some("%FF%FE.bin".to_string()),
        ..GltfCase::default()
    });
    assert!(matches!(
        load_bytes(odd.as_bytes(), Format::Gltf),
        Err(Error::ExternalReference(_))
    ));
}

#[test]
fn ply_errors_are_typed() {
    let header = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                  property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";
    let ok = format!("{header}0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n");
    assert_eq!(
        load_bytes(ok.as_bytes(), Format::Ply).unwrap().triangles(),
        &[[0, 1, 2]]
    );
    for bad in [
        format!("{header}0 0 0\n1 0 0\n"),
        format!("{header}0 0 0\n1 0 0\n0 1 0\n3 0 1\n"),
        format!("{header}0 0 0\n1 0 0\n0 one 0\n3 0 1 2\n"),
        format!("{header}0 0 0\n1 0 0\n0 1 0\n2 0 1\n"),
        format!("{header}0 0 0\n1 0 0\n0 1 0\n3 0 1 -2\n"),
        header.replace("property float z\n", ""),
        "ply\nformat ascii 1.0\nelement face 1\nproperty float vertex_indices\nend_header\n1\n"
            .to_string(),
        "ply\nformat ascii 9\n".to_string(),
        "ply\n".to_string(),
    ] {
        let r = load_bytes(bad.as_bytes(), Format::Ply);
        assert!(
            matches!(r, Err(Error::Parse { format: "PLY", .. })),
            "{bad:?}: {r:?}"
        );
    }
    assert!(matches!(
        load_bytes(
            format!("{header}0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n").as_bytes(),
            Format::Ply
        ),
        Err(Error::IndexOutOfRange {
            triangle: 0,
            index: 7,
            count: 3
        })
    ));
    let mut nan = "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                   property float y\nproperty float z\nelement face 1\n\
                   property list uchar int vertex_indices\nend_header\n"
        .as_bytes()
        .to_vec();
    for v in [0.0f32, 0.0, 0.0, 1.0, f32::NAN, 0.0, 0.0, 1.0, 0.0] {
        nan.extend_from_slice(&v.to_le_bytes());
    }
    nan.push(3);
    for i in [0i32, 1, 2] {
        nan.extend_from_slice(&i.to_le_bytes());
    }
    assert!(matches!(
        load_bytes(&nan, Format::Ply),
        Err(Error::NonFiniteVertex { index: 1, .. })
    ));
    let no_vertices = "ply\nformat ascii 1.0\nend_header\n";
    assert!(matches!(
        load_bytes(no_vertices.as_bytes(), Format::Ply),
        Err(Error::EmptyMesh)
    ));
}

/// A binary PLY element without properties holds no bytes, whatever count its header
/// declares: it is skipped (it used to be counted through, 2^62 times); an element whose
/// declared items cannot fit in the bytes left is refused before it is read.
#[test]
fn ply_counts_beyond_the_payload_do_not_hang() {
    let body = |junk: &str| {
        let mut b = format!(
            "ply\nformat binary_little_endian 1.0\n{junk}element vertex 3\nproperty float x\n\
             property float y\nproperty float z\nelement face 1\n\
             property list uchar int vertex_indices\nend_header\n"
        )
        .into_bytes();
        for v in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.push(3);
        for i in [0i32, 1, 2] {
            b.extend_from_slice(&i.to_le_bytes());
        }
        b
    };
    let m = load_bytes(&body("element junk 4611686018427387904\n"), Format::Ply).unwrap();
    assert_eq!(m.triangles(), &[[0, 1, 2]]);
    let r = load_bytes(
        &body("element junk 4611686018427387904\nproperty uchar k\n"),
        Format::Ply,
    );
    match r {
        Err(Error::Parse {
            format: "PLY",
            message,
        }) => {
            assert!(message.contains("4611686018427387904 junk"), "{message}")
        }
        other => panic!("expected a PLY parse error, got {other:?}"),
    }
    let ascii = "ply\nformat ascii 1.0\nelement junk 4611686018427387904\nend_header\n\n";
    assert!(matches!(
        load_bytes(ascii.as_bytes(), Format::Ply),
        Err(Error::Parse { format: "PLY", .. })
    ));
}

#[test]
fn garbage_bytes_are_errors_in_every_format() {
    let garbage: Vec<u8> = (0..4096u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    for format in [Format::Obj, Format::Gltf, Format::Glb, Format::Ply] {
        assert!(load_bytes(&garbage, format).is_err(), "{format:?}");
        assert!(load_bytes(&[], format).is_err(), "{format:?}");
    }
}

#[test]
fn limits_refuse_large_meshes_in_every_format() {
    let limits = LoadLimits {
        max_vertices: 2,
        max_triangles: usize::MAX,
    };
    let quad = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n";
    assert!(matches!(
        load_bytes_with(quad.as_bytes(), Format::Obj, &limits),
        Err(Error::TooLarge {
            what: "vertices",
            got: 4,
            limit: 2
        })
    ));
    let one_triangle = LoadLimits {
        max_vertices: usize::MAX,
        max_triangles: 1,
    };
    // One face line, but two triangles once the quad is split.
    assert!(matches!(
        load_bytes_with(quad.as_bytes(), Format::Obj, &one_triangle),
        Err(Error::TooLarge {
            what: "triangles",
            got: 2,
            limit: 1
        })
    ));
    // PLY: refused from the header's count, before the payload (absent here) is read.
    let ply = "ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\n\
               property float x\nproperty float y\nproperty float z\nend_header\n";
    assert!(matches!(
        load_bytes_with(ply.as_bytes(), Format::Ply, &limits),
        Err(Error::TooLarge {
            what: "vertices",
            got: 4_000_000_000,
            ..
        })
    ));
    let gltf = triangle_gltf(&GltfCase::default());
    assert!(matches!(
        load_bytes_with(gltf.as_bytes(), Format::Gltf, &limits),
        Err(Error::TooLarge {
            what: "vertices",
            got: 3,
            ..
        })
    ));
    assert!(load_bytes_with(gltf.as_bytes(), Format::Gltf, &LoadLimits::default()).is_ok());
}

// --- glTF construction ---------------------------------------------------------------------------

fn base64(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for c in bytes.chunks(3) {
        let n = (u32::from(c[0]) << 16)
            | (u32::from(*c.get(1).unwrap_or(&0)) << 8)
            | u32::from(*c.get(2).unwrap_or(&0));
        for k in 0..4 {
            if k <= c.len() {
                s.push(T[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

/// A one-triangle glTF: positions (0,0,0), (1,0,0), (0,1,0), normals (0, 1, 1)/√2,
/// with the given nodes/scenes JSON and materials.
struct GltfCase {
    uri: Option<String>,
    nodes: String,
    scenes: String,
    materials: String,
    primitive_extra: String,
}

impl Default for GltfCase {
    fn default() -> Self {
        GltfCase {
            uri: None,
            nodes: r#"[{"mesh": 0}]"#.to_string(),
            scenes: r#""scenes": [{"nodes": [0]}], "scene": 0,"#.to_string(),
            materials: String::new(),
            primitive_extra: String::new(),
        }
    }
}

fn triangle_gltf(case: &GltfCase) -> String {
    let mut bin = Vec::new();
    let h = std::f32::consts::FRAC_1_SQRT_2;
    for v in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
        bin.extend_from_slice(&v.to_le_bytes());
    }
    for _ in 0..3 {
        for v in [0.0f32, h, h] {
            bin.extend_from_slice(&v.to_le_bytes());
        }
    }
    let uri = case
        .uri
        .clone()
        .unwrap_or_else(|| format!("data:application/octet-stream;base64,{}", base64(&bin)));
    format!(
        r#"{{
  "asset": {{"version": "2.0"}},
  {scenes}
  "nodes": {nodes},
  {materials}
  "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0, "NORMAL": 1}} {extra}}}]}}],
  "buffers": [{{"byteLength": {len}, "uri": "{uri}"}}],
  "bufferViews": [{{"buffer": 0, "byteOffset": 0, "byteLength": 36}},
                  {{"buffer": 0, "byteOffset": 36, "byteLength": 36}}],
  "accessors": [
    {{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
      "min": [0, 0, 0], "max": [1, 1, 0]}},
    {{"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC3"}}
  ]
}}"#,
        scenes = case.scenes,
        nodes = case.nodes,
        materials = case.materials,
        extra = case.primitive_extra,
        len = bin.len(),
    )
}

fn assert_close(a: &Vec3, b: &Vec3, tol: f64) {
    assert!((a - b).norm() <= tol, "{a:?} vs {b:?}");
}

#[test]
fn gltf_node_transforms_compose_from_the_root() {
    // Parent: translate (10, 0, 0) after a quarter turn about z; child: scale 2, then
    // a non-uniform matrix child (scale y by 4, translate z by 5) holding the mesh too.
    let q = std::f64::consts::FRAC_1_SQRT_2;
    let case = GltfCase {
        nodes: format!(
            r#"[{{"translation": [10, 0, 0], "rotation": [0, 0, {q}, {q}], "children": [1]}},
                {{"scale": [2, 2, 2], "mesh": 0, "children": [2]}},
                {{"matrix": [1,0,0,0, 0,4,0,0, 0,0,1,0, 0,0,5,1], "mesh": 0}}]"#
        ),
        ..GltfCase::default()
    };
    let m = load_bytes(triangle_gltf(&case).as_bytes(), Format::Gltf).unwrap();
    let p = m.positions();
    assert_eq!(p.len(), 6);
    // Tolerance: the quaternion's f32 components are good to ~6e-8 relative.
    let tol = 1e-6;
    // Node 1: p ↦ T·R·(2p): (1,0,0) → (10, 2, 0), (0,1,0) → (8, 0, 0).
    assert_close(&p[0], &Vec3::new(10.0, 0.0, 0.0), tol);
    assert_close(&p[1], &Vec3::new(10.0, 2.0, 0.0), tol);
    assert_close(&p[2], &Vec3::new(8.0, 0.0, 0.0), tol);
    // Node 2 under node 1: p ↦ T·R·2·(diag(1,4,1)·p + (0,0,5)).
    assert_close(&p[3], &Vec3::new(10.0, 0.0, 10.0), tol);
    assert_close(&p[4], &Vec3::new(10.0, 2.0, 10.0), tol);
    assert_close(&p[5], &Vec3::new(2.0, 0.0, 10.0), tol);
    // Normals follow the inverse transpose: (0,1,1)/√2 rotated to (−1,0,1)/√2, and
    // under the y-stretch first to (0, 1/4, 1).
    let n = m.normals().unwrap();
    assert_close(&n[0], &(Vec3::new(-1.0, 0.0, 1.0) / 2f64.sqrt()), tol);
    assert_close(&n[3], &Vec3::new(-0.25, 0.0, 1.0).normalize(), tol);
    assert_eq!(m.triangles(), &[[0, 1, 2], [3, 4, 5]]);
}

#[test]
fn gltf_mirroring_reverses_the_winding() {
    let case = GltfCase {
        nodes: r#"[{"scale": [-1, 1, 1], "mesh": 0}]"#.to_string(),
        ..GltfCase::default()
    };
    let m = load_bytes(triangle_gltf(&case).as_bytes(), Format::Gltf).unwrap();
    assert_eq!(m.triangles(), &[[0, 2, 1]]);
    // The mirrored triangle's geometric normal is still +z, as the unmirrored one's.
    assert_close(&triangle_normals(&m)[0], &Vec3::z(), 1e-15);
    assert_close(
        &m.normals().unwrap()[0],
        &(Vec3::new(0.0, 1.0, 1.0) / 2f64.sqrt()),
        1e-6,
    );
}

#[test]
fn gltf_scenes_choose_what_loads() {
    let nodes = r#"[{"mesh": 0}, {"mesh": 0, "translation": [5, 0, 0]}]"#.to_string();
    let count = |scenes: &str| {
        let case = GltfCase {
            nodes: nodes.clone(),
            scenes: scenes.to_string(),
            ..GltfCase::default()
        };
        load_bytes(triangle_gltf(&case).as_bytes(), Format::Gltf).map(|m| m.triangles().len())
    };
    // The default scene alone.
    assert_eq!(
        count(r#""scenes": [{"nodes": [0]}, {"nodes": [0, 1]}], "scene": 0,"#).unwrap(),
        1
    );
    assert_eq!(
        count(r#""scenes": [{"nodes": [0]}, {"nodes": [0, 1]}], "scene": 1,"#).unwrap(),
        2
    );
    // No default scene: every scene, node 0 (in both) once.
    assert_eq!(
        count(r#""scenes": [{"nodes": [0]}, {"nodes": [0, 1]}],"#).unwrap(),
        2
    );
    // No scenes: the root nodes.
    assert_eq!(count("").unwrap(), 2);
    // A cycle is not a tree.
    let cyclic = GltfCase {
        nodes: r#"[{"mesh": 0, "children": [1]}, {"children": [0]}]"#.to_string(),
        ..GltfCase::default()
    };
    assert!(matches!(
        load_bytes(triangle_gltf(&cyclic).as_bytes(), Format::Gltf),
        Err(Error::Parse { .. })
    ));
    // A node reached twice (two parents) is refused too.
    let shared = GltfCase {
        nodes: r#"[{"children": [2]}, {"children": [2]}, {"mesh": 0}]"#.to_string(),
        scenes: r#""scenes": [{"nodes": [0, 1]}], "scene": 0,"#.to_string(),
        ..GltfCase::default()
    };
    assert!(matches!(
        load_bytes(triangle_gltf(&shared).as_bytes(), Format::Gltf),
        Err(Error::Parse { .. })
    ));
}

#[test]
fn gltf_ior_comes_from_the_first_transmissive_material_used() {
    let materials = r#""materials": [
        {"name": "unused glass", "extensions": {"KHR_materials_ior": {"ior": 1.9},
         "KHR_materials_transmission": {"transmissionFactor": 1}}},
        {"name": "opaque with ior", "extensions": {"KHR_materials_ior": {"ior": 1.3}}},
        {"name": "glass", "extensions": {"KHR_materials_ior": {"ior": 1.7},
         "KHR_materials_transmission": {"transmissionFactor": 1}}}
    ],
    "extensionsUsed": ["KHR_materials_ior", "KHR_materials_transmission"],"#;
    let ior = |material: usize| {
        let case = GltfCase {
            materials: materials.to_string(),
            primitive_extra: format!(r#", "material": {material}"#),
            ..GltfCase::default()
        };
        load_bytes(triangle_gltf(&case).as_bytes(), Format::Gltf)
            .unwrap()
            .ior()
    };
    assert_eq!(ior(2), Some(1.7f32 as f64));
    // No transmissive material in use: the first explicit ior.
    assert_eq!(ior(1), Some(1.3f32 as f64));
    // No material at all.
    assert_eq!(
        load_bytes(triangle_gltf(&GltfCase::default()).as_bytes(), Format::Gltf)
            .unwrap()
            .ior(),
        None
    );
}

#[test]
fn glb_container_built_here_loads() {
    let json = triangle_gltf(&GltfCase::default());
    // Re-pack the data-URI document as GLB with the buffer in the BIN chunk.
    let start = json.find("data:").unwrap();
    let end = start + json[start..].find('"').unwrap();
    let gltf_bytes = load_bytes(json.as_bytes(), Format::Gltf).unwrap();
    let bin: Vec<u8> = {
        let mut b = Vec::new();
        for p in gltf_bytes.positions() {
            for c in p.iter() {
                b.extend_from_slice(&(*c as f32).to_le_bytes());
            }
        }
        let h = std::f32::consts::FRAC_1_SQRT_2;
        for _ in 0..3 {
            for v in [0.0f32, h, h] {
                b.extend_from_slice(&v.to_le_bytes());
            }
        }
        b
    };
    let mut doc = json.replace(&format!(", \"uri\": \"{}\"", &json[start..end]), "");
    while doc.len() % 4 != 0 {
        doc.push(' ');
    }
    let mut glb = Vec::new();
    glb.extend_from_slice(b"glTF");
    glb.extend_from_slice(&2u32.to_le_bytes());
    glb.extend_from_slice(&((12 + 8 + doc.len() + 8 + bin.len()) as u32).to_le_bytes());
    glb.extend_from_slice(&(doc.len() as u32).to_le_bytes());
    glb.extend_from_slice(b"JSON");
    glb.extend_from_slice(doc.as_bytes());
    glb.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    glb.extend_from_slice(b"BIN\0");
    glb.extend_from_slice(&bin);
    let m = load_bytes(&glb, Format::Glb).unwrap();
    assert_eq!(m.positions(), gltf_bytes.positions());
    assert_eq!(m.triangles(), gltf_bytes.triangles());
    assert_eq!(Format::sniff(&glb), Some(Format::Glb));
}

#[test]
fn gltf_sidecar_buffers_resolve_inside_the_folder_only() {
    let dir = std::env::temp_dir().join(format!("lensfit-mesh-sidecar-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("sub")).unwrap();
    let json = triangle_gltf(&GltfCase::default());
    let start = json.find("data:application/octet-stream;base64,").unwrap();
    let end = start + json[start..].find('"').unwrap();
    let inline = load_bytes(json.as_bytes(), Format::Gltf).unwrap();
    // The buffer's bytes, from the data URI, written as a side-car file.
    let b64 = &json[start + "data:application/octet-stream;base64,".len()..end];
    let bin = decode_base64(b64);
    std::fs::write(dir.join("sub/tri.bin"), &bin).unwrap();
    for (uri, ok) in [
        ("sub/tri.bin", true),
        ("./sub/tri%2Ebin", true),
        ("../tri.bin", false),
        ("/etc/hostname", false),
    ] {
        let doc = json.replacen(&json[start..end], uri, 1);
        std::fs::write(dir.join("t.gltf"), &doc).unwrap();
        let r = load_path(&dir.join("t.gltf"));
        if ok {
            let m = r.unwrap();
            assert_eq!(m.positions(), inline.positions());
        } else {
            assert!(
                matches!(r, Err(Error::ExternalReference(_))),
                "{uri}: {r:?}"
            );
        }
    }
    // A missing side-car is an I/O error naming the file.
    let doc = json.replacen(&json[start..end], "sub/missing.bin", 1);
    std::fs::write(dir.join("t.gltf"), &doc).unwrap();
    assert!(
        matches!(load_path(&dir.join("t.gltf")), Err(Error::Io { path, .. }) if path.ends_with("missing.bin"))
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

fn decode_base64(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    };
    let mut out = Vec::new();
    for chunk in s.as_bytes().chunks(4) {
        let pad = chunk.iter().filter(|&&c| c == b'=').count();
        let n = chunk.iter().fold(0u32, |n, &c| {
            (n << 6) | u32::from(if c == b'=' { 0 } else { val(c) })
        });
        out.extend_from_slice(&n.to_be_bytes()[1..4 - pad]);
    }
    out
}

// --- PLY variants --------------------------------------------------------------------------------

#[test]
fn ply_ascii_with_normals_quads_and_strips() {
    let text = "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 4\n\
                property double x\nproperty double y\nproperty double z\n\
                property float nx\nproperty float ny\nproperty float nz\nproperty uchar red\n\
                element face 1\nproperty list uchar uint vertex_indices\n\
                element tristrips 1\nproperty list int int vertex_indices\nend_header\n\
                0 0 0.1 0 0 2 255\n1 0 0 0 0 1 0\n1 1 0 0 0 1 0\n0 1 0 0 0 1 0\n\
                4 0 1 2 3\n7 0 1 3 2 -1 1 2\n";
    let m = load_bytes(text.as_bytes(), Format::Ply).unwrap();
    assert_eq!(m.positions()[0], Vec3::new(0.0, 0.0, 0.1));
    // Quad fan, then strip (0,1,3), (3,1,2); the strip after -1 is too short.
    assert_eq!(m.triangles(), &[[0, 1, 2], [0, 2, 3], [0, 1, 3], [3, 1, 2]]);
    assert_eq!(m.normals().unwrap()[0], Vec3::z());
}

#[test]
fn ply_binary_either_endianness_any_index_types() {
    let positions = [
        [0.5f64, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    let faces = [[0u16, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]];
    for big in [false, true] {
        let mut b = format!(
            "ply\nformat {} 1.0\nelement vertex 4\nproperty double x\nproperty double y\n\
             property double z\nelement face 4\nproperty list ushort ushort vertex_index\nend_header\n",
            if big { "binary_big_endian" } else { "binary_little_endian" }
        )
        .into_bytes();
        for p in positions {
            for c in p {
                b.extend_from_slice(&if big {
                    c.to_be_bytes()
                } else {
                    c.to_le_bytes()
                });
            }
        }
        for f in faces {
            for v in std::iter::once(3u16).chain(f) {
                b.extend_from_slice(&if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                });
            }
        }
        let m = load_bytes(&b, Format::Ply).unwrap();
        assert_eq!(m.positions()[0], Vec3::new(0.5, 0.0, 0.0));
        assert_eq!(m.triangles().len(), 4);
        assert!(m.stats().oriented);
        // Truncating the payload is a parse error.
        assert!(matches!(
            load_bytes(&b[..b.len() - 1], Format::Ply),
            Err(Error::Parse { .. })
        ));
    }
}

// --- never panic ---------------------------------------------------------------------------------

fn samples() -> &'static Vec<(Format, Vec<u8>)> {
    static SAMPLES: OnceLock<Vec<(Format, Vec<u8>)>> = OnceLock::new();
    SAMPLES.get_or_init(|| {
        let mut out =
            vec![
            (Format::Gltf, triangle_gltf(&GltfCase::default()).into_bytes()),
            (
                Format::Ply,
                b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                  property float z\nelement face 1\nproperty list uchar int vertex_indices\n\
                  end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
                    .to_vec(),
            ),
        ];
        for (rel, f) in [
            ("spot.obj", Format::Obj),
            ("gltf/AttenuationTest/AttenuationTest.glb", Format::Glb),
            ("glass-teapot-lid.ply", Format::Ply),
        ] {
            if let Some(path) = mesh_file(rel) {
                let bytes = std::fs::read(path).unwrap();
                // Large files: keep a prefix that still holds headers and some data.
                out.push((f, bytes[..bytes.len().min(64 * 1024)].to_vec()));
                out.push((f, bytes));
            }
        }
        out
    })
}

const ALL_FORMATS: [Format; 4] = [Format::Obj, Format::Gltf, Format::Glb, Format::Ply];

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn random_bytes_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..1024),
        prefix in 0usize..5,
        format in 0usize..4,
    ) {
        let magic: [&[u8]; 5] = [
            b"",
            b"glTF\x02\0\0\0",
            b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n",
            b"{\"asset\":{\"version\":\"2.0\"},",
            b"v 0 0 0\nf ",
        ];
        let mut input = magic[prefix].to_vec();
        input.extend_from_slice(&bytes);
        let _ = Format::sniff(&input);
        let _ = load_bytes(&input, ALL_FORMATS[format]);
    }

    #[test]
    fn truncated_and_corrupted_files_never_panic(
        which in any::<prop::sample::Index>(),
        cut in 0.0f64..1.0,
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..4),
    ) {
        let samples = samples();
        let (format, bytes) = &samples[which.index(samples.len())];
        let mut data = bytes[..(bytes.len() as f64 * cut) as usize].to_vec();
        if !data.is_empty() {
            for (at, value) in &flips {
                let i = at.index(data.len());
                data[i] = *value;
            }
        }
        if let Ok(m) = load_bytes(&data, *format) {
            // Whatever loads is a valid mesh.
            let n = m.positions().len();
            prop_assert!(m.triangles().iter().flatten().all(|&i| (i as usize) < n));
            prop_assert!(m.positions().iter().all(|p| p.iter().all(|c| c.is_finite())));
            let _ = m.stats();
        }
    }

    #[test]
    fn write_obj_round_trips_exactly(
        coords in proptest::collection::vec(
            prop_oneof![any::<f64>().prop_filter("finite", |v| v.is_finite()), -1e3f64..1e3],
            9..60,
        ),
        picks in proptest::collection::vec(any::<(u16, u16, u16)>(), 1..20),
    ) {
        let positions: Vec<Vec3> = coords.chunks_exact(3).map(|c| Vec3::new(c[0], c[1], c[2])).collect();
        let n = positions.len() as u32;
        let triangles: Vec<[u32; 3]> = picks
            .iter()
            .map(|&(a, b, c)| [u32::from(a) % n, u32::from(b) % n, u32::from(c) % n])
            .collect();
        if let Ok(m) = Mesh::new(positions, triangles) {
            let back = load_bytes(write_obj(&m).as_bytes(), Format::Obj).unwrap();
            prop_assert_eq!(back.positions(), m.positions());
            prop_assert_eq!(back.triangles(), m.triangles());
        }
    }
}

#[test]
fn write_obj_keeps_normals() {
    let Some(m) = load_shared("suzanne.obj") else {
        return;
    };
    let back = load_bytes(write_obj(&m).as_bytes(), Format::Obj).unwrap();
    // Normals are unit already; normalising again on load may move the last bit.
    let (a, b) = (back.normals().unwrap(), m.normals().unwrap());
    assert!(a.iter().zip(b).all(|(x, y)| (x - y).norm() < 1e-15));
    let hard = obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvn 0 0 -1\nvn 0 -1 0\n\
                    f 1//1 3//1 2//1\nf 1//2 2//2 4//2\n")
    .unwrap();
    let back = load_bytes(write_obj(&hard).as_bytes(), Format::Obj).unwrap();
    assert_eq!(back.corner_normals(), hard.corner_normals()); // axis-aligned: exact
}

// --- shading normals -----------------------------------------------------------------------------

/// A unit UV sphere with `rings` latitude bands and `segments` longitude steps; the
/// seam column is duplicated (as UV-mapped exports do), the poles are single vertices.
/// With `weld_seam`, the duplicates repeat the first column's coordinates bit for bit;
/// without, they are computed at φ = 2π, which differs in the last bits.
fn uv_sphere(rings: usize, segments: usize, weld_seam: bool) -> Mesh {
    use std::f64::consts::PI;
    let mut p = vec![Vec3::new(0.0, 0.0, 1.0)];
    for i in 1..rings {
        let theta = PI * i as f64 / rings as f64;
        for j in 0..=segments {
            let j = if weld_seam { j % segments } else { j };
            let phi = 2.0 * PI * j as f64 / segments as f64;
            p.push(Vec3::new(
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            ));
        }
    }
    p.push(Vec3::new(0.0, 0.0, -1.0));
    let south = (p.len() - 1) as u32;
    let row = |i: usize, j: usize| (1 + (i - 1) * (segments + 1) + j) as u32;
    let mut t = Vec::new();
    for j in 0..segments {
        t.push([0, row(1, j), row(1, j + 1)]);
        t.push([south, row(rings - 1, j + 1), row(rings - 1, j)]);
    }
    for i in 1..rings - 1 {
        for j in 0..segments {
            let (a, b, c, d) = (row(i, j), row(i, j + 1), row(i + 1, j), row(i + 1, j + 1));
            t.push([a, c, d]);
            t.push([a, d, b]);
        }
    }
    Mesh::new(p, t).unwrap()
}

/// The largest angle (degrees) between a corner's shading normal and the radial
/// direction, over corners whose vertex passes `keep`.
fn worst_radial_error(m: &Mesh, options: &NormalOptions, keep: impl Fn(&Vec3) -> bool) -> f64 {
    let normals = shading_normals(m, options).unwrap();
    m.triangles()
        .iter()
        .zip(&normals)
        .flat_map(|(t, n)| {
            t.iter()
                .zip(n)
                .map(|(&v, n)| (m.positions()[v as usize], *n))
        })
        .filter(|(p, _)| keep(p))
        .map(|(p, n)| angle_deg(&n, &p))
        .fold(0.0, f64::max)
}

#[test]
fn smooth_normals_of_a_fine_sphere_are_radial() {
    // 64 rings × 128 segments: faces 2.8° apart in both directions.
    let m = uv_sphere(64, 128, true);
    let s = m.stats();
    // The duplicated seam welds away: closed, oriented outward.
    assert!(s.watertight && s.oriented, "{s:?}");
    assert!(signed_volume(&m) > 0.0);
    let all = |_: &Vec3| true;
    let with = |weighting| NormalOptions {
        weighting,
        ..NormalOptions::default()
    };
    // Angle weights are insensitive to how the sphere is cut: measured worst 0.022°.
    let angle = worst_radial_error(&m, &with(NormalWeighting::Angle), all);
    assert!(angle < 0.03, "angle-weighted: worst {angle}°");
    // Area weights favour the wide quads below each polar cap: measured 0.47° at the
    // first ring, under 0.1° from the sixth ring (14°) on.
    let area = worst_radial_error(&m, &with(NormalWeighting::Area), all);
    assert!(area < 0.5, "area-weighted: worst {area}°");
    let band = |p: &Vec3| p.z.abs() < 14f64.to_radians().cos();
    let area_band = worst_radial_error(&m, &with(NormalWeighting::Area), band);
    assert!(
        area_band < 0.1,
        "area-weighted away from the poles: worst {area_band}°"
    );
    // The seam is smoothed across: it is no worse than anywhere else, whereas a seam
    // that fails to weld sees one side only and tilts by about half a face (~1.4°).
    let seam = |p: &Vec3| p.y.abs() < 1e-9 && p.x > 0.0;
    let options = NormalOptions::default();
    assert!(worst_radial_error(&m, &options, seam) < 0.03);
    let unwelded = uv_sphere(64, 128, false);
    assert!(worst_radial_error(&unwelded, &options, seam) > 0.7);
    // Faceted normals are off by about half a face's angular size.
    let faceted = NormalOptions {
        mode: NormalMode::Faceted,
        ..NormalOptions::default()
    };
    assert!(worst_radial_error(&m, &faceted, band) > 1.0);
}

fn cube(split_faces: bool) -> Mesh {
    let c = |i: u32| {
        Vec3::new(
            f64::from(i & 1),
            f64::from((i >> 1) & 1),
            f64::from((i >> 2) & 1),
        )
    };
    // Outward-wound quads of the unit cube by corner bit codes (x = 1, y = 2, z = 4).
    let quads = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];
    let (mut p, mut t) = (Vec::new(), Vec::new());
    if !split_faces {
        p = (0..8).map(c).collect();
    }
    for q in quads {
        let idx: [u32; 4] = if split_faces {
            let base = p.len() as u32;
            p.extend(q.iter().map(|&i| c(i)));
            [base, base + 1, base + 2, base + 3]
        } else {
            q
        };
        t.push([idx[0], idx[1], idx[2]]);
        t.push([idx[0], idx[2], idx[3]]);
    }
    Mesh::new(p, t).unwrap()
}

#[test]
fn a_cube_keeps_its_faces_flat() {
    for split in [false, true] {
        let m = cube(split);
        assert!(m.stats().watertight && m.stats().oriented);
        assert!((signed_volume(&m) - 1.0).abs() < 1e-15);
        assert_eq!(triangle_areas(&m).iter().sum::<f64>(), 6.0);
        let faces = triangle_normals(&m);
        for weighting in [NormalWeighting::Area, NormalWeighting::Angle] {
            let options = NormalOptions {
                weighting,
                ..NormalOptions::default()
            };
            let n = shading_normals(&m, &options).unwrap();
            for (corner, face) in n.iter().zip(&faces) {
                for c in corner {
                    assert!((c - face).norm() < 1e-15, "{c:?} vs {face:?}");
                }
            }
        }
        // With a crease above 90°, the cube's corners are smoothed to the diagonal.
        let round = NormalOptions {
            crease_angle_deg: 91.0,
            ..NormalOptions::default()
        };
        let n = shading_normals(&m, &round).unwrap();
        let at_origin = m.triangles().iter().zip(&n).find_map(|(t, n)| {
            t.iter()
                .position(|&v| m.positions()[v as usize] == Vec3::zeros())
                .map(|k| n[k])
        });
        let expected = -Vec3::new(1.0, 1.0, 1.0).normalize();
        assert!(angle_deg(&at_origin.unwrap(), &expected) < 1e-6);
    }
}

#[test]
fn crease_angle_decides_what_is_smoothed() {
    // Two triangles folded by 30° along the edge (0,0,0)-(0,1,0).
    let a = 30f64.to_radians();
    let m = Mesh::new(
        vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(-1.0, 0.0, 0.0),
            Vec3::new(a.cos(), 0.5, a.sin()),
        ],
        vec![[0, 1, 2], [1, 0, 3]],
    )
    .unwrap();
    let faces = triangle_normals(&m);
    assert!((angle_deg(&faces[0], &faces[1]) - 30.0).abs() < 1e-9);
    let at = |deg: f64| {
        let o = NormalOptions {
            crease_angle_deg: deg,
            ..NormalOptions::default()
        };
        shading_normals(&m, &o).unwrap()
    };
    assert_close(&at(20.0)[0][0], &faces[0], 1e-15);
    let smooth = at(60.0);
    assert_eq!(smooth[0][0], smooth[1][1]);
    assert!(angle_deg(&smooth[0][0], &faces[0]) > 1.0);
    // Corner 2 of triangle 0 is on no shared edge: its own face normal.
    assert_close(&smooth[0][2], &faces[0], 1e-15);
    for bad in [-1.0, 180.5, f64::NAN] {
        let o = NormalOptions {
            crease_angle_deg: bad,
            ..NormalOptions::default()
        };
        assert!(matches!(
            shading_normals(&m, &o),
            Err(Error::InvalidParameter { .. })
        ));
    }
}

#[test]
fn file_normals_win_in_auto_mode_only() {
    let Some(m) = load_shared("glass-teapot-lid.ply") else {
        return;
    };
    let file = m.normals().unwrap();
    let auto = shading_normals(&m, &NormalOptions::default()).unwrap();
    for (t, n) in m.triangles().iter().zip(&auto) {
        for (&v, c) in t.iter().zip(n) {
            assert_eq!(*c, file[v as usize]);
        }
    }
    let computed = NormalOptions {
        mode: NormalMode::Smooth,
        ..NormalOptions::default()
    };
    let smooth = shading_normals(&m, &computed).unwrap();
    assert_ne!(smooth, auto);
    // The computed normals agree with the file's nearly everywhere (the lid is smooth).
    let close = smooth
        .iter()
        .flatten()
        .zip(auto.iter().flatten())
        .filter(|(a, b)| angle_deg(a, b) < 10.0)
        .count();
    assert!(close as f64 > 0.95 * (3 * m.triangles().len()) as f64);
}

// --- topology, transforms, merging ---------------------------------------------------------------

#[test]
fn uv_seams_do_not_split_components_or_adjacency() {
    // A square whose diagonal vertices are duplicated, as a UV seam would.
    let p = |x: f64, y: f64| Vec3::new(x, y, 0.0);
    let m = Mesh::new(
        vec![
            p(0.0, 0.0),
            p(1.0, 0.0),
            p(1.0, 1.0),
            p(1.0, 1.0),
            p(0.0, 1.0),
            p(0.0, 0.0),
        ],
        vec![[0, 1, 2], [5, 3, 4]],
    )
    .unwrap();
    assert_eq!(components(&m), vec![vec![0, 1]]);
    let adj = adjacency(&m);
    assert_eq!(adj.edge_neighbors(0, 2), &[1]);
    assert_eq!(adj.edge_neighbors(1, 0), &[0]);
    assert!(adj.edge_neighbors(0, 0).is_empty());
    let s = m.stats();
    assert_eq!((s.vertices, s.welded_vertices, s.boundary_edges), (6, 4, 4));
}

#[test]
fn adjacency_is_symmetric_on_the_bunny() {
    let Some(m) = load_shared("stanford-bunny.obj") else {
        return;
    };
    let adj = adjacency(&m);
    assert_eq!(adj.len(), m.triangles().len());
    let mut boundary = 0;
    for t in 0..adj.len() {
        for k in 0..3 {
            let across = adj.edge_neighbors(t, k);
            boundary += usize::from(across.is_empty());
            for &u in across {
                assert!(adj.neighbors(u as usize).contains(&(t as u32)));
            }
        }
    }
    assert_eq!(boundary, 223);
    // Components partition the triangles.
    let comps = components(&m);
    let mut all: Vec<u32> = comps.iter().flatten().copied().collect();
    all.sort_unstable();
    assert_eq!(all, (0..m.triangles().len() as u32).collect::<Vec<_>>());
}

#[test]
fn rigid_motion_and_scale_preserve_what_they_should() {
    let Some(m) = load_shared("spot.obj") else {
        return;
    };
    let axis = nalgebra::Unit::new_normalize(Vec3::new(1.0, -2.0, 0.5));
    let rotation = *nalgebra::Rotation3::from_axis_angle(&axis, 0.7).matrix();
    let (t, s) = (Vec3::new(1e3, -5.0, 2.5), 3.0);
    let moved = m.transformed(&rotation, &t, s).unwrap();
    let (a, b) = (m.stats(), moved.stats());
    assert_eq!((a.watertight, a.oriented), (b.watertight, b.oriented));
    // Volume scales by s³ and area by s². Tolerance 1e-9 relative: the positions are
    // rounded at a 1e3 offset (1e-13 absolute) on edges of ~1e-2.
    let ratio = signed_volume(&moved) / signed_volume(&m);
    assert!((ratio - 27.0).abs() < 1e-9 * 27.0, "{ratio}");
    let area: f64 = triangle_areas(&m).iter().sum();
    let moved_area: f64 = triangle_areas(&moved).iter().sum();
    assert!((moved_area / area - 9.0).abs() < 1e-9 * 9.0);
    let scaled = m.transformed(&Mat3::identity(), &t, s).unwrap();
    assert!((scaled.scale() / m.scale() - 3.0).abs() < 1e-12);
    // A mirror keeps the surface oriented outward.
    let mirror = Mat3::from_diagonal(&Vec3::new(-1.0, 1.0, 1.0));
    let mirrored = m.transformed(&mirror, &Vec3::zeros(), 1.0).unwrap();
    assert!(mirrored.stats().oriented);
    assert!((signed_volume(&mirrored) - signed_volume(&m)).abs() < 1e-12);
    assert!(matches!(
        m.transformed(&Mat3::identity(), &Vec3::zeros(), 0.0),
        Err(Error::NoTriangles(_))
    ));
    assert!(matches!(
        m.transformed(&Mat3::identity(), &Vec3::zeros(), f64::NAN),
        Err(Error::InvalidParameter { .. })
    ));
}

#[test]
fn merged_solids_stay_separate_components() {
    let a = cube(false);
    let b = cube(true)
        .transformed(&Mat3::identity(), &Vec3::new(3.0, 0.0, 0.0), 0.5)
        .unwrap();
    let both = Mesh::merge(&[a.clone(), b.clone()]).unwrap();
    assert_eq!(
        both.positions().len(),
        a.positions().len() + b.positions().len()
    );
    assert_eq!(components(&both).len(), 2);
    let s = both.stats();
    assert!(s.watertight && s.oriented);
    assert_eq!(s.min, Vec3::zeros());
    assert_eq!(s.max, Vec3::new(3.5, 1.0, 1.0));
    assert!(matches!(Mesh::merge(&[]), Err(Error::EmptyMesh)));
}

/// Found by fuzzing: `gltf-json`'s validation read a primitive's `POSITION` accessor
/// before checking that it exists, and panicked on an index past the end (the server
/// answered 500, the CLI exited 101). Now a parse error naming the index.
#[test]
fn a_gltf_position_accessor_past_the_end_is_a_parse_error() {
    let no_accessors = r#"{"asset": {"version": "2.0"},
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}]}"#;
    let one_accessor = r#"{"asset": {"version": "2.0"},
        "accessors": [{"componentType": 5126, "count": 3, "type": "VEC3",
                       "min": [0, 0, 0], "max": [1, 1, 1]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 1}}]}]}"#;
    for (doc, index, count) in [(no_accessors, 0, 0), (one_accessor, 1, 1)] {
        for format in [Format::Gltf, Format::Glb] {
            let e = load_bytes(doc.as_bytes(), format).unwrap_err();
            assert!(matches!(e, Error::Parse { format: "glTF", .. }), "{e:?}");
            let message = e.to_string();
            assert!(
                message.contains(&format!(
                    "POSITION names accessor {index}, but the file has {count}"
                )),
                "{message}"
            );
        }
    }
}

/// The PLY parser's own message, which spans lines (the line it failed on, each cause
/// on a tab-indented line of its own), reaches users on one line.
#[test]
fn a_ply_parse_error_is_one_line() {
    let ply = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
               property float z\nelement face 1\nproperty list uchar int vertex_indices\n\
               end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 99999999999\n";
    let e = load_bytes(ply.as_bytes(), Format::Ply).unwrap_err();
    let message = e.to_string();
    assert!(matches!(e, Error::Parse { format: "PLY", .. }), "{e:?}");
    assert!(
        !message.contains('\n') && !message.contains('\t'),
        "{message:?}"
    );
    assert!(message.contains("'3 0 1 99999999999'"), "{message:?}");
}
