//! The single-lens fitter against analytic lenses: generated, moved, scaled and noised,
//! they must fit back to the prescription they were made from.
//!
//! Tolerances (from the specification of `lensfit fit`), with `a` the aperture:
//! noise-free `|Δρ|·a ≤ 1e-3`, thickness and vertex positions within `1e-3·a`, axis
//! within 1e-3 rad; with vertex noise of `2e-4·a` (Gaussian, per coordinate), all of
//! these within 3e-2 (relative to `a` for lengths, radians for the axis).

use lensfit::Error;
use lensfit::fit::{FitConfig, LensFit, fit_faces, fit_lens};
use lensfit::math::{Mat3, Vec3};
use lensfit::mesh::Mesh;
use lensfit::mesh::r#gen::{self, LensSpec};
use nalgebra::{Quaternion, UnitQuaternion};
use proptest::prelude::*;

/// splitmix64: a seeded, platform-independent source of test randomness.
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (a, b) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
    fn rotation(&mut self) -> Mat3 {
        let q = Quaternion::new(self.normal(), self.normal(), self.normal(), self.normal());
        UnitQuaternion::from_quaternion(q)
            .to_rotation_matrix()
            .into_inner()
    }
}

/// The analytic lenses every check runs on (aperture 1 before scaling).
const KINDS: [(&str, LensSpec); 7] = [
    (
        "biconvex",
        LensSpec {
            rho1: 0.5,
            rho2: -0.4,
            thickness: 0.7,
            aperture: 1.0,
        },
    ),
    (
        "plano-convex",
        LensSpec {
            rho1: 0.6,
            rho2: 0.0,
            thickness: 0.5,
            aperture: 1.0,
        },
    ),
    (
        "meniscus",
        LensSpec {
            rho1: 0.8,
            rho2: 0.3,
            thickness: 0.4,
            aperture: 1.0,
        },
    ),
    (
        "biconcave",
        LensSpec {
            rho1: -0.5,
            rho2: 0.6,
            thickness: 0.25,
            aperture: 1.0,
        },
    ),
    (
        "flat window",
        LensSpec {
            rho1: 0.0,
            rho2: 0.0,
            thickness: 0.2,
            aperture: 1.0,
        },
    ),
    (
        "ball",
        LensSpec {
            rho1: 1.0,
            rho2: -1.0,
            thickness: 2.0,
            aperture: 1.0,
        },
    ),
    (
        "rod",
        LensSpec {
            rho1: 0.3,
            rho2: -0.3,
            thickness: 3.5,
            aperture: 1.0,
        },
    ),
];

/// A placement of a generated lens in the world: `p ↦ offset + scale·R·(p + noise)`.
struct Placement {
    rot: Mat3,
    scale: f64,
    offset: Vec3,
    /// Standard deviation of the per-coordinate vertex noise, in units of the aperture.
    noise: f64,
}

fn place(spec: &LensSpec, at: &Placement, rng: &mut Rng) -> Mesh {
    let m = r#gen::lens(spec, 16, 32).unwrap();
    let positions = m
        .positions()
        .iter()
        .map(|p| {
            let n =
                Vec3::new(rng.normal(), rng.normal(), rng.normal()) * (at.noise * spec.aperture);
            at.offset + at.rot * (p + n) * at.scale
        })
        .collect();
    Mesh::new(positions, m.triangles().to_vec()).unwrap()
}

