//! The metrics of [`super::metrics`] computed while streaming the file, so memory stays flat
//! in its length, and then the figures and CSV from one more pass ([`analyze_file`]). The
//! metrics are the same numbers, bit for bit (`tests/analyze.rs` compares the two on whole,
//! cut and stripped recordings). Every sum runs in the order the in-memory path runs it:
//!
//! * tool sample k + 1 and desired entry k, which the plant and reference blocks carry apart,
//!   are matched across messages as the in-memory `zip` matches them, through a short queue;
//! * the precompensator's rule-firing strengths are summed step after step, joint after joint
//!   within a step: the order a running simulation produces them in, so the same accumulators
//!   ([`MetricsObserver`]) give a run's metrics without recording it, and one pass suffices.

// The per-joint index loops mirror the in-memory code these sums must equal bit for bit.
#![allow(clippy::needless_range_loop)]

use crate::math::Bounded;
use std::collections::VecDeque;
use std::io::{Read, Seek};
use std::path::{Path, PathBuf};

use prost::Message;

use super::csv::TimeSeriesCsv;
use super::figures::Figures;
use super::series::{Extent, Joiner, Sample};
use super::{no_firings, Coverage, ErrorMetrics, Metrics, Needs, RuleFiring};
use crate::control::{PlatformControlOutput, PlatformController, Precompensator};
use crate::error::{Error, Result};
use crate::format::names;
use crate::format::{block, convert};
use crate::read::window::{self, Window};
use crate::read::{Integrity, Walk};
use crate::scenario::LoadedScenario;
use crate::wire;

/// [`super::metrics`] of a file, streamed in one pass.
pub fn metrics_of_file(path: &Path) -> Result<Metrics> {
    analyze_file(path, &Outputs::default()).map(|(m, _)| m)
}

/// [`metrics_of_file`] for a file in memory.
pub fn metrics_of_bytes(bytes: &[u8], path: &Path) -> Result<Metrics> {
    analyze_bytes(bytes, path, &Outputs::default()).map(|(m, _)| m)
}

/// [`metrics_of_bytes`] of a recording of `loaded`, which is taken as it is instead of being
/// read back from the file (and validated): for a run a programmatic caller made past
/// validation, whose scenario the file's reader would refuse.
pub fn metrics_of_bytes_of(bytes: &[u8], path: &Path, loaded: &LoadedScenario) -> Result<Metrics> {
    let ends_with_magic = crate::read::bytes_end_with_magic(bytes);
    stream(
        &mut || Ok(std::io::Cursor::new(bytes)),
        path,
        ends_with_magic,
        loaded,
        &Selection::default(),
    )
    .map(|(m, _)| m)
}

/// What to write besides the metrics.
#[derive(Debug, Clone, Copy, Default)]
pub struct Outputs<'a> {
    /// Draw the figures and heat maps into this directory.
    pub plots: Option<&'a Path>,
    /// Write the CSV files into this directory.
    pub csv: Option<&'a Path>,
}

/// The part of a file to analyse (`--start`/`--end`/`--topics`); the default is all of it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Selection {
    /// The time window.
    pub window: Window,
    /// Only these topics (each must be one of the file's); the metrics that need others are
    /// listed as missing.
    pub topics: Option<Vec<String>>,
}

impl Selection {
    /// Whether it is the whole file.
    pub fn is_all(&self) -> bool {
        self.window.is_whole() && self.topics.is_none()
    }
}

/// The metrics of a file, and the figures and CSV `outputs` asks for, all streamed: the
/// metrics' pass, then one more that feeds every sample to the CSV rows and to the figures'
/// decimation ([`super::figures`]). Returns the metrics and the files written.
pub fn analyze_file(path: &Path, outputs: &Outputs) -> Result<(Metrics, Vec<PathBuf>)> {
    analyze_selected(path, outputs, &Selection::default())
}

