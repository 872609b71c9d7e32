//! Work split over machines (ARCHITECTURE.md "Shards and schedulers"): which slice of a sweep
//! or a regression suite this process runs, read from the flag or from the scheduler that
//! started it, and the provenance every shard's report carries so that `merge` joins only
//! reports of the same build and the same inputs.
//!
//! A shard `I/N` holds the items whose index is I modulo N. The index comes from `--shard I/N`,
//! or from Slurm's array variables (the task's place in its array, or with the count given by
//! `--shards N` or `MM_SHARD_COUNT`, the task id itself, so that one index resubmitted alone
//! keeps its shard), or from a Kubernetes Indexed Job's completion index with the count from
//! `--shards N` or `MM_SHARD_COUNT` (Kubernetes does not export the count).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Which slice of the work to run: items whose index ≡ `index` (mod `count`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This shard's 0-based index.
    pub index: usize,
    /// How many shards in all.
    pub count: usize,
}

/// Where errors about scheduler variables point.
const ENVIRONMENT: &str = "<environment>";

/// The Kubernetes completion index's companion: the shard count, which the Job knows as
/// `completions` but does not export.
pub(crate) const SHARD_COUNT_VARIABLE: &str = "MM_SHARD_COUNT";

impl Shard {
    /// Parses `I/N` with 0 ≤ I < N (0-based, as a Kubernetes Indexed Job's completion index
    /// or a Slurm array `--array=0-(N-1)`).
    pub fn parse(text: &str) -> std::result::Result<Shard, String> {
        let (i, n) = text
            .split_once('/')
            .ok_or_else(|| format!("`{text}` is not I/N"))?;
        let index: usize = i
            .trim()
            .parse()
            .map_err(|_| format!("`{i}` is not a shard index"))?;
        let count: usize = n
            .trim()
            .parse()
            .map_err(|_| format!("`{n}` is not a shard count"))?;
        if count == 0 || index >= count {
            return Err(format!("shard {index}/{count}: need 0 ≤ I < N"));
        }
        Ok(Shard { index, count })
    }

    /// Whether the item at sorted position `position` is this shard's.
    pub fn contains(&self, position: usize) -> bool {
        position % self.count == self.index
    }

    /// The shard to run: `--shard` if given, else the scheduler's (`env` looks a variable
    /// up; the binaries pass the process environment). A flag that disagrees with the
    /// scheduler, a variable that is not a number, or an index past the count is an error:
    /// running the wrong slice would make a merge wrong or incomplete without a word.
    pub fn resolve(
        flag: Option<Shard>,
        shards_flag: Option<usize>,
        env: &dyn Fn(&str) -> Option<String>,
    ) -> Result<Option<Shard>> {
        let scheduler = Self::from_scheduler(shards_flag, env)?;
        match (flag, scheduler) {
            (Some(f), Some((s, source))) if f != s => Err(Error::invalid(
                ENVIRONMENT,
                "--shard",
                format!(
                    "{}/{} disagrees with {source}, which makes this shard {}/{}",
                    f.index, f.count, s.index, s.count
                ),
            )),
            (Some(f), _) => Ok(Some(f)),
            (None, s) => Ok(s.map(|(s, _)| s)),
        }
    }

