//! The fit of one side of a lens (Sec. 3): `F(u,z) = (z−z0) − ρ(u + (z−z0)²/2) = 0`.
//!
//! Owns: the area-weighted samples of a side in the lens frame ([`Samples`]), the
//! assignment of faces to surface 1, surface 2 or the rim ([`Side`], [`classify`]), the
//! geometric distance to the fitted sphere ([`geometric_distance`]) and the fit itself
//! ([`fit_side`]): an algebraic start followed by Levenberg–Marquardt in `(z0, ρ)` on
//! geometric distances.
//!
//! Numerics. `F = −(ρ/2)(|p−c|² − R²)` for the sphere of centre `c = (0, 0, z0 + 1/ρ)`,
//! so the exact Euclidean distance to it is `2F / (1 + |∇F|)` with
//! `|∇F| = √(2uρ² + (1 − ρw)²)`, `w = z − z0`: regular as `ρ → 0`, where it becomes the
//! distance to the plane `z = z0`. Nothing here divides by `ρ`; a flat side gives `ρ = 0`
//! to rounding, never a huge radius. The algebraic start regresses `z` on
//! `u + z²/2` (with `z` measured from the side's mean height, which is never the centre
//! of curvature of a cap), exact for noise-free spheres and planes. From it,
//! Levenberg–Marquardt usually needs one step on a sphere. Its steps use the full Hessian
//! of the cost (residuals times their second derivatives included) whenever that is
//! positive definite, and the Gauss–Newton matrix otherwise: on a side that is not quite
//! a sphere (a squashed or scanned lens) the residuals stay large at the minimum, where
//! Gauss–Newton converges only linearly (20 steps to 1e-12 on a lens squashed by 12%)
//! and Newton quadratically (a handful). An undamped step already below the threshold
//! is taken with a residual-only pass instead of a full evaluation; a rejected step
//! whose predicted decrease of the cost is below the cost's rounding ends the iteration
//! where it stands (a minimum to rounding), rather than after a dozen more passes that
//! grow the damping until some step no longer raises the cost.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::fit::BLOCK;
use crate::math::Vec3;

/// Area-weighted sample points of one side, in the (normalised) lens frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Samples {
    /// `u = (x² + y²)/2` of each point.
    pub u: Vec<f64>,
    /// `z` of each point.
    pub z: Vec<f64>,
    /// Weight of each point (the surface area it stands for).
    pub weight: Vec<f64>,
}

impl Samples {
    /// An empty set with room for `n` points.
    pub fn with_capacity(n: usize) -> Samples {
        Samples {
            u: Vec::with_capacity(n),
            z: Vec::with_capacity(n),
            weight: Vec::with_capacity(n),
        }
    }

    /// Adds the lens-frame point `q` with weight `w`.
    #[inline]
    pub fn push(&mut self, q: &Vec3, w: f64) {
        self.u.push(0.5 * (q.x * q.x + q.y * q.y));
        self.z.push(q.z);
        self.weight.push(w);
    }

    /// `n` points at the origin with no weight, to be filled through [`Samples::split_mut`].
    pub(crate) fn zeroed(n: usize) -> Samples {
        Samples {
            u: vec![0.0; n],
            z: vec![0.0; n],
            weight: vec![0.0; n],
        }
    }

    /// Consecutive shares of the points, of the given sizes (which must not add up to
    /// more than [`Samples::len`]), each to be written with [`SamplesMut::put`].
    pub(crate) fn split_mut(&mut self, sizes: impl Iterator<Item = usize>) -> Vec<SamplesMut<'_>> {
        let (mut u, mut z, mut w) = (&mut self.u[..], &mut self.z[..], &mut self.weight[..]);
        let mut shares = Vec::new();
        for n in sizes {
            let n = n.min(u.len());
            let (u0, u1) = u.split_at_mut(n);
            let (z0, z1) = z.split_at_mut(n);
            let (w0, w1) = w.split_at_mut(n);
            shares.push(SamplesMut {
                u: u0,
                z: z0,
                weight: w0,
                next: 0,
            });
            (u, z, w) = (u1, z1, w1);
        }
        shares
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.u.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.u.is_empty()
    }

    /// Total weight.
    pub fn total_weight(&self) -> f64 {
        self.weight.iter().sum()
    }
}

/// A share of a [`Samples`], filled in order.
pub(crate) struct SamplesMut<'a> {
    u: &'a mut [f64],
    z: &'a mut [f64],
    weight: &'a mut [f64],
    next: usize,
}

