//! The speed/accuracy trade of a scene (`lensfit trade`, `POST /v1/trade`): the scene
//! rendered under every refraction model, through smaller environment maps (the paper's
//! Fig. 4) and under several lens-domain budgets, each configuration timed and scored
//! against one `ray-traced` reference.
//!
//! Owns: the configurations ([`configurations`]), the measurement loop ([`run`]: runs
//! interleaved across configurations, each a whole job from the validated scene,
//! [`crate::render::Prepared::new`] and a frame), the error figures (exit-direction angles
//! over the pixels whose reference centre ray meets glass, PSNR and SSIM of the image on
//! that region eroded by a pixel, as [`crate::render::score`] scores the references), the
//! Pareto front over (median time, p95 error) ([`pareto_front`]), the [`Report`] as plain
//! structs, and its two charts ([`plot`]). No IO and no serde: peak memory is read through
//! a [`MemoryProbe`] the caller supplies (the CLI's reads `/proc`), and the JSON form of
//! the report is `api::trade`'s.
//!
//! Determinism: the renderer is deterministic (every pixel independent of the schedule),
//! the reference is rendered once, and nothing here depends on the clock but the times;
//! two runs on the same scene agree on every error figure exactly.

pub mod plot;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use crate::decompose::Budget;
use crate::envmap::{Environment, FIG4_RESOLUTIONS};
use crate::error::{Error, Result};
use crate::interrupt::Interrupt;
use crate::render::auto::Plan;
use crate::render::camera::Camera;
use crate::render::models::Domain;
use crate::render::scene::{EnvironmentSpec, Object, RefractionModel, Scene, SceneLimits, Shape};
use crate::render::score::{self, AngleStats, Mask};
use crate::render::{Frame, Prepared, Progress, RenderOptions, SampleCounts, raytrace};

/// The default sample count of the `ray-traced` reference.
pub const DEFAULT_REFERENCE_SPP: u32 = 64;

/// The default number of timed runs of each configuration.
pub const DEFAULT_RUNS: u32 = 3;

/// The lens-domain budgets tried on a scene with a glass mesh: at most this many
/// domains, with a tolerance so small that the split goes on up to the cap (as
/// `scripts/domains_trade.py` has them).
pub const BUDGET_DOMAINS: [usize; 2] = [4, 16];

/// The models whose rows are repeated through the smaller maps.
pub const MAP_MODELS: [RefractionModel; 3] = [
    RefractionModel::SingleInterface,
    RefractionModel::ParaxialLens,
    RefractionModel::ExactLens,
];

/// The models whose rows are repeated under the domain budgets.
pub const BUDGET_MODELS: [RefractionModel; 2] =
    [RefractionModel::ParaxialLens, RefractionModel::ExactLens];

/// Reads the process's peak memory: the caller's, so that the library stays IO-free.
pub trait MemoryProbe: Send + Sync {
    /// Resets the peak to the present use; `false` when that cannot be done here.
    fn reset_peak(&self) -> bool;
    /// The peak resident memory, in bytes, since the last reset; `None` when unknown.
    fn peak_bytes(&self) -> Option<u64>;
}

/// How a trade is measured.
#[derive(Clone)]
pub struct TradeOptions {
    /// Timed runs of each configuration, ≥ 1.
    pub runs: u32,
    /// Samples per pixel of the `ray-traced` reference, ≥ 1.
    pub reference_spp: u32,
    /// Peak memory, where the caller can read it.
    pub memory: Option<Arc<dyn MemoryProbe>>,
    /// Called after the reference and after each timed run: `(done, total)`.
    pub progress: Option<Progress>,
    /// Stop with [`Error::Interrupted`] once this instant has passed.
    pub deadline: Option<Instant>,
    /// Stop with [`Error::Interrupted`] once this flag is set.
    pub cancel: Option<Arc<AtomicBool>>,
}

