//! The paraxial transfer of eq. 2 and 6–8: a 2×2 matrix taking the transverse
//! position `A` and the reduced transverse direction `S` (transverse part of the unit
//! direction times the index) at one plane to `A'`, `S'` at another,
//!
//! ```text
//! A' = α A + β S
//! S' = γ A + δ S
//! ```
//!
//! applied to the `x` and `y` components alike. Its determinant is `αδ − βγ = 1` (the
//! paper prints `αδ + βγ`, a misprint). [`Transfer::refraction`] and
//! [`Transfer::translation`] are the elementary steps, [`Transfer::then`] composes
//! them, and [`Transfer::thick_lens`] is eq. 8 in closed form (which keeps ~1e-16
//! relative accuracy where multiplying the three elementary matrices loses up to
//! ~1e-10 in `γ` for thin menisci). [`exit_zeta`] is eq. 5, the third component of the
//! outgoing direction, with the paper's sign rule.

use crate::math::{DEFAULT_EPSILON, Vec2, Vec3};
use crate::optics::ThickLens;

/// The paraxial transfer matrix `[[α, β], [γ, δ]]` between two planes in air.
///
/// Besides the four entries it carries `gamma_scale`, the sum of the magnitudes of
/// the terms `γ` was formed from: rounding leaves `γ` an absolute error of order
/// `ε · gamma_scale`, so an exactly afocal system (whose `γ` comes out as ~1e-17, not
/// 0) is recognised by `|γ| ≤ 1e-12 · gamma_scale` ([`Transfer::is_afocal`]).
///
/// ```
/// use lensfit::optics::{ThickLens, paraxial::Transfer};
/// let lens = ThickLens { rho1: 1.0, rho2: -1.0, thickness: 0.2, ior: 1.5, aperture: None };
/// let m = Transfer::thick_lens(&lens);
/// assert!((m.det() - 1.0).abs() < 1e-15);
/// // Lensmaker: 1/f = (ν−1)(ρ1 − ρ2) − (ν−1)² ρ1 ρ2 d/ν = 1 − 0.0333…
/// assert!((m.focal_length().unwrap() - 1.0 / 0.966_666_666_666_666_7).abs() < 1e-15);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transfer {
    /// `∂A'/∂A`.
    pub alpha: f64,
    /// `∂A'/∂S`.
    pub beta: f64,
    /// `∂S'/∂A` (minus the power of the system in air).
    pub gamma: f64,
    /// `∂S'/∂S`.
    pub delta: f64,
    /// The magnitude scale of `gamma`'s terms, against which `gamma` counts as zero.
    pub gamma_scale: f64,
}

/// Focal lengths and cardinal planes of a focal system in air, positions measured
/// along `+z` with vertex 1 (the input plane) at `z = 0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cardinal {
    /// Effective focal length `−1/γ` (positive for a converging system).
    pub efl: f64,
    /// Back focal distance `−α/γ`: from the output plane to the back focal point.
    pub bfl: f64,
    /// Front focal distance `−δ/γ`: from the front focal point to the input plane.
    pub ffl: f64,
    /// `z` of the front principal plane, `(δ − 1)/γ`.
    pub front_principal_z: f64,
    /// `z` of the back principal plane, `d + (1 − α)/γ`.
    pub back_principal_z: f64,
    /// `z` of the front focal point, `−ffl`.
    pub front_focal_z: f64,
    /// `z` of the back focal point, `d + bfl`.
    pub back_focal_z: f64,
}

impl Transfer {
    /// The identity: no change between two coincident planes.
    pub const IDENTITY: Transfer = Transfer {
        alpha: 1.0,
        beta: 0.0,
        gamma: 0.0,
        delta: 1.0,
        gamma_scale: 0.0,
    };

    /// A matrix from its four entries, `γ` taken at face value (`gamma_scale = |γ|`,
    /// so only an exact `γ = 0` counts as afocal; see [`Transfer::with_gamma_scale`]).
    pub fn new(alpha: f64, beta: f64, gamma: f64, delta: f64) -> Self {
        Transfer {
            alpha,
            beta,
            gamma,
            delta,
            gamma_scale: gamma.abs(),
        }
    }

    /// The same matrix with another `gamma_scale`.
    pub fn with_gamma_scale(mut self, gamma_scale: f64) -> Self {
        self.gamma_scale = gamma_scale.abs();
        self
    }

    /// Refraction at a spherical surface of curvature `rho` from index `nu_before`
    /// into `nu_after`: `A' = A`, `S' = S − (ν' − ν) ρ A` (eq. 7's `γ1`, `γ2`).
    pub fn refraction(rho: f64, nu_before: f64, nu_after: f64) -> Self {
        let g = -(nu_after - nu_before) * rho;
        Transfer {
            alpha: 1.0,
            beta: 0.0,
            gamma: g,
            delta: 1.0,
            gamma_scale: g.abs(),
        }
    }

