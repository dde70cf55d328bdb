//! The validated scene: plain math types that only the checks in `lift.rs` build
//! ([`Scene`]'s fields are private outside this module), the refraction model names, and
//! the geometry the shapes answer for themselves (vertices, sag, bounds).

use std::sync::Arc;

use crate::decompose::Budget;
use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::mesh::{Mesh, NormalMode};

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
    /// Per object and per lens domain the cheapest of the models above whose error,
    /// measured on probe rays against the ground truth before the frame, stays within the
    /// scene's `max_error_deg`; the rays that model cannot carry (total internal
    /// reflection, a miss of the caps) and the domains no model carries within the budget
    /// are traced exactly ([`crate::render::auto`]).
    Auto,
}

impl RefractionModel {
    /// Every fixed model, cheapest first (`auto` chooses among them).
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
            RefractionModel::Auto => "auto",
        }
    }

    /// Every name [`RefractionModel::from_name`] knows: the fixed models, then `auto`.
    pub fn names() -> Vec<&'static str> {
        RefractionModel::ALL
            .iter()
            .chain([&RefractionModel::Auto])
            .map(|m| m.name())
            .collect()
    }

    /// The model a name denotes.
    ///
    /// ```
    /// use lensfit::render::scene::RefractionModel;
    /// assert_eq!(RefractionModel::from_name("exact-lens").unwrap(), RefractionModel::ExactLens);
    /// assert_eq!(RefractionModel::from_name("auto").unwrap(), RefractionModel::Auto);
    /// assert!(RefractionModel::from_name("fast").is_err());
    /// ```
    pub fn from_name(name: &str) -> Result<RefractionModel> {
        if let Some(m) = RefractionModel::ALL
            .iter()
            .chain([&RefractionModel::Auto])
            .find(|m| m.name() == name)
        {
            return Ok(*m);
        }
        Err(Error::invalid(
            "refraction",
            format!(
                "unknown model {name:?}; known models: {}",
                RefractionModel::names().join(", ")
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
    /// `auto`'s error budget: the exit-direction error (degrees, in (0, 180]) its choice
    /// may make at the 95th percentile. `None`: the angle one pixel subtends at the
    /// centre of the film ([`crate::render::auto::pixel_angle_deg`]).
    pub max_error_deg: Option<f64>,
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
            max_error_deg: None,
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
    // Built only by the checked constructors in `lift.rs`.
    pub(super) camera: CameraSpec,
    pub(super) environment: EnvironmentSpec,
    pub(super) objects: Vec<Object>,
    pub(super) settings: SceneSettings,
}

impl Scene {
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

/// Axis-aligned bounds of a non-empty point set (zeros when empty).
pub(super) fn bounds(points: &[Vec3]) -> (Vec3, Vec3) {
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
