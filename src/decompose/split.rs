//! The search for lens domains: top-down splitting judged on probe rays.
//!
//! Owns the search ([`Search::run`]: pick the domain outside the budget that carries
//! the most probe error, divide it, keep the division if it lowers that error), the
//! measure of a domain's errors and the fit of a shell ([`fit_shell`]); the divisions
//! themselves are in `divide`. Contact points: [`super::decompose_seen`] prepares the
//! search and turns its regions into domains; [`super::sheet`] lets the probes out
//! through the caps, [`super::refract`] through the lenses (the paraxial model);
//! [`crate::fit`] fits the halves. Does no IO. The algorithm is written up in
//! `docs/decompose.md`.

mod divide;

use rayon::prelude::*;

use super::probe::{MAX_EVENTS, Probe};
use super::refract::DomainLenses;
use super::sheet::{Carried, Sheets, Source};
use super::{Budget, DomainError, DomainKind};
use crate::error::{Error, Result};
use crate::fit::plane::{PrincipalAxes, lens_rotation, orient_axis};
use crate::fit::surface::{Samples, SolverConfig, SurfaceFit, fit_side, geometric_distance};
use crate::fit::{FitConfig, FitQuality, Lens, LensFit, fit_faces, fit_faces_along};
use crate::interrupt::Interrupt;
use crate::math::{Mat3, Vec3};
use crate::mesh::{Adjacency, Mesh};
use crate::optics::trace::{Model, Status, TraceOptions};

/// A probe's error counts at most this much (radians) in sums and comparisons, so that
/// a few wild rays do not outweigh the rest; a ray the caps cannot carry counts this.
const CLIP: f64 = 0.5;
/// The share of a domain's probes its error quantile bounds.
const QUANTILE: f64 = 0.95;
/// Domains with fewer faces than twice this are not split.
const MIN_FACES: usize = 8;
/// Weights of the outward normal (per unit of its length) against the centroid
/// (relative to the domain's size) when a domain's faces are divided, in the order
/// they are tried.
const NORMAL_WEIGHTS: [f64; 3] = [0.5, 2.0, 0.1];
/// Faces farther from a lens than this many RMS distances are left out of its refit.
const OUTLIER_RMS: f64 = 3.0;
/// Regions of more faces than this try one division only.
const LARGE: usize = 32_768;
/// Lloyd iterations over the halves' lenses when a split is for the shape.
const LENS_LLOYD: usize = 10;
/// Two-means iterations of a split.
const LLOYD: usize = 5;
/// Faces that face one way along an axis by more than this fraction of their
/// projected area make a shell, not a lens.
const SHELL_FLUX: f64 = 0.9;

/// A domain during the search.
#[derive(Clone, Debug)]
pub(crate) struct Region {
    pub(crate) faces: Vec<u32>,
    pub(crate) fit: LensFit,
    pub(crate) kind: DomainKind,
    /// Its faces face along its axis, on the whole.
    pub(crate) along: bool,
    /// A split of it did not help: it is not split again.
    frozen: bool,
}

/// The result of the search.
pub(crate) struct Searched {
    pub(crate) regions: Vec<Region>,
    pub(crate) errors: Vec<DomainError>,
    pub(crate) labels: Vec<u32>,
    /// Whether the limit stopped a search that would have gone on.
    pub(crate) limited: bool,
}

/// What the search works with.
pub(crate) struct Search<'a> {
    pub(crate) mesh: &'a Mesh,
    pub(crate) cfg: &'a FitConfig,
    pub(crate) budget: &'a Budget,
    pub(crate) graph: &'a Adjacency,
    pub(crate) src: Source<'a>,
    pub(crate) probes: &'a [Probe],
    /// The domains are judged by eq. 8 through their lenses (the paraxial model),
    /// rather than by the way out through their caps (`exact-lens`).
    pub(crate) paraxial: bool,
    /// Ends the search soon after it fires.
    pub(crate) stop: &'a Interrupt,
    /// The size (bounding-box diagonal) of each face's part.
    pub(crate) part_size: Vec<f64>,
    pub(crate) centroid: Vec<Vec3>,
    /// Unit outward geometric normal.
    pub(crate) normal: Vec<Vec3>,
    pub(crate) area: Vec<f64>,
}

