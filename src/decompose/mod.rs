//! Lens domains (Sec. 6, Fig. 6 of the paper): a mesh split into edge-connected
//! domains, each approximated by its own lens, under an error budget — as few
//! domains as the budget allows.
//!
//! Owns: the [`Budget`] (an optical tolerance in radians, an optional geometric one,
//! a limit on the count), [`decompose`] and its [`Decomposition`] (one [`Domain`] per
//! region with its lens, kind, errors and whether it meets the budget, and the
//! face → domain assignment), the way out of the glass through the domains' caps
//! ([`sheet`]), the probe rays the domains are judged on ([`probe`]), and the
//! multi-lens refraction of a camera ray through the domains ([`refract`], for the
//! paraxial model). Does no IO; the preview image of the domains is drawn by
//! [`crate::render::preview`].
//!
//! Contact points: [`crate::fit::fit_faces`] fits each domain;
//! [`crate::mesh::adjacency`] and [`crate::mesh::components`] give the face graph;
//! [`crate::mesh::bvh`] traces the probes; [`crate::optics`] refracts;
//! [`crate::api::fit`] serialises the result for `lensfit fit` and `POST /v1/lenses`.
//!
//! In short: each separate solid starts as one domain, and the domain outside the
//! budget that carries the most error is split in two while that lowers the error.
//! A domain's error is measured on probe rays traced exactly through the mesh, then
//! let out again through the domains' caps — quadric height fields over the sheets
//! of their faces — as `exact-lens` lets a pixel's ray out. The whole algorithm (the
//! probes, the caps, the error of a domain, the search and when it stops) is written
//! up in `docs/decompose.md` at the root of the repository.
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

pub mod probe;
pub mod refract;
pub mod sheet;
mod split;

use crate::error::{Error, Result};
use crate::fit::{FitConfig, LensFit};
use crate::interrupt::Interrupt;
use crate::math::Vec3;
use crate::mesh::bvh::TriangleMesh;
use crate::mesh::{Mesh, NormalOptions, adjacency, components, shading_normals};
use probe::Probe;
pub use probe::View;
use split::{Region, Search, Searched};

/// How much error a domain may have, and how many domains there may be.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Budget {
    /// The largest optical error of a domain, in radians: the exit-direction error that
    /// 95% of the probe rays crossing it stay within (see `docs/decompose.md`). Finite and
    /// `> 0`; `f64::MAX` sets no optical limit ([`Budget::per_solid`]). Default
    /// [`Budget::DEFAULT_TOLERANCE`].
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

