//! lensfit's fuzz harnesses: one function per target, each taking the fuzzer's bytes.
//!
//! A harness feeds the bytes to lensfit as a user would and panics only when lensfit
//! breaks a promise: a panic of its own, an answer holding a number that is not finite,
//! a trace answer whose direction is not a unit vector, a fit with more domains than it
//! was allowed. Typed errors are the expected answer to most inputs and pass.
//!
//! The same file is compiled into lensfit's test suite (`tests/it/fuzz_corpus.rs`),
//! which replays the committed seed and regression corpora through it, so every crash
//! the fuzzer found stays a test without AFL++.

use std::time::{Duration, Instant};

use lensfit::api::gltf as gltf_out;
use lensfit::api::request::FitRequest;
use lensfit::api::trace;
use lensfit::interrupt::Interrupt;
use lensfit::math::Vec3;
use lensfit::mesh::topology::components;
use lensfit::mesh::{self, Format, LoadLimits, Mesh};
use lensfit::render::scene::{RefuseFiles, Scene, SceneLimits};
use lensfit::render::{Prepared, RenderOptions};

/// The fuzz targets, by the name `scripts/fuzz.sh` and the corpus folders use.
pub const TARGETS: [&str; 6] = ["obj", "ply", "gltf", "scene", "trace", "fit"];

/// Runs the harness of `target` on `data`; `false` when no target has that name.
pub fn run(target: &str, data: &[u8]) -> bool {
    match target {
        "obj" => obj(data),
        "ply" => ply(data),
        "gltf" => gltf(data),
        "scene" => scene(data),
        "trace" => trace_lines(data),
        "fit" => fit(data),
        _ => return false,
    }
    true
}

/// Loader limits small enough that an input cannot make a harness slow by its counts
/// alone (the loaders check declared counts against them before allocating).
const LOAD_LIMITS: LoadLimits = LoadLimits {
    max_vertices: 1 << 16,
    max_triangles: 1 << 16,
};

/// A loaded mesh must be what [`Mesh`] promises: finite positions, in-range triangles.
fn check_mesh(m: &Mesh) {
    assert!(!m.triangles().is_empty(), "a mesh without triangles loaded");
    let n = m.positions().len();
    for p in m.positions() {
        assert!(p.iter().all(|c| c.is_finite()), "non-finite position {p:?}");
    }
    for t in m.triangles() {
        assert!(
            t.iter().all(|&i| (i as usize) < n),
            "index out of range {t:?}"
        );
    }
    if let Some(ior) = m.ior() {
        assert!(ior.is_finite() && ior >= 1.0, "mesh ior {ior}");
    }
}

fn load(data: &[u8], format: Format) {
    if let Ok(m) = mesh::load_bytes_with(data, format, &LOAD_LIMITS) {
        check_mesh(&m);
    }
}

/// The OBJ loader on any bytes.
pub fn obj(data: &[u8]) {
    load(data, Format::Obj);
}

/// The PLY loader (ASCII and binary) on any bytes.
pub fn ply(data: &[u8]) {
    load(data, Format::Ply);
}

/// The glTF and GLB loader (it tells the containers apart by their bytes) on any bytes,
/// also through format detection as an `application/octet-stream` upload.
///
/// Then the round trip (`?output=gltf`): the file written from an input that loads must
/// load too, each thickness written must be finite and not negative, and writing the
/// written file again must give the same bytes.
pub fn gltf(data: &[u8]) {
    load(data, Format::Glb);
    if let Ok(format) = Format::detect(Some("application/octet-stream"), data) {
        assert!(
            format != Format::Glb || data.starts_with(b"glTF"),
            "GLB detected without its magic"
        );
    }
    let write = |bytes: &[u8]| {
        let stop = Interrupt::new(Some(Instant::now() + Duration::from_secs(5)), None);
        gltf_out::write_lenses(
            bytes,
            gltf_out::Resources::NONE,
            &FitRequest::default(),
            gltf_out::Container::Glb,
            &LOAD_LIMITS,
            &stop,
        )
    };
    if let Ok(written) = write(data) {
        for p in &written.report.primitives {
            assert!(
                p.thickness.is_finite() && p.thickness >= 0.0,
                "thickness {}",
                p.thickness
            );
        }
        if mesh::gltf::load_bytes(data, &LOAD_LIMITS).is_ok()
            && let Err(e) = mesh::gltf::load_bytes(&written.bytes, &LOAD_LIMITS)
        {
            panic!("the input loads, the file written from it does not: {e}");
        }
        if let Ok(again) = write(&written.bytes) {
            assert!(
                again.bytes == written.bytes,
                "writing a written file changed it"
            );
        }
    }
}

/// Scene limits a few times smaller than the server's: every stage stays small.
fn scene_limits() -> SceneLimits {
    SceneLimits {
        max_pixels: 64 * 64,
        max_spp: 4,
        max_samples: 64 * 64 * 4,
        max_objects: 8,
        max_triangles: 1 << 15,
        max_env_resolution: 256,
        max_env_texels: 1 << 21,
        max_depth: 8,
        max_domains: 4,
    }
}