impl Default for TradeOptions {
    fn default() -> Self {
        TradeOptions {
            runs: DEFAULT_RUNS,
            reference_spp: DEFAULT_REFERENCE_SPP,
            memory: None,
            progress: None,
            deadline: None,
            cancel: None,
        }
    }
}

/// Which environment map a configuration looks up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MapLevel {
    /// The scene's own.
    Full,
    /// The scene's background resampled to a cube map of this many texels a face.
    Cube(usize),
}

/// The lens-domain budget of a configuration's glass meshes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DomainBudget {
    /// As the scene says.
    Scene,
    /// One lens per separate solid (no budget).
    PerSolid,
    /// Split up to this many domains (tolerance 1e-6 rad).
    MaxDomains(usize),
    /// [`Budget::default`].
    Default,
}

/// One configuration: a model, a map and a domain budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Config {
    /// The refraction model.
    pub model: RefractionModel,
    /// The environment map.
    pub map: MapLevel,
    /// The glass meshes' lens-domain budget.
    pub domains: DomainBudget,
}

impl Config {
    /// A short name: `exact-lens`, `exact-lens, map 50²`, `exact-lens, 16 domains`.
    pub fn label(&self) -> String {
        let mut s = self.model.name().to_string();
        if let MapLevel::Cube(n) = self.map {
            s += &format!(", map {n}²");
        }
        match self.domains {
            DomainBudget::Scene => {}
            DomainBudget::PerSolid => s += ", 1 lens per solid",
            DomainBudget::MaxDomains(k) => s += &format!(", ≤{k} domains"),
            DomainBudget::Default => s += ", default budget",
        }
        s
    }
}

/// Every model a trade measures at the full map: the fixed ones cheapest first, then
/// `auto` (which picks among them per lens domain within the scene's error budget).
pub fn models() -> impl Iterator<Item = RefractionModel> {
    RefractionModel::ALL
        .into_iter()
        .chain([RefractionModel::Auto])
}

/// The configurations measured on `scene`, and notes on what was left out: every model
/// ([`models`]) at the full map; [`MAP_MODELS`] through cube maps of [`FIG4_RESOLUTIONS`] texels a
/// face; [`BUDGET_MODELS`] under one lens per solid, [`BUDGET_DOMAINS`] and the default
/// budget, when the scene has a glass mesh (a budget equal to the scene's own is its
/// model row already).
pub fn configurations(scene: &Scene) -> (Vec<Config>, Vec<String>) {
    let mut configs: Vec<Config> = models()
        .map(|model| Config {
            model,
            map: MapLevel::Full,
            domains: DomainBudget::Scene,
        })
        .collect();
    let mut notes = Vec::new();
    for model in MAP_MODELS {
        for n in FIG4_RESOLUTIONS {
            configs.push(Config {
                model,
                map: MapLevel::Cube(n),
                domains: DomainBudget::Scene,
            });
        }
    }
    if let EnvironmentSpec::Scene { .. } = scene.environment() {
        notes.push(
            "the smaller maps replace the background; each glass object's own `scene` map \
             is kept at the scene's resolution"
                .to_string(),
        );
    }
    let glass_meshes: Vec<_> = scene
        .objects()
        .iter()
        .filter(|o| o.is_translucent())
        .filter_map(|o| match &o.shape {
            Shape::Mesh(m) => Some(m),
            _ => None,
        })
        .collect();
    let meshes: Vec<Option<Budget>> = glass_meshes.iter().map(|m| m.domains).collect();
    // A domain never spans two separate parts: a cap below a mesh's part count is no
    // budget it can be split under.
    let parts = glass_meshes
        .iter()
        .map(|m| crate::mesh::components(&m.mesh).len())
        .max()
        .unwrap_or(0);
    if meshes.is_empty() {
        notes.push(
            "no glass mesh in the scene: spheres and analytic lenses have no lens-domain \
             budget to vary"
                .to_string(),
        );
    } else {
        let same = |b: Option<Budget>| meshes.iter().all(|m| *m == b);
        let mut budgets = Vec::new();
        if !same(None) {
            budgets.push(DomainBudget::PerSolid);
        }
        for k in BUDGET_DOMAINS {
            if k < parts {
                notes.push(format!(
                    "≤{k} domains left out: a glass mesh has {parts} separate parts, and a \
                     domain cannot span two"
                ));
            } else if !same(Some(max_domains_budget(k))) {
                budgets.push(DomainBudget::MaxDomains(k));
            }
        }
        if !same(Some(Budget::default())) {
            budgets.push(DomainBudget::Default);
        }
        for model in BUDGET_MODELS {
            for &domains in &budgets {
                configs.push(Config {
                    model,
                    map: MapLevel::Full,
                    domains,
                });
            }
        }
    }
    (configs, notes)
}

