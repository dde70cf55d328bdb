//! Scenes: the serde DTO of the scene JSON (DESIGN.md) and the validated [`Scene`] it is
//! lifted into by hand.
//!
//! Owns: parsing scene JSON ([`SceneDto`]), validating every field into plain math types
//! ([`Scene`], [`CameraSpec`], [`Object`], [`Shape`], [`Material`], [`EnvironmentSpec`]),
//! the refraction model names ([`RefractionModel`]), the size limits ([`SceneLimits`]) and
//! resolving file references through a caller-supplied [`Resolver`]. Only a validated
//! [`Scene`] reaches the renderer; its fields are private so that it cannot be built
//! without the checks ([`Scene::new`] runs them on hand-built parts).
//!
//! File references (cube faces, equirect images, mesh paths) are resolved by the caller's
//! [`Resolver`]: the caller decides what a path means. [`Scene::load_path`] passes a
//! [`DirResolver`] rooted at the scene file's folder (the CLI passes its own resolver over
//! one, which memory-maps OBJ files); the HTTP server passes [`RefuseFiles`], so no request
//! can read the server's files. Embedded data (`obj` text, base64 images and glTF) needs
//! no resolver.
//!
//! Contact points: [`crate::render`] renders a [`Scene`]; the ground-truth tracer builds its
//! own scene from [`Scene::objects`]; the environment images stay encoded bytes here and are
//! decoded by [`crate::envmap`] when a frame is prepared.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::Deserialize;

use crate::decompose::Budget;
use crate::error::{Error, Result};
use crate::math::Mat3;
use crate::math::Vec3;
use crate::mesh::{self, Mesh, NormalMode};

// ------------------------------------------------------------------------------------------------
// The DTO: exactly the JSON of DESIGN.md, plus optional extras with defaults.
// ------------------------------------------------------------------------------------------------

/// The scene JSON as written (DESIGN.md, "Scene"). Unknown fields are errors, so a typo
/// does not silently fall back to a default.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneDto {
    /// The pinhole camera.
    pub camera: CameraDto,
    /// The environment; the built-in `grid` when absent.
    #[serde(default, deserialize_with = "present")]
    pub environment: Option<EnvironmentDto>,
    /// The objects, in any order.
    #[serde(default)]
    pub objects: Vec<ObjectDto>,
    /// The refraction model's name (`none`, `kay-greenberg`, `single-interface`,
    /// `paraxial-lens`, `exact-lens`, `ray-traced`); `paraxial-lens` when absent.
    #[serde(default, deserialize_with = "present")]
    pub refraction: Option<String>,
    /// Fresnel reflection at the glass (`false`: always refract, reflect only under total
    /// internal reflection).
    #[serde(default, deserialize_with = "present")]
    pub fresnel: Option<bool>,
    /// Filter environment look-ups over each sample's footprint (mip levels), so that a
    /// minifying lens does not alias; `true` when absent. `ray-traced` never filters.
    #[serde(default, deserialize_with = "present")]
    pub prefilter: Option<bool>,
    /// Samples per pixel (stratified, deterministic); 1 when absent.
    #[serde(default, deserialize_with = "present")]
    pub spp: Option<i64>,
    /// Directional lights for the Phong terms; a default key light when absent.
    #[serde(default, deserialize_with = "present")]
    pub lights: Option<Vec<LightDto>>,
    /// Ambient light (linear RGB) for the Phong terms; `[0.1, 0.1, 0.1]` when absent.
    #[serde(default, deserialize_with = "present")]
    pub ambient: Option<[f64; 3]>,
    /// Bound on the surface interactions of a `ray-traced` path; 16 when absent.
    #[serde(default, deserialize_with = "present")]
    pub max_depth: Option<i64>,
}

/// An optional field's value: absent is `None` (by `#[serde(default)]`), and a present
/// value must be one, so `null` is a type error like any other wrong type rather than a
/// silent default.
fn present<'de, D, T>(d: D) -> std::result::Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    T::deserialize(d).map(Some)
}

/// The camera as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDto {
    /// Eye position.
    pub position: [f64; 3],
    /// Point the camera looks at.
    pub look_at: [f64; 3],
    /// Up hint; `[0, 1, 0]` when absent.
    #[serde(default, deserialize_with = "present")]
    pub up: Option<[f64; 3]>,
    /// Vertical field of view in degrees, in (0, 180).
    pub fov_y_deg: f64,
    /// Image width in pixels.
    pub width: i64,
    /// Image height in pixels.
    pub height: i64,
}

/// The environment as written, tagged by `kind`.
#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum EnvironmentDto {
    /// The built-in procedural grid.
    Grid {
        /// Face resolution in texels; 256 when absent.
        #[serde(default, deserialize_with = "present")]
        resolution: Option<i64>,
    },
    /// Six cube faces, each a base64 PNG/JPEG/HDR/EXR (optionally as a `data:` URI) or a file path.
    Cube {
        /// The faces `px nx py ny pz nz`.
        faces: CubeFacesDto,
    },
    /// A latitude–longitude image, base64 or a file path.
    Equirect {
        /// The image.
        image: String,
    },
    /// The paper's reflection map: six 90° views rendered from each translucent object's
    /// centre without that object.
    Scene {
        /// Face resolution of the rendered views; 256 when absent.
        #[serde(default, deserialize_with = "present")]
        resolution: Option<i64>,
        /// What the views see behind the opaque objects; the `grid` when absent.
        #[serde(default, deserialize_with = "present")]
        background: Option<Box<EnvironmentDto>>,
    },
}

/// The six cube faces as written (OpenGL order and orientation).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CubeFacesDto {
    /// +X.
    pub px: String,
    /// −X.
    pub nx: String,
    /// +Y.
    pub py: String,
    /// −Y.
    pub ny: String,
    /// +Z.
    pub pz: String,
    /// −Z.
    pub nz: String,
}

/// One object as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectDto {
    /// Its shape.
    pub shape: ShapeDto,
    /// Its material; glass of index 1.5 (or the mesh file's index) when absent.
    #[serde(default, deserialize_with = "present")]
    pub material: Option<MaterialDto>,
}

/// A shape as written: `{"sphere": {…}}`, `{"lens": {…}}` or `{"mesh": {…}}`.
#[derive(Clone, Debug, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum ShapeDto {
    /// A sphere.
    Sphere {
        /// Centre.
        center: [f64; 3],
        /// Radius, > 0.
        radius: f64,
    },
    /// The solid bounded by two spherical caps and a cylinder of radius `aperture`.
    Lens {
        /// Curvature of cap 1 (met first by light travelling along `axis`).
        rho1: f64,
        /// Curvature of cap 2.
        rho2: f64,
        /// Distance between the vertices, > 0.
        thickness: f64,
        /// Radius of the rim cylinder, > 0.
        aperture: f64,
        /// Midpoint between the vertices.
        center: [f64; 3],
        /// From vertex 1 to vertex 2 (normalised here).
        axis: [f64; 3],
    },
    /// A triangle mesh.
    Mesh(MeshDto),
}

/// A mesh shape as written: exactly one of `obj`, `gltf_base64`, `path`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshDto {
    /// OBJ text.
    #[serde(default, deserialize_with = "present")]
    pub obj: Option<String>,
    /// A glTF (JSON with embedded buffers) or GLB file, base64.
    #[serde(default, deserialize_with = "present")]
    pub gltf_base64: Option<String>,
    /// A file path, relative to the scene file (CLI only).
    #[serde(default, deserialize_with = "present")]
    pub path: Option<String>,
    /// Uniform scale applied to the positions before `translate`; 1 when absent.
    #[serde(default, deserialize_with = "present")]
    pub scale: Option<f64>,
    /// Translation applied after `scale`; none when absent.
    #[serde(default, deserialize_with = "present")]
    pub translate: Option<[f64; 3]>,
    /// `"smooth"` (the default: the file's normals, else smooth normals that keep
    /// creases) or `"faceted"`.
    #[serde(default, deserialize_with = "present")]
    pub normals: Option<String>,
    /// Split the mesh into lens domains under this budget for the lens models (one
    /// fitted lens when absent).
    #[serde(default, deserialize_with = "present")]
    pub domains: Option<DomainsDto>,
}

/// A lens-domain budget as written: the `lensfit fit` flags of the same names, each
/// defaulting as there.
#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DomainsDto {
    /// Optical tolerance, radians.
    #[serde(default, deserialize_with = "present")]
    pub tolerance: Option<f64>,
    /// Geometric tolerance, a fraction of the mesh's size.
    #[serde(default, deserialize_with = "present")]
    pub geometric_tolerance: Option<f64>,
    /// Most domains.
    #[serde(default, deserialize_with = "present")]
    pub max_domains: Option<usize>,
}

/// A material as written: `{"glass": {…}}` or `{"opaque": {…}}`.
#[derive(Clone, Debug, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum MaterialDto {
    /// A dielectric.
    Glass(GlassDto),
    /// A Phong-shaded opaque surface.
    Opaque(OpaqueDto),
}

/// Glass as written. Every field but `ior` is an extension with a default that renders
/// pure refraction.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GlassDto {
    /// Index of refraction; the mesh file's index or 1.5 when absent.
    #[serde(default, deserialize_with = "present")]
    pub ior: Option<f64>,
    /// Linear RGB filter applied to transmitted light; white when absent.
    #[serde(default, deserialize_with = "present")]
    pub tint: Option<[f64; 3]>,
    /// Eq. 9's diffuse coefficient `dc`; 0 when absent.
    #[serde(default, deserialize_with = "present")]
    pub diffuse: Option<f64>,
    /// Diffuse albedo (linear RGB) of the glass surface; white when absent.
    #[serde(default, deserialize_with = "present")]
    pub color: Option<[f64; 3]>,
    /// Eq. 9's specular coefficient; 0 when absent.
    #[serde(default, deserialize_with = "present")]
    pub specular: Option<f64>,
    /// Phong exponent of the specular term; 64 when absent.
    #[serde(default, deserialize_with = "present")]
    pub shininess: Option<f64>,
    /// Parameters of the Kay–Greenberg transparency model.
    #[serde(default, deserialize_with = "present")]
    pub kay_greenberg: Option<KayGreenbergDto>,
}

