//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use lensfit::render::scene::Scene;
use lensfit::render::score::{Mask, psnr, unit_rgb8};
use lensfit::render::{Frame, RenderOptions};

/// The shared reference folder (`../shared` beside the repository, or `$LENSFIT_SHARED`).
///
/// Returns `None` (and the caller skips) on a developer machine without it; under
/// `CI=true` a missing folder fails the test loudly instead of skipping.
pub fn shared() -> Option<PathBuf> {
    let dir = std::env::var_os("LENSFIT_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    if dir.join("DESIGN.md").is_file() {
        return Some(dir);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true" || v == "1") {
        panic!(
            "the shared reference folder is missing at {} (CI=true: refusing to skip)",
            dir.display()
        );
    }
    eprintln!("skipping: no shared reference folder at {}", dir.display());
    None
}

/// The path of a file in the shared folder, or `None` to skip (see [`shared`]).
pub fn shared_file(rel: &str) -> Option<PathBuf> {
    shared().map(|d| d.join(rel))
}

/// Every mesh file lensfit reads (by its extension) under `dir`, recursively, sorted.
pub fn mesh_files_under(dir: &std::path::Path) -> Vec<PathBuf> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    let mut out = Vec::new();
    for p in entries {
        if p.is_dir() {
            out.extend(mesh_files_under(&p));
        } else if p
            .extension()
            .and_then(|e| e.to_str())
            .and_then(lensfit::mesh::Format::from_extension)
            .is_some()
        {
            out.push(p);
        }
    }
    out
}

/// Path of a file under the repository's `fixtures/`.
pub fn fixture(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(rel)
}

/// The built `lensfit` binary.
pub fn lensfit_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_lensfit"))
}

/// PSNR in dB between two frames' sRGB 8-bit encodings over every pixel.
pub fn frame_psnr(reference: &Frame, got: &Frame) -> f64 {
    let a = unit_rgb8(&reference.srgb8()).unwrap();
    let b = unit_rgb8(&got.srgb8()).unwrap();
    let mask = Mask::new(
        reference.width as usize,
        reference.height as usize,
        vec![true; a.len()],
    )
    .unwrap();
    psnr(&a, &b, &mask).unwrap().db
}

/// A scene rendered directly and `--via-reflection` (Sec. 6), with default options
/// otherwise.
pub fn direct_and_via_reflection(scene: &Scene) -> (Frame, Frame) {
    let render = |via_reflection| {
        lensfit::render::render(
            scene,
            &RenderOptions {
                via_reflection,
                ..RenderOptions::default()
            },
        )
        .unwrap_or_else(|e| panic!("{e}"))
    };
    (render(false), render(true))
}

/// A C-ordered array read from an `.npy` file.
pub struct Npy<T> {
    /// The array's shape, outermost axis first.
    pub shape: Vec<usize>,
    /// The elements in C (row-major) order.
    pub data: Vec<T>,
}

/// Parses `.npy` bytes of element type `T` (C order only), through `npyz`.
pub fn parse_npy<T: npyz::Deserialize>(bytes: &[u8]) -> std::io::Result<Npy<T>> {
    let file = npyz::NpyFile::new(bytes)?;
    if file.order() != npyz::Order::C {
        return Err(std::io::Error::other("Fortran-ordered .npy"));
    }
    let shape = file
        .shape()
        .iter()
        .map(|&d| usize::try_from(d).map_err(std::io::Error::other))
        .collect::<std::io::Result<_>>()?;
    Ok(Npy {
        shape,
        data: file.into_vec()?,
    })
}

/// A reference's exit directions (`H × W × 3` float32 `.npy`), one `f64` triple a pixel in
/// row-major order.
pub fn read_directions(path: &Path) -> Vec<[f64; 3]> {
    read_npy::<f32>(path)
        .data
        .chunks_exact(3)
        .map(|c| [0, 1, 2].map(|k| f64::from(c[k])))
        .collect()
}

/// The `.npy` file at `path`, read through [`parse_npy`]; panics naming the file.
pub fn read_npy<T: npyz::Deserialize>(path: &Path) -> Npy<T> {
    std::fs::read(path)
        .and_then(|bytes| parse_npy(&bytes))
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}
