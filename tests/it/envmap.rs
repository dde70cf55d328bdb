//! Environment maps: the face table, seam continuity, prefiltering, pre-inversion,
//! loading and validation.

use std::io::Cursor;

use glam::Vec3;
use lensfit::Error;
use lensfit::envmap::color::{
    linear_to_srgb, linear_to_srgb_f64, linear_to_srgb8, linear_to_srgb8_exact, srgb_to_linear_f64,
    srgb8_to_linear,
};
use lensfit::envmap::{
    CubeMap, Environment, Equirect, FIG4_RESOLUTIONS, Face, FaceImage, Limits, LinearImage,
    face_coords, face_direction, load_cube_images, load_cube_images_with, load_equirect_image,
    mirror,
};
use proptest::prelude::*;

use crate::common;

// --- helpers -------------------------------------------------------------------------------

/// `n` directions spread evenly over the sphere (Fibonacci lattice), deterministic.
fn sphere_points(n: usize) -> Vec<Vec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - y * y).sqrt();
            let phi = golden * i as f64;
            Vec3::new((r * phi.cos()) as f32, y as f32, (r * phi.sin()) as f32)
        })
        .collect()
}

/// A smooth colour function of direction (bounded second derivatives on every face plane).
fn smooth(d: Vec3) -> Vec3 {
    let d = d.normalize();
    Vec3::new(
        0.5 + 0.4 * d.x,
        0.5 + 0.3 * d.y + 0.2 * d.z * d.z,
        0.5 + 0.25 * (d.x * d.y + d.z),
    )
}

fn max_abs(a: Vec3, b: Vec3) -> f32 {
    (a - b).abs().max_element()
}

/// Directions on the 12 cube edges and near the 8 corners, plus points a hair to either
/// side of each edge.
fn seam_points() -> Vec<Vec3> {
    let mut out = Vec::new();
    let steps = 400;
    for axis in 0..3 {
        for (sa, sb) in [(1.0f32, 1.0f32), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
            for k in 0..=steps {
                let t = -1.0 + 2.0 * k as f32 / steps as f32;
                for eps in [0.0f32, 1e-4, -1e-4, 0.01, -0.01] {
                    let mut v = [0.0f32; 3];
                    v[axis] = t;
                    v[(axis + 1) % 3] = sa * (1.0 + eps);
                    v[(axis + 2) % 3] = sb;
                    out.push(Vec3::from_array(v));
                }
            }
        }
    }
    for cx in [-1.0f32, 1.0] {
        for cy in [-1.0f32, 1.0] {
            for cz in [-1.0f32, 1.0] {
                for e in [0.0f32, 0.002, -0.002, 0.02] {
                    out.push(Vec3::new(cx, cy * (1.0 + e), cz * (1.0 - e)));
                    out.push(Vec3::new(cx * (1.0 + e), cy, cz));
                }
            }
        }
    }
    out
}

fn shared_grid_faces() -> Option<[Vec<u8>; 6]> {
    let dir = common::shared_file("envmaps/grid")?;
    Some(Face::ALL.map(|f| {
        let path = dir.join(format!("{}.png", f.name()));
        std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }))
}

fn png_bytes(img: image::DynamicImage) -> Vec<u8> {
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap_or_else(|e| panic!("{e}"));
    out
}

fn rgb8_png(w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 3]) -> Vec<u8> {
    png_bytes(image::DynamicImage::ImageRgb8(image::RgbImage::from_fn(
        w,
        h,
        |x, y| image::Rgb(f(x, y)),
    )))
}

fn faces_of(n: usize, f: impl Fn(Face, usize, usize) -> Vec3) -> [FaceImage; 6] {
    Face::ALL.map(|face| {
        LinearImage::from_fn(n, n, |i, j| f(face, i, j)).unwrap_or_else(|e| panic!("{e}"))
    })
}

/// sRGB PSNR (dB) and mean absolute error (sRGB units in [0, 1]) between two lists of colours.
fn srgb_psnr_mae(a: &[Vec3], b: &[Vec3]) -> (f64, f64) {
    let (mut se, mut ae, mut n) = (0.0f64, 0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        for c in 0..3 {
            let d =
                f64::from(linear_to_srgb(x[c].min(1.0))) - f64::from(linear_to_srgb(y[c].min(1.0)));
            se += d * d;
            ae += d.abs();
            n += 1.0;
        }
    }
    (10.0 * (n / se).log10(), ae / n)
}

// --- the face table ------------------------------------------------------------------------

#[test]
fn face_table_matches_the_opengl_convention() {
    // (direction, face, s, t) worked out by hand from the table
    // +X (−z, −y, x), −X (+z, −y, x), +Y (+x, +z, y), −Y (+x, −z, y), +Z (+x, −y, z), −Z (−x, −y, z),
    // s = (sc/|ma| + 1)/2, t = (tc/|ma| + 1)/2.
    let cases = [
        (Vec3::new(2.0, -1.0, 0.5), Face::Px, 0.375, 0.75),
        (Vec3::new(-2.0, -1.0, 0.5), Face::Nx, 0.625, 0.75),
        (Vec3::new(0.5, 2.0, -1.0), Face::Py, 0.625, 0.25),
        (Vec3::new(0.5, -2.0, -1.0), Face::Ny, 0.625, 0.75),
        (Vec3::new(0.5, -1.0, 2.0), Face::Pz, 0.625, 0.75),
        (Vec3::new(0.5, -1.0, -2.0), Face::Nz, 0.375, 0.75),
        (Vec3::X, Face::Px, 0.5, 0.5),
        (Vec3::NEG_Y, Face::Ny, 0.5, 0.5),
    ];
    for (d, face, s, t) in cases {
        let got = face_coords(d).unwrap_or_else(|| panic!("no face for {d}"));
        assert_eq!(got, (face, s, t), "direction {d}");
        let back = face_direction(face, s, t);
        assert!(
            back.normalize().dot(d.normalize()) > 1.0 - 1e-6,
            "{face:?} ({s}, {t}) -> {back}, expected along {d}"
        );
    }
    assert_eq!(face_coords(Vec3::ZERO), None);
    assert_eq!(face_coords(Vec3::new(f32::NAN, 0.0, 1.0)), None);
}