impl SamplesMut<'_> {
    /// Writes the next point: the lens-frame point `q` with weight `w` (points beyond
    /// the share's size are dropped).
    #[inline]
    pub(crate) fn put(&mut self, q: &Vec3, w: f64) {
        let k = self.next;
        if let (Some(u), Some(z), Some(weight)) =
            (self.u.get_mut(k), self.z.get_mut(k), self.weight.get_mut(k))
        {
            *u = 0.5 * (q.x * q.x + q.y * q.y);
            *z = q.z;
            *weight = w;
        }
        self.next += 1;
    }
}

/// Which part of a lens a face belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// Surface 1: the outward normal faces upstream (`n · axis < −rim_cos`).
    First,
    /// Surface 2: the outward normal faces downstream (`n · axis > rim_cos`).
    Second,
    /// The rim: the normal is nearly perpendicular to the axis.
    Rim,
}

/// Assigns a face to a side by its outward normal against the axis: `n_axis` is the
/// axis component of the (non-normalised) outward normal, `norm` that normal's length.
#[inline]
pub fn classify(n_axis: f64, norm: f64, rim_cos: f64) -> Side {
    if n_axis < -rim_cos * norm {
        Side::First
    } else if n_axis > rim_cos * norm {
        Side::Second
    } else {
        Side::Rim
    }
}

/// Signed Euclidean distance from the point `(u, z)` to the surface `(z0, ρ)`:
/// `2F/(1 + |∇F|)`, positive on the side the surface's `+z` tangent points to at
/// its vertex.
///
/// ```
/// use lensfit::fit::surface::geometric_distance;
/// // Plane z = 1: the distance of z = 3 is 2, whatever u.
/// assert_eq!(geometric_distance(8.0, 3.0, 1.0, 0.0), 2.0);
/// // Unit sphere centred on the origin (vertex z0 = −1, ρ = 1): a point at radius 2.
/// let d = geometric_distance(0.0, 2.0, -1.0, 1.0);
/// assert!((d.abs() - 1.0).abs() < 1e-15);
/// ```
#[inline]
pub fn geometric_distance(u: f64, z: f64, z0: f64, rho: f64) -> f64 {
    let w = z - z0;
    let f = w - rho * (u + 0.5 * w * w);
    let e = 1.0 - rho * w;
    let g = (2.0 * u * rho * rho + e * e).sqrt();
    2.0 * f / (1.0 + g)
}

/// Solver settings of [`fit_side`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolverConfig {
    /// Convergence threshold on the step, relative to `1 + |parameter|`
    /// (parameters in normalised units, of order one).
    pub eps: f64,
    /// Iteration cap (each trial step counts, accepted or not).
    pub max_iter: usize,
}

/// The fitted surface of one side, in the units of its samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceFit {
    /// Curvature `ρ = 1/R` (0 for flat).
    pub rho: f64,
    /// Lens-frame `z` of the vertex.
    pub z0: f64,
    /// Weighted root-mean-square geometric distance of the samples.
    pub rms: f64,
    /// Largest absolute geometric distance of a sample.
    pub max: f64,
    /// Number of samples.
    pub points: usize,
    /// Total weight (area) of the samples.
    pub weight: f64,
    /// Levenberg–Marquardt iterations spent.
    pub iterations: usize,
}

/// Cost, gradient, Gauss–Newton matrix and full Hessian of the weighted geometric
/// residuals (the last two halved: `Σ w JᵀJ` and `Σ w (JᵀJ + d ∇²d)`).
#[derive(Clone, Copy, Debug)]
struct Eval {
    cost: f64,
    max: f64,
    jtj: [f64; 3],
    hess: [f64; 3],
    jtr: [f64; 2],
}

impl Eval {
    fn plus(self, o: &Eval) -> Eval {
        Eval {
            cost: self.cost + o.cost,
            max: self.max.max(o.max),
            jtj: [0, 1, 2].map(|k| self.jtj[k] + o.jtj[k]),
            hess: [0, 1, 2].map(|k| self.hess[k] + o.hess[k]),
            jtr: [0, 1].map(|k| self.jtr[k] + o.jtr[k]),
        }
    }

    /// The matrix of the next step: the full Hessian when it is positive definite
    /// (Newton: quadratic convergence, also on the large residuals of a shape that is
    /// not quite a sphere, where Gauss–Newton converges only linearly), otherwise the
    /// Gauss–Newton matrix (always positive semi-definite).
    fn step_matrix(&self) -> [f64; 3] {
        let [h11, h12, h22] = self.hess;
        let pd = h11 > 0.0 && h22 > 0.0 && h11 * h22 - h12 * h12 > 0.0;
        if pd && self.hess.iter().all(|h| h.is_finite()) {
            self.hess
        } else {
            self.jtj
        }
    }
}