impl Budget {
    /// No optical or geometric limit and no limit on the count: one lens per separate
    /// solid (what `lensfit fit` answers without a budget flag). Its tolerance is the
    /// largest `f64`, which no error exceeds.
    pub fn per_solid() -> Budget {
        Budget {
            tolerance: f64::MAX,
            geometric: None,
            max_domains: usize::MAX,
        }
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

/// How far a domain's lens is from its faces (see `docs/decompose.md`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DomainError {
    /// The optical error: the angle between the exact exit direction and the one
    /// through the caps that the probe rays leaving the glass through the domain's
    /// faces after one refraction in (the two-surface paths) stay within, all but 5% of
    /// them (and at least 2), radians (0 when none do). For domains split for the
    /// paraxial model, the rays entering the domain.
    pub optical: f64,
    /// RMS of those angles, radians.
    pub optical_rms: f64,
    /// The largest of those angles, radians.
    pub optical_max: f64,
    /// The geometric error the budget's geometric tolerance bounds: the distance to
    /// the lens that 95% of the domain's area stays within, over the size of its part
    /// of the mesh.
    pub geometric: f64,
    /// Area-weighted RMS distance of the faces to the lens, world units.
    pub geometric_rms: f64,
    /// Largest distance of a face (its centroid) to the lens, world units.
    pub geometric_max: f64,
    /// The probe rays the optical errors are measured on.
    pub rays: usize,
    /// The share of those rays the caps cannot carry out of the glass (no cap ahead
    /// lets them out, or they bounce past the event limit), counted apart from the
    /// angles.
    pub uncarried: f64,
    /// Whether all the probe rays whose exact path crosses the domain's faces, but the
    /// few the budget allows (5% of them, and at least 2), are carried and within the
    /// budget's tolerance: what the budget bounds.
    pub within: bool,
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
    /// budget: a larger limit would split further (a looser tolerance may need fewer).
    MaxDomains,
    /// Splitting cannot help: every domain still outside the budget is too small to
    /// split (fewer than 16 triangles), or splitting it did not lower its probes'
    /// error, which then comes from the mesh itself (its facets, its noise) or from
    /// rays no cap can carry, whatever the limit.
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
/// solver): the probes come along the incident direction when it is given, otherwise
/// along each solid's axis, both ways.
pub fn decompose_with(mesh: &Mesh, budget: &Budget, cfg: &FitConfig) -> Result<Decomposition> {
    decompose_seen(mesh, budget, cfg, &Seen::default())
}

/// [`decompose_with`], ending in [`Error::Interrupted`] soon after `stop` fires (the
/// search checks it between its stages and at each split).
pub fn decompose_until(
    mesh: &Mesh,
    budget: &Budget,
    cfg: &FitConfig,
    stop: &Interrupt,
) -> Result<Decomposition> {
    let seen = Seen {
        stop: Some(stop),
        ..Seen::default()
    };
    decompose_seen(mesh, budget, cfg, &seen)
}

/// How the domains will be seen: what [`decompose_seen`] adds to the fit settings.
#[derive(Clone, Copy, Debug, Default)]
pub struct Seen<'a> {
    /// The probes' origin: a camera's eye (`None`: as [`decompose_with`] says).
    pub eye: Option<Vec3>,
    /// Each solid's one lens faces the view (its axis from the eye, or along the
    /// incident direction) instead of its principal plane's normal.
    pub facing: bool,
    /// The unit corner shading normals the domains are judged with (one triple per
    /// triangle); `None`: the mesh's own, else smooth normals that keep creases.
    pub normals: Option<&'a [[Vec3; 3]]>,
    /// The domains will render under `paraxial-lens`: judge them by eq. 8 through
    /// their lenses from the probes' origin, rather than by the way out through their
    /// caps (`exact-lens`).
    pub paraxial: bool,
    /// Ends the search in [`Error::Interrupted`] soon after it fires.
    pub stop: Option<&'a Interrupt>,
    /// One lens per solid ([`Budget::per_solid`]) is not judged: no probe rays are
    /// traced, and the domains' errors are left at zero (a render that asks for no
    /// budget needs none).
    pub unjudged: bool,
}

/// [`decompose_with`] for the view `seen` (a renderer's camera).
pub fn decompose_seen(
    mesh: &Mesh,
    budget: &Budget,
    cfg: &FitConfig,
    seen: &Seen<'_>,
) -> Result<Decomposition> {
    budget.validate()?;
    let never = Interrupt::default();
    let stop = seen.stop.unwrap_or(&never);
    stop.check()?;
    let parts = separate_parts(mesh, budget)?;
    let own;
    let normals = match seen.normals {
        Some(n) => n,
        None => {
            own = shading_normals(mesh, &NormalOptions::default())?;
            &own
        }
    };
    let graph = adjacency(mesh);
    let src = sheet::Source::new(mesh, normals);
    let geometry = FaceGeometry::of(mesh, src.outward);
    let part_size = part_sizes(&parts, &geometry.centroid);
    let axes = view_axes(mesh, seen, cfg, &parts, &geometry);
    let FaceGeometry {
        centroid,
        normal,
        area,
    } = geometry;
    let mut search = Search {
        mesh,
        cfg,
        budget,
        graph: &graph,
        src,
        probes: &[],
        paraxial: seen.paraxial,
        stop,
        part_size,
        centroid,
        normal,
        area,
    };
    let roots = root_regions(&search, &parts, &axes)?;
    let (view, owner) = probe_view(seen.eye, cfg, &roots, &search.centroid);
    // One lens per solid, for a renderer that needs no errors: nothing to judge.
    let judged = !(seen.unjudged && *budget == Budget::per_solid());
    let mut probes = Vec::new();
    if judged {
        let tm = TriangleMesh::new(mesh, Some(normals.to_vec()))?;
        stop.check()?;
        probes = probe::probes(mesh, &tm, &view, cfg.ior());
        stop.check()?;
    }
    if !owner.is_empty() {
        keep_own_probes(&mut probes, &owner, &parts, mesh.triangles().len());
    }
    search.probes = &probes;
    let found = search.run(roots)?;
    Ok(decomposition(found, &search, budget))
}

/// The edge-connected parts of `mesh`, which no domain spans two of; an error when
/// there are more than `budget` allows domains.
fn separate_parts(mesh: &Mesh, budget: &Budget) -> Result<Vec<Vec<u32>>> {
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
    Ok(parts)
}

/// Per triangle of a mesh: its centroid, unit outward geometric normal and area.
struct FaceGeometry {
    centroid: Vec<Vec3>,
    normal: Vec<Vec3>,
    area: Vec<f64>,
}

impl FaceGeometry {
    /// The faces of `mesh`, whose winding is outward when `outward` (the normals are
    /// flipped otherwise).
    fn of(mesh: &Mesh, outward: bool) -> FaceGeometry {
        let (pos, tris) = (mesh.positions(), mesh.triangles());
        let n = tris.len();
        let (mut centroid, mut normal, mut area) = (
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        );
        for t in tris {
            let [a, b, c] = t.map(|i| pos.get(i as usize).copied().unwrap_or_default());
            let cross = (b - a).cross(&(c - a));
            let len = cross.norm();
            let unit = if len > 0.0 {
                cross / len
            } else {
                Vec3::zeros()
            };
            centroid.push((a + b + c) / 3.0);
            normal.push(if outward { unit } else { -unit });
            area.push(0.5 * len);
        }
        FaceGeometry {
            centroid,
            normal,
            area,
        }
    }
}

/// For each face, the size of its part: the diagonal of the bounding box of the
/// part's face centroids.
fn part_sizes(parts: &[Vec<u32>], centroid: &[Vec3]) -> Vec<f64> {
    let mut part_size = vec![0.0; centroid.len()];
    for part in parts {
        let (mut lo, mut hi) = (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY));
        for &f in part {
            if let Some(c) = centroid.get(f as usize) {
                lo = lo.inf(c);
                hi = hi.sup(c);
            }
        }
        let size = (hi - lo).norm();
        for &f in part {
            if let Some(s) = part_size.get_mut(f as usize) {
                *s = size;
            }
        }
    }
    part_size
}

