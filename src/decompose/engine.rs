//! The partition engine: splits, refines and merges edge-connected regions of a face
//! graph over an abstract per-region model ([`RegionModel`]).
//!
//! The engine knows nothing of lenses: a model fits a proxy to a set of faces, prices
//! one face against a proxy, sorts faces into seed classes (the two surfaces of a
//! lens), and scores a region against the budget (a score `≤ 1` meets it).
//! `super::LensModel` is the lens model; the tests also drive the engine with a planar
//! model, on shapes whose answer is obvious.
//!
//! Invariants, checked by the tests: every face ends in exactly one region; every
//! region is edge-connected; the result is a pure function of the input (no hashing
//! order, no thread-count dependence: parallel maps are collected in order, sums are
//! taken in face order, every tie is broken by face or region index).
//!
//! # The sequence of partitions
//!
//! The engine builds a sequence of partitions `P₀, P₁, …` with one region more at each
//! step, and stops at the first one whose splittable regions all meet the budget, or
//! at the region limit. How `P_{k+1}` is made from `P_k` does not depend on the
//! tolerance's value — only on the ordering of region scores (and of scores times a
//! function of the regions' weights), which a change of the tolerance scales
//! uniformly — so a larger tolerance stops the same sequence earlier: the number of
//! regions the search ends with falls monotonically as the tolerance grows, by
//! construction. (The joining pass after the search, below, depends on the tolerance
//! and can only lower the count further; the tests check the final count is monotone
//! on their shapes.)
//!
//! One step:
//! 1. **Split** the region to split next: of the splittable regions outside the
//!    budget, the one with the highest score times `√(weight share)` (a large region
//!    far off its proxy before a sliver only worse by ratio), along the best of four
//!    cuts:
//!    perpendicular to the two principal directions of its faces in its proxy's plane,
//!    each at the area-weighted median, a radial cut (inside/outside the median
//!    distance from the axis), and an error-driven cut (its worse-fitting half against
//!    the rest). A cut only seeds two proxies: the two regions are grown from the
//!    proxies' best-fitting faces by a priority flood, so the boundary follows the
//!    faces' costs (creases, curvature changes), not the cut.
//! 2. **Refine** the two new regions together with their neighbours by Lloyd
//!    iterations in the manner of Variational Shape Approximation (Cohen-Steiner,
//!    Alliez & Desbrun 2004): reseed each region at its best-fitting face of each seed
//!    class, regrow all of them at once by the flood, refit the ones that changed.
//! 3. **Merge pass** (VSA's teleportation): if the two adjacent regions whose union
//!    fits best would, merged, still score below the worst region, merge them and
//!    spend the freed region on splitting the worst one; keep the result only when the
//!    ranked scores improve. The count stays the same; earlier poor splits are undone.
//!
//! After the search, **joining**: adjacent regions that both meet the budget and whose
//! refitted union still does join, the best-scoring union first, until none does
//! (a split may peel off a piece that its neighbour explains within the budget).
//!
//! # The flood
//!
//! Regions grow from their seeds through the face graph, cheapest (face, region) pair
//! first. A region seeded on both surfaces of a lens grows from both; where two growths
//! of one region end up apart (a neighbour took the faces between them), the smaller
//! piece is handed to its neighbours by a second flood, so that every region stays
//! edge-connected.

use std::cmp::{Ordering, Reverse};
use std::collections::{BinaryHeap, HashMap, HashSet};

use rayon::prelude::*;

use crate::error::Result;

/// Edge adjacency of the faces of a mesh.
pub(crate) trait FaceGraph: Sync {
    /// Number of faces.
    fn face_count(&self) -> usize;
    /// The faces sharing an edge with `face` (repeats allowed).
    fn neighbors(&self, face: u32) -> &[u32];
}

/// Seed classes a model may sort faces into ([`RegionModel::seed_class`]).
pub(crate) const SEED_CLASSES: usize = 2;

/// What the engine needs from a model of one region.
pub(crate) trait RegionModel: Sync {
    /// A fitted description of one region.
    type Proxy: Clone + Send + Sync;
    /// Whether the search must stop now (its caller's deadline or cancel flag): the
    /// engine then ends at its next loop head with the partition it has.
    fn interrupted(&self) -> bool {
        false
    }
    /// Fits a proxy to a non-empty set of faces; `hint` is the proxy of the region the
    /// faces come from, if any (a lens model keeps its axis when that fits better).
    fn fit(&self, faces: &[u32], hint: Option<&Self::Proxy>) -> Result<Self::Proxy>;
    /// A more thorough [`RegionModel::fit`], for the regions a split or a merge makes
    /// (a lens model also tries its fitter's own choice of axis there).
    fn refit(&self, faces: &[u32], hint: Option<&Self::Proxy>) -> Result<Self::Proxy> {
        self.fit(faces, hint)
    }
    /// The cost of giving `face` to `proxy` (finite, `≥ 0`); the flood grows regions in
    /// order of increasing cost.
    fn cost(&self, proxy: &Self::Proxy, face: u32) -> f64;
    /// The region's error relative to the budget: `≤ 1` meets it.
    fn score(&self, proxy: &Self::Proxy, faces: &[u32]) -> f64;
    /// Coordinates of `face` in the proxy's plane, for choosing cuts.
    fn plane_coords(&self, proxy: &Self::Proxy, face: u32) -> [f64; 2];
    /// The weight of `face` in medians and moments (its area).
    fn weight(&self, face: u32) -> f64;
    /// The seed class of `face` under `proxy` (`< SEED_CLASSES`), or `None` when it
    /// should not seed: a region is regrown from its best face of each class.
    fn seed_class(&self, proxy: &Self::Proxy, face: u32) -> Option<usize>;
}

/// Knobs of the engine.
#[derive(Clone, Copy, Debug)]
pub(crate) struct EngineConfig {
    /// Stop when the partition has this many regions.
    pub max_regions: usize,
    /// Lloyd iterations after each split (the refinement also stops when no face moves).
    pub lloyd_iterations: usize,
    /// A region with fewer faces than twice this is not split.
    pub min_region_faces: usize,
    /// Merge-and-resplit attempts after each split.
    pub merge_attempts: usize,
    /// Refine the neighbours of a split region with its two halves (better boundaries
    /// between old regions, at a cost that grows with the regions' size).
    pub refine_neighbours: bool,
}

/// One region of a finished partition.
#[derive(Clone, Debug)]
pub(crate) struct Region<P> {
    /// Faces, ascending.
    pub faces: Vec<u32>,
    /// The proxy fitted to these faces (or, if that fit failed, the last proxy that
    /// fitted them approximately).
    pub proxy: P,
    /// [`RegionModel::score`] of the proxy over the faces (as the search sampled them).
    #[cfg_attr(not(test), allow(dead_code))]
    pub score: f64,
}

/// A finished partition: regions ordered by their smallest face, and each face's region.
#[derive(Clone, Debug)]
pub(crate) struct Partition<P> {
    /// The regions, ordered by their smallest face.
    pub regions: Vec<Region<P>>,
    /// `labels[f]` is the index in `regions` of the region holding face `f`.
    pub labels: Vec<u32>,
    /// The search stopped at [`EngineConfig::max_regions`] with a region still outside
    /// the budget (joining regions afterwards may have lowered the count).
    pub limited: bool,
}

const FREE: u32 = u32::MAX;

/// A candidate cut as ranked before growing: its two sides' scores, the cut's index,
/// the two sides' faces and their proxies.
type RankedCut<P> = (f64, f64, usize, Vec<u32>, Vec<u32>, P, P);

/// A union of two regions as [`Engine::join_within_budget`] tried it: its proxy, score
/// and energy when it meets the budget.
type Union<P> = Option<(P, f64, f64)>;

