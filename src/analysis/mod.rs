//! Analysis of a recording: the metrics of a run and the chapter's figures, computed from the
//! file alone (its scenario and rule bases come from its metadata).
//!
//! Each metric names the channels it needs; a file without one of them reports that metric
//! as missing, with the reason, and still computes the others.

pub mod csv;
pub mod figures;
pub mod plots;
pub(crate) mod series;
pub mod stream;
pub mod surface;

use crate::math::Bounded;
use std::io::{Cursor, Read};
use std::path::{Path, PathBuf};

use prost::Message;
use serde::Serialize;

use crate::control::{PlatformControlOutput, PlatformController, Precompensator};
use crate::error::{Error, Result};
use crate::format::{block, convert, names};
use crate::scenario::LoadedScenario;
use crate::wire;

/// The time series of a recording, one entry per arm step (plant samples include the initial
/// state as entry 0).
#[derive(Debug, Clone)]
pub struct Recording {
    /// The file read.
    pub path: PathBuf,
    /// The scenario and rule bases the file carries.
    pub loaded: LoadedScenario,
    /// The arm period, for sample times.
    pub arm_period_s: f64,
    /// Plant samples: [x, y, z] of the tool in the world.
    pub tool_m: Vec<[f64; 3]>,
    /// Joint angles per plant sample.
    pub q_rad: Vec<[f64; 3]>,
    /// Applied torque per plant sample.
    pub applied_torque_nm: Vec<[f64; 3]>,
    /// Platform pose: O and the heading.
    pub platform: Vec<[f64; 3]>,
    /// The desired tool position for plant samples 1, 2, …
    pub desired_tool_m: Vec<[f64; 3]>,
    /// Per controller step: θd and θ per joint.
    pub joint_desired_rad: Vec<[f64; 3]>,
    /// Measured joint angles per controller step.
    pub joint_measured_rad: Vec<[f64; 3]>,
    /// Per controller step: the precompensator's e and Δe per joint.
    pub precompensator_error_rad: Vec<[f64; 3]>,
    /// The precompensator's Δe per controller step.
    pub precompensator_delta_error_rad: Vec<[f64; 3]>,
    /// Whether each joint's torque saturated, per controller step.
    pub saturated: Vec<[bool; 3]>,
    /// Per coordinator step: the platform controller's input and output.
    pub platform_input: Vec<wire::PlatformControlInput>,
    /// Platform controller outputs per coordinator step.
    pub platform_output: Vec<wire::PlatformControlOutput>,
    /// Whether the whole file was read and agrees with its summary.
    pub integrity: crate::read::Integrity,
}

impl Recording {
    /// Reads every channel the analysis uses, streaming the file record by record (its
    /// metadata first, then its messages).
    pub fn read(path: &Path) -> Result<Recording> {
        let ends_with_magic = crate::read::ends_with_magic(path);
        Self::from_source(
            crate::read::open(path)?,
            crate::read::open(path)?,
            path,
            ends_with_magic,
        )
    }

