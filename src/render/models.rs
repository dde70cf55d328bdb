//! The refraction models: where a camera ray that meets a translucent object finally
//! leaves toward the environment.
//!
//! Owns: the lens domains of a translucent object ([`Domain`]: a placed [`Lens`] — the
//! analytic `lens` shape itself or one fitted to a mesh — or a [`BallLens`] for a sphere),
//! and for every model but `ray-traced` the exit direction of one camera ray
//! ([`exit_direction`]): `none` and `kay-greenberg` do not bend it, `single-interface`
//! refracts it at the front face, `paraxial-lens` applies eq. 8's `S' = γA + δS` through
//! the ray's lens domain (Blinn–Newell: `A'` is neglected), `exact-lens` traces exact
//! Snell through the domain's two caps ([`crate::optics::trace`]). The `ray-traced`
//! model is dispatched to [`crate::render::raytrace`] by the frame loop.
//!
//! Conventions. A lens frame has light travelling along `+z`; a camera ray travelling
//! against a lens's axis sees the lens reversed (`rho1' = −rho2`, `rho2' = −rho1`, the
//! vertices swapped), so both directions are handled. `A` is where the ray crosses the
//! plane of the first vertex it meets, `S` its transverse direction. A ray that does not
//! pass through the aperture cylinder between the two vertex planes misses the lens and
//! goes on straight (the closest approach to the axis within the slab is tested, so an
//! oblique ray through the rim of a tilted lens counts as inside, where a test on one
//! vertex plane alone would cut a hard edge across the lens). A sphere is
//! symmetric about every axis through its centre, so its ball lens (`rho1 = 1/r`,
//! `rho2 = −1/r`, thickness `2r`, aperture `r`) is oriented per ray along the ray itself,
//! through the centre: `S = 0` and `A` is the ray's offset from the centre, and the
//! paraxial error is measured about the right axis. Statuses are never NaN: when a model
//! cannot let the ray leave (`|S'| ≥ 1` for eq. 8, total internal reflection past the
//! bounce bound for the exact trace) the ray is mirrored at the front face instead, and
//! the status says so.
//!
//! The paraxial model's own error. `paraxial-lens` uses eq. 8 in the direction-cosine
//! convention of DESIGN.md: `S` holds the transverse components of the unit direction in
//! the lens frame and the exit direction is `(S', √(1 − |S'|²))`. `renders/README.md`
//! quotes the paraxial error against its exact directions (biconvex 1.0°, plano-convex
//! 0.59°, ball n = 1.5 12°, means over the lens); those figures are eq. 8 in the *slope*
//! convention (`S` the tangents against the axis, exit `(S', 1)` normalised) with the
//! ball's axis fixed along the line from the camera to its centre, averaged over the
//! non-eroded object mask where the reference path crosses two surfaces (1.006°, 0.588°,
//! 11.64° there). On the same pixels this module's convention, with the ball oriented per
//! ray, errs less: 0.896°, 0.498°, 9.79° (`tests/it/render_paraxial.rs` checks both).
//! Both conventions agree to first order; they differ in how the neglected higher-order
//! terms fall, which grows with the angle to the axis.
//!
//! The paraxial hot path runs in `f32` (glam) with `γ, δ` and the camera origin in each
//! lens frame prepared in `f64` once per frame ([`FrameDomain`]); [`paraxial_f64`] is the
//! `f64` path through [`crate::optics::trace::trace_paraxial_from`] it is measured
//! against.

use glam::Vec3 as V3;

use std::sync::Arc;

use crate::decompose::refract::DomainLenses;
use crate::decompose::sheet::{Carried, Sheets};
use crate::fit::Lens;
use crate::math::{Mat3, Vec2, Vec3};
use crate::optics::ThickLens;
use crate::optics::snell::{Refraction, refract};
use crate::optics::trace::{Model, Ray, Status, TraceOptions, trace_exact, trace_exact_from};
use crate::render::scene::{LensShape, RefractionModel, SphereShape};

