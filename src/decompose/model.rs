//! The lens model of the partition engine: what a region's lens is, how a face (or a
//! patch of faces) is priced against it, and how a region is scored against the
//! budget.
//!
//! The engine partitions **elements**: the mesh's triangles, or, for large meshes,
//! small crease-bounded patches of them ([`patches`]), each standing for its faces by
//! its area, centroid and mean normals. Fits always go to the mesh's own triangles
//! ([`fit_faces`], [`fit_faces_along`]); prices and scores use the elements.

use std::borrow::Cow;
use std::collections::VecDeque;

use rayon::prelude::*;

use super::engine::{FaceGraph, RegionModel};
use super::optical::{self, LensShape, Part, compare, locate};
use super::{Budget, DomainError, DomainKind};
use crate::error::{Error, Result};
use crate::fit::plane::{PrincipalAxes, lens_rotation, orient_axis};
use crate::fit::surface::{Samples, SolverConfig, SurfaceFit, fit_side, geometric_distance};
use crate::fit::{FitConfig, FitQuality, Lens, LensFit, fit_faces, fit_faces_along};
use crate::interrupt::Interrupt;
use crate::math::{Mat3, Vec3};
use crate::mesh::{
    Adjacency, Mesh, NormalOptions, shading_normals, triangle_areas, triangle_normals,
};

/// The length that weighs as much as a right angle of normal error when faces are
/// assigned to lens parts and domains, as a fraction of the part's size.
const POSITION_SCALE: f64 = 0.05;
/// The fraction of a domain's flux (area) whose deviation (distance) the budget bounds.
const ERROR_QUANTILE: f64 = 0.95;
/// Faces whose normal is within this cosine of perpendicular to the axis are left
/// out of [`DomainError::optical_max`].
const MAX_FLUX_COS: f64 = 0.1;
/// A "lens" whose faces face one way by more than this fraction of their flux (its
/// front carries 95% of the flux, its back 5%) is not a lens.
const SHELL_FLUX: f64 = 0.9;
/// Edges whose faces turn by more than this are creases: for the comparison normals,
/// and as patch borders.
const CREASE_ANGLE_DEG: f64 = 30.0;
/// Faces farther from a lens than this many RMS distances are left out of its refit.
const OUTLIER_RMS: f64 = 3.0;
/// The search fits domains of more triangles on an evenly spread sample of this many.
const FIT_SAMPLE: usize = 256;
/// The search scores candidate fits on at most this many elements.
const SCORE_SAMPLE: usize = 512;
/// The final fits compare their candidates on at most this many elements.
pub(crate) const FINAL_SAMPLE: usize = 8192;

/// A fitted domain, as the engine carries it.
#[derive(Clone, Debug)]
pub(crate) struct Proxy {
    pub(crate) fit: LensFit,
    pub(crate) kind: DomainKind,
    shape: LensShape,
    /// `false` for a single surface that does not face one way along its axis (a
    /// band wrapping round a solid): it describes no refraction, so no budget is met
    /// by it.
    pub(crate) valid: bool,
}

impl Proxy {
    fn new(fit: LensFit, kind: DomainKind, exit: bool) -> Proxy {
        let l = &fit.lens;
        let shape = LensShape {
            rho1: l.rho1,
            rho2: l.rho2,
            v1: l.v1,
            v2: l.v2(),
            aperture: l.aperture,
            ior: l.ior,
            shell: kind == DomainKind::Shell,
            exit,
        };
        Proxy {
            fit,
            kind,
            shape,
            valid: true,
        }
    }
}

/// The units the engine partitions, with what the model needs of each.
pub(crate) struct Elements {
    /// Area-weighted centroid.
    centroid: Vec<Vec3>,
    /// Unit mean normal by the winding (for the flux and its sign).
    normal: Vec<Vec3>,
    /// Unit mean shading normal (for comparisons with the lens).
    shading: Vec<Vec3>,
    /// Area.
    area: Vec<f64>,
    /// The size (bounding-box diagonal) of the element's part of the mesh.
    size: Vec<f64>,
    /// The element's part of the mesh is closed (no boundary edge).
    closed: Vec<bool>,
    /// For triangles: each corner's position and unit shading normal, where the
    /// smooth surface the mesh samples is known best (a facet's centroid lies inside
    /// a convex surface by the tessellation's sag).
    corners: Option<Vec<[(Vec3, Vec3); 3]>>,
    /// The triangles of each element, `None` when the elements are the triangles.
    members: Option<Members>,
}