/// Grow-and-refit rounds spent on each candidate cut before the cuts are compared.
const TRIAL_ROUNDS: usize = 2;
/// A union explained by one proxy with at most this many times the energy of its two
/// regions apart is a candidate for the merge pass.
const MERGE_ENERGY: f64 = 2.0;
/// How many of the best-ranked cuts are grown and compared.
const TRIAL_GROWS: usize = 2;

#[derive(Clone)]
struct Slot<P> {
    faces: Vec<u32>,
    proxy: P,
    score: f64,
    /// Sum of the faces' costs against the proxy (the flood's objective).
    energy: f64,
    splittable: bool,
    version: u64,
}

struct Engine<'a, M: RegionModel, G: FaceGraph> {
    model: &'a M,
    graph: &'a G,
    cfg: EngineConfig,
    labels: Vec<u32>,
    /// Scratch for [`grow`] and [`flood`], one entry per face.
    scratch: Scratch,
    slots: Vec<Slot<M::Proxy>>,
    next_version: u64,
    /// Estimated scores of merged pairs, by the pair's versions.
    merge_cache: HashMap<(u64, u64), f64>,
    /// Merge-and-resplit attempts that did not pay, by the versions of the pair and
    /// of the region to split: not tried again.
    merge_rejected: HashSet<(u64, u64, u64)>,
    /// See [`Partition::limited`].
    limited: bool,
}

/// Partitions the faces, starting from `initial` (disjoint, edge-connected, covering
/// every face: typically the connected components).
pub(crate) fn partition<M: RegionModel, G: FaceGraph>(
    model: &M,
    graph: &G,
    initial: Vec<Vec<u32>>,
    cfg: EngineConfig,
) -> Result<Partition<M::Proxy>> {
    let frozen = vec![false; initial.len()];
    partition_frozen(model, graph, initial, &frozen, cfg)
}

/// [`partition`], leaving the initial regions marked in `frozen` as they are (never
/// split: the caller knows they meet the budget better than the model's estimate).
pub(crate) fn partition_frozen<M: RegionModel, G: FaceGraph>(
    model: &M,
    graph: &G,
    initial: Vec<Vec<u32>>,
    frozen: &[bool],
    cfg: EngineConfig,
) -> Result<Partition<M::Proxy>> {
    let n = graph.face_count();
    let mut labels = vec![FREE; n];
    for (r, faces) in initial.iter().enumerate() {
        for &f in faces {
            labels[f as usize] = r as u32;
        }
    }
    let fitted: Vec<Result<(M::Proxy, f64, f64)>> = initial
        .par_iter()
        .map(|faces| {
            let p = model.refit(faces, None)?;
            let (s, e) = evaluate(model, &p, faces);
            Ok((p, s, e))
        })
        .collect();
    let mut slots = Vec::with_capacity(initial.len());
    for (version, (mut faces, fit)) in initial.into_iter().zip(fitted).enumerate() {
        let (proxy, score, energy) = fit?;
        faces.sort_unstable();
        slots.push(Slot {
            faces,
            proxy,
            score,
            energy,
            splittable: !frozen.get(version).copied().unwrap_or(false),
            version: version as u64,
        });
    }
    let mut engine = Engine {
        model,
        graph,
        cfg,
        labels,
        scratch: Scratch {
            piece: vec![u32::MAX; n],
            pushed: vec![0; n],
            stamp: 0,
        },
        next_version: slots.len() as u64,
        slots,
        merge_cache: HashMap::new(),
        merge_rejected: HashSet::new(),
        limited: false,
    };
    engine.run();
    engine.join_within_budget();
    Ok(engine.finish())
}

/// Refines given regions (disjoint, edge-connected, covering every face) with their
/// proxies by `iterations` Lloyd iterations over all of them at once; the count stays.
pub(crate) fn refine<M: RegionModel, G: FaceGraph>(
    model: &M,
    graph: &G,
    regions: Vec<(Vec<u32>, M::Proxy)>,
    iterations: usize,
) -> Partition<M::Proxy> {
    let n = graph.face_count();
    let mut labels = vec![FREE; n];
    for (r, (faces, _)) in regions.iter().enumerate() {
        for &f in faces {
            labels[f as usize] = r as u32;
        }
    }
    let slots: Vec<Slot<M::Proxy>> = regions
        .into_par_iter()
        .enumerate()
        .map(|(version, (mut faces, proxy))| {
            faces.sort_unstable();
            let (score, energy) = evaluate(model, &proxy, &faces);
            Slot {
                faces,
                proxy,
                score,
                energy,
                splittable: true,
                version: version as u64,
            }
        })
        .collect();
    let count = slots.len();
    let mut engine = Engine {
        model,
        graph,
        cfg: EngineConfig {
            max_regions: count,
            lloyd_iterations: iterations,
            min_region_faces: 1,
            merge_attempts: 0,
            refine_neighbours: false,
        },
        labels,
        scratch: Scratch {
            piece: vec![u32::MAX; n],
            pushed: vec![0; n],
            stamp: 0,
        },
        next_version: count as u64,
        slots,
        merge_cache: HashMap::new(),
        merge_rejected: HashSet::new(),
        limited: false,
    };
    if count > 1 {
        let all: Vec<usize> = (0..count).collect();
        engine.lloyd(&all);
        engine.join_within_budget();
    }
    engine.finish()
}

fn cmp_f64(a: f64, b: f64) -> Ordering {
    a.total_cmp(&b)
}

/// A proxy's score over `faces` and its energy (the sum of the faces' costs, added in
/// face order so that the sum does not depend on the thread count). Regions of more
/// than [`EVAL_SAMPLE`] faces are judged on an evenly spread sample of that many (the
/// energy scaled up to the whole region): the search compares regions, it does not
/// report them.
fn evaluate<M: RegionModel>(model: &M, proxy: &M::Proxy, faces: &[u32]) -> (f64, f64) {
    let step = faces.len().div_ceil(EVAL_SAMPLE).max(1);
    let sample: Vec<u32>;
    let faces = if step > 1 {
        sample = faces.iter().step_by(step).copied().collect();
        &sample[..]
    } else {
        faces
    };
    let costs: Vec<f64> = faces.par_iter().map(|&f| model.cost(proxy, f)).collect();
    (
        model.score(proxy, faces),
        costs.iter().sum::<f64>() * step as f64,
    )
}

/// The most faces [`evaluate`] looks at.
const EVAL_SAMPLE: usize = 1024;

/// The best-fitting face of each seed class of `faces` under `proxy` (ties: the
/// smaller face); the best face overall when no face has a class.
fn seeds<M: RegionModel>(model: &M, proxy: &M::Proxy, faces: &[u32]) -> Vec<u32> {
    let costs: Vec<(f64, Option<usize>)> = faces
        .par_iter()
        .map(|&f| (model.cost(proxy, f), model.seed_class(proxy, f)))
        .collect();
    let mut best: [Option<usize>; SEED_CLASSES] = [None; SEED_CLASSES];
    let mut overall: Option<usize> = None;
    for (i, &(c, class)) in costs.iter().enumerate() {
        let better = |b: Option<usize>| b.is_none_or(|b| cmp_f64(c, costs[b].0) == Ordering::Less);
        if better(overall) {
            overall = Some(i);
        }
        if let Some(k) = class.filter(|&k| k < SEED_CLASSES) {
            if better(best[k]) {
                best[k] = Some(i);
            }
        }
    }
    let mut out: Vec<u32> = best.iter().flatten().map(|&i| faces[i]).collect();
    if out.is_empty() {
        out.extend(overall.map(|i| faces[i]));
    }
    out
}

