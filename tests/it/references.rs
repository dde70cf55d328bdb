//! End to end against the independent renderer: every scene in `renders/` rendered
//! `ray-traced` and scored exactly as `renders/README.md` and `bench/score_render.py`
//! define it — PSNR over the object mask eroded by one pixel (sRGB in [0, 1], three
//! channels) and the angle between exit directions on pixels whose reference path
//! crosses exactly two surfaces.

use std::path::Path;

use lensfit::envmap::{CubeMap, Environment, color::encode_rgb8, load_cube_images};
use lensfit::math::Vec3;
use lensfit::render::camera::Camera;
use lensfit::render::npy::{self, Npy};
use lensfit::render::raytrace::{RenderSettings, TraceOptions, TraceScene, TracedImage, render};
use lensfit::render::scene::{EnvironmentSpec, Scene, SceneLimits};
use lensfit::render::score::{AngleStats, Mask, angular_error, psnr, unit_rgb8};

use crate::common;

/// The reference scenes (each `renders/NAME.json`).
const SCENES: [&str; 4] = [
    "sphere_ior1.50",
    "sphere_ior1.33",
    "lens_biconvex_R3_d0.6",
    "lens_planoconvex_R3_d0.4",
];

/// Samples per pixel: a 4×4 stratified grid (the references are pixel-area averages).
const SPP: u32 = 16;

