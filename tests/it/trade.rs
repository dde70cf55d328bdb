//! `lensfit trade`: the Pareto front on synthetic tables, the report's schema (the DTO,
//! its round trip, the README's field list), determinism of the error figures, and the
//! command end to end. The HTTP route is tested in `server.rs` beside the other routes.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::Command;

use lensfit::api::trade::TradeReport;
use lensfit::render::scene::{RefuseFiles, Scene, SceneLimits};
use lensfit::trade::{self, TradeOptions, pareto_front};
use serde_json::Value;

/// A 32×32 glass ball over the grid.
fn sphere_scene() -> Scene {
    let json = br#"{ "camera": {"position": [0,0,5], "look_at": [0,0,0], "up": [0,1,0],
                     "fov_y_deg": 30, "width": 32, "height": 32},
      "environment": {"kind": "grid", "resolution": 64},
      "objects": [ {"shape": {"sphere": {"center": [0,0,0], "radius": 1}},
                    "material": {"glass": {"ior": 1.5}}} ],
      "refraction": "paraxial-lens", "fresnel": false }"#;
    Scene::from_json(json, &SceneLimits::default(), &RefuseFiles).expect("the sphere scene")
}

/// The fixture's biconvex lens mesh, 32×24, tilted toward the camera.
fn mesh_scene_json() -> Value {
    let obj = std::fs::read_to_string(super::common::fixture("biconvex.obj")).expect("fixture");
    serde_json::json!({
        "camera": {"position": [1.5, 0.5, 5], "look_at": [0, 0, 0], "up": [0, 1, 0],
                   "fov_y_deg": 32, "width": 32, "height": 24},
        "environment": {"kind": "grid", "resolution": 64},
        "objects": [ {"shape": {"mesh": {"obj": obj}}, "material": {"glass": {"ior": 1.5}}} ],
        "refraction": "paraxial-lens", "fresnel": false
    })
}

fn mesh_scene() -> Scene {
    let bytes = serde_json::to_vec(&mesh_scene_json()).unwrap();
    Scene::from_json(&bytes, &SceneLimits::default(), &RefuseFiles).expect("the mesh scene")
}

fn quick() -> TradeOptions {
    TradeOptions {
        runs: 1,
        reference_spp: 4,
        ..TradeOptions::default()
    }
}

#[test]
fn pareto_front_of_synthetic_tables() {
    let check = |points: &[(f64, Option<f64>)], expected: &[bool]| {
        assert_eq!(pareto_front(points), expected, "{points:?}");
    };
    // A single point is its own front; an empty table has none.
    check(&[(1.0, Some(1.0))], &[true]);
    check(&[], &[]);
    // A staircase: every point trades time for error.
    check(
        &[(1.0, Some(9.0)), (2.0, Some(4.0)), (4.0, Some(1.0))],
        &[true, true, true],
    );
    // Dominated points: slower and as wrong, or as slow and more wrong.
    check(
        &[
            (1.0, Some(5.0)),
            (2.0, Some(5.0)),
            (1.0, Some(6.0)),
            (3.0, Some(0.5)),
        ],
        &[true, false, false, true],
    );
    // Duplicates: neither beats the other strictly, both stay; a tie in time with less
    // error pushes the other off.
    check(
        &[(1.0, Some(2.0)), (1.0, Some(2.0)), (1.0, Some(1.0))],
        &[false, false, true],
    );
    check(&[(1.0, Some(2.0)), (1.0, Some(2.0))], &[true, true]);
    // Zero errors are ordinary values.
    check(&[(5.0, Some(0.0)), (1.0, Some(3.0))], &[true, true]);
    // Points with no error, a NaN error or a NaN time are never on the front and push
    // nothing off it.
    check(
        &[
            (0.1, None),
            (0.1, Some(f64::NAN)),
            (f64::NAN, Some(0.0)),
            (2.0, Some(2.0)),
        ],
        &[false, false, false, true],
    );
}

/// Every field of the report JSON, as dotted paths (`configurations[].time.median_s`).
fn json_paths(v: &Value, at: &str, out: &mut BTreeSet<String>) {
    match v {
        Value::Object(map) => {
            for (k, sub) in map {
                let path = if at.is_empty() {
                    k.clone()
                } else {
                    format!("{at}.{k}")
                };
                out.insert(path.clone());
                json_paths(sub, &path, out);
            }
        }
        Value::Array(items) => {
            for item in items.iter().filter(|i| i.is_object()) {
                json_paths(item, &format!("{at}[]"), out);
            }
        }
        _ => {}
    }
}

