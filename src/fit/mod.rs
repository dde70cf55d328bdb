//! The paper's shape approximation for one lens domain (Sec. 3): principal plane by
//! total least squares ([`plane`]), the `F(u,z)` fit of each side ([`surface`]) and
//! the [`Lens`] they make ([`lens`]). Does no IO.

pub mod lens;

pub use lens::Lens;