/// How a ray fared through a model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExitStatus {
    /// Refracted through (or, for `none`/`kay-greenberg`, passed by) the object.
    Ok,
    /// Missed the lens domain's aperture: continues straight.
    Miss,
    /// The model could not let the ray leave (`|S'| ≥ 1`, or total internal reflection
    /// past the bounce bound): mirrored at the front face instead.
    Tir,
}

/// A ball lens for a sphere, oriented per ray (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BallLens {
    /// Centre.
    pub center: Vec3,
    /// Radius.
    pub radius: f64,
    /// The prescription `rho1 = 1/r`, `rho2 = −1/r`, thickness `2r`, aperture `r`.
    pub lens: ThickLens,
    /// Eq. 8's `γ` (for `S = 0` only `γ` matters).
    pub gamma: f64,
}

impl BallLens {
    /// The ball lens of a sphere of glass of index `ior`.
    pub fn new(sphere: &SphereShape, ior: f64) -> BallLens {
        let r = sphere.radius;
        let lens = ThickLens {
            rho1: 1.0 / r,
            rho2: -1.0 / r,
            thickness: 2.0 * r,
            ior,
            aperture: Some(r),
        };
        BallLens {
            center: sphere.center,
            radius: r,
            gamma: lens.transfer().gamma,
            lens,
        }
    }
}

/// One lens domain of a translucent object.
#[derive(Clone, Debug, PartialEq)]
pub enum Domain {
    /// A lens fixed in the world (a `lens` shape, or fitted to a mesh domain).
    Fixed(FixedLens),
    /// A sphere's ball lens, oriented per ray.
    Ball(BallLens),
    /// A mesh split into several lens domains ([`crate::decompose`]): a ray crosses
    /// the lenses and shells it meets in order ([`DomainLenses::refract`]).
    Split(Arc<DomainLenses>),
    /// A mesh under `exact-lens`: the ray enters at the z-buffer's point and shading
    /// normal and leaves through the caps of its lens domains
    /// ([`crate::decompose::sheet`]).
    Sheets(Arc<Sheets>),
}

/// A lens fixed in the world with its prescription and eq. 8 coefficients for both
/// directions of travel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FixedLens {
    /// The lens, placed.
    pub lens: Lens,
    /// Its prescription (vertex 1 at `z = 0` of the optics frame).
    pub prescription: ThickLens,
    /// `(γ, δ)` for light along the axis.
    pub forward: (f64, f64),
    /// `(γ, δ)` of the reversed lens, for light against the axis.
    pub backward: (f64, f64),
}

impl FixedLens {
    /// Prepares a placed lens.
    pub fn new(lens: Lens) -> FixedLens {
        let prescription = lens.prescription();
        let f = prescription.transfer();
        let b = prescription.reversed().transfer();
        FixedLens {
            lens,
            prescription,
            forward: (f.gamma, f.delta),
            backward: (b.gamma, b.delta),
        }
    }

    /// The lens of an analytic `lens` shape of glass of index `ior`: centre midway between
    /// the vertices, `z` along the shape's axis.
    pub fn from_shape(shape: &LensShape, ior: f64) -> FixedLens {
        FixedLens::new(Lens {
            center: shape.center,
            rotation: frame_rows(&shape.axis),
            rho1: shape.rho1,
            rho2: shape.rho2,
            v1: -0.5 * shape.thickness,
            thickness: shape.thickness,
            aperture: shape.aperture,
            ior,
        })
    }
}

/// A rotation whose third row is the unit vector `axis` (rows: lens `x`, `y`, `z` in world
/// coordinates), chosen deterministically.
pub fn frame_rows(axis: &Vec3) -> Mat3 {
    let z = axis.normalize();
    let helper = if z.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let x = helper.cross(&z).normalize();
    let y = z.cross(&x);
    Mat3::from_rows(&[x.transpose(), y.transpose(), z.transpose()])
}

