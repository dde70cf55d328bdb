use glam::Vec3 as V3;

use super::*;
use crate::mesh::{Mesh, NormalOptions, shading_normals};
use crate::render::scene::CameraSpec;

/// Deferred shading normals are those of an eagerly added object, bit for bit, for
/// deferred runs first, last and between stored ones, and the stored runs around them
/// keep theirs.
#[test]
fn deferred_normals_equal_the_eager_ones() {
    use crate::mesh::r#gen::{self, LensSpec};
    let lens = r#gen::lens(
        &LensSpec {
            rho1: 0.6,
            rho2: -0.4,
            thickness: 0.8,
            aperture: 1.0,
        },
        8,
        24,
    )
    .unwrap();
    let ball = r#gen::sphere(0.7, 10, 20).unwrap();
    let opts = NormalOptions::default();
    let normals = |m: &Mesh| shading_normals(m, &opts).unwrap();
    let fragments = |g: &Geometry| -> Vec<V3> {
        (0..g.triangle_count() as u32)
            .flat_map(|t| {
                [[1.0, 0.0, 0.0], [0.2, 0.3, 0.5], [0.0, 0.0, 1.0]].map(|bary| {
                    g.shading_normal(&Fragment {
                        triangle: t,
                        object: 0,
                        domain: 0,
                        bary,
                        depth: 1.0,
                    })
                })
            })
            .collect()
    };
    let meshes = [&lens, &ball, &lens];
    let mut eager = Geometry::new();
    for (i, m) in meshes.iter().enumerate() {
        eager
            .add(m.positions(), m.triangles(), &normals(m), i as u32, &[])
            .unwrap();
    }
    let want = fragments(&eager);
    for deferred in [
        [true, false, false],
        [false, true, false],
        [false, true, true],
    ] {
        let mut g = Geometry::new();
        for (i, (m, d)) in meshes.iter().zip(deferred).enumerate() {
            if d {
                g.add_deferred(m.positions(), m.triangles(), &opts, i as u32, &[])
                    .unwrap();
            } else {
                g.add(m.positions(), m.triangles(), &normals(m), i as u32, &[])
                    .unwrap();
            }
        }
        assert_eq!(fragments(&g), want, "{deferred:?}");
        assert_eq!(g.face_normals, eager.face_normals);
    }
}

fn camera(w: u32, h: u32) -> Camera {
    Camera::new(&CameraSpec {
        position: Vec3::new(0.0, 0.0, 5.0),
        look_at: Vec3::zeros(),
        up: Vec3::y(),
        fov_y_deg: 40.0,
        width: w,
        height: h,
    })
}

fn quad(corners: [Vec3; 4]) -> (Vec<Vec3>, Vec<[u32; 3]>, Vec<[Vec3; 3]>) {
    let n = (corners[1] - corners[0])
        .cross(&(corners[2] - corners[0]))
        .normalize();
    (
        corners.to_vec(),
        vec![[0, 1, 2], [0, 2, 3]],
        vec![[n; 3], [n; 3]],
    )
}

