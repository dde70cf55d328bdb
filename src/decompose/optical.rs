//! How far a lens bends rays differently from the mesh faces it stands for.
//!
//! Owns the comparison of one face (a point and a unit normal, in the lens frame) with
//! a lens ([`LensShape`]): which part of the lens the face belongs to, its distance and
//! normal angle to that part, and the **optical deviation** — the angle between the
//! direction in which a ray leaves the fitted lens and the direction in which it would
//! leave if the lens had this face's true position and normal. [`compare`] computes all
//! of it; [`super`] aggregates it over a domain.
//!
//! # The estimate
//!
//! The rays are those the lens is fitted for: a bundle travelling along the axis
//! (`+z`), entering surface 1 (in air) and leaving by surface 2 (in glass of index `ν`).
//! A face on surface 1 with true unit normal `n` where the fitted cap has normal `m`:
//!
//! 1. **Normal error, exact at the face.** Refract `+z` at both normals with the exact
//!    vector Snell law ([`crate::optics::snell::refract`]); the internal directions
//!    differ by the angle `Δ`. Near normal incidence `Δ ≈ (1 − 1/ν)·δθ` for a normal
//!    error `δθ`; at oblique incidence the exact refraction carries the true
//!    derivative `1 − cos θi / (ν cos θt)`.
//! 2. **Carried to the exit.** The internal error leaves through surface 2 magnified by
//!    the exact glass→air angular magnification `g = ν cos θ₂ / cos θ₂'` at the fitted
//!    exit (incidence `θ₂` on surface 2 at the same height), and, having travelled the
//!    path `L` to surface 2, it meets that surface `L·Δ` away from the fitted exit,
//!    where the exit surface's power `γ₂ = (ν − 1)ρ₂` (eq. 7) turns the shift into a
//!    further `γ₂·L·Δ`. In all: `δ_n = |g + γ₂ L|·Δ`. Paraxially this is
//!    `(ν + γ₂ d)·Δ = ν·δ·Δ` with `δ = 1 + γ₂ d/ν` the transfer's `δ` (eq. 6): the
//!    reduced direction error `νΔ` propagated by the lens's own matrix.
//! 3. **Position error.** A face displaced by `Δz` along the axis from its cap
//!    refracts the ray `Δz` earlier or later; the internal ray, of slope `u`, then
//!    meets surface 2 at a height `u·Δz` off, and leaves deviated by
//!    `δ_p = |γ₂|·u·|Δz|`. Paraxially `u = |γ₁| h / ν`, and `δ_p` is the derivative of
//!    eq. 8's `γ` with respect to the thickness, times the height: a displaced face acts
//!    as a local change of thickness.
//!
//! A face on surface 2 is met by the fitted internal ray (the ray `+z` refracted by the
//! fitted surface 1 at the same height: a thin-lens approximation of where it came
//! from); refracting it into air at `n` and at `m` gives `δ_n` directly, exactly, and a
//! displacement `Δz` moves the exit point by `u·Δz` across the fitted cap, whose normal
//! turns by `ρ₂ u Δz` there: `δ_p = |γ₂|·u·|Δz|` again. The face's estimate is
//! `δ = δ_n + δ_p` (the two may add in the worst case), capped at `π/2`, which also
//! stands for a ray that one surface refracts and the other totally reflects.
//!
//! Rim faces (those the cylinder of radius `aperture` between the caps explains best)
//! are passed by the axial rays unrefracted — the fitted lens has no cap there — while
//! the true face bends them: their deviation is that bending, the angle between `+z`
//! and `+z` refracted into the glass at `n`. A face truly on the rim is parallel to the
//! axis and carries no axial flux, so this only counts where a domain's faces are
//! explained by the rim although light along the axis crosses them. A **shell** (one surface only: an open sheet) is a
//! single interface: its deviation is `Δ`, the difference of the refracted directions.
//!
//! Domains aggregate `δ` over the flux of the axial bundle, each face weighted by its
//! area projected on the lens plane, `A·|n·z|`, times the light the fitted lens lets
//! through there ([`FaceResidual::transmittance`]: unpolarised Fresnel at both
//! surfaces, so near-grazing faces, which pass little light, count little) (see
//! [`super::DomainError`]). The tests
//! check `δ` against exact traces ([`crate::optics::trace::trace_exact`]) through lenses
//! with perturbed curvatures, thickness and tilt.

