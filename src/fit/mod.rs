//! The paper's shape approximation for one lens domain (Sec. 3): principal plane by
//! total least squares ([`plane`]), the `F(u,z)` fit of each side ([`surface`]) and
//! the [`Lens`] they make ([`lens`]). Does no IO.
//!
//! Owns: the validated [`FitConfig`], the single-lens fitter ([`fit_lens`] for a whole
//! mesh, [`fit_faces`] for any subset of its triangles — the lens domains of
//! [`crate::decompose`] — without copying the mesh) and its result, [`LensFit`].
//!
//! Contact points: [`crate::mesh::Mesh`] in (its positions and triangles, read in
//! place); [`crate::decompose`] fits its domains with [`fit_faces`] and
//! [`fit_faces_along`]; [`crate::api::fit`] serialises a [`LensFit`]; the renderer
//! places the [`Lens`].
//!
//! The fit in three stages (moments and frames, the axis, the two surfaces) is written
//! up in `docs/fit.md` at the root of the repository.
//!
//! ```
//! use lensfit::fit::{fit_lens, FitConfig};
//! use lensfit::mesh::r#gen::{self, LensSpec};
//! let spec = LensSpec { rho1: 0.5, rho2: -0.25, thickness: 0.6, aperture: 1.0 };
//! let mesh = r#gen::lens(&spec, 16, 32).unwrap();
//! let fit = fit_lens(&mesh, &FitConfig::new(1.5, None).unwrap()).unwrap();
//! assert!((fit.lens.rho1 - 0.5).abs() < 1e-9 && (fit.lens.rho2 + 0.25).abs() < 1e-9);
//! assert!((fit.lens.thickness - 0.6).abs() < 1e-9);
//! ```

pub mod lens;
pub mod plane;
pub mod surface;

pub use lens::Lens;
pub use surface::SurfaceFit;

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::math::{Mat3, Vec3};
use crate::mesh::Mesh;
use plane::{Normalizer, PrincipalAxes, SurfaceMoments, lens_rotation, orient_axis};
use surface::{
    Samples, SamplesMut, Side, SolverConfig, classify, fit_side, fit_side_best_effort,
    geometric_distance,
};

/// Triangles (and surface samples) per block of the passes that sum over a whole set:
/// blocks are summed in parallel, each in order, and their sums are added in block
/// order, so that a fit gives the same bits on any number of threads.
pub(crate) const BLOCK: usize = 1 << 14;

/// How many triangles candidate axes are scored on (a deterministic pseudo-random sample).
const SCORE_SAMPLE: usize = 4096;

/// Iteration cap of the surface fits that score candidate axes.
const SCORE_MAX_ITER: usize = 25;

/// A candidate axis whose two-cap model explains the scoring sample to this RMS
/// distance (normalised units: the surface's RMS radius is 1) is clearly right when the
/// eigenvalues single it out as the axis of revolution ([`clear_axis`]).
const CLEAR_SCORE: f64 = 1e-4;

/// How many triangles a clear axis is checked on (a deterministic pseudo-random sample):
/// only whether its model fits to [`CLEAR_SCORE`] is asked, not a ranking.
const CLEAR_SAMPLE: usize = 1024;

/// The distinct eigenvalue of a clear axis is at most this times the other two (a disc)
/// or they are at most this times it (a rod).
const CLEAR_RATIO: f64 = 0.5;

/// A fitted curvature with `|ρ|·aperture` at most this is rounding noise of a flat side
/// (a sag of `5e-13` of the aperture) and is reported as exactly 0.
const FLAT_SAG: f64 = 1e-12;

/// Candidate axes whose scores (normalised units) differ by less than a factor 2 plus
/// this slack explain the surface equally well.
const SCORE_SLACK: f64 = 1e-9;

/// Validated settings of a lens fit. Build with [`FitConfig::new`]; refine with the
/// `with_*` methods, each of which validates its input.
///
/// ```
/// use lensfit::{fit::FitConfig, math::Vec3};
/// let cfg = FitConfig::new(1.5, Some(Vec3::new(0.0, 0.0, 2.0))).unwrap();
/// assert_eq!(cfg.incident(), Some(Vec3::z()));
/// assert!(FitConfig::new(f64::NAN, None).is_err());
/// assert!(FitConfig::new(1.5, Some(Vec3::zeros())).is_err());
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitConfig {
    ior: f64,
    incident: Option<Vec3>,
    eps: f64,
    max_iter: usize,
    rim_cos: f64,
    degenerate_tol: f64,
}

impl Default for FitConfig {
    /// `ior = 1.5`, no incident direction, default solver and thresholds.
    fn default() -> FitConfig {
        FitConfig {
            ior: 1.5,
            incident: None,
            eps: 1e-12,
            max_iter: 100,
            rim_cos: 0.1,
            degenerate_tol: 1e-2,
        }
    }
}

