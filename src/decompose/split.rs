//! The search for lens domains: top-down splitting judged on probe rays.
//!
//! Each separate solid starts as one domain. Then, while some domain is outside the
//! budget and the limit allows, the domain that carries the most probe error (the sum
//! over the probes that cross it of their clipped angles) is split in two: its faces,
//! described by their centroids (relative to the domain's size) and outward normals,
//! are divided by two-means, and the two halves are grown back from their centres by
//! a priority flood over the face graph, so both stay edge-connected and the cut
//! follows the features. Each half gets its lens (a shell when its faces face one way,
//! a lens along its parent's axis otherwise), and the probes that crossed the parent or
//! left through it are let out through the new caps again. A split that does not lower
//! their error is undone, and the domain is not split again: what is left of its error
//! comes from the mesh itself (its facets, its noise) or from rays the caps cannot
//! carry, and splitting does not help ([`super::Stopped::Resolution`]).
//!
//! The sequence of splits does not depend on the tolerance (only on the error the
//! probes measure), so a looser tolerance stops the same sequence earlier: the number
//! of domains can only fall as the tolerance grows. The search is deterministic: the
//! same mesh gives the same domains on any number of threads.

use std::collections::BinaryHeap;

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
    fn clipped(&self) -> f64 {
        if self.carried {
            self.angle.min(CLIP)
        } else {
            CLIP
        }
    }
}

