//! The ground truth: exact ray tracing through analytic shapes and triangle meshes.
//!
//! Owns: [`TraceScene`] (analytic [`Sphere`]s and [`LensSolid`]s, and
//! [`TriangleMesh`]es in a BVH), the per-ray path logic of [`trace`] (exact vector
//! Snell at every interface, total internal reflection as mirror reflection, optional
//! Fresnel splitting), and the robustness machinery that lets secondary rays leave a
//! surface at any scene scale (error bounds and `OffsetRayOrigin`, after pbrt-v4).
//!
//! Inside and outside are decided by the geometric normal alone: a ray whose
//! direction opposes the outward geometric normal enters the object. Objects are
//! assumed not to overlap, and the medium outside every object is air (index 1).

mod bvh;
mod float;
mod shapes;

pub use bvh::TriangleMesh;
pub use shapes::{LensSolid, Sphere};

use crate::error::{Error, Result};
use crate::math::Vec3;

/// A ray: origin and unit direction, in world units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Ray {
    pub(crate) origin: Vec3,
    pub(crate) dir: Vec3,
}

impl Ray {
    pub(crate) fn new(origin: Vec3, dir: Vec3) -> Ray {
        Ray { origin, dir }
    }
}

/// A ray–surface intersection, with what the next ray needs to leave it safely.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct SurfaceHit {
    /// Ray parameter of the hit.
    pub(crate) t: f64,
    /// The hit point (on the surface to within `p_err`).
    pub(crate) p: Vec3,
    /// Per-component absolute error bound of `p`.
    pub(crate) p_err: Vec3,
    /// Unit outward geometric normal.
    pub(crate) ng: Vec3,
    /// Unit shading normal, on the same side as `ng`.
    pub(crate) ns: Vec3,
    /// Which part of the shape was hit (triangle index, or cap/rim of a lens).
    pub(crate) part: u32,
}

/// The geometry of a traced object.
#[derive(Debug)]
pub enum TraceShape {
    /// An analytic sphere.
    Sphere(Sphere),
    /// The analytic `lens` solid: two spherical caps and a cylinder.
    Lens(LensSolid),
    /// A triangle mesh with smooth shading normals, in a BVH.
    Mesh(TriangleMesh),
}

impl TraceShape {
    fn intersect(&self, ray: &Ray, t_max: f64) -> Option<SurfaceHit> {
        match self {
            TraceShape::Sphere(s) => s.intersect(ray, t_max),
            TraceShape::Lens(l) => l.intersect(ray, t_max),
            TraceShape::Mesh(m) => m.intersect(ray, t_max),
        }
    }
}

/// What a traced object is made of.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Material {
    /// A dielectric of index `ior` in air; `tint` (linear RGB, each in `[0, 1]`)
    /// multiplies the light each time a path crosses into the object.
    Glass {
        /// Index of refraction (the outside is air, index 1).
        ior: f64,
        /// Linear RGB filter applied on every entry into the glass.
        tint: [f32; 3],
    },
    /// An opaque object that shows its colour (linear RGB) wherever a path meets it.
    Opaque {
        /// Linear RGB colour.
        color: [f32; 3],
    },
}

impl Material {
    /// Clear glass of index `ior`.
    ///
    /// Errors: [`Error::InvalidParameter`] when `ior` is not finite and positive.
    pub fn glass(ior: f64) -> Result<Material> {
        Material::tinted_glass(ior, [1.0; 3])
    }

    /// Glass of index `ior` with a linear RGB `tint`.
    ///
    /// Errors: [`Error::InvalidParameter`] when `ior` is not finite and positive or a
    /// tint channel is outside `[0, 1]`.
    pub fn tinted_glass(ior: f64, tint: [f32; 3]) -> Result<Material> {
        if !(ior.is_finite() && ior > 0.0) {
            return Err(Error::invalid(
                "ior",
                format!("must be finite and positive, got {ior}"),
            ));
        }
        check_unit_rgb("tint", tint)?;
        Ok(Material::Glass { ior, tint })
    }