/// What one probe does through the current caps.
#[derive(Clone, Copy, Debug)]
struct Outcome {
    /// The angle to its true direction, radians.
    angle: f64,
    carried: bool,
    /// The domain it first left the glass by, through the caps.
    exit: Option<u32>,
    /// How many of the true path's faces the caps' path followed before it parted
    /// from it (all of them when it never did).
    reach: usize,
    /// The face the paths parted at: the true path's face there (or the caps' path's
    /// extra face, where the true path had ended); `None` when they never parted.
    blame: Option<u32>,
}

impl Outcome {
    /// A probe the caps do not carry (and that followed none of its true path).
    const UNCARRIED: Outcome = Outcome {
        angle: CLIP,
        carried: false,
        exit: None,
        reach: 0,
        blame: None,
    };

    fn clipped(&self) -> f64 {
        if self.carried {
            self.angle.min(CLIP)
        } else {
            CLIP
        }
    }
}

/// Where the search stands between two splits.
struct Progress {
    regions: Vec<Region>,
    /// For each triangle of the mesh, the index of its region.
    labels: Vec<u32>,
    /// The regions' caps, as sheets (the way out through them, `exact-lens`).
    model: Sheets,
    /// The regions' lenses, placed (the paraxial model only; empty otherwise).
    lenses: DomainLenses,
    /// What each probe does through the current caps or lenses.
    outcomes: Vec<Outcome>,
    /// For each region, the probes whose true paths cross its faces.
    crossing: Vec<Vec<u32>>,
    errors: Vec<DomainError>,
}

impl Progress {
    /// The result of a search that ends here; `limited` when the limit stopped it.
    fn searched(self, limited: bool) -> Searched {
        Searched {
            regions: self.regions,
            errors: self.errors,
            labels: self.labels,
            limited,
        }
    }

    /// The probes a split of region `d` can change: those crossing it, and those the
    /// caps let out through it.
    fn affected(&self, d: usize) -> Vec<u32> {
        let mut affected: Vec<u32> = self.crossing[d].clone();
        affected.extend(
            self.outcomes
                .iter()
                .enumerate()
                .filter(|(_, o)| o.exit == Some(d as u32))
                .map(|(k, _)| k as u32),
        );
        affected.sort_unstable();
        affected.dedup();
        affected
    }
}