use crate::fit::surface::geometric_distance;
use crate::math::Vec3;
use crate::optics::snell::{Refraction, fresnel_dielectric, refract};

/// The part of a lens a face is compared with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    /// Surface 1 (`rho1`), met first.
    Front,
    /// Surface 2 (`rho2`), met last.
    Back,
    /// The cylinder of radius `aperture` between the caps.
    Rim,
}

/// A lens in its own frame, as the comparison needs it: the frame of
/// [`crate::fit::Lens`] (axis `+z`, vertex 1 at `z = v1`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LensShape {
    /// Curvature of surface 1.
    pub rho1: f64,
    /// Curvature of surface 2 (ignored for a shell).
    pub rho2: f64,
    /// `z` of vertex 1.
    pub v1: f64,
    /// `z` of vertex 2 (equal to `v1` for a shell).
    pub v2: f64,
    /// Semi-aperture.
    pub aperture: f64,
    /// Index of refraction.
    pub ior: f64,
    /// One surface only (surface 1): an open sheet, or one side of a solid.
    pub shell: bool,
    /// For a shell: the axial light leaves the glass there (glass → air) rather than
    /// entering it.
    pub exit: bool,
}

/// One face compared with a lens (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaceResidual {
    /// The part the face is compared with: the one that explains it best.
    pub part: Part,
    /// Distance from the face's point to that part, in the lens's units.
    pub distance: f64,
    /// Angle between the face's normal line and the part's, in radians (`0..=π/2`).
    pub normal_angle: f64,
    /// Estimated deviation of the axial rays through the face, in radians (`0..=π/2`).
    pub deviation: f64,
    /// The fraction of the axial light at the face that gets through (unpolarised
    /// Fresnel transmittance at both surfaces, 0 beyond total internal reflection; 1 on
    /// the rim, which the lens passes unrefracted): near-grazing rays carry little
    /// light. At the face itself, the larger of what the fitted surface and the true
    /// face let through, so that neither a fit that reflects where the face transmits
    /// nor the reverse hides its error.
    pub transmittance: f64,
}

/// `z` of the cap `(z0, ρ)` at distance `r` from the axis, on the sheet through its
/// vertex; `None` beyond the sphere's silhouette (`|ρ| r > 1`).
#[inline]
pub(crate) fn cap_z(z0: f64, rho: f64, r: f64) -> Option<f64> {
    let cr = rho.abs() * r;
    if cr > 1.0 {
        return None;
    }
    // ρr²/(1 + √(1 − ρ²r²)): no cancellation, regular as ρ → 0.
    let root = ((1.0 - cr) * (1.0 + cr)).sqrt();
    Some(z0 + rho * r * r / (1.0 + root))
}

/// The unit normal (pointing along `+z` at the vertex) of the sphere of the cap
/// `(z0, ρ)` at point `q`, and whether `q` lies on the vertex's side of the sphere's
/// equator (the part of the sphere the cap is made of).
#[inline]
fn cap_normal(z0: f64, rho: f64, q: &Vec3) -> (Vec3, bool) {
    let w = q.z - z0;
    let g = Vec3::new(-rho * q.x, -rho * q.y, 1.0 - rho * w);
    match g.try_normalize(0.0) {
        Some(n) => (n, g.z > 0.0),
        None => (Vec3::z(), false),
    }
}

/// Angle between two unit lines (either orientation), accurate at small angles.
#[inline]
fn line_angle(a: &Vec3, b: &Vec3) -> f64 {
    a.cross(b).norm().atan2(a.dot(b).abs())
}

/// Angle between two unit directions.
#[inline]
fn dir_angle(a: &Vec3, b: &Vec3) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

impl LensShape {
    /// `z` range of the rim cylinder: from the lower to the upper end of the caps at
    /// the aperture.
    fn rim_range(&self) -> (f64, f64) {
        let a = self.aperture;
        let at = |z0: f64, rho: f64| cap_z(z0, rho, a).unwrap_or(z0 + rho.signum() / rho.abs());
        let z1 = at(self.v1, self.rho1);
        let z2 = at(self.v2, self.rho2);
        (
            self.v1.min(z1).min(self.v2.min(z2)),
            self.v2.max(z2).max(self.v1.max(z1)),
        )
    }
}

