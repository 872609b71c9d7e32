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

pub mod figures;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::scenario::{LoadedScenario, RuleOverrides, Scenario};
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

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepToml {
    /// The base scenario, relative to the sweep file; the built-in default when absent.
    base: Option<PathBuf>,
    /// Dotted keys set on the base for every run.
    #[serde(default)]
    set: toml::Table,
    #[serde(default)]
    axes: toml::Table,
    #[serde(default)]
    rulebases: BTreeMap<String, RuleSetToml>,
    #[serde(default)]
    limits: BTreeMap<String, LimitToml>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RuleSetToml {
    arm: Option<PathBuf>,
    platform: Option<PathBuf>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum LimitToml {
    Max(f64),
    Range { min: Option<f64>, max: Option<f64> },
}

/// One axis: its name and, per value, the dotted keys it sets (and, for the rule-base axis,
/// the set it names).
#[derive(Debug, Clone)]
struct Axis {
    name: String,
    values: Vec<AxisValue>,
}

#[derive(Debug, Clone)]
struct AxisValue {
    /// How the value reads in the summary.
    label: serde_json::Value,
    keys: Vec<(String, toml::Value)>,
    rules: Option<RuleOverrides>,
}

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

fn line_of(text: &str, needle: &str) -> usize {
    text.lines().position(|l| l.contains(needle)).map_or(1, |k| k + 1)
}

/// The `[axes]` table: a list of values per key, or a list of tables that set several keys
/// together (zipped).
fn value_axes(
    table: &toml::Table,
    text: &str,
    invalid: &dyn Fn(usize, String) -> Error,
) -> Result<Vec<Axis>> {
    let mut axes = Vec::new();
    for (name, values) in table {
        let line = line_of(text, name);
        let toml::Value::Array(values) = values else {
            return Err(invalid(line, format!("axis `{name}`: expected a list of values")));
        };
        if values.is_empty() {
            return Err(invalid(line, format!("axis `{name}` has no values")));
        }
        let zipped = values.iter().all(|v| v.is_table());
        let mut out = Vec::new();
        for v in values {
            let keys = if zipped {
                let t = v.as_table().expect("checked");
                t.iter().map(|(k, v)| (k.clone(), v.clone())).collect()
            } else {
                vec![(name.clone(), v.clone())]
            };
            out.push(AxisValue {
                label: serde_json::to_value(v).unwrap_or(serde_json::Value::Null),
                keys,
                rules: None,
            });
        }
        axes.push(Axis {
            name: name.clone(),
            values: out,
        });
    }
    Ok(axes)
}

/// The `[rulebases]` table as one more axis, named `rulebases`; none when it is empty.
fn rulebase_axis(sets: &BTreeMap<String, RuleSetToml>, resolve: &dyn Fn(&Path) -> PathBuf) -> Option<Axis> {
    if sets.is_empty() {
        return None;
    }
    let values = sets
        .iter()
        .map(|(name, set)| AxisValue {
            label: serde_json::Value::String(name.clone()),
            keys: Vec::new(),
            rules: Some(RuleOverrides {
                precompensator: set.arm.as_deref().map(resolve),
                platform: set.platform.as_deref().map(resolve),
            }),
        })
        .collect();
    Some(Axis {
        name: "rulebases".into(),
        values,
    })
}

impl From<&LimitToml> for Limit {
    fn from(l: &LimitToml) -> Limit {
        match *l {
            LimitToml::Max(max) => Limit {
                min: None,
                max: Some(max),
            },
            LimitToml::Range { min, max } => Limit { min, max },
        }
    }
}

impl Sweep {
    /// Reads and checks a sweep file: keys that exist, values that validate for every run,
    /// limits on metrics that exist, a grid no larger than `max_runs`.
    pub fn load(path: &Path, max_runs: usize) -> Result<Sweep> {
        let text = crate::error::read_text(path)?;
        let file: SweepToml = crate::error::parse_toml(&text, path)?;
        let dir = path.parent().map(Path::to_path_buf);
        let resolve = |p: &Path| match &dir {
            Some(d) if p.is_relative() => d.join(p),
            _ => p.to_path_buf(),
        };
        let mut provenance = Provenance::of_this_build();
        provenance.add("sweep", path, text.as_bytes());
        let (base, base_dir) = match &file.base {
            Some(b) => {
                let b = resolve(b);
                let base_text = crate::error::read_referenced(&b, path, "base", "scenario")
                    .map_err(|e| crate::scenario::at_line(e, path, &text))?;
                provenance.add("base", &b, base_text.as_bytes());
                (
                    crate::scenario::parse_scenario(&base_text, &b)?,
                    b.parent().map(Path::to_path_buf),
                )
            }
            None => (Scenario::default(), None),
        };
        let invalid = |line: usize, message: String| Error::Parse {
            path: path.to_path_buf(),
            line,
            column: 1,
            message,
        };
        let mut base = base;
        for (key, value) in &file.set {
            base = apply(&base, [(key.as_str(), value)])
                .map_err(|m| invalid(line_of(&text, key), format!("[set]: {m}")))?;
        }
        let mut axes = value_axes(&file.axes, &text, &invalid)?;
        if let Some(axis) = rulebase_axis(&file.rulebases, &resolve) {
            axes.push(axis);
        }
        let runs = axes
            .iter()
            .try_fold(1usize, |n, a| n.checked_mul(a.values.len()))
            .unwrap_or(usize::MAX);
        if runs > max_runs {
            return Err(Error::invalid(
                path,
                "axes",
                format!("the grid has {runs} runs, more than --max-runs {max_runs}"),
            ));
        }
        let limits = file
            .limits
            .iter()
            .map(|(k, l)| (k.clone(), Limit::from(l)))
            .collect();
        let mut sweep = Sweep {
            path: path.to_path_buf(),
            base,
            base_dir,
            axes,
            limits,
            text,
            provenance,
        };
        // Every key of every axis value, on the base, before anything runs: a bad key is named
        // with its line, a bad value with the run's axis values and the field.
        for axis in &sweep.axes {
            for value in &axis.values {
                for (key, v) in &value.keys {
                    apply(&sweep.base, [(key.as_str(), v)])
                        .map_err(|m| invalid(line_of(&sweep.text, key), m))?;
                }
            }
        }
        sweep.add_run_inputs_to_provenance(runs)?;
        sweep.check_limits()?;
        Ok(sweep)
    }

    /// Every run's rule bases and sampled path go into the provenance, so that shards merge
    /// only when they ran on the same inputs.
    fn add_run_inputs_to_provenance(&mut self, runs: usize) -> Result<()> {
        for index in 0..runs {
            let loaded = self.scenario(index)?;
            for rules in [&loaded.precompensator_rules, &loaded.platform_rules] {
                self.provenance.add("rules", &rules.origin, rules.text.as_bytes());
            }
            if let Some(samples) = &loaded.samples {
                self.provenance
                    .add("path", &samples.origin, samples.text.as_bytes());
            }
        }
        Ok(())
    }

    /// Runs in the grid.
    pub fn len(&self) -> usize {
        self.axes.iter().map(|a| a.values.len()).product()
    }

    /// Whether the grid is empty (it never is: every axis has a value).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Axis value indices of run `index`: the last axis varies fastest.
    fn coordinates(&self, mut index: usize) -> Vec<usize> {
        let mut out = vec![0; self.axes.len()];
        for (k, axis) in self.axes.iter().enumerate().rev() {
            out[k] = index % axis.values.len();
            index /= axis.values.len();
        }
        out
    }

    /// The axis values of run `index`, for the summary.
    fn labels(&self, index: usize) -> BTreeMap<String, serde_json::Value> {
        self.axes
            .iter()
            .zip(self.coordinates(index))
            .map(|(a, k)| (a.name.clone(), a.values[k].label.clone()))
            .collect()
    }

    /// Run `index`'s scenario, validated, with its rule bases loaded: what the run simulates
    /// (and what `mm-evolve --sweep` puts a candidate rule base into).
    pub fn scenario(&self, index: usize) -> Result<LoadedScenario> {
        let values: Vec<&AxisValue> = self
            .axes
            .iter()
            .zip(self.coordinates(index))
            .map(|(axis, k)| &axis.values[k])
            .collect();
        // Each key was checked on its own in `load`; together they are applied at once.
        let keys = values
            .iter()
            .flat_map(|v| v.keys.iter().map(|(k, v)| (k.as_str(), v)));
        let mut scenario = apply(&self.base, keys).map_err(|m| Error::invalid(&self.path, "axes", m))?;
        let rules = values.iter().find_map(|v| v.rules.clone()).unwrap_or_default();
        scenario.name = format!("{}-{index:04}", scenario.name);
        let origin = PathBuf::from(format!("{}#{index}", self.path.display()));
        LoadedScenario::from_scenario(scenario, origin, self.base_dir.as_deref(), &rules).map_err(|e| {
            let values = serde_json::to_string(&self.labels(index)).unwrap_or_default();
            Error::invalid(&self.path, format!("run {index} {values}"), e.to_string())
        })
    }

    /// Limits must name metrics a run reports: checked on a 10 ms run of the first grid point.
    fn check_limits(&self) -> Result<()> {
        if self.limits.is_empty() {
            return Ok(());
        }
        let mut loaded = self.scenario(0)?;
        loaded.scenario.timing.duration_s = 0.01;
        // A move that ends within the 10 ms, so that every metric has samples; the keys do not
        // depend on the task's kind.
        let start_m = loaded.trajectory().position_m(0.0);
        loaded.scenario.task = crate::scenario::Task::line(start_m, start_m, 0.005);
        let metrics = metrics_of(&loaded, &self.path, false, None)?.0;
        for key in self.limits.keys() {
            if !metrics.contains_key(key) {
                let known: Vec<&str> = metrics.keys().map(String::as_str).take(12).collect();
                return Err(Error::Parse {
                    path: self.path.clone(),
                    line: line_of(&self.text, key),
                    column: 1,
                    message: format!(
                        "[limits]: no metric `{key}` (mm-analyze --json keys, dotted: {}, …)",
                        known.join(", ")
                    ),
                });
            }
        }
        Ok(())
    }

    /// Runs the grid (or its shard) and summarises it.
    pub fn run(&self, options: &SweepOptions) -> Result<Summary> {
        let indices: Vec<usize> = (0..self.len())
            .filter(|i| options.shard.is_none_or(|s| s.contains(*i)))
            .collect();
        for dir in [&options.out_dir, &options.entries_dir].into_iter().flatten() {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        let kept = match options.resume {
            true => self.resumable(options, &indices)?,
            false => BTreeMap::new(),
        };
        let to_run: Vec<usize> = indices
            .iter()
            .copied()
            .filter(|i| !kept.contains_key(i))
            .collect();
        let done = AtomicUsize::new(0);
        let stopped = || options.stop.as_ref().is_some_and(|s| s.load(Ordering::Relaxed));
        let runs = crate::parallel::map(&to_run, options.threads, |&index| {
            if stopped() {
                return None;
            }
            let result = self.run_one(index, options)?;
            let finished = done.fetch_add(1, Ordering::Relaxed) + 1;
            if options.progress {
                progress(kept.len() + finished, indices.len());
            }
            Some(result)
        });
        if options.progress {
            eprintln!();
        }
        // A summary of part of the grid would read as the whole sweep's (or a shard's, to
        // `merge`): none is made.
        let written = runs.iter().flatten().filter(|r| r.file.is_some()).count();
        let Some(runs) = runs.into_iter().collect::<Option<Vec<_>>>() else {
            let finished = kept.len() + done.load(Ordering::Relaxed);
            let files = match &options.out_dir {
                Some(dir) => format!("; the {written} recordings in {} are whole", dir.display()),
                None => String::new(),
            };
            let resume = match &options.entries_dir {
                Some(dir) => format!("; `--resume {}` runs the rest", dir.display()),
                None => String::new(),
            };
            return Err(Error::Interrupted {
                kept: format!(
                    "{finished} of {} runs finished, no summary was written{files}{resume}",
                    indices.len()
                ),
            });
        };
        let head = Head {
            sweep: self.path.clone(),
            provenance: self.provenance.clone(),
            shard: options.shard,
            grid_runs: self.len(),
            axes: self.axes.iter().map(|a| a.name.clone()).collect(),
            limits: self.limits.clone(),
        };
        let resumed = kept.len();
        let mut summary = summarise(head, kept.into_values().chain(runs).collect());
        summary.resumed = resumed;
        Ok(summary)
    }

    /// `None` when the sweep was stopped during the run (nothing is written for it).
    fn run_one(&self, index: usize, options: &SweepOptions) -> Option<RunResult> {
        let mut result = RunResult {
            index,
            axes: self.labels(index),
            metrics: BTreeMap::new(),
            file: None,
            error: None,
        };
        let mut recording = None;
        let outcome = self.scenario(index).and_then(|loaded| {
            let (metrics, bytes) = metrics_of(
                &loaded,
                &self.path,
                options.out_dir.is_some(),
                options.stop.clone(),
            )?;
            result.metrics = metrics;
            if let Some(dir) = &options.out_dir {
                let target = dir.join(run_file_name(index, "mcap"));
                result.file = Some(crate::fsutil::write_output(&target, true, "--out", &bytes)?);
                recording = Some(Fingerprint::of(&bytes));
            }
            Ok(())
        });
        match outcome {
            Err(Error::Interrupted { .. }) => return None,
            Err(e) => result.error = Some(e.to_string()),
            Ok(()) => {}
        }
        // After the recording, so an entry always speaks for a whole file. A run whose entry
        // cannot be written still counts in this summary; `--resume` runs it again.
        if let Some(dir) = &options.entries_dir {
            let entry = RunEntry {
                format: RUN_ENTRY_FORMAT.into(),
                provenance: self.provenance.clone(),
                recording,
                run: result.clone(),
            };
            if let Ok(json) = serde_json::to_string_pretty(&entry) {
                let target = dir.join(run_file_name(index, "json"));
                if let Err(e) = crate::fsutil::write_output(&target, true, "--out", (json + "\n").as_bytes())
                {
                    result.error.get_or_insert_with(|| e.to_string());
                }
            }
        }
        Some(result)
    }

    /// The runs of `indices` that `--resume` keeps: entries of this sweep whose recording,
    /// when recording, is still the file the entry names (by its [`Fingerprint`]). Every entry in the
    /// directory is checked, this shard's or not: one of another sweep means the directory
    /// is the wrong one, and is refused.
    fn resumable(&self, options: &SweepOptions, indices: &[usize]) -> Result<BTreeMap<usize, RunResult>> {
        let mut kept = BTreeMap::new();
        let Some(dir) = &options.entries_dir else {
            return Ok(kept);
        };
        let mut names: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| run_index_of(p, "json").is_some())
            .collect();
        names.sort();
        for path in names {
            let index = run_index_of(&path, "json").expect("filtered on the name");
            // Entries are written whole (by rename); one that does not parse is not an entry
            // of any sweep, and its run is simply run again.
            let Ok(entry) = crate::error::read_json::<RunEntry>(&path) else {
                continue;
            };
            if entry.format != RUN_ENTRY_FORMAT {
                return Err(Error::invalid(
                    &path,
                    "format",
                    format!("`{}`, expected `{RUN_ENTRY_FORMAT}`", entry.format),
                ));
            }
            self.provenance.check_same(&self.path, &entry.provenance, &path).map_err(|e| {
                Error::invalid(
                    &path,
                    "--resume",
                    format!("{} holds the runs of another sweep or build ({e}); resume in its own directory or start afresh", dir.display()),
                )
            })?;
            if entry.run.index != index || indices.binary_search(&index).is_err() {
                continue;
            }
            let mut run = entry.run;
            match &options.out_dir {
                Some(out) => {
                    let target = out.join(run_file_name(index, "mcap"));
                    let whole = match &entry.recording {
                        Some(fingerprint) => fingerprint.matches(&target),
                        None => run.error.is_some() && run.file.is_none(),
                    };
                    if !whole || (run.error.is_none() && run.file.as_deref() != Some(target.as_path())) {
                        continue;
                    }
                }
                // The metrics are the same without the recording; a fresh run would name none.
                None => run.file = None,
            }
            kept.insert(index, run);
        }
        Ok(kept)
    }
}

/// A run's summary entry, `run-NNNN.json`: what `--resume` reads back instead of running it.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunEntry {
    format: String,
    provenance: Provenance,
    /// Of the recording written with it, when one was.
    recording: Option<Fingerprint>,
    run: RunResult,
}

/// What identifies a run's recording without reading it all: its length and the SHA-256 of
/// its last 64 KiB, which hold the MCAP summary (every chunk's offset and size), the footer
/// with the summary's CRC, and the closing magic. A truncated file, one cut short by a
/// crash and one of another run differ in it. Hashing whole recordings made a recorded sweep
/// 8 % slower (1.8 GB for the robustness grid); this reads 64 KiB per run, and only on resume.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct Fingerprint {
    bytes: u64,
    tail_sha256: String,
}

