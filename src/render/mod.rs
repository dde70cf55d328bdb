//! The renderer: one z-buffer pass over a validated [`scene::Scene`], refraction through
//! the translucent objects by any of the refraction models, environment lookups, and the
//! output encodings (sRGB PNG, `.npy` exit directions).
//!
//! Owns: the frame entry [`render`] (and [`Prepared`], the per-scene work a frame reuses:
//! tessellation, shading normals, lens fits, environment maps), [`RenderOptions`] and the
//! output [`Frame`]; the parts live in [`scene`] (scene JSON → validated `Scene`),
//! [`camera`], [`raster`], [`shade`], [`models`] and [`cubecam`]. The ground truth lives
//! in [`raytrace`], the scoring against reference renders in [`score`], the `.npy` format
//! in [`npy`].
//!
//! A frame: every object is tessellated into one [`raster::Geometry`] (spheres and lenses
//! with their analytic normals, meshes with [`crate::mesh::shading_normals`], computed on
//! first use for a glass mesh under the lens models, which need a normal only to mirror
//! a ray that cannot leave); the
//! rasterizer yields the nearest surface per sample; opaque surfaces are Phong-shaded,
//! glass ones ask the refraction model for the exit direction through the fragment's lens
//! domain and look it up in the environment (the object's own `scene` map when the scene
//! asks for one), combined by eq. 9 ([`shade::glass`]). The rasterizer hands over a tile
//! at a time: its samples are refracted first, then looked up, each filtered over its
//! footprint (the spread of the looked-up directions to its neighbours picks the map's
//! mip level) unless the scene says `"prefilter": false`. `ray-traced` traces every sample
//! through [`raytrace`] instead. Colour is linear `f32` RGB until [`Frame::png`] encodes
//! sRGB.
//!
//! Contact points: the CLI and the HTTP server parse a scene and call [`render`]; the
//! ground-truth tracer reads [`scene::Scene::objects`].

pub mod camera;
pub mod cubecam;
pub mod demo;
pub mod models;
pub mod npy;
pub mod preview;
pub mod raster;
pub mod raytrace;
pub mod scene;
pub mod score;
pub mod shade;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use glam::Vec3 as V3;

use crate::decompose::{self, Budget, refract::DomainLenses, sheet::Sheets};
use crate::envmap::{self, Environment};
use crate::error::{Error, Result};
use crate::fit::{self, FitConfig};
use crate::interrupt::Interrupt;
use crate::math::{Mat3, Vec3};
use crate::mesh::{self, Mesh, NormalOptions};
use crate::optics::mirror::{PlacedLens, mirror, procedure1};
use crate::optics::snell::fresnel_dielectric;
use crate::optics::trace::{Model, Status, TraceOptions};
use camera::{Camera, sample_offsets};
use models::{BallLens, Domain, ExitStatus, FixedLens, FrameDomain, Incidence, to_f64, to_v3};
use raster::{Fragment, Geometry, RasterOptions};
use scene::{EnvironmentSpec, Material, RefractionModel, Scene, Shape};
use shade::Lighting;

/// A progress callback: `(units done, units in all)` (pixel rows, or pixels for
/// `ray-traced`).
pub type Progress = Arc<dyn Fn(u64, u64) + Send + Sync>;

/// How to render a frame (what the scene does not say).
#[derive(Clone)]
pub struct RenderOptions {
    /// Also return the per-pixel exit directions of the pixel-centre rays.
    pub directions: bool,
    /// Refract the paper's Sec. 6 way: compute the reflection-style direction by
    /// Procedure 1 and look it up in the environment pre-inverted about each lens's
    /// plane (`paraxial-lens` and `exact-lens` only).
    pub via_reflection: bool,
    /// Rings and segments for tessellating analytic spheres and lenses.
    pub tessellation: (u32, u32),
    /// Tile edge of the rasterizer, in pixels.
    pub tile: u32,
    /// Called as the frame progresses.
    pub progress: Option<Progress>,
    /// Stop with [`Error::Interrupted`] once this instant has passed.
    pub deadline: Option<Instant>,
    /// Stop with [`Error::Interrupted`] once this flag is set (e.g. the client went away).
    pub cancel: Option<Arc<AtomicBool>>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            directions: false,
            via_reflection: false,
            tessellation: DEFAULT_TESSELLATION,
            tile: 32,
            progress: None,
            deadline: None,
            cancel: None,
        }
    }
}

impl RenderOptions {
    /// The deadline and cancel flag as one [`Interrupt`], for the stages that check them.
    pub fn interrupt(&self) -> Interrupt {
        Interrupt::new(self.deadline, self.cancel.clone())
    }
}

impl std::fmt::Debug for RenderOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RenderOptions")
            .field("directions", &self.directions)
            .field("via_reflection", &self.via_reflection)
            .field("tessellation", &self.tessellation)
            .field("tile", &self.tile)
            .field("progress", &self.progress.is_some())
            .field("deadline", &self.deadline)
            .field("cancel", &self.cancel)
            .finish()
    }
}

/// The rings and segments [`RenderOptions::default`] tessellates spheres and lenses
/// with, which [`scene::SceneLimits`] counts against its triangle limit.
pub const DEFAULT_TESSELLATION: (u32, u32) = (48, 128);

/// A rendered frame: linear RGB and, on request, exit directions, row-major from the top
/// row.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Linear RGB per pixel (the mean over its samples).
    pub color: Vec<[f32; 3]>,
    /// Unit world direction in which each pixel-centre ray finally leaves toward the
    /// environment (the camera ray where no translucent object is hit).
    pub directions: Option<Vec<[f32; 3]>>,
}

