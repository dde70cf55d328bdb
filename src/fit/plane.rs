//! The principal plane (Sec. 3): total least squares over the surface, area-weighted.
//!
//! Owns: the normalised working frames ([`Normalizer`]: a centre among the data and a
//! size, so that offsets of 1e6 and scales from 1e-5 to 1e5 — or 1e±150 — all become
//! numbers of order one), the exact area moments of a set of triangles ([`SurfaceMoments`]), their
//! eigen-decomposition with an iteration cap ([`PrincipalAxes`]), the grouping of equal
//! eigenvalues into eigenspaces ([`PrincipalAxes::eigenspaces`]), and the conventions
//! that turn a direction into a lens frame ([`orient_axis`], [`lens_rotation`]).
//!
//! Moments are exact for the piecewise-linear surface: a triangle with corners
//! `a, b, c`, centroid `g` and area `A` has `∫ x xᵀ dA = A/12·(aaᵀ + bbᵀ + ccᵀ + 9ggᵀ)`,
//! so the plane does not tilt toward densely tessellated regions. The second moments are
//! formed about a provisional centre among the data (the mean of a few triangles'
//! corners), never about the world origin, and then moved to the area centroid.

use nalgebra::SymmetricEigen;

use crate::error::{Error, Result};
use crate::fit::Faces;
use crate::math::{DEFAULT_EPSILON, Mat3, Vec3};

/// Iteration cap of the 3×3 symmetric eigen-decomposition (it needs a handful).
const EIGEN_MAX_ITER: usize = 1000;

/// A component of a unit vector at most this large counts as negligible when orienting it.
pub const NEGLIGIBLE: f64 = 1e-6;

/// An affine map `q = (p − mid) / scale` onto coordinates of order one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normalizer {
    /// The point mapped to the origin, in world coordinates.
    pub mid: Vec3,
    /// The world length mapped to 1 (positive and finite).
    pub scale: f64,
    inv: f64,
}

/// How many triangles the provisional frame of [`Normalizer::provisional`] looks at.
const PROVISIONAL_SAMPLE: usize = 64;

impl Normalizer {
    /// A map with the given centre and scale, if the scale and its inverse are
    /// positive and finite.
    pub fn new(mid: Vec3, scale: f64) -> Option<Normalizer> {
        let inv = 1.0 / scale;
        (scale > 0.0 && scale.is_finite() && inv.is_finite() && mid.iter().all(|c| c.is_finite()))
            .then_some(Normalizer { mid, scale, inv })
    }

    /// A provisional frame from a few triangles spread over the set, without a pass over
    /// it: the mean of their first corners (a point among the data, so that large offsets
    /// are subtracted before anything is squared) and the largest distance of their
    /// corners from it (so that coordinates are of order one, whatever the units).
    ///
    /// Errors: [`Error::Unfittable`] when those corners coincide or their spread
    /// overflows `f64`.
    pub(crate) fn provisional(faces: &Faces<'_>) -> Result<Normalizer> {
        let positions = faces.mesh().positions();
        let n = faces.len();
        let stride = n.div_ceil(PROVISIONAL_SAMPLE).max(1);
        let sample: Vec<[Vec3; 3]> = (0..n)
            .step_by(stride)
            .map(|k| faces.get(k).map(|i| positions[i as usize]))
            .collect();
        let base = sample.first().map_or(Vec3::zeros(), |t| t[0]);
        // Average offsets from one corner, so that the sum cannot overflow.
        let mean =
            base + sample.iter().map(|t| t[0] - base).sum::<Vec3>() / sample.len().max(1) as f64;
        let spread = sample
            .iter()
            .flatten()
            .map(|p| (p - mean).amax())
            .fold(0.0, f64::max);
        if !spread.is_finite() {
            return Err(Error::Unfittable(format!(
                "the coordinates span {spread}, beyond the range of f64 arithmetic"
            )));
        }
        if spread <= 0.0 {
            return Err(Error::Unfittable("all points are identical".into()));
        }
        Normalizer::new(mean, spread).ok_or_else(|| {
            Error::Unfittable(format!(
                "the coordinates span only {spread}, outside the range of f64 arithmetic"
            ))
        })
    }

