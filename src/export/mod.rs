//! `mm-export`: a recording's channels as tables a dataframe library reads (issue 23), one
//! table per channel and one row per controller step, in Parquet or CSV. A window
//! (`--start`/`--end`) is read through the chunk index; a damaged or cut-short file is
//! exported up to where it stops, and every table and the manifest say so
//! (ARCHITECTURE.md, "Export").

mod cdr;
pub(crate) mod flatten;
pub mod ros2;
mod scalar;
mod table;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub use table::Format;

use crate::error::{Error, Result};
use crate::format::names;
use crate::read::window::{self, Window};
use crate::read::{Integrity, Walk};
use flatten::{Flat, Flattener};
use table::Table;

/// What to export and where.
#[derive(Debug, Clone)]
pub struct ExportOptions {
    /// Parquet or CSV.
    pub format: Format,
    /// The directory that receives one file per channel and `export.json`.
    pub out_dir: PathBuf,
    /// The topics to export; `None` exports every channel but the drawings (the scene and the
    /// paths, which draw what `/plant/state` holds).
    pub topics: Option<Vec<String>>,
    /// The part of the run to export.
    pub window: Window,
    /// Replace an existing output directory.
    pub force: bool,
}

/// The channels left out unless named: Foxglove drawings of data the other channels hold.
pub const DRAWINGS: [&str; 3] = [names::SCENE, names::TOOL_PATH, names::PLATFORM_PATH];

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ExportReport {
    /// The recording.
    pub source: PathBuf,
    /// Where the tables went.
    pub out_dir: PathBuf,
    /// Their format.
    pub format: Format,
    /// The window asked for.
    pub window: Window,
    /// One entry per table, in topic order.
    pub tables: Vec<TableReport>,
    /// Chunks read: a window's through the chunk index, when the file has one.
    pub chunks_read: usize,
    /// Whether the chunks were found through the chunk index.
    pub indexed: bool,
    /// The file's chunk count, when its summary says.
    pub chunks_in_file: Option<usize>,
    /// Why the tables stop early (damage, a cut), if they do: they hold every row up to there.
    pub partial: Option<String>,
    /// 0 whole, 1 damaged, 3 cut short (as `mm-analyze`).
    pub exit_code: u8,
}

/// One table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TableReport {
    /// The channel's topic.
    pub topic: String,
    /// Its schema's name.
    pub schema: String,
    /// The file, within the output directory.
    pub file: String,
    /// Rows written.
    pub rows: u64,
    /// Columns, the three leading ones included.
    pub columns: Vec<String>,
}

impl std::fmt::Display for ExportReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (what, unit) = match self.format {
            Format::Ros2 => ("a ROS 2 bag", "topics"),
            Format::Parquet | Format::Csv => (self.format.extension(), "tables"),
        };
        writeln!(
            f,
            "exported {} of {} to {} as {what}: {} {unit}",
            self.window,
            self.source.display(),
            self.out_dir.display(),
            self.tables.len()
        )?;
        let width = self.tables.iter().map(|t| t.topic.len()).max().unwrap_or(0);
        for t in &self.tables {
            if self.format == Format::Ros2 {
                writeln!(
                    f,
                    "  {:width$}  {:>8} messages  {}  {}",
                    t.topic, t.rows, t.schema, t.file
                )?;
                continue;
            }
            writeln!(
                f,
                "  {:width$}  {:>8} rows  {:>3} columns  {}",
                t.topic,
                t.rows,
                t.columns.len(),
                t.file
            )?;
        }
        let n = self.chunks_read;
        match (self.indexed, self.chunks_in_file) {
            (true, Some(all)) => writeln!(f, "read {n} of the file's {all} chunks, through its chunk index")?,
            (false, Some(_)) => writeln!(f, "read all {n} chunks")?,
            (_, None) => writeln!(
                f,
                "read {n} chunks from the start (the file has no summary to seek by)"
            )?,
        }
        match &self.partial {
            None => writeln!(f, "verdict: complete"),
            Some(why) => writeln!(
                f,
                "verdict: PARTIAL, every table stops where the recording does: {why}"
            ),
        }
    }
}

/// The file name of a topic's table: `/arm/pid/output` is `arm.pid.output.parquet`.
pub fn table_file_name(topic: &str, format: Format) -> String {
    let stem: String = topic.trim_start_matches('/').replace('/', ".");
    format!("{stem}.{}", format.extension())
}

