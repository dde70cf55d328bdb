//! Exact vector refraction and reflection at one interface, and dielectric Fresnel
//! reflectance (Sec. 4 of the paper).
//!
//! The paper writes Snell's law as `s' = s + Γ o`: `s` is the incident direction
//! scaled to length `ν1`, `o` the unit *inner* normal (pointing into the second
//! medium, so `o·s ≥ 0`), `s'` the outgoing direction of length `ν2` (refraction) or
//! `ν1` (reflection), with
//!
//! * refraction: `Γ = √(ν2² − ν1² + (o·s)²) − o·s`,
//! * reflection: `Γ = −2 (o·s)`.
//!
//! The refraction form cancels catastrophically when `ν2 → ν1` or near normal
//! incidence (`√(…) ≈ o·s`), so [`gamma_refraction`] evaluates the rationalised
//! `Γ = (ν2 − ν1)(ν2 + ν1) / (√(…) + o·s)`, which keeps full relative precision; the
//! radicand itself is formed as `(ν2 − ν1)(ν2 + ν1) + (o·s)²`. A negative radicand is
//! total internal reflection, reported as a value ([`Refraction::TotalInternalReflection`],
//! [`Snell::TotalInternalReflection`]), never as a NaN.
//!
//! [`refract`] / [`reflect`] are the unit-vector forms the renderer calls; [`snell`] is
//! the paper's scaled form used by the lens tracer.

use crate::math::Vec3;

/// The outcome of refracting a unit direction at an interface ([`refract`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Refraction {
    /// The ray crosses the interface; the unit refracted direction.
    Refracted(Vec3),
    /// Total internal reflection; the unit reflected direction.
    TotalInternalReflection(Vec3),
}

impl Refraction {
    /// The outgoing unit direction, whichever way the ray went.
    pub fn direction(&self) -> Vec3 {
        match *self {
            Refraction::Refracted(d) | Refraction::TotalInternalReflection(d) => d,
        }
    }

    /// `true` for [`Refraction::TotalInternalReflection`].
    pub fn is_tir(&self) -> bool {
        matches!(self, Refraction::TotalInternalReflection(_))
    }
}

/// The outcome of the paper's scaled form [`snell`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Snell {
    /// Refracted: `s' = s + Γ o` with `|s'| = ν2`, and the `Γ` used.
    Refracted {
        /// The refracted vector, of length `ν2`.
        s: Vec3,
        /// The astigmatic constant `Γ` of the paper.
        gamma: f64,
    },
    /// Total internal reflection: `s' = s − 2 (o·s) o`, of length `ν1`.
    TotalInternalReflection {
        /// The reflected vector, of length `ν1`.
        s: Vec3,
    },
}

/// The refraction `Γ` of the paper, `√(ν2² − ν1² + (o·s)²) − o·s`, evaluated without
/// cancellation; `None` under total internal reflection (negative radicand).
///
/// `o_dot_s` is `o·s ≥ 0` with `|s| = ν1` (that is `ν1 cos θi`).
///
/// ```
/// use lensfit::optics::snell::gamma_refraction;
/// // Normal incidence from air into glass: Γ = ν2 − ν1.
/// let g = gamma_refraction(1.0, 1.0, 1.5).unwrap();
/// assert!((g - 0.5).abs() < 1e-16);
/// // Glass to air at 60° incidence is beyond the critical angle.
/// assert!(gamma_refraction(1.5 * 0.5, 1.5, 1.0).is_none());
/// ```
#[inline]
pub fn gamma_refraction(o_dot_s: f64, nu1: f64, nu2: f64) -> Option<f64> {
    // Γ is homogeneous of degree one in (o·s, ν1, ν2): indices far from 1 (where the
    // squares below would over- or underflow) are scaled to the larger one first.
    let m = nu1.abs().max(nu2.abs());
    if m.is_finite() && m > 0.0 && !(1e-100..=1e100).contains(&m) {
        return gamma_refraction(o_dot_s / m, nu1 / m, nu2 / m).map(|g| g * m);
    }
    let dn2 = (nu2 - nu1) * (nu2 + nu1);
    let radicand = dn2 + o_dot_s * o_dot_s;
    if radicand < 0.0 || radicand.is_nan() {
        return None;
    }
    let denom = radicand.sqrt() + o_dot_s;
    if denom == 0.0 {
        // o·s = 0 and ν1 = ν2: grazing with no index step, the ray goes straight on.
        return Some(0.0);
    }
    Some(dn2 / denom)
}