/// The part of a lens that explains a face best, without the optical estimate: what
/// the search needs for every face it prices.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Location {
    /// The part.
    pub part: Part,
    /// Distance from the face's point to the part.
    pub distance: f64,
    /// `sin²` of the angle between the face's normal line and the part's.
    pub sin2: f64,
    /// The part's unit normal nearest the face.
    normal: Vec3,
}

impl Location {
    /// `sin² θ + (distance / scale)²`: the price of explaining the face by this part,
    /// `scale` being the length that weighs as much as a right angle.
    pub fn price(&self, scale: f64) -> f64 {
        let d = self.distance / scale;
        self.sin2 + d * d
    }
}

/// Finds the part of `lens` that explains the face at lens-frame point `q` with unit
/// normal `n` (either orientation) best: the lowest [`Location::price`] among surface 1,
/// surface 2 and the rim (surface 1 only for a shell). A point beyond a cap's equator
/// is a right angle off that cap.
pub fn locate(lens: &LensShape, q: &Vec3, n: &Vec3, scale: f64) -> Location {
    let u = 0.5 * (q.x * q.x + q.y * q.y);
    let r = (2.0 * u).sqrt();
    let cap = |part: Part, z0: f64, rho: f64| {
        let distance = geometric_distance(u, q.z, z0, rho).abs();
        let (normal, on_cap) = cap_normal(z0, rho, q);
        let sin2 = if on_cap {
            n.cross(&normal).norm_squared().min(1.0)
        } else {
            1.0
        };
        Location {
            part,
            distance,
            sin2,
            normal,
        }
    };
    let mut best = cap(Part::Front, lens.v1, lens.rho1);
    if !lens.shell {
        let back = cap(Part::Back, lens.v2, lens.rho2);
        if back.price(scale) < best.price(scale) {
            best = back;
        }
        if r > 0.0 {
            let (lo, hi) = lens.rim_range();
            let dz = (lo - q.z).max(q.z - hi).max(0.0);
            let normal = Vec3::new(q.x / r, q.y / r, 0.0);
            let rim = Location {
                part: Part::Rim,
                distance: (r - lens.aperture).hypot(dz),
                sin2: n.cross(&normal).norm_squared().min(1.0),
                normal,
            };
            if rim.price(scale) < best.price(scale) {
                best = rim;
            }
        }
    }
    best
}

/// Compares the face at lens-frame point `q` with unit normal `n` (either orientation)
/// with `lens`: [`locate`], then the optical estimate of the module docs. `scale` is
/// the length that weighs as much as a right angle of normal error when choosing the
/// part that explains the face.
pub fn compare(lens: &LensShape, q: &Vec3, n: &Vec3, scale: f64) -> FaceResidual {
    let at = locate(lens, q, n, scale);
    let r = q.xy().norm();
    let m = at.normal;
    // Rays run along the axis, so the fitted ray meets the fitted cap at the face's
    // height, not at the point nearest the face: compare the normals there.
    let at_height = |z0: f64, rho: f64| {
        cap_z(z0, rho, r).map_or(m, |zc| cap_normal(z0, rho, &Vec3::new(q.x, q.y, zc)).0)
    };
    let (deviation, transmittance) = match at.part {
        // The fitted lens lets an axial ray at a rim face through unrefracted (it
        // passes the rim, outside the caps); the true face bends it.
        Part::Rim => match refract(&Vec3::z(), n, 1.0, lens.ior) {
            Refraction::Refracted(t) => (dir_angle(&Vec3::z(), &t), 1.0),
            Refraction::TotalInternalReflection(_) => (std::f64::consts::FRAC_PI_2, 1.0),
        },
        Part::Front if lens.shell => {
            let (from, to) = if lens.exit {
                (lens.ior, 1.0)
            } else {
                (1.0, lens.ior)
            };
            single_interface(n, &at_height(lens.v1, lens.rho1), from, to)
        }
        Part::Front => {
            let o = Vec3::new(q.x, q.y, q.z - lens.v1);
            front_deviation(lens, &o, n, &at_height(lens.v1, lens.rho1))
        }
        Part::Back => back_deviation(lens, q, n, &at_height(lens.v2, lens.rho2)),
    };
    let normal_angle = if at.sin2 >= 1.0 {
        std::f64::consts::FRAC_PI_2
    } else {
        line_angle(n, &m)
    };
    FaceResidual {
        part: at.part,
        distance: at.distance,
        normal_angle,
        deviation: deviation.min(std::f64::consts::FRAC_PI_2),
        transmittance,
    }
}