    /// Translation by `distance` along the axis in a medium of index `nu`:
    /// `A' = A + (d/ν) S`, `S' = S` (eq. 7's `β1`).
    pub fn translation(distance: f64, nu: f64) -> Self {
        Transfer {
            alpha: 1.0,
            beta: distance / nu,
            gamma: 0.0,
            delta: 1.0,
            gamma_scale: 0.0,
        }
    }

    /// Eq. 8 in closed form: the thick lens in air, from the plane of vertex 1 to the
    /// plane of vertex 2, with `k = ν − 1` formed once (exact by Sterbenz for
    /// `ν ∈ [0.5, 2]`):
    ///
    /// ```text
    /// α = 1 − (d/ν) k ρ1      β = d/ν
    /// γ = −k (ρ1 − ρ2) − k² ρ1 ρ2 d/ν
    /// δ = 1 + (d/ν) k ρ2
    /// ```
    pub fn thick_lens(lens: &ThickLens) -> Self {
        let k = lens.ior - 1.0;
        let b = lens.thickness / lens.ior;
        let t1 = k * (lens.rho1 - lens.rho2);
        let mut t2 = k * k * lens.rho1 * lens.rho2 * b;
        if !t2.is_finite() {
            // `k²` overflows for an index beyond ~1e154 where `k·ρ1·(k·d/ν)·ρ2` need not.
            t2 = (k * lens.rho1) * (k * b) * lens.rho2;
        }
        Transfer {
            alpha: 1.0 - b * k * lens.rho1,
            beta: b,
            gamma: -t1 - t2,
            delta: 1.0 + b * k * lens.rho2,
            gamma_scale: t1.abs() + t2.abs(),
        }
    }

    /// `self` followed by `next`: the matrix product `next · self`.
    pub fn then(&self, next: &Transfer) -> Transfer {
        let (a, n) = (self, next);
        Transfer {
            alpha: n.alpha * a.alpha + n.beta * a.gamma,
            beta: n.alpha * a.beta + n.beta * a.delta,
            gamma: n.gamma * a.alpha + n.delta * a.gamma,
            delta: n.gamma * a.beta + n.delta * a.delta,
            gamma_scale: n.gamma_scale * a.alpha.abs() + n.delta.abs() * a.gamma_scale,
        }
    }

    /// The determinant `αδ − βγ` (1 for any system that starts and ends in air).
    pub fn det(&self) -> f64 {
        self.alpha * self.delta - self.beta * self.gamma
    }

    /// Eq. 2 applied to both transverse components: `(A, S) ↦ (A', S')`.
    #[inline]
    pub fn apply(&self, a: Vec2, s: Vec2) -> (Vec2, Vec2) {
        (
            a * self.alpha + s * self.beta,
            a * self.gamma + s * self.delta,
        )
    }

    /// Eq. 2 for one transverse component.
    #[inline]
    pub fn apply_scalar(&self, a: f64, s: f64) -> (f64, f64) {
        (
            self.alpha * a + self.beta * s,
            self.gamma * a + self.delta * s,
        )
    }

    /// The power `−γ` (in air on both sides).
    pub fn power(&self) -> f64 {
        -self.gamma
    }

    /// `true` when `|γ| ≤ 1e-12 · gamma_scale`: parallel rays stay parallel.
    pub fn is_afocal(&self) -> bool {
        self.gamma.abs() <= DEFAULT_EPSILON * self.gamma_scale || self.gamma == 0.0
    }

    /// Effective focal length `−1/γ`; `None` for an afocal system.
    pub fn focal_length(&self) -> Option<f64> {
        (!self.is_afocal()).then(|| -1.0 / self.gamma)
    }

    /// Back focal distance `−α/γ` from the output plane; `None` when afocal.
    pub fn back_focal_distance(&self) -> Option<f64> {
        (!self.is_afocal()).then(|| -self.alpha / self.gamma)
    }

    /// Front focal distance `−δ/γ` from the front focal point to the input plane;
    /// `None` when afocal.
    pub fn front_focal_distance(&self) -> Option<f64> {
        (!self.is_afocal()).then(|| -self.delta / self.gamma)
    }

    /// Principal planes as offsets `(front from the input plane, back from the output
    /// plane)`: `((δ − 1)/γ, (1 − α)/γ)`; `None` when afocal. For a thick lens prefer
    /// [`ThickLens::cardinal_points`], which forms `δ − 1` and `1 − α` without
    /// cancellation.
    pub fn principal_planes(&self) -> Option<(f64, f64)> {
        (!self.is_afocal()).then(|| {
            (
                (self.delta - 1.0) / self.gamma,
                (1.0 - self.alpha) / self.gamma,
            )
        })
    }

