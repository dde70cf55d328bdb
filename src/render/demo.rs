//! The built-in demo scene `lensfit render` draws when it is given no scene: what lensfit
//! does, at a glance.
//!
//! A glass mesh (a tessellated lens, squashed so that it is no longer an exact lens: the
//! renderer fits one to it) and a glass ball stand in front of the procedural grid, with
//! two opaque balls behind them. The environment is the paper's `scene` reflection map,
//! so the opaque balls are seen refracted through the glass; Fresnel reflection and a
//! specular highlight are on.

use std::sync::Arc;

use crate::error::Result;
use crate::math::{Mat3, Vec3};
use crate::mesh::{self, NormalMode};
use crate::render::scene::{
    CameraSpec, EnvironmentSpec, Glass, Material, MeshShape, Object, Opaque, RefractionModel,
    Scene, SceneLimits, SceneSettings, Shape, SphereShape,
};

/// The demo scene at `width × height` pixels, checked against `limits`.
///
/// ```
/// use lensfit::render::scene::SceneLimits;
/// let scene = lensfit::render::demo::scene(64, 40, &SceneLimits::default()).unwrap();
/// assert_eq!(scene.objects().len(), 4);
/// let small = SceneLimits { max_pixels: 100, ..SceneLimits::default() };
/// assert!(lensfit::render::demo::scene(64, 40, &small).is_err());
/// ```
pub fn scene(width: u32, height: u32, limits: &SceneLimits) -> Result<Scene> {
    // The arrangement is turned 37° about +Y so that the camera looks at the seam between
    // two faces of the environment (two colours behind the glass, not one).
    let yaw = nalgebra::Rotation3::from_axis_angle(&Vec3::y_axis(), 0.65).into_inner();
    let at = |x: f64, y: f64, z: f64| yaw * Vec3::new(x, y, z);
    let camera = CameraSpec {
        position: at(0.0, 0.9, 7.0),
        look_at: Vec3::new(0.0, 0.0, 0.0),
        up: Vec3::y(),
        fov_y_deg: 32.0,
        width,
        height,
    };
    // A biconvex lens mesh, squashed by 15% across and tilted toward the camera: the
    // renderer fits a lens to it.
    let lens = mesh::r#gen::lens(
        &mesh::r#gen::LensSpec {
            rho1: 0.55,
            rho2: -0.55,
            thickness: 0.75,
            aperture: 1.1,
        },
        40,
        120,
    )?;
    let squash = Mat3::from_diagonal(&Vec3::new(1.0, 0.85, 1.0));
    let tilt = nalgebra::Rotation3::from_euler_angles(0.1, 0.35, 0.0).into_inner();
    let lens = lens.transformed(&(yaw * tilt * squash), &at(-1.45, 0.0, 0.4), 1.0)?;
    let shiny = |ior: f64, tint: [f64; 3]| {
        Material::Glass(Glass {
            tint,
            specular: 0.6,
            shininess: 120.0,
            ..Glass::clear(ior)
        })
    };
    let objects = vec![
        Object {
            shape: Shape::Mesh(MeshShape {
                mesh: Arc::new(lens),
                normals: NormalMode::Auto,
                domains: None,
            }),
            material: shiny(1.5, [0.92, 0.97, 1.0]),
        },
        Object {
            shape: Shape::Sphere(SphereShape {
                center: at(1.35, 0.0, 0.5),
                radius: 0.95,
            }),
            material: shiny(1.45, [1.0, 0.97, 0.9]),
        },
        Object {
            shape: Shape::Sphere(SphereShape {
                center: at(0.2, -0.35, -3.0),
                radius: 0.9,
            }),
            material: Material::Opaque(Opaque {
                color: [0.75, 0.12, 0.08],
                specular: 0.4,
                shininess: 40.0,
            }),
        },
        Object {
            shape: Shape::Sphere(SphereShape {
                center: at(-1.2, 1.0, -4.0),
                radius: 0.6,
            }),
            material: Material::Opaque(Opaque {
                color: [0.9, 0.75, 0.15],
                specular: 0.4,
                shininess: 40.0,
            }),
        },
    ];
    let settings = SceneSettings {
        refraction: RefractionModel::ParaxialLens,
        fresnel: true,
        spp: 4,
        ..SceneSettings::default()
    };
    Scene::new(
        camera,
        EnvironmentSpec::Scene {
            resolution: 256,
            background: Box::new(EnvironmentSpec::Grid { resolution: 512 }),
        },
        objects,
        settings,
        limits,
    )
}
