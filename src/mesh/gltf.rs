//! glTF 2.0 (`.gltf` JSON and `.glb` binary) through the `gltf` crate's document
//! model, with lensfit's own container and accessor reading.
//!
//! What is loaded: every triangle primitive (`TRIANGLES`, `TRIANGLE_STRIP`,
//! `TRIANGLE_FAN`; points and lines are skipped) of every mesh instance in the
//! default scene, or, when the file names no default scene, in all its scenes (a node
//! shared by two scenes is loaded once); a file with nodes but no scenes loads its
//! root nodes, and one without nodes loads each mesh once, untransformed. Node
//! transforms (matrix or translation/rotation/scale) are composed from the root down
//! in `f64`; positions are mapped by the world matrix, `NORMAL`s by its inverse
//! transpose, and a mirroring transform (negative determinant) reverses the winding,
//! as the specification requires. Instances whose transform has a zero determinant
//! (scaled to nothing) are skipped. Primitives are appended as they are, without
//! welding; normals are kept only when every loaded primitive has them. Morph
//! targets and skins are not applied (the rest pose is loaded).
//!
//! The default index of refraction ([`Mesh::ior`]): among the materials the loaded
//! primitives use, in the document's material order, the first transmissive one
//! (`KHR_materials_transmission` with a positive factor, or `KHR_materials_volume`)
//! gives its `KHR_materials_ior` value, or glTF's default 1.5 when it has none; with
//! no transmissive material, the first used material with an explicit
//! `KHR_materials_ior`; otherwise none.
//!
//! Safety on untrusted bytes: the GLB container and every accessor (offsets,
//! strides, counts, sparse substitutions, buffer lengths) are checked with overflow-
//! checked arithmetic before any read; a node hierarchy that is not a tree (a cycle, a
//! node with two parents) is an error; images are never decoded; and buffers are
//! read only when a loaded accessor needs them. Without a folder (uploads), a buffer
//! must be the GLB `BIN` chunk or a `data:` URI.

use std::borrow::Cow;
use std::path::{Component, Path, PathBuf};

use ::gltf as gl;
use gl::accessor::{DataType, Dimensions};
use gl::mesh::Mode;
use nalgebra::{Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};

use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::{LoadLimits, Mesh};

/// Parses glTF JSON or GLB bytes without touching the file system.
///
/// Errors: [`Error::Parse`] for a malformed container, JSON or document (the
/// `gltf` crate's validation), an accessor whose data lies outside its buffer, or a
/// node hierarchy that is not a tree; [`Error::ExternalReference`] for a buffer
/// that is neither embedded nor a `data:` URI; [`Error::TooLarge`] from the
/// accessors' declared counts; [`Error::IndexOutOfRange`]; and the validation
/// errors of [`Mesh::new`] ([`Error::NoTriangles`] for a file without triangle primitives).
pub fn load_bytes(bytes: &[u8], limits: &LoadLimits) -> Result<Mesh> {
    load(bytes, None, limits)
}

/// Like [`load_bytes`], reading side-car buffers relative to `dir` (see
/// [`crate::mesh::load_path_with`] for what a URI may name).
pub(crate) fn load_with_dir(bytes: &[u8], dir: &Path, limits: &LoadLimits) -> Result<Mesh> {
    load(bytes, Some(dir), limits)
}

fn malformed(message: impl Into<String>) -> Error {
    Error::Parse {
        format: "glTF",
        message: message.into(),
    }
}

