//! Rays through a [`ThickLens`]: the exact trace through its two spherical caps and
//! the paraxial answer of eq. 8, both allocation-free.
//!
//! Frame (that of the `lensfit trace` contract): light along `+z`, vertex 1 at `z = 0`,
//! vertex 2 at `z = thickness`. A [`Ray`] is the line through `(x, y, 0)` with a unit
//! direction whose `z` component is positive.
//!
//! # Exact trace
//! Each surface hit is the line–sphere root *continuous with the vertex tangent
//! plane* — the entry point of the sphere when `ρ > 0`, the exit point when `ρ < 0` —
//! as sequential optical-design software does, so a concave front is met behind
//! `z = 0`. Surfaces are the implicit `ρ(x² + y² + (z − v)²) − 2(z − v) = 0`, which stays
//! regular at `ρ = 0` (a plane) and never forms `R = 1/ρ` or a sag `R − √(R² − h²)`
//! (which returns 0 for `R ≥ 1e8`). The roots are taken in the rationalised form
//! `C / (B + √(B² − ρC))`, surface 1 from the ray's point on `z = 0` and surface 2 from
//! the foot of the perpendicular dropped from vertex 2 onto the ray inside the glass
//! (starting from the surface-1 hit is 0/0 for a ball lens). Normals are the vertex form
//! `(−ρx, −ρy, 1 − ρ(z − v))`, exact on the sphere and accurate at its equator.
//!
//! Statuses: [`Status::Miss`] when the line misses a sphere, a hit lies outside the
//! aperture (when one is given), or the path inside the glass is negative (the ray does
//! not really cross the lens body; [`TraceOptions::virtual_surfaces`] traces on as
//! sequential packages do); [`Status::Tir`] on total internal reflection, unless
//! [`TraceOptions::max_internal_reflections`] allows the ray to bounce on.
//!
//! # Paraxial trace
//! [`trace_paraxial`] applies eq. 8 to the transverse position and direction and takes
//! the exit direction from eq. 5, `(S'x, S'y, √(1 − |S'|²))`, answering [`Status::Tir`]
//! when `|S'| ≥ 1`. It knows no aperture.

use crate::error::{Error, Result};
use crate::math::{Vec2, Vec3};
use crate::optics::ThickLens;
use crate::optics::paraxial::{Transfer, exit_direction};
use crate::optics::snell::{Refraction, Snell, refract, snell};

/// A ray in the lens frame: the line through `(height.x, height.y, 0)` (the plane of
/// vertex 1) with unit `direction`, `direction.z > 0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Where the line crosses the plane `z = 0`.
    pub height: Vec2,
    /// Unit direction of propagation, `z > 0`.
    pub direction: Vec3,
}

impl Ray {
    /// A validated ray: finite height, a finite non-zero direction with `z > 0`, which
    /// is normalised.
    ///
    /// ```
    /// use lensfit::math::{Vec2, Vec3};
    /// use lensfit::optics::trace::Ray;
    /// let r = Ray::try_new(Vec2::new(0.1, 0.0), Vec3::new(0.0, 0.0, 2.0)).unwrap();
    /// assert_eq!(r.direction, Vec3::z());
    /// assert!(Ray::try_new(Vec2::zeros(), Vec3::new(0.0, 1.0, 0.0)).is_err());
    /// ```
    pub fn try_new(height: Vec2, direction: Vec3) -> Result<Ray> {
        if !(height.x.is_finite() && height.y.is_finite()) {
            return Err(Error::invalid(
                "ray.height",
                format!("must be finite, got [{}, {}]", height.x, height.y),
            ));
        }
        if !(direction.x.is_finite() && direction.y.is_finite() && direction.z.is_finite()) {
            return Err(Error::invalid(
                "ray.direction",
                format!(
                    "must be finite, got [{}, {}, {}]",
                    direction.x, direction.y, direction.z
                ),
            ));
        }
        if direction.z <= 0.0 {
            return Err(Error::invalid(
                "ray.direction",
                format!(
                    "its z component must be > 0 (light travels along +z), got {}",
                    direction.z
                ),
            ));
        }
        // z > 0 and finite, so the norm is positive; scale first so that it cannot overflow.
        let m = direction.amax();
        let scaled = direction / m;
        let direction = scaled / scaled.norm();
        Ok(Ray { height, direction })
    }
}

/// Which refraction model answers a ray.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Model {
    /// Exact vector Snell through the two spherical caps ([`trace_exact`]).
    #[default]
    Exact,
    /// The paraxial transfer of eq. 8 ([`trace_paraxial`]).
    Paraxial,
}

/// The outcome class of a trace.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// The ray left the lens.
    Ok,
    /// Total internal reflection stopped the ray (at surface 2, or at surface 1 for an
    /// index below 1, or after the allowed number of internal reflections).
    Tir,
    /// The ray does not cross the lens (see [`Miss`]).
    Miss,
}

/// One of the lens's two surfaces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    /// Surface 1 (`rho1`, vertex at `z = 0`), met first.
    Front,
    /// Surface 2 (`rho2`, vertex at `z = thickness`), met last.
    Back,
}

/// Why a ray missed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Miss {
    /// The line does not meet the sphere of this surface.
    Sphere(Surface),
    /// After an internal reflection the ray meets neither cap ahead of it: it leaves
    /// through the rim between them.
    Rim,
    /// The hit on this surface lies farther from the axis than the aperture.
    Aperture(Surface),
    /// The surface-2 hit lies behind the surface-1 hit along the ray.
    NegativePath,
    /// The ray does not travel along the axis (`direction.z = 0`), so it crosses
    /// neither vertex plane ([`trace_exact_from`] only).
    Parallel,
}

