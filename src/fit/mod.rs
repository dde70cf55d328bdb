//! The paper's shape approximation for one lens domain (Sec. 3): principal plane by
//! total least squares ([`plane`]), the `F(u,z)` fit of each side ([`surface`]) and
//! the [`Lens`] they make ([`lens`]). Does no IO.
//!
//! Owns: the validated [`FitConfig`], the single-lens fitter ([`fit_lens`] for a whole
//! mesh, [`fit_faces`] for any subset of its triangles — the lens domains of
//! [`crate::decompose`] — without copying the mesh) and its result, [`LensFit`].
//!
//! The fit, step by step:
//! 1. Exact area moments of the triangles in one pass, in a provisional frame centred
//!    among the data and scaled to it (so 1e6 offsets and scales from 1e-5 to 1e5 cannot
//!    cancel or overflow); then everything moves to a frame with the centroid at the
//!    origin and unit RMS radius. Eigen-decomposition with an iteration cap; identical,
//!    collinear and coplanar inputs are typed errors.
//! 3. Candidate axes: the three eigenvectors. The smallest-variance one is the paper's
//!    choice, but thick rod-like lenses have their axis along the *largest* variance, so
//!    each candidate is scored by how well the two-cap lens model (two spheres and a rim
//!    cylinder of radius `aperture`) explains a deterministic sample of the surface, and
//!    the best one is kept (ties, and any case where the paper's axis cannot carry two
//!    surfaces, go to the paper's axis). When the winner's eigenvalue equals others within
//!    [`FitConfig::degenerate_tol`] and every axis of that eigenspace explains the surface
//!    as well (round objects: vases, glasses, balls), the axis is not unique: `incident`
//!    picks it when given, otherwise a deterministic choice is made and
//!    [`LensFit::axis_ambiguous`] is set.
//! 4. Faces are assigned to surface 1, surface 2 or the rim by their outward normal
//!    against the axis (an inward-wound mesh is recognised by its negative enclosed
//!    volume); each side is fitted with the vertices of its faces, each weighted by a
//!    third of the area of its faces on that side, by Levenberg–Marquardt on geometric
//!    distances. A curvature whose sag over the aperture is below rounding
//!    (`|ρ|·aperture ≤ 1e-12`) is reported as exactly 0.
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

use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::Mesh;
use plane::{Normalizer, PrincipalAxes, SurfaceMoments, lens_rotation, orient_axis};
use surface::{
    Samples, Side, SolverConfig, classify, fit_side, fit_side_best_effort, geometric_distance,
};

/// How many triangles candidate axes are scored on (a deterministic pseudo-random sample).
const SCORE_SAMPLE: usize = 4096;

/// Iteration cap of the surface fits that score candidate axes.
const SCORE_MAX_ITER: usize = 25;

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
    if faces.len() == 0 {
        return Err(Error::NoTriangles(" to fit"));
    }
    let m = axis.amax();
    let unit = (m.is_finite() && m > 0.0)
        .then(|| (axis / m).normalize())
        .ok_or_else(|| Error::invalid("axis", "must be finite and non-zero"))?;
    // The frame and moments exactly as `fit_set` makes them.
    let provisional = Normalizer::provisional(&faces)?;
    let mut crosses = Vec::new();
    let raw = SurfaceMoments::of_faces(&faces, &provisional, Some(&mut crosses))?;
    let axes = PrincipalAxes::of_covariance(&raw.covariance)?;
    axes.check_solid()?;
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
    let chosen = Candidate {
        axis: orient_axis(unit, cfg.incident.as_ref()),
        degenerate: false,
        from_incident: false,
    };
    let along = Along {
        norm: &norm,
        moments: &moments,
        axes: &axes,
        crosses: &crosses,
        cross_scale: ratio * ratio,
    };
    fit_along(&faces, &along, chosen, moments.enclosed < 0.0, cfg)
}

/// A candidate optical axis.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    axis: Vec3,
    degenerate: bool,
    from_incident: bool,
}

fn fit_set(faces: &Faces<'_>, cfg: &FitConfig) -> Result<LensFit> {
    if faces.len() == 0 {
        return Err(Error::NoTriangles(" to fit"));
    }
    let provisional = Normalizer::provisional(faces)?;
    // The triangles' cross products are kept for the side assignment (one pass over the
    // corners instead of two).
    let mut crosses = Vec::new();
    let raw = SurfaceMoments::of_faces(faces, &provisional, Some(&mut crosses))?;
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
    // Inward winding (negative enclosed volume) flips every normal.
    let flip = moments.enclosed < 0.0;
    let incident = cfg.incident.as_ref();
    // Score every eigenvector as the axis; ties go to the smaller eigenvalue (the
    // paper's choice), so a later one must be clearly better to replace it.
    let scores: Vec<Option<f64>> = axes
        .vectors
        .iter()
        .map(|v| score_axis(faces, &norm, &moments.centroid, v, flip, cfg))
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
    let (axis, from_incident) = if degenerate {
        axes.representative(space, incident)
    } else {
        (axes.vectors[k], false)
    };
    let chosen = Candidate {
        axis: orient_axis(axis, incident),
        degenerate,
        from_incident,
    };
    let along = Along {
        norm: &norm,
        moments: &moments,
        axes: &axes,
        crosses: &crosses,
        cross_scale: ratio * ratio,
    };
    fit_along(faces, &along, chosen, flip, cfg)
}