impl Fingerprint {
    const TAIL: usize = 64 * 1024;

    fn of(bytes: &[u8]) -> Self {
        Fingerprint {
            bytes: bytes.len() as u64,
            tail_sha256: crate::shard::sha256_hex(&bytes[bytes.len().saturating_sub(Self::TAIL)..]),
        }
    }

    /// Whether the file at `path` is the recording this fingerprint was taken of.
    fn matches(&self, path: &Path) -> bool {
        use std::io::{Read, Seek, SeekFrom};
        let Ok(mut file) = std::fs::File::open(path) else {
            return false;
        };
        if file.metadata().map(|m| m.len()).ok() != Some(self.bytes) {
            return false;
        }
        let tail = (self.bytes as usize).min(Self::TAIL);
        let mut buffer = vec![0; tail];
        let read = file
            .seek(SeekFrom::Start(self.bytes - tail as u64))
            .and_then(|_| file.read_exact(&mut buffer));
        read.is_ok() && crate::shard::sha256_hex(&buffer) == self.tail_sha256
    }
}

/// `run-0042.mcap`, `run-0042.json`.
fn run_file_name(index: usize, extension: &str) -> String {
    format!("run-{index:04}.{extension}")
}

/// The index in a `run-NNNN.EXT` name.
fn run_index_of(path: &Path, extension: &str) -> Option<usize> {
    let name = path.file_name()?.to_str()?;
    let digits = name
        .strip_prefix("run-")?
        .strip_suffix(&format!(".{extension}"))?;
    digits
        .bytes()
        .all(|b| b.is_ascii_digit())
        .then(|| digits.parse().ok())?
}