    /// All cardinal quantities of the system, with the output plane at `z = thickness`;
    /// `None` when afocal.
    pub fn cardinal_points(&self, thickness: f64) -> Option<Cardinal> {
        let (pp1, pp2) = self.principal_planes()?;
        cardinal(self, thickness, pp1, pp2)
    }
}

fn cardinal(m: &Transfer, thickness: f64, pp1: f64, pp2: f64) -> Option<Cardinal> {
    let efl = m.focal_length()?;
    let bfl = -m.alpha / m.gamma;
    let ffl = -m.delta / m.gamma;
    Some(Cardinal {
        efl,
        bfl,
        ffl,
        front_principal_z: pp1,
        back_principal_z: thickness + pp2,
        front_focal_z: -ffl,
        back_focal_z: thickness + bfl,
    })
}

impl ThickLens {
    /// Eq. 8: the lens's paraxial transfer (see [`Transfer::thick_lens`]).
    pub fn transfer(&self) -> Transfer {
        Transfer::thick_lens(self)
    }

    /// Effective focal length, `None` for an afocal lens.
    pub fn focal_length(&self) -> Option<f64> {
        self.transfer().focal_length()
    }

    /// Focal lengths and cardinal planes, `None` for an afocal lens. The principal
    /// planes use `δ − 1 = (d/ν)(ν − 1) ρ2` and `1 − α = (d/ν)(ν − 1) ρ1` directly.
    pub fn cardinal_points(&self) -> Option<Cardinal> {
        let m = self.transfer();
        let k = self.ior - 1.0;
        let b = self.thickness / self.ior;
        let pp1 = b * k * self.rho2 / m.gamma;
        let pp2 = b * k * self.rho1 / m.gamma;
        cardinal(&m, self.thickness, pp1, pp2)
    }
}

/// Eq. 5: the third component `ζ' = ±√(ν² − |S'|²)` of the outgoing direction of
/// length `ν`, positive after an even number of reflections (none included), negative
/// after an odd number. `None` when `|S'| ≥ ν` (the ray cannot leave). The incident ray
/// is taken with a positive third component; if yours has a negative one, multiply by
/// its sign (the paper's footnote 5).
#[inline]
pub fn exit_zeta(s_out: &Vec2, nu: f64, reflections: u32) -> Option<f64> {
    let m = s_out.norm();
    if m.is_nan() || m >= nu {
        return None;
    }
    let z = ((nu - m) * (nu + m)).sqrt();
    Some(if reflections % 2 == 0 { z } else { -z })
}