impl<M: RegionModel, G: FaceGraph> Engine<'_, M, G> {
    fn run(&mut self) {
        while let Some(w) = self.next_to_split() {
            if self.model.interrupted() {
                return;
            }
            if self.slots.len() >= self.cfg.max_regions {
                self.limited = true;
                break;
            }
            let old_faces = self.slots[w].faces.clone();
            match self.split(w) {
                Some(new) => {
                    let mut active = vec![w, new];
                    if self.cfg.refine_neighbours {
                        active.extend(self.neighbours_of(&old_faces));
                    }
                    active.sort_unstable();
                    active.dedup();
                    self.lloyd(&active);
                    self.merge_pass();
                }
                None => self.slots[w].splittable = false,
            }
        }
    }

    /// Joins adjacent regions while their union still meets the budget: of the pairs of
    /// adjacent regions that both meet it, the one whose union, refitted, scores lowest
    /// joins, and again, until no union meets the budget. A split can peel off a piece
    /// that would have met the budget with its neighbour (the search judges regions on
    /// samples, and a cut is chosen before the regrowth that settles it): this gives
    /// back the domains the budget does not need. Regions outside the budget are left
    /// as they are.
    fn join_within_budget(&mut self) {
        // Unions tried, by the two regions' versions: a region keeps its version until
        // it changes, so each pair is fitted once.
        let mut tried: HashMap<(u64, u64), Union<M::Proxy>> = HashMap::new();
        loop {
            if self.model.interrupted() {
                return;
            }
            let key = |s: &Self, a: usize, b: usize| (s.slots[a].version, s.slots[b].version);
            let pairs: Vec<(usize, usize)> = self
                .adjacent_pairs()
                .into_iter()
                .filter(|&(a, b)| self.slots[a].score <= 1.0 && self.slots[b].score <= 1.0)
                .collect();
            let todo: Vec<(usize, usize)> = pairs
                .iter()
                .copied()
                .filter(|&(a, b)| !tried.contains_key(&key(self, a, b)))
                .collect();
            let unions: Vec<Union<M::Proxy>> = todo
                .par_iter()
                .map(|&(a, b)| {
                    let faces = merged(&self.slots[a].faces, &self.slots[b].faces);
                    let hint = if self.slots[a].faces.len() >= self.slots[b].faces.len() {
                        &self.slots[a].proxy
                    } else {
                        &self.slots[b].proxy
                    };
                    let p = self.model.refit(&faces, Some(hint)).ok()?;
                    let (s, e) = evaluate(self.model, &p, &faces);
                    (s <= 1.0).then_some((p, s, e))
                })
                .collect();
            for (&(a, b), u) in todo.iter().zip(unions) {
                tried.insert(key(self, a, b), u);
            }
            let mut best: Option<(usize, usize, f64, f64)> = None;
            for &(a, b) in &pairs {
                if let Some(Some((_, s, e))) = tried.get(&key(self, a, b)) {
                    if best.is_none_or(|(_, _, bs, be)| {
                        cmp_f64(*s, bs).then(cmp_f64(*e, be)) == Ordering::Less
                    }) {
                        best = Some((a, b, *s, *e));
                    }
                }
            }
            let Some((a, b, score, energy)) = best else {
                return;
            };
            let Some(Some((proxy, _, _))) = tried.remove(&key(self, a, b)) else {
                return;
            };
            let faces = merged(&self.slots[a].faces, &self.slots[b].faces);
            self.replace_pair(a, b, faces, proxy, score, energy);
        }
    }

    /// The region to split next: of the splittable regions outside the budget (score
    /// `> 1`), the one with the highest score times the square root of its share of
    /// the total weight — a large region far off its proxy before a sliver that is
    /// only worse by ratio (a region of a face or two may never meet the budget, and
    /// splitting it buys little). Ties go to the higher energy, then the smaller first
    /// face. `None` when every splittable region meets the budget.
    fn next_to_split(&self) -> Option<usize> {
        let weights: Vec<f64> = self
            .slots
            .iter()
            .map(|s| s.faces.iter().map(|&f| self.model.weight(f)).sum())
            .collect();
        let total: f64 = weights.iter().sum();
        let priority = |r: usize| {
            if total > 0.0 {
                self.slots[r].score * (weights[r] / total).sqrt()
            } else {
                self.slots[r].score
            }
        };
        (0..self.slots.len())
            .filter(|&r| self.slots[r].splittable && self.slots[r].score > 1.0)
            .max_by(|&a, &b| {
                let (x, y) = (&self.slots[a], &self.slots[b]);
                cmp_f64(priority(a), priority(b))
                    .then_with(|| cmp_f64(x.energy, y.energy))
                    .then_with(|| y.faces[0].cmp(&x.faces[0]))
            })
    }

    /// The region with the highest score among those `keep` accepts; at equal scores
    /// the one with the higher energy (the larger misfit), then the smaller first face.
    fn worst_among(&self, keep: impl Fn(usize) -> bool) -> Option<usize> {
        (0..self.slots.len()).filter(|&r| keep(r)).max_by(|&a, &b| {
            let (x, y) = (&self.slots[a], &self.slots[b]);
            cmp_f64(x.score, y.score)
                .then_with(|| cmp_f64(x.energy, y.energy))
                .then_with(|| y.faces[0].cmp(&x.faces[0]))
        })
    }

    /// Region scores, worst first, then the total energy: partitions with the same
    /// count compare by this vector lexicographically (a lower worst score wins; at
    /// equal worst, the second worst decides, …; at equal scores, the lower energy).
    fn ranked_scores(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self.slots.iter().map(|s| s.score).collect();
        v.sort_by(|a, b| cmp_f64(*b, *a));
        v.push(self.slots.iter().map(|s| s.energy).sum());
        v
    }

    fn bump(&mut self) -> u64 {
        self.next_version += 1;
        self.next_version
    }

    /// Regions (other than the owners of `faces`) sharing an edge with `faces`.
    fn neighbours_of(&self, faces: &[u32]) -> Vec<usize> {
        let mut own: Vec<u32> = faces.iter().map(|&f| self.labels[f as usize]).collect();
        own.sort_unstable();
        own.dedup();
        let mut out: Vec<usize> = faces
            .iter()
            .flat_map(|&f| self.graph.neighbors(f).iter())
            .map(|&g| self.labels[g as usize])
            .filter(|l| *l != FREE && own.binary_search(l).is_err())
            .map(|l| l as usize)
            .collect();
        out.sort_unstable();
        out.dedup();
        out
    }

    /// Splits region `w` in two; the second half gets a new index, returned.
    /// `None` when the region is too small or no cut yields two fittable halves.
    fn split(&mut self, w: usize) -> Option<usize> {
        let faces = self.slots[w].faces.clone();
        let min = self.cfg.min_region_faces.max(1);
        if faces.len() < 2 * min {
            return None;
        }
        let proxy = self.slots[w].proxy.clone();
        let coords: Vec<[f64; 2]> = faces
            .par_iter()
            .map(|&f| self.model.plane_coords(&proxy, f))
            .collect();
        let weights: Vec<f64> = faces.iter().map(|&f| self.model.weight(f)).collect();
        let mut keys = cut_keys(&coords, &weights);
        // The error-driven cut: the faces that fit the current proxy worst against the rest.
        keys.push(
            faces
                .par_iter()
                .zip(&weights)
                .map(|(&f, &wt)| {
                    let c = self.model.cost(&proxy, f);
                    if wt > 0.0 { c / wt } else { c }
                })
                .collect(),
        );
        let new_label = self.slots.len() as u32;
        let mut best: Option<(f64, f64, Trial<M::Proxy>)> = None;
        // Rank the cuts by their two sides as cut, then grow the most promising ones.
        let mut ranked: Vec<RankedCut<M::Proxy>> = keys
            .iter()
            .enumerate()
            .filter_map(|(k, key)| {
                let (a, b) = median_cut(&faces, key, &weights, min);
                let parent = &self.slots[w].proxy;
                let (pa, pb) = rayon::join(
                    || self.model.fit(&a, Some(parent)),
                    || self.model.fit(&b, Some(parent)),
                );
                let (pa, pb) = (pa.ok()?, pb.ok()?);
                let ((sa, ea), (sb, eb)) = rayon::join(
                    || evaluate(self.model, &pa, &a),
                    || evaluate(self.model, &pb, &b),
                );
                Some((sa.max(sb), ea + eb, k, a, b, pa, pb))
            })
            .collect();
        ranked.sort_by(|x, y| {
            cmp_f64(x.0, y.0)
                .then(cmp_f64(x.1, y.1))
                .then(x.2.cmp(&y.2))
        });
        ranked.truncate(TRIAL_GROWS);
        for (_, _, _, side_a, side_b, pa, pb) in ranked {
            let Some(trial) = self.trial_split(w, new_label, &faces, side_a, side_b, pa, pb) else {
                continue;
            };
            let worst = trial.score_a.max(trial.score_b);
            let energy = trial.energy_a + trial.energy_b;
            let better = best.as_ref().is_none_or(|(bw, be, _)| {
                cmp_f64(worst, *bw).then_with(|| cmp_f64(energy, *be)) == Ordering::Less
            });
            if better {
                best = Some((worst, energy, trial));
            }
        }
        // A cut that leaves a region no proxy describes is no split at all.
        let (_, _, t) = best.filter(|(worst, _, _)| worst.is_finite())?;
        // Refit the winner on the regions it grew; keep the cut's proxy where that is
        // better.
        let refit = |faces: &[u32], proxy: M::Proxy, score: f64, energy: f64| match self
            .model
            .refit(faces, Some(&proxy))
        {
            Ok(p) => {
                let (s, e) = evaluate(self.model, &p, faces);
                if cmp_f64(s, score).then(cmp_f64(e, energy)) == Ordering::Greater {
                    (proxy, score, energy)
                } else {
                    (p, s, e)
                }
            }
            Err(_) => (proxy, score, energy),
        };
        let ((proxy_a, score_a, energy_a), (proxy_b, score_b, energy_b)) = rayon::join(
            || refit(&t.faces_a, t.proxy_a, t.score_a, t.energy_a),
            || refit(&t.faces_b, t.proxy_b, t.score_b, t.energy_b),
        );
        for &f in &t.faces_b {
            self.labels[f as usize] = new_label;
        }
        let va = self.bump();
        let vb = self.bump();
        self.slots[w] = Slot {
            faces: t.faces_a,
            proxy: proxy_a,
            score: score_a,
            energy: energy_a,
            splittable: true,
            version: va,
        };
        self.slots.push(Slot {
            faces: t.faces_b,
            proxy: proxy_b,
            score: score_b,
            energy: energy_b,
            splittable: true,
            version: vb,
        });
        Some(new_label as usize)
    }

    /// Grows the two sides of a cut of `faces` (region `w`) from their proxies' seeds
    /// and scores them with those proxies. Labels are restored.
    #[allow(clippy::too_many_arguments)]
    fn trial_split(
        &mut self,
        w: usize,
        new_label: u32,
        faces: &[u32],
        side_a: Vec<u32>,
        side_b: Vec<u32>,
        pa: M::Proxy,
        pb: M::Proxy,
    ) -> Option<Trial<M::Proxy>> {
        let (mut proxy_a, mut proxy_b) = (pa, pb);
        let (mut faces_a, mut faces_b) = (side_a, side_b);
        for round in 0..TRIAL_ROUNDS {
            if round > 0 {
                // Refit both on what they grew, and grow again.
                let (fa, fb) = rayon::join(
                    || self.model.fit(&faces_a, Some(&proxy_a)),
                    || self.model.fit(&faces_b, Some(&proxy_b)),
                );
                match (fa, fb) {
                    (Ok(a), Ok(b)) => (proxy_a, proxy_b) = (a, b),
                    _ => break,
                }
            }
            let mut sources: Vec<(u32, &M::Proxy, u32)> = Vec::new();
            for s in seeds(self.model, &proxy_a, &faces_a) {
                sources.push((w as u32, &proxy_a, s));
            }
            for s in seeds(self.model, &proxy_b, &faces_b) {
                sources.push((new_label, &proxy_b, s));
            }
            grow(
                self.model,
                self.graph,
                &mut self.labels,
                &mut self.scratch,
                faces,
                &sources,
            );
            let mut grown_a = Vec::with_capacity(faces.len());
            let mut grown_b = Vec::with_capacity(faces.len());
            for &f in faces {
                if self.labels[f as usize] == new_label {
                    grown_b.push(f);
                } else {
                    grown_a.push(f);
                }
                self.labels[f as usize] = w as u32;
            }
            if grown_a.is_empty() || grown_b.is_empty() {
                return None;
            }
            let unchanged = grown_a == faces_a;
            (faces_a, faces_b) = (grown_a, grown_b);
            if unchanged {
                break;
            }
        }
        let ((score_a, energy_a), (score_b, energy_b)) = rayon::join(
            || evaluate(self.model, &proxy_a, &faces_a),
            || evaluate(self.model, &proxy_b, &faces_b),
        );
        Some(Trial {
            faces_a,
            faces_b,
            proxy_a,
            proxy_b,
            score_a,
            score_b,
            energy_a,
            energy_b,
        })
    }

    /// Lloyd refinement of the regions in `active` (sorted, distinct): reseed each at
    /// its best faces, regrow them together, refit the ones that changed.
    fn lloyd(&mut self, active: &[usize]) {
        let mut pool: Vec<u32> = active
            .iter()
            .flat_map(|&r| self.slots[r].faces.iter().copied())
            .collect();
        pool.sort_unstable();
        let worst_of = |e: &Self| {
            active
                .iter()
                .map(|&r| e.slots[r].score)
                .fold(f64::NEG_INFINITY, f64::max)
        };
        for _ in 0..self.cfg.lloyd_iterations {
            if self.model.interrupted() {
                return;
            }
            let worst_before = worst_of(self);
            let saved: Vec<Slot<M::Proxy>> =
                active.iter().map(|&r| self.slots[r].clone()).collect();
            let seed_lists: Vec<Vec<u32>> = active
                .par_iter()
                .map(|&r| seeds(self.model, &self.slots[r].proxy, &self.slots[r].faces))
                .collect();
            let before: Vec<u32> = pool.iter().map(|&f| self.labels[f as usize]).collect();
            let sources: Vec<(u32, &M::Proxy, u32)> = active
                .iter()
                .zip(&seed_lists)
                .flat_map(|(&r, list)| list.iter().map(move |&s| (r as u32, r, s)))
                .map(|(l, r, s)| (l, &self.slots[r].proxy, s))
                .collect();
            grow(
                self.model,
                self.graph,
                &mut self.labels,
                &mut self.scratch,
                &pool,
                &sources,
            );
            // A face left unreached (impossible in a connected pool) keeps its region.
            for (&f, &b) in pool.iter().zip(&before) {
                if self.labels[f as usize] == FREE {
                    self.labels[f as usize] = b;
                }
            }
            let mut changed: Vec<usize> = pool
                .iter()
                .zip(&before)
                .filter(|(f, b)| self.labels[**f as usize] != **b)
                .flat_map(|(f, b)| [self.labels[*f as usize] as usize, *b as usize])
                .collect();
            changed.sort_unstable();
            changed.dedup();
            if changed.is_empty() {
                break;
            }
            for &r in &changed {
                self.slots[r].faces.clear();
            }
            for &f in &pool {
                let l = self.labels[f as usize] as usize;
                if changed.binary_search(&l).is_ok() {
                    self.slots[l].faces.push(f);
                }
            }
            let refits: Vec<(M::Proxy, f64, f64)> = changed
                .par_iter()
                .map(|&r| {
                    let s = &self.slots[r];
                    match self.model.fit(&s.faces, Some(&s.proxy)) {
                        Ok(proxy) => {
                            let (score, energy) = evaluate(self.model, &proxy, &s.faces);
                            (proxy, score, energy)
                        }
                        // No proxy fits the new region: this iteration made it worse.
                        Err(_) => (s.proxy.clone(), f64::INFINITY, f64::INFINITY),
                    }
                })
                .collect();
            for (&r, (proxy, score, energy)) in changed.iter().zip(refits) {
                let v = self.bump();
                let s = &mut self.slots[r];
                s.proxy = proxy;
                s.score = score;
                s.energy = energy;
                s.splittable = true;
                s.version = v;
            }
            // Lloyd iterations with fitted proxies need not improve: undo one that makes
            // the worst region worse, and stop.
            let worst_after = worst_of(self);
            if cmp_f64(worst_after, worst_before) == Ordering::Greater
                && cmp_f64(worst_after - worst_before, 1e-9 * worst_before.abs())
                    == Ordering::Greater
            {
                for (&f, &b) in pool.iter().zip(&before) {
                    self.labels[f as usize] = b;
                }
                for (&r, slot) in active.iter().zip(saved) {
                    self.slots[r] = slot;
                }
                break;
            }
        }
    }

    /// Adjacent region pairs `(a, b)`, `a < b`, ascending.
    fn adjacent_pairs(&self) -> Vec<(usize, usize)> {
        let mut pairs = Vec::new();
        for f in 0..self.graph.face_count() as u32 {
            let a = self.labels[f as usize];
            for &g in self.graph.neighbors(f) {
                let b = self.labels[g as usize];
                if a < b {
                    pairs.push((a as usize, b as usize));
                }
            }
        }
        pairs.sort_unstable();
        pairs.dedup();
        pairs
    }

    /// An estimate of the score of the union of regions `a` and `b`, without fitting:
    /// the better of the two regions' proxies over the union, when the union is
    /// redundant — one proxy explains it with at most [`MERGE_ENERGY`] times the two
    /// regions' energy — and infinity otherwise. Cached by versions.
    fn merge_estimates(&mut self, pairs: &[(usize, usize)]) -> Vec<f64> {
        let key = |s: &Self, a: usize, b: usize| (s.slots[a].version, s.slots[b].version);
        let todo: Vec<(usize, usize)> = pairs
            .iter()
            .copied()
            .filter(|&(a, b)| !self.merge_cache.contains_key(&key(self, a, b)))
            .collect();
        let computed: Vec<f64> = todo
            .par_iter()
            .map(|&(a, b)| {
                let faces = merged(&self.slots[a].faces, &self.slots[b].faces);
                let (sa, ea) = evaluate(self.model, &self.slots[a].proxy, &faces);
                let (sb, eb) = evaluate(self.model, &self.slots[b].proxy, &faces);
                let apart = self.slots[a].energy + self.slots[b].energy;
                if ea.min(eb) <= MERGE_ENERGY * apart {
                    sa.min(sb)
                } else {
                    f64::INFINITY
                }
            })
            .collect();
        for (&(a, b), s) in todo.iter().zip(computed) {
            let k = key(self, a, b);
            self.merge_cache.insert(k, s);
        }
        pairs
            .iter()
            .map(|&(a, b)| {
                self.merge_cache
                    .get(&key(self, a, b))
                    .copied()
                    .unwrap_or(f64::INFINITY)
            })
            .collect()
    }

    /// Merge-and-resplit at constant count, kept only when the ranked scores improve.
    fn merge_pass(&mut self) {
        for _ in 0..self.cfg.merge_attempts {
            if self.slots.len() < 3 {
                return;
            }
            let pairs = self.adjacent_pairs();
            let estimates = self.merge_estimates(&pairs);
            let Some((k, estimate)) = estimates
                .iter()
                .copied()
                .enumerate()
                .min_by(|x, y| cmp_f64(x.1, y.1).then(x.0.cmp(&y.0)))
            else {
                return;
            };
            let (a, b) = pairs[k];
            let Some(w) = self.worst_among(|r| r != a && r != b && self.slots[r].splittable) else {
                return;
            };
            let before = self.ranked_scores();
            let worst = self.slots[w].score;
            if !estimate.is_finite() || estimate >= worst || worst < before[0] {
                return;
            }
            let attempt = (
                self.slots[a].version,
                self.slots[b].version,
                self.slots[w].version,
            );
            if self.merge_rejected.contains(&attempt) {
                return;
            }
            let saved_labels = self.labels.clone();
            let saved_slots = self.slots.clone();
            let w = self.merge(a, b, w);
            let accepted = self.slots[a].score < worst && {
                let mut active = Vec::new();
                if self.cfg.refine_neighbours {
                    active.extend(self.neighbours_of(&self.slots[w].faces));
                    active.extend(self.neighbours_of(&self.slots[a].faces));
                }
                match self.split(w) {
                    Some(new) => {
                        active.extend([w, new, a]);
                        active.sort_unstable();
                        active.dedup();
                        self.lloyd(&active);
                        lexicographically_lower(&self.ranked_scores(), &before)
                    }
                    None => false,
                }
            };
            if !accepted {
                self.labels = saved_labels;
                self.slots = saved_slots;
                self.merge_rejected.insert(attempt);
                return;
            }
        }
    }

    /// Merges region `b` into `a` (`a < b`); returns the new index of region `w`.
    fn merge(&mut self, a: usize, b: usize, w: usize) -> usize {
        let faces = merged(&self.slots[a].faces, &self.slots[b].faces);
        let (proxy, score, energy) = match self.model.refit(&faces, Some(&self.slots[a].proxy)) {
            Ok(p) => {
                let (s, e) = evaluate(self.model, &p, &faces);
                (p, s, e)
            }
            Err(_) => (self.slots[a].proxy.clone(), f64::INFINITY, f64::INFINITY),
        };
        let last = self.slots.len() - 1;
        self.replace_pair(a, b, faces, proxy, score, energy);
        if w == last { b } else { w }
    }

    /// Regions `a` and `b` (`a < b`) become one, region `a`, holding `faces` (their
    /// union) with `proxy`; the last region takes `b`'s index.
    fn replace_pair(
        &mut self,
        a: usize,
        b: usize,
        faces: Vec<u32>,
        proxy: M::Proxy,
        score: f64,
        energy: f64,
    ) {
        let v = self.bump();
        self.slots[a] = Slot {
            faces,
            proxy,
            score,
            energy,
            splittable: true,
            version: v,
        };
        // Remove `b` by moving the last region into its place.
        let last = self.slots.len() - 1;
        self.slots.swap_remove(b);
        for &f in &self.slots[a].faces {
            self.labels[f as usize] = a as u32;
        }
        if b != last {
            for &f in &self.slots[b].faces {
                self.labels[f as usize] = b as u32;
            }
        }
    }

    fn finish(self) -> Partition<M::Proxy> {
        let mut order: Vec<usize> = (0..self.slots.len()).collect();
        order.sort_by_key(|&r| self.slots[r].faces[0]);
        let mut rank = vec![0u32; self.slots.len()];
        for (new, &old) in order.iter().enumerate() {
            rank[old] = new as u32;
        }
        let labels = self.labels.iter().map(|&l| rank[l as usize]).collect();
        let mut slots: Vec<Option<Slot<M::Proxy>>> = self.slots.into_iter().map(Some).collect();
        let regions = order
            .iter()
            .filter_map(|&r| slots[r].take())
            .map(|s| Region {
                faces: s.faces,
                proxy: s.proxy,
                score: s.score,
            })
            .collect();
        Partition {
            regions,
            labels,
            limited: self.limited,
        }
    }
}

