//! lensfit's one integration-test binary (one binary links once).

mod common;
mod envmap;
mod fit;
mod optics;
mod raytrace;
mod references;