/// Per-frame data of a domain for the `f32` paraxial path: everything that depends only
/// on the camera origin, computed in `f64`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FrameDomain {
    /// A fixed lens.
    Fixed {
        /// World → lens rotation.
        rot: glam::Mat3,
        /// Lens → world rotation.
        rot_t: glam::Mat3,
        /// The camera origin in the optics frame (vertex 1 at `z = 0`).
        origin_fwd: V3,
        /// The camera origin in the reversed lens's optics frame (`z' = thickness − z`).
        origin_bwd: V3,
        /// `(γ, δ)` forward and backward.
        gd_fwd: (f32, f32),
        /// `(γ, δ)` of the reversed lens.
        gd_bwd: (f32, f32),
        /// Thickness (the slab between the vertex planes).
        thickness: f32,
        /// Aperture.
        aperture: f32,
    },
    /// A ball lens.
    Ball {
        /// `camera origin − centre`.
        offset: V3,
        /// Radius.
        radius: f32,
        /// `γ`.
        gamma: f32,
    },
    /// Several domains: traced per ray in `f64` ([`through_domains`]), nothing to
    /// prepare.
    Split,
}

impl FrameDomain {
    /// The per-frame data of `domain` for a camera at `origin`.
    pub fn new(domain: &Domain, origin: &Vec3) -> FrameDomain {
        let f = |v: f64| v as f32;
        let v3 = |v: &Vec3| V3::new(v.x as f32, v.y as f32, v.z as f32);
        match domain {
            Domain::Fixed(l) => {
                let q = l.lens.to_optics_point(origin);
                let t = l.prescription.thickness;
                let r = l.lens.rotation;
                let m = glam::Mat3::from_cols(
                    V3::new(f(r[(0, 0)]), f(r[(1, 0)]), f(r[(2, 0)])),
                    V3::new(f(r[(0, 1)]), f(r[(1, 1)]), f(r[(2, 1)])),
                    V3::new(f(r[(0, 2)]), f(r[(1, 2)]), f(r[(2, 2)])),
                );
                FrameDomain::Fixed {
                    rot: m,
                    rot_t: m.transpose(),
                    origin_fwd: v3(&q),
                    origin_bwd: v3(&Vec3::new(q.x, q.y, t - q.z)),
                    gd_fwd: (f(l.forward.0), f(l.forward.1)),
                    gd_bwd: (f(l.backward.0), f(l.backward.1)),
                    thickness: f(t),
                    aperture: f(l.lens.aperture),
                }
            }
            Domain::Ball(b) => FrameDomain::Ball {
                offset: v3(&(origin - b.center)),
                radius: f(b.radius),
                gamma: f(b.gamma),
            },
            Domain::Split(_) | Domain::Sheets(_) => FrameDomain::Split,
        }
    }

    /// Eq. 8 in `f32` for the camera ray along unit `dir` (world): the exit direction
    /// toward the environment and the status. `Tir` and `Miss` return `dir` itself; the
    /// caller decides the fallback.
    #[inline]
    pub fn paraxial(&self, dir: V3) -> (V3, ExitStatus) {
        match *self {
            FrameDomain::Fixed {
                rot,
                rot_t,
                origin_fwd,
                origin_bwd,
                gd_fwd,
                gd_bwd,
                thickness,
                aperture,
            } => {
                let d = rot * dir;
                let (o, d, (g, dl), sign) = if d.z > 0.0 {
                    (origin_fwd, d, gd_fwd, 1.0)
                } else if d.z < 0.0 {
                    (origin_bwd, V3::new(d.x, d.y, -d.z), gd_bwd, -1.0)
                } else {
                    return (dir, ExitStatus::Miss);
                };
                let t = -o.z / d.z;
                let ax = o.x + d.x * t;
                let ay = o.y + d.y * t;
                let (vx, vy) = (d.x / d.z, d.y / d.z);
                if closest_approach2(ax, ay, vx, vy, thickness) > aperture * aperture {
                    return (dir, ExitStatus::Miss);
                }
                let sx = g * ax + dl * d.x;
                let sy = g * ay + dl * d.y;
                let m2 = sx * sx + sy * sy;
                if m2 >= 1.0 {
                    return (dir, ExitStatus::Tir);
                }
                // Unit by construction (|S'|² + ζ'² = 1, and a rotation keeps length).
                let z = (1.0 - m2).sqrt() * sign;
                (rot_t * V3::new(sx, sy, z), ExitStatus::Ok)
            }
            FrameDomain::Ball {
                offset,
                radius,
                gamma,
            } => {
                // A = the ray's offset from the centre, perpendicular to the ray.
                let a = offset - dir * offset.dot(dir);
                if a.length_squared() > radius * radius {
                    return (dir, ExitStatus::Miss);
                }
                let s = a * gamma;
                let m2 = s.length_squared();
                if m2 >= 1.0 {
                    return (dir, ExitStatus::Tir);
                }
                // S' ⟂ dir, so this is unit by construction.
                (s + dir * (1.0 - m2).sqrt(), ExitStatus::Ok)
            }
            // Answered from the domain itself ([`exit_direction`]).
            FrameDomain::Split => (dir, ExitStatus::Miss),
        }
    }
}