/// The fields the README's `report.json` schema names: the backticked names before the
/// dash of each list item in its "Schema of `report.json`" part.
fn readme_paths() -> BTreeSet<String> {
    let readme =
        std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md"))
            .expect("README");
    let start = readme
        .find("Schema of `report.json`")
        .expect("the README has the schema of report.json");
    let rest = &readme[start..];
    let end = rest[1..].find("\n#").map_or(rest.len(), |i| i + 1);
    // Items, each with its continuation lines; each names its fields in backticks
    // before its dash.
    let mut items: Vec<String> = Vec::new();
    for line in rest[..end].lines().map(str::trim_start) {
        if let Some(item) = line.strip_prefix("- ") {
            items.push(item.to_string());
        } else if let Some(last) = items.last_mut().filter(|_| !line.is_empty()) {
            last.push(' ');
            last.push_str(line);
        }
    }
    items
        .iter()
        .filter_map(|l| l.split(" — ").next())
        .flat_map(|names| {
            names
                .split('`')
                .skip(1)
                .step_by(2)
                .map(str::to_string)
                .collect::<Vec<_>>()
        })
        .collect()
}

#[test]
fn report_schema_is_complete_typed_and_documented() {
    let t = trade::run(&sphere_scene(), &SceneLimits::default(), &quick()).expect("trade");
    let mut dto = TradeReport::from(&t.report);
    // Analytic shapes only: every model and `auto` at the full map, three models through
    // four maps, no budgets (said in a note).
    assert_eq!(dto.configurations.len(), 7 + 3 * 4);
    assert!(
        dto.notes.iter().any(|n| n.contains("no glass mesh")),
        "{:?}",
        dto.notes
    );
    let labels: BTreeSet<&str> = dto
        .configurations
        .iter()
        .map(|c| c.label.as_str())
        .collect();
    assert_eq!(labels.len(), dto.configurations.len(), "labels are unique");
    assert!(!dto.pareto_front.is_empty());
    for c in &dto.configurations {
        assert_eq!(c.time.runs_s.len(), 1);
        assert!(c.time.min_s <= c.time.median_s && c.time.median_s <= c.time.max_s);
        assert!(c.error.p95_deg >= 0.0 && c.error.max_deg <= 180.0);
        assert_eq!(c.error.pixels, dto.reference.object_pixels);
        assert_eq!(c.pareto, dto.pareto_front.contains(&c.label), "{}", c.label);
    }
    // The ray-traced row follows the reference's pixel-centre paths (f32 against f64).
    let traced = dto
        .configurations
        .iter()
        .find(|c| c.model == "ray-traced")
        .expect("a ray-traced row");
    assert!(traced.error.p95_deg < 1e-3, "{traced:?}");
    // The sphere fills the middle of the frame.
    assert!(dto.reference.object_pixels > 200 && dto.reference.eroded_pixels > 100);

    dto.tradeoff_png = Some("iVBORw0KGgo=".to_string());
    dto.sheet_png = Some("iVBORw0KGgo=".to_string());
    let json = serde_json::to_value(&dto).unwrap();
    // Typed: the JSON reads back into the same DTO (which refuses unknown fields).
    let back: TradeReport = serde_json::from_value(json.clone()).expect("round trip");
    assert_eq!(back, dto);
    // Every field present, with its type.
    for c in json["configurations"].as_array().unwrap() {
        assert!(c["label"].is_string() && c["model"].is_string());
        assert!(c["map_texels"].is_null() || c["map_texels"].is_u64());
        assert!(c["budget"]["kind"].is_string());
        assert!(c["time"]["median_s"].is_f64() && c["time"]["runs_s"].is_array());
        assert!(c["peak_memory_bytes"].is_null(), "no probe was given");
        assert!(c["error"]["p95_deg"].is_f64() && c["error"]["ssim"].is_f64());
        assert!(c["pareto"].is_boolean());
    }
    // The README's schema names exactly the fields the JSON has.
    let mut fields = BTreeSet::new();
    json_paths(&json, "", &mut fields);
    let documented = readme_paths();
    let missing: Vec<_> = fields.difference(&documented).collect();
    let stale: Vec<_> = documented.difference(&fields).collect();
    assert!(
        missing.is_empty() && stale.is_empty(),
        "README schema: undocumented fields {missing:?}, documented but absent {stale:?}"
    );
}

