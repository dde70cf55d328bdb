use super::*;
use crate::render::scene::CameraSpec;

/// The batched camera rays are bit for bit the per-sample ones, for runs of every
/// length up to and past a batch, at several offsets and on a non-square, oblique
/// camera.
#[test]
fn batched_rays_equal_single_rays() {
    let cam = Camera::new(&CameraSpec {
        position: Vec3::new(0.3, -1.2, 4.0),
        look_at: Vec3::new(0.1, 0.2, -0.3),
        up: Vec3::new(0.1, 1.0, 0.0),
        fov_y_deg: 47.0,
        width: 200,
        height: 77,
    });
    let ray = RayGen::new(&cam);
    let mut out = [V3::ZERO; RayGen::RUN];
    for &offset in &[(0.5, 0.5), (0.125, 0.875), (0.0, 0.999)] {
        for (x0, y) in [(0u32, 0u32), (7, 13), (168, 76), (199, 40)] {
            for n in 1..=RayGen::RUN {
                let out = &mut out[..n];
                ray.directions(x0, y, offset, out);
                for (k, d) in out.iter().enumerate() {
                    let film = (f64::from(x0 + k as u32) + offset.0, f64::from(y) + offset.1);
                    assert_eq!(*d, ray.direction(film), "{x0} {y} {k} {offset:?}");
                }
            }
        }
    }
}
