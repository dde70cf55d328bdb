//! The renderer end to end: physics identities, the paper's Sec. 6 and Fig. 4, golden
//! images per model, the shared reference scenes' parsing, and the `lensfit render` CLI.

use std::path::Path;
use std::process::Command;

use lensfit::envmap::{CubeMap, Environment};
use lensfit::render::scene::{RefractionModel, RefuseFiles, Scene, SceneLimits};
use lensfit::render::score::{Mask, angle_between, psnr, unit_rgb8};
use lensfit::render::{Frame, Prepared, RenderOptions, render};

use crate::common;

fn scene(json: &str) -> Scene {
    Scene::from_json(json.as_bytes(), &SceneLimits::default(), &RefuseFiles)
        .unwrap_or_else(|e| panic!("scene does not parse: {e}\n{json}"))
}

/// A scene JSON with the camera at +5 z, a grid environment and the given objects.
fn scene_json(size: u32, objects: &str, model: RefractionModel, fresnel: bool, spp: u32) -> String {
    format!(
        r#"{{ "camera": {{"position": [0,0,5], "look_at": [0,0,0], "up": [0,1,0],
              "fov_y_deg": 30, "width": {size}, "height": {size}}},
            "environment": {{"kind": "grid", "resolution": 128}},
            "objects": [{objects}],
            "refraction": "{model}", "fresnel": {fresnel}, "spp": {spp} }}"#
    )
}

const SPHERE: &str = r#"{"shape": {"sphere": {"center": [0,0,0], "radius": 1}},
                          "material": {"glass": {"ior": IOR}}}"#;
const LENS: &str = r#"{"shape": {"lens": {"rho1": 0.3333333333333333, "rho2": -0.3333333333333333,
                          "thickness": 0.6, "aperture": 1.0, "center": [0,0,0], "axis": [0,0,-1]}},
                        "material": {"glass": {"ior": IOR}}}"#;

/// A squashed, tilted lens mesh as OBJ text: a glass mesh the renderer must fit.
fn mesh_object(ior: f64, offset: [f64; 3]) -> String {
    use lensfit::math::{Mat3, Vec3};
    let m = lensfit::mesh::r#gen::lens(
        &lensfit::mesh::r#gen::LensSpec {
            rho1: 0.5,
            rho2: -0.5,
            thickness: 0.5,
            aperture: 0.7,
        },
        16,
        48,
    )
    .unwrap();
    let rot = nalgebra::Rotation3::from_euler_angles(0.2, 0.3, 0.0).into_inner();
    let m = m
        .transformed(
            &(rot * Mat3::from_diagonal(&Vec3::new(1.0, 0.9, 1.0))),
            &Vec3::new(offset[0], offset[1], offset[2]),
            1.0,
        )
        .unwrap();
    let obj = lensfit::mesh::write::write_obj(&m);
    format!(
        r#"{{"shape": {{"mesh": {{"obj": {}}}}}, "material": {{"glass": {{"ior": {ior}}}}}}}"#,
        serde_json::to_string(&obj).unwrap()
    )
}

fn frame(scene: &Scene, directions: bool) -> Frame {
    render(
        scene,
        &RenderOptions {
            directions,
            ..RenderOptions::default()
        },
    )
    .unwrap_or_else(|e| panic!("render failed: {e}"))
}

fn max_abs_diff(a: &Frame, b: &Frame) -> f32 {
    a.color
        .iter()
        .zip(&b.color)
        .flat_map(|(p, q)| (0..3).map(move |k| (p[k] - q[k]).abs()))
        .fold(0.0, f32::max)
}

/// Models the raster pipeline renders (ray-traced has its own tests in `raytrace`).
const RASTER_MODELS: [RefractionModel; 5] = [
    RefractionModel::None,
    RefractionModel::KayGreenberg,
    RefractionModel::SingleInterface,
    RefractionModel::ParaxialLens,
    RefractionModel::ExactLens,
];

