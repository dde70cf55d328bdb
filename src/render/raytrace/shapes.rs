//! Analytic shapes with exact ray intersections: the [`Sphere`] and the [`LensSolid`]
//! (two spherical caps and a cylinder), each hit reprojected onto its surface and
//! returned with a conservative error bound for spawning the next ray.

use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::bvh::float::gamma;
use crate::mesh::bvh::{Ray, SurfaceHit};

/// A ball of glass (or an opaque ball): centre and radius, in world units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sphere {
    center: Vec3,
    radius: f64,
}

impl Sphere {
    /// A sphere; errors when the centre is not finite or the radius not a finite
    /// positive number.
    ///
    /// ```
    /// use lensfit::render::raytrace::Sphere;
    /// use lensfit::math::Vec3;
    /// assert!(Sphere::new(Vec3::zeros(), 1.0).is_ok());
    /// assert!(Sphere::new(Vec3::zeros(), 0.0).is_err());
    /// ```
    pub fn new(center: Vec3, radius: f64) -> Result<Sphere> {
        finite_point("sphere center", &center)?;
        if !(radius.is_finite() && radius > 0.0) {
            return Err(Error::invalid(
                "sphere radius",
                format!("must be finite and positive, got {radius}"),
            ));
        }
        Ok(Sphere { center, radius })
    }

    /// The centre.
    pub fn center(&self) -> Vec3 {
        self.center
    }

    /// The radius.
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// The nearest hit with `0 < t < t_max`, if any.
    pub(crate) fn intersect(&self, ray: &Ray, t_max: f64) -> Option<SurfaceHit> {
        let r = self.radius;
        let oc = ray.origin - self.center;
        let b = oc.dot(&ray.dir);
        let perp = (oc - ray.dir * b).norm();
        // r² − |perp|² without cancellation.
        let disc = (r - perp) * (r + perp);
        if disc < 0.0 {
            return None;
        }
        let dist = oc.norm();
        // |oc|² − r², factored for the same reason.
        let c = (dist - r) * (dist + r);
        let sq = disc.sqrt();
        let q = if b > 0.0 { -b - sq } else { -b + sq };
        let (mut t0, mut t1) = (q, if q != 0.0 { c / q } else { q });
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
        }
        let t = [t0, t1].into_iter().find(|&t| t > 0.0 && t < t_max)?;
        let mut local = oc + ray.dir * t;
        let len = local.norm();
        if len > 0.0 {
            local *= r / len;
        }
        let p = self.center + local;
        let p_err = local.abs() * gamma(8) + p.abs() * gamma(2);
        let n = local / r;
        Some(SurfaceHit {
            t,
            p,
            p_err,
            ng: n,
            ns: n,
            part: 0,
        })
    }
}

/// An orthonormal frame placed in the world: `local = (u·(p − c), v·(p − c), w·(p − c))`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Frame {
    center: Vec3,
    u: Vec3,
    v: Vec3,
    w: Vec3,
}

impl Frame {
    /// A frame with `w` along `axis` (already unit) and `u`, `v` completing it.
    fn new(center: Vec3, w: Vec3) -> Frame {
        // Duff et al., "Building an Orthonormal Basis, Revisited" (branchless, no
        // cancellation for any unit `w`).
        let sign = 1.0f64.copysign(w.z);
        let a = -1.0 / (sign + w.z);
        let b = w.x * w.y * a;
        let u = Vec3::new(1.0 + sign * w.x * w.x * a, sign * b, -sign * w.x);
        let v = Vec3::new(b, sign + w.y * w.y * a, -w.y);
        Frame { center, u, v, w }
    }

    fn local_point(self, p: &Vec3) -> Vec3 {
        self.local_dir(&(p - self.center))
    }

    fn local_dir(self, d: &Vec3) -> Vec3 {
        Vec3::new(self.u.dot(d), self.v.dot(d), self.w.dot(d))
    }

    fn world_dir(self, d: &Vec3) -> Vec3 {
        self.u * d.x + self.v * d.y + self.w * d.z
    }

    /// A local point and its error bound in world coordinates; the bound adds the
    /// rounding of the transform (and of the local origin the ray was expressed in).
    fn world_point(self, q: &Vec3, q_err: &Vec3) -> (Vec3, Vec3) {
        let p = self.center + self.world_dir(q);
        let (au, av, aw) = (self.u.abs(), self.v.abs(), self.w.abs());
        let spread = au * q.x.abs() + av * q.y.abs() + aw * q.z.abs();
        let err =
            au * q_err.x + av * q_err.y + aw * q_err.z + (self.center.abs() + spread) * gamma(8);
        (p, err)
    }
}

