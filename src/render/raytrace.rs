//! The ground truth: exact ray tracing through analytic shapes and triangle meshes.
//!
//! Owns: [`TraceScene`] (analytic [`Sphere`]s and [`LensSolid`]s, and
//! [`TriangleMesh`]es in a BVH), the per-ray path logic of [`trace`] (exact vector
//! Snell at every interface, total internal reflection as mirror reflection, optional
//! Fresnel splitting), and the robustness machinery that lets secondary rays leave a
//! surface at any scene scale (error bounds and `OffsetRayOrigin`, after pbrt-v4).
//!
//! Inside and outside are decided by the geometric normal alone: a ray whose
//! direction opposes the outward geometric normal enters the object; refraction bends
//! about the shading normal (smooth across a mesh). Objects are assumed not to overlap,
//! and the medium outside every object is air (index 1).
//!
//! Everything geometric is `f64`: the analytic intersections, and pbrt-v4's watertight
//! triangle test on the original positions; only the BVH's box tests run in `f32`, in a
//! normalised frame on padded boxes, where they can add candidates but never lose a hit.
//! Colour is linear `f32` RGB from the [`Environment`].
//!
//! Depth is counted as the reference renderer counts it (see [`TraceOptions::max_depth`]).
//! With Fresnel, branches below [`DEFAULT_MIN_WEIGHT`] are dropped: against a 1000×
//! stricter threshold that changes a frame by about 0.005 sRGB code values RMS (0.06 at
//! most), three hundred times below the references' own noise (≈ 1.8).
//!
//! Contact points: [`TraceScene::from_scene`] reads a validated
//! [`Scene`]; the renderer's `ray-traced` model calls
//! [`render_with_progress`]; [`trace`] follows one ray.

mod shapes;

pub use crate::mesh::bvh::TriangleMesh;
use crate::mesh::bvh::{Ray, SurfaceHit, float};
pub use shapes::{LensSolid, Sphere};

