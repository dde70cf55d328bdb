//! Preparation: the per-scene work a frame reuses, stage by stage ([`Prepared::new`]):
//! the background map, each object's tessellation, lens domains and closure (built
//! concurrently), the z-buffer's geometry, the objects' own `scene` maps and the
//! environments pre-inverted for `--via-reflection`.

use std::sync::Arc;

use super::camera::Camera;
use super::models::{self, BallLens, Domain, FixedLens, to_v3};
use super::raster::{self, Geometry};
use super::scene::{self, EnvironmentSpec, Material, RefractionModel, Scene, Shape};
use super::shade::Lighting;
use super::{
    Prepared, PreparedObject, RayGen, RenderOptions, cubecam, normals_everywhere, raytrace,
};
use crate::decompose::{self, Budget, refract::DomainLenses, sheet::Sheets};
use crate::envmap::{self, Environment};
use crate::error::{Error, Result};
use crate::fit::{self, FitConfig};
use crate::interrupt::Interrupt;
use crate::math::{Mat3, Vec3};
use crate::mesh::{self, Mesh, NormalOptions};

impl Prepared {
    /// Tessellates, fits and builds the environment maps of `scene`.
    ///
    /// Errors: a mesh that cannot be fitted under a lens model, an environment image that
    /// does not decode, `via_reflection` with a model that has no lens.
    pub fn new(scene: &Scene, options: &RenderOptions) -> Result<Prepared> {
        let stop = options.interrupt();
        stop.check()?;
        let settings = scene.settings();
        let model = settings.refraction;
        check_via_reflection(model, options.via_reflection)?;
        let camera = Camera::new(scene.camera());
        let background = Background::of(scene.environment());
        let lighting = Lighting::new(&settings.lights, settings.ambient);
        // The ground truth traces the scene itself (its own BVH, the background map
        // directly): no z-buffer geometry, closures or `scene` maps are built for it; nor
        // under `auto` when it would trace every glass object whatever it probed.
        let auto = model == RefractionModel::Auto;
        let whole_trace = auto && {
            let glass = scene.objects().iter().filter(|o| o.is_translucent());
            glass.clone().count() > 0
                && glass
                    .clone()
                    .all(|o| super::auto::surely_traced(&o.material, settings.fresnel))
        };
        let traced = model == RefractionModel::RayTraced || whole_trace;
        let build_for = if traced {
            RefractionModel::RayTraced
        } else {
            model
        };
        let built = build_in_parallel(scene, &camera, options, &background, build_for);
        stop.check()?;
        let environment = Arc::new(built.environment?);
        let Assembled {
            geometry,
            mut objects,
            mesh_normals,
            assignments,
            first_triangle,
        } = assemble(scene, built.objects, built.closures, traced)?;
        let near = near_plane(&camera, geometry.bounds());
        let trace = if traced || auto {
            Some(raytrace::TraceScene::with_normals(scene, mesh_normals)?)
        } else {
            None
        };
        stop.check()?;
        let plan = match (&trace, auto) {
            _ if whole_trace => {
                let materials: Vec<&Material> =
                    scene.objects().iter().map(|o| &o.material).collect();
                let budget = settings
                    .max_error_deg
                    .unwrap_or_else(|| super::auto::pixel_angle_deg(&camera));
                let default = settings.max_error_deg.is_none();
                Some(Arc::new(super::auto::traced_plan(
                    &materials, budget, default,
                )))
            }
            (Some(trace), true) => {
                let builders: Vec<_> = (0..objects.len())
                    .map(|i| sheets_builder(scene, i, &camera, &stop))
                    .collect();
                let seen: Vec<super::auto::PlanObject<'_>> = objects
                    .iter()
                    .zip(&assignments)
                    .zip(&builders)
                    .map(|((o, a), b)| super::auto::PlanObject {
                        material: &o.material,
                        center: o.center,
                        domains: &o.domains,
                        assignment: a,
                        sheets: b
                            .as_ref()
                            .map(|b| b as &(dyn Fn() -> Result<Domain> + Sync)),
                    })
                    .collect();
                let (plan, replaced) = super::auto::plan(&super::auto::PlanInput {
                    camera: &camera,
                    trace,
                    environment: &environment,
                    objects: &seen,
                    max_depth: settings.max_depth,
                    fresnel: settings.fresnel,
                    budget_deg: settings.max_error_deg,
                    stop: &stop,
                })?;
                drop(seen);
                for (i, sheets) in replaced {
                    if let Some(o) = objects.get_mut(i) {
                        o.domains = vec![sheets];
                    }
                }
                Some(Arc::new(plan))
            }
            _ => None,
        };
        // Each glass object's `scene` map, where a model looks it up: not for the ground
        // truth, nor for an object `auto` traces throughout.
        if let Some(res) = background.scene_resolution.filter(|_| !traced) {
            let materials: Vec<Material> = objects.iter().map(|o| o.material).collect();
            let cube = cubecam::CubeScene {
                geometry: &geometry,
                materials: &materials,
                lighting: &lighting,
                background: &environment,
                near,
            };
            let looked_up = |i: usize| plan.as_ref().is_none_or(|p| p.models_any(i));
            attach_scene_maps(&mut objects, &cube, res, looked_up, &stop)?;
        }
        if options.via_reflection {
            invert_environments(&mut objects, &environment, &camera, &stop)?;
        }
        stop.check()?;

        Ok(Prepared {
            ray: RayGen::new(&camera),
            camera,
            model,
            fresnel: settings.fresnel,
            prefilter: settings.prefilter && !traced,
            spp: settings.spp,
            max_depth: settings.max_depth,
            geometry,
            objects,
            environment,
            lighting,
            near,
            trace,
            auto: plan,
            whole_trace,
            first_triangle,
        })
    }
}