struct Trial<P> {
    faces_a: Vec<u32>,
    faces_b: Vec<u32>,
    proxy_a: P,
    proxy_b: P,
    score_a: f64,
    score_b: f64,
    energy_a: f64,
    energy_b: f64,
}

/// Whether score vector `a` (worst first) beats `b`: at the first entry where they
/// differ by more than a relative `1e-9`, `a`'s is lower.
fn lexicographically_lower(a: &[f64], b: &[f64]) -> bool {
    for (x, y) in a.iter().zip(b) {
        if (x - y).abs() > 1e-9 * x.abs().max(y.abs()) {
            return x < y;
        }
    }
    false
}

/// Cuts `faces` by `key` at the weighted median (each side keeping at least `min`
/// faces); both sides ascending.
fn median_cut(faces: &[u32], key: &[f64], weights: &[f64], min: usize) -> (Vec<u32>, Vec<u32>) {
    let mut order: Vec<usize> = (0..faces.len()).collect();
    order.sort_by(|&a, &b| cmp_f64(key[a], key[b]).then(a.cmp(&b)));
    let total: f64 = weights.iter().sum();
    let mut acc = 0.0;
    let mut cut = order.len();
    for (i, &k) in order.iter().enumerate() {
        acc += weights[k];
        if acc >= 0.5 * total {
            cut = i + 1;
            break;
        }
    }
    let cut = cut.clamp(min, faces.len() - min);
    let mut a: Vec<u32> = order[..cut].iter().map(|&k| faces[k]).collect();
    let mut b: Vec<u32> = order[cut..].iter().map(|&k| faces[k]).collect();
    a.sort_unstable();
    b.sort_unstable();
    (a, b)
}

