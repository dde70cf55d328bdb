//! Lens domains on real glass, against the independent renderer's references
//! (`renders/spot_glass`, `renders/vase_glass`): `exact-lens` through the domains of a
//! closed solid converges as the domain budget grows and beats `single-interface`;
//! through a thin-walled vessel it is no worse than not refracting at all; each
//! domain's estimate predicts the error measured on the pixels that leave through it;
//! a perfect lens is one domain; separate solids get one lens each by default.
//!
//! Directions are scored as `bench/score_render.py` scores them: the angle between
//! pixel-centre exit directions on the pixels whose reference path crosses exactly two
//! surfaces (or three to four: a vessel's two walls), from the eroded object mask.

use std::path::{Path, PathBuf};

use lensfit::decompose::sheet::{Carried, Sheets};
use lensfit::decompose::{Budget, Decomposition, Seen, decompose, decompose_seen};
use lensfit::fit::FitConfig;
use lensfit::math::Vec3;
use lensfit::mesh::bvh::{Ray, TriangleMesh};
use lensfit::mesh::r#gen::{self, LensSpec};
use lensfit::mesh::{Mesh, NormalOptions, shading_normals};
use lensfit::optics::snell::{Refraction, refract};
use lensfit::render::scene::{DirResolver, Scene, SceneLimits, Shape};
use lensfit::render::score::{AngleStats, Mask, angular_error};
use lensfit::render::{RenderOptions, render};

use crate::common;

/// A reference scene's directions and which pixels count.
pub(crate) struct Reference {
    pub(crate) dir: PathBuf,
    pub(crate) json: serde_json::Value,
    pub(crate) dirs: Vec<[f64; 3]>,
    nhits: Vec<i16>,
    /// The object mask of the `refract_only` render, eroded by one pixel.
    pub(crate) mask: Mask,
    /// The same of the `full` render.
    pub(crate) full_mask: Mask,
    width: usize,
}

/// Reference `name` of `renders/` (`None` where `../shared` is absent outside CI).
pub(crate) fn load(name: &str) -> Option<Reference> {
    let dir = common::shared_file("renders")?;
    let read = |p: &Path| std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let json: serde_json::Value =
        serde_json::from_slice(&read(&dir.join(format!("{name}.json")))).unwrap();
    let nhits: common::Npy<i16> = common::read_npy(&dir.join(format!("{name}_nhits.npy")));
    let eroded_mask = |mode: &str| {
        let img = image::load_from_memory(&read(&dir.join(format!("{name}_{mode}_mask.png"))))
            .unwrap()
            .to_luma8();
        let (w, h) = img.dimensions();
        let mask = Mask::from_luma8(w as usize, h as usize, img.as_raw())
            .unwrap()
            .eroded();
        (mask, w)
    };
    let (mask, w) = eroded_mask("refract_only");
    let (full_mask, _) = eroded_mask("full");
    let dirs = common::read_directions(&dir.join(format!("{name}_dirs.npy")));
    Some(Reference {
        dir,
        json,
        dirs,
        nhits: nhits.data,
        mask,
        full_mask,
        width: w as usize,
    })
}

impl Reference {
    /// The scene under `model`, without Fresnel, one sample a pixel (directions are
    /// pixel-centre ones), its mesh split under `domains` (JSON) when given.
    fn scene(&self, model: &str, domains: Option<serde_json::Value>) -> Scene {
        let mut json = self.json.clone();
        json["refraction"] = model.into();
        json["fresnel"] = false.into();
        json["spp"] = 1.into();
        if let Some(d) = domains {
            json["objects"][0]["shape"]["mesh"]["domains"] = d;
        }
        Scene::from_json(
            json.to_string().as_bytes(),
            &SceneLimits::default(),
            &DirResolver::new(&self.dir),
        )
        .unwrap()
    }

    /// The pixels the score counts: eroded mask, reference path of `lo..=hi` surfaces.
    pub(crate) fn region(&self, lo: i16, hi: i16) -> Mask {
        let paths: Vec<bool> = self.nhits.iter().map(|&n| n >= lo && n <= hi).collect();
        let m = Mask::new(self.mask.width(), self.mask.height(), paths).unwrap();
        self.mask.and(&m).unwrap()
    }