/// `Err` when `via_reflection` is asked of a model that has no lens to mirror.
fn check_via_reflection(model: RefractionModel, via_reflection: bool) -> Result<()> {
    if via_reflection
        && !matches!(
            model,
            RefractionModel::ParaxialLens | RefractionModel::ExactLens
        )
    {
        return Err(Error::invalid(
            "via_reflection",
            format!("applies to paraxial-lens and exact-lens, not {model}"),
        ));
    }
    Ok(())
}

/// The map a scene's rays reach past every object, and the face resolution of the
/// objects' own maps when the scene asks for a `scene` environment.
struct Background<'a> {
    spec: &'a EnvironmentSpec,
    /// The field an error in `spec` is reported under.
    field: &'static str,
    scene_resolution: Option<u32>,
}

impl Background<'_> {
    fn of(environment: &EnvironmentSpec) -> Background<'_> {
        match environment {
            EnvironmentSpec::Scene {
                resolution,
                background,
            } => Background {
                spec: background.as_ref(),
                field: "environment.background",
                scene_resolution: Some(*resolution),
            },
            other => Background {
                spec: other,
                field: "environment",
                scene_resolution: None,
            },
        }
    }
}

/// The independent per-scene work, each part as it came out (the first error is
/// reported in object order by [`assemble`]).
struct Built {
    /// Per object, its closure for the z-buffer (none under `ray-traced`).
    closures: Vec<Option<raster::Closure>>,
    environment: Result<Environment>,
    /// Per object, its tessellation and lens domains.
    objects: Vec<Result<ObjectParts>>,
}

/// The environment, and per object its tessellation, lens fit and closure (for the
/// z-buffer), as `model` needs them, are independent: built all at once on the pool. The closures (a serial edge
/// census per mesh) start first, so that the environment and the fits, which split their
/// own work, fill the other core around them.
fn build_in_parallel(
    scene: &Scene,
    camera: &Camera,
    options: &RenderOptions,
    background: &Background<'_>,
    model: RefractionModel,
) -> Built {
    use rayon::prelude::*;
    let settings = scene.settings();
    let traced = model == RefractionModel::RayTraced;
    let (closures, (environment, objects)) = rayon::join(
        || {
            scene
                .objects()
                .par_iter()
                .map(|obj| (!traced).then(|| closure_of(&obj.shape)))
                .collect::<Vec<_>>()
        },
        || {
            rayon::join(
                || build_background(background, camera),
                || {
                    scene
                        .objects()
                        .par_iter()
                        .enumerate()
                        .map(|(i, obj)| {
                            let deferred = deferred_normals(obj, model, settings.fresnel).is_some();
                            prepare_object(i, obj, camera, options, model, deferred)
                        })
                        .collect::<Vec<_>>()
                },
            )
        },
    );
    Built {
        closures,
        environment,
        objects,
    }
}