/// `f` of each block of [`crate::fit::BLOCK`] samples (its `u`, `z` and `weight`), in
/// block order, computed in parallel when there are several blocks. Adding the results
/// in that order gives sums that do not depend on the number of threads.
fn blocks<T: Send>(s: &Samples, f: impl Fn(&[f64], &[f64], &[f64]) -> T + Sync) -> Vec<T> {
    if s.len() <= BLOCK {
        return vec![f(&s.u, &s.z, &s.weight)];
    }
    s.u.par_chunks(BLOCK)
        .zip(s.z.par_chunks(BLOCK))
        .zip(s.weight.par_chunks(BLOCK))
        .map(|((u, z), w)| f(u, z, w))
        .collect()
}

/// Weighted sums over the samples at `(z0, ρ)`, `z` shifted by `-shift`.
fn evaluate(s: &Samples, shift: f64, z0: f64, rho: f64) -> Eval {
    let zero = Eval {
        cost: 0.0,
        max: 0.0,
        jtj: [0.0; 3],
        hess: [0.0; 3],
        jtr: [0.0; 2],
    };
    blocks(s, |u, z, w| evaluate_block(u, z, w, shift, z0, rho))
        .iter()
        .fold(zero, |sum, b| sum.plus(b))
}

/// The geometric distance of one sample and the terms its derivatives reuse, formed
/// one way for [`evaluate_block`] and [`residuals`] alike (so both give the same bits).
struct Terms {
    /// `z − z0`, from the vertex.
    w: f64,
    /// `u + w²/2`.
    t: f64,
    /// `F(u, z) = w − ρt`.
    f: f64,
    /// `1 − ρw`.
    e: f64,
    /// `√(2uρ² + e²)`.
    g: f64,
    /// `1 / (1 + g)`.
    inv_den: f64,
    /// The signed distance `2F / (1 + g)`.
    d: f64,
}

impl Terms {
    #[inline(always)]
    fn at(u: f64, z: f64, shift: f64, z0: f64, rho: f64) -> Terms {
        let w = (z - shift) - z0;
        let t = u + 0.5 * w * w;
        let f = w - rho * t;
        let e = 1.0 - rho * w;
        let g = (2.0 * u * rho * rho + e * e).sqrt();
        let inv_den = 1.0 / (1.0 + g);
        Terms {
            w,
            t,
            f,
            e,
            g,
            inv_den,
            d: 2.0 * f * inv_den,
        }
    }
}

/// Samples processed side by side in the sums over a block: sample `k` of a block adds
/// to partial sums of its own lane, `k mod LANES`, and the lanes are added in a fixed
/// order at the end of the block ([`add_lanes`]). The samples of one step are thus
/// independent, which lets them run in SIMD registers, and the sums stay a fixed
/// function of the block's samples.
const LANES: usize = 4;

/// The partial sums of the lanes, added in a fixed order.
#[inline(always)]
fn add_lanes(a: [f64; LANES]) -> f64 {
    (a[0] + a[1]) + (a[2] + a[3])
}

/// The largest of the lanes' maxima.
#[inline(always)]
fn max_lanes(a: [f64; LANES]) -> f64 {
    a[0].max(a[1]).max(a[2].max(a[3]))
}

/// Per-lane sums over the samples of a block (see [`LANES`]).
trait LaneSums {
    /// Adds the sample `(u, z)` of weight `weight` to the sums of lane `lane`.
    fn add(&mut self, lane: usize, u: f64, z: f64, weight: f64);
}

/// Adds every sample of a block to `sums`, in order, sample `k` on lane `k mod LANES`:
/// in steps of [`LANES`] samples (unrolled, so that a step's lanes can share SIMD
/// registers), then the remainder.
#[inline(always)]
fn sum_lanes<S: LaneSums>(sums: &mut S, us: &[f64], zs: &[f64], ws: &[f64]) {
    let n = us.len().min(zs.len()).min(ws.len());
    let (us, zs, ws) = (&us[..n], &zs[..n], &ws[..n]);
    let (u4, z4, w4) = (
        us.chunks_exact(LANES),
        zs.chunks_exact(LANES),
        ws.chunks_exact(LANES),
    );
    let (ur, zr, wr) = (u4.remainder(), z4.remainder(), w4.remainder());
    for ((u, z), w) in u4.zip(z4).zip(w4) {
        for l in 0..LANES {
            sums.add(l, u[l], z[l], w[l]);
        }
    }
    for (l, ((&u, &z), &w)) in ur.iter().zip(zr).zip(wr).enumerate() {
        sums.add(l, u, z, w);
    }
}