#[test]
fn two_trades_agree_on_every_error_figure() {
    let scene = mesh_scene();
    let a = trade::run(&scene, &SceneLimits::default(), &quick()).expect("trade 1");
    let b = trade::run(&scene, &SceneLimits::default(), &quick()).expect("trade 2");
    assert_eq!(a.report.rows.len(), b.report.rows.len());
    // A glass mesh: the budgets ≤4, ≤16 and the default under two models (one lens per
    // solid is the scene's own row).
    assert_eq!(a.report.rows.len(), 7 + 3 * 4 + 2 * 3);
    for (x, y) in a.report.rows.iter().zip(&b.report.rows) {
        assert_eq!(x.label, y.label);
        assert_eq!(x.error, y.error, "{}", x.label);
        assert_eq!(x.lenses, y.lenses, "{}", x.label);
    }
    // The images and the error maps, bit for bit (NaN outside the object).
    assert_eq!(a.images.reference, b.images.reference);
    assert_eq!(a.images.rows, b.images.rows);
    let bits = |t: &trade::Trade| -> Vec<Vec<u32>> {
        t.images
            .errors
            .iter()
            .map(|e| e.iter().map(|v| v.to_bits()).collect())
            .collect()
    };
    assert!(bits(&a) == bits(&b), "the error maps differ");
    assert_eq!(
        a.report.reference.object_pixels,
        b.report.reference.object_pixels
    );
    // The budgets split the lens: more lenses under ≤16 domains than one.
    let lenses = |label: &str| {
        a.report
            .rows
            .iter()
            .find(|r| r.label == label)
            .map(|r| r.lenses)
            .unwrap_or_else(|| panic!("no row {label}"))
    };
    assert_eq!(lenses("paraxial-lens"), 1);
    assert!(lenses("paraxial-lens, ≤16 domains") > 1);
}

#[test]
fn bad_options_are_errors() {
    let scene = sphere_scene();
    for options in [
        TradeOptions { runs: 0, ..quick() },
        TradeOptions {
            reference_spp: 0,
            ..quick()
        },
    ] {
        let Err(e) = trade::run(&scene, &SceneLimits::default(), &options) else {
            panic!(
                "accepted {} runs, {} spp",
                options.runs, options.reference_spp
            );
        };
        assert!(matches!(e, lensfit::Error::InvalidParameter { .. }), "{e}");
    }
    // A scene in which no glass is seen (the ball is behind the camera) has nothing to
    // trade.
    let json = br#"{ "camera": {"position": [0,0,5], "look_at": [0,0,0], "up": [0,1,0],
                     "fov_y_deg": 30, "width": 16, "height": 16},
      "objects": [ {"shape": {"sphere": {"center": [0,0,20], "radius": 1}},
                    "material": {"glass": {"ior": 1.5}}} ] }"#;
    let behind = Scene::from_json(json, &SceneLimits::default(), &RefuseFiles).unwrap();
    let Err(e) = trade::run(&behind, &SceneLimits::default(), &quick()) else {
        panic!("a trade of a scene with no glass in sight");
    };
    assert!(e.to_string().contains("glass"), "{e}");
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lensfit-trade-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn the_command_writes_the_four_files() {
    let dir = scratch("cli");
    let scene = dir.join("scene.json");
    std::fs::write(&scene, serde_json::to_vec(&mesh_scene_json()).unwrap()).unwrap();
    let out = dir.join("out");
    let run = Command::new(super::common::lensfit_bin())
        .arg("trade")
        .arg(&scene)
        .arg("-o")
        .arg(&out)
        .args(["--runs", "2", "--reference-spp", "4"])
        .output()
        .expect("lensfit runs");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    // stdout is the report, the same as report.json.
    let printed: TradeReport = serde_json::from_slice(&run.stdout).expect("JSON on stdout");
    let written: TradeReport =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(printed, written);
    assert_eq!(printed.runs, 2);
    assert!(
        printed
            .configurations
            .iter()
            .all(|c| c.time.runs_s.len() == 2)
    );
    assert!(printed.tradeoff_png.is_none() && printed.sheet_png.is_none());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for c in &printed.configurations {
        assert!(
            md.contains(&format!("| {} |", c.label)),
            "{} not in report.md",
            c.label
        );
    }
    // What `auto` chose is in the report (and only on its row) and in report.md.
    for c in &printed.configurations {
        assert_eq!(c.auto.is_some(), c.model == "auto", "{}", c.label);
    }
    let auto = printed
        .configurations
        .iter()
        .find_map(|c| c.auto.as_ref())
        .expect("an auto row");
    assert!(!auto.domains.is_empty() && auto.traced_share.is_some());
    assert!(md.contains("`auto` chose:"), "{md}");
    assert!(md.contains("  object 0 domain 0: "), "{md}");
    for (name, min) in [("tradeoff.png", (800, 600)), ("sheet.png", (520, 400))] {
        let bytes = std::fs::read(out.join(name)).unwrap();
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{name}");
        let img = image::load_from_memory(&bytes).expect("a PNG").to_rgb8();
        let (w, h) = img.dimensions();
        assert!(w >= min.0 && h >= min.1, "{name}: {w}×{h}");
        // Drawn, not blank.
        let first = *img.get_pixel(0, 0);
        assert!(img.pixels().any(|p| *p != first), "{name} is one colour");
    }
    // Peak memory comes from /proc where it can be read, and is null otherwise.
    let measured = std::fs::write("/proc/self/clear_refs", "5").is_ok();
    if measured {
        assert!(printed.memory_measured);
        assert!(
            printed
                .configurations
                .iter()
                .all(|c| c.peak_memory_bytes.is_some())
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
