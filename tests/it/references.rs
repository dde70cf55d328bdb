//! End to end against the independent renderer: every scene in `renders/` rendered with
//! every refraction model through the frame entry `lensfit render` uses, and scored
//! exactly as `renders/README.md` and `bench/score_render.py` define it — PSNR over the
//! object mask eroded by one pixel (sRGB in [0, 1], three channels, on the 8-bit values
//! the PNG holds) and the angle between exit directions on pixels whose reference path
//! crosses exactly two surfaces. `bench/score_render.py` on the frames this test writes
//! (`LENSFIT_REFERENCE_OUT`) gives the same numbers.

use std::path::Path;

use lensfit::math::Vec3;
use lensfit::render::camera::Camera;
use lensfit::render::scene::{RefractionModel, Scene, SceneLimits};
use lensfit::render::score::{AngleStats, Mask, angular_error, psnr, unit_rgb8};
use lensfit::render::{Frame, RenderOptions};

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
    /// The `refract_only` mask as given, not eroded.
    refract_only_mask: Mask,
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

fn mask(path: &Path) -> Mask {
    let img = image::load_from_memory(&read(path)).unwrap().to_luma8();
    let (w, h) = img.dimensions();
    Mask::from_luma8(w as usize, h as usize, img.as_raw()).unwrap()
}

fn eroded_mask(path: &Path) -> Mask {
    mask(path).eroded()
}

fn load(name: &'static str) -> Option<Reference> {
    let dir = common::shared_file("renders")?;
    let scene =
        Scene::load_path(&dir.join(format!("{name}.json")), &SceneLimits::default()).unwrap();
    let (w, h, full) = rgb_png(&dir.join(format!("{name}_full.png")));
    let (_, _, refract_only) = rgb_png(&dir.join(format!("{name}_refract_only.png")));
    assert_eq!((w, h), (scene.camera().width, scene.camera().height));
    let dirs = common::read_directions(&dir.join(format!("{name}_dirs.npy")));
    assert_eq!(dirs.len(), (w * h) as usize);
    let nhits: common::Npy<i16> = common::read_npy(&dir.join(format!("{name}_nhits.npy")));
    assert_eq!(nhits.shape, vec![h as usize, w as usize]);
    Some(Reference {
        name,
        full,
        refract_only,
        full_region: eroded_mask(&dir.join(format!("{name}_full_mask.png"))),
        refract_only_region: eroded_mask(&dir.join(format!("{name}_refract_only_mask.png"))),
        refract_only_mask: mask(&dir.join(format!("{name}_refract_only_mask.png"))),
        dirs,
        nhits: nhits.data,
        scene,
    })
}

/// The pixels whose reference path crosses two surfaces.
fn two_surfaces(reference: &Reference) -> Mask {
    let two: Vec<bool> = reference.nhits.iter().map(|&n| n == 2).collect();
    Mask::new(
        reference.full_region.width(),
        reference.full_region.height(),
        two,
    )
    .unwrap()
}

/// The eroded mask restricted to pixels whose reference path crosses two surfaces.
fn two_surface_region(reference: &Reference) -> Mask {
    reference
        .refract_only_region
        .and(&two_surfaces(reference))
        .unwrap()
}

/// One row of the results table.
struct Score {
    psnr_full: f64,
    psnr_refract_only: f64,
    dirs: AngleStats,
    seconds: f64,
    /// The pixel-centre exit directions.
    directions: Vec<[f64; 3]>,
}

fn score_frames(
    reference: &Reference,
    full: &[[f64; 3]],
    refract_only: &[[f64; 3]],
    dirs: &[[f64; 3]],
    seconds: f64,
) -> Score {
    Score {
        psnr_full: psnr(&reference.full, full, &reference.full_region)
            .unwrap()
            .db,
        psnr_refract_only: psnr(
            &reference.refract_only,
            refract_only,
            &reference.refract_only_region,
        )
        .unwrap()
        .db,
        dirs: angular_error(dirs, &reference.dirs, &two_surface_region(reference)).unwrap(),
        seconds,
        directions: dirs.to_vec(),
    }
}