impl Search<'_> {
    /// Splits the parts `roots` (their faces and fitted lenses) under the budget.
    pub(crate) fn run(&self, roots: Vec<Region>) -> Result<Searched> {
        let mut at = self.start(roots);
        loop {
            self.stop.check()?;
            let over: Vec<usize> = (0..at.regions.len())
                .filter(|&r| !self.meets(&at.errors[r]))
                .collect();
            if over.is_empty() {
                return Ok(at.searched(false));
            }
            let Some(d) = self.pick(&at, &over) else {
                return Ok(at.searched(false));
            };
            if at.regions.len() >= self.budget.max_domains {
                return Ok(at.searched(true));
            }
            let affected = at.affected(d);
            match self.best_split(&at, d, &affected) {
                Some(chosen) => self.apply(&mut at, d, &affected, chosen),
                None => at.regions[d].frozen = true,
            }
        }
    }

    /// The search before any split: one region per root, its caps (or lenses), every
    /// probe let out through them, and each region's errors.
    fn start(&self, roots: Vec<Region>) -> Progress {
        let n = self.mesh.triangles().len();
        let mut labels = vec![0u32; n];
        for (r, region) in roots.iter().enumerate() {
            for &f in &region.faces {
                if let Some(l) = labels.get_mut(f as usize) {
                    *l = r as u32;
                }
            }
        }
        let regions = roots;
        let model = Sheets::empty(self.mesh, self.cfg.ior()).with(
            regions
                .iter()
                .enumerate()
                .map(|(r, region)| (r as u32, self.sheets_of(r as u32, region)))
                .collect(),
        );
        let mut lenses = DomainLenses::from_lenses(&[]);
        if self.paraxial {
            for (r, region) in regions.iter().enumerate() {
                lenses.set(r, self.lens_of(region));
            }
        }
        let outcomes: Vec<Outcome> = self.evaluate(&model, &lenses, 0..self.probes.len());
        // Probes by the domains their true paths cross.
        let crossing = self.crossing(&labels, regions.len());
        let errors: Vec<DomainError> = (0..regions.len())
            .map(|r| self.error(r, &regions[r], &crossing[r], &outcomes, &labels))
            .collect();
        Progress {
            regions,
            labels,
            model,
            lenses,
            outcomes,
            crossing,
            errors,
        }
    }

    /// Of the regions `over` the budget, the splittable one that carries the most
    /// error: the clipped errors of the probes it is blamed for, and (under a
    /// geometric budget) its excess over that, per face.
    fn pick(&self, at: &Progress, over: &[usize]) -> Option<usize> {
        let regions = &at.regions;
        over.iter()
            .filter(|&&r| !regions[r].frozen && regions[r].faces.len() >= 2 * MIN_FACES)
            .map(|&r| {
                let mass: f64 = at.crossing[r]
                    .iter()
                    .filter_map(|&k| {
                        let (o, p) = (at.outcomes.get(k as usize)?, self.probes.get(k as usize)?);
                        matches!(self.share(r, o, p, &at.labels), Share::Blamed)
                            .then(|| o.clipped())
                    })
                    .sum();
                let geo = self
                    .budget
                    .geometric
                    .map_or(0.0, |g| (at.errors[r].geometric / g - 1.0).max(0.0));
                (mass + geo * regions[r].faces.len() as f64, r)
            })
            .max_by(|a, b| a.0.total_cmp(&b.0).then(b.1.cmp(&a.1)))
            .map(|(_, r)| r)
    }

    /// The split of region `d` to keep, if any. A region over the geometric budget: of
    /// the divisions whose halves follow their faces more closely (its waist, and the
    /// others refined over their lenses), the one whose halves follow them best.
    /// Otherwise the first division (of the weightings, in order) that lowers the
    /// `affected` probes' error by at least one probe's clipped error and a twentieth;
    /// failing that, the one that lowers it most, by at least one probe's clipped error.
    fn best_split(&self, at: &Progress, d: usize, affected: &[u32]) -> Option<Candidate> {
        let region = &at.regions[d];
        let before: f64 = affected
            .iter()
            .map(|&k| at.outcomes[k as usize].clipped())
            .sum();
        let over_shape = self
            .budget
            .geometric
            .is_some_and(|g| at.errors[d].geometric > g);
        // The best fallback so far and its measure: the halves' geometric error (for
        // the shape), or the probes' error after the split.
        let mut fallback: Option<(f64, Candidate)> = None;
        for ((a, b), refine) in self.divisions(region, over_shape) {
            let own = over_shape;
            let (ra, rb) =
                rayon::join(|| self.child(region, a, own), || self.child(region, b, own));
            let (Ok(ra), Ok(rb)) = (ra, rb) else {
                continue;
            };
            // A cut for the shape follows the lenses' seam (the waist is one already).
            let (ra, rb) = if over_shape && refine {
                self.lloyd(region, ra, rb)
            } else {
                (ra, rb)
            };
            let halves = self.geometric(&ra).0.max(self.geometric(&rb).0);
            let candidate = self.trial(at, d, ra, rb, affected);
            let after: f64 = candidate.4.iter().map(Outcome::clipped).sum();
            if over_shape {
                let closer = halves < 0.9 * at.errors[d].geometric;
                if closer && fallback.as_ref().is_none_or(|(h, _)| halves < *h) {
                    fallback = Some((halves, candidate));
                }
            } else if after < before - CLIP.max(0.05 * before) || affected.is_empty() {
                return Some(candidate);
            } else if after < before - CLIP && fallback.as_ref().is_none_or(|(a, _)| after < *a) {
                fallback = Some((after, candidate));
            }
        }
        fallback.map(|(_, c)| c)
    }

    /// The divisions of `region` to try, each with whether a cut for the shape should
    /// be refined over the halves' lenses: for the shape, the cut at its waist first;
    /// then its two-means divisions, one per weighting (the first only for a large
    /// region: each try costs a pass over all its faces).
    fn divisions<'r>(
        &'r self,
        region: &'r Region,
        over_shape: bool,
    ) -> impl Iterator<Item = ((Vec<u32>, Vec<u32>), bool)> + 'r {
        let waist = over_shape.then(|| self.waist(region)).flatten();
        let weights = if region.faces.len() > LARGE {
            1
        } else {
            NORMAL_WEIGHTS.len()
        };
        waist.map(|w| (w, false)).into_iter().chain(
            NORMAL_WEIGHTS
                .iter()
                .take(weights)
                .filter_map(move |&w| self.split(region, w).map(|s| (s, true))),
        )
    }

    /// The split of region `d` into `ra` (in its place) and `rb` (a new region) on
    /// trial: the caps (or lenses) with them, and what the `affected` probes do
    /// through those.
    fn trial(
        &self,
        at: &Progress,
        d: usize,
        ra: Region,
        rb: Region,
        affected: &[u32],
    ) -> Candidate {
        let e = at.regions.len() as u32;
        let (trial, trial_lenses) = if self.paraxial {
            let mut l = at.lenses.clone();
            l.set(d, self.lens_of(&ra));
            l.set(e as usize, self.lens_of(&rb));
            (at.model.clone(), l)
        } else {
            let (a, b) = rayon::join(|| self.sheets_of(d as u32, &ra), || self.sheets_of(e, &rb));
            let sheets = at.model.with(vec![(d as u32, a), (e, b)]);
            (sheets, at.lenses.clone())
        };
        let after_out = self.evaluate(&trial, &trial_lenses, affected.iter().map(|&k| k as usize));
        (ra, rb, trial, trial_lenses, after_out)
    }

    /// Makes the split `chosen` of region `d`: its first half takes `d`'s place, its
    /// second becomes a new region; the `affected` probes take their new outcomes, the
    /// parent's crossing probes are shared out between the halves, and the errors of
    /// the regions whose probes changed are measured again.
    fn apply(&self, at: &mut Progress, d: usize, affected: &[u32], chosen: Candidate) {
        let (ra, rb, trial, trial_lenses, after_out) = chosen;
        let e = at.regions.len() as u32;
        for (&k, o) in affected.iter().zip(after_out) {
            at.outcomes[k as usize] = o;
        }
        // Regions whose probes changed, besides the two halves.
        let mut dirty: Vec<u32> = affected
            .iter()
            .filter_map(|&k| self.probes.get(k as usize))
            .flat_map(|p| {
                std::iter::once(&p.entry_face)
                    .chain(&p.faces)
                    .filter_map(|&f| at.labels.get(f as usize).copied())
            })
            .collect();
        for &f in &rb.faces {
            if let Some(l) = at.labels.get_mut(f as usize) {
                *l = e;
            }
        }
        at.model = trial;
        at.lenses = trial_lenses;
        at.regions[d] = ra;
        at.regions.push(rb);
        // The parent's crossing probes, shared out between the halves.
        let parent = std::mem::take(&mut at.crossing[d]);
        at.crossing.push(Vec::new());
        for k in parent {
            let Some(p) = self.probes.get(k as usize) else {
                continue;
            };
            for r in [d as u32, e] {
                let on = |f: &u32| at.labels.get(*f as usize) == Some(&r);
                if on(&p.entry_face) || p.faces.iter().any(on) {
                    at.crossing[r as usize].push(k);
                }
            }
        }
        at.errors.push(at.errors[d]);
        dirty.extend([d as u32, e]);
        dirty.sort_unstable();
        dirty.dedup();
        for r in dirty {
            let r = r as usize;
            if let (Some(region), Some(c)) = (at.regions.get(r), at.crossing.get(r)) {
                at.errors[r] = self.error(r, region, c, &at.outcomes, &at.labels);
            }
        }
    }

    /// The caps of region `r` as sheets.
    fn sheets_of(&self, r: u32, region: &Region) -> Vec<super::sheet::Sheet> {
        self.src.domain(
            r,
            &region.faces,
            &region.fit.lens,
            region.kind,
            region.along,
        )
    }

    /// Lets the probes `which` out through `model`.
    fn evaluate(
        &self,
        model: &Sheets,
        lenses: &DomainLenses,
        which: impl Iterator<Item = usize>,
    ) -> Vec<Outcome> {
        let which: Vec<usize> = which.collect();
        which
            .par_iter()
            .map(|&k| {
                if self.paraxial {
                    return self.paraxial_outcome(lenses, k);
                }
                let Some(p) = self.probes.get(k) else {
                    return Outcome::UNCARRIED;
                };
                let t = model.leave(&p.entry, &p.inside, MAX_EVENTS as u32 + 1);
                let got = t.faces.get(..t.events as usize).unwrap_or(&t.faces);
                let reach = p.faces.iter().zip(got).take_while(|(a, b)| a == b).count();
                let blame = if reach == p.faces.len() && reach == got.len() {
                    None
                } else {
                    p.faces.get(reach).or(got.get(reach)).copied()
                };
                Outcome {
                    angle: angle(&t.direction, &p.truth),
                    carried: t.carried == Carried::Yes,
                    exit: t.first_exit,
                    reach,
                    blame,
                }
            })
            .collect()
    }

    /// Probe `k` through `lenses` by eq. 8, from where it started: its error is the
    /// error of the domain it enters.
    fn paraxial_outcome(&self, lenses: &DomainLenses, k: usize) -> Outcome {
        let Some(p) = self.probes.get(k) else {
            return Outcome::UNCARRIED;
        };
        let r = lenses.refract(&p.origin, &p.dir, Model::Paraxial, &TraceOptions::default());
        let carried = r.status == Status::Ok && !r.inside && !r.crossed.is_empty();
        Outcome {
            angle: angle(&r.direction.normalize(), &p.truth),
            carried,
            exit: None,
            reach: 0,
            blame: Some(p.entry_face),
        }
    }

    /// The lens of a region, as [`DomainLenses`] places it.
    fn lens_of(&self, region: &Region) -> DomainLenses {
        DomainLenses::one(self.mesh, &region.faces, &region.fit.lens, region.kind)
    }

    /// For each region, the probes whose true path crosses one of its faces.
    fn crossing(&self, labels: &[u32], count: usize) -> Vec<Vec<u32>> {
        let mut out = vec![Vec::new(); count];
        for (k, p) in self.probes.iter().enumerate() {
            let mut seen: Vec<u32> = std::iter::once(&p.entry_face)
                .chain(&p.faces)
                .filter_map(|&f| labels.get(f as usize).copied())
                .collect();
            seen.sort_unstable();
            seen.dedup();
            for r in seen {
                if let Some(v) = out.get_mut(r as usize) {
                    v.push(k as u32);
                }
            }
        }
        out
    }

    /// A region's errors: the probes that cross it, and the distance of its faces to
    /// its caps.
    fn error(
        &self,
        r: usize,
        region: &Region,
        crossing: &[u32],
        outcomes: &[Outcome],
        labels: &[u32],
    ) -> DomainError {
        let mut angles: Vec<f64> = Vec::with_capacity(crossing.len());
        let mut uncarried = 0usize;
        for &k in crossing {
            let (Some(o), Some(p)) = (outcomes.get(k as usize), self.probes.get(k as usize)) else {
                continue;
            };
            match self.share(r, o, p, labels) {
                Share::Blamed if o.carried => angles.push(o.angle),
                Share::Blamed => uncarried += 1,
                Share::Passed => angles.push(if o.blame.is_none() { o.angle } else { 0.0 }),
                Share::Unreached => {}
            }
        }
        // The budget: all the rays crossing the region but the allowed outliers carried
        // and within the tolerance.
        let tol = self.budget.tolerance;
        let over = angles.iter().filter(|&&a| a > tol).count() + uncarried;
        let within = tol >= f64::MAX || over <= outliers(angles.len() + uncarried);
        // What the region's error reports: for the way out through the caps, the rays
        // whose exact path leaves the glass through its faces after one refraction in
        // (the two-surface paths, which an image's error is mostly made of); for the
        // paraxial model, the rays entering it.
        if !self.paraxial {
            angles.clear();
            uncarried = 0;
            for &k in crossing {
                let (Some(o), Some(p)) = (outcomes.get(k as usize), self.probes.get(k as usize))
                else {
                    continue;
                };
                let through = matches!(p.faces.as_slice(), [f] if labels.get(*f as usize) == Some(&(r as u32)));
                match (through, o.carried) {
                    (true, true) => angles.push(o.angle),
                    (true, false) => uncarried += 1,
                    _ => {}
                }
            }
        }
        let rays = angles.len() + uncarried;
        angles.sort_unstable_by(f64::total_cmp);
        // The angle all the carried rays but the allowed outliers stay within.
        let optical = angles
            .len()
            .checked_sub(outliers(angles.len()) + 1)
            .and_then(|k| angles.get(k))
            .copied()
            .unwrap_or(0.0);
        let optical_rms = if angles.is_empty() {
            0.0
        } else {
            (angles.iter().map(|a| a * a).sum::<f64>() / angles.len() as f64).sqrt()
        };
        let optical_max = angles.last().copied().unwrap_or(0.0);
        let (geometric, geometric_rms, geometric_max) = self.geometric(region);
        DomainError {
            optical,
            optical_rms,
            optical_max,
            geometric,
            geometric_rms,
            geometric_max,
            rays,
            within,
            uncarried: if rays == 0 {
                0.0
            } else {
                uncarried as f64 / rays as f64
            },
        }
    }

    /// What probe `p` (with outcome `o`) means for region `r`: the caps' path parted
    /// from the true one at one of its faces, passed its faces the way the true path
    /// does, or parted before it reached them.
    fn share(&self, r: usize, o: &Outcome, p: &Probe, labels: &[u32]) -> Share {
        let of = |f: u32| labels.get(f as usize).is_some_and(|&l| l as usize == r);
        if o.blame.is_some_and(of) {
            return Share::Blamed;
        }
        let reached = p.faces.get(..o.reach).unwrap_or(&p.faces);
        if reached.iter().any(|&f| of(f)) {
            Share::Passed
        } else {
            Share::Unreached
        }
    }

    /// Whether a region's errors are within the budget: all but [`outliers`] of its
    /// probes carried and within the tolerance, and (when the budget sets one) its
    /// geometric error within bounds.
    pub(crate) fn meets(&self, e: &DomainError) -> bool {
        e.within && self.budget.geometric.is_none_or(|g| e.geometric <= g)
    }

    /// The distances of a region's face centroids to its nearer cap: the 95% area
    /// quantile over its part's size, the area-weighted RMS and the largest.
    fn geometric(&self, region: &Region) -> (f64, f64, f64) {
        let mut pairs: Vec<(f64, f64)> = region
            .faces
            .iter()
            .filter_map(|&f| Some((self.face_distance(region, f)?, *self.area.get(f as usize)?)))
            .collect();
        let total: f64 = pairs.iter().map(|p| p.1).sum();
        let rms = if total > 0.0 {
            (pairs.iter().map(|(d, a)| d * d * a).sum::<f64>() / total).sqrt()
        } else {
            0.0
        };
        let max = pairs.iter().map(|p| p.0).fold(0.0, f64::max);
        pairs.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let mut acc = 0.0;
        let mut q95 = max;
        for &(d, a) in &pairs {
            acc += a;
            if acc >= QUANTILE * total {
                q95 = d;
                break;
            }
        }
        let size = region
            .faces
            .first()
            .and_then(|&f| self.part_size.get(f as usize))
            .copied()
            .unwrap_or(1.0)
            .max(f64::MIN_POSITIVE);
        (q95 / size, rms, max)
    }

    /// The distance of face `f`'s centroid to the lens of `region`: to its nearer cap,
    /// or the rim cylinder between them.
    fn face_distance(&self, region: &Region, f: u32) -> Option<f64> {
        self.distance_to(region, f, true)
    }

    /// [`Search::face_distance`], with the rim cylinder counted only when `rim`.
    fn distance_to(&self, region: &Region, f: u32, rim: bool) -> Option<f64> {
        let lens = &region.fit.lens;
        let c = self.centroid.get(f as usize)?;
        let q = lens.rotation * (c - lens.center);
        let u = 0.5 * (q.x * q.x + q.y * q.y);
        let d1 = geometric_distance(u, q.z, lens.v1, lens.rho1).abs();
        Some(match region.kind {
            DomainKind::Shell => d1,
            DomainKind::Lens => {
                let d2 = geometric_distance(u, q.z, lens.v2(), lens.rho2).abs();
                let cyl = if rim {
                    (q.xy().norm() - lens.aperture).abs()
                } else {
                    f64::INFINITY
                };
                d1.min(d2).min(cyl)
            }
        })
    }

    /// The region of `faces`, split off `parent`: a shell when its faces face one way
    /// along the parent's axis, otherwise a lens along that axis (the exit through a
    /// solid's domains is searched across the lens planes the view set), or along its
    /// own axis (`own_axis`: a split for the shape, where each part is a lens of its own).
    fn child(&self, parent: &Region, faces: Vec<u32>, own_axis: bool) -> Result<Region> {
        let axis = parent.fit.lens.axis();
        if self.one_sided(&faces, &axis) < SHELL_FLUX {
            let fit = if own_axis {
                fit_faces(self.mesh, &faces, self.cfg)
            } else {
                fit_faces_along(self.mesh, &faces, &axis, self.cfg)
            };
            if let Ok(fit) = fit {
                let axis = fit.lens.axis();
                if fit.quality.triangles[0] > 0 && fit.quality.triangles[1] > 0 {
                    let along = self.flux(&faces, &fit.lens.axis()) > 0.0;
                    let region = Region {
                        faces,
                        fit,
                        kind: DomainKind::Lens,
                        along,
                        frozen: false,
                    };
                    return Ok(self.without_outliers(region, &axis));
                }
            }
        }
        self.shell(faces)
    }

    /// `region` with its lens fitted again without the faces its caps explain worst,
    /// when some lie farther from them than [`OUTLIER_RMS`] RMS distances and the rest
    /// hold most of the area: a strip of another part (the glass joining two lenses)
    /// left in a region would otherwise pull its caps off and widen its aperture. The
    /// region keeps all its faces.
    fn without_outliers(&self, region: Region, axis: &Vec3) -> Region {
        // Judged against the caps alone: the rim's radius is the largest of the
        // faces', which a strip of another part would have set.
        let d: Vec<(u32, f64, f64)> = region
            .faces
            .iter()
            .filter_map(|&f| {
                Some((
                    f,
                    self.distance_to(&region, f, false)?,
                    *self.area.get(f as usize)?,
                ))
            })
            .collect();
        let total: f64 = d.iter().map(|x| x.2).sum();
        if total.is_nan() || total <= 0.0 {
            return region;
        }
        let rms = (d.iter().map(|x| x.1 * x.1 * x.2).sum::<f64>() / total).sqrt();
        let limit = OUTLIER_RMS * rms;
        let kept: Vec<u32> = d.iter().filter(|x| x.1 <= limit).map(|x| x.0).collect();
        let dropped: f64 = d.iter().filter(|x| x.1 > limit).map(|x| x.2).sum();
        if kept.len() == region.faces.len() || dropped > 0.5 * total || kept.len() < MIN_FACES {
            return region;
        }
        match fit_faces_along(self.mesh, &kept, axis, self.cfg) {
            Ok(fit) if fit.quality.triangles[0] > 0 && fit.quality.triangles[1] > 0 => Region {
                fit: LensFit {
                    triangles: region.faces.len(),
                    ..fit
                },
                ..region
            },
            _ => region,
        }
    }

    /// The region of `faces` as a shell.
    pub(crate) fn shell(&self, faces: Vec<u32>) -> Result<Region> {
        let fit = fit_shell(self.mesh, self.cfg, &faces)?;
        let along = self.flux(&faces, &fit.lens.axis()) > 0.0;
        Ok(Region {
            faces,
            fit,
            kind: DomainKind::Shell,
            along,
            frozen: false,
        })
    }

    /// The root region of a part: one lens for all of it (along `axis` when given),
    /// or a shell when its faces face one way.
    pub(crate) fn root(&self, faces: Vec<u32>, axis: Option<&Vec3>) -> Result<Region> {
        let fit = match axis {
            Some(a) => fit_faces_along(self.mesh, &faces, a, self.cfg),
            None => fit_faces(self.mesh, &faces, self.cfg),
        };
        match fit {
            Ok(fit) if fit.quality.triangles[0] > 0 && fit.quality.triangles[1] > 0 => {
                let along = self.flux(&faces, &fit.lens.axis()) > 0.0;
                Ok(Region {
                    faces,
                    fit,
                    kind: DomainKind::Lens,
                    along,
                    frozen: false,
                })
            }
            // With a budget, faces no lens fits are a shell; one lens per solid is
            // asked for a lens.
            Ok(_) | Err(Error::Unfittable(_)) if self.budget.tolerance < f64::MAX => {
                self.shell(faces)
            }
            Ok(fit) => Err(Error::Unfittable(format!(
                "the faces face one way (an open sheet): no lens has two surfaces here \
                 ({} triangles on surface 1, {} on surface 2)",
                fit.quality.triangles[0], fit.quality.triangles[1]
            ))),
            Err(e) => Err(e),
        }
    }

    /// The area of `faces` projected on `axis`, signed by their outward normals.
    fn flux(&self, faces: &[u32], axis: &Vec3) -> f64 {
        faces
            .iter()
            .filter_map(|&f| {
                Some(self.area.get(f as usize)? * self.normal.get(f as usize)?.dot(axis))
            })
            .sum()
    }

    /// How much `faces` face one way along `axis`: `|Σ a n·axis| / Σ a |n·axis|`.
    fn one_sided(&self, faces: &[u32], axis: &Vec3) -> f64 {
        let (mut signed, mut total) = (0.0, 0.0);
        for &f in faces {
            let (Some(a), Some(n)) = (self.area.get(f as usize), self.normal.get(f as usize))
            else {
                continue;
            };
            let p = a * n.dot(axis);
            signed += p;
            total += p.abs();
        }
        if total > 0.0 {
            signed.abs() / total
        } else {
            1.0
        }
    }
}