/// Corners of a triangle in normalised coordinates.
#[inline]
fn unit_corners(positions: &[Vec3], norm: &Normalizer, t: [u32; 3]) -> [Vec3; 3] {
    t.map(|i| norm.to_unit(&positions[i as usize]))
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
) -> Option<f64> {
    let positions = faces.mesh().positions();
    let rot = lens_rotation(axis);
    let sign = if flip { -1.0 } else { 1.0 };
    let (mut s1, mut s2) = (Samples::default(), Samples::default());
    let mut rim = Samples::default();
    let mut aperture = 0.0f64;
    for t in faces.sample(SCORE_SAMPLE) {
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
        max_iter: SCORE_MAX_ITER.min(cfg.max_iter),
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

/// The full fit along a chosen axis.
/// What the full fit along an axis reuses from the moments pass.
struct Along<'a> {
    norm: &'a Normalizer,
    moments: &'a SurfaceMoments,
    axes: &'a PrincipalAxes,
    /// `(b−a)×(c−a)` of each triangle of the set, in set order, in provisional units.
    crosses: &'a [Vec3],
    /// Provisional → final units for areas.
    cross_scale: f64,
}

fn fit_along(
    faces: &Faces<'_>,
    along: &Along<'_>,
    chosen: Candidate,
    flip: bool,
    cfg: &FitConfig,
) -> Result<LensFit> {
    let Along {
        norm,
        moments,
        axes,
        crosses,
        cross_scale,
    } = *along;
    let positions = faces.mesh().positions();
    let axis = chosen.axis;
    let sign = if flip { -1.0 } else { 1.0 };
    let rot = lens_rotation(&axis);
    let frame = |p: &Vec3| rot * (norm.to_unit(p) - moments.centroid);
    // Per vertex: its weight on surface 1 and on surface 2.
    let mut acc = vec![[0.0f64; 2]; positions.len()];
    let (mut n1, mut n2, mut n_rim) = (0usize, 0usize, 0usize);
    // The aperture counts rim-only vertices too (the rings of a rim cylinder).
    let mut aperture = 0.0f64;
    let mut crosses = crosses.iter();
    faces.for_each(|t| {
        let Some(cross) = crosses.next() else { return };
        let len = cross.norm();
        let w = len * cross_scale / 6.0;
        let slot = match classify(sign * cross.dot(&axis), len, cfg.rim_cos) {
            Side::First => {
                n1 += 1;
                0
            }
            Side::Second => {
                n2 += 1;
                1
            }
            Side::Rim => {
                n_rim += 1;
                for i in t {
                    aperture = aperture.max(frame(&positions[i as usize]).xy().norm());
                }
                return;
            }
        };
        for i in t {
            acc[i as usize][slot] += w;
        }
    });
    for (k, n) in [(1, n1), (2, n2)] {
        if n == 0 {
            return Err(Error::Unfittable(format!(
                "no triangle faces {} along the axis, so surface {k} is missing \
                 (an open or one-sided surface?)",
                if k == 1 { "upstream" } else { "downstream" }
            )));
        }
    }
    let (mut s1, mut s2) = (
        Samples::with_capacity(n1.min(positions.len())),
        Samples::with_capacity(n2.min(positions.len())),
    );
    for (p, w) in positions.iter().zip(&acc) {
        if w[0] == 0.0 && w[1] == 0.0 {
            continue;
        }
        let q = frame(p);
        aperture = aperture.max(q.xy().norm());
        if w[0] > 0.0 {
            s1.push(&q, w[0]);
        }
        if w[1] > 0.0 {
            s2.push(&q, w[1]);
        }
    }
    drop(acc);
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
    let f1 = snap(side(1, &s1)?);
    let f2 = snap(side(2, &s2)?);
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
        rotation: rot,
        rho1: f1.rho / scale,
        rho2: f2.rho / scale,
        v1: f1.z0 * scale,
        thickness: (f2.z0 - f1.z0) * scale,
        aperture: aperture * scale,
        ior: cfg.ior,
    };
    Ok(LensFit {
        lens,
        quality: FitQuality {
            rms: rms * scale,
            max: f1.max.max(f2.max) * scale,
            points: [f1.points, f2.points],
            triangles: [n1, n2],
            rim_triangles: n_rim,
        },
        surfaces: [world(f1), world(f2)],
        axis_ambiguous: chosen.degenerate && !chosen.from_incident,
        axis_from_incident: chosen.degenerate && chosen.from_incident,
        eigenvalues: axes.values.map(|l| l * scale * scale),
        triangles: faces.len(),
    })
}