/// The `lens` solid of the scene format: bounded by two spherical caps and a
/// cylinder of radius `aperture` about the axis, `center` midway between the
/// vertices, `axis` pointing from vertex 1 to vertex 2 (the direction light travels).
///
/// In its local frame (`z` along `axis`, origin at `center`) vertex 1 is at
/// `z = −thickness/2` and vertex 2 at `+thickness/2`; cap `k` is
/// `z = v_k + sag(ρ_k, h)` with `sag(c, h) = c·h² / (1 + √(1 − c²h²))`, exact for any
/// curvature including `c = 0`. The solid is every point with `h ≤ aperture` and
/// `z₁(h) ≤ z ≤ z₂(h)`; where the caps cross inside the aperture, they bound it alone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LensSolid {
    rho1: f64,
    rho2: f64,
    thickness: f64,
    aperture: f64,
    frame: Frame,
}

/// `c·h² / (1 + √(1 − c²h²))` from `h²`: the sag of a sphere of curvature `c`, free of
/// the cancellation in `R − √(R² − h²)` and regular at `c = 0`.
pub(crate) fn sag(c: f64, h2: f64) -> f64 {
    let root = (1.0 - c * c * h2).max(0.0).sqrt();
    c * h2 / (1.0 + root)
}

/// Which surface of a [`LensSolid`] a hit lies on (`SurfaceHit::part`).
const CAP1: u32 = 0;
const CAP2: u32 = 1;
const RIM: u32 = 2;

impl LensSolid {
    /// A lens solid (see the type docs for the geometry).
    ///
    /// Errors ([`Error::InvalidParameter`], naming the field): a non-finite value; a
    /// `thickness` or `aperture` that is not positive; an `axis` of zero length; an
    /// aperture beyond a cap's hemisphere (`|ρ|·aperture > 1`).
    ///
    /// ```
    /// use lensfit::render::raytrace::LensSolid;
    /// use lensfit::math::Vec3;
    /// let l = LensSolid::new(1.0 / 3.0, -1.0 / 3.0, 0.6, 1.0, Vec3::zeros(), Vec3::new(0.0, 0.0, -1.0));
    /// assert!(l.is_ok());
    /// let too_wide = LensSolid::new(1.0, -1.0, 0.6, 1.5, Vec3::zeros(), Vec3::z());
    /// assert!(too_wide.is_err());
    /// ```
    pub fn new(
        rho1: f64,
        rho2: f64,
        thickness: f64,
        aperture: f64,
        center: Vec3,
        axis: Vec3,
    ) -> Result<LensSolid> {
        for (name, v) in [
            ("lens rho1", rho1),
            ("lens rho2", rho2),
            ("lens thickness", thickness),
            ("lens aperture", aperture),
        ] {
            if !v.is_finite() {
                return Err(Error::invalid(name, format!("must be finite, got {v}")));
            }
        }
        finite_point("lens center", &center)?;
        finite_point("lens axis", &axis)?;
        if thickness <= 0.0 {
            return Err(Error::invalid(
                "lens thickness",
                format!("must be positive, got {thickness}"),
            ));
        }
        if aperture <= 0.0 {
            return Err(Error::invalid(
                "lens aperture",
                format!("must be positive, got {aperture}"),
            ));
        }
        for (name, rho) in [("lens rho1", rho1), ("lens rho2", rho2)] {
            // A hemisphere whose `rho·aperture` rounds a hair above 1 is accepted.
            if rho.abs() * aperture > 1.0 + 1e-12 {
                return Err(Error::invalid(
                    name,
                    format!(
                        "the aperture {aperture} exceeds the cap's radius {} (|rho|·aperture must be ≤ 1)",
                        1.0 / rho.abs()
                    ),
                ));
            }
        }
        let len = axis.norm();
        if !(len.is_finite() && len > 0.0) {
            return Err(Error::invalid("lens axis", "must have a non-zero length"));
        }
        Ok(LensSolid {
            rho1,
            rho2,
            thickness,
            aperture,
            frame: Frame::new(center, axis / len),
        })
    }

