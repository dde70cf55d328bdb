//! The renderer: one z-buffer pass over a validated [`scene::Scene`], refraction through
//! the translucent objects by any of the refraction models, environment lookups, and the
//! output encodings (sRGB PNG, `.npy` exit directions).
//!
//! Owns: the frame entry [`render`] (and [`Prepared`], the per-scene work a frame reuses:
//! tessellation, shading normals, lens fits, environment maps), [`RenderOptions`] and the
//! output [`Frame`]; the parts live in [`scene`] (scene JSON → validated `Scene`),
//! [`camera`], [`raster`], [`shade`], [`models`] and [`cubecam`], the preparation's stages
//! in `prepare.rs`. The ground truth lives in [`raytrace`], the scoring against reference
//! renders in [`score`], the `.npy` format in [`npy`].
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

pub mod auto;
pub mod camera;
pub mod cubecam;
pub mod demo;
pub mod models;
pub mod npy;
mod prepare;
pub mod preview;
pub mod raster;
pub mod raytrace;
pub mod scene;
pub mod score;
pub mod shade;

pub use prepare::build_environment;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use glam::Vec3 as V3;

use crate::envmap::{self, Environment};
use crate::error::{Error, Result};
use crate::interrupt::Interrupt;
use crate::math::Vec3;
use crate::optics::mirror::{PlacedLens, mirror, procedure1};
use crate::optics::snell::fresnel_dielectric;
use crate::optics::trace::{Model, Status, TraceOptions};
use camera::{Camera, sample_offsets};
use models::{Domain, ExitStatus, FrameDomain, Incidence, to_f64, to_v3};
use raster::{Fragment, Geometry, RasterOptions};
use scene::{Material, RefractionModel, Scene};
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
    /// Under `auto`, with the exit directions: whether each pixel-centre ray was traced
    /// exactly (its domain is traced, or its model could not carry it). `None` where
    /// `auto` renders `ray-traced`'s frame (every glass object surely traced).
    pub traced: Option<Vec<bool>>,
    /// Under `auto`, how many samples met glass and how many of those were traced
    /// exactly (`None` under a fixed model).
    pub samples: Option<SampleCounts>,
}

/// A rasterized frame's samples that met glass, and those of them traced exactly
/// (`auto`'s fallback: a domain no model carries within the budget, or a ray its model
/// cannot carry). Every sample the frame shades counts, the pixel-centre one added for
/// the exit directions included.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SampleCounts {
    /// Samples whose first surface is glass.
    pub glass: u64,
    /// Of those, the samples traced exactly.
    pub traced: u64,
}

impl SampleCounts {
    /// The share of the glass samples traced exactly (0 without glass samples).
    pub fn traced_share(&self) -> f64 {
        if self.glass == 0 {
            0.0
        } else {
            self.traced as f64 / self.glass as f64
        }
    }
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
    /// The ground truth's scene: `ray-traced` traces every sample through it, `auto` its
    /// probes and the samples it hands over.
    trace: Option<raytrace::TraceScene>,
    /// `auto`'s choice per glass object and lens domain.
    auto: Option<auto::SharedPlan>,
    /// Under `auto`, that every glass object is traced and the frame is `ray-traced`'s
    /// ([`auto::surely_traced`]).
    whole_trace: bool,
    /// Per object, its first triangle in the geometry (a fragment's triangle in the
    /// object's own mesh, for the tracer).
    first_triangle: Vec<u32>,
}

/// What a preparation built, and what its frames have built of the background map so far
/// ([`Prepared::built`]): the counters behind "nothing that no pixel uses is built".
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Built {
    /// Lens domains over all objects (a mesh's sheets count one a sheet).
    pub lens_domains: usize,
    /// Nodes of the ground truth's BVHs (`ray-traced`, and `auto`'s probes: a mesh's
    /// triangles; spheres and `lens` shapes are traced analytically).
    pub bvh_nodes: usize,
    /// Triangles in the z-buffer's geometry.
    pub z_buffer_triangles: usize,
    /// Glass objects with a `scene` map of their own (six views rendered from the
    /// object's centre): those a model looks up, none under `ray-traced`.
    pub object_maps: usize,
    /// The background map's faces and mip levels built so far.
    pub environment: envmap::Built,
}