/// Exports `path` as `options` say; see the module's documentation.
pub fn export_file(path: &Path, options: &ExportOptions) -> Result<ExportReport> {
    let metadata = crate::read::embedded_metadata(crate::read::open(path)?, path)?;
    let loaded = crate::read::load_from_metadata(metadata.clone(), path)?;
    let kv = provenance(path, options, &metadata);
    if options.format == Format::Ros2 {
        let staging = Staging::new(&options.out_dir, options.force)?;
        let report = ros2::export_bag(path, options, &loaded.scenario, &staging.path, kv)?;
        write_manifest(&staging.path, &report)?;
        staging.commit()?;
        return Ok(report);
    }
    let timing = &loaded.scenario.timing;
    let (epoch, period) = (timing.epoch_nanos, timing.arm_period_nanos);
    let mut source = crate::read::open(path)?;
    let plan = window::Plan::new(
        &mut source,
        path,
        crate::read::ends_with_magic(path),
        &loaded.scenario,
        &options.window,
        options.topics.as_deref(),
    )?;
    let span = plan.span;
    let summary_chunks = plan.summary.as_ref().map(|s| s.chunks.len());
    let selected = match &options.topics {
        Some(asked) => asked.clone(),
        None => plan
            .topics
            .iter()
            .filter(|t| !DRAWINGS.contains(&t.as_str()))
            .cloned()
            .collect(),
    };
    let staging = Staging::new(&options.out_dir, options.force)?;
    let mut state = Walker {
        format: options.format,
        dir: staging.path.clone(),
        kv,
        epoch,
        period,
        span,
        selected,
        schemas: flatten::Schemas::default(),
        tables: BTreeMap::new(),
        topics_by_id: BTreeMap::new(),
        flat: Flat::default(),
        stopped: None,
    };
    let walk = window::records_in_span(
        &mut source,
        path,
        plan.summary.as_ref(),
        plan.log_times,
        span.whole,
        &mut |record| state.record(record),
    )?;
    let (integrity, partial) = verdict(state.stopped.take(), walk.integrity);
    let mut tables = Vec::new();
    for (topic, entry) in std::mem::take(&mut state.tables) {
        let file = entry
            .table
            .path()
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let columns = entry.table.column_names();
        let rows = entry.table.finish(partial.as_deref())?;
        tables.push(TableReport {
            topic,
            schema: entry.schema,
            file,
            rows,
            columns,
        });
    }
    let report = ExportReport {
        source: path.to_path_buf(),
        out_dir: options.out_dir.clone(),
        format: options.format,
        window: options.window,
        tables,
        chunks_read: walk.chunks_read,
        indexed: walk.indexed,
        chunks_in_file: summary_chunks,
        partial,
        exit_code: integrity.exit_code(),
    };
    write_manifest(&staging.path, &report)?;
    staging.commit()?;
    Ok(report)
}

/// Where the export came from, for every table's key-value metadata and a bag's
/// `custom_data`: the source, the window, and the run's scenario and rule bases.
fn provenance(
    path: &Path,
    options: &ExportOptions,
    metadata: &crate::format::header::RunMetadata,
) -> Vec<(String, String)> {
    let mut kv = vec![
        ("mm.source".to_string(), path.display().to_string()),
        ("mm.window".to_string(), options.window.to_string()),
        ("mm.scenario".to_string(), metadata.scenario_toml.clone()),
        (
            "mm.precompensator_fcl".to_string(),
            metadata.precompensator_fcl.clone(),
        ),
        ("mm.platform_fcl".to_string(), metadata.platform_fcl.clone()),
        (
            "mm.format_version".to_string(),
            metadata.format_version.to_string(),
        ),
    ];
    if let Some(samples) = &metadata.samples_csv {
        kv.push(("mm.samples_csv".to_string(), samples.clone()));
    }
    kv
}

/// What an export covered: the walk's integrity, or damage at the message the export stopped
/// at (`stopped`), and the words every output carries when it is partial.
fn verdict(stopped: Option<String>, walked: Integrity) -> (Integrity, Option<String>) {
    let integrity = match stopped {
        Some(why) => Integrity::Damaged(vec![why]),
        None => walked,
    };
    let partial = match &integrity {
        Integrity::Whole => None,
        Integrity::CutShort(why) => Some(format!("the recording is cut short: {why}")),
        Integrity::Damaged(why) => Some(why.join("; ")),
    };
    (integrity, partial)
}

/// `export.json`: the report, which also marks an output directory as one `--force` may
/// replace.
fn write_manifest(dir: &Path, report: &ExportReport) -> Result<()> {
    let manifest = serde_json::to_string_pretty(report).expect("a report serialises") + "\n";
    table::write_file(&dir.join("export.json"), &manifest)
}

/// A table and the schema it was made from.
struct TableEntry {
    table: Table,
    schema: String,
    flattener: Flattener,
}

/// The walk's state: schemas and channels as they are declared, a table per selected
/// channel, and why the walk stopped if a message could not be exported.
struct Walker {
    format: Format,
    dir: PathBuf,
    kv: Vec<(String, String)>,
    epoch: u64,
    period: u64,
    span: window::Span,
    selected: Vec<String>,
    schemas: flatten::Schemas,
    tables: BTreeMap<String, TableEntry>,
    topics_by_id: BTreeMap<u16, String>,
    flat: Flat,
    stopped: Option<String>,
}