#[test]
fn every_texel_centre_maps_back_to_its_texel() {
    for n in [1usize, 2, 7, 64] {
        // A map whose texel (face, i, j) holds (face, i, j) itself.
        let map = CubeMap::from_faces(faces_of(n, |f, i, j| {
            Vec3::new(f.index() as f32, i as f32, j as f32)
        }))
        .unwrap_or_else(|e| panic!("{e}"));
        for face in Face::ALL {
            for j in 0..n {
                for i in 0..n {
                    let s = (i as f32 + 0.5) / n as f32;
                    let t = (j as f32 + 0.5) / n as f32;
                    let d = face_direction(face, s, t).normalize();
                    let (f2, s2, t2) = face_coords(d).unwrap_or_else(|| panic!("{d}"));
                    assert_eq!(f2, face);
                    assert_eq!(((s2 * n as f32) as usize, (t2 * n as f32) as usize), (i, j));
                    // Bilinear weights at a texel centre select that texel alone.
                    let v = map.sample(d);
                    let want = Vec3::new(face.index() as f32, i as f32, j as f32);
                    assert!(
                        max_abs(v, want) < 2e-3 * n as f32,
                        "{face:?} ({i},{j}): {v}"
                    );
                }
            }
        }
    }
}

#[test]
fn shared_grid_faces_load_in_file_order_and_orientation() {
    let Some(bytes) = shared_grid_faces() else {
        return;
    };
    let map =
        load_cube_images(bytes.each_ref().map(|b| b.as_slice())).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(map.resolution(), 256);
    for (face, b) in Face::ALL.iter().zip(&bytes) {
        let png = image::load_from_memory(b)
            .unwrap_or_else(|e| panic!("{e}"))
            .to_rgb8();
        for (x, y) in [(0u32, 0u32), (63, 63), (200, 40), (128, 250), (255, 255)] {
            let p = png.get_pixel(x, y).0;
            let want = Vec3::new(
                srgb8_to_linear(p[0]),
                srgb8_to_linear(p[1]),
                srgb8_to_linear(p[2]),
            );
            assert_eq!(map.texel(*face, x as usize, y as usize), Some(want));
            // Sampling through the table at that pixel's centre returns that pixel.
            let d = face_direction(*face, (x as f32 + 0.5) / 256.0, (y as f32 + 0.5) / 256.0);
            assert!(max_abs(map.sample(d), want) < 1e-4, "{face:?} ({x},{y})");
        }
    }
}

// --- seams -----------------------------------------------------------------------------------

#[test]
fn smooth_map_is_reproduced_everywhere_including_seams_and_corners() {
    // Bilinear interpolation of a smooth function errs by about h²/8·|f''| with h = 2/N the
    // texel pitch on the face plane; here N = 32 and |f''| ≲ 1 on the face planes, so ≈ 5e-4.
    // A sampler that clamps at face edges instead of reading the neighbouring face errs by
    // about |∇f|·h/2 ≈ 0.4·(1/32) ≈ 0.0125 along the seams, 25 times more.
    let map = CubeMap::from_fn(32, smooth).unwrap_or_else(|e| panic!("{e}"));
    let interior: f32 = sphere_points(20_000)
        .into_iter()
        .map(|d| max_abs(map.sample(d), smooth(d)))
        .fold(0.0, f32::max);
    let seams: f32 = seam_points()
        .into_iter()
        .map(|d| max_abs(map.sample(d), smooth(d)))
        .fold(0.0, f32::max);
    eprintln!(
        "smooth map N=32: max error {interior:.2e} over the sphere, {seams:.2e} on seams/corners"
    );
    assert!(interior < 1e-3, "interior error {interior}");
    assert!(seams < 1.5e-3, "seam error {seams}");
}

/// Largest jump between two directions `offset` apart on either side of every cube edge,
/// split into (points more than one texel from a corner, points within one texel).
fn seam_jumps(map: &CubeMap, offset: f32) -> (f32, f32) {
    let n = map.resolution() as f32;
    let (mut edge, mut corner) = (0.0f32, 0.0f32);
    for axis in 0..3 {
        for (sa, sb) in [(1.0f32, 1.0f32), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
            for k in 0..=400 {
                let t = -0.9995 + 1.999 * k as f32 / 400.0;
                let mut p = [0.0f32; 3];
                let mut q = [0.0f32; 3];
                p[axis] = t;
                q[axis] = t;
                p[(axis + 1) % 3] = sa * (1.0 + offset);
                p[(axis + 2) % 3] = sb;
                q[(axis + 1) % 3] = sa;
                q[(axis + 2) % 3] = sb * (1.0 + offset);
                let (p, q) = (Vec3::from_array(p), Vec3::from_array(q));
                assert_ne!(face_coords(p).map(|c| c.0), face_coords(q).map(|c| c.0));
                let jump = max_abs(map.sample(p), map.sample(q));
                if t.abs() < 1.0 - 2.0 / n {
                    edge = edge.max(jump);
                } else {
                    corner = corner.max(jump);
                }
            }
        }
    }
    (edge, corner)
}

#[test]
fn both_sides_of_every_seam_agree() {
    // Directions 1e-5 rad apart straddling an edge. Along the edges the jump is the
    // difference of two bilinear interpolations, second order in the texel pitch: it must
    // fall ~4× when N doubles. A seam that clamps instead of reading the neighbour jumps by
    // |∇f|·h/2 ≈ 0.4/N (0.025 at N = 16) and halves. Within a texel of a cube corner, where
    // three faces meet and no per-face bilinear scheme is continuous, the jump is first order
    // with a small constant (measured ≈ 0.034/N).
    let j16 = seam_jumps(
        &CubeMap::from_fn(16, smooth).unwrap_or_else(|e| panic!("{e}")),
        1e-5,
    );
    let j32 = seam_jumps(
        &CubeMap::from_fn(32, smooth).unwrap_or_else(|e| panic!("{e}")),
        1e-5,
    );
    eprintln!(
        "seam jumps (edges, corners): N=16 {:.2e} {:.2e}, N=32 {:.2e} {:.2e}",
        j16.0, j16.1, j32.0, j32.1
    );
    assert!(j16.0 < 5e-4 && j32.0 < 1.5e-4, "edge jumps {j16:?} {j32:?}");
    assert!(
        j16.0 > 3.0 * j32.0,
        "edge jumps must converge at second order: {j16:?} {j32:?}"
    );
    assert!(
        j16.1 < 0.05 / 16.0 && j32.1 < 0.05 / 32.0,
        "corner jumps {j16:?} {j32:?}"
    );
}

