//! Mirrors, Euler angles and Procedure 1 (Sec. 6 of the paper): refraction through a
//! lens computed as a mirror `M_u` about the lens plane applied after a
//! reflection-style computation, so that refraction can reuse reflection-map machinery.
//!
//! * [`mirror`]: `M_u = I − 2uuᵀ`, the reflection about the plane with unit normal `u`;
//!   `M_xy` ([`mirror_xy`]) is the one about the `xy` plane.
//! * [`euler_zxz`] / [`to_euler_zxz`]: rotations from Euler angles in Goldstein's
//!   z-x-z convention (the paper's reference \[4\]) and back, gimbal lock included.
//!   The matrix is Goldstein's `A = B C D`, which maps world (space) coordinates into
//!   the rotated (body, here lens) frame; its third row is the lens axis in world
//!   coordinates. The paper states `R⁻¹_{θ,φ,σ} = R_{−θ,−φ,−σ}`; in z-x-z that holds only
//!   with the order reversed: `euler_zxz(φ, θ, ψ)⁻¹ = euler_zxz(−ψ, −θ, −φ)`.
//! * [`procedure1`]: rotate the ray into the lens frame with `R`, compute the
//!   reflection-style ray `s'_r` (eq. 3, with eq. 5's odd sign for the third component),
//!   and return `s' = R⁻¹ · M_xy · s'_r`. Since `R⁻¹ M_xy R = M_u` with `u` the lens axis,
//!   the refracted ray is the mirror image about the lens plane of the world-space
//!   reflection-style ray; [`procedure1_chain`] composes this over several lenses
//!   (Fig. 6), and [`compose_mirrors`] composes the mirrors themselves.

use crate::math::{Mat3, Vec3};
use crate::optics::ThickLens;
use crate::optics::trace::{
    Model, Status, TraceOptions, TraceResult, trace_exact_from, trace_paraxial_from,
};

/// `M_u = I − 2uuᵀ`: the reflection about the plane through the origin with unit
/// normal `u` (`u` must be unit; see [`try_mirror`] otherwise).
///
/// ```
/// use lensfit::math::{Mat3, Vec3};
/// use lensfit::optics::mirror::mirror;
/// let m = mirror(&Vec3::z());
/// assert_eq!(m * Vec3::new(1.0, 2.0, 3.0), Vec3::new(1.0, 2.0, -3.0));
/// assert_eq!(m * m, Mat3::identity());
/// ```
pub fn mirror(u: &Vec3) -> Mat3 {
    Mat3::identity() - (u * u.transpose()) * 2.0
}

/// [`mirror`] about the plane with normal `u` of any non-zero finite length; `None`
/// for a zero or non-finite `u`.
pub fn try_mirror(u: &Vec3) -> Option<Mat3> {
    let m = u.amax();
    if !(m.is_finite() && m > 0.0) {
        return None;
    }
    let v = u / m;
    Some(mirror(&(v / v.norm())))
}

/// `M_xy`, the reflection about the `xy` plane: `diag(1, 1, −1)`.
pub fn mirror_xy() -> Mat3 {
    Mat3::from_diagonal(&Vec3::new(1.0, 1.0, -1.0))
}

/// The product `M_un ⋯ M_u2 · M_u1` of the mirrors about the planes with the given unit
/// normals, the first applied first. Its determinant is `(−1)ⁿ`; two mirrors make a
/// rotation by twice the angle between their planes about the planes' common line.
pub fn compose_mirrors(normals: &[Vec3]) -> Mat3 {
    normals
        .iter()
        .fold(Mat3::identity(), |acc, u| mirror(u) * acc)
}

