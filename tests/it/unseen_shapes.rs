//! Lens domains on shapes outside the shared references: a machined part (a hexagonal
//! nut with a bore — flat faces, sharp edges, a hole through it) and a thin-walled
//! tumbler, both built here, and the body of the glass teapot of `../shared/meshes`,
//! which has no reference render. The truth is lensfit's exact trace through the same mesh
//! and shading normals (the ground truth that agrees with the independent renderer on
//! Spot to 0.01°). Each camera ray enters the glass exactly and leaves it through the
//! lens domains' sheets, as `exact-lens` renders a mesh, and through the mesh itself, as
//! `ray-traced` does; the two exits are compared, grouped by how many surfaces the
//! exact path crosses.

use std::f64::consts::PI;

use lensfit::decompose::sheet::Sheets;
use lensfit::decompose::{Budget, Seen, decompose_seen};
use lensfit::fit::FitConfig;
use lensfit::math::Vec3;
use lensfit::mesh::bvh::{Ray, TriangleMesh};
use lensfit::mesh::{Mesh, NormalOptions, shading_normals};
use lensfit::optics::snell::{Refraction, refract};
use lensfit::render::score::{angle_between, percentile_sorted};

use crate::common;

/// A hexagonal nut: across corners 1, a bore of radius 0.22, 0.35 thick along `y`;
/// `seg` points around each ring (a multiple of 6 puts one on every corner).
fn hex_nut(seg: usize) -> Mesh {
    let (big, bore, half) = (0.5, 0.22, 0.175);
    let on_hexagon = |a: f64| {
        let side = (a / (PI / 3.0)).floor();
        let (a0, a1) = (side * PI / 3.0, (side + 1.0) * PI / 3.0);
        let (p, q) = (
            [big * a0.cos(), big * a0.sin()],
            [big * a1.cos(), big * a1.sin()],
        );
        let (d, e) = ([a.cos(), a.sin()], [q[0] - p[0], q[1] - p[1]]);
        // λ·d = p + μ·e.
        let det = -d[0] * e[1] + e[0] * d[1];
        let lambda = (-p[0] * e[1] + e[0] * p[1]) / det;
        [lambda * d[0], lambda * d[1]]
    };
    let mut positions = Vec::new();
    for y in [-half, half] {
        for s in 0..seg {
            let p = on_hexagon(2.0 * PI * s as f64 / seg as f64);
            positions.push(Vec3::new(p[0], y, p[1]));
        }
        for s in 0..seg {
            let a = 2.0 * PI * s as f64 / seg as f64;
            positions.push(Vec3::new(bore * a.cos(), y, bore * a.sin()));
        }
    }
    let (ob, ib, ot, it) = (0, seg, 2 * seg, 3 * seg);
    let mut triangles = Vec::new();
    for s in 0..seg {
        let t = (s + 1) % seg;
        for tri in [
            [ot + s, it + s, it + t],
            [ot + s, it + t, ot + t],
            [ob + s, ib + t, ib + s],
            [ob + s, ob + t, ib + t],
            [ob + s, ot + t, ot + s],
            [ob + s, ob + t, ot + t],
            [ib + s, it + s, it + t],
            [ib + s, it + t, ib + t],
        ] {
            triangles.push(tri.map(|v| v as u32));
        }
    }
    // Each face wound outward: the flat ends along ±y, the outer walls away from the
    // axis, the bore toward it.
    for tri in &mut triangles {
        let [a, b, c] = tri.map(|v| positions[v as usize]);
        let centre = (a + b + c) / 3.0;
        let n = (b - a).cross(&(c - a));
        let radial = Vec3::new(centre.x, 0.0, centre.z);
        let want = if (a.y - b.y).abs() < 1e-12 && (a.y - c.y).abs() < 1e-12 {
            Vec3::new(0.0, centre.y.signum(), 0.0)
        } else if radial.norm() > 0.5 * (bore + big * 0.75f64.sqrt()) {
            radial
        } else {
            -radial
        };
        if n.dot(&want) < 0.0 {
            tri.swap(1, 2);
        }
    }
    Mesh::new(positions, triangles).unwrap()
}

