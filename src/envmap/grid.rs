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

/// The pattern's colour at face coordinates `(s, t)` of face `face` (0..6).
pub(super) fn pattern(face: usize, s: f32, t: f32) -> Vec3 {
    let base = Vec3::from_array(FACE_COLOURS.get(face).copied().unwrap_or([0.5; 3]));
    let ci = (s * CELLS).floor() as i64;
    let cj = (t * CELLS).floor() as i64;
    let mut c = if (ci + cj) % 2 == 0 {
        base
    } else {
        base * 0.45
    };
    let near_line = |x: f32| {
        let y = x * CELLS;
        (y - y.round()).abs() / CELLS <= LINE
    };
    if near_line(s) || near_line(t) {
        c = LINE_COLOUR;
    }
    if in_f_glyph(s, t) {
        c = GLYPH_COLOUR;
    }
    // face + 1 dots along row 6, in cells 1..=6.
    let dot_t = 6.5 / CELLS;
    for k in 0..=face {
        let dot_s = (k as f32 + 1.5) / CELLS;
        let (ds, dt) = (s - dot_s, t - dot_t);
        if ds * ds + dt * dt <= DOT_RADIUS * DOT_RADIUS {
            c = DOT_COLOUR;
        }
    }
    c
}

/// An upright "F" (as read in the face image, row 0 at the top) in the top-left cells.
fn in_f_glyph(s: f32, t: f32) -> bool {
    let rect = |s0: f32, s1: f32, t0: f32, t1: f32| (s0..s1).contains(&s) && (t0..t1).contains(&t);
    rect(0.14, 0.20, 0.14, 0.46) || rect(0.14, 0.36, 0.14, 0.20) || rect(0.14, 0.30, 0.27, 0.33)
}

/// The six faces at `n`² texels each, face-major, row-major; each texel the mean of
/// `k×k` pattern samples (`k` = 4 up to 1024², 2 above).
pub(super) fn grid_faces(n: usize) -> Vec<Vec3> {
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
