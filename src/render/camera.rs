//! The pinhole camera and the sub-pixel sample pattern.
//!
//! Owns the conventions of the reference renders (`renders/README.md`): right-handed world,
//! vertical field of view, for a camera at `+Z` looking at the origin image right is world
//! `+X`, pixel row 0 is the top, and pixel `(i, j)` spans film coordinates
//! `[i/W, (i+1)/W] × [j/H, (j+1)/H]`. A camera is an origin and three axes; the cube-map
//! faces of the `scene` environment use [`Camera::from_basis`] with the (mirrored) axes of
//! the OpenGL face table.

use crate::math::Vec3;
use crate::render::scene::CameraSpec;

/// A pinhole camera: a ray through film point `(u, v)` (`u` right, `v` down, both in
/// `[0, 1]`) has direction `forward + (2u − 1)·right + (1 − 2v)·up`, with `right` and `up`
/// scaled by the half-extent of the film at unit distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Eye position.
    pub origin: Vec3,
    /// Unit view direction.
    pub forward: Vec3,
    /// Film right axis, unit.
    pub right: Vec3,
    /// Film up axis, unit.
    pub up: Vec3,
    /// `tan` of half the horizontal field of view.
    pub tan_half_x: f64,
    /// `tan` of half the vertical field of view.
    pub tan_half_y: f64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl Camera {
    /// The camera of a validated scene: `right = normalize(forward × up)`,
    /// `up' = right × forward`, square pixels.
    ///
    /// ```
    /// use lensfit::math::Vec3;
    /// use lensfit::render::camera::Camera;
    /// use lensfit::render::scene::CameraSpec;
    /// let c = Camera::new(&CameraSpec { position: Vec3::new(0.0, 0.0, 5.0), look_at: Vec3::zeros(),
    ///     up: Vec3::y(), fov_y_deg: 90.0, width: 2, height: 2 });
    /// assert!((c.right - Vec3::x()).norm() < 1e-15);
    /// // The top-left corner of the film looks up and to the left.
    /// let d = c.direction(0.0, 0.0);
    /// assert!(d.x < 0.0 && d.y > 0.0 && d.z < 0.0);
    /// ```
    pub fn new(spec: &CameraSpec) -> Camera {
        let forward = (spec.look_at - spec.position).normalize();
        let right = forward.cross(&spec.up).normalize();
        let up = right.cross(&forward);
        let tan_half_y = (spec.fov_y_deg.to_radians() * 0.5).tan();
        let aspect = f64::from(spec.width) / f64::from(spec.height);
        Camera {
            origin: spec.position,
            forward,
            right,
            up,
            tan_half_x: tan_half_y * aspect,
            tan_half_y,
            width: spec.width,
            height: spec.height,
        }
    }

    /// A camera with explicit unit axes (which need not form a right-handed frame) and
    /// half-extents.
    #[allow(clippy::too_many_arguments)]
    pub fn from_basis(
        origin: Vec3,
        forward: Vec3,
        right: Vec3,
        up: Vec3,
        tan_half_x: f64,
        tan_half_y: f64,
        width: u32,
        height: u32,
    ) -> Camera {
        Camera {
            origin,
            forward,
            right,
            up,
            tan_half_x,
            tan_half_y,
            width,
            height,
        }
    }

    /// The unnormalised direction through film point `(u, v)`; its component along
    /// [`Camera::forward`] is 1.
    pub fn direction_unnormalised(&self, u: f64, v: f64) -> Vec3 {
        self.forward
            + self.right * ((2.0 * u - 1.0) * self.tan_half_x)
            + self.up * ((1.0 - 2.0 * v) * self.tan_half_y)
    }

    /// The unit direction through film point `(u, v)`.
    pub fn direction(&self, u: f64, v: f64) -> Vec3 {
        self.direction_unnormalised(u, v).normalize()
    }

    /// The unit direction through the point at `(x, y)` pixels from the film's top-left
    /// corner (pixel `(i, j)`'s centre is `(i + 0.5, j + 0.5)`).
    pub fn pixel_direction(&self, x: f64, y: f64) -> Vec3 {
        self.direction(x / f64::from(self.width), y / f64::from(self.height))
    }

    /// A world point in camera coordinates `(right, up, forward)`.
    pub fn to_camera(&self, p: &Vec3) -> Vec3 {
        let d = p - self.origin;
        Vec3::new(d.dot(&self.right), d.dot(&self.up), d.dot(&self.forward))
    }

    /// Where a camera-space point with depth `z > 0` lands on the film, in pixels from the
    /// top-left corner.
    pub fn project(&self, c: &Vec3) -> (f64, f64) {
        let w = f64::from(self.width);
        let h = f64::from(self.height);
        (
            0.5 * w * (1.0 + c.x / (c.z * self.tan_half_x)),
            0.5 * h * (1.0 - c.y / (c.z * self.tan_half_y)),
        )
    }
}