impl Prepared {
    /// What this preparation built (see [`Built`]).
    pub fn built(&self) -> Built {
        let lens_domains = self
            .objects
            .iter()
            .flat_map(|o| &o.domains)
            .map(|d| match d {
                Domain::Fixed(_) | Domain::Ball(_) => 1,
                Domain::Split(d) => d.placed().len(),
                Domain::Sheets(s) => s.len(),
            })
            .sum();
        let bvh_nodes = self.trace.as_ref().map_or(0, |t| {
            t.objects
                .iter()
                .map(|o| match &o.shape {
                    raytrace::TraceShape::Mesh(m) => m.bvh_nodes(),
                    raytrace::TraceShape::Sphere(_) | raytrace::TraceShape::Lens(_) => 0,
                })
                .sum()
        });
        Built {
            lens_domains,
            bvh_nodes,
            z_buffer_triangles: self.geometry.triangle_count(),
            object_maps: self.objects.iter().filter(|o| o.env.is_some()).count(),
            environment: self.environment.built(),
        }
    }

    /// What `auto` chose, per glass object and lens domain (`None` under a fixed model).
    pub fn auto_plan(&self) -> Option<&auto::Plan> {
        self.auto.as_deref()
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

    /// The ground truth's scene, where one was built (`ray-traced`, `auto`).
    pub fn trace_scene(&self) -> Option<&raytrace::TraceScene> {
        self.trace.as_ref()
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
        if let (Some(trace), true) = (
            &self.trace,
            self.model == RefractionModel::RayTraced || self.whole_trace,
        ) {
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
        let counts = Counts::default();
        let pass = FramePass {
            offsets: &offsets,
            spp,
            centre,
            stop: &stop,
            counts: &counts,
        };
        // Colour alone unless the exit directions are asked for: the frame's pixels are
        // then the colours the `Frame` returns, with no second buffer to fill and copy.
        let (color, directions, traced) = if centre.is_some() {
            let mut px = written(w * h, ([0f32; 3], [0f32; 3], false));
            self.frame_pass(&pass, options, &mut px)?;
            let mut c = Vec::with_capacity(px.len());
            let mut d = Vec::with_capacity(px.len());
            let mut t = Vec::with_capacity(if self.auto.is_some() { px.len() } else { 0 });
            for (color, dir, traced) in px {
                c.push(color);
                d.push(dir);
                if self.auto.is_some() {
                    t.push(traced);
                }
            }
            (c, Some(d), self.auto.is_some().then_some(t))
        } else {
            let mut px = written(w * h, [0f32; 3]);
            self.frame_pass(&pass, options, &mut px)?;
            (px, None, None)
        };
        stop.finish()?;
        Ok(Frame {
            width: self.camera.width,
            height: self.camera.height,
            color,
            directions,
            traced,
            samples: self.auto.is_some().then(|| SampleCounts {
                glass: counts.glass.load(Ordering::Relaxed),
                traced: counts.traced.load(Ordering::Relaxed),
            }),
        })
    }

    /// Rasterizes and shades every sample of the frame into `px` (one per pixel).
    fn frame_pass<P: PixelAcc>(
        &self,
        pass: &FramePass<'_>,
        options: &RenderOptions,
        px: &mut [P],
    ) -> Result<()> {
        let progress = RowProgress::new(options.progress.clone(), self.camera.height);
        let raster = RasterOptions {
            tile: options.tile.max(1),
            near: self.near,
            exclude_object: None,
        };
        let sh = TileShading {
            pass: *pass,
            weight: 1.0 / pass.spp as f32,
            via_reflection: options.via_reflection,
            frame_domains: self.frame_domains(),
            footprint: self.footprint_filter(pass.spp),
        };
        raster::rasterize_tiles(
            &self.geometry,
            &self.camera,
            pass.offsets,
            &raster,
            px,
            |tile, pixels, frags| {
                // One clock probe per tile.
                if pass.stop.now(true) {
                    return;
                }
                if !sh.footprint.background && frags.iter().all(Option::is_none) {
                    self.shade_background_tile(&sh, &tile, pixels);
                } else {
                    self.shade_tile(&sh, &tile, pixels, frags);
                }
            },
            &|rows| progress.report(rows as u64),
        )
    }

    /// Each object's lens domains, placed for this frame's camera.
    fn frame_domains(&self) -> Vec<Vec<FrameDomain>> {
        self.objects
            .iter()
            .map(|o| {
                o.domains
                    .iter()
                    .map(|d| FrameDomain::new(d, &self.camera.origin))
                    .collect()
            })
            .collect()
    }

    /// How this frame's look-ups are filtered at `spp` samples a pixel.
    ///
    /// A sample's look-ups are filtered over its footprint: one pixel's spread of the
    /// looked-up directions (to its neighbours at the same sample offset), shared by the
    /// √spp × √spp strata of the pixel. The trilinear look-up blends bilinear (tent)
    /// filters two texels wide, so the level whose texel spans half the footprint gives a
    /// filter about as wide as the stratum's box: a cone of half-angle a quarter of the
    /// spread. (On a minified ball lens and a thick lens at 1 spp, that choice came
    /// closest to the 64-spp unfiltered image; half or twice it blurred or aliased more.)
    fn footprint_filter(&self, spp: usize) -> Footprint {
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
        Footprint {
            scale,
            background: scale * pixel > self.environment.unfiltered_below(),
        }
    }

    /// A tile of background alone, looked up unfiltered: each sample is shaded as it is
    /// made, with no neighbours to wait for.
    fn shade_background_tile<P: PixelAcc>(
        &self,
        sh: &TileShading<'_>,
        tile: &raster::TileSpan,
        mut pixels: raster::TilePixels<'_, P>,
    ) {
        self.ray.tile_rays(tile, |k, i0, dirs| {
            let row = pixels.row(k);
            for (acc, &dir) in row.iter_mut().skip(i0).zip(dirs) {
                self.accumulate(sh, tile.sample, acc, &Refracted::background(dir), [0.0; 2]);
            }
        });
    }

    /// A tile that shows a surface: every sample refracted first, so that its look-ups
    /// can see its neighbours' directions, then looked up over its footprint.
    fn shade_tile<P: PixelAcc>(
        &self,
        sh: &TileShading<'_>,
        tile: &raster::TileSpan,
        mut pixels: raster::TilePixels<'_, P>,
        frags: &[Option<Fragment>],
    ) {
        let refracted = self.refract_tile(sh, tile, frags);
        self.look_up_tile(sh, tile, &mut pixels, &refracted);
        TILE_SAMPLES.set(refracted);
    }

    /// The tile's samples refracted, row-major (each row's camera rays in one
    /// vectorisable loop), into this thread's buffer, kept from tile to tile: the caller
    /// puts it back. It is taken out while in use: a tile that runs on this thread
    /// meanwhile (rayon steals work while shading normals are computed in parallel) finds
    /// none and makes its own.
    fn refract_tile(
        &self,
        sh: &TileShading<'_>,
        tile: &raster::TileSpan,
        frags: &[Option<Fragment>],
    ) -> Vec<Refracted> {
        let w = tile.width as usize;
        let mut refracted = TILE_SAMPLES.take();
        refracted.clear();
        // The pixel-centre sample added for the exit directions alone: its colour is not
        // kept, so a ray traced for it follows its one path, without Fresnel's branches.
        let colour = tile.sample < sh.pass.spp;
        self.ray.tile_rays(tile, |k, i0, dirs| {
            let row = frags.get(k as usize * w..).unwrap_or(&[]);
            for (frag, &dir) in row.iter().skip(i0).zip(dirs) {
                let r = self.refract_sample(dir, frag.as_ref(), &sh.frame_domains, colour);
                refracted.push(r);
            }
        });
        if self.auto.is_some() {
            let (glass, traced) =
                refracted
                    .iter()
                    .fold((0u64, 0u64), |(g, t), r| match r.surface {
                        Surface::Glass { .. } => (g + 1, t),
                        Surface::Traced => (g + 1, t + 1),
                        Surface::Background | Surface::Opaque => (g, t),
                    });
            sh.pass.counts.glass.fetch_add(glass, Ordering::Relaxed);
            sh.pass.counts.traced.fetch_add(traced, Ordering::Relaxed);
        }
        refracted
    }

    /// Looks the tile's refracted samples up, each filtered over the footprint its
    /// neighbours span, into its pixels.
    fn look_up_tile<P: PixelAcc>(
        &self,
        sh: &TileShading<'_>,
        tile: &raster::TileSpan,
        pixels: &mut raster::TilePixels<'_, P>,
        refracted: &[Refracted],
    ) {
        let w = tile.width as usize;
        let scale = sh.footprint.scale;
        let grid = SampleGrid {
            samples: refracted,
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
                    grid.footprint(at, self.fresnel, sh.footprint.background)
                        .map(|c| c * scale)
                } else {
                    [0.0; 2]
                };
                self.accumulate(sh, tile.sample, acc, r, cones);
            }
        }
    }

