//! The optics core against `reference/optics/lens_cases.json` (two optical-design
//! packages and a 60-digit tracer; see its README), and the `lensfit trace` CLI.
//!
//! Tolerances, as the reference README sets them:
//! - paraxial matrices, focal lengths and cardinal planes: relative 1e-12 (for `γ`,
//!   relative to the magnitude of its terms, since the afocal case has `γ = 0` exactly
//!   and any f64 evaluation leaves ~1e-17);
//! - exact exit directions: 1e-12 rad, exit heights: 1e-12 of the lens scale
//!   `max(semi_aperture, d, |exit height|)` (the reference's own normaliser);
//! - near-grazing rays — those with cos² of the incidence angle below 1e-2 at either
//!   surface (the 0.999-aperture and (1 − 1e-6)·R rays of ball lenses and menisci), whose
//!   exit direction is ill-conditioned as 1/cos — 1e-9 rad and 1e-9 of the scale;
//! - `knife_edge_*` rays (tangent incidence or exactly critical TIR) may take either
//!   status; they must still give finite, unit answers;
//! - statuses identical otherwise.

use std::io::Write;
use std::process::{Command, Stdio};

use lensfit::math::{Vec2, Vec3};
use lensfit::optics::ThickLens;
use lensfit::optics::trace::{
    Miss, Ray, Status, Surface, TraceOptions, trace_exact, trace_paraxial,
};
use serde_json::Value;

use crate::common;

const STRICT: f64 = 1e-12;
const GRAZING: f64 = 1e-9;