/// The lanes of [`residuals`]: cost and largest distance at `(z0, ρ)`, `z` shifted by
/// `-shift`.
struct ResidualLanes {
    shift: f64,
    z0: f64,
    rho: f64,
    cost: [f64; LANES],
    max: [f64; LANES],
}

impl LaneSums for ResidualLanes {
    #[inline(always)]
    fn add(&mut self, l: usize, u: f64, z: f64, wt: f64) {
        let d = Terms::at(u, z, self.shift, self.z0, self.rho).d;
        self.cost[l] += wt * d * d;
        self.max[l] = self.max[l].max(d.abs());
    }
}

/// The cost and largest distance of [`evaluate`], without the derivatives (summed in
/// the same lanes and order, so with the same bits).
fn residuals(s: &Samples, shift: f64, z0: f64, rho: f64) -> (f64, f64) {
    blocks(s, |us, zs, ws| {
        let mut sums = ResidualLanes {
            shift,
            z0,
            rho,
            cost: [0.0; LANES],
            max: [0.0; LANES],
        };
        sum_lanes(&mut sums, us, zs, ws);
        (add_lanes(sums.cost), max_lanes(sums.max))
    })
    .iter()
    .fold((0.0, 0.0f64), |(c, m), b| (c + b.0, m.max(b.1)))
}

/// The lanes of [`evaluate_block`].
struct EvalLanes {
    shift: f64,
    z0: f64,
    rho: f64,
    cost: [f64; LANES],
    max: [f64; LANES],
    /// `Σ w JᵀJ`: 11, 12, 22.
    jtj: [[f64; LANES]; 3],
    /// `Σ w d ∇²d`: 11, 12, 22.
    second: [[f64; LANES]; 3],
    /// `Σ w Jᵀd`.
    jtr: [[f64; LANES]; 2],
}

impl LaneSums for EvalLanes {
    /// Derivatives in `p = (z0, ρ)`, with `D = 1 + g` and `d = 2F/D`:
    /// `∂F = (−e, −t)`, `∂²F = [[−ρ, w], [w, 0]]`; `q = g² = 2uρ² + e²` has
    /// `∂q = (2eρ, 4uρ − 2ew)`, `∂²q = [[2ρ², 2(e − ρw)], [2(e − ρw), 4u + 2w²]]`, so
    /// `∂g = ∂q/2g` and `∂²g = (∂²q − 2 ∂g ∂gᵀ)/2g`; then
    /// `∂d = 2(∂F − F ∂g/D)/D` and
    /// `∂ᵢⱼd = 2(∂ᵢⱼF − (∂ᵢF ∂ⱼg + ∂ⱼF ∂ᵢg)/D − F ∂ᵢⱼg/D + 2F ∂ᵢg ∂ⱼg/D²)/D`.
    /// Where `g = 0` (a point at the centre of curvature) its derivatives are taken as
    /// 0 (selected, not branched on, so that the lanes stay in step).
    #[inline(always)]
    fn add(&mut self, l: usize, u: f64, z: f64, wt: f64) {
        let rho = self.rho;
        let Terms {
            w,
            t,
            f,
            e,
            g,
            inv_den,
            d,
        } = Terms::at(u, z, self.shift, self.z0, rho);
        let inv_g = if g > 0.0 { 1.0 / g } else { 0.0 };
        let (dg0, dg1) = (rho * e * inv_g, (2.0 * u * rho - w * e) * inv_g);
        let half = 0.5 * inv_g;
        let g00 = (2.0 * rho * rho - 2.0 * dg0 * dg0) * half;
        let g01 = (2.0 * (e - rho * w) - 2.0 * dg0 * dg1) * half;
        let g11 = (4.0 * u + 2.0 * w * w - 2.0 * dg1 * dg1) * half;
        // ∂F/∂z0 = −e, ∂F/∂ρ = −t; ∂d = 2(∂F − F ∂g/den)/den.
        let j0 = 2.0 * (-e - f * dg0 * inv_den) * inv_den;
        let j1 = 2.0 * (-t - f * dg1 * inv_den) * inv_den;
        let fd = f * inv_den;
        let fd2 = 2.0 * fd * inv_den;
        let d00 = 2.0 * inv_den * (-rho + 2.0 * e * dg0 * inv_den - fd * g00 + fd2 * dg0 * dg0);
        let d01 = 2.0 * inv_den * (w + (e * dg1 + t * dg0) * inv_den - fd * g01 + fd2 * dg0 * dg1);
        let d11 = 2.0 * inv_den * (2.0 * t * dg1 * inv_den - fd * g11 + fd2 * dg1 * dg1);
        self.cost[l] += wt * d * d;
        self.max[l] = self.max[l].max(d.abs());
        self.jtj[0][l] += wt * j0 * j0;
        self.jtj[1][l] += wt * j0 * j1;
        self.jtj[2][l] += wt * j1 * j1;
        self.second[0][l] += wt * d * d00;
        self.second[1][l] += wt * d * d01;
        self.second[2][l] += wt * d * d11;
        self.jtr[0][l] += wt * j0 * d;
        self.jtr[1][l] += wt * j1 * d;
    }
}

