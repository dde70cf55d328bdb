//! The browser side of lensfit, through the Node scripts in `tests/web/`: the glTF that
//! `lensfit fit --write-gltf` writes, checked by the Khronos glTF-Validator and rendered by
//! three.js in headless Chromium, and the page `lensfit serve` serves at `/`, driven as a
//! person would use it.
//!
//! They need Node, `tests/web/node_modules` (`npm ci` there) and Chromium
//! (`/usr/bin/chromium` or `$LENSFIT_CHROMIUM`); `.ci/run` installs them. Without them a
//! test prints why and skips, except under `CI=true`, where it fails naming what is missing.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use serde_json::Value;

use crate::common::{fixture, lensfit_bin, shared};

/// Where the Node scripts and their `node_modules` live.
fn web_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/web")
}

/// The Node packages `tests/web/package.json` pins, each checked for under `node_modules`.
const PACKAGES: [&str; 3] = ["gltf-validator", "three", "playwright-core"];

/// The web tools, found: `node`, and Chromium for the tests that open a browser.
struct Tools {
    node: PathBuf,
}

/// Finds the web tools (`browser`: Chromium too). Missing ones skip the test with a
/// message on stderr (`None`), or under `CI=true` fail it naming what is missing.
fn tools(browser: bool) -> Option<Tools> {
    let mut missing = Vec::new();
    let node = std::env::var_os("PATH")
        .into_iter()
        .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .map(|d| d.join("node"))
        .find(|p| p.is_file());
    if node.is_none() {
        missing.push("node on PATH (Debian: apt-get install nodejs npm)".to_string());
    }
    let modules = web_dir().join("node_modules");
    for pkg in PACKAGES {
        if !modules.join(pkg).join("package.json").is_file() {
            missing.push(format!(
                "{} (npm ci in tests/web)",
                modules.join(pkg).display()
            ));
        }
    }
    if browser {
        let chromium = chromium();
        if !chromium.is_file() {
            missing.push(format!(
                "Chromium at {} (apt-get install chromium, or set LENSFIT_CHROMIUM)",
                chromium.display()
            ));
        }
    }
    if missing.is_empty() {
        return node.map(|node| Tools { node });
    }
    let what = missing.join("; ");
    if std::env::var("CI").is_ok_and(|v| v == "true" || v == "1") {
        panic!(
            "the web tests need: {what}. .ci/run installs them (Debian's chromium when \
             /usr/bin/chromium is missing, then npm ci in tests/web); CI=true: refusing to skip"
        );
    }
    eprintln!("skipping: the web tests need: {what}");
    None
}

fn chromium() -> PathBuf {
    std::env::var_os("LENSFIT_CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"))
}

impl Tools {
    /// Runs `node tests/web/SCRIPT ARGS…`; panics with its stderr unless it succeeds, and
    /// returns its stdout's JSON lines.
    fn run(&self, script: &str, args: &[&Path]) -> Vec<Value> {
        let out = Command::new(&self.node)
            .arg(web_dir().join(script))
            .args(args)
            .env(
                "LENSFIT_CHROMIUM",
                std::env::var_os("LENSFIT_CHROMIUM").unwrap_or_else(|| chromium().into()),
            )
            .output()
            .expect("node runs");
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success(),
            "node {script} {args:?}: {}\n{stderr}{stdout}",
            out.status
        );
        stdout
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| {
                serde_json::from_str(l)
                    .unwrap_or_else(|e| panic!("node {script}: not a JSON line ({e}): {l}"))
            })
            .collect()
    }
}

/// A fresh empty folder for one test's files (removed first if a failed run left it).
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lensfit-web-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a scratch folder");
    dir
}

