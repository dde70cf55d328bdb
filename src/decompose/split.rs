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
use super::sheet::{Carried, Sheets, Source};
use super::{Budget, DomainError, DomainKind};
use crate::error::{Error, Result};
use crate::fit::plane::{PrincipalAxes, lens_rotation, orient_axis};
use crate::fit::surface::{Samples, SolverConfig, SurfaceFit, fit_side, geometric_distance};
use crate::fit::{FitConfig, FitQuality, Lens, LensFit, fit_faces, fit_faces_along};
use crate::math::{Mat3, Vec3};
use crate::mesh::{Adjacency, Mesh};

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
        if self.carried { self.angle.min(CLIP) } else { CLIP }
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
        let mut outcomes: Vec<Outcome> = self.evaluate(&model, 0..self.probes.len());
        // Probes by the domains their true paths cross.
        let mut crossing = self.crossing(&labels, regions.len());
        let mut limited = false;
        let mut errors: Vec<DomainError> = (0..regions.len())
            .map(|r| self.error(r, &regions[r], &crossing[r], &outcomes, &labels))
            .collect();
        loop {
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
                            matches!(self.share(r, o, p, &labels), Share::Blamed).then(|| o.clipped())
                        })
                        .sum();
                    let geo = self.budget.geometric.map_or(0.0, |g| (errors[r].geometric / g - 1.0).max(0.0));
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
            let before: f64 = affected.iter().map(|&k| outcomes[k as usize].clipped()).sum();
            let e = regions.len() as u32;
            // The first division (of the weightings, in order) that lowers the error.
            let mut chosen = None;
            for &w in &NORMAL_WEIGHTS {
                let Some((a, b)) = self.split(&regions[d], w) else {
                    continue;
                };
                let (Ok(ra), Ok(rb)) = (self.child(&regions[d], a), self.child(&regions[d], b)) else {
                    continue;
                };
                let trial = model.with(vec![
                    (d as u32, self.sheets_of(d as u32, &ra)),
                    (e, self.sheets_of(e, &rb)),
                ]);
                let after_out = self.evaluate(&trial, affected.iter().map(|&k| k as usize));
                let after: f64 = after_out.iter().map(Outcome::clipped).sum();
                if std::env::var_os("LF_DEBUG").is_some() {
                    eprintln!("split {d} w {w} ({} faces) -> {} {:?} / {} {:?}: affected {} before {before:.2} after {after:.2}", regions[d].faces.len(), ra.faces.len(), ra.kind, rb.faces.len(), rb.kind, affected.len());
                }
                // Worth a domain: at least one probe's clipped error, and a twentieth.
                if after < before - (CLIP).max(0.05 * before) || affected.is_empty() {
                    chosen = Some((ra, rb, trial, after_out));
                    break;
                }
            }
            let Some((ra, rb, trial, after_out)) = chosen else {
                if std::env::var_os("LF_DEBUG3").is_some() {
                    let mut v: Vec<String> = Vec::new();
                    for &k in &crossing[d] {
                        let (o, p) = (&outcomes[k as usize], &self.probes[k as usize]);
                        if matches!(self.share(d, o, p, &labels), Share::Blamed) {
                            v.push(format!("r{}/{} {} {:.3}", o.reach, p.faces.len(), if o.carried {"c"} else {"U"}, o.angle.to_degrees()));
                        }
                    }
                    eprintln!("frozen {d}: {} faces, rays {} within {:.4} blamed {}: {}", regions[d].faces.len(), errors[d].rays, errors[d].within, v.len(), v.join(", "));
                }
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
                .flat_map(|p| p.faces.iter().filter_map(|&f| labels.get(f as usize).copied()))
                .collect();
            for &f in &rb.faces {
                if let Some(l) = labels.get_mut(f as usize) {
                    *l = e;
                }
            }
            model = trial;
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
                    if p.faces.iter().any(|&f| labels.get(f as usize) == Some(&r)) {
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
        self.src
            .domain(r, &region.faces, &region.fit.lens, region.kind, region.along)
    }

    /// Lets the probes `which` out through `model`.
    fn evaluate(&self, model: &Sheets, which: impl Iterator<Item = usize>) -> Vec<Outcome> {
        let which: Vec<usize> = which.collect();
        which
            .par_iter()
            .map(|&k| {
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

    /// For each region, the probes whose true path crosses one of its faces.
    fn crossing(&self, labels: &[u32], count: usize) -> Vec<Vec<u32>> {
        let mut out = vec![Vec::new(); count];
        for (k, p) in self.probes.iter().enumerate() {
            let mut seen: Vec<u32> = p
                .faces
                .iter()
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
    fn error(&self, r: usize, region: &Region, crossing: &[u32], outcomes: &[Outcome], labels: &[u32]) -> DomainError {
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
        let rays = angles.len() + uncarried;
        angles.sort_unstable_by(f64::total_cmp);
        let optical = quantile(&angles, QUANTILE);
        let optical_rms = if angles.is_empty() {
            0.0
        } else {
            (angles.iter().map(|a| a * a).sum::<f64>() / angles.len() as f64).sqrt()
        };
        let optical_max = angles.last().copied().unwrap_or(0.0);
        // All but the allowed outliers (uncarried rays counting as beyond any angle).
        let allowed = outliers(rays);
        let within = if uncarried > allowed {
            f64::INFINITY
        } else {
            let keep = rays - allowed;
            keep.checked_sub(1)
                .and_then(|k| angles.get(k))
                .copied()
                .unwrap_or(0.0)
        };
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
        let tol = self.budget.tolerance;
        (tol == f64::INFINITY || e.within <= tol)
            && self.budget.geometric.is_none_or(|g| e.geometric <= g)
    }

    /// The distances of a region's face centroids to its nearer cap: the 95% area
    /// quantile over its part's size, the area-weighted RMS and the largest.
    fn geometric(&self, region: &Region) -> (f64, f64, f64) {
        let lens = &region.fit.lens;
        let mut pairs: Vec<(f64, f64)> = region
            .faces
            .iter()
            .filter_map(|&f| {
                let c = self.centroid.get(f as usize)?;
                let a = *self.area.get(f as usize)?;
                let q = lens.rotation * (c - lens.center);
                let u = 0.5 * (q.x * q.x + q.y * q.y);
                let d1 = geometric_distance(u, q.z, lens.v1, lens.rho1).abs();
                let d = match region.kind {
                    DomainKind::Shell => d1,
                    DomainKind::Lens => d1.min(geometric_distance(u, q.z, lens.v2(), lens.rho2).abs()),
                };
                Some((d, a))
            })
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
        let dist = |a: &[f64; 6], b: &[f64; 6]| -> f64 { a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum() };
        let mean = centre(&feats, &weights, |_| true)?;
        let far = |from: &[f64; 6]| -> usize {
            (0..feats.len())
                .max_by(|&i, &j| dist(&feats[i], from).total_cmp(&dist(&feats[j], from)).then(j.cmp(&i)))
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
        let local: std::collections::HashMap<u32, usize> =
            faces.iter().enumerate().map(|(i, &f)| (f, i)).collect();
        let nearest = |c: &[f64; 6]| {
            (0..feats.len())
                .min_by(|&i, &j| dist(&feats[i], c).total_cmp(&dist(&feats[j], c)).then(i.cmp(&j)))
                .unwrap_or(0)
        };
        let (sa, sb) = (nearest(&ca), nearest(&cb));
        if sa == sb {
            return None;
        }
        let mut label: Vec<Option<bool>> = vec![None; feats.len()];
        let mut heap = BinaryHeap::new();
        heap.push(Grow { cost: 0.0, face: sa, side: false });
        heap.push(Grow { cost: 0.0, face: sb, side: true });
        while let Some(Grow { face, side: s, .. }) = heap.pop() {
            if label[face].is_some() {
                continue;
            }
            label[face] = Some(s);
            let c = if s { &cb } else { &ca };
            for &nb in self.graph.neighbors(faces[face] as usize) {
                if let Some(&j) = local.get(&nb) {
                    if label[j].is_none() {
                        heap.push(Grow { cost: dist(&feats[j], c), face: j, side: s });
                    }
                }
            }
        }
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for (i, l) in label.iter().enumerate() {
            // A face the flood did not reach (the region is not connected): its side.
            let s = l.unwrap_or(side[i]);
            if s { b.push(faces[i]) } else { a.push(faces[i]) }
        }
        (a.len() >= MIN_FACES && b.len() >= MIN_FACES).then_some((a, b))
    }

    /// The region of `faces`, split off `parent`: a shell when its faces face one way
    /// along its own principal plane's normal, otherwise a lens along the parent's axis.
    fn child(&self, parent: &Region, faces: Vec<u32>) -> Result<Region> {
        let axis = parent.fit.lens.axis();
        if self.one_sided(&faces, &axis) < SHELL_FLUX {
            if let Ok(fit) = fit_faces_along(self.mesh, &faces, &axis, self.cfg) {
                if fit.quality.triangles[0] > 0 && fit.quality.triangles[1] > 0 {
                    let along = self.flux(&faces, &fit.lens.axis()) > 0.0;
                    return Ok(Region {
                        faces,
                        fit,
                        kind: DomainKind::Lens,
                        along,
                        frozen: false,
                    });
                }
            }
        }
        self.shell(faces)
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
            Ok(_) | Err(Error::Unfittable(_)) => self.shell(faces),
            Err(e) => Err(e),
        }
    }

    /// The area of `faces` projected on `axis`, signed by their outward normals.
    fn flux(&self, faces: &[u32], axis: &Vec3) -> f64 {
        faces
            .iter()
            .filter_map(|&f| Some(self.area.get(f as usize)? * self.normal.get(f as usize)?.dot(axis)))
            .sum()
    }

    /// How much `faces` face one way along `axis`: `|Σ a n·axis| / Σ a |n·axis|`.
    fn one_sided(&self, faces: &[u32], axis: &Vec3) -> f64 {
        let (mut signed, mut total) = (0.0, 0.0);
        for &f in faces {
            let (Some(a), Some(n)) = (self.area.get(f as usize), self.normal.get(f as usize)) else {
                continue;
            };
            let p = a * n.dot(axis);
            signed += p;
            total += p.abs();
        }
        if total > 0.0 { signed.abs() / total } else { 1.0 }
    }
}

/// What a probe means for a region (see [`Search::share`]).
enum Share {
    Blamed,
    Passed,
    Unreached,
}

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

/// The value below which a fraction `q` of the sorted `values` lie (0 for none).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let k = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted.get(k).copied().unwrap_or(0.0)
}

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
        second += (i * i.transpose() + j * j.transpose() + k * k.transpose() + g * g.transpose() * 9.0)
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
        rms: if total > 0.0 { (sum / total).sqrt() } else { 0.0 },
        max,
        points: s.len(),
        weight: total,
        iterations: 0,
    }
}
