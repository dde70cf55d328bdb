//! `lensfit fit` and `lensfit gen` as a user runs them: the built binary on the
//! fixtures, its JSON compared with `fixtures/NAME.expected.json`.
//!
//! An expected file names the mesh, the extra arguments, and either `expect_error` (a
//! phrase the message on stderr must contain, with a non-zero exit and nothing on
//! stdout) or `output`: a subset of the JSON the command must print. Numbers compare
//! within the file's `tolerance.abs`; strings, booleans, nulls and array lengths
//! exactly. The expected values are analytic (see `fixtures/expected.py`).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

use crate::common::{fixture, lensfit_bin};

fn run(args: &[&str]) -> Output {
    Command::new(lensfit_bin())
        .args(args)
        .output()
        .expect("the lensfit binary runs")
}

/// Collects every difference between `want` (a subset) and `got` into `errors`.
fn compare(path: &str, want: &Value, got: &Value, tol: f64, errors: &mut Vec<String>) {
    match (want, got) {
        (Value::Number(w), Value::Number(g)) => {
            let (w, g) = (
                w.as_f64().unwrap_or(f64::NAN),
                g.as_f64().unwrap_or(f64::NAN),
            );
            if (w - g).abs().is_nan() || (w - g).abs() > tol {
                errors.push(format!("{path}: want {w}, got {g} (tolerance {tol:e})"));
            }
        }
        (Value::Object(w), Value::Object(g)) => {
            for (k, wv) in w {
                match g.get(k) {
                    Some(gv) => compare(&format!("{path}.{k}"), wv, gv, tol, errors),
                    None => errors.push(format!("{path}.{k}: missing")),
                }
            }
        }
        (Value::Array(w), Value::Array(g)) => {
            if w.len() != g.len() {
                errors.push(format!("{path}: want {} entries, got {}", w.len(), g.len()));
            }
            for (i, (wv, gv)) in w.iter().zip(g).enumerate() {
                compare(&format!("{path}[{i}]"), wv, gv, tol, errors);
            }
        }
        (w, g) if w == g => {}
        (w, g) => errors.push(format!("{path}: want {w}, got {g}")),
    }
}

fn expected_files() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(fixture(""))
        .expect("fixtures/ exists")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().ends_with(".expected.json"))
        .collect();
    files.sort();
    files
}

fn check_fixture(path: &Path) -> Result<(), String> {
    let spec: Value =
        serde_json::from_str(&std::fs::read_to_string(path).map_err(|e| e.to_string())?)
            .map_err(|e| format!("{}: {e}", path.display()))?;
    let mesh = fixture(spec["mesh"].as_str().ok_or("no mesh named")?);
    let mut args = vec!["fit".to_string(), mesh.to_string_lossy().into_owned()];
    for a in spec["args"].as_array().into_iter().flatten() {
        args.push(a.as_str().ok_or("args must be strings")?.to_string());
    }
    let out = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let stderr = String::from_utf8_lossy(&out.stderr);
    if let Some(phrase) = spec["expect_error"].as_str() {
        if out.status.success() || !out.stdout.is_empty() || !stderr.contains(phrase) {
            return Err(format!(
                "{}: want a failure mentioning {phrase:?}, got {:?}, stderr {stderr:?}",
                path.display(),
                out.status
            ));
        }
        return Ok(());
    }
    if !out.status.success() {
        return Err(format!(
            "{}: exit {:?}, stderr {stderr}",
            path.display(),
            out.status
        ));
    }
    let got: Value =
        serde_json::from_slice(&out.stdout).map_err(|e| format!("{}: {e}", path.display()))?;
    let tol = spec["tolerance"]["abs"]
        .as_f64()
        .ok_or("no tolerance.abs")?;
    let mut errors = Vec::new();
    compare("", &spec["output"], &got, tol, &mut errors);
    if errors.is_empty() {
        Ok(())
    } else {
        Err(format!("{}:\n  {}", path.display(), errors.join("\n  ")))
    }
}

