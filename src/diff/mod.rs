//! `mm-diff A.mcap B.mcap` (issue 23): two runs of the same task with anything changed —
//! rule bases, gains, mode, a newer mm — lined up by controller step. Per channel and
//! field: the steps that differ, the first one with both values and their distance in
//! ULPs, the max and RMS of the difference; then `mm-analyze`'s metrics side by side. Both
//! files are read at once, a thread each, and compared as their rows arrive, so memory does
//! not grow with the runs' length (ARCHITECTURE.md, "Diff").

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::Arc;

mod view;

pub use crate::math::ulps;
pub use view::ViewReport;

use crate::error::{Error, Result};
use crate::export::flatten::{Cell, Column, Flat, Flattener};
use crate::read::window::{self, Window};
use crate::read::{Integrity, Walk};

/// Events per hand-over from a reader thread.
const BATCH: usize = 128;

/// Channels left out: the drawings `mm-export` leaves out too, and the log lines, whose
/// text carries the metrics (compared below, as numbers).
const SKIPPED: [&str; 4] = {
    let [scene, tool, platform] = crate::export::DRAWINGS;
    [scene, tool, platform, crate::format::names::LOG]
};

/// A threshold on a metric (`--fail-on KEY=X`): the run fails when B's value exceeds A's by
/// more than `max_increase`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FailOn {
    /// The metric's key in `mm-analyze --json`, dotted for nested ones
    /// (`ee_error_after_settle.max_m`, `control_effort_nm2s.1`).
    pub key: String,
    /// How much larger B's value may be.
    pub max_increase: f64,
}

impl std::str::FromStr for FailOn {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<FailOn, String> {
        let (key, value) = s
            .split_once('=')
            .ok_or_else(|| format!("`{s}` is not KEY=X (e.g. ee_error_after_settle.max_m=1e-6)"))?;
        let max_increase: f64 = value
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite())
            .ok_or_else(|| format!("`{value}` is not a number"))?;
        Ok(FailOn {
            key: key.to_string(),
            max_increase,
        })
    }
}

/// One field's differences.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FieldDiff {
    /// The column, as `mm-export` names it.
    pub field: String,
    /// Steps where the two values differ (bitwise).
    pub steps_differing: u64,
    /// The first of them.
    pub first_step: u64,
    /// A's value there, exactly (shortest round-trip form).
    pub first_a: String,
    /// B's value there.
    pub first_b: String,
    /// Their distance in units in the last place (floats).
    pub first_ulps: Option<u64>,
    /// The largest |B − A| over the compared steps (numbers).
    pub max_abs: Option<f64>,
    /// The RMS of B − A over the compared steps (numbers).
    pub rms: Option<f64>,
}

/// One channel's differences.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChannelDiff {
    /// The channel's topic.
    pub topic: String,
    /// Steps present in both runs.
    pub steps_compared: u64,
    /// Steps where any field differs.
    pub steps_differing: u64,
    /// Steps only A has.
    pub steps_only_in_a: u64,
    /// Steps only B has.
    pub steps_only_in_b: u64,
    /// Fields that differ, in column order.
    pub fields: Vec<FieldDiff>,
    /// Fields only A has.
    pub fields_only_in_a: Vec<String>,
    /// Fields only B has.
    pub fields_only_in_b: Vec<String>,
}

impl ChannelDiff {
    fn identical(&self) -> bool {
        self.steps_differing == 0
            && self.steps_only_in_a == 0
            && self.steps_only_in_b == 0
            && self.fields_only_in_a.is_empty()
            && self.fields_only_in_b.is_empty()
    }
}

/// A metric of both runs.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MetricPair {
    /// Its key in `mm-analyze --json`.
    pub key: String,
    /// A's value (`None`: the file lacks what it needs).
    pub a: Option<f64>,
    /// B's value.
    pub b: Option<f64>,
}

