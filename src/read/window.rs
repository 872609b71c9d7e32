//! Time windows of a run (`--start S` / `--end S`, seconds from the run's start) and the walk
//! that reads only what a window needs: through the summary's chunk index when the file has
//! one, from the start when it is cut short (issue 23; ARCHITECTURE.md, "Windows").

use std::io::{Read, Seek};
use std::path::Path;

use super::integrity::{self, Integrity};
use super::summary::{self, FileSummary};
use super::walker::{self, Walk};
use crate::error::{Error, Result};

/// A window asked for on the command line, in seconds from the run's start; `None` is the
/// run's own start or end.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Window {
    /// `--start`: the first time included.
    pub start_s: Option<f64>,
    /// `--end`: the last time included.
    pub end_s: Option<f64>,
}

/// `--start S` / `--end S`, as every windowed tool takes them (`mm-analyze`, `mm-export`,
/// `mm-diff`; ARCHITECTURE.md, "Windows").
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct WindowArgs {
    /// First time to read, in seconds from the run's start (through the chunk index).
    #[arg(long)]
    pub start: Option<f64>,
    /// Last time to read, in seconds from the run's start.
    #[arg(long)]
    pub end: Option<f64>,
}

impl WindowArgs {
    /// The window they name.
    pub fn window(&self) -> Window {
        Window {
            start_s: self.start,
            end_s: self.end,
        }
    }
}

/// A window resolved against a run: simulated nanoseconds from its start, both ends included.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Span {
    /// First time included.
    pub start_nanos: u64,
    /// Last time included.
    pub end_nanos: u64,
    /// Whether it covers the whole run (no `--start` or `--end`).
    pub whole: bool,
}

impl Span {
    /// Whether simulated time `nanos` lies in the span.
    pub fn contains(&self, nanos: u64) -> bool {
        (self.start_nanos..=self.end_nanos).contains(&nanos)
    }
}

impl Window {
    /// The whole run.
    pub const WHOLE: Window = Window {
        start_s: None,
        end_s: None,
    };

    /// Whether neither end was given.
    pub fn is_whole(&self) -> bool {
        self.start_s.is_none() && self.end_s.is_none()
    }

    /// Resolves the window against a run that ends at `run_end_nanos` (its last sample).
    /// A window outside the run, an end at or before the start, or a time that is not a
    /// finite non-negative number is an error naming `path` and the option.
    pub fn resolve(&self, run_end_nanos: u64, path: &Path) -> Result<Span> {
        let nanos = |option: &str, s: f64| -> Result<u64> {
            if !s.is_finite() || s < 0.0 {
                return Err(Error::invalid(
                    path,
                    option,
                    format!("{s} s is not a time in the run (seconds from its start, at least 0)"),
                ));
            }
            // Rounded to the nanosecond: 0.1 s is 100 000 000 ns, not 99 999 999.
            Ok((s * 1e9).round() as u64)
        };
        let run_end_s = run_end_nanos as f64 / 1e9;
        let start_nanos = match self.start_s {
            Some(s) => nanos("--start", s)?,
            None => 0,
        };
        let end_nanos = match self.end_s {
            Some(s) => nanos("--end", s)?,
            None => run_end_nanos,
        };
        if start_nanos > run_end_nanos {
            return Err(Error::invalid(
                path,
                "--start",
                format!(
                    "{} s is past the run's end at {run_end_s} s",
                    start_nanos as f64 / 1e9
                ),
            ));
        }
        if end_nanos <= start_nanos {
            return Err(Error::invalid(
                path,
                "--end",
                format!(
                    "{} s is not after --start {} s",
                    end_nanos as f64 / 1e9,
                    start_nanos as f64 / 1e9
                ),
            ));
        }
        Ok(Span {
            start_nanos,
            end_nanos: end_nanos.min(run_end_nanos),
            whole: self.is_whole(),
        })
    }
}

impl std::fmt::Display for Window {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.start_s, self.end_s) {
            (None, None) => f.write_str("the whole run"),
            (s, e) => {
                let s = s.unwrap_or(0.0);
                match e {
                    Some(e) => write!(f, "the window {s} s to {e} s"),
                    None => write!(f, "the window from {s} s to the end"),
                }
            }
        }
    }
}

/// How a windowed walk read the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WindowWalk {
    /// What the walk could trust. For a window read through the index, only the chunks it
    /// read were checked, and the verdict says so by covering the window alone.
    pub integrity: Integrity,
    /// Chunks read.
    pub chunks_read: usize,
    /// Whether they were found through the chunk index (else the walk went from the start).
    pub indexed: bool,
}

/// The file's summary, when it has a readable one (a finished file).
pub fn summary_of<R: Read + Seek>(source: &mut R, path: &Path) -> Result<Option<FileSummary>> {
    Ok(summary::read(source).map_err(|e| Error::io(path, e))?.ok())
}