fn max_domains_budget(k: usize) -> Budget {
    Budget {
        tolerance: 1e-6,
        geometric: None,
        max_domains: k,
    }
}

/// The scene of a configuration (its map is applied to the preparation).
fn config_scene(scene: &Scene, config: &Config, limits: &SceneLimits) -> Result<Scene> {
    let scene = scene.clone().with_refraction(config.model);
    let budget = match config.domains {
        DomainBudget::Scene => return Ok(scene),
        DomainBudget::PerSolid => None,
        DomainBudget::MaxDomains(k) => Some(max_domains_budget(k)),
        DomainBudget::Default => Some(Budget::default()),
    };
    let objects: Vec<Object> = scene
        .objects()
        .iter()
        .map(|o| {
            let mut o = o.clone();
            if o.is_translucent()
                && let Shape::Mesh(m) = &mut o.shape
            {
                m.domains = budget;
            }
            o
        })
        .collect();
    Scene::new(
        *scene.camera(),
        scene.environment().clone(),
        objects,
        scene.settings().clone(),
        limits,
    )
}

/// Wall time of a configuration's runs, in seconds.
#[derive(Clone, Debug, PartialEq)]
pub struct TimeStats {
    /// Median of the runs.
    pub median_s: f64,
    /// Fastest run.
    pub min_s: f64,
    /// Slowest run.
    pub max_s: f64,
    /// Every run, in order.
    pub runs_s: Vec<f64>,
}

impl TimeStats {
    fn of(runs_s: Vec<f64>) -> TimeStats {
        let mut sorted = runs_s.clone();
        sorted.sort_by(f64::total_cmp);
        TimeStats {
            median_s: median_sorted(&sorted),
            min_s: sorted.first().copied().unwrap_or(f64::NAN),
            max_s: sorted.last().copied().unwrap_or(f64::NAN),
            runs_s,
        }
    }
}

fn median_sorted(v: &[f64]) -> f64 {
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// A configuration's error against the reference.
#[derive(Clone, Debug, PartialEq)]
pub struct ErrorFigures {
    /// Exit-direction angles over the object's pixels (degrees); a pixel whose direction
    /// is zero or not finite counts as 180°.
    pub angle: AngleStats,
    /// PSNR of the sRGB image over the eroded region, dB; `None` when that region is
    /// empty or the images agree exactly there (+∞).
    pub psnr_db: Option<f64>,
    /// SSIM of the sRGB image over the eroded region; `None` when that region is empty.
    pub ssim: Option<f64>,
}

/// One measured configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// What was measured.
    pub config: Config,
    /// Its [`Config::label`].
    pub label: String,
    /// The lenses the frame refracts through, over the glass objects as prepared: one
    /// per fitted or ball lens, each lens of a split mesh under `paraxial-lens`, each cap
    /// sheet (one or two a lens domain) of a mesh under `exact-lens`; 0 for the models
    /// without lenses.
    pub lenses: usize,
    /// Wall time of `Prepared::new` and the frame.
    pub time: TimeStats,
    /// The process's peak resident memory over the runs, bytes; `None` where unknown.
    pub peak_memory_bytes: Option<u64>,
    /// Error against the reference.
    pub error: ErrorFigures,
    /// Whether the row is on the Pareto front of (median time, p95 angle).
    pub pareto: bool,
    /// Under `auto`: what it chose per lens domain and how many of the first run's
    /// samples it traced exactly; `None` for the fixed models.
    pub auto: Option<AutoRun>,
}

