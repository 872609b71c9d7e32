//! mm: the soft-computing mobile-manipulator controllers of Abdessemed & Benmahammed's chapter,
//! simulated deterministically so that every run can be recorded and replayed bit for bit.
//!
//! The crate map follows the data path (ARCHITECTURE.md, "The data path"; its module table
//! lists every module with its layer, and `tests/architecture.rs` keeps it true):
//!
//! ```text
//! scenario → sim ─Observer→ record → MCAP file → read → replay / analysis / regress / export
//!                                        ↑                         ↓           diff
//!                 format (names, version, schemas, model ↔ wire)  sweep → evolve
//! ```
//!
//! * [`math`], [`error`], [`parallel`], [`wire`]: libm and IEEE-exact max/min, the one error
//!   type, index-ordered threads, the generated protobuf types.
//! * [`model`], [`fuzzy`], [`control`]: the plant and the chapter's controllers, pure steps.
//! * [`scenario`], [`sim`]: what to run and the multi-rate loop that runs it, with
//!   [`sim::Observer`] hooks for whoever watches; [`report`] prints its summary.
//! * [`format`]: the file contract shared by writers and readers.
//! * [`record`]: the recorder (an observer), the writer thread and the live view.
//! * [`read`]: the streaming chunk walker, the embedded scenario and time windows through the
//!   chunk index, for every reader.
//! * [`replay`], [`analysis`], [`regress`]: the tools that read files; [`shard`] splits a suite
//!   or a sweep over machines; [`export`] writes a recording's channels as Parquet or CSV
//!   tables, and [`diff`] lines two recordings up by controller step.
//! * [`sweep`]: a scenario over a grid of starts, payloads, friction and trajectories.
//! * [`evolve`]: the GA and EP that find rule bases, and their recordings.
//! * [`cli`], [`input`], [`fsutil`]: what the binaries share, input files read whole and
//!   checked, and output files renamed into place.

#![warn(missing_docs)]

pub mod analysis;
pub mod cli;
pub mod control;
pub mod diff;
pub mod error;
pub mod evolve;
pub mod export;
pub mod format;
pub mod fsutil;
pub mod fuzzy;
pub mod input;
pub mod math;
pub mod model;
pub mod parallel;
pub mod read;
pub mod record;
pub mod regress;
pub mod replay;
pub mod report;
pub mod scenario;
pub mod shard;
pub mod sim;
pub mod sweep;

pub use error::{Error, Result};

/// The `mm.v1` wire types generated from `schemas/` (kept apart from the model types;
/// `format::convert` converts between them). Generated code: its fields are documented in
/// the `.proto` files, not here.
#[allow(clippy::all, missing_docs)]
pub mod wire {
    include!(concat!(env!("OUT_DIR"), "/mm.v1.rs"));
}