/// Deterministic stratified sub-pixel sample positions in `[0, 1)²` for `spp` samples: a
/// `k × k` grid of cell centres when `spp = k²` (so `spp = 1` is the pixel centre), otherwise
/// `spp` rows of a Hammersley set (`x = (i + ½)/spp`, `y` the base-2 radical inverse of `i`
/// shifted by half a cell), stratified along `x`. Sample `i` of pixel `(px, py)` lies at
/// `(px + x_i, py + y_i)`.
///
/// ```
/// let s = lensfit::render::camera::sample_offsets(4);
/// assert_eq!(s, vec![(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)]);
/// assert_eq!(lensfit::render::camera::sample_offsets(1), vec![(0.5, 0.5)]);
/// ```
pub fn sample_offsets(spp: u32) -> Vec<(f64, f64)> {
    let n = spp.max(1);
    let k = f64::from(n).sqrt().round() as u32;
    if k * k == n {
        let kf = f64::from(k);
        (0..n)
            .map(|i| ((f64::from(i % k) + 0.5) / kf, (f64::from(i / k) + 0.5) / kf))
            .collect()
    } else {
        let nf = f64::from(n);
        (0..n)
            .map(|i| {
                let y = radical_inverse2(i) + 0.5 / nf;
                ((f64::from(i) + 0.5) / nf, y - y.floor())
            })
            .collect()
    }
}

fn radical_inverse2(i: u32) -> f64 {
    f64::from(i.reverse_bits()) / 4_294_967_296.0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(w: u32, h: u32, fov: f64) -> CameraSpec {
        CameraSpec {
            position: Vec3::new(0.0, 0.0, 5.0),
            look_at: Vec3::zeros(),
            up: Vec3::y(),
            fov_y_deg: fov,
            width: w,
            height: h,
        }
    }

    #[test]
    fn reference_conventions() {
        let c = Camera::new(&spec(256, 256, 30.0));
        assert!((c.right - Vec3::x()).norm() < 1e-15);
        assert!((c.up - Vec3::y()).norm() < 1e-15);
        assert!((c.forward + Vec3::z()).norm() < 1e-15);
        // Film centre looks at the target.
        assert!((c.direction(0.5, 0.5) + Vec3::z()).norm() < 1e-15);
        // The top edge of the film is fov/2 above the axis.
        let d = c.direction(0.5, 0.0);
        assert!((d.y.atan2(-d.z).to_degrees() - 15.0).abs() < 1e-12);
        // Right of the image is +X.
        assert!(c.direction(1.0, 0.5).x > 0.0);
        // Pixel (0, 0)'s centre.
        let p = c.pixel_direction(0.5, 0.5);
        let q = c.direction(0.5 / 256.0, 0.5 / 256.0);
        assert!((p - q).norm() < 1e-15);
    }

    #[test]
    fn project_inverts_direction() {
        let c = Camera::new(&CameraSpec {
            position: Vec3::new(1.0, 2.0, 3.0),
            look_at: Vec3::new(-0.5, 0.1, 0.2),
            up: Vec3::new(0.1, 1.0, 0.0).normalize(),
            fov_y_deg: 50.0,
            width: 320,
            height: 200,
        });
        for &(x, y) in &[(0.5, 0.5), (10.25, 190.0), (319.0, 0.0), (160.0, 100.0)] {
            let d = c.pixel_direction(x, y);
            let p = c.origin + d * 7.0;
            let (px, py) = c.project(&c.to_camera(&p));
            assert!((px - x).abs() < 1e-9 && (py - y).abs() < 1e-9, "{px} {py}");
        }
        // Horizontal fov follows the aspect ratio.
        assert!((c.tan_half_x / c.tan_half_y - 1.6).abs() < 1e-15);
    }

    #[test]
    fn samples_are_stratified_and_deterministic() {
        for spp in [1u32, 2, 3, 4, 5, 9, 16, 17] {
            let s = sample_offsets(spp);
            assert_eq!(s.len(), spp as usize);
            assert_eq!(s, sample_offsets(spp));
            for &(x, y) in &s {
                assert!(
                    (0.0..1.0).contains(&x) && (0.0..1.0).contains(&y),
                    "{x} {y}"
                );
            }
            // Exactly one sample in every column stratum of width 1/spp (or 1/k for grids).
            let k = (spp as f64).sqrt().round() as usize;
            let strata = if k * k == spp as usize {
                k
            } else {
                spp as usize
            };
            let mut counts = vec![0usize; strata];
            for &(x, _) in &s {
                counts[(x * strata as f64) as usize] += 1;
            }
            assert!(
                counts.iter().all(|&c| c == spp as usize / strata),
                "{counts:?}"
            );
            // The mean is near the pixel centre.
            let mx = s.iter().map(|p| p.0).sum::<f64>() / spp as f64;
            let my = s.iter().map(|p| p.1).sum::<f64>() / spp as f64;
            assert!((mx - 0.5).abs() < 1e-12, "{mx}");
            assert!((my - 0.5).abs() < 0.26, "{my}");
        }
    }
}