    /// A world point in normalised coordinates.
    #[inline]
    pub fn to_unit(&self, p: &Vec3) -> Vec3 {
        (p - self.mid) * self.inv
    }

    /// A normalised point back in world coordinates.
    pub fn to_world(&self, q: &Vec3) -> Vec3 {
        self.mid + q * self.scale
    }
}

/// Area moments of a set of triangles, in normalised coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceMoments {
    /// Total area.
    pub area: f64,
    /// Area centroid.
    pub centroid: Vec3,
    /// Area-weighted covariance `∫ (x−c)(x−c)ᵀ dA / A`.
    pub covariance: Mat3,
    /// `Σ (A n)·(g − c)`: three times the volume the triangles enclose seen from the
    /// centroid; negative when the winding points inward.
    pub enclosed: f64,
}

impl SurfaceMoments {
    /// Exact area moments of `faces` in one pass, in the coordinates of `norm` (whose
    /// origin should lie among the data: the second moments are formed about it and
    /// moved to the centroid afterwards).
    ///
    /// Errors: [`Error::Unfittable`] when the total area is zero or a moment overflows.
    pub(crate) fn of_faces(faces: &Faces<'_>, norm: &Normalizer) -> Result<SurfaceMoments> {
        let positions = faces.mesh().positions();
        let corners = |[a, b, c]: [u32; 3]| {
            [
                norm.to_unit(&positions[a as usize]),
                norm.to_unit(&positions[b as usize]),
                norm.to_unit(&positions[c as usize]),
            ]
        };
        let sums = faces.sum_blocks(MomentSums::default, |sums, t| sums.add_triangle(corners(t)));
        let MomentSums {
            twice_area,
            first,
            m,
            vector_area,
            volume,
        } = sums
            .iter()
            .fold(MomentSums::default(), |total, block| total.plus(block));
        if !(twice_area.is_finite() && m.iter().all(|v| v.is_finite())) {
            return Err(Error::Unfittable(
                "the surface moments overflow f64 arithmetic".into(),
            ));
        }
        if twice_area <= 0.0 {
            return Err(Error::Unfittable(
                "the triangles have no area (all points collinear or identical)".into(),
            ));
        }
        let area = 0.5 * twice_area;
        // first = Σ 2A·3g; vector_area = Σ 2A n; volume = Σ 2A n·3g.
        let centroid = first / (3.0 * twice_area);
        let second = Mat3::new(m[0], m[1], m[2], m[1], m[3], m[4], m[2], m[4], m[5]) / area;
        let covariance = second - centroid * centroid.transpose();
        let enclosed = volume / 6.0 - 0.5 * vector_area.dot(&centroid);
        Ok(SurfaceMoments {
            area,
            centroid,
            covariance,
            enclosed,
        })
    }

    /// The same moments in the frame `to` (the original frame being `from`).
    pub fn reframed(&self, from: &Normalizer, to: &Normalizer) -> SurfaceMoments {
        let k = from.scale * to.inv;
        SurfaceMoments {
            area: self.area * k * k,
            centroid: to.to_unit(&from.to_world(&self.centroid)),
            covariance: self.covariance * (k * k),
            enclosed: self.enclosed * k * k * k,
        }
    }
}

/// The running sums of [`SurfaceMoments::of_faces`] over some triangles.
#[derive(Clone, Copy, Debug, Default)]
struct MomentSums {
    /// `Σ 2A`.
    twice_area: f64,
    /// `Σ 2A · 3g`.
    first: Vec3,
    /// `Σ A/12 (aaᵀ + bbᵀ + ccᵀ + 9ggᵀ)`: xx, xy, xz, yy, yz, zz.
    m: [f64; 6],
    /// `Σ 2A n`.
    vector_area: Vec3,
    /// `Σ 2A n · 3g`.
    volume: f64,
}