impl Walker {
    fn record(&mut self, record: mcap::records::Record<'_>) -> Result<Walk> {
        match record {
            mcap::records::Record::Schema { header, data } => self.schemas.declare(header, &data),
            mcap::records::Record::Channel(c) => {
                if self.selected.contains(&c.topic) && !self.tables.contains_key(&c.topic) {
                    match self.table_for(&c) {
                        Ok(entry) => {
                            self.tables.insert(c.topic.clone(), entry);
                        }
                        Err(why) => return Ok(self.stop(why)),
                    }
                }
                self.topics_by_id.insert(c.id, c.topic);
            }
            mcap::records::Record::Message { header, data } => {
                if let Some(topic) = self.topics_by_id.get(&header.channel_id) {
                    if let Some(entry) = self.tables.get_mut(topic) {
                        let at = Message {
                            epoch: self.epoch,
                            period: self.period,
                            span: self.span,
                            log_time: header.log_time,
                        };
                        if let Err(why) = at.export(entry, &data, &mut self.flat)? {
                            return Ok(self.stop(format!("{topic}: {why}")));
                        }
                    }
                }
            }
            _ => {}
        }
        Ok(Walk::Continue(()))
    }

    fn stop(&mut self, why: String) -> Walk {
        self.stopped = Some(why);
        Walk::Break(())
    }

    /// A channel's table, from the schema the file declared for it.
    fn table_for(&mut self, c: &mcap::records::Channel) -> std::result::Result<TableEntry, String> {
        let (schema, flattener) = self.schemas.flattener(c)?;
        let mut kv = self.kv.clone();
        kv.push(("mm.topic".to_string(), c.topic.clone()));
        kv.push(("mm.schema".to_string(), schema.clone()));
        let path = self.dir.join(table_file_name(&c.topic, self.format));
        Ok(TableEntry {
            table: Table::new(&c.topic, path, self.format, kv),
            schema,
            flattener,
        })
    }
}

/// Where a message lies in the run.
struct Message {
    epoch: u64,
    period: u64,
    span: window::Span,
    log_time: u64,
}

impl Message {
    /// Decodes and flattens one message and appends the rows that fall in the window. The
    /// inner error is the file's damage at this message.
    fn export(
        &self,
        entry: &mut TableEntry,
        data: &[u8],
        flat: &mut Flat,
    ) -> Result<std::result::Result<(), String>> {
        let t_log = self.log_time.saturating_sub(self.epoch);
        if let Err(why) = entry.flattener.decode(data, t_log, flat) {
            return Ok(Err(why));
        }
        let width = flat.width();
        let mut columns = None;
        for k in 0..flat.rows {
            let (step, t) = flat.row_time(k, t_log, self.period);
            if !self.span.contains(t) {
                continue;
            }
            let cols = match &columns {
                Some(c) => c,
                None => {
                    let kinds: Vec<_> = flat.cells[..width].iter().map(flatten::Cell::kind).collect();
                    let c = entry.table.columns_for(
                        &flat.shape,
                        &kinds,
                        || entry.flattener.names_of(data),
                        step,
                    )?;
                    columns.insert(c)
                }
            };
            let cells = &flat.cells[k * width..(k + 1) * width];
            entry
                .table
                .push(self.epoch + t, step, t as f64 / 1e9, cols, cells)?;
        }
        Ok(Ok(()))
    }
}

/// The output directory, written under a temporary name beside it and moved into place when
/// complete (ARCHITECTURE.md, "Output files"); removed if the export fails.
struct Staging {
    target: PathBuf,
    path: PathBuf,
    force: bool,
    committed: bool,
}

impl Staging {
    fn new(target: &Path, force: bool) -> Result<Staging> {
        if target.exists() && !force {
            return Err(Error::invalid(
                target,
                "--out",
                "exists; pass --force to replace it",
            ));
        }
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "export".into());
        let path = target.with_file_name(format!("{name}.partial-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).map_err(|e| Error::io(&path, e))?;
        Ok(Staging {
            target: target.to_path_buf(),
            path,
            force,
            committed: false,
        })
    }

    fn commit(mut self) -> Result<()> {
        if self.force && self.target.exists() {
            let replaceable = self.target.join("export.json").is_file()
                || std::fs::read_dir(&self.target)
                    .map(|mut d| d.next().is_none())
                    .unwrap_or(false);
            if !replaceable {
                return Err(Error::invalid(
                    &self.target,
                    "--out",
                    "is not an mm-export directory (no export.json), so --force does not replace it",
                ));
            }
            std::fs::remove_dir_all(&self.target).map_err(|e| Error::io(&self.target, e))?;
        }
        std::fs::rename(&self.path, &self.target).map_err(|e| Error::io(&self.target, e))?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}
