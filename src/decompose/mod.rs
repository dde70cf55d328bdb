//! Lens domains (Sec. 6, Fig. 6): splits a mesh into edge-connected domains, each
//! approximated by its own lens, under an error budget.

mod engine;
mod graph;