/// `ior = 1` makes glass vanish: the image equals the environment alone, in every model,
/// with Fresnel on and off. Tolerance 2e-5 in linear RGB: exit directions differ from the
/// camera ray by f32 rounding (~1e-7 rad), which moves a bilinear lookup by ~1e-5 at the
/// grid's sharpest edges; 8-bit output is 256× coarser.
#[test]
fn index_one_makes_glass_vanish_in_every_model() {
    let objects = [
        SPHERE.replace("IOR", "1.0").replace("[0,0,0]", "[0.9,0,0]"),
        LENS.replace("IOR", "1.0").replace("[0,0,0]", "[-0.9,0,0]"),
        mesh_object(1.0, [0.0, 0.9, 0.5]),
    ]
    .join(",");
    let empty = frame(
        &scene(&scene_json(48, "", RefractionModel::None, false, 1)),
        true,
    );
    for model in RASTER_MODELS {
        for fresnel in [false, true] {
            let s = scene(&scene_json(48, &objects, model, fresnel, 1));
            let f = frame(&s, true);
            let d = max_abs_diff(&empty, &f);
            assert!(
                d < 2e-5,
                "{model} fresnel={fresnel}: max colour difference {d}"
            );
            let dirs = f.directions.as_ref().unwrap();
            let cam = empty.directions.as_ref().unwrap();
            let worst = dirs
                .iter()
                .zip(cam)
                .map(|(a, b)| {
                    let a = a.map(f64::from);
                    let b = b.map(f64::from);
                    angle_between(a, b).unwrap_or(0.0)
                })
                .fold(0.0, f64::max);
            assert!(
                worst < 1e-5,
                "{model}: exit directions off the camera ray by {worst} rad"
            );
        }
    }
}

/// Paraxial converges to exact as the lens shrinks in view angle: a biconvex lens of fixed
/// curvatures (R = 3) cut to smaller apertures, framed the same way. Eq. 8 drops the
/// third-order (Seidel) terms, so the exit-direction error falls like the cube of the
/// aperture: each halving must cut the mean error by at least 5× (the measured ratio is
/// close to 8).
#[test]
fn paraxial_converges_to_exact_as_the_lens_shrinks() {
    let mut errors = Vec::new();
    for aperture in [1.0, 0.5, 0.25, 0.125] {
        let lens = LENS
            .replace("IOR", "1.5")
            .replace("\"aperture\": 1.0", &format!("\"aperture\": {aperture}"));
        // Keep the lens filling the same part of the frame.
        let fov = 2.0 * (1.2 * aperture / 5.0f64).atan().to_degrees();
        let json = scene_json(64, &lens, RefractionModel::ParaxialLens, false, 1)
            .replace("\"fov_y_deg\": 30", &format!("\"fov_y_deg\": {fov}"));
        let par = frame(&scene(&json), true);
        let exact = frame(
            &scene(&json).with_refraction(RefractionModel::ExactLens),
            true,
        );
        let cam = frame(&scene(&json).with_refraction(RefractionModel::None), true);
        let (p, e, c) = (
            par.directions.unwrap(),
            exact.directions.unwrap(),
            cam.directions.unwrap(),
        );
        let mut sum = 0.0;
        let mut n = 0usize;
        for ((p, e), c) in p.iter().zip(&e).zip(&c) {
            // Pixels where the exact trace bent the ray (it went through the lens).
            let bent = angle_between(e.map(f64::from), c.map(f64::from)).unwrap_or(0.0);
            if bent > 1e-6 {
                sum += angle_between(p.map(f64::from), e.map(f64::from)).unwrap_or(0.0);
                n += 1;
            }
        }
        assert!(
            n > 1500,
            "aperture {aperture}: only {n} pixels through the lens"
        );
        errors.push(sum / n as f64);
    }
    for w in errors.windows(2) {
        assert!(w[1] < w[0] / 5.0, "mean errors (rad) {errors:?}");
    }
    assert!(errors[3] < 1e-4, "mean errors (rad) {errors:?}");
}

/// A fitted glass mesh at a high index under the lens models, whose shading normals are
/// worked out only when a ray cannot leave (from within the frame's tiles, in parallel,
/// while other tiles run): small tiles on four threads give the one-thread frame bit for
/// bit, with and without Fresnel (which needs the normals everywhere).
#[test]
fn deferred_normals_render_the_same_on_any_number_of_threads() {
    for model in [RefractionModel::ExactLens, RefractionModel::ParaxialLens] {
        for fresnel in [false, true] {
            let s = scene(&scene_json(
                96,
                &mesh_object(2.4, [0.0, 0.0, 0.0]),
                model,
                fresnel,
                1,
            ));
            let on = |threads: usize| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap()
                    .install(|| {
                        render(
                            &s,
                            &RenderOptions {
                                tile: 8,
                                ..RenderOptions::default()
                            },
                        )
                        .unwrap()
                    })
            };
            let one = on(1);
            for _ in 0..3 {
                assert_eq!(one.color, on(4).color, "{model}, fresnel {fresnel}");
            }
        }
    }
}