/// [`analyze_file`] of the part of the file `selection` picks: a window is read through the
/// chunk index when the file has one, and the metrics say what they cover
/// ([`Metrics::coverage`]).
pub fn analyze_selected(
    path: &Path,
    outputs: &Outputs,
    selection: &Selection,
) -> Result<(Metrics, Vec<PathBuf>)> {
    // Refused by name before anything opens it (opening a FIFO would block).
    drop(crate::read::open(path)?);
    let ends_with_magic = crate::read::ends_with_magic(path);
    // A window seeks from chunk to chunk: a small buffer, refilled at each seek.
    let capacity = if selection.window.is_whole() {
        1 << 20
    } else {
        1 << 16
    };
    analyze(
        &mut || crate::read::open_buffered(path, capacity),
        path,
        ends_with_magic,
        outputs,
        selection,
    )
}

/// [`analyze_file`] for a file in memory.
pub fn analyze_bytes(bytes: &[u8], path: &Path, outputs: &Outputs) -> Result<(Metrics, Vec<PathBuf>)> {
    let ends_with_magic = crate::read::bytes_end_with_magic(bytes);
    analyze(
        &mut || Ok(std::io::Cursor::new(bytes)),
        path,
        ends_with_magic,
        outputs,
        &Selection::default(),
    )
}

fn analyze<R: Read + Seek>(
    open: &mut dyn FnMut() -> Result<R>,
    path: &Path,
    ends_with_magic: bool,
    outputs: &Outputs,
    selection: &Selection,
) -> Result<(Metrics, Vec<PathBuf>)> {
    let loaded = crate::read::load_embedded(open()?, path)?;
    let (metrics, extent) = stream(open, path, ends_with_magic, &loaded, selection)?;
    if outputs.plots.is_none() && outputs.csv.is_none() {
        return Ok((metrics, Vec::new()));
    }
    let s = &loaded.scenario;
    let mut figures = outputs.plots.map(|_| {
        Figures::new(
            extent,
            s.timing.arm_period_nanos as f64 * 1e-9,
            s.arm.link_lengths_m,
        )
    });
    let mut csv = outputs.csv.map(TimeSeriesCsv::create).transpose()?;
    let mut joiner = Joiner::new(&loaded, extent);
    let mut keep = Keep::ALL;
    let mut each = |sample: &Sample| {
        if let Some(f) = &mut figures {
            f.add(sample);
        }
        csv.as_mut().map_or(Ok(()), |c| c.row(sample))
    };
    pass(
        open,
        path,
        ends_with_magic,
        &loaded,
        selection,
        &mut keep,
        &mut |keep, topic, _t, data| {
            if keep.topic(topic) {
                joiner.message(path, topic, data, &mut each)?;
            }
            Ok(())
        },
    )?;
    joiner.finish(&mut each)?;
    let mut written = Vec::new();
    if let (Some(f), Some(dir)) = (&figures, outputs.plots) {
        written.extend(super::plots::draw(f, &metrics, dir)?);
    }
    if let (Some(c), Some(dir)) = (csv, outputs.csv) {
        written.push(c.finish()?);
        written.extend(super::csv::write_firings(&metrics, dir)?);
    }
    Ok((metrics, written))
}

/// Two sequences matched element by element, like `zip` over the whole of both.
struct Pairs<A, B> {
    a: VecDeque<A>,
    b: VecDeque<B>,
}

impl<A, B> Default for Pairs<A, B> {
    fn default() -> Self {
        Pairs {
            a: VecDeque::new(),
            b: VecDeque::new(),
        }
    }
}

impl<A, B> Pairs<A, B> {
    /// Queues both sides' new elements and hands over every pair now complete, in order.
    fn extend(
        &mut self,
        a: impl IntoIterator<Item = A>,
        b: impl IntoIterator<Item = B>,
        mut each: impl FnMut(A, B),
    ) {
        self.a.extend(a);
        self.b.extend(b);
        while !self.a.is_empty() && !self.b.is_empty() {
            let (x, y) = (
                self.a.pop_front().expect("not empty"),
                self.b.pop_front().expect("not empty"),
            );
            each(x, y);
        }
    }
}