impl Frame {
    /// 8-bit sRGB, interleaved RGB (the exact piecewise curve, values clamped to [0, 1]).
    pub fn srgb8(&self) -> Vec<u8> {
        use rayon::prelude::*;
        let mut out = vec![0u8; 3 * self.color.len()];
        out.par_chunks_mut(3 * 4096)
            .zip(self.color.par_chunks(4096))
            .for_each(|(bytes, colors)| {
                for (b, c) in bytes.chunks_exact_mut(3).zip(colors) {
                    b.copy_from_slice(&envmap::color::encode_rgb8(V3::from_array(*c)));
                }
            });
        out
    }

    /// The frame as an sRGB 8-bit PNG.
    pub fn png(&self) -> Result<Vec<u8>> {
        use image::ImageEncoder;
        let mut out = Vec::new();
        image::codecs::png::PngEncoder::new(&mut out)
            .write_image(
                &self.srgb8(),
                self.width,
                self.height,
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| Error::invalid("png", e.to_string()))?;
        Ok(out)
    }

    /// The exit directions as a float32 `H × W × 3` `.npy`, if they were rendered.
    pub fn directions_npy(&self) -> Option<Result<Vec<u8>>> {
        self.directions.as_ref().map(|d| {
            let flat: Vec<f32> = d.iter().flatten().copied().collect();
            npy::write(&[self.height as usize, self.width as usize, 3], &flat)
        })
    }
}

/// Renders a frame of `scene`.
///
/// ```
/// use lensfit::render::{render, RenderOptions};
/// use lensfit::render::scene::{Scene, SceneLimits, RefuseFiles};
/// let json = br#"{ "camera": {"position": [0,0,5], "look_at": [0,0,0], "up": [0,1,0],
///                  "fov_y_deg": 30, "width": 16, "height": 16},
///   "environment": {"kind": "grid", "resolution": 32},
///   "objects": [ {"shape": {"sphere": {"center": [0,0,0], "radius": 1}},
///                 "material": {"glass": {"ior": 1.5}}} ],
///   "refraction": "paraxial-lens" }"#;
/// let scene = Scene::from_json(json, &SceneLimits::default(), &RefuseFiles).unwrap();
/// let frame = render(&scene, &RenderOptions { directions: true, ..Default::default() }).unwrap();
/// assert_eq!(frame.color.len(), 256);
/// assert!(frame.png().unwrap().starts_with(b"\x89PNG"));
/// ```
pub fn render(scene: &Scene, options: &RenderOptions) -> Result<Frame> {
    Prepared::new(scene, options)?.render(options)
}

/// The deadline and cancel flag of a frame, checked while it is shaded: once either
/// fires, the remaining samples are skipped and the frame ends in [`Error::Interrupted`].
struct Stop {
    interrupt: Interrupt,
    stopped: AtomicBool,
}

impl Stop {
    fn new(options: &RenderOptions) -> Stop {
        Stop {
            interrupt: options.interrupt(),
            stopped: AtomicBool::new(false),
        }
    }

    /// Whether to stop; reads the clock only when `probe` (the caller thins the probes out).
    fn now(&self, probe: bool) -> bool {
        if self.stopped.load(Ordering::Relaxed) {
            return true;
        }
        let fired = self.interrupt.cancelled() || (probe && self.interrupt.expired());
        if fired {
            self.stopped.store(true, Ordering::Relaxed);
        }
        fired
    }

    /// `Err` when the frame must stop now.
    fn check(&self) -> Result<()> {
        self.now(true);
        self.finish()
    }

    /// `Err` when samples were skipped.
    fn finish(&self) -> Result<()> {
        if self.stopped.load(Ordering::Relaxed) {
            let why = if self.interrupt.cancelled() {
                "the render was cancelled"
            } else {
                "the render passed its deadline"
            };
            return Err(Error::Interrupted(why));
        }
        Ok(())
    }
}

/// One object made ready for frames.
#[derive(Clone, Debug)]
struct PreparedObject {
    material: Material,
    center: Vec3,
    /// Lens domains by domain id (translucent objects under the lens models).
    domains: Vec<Domain>,
    /// The object's own `scene` environment, if the scene asks for one.
    env: Option<Arc<Environment>>,
    /// Per domain, the environment pre-inverted about the domain's mirror plane and the
    /// plane's unit normal (`--via-reflection`).
    inverted: Vec<(Vec3, Arc<Environment>)>,
}