/// The reflection `Γ = −2 (o·s)` of the paper.
#[inline]
pub fn gamma_reflection(o_dot_s: f64) -> f64 {
    -2.0 * o_dot_s
}

/// The paper's vector Snell law: `s` of length `ν1`, `o` a unit normal of either
/// orientation (it is flipped so that `o·s ≥ 0`, the paper's inner normal).
///
/// ```
/// use lensfit::math::Vec3;
/// use lensfit::optics::snell::{snell, Snell};
/// let s = Vec3::new(0.6, 0.0, 0.8); // ν1 = 1
/// match snell(&s, &Vec3::z(), 1.0, 1.5) {
///     Snell::Refracted { s, .. } => {
///         assert!((s.norm() - 1.5).abs() < 1e-15);
///         assert!((s.x - 0.6).abs() < 1e-15); // tangential part preserved
///     }
///     Snell::TotalInternalReflection { .. } => unreachable!(),
/// }
/// ```
#[inline]
pub fn snell(s: &Vec3, o: &Vec3, nu1: f64, nu2: f64) -> Snell {
    let mut os = o.dot(s);
    let o = if os < 0.0 {
        os = -os;
        -o
    } else {
        *o
    };
    match gamma_refraction(os, nu1, nu2) {
        Some(gamma) => Snell::Refracted {
            s: s + o * gamma,
            gamma,
        },
        None => Snell::TotalInternalReflection {
            s: s + o * gamma_reflection(os),
        },
    }
}

/// Refract the unit direction `dir` at an interface with unit normal `normal` (either
/// orientation), from index `eta_from` into `eta_to`. Returns a unit direction.
///
/// ```
/// use lensfit::math::Vec3;
/// use lensfit::optics::snell::{refract, Refraction};
/// let d = Vec3::new(0.0, 0.5, -(0.75f64).sqrt()); // 30° from the normal
/// match refract(&d, &Vec3::z(), 1.0, 1.5) {
///     Refraction::Refracted(t) => assert!((t.y - 0.5 / 1.5).abs() < 1e-15),
///     Refraction::TotalInternalReflection(_) => unreachable!(),
/// }
/// ```
#[inline]
pub fn refract(dir: &Vec3, normal: &Vec3, eta_from: f64, eta_to: f64) -> Refraction {
    let s = dir * eta_from;
    match snell(&s, normal, eta_from, eta_to) {
        Snell::Refracted { s, .. } => Refraction::Refracted(s / eta_to),
        Snell::TotalInternalReflection { s } => Refraction::TotalInternalReflection(s / eta_from),
    }
}

/// Mirror the direction `dir` about the plane with unit normal `normal` (either
/// orientation): `d − 2 (d·n) n`.
#[inline]
pub fn reflect(dir: &Vec3, normal: &Vec3) -> Vec3 {
    dir - normal * (2.0 * dir.dot(normal))
}

