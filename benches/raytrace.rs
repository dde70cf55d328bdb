//! The ground-truth tracer's cost: frames of an analytic glass ball and lens, and of a
//! ~100k-triangle tessellated glass ball through the BVH, with Fresnel off (one path
//! per sample) and on (branching), plus BVH construction.
//!
//! Run with `cargo bench --bench raytrace`.

use divan::Bencher;
use divan::counter::ItemsCount;
use lensfit::envmap::Environment;
use lensfit::math::Vec3;
use lensfit::mesh::r#gen;
use lensfit::render::camera::Camera;
use lensfit::render::raytrace::{
    LensSolid, Material, RenderSettings, Sphere, TraceObject, TraceOptions, TraceScene, TraceShape,
    TriangleMesh, render,
};
use lensfit::render::scene::CameraSpec;

fn main() {
    divan::main();
}

const SIZE: u32 = 128;

fn camera() -> Camera {
    Camera::new(&CameraSpec {
        position: Vec3::new(0.0, 0.0, 5.0),
        look_at: Vec3::zeros(),
        up: Vec3::y(),
        fov_y_deg: 30.0,
        width: SIZE,
        height: SIZE,
    })
}

fn scene(shape: TraceShape) -> TraceScene {
    TraceScene {
        objects: vec![TraceObject {
            shape,
            material: Material::Glass {
                ior: 1.5,
                tint: [1.0; 3],
            },
        }],
        ..TraceScene::default()
    }
}

/// A ball of 2·rings·segments ≈ 100k triangles.
fn ball_mesh() -> TriangleMesh {
    let mesh = r#gen::sphere(1.0, 112, 448).unwrap_or_else(|e| panic!("{e}"));
    TriangleMesh::new(&mesh, None).unwrap_or_else(|e| panic!("{e}"))
}

fn frame(bencher: Bencher, scene: TraceScene, fresnel: bool) {
    let env = Environment::default();
    let cam = camera();
    let settings = RenderSettings {
        spp: 1,
        trace: TraceOptions {
            fresnel,
            ..TraceOptions::default()
        },
    };
    bencher
        .counter(ItemsCount::new(u64::from(SIZE * SIZE)))
        .bench_local(|| render(&scene, &env, &cam, &settings));
}

#[divan::bench(args = [false, true])]
fn analytic_ball(bencher: Bencher, fresnel: bool) {
    let ball = Sphere::new(Vec3::zeros(), 1.0).unwrap_or_else(|e| panic!("{e}"));
    frame(bencher, scene(TraceShape::Sphere(ball)), fresnel);
}

#[divan::bench(args = [false, true])]
fn analytic_lens(bencher: Bencher, fresnel: bool) {
    let lens = LensSolid::new(1.0 / 3.0, -1.0 / 3.0, 0.6, 1.0, Vec3::zeros(), -Vec3::z())
        .unwrap_or_else(|e| panic!("{e}"));
    frame(bencher, scene(TraceShape::Lens(lens)), fresnel);
}

#[divan::bench(args = [false, true], sample_count = 10)]
fn mesh_ball_100k(bencher: Bencher, fresnel: bool) {
    frame(bencher, scene(TraceShape::Mesh(ball_mesh())), fresnel);
}

#[divan::bench(sample_count = 5)]
fn bvh_build_100k(bencher: Bencher) {
    let mesh = r#gen::sphere(1.0, 112, 448).unwrap_or_else(|e| panic!("{e}"));
    bencher.bench_local(|| TriangleMesh::new(&mesh, None));
}