// --- shared reference: faces vs equirect ---------------------------------------------------

#[test]
fn shared_grid_faces_and_equirect_agree() {
    let Some(faces) = shared_grid_faces() else {
        return;
    };
    let Some(eq_path) = common::shared_file("envmaps/grid/equirect.png") else {
        return;
    };
    let cube =
        load_cube_images(faces.each_ref().map(|b| b.as_slice())).unwrap_or_else(|e| panic!("{e}"));
    let eq_bytes = std::fs::read(&eq_path).unwrap_or_else(|e| panic!("{e}"));
    let eq = load_equirect_image(&eq_bytes).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((eq.width(), eq.height()), (2048, 1024));
    let dirs = sphere_points(50_000);
    let a: Vec<Vec3> = dirs.iter().map(|&d| cube.sample(d)).collect();
    let b: Vec<Vec3> = dirs.iter().map(|&d| eq.sample(d)).collect();
    let (psnr, mae) = srgb_psnr_mae(&a, &b);
    // A mirrored lookup (the classic flipped-face bug) must score far worse.
    let m: Vec<Vec3> = dirs
        .iter()
        .map(|&d| cube.sample(Vec3::new(-d.x, d.y, d.z)))
        .collect();
    let (psnr_bad, mae_bad) = srgb_psnr_mae(&m, &b);
    eprintln!(
        "grid faces vs equirect over 50k directions: PSNR {psnr:.2} dB, MAE {mae:.4} (sRGB); mirrored: {psnr_bad:.2} dB, {mae_bad:.4}"
    );
    // The equirect was resampled from the faces, so it is slightly blurred: sharp grid
    // lines cost some PSNR, but the bulk agrees closely.
    assert!(psnr > 30.0, "PSNR {psnr}");
    assert!(mae < 0.01, "MAE {mae}");
    assert!(
        psnr_bad < psnr - 15.0,
        "mirrored lookup scores {psnr_bad} dB"
    );
}

// --- mips and prefiltering -----------------------------------------------------------------

#[test]
fn mip_levels_of_a_constant_map_stay_constant() {
    let c = Vec3::new(0.25, 0.5, 3.0);
    // 50 is not a power of two: levels 50, 25, 12, 6, 3, 1 exercise the odd-size filter.
    let map = CubeMap::from_fn(50, |_| c).unwrap_or_else(|e| panic!("{e}"));
    let sizes: Vec<usize> = (0..map.levels())
        .filter_map(|l| map.level_resolution(l))
        .collect();
    assert_eq!(sizes, vec![50, 25, 12, 6, 3, 1]);
    for level in 0..map.levels() {
        let n = map.level_resolution(level).unwrap_or(0);
        for face in Face::ALL {
            for j in 0..n {
                for i in 0..n {
                    let t = map.level_texel(level, face, i, j).unwrap_or(Vec3::NAN);
                    assert!(
                        max_abs(t, c) <= 3e-6,
                        "level {level} {face:?} ({i},{j}): {t}"
                    );
                }
            }
        }
    }
    for d in sphere_points(2000) {
        for half in [0.0, 1e-3, 0.02, 0.1, 0.5, 1.0, 3.0] {
            let v = map.sample_cone(d, half);
            assert!(max_abs(v, c) <= 3e-6, "{d} at {half}: {v}");
        }
    }
}

#[test]
fn prefiltered_checkerboard_tends_to_its_mean() {
    // 64² faces, 4×4-texel checker cells of 0 and 1: mean 0.5 on every face.
    let map = CubeMap::from_faces(faces_of(64, |_, i, j| {
        Vec3::splat(((i / 4 + j / 4) % 2) as f32)
    }))
    .unwrap_or_else(|e| panic!("{e}"));
    let dirs = sphere_points(5000);
    let deviation = |half: f32| -> f32 {
        dirs.iter()
            .map(|&d| (map.sample_cone(d, half).x - 0.5).abs())
            .fold(0.0, f32::max)
    };
    let halves = [0.0f32, 0.01, 0.03, 0.06, 0.12, 0.25, 0.5, 1.0];
    let devs: Vec<f32> = halves.iter().map(|&h| deviation(h)).collect();
    eprintln!("checkerboard max |value − mean| by cone half-angle {halves:?}: {devs:?}");
    assert!(
        devs[0] > 0.49,
        "a point look-up sees the cells: {}",
        devs[0]
    );
    for w in devs.windows(2) {
        assert!(
            w[1] <= w[0] + 1e-3,
            "deviation grew with the cone: {devs:?}"
        );
    }
    // A cone of 0.12 rad covers ≥ 4 texels (one cell) anywhere on a 64² face.
    assert!(devs[4] < 0.2, "{devs:?}");
    assert!(devs[6] < 1e-3, "{devs:?}");
    // The mean of the map is kept at every level.
    let mean = |level: usize| -> f32 {
        let n = map.level_resolution(level).unwrap_or(0);
        let mut s = 0.0;
        for face in Face::ALL {
            for j in 0..n {
                for i in 0..n {
                    s += map.level_texel(level, face, i, j).unwrap_or(Vec3::NAN).x;
                }
            }
        }
        s / (6 * n * n) as f32
    };
    for level in 0..map.levels() {
        assert!(
            (mean(level) - 0.5).abs() < 1e-5,
            "level {level}: {}",
            mean(level)
        );
    }
}

#[test]
fn cone_lookup_does_not_alias_a_minified_map() {
    // A 1-texel checker seen through a footprint of ~8 texels: point sampling returns 0 or 1
    // (aliasing), the prefiltered look-up the mean.
    let n = 128;
    let map = CubeMap::from_faces(faces_of(n, |_, i, j| Vec3::splat(((i + j) % 2) as f32)))
        .unwrap_or_else(|e| panic!("{e}"));
    let half = 8.0 / n as f32; // ≥ 8 texels across anywhere on the face
    let mut worst = 0.0f32;
    for d in sphere_points(5000) {
        worst = worst.max((map.sample_cone(d, half).x - 0.5).abs());
    }
    assert!(worst < 1e-4, "prefiltered deviation {worst}");
}

