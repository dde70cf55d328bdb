//! Lens domains of the real-glass references, and the way out of the glass through them
//! against the exact trace of the same rays.
//!
//! `cargo bench --bench domains` (release; reads `../shared`). Spot (5,856 triangles) and
//! Igea (268,214) are decomposed at the default budget as a render of them would (probes
//! from a camera 3.2 sizes away, each solid's lens facing it), and one lens per solid as
//! `lensfit fit` does without a flag. `exit_*` lets the inner rays of a 96 × 96 grid of
//! camera rays out of Spot's glass through its default domains, and through the mesh's
//! BVH (the ground truth's tracer), the same rays in the same process.

use std::path::PathBuf;
use std::sync::OnceLock;

use divan::Bencher;
use lensfit::decompose::sheet::Sheets;
use lensfit::decompose::{Budget, Decomposition, Seen, decompose_seen, decompose_with};
use lensfit::fit::FitConfig;
use lensfit::math::Vec3;
use lensfit::mesh::bvh::{Ray, TriangleMesh};
use lensfit::mesh::{Mesh, NormalOptions, shading_normals};
use lensfit::optics::snell::{Refraction, refract};

fn main() {
    divan::main();
}

fn shared(rel: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared");
    assert!(
        dir.join("DESIGN.md").is_file(),
        "the shared reference folder is missing at {}",
        dir.display()
    );
    dir.join(rel)
}

fn spot() -> &'static Mesh {
    static MESH: OnceLock<Mesh> = OnceLock::new();
    MESH.get_or_init(|| {
        lensfit::mesh::load_path(&shared("renders/spot_glass_mesh.obj")).expect("spot loads")
    })
}

fn igea() -> &'static Mesh {
    static MESH: OnceLock<Mesh> = OnceLock::new();
    MESH.get_or_init(|| lensfit::mesh::load_path(&shared("meshes/igea.ply")).expect("igea loads"))
}

/// A camera 3.2 sizes in front of the mesh along −z, as the references place theirs.
fn eye(mesh: &Mesh) -> Vec3 {
    let (lo, hi) = mesh.bounds();
    (lo + hi) * 0.5 + Vec3::z() * 2.0 * (hi - lo).amax()
}

fn seen_decompose(mesh: &Mesh, budget: &Budget) -> Decomposition {
    let e = eye(mesh);
    let (lo, hi) = mesh.bounds();
    let cfg = FitConfig::new(1.5, Some((lo + hi) * 0.5 - e)).expect("config");
    let normals = shading_normals(mesh, &NormalOptions::default()).expect("normals");
    let seen = Seen {
        eye: Some(e),
        facing: true,
        normals: Some(&normals),
        ..Seen::default()
    };
    decompose_seen(mesh, budget, &cfg, &seen).expect("decomposes")
}

#[divan::bench(sample_count = 10)]
fn spot_default_budget(bencher: Bencher) {
    let mesh = spot();
    bencher.bench(|| seen_decompose(divan::black_box(mesh), &Budget::default()));
}

#[divan::bench(sample_count = 10)]
fn spot_one_lens_per_solid(bencher: Bencher) {
    let mesh = spot();
    let cfg = FitConfig::new(1.5, None).expect("config");
    bencher.bench(|| decompose_with(divan::black_box(mesh), &Budget::per_solid(), &cfg));
}

#[divan::bench(sample_count = 3)]
fn igea_default_budget(bencher: Bencher) {
    let mesh = igea();
    bencher.bench(|| seen_decompose(divan::black_box(mesh), &Budget::default()));
}

#[divan::bench(sample_count = 3)]
fn igea_one_lens_per_solid(bencher: Bencher) {
    let mesh = igea();
    let cfg = FitConfig::new(1.5, None).expect("config");
    bencher.bench(|| decompose_with(divan::black_box(mesh), &Budget::per_solid(), &cfg));
}

/// The inner rays of Spot's glass: entry points and directions of a grid of camera rays.
struct Exits {
    sheets: Sheets,
    traced: TriangleMesh,
    rays: Vec<(Vec3, Vec3)>,
}

fn exits() -> &'static Exits {
    static EXITS: OnceLock<Exits> = OnceLock::new();
    EXITS.get_or_init(|| {
        let mesh = spot();
        let d = seen_decompose(mesh, &Budget::default());
        let normals = shading_normals(mesh, &NormalOptions::default()).expect("normals");
        let sheets = Sheets::new(mesh, &d, &normals, 1.5);
        let traced = TriangleMesh::new(mesh, Some(normals)).expect("bvh");
        let (lo, hi) = mesh.bounds();
        let (e, r) = (eye(mesh), 0.5 * (hi - lo).norm());
        let centre = (lo + hi) * 0.5;
        let n = 96;
        let rays = (0..n * n)
            .filter_map(|k| {
                let s = |v: usize| ((v as f64 + 0.5) / n as f64 * 2.0 - 1.0) * r;
                let target = centre + Vec3::new(s(k % n), s(k / n), 0.0);
                let dir = (target - e).normalize();
                let hit = traced.intersect(&Ray::new(e, dir), f64::INFINITY)?;
                match refract(&dir, &hit.ns, 1.0, 1.5) {
                    Refraction::Refracted(t) => Some((hit.p, t.normalize())),
                    Refraction::TotalInternalReflection(_) => None,
                }
            })
            .collect();
        Exits {
            sheets,
            traced,
            rays,
        }
    })
}

#[divan::bench]
fn exit_through_sheets(bencher: Bencher) {
    let x = exits();
    bencher.bench(|| {
        x.rays
            .iter()
            .map(|(p, d)| x.sheets.leave(p, d, 65).direction.x)
            .sum::<f64>()
    });
}

/// The same way out, traced exactly: refract (or reflect under total internal
/// reflection) at every face met until the ray is in the air with nothing ahead.
fn trace_out(tm: &TriangleMesh, p: Vec3, d: Vec3) -> Vec3 {
    let (mut p, mut d) = (p, d);
    for _ in 0..65 {
        let Some(hit) = tm.intersect(&Ray::new(p + d * 1e-9, d), f64::INFINITY) else {
            return d;
        };
        let (from, to) = if d.dot(&hit.ng) < 0.0 {
            (1.0, 1.5)
        } else {
            (1.5, 1.0)
        };
        d = match refract(&d, &hit.ns, from, to) {
            Refraction::Refracted(t) | Refraction::TotalInternalReflection(t) => t.normalize(),
        };
        p = hit.p;
    }
    d
}

#[divan::bench]
fn exit_traced_through_the_mesh(bencher: Bencher) {
    let x = exits();
    bencher.bench(|| {
        x.rays
            .iter()
            .map(|&(p, d)| trace_out(&x.traced, p, d).x)
            .sum::<f64>()
    });
}