/// Every pixel of a frame covered by a tilted plane gets the analytic depth of the
/// camera ray's hit with that plane: perspective-correct interpolation.
#[test]
fn depth_and_barycentrics_are_perspective_correct() {
    let cam = camera(64, 48);
    // A plane tilted 60° about the x axis, much larger than the view.
    let c = [
        Vec3::new(-20.0, -20.0, -15.0),
        Vec3::new(20.0, -20.0, -15.0),
        Vec3::new(20.0, 20.0, 8.0),
        Vec3::new(-20.0, 20.0, 8.0),
    ];
    let (p, t, n) = quad(c);
    let mut g = Geometry::new();
    g.add(&p, &t, &n, 7, &[]).unwrap();
    let normal = (c[1] - c[0]).cross(&(c[2] - c[0])).normalize();
    let mut out = vec![(0.0f64, 0u32, [0f32; 3], 0u32); 64 * 48];
    rasterize(
        &g,
        &cam,
        &[(0.5, 0.5)],
        &RasterOptions::default(),
        &mut out,
        |px, s, f| {
            let f = f.expect("plane covers the frame");
            assert_eq!(f.object, 7);
            // Analytic hit along the pixel's ray.
            let d = cam.pixel_direction(s.film.0, s.film.1);
            let tt = (c[0] - cam.origin).dot(&normal) / d.dot(&normal);
            let hitp = cam.origin + d * tt;
            let depth = (hitp - cam.origin).dot(&cam.forward);
            // Tolerance: the part of the plane behind the camera is clipped at near = 1e-6,
            // which puts clipped vertices ~1e7 pixels off screen; f64 edge functions then
            // keep ~9 digits, far beyond the f32 the shading uses.
            assert!(
                (f.depth - depth).abs() < 1e-7 * depth,
                "{} {}",
                f.depth,
                depth
            );
            let entry = g.entry_point(f);
            assert!((entry - hitp).norm() < 1e-4 * depth, "{entry} {hitp}");
            // Barycentrics reproduce the hit point.
            let tri = g.triangles[f.triangle as usize].map(|i| g.positions[i as usize]);
            let q = tri[0] * f64::from(f.bary[0])
                + tri[1] * f64::from(f.bary[1])
                + tri[2] * f64::from(f.bary[2]);
            assert!((q - hitp).norm() < 1e-4 * depth, "{q} {hitp}");
            *px = (f.depth, f.triangle, f.bary, px.3 + 1);
        },
    )
    .unwrap();
    assert!(out.iter().all(|p| p.3 == 1));
}

/// Two triangles sharing an edge, and a fan around a vertex: every sample is covered
/// exactly once (top-left rule), at many sub-pixel offsets.
#[test]
fn shared_edges_cover_each_sample_once() {
    let cam = camera(40, 40);
    let mut g = Geometry::new();
    // A fan of 7 triangles around an off-centre vertex, covering a square.
    let centre = Vec3::new(0.13, -0.07, 0.0);
    let ring: Vec<Vec3> = (0..7)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 7.0;
            Vec3::new(1.2 * a.cos(), 1.2 * a.sin(), 0.0)
        })
        .collect();
    let mut pos = vec![centre];
    pos.extend(&ring);
    let tris: Vec<[u32; 3]> = (0..7).map(|k| [0, 1 + k, 1 + (k + 1) % 7]).collect();
    let norms = vec![[Vec3::z(); 3]; 7];
    g.add(&pos, &tris, &norms, 0, &[]).unwrap();
    let offsets = crate::render::camera::sample_offsets(16);
    let mut hits = vec![[0u8; 16]; 40 * 40];
    // Rasterise each triangle on its own and count how often each sample is covered.
    for k in 0..7 {
        let mut gk = Geometry::new();
        gk.add(&pos, &tris[k..k + 1], &norms[k..k + 1], 0, &[])
            .unwrap();
        rasterize(
            &gk,
            &cam,
            &offsets,
            &RasterOptions {
                tile: 8,
                ..Default::default()
            },
            &mut hits,
            |px, s, f| {
                if f.is_some() {
                    px[s.sample] += 1;
                }
            },
        )
        .unwrap();
    }
    // Inside the polygon every sample is hit exactly once; outside never more than once.
    let mut covered = 0;
    for (i, h) in hits.iter().enumerate() {
        for (s, &c) in h.iter().enumerate() {
            assert!(c <= 1, "pixel {i} sample {s} hit {c} times");
            covered += c as usize;
        }
    }
    assert!(covered > 1000, "{covered}");
    // Samples well inside the fan (near its centre) are all covered.
    let (cx, cy) = cam.project(&cam.to_camera(&centre));
    let (ix, iy) = (cx as usize, cy as usize);
    for dy in 0..3 {
        for dx in 0..3 {
            assert!(
                hits[(iy - 1 + dy) * 40 + ix - 1 + dx]
                    .iter()
                    .all(|&c| c == 1)
            );
        }
    }
}