/// Hands `each` every record of the chunks holding log times `first..=last` (and the
/// summary's schemas and channels first), through the chunk index of a finished file; a file
/// without a readable summary, or a whole-run span, is walked from the start instead, with
/// the whole-file checks of [`integrity::records_assessed`]. `summary` is the file's when the
/// caller has read it already (else it is read here). Records outside the span are
/// handed over too: the caller filters by time, as only it knows what a message covers.
pub fn records_in_span<R: Read + Seek>(
    source: &mut R,
    path: &Path,
    summary: Option<&FileSummary>,
    log_times: (u64, u64),
    whole: bool,
    each: &mut dyn FnMut(mcap::records::Record<'_>) -> Result<Walk>,
) -> Result<WindowWalk> {
    let ends = super::ends_with_magic(path);
    let read;
    let summary = match summary {
        Some(s) => Some(s),
        None if ends && !whole => {
            read = summary_of(source, path)?;
            read.as_ref()
        }
        None => None,
    };
    match summary {
        Some(summary) if !whole && !summary.chunks.is_empty() => {
            let (first, last) = log_times;
            let wanted = |c: &summary::ChunkEntry| c.end_time >= first && c.start_time <= last;
            let chunks_read = summary.chunks.iter().filter(|c| wanted(c)).count();
            let damage = walker::records_in_chunks(source, path, summary, &wanted, each)?;
            let integrity = match damage {
                None => Integrity::Whole,
                Some(d) => Integrity::Damaged(vec![format!("the file is damaged in the window: {d}")]),
            };
            Ok(WindowWalk {
                integrity,
                chunks_read,
                indexed: true,
            })
        }
        _ => {
            source.rewind().map_err(|e| Error::io(path, e))?;
            let (integrity, chunks) = integrity::records_assessed(source, path, ends, each)?;
            Ok(WindowWalk {
                integrity,
                chunks_read: chunks,
                indexed: false,
            })
        }
    }
}

/// What a windowed or topic-selected reader learns before it walks: the file's summary (a
/// finished file's), the window resolved against the run, and the topics the file declares.
/// `mm-export`, `mm-analyze` and `mm-diff` all start here, so a window outside the run or an
/// unknown topic is refused in the same words by each.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The summary, when the file has a readable one.
    pub summary: Option<FileSummary>,
    /// The window, resolved.
    pub span: Span,
    /// Every topic the file declares, in the order its summary (or its start) lists them.
    pub topics: Vec<String>,
    /// The log times whose chunks hold the window's steps: a block is logged at its last
    /// step, so the chunks up to one block past the window's end hold them.
    pub log_times: (u64, u64),
}

impl Plan {
    /// Reads what `source` (the recording at `path` of `scenario`) needs for `window` and
    /// checks `asked` topics against the file's. The run ends at its last message by the
    /// summary, else where the scenario says it would.
    pub fn new<R: Read + Seek>(
        source: &mut R,
        path: &Path,
        ends_with_magic: bool,
        scenario: &crate::scenario::Scenario,
        window: &Window,
        asked: Option<&[String]>,
    ) -> Result<Plan> {
        let timing = &scenario.timing;
        let summary = if ends_with_magic {
            summary_of(source, path)?
        } else {
            None
        };
        let run_end_nanos = match &summary {
            Some(s) => s.message_time_range.1.saturating_sub(timing.epoch_nanos),
            None => crate::sim::total_ticks(timing) * timing.arm_period_nanos,
        };
        let span = window.resolve(run_end_nanos, path)?;
        let topics = match &summary {
            Some(s) => s.channels.values().map(|c| c.topic.clone()).collect(),
            None => {
                source.rewind().map_err(|e| Error::io(path, e))?;
                topics_at_start(source, path)?
            }
        };
        if let Some(asked) = asked {
            check_topics(path, &topics, asked)?;
        }
        source.rewind().map_err(|e| Error::io(path, e))?;
        let block_nanos = u64::from(scenario.recording.arm_steps_per_message) * timing.arm_period_nanos;
        let epoch = timing.epoch_nanos;
        Ok(Plan {
            summary,
            span,
            topics,
            log_times: (epoch + span.start_nanos, epoch + span.end_nanos + block_nanos),
        })
    }
}

/// The topics a file without a summary declares: its channel records come before its first
/// message.
fn topics_at_start<R: Read>(source: &mut R, path: &Path) -> Result<Vec<String>> {
    let mut topics = Vec::new();
    walker::records(
        source,
        path,
        &mut |record| {
            Ok(match record {
                mcap::records::Record::Channel(c) => {
                    topics.push(c.topic);
                    Walk::Continue(())
                }
                mcap::records::Record::Message { .. } => Walk::Break(()),
                _ => Walk::Continue(()),
            })
        },
        true,
    )?;
    Ok(topics)
}

/// Each of `asked` must be one of the file's `topics`: an unknown one is an error that lists
/// what the file has.
fn check_topics(path: &Path, topics: &[String], asked: &[String]) -> Result<()> {
    match asked.iter().find(|t| !topics.contains(t)) {
        None => Ok(()),
        Some(t) => {
            let mut known: Vec<&str> = topics.iter().map(String::as_str).collect();
            known.sort_unstable();
            Err(Error::invalid(
                path,
                "--topics",
                format!("the file has no topic `{t}`; it has {}", known.join(", ")),
            ))
        }
    }
}
