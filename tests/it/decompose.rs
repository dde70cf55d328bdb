//! Lens domains: analytic lenses alone, fused and side by side, the budget's
//! monotonicity and limits, the shared meshes, and the multi-lens refraction.

use std::path::PathBuf;

use lensfit::decompose::refract::DomainLenses;
use lensfit::decompose::sheet::{Carried, Sheets};
use lensfit::decompose::{Budget, Decomposition, Domain, DomainKind, Stopped, decompose};
use lensfit::fit::Lens;
use lensfit::math::{Mat3, Vec3};
use lensfit::mesh::bvh::{Ray, TriangleMesh};
use lensfit::mesh::r#gen::{self, LensSpec};
use lensfit::mesh::{Mesh, NormalOptions, adjacency, shading_normals, triangle_normals};
use lensfit::optics::mirror::{PlacedLens, procedure1_chain};
use lensfit::optics::snell::{Refraction, refract};
use lensfit::optics::trace::{Model, Status, TraceOptions};

use crate::common;

/// A generated lens moved so that its centre sits at `at`.
fn lens_at(spec: &LensSpec, at: Vec3, rings: u32, segments: u32) -> Mesh {
    r#gen::lens(spec, rings, segments)
        .unwrap()
        .transformed(&Mat3::identity(), &at, 1.0)
        .unwrap()
}

/// The two rim triangles of `mesh` (faces `range`) forming the quad whose outward
/// normal points most along `dir`.
fn rim_quad(mesh: &Mesh, range: std::ops::Range<usize>, dir: &Vec3) -> [usize; 2] {
    let normals = triangle_normals(mesh);
    let adj = adjacency(mesh);
    let rim = |t: usize| normals[t].z.abs() < 1e-9;
    let best = range
        .clone()
        .filter(|&t| rim(t))
        // Of the two columns facing `dir` equally, the one on the +y side.
        .max_by(|&a, &b| {
            let key = |t: usize| normals[t].dot(dir) + 1e-6 * normals[t].y;
            key(a).total_cmp(&key(b)).then(b.cmp(&a))
        })
        .unwrap();
    // Its partner across the quad's diagonal: the rim neighbour facing the same way.
    let partner = adj
        .neighbors(best)
        .iter()
        .map(|&t| t as usize)
        .filter(|&t| rim(t) && (normals[t] - normals[best]).norm() < 1e-12)
        .min()
        .unwrap();
    [best, partner]
}

/// The boundary loop (directed as in the removed triangles) of two triangles forming a quad.
fn quad_edges(tris: &[[u32; 3]; 2]) -> Vec<(u32, u32)> {
    let mut edges = Vec::new();
    for t in tris {
        for k in 0..3 {
            edges.push((t[k], t[(k + 1) % 3]));
        }
    }
    let shared: Vec<(u32, u32)> = edges
        .iter()
        .copied()
        .filter(|&(a, b)| edges.contains(&(b, a)))
        .collect();
    edges.retain(|e| !shared.contains(e));
    edges
}

/// Two lenses side by side along `x`, `gap` apart at their rims, fused by a short
/// square tube of glass joining one rim quad of each: one closed, consistently wound
/// surface.
fn fused_pair(a: &LensSpec, b: &LensSpec, gap: f64) -> Mesh {
    let la = lens_at(a, Vec3::new(-(a.aperture + 0.5 * gap), 0.0, 0.0), 24, 64);
    let lb = lens_at(b, Vec3::new(b.aperture + 0.5 * gap, 0.0, 0.0), 24, 64);
    let na = la.triangles().len();
    let both = Mesh::merge(&[la, lb]).unwrap();
    let qa = rim_quad(&both, 0..na, &Vec3::x());
    let qb = rim_quad(&both, na..both.triangles().len(), &-Vec3::x());
    let tris = both.triangles();
    let ea = quad_edges(&[tris[qa[0]], tris[qa[1]]]);
    let eb = quad_edges(&[tris[qb[0]], tris[qb[1]]]);
    let p = both.positions();
    // Each corner of A's hole joins the corner of B's hole on the same (low/high y,
    // low/high z) side.
    let corner = |edges: &[(u32, u32)], v: u32| -> (bool, bool) {
        let n = edges.len() as f64;
        let (my, mz) = edges.iter().fold((0.0, 0.0), |(y, z), e| {
            (y + p[e.0 as usize].y / n, z + p[e.0 as usize].z / n)
        });
        (p[v as usize].y < my, p[v as usize].z < mz)
    };
    let partner = |v: u32| -> u32 {
        let side = corner(&ea, v);
        eb.iter()
            .map(|e| e.0)
            .find(|&w| corner(&eb, w) == side)
            .unwrap()
    };
    let mut out: Vec<[u32; 3]> = tris
        .iter()
        .enumerate()
        .filter(|(t, _)| !qa.contains(t) && !qb.contains(t))
        .map(|(_, t)| *t)
        .collect();
    for &(u, v) in &ea {
        // The tube keeps the direction the removed quad gave the edge.
        out.push([u, v, partner(v)]);
        out.push([u, partner(v), partner(u)]);
    }
    let mesh = Mesh::new(p.to_vec(), out).unwrap();
    let s = mesh.stats();
    assert!(
        s.watertight && s.oriented,
        "the fused pair is not closed and oriented: {s:?} {ea:?} {eb:?}"
    );
    mesh
}