/// What to compare.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DiffOptions {
    /// Only the steps in this window (times from each run's start), read through the chunk
    /// index; the metrics are the window's too.
    pub window: Window,
    /// Only these channels (default: every one but the drawings and the log).
    pub topics: Option<Vec<String>>,
    /// Metric thresholds; with any, the exit code follows them instead of the bits.
    pub fail_on: Vec<FailOn>,
    /// Write the two runs side by side into this MCAP file for a viewer (`--view`).
    pub view: Option<PathBuf>,
    /// Replace an existing `view` file.
    pub force: bool,
}

/// What `mm-diff` found.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DiffReport {
    /// Run A's file.
    pub a: PathBuf,
    /// Run B's file.
    pub b: PathBuf,
    /// The window compared (absent: the whole runs).
    #[serde(skip_serializing_if = "Window::is_whole")]
    pub window: Window,
    /// The channels chosen with `--topics` (absent: all but the drawings and the log).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub topics: Option<Vec<String>>,
    /// The comparison view written (`--view`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub view: Option<ViewReport>,
    /// Every channel both runs have, in topic order.
    pub channels: Vec<ChannelDiff>,
    /// Channels only A has.
    pub channels_only_in_a: Vec<String>,
    /// Channels only B has.
    pub channels_only_in_b: Vec<String>,
    /// `mm-analyze`'s metrics of both runs.
    pub metrics: Vec<MetricPair>,
    /// Which run tracks better after the settle time (lower RMS tool error): `a`, `b`, or
    /// `same`.
    pub better_after_settle: Option<String>,
    /// Whether every compared value is the same bits and neither run has anything the other
    /// lacks.
    pub identical: bool,
    /// The `--fail-on` thresholds that were crossed.
    pub failed: Vec<String>,
    /// Why the comparison stops early (a file damaged or cut short), if it does.
    pub partial: Option<String>,
    /// 0 identical (or within every `--fail-on`), 1 different (or a threshold crossed),
    /// 1 or 3 for a damaged or cut-short file as `mm-analyze` (2 is bad input).
    pub exit_code: u8,
}

/// The metrics compared, as keys of `mm-analyze --json`, with their labels and display scale.
const METRICS: [(&str, &str, f64); 14] = [
    ("ee_error_whole_run.rms_m", "tool error, whole run, RMS (mm)", 1e3),
    ("ee_error_whole_run.max_m", "tool error, whole run, max (mm)", 1e3),
    (
        "ee_error_after_settle.rms_m",
        "tool error after settle, RMS (mm)",
        1e3,
    ),
    (
        "ee_error_after_settle.max_m",
        "tool error after settle, max (mm)",
        1e3,
    ),
    ("ee_final_error_m", "final tool error (mm)", 1e3),
    ("joint_error_rms_rad.0", "joint 1 error RMS (mrad)", 1e3),
    ("joint_error_rms_rad.1", "joint 2 error RMS (mrad)", 1e3),
    ("joint_error_rms_rad.2", "joint 3 error RMS (mrad)", 1e3),
    ("control_effort_nm2s.0", "joint 1 effort (N²m²s)", 1.0),
    ("control_effort_nm2s.1", "joint 2 effort (N²m²s)", 1.0),
    ("control_effort_nm2s.2", "joint 3 effort (N²m²s)", 1.0),
    ("saturated_steps.0", "joint 1 saturated steps", 1.0),
    ("platform_path_length_m", "platform path length (m)", 1.0),
    ("platform_final_error_m", "platform final error (m)", 1.0),
];

fn lookup(value: &serde_json::Value, key: &str) -> Option<f64> {
    key.split('.')
        .try_fold(value, |v, part| match part.parse::<usize>() {
            Ok(i) => v.get(i),
            Err(_) => v.get(part),
        })
        .and_then(serde_json::Value::as_f64)
}