/// The background map, with the faces the camera looks at built here, beside the fits,
/// rather than by the frame's first tiles while the others wait.
fn build_background(background: &Background<'_>, camera: &Camera) -> Result<Environment> {
    let env = build_environment(background.spec).map_err(|e| Error::SceneResource {
        field: background.field.into(),
        source: Box::new(e),
    })?;
    const FILM: u32 = 8;
    let film = (0..=FILM).flat_map(|j| (0..=FILM).map(move |i| (i, j)));
    env.prepare_toward(film.map(|(i, j)| {
        let (u, v) = (
            f64::from(i) / f64::from(FILM),
            f64::from(j) / f64::from(FILM),
        );
        models::to_v3(&camera.direction(u, v))
    }));
    Ok(env)
}

/// One object's per-scene work but its closure.
struct ObjectParts {
    tessellation: Tessellation,
    /// Its lens domains by id.
    domains: Vec<Domain>,
    /// For a mesh split into lens domains the z-buffer tells apart (`auto`'s separate
    /// solids), the domain of each triangle; empty otherwise.
    assignment: Vec<u32>,
}

/// The objects put together: the z-buffer's geometry, the prepared objects and, when
/// the ground truth traces the scene (`ray-traced`, `auto`), the meshes' shading normals.
struct Assembled {
    geometry: Geometry,
    objects: Vec<PreparedObject>,
    /// The ground truth shades meshes with the same normals: kept for it, not redone.
    mesh_normals: Vec<Option<Vec<[Vec3; 3]>>>,
    /// Per object, [`ObjectParts::assignment`].
    assignments: Vec<Vec<u32>>,
    /// Per object, its first triangle in the geometry.
    first_triangle: Vec<u32>,
}

/// Adds each object's tessellation to the geometry (or keeps its normals for the ground
/// truth) in object order, so the first bad object is the one reported.
fn assemble(
    scene: &Scene,
    prepared: Vec<Result<ObjectParts>>,
    closures: Vec<Option<raster::Closure>>,
    traced: bool,
) -> Result<Assembled> {
    let settings = scene.settings();
    let rasterized = !traced;
    let keep_normals = traced || settings.refraction == RefractionModel::Auto;
    let n = scene.objects().len();
    let mut geometry = Geometry::new();
    let mut objects = Vec::with_capacity(n);
    let mut mesh_normals = Vec::with_capacity(if keep_normals { n } else { 0 });
    let mut assignments = Vec::with_capacity(n);
    let mut first_triangle = Vec::with_capacity(n);
    for (i, ((obj, prepared), closure)) in scene
        .objects()
        .iter()
        .zip(prepared)
        .zip(closures)
        .enumerate()
    {
        let ObjectParts {
            tessellation,
            domains,
            assignment,
        } = prepared?;
        let id = u32::try_from(i).map_err(|_| Error::invalid("objects", "too many"))?;
        let (positions, triangles, normals) = tessellation;
        first_triangle.push(
            u32::try_from(geometry.triangle_count())
                .map_err(|_| Error::invalid("objects", "too many triangles"))?,
        );
        if rasterized {
            match (
                deferred_normals(obj, settings.refraction, settings.fresnel),
                &obj.shape,
            ) {
                (Some(opts), Shape::Mesh(ms)) => {
                    let m = &ms.mesh;
                    geometry.add_deferred(m.positions(), m.triangles(), &opts, id, &[])?;
                }
                _ => geometry.add(&positions, &triangles, &normals, id, &assignment)?,
            }
            if let Some(closure) = closure {
                geometry.set_closure(id, closure);
            }
        }
        if keep_normals {
            mesh_normals.push(matches!(obj.shape, Shape::Mesh(_)).then_some(normals));
        }
        assignments.push(assignment);
        objects.push(PreparedObject {
            material: obj.material,
            center: obj.center(),
            domains,
            env: None,
            inverted: Vec::new(),
        });
    }
    Ok(Assembled {
        geometry,
        objects,
        mesh_normals,
        assignments,
        first_triangle,
    })
}