/// Options of [`trace_exact`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct TraceOptions {
    /// How many total internal reflections to follow inside the glass before giving
    /// up with [`Status::Tir`] (0: the first one ends the trace, as the CLI does).
    /// After a reflection the ray goes on to whichever cap it meets first (its own
    /// sphere again, or the other one), each cap being the vertex half of its sphere
    /// within [`ThickLens::rim_radius`]; a ray that meets neither leaves by the rim.
    pub max_internal_reflections: u32,
    /// Trace as sequential optical-design software does: carry on through a negative
    /// path inside the glass instead of answering [`Miss::NegativePath`].
    pub virtual_surfaces: bool,
}

/// The result of a trace.
///
/// For [`Status::Ok`], `direction` is the unit exit direction and `height` is where
/// the exit *line* crosses the plane `z = thickness` (it may lie behind the exit point).
/// For [`Status::Tir`], `exit_point` is where the ray was reflected, `height` its
/// transverse part and `direction` the unit reflected direction inside the glass. For
/// [`Status::Miss`], the incoming ray is continued unchanged, as if there were no lens:
/// `direction` is the input direction and `height` where its line crosses
/// `z = thickness`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TraceResult {
    /// Ok, Tir or Miss.
    pub status: Status,
    /// Why it missed, for [`Status::Miss`].
    pub miss: Option<Miss>,
    /// See the type's docs.
    pub height: Vec2,
    /// Unit direction, see the type's docs.
    pub direction: Vec3,
    /// Where the ray entered the glass (on surface 1), or its point on `z = 0` when it
    /// missed surface 1.
    pub entry_point: Vec3,
    /// Where the ray left the glass (or was reflected, for [`Status::Tir`]).
    pub exit_point: Vec3,
    /// The surface the ray left by (or was stopped at).
    pub exit_surface: Surface,
    /// Geometric length of the path inside the glass (the axial thickness for the
    /// paraxial model).
    pub path: f64,
    /// Internal reflections followed.
    pub reflections: u32,
}

/// Exact trace of `ray` through `lens` (see the module docs). `ray.direction` must be
/// unit with a positive `z` ([`Ray::try_new`] makes it so); `lens` should be valid
/// ([`ThickLens::validate`]).
///
/// ```
/// use lensfit::math::{Vec2, Vec3};
/// use lensfit::optics::ThickLens;
/// use lensfit::optics::trace::{trace_exact, Ray, Status, TraceOptions};
/// let lens = ThickLens { rho1: 1.0, rho2: -1.0, thickness: 0.2, ior: 1.5, aperture: None };
/// let ray = Ray { height: Vec2::new(0.0, 0.1), direction: Vec3::z() };
/// let r = trace_exact(&lens, &ray, &TraceOptions::default());
/// assert_eq!(r.status, Status::Ok);
/// assert!(r.direction.y < 0.0); // a converging lens bends it toward the axis
/// ```
pub fn trace_exact(lens: &ThickLens, ray: &Ray, opts: &TraceOptions) -> TraceResult {
    let u0 = ray.direction;
    let (x, y) = (ray.height.x, ray.height.y);
    let start = Vec3::new(x, y, 0.0);
    let c1 = lens.rho1;

    // Surface 1, from the ray's point on the vertex plane: q = (x, y, 0), so
    // C = ρh² and B² − ρC = (B − ρh)(B + ρh) without cancellation in the difference.
    let h = x.hypot(y);
    let b = u0.z - c1 * (x * u0.x + y * u0.y);
    let cc = c1 * h * h;
    let disc = (b - c1 * h) * (b + c1 * h);
    let Some(t1) = continuous_root(c1, b, cc, disc) else {
        return passthrough(lens, ray, start, Miss::Sphere(Surface::Front));
    };
    let p1 = Vec3::new(x + t1 * u0.x, y + t1 * u0.y, t1 * u0.z);
    if outside(lens, &p1) {
        return passthrough(lens, ray, start, Miss::Aperture(Surface::Front));
    }
    let n1 = normal(c1, 0.0, &p1);
    let mut u = match snell(&u0, &n1, 1.0, lens.ior) {
        Snell::Refracted { s, .. } => unit(s),
        Snell::TotalInternalReflection { s } => {
            // Only possible for an index below 1: the ray is reflected off the front.
            return TraceResult {
                status: Status::Tir,
                miss: None,
                height: p1.xy(),
                direction: unit(s),
                entry_point: p1,
                exit_point: p1,
                exit_surface: Surface::Front,
                path: 0.0,
                reflections: 0,
            };
        }
    };

    // Surface 2, sequentially: from the foot of the perpendicular from vertex 2.
    let Some(t) = foot_root(lens.rho2, lens.thickness, &p1, &u) else {
        return passthrough(lens, ray, p1, Miss::Sphere(Surface::Back));
    };
    if t < 0.0 && !opts.virtual_surfaces {
        return passthrough(lens, ray, p1, Miss::NegativePath);
    }
    let mut q = p1 + u * t;
    let mut at = Surface::Back;
    let mut path = t;
    let mut reflections = 0u32;
    let mut rim = f64::NAN; // computed on the first internal reflection
    loop {
        if outside(lens, &q) {
            return passthrough(lens, ray, p1, Miss::Aperture(at));
        }
        let (c, v) = surface(lens, at);
        let n = normal(c, v, &q);
        match snell(&(u * lens.ior), &n, lens.ior, 1.0) {
            Snell::Refracted { s, .. } => {
                let dir = unit(s);
                return TraceResult {
                    status: Status::Ok,
                    miss: None,
                    height: line_at_z(&q, &dir, lens.thickness),
                    direction: dir,
                    entry_point: p1,
                    exit_point: q,
                    exit_surface: at,
                    path,
                    reflections,
                };
            }
            Snell::TotalInternalReflection { s } => {
                let reflected = unit(s);
                if reflections >= opts.max_internal_reflections {
                    return TraceResult {
                        status: Status::Tir,
                        miss: None,
                        height: q.xy(),
                        direction: reflected,
                        entry_point: p1,
                        exit_point: q,
                        exit_surface: at,
                        path,
                        reflections,
                    };
                }
                reflections += 1;
                u = reflected;
                if rim.is_nan() {
                    rim = lens.rim_radius() * (1.0 + 4.0 * f64::EPSILON);
                }
                let Some((t, next)) = next_internal_hit(lens, rim, &q, &u, at) else {
                    return passthrough(lens, ray, p1, Miss::Rim);
                };
                q += u * t;
                path += t;
                at = next;
            }
        }
    }
}

