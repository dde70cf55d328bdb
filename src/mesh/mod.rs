//! Triangle meshes: the validated [`Mesh`] every later stage takes, the loaders, and
//! the mesh utilities later stages need.
//!
//! Owns: parsing OBJ ([`obj`]), glTF 2.0 and GLB ([`gltf`]) and PLY ([`ply`]) into
//! `f64` positions and `u32` triangles; validation (non-finite coordinates,
//! out-of-range indices, empty meshes and meshes without triangles are typed errors;
//! zero-area triangles are counted and dropped); statistics ([`stats`]); shading
//! normals for the renderer ([`normals`]); topology (welding by position, connected
//! components, face adjacency: [`topology`]); rigid motions, scaling and merging
//! ([`Mesh::transformed`], [`Mesh::merge`]); writing OBJ ([`write_obj`]) and GLB
//! ([`write::write_glb`]); analytic lens and sphere meshes (`gen.rs`,
//! named `r#gen` in paths because `gen` is reserved in Rust 2024).
//!
//! Loaders take bytes and never touch the file system; [`load_path`] is the only
//! place that reads files (the mesh file itself and, for `.gltf`, its side-car
//! buffers). Every loader checks [`LoadLimits`] from the counts a file declares
//! before it allocates for them.
//!
//! Contact points: [`crate::fit`] reads [`Mesh::positions`] and [`Mesh::triangles`];
//! the renderer reads [`normals::shading_normals`]; the lens-domain decomposition
//! reads [`topology::adjacency`] and [`topology::components`]; the HTTP layer calls
//! [`Format::detect`] and [`load_bytes_with`] with its [`LoadLimits`].

pub mod bvh;
pub mod r#gen;
pub mod gltf;
pub mod normals;
pub mod obj;
mod ops;
pub mod ply;
pub mod stats;
pub mod topology;
pub mod write;

pub use normals::{NormalMode, NormalOptions, NormalWeighting, shading_normals};
pub use obj::write_obj;
pub use stats::MeshStats;
pub use topology::{
    Adjacency, adjacency, components, triangle_areas, triangle_normals, weld_by_position,
};

use std::path::Path;

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::math::Vec3;

/// Below this many items validation runs on one thread (splitting costs more than it saves).
pub(crate) const PAR_MIN_LEN: usize = 16 * 1024;

/// A validated triangle mesh: finite `f64` positions, in-range `u32` triangles,
/// no zero-area triangles.
///
/// Positions are kept as the file wrote them, including positions no triangle uses
/// (the Stanford bunny's OBJ has 1,113 of those); [`Mesh::stats`] and
/// [`Mesh::bounds`] look only at the positions triangles use.
///
/// ```
/// use lensfit::mesh::Mesh;
/// use lensfit::math::Vec3;
/// let m = Mesh::new(
///     vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)],
///     vec![[0, 1, 2], [0, 0, 1]],
/// ).unwrap();
/// assert_eq!(m.triangles().len(), 1);
/// assert_eq!(m.dropped_degenerate(), 1);
/// ```
#[derive(Clone, Debug)]
pub struct Mesh {
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    /// Per-vertex unit normals from the file. At most one of `normals` and
    /// `corner_normals` is set.
    normals: Option<Vec<Vec3>>,
    /// Per-corner unit normals from the file, aligned with `triangles`.
    corner_normals: Option<Vec<[Vec3; 3]>>,
    ior: Option<f64>,
    dropped_degenerate: usize,
}