/// Relative error of `got` against `want`; for a true value of 0 (a flat surface),
/// the absolute error over 0.1 (a curvature of 1e-3 is 1% of 0.1, flat to 1e-3 over a
/// unit aperture).
fn rel(got: f64, want: f64) -> f64 {
    (got - want).abs() / want.abs().max(if want == 0.0 { 0.1 } else { 0.0 })
}

/// The domain whose lens centre is nearest `at`.
fn nearest<'a>(d: &'a Decomposition, at: &Vec3) -> &'a lensfit::decompose::Domain {
    d.domains
        .iter()
        .min_by(|x, y| {
            (x.fit.lens.center - at)
                .norm()
                .total_cmp(&(y.fit.lens.center - at).norm())
        })
        .unwrap()
}

const LENS_A: LensSpec = LensSpec {
    rho1: 0.5,
    rho2: -0.25,
    thickness: 0.6,
    aperture: 1.0,
};

const LENS_B: LensSpec = LensSpec {
    rho1: 0.2,
    rho2: -0.9,
    thickness: 0.5,
    aperture: 0.8,
};

/// The curvatures and thickness of `dom` within `tol` (relative) of `spec`.
fn assert_near(dom: &lensfit::decompose::Domain, spec: &LensSpec, tol: f64, what: &str) {
    let l = &dom.fit.lens;
    assert_eq!(dom.kind, DomainKind::Lens, "{what}");
    for (name, got, want) in [
        ("rho1", l.rho1, spec.rho1),
        ("rho2", l.rho2, spec.rho2),
        ("thickness", l.thickness, spec.thickness),
    ] {
        assert!(
            rel(got, want) < tol,
            "{what}: {name} = {got}, true {want} (off by {:.3}%)",
            100.0 * rel(got, want)
        );
    }
}

/// The fused pair is one solid: by default one lens, whose caps carry every probe
/// ray out exactly (exact-lens through it is the mesh itself). A geometric budget —
/// the shape the lenses must follow — splits it at the neck into its two lenses: the
/// larger recovered to 1%, the flatter one (whose half keeps part of the neck, the
/// glass tube joining the two, which its fit leaves out as outliers) to 15%.
#[test]
fn fused_pair_gives_two_lenses() {
    let mesh = fused_pair(&LENS_A, &LENS_B, 0.05);
    let d = decompose(&mesh, &Budget::default()).unwrap();
    assert_eq!(d.domains.len(), 1);
    assert!(d.meets_budget());
    assert!(
        d.domains[0].error.optical < 1e-9,
        "{:?}",
        d.domains[0].error
    );
    let shaped = Budget {
        geometric: Some(0.01),
        ..Budget::default()
    };
    let d = decompose(&mesh, &shaped).unwrap();
    assert_partition(&mesh, &d, "fused pair, geometric budget");
    assert_eq!(d.domains.len(), 2);
    let a = nearest(&d, &Vec3::new(-1.025, 0.0, 0.0));
    let b = nearest(&d, &Vec3::new(0.825, 0.0, 0.0));
    assert_ne!(a.id, b.id);
    assert_near(a, &LENS_A, 0.01, "left lens");
    assert_near(b, &LENS_B, 0.15, "right lens");
    assert!(
        d.meets_budget(),
        "{:?}",
        d.domains.iter().map(|x| x.error).collect::<Vec<_>>()
    );
}

/// `spec` with its surfaces met in the other order (the same solid seen along `−axis`).
fn reversed(spec: &LensSpec) -> LensSpec {
    LensSpec {
        rho1: -spec.rho2,
        rho2: -spec.rho1,
        ..*spec
    }
}

/// [`assert_near`] within 1% for a lens whose true axis is `axis` (either sign: the fit
/// orients it by convention), its aperture within 1% too.
fn assert_recovers_along(dom: &Domain, spec: &LensSpec, axis: &Vec3, what: &str) {
    let l = &dom.fit.lens;
    let along = l.axis().dot(axis);
    assert!(along.abs() > 0.9999, "{what}: axis {:?}", l.axis());
    let want = if along > 0.0 { *spec } else { reversed(spec) };
    assert_near(dom, &want, 0.01, what);
    assert!(
        rel(l.aperture, spec.aperture) < 0.01,
        "{what}: aperture {} true {}",
        l.aperture,
        spec.aperture
    );
}