/// What `auto` chose in a trade's first run of it, and the frame's sample counts.
#[derive(Clone, Debug, PartialEq)]
pub struct AutoRun {
    /// The choice per lens domain, with every candidate's estimate.
    pub plan: Plan,
    /// The glass samples of the frame and those traced exactly.
    pub samples: Option<SampleCounts>,
}

/// What the scene was.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneSummary {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// The scene's samples per pixel (every configuration's).
    pub spp: u32,
    /// Objects.
    pub objects: usize,
    /// Glass objects.
    pub glass_objects: usize,
    /// Glass meshes.
    pub glass_meshes: usize,
    /// The environment's kind (`grid`, `cube`, `equirect`, `scene`).
    pub environment: &'static str,
    /// The background map's size: texels a cube face, or the equirectangular width.
    pub map_resolution: usize,
}

/// The reference render.
#[derive(Clone, Debug, PartialEq)]
pub struct Reference {
    /// Its samples per pixel.
    pub spp: u32,
    /// Pixels whose centre ray meets glass (the angle region).
    pub object_pixels: usize,
    /// Those pixels eroded by one (the image region).
    pub eroded_pixels: usize,
    /// Its wall time, seconds (not a configuration's: it is rendered once).
    pub time_s: f64,
}

/// The whole measurement.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    /// The scene.
    pub scene: SceneSummary,
    /// The reference.
    pub reference: Reference,
    /// Timed runs per configuration.
    pub runs: u32,
    /// Whether peak memory was measured.
    pub memory_measured: bool,
    /// One row per configuration, in [`configurations`]' order.
    pub rows: Vec<Row>,
    /// What was left out or should be known.
    pub notes: Vec<String>,
}

/// The images behind a report, for its contact sheet.
#[derive(Clone, Debug, PartialEq)]
pub struct Images {
    /// Width of every image.
    pub width: u32,
    /// Height of every image.
    pub height: u32,
    /// The reference, 8-bit sRGB RGB.
    pub reference: Vec<u8>,
    /// Per row, 8-bit sRGB RGB.
    pub rows: Vec<Vec<u8>>,
    /// Per row, the angle error per pixel in degrees (NaN outside the object).
    pub errors: Vec<Vec<f32>>,
}

/// A report and its images.
#[derive(Clone, Debug, PartialEq)]
pub struct Trade {
    /// The figures.
    pub report: Report,
    /// The images.
    pub images: Images,
}

/// The renders a trade of `scene` costs, in samples (`width × height × spp` summed over
/// every run of every configuration and the reference), for a caller's limits.
pub fn samples(scene: &Scene, options: &TradeOptions) -> u64 {
    let (configs, _) = configurations(scene);
    let pixels = u64::from(scene.camera().width) * u64::from(scene.camera().height);
    let per_run = pixels.saturating_mul(u64::from(scene.settings().spp));
    per_run
        .saturating_mul(configs.len() as u64)
        .saturating_mul(u64::from(options.runs))
        .saturating_add(pixels.saturating_mul(u64::from(options.reference_spp)))
}

