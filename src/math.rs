//! Numeric aliases and tolerances, chosen once for the whole crate.
//!
//! Fitting and optics work in `f64` (nalgebra); the renderer's hot loop may use
//! `f32` (glam) and measures its error against these `f64` paths.

/// The scalar type of fitting and optics.
pub type Real = f64;
/// A 3-vector in `f64`.
pub type Vec3 = nalgebra::Vector3<f64>;
/// A 2-vector in `f64` (transverse positions and directions).
pub type Vec2 = nalgebra::Vector2<f64>;
/// A 3×3 matrix in `f64`.
pub type Mat3 = nalgebra::Matrix3<f64>;

/// Relative tolerance below which a length or an eigenvalue gap counts as zero,
/// measured against the scale of the data it belongs to.
pub const DEFAULT_EPSILON: Real = 1.0e-12;