fn load(bytes: &[u8], dir: Option<&Path>, limits: &LoadLimits) -> Result<Mesh> {
    let (json, blob) = split_container(bytes)?;
    let root: gl::json::Root =
        gl::json::deserialize::from_slice(json).map_err(|e| malformed(e.to_string()))?;
    check_position_accessors(&root)?;
    let doc = gl::Document::from_json(root).map_err(|e| malformed(e.to_string()))?;

    let instances = instances(&doc)?;
    check_counts(
        instances.iter().flat_map(|(mesh, _)| mesh.primitives()),
        limits,
    )?;
    let mut buffers = Buffers::new(&doc, blob, dir, bytes.len());
    let mut positions: Vec<Vec3> = Vec::new();
    let mut normals: Vec<Vec3> = Vec::new();
    let mut all_normals = true;
    let mut tris: Vec<[u32; 3]> = Vec::new();
    let mut used_materials = vec![false; doc.materials().len()];
    for (mesh, world) in &instances {
        let linear = world.fixed_view::<3, 3>(0, 0).into_owned();
        let det = linear.determinant();
        if det == 0.0 || !det.is_finite() {
            continue;
        }
        let translation = world.fixed_view::<3, 1>(0, 3).into_owned();
        // Inverse transpose up to a positive factor: the cofactor matrix times sign(det).
        let normal_map = cofactor(&linear) * det.signum();
        for prim in mesh.primitives() {
            let Some(position_acc) = prim.get(&gl::Semantic::Positions) else {
                continue;
            };
            if primitive_counts(&prim).is_none() {
                continue;
            }
            let base = positions.len();
            let base32 = u32::try_from(base).map_err(|_| Error::TooLarge {
                what: "vertices",
                got: base as u64,
                limit: u64::from(u32::MAX),
            })?;
            let raw = read_accessor(&position_acc, &mut buffers, Dimensions::Vec3, false)?;
            let count = raw.len() / 3;
            positions.extend(
                raw.chunks_exact(3)
                    .map(|p| linear * Vec3::new(p[0], p[1], p[2]) + translation),
            );
            match prim.get(&gl::Semantic::Normals) {
                Some(acc) if all_normals && acc.count() == count => {
                    let raw = read_accessor(&acc, &mut buffers, Dimensions::Vec3, false)?;
                    normals.extend(raw.chunks_exact(3).map(|n| {
                        (normal_map * Vec3::new(n[0], n[1], n[2]))
                            .try_normalize(0.0)
                            .unwrap_or_else(Vec3::zeros)
                    }));
                }
                _ => all_normals = false,
            }
            let first_tri = tris.len();
            tris.extend(
                primitive_triangles(&prim, &mut buffers, count, det < 0.0, first_tri)?
                    .into_iter()
                    .map(|t| t.map(|i| i + base32)),
            );
            if let Some(m) = prim.material().index() {
                if let Some(slot) = used_materials.get_mut(m) {
                    *slot = true;
                }
            }
        }
    }
    let ior = default_ior(&doc, &used_materials)?;
    let mesh = Mesh::new(positions, tris)?.with_ior(ior);
    Ok(if all_normals && !normals.is_empty() {
        mesh.with_normals(normals)
    } else {
        mesh
    })
}

/// Splits a GLB container into its JSON chunk and optional BIN chunk (later chunks
/// of other types are ignored, as the specification asks).
/// Every primitive's `POSITION` names an accessor the file has. `gltf-json`'s own
/// validation reads that accessor before checking that it exists, and panics on an
/// index past the end (found by fuzzing), so this one index is checked first.
fn check_position_accessors(root: &gl::json::Root) -> Result<()> {
    use gl::json::mesh::Semantic;
    use gl::json::validation::Checked;
    let count = root.accessors.len();
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            if let Some(index) = primitive
                .attributes
                .get(&Checked::Valid(Semantic::Positions))
                && index.value() >= count
            {
                return Err(malformed(format!(
                    "meshes[{m}].primitives[{p}].attributes.POSITION names accessor {}, \
                     but the file has {count}",
                    index.value()
                )));
            }
        }
    }
    Ok(())
}

fn split_glb(bytes: &[u8]) -> Result<(&[u8], Option<&[u8]>)> {
    let u32_at = |b: &[u8], at: usize| -> Option<u32> {
        b.get(at..at.checked_add(4)?)
            .and_then(|s| s.try_into().ok())
            .map(u32::from_le_bytes)
    };
    let (Some(version), Some(length)) = (u32_at(bytes, 4), u32_at(bytes, 8)) else {
        return Err(malformed("GLB header is truncated"));
    };
    if version != 2 {
        return Err(malformed(format!(
            "GLB version {version}; lensfit reads version 2"
        )));
    }
    let length = length as usize;
    if length < 20 || length > bytes.len() {
        return Err(malformed(format!(
            "GLB header declares {length} bytes, but there are {}",
            bytes.len()
        )));
    }
    let body = &bytes[12..length];
    let mut chunks = Vec::new();
    let mut pos = 0usize;
    while pos < body.len() {
        let (Some(len), Some(kind)) = (
            u32_at(body, pos),
            body.get(pos + 4..pos + 8).filter(|_| pos + 8 <= body.len()),
        ) else {
            return Err(malformed("GLB chunk header is truncated"));
        };
        let start = pos + 8;
        let end = start
            .checked_add(len as usize)
            .filter(|&e| e <= body.len())
            .ok_or_else(|| {
                malformed(format!(
                    "GLB chunk of {len} bytes runs past the end of the file"
                ))
            })?;
        chunks.push((kind, &body[start..end]));
        pos = end;
    }
    let mut it = chunks.into_iter();
    let json = match it.next() {
        Some((b"JSON", data)) => data,
        _ => return Err(malformed("GLB does not start with a JSON chunk")),
    };
    let bin = it.find(|(kind, _)| *kind == b"BIN\0").map(|(_, d)| d);
    Ok((json, bin))
}