/// Measures every configuration of `scene` (see the module docs).
///
/// Errors: invalid options, a scene no glass shows in, a configuration that cannot be
/// prepared (its error, naming the configuration), [`Error::Interrupted`].
pub fn run(scene: &Scene, limits: &SceneLimits, options: &TradeOptions) -> Result<Trade> {
    if options.runs == 0 {
        return Err(Error::invalid("runs", "must be at least 1"));
    }
    if options.reference_spp == 0 {
        return Err(Error::invalid("reference_spp", "must be at least 1"));
    }
    let stop = &Interrupt::new(options.deadline, options.cancel.clone());
    let (configs, mut notes) = configurations(scene);
    let scenes = configs
        .iter()
        .map(|c| config_scene(scene, c, limits).map_err(|e| in_config(c, e)))
        .collect::<Result<Vec<_>>>()?;
    let total = configs.len() as u64 * u64::from(options.runs) + 1;
    let report = |done: u64| {
        if let Some(p) = &options.progress {
            p(done, total);
        }
    };
    let render_options = RenderOptions {
        directions: true,
        deadline: options.deadline,
        cancel: options.cancel.clone(),
        ..RenderOptions::default()
    };

    // The reference: traced once at `reference_spp`, with the mask of glass pixels.
    let t0 = Instant::now();
    let reference_scene = scene
        .clone()
        .with_refraction(RefractionModel::RayTraced)
        .with_spp(options.reference_spp, limits)?;
    let prepared = Prepared::new(&reference_scene, &render_options)?;
    // `ray-traced` prepares the tracer's scene: it is not built a second time.
    let built;
    let tracer = match prepared.trace_scene() {
        Some(t) => t,
        None => {
            built = raytrace::TraceScene::from_scene(&reference_scene)?;
            &built
        }
    };
    let reference = trace_reference(&reference_scene, tracer, &prepared, stop)?;
    let reference_time = t0.elapsed().as_secs_f64();
    let full_map = prepared.environment().clone();
    report(1);
    let (w, h) = (reference.width as usize, reference.height as usize);
    let mask = glass_mask(
        &reference_scene,
        tracer,
        &Camera::new(reference_scene.camera()),
        stop,
    )?;
    drop(prepared);
    if mask.count() == 0 {
        return Err(Error::invalid(
            "scene",
            "no pixel of the image sees a glass object: there is nothing to trade",
        ));
    }
    let eroded = mask.eroded();
    let reference_srgb = reference.srgb;
    let reference_unit = score::unit_rgb8(&reference_srgb)?;
    let maps = resampled_maps(&full_map, &configs)?;

    // The timed runs, interleaved: run 1 of every configuration, then run 2, ...
    let mut times: Vec<Vec<f64>> = vec![Vec::new(); configs.len()];
    let mut peaks: Vec<Option<u64>> = vec![None; configs.len()];
    // Each configuration is scored from its first run's frame, which is dropped then:
    // only its 8-bit image and its error map are kept for the sheet.
    let mut scored: Vec<Option<Scored>> = vec![None; configs.len()];
    let memory = options.memory.as_deref();
    let mut memory_measured = memory.is_some();
    for run in 0..options.runs {
        for (i, (config, s)) in configs.iter().zip(&scenes).enumerate() {
            stop.check()?;
            let map = maps.iter().find(|(m, _)| *m == config.map).map(|(_, e)| e);
            let reset = memory.is_some_and(|m| m.reset_peak());
            let t = Instant::now();
            let prepared = Prepared::new(s, &render_options).map_err(|e| in_config(config, e))?;
            let prepared = match map {
                Some(env) => prepared.with_environment(env.clone()),
                None => prepared,
            };
            let frame = prepared
                .render(&render_options)
                .map_err(|e| in_config(config, e))?;
            let elapsed = t.elapsed().as_secs_f64();
            let peak = if reset {
                memory.and_then(MemoryProbe::peak_bytes)
            } else {
                None
            };
            if peak.is_none() {
                memory_measured = false;
            }
            peaks[i] = match (peaks[i], peak) {
                (Some(a), Some(b)) => Some(a.max(b)),
                (a, b) => a.or(b),
            };
            times[i].push(elapsed);
            if run == 0 {
                let lenses = (0..s.objects().len())
                    .map(|k| lens_count(prepared.domains(k)))
                    .sum();
                let auto = prepared.auto_plan().map(|plan| AutoRun {
                    plan: plan.clone(),
                    samples: frame.samples,
                });
                drop(prepared);
                let against = Against {
                    directions: &reference.directions,
                    unit: &reference_unit,
                    mask: &mask,
                    eroded: &eroded,
                };
                scored[i] = Some(Scored {
                    auto,
                    ..score_frame(&frame, &against, lenses)?
                });
            }
            report(2 + run as u64 * configs.len() as u64 + i as u64);
        }
    }
    if !memory_measured {
        peaks.iter_mut().for_each(|p| *p = None);
    }

    let mut rows = Vec::with_capacity(configs.len());
    let mut images = Images {
        width: w as u32,
        height: h as u32,
        reference: reference_srgb,
        rows: Vec::new(),
        errors: Vec::new(),
    };
    for (((config, scored), t), peak) in configs.iter().zip(scored).zip(times).zip(peaks) {
        let scored = scored.ok_or(Error::Interrupted("a configuration did not run"))?;
        rows.push(Row {
            config: *config,
            label: config.label(),
            lenses: scored.lenses,
            time: TimeStats::of(t),
            peak_memory_bytes: peak,
            error: scored.error,
            pareto: false,
            auto: scored.auto,
        });
        images.rows.push(scored.srgb);
        images.errors.push(scored.per_pixel);
    }
    let points: Vec<(f64, Option<f64>)> = rows
        .iter()
        .map(|r| (r.time.median_s, Some(r.error.angle.p95_deg)))
        .collect();
    for (r, on) in rows.iter_mut().zip(pareto_front(&points)) {
        r.pareto = on;
    }
    if !memory_measured {
        notes.push("peak memory was not measured here".to_string());
    }
    let settings = scene.settings();
    let report = Report {
        scene: SceneSummary {
            width: scene.camera().width,
            height: scene.camera().height,
            spp: settings.spp,
            objects: scene.objects().len(),
            glass_objects: scene
                .objects()
                .iter()
                .filter(|o| o.is_translucent())
                .count(),
            glass_meshes: scene
                .objects()
                .iter()
                .filter(|o| o.is_translucent() && matches!(o.shape, Shape::Mesh(_)))
                .count(),
            environment: environment_kind(scene.environment()),
            map_resolution: map_resolution(&full_map),
        },
        reference: Reference {
            spp: options.reference_spp,
            object_pixels: mask.count(),
            eroded_pixels: eroded.count(),
            time_s: reference_time,
        },
        runs: options.runs,
        memory_measured,
        rows,
        notes,
    };
    Ok(Trade { report, images })
}

