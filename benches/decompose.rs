//! Lens domains of a 100k-triangle mesh on one core.
//!
//! `cargo bench --bench decompose` (release). The mesh is a closed peanut-shaped solid
//! of revolution generated in memory (two round bulbs joined by a waist, 250 rings ×
//! 200 segments: 100,000 triangles). At the default budget (0.01 rad, 256 domains) the
//! search runs to the limit — the waist's saddle fits no sphere to 0.01 rad — and the
//! joining pass leaves about 245 domains: the bench times the whole search. The
//! decomposition runs in a one-thread rayon pool: the target is under 1 s on one core.

use std::sync::OnceLock;

use divan::Bencher;
use lensfit::decompose::{Budget, decompose};
use lensfit::math::Vec3;
use lensfit::mesh::Mesh;

fn main() {
    divan::main();
}

/// Radius of the peanut at height `z ∈ [−1, 1]`.
fn radius(z: f64) -> f64 {
    (1.0 - z * z).max(0.0).sqrt() * (1.0 - 0.35 * (-(z / 0.25).powi(2)).exp())
}

/// The peanut: `rings` rings of `segments` vertices between two poles, wound outward.
fn peanut(rings: u32, segments: u32) -> Mesh {
    let mut p = Vec::with_capacity((rings * segments + 2) as usize);
    for i in 0..rings {
        let z = -(std::f64::consts::PI * f64::from(i + 1) / f64::from(rings + 1)).cos();
        let r = radius(z);
        for j in 0..segments {
            let phi = std::f64::consts::TAU * f64::from(j) / f64::from(segments);
            p.push(Vec3::new(r * phi.cos(), r * phi.sin(), z));
        }
    }
    let south = p.len() as u32;
    p.push(Vec3::new(0.0, 0.0, -1.0));
    let north = p.len() as u32;
    p.push(Vec3::new(0.0, 0.0, 1.0));
    let at = |i: u32, j: u32| i * segments + j % segments;
    let mut t = Vec::with_capacity((2 * rings * segments) as usize);
    for j in 0..segments {
        t.push([south, at(0, j + 1), at(0, j)]);
        t.push([at(rings - 1, j), at(rings - 1, j + 1), north]);
    }
    for i in 0..rings - 1 {
        for j in 0..segments {
            t.push([at(i, j), at(i, j + 1), at(i + 1, j + 1)]);
            t.push([at(i, j), at(i + 1, j + 1), at(i + 1, j)]);
        }
    }
    Mesh::new(p, t).expect("valid peanut")
}

fn mesh_100k() -> &'static Mesh {
    static MESH: OnceLock<Mesh> = OnceLock::new();
    MESH.get_or_init(|| peanut(250, 200))
}

/// `decompose` at the default budget, single-threaded.
#[divan::bench(sample_count = 5)]
fn decompose_100k_triangles(bencher: Bencher) {
    let mesh = mesh_100k();
    assert_eq!(mesh.triangles().len(), 100_000);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    let budget = Budget::default();
    bencher
        .bench(|| pool.install(|| decompose(divan::black_box(mesh), &budget).expect("decomposes")));
}
