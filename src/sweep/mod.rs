//! `mm-sweep`: one scenario run over a grid of its own keys, rule-base sets as one more axis,
//! every run's metrics held against limits (ARCHITECTURE.md "Sweeps").
//!
//! A sweep file names a base scenario, `[axes]` (a dotted scenario key with a list of values,
//! or a named zipped group whose values are tables of dotted keys that change together),
//! optional `[rulebases]` (named sets of `arm`/`platform` rule bases: the `rulebases` axis) and
//! `[limits]` (upper bounds, or `{ min, max }`, on any metric key of `mm-analyze --json`). The
//! runs are the cartesian product of the axes in key order. Each run is recorded to memory,
//! analysed from those bytes exactly as `mm-analyze` would, and written out only if asked.
//! Runs are independent, so they are handed to threads by index and their results stored by
//! index: the summary and every file are the same bytes for any `--threads` and any sharding.
//!
//! `grid` reads the file and spans the grid, `run` runs it (threads, shards, resume, each
//! run's metrics), `summary` aggregates, merges and writes the results, [`figures`] draws
//! them. The types every part shares are here.

pub mod figures;
mod grid;
mod run;
mod summary;

use grid::Axis;
pub use summary::{csv, merge};

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::scenario::Scenario;
use crate::shard::{Provenance, Shard};

/// Identifies the summary format, for `mm-sweep merge`.
///
/// 2 (issue 22): `provenance` and, in a shard's summary, `shard`.
pub(crate) const SUMMARY_FORMAT: &str = "mm-sweep/2";

/// Identifies a run's summary entry (`run-NNNN.json`), what `--resume` reads.
pub(crate) const RUN_ENTRY_FORMAT: &str = "mm-sweep-run/1";

/// Largest grid run unless `--max-runs` says otherwise.
pub const DEFAULT_MAX_RUNS: usize = 10_000;

/// Metrics every summary reports besides those with limits.
const REPORTED: [&str; 4] = [
    "ee_error_after_settle.rms_m",
    "ee_error_after_settle.max_m",
    "ee_error_whole_run.max_m",
    "platform_final_error_m",
];

/// A bound on one metric.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Limit {
    /// Smallest value allowed.
    pub min: Option<f64>,
    /// Largest value allowed.
    pub max: Option<f64>,
}

/// A parsed sweep: its runs and limits.
#[derive(Debug, Clone)]
pub struct Sweep {
    /// The sweep file.
    pub path: PathBuf,
    base: Scenario,
    base_dir: Option<PathBuf>,
    axes: Vec<Axis>,
    /// Limits by metric key.
    pub limits: BTreeMap<String, Limit>,
    text: String,
    /// This build and the SHA-256 of the sweep file, the base scenario, every rule base and
    /// sampled path the runs read.
    pub provenance: Provenance,
}

/// Options of one sweep run.
#[derive(Debug, Clone, Default)]
pub struct SweepOptions {
    /// Where each run's MCAP goes (`run-NNNN.mcap`); none written when `None`.
    pub out_dir: Option<PathBuf>,
    /// Where each finished run's summary entry goes (`run-NNNN.json`, written after its
    /// recording), so that an interrupted or failed shard can be resumed; none when `None`.
    pub entries_dir: Option<PathBuf>,
    /// Skip the runs whose entry in `entries_dir` (and recording, when recording) is whole
    /// and of this sweep; run the rest. A directory with another sweep's entries is refused.
    pub resume: bool,
    /// Worker threads (at least 1).
    pub threads: usize,
    /// Run only this slice of the grid.
    pub shard: Option<Shard>,
    /// Print progress to stderr.
    pub progress: bool,
    /// Set (Ctrl-C, SIGTERM): runs under way stop at their next step and are dropped, no
    /// more start, and [`Sweep::run`] is [`Error::Interrupted`]; every recording already
    /// written is whole.
    pub stop: Option<Arc<AtomicBool>>,
}

/// One run's axis values and metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// Position in the grid.
    pub index: usize,
    /// Axis name → the value this run took.
    pub axes: BTreeMap<String, serde_json::Value>,
    /// Flattened `mm-analyze --json` metrics (numbers only), by dotted key.
    pub metrics: BTreeMap<String, f64>,
    /// The run's recording, when one was written.
    pub file: Option<PathBuf>,
    /// Why the run failed, if it did.
    pub error: Option<String>,
}

/// Worst and median of one metric over the runs that share one axis value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Aggregate {
    /// The largest value.
    pub worst: f64,
    /// The median (mean of the middle two for an even count).
    pub median: f64,
    /// Runs it covers.
    pub runs: usize,
}

/// A broken limit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Violation {
    /// The run.
    pub index: usize,
    /// Its axis values.
    pub axes: BTreeMap<String, serde_json::Value>,
    /// The metric.
    pub metric: String,
    /// Its value (NaN written as null when the run has none).
    pub value: Option<f64>,
    /// The bound it broke.
    pub limit: Limit,
}

/// `summary.json`: the runs, the per-axis aggregates and the broken limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// `SUMMARY_FORMAT`.
    pub format: String,
    /// The sweep file as given.
    pub sweep: PathBuf,
    /// What made it and from what; `merge` joins only equal ones.
    pub provenance: Provenance,
    /// The shard it covers; absent for the whole grid (a merged summary included).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
    /// Runs in the whole grid.
    pub grid_runs: usize,
    /// Axis names, in grid order.
    pub axes: Vec<String>,
    /// The limits.
    pub limits: BTreeMap<String, Limit>,
    /// The runs this summary holds, by index.
    pub runs: Vec<RunResult>,
    /// Axis → value (as text) → metric → aggregate.
    pub aggregates: BTreeMap<String, BTreeMap<String, BTreeMap<String, Aggregate>>>,
    /// Every broken limit, by run then metric.
    pub violations: Vec<Violation>,
    /// Runs `--resume` kept from an earlier run instead of running them (not in the file).
    #[serde(skip)]
    pub resumed: usize,
}

impl Summary {
    /// 0 when every run ran and met every limit; 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        let failed = self.runs.iter().any(|r| r.error.is_some());
        u8::from(failed || !self.violations.is_empty())
    }
}