/// Every mesh instance to load with its world matrix (see the module docs for which).
fn instances<'a>(doc: &'a gl::Document) -> Result<Vec<(gl::Mesh<'a>, Matrix4<f64>)>> {
    let node_count = doc.nodes().len();
    let mut out = Vec::new();
    if node_count == 0 {
        out.extend(doc.meshes().map(|m| (m, Matrix4::identity())));
        return Ok(out);
    }
    let scenes: Vec<Vec<gl::Node<'a>>> = if let Some(scene) = doc.default_scene() {
        vec![scene.nodes().collect()]
    } else if doc.scenes().len() > 0 {
        doc.scenes().map(|s| s.nodes().collect()).collect()
    } else {
        let mut is_child = vec![false; node_count];
        for node in doc.nodes() {
            for child in node.children() {
                if let Some(slot) = is_child.get_mut(child.index()) {
                    *slot = true;
                }
            }
        }
        vec![doc.nodes().filter(|n| !is_child[n.index()]).collect()]
    };
    // 0: not visited; s + 1: visited while loading scene s.
    let mut visited = vec![0usize; node_count];
    for (s, roots) in scenes.into_iter().enumerate() {
        let stamp = s + 1;
        let mut stack: Vec<(gl::Node<'a>, Matrix4<f64>)> = roots
            .into_iter()
            .rev()
            .map(|n| (n, Matrix4::identity()))
            .collect();
        while let Some((node, parent)) = stack.pop() {
            let slot = &mut visited[node.index()];
            if *slot == stamp {
                return Err(malformed(format!(
                    "node {} is reached twice: the node hierarchy is not a tree",
                    node.index()
                )));
            }
            if *slot != 0 {
                continue; // already loaded with an earlier scene
            }
            *slot = stamp;
            let world = parent * local_matrix(&node)?;
            if let Some(mesh) = node.mesh() {
                out.push((mesh, world));
            }
            let children: Vec<_> = node.children().collect();
            stack.extend(children.into_iter().rev().map(|c| (c, world)));
        }
    }
    Ok(out)
}

/// A node's local transform in `f64`: its matrix, or `T·R·S` with the rotation
/// quaternion normalised.
fn local_matrix(node: &gl::Node) -> Result<Matrix4<f64>> {
    let bad = || {
        malformed(format!(
            "node {} has a non-finite or degenerate transform",
            node.index()
        ))
    };
    let m = match node.transform() {
        gl::scene::Transform::Matrix { matrix } => Matrix4::from_fn(|r, c| f64::from(matrix[c][r])),
        gl::scene::Transform::Decomposed {
            translation: t,
            rotation: [x, y, z, w],
            scale: s,
        } => {
            let q = Quaternion::new(f64::from(w), f64::from(x), f64::from(y), f64::from(z));
            let norm = q.norm();
            if !(norm.is_finite() && norm > 0.0) {
                return Err(bad());
            }
            let r = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
            let s = Matrix3::from_diagonal(&Vector3::new(
                f64::from(s[0]),
                f64::from(s[1]),
                f64::from(s[2]),
            ));
            let mut m = Matrix4::identity();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(r.matrix() * s));
            m.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::new(
                f64::from(t[0]),
                f64::from(t[1]),
                f64::from(t[2]),
            ));
            m
        }
    };
    if !m.iter().all(|v| v.is_finite()) {
        return Err(bad());
    }
    // The affine part alone is used; glTF requires the last row to be 0 0 0 1.
    let mut affine = m;
    affine.set_row(3, &Vector4::new(0.0, 0.0, 0.0, 1.0).transpose());
    Ok(affine)
}

/// The cofactor matrix (`det(A)·A⁻ᵀ`), defined for singular matrices too.
fn cofactor(a: &Matrix3<f64>) -> Matrix3<f64> {
    let (c0, c1, c2) = (a.column(0), a.column(1), a.column(2));
    Matrix3::from_columns(&[c1.cross(&c2), c2.cross(&c0), c0.cross(&c1)])
}