use crate::envmap::Environment;
use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::{NormalOptions, shading_normals};
use crate::optics::snell::{self, Refraction};
use crate::render::camera::{Camera, sample_offsets};
use crate::render::scene::{Material as SceneMaterial, Object, Opaque, Scene, Shape};
use crate::render::shade::{self, Lighting};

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

    /// The hit on a mesh's triangle `triangle` alone; an analytic shape's nearest hit
    /// (as cheap as the one surface).
    fn intersect_at(&self, ray: &Ray, triangle: u32) -> Option<SurfaceHit> {
        match self {
            TraceShape::Mesh(m) => m.intersect_triangle_at(ray, triangle as usize, f64::INFINITY),
            other => other.intersect(ray, f64::INFINITY),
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
    /// An opaque object, Phong-shaded under the scene's [`Lighting`] wherever a path
    /// meets it (as the rasterizer shades it), with no shadows.
    Opaque(Opaque),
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

    /// A matte opaque object of linear RGB albedo `color` (no specular term).
    ///
    /// Errors: [`Error::InvalidParameter`] when a channel is negative or not finite.
    pub fn opaque(color: [f64; 3]) -> Result<Material> {
        Material::phong(Opaque {
            color,
            specular: 0.0,
            shininess: 1.0,
        })
    }

    /// An opaque Phong material.
    ///
    /// Errors: [`Error::InvalidParameter`] when a colour channel or `specular` is
    /// negative or not finite, or `shininess` is not positive.
    pub fn phong(m: Opaque) -> Result<Material> {
        if m.color.iter().any(|c| !(c.is_finite() && *c >= 0.0)) {
            return Err(Error::invalid(
                "color",
                format!(
                    "channels must be finite and non-negative, got {:?}",
                    m.color
                ),
            ));
        }
        if !(m.specular.is_finite() && m.specular >= 0.0) {
            return Err(Error::invalid(
                "specular",
                format!("must be finite and non-negative, got {}", m.specular),
            ));
        }
        if !(m.shininess.is_finite() && m.shininess > 0.0) {
            return Err(Error::invalid(
                "shininess",
                format!("must be finite and positive, got {}", m.shininess),
            ));
        }
        Ok(Material::Opaque(m))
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

/// The scene the ground-truth tracer sees: objects that do not overlap, in air, and
/// the lights that shade its opaque objects.
#[derive(Debug)]
pub struct TraceScene {
    /// The objects.
    pub objects: Vec<TraceObject>,
    /// Lights and ambient for opaque objects.
    pub lighting: Lighting,
}

impl Default for TraceScene {
    /// No objects; unlit ambient 1, so an opaque object shows its albedo.
    fn default() -> Self {
        TraceScene {
            objects: Vec::new(),
            lighting: Lighting {
                lights: Vec::new(),
                ambient: glam::Vec3::ONE,
            },
        }
    }
}

/// `normals`: the mesh's shading normals when the caller has them already (as the
/// scene asks for them); computed here otherwise.
fn trace_object(object: &Object, normals: Option<Vec<[Vec3; 3]>>) -> Result<TraceObject> {
    let shape = match &object.shape {
        Shape::Sphere(s) => TraceShape::Sphere(Sphere::new(s.center, s.radius)?),
        Shape::Lens(l) => TraceShape::Lens(LensSolid::new(
            l.rho1,
            l.rho2,
            l.thickness,
            l.aperture,
            l.center,
            l.axis,
        )?),
        Shape::Mesh(m) => {
            let normals = match normals {
                Some(n) => n,
                None => {
                    let options = NormalOptions {
                        mode: m.normals,
                        ..NormalOptions::default()
                    };
                    shading_normals(&m.mesh, &options)?
                }
            };
            TraceShape::Mesh(TriangleMesh::new(&m.mesh, Some(normals))?)
        }
    };
    let rgb = |c: [f64; 3]| c.map(|v| v as f32);
    let material = match &object.material {
        SceneMaterial::Glass(g) => Material::tinted_glass(g.ior, rgb(g.tint))?,
        SceneMaterial::Opaque(o) => Material::phong(*o)?,
    };
    Ok(TraceObject { shape, material })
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
    /// Object `object`'s surface hit `h`.
    fn of(object: usize, h: &SurfaceHit) -> Intersection {
        Intersection {
            object,
            part: h.part,
            t: h.t,
            point: h.p,
            point_error: h.p_err,
            normal: h.ng,
            shading_normal: h.ns,
        }
    }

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
    /// The tracer's view of a validated scene: analytic spheres and lenses stay
    /// analytic, meshes get a BVH and shading normals as the scene asks (smooth: the
    /// file's normals, else smooth normals that keep creases; or faceted).
    ///
    /// Errors: a shape the tracer cannot represent (e.g. a lens whose cap cannot reach
    /// its aperture) or a material outside the tracer's ranges, as
    /// [`Error::InvalidParameter`] naming the object.
    pub fn from_scene(scene: &Scene) -> Result<TraceScene> {
        TraceScene::with_normals(scene, Vec::new())
    }

    /// [`TraceScene::from_scene`], taking the shading normals of mesh object `i` from
    /// `normals[i]` where it is `Some` (those the scene asks for, as the z-buffer's
    /// tessellation made them) instead of computing them again.
    pub(crate) fn with_normals(
        scene: &Scene,
        mut normals: Vec<Option<Vec<[Vec3; 3]>>>,
    ) -> Result<TraceScene> {
        normals.resize(scene.objects().len(), None);
        let objects = scene
            .objects()
            .iter()
            .zip(normals)
            .enumerate()
            .map(|(i, (object, normals))| {
                trace_object(object, normals).map_err(|e| match e {
                    Error::InvalidParameter { name, message } => Error::InvalidParameter {
                        name,
                        message: format!("object {i}: {message}"),
                    },
                    other => other,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let settings = scene.settings();
        Ok(TraceScene {
            objects,
            lighting: Lighting::new(&settings.lights, settings.ambient),
        })
    }

    /// The nearest intersection along the ray from `origin` in direction `dir`
    /// (normalised here), if any, with `t > 0`.
    pub fn intersect(&self, origin: &Vec3, dir: &Vec3) -> Option<Intersection> {
        let len = dir.norm();
        if !(len.is_finite() && len > 0.0 && origin.iter().all(|c| c.is_finite())) {
            return None;
        }
        self.intersect_ray(&Ray::new(*origin, dir / len))
    }

    fn intersect_ray(&self, ray: &Ray) -> Option<Intersection> {
        self.intersect_material(ray).map(|(hit, _)| hit)
    }

    /// Phong shading of an opaque hit seen along `dir`.
    fn shade_opaque(&self, m: &Opaque, hit: &Intersection, dir: &Vec3) -> glam::Vec3 {
        shade::phong(
            m,
            &self.lighting,
            to_glam(&hit.shading_normal),
            -to_glam(dir),
        )
    }

    /// The hit on object `object` where a z-buffer says the ray meets it first: on its
    /// triangle `triangle` for a mesh, its nearest hit for an analytic shape. `None`
    /// where the exact test misses it (the z-buffer's edges are not the tracer's).
    fn intersect_known(
        &self,
        ray: &Ray,
        object: usize,
        triangle: u32,
    ) -> Option<(Intersection, Material)> {
        let obj = self.objects.get(object)?;
        let h = obj.shape.intersect_at(ray, triangle)?;
        Some((Intersection::of(object, &h), obj.material))
    }

    /// The nearest hit and the material of the object hit.
    fn intersect_material(&self, ray: &Ray) -> Option<(Intersection, Material)> {
        let mut best: Option<(usize, SurfaceHit, Material)> = None;
        for (i, obj) in self.objects.iter().enumerate() {
            let t_max = best.map_or(f64::INFINITY, |(_, h, _)| h.t);
            if let Some(hit) = obj.shape.intersect(ray, t_max) {
                best = Some((i, hit, obj.material));
            }
        }
        best.map(|(object, h, material)| (Intersection::of(object, &h), material))
    }
}

/// How [`trace`] follows light through the scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TraceOptions {
    /// The longest path, counted as the reference renderer counts it: a path of depth
    /// `k` has `k` segments, so the environment is seen after at most `max_depth − 1`
    /// surface interactions; a path that needs more contributes black. Default 16,
    /// as the references.
    pub max_depth: u32,
    /// `false`: always refract with weight 1 and mirror-reflect only under total
    /// internal reflection. `true`: physically correct dielectric — every interface
    /// splits into a reflected (weight `R`, unpolarised Fresnel) and a refracted
    /// (`1 − R`) branch, recursively to the depth bound.
    pub fresnel: bool,
    /// With `fresnel`, a branch whose path weight falls below this is dropped. The
    /// colour it would have added is at most `min_weight` times the brightest
    /// environment radiance per dropped branch.
    pub min_weight: f32,
}

impl Default for TraceOptions {
    fn default() -> Self {
        TraceOptions {
            max_depth: 16,
            fresnel: false,
            min_weight: DEFAULT_MIN_WEIGHT,
        }
    }
}

/// The default Fresnel pruning threshold of [`TraceOptions::min_weight`].
pub const DEFAULT_MIN_WEIGHT: f32 = 1e-4;

/// How a path ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PathEnd {
    /// It left toward the environment.
    Environment,
    /// It met an opaque object (its index in [`TraceScene::objects`]).
    Opaque(usize),
    /// It needed more interactions than the depth bound allows.
    DepthLimit,
}

/// The result of tracing one camera ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathResult {
    /// Linear RGB radiance along the ray.
    pub color: glam::Vec3,
    /// The unit direction in which the reference-rule path (refract, or reflect only
    /// under total internal reflection — whatever `fresnel` is) finally travels: toward
    /// the environment, or its last direction when it ends otherwise. The camera ray
    /// itself when it meets nothing.
    pub final_direction: Vec3,
    /// Surface interactions along that path.
    pub interactions: u32,
    /// Of those, the refractions into glass: 1 for a path that enters one solid once
    /// and leaves it (internal reflections and all); more where it leaves and enters
    /// again (a thin wall, another part of the mesh, another object).
    pub entries: u32,
    /// The share of the light on the path that Fresnel reflection turns away from it at
    /// the glass interfaces after the first, `1 − Π (1 − R)` over those it refracts at:
    /// the light of the internal reflections, which a model that follows one
    /// refraction in and one out (and reflects only at the entry) puts nowhere.
    pub reflected_inside: f64,
    /// How that path ended.
    pub end: PathEnd,
}

/// The outcome of one interface on the reference-rule path.
struct Scatter {
    dir: Vec3,
    origin: Vec3,
    /// Colour filter picked up (a tint on entering glass).
    filter: glam::Vec3,
}

/// Refraction (or total internal reflection) of `dir` at glass hit `hit`: the new
/// direction and the spawn origin, plus the Fresnel reflectance of the interface and
/// the reflected branch when the ray does refract.
struct Interface {
    /// Whether the ray meets the surface from outside the glass.
    entering: bool,
    refracted: Scatter,
    /// `Some((R, reflected))` when the ray refracts; `None` under TIR (`refracted` then
    /// holds the mirror direction).
    reflected: Option<(f64, Scatter)>,
}

fn interface(hit: &Intersection, dir: &Vec3, ior: f64, tint: [f32; 3]) -> Interface {
    let entering = hit.entering(dir);
    let (eta_from, eta_to) = if entering { (1.0, ior) } else { (ior, 1.0) };
    let n = &hit.shading_normal;
    let white = glam::Vec3::ONE;
    let scatter = |d: Vec3, filter: glam::Vec3| Scatter {
        origin: hit.spawn_origin(&d),
        dir: d,
        filter,
    };
    match snell::refract(dir, n, eta_from, eta_to) {
        Refraction::Refracted(t) => {
            let filter = if entering {
                glam::Vec3::from_array(tint)
            } else {
                white
            };
            let r = snell::fresnel_dielectric(dir.dot(n), eta_from, eta_to);
            Interface {
                entering,
                refracted: scatter(t, filter),
                reflected: Some((r, scatter(snell::reflect(dir, n), white))),
            }
        }
        Refraction::TotalInternalReflection(m) => Interface {
            entering,
            refracted: scatter(m, white),
            reflected: None,
        },
    }
}

fn to_glam(v: &Vec3) -> glam::Vec3 {
    glam::Vec3::new(v.x as f32, v.y as f32, v.z as f32)
}

/// Traces the ray from `origin` along `dir` (normalised here) through `scene`,
/// looking up `env` where light leaves. See [`TraceOptions`] for the two modes;
/// [`PathResult::final_direction`] always follows the reference rule.
///
/// A zero or non-finite `dir` or a non-finite `origin` returns black with that
/// direction and [`PathEnd::DepthLimit`], never a NaN colour.
pub fn trace(
    scene: &TraceScene,
    env: &Environment,
    origin: Vec3,
    dir: Vec3,
    options: &TraceOptions,
) -> PathResult {
    let len = dir.norm();
    if !(len.is_finite() && len > 0.0 && origin.iter().all(|c| c.is_finite())) {
        return PathResult {
            color: glam::Vec3::ZERO,
            final_direction: dir,
            interactions: 0,
            entries: 0,
            reflected_inside: 0.0,
            end: PathEnd::DepthLimit,
        };
    }
    let ray = Ray::new(origin, dir / len);
    traced_from(scene, env, ray, None, options)
}

/// [`trace`] for a ray whose first surface is known, as a z-buffer knows it: object
/// `object`, and for a mesh its triangle `triangle`. The traversal to that surface is
/// skipped; the rest of the path is [`trace`]'s. `None` when the exact test misses that
/// surface (at the z-buffer's edges), or `dir` or `origin` is not finite: the caller
/// then traces the ray whole.
pub fn trace_entered(
    scene: &TraceScene,
    env: &Environment,
    origin: Vec3,
    dir: Vec3,
    (object, triangle): (usize, u32),
    options: &TraceOptions,
) -> Option<PathResult> {
    let len = dir.norm();
    if !(len.is_finite() && len > 0.0 && origin.iter().all(|c| c.is_finite())) {
        return None;
    }
    let ray = Ray::new(origin, dir / len);
    let first = scene.intersect_known(&ray, object, triangle)?;
    Some(traced_from(scene, env, ray, Some(first), options))
}

/// The path of `ray`, its first hit `first` when known.
fn traced_from(
    scene: &TraceScene,
    env: &Environment,
    ray: Ray,
    first: Option<(Intersection, Material)>,
    options: &TraceOptions,
) -> PathResult {
    let path = reference_path(scene, env, ray, first, options.max_depth);
    if !options.fresnel {
        return path;
    }
    let color = fresnel_radiance(scene, env, ray, first, 0, 1.0, options);
    PathResult { color, ..path }
}

/// The reference-rule path: refract, or mirror-reflect under TIR, weight 1.
fn reference_path(
    scene: &TraceScene,
    env: &Environment,
    mut ray: Ray,
    mut first: Option<(Intersection, Material)>,
    max_depth: u32,
) -> PathResult {
    let mut throughput = glam::Vec3::ONE;
    let mut interactions = 0u32;
    let mut entries = 0u32;
    // The share of the path's light still on it past the first interface.
    let mut kept = 1.0f64;
    loop {
        let found = first.take().or_else(|| scene.intersect_material(&ray));
        let Some((hit, material)) = found else {
            return PathResult {
                color: throughput * env.sample(to_glam(&ray.dir)),
                final_direction: ray.dir,
                interactions,
                entries,
                reflected_inside: 1.0 - kept,
                end: PathEnd::Environment,
            };
        };
        let (ior, tint) = match material {
            Material::Glass { ior, tint } => (ior, tint),
            Material::Opaque(m) => {
                return PathResult {
                    color: throughput * scene.shade_opaque(&m, &hit, &ray.dir),
                    final_direction: ray.dir,
                    interactions: interactions + 1,
                    entries,
                    reflected_inside: 1.0 - kept,
                    end: PathEnd::Opaque(hit.object),
                };
            }
        };
        if interactions + 1 >= max_depth {
            return PathResult {
                color: glam::Vec3::ZERO,
                final_direction: ray.dir,
                interactions,
                entries,
                reflected_inside: 1.0 - kept,
                end: PathEnd::DepthLimit,
            };
        }
        interactions += 1;
        let split = interface(&hit, &ray.dir, ior, tint);
        if let Some((r, _)) = &split.reflected {
            entries += u32::from(split.entering);
            if interactions > 1 {
                kept *= 1.0 - r;
            }
        }
        let next = split.refracted;
        throughput *= next.filter;
        ray = Ray::new(next.origin, next.dir);
    }
}

/// Radiance with Fresnel splitting: `weight` is the path weight so far (for pruning),
/// `interactions` the surface interactions already made, `first` the ray's first hit
/// when known.
fn fresnel_radiance(
    scene: &TraceScene,
    env: &Environment,
    ray: Ray,
    first: Option<(Intersection, Material)>,
    interactions: u32,
    weight: f32,
    options: &TraceOptions,
) -> glam::Vec3 {
    let Some((hit, material)) = first.or_else(|| scene.intersect_material(&ray)) else {
        return env.sample(to_glam(&ray.dir));
    };
    let (ior, tint) = match material {
        Material::Glass { ior, tint } => (ior, tint),
        Material::Opaque(m) => return scene.shade_opaque(&m, &hit, &ray.dir),
    };
    if interactions + 1 >= options.max_depth {
        return glam::Vec3::ZERO;
    }
    let next = interactions + 1;
    let split = interface(&hit, &ray.dir, ior, tint);
    let follow = |s: &Scatter, w: f32| {
        s.filter
            * fresnel_radiance(
                scene,
                env,
                Ray::new(s.origin, s.dir),
                None,
                next,
                w,
                options,
            )
    };
    match split.reflected {
        None => follow(&split.refracted, weight),
        Some((r, reflected)) => {
            let r = r as f32;
            let mut sum = glam::Vec3::ZERO;
            let wr = weight * r;
            if wr >= options.min_weight {
                sum += r * follow(&reflected, wr);
            }
            let wt = weight * (1.0 - r) * split.refracted.filter.max_element();
            if wt >= options.min_weight {
                sum += (1.0 - r) * follow(&split.refracted, wt);
            }
            sum
        }
    }
}

/// Settings of a traced frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderSettings {
    /// Samples per pixel on the stratified pattern of
    /// [`sample_offsets`] (a `k × k` grid of cell
    /// centres when `spp = k²`); the pixel's colour is their mean, a pixel-area average.
    pub spp: u32,
    /// How each ray is traced.
    pub trace: TraceOptions,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            spp: 16,
            trace: TraceOptions::default(),
        }
    }
}

/// A traced frame, row-major with row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct TracedImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Linear RGB, the mean of the pixel's samples.
    pub color: Vec<glam::Vec3>,
    /// The pixel-centre ray's [`PathResult::final_direction`].
    pub directions: Vec<Vec3>,
    /// The pixel-centre ray's [`PathResult::interactions`] (0: it met no object).
    pub interactions: Vec<u32>,
    /// The samples (of `spp` a pixel) whose camera ray met glass first.
    pub glass_samples: u64,
}