/// Exact trace of the ray from `origin` along unit `dir`, both in the lens frame, from
/// anywhere: a camera ray need not start on `z = 0`. A ray with `dir.z > 0` is traced
/// from surface 1 to surface 2; one with `dir.z < 0` crosses the lens the other way
/// (surface 2 first), traced through the [`ThickLens::reversed`] lens and mapped back,
/// so that `height` then lies on the plane `z = 0` of the last vertex it meets, and
/// surfaces in the result keep this lens's names. `dir.z = 0` is a [`Miss::Parallel`].
/// The ray is first carried along `dir` to the vertex plane it meets first, which costs
/// `ε·|Δz/dir.z|` of absolute precision for a far origin or a ray nearly parallel to
/// the planes.
pub fn trace_exact_from(
    lens: &ThickLens,
    origin: &Vec3,
    dir: &Vec3,
    opts: &TraceOptions,
) -> TraceResult {
    traced_from(lens, origin, dir, |l, r| trace_exact(l, r, opts))
}

/// Paraxial trace of the ray from `origin` along unit `dir` (lens frame), carried to the
/// first vertex plane it meets; backward rays (`dir.z < 0`) go through the
/// [`ThickLens::reversed`] lens as in [`trace_exact_from`].
pub fn trace_paraxial_from(lens: &ThickLens, origin: &Vec3, dir: &Vec3) -> TraceResult {
    traced_from(lens, origin, dir, trace_paraxial)
}

/// What one refracting surface did to a ray ([`refract_surface`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceStep {
    /// [`Status::Ok`] (refracted), [`Status::Tir`] (totally reflected: `direction` is
    /// the reflected one) or [`Status::Miss`].
    pub status: Status,
    /// Why it missed, for [`Status::Miss`].
    pub miss: Option<Miss>,
    /// Where the surface acted (lens frame): the hit on the cap for the exact model,
    /// the crossing of the vertex plane `z = 0` for the paraxial one.
    pub point: Vec3,
    /// The unit direction after the surface (the incident one on a miss).
    pub direction: Vec3,
    /// Distance along the ray from its origin to `point`.
    pub distance: f64,
}

/// One spherical surface `(ρ, vertex at the origin, axis +z)` crossed by the ray from
/// `origin` along unit `dir` (both in the surface's frame), from index `from` into
/// `to`: a lone interface, such as one side of a solid split into lens domains.
///
/// `Model::Exact` meets the cap (the vertex half of the sphere, ahead of `origin`, from
/// either side) and applies the exact vector Snell law at its normal. `Model::Paraxial`
/// applies eq. 7's single refraction, `S' = S − (ν' − ν)ρA`, at the vertex plane, with
/// `A` where the line crosses `z = 0` and `S` the transverse direction times the index;
/// a ray travelling toward `−z` sees the surface from behind (curvature `−ρ`), and the
/// exit direction is `(S'/ν', ±√(1 − |S'/ν'|²))`, total internal reflection when
/// `|S'| ≥ ν'` (the paraxial model then answers the incident direction mirrored in the
/// vertex plane). Both miss outside `aperture` (when given) and behind the origin.
///
/// ```
/// use lensfit::math::Vec3;
/// use lensfit::optics::trace::{refract_surface, Model, Status};
/// // Straight down the axis of a convex surface into glass: no bending.
/// let s = refract_surface(0.5, Some(1.0), 1.0, 1.5, &Vec3::new(0.0, 0.0, -2.0), &Vec3::z(), Model::Exact);
/// assert_eq!(s.status, Status::Ok);
/// assert!((s.direction - Vec3::z()).norm() < 1e-15 && s.point.norm() < 1e-15);
/// ```
pub fn refract_surface(
    rho: f64,
    aperture: Option<f64>,
    from: f64,
    to: f64,
    origin: &Vec3,
    dir: &Vec3,
    model: Model,
) -> SurfaceStep {
    let missed = |why: Miss| SurfaceStep {
        status: Status::Miss,
        miss: Some(why),
        point: *origin,
        direction: *dir,
        distance: 0.0,
    };
    let beyond = |p: &Vec3| aperture.is_some_and(|a| p.x.hypot(p.y) > a);
    let (status, direction, point, distance) = match model {
        Model::Exact => {
            let Some(t) = cap_root(rho, 0.0, origin, dir) else {
                return missed(Miss::Sphere(Surface::Front));
            };
            let p = origin + dir * t;
            if beyond(&p) {
                return missed(Miss::Aperture(Surface::Front));
            }
            let n = normal(rho, 0.0, &p);
            let (status, direction) = match refract(dir, &n, from, to) {
                Refraction::Refracted(d) => (Status::Ok, d),
                Refraction::TotalInternalReflection(d) => (Status::Tir, d),
            };
            (status, direction, p, t)
        }
        Model::Paraxial => {
            if dir.z == 0.0 {
                return missed(Miss::Parallel);
            }
            let t = -origin.z / dir.z;
            if t.is_nan() || t <= 0.0 {
                return missed(Miss::Sphere(Surface::Front));
            }
            let p = Vec3::new(origin.x + t * dir.x, origin.y + t * dir.y, 0.0);
            if beyond(&p) {
                return missed(Miss::Aperture(Surface::Front));
            }
            // Seen from behind, the surface's curvature changes sign.
            let side = dir.z.signum();
            let s_out = dir.xy() * from - p.xy() * ((to - from) * rho * side);
            let q = s_out / to;
            let q2 = q.norm_squared();
            let (status, direction) = if q2 < 1.0 {
                let z = ((1.0 - q2.sqrt()) * (1.0 + q2.sqrt())).sqrt();
                (Status::Ok, Vec3::new(q.x, q.y, side * z))
            } else {
                (Status::Tir, Vec3::new(dir.x, dir.y, -dir.z))
            };
            (status, direction, p, t)
        }
    };
    SurfaceStep {
        status,
        miss: None,
        point,
        direction,
        distance,
    }
}