/// Sec. 6: refraction through the environment pre-inverted about the lens plane equals the
/// direct lookup. For an axis-aligned mirror plane (a lens along z, a sphere straight ahead,
/// mirrored about the plane facing the camera) the inversion is a face permutation, exact
/// to rounding (≥ 55 dB on 8-bit sRGB). For a tilted lens, an off-centre sphere and a
/// fitted mesh the inverted map is resampled with a
/// texel-sized prefilter, so the images agree within that interpolation error: it must
/// shrink as the map gets finer (≥ 2 dB from 128² to 512² faces; measured 3–4) and stay
/// ≥ 30 dB at 128² (measured 32–41). Filtered look-ups (the default) stay above 30 dB too.
#[test]
fn via_reflection_equals_the_direct_path() {
    let tilted = LENS
        .replace("IOR", "1.5")
        .replace("[0,0,-1]", "[0.3,0.2,-1]");
    let exact_cases = [LENS.replace("IOR", "1.5"), SPHERE.replace("IOR", "1.5")];
    // An off-centre sphere: its mirror plane faces the camera, off the axes.
    let resampled = [
        tilted,
        SPHERE
            .replace("IOR", "1.5")
            .replace("[0,0,0]", "[0.5,0.3,0]"),
        mesh_object(1.5, [0.0, 0.0, 0.0]),
    ];
    let db_with = |object: &str, model: RefractionModel, res: u32, prefilter: bool| {
        let json = scene_json(64, object, model, false, 1)
            .replace("\"resolution\": 128", &format!("\"resolution\": {res}"))
            .replace("\"spp\"", &format!("\"prefilter\": {prefilter}, \"spp\""));
        let (direct, via) = common::direct_and_via_reflection(&scene(&json));
        common::frame_psnr(&direct, &via)
    };
    let db = |object: &str, model: RefractionModel, res: u32| db_with(object, model, res, false);
    for model in [RefractionModel::ParaxialLens, RefractionModel::ExactLens] {
        for object in &exact_cases {
            for prefilter in [false, true] {
                let exact = db_with(object, model, 128, prefilter);
                assert!(
                    exact >= 55.0,
                    "{model}, axis-aligned mirror, prefilter {prefilter}: {exact:.1} dB"
                );
            }
        }
        for object in &resampled {
            // The inversion's own interpolation error, on unfiltered look-ups.
            let coarse = db(object, model, 128);
            let fine = db(object, model, 512);
            eprintln!("{model}: via-reflection {coarse:.1} dB at 128², {fine:.1} dB at 512²");
            assert!(coarse >= 30.0, "{model}: {coarse:.1} dB at 128²");
            assert!(fine >= coarse + 2.0, "{model}: {coarse:.1} → {fine:.1} dB");
            // Filtered look-ups read the inverted map's own mip levels (rebuilt from its
            // resampled finest level). On this 64-pixel frame they read a level about as
            // coarse whatever the finest one, so their agreement does not grow with it
            // (measured 33–43 dB); it stays above the same bound.
            for res in [128, 512] {
                let filtered = db_with(object, model, res, true);
                eprintln!("{model}: filtered via-reflection {filtered:.1} dB at {res}²");
                assert!(
                    filtered >= 30.0,
                    "{model}, filtered: {filtered:.1} dB at {res}²"
                );
            }
        }
    }
    // Models without a lens have no lens plane to mirror about.
    let s = scene(&scene_json(
        16,
        &SPHERE.replace("IOR", "1.5"),
        RefractionModel::None,
        false,
        1,
    ));
    let r = render(
        &s,
        &RenderOptions {
            via_reflection: true,
            ..RenderOptions::default()
        },
    );
    assert!(matches!(
        r,
        Err(lensfit::Error::InvalidParameter {
            name: "via_reflection",
            ..
        })
    ));
}

/// Fig. 4 of the paper: a lens rendered through cube maps of 50, 100, 200 and 400 texels
/// per face, against the render through the 1024² map: PSNR grows with the resolution.
#[test]
fn fig4_psnr_grows_with_map_resolution() {
    let s = scene(&scene_json(
        128,
        &LENS.replace("IOR", "1.5"),
        RefractionModel::ParaxialLens,
        false,
        4,
    ));
    let full = CubeMap::grid(1024).unwrap();
    let opts = RenderOptions::default();
    let prepared = Prepared::new(&s, &opts).unwrap();
    let reference = prepared
        .with_environment(Environment::Cube(full.clone()))
        .render(&opts)
        .unwrap();
    let mut psnrs = Vec::new();
    for res in lensfit::envmap::FIG4_RESOLUTIONS {
        let map = full.resampled(res).unwrap();
        let f = Prepared::new(&s, &opts)
            .unwrap()
            .with_environment(Environment::Cube(map))
            .render(&opts)
            .unwrap();
        psnrs.push(common::frame_psnr(&reference, &f));
    }
    eprintln!("Fig. 4 PSNR at 50/100/200/400: {psnrs:?}");
    // Each doubling of the map resolution gains at least 2 dB (measured 3.5–4.3).
    for w in psnrs.windows(2) {
        assert!(
            w[1] > w[0] + 2.0,
            "PSNR by resolution 50/100/200/400: {psnrs:?}"
        );
    }
    assert!(psnrs[3] > 25.0, "{psnrs:?}");
}