    /// The scheduler's shard and the variables it came from, if a scheduler set them.
    fn from_scheduler(
        shards_flag: Option<usize>,
        env: &dyn Fn(&str) -> Option<String>,
    ) -> Result<Option<(Shard, String)>> {
        let number = |name: &str| -> Result<Option<usize>> {
            match env(name) {
                None => Ok(None),
                Some(text) => text
                    .trim()
                    .parse()
                    .map(Some)
                    .map_err(|_| Error::invalid(ENVIRONMENT, name, format!("`{text}` is not a number"))),
            }
        };
        if let Some(id) = number("SLURM_ARRAY_TASK_ID")? {
            // With the count given, the array's indices are the shards' (`--array=0-3`, or
            // `--array=2` to resubmit one): a resubmitted task's own array has one task.
            if let Some(count) = Self::given_count(shards_flag, &number)? {
                let source = format!("SLURM_ARRAY_TASK_ID={id} of {count}");
                return Self::checked(id, count, "SLURM_ARRAY_TASK_ID", &source).map(Some);
            }
            let count = number("SLURM_ARRAY_TASK_COUNT")?.ok_or_else(|| {
                Error::invalid(
                    ENVIRONMENT,
                    "SLURM_ARRAY_TASK_COUNT",
                    "is not set, but SLURM_ARRAY_TASK_ID is",
                )
            })?;
            let min = number("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let step = number("SLURM_ARRAY_TASK_STEP")?.unwrap_or(1).max(1);
            let source = format!("SLURM_ARRAY_TASK_ID={id} (array from {min}, step {step}, {count} tasks)");
            let offset = id.checked_sub(min).filter(|o| o % step == 0).ok_or_else(|| {
                Error::invalid(
                    ENVIRONMENT,
                    "SLURM_ARRAY_TASK_ID",
                    format!("{source}: not a task of the array"),
                )
            })?;
            return Self::checked(offset / step, count, "SLURM_ARRAY_TASK_ID", &source).map(Some);
        }
        if let Some(index) = number("JOB_COMPLETION_INDEX")? {
            let count = Self::given_count(shards_flag, &number)?.ok_or_else(|| {
                Error::invalid(
                    ENVIRONMENT,
                    "JOB_COMPLETION_INDEX",
                    format!("is set; give the shard count with --shards N or {SHARD_COUNT_VARIABLE} (the Job's completions)"),
                )
            })?;
            let source = format!("JOB_COMPLETION_INDEX={index} of {count}");
            return Self::checked(index, count, "JOB_COMPLETION_INDEX", &source).map(Some);
        }
        if let Some(n) = shards_flag {
            return Err(Error::invalid(
                ENVIRONMENT,
                "--shards",
                format!("{n} given, but no scheduler index is set (SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX); use --shard I/N"),
            ));
        }
        Ok(None)
    }

    /// The shard count from `--shards` or, failing that, [`SHARD_COUNT_VARIABLE`].
    fn given_count(
        shards_flag: Option<usize>,
        number: &dyn Fn(&str) -> Result<Option<usize>>,
    ) -> Result<Option<usize>> {
        match shards_flag {
            Some(n) => Ok(Some(n)),
            None => number(SHARD_COUNT_VARIABLE),
        }
    }

    fn checked(index: usize, count: usize, variable: &str, source: &str) -> Result<(Shard, String)> {
        if count == 0 || index >= count {
            return Err(Error::invalid(
                ENVIRONMENT,
                variable,
                format!("{source}: the index must be below the count"),
            ));
        }
        Ok((Shard { index, count }, source.to_string()))
    }
}

/// "run 3 is missing", "runs 1, 5, 9 are missing", "shards 1, 2, … (40 in all) are missing".
pub fn missing<T: std::fmt::Display>(noun: &str, items: &[T]) -> String {
    match items {
        [one] => format!("{noun} {one} is missing"),
        _ => format!("{noun}s {} are missing", list_indices(items)),
    }
}

/// Lists, "1, 5, 9" or "1, 5, 9, … (40 in all)".
pub(crate) fn list_indices<T: std::fmt::Display>(indices: &[T]) -> String {
    const SHOWN: usize = 12;
    let shown: Vec<String> = indices.iter().take(SHOWN).map(T::to_string).collect();
    if indices.len() > SHOWN {
        format!("{}, … ({} in all)", shown.join(", "), indices.len())
    } else {
        shown.join(", ")
    }
}

/// A report one shard writes and [`merge`] joins: `mm-regress`'s suite report and `mm-sweep`'s
/// summary. The checks a merge makes and the errors it gives are the same for both; only
/// what a report holds differs.
pub trait ShardReport: Sized {
    /// One piece of work's result (a scenario's case, a run).
    type Item: Clone;
    /// Its identity, in the whole report's order.
    type Key: Ord + Clone + std::fmt::Display;
    /// The `format` every part must carry.
    const FORMAT: &'static str;
    /// What errors call a part ("report", "summary").
    const PART: &'static str;
    /// What errors call a piece of work ("scenario", "run").
    const ITEM: &'static str;
    /// The field holding the items ("cases", "runs").
    const ITEMS_FIELD: &'static str;