/// Every triangle in exactly one domain, the domains' face lists and the assignment
/// agreeing, each domain edge-connected, ids in order.
fn assert_partition(mesh: &Mesh, d: &Decomposition, what: &str) {
    let n = mesh.triangles().len();
    assert_eq!(d.assignment.len(), n, "{what}");
    let mut seen = vec![false; n];
    let adj = adjacency(mesh);
    for (i, dom) in d.domains.iter().enumerate() {
        assert_eq!(dom.id, i, "{what}");
        assert!(!dom.faces.is_empty(), "{what}: domain {i} is empty");
        for &f in &dom.faces {
            assert!(!seen[f as usize], "{what}: face {f} twice");
            seen[f as usize] = true;
            assert_eq!(d.assignment[f as usize] as usize, i, "{what}: face {f}");
        }
        // Flood from the first face within the domain: it must reach all of them.
        let mut reached = vec![false; n];
        let mut stack = vec![dom.faces[0] as usize];
        reached[dom.faces[0] as usize] = true;
        let mut count = 0;
        while let Some(t) = stack.pop() {
            count += 1;
            for &u in adj.neighbors(t) {
                let u = u as usize;
                if !reached[u] && d.assignment[u] as usize == i {
                    reached[u] = true;
                    stack.push(u);
                }
            }
        }
        assert_eq!(
            count,
            dom.faces.len(),
            "{what}: domain {i} is not connected"
        );
    }
    assert!(seen.iter().all(|&s| s), "{what}: a face has no domain");
}

/// The flags say which domains are within the budget: the optical error against the
/// tolerance (no geometric limit here), and `limited` only when the count limit was
/// reached with some domain outside.
fn assert_flags(d: &Decomposition, budget: &Budget, what: &str) {
    for dom in &d.domains {
        if dom.error.optical > budget.tolerance {
            assert!(
                !dom.meets_budget,
                "{what}: domain {} {:?}",
                dom.id, dom.error
            );
        }
    }
    // Why it stopped agrees with the domains: every one meets the budget, or the
    // search reached the limit (joining domains that fit as one may leave fewer), or
    // the ones outside cannot be split.
    match d.stopped {
        Stopped::Budget => assert!(d.meets_budget() && !d.limited(), "{what}"),
        Stopped::MaxDomains => assert!(!d.meets_budget() && d.limited(), "{what}"),
        Stopped::Resolution => {
            assert!(!d.meets_budget() && !d.limited(), "{what}");
            assert!(d.domains.len() < budget.max_domains, "{what}");
        }
    }
    assert!(d.domains.len() <= budget.max_domains, "{what}");
}

const LENS_C: LensSpec = LensSpec {
    rho1: 0.0,
    rho2: -0.6,
    thickness: 0.4,
    aperture: 0.7,
};

#[test]
fn a_single_lens_is_one_domain_at_any_reasonable_tolerance() {
    // Biconvex, plano-convex, meniscus, biconcave.
    let specs = [
        LENS_A,
        LENS_C,
        LensSpec {
            rho1: 0.6,
            rho2: 0.3,
            thickness: 0.3,
            aperture: 0.9,
        },
        LensSpec {
            rho1: -0.4,
            rho2: 0.4,
            thickness: 0.2,
            aperture: 0.8,
        },
    ];
    for spec in &specs {
        let mesh = lens_at(spec, Vec3::zeros(), 24, 64);
        for tolerance in [0.005, 0.01, 0.05, 0.2] {
            let budget = Budget {
                tolerance,
                ..Budget::default()
            };
            let what = format!("{spec:?} at {tolerance} rad");
            let d = decompose(&mesh, &budget).unwrap();
            assert_eq!(d.domains.len(), 1, "{what}");
            assert!(
                d.meets_budget() && !d.limited(),
                "{what}: {:?}",
                d.domains[0].error
            );
            assert_recovers_along(&d.domains[0], spec, &Vec3::z(), &what);
            assert_partition(&mesh, &d, &what);
        }
    }
}

#[test]
fn separate_solids_get_their_own_domains() {
    // Three lenses, one turned to look along y, as a scene export would hold them.
    let turn = Mat3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
    let a = lens_at(&LENS_A, Vec3::zeros(), 24, 64);
    let b = lens_at(&LENS_B, Vec3::new(3.0, 0.0, 0.0), 24, 64);
    let c = r#gen::lens(&LENS_C, 24, 64)
        .unwrap()
        .transformed(&turn, &Vec3::new(0.0, 3.0, 1.0), 1.0)
        .unwrap();
    let mesh = Mesh::merge(&[a, b, c]).unwrap();
    let budget = Budget::default();
    let d = decompose(&mesh, &budget).unwrap();
    assert_partition(&mesh, &d, "three solids");
    assert_eq!(d.domains.len(), 3);
    assert!(d.meets_budget());
    let cases = [
        (Vec3::zeros(), &LENS_A, Vec3::z()),
        (Vec3::new(3.0, 0.0, 0.0), &LENS_B, Vec3::z()),
        (Vec3::new(0.0, 3.0, 1.0), &LENS_C, turn * Vec3::z()),
    ];
    for (at, spec, axis) in cases {
        let dom = nearest(&d, &at);
        assert!(
            (dom.fit.lens.center - at).norm() < 0.5,
            "{:?}",
            dom.fit.lens.center
        );
        assert_recovers_along(dom, spec, &axis, &format!("lens at {at:?}"));
    }
    // The budget's floor on the count: three parts cannot be two domains.
    let two = Budget {
        max_domains: 2,
        ..Budget::default()
    };
    let err = decompose(&mesh, &two).unwrap_err();
    assert!(err.to_string().contains("max_domains"), "{err}");
}