/// Prefiltering: a glass ball minifies the environment behind it (and its rim most), so
/// at 1 sample per pixel unfiltered look-ups alias. Filtered over each sample's footprint
/// (the spread of the looked-up directions to its neighbours), the 1-spp frame comes close
/// to the 64-spp unfiltered one, the box-filtered truth, inside the ball: at least 8 dB
/// closer than the unfiltered 1-spp frame under each lens model (measured 33.9 against
/// 21.6 dB under `exact-lens`, 44.9 against 24.3 under `paraxial-lens`, 96² frame, 512²
/// map).
#[test]
fn prefiltering_keeps_a_minifying_ball_from_aliasing() {
    let ball = r#"{"shape": {"sphere": {"center": [0,0,0], "radius": 1}},
                   "material": {"glass": {"ior": 1.5}}}"#;
    // Pixels well inside the ball's silhouette (about 30 pixels in radius).
    let size = 96usize;
    let inside: Vec<bool> = (0..size * size)
        .flat_map(|i| {
            let (x, y) = ((i % size) as f64 + 0.5, (i / size) as f64 + 0.5);
            let r2 = (x - 48.0).powi(2) + (y - 48.0).powi(2);
            [r2 < 23.0 * 23.0; 3]
        })
        .collect();
    let disc_db = |a: &Frame, b: &Frame| {
        let (ra, rb) = (
            unit_rgb8(&a.srgb8()).unwrap(),
            unit_rgb8(&b.srgb8()).unwrap(),
        );
        let mask = Mask::new(size, size, inside.iter().step_by(3).copied().collect()).unwrap();
        psnr(&ra, &rb, &mask).unwrap().db
    };
    for model in [RefractionModel::ExactLens, RefractionModel::ParaxialLens] {
        let json = |prefilter: bool, spp: u32| {
            scene_json(size as u32, ball, model, false, spp)
                .replace("[0,0,5]", "[0,0,6]")
                .replace("\"resolution\": 128", "\"resolution\": 512")
                .replace("\"spp\"", &format!("\"prefilter\": {prefilter}, \"spp\""))
        };
        let truth = frame(&scene(&json(false, 64)), false);
        let unfiltered = disc_db(&truth, &frame(&scene(&json(false, 1)), false));
        let filtered = disc_db(&truth, &frame(&scene(&json(true, 1)), false));
        eprintln!(
            "{model}: 1 spp against 64 spp: {unfiltered:.1} dB unfiltered, {filtered:.1} filtered"
        );
        assert!(
            filtered > unfiltered + 8.0 && filtered > 30.0,
            "{model}: {unfiltered:.1} dB unfiltered, {filtered:.1} dB filtered"
        );
    }
}

/// Where every footprint is narrower than a texel (a coarse map seen through a
/// magnifying lens), filtered look-ups are the finest level's bilinear ones, bit for bit.
#[test]
fn prefiltering_leaves_a_magnified_view_unchanged() {
    for model in RASTER_MODELS {
        let json = |prefilter: bool| {
            scene_json(64, &LENS.replace("IOR", "1.5"), model, true, 1)
                .replace("\"resolution\": 128", "\"resolution\": 16")
                .replace("\"spp\"", &format!("\"prefilter\": {prefilter}, \"spp\""))
        };
        let on = frame(&scene(&json(true)), false);
        let off = frame(&scene(&json(false)), false);
        assert_eq!(on, off, "{model}");
    }
}

/// The `scene` environment shows an opaque object behind the glass through the glass:
/// with it the pixels at the lens centre see the red ball, with the plain grid they do not.
#[test]
fn scene_environment_shows_opaque_objects_through_glass() {
    let objects = format!(
        r#"{}, {{"shape": {{"sphere": {{"center": [0,0,-4], "radius": 1.5}}}},
                 "material": {{"opaque": {{"color": [0.9, 0.05, 0.05]}}}}}}"#,
        LENS.replace("IOR", "1.5")
    );
    let grid = scene_json(32, &objects, RefractionModel::ParaxialLens, false, 1);
    let with_scene = grid.replace(
        r#"{"kind": "grid", "resolution": 128}"#,
        r#"{"kind": "scene", "resolution": 64, "background": {"kind": "grid", "resolution": 128}}"#,
    );
    let a = frame(&scene(&grid), false);
    let b = frame(&scene(&with_scene), false);
    let centre = |f: &Frame| f.color[16 * 32 + 16];
    // Plain grid: the lens centre sees the environment straight behind (no red bias).
    let ca = centre(&a);
    let cb = centre(&b);
    assert!(
        cb[0] > 0.3 && cb[0] > 4.0 * cb[1],
        "scene env at the lens centre: {cb:?}"
    );
    assert!(
        ca[0] < 2.0 * ca[1] + 0.05,
        "grid env at the lens centre: {ca:?}"
    );
}