/// Unpolarised Fresnel transmittance of the unit direction `t` at unit normal `m`,
/// from index `from` into `to`.
fn transmit(t: &Vec3, m: &Vec3, from: f64, to: f64) -> f64 {
    1.0 - fresnel_dielectric(t.dot(m), from, to)
}

/// Deviation of `+z` refracted from index `from` into `to` at `n` rather than `m`,
/// and the transmittance at `m`.
fn single_interface(n: &Vec3, m: &Vec3, from: f64, to: f64) -> (f64, f64) {
    let z = Vec3::z();
    let t = transmit(&z, m, from, to).max(transmit(&z, n, from, to));
    let d = match (refract(&z, n, from, to), refract(&z, m, from, to)) {
        (Refraction::Refracted(a), Refraction::Refracted(b)) => dir_angle(&a, &b),
        (Refraction::TotalInternalReflection(a), Refraction::TotalInternalReflection(b)) => {
            dir_angle(&a, &b)
        }
        _ => std::f64::consts::FRAC_PI_2,
    };
    (d, t)
}

/// Glass→air angular magnification `ν cos θ / cos θ'` of the unit internal direction
/// `t` at unit normal `m`; `None` under total internal reflection.
fn exit_gain(t: &Vec3, m: &Vec3, nu: f64) -> Option<f64> {
    let cos_in = t.dot(m).abs().min(1.0);
    let sin_in = ((1.0 - cos_in) * (1.0 + cos_in)).sqrt();
    let sin_out = nu * sin_in;
    if sin_out >= 1.0 {
        return None;
    }
    Some(nu * cos_in / ((1.0 - sin_out) * (1.0 + sin_out)).sqrt())
}

/// Steps 1–3 of the module docs for a face on surface 1; `q` in the optics frame
/// (vertex 1 at `z = 0`).
fn front_deviation(lens: &LensShape, q: &Vec3, n: &Vec3, m: &Vec3) -> (f64, f64) {
    let half_pi = std::f64::consts::FRAC_PI_2;
    let nu = lens.ior;
    let z = Vec3::z();
    let t_in = transmit(&z, m, 1.0, nu).max(transmit(&z, n, 1.0, nu));
    let (t_true, t_fit) = match (refract(&z, n, 1.0, nu), refract(&z, m, 1.0, nu)) {
        (Refraction::Refracted(a), Refraction::Refracted(b)) if b.z > 0.0 => (a, b),
        _ => return (half_pi, t_in),
    };
    let delta = dir_angle(&t_true, &t_fit);
    // The fitted exit: where the fitted internal ray meets surface 2 (a plane through
    // vertex 2 if it misses the sphere).
    let d = (lens.v2 - lens.v1).max(0.0);
    let (path, m2) = meet_cap(q, &t_fit, d, lens.rho2).unwrap_or(((d - q.z).max(0.0) / t_fit.z, z));
    let t = t_in * transmit(&t_fit, &m2, nu, 1.0);
    // The exact exit of both internal rays through the same fitted exit surface gives
    // the gain actually applied to this error (g itself for small errors).
    let gain = match (
        refract(&t_true, &m2, nu, 1.0),
        refract(&t_fit, &m2, nu, 1.0),
    ) {
        (Refraction::Refracted(a), Refraction::Refracted(b)) if delta > 0.0 => {
            dir_angle(&a, &b) / delta
        }
        (Refraction::Refracted(_), Refraction::Refracted(_)) => 0.0,
        // Both rays are reflected back into the glass by the exit surface: the lens
        // traps them as the true surface does, off by the reflected rays' angle.
        (Refraction::TotalInternalReflection(a), Refraction::TotalInternalReflection(b)) => {
            return (dir_angle(&a, &b), t);
        }
        _ => return (half_pi, t),
    };
    let Some(g) = exit_gain(&t_fit, &m2, nu) else {
        return (half_pi, t);
    };
    let gain = if delta > 0.0 { gain } else { g };
    // A shift across the ray meets the (tilted) exit surface 1/cos θ₂ farther along it.
    let cos_in = t_fit.dot(&m2).abs().max(f64::MIN_POSITIVE);
    let turn = (g - 1.0) * lens.rho2 / cos_in;
    let normal_term = (gain + turn * path).abs() * delta;
    let slope = t_fit.xy().norm() / t_fit.z;
    let dz = cap_z(0.0, lens.rho1, q.xy().norm()).map_or(0.0, |z1| q.z - z1);
    (normal_term + turn.abs() * slope * dz.abs(), t)
}

