//! Pure `f64` optics: knows nothing of meshes, files or rendering.
//!
//! Frame: the lens frame of the optics literature — optical axis `+z`, light
//! travelling toward `+z`, vertex 1 at `z = 0`, vertex 2 at `z = thickness`.
//! Curvatures follow the standard sign: `rho = 1/R`, `R > 0` when the centre of
//! curvature lies downstream (`+z`) of the vertex; a biconvex lens has
//! `rho1 > 0 > rho2`; flat is `rho = 0`.
//!
//! What lives here (Sec. 4–6 of the paper):
//! - [`snell`]: exact vector refraction and reflection `s' = s + Γo` without
//!   cancellation, total internal reflection as a value, dielectric Fresnel reflectance;
//! - [`paraxial`]: the 2×2 transfer of eq. 6–8, its composition, determinant, focal
//!   lengths and cardinal planes, and eq. 5's exit direction;
//! - [`trace`]: exact and paraxial rays through a [`ThickLens`], with statuses
//!   `Ok`/`Tir`/`Miss` instead of NaNs;
//! - [`mirror`]: the mirrors `M_u`, Goldstein's z-x-z Euler angles, Procedure 1 and its
//!   composition over several lenses.
//!
//! Contact points: `fit` builds a [`ThickLens`] from each fitted lens and reports its
//! [`paraxial::Transfer`]; `render` calls [`snell::refract`], [`trace::trace_exact_from`]
//! and [`trace::trace_paraxial_from`]; `api::trace` serves [`trace`] to the CLI.

pub mod mirror;
pub mod paraxial;
pub mod snell;
pub mod trace;

use crate::error::{Error, Result};

/// A thick spherical lens in air, in its own frame (see the module docs).
///
/// ```
/// use lensfit::optics::ThickLens;
/// let l = ThickLens { rho1: 1.0, rho2: -1.0, thickness: 0.2, ior: 1.5, aperture: None };
/// assert!(l.rho1 > 0.0 && l.rho2 < 0.0);
/// assert!(l.validate().is_ok());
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

impl ThickLens {
    /// Check that every parameter is usable: finite curvatures, a finite thickness
    /// `≥ 0`, a finite index `> 0`, and a finite aperture `> 0` when one is given.
    /// The error names the offending field.
    ///
    /// ```
    /// use lensfit::optics::ThickLens;
    /// let bad = ThickLens { rho1: 1.0, rho2: -1.0, thickness: -0.2, ior: 1.5, aperture: None };
    /// assert!(bad.validate().unwrap_err().to_string().contains("thickness"));
    /// ```
    pub fn validate(&self) -> Result<()> {
        if !self.rho1.is_finite() {
            return Err(Error::invalid(
                "rho1",
                format!("must be finite, got {}", self.rho1),
            ));
        }
        if !self.rho2.is_finite() {
            return Err(Error::invalid(
                "rho2",
                format!("must be finite, got {}", self.rho2),
            ));
        }
        if !(self.thickness.is_finite() && self.thickness >= 0.0) {
            return Err(Error::invalid(
                "thickness",
                format!("must be finite and >= 0, got {}", self.thickness),
            ));
        }
        if !(self.ior.is_finite() && self.ior > 0.0) {
            return Err(Error::invalid(
                "ior",
                format!("must be finite and > 0, got {}", self.ior),
            ));
        }
        if let Some(a) = self.aperture
            && !(a.is_finite() && a > 0.0)
        {
            return Err(Error::invalid(
                "aperture",
                format!("must be finite and > 0 (or null for none), got {a}"),
            ));
        }
        Ok(())
    }

    /// The radius of the lens's rim, ignoring the aperture: the distance from the axis
    /// at which the two caps meet, or, when they do not meet on the vertex halves of
    /// their spheres, the smaller hemisphere radius `min(1/|ρ1|, 1/|ρ2|)`; `+∞` for two
    /// flat faces. (Concentric or coincident spheres, as in a ball lens, count as not
    /// meeting.)
    ///
    /// ```
    /// use lensfit::optics::ThickLens;
    /// // Symmetric biconvex R = ±1, d = 0.2: the caps meet at √(1 − 0.9²) = 0.43589.
    /// let l = ThickLens { rho1: 1.0, rho2: -1.0, thickness: 0.2, ior: 1.5, aperture: None };
    /// assert!((l.rim_radius() - 0.19f64.sqrt()).abs() < 1e-15);
    /// ```
    pub fn rim_radius(&self) -> f64 {
        let (c1, c2, d) = (self.rho1, self.rho2, self.thickness);
        let hemi = |c: f64| {
            if c == 0.0 {
                f64::INFINITY
            } else {
                1.0 / c.abs()
            }
        };
        let limit = hemi(c1).min(hemi(c2));
        // The spheres c1(r² + z²) = 2z and c2(r² + (z − d)²) = 2(z − d) meet on the plane
        // z = c1 d (2 + c2 d) / (2 c1 (1 + c2 d) − 2 c2).
        let den_terms = (2.0 * c1 * (1.0 + c2 * d)).abs() + (2.0 * c2).abs();
        let den = 2.0 * c1 * (1.0 + c2 * d) - 2.0 * c2;
        if den.is_nan() || den.abs() <= 1e-12 * den_terms {
            return limit;
        }
        let z = c1 * d * (2.0 + c2 * d) / den;
        // r² from the more curved sphere's equation (the other may be flat).
        let r2 = if c1.abs() >= c2.abs() {
            z * (2.0 - c1 * z) / c1
        } else {
            let w = z - d;
            w * (2.0 - c2 * w) / c2
        };
        let on_caps = 1.0 - c1 * z >= 0.0 && 1.0 - c2 * (z - d) >= 0.0;
        if r2 >= 0.0 && r2.is_finite() && on_caps {
            r2.sqrt().min(limit)
        } else {
            limit
        }
    }

    /// The same lens seen by light travelling toward `−z`, in the frame `z' = d − z`:
    /// surface 2 becomes the front, and both curvatures change sign.
    ///
    /// ```
    /// use lensfit::optics::ThickLens;
    /// let l = ThickLens { rho1: 1.0, rho2: -0.5, thickness: 0.2, ior: 1.5, aperture: None };
    /// let r = l.reversed();
    /// assert_eq!((r.rho1, r.rho2), (0.5, -1.0));
    /// assert_eq!(r.reversed(), l);
    /// ```
    pub fn reversed(&self) -> ThickLens {
        ThickLens {
            rho1: -self.rho2,
            rho2: -self.rho1,
            ..*self
        }
    }
}
