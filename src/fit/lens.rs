//! [`Lens`]: a fitted thick lens placed in the world, its frames, and the paraxial
//! matrix and focal length that follow from it (through [`crate::optics::paraxial`]).

use crate::math::{Mat3, Vec3};
use crate::optics::ThickLens;
use crate::optics::paraxial::Transfer;

/// A thick spherical lens placed in the world.
///
/// The lens frame has its origin at [`Lens::center`] (the domain's centre on the
/// principal plane) and its `z` axis along the optical axis; light travels along `+z`.
/// [`Lens::rotation`] maps world vectors into that frame: its rows are the lens axes
/// in world coordinates, the third row being [`Lens::axis`]. Surface 1 (`rho1`) has its
/// vertex at `z = v1`, surface 2 (`rho2`) at `z = v1 + thickness`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lens {
    /// Origin of the lens frame, on the principal plane, in world coordinates.
    pub center: Vec3,
    /// World → lens frame rotation (rows = lens `x`, `y`, `z` axes in world coordinates).
    pub rotation: Mat3,
    /// Curvature of surface 1, met first.
    pub rho1: f64,
    /// Curvature of surface 2, met last.
    pub rho2: f64,
    /// Lens-frame `z` of vertex 1.
    pub v1: f64,
    /// `v2 − v1`.
    pub thickness: f64,
    /// Semi-aperture: the largest distance from the axis of any point of the domain.
    pub aperture: f64,
    /// Index of refraction of the glass.
    pub ior: f64,
}

impl Lens {
    /// The optical axis (unit, world coordinates): the direction light travels.
    pub fn axis(&self) -> Vec3 {
        self.rotation.row(2).transpose()
    }

    /// Lens-frame `z` of vertex 2.
    pub fn v2(&self) -> f64 {
        self.v1 + self.thickness
    }

    /// Vertex 1 in world coordinates.
    pub fn vertex1(&self) -> Vec3 {
        self.center + self.axis() * self.v1
    }

    /// Vertex 2 in world coordinates.
    pub fn vertex2(&self) -> Vec3 {
        self.center + self.axis() * self.v2()
    }

    /// The principal plane `[a, b, c, d]` with `a x + b y + c z + d = 0`, `(a, b, c)` the axis.
    pub fn plane(&self) -> [f64; 4] {
        let n = self.axis();
        [n.x, n.y, n.z, -n.dot(&self.center)]
    }

    /// The prescription in the optics frame (vertex 1 at `z = 0`), for [`crate::optics`].
    pub fn prescription(&self) -> ThickLens {
        ThickLens {
            rho1: self.rho1,
            rho2: self.rho2,
            thickness: self.thickness,
            ior: self.ior,
            aperture: Some(self.aperture),
        }
    }

    /// The paraxial transfer of eq. 6–8, from the plane of vertex 1 to that of vertex 2.
    ///
    /// ```
    /// use lensfit::{fit::Lens, math::{Mat3, Vec3}};
    /// let lens = Lens { center: Vec3::zeros(), rotation: Mat3::identity(), rho1: 0.5,
    ///     rho2: -0.5, v1: -0.1, thickness: 0.2, aperture: 1.0, ior: 1.5 };
    /// let m = lens.paraxial();
    /// assert!((m.alpha * m.delta - m.beta * m.gamma - 1.0).abs() < 1e-15);
    /// // Thin-lens limit 1/f ≈ (ν−1)(ρ1−ρ2) = 0.5, thickened slightly.
    /// assert!((lens.focal_length().unwrap() - 2.0).abs() < 0.05);
    /// ```
    pub fn paraxial(&self) -> Transfer {
        Transfer::thick_lens(&self.prescription())
    }

    /// Effective focal length `−1/γ`; `None` for an afocal lens.
    pub fn focal_length(&self) -> Option<f64> {
        self.paraxial().focal_length()
    }

    /// A world point in the optics frame (vertex 1 at the origin, axis `+z`).
    pub fn to_optics_point(&self, p: &Vec3) -> Vec3 {
        let mut q = self.rotation * (p - self.center);
        q.z -= self.v1;
        q
    }

    /// A world direction in the optics frame.
    pub fn to_optics_dir(&self, d: &Vec3) -> Vec3 {
        self.rotation * d
    }

    /// An optics-frame point back in world coordinates.
    pub fn from_optics_point(&self, q: &Vec3) -> Vec3 {
        let mut q = *q;
        q.z += self.v1;
        self.center + self.rotation.transpose() * q
    }

    /// An optics-frame direction back in world coordinates.
    pub fn from_optics_dir(&self, d: &Vec3) -> Vec3 {
        self.rotation.transpose() * d
    }
}