impl FitConfig {
    /// Settings with index of refraction `ior` (finite, > 0) and an optional incident
    /// light direction (finite, non-zero; stored normalised) that orients the axis and
    /// resolves degenerate axes.
    pub fn new(ior: f64, incident: Option<Vec3>) -> Result<FitConfig> {
        if !(ior.is_finite() && ior > 0.0) {
            return Err(Error::invalid(
                "ior",
                format!("must be finite and positive, got {ior}"),
            ));
        }
        let incident = match incident {
            None => None,
            Some(v) => {
                if v.iter().any(|c| !c.is_finite()) {
                    return Err(Error::invalid(
                        "incident",
                        format!("must be finite, got [{}, {}, {}]", v.x, v.y, v.z),
                    ));
                }
                // Scale first so that tiny and huge vectors normalise without under/overflow.
                let m = v.amax();
                let unit = (m > 0.0).then(|| (v / m).normalize());
                Some(unit.ok_or_else(|| Error::invalid("incident", "must be non-zero"))?)
            }
        };
        Ok(FitConfig {
            ior,
            incident,
            ..FitConfig::default()
        })
    }

    /// Sets the surface solver's convergence threshold (`eps ≥ 0`, finite, relative to
    /// parameters of order one) and iteration cap (`max_iter ≥ 1`).
    pub fn with_solver(mut self, eps: f64, max_iter: usize) -> Result<FitConfig> {
        if !(eps.is_finite() && eps >= 0.0) {
            return Err(Error::invalid(
                "eps",
                format!("must be finite and non-negative, got {eps}"),
            ));
        }
        if max_iter == 0 {
            return Err(Error::invalid("max_iter", "must be at least 1"));
        }
        self.eps = eps;
        self.max_iter = max_iter;
        Ok(self)
    }

    /// Sets the rim threshold: a face whose unit normal has an axis component of at most
    /// `rim_cos` in magnitude belongs to neither surface (`0 ≤ rim_cos < 1`).
    pub fn with_rim_cos(mut self, rim_cos: f64) -> Result<FitConfig> {
        if !(0.0..1.0).contains(&rim_cos) {
            return Err(Error::invalid(
                "rim_cos",
                format!("must lie in [0, 1), got {rim_cos}"),
            ));
        }
        self.rim_cos = rim_cos;
        Ok(self)
    }

    /// Sets the relative gap under which two eigenvalues of the area covariance count as
    /// equal (`0 ≤ tol < 1`, relative to the largest eigenvalue).
    pub fn with_degenerate_tol(mut self, tol: f64) -> Result<FitConfig> {
        if !(0.0..1.0).contains(&tol) {
            return Err(Error::invalid(
                "degenerate_tol",
                format!("must lie in [0, 1), got {tol}"),
            ));
        }
        self.degenerate_tol = tol;
        Ok(self)
    }

    /// Index of refraction given to the fitted lens.
    pub fn ior(&self) -> f64 {
        self.ior
    }

    /// The incident light direction (unit), if any.
    pub fn incident(&self) -> Option<Vec3> {
        self.incident
    }

    /// Surface solver convergence threshold.
    pub fn eps(&self) -> f64 {
        self.eps
    }

    /// Surface solver iteration cap.
    pub fn max_iter(&self) -> usize {
        self.max_iter
    }

    /// Rim threshold on the normal's axis component.
    pub fn rim_cos(&self) -> f64 {
        self.rim_cos
    }

    /// Relative eigenvalue gap under which eigenvalues are equal.
    pub fn degenerate_tol(&self) -> f64 {
        self.degenerate_tol
    }

    fn solver(&self) -> SolverConfig {
        SolverConfig {
            eps: self.eps,
            max_iter: self.max_iter,
        }
    }
}

/// How well the fitted lens explains its triangles, in world units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitQuality {
    /// Area-weighted RMS geometric distance of the points of both surfaces to their spheres.
    pub rms: f64,
    /// Largest geometric distance of a point of either surface to its sphere.
    pub max: f64,
    /// Points fitted on surface 1 and surface 2.
    pub points: [usize; 2],
    /// Triangles assigned to surface 1 and surface 2 (the rest are rim triangles).
    pub triangles: [usize; 2],
    /// Triangles assigned to neither surface (normal nearly perpendicular to the axis).
    pub rim_triangles: usize,
}

/// A fitted lens, with the evidence for it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LensFit {
    /// The lens, placed in the world.
    pub lens: Lens,
    /// Residuals and counts.
    pub quality: FitQuality,
    /// The fits of surface 1 and surface 2, in world units and the lens frame
    /// (`z0` measured from [`Lens::center`] along the axis).
    pub surfaces: [SurfaceFit; 2],
    /// The axis lies in a degenerate eigenspace of the area covariance (a round object)
    /// and no incident direction resolved it: it was chosen by convention (the first of
    /// the world `z`, `y`, `x` axes that is close to the eigenspace, projected onto it).
    pub axis_ambiguous: bool,
    /// The axis lies in a degenerate eigenspace and was chosen as the incident direction
    /// projected onto it.
    pub axis_from_incident: bool,
    /// Eigenvalues of the area covariance, ascending, in world units².
    pub eigenvalues: [f64; 3],
    /// Number of triangles fitted.
    pub triangles: usize,
}

/// A set of triangles of a mesh: all of them, or a validated subset of their indices.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Faces<'a> {
    mesh: &'a Mesh,
    ids: Option<&'a [u32]>,
}

impl<'a> Faces<'a> {
    pub(crate) fn all(mesh: &'a Mesh) -> Faces<'a> {
        Faces { mesh, ids: None }
    }

    fn subset(mesh: &'a Mesh, ids: &'a [u32]) -> Result<Faces<'a>> {
        let count = mesh.triangles().len();
        if let Some((k, &bad)) = ids.iter().enumerate().find(|&(_, &i)| i as usize >= count) {
            return Err(Error::invalid(
                "faces",
                format!("entry {k} names triangle {bad}, but the mesh has {count} triangles"),
            ));
        }
        Ok(Faces {
            mesh,
            ids: Some(ids),
        })
    }