/// Everything about a scene that does not change from frame to frame: the tessellated
/// geometry, shading normals, lens domains and environment maps.
pub struct Prepared {
    camera: Camera,
    ray: RayGen,
    model: RefractionModel,
    fresnel: bool,
    /// Look-ups filtered over each sample's footprint.
    prefilter: bool,
    spp: u32,
    max_depth: u32,
    geometry: Geometry,
    objects: Vec<PreparedObject>,
    environment: Arc<Environment>,
    lighting: Lighting,
    near: f64,
    trace: Option<raytrace::TraceScene>,
}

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
        if options.via_reflection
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
        let camera = Camera::new(scene.camera());
        let (bg_spec, scene_res) = match scene.environment() {
            EnvironmentSpec::Scene {
                resolution,
                background,
            } => (background.as_ref(), Some(*resolution)),
            other => (other, None),
        };
        let field = if scene_res.is_some() {
            "environment.background"
        } else {
            "environment"
        };
        let lighting = Lighting::new(&settings.lights, settings.ambient);
        // The ground truth traces the scene itself (its own BVH, the background map
        // directly): no z-buffer geometry, closures or `scene` maps are built for it.
        let traced = model == RefractionModel::RayTraced;

        // The environment, and per object its tessellation, lens fit and closure (for the
        // z-buffer), are independent: build them all at once on the pool. The closures
        // (a serial edge census per mesh) start first, so that the environment and the
        // fits, which split their own work, fill the other core around them.
        use rayon::prelude::*;
        let (closures, (environment, prepared)) = rayon::join(
            || {
                scene
                    .objects()
                    .par_iter()
                    .map(|obj| (!traced).then(|| closure_of(&obj.shape)))
                    .collect::<Vec<_>>()
            },
            || {
                rayon::join(
                    || {
                        let env = build_environment(bg_spec).map_err(|e| Error::SceneResource {
                            field: field.into(),
                            source: Box::new(e),
                        })?;
                        // The faces the camera looks at are built here, beside the fits,
                        // rather than by the frame's first tiles while the others wait.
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
                    },
                    || {
                        scene
                            .objects()
                            .par_iter()
                            .enumerate()
                            .map(|(i, obj)| {
                                let deferred =
                                    deferred_normals(obj, model, settings.fresnel).is_some();
                                prepare_object(i, obj, &camera, options, model, deferred)
                            })
                            .collect::<Vec<_>>()
                    },
                )
            },
        );
        stop.check()?;
        let environment = Arc::new(environment?);
        let mut geometry = Geometry::new();
        let mut objects = Vec::with_capacity(scene.objects().len());
        // The ground truth shades meshes with the same normals: kept for it, not redone.
        let mut mesh_normals = Vec::with_capacity(if traced { scene.objects().len() } else { 0 });
        // In object order, so the first bad object is the one reported.
        for (i, ((obj, prepared), closure)) in scene
            .objects()
            .iter()
            .zip(prepared)
            .zip(closures)
            .enumerate()
        {
            let (tess, domains) = prepared?;
            let id = u32::try_from(i).map_err(|_| Error::invalid("objects", "too many"))?;
            let (positions, triangles, normals) = tess;
            if traced {
                mesh_normals.push(matches!(obj.shape, Shape::Mesh(_)).then_some(normals));
            } else {
                match (deferred_normals(obj, model, settings.fresnel), &obj.shape) {
                    (Some(opts), Shape::Mesh(ms)) => {
                        let m = &ms.mesh;
                        geometry.add_deferred(m.positions(), m.triangles(), &opts, id, &[])?;
                    }
                    _ => geometry.add(&positions, &triangles, &normals, id, &[])?,
                }
                if let Some(closure) = closure {
                    geometry.set_closure(id, closure);
                }
            }
            objects.push(PreparedObject {
                material: obj.material,
                center: obj.center(),
                domains,
                env: None,
                inverted: Vec::new(),
            });
        }
        let near = near_plane(&camera, geometry.bounds());

        if let Some(res) = scene_res.filter(|_| !traced) {
            let materials: Vec<Material> = objects.iter().map(|o| o.material).collect();
            let cube = cubecam::CubeScene {
                geometry: &geometry,
                materials: &materials,
                lighting: &lighting,
                background: &environment,
                near,
            };
            let maps: Vec<Option<Arc<Environment>>> = objects
                .iter()
                .enumerate()
                .map(|(i, o)| match o.material {
                    Material::Glass(_) => {
                        cubecam::scene_cube_map(&cube, o.center, i as u32, res, &stop)
                            .map(|m| Some(Arc::new(Environment::Cube(m))))
                    }
                    Material::Opaque(_) => Ok(None),
                })
                .collect::<Result<_>>()?;
            for (o, m) in objects.iter_mut().zip(maps) {
                o.env = m;
            }
        }

        if options.via_reflection {
            for o in &mut objects {
                let base = o.env.clone().unwrap_or_else(|| environment.clone());
                let mut inverted = Vec::with_capacity(o.domains.len());
                // A ball's lens turns with the ray, and a split mesh's rays cross planes
                // that differ ray by ray: one plane for all of them, facing the camera
                // through the centre.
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
        }

        stop.check()?;
        let trace = if traced {
            Some(raytrace::TraceScene::with_normals(scene, mesh_normals)?)
        } else {
            None
        };

        Ok(Prepared {
            ray: RayGen::new(&camera),
            camera,
            model,
            fresnel: settings.fresnel,
            prefilter: settings.prefilter && model != RefractionModel::RayTraced,
            spp: settings.spp,
            max_depth: settings.max_depth,
            geometry,
            objects,
            environment,
            lighting,
            near,
            trace,
        })
    }

    /// The z-buffer's geometry of every object (empty under `ray-traced`, which traces
    /// the scene itself).
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// The lens domains of object `i` (empty for opaque objects and models without lenses).
    pub fn domains(&self, i: usize) -> &[Domain] {
        self.objects.get(i).map_or(&[], |o| &o.domains)
    }

    /// The camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The background environment (for a `scene` environment, its background).
    pub fn environment(&self) -> &Environment {
        &self.environment
    }

    /// The same preparation with another background environment (the map resolutions of
    /// Fig. 4); object `scene` maps and pre-inverted maps are left as they are.
    pub fn with_environment(mut self, environment: Environment) -> Prepared {
        self.environment = Arc::new(environment);
        self
    }

    /// Renders a frame.
    pub fn render(&self, options: &RenderOptions) -> Result<Frame> {
        if let Some(trace) = &self.trace {
            let stop = Stop::new(options);
            stop.check()?;
            let frame = self.render_traced(trace, options, &stop);
            stop.finish()?;
            return Ok(frame);
        }
        let w = self.camera.width as usize;
        let h = self.camera.height as usize;
        let mut offsets = sample_offsets(self.spp);
        let spp = offsets.len();
        let centre = if options.directions {
            match offsets.iter().position(|&o| o == (0.5, 0.5)) {
                Some(i) => Some(i),
                None => {
                    offsets.push((0.5, 0.5));
                    Some(spp)
                }
            }
        } else {
            None
        };
        let stop = Stop::new(options);
        stop.check()?;
        let pass = FramePass {
            offsets: &offsets,
            spp,
            centre,
            stop: &stop,
        };
        // Colour alone unless the exit directions are asked for: the frame's pixels are
        // then the colours the `Frame` returns, with no second buffer to fill and copy.
        let (color, directions) = if centre.is_some() {
            let mut px = written(w * h, ([0f32; 3], [0f32; 3]));
            self.frame_pass(&pass, options, &mut px)?;
            let (c, d): (Vec<[f32; 3]>, Vec<[f32; 3]>) = px.into_iter().unzip();
            (c, Some(d))
        } else {
            let mut px = written(w * h, [0f32; 3]);
            self.frame_pass(&pass, options, &mut px)?;
            (px, None)
        };
        stop.finish()?;
        Ok(Frame {
            width: self.camera.width,
            height: self.camera.height,
            color,
            directions,
        })
    }

    /// Rasterizes and shades every sample of the frame into `px` (one per pixel).
    fn frame_pass<P: PixelAcc>(
        &self,
        pass: &FramePass<'_>,
        options: &RenderOptions,
        px: &mut [P],
    ) -> Result<()> {
        let FramePass {
            offsets,
            spp,
            centre,
            stop,
        } = *pass;
        let weight = 1.0 / spp as f32;
        let progress = options.progress.clone();
        let total = u64::from(self.camera.height);
        let done = std::sync::atomic::AtomicU64::new(0);
        let report = |rows: u64| {
            if let Some(p) = &progress {
                let now = done.fetch_add(rows, std::sync::atomic::Ordering::Relaxed) + rows;
                p(now, total);
            }
        };
        let frame_domains: Vec<Vec<FrameDomain>> = self
            .objects
            .iter()
            .map(|o| {
                o.domains
                    .iter()
                    .map(|d| FrameDomain::new(d, &self.camera.origin))
                    .collect()
            })
            .collect();
        let raster = RasterOptions {
            tile: options.tile.max(1),
            near: self.near,
            exclude_object: None,
        };
        // A sample's look-ups are filtered over its footprint: one pixel's spread of the
        // looked-up directions (to its neighbours at the same sample offset), shared by the
        // √spp × √spp strata of the pixel. The trilinear look-up blends bilinear (tent)
        // filters two texels wide, so the level whose texel spans half the footprint
        // gives a filter about as wide as the stratum's box: a cone of half-angle a
        // quarter of the spread. (On a minified ball lens and a thick lens at 1 spp, that
        // choice came closest to the 64-spp unfiltered image; half or twice it blurred
        // or aliased more.)
        let scale = if self.prefilter {
            0.25 / (spp as f32).sqrt()
        } else {
            0.0
        };
        // The background's footprint is the camera's, at most a pixel's angle at the
        // centre of the film: worth working out only where that can reach a texel.
        let pixel = 2.0
            * (self.camera.tan_half_x / f64::from(self.camera.width))
                .max(self.camera.tan_half_y / f64::from(self.camera.height)) as f32;
        let filter_background = scale * pixel > self.environment.unfiltered_below();
        raster::rasterize_tiles(
            &self.geometry,
            &self.camera,
            offsets,
            &raster,
            px,
            |tile, mut pixels, frags| {
                // One clock probe per tile.
                if stop.now(true) {
                    return;
                }
                let w = tile.width as usize;
                if !filter_background && frags.iter().all(Option::is_none) {
                    // Only background, looked up unfiltered: each sample is shaded as it
                    // is made, with no neighbours to wait for.
                    self.ray.tile_rays(&tile, |k, i0, dirs| {
                        let row = pixels.row(k);
                        for (acc, &dir) in row.iter_mut().skip(i0).zip(dirs) {
                            let r = Refracted::background(dir);
                            if tile.sample < spp {
                                acc.add(
                                    self.finish_sample(&r, [0.0; 2], options.via_reflection)
                                        * weight,
                                );
                            }
                            if Some(tile.sample) == centre {
                                acc.set_direction(r.exit);
                            }
                        }
                    });
                    return;
                }
                // Every sample refracted first (each row's camera rays in one vectorisable
                // loop), so that its look-ups can see its neighbours' directions: into
                // this thread's buffer, kept from tile to tile. It is taken out while in
                // use: a tile that runs on this thread meanwhile (rayon steals work while
                // shading normals are computed in parallel) finds none and makes its own.
                let mut refracted = TILE_SAMPLES.take();
                refracted.clear();
                self.ray.tile_rays(&tile, |k, i0, dirs| {
                    let row = frags.get(k as usize * w..).unwrap_or(&[]);
                    for (frag, &dir) in row.iter().skip(i0).zip(dirs) {
                        refracted.push(self.refract_sample(dir, frag.as_ref(), &frame_domains));
                    }
                });
                let grid = SampleGrid {
                    samples: &refracted,
                    width: w,
                };
                for k in 0..tile.height {
                    let row = pixels.row(k);
                    for (i, acc) in row.iter_mut().enumerate() {
                        let at = k as usize * w + i;
                        let Some(r) = refracted.get(at) else {
                            continue;
                        };
                        let cones = if scale > 0.0 {
                            grid.footprint(at, self.fresnel, filter_background)
                                .map(|c| c * scale)
                        } else {
                            [0.0; 2]
                        };
                        if tile.sample < spp {
                            acc.add(self.finish_sample(r, cones, options.via_reflection) * weight);
                        }
                        if Some(tile.sample) == centre {
                            acc.set_direction(r.exit);
                        }
                    }
                }
                TILE_SAMPLES.set(refracted);
            },
            &|rows| report(rows as u64),
        )
    }

    /// One sample seen along the unit camera ray `dir`, refracted but not yet looked up.
    fn refract_sample(
        &self,
        dir: V3,
        frag: Option<&Fragment>,
        frame_domains: &[Vec<FrameDomain>],
    ) -> Refracted {
        let background = Refracted::background(dir);
        let Some(f) = frag else {
            return background;
        };
        let Some(obj) = self.objects.get(f.object as usize) else {
            return background;
        };
        let facing = |n: V3| if n.dot(dir) > 0.0 { -n } else { n };
        let glass = match &obj.material {
            Material::Opaque(m) => {
                let n = self.geometry.shading_normal(f);
                return Refracted {
                    surface: Surface::Opaque,
                    color: shade::phong(m, &self.lighting, n, -dir),
                    ..background
                };
            }
            Material::Glass(g) => g,
        };
        // The shading normal, when the shading needs it; the lens models alone need it
        // only for their front-face fallback, on demand.
        let eager = normals_everywhere(self.model, self.fresnel, glass);
        let n = if eager {
            facing(self.geometry.shading_normal(f))
        } else {
            V3::ZERO
        };
        let normal = || {
            if eager {
                n
            } else {
                facing(self.geometry.shading_normal(f))
            }
        };
        let domain = obj.domains.get(f.domain as usize).zip(
            frame_domains
                .get(f.object as usize)
                .and_then(|v| v.get(f.domain as usize)),
        );
        let entry = || self.geometry.point(f);
        let inc = Incidence {
            origin: &self.camera.origin,
            dir,
            normal: &normal,
            entry: &entry,
            ior: glass.ior,
        };
        let (exit, status) = models::exit_direction(self.model, domain, &inc, self.max_depth);
        Refracted {
            surface: Surface::Glass {
                object: f.object,
                domain: f.domain,
            },
            exit,
            normal: n,
            reflected: if self.fresnel {
                dir - n * (2.0 * dir.dot(n))
            } else {
                V3::ZERO
            },
            status,
            ..background
        }
    }

    /// The colour of a refracted sample, its look-ups filtered over cones of half-angles
    /// `cones` (transmitted, reflected; 0: unfiltered).
    fn finish_sample(&self, r: &Refracted, cones: [f32; 2], via_reflection: bool) -> V3 {
        let (object, domain) = match r.surface {
            Surface::Background => return self.environment.sample_cone(r.dir, cones[0]),
            Surface::Opaque => return r.color,
            Surface::Glass { object, domain } => (object, domain),
        };
        let Some(obj) = self.objects.get(object as usize) else {
            return self.environment.sample_cone(r.dir, cones[0]);
        };
        let Material::Glass(glass) = &obj.material else {
            return r.color;
        };
        let env: &Environment = obj.env.as_deref().unwrap_or(&self.environment);
        let (dir, exit, n) = (r.dir, r.exit, r.normal);
        let looked_up = match (via_reflection, r.status, obj.inverted.get(domain as usize)) {
            (true, ExitStatus::Ok, Some((u, inv))) => self
                .via_reflection(obj, domain as usize, r, (u, inv), cones[0])
                .unwrap_or_else(|| env.sample_cone(exit, cones[0])),
            _ => env.sample_cone(exit, cones[0]),
        };
        let transmitted = shade::rgb(glass.tint) * looked_up;
        let view = -dir;
        if self.model == RefractionModel::KayGreenberg {
            let k = shade::kay_greenberg(&glass.kay_greenberg, n.dot(view));
            transmitted * k + shade::glass_surface(glass, &self.lighting, n, view) * (1.0 - k)
        } else {
            let (fr, reflected) = if self.fresnel {
                let cos = f64::from(n.dot(view));
                let fr = fresnel_dielectric(cos, 1.0, glass.ior) as f32;
                (fr, env.sample_cone(r.reflected, cones[1]))
            } else {
                (0.0, V3::ZERO)
            };
            shade::glass(glass, &self.lighting, n, view, transmitted, reflected, fr)
        }
    }

    /// Sec. 6: the reflection-style direction looked up in the pre-inverted environment.
    /// For a fixed lens, Procedure 1 gives `s'_r` in the lens frame and
    /// `E'(R⁻¹ s'_r) = E(M_u R⁻¹ s'_r) = E(s')`; for a ball lens (oriented per ray) and
    /// a split mesh (whose rays cross one chain of domain planes or another, Fig. 6) the
    /// mirror is the fixed plane `u` of the object: `E'(M_u s') = E(s')`. `None` when
    /// Procedure 1 does not let the ray leave. The look-up is filtered over a cone of
    /// half-angle `cone` (a mirror is an isometry: the footprint is the direct one's).
    fn via_reflection(
        &self,
        obj: &PreparedObject,
        domain: usize,
        r: &Refracted,
        (u, inverted): (&Vec3, &Environment),
        cone: f32,
    ) -> Option<V3> {
        let dir = &to_f64(r.dir);
        match obj.domains.get(domain)? {
            Domain::Fixed(l) => {
                let placed = PlacedLens {
                    rotation: l.lens.rotation,
                    origin: l.lens.vertex1(),
                    lens: l.prescription,
                };
                let model = if self.model == RefractionModel::ExactLens {
                    Model::Exact
                } else {
                    Model::Paraxial
                };
                let opts = TraceOptions {
                    max_internal_reflections: self.max_depth,
                    ..TraceOptions::default()
                };
                let p = procedure1(&placed, &self.camera.origin, dir, model, &opts);
                (p.status == Status::Ok).then(|| {
                    inverted.sample_cone(to_v3(&(l.lens.rotation.transpose() * p.reflected)), cone)
                })
            }
            Domain::Ball(_) | Domain::Split(_) | Domain::Sheets(_) => {
                let w = mirror(u) * to_f64(r.exit);
                Some(inverted.sample_cone(to_v3(&w), cone))
            }
        }
    }

    /// `ray-traced`: every sample through the ground-truth tracer (which lays out its own
    /// tiles and samples: the same stratified pattern and pixel-centre directions).
    fn render_traced(
        &self,
        trace: &raytrace::TraceScene,
        options: &RenderOptions,
        stop: &Stop,
    ) -> Frame {
        let settings = raytrace::RenderSettings {
            spp: self.spp,
            trace: raytrace::TraceOptions {
                max_depth: self.max_depth,
                fresnel: self.fresnel,
                ..raytrace::TraceOptions::default()
            },
        };
        let total = u64::from(self.camera.width) * u64::from(self.camera.height);
        let done = std::sync::atomic::AtomicU64::new(0);
        let report = |pixels: u64| {
            if let Some(p) = &options.progress {
                let now = done.fetch_add(pixels, std::sync::atomic::Ordering::Relaxed) + pixels;
                p(now, total);
            }
        };
        let img = raytrace::render_until(
            trace,
            &self.environment,
            &self.camera,
            &settings,
            &report,
            &|| stop.now(true),
        );
        Frame {
            width: img.width,
            height: img.height,
            color: img.color.iter().map(|c| c.to_array()).collect(),
            directions: options
                .directions
                .then(|| img.directions.iter().map(|d| to_v3(d).to_array()).collect()),
        }
    }
}