/// (vertices, triangles) a triangle primitive declares; `None` for other modes and
/// for primitives without positions.
fn primitive_counts(prim: &gl::Primitive) -> Option<(u64, u64)> {
    let vertices = prim.get(&gl::Semantic::Positions)?.count() as u64;
    let corners = prim.indices().map_or(vertices, |a| a.count() as u64);
    let triangles = match prim.mode() {
        Mode::Triangles => corners / 3,
        Mode::TriangleStrip | Mode::TriangleFan => corners.saturating_sub(2),
        _ => return None,
    };
    Some((vertices, triangles))
}

/// Triangles of a primitive's corner list. Strips alternate winding so all keep the
/// first one's orientation; `flip` reverses every triangle (mirroring transforms).
fn push_triangles(out: &mut Vec<[u32; 3]>, idx: &[u32], mode: Mode, flip: bool) {
    let start = out.len();
    match mode {
        Mode::Triangles => out.extend(idx.chunks_exact(3).map(|t| [t[0], t[1], t[2]])),
        Mode::TriangleStrip => out.extend(idx.windows(3).enumerate().map(|(k, w)| {
            if k % 2 == 0 {
                [w[0], w[1], w[2]]
            } else {
                [w[1], w[0], w[2]]
            }
        })),
        Mode::TriangleFan => {
            if let Some((&first, rest)) = idx.split_first() {
                out.extend(rest.windows(2).map(|w| [first, w[0], w[1]]));
            }
        }
        _ => {}
    }
    if flip {
        for t in &mut out[start..] {
            t.swap(1, 2);
        }
    }
}

/// A triangle primitive's triangles, their corners checked against its `count`
/// vertices (`first` numbers them in errors: the triangles loaded before).
fn primitive_triangles(
    prim: &gl::Primitive,
    buffers: &mut Buffers,
    count: usize,
    flip: bool,
    first: usize,
) -> Result<Vec<[u32; 3]>> {
    let indices: Vec<u32> = match prim.indices() {
        Some(acc) => read_accessor(&acc, buffers, Dimensions::Scalar, true)?
            .into_iter()
            .map(|i| i as u32)
            .collect(),
        None => (0..count as u32).collect(),
    };
    let mut tris = Vec::new();
    push_triangles(&mut tris, &indices, prim.mode(), flip);
    for (t, tri) in tris.iter().enumerate() {
        if let Some(&i) = tri.iter().find(|&&i| i as usize >= count) {
            return Err(Error::IndexOutOfRange {
                triangle: first + t,
                index: u64::from(i),
                count,
            });
        }
    }
    Ok(tris)
}

/// Whether a material lets light through (`KHR_materials_transmission` with a positive
/// factor, or `KHR_materials_volume`): the materials lensfit fits lenses for.
fn transmissive(m: &gl::Material) -> bool {
    m.transmission()
        .is_some_and(|t| t.transmission_factor() > 0.0)
        || m.volume().is_some()
}

/// A glTF file split into its JSON text and its GLB `BIN` chunk (none for `.gltf`
/// JSON).
pub fn split_container(bytes: &[u8]) -> Result<(&[u8], Option<&[u8]>)> {
    if bytes.starts_with(b"glTF") {
        split_glb(bytes)
    } else {
        Ok((bytes, None))
    }
}

/// One triangle primitive with a transmissive material, in its mesh's own coordinates
/// (no node transform: the space `KHR_materials_volume` measures thickness in).
#[derive(Debug)]
pub struct TransmissivePrimitive {
    /// Index of its mesh in the file.
    pub mesh: usize,
    /// Index of the primitive in that mesh.
    pub primitive: usize,
    /// Index of its material.
    pub material: usize,
    /// The material's `KHR_materials_ior`, when it has one.
    pub ior: Option<f64>,
    /// Its triangles, untransformed, or why they are not a mesh (all degenerate, say).
    pub geometry: Result<Mesh>,
}