fn traced_from(
    lens: &ThickLens,
    origin: &Vec3,
    dir: &Vec3,
    f: impl Fn(&ThickLens, &Ray) -> TraceResult,
) -> TraceResult {
    if dir.z > 0.0 {
        f(lens, &ray_through_plane(origin, dir, 0.0))
    } else if dir.z < 0.0 {
        let d = lens.thickness;
        let flip_p = |p: &Vec3| Vec3::new(p.x, p.y, d - p.z);
        let flip_d = |u: &Vec3| Vec3::new(u.x, u.y, -u.z);
        let ray = ray_through_plane(&flip_p(origin), &flip_d(dir), 0.0);
        let mut r = f(&lens.reversed(), &ray);
        r.direction = flip_d(&r.direction);
        r.entry_point = flip_p(&r.entry_point);
        r.exit_point = flip_p(&r.exit_point);
        r.exit_surface = other(r.exit_surface);
        r.miss = r.miss.map(|m| match m {
            Miss::Sphere(s) => Miss::Sphere(other(s)),
            Miss::Aperture(s) => Miss::Aperture(other(s)),
            m => m,
        });
        r
    } else {
        parallel_miss(origin, dir)
    }
}

/// Paraxial trace of `ray` through `lens` (eq. 8, exit direction from eq. 5).
///
/// ```
/// use lensfit::math::{Vec2, Vec3};
/// use lensfit::optics::ThickLens;
/// use lensfit::optics::trace::{trace_paraxial, Ray, Status};
/// let lens = ThickLens { rho1: 1.0, rho2: -1.0, thickness: 0.2, ior: 1.5, aperture: None };
/// let r = trace_paraxial(&lens, &Ray { height: Vec2::new(0.0, 0.01), direction: Vec3::z() });
/// assert_eq!(r.status, Status::Ok);
/// assert!((r.direction.y + 0.01 * 0.966_666_666_666_666_7).abs() < 1e-15);
/// ```
pub fn trace_paraxial(lens: &ThickLens, ray: &Ray) -> TraceResult {
    trace_paraxial_with(&lens.transfer(), lens.thickness, ray)
}

/// Paraxial trace with a precomputed transfer `m` from `z = 0` to `z = thickness`.
pub fn trace_paraxial_with(m: &Transfer, thickness: f64, ray: &Ray) -> TraceResult {
    let s = ray.direction.xy();
    let (a, s_out) = m.apply(ray.height, s);
    let entry_point = Vec3::new(ray.height.x, ray.height.y, 0.0);
    let exit_point = Vec3::new(a.x, a.y, thickness);
    match exit_direction(&s_out, 0) {
        Some(direction) => TraceResult {
            status: Status::Ok,
            miss: None,
            height: a,
            direction,
            entry_point,
            exit_point,
            exit_surface: Surface::Back,
            path: thickness,
            reflections: 0,
        },
        None => {
            let d = transverse_unit(m, ray, &s_out);
            TraceResult {
                status: Status::Tir,
                miss: None,
                height: a,
                direction: Vec3::new(d.x, d.y, 0.0),
                entry_point,
                exit_point,
                exit_surface: Surface::Back,
                path: thickness,
                reflections: 0,
            }
        }
    }
}

/// The unit vector along `S'` (non-zero: `|S'| ≥ 1` under total internal reflection),
/// at any magnitude: scaled to its largest component, and recomputed from the scaled
/// terms of `S' = γA + δS` when it overflowed.
fn transverse_unit(m: &Transfer, ray: &Ray, s_out: &Vec2) -> Vec2 {
    let scaled = |v: Vec2| {
        let big = v.amax();
        (big > 0.0 && big.is_finite()).then(|| {
            let w = v / big;
            w / w.norm()
        })
    };
    if let Some(d) = scaled(*s_out) {
        return d;
    }
    // γA + δS ∝ (γ/g)(A/h) + (δ/g)(S/h), every factor at most 1 in magnitude.
    let (a, s) = (ray.height, ray.direction.xy());
    let g = m.gamma.abs().max(m.delta.abs());
    let h = a.amax().max(s.amax());
    let v = a / h * (m.gamma / g) + s / h * (m.delta / g);
    scaled(v).unwrap_or_else(|| Vec2::new(1.0, 0.0))
}

/// Trace with the chosen model.
pub fn trace(lens: &ThickLens, ray: &Ray, model: Model, opts: &TraceOptions) -> TraceResult {
    match model {
        Model::Exact => trace_exact(lens, ray, opts),
        Model::Paraxial => trace_paraxial(lens, ray),
    }
}

// ---------------------------------------------------------------------------------------

fn other(s: Surface) -> Surface {
    match s {
        Surface::Front => Surface::Back,
        Surface::Back => Surface::Front,
    }
}

/// The ray through `origin` along `dir` (`dir.z ≠ 0`), as its crossing of `z = z0`.
#[inline]
fn ray_through_plane(origin: &Vec3, dir: &Vec3, z0: f64) -> Ray {
    let t = (z0 - origin.z) / dir.z;
    Ray {
        height: Vec2::new(origin.x + t * dir.x, origin.y + t * dir.y),
        direction: *dir,
    }
}