/// The running sums of [`super::error_metrics`].
#[derive(Default)]
struct ErrorSums {
    n: u64,
    sum_sq: [f64; 3],
    max_axis: [f64; 3],
    max: f64,
}

impl ErrorSums {
    fn add(&mut self, e: [f64; 3]) {
        self.n += 1;
        for i in 0..3 {
            self.sum_sq[i] += e[i] * e[i];
            self.max_axis[i] = self.max_axis[i].at_least(e[i].abs());
        }
        self.max = self
            .max
            .at_least(crate::math::sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]));
    }

    fn metrics(&self) -> ErrorMetrics {
        let d = self.n.max(1) as f64;
        ErrorMetrics {
            samples: self.n,
            rms_m: crate::math::sqrt(self.sum_sq.iter().sum::<f64>() / d),
            max_m: self.max,
            rms_axis_m: self.sum_sq.map(|s| crate::math::sqrt(s / d)),
            max_axis_m: self.max_axis,
        }
    }
}

/// The first pass's plain sums and counts.
#[derive(Default)]
struct Totals {
    tool_samples: u64,
    desired_entries: u64,
    paired: u64,
    last_error: [f64; 3],
    whole: ErrorSums,
    after: ErrorSums,
    after_move_end: ErrorSums,
    joint_desired_steps: u64,
    joint_sum_sq: [f64; 3],
    joint_max: [f64; 3],
    effort: [f64; 3],
    saturated_steps: u64,
    saturated: [u64; 3],
    saturated_after_settle: [u64; 3],
    last_b: Option<[f64; 2]>,
    path_length_m: f64,
    last_goal: Option<(f64, f64)>,
    precompensator_steps: u64,
    platform_outputs: u64,
}

/// The accumulators every metric is summed in, fed one step at a time in simulation order,
/// from a recording's blocks ([`Pass`]) or straight from a running simulation
/// ([`MetricsObserver`]): the one place a metric is computed (ARCHITECTURE.md, "Analysis in
/// flat memory").
struct Sums<'a> {
    loaded: &'a LoadedScenario,
    /// When the task's motion ends.
    move_end_s: f64,
    arm_period_s: f64,
    t: Totals,
    /// One precompensator per joint, for the rule firings of its recorded (e, Δe).
    precompensators: [Precompensator; 3],
    precompensator_firing: RuleFiring,
    platform_firing: RuleFiring,
    platform_controller: PlatformController,
    firing_buffer: Vec<f64>,
}

impl<'a> Sums<'a> {
    fn new(loaded: &'a LoadedScenario) -> Self {
        let s = &loaded.scenario;
        let rules = &loaded.precompensator_rules;
        let platform_rules = &loaded.platform_rules;
        let precompensator_firing = no_firings(&rules.block);
        let platform_firing = no_firings(&platform_rules.block);
        Sums {
            loaded,
            move_end_s: loaded.trajectory().end_s(),
            arm_period_s: s.timing.arm_period_nanos as f64 * 1e-9,
            t: Totals::default(),
            precompensators: std::array::from_fn(|j| {
                Precompensator::new(rules.engine.clone(), &s.precompensator, j)
            }),
            firing_buffer: vec![
                0.0;
                precompensator_firing
                    .labels
                    .len()
                    .max(platform_firing.labels.len())
            ],
            precompensator_firing,
            platform_firing,
            platform_controller: PlatformController::new(
                platform_rules.engine.clone(),
                s.platform_controller.clone(),
                s.platform.clone(),
            ),
        }
    }

    /// Plant sample `n`'s applied torque (sample 0's, the initial state's, no step applied).
    fn effort(&mut self, n: u64, torque_nm: [f64; 3]) {
        if n > 0 {
            for j in 0..3 {
                self.t.effort[j] += torque_nm[j] * torque_nm[j] * self.arm_period_s;
            }
        }
    }