impl MomentSums {
    #[inline]
    fn add_triangle(&mut self, [a, b, c]: [Vec3; 3]) {
        let cross = (b - a).cross(&(c - a));
        let twice = cross.norm();
        let g3 = a + b + c; // 3g, so 9ggᵀ = g3 g3ᵀ
        self.twice_area += twice;
        self.first += g3 * twice;
        let w = twice / 24.0; // A/12
        let m = &mut self.m;
        m[0] += w * (a.x * a.x + b.x * b.x + c.x * c.x + g3.x * g3.x);
        m[1] += w * (a.x * a.y + b.x * b.y + c.x * c.y + g3.x * g3.y);
        m[2] += w * (a.x * a.z + b.x * b.z + c.x * c.z + g3.x * g3.z);
        m[3] += w * (a.y * a.y + b.y * b.y + c.y * c.y + g3.y * g3.y);
        m[4] += w * (a.y * a.z + b.y * b.z + c.y * c.z + g3.y * g3.z);
        m[5] += w * (a.z * a.z + b.z * b.z + c.z * c.z + g3.z * g3.z);
        self.vector_area += cross;
        self.volume += cross.dot(&g3);
    }

    fn plus(mut self, o: &MomentSums) -> MomentSums {
        self.twice_area += o.twice_area;
        self.first += o.first;
        for (m, om) in self.m.iter_mut().zip(&o.m) {
            *m += om;
        }
        self.vector_area += o.vector_area;
        self.volume += o.volume;
        self
    }
}

/// Eigenvalues (ascending) and unit eigenvectors of the area covariance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PrincipalAxes {
    /// Eigenvalues, ascending (variances along the axes, normalised units²).
    pub values: [f64; 3],
    /// Unit eigenvectors, in the order of [`PrincipalAxes::values`].
    pub vectors: [Vec3; 3],
}

impl PrincipalAxes {
    /// Decomposes a symmetric covariance with a capped iteration count.
    ///
    /// Errors: [`Error::NoConvergence`] when the iteration cap is hit,
    /// [`Error::Unfittable`] on a non-finite result.
    pub fn of_covariance(cov: &Mat3) -> Result<PrincipalAxes> {
        if cov.iter().any(|v| !v.is_finite()) {
            return Err(Error::Unfittable(
                "the surface moments are not finite".into(),
            ));
        }
        let eig = SymmetricEigen::try_new(*cov, f64::EPSILON, EIGEN_MAX_ITER).ok_or(
            Error::NoConvergence {
                solver: "symmetric eigen-decomposition",
                iterations: EIGEN_MAX_ITER,
            },
        )?;
        let mut order = [0usize, 1, 2];
        order.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
        let values = order.map(|i| eig.eigenvalues[i]);
        let mut vectors = [Vec3::zeros(); 3];
        for (slot, &i) in vectors.iter_mut().zip(&order) {
            let v: Vec3 = eig.eigenvectors.column(i).into_owned();
            *slot = v.try_normalize(0.0).ok_or_else(|| {
                Error::Unfittable("the eigen-decomposition gave a zero eigenvector".into())
            })?;
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Err(Error::Unfittable("the eigenvalues are not finite".into()));
        }
        Ok(PrincipalAxes { values, vectors })
    }