/// Scene JSON through parsing, validation and the render's preparation (tessellation,
/// fits and lens domains, environment maps), with small limits; no frame is rendered.
/// File references are refused, as by the server.
pub fn scene(data: &[u8]) {
    let Ok(scene) = Scene::from_json(data, &scene_limits(), &RefuseFiles) else {
        return;
    };
    let options = RenderOptions {
        tessellation: (8, 16),
        // A backstop only: preparation under these limits takes milliseconds, and
        // one that runs into the deadline is the fuzzer's to report as slow.
        deadline: Some(Instant::now() + Duration::from_secs(5)),
        ..RenderOptions::default()
    };
    let _ = Prepared::new(&scene, &options);
}

/// `lensfit trace` lines: every line gets one JSON answer line, and every traced answer
/// is finite with a unit direction.
pub fn trace_lines(data: &[u8]) {
    let mut out = Vec::new();
    let summary = trace::stream(data, &mut out).expect("writing into a Vec cannot fail");
    let answers: Vec<&[u8]> = out
        .split(|&b| b == b'\n')
        .filter(|l| !l.is_empty())
        .collect();
    assert_eq!(answers.len() as u64, summary.lines, "one answer per line");
    for line in answers {
        let value: serde_json::Value = serde_json::from_slice(line)
            .unwrap_or_else(|e| panic!("answer is not JSON ({e}): {line:?}"));
        if value.get("error").is_some() {
            continue;
        }
        let reply: trace::TraceReply = serde_json::from_value(value)
            .unwrap_or_else(|e| panic!("answer is not a trace reply ({e})"));
        let d = reply.direction;
        assert!(
            reply.height.iter().chain(d.iter()).all(|v| v.is_finite()),
            "non-finite answer {reply:?}"
        );
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        assert!(
            (norm - 1.0).abs() < 1e-9,
            "direction of length {norm}: {reply:?}"
        );
    }
}

/// Little-endian reader over the fuzzer's bytes; zeros once they run out.
struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn u8(&mut self) -> u8 {
        match self.0.split_first() {
            Some((&b, rest)) => {
                self.0 = rest;
                b
            }
            None => 0,
        }
    }

    fn i16(&mut self) -> i16 {
        i16::from_le_bytes([self.u8(), self.u8()])
    }
}

/// A mesh of up to 32 vertices and as many triangles as the bytes hold, from the
/// fuzzer's bytes: a scale (a power of two from 2⁻¹⁰⁸⁰ to 2¹⁰¹⁶, so that tiny and huge
/// meshes are reached), then 16-bit coordinates times the scale (clamped finite), then
/// triangles of three vertex indices each.
fn fuzzed_mesh(b: &mut Bytes) -> Option<Mesh> {
    let scale = 2f64.powi((i32::from(b.u8()) - 135) * 8);
    let vertices = usize::from(b.u8() % 30) + 3;
    let positions: Vec<Vec3> = (0..vertices)
        .map(|_| {
            let mut c = || (f64::from(b.i16()) * scale).clamp(-f64::MAX, f64::MAX);
            Vec3::new(c(), c(), c())
        })
        .collect();
    let mut triangles = Vec::new();
    while !b.0.is_empty() {
        let mut i = || u32::from(b.u8()) % vertices as u32;
        triangles.push([i(), i(), i()]);
    }
    Mesh::new(positions, triangles).ok()
}

/// A fit answer must be finite, and a decomposition within its domain limit.
fn check_fit(response: &lensfit::api::fit::FitResponse, max_domains: Option<usize>) {
    assert_eq!(
        response.first_non_finite(),
        None,
        "a non-finite number in a fit"
    );
    let json = serde_json::to_value(response).expect("a fit serialises");
    let domains = json["domains"].as_array().map_or(0, Vec::len);
    assert!(domains >= 1, "a fit without a domain: {json}");
    if let Some(k) = max_domains {
        assert!(domains <= k, "{domains} domains for a limit of {k}");
    }
}

/// `fit` on arbitrary finite meshes: one lens per solid (no budget), then lens domains
/// under a small `max_domains`, with an index and an incident direction from the
/// bytes.
pub fn fit(data: &[u8]) {
    let mut b = Bytes(data);
    let flags = b.u8();
    let ior = [1.5, 1.0001, 3.0, 1e-3, 100.0, 1.33, 1e6, 1.9][usize::from(flags & 7)];
    let incident = (flags & 8 != 0).then(|| Vec3::new(0.1, -0.2, 1.0));
    let max_domains = usize::from(flags >> 6) + 1;
    let tolerance = if flags & 16 != 0 { 0.01 } else { 0.2 };
    let Some(mesh) = fuzzed_mesh(&mut b) else {
        return;
    };
    check_mesh(&mesh);
    let one = FitRequest {
        ior: Some(ior),
        incident,
        ..FitRequest::default()
    };
    // Without a budget: one lens per separate solid.
    if let Ok(response) = one.fit(&mesh) {
        check_fit(&response, Some(components(&mesh).len().max(1)));
    }
    let domains = FitRequest {
        tolerance: Some(tolerance),
        max_domains: Some(max_domains),
        assignments: flags & 32 != 0,
        ..one
    };
    let stop = Interrupt::new(Some(Instant::now() + Duration::from_secs(5)), None);
    if let Ok((response, _)) = domains.fit_domains_until(&mesh, &stop) {
        check_fit(&response, Some(max_domains));
    }
}