    /// The exit directions of `scene`'s pixel centres.
    fn directions(&self, scene: &Scene) -> Vec<[f64; 3]> {
        let options = RenderOptions {
            directions: true,
            ..RenderOptions::default()
        };
        render(scene, &options)
            .unwrap()
            .directions
            .unwrap()
            .iter()
            .map(|d| d.map(f64::from))
            .collect()
    }

    /// The angles of `scene` against the reference on the pixels of `lo..=hi` surfaces.
    fn score(&self, scene: &Scene, lo: i16, hi: i16) -> AngleStats {
        angular_error(&self.directions(scene), &self.dirs, &self.region(lo, hi)).unwrap()
    }
}

fn budget(k: usize) -> serde_json::Value {
    serde_json::json!({"tolerance": 1e-6, "max_domains": k})
}

/// On Spot (a closed solid), doubling the domain budget from 1 to 256 never makes the
/// two-surface error more than 10% worse, at the median or at the 95th percentile; a
/// change of less than the reference's own agreement with lensfit's ground truth (its
/// noise: `ray-traced` against it) counts as no change.
#[test]
fn exact_lens_converges_on_spot_as_domains_are_added() {
    let Some(r) = load("spot_glass") else {
        return;
    };
    let floor = r.score(&r.scene("ray-traced", None), 2, 2);
    let mut last: Option<AngleStats> = None;
    let mut k = 1;
    while k <= 256 {
        let domains = (k > 1).then(|| budget(k));
        let s = r.score(&r.scene("exact-lens", domains), 2, 2);
        eprintln!(
            "spot, {k} domains: p50 {:.3}° p95 {:.3}° ({} pixels)",
            s.p50_deg, s.p95_deg, s.count
        );
        if let Some(prev) = &last {
            for (name, now, before, noise) in [
                ("p50", s.p50_deg, prev.p50_deg, floor.p50_deg),
                ("p95", s.p95_deg, prev.p95_deg, floor.p95_deg),
            ] {
                assert!(
                    now <= 1.1 * before || now - before <= noise,
                    "{k} domains: {name} {now:.3}° after {before:.3}°"
                );
            }
        }
        last = Some(s);
        k *= 2;
    }
}

/// At the default budget, `exact-lens` through Spot's domains beats `single-interface`
/// by at least 2× at the median and the 95th percentile, and meets the goal beyond that
/// (p50 ≤ 1°, p95 ≤ 5°).
#[test]
fn the_default_domains_beat_single_interface_on_spot() {
    let Some(r) = load("spot_glass") else {
        return;
    };
    let single = r.score(&r.scene("single-interface", None), 2, 2);
    let domains = r.score(&r.scene("exact-lens", Some(serde_json::json!({}))), 2, 2);
    eprintln!(
        "spot: single-interface p50 {:.2}° p95 {:.2}°, exact-lens default domains p50 {:.3}° p95 {:.3}°",
        single.p50_deg, single.p95_deg, domains.p50_deg, domains.p95_deg
    );
    assert!(
        domains.p50_deg * 2.0 <= single.p50_deg,
        "{domains:?} vs {single:?}"
    );
    assert!(
        domains.p95_deg * 2.0 <= single.p95_deg,
        "{domains:?} vs {single:?}"
    );
    assert!(
        domains.p50_deg <= 1.0 && domains.p95_deg <= 5.0,
        "{domains:?}"
    );
}

/// On the vase, pixels that cross three or four surfaces (two thin walls) get no worse
/// with lens domains than without refraction (`none`), at the median and the 95th
/// percentile: one lens per solid, the default budget and a budget of 8.
#[test]
fn thin_walls_are_no_worse_than_none() {
    let Some(r) = load("vase_glass") else {
        return;
    };
    let none = r.score(&r.scene("none", None), 3, 4);
    for domains in [None, Some(serde_json::json!({})), Some(budget(8))] {
        let what = format!("{domains:?}");
        let s = r.score(&r.scene("exact-lens", domains), 3, 4);
        eprintln!(
            "vase walls, {what}: p50 {:.2}° p95 {:.2}° (none {:.2}° {:.2}°)",
            s.p50_deg, s.p95_deg, none.p50_deg, none.p95_deg
        );
        assert!(s.p50_deg <= none.p50_deg, "{what}: {s:?} vs {none:?}");
        assert!(s.p95_deg <= none.p95_deg, "{what}: {s:?} vs {none:?}");
    }
}