/// A tumbler turned about `y`: outer radius 0.5, walls 0.025 thick, a 0.08 base,
/// 1 tall, centred on the origin; `seg` points around.
fn tumbler(seg: usize) -> Mesh {
    let (outer, inner, height, base, rings) = (0.5, 0.475, 1.0, 0.08, 24);
    // The profile (radius, height) once round the section: the underside out from the
    // axis, up the outside, over the rim, down the inside, in across the floor.
    let mut profile = Vec::new();
    for i in 1..=8 {
        profile.push((outer * i as f64 / 8.0, 0.0));
    }
    for i in 1..=rings {
        profile.push((outer, height * i as f64 / rings as f64));
    }
    profile.push((inner, height));
    for i in (0..rings).rev() {
        profile.push((inner, base + (height - base) * i as f64 / rings as f64));
    }
    for i in (1..=7).rev() {
        profile.push((inner * i as f64 / 8.0, base));
    }
    let p = profile.len();
    let mut positions = Vec::new();
    for s in 0..seg {
        let a = 2.0 * PI * s as f64 / seg as f64;
        for &(r, y) in &profile {
            positions.push(Vec3::new(r * a.cos(), y - 0.5 * height, r * a.sin()));
        }
    }
    let (below, floor) = (positions.len(), positions.len() + 1);
    positions.push(Vec3::new(0.0, -0.5 * height, 0.0));
    positions.push(Vec3::new(0.0, base - 0.5 * height, 0.0));
    let mut triangles = Vec::new();
    for s in 0..seg {
        let t = (s + 1) % seg;
        // The last profile step would cross the axis: the two fans close it instead.
        for k in 0..p - 1 {
            let (a, b, c, d) = (s * p + k, s * p + k + 1, t * p + k + 1, t * p + k);
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
        triangles.push([below, s * p, t * p]);
        triangles.push([floor, t * p + p - 1, s * p + p - 1]);
    }
    let mut triangles: Vec<[u32; 3]> = triangles.iter().map(|t| t.map(|v| v as u32)).collect();
    let volume: f64 = triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|v| positions[v as usize]);
            a.dot(&b.cross(&c))
        })
        .sum();
    if volume < 0.0 {
        for t in &mut triangles {
            t.swap(1, 2);
        }
    }
    Mesh::new(positions, triangles).unwrap()
}

/// Exit-direction errors (degrees) by the exact path's surfaces: two (in and out),
/// three to four (out and back in: a wall, a bore), and every ray; `walls_none` is the
/// error of not refracting at all (the camera ray's own direction) on the wall rays.
struct Exits {
    two: Vec<f64>,
    walls: Vec<f64>,
    walls_none: Vec<f64>,
    all: Vec<f64>,
    domains: usize,
}