    /// A plant sample's platform pose (x_O, y_O, φ): the path its point B travels.
    fn platform_pose(&mut self, pose: [f64; 3]) {
        let [x, y] = super::series::b_of(&self.loaded.scenario.platform, pose);
        if let Some([px, py]) = self.t.last_b {
            self.t.path_length_m += crate::math::hypot(x - px, y - py);
        }
        self.t.last_b = Some([x, y]);
    }

    /// Plant sample `n`'s tool position (n ≥ 1, the state after step n − 1) with its
    /// desired one.
    fn tracked(&mut self, n: u64, tool: [f64; 3], desired: [f64; 3]) {
        let t = &mut self.t;
        t.paired += 1;
        let e = [tool[0] - desired[0], tool[1] - desired[1], tool[2] - desired[2]];
        t.last_error = e;
        t.whole.add(e);
        let t_s = n as f64 * self.arm_period_s;
        if t_s >= self.loaded.scenario.metrics.settle_s {
            t.after.add(e);
        }
        if t_s >= self.move_end_s {
            t.after_move_end.add(e);
        }
    }

    /// An arm step's joint references θd and measured θ.
    fn joint_error(&mut self, desired_rad: [f64; 3], measured_rad: [f64; 3]) {
        self.t.joint_desired_steps += 1;
        for j in 0..3 {
            let e = desired_rad[j] - measured_rad[j];
            self.t.joint_sum_sq[j] += e * e;
            self.t.joint_max[j] = self.t.joint_max[j].at_least(e.abs());
        }
    }

    /// An arm step's precompensator inputs (e, Δe) per joint: its rule firings, joint after
    /// joint within the step.
    fn precompensator_step(&mut self, error_rad: [f64; 3], delta_error_rad: [f64; 3]) {
        self.t.precompensator_steps += 1;
        let n = self.precompensator_firing.labels.len();
        for j in 0..3 {
            let buffer = &mut self.firing_buffer[..n];
            self.precompensators[j].firing(error_rad[j], delta_error_rad[j], buffer);
            self.precompensator_firing.add(buffer);
        }
    }

    /// Arm step `k`'s saturation flags per joint.
    fn pid_step(&mut self, k: u64, saturated: [bool; 3]) {
        self.t.saturated_steps += 1;
        // Step k's torque makes plant sample k + 1, at (k + 1) dt.
        let settled = (k + 1) as f64 * self.arm_period_s >= self.loaded.scenario.metrics.settle_s;
        for j in 0..3 {
            self.t.saturated[j] += u64::from(saturated[j]);
            self.t.saturated_after_settle[j] += u64::from(saturated[j] && settled);
        }
    }

    /// A coordinator tick's platform goal.
    fn platform_input(&mut self, goal_m: (f64, f64)) {
        self.t.last_goal = Some(goal_m);
    }

    /// A coordinator tick's platform controller inputs (ρ, θ): its rule firings.
    fn platform_output(&mut self, rho_m: f64, bearing_deg: f64) {
        self.t.platform_outputs += 1;
        let out = PlatformControlOutput {
            rho_m,
            bearing_deg,
            ..Default::default()
        };
        let n = self.platform_firing.labels.len();
        let buffer = &mut self.firing_buffer[..n];
        self.platform_controller.firing(&out, buffer);
        self.platform_firing.add(buffer);
    }

    fn metrics(self, path: &Path, integrity: &Integrity, coverage: Option<Coverage>) -> Metrics {
        let firings = (self.precompensator_firing, self.platform_firing);
        self.t
            .metrics(self.loaded, path, self.arm_period_s, integrity, firings, coverage)
    }
}

/// A recording's messages into [`Sums`]: the blocks decoded, and the pairs that span
/// messages (tool sample k + 1 with desired entry k, which the plant and reference blocks
/// carry apart) matched through short queues, as the in-memory `zip` matches them.
struct Pass<'a> {
    sums: Sums<'a>,
    /// Tool samples from 1 on (with their index), against desired entries.
    tracking: Pairs<(u64, [f64; 3]), [f64; 3]>,
}

