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
pub const SHARD_COUNT_VARIABLE: &str = "MM_SHARD_COUNT";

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
pub fn missing(noun: &str, indices: &[usize]) -> String {
    match indices {
        [one] => format!("{noun} {one} is missing"),
        _ => format!("{noun}s {} are missing", list_indices(indices)),
    }
}

/// Index lists, "1, 5, 9" or "1, 5, 9, … (40 in all)".
pub fn list_indices(indices: &[usize]) -> String {
    const SHOWN: usize = 12;
    let shown: Vec<String> = indices.iter().take(SHOWN).map(usize::to_string).collect();
    if indices.len() > SHOWN {
        format!("{}, … ({} in all)", shown.join(", "), indices.len())
    } else {
        shown.join(", ")
    }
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
    pub fn of_this_build() -> Self {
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
    pub fn check_same(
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
