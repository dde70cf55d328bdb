//! Lens domains (Sec. 6, Fig. 6 of the paper): a mesh split into edge-connected
//! domains, each approximated by its own lens, under an error budget — as few
//! domains as the budget allows.
//!
//! Owns: the [`Budget`] (an optical tolerance in radians, an optional geometric one,
//! a limit on the count), [`decompose`] and its [`Decomposition`] (one [`Domain`] per
//! region with its lens, kind, errors and whether it meets the budget, and the
//! face → domain assignment), the optical error estimate ([`optical`]) and the
//! multi-lens refraction through the domains ([`refract`]). Does no IO; the preview
//! image of the domains is drawn by [`crate::render::preview`].
//!
//! Contact points: [`crate::fit::fit_faces`] fits each domain; [`crate::mesh::adjacency`]
//! and [`crate::mesh::components`] give the face graph; [`crate::optics`] refracts
//! ([`crate::optics::snell`] in the error estimate, Procedure 1 in [`refract`]);
//! [`crate::api::fit`] serialises the result for `lensfit fit` and `POST /v1/lenses`.
//!
//! # The error of a domain
//!
//! Each face is compared with the domain's lens ([`optical::compare`]): the part of
//! the lens that explains it (surface 1, surface 2 or the rim cylinder), its distance
//! to it, and the estimated deviation `δ` of the rays the lens is fitted for (the
//! bundle along its axis) — how differently the fitted lens bends them from the true
//! face, from the face's normal and position residuals (the derivation is in
//! [`optical`]'s docs, checked there against exact traces). A domain's optical error
//! is the deviation `δ` that 95% of the bundle's flux stays within, each face weighted
//! by its area projected on the lens plane (`A·|n·axis|`: faces along the axis let no
//! axial light through) times the Fresnel transmittance of the fitted lens there; its
//! geometric error is the distance to the lens that 95% of its area stays within,
//! relative to the size (bounding-box diagonal) of the connected part of the mesh it
//! belongs to. [`DomainError`] also reports the RMS and largest values.
//!
//! # The algorithm
//!
//! Each connected part of the mesh starts as one domain (domains never join separate
//! parts: a domain must be edge-connected). Then a domain outside the budget is split
//! in two — the one with the highest error ratio times the square root of its share
//! of the area, so that a large poorly fitted region goes before a sliver that is
//! only worse by ratio — along the best of several cuts in its lens plane; the two
//! halves are grown again from their best-fitting faces by a priority flood over the
//! face graph (so the new boundary follows creases and curvature changes rather than
//! the cut), the new domains and their neighbours are refined by Lloyd iterations
//! over lens proxies in the manner of Variational Shape Approximation
//! (Cohen-Steiner, Alliez & Desbrun 2004), and a merge pass joins two adjacent
//! domains that fit as one to split the worst one instead. It stops when every domain
//! meets the budget, at [`Budget::max_domains`], or when the domains still outside the
//! budget are too small to split; then adjacent domains whose union still meets the
//! budget join, so that no more domains are kept than the budget needs.
//! [`Decomposition::stopped`] says which of these ended it. The details, and why the
//! search's count can only fall as the tolerance grows, are in the engine's docs
//! (`engine.rs`). The result is deterministic: the same input gives the same output
//! on any number of threads.
//!
//! A domain whose faces all face one way (an open sheet, one side of a thin shell, or
//! a piece of one side of a closed solid) has no second surface: it is reported as
//! [`DomainKind::Shell`], fitted with one surface (`rho1 = rho2`, `thickness = 0`)
//! rather than with an invented second face. Its error is that of the one refraction
//! the axial light makes there: entering the glass, or leaving it where its outward
//! normals face downstream ([`optical`]). [`refract`] crosses it as that one surface,
//! so that the front and back shells of a solid that a ray meets one after the other
//! refract it as the thick lens they bound. A closed solid split finely has mostly
//! shells: only a domain that reaches around the solid's rim holds both of its sides.
//!
//! Real scanned or coarse meshes often cannot meet a tight tolerance with a few
//! hundred domains: the shading normals of the triangles of a 1000-triangle model, or
//! the noise of a face scan, already differ from any sphere by more than the
//! tolerance allows, and where the light leaves the glass steeply (near total internal
//! reflection) a small normal error turns the ray a long way. The search then stops at
//! the limit or at domains too small to split and says so ([`Stopped::MaxDomains`],
//! [`Stopped::Resolution`]), with each domain's own error.
//!
//! ```
//! use lensfit::decompose::{decompose, Budget};
//! use lensfit::mesh::r#gen::{self, LensSpec};
//! let spec = LensSpec { rho1: 0.5, rho2: -0.25, thickness: 0.6, aperture: 1.0 };
//! let mesh = r#gen::lens(&spec, 16, 32).unwrap();
//! let d = decompose(&mesh, &Budget::default()).unwrap();
//! assert_eq!(d.domains.len(), 1);
//! assert!(d.domains[0].meets_budget);
//! // Within 1% of the true curvature (the lens is tessellated: 16 rings, 32 segments).
//! let rho1 = d.domains[0].fit.lens.rho1;
//! assert!((rho1 - 0.5).abs() < 0.005, "rho1 = {rho1}");
//! ```