/// The part of a file an analysis takes in (`--start`/`--end`/`--topics`): plant sample n
/// and arm step k by their time n (or k) × the arm period, a coordinator message by its log
/// time, as `mm-export` times its rows.
struct Keep {
    /// First and last plant sample (and arm step) kept.
    steps: (u64, u64),
    /// Log times kept, for the messages without a step field of the arm's.
    log_times: (u64, u64),
    /// The topics read; `None` reads them all.
    topics: Option<Vec<String>>,
}

impl Keep {
    const ALL: Keep = Keep {
        steps: (0, u64::MAX),
        log_times: (0, u64::MAX),
        topics: None,
    };

    fn log_time(&self, t: u64) -> bool {
        (self.log_times.0..=self.log_times.1).contains(&t)
    }

    fn topic(&self, topic: &str) -> bool {
        self.topics.as_ref().is_none_or(|t| t.iter().any(|x| x == topic))
    }

    /// The block's steps from `first_step` that are kept, with the block's values.
    fn block<T, I: Iterator<Item = T>>(&self, first_step: u64, values: I) -> impl Iterator<Item = (u64, T)> {
        let (first, last) = self.steps;
        (first_step..)
            .zip(values)
            .filter(move |(n, _)| (first..=last).contains(n))
    }
}

fn undecodable(path: &Path, topic: &str, e: prost::DecodeError) -> Error {
    Error::invalid(path, topic, format!("undecodable message: {e}"))
}

impl Pass<'_> {
    fn message(&mut self, keep: &Keep, path: &Path, topic: &str, log_time: u64, data: &[u8]) -> Result<()> {
        if !keep.topic(topic) {
            return Ok(());
        }
        let bad = |e| undecodable(path, topic, e);
        let sums = &mut self.sums;
        match topic {
            names::PLANT => self.plant(keep, &wire::PlantState::decode(data).map_err(bad)?),
            names::REFERENCE => {
                let m = wire::Reference::decode(data).map_err(bad)?;
                // Entry k is plant sample first_step + k.
                let desired: Vec<[f64; 3]> = keep
                    .block(m.first_step, convert::reference_desired_m(&m))
                    .map(|(_, d)| d)
                    .collect();
                sums.t.desired_entries += desired.len() as u64;
                self.tracking
                    .extend(Vec::new(), desired, |(n, t), d| sums.tracked(n, t, d));
            }
            names::PRECOMPENSATOR_INPUT => {
                let m = wire::PrecompensatorInput::decode(data).map_err(bad)?;
                let steps = block::steps(&m.desired_rad).zip(block::steps(&m.measured_rad));
                for (_, (d, q)) in keep.block(m.first_step, steps) {
                    sums.joint_error(d, q);
                }
            }
            names::PRECOMPENSATOR_OUTPUT => {
                let m = wire::PrecompensatorOutput::decode(data).map_err(bad)?;
                let steps = block::steps(&m.error_rad).zip(block::steps(&m.delta_error_rad));
                for (_, (e, de)) in keep.block(m.first_step, steps) {
                    sums.precompensator_step(e, de);
                }
            }
            names::PID_OUTPUT => {
                let m = wire::PidOutput::decode(data).map_err(bad)?;
                for (k, s) in keep.block(m.first_step, block::steps(&m.saturated)) {
                    sums.pid_step(k, s);
                }
            }
            _ if !keep.log_time(log_time) => {}
            names::PLATFORM_INPUT => {
                let m = wire::PlatformControlInput::decode(data).map_err(bad)?;
                sums.platform_input((m.goal_x_m, m.goal_y_m));
            }
            names::PLATFORM_OUTPUT => {
                let o = wire::PlatformControlOutput::decode(data).map_err(bad)?;
                sums.platform_output(o.rho_m, o.bearing_deg);
            }
            _ => {}
        }
        Ok(())
    }

    fn plant(&mut self, keep: &Keep, m: &wire::PlantState) {
        let sums = &mut self.sums;
        let tools: Vec<(u64, [f64; 3])> = keep.block(m.first_step, convert::plant_tools_m(m)).collect();
        sums.t.tool_samples += tools.len() as u64;
        for (n, tau) in keep.block(m.first_step, convert::plant_torques_nm(m)) {
            sums.effort(n, tau);
        }
        for (_, pose) in keep.block(m.first_step, convert::plant_platform_poses(m)) {
            sums.platform_pose(pose);
        }
        // Tool sample 0 (the initial state) has no desired entry.
        let tracked = tools.into_iter().filter(|(n, _)| *n > 0);
        self.tracking
            .extend(tracked, Vec::new(), |(n, t), d| sums.tracked(n, t, d));
    }
}

