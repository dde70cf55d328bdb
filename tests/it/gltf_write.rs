//! The glTF round trip (`lensfit fit --write-gltf`, `lensfit::api::gltf`): thickness
//! and lenses written where the viewers read them, and nothing else changed.

use std::path::Path;

use base64::Engine as _;
use lensfit::api::gltf::{Container, Resources, write_lenses, write_mesh_lenses};
use lensfit::api::request::FitRequest;
use lensfit::interrupt::Interrupt;
use lensfit::mesh::{self, LoadLimits, Mesh, r#gen};
use serde_json::{Value, json};

use crate::common::{fixture, lensfit_bin, shared};

/// A fresh folder under the system's temporary one.
fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("lensfit-gltf-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn lens(rho1: f64, rho2: f64, thickness: f64) -> Mesh {
    r#gen::lens(
        &r#gen::LensSpec {
            rho1,
            rho2,
            thickness,
            aperture: 1.0,
        },
        16,
        48,
    )
    .unwrap()
}

/// The JSON of a glTF file (the JSON chunk of a GLB).
fn json_of(bytes: &[u8]) -> Value {
    let (json, _) = mesh::gltf::split_container(bytes).unwrap();
    serde_json::from_slice(json).unwrap()
}

fn volume_thickness(doc: &Value, material: usize) -> f64 {
    doc["materials"][material]["extensions"]["KHR_materials_volume"]["thicknessFactor"]
        .as_f64()
        .unwrap_or_else(|| panic!("material {material} has no thicknessFactor: {doc}"))
}

/// A `.gltf` (buffers as `data:` URIs) with one mesh per given mesh, each one primitive;
/// `materials[i]` is the material index of mesh `i`, and every material is clear glass.
fn gltf_of(meshes: &[&Mesh], materials: &[usize], extras: Option<Value>) -> Vec<u8> {
    let (mut bin, mut views, mut accessors, mut gl_meshes) = (Vec::new(), vec![], vec![], vec![]);
    for (i, m) in meshes.iter().enumerate() {
        let start = bin.len();
        let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
        for p in m.positions() {
            let p = [p.x as f32, p.y as f32, p.z as f32];
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
                bin.extend_from_slice(&p[k].to_le_bytes());
            }
        }
        let positions_end = bin.len();
        for t in m.triangles() {
            for c in t {
                bin.extend_from_slice(&c.to_le_bytes());
            }
        }
        views.push(json!({"buffer": 0, "byteOffset": start, "byteLength": positions_end - start}));
        views.push(
            json!({"buffer": 0, "byteOffset": positions_end, "byteLength": bin.len() - positions_end}),
        );
        accessors.push(json!({"bufferView": 2 * i, "componentType": 5126,
            "count": m.positions().len(), "type": "VEC3", "min": lo, "max": hi}));
        accessors.push(json!({"bufferView": 2 * i + 1, "componentType": 5125,
            "count": m.triangles().len() * 3, "type": "SCALAR"}));
        let mut primitive = json!({"attributes": {"POSITION": 2 * i}, "indices": 2 * i + 1,
            "material": materials[i]});
        if let Some(e) = &extras {
            primitive["extras"] = e.clone();
        }
        gl_meshes.push(json!({"primitives": [primitive]}));
    }
    let material_count = materials.iter().max().map_or(0, |m| m + 1);
    let glass: Vec<Value> = (0..material_count)
        .map(|i| {
            json!({"name": format!("glass {i}"), "extensions":
            {"KHR_materials_transmission": {"transmissionFactor": 1.0}}})
        })
        .collect();
    let doc = json!({
        "asset": {"version": "2.0", "generator": "a test", "extras": {"keep": [1, 2, 3]}},
        "extensionsUsed": ["KHR_materials_transmission"],
        "scene": 0,
        "scenes": [{"nodes": (0..meshes.len()).collect::<Vec<_>>()}],
        "nodes": (0..meshes.len()).map(|i| json!({"mesh": i, "translation": [3.0 * i as f64, 0, 0],
            "extensions": {"EXT_unknown_to_lensfit": {"a": i}}})).collect::<Vec<_>>(),
        "meshes": gl_meshes,
        "materials": glass,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": bin.len(), "uri": format!("data:application/octet-stream;base64,{}",
            base64::engine::general_purpose::STANDARD.encode(&bin))}],
    });
    serde_json::to_vec(&doc).unwrap()
}