/// Kay–Greenberg parameters as written: `k = kmin + (kmax − kmin)(1 − (1 − z_n)^m)`.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KayGreenbergDto {
    /// Transparency at the silhouette, in [0, 1].
    #[serde(default, deserialize_with = "present")]
    pub kmin: Option<f64>,
    /// Transparency facing the viewer, in [0, 1].
    #[serde(default, deserialize_with = "present")]
    pub kmax: Option<f64>,
    /// Exponent, > 0 (2–3 in the paper).
    #[serde(default, deserialize_with = "present")]
    pub m: Option<f64>,
}

/// An opaque material as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpaqueDto {
    /// Diffuse albedo, linear RGB.
    pub color: [f64; 3],
    /// Specular coefficient; 0.3 when absent.
    #[serde(default, deserialize_with = "present")]
    pub specular: Option<f64>,
    /// Phong exponent; 32 when absent.
    #[serde(default, deserialize_with = "present")]
    pub shininess: Option<f64>,
}

/// A directional light as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightDto {
    /// Direction toward the light (normalised here).
    pub direction: [f64; 3],
    /// Linear RGB intensity; white when absent.
    #[serde(default, deserialize_with = "present")]
    pub color: Option<[f64; 3]>,
}

// ------------------------------------------------------------------------------------------------
// Limits and resolvers.
// ------------------------------------------------------------------------------------------------

/// Size limits a scene must respect, checked before anything is built for it: each
/// bounds what a stage of the render allocates (pixels the frame, triangles the
/// tessellation and the z-buffer's geometry, texels the environment maps). The CLI uses
/// [`SceneLimits::default`]; a service sets tighter ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SceneLimits {
    /// Largest `width × height`.
    pub max_pixels: u64,
    /// Largest `spp`.
    pub max_spp: u32,
    /// Largest `width × height × spp`.
    pub max_samples: u64,
    /// Most objects.
    pub max_objects: usize,
    /// Most triangles over all meshes and the tessellations of the spheres and lenses
    /// (at [`crate::render::DEFAULT_TESSELLATION`]: a thick, narrow lens takes many rim
    /// bands).
    pub max_triangles: usize,
    /// Largest face resolution of a cube map: a generated one (`grid`, `scene`) or a
    /// given face; an equirectangular image may be 4 times as wide and twice as tall.
    pub max_env_resolution: u32,
    /// Most texels of all the environment maps a render builds (the background, a
    /// `scene` map per glass object, an equirectangular image's filtering cube), mip
    /// levels included.
    pub max_env_texels: u64,
    /// Largest `max_depth`.
    pub max_depth: u32,
    /// Largest `max_domains` of a mesh's lens domains.
    pub max_domains: usize,
}

impl Default for SceneLimits {
    /// Limits for the command line, each keeping its stage within about a gigabyte:
    /// 8192 × 4096 pixels, 4096 spp, 2³⁴ samples, 4096 objects, 2²² triangles, 2048²
    /// cube faces, 2²⁶ environment texels, depth 64, 1024 lens domains per mesh.
    fn default() -> Self {
        SceneLimits {
            max_pixels: 8192 * 4096,
            max_spp: 4096,
            max_samples: 1 << 34,
            max_objects: 4096,
            max_triangles: 1 << 22,
            max_env_resolution: 2048,
            max_env_texels: 1 << 26,
            max_depth: 64,
            max_domains: 1024,
        }
    }
}

/// The largest magnitude of a scene coordinate or length: beyond it, the distances and
/// products the renderer forms (the near plane, the camera's extent) could overflow.
pub const MAX_COORDINATE: f64 = 1e15;

/// The range of a glass's index of refraction.
pub const IOR_RANGE: (f64, f64) = (0.01, 100.0);

/// Turns a file reference found in a scene into bytes.
///
/// Implemented for closures `Fn(&str) -> Result<Vec<u8>>`, so a caller can decide what a
/// path means:
///
/// ```
/// use lensfit::render::scene::{Resolver, RefuseFiles};
/// let refuse = RefuseFiles;
/// assert!(refuse.resolve("/etc/passwd").is_err());
/// let fixed = |path: &str| -> lensfit::Result<Vec<u8>> { Ok(path.as_bytes().to_vec()) };
/// assert_eq!(&*fixed.resolve("ab").unwrap(), b"ab");
/// ```
pub trait Resolver {
    /// The bytes of the file `path` names.
    fn resolve(&self, path: &str) -> Result<FileBytes>;
}

impl<F: Fn(&str) -> Result<Vec<u8>>> Resolver for F {
    fn resolve(&self, path: &str) -> Result<FileBytes> {
        self(path).map(FileBytes::from)
    }
}

/// The bytes of a file a [`Resolver`] found: a buffer it read, or bytes held by something
/// else for as long as this value lives (the CLI hands back OBJ files memory-mapped, so
/// that a mesh is parsed without being copied first). Dereferences to `[u8]`.
///
/// ```
/// use lensfit::render::scene::FileBytes;
/// let read = FileBytes::from(b"v 0 0 0".to_vec());
/// let held = FileBytes::held(b"v 0 0 0");
/// assert_eq!(&*read, &*held);
/// assert_eq!(held.into_vec(), b"v 0 0 0");
/// ```
pub struct FileBytes(Repr);

enum Repr {
    Owned(Vec<u8>),
    Held(Box<dyn AsRef<[u8]>>),
}

impl FileBytes {
    /// Bytes that `owner` holds (a memory map, a shared buffer), kept until this value is
    /// dropped.
    pub fn held(owner: impl AsRef<[u8]> + 'static) -> FileBytes {
        FileBytes(Repr::Held(Box::new(owner)))
    }

    /// The bytes as a buffer of their own: the buffer itself when they were read, a copy
    /// when they are held elsewhere.
    pub fn into_vec(self) -> Vec<u8> {
        match self.0 {
            Repr::Owned(v) => v,
            Repr::Held(owner) => (*owner).as_ref().to_vec(),
        }
    }
}

impl From<Vec<u8>> for FileBytes {
    fn from(bytes: Vec<u8>) -> FileBytes {
        FileBytes(Repr::Owned(bytes))
    }
}

impl std::ops::Deref for FileBytes {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        match &self.0 {
            Repr::Owned(v) => v,
            Repr::Held(owner) => (**owner).as_ref(),
        }
    }
}

impl std::fmt::Debug for FileBytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let how = match self.0 {
            Repr::Owned(_) => "read",
            Repr::Held(_) => "held",
        };
        write!(f, "FileBytes({} bytes, {how})", self.len())
    }
}

/// A resolver that refuses every path with [`Error::FileRefused`]: what a service passes.
#[derive(Clone, Copy, Debug, Default)]
pub struct RefuseFiles;

impl Resolver for RefuseFiles {
    fn resolve(&self, path: &str) -> Result<FileBytes> {
        Err(Error::FileRefused {
            path: path.to_owned(),
        })
    }
}

/// A resolver that reads files relative to a folder (absolute paths as given): what
/// [`Scene::load_path`] passes, rooted at the scene file's folder. Besides the read of the
/// scene file itself ([`Scene::load_path_with`]), this is the only place in the scene
/// module that touches the file system.
#[derive(Clone, Debug)]
pub struct DirResolver {
    base: PathBuf,
}

impl DirResolver {
    /// Resolves relative paths against `base`.
    pub fn new(base: impl Into<PathBuf>) -> DirResolver {
        DirResolver { base: base.into() }
    }

    /// Resolves the paths in the scene file `scene` against its folder.
    pub fn for_scene(scene: &Path) -> DirResolver {
        DirResolver::new(scene.parent().unwrap_or_else(|| Path::new(".")))
    }

    /// The file `path` names: `path` under the base folder, or `path` itself when absolute.
    pub fn file(&self, path: &str) -> PathBuf {
        self.base.join(path)
    }
}

impl Resolver for DirResolver {
    /// Reads the regular file `path` names, at most [`crate::files::DEFAULT_MAX_BYTES`]
    /// (see [`crate::files::read_regular`]).
    fn resolve(&self, path: &str) -> Result<FileBytes> {
        crate::files::read_regular(&self.file(path), crate::files::DEFAULT_MAX_BYTES)
            .map(FileBytes::from)
    }
}

// ------------------------------------------------------------------------------------------------
// The validated scene.
// ------------------------------------------------------------------------------------------------

/// A refraction model, cheapest first (DESIGN.md, "Refraction models").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum RefractionModel {
    /// No refraction: glass shows the environment straight through.
    None,
    /// Kay–Greenberg transparency (Sec. 2): no bending, transparency from the normal.
    KayGreenberg,
    /// Refract at the front face only.
    SingleInterface,
    /// The paper's model: eq. 8's `S'` through each fitted lens (Blinn–Newell).
    ParaxialLens,
    /// Exact Snell through the fitted lenses.
    ExactLens,
    /// Exact Snell through the object itself, with bounces and TIR: the ground truth.
    RayTraced,
}

impl RefractionModel {
    /// Every model, cheapest first.
    pub const ALL: [RefractionModel; 6] = [
        RefractionModel::None,
        RefractionModel::KayGreenberg,
        RefractionModel::SingleInterface,
        RefractionModel::ParaxialLens,
        RefractionModel::ExactLens,
        RefractionModel::RayTraced,
    ];