impl Mesh {
    /// Validates positions and triangles into a mesh.
    ///
    /// Errors: [`Error::EmptyMesh`] without vertices, [`Error::NonFiniteVertex`] (the
    /// first offending vertex), [`Error::IndexOutOfRange`] (the first offending
    /// triangle), [`Error::NoTriangles`] when no triangle is given or none has a
    /// non-zero area. Zero-area triangles (repeated indices, or corners collinear to
    /// the last bit) are dropped and counted in [`Mesh::dropped_degenerate`].
    /// Linear time, parallel on large meshes.
    pub fn new(positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> Result<Mesh> {
        Mesh::build(positions, triangles, None)
    }

    /// Like [`Mesh::new`], with the file's per-corner normals (`corner_normals[t][k]` is
    /// the normal at corner `k` of triangle `t`). They follow the triangles through
    /// validation. A set whose length differs from `triangles` is an
    /// [`Error::InvalidParameter`]; a set holding a non-finite or zero normal is ignored.
    pub fn with_corner_normals(
        positions: Vec<Vec3>,
        triangles: Vec<[u32; 3]>,
        corner_normals: Vec<[Vec3; 3]>,
    ) -> Result<Mesh> {
        if corner_normals.len() != triangles.len() {
            return Err(Error::invalid(
                "corner_normals",
                format!(
                    "{} corner-normal triples for {} triangles",
                    corner_normals.len(),
                    triangles.len()
                ),
            ));
        }
        Mesh::build(positions, triangles, Some(corner_normals))
    }

    fn build(
        positions: Vec<Vec3>,
        triangles: Vec<[u32; 3]>,
        corner_normals: Option<Vec<[Vec3; 3]>>,
    ) -> Result<Mesh> {
        if positions.is_empty() {
            return Err(Error::EmptyMesh);
        }
        if u32::try_from(positions.len()).is_err() {
            return Err(Error::TooLarge {
                what: "vertices",
                got: positions.len() as u64,
                limit: u64::from(u32::MAX),
            });
        }
        if let Some(index) = par_position_first(&positions, |p| !p.iter().all(|c| c.is_finite())) {
            let value = positions[index]
                .iter()
                .copied()
                .find(|c| !c.is_finite())
                .unwrap_or(f64::NAN);
            return Err(Error::NonFiniteVertex { index, value });
        }
        if triangles.is_empty() {
            return Err(Error::NoTriangles(""));
        }
        let count = positions.len();
        if let Some(triangle) =
            par_position_first(&triangles, |t| t.iter().any(|&i| i as usize >= count))
        {
            let index = triangles[triangle]
                .iter()
                .copied()
                .find(|&i| i as usize >= count)
                .unwrap_or(u32::MAX);
            return Err(Error::IndexOutOfRange {
                triangle,
                index: u64::from(index),
                count,
            });
        }
        // Counted first, so that the usual mesh, with none, builds no mask; one with some
        // is tested again below for its mask.
        let dropped: usize = triangles
            .par_chunks(PAR_MIN_LEN)
            .map(|block| {
                block
                    .iter()
                    .filter(|&&t| is_degenerate(&positions, t))
                    .count()
            })
            .sum();
        if dropped == triangles.len() {
            return Err(Error::NoTriangles(" with a non-zero area"));
        }
        let (triangles, corner_normals) = if dropped == 0 {
            (triangles, corner_normals)
        } else {
            let degenerate: Vec<bool> = triangles
                .par_iter()
                .with_min_len(PAR_MIN_LEN)
                .map(|&t| is_degenerate(&positions, t))
                .collect();
            fn keep<T>(v: Vec<T>, degenerate: &[bool]) -> Vec<T> {
                v.into_iter()
                    .zip(degenerate)
                    .filter(|(_, d)| !**d)
                    .map(|(x, _)| x)
                    .collect()
            }
            (
                keep(triangles, &degenerate),
                corner_normals.map(|c| keep(c, &degenerate)),
            )
        };
        let corner_normals = corner_normals.and_then(|c| {
            let ok = par_position_first(&c, |corners| !corners.iter().all(usable_normal)).is_none();
            ok.then(|| {
                c.into_par_iter()
                    .map(|corners| corners.map(|n| n.normalize()))
                    .collect()
            })
        });
        Ok(Mesh {
            positions,
            triangles,
            normals: None,
            corner_normals,
            ior: None,
            dropped_degenerate: dropped,
        })
    }

    /// Attaches per-vertex shading normals (one per position, as read from a file),
    /// replacing any per-corner ones. A set of the wrong length, or holding a normal
    /// that is not finite or has zero length, is ignored as a whole, since a partial
    /// set cannot be trusted.
    pub fn with_normals(mut self, normals: Vec<Vec3>) -> Mesh {
        let ok = normals.len() == self.positions.len()
            && par_position_first(&normals, |n| !usable_normal(n)).is_none();
        if ok {
            self.normals = Some(normals.into_par_iter().map(|n| n.normalize()).collect());
            self.corner_normals = None;
        }
        self
    }

    /// Sets the default index of refraction read from the file's material
    /// (values that are not finite and positive are ignored).
    pub fn with_ior(mut self, ior: Option<f64>) -> Mesh {
        self.ior = ior.filter(|v| v.is_finite() && *v > 0.0);
        self
    }

    /// Vertex positions.
    pub fn positions(&self) -> &[Vec3] {
        &self.positions
    }

    /// Triangles, each three indices into [`Mesh::positions`], all in range, none degenerate.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Per-vertex unit normals from the file, if it had a complete, usable set
    /// given per vertex (PLY `nx ny nz`, glTF `NORMAL`, OBJ `vn` named consistently per vertex).
    pub fn normals(&self) -> Option<&[Vec3]> {
        self.normals.as_deref()
    }

    /// Per-corner unit normals from the file (`[t][k]`: corner `k` of triangle `t`),
    /// when the file gave a vertex different normals at different corners (OBJ `vn`
    /// at a hard edge). Never set together with [`Mesh::normals`].
    pub fn corner_normals(&self) -> Option<&[[Vec3; 3]]> {
        self.corner_normals.as_deref()
    }

    /// The index of refraction named by the file's material (`KHR_materials_ior`), if any.
    pub fn ior(&self) -> Option<f64> {
        self.ior
    }

    /// How many zero-area triangles validation dropped.
    pub fn dropped_degenerate(&self) -> usize {
        self.dropped_degenerate
    }

    /// The three corners of triangle `t`.
    ///
    /// # Panics
    /// If `t` is out of range (indices inside a validated mesh never are).
    pub fn corners(&self, t: usize) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[t];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }
}

