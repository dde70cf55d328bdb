//! `auto`: per object and per lens domain, the cheapest refraction model whose error,
//! measured before the frame, stays within the scene's budget; exact tracing where no
//! model does, and for the rays the chosen model cannot carry.
//!
//! Owns: the budget's default ([`pixel_angle_deg`]), the probes and the choice
//! ([`Plan`], built by `Prepared::new` under `auto`), and what a frame under it reports
//! ([`Carrier`], [`DomainChoice`]). No IO, no serde: the JSON of a plan is `api::auto`'s.
//!
//! **The estimate.** Probe rays — through the pixel centres of a grid over the whole film
//! (at most [`COARSE`]² of them), refined over each glass object's part of the film until
//! it has about [`TARGET`] probes (fewer where many objects share [`probe_cap`]; between
//! pixel centres, down to an eighth of a pixel, for a small object) — are traced exactly
//! through the scene by the ground truth ([`super::raytrace`]: the same tracer, normals
//! and depth bound as `ray-traced`). Each probe that enters a glass object first is then refracted
//! by every candidate model from the exact entry point and shading normal, as the frame
//! will refract it from the z-buffer's, and the angle between the model's exit direction
//! and the traced one is its error there. A probe the model cannot carry (total internal
//! reflection, a miss of the lens's caps) is traced exactly in the frame, so it counts as
//! no error and as traced. A domain's estimate for a model is the 95th percentile (NumPy's
//! linear rule) over its probes; the model is accepted when that is within
//! [`ACCEPT`] of the budget (the margin covers the probes' sampling of the domain).
//!
//! **The candidates**, cheapest first: `none`, `single-interface`, `paraxial-lens` and
//! `exact-lens` (through the domain's lens: a sphere's ball lens, a `lens` shape's own
//! caps, or for a mesh the one lens fitted to it, facing the camera). When none of them
//! carries a glass mesh without a budget of its own, and at least
//! [`SHEETS_ONE_ENTRY`] of its probes' exact paths enter glass once, one more:
//! `exact-lens` through the cap sheets of its separate solids (the fixed `exact-lens`
//! model's way through a mesh, dearer: it leaves through the mesh's own faces), built
//! then and kept only if chosen. `kay-greenberg` bends no ray (its directions are
//! `none`'s, for more work) and is not a candidate. When none is within the budget the
//! domain is traced exactly ([`Carrier::Traced`]): every sample that enters it follows
//! `ray-traced`'s path.
//!
//! **Fresnel.** Under `"fresnel": true` the frame's images hold the light that the
//! glass reflects back inside at each interface after the entry, which the ground truth
//! follows and no candidate does (each reflects only at the entry, from the
//! environment). A probe whose exact path turns more than [`REFLECTED_MAX`] of its light
//! that way counts as 180° off under every candidate that carries it: for glass of
//! index 1.5, whose exit alone reflects 4% inside, that leaves tracing, and the
//! candidates stand where the index is close to 1 or the scene turns Fresnel off.
//!
//! When every glass object of the scene is so ([`surely_traced`]: under Fresnel, an
//! index above 1.134), nothing is probed and the frame is `ray-traced`'s own, built as
//! it is built (no z-buffer, no lens): the plan then says each object is traced, with
//! no probes.
//!
//! **What is built.** The ground truth's scene (a BVH per glass mesh; spheres and lens
//! shapes stay analytic), one lens fitted to a glass mesh (or the lens domains its
//! budget asks for), the cap sheets only as above, and nothing else the frame's
//! candidates do not need.

use std::sync::Arc;

use glam::Vec3 as V3;

use super::camera::Camera;
use super::models::{self, Domain, ExitStatus, FrameDomain, Incidence, to_v3};
use super::raytrace::{self, PathEnd, TraceScene};
use super::scene::{Material, RefractionModel};
use crate::envmap::Environment;
use crate::error::Result;
use crate::interrupt::Interrupt;
use crate::math::Vec3;

/// Probe rays along each side of the whole film, at most.
pub const COARSE: u32 = 64;