/// Gives each glass object for which `looked_up(index)` holds its own `scene` map: six
/// views of `cube` from its centre without it, `res` texels a face.
fn attach_scene_maps(
    objects: &mut [PreparedObject],
    cube: &cubecam::CubeScene<'_>,
    res: u32,
    looked_up: impl Fn(usize) -> bool,
    stop: &Interrupt,
) -> Result<()> {
    let maps: Vec<Option<Arc<Environment>>> = objects
        .iter()
        .enumerate()
        .map(|(i, o)| match o.material {
            Material::Glass(_) if looked_up(i) => {
                cubecam::scene_cube_map(cube, o.center, i as u32, res, stop)
                    .map(|m| Some(Arc::new(Environment::Cube(m))))
            }
            Material::Glass(_) | Material::Opaque(_) => Ok(None),
        })
        .collect::<Result<_>>()?;
    for (o, m) in objects.iter_mut().zip(maps) {
        o.env = m;
    }
    Ok(())
}

/// Gives each lens domain its environment pre-inverted about the domain's mirror plane
/// (`--via-reflection`): the object's own map, else `environment`.
fn invert_environments(
    objects: &mut [PreparedObject],
    environment: &Arc<Environment>,
    camera: &Camera,
    stop: &Interrupt,
) -> Result<()> {
    for o in objects {
        let base = o.env.clone().unwrap_or_else(|| environment.clone());
        let mut inverted = Vec::with_capacity(o.domains.len());
        // A ball's lens turns with the ray, and a split mesh's rays cross planes that
        // differ ray by ray: one plane for all of them, facing the camera through the
        // centre.
        let facing = |centre: Vec3| {
            let v = centre - camera.origin;
            if v.norm() > 0.0 {
                v.normalize()
            } else {
                Vec3::z()
            }
        };
        for d in &o.domains {
            stop.check()?;
            let u = match d {
                Domain::Fixed(l) => l.lens.axis(),
                Domain::Ball(b) => facing(b.center),
                Domain::Split(_) | Domain::Sheets(_) => facing(o.center),
            };
            let inv = base.inverted(to_v3(&u))?;
            inverted.push((u, Arc::new(inv)));
        }
        o.inverted = inverted;
    }
    Ok(())
}

/// The normal options of a mesh object whose computed shading normals a frame needs at
/// few samples or none, so that they are computed on first use
/// ([`Geometry::add_deferred`]): glass under a lens model that needs a normal only to
/// mirror a ray that cannot leave, on a mesh without normals of its own (which cost
/// nothing to take). `None` for every other object.
fn deferred_normals(
    obj: &scene::Object,
    model: RefractionModel,
    fresnel: bool,
) -> Option<NormalOptions> {
    let lens_model = matches!(
        model,
        RefractionModel::ParaxialLens | RefractionModel::ExactLens
    );
    match (&obj.material, &obj.shape) {
        (Material::Glass(g), Shape::Mesh(ms))
            if lens_model
                && !normals_everywhere(model, fresnel, g)
                && ms.mesh.normals().is_none()
                && ms.mesh.corner_normals().is_none()
                && matches!(
                    ms.normals,
                    mesh::NormalMode::Auto | mesh::NormalMode::Smooth
                ) =>
        {
            Some(NormalOptions {
                mode: ms.normals,
                ..NormalOptions::default()
            })
        }
        _ => None,
    }
}