/// Compares two recordings; see the module's documentation.
pub fn diff_files(a: &Path, b: &Path, options: &DiffOptions) -> Result<DiffReport> {
    let fail_on = &options.fail_on[..];
    let loaded_a = crate::read::load_embedded(crate::read::open(a)?, a)?;
    let loaded_b = crate::read::load_embedded(crate::read::open(b)?, b)?;
    let (ta, tb) = (&loaded_a.scenario.timing, &loaded_b.scenario.timing);
    if ta.arm_period_nanos != tb.arm_period_nanos {
        return Err(Error::invalid(
            b,
            "timing.arm_period_nanos",
            format!(
                "steps every {} ns where {} steps every {} ns: the two runs' controller steps cannot be lined up",
                tb.arm_period_nanos,
                a.display(),
                ta.arm_period_nanos
            ),
        ));
    }
    // The metrics of the window, of every channel: a metric's inputs are not the diffed topics.
    let selection = crate::analysis::stream::Selection {
        window: options.window,
        topics: None,
    };
    let metrics_of = |path: &Path| -> Result<serde_json::Value> {
        let outputs = crate::analysis::stream::Outputs::default();
        let (m, _) = crate::analysis::stream::analyze_selected(path, &outputs, &selection)?;
        Ok(serde_json::to_value(m).expect("metrics serialise"))
    };
    let (metrics_a, metrics_b) = (metrics_of(a)?, metrics_of(b)?);
    for f in fail_on {
        if lookup(&metrics_a, &f.key).is_none() && lookup(&metrics_b, &f.key).is_none() {
            return Err(Error::invalid(
                a,
                "--fail-on",
                format!("`{}` is not a numeric metric of mm-analyze --json", f.key),
            ));
        }
    }
    let sides = [
        Side::plan(a, &loaded_a, options)?,
        Side::plan(b, &loaded_b, options)?,
    ];
    let view = match &options.view {
        Some(out) => Some(view::write(&sides, [&loaded_a, &loaded_b], out, options.force)?),
        None => None,
    };
    let (sides, partial) = compare_rows(&sides, ta.arm_period_nanos)?;
    let mut metrics: Vec<MetricPair> = METRICS
        .iter()
        .map(|(key, _, _)| MetricPair {
            key: key.to_string(),
            a: lookup(&metrics_a, key),
            b: lookup(&metrics_b, key),
        })
        .collect();
    for f in fail_on {
        if !metrics.iter().any(|m| m.key == f.key) {
            metrics.push(MetricPair {
                key: f.key.clone(),
                a: lookup(&metrics_a, &f.key),
                b: lookup(&metrics_b, &f.key),
            });
        }
    }
    let settle = metrics.iter().find(|m| m.key == "ee_error_after_settle.rms_m");
    let better_after_settle = settle.and_then(|m| match (m.a, m.b) {
        (Some(x), Some(y)) if x < y => Some("a".to_string()),
        (Some(x), Some(y)) if y < x => Some("b".to_string()),
        (Some(_), Some(_)) => Some("same".to_string()),
        _ => None,
    });
    let failed: Vec<String> = fail_on
        .iter()
        .filter_map(|f| {
            let m = metrics.iter().find(|m| m.key == f.key)?;
            let (x, y) = (m.a?, m.b?);
            (y - x > f.max_increase).then(|| {
                format!(
                    "{}: B {y:e} exceeds A {x:e} by more than {:e}",
                    f.key, f.max_increase
                )
            })
        })
        .collect();
    let Sides {
        channels,
        only_in_a: channels_only_in_a,
        only_in_b: channels_only_in_b,
    } = sides;
    let identical = channels.iter().all(ChannelDiff::identical)
        && channels_only_in_a.is_empty()
        && channels_only_in_b.is_empty();
    let exit_code = match &partial {
        Some((_, code)) => *code,
        None if !fail_on.is_empty() => u8::from(!failed.is_empty()),
        None => u8::from(!identical),
    };
    Ok(DiffReport {
        a: a.to_path_buf(),
        b: b.to_path_buf(),
        window: options.window,
        topics: options.topics.clone(),
        view,
        channels,
        channels_only_in_a,
        channels_only_in_b,
        metrics,
        better_after_settle,
        identical,
        failed,
        partial: partial.map(|(why, _)| why),
        exit_code,
    })
}

/// The rows of one message: its column names (shared by every message of that shape) and
/// its flattened cells.
struct Rows {
    topic: Arc<str>,
    names: Arc<Vec<Column>>,
    flat: Flat,
    /// The message's log time from the run's start, which times rows without a step.
    t_log: u64,
    period_nanos: u64,
    /// One past the last row compared (the rows after it lie past the window).
    end: usize,
}