/// One arm step's per-joint values, gathered as the joints step.
#[derive(Default, Clone, Copy)]
struct ArmStep {
    desired_rad: [f64; 3],
    measured_rad: [f64; 3],
    error_rad: [f64; 3],
    delta_error_rad: [f64; 3],
    saturated: [bool; 3],
}

/// `Sums` fed by a running simulation: the metrics of a run without its recording, equal
/// bit for bit to what [`metrics_of_bytes`] computes from the recording of the same run
/// (`tests/analyze.rs`). `mm-sweep --no-record` runs this way and encodes nothing.
pub struct MetricsObserver<'a> {
    sums: Sums<'a>,
    /// The arm step being assembled joint by joint.
    step: ArmStep,
    stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

impl<'a> MetricsObserver<'a> {
    /// An observer of a run of `loaded`; `stop` set ends the run at its next step.
    pub fn new(
        loaded: &'a LoadedScenario,
        stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    ) -> Self {
        MetricsObserver {
            sums: Sums::new(loaded),
            step: Default::default(),
            stop,
        }
    }

    /// The metrics of what it saw, named `path` as a recording's would be.
    pub fn metrics(self, path: &Path) -> Metrics {
        self.sums.metrics(path, &Integrity::Whole, None)
    }
}

impl crate::sim::Observer for MetricsObserver<'_> {
    fn platform_control(
        &mut self,
        _time_nanos: u64,
        input: &crate::control::PlatformControlInput,
        output: &PlatformControlOutput,
    ) {
        self.sums.platform_input((input.goal_x_m, input.goal_y_m));
        self.sums.platform_output(output.rho_m, output.bearing_deg);
    }

    fn joint(&mut self, _time_nanos: u64, s: &crate::sim::JointStep) {
        let (j, a) = (s.joint, &mut self.step);
        a.desired_rad[j] = s.precompensator_input.desired_rad;
        a.measured_rad[j] = s.precompensator_input.measured_rad;
        a.error_rad[j] = s.precompensator_output.error_rad;
        a.delta_error_rad[j] = s.precompensator_output.delta_error_rad;
        a.saturated[j] = s.pid_output.saturated;
        if j == 2 {
            let a = self.step;
            self.sums.joint_error(a.desired_rad, a.measured_rad);
            // The firings came with each joint (`precompensator_firing`), in this order.
            self.sums.t.precompensator_steps += 1;
            let k = self.sums.t.saturated_steps;
            self.sums.pid_step(k, a.saturated);
        }
    }

    fn wants_precompensator_firing(&self) -> bool {
        true
    }

    /// The precompensator's own evaluation's firings: the numbers a recording's analysis
    /// recomputes from its (e, Δe), without evaluating the rule base a second time.
    fn precompensator_firing(&mut self, _joint: usize, firing: &[f64]) {
        self.sums.precompensator_firing.add(firing);
    }

    fn plant(&mut self, s: &crate::sim::PlantSample) {
        let p = &s.platform;
        let n = self.sums.t.tool_samples;
        self.sums.t.tool_samples += 1;
        self.sums.effort(n, s.applied_torque_nm.into());
        self.sums.platform_pose([p.x_o_m, p.y_o_m, p.heading_rad]);
        // The initial state has no desired entry.
        if n > 0 {
            self.sums.t.desired_entries += 1;
            self.sums
                .tracked(n, s.tool_world_m.into(), s.desired_tool_world_m.into());
        }
    }

    fn should_stop(&self) -> bool {
        self.stop
            .as_ref()
            .is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed))
    }
}

