//! How a region is divided in two: by two-means over its faces' centroids and
//! normals, the halves grown back over the face graph so that both stay
//! edge-connected ([`Search::split`]); across its waist ([`Search::waist`]); and,
//! for the shape, refined over the halves' lenses ([`Search::lloyd`]). See
//! `docs/decompose.md`.

use std::collections::BinaryHeap;

use super::{LENS_LLOYD, LLOYD, MIN_FACES, Region, Search};
use crate::fit::plane::PrincipalAxes;
use crate::math::{Mat3, Vec3};

impl Search<'_> {
    /// Divides a region's faces in two edge-connected halves (see `docs/decompose.md`);
    /// `None` when one half would be too small.
    pub(super) fn split(&self, region: &Region, weight: f64) -> Option<(Vec<u32>, Vec<u32>)> {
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

    /// The region cut across its longest extent where its cross-section is narrowest:
    /// two solids joined by a neck part at the neck. Along the principal direction of
    /// the spread of its centroids, of the planes between the first and last tenth of
    /// its area, the one that cuts the least of it is the cut. `None` when that is no
    /// narrower than a third of the average (no waist), or a half would be too small.
    pub(super) fn waist(&self, region: &Region) -> Option<(Vec<u32>, Vec<u32>)> {
        let faces = &region.faces;
        let (mean, dir, w) = self.spread(faces)?;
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
        let (section, mass) = self.sections(faces, &mean, &dir, [lo, hi]);
        let k = narrowest(&section, &mass, w)?;
        let cut = bin_plane([lo, hi], k);
        let reach = 3.0 * (hi - lo) / BINS as f64;
        let (a, b) = self.sides_of_cut(faces, &along, cut, reach);
        (a.len() >= MIN_FACES && b.len() >= MIN_FACES).then_some((a, b))
    }

    /// The area-weighted centroid of `faces`, the principal direction of the spread of
    /// their centroids about it, and their area; `None` without area.
    fn spread(&self, faces: &[u32]) -> Option<(Vec3, Vec3, f64)> {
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
        Some((mean, axes.vectors[2], w))
    }

    /// Along `dir` (from `mean`), over the extent `[lo, hi]` of the centroids in
    /// [`BINS`] bins: the length of the cross-section at each of the planes between the
    /// bins (the faces the plane cuts, each by its size, the square root of its area),
    /// and the area of the faces centred in each bin.
    fn sections(
        &self,
        faces: &[u32],
        mean: &Vec3,
        dir: &Vec3,
        [lo, hi]: [f64; 2],
    ) -> ([f64; BINS], [f64; BINS]) {
        let mut section = [0.0f64; BINS];
        let mut mass = [0.0f64; BINS];
        let tris = self.mesh.triangles();
        let pos = self.mesh.positions();
        for &f in faces {
            let Some(t) = tris.get(f as usize) else {
                continue;
            };
            let xs = t.map(|i| pos.get(i as usize).map_or(0.0, |p| (p - mean).dot(dir)));
            let (a, b) = (xs[0].min(xs[1]).min(xs[2]), xs[0].max(xs[1]).max(xs[2]));
            let size = self.area.get(f as usize).copied().unwrap_or(0.0);
            let c = 0.5 * (a + b);
            if let Some(m) =
                mass.get_mut((((c - lo) / (hi - lo) * BINS as f64).max(0.0) as usize).min(BINS - 1))
            {
                *m += size;
            }
            for (k, s) in section.iter_mut().enumerate() {
                let x = bin_plane([lo, hi], k);
                if a <= x && x < b {
                    *s += size.sqrt();
                }
            }
        }
        (section, mass)
    }

    /// `faces` on either side of the plane at `cut` along their centroids' positions
    /// `along`. The faces more than `reach` from the cut are the two sides' cores; the
    /// faces between go to the core they are fewest edges from (so a solid's own thin
    /// edge near the cut stays with it, reached over its own faces, not across the
    /// neck), or by their side of the cut when no core reaches them.
    fn sides_of_cut(
        &self,
        faces: &[u32],
        along: &[f64],
        cut: f64,
        reach: f64,
    ) -> (Vec<u32>, Vec<u32>) {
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
        for ((&f, &x), s) in faces.iter().zip(along).zip(&side) {
            if s.unwrap_or(x >= cut) {
                b.push(f)
            } else {
                a.push(f)
            }
        }
        (a, b)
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
    pub(super) fn lloyd(
        &self,
        parent: &Region,
        mut ra: Region,
        mut rb: Region,
    ) -> (Region, Region) {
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

/// The bins of the cross-sections a waist is looked for in.
const BINS: usize = 64;

/// The plane after bin `k` of [`BINS`] over `[lo, hi]`.
fn bin_plane([lo, hi]: [f64; 2], k: usize) -> f64 {
    lo + (k as f64 + 0.5) / BINS as f64 * (hi - lo)
}

/// Of the planes between the bins that hold the first and the last tenth of the area
/// `w` (their areas `mass`), the one with the shortest cross-section `section` (the
/// first of equals); `None` when that is not under a third of the average.
fn narrowest(section: &[f64; BINS], mass: &[f64; BINS], w: f64) -> Option<usize> {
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
    Some(k)
}