#[test]
fn fig4_resolutions_converge_to_the_original() {
    // The paper's Fig. 4 compares maps of 50, 100, 200 and 400 texels per side; against a
    // 256² grid, the error of each resampled map falls as its resolution rises.
    let original = CubeMap::grid(256).unwrap_or_else(|e| panic!("{e}"));
    let dirs = sphere_points(20_000);
    let reference: Vec<Vec3> = dirs.iter().map(|&d| original.sample(d)).collect();
    let mut results = Vec::new();
    for r in FIG4_RESOLUTIONS {
        let m = original.resampled(r).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.resolution(), r);
        let got: Vec<Vec3> = dirs.iter().map(|&d| m.sample(d)).collect();
        results.push((r, srgb_psnr_mae(&got, &reference)));
    }
    eprintln!("grid(256) resampled, (resolution, (PSNR dB, MAE)): {results:?}");
    for w in results.windows(2) {
        assert!(
            w[1].1.0 > w[0].1.0 + 1.0,
            "PSNR must rise with resolution: {results:?}"
        );
    }
    assert!(results[3].1.0 > 35.0, "{results:?}");
    // Resampling keeps the mean colour (area averaging).
    let mean = |m: &CubeMap| m.texels().iter().copied().sum::<Vec3>() / (m.texels().len() as f32);
    let small = original.resampled(50).unwrap_or_else(|e| panic!("{e}"));
    assert!(max_abs(mean(&small), mean(&original)) < 2e-3);
}

// --- pre-inversion (Sec. 6) ----------------------------------------------------------------

const AXES: [Vec3; 6] = [
    Vec3::X,
    Vec3::NEG_X,
    Vec3::Y,
    Vec3::NEG_Y,
    Vec3::Z,
    Vec3::NEG_Z,
];

#[test]
fn inversion_about_axis_planes_is_an_exact_texel_permutation() {
    let map = CubeMap::grid(24).unwrap_or_else(|e| panic!("{e}"));
    for u in AXES {
        let inv = map.inverted(u).unwrap_or_else(|e| panic!("{e}"));
        let axis = u.abs().max_position();
        for level in 0..map.levels() {
            let n = map.level_resolution(level).unwrap_or(0);
            for face in Face::ALL {
                for j in 0..n {
                    for i in 0..n {
                        let c = |k: usize| (k as f32 + 0.5) / n as f32;
                        let mut d = face_direction(face, c(i), c(j));
                        d[axis] = -d[axis];
                        let (g, s, t) = face_coords(d).unwrap_or_else(|| panic!("{d}"));
                        let src = map.level_texel(
                            level,
                            g,
                            (s * n as f32) as usize,
                            (t * n as f32) as usize,
                        );
                        assert_eq!(
                            inv.level_texel(level, face, i, j),
                            src,
                            "u {u} level {level}"
                        );
                    }
                }
            }
        }
        // Twice is the identity, bit for bit.
        let back = inv.inverted(u).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.texels(), map.texels());
        // E'(M_u d) == E(d), up to the rounding of bilinear weights.
        for d in sphere_points(3000) {
            let md = mirror(d, u);
            assert!(
                max_abs(inv.sample(md), map.sample(d)) < 1e-4,
                "u {u}, d {d}"
            );
            assert!(max_abs(inv.sample_cone(md, 0.05), map.sample_cone(d, 0.05)) < 1e-4);
        }
    }
}

#[test]
fn inversion_about_the_horizontal_plane_swaps_up_and_down_and_flips_every_face() {
    // The paper's example (Sec. 6): up and down faces swap, all six faces flip vertically.
    let n = 16;
    let map = CubeMap::grid(n).unwrap_or_else(|e| panic!("{e}"));
    let inv = map.inverted(Vec3::Y).unwrap_or_else(|e| panic!("{e}"));
    let source = |f: Face| match f {
        Face::Py => Face::Ny,
        Face::Ny => Face::Py,
        other => other,
    };
    for face in Face::ALL {
        for j in 0..n {
            for i in 0..n {
                assert_eq!(inv.texel(face, i, j), map.texel(source(face), i, n - 1 - j));
            }
        }
    }
}

#[test]
fn inversion_about_a_generic_plane_holds_within_interpolation_error() {
    let u = Vec3::new(0.3, -0.5, 0.8).normalize();
    let map = CubeMap::from_fn(64, smooth).unwrap_or_else(|e| panic!("{e}"));
    let inv = map.inverted(u).unwrap_or_else(|e| panic!("{e}"));
    let mut worst = 0.0f32;
    let mut worst_exact = 0.0f32;
    for d in sphere_points(20_000) {
        let md = mirror(d, u);
        worst = worst.max(max_abs(inv.sample(md), map.sample(d)));
        // Against the function itself: E'(d) = f(M_u d).
        worst_exact = worst_exact.max(max_abs(inv.sample(d), smooth(mirror(d, u))));
    }
    // Two bilinear interpolations at N = 64, each ≈ h²/8·|f''| ≈ 1e-4 (h = 2/64).
    eprintln!(
        "generic inversion: |E'(Md) − E(d)| ≤ {worst:.2e}, |E'(d) − f(Md)| ≤ {worst_exact:.2e}"
    );
    assert!(worst < 5e-4, "{worst}");
    assert!(worst_exact < 5e-4, "{worst_exact}");

    // On the sharp grid, resampling blurs edges by about a texel. Yardstick: the same map
    // looked up through a rotation of half a texel (1/N rad), which moves every edge by
    // half a texel without any resampling; the inversion must do better than that.
    let n = 128;
    let grid = CubeMap::grid(n).unwrap_or_else(|e| panic!("{e}"));
    let ginv = grid.inverted(u).unwrap_or_else(|e| panic!("{e}"));
    let dirs = sphere_points(20_000);
    let a: Vec<Vec3> = dirs.iter().map(|&d| ginv.sample(mirror(d, u))).collect();
    let b: Vec<Vec3> = dirs.iter().map(|&d| grid.sample(d)).collect();
    let rot = glam::Quat::from_axis_angle(Vec3::new(1.0, 2.0, 3.0).normalize(), 1.0 / n as f32);
    let r: Vec<Vec3> = dirs.iter().map(|&d| grid.sample(rot * d)).collect();
    let (psnr, mae) = srgb_psnr_mae(&a, &b);
    let (psnr_rot, mae_rot) = srgb_psnr_mae(&r, &b);
    eprintln!(
        "generic inversion of grid(128): PSNR {psnr:.2} dB, MAE {mae:.4}; half-texel rotation: {psnr_rot:.2} dB, {mae_rot:.4}"
    );
    assert!(mae < mae_rot && psnr > psnr_rot, "PSNR {psnr}, MAE {mae}");
}