/// Triangles of each element, in compressed rows.
pub(crate) struct Members {
    start: Vec<u32>,
    faces: Vec<u32>,
}

impl Members {
    fn of(&self, e: u32) -> &[u32] {
        let e = e as usize;
        &self.faces[self.start[e] as usize..self.start[e + 1] as usize]
    }
}

impl Elements {
    /// The mesh's triangles as elements; `parts` are its connected components.
    pub(crate) fn faces(mesh: &Mesh, parts: &[Vec<u32>], graph: &Adjacency) -> Elements {
        let tris = mesh.triangles();
        let p = mesh.positions();
        let centroid: Vec<Vec3> = tris
            .par_iter()
            .map(|t| (p[t[0] as usize] + p[t[1] as usize] + p[t[2] as usize]) / 3.0)
            .collect();
        let mut size = vec![0.0; tris.len()];
        let mut closed = vec![false; tris.len()];
        for faces in parts {
            let shut = faces
                .iter()
                .all(|&f| (0..3).all(|k| !graph.edge_neighbors(f as usize, k).is_empty()));
            let (mut lo, mut hi) = (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY));
            for &f in faces {
                for &i in &tris[f as usize] {
                    lo = lo.inf(&p[i as usize]);
                    hi = hi.sup(&p[i as usize]);
                }
            }
            let d = (hi - lo).norm();
            for &f in faces {
                size[f as usize] = d;
                closed[f as usize] = shut;
            }
        }
        let normal = triangle_normals(mesh);
        // The surface the faces stand for: their shading normals at the centroid (the
        // file's, or smooth ones that keep creases); a facet's own normal is off by up to
        // half the angle between neighbouring facets. The crease angle is tighter than a
        // renderer's, so that the rim of a lens stays sharp.
        let options = NormalOptions {
            crease_angle_deg: CREASE_ANGLE_DEG,
            ..NormalOptions::default()
        };
        let corner_normals: Vec<[Vec3; 3]> = match shading_normals(mesh, &options) {
            Ok(c) => c,
            Err(_) => normal.iter().map(|n| [*n; 3]).collect(),
        };
        let shading = corner_normals
            .par_iter()
            .zip(&normal)
            .map(|(c, n)| (c[0] + c[1] + c[2]).try_normalize(1e-12).unwrap_or(*n))
            .collect();
        let corners = tris
            .par_iter()
            .zip(&corner_normals)
            .map(|(t, c)| [0, 1, 2].map(|k| (p[t[k] as usize], c[k])))
            .collect();
        Elements {
            centroid,
            normal,
            shading,
            area: triangle_areas(mesh),
            size,
            closed,
            corners: Some(corners),
            members: None,
        }
    }

    /// Patches of these (triangle) elements as elements: area-weighted means.
    pub(crate) fn patches(&self, members: Members) -> Elements {
        let n = members.start.len() - 1;
        let mut out = Elements {
            centroid: Vec::with_capacity(n),
            normal: Vec::with_capacity(n),
            shading: Vec::with_capacity(n),
            area: Vec::with_capacity(n),
            size: Vec::with_capacity(n),
            closed: Vec::with_capacity(n),
            corners: None,
            members: None,
        };
        for e in 0..n as u32 {
            let faces = members.of(e);
            let (mut a, mut c, mut nn, mut sn) = (0.0, Vec3::zeros(), Vec3::zeros(), Vec3::zeros());
            for &f in faces {
                let w = self.area[f as usize];
                a += w;
                c += self.centroid[f as usize] * w;
                nn += self.normal[f as usize] * w;
                sn += self.shading[f as usize] * w;
            }
            let first = faces[0] as usize;
            out.centroid
                .push(if a > 0.0 { c / a } else { self.centroid[first] });
            out.normal
                .push(nn.try_normalize(1e-300).unwrap_or(self.normal[first]));
            out.shading
                .push(sn.try_normalize(1e-300).unwrap_or(self.shading[first]));
            out.area.push(a);
            out.size.push(self.size[first]);
            out.closed.push(self.closed[first]);
        }
        out.members = Some(members);
        out
    }

    /// Number of elements.
    pub(crate) fn len(&self) -> usize {
        self.area.len()
    }
}