/// `n` copies of `value`, written rather than allocated zeroed. The frame adds into
/// every pixel (a read, then a write): a fresh zeroed (calloc'd) buffer maps the shared
/// zero page on the read, so each of its pages would fault twice, the second time copying
/// and flushing the other cores' TLBs. Written in parallel, so the pages' first faults
/// are shared by the cores.
fn written<T: Clone + Send + Sync>(n: usize, value: T) -> Vec<T> {
    use rayon::prelude::*;
    let mut v = Vec::with_capacity(n);
    v.par_extend(rayon::iter::repeat_n(value, n));
    v
}

thread_local! {
    /// A tile's refracted samples, on the thread that shades it. Kept from tile to tile
    /// (a fresh buffer per tile was a fresh first touch of its memory).
    static TILE_SAMPLES: std::cell::Cell<Vec<Refracted>> =
        const { std::cell::Cell::new(Vec::new()) };
}

/// What a sample hit.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Surface {
    /// Nothing: the camera ray reaches the environment.
    Background,
    /// An opaque surface (its colour needs no look-up).
    Opaque,
    /// Glass: the object and the lens domain the sample entered.
    Glass { object: u32, domain: u32 },
}

/// A sample after its refraction, before its environment look-ups.
#[derive(Clone, Copy, Debug)]
struct Refracted {
    surface: Surface,
    /// The unit camera ray.
    dir: V3,
    /// The direction looked up (the camera ray for the background), as the model gave it.
    exit: V3,
    /// The shading normal facing the camera, where the shading needs it (else zero).
    normal: V3,
    /// The mirrored camera ray, under Fresnel (else zero).
    reflected: V3,
    status: ExitStatus,
    /// An opaque surface's colour.
    color: V3,
}