/// The metrics of a run of `loaded` without recording it ([`MetricsObserver`]), and the run's
/// summary; `path` names it as a recording's would be.
pub fn metrics_of_run(
    loaded: &LoadedScenario,
    path: &Path,
    stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
) -> (Metrics, crate::sim::RunSummary) {
    let mut observer = MetricsObserver::new(loaded, stop);
    let summary = crate::sim::run(loaded, &mut observer);
    (observer.metrics(path), summary)
}

/// A pass's consumer: what the selection keeps, and one message (topic, log time, bytes).
type OnKept<'a> = dyn FnMut(&Keep, &str, u64, &[u8]) -> Result<()> + 'a;

/// How a pass read the file: what it could trust, and what part of it a selection covered.
struct Walked {
    integrity: Integrity,
    coverage: Option<Coverage>,
}

impl Keep {
    /// What `selection` keeps of `plan`'s run.
    fn of(selection: &Selection, plan: &window::Plan, timing: &crate::scenario::Timing) -> Keep {
        let (span, period) = (plan.span, timing.arm_period_nanos);
        Keep {
            steps: (span.start_nanos.div_ceil(period), span.end_nanos / period),
            log_times: (
                timing.epoch_nanos + span.start_nanos,
                timing.epoch_nanos + span.end_nanos,
            ),
            topics: selection.topics.clone(),
        }
    }
}

/// Runs one pass over the messages `selection` wants and judges the file as the walk (and
/// its summary) show it: the whole file is walked from the start and held against its
/// summary; a window is read through the chunk index when the file has one
/// ([`window::records_in_span`]). `keep` is set to what the selection keeps.
fn pass<R: Read + Seek>(
    open: &mut dyn FnMut() -> Result<R>,
    path: &Path,
    ends_with_magic: bool,
    loaded: &LoadedScenario,
    selection: &Selection,
    keep: &mut Keep,
    each: &mut OnKept<'_>,
) -> Result<Walked> {
    let mut source = open()?;
    if selection.is_all() {
        *keep = Keep::ALL;
        let integrity =
            crate::read::scan_assessed(&mut source, path, ends_with_magic, &mut |topic, t, data| {
                each(keep, topic, t, data)?;
                Ok(Walk::Continue(()))
            })?;
        return Ok(Walked {
            integrity,
            coverage: None,
        });
    }
    let timing = &loaded.scenario.timing;
    let plan = window::Plan::new(
        &mut source,
        path,
        ends_with_magic,
        &loaded.scenario,
        &selection.window,
        selection.topics.as_deref(),
    )?;
    *keep = Keep::of(selection, &plan, timing);
    let mut by_topic = crate::read::walker::ByTopic::default();
    let walk = window::records_in_span(
        &mut source,
        path,
        plan.summary.as_ref(),
        plan.log_times,
        plan.span.whole,
        &mut |record| {
            by_topic.record(record, &mut |topic, t, data| {
                each(keep, topic, t, data)?;
                Ok(Walk::Continue(()))
            })
        },
    )?;
    let span = plan.span;
    Ok(Walked {
        integrity: walk.integrity,
        coverage: Some(Coverage {
            start_s: span.start_nanos as f64 / 1e9,
            end_s: span.end_nanos as f64 / 1e9,
            samples: [keep.steps.0, keep.steps.1],
            topics: selection.topics.clone(),
            chunks_read: walk.chunks_read,
            chunks_in_file: plan.summary.as_ref().map(|s| s.chunks.len()),
            indexed: walk.indexed,
        }),
    })
}

