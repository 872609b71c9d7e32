//! mm: the soft-computing mobile-manipulator controllers of Abdessemed & Benmahammed's chapter,
//! simulated deterministically so that every run can be recorded and replayed bit for bit.

pub mod analysis;
pub mod control;
pub mod error;
pub mod evolve;
pub mod fuzzy;
pub mod math;
pub mod model;
pub mod record;
pub mod regress;
pub mod replay;
pub mod report;
pub mod scenario;
pub mod sim;

pub use error::{Error, Result};

/// The `mm.v1` wire types generated from `schemas/` (kept apart from the model types; the
/// recorder converts between them).
#[allow(clippy::all)]
pub mod wire {
    include!(concat!(env!("OUT_DIR"), "/mm.v1.rs"));
}
