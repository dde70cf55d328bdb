//! The single-lens fit of a 1M-vertex lens mesh, and the OBJ load in front of it.
//!
//! `cargo bench --bench fit` (release). The mesh is a biconvex lens generated in
//! memory (500 rings × 1000 segments per cap: 1,000,002 vertices on the caps plus the
//! rim cylinder's rings); the load benchmark parses the same mesh written as OBJ text.

use std::sync::OnceLock;

use divan::Bencher;
use lensfit::fit::{FitConfig, fit_lens};
use lensfit::mesh::r#gen::{self, LensSpec};
use lensfit::mesh::{Format, Mesh, load_bytes, write::write_obj};

fn main() {
    divan::main();
}

fn lens_1m() -> &'static Mesh {
    static MESH: OnceLock<Mesh> = OnceLock::new();
    MESH.get_or_init(|| {
        let spec = LensSpec {
            rho1: 0.5,
            rho2: -0.4,
            thickness: 0.7,
            aperture: 1.0,
        };
        r#gen::lens(&spec, 500, 1000).expect("valid lens")
    })
}

fn obj_1m() -> &'static str {
    static TEXT: OnceLock<String> = OnceLock::new();
    TEXT.get_or_init(|| write_obj(lens_1m()))
}

/// `fit_lens` on the loaded 1M-vertex mesh, single-threaded.
#[divan::bench(sample_count = 10)]
fn fit_1m_vertices(bencher: Bencher) {
    let mesh = lens_1m();
    let cfg = FitConfig::default();
    bencher.bench(|| fit_lens(divan::black_box(mesh), &cfg).expect("fits"));
}

/// Parsing the same mesh from OBJ text (tobj, f64 positions) and validating it.
#[divan::bench(sample_count = 5)]
fn load_obj_1m_vertices(bencher: Bencher) {
    let text = obj_1m();
    bencher.bench(|| load_bytes(divan::black_box(text.as_bytes()), Format::Obj).expect("parses"));
}

/// Mesh statistics (closedness, bounds) of the same mesh, as `lensfit fit` prints them.
#[divan::bench(sample_count = 10)]
fn stats_1m_vertices(bencher: Bencher) {
    let mesh = lens_1m();
    bencher.bench(|| divan::black_box(mesh).stats());
}