    /// The model's name in scene JSON and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            RefractionModel::None => "none",
            RefractionModel::KayGreenberg => "kay-greenberg",
            RefractionModel::SingleInterface => "single-interface",
            RefractionModel::ParaxialLens => "paraxial-lens",
            RefractionModel::ExactLens => "exact-lens",
            RefractionModel::RayTraced => "ray-traced",
        }
    }

    /// The model a name denotes.
    ///
    /// ```
    /// use lensfit::render::scene::RefractionModel;
    /// assert_eq!(RefractionModel::from_name("exact-lens").unwrap(), RefractionModel::ExactLens);
    /// assert!(RefractionModel::from_name("fast").is_err());
    /// ```
    pub fn from_name(name: &str) -> Result<RefractionModel> {
        if let Some(m) = RefractionModel::ALL.iter().find(|m| m.name() == name) {
            return Ok(*m);
        }
        let known: Vec<&str> = RefractionModel::ALL.iter().map(|m| m.name()).collect();
        let hint = if name == "auto" {
            " (`auto`, the cheapest model within a measured error budget, is not available: name a model)"
        } else {
            ""
        };
        Err(Error::invalid(
            "refraction",
            format!(
                "unknown model {name:?}{hint}; known models: {}",
                known.join(", ")
            ),
        ))
    }
}

impl std::fmt::Display for RefractionModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for RefractionModel {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        RefractionModel::from_name(s)
    }
}

/// A validated pinhole camera: finite, `position ≠ look_at`, `up` not parallel to the view
/// direction, `fov_y_deg` in (0, 180), `width, height ≥ 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraSpec {
    /// Eye position.
    pub position: Vec3,
    /// Point looked at.
    pub look_at: Vec3,
    /// Up hint (unit).
    pub up: Vec3,
    /// Vertical field of view in degrees.
    pub fov_y_deg: f64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

/// A validated environment description. Images stay encoded (PNG, JPEG, HDR or EXR bytes) until
/// a frame is prepared.
#[derive(Clone, Debug, PartialEq)]
pub enum EnvironmentSpec {
    /// The procedural grid at a face resolution.
    Grid {
        /// Texels per face edge.
        resolution: u32,
    },
    /// Six encoded faces `px nx py ny pz nz`.
    Cube {
        /// The faces' bytes.
        faces: Arc<[Vec<u8>; 6]>,
    },
    /// An encoded latitude–longitude image.
    Equirect {
        /// The image's bytes.
        image: Arc<Vec<u8>>,
    },
    /// Six views rendered from each translucent object's centre.
    Scene {
        /// Texels per face edge.
        resolution: u32,
        /// What the views see behind the opaque objects (never itself `Scene`).
        background: Box<EnvironmentSpec>,
    },
}

/// A sphere.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SphereShape {
    /// Centre.
    pub center: Vec3,
    /// Radius.
    pub radius: f64,
}

/// The solid bounded by two spherical caps and a cylinder of radius `aperture` about the
/// axis, `center` midway between the vertices, `axis` from vertex 1 to vertex 2.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LensShape {
    /// Curvature of cap 1.
    pub rho1: f64,
    /// Curvature of cap 2.
    pub rho2: f64,
    /// Distance between the vertices.
    pub thickness: f64,
    /// Rim radius.
    pub aperture: f64,
    /// Midpoint between the vertices.
    pub center: Vec3,
    /// Unit axis from vertex 1 to vertex 2.
    pub axis: Vec3,
}

impl LensShape {
    /// Vertex 1 (world).
    pub fn vertex1(&self) -> Vec3 {
        self.center - self.axis * (0.5 * self.thickness)
    }

    /// Vertex 2 (world).
    pub fn vertex2(&self) -> Vec3 {
        self.center + self.axis * (0.5 * self.thickness)
    }

    /// Thickness at the rim: `thickness + sag(rho2, aperture) − sag(rho1, aperture)`, with
    /// the stable sag `ρh²/(1 + √(1 − ρ²h²))`; `None` when a cap's sphere is smaller than
    /// the aperture.
    pub fn edge_thickness(&self) -> Option<f64> {
        let s1 = sag(self.rho1, self.aperture)?;
        let s2 = sag(self.rho2, self.aperture)?;
        Some(self.thickness + s2 - s1)
    }
}

/// Sag of a spherical cap of curvature `rho` at height `h` (signed along the axis, the
/// same sign as `rho`), `None` when `|rho·h| > 1`.
pub fn sag(rho: f64, h: f64) -> Option<f64> {
    let x = rho * h;
    let disc = 1.0 - x * x;
    (disc >= 0.0).then(|| rho * h * h / (1.0 + disc.sqrt()))
}

/// A mesh shape: the validated mesh, already scaled and translated into the world.
#[derive(Clone, Debug)]
pub struct MeshShape {
    /// The mesh (world coordinates).
    pub mesh: Arc<Mesh>,
    /// How its shading normals are made ([`NormalMode::Auto`] or [`NormalMode::Faceted`]).
    pub normals: NormalMode,
    /// Under the lens models, split it into lens domains under this budget
    /// ([`crate::decompose`]); `None` fits it with one lens.
    pub domains: Option<Budget>,
}

/// A validated shape.
#[derive(Clone, Debug)]
pub enum Shape {
    /// A sphere.
    Sphere(SphereShape),
    /// An analytic lens.
    Lens(LensShape),
    /// A triangle mesh.
    Mesh(MeshShape),
}

/// Kay–Greenberg transparency `k = kmin + (kmax − kmin)(1 − (1 − z_n)^m)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KayGreenberg {
    /// Transparency at the silhouette.
    pub kmin: f64,
    /// Transparency facing the viewer.
    pub kmax: f64,
    /// Exponent.
    pub m: f64,
}

impl KayGreenberg {
    /// The defaults for glass of index `ior`: `kmax` and `kmin` are the transmittance of
    /// two interfaces, `(1 − F)²`, at normal incidence and at 80° incidence (unpolarised
    /// Fresnel `F`), and `m = 2`; so `ior = 1` is fully transparent and `ior = 1.5` gives
    /// `kmax ≈ 0.92`, `kmin ≈ 0.38`.
    pub fn for_ior(ior: f64) -> KayGreenberg {
        let t = |cos_i: f64| {
            let r = crate::optics::snell::fresnel_dielectric(cos_i, 1.0, ior);
            (1.0 - r) * (1.0 - r)
        };
        KayGreenberg {
            kmin: t(80f64.to_radians().cos()),
            kmax: t(1.0),
            m: 2.0,
        }
    }
}

/// A validated glass material. The defaults render pure refraction (eq. 9 with `dc = 0`
/// and no specular term), which is what the reference renders show.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Glass {
    /// Index of refraction, > 0.
    pub ior: f64,
    /// Linear RGB filter on transmitted light, each in [0, 1].
    pub tint: [f64; 3],
    /// Eq. 9's diffuse coefficient `dc` ≥ 0.
    pub diffuse: f64,
    /// Diffuse albedo of the glass surface.
    pub color: [f64; 3],
    /// Specular coefficient ≥ 0.
    pub specular: f64,
    /// Phong exponent > 0.
    pub shininess: f64,
    /// Kay–Greenberg parameters.
    pub kay_greenberg: KayGreenberg,
}

impl Glass {
    /// Clear glass of index `ior` with every default.
    pub fn clear(ior: f64) -> Glass {
        Glass {
            ior,
            tint: [1.0; 3],
            diffuse: 0.0,
            color: [1.0; 3],
            specular: 0.0,
            shininess: 64.0,
            kay_greenberg: KayGreenberg::for_ior(ior),
        }
    }
}

/// A validated opaque Phong material.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Opaque {
    /// Diffuse albedo, linear RGB, each ≥ 0.
    pub color: [f64; 3],
    /// Specular coefficient ≥ 0.
    pub specular: f64,
    /// Phong exponent > 0.
    pub shininess: f64,
}

/// A validated material.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Material {
    /// A dielectric: translucent.
    Glass(Glass),
    /// An opaque surface.
    Opaque(Opaque),
}

/// One object: a shape and its material.
#[derive(Clone, Debug)]
pub struct Object {
    /// The shape.
    pub shape: Shape,
    /// The material.
    pub material: Material,
}

impl Object {
    /// Whether the object is glass (rendered through a refraction model).
    pub fn is_translucent(&self) -> bool {
        matches!(self.material, Material::Glass(_))
    }

    /// A point that stands for the object's centre: the sphere's or lens's centre, the
    /// centre of the mesh's bounding box.
    pub fn center(&self) -> Vec3 {
        match &self.shape {
            Shape::Sphere(s) => s.center,
            Shape::Lens(l) => l.center,
            Shape::Mesh(m) => {
                let (lo, hi) = bounds(m.mesh.positions());
                (lo + hi) * 0.5
            }
        }
    }
}

/// A directional light.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    /// Unit direction toward the light.
    pub direction: Vec3,
    /// Linear RGB intensity.
    pub color: [f64; 3],
}

/// Settings that are not geometry.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneSettings {
    /// The refraction model.
    pub refraction: RefractionModel,
    /// Fresnel reflection at the glass.
    pub fresnel: bool,
    /// Environment look-ups filtered over each sample's footprint (not under `ray-traced`).
    pub prefilter: bool,
    /// Samples per pixel, ≥ 1.
    pub spp: u32,
    /// Directional lights; empty means the default key light of [`default_lights`].
    pub lights: Vec<Light>,
    /// Ambient light.
    pub ambient: [f64; 3],
    /// Interaction bound of a `ray-traced` path, ≥ 1.
    pub max_depth: u32,
}

impl Default for SceneSettings {
    fn default() -> Self {
        SceneSettings {
            refraction: RefractionModel::ParaxialLens,
            fresnel: false,
            prefilter: true,
            spp: 1,
            lights: Vec::new(),
            ambient: [0.1; 3],
            max_depth: 16,
        }
    }
}