/// Splits the triangles into patches of about `target` edge-connected triangles that
/// do not cross creases (edges turning by more than [`CREASE_ANGLE_DEG`]): a
/// breadth-first growth from each unassigned triangle in index order. Returns each
/// triangle's patch and the patches' members.
pub(crate) fn patches(graph: &Adjacency, faces: &Elements, target: usize) -> (Vec<u32>, Members) {
    let n = faces.len();
    let cos = CREASE_ANGLE_DEG.to_radians().cos();
    let mut patch = vec![u32::MAX; n];
    let mut start = vec![0u32];
    let mut members = Vec::with_capacity(n);
    let mut queue = VecDeque::new();
    for seed in 0..n {
        if patch[seed] != u32::MAX {
            continue;
        }
        let id = start.len() as u32 - 1;
        patch[seed] = id;
        queue.clear();
        queue.push_back(seed as u32);
        let mut count = 0;
        while let Some(f) = queue.pop_front() {
            members.push(f);
            count += 1;
            if count >= target {
                continue;
            }
            for &g in graph.neighbors(f as usize) {
                let g = g as usize;
                if patch[g] == u32::MAX
                    && count + queue.len() < target
                    && faces.normal[f as usize].dot(&faces.normal[g]) >= cos
                {
                    patch[g] = id;
                    queue.push_back(g as u32);
                }
            }
        }
        start.push(members.len() as u32);
    }
    // Members of each patch ascending.
    for e in 0..start.len() - 1 {
        members[start[e] as usize..start[e + 1] as usize].sort_unstable();
    }
    (
        patch,
        Members {
            start,
            faces: members,
        },
    )
}

/// The adjacency of patches: two patches neighbour when triangles of theirs do.
pub(crate) struct PatchGraph {
    start: Vec<u32>,
    adj: Vec<u32>,
}

impl PatchGraph {
    pub(crate) fn new(graph: &Adjacency, patch: &[u32], members: &Members) -> PatchGraph {
        let n = members.start.len() - 1;
        let mut start = vec![0u32; n + 1];
        let mut adj = Vec::new();
        let mut around = Vec::new();
        for e in 0..n as u32 {
            around.clear();
            for &f in members.of(e) {
                for &g in graph.neighbors(f as usize) {
                    let q = patch[g as usize];
                    if q != e {
                        around.push(q);
                    }
                }
            }
            around.sort_unstable();
            around.dedup();
            adj.extend_from_slice(&around);
            start[e as usize + 1] = adj.len() as u32;
        }
        PatchGraph { start, adj }
    }
}

impl FaceGraph for PatchGraph {
    fn face_count(&self) -> usize {
        self.start.len() - 1
    }

    fn neighbors(&self, face: u32) -> &[u32] {
        let e = face as usize;
        &self.adj[self.start[e] as usize..self.start[e + 1] as usize]
    }
}

impl FaceGraph for Adjacency {
    fn face_count(&self) -> usize {
        self.len()
    }

    fn neighbors(&self, face: u32) -> &[u32] {
        Adjacency::neighbors(self, face as usize)
    }
}

/// The lens model of the engine over some [`Elements`].
pub(crate) struct LensModel<'a> {
    mesh: &'a Mesh,
    cfg: FitConfig,
    el: Elements,
    tolerance: f64,
    geometric: Option<f64>,
    stop: Interrupt,
}

/// An evenly spread sample of at most `max` of `items`.
pub(crate) fn sample(items: &[u32], max: usize) -> Cow<'_, [u32]> {
    let step = items.len().div_ceil(max.max(1)).max(1);
    if step > 1 {
        Cow::Owned(items.iter().step_by(step).copied().collect())
    } else {
        Cow::Borrowed(items)
    }
}

impl<'a> LensModel<'a> {
    pub(crate) fn new(mesh: &'a Mesh, cfg: &FitConfig, budget: &Budget, el: Elements) -> Self {
        LensModel {
            mesh,
            cfg: *cfg,
            el,
            tolerance: budget.tolerance,
            geometric: budget.geometric,
            stop: Interrupt::default(),
        }
    }

