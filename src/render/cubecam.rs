//! The `scene` environment: the paper's reflection map (Sec. 5), six 90° views of the
//! scene rendered from a translucent object's centre without that object, so that the
//! opaque objects around it appear in its refractions.
//!
//! Owns: the face cameras of the OpenGL cube table (taken from
//! [`crate::envmap::face_direction`], so the views land on the texels the cube map reads:
//! each face is seen mirrored from inside, as that table has it) and the rendering of the
//! six views through [`crate::render::raster`] into [`CubeMap::from_faces`]. Opaque
//! objects are Phong-shaded as in the frame; other translucent objects are shown with the
//! `none` model (the background straight through their tint), since a view cannot refract
//! through lenses it has no map for yet; what no object covers shows the background
//! environment.

use glam::Vec3 as V3;
use rayon::prelude::*;

use crate::envmap::{CubeMap, Environment, Face, FaceImage, face_direction};
use crate::error::Result;
use crate::interrupt::Interrupt;
use crate::math::Vec3;
use crate::render::camera::{Camera, sample_offsets};
use crate::render::raster::{Geometry, RasterOptions, rasterize};
use crate::render::scene::Material;
use crate::render::shade::{Lighting, phong, rgb};

/// What the six views see.
#[derive(Clone, Copy)]
pub struct CubeScene<'a> {
    /// Every triangle of the scene.
    pub geometry: &'a Geometry,
    /// The material of each object id.
    pub materials: &'a [Material],
    /// The scene's lights.
    pub lighting: &'a Lighting,
    /// What shows where no object does.
    pub background: &'a Environment,
    /// Near clipping distance.
    pub near: f64,
}

/// The camera of one cube face seen from `center`: `forward` the face's major axis,
/// `right` and `up` such that texel `(i, j)` of an `n × n` face is the pixel `(i, j)`.
pub fn face_camera(face: Face, center: Vec3, n: u32) -> Camera {
    let v = |s: f32, t: f32| {
        let d = face_direction(face, s, t);
        Vec3::new(f64::from(d.x), f64::from(d.y), f64::from(d.z))
    };
    let forward = v(0.5, 0.5);
    let right = v(1.0, 0.5) - forward;
    let up = v(0.5, 0.0) - forward;
    Camera::from_basis(center, forward, right, up, 1.0, 1.0, n, n)
}

/// Renders the six views from `center` without object `exclude`, `resolution` texels per
/// face edge, 2×2 samples per texel, into a cube map. Ends in [`crate::Error::Interrupted`]
/// once `stop` fires (its flag is read at every sample, its clock before each face).
pub fn scene_cube_map(
    scene: &CubeScene<'_>,
    center: Vec3,
    exclude: u32,
    resolution: u32,
    stop: &Interrupt,
) -> Result<CubeMap> {
    let offsets = sample_offsets(4);
    let options = RasterOptions {
        near: scene.near,
        exclude_object: Some(exclude),
        ..RasterOptions::default()
    };
    let faces: Vec<Result<FaceImage>> = Face::ALL
        .par_iter()
        .map(|&face| {
            stop.check()?;
            let cam = face_camera(face, center, resolution);
            let n = resolution as usize;
            let mut px = vec![V3::ZERO; n * n];
            rasterize(
                scene.geometry,
                &cam,
                &offsets,
                &options,
                &mut px,
                |acc, s, frag| {
                    if stop.cancelled() {
                        return;
                    }
                    let d = cam.pixel_direction(s.film.0, s.film.1);
                    let d = V3::new(d.x as f32, d.y as f32, d.z as f32);
                    let c = match frag
                        .and_then(|f| scene.materials.get(f.object as usize).map(|m| (f, m)))
                    {
                        None => scene.background.sample(d),
                        Some((f, Material::Opaque(m))) => {
                            phong(m, scene.lighting, scene.geometry.shading_normal(f), -d)
                        }
                        Some((_, Material::Glass(g))) => rgb(g.tint) * scene.background.sample(d),
                    };
                    *acc += c * 0.25;
                },
            )?;
            let rgb: Vec<f32> = px.iter().flat_map(|c| [c.x, c.y, c.z]).collect();
            FaceImage::new(n, n, rgb)
        })
        .collect();
    let mut images = Vec::with_capacity(6);
    for f in faces {
        images.push(f?);
    }
    stop.check()?;
    let faces: [FaceImage; 6] = images
        .try_into()
        .map_err(|_| crate::Error::invalid("scene environment", "six faces expected"))?;
    CubeMap::from_faces(faces)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envmap::face_coords;

    /// Every face camera's pixel centres map back to the same texel of the same face.
    #[test]
    fn face_cameras_match_the_cube_table() {
        let n = 8;
        for face in Face::ALL {
            let cam = face_camera(face, Vec3::new(1.0, 2.0, 3.0), n);
            for j in 0..n {
                for i in 0..n {
                    let d = cam.pixel_direction(f64::from(i) + 0.5, f64::from(j) + 0.5);
                    let (f, s, t) =
                        face_coords(V3::new(d.x as f32, d.y as f32, d.z as f32)).unwrap();
                    assert_eq!(f, face);
                    let (ti, tj) = ((s * n as f32) as u32, (t * n as f32) as u32);
                    assert_eq!((ti, tj), (i, j), "{face:?}");
                }
            }
        }
    }

    /// With no objects the scene map reproduces the background (to the 2×2 box filter).
    #[test]
    fn empty_scene_reproduces_the_background() {
        let bg = Environment::Cube(
            CubeMap::from_fn(16, |d| {
                V3::new(0.5 + 0.5 * d.x, 0.5 + 0.5 * d.y, 0.5 + 0.5 * d.z)
            })
            .unwrap(),
        );
        let g = Geometry::new();
        let l = Lighting::new(&[], [0.0; 3]);
        let scene = CubeScene {
            geometry: &g,
            materials: &[],
            lighting: &l,
            background: &bg,
            near: 1e-3,
        };
        let map = scene_cube_map(&scene, Vec3::zeros(), 0, 16, &Interrupt::default()).unwrap();
        let env = Environment::Cube(map);
        let mut worst = 0f32;
        for k in 0..500 {
            let a = k as f32 * 0.618_034 * std::f32::consts::TAU;
            let z = 1.0 - 2.0 * (k as f32 + 0.5) / 500.0;
            let r = (1.0 - z * z).sqrt();
            let d = V3::new(r * a.cos(), r * a.sin(), z);
            worst = worst.max((env.sample(d) - bg.sample(d)).abs().max_element());
        }
        // A linear function of direction, box-filtered over a texel: error ≲ the texel's
        // angular size (2/16 on the face) times the slope 0.5, squared-ish; 0.02 bounds it.
        assert!(worst < 0.02, "{worst}");
    }
}
