//! 512×512 frames of a 100k-triangle glass mesh under every refraction model, on two
//! threads (the target machine's two cores).
//!
//! `cargo bench --bench render` (release). The mesh is a biconvex lens (74 rings × 336
//! segments per cap, 108,192 triangles) squashed by 12% across and tilted, so it is not an
//! exact lens and the renderer fits one to it; it fills about half the frame, in front of
//! the procedural grid. The per-scene work (tessellation, shading normals, the lens fit,
//! the environment map) is done once by [`Prepared::new`], outside the timed frame;
//! `prepare` times it separately, and `frame_unfiltered` the `paraxial-lens` frame without
//! filtered look-ups. Targets: `paraxial-lens` under 25 ms a frame and at least 10×
//! cheaper than `ray-traced`.

use std::sync::{Arc, OnceLock};

use divan::Bencher;
use lensfit::math::{Mat3, Vec3};
use lensfit::mesh::{self, NormalMode};
use lensfit::render::scene::{
    CameraSpec, EnvironmentSpec, Glass, Material, MeshShape, Object, RefractionModel, Scene,
    SceneLimits, SceneSettings, Shape,
};
use lensfit::render::{Prepared, RenderOptions};

fn main() {
    // Two worker threads, as on the two-core target machine; ignore a pool already built.
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build_global();
    divan::main();
}

fn scene(model: RefractionModel) -> Scene {
    scene_with(SceneSettings {
        refraction: model,
        ..SceneSettings::default()
    })
}

fn scene_with(settings: SceneSettings) -> Scene {
    static MESH: OnceLock<Arc<mesh::Mesh>> = OnceLock::new();
    let mesh = MESH
        .get_or_init(|| {
            let m = mesh::r#gen::lens(
                &mesh::r#gen::LensSpec {
                    rho1: 0.5,
                    rho2: -0.45,
                    thickness: 0.7,
                    aperture: 1.0,
                },
                74,
                336,
            )
            .expect("valid lens");
            let tilt = nalgebra::Rotation3::from_euler_angles(0.25, 0.35, 0.0).into_inner();
            let squash = Mat3::from_diagonal(&Vec3::new(1.0, 0.88, 1.0));
            Arc::new(
                m.transformed(&(tilt * squash), &Vec3::zeros(), 1.0)
                    .expect("placed"),
            )
        })
        .clone();
    Scene::new(
        CameraSpec {
            position: Vec3::new(0.0, 0.0, 5.0),
            look_at: Vec3::zeros(),
            up: Vec3::y(),
            fov_y_deg: 30.0,
            width: 512,
            height: 512,
        },
        EnvironmentSpec::Grid { resolution: 256 },
        vec![Object {
            shape: Shape::Mesh(MeshShape {
                mesh,
                normals: NormalMode::Auto,
                domains: None,
            }),
            material: Material::Glass(Glass::clear(1.5)),
        }],
        settings,
        &SceneLimits::default(),
    )
    .expect("valid scene")
}

const MODELS: [RefractionModel; 6] = RefractionModel::ALL;

/// One 512×512 frame, one sample per pixel.
#[divan::bench(args = MODELS, sample_count = 10)]
fn frame(bencher: Bencher, model: RefractionModel) {
    let scene = scene(model);
    let opts = RenderOptions::default();
    let prepared = Prepared::new(&scene, &opts).expect("prepares");
    bencher.bench(|| prepared.render(&opts).expect("renders"));
}

/// The `paraxial-lens` frame with unfiltered look-ups (`"prefilter": false`): against
/// `frame/paraxial-lens`, what filtering each look-up over its footprint costs.
#[divan::bench(sample_count = 10)]
fn frame_unfiltered(bencher: Bencher) {
    let scene = scene_with(SceneSettings {
        refraction: RefractionModel::ParaxialLens,
        prefilter: false,
        ..SceneSettings::default()
    });
    let opts = RenderOptions::default();
    let prepared = Prepared::new(&scene, &opts).expect("prepares");
    bencher.bench(|| prepared.render(&opts).expect("renders"));
}

/// The per-scene work before the first frame: normals, the lens fit, the environment.
#[divan::bench(sample_count = 5)]
fn prepare(bencher: Bencher) {
    let scene = scene(RefractionModel::ParaxialLens);
    let opts = RenderOptions::default();
    bencher.bench(|| Prepared::new(&scene, &opts).expect("prepares"));
}
