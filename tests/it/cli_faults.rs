//! The command line under hostile surroundings: outputs that cannot be written, inputs
//! that are not regular files, links that lead elsewhere. Each ends in a typed error
//! (a message and the documented exit status) or a quiet exit, never a panic, a signal
//! or a hang.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{fixture, lensfit_bin};

/// A fresh scratch folder for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lensfit-faults-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs the binary with a time limit; `(exit code, stderr)`. A hang fails the test.
fn run_bounded(args: &[&str], stdout: Stdio) -> (Option<i32>, String) {
    let mut child = Command::new(lensfit_bin())
        .args(args)
        .stdin(Stdio::null())
        .stdout(stdout)
        .stderr(Stdio::piped())
        .spawn()
        .expect("the lensfit binary runs");
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut err = String::new();
            child
                .stderr
                .take()
                .unwrap()
                .read_to_string(&mut err)
                .unwrap();
            return (status.code(), err);
        }
        if Instant::now() > deadline {
            child.kill().unwrap();
            panic!("lensfit {args:?} did not finish within 20 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Renders, from `dir`, an 8 × 8 scene of the one mesh at the relative `path`;
/// `(exit code, stderr)`.
fn render_mesh_scene(dir: &Path, path: &str) -> (Option<i32>, String) {
    let scene = dir.join("scene.json");
    let json = format!(
        r#"{{"camera": {{"position": [0, 0, 5], "look_at": [0, 0, 0], "fov_y_deg": 30,
            "width": 8, "height": 8}},
            "objects": [{{"shape": {{"mesh": {{"path": "{path}"}}}}}}]}}"#
    );
    std::fs::write(&scene, json).unwrap();
    let out = dir.join("out.png");
    run_bounded(
        &[
            "render",
            &scene.to_string_lossy(),
            "-o",
            &out.to_string_lossy(),
        ],
        Stdio::null(),
    )
}