/// A validated scene: the only form the renderer accepts.
///
/// ```
/// use lensfit::render::scene::{Scene, SceneLimits, RefuseFiles, RefractionModel};
/// let json = br#"{ "camera": {"position": [0,0,5], "look_at": [0,0,0], "up": [0,1,0],
///                  "fov_y_deg": 30, "width": 64, "height": 48},
///   "environment": {"kind": "grid"},
///   "objects": [ {"shape": {"sphere": {"center": [0,0,0], "radius": 1}},
///                 "material": {"glass": {"ior": 1.5}}} ],
///   "refraction": "paraxial-lens", "fresnel": false }"#;
/// let scene = Scene::from_json(json, &SceneLimits::default(), &RefuseFiles).unwrap();
/// assert_eq!(scene.camera().width, 64);
/// assert_eq!(scene.settings().refraction, RefractionModel::ParaxialLens);
/// ```
#[derive(Clone, Debug)]
pub struct Scene {
    camera: CameraSpec,
    environment: EnvironmentSpec,
    objects: Vec<Object>,
    settings: SceneSettings,
}

impl Scene {
    /// Validates hand-built parts into a scene, with the same checks as [`Scene::from_dto`].
    /// Empty `settings.lights` are replaced by [`default_lights`].
    pub fn new(
        camera: CameraSpec,
        environment: EnvironmentSpec,
        objects: Vec<Object>,
        settings: SceneSettings,
        limits: &SceneLimits,
    ) -> Result<Scene> {
        check_camera(&camera, limits)?;
        let glass = objects.iter().filter(|o| o.is_translucent()).count();
        check_environment(&environment, "environment", limits, true)?;
        check_env_texels(&environment, glass, limits)?;
        if objects.len() > limits.max_objects {
            return Err(Error::TooLarge {
                what: "objects",
                got: objects.len() as u64,
                limit: limits.max_objects as u64,
            });
        }
        let mut triangles = 0usize;
        for (i, o) in objects.iter().enumerate() {
            check_object(o, i)?;
            triangles = triangles.saturating_add(shape_triangles(&o.shape));
        }
        if triangles > limits.max_triangles {
            return Err(Error::TooLarge {
                what: "triangles",
                got: triangles as u64,
                limit: limits.max_triangles as u64,
            });
        }
        let mut settings = settings;
        check_settings(&settings, &camera, limits)?;
        if settings.lights.is_empty() {
            settings.lights = default_lights(&camera);
        }
        Ok(Scene {
            camera,
            environment,
            objects,
            settings,
        })
    }

    /// Parses scene JSON and validates it; file references go through `resolver`.
    pub fn from_json(bytes: &[u8], limits: &SceneLimits, resolver: &dyn Resolver) -> Result<Scene> {
        let dto: SceneDto = serde_json::from_slice(bytes).map_err(|e| Error::Parse {
            format: "scene JSON",
            message: e.to_string(),
        })?;
        Scene::from_dto(&dto, limits, resolver)
    }

    /// Reads a scene file; its file references are resolved relative to its folder (by
    /// [`DirResolver::for_scene`]).
    pub fn load_path(path: &Path, limits: &SceneLimits) -> Result<Scene> {
        Scene::load_path_with(path, limits, &DirResolver::for_scene(path))
    }

    /// Reads a scene file; its file references go through `resolver`.
    pub fn load_path_with(
        path: &Path,
        limits: &SceneLimits,
        resolver: &dyn Resolver,
    ) -> Result<Scene> {
        let bytes = crate::files::read_regular(path, crate::files::DEFAULT_MAX_BYTES)?;
        Scene::from_json(&bytes, limits, resolver)
    }

    /// Lifts a parsed DTO into a validated scene.
    pub fn from_dto(
        dto: &SceneDto,
        limits: &SceneLimits,
        resolver: &dyn Resolver,
    ) -> Result<Scene> {
        let camera = lift_camera(&dto.camera)?;
        let environment = match &dto.environment {
            None => EnvironmentSpec::Grid { resolution: 256 },
            Some(e) => lift_environment(e, "environment", resolver, true)?,
        };
        if dto.objects.len() > limits.max_objects {
            return Err(Error::TooLarge {
                what: "objects",
                got: dto.objects.len() as u64,
                limit: limits.max_objects as u64,
            });
        }
        let mut objects = Vec::with_capacity(dto.objects.len());
        let mut triangles = 0usize;
        for (i, o) in dto.objects.iter().enumerate() {
            let obj = lift_object(
                o,
                i,
                resolver,
                limits.max_triangles.saturating_sub(triangles),
                limits.max_domains,
            )?;
            if let Shape::Mesh(m) = &obj.shape {
                triangles = triangles.saturating_add(m.mesh.triangles().len());
            }
            objects.push(obj);
        }
        let settings = lift_settings(dto)?;
        Scene::new(camera, environment, objects, settings, limits)
    }

    /// The camera.
    pub fn camera(&self) -> &CameraSpec {
        &self.camera
    }

    /// The environment.
    pub fn environment(&self) -> &EnvironmentSpec {
        &self.environment
    }

    /// The objects.
    pub fn objects(&self) -> &[Object] {
        &self.objects
    }

    /// Model, Fresnel, sampling and lighting.
    pub fn settings(&self) -> &SceneSettings {
        &self.settings
    }

    /// The same scene with another refraction model.
    pub fn with_refraction(mut self, model: RefractionModel) -> Scene {
        self.settings.refraction = model;
        self
    }

    /// The same scene with Fresnel on or off.
    pub fn with_fresnel(mut self, fresnel: bool) -> Scene {
        self.settings.fresnel = fresnel;
        self
    }

    /// The same scene with another sample count, checked against `limits`.
    pub fn with_spp(mut self, spp: u32, limits: &SceneLimits) -> Result<Scene> {
        let mut settings = self.settings.clone();
        settings.spp = spp;
        check_settings(&settings, &self.camera, limits)?;
        self.settings = settings;
        Ok(self)
    }

    /// The same scene with another image size, checked against `limits`.
    pub fn with_size(mut self, width: u32, height: u32, limits: &SceneLimits) -> Result<Scene> {
        let mut camera = self.camera;
        camera.width = width;
        camera.height = height;
        check_camera(&camera, limits)?;
        check_settings(&self.settings, &camera, limits)?;
        self.camera = camera;
        Ok(self)
    }

    /// The same scene with another environment, checked against `limits`.
    pub fn with_environment(
        mut self,
        environment: EnvironmentSpec,
        limits: &SceneLimits,
    ) -> Result<Scene> {
        check_environment(&environment, "environment", limits, true)?;
        let glass = self.objects.iter().filter(|o| o.is_translucent()).count();
        check_env_texels(&environment, glass, limits)?;
        self.environment = environment;
        Ok(self)
    }
}

/// The default lighting when a scene names none: one white key light over the camera's
/// left shoulder (up, left and toward the camera from the point looked at).
pub fn default_lights(camera: &CameraSpec) -> Vec<Light> {
    let back = camera.position - camera.look_at;
    let back = back / back.norm();
    let right = camera.up.cross(&back);
    let right = right / right.norm();
    let up = back.cross(&right);
    let d = back * 0.8 + up * 0.8 - right * 0.5;
    vec![Light {
        direction: d / d.norm(),
        color: [0.9; 3],
    }]
}

// ------------------------------------------------------------------------------------------------
// Lifting and checks.
// ------------------------------------------------------------------------------------------------

fn field_err(field: impl Into<String>, message: impl Into<String>) -> Error {
    Error::Scene {
        field: field.into(),
        message: message.into(),
    }
}

fn vec3(v: [f64; 3], field: &str) -> Result<Vec3> {
    if let Some(c) = v.iter().find(|c| !c.is_finite()) {
        return Err(field_err(field, format!("must be finite, got {c}")));
    }
    Ok(Vec3::new(v[0], v[1], v[2]))
}

/// A position: finite, each coordinate within ±[`MAX_COORDINATE`].
fn point(v: [f64; 3], field: &str) -> Result<Vec3> {
    let p = vec3(v, field)?;
    if let Some(c) = v.iter().find(|c| c.abs() > MAX_COORDINATE) {
        return Err(field_err(
            field,
            format!(
                "coordinates must lie within ±{MAX_COORDINATE:e}, got {}",
                shown(*c)
            ),
        ));
    }
    Ok(p)
}

/// A number as a message shows it: as Rust writes it in the usual range, in exponent form
/// beyond (1e300 would be written out in 301 digits, 1e-300 in 302).
fn shown(x: f64) -> String {
    if x == 0.0 || !x.is_finite() || (1e-5..1e16).contains(&x.abs()) {
        x.to_string()
    } else {
        format!("{x:e}")
    }
}

/// A length: finite, > 0 and at most [`MAX_COORDINATE`].
fn length(x: f64, field: &str) -> Result<f64> {
    let x = positive(x, field)?;
    if x > MAX_COORDINATE {
        return Err(field_err(
            field,
            format!("must be at most {MAX_COORDINATE:e}, got {}", shown(x)),
        ));
    }
    Ok(x)
}

fn unit(v: Vec3, field: &str) -> Result<Vec3> {
    let n = v.norm();
    if !(n.is_finite() && n > 0.0) {
        return Err(field_err(field, "must be a non-zero finite vector"));
    }
    Ok(v / n)
}

fn finite_in(x: f64, field: &str, lo: f64, hi: f64, what: &str) -> Result<f64> {
    if x.is_finite() && x >= lo && x <= hi {
        Ok(x)
    } else {
        Err(field_err(
            field,
            format!("must be {what}, got {}", shown(x)),
        ))
    }
}

fn positive(x: f64, field: &str) -> Result<f64> {
    if x.is_finite() && x > 0.0 {
        Ok(x)
    } else {
        Err(field_err(
            field,
            format!("must be finite and > 0, got {}", shown(x)),
        ))
    }
}

fn rgb(v: [f64; 3], field: &str, max: f64) -> Result<[f64; 3]> {
    for c in v {
        if !(c.is_finite() && (0.0..=max).contains(&c)) {
            return Err(field_err(
                field,
                format!("components must be in [0, {max}], got {}", shown(c)),
            ));
        }
    }
    Ok(v)
}

