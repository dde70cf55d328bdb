//! The procedural `grid` environment: a pattern on each cube face that makes
//! orientation errors obvious.

use glam::Vec3;

/// Linear base colour of each face, `px nx py ny pz nz`: red, cyan, green, magenta,
/// blue, yellow (opposite faces roughly complementary).
const FACE_COLOURS: [[f32; 3]; 6] = [
    [0.80, 0.06, 0.05],
    [0.05, 0.55, 0.70],
    [0.10, 0.65, 0.10],
    [0.65, 0.10, 0.65],
    [0.08, 0.15, 0.85],
    [0.85, 0.70, 0.05],
];

/// Cells per face side.
const CELLS: f32 = 8.0;
/// Half-width of a grid line in face coordinates.
const LINE: f32 = 0.006;
const LINE_COLOUR: Vec3 = Vec3::splat(0.85);
const GLYPH_COLOUR: Vec3 = Vec3::splat(0.01);
const DOT_COLOUR: Vec3 = Vec3::splat(1.0);
const DOT_RADIUS: f32 = 0.035;

/// The pattern's colour at face coordinates `(s, t)` of face `face` (0..6): the
/// definition that [`grid_faces`] evaluates separably (and is tested against).
#[cfg(test)]
fn pattern(face: usize, s: f32, t: f32) -> Vec3 {
    let base = Vec3::from_array(FACE_COLOURS.get(face).copied().unwrap_or([0.5; 3]));
    let ci = (s * CELLS).floor() as i64;
    let cj = (t * CELLS).floor() as i64;
    let mut c = if (ci + cj) % 2 == 0 {
        base
    } else {
        base * 0.45
    };
    if near_line(s) || near_line(t) {
        c = LINE_COLOUR;
    }
    if in_f_glyph(s, t) {
        c = GLYPH_COLOUR;
    }
    // face + 1 dots along row 6, in cells 1..=6.
    if dot_at(face, s, t) {
        c = DOT_COLOUR;
    }
    c
}

/// An upright "F" (as read in the face image, row 0 at the top) in the top-left cells.
fn in_f_glyph(s: f32, t: f32) -> bool {
    let rect = |s0: f32, s1: f32, t0: f32, t1: f32| (s0..s1).contains(&s) && (t0..t1).contains(&t);
    rect(0.14, 0.20, 0.14, 0.46) || rect(0.14, 0.36, 0.14, 0.20) || rect(0.14, 0.30, 0.27, 0.33)
}

/// Whether face coordinate `x` lies on a grid line.
#[inline]
fn near_line(x: f32) -> bool {
    let y = x * CELLS;
    (y - y.round()).abs() / CELLS <= LINE
}

/// One supersample position along a face axis: the coordinate, its cell and whether it
/// lies on a grid line. The pattern's checkerboard and lines are separable, so these are
/// computed once per column (and reused for the rows) instead of once per sample.
#[derive(Clone, Copy, Debug)]
struct AxisSample {
    x: f32,
    cell: i64,
    line: bool,
}

/// What a texel column (or row) of samples tells about the texels on it: `Some(cell)`
/// when all its samples share a cell and none is on a line, whether any may touch the
/// glyph's extent along that axis (s in [0.14, 0.36), t in [0.14, 0.46)), whether any may
/// touch the dots' row (rows only), the first dot any of its samples may touch (columns
/// only: `usize::MAX` for none; face `f` draws dots `0..=f`), and how many of its samples
/// lie on a line, and how many of the others in even and in odd cells.
#[derive(Clone, Copy, Debug)]
struct Strip {
    cell: Option<i64>,
    glyph: bool,
    dots: bool,
    first_dot: usize,
    counts: [f32; 3],
}

/// The grid at `n`² texels a face, each texel the mean of `k×k` pattern samples (`k` = 4
/// up to 1024², 2 above), row by row: the sample positions along either axis and what
/// each texel column of them tells are worked out once, for every row of every face.
///
/// A row is the mean of [`pattern`] at its texels' `k×k` sample positions, to `f32`
/// rounding (the test below checks it against that brute-force definition).
#[derive(Debug)]
pub(super) struct GridRows {
    k: usize,
    axis: Vec<AxisSample>,
    columns: Vec<Strip>,
}