    /// [`Recording::read`] from a file in memory.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Recording> {
        let ends_with_magic = crate::read::bytes_end_with_magic(bytes);
        Self::from_source(Cursor::new(bytes), Cursor::new(bytes), path, ends_with_magic)
    }

    /// `metadata` and `messages` are two readers of the same file from its start.
    fn from_source(
        metadata: impl Read,
        mut messages: impl Read + std::io::Seek,
        path: &Path,
        ends_with_magic: bool,
    ) -> Result<Recording> {
        let loaded = crate::read::load_embedded(metadata, path)?;
        let mut r = Recording {
            path: path.to_path_buf(),
            arm_period_s: loaded.scenario.timing.arm_period_nanos as f64 * 1e-9,
            loaded,
            tool_m: Vec::new(),
            q_rad: Vec::new(),
            applied_torque_nm: Vec::new(),
            platform: Vec::new(),
            desired_tool_m: Vec::new(),
            joint_desired_rad: Vec::new(),
            joint_measured_rad: Vec::new(),
            precompensator_error_rad: Vec::new(),
            precompensator_delta_error_rad: Vec::new(),
            saturated: Vec::new(),
            platform_input: Vec::new(),
            platform_output: Vec::new(),
            integrity: crate::read::Integrity::Whole,
        };
        let bad = |topic: &str, e: prost::DecodeError| {
            Error::invalid(path, topic, format!("undecodable message: {e}"))
        };
        let integrity =
            crate::read::scan_assessed(&mut messages, path, ends_with_magic, &mut |topic, _t, data| {
                match topic {
                    names::PLANT => {
                        let m = wire::PlantState::decode(data).map_err(|e| bad(topic, e))?;
                        r.tool_m.extend(convert::plant_tools_m(&m));
                        r.q_rad.extend(block::steps(&m.q_rad));
                        r.applied_torque_nm.extend(convert::plant_torques_nm(&m));
                        r.platform.extend(convert::plant_platform_poses(&m));
                    }
                    names::REFERENCE => {
                        let m = wire::Reference::decode(data).map_err(|e| bad(topic, e))?;
                        r.desired_tool_m.extend(convert::reference_desired_m(&m));
                    }
                    names::PRECOMPENSATOR_INPUT => {
                        let m = wire::PrecompensatorInput::decode(data).map_err(|e| bad(topic, e))?;
                        r.joint_desired_rad.extend(block::steps(&m.desired_rad));
                        r.joint_measured_rad.extend(block::steps(&m.measured_rad));
                    }
                    names::PRECOMPENSATOR_OUTPUT => {
                        let m = wire::PrecompensatorOutput::decode(data).map_err(|e| bad(topic, e))?;
                        r.precompensator_error_rad.extend(block::steps(&m.error_rad));
                        r.precompensator_delta_error_rad
                            .extend(block::steps(&m.delta_error_rad));
                    }
                    names::PID_OUTPUT => {
                        let m = wire::PidOutput::decode(data).map_err(|e| bad(topic, e))?;
                        r.saturated.extend(block::steps(&m.saturated));
                    }
                    names::PLATFORM_INPUT => {
                        r.platform_input
                            .push(wire::PlatformControlInput::decode(data).map_err(|e| bad(topic, e))?);
                    }
                    names::PLATFORM_OUTPUT => {
                        r.platform_output
                            .push(wire::PlatformControlOutput::decode(data).map_err(|e| bad(topic, e))?);
                    }
                    _ => {}
                }
                Ok(crate::read::Walk::Continue(()))
            })?;
        r.integrity = integrity;
        Ok(r)
    }

    /// Time of plant sample `sample`.
    pub fn time_s(&self, sample: usize) -> f64 {
        sample as f64 * self.arm_period_s
    }

    /// B, the platform's control point, per plant sample.
    pub(crate) fn platform_b_m(&self) -> Vec<[f64; 2]> {
        let params = &self.loaded.scenario.platform;
        self.platform.iter().map(|p| series::b_of(params, *p)).collect()
    }
}

/// End-effector error statistics over a window.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorMetrics {
    /// Samples in the window.
    pub samples: u64,
    /// RMS error norm.
    pub rms_m: f64,
    /// Largest error norm.
    pub max_m: f64,
    /// RMS error per world axis.
    pub rms_axis_m: [f64; 3],
    /// Largest |error| per world axis.
    pub max_axis_m: [f64; 3],
}

/// How often each rule fired (strength > 0) and its summed strength, in file order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RuleFiring {
    /// Rule labels, in file order.
    pub labels: Vec<String>,
    /// (first input's term, second input's term) of each rule, for the grid view.
    pub terms: Vec<(String, String)>,
    /// The two inputs' names.
    pub input_names: (String, String),
    /// Rule-base evaluations counted.
    pub evaluations: u64,
    /// Per rule: evaluations in which it fired.
    pub fired: Vec<u64>,
    /// Per rule: the sum of its firing strengths.
    pub strength: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
/// A metric that could not be computed.
pub struct Missing {
    /// Its name.
    pub metric: String,
    /// Why: the channels it needs that the file lacks.
    pub reason: String,
}