/// For each part, the axis its one lens takes when it faces the view
/// ([`Seen::facing`]): from the eye to the part's area centroid, or along the
/// incident direction; `None` (the fit chooses) otherwise.
fn view_axes(
    mesh: &Mesh,
    seen: &Seen<'_>,
    cfg: &FitConfig,
    parts: &[Vec<u32>],
    geometry: &FaceGeometry,
) -> Vec<Option<Vec3>> {
    let (lo, hi) = mesh.bounds();
    let mid = (lo + hi) * 0.5;
    let view_axis = |part: &[u32]| -> Option<Vec3> {
        if !seen.facing {
            return None;
        }
        match seen.eye {
            Some(e) => {
                let (mut c, mut w) = (Vec3::zeros(), 0.0);
                for &f in part {
                    let a = geometry.area.get(f as usize).copied().unwrap_or(0.0);
                    c += geometry
                        .centroid
                        .get(f as usize)
                        .copied()
                        .unwrap_or_default()
                        * a;
                    w += a;
                }
                let c = if w > 0.0 { c / w } else { mid };
                (c - e).try_normalize(0.0)
            }
            None => cfg.incident().and_then(|d| d.try_normalize(0.0)),
        }
    };
    parts.iter().map(|p| view_axis(p)).collect()
}

/// One region per part, its faces ascending, fitted along its axis when it has one.
fn root_regions(
    search: &Search<'_>,
    parts: &[Vec<u32>],
    axes: &[Option<Vec3>],
) -> Result<Vec<Region>> {
    parts
        .iter()
        .zip(axes)
        .map(|(p, axis)| {
            let mut faces = p.clone();
            faces.sort_unstable();
            search.root(faces, axis.as_ref())
        })
        .collect()
}

