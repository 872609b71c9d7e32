//! Running a grid (or its shard) on threads, resuming from run entries, and each run's metrics.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::summary::{summarise, Head};
use super::*;
use crate::error::{Error, Result};
use crate::scenario::LoadedScenario;
use crate::shard::Provenance;

impl Sweep {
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
    pub(super) fn run_one(&self, index: usize, options: &SweepOptions) -> Option<RunResult> {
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
    pub(super) fn resumable(
        &self,
        options: &SweepOptions,
        indices: &[usize],
    ) -> Result<BTreeMap<usize, RunResult>> {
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
            let Ok(entry) = crate::input::read_json::<RunEntry>(&path) else {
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
pub(super) struct RunEntry {
    pub(super) format: String,
    pub(super) provenance: Provenance,
    /// Of the recording written with it, when one was.
    pub(super) recording: Option<Fingerprint>,
    pub(super) run: RunResult,
}

/// What identifies a run's recording without reading it all: its length and the SHA-256 of
/// its last 64 KiB, which hold the MCAP summary (every chunk's offset and size), the footer
/// with the summary's CRC, and the closing magic. A truncated file, one cut short by a
/// crash and one of another run differ in it. Hashing whole recordings made a recorded sweep
/// 8 % slower (1.8 GB for the robustness grid); this reads 64 KiB per run, and only on resume.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub(super) struct Fingerprint {
    pub(super) bytes: u64,
    tail_sha256: String,
}

impl Fingerprint {
    const TAIL: usize = 64 * 1024;

    pub(super) fn of(bytes: &[u8]) -> Self {
        Fingerprint {
            bytes: bytes.len() as u64,
            tail_sha256: crate::shard::sha256_hex(&bytes[bytes.len().saturating_sub(Self::TAIL)..]),
        }
    }

    /// Whether the file at `path` is the recording this fingerprint was taken of.
    pub(super) fn matches(&self, path: &Path) -> bool {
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
pub(super) fn run_file_name(index: usize, extension: &str) -> String {
    format!("run-{index:04}.{extension}")
}

/// The index in a `run-NNNN.EXT` name.
pub(super) fn run_index_of(path: &Path, extension: &str) -> Option<usize> {
    let name = path.file_name()?.to_str()?;
    let digits = name
        .strip_prefix("run-")?
        .strip_suffix(&format!(".{extension}"))?;
    digits
        .bytes()
        .all(|b| b.is_ascii_digit())
        .then(|| digits.parse().ok())?
}

pub(super) fn progress(done: usize, total: usize) {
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
pub(super) fn metrics_of(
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

pub(super) fn flatten(prefix: &str, value: &serde_json::Value, out: &mut BTreeMap<String, f64>) {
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