/// With `LENSFIT_REFERENCE_OUT=DIR`, writes a model's frames as
/// `DIR/MODEL/NAME_full.png`, `DIR/MODEL/NAME_refract_only.png` and its exit directions
/// as `DIR/MODEL/NAME_dirs.npy`, so `bench/score_render.py` can score the very same
/// frames independently.
fn dump(name: &str, model: RefractionModel, full: &Frame, refract_only: &Frame) {
    let Some(dir) = std::env::var_os("LENSFIT_REFERENCE_OUT") else {
        return;
    };
    let dir = Path::new(&dir).join(model.name());
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(format!("{name}_full.png")), full.png().unwrap()).unwrap();
    std::fs::write(
        dir.join(format!("{name}_refract_only.png")),
        refract_only.png().unwrap(),
    )
    .unwrap();
    let npy = refract_only.directions_npy().unwrap().unwrap();
    std::fs::write(dir.join(format!("{name}_dirs.npy")), npy).unwrap();
}

/// A model through the renderer's frame entry, as `lensfit render` runs it, at
/// [`SPP`] samples per pixel, Fresnel on and off.
fn score_model(reference: &Reference, model: RefractionModel) -> Score {
    let start = std::time::Instant::now();
    let limits = SceneLimits::default();
    let frame = |fresnel: bool| {
        let scene = reference
            .scene
            .clone()
            .with_refraction(model)
            .with_fresnel(fresnel)
            .with_spp(SPP, &limits)
            .unwrap();
        let options = RenderOptions {
            directions: !fresnel,
            ..RenderOptions::default()
        };
        lensfit::render::render(&scene, &options).unwrap()
    };
    let full = frame(true);
    let refract_only = frame(false);
    dump(reference.name, model, &full, &refract_only);
    let unit = |f: &Frame| unit_rgb8(&f.srgb8()).unwrap();
    let dirs: Vec<[f64; 3]> = refract_only
        .directions
        .as_ref()
        .unwrap()
        .iter()
        .map(|d| d.map(f64::from))
        .collect();
    score_frames(
        reference,
        &unit(&full),
        &unit(&refract_only),
        &dirs,
        start.elapsed().as_secs_f64(),
    )
}

/// The paraxial model's own mean exit-direction error on each scene as
/// `renders/README.md` quotes it ("mean over the lens"), in degrees, as printed there.
fn quoted_paraxial_error(name: &str) -> Option<&'static str> {
    match name {
        "lens_biconvex_R3_d0.6" => Some("1.0"),
        "lens_planoconvex_R3_d0.4" => Some("0.59"),
        "sphere_ior1.50" => Some("12"),
        _ => None,
    }
}

/// What eq. 8's transverse direction `S` stands for.
#[derive(Clone, Copy)]
enum Convention {
    /// The transverse part of the unit direction (lensfit's, DESIGN.md's): the exit
    /// direction is `(S', √(1 − |S'|²))`.
    DirectionCosine,
    /// The slope `transverse / axial` (the one `renders/README.md`'s figures use): the
    /// exit direction is `(S', 1)` normalised.
    Slope,
}

