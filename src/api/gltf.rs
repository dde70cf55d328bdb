//! The glTF round trip: fit every transmissive primitive of a glTF file and write its
//! lenses back where the glTF transmission viewers read them (`lensfit fit
//! --write-gltf`, `POST /v1/lenses?output=gltf`).
//!
//! For every triangle primitive whose material is transmissive
//! (`KHR_materials_transmission` with a positive factor, or `KHR_materials_volume`),
//! lensfit fits the primitive's triangles in its mesh's own coordinates (node transforms
//! not applied: the space `KHR_materials_volume` measures thickness in) under the fit
//! request, one lens per separate solid or lens domains under its budget, and writes:
//! - `KHR_materials_volume.thicknessFactor`: the fitted thickness (`v2 − v1`); with
//!   several lenses, their mean weighted by aperture², the share of the light each one
//!   carries, or their largest where the material has a thickness texture (which
//!   scales the factor texel by texel). The volume's other fields (attenuation, the
//!   texture) are kept.
//! - `extras.lensfit` on the primitive: the index, the written thickness and each
//!   domain's lens as the `fit` JSON gives it (see [`LensfitExtras`]).
//! - `KHR_materials_ior`, where the material has none and the request names an index.
//!
//! A material that two primitives share but that needs two thicknesses is copied: the
//! first primitive keeps it, the others use a copy named after it (the specification
//! gives a material one thickness). The names of the extensions added go into
//! `extensionsUsed`.
//!
//! Everything else in the file survives unchanged: the JSON is edited as a tree
//! (`serde_json` with its key order and every digit kept), not re-serialised through
//! `gltf-json`'s `Root`, which would write every default explicitly (and cannot write a
//! `Volume` whose attenuation distance is its default, infinity); the values written
//! are `gltf-json`'s own types (`ThicknessFactor`, `Ior`). Two more changes follow from
//! the specification:
//! - a material given a non-zero thickness is a volume boundary, on which
//!   `doubleSided` has no effect: a `true` is turned off (the validator warns
//!   otherwise);
//! - a written file carries its resources. As `.gltf`, side-car buffers and images
//!   (read from the input's folder) and a GLB's `BIN` chunk become `data:` URIs. As a
//!   GLB, every buffer and image goes into the one `BIN` chunk, the input's own chunk
//!   first and byte for byte (so a GLB written as a GLB keeps every buffer view), the
//!   others after it at 4-byte boundaries with their views moved along. Without a
//!   folder (an upload) an external image URI is left as it is.

use std::collections::HashMap;
use std::path::Path;

use ::gltf::json as gj;
use base64::Engine as _;
use serde::Serialize;
use serde_json::{Map, Value};

use crate::api::fit::{FitResponse, LensDto};
use crate::api::request::FitRequest;
use crate::error::{Error, Result};
use crate::interrupt::Interrupt;
use crate::mesh::{self, LoadLimits, Mesh};

/// The container a glTF file is written in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Container {
    /// Binary glTF (`.glb`).
    Glb,
    /// glTF JSON (`.gltf`), every buffer embedded as a `data:` URI.
    Gltf,
}

impl Container {
    /// The container a path's extension names (`.glb` or `.gltf`, any case).
    ///
    /// ```
    /// use lensfit::api::gltf::Container;
    /// assert_eq!(Container::for_path("out.GLB".as_ref()).unwrap(), Container::Glb);
    /// assert!(Container::for_path("out.obj".as_ref()).is_err());
    /// ```
    pub fn for_path(path: &Path) -> Result<Container> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("glb") => Ok(Container::Glb),
            Some("gltf") => Ok(Container::Gltf),
            _ => Err(Error::invalid(
                "--write-gltf",
                format!(
                    "{} must end in .glb or .gltf (the container to write)",
                    path.display()
                ),
            )),
        }
    }
}

/// Where a glTF file's side-car resources are read from, and how large one may be.
#[derive(Clone, Copy, Debug)]
pub struct Resources<'a> {
    /// The input file's folder; `None` for bytes without a folder (uploads).
    pub dir: Option<&'a Path>,
    /// Largest side-car file read, in bytes.
    pub max_bytes: u64,
}

