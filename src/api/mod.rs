//! The serde types of lensfit's JSON contracts, shared by the CLI and the HTTP server.
//!
//! Each submodule holds the wire types of one contract (as DESIGN.md states them),
//! their validation into the library's plain math types, and the conversion back;
//! nothing below `api` sees serde.

pub mod auto;
pub mod fit;
pub mod gltf;
pub mod request;
pub mod trace;
pub mod trade;
