//! lensfit's one integration-test binary (one binary links once).

mod auto;
mod cli_faults;
mod common;
mod decompose;
mod envmap;
mod fit;
mod fit_cli;
mod fuzz_corpus;
mod gltf_write;
mod mesh;
mod optics;
mod raytrace;
mod real_glass;
mod references;
mod render;
mod render_paraxial;
mod server;
mod trade;
mod unseen_shapes;
mod web;