/// Every triangle primitive of the file whose material is transmissive
/// (`KHR_materials_transmission` with a positive factor, or `KHR_materials_volume`), in
/// mesh order, each in its mesh's own coordinates, whether or not a node uses it.
/// Buffers are read as [`load_bytes`] reads them (side-car files relative to `dir`
/// when given); `limits` bound their vertices and triangles together.
///
/// Errors: those of [`load_bytes`], but for [`Mesh::new`]'s, which stay with their
/// primitive.
pub fn transmissive_primitives(
    bytes: &[u8],
    dir: Option<&Path>,
    limits: &LoadLimits,
) -> Result<Vec<TransmissivePrimitive>> {
    let (json, blob) = split_container(bytes)?;
    let root: gl::json::Root =
        gl::json::deserialize::from_slice(json).map_err(|e| malformed(e.to_string()))?;
    check_position_accessors(&root)?;
    let doc = gl::Document::from_json(root).map_err(|e| malformed(e.to_string()))?;
    let chosen: Vec<(usize, gl::Primitive, usize)> = doc
        .meshes()
        .flat_map(|m| m.primitives().map(move |p| (m.index(), p)))
        .filter_map(|(m, p)| {
            let material = p.material();
            let index = material.index()?;
            (transmissive(&material) && primitive_counts(&p).is_some()).then_some((m, p, index))
        })
        .collect();
    check_counts(chosen.iter().map(|(_, prim, _)| prim.clone()), limits)?;
    let mut buffers = Buffers::new(&doc, blob, dir, bytes.len());
    let mut out = Vec::with_capacity(chosen.len());
    for (mesh_index, prim, material) in chosen {
        let Some(position_acc) = prim.get(&gl::Semantic::Positions) else {
            continue;
        };
        let raw = read_accessor(&position_acc, &mut buffers, Dimensions::Vec3, false)?;
        let positions: Vec<Vec3> = raw
            .chunks_exact(3)
            .map(|p| Vec3::new(p[0], p[1], p[2]))
            .collect();
        let tris = primitive_triangles(&prim, &mut buffers, positions.len(), false, 0)?;
        let ior = prim.material().ior().map(f64::from);
        out.push(TransmissivePrimitive {
            mesh: mesh_index,
            primitive: prim.index(),
            material,
            ior,
            geometry: Mesh::new(positions, tris).map(|m| m.with_ior(ior)),
        });
    }
    Ok(out)
}

/// A side-car file of a glTF file in `dir` (a buffer or an image URI), read whole up to
/// `max_bytes`, under the rules of [`crate::mesh::load_path_with`]: a relative path
/// inside the folder, links resolved, regular files only.
pub fn read_sidecar(dir: &Path, uri: &str, max_bytes: u64) -> Result<Vec<u8>> {
    let path = inside(dir, &sidecar_path(dir, uri)?, uri)?;
    crate::files::read_regular(&path, max_bytes)
}

/// The index of refraction the file's materials name (see the module docs). A used
/// material's `KHR_materials_ior` that is not a finite number of at least 1 is an
/// [`Error::Parse`] naming it, never silently replaced by the default.
fn default_ior(doc: &gl::Document, used: &[bool]) -> Result<Option<f64>> {
    let used: Vec<gl::Material> = doc
        .materials()
        .filter(|m| m.index().is_some_and(|i| used.get(i) == Some(&true)))
        .collect();
    for m in &used {
        if let Some(ior) = m.ior()
            && !(ior.is_finite() && ior >= 1.0)
        {
            return Err(malformed(format!(
                "material {}: KHR_materials_ior.ior must be a finite number of at least 1, \
                 got {ior}",
                m.index().unwrap_or_default()
            )));
        }
    }
    if let Some(m) = used.iter().find(|m| transmissive(m)) {
        return Ok(Some(m.ior().map_or(1.5, f64::from)));
    }
    Ok(used.iter().find_map(|m| m.ior()).map(f64::from))
}

/// The vertices and triangles the primitives declare, against `limits`, before any
/// is read.
fn check_counts<'a>(
    primitives: impl Iterator<Item = gl::Primitive<'a>>,
    limits: &LoadLimits,
) -> Result<()> {
    let (mut vertices, mut triangles) = (0u64, 0u64);
    for prim in primitives {
        if let Some((v, t)) = primitive_counts(&prim) {
            vertices = vertices.saturating_add(v);
            triangles = triangles.saturating_add(t);
        }
    }
    limits.check_vertices(vertices)?;
    limits.check_triangles(triangles)
}

/// Buffer contents, read on first use.
struct Buffers<'a> {
    data: Vec<Option<Cow<'a, [u8]>>>,
    blob: Option<&'a [u8]>,
    dir: Option<&'a Path>,
    input_len: usize,
}