    /// An opaque object of linear RGB `color`.
    ///
    /// Errors: [`Error::InvalidParameter`] when a channel is negative or not finite.
    pub fn opaque(color: [f32; 3]) -> Result<Material> {
        if color.iter().any(|c| !(c.is_finite() && *c >= 0.0)) {
            return Err(Error::invalid(
                "color",
                format!("channels must be finite and non-negative, got {color:?}"),
            ));
        }
        Ok(Material::Opaque { color })
    }
}

fn check_unit_rgb(name: &'static str, rgb: [f32; 3]) -> Result<()> {
    if rgb.iter().any(|c| !(0.0..=1.0).contains(c)) {
        return Err(Error::invalid(
            name,
            format!("channels must lie in [0, 1], got {rgb:?}"),
        ));
    }
    Ok(())
}

/// One object of a [`TraceScene`].
#[derive(Debug)]
pub struct TraceObject {
    /// Its geometry.
    pub shape: TraceShape,
    /// What it is made of.
    pub material: Material,
}

/// The scene the ground-truth tracer sees: objects that do not overlap, in air.
#[derive(Debug, Default)]
pub struct TraceScene {
    /// The objects.
    pub objects: Vec<TraceObject>,
}

/// The nearest surface a ray meets.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intersection {
    /// Index of the object in [`TraceScene::objects`].
    pub object: usize,
    /// The part of the shape: the triangle index for a mesh; 0 (cap 1), 1 (cap 2) or
    /// 2 (rim) for a lens; 0 for a sphere.
    pub part: u32,
    /// Distance along the (unit) ray direction.
    pub t: f64,
    /// The point hit, on the surface to within [`Intersection::point_error`].
    pub point: Vec3,
    /// Per-component absolute bound on the error of [`Intersection::point`].
    pub point_error: Vec3,
    /// Unit outward geometric normal: it alone decides inside from outside.
    pub normal: Vec3,
    /// Unit shading normal (smooth across a mesh), on the side of `normal`.
    pub shading_normal: Vec3,
}

impl Intersection {
    /// Where a ray leaving this hit in direction `dir` must start: the point pushed
    /// along the geometric normal, to the side `dir` points into, by the point's error
    /// bound (pbrt's `OffsetRayOrigin`), so it can neither re-hit this surface
    /// spuriously nor start on the wrong side, at any scale.
    pub fn spawn_origin(&self, dir: &Vec3) -> Vec3 {
        float::offset_ray_origin(&self.point, &self.point_error, &self.normal, dir)
    }

    /// Whether a ray travelling along `dir` crosses this surface into the object.
    pub fn entering(&self, dir: &Vec3) -> bool {
        dir.dot(&self.normal) < 0.0
    }
}

impl TraceScene {
    /// The nearest intersection along the ray from `origin` in direction `dir`
    /// (normalised here), if any, with `t > 0`.
    pub fn intersect(&self, origin: &Vec3, dir: &Vec3) -> Option<Intersection> {
        let len = dir.norm();
        if !(len.is_finite() && len > 0.0) || !origin.iter().all(|c| c.is_finite()) {
            return None;
        }
        self.intersect_ray(&Ray::new(*origin, dir / len))
    }

    fn intersect_ray(&self, ray: &Ray) -> Option<Intersection> {
        let mut best: Option<(usize, SurfaceHit)> = None;
        for (i, obj) in self.objects.iter().enumerate() {
            let t_max = best.map_or(f64::INFINITY, |(_, h)| h.t);
            if let Some(hit) = obj.shape.intersect(ray, t_max) {
                best = Some((i, hit));
            }
        }
        best.map(|(object, h)| Intersection {
            object,
            part: h.part,
            t: h.t,
            point: h.p,
            point_error: h.p_err,
            normal: h.ng,
            shading_normal: h.ns,
        })
    }
}