/// Compares a fit with the prescription it was made from, within `tol` (see the module
/// docs). Returns a description of the first violation.
fn check(
    name: &str,
    spec: &LensSpec,
    at: &Placement,
    fit: &LensFit,
    tol: f64,
) -> Result<(), String> {
    let l = &fit.lens;
    let s = at.scale;
    let a = spec.aperture * s;
    let true_axis = at.rot * Vec3::z();
    let dot = l.axis().dot(&true_axis);
    // The fitted axis may point either way along the true one; surfaces swap with it.
    let (rho1, rho2, v1, v2) = if dot > 0.0 {
        (spec.rho1, spec.rho2, -0.5, 0.5)
    } else {
        (-spec.rho2, -spec.rho1, 0.5, -0.5)
    };
    let world_vertex = |k: f64| at.offset + at.rot * Vec3::new(0.0, 0.0, k * spec.thickness) * s;
    let axis_err = l.axis().cross(&true_axis).norm().asin();
    let mut errors = vec![
        ("|Δρ1|·a", (l.rho1 - rho1 / s).abs() * a),
        ("|Δρ2|·a", (l.rho2 - rho2 / s).abs() * a),
        (
            "|Δthickness|/a",
            (l.thickness - spec.thickness * s).abs() / a,
        ),
        ("|Δaperture|/a", (l.aperture - a).abs() / a),
        ("|Δvertex1|/a", (l.vertex1() - world_vertex(v1)).norm() / a),
        ("|Δvertex2|/a", (l.vertex2() - world_vertex(v2)).norm() / a),
    ];
    // A ball lens is a sphere: every axis through its centre is right, so the axis is
    // not compared (the vertices, compared along the fitted axis, still are).
    if name == "ball" {
        let c = at.offset;
        errors[4] = (
            "|Δvertex1|/a",
            (l.vertex1() - (c - l.axis() * a)).norm() / a,
        );
        errors[5] = (
            "|Δvertex2|/a",
            (l.vertex2() - (c + l.axis() * a)).norm() / a,
        );
        errors[0].1 = (l.rho1 - 1.0 / a).abs() * a;
        errors[1].1 = (l.rho2 + 1.0 / a).abs() * a;
    } else {
        errors.push(("axis error (rad)", axis_err));
    }
    for (what, err) in errors {
        if err.is_nan() || err > tol {
            return Err(format!(
                "{name} at scale {s:e}, offset {:?}, noise {}: {what} = {err:e} > {tol:e}\n{fit:?}",
                at.offset.as_slice(),
                at.noise
            ));
        }
    }
    // The orientation rule of DESIGN.md: the first non-negligible of (z, y, x) is positive.
    let ax = l.axis();
    let first = [ax.z, ax.y, ax.x].into_iter().find(|c| c.abs() > 1e-6);
    if first.is_some_and(|c| c < 0.0) {
        return Err(format!(
            "{name}: axis {:?} breaks the orientation rule",
            ax.as_slice()
        ));
    }
    Ok(())
}

fn fit_default(m: &Mesh) -> LensFit {
    fit_lens(m, &FitConfig::default()).unwrap()
}

#[test]
fn analytic_lenses_fit_back_under_rotation_scale_and_offset() {
    let mut rng = Rng(7);
    for (name, spec) in &KINDS {
        for log_scale in [-5.0, -2.0, 0.0, 3.0, 5.0] {
            let at = Placement {
                rot: rng.rotation(),
                scale: 10f64.powf(log_scale),
                offset: Vec3::new(
                    rng.uniform() - 0.5,
                    rng.uniform() - 0.5,
                    rng.uniform() - 0.5,
                ) * 2e6,
                noise: 0.0,
            };
            let fit = fit_default(&place(spec, &at, &mut rng));
            check(name, spec, &at, &fit, 1e-3).unwrap();
        }
    }
}

#[test]
fn noisy_lenses_fit_back_within_3e_2() {
    let mut rng = Rng(11);
    for (name, spec) in &KINDS {
        for seed in 0..3 {
            let at = Placement {
                rot: rng.rotation(),
                scale: 10f64.powf(-5.0 + 5.0 * f64::from(seed)),
                offset: Vec3::new(rng.uniform(), rng.uniform(), rng.uniform()) * 1e6,
                noise: 2e-4,
            };
            let fit = fit_default(&place(spec, &at, &mut rng));
            check(name, spec, &at, &fit, 3e-2).unwrap();
            // The residual reflects the noise (σ√3 per point at most) and nothing else.
            assert!(
                fit.quality.rms <= 4e-4 * at.scale,
                "{name}: rms {}",
                fit.quality.rms
            );
        }
    }
}

