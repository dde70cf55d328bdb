//! # lensfit
//!
//! lensfit approximates a translucent triangle mesh as one or several thick spherical
//! lenses and renders its refractions cheaply from environment maps, after Patow &
//! Delrieux, *Shape Approximation for Low-Cost Refraction Models*.
//!
//! The pipeline runs one way: a [`mesh::Mesh`] is loaded and validated; [`fit`] finds
//! its principal plane by total least squares and fits each side with the paper's
//! `F(u,z) = (z−z0) − ρ(u + (z−z0)²/2) = 0`, giving a [`fit::Lens`]; [`decompose`]
//! splits complex meshes into several lens domains under an optical error budget;
//! [`render`] rasterises a scene and refracts through the lenses with any of the
//! refraction models, looking up an [`envmap`]. [`optics`] is the pure `f64` layer
//! under both: exact vector Snell, the paraxial transfer of eq. 6–8, exact traces
//! through two spherical caps, and the mirrors of Procedure 1. [`api`] holds the
//! serde types of the JSON contracts, shared by the CLI and the HTTP [`server`].
#![warn(missing_docs)]

pub mod api;
pub mod decompose;
pub mod envmap;
pub mod error;
pub mod files;
pub mod fit;
pub mod interrupt;
pub mod math;
pub mod mesh;
pub mod optics;
pub mod render;
#[cfg(feature = "server")]
pub mod server;
pub mod trade;

pub use error::{Error, ErrorClass, Result};