mod engine;
mod model;
pub mod optical;
pub mod refract;

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::fit::{FitConfig, LensFit};
use crate::interrupt::Interrupt;
use crate::mesh::{Mesh, adjacency, components, triangle_areas, triangle_normals};
use engine::{EngineConfig, RegionModel};
use model::{Elements, FINAL_SAMPLE, LensModel, PatchGraph, Proxy, patches};

/// How much error a domain may have, and how many domains there may be.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Budget {
    /// The largest optical error of a domain, in radians: the deviation of the axial
    /// rays that 95% of the flux through it stays within (see the module docs). `> 0`;
    /// `f64::INFINITY` sets no optical limit. Default [`Budget::DEFAULT_TOLERANCE`].
    pub tolerance: f64,
    /// The largest geometric error of a domain, as a fraction of the size of its part
    /// of the mesh (the distance to its lens that 95% of its area stays within, over the
    /// part's bounding-box diagonal); `None` sets no geometric limit (the default).
    pub geometric: Option<f64>,
    /// At most this many domains (`≥ 1`, and at least the number of connected parts
    /// of the mesh). Default [`Budget::DEFAULT_MAX_DOMAINS`].
    pub max_domains: usize,
}

impl Budget {
    /// The default optical tolerance: 0.01 rad (0.57°), about one texel of a
    /// 160-pixel cube-map face (90° / 160 ≈ 0.0098 rad): a refraction error below what
    /// an environment-map lookup resolves.
    pub const DEFAULT_TOLERANCE: f64 = 0.01;
    /// The default limit on the number of domains: room for the separate solids of a
    /// scene export (a vase of flowers holds 72) and a few domains each.
    pub const DEFAULT_MAX_DOMAINS: usize = 256;

    /// Checks every field; the error names the offending one.
    ///
    /// ```
    /// use lensfit::decompose::Budget;
    /// assert!(Budget::default().validate().is_ok());
    /// let bad = Budget { tolerance: -1.0, ..Budget::default() };
    /// assert!(bad.validate().unwrap_err().to_string().contains("tolerance"));
    /// ```
    pub fn validate(&self) -> Result<()> {
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return Err(Error::invalid(
                "tolerance",
                format!(
                    "must be a finite positive angle in radians, got {}",
                    self.tolerance
                ),
            ));
        }
        if let Some(g) = self.geometric {
            if !(g.is_finite() && g > 0.0) {
                return Err(Error::invalid(
                    "geometric_tolerance",
                    format!("must be a finite positive fraction of the object's size, got {g}"),
                ));
            }
        }
        if self.max_domains == 0 {
            return Err(Error::invalid("max_domains", "must be at least 1"));
        }
        Ok(())
    }
}