#[test]
fn equirect_inversion_is_exact_for_axes_and_close_otherwise() {
    let e = Equirect::from_fn(96, 49, smooth).unwrap_or_else(|e| panic!("{e}"));
    for u in AXES {
        let inv = e.inverted(u).unwrap_or_else(|e| panic!("{e}"));
        for d in sphere_points(3000) {
            assert!(
                max_abs(inv.sample(mirror(d, u)), e.sample(d)) < 1e-4,
                "u {u}, d {d}"
            );
        }
    }
    let u = Vec3::new(-0.6, 0.2, 0.7).normalize();
    let inv = e.inverted(u).unwrap_or_else(|e| panic!("{e}"));
    let worst = sphere_points(5000)
        .into_iter()
        .map(|d| max_abs(inv.sample(mirror(d, u)), e.sample(d)))
        .fold(0.0, f32::max);
    eprintln!("generic equirect inversion 96×49: max error {worst:.2e}");
    assert!(worst < 5e-3, "{worst}");
}

#[test]
fn environment_dispatches_and_inverts_both_kinds() {
    let cube = Environment::Cube(CubeMap::from_fn(64, smooth).unwrap_or_else(|e| panic!("{e}")));
    let eq = Environment::Equirect(
        Equirect::from_fn(256, 129, smooth).unwrap_or_else(|e| panic!("{e}")),
    );
    let u = Vec3::new(0.0, 0.0, 1.0);
    let (ci, ei) = (
        cube.inverted(u).unwrap_or_else(|e| panic!("{e}")),
        eq.inverted(u).unwrap_or_else(|e| panic!("{e}")),
    );
    for d in sphere_points(5000) {
        let f = smooth(d);
        assert!(max_abs(cube.sample(d), f) < 1e-3);
        assert!(max_abs(eq.sample(d), f) < 1e-3, "{d}");
        assert!(max_abs(ci.sample(d), smooth(mirror(d, u))) < 1e-3);
        assert!(max_abs(ei.sample(d), smooth(mirror(d, u))) < 1e-3);
        // A smooth map barely changes under prefiltering: the cone mean differs from the
        // centre value by ~θ²|∇²f|/4, plus the coarse level's interpolation error
        // (measured: ≤ 1.2e-4 at 0.01 rad and ≤ 0.012 at 0.1 rad on the cube).
        for (half, tol) in [(0.01, 2e-3), (0.1, 0.025)] {
            assert!(max_abs(cube.sample_cone(d, half), f) < tol, "{d} {half}");
            assert!(max_abs(eq.sample_cone(d, half), f) < tol, "{d} {half}");
        }
    }
    assert!(matches!(
        cube.inverted(Vec3::ZERO),
        Err(Error::InvalidParameter { name: "normal", .. })
    ));
    assert!(matches!(
        eq.inverted(Vec3::new(f32::NAN, 1.0, 0.0)),
        Err(Error::InvalidParameter { name: "normal", .. })
    ));
}

#[test]
fn equirect_follows_the_reference_convention() {
    // u = atan2(x, −z)/2π, v = acos(y)/π.
    let cases = [
        (Vec3::NEG_Z, 0.0, 0.5),
        (Vec3::X, 0.25, 0.5),
        (Vec3::Z, 0.5, 0.5),
        (Vec3::NEG_X, 0.75, 0.5),
        // atan2(1, 1)/2π, acos(1/√3)/π
        (Vec3::new(1.0, 1.0, -1.0), 0.125, 0.304_086_72),
    ];
    for (d, u, v) in cases {
        let (gu, gv) = Equirect::coords(d).unwrap_or_else(|| panic!("{d}"));
        assert!(
            (gu - u).abs() < 1e-6 && (gv - v).abs() < 1e-6,
            "{d}: ({gu}, {gv}), want ({u}, {v})"
        );
    }
    // At the poles only v is defined.
    assert_eq!(Equirect::coords(Vec3::Y).map(|c| c.1), Some(0.0));
    assert_eq!(Equirect::coords(Vec3::NEG_Y).map(|c| c.1), Some(1.0));
    // Column i holds u = (i + 0.5)/W, row j holds v = j/(H − 1): a map whose texels hold
    // their own indices returns them at those directions.
    let (w, h) = (16usize, 9usize);
    let img = LinearImage::from_fn(w, h, |i, j| Vec3::new(i as f32, j as f32, 0.0))
        .unwrap_or_else(|e| panic!("{e}"));
    let e = Equirect::new(img).unwrap_or_else(|e| panic!("{e}"));
    for j in 1..h - 1 {
        for i in 0..w {
            let d = Equirect::direction((i as f32 + 0.5) / w as f32, j as f32 / (h - 1) as f32);
            let v = e.sample(d);
            assert!(
                max_abs(v, Vec3::new(i as f32, j as f32, 0.0)) < 1e-3,
                "({i},{j}): {v}"
            );
        }
    }
    // Wrapping: halfway between the last and first columns.
    let v = e.sample(Equirect::direction(0.0, 0.5));
    assert!((v.x - 7.5).abs() < 1e-3, "wrap: {v}");
}

// --- colour --------------------------------------------------------------------------------

#[test]
fn srgb_curve_reference_values() {
    // Values of the IEC 61966-2-1 piecewise curve, computed independently in f64.
    let decode = [
        (0.5, 0.214_041_140_482_232_55),
        (128.0 / 255.0, 0.215_860_500_113_899_26),
        (0.040_45, 0.003_130_804_953_560_371_3),
    ];
    for (c, l) in decode {
        assert!((srgb_to_linear_f64(c) - l).abs() < 1e-15, "decode({c})");
    }
    assert!((linear_to_srgb_f64(0.18) - 0.461_356_129_500_441_64).abs() < 1e-15);
    assert!((linear_to_srgb_f64(1.0) - 1.0).abs() < 1e-15);
    assert_eq!(linear_to_srgb_f64(0.0), 0.0);
}

