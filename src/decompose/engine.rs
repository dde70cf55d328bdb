//! The partition engine: splits, refines and merges edge-connected regions of a face
//! graph over an abstract per-region model ([`RegionModel`]).
//!
//! The engine knows nothing of lenses: a model fits a proxy to a set of faces, prices
//! one face against a proxy, and scores a region against the budget (a score `≤ 1`
//! meets it). [`super::LensModel`] is the lens model; the tests also drive the engine
//! with a planar model to check its invariants on shapes whose answer is obvious.
//!
//! Invariants, checked by the tests: every face ends in exactly one region; every
//! region is edge-connected (it is grown from one seed face through the graph); the
//! result is a pure function of the input (no hashing order, no thread-count
//! dependence: parallel maps are collected in order and every tie is broken by face or
//! region index).
//!
//! # The sequence of partitions
//!
//! The engine builds a sequence of partitions `P₀, P₁, …` with one region more at each
//! step, and stops at the first one whose worst splittable region meets the budget, or
//! at the region limit. How `P_{k+1}` is made from `P_k` does not depend on the
//! tolerance's value (only on the ordering of region scores, which a change of the
//! tolerance scales uniformly), so a larger tolerance stops the same sequence earlier:
//! the number of regions falls monotonically as the tolerance grows, by construction.
//!
//! One step:
//! 1. **Split** the worst region (highest score) along the best of five cuts in its
//!    proxy's plane: perpendicular to the two principal directions of its faces and the
//!    two diagonals between them, each at the area-weighted median, and one radial cut
//!    (inside/outside the median distance from the axis). Each cut only seeds two
//!    proxies; the two regions are then grown from their best-fitting faces by a
//!    priority flood, so the boundary follows the faces' costs (creases, curvature
//!    changes), not the cut.
//! 2. **Refine** the two new regions together with their neighbours by Lloyd
//!    iterations in the manner of Variational Shape Approximation (Cohen-Steiner,
//!    Alliez & Desbrun 2004): refit every proxy, reseed each region at its
//!    best-fitting face, regrow all of them at once by the flood.
//! 3. **Merge pass** (VSA's teleportation): if the two adjacent regions whose union
//!    fits best would, merged, still score below the worst region, merge them and
//!    spend the freed region on splitting the worst one; keep the result only when the
//!    worst score drops. The count stays the same; earlier poor splits are undone.

use std::cmp::{Ordering, Reverse};
use std::collections::{BinaryHeap, HashMap};

use rayon::prelude::*;

use crate::error::Result;

/// Edge adjacency of the faces of a mesh.
pub(crate) trait FaceGraph: Sync {
    /// Number of faces.
    fn face_count(&self) -> usize;
    /// The faces sharing an edge with `face`.
    fn neighbors(&self, face: u32) -> &[u32];
}

/// What the engine needs from a model of one region.
pub(crate) trait RegionModel: Sync {
    /// A fitted description of one region.
    type Proxy: Clone + Send + Sync;
    /// Fits a proxy to a non-empty set of faces.
    fn fit(&self, faces: &[u32]) -> Result<Self::Proxy>;
    /// The cost of giving `face` to `proxy` (finite, `≥ 0`); the flood grows regions in
    /// order of increasing cost.
    fn cost(&self, proxy: &Self::Proxy, face: u32) -> f64;
    /// The region's error relative to the budget: `≤ 1` meets it.
    fn score(&self, proxy: &Self::Proxy, faces: &[u32]) -> f64;
    /// Coordinates of `face` in the proxy's plane, for choosing cuts.
    fn plane_coords(&self, proxy: &Self::Proxy, face: u32) -> [f64; 2];
    /// The weight of `face` in medians and moments (its area).
    fn weight(&self, face: u32) -> f64;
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
}

/// One region of a finished partition.
#[derive(Clone, Debug)]
pub(crate) struct Region<P> {
    /// Faces, ascending.
    pub faces: Vec<u32>,
    /// The proxy fitted to exactly these faces (or, if that fit failed, the last proxy
    /// that fitted them approximately).
    pub proxy: P,
    /// [`RegionModel::score`] of the proxy over the faces.
    pub score: f64,
}