/// Where the line through `p` along `dir` crosses `z = z0`; `p`'s own transverse
/// position if it never does (a direction with `z = 0`, or one so flat that the
/// crossing overflows).
#[inline]
fn line_at_z(p: &Vec3, dir: &Vec3, z0: f64) -> Vec2 {
    let t = (z0 - p.z) / dir.z;
    let h = Vec2::new(p.x + t * dir.x, p.y + t * dir.y);
    if h.x.is_finite() && h.y.is_finite() {
        h
    } else {
        p.xy()
    }
}

#[inline]
fn unit(v: Vec3) -> Vec3 {
    let n = v.norm();
    if n.is_finite() && n > 1e-150 {
        return v / n;
    }
    // `s = ν·d` of an extreme index: its squares over- or underflow, its direction not.
    let w = v / v.amax();
    w / w.norm()
}

/// The unit normal `(−ρx, −ρy, 1 − ρ(z − v))` of the surface with vertex at `z = v`
/// (pointing along `+z` at the vertex); exactly unit on the sphere, normalised against
/// rounding.
#[inline]
fn normal(c: f64, v: f64, p: &Vec3) -> Vec3 {
    unit(Vec3::new(-c * p.x, -c * p.y, 1.0 - c * (p.z - v)))
}

#[inline]
fn outside(lens: &ThickLens, p: &Vec3) -> bool {
    match lens.aperture {
        Some(a) => p.x.hypot(p.y) > a,
        None => false,
    }
}

/// The root of `ρt² − 2Bt + C = 0` continuous with the vertex tangent plane:
/// `(B − √D)/ρ = C/(B + √D)`, `D = B² − ρC`, evaluated in whichever form does not
/// cancel. `None` when the line misses the sphere.
#[inline]
fn continuous_root(c: f64, b: f64, cc: f64, disc: f64) -> Option<f64> {
    if disc.is_nan() || disc < 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    let t = if b > 0.0 {
        cc / (b + sq)
    } else if c != 0.0 {
        (b - sq) / c
    } else if b != 0.0 {
        // A plane met by a ray travelling toward −z.
        cc / (2.0 * b)
    } else {
        return None;
    };
    t.is_finite().then_some(t)
}

fn surface(lens: &ThickLens, s: Surface) -> (f64, f64) {
    match s {
        Surface::Front => (lens.rho1, 0.0),
        Surface::Back => (lens.rho2, lens.thickness),
    }
}

/// After an internal reflection at `p` on surface `from`, the nearest point ahead on
/// either cap: the second intersection with `from`'s own sphere, `t = 2 (n·u)/ρ` with
/// `n` the vertex-form normal at `p` (exact, no self-hit at `t ≈ 0` to filter), or the
/// hit on the other cap ([`cap_root`]). Hits must lie on the vertex half of their sphere
/// and within `rim` of the axis ([`ThickLens::rim_radius`]).
fn next_internal_hit(
    lens: &ThickLens,
    rim: f64,
    p: &Vec3,
    u: &Vec3,
    from: Surface,
) -> Option<(f64, Surface)> {
    let within = |t: f64| (p.x + t * u.x).hypot(p.y + t * u.y) <= rim;
    let (c, v) = surface(lens, from);
    let mut best: Option<(f64, Surface)> = None;
    if c != 0.0 {
        let q = Vec3::new(p.x, p.y, p.z - v);
        let b = u.z - c * q.dot(u);
        let t = 2.0 * b / c;
        let z = q.z + t * u.z;
        if t > 0.0 && t.is_finite() && 1.0 - c * z > 0.0 && within(t) {
            best = Some((t, from));
        }
    }
    let to = other(from);
    let (c2, v2) = surface(lens, to);
    if let Some(t) = cap_root(c2, v2, p, u)
        && within(t)
        && best.is_none_or(|(b, _)| t < b)
    {
        best = Some((t, to));
    }
    best
}

/// The foot of the perpendicular from the vertex `(0, 0, v)` onto the line `p + s u`:
/// returns `s` and `q = foot − vertex`.
#[inline]
fn foot(v: f64, p: &Vec3, u: &Vec3) -> (f64, Vec3) {
    let s = -(p.x * u.x + p.y * u.y + (p.z - v) * u.z);
    let q = Vec3::new(p.x + s * u.x, p.y + s * u.y, (p.z - v) + s * u.z);
    (s, q)
}

/// Sequential hit of the line `p + t u` with the surface `(ρ = c, vertex z = v)`,
/// solved from the foot of the perpendicular from the vertex; returns `t`.
#[inline]
fn foot_root(c: f64, v: f64, p: &Vec3, u: &Vec3) -> Option<f64> {
    let (s, q) = foot(v, p, u);
    let b = u.z - c * q.dot(u);
    let cc = c * q.norm_squared() - 2.0 * q.z;
    let disc = b * b - c * cc;
    continuous_root(c, b, cc, disc).map(|t| s + t)
}

/// Hit of the line `p + t u`, `t > 0`, with the *cap* of the surface `(c, v)`: the half
/// of its sphere around the vertex, where the normal's `z` component
/// `1 − ρ(z − v)` is positive. Used after internal reflections, where the ray may run
/// in any direction. Returns the nearest such `t`.
#[inline]
fn cap_root(c: f64, v: f64, p: &Vec3, u: &Vec3) -> Option<f64> {
    let (s, q) = foot(v, p, u);
    let b = u.z - c * q.dot(u);
    let cc = c * q.norm_squared() - 2.0 * q.z;
    let disc = b * b - c * cc;
    if disc.is_nan() || disc < 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    let mut roots = [f64::NAN; 2];
    if c == 0.0 {
        if b != 0.0 {
            roots[0] = cc / (2.0 * b);
        }
    } else {
        let big = b + sq.copysign(b);
        roots[0] = big / c;
        if big != 0.0 {
            roots[1] = cc / big;
        }
    }
    let mut best: Option<f64> = None;
    for t in roots {
        let total = s + t;
        if total <= 0.0 || !total.is_finite() {
            continue;
        }
        let z = q.z + t * u.z; // relative to the vertex
        let nz = 1.0 - c * z;
        if c != 0.0 && (nz.is_nan() || nz <= 0.0) {
            continue;
        }
        if best.is_none_or(|b| total < b) {
            best = Some(total);
        }
    }
    best
}