impl Resources<'_> {
    /// No folder: buffers must be embedded, external images are left as they are.
    pub const NONE: Resources<'static> = Resources {
        dir: None,
        max_bytes: 0,
    };
}

/// What was written for one primitive.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WrittenPrimitive {
    /// Index of its mesh.
    pub mesh: usize,
    /// Index of the primitive in that mesh.
    pub primitive: usize,
    /// Index of the material it uses in the written file.
    pub material: usize,
    /// The `thicknessFactor` written.
    pub thickness: f64,
    /// The fit of the primitive, in its mesh's own coordinates (the `fit` JSON).
    pub fit: FitResponse,
}

/// A transmissive primitive left as it was: its triangles are no lens (a flat or open
/// sheet, such as a thin-walled window, or nothing but degenerate triangles).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SkippedPrimitive {
    /// Index of its mesh.
    pub mesh: usize,
    /// Index of the primitive in that mesh.
    pub primitive: usize,
    /// Index of its material.
    pub material: usize,
    /// Why it was not fitted (the fit's error message).
    pub reason: String,
}

/// A written glTF file and what went into it.
#[derive(Clone, Debug)]
pub struct Written {
    /// The file.
    pub bytes: Vec<u8>,
    /// What was written, and left as it was.
    pub report: WriteReport,
}

/// What a round trip wrote (the JSON `lensfit fit --write-gltf` prints).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WriteReport {
    /// One entry per transmissive primitive fitted, in mesh order.
    pub primitives: Vec<WrittenPrimitive>,
    /// The transmissive primitives whose triangles are no lens, in mesh order.
    pub skipped: Vec<SkippedPrimitive>,
    /// Materials added because a shared material needed two thicknesses.
    pub added_materials: usize,
}

/// Whether a primitive's fit error means that its triangles are no lens (the
/// primitive is left as it was) rather than that the request or the file is wrong.
fn no_lens(e: &Error) -> bool {
    matches!(
        e,
        Error::Unfittable(_)
            | Error::NoConvergence { .. }
            | Error::NoTriangles(_)
            | Error::EmptyMesh
    )
}

/// `extras.lensfit` of a primitive.
#[derive(Clone, Debug, Serialize)]
pub struct LensfitExtras<'a> {
    /// What wrote it (`lensfit` and its version).
    pub generator: String,
    /// The index of refraction the lenses were fitted for.
    pub ior: f64,
    /// The `thicknessFactor` written to the material.
    pub thickness: f64,
    /// Every domain meets the fit's budget.
    pub meets_budget: bool,
    /// One entry per lens domain.
    pub domains: Vec<ExtrasDomain<'a>>,
}

/// One lens domain in `extras.lensfit`: the `fit` JSON's domain fields that say what
/// the lens is.
#[derive(Clone, Debug, Serialize)]
pub struct ExtrasDomain<'a> {
    /// Domain id.
    pub id: usize,
    /// Triangles of the primitive in it.
    pub triangles: usize,
    /// `lens` or `shell`.
    pub kind: &'a str,
    /// Whether its errors are within the budget.
    pub meets_budget: bool,
    /// Its lens, in the mesh's own coordinates.
    pub lens: &'a LensDto,
}

/// The thickness a fit gives a material: the lenses' thickness, weighted by aperture²
/// when there are several (and by count when every aperture is zero); the largest of
/// them where the material has a thickness texture, which holds each texel's fraction
/// of the factor (`thickness = thicknessFactor × G`). Never negative.
pub fn material_thickness(fit: &FitResponse, textured: bool) -> f64 {
    let lenses = fit.domains.iter().map(|d| &d.lens);
    let weight: f64 = lenses.clone().map(|l| l.aperture * l.aperture).sum();
    let value = if textured {
        lenses.map(|l| l.thickness).fold(0.0, f64::max)
    } else if weight > 0.0 && weight.is_finite() {
        lenses
            .map(|l| l.thickness * l.aperture * l.aperture)
            .sum::<f64>()
            / weight
    } else {
        let n = fit.domains.len().max(1) as f64;
        lenses.map(|l| l.thickness).sum::<f64>() / n
    };
    if value.is_finite() {
        value.max(0.0)
    } else {
        0.0
    }
}