/// A file normal that can be normalised: finite and not zero.
fn usable_normal(n: &Vec3) -> bool {
    n.iter().all(|c| c.is_finite()) && n.norm_squared() > 0.0
}

/// The index of the first item for which `bad` holds. Blocks of [`PAR_MIN_LEN`] items
/// are searched in parallel, each by a plain loop: rayon's own `position_first` steps
/// its search state through every item, which made the checks of [`Mesh::new`] take
/// about five times as long as the loops themselves (2.7 ms of a 108k-triangle mesh).
pub(crate) fn par_position_first<T: Sync>(
    items: &[T],
    bad: impl Fn(&T) -> bool + Sync,
) -> Option<usize> {
    items
        .par_chunks(PAR_MIN_LEN)
        .enumerate()
        .find_map_first(|(k, block)| block.iter().position(&bad).map(|i| k * PAR_MIN_LEN + i))
}

/// A triangle is degenerate when two indices coincide or its corners are collinear to
/// the last bit: `|e1 × e2|` does not exceed `ε·|e1|·|e2|`, judged at any scale (each
/// edge is scaled by a power of two, exactly, so that the test's squares cannot
/// under- or overflow: a triangle a millionth of a millionth wide is not degenerate for
/// being small). A NaN, or an edge that overflows (corners near `f64::MAX` of opposite
/// signs), counts as degenerate.
///
/// Most triangles are far from the bound, and are told apart by the squares alone
/// (no square root): when `|e1 × e2|²` exceeds `4ε²·|e1|²·|e2|²`, a normal number (so
/// computed to within one rounding), the two sides of the test differ by a factor of
/// about 2, far beyond the few roundings of the test itself.
fn is_degenerate(positions: &[Vec3], [a, b, c]: [u32; 3]) -> bool {
    if a == b || b == c || a == c {
        return true;
    }
    let (pa, pb, pc) = (
        positions[a as usize],
        positions[b as usize],
        positions[c as usize],
    );
    let (e1, e2) = (pb - pa, pc - pa);
    if collinear_by_squares(&e1, &e2) == Some(false) {
        return false;
    }
    match (unit_scaled(&e1), unit_scaled(&e2)) {
        (Some(a), Some(b)) => collinear_by_norms(&a, &b),
        _ => true,
    }
}

/// `v` times the power of two that brings its largest component into `[1, 2)`, exactly
/// (the collinearity test is homogeneous in each edge alone); `None` for a zero or
/// non-finite `v`.
fn unit_scaled(v: &Vec3) -> Option<Vec3> {
    let m = v.amax();
    (m.is_finite() && m > 0.0).then(|| {
        let (a, b) = pow2_scale(m);
        v * a * b
    })
}