impl Refracted {
    /// The camera ray `dir` reaching the environment.
    #[inline]
    fn background(dir: V3) -> Refracted {
        Refracted {
            surface: Surface::Background,
            dir,
            exit: dir,
            normal: V3::ZERO,
            reflected: V3::ZERO,
            status: ExitStatus::Ok,
            color: V3::ZERO,
        }
    }

    /// Whether `other`'s look-ups continue this sample's smoothly: the same surface,
    /// leaving the same way.
    #[inline]
    fn continues(&self, other: &Refracted) -> bool {
        self.surface == other.surface && self.status == other.status
    }
}

/// A tile's refracted samples, row-major, `width` per row.
struct SampleGrid<'a> {
    samples: &'a [Refracted],
    width: usize,
}

impl SampleGrid<'_> {
    /// The spread (radians, about the chord length) of the transmitted and reflected
    /// look-up directions across the sample at `at`: the larger of the changes to its
    /// horizontal and vertical neighbours (the right one, else the left; the lower one,
    /// else the upper), counting only neighbours on the same surface that leave the same
    /// way (so a silhouette or a total internal reflection's edge does not blur). Zero
    /// where no neighbour qualifies, for an opaque surface, and for the background unless
    /// `background`. The reflected spread only `with_reflection`.
    #[inline]
    fn footprint(&self, at: usize, with_reflection: bool, background: bool) -> [f32; 2] {
        let Some(here) = self.samples.get(at) else {
            return [0.0; 2];
        };
        match here.surface {
            Surface::Opaque => return [0.0; 2],
            Surface::Background if !background => return [0.0; 2],
            _ => {}
        }
        let w = self.width;
        let i = at % w.max(1);
        let neighbour = |a: Option<usize>, b: Option<usize>| {
            [a, b]
                .into_iter()
                .flatten()
                .filter_map(|j| self.samples.get(j))
                .find(|n| here.continues(n))
        };
        let x = neighbour((i + 1 < w).then_some(at + 1), (i > 0).then(|| at - 1));
        let y = neighbour(Some(at + w), at.checked_sub(w));
        let spread = |f: fn(&Refracted) -> V3| {
            [x, y]
                .into_iter()
                .flatten()
                .map(|n| (f(n) - f(here)).length())
                .fold(0.0f32, f32::max)
        };
        let transmitted = spread(|r| r.exit);
        let reflected = if with_reflection {
            spread(|r| r.reflected)
        } else {
            0.0
        };
        [transmitted, reflected]
    }
}