/// A finished partition: regions ordered by their smallest face, and each face's region.
#[derive(Clone, Debug)]
pub(crate) struct Partition<P> {
    /// The regions, ordered by their smallest face.
    pub regions: Vec<Region<P>>,
    /// `labels[f]` is the index in `regions` of the region holding face `f`.
    pub labels: Vec<u32>,
}

const FREE: u32 = u32::MAX;

/// Grow-and-refit rounds spent on each candidate cut before the cuts are compared.
const TRIAL_ITERATIONS: usize = 3;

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
    slots: Vec<Slot<M::Proxy>>,
    next_version: u64,
    merge_cache: HashMap<(u64, u64), Option<f64>>,
}

/// Partitions the faces, starting from `initial` (disjoint, edge-connected, covering
/// every face: typically the connected components).
pub(crate) fn partition<M: RegionModel, G: FaceGraph>(
    model: &M,
    graph: &G,
    initial: Vec<Vec<u32>>,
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
            let p = model.fit(faces)?;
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
            splittable: true,
            version: version as u64,
        });
    }
    let mut engine = Engine {
        model,
        graph,
        cfg,
        labels,
        next_version: slots.len() as u64,
        slots,
        merge_cache: HashMap::new(),
    };
    engine.run();
    Ok(engine.finish())
}

fn cmp_f64(a: f64, b: f64) -> Ordering {
    a.total_cmp(&b)
}

