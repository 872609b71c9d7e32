//! The regression suite: every scenario of a directory recorded afresh and compared with its
//! golden recording, decoded message by message and byte for byte.
//!
//! Layout: `DIR/*.toml` are the scenarios, `DIR/../golden/<stem>.mcap` their golden files
//! (`fixtures/scenarios`, `fixtures/golden`). A shard `I/N` is every scenario whose position in
//! the sorted list is I modulo N, so N machines split the suite without talking to each other;
//! their JSON reports merge into one.

pub(crate) mod diff;

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::scenario::{LoadedScenario, RuleOverrides};
use crate::shard::Provenance;

/// Identifies the report format in JSON.
///
/// 2 (issue 22): `provenance`.
pub(crate) const REPORT_FORMAT: &str = "mm-regress/2";

pub use crate::shard::Shard;

/// The scenarios of a suite and where their golden files live.
#[derive(Debug, Clone)]
pub struct Suite {
    /// The directory of scenario files.
    pub dir: PathBuf,
    /// Where their golden recordings are.
    pub golden_dir: PathBuf,
    /// Sorted by file name.
    pub scenarios: Vec<PathBuf>,
}

impl Suite {
    /// `dir/*.toml`, golden files in `golden_dir` (default: `dir/../golden`).
    pub fn discover(dir: &Path, golden_dir: Option<&Path>) -> Result<Suite> {
        let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
        let mut scenarios = Vec::new();
        for entry in entries {
            let path = entry.map_err(|e| Error::io(dir, e))?.path();
            if path.extension().is_some_and(|e| e == "toml") {
                scenarios.push(path);
            }
        }
        scenarios.sort();
        if scenarios.is_empty() {
            return Err(Error::invalid(
                dir,
                "DIR",
                "no scenario files (*.toml) in the suite directory",
            ));
        }
        let names_a_directory = matches!(
            dir.components().next_back(),
            Some(std::path::Component::Normal(_))
        );
        let golden_dir = match (golden_dir, dir.parent()) {
            (Some(g), _) => g.to_path_buf(),
            (None, Some(parent)) if names_a_directory => parent.join("golden"),
            (None, _) => dir.join("..").join("golden"),
        };
        Ok(Suite {
            dir: dir.to_path_buf(),
            golden_dir,
            scenarios,
        })
    }

    /// What stored paths are relative to: the directory holding the suite directory.
    pub fn root(&self) -> PathBuf {
        normalised(&self.dir.join(".."))
    }

    /// A scenario's name: its file stem.
    pub(crate) fn name_of(path: &Path) -> String {
        path.file_stem()
            .map_or_else(String::new, |s| s.to_string_lossy().into_owned())
    }

    /// The golden file of a scenario.
    pub(crate) fn golden_of(&self, scenario: &Path) -> PathBuf {
        self.golden_dir.join(format!("{}.mcap", Self::name_of(scenario)))
    }
}

/// Where a fresh recording first departs from its golden file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Difference {
    /// The channel of the first differing message; empty when only bytes outside messages
    /// differ.
    pub channel: String,
    /// That message's position on its channel, its log time and, for controller messages,
    /// the simulation step (and joint) the field belongs to.
    pub message: u64,
    /// The message's log_time.
    pub log_time_nanos: u64,
    /// The simulation step the field belongs to, for controller messages.
    pub step: Option<u64>,
    /// The joint, for per-joint arrays.
    pub joint: Option<u32>,
    /// The field path, e.g. `measured_rad[3]`.
    pub field: String,
    /// The golden value, as text.
    pub golden: String,
    /// The fresh value, as text.
    pub fresh: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "kebab-case")]