impl GridRows {
    pub(super) fn new(n: usize) -> GridRows {
        let k = if n <= 1024 { 4 } else { 2 };
        // Sample positions of texel i along either axis: (i + (p + ½)/k)/n, p < k.
        let axis: Vec<AxisSample> = (0..n)
            .flat_map(|i| {
                (0..k).map(move |p| {
                    let x = (i as f32 + (p as f32 + 0.5) / k as f32) / n as f32;
                    AxisSample {
                        x,
                        cell: (x * CELLS).floor() as i64,
                        line: near_line(x),
                    }
                })
            })
            .collect();
        let mut g = GridRows {
            k,
            axis,
            columns: Vec::new(),
        };
        g.columns = (0..n).map(|i| g.strip(i, 0.36)).collect();
        g
    }

    fn samples(&self, i: usize) -> &[AxisSample] {
        self.axis.get(i * self.k..(i + 1) * self.k).unwrap_or(&[])
    }

    /// What texel column (or row) `i` tells; `glyph_hi` is the glyph's upper extent along
    /// that axis.
    fn strip(&self, i: usize, glyph_hi: f32) -> Strip {
        let samples = self.samples(i);
        let first = samples.first().map(|a| a.cell);
        let uniform = samples.iter().all(|a| !a.line && Some(a.cell) == first);
        let dot_t = 6.5 / CELLS;
        let first_dot = (0..6)
            .find(|&d| {
                let dot_s = (d as f32 + 1.5) / CELLS;
                samples
                    .iter()
                    .any(|a| (a.x - dot_s).abs() <= 1.01 * DOT_RADIUS)
            })
            .unwrap_or(usize::MAX);
        Strip {
            cell: first.filter(|_| uniform),
            glyph: samples.iter().any(|a| (0.14..glyph_hi).contains(&a.x)),
            dots: samples
                .iter()
                .any(|a| (a.x - dot_t).abs() <= 1.01 * DOT_RADIUS),
            first_dot,
            counts: samples
                .iter()
                .fold([0.0; 3], |[l, e, o], a| match (a.line, a.cell % 2 == 0) {
                    (true, _) => [l + 1.0, e, o],
                    (false, true) => [l, e + 1.0, o],
                    (false, false) => [l, e, o + 1.0],
                }),
        }
    }

    /// Texels `i0..i0 + out.len()` of row `j` of `face` (columns past the face are left
    /// as they are).
    pub(super) fn row<T: From<Vec3>>(&self, face: usize, j: usize, i0: usize, out: &mut [T]) {
        let k = self.k;
        let inv = 1.0 / (k * k) as f32;
        let dot_t = 6.5 / CELLS;
        let base = Vec3::from_array(FACE_COLOURS.get(face).copied().unwrap_or([0.5; 3]));
        // The k² samples of a texel inside one cell, summed in the same order as below
        // (so a plain texel is bit for bit what the general path would give).
        let sum = |c: Vec3| (0..k * k).fold(Vec3::ZERO, |acc, _| acc + c) * inv;
        let plain_colours = [sum(base), sum(base * 0.45)];
        let row = self.strip(j, 0.46);
        let [tl, te, to] = row.counts;
        let ts = self.samples(j);
        let checker = [base, base * 0.45];
        let kf = k as f32;
        for (i, texel) in (i0..).zip(out.iter_mut()) {
            let Some(col) = self.columns.get(i) else {
                break;
            };
            let [sl, se, so] = col.counts;
            // The glyph and the dots can reach a sample only where both its row and
            // its column come near them.
            let glyph = row.glyph && col.glyph;
            let dots = row.dots && col.first_dot <= face;
            if let (Some(tc), Some(sc), false, false) = (row.cell, col.cell, glyph, dots) {
                let parity = usize::from((sc + tc) % 2 != 0);
                *texel = plain_colours[parity].into();
                continue;
            }
            if !(glyph || dots) {
                // Counted, not summed: the same mean to rounding.
                let lines = kf * kf - (kf - sl) * (kf - tl);
                let even = se * te + so * to;
                let odd = se * to + so * te;
                *texel =
                    ((LINE_COLOUR * lines + checker[0] * even + checker[1] * odd) * inv).into();
                continue;
            }
            let ss = self.samples(i);
            let mut acc = Vec3::ZERO;
            for t in ts {
                // The dots are discs of radius DOT_RADIUS about t = dot_t: rows clearly
                // farther away cannot reach them.
                let dots = dots && (t.x - dot_t).abs() <= 1.01 * DOT_RADIUS;
                for s in ss {
                    let mut c = checker[usize::from((s.cell + t.cell) % 2 != 0)];
                    if s.line || t.line {
                        c = LINE_COLOUR;
                    }
                    if glyph && in_f_glyph(s.x, t.x) {
                        c = GLYPH_COLOUR;
                    }
                    if dots && dot_at(face, s.x, t.x) {
                        c = DOT_COLOUR;
                    }
                    acc += c;
                }
            }
            *texel = (acc * inv).into();
        }
    }
}