/// The smallest squared distance from the axis of the line `(ax, ay) + (vx, vy)·z` for
/// `z` between 0 and `thickness` (a convex function of `z`: the clamped stationary
/// point). A fitted lens may come out with its vertices crossed (a thin wall's two
/// sides), so the slab is taken either way round; a NaN bound counts as 0.
#[inline]
fn closest_approach2(ax: f32, ay: f32, vx: f32, vy: f32, thickness: f32) -> f32 {
    let v2 = vx * vx + vy * vy;
    let (lo, hi) = (thickness.min(0.0), thickness.max(0.0));
    let z = if v2 > 0.0 {
        (-(ax * vx + ay * vy) / v2).clamp(lo, hi)
    } else {
        0.0
    };
    let (x, y) = (ax + vx * z, ay + vy * z);
    x * x + y * y
}

/// The `f64` paraxial path of eq. 8 through [`crate::optics`], for the camera ray from
/// `origin` along unit `dir` (world); the reference the `f32` path is measured against.
pub fn paraxial_f64(domain: &Domain, origin: &Vec3, dir: &Vec3) -> (Vec3, ExitStatus) {
    match domain {
        Domain::Fixed(l) => {
            let q = l.lens.to_optics_point(origin);
            let d = l.lens.to_optics_dir(dir);
            // Eq. 8 has no aperture of its own: the ray misses when it does not pass
            // through the aperture cylinder between the vertex planes.
            if d.z == 0.0 {
                return (*dir, ExitStatus::Miss);
            }
            let r = crate::optics::trace::trace_paraxial_from(&l.prescription, &q, &d);
            // Entry point on the first vertex plane met, and the slope, in the frame where
            // the ray travels along +z (the reversed lens's for a backward ray).
            let a = Vec2::new(r.entry_point.x, r.entry_point.y);
            let v = Vec2::new(d.x, d.y) / d.z.abs();
            let t = l.prescription.thickness;
            let s = (-a.dot(&v) / v.norm_squared().max(f64::MIN_POSITIVE)).clamp(0.0, t);
            if (a + v * s).norm() > l.lens.aperture {
                return (*dir, ExitStatus::Miss);
            }
            match r.status {
                Status::Ok => (
                    l.lens.from_optics_dir(&r.direction).normalize(),
                    ExitStatus::Ok,
                ),
                Status::Tir => (*dir, ExitStatus::Tir),
                Status::Miss => (*dir, ExitStatus::Miss),
            }
        }
        Domain::Ball(b) => ball_trace(b, origin, dir, |lens, ray| {
            crate::optics::trace::trace_paraxial(lens, ray)
        }),
        Domain::Split(d) => through_domains(d, origin, dir, Model::Paraxial, 0),
        Domain::Sheets(_) => (*dir, ExitStatus::Miss),
    }
}

/// The camera ray from `origin` along unit `dir` (world) through the domains of a split
/// mesh, by `model`: `Ok` with the final direction when it left every domain it met,
/// `Tir` when total internal reflection stopped it or it ended inside the glass (the
/// shells it met do not close around it), `Miss` when it met none.
pub fn through_domains(
    d: &DomainLenses,
    origin: &Vec3,
    dir: &Vec3,
    model: Model,
    max_bounces: u32,
) -> (Vec3, ExitStatus) {
    let opts = TraceOptions {
        max_internal_reflections: max_bounces,
        ..TraceOptions::default()
    };
    let r = d.refract(origin, dir, model, &opts);
    match r.status {
        _ if r.crossed.is_empty() => (*dir, ExitStatus::Miss),
        Status::Ok if !r.inside => (r.direction.normalize(), ExitStatus::Ok),
        _ => (*dir, ExitStatus::Tir),
    }
}