/// Edge of the square tiles the frame is split into for the worker threads.
const TILE: u32 = 16;

/// Renders a frame: every tile in parallel (rayon), the rays of a tile issued in
/// scanline order (coherent rays traverse a BVH about twice as fast), each pixel
/// independent of the schedule, so the frame is the same on any number of threads.
pub fn render(
    scene: &TraceScene,
    env: &Environment,
    camera: &Camera,
    settings: &RenderSettings,
) -> TracedImage {
    render_with_progress(scene, env, camera, settings, &|_| {})
}

/// [`render`], calling `progress(pixels)` as each tile of `pixels` pixels completes
/// (from the worker threads, in no particular order).
pub fn render_with_progress(
    scene: &TraceScene,
    env: &Environment,
    camera: &Camera,
    settings: &RenderSettings,
    progress: &(dyn Fn(u64) + Sync),
) -> TracedImage {
    render_until(scene, env, camera, settings, progress, &|| false)
}

/// [`render_with_progress`] that leaves the remaining pixels black once `stop` returns
/// `true` (asked before each pixel): the caller, who decides when to stop, knows the
/// image is then incomplete.
pub fn render_until(
    scene: &TraceScene,
    env: &Environment,
    camera: &Camera,
    settings: &RenderSettings,
    progress: &(dyn Fn(u64) + Sync),
    stop: &(dyn Fn() -> bool + Sync),
) -> TracedImage {
    use rayon::prelude::*;
    let (w, h) = (camera.width, camera.height);
    let offsets = sample_offsets(settings.spp.max(1));
    let tiles_x = w.div_ceil(TILE);
    let tiles_y = h.div_ceil(TILE);
    let tiles: Vec<Vec<(glam::Vec3, PathResult, u32)>> = (0..tiles_x * tiles_y)
        .into_par_iter()
        .map(|tile| {
            let (x0, y0) = ((tile % tiles_x) * TILE, (tile / tiles_x) * TILE);
            let (x1, y1) = ((x0 + TILE).min(w), (y0 + TILE).min(h));
            let mut out = Vec::with_capacity(((x1 - x0) * (y1 - y0)) as usize);
            'tile: for y in y0..y1 {
                for x in x0..x1 {
                    if stop() {
                        break 'tile;
                    }
                    out.push(render_pixel(scene, env, camera, settings, &offsets, x, y));
                }
            }
            progress(out.len() as u64);
            out
        })
        .collect();
    let n = (w as usize) * (h as usize);
    let mut image = TracedImage {
        width: w,
        height: h,
        color: vec![glam::Vec3::ZERO; n],
        directions: vec![Vec3::zeros(); n],
        interactions: vec![0; n],
        glass_samples: 0,
    };
    for (tile, pixels) in tiles.into_iter().enumerate() {
        let tile = tile as u32;
        let (x0, y0) = ((tile % tiles_x) * TILE, (tile / tiles_x) * TILE);
        let x1 = (x0 + TILE).min(w);
        let tw = x1 - x0;
        for (k, (color, centre, glass)) in pixels.into_iter().enumerate() {
            let k = k as u32;
            image.glass_samples += u64::from(glass);
            let i = ((y0 + k / tw) * w + x0 + k % tw) as usize;
            image.color[i] = color;
            image.directions[i] = centre.final_direction;
            image.interactions[i] = centre.interactions;
        }
    }
    image
}