/// Everything `mm-analyze` reports. Keys are stable; a metric whose channels are absent is
/// null and listed in `missing`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Metrics {
    /// The file analysed.
    pub file: PathBuf,
    /// Its scenario's name.
    pub scenario: String,
    /// The coordination mode it ran in.
    pub coordination_mode: String,
    /// Recorded time.
    pub duration_s: f64,
    /// Plant steps recorded.
    pub arm_steps: u64,
    /// The settle time of the "after settle" metrics.
    pub settle_s: f64,
    /// Tool error RMS over the run.
    pub ee_error_rms_m: Option<f64>,
    /// Tool error max over the run.
    pub ee_error_max_m: Option<f64>,
    /// Tool error statistics over the run.
    pub ee_error_whole_run: Option<ErrorMetrics>,
    /// Tool error statistics after the settle time.
    pub ee_error_after_settle: Option<ErrorMetrics>,
    /// When the task's motion ends: X_E(t) holds still from then on.
    pub move_end_s: f64,
    /// Tool error statistics from the end of the task's motion on (no samples when the run
    /// ends with the move): its max is the stop's peak (issue 28).
    pub ee_error_after_move_end: Option<ErrorMetrics>,
    /// Joint tracking error θd − θ, RMS per joint.
    pub joint_error_rms_rad: Option<[f64; 3]>,
    /// Joint tracking error, max per joint.
    pub joint_error_max_rad: Option<[f64; 3]>,
    /// ∫τ²dt per joint.
    pub control_effort_nm2s: Option<[f64; 3]>,
    /// Torque-saturated steps per joint.
    pub saturated_steps: Option<[u64; 3]>,
    /// Of those, the steps whose torque led to a plant sample at or after the settle time: the
    /// steps the "after settle" error counts (issue 10: none once a run has settled).
    pub saturated_steps_after_settle: Option<[u64; 3]>,
    /// Length of B's path.
    pub platform_path_length_m: Option<f64>,
    /// Distance from the final B to the last goal given to the platform controller.
    pub platform_final_error_m: Option<f64>,
    /// Distance from the final tool position to its final desired position.
    pub ee_final_error_m: Option<f64>,
    /// Precompensator rule firings over the recorded (e, Δe).
    pub precompensator_rule_firing: Option<RuleFiring>,
    /// Platform rule firings over the recorded (ρ, θ).
    pub platform_rule_firing: Option<RuleFiring>,
    /// Where a file cut short at its tail (the crash case) stops, if it does.
    pub truncated: Option<String>,
    /// What is wrong before the end of a damaged file, each naming the place; the metrics
    /// then cover only what was read up to the damage.
    pub damaged: Vec<String>,
    /// Metrics that could not be computed, and why.
    pub missing: Vec<Missing>,
    /// The part of the file the metrics cover, when `--start`/`--end`/`--topics` chose one:
    /// absent for the whole file, so a window's metrics are never mistaken for the run's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub coverage: Option<Coverage>,
}

/// What a windowed or topic-selected analysis read (`mm-analyze --start/--end/--topics`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Coverage {
    /// The window's first time, seconds from the run's start.
    pub start_s: f64,
    /// Its last time.
    pub end_s: f64,
    /// The plant samples (and arm steps) it holds: those timed `n` × the arm period within it.
    pub samples: [u64; 2],
    /// The topics read, when chosen (metrics that need others are listed as missing).
    pub topics: Option<Vec<String>>,
    /// Chunks read.
    pub chunks_read: usize,
    /// The file's chunk count, when its summary says.
    pub chunks_in_file: Option<usize>,
    /// Whether the chunks were found through the chunk index.
    pub indexed: bool,
}

impl std::fmt::Display for Coverage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "  covers {} s to {} s only (plant samples {} to {})",
            self.start_s, self.end_s, self.samples[0], self.samples[1]
        )?;
        if let Some(t) = &self.topics {
            write!(f, ", topics {}", t.join(","))?;
        }
        match (self.indexed, self.chunks_in_file) {
            (true, Some(all)) => writeln!(
                f,
                "; read {} of the file's {all} chunks, through its chunk index",
                self.chunks_read
            ),
            _ => writeln!(f, "; read {} chunks from the start", self.chunks_read),
        }
    }
}

fn error_metrics(errors: impl Iterator<Item = [f64; 3]>) -> ErrorMetrics {
    let (mut n, mut sum_sq, mut max_axis, mut max) = (0u64, [0.0f64; 3], [0.0f64; 3], 0.0f64);
    for e in errors {
        n += 1;
        for i in 0..3 {
            sum_sq[i] += e[i] * e[i];
            max_axis[i] = max_axis[i].at_least(e[i].abs());
        }
        max = max.at_least(crate::math::sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]));
    }
    let d = n.max(1) as f64;
    ErrorMetrics {
        samples: n,
        rms_m: crate::math::sqrt(sum_sq.iter().sum::<f64>() / d),
        max_m: max,
        rms_axis_m: sum_sq.map(|s| crate::math::sqrt(s / d)),
        max_axis_m: max_axis,
    }
}