    /// Rejects shapes that have no principal plane worth the name: all points
    /// identical, collinear, or coplanar (no thickness), each judged by an eigenvalue
    /// relative to the largest one ([`DEFAULT_EPSILON`]).
    pub fn check_solid(&self) -> Result<()> {
        let [l1, l2, l3] = self.values;
        if l3.is_nan() || l3 <= 0.0 {
            return Err(Error::Unfittable("all points are identical".into()));
        }
        if l2 <= DEFAULT_EPSILON * l3 {
            return Err(Error::Unfittable("the points are collinear".into()));
        }
        if l1 <= DEFAULT_EPSILON * l3 {
            return Err(Error::Unfittable(
                "the points are coplanar: a lens needs thickness".into(),
            ));
        }
        Ok(())
    }

    /// Groups the eigenvalues into eigenspaces: consecutive (sorted) eigenvalues whose
    /// gap is at most `tol` times the largest eigenvalue share one. Returns the index
    /// ranges, ascending.
    pub fn eigenspaces(&self, tol: f64) -> Vec<std::ops::Range<usize>> {
        let v = self.values;
        let largest = v[2].abs();
        let mut spaces = Vec::with_capacity(3);
        let mut start = 0;
        for k in 1..3 {
            if (v[k] - v[k - 1]).abs() > tol * largest {
                spaces.push(start..k);
                start = k;
            }
        }
        spaces.push(start..3);
        spaces
    }

    /// A representative unit direction of the eigenspace `range`, and whether it was
    /// resolved by `incident`.
    ///
    /// A one-dimensional space gives its eigenvector. In a degenerate space every
    /// direction is an equally good axis, so the direction is `incident` projected onto
    /// it when that projection is not negligible; otherwise the first world axis in
    /// the order `z, y, x` whose projection onto the space is at least 0.5 long (one
    /// always is) — a choice that does not depend on the arbitrary basis the
    /// decomposition returns.
    pub fn representative(
        &self,
        range: std::ops::Range<usize>,
        incident: Option<&Vec3>,
    ) -> (Vec3, bool) {
        let basis = &self.vectors[range];
        if let [v] = basis {
            return (*v, false);
        }
        let project = |d: &Vec3| -> Vec3 { basis.iter().map(|b| b * b.dot(d)).sum() };
        if let Some(inc) = incident {
            if let Some(v) = project(inc).try_normalize(NEGLIGIBLE) {
                return (v, true);
            }
        }
        for world in [Vec3::z(), Vec3::y(), Vec3::x()] {
            let p = project(&world);
            if p.norm() >= 0.5 {
                if let Some(v) = p.try_normalize(0.0) {
                    return (v, false);
                }
            }
        }
        // Unreachable for an orthonormal basis of dimension ≥ 2; keep a valid answer.
        (basis.first().copied().unwrap_or_else(Vec3::z), false)
    }
}

/// Orients a unit axis: `axis · incident > 0` when an incident direction is given and
/// not perpendicular to it; otherwise the first non-negligible component of `(z, y, x)`
/// (larger than [`NEGLIGIBLE`] in magnitude) is made positive.
///
/// ```
/// use lensfit::{fit::plane::orient_axis, math::Vec3};
/// assert_eq!(orient_axis(Vec3::new(0.6, 0.0, -0.8), None), Vec3::new(-0.6, 0.0, 0.8));
/// let inc = Vec3::new(-1.0, 0.0, 0.0);
/// assert_eq!(orient_axis(Vec3::new(0.6, 0.0, 0.8), Some(&inc)), Vec3::new(-0.6, 0.0, -0.8));
/// ```
pub fn orient_axis(axis: Vec3, incident: Option<&Vec3>) -> Vec3 {
    if let Some(inc) = incident {
        let d = axis.dot(inc);
        if d.abs() > NEGLIGIBLE * inc.norm() {
            return if d > 0.0 { axis } else { -axis };
        }
    }
    for k in [2, 1, 0] {
        if axis[k].abs() > NEGLIGIBLE {
            return if axis[k] > 0.0 { axis } else { -axis };
        }
    }
    axis
}