    /// The same model, telling the engine to stop once `stop` fires.
    pub(crate) fn interruptible(self, stop: &Interrupt) -> Self {
        LensModel {
            stop: stop.clone(),
            ..self
        }
    }

    /// The triangles of `elements`, ascending.
    fn faces_of<'b>(&self, elements: &'b [u32]) -> Cow<'b, [u32]> {
        match &self.el.members {
            None => Cow::Borrowed(elements),
            Some(m) => {
                let mut v: Vec<u32> = elements.iter().flat_map(|&e| m.of(e)).copied().collect();
                v.sort_unstable();
                Cow::Owned(v)
            }
        }
    }

    /// The element in the lens frame: centroid and unit shading normal.
    #[inline]
    fn in_frame(&self, lens: &Lens, e: u32) -> (Vec3, Vec3) {
        let q = lens.rotation * (self.el.centroid[e as usize] - lens.center);
        (q, lens.rotation * self.el.shading[e as usize])
    }

    /// The length that weighs as much as a right angle of normal error for element `e`.
    #[inline]
    fn scale(&self, e: u32) -> f64 {
        (POSITION_SCALE * self.el.size[e as usize]).max(f64::MIN_POSITIVE)
    }

    /// The element against `proxy`: at a triangle's corners (their mean), at a
    /// patch's centroid.
    #[inline]
    fn residual(&self, proxy: &Proxy, e: u32) -> optical::FaceResidual {
        let lens = &proxy.fit.lens;
        let scale = self.scale(e);
        match &self.el.corners {
            Some(c) => {
                let at = c[e as usize].map(|(p, n)| {
                    let q = lens.rotation * (p - lens.center);
                    compare(&proxy.shape, &q, &(lens.rotation * n), scale)
                });
                let mean =
                    |f: fn(&optical::FaceResidual) -> f64| at.iter().map(f).sum::<f64>() / 3.0;
                optical::FaceResidual {
                    distance: mean(|r| r.distance),
                    normal_angle: mean(|r| r.normal_angle),
                    deviation: mean(|r| r.deviation),
                    transmittance: mean(|r| r.transmittance),
                    ..at[0]
                }
            }
            None => {
                let (q, n) = self.in_frame(lens, e);
                compare(&proxy.shape, &q, &n, scale)
            }
        }
    }

    #[inline]
    fn locate(&self, proxy: &Proxy, e: u32) -> optical::Location {
        let (q, n) = self.in_frame(&proxy.fit.lens, e);
        locate(&proxy.shape, &q, &n, self.scale(e))
    }

    /// The errors of `proxy` over `elements`.
    pub(crate) fn errors(&self, proxy: &Proxy, elements: &[u32]) -> DomainError {
        let axis = proxy.fit.lens.axis();
        let per: Vec<(f64, f64, f64, f64, f64, f64)> = elements
            .par_iter()
            .map(|&e| {
                let r = self.residual(proxy, e);
                let a = self.el.area[e as usize];
                let c = self.el.normal[e as usize].dot(&axis).abs();
                let rel = r.distance / self.el.size[e as usize].max(f64::MIN_POSITIVE);
                (a, c, r.deviation, r.distance, rel, r.transmittance)
            })
            .collect();
        let (mut flux, mut dev2, mut area, mut dist2) = (0.0, 0.0, 0.0, 0.0);
        let (mut dev_max, mut dist_max) = (0.0f64, 0.0f64);
        // The light through each element: its projected area times what the lens lets
        // through there.
        for &(a, c, dev, dist, _, t) in &per {
            flux += a * c * t;
            dev2 += a * c * t * dev * dev;
            area += a;
            dist2 += a * dist * dist;
            if c >= MAX_FLUX_COS {
                dev_max = dev_max.max(dev);
            }
            dist_max = dist_max.max(dist);
        }
        let mean = |s: f64, w: f64| if w > 0.0 { (s / w).sqrt() } else { 0.0 };
        let mut optical: Vec<(f64, f64)> = per.iter().map(|p| (p.2, p.0 * p.1 * p.5)).collect();
        let mut geometric: Vec<(f64, f64)> = per.iter().map(|p| (p.4, p.0)).collect();
        DomainError {
            optical: weighted_quantile(&mut optical, ERROR_QUANTILE),
            optical_rms: mean(dev2, flux),
            optical_max: dev_max,
            geometric: weighted_quantile(&mut geometric, ERROR_QUANTILE),
            geometric_rms: mean(dist2, area),
            geometric_max: dist_max,
        }
    }

    /// The errors relative to the budget: `≤ 1` meets it.
    pub(crate) fn ratio(&self, e: &DomainError) -> f64 {
        let optical = e.optical / self.tolerance;
        match self.geometric {
            Some(g) => optical.max(e.geometric / g),
            None => optical,
        }
    }

    /// Whether `proxy` over `elements` meets the budget, with its errors.
    pub(crate) fn judge(&self, proxy: &Proxy, elements: &[u32]) -> (DomainError, bool) {
        let e = self.errors(proxy, elements);
        let ok = proxy.valid && self.ratio(&e) <= 1.0;
        (e, ok)
    }

    /// How much the elements face one way along `axis`: `|Σ A n·a| / Σ A |n·a|`, 0 for
    /// a closed solid, 1 for a sheet.
    fn one_sidedness(&self, axis: &Vec3, elements: &[u32]) -> f64 {
        let total: f64 = elements
            .iter()
            .map(|&e| self.el.area[e as usize] * self.el.normal[e as usize].dot(axis).abs())
            .sum();
        if total > 0.0 {
            self.signed_flux(axis, elements).abs() / total
        } else {
            1.0
        }
    }

    /// `Σ A n·axis` over the elements (by their winding).
    fn signed_flux(&self, axis: &Vec3, elements: &[u32]) -> f64 {
        elements
            .iter()
            .map(|&e| self.el.area[e as usize] * self.el.normal[e as usize].dot(axis))
            .sum()
    }

    /// The search's fit: the faces of `elements` sampled down to [`FIT_SAMPLE`], the
    /// candidates scored on at most [`SCORE_SAMPLE`] elements.
    fn fit_sampled(&self, elements: &[u32], hint: Option<&Proxy>, own_axis: bool) -> Result<Proxy> {
        let faces = self.faces_of(elements);
        let fit_on = sample(&faces, FIT_SAMPLE);
        let judge_on = sample(elements, SCORE_SAMPLE);
        self.fit_with(&fit_on, &judge_on, hint, own_axis)
    }

    /// The final fit of a domain: every face, every candidate, the candidates compared
    /// on an evenly spread sample of [`FINAL_SAMPLE`] elements (all of them in smaller
    /// domains; the chosen one is then judged on all of them by [`LensModel::judge`]).
    pub(crate) fn fit_all(&self, elements: &[u32], hint: Option<&Proxy>) -> Result<Proxy> {
        let faces = self.faces_of(elements);
        let judge_on = sample(elements, FINAL_SAMPLE);
        self.fit_with(&faces, &judge_on, hint, true)
    }

    /// The proxy of a region with the lowest ratio to the budget over the elements
    /// `judge_on`, fitted to the triangles `faces`, among: a lens with the fitter's own
    /// choice of axis ([`fit_faces`], with `own_axis`); a lens along a lens `hint`'s
    /// axis ([`fit_faces_along`]); while no lens is found, one along the paper's axis
    /// (least dispersion), then the fitter's own; and, except on a closed surface that
    /// a lens fits, a single surface ([`LensModel::fit_shell`]). Lenses must see two surfaces (the flux not all one
    /// way) and a non-negative thickness. With `own_axis`, the best lens is refitted
    /// without the faces it does not explain ([`LensModel::inliers`]) when that is no
    /// worse.
    fn fit_with(
        &self,
        faces: &[u32],
        judge_on: &[u32],
        hint: Option<&Proxy>,
        own_axis: bool,
    ) -> Result<Proxy> {
        let lens_hint = hint.filter(|h| h.kind == DomainKind::Lens);
        let mut best: Option<(f64, Proxy)> = None;
        let consider = |best: &mut Option<(f64, Proxy)>, fit: Result<LensFit>| {
            let Ok(fit) = fit else {
                return;
            };
            if fit.lens.thickness.is_nan()
                || fit.lens.thickness < 0.0
                || self.one_sidedness(&fit.lens.axis(), judge_on) > SHELL_FLUX
            {
                return;
            }
            let proxy = Proxy::new(fit, DomainKind::Lens, false);
            let ratio = self.ratio(&self.errors(&proxy, judge_on));
            if best.as_ref().is_none_or(|(b, _)| ratio < *b) {
                *best = Some((ratio, proxy));
            }
        };
        // A lens along an axis the faces all face along is rejected once fitted: do not
        // fit it. The fitter's own axis is, but for rods, the least-dispersion axis.
        let moments = self.moments(faces).ok();
        let paper_axis = moments.as_ref().map(|(axes, _)| axes.vectors[0]);
        let two_sided = |axis: &Vec3| self.one_sidedness(axis, judge_on) <= SHELL_FLUX;
        let own_worth = paper_axis.as_ref().is_none_or(two_sided);
        if own_axis && own_worth {
            consider(&mut best, fit_faces(self.mesh, faces, &self.cfg));
        }
        if let Some(h) = lens_hint {
            let axis = h.fit.lens.axis();
            if two_sided(&axis) {
                consider(
                    &mut best,
                    fit_faces_along(self.mesh, faces, &axis, &self.cfg),
                );
            }
        }
        // Without a lens yet, the paper's axis (least dispersion), then the fitter's.
        if best.is_none() {
            if let Some(axis) = paper_axis.filter(two_sided) {
                consider(
                    &mut best,
                    fit_faces_along(self.mesh, faces, &axis, &self.cfg),
                );
            }
        }
        if best.is_none() && !own_axis && own_worth {
            consider(&mut best, fit_faces(self.mesh, faces, &self.cfg));
        }
        // Faces far off the lens (a bridge to a neighbour, a stray sliver) pull a
        // least-squares fit: fit again without them, keep the axis, and keep the refit
        // if the domain as a whole is no worse for it.
        if let Some((ratio, proxy)) = best.as_ref().filter(|_| own_axis) {
            if let Some(inliers) = self.inliers(proxy, faces) {
                let axis = proxy.fit.lens.axis();
                if let Ok(fit) = fit_faces_along(self.mesh, &inliers, &axis, &self.cfg) {
                    let refit = Proxy::new(fit, DomainKind::Lens, false);
                    let r = self.ratio(&self.errors(&refit, judge_on));
                    if fit.lens.thickness >= 0.0 && r <= *ratio {
                        best = Some((r, refit));
                    }
                }
            }
        }
        if let Ok(fit) = self.fit_shell(faces) {
            // The light along the axis leaves the glass at a shell whose outward
            // normals face downstream.
            let exit = self.signed_flux(&fit.lens.axis(), judge_on) > 0.0;
            let mut shell = Proxy::new(fit, DomainKind::Shell, exit);
            // A single surface must face one way along its axis, as a lens must not;
            // one that does not stands for the region only where nothing else does,
            // and meets no budget.
            shell.valid = self.one_sidedness(&shell.fit.lens.axis(), judge_on) >= SHELL_FLUX;
            if !shell.valid && best.is_some() {
                return best
                    .map(|(_, p)| p)
                    .ok_or_else(|| Error::Unfittable("no lens fits".into()));
            }
            let ratio = self.ratio(&self.errors(&shell, judge_on));
            if best.as_ref().is_none_or(|(b, _)| ratio < *b) {
                best = Some((ratio, shell));
            }
        }
        best.map(|(_, p)| p)
            .ok_or_else(|| Error::Unfittable("neither a lens nor a surface fits".into()))
    }

    /// The triangles of `faces` whose fit `proxy` explains, when some it does not and
    /// the rest hold most of the area: the fitter fits its two spheres to the faces
    /// that face along the axis, so those farther from both spheres than three RMS
    /// distances (plus rounding) are left out; faces along the axis (the rim) stay.
    fn inliers(&self, proxy: &Proxy, faces: &[u32]) -> Option<Vec<u32>> {
        let lens = &proxy.fit.lens;
        let axis = lens.axis();
        let rim_cos = self.cfg.rim_cos();
        let tris = self.mesh.triangles();
        let p = self.mesh.positions();
        let d: Vec<(f64, Option<f64>)> = faces
            .par_iter()
            .map(|&f| {
                let [a, b, c] = tris[f as usize].map(|i| p[i as usize]);
                let cross = (b - a).cross(&(c - a));
                let area = 0.5 * cross.norm();
                if cross.dot(&axis).abs() <= rim_cos * cross.norm() {
                    return (area, None);
                }
                let q = lens.rotation * ((a + b + c) / 3.0 - lens.center);
                let u = 0.5 * (q.x * q.x + q.y * q.y);
                let d1 = geometric_distance(u, q.z, lens.v1, lens.rho1).abs();
                let d2 = geometric_distance(u, q.z, lens.v2(), lens.rho2).abs();
                (area, Some(d1.min(d2)))
            })
            .collect();
        let (mut area, mut sum, mut span) = (0.0, 0.0, 0.0f64);
        for &(a, x) in &d {
            if let Some(x) = x {
                area += a;
                sum += a * x * x;
            }
        }
        for &f in faces {
            span = span.max(p[tris[f as usize][0] as usize].amax());
        }
        let rms = if area > 0.0 { (sum / area).sqrt() } else { 0.0 };
        let limit = OUTLIER_RMS * rms + 1e-9 * span.max(lens.aperture);
        let (mut kept, mut dropped_area) = (Vec::with_capacity(faces.len()), 0.0);
        for (&f, &(a, x)) in faces.iter().zip(&d) {
            match x {
                Some(x) if x > limit => dropped_area += a,
                _ => kept.push(f),
            }
        }
        (kept.len() < faces.len() && dropped_area <= 0.5 * area).then_some(kept)
    }

    /// The principal axes of the area distribution of the triangles `faces` (exact
    /// triangle moments) and its centroid.
    fn moments(&self, faces: &[u32]) -> Result<(PrincipalAxes, Vec3)> {
        let tris = self.mesh.triangles();
        let p = self.mesh.positions();
        let first = faces.first().ok_or(Error::NoTriangles(" to fit"))?;
        let origin = p[tris[*first as usize][0] as usize];
        // Exact area moments of the triangles about `origin`.
        let (mut area, mut sum, mut second) = (0.0, Vec3::zeros(), Mat3::zeros());
        for &f in faces {
            let [i, j, k] = tris[f as usize].map(|v| p[v as usize] - origin);
            let a = 0.5 * (j - i).cross(&(k - i)).norm();
            let g = (i + j + k) / 3.0;
            area += a;
            sum += g * a;
            second += (i * i.transpose()
                + j * j.transpose()
                + k * k.transpose()
                + g * g.transpose() * 9.0)
                * (a / 12.0);
        }
        if area.is_nan() || area <= 0.0 {
            return Err(Error::Unfittable("the faces have no area".into()));
        }
        let mean = sum / area;
        let cov = second / area - mean * mean.transpose();
        Ok((PrincipalAxes::of_covariance(&cov)?, origin + mean))
    }

    /// One surface fitted to the triangles `faces` of an open sheet: the area-weighted
    /// principal plane, then the `F(u, z)` fit of their vertices (a plane when even
    /// that is degenerate).
    fn fit_shell(&self, faces: &[u32]) -> Result<LensFit> {
        let tris = self.mesh.triangles();
        let p = self.mesh.positions();
        let (axes, center) = self.moments(faces)?;
        let axis = orient_axis(axes.vectors[0], self.cfg.incident().as_ref());
        let rotation = lens_rotation(&axis);
        // Vertex weights: a third of the area of each face using it.
        let mut weights: Vec<(u32, f64)> = faces
            .iter()
            .flat_map(|&f| {
                let [a, b, c] = tris[f as usize].map(|i| p[i as usize]);
                let w = (b - a).cross(&(c - a)).norm() / 6.0;
                tris[f as usize].map(|v| (v, w))
            })
            .collect();
        weights.sort_unstable_by_key(|&(v, _)| v);
        let scale = axes.values[2].abs().sqrt().max(f64::MIN_POSITIVE);
        let mut samples = Samples::with_capacity(weights.len());
        let mut aperture = 0.0f64;
        let mut k = 0;
        while k < weights.len() {
            let v = weights[k].0;
            let mut w = 0.0;
            while k < weights.len() && weights[k].0 == v {
                w += weights[k].1;
                k += 1;
            }
            let q = rotation * (p[v as usize] - center);
            aperture = aperture.max(q.xy().norm());
            samples.push(&(q / scale), w);
        }
        let solver = SolverConfig {
            eps: self.cfg.eps(),
            max_iter: self.cfg.max_iter(),
        };
        let side = fit_side(&samples, &solver).unwrap_or_else(|_| flat_side(&samples));
        let rho = side.rho / scale;
        let z0 = side.z0 * scale;
        let world = SurfaceFit {
            rho,
            z0,
            rms: side.rms * scale,
            max: side.max * scale,
            weight: side.weight * scale * scale,
            ..side
        };
        let empty = SurfaceFit {
            points: 0,
            weight: 0.0,
            rms: 0.0,
            max: 0.0,
            iterations: 0,
            ..world
        };
        Ok(LensFit {
            lens: Lens {
                center,
                rotation,
                rho1: rho,
                rho2: rho,
                v1: z0,
                thickness: 0.0,
                aperture,
                ior: self.cfg.ior(),
            },
            quality: FitQuality {
                rms: world.rms,
                max: world.max,
                points: [world.points, 0],
                triangles: [faces.len(), 0],
                rim_triangles: 0,
            },
            surfaces: [world, empty],
            axis_ambiguous: false,
            axis_from_incident: false,
            eigenvalues: axes.values,
            triangles: faces.len(),
        })
    }
}