/// The fitted internal ray that reaches distance `r` from the axis at height `qz`
/// (lens frame): `+z` refracted by surface 1 at the entry height found by fixed-point
/// iteration (the ray's radial drift is small), in the meridional plane of `e` (unit,
/// radial); with its entry point. `None` when surface 1 does not let it in.
fn internal_ray(lens: &LensShape, e: &Vec3, r: f64, qz: f64) -> Option<(Vec3, Vec3)> {
    let z = Vec3::z();
    let ray_at = |h: f64| -> Option<(Vec3, Vec3, f64)> {
        let z1 = cap_z(lens.v1, lens.rho1, h)?;
        let p = e * h + z * z1;
        let m1 = cap_normal(lens.v1, lens.rho1, &p).0;
        match refract(&z, &m1, 1.0, lens.ior) {
            Refraction::Refracted(t) if t.z > 0.0 => Some((t, p, h + t.dot(e) / t.z * (qz - z1))),
            _ => None,
        }
    };
    let mut h = r;
    let mut best = None;
    for _ in 0..6 {
        let Some((t, p, arrival)) = ray_at(h) else {
            break;
        };
        best = Some((t, p));
        h += r - arrival;
    }
    best
}

/// Where the ray from `p` along unit `t` (`t.z > 0`) meets the cap `(z0, ρ)`: the
/// path length to it and the cap's normal there, by fixed-point iteration on the
/// cap's height (the ray runs near the axis, so it converges in a few steps).
fn meet_cap(p: &Vec3, t: &Vec3, z0: f64, rho: f64) -> Option<(f64, Vec3)> {
    let mut s = 0.0;
    for _ in 0..6 {
        let x = p + t * s;
        let zc = cap_z(z0, rho, x.xy().norm())?;
        s = (zc - p.z) / t.z;
    }
    let x = p + t * s;
    let zc = cap_z(z0, rho, x.xy().norm())?;
    Some((s.max(0.0), cap_normal(z0, rho, &Vec3::new(x.x, x.y, zc)).0))
}

/// The module docs' estimate for a face on surface 2.
fn back_deviation(lens: &LensShape, q: &Vec3, n: &Vec3, m: &Vec3) -> (f64, f64) {
    let half_pi = std::f64::consts::FRAC_PI_2;
    let nu = lens.ior;
    let r = q.xy().norm();
    let inside = (r > 0.0)
        .then(|| internal_ray(lens, &Vec3::new(q.x / r, q.y / r, 0.0), r, q.z))
        .flatten();
    let (t_int, t_in) = match inside {
        Some((t, entry)) => {
            let m1 = cap_normal(lens.v1, lens.rho1, &entry).0;
            (t, transmit(&Vec3::z(), &m1, 1.0, nu))
        }
        None => (Vec3::z(), 1.0 - fresnel_dielectric(1.0, 1.0, nu)),
    };
    let t = t_in * transmit(&t_int, m, nu, 1.0).max(transmit(&t_int, n, nu, 1.0));
    let normal_term = match (refract(&t_int, n, nu, 1.0), refract(&t_int, m, nu, 1.0)) {
        (Refraction::Refracted(a), Refraction::Refracted(b)) => dir_angle(&a, &b),
        (Refraction::TotalInternalReflection(a), Refraction::TotalInternalReflection(b)) => {
            dir_angle(&a, &b)
        }
        _ => return (half_pi, t),
    };
    let g = exit_gain(&t_int, m, nu).unwrap_or(nu);
    let turn = (g - 1.0) * lens.rho2;
    let slope = t_int.xy().norm() / t_int.z;
    let dz = cap_z(lens.v2, lens.rho2, r).map_or(0.0, |z2| q.z - z2);
    (normal_term + turn.abs() * slope * dz.abs(), t)
}

#[cfg(test)]
mod tests {
    //! The estimate against exact traces through perturbed lenses.
    use super::*;
    use crate::math::Vec2;
    use crate::optics::ThickLens;
    use crate::optics::trace::{Ray, Status, TraceOptions, trace_exact};

    fn shape(l: &ThickLens) -> LensShape {
        LensShape {
            rho1: l.rho1,
            rho2: l.rho2,
            v1: 0.0,
            v2: l.thickness,
            aperture: 1.0,
            ior: l.ior,
            shell: false,
            exit: false,
        }
    }