#[test]
fn fast_srgb8_encoder_is_correctly_rounded() {
    // Dense sweep of [0, 1.05] plus a log sweep of the dark end: the fast encoder equals the
    // exact f64 curve rounded to the nearest code, so its error against the unquantised
    // exact value is at most 0.5 code values.
    let mut max_err = 0.0f64;
    let mut check = |x: f32| {
        let fast = linear_to_srgb8(x);
        assert_eq!(fast, linear_to_srgb8_exact(x), "at {x:e}");
        let exact = 255.0 * linear_to_srgb_f64(f64::from(x).clamp(0.0, 1.0));
        max_err = max_err.max((f64::from(fast) - exact).abs());
    };
    for i in 0..=2_100_000u32 {
        check(i as f32 / 2_000_000.0);
    }
    for i in 0..=100_000u32 {
        check(10f32.powf(-8.0 + 8.0 * i as f32 / 100_000.0));
    }
    eprintln!("fast sRGB encoder: max error {max_err:.6} code values");
    assert!(max_err <= 0.5 + 1e-9, "{max_err}");
}

// --- loading and validation ----------------------------------------------------------------

#[test]
fn png_faces_decode_with_the_exact_srgb_curve() {
    let faces: Vec<Vec<u8>> = (0..6u32)
        .map(|f| rgb8_png(4, 4, move |x, y| [(x * 60 + f) as u8, (y * 70) as u8, 200]))
        .collect();
    let map = load_cube_images(std::array::from_fn(|i| faces[i].as_slice()))
        .unwrap_or_else(|e| panic!("{e}"));
    for face in Face::ALL {
        for (x, y) in [(0usize, 0usize), (3, 1), (2, 3)] {
            let code = [(x * 60 + face.index()) as u8, (y * 70) as u8, 200];
            let want = Vec3::new(
                srgb_to_linear_f64(f64::from(code[0]) / 255.0) as f32,
                srgb_to_linear_f64(f64::from(code[1]) / 255.0) as f32,
                srgb_to_linear_f64(f64::from(code[2]) / 255.0) as f32,
            );
            assert_eq!(map.texel(face, x, y), Some(want));
        }
    }
    // 16-bit and grey PNGs.
    let img16 = image::DynamicImage::ImageRgb16(image::ImageBuffer::from_fn(2, 2, |x, _| {
        image::Rgb([if x == 0 { 0u16 } else { 32768 }, 65535, 1000])
    }));
    let grey =
        image::DynamicImage::ImageLuma8(image::GrayImage::from_fn(2, 2, |_, _| image::Luma([128])));
    let (b16, bgrey) = (png_bytes(img16), png_bytes(grey));
    let map = load_cube_images([&b16, &b16, &bgrey, &bgrey, &b16, &b16].map(|b| b.as_slice()))
        .unwrap_or_else(|e| panic!("{e}"));
    let t = map.texel(Face::Px, 1, 0).unwrap_or(Vec3::NAN);
    let want = srgb_to_linear_f64(32768.0 / 65535.0) as f32;
    assert!((t.x - want).abs() < 1e-6 && (t.y - 1.0).abs() < 1e-6, "{t}");
    assert_eq!(
        map.texel(Face::Py, 0, 0),
        Some(Vec3::splat(srgb8_to_linear(128)))
    );
}

#[test]
fn jpeg_and_hdr_faces_load() {
    // JPEG: a flat colour survives compression within a couple of codes.
    let mut jpeg = Vec::new();
    image::DynamicImage::ImageRgb8(image::RgbImage::from_fn(16, 16, |_, _| {
        image::Rgb([180, 90, 30])
    }))
    .write_to(&mut Cursor::new(&mut jpeg), image::ImageFormat::Jpeg)
    .unwrap_or_else(|e| panic!("{e}"));
    // HDR: linear values above 1 are kept (RGBE keeps ~8 bits of mantissa: ≤ 1% error).
    let hdr_px = [image::Rgb([4.0f32, 0.5, 0.25]); 16 * 16];
    let mut hdr = Vec::new();
    image::codecs::hdr::HdrEncoder::new(&mut hdr)
        .encode(&hdr_px, 16, 16)
        .unwrap_or_else(|e| panic!("{e}"));
    // The `#?RGBE` spelling of the header is accepted too.
    assert!(hdr.starts_with(b"#?RADIANCE"));
    let rgbe = [b"#?RGBE".as_slice(), &hdr[b"#?RADIANCE".len()..]].concat();
    let map = load_cube_images([&jpeg, &hdr, &rgbe, &jpeg, &hdr, &jpeg].map(|b| b.as_slice()))
        .unwrap_or_else(|e| panic!("{e}"));
    let j = map.texel(Face::Px, 8, 8).unwrap_or(Vec3::NAN);
    let code = |v: f32| f32::from(linear_to_srgb8(v));
    assert!(
        (code(j.x) - 180.0).abs() <= 2.0
            && (code(j.y) - 90.0).abs() <= 2.0
            && (code(j.z) - 30.0).abs() <= 2.0,
        "{j}"
    );
    for face in [Face::Nx, Face::Py, Face::Pz] {
        let h = map.texel(face, 3, 5).unwrap_or(Vec3::NAN);
        // RGBE shares one exponent: each channel is exact to 1/256 of the largest one.
        let want = Vec3::new(4.0, 0.5, 0.25);
        assert!(
            (h - want).abs().max_element() <= 4.0 / 256.0,
            "{face:?}: {h}"
        );
    }
    // An equirect from HDR bytes.
    let e = load_equirect_image(&hdr).unwrap_or_else(|e| panic!("{e}"));
    assert!((e.sample(Vec3::new(0.3, 0.2, -1.0)).x - 4.0).abs() < 0.04);
}