impl<'a> Buffers<'a> {
    fn new(
        doc: &gl::Document,
        blob: Option<&'a [u8]>,
        dir: Option<&'a Path>,
        input_len: usize,
    ) -> Buffers<'a> {
        Buffers {
            data: vec![None; doc.buffers().len()],
            blob,
            dir,
            input_len,
        }
    }

    fn get(&mut self, buffer: &gl::Buffer) -> Result<&[u8]> {
        let i = buffer.index();
        if self.data.get(i).is_some_and(Option::is_none) {
            let bytes: Cow<'a, [u8]> = match buffer.source() {
                gl::buffer::Source::Bin => {
                    Cow::Borrowed(self.blob.ok_or_else(|| {
                        malformed(format!("buffer {i} names a missing BIN chunk"))
                    })?)
                }
                gl::buffer::Source::Uri(uri) if uri.starts_with("data:") => Cow::Owned(
                    gl::buffer::Data::from_source(gl::buffer::Source::Uri(uri), None)
                        .map_err(|e| malformed(format!("buffer {i}: {e}")))?
                        .0,
                ),
                gl::buffer::Source::Uri(uri) => match self.dir {
                    None => {
                        return Err(Error::ExternalReference(format!(
                            "buffer {i} refers to the external file {uri:?}; glTF given as bytes \
                             must embed its buffers (GLB or data: URIs)"
                        )));
                    }
                    Some(dir) => {
                        let path = inside(dir, &sidecar_path(dir, uri)?, uri)?;
                        Cow::Owned(crate::files::read_prefix(
                            &path,
                            buffer.length() as u64,
                            "glTF",
                        )?)
                    }
                },
            };
            if bytes.len() < buffer.length() {
                return Err(malformed(format!(
                    "buffer {i} declares {} bytes but holds {}",
                    buffer.length(),
                    bytes.len()
                )));
            }
            self.data[i] = Some(bytes);
        }
        match self.data.get(i) {
            Some(Some(bytes)) => Ok(&bytes[..buffer.length().min(bytes.len())]),
            _ => Err(malformed(format!("buffer {i} does not exist"))),
        }
    }
}

/// Resolves a side-car buffer URI against the glTF file's folder: percent-decoded,
/// relative, no `..`, no scheme.
fn sidecar_path(dir: &Path, uri: &str) -> Result<PathBuf> {
    let refuse = |why: &str| {
        Error::ExternalReference(format!(
            "buffer URI {uri:?} {why}; side-car buffers must be relative paths inside the glTF file's folder"
        ))
    };
    let decoded =
        percent_decode(uri).ok_or_else(|| refuse("is not valid percent-encoded UTF-8"))?;
    if decoded.contains(':') {
        return Err(refuse("has a scheme"));
    }
    if decoded.starts_with('/') || decoded.starts_with('\\') {
        return Err(refuse("is absolute"));
    }
    let rel = Path::new(&decoded);
    if rel.is_absolute() {
        return Err(refuse("is absolute"));
    }
    for component in rel.components() {
        match component {
            Component::Normal(_) | Component::CurDir => {}
            _ => return Err(refuse("leaves the folder")),
        }
    }
    Ok(dir.join(rel))
}

/// `path` with its symbolic links resolved, when it still lies inside `dir` (also
/// resolved): a link cannot lead a side-car buffer out of the glTF file's folder.
fn inside(dir: &Path, path: &Path, uri: &str) -> Result<PathBuf> {
    let canonical = |p: &Path| {
        std::fs::canonicalize(p).map_err(|source| Error::Io {
            path: p.to_path_buf(),
            source,
        })
    };
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let (dir, resolved) = (canonical(dir)?, canonical(path)?);
    if resolved.starts_with(&dir) {
        Ok(resolved)
    } else {
        Err(Error::ExternalReference(format!(
            "buffer URI {uri:?} resolves to {}, outside the glTF file's folder; side-car \
             buffers must be relative paths inside it",
            resolved.display()
        )))
    }
}

/// `s` percent-decoded, when every `%` starts an escape of exactly two hex digits
/// (`percent-encoding` alone passes a malformed one such as `%+f` or `%2` through
/// as text) and the result is UTF-8.
fn percent_decode(s: &str) -> Option<String> {
    let well_formed = s.split('%').skip(1).all(|rest| {
        rest.as_bytes()
            .get(..2)
            .is_some_and(|hex| hex.iter().all(u8::is_ascii_hexdigit))
    });
    if !well_formed {
        return None;
    }
    percent_encoding::percent_decode_str(s)
        .decode_utf8()
        .ok()
        .map(std::borrow::Cow::into_owned)
}