#[test]
fn the_count_falls_as_the_tolerance_grows_and_respects_the_limit() {
    let mesh = fused_pair(&LENS_A, &LENS_B, 0.05);
    let mut last = usize::MAX;
    for geometric in [0.002, 0.005, 0.01, 0.03, 0.1] {
        let budget = Budget {
            tolerance: 0.002,
            geometric: Some(geometric),
            ..Budget::default()
        };
        let d = decompose(&mesh, &budget).unwrap();
        let what = format!("fused pair at {geometric}");
        assert_partition(&mesh, &d, &what);
        assert_flags(&d, &budget, &what);
        assert!(
            d.domains.len() <= last,
            "{what}: {} after {last}",
            d.domains.len()
        );
        last = d.domains.len();
    }
    // At a loose tolerance the pair is one lens; never more than the tight count.
    assert_eq!(last, 1);
    // A limit of one keeps one domain and says it is over budget.
    let one = Budget {
        geometric: Some(0.002),
        max_domains: 1,
        ..Budget::default()
    };
    let d = decompose(&mesh, &one).unwrap();
    assert_eq!(d.domains.len(), 1);
    assert!(d.limited() && !d.domains[0].meets_budget);
    assert_eq!(d.stopped, Stopped::MaxDomains);
}

#[test]
fn every_shared_mesh_decomposes() {
    let Some(dir) = common::shared_file("meshes") else {
        return;
    };
    let files = common::mesh_files_under(&dir);
    assert!(files.len() >= 10, "{files:?}");
    let budget = Budget::default();
    for path in &files {
        let file = path.display();
        let mesh = lensfit::mesh::load_path(path).unwrap_or_else(|e| panic!("{file}: {e}"));
        let d = decompose(&mesh, &budget).unwrap_or_else(|e| panic!("{file}: {e}"));
        let over = d.domains.iter().filter(|x| !x.meets_budget).count();
        let worst = d
            .domains
            .iter()
            .map(|x| x.error.optical)
            .fold(0.0, f64::max);
        let what = format!(
            "{file}: {} triangles, {} domains, {over} over budget (worst {worst:.4} rad), stopped by {}",
            mesh.triangles().len(),
            d.domains.len(),
            d.stopped.name()
        );
        assert_partition(&mesh, &d, &what);
        assert_flags(&d, &budget, &what);
        assert!(d.domains.len() <= budget.max_domains, "{what}");
    }
}

/// Two separate lenses one behind the other on the z axis: a ray through both crosses
/// both fitted lenses in order and leaves as it leaves the true pair (exact traces), to
/// within what 1% parameter errors allow.
#[test]
fn a_ray_crosses_the_domains_it_meets_in_order() {
    let a = lens_at(&LENS_A, Vec3::zeros(), 24, 64);
    let b = lens_at(&LENS_B, Vec3::new(0.0, 0.0, 2.5), 24, 64);
    let mesh = Mesh::merge(&[a, b]).unwrap();
    let d = decompose(&mesh, &Budget::default()).unwrap();
    assert_eq!(d.domains.len(), 2);
    let lenses = DomainLenses::new(&d);
    let truth = |spec: &LensSpec, z: f64| Lens {
        center: Vec3::new(0.0, 0.0, z),
        rotation: Mat3::identity(),
        rho1: spec.rho1,
        rho2: spec.rho2,
        v1: -0.5 * spec.thickness,
        thickness: spec.thickness,
        aperture: spec.aperture,
        ior: 1.5,
    };
    let placed = |l: &Lens| PlacedLens {
        rotation: l.rotation,
        origin: l.vertex1(),
        lens: l.prescription(),
    };
    let true_pair = [placed(&truth(&LENS_A, 0.0)), placed(&truth(&LENS_B, 2.5))];
    let opts = TraceOptions::default();
    let first = d.assignment[0] as usize;
    for (x, y) in [(0.0, 0.0), (0.1, 0.05), (-0.2, 0.15), (0.3, -0.1)] {
        let start = Vec3::new(x, y, -3.0);
        let dir = Vec3::new(0.01, -0.02, 1.0).normalize();
        let got = lenses.refract(&start, &dir, Model::Exact, &opts);
        assert_eq!(got.status, Status::Ok);
        assert_eq!(got.crossed.len(), 2, "({x}, {y})");
        // The first lens crossed is the one at z = 0 (faces of the first part).
        assert_eq!(got.crossed[0], first);
        let want = procedure1_chain(&true_pair, &start, &dir, Model::Exact, &opts);
        assert_eq!(want.status, Status::Ok);
        let angle = got.direction.dot(&want.direction).clamp(-1.0, 1.0).acos();
        // Both lenses bend the ray: the chain differs from the first lens alone.
        let alone = procedure1_chain(&true_pair[..1], &start, &dir, Model::Exact, &opts);
        let bend = got.direction.dot(&alone.direction).clamp(-1.0, 1.0).acos();
        assert!(angle < 2e-3, "({x}, {y}): {angle} rad from the true pair");
        assert!(
            x == 0.0 && y == 0.0 || bend > 10.0 * angle,
            "({x}, {y}): bend {bend}, error {angle}"
        );
    }
}