/// Probes an object is refined to, about (every pixel of a smaller object).
pub const TARGET: usize = 1024;

/// The refined probes of a frame, over all its glass objects, at most: a quarter of its
/// pixels, or 4 × [`TARGET`] where that is more. A scene of many glass objects shares
/// them, at least [`MIN_PER_OBJECT`] each: the probes never cost more than a share of
/// the frame they plan.
pub fn probe_cap(camera: &Camera) -> usize {
    let pixels = camera.width as usize * camera.height as usize;
    (pixels / 4).max(4 * TARGET)
}

/// The fewest refined probes an object is given (see [`probe_cap`]).
pub const MIN_PER_OBJECT: usize = 64;

/// The share of the budget a model's estimate must stay within to be chosen.
pub const ACCEPT: f64 = 0.8;

/// A sample's cost under each candidate, in units of an exact trace of it (measured on
/// the reference scenes: the lens models cost a tenth of a trace or less). A model is
/// worth choosing while its own cost and that of the rays it hands to the tracer stay
/// below a trace.
const COST: [f64; CANDIDATES.len()] = [0.02, 0.05, 0.05, 0.15];

/// A sample's cost under `exact-lens` through a mesh's cap sheets (it leaves through
/// the mesh's own back faces), in units of an exact trace from the z-buffer's surface
/// (the fallback's): on the render benchmark's 108k-triangle lens, 512², 4 spp, the
/// frame through its sheets took 265–290 ms, traced throughout 333–345 ms.
const SHEETS_COST: f64 = 0.8;

/// The share of an object's probes whose exact path enters glass once, at least, before
/// its cap sheets are built and tried: the sheets carry a ray from its entry to where
/// it leaves (reflecting inside on the way), never into the glass again, so an object
/// that many rays leave and enter again (a thin wall, a cow's legs) is not worth
/// building them for.
pub const SHEETS_ONE_ENTRY: f64 = 0.95;

/// Under Fresnel, the most light a probe's exact path may reflect back inside the glass
/// (at the interfaces after its entry: [`raytrace::PathResult::reflected_inside`]) for
/// a candidate's image there to stand: about an 8-bit code value of a white
/// environment. No candidate follows internal reflections, so where a path reflects
/// more, every candidate that carries it counts as 180° off there.
pub const REFLECTED_MAX: f64 = 1.0 / 255.0;

/// Whether every probe of a glass of this material would reflect more than
/// [`REFLECTED_MAX`] inside, so that `auto` traces it without probing: under Fresnel,
/// every path that leaves the glass reflects at least the normal-incidence reflectance
/// `((n − 1)/(n + 1))²` at its exit (unpolarised reflectance only grows with the angle),
/// and that is over [`REFLECTED_MAX`] for any index above 1.134 (below 0.882): glass,
/// water, every common solid.
pub fn surely_traced(material: &Material, fresnel: bool) -> bool {
    match material {
        Material::Glass(g) => {
            fresnel && crate::optics::snell::fresnel_dielectric(1.0, g.ior, 1.0) > REFLECTED_MAX
        }
        Material::Opaque(_) => false,
    }
}

/// The candidates, cheapest first.
pub const CANDIDATES: [RefractionModel; 4] = [
    RefractionModel::None,
    RefractionModel::SingleInterface,
    RefractionModel::ParaxialLens,
    RefractionModel::ExactLens,
];

/// The angle (degrees) one pixel subtends at the centre of the film: `auto`'s default
/// budget.
///
/// ```
/// use lensfit::render::{auto::pixel_angle_deg, camera::Camera, scene::CameraSpec};
/// use nalgebra::Vector3;
/// let spec = CameraSpec {
///     position: Vector3::new(0.0, 0.0, 5.0), look_at: Vector3::zeros(),
///     up: Vector3::y(), fov_y_deg: 30.0, width: 256, height: 256,
/// };
/// // 2·atan(tan 15° / 256) = 0.11994° (renders/README.md rounds it to fov / height,
/// // 0.117°).
/// assert!((pixel_angle_deg(&Camera::new(&spec)) - 0.11994).abs() < 1e-5);
/// ```
pub fn pixel_angle_deg(camera: &Camera) -> f64 {
    (2.0 * (camera.tan_half_y / f64::from(camera.height.max(1))).atan()).to_degrees()
}