/// The value that a fraction `q` of the total weight lies at or below: sorts
/// `(value, weight)` pairs by value (ties by weight) and walks the cumulative weight.
/// 0 when there is no weight.
fn weighted_quantile(pairs: &mut [(f64, f64)], q: f64) -> f64 {
    let total: f64 = pairs.iter().map(|p| p.1).sum();
    if total.is_nan() || total <= 0.0 {
        return 0.0;
    }
    pairs.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut acc = 0.0;
    for &(v, w) in pairs.iter() {
        acc += w;
        if acc >= q * total {
            return v;
        }
    }
    pairs.last().map_or(0.0, |p| p.0)
}

/// The plane `z = mean z` through weighted samples, as a surface fit.
fn flat_side(s: &Samples) -> SurfaceFit {
    let total = s.total_weight();
    let z0 = if total > 0.0 {
        s.z.iter().zip(&s.weight).map(|(z, w)| z * w).sum::<f64>() / total
    } else {
        0.0
    };
    let (mut sum, mut max) = (0.0, 0.0f64);
    for ((&u, &z), &w) in s.u.iter().zip(&s.z).zip(&s.weight) {
        let d = geometric_distance(u, z, z0, 0.0);
        sum += w * d * d;
        max = max.max(d.abs());
    }
    SurfaceFit {
        rho: 0.0,
        z0,
        rms: if total > 0.0 {
            (sum / total).sqrt()
        } else {
            0.0
        },
        max,
        points: s.len(),
        weight: total,
        iterations: 0,
    }
}

