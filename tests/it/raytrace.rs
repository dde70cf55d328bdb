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