/// Each domain's `error.optical` predicts the 95th percentile of the error measured on
/// the two-surface pixels that leave the glass through its faces and that its caps
/// carry (those of 50 pixels or more), within a factor of 2, and its `uncarried` share
/// the share of those pixels its caps cannot carry (within a factor of 2, or both
/// under 1%). Angles are floored at the reference's own agreement with lensfit's ground
/// truth on those pixels: an error below the reference's noise is not measurable
/// against it.
#[test]
fn each_domain_predicts_its_measured_error() {
    let Some(r) = load("spot_glass") else {
        return;
    };
    let scene = r.scene("exact-lens", Some(budget(32)));
    let got = r.directions(&scene);
    let truth = r.directions(&r.scene("ray-traced", None));
    // The decomposition the render made: the same mesh, settings and view.
    let obj = scene.objects().first().unwrap();
    let Shape::Mesh(m) = &obj.shape else {
        panic!("spot is a mesh");
    };
    let camera = scene.camera();
    let ior = 1.5;
    let normals = shading_normals(&m.mesh, &NormalOptions::default()).unwrap();
    let cfg = FitConfig::new(ior, Some(obj.center() - camera.position)).unwrap();
    let seen = Seen {
        eye: Some(camera.position),
        facing: true,
        normals: Some(&normals),
        paraxial: false,
        stop: None,
        unjudged: false,
    };
    let d: Decomposition = decompose_seen(&m.mesh, &m.domains.unwrap(), &cfg, &seen).unwrap();
    assert!(d.domains.len() > 2, "{} domains", d.domains.len());
    let sheets = Sheets::new(&m.mesh, &d, &normals, ior);
    let tm = TriangleMesh::new(&m.mesh, Some(normals)).unwrap();
    let cam = lensfit::render::camera::Camera::new(camera);
    let region = r.region(2, 2);
    let angle = |a: &[f64; 3], b: &[f64; 3]| {
        let (a, b) = (Vec3::from(*a).normalize(), Vec3::from(*b).normalize());
        (2.0 * ((a - b).norm() * 0.5).min(1.0).asin()).to_degrees()
    };
    // Per domain: the carried pixels' angles, the reference's noise there, and how
    // many pixels the caps did not carry.
    let n = d.domains.len();
    let (mut measured, mut floor, mut missed) =
        (vec![Vec::new(); n], vec![Vec::new(); n], vec![0usize; n]);
    for (i, &inside) in region.as_slice().iter().enumerate() {
        if !inside {
            continue;
        }
        let (x, y) = ((i % r.width) as f64 + 0.5, (i / r.width) as f64 + 0.5);
        let dir = cam.pixel_direction(x, y);
        let Some((entry, into, face)) = path(&tm, cam.origin, dir, ior) else {
            continue;
        };
        let dom = d.assignment[face as usize] as usize;
        if sheets.leave(&entry, &into, 65).carried == Carried::Yes {
            measured[dom].push(angle(&got[i], &r.dirs[i]));
            floor[dom].push(angle(&truth[i], &r.dirs[i]));
        } else {
            missed[dom] += 1;
        }
    }
    let p95 = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        lensfit::render::score::percentile_sorted(v, 95.0)
    };
    let mut checked = 0;
    for (k, dom) in d.domains.iter().enumerate() {
        let (m, f) = (&mut measured[k], &mut floor[k]);
        let pixels = m.len() + missed[k];
        if pixels < 50 {
            continue;
        }
        let noise = p95(f);
        let (est, got) = (dom.error.optical.to_degrees().max(noise), p95(m).max(noise));
        let share = missed[k] as f64 / pixels as f64;
        eprintln!(
            "domain {}: {pixels} pixels, estimate {:.4}° ({:.1}% uncarried), measured {:.4}° ({:.1}%), reference noise {noise:.4}°",
            dom.id,
            dom.error.optical.to_degrees(),
            100.0 * dom.error.uncarried,
            p95(m),
            100.0 * share
        );
        assert!(
            est <= 2.0 * got && got <= 2.0 * est,
            "domain {}: estimate {est:.4}° against {got:.4}°",
            dom.id
        );
        let (a, b) = (dom.error.uncarried, share);
        assert!(
            (a < 0.01 && b < 0.01) || (a <= 2.0 * b && b <= 2.0 * a),
            "domain {}: uncarried {a:.4} estimated, {b:.4} measured",
            dom.id
        );
        checked += 1;
    }
    assert!(checked >= 3, "{checked} domains checked");
}