impl RegionModel for LensModel<'_> {
    type Proxy = Proxy;

    fn interrupted(&self) -> bool {
        self.stop.fired()
    }

    fn fit(&self, elements: &[u32], hint: Option<&Proxy>) -> Result<Proxy> {
        self.fit_sampled(elements, hint, false)
    }

    fn refit(&self, elements: &[u32], hint: Option<&Proxy>) -> Result<Proxy> {
        self.fit_sampled(elements, hint, true)
    }

    fn cost(&self, proxy: &Proxy, e: u32) -> f64 {
        self.el.area[e as usize] * self.locate(proxy, e).price(self.scale(e))
    }

    fn score(&self, proxy: &Proxy, elements: &[u32]) -> f64 {
        if proxy.valid {
            self.ratio(&self.errors(proxy, elements))
        } else {
            f64::INFINITY
        }
    }

    fn plane_coords(&self, proxy: &Proxy, e: u32) -> [f64; 2] {
        let (q, _) = self.in_frame(&proxy.fit.lens, e);
        [q.x, q.y]
    }

    fn weight(&self, e: u32) -> f64 {
        self.el.area[e as usize]
    }

    fn seed_class(&self, proxy: &Proxy, e: u32) -> Option<usize> {
        match self.locate(proxy, e).part {
            Part::Front => Some(0),
            Part::Back => Some(1),
            Part::Rim => None,
        }
    }
}