/// One object's per-scene work but its closure: its tessellation (none for a mesh whose
/// normals are deferred: it goes into the geometry as it is) and its lens domains (under
/// the lens models), the two concurrently.
fn prepare_object(
    i: usize,
    obj: &scene::Object,
    camera: &Camera,
    options: &RenderOptions,
    model: RefractionModel,
    deferred: bool,
) -> Result<ObjectParts> {
    let needs_lens = matches!(
        model,
        RefractionModel::ParaxialLens | RefractionModel::ExactLens | RefractionModel::Auto
    );
    let field = |what: &str| format!("objects[{i}].{what}");
    let domains = || -> Result<(Vec<Domain>, Vec<u32>)> {
        let (Material::Glass(g), true) = (&obj.material, needs_lens) else {
            return Ok((Vec::new(), Vec::new()));
        };
        Ok(match &obj.shape {
            Shape::Sphere(s) => (vec![Domain::Ball(BallLens::new(s, g.ior))], Vec::new()),
            Shape::Lens(l) => (
                vec![Domain::Fixed(FixedLens::from_shape(l, g.ior))],
                Vec::new(),
            ),
            Shape::Mesh(m) => {
                let wrap = |e: Error| Error::SceneResource {
                    field: field("shape.mesh"),
                    source: Box::new(e),
                };
                mesh_domains(m, g.ior, obj.center(), camera, options, model).map_err(wrap)?
            }
        })
    };
    let (tess, domains) = rayon::join(
        || {
            if deferred {
                return Ok((Vec::new(), Vec::new(), Vec::new()));
            }
            tessellate(&obj.shape, options.tessellation).map_err(|e| Error::SceneResource {
                field: field("shape"),
                source: Box::new(e),
            })
        },
        domains,
    );
    let (domains, assignment) = domains?;
    Ok(ObjectParts {
        tessellation: tess?,
        domains,
        assignment,
    })
}

/// A glass mesh's lens domains under a lens model or `auto`, and (for `auto`) the domain
/// of each of its triangles.
fn mesh_domains(
    m: &scene::MeshShape,
    ior: f64,
    center: Vec3,
    camera: &Camera,
    options: &RenderOptions,
    model: RefractionModel,
) -> Result<(Vec<Domain>, Vec<u32>)> {
    let stop = options.interrupt();
    let cfg = facing_config(ior, center, camera)?;
    match (model, &m.domains) {
        (RefractionModel::Auto, Some(budget)) => {
            // The scene's lens domains, each its own domain in the z-buffer: `auto`
            // chooses per domain.
            let d =
                decompose::decompose_seen(&m.mesh, budget, &cfg, &paraxial_seen(camera, &stop))?;
            let lenses = d
                .domains
                .iter()
                .map(|one| Domain::Fixed(FixedLens::new(one.fit.lens)))
                .collect();
            Ok((lenses, d.assignment))
        }
        (RefractionModel::ExactLens, _) => {
            Ok((vec![cap_sheets(m, ior, &cfg, camera, &stop)?], Vec::new()))
        }
        (RefractionModel::Auto, None) | (_, None) => {
            let fitted = fit::fit_lens(&m.mesh, &cfg)?;
            Ok((vec![Domain::Fixed(FixedLens::new(fitted.lens))], Vec::new()))
        }
        (_, Some(budget)) => {
            // Split for the paraxial model, as the camera sees the mesh.
            let d =
                decompose::decompose_seen(&m.mesh, budget, &cfg, &paraxial_seen(camera, &stop))?;
            let domain = match d.domains.as_slice() {
                [one] if one.kind == decompose::DomainKind::Lens => {
                    Domain::Fixed(FixedLens::new(one.fit.lens))
                }
                _ => Domain::Split(Arc::new(DomainLenses::with_footprints(&d, &m.mesh))),
            };
            Ok((vec![domain], Vec::new()))
        }
    }
}

/// The lens-domain search for the paraxial lenses, as the camera sees the mesh.
fn paraxial_seen<'a>(camera: &Camera, stop: &'a Interrupt) -> decompose::Seen<'a> {
    decompose::Seen {
        eye: Some(camera.origin),
        paraxial: true,
        stop: Some(stop),
        ..decompose::Seen::default()
    }
}

/// `exact-lens`'s way through a glass mesh: it enters at the z-buffer's point and leaves
/// through the cap sheets of its lens domains, one lens per separate solid unless the
/// scene sets a budget.
fn cap_sheets(
    m: &scene::MeshShape,
    ior: f64,
    cfg: &FitConfig,
    camera: &Camera,
    stop: &Interrupt,
) -> Result<Domain> {
    let budget = m.domains.unwrap_or_else(Budget::per_solid);
    let opts = NormalOptions {
        mode: m.normals,
        ..NormalOptions::default()
    };
    let normals = mesh::shading_normals(&m.mesh, &opts)?;
    let seen = decompose::Seen {
        eye: Some(camera.origin),
        facing: true,
        normals: Some(&normals),
        paraxial: false,
        stop: Some(stop),
        unjudged: true,
    };
    let d = decompose::decompose_seen(&m.mesh, &budget, cfg, &seen)?;
    let sheets = Sheets::new(&m.mesh, &d, &normals, ior);
    Ok(Domain::Sheets(Arc::new(sheets)))
}