/// One reference: its scene and what the independent renderer produced.
struct Reference {
    name: &'static str,
    scene: Scene,
    /// sRGB in [0, 1], per mode (`full`, `refract_only`).
    full: Vec<[f64; 3]>,
    refract_only: Vec<[f64; 3]>,
    /// The eroded masks of each mode.
    full_region: Mask,
    refract_only_region: Mask,
    dirs: Vec<[f64; 3]>,
    nhits: Vec<i16>,
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn rgb_png(path: &Path) -> (u32, u32, Vec<[f64; 3]>) {
    let img = image::load_from_memory(&read(path)).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    (w, h, unit_rgb8(img.as_raw()).unwrap())
}

fn eroded_mask(path: &Path) -> Mask {
    let img = image::load_from_memory(&read(path)).unwrap().to_luma8();
    let (w, h) = img.dimensions();
    Mask::from_luma8(w as usize, h as usize, img.as_raw())
        .unwrap()
        .eroded()
}

fn load(name: &'static str) -> Option<Reference> {
    let dir = common::shared_file("renders")?;
    let scene =
        Scene::load_path(&dir.join(format!("{name}.json")), &SceneLimits::default()).unwrap();
    let (w, h, full) = rgb_png(&dir.join(format!("{name}_full.png")));
    let (_, _, refract_only) = rgb_png(&dir.join(format!("{name}_refract_only.png")));
    assert_eq!((w, h), (scene.camera().width, scene.camera().height));
    let dirs: Npy<f32> = npy::read(&read(&dir.join(format!("{name}_dirs.npy")))).unwrap();
    assert_eq!(dirs.shape, vec![h as usize, w as usize, 3]);
    let nhits: Npy<i16> = npy::read(&read(&dir.join(format!("{name}_nhits.npy")))).unwrap();
    assert_eq!(nhits.shape, vec![h as usize, w as usize]);
    Some(Reference {
        name,
        full,
        refract_only,
        full_region: eroded_mask(&dir.join(format!("{name}_full_mask.png"))),
        refract_only_region: eroded_mask(&dir.join(format!("{name}_refract_only_mask.png"))),
        dirs: dirs
            .data
            .chunks_exact(3)
            .map(|c| [0, 1, 2].map(|k| f64::from(c[k])))
            .collect(),
        nhits: nhits.data,
        scene,
    })
}

/// The scene's environment, decoded the way a render decodes it.
fn environment(scene: &Scene) -> Environment {
    match scene.environment() {
        EnvironmentSpec::Cube { faces } => {
            let faces: [&[u8]; 6] = std::array::from_fn(|i| faces[i].as_slice());
            Environment::Cube(load_cube_images(faces).unwrap())
        }
        EnvironmentSpec::Grid { resolution } => {
            Environment::Cube(CubeMap::grid(*resolution as usize).unwrap())
        }
        other => panic!("reference scenes use cube maps, got {other:?}"),
    }
}

/// The frame as its 8-bit sRGB PNG would hold it, in [0, 1].
fn as_png_values(image: &TracedImage) -> Vec<[f64; 3]> {
    image
        .color
        .iter()
        .map(|&c| encode_rgb8(c).map(|v| f64::from(v) / 255.0))
        .collect()
}

/// The eroded mask restricted to pixels whose reference path crosses two surfaces.
fn two_surface_region(reference: &Reference) -> Mask {
    let two: Vec<bool> = reference.nhits.iter().map(|&n| n == 2).collect();
    let mask = Mask::new(
        reference.full_region.width(),
        reference.full_region.height(),
        two,
    )
    .unwrap();
    reference.refract_only_region.and(&mask).unwrap()
}

fn directions(image: &TracedImage) -> Vec<[f64; 3]> {
    image
        .directions
        .iter()
        .map(|d: &Vec3| [d.x, d.y, d.z])
        .collect()
}

/// With `LENSFIT_REFERENCE_OUT=DIR`, writes a frame as `DIR/NAME_MODE.png` (8-bit sRGB)
/// and its exit directions as `DIR/NAME_dirs.npy`, so `bench/score_render.py` can score
/// the very same frames independently.
fn dump(name: &str, mode: &str, image: &TracedImage) {
    let Some(dir) = std::env::var_os("LENSFIT_REFERENCE_OUT") else {
        return;
    };
    let dir = Path::new(&dir);
    std::fs::create_dir_all(dir).unwrap();
    let bytes: Vec<u8> = image.color.iter().flat_map(|&c| encode_rgb8(c)).collect();
    image::RgbImage::from_raw(image.width, image.height, bytes)
        .unwrap()
        .save(dir.join(format!("{name}_{mode}.png")))
        .unwrap();
    let dirs: Vec<f32> = image
        .directions
        .iter()
        .flat_map(|d| [d.x as f32, d.y as f32, d.z as f32])
        .collect();
    let npy = npy::write(&[image.height as usize, image.width as usize, 3], &dirs).unwrap();
    std::fs::write(dir.join(format!("{name}_dirs.npy")), npy).unwrap();
}

/// One row of the results table.
struct Score {
    psnr_full: f64,
    psnr_refract_only: f64,
    dirs: AngleStats,
}

fn score_traced(reference: &Reference, env: &Environment) -> Score {
    let tracer = TraceScene::from_scene(&reference.scene).unwrap();
    let camera = Camera::new(reference.scene.camera());
    let frame = |fresnel: bool| {
        let settings = RenderSettings {
            spp: SPP,
            trace: TraceOptions {
                fresnel,
                max_depth: reference.scene.settings().max_depth,
                ..TraceOptions::default()
            },
        };
        render(&tracer, env, &camera, &settings)
    };
    let full = frame(true);
    let refract_only = frame(false);
    dump(reference.name, "full", &full);
    dump(reference.name, "refract_only", &refract_only);
    Score {
        psnr_full: psnr(
            &reference.full,
            &as_png_values(&full),
            &reference.full_region,
        )
        .unwrap()
        .db,
        psnr_refract_only: psnr(
            &reference.refract_only,
            &as_png_values(&refract_only),
            &reference.refract_only_region,
        )
        .unwrap()
        .db,
        dirs: angular_error(
            &directions(&refract_only),
            &reference.dirs,
            &two_surface_region(reference),
        )
        .unwrap(),
    }
}

/// `ray-traced` reaches 35 dB on every reference scene with Fresnel on (against
/// `*_full.png`) and off (against `*_refract_only.png`), and its exit directions agree
/// with `*_dirs.npy` to 0.05° at the 95th percentile.
#[test]
fn ray_traced_matches_the_independent_renderer() {
    let mut rows = Vec::new();
    for name in SCENES {
        let Some(reference) = load(name) else {
            return;
        };
        let env = environment(&reference.scene);
        let start = std::time::Instant::now();
        let s = score_traced(&reference, &env);
        eprintln!(
            "{:<26} ray-traced  full {:6.2} dB  refract_only {:6.2} dB  dirs mean {:.5}° p95 {:.5}° max {:.4}° ({} px)  [{:.1} s]",
            reference.name,
            s.psnr_full,
            s.psnr_refract_only,
            s.dirs.mean_deg,
            s.dirs.p95_deg,
            s.dirs.max_deg,
            s.dirs.count,
            start.elapsed().as_secs_f64()
        );
        rows.push((reference.name, s));
    }
    for (name, s) in &rows {
        assert!(s.psnr_full >= 35.0, "{name}: full {:.2} dB", s.psnr_full);
        assert!(
            s.psnr_refract_only >= 35.0,
            "{name}: refract_only {:.2} dB",
            s.psnr_refract_only
        );
        assert!(s.dirs.p95_deg <= 0.05, "{name}: p95 {:.4}°", s.dirs.p95_deg);
        assert!(
            s.dirs.count > 10_000,
            "{name}: {} direction pixels",
            s.dirs.count
        );
    }
}
