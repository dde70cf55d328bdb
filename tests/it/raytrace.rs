//! The ground-truth ray tracer: robustness of intersections and ray spawning (in the
//! spirit of pbrt-v4's `shapes_test.cpp`), and the physics of traced paths.

use lensfit::math::Vec3;
use lensfit::mesh::Mesh;
use lensfit::render::raytrace::{
    LensSolid, Material, Sphere, TraceObject, TraceScene, TraceShape, TriangleMesh,
};

/// SplitMix64: a tiny seeded generator so every run draws the same rays.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
    /// Uniform on the unit sphere.
    fn direction(&mut self) -> Vec3 {
        let z = self.range(-1.0, 1.0);
        let phi = self.range(0.0, std::f64::consts::TAU);
        let s = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(s * phi.cos(), s * phi.sin(), z)
    }
}

/// An icosphere of `levels` subdivisions (20·4^levels triangles), wound outward, each
/// vertex pushed radially by up to `perturb` (relative), then scaled and moved.
fn icosphere(levels: u32, perturb: f64, radius: f64, center: Vec3, rng: &mut Rng) -> Mesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut pos: Vec<Vec3> = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|p| Vec3::from(*p).normalize())
    .collect();
    let mut tris: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut mid = std::collections::HashMap::new();
        let mut next = Vec::with_capacity(tris.len() * 4);
        let mut midpoint = |a: u32, b: u32, pos: &mut Vec<Vec3>| -> u32 {
            *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                pos.push(((pos[a as usize] + pos[b as usize]) * 0.5).normalize());
                (pos.len() - 1) as u32
            })
        };
        for [a, b, c] in tris {
            let ab = midpoint(a, b, &mut pos);
            let bc = midpoint(b, c, &mut pos);
            let ca = midpoint(c, a, &mut pos);
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        tris = next;
    }
    let pos = pos
        .into_iter()
        .map(|p| center + p * radius * (1.0 + perturb * rng.range(-1.0, 1.0)))
        .collect();
    Mesh::new(pos, tris).unwrap()
}

fn glass() -> Material {
    Material::glass(1.5).unwrap()
}

fn scene_of(shape: TraceShape) -> TraceScene {
    TraceScene {
        objects: vec![TraceObject {
            shape,
            material: glass(),
        }],
        ..TraceScene::default()
    }
}

const SCALES: [f64; 3] = [1e-5, 1.0, 1e5];

/// pbrt's `Triangle.Watertight`: rays from inside a closed, perturbed tessellated
/// sphere must all hit it — no ray slips through a shared edge or vertex — at
/// 1e-5, 1 and 1e5 units and off the origin.
#[test]
fn rays_from_inside_a_closed_mesh_all_hit() {
    let mut rng = Rng(7);
    for &scale in &SCALES {
        let center = Vec3::new(0.3, -2.0, 1.0) * scale;
        let mesh = icosphere(4, 0.05, scale, center, &mut rng);
        assert!(mesh.stats().watertight);
        let scene = scene_of(TraceShape::Mesh(TriangleMesh::new(&mesh, None).unwrap()));
        for i in 0..20_000 {
            let o = center + rng.direction() * (0.9 * scale * rng.uniform().powf(1.0 / 3.0));
            let d = rng.direction();
            let hit = scene.intersect(&o, &d);
            assert!(
                hit.is_some(),
                "scale {scale}: ray {i} from {o:?} along {d:?} escaped"
            );
            let hit = hit.unwrap();
            assert!(!hit.entering(&d), "from inside every hit is an exit");
        }
        // Rays aimed exactly at vertices and edge midpoints (the cases a
        // non-watertight test misses) from the centre.
        let tris = mesh.triangles();
        for t in tris.iter().take(500) {
            let [a, b, _] = t.map(|i| mesh.positions()[i as usize]);
            for target in [a, (a + b) * 0.5] {
                assert!(scene.intersect(&center, &(target - center)).is_some());
            }
        }
    }
}