/// The errors of a 128² grid of camera rays from `eye` through the domains `budget`
/// gives, decomposed as a render decomposes (probes from the eye, each solid's lens
/// facing it).
fn exits(mesh: &Mesh, eye: Vec3, budget: &Budget) -> Exits {
    let (lo, hi) = mesh.bounds();
    let centre = (lo + hi) * 0.5;
    let cfg = FitConfig::new(1.5, Some(centre - eye)).unwrap();
    let normals = shading_normals(mesh, &NormalOptions::default()).unwrap();
    let seen = Seen {
        eye: Some(eye),
        facing: true,
        normals: Some(&normals),
        ..Seen::default()
    };
    let d = decompose_seen(mesh, budget, &cfg, &seen).unwrap();
    let sheets = Sheets::new(mesh, &d, &normals, 1.5);
    let tm = TriangleMesh::new(mesh, Some(normals)).unwrap();
    let degrees = |a: &Vec3, b: &Vec3| {
        angle_between([a.x, a.y, a.z], [b.x, b.y, b.z]).map_or(180.0, f64::to_degrees)
    };
    let forward = (centre - eye).normalize();
    let right = forward.cross(&Vec3::y()).normalize();
    let up = right.cross(&forward);
    let radius = 0.5 * (hi - lo).norm();
    let n = 128;
    let mut out = Exits {
        two: Vec::new(),
        walls: Vec::new(),
        walls_none: Vec::new(),
        all: Vec::new(),
        domains: d.domains.len(),
    };
    for k in 0..n * n {
        let s = |v: usize| ((v as f64 + 0.5) / n as f64 * 2.0 - 1.0) * radius;
        let dir = (centre + right * s(k % n) + up * s(k / n) - eye).normalize();
        let Some(hit) = tm.intersect(&Ray::new(eye, dir), f64::INFINITY) else {
            continue;
        };
        let Refraction::Refracted(inside) = refract(&dir, &hit.ns, 1.0, 1.5) else {
            continue;
        };
        let inside = inside.normalize();
        // The exact way out: every face met, refracted (or reflected under total
        // internal reflection), until nothing is ahead.
        let (mut p, mut v, mut surfaces) = (hit.p, inside, 1);
        while surfaces < 66 {
            let Some(h) = tm.intersect(&Ray::new(p + v * 1e-9, v), f64::INFINITY) else {
                break;
            };
            let (from, to) = if v.dot(&h.ng) < 0.0 {
                (1.0, 1.5)
            } else {
                (1.5, 1.0)
            };
            v = match refract(&v, &h.ns, from, to) {
                Refraction::Refracted(t) | Refraction::TotalInternalReflection(t) => t.normalize(),
            };
            p = h.p;
            surfaces += 1;
        }
        let got = sheets.leave(&hit.p, &inside, 65).direction;
        let e = degrees(&got, &v);
        out.all.push(e);
        match surfaces {
            2 => out.two.push(e),
            3 | 4 => {
                out.walls.push(e);
                out.walls_none.push(degrees(&dir, &v));
            }
            _ => {}
        }
    }
    out
}

/// The `q`-th percentile of `v` (NumPy's linear rule, as `bench/score_render.py`).
fn quantile(v: &[f64], q: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    percentile_sorted(&v, q)
}

/// The share of `v` above `x`.
fn above(v: &[f64], x: f64) -> f64 {
    v.iter().filter(|&&a| a > x).count() as f64 / v.len().max(1) as f64
}

fn budget(k: usize) -> Budget {
    Budget {
        tolerance: 1e-6,
        max_domains: k,
        ..Budget::default()
    }
}

const EYE: [f64; 3] = [0.0, 0.9, 3.0];

/// On the nut, doubling the budget from 1 to 16 domains never makes the two-surface
/// error more than 10% worse (a change below 0.01° counts as none), and at the
/// default budget it is within 0.01° of the exact trace at the 95th percentile. The
/// paths through the bore (out of the glass and back in) are where one lens fails: at
/// the default budget their p95 is within 1° (measured 0.000°, against 72° for one
/// lens), and at most 5% of all rays leave more than 5° off (measured 2.3%, 20% for
/// one lens).
#[test]
fn a_machined_part_converges_as_domains_are_added() {
    let mesh = hex_nut(48);
    let eye = Vec3::from(EYE);
    let mut last: Option<(f64, f64)> = None;
    let mut one = None;
    for k in [1, 2, 4, 8, 16] {
        let x = exits(&mesh, eye, &budget(k));
        assert!(
            x.two.len() > 1000,
            "K={k}: {} two-surface rays",
            x.two.len()
        );
        let now = (quantile(&x.two, 50.0), quantile(&x.two, 95.0));
        if let Some((p50, p95)) = last {
            for (what, before, after) in [("p50", p50, now.0), ("p95", p95, now.1)] {
                assert!(
                    after <= (1.1 * before).max(0.01),
                    "K={k}: two-surface {what} {after:.4}° after {before:.4}°"
                );
            }
        }
        last = Some(now);
        one.get_or_insert(x);
    }
    let one = one.unwrap();
    let default = exits(&mesh, eye, &Budget::default());
    assert!(default.domains > 1, "{} domains", default.domains);
    assert!(
        quantile(&default.two, 95.0) <= 0.01,
        "two-surface p95 {:.4}°",
        quantile(&default.two, 95.0)
    );
    let (bore, bore_one) = (quantile(&default.walls, 95.0), quantile(&one.walls, 95.0));
    assert!(
        bore <= 1.0 && bore_one > 10.0,
        "bore paths p95 {bore:.2}° against {bore_one:.2}° for one lens"
    );
    let (far, far_one) = (above(&default.all, 5.0), above(&one.all, 5.0));
    assert!(
        far <= 0.05 && far_one > 0.1,
        "{:.1}% of rays over 5° ({:.1}% for one lens)",
        100.0 * far,
        100.0 * far_one
    );
}

