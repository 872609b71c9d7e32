//! A sweep as a test set (issue 10): the GA and the EP can score a rule base by what
//! `mm-sweep` measures, over every run of a sweep file, instead of (or as well as) their own
//! test runs. A rule base evolved on one start only was measured worse over the start headings
//! than the hand-designed one; this is how to evolve for the grid.
//!
//! Each run is the sweep's own scenario (axes, `[set]` and rule-base sets applied) with the
//! candidate in place of the rule base being evolved, simulated without a recording. The
//! metrics are the simulation's own error statistics, which equal `mm-analyze`'s on the
//! recording (`tests/analyze.rs`; `tests/evolve.rs` holds this cost against `mm-sweep`).

use crate::math::Bounded;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::fuzzy::Engine;
use crate::scenario::LoadedScenario;
use crate::sim::RunSummary;

/// `[ga.fitness.sweep]`, `[ep.fitness.sweep]`: the sweep and how its runs make a cost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFitnessConfig {
    /// The sweep file, relative to the config file (`mm-evolve --sweep`: to the working
    /// directory).
    pub file: PathBuf,
    /// Which error of each run.
    #[serde(default)]
    pub metric: SweepMetric,
    /// How the runs' errors combine.
    #[serde(default)]
    pub aggregate: SweepAggregate,
    /// Cost added per millimetre of the aggregate.
    #[serde(default = "one")]
    pub weight_per_mm: f64,
}

fn one() -> f64 {
    1.0
}

/// A run's error, by its `mm-analyze --json` key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum SweepMetric {
    /// `ee_error_after_settle.max_m`.
    #[default]
    #[serde(rename = "ee_error_after_settle.max_m")]
    AfterSettleMax,
    /// `ee_error_after_settle.rms_m`.
    #[serde(rename = "ee_error_after_settle.rms_m")]
    AfterSettleRms,
    /// `ee_error_whole_run.max_m`.
    #[serde(rename = "ee_error_whole_run.max_m")]
    WholeRunMax,
    /// `ee_error_whole_run.rms_m`.
    #[serde(rename = "ee_error_whole_run.rms_m")]
    WholeRunRms,
}

impl SweepMetric {
    fn of(self, s: &RunSummary) -> f64 {
        match self {
            SweepMetric::AfterSettleMax => s.after_settle.max_m,
            SweepMetric::AfterSettleRms => s.after_settle.rms_m(),
            SweepMetric::WholeRunMax => s.whole_run.max_m,
            SweepMetric::WholeRunRms => s.whole_run.rms_m(),
        }
    }
}

/// Worst over the runs (the default: a controller is as good as its worst case) or mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SweepAggregate {
    /// The largest run error.
    #[default]
    Worst,
    /// The mean, summed in run order.
    Mean,
}

/// Which of a scenario's two rule bases a candidate replaces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RuleSlot {
    /// The GA's.
    Precompensator,
    /// The EP's.
    Platform,
}

/// The sweep's runs, loaded once.
#[derive(Debug, Clone)]
pub struct SweepTestSet {
    runs: Vec<LoadedScenario>,
    config: SweepFitnessConfig,
    slot: RuleSlot,
}

impl SweepTestSet {
    /// Loads `config.file` (resolved against `relative_to`, a directory) with every run's
    /// scenario checked, as `mm-sweep` does before its first run.
    pub fn load(config: &SweepFitnessConfig, relative_to: &Path, slot: RuleSlot) -> Result<Self> {
        let path = if config.file.is_relative() {
            relative_to.join(&config.file)
        } else {
            config.file.clone()
        };
        let sweep = crate::sweep::Sweep::load(&path, crate::sweep::DEFAULT_MAX_RUNS)?;
        let runs = (0..sweep.len())
            .map(|i| sweep.scenario(i))
            .collect::<Result<_>>()?;
        Ok(SweepTestSet {
            runs,
            config: config.clone(),
            slot,
        })
    }

    /// Runs in the test set.
    pub fn len(&self) -> usize {
        self.runs.len()
    }

    /// Whether it has no runs (a sweep always has one at least).
    pub fn is_empty(&self) -> bool {
        self.runs.is_empty()
    }

    /// Each run's error with `engine` in place, in run order [m]; NaN for a run that diverged.
    pub fn errors_m(&self, engine: &Engine) -> Vec<f64> {
        (0..self.runs.len())
            .map(|i| self.run_error_m(engine, i))
            .collect()
    }

    /// Run `index`'s error with `engine` in place [m]; NaN when it diverged. One work item of
    /// an evolution's generation ([`super::evaluate`]).
    pub(crate) fn run_error_m(&self, engine: &Engine, index: usize) -> f64 {
        let mut loaded = self.runs[index].clone();
        match self.slot {
            RuleSlot::Precompensator => loaded.precompensator_rules.engine = engine.clone(),
            RuleSlot::Platform => loaded.platform_rules.engine = engine.clone(),
        }
        let summary = crate::sim::run(&loaded, &mut crate::sim::NoObserver);
        if summary.non_finite.is_some() {
            f64::NAN
        } else {
            self.config.metric.of(&summary)
        }
    }

    /// The aggregate error [m]; NaN when any run diverged.
    pub(crate) fn aggregate_m(&self, engine: &Engine) -> f64 {
        self.aggregate_of(&self.errors_m(engine))
    }

    /// The aggregate of the runs' errors, in run order [m]; NaN when any run diverged.
    pub(crate) fn aggregate_of(&self, errors_m: &[f64]) -> f64 {
        if errors_m.iter().any(|e| !e.is_finite()) {
            return f64::NAN;
        }
        match self.config.aggregate {
            SweepAggregate::Worst => errors_m.iter().fold(0.0, |a: f64, &b| a.at_least(b)),
            SweepAggregate::Mean => errors_m.iter().sum::<f64>() / errors_m.len().max(1) as f64,
        }
    }

    /// What it adds to a cost: `weight_per_mm` × the aggregate in millimetres.
    pub fn cost(&self, engine: &Engine) -> f64 {
        self.cost_of(self.aggregate_m(engine))
    }

    /// The cost of an aggregate error already computed.
    pub(crate) fn cost_of(&self, aggregate_m: f64) -> f64 {
        self.config.weight_per_mm * aggregate_m * 1e3
    }
}