/// `auto`'s way to build the cap sheets of object `i` when its probes ask for them
/// (a glass mesh without a budget of its own); `None` for any other object.
fn sheets_builder<'a>(
    scene: &'a Scene,
    i: usize,
    camera: &'a Camera,
    stop: &'a Interrupt,
) -> Option<impl Fn() -> Result<Domain> + Sync + 'a> {
    let obj = scene.objects().get(i)?;
    let (Shape::Mesh(m), Material::Glass(g)) = (&obj.shape, &obj.material) else {
        return None;
    };
    if m.domains.is_some() {
        return None;
    }
    let center = obj.center();
    Some(move || {
        cap_sheets(
            m,
            g.ior,
            &facing_config(g.ior, center, camera)?,
            camera,
            stop,
        )
    })
}

/// The fit of a glass mesh at index `ior`, its lenses facing the camera from `center`.
fn facing_config(ior: f64, center: Vec3, camera: &Camera) -> Result<FitConfig> {
    let incident = center - camera.origin;
    FitConfig::new(ior, Some(incident).filter(|v| v.norm() > 0.0))
}

/// Decodes or builds an environment (not `scene`, which [`Prepared::new`] renders).
pub fn build_environment(spec: &EnvironmentSpec) -> Result<Environment> {
    Ok(match spec {
        EnvironmentSpec::Grid { resolution } => {
            Environment::Cube(envmap::CubeMap::grid(*resolution as usize)?)
        }
        EnvironmentSpec::Cube { faces } => {
            let f: [&[u8]; 6] = [
                &faces[0], &faces[1], &faces[2], &faces[3], &faces[4], &faces[5],
            ];
            Environment::Cube(envmap::load_cube_images(f)?)
        }
        EnvironmentSpec::Equirect { image } => {
            Environment::Equirect(envmap::load_equirect_image(image)?)
        }
        EnvironmentSpec::Scene { background, .. } => build_environment(background)?,
    })
}

/// Triangles of a shape with per-corner unit shading normals, in world coordinates.
type Tessellation = (Vec<Vec3>, Vec<[u32; 3]>, Vec<[Vec3; 3]>);

/// Tessellates a shape: spheres and lenses through [`mesh::r#gen`] with their analytic
/// normals, meshes as they are with [`mesh::shading_normals`]. The scene's limits have
/// bounded its triangles, all shapes together ([`scene::SceneLimits::max_triangles`]),
/// so a shape is not held to [`mesh::r#gen::MAX_TRIANGLES`] as well.
pub(crate) fn tessellate(shape: &Shape, (rings, segments): (u32, u32)) -> Result<Tessellation> {
    match shape {
        Shape::Sphere(s) => {
            let m = mesh::r#gen::sphere_within(s.radius, rings.max(2), segments.max(3), u64::MAX)?;
            let positions: Vec<Vec3> = m.positions().iter().map(|p| p + s.center).collect();
            let normals = m
                .triangles()
                .iter()
                .map(|t| t.map(|i| m.positions()[i as usize] / s.radius))
                .collect();
            Ok((positions, m.triangles().to_vec(), normals))
        }
        Shape::Lens(l) => {
            let spec = mesh::r#gen::LensSpec {
                rho1: l.rho1,
                rho2: l.rho2,
                thickness: l.thickness,
                aperture: l.aperture,
            };
            let m = mesh::r#gen::lens_within(&spec, rings.max(1), segments.max(3), u64::MAX)?;
            let to_world: Mat3 = models::frame_rows(&l.axis).transpose();
            let normals = lens_normals(&m, l.rho1, l.rho2, l.thickness, l.aperture)
                .into_iter()
                .map(|c| c.map(|n| to_world * n))
                .collect();
            let positions = m
                .positions()
                .iter()
                .map(|p| to_world * p + l.center)
                .collect();
            Ok((positions, m.triangles().to_vec(), normals))
        }
        Shape::Mesh(ms) => {
            let opts = NormalOptions {
                mode: ms.normals,
                ..NormalOptions::default()
            };
            let normals = mesh::shading_normals(&ms.mesh, &opts)?;
            Ok((
                ms.mesh.positions().to_vec(),
                ms.mesh.triangles().to_vec(),
                normals,
            ))
        }
    }
}