/// Through the tumbler's walls (three to four surfaces) the domains are no worse than
/// not refracting at all, and within 1° of the exact trace at the 95th percentile
/// (measured 0.000°, against 14.8° without refraction); the two-surface paths (through
/// the base) within 0.01°; at most 8% of all rays more than 5° off (measured 5.2%: paths
/// of five surfaces and more).
#[test]
fn thin_walls_of_a_tumbler_are_no_worse_than_none() {
    let mesh = tumbler(96);
    let x = exits(&mesh, Vec3::from(EYE), &Budget::default());
    assert!(x.walls.len() > 2000, "{} wall rays", x.walls.len());
    let (walls, none) = (quantile(&x.walls, 95.0), quantile(&x.walls_none, 95.0));
    assert!(
        walls <= none,
        "walls p95 {walls:.3}° against {none:.3}° without refraction"
    );
    assert!(walls <= 1.0, "walls p95 {walls:.3}°");
    assert!(
        quantile(&x.two, 95.0) <= 0.01,
        "two-surface p95 {:.4}°",
        quantile(&x.two, 95.0)
    );
    assert!(
        above(&x.all, 5.0) <= 0.08,
        "{:.1}% of rays over 5°",
        100.0 * above(&x.all, 5.0)
    );
}

/// The glass teapot's body (a real thin-walled vessel, 80k triangles) seen from above
/// its side: through its default domains the two-surface paths are within 0.01° and
/// the paths through a wall and back (three to four surfaces) within 1° of the exact
/// trace at the 95th percentile (measured 0.000° for both, against 28.8° and 32.8°
/// when the search froze at two domains), and at most 20% of all rays are more than 5°
/// off (measured 13.6%: paths through the spout and the handle, of ten surfaces and
/// more, against 28.3%).
#[test]
fn a_glass_teapot_through_its_walls() {
    let Some(path) = common::shared_file("meshes/glass-teapot-body.ply") else {
        return;
    };
    let mesh = lensfit::mesh::load_path(&path).unwrap();
    let (lo, hi) = mesh.bounds();
    let size = (hi - lo).amax();
    let eye = (lo + hi) * 0.5 + Vec3::new(0.0, 0.6, 2.5) * size;
    let x = exits(&mesh, eye, &Budget::default());
    assert!(
        x.two.len() > 100 && x.walls.len() > 1000,
        "{} and {} rays",
        x.two.len(),
        x.walls.len()
    );
    let (two, walls) = (quantile(&x.two, 95.0), quantile(&x.walls, 95.0));
    assert!(two <= 0.01, "two-surface p95 {two:.4}°");
    assert!(walls <= 1.0, "walls p95 {walls:.3}°");
    assert!(walls <= quantile(&x.walls_none, 95.0));
    assert!(
        above(&x.all, 5.0) <= 0.2,
        "{:.1}% of rays over 5°",
        100.0 * above(&x.all, 5.0)
    );
}