impl Search<'_> {
    /// Splits the parts `roots` (their faces and fitted lenses) under the budget.
    pub(crate) fn run(&self, roots: Vec<Region>) -> Result<Searched> {
        let n = self.mesh.triangles().len();
        let mut labels = vec![0u32; n];
        for (r, region) in roots.iter().enumerate() {
            for &f in &region.faces {
                if let Some(l) = labels.get_mut(f as usize) {
                    *l = r as u32;
                }
            }
        }
        let mut regions = roots;
        let mut model = Sheets::empty(self.mesh, self.cfg.ior()).with(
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
        let mut outcomes: Vec<Outcome> = self.evaluate(&model, &lenses, 0..self.probes.len());
        // Probes by the domains their true paths cross.
        let mut crossing = self.crossing(&labels, regions.len());
        let mut limited = false;
        let mut errors: Vec<DomainError> = (0..regions.len())
            .map(|r| self.error(r, &regions[r], &crossing[r], &outcomes, &labels))
            .collect();
        loop {
            self.stop.check()?;
            let over: Vec<usize> = (0..regions.len())
                .filter(|&r| !self.meets(&errors[r]))
                .collect();
            if over.is_empty() {
                return Ok(Searched {
                    regions,
                    errors,
                    labels,
                    limited: false,
                });
            }
            // The splittable domain outside the budget that carries the most error.
            let pick = over
                .iter()
                .filter(|&&r| !regions[r].frozen && regions[r].faces.len() >= 2 * MIN_FACES)
                .map(|&r| {
                    let mass: f64 = crossing[r]
                        .iter()
                        .filter_map(|&k| {
                            let (o, p) = (outcomes.get(k as usize)?, self.probes.get(k as usize)?);
                            matches!(self.share(r, o, p, &labels), Share::Blamed)
                                .then(|| o.clipped())
                        })
                        .sum();
                    let geo = self
                        .budget
                        .geometric
                        .map_or(0.0, |g| (errors[r].geometric / g - 1.0).max(0.0));
                    (mass + geo * regions[r].faces.len() as f64, r)
                })
                .max_by(|a, b| a.0.total_cmp(&b.0).then(b.1.cmp(&a.1)));
            let Some((_, d)) = pick else {
                return Ok(Searched {
                    regions,
                    errors,
                    labels,
                    limited,
                });
            };
            if regions.len() >= self.budget.max_domains {
                limited = true;
                return Ok(Searched {
                    regions,
                    errors,
                    labels,
                    limited,
                });
            }
            // The probes the split can change: those crossing the parent, and those the
            // caps let out through it.
            let mut affected: Vec<u32> = crossing[d].clone();
            affected.extend(
                outcomes
                    .iter()
                    .enumerate()
                    .filter(|(_, o)| o.exit == Some(d as u32))
                    .map(|(k, _)| k as u32),
            );
            affected.sort_unstable();
            affected.dedup();
            let before: f64 = affected
                .iter()
                .map(|&k| outcomes[k as usize].clipped())
                .sum();
            let e = regions.len() as u32;
            // A region over the geometric budget: of the divisions whose halves follow
            // their faces more closely (its waist, and the others refined over their
            // lenses), the one whose halves follow them best. Otherwise
            // the first division (of the weightings, in order) that lowers the probes'
            // error by at least one probe's clipped error and a twentieth.
            let over_shape = self
                .budget
                .geometric
                .is_some_and(|g| errors[d].geometric > g);
            let mut chosen = None;
            let mut shaped: Option<(f64, Candidate)> = None;
            // For the shape, the cut at the region's waist is tried first.
            let waist = over_shape.then(|| self.waist(&regions[d])).flatten();
            let divisions = waist.map(|w| (w, false)).into_iter().chain(
                // A large region tries the first weighting only: each try costs a pass
                // over all its faces.
                NORMAL_WEIGHTS
                    .iter()
                    .take(if regions[d].faces.len() > LARGE {
                        1
                    } else {
                        NORMAL_WEIGHTS.len()
                    })
                    .filter_map(|&w| self.split(&regions[d], w).map(|s| (s, true))),
            );
            for ((a, b), refine) in divisions {
                let own = over_shape;
                let (Ok(ra), Ok(rb)) = (
                    self.child(&regions[d], a, own),
                    self.child(&regions[d], b, own),
                ) else {
                    continue;
                };
                // A cut for the shape follows the lenses' seam (the waist is one already).
                let (ra, rb) = if over_shape && refine {
                    self.lloyd(&regions[d], ra, rb)
                } else {
                    (ra, rb)
                };
                let (trial, trial_lenses) = if self.paraxial {
                    let mut l = lenses.clone();
                    l.set(d, self.lens_of(&ra));
                    l.set(e as usize, self.lens_of(&rb));
                    (model.clone(), l)
                } else {
                    let sheets = model.with(vec![
                        (d as u32, self.sheets_of(d as u32, &ra)),
                        (e, self.sheets_of(e, &rb)),
                    ]);
                    (sheets, lenses.clone())
                };
                let after_out =
                    self.evaluate(&trial, &trial_lenses, affected.iter().map(|&k| k as usize));
                let after: f64 = after_out.iter().map(Outcome::clipped).sum();
                let halves = self.geometric(&ra).0.max(self.geometric(&rb).0);
                let candidate = (ra, rb, trial, trial_lenses, after_out);
                if over_shape {
                    let closer = halves < 0.9 * errors[d].geometric;
                    if closer && shaped.as_ref().is_none_or(|(h, _)| halves < *h) {
                        shaped = Some((halves, candidate));
                    }
                } else if after < before - CLIP.max(0.05 * before) || affected.is_empty() {
                    chosen = Some(candidate);
                    break;
                }
            }
            let chosen = chosen.or(shaped.map(|(_, c)| c));
            let Some((ra, rb, trial, trial_lenses, after_out)) = chosen else {
                regions[d].frozen = true;
                continue;
            };
            for (&k, o) in affected.iter().zip(after_out) {
                outcomes[k as usize] = o;
            }
            // Regions whose probes changed, besides the two halves.
            let mut dirty: Vec<u32> = affected
                .iter()
                .filter_map(|&k| self.probes.get(k as usize))
                .flat_map(|p| {
                    std::iter::once(&p.entry_face)
                        .chain(&p.faces)
                        .filter_map(|&f| labels.get(f as usize).copied())
                })
                .collect();
            for &f in &rb.faces {
                if let Some(l) = labels.get_mut(f as usize) {
                    *l = e;
                }
            }
            model = trial;
            lenses = trial_lenses;
            regions[d] = ra;
            regions.push(rb);
            // The parent's crossing probes, shared out between the halves.
            let parent = std::mem::take(&mut crossing[d]);
            crossing.push(Vec::new());
            for k in parent {
                let Some(p) = self.probes.get(k as usize) else {
                    continue;
                };
                for r in [d as u32, e] {
                    let on = |f: &u32| labels.get(*f as usize) == Some(&r);
                    if on(&p.entry_face) || p.faces.iter().any(on) {
                        crossing[r as usize].push(k);
                    }
                }
            }
            errors.push(errors[d]);
            dirty.extend([d as u32, e]);
            dirty.sort_unstable();
            dirty.dedup();
            for r in dirty {
                let r = r as usize;
                if let (Some(region), Some(c)) = (regions.get(r), crossing.get(r)) {
                    errors[r] = self.error(r, region, c, &outcomes, &labels);
                }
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
                    return Outcome {
                        angle: CLIP,
                        carried: false,
                        exit: None,
                        reach: 0,
                        blame: None,
                    };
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
            return Outcome {
                angle: CLIP,
                carried: false,
                exit: None,
                reach: 0,
                blame: None,
            };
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

    /// Divides a region's faces in two edge-connected halves (see the module docs);
    /// `None` when one half would be too small.
    fn split(&self, region: &Region, weight: f64) -> Option<(Vec<u32>, Vec<u32>)> {
        let faces = &region.faces;
        if faces.len() < 2 * MIN_FACES {
            return None;
        }
        // Features: centroid relative to the region's extent, and the weighted normal.
        let (mut lo, mut hi) = (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY));
        for &f in faces {
            let c = self.centroid.get(f as usize)?;
            lo = lo.inf(c);
            hi = hi.sup(c);
        }
        let size = (hi - lo).norm().max(f64::MIN_POSITIVE);
        let feature = |f: u32| -> [f64; 6] {
            let c = self.centroid.get(f as usize).copied().unwrap_or_default() / size;
            let n = self.normal.get(f as usize).copied().unwrap_or_default() * weight;
            [c.x, c.y, c.z, n.x, n.y, n.z]
        };
        let feats: Vec<[f64; 6]> = faces.iter().map(|&f| feature(f)).collect();
        let weights: Vec<f64> = faces
            .iter()
            .map(|&f| self.area.get(f as usize).copied().unwrap_or(0.0))
            .collect();
        let dist = |a: &[f64; 6], b: &[f64; 6]| -> f64 {
            a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
        };
        let mean = centre(&feats, &weights, |_| true)?;
        let far = |from: &[f64; 6]| -> usize {
            (0..feats.len())
                .max_by(|&i, &j| {
                    dist(&feats[i], from)
                        .total_cmp(&dist(&feats[j], from))
                        .then(j.cmp(&i))
                })
                .unwrap_or(0)
        };
        let a0 = far(&mean);
        let b0 = far(&feats[a0]);
        let (mut ca, mut cb) = (feats[a0], feats[b0]);
        let mut side = vec![false; feats.len()];
        for _ in 0..LLOYD {
            for (s, x) in side.iter_mut().zip(&feats) {
                *s = dist(x, &cb) < dist(x, &ca);
            }
            let (Some(na), Some(nb)) = (
                centre(&feats, &weights, |i| !side[i]),
                centre(&feats, &weights, |i| side[i]),
            ) else {
                return None;
            };
            ca = na;
            cb = nb;
        }
        // Grow both halves from the faces nearest their centres over the face graph.
        let local = Local::new(self.area.len(), faces);
        let nearest = |c: &[f64; 6]| {
            (0..feats.len())
                .min_by(|&i, &j| {
                    dist(&feats[i], c)
                        .total_cmp(&dist(&feats[j], c))
                        .then(i.cmp(&j))
                })
                .unwrap_or(0)
        };
        let (sa, sb) = (nearest(&ca), nearest(&cb));
        if sa == sb {
            return None;
        }
        let label = self.flood(faces, &local, [sa, sb], |j, s| {
            dist(&feats[j], if s { &cb } else { &ca })
        });
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for (i, l) in label.iter().enumerate() {
            // A face the flood did not reach (the region is not connected): its side.
            let s = l.unwrap_or(side[i]);
            if s {
                b.push(faces[i])
            } else {
                a.push(faces[i])
            }
        }
        (a.len() >= MIN_FACES && b.len() >= MIN_FACES).then_some((a, b))
    }

    /// The region cut across its longest extent where the least area lies: two solids
    /// joined by a neck part at the neck. The centroids are binned along the principal
    /// direction of their spread; of the bins between the first and last tenth of the
    /// area, the one holding the least is the cut. `None` when that is no narrower than
    /// a third of the average bin (no waist), or a half would be too small.
    fn waist(&self, region: &Region) -> Option<(Vec<u32>, Vec<u32>)> {
        let faces = &region.faces;
        let (mut w, mut mean) = (0.0, Vec3::zeros());
        for &f in faces {
            let a = *self.area.get(f as usize)?;
            mean += self.centroid.get(f as usize)? * a;
            w += a;
        }
        if w.is_nan() || w <= 0.0 {
            return None;
        }
        mean /= w;
        let mut cov = Mat3::zeros();
        for &f in faces {
            let d = self.centroid.get(f as usize)? - mean;
            cov += d * d.transpose() * *self.area.get(f as usize)?;
        }
        let axes = PrincipalAxes::of_covariance(&(cov / w)).ok()?;
        let dir = axes.vectors[2];
        let along: Vec<f64> = faces
            .iter()
            .map(|&f| {
                self.centroid
                    .get(f as usize)
                    .map_or(0.0, |c| (c - mean).dot(&dir))
            })
            .collect();
        let (lo, hi) = along
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        if hi.is_nan() || lo.is_nan() || hi <= lo {
            return None;
        }
        // The length of the cross-section at each of the planes between the bins: the
        // faces the plane cuts, each by its size (the square root of its area).
        const BINS: usize = 64;
        let plane = |k: usize| lo + (k as f64 + 0.5) / BINS as f64 * (hi - lo);
        let mut section = [0.0f64; BINS];
        let mut mass = [0.0f64; BINS];
        let tris = self.mesh.triangles();
        let pos = self.mesh.positions();
        for &f in faces {
            let Some(t) = tris.get(f as usize) else {
                continue;
            };
            let xs = t.map(|i| pos.get(i as usize).map_or(0.0, |p| (p - mean).dot(&dir)));
            let (a, b) = (xs[0].min(xs[1]).min(xs[2]), xs[0].max(xs[1]).max(xs[2]));
            let size = self.area.get(f as usize).copied().unwrap_or(0.0);
            let c = 0.5 * (a + b);
            if let Some(m) =
                mass.get_mut((((c - lo) / (hi - lo) * BINS as f64).max(0.0) as usize).min(BINS - 1))
            {
                *m += size;
            }
            for (k, s) in section.iter_mut().enumerate() {
                let x = plane(k);
                if a <= x && x < b {
                    *s += size.sqrt();
                }
            }
        }
        // Between the first and last tenth of the area.
        let (mut acc, mut first, mut last) = (0.0, BINS, 0);
        for (k, &m) in mass.iter().enumerate() {
            acc += m;
            if acc >= 0.1 * w && first == BINS {
                first = k;
            }
            if acc <= 0.9 * w {
                last = k;
            }
        }
        let (k, least) = (first..=last.max(first))
            .filter_map(|k| section.get(k).map(|&s| (k, s)))
            .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))?;
        let typical = section.iter().sum::<f64>() / BINS as f64;
        if least * 3.0 > typical {
            return None;
        }
        // The faces a bin or more from the cut are the two sides' cores; the faces
        // between go to the core they are fewest edges from (so a solid's own thin edge
        // near the cut stays with it, reached over its own faces, not across the neck).
        let cut = plane(k);
        let reach = 3.0 * (hi - lo) / BINS as f64;
        let local = Local::new(self.area.len(), faces);
        let mut side: Vec<Option<bool>> = along
            .iter()
            .map(|&x| {
                (x < cut - reach)
                    .then_some(false)
                    .or((x > cut + reach).then_some(true))
            })
            .collect();
        let mut front: std::collections::VecDeque<usize> =
            (0..faces.len()).filter(|&i| side[i].is_some()).collect();
        while let Some(i) = front.pop_front() {
            let Some(s) = side[i] else {
                continue;
            };
            for &nb in self.graph.neighbors(faces[i] as usize) {
                if let Some(j) = local.get(nb) {
                    if side[j].is_none() {
                        side[j] = Some(s);
                        front.push_back(j);
                    }
                }
            }
        }
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for ((&f, &x), s) in faces.iter().zip(&along).zip(&side) {
            if s.unwrap_or(x >= cut) {
                b.push(f)
            } else {
                a.push(f)
            }
        }
        (a.len() >= MIN_FACES && b.len() >= MIN_FACES).then_some((a, b))
    }

    /// Both halves grown from the faces `seeds` (indices into `faces`, the first for
    /// side `false`) by a priority flood over the face graph restricted to `faces`
    /// (`local` maps a face to its index there): the face of least `cost(face, side)`
    /// on the rim of either half joins it next. `None` for a face the flood does not
    /// reach.
    fn flood(
        &self,
        faces: &[u32],
        local: &Local,
        seeds: [usize; 2],
        cost: impl Fn(usize, bool) -> f64,
    ) -> Vec<Option<bool>> {
        let mut label: Vec<Option<bool>> = vec![None; faces.len()];
        let mut heap = BinaryHeap::new();
        heap.push(Grow {
            cost: 0.0,
            face: seeds[0],
            side: false,
        });
        heap.push(Grow {
            cost: 0.0,
            face: seeds[1],
            side: true,
        });
        while let Some(Grow { face, side, .. }) = heap.pop() {
            match label.get_mut(face) {
                Some(l @ None) => *l = Some(side),
                _ => continue,
            }
            let Some(&f) = faces.get(face) else {
                continue;
            };
            for &nb in self.graph.neighbors(f as usize) {
                if let Some(j) = local.get(nb) {
                    if label.get(j).is_some_and(Option::is_none) {
                        heap.push(Grow {
                            cost: cost(j, side),
                            face: j,
                            side,
                        });
                    }
                }
            }
        }
        label
    }

    /// Lloyd iterations over the halves' lenses (as in Variational Shape Approximation,
    /// Cohen-Steiner, Alliez & Desbrun 2004): each face of `parent` goes to the half
    /// whose lens explains it best, grown from the face each lens explains best, and
    /// the halves are fitted again; so a cut follows the seam between two lenses
    /// rather than the halfway line between their centroids.
    fn lloyd(&self, parent: &Region, mut ra: Region, mut rb: Region) -> (Region, Region) {
        let faces = &parent.faces;
        let local = Local::new(self.area.len(), faces);
        for _ in 0..LENS_LLOYD {
            let cost = |r: &Region| -> Vec<f64> {
                faces
                    .iter()
                    .map(|&f| self.face_distance(r, f).unwrap_or(f64::INFINITY))
                    .collect()
            };
            let (ca, cb) = (cost(&ra), cost(&rb));
            let best = |c: &[f64], own: &Region| {
                own.faces
                    .iter()
                    .filter_map(|&f| local.get(f))
                    .min_by(|&i, &j| c[i].total_cmp(&c[j]).then(i.cmp(&j)))
            };
            let (Some(sa), Some(sb)) = (best(&ca, &ra), best(&cb, &rb)) else {
                break;
            };
            if sa == sb {
                break;
            }
            let label = self.flood(
                faces,
                &local,
                [sa, sb],
                |j, s| if s { cb[j] } else { ca[j] },
            );
            let (mut a, mut b) = (Vec::new(), Vec::new());
            for (i, l) in label.iter().enumerate() {
                let s = l.unwrap_or(cb[i] < ca[i]);
                if s {
                    b.push(faces[i])
                } else {
                    a.push(faces[i])
                }
            }
            if a.len() < MIN_FACES || b.len() < MIN_FACES || a == ra.faces {
                break;
            }
            let (Ok(na), Ok(nb)) = (self.child(parent, a, true), self.child(parent, b, true))
            else {
                break;
            };
            ra = na;
            rb = nb;
        }
        (ra, rb)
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

/// The index of each of a region's faces in its face list, by mesh triangle.
struct Local(Vec<u32>);

impl Local {
    /// The indices of `faces`, triangles of a mesh of `n`.
    fn new(n: usize, faces: &[u32]) -> Local {
        let mut index = vec![u32::MAX; n];
        for (i, &f) in faces.iter().enumerate() {
            if let Some(slot) = index.get_mut(f as usize) {
                *slot = i as u32;
            }
        }
        Local(index)
    }

    /// The index of triangle `f` in the list, if it is there.
    fn get(&self, f: u32) -> Option<usize> {
        self.0
            .get(f as usize)
            .filter(|&&i| i != u32::MAX)
            .map(|&i| i as usize)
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

/// A face waiting in the flood of a split.
#[derive(Clone, Copy, Debug)]
struct Grow {
    cost: f64,
    face: usize,
    side: bool,
}

impl PartialEq for Grow {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == std::cmp::Ordering::Equal
    }
}
impl Eq for Grow {}
impl PartialOrd for Grow {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Grow {
    /// The lowest cost first (a max-heap of reversed costs), ties by face and side.
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        other
            .cost
            .total_cmp(&self.cost)
            .then(other.face.cmp(&self.face))
            .then(other.side.cmp(&self.side))
    }
}

/// The area-weighted mean of the features `i` for which `pick(i)`; `None` without weight.
fn centre(feats: &[[f64; 6]], weights: &[f64], pick: impl Fn(usize) -> bool) -> Option<[f64; 6]> {
    let mut sum = [0.0; 6];
    let mut total = 0.0;
    for (i, (x, &w)) in feats.iter().zip(weights).enumerate() {
        if pick(i) {
            for k in 0..6 {
                sum[k] += x[k] * w;
            }
            total += w;
        }
    }
    (total > 0.0).then(|| sum.map(|v| v / total))
}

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