    /// Exact exit direction of the axial ray at height `h`, if it leaves the lens.
    fn exit(l: &ThickLens, h: f64) -> Option<Vec3> {
        let ray = Ray::try_new(Vec2::new(h, 0.0), Vec3::z()).unwrap();
        let r = trace_exact(l, &ray, &TraceOptions::default());
        (r.status == Status::Ok).then_some(r.direction)
    }

    /// The exact deviation between two lenses at height `h`, when both let it out.
    fn exact_deviation(a: &ThickLens, b: &ThickLens, h: f64) -> Option<f64> {
        Some(dir_angle(&exit(a, h)?, &exit(b, h)?))
    }

    /// The point at height `h` on cap `(z0, rho)` and its normal there.
    fn on_cap(z0: f64, rho: f64, h: f64) -> (Vec3, Vec3) {
        let q = Vec3::new(h, 0.0, cap_z(z0, rho, h).unwrap());
        (q, cap_normal(z0, rho, &q).0)
    }

    const BASE: ThickLens = ThickLens {
        rho1: 1.0 / 3.0,
        rho2: -1.0 / 3.0,
        thickness: 0.6,
        ior: 1.5,
        aperture: None,
    };

    /// Estimate within `rel` of the exact deviation (plus 1e-9 rad of rounding).
    fn check(est: f64, exact: f64, rel: f64, what: &str) {
        assert!(
            (est - exact).abs() <= rel * exact + 1e-9,
            "{what}: estimate {est:.3e} rad, exact {exact:.3e} rad"
        );
    }

    #[test]
    fn front_curvature_error_matches_exact_traces() {
        // True front caps 1–3% off the fitted ones, heights 0.1–0.9 (incidence up to
        // 46° on the back of the third lens). Measured: within 5% everywhere, within
        // 0.1% below h = 0.5. Tolerance: 6% of the exact deviation.
        for &(rho1, rho2, eps) in &[
            (1.0 / 3.0, -1.0 / 3.0, 0.02),
            (0.8, 0.2, -0.03),
            (0.5, -1.0, 0.01),
        ] {
            let base = ThickLens { rho1, rho2, ..BASE };
            let truth = ThickLens {
                rho1: rho1 * (1.0 + eps),
                ..base
            };
            let mut checked = 0;
            for k in 1..=9 {
                let h = 0.1 * f64::from(k);
                let Some(exact) = exact_deviation(&base, &truth, h) else {
                    continue;
                };
                checked += 1;
                let (q, n) = on_cap(0.0, truth.rho1, h);
                let res = compare(&shape(&base), &q, &n, 1.0);
                assert_eq!(res.part, Part::Front);
                check(
                    res.deviation,
                    exact,
                    0.06,
                    &format!("rho1 {rho1} eps {eps} h {h}"),
                );
            }
            assert!(checked >= 6, "only {checked} heights leave the lens");
        }
    }

    #[test]
    fn back_curvature_error_matches_exact_traces() {
        // True back caps 2% off; measured within 1.1%. Tolerance: 2%.
        for &(rho1, rho2, eps) in &[(1.0 / 3.0, -1.0 / 3.0, 0.02), (0.5, -0.8, -0.02)] {
            let base = ThickLens { rho1, rho2, ..BASE };
            let truth = ThickLens {
                rho2: rho2 * (1.0 + eps),
                ..base
            };
            let mut checked = 0;
            for k in 1..=9 {
                let h = 0.1 * f64::from(k);
                // Beyond total internal reflection there is nothing to compare.
                let Some(exact) = exact_deviation(&base, &truth, h) else {
                    continue;
                };
                checked += 1;
                // Where the true ray leaves: trace it and take its exit point's height.
                let ray = Ray::try_new(Vec2::new(h, 0.0), Vec3::z()).unwrap();
                let hit = trace_exact(&truth, &ray, &TraceOptions::default()).exit_point;
                let (q, n) = on_cap(truth.thickness, truth.rho2, hit.xy().norm());
                let res = compare(&shape(&base), &q, &n, 1.0);
                assert_eq!(res.part, Part::Back);
                check(
                    res.deviation,
                    exact,
                    0.02,
                    &format!("rho2 {rho2} eps {eps} h {h}"),
                );
            }
            assert!(checked >= 6, "only {checked} heights leave the lens");
        }
    }