/// Whether material `m` has a `KHR_materials_volume.thicknessTexture`.
fn has_thickness_texture(doc: &Value, m: usize) -> bool {
    doc.get("materials")
        .and_then(|a| a.get(m))
        .and_then(|mat| mat.pointer("/extensions/KHR_materials_volume/thicknessTexture"))
        .is_some()
}

/// Fits every transmissive primitive of the glTF file `bytes` (JSON or GLB) under
/// `request` and writes the file back in `container` (see the module docs).
///
/// A transmissive primitive whose triangles are no lens (flat, open, degenerate) is
/// left as it was and listed in [`WriteReport::skipped`].
///
/// Errors: those of [`mesh::gltf::transmissive_primitives`] and of the fit;
/// [`Error::NoTriangles`] when no triangle primitive is transmissive and
/// [`Error::Unfittable`] when none is a lens (there is no thickness to write; with one
/// transmissive primitive, its own fit error); [`Error::Parse`] for a primitive whose
/// `extras` is not an object; [`Error::Interrupted`] soon after `stop` fires.
pub fn write_lenses(
    bytes: &[u8],
    resources: Resources,
    request: &FitRequest,
    container: Container,
    limits: &LoadLimits,
    stop: &Interrupt,
) -> Result<Written> {
    request.validate()?;
    stop.check()?;
    let primitives = mesh::gltf::transmissive_primitives(bytes, resources.dir, limits)?;
    if primitives.is_empty() {
        return Err(Error::NoTriangles(
            " with a transmissive material (KHR_materials_transmission or \
             KHR_materials_volume): there is no thickness to write",
        ));
    }
    let (json, bin) = mesh::gltf::split_container(bytes)?;
    let mut doc: Value = serde_json::from_slice(json).map_err(|e| malformed(e.to_string()))?;
    let mut used = Vec::new();
    let mut written = Vec::with_capacity(primitives.len());
    let mut skipped = Vec::new();
    // (material, thickness bits) → the material index that carries that thickness.
    let mut carriers: HashMap<(usize, u32), usize> = HashMap::new();
    let mut claimed: HashMap<usize, u32> = HashMap::new();
    let mut added_materials = 0;
    let mut first_refusal: Option<Error> = None;
    for prim in &primitives {
        stop.check()?;
        let fitted = match &prim.geometry {
            Ok(geometry) => match request.fit_domains_until(geometry, stop) {
                Ok((fit, _)) => Ok(fit),
                Err(e) if no_lens(&e) => Err(e),
                Err(e) => return Err(e),
            },
            // The triangles are not a mesh: nothing of the primitive to fit.
            Err(e) => Err(Error::Unfittable(e.to_string())),
        };
        let fit = match fitted {
            Ok(fit) => fit,
            Err(e) => {
                skipped.push(SkippedPrimitive {
                    mesh: prim.mesh,
                    primitive: prim.primitive,
                    material: prim.material,
                    reason: e.to_string(),
                });
                first_refusal.get_or_insert(e);
                continue;
            }
        };
        let thickness = material_thickness(&fit, has_thickness_texture(&doc, prim.material));
        let factor = gj::extensions::material::ThicknessFactor(thickness as f32);
        let bits = factor.0.to_bits();
        let material = match carriers.get(&(prim.material, bits)) {
            Some(&m) => m,
            None => {
                let m = match claimed.get(&prim.material) {
                    None => {
                        claimed.insert(prim.material, bits);
                        prim.material
                    }
                    Some(_) => {
                        added_materials += 1;
                        copy_material(&mut doc, prim.material, added_materials)?
                    }
                };
                let ior = match (request.ior, prim.ior) {
                    (Some(ior), None) => Some(ior),
                    _ => None,
                };
                patch_material(&mut doc, m, factor, ior, &mut used)?;
                carriers.insert((prim.material, bits), m);
                m
            }
        };
        let extras = LensfitExtras {
            generator: concat!("lensfit ", env!("CARGO_PKG_VERSION")).to_string(),
            ior: fit.ior,
            thickness: shortest(factor.0),
            meets_budget: fit.meets_budget,
            domains: fit
                .domains
                .iter()
                .map(|d| ExtrasDomain {
                    id: d.id,
                    triangles: d.triangles,
                    kind: &d.kind,
                    meets_budget: d.meets_budget,
                    lens: &d.lens,
                })
                .collect(),
        };
        patch_primitive(&mut doc, prim, material, to_value(&extras)?)?;
        written.push(WrittenPrimitive {
            mesh: prim.mesh,
            primitive: prim.primitive,
            material,
            thickness: shortest(factor.0),
            fit,
        });
    }
    if written.is_empty() {
        // One primitive (an OBJ or PLY mesh written as glass, say): its own error.
        if let (1, Some(e)) = (skipped.len(), first_refusal) {
            return Err(e);
        }
        let why: Vec<String> = skipped
            .iter()
            .map(|s| {
                format!(
                    "meshes[{}].primitives[{}]: {}",
                    s.mesh, s.primitive, s.reason
                )
            })
            .collect();
        return Err(Error::Unfittable(format!(
            "no transmissive primitive of the glTF file is a lens ({})",
            why.join("; ")
        )));
    }
    add_extensions_used(&mut doc, &used)?;
    let bin = carry_resources(&mut doc, resources, container, bin)?;
    let bytes = match container {
        Container::Glb => {
            let json = serde_json::to_vec(&doc).map_err(|e| malformed(e.to_string()))?;
            mesh::write::glb_container(&json, bin.as_deref())
        }
        Container::Gltf => {
            let mut json = serde_json::to_vec_pretty(&doc).map_err(|e| malformed(e.to_string()))?;
            json.push(b'\n');
            json
        }
    };
    Ok(Written {
        bytes,
        report: WriteReport {
            primitives: written,
            skipped,
            added_materials,
        },
    })
}