/// Goldstein's z-x-z rotation `A = B(ψ) C(θ) D(φ)`: `φ` about `z`, then `θ` about the new
/// `x` (the line of nodes), then `ψ` about the new `z`. `A` maps world coordinates into
/// the rotated frame (a passive rotation): its rows are the rotated frame's axes in
/// world coordinates.
///
/// ```
/// use lensfit::optics::mirror::{euler_zxz, to_euler_zxz};
/// let a = euler_zxz(0.3, 0.5, -1.2);
/// // The third row is the rotated z axis: (sin θ sin φ, −sin θ cos φ, cos θ).
/// assert!((a[(2, 2)] - 0.5f64.cos()).abs() < 1e-16);
/// let (phi, theta, psi) = to_euler_zxz(&a);
/// assert!((phi - 0.3).abs() < 1e-15 && (theta - 0.5).abs() < 1e-15 && (psi + 1.2).abs() < 1e-15);
/// ```
pub fn euler_zxz(phi: f64, theta: f64, psi: f64) -> Mat3 {
    let (sf, cf) = phi.sin_cos();
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = psi.sin_cos();
    Mat3::new(
        cp * cf - ct * sf * sp,
        cp * sf + ct * cf * sp,
        sp * st,
        -sp * cf - ct * sf * cp,
        -sp * sf + ct * cf * cp,
        cp * st,
        st * sf,
        -st * cf,
        ct,
    )
}

/// The z-x-z Euler angles `(φ, θ, ψ)` of a rotation matrix in the convention of
/// [`euler_zxz`], with `θ ∈ [0, π]` and `φ, ψ ∈ (−π, π]`.
///
/// At gimbal lock (`sin θ = 0`) only `φ + ψ` (θ = 0) or `φ − ψ` (θ = π) is defined; the
/// answer is then `ψ = 0`. Near it, `φ` comes from the third row and `ψ` from the
/// well-conditioned combination of the upper 2×2 block — `φ + ψ = atan2(a12 − a21,
/// a11 + a22)` for `θ < π/2`, `φ − ψ = atan2(a12 + a21, a11 − a22)` otherwise — so that
/// `euler_zxz` of the answer reproduces the matrix to rounding for every `θ`.
/// `m` must be a rotation (orthonormal, determinant 1).
pub fn to_euler_zxz(m: &Mat3) -> (f64, f64, f64) {
    let (a11, a12, a13) = (m[(0, 0)], m[(0, 1)], m[(0, 2)]);
    let (a21, a22, a23) = (m[(1, 0)], m[(1, 1)], m[(1, 2)]);
    let (a31, a32, a33) = (m[(2, 0)], m[(2, 1)], m[(2, 2)]);
    let s_row = a31.hypot(a32);
    let s_col = a13.hypot(a23);
    let sin_t = 0.5 * (s_row + s_col);
    let theta = sin_t.atan2(a33);
    let near_zero = a33 > 0.0;
    let combo = if near_zero {
        // φ + ψ
        (a12 - a21).atan2(a11 + a22)
    } else {
        // φ − ψ
        (a12 + a21).atan2(a11 - a22)
    };
    // At or within rounding of gimbal lock (sin θ ≤ 2ε, e.g. θ = π in f64) the third
    // row carries no angle: answer the canonical ψ = 0.
    let (phi, psi) = if s_row <= 2.0 * f64::EPSILON {
        (combo, 0.0)
    } else {
        let phi = a31.atan2(-a32);
        let psi = if near_zero { combo - phi } else { phi - combo };
        (phi, psi)
    };
    (wrap(phi), theta, wrap(psi))
}

/// An angle in `(−π, π]`.
fn wrap(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let mut a = a % TAU;
    if a <= -PI {
        a += TAU;
    } else if a > PI {
        a -= TAU;
    }
    a
}

/// A [`ThickLens`] placed in the world: `rotation` maps world vectors into the lens
/// frame (rows = lens axes in world coordinates, the third the optical axis) and
/// `origin` is vertex 1 in world coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlacedLens {
    /// World → lens-frame rotation `R`.
    pub rotation: Mat3,
    /// Vertex 1 in world coordinates.
    pub origin: Vec3,
    /// The prescription in the lens frame.
    pub lens: ThickLens,
}

