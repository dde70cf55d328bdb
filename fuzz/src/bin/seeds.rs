//! Writes the derived seed corpus of every fuzz target into `OUT/<target>/`: small
//! pieces of the meshes in `fixtures/` and in the shared mesh folder, written in each
//! format lensfit reads, the heads of the shared files as they are, and scenes and
//! trace lines built around them. Nothing derived is committed; `scripts/fuzz.sh`
//! runs this before each run.
//!
//! Usage: `seeds OUT FIXTURES [SHARED_MESHES]`

use std::fs;
use std::path::{Path, PathBuf};

use lensfit::mesh::r#gen::{self, LensSpec};
use lensfit::mesh::{self, Mesh, write};

/// Most triangles in a piece of a mesh written as a seed: AFL++ works best on inputs
/// of a few hundred bytes to a few kilobytes.
const PIECE_TRIANGLES: usize = 24;
/// Most bytes of a shared file's head kept as a seed.
const HEAD_BYTES: usize = 2048;

fn main() {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let [out, fixtures, rest @ ..] = args.as_slice() else {
        eprintln!("usage: seeds OUT FIXTURES [SHARED_MESHES]");
        std::process::exit(2);
    };
    let mut sources = mesh_files(fixtures);
    if let Some(shared) = rest.first() {
        sources.extend(mesh_files(shared));
    }
    let mut seeds = Seeds::new(out);
    let mut pieces = Vec::new();
    for path in &sources {
        let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("mesh");
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        if let Ok(bytes) = fs::read(path) {
            let target = match ext {
                "obj" => Some("obj"),
                "ply" => Some("ply"),
                "gltf" | "glb" => Some("gltf"),
                _ => None,
            };
            if let Some(target) = target {
                seeds.add(target, &format!("head-{name}.{ext}"), head(&bytes));
            }
        }
        match mesh::load_path(path) {
            Ok(m) => pieces.push((name.to_string(), m)),
            Err(e) => eprintln!("seeds: skipping {}: {e}", path.display()),
        }
    }
    let lens = LensSpec {
        rho1: 0.5,
        rho2: -0.25,
        thickness: 0.6,
        aperture: 1.0,
    };
    if let Ok(m) = r#gen::lens(&lens, 2, 6) {
        pieces.push(("gen-lens".into(), m));
    }
    if let Ok(m) = r#gen::sphere(1.0, 3, 6) {
        pieces.push(("gen-sphere".into(), m));
    }
    for (name, m) in &pieces {
        let Some(p) = piece(m, PIECE_TRIANGLES) else {
            continue;
        };
        seeds.add(
            "obj",
            &format!("{name}.obj"),
            write::write_obj(&p).into_bytes(),
        );
        let glb = write::write_glb(&p);
        seeds.add("gltf", &format!("{name}.gltf"), glb_as_gltf(&glb));
        seeds.add("gltf", &format!("{name}.glb"), glb);
        // Clear glass: the round trip writes its thickness back.
        seeds.add(
            "gltf",
            &format!("{name}-glass.glb"),
            write::write_glass_glb(&p),
        );
        for encoding in [Ply::Ascii, Ply::Little, Ply::Big] {
            seeds.add(
                "ply",
                &format!("{name}-{encoding:?}.ply"),
                ply(&p, encoding),
            );
        }
        if let Some(small) = piece(m, 12) {
            let obj = write::write_obj(&small);
            seeds.add(
                "scene",
                &format!("{name}.json"),
                mesh_scene(&obj).into_bytes(),
            );
        }
        if let Some(fit) = piece_within(m, 32) {
            seeds.add("fit", &format!("{name}.bin"), fit_seed(&fit));
        }
    }
    let demo = fixtures.join("demo-scene.json");
    if let Ok(bytes) = fs::read(&demo) {
        seeds.add("scene", "demo-scene.json", bytes);
    }
    for (i, scene) in environment_scenes().iter().enumerate() {
        seeds.add(
            "scene",
            &format!("environment-{i}.json"),
            scene.clone().into_bytes(),
        );
    }
    seeds.add("trace", "lines.jsonl", trace_lines().into_bytes());
    eprintln!("seeds: {} files in {}", seeds.count, out.display());
}

struct Seeds {
    out: PathBuf,
    count: usize,
}

impl Seeds {
    fn new(out: &Path) -> Seeds {
        Seeds {
            out: out.to_path_buf(),
            count: 0,
        }
    }

    fn add(&mut self, target: &str, name: &str, bytes: Vec<u8>) {
        let dir = self.out.join(target);
        let written = fs::create_dir_all(&dir).and_then(|()| fs::write(dir.join(name), bytes));
        match written {
            Ok(()) => self.count += 1,
            Err(e) => eprintln!("seeds: cannot write {}/{name}: {e}", dir.display()),
        }
    }
}