    /// Curvature of cap 1 (met first along the axis).
    pub fn rho1(&self) -> f64 {
        self.rho1
    }

    /// Curvature of cap 2.
    pub fn rho2(&self) -> f64 {
        self.rho2
    }

    /// Distance between the vertices.
    pub fn thickness(&self) -> f64 {
        self.thickness
    }

    /// Radius of the bounding cylinder.
    pub fn aperture(&self) -> f64 {
        self.aperture
    }

    /// Midpoint between the vertices (world).
    pub fn center(&self) -> Vec3 {
        self.frame.center
    }

    /// Unit axis from vertex 1 to vertex 2 (world).
    pub fn axis(&self) -> Vec3 {
        self.frame.w
    }

    /// Local `z` of vertex `k` (`0` for cap 1, `1` for cap 2).
    fn vertex(&self, cap: u32) -> f64 {
        if cap == CAP1 {
            -0.5 * self.thickness
        } else {
            0.5 * self.thickness
        }
    }

    fn curvature(&self, cap: u32) -> f64 {
        if cap == CAP1 { self.rho1 } else { self.rho2 }
    }

    /// Local `z` of cap `cap` at squared distance `h2` from the axis.
    fn cap_z(&self, cap: u32, h2: f64) -> f64 {
        self.vertex(cap) + sag(self.curvature(cap), h2)
    }

    /// Whether a local point lies inside the solid's `z` range at its `h` (used to
    /// clip each cap by the other and the rim by both).
    fn between_caps(&self, h2: f64, z: f64) -> bool {
        self.cap_z(CAP1, h2) <= z && z <= self.cap_z(CAP2, h2)
    }

    /// The nearest hit with `0 < t < t_max`, if any.
    pub(crate) fn intersect(&self, ray: &Ray, t_max: f64) -> Option<SurfaceHit> {
        let o = self.frame.local_point(&ray.origin);
        let d = self.frame.local_dir(&ray.dir);
        let mut best: Option<(f64, u32)> = None;
        let mut consider = |t: f64, part: u32| {
            if t > 0.0 && t < t_max && best.is_none_or(|(bt, _)| t < bt) {
                best = Some((t, part));
            }
        };
        for cap in [CAP1, CAP2] {
            for t in self.cap_roots(cap, &o, &d) {
                let p = o + d * t;
                let h2 = p.x * p.x + p.y * p.y;
                if h2 <= self.aperture * self.aperture && self.on_cap_branch(cap, &p) {
                    let z = self.cap_z(cap, h2);
                    let other = if cap == CAP1 { CAP2 } else { CAP1 };
                    let oz = self.cap_z(other, h2);
                    let inside = if cap == CAP1 { z <= oz } else { oz <= z };
                    if inside {
                        consider(t, cap);
                    }
                }
            }
        }
        for t in self.rim_roots(&o, &d) {
            let p = o + d * t;
            if self.between_caps(self.aperture * self.aperture, p.z) {
                consider(t, RIM);
            }
        }
        let (t, part) = best?;
        let p = o + d * t;
        let (q, q_err, n) = self.reproject(part, &p);
        let (p, p_err) = self.frame.world_point(&q, &q_err);
        let n = self.frame.world_dir(&n).normalize();
        Some(SurfaceHit {
            t,
            p,
            p_err,
            ng: n,
            ns: n,
            part,
        })
    }

    /// Roots of the line `o + t·d` with cap `cap`'s sphere, written in the form
    /// `c·|q|² − 2·q_z = 0` (`q` relative to the vertex) that stays regular at `c = 0`:
    /// `c·t² + 2·B·t + C = 0` with `B = c·(q·d) − d_z`, `C = c·|q|² − 2·q_z`, solved
    /// with the stable pair `C/Q`, `Q/c` where `Q = −(B + sign(B)·√(B² − c·C))`.
    fn cap_roots(&self, cap: u32, o: &Vec3, d: &Vec3) -> [f64; 2] {
        let c = self.curvature(cap);
        let q = Vec3::new(o.x, o.y, o.z - self.vertex(cap));
        let b = c * q.dot(d) - d.z;
        let cc = c * q.norm_squared() - 2.0 * q.z;
        let disc = b * b - c * cc;
        if disc < 0.0 {
            return [f64::NAN; 2];
        }
        let big_q = -(b + b.signum() * disc.sqrt());
        let t1 = if big_q != 0.0 { cc / big_q } else { f64::NAN };
        let t2 = if c != 0.0 { big_q / c } else { f64::NAN };
        [t1, t2]
    }