/// OpenEXR light probes: full-float faces keep their linear values exactly (above 1
/// included), half-float ones to half precision (11 significant bits); alpha is dropped;
/// an equirect loads from EXR bytes too; truncated or corrupted EXR bytes are typed
/// errors naming the face, never a panic.
#[test]
fn exr_faces_and_equirects_load() {
    let texel = |x: u32, y: u32| [12.5 + x as f32, 0.5 + 0.25 * y as f32, 0.003];
    let mut full = Vec::new();
    image::DynamicImage::ImageRgba32F(image::Rgba32FImage::from_fn(16, 16, |x, y| {
        let [r, g, b] = texel(x, y);
        image::Rgba([r, g, b, 0.25])
    }))
    .write_to(&mut Cursor::new(&mut full), image::ImageFormat::OpenExr)
    .unwrap_or_else(|e| panic!("{e}"));
    assert!(full.starts_with(&[0x76, 0x2F, 0x31, 0x01]));
    // Half floats, as most light probes are stored, written by the exr crate itself.
    let path = std::env::temp_dir().join(format!("lensfit-half-{}.exr", std::process::id()));
    exr::prelude::write_rgb_file(&path, 16, 16, |x, y| {
        texel(x as u32, y as u32)
            .map(exr::prelude::f16::from_f32)
            .into()
    })
    .unwrap_or_else(|e| panic!("{e}"));
    let half = std::fs::read(&path).unwrap_or_else(|e| panic!("{e}"));
    let _ = std::fs::remove_file(&path);
    let map = load_cube_images([&full, &half, &full, &half, &full, &half].map(|b| b.as_slice()))
        .unwrap_or_else(|e| panic!("{e}"));
    for (face, exact) in [(Face::Px, true), (Face::Nx, false), (Face::Pz, true)] {
        for (x, y) in [(0, 0), (3, 5), (15, 15)] {
            let got = map.texel(face, x, y).unwrap_or(Vec3::NAN);
            let want = Vec3::from_array(texel(x as u32, y as u32));
            if exact {
                assert_eq!(got, want, "{face:?} ({x}, {y})");
            } else {
                // f16 keeps 11 significant bits: a relative error of at most 2⁻¹¹.
                let err = ((got - want) / want).abs().max_element();
                assert!(err <= 1.0 / 2048.0, "{face:?} ({x}, {y}): {got} vs {want}");
            }
        }
    }
    let e = load_equirect_image(&half).unwrap_or_else(|e| panic!("{e}"));
    assert!(e.sample(Vec3::new(0.3, 0.2, -1.0)).x > 12.0);
    // Damaged files: cut short at every length past the magic number, and with their
    // bytes overwritten one stretch at a time.
    let ok = rgb8_png(16, 16, |_, _| [10, 20, 30]);
    let face_error = |bad: &[u8]| {
        let mut faces = [ok.as_slice(); 6];
        faces[4] = bad;
        load_cube_images(faces).err()
    };
    for cut in (4..half.len()).step_by(7) {
        let e = face_error(&half[..cut]);
        assert!(
            matches!(&e, Some(err @ (Error::Image { .. } | Error::UnsupportedFormat(_))) if err.to_string().contains("face pz")),
            "cut at {cut}: {e:?}"
        );
    }
    for start in (4..full.len()).step_by(11) {
        let mut bad = full.clone();
        for b in bad.iter_mut().skip(start).take(8) {
            *b ^= 0xA5;
        }
        // A stretch inside the pixel data may still decode (to other values); whatever
        // does not must be a typed error.
        if let Some(e) = face_error(&bad) {
            assert!(
                matches!(
                    e,
                    Error::Image { .. } | Error::UnsupportedFormat(_) | Error::TooLarge { .. }
                ),
                "overwritten at {start}: {e:?}"
            );
        }
    }
}

#[test]
fn bad_bytes_and_bad_shapes_are_typed_errors() {
    let ok = rgb8_png(8, 8, |_, _| [10, 20, 30]);
    let with = |i: usize, bad: &[u8]| -> Result<CubeMap, Error> {
        let mut faces = [ok.as_slice(); 6];
        faces[i] = bad;
        load_cube_images(faces)
    };
    let names = |e: &Error, face: &str| e.to_string().contains(face);

    // Garbage with no known signature.
    let e = with(2, b"\x00\x01garbage bytes").err();
    assert!(
        matches!(e, Some(Error::UnsupportedFormat(ref m)) if m.contains("face py")),
        "{e:?}"
    );
    // A PNG signature followed by garbage, and a truncated PNG.
    let mut fake = b"\x89PNG\r\n\x1a\n".to_vec();
    fake.extend_from_slice(&[0xAB; 64]);
    let e = with(1, &fake).err();
    assert!(
        matches!(&e, Some(err @ Error::Image { .. }) if names(err, "face nx")),
        "{e:?}"
    );
    let e = with(5, &ok[..ok.len() / 2]).err();
    assert!(
        matches!(&e, Some(err @ Error::Image { .. }) if names(err, "face nz")),
        "{e:?}"
    );
    // Empty bytes.
    assert!(matches!(with(0, b"").err(), Some(Error::Image { .. })));
    // A Radiance header claiming zero size.
    let zero = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 0 +X 0\n";
    assert!(
        matches!(with(3, zero).err(), Some(Error::Image { .. })),
        "{:?}",
        with(3, zero).err()
    );
    // Non-square and mismatched faces name the face.
    let wide = rgb8_png(8, 4, |_, _| [0, 0, 0]);
    let e = with(1, &wide).err();
    assert!(
        matches!(&e, Some(err @ Error::Image { message, .. }) if names(err, "face nx") && message.contains("square")),
        "{e:?}"
    );
    let small = rgb8_png(4, 4, |_, _| [0, 0, 0]);
    let e = with(4, &small).err();
    assert!(
        matches!(&e, Some(err @ Error::Image { message, .. }) if names(err, "face pz") && message.contains("same size")),
        "{e:?}"
    );
    // Above a configured limit, before decoding.
    let limits = Limits {
        max_face_size: 4,
        ..Limits::default()
    };
    let e = load_cube_images_with([ok.as_slice(); 6], &limits).err();
    assert!(
        matches!(
            e,
            Some(Error::TooLarge {
                got: 8,
                limit: 4,
                ..
            })
        ),
        "{e:?}"
    );
    // An equirect needs two rows; a too-wide one is refused.
    let one_row = rgb8_png(8, 1, |_, _| [0, 0, 0]);
    assert!(matches!(
        load_equirect_image(&one_row),
        Err(Error::Image { .. })
    ));
    let limits = Limits {
        max_equirect_width: 4,
        ..Limits::default()
    };
    assert!(matches!(
        lensfit::envmap::load_equirect_image_with(&ok, &limits),
        Err(Error::TooLarge { .. })
    ));
    assert!(matches!(
        load_equirect_image(b"garbage"),
        Err(Error::UnsupportedFormat(_))
    ));

    // In-memory constructors.
    assert!(matches!(
        LinearImage::new(2, 2, vec![0.0; 11]),
        Err(Error::InvalidParameter { .. })
    ));
    assert!(matches!(
        LinearImage::new(0, 2, vec![]),
        Err(Error::Image { .. })
    ));
    assert!(matches!(
        CubeMap::from_fn(0, |d| d),
        Err(Error::InvalidParameter {
            name: "resolution",
            ..
        })
    ));
    assert!(matches!(
        CubeMap::grid(100_000),
        Err(Error::InvalidParameter { .. })
    ));
    assert!(matches!(
        CubeMap::grid(8).and_then(|g| g.resampled(0)),
        Err(Error::InvalidParameter { .. })
    ));
    let mut faces = faces_of(4, |_, _, _| Vec3::ONE);
    faces[3] = LinearImage::from_fn(4, 5, |_, _| Vec3::ONE).unwrap_or_else(|e| panic!("{e}"));
    assert!(matches!(
        CubeMap::from_faces(faces),
        Err(Error::Image { .. })
    ));
    assert!(matches!(
        Equirect::from_fn(8, 1, |d| d),
        Err(Error::Image { .. })
    ));
    // Every error here is a client error, never an internal one.
    assert_eq!(
        Error::Image {
            what: "x".into(),
            message: "y".into()
        }
        .class(),
        lensfit::ErrorClass::Malformed
    );
}