/// What one frame's pass over its samples shares.
#[derive(Clone, Copy)]
struct FramePass<'a> {
    offsets: &'a [(f64, f64)],
    /// The samples averaged into the colour (the first `spp` offsets).
    spp: usize,
    /// The offset whose exit directions are kept, if they are asked for.
    centre: Option<usize>,
    stop: &'a Stop,
}

/// A pixel of a frame being shaded: its colour sum, and where asked its exit direction.
trait PixelAcc: Send {
    /// Adds a weighted sample colour.
    fn add(&mut self, c: V3);
    /// Keeps the exit direction of the pixel-centre sample.
    fn set_direction(&mut self, d: V3);
}

impl PixelAcc for [f32; 3] {
    #[inline]
    fn add(&mut self, c: V3) {
        *self = (V3::from_array(*self) + c).to_array();
    }

    #[inline]
    fn set_direction(&mut self, _: V3) {}
}

impl PixelAcc for ([f32; 3], [f32; 3]) {
    #[inline]
    fn add(&mut self, c: V3) {
        self.0.add(c);
    }

    #[inline]
    fn set_direction(&mut self, d: V3) {
        self.1 = d.to_array();
    }
}

/// Camera rays in `f32` for the frame loop: `forward + (2x/W − 1)·right' + (1 − 2y/H)·up'`
/// with the film half-extents folded into `right'` and `up'`, normalised.
#[derive(Clone, Copy, Debug)]
struct RayGen {
    forward: V3,
    right: V3,
    up: V3,
    inv_w: f32,
    inv_h: f32,
}