/// Eq. 8 written out independently of lensfit's optics, in `f64`: refraction at cap 1,
/// translation by the thickness, refraction at cap 2, on the paraxial state `A`
/// (transverse position on the plane of vertex 1) and `S` (transverse direction, in
/// `convention`). A lens shape keeps its axis; a sphere is the ball lens `ρ = ±1/R`,
/// `d = 2R` with its axis along each ray (so `S = 0` and `A` is the impact parameter).
/// Returns one direction per pixel centre.
fn own_paraxial_directions(scene: &Scene, convention: Convention) -> Vec<[f64; 3]> {
    use lensfit::render::scene::{Material, Shape};
    let [object] = scene.objects() else {
        panic!("reference scenes hold one object");
    };
    let Material::Glass(glass) = object.material else {
        panic!("reference objects are glass");
    };
    let n = glass.ior;
    let eq8 = |rho1: f64, rho2: f64, t: f64, a: [f64; 2], s: [f64; 2]| {
        let s1 = [0, 1].map(|k| s[k] - (n - 1.0) * rho1 * a[k]);
        let a2 = [0, 1].map(|k| a[k] + t * s1[k] / n);
        [0, 1].map(|k| s1[k] + (n - 1.0) * rho2 * a2[k])
    };
    // The exit direction of transverse `s` about the unit axis `w`, in `convention`.
    let leave = |s: Vec3, w: Vec3| match convention {
        Convention::DirectionCosine => s + w * (1.0 - s.norm_squared()).max(0.0).sqrt(),
        Convention::Slope => (s + w).normalize(),
    };
    let camera = Camera::new(scene.camera());
    let o = camera.origin;
    let mut out = Vec::new();
    for j in 0..camera.height {
        for i in 0..camera.width {
            let d = camera.pixel_direction(f64::from(i) + 0.5, f64::from(j) + 0.5);
            let exit = match &object.shape {
                Shape::Lens(l) => {
                    let w = l.axis;
                    let u = if w.x.abs() < 0.9 {
                        Vec3::x()
                    } else {
                        Vec3::y()
                    };
                    let u = (u - w * u.dot(&w)).normalize();
                    let v = w.cross(&u);
                    let v1 = l.center - w * (0.5 * l.thickness);
                    let p = o + d * ((v1 - o).dot(&w) / d.dot(&w)) - v1;
                    let scale = match convention {
                        Convention::DirectionCosine => 1.0,
                        Convention::Slope => 1.0 / d.dot(&w),
                    };
                    let s2 = eq8(
                        l.rho1,
                        l.rho2,
                        l.thickness,
                        [p.dot(&u), p.dot(&v)],
                        [d.dot(&u) * scale, d.dot(&v) * scale],
                    );
                    leave(u * s2[0] + v * s2[1], w)
                }
                Shape::Sphere(b) => {
                    let off = o - b.center;
                    let perp = off - d * off.dot(&d);
                    let h = perp.norm();
                    let e = if h > 0.0 { perp / h } else { Vec3::zeros() };
                    let r = b.radius;
                    let s2 = eq8(1.0 / r, -1.0 / r, 2.0 * r, [h, 0.0], [0.0, 0.0])[0];
                    leave(e * s2, d)
                }
                Shape::Mesh(_) => panic!("reference scenes are analytic"),
            };
            out.push([exit.x, exit.y, exit.z]);
        }
    }
    out
}

/// README.md's table of every model against the references ("Refraction models and what
/// they cost"), read from the README itself: per row the scene (named as in `renders/`),
/// the model, PSNR full and refract-only (dB), and the exit-direction error's mean and
/// p95 (°), each figure as printed.
fn readme_table() -> Vec<[String; 6]> {
    const README: &str = include_str!("../../README.md");
    const HEADER: &str = "| scene | model | PSNR full (dB) | PSNR refract-only (dB) | direction error mean / p95 (°) |";
    let scene_name = |label: &str| match label {
        "sphere n=1.50" => "sphere_ior1.50",
        "sphere n=1.33" => "sphere_ior1.33",
        "biconvex R3 d0.6" => "lens_biconvex_R3_d0.6",
        "plano-convex R3 d0.4" => "lens_planoconvex_R3_d0.4",
        other => panic!("README.md's table names an unknown scene {other:?}"),
    };
    let (_, after) = README
        .split_once(HEADER)
        .expect("README.md has the table of the models against the references");
    let mut scene = String::new();
    let mut rows = Vec::new();
    for line in after.lines().skip(2) {
        let Some(cells) = line.strip_prefix('|').and_then(|l| l.strip_suffix('|')) else {
            break;
        };
        let cells: Vec<&str> = cells.split('|').map(str::trim).collect();
        let [label, model, full, refract_only, dirs] = cells[..] else {
            panic!(
                "README.md's table has a row of {} cells: {line}",
                cells.len()
            );
        };
        if !label.is_empty() {
            scene = scene_name(label).to_string();
        }
        let (mean, p95) = dirs
            .split_once(" / ")
            .unwrap_or_else(|| panic!("README.md's table: {dirs:?} is not `mean / p95`"));
        rows.push([scene.as_str(), model, full, refract_only, mean, p95].map(str::to_string));
    }
    rows
}