impl Default for Budget {
    /// [`Budget::DEFAULT_TOLERANCE`], no geometric limit, [`Budget::DEFAULT_MAX_DOMAINS`].
    fn default() -> Budget {
        Budget {
            tolerance: Budget::DEFAULT_TOLERANCE,
            geometric: None,
            max_domains: Budget::DEFAULT_MAX_DOMAINS,
        }
    }
}

/// What a domain is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DomainKind {
    /// A solid piece with two surfaces: a thick lens.
    Lens,
    /// One surface only (an open sheet, or one side of a shell): fitted with a single
    /// surface, `rho1 = rho2`, `thickness = 0`.
    Shell,
}

impl DomainKind {
    /// `"lens"` or `"shell"`.
    pub fn name(self) -> &'static str {
        match self {
            DomainKind::Lens => "lens",
            DomainKind::Shell => "shell",
        }
    }
}

/// How far a domain's lens is from its faces (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DomainError {
    /// The optical error the budget's tolerance bounds: the deviation of the axial
    /// rays that 95% of the flux through the domain stays within, radians.
    pub optical: f64,
    /// Flux-weighted RMS deviation of the axial rays, radians.
    pub optical_rms: f64,
    /// Largest deviation of a face that the axial bundle meets at less than 84° from
    /// its normal (`|n·axis| ≥ 0.1`), radians.
    pub optical_max: f64,
    /// The geometric error the budget's geometric tolerance bounds: the distance to
    /// the lens that 95% of the domain's area stays within, over the size of its part
    /// of the mesh.
    pub geometric: f64,
    /// Area-weighted RMS distance of the faces to the lens, world units.
    pub geometric_rms: f64,
    /// Largest distance of a face (its centroid) to the lens, world units.
    pub geometric_max: f64,
}

/// One lens domain.
#[derive(Clone, Debug, PartialEq)]
pub struct Domain {
    /// Index of the domain in [`Decomposition::domains`].
    pub id: usize,
    /// Its triangles, ascending.
    pub faces: Vec<u32>,
    /// Its lens and the fit's evidence.
    pub fit: LensFit,
    /// Lens or shell.
    pub kind: DomainKind,
    /// Its errors.
    pub error: DomainError,
    /// Whether the errors are within the budget.
    pub meets_budget: bool,
    /// The outward normals of its faces (by their winding) point along its lens's
    /// axis, on the whole (area-weighted): for a shell of a solid, light along the axis
    /// leaves the glass there rather than entering it.
    pub outward_along_axis: bool,
}

/// A mesh split into lens domains.
#[derive(Clone, Debug, PartialEq)]
pub struct Decomposition {
    /// The domains, ordered by their smallest triangle.
    pub domains: Vec<Domain>,
    /// For each triangle of the mesh, the index of its domain.
    pub assignment: Vec<u32>,
    /// Why the search stopped; [`Domain::meets_budget`] says which domains are outside.
    pub stopped: Stopped,
}

/// Why a decomposition has the domains it has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stopped {
    /// Every domain meets the budget.
    Budget,
    /// The search reached [`Budget::max_domains`] with some domain still outside the
    /// budget: a larger limit (or a looser tolerance) would split further.
    MaxDomains,
    /// Every domain still outside the budget is too small to split (fewer than 16
    /// triangles or patches), or no cut of it fits on both sides: the mesh is too
    /// coarse or too noisy for the tolerance, whatever the limit.
    Resolution,
}

impl Stopped {
    /// `"budget"`, `"max_domains"` or `"resolution"`.
    pub fn name(self) -> &'static str {
        match self {
            Stopped::Budget => "budget",
            Stopped::MaxDomains => "max_domains",
            Stopped::Resolution => "resolution",
        }
    }
}