impl Rows {
    fn step(&self, k: usize) -> u64 {
        self.flat.row_time(k, self.t_log, self.period_nanos).0
    }

    fn cells(&self, k: usize) -> &[Cell] {
        let w = self.flat.width();
        &self.flat.cells[k * w..(k + 1) * w]
    }
}

enum Event {
    /// A message's rows, from the first in the window.
    Rows(Rows, usize),
    Channel(Arc<str>),
    End(Integrity),
}

struct Sides {
    channels: Vec<ChannelDiff>,
    only_in_a: Vec<String>,
    only_in_b: Vec<String>,
}

/// A channel being read: its topic, how its messages flatten, and its column names by shape.
type Channel = (Arc<str>, Flattener, BTreeMap<Vec<u32>, Arc<Vec<Column>>>);

/// One run as the comparison reads it: its file, its clock, the window resolved against it
/// and the chunks that hold it.
struct Side<'a> {
    path: &'a Path,
    epoch: u64,
    plan: window::Plan,
    topics: Option<&'a [String]>,
}

impl<'a> Side<'a> {
    /// Resolves `options`' window against the run at `path` and checks its topics there.
    fn plan(
        path: &'a Path,
        loaded: &crate::scenario::LoadedScenario,
        options: &'a DiffOptions,
    ) -> Result<Side<'a>> {
        let timing = &loaded.scenario.timing;
        let mut source = crate::read::open_buffered(path, 1 << 16)?;
        let plan = window::Plan::new(
            &mut source,
            path,
            crate::read::ends_with_magic(path),
            &loaded.scenario,
            &options.window,
            options.topics.as_deref(),
        )?;
        Ok(Side {
            path,
            epoch: timing.epoch_nanos,
            plan,
            topics: options.topics.as_deref(),
        })
    }

    fn wants(&self, topic: &str) -> bool {
        match self.topics {
            Some(t) => t.iter().any(|x| x == topic),
            None => !SKIPPED.contains(&topic),
        }
    }
}

/// Walks one file and sends its rows; stops early if the receiver has gone.
fn produce(
    s: &Side<'_>,
    period: u64,
    side: usize,
    tx: mpsc::SyncSender<(usize, Vec<Event>)>,
    recycled: mpsc::Receiver<Flat>,
) -> Result<()> {
    // Events go over in batches: one message at a time, the hand-over costs more than the
    // comparison (a wake-up per message).
    let mut batch = Vec::with_capacity(BATCH);
    let send = |event: Event, batch: &mut Vec<Event>| -> bool {
        batch.push(event);
        batch.len() < BATCH
            || tx
                .send((side, std::mem::replace(batch, Vec::with_capacity(BATCH))))
                .is_ok()
    };
    let (path, epoch, span) = (s.path, s.epoch, s.plan.span);
    let capacity = if span.whole { 1 << 20 } else { 1 << 16 };
    let mut source = crate::read::open_buffered(path, capacity)?;
    let mut schemas = crate::export::flatten::Schemas::default();
    let mut channels: BTreeMap<u16, Channel> = BTreeMap::new();
    let mut stopped: Option<String> = None;
    let summary = s.plan.summary.as_ref();
    let walk = window::records_in_span(
        &mut source,
        path,
        summary,
        s.plan.log_times,
        span.whole,
        &mut |record| {
            match record {
                mcap::records::Record::Schema { header, data } => schemas.declare(header, &data),
                mcap::records::Record::Channel(c) if s.wants(&c.topic) => {
                    let flattener = match schemas.flattener(&c) {
                        Ok((_, f)) => f,
                        Err(why) => {
                            stopped = Some(why);
                            return Ok(Walk::Break(()));
                        }
                    };
                    let topic: Arc<str> = c.topic.as_str().into();
                    if !send(Event::Channel(topic.clone()), &mut batch) {
                        return Ok(Walk::Break(()));
                    }
                    channels.insert(c.id, (topic, flattener, BTreeMap::new()));
                }
                mcap::records::Record::Message { header, data } => {
                    let Some((topic, flattener, shapes)) = channels.get_mut(&header.channel_id) else {
                        return Ok(Walk::Continue(()));
                    };
                    let t_log = header.log_time.saturating_sub(epoch);
                    // A buffer the comparison is done with: freed on this thread, not that one
                    // (a free on another thread than the allocation's contends for malloc's
                    // lock).
                    let mut flat = recycled.try_recv().unwrap_or_default();
                    if let Err(why) = flattener.decode(&data, t_log, &mut flat) {
                        stopped = Some(format!("{topic}: {why}"));
                        return Ok(Walk::Break(()));
                    }
                    // The rows timed within the window (a message's rows are in time order).
                    let kept = |k: &usize| span.contains(flat.row_time(*k, t_log, period).1);
                    let Some(first) = (0..flat.rows).find(kept) else {
                        return Ok(Walk::Continue(()));
                    };
                    let end = (first..flat.rows)
                        .take_while(kept)
                        .last()
                        .map_or(first, |k| k + 1);
                    let names = shapes
                        .entry(flat.shape.clone())
                        .or_insert_with(|| Arc::new(flattener.names_of(&data)))
                        .clone();
                    let rows = Rows {
                        topic: topic.clone(),
                        names,
                        flat,
                        t_log,
                        period_nanos: period,
                        end,
                    };
                    if !send(Event::Rows(rows, first), &mut batch) {
                        return Ok(Walk::Break(()));
                    }
                }
                _ => {}
            }
            Ok(Walk::Continue(()))
        },
    )?;
    let integrity = match stopped {
        Some(why) => Integrity::Damaged(vec![why]),
        None => walk.integrity,
    };
    batch.push(Event::End(integrity));
    let _ = tx.send((side, batch));
    Ok(())
}