/// One pixel: the mean colour of its samples, the pixel-centre ray's path, and how many
/// of its samples met glass first.
fn render_pixel(
    scene: &TraceScene,
    env: &Environment,
    camera: &Camera,
    settings: &RenderSettings,
    offsets: &[(f64, f64)],
    x: u32,
    y: u32,
) -> (glam::Vec3, PathResult, u32) {
    let (fw, fh) = (f64::from(camera.width), f64::from(camera.height));
    let ray_at =
        |ox: f64, oy: f64| camera.direction((f64::from(x) + ox) / fw, (f64::from(y) + oy) / fh);
    let mut sum = glam::Vec3::ZERO;
    let mut glass = 0u32;
    let mut centre = None;
    for &(ox, oy) in offsets {
        let r = trace(scene, env, camera.origin, ray_at(ox, oy), &settings.trace);
        sum += r.color;
        // Glass first: an interaction that is not one opaque hit.
        let opaque_first = r.interactions == 1 && matches!(r.end, PathEnd::Opaque(_));
        glass += u32::from(r.interactions > 0 && !opaque_first);
        // Without Fresnel a centre sample already is the reference-rule path.
        if !settings.trace.fresnel && (ox, oy) == (0.5, 0.5) {
            centre = Some(r);
        }
    }
    let centre = centre.unwrap_or_else(|| {
        let options = TraceOptions {
            fresnel: false,
            ..settings.trace
        };
        trace(scene, env, camera.origin, ray_at(0.5, 0.5), &options)
    });
    (sum / offsets.len().max(1) as f32, centre, glass)
}