/// A figure as printed and its rounding: half a unit of its last digit.
fn printed_figure(printed: &str) -> (f64, f64) {
    let value: f64 = printed
        .parse()
        .unwrap_or_else(|e| panic!("{printed:?}: {e}"));
    let decimals = printed.split_once('.').map_or(0, |(_, d)| d.len());
    let half_unit = 0.5 * 10f64.powi(-i32::try_from(decimals).unwrap_or(i32::MAX));
    // Slack for the decimal literal's own rounding to f64.
    (value, half_unit * (1.0 + 1e-9))
}

/// Whether `value` is `printed` to the digits printed.
fn rounds_to(value: f64, printed: &str) -> bool {
    let (quoted, half_unit) = printed_figure(printed);
    (value - quoted).abs() <= half_unit
}

/// Every model on every reference scene, printed as one table (PSNR in dB on the
/// eroded object mask against `*_full.png` with Fresnel and `*_refract_only.png`
/// without; exit-direction error in degrees on the pixels whose reference path crosses
/// two surfaces). Asserted:
/// - every row of README.md's table ([`readme_table`]), each figure to the rounding the
///   README prints it with: the frames are deterministic (a fixed stratified grid of
///   samples, no random numbers), so a figure moves only when the renderer does, and
///   then this test's table is the README's new one;
/// - `ray-traced` reaches 35 dB in both modes and agrees with `*_dirs.npy` to 0.05° at
///   the 95th percentile;
/// - `paraxial-lens` shows exactly the paraxial model's own error, no more: its mean
///   angular error equals, within 0.01°, that of eq. 8 evaluated independently here in
///   `f64` on the same pixels ([`own_paraxial_directions`]), and is at most
///   `renders/README.md`'s quotation;
/// - that quotation is eq. 8's own error: eq. 8 in the quotation's convention (the
///   slope, [`Convention::Slope`]) reproduces it. The bound is derived, not chosen: the
///   quotation is rounded (half a unit of its last digit: ±0.5° of 12°, ±0.05° of 1.0°,
///   ±0.005° of 0.59°) and counts "the lens", which lies between the two-surface
///   pixels of the eroded mask and those of the mask as given (the ring the erosion
///   drops holds the largest errors); so the quotation, within its rounding, must lie
///   between eq. 8's means over those two pixel sets. Measured: 12.35°–13.09°,
///   0.982°–1.006° and 0.574°–0.588° (in lensfit's direction-cosine convention the
///   same pixels give 9.1°, 0.87° and 0.49°: the convention, not the pixels, is why the
///   quotation stands 24% above lensfit's figure on the sphere).
#[test]
fn every_model_against_the_independent_renderer() {
    let mut table = Vec::new();
    for name in SCENES {
        let Some(reference) = load(name) else {
            return;
        };
        for model in RefractionModel::ALL {
            table.push((name, model, score_model(&reference, model)));
        }
    }
    eprintln!(
        "\n| scene | model | PSNR full (dB) | PSNR refract-only (dB) | dir mean (°) | dir p95 (°) | dir max (°) | time (s) |"
    );
    eprintln!("|---|---|---:|---:|---:|---:|---:|---:|");
    for (name, model, s) in &table {
        eprintln!(
            "| {name} | {} | {:.2} | {:.2} | {:.4} | {:.4} | {:.3} | {:.1} |",
            model.name(),
            s.psnr_full,
            s.psnr_refract_only,
            s.dirs.mean_deg,
            s.dirs.p95_deg,
            s.dirs.max_deg,
            s.seconds
        );
    }
    let mut failures = Vec::new();
    let readme = readme_table();
    assert_eq!(table.len(), readme.len(), "the README quotes every row");
    for (name, model, s) in &table {
        let row = readme
            .iter()
            .find(|r| r[0] == *name && r[1] == model.name());
        let Some([_, _, full, refract_only, mean, p95]) = row else {
            failures.push(format!(
                "{name}: {} is not in the README's table",
                model.name()
            ));
            continue;
        };
        let measured = [
            s.psnr_full,
            s.psnr_refract_only,
            s.dirs.mean_deg,
            s.dirs.p95_deg,
        ];
        let printed = [full, refract_only, mean, p95].map(String::as_str);
        if !measured.iter().zip(printed).all(|(&v, p)| rounds_to(v, p)) {
            failures.push(format!(
                "{name}: {} measures {:.2} | {:.2} | {:.4} / {:.4}, the README says {full} | {refract_only} | {mean} / {p95}",
                model.name(),
                s.psnr_full,
                s.psnr_refract_only,
                s.dirs.mean_deg,
                s.dirs.p95_deg
            ));
        }
        match model {
            RefractionModel::RayTraced => {
                if s.psnr_full < 35.0 || s.psnr_refract_only < 35.0 {
                    failures.push(format!(
                        "{name}: ray-traced {:.2} / {:.2} dB < 35",
                        s.psnr_full, s.psnr_refract_only
                    ));
                }
                if s.dirs.p95_deg > 0.05 || s.dirs.count < 10_000 {
                    failures.push(format!(
                        "{name}: ray-traced p95 {:.4}° over {} px",
                        s.dirs.p95_deg, s.dirs.count
                    ));
                }
            }
            RefractionModel::ParaxialLens => {
                let reference = load(name).unwrap();
                let own = own_paraxial_directions(&reference.scene, Convention::DirectionCosine);
                let region = two_surface_region(&reference);
                let own_error = angular_error(&own, &reference.dirs, &region).unwrap();
                let agreement = angular_error(&s.directions, &own, &region).unwrap();
                let quoted = quoted_paraxial_error(name);
                eprintln!(
                    "{name}: paraxial-lens mean {:.4}°, eq. 8 itself {:.4}° (renders/README.md: {quoted:?}); per pixel they differ by {:.5}° mean, {:.5}° p95",
                    s.dirs.mean_deg, own_error.mean_deg, agreement.mean_deg, agreement.p95_deg
                );
                if (s.dirs.mean_deg - own_error.mean_deg).abs() > 0.01 {
                    failures.push(format!(
                        "{name}: paraxial-lens mean {:.4}°, eq. 8's own {:.4}° (±0.01°)",
                        s.dirs.mean_deg, own_error.mean_deg
                    ));
                }
                if let Some(q) = quoted {
                    let (q, half_unit) = printed_figure(q);
                    if s.dirs.mean_deg > q + half_unit {
                        failures.push(format!(
                            "{name}: paraxial-lens mean {:.4}°, over the quoted {q}°",
                            s.dirs.mean_deg
                        ));
                    }
                    let slope = own_paraxial_directions(&reference.scene, Convention::Slope);
                    let lens = reference
                        .refract_only_mask
                        .and(&two_surfaces(&reference))
                        .unwrap();
                    let [inner, outer] = [&region, &lens]
                        .map(|m| angular_error(&slope, &reference.dirs, m).unwrap().mean_deg);
                    let (low, high) = (inner.min(outer), inner.max(outer));
                    if q < low - half_unit || q > high + half_unit {
                        failures.push(format!(
                            "{name}: eq. 8 in slopes {inner:.4}° (eroded) to {outer:.4}° (as given), quoted {q}° ± {half_unit:.3}°"
                        ));
                    }
                }
            }
            _ => {}
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