/// A configuration's figures and images, from its first run's frame.
#[derive(Clone)]
struct Scored {
    lenses: usize,
    error: ErrorFigures,
    srgb: Vec<u8>,
    per_pixel: Vec<f32>,
    auto: Option<AutoRun>,
}

/// What a frame is scored against: the reference's directions and image, the object
/// region and its erosion.
struct Against<'a> {
    directions: &'a [[f64; 3]],
    unit: &'a [[f64; 3]],
    mask: &'a Mask,
    eroded: &'a Mask,
}

fn score_frame(frame: &Frame, against: &Against<'_>, lenses: usize) -> Result<Scored> {
    let (angle, per_pixel) = angle_errors(frame, against.directions, against.mask)?;
    let srgb = frame.srgb8();
    let unit = score::unit_rgb8(&srgb)?;
    let (psnr_db, ssim) = if against.eroded.count() == 0 {
        (None, None)
    } else {
        let p = score::psnr(against.unit, &unit, against.eroded)?;
        let s = score::ssim(against.unit, &unit, against.eroded)?;
        (p.db.is_finite().then_some(p.db), Some(s))
    };
    Ok(Scored {
        lenses,
        error: ErrorFigures {
            angle,
            psnr_db,
            ssim,
        },
        srgb,
        per_pixel,
        auto: None,
    })
}