/// The metrics, and which samples and desired entries the pass took in.
fn stream<R: Read + Seek>(
    open: &mut dyn FnMut() -> Result<R>,
    path: &Path,
    ends_with_magic: bool,
    loaded: &LoadedScenario,
    selection: &Selection,
) -> Result<(Metrics, Extent)> {
    let mut p = Pass {
        sums: Sums::new(loaded),
        tracking: Pairs::default(),
    };
    let mut keep = Keep::ALL;
    let walked = pass(
        open,
        path,
        ends_with_magic,
        loaded,
        selection,
        &mut keep,
        &mut |keep, topic, t, data| p.message(keep, path, topic, t, data),
    )?;
    let extent = Extent {
        first_sample: keep.steps.0,
        samples: p.sums.t.tool_samples,
        desired_entries: p.sums.t.desired_entries,
    };
    Ok((p.sums.metrics(path, &walked.integrity, walked.coverage), extent))
}

impl Totals {
    /// The metrics, with the same `missing` entries in the same order as [`super::metrics`].
    fn metrics(
        self,
        loaded: &LoadedScenario,
        path: &Path,
        arm_period_s: f64,
        integrity: &Integrity,
        (precompensator_firing, platform_firing): (RuleFiring, RuleFiring),
        coverage: Option<Coverage>,
    ) -> Metrics {
        let mut need = Needs {
            missing: Vec::new(),
            coverage: coverage.clone(),
        };
        let have_plant = self.tool_samples > 0;
        let mut m = Metrics::empty(path, loaded, self.tool_samples, arm_period_s, integrity);
        let tracking = [
            (names::PLANT, have_plant),
            (names::REFERENCE, self.desired_entries > 0),
        ];
        if need.need("end-effector error", &tracking) {
            let whole = self.whole.metrics();
            m.ee_error_rms_m = Some(whole.rms_m);
            m.ee_error_max_m = Some(whole.max_m);
            m.ee_error_whole_run = Some(whole);
            m.ee_error_after_settle = Some(self.after.metrics());
            m.ee_error_after_move_end = Some(self.after_move_end.metrics());
            // The tool sample after the last desired entry exists exactly when every entry paired.
            if self.paired == self.desired_entries {
                let e = self.last_error;
                m.ee_final_error_m = Some(crate::math::sqrt((0..3).map(|i| e[i] * e[i]).sum()));
            }
        }
        if need.need(
            "joint tracking error",
            &[(names::PRECOMPENSATOR_INPUT, self.joint_desired_steps > 0)],
        ) {
            let n = self.joint_desired_steps.max(1) as f64;
            m.joint_error_rms_rad = Some(self.joint_sum_sq.map(|s| crate::math::sqrt(s / n)));
            m.joint_error_max_rad = Some(self.joint_max);
        }
        if need.need("control effort", &[(names::PLANT, have_plant)]) {
            m.control_effort_nm2s = Some(self.effort);
        }
        if need.need(
            "torque saturation",
            &[(names::PID_OUTPUT, self.saturated_steps > 0)],
        ) {
            m.saturated_steps = Some(self.saturated);
            m.saturated_steps_after_settle = Some(self.saturated_after_settle);
        }
        if need.need("platform path", &[(names::PLANT, have_plant)]) {
            m.platform_path_length_m = Some(self.path_length_m);
            if need.need(
                "platform final position error",
                &[(names::PLATFORM_INPUT, self.last_goal.is_some())],
            ) {
                if let (Some((gx, gy)), Some([bx, by])) = (self.last_goal, self.last_b) {
                    m.platform_final_error_m = Some(crate::math::hypot(gx - bx, gy - by));
                }
            }
        }
        if need.need(
            "precompensator rule firing",
            &[(names::PRECOMPENSATOR_OUTPUT, self.precompensator_steps > 0)],
        ) {
            m.precompensator_rule_firing = Some(precompensator_firing);
        }
        if need.need(
            "platform rule firing",
            &[(names::PLATFORM_OUTPUT, self.platform_outputs > 0)],
        ) {
            m.platform_rule_firing = Some(platform_firing);
        }
        m.missing = need.missing;
        m.coverage = coverage;
        m
    }
}