/// `lensfit fit INPUT --write-gltf OUTPUT ARGS…`; panics unless it succeeds, and returns
/// the fit JSON it prints.
fn write_gltf(input: &Path, output: &Path, args: &[&str]) -> Value {
    let out = Command::new(lensfit_bin())
        .arg("fit")
        .arg(input)
        .arg("--write-gltf")
        .arg(output)
        .args(args)
        .output()
        .expect("lensfit runs");
    assert!(
        out.status.success(),
        "lensfit fit {} --write-gltf {} {args:?}: {}\n{}",
        input.display(),
        output.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(output.is_file(), "{} was not written", output.display());
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("the fit JSON: {e}"))
}

/// The glTF samples in the shared folder (every one has transmissive materials), or none
/// (and a note) without it.
fn shared_samples() -> Vec<PathBuf> {
    let Some(dir) = shared() else {
        return Vec::new();
    };
    let gltf = dir.join("meshes/gltf");
    let samples = [
        "AttenuationTest/AttenuationTest.glb",
        "GlassVaseFlowers/GlassVaseFlowers.glb",
        "TransmissionRoughnessTest/TransmissionRoughnessTest.glb",
        "TransmissionTest/glTF/TransmissionTest.gltf",
    ]
    .map(|s| gltf.join(s));
    for s in &samples {
        assert!(s.is_file(), "the shared sample {} is missing", s.display());
    }
    samples.to_vec()
}

/// Severity → code → count, from one line of `validate.mjs`.
fn codes<'a>(report: &'a Value, severity: &str) -> &'a serde_json::Map<String, Value> {
    report["codes"][severity]
        .as_object()
        .unwrap_or_else(|| panic!("no codes.{severity} in {report}"))
}