/// How the samples that enter one lens domain leave it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Carrier {
    /// Refracted by this model; the rays it cannot carry are traced exactly.
    Model(RefractionModel),
    /// Traced exactly, as `ray-traced` traces them.
    Traced,
}

impl Carrier {
    /// The model's name, or `ray-traced`.
    pub fn name(self) -> &'static str {
        match self {
            Carrier::Model(m) => m.name(),
            Carrier::Traced => RefractionModel::RayTraced.name(),
        }
    }
}

/// One candidate's measured estimate on a domain's probes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    /// The model.
    pub model: RefractionModel,
    /// 95th percentile of its exit-direction error over the probes (degrees), the
    /// probes it cannot carry counting as exact.
    pub p95_deg: f64,
    /// Mean of the same (degrees).
    pub mean_deg: f64,
    /// The share of the probes it cannot carry (traced exactly in the frame).
    pub traced_share: f64,
    /// `exact-lens` through the mesh's cap sheets rather than its one fitted lens.
    pub sheets: bool,
}

/// What `auto` chose for one lens domain of one glass object, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct DomainChoice {
    /// The object's index in the scene.
    pub object: usize,
    /// The lens domain's index in the object (a mesh's separate solid; 0 otherwise).
    pub domain: usize,
    /// What carries its samples.
    pub carrier: Carrier,
    /// Probe rays that entered it.
    pub probes: usize,
    /// Every candidate's estimate, cheapest first (empty without probes: a domain no
    /// probe saw is traced exactly); for a mesh whose one lens no model carries, last,
    /// `exact-lens` through its cap sheets where its probes entered it once.
    pub estimates: Vec<Estimate>,
    /// The index in `estimates` of the chosen model's (`None` when traced exactly).
    pub pick: Option<usize>,
    /// Under Fresnel, the share of its probes whose exact path reflects more than
    /// [`REFLECTED_MAX`] of its light back inside (0 without Fresnel).
    pub reflected_share: f64,
}

impl DomainChoice {
    /// The chosen model's estimate (`None` when traced exactly).
    pub fn chosen(&self) -> Option<&Estimate> {
        self.pick.and_then(|k| self.estimates.get(k))
    }
}

/// `auto`'s choice for a frame: per glass object and lens domain, its carrier.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// The budget (degrees).
    pub budget_deg: f64,
    /// Whether the budget is the default (one pixel's angle) rather than the scene's.
    pub default_budget: bool,
    /// Probe rays traced.
    pub probes: usize,
    /// One entry per lens domain of every glass object, in object then domain order.
    pub choices: Vec<DomainChoice>,
    /// `carriers[object][domain]`.
    carriers: Vec<Vec<Carrier>>,
}

impl Plan {
    /// What carries the samples of `object`'s lens domain `domain` (traced exactly when
    /// the plan does not know it).
    #[inline]
    pub fn carrier(&self, object: u32, domain: u32) -> Carrier {
        self.carriers
            .get(object as usize)
            .and_then(|d| d.get(domain as usize))
            .copied()
            .unwrap_or(Carrier::Traced)
    }

    /// Whether any lens domain of `object` is carried by a model (and so looks up the
    /// object's environment map): an object traced throughout needs no map of its own.
    pub fn models_any(&self, object: usize) -> bool {
        self.carriers
            .get(object)
            .is_some_and(|d| d.iter().any(|c| matches!(c, Carrier::Model(_))))
    }
}

/// One glass object as the plan sees it.
pub(super) struct PlanObject<'a> {
    pub material: &'a Material,
    /// A point standing for its centre (where a small object is looked for).
    pub center: Vec3,
    /// Its lens domains by id (empty: no lens to refract through).
    pub domains: &'a [Domain],
    /// For a mesh, the lens domain of each triangle (empty: every hit is domain 0).
    pub assignment: &'a [u32],
    /// For a glass mesh of one lens: builds its cap sheets, when its probes ask for them.
    pub sheets: Option<&'a (dyn Fn() -> Result<Domain> + Sync)>,
}

