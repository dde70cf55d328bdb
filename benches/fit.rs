//! The single-lens fit of a 1M-vertex lens mesh, and the OBJ load in front of it.
//!
//! `cargo bench --bench fit` (release). The mesh is a biconvex lens generated in
//! memory (500 rings × 1000 segments per cap: 1,000,002 vertices on the caps plus the
//! rim cylinder's rings); the load benchmark parses the same mesh written as OBJ text.
//! A squashed, tilted 108k-triangle lens (every candidate axis scored) is fitted too.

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

/// A rayon pool of `threads` threads, built once per size.
fn pool(threads: usize) -> &'static rayon::ThreadPool {
    static ONE: OnceLock<rayon::ThreadPool> = OnceLock::new();
    static ALL: OnceLock<rayon::ThreadPool> = OnceLock::new();
    let cell = if threads == 1 { &ONE } else { &ALL };
    cell.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("thread pool")
    })
}

/// `fit_lens` on the loaded 1M-vertex mesh on one core (a one-thread pool): the
/// fitter's target is under 200 ms here.
#[divan::bench(sample_count = 10)]
fn fit_1m_vertices_one_core(bencher: Bencher) {
    let mesh = lens_1m();
    let cfg = FitConfig::default();
    let one = pool(1);
    bencher.bench(|| one.install(|| fit_lens(divan::black_box(mesh), &cfg).expect("fits")));
}

/// The same fit on every core (the fit's fixed blocks run in parallel).
#[divan::bench(sample_count = 10)]
fn fit_1m_vertices_all_cores(bencher: Bencher) {
    let mesh = lens_1m();
    let cfg = FitConfig::default();
    let all = pool(0);
    bencher.bench(|| all.install(|| fit_lens(divan::black_box(mesh), &cfg).expect("fits")));
}

/// Parsing the same mesh from OBJ text (the crate's own parallel parser) and
/// validating it, on every core.
#[divan::bench(sample_count = 5)]
fn load_obj_1m_vertices(bencher: Bencher) {
    let text = obj_1m();
    bencher.bench(|| load_bytes(divan::black_box(text.as_bytes()), Format::Obj).expect("parses"));
}

/// The same parse on one core: its CPU time.
#[divan::bench(sample_count = 5)]
fn load_obj_1m_vertices_one_core(bencher: Bencher) {
    let text = obj_1m();
    let one = pool(1);
    bencher.bench(|| {
        one.install(|| load_bytes(divan::black_box(text.as_bytes()), Format::Obj).expect("parses"))
    });
}

/// The same text through tobj (f64 positions, triangulated, one thread) into a mesh:
/// the general-purpose parser the crate's own one replaces.
#[divan::bench(sample_count = 5)]
fn load_obj_1m_vertices_tobj(bencher: Bencher) {
    let text = obj_1m();
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
    };
    bencher.bench(|| {
        let mut reader = divan::black_box(text.as_bytes());
        let (models, _) = tobj::load_obj_buf(&mut reader, &options, |_| {
            Err(tobj::LoadError::OpenFileFailed)
        })
        .expect("parses");
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for model in &models {
            let base = positions.len() as u32;
            positions.extend(
                model
                    .mesh
                    .positions
                    .chunks_exact(3)
                    .map(|c| lensfit::math::Vec3::new(c[0], c[1], c[2])),
            );
            triangles.extend(
                model
                    .mesh
                    .indices
                    .chunks_exact(3)
                    .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
            );
        }
        Mesh::new(positions, triangles).expect("valid")
    });
}

/// Mesh statistics (closedness, bounds) of the same mesh, as `lensfit fit` prints them.
#[divan::bench(sample_count = 10)]
fn stats_1m_vertices(bencher: Bencher) {
    let mesh = lens_1m();
    bencher.bench(|| divan::black_box(mesh).stats());
}

/// The same statistics on one core.
#[divan::bench(sample_count = 10)]
fn stats_1m_vertices_one_core(bencher: Bencher) {
    let mesh = lens_1m();
    let one = pool(1);
    bencher.bench(|| one.install(|| divan::black_box(mesh).stats()));
}