/// `m` written as a GLB of clear glass with its lens.
fn glass(m: &Mesh) -> lensfit::api::gltf::Written {
    write_mesh_lenses(
        m,
        &FitRequest::default(),
        Container::Glb,
        &Interrupt::default(),
    )
    .unwrap()
}

fn write(bytes: &[u8], request: &FitRequest) -> lensfit::api::gltf::Written {
    write_as(bytes, request, Container::Glb)
}

fn write_as(
    bytes: &[u8],
    request: &FitRequest,
    container: Container,
) -> lensfit::api::gltf::Written {
    write_lenses(
        bytes,
        Resources::NONE,
        request,
        container,
        &LoadLimits::UNLIMITED,
        &Interrupt::default(),
    )
    .unwrap()
}

#[test]
fn an_analytic_lens_gets_its_own_thickness_and_lens() {
    // Thickness 0.6 between the vertices; the fit recovers it to well under 1e-6 (the
    // tessellation's vertices lie on the caps), so the f32 factor holds it to ~1e-7.
    let m = lens(0.4, -0.3, 0.6);
    let written = glass(&m);
    let doc = json_of(&written.bytes);
    assert!((volume_thickness(&doc, 0) - 0.6).abs() < 1e-6, "{doc}");
    let material = &doc["materials"][0];
    assert_eq!(
        material["extensions"]["KHR_materials_transmission"]["transmissionFactor"],
        json!(1.0)
    );
    assert_eq!(
        material["pbrMetallicRoughness"]["metallicFactor"],
        json!(0.0)
    );
    let used: Vec<&str> = doc["extensionsUsed"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    for name in ["KHR_materials_transmission", "KHR_materials_volume"] {
        assert!(used.contains(&name), "{used:?}");
    }
    assert!(
        !used.contains(&"KHR_materials_ior"),
        "no --ior, no ior added"
    );
    let extras = &doc["meshes"][0]["primitives"][0]["extras"]["lensfit"];
    let lens = &extras["domains"][0]["lens"];
    assert!(
        (lens["rho1"].as_f64().unwrap() - 0.4).abs() < 1e-5,
        "{lens}"
    );
    assert!(
        (lens["rho2"].as_f64().unwrap() + 0.3).abs() < 1e-5,
        "{lens}"
    );
    assert_eq!(extras["ior"], json!(1.5));
    // The file is valid for the gltf crate's reader and loads to the same triangles.
    let back = mesh::load_bytes(&written.bytes, mesh::Format::Glb).unwrap();
    assert_eq!(back.triangles(), m.triangles());
    assert_eq!(written.report.primitives.len(), 1);
}

#[test]
fn ior_is_added_only_where_the_file_has_none() {
    let m = lens(0.4, -0.3, 0.6);
    let given = FitRequest {
        ior: Some(1.7),
        ..FitRequest::default()
    };
    let doc = json_of(&write(&gltf_of(&[&m], &[0], None), &given).bytes);
    assert_eq!(
        doc["materials"][0]["extensions"]["KHR_materials_ior"]["ior"],
        json!(1.7)
    );
    assert!(
        doc["extensionsUsed"]
            .as_array()
            .unwrap()
            .contains(&json!("KHR_materials_ior"))
    );
    assert_eq!(
        doc["meshes"][0]["primitives"][0]["extras"]["lensfit"]["ior"],
        json!(1.7)
    );
    // A file that names its index keeps it; the lenses are fitted for the one asked.
    let again = json_of(
        &write(
            &mesh::write::write_glass_glb(&m.clone().with_ior(Some(1.33))),
            &given,
        )
        .bytes,
    );
    assert_eq!(
        again["materials"][0]["extensions"]["KHR_materials_ior"]["ior"],
        json!(1.33)
    );
}

#[test]
fn a_shared_material_is_copied_only_where_thicknesses_differ() {
    let (thin, thick) = (lens(0.4, -0.3, 0.5), lens(0.4, -0.3, 0.9));
    // Two primitives, one material, two thicknesses: the second gets a copy.
    let written = write(
        &gltf_of(&[&thin, &thick], &[0, 0], None),
        &FitRequest::default(),
    );
    let doc = json_of(&written.bytes);
    assert_eq!(written.report.added_materials, 1);
    assert_eq!(doc["materials"].as_array().unwrap().len(), 2);
    assert_eq!(doc["meshes"][0]["primitives"][0]["material"], json!(0));
    assert_eq!(doc["meshes"][1]["primitives"][0]["material"], json!(1));
    assert!((volume_thickness(&doc, 0) - 0.5).abs() < 1e-6);
    assert!((volume_thickness(&doc, 1) - 0.9).abs() < 1e-6);
    assert_eq!(doc["materials"][1]["name"], json!("glass 0 #1"));
    // The copy is the material: transmission and all.
    assert_eq!(
        doc["materials"][1]["extensions"]["KHR_materials_transmission"],
        doc["materials"][0]["extensions"]["KHR_materials_transmission"]
    );
    // Two primitives of one thickness share their material still.
    let same = write(
        &gltf_of(&[&thin, &thin], &[0, 0], None),
        &FitRequest::default(),
    );
    assert_eq!(same.report.added_materials, 0);
    assert_eq!(
        json_of(&same.bytes)["materials"].as_array().unwrap().len(),
        1
    );
}

#[test]
fn everything_else_in_the_file_is_kept() {
    let m = lens(0.4, -0.3, 0.6);
    let input = gltf_of(&[&m, &m], &[0, 1], Some(json!({"author": "kept"})));
    // As .gltf: its data-URI buffer stays where it is (a GLB would take it in).
    let written = write_as(&input, &FitRequest::default(), Container::Gltf);
    let (before, mut after) = (json_of(&input), json_of(&written.bytes));
    // Take out what the round trip adds; the rest must be what it was, exactly.
    for (i, prim) in after["meshes"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .enumerate()
    {
        let extras = prim["primitives"][0]["extras"].as_object_mut().unwrap();
        assert!(extras.remove("lensfit").is_some(), "mesh {i}");
        assert_eq!(extras.get("author"), Some(&json!("kept")));
    }
    for material in after["materials"].as_array_mut().unwrap() {
        let ext = material["extensions"].as_object_mut().unwrap();
        assert!(ext.remove("KHR_materials_volume").is_some());
    }
    let used = after["extensionsUsed"].as_array_mut().unwrap();
    used.retain(|v| v != "KHR_materials_volume");
    assert_eq!(before, after);
    // The key order of every object is kept too (the text differs only in what was added).
    let text = String::from_utf8(written.bytes.clone()).unwrap();
    let flat: String = text.split_whitespace().collect();
    assert!(
        flat.starts_with(r#"{"asset":{"version":"2.0","generator":"atest","extras""#),
        "{flat:.80}"
    );
}

#[test]
fn buffers_and_their_views_move_into_one_chunk() {
    // Two meshes in two data-URI buffers, written as a GLB: one BIN chunk, every view
    // moved with its buffer, the same triangles read back.
    let (a, b) = (lens(0.4, -0.3, 0.5), lens(0.2, 0.1, 0.9));
    let mut doc: Value = serde_json::from_slice(&gltf_of(&[&a, &b], &[0, 1], None)).unwrap();
    let uri = doc["buffers"][0]["uri"].as_str().unwrap().to_string();
    let bin = base64::engine::general_purpose::STANDARD
        .decode(uri.split_once(",").unwrap().1)
        .unwrap();
    let split = doc["bufferViews"][2]["byteOffset"].as_u64().unwrap() as usize;
    let encode = |b: &[u8]| {
        format!(
            "data:application/octet-stream;base64,{}",
            base64::engine::general_purpose::STANDARD.encode(b)
        )
    };
    doc["buffers"] = json!([
        {"byteLength": split, "uri": encode(&bin[..split])},
        {"byteLength": bin.len() - split, "uri": encode(&bin[split..]), "name": "second"},
    ]);
    for v in 2..4 {
        let at = doc["bufferViews"][v]["byteOffset"].as_u64().unwrap() as usize;
        doc["bufferViews"][v]["buffer"] = json!(1);
        doc["bufferViews"][v]["byteOffset"] = json!(at - split);
    }
    let input = serde_json::to_vec(&doc).unwrap();
    let written = write(&input, &FitRequest::default());
    let out = json_of(&written.bytes);
    assert_eq!(
        out["buffers"].as_array().unwrap().len(),
        1,
        "{}",
        out["buffers"]
    );
    assert!(out["buffers"][0].get("uri").is_none());
    let (before, after) = (
        mesh::load_bytes(&input, mesh::Format::Gltf).unwrap(),
        mesh::load_bytes(&written.bytes, mesh::Format::Glb).unwrap(),
    );
    assert_eq!(before.positions(), after.positions());
    assert_eq!(before.triangles(), after.triangles());
}

#[test]
fn the_written_file_is_its_own_fixed_point() {
    // Writing a written file again changes nothing but the extras it rewrites.
    let m = lens(0.25, 0.1, 0.8);
    let once = glass(&m);
    let twice = write(&once.bytes, &FitRequest::default());
    assert_eq!(once.bytes, twice.bytes);
}

#[test]
fn files_it_cannot_write_are_refused_by_name() {
    let m = lens(0.4, -0.3, 0.6);
    let refused = |bytes: &[u8], stop: &Interrupt| {
        write_lenses(
            bytes,
            Resources::NONE,
            &FitRequest::default(),
            Container::Glb,
            &LoadLimits::UNLIMITED,
            stop,
        )
        .unwrap_err()
    };
    // No transmissive material: nothing to write.
    let err = refused(&mesh::write::write_glb(&m), &Interrupt::default());
    assert!(err.to_string().contains("transmissive"), "{err}");
    // extras that is not an object cannot take `lensfit` (the reader refuses it).
    let err = refused(
        &gltf_of(&[&m], &[0], Some(json!("a string"))),
        &Interrupt::default(),
    );
    assert!(matches!(err, lensfit::Error::Parse { .. }), "{err}");
    // A cancelled request stops.
    let cancelled = Interrupt::new(
        None,
        Some(std::sync::Arc::new(std::sync::atomic::AtomicBool::new(
            true,
        ))),
    );
    let err = refused(&gltf_of(&[&m], &[0], None), &cancelled);
    assert!(matches!(err, lensfit::Error::Interrupted(_)), "{err}");
    assert!(Container::for_path(Path::new("out.png")).is_err());
    // A mesh that is no lens answers what its fit answers.
    let flat = mesh::load_path(&fixture("coplanar.obj")).unwrap();
    let plain = FitRequest::default().fit(&flat).unwrap_err().to_string();
    let err = write_mesh_lenses(
        &flat,
        &FitRequest::default(),
        Container::Glb,
        &Interrupt::default(),
    )
    .unwrap_err();
    assert_eq!(err.to_string(), plain);
}

/// The JSON paths (as `/a/0/b`) at which two documents differ.
fn differences(a: &Value, b: &Value, path: &str, out: &mut Vec<String>) {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for k in x.keys().chain(y.keys().filter(|k| !x.contains_key(*k))) {
                match (x.get(k), y.get(k)) {
                    (Some(u), Some(v)) => differences(u, v, &format!("{path}/{k}"), out),
                    _ => out.push(format!("{path}/{k}")),
                }
            }
        }
        (Value::Array(x), Value::Array(y)) => {
            for i in 0..x.len().max(y.len()) {
                match (x.get(i), y.get(i)) {
                    (Some(u), Some(v)) => differences(u, v, &format!("{path}/{i}"), out),
                    _ => out.push(format!("{path}/{i}")),
                }
            }
        }
        _ if a != b => out.push(path.to_string()),
        _ => {}
    }
}

/// Whether a changed path is one the round trip may change: the volume's thickness (or
/// the whole volume where there was none), the ior, `extras.lensfit` (or `extras` where
/// there were none), the extensions used, and resource URIs embedded.
fn allowed(path: &str) -> bool {
    let parts: Vec<&str> = path.split('/').collect();
    matches!(
        parts.as_slice(),
        ["", "materials", _, "extensions", "KHR_materials_volume", ..]
            | ["", "materials", _, "extensions", "KHR_materials_ior"]
            | ["", "meshes", _, "primitives", _, "extras", "lensfit"]
            | ["", "meshes", _, "primitives", _, "extras"]
            | ["", "extensionsUsed", _]
            | ["", "buffers" | "images", _, "uri"]
            | ["", "materials", _, "doubleSided"]
    )
}

/// What changes besides when a `.gltf` file is written as a GLB: its buffers become the
/// one `BIN` chunk, their views move into it, and its images are read from it.
fn moved_into_the_chunk(path: &str) -> bool {
    let parts: Vec<&str> = path.split('/').collect();
    matches!(
        parts.as_slice(),
        ["", "buffers", ..]
            | ["", "bufferViews", _, "buffer" | "byteOffset"]
            | ["", "bufferViews", _]
            | ["", "images", _, "uri" | "bufferView" | "mimeType"]
    )
}

#[test]
fn the_shared_samples_change_only_in_the_written_fields() {
    let Some(shared) = shared() else { return };
    let samples = crate::common::mesh_files_under(&shared.join("meshes/gltf"));
    assert_eq!(samples.len(), 4, "{samples:?}");
    let out = scratch("samples");
    for sample in &samples {
        for ext in ["glb", "gltf"] {
            let target = out.join(format!(
                "{}.{ext}",
                sample.file_stem().unwrap().to_string_lossy()
            ));
            let run = std::process::Command::new(lensfit_bin())
                .arg("fit")
                .arg(sample)
                .arg("--write-gltf")
                .arg(&target)
                .output()
                .unwrap();
            assert!(
                run.status.success(),
                "{}: {}",
                sample.display(),
                String::from_utf8_lossy(&run.stderr)
            );
            let report: Value = serde_json::from_slice(&run.stdout).unwrap();
            assert!(!report["primitives"].as_array().unwrap().is_empty());
            let (before, after) = (
                json_of(&std::fs::read(sample).unwrap()),
                json_of(&std::fs::read(&target).unwrap()),
            );
            let mut changed = Vec::new();
            differences(&before, &after, "", &mut changed);
            let repacked = ext == "glb" && sample.extension().is_none_or(|e| e != "glb");
            let bad: Vec<&String> = changed
                .iter()
                .filter(|p| !(allowed(p) || repacked && moved_into_the_chunk(p)))
                .collect();
            assert!(bad.is_empty(), "{}: {bad:?}", target.display());
            // It reads back (the gltf crate's validation) to the same triangles.
            let (a, b) = (
                mesh::load_path(sample).unwrap(),
                mesh::load_path(&target).unwrap(),
            );
            assert_eq!(a.triangles(), b.triangles(), "{}", target.display());
            assert_eq!(a.positions(), b.positions(), "{}", target.display());
        }
    }
}

#[test]
fn the_cli_writes_an_obj_as_glass_and_refuses_other_extensions() {
    let out = scratch("cli");
    let target = out.join("biconvex.glb");
    let run = std::process::Command::new(lensfit_bin())
        .args(["fit", "--ior", "1.6", "--write-gltf"])
        .arg(&target)
        .arg(fixture("biconvex.obj"))
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let doc = json_of(&std::fs::read(&target).unwrap());
    assert_eq!(
        doc["materials"][0]["extensions"]["KHR_materials_ior"]["ior"],
        json!(1.6)
    );
    let report: Value = serde_json::from_slice(&run.stdout).unwrap();
    let thickness = report["primitives"][0]["thickness"].as_f64().unwrap();
    assert_eq!(volume_thickness(&doc, 0), thickness);
    let bad = std::process::Command::new(lensfit_bin())
        .args(["fit", "--write-gltf"])
        .arg(out.join("x.png"))
        .arg(fixture("biconvex.obj"))
        .output()
        .unwrap();
    assert_eq!(
        bad.status.code(),
        Some(65),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    assert!(String::from_utf8_lossy(&bad.stderr).contains(".glb or .gltf"));
    assert!(!out.join("x.png").exists());
}

#[test]
fn the_khronos_thicknesses_are_measured_back() {
    // The Khronos samples' authors typed the thickness of their blocks and spheres by
    // hand; the fit measures the same, to f32 rounding (1e-6 relative). AttenuationTest's
    // row of five blocks under a thickness texture gets its thickest (the factor is the
    // texture's scale).
    let Some(shared) = shared() else { return };
    for (rel, fitted) in [
        ("meshes/gltf/AttenuationTest/AttenuationTest.glb", 11),
        (
            "meshes/gltf/TransmissionRoughnessTest/TransmissionRoughnessTest.glb",
            5,
        ),
    ] {
        let bytes = std::fs::read(shared.join(rel)).unwrap();
        let written = write(&bytes, &FitRequest::default());
        assert_eq!(written.report.primitives.len(), fitted, "{rel}");
        let before = json_of(&bytes);
        for p in &written.report.primitives {
            let typed = volume_thickness(&before, p.material);
            assert!(
                (p.thickness - typed).abs() <= 1e-6 * typed,
                "{rel}: material {}: typed {typed}, measured {}",
                p.material,
                p.thickness
            );
        }
    }
}