/// Every mesh file (by extension) under `dir`, recursively, sorted.
fn mesh_files(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = fs::read_dir(dir) else {
        eprintln!("seeds: no folder {}", dir.display());
        return Vec::new();
    };
    let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    paths.sort();
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            out.extend(mesh_files(&p));
        } else if p
            .extension()
            .and_then(|e| e.to_str())
            .and_then(mesh::Format::from_extension)
            .is_some()
        {
            out.push(p);
        }
    }
    out
}

/// The first bytes of a file, cut at a line end where there is one.
fn head(bytes: &[u8]) -> Vec<u8> {
    if bytes.len() <= HEAD_BYTES {
        return bytes.to_vec();
    }
    let cut = &bytes[..HEAD_BYTES];
    match cut.iter().rposition(|&b| b == b'\n') {
        Some(i) if i > HEAD_BYTES / 2 => cut[..=i].to_vec(),
        _ => cut.to_vec(),
    }
}

/// The first `n` triangles of `m` and the vertices they use, renumbered.
fn piece(m: &Mesh, n: usize) -> Option<Mesh> {
    let mut map = std::collections::HashMap::new();
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    for t in m.triangles().iter().take(n) {
        let t = t.map(|i| {
            *map.entry(i).or_insert_with(|| {
                positions.push(m.positions()[i as usize]);
                positions.len() as u32 - 1
            })
        });
        triangles.push(t);
    }
    Mesh::new(positions, triangles).ok()
}

/// The longest run of first triangles of `m` that uses at most `vertices` vertices.
fn piece_within(m: &Mesh, vertices: usize) -> Option<Mesh> {
    let mut used = std::collections::HashSet::new();
    let mut n = 0;
    for t in m.triangles() {
        let mut next = used.clone();
        next.extend(t.iter().copied());
        if next.len() > vertices {
            break;
        }
        used = next;
        n += 1;
    }
    piece(m, n)
}