/// pbrt's `Triangle.Reintersect`: a ray spawned from a hit on a triangle, in any
/// direction, never hits that triangle again.
#[test]
fn spawned_rays_never_rehit_their_triangle() {
    let mut rng = Rng(11);
    let mut checked = 0;
    for case in 0..400 {
        let scale = SCALES[case % 3] * rng.range(0.5, 2.0);
        let offset = Vec3::new(
            rng.range(-10.0, 10.0),
            rng.range(-10.0, 10.0),
            rng.range(-10.0, 10.0),
        ) * scale;
        let corners: Vec<Vec3> = (0..3)
            .map(|_| offset + rng.direction() * scale * rng.range(0.1, 1.0))
            .collect();
        let Ok(mesh) = Mesh::new(corners.clone(), vec![[0, 1, 2]]) else {
            continue;
        };
        let scene = scene_of(TraceShape::Mesh(TriangleMesh::new(&mesh, None).unwrap()));
        for _ in 0..50 {
            // A random point on the triangle, seen from a random origin.
            let (u, v) = (rng.uniform(), rng.uniform());
            let (u, v) = if u + v > 1.0 {
                (1.0 - u, 1.0 - v)
            } else {
                (u, v)
            };
            let target = corners[0] * (1.0 - u - v) + corners[1] * u + corners[2] * v;
            let origin = target + rng.direction() * scale * rng.range(0.01, 100.0);
            let Some(hit) = scene.intersect(&origin, &(target - origin)) else {
                continue;
            };
            for _ in 0..10 {
                let w = rng.direction();
                let o2 = hit.spawn_origin(&w);
                assert!(
                    scene.intersect(&o2, &w).is_none(),
                    "re-hit: triangle {corners:?}, spawned at {o2:?} along {w:?}"
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 100_000, "{checked}");
}

/// The same for the analytic shapes: from a hit on a convex shape, a ray spawned
/// outward meets nothing, and one spawned inward meets the far side at a distance
/// no shorter than the gap the offset opened (no self-hit at t ≈ 0).
#[test]
fn spawned_rays_leave_analytic_shapes_cleanly() {
    let mut rng = Rng(13);
    for &scale in &SCALES {
        let center = Vec3::new(1.0, 2.0, -3.0) * scale * 10.0;
        let shapes = [
            TraceShape::Sphere(Sphere::new(center, scale).unwrap()),
            TraceShape::Lens(
                LensSolid::new(
                    1.0 / (3.0 * scale),
                    -1.0 / (3.0 * scale),
                    0.6 * scale,
                    scale,
                    center,
                    rng.direction(),
                )
                .unwrap(),
            ),
            TraceShape::Lens(
                LensSolid::new(
                    1.0 / (3.0 * scale),
                    0.0,
                    0.4 * scale,
                    scale,
                    center,
                    rng.direction(),
                )
                .unwrap(),
            ),
            TraceShape::Lens(
                LensSolid::new(0.0, 0.0, 0.4 * scale, scale, center, rng.direction()).unwrap(),
            ),
        ];
        for shape in shapes {
            let scene = scene_of(shape);
            let mut hits = 0;
            for _ in 0..4000 {
                let origin = center + rng.direction() * scale * 4.0;
                let aim = center + rng.direction() * scale * 0.5;
                let Some(hit) = scene.intersect(&origin, &(aim - origin)) else {
                    continue;
                };
                hits += 1;
                for _ in 0..8 {
                    let w = rng.direction();
                    let o2 = hit.spawn_origin(&w);
                    let next = scene.intersect(&o2, &w);
                    if w.dot(&hit.normal) > 0.0 {
                        assert!(next.is_none(), "scale {scale}: outward ray re-hit {next:?}");
                    } else {
                        // Convex: the only hit is the exit on the far side, and it is
                        // not the surface just left (chords here exceed 1e-6·scale
                        // unless the ray grazes within 1e-6 rad of the tangent plane).
                        let next = next.unwrap_or_else(|| {
                            panic!("scale {scale}: inward ray escaped from {o2:?} along {w:?}")
                        });
                        assert!(!next.entering(&w));
                        let grazing = -w.dot(&hit.normal) < 1e-6;
                        assert!(
                            grazing || next.t > 1e-9 * scale,
                            "scale {scale}: self-hit at t = {}",
                            next.t
                        );
                    }
                }
            }
            assert!(hits > 1000, "{hits}");
        }
    }
}

/// Frozen bad cases, as literal floats: rays exactly through the shared edges and
/// the vertices of an octahedron (exactly representable), from inside and outside.
#[test]
fn bad_cases_through_edges_and_vertices() {
    let pos = vec![
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(-1.0, 0.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
        Vec3::new(0.0, -1.0, 0.0),
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(0.0, 0.0, -1.0),
    ];
    let tris = vec![
        [0, 2, 4],
        [2, 1, 4],
        [1, 3, 4],
        [3, 0, 4],
        [2, 0, 5],
        [1, 2, 5],
        [3, 1, 5],
        [0, 3, 5],
    ];
    let mesh = Mesh::new(pos, tris).unwrap();
    let scene = scene_of(TraceShape::Mesh(TriangleMesh::new(&mesh, None).unwrap()));
    let cases: [([f64; 3], [f64; 3], f64); 6] = [
        // From the centre through an edge midpoint (0.5, 0.5, 0): t = √0.5.
        ([0.0, 0.0, 0.0], [1.0, 1.0, 0.0], 0.5f64.sqrt()),
        // From the centre through a vertex.
        ([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 1.0),
        // From outside straight down the edge x = y, z = 0 … (0.5, 0.5, 5) → −z.
        ([0.5, 0.5, 5.0], [0.0, 0.0, -1.0], 5.0),
        // From outside exactly onto a vertex, along the axis.
        ([0.0, 0.0, -3.0], [0.0, 0.0, 1.0], 2.0),
        // From outside, in the plane z = 0, onto the edge midpoint (0.5, 0.5, 0).
        ([2.0, 2.0, 0.0], [-1.0, -1.0, 0.0], 1.5 * 2f64.sqrt()),
        // Through the face centre of the first face from far away.
        (
            [1e5, 1e5, 1e5],
            [-1.0, -1.0, -1.0],
            (3.0f64 * 1e10).sqrt() - (1.0f64 / 3.0).sqrt(),
        ),
    ];
    for (o, d, t) in cases {
        let hit = scene.intersect(&Vec3::from(o), &Vec3::from(d));
        let hit = hit.unwrap_or_else(|| panic!("{o:?} → {d:?} missed"));
        assert!(
            (hit.t - t).abs() <= 1e-12 * t.max(1.0),
            "{o:?} → {d:?}: t = {} not {t}",
            hit.t
        );
    }
}

/// Inward-wound closed meshes are re-wound: the geometric normal points out.
#[test]
fn inward_wound_meshes_are_rewound() {
    let mut rng = Rng(5);
    let mesh = icosphere(2, 0.0, 1.0, Vec3::zeros(), &mut rng);
    let inverted: Vec<[u32; 3]> = mesh
        .triangles()
        .iter()
        .map(|&[a, b, c]| [a, c, b])
        .collect();
    let inverted = Mesh::new(mesh.positions().to_vec(), inverted).unwrap();
    for (m, flipped) in [(&mesh, false), (&inverted, true)] {
        let tm = TriangleMesh::new(m, None).unwrap();
        assert_eq!(tm.was_flipped(), flipped);
        let scene = scene_of(TraceShape::Mesh(tm));
        let hit = scene
            .intersect(&Vec3::new(0.0, 0.0, 5.0), &Vec3::new(0.0, 0.0, -1.0))
            .unwrap();
        assert!(hit.normal.z > 0.9 && hit.entering(&Vec3::new(0.0, 0.0, -1.0)));
    }
}

// --- physics -------------------------------------------------------------------------------

use lensfit::envmap::Environment;
use lensfit::render::camera::Camera;
use lensfit::render::raytrace::{PathEnd, RenderSettings, TraceOptions, render, trace};
use lensfit::render::scene::CameraSpec;

fn camera(position: Vec3, size: u32, fov_y_deg: f64) -> Camera {
    Camera::new(&CameraSpec {
        position,
        look_at: Vec3::zeros(),
        up: Vec3::y(),
        fov_y_deg,
        width: size,
        height: size,
    })
}

fn sphere_scene(center: Vec3, radius: f64, ior: f64) -> TraceScene {
    TraceScene {
        objects: vec![TraceObject {
            shape: TraceShape::Sphere(Sphere::new(center, radius).unwrap()),
            material: Material::glass(ior).unwrap(),
        }],
        ..TraceScene::default()
    }
}

/// The closed-form exit direction of a ray through a ball of index `n`: it turns by
/// `2(θi − θt)` toward the centre, in the plane of the ray and the centre, with
/// `sin θi = b/R` (`b` the impact parameter) and `sin θt = sin θi / n`.
fn ball_exit(origin: Vec3, dir: Vec3, center: Vec3, radius: f64, n: f64) -> Vec3 {
    let d = dir.normalize();
    let to_c = center - origin;
    let perp = to_c - d * to_c.dot(&d);
    let b = perp.norm();
    if b == 0.0 {
        return d;
    }
    let e = perp / b;
    let theta_i = (b / radius).asin();
    let theta_t = ((b / radius) / n).asin();
    let turn = 2.0 * (theta_i - theta_t);
    d * turn.cos() + e * turn.sin()
}

/// A glass ball traced per pixel matches the analytic two-refraction ball: every
/// pixel that meets it leaves after exactly two interactions, in the closed-form
/// direction, to 1e-10 rad.
#[test]
fn traced_ball_matches_the_closed_form_per_pixel() {
    let env = Environment::default();
    for n in [1.33, 1.5, 2.4] {
        let center = Vec3::new(0.1, -0.05, 0.0);
        let scene = sphere_scene(center, 1.0, n);
        let cam = camera(Vec3::new(0.0, 0.0, 5.0), 96, 30.0);
        let mut worst = 0.0f64;
        let mut pixels = 0;
        for j in 0..cam.height {
            for i in 0..cam.width {
                let d = cam.pixel_direction(f64::from(i) + 0.5, f64::from(j) + 0.5);
                let r = trace(&scene, &env, cam.origin, d, &TraceOptions::default());
                if r.interactions == 0 {
                    assert!((r.final_direction - d).norm() < 1e-15);
                    continue;
                }
                assert_eq!((r.interactions, r.end), (2, PathEnd::Environment));
                let want = ball_exit(cam.origin, d, center, 1.0, n);
                worst = worst.max((r.final_direction - want).norm());
                pixels += 1;
            }
        }
        assert!(pixels > 2000, "{pixels}");
        assert!(worst < 1e-10, "n = {n}: worst deviation {worst:e} rad");
    }
}

/// `ior = 1` makes the glass vanish in both modes: the exit direction is the camera
/// direction to rounding and the colour the environment's.
#[test]
fn unit_ior_makes_objects_vanish() {
    let env = Environment::default();
    let mut rng = Rng(3);
    let mesh = icosphere(3, 0.1, 1.0, Vec3::zeros(), &mut rng);
    let shapes = [
        TraceShape::Sphere(Sphere::new(Vec3::zeros(), 1.0).unwrap()),
        TraceShape::Lens(
            LensSolid::new(
                1.0 / 3.0,
                -1.0 / 3.0,
                0.6,
                1.0,
                Vec3::zeros(),
                Vec3::new(0.2, 0.1, -1.0),
            )
            .unwrap(),
        ),
        TraceShape::Mesh(TriangleMesh::new(&mesh, None).unwrap()),
    ];
    for shape in shapes {
        let scene = TraceScene {
            objects: vec![TraceObject {
                shape,
                material: Material::glass(1.0).unwrap(),
            }],
            ..TraceScene::default()
        };
        let cam = camera(Vec3::new(0.3, 0.2, 5.0), 48, 30.0);
        for fresnel in [false, true] {
            let options = TraceOptions {
                fresnel,
                ..TraceOptions::default()
            };
            let mut hits = 0;
            for j in 0..cam.height {
                for i in 0..cam.width {
                    let d = cam.pixel_direction(f64::from(i) + 0.5, f64::from(j) + 0.5);
                    let r = trace(&scene, &env, cam.origin, d, &options);
                    hits += usize::from(r.interactions > 0);
                    let angle =
                        lensfit::render::score::angle_between(r.final_direction.into(), d.into())
                            .unwrap();
                    assert!(angle < 1e-14, "angle {angle:e}");
                    let want = env.sample(glam::Vec3::new(d.x as f32, d.y as f32, d.z as f32));
                    assert!(
                        (r.color - want).abs().max_element() < 1e-6,
                        "{:?} vs {want:?}",
                        r.color
                    );
                }
            }
            assert!(hits > 300, "{hits}");
        }
    }
}

/// A glass ball 1e-5 and 1e5 units across, with the camera scaled alike, renders the
/// same image as at unit scale: directions to 1e-9 rad, colours to 1e-4.
#[test]
fn scaled_scenes_render_the_same_image() {
    let env = Environment::default();
    let settings = RenderSettings {
        spp: 4,
        trace: TraceOptions {
            fresnel: true,
            ..TraceOptions::default()
        },
    };
    let base_center = Vec3::new(0.2, -0.1, 0.3);
    let image = |scale: f64| {
        let scene = sphere_scene(base_center * scale, scale, 1.5);
        let cam = Camera::new(&CameraSpec {
            position: Vec3::new(0.5, 0.4, 5.0) * scale,
            look_at: base_center * scale,
            up: Vec3::y(),
            fov_y_deg: 30.0,
            width: 48,
            height: 48,
        });
        render(&scene, &env, &cam, &settings)
    };
    let unit = image(1.0);
    assert!(unit.interactions.iter().filter(|&&n| n >= 2).count() > 400);
    for scale in [1e-5, 1e5] {
        let scaled = image(scale);
        assert_eq!(scaled.interactions, unit.interactions, "scale {scale}");
        for (a, b) in scaled.directions.iter().zip(&unit.directions) {
            let angle = lensfit::render::score::angle_between((*a).into(), (*b).into()).unwrap();
            assert!(angle < 1e-9, "scale {scale}: {angle:e} rad");
        }
        for (a, b) in scaled.color.iter().zip(&unit.color) {
            assert!(
                (*a - *b).abs().max_element() < 1e-4,
                "scale {scale}: {a:?} vs {b:?}"
            );
        }
    }
}

/// The analytic `lens` solid and its tessellation (`mesh::gen::lens`, smooth shading
/// normals) agree up to tessellation error: exit directions per pixel, on pixels
/// where both paths cross exactly two surfaces, and the error falls as the
/// tessellation is refined (second order: ×4 rings → well over ×4 smaller).
#[test]
fn analytic_lens_and_its_tessellation_agree() {
    use lensfit::mesh::r#gen::{LensSpec, lens};
    let env = Environment::default();
    let spec = LensSpec {
        rho1: 1.0 / 3.0,
        rho2: -1.0 / 3.0,
        thickness: 0.6,
        aperture: 1.0,
    };
    let analytic = TraceScene {
        objects: vec![TraceObject {
            shape: TraceShape::Lens(
                LensSolid::new(
                    spec.rho1,
                    spec.rho2,
                    spec.thickness,
                    spec.aperture,
                    Vec3::zeros(),
                    Vec3::z(),
                )
                .unwrap(),
            ),
            material: glass(),
        }],
        ..TraceScene::default()
    };
    // Looking along +z from below, so light meets cap 1 (at z < 0) first.
    let cam = Camera::new(&CameraSpec {
        position: Vec3::new(0.0, 0.0, -5.0),
        look_at: Vec3::zeros(),
        up: Vec3::y(),
        fov_y_deg: 30.0,
        width: 64,
        height: 64,
    });
    let mut errors = Vec::new();
    for (rings, segments) in [(16, 64), (64, 256)] {
        let mesh = lens(&spec, rings, segments).unwrap();
        let tessellated = TraceScene {
            objects: vec![TraceObject {
                shape: TraceShape::Mesh(TriangleMesh::new(&mesh, None).unwrap()),
                material: glass(),
            }],
            ..TraceScene::default()
        };
        let mut angles = Vec::new();
        for j in 0..cam.height {
            for i in 0..cam.width {
                let d = cam.pixel_direction(f64::from(i) + 0.5, f64::from(j) + 0.5);
                let a = trace(&analytic, &env, cam.origin, d, &TraceOptions::default());
                let b = trace(&tessellated, &env, cam.origin, d, &TraceOptions::default());
                if a.interactions == 2 && b.interactions == 2 {
                    let angle = lensfit::render::score::angle_between(
                        a.final_direction.into(),
                        b.final_direction.into(),
                    )
                    .unwrap();
                    angles.push(angle.to_degrees());
                }
            }
        }
        let stats = lensfit::render::score::AngleStats::from_degrees(angles).unwrap();
        eprintln!(
            "lens tessellated {rings}×{segments}: mean {:.5}° p95 {:.5}° max {:.5}° over {} px",
            stats.mean_deg, stats.p95_deg, stats.max_deg, stats.count
        );
        errors.push(stats);
    }
    assert!(errors[0].count > 1500);
    // 64 rings × 256 segments: well under the 0.05° the references demand.
    assert!(errors[1].p95_deg < 0.02, "{:?}", errors[1]);
    assert!(errors[1].mean_deg * 4.0 < errors[0].mean_deg, "{errors:?}");
}

/// Fresnel pruning: dropping branches whose weight falls below the default
/// threshold changes the frame by far less than the reference noise (≈ 1.8 sRGB code
/// values RMS): against a 1000× stricter threshold, under 0.05 codes RMS and under one
/// code anywhere, on a ball (internal bounces) and a lens (rim and cap reflections).
#[test]
fn fresnel_pruning_costs_far_below_the_reference_noise() {
    use lensfit::envmap::color::linear_to_srgb;
    use lensfit::render::raytrace::DEFAULT_MIN_WEIGHT;
    let env = Environment::default();
    let scenes = [
        sphere_scene(Vec3::zeros(), 1.0, 1.5),
        TraceScene {
            objects: vec![TraceObject {
                shape: TraceShape::Lens(
                    LensSolid::new(
                        1.0 / 3.0,
                        -1.0 / 3.0,
                        0.6,
                        1.0,
                        Vec3::zeros(),
                        Vec3::new(0.3, 0.0, -1.0),
                    )
                    .unwrap(),
                ),
                material: glass(),
            }],
            ..TraceScene::default()
        },
    ];
    let cam = camera(Vec3::new(0.0, 0.0, 5.0), 64, 30.0);
    for scene in &scenes {
        let frame = |min_weight: f32| {
            let settings = RenderSettings {
                spp: 4,
                trace: TraceOptions {
                    fresnel: true,
                    min_weight,
                    ..TraceOptions::default()
                },
            };
            render(scene, &env, &cam, &settings)
        };
        let (pruned, exact) = (frame(DEFAULT_MIN_WEIGHT), frame(DEFAULT_MIN_WEIGHT * 1e-3));
        let (mut sum, mut worst, mut n) = (0.0f64, 0.0f64, 0usize);
        for (a, b) in pruned.color.iter().zip(&exact.color) {
            for c in 0..3 {
                let d = 255.0 * f64::from(linear_to_srgb(a[c]) - linear_to_srgb(b[c]));
                sum += d * d;
                worst = worst.max(d.abs());
                n += 1;
            }
        }
        let rms = (sum / n as f64).sqrt();
        eprintln!("pruning at {DEFAULT_MIN_WEIGHT:e}: {rms:.4} codes RMS, {worst:.3} max");
        assert!(rms < 0.05 && worst < 1.0, "rms {rms}, max {worst}");
    }
}

/// Opaque objects are Phong-shaded under the scene's lights like the rasterizer
/// shades them, and seen through glass of index 1 exactly as without it.
#[test]
fn opaque_objects_are_phong_shaded_and_seen_through_glass() {
    use lensfit::render::scene::Opaque;
    use lensfit::render::shade::{Lighting, phong};
    let env = Environment::default();
    let lighting = Lighting {
        lights: vec![(
            glam::Vec3::new(0.3, 0.5, 1.0).normalize(),
            glam::Vec3::splat(0.8),
        )],
        ambient: glam::Vec3::splat(0.1),
    };
    let matte = Opaque {
        color: [0.8, 0.3, 0.2],
        specular: 0.5,
        shininess: 20.0,
    };
    let opaque = || TraceObject {
        shape: TraceShape::Sphere(Sphere::new(Vec3::new(0.0, 0.0, -3.0), 1.0).unwrap()),
        material: Material::phong(matte).unwrap(),
    };
    let alone = TraceScene {
        objects: vec![opaque()],
        lighting: lighting.clone(),
    };
    let behind_glass = TraceScene {
        objects: vec![
            opaque(),
            TraceObject {
                shape: TraceShape::Sphere(Sphere::new(Vec3::new(0.0, 0.0, 0.5), 1.0).unwrap()),
                material: Material::glass(1.0).unwrap(),
            },
        ],
        lighting: lighting.clone(),
    };
    let cam = camera(Vec3::new(0.0, 0.0, 5.0), 32, 30.0);
    let mut seen = 0;
    for j in 0..cam.height {
        for i in 0..cam.width {
            let d = cam.pixel_direction(f64::from(i) + 0.5, f64::from(j) + 0.5);
            let a = trace(&alone, &env, cam.origin, d, &TraceOptions::default());
            let b = trace(
                &behind_glass,
                &env,
                cam.origin,
                d,
                &TraceOptions {
                    fresnel: true,
                    ..TraceOptions::default()
                },
            );
            if a.end == PathEnd::Opaque(0) {
                seen += 1;
                let hit = alone.intersect(&cam.origin, &d).unwrap();
                let n = glam::Vec3::new(
                    hit.normal.x as f32,
                    hit.normal.y as f32,
                    hit.normal.z as f32,
                );
                let v = -glam::Vec3::new(d.x as f32, d.y as f32, d.z as f32);
                assert!(
                    (a.color - phong(&matte, &lighting, n, v))
                        .abs()
                        .max_element()
                        < 1e-6
                );
                assert_eq!(b.end, PathEnd::Opaque(0));
            }
            assert!(
                (a.color - b.color).abs().max_element() < 1e-5,
                "{:?} vs {:?}",
                a.color,
                b.color
            );
        }
    }
    assert!(seen > 100, "{seen}");
}

/// Frames do not depend on the schedule: one worker thread and three give the same
/// bits, Fresnel branching and BVH meshes included.
#[test]
fn frames_are_identical_on_any_number_of_threads() {
    let env = Environment::default();
    let mut rng = Rng(17);
    let mesh = icosphere(3, 0.05, 0.6, Vec3::new(0.5, 0.0, 0.0), &mut rng);
    let scene = TraceScene {
        objects: vec![
            TraceObject {
                shape: TraceShape::Mesh(TriangleMesh::new(&mesh, None).unwrap()),
                material: glass(),
            },
            TraceObject {
                shape: TraceShape::Sphere(Sphere::new(Vec3::new(-0.7, 0.2, 0.0), 0.5).unwrap()),
                material: Material::tinted_glass(1.4, [0.9, 0.8, 1.0]).unwrap(),
            },
        ],
        ..TraceScene::default()
    };
    let cam = camera(Vec3::new(0.0, 0.0, 5.0), 40, 30.0);
    let settings = RenderSettings {
        spp: 4,
        trace: TraceOptions {
            fresnel: true,
            ..TraceOptions::default()
        },
    };
    let on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| render(&scene, &env, &cam, &settings))
    };
    let (one, three) = (on(1), on(3));
    assert!(one.interactions.iter().any(|&n| n > 0));
    assert_eq!(one, three);
}