/// A rule base's rules with no firings yet: labels and the terms of their two inputs.
fn no_firings(block: &crate::fuzzy::FunctionBlock) -> RuleFiring {
    let rules: Vec<&crate::fuzzy::Rule> = block.rule_blocks.iter().flat_map(|b| &b.rules).collect();
    let term_of = |r: &crate::fuzzy::Rule, input: usize| {
        r.antecedents.iter().find(|a| a.input == input).map_or_else(
            || "any".into(),
            |a| block.inputs[input].terms[a.term].name.clone(),
        )
    };
    let name = |i: usize| block.inputs.get(i).map_or_else(String::new, |v| v.name.clone());
    RuleFiring {
        labels: rules.iter().map(|r| format!("RULE {}", r.label)).collect(),
        terms: rules.iter().map(|r| (term_of(r, 0), term_of(r, 1))).collect(),
        input_names: (name(0), name(1)),
        evaluations: 0,
        fired: vec![0; rules.len()],
        strength: vec![0.0; rules.len()],
    }
}

impl RuleFiring {
    fn add(&mut self, firing: &[f64]) {
        self.evaluations += 1;
        for (k, &f) in firing.iter().enumerate() {
            self.fired[k] += u64::from(f > 0.0);
            self.strength[k] += f;
        }
    }
}

/// Computes every metric the recording has the channels for.
pub fn metrics(r: &Recording) -> Metrics {
    let loaded = &r.loaded;
    let mut need = Needs::default();
    let mut m = Metrics::empty(
        &r.path,
        loaded,
        r.tool_m.len() as u64,
        r.arm_period_s,
        &r.integrity,
    );

    end_effector_metrics(r, &mut need, &mut m);
    joint_metrics(r, &mut need, &mut m);
    effort_metrics(r, &mut need, &mut m);
    saturation_metrics(r, &mut need, &mut m);
    platform_metrics(r, &mut need, &mut m);
    precompensator_firing_metrics(r, &mut need, &mut m);
    platform_firing_metrics(r, &mut need, &mut m);
    m.missing = need.missing;
    m
}

/// The metrics whose channels are absent, with the reason, in the order they were asked for.
#[derive(Default)]
struct Needs {
    missing: Vec<Missing>,
    /// What was read, when not the whole file: a channel left out by `--topics`, or absent
    /// from a window, is named as such.
    coverage: Option<Coverage>,
}

impl Metrics {
    /// `mm-analyze`'s exit code for these metrics: 0 when the whole file was read, 1 when it
    /// is damaged before its end, 3 when it is cut short at its tail (the crash case), as
    /// `mm-replay` (ARCHITECTURE.md "Verdicts").
    pub fn exit_code(&self) -> u8 {
        if !self.damaged.is_empty() {
            1
        } else if self.truncated.is_some() {
            3
        } else {
            0
        }
    }

    /// The metrics of a file before any is computed: what it is, how long it ran (from its
    /// plant samples, the initial state included), every metric `None`.
    fn empty(
        file: &Path,
        loaded: &LoadedScenario,
        plant_samples: u64,
        arm_period_s: f64,
        integrity: &crate::read::Integrity,
    ) -> Metrics {
        use crate::read::Integrity;
        let s = &loaded.scenario;
        let move_end_s = loaded.trajectory().end_s();
        let steps = plant_samples.saturating_sub(1);
        Metrics {
            file: file.to_path_buf(),
            scenario: s.name.clone(),
            coordination_mode: s.coordination.mode.name().into(),
            duration_s: steps as f64 * arm_period_s,
            arm_steps: steps,
            settle_s: s.metrics.settle_s,
            ee_error_rms_m: None,
            ee_error_max_m: None,
            ee_error_whole_run: None,
            ee_error_after_settle: None,
            move_end_s,
            ee_error_after_move_end: None,
            joint_error_rms_rad: None,
            joint_error_max_rad: None,
            control_effort_nm2s: None,
            saturated_steps: None,
            saturated_steps_after_settle: None,
            platform_path_length_m: None,
            platform_final_error_m: None,
            ee_final_error_m: None,
            precompensator_rule_firing: None,
            platform_rule_firing: None,
            truncated: match integrity {
                Integrity::CutShort(why) => Some(why.clone()),
                _ => None,
            },
            damaged: match integrity {
                Integrity::Damaged(problems) => problems.clone(),
                _ => Vec::new(),
            },
            missing: Vec::new(),
            coverage: None,
        }
    }
}