/// The nearer of two overlapping objects wins; an excluded object is invisible; a
/// triangle crossing the near plane is clipped, not dropped or inverted.
#[test]
fn z_test_exclusion_and_near_clipping() {
    let cam = camera(32, 32);
    let (p1, t1, n1) = quad([
        Vec3::new(-5.0, -5.0, 0.0),
        Vec3::new(5.0, -5.0, 0.0),
        Vec3::new(5.0, 5.0, 0.0),
        Vec3::new(-5.0, 5.0, 0.0),
    ]);
    let (p2, t2, n2) = quad([
        Vec3::new(-0.5, -0.5, 1.0),
        Vec3::new(0.5, -0.5, 1.0),
        Vec3::new(0.5, 0.5, 1.0),
        Vec3::new(-0.5, 0.5, 1.0),
    ]);
    let mut g = Geometry::new();
    g.add(&p2, &t2, &n2, 1, &[]).unwrap();
    g.add(&p1, &t1, &n1, 0, &[]).unwrap();
    let run = |opts: RasterOptions| {
        let mut out = vec![u32::MAX; 32 * 32];
        rasterize(&g, &cam, &[(0.5, 0.5)], &opts, &mut out, |px, _, f| {
            *px = f.map_or(u32::MAX, |f| f.object)
        })
        .unwrap();
        out
    };
    let all = run(RasterOptions::default());
    assert_eq!(all[16 * 32 + 16], 1);
    assert_eq!(all[2 * 32 + 2], 0);
    let ex = run(RasterOptions {
        exclude_object: Some(1),
        ..Default::default()
    });
    assert_eq!(ex[16 * 32 + 16], 0);

    // A floor crossing the camera plane: the visible part must be rendered with
    // correct depths.
    let floor = [
        Vec3::new(-50.0, -1.0, -50.0),
        Vec3::new(50.0, -1.0, -50.0),
        Vec3::new(50.0, -1.0, 50.0),
        Vec3::new(-50.0, -1.0, 50.0),
    ];
    let (pf, tf, nf) = quad(floor);
    let mut g = Geometry::new();
    g.add(&pf, &tf, &nf, 0, &[]).unwrap();
    let mut out = vec![None; 32 * 32];
    rasterize(
        &g,
        &cam,
        &[(0.5, 0.5)],
        &RasterOptions::default(),
        &mut out,
        |px, s, f| {
            *px = f.map(|f| (f.depth, s.film));
        },
    )
    .unwrap();
    let mut n = 0;
    for (i, p) in out.iter().enumerate() {
        let y = i / 32;
        if y >= 17 {
            let (depth, film) = p.expect("lower half sees the floor");
            let d = cam.pixel_direction(film.0, film.1);
            let t = -1.0 / d.y;
            let expect = (d * t).dot(&cam.forward);
            // Same tolerance and reason as in the tilted-plane test.
            assert!((depth - expect).abs() < 1e-7 * expect, "{depth} {expect}");
            n += 1;
        } else if y < 15 {
            assert!(p.is_none(), "upper half must see no floor");
        }
    }
    assert!(n > 400);
}

/// Regression: edge functions of the two triangles sharing an edge were evaluated from
/// different base vertices, so a pixel centre within rounding of the edge could fail
/// both (a crack: 5 interior pixels of a 256² view of the reference biconvex lens showed
/// the background). With canonical edges every pixel inside the silhouette of a closed
/// tessellated lens or sphere is covered, from several viewpoints.
#[test]
fn no_cracks_between_adjacent_triangles() {
    use crate::render::scene::{LensShape, Shape, SphereShape};
    let shapes = [
        Shape::Lens(LensShape {
            rho1: 1.0 / 3.0,
            rho2: -1.0 / 3.0,
            thickness: 0.6,
            aperture: 1.0,
            center: Vec3::zeros(),
            axis: Vec3::new(0.0, 0.0, -1.0),
        }),
        Shape::Sphere(SphereShape {
            center: Vec3::zeros(),
            radius: 1.0,
        }),
    ];
    for shape in &shapes {
        let (p, t, n) = crate::render::prepare::tessellate(shape, (48, 128)).unwrap();
        let mut g = Geometry::new();
        g.add(&p, &t, &n, 0, &[]).unwrap();
        for pos in [
            Vec3::new(0.0, 0.0, 5.0),
            Vec3::new(3.0, 2.0, 3.5),
            Vec3::new(-0.5, -4.0, 1.0),
        ] {
            let cam = Camera::new(&CameraSpec {
                position: pos,
                look_at: Vec3::zeros(),
                up: Vec3::y(),
                fov_y_deg: 30.0,
                width: 256,
                height: 256,
            });
            let mut covered = vec![false; 256 * 256];
            rasterize(
                &g,
                &cam,
                &[(0.5, 0.5)],
                &RasterOptions::default(),
                &mut covered,
                |px, _, f| {
                    *px = f.is_some();
                },
            )
            .unwrap();
            // Pixels whose four neighbours are all covered must be covered too: the
            // silhouette is convex, so an uncovered pixel inside it is a crack.
            for y in 1..255 {
                for x in 1..255 {
                    let c = |dx: isize, dy: isize| {
                        covered[(y as isize + dy) as usize * 256 + (x as isize + dx) as usize]
                    };
                    if c(-1, 0) && c(1, 0) && c(0, -1) && c(0, 1) {
                        assert!(c(0, 0), "crack at pixel ({x}, {y}) from {pos}");
                    }
                }
            }
            assert!(covered.iter().filter(|&&c| c).count() > 5000);
        }
    }
}

