//! Pure `f64` optics: knows nothing of meshes, files or rendering.
//!
//! Frame: the lens frame of the optics literature — optical axis `+z`, light
//! travelling toward `+z`, vertex 1 at `z = 0`, vertex 2 at `z = thickness`.
//! Curvatures follow the standard sign: `rho = 1/R`, `R > 0` when the centre of
//! curvature lies downstream (`+z`) of the vertex; a biconvex lens has
//! `rho1 > 0 > rho2`; flat is `rho = 0`.

/// A thick spherical lens in air, in its own frame (see the module docs).
///
/// ```
/// use lensfit::optics::ThickLens;
/// let l = ThickLens { rho1: 1.0, rho2: -1.0, thickness: 0.2, ior: 1.5, aperture: None };
/// assert!(l.rho1 > 0.0 && l.rho2 < 0.0);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThickLens {
    /// Curvature of surface 1 (met first), `1/R1`.
    pub rho1: f64,
    /// Curvature of surface 2 (met last), `1/R2`.
    pub rho2: f64,
    /// Distance from vertex 1 to vertex 2 along `+z`.
    pub thickness: f64,
    /// Index of refraction of the glass (the surrounding medium is air, index 1).
    pub ior: f64,
    /// Semi-aperture: the largest distance from the axis a ray may cross a cap at,
    /// or `None` for no limit beyond the spheres themselves.
    pub aperture: Option<f64>,
}
