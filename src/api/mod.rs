//! The serde types of lensfit's JSON contracts, shared by the CLI and the HTTP server.

pub mod fit;
pub mod request;