/// What happened to one scenario.
pub enum Outcome {
    /// Same bytes.
    Pass,
    /// The bytes differ; the first difference.
    Regression {
        /// Where and how.
        difference: Difference,
    },
    /// `--bless` wrote the golden file (it was missing or differed).
    Blessed {
        /// The first difference from the file it replaced, if one existed.
        previous: Option<Difference>,
    },
    /// The scenario could not be run or the golden file is missing or unreadable.
    Error {
        /// What went wrong.
        message: String,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
/// One scenario's result.
pub struct CaseReport {
    /// Its name.
    pub scenario: String,
    /// Its scenario file.
    pub scenario_file: PathBuf,
    /// Its golden file.
    pub golden_file: PathBuf,
    /// Messages in the fresh recording.
    pub messages: u64,
    /// Bytes of the fresh recording.
    pub bytes: u64,
    #[serde(flatten)]
    /// Pass, regression, blessed or error.
    pub outcome: Outcome,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
/// A suite's (or a shard's) results, as `--json` writes them and `merge` reads them.
pub struct SuiteReport {
    /// The report format's identity, checked by `merge`.
    pub format: String,
    /// Every scenario of the suite (all shards), sorted: what a merge must cover.
    pub suite: Vec<String>,
    /// This build and the SHA-256 of every scenario file of the suite, the rule bases and
    /// sampled paths they read, and (unless blessing, when they are outputs) their golden
    /// files; `merge` joins only equal ones.
    pub provenance: Provenance,
    /// The shards this report covers (empty: the whole suite at once).
    pub shards: Vec<Shard>,
    /// One entry per scenario run, sorted.
    pub cases: Vec<CaseReport>,
}

impl SuiteReport {
    /// Cases whose outcome satisfies `pred`.
    pub fn count(&self, pred: impl Fn(&Outcome) -> bool) -> usize {
        self.cases.iter().filter(|c| pred(&c.outcome)).count()
    }

    /// Cases that regressed.
    pub(crate) fn regressions(&self) -> usize {
        self.count(|o| matches!(o, Outcome::Regression { .. }))
    }

    /// Cases that could not be run.
    pub fn errors(&self) -> usize {
        self.count(|o| matches!(o, Outcome::Error { .. }))
    }

    /// 0 all passed (or blessed), 1 a regression, 2 an error.
    pub fn exit_code(&self) -> u8 {
        if self.errors() > 0 {
            2
        } else if self.regressions() > 0 {
            1
        } else {
            0
        }
    }
}

#[derive(Debug, Clone, Copy, Default)]
/// How to run a suite.
pub struct RunOptions {
    /// Run only this slice.
    pub shard: Option<Shard>,
    /// Rewrite golden files that differ or are missing.
    pub bless: bool,
}

/// Runs the suite (or one shard of it).
pub fn run(suite: &Suite, options: &RunOptions) -> SuiteReport {
    let cases = suite
        .scenarios
        .iter()
        .enumerate()
        .filter(|(k, _)| options.shard.is_none_or(|s| s.contains(*k)))
        .map(|(_, path)| run_case(suite, path, options.bless))
        .collect();
    SuiteReport {
        format: REPORT_FORMAT.into(),
        suite: suite.scenarios.iter().map(|p| Suite::name_of(p)).collect(),
        provenance: provenance(suite, options.bless),
        shards: options.shard.into_iter().collect(),
        cases,
    }
}

/// The whole suite's inputs, whichever shard runs: every shard's report must carry the same.
/// A file that cannot be read is left out here; its case reports the error.
fn provenance(suite: &Suite, bless: bool) -> Provenance {
    let mut provenance = Provenance::of_this_build();
    for path in &suite.scenarios {
        if let Ok(bytes) = std::fs::read(path) {
            provenance.add("scenario", path, &bytes);
        }
        if let Ok(loaded) = LoadedScenario::load(path, &RuleOverrides::default()) {
            for rules in [&loaded.precompensator_rules, &loaded.platform_rules] {
                provenance.add("rules", &rules.origin, rules.text.as_bytes());
            }
            if let Some(samples) = &loaded.samples {
                provenance.add("path", &samples.origin, samples.text.as_bytes());
            }
        }
        let golden = suite.golden_of(path);
        if let (false, Ok(Some(bytes))) = (bless, read_golden(&golden)) {
            provenance.add("golden", &golden, &bytes);
        }
    }
    provenance
}

/// Records a scenario into memory, as `mm-record --scenario` would write it but with the
/// origins stored in the file (scenario, rule-base and sampled-path paths) made relative to `root`, so that
/// the bytes do not depend on where the suite is checked out or run from.
pub(crate) fn record_scenario(path: &Path, root: &Path) -> Result<(Vec<u8>, u64)> {
    let mut loaded = LoadedScenario::load(path, &RuleOverrides::default())?;
    loaded.origin = portable(&loaded.origin, root);
    // Built-in rule bases (no path in the scenario) keep their fixed name.
    if loaded.scenario.precompensator.rules.is_some() {
        loaded.precompensator_rules.origin = portable(&loaded.precompensator_rules.origin, root);
    }
    if loaded.scenario.platform_controller.rules.is_some() {
        loaded.platform_rules.origin = portable(&loaded.platform_rules.origin, root);
    }
    if let Some(samples) = &mut loaded.samples {
        samples.origin = portable(&samples.origin, root);
    }
    let mut out = Cursor::new(Vec::new());
    let (_, messages) = crate::record::record_to(&loaded, &mut out, None).map_err(|e| e.at(path))?;
    Ok((out.into_inner(), messages))
}

/// Largest golden file compared: it is held in memory beside the fresh recording, and no
/// scenario's recording comes near it (a 20 s default run is 12 MB).
pub(crate) const MAX_GOLDEN_BYTES: u64 = 1 << 30;

/// A golden file's bytes, `None` when there is none; a device, FIFO or oversized file is
/// refused by name rather than read for ever.
fn read_golden(path: &Path) -> Result<Option<Vec<u8>>> {
    match std::fs::metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        _ => crate::input::read_capped(path, MAX_GOLDEN_BYTES, "golden", "a golden file").map(Some),
    }
}

fn run_case(suite: &Suite, path: &Path, bless: bool) -> CaseReport {
    let golden_file = suite.golden_of(path);
    let mut report = CaseReport {
        scenario: Suite::name_of(path),
        scenario_file: path.to_path_buf(),
        golden_file: golden_file.clone(),
        messages: 0,
        bytes: 0,
        outcome: Outcome::Pass,
    };
    let error = |e: Error| Outcome::Error {
        message: e.to_string(),
    };
    let (fresh, messages) = match record_scenario(path, &suite.root()) {
        Ok(r) => r,
        Err(e) => {
            report.outcome = error(e);
            return report;
        }
    };
    report.messages = messages;
    report.bytes = fresh.len() as u64;
    let golden = match read_golden(&golden_file) {
        Ok(g) => g,
        Err(e) => {
            report.outcome = error(e);
            return report;
        }
    };
    let difference = match &golden {
        Some(g) if *g == fresh => None,
        Some(g) => Some(compare(&golden_file, g, &fresh)),
        None => None,
    };
    report.outcome = match (bless, golden.is_some(), difference) {
        (_, true, None) => Outcome::Pass,
        (false, true, Some(d)) => Outcome::Regression { difference: d },
        (false, false, _) => error(Error::invalid(
            &golden_file,
            "golden",
            format!(
                "missing: run `mm-regress --bless {}` to create it",
                suite.dir.display()
            ),
        )),
        (true, _, previous) => {
            // A golden file is replaced whole or not at all, even by two blessings at once.
            let written = std::fs::create_dir_all(&suite.golden_dir)
                .map_err(|e| Error::io(&suite.golden_dir, e))
                .and_then(|()| crate::fsutil::write_output(&golden_file, true, "--bless", &fresh));
            match written {
                Ok(_) => Outcome::Blessed { previous },
                Err(e) => error(e),
            }
        }
    };
    report
}

/// `path` without `.` and `..` components, absolute (from the working directory if relative).
fn normalised(path: &Path) -> PathBuf {
    use std::path::Component;
    let absolute = if path.is_relative() {
        std::env::current_dir().unwrap_or_default().join(path)
    } else {
        path.to_path_buf()
    };
    let mut out = PathBuf::new();
    for c in absolute.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out
}

/// `path` relative to `root` when it lies inside it, with `/` separators; else its file name.
fn portable(path: &Path, root: &Path) -> PathBuf {
    let full = normalised(path);
    match full.strip_prefix(root) {
        Ok(relative) => PathBuf::from(
            relative
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
                .join("/"),
        ),
        Err(_) => full.file_name().map_or(full.clone(), PathBuf::from),
    }
}

/// One message as read from a file.
struct Message {
    topic: String,
    log_time_nanos: u64,
    data: Vec<u8>,
}

/// Walks a file's messages into `send` until the receiver hangs up; returns how many it sent
/// and why the walk ended early, if it did.
fn send_messages(
    path: &Path,
    bytes: &[u8],
    send: std::sync::mpsc::SyncSender<Message>,
) -> (u64, Option<String>) {
    let mut sent = 0u64;
    let outcome = crate::read::scan(&mut Cursor::new(bytes), path, &mut |topic, t, data| {
        let message = Message {
            topic: topic.to_string(),
            log_time_nanos: t,
            data: data.to_vec(),
        };
        if send.send(message).is_err() {
            return Ok(crate::read::Walk::Break(()));
        }
        sent += 1;
        Ok(crate::read::Walk::Continue(()))
    });
    let problem = match outcome {
        Ok(damage) => damage.map(|d| d.to_string()),
        Err(e) => Some(e.to_string()),
    };
    (sent, problem)
}

/// Messages a golden file's walker may run ahead of the comparison: the comparison's memory
/// is this many messages, whatever either file holds (a golden file of 8 M tiny messages
/// once took mm-regress to 1 GB when both were read whole).
const COMPARE_QUEUE: usize = 256;

/// The first difference between a golden file and a fresh recording whose bytes differ.
/// Both files are walked in step, the golden one on a second thread feeding a bounded queue,
/// so memory stays at one chunk of each plus `COMPARE_QUEUE` messages.
pub fn compare(golden_path: &Path, golden: &[u8], fresh: &[u8]) -> Difference {
    let mut schemas = diff::Schemas::default();
    let mut schema_of: BTreeMap<String, String> = BTreeMap::new();
    if let Ok(Some(summary)) = mcap::Summary::read(fresh) {
        for ch in summary.channels.values() {
            if let Some(s) = &ch.schema {
                schemas.add(&s.data);
                schema_of.insert(ch.topic.clone(), s.name.clone());
            }
        }
    }
    std::thread::scope(|scope| {
        let (send, receive) = std::sync::mpsc::sync_channel::<Message>(COMPARE_QUEUE);
        let golden_walk = scope.spawn(move || send_messages(golden_path, golden, send));
        let mut per_channel: BTreeMap<String, u64> = BTreeMap::new();
        let mut fresh_count = 0u64;
        let mut found: Option<Difference> = None;
        let _ = crate::read::scan(
            &mut Cursor::new(fresh),
            Path::new("<fresh>"),
            &mut |topic, t, data| {
                fresh_count += 1;
                let Ok(a) = receive.recv() else {
                    // The golden file has fewer messages: counted below.
                    return Ok(crate::read::Walk::Continue(()));
                };
                let counter = per_channel.entry(topic.to_string()).or_default();
                let index = *counter;
                *counter += 1;
                if let Some(d) = difference(&a, topic, t, data, index, &schemas, &schema_of) {
                    found = Some(d);
                    return Ok(crate::read::Walk::Break(()));
                }
                Ok(crate::read::Walk::Continue(()))
            },
        );
        if let Some(d) = found {
            drop(receive);
            let _ = golden_walk.join();
            return d;
        }
        // The golden walk's remaining messages are dropped as they arrive; it counts them.
        receive.iter().for_each(drop);
        let (golden_sent, golden_problem) = golden_walk.join().expect("the golden walk does not panic");
        let end = |what: &str, golden: String, fresh: String| Difference {
            channel: String::new(),
            message: 0,
            log_time_nanos: 0,
            step: None,
            joint: None,
            field: what.into(),
            golden,
            fresh,
        };
        if golden_sent != fresh_count || golden_problem.is_some() {
            return end(
                "(message count)",
                match golden_problem {
                    Some(p) => format!("{golden_sent} messages; {p}"),
                    None => format!("{golden_sent} messages"),
                },
                format!("{fresh_count} messages"),
            );
        }
        // Same messages, other bytes: metadata, attachments, schemas or the writer changed.
        let offset = golden
            .iter()
            .zip(fresh)
            .position(|(a, b)| a != b)
            .unwrap_or(golden.len().min(fresh.len()));
        end(
            "(file bytes outside messages: metadata, attachments, schemas or writer)",
            format!("{} bytes, first difference at byte {offset}", golden.len()),
            format!("{} bytes", fresh.len()),
        )
    })
}

/// Where golden message `a` and the fresh message (`topic`, `t`, `data`), the `index`-th on
/// its channel, differ, if they do.
fn difference(
    a: &Message,
    topic: &str,
    t: u64,
    data: &[u8],
    index: u64,
    schemas: &diff::Schemas,
    schema_of: &BTreeMap<String, String>,
) -> Option<Difference> {
    let mut d = Difference {
        channel: topic.to_string(),
        message: index,
        log_time_nanos: t,
        step: None,
        joint: None,
        field: String::new(),
        golden: String::new(),
        fresh: String::new(),
    };
    if a.topic != topic || a.log_time_nanos != t {
        d.field = "(channel, log_time)".into();
        d.golden = format!("{} at {}", a.topic, a.log_time_nanos);
        d.fresh = format!("{topic} at {t}");
        return Some(d);
    }
    if a.data == data {
        return None;
    }
    let name = schema_of.get(topic).cloned().unwrap_or_default();
    let f = schemas
        .first_difference(&name, &a.data, data, "")
        .unwrap_or(diff::FieldDifference {
            field: "(encoding)".into(),
            top_index: None,
            golden: format!("{} bytes", a.data.len()),
            fresh: format!("{} bytes", data.len()),
        });
    (d.step, d.joint) = step_of(data, f.top_index);
    d.field = f.field;
    d.golden = f.golden;
    d.fresh = f.fresh;
    Some(d)
}

/// The simulation step (and joint) of an element of a block message: blocks carry
/// `first_step` (field 1) and `steps` (field 2), per-joint arrays hold 3 values per step.
fn step_of(data: &[u8], index: Option<usize>) -> (Option<u64>, Option<u32>) {
    use prost::Message as _;
    #[derive(Clone, PartialEq, prost::Message)]
    struct Block {
        #[prost(uint64, tag = "1")]
        first_step: u64,
        #[prost(uint32, tag = "2")]
        steps: u32,
    }
    let Ok(block) = Block::decode(data) else {
        return (None, None);
    };
    match index {
        Some(i) if block.steps > 0 => {
            let (k, joint) = crate::format::block::step_and_joint(i);
            (Some(block.first_step + k as u64), Some(joint as u32))
        }
        _ => (Some(block.first_step), None),
    }
}

/// Combines shard reports into one: they must come from the same suite and cover each of its
/// scenarios exactly once.
pub fn merge(reports: &[(PathBuf, SuiteReport)]) -> Result<SuiteReport> {
    crate::shard::merge(reports)
}

impl crate::shard::ShardReport for SuiteReport {
    type Item = CaseReport;
    type Key = String;
    const FORMAT: &'static str = REPORT_FORMAT;
    const PART: &'static str = "report";
    const ITEM: &'static str = "scenario";
    const ITEMS_FIELD: &'static str = "cases";

    fn format(&self) -> &str {
        &self.format
    }

    fn provenance(&self) -> &Provenance {
        &self.provenance
    }

    fn other_job(&self, other: &Self) -> Option<(&'static str, &'static str)> {
        (other.suite != self.suite).then_some(("suite", "suite"))
    }

    fn items(&self) -> &[CaseReport] {
        &self.cases
    }

    fn key(item: &CaseReport) -> String {
        item.scenario.clone()
    }

    fn all_keys(&self) -> Vec<String> {
        self.suite.clone()
    }

    fn shards(&self) -> Vec<Shard> {
        self.shards.clone()
    }

    fn assemble(first: &Self, cases: Vec<CaseReport>, shards: Vec<Shard>) -> Self {
        SuiteReport {
            format: REPORT_FORMAT.into(),
            suite: first.suite.clone(),
            provenance: first.provenance.clone(),
            shards,
            cases,
        }
    }
}

/// The report as text: one line per scenario, and for a regression where and how to look.
impl std::fmt::Display for SuiteReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let report = self;
        for c in &report.cases {
            match &c.outcome {
                Outcome::Pass => {
                    writeln!(
                        f,
                        "ok         {} ({} messages, {} bytes)",
                        c.scenario, c.messages, c.bytes
                    )?;
                }
                Outcome::Regression { difference: d } => {
                    writeln!(f, "REGRESSION {}", c.scenario)?;
                    describe(f, d)?;
                    writeln!(f,
                    "    full diff: mm-replay {} --keep-going --resim   (the golden run recomputed by this build)",
                    c.golden_file.display()
                )?;
                }
                Outcome::Blessed { previous } => {
                    let what = if previous.is_some() { "updated" } else { "created" };
                    writeln!(
                        f,
                        "blessed    {} ({what} {})",
                        c.scenario,
                        c.golden_file.display()
                    )?;
                    if let Some(d) = previous {
                        describe(f, d)?;
                    }
                }
                Outcome::Error { message } => {
                    writeln!(f, "ERROR      {}: {message}", c.scenario)?;
                }
            }
        }
        let passed = report.count(|o| matches!(o, Outcome::Pass));
        let blessed = report.count(|o| matches!(o, Outcome::Blessed { .. }));
        write!(
            f,
            "{} scenarios: {passed} passed, {} regressed, {} errors",
            report.cases.len(),
            report.regressions(),
            report.errors()
        )?;
        if blessed > 0 {
            write!(f, ", {blessed} blessed")?;
        }
        if !report.shards.is_empty() {
            let shards: Vec<String> = report
                .shards
                .iter()
                .map(|x| format!("{}/{}", x.index, x.count))
                .collect();
            write!(
                f,
                " (shards {} of a suite of {})",
                shards.join(", "),
                report.suite.len()
            )?;
        }
        f.write_str("\n")?;
        Ok(())
    }
}

fn describe(f: &mut std::fmt::Formatter<'_>, d: &Difference) -> std::fmt::Result {
    use std::fmt::Write as _;
    if d.channel.is_empty() {
        return writeln!(f, "    {}: golden {}, fresh {}", d.field, d.golden, d.fresh);
    }
    let mut at = format!("message {} (log_time {})", d.message, d.log_time_nanos);
    if let Some(step) = d.step {
        let _ = write!(at, ", step {step}");
    }
    if let Some(j) = d.joint {
        let _ = write!(at, ", joint {j}");
    }
    writeln!(f, "    first difference: {} {at}", d.channel)?;
    writeln!(f, "    field {}: golden {}, fresh {}", d.field, d.golden, d.fresh)
}
