//! lensfit's one integration-test binary (one binary links once).

mod common;
mod optics;
mod server;