/// The six faces at `n`² texels each, face-major, row-major ([`GridRows`]).
#[cfg(test)]
pub(super) fn grid_faces(n: usize) -> Vec<Vec3> {
    let g = GridRows::new(n);
    let mut out = vec![Vec3::ZERO; 6 * n * n];
    for (r, row) in out.chunks_mut(n.max(1)).enumerate() {
        g.row(r / n, r % n, 0, row);
    }
    out
}

/// Whether `(s, t)` lies in one of the `face + 1` dots along row 6 (cells 1..=6).
#[inline]
fn dot_at(face: usize, s: f32, t: f32) -> bool {
    let dot_t = 6.5 / CELLS;
    (0..=face).any(|k| {
        let dot_s = (k as f32 + 1.5) / CELLS;
        let (ds, dt) = (s - dot_s, t - dot_t);
        ds * ds + dt * dt <= DOT_RADIUS * DOT_RADIUS
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn glyph_is_not_symmetric_under_any_flip_or_rotation() {
        // Sample the glyph on a fine grid and compare with its 7 images under the
        // dihedral group of the square.
        let n = 64;
        let at = |i: usize, j: usize| {
            in_f_glyph((i as f32 + 0.5) / n as f32, (j as f32 + 0.5) / n as f32)
        };
        type Transform = fn(usize, usize, usize) -> (usize, usize);
        let transforms: [Transform; 7] = [
            |i, j, n| (n - 1 - i, j),
            |i, j, n| (i, n - 1 - j),
            |i, j, n| (n - 1 - i, n - 1 - j),
            |i, j, _| (j, i),
            |i, j, n| (n - 1 - j, i),
            |i, j, n| (j, n - 1 - i),
            |i, j, n| (n - 1 - j, n - 1 - i),
        ];
        for t in transforms {
            let differs = (0..n)
                .flat_map(|j| (0..n).map(move |i| (i, j)))
                .filter(|&(i, j)| {
                    let (ti, tj) = t(i, j, n);
                    at(i, j) != at(ti, tj)
                })
                .count();
            assert!(
                differs > 50,
                "a transformed glyph matches itself ({differs} texels differ)"
            );
        }
    }

    /// The definition: every texel the mean of `k×k` point samples of [`pattern`].
    fn brute_force(n: usize) -> Vec<Vec3> {
        let k = if n <= 1024 { 4 } else { 2 };
        let inv = 1.0 / (k * k) as f32;
        let mut out = Vec::with_capacity(6 * n * n);
        for face in 0..6 {
            for j in 0..n {
                for i in 0..n {
                    let mut acc = Vec3::ZERO;
                    for q in 0..k {
                        let t = (j as f32 + (q as f32 + 0.5) / k as f32) / n as f32;
                        for p in 0..k {
                            let s = (i as f32 + (p as f32 + 0.5) / k as f32) / n as f32;
                            acc += pattern(face, s, t);
                        }
                    }
                    out.push(acc * inv);
                }
            }
        }
        out
    }

    #[test]
    fn separable_build_equals_the_definition() {
        // Resolutions where lines, glyph edges and dot rims fall at every sub-texel phase,
        // and the smallest faces. Plain texels and those the glyph or a dot reaches are
        // summed in the definition's order (bit for bit); texels of lines and checker
        // squares alone are counted, so they agree to `f32` rounding (colours ≤ 1: a few
        // units in the last place).
        for n in [1, 2, 3, 7, 50, 64, 100, 256] {
            let fast = grid_faces(n);
            let slow = brute_force(n);
            assert_eq!(fast.len(), slow.len(), "n = {n}");
            let worst = fast
                .iter()
                .zip(&slow)
                .map(|(a, b)| (*a - *b).abs().max_element())
                .fold(0.0f32, f32::max);
            assert!(worst <= 4.0 * f32::EPSILON, "n = {n}: off by {worst}");
        }
    }

    #[test]
    fn faces_have_distinct_mean_colours() {
        let faces = grid_faces(16);
        let means: Vec<Vec3> = faces
            .chunks_exact(256)
            .map(|f| f.iter().copied().sum::<Vec3>() / 256.0)
            .collect();
        for a in 0..6 {
            for b in a + 1..6 {
                assert!(
                    (means[a] - means[b]).abs().max_element() > 0.05,
                    "faces {a} and {b}"
                );
            }
        }
    }
}