/// The sorted union of two sorted disjoint face lists.
fn merged(a: &[u32], b: &[u32]) -> Vec<u32> {
    let mut v = Vec::with_capacity(a.len() + b.len());
    v.extend_from_slice(a);
    v.extend_from_slice(b);
    v.sort_unstable();
    v
}

/// The geometric cut keys of a region (see the module docs): projections on the two
/// principal directions of the weighted plane coordinates, and the distance from the
/// axis.
fn cut_keys(coords: &[[f64; 2]], weights: &[f64]) -> Vec<Vec<f64>> {
    let total: f64 = weights.iter().sum();
    let total = if total > 0.0 { total } else { 1.0 };
    let mut mean = [0.0; 2];
    for (c, w) in coords.iter().zip(weights) {
        mean[0] += w * c[0];
        mean[1] += w * c[1];
    }
    mean[0] /= total;
    mean[1] /= total;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for (c, w) in coords.iter().zip(weights) {
        let (dx, dy) = (c[0] - mean[0], c[1] - mean[1]);
        sxx += w * dx * dx;
        sxy += w * dx * dy;
        syy += w * dy * dy;
    }
    // Principal direction of the 2×2 symmetric moment matrix, in closed form.
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let e1 = [theta.cos(), theta.sin()];
    let e2 = [-e1[1], e1[0]];
    let mut keys: Vec<Vec<f64>> = [e1, e2]
        .iter()
        .map(|d| {
            coords
                .iter()
                .map(|c| (c[0] - mean[0]) * d[0] + (c[1] - mean[1]) * d[1])
                .collect()
        })
        .collect();
    keys.push(coords.iter().map(|c| c[0].hypot(c[1])).collect());
    keys
}