impl Needs {
    /// Whether every channel the metric needs is there; otherwise notes it as missing.
    fn need(&mut self, metric: &str, channels: &[(&str, bool)]) -> bool {
        let absent: Vec<&str> = channels
            .iter()
            .filter(|(_, have)| !have)
            .map(|(c, _)| *c)
            .collect();
        if absent.is_empty() {
            return true;
        }
        let topics = self.coverage.as_ref().and_then(|c| c.topics.as_ref());
        let left_out = |c: &&str| topics.is_some_and(|t| !t.iter().any(|x| x == c));
        let reason = if absent.iter().any(left_out) {
            "which --topics leaves out"
        } else if self.coverage.is_some() {
            "which the file does not have in what was read"
        } else {
            "which the file does not have"
        };
        self.missing.push(Missing {
            metric: metric.into(),
            reason: format!("needs channel {}, {reason}", absent.join(" and ")),
        });
        false
    }
}

/// Tool error over the run and after the settle time.
fn end_effector_metrics(r: &Recording, need: &mut Needs, m: &mut Metrics) {
    if need.need(
        "end-effector error",
        &[
            (names::PLANT, !r.tool_m.is_empty()),
            (names::REFERENCE, !r.desired_tool_m.is_empty()),
        ],
    ) {
        // Desired entry k belongs to plant sample k + 1 (the state after step k).
        let errors = || {
            r.desired_tool_m
                .iter()
                .zip(r.tool_m.iter().skip(1))
                .enumerate()
                .map(|(k, (d, t))| (k + 1, [t[0] - d[0], t[1] - d[1], t[2] - d[2]]))
        };
        let whole = error_metrics(errors().map(|(_, e)| e));
        let after = error_metrics(
            errors()
                .filter(|(n, _)| r.time_s(*n) >= m.settle_s)
                .map(|(_, e)| e),
        );
        m.ee_error_rms_m = Some(whole.rms_m);
        m.ee_error_max_m = Some(whole.max_m);
        m.ee_error_whole_run = Some(whole);
        m.ee_error_after_settle = Some(after);
        m.ee_error_after_move_end = Some(error_metrics(
            errors()
                .filter(|(n, _)| r.time_s(*n) >= m.move_end_s)
                .map(|(_, e)| e),
        ));
        if let (Some(t), Some(d)) = (r.tool_m.get(r.desired_tool_m.len()), r.desired_tool_m.last()) {
            m.ee_final_error_m = Some(crate::math::sqrt(
                (0..3)
                    .map(|i| {
                        let e = t[i] - d[i];
                        e * e
                    })
                    .sum(),
            ));
        }
    }
}

/// Joint tracking error θd − θ per joint.
fn joint_metrics(r: &Recording, need: &mut Needs, m: &mut Metrics) {
    if need.need(
        "joint tracking error",
        &[(names::PRECOMPENSATOR_INPUT, !r.joint_desired_rad.is_empty())],
    ) {
        let (mut sum_sq, mut max) = ([0.0f64; 3], [0.0f64; 3]);
        for (d, q) in r.joint_desired_rad.iter().zip(&r.joint_measured_rad) {
            for j in 0..3 {
                let e = d[j] - q[j];
                sum_sq[j] += e * e;
                max[j] = max[j].at_least(e.abs());
            }
        }
        let n = r.joint_desired_rad.len().max(1) as f64;
        m.joint_error_rms_rad = Some(sum_sq.map(|s| crate::math::sqrt(s / n)));
        m.joint_error_max_rad = Some(max);
    }
}

/// ∫τ² dt per joint.
fn effort_metrics(r: &Recording, need: &mut Needs, m: &mut Metrics) {
    if need.need("control effort", &[(names::PLANT, !r.tool_m.is_empty())]) {
        let mut effort = [0.0; 3];
        for tau in r.applied_torque_nm.iter().skip(1) {
            for j in 0..3 {
                effort[j] += tau[j] * tau[j] * r.arm_period_s;
            }
        }
        m.control_effort_nm2s = Some(effort);
    }
}