#[test]
fn fixtures_fit_to_their_expected_json() {
    let files = expected_files();
    // Seven lens kinds, the GLB, the reversed and re-indexed runs, and two failures.
    assert!(files.len() >= 12, "{files:?}");
    let failures: Vec<String> = files
        .iter()
        .filter_map(|f| check_fixture(f).err())
        .collect();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn the_comparison_catches_differences() {
    let want: Value = serde_json::json!({"a": [1.0, {"b": true}], "c": null, "d": 2.0});
    let ok: Value =
        serde_json::json!({"a": [1.0 + 1e-10, {"b": true}], "c": null, "d": 2.0, "e": 5});
    let bad: Value = serde_json::json!({"a": [1.1, {"b": false}], "c": 0.0});
    let mut errors = Vec::new();
    compare("", &want, &ok, 1e-9, &mut errors);
    assert!(errors.is_empty(), "{errors:?}");
    compare("", &want, &bad, 1e-9, &mut errors);
    assert_eq!(errors.len(), 4, "{errors:?}"); // a[0], a[1].b, c, missing d
}

#[test]
fn fit_output_follows_the_contract_shape() {
    let out = run(&["fit", &fixture("meniscus.obj").to_string_lossy()]);
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let lens = &v["domains"][0]["lens"];
    for key in [
        "center",
        "axis",
        "plane",
        "rotation",
        "rho1",
        "rho2",
        "thickness",
        "aperture",
        "vertex1",
        "vertex2",
        "paraxial",
        "focal_length",
    ] {
        assert!(
            !lens[key].is_null() || key == "focal_length",
            "missing {key}"
        );
    }
    // det = αδ − βγ = 1 (the paper prints αδ + βγ; DESIGN.md notes the slip).
    let p = &lens["paraxial"];
    let f = |k: &str| p[k].as_f64().unwrap();
    assert!((f("alpha") * f("delta") - f("beta") * f("gamma") - 1.0).abs() < 1e-12);
    // The plane passes through the centre with the axis as its normal.
    let c: Vec<f64> = serde_json::from_value(lens["center"].clone()).unwrap();
    let pl: Vec<f64> = serde_json::from_value(lens["plane"].clone()).unwrap();
    assert!((pl[0] * c[0] + pl[1] * c[1] + pl[2] * c[2] + pl[3]).abs() < 1e-12);
    for key in ["rms", "max", "points"] {
        assert!(!v["domains"][0]["fit"][key].is_null(), "missing fit.{key}");
    }
}

#[test]
fn fit_errors_go_to_stderr_with_a_failing_exit() {
    for (args, phrase) in [
        (vec!["fit", "/nonexistent/lens.obj"], "cannot read"),
        (vec!["fit", "Cargo.toml"], "unsupported"),
        (
            vec!["fit", "fixtures/biconvex.obj", "--incident", "0,0"],
            "x,y,z",
        ),
        (
            vec!["fit", "fixtures/biconvex.obj", "--incident", "0,0,0"],
            "incident",
        ),
    ] {
        let out = run(&args);
        let stderr = String::from_utf8_lossy(&out.stderr).to_lowercase();
        assert!(!out.status.success() && out.stdout.is_empty(), "{args:?}");
        assert!(stderr.contains(phrase), "{args:?}: {stderr}");
    }
}

fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("lensfit-{}-{name}", std::process::id()))
}

#[test]
fn gen_writes_watertight_meshes_that_fit_back() {
    for (ext, tol) in [("obj", 1e-12), ("glb", 1e-5)] {
        let path = temp_path(&format!("gen-test.{ext}"));
        let p = path.to_string_lossy().into_owned();
        let out = run(&[
            "gen",
            "lens",
            "--rho1",
            "-0.25",
            "--rho2",
            "0.5",
            "--thickness",
            "0.3",
            "--aperture",
            "1.5",
            "--rings",
            "10",
            "--segments",
            "20",
            "-o",
            &p,
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let mesh = lensfit::mesh::load_path(&path).unwrap();
        let stats = mesh.stats();
        assert!(stats.watertight && stats.oriented, "{ext}: {stats:?}");
        let fit = lensfit::fit::fit_lens(&mesh, &lensfit::fit::FitConfig::default()).unwrap();
        assert!(
            (fit.lens.rho1 + 0.25).abs() < tol && (fit.lens.rho2 - 0.5).abs() < tol,
            "{ext}"
        );
        assert!((fit.lens.thickness - 0.3).abs() < tol && (fit.lens.aperture - 1.5).abs() < tol);
        std::fs::remove_file(&path).ok();
    }
    let path = temp_path("sphere.obj");
    let out = run(&[
        "gen",
        "sphere",
        "--radius",
        "2",
        "-o",
        &path.to_string_lossy(),
    ]);
    assert!(out.status.success());
    let m = lensfit::mesh::load_path(&path).unwrap();
    assert!(m.positions().iter().all(|q| (q.norm() - 2.0).abs() < 1e-14));
    std::fs::remove_file(&path).ok();
}

#[test]
fn gen_rejects_impossible_lenses() {
    let p = temp_path("bad.obj").to_string_lossy().into_owned();
    for (args, phrase) in [
        (
            vec![
                "gen",
                "lens",
                "--rho1",
                "0.5",
                "--rho2",
                "-0.5",
                "--thickness",
                "0.1",
                "--aperture",
                "1",
                "-o",
                &p,
            ],
            "caps cross",
        ),
        (
            vec![
                "gen",
                "lens",
                "--rho1",
                "2",
                "--rho2",
                "0",
                "--thickness",
                "1",
                "--aperture",
                "1",
                "-o",
                &p,
            ],
            "cannot reach",
        ),
        (
            vec!["gen", "sphere", "--radius", "1", "-o", "out.stl"],
            ".obj or .glb",
        ),
    ] {
        let out = run(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && stderr.contains(phrase),
            "{args:?}: {stderr}"
        );
    }
    assert!(!Path::new(&p).exists());
}