/// The way out through the sheets is the same from 1e-60 to 1e60 units, far from the
/// origin, as at one: every ray the caps carry at scale one leaves in the same
/// direction, to 1e-9 rad.
#[test]
fn the_way_out_through_the_sheets_does_not_depend_on_the_scale() {
    let base = lens_at(&LENS_A, Vec3::zeros(), 24, 64);
    let exits = |scale: f64| -> Vec<Option<Vec3>> {
        let offset = Vec3::new(12.5, -3.0, 7.0) * scale;
        let mesh = base.transformed(&Mat3::identity(), &offset, scale).unwrap();
        let d = decompose(&mesh, &Budget::default()).unwrap();
        let normals = shading_normals(&mesh, &NormalOptions::default()).unwrap();
        let sheets = Sheets::new(&mesh, &d, &normals, 1.5);
        let tm = TriangleMesh::new(&mesh, Some(normals)).unwrap();
        let eye = offset + Vec3::new(0.3, -0.2, -3.0) * scale;
        (0..16 * 16)
            .map(|k| {
                let target = offset
                    + Vec3::new(
                        (k % 16) as f64 / 16.0 - 0.47,
                        (k / 16) as f64 / 16.0 - 0.47,
                        0.0,
                    ) * scale;
                let dir = (target - eye).normalize();
                let hit = tm.intersect(&Ray::new(eye, dir), f64::INFINITY)?;
                let Refraction::Refracted(inside) = refract(&dir, &hit.ns, 1.0, 1.5) else {
                    return None;
                };
                let out = sheets.leave(&hit.p, &inside.normalize(), 17);
                (out.carried == Carried::Yes).then_some(out.direction)
            })
            .collect()
    };
    let one = exits(1.0);
    let carried = one.iter().flatten().count();
    assert!(carried > 150, "{carried} of 256 rays carried at scale one");
    for scale in [1e-60, 1e-9, 1e9, 1e60] {
        for (k, (a, b)) in one.iter().zip(exits(scale)).enumerate() {
            let Some(a) = a else { continue };
            let b = b.unwrap_or_else(|| panic!("ray {k} not carried at scale {scale}"));
            let angle = 2.0 * ((a - b).norm() / 2.0).asin();
            assert!(angle < 1e-9, "ray {k} at scale {scale}: {angle} rad off");
        }
    }
}

/// An open sheet (the front cap of a lens alone) is a shell, not a lens with an
/// invented second face.
#[test]
fn an_open_sheet_is_a_shell() {
    let mesh = lens_at(&LENS_A, Vec3::zeros(), 24, 64);
    let normals = triangle_normals(&mesh);
    let front: Vec<[u32; 3]> = mesh
        .triangles()
        .iter()
        .zip(&normals)
        .filter(|(_, n)| n.z < -0.2)
        .map(|(t, _)| *t)
        .collect();
    let sheet = Mesh::new(mesh.positions().to_vec(), front).unwrap();
    let d = decompose(&sheet, &Budget::default()).unwrap();
    assert_partition(&sheet, &d, "sheet");
    assert_eq!(d.domains.len(), 1);
    let dom = &d.domains[0];
    assert_eq!(dom.kind, DomainKind::Shell);
    assert_eq!(dom.fit.lens.thickness, 0.0);
    assert_eq!(dom.fit.lens.rho1, dom.fit.lens.rho2);
    // The sheet is the cap of curvature 0.5 met first along +z (its normals face −z).
    let rho = if dom.fit.lens.axis().z > 0.0 {
        dom.fit.lens.rho1
    } else {
        -dom.fit.lens.rho1
    };
    assert!(rel(rho, LENS_A.rho1) < 0.01, "rho {rho}");
}

fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("lensfit-decompose-{}-{name}", std::process::id()))
}