fn count(x: i64, field: &str, max: u64) -> Result<u32> {
    if x < 1 {
        return Err(field_err(field, format!("must be ≥ 1, got {x}")));
    }
    let x = x as u64;
    if x > max.min(u64::from(u32::MAX)) {
        return Err(field_err(field, format!("must be ≤ {max}, got {x}")));
    }
    Ok(x as u32)
}

fn lift_camera(c: &CameraDto) -> Result<CameraSpec> {
    let up = vec3(c.up.unwrap_or([0.0, 1.0, 0.0]), "camera.up")?;
    Ok(CameraSpec {
        position: vec3(c.position, "camera.position")?,
        look_at: vec3(c.look_at, "camera.look_at")?,
        up: unit(up, "camera.up")?,
        fov_y_deg: c.fov_y_deg,
        width: count(c.width, "camera.width", u64::from(u32::MAX))?,
        height: count(c.height, "camera.height", u64::from(u32::MAX))?,
    })
}

fn check_camera(c: &CameraSpec, limits: &SceneLimits) -> Result<()> {
    point(c.position.into(), "camera.position")?;
    point(c.look_at.into(), "camera.look_at")?;
    let up = unit(c.up, "camera.up")?;
    if !(c.fov_y_deg.is_finite() && c.fov_y_deg > 0.0 && c.fov_y_deg < 180.0) {
        return Err(field_err(
            "camera.fov_y_deg",
            format!("must be in (0, 180), got {}", shown(c.fov_y_deg)),
        ));
    }
    let view = c.look_at - c.position;
    let len = view.norm();
    if !(len.is_finite() && len > 0.0) {
        return Err(field_err(
            "camera.look_at",
            "must differ from camera.position",
        ));
    }
    let s = (view / len).cross(&up).norm();
    if s < 1e-6 {
        return Err(field_err(
            "camera.up",
            "must not be parallel to the view direction",
        ));
    }
    if c.width == 0 || c.height == 0 {
        return Err(field_err("camera.width", "width and height must be ≥ 1"));
    }
    let pixels = u64::from(c.width) * u64::from(c.height);
    if pixels > limits.max_pixels {
        return Err(Error::TooLarge {
            what: "pixels",
            got: pixels,
            limit: limits.max_pixels,
        });
    }
    Ok(())
}

fn lift_settings(dto: &SceneDto) -> Result<SceneSettings> {
    let refraction = match &dto.refraction {
        None => RefractionModel::ParaxialLens,
        Some(name) => RefractionModel::from_name(name).map_err(|_| {
            let known: Vec<&str> = RefractionModel::ALL.iter().map(|m| m.name()).collect();
            field_err(
                "refraction",
                format!("unknown model {name:?}; known models: {}", known.join(", ")),
            )
        })?,
    };
    let spp = match dto.spp {
        None => 1,
        Some(s) => count(s, "spp", u64::from(u32::MAX))?,
    };
    let max_depth = match dto.max_depth {
        None => 16,
        Some(d) => count(d, "max_depth", u64::from(u32::MAX))?,
    };
    let mut lights = Vec::new();
    for (i, l) in dto.lights.iter().flatten().enumerate() {
        let f = format!("lights[{i}].direction");
        let d = unit(vec3(l.direction, &f)?, &f)?;
        let color = rgb(
            l.color.unwrap_or([1.0; 3]),
            &format!("lights[{i}].color"),
            1e6,
        )?;
        lights.push(Light {
            direction: d,
            color,
        });
    }
    let ambient = rgb(dto.ambient.unwrap_or([0.1; 3]), "ambient", 1e6)?;
    Ok(SceneSettings {
        refraction,
        fresnel: dto.fresnel.unwrap_or(false),
        prefilter: dto.prefilter.unwrap_or(true),
        spp,
        lights,
        ambient,
        max_depth,
    })
}

fn check_settings(s: &SceneSettings, c: &CameraSpec, limits: &SceneLimits) -> Result<()> {
    if s.spp == 0 || s.spp > limits.max_spp {
        return Err(field_err(
            "spp",
            format!("must be in [1, {}], got {}", limits.max_spp, s.spp),
        ));
    }
    let samples = u64::from(c.width) * u64::from(c.height) * u64::from(s.spp);
    if samples > limits.max_samples {
        return Err(Error::TooLarge {
            what: "samples (width × height × spp)",
            got: samples,
            limit: limits.max_samples,
        });
    }
    if s.max_depth == 0 || s.max_depth > limits.max_depth {
        return Err(field_err(
            "max_depth",
            format!("must be in [1, {}], got {}", limits.max_depth, s.max_depth),
        ));
    }
    for (i, l) in s.lights.iter().enumerate() {
        unit(l.direction, &format!("lights[{i}].direction"))?;
        rgb(l.color, &format!("lights[{i}].color"), 1e6)?;
    }
    rgb(s.ambient, "ambient", 1e6)?;
    Ok(())
}

fn res(x: Option<i64>, field: &str) -> Result<u32> {
    match x {
        None => Ok(256),
        Some(r) => count(r, field, u64::from(u32::MAX)),
    }
}

fn lift_environment(
    e: &EnvironmentDto,
    field: &str,
    resolver: &dyn Resolver,
    allow_scene: bool,
) -> Result<EnvironmentSpec> {
    Ok(match e {
        EnvironmentDto::Grid { resolution } => EnvironmentSpec::Grid {
            resolution: res(*resolution, &format!("{field}.resolution"))?,
        },
        EnvironmentDto::Cube { faces } => {
            let f = |name: &str, s: &str| image_ref(s, &format!("{field}.faces.{name}"), resolver);
            EnvironmentSpec::Cube {
                faces: Arc::new([
                    f("px", &faces.px)?,
                    f("nx", &faces.nx)?,
                    f("py", &faces.py)?,
                    f("ny", &faces.ny)?,
                    f("pz", &faces.pz)?,
                    f("nz", &faces.nz)?,
                ]),
            }
        }
        EnvironmentDto::Equirect { image } => EnvironmentSpec::Equirect {
            image: Arc::new(image_ref(image, &format!("{field}.image"), resolver)?),
        },
        EnvironmentDto::Scene {
            resolution,
            background,
        } => {
            if !allow_scene {
                return Err(field_err(
                    format!("{field}.kind"),
                    "a `scene` environment cannot be the background of another",
                ));
            }
            let bg_field = format!("{field}.background");
            EnvironmentSpec::Scene {
                resolution: res(*resolution, &format!("{field}.resolution"))?,
                background: Box::new(match background {
                    None => EnvironmentSpec::Grid { resolution: 256 },
                    Some(b) => lift_environment(b, &bg_field, resolver, false)?,
                }),
            }
        }
    })
}

fn check_environment(
    e: &EnvironmentSpec,
    field: &str,
    limits: &SceneLimits,
    allow_scene: bool,
) -> Result<()> {
    let check_res = |r: u32, f: &str| {
        if r == 0 || r > limits.max_env_resolution {
            Err(field_err(
                format!("{field}.{f}"),
                format!("must be in [1, {}], got {r}", limits.max_env_resolution),
            ))
        } else {
            Ok(())
        }
    };
    match e {
        EnvironmentSpec::Grid { resolution } => check_res(*resolution, "resolution"),
        EnvironmentSpec::Cube { faces } => {
            for (name, bytes) in ["px", "nx", "py", "ny", "pz", "nz"]
                .iter()
                .zip(faces.iter())
            {
                if bytes.is_empty() {
                    return Err(field_err(format!("{field}.faces.{name}"), "is empty"));
                }
            }
            Ok(())
        }
        EnvironmentSpec::Equirect { image } => {
            if image.is_empty() {
                Err(field_err(format!("{field}.image"), "is empty"))
            } else {
                Ok(())
            }
        }
        EnvironmentSpec::Scene {
            resolution,
            background,
        } => {
            if !allow_scene {
                return Err(field_err(
                    format!("{field}.kind"),
                    "a `scene` environment cannot be the background of another",
                ));
            }
            check_res(*resolution, "resolution")?;
            check_environment(background, &format!("{field}.background"), limits, false)
        }
    }
}

/// Triangles a shape takes in the z-buffer: a mesh's own, a sphere's or lens's
/// tessellation at [`crate::render::DEFAULT_TESSELLATION`] (`usize::MAX` when it cannot
/// be tessellated: the shape's own check reports why).
fn shape_triangles(shape: &Shape) -> usize {
    let (rings, segments) = crate::render::DEFAULT_TESSELLATION;
    let size = match shape {
        Shape::Mesh(m) => return m.mesh.triangles().len(),
        Shape::Sphere(s) => mesh::r#gen::sphere_size(s.radius, rings, segments),
        Shape::Lens(l) => mesh::r#gen::lens_size(
            &mesh::r#gen::LensSpec {
                rho1: l.rho1,
                rho2: l.rho2,
                thickness: l.thickness,
                aperture: l.aperture,
            },
            rings,
            segments,
        ),
    };
    size.map_or(usize::MAX, |(_, t)| {
        usize::try_from(t).unwrap_or(usize::MAX)
    })
}

/// Checks the texels of every map a render of this environment builds (with `glass`
/// glass objects, each of which gets its own `scene` map) against
/// [`SceneLimits::max_env_texels`], and the sizes of given images against
/// [`SceneLimits::max_env_resolution`], from their headers, before any is decoded.
fn check_env_texels(e: &EnvironmentSpec, glass: usize, limits: &SceneLimits) -> Result<()> {
    let texels = env_texels(e, "environment", glass, limits)?;
    // Mip levels add a third.
    let texels = texels.saturating_add(texels / 3);
    if texels > limits.max_env_texels {
        return Err(Error::TooLarge {
            what: "environment texels (every map the render builds, with its mip levels)",
            got: texels,
            limit: limits.max_env_texels,
        });
    }
    Ok(())
}