impl PlacedLens {
    /// A lens whose frame is [`euler_zxz`]`(phi, theta, psi)` (the paper's
    /// `R_{θ,φ,σ}`), with vertex 1 at `origin`.
    pub fn from_euler(phi: f64, theta: f64, psi: f64, origin: Vec3, lens: ThickLens) -> Self {
        PlacedLens {
            rotation: euler_zxz(phi, theta, psi),
            origin,
            lens,
        }
    }

    /// The optical axis (unit, world): the third row of `rotation`.
    pub fn axis(&self) -> Vec3 {
        self.rotation.row(2).transpose()
    }

    /// `M_u` about the lens plane (`u` = the axis); equal to `R⁻¹ · M_xy · R`.
    pub fn mirror(&self) -> Mat3 {
        mirror(&self.axis())
    }

    /// A world point in the lens frame.
    pub fn to_lens_point(&self, p: &Vec3) -> Vec3 {
        self.rotation * (p - self.origin)
    }

    /// A lens-frame point in the world.
    pub fn to_world_point(&self, q: &Vec3) -> Vec3 {
        self.origin + self.rotation.transpose() * q
    }
}

/// The steps of [`procedure1`] for one ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Procedure1 {
    /// The trace's status (the other fields are meaningful for [`Status::Ok`]; for
    /// `Tir` and `Miss` they carry the trace's direction through the same steps).
    pub status: Status,
    /// Step 2: the reflection-style ray `s'_r` in the lens frame, `(S'x, S'y, −ζ')`
    /// (eq. 3 with eq. 5's sign for an odd number of reflections).
    pub reflected: Vec3,
    /// Step 3: the refracted direction in the world, `R⁻¹ · M_xy · s'_r`.
    pub refracted: Vec3,
    /// Where the ray leaves the lens, in the world.
    pub exit_point: Vec3,
    /// The underlying trace, in the lens frame.
    pub trace: TraceResult,
}

/// Procedure 1: the refracted ray through `placed` as a by-product of a reflection-style
/// computation. `point` is any point on the incident ray and `dir` its unit direction,
/// both in the world; `model` chooses the exact trace or eq. 8 for step 2.
pub fn procedure1(
    placed: &PlacedLens,
    point: &Vec3,
    dir: &Vec3,
    model: Model,
    opts: &TraceOptions,
) -> Procedure1 {
    // Step 1: rotate a and s into the lens frame.
    let a = placed.to_lens_point(point);
    let s = placed.rotation * dir;
    // Step 2: the reflection-style ray from the rotated a and s.
    let trace = match model {
        Model::Exact => trace_exact_from(&placed.lens, &a, &s, opts),
        Model::Paraxial => trace_paraxial_from(&placed.lens, &a, &s),
    };
    let m_xy = mirror_xy();
    let reflected = m_xy * trace.direction;
    // Step 3: s' = R⁻¹ · M_xy · s'_r.
    let refracted = placed.rotation.transpose() * (m_xy * reflected);
    Procedure1 {
        status: trace.status,
        reflected,
        refracted,
        exit_point: placed.to_world_point(&trace.exit_point),
        trace,
    }
}

/// The result of [`procedure1_chain`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChainResult {
    /// [`Status::Ok`] when the ray crossed every lens, else the status at `stopped_at`.
    pub status: Status,
    /// The index of the lens that stopped the ray, if one did.
    pub stopped_at: Option<usize>,
    /// The last exit point (world).
    pub point: Vec3,
    /// The last refracted direction (world).
    pub direction: Vec3,
    /// `M_un ⋯ M_u1` over the lenses crossed: the mirrors applied along the way.
    pub mirrors: Mat3,
}