/// Back-face culling of a closed object changes nothing visible from outside (every
/// pixel keeps the same nearest triangle); declaring the wrong winding culls the front
/// and shows the far side; from inside the bounding box nothing is culled.
#[test]
fn culling_closed_objects_is_invisible() {
    use crate::render::scene::{Shape, SphereShape};
    let shape = Shape::Sphere(SphereShape {
        center: Vec3::zeros(),
        radius: 1.0,
    });
    let (p, t, n) = crate::render::prepare::tessellate(&shape, (24, 64)).unwrap();
    let run = |closure: Closure, eye: Vec3| {
        let mut g = Geometry::new();
        g.add(&p, &t, &n, 0, &[]).unwrap();
        g.set_closure(0, closure);
        let cam = Camera::new(&CameraSpec {
            position: eye,
            look_at: Vec3::new(0.0, 0.0, -0.1),
            up: Vec3::y(),
            fov_y_deg: 60.0,
            width: 64,
            height: 64,
        });
        let mut out = vec![(u32::MAX, 0.0); 64 * 64];
        rasterize(
            &g,
            &cam,
            &[(0.5, 0.5)],
            &RasterOptions::default(),
            &mut out,
            |px, _, f| {
                if let Some(f) = f {
                    *px = (f.triangle, f.depth);
                }
            },
        )
        .unwrap();
        out
    };
    let eye = Vec3::new(0.3, 0.4, 4.0);
    let open = run(Closure::Open, eye);
    assert!(open.iter().filter(|p| p.0 != u32::MAX).count() > 500);
    assert_eq!(run(Closure::Outward, eye), open);
    let wrong = run(Closure::Inward, eye);
    let mut farther = 0;
    for (a, b) in open.iter().zip(&wrong) {
        if a.0 != u32::MAX {
            assert!(b.1 >= a.1);
            farther += usize::from(b.1 > a.1 + 0.5);
        }
    }
    assert!(farther > 500, "{farther}");
    // Inside the bounding box (here inside the ball) nothing is culled.
    let inside = Vec3::new(0.0, 0.0, 0.5);
    assert_eq!(run(Closure::Outward, inside), run(Closure::Open, inside));
}

#[test]
fn bad_inputs_are_errors() {
    let mut g = Geometry::new();
    let p = vec![Vec3::zeros(), Vec3::x(), Vec3::y()];
    assert!(g.add(&p, &[[0, 1, 3]], &[[Vec3::z(); 3]], 0, &[]).is_err());
    assert!(g.add(&p, &[[0, 1, 2]], &[], 0, &[]).is_err());
    assert!(
        g.add(&p, &[[0, 1, 2]], &[[Vec3::z(); 3]], 0, &[1, 2])
            .is_err()
    );
    g.add(&p, &[[0, 1, 2]], &[[Vec3::z(); 3]], 0, &[]).unwrap();
    let cam = camera(4, 4);
    let mut small = vec![0u8; 3];
    assert!(
        rasterize(
            &g,
            &cam,
            &[(0.5, 0.5)],
            &RasterOptions::default(),
            &mut small,
            |_, _, _| {}
        )
        .is_err()
    );
}