/// Exact Snell through the domain's caps, following up to `max_bounces` internal
/// reflections.
pub fn exact(domain: &Domain, origin: &Vec3, dir: &Vec3, max_bounces: u32) -> (Vec3, ExitStatus) {
    let opts = TraceOptions {
        max_internal_reflections: max_bounces,
        ..TraceOptions::default()
    };
    match domain {
        Domain::Fixed(l) => {
            let q = l.lens.to_optics_point(origin);
            let d = l.lens.to_optics_dir(dir);
            let r = trace_exact_from(&l.prescription, &q, &d, &opts);
            match r.status {
                Status::Ok => (
                    l.lens.from_optics_dir(&r.direction).normalize(),
                    ExitStatus::Ok,
                ),
                Status::Tir => (*dir, ExitStatus::Tir),
                Status::Miss => (*dir, ExitStatus::Miss),
            }
        }
        Domain::Ball(b) => ball_trace(b, origin, dir, |lens, ray| trace_exact(lens, ray, &opts)),
        Domain::Split(d) => through_domains(d, origin, dir, Model::Exact, max_bounces),
        Domain::Sheets(_) => (*dir, ExitStatus::Miss),
    }
}

/// Traces a ray through a ball lens oriented along the ray: in the plane spanned by the
/// ray and its offset from the centre, a ray at height `|A|` parallel to the axis.
fn ball_trace(
    b: &BallLens,
    origin: &Vec3,
    dir: &Vec3,
    trace: impl Fn(&ThickLens, &Ray) -> crate::optics::trace::TraceResult,
) -> (Vec3, ExitStatus) {
    let off = origin - b.center;
    let a = off - dir * off.dot(dir);
    let h = a.norm();
    if h > b.radius {
        return (*dir, ExitStatus::Miss);
    }
    let ray = Ray {
        height: Vec2::new(h, 0.0),
        direction: Vec3::z(),
    };
    let r = trace(&b.lens, &ray);
    match r.status {
        Status::Ok => {
            let radial = if h > 0.0 { a / h } else { Vec3::zeros() };
            let out = radial * r.direction.x + dir * r.direction.z;
            (out.normalize(), ExitStatus::Ok)
        }
        Status::Tir => (*dir, ExitStatus::Tir),
        Status::Miss => (*dir, ExitStatus::Miss),
    }
}

/// What one camera ray that meets a translucent object needs for [`exit_direction`].
#[derive(Clone, Copy)]
pub struct Incidence<'a> {
    /// Camera origin (world).
    pub origin: &'a Vec3,
    /// Unit camera ray direction (world).
    pub dir: V3,
    /// The unit shading normal at the entry point, facing the camera, computed on demand:
    /// only `single-interface` and the front-face fallback need it.
    pub normal: &'a dyn Fn() -> V3,
    /// The entry point (world), computed on demand: only `exact-lens` through a mesh's
    /// sheets needs it.
    pub entry: &'a dyn Fn() -> Vec3,
    /// Index of refraction.
    pub ior: f64,
}