/// Both distances `t` along the line `p + t u` (unit `u`, in the frame of a surface with
/// its vertex at the origin and its axis `+z`) to the sphere of curvature `rho` (the
/// plane `z = 0` for `rho = 0`), ascending, `NaN` where there is none: the vertex-form
/// quadratic `ρt² − 2Bt + C = 0` solved from the foot of the perpendicular from the
/// vertex, without cancellation as `ρ → 0`. Either root may lie behind `p` or beyond
/// the sphere's equator; the caller picks.
///
/// ```
/// use lensfit::math::Vec3;
/// use lensfit::optics::trace::sphere_roots;
/// // The unit sphere through the origin, centre (0, 0, 1), crossed along its axis.
/// let t = sphere_roots(1.0, &Vec3::new(0.0, 0.0, -1.0), &Vec3::z());
/// assert!((t[0] - 1.0).abs() < 1e-15 && (t[1] - 3.0).abs() < 1e-15);
/// ```
pub fn sphere_roots(rho: f64, p: &Vec3, u: &Vec3) -> [f64; 2] {
    let (s, q) = foot(0.0, p, u);
    let b = u.z - rho * q.dot(u);
    let cc = rho * q.norm_squared() - 2.0 * q.z;
    let disc = b * b - rho * cc;
    let mut roots = [f64::NAN; 2];
    if disc.is_nan() || disc < 0.0 {
        return roots;
    }
    if rho == 0.0 {
        if b != 0.0 {
            roots[0] = s + cc / (2.0 * b);
        }
        return roots;
    }
    let big = b + disc.sqrt().copysign(b);
    roots[0] = s + big / rho;
    if big != 0.0 {
        roots[1] = s + cc / big;
    }
    if roots[1] < roots[0] {
        roots.swap(0, 1);
    }
    roots
}

fn parallel_miss(origin: &Vec3, dir: &Vec3) -> TraceResult {
    TraceResult {
        status: Status::Miss,
        miss: Some(Miss::Parallel),
        height: origin.xy(),
        direction: *dir,
        entry_point: *origin,
        exit_point: *origin,
        exit_surface: Surface::Back,
        path: 0.0,
        reflections: 0,
    }
}