/// The lenses an object's domains refract through: 1 for a fitted or ball lens, each
/// lens of a split mesh, each cap sheet of a mesh under `exact-lens` (one or two a
/// domain).
fn lens_count(domains: &[Domain]) -> usize {
    domains
        .iter()
        .map(|d| match d {
            Domain::Fixed(_) | Domain::Ball(_) => 1,
            Domain::Split(lenses) => lenses.placed().len(),
            Domain::Sheets(sheets) => sheets.len(),
        })
        .sum()
}

/// The error of a configuration, saying which.
fn in_config(config: &Config, e: Error) -> Error {
    match e {
        Error::InvalidParameter { name, message } => Error::InvalidParameter {
            name,
            message: format!("{}: {message}", config.label()),
        },
        Error::Unfittable(m) => Error::Unfittable(format!("{}: {m}", config.label())),
        other => other,
    }
}

fn environment_kind(spec: &EnvironmentSpec) -> &'static str {
    match spec {
        EnvironmentSpec::Grid { .. } => "grid",
        EnvironmentSpec::Cube { .. } => "cube",
        EnvironmentSpec::Equirect { .. } => "equirect",
        EnvironmentSpec::Scene { .. } => "scene",
    }
}

fn map_resolution(env: &Environment) -> usize {
    match env {
        Environment::Cube(c) => c.resolution(),
        Environment::Equirect(e) => e.width(),
    }
}

/// The background resampled to each cube-map resolution the configurations name.
fn resampled_maps(full: &Environment, configs: &[Config]) -> Result<Vec<(MapLevel, Environment)>> {
    let mut out: Vec<(MapLevel, Environment)> = Vec::new();
    for c in configs {
        if let MapLevel::Cube(n) = c.map
            && !out.iter().any(|(m, _)| *m == c.map)
        {
            let cube = match full {
                Environment::Cube(map) => map.resampled(n)?,
                Environment::Equirect(e) => e.to_cube(n)?,
            };
            out.push((c.map, Environment::Cube(cube)));
        }
    }
    Ok(out)
}

/// The traced reference: its sRGB image and its pixel-centre exit directions.
struct Traced {
    width: u32,
    height: u32,
    srgb: Vec<u8>,
    directions: Vec<[f64; 3]>,
}

fn trace_reference(
    scene: &Scene,
    trace: &raytrace::TraceScene,
    prepared: &Prepared,
    stop: &Interrupt,
) -> Result<Traced> {
    let settings = scene.settings();
    let render = raytrace::RenderSettings {
        spp: settings.spp,
        trace: raytrace::TraceOptions {
            max_depth: settings.max_depth,
            fresnel: settings.fresnel,
            ..raytrace::TraceOptions::default()
        },
    };
    let img = raytrace::render_until(
        trace,
        prepared.environment(),
        prepared.camera(),
        &render,
        &|_| {},
        &|| stop.fired(),
    );
    stop.check()?;
    let frame = Frame {
        width: img.width,
        height: img.height,
        color: img.color.iter().map(|c| c.to_array()).collect(),
        directions: None,
        samples: None,
        traced: None,
    };
    Ok(Traced {
        width: img.width,
        height: img.height,
        srgb: frame.srgb8(),
        directions: img.directions.iter().map(|d| [d.x, d.y, d.z]).collect(),
    })
}

/// The pixels whose centre ray first meets a glass object.
fn glass_mask(
    scene: &Scene,
    trace: &raytrace::TraceScene,
    camera: &Camera,
    stop: &Interrupt,
) -> Result<Mask> {
    use rayon::prelude::*;
    let (w, h) = (camera.width, camera.height);
    let (fw, fh) = (f64::from(w), f64::from(h));
    let data: Vec<bool> = (0..u64::from(w) * u64::from(h))
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % u64::from(w)) as f64, (i / u64::from(w)) as f64);
            let dir = camera.direction((x + 0.5) / fw, (y + 0.5) / fh);
            trace.intersect(&camera.origin, &dir).is_some_and(|hit| {
                scene
                    .objects()
                    .get(hit.object)
                    .is_some_and(Object::is_translucent)
            })
        })
        .collect();
    stop.check()?;
    Mask::new(w as usize, h as usize, data)
}

