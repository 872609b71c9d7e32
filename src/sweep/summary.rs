//! The summary of a grid's runs: aggregates, limits broken, merge, CSV and text.

use std::collections::BTreeMap;
use std::path::PathBuf;

use super::*;
use crate::error::Result;

use crate::shard::{Provenance, Shard};

pub(super) fn median(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    }
}

/// Aggregates and violations from runs sorted by index.
/// A summary's fields besides its runs.
pub(super) struct Head {
    pub(super) sweep: PathBuf,
    pub(super) provenance: Provenance,
    pub(super) shard: Option<Shard>,
    pub(super) grid_runs: usize,
    pub(super) axes: Vec<String>,
    pub(super) limits: BTreeMap<String, Limit>,
}

pub(super) fn summarise(head: Head, mut runs: Vec<RunResult>) -> Summary {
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

pub(super) fn account(summary: &Summary) -> String {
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