#[test]
fn axis_aligned_lenses_fit_to_rounding() {
    // Unmoved meshes: every vertex is on its surface to rounding, so is the fit.
    for (name, spec) in &KINDS {
        let m = r#gen::lens(spec, 16, 32).unwrap();
        let fit = fit_default(&m);
        let at = Placement {
            rot: Mat3::identity(),
            scale: 1.0,
            offset: Vec3::zeros(),
            noise: 0.0,
        };
        check(name, spec, &at, &fit, 1e-12).unwrap();
        assert!(fit.quality.max < 1e-13, "{name}: {:?}", fit.quality);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Refit invariance: any rotation, scale in [1e-5, 1e5] and offset up to 1e6 gives
    /// back the same lens.
    #[test]
    fn refit_is_invariant_under_rigid_motion_and_scale(
        kind in 0..KINDS.len(),
        q in prop::array::uniform4(-1.0f64..1.0),
        log_scale in -5.0f64..5.0,
        offset in prop::array::uniform3(-1e6f64..1e6),
    ) {
        prop_assume!(q.iter().map(|c| c * c).sum::<f64>() > 1e-3);
        let rot = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
            .to_rotation_matrix()
            .into_inner();
        let (name, spec) = &KINDS[kind];
        let at = Placement {
            rot,
            scale: 10f64.powf(log_scale),
            offset: Vec3::from(offset),
            noise: 0.0,
        };
        let fit = fit_default(&place(spec, &at, &mut Rng(0)));
        prop_assert!(check(name, spec, &at, &fit, 1e-3).is_ok(), "{}", check(name, spec, &at, &fit, 1e-3).unwrap_err());
    }
}

#[test]
fn rod_lens_axis_is_the_largest_variance_not_the_least() {
    let (_, spec) = KINDS[6];
    let m = r#gen::lens(&spec, 16, 32).unwrap();
    let fit = fit_default(&m);
    // The least-dispersion axis (the paper's choice) lies across the rod.
    let ev = fit.eigenvalues;
    assert!(ev[2] > 2.0 * ev[1], "{ev:?}");
    assert!((fit.lens.axis() - Vec3::z()).norm() < 1e-12);
    assert!(!fit.axis_ambiguous);
    // The rim cylinder is neither surface: 2 triangles per segment per band.
    assert_eq!(fit.quality.rim_triangles % 64, 0);
    assert!(fit.quality.rim_triangles >= 64);
    assert_eq!(
        fit.quality.triangles[0] + fit.quality.triangles[1] + fit.quality.rim_triangles,
        m.triangles().len()
    );
}

#[test]
fn flat_faces_give_zero_curvature() {
    let (_, spec) = KINDS[4];
    let mut rng = Rng(3);
    let at = Placement {
        rot: rng.rotation(),
        scale: 1e-3,
        offset: Vec3::new(5e5, -3e5, 1e5),
        noise: 0.0,
    };
    let fit = fit_default(&place(&spec, &at, &mut rng));
    // Rounding of 1e6 offsets is ~1e-10 against an aperture of 1e-3: |ρ|·a stays at that level.
    for rho in [fit.lens.rho1, fit.lens.rho2] {
        assert!(rho.is_finite() && (rho * 1e-3).abs() < 1e-5, "{rho}");
    }
    // Unmoved, the flat sides are flat to rounding, and reported as exactly flat.
    let exact = fit_default(&r#gen::lens(&spec, 8, 16).unwrap());
    assert_eq!((exact.lens.rho1, exact.lens.rho2), (0.0, 0.0));
}

#[test]
fn ball_lens_axis_is_ambiguous_and_resolved_by_incident() {
    let m = r#gen::sphere(2.0, 16, 32).unwrap();
    let fit = fit_default(&m);
    assert!(fit.axis_ambiguous && !fit.axis_from_incident);
    // Deterministic convention: world z when it lies in the degenerate eigenspace.
    assert!((fit.lens.axis() - Vec3::z()).norm() < 1e-12);
    assert!((fit.lens.rho1 - 0.5).abs() < 1e-12 && (fit.lens.rho2 + 0.5).abs() < 1e-12);
    assert!((fit.lens.thickness - 4.0).abs() < 1e-12);

    let incident = Vec3::new(-1.0, 2.0, 0.5);
    let cfg = FitConfig::new(1.5, Some(incident)).unwrap();
    let fit = fit_lens(&m, &cfg).unwrap();
    assert!(!fit.axis_ambiguous && fit.axis_from_incident);
    assert!((fit.lens.axis() - incident.normalize()).norm() < 1e-12);
    assert!((fit.lens.thickness - 4.0).abs() < 1e-9);
}

/// An open tall tube (a drinking glass without its bottom): round, so its axis across
/// the tube is not unique; the two-cap model cannot use the tube's own axis (every face
/// would be rim).
fn tube(radius: f64, height: f64, segments: u32, rows: u32) -> Mesh {
    let mut p = Vec::new();
    for k in 0..=rows {
        let z = height * (f64::from(k) / f64::from(rows) - 0.5);
        for j in 0..segments {
            let phi = std::f64::consts::TAU * f64::from(j) / f64::from(segments);
            p.push(Vec3::new(radius * phi.cos(), radius * phi.sin(), z));
        }
    }
    let mut t = Vec::new();
    for k in 0..rows {
        for j in 0..segments {
            let (a, b) = (k * segments + j, k * segments + (j + 1) % segments);
            let (c, d) = (a + segments, b + segments);
            t.push([a, b, d]);
            t.push([a, d, c]);
        }
    }
    Mesh::new(p, t).unwrap()
}

#[test]
fn round_objects_report_an_ambiguous_axis_unless_incident_resolves_it() {
    let m = tube(1.0, 5.0, 48, 10);
    let fit = fit_default(&m);
    assert!(fit.axis_ambiguous, "{fit:?}");
    // Any axis across the tube is as good; the convention takes world y (z is along the tube).
    assert!(
        (fit.lens.axis() - Vec3::y()).norm() < 1e-9,
        "{:?}",
        fit.lens.axis()
    );

    let cfg = FitConfig::new(1.5, Some(Vec3::new(-1.0, 0.0, 0.3))).unwrap();
    let fit = fit_lens(&m, &cfg).unwrap();
    assert!(!fit.axis_ambiguous && fit.axis_from_incident);
    // The incident direction projected onto the degenerate (xy) eigenspace.
    assert!((fit.lens.axis() - Vec3::new(-1.0, 0.0, 0.0)).norm() < 1e-9);
}

#[test]
fn incident_direction_orients_the_axis_and_orders_the_surfaces() {
    let (_, spec) = KINDS[1]; // plano-convex: the curved side is surface 1 along +z
    let mut rng = Rng(5);
    let at = Placement {
        rot: rng.rotation(),
        scale: 2.0,
        offset: Vec3::new(10.0, 20.0, 30.0),
        noise: 0.0,
    };
    let m = place(&spec, &at, &mut rng);
    let true_axis = at.rot * Vec3::z();
    for (incident, flat_first) in [(true_axis, false), (-true_axis, true)] {
        let cfg = FitConfig::new(1.5, Some(incident * 3.0)).unwrap();
        let fit = fit_lens(&m, &cfg).unwrap();
        assert!(fit.lens.axis().dot(&incident) > 0.999_999);
        let (flat, curved) = if flat_first {
            (fit.lens.rho1, fit.lens.rho2)
        } else {
            (fit.lens.rho2, fit.lens.rho1)
        };
        assert!(flat.abs() < 1e-9, "{fit:?}");
        // Met first the convex cap has rho > 0; met last (light from the flat side) rho < 0.
        let want = if flat_first { -0.3 } else { 0.3 };
        assert!((curved - want).abs() < 1e-9, "{fit:?}");
        assert!((fit.lens.thickness - 1.0).abs() < 1e-9);
    }
}

#[test]
fn inward_winding_gives_the_same_lens() {
    let (_, spec) = KINDS[2];
    let m = r#gen::lens(&spec, 12, 24).unwrap();
    let flipped = Mesh::new(
        m.positions().to_vec(),
        m.triangles().iter().map(|&[a, b, c]| [a, c, b]).collect(),
    )
    .unwrap();
    let (f, g) = (fit_default(&m), fit_default(&flipped));
    assert!((f.lens.axis() - g.lens.axis()).norm() < 1e-14);
    assert!((f.lens.rho1 - g.lens.rho1).abs() < 1e-14 && (f.lens.rho2 - g.lens.rho2).abs() < 1e-14);
}

/// Splits every triangle of surface 1 with its centroid on the `x > 0` side into three
/// at that centroid, `levels` times: the same piecewise-linear surface, sampled
/// 3^levels times more densely on one side.
fn refine_half_of_surface1(m: &Mesh, levels: usize) -> Mesh {
    let mut p = m.positions().to_vec();
    let mut t = m.triangles().to_vec();
    for _ in 0..levels {
        let mut next = Vec::new();
        for &[a, b, c] in &t {
            let (pa, pb, pc) = (p[a as usize], p[b as usize], p[c as usize]);
            let g = (pa + pb + pc) / 3.0;
            let normal_z = (pb - pa).cross(&(pc - pa)).z;
            if g.x > 0.0 && normal_z < 0.0 {
                let m = p.len() as u32;
                p.push(g);
                next.extend([[a, b, m], [b, c, m], [c, a, m]]);
            } else {
                next.push([a, b, c]);
            }
        }
        t = next;
    }
    Mesh::new(p, t).unwrap()
}

#[test]
fn tessellation_density_does_not_tilt_the_plane() {
    let (_, spec) = KINDS[0];
    let base = r#gen::lens(&spec, 8, 16).unwrap();
    let dense = refine_half_of_surface1(&base, 3);
    assert!(dense.positions().len() > 3 * base.positions().len());
    let (fit, fit0) = (fit_default(&dense), fit_default(&base));
    // The surface is the same, so are its exact area moments: plane and centre agree
    // to rounding.
    assert!((fit.lens.axis() - fit0.lens.axis()).norm() < 1e-12);
    assert!((fit.lens.center - fit0.lens.center).norm() < 1e-12);
    for k in 0..3 {
        assert!((fit.eigenvalues[k] - fit0.eigenvalues[k]).abs() < 1e-12);
    }
    // Weighting every vertex equally, as a plain point-cloud TLS would, tilts it.
    let pts = dense.positions();
    let mean = pts.iter().sum::<Vec3>() / pts.len() as f64;
    let cov = pts
        .iter()
        .map(|q| (q - mean) * (q - mean).transpose())
        .sum::<Mat3>();
    let eig = nalgebra::SymmetricEigen::try_new(cov, 1e-15, 1000).unwrap();
    let naive = eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned();
    let naive_tilt = naive.cross(&Vec3::z()).norm();
    assert!(naive_tilt > 1e-3, "naive tilt {naive_tilt:e}");
}

#[test]
fn tessellation_density_does_not_bias_the_surface_fit() {
    use lensfit::fit::surface::{Samples, SolverConfig, fit_side};
    // A paraboloid cap z = 0.3 r² (not a sphere, so the best sphere depends on how the
    // points are weighted), sampled on a grid of spacing h, and again with the outer
    // ring r > 0.6 at h/3 (9× denser). Area weights (h² per point) estimate the same
    // surface integral either way; equal weights let the dense ring dominate.
    let grid = |h: f64, h_outer: f64, area_weighted: bool| {
        let mut s = Samples::default();
        for (step, inner) in [(h, true), (h_outer, false)] {
            let n = (2.0 / step).round() as i32;
            for i in 0..n {
                for j in 0..n {
                    let x = -1.0 + (f64::from(i) + 0.5) * step;
                    let y = -1.0 + (f64::from(j) + 0.5) * step;
                    let r2 = x * x + y * y;
                    if r2 <= 1.0 && (r2 <= 0.36) == inner {
                        let w = if area_weighted { step * step } else { 1.0 };
                        s.push(&Vec3::new(x, y, 0.3 * r2), w);
                    }
                }
            }
        }
        let cfg = SolverConfig {
            eps: 1e-12,
            max_iter: 100,
        };
        fit_side(&s, &cfg).unwrap().rho
    };
    let h = 0.04;
    let weighted = (grid(h, h, true), grid(h, h / 3.0, true));
    let equal = (grid(h, h, false), grid(h, h / 3.0, false));
    let (dw, de) = ((weighted.0 - weighted.1).abs(), (equal.0 - equal.1).abs());
    assert!(
        dw < 0.1 * de,
        "area-weighted shift {dw:e}, equal-weight shift {de:e}"
    );
    assert!(dw < 1e-3, "{weighted:?}");
}

#[test]
fn a_subset_of_faces_fits_its_own_lens() {
    // Two lenses in one mesh, far apart: each face subset fits its own.
    let (_, a) = KINDS[0];
    let (_, b) = KINDS[3];
    let ma = r#gen::lens(&a, 10, 20).unwrap();
    let mb = r#gen::lens(&b, 10, 20).unwrap();
    let shift = Vec3::new(100.0, 0.0, 0.0);
    let mut p = ma.positions().to_vec();
    p.extend(mb.positions().iter().map(|q| q + shift));
    let base = ma.positions().len() as u32;
    let mut t = ma.triangles().to_vec();
    t.extend(mb.triangles().iter().map(|tri| tri.map(|i| i + base)));
    let both = Mesh::new(p, t).unwrap();
    let na = ma.triangles().len() as u32;
    let first: Vec<u32> = (0..na).collect();
    let second: Vec<u32> = (na..both.triangles().len() as u32).collect();
    let cfg = FitConfig::default();
    let fa = fit_faces(&both, &first, &cfg).unwrap();
    let fb = fit_faces(&both, &second, &cfg).unwrap();
    assert!((fa.lens.rho1 - a.rho1).abs() < 1e-12 && (fa.lens.rho2 - a.rho2).abs() < 1e-12);
    assert!((fb.lens.rho1 - b.rho1).abs() < 1e-12 && (fb.lens.rho2 - b.rho2).abs() < 1e-12);
    assert!((fb.lens.vertex1() - (shift - Vec3::z() * b.thickness / 2.0)).norm() < 1e-12);
    assert_eq!((fa.triangles, fb.triangles), (first.len(), second.len()));
    // The whole-mesh fit of the same faces agrees with fit_lens on the lens alone.
    let alone = fit_default(&ma);
    assert!((alone.lens.rho1 - fa.lens.rho1).abs() < 1e-14);
}

#[test]
fn face_lists_are_validated() {
    let m = r#gen::lens(&KINDS[0].1, 4, 8).unwrap();
    let cfg = FitConfig::default();
    assert!(matches!(
        fit_faces(&m, &[], &cfg),
        Err(Error::NoTriangles(_))
    ));
    let n = m.triangles().len() as u32;
    assert!(matches!(
        fit_faces(&m, &[0, n], &cfg),
        Err(Error::InvalidParameter { name: "faces", .. })
    ));
}

fn unfittable(m: &Mesh) -> String {
    match fit_lens(m, &FitConfig::default()) {
        Err(Error::Unfittable(msg)) => msg,
        other => panic!("expected Unfittable, got {other:?}"),
    }
}

#[test]
fn extremes_are_typed_errors_not_nan_or_panics() {
    let v = |x: f64, y: f64, z: f64| Vec3::new(x, y, z);
    // A single triangle: coplanar, no thickness.
    let one = Mesh::new(
        vec![v(0., 0., 0.), v(1., 0., 0.), v(0., 1., 0.)],
        vec![[0, 1, 2]],
    )
    .unwrap();
    assert!(unfittable(&one).contains("coplanar"));
    // Many coplanar triangles (a flat disc, both windings: a closed but flat "lens").
    let disc = r#gen::lens(&KINDS[4].1, 4, 8).unwrap();
    let flat: Vec<Vec3> = disc.positions().iter().map(|p| v(p.x, p.y, 7.0)).collect();
    let tris: Vec<[u32; 3]> = disc
        .triangles()
        .iter()
        .copied()
        .filter(|&[a, b, c]| {
            let z = |i: u32| disc.positions()[i as usize].z;
            z(a) < 0.0 && z(b) < 0.0 && z(c) < 0.0
        })
        .collect();
    let flat = Mesh::new(flat, tris).unwrap();
    assert!(unfittable(&flat).contains("coplanar"));
    // Nearly collinear points (exactly collinear ones are dropped by Mesh::new).
    let thin = Mesh::new(
        vec![
            v(0., 0., 0.),
            v(1., 0., 0.),
            v(2., 1e-9, 0.),
            v(3., 0., 1e-9),
        ],
        vec![[0, 1, 2], [1, 2, 3]],
    )
    .unwrap();
    let msg = unfittable(&thin);
    assert!(
        msg.contains("collinear") || msg.contains("coplanar"),
        "{msg}"
    );
    assert!(matches!(
        Mesh::new(
            vec![v(0., 0., 0.), v(1., 1., 1.), v(2., 2., 2.)],
            vec![[0, 1, 2]]
        ),
        Err(Error::NoTriangles(_))
    ));
    // All-identical points.
    assert!(matches!(
        Mesh::new(vec![v(1., 2., 3.); 3], vec![[0, 1, 2]]),
        Err(Error::NoTriangles(_))
    ));
    // NaN and infinite coordinates.
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert!(matches!(
            Mesh::new(
                vec![v(0., 0., 0.), v(bad, 0., 0.), v(0., 1., 0.)],
                vec![[0, 1, 2]]
            ),
            Err(Error::NonFiniteVertex { index: 1, .. })
        ));
    }
    // No triangles.
    assert!(matches!(
        Mesh::new(vec![v(0., 0., 0.), v(1., 0., 0.), v(0., 1., 0.)], vec![]),
        Err(Error::NoTriangles(_))
    ));
    // One cap alone: an open surface with no second side.
    let lens = r#gen::lens(&KINDS[0].1, 6, 12).unwrap();
    let cap: Vec<u32> = (0..lens.triangles().len() as u32)
        .filter(|&t| lens.corners(t as usize).iter().all(|p| p.z < 0.0))
        .collect();
    match fit_faces(&lens, &cap, &FitConfig::default()) {
        Err(Error::Unfittable(msg)) => assert!(msg.contains("surface 2 is missing"), "{msg}"),
        other => panic!("expected Unfittable, got {other:?}"),
    }
}

#[test]
fn huge_and_tiny_coordinates_fit_or_fail_cleanly() {
    let spec = KINDS[0].1;
    let m = r#gen::lens(&spec, 8, 16).unwrap();
    for s in [1e-300, 1e-150, 1e150, 1e300] {
        let scaled = Mesh::new(
            m.positions().iter().map(|p| p * s).collect(),
            m.triangles().to_vec(),
        );
        // Mesh validation itself may drop triangles there (its collinearity test
        // multiplies lengths, which under/overflows); a complete mesh must fit to the
        // prescription, an incomplete one must give finite numbers or a typed error.
        let Ok(scaled) = scaled else { continue };
        match fit_lens(&scaled, &FitConfig::default()) {
            Ok(f) if scaled.dropped_degenerate() == 0 => {
                assert!((f.lens.rho1 * s - spec.rho1).abs() < 1e-9, "{s}: {f:?}");
                assert!(
                    (f.lens.thickness / s - spec.thickness).abs() < 1e-9,
                    "{s}: {f:?}"
                );
            }
            Ok(f) => {
                let l = &f.lens;
                let numbers = [l.rho1, l.rho2, l.thickness, l.aperture, l.v1, f.quality.rms];
                assert!(numbers.iter().all(|v| v.is_finite()), "{s}: {f:?}");
                assert!(
                    l.center
                        .iter()
                        .chain(l.rotation.iter())
                        .all(|v| v.is_finite())
                );
            }
            Err(e) => assert!(matches!(e, Error::Unfittable(_)), "{s}: {e}"),
        }
    }
    // A span beyond f64 range.
    let wide = Mesh::new(
        vec![
            Vec3::new(-1.7e308, 0.0, 0.0),
            Vec3::new(1.7e308, 0.0, 0.0),
            Vec3::new(0.0, 1e308, 0.0),
            Vec3::new(0.0, 0.0, 1e308),
        ],
        vec![[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]],
    );
    if let Ok(wide) = wide {
        assert!(matches!(
            fit_lens(&wide, &FitConfig::default()),
            Err(Error::Unfittable(_))
        ));
    }
}

#[test]
fn config_rejects_bad_values() {
    for ior in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            FitConfig::new(ior, None),
            Err(Error::InvalidParameter { name: "ior", .. })
        ));
    }
    for inc in [
        Vec3::zeros(),
        Vec3::new(f64::NAN, 0.0, 1.0),
        Vec3::new(0.0, f64::INFINITY, 0.0),
    ] {
        assert!(matches!(
            FitConfig::new(1.5, Some(inc)),
            Err(Error::InvalidParameter {
                name: "incident",
                ..
            })
        ));
    }
    // Tiny and huge incident vectors normalise without under/overflow.
    for s in [1e-310, 1e300] {
        let c = FitConfig::new(1.5, Some(Vec3::new(s, s, 0.0))).unwrap();
        let i = c.incident().unwrap();
        assert!((i.norm() - 1.0).abs() < 1e-15);
    }
    let c = FitConfig::default();
    assert!(c.with_solver(-1.0, 10).is_err() && c.with_solver(1e-9, 0).is_err());
    assert!(c.with_rim_cos(1.0).is_err() && c.with_degenerate_tol(f64::NAN).is_err());
}

#[test]
fn solver_iteration_cap_is_a_typed_error() {
    let mut rng = Rng(1);
    let at = Placement {
        rot: rng.rotation(),
        scale: 1.0,
        offset: Vec3::zeros(),
        noise: 1e-3,
    };
    let m = place(&KINDS[0].1, &at, &mut rng);
    let cfg = FitConfig::default().with_solver(0.0, 1).unwrap();
    assert!(matches!(
        fit_lens(&m, &cfg),
        Err(Error::NoConvergence { .. })
    ));
}