    pub(crate) fn mesh(&self) -> &'a Mesh {
        self.mesh
    }

    pub(crate) fn len(&self) -> usize {
        self.ids.map_or(self.mesh.triangles().len(), <[u32]>::len)
    }

    /// Triangle `k` of the set (`k < len`; ids are validated).
    #[inline]
    pub(crate) fn get(&self, k: usize) -> [u32; 3] {
        let tris = self.mesh.triangles();
        match self.ids {
            None => tris[k],
            Some(ids) => tris[ids[k] as usize],
        }
    }

    /// Calls `f` on every triangle of the set; the loop is specialised for the whole
    /// mesh and for a subset, so the hot passes pay for no per-triangle dispatch.
    #[inline]
    pub(crate) fn for_each(&self, mut f: impl FnMut([u32; 3])) {
        let tris = self.mesh.triangles();
        match self.ids {
            None => tris.iter().for_each(|&t| f(t)),
            Some(ids) => ids.iter().for_each(|&i| f(tris[i as usize])),
        }
    }

    /// Calls `f` on the triangles `range` of the set (within `0..len`).
    #[inline]
    pub(crate) fn for_each_in(&self, range: std::ops::Range<usize>, mut f: impl FnMut([u32; 3])) {
        let tris = self.mesh.triangles();
        match self.ids {
            None => tris[range].iter().for_each(|&t| f(t)),
            Some(ids) => ids[range].iter().for_each(|&i| f(tris[i as usize])),
        }
    }

    /// Folds the set block by block ([`BLOCK`] triangles each, in order), in parallel:
    /// one accumulator per block, started by `init`, in block order. Summing the blocks
    /// in that order gives a result that does not depend on the number of threads.
    pub(crate) fn sum_blocks<S: Send>(
        &self,
        init: impl Fn() -> S + Sync,
        add: impl Fn(&mut S, [u32; 3]) + Sync,
    ) -> Vec<S> {
        let n = self.len();
        let block = |b: usize| {
            let mut s = init();
            self.for_each_in(b * BLOCK..((b + 1) * BLOCK).min(n), |t| add(&mut s, t));
            s
        };
        let blocks = n.div_ceil(BLOCK);
        if blocks <= 1 {
            return (0..blocks).map(block).collect();
        }
        (0..blocks).into_par_iter().map(block).collect()
    }

    /// A deterministic pseudo-random sample of about `target` triangles (all when fewer).
    fn sample(&self, target: usize) -> impl Iterator<Item = [u32; 3]> + '_ {
        let n = self.len();
        let threshold = if n <= target {
            u64::MAX
        } else {
            ((target as f64 / n as f64) * u32::MAX as f64) as u64
        };
        (0..n)
            .filter(move |&k| {
                threshold == u64::MAX
                    || ((k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 32) < threshold
            })
            .map(move |k| self.get(k))
    }
}

/// Fits one lens to every triangle of `mesh`.
///
/// Errors: [`Error::Unfittable`] for identical, collinear or coplanar points, or a
/// missing surface; [`Error::NoConvergence`] from the solvers.
pub fn fit_lens(mesh: &Mesh, cfg: &FitConfig) -> Result<LensFit> {
    fit_set(&Faces::all(mesh), cfg)
}

/// Fits one lens to the triangles of `mesh` whose indices are listed in `faces`
/// (duplicates count twice), without copying the mesh.
///
/// Errors: as [`fit_lens`]; [`Error::NoTriangles`] for an empty list and
/// [`Error::InvalidParameter`] for an index out of range.
pub fn fit_faces(mesh: &Mesh, faces: &[u32], cfg: &FitConfig) -> Result<LensFit> {
    fit_set(&Faces::subset(mesh, faces)?, cfg)
}

/// Fits one lens to the triangles of `mesh` listed in `faces`, with its optical axis
/// along `axis` (any finite non-zero length; oriented as every fitted axis is) instead
/// of the axis the fit would choose. The lens domains of [`crate::decompose`] keep a
/// parent domain's axis for its parts this way.
///
/// Errors: as [`fit_faces`], and [`Error::InvalidParameter`] for a zero or non-finite
/// `axis`.
pub fn fit_faces_along(
    mesh: &Mesh,
    faces: &[u32],
    axis: &Vec3,
    cfg: &FitConfig,
) -> Result<LensFit> {
    let faces = Faces::subset(mesh, faces)?;
    let m = axis.amax();
    let unit = (m.is_finite() && m > 0.0)
        .then(|| (axis / m).normalize())
        .ok_or_else(|| Error::invalid("axis", "must be finite and non-zero"))?;
    let f = Framed::of(&faces)?;
    let chosen = Candidate {
        axis: orient_axis(unit, cfg.incident.as_ref()),
        degenerate: false,
        from_incident: false,
    };
    fit_along(&faces, &f.along(), chosen, f.flip, cfg)
}

/// A candidate optical axis.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    axis: Vec3,
    degenerate: bool,
    from_incident: bool,
}

/// A set's moments in the normalised frame, and the frames that lead there.
struct Framed {
    provisional: Normalizer,
    norm: Normalizer,
    moments: SurfaceMoments,
    /// Principal axes of the area covariance, eigenvalues in normalised units².
    axes: PrincipalAxes,
    /// Provisional → normalised units for lengths.
    ratio: f64,
    /// Inward winding (negative enclosed volume) flips every normal.
    flip: bool,
}