impl Decomposition {
    /// Whether every domain meets the budget.
    pub fn meets_budget(&self) -> bool {
        self.domains.iter().all(|d| d.meets_budget)
    }

    /// The budget's [`Budget::max_domains`] stopped the splitting while some domain was
    /// still outside the budget ([`Stopped::MaxDomains`]).
    pub fn limited(&self) -> bool {
        self.stopped == Stopped::MaxDomains
    }
}

/// Splits `mesh` into lens domains under `budget`, fitting lenses of the mesh's own
/// index of refraction (1.5 when it names none) with no incident direction.
///
/// Errors: [`Error::InvalidParameter`] for a bad budget or a `max_domains` below the
/// number of connected parts; fit errors of a part that cannot be fitted at all.
pub fn decompose(mesh: &Mesh, budget: &Budget) -> Result<Decomposition> {
    let cfg = FitConfig::new(mesh.ior().unwrap_or(1.5), None)?;
    decompose_with(mesh, budget, &cfg)
}

/// [`decompose`] with explicit fit settings (index of refraction, incident direction,
/// solver).
pub fn decompose_with(mesh: &Mesh, budget: &Budget, cfg: &FitConfig) -> Result<Decomposition> {
    decompose_until(mesh, budget, cfg, &Interrupt::default())
}