/// Unpolarised Fresnel reflectance of a dielectric interface: the mean of the `s` and
/// `p` power reflectances, for light arriving from index `eta_from` at an angle whose
/// cosine to the normal is `cos_i` (its sign is ignored), into index `eta_to`.
///
/// Returns 1 under total internal reflection. The transmitted cosine is formed as
/// `√(r² cos²θi + (1 − r)(1 + r))`, `r = eta_from/eta_to`, so it keeps its digits near
/// grazing incidence and for nearly equal indices. The result lies in `[0, 1]` for
/// positive finite indices.
///
/// ```
/// use lensfit::optics::snell::fresnel_dielectric;
/// // Normal incidence air → glass: ((1.5 − 1)/(1.5 + 1))² = 0.04.
/// assert!((fresnel_dielectric(1.0, 1.0, 1.5) - 0.04).abs() < 1e-16);
/// ```
pub fn fresnel_dielectric(cos_i: f64, eta_from: f64, eta_to: f64) -> f64 {
    let cos_i = cos_i.abs().min(1.0);
    let r = eta_from / eta_to;
    let cos_t2 = r * r * cos_i * cos_i + (1.0 - r) * (1.0 + r);
    // Not `cos_t2 <= 0`: an index ratio whose square overflows (`inf − inf`) reflects too.
    if cos_t2.is_nan() || cos_t2 <= 0.0 {
        return 1.0;
    }
    let cos_t = cos_t2.sqrt();
    let a = eta_from * cos_i;
    let b = eta_to * cos_t;
    let c = eta_to * cos_i;
    let e = eta_from * cos_t;
    let r_s = (a - b) / (a + b);
    let r_p = (c - e) / (c + e);
    (0.5 * (r_s * r_s + r_p * r_p)).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn unit(v: Vec3) -> Vec3 {
        v / v.norm()
    }

    /// The naive `Γ` of the paper as printed, for comparison.
    fn gamma_naive(os: f64, nu1: f64, nu2: f64) -> f64 {
        (nu2 * nu2 - nu1 * nu1 + os * os).sqrt() - os
    }

    #[test]
    fn gamma_precision_against_the_reference_study() {
        // From reference/optics/lens_cases.json `gamma_precision_study` (60-digit values):
        // n1 = 1, n2 = 1 + 1e-6 is where the printed form loses ~1e-11.
        // Γ exact for (n1, n2, cosI) computed in 60 digits; tolerance 4 ulps relative.
        let cases = [
            (1.0, 1.1, 0.9, 0.10995049383620789),
            (1.1, 1.0, 0.9, -0.11244658282244731),
            (1.00000000000001, 1.0, 0.1, -9.99200722163135e-14),
            (1.00000000000001, 1.0, 0.5, -1.9984014443253117e-14),
        ];
        for (n1, n2, cos_i, exact) in cases {
            let g = gamma_refraction(n1 * cos_i, n1, n2).unwrap();
            let rel = ((g - exact) / exact).abs();
            assert!(
                rel < 4.0 * f64::EPSILON,
                "{n1} {n2} {cos_i}: {g} vs {exact}"
            );
        }
        // The naive form really does lose digits on the last case, so the test can fail.
        let naive = gamma_naive(1.00000000000001 * 0.1, 1.00000000000001, 1.0);
        assert!(((naive - -9.99200722163135e-14) / 9.99200722163135e-14).abs() > 1e-14);
    }

    #[test]
    fn gamma_at_normal_incidence_and_equal_indices() {
        assert_eq!(gamma_refraction(1.0, 1.0, 1.0), Some(0.0));
        assert_eq!(gamma_refraction(0.0, 1.0, 1.0), Some(0.0));
        // ν → 1: Γ = ν2 − ν1 at normal incidence, to the last bit.
        let nu = 1.0 + 1e-6;
        let g = gamma_refraction(1.0, 1.0, nu).unwrap();
        assert!(((g - (nu - 1.0)) / (nu - 1.0)).abs() < 2.0 * f64::EPSILON);
        // Critical angle exactly: radicand 0, Γ = −o·s (grazing exit, no NaN).
        let g = gamma_refraction(0.0, 1.0, 1.0).unwrap();
        assert_eq!(g, 0.0);
    }

    #[test]
    fn tir_is_a_value() {
        let d = unit(Vec3::new(0.8, 0.0, 0.6));
        match refract(&d, &Vec3::z(), 1.5, 1.0) {
            Refraction::TotalInternalReflection(r) => {
                assert!((r - Vec3::new(0.8, 0.0, -0.6)).norm() < 1e-15);
            }
            Refraction::Refracted(_) => panic!("expected TIR"),
        }
    }

    #[test]
    fn fresnel_reference_values() {
        // Independent closed forms: normal incidence ((n1−n2)/(n1+n2))², Brewster angle
        // (p-reflectance 0), grazing (1), and 45° air→glass n = 1.5 from the textbook
        // amplitude formulas: Rs = 0.092013363, Rp = 0.008466459, R = 0.050239911.
        assert!((fresnel_dielectric(1.0, 1.5, 1.0) - 0.04).abs() < 1e-16);
        assert!((fresnel_dielectric(0.0, 1.0, 1.5) - 1.0).abs() < 1e-15);
        let th_b = 1.5f64.atan();
        let r_b = fresnel_dielectric(th_b.cos(), 1.0, 1.5);
        let sin_t = th_b.sin() / 1.5;
        let rs = ((th_b.cos() - 1.5 * (1.0 - sin_t * sin_t).sqrt())
            / (th_b.cos() + 1.5 * (1.0 - sin_t * sin_t).sqrt()))
        .powi(2);
        assert!(
            (r_b - 0.5 * rs).abs() < 1e-15,
            "Brewster: {r_b} vs {}",
            0.5 * rs
        );
        let c = std::f64::consts::FRAC_1_SQRT_2;
        let r45 = fresnel_dielectric(c, 1.0, 1.5);
        assert!((r45 - 0.050_239_911_012_235_92).abs() < 1e-15, "{r45}");
        // Beyond the critical angle.
        assert_eq!(fresnel_dielectric(0.5, 1.5, 1.0), 1.0);
    }

    proptest! {
        #[test]
        fn refraction_obeys_snell(
            theta in 0.0f64..1.5, phi in 0.0f64..std::f64::consts::TAU, n1 in 1.0f64..3.0, n2 in 1.0f64..3.0,
            nx in -1.0f64..1.0, ny in -1.0f64..1.0,
        ) {
            let n = unit(Vec3::new(nx, ny, 1.0));
            // A direction at angle theta to n.
            let t1 = unit(n.cross(&Vec3::new(1.0, 0.3, 0.2)));
            let t2 = n.cross(&t1);
            let tangent = t1 * phi.cos() + t2 * phi.sin();
            let d = n * theta.cos() + tangent * theta.sin();
            match refract(&d, &n, n1, n2) {
                Refraction::Refracted(t) => {
                    prop_assert!((t.norm() - 1.0).abs() < 1e-14);
                    // Tangential components: n1 sin θi = n2 sin θt, same plane, same side.
                    let ti = d - n * d.dot(&n);
                    let tt = t - n * t.dot(&n);
                    prop_assert!((ti * n1 - tt * n2).norm() < 1e-14);
                    prop_assert!(t.dot(&n) > 0.0);
                }
                Refraction::TotalInternalReflection(r) => {
                    prop_assert!(n1 * theta.sin() > n2 * (1.0 - 1e-12));
                    prop_assert!((r - reflect(&d, &n)).norm() < 1e-14);
                }
            }
        }

        #[test]
        fn refraction_is_reversible(theta in 0.0f64..1.5, n1 in 1.0f64..3.0, n2 in 1.0f64..3.0) {
            let n = Vec3::z();
            let d = Vec3::new(theta.sin(), 0.0, theta.cos());
            if let Refraction::Refracted(t) = refract(&d, &n, n1, n2) {
                match refract(&(-t), &n, n2, n1) {
                    Refraction::Refracted(back) => prop_assert!((back + d).norm() < 1e-12),
                    Refraction::TotalInternalReflection(_) => prop_assert!(false, "reverse TIR"),
                }
            }
        }

        #[test]
        fn normal_orientation_does_not_matter(theta in 0.0f64..1.5, n1 in 1.0f64..3.0, n2 in 1.0f64..3.0) {
            let d = Vec3::new(theta.sin(), 0.0, theta.cos());
            let a = refract(&d, &Vec3::z(), n1, n2);
            let b = refract(&d, &-Vec3::z(), n1, n2);
            prop_assert_eq!(a, b);
        }

        #[test]
        fn fresnel_is_reciprocal(theta in 0.0f64..1.5, n1 in 1.0f64..3.0, n2 in 1.0f64..3.0) {
            // R(θi, n1 → n2) = R(θt, n2 → n1), and 0 ≤ R ≤ 1.
            let d = Vec3::new(theta.sin(), 0.0, theta.cos());
            let r = fresnel_dielectric(theta.cos(), n1, n2);
            prop_assert!((0.0..=1.0).contains(&r));
            if let Refraction::Refracted(t) = refract(&d, &Vec3::z(), n1, n2) {
                let back = fresnel_dielectric(t.z, n2, n1);
                prop_assert!((r - back).abs() < 1e-12, "{} vs {}", r, back);
            }
        }
    }
}