/// One channel's comparison as it goes.
#[derive(Default)]
struct ChannelState {
    topic: String,
    /// Rows each side has sent that the other has not matched yet, with the next row's index.
    pending: [VecDeque<(Rows, usize)>; 2],
    seen: [bool; 2],
    steps_compared: u64,
    steps_differing: u64,
    steps_only: [u64; 2],
    /// Every field compared, in the order first met.
    fields: Vec<FieldState>,
    by_name: BTreeMap<String, usize>,
    /// The field of each cell, per column-name list seen (a handful per channel): a row's
    /// cells are matched to their fields without a name lookup.
    slots: Vec<(Arc<Vec<Column>>, Vec<usize>)>,
    only: [BTreeSet<String>; 2],
}

struct FieldState {
    name: String,
    first: Option<FirstDifference>,
    differing: u64,
    sum_sq: f64,
    count: u64,
    max_abs: Option<f64>,
}

struct FirstDifference {
    step: u64,
    a: String,
    b: String,
    ulps: Option<u64>,
}

impl FieldState {
    /// Adds one step's pair of values; whether they differ.
    fn add(&mut self, step: u64, x: &Cell, y: &Cell) -> bool {
        if let Some(d) = number(x).zip(number(y)).map(|(p, q)| q - p) {
            self.sum_sq += d * d;
            self.count += 1;
            self.max_abs = Some(crate::math::max(self.max_abs.unwrap_or(0.0), d.abs()));
        }
        if same_bits(x, y) {
            return false;
        }
        self.differing += 1;
        if self.first.is_none() {
            self.first = Some(FirstDifference {
                step,
                a: text(x),
                b: text(y),
                ulps: match (x, y) {
                    (Cell::F64(p), Cell::F64(q)) => Some(ulps(*p, *q)),
                    _ => None,
                },
            });
        }
        true
    }
}

fn number(c: &Cell) -> Option<f64> {
    Some(match c {
        Cell::F64(v) => *v,
        Cell::F32(v) => f64::from(*v),
        Cell::U64(v) => *v as f64,
        Cell::I64(v) => *v as f64,
        Cell::U32(v) => f64::from(*v),
        Cell::I32(v) => f64::from(*v),
        Cell::Bool(v) => f64::from(u8::from(*v)),
        Cell::Str(_) | Cell::Bytes(_) => return None,
    })
}