impl Framed {
    fn of(faces: &Faces<'_>) -> Result<Framed> {
        if faces.len() == 0 {
            return Err(Error::NoTriangles(" to fit"));
        }
        let provisional = Normalizer::provisional(faces)?;
        let raw = SurfaceMoments::of_faces(faces, &provisional)?;
        let axes = PrincipalAxes::of_covariance(&raw.covariance)?;
        axes.check_solid()?;
        // From here on: the centroid at the origin, unit RMS radius.
        let rms_radius = axes.values.iter().sum::<f64>().sqrt() * provisional.scale;
        let norm =
            Normalizer::new(provisional.to_world(&raw.centroid), rms_radius).ok_or_else(|| {
                Error::Unfittable(format!(
                    "the surface's size {rms_radius} is outside f64 range"
                ))
            })?;
        let moments = raw.reframed(&provisional, &norm);
        let ratio = provisional.scale / norm.scale;
        let axes = PrincipalAxes {
            values: axes.values.map(|l| l * ratio * ratio),
            ..axes
        };
        let flip = moments.enclosed < 0.0;
        Ok(Framed {
            provisional,
            norm,
            moments,
            axes,
            ratio,
            flip,
        })
    }

    /// What the fit along a chosen axis reads of the frame.
    fn along(&self) -> Along<'_> {
        Along {
            norm: &self.norm,
            moments: &self.moments,
            axes: &self.axes,
            provisional: &self.provisional,
            cross_scale: self.ratio * self.ratio,
        }
    }
}

fn fit_set(faces: &Faces<'_>, cfg: &FitConfig) -> Result<LensFit> {
    let f = Framed::of(faces)?;
    let incident = cfg.incident.as_ref();
    let (k, ambiguous) = match clear_axis(faces, &f, cfg) {
        Some(k) => (k, None),
        None => scored_axis(faces, &f, cfg),
    };
    let degenerate = ambiguous.is_some();
    let (axis, from_incident) = match ambiguous {
        Some(space) => f.axes.representative(space, incident),
        None => (f.axes.vectors[k], false),
    };
    let chosen = Candidate {
        axis: orient_axis(axis, incident),
        degenerate,
        from_incident,
    };
    fit_along(faces, &f.along(), chosen, f.flip, cfg)
}

/// The axis of a surface of revolution, when it is clear without scoring every
/// candidate: two eigenvalues form one eigenspace (within [`FitConfig::degenerate_tol`])
/// and the third, alone in its own, is at most [`CLEAR_RATIO`] times the pair (the
/// least-dispersion axis of a disc-like lens, candidate 0) or at least `1/CLEAR_RATIO`
/// times it (the largest-variance axis of a rod-like lens, candidate 2), and the two-cap
/// model along it explains the sample to [`CLEAR_SCORE`] (normalised units).
///
/// Why no other candidate could then win: a candidate replaces another only with a
/// clearly smaller score, so it would explain the surface to below [`CLEAR_SCORE`] too;
/// a surface that is a two-cap lens about two perpendicular axes to that accuracy is a
/// sphere to that accuracy, whose covariance is isotropic to about the same relative
/// accuracy, not split by a factor [`CLEAR_RATIO`]. Nor can the distinct axis lie in a
/// degenerate eigenspace, so the choice is not ambiguous. The one outcome of the full
/// scoring this must still reproduce is the paper's rule that nothing is trusted when
/// candidate 0 cannot carry two surfaces: for a rod-like lens, candidate 0's sides are
/// still checked (their algebraic starts, without iterations).
fn clear_axis(faces: &Faces<'_>, f: &Framed, cfg: &FitConfig) -> Option<usize> {
    let (axes, norm, centroid, flip) = (&f.axes, &f.norm, &f.moments.centroid, f.flip);
    let [a, b, c] = axes.values;
    let spaces = axes.eigenspaces(cfg.degenerate_tol);
    let k = if spaces == [0..1, 1..3] && a <= CLEAR_RATIO * b {
        0
    } else if spaces == [0..2, 2..3] && b <= CLEAR_RATIO * c {
        2
    } else {
        return None;
    };
    let v = &axes.vectors;
    let check = Budget {
        triangles: CLEAR_SAMPLE,
        max_iter: SCORE_MAX_ITER,
    };
    let score = score_axis(faces, norm, centroid, &v[k], flip, cfg, check)?;
    if score > CLEAR_SCORE {
        return None;
    }
    if k == 2 {
        let sides_only = Budget {
            triangles: CLEAR_SAMPLE,
            max_iter: 0,
        };
        score_axis(faces, norm, centroid, &v[0], flip, cfg, sides_only)?;
    }
    Some(k)
}