/// The squares-only verdict: `Some(false)` when the edges are clearly not collinear,
/// `None` when the squares cannot tell (near the bound, or under- or overflowed).
#[inline]
fn collinear_by_squares(e1: &Vec3, e2: &Vec3) -> Option<bool> {
    let (cross2, n1, n2) = (
        e1.cross(e2).norm_squared(),
        e1.norm_squared(),
        e2.norm_squared(),
    );
    // `(n1·n2)·2^−102`: below the smallest normal number when `n1·n2` underflows, and
    // `inf` (never exceeded) when it overflows; a NaN anywhere fails the comparison.
    let clear = n1 * n2 * (4.0 * f64::EPSILON * f64::EPSILON);
    (cross2.is_finite() && clear >= f64::MIN_POSITIVE && cross2 > clear).then_some(false)
}

/// `|e1 × e2| ≤ ε·|e1|·|e2|`, a NaN on either side counting as collinear.
fn collinear_by_norms(e1: &Vec3, e2: &Vec3) -> bool {
    let cross = e1.cross(e2).norm();
    let bound = f64::EPSILON * e1.norm() * e2.norm();
    // Not `cross <= bound`: a NaN on either side must also count as degenerate.
    cross.partial_cmp(&bound) != Some(std::cmp::Ordering::Greater)
}

/// Two powers of two whose product `p` brings the positive finite `m` into `[1, 2)`:
/// multiplying by them is exact, and neither factor alone over- or underflows.
fn pow2_scale(m: f64) -> (f64, f64) {
    let e = m.log2().floor() as i32;
    let h = e / 2;
    (2f64.powi(-h), 2f64.powi(h - e))
}

/// Caps on what a loader accepts, checked against the counts a file declares before
/// buffers are allocated for them (then again against what was read). The CLI uses
/// [`LoadLimits::UNLIMITED`] (the default); the HTTP layer sets its own. Exceeding a
/// limit is [`Error::TooLarge`].
///
/// Whatever the limits, a mesh never has more than `u32::MAX` vertices.
///
/// ```
/// use lensfit::mesh::{load_bytes_with, Format, LoadLimits};
/// let limits = LoadLimits { max_vertices: 2, ..LoadLimits::UNLIMITED };
/// let err = load_bytes_with(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", Format::Obj, &limits);
/// assert!(matches!(err, Err(lensfit::Error::TooLarge { what: "vertices", .. })));
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LoadLimits {
    /// The most vertices a mesh may have.
    pub max_vertices: usize,
    /// The most triangles a mesh may have (after n-gons and strips are triangulated).
    pub max_triangles: usize,
}

impl LoadLimits {
    /// No limits beyond the `u32` index range.
    pub const UNLIMITED: LoadLimits = LoadLimits {
        max_vertices: usize::MAX,
        max_triangles: usize::MAX,
    };

    /// `Err(TooLarge)` when `n` vertices exceed the limit or the `u32` index range.
    pub fn check_vertices(&self, n: u64) -> Result<()> {
        let limit = (self.max_vertices as u64).min(u64::from(u32::MAX));
        if n > limit {
            return Err(Error::TooLarge {
                what: "vertices",
                got: n,
                limit,
            });
        }
        Ok(())
    }

    /// `Err(TooLarge)` when `n` triangles exceed the limit.
    pub fn check_triangles(&self, n: u64) -> Result<()> {
        let limit = self.max_triangles as u64;
        if n > limit {
            return Err(Error::TooLarge {
                what: "triangles",
                got: n,
                limit,
            });
        }
        Ok(())
    }
}

impl Default for LoadLimits {
    fn default() -> Self {
        LoadLimits::UNLIMITED
    }
}

/// A mesh file format lensfit reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Format {
    /// Wavefront OBJ text.
    Obj,
    /// glTF 2.0 JSON (`.gltf`), buffers as data URIs or side-car files.
    Gltf,
    /// Binary glTF 2.0 (`.glb`).
    Glb,
    /// Stanford PLY, ASCII or binary.
    Ply,
}

/// How many leading bytes [`Format::sniff`] inspects to decide whether text is OBJ.
const SNIFF_WINDOW: usize = 64 * 1024;