/// A mesh without a glTF file of its own (OBJ, PLY) written as a GLB of clear glass
/// ([`mesh::write::write_glass_glb`]: positions as `f32`) with its lenses, fitted on
/// the positions the file stores.
pub fn write_mesh_lenses(
    mesh: &Mesh,
    request: &FitRequest,
    container: Container,
    stop: &Interrupt,
) -> Result<Written> {
    let glb = mesh::write::write_glass_glb(mesh);
    write_lenses(
        &glb,
        Resources::NONE,
        request,
        container,
        &LoadLimits::UNLIMITED,
        stop,
    )
}

/// The round trip of a mesh file as the command line reads it: a glTF file through
/// [`write_lenses`] (side-car files from its folder, each at most `max_file_bytes`),
/// any other mesh (`mesh`, the file as loaded) through [`write_mesh_lenses`].
pub fn write_file_lenses(
    file: &mesh::MeshFile,
    mesh: &Mesh,
    request: &FitRequest,
    container: Container,
    max_file_bytes: u64,
    stop: &Interrupt,
) -> Result<Written> {
    if file.is_gltf() {
        let resources = Resources {
            dir: Some(&file.dir),
            max_bytes: max_file_bytes,
        };
        write_lenses(
            &file.bytes,
            resources,
            request,
            container,
            &LoadLimits::UNLIMITED,
            stop,
        )
    } else {
        write_mesh_lenses(mesh, request, container, stop)
    }
}

/// The `f64` whose shortest decimal form is that of `x`.
fn shortest(x: f32) -> f64 {
    x.to_string().parse().unwrap_or(f64::from(x))
}

fn malformed(message: impl Into<String>) -> Error {
    Error::Parse {
        format: "glTF",
        message: message.into(),
    }
}

/// `value` as JSON; `f32` fields in their shortest decimal form (as the file's own
/// writer would print them), not widened to `f64`'s digits.
fn to_value(value: &impl Serialize) -> Result<Value> {
    serde_json::to_string(value)
        .and_then(|text| serde_json::from_str(&text))
        .map_err(|e| malformed(format!("writing the lenses: {e}")))
}

/// `doc[key]` as an object, created when absent; an error naming `what` when it is
/// something else.
fn object_at<'a>(
    parent: &'a mut Value,
    key: &str,
    what: &str,
) -> Result<&'a mut Map<String, Value>> {
    let Value::Object(map) = parent else {
        return Err(malformed(format!("{what}: the parent is not an object")));
    };
    map.entry(key.to_string())
        .or_insert_with(|| Value::Object(Map::new()))
        .as_object_mut()
        .ok_or_else(|| malformed(format!("{what}.{key} is not an object")))
}