impl RayGen {
    fn new(c: &Camera) -> RayGen {
        RayGen {
            forward: to_v3(&c.forward),
            right: to_v3(&(c.right * c.tan_half_x)),
            up: to_v3(&(c.up * c.tan_half_y)),
            inv_w: 1.0 / c.width as f32,
            inv_h: 1.0 / c.height as f32,
        }
    }

    /// Pixels per batch of [`RayGen::directions`].
    const RUN: usize = 32;

    /// The rays of every pixel of `tile`, row by row in batches: `f(k, i0, dirs)` with
    /// the rays of pixels `i0, i0 + 1, …` of the tile's row `k`.
    #[inline]
    fn tile_rays(&self, tile: &raster::TileSpan, mut f: impl FnMut(u32, usize, &[V3])) {
        let mut dirs = [V3::ZERO; Self::RUN];
        let w = tile.width as usize;
        for k in 0..tile.height {
            for i0 in (0..w).step_by(Self::RUN) {
                let dirs = &mut dirs[..Self::RUN.min(w - i0)];
                self.directions(tile.x0 + i0 as u32, tile.y0 + k, tile.offset, dirs);
                f(k, i0, dirs);
            }
        }
    }

    /// The unit ray through film position `(x, y)` (pixels from the top-left corner).
    #[cfg(test)]
    fn direction(&self, (x, y): (f64, f64)) -> V3 {
        let u = 2.0 * x as f32 * self.inv_w - 1.0;
        let v = 1.0 - 2.0 * y as f32 * self.inv_h;
        (self.forward + self.right * u + self.up * v).normalize()
    }

    /// The rays of pixels `x0, x0 + 1, …` of row `y` at sub-pixel `offset`, into `out`:
    /// bit for bit [`RayGen::direction`] at `(x + offset.0, y + offset.1)` (the same `f32`
    /// operations in the same order, component-wise, so the loop vectorises).
    #[inline]
    fn directions(&self, x0: u32, y: u32, offset: (f64, f64), out: &mut [V3]) {
        let v = 1.0 - 2.0 * (f64::from(y) + offset.1) as f32 * self.inv_h;
        let (f, r, up) = (self.forward, self.right, self.up);
        // `forward + right·u + up·v` with the row's `forward + up·v` terms split out as
        // glam evaluates them: `(f + r·u) + up·v` per component.
        let (uvx, uvy, uvz) = (up.x * v, up.y * v, up.z * v);
        let mut x = [0f32; Self::RUN];
        let mut yy = [0f32; Self::RUN];
        let mut z = [0f32; Self::RUN];
        let n = out.len().min(Self::RUN);
        for k in 0..n {
            let u = 2.0 * (f64::from(x0 + k as u32) + offset.0) as f32 * self.inv_w - 1.0;
            let (dx, dy, dz) = (
                (f.x + r.x * u) + uvx,
                (f.y + r.y * u) + uvy,
                (f.z + r.z * u) + uvz,
            );
            // glam's `normalize`: `self * (1 / sqrt(x·x + y·y + z·z))`.
            let inv = 1.0 / (dx * dx + dy * dy + dz * dz).sqrt();
            x[k] = dx * inv;
            yy[k] = dy * inv;
            z[k] = dz * inv;
        }
        for (k, o) in out.iter_mut().take(n).enumerate() {
            *o = V3::new(x[k], yy[k], z[k]);
        }
    }
}