impl Format {
    /// The format's usual name, as error messages spell it.
    pub fn name(self) -> &'static str {
        match self {
            Format::Obj => "OBJ",
            Format::Gltf => "glTF",
            Format::Glb => "GLB",
            Format::Ply => "PLY",
        }
    }

    /// The format named by a file extension (case-insensitive, without the dot), if lensfit reads it.
    ///
    /// ```
    /// use lensfit::mesh::Format;
    /// assert_eq!(Format::from_extension("GLB"), Some(Format::Glb));
    /// assert_eq!(Format::from_extension("stl"), None);
    /// ```
    pub fn from_extension(ext: &str) -> Option<Format> {
        match ext.to_ascii_lowercase().as_str() {
            "obj" => Some(Format::Obj),
            "gltf" => Some(Format::Gltf),
            "glb" => Some(Format::Glb),
            "ply" => Some(Format::Ply),
            _ => None,
        }
    }

    /// The format the bytes themselves announce: the GLB magic `glTF`, the PLY magic
    /// `ply` + newline, a JSON object (`{`, after an optional BOM and whitespace) for
    /// glTF, and OBJ when the text looks like OBJ (no NUL byte, and the first line
    /// that is neither blank nor a comment starts with an OBJ keyword, or the first
    /// 64 KiB are all comments). `None` for anything else, including no bytes at all.
    ///
    /// ```
    /// use lensfit::mesh::Format;
    /// assert_eq!(Format::sniff(b"glTF\x02\0\0\0"), Some(Format::Glb));
    /// assert_eq!(Format::sniff(b"ply\nformat ascii 1.0\n"), Some(Format::Ply));
    /// assert_eq!(Format::sniff(b" {\"asset\":{}}"), Some(Format::Gltf));
    /// assert_eq!(Format::sniff(b"# cube\nv 0 0 0\n"), Some(Format::Obj));
    /// assert_eq!(Format::sniff(b"\x89PNG\r\n"), None);
    /// ```
    pub fn sniff(bytes: &[u8]) -> Option<Format> {
        if bytes.starts_with(b"glTF") {
            return Some(Format::Glb);
        }
        if bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n") {
            return Some(Format::Ply);
        }
        let text = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
        let head = &text[..text.len().min(SNIFF_WINDOW)];
        match head.iter().find(|b| !b.is_ascii_whitespace()) {
            None => return None,
            Some(b'{') => return Some(Format::Gltf),
            Some(_) => {}
        }
        if head.contains(&0) {
            return None;
        }
        let truncated = text.len() > head.len();
        let mut lines = head.split(|&b| b == b'\n').peekable();
        while let Some(line) = lines.next() {
            let is_last = lines.peek().is_none();
            let line = line.trim_ascii();
            if line.is_empty() || line.starts_with(b"#") {
                continue;
            }
            // A line cut by the window's end may be a keyword's prefix: give up on it.
            if is_last && truncated {
                break;
            }
            let keyword = line
                .split(|b| b.is_ascii_whitespace())
                .next()
                .unwrap_or_default();
            return obj::is_obj_keyword(keyword).then_some(Format::Obj);
        }
        Some(Format::Obj)
    }

    /// The format a MIME type (`Content-Type`, parameters ignored) names:
    /// `model/obj` and `text/plain` → OBJ, `model/gltf+json` (or `application/json`)
    /// → glTF, `model/gltf-binary` → GLB, `model/ply` / `application/ply` → PLY.
    /// `None` for `application/octet-stream`, which names no format (the bytes must
    /// be sniffed), and for types lensfit does not read: [`Format::detect`] tells the two apart.
    ///
    /// ```
    /// use lensfit::mesh::Format;
    /// assert_eq!(Format::from_mime("model/gltf-binary"), Some(Format::Glb));
    /// assert_eq!(Format::from_mime("Text/Plain; charset=utf-8"), Some(Format::Obj));
    /// assert_eq!(Format::from_mime("application/octet-stream"), None);
    /// ```
    pub fn from_mime(mime: &str) -> Option<Format> {
        match mime_essence(mime).as_str() {
            "model/obj" | "text/plain" => Some(Format::Obj),
            "model/gltf+json" | "application/json" => Some(Format::Gltf),
            "model/gltf-binary" => Some(Format::Glb),
            "model/ply" | "application/ply" => Some(Format::Ply),
            _ => None,
        }
    }

    /// The format of an upload: the one its content type names, or, for
    /// `application/octet-stream` or no content type at all, the one
    /// [`Format::sniff`] finds. Errors with [`Error::UnsupportedFormat`] for any other
    /// content type, or when sniffing finds nothing.
    ///
    /// ```
    /// use lensfit::mesh::Format;
    /// let glb = b"glTF\x02\0\0\0";
    /// assert_eq!(Format::detect(Some("application/octet-stream"), glb).unwrap(), Format::Glb);
    /// assert_eq!(Format::detect(None, b"v 0 0 0\n").unwrap(), Format::Obj);
    /// assert!(Format::detect(Some("image/png"), glb).is_err());
    /// ```
    pub fn detect(content_type: Option<&str>, bytes: &[u8]) -> Result<Format> {
        if let Some(ct) = content_type {
            if let Some(format) = Format::from_mime(ct) {
                return Ok(format);
            }
            if mime_essence(ct) != "application/octet-stream" {
                return Err(Error::UnsupportedFormat(format!(
                    "content type {:?} is not a mesh format lensfit reads \
                     (model/obj, text/plain, model/gltf+json, model/gltf-binary, model/ply, \
                     application/octet-stream)",
                    ct.trim()
                )));
            }
        }
        Format::sniff(bytes).ok_or_else(|| {
            Error::UnsupportedFormat(
                "the bytes are neither OBJ text, glTF JSON, GLB nor PLY".to_string(),
            )
        })
    }
}