/// What the probes need of the frame.
pub(super) struct PlanInput<'a> {
    pub camera: &'a Camera,
    pub trace: &'a TraceScene,
    pub environment: &'a Environment,
    pub objects: &'a [PlanObject<'a>],
    pub max_depth: u32,
    /// Whether the frame weighs by Fresnel (its images then hold internal reflections).
    pub fresnel: bool,
    pub budget_deg: Option<f64>,
    pub stop: &'a Interrupt,
}

/// One probe ray: a film position, the object and domain it entered, the exact path's
/// direction and surfaces, and the candidates' errors.
struct Probe {
    at: (f64, f64),
    object: usize,
    domain: usize,
    truth: Vec3,
    entries: u32,
    /// Under Fresnel, whether the exact path reflects more than [`REFLECTED_MAX`] inside.
    reflects: bool,
    /// Per candidate: `Some(error in degrees)`, or `None` where the model hands the ray
    /// to the tracer.
    errors: [Option<f64>; CANDIDATES.len()],
}

/// Probes the frame and chooses each domain's carrier; with the plan, the cap sheets
/// that replace the one lens of the objects they were chosen for.
pub(super) fn plan(input: &PlanInput<'_>) -> Result<(Plan, Vec<(usize, Domain)>)> {
    let camera = input.camera;
    let budget_deg = input.budget_deg.unwrap_or_else(|| pixel_angle_deg(camera));
    let positions = probe_positions(input)?;
    input.stop.check()?;
    let frames: Vec<Vec<FrameDomain>> = input
        .objects
        .iter()
        .map(|o| {
            o.domains
                .iter()
                .map(|d| FrameDomain::new(d, &camera.origin))
                .collect()
        })
        .collect();
    let probes: Vec<Probe> = {
        use rayon::prelude::*;
        positions
            .par_iter()
            .filter_map(|&at| {
                if input.stop.fired() {
                    return None;
                }
                probe(input, &frames, at)
            })
            .collect()
    };
    input.stop.check()?;
    let mut choices = Vec::new();
    let mut replaced = Vec::new();
    let mut carriers = Vec::with_capacity(input.objects.len());
    for (i, obj) in input.objects.iter().enumerate() {
        let Material::Glass(_) = obj.material else {
            carriers.push(Vec::new());
            continue;
        };
        let n = obj.domains.len().max(1);
        let mut row = Vec::with_capacity(n);
        for d in 0..n {
            let mine: Vec<&Probe> = probes
                .iter()
                .filter(|p| p.object == i && p.domain == d)
                .collect();
            let has_lens = obj.domains.get(d).is_some();
            let mut estimates: Vec<Estimate> = if mine.is_empty() {
                Vec::new()
            } else {
                CANDIDATES
                    .iter()
                    .enumerate()
                    .filter(|(_, m)| has_lens || !is_lens_model(**m))
                    .map(|(k, &model)| estimate(model, mine.iter().map(|p| p.errors[k])))
                    .collect()
            };
            let mut pick = cheapest(&estimates, budget_deg);
            let once = share(mine.iter().filter(|p| p.entries == 1).count(), mine.len());
            let reflected_share = share(mine.iter().filter(|p| p.reflects).count(), mine.len());
            // The sheets follow no internal reflection either: not worth building where
            // more than 5% of the probes would count as 180° off through them.
            if let Some(build) = obj.sheets.filter(|_| {
                pick.is_none() && n == 1 && once >= SHEETS_ONE_ENTRY && reflected_share <= 0.05
            }) {
                let sheets = build()?;
                input.stop.check()?;
                estimates.push(through_sheets(input, &sheets, &mine));
                pick = cheapest(&estimates, budget_deg);
                if pick.is_some() {
                    replaced.push((i, sheets));
                }
            }
            let carrier = pick
                .and_then(|k| estimates.get(k))
                .map_or(Carrier::Traced, |e| Carrier::Model(e.model));
            row.push(carrier);
            choices.push(DomainChoice {
                object: i,
                domain: d,
                carrier,
                probes: mine.len(),
                estimates,
                pick,
                reflected_share,
            });
        }
        carriers.push(row);
    }
    let plan = Plan {
        budget_deg,
        default_budget: input.budget_deg.is_none(),
        probes: probes.len(),
        choices,
        carriers,
    };
    Ok((plan, replaced))
}