/// [`evaluate`] over one block (the derivatives are those of [`EvalLanes::add`]).
fn evaluate_block(us: &[f64], zs: &[f64], ws: &[f64], shift: f64, z0: f64, rho: f64) -> Eval {
    let zero = [0.0f64; LANES];
    let mut sums = EvalLanes {
        shift,
        z0,
        rho,
        cost: zero,
        max: zero,
        jtj: [zero; 3],
        second: [zero; 3],
        jtr: [zero; 2],
    };
    sum_lanes(&mut sums, us, zs, ws);
    let [a11, a12, a22] = sums.jtj.map(add_lanes);
    let [c11, c12, c22] = sums.second.map(add_lanes);
    Eval {
        cost: add_lanes(sums.cost),
        max: max_lanes(sums.max),
        jtj: [a11, a12, a22],
        hess: [a11 + c11, a12 + c12, a22 + c22],
        jtr: sums.jtr.map(add_lanes),
    }
}

/// The algebraic start: `z = c + ρ'(u + z²/2)` by weighted linear least squares,
/// `z` measured from `shift`, converted to the vertex form `(z0, ρ)`.
fn algebraic_start(s: &Samples, shift: f64, total: f64) -> Result<(f64, f64)> {
    // One pass of raw weighted sums; t and z are of order one and spread over their
    // range, so forming the centred sums from them loses only a digit or so.
    let sums = blocks(s, |us, zs, ws| {
        let (mut st, mut sz, mut stt, mut stz, mut szz, mut tmax) =
            (0.0, 0.0, 0.0, 0.0, 0.0, 0.0f64);
        for ((&u, &z), &w) in us.iter().zip(zs).zip(ws) {
            let z = z - shift;
            let t = u + 0.5 * z * z;
            st += w * t;
            sz += w * z;
            stt += w * t * t;
            stz += w * t * z;
            szz += w * z * z;
            tmax = tmax.max(t.abs());
        }
        [st, sz, stt, stz, szz, tmax]
    });
    let [st, sz, stt, stz, szz, tmax] = sums.iter().fold([0.0; 6], |a, b| {
        [
            a[0] + b[0],
            a[1] + b[1],
            a[2] + b[2],
            a[3] + b[3],
            a[4] + b[4],
            a[5].max(b[5]),
        ]
    });
    let (tm, zm) = (st / total, sz / total);
    let stt = stt - st * tm;
    let stz = stz - st * zm;
    let limit = 1e-12 * tmax;
    if stt.is_nan() || stt <= limit * limit * total {
        // One distance from the axis: a ring of points. At one height as well (the
        // corners of a flat face, square about the axis), the side is that plane: of
        // the spheres through the ring it is the one its points' plane is, and the
        // only one a flat face's normals allow.
        let zvar = (szz / total - zm * zm).max(0.0);
        if zvar.is_finite() && zvar.sqrt() <= 1e-9 * tmax.sqrt() {
            return Ok((zm, 0.0));
        }
        return Err(Error::Unfittable(
            "the points of a side do not determine a sphere (they all lie at one \
             distance from the axis)"
                .into(),
        ));
    }
    let rp = stz / stt;
    let c = zm - rp * tm;
    // Roots of ρ'z²/2 − z + c = 0: the vertex is the one continuous with ρ' → 0.
    let disc = 1.0 - 2.0 * rp * c;
    if disc > 0.0 {
        let sq = disc.sqrt();
        Ok((2.0 * c / (1.0 + sq), rp / sq))
    } else {
        Ok((c, rp))
    }
}

/// Fits `F(u,z) = 0` to the samples: algebraic start, then Levenberg–Marquardt on the
/// weighted geometric distances.
///
/// Errors: [`Error::Unfittable`] with fewer than 3 points, no weight, or points that do
/// not determine a sphere; [`Error::NoConvergence`] when `cfg.max_iter` trial steps do
/// not converge.
///
/// ```
/// use lensfit::fit::surface::{fit_side, Samples, SolverConfig};
/// use lensfit::math::Vec3;
/// // Points of the sphere of radius 2 whose vertex is at z = 0.5 (centre at z = 2.5).
/// let mut s = Samples::default();
/// for k in 0..20 {
///     let th = 0.05 * k as f64;
///     s.push(&Vec3::new(2.0 * th.sin(), 0.0, 2.5 - 2.0 * th.cos()), 1.0);
/// }
/// let f = fit_side(&s, &SolverConfig { eps: 1e-12, max_iter: 50 }).unwrap();
/// assert!((f.rho - 0.5).abs() < 1e-12 && (f.z0 - 0.5).abs() < 1e-12);
/// ```
pub fn fit_side(s: &Samples, cfg: &SolverConfig) -> Result<SurfaceFit> {
    solve(s, cfg, true)
}