fn mime_essence(mime: &str) -> String {
    mime.split(';')
        .next()
        .unwrap_or_default()
        .trim()
        .to_ascii_lowercase()
}

/// Parses a mesh from bytes in the given format, with no limits beyond the `u32`
/// index range. See [`load_bytes_with`].
pub fn load_bytes(bytes: &[u8], format: Format) -> Result<Mesh> {
    load_bytes_with(bytes, format, &LoadLimits::UNLIMITED)
}

/// Parses a mesh from bytes in the given format under `limits`.
///
/// Never touches the file system: OBJ material libraries are ignored, and glTF
/// buffers must be embedded (GLB `BIN` chunk or `data:` URI); an external buffer
/// URI is [`Error::ExternalReference`]. Images are never decoded. [`Format::Gltf`]
/// and [`Format::Glb`] both accept either container (the bytes tell which).
pub fn load_bytes_with(bytes: &[u8], format: Format, limits: &LoadLimits) -> Result<Mesh> {
    match format {
        Format::Obj => obj::load_bytes(bytes, limits),
        Format::Gltf | Format::Glb => gltf::load_bytes(bytes, limits),
        Format::Ply => ply::load_bytes(bytes, limits),
    }
}

/// Loads a mesh file with no limits on its counts, of at most
/// [`crate::files::DEFAULT_MAX_BYTES`]. See [`load_path_with`].
pub fn load_path(path: &Path) -> Result<Mesh> {
    load_path_with(
        path,
        &LoadLimits::UNLIMITED,
        crate::files::DEFAULT_MAX_BYTES,
    )
}

/// Loads a mesh file under `limits`, choosing the format by extension, or by
/// [`Format::sniff`] when the extension is not one lensfit knows.
///
/// A `.gltf` file's side-car buffers are read relative to the file's folder: a
/// relative URI (percent-decoded, subfolders allowed) is accepted, while an absolute
/// path, a `..` component or any URI scheme other than `data:` is
/// [`Error::ExternalReference`], so a file cannot make lensfit read outside its folder;
/// symbolic links are resolved before that check. A side-car buffer is read up to its
/// declared `byteLength` and no further. Only regular files are read, the mesh file of
/// at most `max_file_bytes` ([`crate::files::read_regular`]; over it is
/// [`Error::TooLarge`] of `"file bytes"`).
pub fn load_path_with(path: &Path, limits: &LoadLimits, max_file_bytes: u64) -> Result<Mesh> {
    MeshFile::read(path, max_file_bytes)?.load(limits)
}

/// A mesh file read into memory, with its format and folder (where a `.gltf` file's
/// side-car buffers are).
#[derive(Clone, Debug)]
pub struct MeshFile {
    /// The file's bytes.
    pub bytes: Vec<u8>,
    /// Its format, by extension, else by [`Format::sniff`].
    pub format: Format,
    /// Its folder.
    pub dir: std::path::PathBuf,
}