/// `scenario` with `key` (dotted) set to `value`; the message names the key.
fn apply<'a>(
    scenario: &Scenario,
    keys: impl IntoIterator<Item = (&'a str, &'a toml::Value)>,
) -> std::result::Result<Scenario, String> {
    // One serialisation and one parse per run, whatever the number of keys.
    let mut table = toml::Table::try_from(scenario).map_err(|e| e.to_string())?;
    let mut named = Vec::new();
    for (key, value) in keys {
        let parts: Vec<&str> = key.split('.').collect();
        let (leaf, sections) = parts.split_last().expect("split gives one part at least");
        let mut at = &mut table;
        for s in sections {
            at = at
                .entry((*s).to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .ok_or_else(|| format!("key `{key}`: `{s}` is not a section"))?;
        }
        // An integer where the base has a float is the float (TOML writes 0 for 0.0).
        let value = match (at.get(*leaf), value) {
            (Some(toml::Value::Float(_)), toml::Value::Integer(i)) => toml::Value::Float(*i as f64),
            _ => value.clone(),
        };
        at.insert((*leaf).to_string(), value);
        named.push(key);
    }
    toml::Value::Table(table)
        .try_into::<Scenario>()
        .map_err(|e| format!("key `{}`: {}", named.join("`, `"), e.message().trim()))
}

fn progress(done: usize, total: usize) {
    let width = 30;
    let filled = done * width / total.max(1);
    eprint!(
        "\r[{}{}] {done}/{total} runs",
        "#".repeat(filled),
        " ".repeat(width - filled)
    );
}

/// A run's metrics, flattened to dotted keys, and its recording when `record`. Recorded, the
/// bytes are analysed as `mm-analyze` does; not, the metrics come from the simulation as it
/// runs (`analysis::stream::MetricsObserver`), bit for bit the same numbers at the cost of the
/// simulation alone (ARCHITECTURE.md, "Sweeps"). On this thread only: the sweep's workers keep
/// the cores busy.
fn metrics_of(
    loaded: &LoadedScenario,
    sweep: &Path,
    record: bool,
    stop: Option<Arc<AtomicBool>>,
) -> Result<(BTreeMap<String, f64>, Vec<u8>)> {
    let origin = PathBuf::from(format!("{}:{}", sweep.display(), loaded.scenario.name));
    let (metrics, summary, bytes) = if record {
        let mut out = std::io::Cursor::new(Vec::new());
        let (summary, _) =
            crate::record::record_inline_to(loaded, &mut out, true, stop).map_err(|e| e.at(&origin))?;
        let bytes = out.into_inner();
        // A stopped or non-finite run is refused below, unanalysed.
        let metrics = match summary.stopped_early || summary.non_finite.is_some() {
            true => None,
            false => Some(crate::analysis::stream::metrics_of_bytes(&bytes, &origin)?),
        };
        (metrics, summary, bytes)
    } else {
        let (metrics, summary) = crate::analysis::stream::metrics_of_run(loaded, &origin, stop);
        (Some(metrics), summary, Vec::new())
    };
    if summary.stopped_early {
        return Err(Error::Interrupted {
            kept: format!("{} stopped at step {}", origin.display(), summary.arm_steps),
        });
    }
    if let Some(e) = summary.non_finite_error(&origin) {
        return Err(e);
    }
    let metrics = metrics.expect("a run that ended normally is analysed");
    let value =
        serde_json::to_value(&metrics).map_err(|e| Error::invalid(&origin, "metrics", e.to_string()))?;
    let mut flat = BTreeMap::new();
    flatten("", &value, &mut flat);
    Ok((flat, bytes))
}

fn flatten(prefix: &str, value: &serde_json::Value, out: &mut BTreeMap<String, f64>) {
    match value {
        serde_json::Value::Number(n) => {
            if let Some(v) = n.as_f64() {
                out.insert(prefix.to_string(), v);
            }
        }
        serde_json::Value::Object(map) => {
            for (k, v) in map {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, v, out);
            }
        }
        serde_json::Value::Array(items) if items.iter().all(|v| v.is_number()) => {
            for (i, v) in items.iter().enumerate() {
                flatten(&format!("{prefix}[{i}]"), v, out);
            }
        }
        _ => {}
    }
}