    /// This part's `format`.
    fn format(&self) -> &str;
    /// This part's build and inputs.
    fn provenance(&self) -> &Provenance;
    /// `Some((field, job))` when `other` is of another job (another suite, another sweep).
    fn other_job(&self, other: &Self) -> Option<(&'static str, &'static str)>;
    /// This part's items.
    fn items(&self) -> &[Self::Item];
    /// An item's identity.
    fn key(item: &Self::Item) -> Self::Key;
    /// Every key of the whole job.
    fn all_keys(&self) -> Vec<Self::Key>;
    /// The shards this part covers (none: all of it).
    fn shards(&self) -> Vec<Shard>;
    /// The whole report, from the first part's head, every item in key order, and the shards
    /// it was joined from.
    fn assemble(first: &Self, items: Vec<Self::Item>, shards: Vec<Shard>) -> Self;
}

/// Reads shard reports (JSON) for [`merge`]; an error names its file.
pub fn read_parts<R: serde::de::DeserializeOwned>(
    paths: &[std::path::PathBuf],
) -> Result<Vec<(std::path::PathBuf, R)>> {
    paths
        .iter()
        .map(|p| Ok((p.clone(), crate::input::read_json(p)?)))
        .collect()
}

/// Joins shard reports into the whole job's: every part of the same format, job, build and
/// inputs, no item twice, and every item of the job present (else the error names the missing
/// items, and the missing shards when the parts agree on the count).
pub fn merge<R: ShardReport>(parts: &[(std::path::PathBuf, R)]) -> Result<R> {
    let Some((first_path, first)) = parts.first() else {
        return Err(Error::invalid(
            "<merge>",
            "REPORTS",
            format!("no {}s given", R::PART),
        ));
    };
    let mut items: BTreeMap<R::Key, R::Item> = BTreeMap::new();
    let mut shards = Vec::new();
    for (path, part) in parts {
        if part.format() != R::FORMAT {
            return Err(Error::invalid(
                path,
                "format",
                format!("`{}`, expected `{}`", part.format(), R::FORMAT),
            ));
        }
        if let Some((field, job)) = first.other_job(part) {
            return Err(Error::invalid(
                path,
                field,
                format!("is of another {job} than {}", first_path.display()),
            ));
        }
        first
            .provenance()
            .check_same(first_path, part.provenance(), path)?;
        shards.extend(part.shards());
        for item in part.items() {
            let key = R::key(item);
            if items.insert(key.clone(), item.clone()).is_some() {
                return Err(Error::invalid(
                    path,
                    R::ITEMS_FIELD,
                    format!("{} {key} is in two {}s", R::ITEM, R::PART),
                ));
            }
        }
    }
    let all = first.all_keys();
    let absent: Vec<&R::Key> = all.iter().filter(|k| !items.contains_key(*k)).collect();
    if !absent.is_empty() {
        // The shards the parts say the work was split into, and which of them are absent.
        let counts: std::collections::BTreeSet<usize> = shards.iter().map(|s| s.count).collect();
        let absent_shards = match counts.iter().next() {
            Some(&count) if counts.len() == 1 => {
                let present: std::collections::BTreeSet<usize> = shards.iter().map(|s| s.index).collect();
                let absent: Vec<usize> = (0..count).filter(|i| !present.contains(i)).collect();
                format!("; of {count} shards, {}", missing("shard", &absent))
            }
            _ => String::new(),
        };
        return Err(Error::invalid(
            first_path,
            R::ITEMS_FIELD,
            format!(
                "the {}s hold {} of {} {}s: {}{absent_shards}",
                R::PART,
                all.len() - absent.len(),
                all.len(),
                R::ITEM,
                missing(R::ITEM, &absent)
            ),
        ));
    }
    shards.sort_by_key(|s| (s.count, s.index));
    let items = all.iter().filter_map(|k| items.remove(k)).collect();
    Ok(R::assemble(first, items, shards))
}

/// What a report was made by and from: the program, the file format, and the SHA-256 of every
/// input file. Reports merge only when theirs are equal.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Provenance {
    /// `mm 0.1.0`.
    pub program: String,
    /// The recordings' format version.
    pub format_version: u32,
    /// Input, as "role path" (`sweep fixtures/sweeps/robustness.toml`), → its SHA-256 in hex.
    pub inputs: BTreeMap<String, String>,
}

impl Provenance {
    /// This build's, with no inputs yet.
    pub(crate) fn of_this_build() -> Self {
        Provenance {
            program: crate::format::program_version(),
            format_version: crate::format::FORMAT_VERSION,
            inputs: BTreeMap::new(),
        }
    }

    /// Adds an input by its bytes.
    pub fn add(&mut self, role: &str, path: &std::path::Path, bytes: &[u8]) {
        self.inputs
            .insert(format!("{role} {}", path.display()), sha256_hex(bytes));
    }

    /// `Ok` when `other` (read from `other_path`) has the same provenance; otherwise the first
    /// field that differs, with both values.
    pub(crate) fn check_same(
        &self,
        first_path: &std::path::Path,
        other: &Provenance,
        other_path: &std::path::Path,
    ) -> Result<()> {
        let differ = |field: String, a: &str, b: &str| {
            Err(Error::invalid(
                other_path,
                field,
                format!(
                    "`{b}` here, `{a}` in {}: the reports are not of the same build and inputs",
                    first_path.display()
                ),
            ))
        };
        if self.program != other.program {
            return differ("provenance.program".into(), &self.program, &other.program);
        }
        if self.format_version != other.format_version {
            return differ(
                "provenance.format_version".into(),
                &self.format_version.to_string(),
                &other.format_version.to_string(),
            );
        }
        let keys: std::collections::BTreeSet<&String> =
            self.inputs.keys().chain(other.inputs.keys()).collect();
        for key in keys {
            let (a, b) = (self.inputs.get(key), other.inputs.get(key));
            if a != b {
                let none = "(absent)";
                return differ(
                    format!("provenance.inputs[{key}]"),
                    a.map_or(none, String::as_str),
                    b.map_or(none, String::as_str),
                );
            }
        }
        Ok(())
    }
}

/// SHA-256 in lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}