/// The unit exit direction in air, `(S'x, S'y, ζ')` with `ζ'` from [`exit_zeta`].
#[inline]
pub fn exit_direction(s_out: &Vec2, reflections: u32) -> Option<Vec3> {
    exit_zeta(s_out, 1.0, reflections).map(|z| Vec3::new(s_out.x, s_out.y, z))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn lens(rho1: f64, rho2: f64, thickness: f64, ior: f64) -> ThickLens {
        ThickLens {
            rho1,
            rho2,
            thickness,
            ior,
            aperture: None,
        }
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * a.abs().max(b.abs()).max(1.0)
    }

    #[test]
    fn closed_form_equals_the_product_of_elements() {
        // Eq. 8 is R2 · T · R1 (eq. 6 with eq. 7).
        for &(r1, r2, d, n) in &[
            (1.0, -1.0, 0.2, 1.5),
            (0.5, 2.0, 1.0, 1.7),
            (-3.0, 0.0, 0.01, 1.33),
            (0.0, 0.0, 2.0, 2.4),
        ] {
            let l = lens(r1, r2, d, n);
            let closed = Transfer::thick_lens(&l);
            let prod = Transfer::refraction(r1, 1.0, n)
                .then(&Transfer::translation(d, n))
                .then(&Transfer::refraction(r2, n, 1.0));
            for (a, b) in [
                (closed.alpha, prod.alpha),
                (closed.beta, prod.beta),
                (closed.gamma, prod.gamma),
                (closed.delta, prod.delta),
            ] {
                assert!(close(a, b, 1e-15), "{l:?}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn printed_determinant_is_a_misprint() {
        let m = Transfer::thick_lens(&lens(1.0, -1.0, 0.2, 1.5));
        assert!((m.det() - 1.0).abs() < 1e-15);
        // αδ + βγ as printed in the paper is 0.7422…, not 1.
        let printed = m.alpha * m.delta + m.beta * m.gamma;
        assert!((printed - 0.742_222_222_222_222_2).abs() < 1e-15);
    }

    #[test]
    fn afocal_detection_is_relative() {
        // R1 = 1, R2 = 0.75, d = 0.75, ν = 1.5 is exactly afocal; in f64 γ ≈ 3e-17.
        let l = lens(1.0, 1.0 / 0.75, 0.75, 1.5);
        let m = l.transfer();
        assert!(m.gamma.abs() < 1e-16);
        assert!(m.is_afocal());
        assert_eq!(l.focal_length(), None);
        assert_eq!(l.cardinal_points(), None);
        // A flat plate is afocal with γ = 0 exactly.
        assert_eq!(lens(0.0, 0.0, 1.0, 1.5).focal_length(), None);
        // A very weak but real lens is not: ν = 1 + 1e-6 gives f ≈ 5e5.
        let weak = lens(1.0, -1.0, 0.2, 1.000001);
        let f = weak.focal_length().unwrap();
        assert!((f - 500_000.050_041_088_3).abs() < 1e-12 * f, "{f}");
    }

    #[test]
    fn eq5_sign_rule() {
        let s = Vec2::new(0.3, 0.4);
        assert_eq!(exit_zeta(&s, 1.0, 0), Some((0.75f64).sqrt()));
        assert_eq!(exit_zeta(&s, 1.0, 1), Some(-(0.75f64).sqrt()));
        assert_eq!(exit_zeta(&s, 1.0, 2), Some((0.75f64).sqrt()));
        assert_eq!(exit_zeta(&Vec2::new(0.6, 0.8), 1.0, 0), None);
        let d = exit_direction(&s, 0).unwrap();
        assert!((d.norm() - 1.0).abs() < 2.0 * f64::EPSILON);
    }

    fn element() -> impl Strategy<Value = Transfer> {
        prop_oneof![
            (-10.0f64..10.0, 1.0f64..3.0, 1.0f64..3.0)
                .prop_map(|(r, a, b)| Transfer::refraction(r, a, b)),
            (0.0f64..10.0, 1.0f64..3.0).prop_map(|(d, n)| Transfer::translation(d, n)),
            (-5.0f64..5.0, -5.0f64..5.0, 0.0f64..3.0, 1.0f64..3.0)
                .prop_map(|(r1, r2, d, n)| Transfer::thick_lens(&lens(r1, r2, d, n))),
        ]
    }

    proptest! {
        #[test]
        fn determinant_of_any_composition_is_one(elems in proptest::collection::vec(element(), 1..8)) {
            // Each element has det 1 in exact arithmetic. In f64 the product carries a
            // rounding error of order n·ε·Π‖Mᵢ‖ (intermediate entries may be far larger
            // than the final ones), so det − 1 is bounded by n·ε·Π‖Mᵢ‖² up to a small
            // constant (8 here), with ‖·‖ the Frobenius norm.
            let m = elems.iter().fold(Transfer::IDENTITY, |acc, e| acc.then(e));
            let frob2 = |t: &Transfer| t.alpha * t.alpha + t.beta * t.beta + t.gamma * t.gamma + t.delta * t.delta;
            let scale: f64 = elems.iter().map(frob2).product();
            let bound = 8.0 * elems.len() as f64 * f64::EPSILON * scale;
            prop_assert!((m.det() - 1.0).abs() <= bound, "det {} bound {}", m.det(), bound);
        }

        #[test]
        fn composition_is_associative_and_apply_matches(
            a in element(), b in element(), c in element(),
            h in -1.0f64..1.0, s in -0.5f64..0.5,
        ) {
            let left = a.then(&b).then(&c);
            let right = a.then(&b.then(&c));
            let (h1, s1) = left.apply_scalar(h, s);
            let (h2, s2) = right.apply_scalar(h, s);
            let (ha, sa) = a.apply_scalar(h, s);
            let (hb, sb) = b.apply_scalar(ha, sa);
            let step = c.apply_scalar(hb, sb);
            let scale = 1.0 + h1.abs() + s1.abs() + left.alpha.abs() + left.beta.abs() + left.gamma.abs() + left.delta.abs();
            prop_assert!((h1 - h2).abs() < 1e-12 * scale && (s1 - s2).abs() < 1e-12 * scale);
            prop_assert!((h1 - step.0).abs() < 1e-12 * scale && (s1 - step.1).abs() < 1e-12 * scale);
        }

        #[test]
        fn cardinal_points_are_consistent(r1 in -3.0f64..3.0, r2 in -3.0f64..3.0, d in 0.0f64..2.0, n in 1.1f64..2.5) {
            let l = lens(r1, r2, d, n);
            if let Some(c) = l.cardinal_points() {
                // efl is measured from the principal planes to the focal points.
                prop_assert!(close(c.back_focal_z - c.back_principal_z, c.efl, 1e-9));
                prop_assert!(close(c.front_principal_z - c.front_focal_z, c.efl, 1e-9));
                // A ray parallel to the axis crosses it at the back focal point.
                let (a, s) = l.transfer().apply_scalar(1.0, 0.0);
                prop_assert!(close(-a / s, c.bfl, 1e-9));
            }
        }
    }
}
