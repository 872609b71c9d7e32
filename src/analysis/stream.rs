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
use super::series::{stream_samples, Extent};
use super::{no_firings, ErrorMetrics, Metrics, Needs, RuleFiring};
use crate::control::{PlatformControlOutput, PlatformController, Precompensator};
use crate::error::{Error, Result};
use crate::format::names;
use crate::format::{block, convert};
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

/// The metrics of a file, and the figures and CSV `outputs` asks for, all streamed: the
/// metrics' pass, then one more that feeds every sample to the CSV rows and to the figures'
/// decimation ([`super::figures`]). Returns the metrics and the files written.
pub fn analyze_file(path: &Path, outputs: &Outputs) -> Result<(Metrics, Vec<PathBuf>)> {
    // Refused by name before anything opens it (opening a FIFO would block).
    drop(crate::read::open(path)?);
    let ends_with_magic = crate::read::ends_with_magic(path);
    analyze(&mut || crate::read::open(path), path, ends_with_magic, outputs)
}

/// [`analyze_file`] for a file in memory.
pub fn analyze_bytes(bytes: &[u8], path: &Path, outputs: &Outputs) -> Result<(Metrics, Vec<PathBuf>)> {
    let ends_with_magic = crate::read::bytes_end_with_magic(bytes);
    analyze(
        &mut || Ok(std::io::Cursor::new(bytes)),
        path,
        ends_with_magic,
        outputs,
    )
}