/// Whether shading glass under `model` needs the shading normal at every sample (not only
/// to mirror the rays that a lens model cannot let leave).
#[inline]
fn normals_everywhere(model: RefractionModel, fresnel: bool, glass: &scene::Glass) -> bool {
    fresnel
        || glass.diffuse > 0.0
        || glass.specular > 0.0
        || matches!(
            model,
            RefractionModel::KayGreenberg
                | RefractionModel::SingleInterface
                | RefractionModel::ExactLens
        )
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
) -> Result<(Tessellation, Vec<Domain>)> {
    let needs_lens = matches!(
        model,
        RefractionModel::ParaxialLens | RefractionModel::ExactLens
    );
    let exact = model == RefractionModel::ExactLens;
    let field = |what: &str| format!("objects[{i}].{what}");
    let domains = || -> Result<Vec<Domain>> {
        let (Material::Glass(g), true) = (&obj.material, needs_lens) else {
            return Ok(Vec::new());
        };
        Ok(vec![match &obj.shape {
            Shape::Sphere(s) => Domain::Ball(BallLens::new(s, g.ior)),
            Shape::Lens(l) => Domain::Fixed(FixedLens::from_shape(l, g.ior)),
            Shape::Mesh(m) => {
                let stop = options.interrupt();
                let incident = obj.center() - camera.origin;
                let cfg = FitConfig::new(g.ior, Some(incident).filter(|v| v.norm() > 0.0))?;
                let wrap = |e: Error| Error::SceneResource {
                    field: field("shape.mesh"),
                    source: Box::new(e),
                };
                if exact {
                    // Enters at the z-buffer's point, leaves through the domains' caps:
                    // one lens per separate solid unless the scene sets a budget.
                    let budget = m.domains.unwrap_or_else(Budget::per_solid);
                    let opts = NormalOptions {
                        mode: m.normals,
                        ..NormalOptions::default()
                    };
                    let normals = mesh::shading_normals(&m.mesh, &opts).map_err(wrap)?;
                    let seen = decompose::Seen {
                        eye: Some(camera.origin),
                        facing: true,
                        normals: Some(&normals),
                        paraxial: false,
                        stop: Some(&stop),
                        unjudged: true,
                    };
                    let d =
                        decompose::decompose_seen(&m.mesh, &budget, &cfg, &seen).map_err(wrap)?;
                    return Ok(vec![Domain::Sheets(Arc::new(Sheets::new(
                        &m.mesh, &d, &normals, g.ior,
                    )))]);
                }
                match &m.domains {
                    None => {
                        let fitted = fit::fit_lens(&m.mesh, &cfg).map_err(wrap)?;
                        Domain::Fixed(FixedLens::new(fitted.lens))
                    }
                    Some(budget) => {
                        // Split for the paraxial model, as the camera sees the mesh.
                        let seen = decompose::Seen {
                            eye: Some(camera.origin),
                            paraxial: true,
                            stop: Some(&stop),
                            ..decompose::Seen::default()
                        };
                        let d = decompose::decompose_seen(&m.mesh, budget, &cfg, &seen)
                            .map_err(wrap)?;
                        match d.domains.as_slice() {
                            [one] if one.kind == decompose::DomainKind::Lens => {
                                Domain::Fixed(FixedLens::new(one.fit.lens))
                            }
                            _ => {
                                Domain::Split(Arc::new(DomainLenses::with_footprints(&d, &m.mesh)))
                            }
                        }
                    }
                }
            }
        }])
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
    Ok((tess?, domains?))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::scene::CameraSpec;

    /// The batched camera rays are bit for bit the per-sample ones, for runs of every
    /// length up to and past a batch, at several offsets and on a non-square, oblique
    /// camera.
    #[test]
    fn batched_rays_equal_single_rays() {
        let cam = Camera::new(&CameraSpec {
            position: Vec3::new(0.3, -1.2, 4.0),
            look_at: Vec3::new(0.1, 0.2, -0.3),
            up: Vec3::new(0.1, 1.0, 0.0),
            fov_y_deg: 47.0,
            width: 200,
            height: 77,
        });
        let ray = RayGen::new(&cam);
        let mut out = [V3::ZERO; RayGen::RUN];
        for &offset in &[(0.5, 0.5), (0.125, 0.875), (0.0, 0.999)] {
            for (x0, y) in [(0u32, 0u32), (7, 13), (168, 76), (199, 40)] {
                for n in 1..=RayGen::RUN {
                    let out = &mut out[..n];
                    ray.directions(x0, y, offset, out);
                    for (k, d) in out.iter().enumerate() {
                        let film = (f64::from(x0 + k as u32) + offset.0, f64::from(y) + offset.1);
                        assert_eq!(*d, ray.direction(film), "{x0} {y} {k} {offset:?}");
                    }
                }
            }
        }
    }
}
