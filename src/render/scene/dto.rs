//! The DTO: exactly the scene JSON of DESIGN.md, plus optional extras with defaults. The
//! only serde in the scene module; `lift.rs` turns it into the validated types.

use serde::Deserialize;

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
    /// `paraxial-lens`, `exact-lens`, `ray-traced`, `auto`); `paraxial-lens` when absent.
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
    /// `auto`'s error budget in degrees (95th percentile of the exit-direction error);
    /// the angle one pixel subtends when absent. Other models ignore it.
    #[serde(default, deserialize_with = "present")]
    pub max_error_deg: Option<f64>,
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