fn analyze<R: Read + Seek>(
    open: &mut dyn FnMut() -> Result<R>,
    path: &Path,
    ends_with_magic: bool,
    outputs: &Outputs,
) -> Result<(Metrics, Vec<PathBuf>)> {
    let loaded = crate::read::load_embedded(open()?, path)?;
    let (metrics, extent) = stream(open, path, ends_with_magic, &loaded)?;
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
    stream_samples(open()?, path, &loaded, extent, &mut |sample| {
        if let Some(f) = &mut figures {
            f.add(sample);
        }
        csv.as_mut().map_or(Ok(()), |c| c.row(sample))
    })?;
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
    torque_samples: u64,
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

    /// A plant sample's applied torque (the initial state's first, which no step applied).
    fn effort(&mut self, torque_nm: [f64; 3]) {
        if self.t.torque_samples > 0 {
            for j in 0..3 {
                self.t.effort[j] += torque_nm[j] * torque_nm[j] * self.arm_period_s;
            }
        }
        self.t.torque_samples += 1;
    }

    /// A plant sample's platform pose (x_O, y_O, φ): the path its point B travels.
    fn platform_pose(&mut self, pose: [f64; 3]) {
        let [x, y] = super::series::b_of(&self.loaded.scenario.platform, pose);
        if let Some([px, py]) = self.t.last_b {
            self.t.path_length_m += crate::math::hypot(x - px, y - py);
        }
        self.t.last_b = Some([x, y]);
    }

    /// The next plant sample's tool position (from sample 1 on) with its desired one.
    fn tracked(&mut self, tool: [f64; 3], desired: [f64; 3]) {
        let t = &mut self.t;
        t.paired += 1;
        let e = [tool[0] - desired[0], tool[1] - desired[1], tool[2] - desired[2]];
        t.last_error = e;
        t.whole.add(e);
        // This pair is plant sample `paired` (the state after step paired − 1).
        let t_s = t.paired as f64 * self.arm_period_s;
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

    /// An arm step's saturation flags per joint.
    fn pid_step(&mut self, saturated: [bool; 3]) {
        self.t.saturated_steps += 1;
        // Step k's torque makes plant sample k + 1, at (k + 1) dt.
        let settled =
            self.t.saturated_steps as f64 * self.arm_period_s >= self.loaded.scenario.metrics.settle_s;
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

    fn metrics(self, path: &Path, integrity: &Integrity) -> Metrics {
        let firings = (self.precompensator_firing, self.platform_firing);
        self.t
            .metrics(self.loaded, path, self.arm_period_s, integrity, firings)
    }
}

/// A recording's messages into [`Sums`]: the blocks decoded, and the pairs that span
/// messages (tool sample k + 1 with desired entry k, which the plant and reference blocks
/// carry apart) matched through short queues, as the in-memory `zip` matches them.
struct Pass<'a> {
    sums: Sums<'a>,
    /// Tool samples from 1 on, against desired entries from 0 on.
    tracking: Pairs<[f64; 3], [f64; 3]>,
}

fn undecodable(path: &Path, topic: &str, e: prost::DecodeError) -> Error {
    Error::invalid(path, topic, format!("undecodable message: {e}"))
}

impl Pass<'_> {
    fn message(&mut self, path: &Path, topic: &str, data: &[u8]) -> Result<()> {
        let bad = |e| undecodable(path, topic, e);
        let sums = &mut self.sums;
        match topic {
            names::PLANT => self.plant(&wire::PlantState::decode(data).map_err(bad)?),
            names::REFERENCE => {
                let m = wire::Reference::decode(data).map_err(bad)?;
                let desired: Vec<[f64; 3]> = convert::reference_desired_m(&m).collect();
                sums.t.desired_entries += desired.len() as u64;
                self.tracking
                    .extend(Vec::new(), desired, |t, d| sums.tracked(t, d));
            }
            names::PRECOMPENSATOR_INPUT => {
                let m = wire::PrecompensatorInput::decode(data).map_err(bad)?;
                for (d, q) in block::steps(&m.desired_rad).zip(block::steps(&m.measured_rad)) {
                    sums.joint_error(d, q);
                }
            }
            names::PRECOMPENSATOR_OUTPUT => {
                let m = wire::PrecompensatorOutput::decode(data).map_err(bad)?;
                for (e, de) in block::steps(&m.error_rad).zip(block::steps(&m.delta_error_rad)) {
                    sums.precompensator_step(e, de);
                }
            }
            names::PID_OUTPUT => {
                let m = wire::PidOutput::decode(data).map_err(bad)?;
                for s in block::steps(&m.saturated) {
                    sums.pid_step(s);
                }
            }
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

    fn plant(&mut self, m: &wire::PlantState) {
        let tools: Vec<[f64; 3]> = convert::plant_tools_m(m).collect();
        // Tool sample 0 (the initial state) has no desired entry.
        let skip = usize::from(self.sums.t.tool_samples == 0).min(tools.len());
        let sums = &mut self.sums;
        sums.t.tool_samples += tools.len() as u64;
        for tau in convert::plant_torques_nm(m) {
            sums.effort(tau);
        }
        for pose in convert::plant_platform_poses(m) {
            sums.platform_pose(pose);
        }
        self.tracking
            .extend(tools[skip..].to_vec(), Vec::new(), |t, d| sums.tracked(t, d));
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
        self.sums.metrics(path, &Integrity::Whole)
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
            self.sums.pid_step(a.saturated);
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
        self.sums.t.tool_samples += 1;
        self.sums.effort(s.applied_torque_nm.into());
        self.sums.platform_pose([p.x_o_m, p.y_o_m, p.heading_rad]);
        // The initial state has no desired entry.
        if self.sums.t.tool_samples > 1 {
            self.sums.t.desired_entries += 1;
            self.sums
                .tracked(s.tool_world_m.into(), s.desired_tool_world_m.into());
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

/// Runs one pass over the messages and judges the file as the walk and its summary show it.
fn pass<R: Read + Seek>(
    open: &mut dyn FnMut() -> Result<R>,
    path: &Path,
    ends_with_magic: bool,
    each: &mut dyn FnMut(&str, &[u8]) -> Result<()>,
) -> Result<Integrity> {
    crate::read::scan_assessed(&mut open()?, path, ends_with_magic, &mut |topic, _t, data| {
        each(topic, data)?;
        Ok(Walk::Continue(()))
    })
}

/// The metrics, and how many samples and desired entries the file holds.
fn stream<R: Read + Seek>(
    open: &mut dyn FnMut() -> Result<R>,
    path: &Path,
    ends_with_magic: bool,
    loaded: &LoadedScenario,
) -> Result<(Metrics, Extent)> {
    let mut p = Pass {
        sums: Sums::new(loaded),
        tracking: Pairs::default(),
    };
    let integrity = pass(open, path, ends_with_magic, &mut |topic, data| {
        p.message(path, topic, data)
    })?;
    let extent = Extent {
        samples: p.sums.t.tool_samples,
        desired_entries: p.sums.t.desired_entries,
    };
    Ok((p.sums.metrics(path, &integrity), extent))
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
    ) -> Metrics {
        let mut need = Needs::default();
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
        m
    }
}