#[test]
fn a_full_disk_on_stdout_is_an_error_not_a_panic() {
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .expect("/dev/full exists on Linux");
    let obj = fixture("biconvex.obj");
    let (code, err) = run_bounded(&["fit", &obj.to_string_lossy()], Stdio::from(full));
    assert_eq!(code, Some(74), "{err}");
    assert!(err.contains("cannot write to stdout"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn a_closed_pipe_on_stdout_ends_quietly() {
    let mut child = Command::new(lensfit_bin())
        .args(["fit", &fixture("biconvex.obj").to_string_lossy()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take()); // the reader goes away before anything is written
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn fifos_and_devices_are_refused_without_blocking() {
    let dir = scratch("fifo");
    let fifo = dir.join("mesh.obj");
    let made = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success());
    for path in [fifo.as_path(), Path::new("/dev/zero")] {
        let (code, err) = run_bounded(&["fit", &path.to_string_lossy()], Stdio::null());
        assert_eq!(code, Some(65), "{err}");
        assert!(err.contains("not a regular file"), "{err}");
    }
    let (code, err) = render_mesh_scene(&dir, "mesh.obj");
    assert_eq!(code, Some(65), "{err}");
    assert!(err.contains("not a regular file"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// A `.gltf` whose one buffer is the file `uri` next to it, declaring `len` bytes.
fn gltf_with_buffer(uri: &str, len: usize) -> String {
    format!(
        r#"{{"asset": {{"version": "2.0"}},
            "buffers": [{{"uri": "{uri}", "byteLength": {len}}}],
            "bufferViews": [{{"buffer": 0, "byteOffset": 0, "byteLength": 36}}],
            "accessors": [{{"bufferView": 0, "componentType": 5126, "count": 3,
                            "type": "VEC3", "min": [0,0,0], "max": [1,1,0]}}],
            "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}}}]}}]}}"#
    )
}

fn triangle_bytes() -> Vec<u8> {
    [0f32, 0., 0., 1., 0., 0., 0., 1., 0.]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect()
}

#[test]
fn gltf_buffers_stop_at_their_byte_length_and_stay_in_their_folder() {
    let dir = scratch("gltf");
    let model = dir.join("model");
    std::fs::create_dir_all(&model).unwrap();
    // A buffer file longer than declared: read up to byteLength, the rest ignored.
    let mut long = triangle_bytes();
    long.extend_from_slice(&[0xAB; 1000]);
    std::fs::write(model.join("tri.bin"), &long).unwrap();
    std::fs::write(model.join("ok.gltf"), gltf_with_buffer("tri.bin", 36)).unwrap();
    let (code, err) = run_bounded(
        &["fit", &model.join("ok.gltf").to_string_lossy()],
        Stdio::null(),
    );
    // One triangle is read, and one flat triangle cannot be fitted: the fit's own error.
    assert_eq!(code, Some(66), "{err}");
    // A buffer linked to /dev/zero is refused, not read without end.
    std::os::unix::fs::symlink("/dev/zero", model.join("zero.bin")).unwrap();
    std::fs::write(model.join("zero.gltf"), gltf_with_buffer("zero.bin", 36)).unwrap();
    let (code, err) = run_bounded(
        &["fit", &model.join("zero.gltf").to_string_lossy()],
        Stdio::null(),
    );
    assert_eq!(code, Some(66), "{err}");
    assert!(err.contains("outside the glTF file's folder"), "{err}");
    // A link inside the folder to a file outside it is refused too.
    std::fs::write(dir.join("secret.bin"), triangle_bytes()).unwrap();
    std::os::unix::fs::symlink(dir.join("secret.bin"), model.join("escape.bin")).unwrap();
    std::fs::write(
        model.join("escape.gltf"),
        gltf_with_buffer("escape.bin", 36),
    )
    .unwrap();
    let (code, err) = run_bounded(
        &["fit", &model.join("escape.gltf").to_string_lossy()],
        Stdio::null(),
    );
    assert_eq!(code, Some(66), "{err}");
    assert!(err.contains("outside the glTF file's folder"), "{err}");
    // A buffer shorter than it declares is a parse error naming both lengths.
    std::fs::write(model.join("short.gltf"), gltf_with_buffer("tri.bin", 5000)).unwrap();
    let (code, err) = run_bounded(
        &["fit", &model.join("short.gltf").to_string_lossy()],
        Stdio::null(),
    );
    assert_eq!(code, Some(65), "{err}");
    assert!(err.contains("fewer than the 5000 declared"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The OBJ is read into a buffer of its own, so a writer that truncates the file while
/// it is parsed changes the bytes seen, never kills the process (it used to be mapped).
#[test]
fn truncating_the_mesh_while_it_is_read_is_not_fatal() {
    let dir = scratch("truncate");
    let path = dir.join("big.obj");
    let mesh = lensfit::mesh::r#gen::sphere(1.0, 300, 600).unwrap();
    let text = lensfit::mesh::write_obj(&mesh);
    for round in 0..3 {
        std::fs::write(&path, &text).unwrap();
        let child = Command::new(lensfit_bin())
            .args(["fit", &path.to_string_lossy()])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(5 * round));
        std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .unwrap()
            .set_len(10)
            .unwrap();
        let out = child.wait_with_output().unwrap();
        // Exit 0 (read before the cut) or a typed error: never a signal (no exit code).
        assert!(
            out.status.code().is_some(),
            "killed by a signal: {:?} {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// An error's cause is said once: lensfit's errors end with their cause's message,
/// which the chain of causes used to repeat (`… (os error 2): … (os error 2)`).
#[test]
fn an_error_names_its_cause_once() {
    let dir = scratch("cause-once");
    let missing = dir.join("missing.obj");
    let (code, err) = run_bounded(&["fit", &missing.to_string_lossy()], Stdio::null());
    assert_eq!(code, Some(74), "{err}");
    assert_eq!(err.matches("os error 2").count(), 1, "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    std::fs::write(dir.join("notes.txt"), [0xffu8, 0, 1, 2]).unwrap();
    let (code, err) = render_mesh_scene(&dir, "notes.txt");
    assert_eq!(code, Some(65), "{err}");
    assert!(err.contains("objects[0].shape.mesh.path"), "{err}");
    assert_eq!(err.matches("unsupported format").count(), 1, "{err}");
}

/// Each command's limits: over one, the command exits 67 and names the flag that raises
/// it; with the flag raised (or, for a small case, lowered below it) the same input
/// passes the check.
#[test]
fn a_limit_names_the_flag_that_raises_it() {
    let dir = scratch("limit-flags");
    let obj = dir.join("lens.obj");
    let obj_arg = obj.to_string_lossy().into_owned();
    // `gen`: a thick, narrow lens tessellates into millions of rim triangles, past the
    // default 2²²; a small budget refuses a small lens the same way.
    let thick = [
        "gen",
        "lens",
        "--rho1",
        "0.5",
        "--rho2",
        "-0.5",
        "--thickness",
        "1000",
        "--aperture",
        "0.01",
        "-o",
        &obj_arg,
    ];
    let (code, err) = run_bounded(&thick, Stdio::null());
    assert_eq!(code, Some(67), "{err}");
    assert!(
        err.contains("the limit is 4194304 (raise it with --max-triangles)"),
        "{err}"
    );
    let small = [
        "gen",
        "sphere",
        "--radius",
        "1",
        "--rings",
        "4",
        "--segments",
        "8",
    ];
    let out = ["-o", &obj_arg];
    let args = |extra: &[&'static str]| -> Vec<String> {
        small
            .iter()
            .chain(extra)
            .chain(&out)
            .map(|s| s.to_string())
            .collect()
    };
    let run = |a: Vec<String>| {
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        run_bounded(&a, Stdio::null())
    };
    let (code, err) = run(args(&["--max-triangles", "10"]));
    assert_eq!(code, Some(67), "{err}");
    assert!(err.contains("(raise it with --max-triangles)"), "{err}");
    let (code, err) = run(args(&[]));
    assert_eq!(code, Some(0), "{err}");

    // `fit`: the mesh file's size.
    let (code, err) = run_bounded(&["fit", &obj_arg, "--max-file-bytes", "100"], Stdio::null());
    assert_eq!(code, Some(67), "{err}");
    assert!(err.contains("file bytes"), "{err}");
    assert!(err.contains("(raise it with --max-file-bytes)"), "{err}");
    let (code, err) = run_bounded(&["fit", &obj_arg], Stdio::null());
    assert_eq!(code, Some(0), "{err}");

    // `render`: the scene's pixels, objects, triangles and environment texels.
    let png = dir.join("out.png");
    let png_arg = png.to_string_lossy().into_owned();
    let render_at = |size: &str, extra: &[&str]| {
        let mut a = vec!["render", "-o", &png_arg, "--demo-size", size];
        a.extend_from_slice(extra);
        run_bounded(&a, Stdio::null())
    };
    let render = |extra: &[&str]| render_at("32x20", extra);
    for (flag, value) in [
        ("--max-pixels", "100"),
        ("--max-samples", "100"),
        ("--max-objects", "1"),
        ("--max-triangles", "100"),
        ("--max-env-texels", "1000"),
    ] {
        let (code, err) = render(&[flag, value]);
        assert_eq!(code, Some(67), "{flag}: {err}");
        assert!(
            err.contains(&format!("(raise it with {flag})")),
            "{flag}: {err}"
        );
        assert_eq!(err.lines().count(), 1, "{flag}: {err}");
    }
    let (code, err) = render_at("9000x9000", &[]);
    assert_eq!(code, Some(67), "{err}");
    assert!(err.contains("(raise it with --max-pixels)"), "{err}");
    let (code, err) = render(&[]);
    assert_eq!(code, Some(0), "{err}");
    assert!(png.is_file());
}
