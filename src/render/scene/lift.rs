//! Lifting: the DTO into the validated types, field by field, each error naming its field;
//! the checks a hand-built [`Scene`] passes too; and the budgets ([`SceneLimits`]) counted
//! before anything is built (triangles, texels from the images' headers).

use std::path::Path;
use std::sync::Arc;

use base64::Engine as _;
use base64::alphabet;
use base64::engine::DecodePaddingMode;
use base64::engine::general_purpose::{GeneralPurpose, PAD};

use super::dto::{
    CameraDto, EnvironmentDto, GlassDto, MaterialDto, MeshDto, ObjectDto, SceneDto, ShapeDto,
};
use super::limits::{DirResolver, FileBytes, IOR_RANGE, MAX_COORDINATE, Resolver, SceneLimits};
use super::types::{
    CameraSpec, EnvironmentSpec, Glass, KayGreenberg, LensShape, Light, Material, MeshShape,
    Object, Opaque, RefractionModel, Scene, SceneSettings, Shape, SphereShape, bounds,
    default_lights, sag,
};
use crate::decompose::Budget;
use crate::error::{Error, Result};
use crate::math::{Mat3, Vec3};
use crate::mesh::{self, Mesh, NormalMode};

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

    /// The same scene with another sample count, checked against `limits`.
    pub fn with_spp(mut self, spp: u32, limits: &SceneLimits) -> Result<Scene> {
        let mut settings = self.settings.clone();
        settings.spp = spp;
        check_settings(&settings, &self.camera, limits)?;
        self.settings = settings;
        Ok(self)
    }

    /// The same scene with another error budget for `auto` (`None`: one pixel's angle),
    /// checked against `limits`.
    pub fn with_max_error_deg(mut self, deg: Option<f64>, limits: &SceneLimits) -> Result<Scene> {
        let mut settings = self.settings.clone();
        settings.max_error_deg = deg;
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
            field_err(
                "refraction",
                format!(
                    "unknown model {name:?}; known models: {}",
                    RefractionModel::names().join(", ")
                ),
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
        max_error_deg: dto.max_error_deg,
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
    if let Some(e) = s.max_error_deg
        && !(e.is_finite() && e > 0.0 && e <= 180.0)
    {
        return Err(field_err(
            "max_error_deg",
            format!("must be an angle in (0, 180] degrees, got {e}"),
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

/// Standard base64 with its padding optional, as scenes have always been read (the
/// engine's own `STANDARD` refuses a string whose padding is missing).
const BASE64: GeneralPurpose = GeneralPurpose::new(
    &alphabet::STANDARD,
    PAD.with_decode_padding_mode(DecodePaddingMode::Indifferent),
);

fn decode_base64(s: &str, field: &str) -> Result<Vec<u8>> {
    let cleaned: String = s.chars().filter(|c| !c.is_ascii_whitespace()).collect();
    BASE64
        .decode(cleaned)
        .map_err(|e| field_err(field, format!("invalid base64: {e}")))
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
    let bytes = BASE64
        .decode(s.split_whitespace().collect::<String>())
        .ok()?;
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