/// The plan when every glass object is [`surely_traced`]: each traced throughout, without
/// probes (its `reflected_share` 1: every probe would reflect too much inside).
pub(super) fn traced_plan(materials: &[&Material], budget_deg: f64, default_budget: bool) -> Plan {
    let mut choices = Vec::new();
    let carriers = materials
        .iter()
        .enumerate()
        .map(|(i, m)| match m {
            Material::Glass(_) => {
                choices.push(DomainChoice {
                    object: i,
                    domain: 0,
                    carrier: Carrier::Traced,
                    probes: 0,
                    estimates: Vec::new(),
                    pick: None,
                    reflected_share: 1.0,
                });
                vec![Carrier::Traced]
            }
            Material::Opaque(_) => Vec::new(),
        })
        .collect();
    Plan {
        budget_deg,
        default_budget,
        probes: 0,
        choices,
        carriers,
    }
}

/// `k / n`, 0 for none.
fn share(k: usize, n: usize) -> f64 {
    if n == 0 { 0.0 } else { k as f64 / n as f64 }
}

/// The index of the cheapest estimate within the budget that costs less than a trace.
fn cheapest(estimates: &[Estimate], budget_deg: f64) -> Option<usize> {
    estimates
        .iter()
        .enumerate()
        .filter(|(_, e)| e.p95_deg <= ACCEPT * budget_deg)
        .map(|(k, e)| (k, cost(e)))
        .filter(|(_, c)| *c < 1.0)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(k, _)| k)
}

/// A sample's expected cost under an estimate's model, the rays it hands over included
/// (a trace is 1).
fn cost(e: &Estimate) -> f64 {
    let own = if e.sheets {
        SHEETS_COST
    } else {
        CANDIDATES
            .iter()
            .position(|&m| m == e.model)
            .and_then(|k| COST.get(k))
            .copied()
            .unwrap_or(1.0)
    };
    own + e.traced_share
}

/// `exact-lens`'s estimate through `sheets` on an object's probes: each refracted
/// again from its exact entry, and compared with its exact path.
fn through_sheets(input: &PlanInput<'_>, sheets: &Domain, mine: &[&Probe]) -> Estimate {
    use rayon::prelude::*;
    let frame = FrameDomain::new(sheets, &input.camera.origin);
    let errors: Vec<Option<f64>> = mine
        .par_iter()
        .map(|p| {
            at_entry(input, p.at, |_, inc| {
                let model = RefractionModel::ExactLens;
                let (exit, status) =
                    models::exit_direction(model, Some((sheets, &frame)), inc, input.max_depth);
                carried(status).then(|| error_deg(exit, &p.truth, p.reflects))
            })
            .flatten()
        })
        .collect();
    Estimate {
        sheets: true,
        ..estimate(RefractionModel::ExactLens, errors.into_iter())
    }
}

fn is_lens_model(m: RefractionModel) -> bool {
    matches!(
        m,
        RefractionModel::ParaxialLens | RefractionModel::ExactLens
    )
}

/// A candidate's estimate over its errors (`None`: traced exactly, no error).
fn estimate(model: RefractionModel, errors: impl Iterator<Item = Option<f64>>) -> Estimate {
    let mut traced = 0usize;
    let mut angles: Vec<f64> = errors
        .map(|e| match e {
            Some(a) => a,
            None => {
                traced += 1;
                0.0
            }
        })
        .collect();
    angles.sort_by(f64::total_cmp);
    let n = angles.len().max(1) as f64;
    Estimate {
        model,
        p95_deg: super::score::percentile_sorted(&angles, 95.0),
        mean_deg: angles.iter().sum::<f64>() / n,
        traced_share: traced as f64 / n,
        sheets: false,
    }
}