/// The GLB's JSON with its `BIN` chunk moved into a `data:` URI.
fn glb_as_gltf(glb: &[u8]) -> Vec<u8> {
    let u32_at = |i: usize| {
        glb.get(i..i + 4)
            .map_or(0, |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    };
    let json_len = u32_at(12);
    let bin_start = 20 + json_len;
    let bin_len = u32_at(bin_start);
    let (Some(json), Some(bin)) = (
        glb.get(20..bin_start),
        glb.get(bin_start + 8..bin_start + 8 + bin_len),
    ) else {
        return Vec::new();
    };
    let Ok(mut doc) = serde_json::from_slice::<serde_json::Value>(json) else {
        return Vec::new();
    };
    doc["buffers"][0]["uri"] = serde_json::Value::from(format!(
        "data:application/octet-stream;base64,{}",
        base64(bin)
    ));
    serde_json::to_vec(&doc).unwrap_or_default()
}

fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0),
            *chunk.get(2).unwrap_or(&0),
        ];
        let n = u32::from(b[0]) << 16 | u32::from(b[1]) << 8 | u32::from(b[2]);
        for k in 0..4 {
            if k <= chunk.len() {
                s.push(ALPHABET[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

#[derive(Clone, Copy, Debug)]
enum Ply {
    Ascii,
    Little,
    Big,
}

/// The mesh as PLY, float positions and `uchar int` face lists.
fn ply(m: &Mesh, encoding: Ply) -> Vec<u8> {
    let format = match encoding {
        Ply::Ascii => "ascii",
        Ply::Little => "binary_little_endian",
        Ply::Big => "binary_big_endian",
    };
    let mut out = format!(
        "ply\nformat {format} 1.0\ncomment lensfit seed\nelement vertex {}\nproperty float x\n\
         property float y\nproperty float z\nelement face {}\n\
         property list uchar int vertex_indices\nend_header\n",
        m.positions().len(),
        m.triangles().len()
    )
    .into_bytes();
    let f32s = |out: &mut Vec<u8>, v: f32| match encoding {
        Ply::Ascii => out.extend_from_slice(format!("{v} ").as_bytes()),
        Ply::Little => out.extend_from_slice(&v.to_le_bytes()),
        Ply::Big => out.extend_from_slice(&v.to_be_bytes()),
    };
    for p in m.positions() {
        for c in p.iter() {
            f32s(&mut out, *c as f32);
        }
        if let Ply::Ascii = encoding {
            out.push(b'\n');
        }
    }
    for t in m.triangles() {
        match encoding {
            Ply::Ascii => {
                out.extend_from_slice(format!("3 {} {} {}\n", t[0], t[1], t[2]).as_bytes())
            }
            Ply::Little | Ply::Big => {
                out.push(3);
                for &i in t {
                    let i = i as i32;
                    out.extend_from_slice(&match encoding {
                        Ply::Big => i.to_be_bytes(),
                        _ => i.to_le_bytes(),
                    });
                }
            }
        }
    }
    out
}

/// The `fit` target's encoding of a mesh of at most 32 vertices: flags, the scale
/// exponent, the vertex count, 16-bit coordinates and the triangles (see
/// `lensfit_fuzz::fit`).
fn fit_seed(m: &Mesh) -> Vec<u8> {
    let extent = m
        .positions()
        .iter()
        .flat_map(|p| p.iter().map(|c| c.abs()))
        .fold(0.0f64, f64::max)
        .max(f64::MIN_POSITIVE);
    // Coordinates become i16 · 2^(8·(s − 135)); choose s so that the extent is near 2^14.
    let e = ((extent.log2() - 14.0) / 8.0).ceil() as i32;
    let s = (e + 135).clamp(0, 255);
    let scale = 2f64.powi((s - 135) * 8);
    let mut out = vec![0u8, s as u8, (m.positions().len() - 3) as u8];
    for p in m.positions() {
        for c in p.iter() {
            let q = (c / scale).round().clamp(-32768.0, 32767.0) as i16;
            out.extend_from_slice(&q.to_le_bytes());
        }
    }
    for t in m.triangles() {
        out.extend(t.iter().map(|&i| i as u8));
    }
    out
}

const CAMERA: &str = r#""camera": {"position": [0, 0.4, 6], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 30, "width": 32, "height": 24}"#;

/// A scene holding `obj` inline, split into lens domains.
fn mesh_scene(obj: &str) -> String {
    let obj = serde_json::to_string(obj).unwrap_or_default();
    format!(
        r#"{{{CAMERA}, "objects": [{{"shape": {{"mesh": {{"obj": {obj}, "scale": 1.0, "translate": [0, 0, 0], "domains": {{"tolerance": 0.05, "max_domains": 2}}}}}}, "material": {{"glass": {{"ior": 1.5}}}}}}], "refraction": "exact-lens"}}"#
    )
}

/// One pixel, as a PNG.
const PNG_1X1: &str = "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNk+M9QDwADhgGAWjR9awAAAABJRU5ErkJggg==";

/// Scenes with each kind of environment, material and shape.
fn environment_scenes() -> Vec<String> {
    let lens = r#"{"shape": {"lens": {"rho1": 0.5, "rho2": -0.5, "thickness": 0.6, "aperture": 1.0, "center": [0, 0, 0], "axis": [0, 0, -1]}}, "material": {"glass": {"ior": 1.5, "kay_greenberg": {"kmin": 0.1, "kmax": 0.9, "m": 2}}}}"#;
    let ball = r#"{"shape": {"sphere": {"center": [1, 0, 0], "radius": 0.5}}, "material": {"opaque": {"color": [0.8, 0.2, 0.1], "specular": 0.3, "shininess": 20}}}"#;
    let faces = ["px", "nx", "py", "ny", "pz", "nz"]
        .map(|f| format!(r#""{f}": "data:image/png;base64,{PNG_1X1}""#))
        .join(", ");
    [
        format!(
            r#"{{{CAMERA}, "environment": {{"kind": "grid", "resolution": 16}}, "objects": [{lens}], "refraction": "paraxial-lens", "spp": 2}}"#
        ),
        format!(
            r#"{{{CAMERA}, "environment": {{"kind": "cube", "faces": {{{faces}}}}}, "objects": [{lens}, {ball}], "refraction": "kay-greenberg", "fresnel": true}}"#
        ),
        format!(
            r#"{{{CAMERA}, "environment": {{"kind": "equirect", "image": "{PNG_1X1}"}}, "objects": [{lens}], "refraction": "single-interface", "prefilter": false}}"#
        ),
        format!(
            r#"{{{CAMERA}, "environment": {{"kind": "scene", "resolution": 8, "background": {{"kind": "grid", "resolution": 8}}}}, "objects": [{lens}, {ball}], "refraction": "ray-traced", "max_depth": 3, "lights": [{{"direction": [0, 1, 0], "color": [1, 1, 1]}}], "ambient": [0.1, 0.1, 0.1]}}"#
        ),
    ]
    .to_vec()
}

/// Trace lines of each model and each outcome, and a few that are wrong.
fn trace_lines() -> String {
    let line = |rho1: f64, rho2: f64, t: f64, ior: f64, h: f64, model: &str| {
        format!(
            r#"{{"lens": {{"rho1": {rho1}, "rho2": {rho2}, "thickness": {t}, "ior": {ior}, "aperture": 1.0}}, "ray": {{"height": [0, {h}], "direction": [0, 0.1, 1]}}, "model": "{model}"}}"#
        )
    };
    let lines = [
        line(0.5, -0.5, 0.6, 1.5, 0.1, "exact"),
        line(0.5, -0.5, 0.6, 1.5, 0.1, "paraxial"),
        line(2.0, -2.0, 0.2, 1.9, 0.45, "exact"),
        line(0.5, -0.5, 0.6, 1.5, 3.0, "exact"),
        line(1e300, -1.0, 1.0, 1e155, 1e155, "exact"),
        r#"{"lens": {"rho1": 1, "rho2": -1, "thickness": 0.2, "ior": 1.5, "aperture": null}, "ray": {"height": [0, 0.1], "direction": [0, 0, 1]}}"#.to_string(),
        "not json".to_string(),
        String::new(),
    ];
    lines.join("\n")
}