/// Scores every eigenvector as the axis and returns the winner and, when the axis is
/// ambiguous, the degenerate eigenspace it lies in (step 2 of `docs/fit.md`). Ties go
/// to the smaller eigenvalue (the paper's choice), so a later candidate must be
/// clearly better to replace it.
fn scored_axis(
    faces: &Faces<'_>,
    f: &Framed,
    cfg: &FitConfig,
) -> (usize, Option<std::ops::Range<usize>>) {
    let (axes, norm, centroid, flip) = (&f.axes, &f.norm, &f.moments.centroid, f.flip);
    // The three candidates at once: each scoring is a serial pass over its sample and
    // two small surface fits.
    let scores: Vec<Option<f64>> = axes
        .vectors
        .par_iter()
        .map(|v| score_axis(faces, norm, centroid, v, flip, cfg, Budget::FULL))
        .collect();
    let mut best: Option<(usize, f64)> = None;
    for (k, s) in scores.iter().enumerate() {
        if let Some(s) = *s {
            if best.is_none_or(|(_, b)| s < b * (1.0 - 1e-6)) {
                best = Some((k, s));
            }
        }
    }
    // When the least-dispersion axis cannot carry two surfaces (an open cap, say), no
    // other axis is trusted either: the fit along it reports why.
    let (k, best_score) = match (scores.first().copied().flatten(), best) {
        (Some(_), Some(b)) => b,
        _ => (0, f64::INFINITY),
    };
    // The axis is not unique when its eigenspace is degenerate and every direction of
    // it explains the surface as well (a round object).
    let space = axes
        .eigenspaces(cfg.degenerate_tol)
        .into_iter()
        .find(|r| r.contains(&k))
        .unwrap_or(k..k + 1);
    let degenerate = space.len() > 1
        && space.clone().all(|j| {
            scores
                .get(j)
                .copied()
                .flatten()
                .is_some_and(|s| s <= 2.0 * best_score + SCORE_SLACK)
        });
    (k, degenerate.then_some(space))
}

/// How much of the surface a candidate axis is scored on, and how hard its sides are fitted.
#[derive(Clone, Copy, Debug)]
struct Budget {
    /// Size of the deterministic triangle sample.
    triangles: usize,
    /// Iteration cap of the side fits (0: only their algebraic starts).
    max_iter: usize,
}

impl Budget {
    /// The budget of the full scoring of every candidate.
    const FULL: Budget = Budget {
        triangles: SCORE_SAMPLE,
        max_iter: SCORE_MAX_ITER,
    };
}

/// Corners of a triangle in normalised coordinates.
#[inline]
fn unit_corners(positions: &[Vec3], norm: &Normalizer, t: [u32; 3]) -> [Vec3; 3] {
    // Spelled out: `t.map(..)` compiles to a call that returns the corners through memory.
    let [a, b, c] = t;
    [
        norm.to_unit(&positions[a as usize]),
        norm.to_unit(&positions[b as usize]),
        norm.to_unit(&positions[c as usize]),
    ]
}

/// How well the two-cap lens model with this axis explains a sample of the surface:
/// the RMS over all sampled area of the distance to the fitted spheres (faces of the two
/// surfaces) and, for rim faces, to the nearest of the rim cylinder of radius `aperture`
/// and the two spheres. `None` when the model cannot be fitted along this axis.
fn score_axis(
    faces: &Faces<'_>,
    norm: &Normalizer,
    centroid: &Vec3,
    axis: &Vec3,
    flip: bool,
    cfg: &FitConfig,
    budget: Budget,
) -> Option<f64> {
    let positions = faces.mesh().positions();
    let rot = lens_rotation(axis);
    let sign = if flip { -1.0 } else { 1.0 };
    let (mut s1, mut s2) = (Samples::default(), Samples::default());
    let mut rim = Samples::default();
    let mut aperture = 0.0f64;
    for t in faces.sample(budget.triangles) {
        let q = unit_corners(positions, norm, t).map(|p| rot * (p - centroid));
        let cross = (q[1] - q[0]).cross(&(q[2] - q[0]));
        let len = cross.norm();
        let w = len / 6.0;
        for p in &q {
            aperture = aperture.max(p.xy().norm());
        }
        match classify(sign * cross.z, len, cfg.rim_cos) {
            Side::First => q.iter().for_each(|p| s1.push(p, w)),
            Side::Second => q.iter().for_each(|p| s2.push(p, w)),
            Side::Rim => q.iter().for_each(|p| rim.push(p, w)),
        }
    }
    let solver = SolverConfig {
        max_iter: budget.max_iter.min(cfg.max_iter),
        ..cfg.solver()
    };
    let f1 = fit_side_best_effort(&s1, &solver).ok()?;
    let f2 = fit_side_best_effort(&s2, &solver).ok()?;
    let mut sum = f1.rms * f1.rms * f1.weight + f2.rms * f2.rms * f2.weight;
    let mut total = f1.weight + f2.weight;
    // A rim point is explained by the cylinder or by either sphere (steep caps have
    // rim faces too), whichever is nearest.
    for ((&u, &z), &w) in rim.u.iter().zip(&rim.z).zip(&rim.weight) {
        let d = (aperture - (2.0 * u).sqrt())
            .abs()
            .min(geometric_distance(u, z, f1.z0, f1.rho).abs())
            .min(geometric_distance(u, z, f2.z0, f2.rho).abs());
        sum += w * d * d;
        total += w;
    }
    let score = (sum / total).sqrt();
    score.is_finite().then_some(score)
}

/// Triangle counts of each side and the largest rim radius, over some triangles.
#[derive(Clone, Copy, Debug, Default)]
struct SideTally {
    first: usize,
    second: usize,
    rim: usize,
    aperture: f64,
}

impl SideTally {
    fn add(&mut self, side: Side) {
        match side {
            Side::First => self.first += 1,
            Side::Second => self.second += 1,
            Side::Rim => self.rim += 1,
        }
    }