/// The exact path of the camera ray from `origin` along `dir` through `tm` (glass of
/// index `ior`): where it enters, the direction it takes inside, and the face it first
/// leaves by.
fn path(tm: &TriangleMesh, origin: Vec3, dir: Vec3, ior: f64) -> Option<(Vec3, Vec3, u32)> {
    let hit = tm.intersect(&Ray::new(origin, dir), f64::INFINITY)?;
    let Refraction::Refracted(inside) = refract(&dir, &hit.ns, 1.0, ior) else {
        return None;
    };
    let inside = inside.normalize();
    // Off the surface, into the glass, by a hair of the scene's scale.
    let start = hit.p + inside * 1e-9 * (1.0 + hit.p.norm());
    let exit = tm.intersect(&Ray::new(start, inside), f64::INFINITY)?;
    Some((hit.p, inside, exit.part))
}

/// A lens tessellated with its vertices on its spheres is one domain at every
/// tolerance down to 1e-4 rad: the caps carry every probe ray out through the faces
/// the renderer shades with, so no split can lower the error, and none is made.
#[test]
fn a_perfect_lens_is_one_domain() {
    let spec = LensSpec {
        rho1: 0.5,
        rho2: -0.4,
        thickness: 0.7,
        aperture: 1.0,
    };
    let mesh = r#gen::lens(&spec, 24, 64).unwrap();
    for tolerance in [1e-2, 1e-3, 1e-4] {
        let b = Budget {
            tolerance,
            ..Budget::default()
        };
        let d = decompose(&mesh, &b).unwrap();
        assert_eq!(
            d.domains.len(),
            1,
            "at {tolerance}: {:?}",
            d.domains[0].error
        );
        assert!(d.meets_budget(), "at {tolerance}: {:?}", d.domains[0].error);
        assert_eq!(d.stopped, lensfit::decompose::Stopped::Budget);
        assert!(d.domains[0].error.rays > 1000);
    }
}

/// Without a budget, `lensfit fit` answers one lens per separate solid: a scene export
/// of two glass objects in one file gives one domain each, from the CLI and from the
/// fit request the HTTP service runs.
#[test]
fn separate_solids_get_one_lens_each_by_default() {
    let a = r#gen::lens(
        &LensSpec {
            rho1: 0.5,
            rho2: -0.25,
            thickness: 0.6,
            aperture: 1.0,
        },
        16,
        48,
    )
    .unwrap();
    let b = r#gen::sphere(0.7, 16, 32)
        .unwrap()
        .transformed(
            &lensfit::math::Mat3::identity(),
            &Vec3::new(3.0, 0.5, 0.0),
            1.0,
        )
        .unwrap();
    let mesh = Mesh::merge(&[a, b]).unwrap();
    let request = lensfit::api::request::FitRequest::default();
    let answer = request.fit(&mesh).unwrap();
    assert_eq!(answer.domains.len(), 2);
    assert!(answer.budget.is_none());
    let path = std::env::temp_dir().join(format!("lensfit-two-solids-{}.obj", std::process::id()));
    std::fs::write(&path, lensfit::mesh::write::write_obj(&mesh)).unwrap();
    let out = std::process::Command::new(common::lensfit_bin())
        .args(["fit", path.to_str().unwrap()])
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&path);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let domains = v["domains"].as_array().unwrap();
    assert_eq!(domains.len(), 2, "{v}");
    let centres: Vec<f64> = domains
        .iter()
        .map(|d| d["lens"]["center"][0].as_f64().unwrap())
        .collect();
    assert!(
        centres.iter().any(|&x| x.abs() < 0.1) && centres.iter().any(|&x| (x - 3.0).abs() < 0.1),
        "{centres:?}"
    );
}