/// Golden images per model on small fixture scenes, compared by PSNR (≥ 40 dB on 8-bit
/// sRGB), never bytes. `LENSFIT_BLESS=1` rewrites the goldens (with a warning) instead.
#[test]
fn golden_images_per_model() {
    let scene_path = common::fixture("scenes/golden.json");
    let base = Scene::load_path(&scene_path, &SceneLimits::default()).unwrap();
    let bless = std::env::var("LENSFIT_BLESS").is_ok_and(|v| v == "1");
    for model in RASTER_MODELS {
        for fresnel in [false, true] {
            let name = format!("{}{}", model, if fresnel { "-fresnel" } else { "" });
            let f = frame(
                &base.clone().with_refraction(model).with_fresnel(fresnel),
                false,
            );
            let golden = common::fixture(&format!("golden/{name}.png"));
            if bless {
                std::fs::create_dir_all(golden.parent().unwrap()).unwrap();
                std::fs::write(&golden, f.png().unwrap()).unwrap();
                eprintln!("wrote {}", golden.display());
                continue;
            }
            let reference = decode_png(&golden);
            let got = unit_rgb8(&f.srgb8()).unwrap();
            let mask =
                Mask::new(f.width as usize, f.height as usize, vec![true; got.len()]).unwrap();
            let db = psnr(&reference, &got, &mask).unwrap().db;
            if db < 40.0 {
                let diff = golden.with_extension("got.png");
                std::fs::write(&diff, f.png().unwrap()).unwrap();
                panic!(
                    "{name}: {db:.1} dB against {} (render written to {})",
                    golden.display(),
                    diff.display()
                );
            }
        }
    }
}

fn decode_png(path: &Path) -> Vec<[f64; 3]> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let img = image::load_from_memory(&bytes).unwrap().to_rgb8();
    unit_rgb8(img.as_raw()).unwrap()
}

/// Every reference scene of the shared folder parses through the file resolver, and its
/// cube faces load.
#[test]
fn shared_reference_scenes_parse() {
    let Some(dir) = common::shared_file("renders") else {
        return;
    };
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        if !name.ends_with(".json") || name.contains(".meta") {
            continue;
        }
        let s = Scene::load_path(&path, &SceneLimits::default())
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(s.settings().refraction, RefractionModel::RayTraced);
        assert_eq!((s.camera().width, s.camera().height), (256, 256));
        lensfit::render::build_environment(s.environment()).unwrap();
        n += 1;
    }
    assert!(n >= 4, "{n} scenes");
}

fn lensfit() -> Command {
    Command::new(common::lensfit_bin())
}

/// Runs a `lensfit render` command that must succeed and returns the PNG it wrote to `png`.
fn rendered_png(cmd: &mut Command, png: &Path) -> image::RgbImage {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    image::load_from_memory(&std::fs::read(png).unwrap())
        .unwrap()
        .to_rgb8()
}