/// Procedure 1 through several lenses in order (Fig. 6): the exit ray of each lens is
/// the incident ray of the next.
pub fn procedure1_chain(
    lenses: &[PlacedLens],
    point: &Vec3,
    dir: &Vec3,
    model: Model,
    opts: &TraceOptions,
) -> ChainResult {
    let mut point = *point;
    let mut dir = *dir;
    let mut mirrors = Mat3::identity();
    for (i, placed) in lenses.iter().enumerate() {
        let r = procedure1(placed, &point, &dir, model, opts);
        if r.status != Status::Ok {
            return ChainResult {
                status: r.status,
                stopped_at: Some(i),
                point,
                direction: dir,
                mirrors,
            };
        }
        point = r.exit_point;
        dir = r.refracted;
        mirrors = placed.mirror() * mirrors;
    }
    ChainResult {
        status: Status::Ok,
        stopped_at: None,
        point,
        direction: dir,
        mirrors,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optics::snell::{Refraction, refract};
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn max_abs(m: &Mat3) -> f64 {
        m.iter().fold(0.0f64, |a, v| a.max(v.abs()))
    }

    fn unit(v: Vec3) -> Vec3 {
        v / v.norm()
    }

    fn angles() -> impl Strategy<Value = (f64, f64, f64)> {
        let theta = prop_oneof![
            0.0f64..PI,
            Just(0.0),
            Just(PI),
            (0.0f64..1e-9),
            (0.0f64..1e-9).prop_map(|e| PI - e),
        ];
        (-PI..PI, theta, -PI..PI)
    }

    #[test]
    fn paper_inverse_needs_the_order_reversed() {
        let (phi, theta, psi) = (0.3, 0.5, 0.7);
        let r = euler_zxz(phi, theta, psi);
        let inv = euler_zxz(-psi, -theta, -phi);
        assert!(max_abs(&(inv * r - Mat3::identity())) < 1e-15);
        assert!(max_abs(&(r.transpose() - inv)) < 1e-15);
        // As printed, R_{−θ,−φ,−σ} is not the inverse.
        let printed = euler_zxz(-phi, -theta, -psi);
        assert!(max_abs(&(printed * r - Mat3::identity())) > 0.1);
    }

    #[test]
    fn gimbal_lock() {
        for &(phi, theta, psi) in &[(0.4, 0.0, 0.3), (0.4, PI, 0.3), (-3.0, 0.0, 2.5)] {
            let m = euler_zxz(phi, theta, psi);
            let (p, t, s) = to_euler_zxz(&m);
            assert_eq!(s, 0.0);
            assert!((t - theta).abs() < 1e-15);
            assert!(max_abs(&(euler_zxz(p, t, s) - m)) < 1e-15);
        }
    }

    #[test]
    fn mirror_about_lens_plane_is_conjugated_m_xy() {
        let p = PlacedLens::from_euler(
            0.7,
            1.1,
            -0.4,
            Vec3::zeros(),
            ThickLens {
                rho1: 1.0,
                rho2: -1.0,
                thickness: 0.1,
                ior: 1.5,
                aperture: None,
            },
        );
        let conj = p.rotation.transpose() * mirror_xy() * p.rotation;
        assert!(max_abs(&(conj - p.mirror())) < 1e-15);
    }

    /// An independent world-space tracer: sphere centres and radii in the world,
    /// textbook centre-based intersection, [`refract`] with radial normals.
    fn world_trace(placed: &PlacedLens, point: &Vec3, dir: &Vec3) -> Option<(Vec3, Vec3)> {
        let axis = placed.axis();
        let l = &placed.lens;
        let surfaces = [(l.rho1, 0.0, 1.0, l.ior), (l.rho2, l.thickness, l.ior, 1.0)];
        let mut p = *point;
        let mut d = *dir;
        for (c, v, n1, n2) in surfaces {
            let vertex = placed.origin + axis * v;
            let (hit, normal) = if c == 0.0 {
                let t = (vertex - p).dot(&axis) / d.dot(&axis);
                (p + d * t, axis)
            } else {
                let r = 1.0 / c;
                let centre = vertex + axis * r;
                let oc = p - centre;
                let b = oc.dot(&d);
                let disc = b * b - (oc.norm_squared() - r * r);
                if disc < 0.0 {
                    return None;
                }
                // The root on the vertex's side of the centre.
                let cand = [-b - disc.sqrt(), -b + disc.sqrt()];
                let hit = cand.iter().map(|t| p + d * *t).min_by(|x, y| {
                    (x - vertex)
                        .norm()
                        .partial_cmp(&(y - vertex).norm())
                        .unwrap_or(std::cmp::Ordering::Equal)
                })?;
                (hit, (hit - centre) / r.abs())
            };
            d = match refract(&d, &normal, n1, n2) {
                Refraction::Refracted(t) => t,
                Refraction::TotalInternalReflection(_) => return None,
            };
            p = hit;
        }
        Some((p, d))
    }

    fn lens() -> impl Strategy<Value = ThickLens> {
        (0.2f64..2.0, -2.0f64..-0.2, 0.05f64..0.5, 1.2f64..2.0).prop_map(|(r1, r2, d, n)| {
            ThickLens {
                rho1: r1,
                rho2: r2,
                thickness: d,
                ior: n,
                aperture: None,
            }
        })
    }

    proptest! {
        #[test]
        fn euler_round_trip((phi, theta, psi) in angles()) {
            let m = euler_zxz(phi, theta, psi);
            prop_assert!(max_abs(&(m * m.transpose() - Mat3::identity())) < 1e-15);
            prop_assert!((m.determinant() - 1.0).abs() < 1e-15);
            let axis = Vec3::new(theta.sin() * phi.sin(), -theta.sin() * phi.cos(), theta.cos());
            prop_assert!((m.row(2).transpose() - axis).norm() < 1e-15);
            let (p, t, s) = to_euler_zxz(&m);
            prop_assert!((0.0..=PI).contains(&t));
            prop_assert!(max_abs(&(euler_zxz(p, t, s) - m)) < 2e-15, "{:?} → {:?}", (phi, theta, psi), (p, t, s));
            // Away from gimbal lock the angles themselves come back.
            if theta.sin() > 1e-3 {
                prop_assert!((wrap(p - phi)).abs() < 1e-12 && (t - theta).abs() < 1e-12 && (wrap(s - psi)).abs() < 1e-12);
            }
        }

        #[test]
        fn mirror_identities(x in -1.0f64..1.0, y in -1.0f64..1.0, z in -1.0f64..1.0, v in proptest::array::uniform3(-1.0f64..1.0)) {
            prop_assume!(x * x + y * y + z * z > 1e-6);
            let u = unit(Vec3::new(x, y, z));
            let m = mirror(&u);
            // Each entry of M carries ~2ε, |u|² = 1 ± 2ε; M² sums three such products.
            prop_assert!(max_abs(&(m * m - Mat3::identity())) < 16.0 * f64::EPSILON);
            prop_assert!((m.determinant() + 1.0).abs() < 8.0 * f64::EPSILON);
            prop_assert!(max_abs(&(m - m.transpose())) == 0.0);
            prop_assert!((m * u + u).norm() < 8.0 * f64::EPSILON);
            let v = Vec3::from(v);
            let in_plane = v - u * u.dot(&v);
            prop_assert!((m * in_plane - in_plane).norm() < 8.0 * f64::EPSILON);
            prop_assert!(max_abs(&(try_mirror(&(u * 7.0)).unwrap() - m)) < 8.0 * f64::EPSILON);
        }

        #[test]
        fn two_mirrors_rotate_by_twice_their_angle(
            alpha in -PI..PI, beta in -PI..PI, (phi, theta, psi) in angles(),
            v in proptest::array::uniform3(-1.0f64..1.0),
        ) {
            // Normals at angles α, β in a plane ⊥ w: M_b M_a is the rotation by 2(β − α)
            // about w. Built in a random frame Q.
            let q = euler_zxz(phi, theta, psi).transpose();
            let a = q * Vec3::new(alpha.cos(), alpha.sin(), 0.0);
            let b = q * Vec3::new(beta.cos(), beta.sin(), 0.0);
            let w = q * Vec3::z();
            let composed = compose_mirrors(&[a, b]);
            let angle = 2.0 * (beta - alpha);
            let rot = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(w), angle);
            prop_assert!(max_abs(&(composed - rot.matrix())) < 1e-14);
            prop_assert!((composed.determinant() - 1.0).abs() < 1e-14);
            let v = Vec3::from(v);
            prop_assert!((composed * v - rot * v).norm() < 1e-14);
        }

        #[test]
        fn composed_mirrors_alternate_determinant(ns in proptest::collection::vec(proptest::array::uniform3(-1.0f64..1.0), 1..7)) {
            let us: Vec<Vec3> = ns.iter().map(|n| Vec3::from(*n)).filter(|n| n.norm() > 1e-3).map(unit).collect();
            let m = compose_mirrors(&us);
            let expect = if us.len() % 2 == 0 { 1.0 } else { -1.0 };
            prop_assert!((m.determinant() - expect).abs() < 1e-13);
            prop_assert!(max_abs(&(m * m.transpose() - Mat3::identity())) < 1e-13);
        }

        #[test]
        fn procedure1_equals_direct_refraction(
            l in lens(), (phi, theta, psi) in angles(), o in proptest::array::uniform3(-2.0f64..2.0),
            hx in -0.3f64..0.3, hy in -0.3f64..0.3, ax in -0.2f64..0.2, ay in -0.2f64..0.2,
        ) {
            let placed = PlacedLens::from_euler(phi, theta, psi, Vec3::from(o), l);
            let radius = 1.0 / l.rho1.max(-l.rho2);
            // A ray in the lens frame, moved to a world point 3 units before vertex 1.
            let dir_l = unit(Vec3::new(ax, ay, 1.0));
            let p_l = Vec3::new(hx * radius, hy * radius, 0.0) - dir_l * 3.0;
            let point = placed.to_world_point(&p_l);
            let dir = placed.rotation.transpose() * dir_l;
            let r = procedure1(&placed, &point, &dir, Model::Exact, &TraceOptions::default());
            let direct = world_trace(&placed, &point, &dir);
            // Rays beyond the rim (negative path inside the glass) are misses here but
            // not for the textbook tracer, which knows no rim.
            prop_assume!(r.trace.miss != Some(crate::optics::trace::Miss::NegativePath));
            match direct {
                Some((exit, d)) => {
                    prop_assert_eq!(r.status, Status::Ok);
                    prop_assert!((r.refracted - d).norm() < 1e-12, "{:?} vs {:?}", r.refracted, d);
                    prop_assert!((r.exit_point - exit).norm() < 1e-12);
                    // The refracted ray is M_u of the world-space reflection-style ray.
                    let reflected_world = placed.rotation.transpose() * r.reflected;
                    prop_assert!((placed.mirror() * reflected_world - r.refracted).norm() < 1e-14);
                    // s'_r has the odd-parity third component of eq. 5.
                    prop_assert!(r.reflected.z < 0.0);
                }
                None => prop_assert_ne!(r.status, Status::Ok),
            }
        }

        #[test]
        fn chain_equals_lens_by_lens_direct_refraction(
            l1 in lens(), l2 in lens(), t1 in 0.0f64..0.3, t2 in 0.0f64..0.3,
            hx in -0.2f64..0.2, hy in -0.2f64..0.2,
        ) {
            // Two lenses in a row, the second tilted and shifted along the first's axis.
            let a = PlacedLens::from_euler(0.2, t1, 0.0, Vec3::zeros(), l1);
            let b = PlacedLens::from_euler(-0.5, t2, 0.1, a.axis() * 2.0, l2);
            let r1 = 1.0 / l1.rho1.max(-l1.rho2);
            let dir = a.axis();
            let point = a.to_world_point(&Vec3::new(hx * r1, hy * r1, -1.0));
            let chain = procedure1_chain(&[a, b], &point, &dir, Model::Exact, &TraceOptions::default());
            let direct = world_trace(&a, &point, &dir).and_then(|(p, d)| world_trace(&b, &p, &d));
            if let (Status::Ok, Some((p, d))) = (chain.status, direct) {
                prop_assert!((chain.direction - d).norm() < 1e-11);
                prop_assert!((chain.point - p).norm() < 1e-11);
                prop_assert!(max_abs(&(chain.mirrors - b.mirror() * a.mirror())) < 1e-15);
            }
        }
    }
}