/// Analytic outward normals of a tessellated `lens` solid in its own frame (axis `+z`,
/// vertices at `∓thickness/2`): rim triangles (all corners on the cylinder) get the
/// cylinder's normal, the others their cap's sphere normal `±ρ(p − c)`, regular as
/// `ρ → 0`. Which cap a triangle belongs to follows from its winding (outward normals:
/// cap 1 faces `−z`, cap 2 `+z`).
fn lens_normals(m: &Mesh, rho1: f64, rho2: f64, t: f64, a: f64) -> Vec<[Vec3; 3]> {
    let v1 = -0.5 * t;
    let v2 = 0.5 * t;
    let cap = |p: &Vec3, rho: f64, vz: f64, sign: f64| {
        // ρ(p − c) with c = (0, 0, vz + 1/ρ): (ρx, ρy, ρ(z − vz) − 1), unit on the sphere.
        let n = Vec3::new(rho * p.x, rho * p.y, rho * (p.z - vz) - 1.0) * sign;
        n.try_normalize(0.0).unwrap_or(Vec3::z() * -sign)
    };
    m.triangles()
        .iter()
        .map(|tri| {
            let c = tri.map(|i| m.positions()[i as usize]);
            let on_rim = c
                .iter()
                .all(|p| ((p.x * p.x + p.y * p.y).sqrt() - a).abs() <= 1e-9 * a.max(t));
            let face = (c[1] - c[0]).cross(&(c[2] - c[0]));
            if on_rim && face.z.abs() < 0.5 * face.norm() {
                c.map(|p| {
                    Vec3::new(p.x, p.y, 0.0)
                        .try_normalize(0.0)
                        .unwrap_or_else(Vec3::x)
                })
            } else if face.z < 0.0 {
                c.map(|p| cap(&p, rho1, v1, 1.0))
            } else {
                c.map(|p| cap(&p, rho2, v2, -1.0))
            }
        })
        .collect()
}

/// Whether a shape's tessellation bounds a solid: generated spheres and lenses are closed
/// and wound outward; a mesh is closed when it is watertight and consistently oriented,
/// outward when its signed volume is positive.
fn closure_of(shape: &Shape) -> raster::Closure {
    match shape {
        Shape::Sphere(_) | Shape::Lens(_) => raster::Closure::Outward,
        Shape::Mesh(m) => {
            let stats = m.mesh.stats();
            if !(stats.watertight && stats.oriented) {
                return raster::Closure::Open;
            }
            let p = m.mesh.positions();
            let c = (stats.min + stats.max) * 0.5;
            let volume: f64 = m
                .mesh
                .triangles()
                .iter()
                .map(|t| {
                    let [a, b, d] = t.map(|i| p[i as usize] - c);
                    a.dot(&b.cross(&d))
                })
                .sum();
            if volume > 0.0 {
                raster::Closure::Outward
            } else if volume < 0.0 {
                raster::Closure::Inward
            } else {
                raster::Closure::Open
            }
        }
    }
}

/// The near plane: 1e-5 of the farthest extent of the scene from the camera, so clipped
/// vertices stay within ~1e5 film widths and f64 edge functions keep ~10 digits at any
/// scene scale.
/// `bounds` is the box of the scene's triangles (`None`: no triangle).
fn near_plane(camera: &Camera, bounds: Option<(Vec3, Vec3)>) -> f64 {
    let (c, r) = bounds.map_or((Vec3::zeros(), 1.0), |(lo, hi)| {
        ((lo + hi) * 0.5, 0.5 * (hi - lo).norm())
    });
    let far = (c - camera.origin).norm() + r;
    (far * 1e-5).max(f64::MIN_POSITIVE)
}