fn array_item<'a>(doc: &'a mut Value, key: &str, index: usize) -> Result<&'a mut Value> {
    doc.get_mut(key)
        .and_then(Value::as_array_mut)
        .and_then(|a| a.get_mut(index))
        .ok_or_else(|| malformed(format!("{key}[{index}] does not exist")))
}

/// Appends a copy of material `m` (its name suffixed with `#n`) and answers its index.
fn copy_material(doc: &mut Value, m: usize, n: usize) -> Result<usize> {
    let mut copy = array_item(doc, "materials", m)?.clone();
    if let Some(obj) = copy.as_object_mut() {
        let name = obj
            .get("name")
            .and_then(Value::as_str)
            .map_or_else(|| format!("material {m}"), str::to_string);
        obj.insert("name".into(), Value::String(format!("{name} #{n}")));
    }
    let materials = doc
        .get_mut("materials")
        .and_then(Value::as_array_mut)
        .ok_or_else(|| malformed("materials is not an array"))?;
    materials.push(copy);
    Ok(materials.len() - 1)
}

fn patch_material(
    doc: &mut Value,
    m: usize,
    thickness: gj::extensions::material::ThicknessFactor,
    ior: Option<f64>,
    used: &mut Vec<&'static str>,
) -> Result<()> {
    let what = format!("materials[{m}]");
    let material = array_item(doc, "materials", m)?;
    let extensions = object_at(material, "extensions", &what)?;
    let factor = to_value(&thickness)?;
    extensions
        .entry("KHR_materials_volume")
        .or_insert_with(|| Value::Object(Map::new()))
        .as_object_mut()
        .ok_or_else(|| {
            malformed(format!(
                "{what}.extensions.KHR_materials_volume is not an object"
            ))
        })?
        .insert("thicknessFactor".into(), factor);
    used.push("KHR_materials_volume");
    if let Some(ior) = ior
        && !extensions.contains_key("KHR_materials_ior")
    {
        extensions.insert(
            "KHR_materials_ior".into(),
            to_value(&mesh::write::ior_extension(ior))?,
        );
        used.push("KHR_materials_ior");
    }
    // A volume boundary is one-sided: `doubleSided` has no effect on it, and the
    // specification (and its validator) want it off where the thickness is not 0.
    if thickness.0 > 0.0
        && let Some(obj) = array_item(doc, "materials", m)?.as_object_mut()
        && obj.get("doubleSided") == Some(&Value::Bool(true))
    {
        obj.insert("doubleSided".into(), Value::Bool(false));
    }
    Ok(())
}

fn patch_primitive(
    doc: &mut Value,
    prim: &mesh::gltf::TransmissivePrimitive,
    material: usize,
    extras: Value,
) -> Result<()> {
    let what = format!("meshes[{}].primitives[{}]", prim.mesh, prim.primitive);
    let primitive = array_item(doc, "meshes", prim.mesh)?
        .get_mut("primitives")
        .and_then(Value::as_array_mut)
        .and_then(|p| p.get_mut(prim.primitive))
        .ok_or_else(|| malformed(format!("{what} does not exist")))?;
    if material != prim.material
        && let Some(obj) = primitive.as_object_mut()
    {
        obj.insert("material".into(), Value::from(material));
    }
    object_at(primitive, "extras", &what)?.insert("lensfit".into(), extras);
    Ok(())
}

fn add_extensions_used(doc: &mut Value, used: &[&'static str]) -> Result<()> {
    let Value::Object(root) = doc else {
        return Err(malformed("the glTF JSON is not an object"));
    };
    let list = root
        .entry("extensionsUsed")
        .or_insert_with(|| Value::Array(Vec::new()))
        .as_array_mut()
        .ok_or_else(|| malformed("extensionsUsed is not an array"))?;
    for name in used {
        if !list.iter().any(|v| v.as_str() == Some(name)) {
            list.push(Value::String((*name).to_string()));
        }
    }
    Ok(())
}

fn data_uri(mime: &str, bytes: &[u8]) -> Value {
    Value::String(format!(
        "data:{mime};base64,{}",
        base64::engine::general_purpose::STANDARD.encode(bytes)
    ))
}

/// The media type of an image by its first bytes.
fn image_mime(bytes: &[u8]) -> &'static str {
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        "image/png"
    } else if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        "image/jpeg"
    } else if bytes.len() >= 12 && &bytes[0..4] == b"RIFF" && &bytes[8..12] == b"WEBP" {
        "image/webp"
    } else if bytes.starts_with(b"\xABKTX 20\xBB") {
        "image/ktx2"
    } else {
        "application/octet-stream"
    }
}