fn text(c: &Cell) -> String {
    match c {
        Cell::F64(v) => format!("{v:?}"),
        Cell::F32(v) => format!("{v:?}"),
        Cell::U64(v) => v.to_string(),
        Cell::I64(v) => v.to_string(),
        Cell::U32(v) => v.to_string(),
        Cell::I32(v) => v.to_string(),
        Cell::Bool(v) => v.to_string(),
        Cell::Str(v) => format!("{v:?}"),
        Cell::Bytes(v) => v.iter().map(|b| format!("{b:02x}")).collect(),
    }
}

fn same_bits(a: &Cell, b: &Cell) -> bool {
    match (a, b) {
        (Cell::F64(x), Cell::F64(y)) => x.to_bits() == y.to_bits(),
        (Cell::F32(x), Cell::F32(y)) => x.to_bits() == y.to_bits(),
        _ => a == b,
    }
}

impl ChannelState {
    fn new(topic: &str) -> ChannelState {
        ChannelState {
            topic: topic.to_string(),
            ..Default::default()
        }
    }

    /// The field named `name`, added when first met.
    fn field(&mut self, name: &str) -> usize {
        if let Some(&i) = self.by_name.get(name) {
            return i;
        }
        self.fields.push(FieldState {
            name: name.to_string(),
            first: None,
            differing: 0,
            sum_sq: 0.0,
            count: 0,
            max_abs: None,
        });
        self.by_name.insert(name.to_string(), self.fields.len() - 1);
        self.fields.len() - 1
    }

    /// The field of each of `names`' cells.
    fn slots(&mut self, names: &Arc<Vec<Column>>) -> Vec<usize> {
        if let Some((_, s)) = self.slots.iter().find(|(n, _)| Arc::ptr_eq(n, names)) {
            return s.clone();
        }
        let s: Vec<usize> = names.iter().map(|c| self.field(&c.name)).collect();
        self.slots.push((names.clone(), s.clone()));
        s
    }

    fn compare(&mut self, step: u64, (a, ka): (&Rows, usize), (b, kb): (&Rows, usize)) {
        self.steps_compared += 1;
        let (ca, cb) = (a.cells(ka), b.cells(kb));
        let mut any = false;
        if Arc::ptr_eq(&a.names, &b.names) || a.names == b.names {
            for (i, (x, y)) in self.slots(&a.names).into_iter().zip(ca.iter().zip(cb)) {
                any |= self.fields[i].add(step, x, y);
            }
        } else {
            // Two shapes: the cells are matched by name; a field one row lacks is that side's.
            let by_name = |names: &[Column], cells: &[Cell]| -> BTreeMap<String, Cell> {
                names
                    .iter()
                    .map(|c| c.name.clone())
                    .zip(cells.iter().cloned())
                    .collect()
            };
            let (ma, mb) = (by_name(&a.names, ca), by_name(&b.names, cb));
            for (name, x) in &ma {
                match mb.get(name) {
                    Some(y) => {
                        let i = self.field(name);
                        any |= self.fields[i].add(step, x, y);
                    }
                    None => {
                        self.only[0].insert(name.clone());
                    }
                }
            }
            for name in mb.keys().filter(|n| !ma.contains_key(*n)) {
                self.only[1].insert(name.clone());
            }
        }
        if any {
            self.steps_differing += 1;
        }
    }

    /// Pairs the rows both sides have queued, by step; a step one side skips is that side's
    /// alone. `done` says a side has ended, so its missing steps will not come.
    fn drain(&mut self, done: [bool; 2], recycle: &[mpsc::Sender<Flat>; 2]) {
        loop {
            let step = |side: usize| self.pending[side].front().map(|(r, k)| r.step(*k));
            let side = match (step(0), step(1)) {
                (Some(x), Some(y)) if x == y => {
                    let a = self.pending[0].pop_front().expect("checked");
                    let b = self.pending[1].pop_front().expect("checked");
                    self.compare(x, (&a.0, a.1), (&b.0, b.1));
                    self.advance(0, a, recycle);
                    self.advance(1, b, recycle);
                    continue;
                }
                (Some(x), Some(y)) => usize::from(y < x),
                (Some(_), None) if done[1] => 0,
                (None, Some(_)) if done[0] => 1,
                _ => return,
            };
            self.steps_only[side] += 1;
            let rows = self.pending[side].pop_front().expect("checked");
            self.advance(side, rows, recycle);
        }
    }