fn median(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    }
}

/// Aggregates and violations from runs sorted by index.
/// A summary's fields besides its runs.
struct Head {
    sweep: PathBuf,
    provenance: Provenance,
    shard: Option<Shard>,
    grid_runs: usize,
    axes: Vec<String>,
    limits: BTreeMap<String, Limit>,
}

fn summarise(head: Head, mut runs: Vec<RunResult>) -> Summary {
    let Head {
        sweep,
        provenance,
        shard,
        grid_runs,
        axes,
        limits,
    } = head;
    runs.sort_by_key(|r| r.index);
    let reported: Vec<String> = REPORTED
        .iter()
        .map(|s| s.to_string())
        .chain(limits.keys().cloned())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let mut aggregates = BTreeMap::new();
    for axis in &axes {
        let mut by_value: BTreeMap<String, BTreeMap<String, Vec<f64>>> = BTreeMap::new();
        for r in &runs {
            let label = r.axes.get(axis).map_or_else(String::new, |v| v.to_string());
            let entry = by_value.entry(label).or_default();
            for m in &reported {
                if let Some(v) = r.metrics.get(m) {
                    entry.entry(m.clone()).or_default().push(*v);
                }
            }
        }
        let axis_aggregates = by_value
            .into_iter()
            .map(|(label, metrics)| {
                let metrics = metrics
                    .into_iter()
                    .map(|(m, mut values)| {
                        values.sort_by(f64::total_cmp);
                        let worst = *values.last().expect("one value at least");
                        (
                            m,
                            Aggregate {
                                worst,
                                median: median(&values),
                                runs: values.len(),
                            },
                        )
                    })
                    .collect();
                (label, metrics)
            })
            .collect();
        aggregates.insert(axis.clone(), axis_aggregates);
    }
    let mut violations = Vec::new();
    for r in &runs {
        if r.error.is_some() {
            continue;
        }
        for (metric, limit) in &limits {
            let value = r.metrics.get(metric).copied();
            let broken = match value {
                None => true,
                // A NaN breaks every bound.
                Some(v) => v.is_nan() || limit.max.is_some_and(|m| v > m) || limit.min.is_some_and(|m| v < m),
            };
            if broken {
                violations.push(Violation {
                    index: r.index,
                    axes: r.axes.clone(),
                    metric: metric.clone(),
                    value,
                    limit: *limit,
                });
            }
        }
    }
    Summary {
        format: SUMMARY_FORMAT.into(),
        sweep,
        provenance,
        shard,
        grid_runs,
        axes,
        limits,
        runs,
        aggregates,
        violations,
        resumed: 0,
    }
}