    /// The error of a set with no face on one of the surfaces.
    fn require_both_surfaces(&self) -> Result<()> {
        for (k, n) in [(1, self.first), (2, self.second)] {
            if n == 0 {
                return Err(Error::Unfittable(format!(
                    "no triangle faces {} along the axis, so surface {k} is missing \
                     (an open or one-sided surface?)",
                    if k == 1 { "upstream" } else { "downstream" }
                )));
            }
        }
        Ok(())
    }

    fn plus(self, o: &SideTally) -> SideTally {
        SideTally {
            first: self.first + o.first,
            second: self.second + o.second,
            rim: self.rim + o.rim,
            aperture: self.aperture.max(o.aperture),
        }
    }
}

/// What the full fit along an axis reuses from the moments pass.
struct Along<'a> {
    norm: &'a Normalizer,
    moments: &'a SurfaceMoments,
    axes: &'a PrincipalAxes,
    /// The frame of the moments pass: triangle cross products are formed in it again,
    /// to the bit as that pass formed them (recomputing them costs less than storing
    /// 24 bytes per triangle and reading them back).
    provisional: &'a Normalizer,
    /// Provisional → final units for areas.
    cross_scale: f64,
}

/// The full fit along the chosen axis (step 3 of `docs/fit.md`): the faces are
/// assigned to the two surfaces and the rim, each surface's vertices are weighted and
/// fitted, and the result is moved back to world units.
fn fit_along(
    faces: &Faces<'_>,
    along: &Along<'_>,
    chosen: Candidate,
    flip: bool,
    cfg: &FitConfig,
) -> Result<LensFit> {
    let frame = LensFrame::new(along, &chosen.axis);
    let (weights, tally) = side_weights(faces, &frame, flip, cfg);
    tally.require_both_surfaces()?;
    let positions = faces.mesh().positions();
    let (s1, s2, aperture) = side_samples(positions, weights, &frame, tally.aperture);
    let fits = fit_sides(&s1, &s2, aperture, cfg)?;
    Ok(world_fit(
        fits,
        aperture,
        &tally,
        &frame,
        chosen,
        faces.len(),
        cfg,
    ))
}

/// The lens frame of a chosen axis: normalised coordinates, centred on the centroid,
/// rotated so that the axis is `z`.
struct LensFrame<'a> {
    along: &'a Along<'a>,
    axis: Vec3,
    rotation: Mat3,
}

impl<'a> LensFrame<'a> {
    fn new(along: &'a Along<'a>, axis: &Vec3) -> LensFrame<'a> {
        LensFrame {
            along,
            axis: *axis,
            rotation: lens_rotation(axis),
        }
    }

    /// A world point in the lens frame.
    #[inline]
    fn to_lens(&self, p: &Vec3) -> Vec3 {
        self.rotation * (self.along.norm.to_unit(p) - self.along.moments.centroid)
    }
}

/// Per vertex, its weight on surface 1 and on surface 2 (a third of the area of each
/// of its faces on that side, summed over its triangles in set order), and the counts
/// of each side with the largest radius of a rim vertex.
///
/// The vertex range is cut into parts, one task each; a task reads every triangle and
/// adds only to the corners in its part, so every vertex gets the same sum, in the same
/// order, on any number of threads.
fn side_weights(
    faces: &Faces<'_>,
    frame: &LensFrame<'_>,
    flip: bool,
    cfg: &FitConfig,
) -> (Vec<[f64; 2]>, SideTally) {
    let (provisional, cross_scale) = (frame.along.provisional, frame.along.cross_scale);
    let positions = faces.mesh().positions();
    let axis = frame.axis;
    let sign = if flip { -1.0 } else { 1.0 };
    // Written zeros, not `vec!` (calloc): the pass below reads each slot before writing
    // it, and a read of a fresh calloc'd page maps the shared zero page, so every page
    // would fault twice, the second time copying it and flushing the other cores' TLBs
    // (12% of a 1M-vertex `lensfit fit` in a profile).
    let mut acc = Vec::with_capacity(positions.len());
    acc.resize(positions.len(), [0.0f64; 2]);
    let parts = rayon::current_num_threads()
        .min(faces.len().div_ceil(BLOCK))
        .max(1);
    let part_len = positions.len().div_ceil(parts).max(1);
    let side_pass = |(j, part): (usize, &mut [[f64; 2]])| {
        let lo = j * part_len;
        let mut tally = SideTally::default();
        faces.for_each(|t| {
            let local = [t[0], t[1], t[2]].map(|i| (i as usize).wrapping_sub(lo));
            let mine = [
                local[0] < part.len(),
                local[1] < part.len(),
                local[2] < part.len(),
            ];
            if !(mine[0] || mine[1] || mine[2]) {
                return;
            }
            let [a, b, c] = unit_corners(positions, provisional, t);
            let cross = (b - a).cross(&(c - a));
            let len = cross.norm();
            let side = classify(sign * cross.dot(&axis), len, cfg.rim_cos);
            // A triangle is counted by the part of its first corner.
            if mine[0] {
                tally.add(side);
                if side == Side::Rim {
                    // The aperture counts rim-only vertices too (the rings of a rim cylinder).
                    for i in t {
                        let r = frame.to_lens(&positions[i as usize]).xy().norm();
                        tally.aperture = tally.aperture.max(r);
                    }
                }
            }
            let slot = match side {
                Side::First => 0,
                Side::Second => 1,
                Side::Rim => return,
            };
            let w = len * cross_scale / 6.0;
            for (&l, m) in local.iter().zip(mine) {
                if m {
                    part[l][slot] += w;
                }
            }
        });
        tally
    };
    let tallies: Vec<SideTally> = if parts == 1 {
        vec![side_pass((0, &mut acc))]
    } else {
        acc.par_chunks_mut(part_len)
            .enumerate()
            .map(side_pass)
            .collect()
    };
    let tally = tallies
        .iter()
        .fold(SideTally::default(), |sum, t| sum.plus(t));
    (acc, tally)
}