#[test]
fn non_finite_texels_never_reach_a_lookup() {
    let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -5.0];
    let faces = Face::ALL.map(|f| {
        let rgb: Vec<f32> = (0..4 * 4 * 3)
            .map(|k| {
                if k % 5 == 0 {
                    bad[(k / 5 + f.index()) % 4]
                } else {
                    0.5
                }
            })
            .collect();
        FaceImage::new(4, 4, rgb).unwrap_or_else(|e| panic!("{e}"))
    });
    let map = CubeMap::from_faces(faces).unwrap_or_else(|e| panic!("{e}"));
    for d in sphere_points(2000) {
        for half in [0.0, 0.05, 0.5, 2.0] {
            assert!(map.sample_cone(d, half).is_finite(), "{d} {half}");
        }
    }
    let e =
        Equirect::new(LinearImage::new(2, 2, vec![f32::NAN; 12]).unwrap_or_else(|e| panic!("{e}")))
            .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(e.sample(Vec3::X), Vec3::ZERO);
}

// --- properties ----------------------------------------------------------------------------

fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => -10.0f32..10.0,
        1 => Just(0.0f32),
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => Just(1e-38f32),
        1 => Just(3e38f32),
    ]
}

proptest! {
    #[test]
    fn face_coords_round_trip(x in -1.0f32..1.0, y in -1.0f32..1.0, z in -1.0f32..1.0) {
        let d = Vec3::new(x, y, z);
        prop_assume!(d.length() > 1e-3);
        let (f, s, t) = face_coords(d).unwrap_or_else(|| panic!("{d}"));
        prop_assert!((0.0..=1.0).contains(&s) && (0.0..=1.0).contains(&t));
        let back = face_direction(f, s, t);
        prop_assert!(back.normalize().dot(d.normalize()) > 1.0 - 1e-6);
        // The major component of the face point is exactly ±1 on the face's axis.
        prop_assert_eq!(back[f.axis()], if f.is_positive() { 1.0 } else { -1.0 });
    }

    #[test]
    fn lookups_are_finite_for_any_direction(x in any_f32(), y in any_f32(), z in any_f32(), h in any_f32()) {
        thread_local! {
            static MAPS: (CubeMap, Equirect) = (
                CubeMap::grid(8).unwrap_or_else(|e| panic!("{e}")),
                Equirect::from_fn(16, 9, |d| d.abs()).unwrap_or_else(|e| panic!("{e}")),
            );
        }
        let d = Vec3::new(x, y, z);
        MAPS.with(|(c, e)| {
            assert!(c.sample(d).is_finite(), "cube {d}");
            assert!(c.sample_cone(d, h).is_finite(), "cube cone {d} {h}");
            assert!(e.sample(d).is_finite(), "equirect {d}");
            assert!(e.sample_cone(d, h).is_finite(), "equirect cone {d} {h}");
        });
    }

    #[test]
    fn axis_inversion_identity(x in -1.0f32..1.0, y in -1.0f32..1.0, z in -1.0f32..1.0, k in 0usize..6) {
        thread_local! {
            static GRID: (CubeMap, Vec<CubeMap>) = {
                let g = CubeMap::grid(20).unwrap_or_else(|e| panic!("{e}"));
                let inv = AXES.iter().map(|&u| g.inverted(u).unwrap_or_else(|e| panic!("{e}"))).collect();
                (g, inv)
            };
        }
        let d = Vec3::new(x, y, z);
        prop_assume!(d.length() > 1e-3);
        GRID.with(|(g, inv)| {
            let u = AXES[k];
            let err = max_abs(inv[k].sample(mirror(d, u)), g.sample(d));
            assert!(err < 1e-4, "u {u} d {d}: {err}");
        });
    }
}

#[test]
fn equirect_resamples_onto_a_cube() {
    let e = Equirect::from_fn(256, 129, smooth).unwrap_or_else(|e| panic!("{e}"));
    let cube = e.to_cube(48).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(cube.resolution(), 48);
    let worst = sphere_points(5000)
        .into_iter()
        .map(|d| max_abs(cube.sample(d), smooth(d)))
        .fold(0.0, f32::max);
    // Bilinear on both maps plus the texel box average: ≈ 1e-3 at N = 48.
    eprintln!("equirect 256×129 → cube 48: max error {worst:.2e}");
    assert!(worst < 2e-3, "{worst}");
    assert!(matches!(e.to_cube(0), Err(Error::InvalidParameter { .. })));
    // Environment::prepare builds the prefiltered cube ahead of the first cone look-up.
    let env = Environment::Equirect(e);
    env.prepare();
    assert!(max_abs(env.sample_cone(Vec3::Z, 0.05), smooth(Vec3::Z)) < 5e-3);
}