    /// Whether a point of cap `cap`'s sphere lies on the hemisphere that contains the
    /// vertex (`c·(z − v) ≤ 1`), the only part of the sphere the cap uses.
    fn on_cap_branch(&self, cap: u32, p: &Vec3) -> bool {
        self.curvature(cap) * (p.z - self.vertex(cap)) <= 1.0
    }

    /// Roots of the line with the cylinder `x² + y² = a²`, with the discriminant in
    /// the factored form `(√A·a − |o×d|_z)(√A·a + |o×d|_z)`.
    fn rim_roots(&self, o: &Vec3, d: &Vec3) -> [f64; 2] {
        let a = self.aperture;
        let aa = d.x * d.x + d.y * d.y;
        if aa == 0.0 {
            return [f64::NAN; 2];
        }
        let b = o.x * d.x + o.y * d.y;
        let cross = (o.x * d.y - o.y * d.x).abs();
        let ra = aa.sqrt() * a;
        let disc = (ra - cross) * (ra + cross);
        if disc < 0.0 {
            return [f64::NAN; 2];
        }
        let h = (o.x * o.x + o.y * o.y).sqrt();
        let c = (h - a) * (h + a);
        let big_q = -(b + b.signum() * disc.sqrt());
        let t1 = big_q / aa;
        let t2 = if big_q != 0.0 { c / big_q } else { f64::NAN };
        [t1, t2]
    }

    /// The hit moved exactly onto its surface (cap: `z` from the sag of the computed
    /// `h`; rim: `(x, y)` scaled to radius `a`), its local error bound and the
    /// outward unit normal. Cap normals are `(c·x, c·y, ∓√(1 − c²h²))`, unit by
    /// construction.
    fn reproject(&self, part: u32, p: &Vec3) -> (Vec3, Vec3, Vec3) {
        match part {
            RIM => {
                let h = (p.x * p.x + p.y * p.y).sqrt();
                let s = if h > 0.0 { self.aperture / h } else { 1.0 };
                let q = Vec3::new(p.x * s, p.y * s, p.z);
                let err = Vec3::new(q.x.abs(), q.y.abs(), q.z.abs()) * gamma(8);
                let n = Vec3::new(q.x, q.y, 0.0) / self.aperture;
                (q, err, n)
            }
            cap => {
                let c = self.curvature(cap);
                let h2 = p.x * p.x + p.y * p.y;
                let s = sag(c, h2);
                let v = self.vertex(cap);
                let q = Vec3::new(p.x, p.y, v + s);
                let err = Vec3::new(
                    p.x.abs() * gamma(2),
                    p.y.abs() * gamma(2),
                    (v.abs() + s.abs() + p.x.abs().max(p.y.abs())) * gamma(16),
                );
                let cos = (1.0 - c * c * h2).max(0.0).sqrt();
                let n = if cap == CAP1 {
                    Vec3::new(c * p.x, c * p.y, -cos)
                } else {
                    Vec3::new(-c * p.x, -c * p.y, cos)
                };
                (q, err, n)
            }
        }
    }

    /// Whether a world point lies inside the solid (boundary included).
    pub fn contains(&self, p: &Vec3) -> bool {
        let q = self.frame.local_point(p);
        let h2 = q.x * q.x + q.y * q.y;
        h2 <= self.aperture * self.aperture && self.between_caps(h2, q.z)
    }
}