/// The angle statistics over `mask` and the per-pixel angle image (NaN outside).
fn angle_errors(
    frame: &Frame,
    reference: &[[f64; 3]],
    mask: &Mask,
) -> Result<(AngleStats, Vec<f32>)> {
    let dirs = frame
        .directions
        .as_ref()
        .ok_or_else(|| Error::invalid("directions", "the frame has no exit directions"))?;
    if dirs.len() != reference.len() || dirs.len() != mask.as_slice().len() {
        return Err(Error::invalid(
            "directions",
            "the frame and the reference differ in size",
        ));
    }
    let mut angles = Vec::with_capacity(mask.count());
    let mut per_pixel = vec![f32::NAN; dirs.len()];
    for (((d, r), &inside), out) in dirs
        .iter()
        .zip(reference)
        .zip(mask.as_slice())
        .zip(per_pixel.iter_mut())
    {
        if inside {
            let a = score::angle_between(d.map(f64::from), *r).map_or(180.0, f64::to_degrees);
            angles.push(a);
            *out = a as f32;
        }
    }
    Ok((AngleStats::from_degrees(angles)?, per_pixel))
}

/// Which points are on the Pareto front of `(time, error)`, both lower-is-better: a
/// point is on it when no other point is at most as slow and at most as wrong and
/// strictly better in one. A point with a NaN time, or an error that is `None` or NaN,
/// is never on the front and never pushes another off it. Equal points are all on it
/// (none strictly beats the others).
///
/// ```
/// use lensfit::trade::pareto_front;
/// let front = pareto_front(&[(1.0, Some(5.0)), (2.0, Some(1.0)), (3.0, Some(2.0)), (1.5, None)]);
/// assert_eq!(front, vec![true, true, false, false]);
/// ```
pub fn pareto_front(points: &[(f64, Option<f64>)]) -> Vec<bool> {
    let valid = |p: &(f64, Option<f64>)| -> Option<(f64, f64)> {
        let e = p.1?;
        (!p.0.is_nan() && !e.is_nan()).then_some((p.0, e))
    };
    let clean: Vec<Option<(f64, f64)>> = points.iter().map(valid).collect();
    clean
        .iter()
        .map(|p| {
            let Some((t, e)) = *p else {
                return false;
            };
            !clean
                .iter()
                .flatten()
                .any(|&(t2, e2)| t2 <= t && e2 <= e && (t2 < t || e2 < e))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even_runs() {
        assert_eq!(median_sorted(&[1.0, 2.0, 9.0]), 2.0);
        assert_eq!(median_sorted(&[1.0, 2.0, 4.0, 9.0]), 3.0);
        assert!(median_sorted(&[]).is_nan());
        let t = TimeStats::of(vec![3.0, 1.0, 2.0]);
        assert_eq!((t.median_s, t.min_s, t.max_s), (2.0, 1.0, 3.0));
        assert_eq!(t.runs_s, vec![3.0, 1.0, 2.0]);
    }

    #[test]
    fn labels_name_map_and_budget() {
        let c = Config {
            model: RefractionModel::ExactLens,
            map: MapLevel::Cube(50),
            domains: DomainBudget::Scene,
        };
        assert_eq!(c.label(), "exact-lens, map 50²");
        let c = Config {
            map: MapLevel::Full,
            domains: DomainBudget::MaxDomains(16),
            ..c
        };
        assert_eq!(c.label(), "exact-lens, ≤16 domains");
    }
}