/// Shard summaries joined into the whole: the same bytes as one unsharded run's summary.
/// Refused: summaries of another sweep, build or inputs (the provenance field that differs is
/// named with both values), a run in two summaries, and a grid not covered (the missing runs
/// and shards are named).
pub fn merge(parts: &[(PathBuf, Summary)]) -> Result<Summary> {
    crate::shard::merge(parts)
}

impl crate::shard::ShardReport for Summary {
    type Item = RunResult;
    type Key = usize;
    const FORMAT: &'static str = SUMMARY_FORMAT;
    const PART: &'static str = "summary";
    const ITEM: &'static str = "run";
    const ITEMS_FIELD: &'static str = "runs";

    fn format(&self) -> &str {
        &self.format
    }

    fn provenance(&self) -> &Provenance {
        &self.provenance
    }

    fn other_job(&self, other: &Self) -> Option<(&'static str, &'static str)> {
        let same = other.sweep == self.sweep
            && other.axes == self.axes
            && other.limits == self.limits
            && other.grid_runs == self.grid_runs;
        (!same).then_some(("sweep", "sweep"))
    }

    fn items(&self) -> &[RunResult] {
        &self.runs
    }

    fn key(item: &RunResult) -> usize {
        item.index
    }

    fn all_keys(&self) -> Vec<usize> {
        (0..self.grid_runs).collect()
    }