/// Per-face scratch space of [`grow`] and [`flood`].
struct Scratch {
    /// Piece of each face during [`grow`]; `u32::MAX` between calls.
    piece: Vec<u32>,
    /// `stamp << 32 | label` of the last push of each face by a region in [`flood`].
    pushed: Vec<u64>,
    /// Counts floods, so that `pushed` needs no clearing.
    stamp: u64,
}

#[derive(PartialEq)]
struct Entry {
    cost: f64,
    seq: u64,
    face: u32,
    source: u32,
}

impl Eq for Entry {}

impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        cmp_f64(self.cost, other.cost).then(self.seq.cmp(&other.seq))
    }
}

/// Grows regions from seed faces through the graph, claiming only faces labelled
/// [`FREE`], cheapest (face, region) first; ties go to the earlier push. Each source is
/// `(label, proxy, seed)`; a seed is (re)labelled and grown from.
fn flood<M: RegionModel, G: FaceGraph>(
    model: &M,
    graph: &G,
    labels: &mut [u32],
    scratch: &mut Scratch,
    sources: &[(u32, &M::Proxy, u32)],
) {
    let mut heap = BinaryHeap::new();
    let mut seq = 0u64;
    scratch.stamp += 1;
    let stamp = scratch.stamp << 32;
    let marks = &mut scratch.pushed;
    let mut push_neighbours =
        |heap: &mut BinaryHeap<Reverse<Entry>>, labels: &[u32], face: u32, source: u32| {
            let (label, proxy, _) = sources[source as usize];
            // A face's cost depends on its region only: push it once per region.
            let key = stamp | u64::from(label);
            for &g in graph.neighbors(face) {
                if labels[g as usize] == FREE && marks[g as usize] != key {
                    marks[g as usize] = key;
                    heap.push(Reverse(Entry {
                        cost: model.cost(proxy, g),
                        seq,
                        face: g,
                        source,
                    }));
                    seq += 1;
                }
            }
        };
    for &(label, _, seed) in sources {
        labels[seed as usize] = label;
    }
    for (k, &(_, _, seed)) in sources.iter().enumerate() {
        push_neighbours(&mut heap, labels, seed, k as u32);
    }
    while let Some(Reverse(e)) = heap.pop() {
        if labels[e.face as usize] != FREE {
            continue;
        }
        labels[e.face as usize] = sources[e.source as usize].0;
        push_neighbours(&mut heap, labels, e.face, e.source);
    }
}