#[test]
fn written_gltf_validates() {
    let Some(tools) = tools(false) else { return };
    let dir = scratch("validate");
    // (input, output name, extra flags): a GLB out of each, a .gltf out of two, and
    // `--ior` where the file has no KHR_materials_ior (lensfit adds it).
    // fixtures/biconvex.glb has no transmissive material (lensfit refuses to write it):
    // the same file with its material made transmissive.
    let biconvex = dir.join("biconvex.transmissive.glb");
    std::fs::write(
        &biconvex,
        glb_transmissive(&std::fs::read(fixture("biconvex.glb")).unwrap()),
    )
    .unwrap();
    let mut cases: Vec<(PathBuf, &str, Vec<&str>)> = vec![
        (biconvex.clone(), "glb", vec![]),
        (biconvex, "gltf", vec![]),
        (fixture("biconvex.obj"), "glb", vec!["--ior", "1.5"]),
        (fixture("meniscus.obj"), "glb", vec!["--tolerance", "0.01"]),
    ];
    for sample in shared_samples() {
        let gltf = sample.extension().is_some_and(|e| e == "gltf");
        cases.push((sample.clone(), "glb", vec![]));
        if gltf {
            cases.push((sample, "gltf", vec!["--ior", "1.45"]));
        }
    }
    let mut errors = Vec::new();
    for (i, (input, ext, args)) in cases.iter().enumerate() {
        let stem = input.file_stem().unwrap().to_string_lossy();
        let output = dir.join(format!("{i}-{stem}.lensfit.{ext}"));
        write_gltf(input, &output, args);
        let obj = input.extension().is_some_and(|e| e == "obj");
        let files: Vec<&Path> = if obj {
            vec![&output]
        } else {
            vec![input, &output]
        };
        let reports = tools.run("validate.mjs", &files);
        let out = reports.last().expect("a report for the output");
        eprintln!(
            "{} {args:?}: input {}, output {}",
            input.display(),
            reports
                .first()
                .filter(|_| !obj)
                .map_or("-".into(), |r| r["codes"].to_string()),
            out["codes"]
        );
        if out["errors"] != 0 {
            errors.push(format!(
                "{}: {} errors: {}",
                output.display(),
                out["errors"],
                out["codes"]["errors"]
            ));
        }
        let allowed = if obj {
            serde_json::Map::new()
        } else {
            codes(&reports[0], "warnings").clone()
        };
        for code in codes(out, "warnings").keys() {
            if !allowed.contains_key(code) {
                errors.push(format!(
                    "{}: warning {code} that {} did not have",
                    output.display(),
                    if obj { "an OBJ input" } else { "the input" }
                ));
            }
        }
    }
    assert!(errors.is_empty(), "{}", errors.join("\n"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `glb` with its JSON chunk passed through `edit` (the BIN chunk kept as it is).
fn edit_glb(glb: &[u8], edit: impl FnOnce(&mut Value)) -> Vec<u8> {
    let word = |at: usize| u32::from_le_bytes(glb[at..at + 4].try_into().unwrap()) as usize;
    assert_eq!(&glb[..4], b"glTF", "not a GLB");
    let json_len = word(12);
    assert_eq!(word(16), 0x4E4F_534A, "the first chunk is JSON");
    let mut json: Value = serde_json::from_slice(&glb[20..20 + json_len]).expect("GLB JSON");
    edit(&mut json);
    let rest = &glb[20 + json_len..];
    let mut chunk = serde_json::to_vec(&json).unwrap();
    while chunk.len() % 4 != 0 {
        chunk.push(b' ');
    }
    let total = 12 + 8 + chunk.len() + rest.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&u32::try_from(total).unwrap().to_le_bytes());
    out.extend_from_slice(&u32::try_from(chunk.len()).unwrap().to_le_bytes());
    out.extend_from_slice(&0x4E4F_534Au32.to_le_bytes());
    out.extend_from_slice(&chunk);
    out.extend_from_slice(rest);
    out
}

/// `glb` with every `KHR_materials_volume.thicknessFactor` set to `thickness`.
fn glb_with_thickness(glb: &[u8], thickness: f64) -> Vec<u8> {
    edit_glb(glb, |json| {
        let mut edited = 0;
        for m in json["materials"].as_array_mut().expect("materials") {
            if let Some(volume) = m.pointer_mut("/extensions/KHR_materials_volume") {
                volume["thicknessFactor"] = thickness.into();
                edited += 1;
            }
        }
        assert!(edited > 0, "no material has KHR_materials_volume");
    })
}

/// `glb` with every material made transmissive (`KHR_materials_transmission`, factor 1).
fn glb_transmissive(glb: &[u8]) -> Vec<u8> {
    edit_glb(glb, |json| {
        for m in json["materials"].as_array_mut().expect("materials") {
            let m = m.as_object_mut().expect("a material object");
            let ext = m
                .entry("extensions")
                .or_insert_with(|| serde_json::json!({}));
            ext["KHR_materials_transmission"] = serde_json::json!({"transmissionFactor": 1.0});
        }
        let used = json
            .as_object_mut()
            .unwrap()
            .entry("extensionsUsed")
            .or_insert_with(|| serde_json::json!([]));
        used.as_array_mut()
            .unwrap()
            .push("KHR_materials_transmission".into());
    })
}

/// Share of the transmissive meshes' pixels that must change when the thickness goes from
/// none to the fitted one.
const MIN_CHANGED: f64 = 0.2;
/// Largest difference allowed outside those meshes (grown by 3 pixels), in levels of 255:
/// SwiftShader renders the same scene the same, so anything there is a leak.
const MAX_OUTSIDE: f64 = 2.0;

#[test]
fn three_renders_the_written_thickness() {
    let Some(tools) = tools(true) else { return };
    let dir = scratch("three");
    // (name, before, after): a sample with transmission but no volume (thin-walled in
    // three.js) against lensfit's GLB of it; the biconvex fixture's GLB from the OBJ with
    // its thickness zeroed against the GLB as written.
    let mut pairs = Vec::new();
    let obj_glb = dir.join("biconvex.lensfit.glb");
    write_gltf(&fixture("biconvex.obj"), &obj_glb, &[]);
    let zeroed = dir.join("biconvex.zero.glb");
    std::fs::write(
        &zeroed,
        glb_with_thickness(&std::fs::read(&obj_glb).unwrap(), 0.0),
    )
    .unwrap();
    pairs.push(("biconvex", zeroed, obj_glb));
    if let Some(sample) = shared_samples()
        .into_iter()
        .find(|s| s.ends_with("TransmissionTest.gltf"))
    {
        let after = dir.join("TransmissionTest.lensfit.glb");
        write_gltf(&sample, &after, &[]);
        pairs.push(("TransmissionTest", sample, after));
    }
    let mut errors = Vec::new();
    for (name, before, after) in &pairs {
        let out = dir.join(name);
        let stats = tools.run(
            "three_shot.mjs",
            &[
                Path::new("--before"),
                before,
                Path::new("--after"),
                after,
                Path::new("--out"),
                &out,
            ],
        );
        let s = &stats[0];
        eprintln!("{name}: {s}");
        let num = |k: &str| s[k].as_f64().unwrap_or_else(|| panic!("no {k} in {s}"));
        assert!(num("mask_pixels") > 500.0, "{name}: the mask is tiny: {s}");
        if num("changed_fraction") < MIN_CHANGED {
            errors.push(format!(
                "{name}: {:.3} of the transmissive pixels changed (want ≥ {MIN_CHANGED}): \
                 does three.js see the thickness? {s}",
                num("changed_fraction")
            ));
        }
        if num("outside_max") > MAX_OUTSIDE {
            errors.push(format!(
                "{name}: outside the transmissive meshes the renders differ by up to {} \
                 levels (allowed {MAX_OUTSIDE}): {s}",
                num("outside_max")
            ));
        }
        for png in ["before", "after", "mask", "diff"] {
            assert!(
                out.join(format!("{png}.png")).is_file(),
                "{name}: no {png}.png"
            );
        }
    }
    assert!(errors.is_empty(), "{}", errors.join("\n"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `lensfit serve` on an ephemeral loopback port, stopped (SIGTERM, then kill) on drop.
struct Server {
    child: Child,
    url: String,
}

impl Server {
    fn start() -> Server {
        let mut child = Command::new(lensfit_bin())
            .args(["serve", "--addr", "127.0.0.1:0"])
            .stderr(Stdio::piped())
            .stdout(Stdio::null())
            .spawn()
            .expect("lensfit serve starts");
        let mut lines = BufReader::new(child.stderr.take().expect("stderr")).lines();
        let first = lines.next().expect("a line").expect("text");
        let url = first
            .strip_prefix("lensfit listening on ")
            .unwrap_or_else(|| panic!("unexpected first line {first:?}"))
            .to_string();
        // Keep reading the log so the server never blocks on a full pipe.
        std::thread::spawn(move || lines.map_while(Result::ok).for_each(drop));
        Server { child, url }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        for _ in 0..200 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(25));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn web_page_fits_a_dropped_mesh() {
    let Some(tools) = tools(true) else { return };
    let server = Server::start();
    // (mesh, how many domains the API must fit): the biconvex lens is one; the shared
    // sample's separate blocks and planes are many (and some outside the budget).
    let mut meshes = vec![(fixture("biconvex.obj"), Some(1))];
    if let Some(dir) = shared() {
        meshes.push((
            dir.join("meshes/gltf/AttenuationTest/AttenuationTest.glb"),
            None,
        ));
    }
    for (mesh, domains) in meshes {
        let stem = mesh.file_stem().unwrap().to_string_lossy().into_owned();
        let shot = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("web_page-{stem}.png"));
        let _ = std::fs::remove_file(&shot);
        let report = tools.run(
            "page_test.mjs",
            &[
                Path::new("--url"),
                Path::new(&server.url),
                Path::new("--fixture"),
                &mesh,
                Path::new("--shot"),
                &shot,
            ],
        );
        let report = &report[0];
        eprintln!("{stem}: {report}");
        let got = report["domains"].as_u64().expect("a domain count");
        match domains {
            Some(n) => assert_eq!(got, n, "{stem}: {report}"),
            None => assert!(got > 1, "{stem}: one domain only: {report}"),
        }
        let png = std::fs::read(&shot).expect("the screenshot was written");
        assert_eq!(&png[1..4], b"PNG", "{} is not a PNG", shot.display());
    }
}