/// The film positions probed (pixels from the top-left corner): the centres of a grid
/// of pixels over the film, at most [`COARSE`] a side; then, for each glass object met
/// fewer than [`TARGET`] times (fewer where many share [`probe_cap`]), a finer grid over
/// the box of its hits (grown by a coarse step, and around its projected centre, so
/// that an object between the coarse probes is found) spaced for about that many hits
/// on it, down to an eighth of a pixel (a
/// small object is probed between the pixel centres, where a frame's samples fall).
/// Sorted, without repeats.
fn probe_positions(input: &PlanInput<'_>) -> Result<Vec<(f64, f64)>> {
    use rayon::prelude::*;
    let camera = input.camera;
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let stride = camera.width.max(camera.height).div_ceil(COARSE).max(1);
    let step = f64::from(stride);
    let coarse: Vec<(f64, f64)> = (0..camera.height)
        .step_by(stride as usize)
        .flat_map(|y| {
            (0..camera.width)
                .step_by(stride as usize)
                .map(move |x| (f64::from(x) + 0.5, f64::from(y) + 0.5))
        })
        .collect();
    let first: Vec<Option<usize>> = coarse
        .par_iter()
        .map(|&at| first_glass(input, at))
        .collect();
    let mut out = coarse.clone();
    let glass = input
        .objects
        .iter()
        .filter(|o| matches!(o.material, Material::Glass(_)))
        .count();
    let target = (probe_cap(camera) / glass.max(1)).clamp(MIN_PER_OBJECT, TARGET);
    for (i, obj) in input.objects.iter().enumerate() {
        if !matches!(obj.material, Material::Glass(_)) {
            continue;
        }
        let hits: Vec<(f64, f64)> = coarse
            .iter()
            .zip(&first)
            .filter(|(_, o)| **o == Some(i))
            .map(|(p, _)| *p)
            .collect();
        if hits.len() >= target {
            continue;
        }
        let centre = camera.to_camera(&obj.center);
        let seen = (centre.z > 0.0).then(|| camera.project(&centre));
        let Some((x0, x1, y0, y1)) = hits.iter().chain(seen.iter()).fold(None, |b, &(x, y)| {
            Some(match b {
                None => (x, x, y, y),
                Some((a, b, c, d)) => (
                    f64::min(a, x),
                    f64::max(b, x),
                    f64::min(c, y),
                    f64::max(d, y),
                ),
            })
        }) else {
            continue;
        };
        let (x0, x1) = ((x0 - step).max(0.0), (x1 + step).min(w));
        let (y0, y1) = ((y0 - step).max(0.0), (y1 + step).min(h));
        if !(x1 > x0 && y1 > y0) {
            continue;
        }
        // The object's share of the box, from the coarse hits (a quarter when it was
        // found between them), and the spacing that gives it about `target` probes.
        let area = (x1 - x0) * (y1 - y0);
        let share = (hits.len() as f64 * step * step / area).clamp(0.25, 1.0);
        let fine = (area * share / target as f64).sqrt().clamp(0.125, step);
        let (nx, ny) = (((x1 - x0) / fine) as usize, ((y1 - y0) / fine) as usize);
        for j in 0..ny.max(1) {
            for k in 0..nx.max(1) {
                out.push((x0 + (k as f64 + 0.5) * fine, y0 + (j as f64 + 0.5) * fine));
            }
        }
        input.stop.check()?;
    }
    out.sort_unstable_by(|a, b| a.1.total_cmp(&b.1).then(a.0.total_cmp(&b.0)));
    out.dedup();
    Ok(out)
}

/// The glass object the camera ray through film position `at` meets first, if any.
fn first_glass(input: &PlanInput<'_>, at: (f64, f64)) -> Option<usize> {
    let c = input.camera;
    let hit = input
        .trace
        .intersect(&c.origin, &c.pixel_direction(at.0, at.1))?;
    let obj = input.objects.get(hit.object)?;
    matches!(obj.material, Material::Glass(_)).then_some(hit.object)
}

