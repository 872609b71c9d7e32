//! The sweep file: its TOML, the grid of axes it spans, and loading and checking it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::run::metrics_of;
use super::*;
use crate::error::{Error, Result};
use crate::scenario::{LoadedScenario, RuleOverrides, Scenario};
use crate::shard::Provenance;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct SweepToml {
    /// The base scenario, relative to the sweep file; the built-in default when absent.
    pub(super) base: Option<PathBuf>,
    /// Dotted keys set on the base for every run.
    #[serde(default)]
    pub(super) set: toml::Table,
    #[serde(default)]
    pub(super) axes: toml::Table,
    #[serde(default)]
    pub(super) rulebases: BTreeMap<String, RuleSetToml>,
    #[serde(default)]
    pub(super) limits: BTreeMap<String, LimitToml>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RuleSetToml {
    pub(super) arm: Option<PathBuf>,
    pub(super) platform: Option<PathBuf>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub(super) enum LimitToml {
    Max(f64),
    Range { min: Option<f64>, max: Option<f64> },
}

/// One axis: its name and, per value, the dotted keys it sets (and, for the rule-base axis,
/// the set it names).
#[derive(Debug, Clone)]
pub(super) struct Axis {
    pub(super) name: String,
    pub(super) values: Vec<AxisValue>,
}

#[derive(Debug, Clone)]
pub(super) struct AxisValue {
    /// How the value reads in the summary.
    pub(super) label: serde_json::Value,
    pub(super) keys: Vec<(String, toml::Value)>,
    pub(super) rules: Option<RuleOverrides>,
}

pub(super) fn line_of(text: &str, needle: &str) -> usize {
    text.lines().position(|l| l.contains(needle)).map_or(1, |k| k + 1)
}

/// The `[axes]` table: a list of values per key, or a list of tables that set several keys
/// together (zipped).
pub(super) fn value_axes(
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
pub(super) fn rulebase_axis(
    sets: &BTreeMap<String, RuleSetToml>,
    resolve: &dyn Fn(&Path) -> PathBuf,
) -> Option<Axis> {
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
        let text = crate::input::read_text(path)?;
        let file: SweepToml = crate::input::parse_toml(&text, path)?;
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
                let base_text = crate::input::read_referenced(&b, path, "base", "scenario")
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
    pub(super) fn add_run_inputs_to_provenance(&mut self, runs: usize) -> Result<()> {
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
    pub(super) fn coordinates(&self, mut index: usize) -> Vec<usize> {
        let mut out = vec![0; self.axes.len()];
        for (k, axis) in self.axes.iter().enumerate().rev() {
            out[k] = index % axis.values.len();
            index /= axis.values.len();
        }
        out
    }

    /// The axis values of run `index`, for the summary.
    pub(super) fn labels(&self, index: usize) -> BTreeMap<String, serde_json::Value> {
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
    pub(super) fn check_limits(&self) -> Result<()> {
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
}

/// `scenario` with `key` (dotted) set to `value`; the message names the key.
pub(super) fn apply<'a>(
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
