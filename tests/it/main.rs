//! lensfit's one integration-test binary (one binary links once).

mod common;
mod raytrace;
mod envmap;
mod optics;
mod fit;