/// The world → lens rotation for a unit `axis`: rows `x`, `y`, `z = axis`, right-handed.
/// `x` is the world axis least aligned with `axis` (ties to `x`, then `y`), made
/// perpendicular to it; `y = axis × x`.
///
/// ```
/// use lensfit::{fit::plane::lens_rotation, math::{Mat3, Vec3}};
/// assert_eq!(lens_rotation(&Vec3::z()), Mat3::identity());
/// ```
pub fn lens_rotation(axis: &Vec3) -> Mat3 {
    let a = axis.abs();
    let k = if a.x <= a.y && a.x <= a.z {
        0
    } else if a.y <= a.z {
        1
    } else {
        2
    };
    let mut e = Vec3::zeros();
    e[k] = 1.0;
    let x = (e - axis * axis.dot(&e)).normalize();
    let y = axis.cross(&x);
    Mat3::from_rows(&[x.transpose(), y.transpose(), axis.transpose()])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;

    #[test]
    fn moments_are_exact_for_a_triangle_and_ignore_subdivision() {
        // A right triangle split into 1 vs 4 triangles: identical area moments.
        let p = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(2.0, 0.0, 0.0),
            Vec3::new(0.0, 2.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(1.0, 1.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
        ];
        let one = Mesh::new(p.clone(), vec![[0, 1, 2], [0, 1, 6]]).unwrap();
        let four = Mesh::new(
            p,
            vec![[0, 3, 5], [3, 1, 4], [5, 4, 2], [3, 4, 5], [0, 1, 6]],
        )
        .unwrap();
        let n = Normalizer::new(Vec3::new(0.5, 0.5, 0.5), 2.0).unwrap();
        let mom = |m: &Mesh| SurfaceMoments::of_faces(&Faces::all(m), &n).unwrap();
        let (a, b) = (mom(&one), mom(&four));
        assert!((a.area - b.area).abs() < 1e-15);
        assert!((a.centroid - b.centroid).norm() < 1e-15);
        assert!((a.covariance - b.covariance).norm() < 1e-15);
        // Analytic: areas 2 and 1; centroid (2/3·2 + 2/3·1, 2/3·2, 1/3·1)/3 in world units.
        assert!((a.area * 4.0 - 3.0).abs() < 1e-15);
        let c = n.to_world(&a.centroid);
        assert!(
            (c - Vec3::new(2.0 / 3.0, 4.0 / 9.0, 1.0 / 9.0)).norm() < 1e-15,
            "{c}"
        );
        // The same moments from another provisional origin, moved back: identical.
        let far = Normalizer::new(Vec3::new(-3.0, 7.0, 1.0), 0.5).unwrap();
        let b = SurfaceMoments::of_faces(&Faces::all(&one), &far)
            .unwrap()
            .reframed(&far, &n);
        assert!((a.covariance - b.covariance).norm() < 1e-13);
        assert!((a.centroid - b.centroid).norm() < 1e-14 && (a.area - b.area).abs() < 1e-14);
    }

    #[test]
    fn orientation_rule_skips_negligible_components() {
        let v = orient_axis(Vec3::new(0.0, -1.0, 1e-9), None);
        assert_eq!(v, Vec3::new(0.0, 1.0, -1e-9));
        // A perpendicular incident direction falls back to the default rule.
        let w = orient_axis(Vec3::new(0.0, 0.0, -1.0), Some(&Vec3::x()));
        assert_eq!(w, Vec3::z());
    }

    #[test]
    fn rotation_is_orthonormal_and_right_handed() {
        for axis in [
            Vec3::new(1.0, 2.0, 3.0).normalize(),
            Vec3::x(),
            Vec3::new(-0.3, 0.9, 1e-12).normalize(),
        ] {
            let r = lens_rotation(&axis);
            assert!((r * r.transpose() - Mat3::identity()).norm() < 1e-15);
            assert!((r.determinant() - 1.0).abs() < 1e-15);
            assert!((r.row(2).transpose() - axis).norm() == 0.0);
        }
    }
}