/// [`decompose_with`], ending in [`Error::Interrupted`] soon after `stop` fires (the
/// search checks it at its loop heads).
pub fn decompose_until(
    mesh: &Mesh,
    budget: &Budget,
    cfg: &FitConfig,
    stop: &Interrupt,
) -> Result<Decomposition> {
    budget.validate()?;
    let parts = components(mesh);
    if parts.len() > budget.max_domains {
        return Err(Error::invalid(
            "max_domains",
            format!(
                "the mesh has {} separate parts and a domain cannot span two of them; \
                 max_domains is {}",
                parts.len(),
                budget.max_domains
            ),
        ));
    }
    let graph = adjacency(mesh);
    let faces = Elements::faces(mesh, &parts, &graph);
    let n = faces.len();
    let engine_cfg = EngineConfig {
        max_regions: budget.max_domains,
        lloyd_iterations: LLOYD_ITERATIONS,
        min_region_faces: MIN_DOMAIN_FACES,
        merge_attempts: MERGE_ATTEMPTS,
        refine_neighbours: false,
    };
    let (face_model, part) = if n > PATCH_FACES * PATCHES {
        // Search over patches, then refine the boundaries face by face.
        let (patch_of, members) = patches(&graph, &faces, n.div_ceil(PATCHES));
        let patch_graph = PatchGraph::new(&graph, &patch_of, &members);
        // The parts as patches, in the order of their first patch, with their index.
        let mut initial: Vec<(Vec<u32>, usize)> = parts
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let mut v: Vec<u32> = p.iter().map(|&f| patch_of[f as usize]).collect();
                v.sort_unstable();
                v.dedup();
                (v, k)
            })
            .collect();
        initial.sort_by_key(|v| v.0[0]);
        let patch_el = faces.patches(members);
        let patch_model = LensModel::new(mesh, cfg, budget, patch_el).interruptible(stop);
        let face_model = LensModel::new(mesh, cfg, budget, faces).interruptible(stop);
        // A patch stands for its faces by its centroid, which lies off a curved surface
        // by the faces' sag: the patches overestimate a smooth part's error. A part
        // whose one lens meets the budget face by face is not searched at all.
        let frozen: Vec<bool> = initial
            .par_iter()
            .map(|&(_, k)| {
                let mut tris = parts[k].clone();
                tris.sort_unstable();
                // The search's own fit (on a sample of the faces), judged on a sample of
                // them; the full fit, judged on every face, where that comes close.
                let Ok(quick) = face_model.refit(&tris, None) else {
                    return false;
                };
                let (e, meets) = face_model.judge(&quick, &model::sample(&tris, FINAL_SAMPLE));
                meets
                    || (face_model.ratio(&e) < FULL_FIT_RATIO
                        && face_model
                            .fit_all(&tris, Some(&quick))
                            .is_ok_and(|p| face_model.judge(&p, &tris).1))
            })
            .collect();
        let initial: Vec<Vec<u32>> = initial.into_iter().map(|(v, _)| v).collect();
        stop.check()?;
        let coarse =
            engine::partition_frozen(&patch_model, &patch_graph, initial, &frozen, engine_cfg)?;
        stop.check()?;
        let mut regions: Vec<(Vec<u32>, Proxy)> = coarse
            .regions
            .into_iter()
            .map(|r| (Vec::new(), r.proxy))
            .collect();
        for (f, &p) in patch_of.iter().enumerate() {
            regions[coarse.labels[p as usize] as usize].0.push(f as u32);
        }
        let mut part = engine::refine(&face_model, &graph, regions, REFINE_ITERATIONS);
        part.limited = coarse.limited;
        (face_model, part)
    } else {
        let face_model = LensModel::new(mesh, cfg, budget, faces).interruptible(stop);
        let part = engine::partition(&face_model, &graph, parts, engine_cfg)?;
        (face_model, part)
    };
    stop.check()?;
    let (normals, areas) = (triangle_normals(mesh), triangle_areas(mesh));
    // The search's proxies were fitted on samples: fit every domain in full.
    let count = part.regions.len();
    let domains: Vec<Domain> = part
        .regions
        .into_par_iter()
        .enumerate()
        .map(|(id, r)| {
            // The full fit, or the search's proxy (fitted on a sample) where the full fit
            // misses the budget and that is better over every face (the full fit
            // compares its candidates on a sample).
            let searched = face_model.judge(&r.proxy, &r.faces);
            let (proxy, (error, meets_budget)) = match face_model.fit_all(&r.faces, Some(&r.proxy))
            {
                Ok(p) => {
                    let full = face_model.judge(&p, &r.faces);
                    if full.1 || face_model.ratio(&full.0) <= face_model.ratio(&searched.0) {
                        (p, full)
                    } else {
                        (r.proxy, searched)
                    }
                }
                Err(_) => (r.proxy, searched),
            };
            let axis = proxy.fit.lens.axis();
            let flux: f64 = r
                .faces
                .iter()
                .filter_map(|&f| Some(areas.get(f as usize)? * normals.get(f as usize)?.dot(&axis)))
                .sum();
            Domain {
                id,
                meets_budget,
                fit: proxy.fit,
                kind: proxy.kind,
                error,
                faces: r.faces,
                outward_along_axis: flux > 0.0,
            }
        })
        .collect();
    let stopped = if domains.iter().all(|d| d.meets_budget) {
        Stopped::Budget
    } else if part.limited || count >= budget.max_domains {
        Stopped::MaxDomains
    } else {
        Stopped::Resolution
    };
    Ok(Decomposition {
        domains,
        assignment: part.labels,
        stopped,
    })
}

/// A part whose sampled fit is within this factor of the budget is fitted in full to
/// see whether one lens meets it.
const FULL_FIT_RATIO: f64 = 4.0;
/// Lloyd iterations after each split.
const LLOYD_ITERATIONS: usize = 3;
/// Lloyd iterations of the face-by-face refinement after a search over patches.
const REFINE_ITERATIONS: usize = 2;
/// Domains with fewer than twice this many elements are not split.
const MIN_DOMAIN_FACES: usize = 8;
/// Merge-and-resplit attempts after each split.
const MERGE_ATTEMPTS: usize = 0;
/// Meshes of more than `PATCH_FACES × PATCHES` triangles are searched over about
/// `PATCHES` patches.
const PATCHES: usize = 4096;
/// See [`PATCHES`].
const PATCH_FACES: usize = 2;