/// Regrows the faces of `pool` (sorted) from `sources` and makes every region of the
/// pool edge-connected: of each label's pieces the heaviest stays (ties: the one with
/// the smaller first face), the others are freed and grown again from the faces
/// around them.
/// `scratch` has one entry per face of the mesh.
fn grow<M: RegionModel, G: FaceGraph>(
    model: &M,
    graph: &G,
    labels: &mut [u32],
    scratch: &mut Scratch,
    pool: &[u32],
    sources: &[(u32, &M::Proxy, u32)],
) {
    for &f in pool {
        labels[f as usize] = FREE;
    }
    flood(model, graph, labels, scratch, sources);
    let piece = &mut scratch.piece;
    // The proxy of each label of the pool.
    let mut proxies: Vec<(u32, &M::Proxy)> = sources.iter().map(|&(l, p, _)| (l, p)).collect();
    proxies.sort_by_key(|&(l, _)| l);
    proxies.dedup_by_key(|&mut (l, _)| l);
    let proxy_of = |l: u32| {
        proxies
            .binary_search_by_key(&l, |&(k, _)| k)
            .ok()
            .map(|i| proxies[i].1)
    };
    // Pieces of each label, by a search inside the label (a label of the pool is on
    // no face outside it).
    let mut pieces: Vec<(u32, f64, u32)> = Vec::new(); // (label, weight, first face)
    let mut stack = Vec::new();
    for &f in pool {
        if piece[f as usize] != u32::MAX || labels[f as usize] == FREE {
            continue;
        }
        let label = labels[f as usize];
        let id = pieces.len() as u32;
        piece[f as usize] = id;
        stack.push(f);
        let mut weight = 0.0;
        while let Some(g) = stack.pop() {
            weight += model.weight(g);
            for &h in graph.neighbors(g) {
                if labels[h as usize] == label && piece[h as usize] == u32::MAX {
                    piece[h as usize] = id;
                    stack.push(h);
                }
            }
        }
        pieces.push((label, weight, f));
    }
    // The piece each label keeps.
    let mut keep: Vec<(u32, u32)> = Vec::new(); // (label, piece)
    for (id, &(label, weight, first)) in pieces.iter().enumerate() {
        match keep.iter_mut().find(|(l, _)| *l == label) {
            Some(slot) => {
                let (_, w0, f0) = pieces[slot.1 as usize];
                if cmp_f64(weight, w0).then(f0.cmp(&first)) == Ordering::Greater {
                    slot.1 = id as u32;
                }
            }
            None => keep.push((label, id as u32)),
        }
    }
    let kept = |id: u32| keep.iter().any(|&(_, k)| k == id);
    let mut orphans = false;
    for &f in pool {
        let id = std::mem::replace(&mut piece[f as usize], u32::MAX);
        if id != u32::MAX && !kept(id) {
            labels[f as usize] = FREE;
            orphans = true;
        }
        if labels[f as usize] == FREE {
            orphans = true;
        }
    }
    if !orphans {
        return;
    }
    // Grow the freed faces again from the kept faces around them.
    let mut again: Vec<(u32, &M::Proxy, u32)> = Vec::new();
    for &f in pool {
        if labels[f as usize] != FREE {
            continue;
        }
        for &g in graph.neighbors(f) {
            let l = labels[g as usize];
            if l != FREE {
                if let Some(p) = proxy_of(l) {
                    again.push((l, p, g));
                }
            }
        }
    }
    again.sort_by_key(|&(l, _, g)| (g, l));
    again.dedup_by_key(|&mut (l, _, g)| (g, l));
    flood(model, graph, labels, scratch, &again);
    // Anything still free (cut off from every kept piece) joins the first label of the
    // pool next to it, repeatedly; a connected pool always gets there.
    loop {
        let mut moved = false;
        let mut left = false;
        for &f in pool {
            if labels[f as usize] != FREE {
                continue;
            }
            left = true;
            if let Some(&g) = graph.neighbors(f).iter().find(|&&g| {
                let l = labels[g as usize];
                l != FREE && proxy_of(l).is_some()
            }) {
                labels[f as usize] = labels[g as usize];
                moved = true;
            }
        }
        if !left || !moved {
            break;
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    //! The engine driven by a planar model (VSA's `L^{2,1}` normal metric), on shapes
    //! whose best partition is known.
    use super::*;
    use crate::error::Error;
    use crate::math::Vec3;
    use crate::mesh::{Adjacency, Mesh, adjacency, components};
    use proptest::prelude::*;

    /// Per-face normals, areas and centroids; proxies are unit normals.
    pub(crate) struct PlaneModel {
        pub normals: Vec<Vec3>,
        pub areas: Vec<f64>,
        pub centroids: Vec<Vec3>,
        /// Tolerance on the largest angle between a face's normal and its proxy's.
        pub tolerance: f64,
    }

    impl PlaneModel {
        pub(crate) fn new(positions: &[Vec3], triangles: &[[u32; 3]], tolerance: f64) -> Self {
            let mut normals = Vec::new();
            let mut areas = Vec::new();
            let mut centroids = Vec::new();
            for t in triangles {
                let [a, b, c] = t.map(|i| positions[i as usize]);
                let n = (b - a).cross(&(c - a));
                areas.push(0.5 * n.norm());
                normals.push(n.normalize());
                centroids.push((a + b + c) / 3.0);
            }
            PlaneModel {
                normals,
                areas,
                centroids,
                tolerance,
            }
        }
    }

    impl RegionModel for PlaneModel {
        type Proxy = Vec3;
        fn fit(&self, faces: &[u32], _: Option<&Vec3>) -> Result<Vec3> {
            // The area-weighted mean normal; on a closed part the normals cancel, and the
            // first face's normal stands in.
            let s: Vec3 = faces
                .iter()
                .map(|&f| self.normals[f as usize] * self.areas[f as usize])
                .sum();
            let area: f64 = faces.iter().map(|&f| self.areas[f as usize]).sum();
            match s.try_normalize(1e-9 * area) {
                Some(n) => Ok(n),
                None => faces
                    .first()
                    .map(|&f| self.normals[f as usize])
                    .ok_or_else(|| Error::Unfittable("no faces".into())),
            }
        }
        fn cost(&self, p: &Vec3, f: u32) -> f64 {
            self.areas[f as usize] * (self.normals[f as usize] - p).norm_squared()
        }
        fn score(&self, p: &Vec3, faces: &[u32]) -> f64 {
            faces
                .iter()
                .map(|&f| self.normals[f as usize].dot(p).clamp(-1.0, 1.0).acos())
                .fold(0.0, f64::max)
                / self.tolerance
        }
        fn plane_coords(&self, p: &Vec3, f: u32) -> [f64; 2] {
            let u = p.cross(&Vec3::new(0.3, 0.5, 0.7)).normalize();
            let v = p.cross(&u);
            let c = self.centroids[f as usize];
            [c.dot(&u), c.dot(&v)]
        }
        fn weight(&self, f: u32) -> f64 {
            self.areas[f as usize]
        }
        fn seed_class(&self, _: &Vec3, _: u32) -> Option<usize> {
            Some(0)
        }
    }

    /// A cube `[-1, 1]³` with each side cut into `s × s` squares, two triangles each.
    pub(crate) fn cube(s: u32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let mut p = Vec::new();
        let mut t = Vec::new();
        for axis in 0..3 {
            for sign in [-1.0, 1.0] {
                let base = p.len() as u32;
                for i in 0..=s {
                    for j in 0..=s {
                        let u = -1.0 + 2.0 * f64::from(i) / f64::from(s);
                        let v = -1.0 + 2.0 * f64::from(j) / f64::from(s);
                        let mut q = [0.0; 3];
                        q[axis] = sign;
                        q[(axis + 1) % 3] = u;
                        q[(axis + 2) % 3] = v;
                        p.push(Vec3::new(q[0], q[1], q[2]));
                    }
                }
                let id = |i: u32, j: u32| base + i * (s + 1) + j;
                for i in 0..s {
                    for j in 0..s {
                        let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
                        if sign > 0.0 {
                            t.push([a, b, c]);
                            t.push([a, c, d]);
                        } else {
                            t.push([a, c, b]);
                            t.push([a, d, c]);
                        }
                    }
                }
            }
        }
        weld(p, t)
    }

    /// A UV sphere of radius 1 with `n` rings and `2n` sectors.
    pub(crate) fn uv_sphere(n: u32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let mut p = vec![Vec3::new(0.0, 0.0, 1.0)];
        for i in 1..n {
            let th = std::f64::consts::PI * f64::from(i) / f64::from(n);
            for j in 0..2 * n {
                let ph = std::f64::consts::PI * f64::from(j) / f64::from(n);
                p.push(Vec3::new(
                    th.sin() * ph.cos(),
                    th.sin() * ph.sin(),
                    th.cos(),
                ));
            }
        }
        p.push(Vec3::new(0.0, 0.0, -1.0));
        let m = 2 * n;
        let ring = |i: u32, j: u32| 1 + (i - 1) * m + (j % m);
        let south = p.len() as u32 - 1;
        let mut t = Vec::new();
        for j in 0..m {
            t.push([0, ring(1, j), ring(1, j + 1)]);
            t.push([south, ring(n - 1, j + 1), ring(n - 1, j)]);
        }
        for i in 1..n - 1 {
            for j in 0..m {
                t.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
                t.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
            }
        }
        (p, t)
    }

    /// Merges coincident vertices (exact equality after rounding to 1e-9).
    pub(crate) fn weld(p: Vec<Vec3>, t: Vec<[u32; 3]>) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let mut map = HashMap::new();
        let mut out = Vec::new();
        let mut remap = Vec::with_capacity(p.len());
        for q in &p {
            let key = [q.x, q.y, q.z].map(|c| (c * 1e9).round() as i64);
            let id = *map.entry(key).or_insert_with(|| {
                out.push(*q);
                out.len() as u32 - 1
            });
            remap.push(id);
        }
        let t = t
            .into_iter()
            .map(|f| f.map(|i| remap[i as usize]))
            .collect();
        (out, t)
    }

    fn cfg(max_regions: usize) -> EngineConfig {
        EngineConfig {
            max_regions,
            lloyd_iterations: 8,
            min_region_faces: 2,
            merge_attempts: 8,
            refine_neighbours: true,
        }
    }

    /// Every face in exactly one region, labels consistent, every region connected.
    pub(crate) fn check_invariants<P, G: FaceGraph>(graph: &G, part: &Partition<P>) {
        let n = graph.face_count();
        assert_eq!(part.labels.len(), n);
        let mut count = vec![0usize; n];
        for (r, reg) in part.regions.iter().enumerate() {
            assert!(!reg.faces.is_empty(), "region {r} is empty");
            assert!(
                reg.faces.windows(2).all(|w| w[0] < w[1]),
                "faces not sorted"
            );
            for &f in &reg.faces {
                count[f as usize] += 1;
                assert_eq!(part.labels[f as usize] as usize, r, "label of face {f}");
            }
            // Connected: a search inside the region from its first face reaches all.
            let mut seen = vec![false; n];
            let mut stack = vec![reg.faces[0]];
            seen[reg.faces[0] as usize] = true;
            let mut reached = 0;
            while let Some(f) = stack.pop() {
                reached += 1;
                for &g in graph.neighbors(f) {
                    if !seen[g as usize] && part.labels[g as usize] as usize == r {
                        seen[g as usize] = true;
                        stack.push(g);
                    }
                }
            }
            assert_eq!(reached, reg.faces.len(), "region {r} is not edge-connected");
        }
        assert!(
            count.iter().all(|&c| c == 1),
            "a face is in no or two regions"
        );
        let firsts: Vec<u32> = part.regions.iter().map(|r| r.faces[0]).collect();
        assert!(
            firsts.windows(2).all(|w| w[0] < w[1]),
            "regions not ordered"
        );
    }

    fn run(p: &[Vec3], t: &[[u32; 3]], tol: f64, max: usize) -> (Adjacency, Partition<Vec3>) {
        let model = PlaneModel::new(p, t, tol);
        let mesh = Mesh::new(p.to_vec(), t.to_vec()).unwrap();
        assert_eq!(mesh.triangles().len(), t.len());
        let graph = adjacency(&mesh);
        let comps = components(&mesh);
        let part = partition(&model, &graph, comps, cfg(max)).unwrap();
        (graph, part)
    }

    #[test]
    fn cube_splits_into_its_six_sides() {
        let (p, t) = cube(4);
        let (graph, part) = run(&p, &t, 0.1, 64);
        check_invariants(&graph, &part);
        let sizes: Vec<(usize, f64)> = part
            .regions
            .iter()
            .map(|r| (r.faces.len(), r.score))
            .collect();
        assert_eq!(part.regions.len(), 6, "{sizes:?}");
        let model = PlaneModel::new(&p, &t, 0.1);
        for reg in &part.regions {
            assert_eq!(reg.faces.len(), 32);
            let n0 = model.normals[reg.faces[0] as usize];
            for &f in &reg.faces {
                assert!((model.normals[f as usize] - n0).norm() < 1e-12);
            }
            assert!(reg.score < 1e-9, "a side fits its plane exactly");
        }
    }

    #[test]
    fn region_limit_is_respected() {
        let (p, t) = cube(4);
        for max in 1..6 {
            let (graph, part) = run(&p, &t, 0.1, max);
            check_invariants(&graph, &part);
            assert_eq!(part.regions.len(), max);
        }
    }

    #[test]
    fn count_falls_monotonically_with_tolerance() {
        let (p, t) = uv_sphere(12);
        let mut last = usize::MAX;
        let mut counts = Vec::new();
        for k in 0..12 {
            let tol = 0.05 * 1.35f64.powi(k);
            let (graph, part) = run(&p, &t, tol, 200);
            check_invariants(&graph, &part);
            let n = part.regions.len();
            counts.push(n);
            assert!(n <= last, "counts {counts:?} rise at tolerance {tol}");
            // Stopped by the budget, the limit (joining may have lowered the count
            // since), or regions too small to split.
            assert!(
                part.regions
                    .iter()
                    .all(|r| r.score <= 1.0 || r.faces.len() < 4)
                    || part.limited
            );
            assert!(n <= 200);
            last = n;
        }
        assert!(counts[0] > 10 && *counts.last().unwrap() <= 6, "{counts:?}");
    }

    #[test]
    fn same_result_on_one_and_four_threads() {
        let (p, t) = uv_sphere(10);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let four = rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .unwrap();
        let a = one.install(|| run(&p, &t, 0.2, 64).1);
        let b = four.install(|| run(&p, &t, 0.2, 64).1);
        assert_eq!(a.labels, b.labels);
        let sa: Vec<u64> = a.regions.iter().map(|r| r.score.to_bits()).collect();
        let sb: Vec<u64> = b.regions.iter().map(|r| r.score.to_bits()).collect();
        assert_eq!(sa, sb);
    }

    #[test]
    fn separate_parts_stay_separate() {
        let (mut p, mut t) = cube(2);
        let (p2, t2) = uv_sphere(6);
        let off = p.len() as u32;
        p.extend(p2.iter().map(|q| q + Vec3::new(5.0, 0.0, 0.0)));
        t.extend(t2.iter().map(|f| f.map(|i| i + off)));
        let (graph, part) = run(&p, &t, 10.0, 64);
        check_invariants(&graph, &part);
        assert_eq!(
            part.regions.len(),
            2,
            "a huge tolerance leaves one region per part"
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// Invariants on random bumpy height fields, any tolerance and limit.
        #[test]
        fn invariants_hold_on_random_height_fields(
            bumps in proptest::collection::vec((-1.0f64..1.0, -1.0f64..1.0, -0.5f64..0.5), 1..5),
            tol in 0.02f64..1.0,
            max in 1usize..40,
            s in 4u32..12,
        ) {
            let mut p = Vec::new();
            let mut t = Vec::new();
            for i in 0..=s {
                for j in 0..=s {
                    let x = -1.0 + 2.0 * f64::from(i) / f64::from(s);
                    let y = -1.0 + 2.0 * f64::from(j) / f64::from(s);
                    let z: f64 = bumps
                        .iter()
                        .map(|(bx, by, h)| h * (-4.0 * ((x - bx).powi(2) + (y - by).powi(2))).exp())
                        .sum();
                    p.push(Vec3::new(x, y, z));
                }
            }
            for i in 0..s {
                for j in 0..s {
                    let id = |i: u32, j: u32| i * (s + 1) + j;
                    t.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                    t.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
                }
            }
            let (graph, part) = run(&p, &t, tol, max);
            check_invariants(&graph, &part);
            prop_assert!(part.regions.len() <= max);
            // The search stops at the limit, within the budget, or at regions too small
            // to split; joining regions afterwards can leave fewer than the limit.
            let within = part.regions.iter().all(|r| r.score <= 1.0);
            prop_assert!(part.limited || within || part.regions.iter().any(|r| r.faces.len() < 4));
            prop_assert!(!part.limited || !within, "limited, yet every region within");
        }
    }
}