    /// Puts a message's rows back at the front with the next row, unless it was its last:
    /// then its buffer goes back to its reader.
    fn advance(&mut self, side: usize, (rows, k): (Rows, usize), recycle: &[mpsc::Sender<Flat>; 2]) {
        if k + 1 < rows.end {
            self.pending[side].push_front((rows, k + 1));
        } else {
            // A reader that has ended no longer takes buffers back.
            let _ = recycle[side].send(rows.flat);
        }
    }

    fn finish(self) -> ChannelDiff {
        let fields = self
            .fields
            .into_iter()
            .filter_map(|f| {
                let first = f.first?;
                Some(FieldDiff {
                    field: f.name,
                    steps_differing: f.differing,
                    first_step: first.step,
                    first_a: first.a,
                    first_b: first.b,
                    first_ulps: first.ulps,
                    max_abs: f.max_abs,
                    rms: (f.count > 0).then(|| crate::math::sqrt(f.sum_sq / f.count as f64)),
                })
            })
            .collect();
        let [only_a, only_b] = self.only;
        ChannelDiff {
            topic: self.topic,
            steps_compared: self.steps_compared,
            steps_differing: self.steps_differing,
            steps_only_in_a: self.steps_only[0],
            steps_only_in_b: self.steps_only[1],
            fields,
            fields_only_in_a: only_a.into_iter().collect(),
            fields_only_in_b: only_b.into_iter().collect(),
        }
    }
}