impl MeshFile {
    /// Reads the file at `path`, at most `max_file_bytes` of it (see [`load_path_with`]).
    pub fn read(path: &Path, max_file_bytes: u64) -> Result<MeshFile> {
        let bytes = crate::files::read_regular(path, max_file_bytes)?;
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        let format = Format::from_extension(ext)
            .or_else(|| Format::sniff(&bytes))
            .ok_or_else(|| {
                Error::UnsupportedFormat(format!(
                    "{}: unknown mesh extension {ext:?} and unrecognised contents",
                    path.display()
                ))
            })?;
        let dir = path
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .to_path_buf();
        Ok(MeshFile { bytes, format, dir })
    }

    /// Whether it is glTF (JSON or GLB).
    pub fn is_gltf(&self) -> bool {
        matches!(self.format, Format::Gltf | Format::Glb)
    }

    /// Parses it under `limits` (see [`load_path_with`]).
    pub fn load(&self, limits: &LoadLimits) -> Result<Mesh> {
        if self.is_gltf() {
            gltf::load_with_dir(&self.bytes, &self.dir, limits)
        } else {
            load_bytes_with(&self.bytes, self.format, limits)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The test as written before the squares were compared first, on each edge scaled
    /// to unit size.
    fn degenerate_by_norms(positions: &[Vec3], [a, b, c]: [u32; 3]) -> bool {
        if a == b || b == c || a == c {
            return true;
        }
        let (pa, pb, pc) = (
            positions[a as usize],
            positions[b as usize],
            positions[c as usize],
        );
        let (Some(e1), Some(e2)) = (unit_scaled(&(pb - pa)), unit_scaled(&(pc - pa))) else {
            return true;
        };
        let cross = e1.cross(&e2).norm();
        let bound = f64::EPSILON * e1.norm() * e2.norm();
        cross.partial_cmp(&bound) != Some(std::cmp::Ordering::Greater)
    }

    #[test]
    fn tiny_and_huge_triangles_are_not_degenerate() {
        for scale in [1e-300, 1e-150, 1e-20, 1.0, 1e20, 1e150, 1e200, 1e300] {
            let p = [
                Vec3::zeros(),
                Vec3::new(scale, 0.0, 0.0),
                Vec3::new(0.0, scale, 0.0),
            ];
            assert!(!is_degenerate(&p, [0, 1, 2]), "{scale}");
            let line = [p[0], p[1], p[1] * 2.0];
            assert!(is_degenerate(&line, [0, 1, 2]), "{scale}");
        }
    }

    /// A coordinate of any magnitude: tiny, huge, non-finite, or a plain number.
    fn coordinate() -> impl Strategy<Value = f64> {
        prop_oneof![
            -1e3..1e3f64,
            any::<f64>(),
            (-1.0..1.0f64, -330i32..310).prop_map(|(m, e)| m * 10f64.powi(e)),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4000))]

        /// Comparing the squares first changes no verdict: on corners of any magnitude,
        /// and on nearly collinear ones (the third corner on the line through the first
        /// two, moved by a few units in the last place).
        #[test]
        fn squares_first_give_the_same_verdict(
            p in proptest::array::uniform3(proptest::array::uniform3(coordinate())),
            t in -2.0..3.0f64,
            ulps in proptest::array::uniform3(-4i64..=4),
        ) {
            let [a, b, c] = p.map(Vec3::from);
            let on_line = a + (b - a) * t;
            let nudged = Vec3::from(std::array::from_fn::<f64, 3, _>(|i| {
                let x = on_line[i];
                if x.is_finite() && x != 0.0 {
                    (0..ulps[i].abs()).fold(x, |x, _| {
                        if ulps[i] > 0 { x.next_up() } else { x.next_down() }
                    })
                } else {
                    x
                }
            }));
            for positions in [vec![a, b, c], vec![a, b, on_line], vec![a, b, nudged]] {
                for t in [[0, 1, 2], [1, 2, 0], [2, 0, 1], [0, 0, 1]] {
                    prop_assert_eq!(
                        is_degenerate(&positions, t),
                        degenerate_by_norms(&positions, t),
                        "{:?} {:?}", positions, t
                    );
                }
            }
        }
    }
}