fn env_texels(e: &EnvironmentSpec, field: &str, glass: usize, limits: &SceneLimits) -> Result<u64> {
    let max = limits.max_env_resolution;
    let face = |r: u64| 6u64.saturating_mul(r).saturating_mul(r);
    // Bytes whose header cannot be read are left for the decoder to report when the
    // map is built (it reads the same header first).
    let size = |bytes: &[u8], f: &str| crate::envmap::image_size(bytes, f).ok();
    let too_large = |what: &'static str, got: u32, limit: u64| Error::TooLarge {
        what,
        got: u64::from(got),
        limit,
    };
    Ok(match e {
        EnvironmentSpec::Grid { resolution } => face(u64::from(*resolution)),
        EnvironmentSpec::Cube { faces } => {
            let mut total = 0u64;
            for (name, bytes) in ["px", "nx", "py", "ny", "pz", "nz"]
                .iter()
                .zip(faces.iter())
            {
                let Some((w, h)) = size(bytes, &format!("{field}.faces.{name}")) else {
                    continue;
                };
                if w.max(h) > max {
                    return Err(too_large(
                        "cube face size (texels)",
                        w.max(h),
                        u64::from(max),
                    ));
                }
                total = total.saturating_add(u64::from(w) * u64::from(h));
            }
            total
        }
        EnvironmentSpec::Equirect { image } => {
            let Some((w, h)) = size(image, &format!("{field}.image")) else {
                return Ok(0);
            };
            let (max_w, max_h) = (4 * u64::from(max), 2 * u64::from(max) + 1);
            if u64::from(w) > max_w {
                return Err(too_large("equirect image width", w, max_w));
            }
            if u64::from(h) > max_h {
                return Err(too_large("equirect image height", h, max_h));
            }
            // The image, and the cube its filtered look-ups are resampled onto.
            let cube = u64::from((h.saturating_sub(1) / 2).min(w / 4).max(1)).next_power_of_two();
            (u64::from(w) * u64::from(h)).saturating_add(face(cube))
        }
        EnvironmentSpec::Scene {
            resolution,
            background,
        } => face(u64::from(*resolution))
            .saturating_mul(glass as u64)
            .saturating_add(env_texels(
                background,
                &format!("{field}.background"),
                glass,
                limits,
            )?),
    })
}

/// An image reference: a `data:…;base64,` URI, bare base64 of a PNG/JPEG/HDR/EXR file, or a
/// path handed to the resolver.
fn image_ref(s: &str, field: &str, resolver: &dyn Resolver) -> Result<Vec<u8>> {
    if let Some(rest) = s.strip_prefix("data:") {
        let b64 = rest
            .split_once(";base64,")
            .map(|(_, b)| b)
            .ok_or_else(|| field_err(field, "a data: URI must be base64 (`data:…;base64,…`)"))?;
        return decode_base64(b64, field);
    }
    if let Some(bytes) = sniff_base64_image(s) {
        return Ok(bytes);
    }
    resolver
        .resolve(s)
        .map(FileBytes::into_vec)
        .map_err(|e| Error::SceneResource {
            field: field.to_owned(),
            source: Box::new(e),
        })
}

fn decode_base64(s: &str, field: &str) -> Result<Vec<u8>> {
    let cleaned: String = s.chars().filter(|c| !c.is_ascii_whitespace()).collect();
    base64::decode(cleaned).map_err(|e| field_err(field, format!("invalid base64: {e}")))
}

/// Bare base64 is recognised only when it decodes to a known image signature, so that no
/// plausible file name is mistaken for data.
fn sniff_base64_image(s: &str) -> Option<Vec<u8>> {
    let ok_chars = s.bytes().all(|b| {
        b.is_ascii_alphanumeric() || b == b'+' || b == b'/' || b == b'=' || b == b'\n' || b == b'\r'
    });
    if !ok_chars || s.len() < 16 {
        return None;
    }
    let bytes = base64::decode(s.split_whitespace().collect::<String>()).ok()?;
    let known = bytes.starts_with(b"\x89PNG\r\n\x1a\n")
        || bytes.starts_with(&[0xFF, 0xD8, 0xFF])
        || bytes.starts_with(b"#?RADIANCE")
        || bytes.starts_with(b"#?RGBE")
        || bytes.starts_with(&[0x76, 0x2F, 0x31, 0x01]);
    known.then_some(bytes)
}

fn lift_object(
    o: &ObjectDto,
    i: usize,
    resolver: &dyn Resolver,
    triangle_budget: usize,
    max_domains: usize,
) -> Result<Object> {
    let base = format!("objects[{i}]");
    let shape = match &o.shape {
        ShapeDto::Sphere { center, radius } => Shape::Sphere(SphereShape {
            center: vec3(*center, &format!("{base}.shape.sphere.center"))?,
            radius: *radius,
        }),
        ShapeDto::Lens {
            rho1,
            rho2,
            thickness,
            aperture,
            center,
            axis,
        } => {
            let f = format!("{base}.shape.lens.axis");
            Shape::Lens(LensShape {
                rho1: *rho1,
                rho2: *rho2,
                thickness: *thickness,
                aperture: *aperture,
                center: vec3(*center, &format!("{base}.shape.lens.center"))?,
                axis: unit(vec3(*axis, &f)?, &f)?,
            })
        }
        ShapeDto::Mesh(m) => Shape::Mesh(lift_mesh(
            m,
            &format!("{base}.shape.mesh"),
            resolver,
            triangle_budget,
            max_domains,
        )?),
    };
    let file_ior = match &shape {
        Shape::Mesh(m) => m.mesh.ior(),
        _ => None,
    };
    let material = match &o.material {
        None => Material::Glass(Glass::clear(file_ior.unwrap_or(1.5))),
        Some(MaterialDto::Glass(g)) => {
            Material::Glass(lift_glass(g, &format!("{base}.material.glass"), file_ior)?)
        }
        Some(MaterialDto::Opaque(p)) => {
            let f = format!("{base}.material.opaque");
            Material::Opaque(Opaque {
                color: rgb(p.color, &format!("{f}.color"), 1e6)?,
                specular: p.specular.unwrap_or(0.3),
                shininess: p.shininess.unwrap_or(32.0),
            })
        }
    };
    let obj = Object { shape, material };
    check_object(&obj, i)?;
    Ok(obj)
}

fn lift_glass(g: &GlassDto, f: &str, file_ior: Option<f64>) -> Result<Glass> {
    let ior = g.ior.or(file_ior).unwrap_or(1.5);
    let (lo, hi) = IOR_RANGE;
    let ior = finite_in(
        ior,
        &format!("{f}.ior"),
        lo,
        hi,
        &format!("in [{lo}, {hi}]"),
    )?;
    let defaults = KayGreenberg::for_ior(ior);
    let kg = g.kay_greenberg.clone().unwrap_or_default();
    Ok(Glass {
        ior,
        tint: g.tint.unwrap_or([1.0; 3]),
        diffuse: g.diffuse.unwrap_or(0.0),
        color: g.color.unwrap_or([1.0; 3]),
        specular: g.specular.unwrap_or(0.0),
        shininess: g.shininess.unwrap_or(64.0),
        kay_greenberg: KayGreenberg {
            kmin: kg.kmin.unwrap_or(defaults.kmin),
            kmax: kg.kmax.unwrap_or(defaults.kmax),
            m: kg.m.unwrap_or(defaults.m),
        },
    })
}

fn check_object(o: &Object, i: usize) -> Result<()> {
    let base = format!("objects[{i}]");
    match &o.shape {
        Shape::Sphere(s) => {
            point(s.center.into(), &format!("{base}.shape.sphere.center"))?;
            length(s.radius, &format!("{base}.shape.sphere.radius"))?;
        }
        Shape::Lens(l) => check_lens(l, &format!("{base}.shape.lens"))?,
        Shape::Mesh(m) => {
            let (lo, hi) = bounds(m.mesh.positions());
            for p in [lo, hi] {
                point(p.into(), &format!("{base}.shape.mesh"))?;
            }
        }
    }
    match &o.material {
        Material::Glass(g) => {
            let f = format!("{base}.material.glass");
            let (lo, hi) = IOR_RANGE;
            finite_in(
                g.ior,
                &format!("{f}.ior"),
                lo,
                hi,
                &format!("in [{lo}, {hi}]"),
            )?;
            rgb(g.tint, &format!("{f}.tint"), 1.0)?;
            finite_in(g.diffuse, &format!("{f}.diffuse"), 0.0, 1e6, "in [0, 1e6]")?;
            rgb(g.color, &format!("{f}.color"), 1e6)?;
            finite_in(
                g.specular,
                &format!("{f}.specular"),
                0.0,
                1e6,
                "in [0, 1e6]",
            )?;
            positive(g.shininess, &format!("{f}.shininess"))?;
            let k = format!("{f}.kay_greenberg");
            finite_in(
                g.kay_greenberg.kmin,
                &format!("{k}.kmin"),
                0.0,
                1.0,
                "in [0, 1]",
            )?;
            finite_in(
                g.kay_greenberg.kmax,
                &format!("{k}.kmax"),
                0.0,
                1.0,
                "in [0, 1]",
            )?;
            positive(g.kay_greenberg.m, &format!("{k}.m"))?;
        }
        Material::Opaque(p) => {
            let f = format!("{base}.material.opaque");
            rgb(p.color, &format!("{f}.color"), 1e6)?;
            finite_in(
                p.specular,
                &format!("{f}.specular"),
                0.0,
                1e6,
                "in [0, 1e6]",
            )?;
            positive(p.shininess, &format!("{f}.shininess"))?;
        }
    }
    Ok(())
}