/// As [`fit_side`], but a fit still improving when `cfg.max_iter` runs out is returned
/// as it stands (its residuals bound the best ones from above): enough to rank axes.
pub(crate) fn fit_side_best_effort(s: &Samples, cfg: &SolverConfig) -> Result<SurfaceFit> {
    solve(s, cfg, false)
}

/// Damping under which a Levenberg–Marquardt step is the undamped (Newton or
/// Gauss–Newton) step to within 0.1% (see [`solve`]).
const UNDAMPED_LAMBDA: f64 = 1e-3;

fn solve(s: &Samples, cfg: &SolverConfig, strict: bool) -> Result<SurfaceFit> {
    if s.len() < 3 {
        return Err(Error::Unfittable(format!(
            "a side has {} points; a surface needs at least 3",
            s.len()
        )));
    }
    let sums = blocks(s, |_, zs, ws| {
        let total: f64 = ws.iter().sum();
        let first: f64 = zs.iter().zip(ws).map(|(z, w)| z * w).sum();
        [total, first]
    });
    let [total, first] = sums
        .iter()
        .fold([0.0; 2], |a, b| [a[0] + b[0], a[1] + b[1]]);
    if !(total > 0.0 && total.is_finite()) {
        return Err(Error::Unfittable("a side has no area".into()));
    }
    let shift = first / total;
    let (mut z0, mut rho) = algebraic_start(s, shift, total)?;
    let mut cur = evaluate(s, shift, z0, rho);
    let mut lambda = 1e-6;
    let mut iterations = 0;
    if !cur.cost.is_finite() {
        return Err(Error::Unfittable(
            "the starting surface gives non-finite residuals".into(),
        ));
    }
    let mut converged = cur.cost == 0.0;
    while !converged {
        if iterations >= cfg.max_iter {
            if !strict {
                break;
            }
            return Err(Error::NoConvergence {
                solver: "Levenberg-Marquardt surface fit",
                iterations,
            });
        }
        iterations += 1;
        let [a11, a12, a22] = cur.step_matrix();
        let [b1, b2] = cur.jtr;
        let (d11, d22) = (a11 * (1.0 + lambda), a22 * (1.0 + lambda));
        let floor = f64::MIN_POSITIVE.max(1e-300 * (a11 + a22));
        let (d11, d22) = (d11.max(floor), d22.max(floor));
        let det = d11 * d22 - a12 * a12;
        let step = if det > 0.0 && det.is_finite() {
            Some(((-b1 * d22 + b2 * a12) / det, (-b2 * d11 + b1 * a12) / det))
        } else {
            None
        };
        // An undamped step (negligible damping) already below the threshold is the
        // last one: it is taken, and only the residuals are evaluated there (no
        // derivatives; the same arithmetic as `evaluate`, so the same cost and maximum).
        if let Some((dz, dr)) = step {
            let small =
                dz.abs() <= cfg.eps * (1.0 + z0.abs()) && dr.abs() <= cfg.eps * (1.0 + rho.abs());
            if small && lambda <= UNDAMPED_LAMBDA {
                z0 += dz;
                rho += dr;
                (cur.cost, cur.max) = residuals(s, shift, z0, rho);
                break;
            }
        }
        let accepted = step.and_then(|(dz, dr)| {
            let trial = evaluate(s, shift, z0 + dz, rho + dr);
            (trial.cost.is_finite() && trial.cost <= cur.cost).then_some((dz, dr, trial))
        });
        match accepted {
            Some((dz, dr, trial)) => {
                let small = dz.abs() <= cfg.eps * (1.0 + z0.abs())
                    && dr.abs() <= cfg.eps * (1.0 + rho.abs());
                let stalled = trial.cost >= cur.cost * (1.0 - f64::EPSILON);
                z0 += dz;
                rho += dr;
                cur = trial;
                lambda = (lambda * 0.1).max(1e-12);
                converged = small || (stalled && lambda <= 1e-12) || cur.cost == 0.0;
            }
            None => {
                // The quadratic model's decrease for the rejected step (the step
                // matrix is positive semi-definite, so it is not negative): when it is
                // below the rounding of the cost, no shorter step can lower the cost
                // measurably either, and growing the damping would only repeat passes.
                let negligible = step.is_some_and(|(dz, dr)| {
                    let curvature = a11 * dz * dz + 2.0 * a12 * dz * dr + a22 * dr * dr;
                    -(2.0 * (b1 * dz + b2 * dr) + curvature) <= f64::EPSILON * cur.cost
                });
                lambda *= 10.0;
                // No step of any length lowers the cost: a minimum to rounding.
                converged = negligible || lambda > 1e16;
            }
        }
    }
    Ok(SurfaceFit {
        rho,
        z0: z0 + shift,
        rms: (cur.cost / total).sqrt(),
        max: cur.max,
        points: s.len(),
        weight: total,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const CFG: SolverConfig = SolverConfig {
        eps: 1e-12,
        max_iter: 100,
    };

    /// Samples of a cap of curvature `rho` with its vertex at `z0`, up to radius `a`.
    fn cap(rho: f64, z0: f64, a: f64, n: usize) -> Samples {
        let mut s = Samples::default();
        for i in 0..n {
            let r = a * i as f64 / (n - 1) as f64;
            let cr = rho * r;
            let sag = rho * r * r / (1.0 + (1.0 - cr * cr).sqrt());
            let phi = 0.7 * i as f64;
            s.push(&Vec3::new(r * phi.cos(), r * phi.sin(), z0 + sag), 1.0 + r);
        }
        s
    }

    #[test]
    fn distance_is_euclidean_and_regular_at_zero_curvature() {
        // Sphere of radius 4 (ρ = −0.25, vertex at z0 = 1, centre at z = −3).
        let (rho, z0) = (-0.25, 1.0);
        let c = Vec3::new(0.0, 0.0, z0 + 1.0 / rho);
        for p in [
            Vec3::new(1.0, 2.0, 0.5),
            Vec3::new(0.0, 0.0, 10.0),
            Vec3::new(7.0, -3.0, -3.0),
        ] {
            let u = 0.5 * (p.x * p.x + p.y * p.y);
            let d = geometric_distance(u, p.z, z0, rho);
            let exact = (p - c).norm() - 4.0;
            assert!(
                (d.abs() - exact.abs()).abs() < 1e-14,
                "{p:?}: {d} vs {exact}"
            );
        }
        // Curvatures down to 1e-300 and 0 give the plane distance, never NaN.
        for rho in [1e-300, 1e-30, 0.0, -1e-300] {
            assert!((geometric_distance(50.0, 2.5, 0.5, rho) - 2.0).abs() < 1e-12);
        }
    }

    #[test]
    fn recovers_caps_from_flat_to_hemisphere() {
        for (rho, a) in [
            (0.0, 1.0),
            (1e-9, 1.0),
            (0.3, 1.0),
            (-0.7, 1.0),
            (1.0, 1.0), // hemisphere
            (-2.0, 0.5),
        ] {
            let f = fit_side(&cap(rho, 0.3, a, 60), &CFG).unwrap();
            assert!((f.rho - rho).abs() * a < 1e-12, "{rho}: {f:?}");
            assert!((f.z0 - 0.3).abs() < 1e-12, "{rho}: {f:?}");
            assert!(f.rms < 1e-12 && f.max < 1e-12);
        }
    }

    #[test]
    fn flat_side_gives_zero_curvature_not_a_huge_radius() {
        let f = fit_side(&cap(0.0, -0.2, 1.0, 40), &CFG).unwrap();
        assert!(f.rho.abs() < 1e-14, "{f:?}");
        assert!(f.rho.is_finite() && f.z0.is_finite());
    }

    #[test]
    fn a_flat_ring_is_a_plane() {
        // The corners of a square face about the axis (a box's side in a glTF file): all
        // at one distance from the axis and one height. The triangles between them lie
        // in their plane, so the side is that plane.
        let mut ring = Samples::default();
        for k in 0..4 {
            let phi = std::f64::consts::FRAC_PI_2 * k as f64 + 0.25;
            ring.push(&Vec3::new(phi.cos(), phi.sin(), -0.3), 1.0);
        }
        let f = fit_side(&ring, &CFG).unwrap();
        assert_eq!(f.rho, 0.0, "{f:?}");
        assert!((f.z0 + 0.3).abs() < 1e-15, "{f:?}");
    }

    #[test]
    fn degenerate_sides_are_typed_errors() {
        // Two rings of one radius at ±0.5: every sphere through the one misses the other
        // by the same amount, and no plane holds both.
        let mut ring = Samples::default();
        for k in 0..10 {
            let phi = k as f64;
            let z = if k % 2 == 0 { 0.5 } else { -0.5 };
            ring.push(&Vec3::new(phi.cos(), phi.sin(), z), 1.0);
        }
        assert!(matches!(fit_side(&ring, &CFG), Err(Error::Unfittable(_))));
        let two = cap(0.2, 0.0, 1.0, 2);
        assert!(matches!(fit_side(&two, &CFG), Err(Error::Unfittable(_))));
        let mut weightless = cap(0.2, 0.0, 1.0, 10);
        weightless.weight.iter_mut().for_each(|w| *w = 0.0);
        assert!(matches!(
            fit_side(&weightless, &CFG),
            Err(Error::Unfittable(_))
        ));
    }

    /// Samples of the squashed cap `z = z0 + ρ(x² + (y/0.88)²)/2` (a paraboloid that is
    /// no sphere: large residuals at the minimum).
    fn squashed(n: usize) -> Samples {
        let mut s = Samples::default();
        for i in 0..n {
            for k in 0..24 {
                let r = 0.9 * (i + 1) as f64 / n as f64;
                let phi = std::f64::consts::TAU * k as f64 / 24.0 + 0.1 * i as f64;
                let (x, y) = (r * phi.cos(), 0.88 * r * phi.sin());
                let z = 0.2 + 0.6 * 0.5 * (x * x + (y / 0.88) * (y / 0.88));
                s.push(&Vec3::new(x, y, z), 1.0 + r);
            }
        }
        s
    }

    /// The full Hessian and gradient of [`evaluate`] are those of its cost: central
    /// differences of the gradient (step 1e-6) agree to 1e-6 relative, at a start away
    /// from the minimum and on both signs of curvature.
    #[test]
    fn hessian_matches_finite_differences_of_the_gradient() {
        let s = squashed(30);
        let shift = 0.3;
        for (z0, rho) in [(-0.05, 0.45), (0.02, -0.3), (-0.1, 1.2), (0.0, 1e-9)] {
            let at = evaluate(&s, shift, z0, rho);
            let h = 1e-6;
            let g = |z0: f64, rho: f64| evaluate(&s, shift, z0, rho).jtr;
            let (gp, gm) = (g(z0 + h, rho), g(z0 - h, rho));
            let (rp, rm) = (g(z0, rho + h), g(z0, rho - h));
            let fd = [
                (gp[0] - gm[0]) / (2.0 * h),
                (rp[0] - rm[0]) / (2.0 * h),
                (rp[1] - rm[1]) / (2.0 * h),
            ];
            // The mixed term both ways.
            let fd_mixed = (gp[1] - gm[1]) / (2.0 * h);
            let scale = at.hess.iter().map(|v| v.abs()).fold(0.0, f64::max);
            for (k, (a, b)) in at.hess.iter().zip(fd).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-6 * scale,
                    "{z0} {rho} [{k}]: {a} vs {b}"
                );
            }
            assert!((at.hess[1] - fd_mixed).abs() <= 1e-6 * scale);
            // And the gradient is that of the (halved) cost.
            let c = |z0: f64, rho: f64| 0.5 * evaluate(&s, shift, z0, rho).cost;
            let dc = (c(z0 + h, rho) - c(z0 - h, rho)) / (2.0 * h);
            assert!((at.jtr[0] - dc).abs() <= 1e-6 * at.jtr[0].abs().max(1e-3));
        }
    }

    /// On a side that is no sphere, the Newton steps converge quadratically: a handful of
    /// iterations to 1e-12 (Gauss–Newton took about 20 on such shapes), to the point
    /// where the gradient of the cost vanishes.
    #[test]
    fn converges_quadratically_on_a_side_that_is_no_sphere() {
        let s = squashed(40);
        let f = fit_side(&s, &CFG).unwrap();
        assert!(f.iterations <= 8, "{f:?}");
        assert!(f.rms > 1e-3, "not a sphere: {f:?}");
        let at = evaluate(&s, 0.0, f.z0, f.rho);
        let scale = at.jtj[0].max(at.jtj[2]).sqrt() * at.cost.sqrt();
        assert!(at.jtr.iter().all(|g| g.abs() <= 1e-10 * scale), "{at:?}");
    }

    #[test]
    fn iteration_cap_is_a_typed_error() {
        // Noisy data need more than zero iterations.
        let mut s = cap(0.4, 0.0, 1.0, 50);
        for (k, z) in s.z.iter_mut().enumerate() {
            *z += 1e-3 * ((k * 7919) % 13) as f64 / 13.0;
        }
        let tight = SolverConfig {
            eps: 0.0,
            max_iter: 0,
        };
        assert!(matches!(
            fit_side(&s, &tight),
            Err(Error::NoConvergence { iterations: 0, .. })
        ));
        assert!(fit_side(&s, &CFG).is_ok());
    }
}