/// The bytes a buffer or image names by its `uri`: a `data:` URI decoded (base64
/// only), a side-car file read from the input's folder; `None` without a `uri`, for a
/// URI of another kind, or for a side-car file without a folder (uploads).
fn uri_bytes(obj: &Map<String, Value>, resources: Resources) -> Result<Option<Vec<u8>>> {
    let Some(uri) = obj.get("uri").and_then(Value::as_str) else {
        return Ok(None);
    };
    if let Some(rest) = uri.strip_prefix("data:") {
        let Some((_, payload)) = rest.split_once(";base64,") else {
            return Ok(None);
        };
        return base64::engine::general_purpose::STANDARD
            .decode(payload)
            .map(Some)
            .map_err(|e| malformed(format!("a data: URI is not base64: {e}")));
    }
    match resources.dir {
        Some(dir) => mesh::gltf::read_sidecar(dir, uri, resources.max_bytes).map(Some),
        None => Ok(None),
    }
}

/// The written file carries its resources (see the module docs): for `.gltf`, every
/// side-car buffer and image and a GLB's `BIN` chunk become `data:` URIs; for a GLB,
/// every buffer and image with bytes to read goes into the one `BIN` chunk (the
/// input's own chunk first and unchanged, so a GLB's buffer views keep their
/// offsets), as the specification wants of a GLB. Answers the `BIN` chunk to write.
fn carry_resources(
    doc: &mut Value,
    resources: Resources,
    container: Container,
    bin: Option<&[u8]>,
) -> Result<Option<Vec<u8>>> {
    match container {
        Container::Gltf => {
            embed_as_data_uris(doc, resources, bin)?;
            Ok(None)
        }
        Container::Glb => pack_into_bin(doc, resources, bin),
    }
}

fn embed_as_data_uris(doc: &mut Value, resources: Resources, bin: Option<&[u8]>) -> Result<()> {
    for (key, is_image) in [("buffers", false), ("images", true)] {
        let Some(items) = doc.get_mut(key).and_then(Value::as_array_mut) else {
            continue;
        };
        for (i, item) in items.iter_mut().enumerate() {
            let Some(obj) = item.as_object_mut() else {
                continue;
            };
            let bytes = match obj.get("uri").and_then(Value::as_str) {
                Some(uri) if uri.starts_with("data:") => continue,
                Some(_) => uri_bytes(obj, resources)?,
                // The GLB `BIN` chunk, which may be padded past the buffer's length.
                None if !is_image && i == 0 => bin.map(|bin| {
                    let len = obj
                        .get("byteLength")
                        .and_then(Value::as_u64)
                        .map_or(bin.len(), |n| (n as usize).min(bin.len()));
                    bin[..len].to_vec()
                }),
                None => None,
            };
            if let Some(bytes) = bytes {
                let mime = if is_image {
                    image_mime(&bytes)
                } else {
                    "application/octet-stream"
                };
                obj.insert("uri".into(), data_uri(mime, &bytes));
            }
        }
    }
    Ok(())
}

/// Appends `bytes` to `out` at a 4-byte boundary (every component type's alignment)
/// and answers where they start.
fn append_aligned(out: &mut Vec<u8>, bytes: &[u8]) -> usize {
    out.resize(out.len().next_multiple_of(4), 0);
    let at = out.len();
    out.extend_from_slice(bytes);
    at
}