/// The result for a ray that does not cross the lens: the input ray continued.
fn passthrough(lens: &ThickLens, ray: &Ray, entry_point: Vec3, why: Miss) -> TraceResult {
    let start = Vec3::new(ray.height.x, ray.height.y, 0.0);
    let height = line_at_z(&start, &ray.direction, lens.thickness);
    TraceResult {
        status: Status::Miss,
        miss: Some(why),
        height,
        direction: ray.direction,
        entry_point,
        exit_point: Vec3::new(height.x, height.y, lens.thickness),
        exit_surface: Surface::Back,
        path: 0.0,
        reflections: 0,
    }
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

    fn ray(x: f64, y: f64, dir: Vec3) -> Ray {
        Ray {
            height: Vec2::new(x, y),
            direction: dir / dir.norm(),
        }
    }

    #[test]
    fn flat_plate_shifts_but_does_not_deviate() {
        // Analytic: a plate of thickness d and index ν displaces a ray at angle θ by
        // d·tan θ' (θ' the internal angle) and leaves its direction unchanged.
        let l = lens(0.0, 0.0, 1.0, 1.5);
        let th = 0.3f64;
        let r = trace_exact(
            &l,
            &ray(0.1, 0.0, Vec3::new(th.sin(), 0.0, th.cos())),
            &TraceOptions::default(),
        );
        assert_eq!(r.status, Status::Ok);
        assert!((r.direction - Vec3::new(th.sin(), 0.0, th.cos())).norm() < 1e-15);
        let sin_t = th.sin() / 1.5;
        let tan_t = sin_t / (1.0 - sin_t * sin_t).sqrt();
        assert!((r.height.x - (0.1 + tan_t)).abs() < 1e-15);
        assert!((r.path - 1.0 / (1.0 - sin_t * sin_t).sqrt()).abs() < 1e-15);
    }

    #[test]
    fn ball_lens_axial_ray_and_symmetry() {
        // A ray through a ball lens is symmetric about the plane through the centre
        // perpendicular to the chord: the exit angle equals the entry angle reflected.
        let l = lens(1.0, -1.0, 2.0, 1.5);
        let r = trace_exact(&l, &ray(0.0, 0.5, Vec3::z()), &TraceOptions::default());
        assert_eq!(r.status, Status::Ok);
        // Total deviation 2(θi − θt) with sin θi = 0.5, sin θt = 1/3.
        let dev = 2.0 * (0.5f64.asin() - (1.0f64 / 3.0).asin());
        let got = (-r.direction.y).atan2(r.direction.z);
        assert!((got - dev).abs() < 1e-15, "{got} vs {dev}");
        // The exit point is on the sphere.
        let c = Vec3::new(0.0, 0.0, 1.0);
        assert!(((r.exit_point - c).norm() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn concave_front_is_met_behind_the_vertex_plane() {
        let l = lens(-1.0, 1.0, 0.1, 1.5);
        let r = trace_exact(&l, &ray(0.0, 0.3, Vec3::z()), &TraceOptions::default());
        assert_eq!(r.status, Status::Ok);
        assert!(r.entry_point.z < 0.0);
        let sag = -(1.0 - (1.0f64 - 0.09).sqrt());
        assert!((r.entry_point.z - sag).abs() < 1e-15);
    }

    #[test]
    fn aperture_and_sphere_misses() {
        let mut l = lens(1.0, -1.0, 0.2, 1.5);
        let r = trace_exact(&l, &ray(0.0, 1.2, Vec3::z()), &TraceOptions::default());
        assert_eq!(
            (r.status, r.miss),
            (Status::Miss, Some(Miss::Sphere(Surface::Front)))
        );
        // The miss continues the input ray.
        assert_eq!(r.direction, Vec3::z());
        assert_eq!(r.height, Vec2::new(0.0, 1.2));
        l.aperture = Some(0.1);
        let r = trace_exact(&l, &ray(0.0, 0.2, Vec3::z()), &TraceOptions::default());
        assert_eq!(
            (r.status, r.miss),
            (Status::Miss, Some(Miss::Aperture(Surface::Front)))
        );
    }

    #[test]
    fn internal_reflection_meets_its_own_sphere_again() {
        // A hemisphere (flat front, R2 = −1, centre at the origin) at h = 0.9: the
        // incidence on the curved back is asin(0.9) > asin(1/1.5), so the ray is
        // reflected, and the reflected ray runs along a chord of the same sphere
        // (t = −2 P·u), meeting it again at the same incidence: TIR again.
        let l = lens(0.0, -1.0, 1.0, 1.5);
        let r0 = trace_exact(&l, &ray(0.0, 0.9, Vec3::z()), &TraceOptions::default());
        assert_eq!((r0.status, r0.reflections), (Status::Tir, 0));
        let p1 = Vec3::new(0.0, 0.9, (1.0f64 - 0.81).sqrt());
        assert!((r0.exit_point - p1).norm() < 1e-15);
        let u = Vec3::z() - p1 * (2.0 * p1.z);
        assert!((r0.direction - u).norm() < 1e-15);
        let opts = TraceOptions {
            max_internal_reflections: 1,
            ..TraceOptions::default()
        };
        let r1 = trace_exact(&l, &ray(0.0, 0.9, Vec3::z()), &opts);
        assert_eq!(
            (r1.status, r1.reflections, r1.exit_surface),
            (Status::Tir, 1, Surface::Back)
        );
        let p2 = p1 + u * (-2.0 * p1.dot(&u));
        assert!(
            (r1.exit_point - p2).norm() < 1e-15,
            "{:?} vs {p2:?}",
            r1.exit_point
        );
        assert!((r1.path - (r0.path + (p2 - p1).norm())).abs() < 1e-15);
        // Followed far enough, it leaves (through a cap or the rim), never a NaN.
        let opts = TraceOptions {
            max_internal_reflections: 20,
            ..TraceOptions::default()
        };
        let r = trace_exact(&l, &ray(0.0, 0.9, Vec3::z()), &opts);
        assert_ne!(r.status, Status::Tir);
        assert!(r.direction.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn backward_rays_cross_the_lens_the_other_way() {
        // Tracing a biconvex lens backward equals tracing the reversed lens forward.
        let l = lens(1.0, -0.5, 0.3, 1.6);
        let origin = Vec3::new(0.05, 0.1, 5.0);
        let dir = Vec3::new(0.01, -0.02, -1.0).normalize();
        let r = trace_exact_from(&l, &origin, &dir, &TraceOptions::default());
        assert_eq!(r.status, Status::Ok);
        assert!(r.direction.z < 0.0);
        assert_eq!(r.exit_surface, Surface::Front);
        // The exit point lies on surface 1: ρ(x² + y² + z²) − 2z = 0.
        let p = r.exit_point;
        assert!((l.rho1 * p.norm_squared() - 2.0 * p.z).abs() < 1e-15);
        // Parallel rays are a status, not a NaN.
        let r = trace_exact_from(&l, &origin, &Vec3::x(), &TraceOptions::default());
        assert_eq!(r.miss, Some(Miss::Parallel));
    }

    #[test]
    fn huge_radius_is_not_flat() {
        // At R = 1e8 the textbook sag R − √(R² − h²) is 0; the root here keeps the
        // 5e-9 sag (h = 1) to full relative precision.
        let c = 1e-8;
        let l = lens(c, 0.0, 0.1, 1.5);
        let r = trace_exact(&l, &ray(0.0, 1.0, Vec3::z()), &TraceOptions::default());
        let sag = c / (1.0 + (1.0 - c * c).sqrt());
        assert!(((r.entry_point.z - sag) / sag).abs() < 4.0 * f64::EPSILON);
    }

    fn unit_dir(ax: f64, ay: f64) -> Vec3 {
        Vec3::new(ax, ay, 1.0).normalize()
    }

    proptest! {
        #[test]
        fn reversibility(
            r1 in -2.0f64..2.0, r2 in -2.0f64..2.0, d in 0.05f64..1.0, n in 1.05f64..2.5,
            fx in -0.4f64..0.4, fy in -0.4f64..0.4, ax in -0.2f64..0.2, ay in -0.2f64..0.2,
        ) {
            // Trace forward, then trace the exit ray backwards from its exit point: the
            // reversed ray must come back along the entry ray (direction −u0, crossing
            // z = 0 at the entry height).
            let l = lens(r1, r2, d, n);
            let radius = 0.5 / r1.abs().max(r2.abs()).max(1.0);
            let rin = ray(fx * radius, fy * radius, unit_dir(ax, ay));
            let fwd = trace_exact(&l, &rin, &TraceOptions::default());
            prop_assume!(fwd.status == Status::Ok);
            let back = trace_exact_from(&l, &fwd.exit_point, &(-fwd.direction), &TraceOptions::default());
            prop_assert_eq!(back.status, Status::Ok);
            prop_assert!((back.direction + rin.direction).norm() < 1e-12, "{:?} vs {:?}", back.direction, rin.direction);
            prop_assert!((back.height - rin.height).norm() < 1e-12 * (1.0 + rin.height.norm()));
            prop_assert!((back.path - fwd.path).abs() < 1e-12 * (1.0 + fwd.path));
        }

        #[test]
        fn exit_directions_are_unit_and_statuses_never_nan(
            r1 in -1e3f64..1e3, r2 in -1e3f64..1e3, d in 0.0f64..10.0, n in 0.5f64..4.0,
            x in -2.0f64..2.0, y in -2.0f64..2.0, ax in -3.0f64..3.0, ay in -3.0f64..3.0,
        ) {
            let l = lens(r1, r2, d, n);
            let opts = TraceOptions { max_internal_reflections: 4, ..TraceOptions::default() };
            let r = trace_exact(&l, &ray(x, y, unit_dir(ax, ay)), &opts);
            prop_assert!((r.direction.norm() - 1.0).abs() < 1e-14);
            prop_assert!(r.height.x.is_finite() && r.height.y.is_finite());
            prop_assert!(r.path.is_finite());
        }

        #[test]
        fn paraxial_error_falls_as_the_cube(
            r1 in 0.2f64..2.0, r2 in -2.0f64..-0.2, d in 0.05f64..0.5, n in 1.2f64..2.0,
            ux in -1.0f64..1.0, uy in -1.0f64..1.0, wx in -1.0f64..1.0, wy in -1.0f64..1.0,
        ) {
            // Theory: eq. 8 is the first-order (Gaussian) part of the exact map, which is
            // odd in (A, S) by symmetry, so scaling the ray's height and angle by λ
            // leaves an error of order λ³ (third-order, Seidel, aberrations). Halving λ
            // must divide the exit-direction and exit-height errors by 2³ = 8; the next
            // term (λ⁵) makes it 8(1 + O(λ²)). Tested at λ = 1e-2 → 5e-3 of the lens
            // scale, where the error (~1e-7) is far above rounding (~1e-16).
            let l = lens(r1, r2, d, n);
            let scale = 1.0 / r1.max(-r2);
            let err = |lambda: f64| {
                let rr = Ray {
                    height: Vec2::new(ux, uy) * (lambda * scale),
                    direction: Vec3::new(wx * lambda, wy * lambda, 1.0).normalize(),
                };
                let e = trace_exact(&l, &rr, &TraceOptions::default());
                let p = trace_paraxial(&l, &rr);
                ((e.direction - p.direction).norm(), (e.height - p.height).norm())
            };
            let (a1, h1) = err(1e-2);
            let (a2, h2) = err(5e-3);
            prop_assume!(a1 > 1e-13 && h1 > 1e-13);
            let ra = a1 / a2;
            let rh = h1 / h2;
            prop_assert!((7.6..8.4).contains(&ra), "direction error ratio {} ({} → {})", ra, a1, a2);
            prop_assert!((7.6..8.4).contains(&rh), "height error ratio {} ({} → {})", rh, h1, h2);
        }
    }

    proptest! {
        // Most random rays leave without a bounce; draw enough to keep 64 that bounce.
        #![proptest_config(ProptestConfig { cases: 64, max_global_rejects: 1 << 16, ..ProptestConfig::default() })]
        #[test]
        fn reversibility_through_internal_reflections(
            r1 in -2.0f64..2.0, r2 in -2.0f64..2.0, d in 0.05f64..3.0, n in 1.8f64..3.0,
            fx in -0.9f64..0.9, fy in -0.9f64..0.9, ax in -0.5f64..0.5, ay in -0.5f64..0.5,
        ) {
            // Time reversal holds bounce by bounce: a ray that left after k ≥ 1 internal
            // reflections, sent back from its exit point, retraces the same k bounces.
            let l = lens(r1, r2, d, n);
            let radius = 1.0 / r1.abs().max(r2.abs()).max(1.0);
            let rin = ray(fx * radius, fy * radius, unit_dir(ax, ay));
            let opts = TraceOptions { max_internal_reflections: 6, ..TraceOptions::default() };
            let fwd = trace_exact(&l, &rin, &opts);
            prop_assume!(fwd.status == Status::Ok && fwd.reflections > 0);
            // The reversed ray must enter the surface the forward one left by, travelling
            // toward that surface's side, for a sequential trace to represent it (a ray
            // that leaves the front still travelling +z, possible at a steep meniscus
            // rim, would come back in through the front travelling −z).
            prop_assume!((fwd.exit_surface == Surface::Back) == (fwd.direction.z > 0.0));
            // And the sequential hits (continuous with the vertex planes) must lie on the
            // caps, the vertex halves of the spheres, which bounces are confined to.
            let first = trace_exact(&l, &rin, &TraceOptions::default());
            prop_assume!(1.0 - r1 * first.entry_point.z > 0.0);
            prop_assume!(1.0 - r2 * (first.exit_point.z - d) > 0.0);
            // Within the rim, where the caps are the lens's real boundary.
            let rim = l.rim_radius();
            prop_assume!(first.entry_point.xy().norm() < rim && first.exit_point.xy().norm() < rim);
            // Away from grazing exit, where the inverse refraction amplifies rounding by
            // 1/cos θt (the forward exit here is at cos θt > 1e-2).
            let (c, v) = surface(&l, fwd.exit_surface);
            prop_assume!(normal(c, v, &fwd.exit_point).dot(&fwd.direction).abs() > 1e-2);
            // And not nearly parallel to the vertex planes: trace_exact_from carries the
            // reversed ray to a vertex plane first, a lever arm of |Δz|/|dz|.
            prop_assume!(fwd.direction.z.abs() > 0.1);
            let back = trace_exact_from(&l, &fwd.exit_point, &(-fwd.direction), &opts);
            prop_assert_eq!(back.status, Status::Ok);
            prop_assert_eq!(back.reflections, fwd.reflections);
            prop_assert!((back.direction + rin.direction).norm() < 1e-9, "{:?} vs {:?}", back.direction, rin.direction);
            prop_assert!((back.exit_point - fwd.entry_point).norm() < 1e-9);
        }
    }
}
