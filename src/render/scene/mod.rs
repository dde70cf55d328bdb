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
//! Layout: `dto.rs` holds the serde DTO (the module's only serde), `limits.rs` the limits
//! and the resolvers, `types.rs` the validated types, `lift.rs` the lifting of the one
//! into the other and the checks a hand-built [`Scene`] passes too. Each is re-exported
//! here, so every item is named `lensfit::render::scene::X`.
//!
//! Contact points: [`crate::render`] renders a [`Scene`]; the ground-truth tracer builds its
//! own scene from [`Scene::objects`]; the environment images stay encoded bytes here and are
//! decoded by [`crate::envmap`] when a frame is prepared.

mod dto;
mod lift;
mod limits;
mod types;

pub use dto::{
    CameraDto, CubeFacesDto, DomainsDto, EnvironmentDto, GlassDto, KayGreenbergDto, LightDto,
    MaterialDto, MeshDto, ObjectDto, OpaqueDto, SceneDto, ShapeDto,
};
pub use limits::{
    DirResolver, FileBytes, IOR_RANGE, MAX_COORDINATE, RefuseFiles, Resolver, SceneLimits,
};
pub use types::{
    CameraSpec, EnvironmentSpec, Glass, KayGreenberg, LensShape, Light, Material, MeshShape,
    Object, Opaque, RefractionModel, Scene, SceneSettings, Shape, SphereShape, default_lights, sag,
};

#[cfg(test)]
mod tests;