fn load() -> Option<Value> {
    let path = common::shared_file("reference/optics/lens_cases.json")?;
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    Some(serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
}

/// A number that the reference may write as a string ("inf", "nan").
fn num(v: &Value) -> f64 {
    match v {
        Value::Number(n) => n.as_f64().unwrap_or(f64::NAN),
        Value::String(s) => s.parse().unwrap_or(f64::NAN),
        _ => f64::NAN,
    }
}

fn vec3(v: &Value) -> Vec3 {
    Vec3::new(num(&v[0]), num(&v[1]), num(&v[2]))
}

fn lens_of(case: &Value, aperture: Option<f64>) -> ThickLens {
    let i = &case["inputs"];
    ThickLens {
        rho1: num(&i["c1"]),
        rho2: num(&i["c2"]),
        thickness: num(&i["d"]),
        ior: num(&i["nu"]),
        aperture,
    }
}

fn ray_of(r: &Value) -> Ray {
    let p0 = vec3(&r["p0"]);
    let u0 = vec3(&r["u0"]);
    Ray::try_new(Vec2::new(p0.x, p0.y), u0).unwrap()
}

fn flags(r: &Value) -> Vec<String> {
    r["flags"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|f| f.as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default()
}

fn knife_edge(r: &Value) -> bool {
    flags(r).iter().any(|f| f.starts_with("knife_edge"))
}

fn near_grazing(r: &Value) -> bool {
    let e = &r["exact"];
    let c1 = num(&e["cos2_incidence_s1"]);
    let c2 = num(&e["cos2_incidence_s2"]);
    (c1.is_finite() && c1 < 1e-2) || (c2.is_finite() && c2.abs() < 1e-2)
}

fn reference_status(r: &Value) -> Status {
    match r["status"].as_str() {
        Some("ok") => Status::Ok,
        Some("tir_s2") => Status::Tir,
        Some("miss_s1") | Some("miss_s2") => Status::Miss,
        other => panic!("unknown reference status {other:?}"),
    }
}

fn scale_of(case: &Value, transverse: f64) -> f64 {
    num(&case["semi_aperture"])
        .max(num(&case["inputs"]["d"]))
        .max(transverse)
}

/// The largest errors seen, for the summary line.
#[derive(Default)]
struct Worst {
    dir: f64,
    pos: f64,
    dir_grazing: f64,
    pos_grazing: f64,
    rays: usize,
}

#[test]
fn paraxial_matrices_focal_lengths_and_planes() {
    let Some(data) = load() else { return };
    let cases = data["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 23);
    let mut worst = 0.0f64;
    for case in cases {
        let id = case["id"].as_str().unwrap();
        let lens = lens_of(case, None);
        let m = lens.transfer();
        let p = &case["paraxial"];
        let r = &p["matrix_eq8"];
        let rel = |got: f64, want: f64, scale: f64| (got - want).abs() / scale;
        let errs = [
            rel(m.alpha, num(&r[0][0]), num(&r[0][0]).abs()),
            rel(m.beta, num(&r[0][1]), num(&r[0][1]).abs()),
            // γ: relative to the magnitude of its terms (0 only for flat plates, where
            // both sides are exactly 0).
            if m.gamma_scale == 0.0 {
                if m.gamma == num(&r[1][0]) {
                    0.0
                } else {
                    f64::INFINITY
                }
            } else {
                rel(
                    m.gamma,
                    num(&r[1][0]),
                    num(&r[1][0]).abs().max(m.gamma_scale),
                )
            },
            rel(m.delta, num(&r[1][1]), num(&r[1][1]).abs()),
        ];
        for (k, e) in errs.iter().enumerate() {
            assert!(*e <= STRICT, "{id}: matrix entry {k} relative error {e:e}");
            worst = worst.max(*e);
        }
        // αδ − βγ = 1 (the printed αδ + βγ is not).
        assert!((m.det() - 1.0).abs() < 1e-14, "{id}: det {}", m.det());
        let efl = num(&p["efl"]);
        if efl.is_finite() {
            let c = lens
                .cardinal_points()
                .unwrap_or_else(|| panic!("{id}: focal lens reported afocal"));
            for (name, got, key) in [
                ("efl", c.efl, "efl"),
                ("bfl", c.bfl, "bfl"),
                ("ffl", c.ffl, "ffl"),
                (
                    "front principal plane",
                    c.front_principal_z,
                    "front_principal_plane_z",
                ),
                (
                    "back principal plane",
                    c.back_principal_z,
                    "back_principal_plane_z",
                ),
                ("front focal point", c.front_focal_z, "front_focal_point_z"),
                ("back focal point", c.back_focal_z, "back_focal_point_z"),
            ] {
                let want = num(&p[key]);
                let e = (got - want).abs() / want.abs().max(f64::MIN_POSITIVE);
                assert!(e <= STRICT, "{id}: {name} {got} vs {want} (relative {e:e})");
                worst = worst.max(e);
            }
            assert_eq!(lens.focal_length(), Some(c.efl));
        } else {
            // Afocal: the reference writes "inf"; lensfit answers None (JSON null).
            assert_eq!(
                lens.focal_length(),
                None,
                "{id}: afocal lens given a focal length"
            );
            assert_eq!(lens.cardinal_points(), None);
        }
    }
    eprintln!("paraxial: worst relative error {worst:e} over 23 lenses");
}

#[test]
fn exact_rays_match_the_reference() {
    let Some(data) = load() else { return };
    let mut worst = Worst::default();
    let virtual_opts = TraceOptions {
        virtual_surfaces: true,
        ..TraceOptions::default()
    };
    for case in data["cases"].as_array().unwrap() {
        let id = case["id"].as_str().unwrap();
        let lens = lens_of(case, None);
        for r in case["rays"].as_array().unwrap() {
            let label = format!("{id}/{}", r["label"].as_str().unwrap_or("?"));
            let ray = ray_of(r);
            let fl = flags(r);
            let want = reference_status(r);
            // 1. Sequential-package semantics (virtual surfaces, no aperture): the
            //    reference status and values exactly.
            let got = trace_exact(&lens, &ray, &virtual_opts);
            assert!(
                got.direction.iter().all(|v| v.is_finite()),
                "{label}: {got:?}"
            );
            assert!((got.direction.norm() - 1.0).abs() < 1e-14, "{label}");
            assert!(got.height.iter().all(|v| v.is_finite()), "{label}");
            if knife_edge(r) {
                continue;
            }
            assert_eq!(got.status, want, "{label}: {got:?}");
            let tol = if near_grazing(r) { GRAZING } else { STRICT };
            let e = &r["exact"];
            let (dir_ref, pos_ref) = match want {
                Status::Ok => (
                    vec3(&e["exit_dir"]),
                    vec3(&e["exit_point_back_vertex_plane"]),
                ),
                Status::Tir => (vec3(&e["tir_reflected_dir"]), vec3(&e["hit2"])),
                Status::Miss => {
                    let surface = if r["status"] == "miss_s1" {
                        Surface::Front
                    } else {
                        Surface::Back
                    };
                    assert_eq!(got.miss, Some(Miss::Sphere(surface)), "{label}");
                    continue;
                }
            };
            let de = (got.direction - dir_ref).norm();
            let pe = (got.height - pos_ref.xy()).norm() / scale_of(case, pos_ref.xy().norm());
            assert!(de <= tol, "{label}: direction error {de:e} > {tol:e}");
            assert!(pe <= tol, "{label}: height error {pe:e} > {tol:e}");
            if want == Status::Ok {
                let path = num(&e["path_in_glass"]);
                let pth = (got.path - path).abs() / scale_of(case, 0.0);
                assert!(pth <= tol, "{label}: path {} vs {path}", got.path);
            }
            if tol == STRICT {
                worst.dir = worst.dir.max(de);
                worst.pos = worst.pos.max(pe);
            } else {
                worst.dir_grazing = worst.dir_grazing.max(de);
                worst.pos_grazing = worst.pos_grazing.max(pe);
            }
            worst.rays += 1;

            // 2. The contract's semantics (no aperture): a negative path in the glass
            //    is a miss; everything else as the reference.
            let plain = trace_exact(&lens, &ray, &TraceOptions::default());
            if fl.iter().any(|f| f == "negative_path_in_glass") {
                assert_eq!(plain.status, Status::Miss, "{label}");
                assert_eq!(plain.miss, Some(Miss::NegativePath), "{label}");
            } else {
                assert_eq!(plain, got, "{label}");
            }

            // 3. With the aperture at the rim: rays the packages traced only virtually
            //    (hits outside the rim, negative path) are misses.
            let rim = num(&case["rim_height"]);
            if rim.is_finite() {
                let with = trace_exact(&lens_of(case, Some(rim)), &ray, &TraceOptions::default());
                let outside = fl.iter().any(|f| {
                    f == "negative_path_in_glass"
                        || f == "s1_hit_outside_lens_rim"
                        || f == "s2_hit_outside_lens_rim"
                });
                if outside {
                    assert_eq!(with.status, Status::Miss, "{label} (aperture {rim})");
                } else {
                    assert_eq!(with, plain, "{label} (aperture {rim})");
                }
            }
        }
    }
    eprintln!(
        "exact: {} rays; worst direction error {:e} rad, height {:e} of scale; near-grazing {:e} rad, {:e}",
        worst.rays, worst.dir, worst.pos, worst.dir_grazing, worst.pos_grazing
    );
    assert!(worst.rays > 250);
}

#[test]
fn paraxial_rays_match_the_reference() {
    let Some(data) = load() else { return };
    let mut n = 0;
    for case in data["cases"].as_array().unwrap() {
        let id = case["id"].as_str().unwrap();
        let lens = lens_of(case, None);
        for r in case["rays"].as_array().unwrap() {
            let p = &r["paraxial"];
            if p.is_null() || p["A_out"].is_null() {
                continue;
            }
            let label = format!("{id}/{}", r["label"].as_str().unwrap_or("?"));
            let got = trace_paraxial(&lens, &ray_of(r));
            let a = Vec2::new(num(&p["A_out"][0]), num(&p["A_out"][1]));
            let s = Vec2::new(num(&p["S_out"][0]), num(&p["S_out"][1]));
            let ae = (got.height - a).norm() / scale_of(case, a.norm());
            assert!(ae <= STRICT, "{label}: A' error {ae:e}");
            if s.norm() < 1.0 {
                assert_eq!(got.status, Status::Ok, "{label}");
                assert!((got.direction.xy() - s).norm() <= STRICT, "{label}: S'");
                // Eq. 5, even parity.
                let z = ((1.0 - s.norm()) * (1.0 + s.norm())).sqrt();
                assert!((got.direction.z - z).abs() <= STRICT, "{label}: ζ'");
            } else {
                assert_eq!(got.status, Status::Tir, "{label}");
            }
            n += 1;
        }
    }
    assert!(n > 250, "{n}");
}

#[test]
fn paraxial_error_sweep_and_its_cubic_rate() {
    // The reference sweeps the paraxial-vs-exact exit-direction error from the axis to
    // the rim. Our two models must reproduce every point to relative 1e-6 plus 5e-15
    // absolute (the exact trace's own rounding, ≤ 2.5e-15 rad over the reference rays),
    // and the log-log slope fitted over h/a ∈ [0.03, 0.3] must be the reference's to
    // 1e-4 (theory: 3, the Seidel order) wherever every fitted point is above 1e-9, so
    // that rounding moves the slope by < 1e-5 (near-flat, ν → 1 and d = 1e-6 lenses
    // have errors of 1e-27..1e-11 there: only their points are checked).
    let Some(data) = load() else { return };
    let mut exponents = Vec::new();
    for case in data["cases"].as_array().unwrap() {
        let id = case["id"].as_str().unwrap();
        let sweep = &case["paraxial_error_vs_height"];
        let Some(points) = sweep["points"].as_array() else {
            continue;
        };
        let lens = lens_of(case, None);
        let theta = num(&sweep["theta"]);
        let mut fit = Vec::new();
        for pt in points {
            if pt["status"] != "ok" {
                continue;
            }
            let h = num(&pt["h"]);
            let ray =
                Ray::try_new(Vec2::new(0.0, h), Vec3::new(0.0, theta.sin(), theta.cos())).unwrap();
            let e = trace_exact(&lens, &ray, &TraceOptions::default());
            let p = trace_paraxial(&lens, &ray);
            if e.status != Status::Ok || p.status != Status::Ok {
                continue;
            }
            let chord = (e.direction - p.direction).norm();
            let angle = 2.0 * (0.5 * chord).asin();
            let want = num(&pt["angle_err_rad"]);
            assert!(
                (angle - want).abs() <= 1e-6 * want + 5e-15,
                "{id} h/a={}: {angle:e} vs {want:e}",
                num(&pt["h_over_a"])
            );
            let ha = num(&pt["h_over_a"]);
            if (0.03..=0.3).contains(&ha) {
                fit.push((ha.ln(), angle.ln(), want));
            }
        }
        let want_exp = num(&sweep["fit_angle_err_vs_h_over_a_0.03_to_0.3"]["exponent"]);
        if fit.len() >= 2 && want_exp.is_finite() && fit.iter().all(|p| p.2 > 1e-9) {
            let n = fit.len() as f64;
            let (mx, my) = fit
                .iter()
                .fold((0.0, 0.0), |(a, b), (x, y, _)| (a + x / n, b + y / n));
            let (sxy, sxx) = fit.iter().fold((0.0, 0.0), |(a, b), (x, y, _)| {
                (a + (x - mx) * (y - my), b + (x - mx).powi(2))
            });
            let slope = sxy / sxx;
            assert!(
                (slope - want_exp).abs() < 1e-4,
                "{id}: exponent {slope} vs {want_exp}"
            );
            assert!(
                (2.9..3.5).contains(&slope),
                "{id}: exponent {slope} is not cubic"
            );
            exponents.push((id.to_owned(), slope));
        }
    }
    assert!(exponents.len() >= 12, "{exponents:?}");
    eprintln!("paraxial error exponents: {exponents:?}");
}

// ------------------------------------------------------------------------------------------
// The CLI

fn run_trace(input: &str) -> (Vec<String>, bool) {
    let mut child = Command::new(common::lensfit_bin())
        .arg("trace")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn lensfit trace");
    let mut stdin = child.stdin.take().unwrap();
    let input = input.to_owned();
    // Write from a thread so a full stdout pipe cannot deadlock us.
    let writer = std::thread::spawn(move || stdin.write_all(input.as_bytes()));
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap().unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    (
        text.lines().map(str::to_owned).collect(),
        out.status.success(),
    )
}

fn request(lens: &ThickLens, ray: &Ray, model: &str) -> String {
    serde_json::json!({
        "lens": {"rho1": lens.rho1, "rho2": lens.rho2, "thickness": lens.thickness,
                 "ior": lens.ior, "aperture": lens.aperture},
        "ray": {"height": [ray.height.x, ray.height.y],
                "direction": [ray.direction.x, ray.direction.y, ray.direction.z]},
        "model": model,
    })
    .to_string()
}

#[test]
fn cli_streams_statuses_and_survives_malformed_lines() {
    let biconvex = ThickLens {
        rho1: 1.0,
        rho2: -1.0,
        thickness: 0.2,
        ior: 1.5,
        aperture: Some(0.43),
    };
    let hemisphere = ThickLens {
        rho1: 0.0,
        rho2: -1.0,
        thickness: 1.0,
        ior: 1.5,
        aperture: None,
    };
    let ok = Ray::try_new(Vec2::new(0.0, 0.1), Vec3::z()).unwrap();
    let tir = Ray::try_new(Vec2::new(0.0, 0.9), Vec3::z()).unwrap();
    let miss = Ray::try_new(Vec2::new(0.0, 0.5), Vec3::z()).unwrap();
    let lines = [
        request(&biconvex, &ok, "exact"),
        request(&hemisphere, &tir, "exact"),
        "{\"lens\": {\"rho1\": 1}".to_owned(),
        request(&biconvex, &miss, "exact"),
        request(&biconvex, &ok, "paraxial"),
        request(&biconvex, &ok, "exact").replace("[0.0,0.0,1.0]", "[0.0,0.0,-1.0]"),
    ];
    let (out, success) = run_trace(&(lines.join("\n") + "\n"));
    assert!(success);
    assert_eq!(out.len(), lines.len(), "{out:?}");
    let v: Vec<Value> = out
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(v[0]["status"], "ok");
    assert_eq!(v[1]["status"], "tir");
    assert!(
        v[2]["error"]
            .as_str()
            .unwrap()
            .contains("cannot parse JSON"),
        "{}",
        out[2]
    );
    assert_eq!(v[3]["status"], "miss");
    assert_eq!(v[4]["status"], "ok");
    assert!(
        v[5]["error"].as_str().unwrap().contains("ray.direction"),
        "{}",
        out[5]
    );
    // The CLI answers what the library answers, to the bit (JSON floats round-trip).
    let lib = trace_exact(&biconvex, &ok, &TraceOptions::default());
    assert_eq!(v[0]["height"][1].as_f64(), Some(lib.height.y));
    assert_eq!(v[0]["direction"][2].as_f64(), Some(lib.direction.z));
    let par = trace_paraxial(&biconvex, &ok);
    assert_eq!(v[4]["direction"][1].as_f64(), Some(par.direction.y));
    // Direction is unit; exact and paraxial differ (by ~1e-4 at this height).
    let d: Vec<f64> = (0..3)
        .map(|k| v[0]["direction"][k].as_f64().unwrap())
        .collect();
    assert!((d.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-15);
    assert_ne!(v[0]["direction"], v[4]["direction"]);
}

#[test]
fn cli_reproduces_the_reference_rays() {
    // Every reference ray through the CLI (no aperture: a negative path is a miss).
    let Some(data) = load() else { return };
    let mut input = String::new();
    let mut expected = Vec::new();
    for case in data["cases"].as_array().unwrap() {
        let lens = lens_of(case, None);
        for r in case["rays"].as_array().unwrap() {
            input.push_str(&request(&lens, &ray_of(r), "exact"));
            input.push('\n');
            expected.push((case, r));
        }
    }
    let (out, success) = run_trace(&input);
    assert!(success);
    assert_eq!(out.len(), expected.len());
    for (line, (case, r)) in out.iter().zip(&expected) {
        let label = format!(
            "{}/{}",
            case["id"].as_str().unwrap(),
            r["label"].as_str().unwrap()
        );
        let v: Value = serde_json::from_str(line).unwrap();
        let status = v["status"]
            .as_str()
            .unwrap_or_else(|| panic!("{label}: {line}"));
        if knife_edge(r) {
            continue;
        }
        let negative = flags(r).iter().any(|f| f == "negative_path_in_glass");
        let want = if negative {
            "miss"
        } else {
            match reference_status(r) {
                Status::Ok => "ok",
                Status::Tir => "tir",
                Status::Miss => "miss",
            }
        };
        assert_eq!(status, want, "{label}");
        if status == "ok" {
            let tol = if near_grazing(r) { GRAZING } else { STRICT };
            let dir = vec3(&v["direction"]);
            let want_dir = vec3(&r["exact"]["exit_dir"]);
            assert!((dir - want_dir).norm() <= tol, "{label}");
        }
    }
}

#[test]
fn rim_radius_matches_the_reference() {
    let Some(data) = load() else { return };
    for case in data["cases"].as_array().unwrap() {
        let id = case["id"].as_str().unwrap();
        let want = num(&case["rim_height"]);
        let got = lens_of(case, None).rim_radius();
        if want.is_finite() {
            assert!(
                (got - want).abs() <= 1e-9 * want,
                "{id}: rim {got} vs {want}"
            );
        } else {
            assert_eq!(got, f64::INFINITY, "{id}");
        }
    }
}