/// `lensfit render SCENE -o OUT.png --directions D.npy --spp N --refraction M` writes an
/// sRGB PNG of the scene's size and an H×W×3 float32 .npy of unit directions.
#[test]
fn cli_renders_a_scene_with_directions() {
    let dir = std::env::temp_dir().join(format!("lensfit-render-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("out.png");
    let npy = dir.join("dirs.npy");
    let img = rendered_png(
        lensfit()
            .arg("render")
            .arg(common::fixture("scenes/golden.json"))
            .args(["-o"])
            .arg(&png)
            .arg("--directions")
            .arg(&npy)
            .args(["--spp", "2", "--refraction", "exact-lens"]),
        &png,
    );
    let base = Scene::load_path(
        &common::fixture("scenes/golden.json"),
        &SceneLimits::default(),
    )
    .unwrap();
    assert_eq!(
        (img.width(), img.height()),
        (base.camera().width, base.camera().height)
    );
    let d: common::Npy<f32> = common::read_npy(&npy);
    assert_eq!(
        d.shape,
        vec![img.height() as usize, img.width() as usize, 3]
    );
    for v in d.data.chunks_exact(3) {
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        assert!((n - 1.0).abs() < 1e-5, "direction {v:?} is not unit");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A light probe as six half-float OpenEXR face files named by path in the scene: the
/// background keeps each face's linear colour (above 1 clipped only at the PNG), seen
/// along the camera's `−z` in face `nz`.
#[test]
fn cli_renders_an_exr_light_probe() {
    use lensfit::envmap::color::linear_to_srgb8;
    let dir = std::env::temp_dir().join(format!("lensfit-render-exr-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let colors = [
        [4.0f32, 0.5, 0.02],
        [0.1, 2.0, 0.3],
        [0.2, 0.2, 0.9],
        [0.7, 0.05, 0.05],
        [0.3, 0.6, 0.1],
        [0.25, 0.75, 3.0],
    ];
    let names = ["px", "nx", "py", "ny", "pz", "nz"];
    for (name, c) in names.iter().zip(colors) {
        exr::prelude::write_rgb_file(dir.join(format!("{name}.exr")), 8, 8, |_, _| {
            c.map(exr::prelude::f16::from_f32).into()
        })
        .unwrap();
    }
    let faces: Vec<String> = names
        .iter()
        .map(|n| format!(r#""{n}": "{n}.exr""#))
        .collect();
    let json = format!(
        r#"{{ "camera": {{"position": [0,0,5], "look_at": [0,0,0], "up": [0,1,0],
              "fov_y_deg": 30, "width": 32, "height": 32}},
            "environment": {{"kind": "cube", "faces": {{{}}}}},
            "objects": [{}], "refraction": "none" }}"#,
        faces.join(", "),
        SPHERE
            .replace("IOR", "1.5")
            .replace("\"radius\": 1", "\"radius\": 0.3")
    );
    std::fs::write(dir.join("scene.json"), json).unwrap();
    let png = dir.join("out.png");
    let img = rendered_png(
        lensfit()
            .arg("render")
            .arg(dir.join("scene.json"))
            .arg("-o")
            .arg(&png),
        &png,
    );
    let want = colors[5].map(linear_to_srgb8);
    let got = img.get_pixel(1, 1).0;
    assert!(
        got.iter().zip(want).all(|(&g, w)| g.abs_diff(w) <= 1),
        "{got:?} vs {want:?}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Bad input: a typed error naming the field, on stderr, with a non-zero exit.
#[test]
fn cli_rejects_bad_scenes_and_flags() {
    let dir = std::env::temp_dir().join(format!("lensfit-render-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.json");
    std::fs::write(
        &bad,
        scene_json(
            8,
            &SPHERE.replace("IOR", "1.5"),
            RefractionModel::None,
            false,
            1,
        )
        .replace("\"fov_y_deg\": 30", "\"fov_y_deg\": 200"),
    )
    .unwrap();
    let out = lensfit()
        .arg("render")
        .arg(&bad)
        .args(["-o"])
        .arg(dir.join("x.png"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("camera.fov_y_deg"), "{err}");

    let out = lensfit()
        .args(["render", "-o"])
        .arg(dir.join("x.png"))
        .args(["--refraction", "magic"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("paraxial-lens"));

    let missing = lensfit()
        .arg("render")
        .arg(dir.join("nope.json"))
        .args(["-o"])
        .arg(dir.join("x.png"))
        .output()
        .unwrap();
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("nope.json"));
    std::fs::remove_dir_all(&dir).ok();
}

/// With no scene, `lensfit render -o demo.png` draws the built-in demo.
#[test]
fn cli_renders_the_demo() {
    let dir = std::env::temp_dir().join(format!("lensfit-render-demo-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("demo.png");
    let img = rendered_png(
        lensfit()
            .args(["render", "--demo-size", "96x60", "--spp", "1", "-o"])
            .arg(&png),
        &png,
    );
    assert_eq!(img.dimensions(), (96, 60));
    // Not a blank frame: many distinct colours.
    let mut colours: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
    colours.sort_unstable();
    colours.dedup();
    assert!(colours.len() > 200, "{} colours", colours.len());
    std::fs::remove_dir_all(&dir).ok();
}

/// Angles (degrees) between two frames' exit directions over the pixels where `keep`
/// holds, sorted.
fn angles_deg(a: &Frame, b: &Frame, keep: impl Fn(usize) -> bool) -> Vec<f64> {
    let (da, db) = (
        a.directions.as_ref().unwrap(),
        b.directions.as_ref().unwrap(),
    );
    let mut v: Vec<f64> = (0..da.len())
        .filter(|&i| keep(i))
        .map(|i| {
            angle_between(da[i].map(f64::from), db[i].map(f64::from))
                .unwrap_or(0.0)
                .to_degrees()
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v
}

/// `exact-lens` is exact Snell through the lens's two caps; `ray-traced` is exact Snell
/// through the object. On an analytic `lens` shape and a `sphere` they must agree per
/// pixel away from the rim: mean < 1e-5°, 95th percentile < 2e-5° (measured 3e-7° and
/// 6e-6°: f32 output directions). On a tessellated lens mesh (64 rings × 192 segments)
/// exact-lens uses the lens fitted to the mesh and the tracer the smooth-shaded
/// triangles, so they agree up to tessellation error: mean < 0.005°, 95th percentile
/// < 0.006° (measured 0.0017° and 0.0020°).
#[test]
fn exact_lens_equals_ray_traced_up_to_tessellation() {
    let lens_mesh = {
        let m = lensfit::mesh::r#gen::lens(
            &lensfit::mesh::r#gen::LensSpec {
                rho1: 1.0 / 3.0,
                rho2: -1.0 / 3.0,
                thickness: 0.6,
                aperture: 1.0,
            },
            64,
            192,
        )
        .unwrap();
        let obj = lensfit::mesh::write::write_obj(&m);
        format!(
            r#"{{"shape": {{"mesh": {{"obj": {}}}}}, "material": {{"glass": {{"ior": 1.5}}}}}}"#,
            serde_json::to_string(&obj).unwrap()
        )
    };
    let cases = [
        (LENS.replace("IOR", "1.5"), 1e-5, 2e-5),
        (SPHERE.replace("IOR", "1.5"), 1e-5, 2e-5),
        (lens_mesh, 0.005, 0.006),
    ];
    for (object, mean_bound, p95_bound) in cases {
        let json = scene_json(64, &object, RefractionModel::ExactLens, false, 1);
        let exact = frame(&scene(&json), true);
        let traced = frame(
            &scene(&json).with_refraction(RefractionModel::RayTraced),
            true,
        );
        let cam = frame(&scene(&json).with_refraction(RefractionModel::None), true);
        // Pixels where the lens bends the ray, away from the rim: at least 3 pixels
        // (0.35 world units at the lens) inside the silhouette.
        let bent = |i: usize| {
            let (e, c) = (
                &exact.directions.as_ref().unwrap()[i],
                &cam.directions.as_ref().unwrap()[i],
            );
            angle_between(e.map(f64::from), c.map(f64::from)).unwrap_or(0.0) > 1e-6
        };
        let interior = |i: usize| {
            let (x, y) = ((i % 64) as isize, (i / 64) as isize);
            (-3..=3).all(|dy| {
                (-3..=3).all(|dx| {
                    let (u, v) = (x + dx, y + dy);
                    (0..64).contains(&u) && (0..64).contains(&v) && bent((v * 64 + u) as usize)
                })
            })
        };
        let a = angles_deg(&exact, &traced, interior);
        assert!(a.len() > 400, "{} interior pixels", a.len());
        let mean = a.iter().sum::<f64>() / a.len() as f64;
        let p95 = a[(a.len() * 95) / 100];
        eprintln!(
            "exact-lens vs ray-traced: mean {mean:.2e}° p95 {p95:.2e}° over {} pixels",
            a.len()
        );
        assert!(
            mean < mean_bound && p95 < p95_bound,
            "mean {mean}° p95 {p95}° max {}°",
            a[a.len() - 1]
        );
    }
}

/// A glass ball under `ray-traced` matches the analytic two-refraction sphere per pixel:
/// the camera ray at impact parameter `h` from the centre leaves deviated by `2(θ − θ')`
/// toward the centre, `sin θ = h/r`, `sin θ' = h/(n r)`, wherever it is not totally
/// internally reflected (never, for a ball in air). Tolerance 1e-4° over every pixel whose
/// ray passes within 0.99 r of the centre (f32 output directions).
#[test]
fn ray_traced_ball_matches_the_closed_form() {
    use lensfit::math::Vec3;
    let (r, n) = (1.0, 1.33);
    let json = scene_json(
        64,
        &SPHERE.replace("IOR", "1.33"),
        RefractionModel::RayTraced,
        false,
        1,
    );
    let s = scene(&json);
    let f = frame(&s, true);
    let cam = lensfit::render::camera::Camera::new(s.camera());
    let mut checked = 0;
    let mut worst = 0f64;
    for y in 0..64u32 {
        for x in 0..64u32 {
            let d = cam.pixel_direction(f64::from(x) + 0.5, f64::from(y) + 0.5);
            let to_c = -cam.origin;
            let off = d * to_c.dot(&d) - to_c; // from the centre to the closest point
            let h = off.norm();
            if h > 0.99 * r {
                continue;
            }
            let (th, tp) = ((h / r).asin(), (h / (n * r)).asin());
            let dev = 2.0 * (th - tp);
            let radial = if h > 0.0 { off / h } else { Vec3::zeros() };
            let expect = d * dev.cos() - radial * dev.sin();
            let got = f.directions.as_ref().unwrap()[(y * 64 + x) as usize].map(f64::from);
            let a = angle_between(got, [expect.x, expect.y, expect.z])
                .unwrap()
                .to_degrees();
            worst = worst.max(a);
            checked += 1;
        }
    }
    assert!(checked > 500, "{checked}");
    assert!(
        worst < 1e-4,
        "largest deviation from the closed form {worst}°"
    );
}

/// The ground truth shades opaque objects like the raster models: the same Phong terms
/// under the same lights and material, so an opaque scene (an analytic sphere and a
/// tessellated lens mesh, two coloured lights with specular highlights) renders alike
/// under `ray-traced` and every raster model. Bound: 50 dB over the whole frame at 16 spp
/// (measured 65 dB; what remains is the sphere's tessellation). The bound discriminates:
/// the same ground truth under lights mirrored left–right scores below 30 dB.
#[test]
fn ray_traced_shades_opaque_objects_like_the_raster_models() {
    let objects = format!(
        r#"{{"shape": {{"sphere": {{"center": [-0.6, 0.1, 0], "radius": 0.7}}}},
             "material": {{"opaque": {{"color": [0.8, 0.3, 0.2], "specular": 0.6, "shininess": 24}}}}}},
           {}"#,
        mesh_object(1.5, [0.8, -0.2, 0.5]).replace(
            r#""glass": {"ior": 1.5}"#,
            r#""opaque": {"color": [0.2, 0.5, 0.8], "specular": 0.3, "shininess": 12}"#
        )
    );
    let lights = r#""lights": [{"direction": [0.4, 0.6, 1.0], "color": [0.9, 0.85, 0.8]},
                               {"direction": [-0.7, 0.2, 0.5], "color": [0.2, 0.25, 0.4]}],
                   "objects""#;
    let json = |model: RefractionModel, lights: &str| {
        scene_json(96, &objects, model, false, 16).replace(r#""objects""#, lights)
    };
    let traced = frame(&scene(&json(RefractionModel::RayTraced, lights)), false);
    // The mesh really is opaque here.
    assert!(!objects.contains("glass"));
    let mirrored = lights
        .replace("[0.4, 0.6", "[-0.4, 0.6")
        .replace("[-0.7", "[0.7");
    let other = frame(&scene(&json(RefractionModel::RayTraced, &mirrored)), false);
    let db = common::frame_psnr(&traced, &other);
    eprintln!("opaque scene: ray-traced under mirrored lights {db:.2} dB");
    assert!(db < 30.0, "mirrored lights: {db:.2} dB");
    for model in RASTER_MODELS {
        let raster = frame(&scene(&json(model, lights)), false);
        let db = common::frame_psnr(&traced, &raster);
        eprintln!("opaque scene: {model} vs ray-traced {db:.2} dB");
        assert!(db >= 50.0, "{model}: {db:.2} dB");
    }
}

/// A number far outside a field's range is shown in exponent form in the message
/// (`1e300` was written out in 301 digits, `1e-300` in 302); ordinary ones as before.
#[test]
fn out_of_range_numbers_are_shown_short() {
    let with = |object: &str| {
        format!(
            r#"{{"camera": {{"position": [0, 0, 6], "look_at": [0, 0, 0], "fov_y_deg": 30,
                "width": 8, "height": 8}}, "objects": [{object}]}}"#
        )
    };
    let lens = |center: &str, ior: &str| {
        format!(
            r#"{{"shape": {{"lens": {{"rho1": 0.5, "rho2": -0.5, "thickness": 0.6,
                "aperture": 1.0, "center": {center}, "axis": [0, 0, -1]}}}},
                "material": {{"glass": {{"ior": {ior}}}}}}}"#
        )
    };
    let cases = [
        (lens("[1e300, 0, 0]", "1.5"), "got 1e300"),
        (lens("[0, 0, 0]", "1e-300"), "got 1e-300"),
        (lens("[0, 0, 0]", "250"), "got 250"),
        (lens("[2e15, 0, 0]", "1.5"), "got 2000000000000000"),
    ];
    for (object, needle) in cases {
        let json = with(&object);
        let e = Scene::from_json(json.as_bytes(), &SceneLimits::default(), &RefuseFiles)
            .err()
            .unwrap_or_else(|| panic!("accepted: {object}"))
            .to_string();
        assert!(e.contains(needle) && e.len() < 200, "{e}");
    }
}