/// The sample points of each surface in the lens frame, vertex by vertex (those of
/// `weights` with a weight on it), and the aperture: the largest radius of a sample
/// point or of a rim vertex (`rim_aperture`). Blocks of vertices count their points,
/// then fill their share of the sample arrays in parallel.
fn side_samples(
    positions: &[Vec3],
    weights: Vec<[f64; 2]>,
    frame: &LensFrame<'_>,
    rim_aperture: f64,
) -> (Samples, Samples, f64) {
    let weighted = |ws: &[[f64; 2]]| {
        let count = |k: usize| ws.iter().filter(|w| w[k] > 0.0).count();
        [count(0), count(1)]
    };
    // One block (a small set) runs inline: the same blocks, without the pool's overhead.
    let single = positions.len() <= BLOCK;
    let counts: Vec<[usize; 2]> = if single {
        vec![weighted(&weights)]
    } else {
        weights.par_chunks(BLOCK).map(weighted).collect()
    };
    let (mut s1, mut s2) = (
        Samples::zeroed(counts.iter().map(|c| c[0]).sum()),
        Samples::zeroed(counts.iter().map(|c| c[1]).sum()),
    );
    let shares1 = s1.split_mut(counts.iter().map(|c| c[0]));
    let shares2 = s2.split_mut(counts.iter().map(|c| c[1]));
    let fill =
        |(ps, ws): (&[Vec3], &[[f64; 2]]), mut out1: SamplesMut<'_>, mut out2: SamplesMut<'_>| {
            let mut aperture = 0.0f64;
            for (p, w) in ps.iter().zip(ws) {
                if w[0] == 0.0 && w[1] == 0.0 {
                    continue;
                }
                let q = frame.to_lens(p);
                aperture = aperture.max(q.xy().norm());
                if w[0] > 0.0 {
                    out1.put(&q, w[0]);
                }
                if w[1] > 0.0 {
                    out2.put(&q, w[1]);
                }
            }
            aperture
        };
    let apertures: Vec<f64> = if single {
        shares1
            .into_iter()
            .zip(shares2)
            .map(|(o1, o2)| fill((positions, &weights[..]), o1, o2))
            .collect()
    } else {
        positions
            .par_chunks(BLOCK)
            .zip(weights.par_chunks(BLOCK))
            .zip(shares1.into_par_iter().zip(shares2))
            .map(|(chunk, (o1, o2))| fill(chunk, o1, o2))
            .collect()
    };
    let aperture = apertures.iter().fold(rim_aperture, |a, &b| a.max(b));
    (s1, s2, aperture)
}

/// Both surfaces fitted to their samples (normalised units); a curvature whose sag
/// over `aperture` is below rounding is exactly 0. The error names the surface.
fn fit_sides(
    s1: &Samples,
    s2: &Samples,
    aperture: f64,
    cfg: &FitConfig,
) -> Result<[SurfaceFit; 2]> {
    let side = |k: usize, s: &Samples| {
        fit_side(s, &cfg.solver()).map_err(|e| match e {
            Error::Unfittable(m) => Error::Unfittable(format!("surface {k}: {m}")),
            other => other,
        })
    };
    let snap = |mut f: SurfaceFit| {
        // A sag below rounding of the normalised coordinates is no curvature at all.
        if f.rho.abs() * aperture <= FLAT_SAG {
            f.rho = 0.0;
        }
        f
    };
    let f1 = snap(side(1, s1)?);
    let f2 = snap(side(2, s2)?);
    Ok([f1, f2])
}