/// Reads both files on their own threads and compares their rows as they arrive. Returns
/// the channels' differences and, when a file stops early, why and the exit code.
fn compare_rows(files: &[Side<'_>; 2], period: u64) -> Result<(Sides, Option<(String, u8)>)> {
    std::thread::scope(|scope| {
        let (tx, rx) = mpsc::sync_channel::<(usize, Vec<Event>)>(8);
        let mut handles = Vec::new();
        let mut recycle = Vec::new();
        for (side, s) in files.iter().enumerate() {
            let tx = tx.clone();
            let (back, recycled) = mpsc::channel();
            recycle.push(back);
            handles.push(scope.spawn(move || produce(s, period, side, tx, recycled)));
        }
        let recycle: [mpsc::Sender<Flat>; 2] = recycle.try_into().expect("two sides");
        drop(tx);
        let mut states: BTreeMap<Arc<str>, ChannelState> = BTreeMap::new();
        let mut done = [false, false];
        let mut integrity: [Option<Integrity>; 2] = [None, None];
        for (side, event) in rx
            .into_iter()
            .flat_map(|(side, batch)| batch.into_iter().map(move |e| (side, e)))
        {
            match event {
                Event::Channel(topic) => {
                    let s = states
                        .entry(topic.clone())
                        .or_insert_with(|| ChannelState::new(&topic));
                    s.seen[side] = true;
                }
                Event::Rows(rows, first) => {
                    let s = states.get_mut(&rows.topic).expect("declared before its messages");
                    s.pending[side].push_back((rows, first));
                    s.drain(done, &recycle);
                }
                Event::End(i) => {
                    done[side] = true;
                    integrity[side] = Some(i);
                    for s in states.values_mut() {
                        s.drain(done, &recycle);
                    }
                }
            }
        }
        for h in handles {
            h.join().expect("a reader thread does not panic")?;
        }
        let mut sides = Sides {
            channels: Vec::new(),
            only_in_a: Vec::new(),
            only_in_b: Vec::new(),
        };
        for (topic, s) in states {
            match s.seen {
                [true, true] => sides.channels.push(s.finish()),
                [true, false] => sides.only_in_a.push(topic.to_string()),
                _ => sides.only_in_b.push(topic.to_string()),
            }
        }
        let mut partial = None;
        for (side, i) in integrity.into_iter().enumerate() {
            let path = files[side].path.display();
            match i {
                Some(Integrity::Whole) | None => {}
                Some(Integrity::CutShort(why)) => {
                    partial.get_or_insert((format!("{path} is cut short: {why}"), 3));
                }
                Some(Integrity::Damaged(why)) => {
                    partial.get_or_insert((format!("{path} is damaged: {}", why.join("; ")), 1));
                }
            }
        }
        Ok((sides, partial))
    })
}

impl std::fmt::Display for DiffReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "A: {}\nB: {}", self.a.display(), self.b.display())?;
        if !self.window.is_whole() {
            writeln!(f, "compared {} only (metrics too)", self.window)?;
        }
        if let Some(t) = &self.topics {
            writeln!(f, "compared the topics {} only", t.join(","))?;
        }
        if let Some(v) = &self.view {
            writeln!(
                f,
                "wrote the comparison view {}: {} messages of the two runs (A under /a, B under /b), {} plant samples compared under /diff",
                v.path.display(),
                v.messages_copied,
                v.samples_compared
            )?;
        }
        let differing = self.channels.iter().filter(|c| !c.identical()).count();
        writeln!(
            f,
            "{} channels compared step by step: {} identical, {differing} differ",
            self.channels.len(),
            self.channels.len() - differing
        )?;
        for t in &self.channels_only_in_a {
            writeln!(f, "  {t}: only in A")?;
        }
        for t in &self.channels_only_in_b {
            writeln!(f, "  {t}: only in B")?;
        }
        for c in self.channels.iter().filter(|c| !c.identical()) {
            write!(
                f,
                "{}: {} of {} steps differ",
                c.topic, c.steps_differing, c.steps_compared
            )?;
            if c.steps_only_in_a + c.steps_only_in_b > 0 {
                write!(
                    f,
                    "; {} steps only in A, {} only in B",
                    c.steps_only_in_a, c.steps_only_in_b
                )?;
            }
            writeln!(f)?;
            for d in &c.fields {
                write!(
                    f,
                    "  {:28} {:>7} steps; first at step {}: A {} B {}",
                    d.field, d.steps_differing, d.first_step, d.first_a, d.first_b
                )?;
                if let Some(u) = d.first_ulps {
                    write!(f, " ({u} ULP)")?;
                }
                if let (Some(m), Some(r)) = (d.max_abs, d.rms) {
                    write!(f, "; max |B−A| {m:.3e}, RMS {r:.3e}")?;
                }
                writeln!(f)?;
            }
            for n in &c.fields_only_in_a {
                writeln!(f, "  {n}: only in A")?;
            }
            for n in &c.fields_only_in_b {
                writeln!(f, "  {n}: only in B")?;
            }
        }
        writeln!(f, "{:38} {:>14} {:>14} {:>14}", "metrics", "A", "B", "B − A")?;
        for m in &self.metrics {
            let (label, scale) = METRICS
                .iter()
                .find(|(k, _, _)| *k == m.key)
                .map_or((m.key.as_str(), 1.0), |(_, l, s)| (*l, *s));
            let show = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{:.6}", v * scale));
            let delta = m.a.zip(m.b).map(|(x, y)| y - x);
            writeln!(
                f,
                "  {label:36} {:>14} {:>14} {:>14}",
                show(m.a),
                show(m.b),
                show(delta)
            )?;
        }
        match self.better_after_settle.as_deref() {
            Some("a") => writeln!(f, "after the settle time, A tracks better")?,
            Some("b") => writeln!(f, "after the settle time, B tracks better")?,
            Some(_) => writeln!(f, "after the settle time, both track the same")?,
            None => {}
        }
        for why in &self.failed {
            writeln!(f, "FAIL {why}")?;
        }
        if let Some(why) = &self.partial {
            writeln!(f, "PARTIAL: the comparison stops where a file does: {why}")?;
        }
        writeln!(
            f,
            "verdict: {}",
            if self.identical {
                "the runs are identical, bit for bit"
            } else {
                "the runs differ"
            }
        )
    }
}