fn finite_point(name: &'static str, p: &Vec3) -> Result<()> {
    if p.iter().all(|c| c.is_finite()) {
        Ok(())
    } else {
        Err(Error::invalid(
            name,
            format!("must be finite, got [{}, {}, {}]", p.x, p.y, p.z),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: [f64; 3], d: [f64; 3]) -> Ray {
        Ray::new(Vec3::from(o), Vec3::from(d).normalize())
    }

    #[test]
    fn sag_is_stable_and_exact() {
        // R = 1e8, h = 1: R − √(R² − h²) loses every digit; the rationalised form
        // gives h²/(2R)·(1 + h²/(4R²) + …) = 5e-9 to the last bit.
        let s = sag(1e-8, 1.0);
        assert!((s - 5e-9).abs() <= 5e-9 * 1e-15, "{s}");
        let naive = 1e8 - (1e16f64 - 1.0).sqrt();
        assert!(
            (naive - 5e-9).abs() > 1e-9,
            "the naive form does cancel: {naive}"
        );
        assert_eq!(sag(0.0, 4.0), 0.0);
        // Hemisphere edge: c·h = 1 gives the radius.
        assert!((sag(0.5, 4.0) - 2.0).abs() < 1e-15);
    }

    #[test]
    fn frame_is_orthonormal_for_any_axis() {
        for w in [
            Vec3::z(),
            -Vec3::z(),
            Vec3::x(),
            Vec3::new(1.0, -2.0, 3.0).normalize(),
            Vec3::new(1e-30, 0.0, -1.0).normalize(),
        ] {
            let f = Frame::new(Vec3::zeros(), w);
            for (a, b) in [(f.u, f.v), (f.v, f.w), (f.u, f.w)] {
                assert!(a.dot(&b).abs() < 1e-15);
            }
            for a in [f.u, f.v, f.w] {
                assert!((a.norm() - 1.0).abs() < 1e-15);
            }
            assert!((f.u.cross(&f.v) - f.w).norm() < 1e-15, "right-handed");
        }
    }

    #[test]
    fn sphere_hits_from_outside_and_inside() {
        let s = Sphere::new(Vec3::new(0.0, 0.0, -2.0), 1.0).unwrap();
        let h = s
            .intersect(&ray([0.0, 0.0, 3.0], [0.0, 0.0, -1.0]), f64::INFINITY)
            .unwrap();
        assert!((h.t - 4.0).abs() < 1e-15);
        assert!((h.ng - Vec3::z()).norm() < 1e-15);
        let h = s
            .intersect(&ray([0.0, 0.0, -2.0], [1.0, 0.0, 0.0]), f64::INFINITY)
            .unwrap();
        assert!((h.t - 1.0).abs() < 1e-15);
        assert!(
            s.intersect(&ray([0.0, 2.0, 3.0], [0.0, 0.0, -1.0]), f64::INFINITY)
                .is_none()
        );
        assert!(
            s.intersect(&ray([0.0, 0.0, 3.0], [0.0, 0.0, -1.0]), 3.5)
                .is_none()
        );
    }

    #[test]
    fn lens_hits_caps_rim_and_vertices() {
        // Biconvex R = 3, d = 0.6, aperture 1, axis −z: vertex 1 at z = +0.3.
        let l = LensSolid::new(1.0 / 3.0, -1.0 / 3.0, 0.6, 1.0, Vec3::zeros(), -Vec3::z()).unwrap();
        let h = l
            .intersect(&ray([0.0, 0.0, 5.0], [0.0, 0.0, -1.0]), f64::INFINITY)
            .unwrap();
        assert_eq!(h.part, CAP1);
        assert!((h.t - 4.7).abs() < 1e-14, "{}", h.t);
        assert!((h.ng - Vec3::z()).norm() < 1e-15);
        // Off axis at h = 0.5: z = 0.3 − sag(1/3, 0.25).
        let h = l
            .intersect(&ray([0.5, 0.0, 5.0], [0.0, 0.0, -1.0]), f64::INFINITY)
            .unwrap();
        let z = 0.3 - (3.0 - (9.0f64 - 0.25).sqrt());
        assert!((h.p.z - z).abs() < 1e-15);
        // The normal is along the sphere radius from the centre (0, 0, 0.3 − 3).
        let radial = (h.p - Vec3::new(0.0, 0.0, 0.3 - 3.0)).normalize();
        assert!((h.ng - radial).norm() < 1e-14);
        // A ray along −x at z = 0 from outside the cylinder hits the rim at x = 1.
        let h = l
            .intersect(&ray([5.0, 0.0, 0.0], [-1.0, 0.0, 0.0]), f64::INFINITY)
            .unwrap();
        assert_eq!(h.part, RIM);
        assert!((h.p.x - 1.0).abs() < 1e-15 && (h.ng - Vec3::x()).norm() < 1e-15);
        // From inside along +z: leaves through cap 1 (the face toward +z).
        let h = l
            .intersect(&ray([0.0, 0.0, 0.0], [0.0, 0.0, 1.0]), f64::INFINITY)
            .unwrap();
        assert_eq!(h.part, CAP1);
        assert!((h.t - 0.3).abs() < 1e-15);
        // Above the edge (z = 0.2, edge half-thickness 0.3 − 0.1716): misses the rim,
        // hits cap 1 further in.
        let h = l
            .intersect(&ray([5.0, 0.0, 0.2], [-1.0, 0.0, 0.0]), f64::INFINITY)
            .unwrap();
        assert_eq!(h.part, CAP1);
        let edge = 0.3 - (3.0 - 8.0f64.sqrt());
        assert!(0.2 > edge && h.p.x < 1.0);
    }

    #[test]
    fn flat_caps_and_plano_convex() {
        // A flat slab cylinder: both caps flat.
        let l = LensSolid::new(0.0, 0.0, 0.4, 1.0, Vec3::new(1.0, 2.0, 3.0), Vec3::z()).unwrap();
        let h = l
            .intersect(&ray([1.0, 2.0, 0.0], [0.0, 0.0, 1.0]), f64::INFINITY)
            .unwrap();
        assert!((h.p.z - 2.8).abs() < 1e-15 && h.ng == -Vec3::z());
        let h = l
            .intersect(&ray([1.3, 2.0, 10.0], [0.0, 0.0, -1.0]), f64::INFINITY)
            .unwrap();
        assert!((h.p.z - 3.2).abs() < 1e-15 && (h.ng - Vec3::z()).norm() == 0.0);
        // Oblique ray into the flat cap of a plano-convex lens.
        let l = LensSolid::new(1.0 / 3.0, 0.0, 0.4, 1.0, Vec3::zeros(), -Vec3::z()).unwrap();
        let h = l
            .intersect(&ray([0.0, 0.0, -5.0], [0.1, 0.0, 1.0]), f64::INFINITY)
            .unwrap();
        assert_eq!(h.part, CAP2);
        assert!((h.p.z + 0.2).abs() < 1e-15);
        assert!(l.contains(&Vec3::zeros()) && !l.contains(&Vec3::new(0.0, 0.0, 0.25)));
    }

    #[test]
    fn crossing_caps_bound_the_solid_alone() {
        // Biconvex R = 1, d = 0.2: caps cross at h ≈ 0.436 < aperture 0.9.
        let l = LensSolid::new(1.0, -1.0, 0.2, 0.9, Vec3::zeros(), Vec3::z()).unwrap();
        let rim = 0.4358898943540674;
        // Just inside the crossing radius the ray passes through glass; just outside
        // it passes nothing (no rim exists there).
        assert!(
            l.intersect(
                &ray([rim - 1e-6, 0.0, -1.0], [0.0, 0.0, 1.0]),
                f64::INFINITY
            )
            .is_some()
        );
        assert!(
            l.intersect(
                &ray([rim + 1e-6, 0.0, -1.0], [0.0, 0.0, 1.0]),
                f64::INFINITY
            )
            .is_none()
        );
        assert!(
            l.intersect(&ray([2.0, 0.0, 0.05], [-1.0, 0.0, 0.0]), f64::INFINITY)
                .is_some_and(|h| h.part == CAP2)
        );
    }

    #[test]
    fn invalid_lenses_name_the_field() {
        let bad = |r: Result<LensSolid>, what: &str| {
            let e = r.unwrap_err().to_string();
            assert!(e.contains(what), "{e}");
        };
        bad(
            LensSolid::new(f64::NAN, 0.0, 1.0, 1.0, Vec3::zeros(), Vec3::z()),
            "rho1",
        );
        bad(
            LensSolid::new(0.0, 0.0, 0.0, 1.0, Vec3::zeros(), Vec3::z()),
            "thickness",
        );
        bad(
            LensSolid::new(0.0, 0.0, 1.0, -1.0, Vec3::zeros(), Vec3::z()),
            "aperture",
        );
        bad(
            LensSolid::new(0.0, 0.0, 1.0, 1.0, Vec3::zeros(), Vec3::zeros()),
            "axis",
        );
        bad(
            LensSolid::new(0.0, 2.0, 1.0, 1.0, Vec3::zeros(), Vec3::z()),
            "rho2",
        );
        bad(
            LensSolid::new(
                0.0,
                0.0,
                1.0,
                1.0,
                Vec3::new(f64::INFINITY, 0.0, 0.0),
                Vec3::z(),
            ),
            "center",
        );
        assert!(Sphere::new(Vec3::zeros(), f64::NAN).is_err());
    }
}