/// The lens and its evidence in world units, from the surface fits in the lens frame
/// and the `aperture` they span there.
fn world_fit(
    [f1, f2]: [SurfaceFit; 2],
    aperture: f64,
    tally: &SideTally,
    frame: &LensFrame<'_>,
    chosen: Candidate,
    triangles: usize,
    cfg: &FitConfig,
) -> LensFit {
    let Along {
        norm,
        moments,
        axes,
        ..
    } = *frame.along;
    let scale = norm.scale;
    let world = |f: SurfaceFit| SurfaceFit {
        rho: f.rho / scale,
        z0: f.z0 * scale,
        rms: f.rms * scale,
        max: f.max * scale,
        weight: f.weight * scale * scale,
        ..f
    };
    let rms = ((f1.rms * f1.rms * f1.weight + f2.rms * f2.rms * f2.weight)
        / (f1.weight + f2.weight))
        .sqrt();
    let lens = Lens {
        center: norm.to_world(&moments.centroid),
        rotation: frame.rotation,
        rho1: f1.rho / scale,
        rho2: f2.rho / scale,
        v1: f1.z0 * scale,
        thickness: (f2.z0 - f1.z0) * scale,
        aperture: aperture * scale,
        ior: cfg.ior,
    };
    LensFit {
        lens,
        quality: FitQuality {
            rms: rms * scale,
            max: f1.max.max(f2.max) * scale,
            points: [f1.points, f2.points],
            triangles: [tally.first, tally.second],
            rim_triangles: tally.rim,
        },
        surfaces: [world(f1), world(f2)],
        axis_ambiguous: chosen.degenerate && !chosen.from_incident,
        axis_from_incident: chosen.degenerate && chosen.from_incident,
        eigenvalues: axes.values.map(|l| l * scale * scale),
        triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Mat3;
    use crate::mesh::r#gen::{self, LensSpec};

    fn spec(rho1: f64, rho2: f64, thickness: f64) -> LensSpec {
        LensSpec {
            rho1,
            rho2,
            thickness,
            aperture: 1.0,
        }
    }

    /// Where the eigenvalues single out an axis of revolution and its model fits,
    /// `clear_axis` skips scoring the other candidates: it must pick what scoring all
    /// three picks. Checked on disc- and rod-like lenses (biconvex, meniscus, plano,
    /// near-ball), tilted off the world axes, wound either way, noise-free and with
    /// vertex noise (which must send the choice through the full scoring), and on a
    /// ball (all eigenvalues equal: never clear).
    #[test]
    fn the_clear_axis_is_the_axis_full_scoring_picks() {
        let tilt = Mat3::new(0.36, 0.48, -0.8, -0.8, 0.6, 0.0, 0.48, 0.64, 0.6);
        let specs = [
            spec(0.5, -0.4, 0.6),
            spec(0.3, -0.3, 3.5),
            spec(0.2, -0.1, 5.0),
            spec(0.8, 0.3, 0.5),
            spec(0.0, -0.6, 0.4),
            spec(0.9, -0.9, 1.6),
            spec(-0.3, 0.3, 0.8),
        ];
        let cfg = FitConfig::default();
        let mut clear = [0usize; 3];
        for (i, sp) in specs.iter().enumerate() {
            let base = r#gen::lens(sp, 12, 40).unwrap();
            for (noise, inward) in [(0.0, false), (0.0, true), (3e-3, false)] {
                let positions = base
                    .positions()
                    .iter()
                    .enumerate()
                    .map(|(k, p)| {
                        let h = (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11;
                        let n = noise * ((h as f64) / (1u64 << 53) as f64 - 0.5);
                        tilt * (p + Vec3::new(n, -n, 0.5 * n)) + Vec3::new(3.0, -1.0, 2.0)
                    })
                    .collect();
                let tris = base
                    .triangles()
                    .iter()
                    .map(|&[a, b, c]| if inward { [a, c, b] } else { [a, b, c] })
                    .collect();
                let mesh = Mesh::new(positions, tris).unwrap();
                let faces = Faces::all(&mesh);
                let f = Framed::of(&faces).unwrap();
                let full = scored_axis(&faces, &f, &cfg);
                match clear_axis(&faces, &f, &cfg) {
                    Some(k) => {
                        assert_eq!((k, None), full, "spec {i}, noise {noise}");
                        clear[k] += 1;
                    }
                    None => clear[1] += 1,
                }
                // Noise of 3e-3 of the aperture scores well above CLEAR_SCORE.
                if noise > 0.0 {
                    assert!(clear_axis(&faces, &f, &cfg).is_none(), "spec {i}");
                }
            }
        }
        // Both kinds of clear axis were exercised (slot 1 counts the unclear cases: the
        // noisy ones and near-isotropic lenses).
        assert!(clear[0] >= 8 && clear[2] >= 4, "{clear:?}");
        assert!(clear[1] >= specs.len(), "{clear:?}");
        let ball = r#gen::sphere(1.0, 16, 32).unwrap();
        let faces = Faces::all(&ball);
        let f = Framed::of(&faces).unwrap();
        assert!(clear_axis(&faces, &f, &cfg).is_none());
    }

    /// The fit sums its moments, side weights and samples in fixed blocks and joins
    /// them in block order, so the result is the same to the bit on any number of
    /// threads (compared through `Debug`, which prints every `f64` exactly).
    #[test]
    fn fits_are_bit_identical_on_any_number_of_threads() {
        let spec = LensSpec {
            rho1: 0.5,
            rho2: -0.4,
            thickness: 0.7,
            aperture: 1.0,
        };
        // About 150k triangles: several blocks of BLOCK triangles and vertices.
        let mesh = r#gen::lens(&spec, 60, 600).unwrap();
        assert!(mesh.triangles().len() > 4 * BLOCK);
        let half: Vec<u32> = (0..mesh.triangles().len() as u32).step_by(2).collect();
        let cfg = FitConfig::default();
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                (
                    fit_lens(&mesh, &cfg).unwrap(),
                    fit_faces(&mesh, &half, &cfg),
                )
            })
        };
        let show = |(all, some): &(LensFit, Result<LensFit>)| format!("{all:?}\n{some:?}");
        let first = on(1);
        // It fitted the lens it was made from (tessellation error well below 1e-3).
        let l = first.0.lens;
        assert!((l.thickness - 0.7).abs() < 1e-3, "{l:?}");
        assert!((l.aperture - 1.0).abs() < 1e-3, "{l:?}");
        let one = show(&first);
        for threads in [2, 3, 7] {
            assert_eq!(show(&on(threads)), one, "{threads} threads");
        }
    }
}
