//! (module under construction)

pub mod npy;
pub mod raytrace;
pub mod score;