/// Where the probes come from: the eye, the incident direction, or (with neither) each
/// solid's own axis, both ways, over that solid (the largest [`MAX_VIEW_AXES`]
/// solids'). For probes along each solid's own axis, the solid each set is for (empty
/// otherwise).
fn probe_view(
    eye: Option<Vec3>,
    cfg: &FitConfig,
    roots: &[Region],
    centroid: &[Vec3],
) -> (View, Vec<usize>) {
    match (eye, cfg.incident()) {
        (Some(e), _) => (View::Eye(e), Vec::new()),
        (None, Some(d)) => (View::Along(vec![d]), Vec::new()),
        (None, None) => {
            let mut sets: Vec<(usize, Vec3, Vec3, f64, usize)> = roots
                .iter()
                .enumerate()
                .map(|(k, r)| {
                    let (mut lo, mut hi) =
                        (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY));
                    for &f in &r.faces {
                        if let Some(c) = centroid.get(f as usize) {
                            lo = lo.inf(c);
                            hi = hi.sup(c);
                        }
                    }
                    (
                        r.faces.len(),
                        r.fit.lens.axis(),
                        (lo + hi) * 0.5,
                        0.5 * (hi - lo).norm(),
                        k,
                    )
                })
                .collect();
            sets.sort_by(|a, b| b.0.cmp(&a.0).then(a.4.cmp(&b.4)));
            sets.truncate(MAX_VIEW_AXES);
            let owner = sets.iter().flat_map(|s| [s.4, s.4]).collect();
            let view = View::Over(
                sets.iter()
                    .flat_map(|&(_, a, c, r, _)| [(a, c, r), (-a, c, r)])
                    .collect(),
            );
            (view, owner)
        }
    }
}

/// A set along one solid's axis judges that solid: its rays that enter another are
/// left out (`owner`: the part each set is for; `n`: the mesh's triangle count).
fn keep_own_probes(probes: &mut Vec<Probe>, owner: &[usize], parts: &[Vec<u32>], n: usize) {
    let mut part_of = vec![usize::MAX; n];
    for (k, part) in parts.iter().enumerate() {
        for &f in part {
            if let Some(p) = part_of.get_mut(f as usize) {
                *p = k;
            }
        }
    }
    probes.retain(|p| owner.get(p.set as usize) == part_of.get(p.entry_face as usize));
}

/// The searched regions as domains, in the order of their smallest triangle, with the
/// face → domain assignment and why the search stopped.
fn decomposition(found: Searched, search: &Search<'_>, budget: &Budget) -> Decomposition {
    let mut order: Vec<usize> = (0..found.regions.len()).collect();
    order.sort_by_key(|&r| found.regions[r].faces.first().copied().unwrap_or(u32::MAX));
    let mut relabel = vec![0u32; order.len()];
    for (new, &old) in order.iter().enumerate() {
        relabel[old] = new as u32;
    }
    let count = found.regions.len();
    let mut regions: Vec<Option<Region>> = found.regions.into_iter().map(Some).collect();
    let domains: Vec<Domain> = order
        .iter()
        .enumerate()
        .filter_map(|(id, &old)| {
            let r = regions.get_mut(old)?.take()?;
            let error = *found.errors.get(old)?;
            Some(Domain {
                id,
                meets_budget: search.meets(&error),
                fit: r.fit,
                kind: r.kind,
                error,
                faces: r.faces,
                outward_along_axis: r.along,
            })
        })
        .collect();
    let assignment = found
        .labels
        .iter()
        .map(|&l| relabel.get(l as usize).copied().unwrap_or(0))
        .collect();
    let stopped = if domains.iter().all(|d| d.meets_budget) {
        Stopped::Budget
    } else if found.limited || count >= budget.max_domains {
        Stopped::MaxDomains
    } else {
        Stopped::Resolution
    };
    Decomposition {
        domains,
        assignment,
        stopped,
    }
}

/// Without a view, probes come along the axes of at most this many solids (the largest).
const MAX_VIEW_AXES: usize = 16;