/// The probe through film position `at`: `None` unless it enters glass first.
fn probe(input: &PlanInput<'_>, frames: &[Vec<FrameDomain>], at: (f64, f64)) -> Option<Probe> {
    let c = input.camera;
    let options = raytrace::TraceOptions {
        max_depth: input.max_depth,
        fresnel: false,
        ..raytrace::TraceOptions::default()
    };
    at_entry(input, at, |entered, inc| {
        let dir = c.pixel_direction(at.0, at.1);
        let truth = raytrace::trace(input.trace, input.environment, c.origin, dir, &options);
        if truth.end == PathEnd::DepthLimit {
            // No direction to compare with: the path never left.
            return None;
        }
        let obj = input.objects.get(entered.object)?;
        let domain = if obj.assignment.is_empty() {
            0
        } else {
            obj.assignment.get(entered.part).copied()? as usize
        };
        let placed = obj.domains.get(domain).zip(
            frames
                .get(entered.object)
                .and_then(|f: &Vec<FrameDomain>| f.get(domain)),
        );
        let reflects = input.fresnel && truth.reflected_inside > REFLECTED_MAX;
        let mut errors = [None; CANDIDATES.len()];
        for (e, &model) in errors.iter_mut().zip(&CANDIDATES) {
            let (exit, status) = models::exit_direction(model, placed, inc, input.max_depth);
            *e = carried(status).then(|| error_deg(exit, &truth.final_direction, reflects));
        }
        Some(Probe {
            at,
            object: entered.object,
            domain,
            truth: truth.final_direction,
            entries: truth.entries,
            reflects,
            errors,
        })
    })
    .flatten()
}

/// Where the camera ray through a film position enters glass first.
struct Entered {
    /// The object's index.
    object: usize,
    /// The triangle's index in its mesh (0 for an analytic shape).
    part: usize,
}

/// `f` of the incidence of the camera ray through film position `at` at the glass it
/// meets first, as a frame's z-buffer gives it (`None` unless that is glass): the exact
/// entry point and the shading normal, facing the ray.
fn at_entry<R>(
    input: &PlanInput<'_>,
    at: (f64, f64),
    f: impl FnOnce(&Entered, &Incidence<'_>) -> R,
) -> Option<R> {
    let c = input.camera;
    let dir = c.pixel_direction(at.0, at.1);
    let hit = input.trace.intersect(&c.origin, &dir)?;
    let Material::Glass(glass) = input.objects.get(hit.object)?.material else {
        return None;
    };
    let d32 = to_v3(&dir);
    let n = to_v3(&hit.shading_normal);
    let n = if n.dot(d32) > 0.0 { -n } else { n };
    let normal = || n;
    let entry = || hit.point;
    let inc = Incidence {
        origin: &c.origin,
        dir: d32,
        normal: &normal,
        entry: &entry,
        ior: glass.ior,
    };
    let entered = Entered {
        object: hit.object,
        part: hit.part as usize,
    };
    Some(f(&entered, &inc))
}

/// Whether a model's status lets its direction stand under `auto` (`false`: total
/// internal reflection or a miss of the caps, and the ray is traced exactly).
#[inline]
pub(super) fn carried(status: ExitStatus) -> bool {
    status == ExitStatus::Ok
}

/// A candidate's error on a probe it carries: the angle from its exit direction to the
/// exact one, or 180° where the exact path reflects too much light inside (`reflects`).
fn error_deg(exit: V3, truth: &Vec3, reflects: bool) -> f64 {
    if reflects {
        180.0
    } else {
        angle_deg(exit, truth)
    }
}

fn angle_deg(a: V3, b: &Vec3) -> f64 {
    let a = models::to_f64(a);
    super::score::angle_between([a.x, a.y, a.z], [b.x, b.y, b.z]).map_or(180.0, f64::to_degrees)
}

/// Shared handle on a plan, as a frame reads it.
pub(super) type SharedPlan = Arc<Plan>;