fn check_lens(l: &LensShape, f: &str) -> Result<()> {
    for (name, v) in [("rho1", l.rho1), ("rho2", l.rho2)] {
        if !v.is_finite() {
            return Err(field_err(
                format!("{f}.{name}"),
                format!("must be finite, got {v}"),
            ));
        }
    }
    length(l.thickness, &format!("{f}.thickness"))?;
    length(l.aperture, &format!("{f}.aperture"))?;
    point(l.center.into(), &format!("{f}.center"))?;
    unit(l.axis, &format!("{f}.axis"))?;
    for (name, rho) in [("rho1", l.rho1), ("rho2", l.rho2)] {
        if sag(rho, l.aperture).is_none() {
            return Err(field_err(
                format!("{f}.{name}"),
                format!(
                    "a cap of radius {} cannot span the aperture {}",
                    1.0 / rho.abs(),
                    l.aperture
                ),
            ));
        }
    }
    match l.edge_thickness() {
        Some(e) if e >= -1e-12 * l.thickness.max(l.aperture) => Ok(()),
        Some(e) => Err(field_err(
            format!("{f}.thickness"),
            format!("the caps cross inside the aperture (edge thickness {e})"),
        )),
        None => Err(field_err(format!("{f}.aperture"), "exceeds a cap's sphere")),
    }
}

fn lift_mesh(
    m: &MeshDto,
    f: &str,
    resolver: &dyn Resolver,
    budget: usize,
    max_domains: usize,
) -> Result<MeshShape> {
    let given = [m.obj.is_some(), m.gltf_base64.is_some(), m.path.is_some()]
        .iter()
        .filter(|b| **b)
        .count();
    if given != 1 {
        return Err(field_err(
            f,
            format!("exactly one of `obj`, `gltf_base64`, `path` must be given, got {given}"),
        ));
    }
    let wrap = |field: String| {
        move |e: Error| Error::SceneResource {
            field,
            source: Box::new(e),
        }
    };
    let limits = mesh::LoadLimits {
        max_triangles: budget,
        ..mesh::LoadLimits::UNLIMITED
    };
    let mesh = if let Some(text) = &m.obj {
        mesh::load_bytes_with(text.as_bytes(), mesh::Format::Obj, &limits)
            .map_err(wrap(format!("{f}.obj")))?
    } else if let Some(b64) = &m.gltf_base64 {
        let field = format!("{f}.gltf_base64");
        let bytes = decode_base64(b64, &field)?;
        mesh::load_bytes_with(&bytes, mesh::Format::Glb, &limits).map_err(wrap(field))?
    } else if let Some(path) = &m.path {
        let field = format!("{f}.path");
        let bytes = resolver.resolve(path).map_err(wrap(field.clone()))?;
        let ext = Path::new(path).extension().and_then(|e| e.to_str());
        load_mesh_bytes(&bytes, ext, &limits).map_err(wrap(field))?
    } else {
        return Err(field_err(f, "no mesh data"));
    };
    if mesh.triangles().len() > budget {
        return Err(Error::TooLarge {
            what: "triangles",
            got: mesh.triangles().len() as u64,
            limit: budget as u64,
        });
    }
    let scale = positive(m.scale.unwrap_or(1.0), &format!("{f}.scale"))?;
    let translate = vec3(m.translate.unwrap_or([0.0; 3]), &format!("{f}.translate"))?;
    let normals = match m.normals.as_deref() {
        None | Some("smooth") => NormalMode::Auto,
        Some("faceted") => NormalMode::Faceted,
        Some(other) => {
            return Err(field_err(
                format!("{f}.normals"),
                format!("must be \"smooth\" or \"faceted\", got {other:?}"),
            ));
        }
    };
    let mesh = if scale != 1.0 || translate != Vec3::zeros() {
        mesh.transformed(&Mat3::identity(), &translate, scale)
            .map_err(wrap(format!("{f}.scale")))?
    } else {
        mesh
    };
    let domains = match m.domains {
        None => None,
        Some(d) => {
            let defaults = Budget::default();
            let budget = Budget {
                tolerance: d.tolerance.unwrap_or(defaults.tolerance),
                geometric: d.geometric_tolerance,
                max_domains: d.max_domains.unwrap_or(defaults.max_domains),
            };
            budget.validate().map_err(wrap(format!("{f}.domains")))?;
            if budget.max_domains > max_domains {
                return Err(field_err(
                    format!("{f}.domains.max_domains"),
                    format!("must be at most {max_domains}, got {}", budget.max_domains),
                ));
            }
            Some(budget)
        }
    };
    Ok(MeshShape {
        mesh: Arc::new(mesh),
        normals,
        domains,
    })
}

/// Parses mesh bytes in the format the path's extension names, else the one the bytes
/// show. A `.gltf` with side-car buffers cannot be read this way (the bytes alone do not
/// hold the buffers): embed them or use `.glb`.
fn load_mesh_bytes(bytes: &[u8], ext: Option<&str>, limits: &mesh::LoadLimits) -> Result<Mesh> {
    let format = ext
        .and_then(mesh::Format::from_extension)
        .or_else(|| mesh::Format::sniff(bytes))
        .ok_or_else(|| Error::UnsupportedFormat("not OBJ, glTF, GLB or PLY".into()))?;
    mesh::load_bytes_with(bytes, format, limits)
}