/// Torque-saturated steps per joint.
fn saturation_metrics(r: &Recording, need: &mut Needs, m: &mut Metrics) {
    if need.need(
        "torque saturation",
        &[(names::PID_OUTPUT, !r.saturated.is_empty())],
    ) {
        let mut counts = [0u64; 3];
        let mut after = [0u64; 3];
        for (k, s) in r.saturated.iter().enumerate() {
            // Step k's torque makes plant sample k + 1.
            let settled = r.time_s(k + 1) >= m.settle_s;
            for j in 0..3 {
                counts[j] += u64::from(s[j]);
                after[j] += u64::from(s[j] && settled);
            }
        }
        m.saturated_steps = Some(counts);
        m.saturated_steps_after_settle = Some(after);
    }
}

/// The platform's path length and final position error.
fn platform_metrics(r: &Recording, need: &mut Needs, m: &mut Metrics) {
    if need.need("platform path", &[(names::PLANT, !r.tool_m.is_empty())]) {
        let b = r.platform_b_m();
        let length: f64 = b
            .windows(2)
            .map(|w| crate::math::hypot(w[1][0] - w[0][0], w[1][1] - w[0][1]))
            .sum();
        m.platform_path_length_m = Some(length);
        if need.need(
            "platform final position error",
            &[(names::PLATFORM_INPUT, !r.platform_input.is_empty())],
        ) {
            let (goal, last) = (r.platform_input.last().unwrap(), b.last().unwrap());
            m.platform_final_error_m = Some(crate::math::hypot(
                goal.goal_x_m - last[0],
                goal.goal_y_m - last[1],
            ));
        }
    }
}

/// How often each precompensator rule fires on the recorded (e, Δe).
fn precompensator_firing_metrics(r: &Recording, need: &mut Needs, m: &mut Metrics) {
    let s = &r.loaded.scenario;
    if need.need(
        "precompensator rule firing",
        &[(
            names::PRECOMPENSATOR_OUTPUT,
            !r.precompensator_error_rad.is_empty(),
        )],
    ) {
        let rules = &r.loaded.precompensator_rules;
        let mut counts = no_firings(&rules.block);
        let mut firing = vec![0.0; counts.labels.len()];
        let precompensators: [Precompensator; 3] =
            std::array::from_fn(|j| Precompensator::new(rules.engine.clone(), &s.precompensator, j));
        // Step after step, joint after joint within a step: the order a running simulation
        // produces them in (`stream::MetricsObserver` sums them as they come).
        for (e, de) in r
            .precompensator_error_rad
            .iter()
            .zip(&r.precompensator_delta_error_rad)
        {
            for (j, pre) in precompensators.iter().enumerate() {
                pre.firing(e[j], de[j], &mut firing);
                counts.add(&firing);
            }
        }
        m.precompensator_rule_firing = Some(counts);
    }
}

/// How often each platform rule fires on the recorded (ρ, θ).
fn platform_firing_metrics(r: &Recording, need: &mut Needs, m: &mut Metrics) {
    let s = &r.loaded.scenario;
    if need.need(
        "platform rule firing",
        &[(names::PLATFORM_OUTPUT, !r.platform_output.is_empty())],
    ) {
        let rules = &r.loaded.platform_rules;
        let controller = PlatformController::new(
            rules.engine.clone(),
            s.platform_controller.clone(),
            s.platform.clone(),
        );
        let mut counts = no_firings(&rules.block);
        let mut firing = vec![0.0; counts.labels.len()];
        for o in &r.platform_output {
            let out = PlatformControlOutput {
                rho_m: o.rho_m,
                bearing_deg: o.bearing_deg,
                ..Default::default()
            };
            controller.firing(&out, &mut firing);
            counts.add(&firing);
        }
        m.platform_rule_firing = Some(counts);
    }
}