/// Reads an accessor as `f64`s, `count × dims` of them, with every range checked.
/// `indices` requires unsigned integer, non-normalised components.
fn read_accessor(
    acc: &gl::Accessor,
    buffers: &mut Buffers,
    dims: Dimensions,
    indices: bool,
) -> Result<Vec<f64>> {
    let what = |m: String| malformed(format!("accessor {}: {m}", acc.index()));
    if acc.dimensions() != dims {
        return Err(what(format!(
            "is {:?}, expected {dims:?}",
            acc.dimensions()
        )));
    }
    let ty = acc.data_type();
    if indices && (acc.normalized() || !matches!(ty, DataType::U8 | DataType::U16 | DataType::U32))
    {
        return Err(what(format!(
            "indices must be unsigned integers, not {ty:?}"
        )));
    }
    let n = dims.multiplicity();
    let count = acc.count();
    let normalized = acc.normalized();
    let mut out = match acc.view() {
        Some(view) => {
            let data = view_bytes(&view, buffers)?;
            let elem = ty.size() * n;
            let stride = view.stride().unwrap_or(elem);
            if stride < elem {
                return Err(what(format!(
                    "byte stride {stride} is smaller than an element ({elem} bytes)"
                )));
            }
            let data = data.get(acc.offset()..).unwrap_or_default();
            read_elements(data, count, stride, ty, n, normalized)
                .ok_or_else(|| what(format!("{count} elements do not fit in the buffer view")))?
        }
        None => {
            // Zeros, to be filled by sparse values: nothing bounds the count but the
            // file, so it may not exceed the file's size.
            if count > buffers.input_len {
                return Err(what(format!(
                    "{count} elements without a buffer view in a file of {} bytes",
                    buffers.input_len
                )));
            }
            vec![0.0; count * n]
        }
    };
    if let Some(sparse) = acc.sparse() {
        let k = sparse.count();
        if k > count {
            return Err(what(format!("{k} sparse values for {count} elements")));
        }
        let idx_view = sparse.indices().view();
        let idx_type = match sparse.indices().index_type() {
            gl::accessor::sparse::IndexType::U8 => DataType::U8,
            gl::accessor::sparse::IndexType::U16 => DataType::U16,
            gl::accessor::sparse::IndexType::U32 => DataType::U32,
        };
        let idx_data = view_bytes(&idx_view, buffers)?;
        let idx = read_elements(
            idx_data
                .get(sparse.indices().offset()..)
                .unwrap_or_default(),
            k,
            idx_type.size(),
            idx_type,
            1,
            false,
        )
        .ok_or_else(|| what("sparse indices do not fit in their buffer view".to_string()))?;
        let val_view = sparse.values().view();
        let val_data = view_bytes(&val_view, buffers)?;
        let vals = read_elements(
            val_data.get(sparse.values().offset()..).unwrap_or_default(),
            k,
            ty.size() * n,
            ty,
            n,
            normalized,
        )
        .ok_or_else(|| what("sparse values do not fit in their buffer view".to_string()))?;
        for (j, &i) in idx.iter().enumerate() {
            let i = i as usize;
            let dst = out
                .get_mut(i * n..(i + 1) * n)
                .ok_or_else(|| what(format!("sparse index {i} is out of range")))?;
            dst.copy_from_slice(&vals[j * n..(j + 1) * n]);
        }
    }
    Ok(out)
}

/// The bytes of a buffer view, checked against its buffer.
fn view_bytes<'b>(view: &gl::buffer::View, buffers: &'b mut Buffers) -> Result<&'b [u8]> {
    let data = buffers.get(&view.buffer())?;
    let end = view.offset().checked_add(view.length());
    end.and_then(|end| data.get(view.offset()..end))
        .ok_or_else(|| {
            malformed(format!(
                "buffer view {} ({} bytes at {}) lies outside its buffer of {} bytes",
                view.index(),
                view.length(),
                view.offset(),
                data.len()
            ))
        })
}

/// `count` elements of `n` components of type `ty`, `stride` bytes apart, from the
/// start of `data`; `None` when they do not fit.
fn read_elements(
    data: &[u8],
    count: usize,
    stride: usize,
    ty: DataType,
    n: usize,
    normalized: bool,
) -> Option<Vec<f64>> {
    if count == 0 {
        return Some(Vec::new());
    }
    let size = ty.size();
    let needed = stride
        .checked_mul(count - 1)?
        .checked_add(size.checked_mul(n)?)?;
    if needed > data.len() {
        return None;
    }
    let mut out = Vec::with_capacity(count * n);
    for e in 0..count {
        let at = e * stride;
        for c in 0..n {
            let b = &data[at + c * size..at + (c + 1) * size];
            out.push(component(b, ty, normalized));
        }
    }
    Some(out)
}

