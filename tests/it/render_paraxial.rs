//! The paraxial model's own exit-direction error, as `renders/README.md` quotes it
//! ("Paraxial (eq. 8) exit-direction error against these exact directions, mean over the
//! lens": biconvex 1.0°, plano-convex 0.59°, ball n = 1.5 12°), reproduced here from the
//! reference's exact directions (`*_dirs.npy`), and `paraxial-lens` held to it.
//!
//! The quotation follows from eq. 8 in the *slope* convention — `S` the tangents
//! `(d_u/d_w, d_v/d_w)` of the ray against the axis `w`, the exit direction
//! `(S'_u, S'_v, 1)` normalised — with the ball's axis fixed along the line from the
//! camera to its centre, averaged over the pixels of the (not eroded) object mask whose
//! reference path crosses exactly two surfaces. Measured there: 1.006°, 0.588°, 11.64°
//! (95th percentiles 2.46°, 1.40°, 37.1°),
//! each the quoted value to the digits quoted. lensfit's `paraxial-lens` uses the
//! direction-cosine convention of DESIGN.md (`S` the direction's transverse components,
//! exit `(S', √(1 − |S'|²))`) and orients a ball lens along each ray; on the same pixels
//! that is a smaller error (0.896°, 0.498°, 9.79° mean), so the model shows the paraxial
//! error the README quotes and no more.

use std::path::Path;

use lensfit::math::Vec3;
use lensfit::render::camera::Camera;
use lensfit::render::scene::{Material, RefractionModel, Scene, SceneLimits, Shape};
use lensfit::render::score::{AngleStats, Mask, angular_error};
use lensfit::render::{RenderOptions, render};

use crate::common;

/// `(scene, quoted mean error in degrees, decimals quoted)` from `renders/README.md`.
const QUOTED: [(&str, f64, i32); 3] = [
    ("lens_biconvex_R3_d0.6", 1.0, 1),
    ("lens_planoconvex_R3_d0.4", 0.59, 2),
    ("sphere_ior1.50", 12.0, 0),
];

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The reference's exact exit directions and the region the README averages over: the
/// `refract_only` object mask, not eroded, where the reference path crosses two surfaces.
fn reference(dir: &Path, name: &str) -> (Vec<[f64; 3]>, Mask) {
    let nhits: common::Npy<i16> = common::read_npy(&dir.join(format!("{name}_nhits.npy")));
    let img = image::load_from_memory(&read(&dir.join(format!("{name}_refract_only_mask.png"))))
        .unwrap()
        .to_luma8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mask = Mask::from_luma8(w, h, img.as_raw()).unwrap();
    let two = Mask::new(w, h, nhits.data.iter().map(|&n| n == 2).collect()).unwrap();
    let directions = common::read_directions(&dir.join(format!("{name}_dirs.npy")));
    (directions, mask.and(&two).unwrap())
}