/// `lensfit fit` on the fused pair: one entry per domain with its kind and budget flag,
/// the assignments on request, the preview PNG; bad budgets fail naming the flag.
#[test]
fn fit_cli_reports_domains_assignments_and_preview() {
    let mesh = fused_pair(&LENS_A, &LENS_B, 0.05);
    let obj = temp_path("pair.obj");
    let png = temp_path("pair.png");
    std::fs::write(&obj, lensfit::mesh::write::write_obj(&mesh)).unwrap();
    let run = |args: &[&str]| {
        std::process::Command::new(common::lensfit_bin())
            .args(args)
            .output()
            .unwrap()
    };
    let o = obj.to_str().unwrap();
    let out = run(&[
        "fit",
        o,
        "--assignments",
        "--geometric-tolerance",
        "0.01",
        "--max-domains",
        "4",
        "--preview",
        png.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let domains = v["domains"].as_array().unwrap();
    assert_eq!(domains.len(), 2, "{v}");
    let n = mesh.triangles().len();
    let mut total = 0;
    for (i, dom) in domains.iter().enumerate() {
        assert_eq!(dom["id"], i);
        assert_eq!(dom["kind"], "lens");
        assert_eq!(dom["meets_budget"], true);
        assert!(dom["error"]["optical"].as_f64().unwrap() <= 0.01);
        // The contract's fields are all there.
        for key in [
            "center",
            "axis",
            "plane",
            "rotation",
            "rho1",
            "rho2",
            "thickness",
        ] {
            assert!(!dom["lens"][key].is_null(), "lens.{key}");
        }
        total += dom["triangles"].as_u64().unwrap() as usize;
    }
    assert_eq!(total, n);
    let a = v["assignments"].as_array().unwrap();
    assert_eq!(a.len(), n);
    for (i, dom) in domains.iter().enumerate() {
        let count = a.iter().filter(|x| x.as_u64() == Some(i as u64)).count();
        assert_eq!(count as u64, dom["triangles"].as_u64().unwrap());
    }
    assert_eq!(v["budget"]["tolerance"], 0.01);
    assert_eq!(v["budget"]["geometric_tolerance"], 0.01);
    assert_eq!(v["budget"]["max_domains"], 4);
    assert_eq!(v["meets_budget"], true);
    assert_eq!(v["limited"], false);
    assert_eq!(v["stopped_by"], "budget");
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (768, 576));
    // The geometric tolerance alone splits too, without assignments; the optical one
    // alone does not: the one lens's caps carry every ray out.
    let out = run(&["fit", o, "--geometric-tolerance", "0.01"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["domains"].as_array().unwrap().len(), 2);
    assert!(v.get("assignments").is_none());
    let out = run(&["fit", o, "--tolerance", "0.01"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["domains"].as_array().unwrap().len(), 1);
    // Without any budget flag, one lens per separate solid (this one is one solid), as
    // DESIGN.md's contract has it, with its measured error.
    let out = run(&["fit", o]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["domains"].as_array().unwrap().len(), 1);
    assert_eq!(v["domains"][0]["triangles"].as_u64(), Some(n as u64));
    assert!(v["domains"][0]["error"]["rays"].as_u64().unwrap() > 1000);
    assert!(v.get("budget").is_none() && v.get("assignments").is_none());
    for (args, phrase) in [
        (vec!["--tolerance", "-1"], "tolerance"),
        (vec!["--tolerance", "0"], "tolerance"),
        (vec!["--max-domains", "0"], "max_domains"),
        (vec!["--geometric-tolerance", "-0.1"], "geometric_tolerance"),
    ] {
        let mut all = vec!["fit", o];
        all.extend(args.iter().copied());
        let out = run(&all);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && out.stdout.is_empty(), "{args:?}");
        assert!(stderr.contains(phrase), "{args:?}: {stderr}");
    }
    let _ = std::fs::remove_file(&obj);
    let _ = std::fs::remove_file(&png);
}

/// The renderer's rasterizer takes the decomposition's face → domain map as its
/// per-triangle domain ids: rendering the fused pair, each pixel's fragment names the
/// domain under it, and the camera ray there refracts first through that domain's lens
/// (both domains are seen, both lenses bend rays).
#[test]
fn a_two_domain_object_renders_through_both_lenses() {
    use lensfit::render::camera::Camera;
    use lensfit::render::raster::{Geometry, RasterOptions, rasterize};
    let mesh = fused_pair(&LENS_A, &LENS_B, 0.05);
    let shaped = Budget {
        geometric: Some(0.01),
        ..Budget::default()
    };
    let d = decompose(&mesh, &shaped).unwrap();
    assert_eq!(d.domains.len(), 2);
    let flat: Vec<[Vec3; 3]> = triangle_normals(&mesh).iter().map(|n| [*n; 3]).collect();
    let mut geometry = Geometry::new();
    geometry
        .add(mesh.positions(), mesh.triangles(), &flat, 0, &d.assignment)
        .unwrap();
    let (w, h) = (64u32, 32u32);
    let camera = Camera::from_basis(
        Vec3::new(-0.1, 0.0, -8.0),
        Vec3::z(),
        -Vec3::x(),
        Vec3::y(),
        0.3,
        0.15,
        w,
        h,
    );
    let lenses = DomainLenses::new(&d);
    let opts = TraceOptions::default();
    // Per pixel: the fragment's domain, the domains the camera ray crosses, and its
    // exit direction.
    type Px = Option<(u32, Vec<usize>, Vec3)>;
    let mut out: Vec<Px> = vec![None; (w * h) as usize];
    rasterize(
        &geometry,
        &camera,
        &[(0.5, 0.5)],
        &RasterOptions::default(),
        &mut out,
        |px, s, frag| {
            if let Some(f) = frag {
                let dir = camera.pixel_direction(s.film.0, s.film.1);
                let r = lenses.refract(&camera.origin, &dir, Model::Exact, &opts);
                *px = Some((f.domain, r.crossed, r.direction));
            }
        },
    )
    .unwrap();
    for id in 0..2u32 {
        // (pixel, crossed, exit) of the pixels whose fragment is in domain `id`.
        let mine: Vec<(u32, &Vec<usize>, &Vec3)> = out
            .iter()
            .enumerate()
            .filter_map(|(i, p)| p.as_ref().map(|p| (i as u32, p)))
            .filter(|(_, p)| p.0 == id)
            .map(|(i, p)| (i, &p.1, &p.2))
            .collect();
        assert!(mine.len() > 50, "domain {id}: {} pixels", mine.len());
        let through: Vec<_> = mine.iter().filter(|p| !p.1.is_empty()).collect();
        assert!(through.len() * 10 > mine.len() * 8, "domain {id}");
        // Where the ray enters a lens, it is the lens of the fragment's domain, except on
        // the seam, where the two fitted apertures overlap: a pixel whose ray enters the
        // other lens must touch a pixel of the other domain (8-neighbourhood).
        let domain_at = |x: i64, y: i64| -> Option<u32> {
            if x < 0 || y < 0 || x >= i64::from(w) || y >= i64::from(h) {
                return None;
            }
            out[(y * i64::from(w) + x) as usize].as_ref().map(|p| p.0)
        };
        let off_seam: Vec<_> = through
            .iter()
            .filter(|p| p.1[0] != id as usize)
            .filter(|p| {
                let (x, y) = (i64::from(p.0 % w), i64::from(p.0 / w));
                let touches = (-1..=1).any(|dy| {
                    (-1..=1).any(|dx| domain_at(x + dx, y + dy).is_some_and(|o| o != id))
                });
                !touches
            })
            .map(|p| (p.0 % w, p.0 / w))
            .collect();
        assert!(off_seam.is_empty(), "domain {id}: {off_seam:?}");
        // The lens bends the rays through it.
        let bent = through
            .iter()
            .filter(|(i, _, exit)| {
                let dir = camera.pixel_direction(f64::from(i % w) + 0.5, f64::from(i / w) + 0.5);
                exit.dot(&dir) < 1.0 - 1e-6
            })
            .count();
        assert!(bent * 2 > through.len(), "domain {id}: {bent} bent");
    }
}

/// The same mesh gives the same decomposition on one thread and on three (the fused
/// pair has more than 8192 triangles: the patch search, its face-by-face refinement
/// and the final fits all run).
#[test]
fn the_result_does_not_depend_on_the_thread_count() {
    let mesh = fused_pair(&LENS_A, &LENS_B, 0.05);
    assert!(mesh.triangles().len() > 8192);
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| decompose(&mesh, &Budget::default()).unwrap())
    };
    let one = run(1);
    let three = run(3);
    assert_eq!(one.assignment, three.assignment);
    assert_eq!(one, three);
}