impl std::fmt::Display for Metrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let m = self;
        let mm = |v: f64| format!("{:.4} mm", v * 1e3);
        let axes = |v: [f64; 3]| format!("x {:.4}, y {:.4}, z {:.4} mm", v[0] * 1e3, v[1] * 1e3, v[2] * 1e3);
        writeln!(
            f,
            "{}: scenario {} ({}), {:.3} s, {} arm steps",
            m.file.display(),
            m.scenario,
            m.coordination_mode,
            m.duration_s,
            m.arm_steps
        )?;
        if let Some(c) = &m.coverage {
            write!(f, "{c}")?;
        }
        if let Some(t) = &m.truncated {
            writeln!(f, "  (file cut short: {t}; the metrics cover what is there)")?;
        }
        for d in &m.damaged {
            writeln!(f, "  (damaged: {d}; the metrics cover the file up to there)")?;
        }
        writeln!(f, "end-effector error")?;
        // The move's end is shown only when the run goes on past it.
        let after_move_end = m.ee_error_after_move_end.clone().filter(|e| e.samples > 1);
        for (name, e) in [
            ("whole run", &m.ee_error_whole_run),
            (&*format!("after {:.1} s", m.settle_s), &m.ee_error_after_settle),
            (&*format!("after stop {:.1} s", m.move_end_s), &after_move_end),
        ] {
            if let Some(e) = e {
                writeln!(
                    f,
                    "  {name:<14} RMS {:>12} ({})   max {:>12} ({})",
                    mm(e.rms_m),
                    axes(e.rms_axis_m),
                    mm(e.max_m),
                    axes(e.max_axis_m)
                )?;
            }
        }
        if let Some(v) = m.ee_final_error_m {
            writeln!(f, "  final          {}", mm(v))?;
        }
        let joints = |v: [f64; 3], unit: &str| format!("{:.4e}, {:.4e}, {:.4e} {unit}", v[0], v[1], v[2]);
        if let (Some(rms), Some(max)) = (m.joint_error_rms_rad, m.joint_error_max_rad) {
            writeln!(
                f,
                "joint tracking error θd − θ   RMS {}   max {}",
                joints(rms, "rad"),
                joints(max, "rad")
            )?;
        }
        if let Some(v) = m.control_effort_nm2s {
            writeln!(
                f,
                "control effort ∫τ²dt         {:.3}, {:.3}, {:.3} N²m²s",
                v[0], v[1], v[2]
            )?;
        }
        if let Some(v) = m.saturated_steps {
            write!(f, "torque-saturated steps       {}, {}, {}", v[0], v[1], v[2])?;
            if let Some(a) = m.saturated_steps_after_settle {
                write!(f, " ({}, {}, {} after {:.1} s)", a[0], a[1], a[2], m.settle_s)?;
            }
            f.write_str("\n")?;
        }
        if let Some(v) = m.platform_path_length_m {
            write!(f, "platform path                {v:.4} m")?;
            if let Some(e) = m.platform_final_error_m {
                write!(f, ", final distance from its goal {}", mm(e))?;
            }
            f.write_str("\n")?;
        }
        for (name, rule_firing) in [
            ("precompensator", &m.precompensator_rule_firing),
            ("platform", &m.platform_rule_firing),
        ] {
            if let Some(rf) = rule_firing {
                write_rule_firing(f, name, rf)?;
            }
        }
        for miss in &m.missing {
            writeln!(f, "missing: {} — {}", miss.metric, miss.reason)?;
        }
        Ok(())
    }
}

/// "NAME rules: A of N fired over E evaluations; most often: …" with the five busiest rules.
fn write_rule_firing(f: &mut std::fmt::Formatter<'_>, name: &str, rf: &RuleFiring) -> std::fmt::Result {
    let mut order: Vec<usize> = (0..rf.labels.len()).collect();
    order.sort_by(|&a, &b| rf.fired[b].cmp(&rf.fired[a]).then(a.cmp(&b)));
    let active = rf.fired.iter().filter(|&&c| c > 0).count();
    let top: Vec<String> = order
        .iter()
        .take(5)
        .filter(|&&k| rf.fired[k] > 0)
        .map(|&k| {
            format!(
                "{} ({} IS {}, {} IS {}) {}",
                rf.labels[k], rf.input_names.0, rf.terms[k].0, rf.input_names.1, rf.terms[k].1, rf.fired[k]
            )
        })
        .collect();
    writeln!(
        f,
        "{name} rules: {active} of {} fired over {} evaluations; most often: {}",
        rf.labels.len(),
        rf.evaluations,
        top.join("; ")
    )
}