/// Eq. 8 in the README's convention, in `f64`, written out independently of lensfit's
/// optics: slopes against the axis, refraction at cap 1 (`nU = S − (n − 1)ρ₁A`),
/// transfer (`A₂ = A + d·U`), refraction at cap 2 (`S' = nU + (n − 1)ρ₂A₂`), exit
/// `(S', 1)` normalised; `A` on the plane of vertex 1. A lens keeps its axis; a sphere is
/// the ball lens `ρ = ±1/R`, `d = 2R` with its axis from the camera through its centre.
fn readme_paraxial_directions(scene: &Scene) -> Vec<[f64; 3]> {
    let [object] = scene.objects() else {
        panic!("reference scenes hold one object");
    };
    let Material::Glass(glass) = object.material else {
        panic!("reference objects are glass");
    };
    let n = glass.ior;
    let camera = Camera::new(scene.camera());
    let o = camera.origin;
    let (w, rho1, rho2, t, v1) = match &object.shape {
        Shape::Lens(l) => (
            l.axis.normalize(),
            l.rho1,
            l.rho2,
            l.thickness,
            l.center - l.axis.normalize() * (0.5 * l.thickness),
        ),
        Shape::Sphere(b) => {
            let w = (b.center - o).normalize();
            let r = b.radius;
            (w, 1.0 / r, -1.0 / r, 2.0 * r, b.center - w * r)
        }
        Shape::Mesh(_) => panic!("reference scenes are analytic"),
    };
    let u = if w.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let u = (u - w * u.dot(&w)).normalize();
    let v = w.cross(&u);
    let mut out = Vec::new();
    for j in 0..camera.height {
        for i in 0..camera.width {
            let d = camera.pixel_direction(f64::from(i) + 0.5, f64::from(j) + 0.5);
            let dw = d.dot(&w);
            let p = o + d * ((v1 - o).dot(&w) / dw) - v1;
            let a = [p.dot(&u), p.dot(&v)];
            let s = [d.dot(&u) / dw, d.dot(&v) / dw];
            let nu = [0, 1].map(|k| s[k] - (n - 1.0) * rho1 * a[k]);
            let a2 = [0, 1].map(|k| a[k] + t * nu[k] / n);
            let s2 = [0, 1].map(|k| nu[k] + (n - 1.0) * rho2 * a2[k]);
            let e = (u * s2[0] + v * s2[1] + w).normalize();
            out.push([e.x, e.y, e.z]);
        }
    }
    out
}

/// `paraxial-lens` exit directions of the pixel-centre rays, as `lensfit render
/// --directions` writes them (Fresnel off, as the reference directions are defined).
fn lensfit_paraxial_directions(scene: &Scene) -> Vec<[f64; 3]> {
    let scene = scene
        .clone()
        .with_refraction(RefractionModel::ParaxialLens)
        .with_fresnel(false)
        .with_spp(1, &SceneLimits::default())
        .unwrap();
    let options = RenderOptions {
        directions: true,
        ..RenderOptions::default()
    };
    let frame = render(&scene, &options).unwrap();
    frame
        .directions
        .unwrap()
        .iter()
        .map(|d| d.map(f64::from))
        .collect()
}

/// The README's quoted paraxial error is reproduced from the reference's exact
/// directions to the digits it quotes (|measured − quoted| ≤ half a unit of the last
/// quoted digit: ±0.05°, ±0.005°, ±0.5°), and lensfit's `paraxial-lens` is no worse on
/// the same pixels: its mean error at most the quoted convention's, and its 95th
/// percentile too.
#[test]
fn readme_paraxial_error_is_reproduced_and_not_exceeded() {
    let Some(dir) = common::shared_file("renders") else {
        return;
    };
    let mut failures = Vec::new();
    for (name, quoted, decimals) in QUOTED {
        let scene =
            Scene::load_path(&dir.join(format!("{name}.json")), &SceneLimits::default()).unwrap();
        let (exact, region) = reference(&dir, name);
        assert!(region.count() > 20_000, "{name}: {} px", region.count());
        let readme: AngleStats =
            angular_error(&readme_paraxial_directions(&scene), &exact, &region).unwrap();
        let ours = angular_error(&lensfit_paraxial_directions(&scene), &exact, &region).unwrap();
        let tolerance = 0.5 * 10f64.powi(-decimals);
        eprintln!(
            "{name}: README {quoted}°; eq. 8 in its convention {:.4}° mean, {:.4}° p95; paraxial-lens {:.4}° mean, {:.4}° p95 ({} px)",
            readme.mean_deg, readme.p95_deg, ours.mean_deg, ours.p95_deg, readme.count
        );
        if (readme.mean_deg - quoted).abs() > tolerance {
            failures.push(format!(
                "{name}: the README's convention gives {:.4}°, quoted {quoted}° (±{tolerance})",
                readme.mean_deg
            ));
        }
        if ours.mean_deg > readme.mean_deg || ours.p95_deg > readme.p95_deg {
            failures.push(format!(
                "{name}: paraxial-lens {:.4}° mean / {:.4}° p95 exceeds the paraxial model's own {:.4}° / {:.4}°",
                ours.mean_deg, ours.p95_deg, readme.mean_deg, readme.p95_deg
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
