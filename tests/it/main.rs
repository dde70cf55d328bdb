//! lensfit's one integration-test binary (one binary links once).

mod common;
mod decompose;
mod fit;
mod optics;