/// Axis-aligned bounds of a non-empty point set (zeros when empty).
fn bounds(points: &[Vec3]) -> (Vec3, Vec3) {
    use rayon::prelude::*;
    let Some(first) = points.first() else {
        return (Vec3::zeros(), Vec3::zeros());
    };
    points
        .par_iter()
        .with_min_len(8192)
        .fold(|| (*first, *first), |(lo, hi), p| (lo.inf(p), hi.sup(p)))
        .reduce(|| (*first, *first), |a, b| (a.0.inf(&b.0), a.1.sup(&b.1)))
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = r#"{ "camera": {"position": [0,0,5], "look_at": [0,0,0], "up": [0,1,0],
        "fov_y_deg": 30, "width": 32, "height": 16},
        "environment": {"kind": "grid"},
        "objects": [ {"shape": {"sphere": {"center": [0,0,0], "radius": 1}},
                      "material": {"glass": {"ior": 1.5}}} ],
        "refraction": "paraxial-lens", "fresnel": false }"#;

    fn parse(s: &str) -> Result<Scene> {
        Scene::from_json(s.as_bytes(), &SceneLimits::default(), &RefuseFiles)
    }

    /// Replaces the first occurrence of `from` in the base scene and expects a scene error
    /// naming `field`.
    fn check_field_error(from: &str, to: &str, field: &str) {
        let s = BASE.replacen(from, to, 1);
        assert_ne!(s, BASE, "pattern {from:?} not found");
        match parse(&s) {
            Err(Error::Scene { field: f, .. }) => assert_eq!(f, field, "for {to}"),
            other => panic!("expected a scene error on {field}, got {other:?}"),
        }
    }

    #[test]
    fn design_example_parses_with_defaults() {
        let s = parse(BASE).unwrap();
        assert_eq!(s.camera().width, 32);
        assert_eq!(s.camera().height, 16);
        assert_eq!(s.settings().spp, 1);
        assert_eq!(s.settings().max_depth, 16);
        assert_eq!(s.settings().lights.len(), 1);
        assert!(!s.settings().fresnel);
        let Material::Glass(g) = s.objects()[0].material else {
            panic!("glass expected")
        };
        assert_eq!(g.ior, 1.5);
        assert_eq!(g.diffuse, 0.0);
        assert_eq!(g.specular, 0.0);
    }

    #[test]
    fn every_bad_field_is_named() {
        check_field_error(
            "\"fov_y_deg\": 30",
            "\"fov_y_deg\": 180",
            "camera.fov_y_deg",
        );
        check_field_error("\"fov_y_deg\": 30", "\"fov_y_deg\": 0", "camera.fov_y_deg");
        check_field_error("\"width\": 32", "\"width\": 0", "camera.width");
        check_field_error("\"height\": 16", "\"height\": -3", "camera.height");
        check_field_error("\"up\": [0,1,0]", "\"up\": [0,0,0]", "camera.up");
        check_field_error("\"up\": [0,1,0]", "\"up\": [0,0,2]", "camera.up");
        check_field_error(
            "\"look_at\": [0,0,0]",
            "\"look_at\": [0,0,5]",
            "camera.look_at",
        );
        check_field_error(
            "\"radius\": 1",
            "\"radius\": -1",
            "objects[0].shape.sphere.radius",
        );
        check_field_error(
            "\"ior\": 1.5",
            "\"ior\": 0",
            "objects[0].material.glass.ior",
        );
        check_field_error("\"paraxial-lens\"", "\"fast\"", "refraction");
        check_field_error("\"paraxial-lens\"", "\"auto\"", "refraction");
        check_field_error("\"fresnel\": false", "\"spp\": 0", "spp");
        check_field_error(
            "\"ior\": 1.5",
            "\"ior\": 1.5, \"tint\": [2, 0, 0]",
            "objects[0].material.glass.tint",
        );
        check_field_error(
            "{\"kind\": \"grid\"}",
            "{\"kind\": \"grid\", \"resolution\": 0}",
            "environment.resolution",
        );
        check_field_error(
            "{\"kind\": \"grid\"}",
            "{\"kind\": \"scene\", \"background\": {\"kind\": \"scene\"}}",
            "environment.background.kind",
        );
    }

    #[test]
    fn lens_shapes_are_checked() {
        let lens = |rho1: f64, rho2: f64, t: f64, a: f64, axis: &str| {
            BASE.replacen(
                "{\"sphere\": {\"center\": [0,0,0], \"radius\": 1}}",
                &format!(
                    "{{\"lens\": {{\"rho1\": {rho1}, \"rho2\": {rho2}, \"thickness\": {t}, \
                     \"aperture\": {a}, \"center\": [0,0,0], \"axis\": {axis}}}}}"
                ),
                1,
            )
        };
        let ok = parse(&lens(1.0 / 3.0, -1.0 / 3.0, 0.6, 1.0, "[0,0,-2]")).unwrap();
        let Shape::Lens(l) = &ok.objects()[0].shape else {
            panic!("lens expected")
        };
        assert_eq!(l.axis, Vec3::new(0.0, 0.0, -1.0));
        assert!((l.vertex1() - Vec3::new(0.0, 0.0, 0.3)).norm() < 1e-15);
        // Ball lens as a lens: knife edge, allowed.
        assert!(parse(&lens(1.0, -1.0, 2.0, 1.0, "[0,0,1]")).is_ok());
        let field = |s: &str| match parse(s) {
            Err(Error::Scene { field, .. }) => field,
            other => panic!("expected a scene error, got {other:?}"),
        };
        assert_eq!(
            field(&lens(1.0, -1.0, 0.5, 1.0, "[0,0,1]")),
            "objects[0].shape.lens.thickness"
        );
        assert_eq!(
            field(&lens(2.0, -1.0, 3.0, 1.0, "[0,0,1]")),
            "objects[0].shape.lens.rho1"
        );
        assert_eq!(
            field(&lens(0.1, -0.1, 0.0, 1.0, "[0,0,1]")),
            "objects[0].shape.lens.thickness"
        );
        assert_eq!(
            field(&lens(0.1, -0.1, 0.2, 1.0, "[0,0,0]")),
            "objects[0].shape.lens.axis"
        );
        assert_eq!(
            field(&lens(0.1, -0.1, 0.2, -1.0, "[0,0,1]")),
            "objects[0].shape.lens.aperture"
        );
    }

    #[test]
    fn malformed_json_and_unknown_fields_are_parse_errors() {
        for s in [
            "",
            "{",
            "[]",
            &BASE.replacen("\"fov_y_deg\"", "\"fov\"", 1),
            &BASE.replacen("[0,0,5]", "[0,5]", 1),
            &BASE.replacen("{\"kind\": \"grid\"}", "{\"kind\": \"sky\"}", 1),
            &BASE.replacen("\"fresnel\": false", "\"fresnel\": false, \"colour\": 1", 1),
            &BASE.replacen("\"width\": 32", "\"width\": 1e999", 1),
            // `null` is not a value of an optional field (absent means the default).
            &BASE.replacen("\"fresnel\": false", "\"fresnel\": null", 1),
            &BASE.replacen("\"up\": [0,1,0]", "\"up\": null", 1),
            &BASE.replacen("{\"ior\": 1.5}", "{\"ior\": null}", 1),
            &BASE.replacen(
                "{\"kind\": \"grid\"}",
                "{\"kind\": \"grid\", \"resolution\": null}",
                1,
            ),
            &BASE.replacen(
                "\"fresnel\": false",
                "\"fresnel\": false, \"max_depth\": null",
                1,
            ),
        ] {
            assert!(
                matches!(parse(s), Err(Error::Parse { .. })),
                "{s:?} gave {:?}",
                parse(s)
            );
        }
    }

    #[test]
    fn limits_are_enforced() {
        let tight = SceneLimits {
            max_pixels: 100,
            ..SceneLimits::default()
        };
        let r = Scene::from_json(BASE.as_bytes(), &tight, &RefuseFiles);
        assert!(
            matches!(r, Err(Error::TooLarge { what: "pixels", .. })),
            "{r:?}"
        );
        let tight = SceneLimits {
            max_spp: 4,
            ..SceneLimits::default()
        };
        let s = BASE.replacen("\"fresnel\": false", "\"spp\": 5", 1);
        assert!(matches!(
            Scene::from_json(s.as_bytes(), &tight, &RefuseFiles),
            Err(Error::Scene { field, .. }) if field == "spp"
        ));
        let tight = SceneLimits {
            max_samples: 32 * 16 * 3,
            ..SceneLimits::default()
        };
        let s = BASE.replacen("\"fresnel\": false", "\"spp\": 4", 1);
        assert!(matches!(
            Scene::from_json(s.as_bytes(), &tight, &RefuseFiles),
            Err(Error::TooLarge { .. })
        ));
        let tight = SceneLimits {
            max_triangles: 1,
            ..SceneLimits::default()
        };
        let s = BASE.replacen(
            "{\"sphere\": {\"center\": [0,0,0], \"radius\": 1}}",
            r#"{"mesh": {"obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n"}}"#,
            1,
        );
        assert!(matches!(
            Scene::from_json(s.as_bytes(), &tight, &RefuseFiles),
            Err(Error::SceneResource { ref source, .. })
                if matches!(**source, Error::TooLarge { what: "triangles", .. })
        ));
    }

    #[test]
    fn file_references_go_through_the_resolver() {
        let s = BASE.replacen(
            "{\"kind\": \"grid\"}",
            r#"{"kind": "cube", "faces": {"px": "a.png", "nx": "b.png", "py": "c.png",
                "ny": "d.png", "pz": "e.png", "nz": "f.png"}}"#,
            1,
        );
        match parse(&s) {
            Err(Error::SceneResource { field, source }) => {
                assert_eq!(field, "environment.faces.px");
                assert!(matches!(*source, Error::FileRefused { ref path } if path == "a.png"));
            }
            other => panic!("expected a refused file, got {other:?}"),
        }
        let seen = std::cell::RefCell::new(Vec::new());
        let resolver = |p: &str| -> Result<Vec<u8>> {
            seen.borrow_mut().push(p.to_owned());
            Ok(p.as_bytes().to_vec())
        };
        let scene = Scene::from_json(s.as_bytes(), &SceneLimits::default(), &resolver).unwrap();
        assert_eq!(
            *seen.borrow(),
            ["a.png", "b.png", "c.png", "d.png", "e.png", "f.png"]
        );
        let EnvironmentSpec::Cube { faces } = scene.environment() else {
            panic!("cube expected")
        };
        assert_eq!(faces[5], b"f.png");

        let mesh = BASE.replacen(
            "{\"sphere\": {\"center\": [0,0,0], \"radius\": 1}}",
            r#"{"mesh": {"path": "/etc/hostname"}}"#,
            1,
        );
        assert!(matches!(
            parse(&mesh),
            Err(Error::SceneResource { ref field, .. }) if field == "objects[0].shape.mesh.path"
        ));
    }

    #[test]
    fn embedded_images_need_no_resolver() {
        let png = b"\x89PNG\r\n\x1a\n0123456789abcdef".to_vec();
        let b64 = base64::encode(&png);
        let uri = format!("data:image/png;base64,{b64}");
        // Bare base64 of an OpenEXR file, known by its magic number.
        let exr = b"\x76\x2F\x31\x01\x02\0\0\0channels\0chlist\0".to_vec();
        let exr64 = base64::encode(&exr);
        let faces = format!(
            r#"{{"kind": "cube", "faces": {{"px": "{b64}", "nx": "{uri}", "py": "{exr64}",
                "ny": "{b64}", "pz": "{b64}", "nz": "{b64}"}}}}"#
        );
        let s = BASE.replacen("{\"kind\": \"grid\"}", &faces, 1);
        let scene = parse(&s).unwrap();
        let EnvironmentSpec::Cube { faces } = scene.environment() else {
            panic!("cube expected")
        };
        assert_eq!(faces[2], exr);
        assert!(faces.iter().enumerate().all(|(i, f)| i == 2 || *f == png));
        let bad = BASE.replacen(
            "{\"kind\": \"grid\"}",
            r#"{"kind": "equirect", "image": "data:image/png;base64,@@@@"}"#,
            1,
        );
        assert!(
            matches!(parse(&bad), Err(Error::Scene { ref field, .. }) if field == "environment.image")
        );
    }

    #[test]
    fn obj_meshes_are_placed_and_checked() {
        let s = BASE.replacen(
            "{\"sphere\": {\"center\": [0,0,0], \"radius\": 1}}",
            r#"{"mesh": {"obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "scale": 2, "translate": [1, 0, 0]}}"#,
            1,
        );
        let scene = parse(&s).unwrap();
        let Shape::Mesh(m) = &scene.objects()[0].shape else {
            panic!("mesh expected")
        };
        assert_eq!(m.mesh.positions()[1], Vec3::new(3.0, 0.0, 0.0));
        assert_eq!(m.normals, NormalMode::Auto);
        let bad = s.replacen("\"scale\": 2", "\"scale\": 0", 1);
        assert!(
            matches!(parse(&bad), Err(Error::Scene { ref field, .. }) if field == "objects[0].shape.mesh.scale")
        );
        let bad = s.replacen("v 0 1 0", "v 0 1 nan", 1);
        assert!(
            matches!(parse(&bad), Err(Error::SceneResource { ref field, .. }) if field == "objects[0].shape.mesh.obj")
        );
        let two = s.replacen("\"scale\": 2", "\"path\": \"x.obj\"", 1);
        assert!(
            matches!(parse(&two), Err(Error::Scene { ref field, .. }) if field == "objects[0].shape.mesh")
        );
    }

    #[test]
    fn kay_greenberg_defaults_follow_fresnel() {
        let k = KayGreenberg::for_ior(1.0);
        assert_eq!((k.kmin, k.kmax), (1.0, 1.0));
        let k = KayGreenberg::for_ior(1.5);
        // (1 − 0.04)² at normal incidence.
        assert!((k.kmax - 0.9216).abs() < 1e-12, "{}", k.kmax);
        assert!(k.kmin > 0.3 && k.kmin < 0.45, "{}", k.kmin);
    }

    #[test]
    fn model_names_round_trip() {
        for m in RefractionModel::ALL {
            assert_eq!(RefractionModel::from_name(m.name()).unwrap(), m);
            assert_eq!(m.to_string().parse::<RefractionModel>().unwrap(), m);
        }
    }

    #[test]
    fn sag_is_stable_and_signed() {
        assert_eq!(sag(0.0, 5.0), Some(0.0));
        let s = sag(1e-9, 1.0).unwrap();
        assert!((s - 0.5e-9).abs() < 1e-24);
        assert_eq!(sag(-1.0, 1.0), Some(-1.0));
        assert_eq!(sag(2.0, 1.0), None);
    }
}