    fn shards(&self) -> Vec<Shard> {
        self.shard.into_iter().collect()
    }

    fn assemble(first: &Self, runs: Vec<RunResult>, _shards: Vec<Shard>) -> Self {
        // A merged summary covers the whole grid: it has no shard.
        let head = Head {
            sweep: first.sweep.clone(),
            provenance: first.provenance.clone(),
            shard: None,
            grid_runs: first.grid_runs,
            axes: first.axes.clone(),
            limits: first.limits.clone(),
        };
        summarise(head, runs)
    }
}

/// `summary.csv`: a row per run, its axis values then the reported metrics, then the run's
/// error. Valid RFC 4180 through the `csv` crate (a field with a comma, quote or line break is
/// quoted, and only then), so any CSV reader gets the values back: a string axis value is its
/// text (`hand`, not `"hand"`), any other its JSON (`0.5`, `[0.3,0.3,0.3]`), a metric the
/// shortest decimal that reads back to the same f64, an absent one empty.
pub fn csv(summary: &Summary) -> String {
    let metrics: Vec<&String> = summary
        .aggregates
        .values()
        .flat_map(|v| v.values())
        .flat_map(|m| m.keys())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let mut out = ::csv::WriterBuilder::new()
        .terminator(::csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    let header = std::iter::once("run")
        .chain(summary.axes.iter().map(String::as_str))
        .chain(metrics.iter().map(|m| m.as_str()))
        .chain(std::iter::once("error"));
    // Writing into a Vec<u8> cannot fail.
    out.write_record(header).expect("in memory");
    for r in &summary.runs {
        let mut row = vec![r.index.to_string()];
        row.extend(summary.axes.iter().map(|a| match r.axes.get(a) {
            Some(serde_json::Value::String(text)) => text.clone(),
            Some(v) => v.to_string(),
            None => String::new(),
        }));
        row.extend(
            metrics
                .iter()
                .map(|m| r.metrics.get(*m).map_or_else(String::new, |v| format!("{v:?}"))),
        );
        row.push(r.error.clone().unwrap_or_default());
        out.write_record(&row).expect("in memory");
    }
    String::from_utf8(out.into_inner().expect("in memory")).expect("every field is UTF-8")
}

impl std::fmt::Display for Summary {
    /// The human-readable account: the worst run per reported metric and every broken limit.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&account(self))
    }
}

