//! Mamdani fuzzy inference with rule bases in IEC 61131-7 FCL.
//!
//! [`fcl`] reads and writes the files into a [`FunctionBlock`] (the model: names, terms,
//! rules); [`Engine`] compiles one into flat arrays and evaluates it without allocating and
//! with the centroid integrated exactly over the piecewise-linear aggregate. [`export`] writes
//! them for C++ fuzzylite.

pub(crate) mod engine;
pub mod export;
pub mod fcl;
pub mod fld;
mod model;

pub use engine::Engine;
pub use model::*;
