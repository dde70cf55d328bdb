//! Loading and analysing a 1M-vertex (2M-triangle) sphere written as OBJ, the size
//! `lensfit fit` must handle well under 0.3 s. `cargo bench --bench mesh_load`.

use std::path::PathBuf;
use std::sync::OnceLock;

use lensfit::math::Vec3;
use lensfit::mesh::{self, Format, Mesh, NormalOptions};

fn main() {
    divan::main();
}

/// A UV sphere of `rings × segments` quads; 999 × 1001 gives 1,000,001 vertices.
fn sphere(rings: usize, segments: usize) -> Mesh {
    use std::f64::consts::PI;
    let mut p = vec![Vec3::new(0.0, 0.0, 1.0)];
    for i in 1..rings {
        let theta = PI * i as f64 / rings as f64;
        for j in 0..segments {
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
    let row = |i: usize, j: usize| (1 + (i - 1) * segments + j % segments) as u32;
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
    Mesh::new(p, t).expect("the generated sphere is valid")
}

fn big_obj() -> &'static (PathBuf, Mesh) {
    static FILE: OnceLock<(PathBuf, Mesh)> = OnceLock::new();
    FILE.get_or_init(|| {
        let m = sphere(1_000, 1_000);
        let path = std::env::temp_dir().join("lensfit-bench-sphere-1m.obj");
        std::fs::write(&path, mesh::write_obj(&m)).expect("writable temp dir");
        (path, m)
    })
}

#[divan::bench(sample_count = 10)]
fn load_path_obj_1m(bencher: divan::Bencher) {
    let (path, _) = big_obj();
    bencher.bench(|| mesh::load_path(path).expect("loads"));
}

#[divan::bench(sample_count = 10)]
fn parse_obj_bytes_1m(bencher: divan::Bencher) {
    let (path, _) = big_obj();
    let bytes = std::fs::read(path).expect("readable");
    bencher.bench(|| mesh::load_bytes(&bytes, Format::Obj).expect("loads"));
}

#[divan::bench(sample_count = 5)]
fn tobj_load_1m(bencher: divan::Bencher) {
    let (path, _) = big_obj();
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
    };
    bencher.bench(|| tobj::load_obj(path, &options).expect("loads"));
}

#[divan::bench(sample_count = 10)]
fn stats_1m(bencher: divan::Bencher) {
    let (_, m) = big_obj();
    bencher.bench(|| m.stats());
}

#[divan::bench(sample_count = 10)]
fn weld_1m(bencher: divan::Bencher) {
    let (_, m) = big_obj();
    bencher.bench(|| mesh::weld_by_position(m));
}

#[divan::bench(sample_count = 5)]
fn shading_normals_1m(bencher: divan::Bencher) {
    let (_, m) = big_obj();
    bencher.bench(|| mesh::shading_normals(m, &NormalOptions::default()).expect("valid options"));
}

#[divan::bench(sample_count = 5)]
fn write_obj_1m(bencher: divan::Bencher) {
    let (_, m) = big_obj();
    bencher.bench(|| mesh::write_obj(m));
}