    /// Adds sample `sample`'s colour to its pixel (when it is one of the averaged
    /// samples) and keeps its exit direction (when it is the centre asked for).
    #[inline]
    fn accumulate<P: PixelAcc>(
        &self,
        sh: &TileShading<'_>,
        sample: usize,
        acc: &mut P,
        r: &Refracted,
        cones: [f32; 2],
    ) {
        if sample < sh.pass.spp {
            acc.add(self.finish_sample(r, cones, sh.via_reflection) * sh.weight);
        }
        if Some(sample) == sh.pass.centre {
            acc.set_direction(r.exit, r.surface == Surface::Traced);
        }
    }

    /// One sample seen along the unit camera ray `dir`, refracted but not yet looked up
    /// (`colour`: whether its colour is kept, or only its exit direction).
    fn refract_sample(
        &self,
        dir: V3,
        frag: Option<&Fragment>,
        frame_domains: &[Vec<FrameDomain>],
        colour: bool,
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
        let (exit, status) = match &self.auto {
            None => models::exit_direction(self.model, domain, &inc, self.max_depth),
            Some(plan) => match plan.carrier(f.object, f.domain) {
                auto::Carrier::Model(m) => {
                    let (exit, status) = models::exit_direction(m, domain, &inc, self.max_depth);
                    if !auto::carried(status) {
                        return self.traced_sample(dir, f, background, colour);
                    }
                    (exit, status)
                }
                auto::Carrier::Traced => return self.traced_sample(dir, f, background, colour),
            },
        };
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

    /// The camera ray `dir` traced exactly, as `ray-traced` traces it (`auto`'s fallback),
    /// from the surface the z-buffer found (`f`: the traversal to it is skipped, unless the
    /// exact test misses that triangle): its colour, and the direction its path finally
    /// leaves in (without `colour`, the direction alone: the colour of its one path).
    fn traced_sample(
        &self,
        dir: V3,
        f: &Fragment,
        background: Refracted,
        colour: bool,
    ) -> Refracted {
        let Some(trace) = &self.trace else {
            return background;
        };
        let options = raytrace::TraceOptions {
            max_depth: self.max_depth,
            fresnel: self.fresnel && colour,
            ..raytrace::TraceOptions::default()
        };
        let (origin, d) = (self.camera.origin, to_f64(dir));
        let triangle = self
            .first_triangle
            .get(f.object as usize)
            .and_then(|first| f.triangle.checked_sub(*first));
        let path = triangle
            .and_then(|t| {
                raytrace::trace_entered(
                    trace,
                    &self.environment,
                    origin,
                    d,
                    (f.object as usize, t),
                    &options,
                )
            })
            .unwrap_or_else(|| raytrace::trace(trace, &self.environment, origin, d, &options));
        Refracted {
            surface: Surface::Traced,
            exit: to_v3(&path.final_direction),
            color: path.color,
            ..background
        }
    }

    /// The colour of a refracted sample, its look-ups filtered over cones of half-angles
    /// `cones` (transmitted, reflected; 0: unfiltered).
    fn finish_sample(&self, r: &Refracted, cones: [f32; 2], via_reflection: bool) -> V3 {
        let (object, domain) = match r.surface {
            Surface::Background => return self.environment.sample_cone(r.dir, cones[0]),
            Surface::Opaque | Surface::Traced => return r.color,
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
            traced: None,
            // Under `auto`, every sample that met glass first was traced.
            samples: self.auto.is_some().then_some(SampleCounts {
                glass: img.glass_samples,
                traced: img.glass_samples,
            }),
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
    /// A sample traced exactly through the scene (`auto`'s fallback): its colour is the
    /// tracer's.
    Traced,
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
            Surface::Opaque | Surface::Traced => return [0.0; 2],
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
    counts: &'a Counts,
}

/// A frame's [`SampleCounts`] as its tiles add to them.
#[derive(Default)]
struct Counts {
    glass: std::sync::atomic::AtomicU64,
    traced: std::sync::atomic::AtomicU64,
}

/// How a frame's look-ups are filtered.
#[derive(Clone, Copy, Debug)]
struct Footprint {
    /// A sample's cone per unit of its neighbours' spread (0: unfiltered).
    scale: f32,
    /// Whether the background is filtered over the camera's footprint too.
    background: bool,
}

/// What every tile of one frame pass is shaded with.
struct TileShading<'a> {
    pass: FramePass<'a>,
    /// Each averaged sample's share of its pixel.
    weight: f32,
    via_reflection: bool,
    frame_domains: Vec<Vec<FrameDomain>>,
    footprint: Footprint,
}

/// Progress by pixel rows, reported as bands of them are done.
struct RowProgress {
    progress: Option<Progress>,
    done: std::sync::atomic::AtomicU64,
    total: u64,
}

impl RowProgress {
    fn new(progress: Option<Progress>, rows: u32) -> RowProgress {
        RowProgress {
            progress,
            done: std::sync::atomic::AtomicU64::new(0),
            total: u64::from(rows),
        }
    }

    fn report(&self, rows: u64) {
        if let Some(p) = &self.progress {
            let now = self.done.fetch_add(rows, Ordering::Relaxed) + rows;
            p(now, self.total);
        }
    }
}

/// A pixel of a frame being shaded: its colour sum, and where asked its exit direction.
trait PixelAcc: Send {
    /// Adds a weighted sample colour.
    fn add(&mut self, c: V3);
    /// Keeps the exit direction of the pixel-centre sample, and whether it was traced
    /// exactly.
    fn set_direction(&mut self, d: V3, traced: bool);
}

impl PixelAcc for [f32; 3] {
    #[inline]
    fn add(&mut self, c: V3) {
        *self = (V3::from_array(*self) + c).to_array();
    }

    #[inline]
    fn set_direction(&mut self, _: V3, _: bool) {}
}

impl PixelAcc for ([f32; 3], [f32; 3], bool) {
    #[inline]
    fn add(&mut self, c: V3) {
        self.0.add(c);
    }

    #[inline]
    fn set_direction(&mut self, d: V3, traced: bool) {
        self.1 = d.to_array();
        self.2 = traced;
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

#[cfg(test)]
mod tests;