    #[test]
    fn thickness_error_is_a_position_error() {
        // A back cap moved 1% of the thickness downstream: the normals agree at every
        // height, only the position term sees it. Measured: 0.1% low at h = 0.1, 7% low
        // at h = 0.9 (the term is paraxial in the slope). Tolerance: 8%.
        let base = BASE;
        let truth = ThickLens {
            thickness: base.thickness * 1.01,
            ..base
        };
        for k in 1..=9 {
            let h = 0.1 * f64::from(k);
            let exact = exact_deviation(&base, &truth, h).unwrap();
            let ray = Ray::try_new(Vec2::new(h, 0.0), Vec3::z()).unwrap();
            let hit = trace_exact(&truth, &ray, &TraceOptions::default()).exit_point;
            let (q, n) = on_cap(truth.thickness, truth.rho2, hit.xy().norm());
            let res = compare(&shape(&base), &q, &n, 1.0);
            assert_eq!(res.part, Part::Back);
            check(res.deviation, exact, 0.08, &format!("h {h}"));
        }
    }

    #[test]
    fn tilted_face_of_a_plate_matches_exact_snell() {
        // A flat plate whose front face is tilted by `t`: the exact exit follows from
        // Snell at both faces. Near normal incidence the deviation is (ν − 1)·t.
        let plate = LensShape {
            rho1: 0.0,
            rho2: 0.0,
            v1: 0.0,
            v2: 0.5,
            aperture: 1.0,
            ior: 1.5,
            shell: false,
            exit: false,
        };
        for deg in [0.1, 1.0, 5.0, 10.0, 20.0] {
            let t = f64::to_radians(deg);
            let n = Vec3::new(t.sin(), 0.0, -t.cos());
            let inside = refract(&Vec3::z(), &n, 1.0, 1.5).direction();
            let out = refract(&inside, &Vec3::z(), 1.5, 1.0).direction();
            let exact = dir_angle(&out, &Vec3::z());
            let res = compare(&plate, &Vec3::new(0.3, 0.0, 0.0), &n, 1.0);
            check(res.deviation, exact, 1e-9, &format!("tilt {deg}°"));
            if deg <= 1.0 {
                check(res.deviation, 0.5 * t, 1e-3, &format!("small tilt {deg}°"));
            }
        }
    }

    #[test]
    fn exact_faces_deviate_nothing_and_the_rim_is_recognised() {
        let s = shape(&BASE);
        let (q, n) = on_cap(0.0, BASE.rho1, 0.7);
        let r = compare(&s, &q, &n, 1.0);
        assert_eq!(r.part, Part::Front);
        assert!(r.deviation < 1e-15 && r.distance < 1e-15 && r.normal_angle < 1e-15);
        let rim = compare(
            &s,
            &Vec3::new(0.0, 1.0, 0.3),
            &Vec3::new(0.0, -1.0, 0.0),
            1.0,
        );
        assert_eq!(rim.part, Part::Rim);
        // The lens passes the axial ray there unrefracted; the face, parallel to the
        // axis, would bend it (at grazing incidence, to the critical angle) but carries
        // no axial flux: its weight `A·|n·z|` is zero.
        let critical = (1.0 / BASE.ior).asin();
        assert!((rim.deviation - (std::f64::consts::FRAC_PI_2 - critical)).abs() < 1e-12);
        assert_eq!(rim.transmittance, 1.0);
        // A face upside down is the same line: orientation does not matter.
        let flipped = compare(&s, &q, &(-n), 1.0);
        assert_eq!(flipped.deviation, r.deviation);
    }

    #[test]
    fn shell_is_a_single_interface() {
        let sheet = LensShape {
            rho1: 0.0,
            rho2: 0.0,
            v1: 0.0,
            v2: 0.0,
            aperture: 1.0,
            ior: 1.5,
            shell: true,
            exit: false,
        };
        let t = 0.01f64;
        let n = Vec3::new(t.sin(), 0.0, t.cos());
        let r = compare(&sheet, &Vec3::new(0.2, 0.0, 0.0), &n, 1.0);
        assert_eq!(r.part, Part::Front);
        // Inside the glass the ray turns by (1 − 1/ν)·t near normal incidence.
        check(r.deviation, (1.0 - 1.0 / 1.5) * t, 1e-4, "sheet");
    }
}