/// The exit direction of a camera ray under a model (every model but `ray-traced`, which
/// has no single domain to answer for; for it this returns the camera ray with
/// [`ExitStatus::Miss`]). Rays that a model cannot let leave are mirrored at the front
/// face ([`ExitStatus::Tir`]).
pub fn exit_direction(
    model: RefractionModel,
    domain: Option<(&Domain, &FrameDomain)>,
    inc: &Incidence<'_>,
    max_bounces: u32,
) -> (V3, ExitStatus) {
    let mirror = || {
        let n = (inc.normal)();
        inc.dir - n * (2.0 * inc.dir.dot(n))
    };
    let (d, status) = match model {
        RefractionModel::None | RefractionModel::KayGreenberg | RefractionModel::RayTraced => {
            (inc.dir, ExitStatus::Ok)
        }
        // `auto` chooses one of the models above per lens domain (`render::auto`): on its
        // own it carries nothing, and the ray goes to the tracer.
        RefractionModel::Auto => (inc.dir, ExitStatus::Miss),
        RefractionModel::SingleInterface => {
            let d = to_f64(inc.dir);
            let n = to_f64((inc.normal)());
            match refract(&d, &n, 1.0, inc.ior) {
                Refraction::Refracted(t) => (to_v3(&t), ExitStatus::Ok),
                Refraction::TotalInternalReflection(r) => (to_v3(&r), ExitStatus::Tir),
            }
        }
        RefractionModel::ParaxialLens => match domain {
            Some((Domain::Split(d), _)) => {
                let (d, s) = through_domains(d, inc.origin, &to_f64(inc.dir), Model::Paraxial, 0);
                (to_v3(&d), s)
            }
            Some((_, fd)) => fd.paraxial(inc.dir),
            None => (inc.dir, ExitStatus::Miss),
        },
        RefractionModel::ExactLens => match domain {
            Some((Domain::Sheets(sheets), _)) => {
                let (d, s) = through_sheets(sheets, inc, max_bounces);
                (to_v3(&d), s)
            }
            Some((dom, _)) => {
                let (d, s) = exact(dom, inc.origin, &to_f64(inc.dir), max_bounces);
                (to_v3(&d), s)
            }
            None => (inc.dir, ExitStatus::Miss),
        },
    };
    match status {
        ExitStatus::Tir if model != RefractionModel::SingleInterface => (mirror(), status),
        _ => (d, status),
    }
}

/// `exact-lens` through a mesh's sheets: the camera ray refracted exactly into the glass
/// at the z-buffer's point and shading normal, then out through the sheets. A ray the
/// sheets cannot carry keeps the direction it last had inside ([`ExitStatus::Miss`]).
fn through_sheets(sheets: &Sheets, inc: &Incidence<'_>, max_bounces: u32) -> (Vec3, ExitStatus) {
    let d = to_f64(inc.dir);
    let n = to_f64((inc.normal)());
    let inside = match refract(&d, &n, 1.0, inc.ior) {
        Refraction::Refracted(t) => t.normalize(),
        Refraction::TotalInternalReflection(r) => return (r, ExitStatus::Tir),
    };
    let r = sheets.leave(&(inc.entry)(), &inside, max_bounces.max(1) + 1);
    match r.carried {
        Carried::Yes => (r.direction, ExitStatus::Ok),
        Carried::No => (r.direction, ExitStatus::Miss),
    }
}

/// `f32` → `f64`.
#[inline]
pub fn to_f64(v: V3) -> Vec3 {
    Vec3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z))
}