/// One little-endian component; normalised integers map to `[0, 1]` or `[-1, 1]`.
fn component(b: &[u8], ty: DataType, normalized: bool) -> f64 {
    let le2 = || [b[0], b[1]];
    let le4 = || [b[0], b[1], b[2], b[3]];
    match (ty, normalized) {
        (DataType::I8, false) => f64::from(b[0] as i8),
        (DataType::I8, true) => (f64::from(b[0] as i8) / 127.0).max(-1.0),
        (DataType::U8, false) => f64::from(b[0]),
        (DataType::U8, true) => f64::from(b[0]) / 255.0,
        (DataType::I16, false) => f64::from(i16::from_le_bytes(le2())),
        (DataType::I16, true) => (f64::from(i16::from_le_bytes(le2())) / 32767.0).max(-1.0),
        (DataType::U16, false) => f64::from(u16::from_le_bytes(le2())),
        (DataType::U16, true) => f64::from(u16::from_le_bytes(le2())) / 65535.0,
        (DataType::U32, false) => f64::from(u32::from_le_bytes(le4())),
        (DataType::U32, true) => f64::from(u32::from_le_bytes(le4())) / f64::from(u32::MAX),
        (DataType::F32, _) => f64::from(f32::from_le_bytes(le4())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sidecar_paths_stay_in_the_folder() {
        let dir = Path::new("/models");
        assert_eq!(
            sidecar_path(dir, "sub%20dir/a.bin").unwrap(),
            PathBuf::from("/models/sub dir/a.bin")
        );
        assert_eq!(
            sidecar_path(dir, "./a.bin").unwrap(),
            PathBuf::from("/models/./a.bin")
        );
        for bad in [
            "../a.bin",
            "sub/../../a.bin",
            "/etc/passwd",
            "file:///etc/passwd",
            "http://example.com/a.bin",
            "C:\\a.bin",
            "%2e%2e/a.bin",
            "%FF.bin",
            "a%2",
        ] {
            assert!(
                matches!(sidecar_path(dir, bad), Err(Error::ExternalReference(_))),
                "{bad}"
            );
        }
    }

    #[test]
    fn malformed_percent_escapes_are_refused() {
        assert_eq!(percent_decode("a%41%c3%a9").as_deref(), Some("aAé"));
        assert_eq!(percent_decode("plain.bin").as_deref(), Some("plain.bin"));
        // `%+f` once decoded to 0x0f: `u8::from_str_radix` takes a leading `+`.
        for bad in [
            "%+f", "%-0", "%zz", "%4", "a%", "%%41", "% 4", "%4g", "%\u{e9}a",
        ] {
            assert_eq!(percent_decode(bad), None, "{bad}");
        }
        let dir = Path::new("/models");
        for bad in ["%+fa.bin", "sub%+0/a.bin"] {
            assert!(
                matches!(sidecar_path(dir, bad), Err(Error::ExternalReference(_))),
                "{bad}"
            );
        }
    }

    #[test]
    fn strips_and_fans_triangulate() {
        let mut t = Vec::new();
        push_triangles(&mut t, &[0, 1, 2, 3, 4], Mode::TriangleStrip, false);
        assert_eq!(t, vec![[0, 1, 2], [2, 1, 3], [2, 3, 4]]);
        t.clear();
        push_triangles(&mut t, &[0, 1, 2, 3], Mode::TriangleFan, true);
        assert_eq!(t, vec![[0, 2, 1], [0, 3, 2]]);
    }

    #[test]
    fn cofactor_is_det_times_inverse_transpose() {
        let a = Matrix3::new(2.0, 0.5, 0.0, -1.0, 3.0, 0.25, 0.0, 1.0, -4.0);
        let expected = a.determinant() * a.try_inverse().unwrap().transpose();
        assert!((cofactor(&a) - expected).norm() < 1e-12);
    }

    #[test]
    fn normalized_components_map_to_unit_range() {
        assert_eq!(component(&[0x81], DataType::I8, true), -1.0);
        assert_eq!(component(&[0x80], DataType::I8, true), -1.0);
        assert_eq!(component(&[255], DataType::U8, true), 1.0);
        assert_eq!(component(&[0xff, 0x7f], DataType::I16, true), 1.0);
        assert_eq!(component(&1.5f32.to_le_bytes(), DataType::F32, false), 1.5);
    }
}