impl<M: RegionModel, G: FaceGraph> Engine<'_, M, G> {
    fn run(&mut self) {
        while self.slots.len() < self.cfg.max_regions {
            let Some(w) = self.worst_splittable() else {
                break;
            };
            if self.slots[w].score <= 1.0 {
                break;
            }
            let old_faces = self.slots[w].faces.clone();
            match self.split(w) {
                Some(new) => {
                    let mut active = self.neighbours_of(&old_faces);
                    active.push(w);
                    active.push(new);
                    active.sort_unstable();
                    active.dedup();
                    self.lloyd(&active);
                    self.merge_pass();
                }
                None => self.slots[w].splittable = false,
            }
        }
    }

    /// The splittable region with the highest score; ties go to the smaller first face.
    fn worst_splittable(&self) -> Option<usize> {
        (0..self.slots.len())
            .filter(|&r| self.slots[r].splittable)
            .max_by(|&a, &b| {
                cmp_f64(self.slots[a].score, self.slots[b].score)
                    .then_with(|| self.slots[b].faces[0].cmp(&self.slots[a].faces[0]))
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
        let own: Vec<u32> = {
            let mut v: Vec<u32> = faces.iter().map(|&f| self.labels[f as usize]).collect();
            v.sort_unstable();
            v.dedup();
            v
        };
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

    /// The face of `faces` that costs least against `proxy` (ties: the smaller face).
    fn best_face(&self, proxy: &M::Proxy, faces: &[u32]) -> u32 {
        let costs: Vec<f64> = faces
            .par_iter()
            .map(|&f| self.model.cost(proxy, f))
            .collect();
        let mut best = 0usize;
        for i in 1..faces.len() {
            if cmp_f64(costs[i], costs[best]) == Ordering::Less {
                best = i;
            }
        }
        faces[best]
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
        for key in keys {
            let Some(trial) = self.trial_split(w, new_label, &faces, &key, &weights, min) else {
                continue;
            };
            let worst = trial.score_a.max(trial.score_b);
            let sum = trial.energy_a + trial.energy_b;
            let better = match &best {
                None => true,
                Some((bw, bs, _)) => {
                    cmp_f64(worst, *bw).then_with(|| cmp_f64(sum, *bs)) == Ordering::Less
                }
            };
            if better {
                best = Some((worst, sum, trial));
            }
        }
        let (_, _, t) = best?;
        for &f in &t.faces_b {
            self.labels[f as usize] = new_label;
        }
        let va = self.bump();
        let vb = self.bump();
        self.slots[w] = Slot {
            faces: t.faces_a,
            proxy: t.proxy_a,
            score: t.score_a,
            energy: t.energy_a,
            splittable: true,
            version: va,
        };
        self.slots.push(Slot {
            faces: t.faces_b,
            proxy: t.proxy_b,
            score: t.score_b,
            energy: t.energy_b,
            splittable: true,
            version: vb,
        });
        Some(new_label as usize)
    }

    /// Cuts `faces` (region `w`) by `key` at the weighted median, fits both sides, grows
    /// the two regions from their best faces and refits them. Labels are restored.
    fn trial_split(
        &mut self,
        w: usize,
        new_label: u32,
        faces: &[u32],
        key: &[f64],
        weights: &[f64],
        min: usize,
    ) -> Option<Trial<M::Proxy>> {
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
        let mut side_a: Vec<u32> = order[..cut].iter().map(|&k| faces[k]).collect();
        let mut side_b: Vec<u32> = order[cut..].iter().map(|&k| faces[k]).collect();
        side_a.sort_unstable();
        side_b.sort_unstable();
        let (pa, pb) = rayon::join(|| self.model.fit(&side_a), || self.model.fit(&side_b));
        let (mut proxy_a, mut proxy_b) = (pa.ok()?, pb.ok()?);
        let (mut faces_a, mut faces_b) = (side_a, side_b);
        for _ in 0..TRIAL_ITERATIONS {
            let seed_a = self.best_face(&proxy_a, &faces_a);
            let seed_b = self.best_face(&proxy_b, &faces_b);
            for &f in faces {
                self.labels[f as usize] = FREE;
            }
            flood(
                self.model,
                self.graph,
                &mut self.labels,
                &[(w as u32, &proxy_a, seed_a), (new_label, &proxy_b, seed_b)],
            );
            let mut grown_a = Vec::with_capacity(faces.len());
            let mut grown_b = Vec::with_capacity(faces.len());
            for &f in faces {
                // A face neither seed reached (impossible in a connected region) stays
                // with the first half rather than being lost.
                if self.labels[f as usize] == new_label {
                    grown_b.push(f);
                } else {
                    grown_a.push(f);
                }
                self.labels[f as usize] = w as u32;
            }
            let unchanged = grown_a == faces_a;
            faces_a = grown_a;
            faces_b = grown_b;
            let (fa, fb) = rayon::join(|| self.model.fit(&faces_a), || self.model.fit(&faces_b));
            if let Ok(p) = fa {
                proxy_a = p;
            }
            if let Ok(p) = fb {
                proxy_b = p;
            }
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
    /// its best face, regrow them together, refit the ones that changed.
    fn lloyd(&mut self, active: &[usize]) {
        let mut pool: Vec<u32> = active
            .iter()
            .flat_map(|&r| self.slots[r].faces.iter().copied())
            .collect();
        pool.sort_unstable();
        for _ in 0..self.cfg.lloyd_iterations {
            let seeds: Vec<u32> = active
                .iter()
                .map(|&r| self.best_face(&self.slots[r].proxy, &self.slots[r].faces))
                .collect();
            let before: Vec<u32> = pool.iter().map(|&f| self.labels[f as usize]).collect();
            for &f in &pool {
                self.labels[f as usize] = FREE;
            }
            let sources: Vec<(u32, &M::Proxy, u32)> = active
                .iter()
                .zip(&seeds)
                .map(|(&r, &s)| (r as u32, &self.slots[r].proxy, s))
                .collect();
            flood(self.model, self.graph, &mut self.labels, &sources);
            // A face no seed reached (impossible when each region is connected and holds
            // its seed) goes back to its previous region.
            for (&f, &b) in pool.iter().zip(&before) {
                if self.labels[f as usize] == FREE {
                    self.labels[f as usize] = b;
                }
            }
            let mut changed_regions: Vec<usize> = pool
                .iter()
                .zip(&before)
                .filter(|(f, b)| self.labels[**f as usize] != **b)
                .flat_map(|(f, b)| [self.labels[*f as usize] as usize, *b as usize])
                .collect();
            changed_regions.sort_unstable();
            changed_regions.dedup();
            if changed_regions.is_empty() {
                break;
            }
            for &r in &changed_regions {
                self.slots[r].faces.clear();
            }
            for &f in &pool {
                let l = self.labels[f as usize] as usize;
                if changed_regions.binary_search(&l).is_ok() {
                    self.slots[l].faces.push(f);
                }
            }
            let refits: Vec<(M::Proxy, f64, f64)> = changed_regions
                .par_iter()
                .map(|&r| {
                    let s = &self.slots[r];
                    let proxy = self.model.fit(&s.faces).unwrap_or_else(|_| s.proxy.clone());
                    let (score, energy) = evaluate(self.model, &proxy, &s.faces);
                    (proxy, score, energy)
                })
                .collect();
            for (&r, (proxy, score, energy)) in changed_regions.iter().zip(refits) {
                let v = self.bump();
                let s = &mut self.slots[r];
                s.proxy = proxy;
                s.score = score;
                s.energy = energy;
                s.splittable = true;
                s.version = v;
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

    /// The score of the union of regions `a` and `b` under one proxy (cached by the
    /// regions' versions); `None` when the union cannot be fitted.
    fn merged_scores(&mut self, pairs: &[(usize, usize)]) -> Vec<Option<f64>> {
        let todo: Vec<(usize, usize)> = pairs
            .iter()
            .copied()
            .filter(|&(a, b)| {
                !self
                    .merge_cache
                    .contains_key(&(self.slots[a].version, self.slots[b].version))
            })
            .collect();
        let computed: Vec<Option<f64>> = todo
            .par_iter()
            .map(|&(a, b)| {
                let faces = merged(&self.slots[a].faces, &self.slots[b].faces);
                let proxy = self.model.fit(&faces).ok()?;
                Some(self.model.score(&proxy, &faces))
            })
            .collect();
        for (&(a, b), s) in todo.iter().zip(computed) {
            self.merge_cache
                .insert((self.slots[a].version, self.slots[b].version), s);
        }
        pairs
            .iter()
            .map(|&(a, b)| {
                self.merge_cache
                    .get(&(self.slots[a].version, self.slots[b].version))
                    .copied()
                    .flatten()
            })
            .collect()
    }

    /// Merge-and-resplit at constant count, kept only when the worst score drops.
    fn merge_pass(&mut self) {
        for _ in 0..self.cfg.merge_attempts {
            if self.slots.len() < 3 {
                return;
            }
            let pairs = self.adjacent_pairs();
            let scores = self.merged_scores(&pairs);
            let Some((k, merged_score)) = scores
                .iter()
                .enumerate()
                .filter_map(|(k, s)| s.map(|s| (k, s)))
                .min_by(|x, y| cmp_f64(x.1, y.1).then(x.0.cmp(&y.0)))
            else {
                return;
            };
            let (a, b) = pairs[k];
            let Some(w) = (0..self.slots.len())
                .filter(|&r| r != a && r != b && self.slots[r].splittable)
                .max_by(|&x, &y| {
                    cmp_f64(self.slots[x].score, self.slots[y].score)
                        .then_with(|| self.slots[y].faces[0].cmp(&self.slots[x].faces[0]))
                })
            else {
                return;
            };
            let before = self.ranked_scores();
            if merged_score >= self.slots[w].score || self.slots[w].score < before[0] {
                return;
            }
            let saved_labels = self.labels.clone();
            let saved_slots = self.slots.clone();
            let w = self.merge(a, b, w);
            let old_faces = self.slots[w].faces.clone();
            let accepted = match self.split(w) {
                Some(new) => {
                    let mut active = self.neighbours_of(&old_faces);
                    active.push(w);
                    active.push(new);
                    active.push(a);
                    active.sort_unstable();
                    active.dedup();
                    self.lloyd(&active);
                    lexicographically_lower(&self.ranked_scores(), &before)
                }
                None => false,
            };
            if !accepted {
                self.labels = saved_labels;
                self.slots = saved_slots;
                return;
            }
        }
    }

    /// Merges region `b` into `a` (`a < b`); returns the new index of region `w`.
    fn merge(&mut self, a: usize, b: usize, w: usize) -> usize {
        let faces = merged(&self.slots[a].faces, &self.slots[b].faces);
        let (proxy, score, energy) = match self.model.fit(&faces) {
            Ok(p) => {
                let (s, e) = evaluate(self.model, &p, &faces);
                (p, s, e)
            }
            Err(_) => (self.slots[a].proxy.clone(), f64::INFINITY, f64::INFINITY),
        };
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
        if w == last { b } else { w }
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
        Partition { regions, labels }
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

/// A proxy's score over `faces` and its energy (the sum of the faces' costs, added in
/// face order so that the sum does not depend on the thread count).
fn evaluate<M: RegionModel>(model: &M, proxy: &M::Proxy, faces: &[u32]) -> (f64, f64) {
    let costs: Vec<f64> = faces.par_iter().map(|&f| model.cost(proxy, f)).collect();
    (model.score(proxy, faces), costs.iter().sum())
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

/// The sorted union of two sorted disjoint face lists.
fn merged(a: &[u32], b: &[u32]) -> Vec<u32> {
    let mut v = Vec::with_capacity(a.len() + b.len());
    v.extend_from_slice(a);
    v.extend_from_slice(b);
    v.sort_unstable();
    v
}

/// The five cut keys of a region (see the module docs): projections on the two
/// principal directions of the weighted plane coordinates and their diagonals, and
/// the distance from the axis.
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
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let dirs = [
        e1,
        e2,
        [s * (e1[0] + e2[0]), s * (e1[1] + e2[1])],
        [s * (e1[0] - e2[0]), s * (e1[1] - e2[1])],
    ];
    let mut keys: Vec<Vec<f64>> = dirs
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
/// `(label, proxy, seed)`.
fn flood<M: RegionModel, G: FaceGraph>(
    model: &M,
    graph: &G,
    labels: &mut [u32],
    sources: &[(u32, &M::Proxy, u32)],
) {
    let mut heap = BinaryHeap::new();
    let mut seq = 0u64;
    let mut push_neighbours =
        |heap: &mut BinaryHeap<Reverse<Entry>>, labels: &[u32], face: u32, source: u32| {
            let proxy = sources[source as usize].1;
            for &g in graph.neighbors(face) {
                if labels[g as usize] == FREE {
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
    for (k, &(label, _, seed)) in sources.iter().enumerate() {
        labels[seed as usize] = label;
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

#[cfg(test)]
pub(crate) mod tests {
    //! The engine driven by a planar model (VSA's `L^{2,1}` normal metric), on shapes
    //! whose best partition is known.
    use super::*;
    use crate::decompose::graph::EdgeGraph;
    use crate::error::Error;
    use crate::math::Vec3;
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
        fn fit(&self, faces: &[u32]) -> Result<Vec3> {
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
        }
    }

    /// Every face in exactly one region, labels consistent, every region connected.
    pub(crate) fn check_invariants<P>(graph: &EdgeGraph, part: &Partition<P>) {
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

    fn run(p: &[Vec3], t: &[[u32; 3]], tol: f64, max: usize) -> (EdgeGraph, Partition<Vec3>) {
        let model = PlaneModel::new(p, t, tol);
        let graph = EdgeGraph::new(t);
        let comps = graph.components();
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
            assert!(part.regions.iter().all(|r| r.score <= 1.0) || n == 200);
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
            prop_assert!(part.regions.len() == max || part.regions.iter().all(|r| r.score <= 1.0)
                || part.regions.iter().any(|r| r.faces.len() < 4));
        }
    }
}
