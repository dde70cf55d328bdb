//! The renderer: one z-buffer pass over a validated [`scene::Scene`], refraction through
//! the translucent objects by any of the refraction models, environment lookups, and the
//! output encodings (sRGB PNG, `.npy` exit directions).
//!
//! Owns: [`scene`] (scene JSON → validated `Scene`), [`camera`], [`raster`].
//! The ground truth lives in [`raytrace`], the scoring against reference renders in
//! [`score`], the `.npy` format in [`npy`].
//!
//! Contact points: the CLI and the HTTP server parse a scene and call the renderer; the
//! ground-truth tracer reads [`scene::Scene::objects`].

pub mod camera;
pub mod npy;
pub mod raster;
pub mod raytrace;
pub mod scene;
pub mod score;