/// `f64` → `f32`.
#[inline]
pub fn to_v3(v: &Vec3) -> V3 {
    V3::new(v.x as f32, v.y as f32, v.z as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn biconvex() -> LensShape {
        LensShape {
            rho1: 1.0 / 3.0,
            rho2: -1.0 / 3.0,
            thickness: 0.6,
            aperture: 1.0,
            center: Vec3::zeros(),
            axis: Vec3::new(0.0, 0.0, -1.0),
        }
    }

    fn angle(a: &Vec3, b: &Vec3) -> f64 {
        2.0 * ((a - b).norm() / 2.0).asin()
    }

    /// The slab between the vertex planes is taken either way round: a fitted lens with
    /// crossed vertices (negative thickness) gives the same closest approach as its
    /// mirror, and a NaN thickness does not panic.
    #[test]
    fn closest_approach_over_a_crossed_slab() {
        // The line (1, 0) + (−1, 0)·z is on the axis at z = 1.
        assert_eq!(closest_approach2(1.0, 0.0, -1.0, 0.0, 2.0), 0.0);
        assert_eq!(closest_approach2(-1.0, 0.0, -1.0, 0.0, -2.0), 0.0);
        // Out of reach of a slab of 0.5: the nearest end.
        assert_eq!(closest_approach2(1.0, 0.0, -1.0, 0.0, 0.5), 0.25);
        assert_eq!(closest_approach2(-1.0, 0.0, -1.0, 0.0, -0.5), 0.25);
        assert_eq!(closest_approach2(1.0, 0.0, -1.0, 0.0, f32::NAN), 1.0);
    }

    /// Camera rays from both sides of a lens: the reversed lens is used for rays against
    /// the axis, and a symmetric biconvex lens gives mirror-image answers.
    #[test]
    fn both_directions_of_travel() {
        let dom = Domain::Fixed(FixedLens::from_shape(&biconvex(), 1.5));
        let front = Vec3::new(0.0, 0.0, 5.0);
        let back = Vec3::new(0.0, 0.0, -5.0);
        for &(x, y) in &[(0.3, 0.0), (0.0, -0.5), (0.4, 0.4)] {
            let target = Vec3::new(x, y, 0.0);
            let d1 = (target - front).normalize();
            let d2 = (target - back).normalize();
            let (e1, s1) = exact(&dom, &front, &d1, 0);
            let (e2, s2) = exact(&dom, &back, &d2, 0);
            assert_eq!((s1, s2), (ExitStatus::Ok, ExitStatus::Ok));
            // Mirror symmetry about z = 0.
            let e2m = Vec3::new(e2.x, e2.y, -e2.z);
            assert!(angle(&e1, &e2m) < 1e-12, "{e1} {e2}");
            // A converging lens bends the ray toward the axis.
            assert!(e1.x * x + e1.y * y < d1.x * x + d1.y * y);
            let (p1, q1) = paraxial_f64(&dom, &front, &d1);
            let (p2, q2) = paraxial_f64(&dom, &back, &d2);
            assert_eq!((q1, q2), (ExitStatus::Ok, ExitStatus::Ok));
            assert!(angle(&p1, &Vec3::new(p2.x, p2.y, -p2.z)) < 1e-12);
        }
        // Outside the aperture: straight through.
        let d = (Vec3::new(1.2, 0.0, 0.0) - front).normalize();
        assert_eq!(exact(&dom, &front, &d, 0), (d, ExitStatus::Miss));
        assert_eq!(paraxial_f64(&dom, &front, &d), (d, ExitStatus::Miss));
    }

    /// The f32 hot path of eq. 8 against the f64 path through optics, over a dense fan of
    /// camera rays through a lens and a ball, from both sides: the largest angle between
    /// them stays below 2e-6 rad (f32 rounding of a unit vector is ~6e-8 per component;
    /// the transform chain and the square root amplify it by a few tens).
    #[test]
    fn f32_paraxial_matches_f64() {
        let lens = Domain::Fixed(FixedLens::from_shape(
            &LensShape {
                center: Vec3::new(0.3, -0.2, 0.1),
                axis: Vec3::new(0.2, 0.1, -1.0).normalize(),
                ..biconvex()
            },
            1.5,
        ));
        let ball = Domain::Ball(BallLens::new(
            &SphereShape {
                center: Vec3::new(-0.1, 0.2, 0.0),
                radius: 1.0,
            },
            1.33,
        ));
        let mut worst = 0f64;
        let mut n = 0;
        for dom in [lens, ball] {
            for origin in [Vec3::new(0.1, 0.2, 5.0), Vec3::new(-0.3, 0.1, -4.0)] {
                let fd = FrameDomain::new(&dom, &origin);
                for i in 0..41 {
                    for j in 0..41 {
                        let target = Vec3::new(-1.0 + 0.05 * i as f64, -1.0 + 0.05 * j as f64, 0.0);
                        let d = (target - origin).normalize();
                        let (a, sa) = paraxial_f64(&dom, &origin, &d);
                        let (b, sb) = fd.paraxial(to_v3(&d));
                        if sa != sb {
                            // Only at the aperture boundary, where rounding decides.
                            continue;
                        }
                        if sa == ExitStatus::Ok {
                            worst = worst.max(angle(&a, &to_f64(b).normalize()));
                            n += 1;
                        }
                    }
                }
            }
        }
        assert!(n > 4000, "{n}");
        assert!(worst < 2e-6, "largest f32/f64 angle {worst} rad");
    }

    /// A glass of index 1 bends nothing in any model.
    #[test]
    fn index_one_is_invisible() {
        let dom = Domain::Fixed(FixedLens::from_shape(&biconvex(), 1.0));
        let ball = Domain::Ball(BallLens::new(
            &SphereShape {
                center: Vec3::zeros(),
                radius: 1.0,
            },
            1.0,
        ));
        let origin = Vec3::new(0.0, 0.0, 5.0);
        for dom in [dom, ball] {
            let fd = FrameDomain::new(&dom, &origin);
            for &(x, y) in &[(0.0, 0.0), (0.3, 0.1), (-0.7, 0.5)] {
                let d = (Vec3::new(x, y, 0.0) - origin).normalize();
                let dv = to_v3(&d);
                let normal = V3::new(0.3, 0.2, 1.0).normalize();
                let inc = Incidence {
                    origin: &origin,
                    dir: dv,
                    normal: &|| normal,
                    entry: &Vec3::zeros,
                    ior: 1.0,
                };
                for model in RefractionModel::ALL {
                    let (e, s) = exit_direction(model, Some((&dom, &fd)), &inc, 4);
                    assert_ne!(s, ExitStatus::Tir);
                    assert!((e - dv).length() < 1e-6, "{model}: {e} vs {dv}");
                }
            }
        }
    }

    /// The ball lens per ray: exact equals the closed-form two-refraction deviation
    /// `2(θ − θ')`, and paraxial equals `S' = γ h` with `γ = −2(ν − 1)/(ν r)`.
    #[test]
    fn ball_lens_closed_forms() {
        let (r, nu) = (2.0, 1.5);
        let b = Domain::Ball(BallLens::new(
            &SphereShape {
                center: Vec3::zeros(),
                radius: r,
            },
            nu,
        ));
        let dir = Vec3::new(0.0, 0.0, -1.0);
        for h in [0.0, 0.1, 0.7, 1.3, 1.9] {
            let origin = Vec3::new(h, 0.0, 10.0);
            let (e, s) = exact(&b, &origin, &dir, 0);
            assert_eq!(s, ExitStatus::Ok);
            let th = (h / r).asin();
            let tp = (h / (nu * r)).asin();
            let dev = 2.0 * (th - tp);
            let expect = Vec3::new(-dev.sin(), 0.0, -dev.cos());
            assert!(angle(&e, &expect) < 1e-12, "h={h}: {e} vs {expect}");
            let (p, s) = paraxial_f64(&b, &origin, &dir);
            assert_eq!(s, ExitStatus::Ok);
            let sp = -2.0 * (nu - 1.0) / (nu * r) * h;
            let expect = Vec3::new(sp, 0.0, -(1.0 - sp * sp).sqrt());
            assert!(angle(&p, &expect) < 1e-12, "h={h}: {p} vs {expect}");
        }
    }

    /// `|S'| ≥ 1` is a status, with the ray mirrored at the face, never a NaN.
    #[test]
    fn paraxial_tir_is_a_status() {
        // A strongly curved, dense ball: |γ| r = 2(ν−1)/ν > 1 for ν > 2.
        let b = Domain::Ball(BallLens::new(
            &SphereShape {
                center: Vec3::zeros(),
                radius: 1.0,
            },
            4.0,
        ));
        let origin = Vec3::new(0.95, 0.0, 10.0);
        let dir = V3::new(0.0, 0.0, -1.0);
        let fd = FrameDomain::new(&b, &origin);
        let n = V3::new(0.95, 0.0, 0.312).normalize();
        let inc = Incidence {
            origin: &origin,
            dir,
            normal: &|| n,
            entry: &Vec3::zeros,
            ior: 4.0,
        };
        let (e, s) = exit_direction(RefractionModel::ParaxialLens, Some((&b, &fd)), &inc, 0);
        assert_eq!(s, ExitStatus::Tir);
        assert!(e.is_finite() && (e.length() - 1.0).abs() < 1e-5);
        assert!(e.dot(n) > 0.0, "mirrored away from the face");
    }
}