/// What a probe means for a region (see [`Search::share`]).
enum Share {
    Blamed,
    Passed,
    Unreached,
}

/// A split on trial: the two halves, the caps and lenses with them, and what the
/// affected probes do through those.
type Candidate = (Region, Region, Sheets, DomainLenses, Vec<Outcome>);

/// How many of a domain's `rays` may lie outside the tolerance (or be uncarried) and
/// the domain still meet its budget: 5%, and never fewer than [`MIN_OUTLIERS`], so
/// that a domain crossed by a handful of rays is not judged on one of them.
pub(crate) fn outliers(rays: usize) -> usize {
    (rays * (100 - (QUANTILE * 100.0).round() as usize) / 100).max(MIN_OUTLIERS)
}

/// See [`outliers`].
const MIN_OUTLIERS: usize = 2;

/// The angle between two unit vectors, `2·asin(|a − b|/2)` (accurate near 0).
pub(crate) fn angle(a: &Vec3, b: &Vec3) -> f64 {
    2.0 * ((a - b).norm() * 0.5).min(1.0).asin()
}

/// One surface fitted to the triangles `faces`: the area-weighted principal plane,
/// then the `F(u, z)` fit of their vertices (a plane when even that is degenerate).
pub(crate) fn fit_shell(mesh: &Mesh, cfg: &FitConfig, faces: &[u32]) -> Result<LensFit> {
    let tris = mesh.triangles();
    let p = mesh.positions();
    let (axes, center) = moments(mesh, faces)?;
    // The axis the faces face along on the whole (their sheet is then as nearly a
    // height field over the plane as it can be); the principal plane's normal where
    // they face every way.
    let mut flux = Vec3::zeros();
    for &f in faces {
        let Some(t) = tris.get(f as usize) else {
            continue;
        };
        let [a, b, c] = t.map(|i| p.get(i as usize).copied());
        if let (Some(a), Some(b), Some(c)) = (a, b, c) {
            flux += (b - a).cross(&(c - a));
        }
    }
    let mean = flux.try_normalize(0.0).filter(|_| flux.norm() > 0.0);
    let axis = orient_axis(mean.unwrap_or(axes.vectors[0]), cfg.incident().as_ref());
    let rotation = lens_rotation(&axis);
    // Vertex weights: a third of the area of each face using it.
    let mut weights: Vec<(u32, f64)> = faces
        .iter()
        .filter_map(|&f| {
            let t = tris.get(f as usize)?;
            let [a, b, c] = t.map(|i| p.get(i as usize).copied());
            let (a, b, c) = (a?, b?, c?);
            let w = (b - a).cross(&(c - a)).norm() / 6.0;
            Some(t.map(|v| (v, w)))
        })
        .flatten()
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
        let Some(pv) = p.get(v as usize) else {
            continue;
        };
        let q = rotation * (pv - center);
        aperture = aperture.max(q.xy().norm());
        samples.push(&(q / scale), w);
    }
    let solver = SolverConfig {
        eps: cfg.eps(),
        max_iter: cfg.max_iter(),
    };
    let side = fit_side(&samples, &solver).unwrap_or_else(|_| flat_side(&samples));
    let world = SurfaceFit {
        rho: side.rho / scale,
        z0: side.z0 * scale,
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
            rho1: world.rho,
            rho2: world.rho,
            v1: world.z0,
            thickness: 0.0,
            aperture,
            ior: cfg.ior(),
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

/// The principal axes of the area distribution of the triangles `faces` (exact
/// triangle moments) and its centroid.
fn moments(mesh: &Mesh, faces: &[u32]) -> Result<(PrincipalAxes, Vec3)> {
    let tris = mesh.triangles();
    let p = mesh.positions();
    let corners = |f: u32| -> Option<[Vec3; 3]> {
        let t = tris.get(f as usize)?;
        let [a, b, c] = t.map(|i| p.get(i as usize).copied());
        Some([a?, b?, c?])
    };
    let origin = faces
        .first()
        .and_then(|&f| corners(f))
        .map(|c| c[0])
        .ok_or(Error::NoTriangles(" to fit"))?;
    let (mut area, mut sum, mut second) = (0.0, Vec3::zeros(), Mat3::zeros());
    for &f in faces {
        let Some(c) = corners(f) else {
            continue;
        };
        let [i, j, k] = c.map(|v| v - origin);
        let a = 0.5 * (j - i).cross(&(k - i)).norm();
        let g = (i + j + k) / 3.0;
        area += a;
        sum += g * a;
        second +=
            (i * i.transpose() + j * j.transpose() + k * k.transpose() + g * g.transpose() * 9.0)
                * (a / 12.0);
    }
    if area.is_nan() || area <= 0.0 {
        return Err(Error::Unfittable("the faces have no area".into()));
    }
    let mean = sum / area;
    let cov = second / area - mean * mean.transpose();
    Ok((PrincipalAxes::of_covariance(&cov)?, origin + mean))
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