fn pack_into_bin(
    doc: &mut Value,
    resources: Resources,
    bin: Option<&[u8]>,
) -> Result<Option<Vec<u8>>> {
    // Each buffer's bytes, or None where it stays as it is (an unread side-car file).
    let buffers: Vec<Value> = doc
        .get("buffers")
        .and_then(Value::as_array)
        .cloned()
        .unwrap_or_default();
    let mut packed: Vec<Option<Vec<u8>>> = Vec::with_capacity(buffers.len());
    for buffer in &buffers {
        let Some(obj) = buffer.as_object() else {
            packed.push(None);
            continue;
        };
        // Without a `uri`: the BIN chunk itself (kept in place) or nothing to read.
        packed.push(if obj.contains_key("uri") {
            uri_bytes(obj, resources)?
        } else {
            None
        });
    }
    let images_to_pack = doc
        .get("images")
        .and_then(Value::as_array)
        .is_some_and(|a| a.iter().any(|im| im.get("uri").is_some()));
    if packed.iter().all(Option::is_none) && !images_to_pack {
        return Ok(bin.map(<[u8]>::to_vec));
    }
    let keeps_chunk = bin.is_some() && buffers.first().is_some_and(|b| b.get("uri").is_none());
    let mut out: Vec<u8> = if keeps_chunk {
        let declared = buffers
            .first()
            .and_then(|b| b.get("byteLength"))
            .and_then(Value::as_u64)
            .unwrap_or(0) as usize;
        bin.map(|b| b[..declared.min(b.len())].to_vec())
            .unwrap_or_default()
    } else {
        Vec::new()
    };
    // Old buffer index → (new index, offset added to its views).
    let mut remap: Vec<Option<(usize, usize)>> = vec![None; buffers.len()];
    let mut kept: Vec<Value> = Vec::new();
    let mut chunk_buffer = if keeps_chunk {
        remap[0] = Some((0, 0));
        buffers.first().cloned()
    } else {
        None
    };
    for (i, bytes) in packed.iter().enumerate() {
        if let Some(bytes) = bytes {
            let at = append_aligned(&mut out, bytes);
            remap[i] = Some((0, at));
            if chunk_buffer.is_none() {
                // The first buffer packed lends its other members to the chunk's.
                let mut b = buffers.get(i).cloned().unwrap_or(Value::Object(Map::new()));
                if let Some(obj) = b.as_object_mut() {
                    obj.remove("uri");
                }
                chunk_buffer = Some(b);
            }
        }
    }
    for (i, buffer) in buffers.iter().enumerate() {
        if remap[i].is_none() {
            kept.push(buffer.clone());
            remap[i] = Some((kept.len(), 0)); // after the chunk's buffer
        }
    }
    // Images with bytes: into the chunk, each through a new buffer view.
    let mut new_views = Vec::new();
    let view_count = doc
        .get("bufferViews")
        .and_then(Value::as_array)
        .map_or(0, Vec::len);
    if let Some(images) = doc.get_mut("images").and_then(Value::as_array_mut) {
        for image in images.iter_mut() {
            let Some(obj) = image.as_object_mut() else {
                continue;
            };
            let Some(bytes) = uri_bytes(obj, resources)? else {
                continue;
            };
            let at = append_aligned(&mut out, &bytes);
            obj.remove("uri");
            obj.insert(
                "bufferView".into(),
                Value::from(view_count + new_views.len()),
            );
            obj.insert("mimeType".into(), Value::from(image_mime(&bytes)));
            new_views.push(serde_json::json!({
                "buffer": 0, "byteOffset": at, "byteLength": bytes.len()
            }));
        }
    }
    if let Some(views) = doc.get_mut("bufferViews").and_then(Value::as_array_mut) {
        for view in views.iter_mut() {
            let Some(obj) = view.as_object_mut() else {
                continue;
            };
            let old = obj.get("buffer").and_then(Value::as_u64).unwrap_or(0) as usize;
            let Some(&Some((index, offset))) = remap.get(old) else {
                continue;
            };
            obj.insert("buffer".into(), Value::from(index));
            if offset > 0 {
                let was = obj.get("byteOffset").and_then(Value::as_u64).unwrap_or(0);
                obj.insert("byteOffset".into(), Value::from(was + offset as u64));
            }
        }
        views.extend(new_views);
    } else if !new_views.is_empty()
        && let Value::Object(root) = doc
    {
        root.insert("bufferViews".into(), Value::Array(new_views));
    }
    let mut chunk_buffer = chunk_buffer.unwrap_or(Value::Object(Map::new()));
    if let Some(obj) = chunk_buffer.as_object_mut() {
        obj.insert("byteLength".into(), Value::from(out.len()));
    }
    let mut all = vec![chunk_buffer];
    all.extend(kept);
    if let Value::Object(root) = doc {
        root.insert("buffers".into(), Value::Array(all));
    }
    Ok(Some(out))
}