fn account(summary: &Summary) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let ok = summary.runs.iter().filter(|r| r.error.is_none()).count();
    let _ = writeln!(
        s,
        "{}: {} runs ({} ran, {} failed)",
        summary.sweep.display(),
        summary.runs.len(),
        ok,
        summary.runs.len() - ok
    );
    let mut metrics: Vec<&str> = REPORTED.to_vec();
    for k in summary.limits.keys() {
        if !metrics.contains(&k.as_str()) {
            metrics.push(k);
        }
    }
    for m in metrics {
        let worst = summary
            .runs
            .iter()
            .filter_map(|r| r.metrics.get(m).map(|v| (*v, r)))
            .max_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((v, r)) = worst {
            let _ = writeln!(
                s,
                "  worst {m} = {v:.6e} in run {} {}",
                r.index,
                serde_json::to_string(&r.axes).unwrap_or_default()
            );
        }
    }
    for r in summary.runs.iter().filter(|r| r.error.is_some()) {
        let _ = writeln!(
            s,
            "FAILED run {} {}: {}",
            r.index,
            serde_json::to_string(&r.axes).unwrap_or_default(),
            r.error.as_deref().unwrap_or("")
        );
    }
    for v in &summary.violations {
        let bound = match (v.limit.min, v.limit.max) {
            (Some(lo), Some(hi)) => format!("[{lo}, {hi}]"),
            (None, Some(hi)) => format!("≤ {hi}"),
            (Some(lo), None) => format!("≥ {lo}"),
            (None, None) => "any".into(),
        };
        let value = v
            .value
            .map_or_else(|| "absent".to_string(), |x| format!("{x:.6e}"));
        let _ = writeln!(
            s,
            "LIMIT {} = {value} (limit {bound}) in run {} {}",
            v.metric,
            v.index,
            serde_json::to_string(&v.axes).unwrap_or_default()
        );
    }
    if summary.violations.is_empty() && ok == summary.runs.len() {
        let _ = writeln!(s, "every run within its limits");
    }
    s
}