/// The bench mesh of `lensfit render` under the paraxial model: a biconvex lens of
/// 108,192 triangles (74 rings × 336 segments per cap), squashed 12% across and tilted,
/// so its axis is not clear from the eigenvalues and every candidate axis is scored.
fn lens_squashed_108k() -> &'static Mesh {
    static MESH: OnceLock<Mesh> = OnceLock::new();
    MESH.get_or_init(|| {
        let spec = LensSpec {
            rho1: 0.5,
            rho2: -0.45,
            thickness: 0.7,
            aperture: 1.0,
        };
        let lens = r#gen::lens(&spec, 74, 336).expect("valid lens");
        let (cr, sr, cp, sp) = (0.25f64.cos(), 0.25f64.sin(), 0.35f64.cos(), 0.35f64.sin());
        let positions = lens
            .positions()
            .iter()
            .map(|p| {
                let (x, y, z) = (p.x, 0.88 * p.y, p.z);
                let (y1, z1) = (cr * y - sr * z, sr * y + cr * z);
                lensfit::math::Vec3::new(cp * x + sp * z1, y1, -sp * x + cp * z1)
            })
            .collect();
        Mesh::new(positions, lens.triangles().to_vec()).expect("valid mesh")
    })
}

/// `fit_lens` on the squashed, tilted 108k-triangle lens, on every core.
#[divan::bench(sample_count = 200)]
fn fit_squashed_108k_all_cores(bencher: Bencher) {
    let mesh = lens_squashed_108k();
    let cfg = FitConfig::default();
    let all = pool(0);
    bencher.bench(|| all.install(|| fit_lens(divan::black_box(mesh), &cfg).expect("fits")));
}

/// The same fit on one core: its CPU time.
#[divan::bench(sample_count = 100)]
fn fit_squashed_108k_one_core(bencher: Bencher) {
    let mesh = lens_squashed_108k();
    let cfg = FitConfig::default();
    let one = pool(1);
    bencher.bench(|| one.install(|| fit_lens(divan::black_box(mesh), &cfg).expect("fits")));
}

/// A service-sized lens (`lensfit gen lens --rho1 0.5 --rho2 -0.4 --thickness 0.6
/// --aperture 1 --rings 24 --segments N`): 3,200 triangles with 32 segments, 6,400
/// with 64.
fn lens_small(segments: u32) -> &'static Mesh {
    static MESHES: OnceLock<[Mesh; 2]> = OnceLock::new();
    let meshes = MESHES.get_or_init(|| {
        let spec = LensSpec {
            rho1: 0.5,
            rho2: -0.4,
            thickness: 0.6,
            aperture: 1.0,
        };
        [32, 64].map(|s| r#gen::lens(&spec, 24, s).expect("valid lens"))
    });
    &meshes[usize::from(segments != 32)]
}

/// `fit_lens` on a service-sized lens on one core (a one-thread pool): one uncached
/// request's fit in the HTTP service.
#[divan::bench(args = [32, 64], sample_count = 300)]
fn fit_small_lens_one_core(bencher: Bencher, segments: u32) {
    let mesh = lens_small(segments);
    let cfg = FitConfig::default();
    let one = pool(1);
    bencher.bench(|| one.install(|| fit_lens(divan::black_box(mesh), &cfg).expect("fits")));
}

/// The same lens's OBJ text parsed and fitted on one core, as a request carries it.
#[divan::bench(args = [32, 64], sample_count = 300)]
fn load_and_fit_small_lens_one_core(bencher: Bencher, segments: u32) {
    static TEXTS: OnceLock<[String; 2]> = OnceLock::new();
    let texts = TEXTS.get_or_init(|| [32, 64].map(|s| write_obj(lens_small(s))));
    let text = &texts[usize::from(segments != 32)];
    let cfg = FitConfig::default();
    let one = pool(1);
    bencher.bench(|| {
        one.install(|| {
            let mesh = load_bytes(divan::black_box(text.as_bytes()), Format::Obj).expect("parses");
            fit_lens(&mesh, &cfg).expect("fits")
        })
    });
}