/// `exact-lens` and `paraxial-lens` through a mesh's lens domains (`"domains"` on the
/// mesh): the fused pair rendered through its two fitted lenses bends the rays as the
/// ray-traced mesh does, far closer than one lens fitted to the whole pair.
#[test]
fn the_lens_models_render_a_mesh_through_its_domains() {
    use lensfit::render::scene::{RefuseFiles, Scene, SceneLimits};
    use lensfit::render::{RenderOptions, render};
    let mesh = fused_pair(&LENS_A, &LENS_B, 0.05);
    let obj = lensfit::mesh::obj::write_obj(&mesh);
    let scene = |model: &str, domains: &str| {
        let json = serde_json::json!({
            "camera": {"position": [-0.1, 0.0, -8.0], "look_at": [-0.1, 0.0, 0.0],
                       "up": [0, 1, 0], "fov_y_deg": 16, "width": 96, "height": 48},
            "environment": {"kind": "grid", "resolution": 64},
            "objects": [{"shape": {"mesh": serde_json::from_str::<serde_json::Value>(
                &format!(r#"{{"obj": {}{domains}}}"#, serde_json::to_string(&obj).unwrap())
            ).unwrap()}, "material": {"glass": {"ior": 1.5}}}],
            "refraction": model
        });
        Scene::from_json(
            json.to_string().as_bytes(),
            &SceneLimits::default(),
            &RefuseFiles,
        )
        .unwrap()
    };
    let options = RenderOptions {
        directions: true,
        ..RenderOptions::default()
    };
    let dirs = |s: &Scene| render(s, &options).unwrap().directions.unwrap();
    let truth = dirs(&scene("ray-traced", ""));
    // The pixels where the ray-traced mesh bends the ray: the glass.
    let plain = dirs(&scene("none", ""));
    let glass: Vec<usize> = (0..truth.len())
        .filter(|&i| {
            let (a, b) = (truth[i], plain[i]);
            (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f32::max) > 1e-4
        })
        .collect();
    assert!(glass.len() > 1000, "{} glass pixels", glass.len());
    let angle = |a: [f32; 3], b: [f32; 3]| {
        let a = Vec3::new(a[0].into(), a[1].into(), a[2].into());
        let b = Vec3::new(b[0].into(), b[1].into(), b[2].into());
        a.cross(&b).norm().atan2(a.dot(&b))
    };
    // The median angle to the ray-traced directions over the glass pixels.
    let median_error = |frame: &[[f32; 3]]| {
        let mut e: Vec<f64> = glass.iter().map(|&i| angle(frame[i], truth[i])).collect();
        e.sort_by(f64::total_cmp);
        e[e.len() / 2]
    };
    let split = r#", "domains": {"geometric_tolerance": 0.01, "max_domains": 4}"#;
    let exact = median_error(&dirs(&scene("exact-lens", "")));
    let exact_split = median_error(&dirs(&scene("exact-lens", split)));
    let paraxial_one = median_error(&dirs(&scene("paraxial-lens", "")));
    let paraxial = median_error(&dirs(&scene("paraxial-lens", split)));
    let medians = format!(
        "median angle to ray-traced (rad): exact-lens {exact:.2e} (split {exact_split:.2e}), \
         paraxial one lens {paraxial_one:.4}, two domains {paraxial:.4}"
    );
    // exact-lens leaves the glass through the faces its caps lead it to: the mesh
    // itself, to rounding (the ground truth follows every bounce; the z-buffer's entry
    // point is within f32 barycentrics of the tracer's).
    assert!(exact < 1e-5 && exact_split < 1e-5, "{medians}");
    // Paraxial through one lens cannot stand for two different ones; through the two
    // domains its own error is left, small for this narrow view.
    assert!(paraxial < 0.05 && paraxial < paraxial_one, "{medians}");
    // A budget over the scene's limit is refused, naming the field.
    let json = r#"{"camera": {"position": [0,0,5], "look_at": [0,0,0], "up": [0,1,0], "fov_y_deg": 30, "width": 8, "height": 8},
        "objects": [{"shape": {"mesh": {"obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "domains": {"max_domains": 5000}}}}]}"#;
    let err = Scene::from_json(json.as_bytes(), &SceneLimits::default(), &RefuseFiles).unwrap_err();
    assert!(err.to_string().contains("max_domains"), "{err}");
}

/// Sec. 6 through a split mesh (`--via-reflection`): its rays cross one chain of domain
/// planes or another, so the environment is pre-inverted once, about the plane facing
/// the camera through the object's centre, and looked up at the mirrored exit direction.
/// Seen obliquely, that plane is off the cube's axes and the inverted map is resampled:
/// the frames differ from the direct ones by that interpolation error alone, which must
/// stay ≥ 30 dB at 128² faces and shrink as the map gets finer (≥ 2 dB to 512²), as for
/// a single lens (measured 30.7–31.4 dB at 128², 34.5–36.7 dB at 512²).
#[test]
fn a_split_mesh_renders_via_reflection_as_directly() {
    use lensfit::render::scene::{RefuseFiles, Scene, SceneLimits};
    let mesh = fused_pair(&LENS_A, &LENS_B, 0.05);
    let obj = lensfit::mesh::obj::write_obj(&mesh);
    let frames = |model: &str, res: u32| {
        let json = serde_json::json!({
            "camera": {"position": [-2.5, 1.5, -7.5], "look_at": [-0.1, 0.0, 0.0],
                       "up": [0, 1, 0], "fov_y_deg": 18, "width": 96, "height": 64},
            "environment": {"kind": "grid", "resolution": res},
            "objects": [{"shape": {"mesh": {"obj": obj,
                                            "domains": {"tolerance": 0.01, "max_domains": 4}}},
                         "material": {"glass": {"ior": 1.5}}}],
            "refraction": model, "prefilter": false
        });
        let s = Scene::from_json(
            json.to_string().as_bytes(),
            &SceneLimits::default(),
            &RefuseFiles,
        )
        .unwrap();
        common::direct_and_via_reflection(&s)
    };
    for model in ["paraxial-lens", "exact-lens"] {
        let (direct, via) = frames(model, 128);
        // The inverted map was read: an oblique plane's resampling shows.
        assert_ne!(direct.color, via.color, "{model}");
        let coarse = common::frame_psnr(&direct, &via);
        let (direct, via) = frames(model, 512);
        let fine = common::frame_psnr(&direct, &via);
        let psnr = format!(
            "{model}, split mesh: via-reflection {coarse:.1} dB at 128², {fine:.1} dB at 512²"
        );
        assert!(coarse >= 30.0, "{psnr}");
        assert!(fine >= coarse + 2.0, "{psnr}");
    }
}

/// A finely tessellated analytic lens (17,280 triangles: the search runs over patches
/// there) is still one domain at tight tolerances: the part is judged as one lens face
/// by face before any patch-level search (a patch's centroid lies off the curved
/// surface by its faces' sag, which the patches would count as error).
#[test]
fn a_finely_tessellated_lens_is_one_domain() {
    let spec = LensSpec {
        rho1: 0.5,
        rho2: -0.5,
        thickness: 0.8,
        aperture: 1.0,
    };
    let mesh = r#gen::lens(&spec, 40, 96).unwrap();
    assert!(mesh.triangles().len() > 16_384);
    for tolerance in [0.001, 0.002, 0.01] {
        let budget = Budget {
            tolerance,
            ..Budget::default()
        };
        let d = decompose(&mesh, &budget).unwrap();
        let what = format!("fine lens at {tolerance}");
        assert_eq!(d.domains.len(), 1, "{what}");
        assert_eq!(d.stopped, Stopped::Budget, "{what}");
        assert_near(&d.domains[0], &spec, 0.01, &what);
    }
}
