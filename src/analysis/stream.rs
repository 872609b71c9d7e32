//! The metrics of [`super::metrics`] computed while streaming the file, so memory stays flat
//! in its length, and then the figures and CSV from one more pass ([`analyze_file`]). The
//! metrics are the same numbers, bit for bit (`tests/analyze.rs` compares the two on whole,
//! cut and stripped recordings). Every sum runs in the order the in-memory path runs it:
//!
//! * pairs (tool sample k + 1 with desired entry k, θd with θ, e with Δe) are matched across
//!   messages as the in-memory `zip` matches them, through short queues;
//! * the precompensator's rule-firing strengths are summed joint after joint (all of joint 0's
//!   steps, then joint 1's, then joint 2's), so joints 1 and 2 take a pass of their own over
//!   the file each: a single pass would interleave the joints and change the sums' last bits.

// The per-joint index loops mirror the in-memory code these sums must equal bit for bit.
#![allow(clippy::needless_range_loop)]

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
use crate::format::block;
use crate::format::names;
use crate::read::{Integrity, Walk};
use crate::scenario::LoadedScenario;
use crate::wire;

/// [`super::metrics`] of a file, streamed: one pass for everything but joints 1 and 2's
/// rule firings, one pass each for those.
pub fn metrics_of_file(path: &Path) -> Result<Metrics> {
    analyze_file(path, &Outputs::default()).map(|(m, _)| m)
}

/// [`metrics_of_file`] for a file in memory.
pub fn metrics_of_bytes(bytes: &[u8], path: &Path) -> Result<Metrics> {
    analyze_bytes(bytes, path, &Outputs::default()).map(|(m, _)| m)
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
/// metrics' passes, then one more that feeds every sample to the CSV rows and to the figures'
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
            self.max_axis[i] = self.max_axis[i].max(e[i].abs());
        }
        self.max = self
            .max
            .max(crate::math::sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]));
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

/// Everything the first pass keeps: the totals, the pairings in progress, and the
/// controllers that recompute firing strengths.
struct Pass<'a> {
    loaded: &'a LoadedScenario,
    /// When the task's motion ends.
    move_end_s: f64,
    arm_period_s: f64,
    t: Totals,
    /// Tool samples from 1 on, against desired entries from 0 on.
    tracking: Pairs<[f64; 3], [f64; 3]>,
    joints: Pairs<[f64; 3], [f64; 3]>,
    firing_joint0: Firing<'a>,
    platform_firing: RuleFiring,
    platform_controller: PlatformController,
    firing_buffer: Vec<f64>,
}

/// One joint's precompensator firings, fed the recorded (e, Δe) pairs in order.
struct Firing<'a> {
    joint: usize,
    pairs: Pairs<[f64; 3], [f64; 3]>,
    precompensator: Precompensator,
    counts: &'a mut RuleFiring,
    buffer: Vec<f64>,
}

impl<'c> Firing<'c> {
    fn new(loaded: &LoadedScenario, joint: usize, counts: &'c mut RuleFiring) -> Self {
        let rules = &loaded.precompensator_rules;
        let n = counts.labels.len();
        Firing {
            joint,
            pairs: Pairs::default(),
            precompensator: Precompensator::new(rules.engine.clone(), &loaded.scenario.precompensator, joint),
            counts,
            buffer: vec![0.0; n],
        }
    }

    fn add(&mut self, out: &wire::PrecompensatorOutput) {
        let (j, pre, counts, buffer) = (
            self.joint,
            &self.precompensator,
            &mut *self.counts,
            &mut self.buffer,
        );
        self.pairs.extend(
            block::steps(&out.error_rad),
            block::steps(&out.delta_error_rad),
            |e, de| {
                pre.firing(e[j], de[j], buffer);
                counts.add(buffer);
            },
        );
    }
}

fn undecodable(path: &Path, topic: &str, e: prost::DecodeError) -> Error {
    Error::invalid(path, topic, format!("undecodable message: {e}"))
}

impl Pass<'_> {
    fn message(&mut self, path: &Path, topic: &str, data: &[u8]) -> Result<()> {
        let bad = |e| undecodable(path, topic, e);
        match topic {
            names::PLANT => self.plant(&wire::PlantState::decode(data).map_err(bad)?),
            names::REFERENCE => {
                let m = wire::Reference::decode(data).map_err(bad)?;
                self.tracking_pairs(Vec::new(), block::steps(&m.desired_tool_m).collect());
            }
            names::PRECOMPENSATOR_INPUT => {
                let m = wire::PrecompensatorInput::decode(data).map_err(bad)?;
                let desired: Vec<[f64; 3]> = block::steps(&m.desired_rad).collect();
                self.t.joint_desired_steps += desired.len() as u64;
                let (sum_sq, max) = (&mut self.t.joint_sum_sq, &mut self.t.joint_max);
                self.joints
                    .extend(desired, block::steps(&m.measured_rad), |d, q| {
                        for j in 0..3 {
                            let e = d[j] - q[j];
                            sum_sq[j] += e * e;
                            max[j] = max[j].max(e.abs());
                        }
                    });
            }
            names::PRECOMPENSATOR_OUTPUT => {
                let m = wire::PrecompensatorOutput::decode(data).map_err(bad)?;
                self.t.precompensator_steps += (m.error_rad.len() / 3) as u64;
                self.firing_joint0.add(&m);
            }
            names::PID_OUTPUT => {
                let m = wire::PidOutput::decode(data).map_err(bad)?;
                let settle_s = self.loaded.scenario.metrics.settle_s;
                for s in block::steps(&m.saturated) {
                    self.t.saturated_steps += 1;
                    // Step k's torque makes plant sample k + 1, at (k + 1) dt.
                    let settled = self.t.saturated_steps as f64 * self.arm_period_s >= settle_s;
                    for j in 0..3 {
                        self.t.saturated[j] += u64::from(s[j]);
                        self.t.saturated_after_settle[j] += u64::from(s[j] && settled);
                    }
                }
            }
            names::PLATFORM_INPUT => {
                let m = wire::PlatformControlInput::decode(data).map_err(bad)?;
                self.t.last_goal = Some((m.goal_x_m, m.goal_y_m));
            }
            names::PLATFORM_OUTPUT => {
                let o = wire::PlatformControlOutput::decode(data).map_err(bad)?;
                self.t.platform_outputs += 1;
                let out = PlatformControlOutput {
                    rho_m: o.rho_m,
                    bearing_deg: o.bearing_deg,
                    ..Default::default()
                };
                self.platform_controller.firing(&out, &mut self.firing_buffer);
                self.platform_firing.add(&self.firing_buffer);
            }
            _ => {}
        }
        Ok(())
    }

    fn plant(&mut self, m: &wire::PlantState) {
        let tools: Vec<[f64; 3]> = block::steps(&m.tool_m).collect();
        // Tool sample 0 (the initial state) has no desired entry.
        let skip = usize::from(self.t.tool_samples == 0).min(tools.len());
        self.t.tool_samples += tools.len() as u64;
        self.tracking_pairs(tools[skip..].to_vec(), Vec::new());
        for tau in block::steps(&m.applied_torque_nm) {
            if self.t.torque_samples > 0 {
                for j in 0..3 {
                    self.t.effort[j] += tau[j] * tau[j] * self.arm_period_s;
                }
            }
            self.t.torque_samples += 1;
        }
        let params = &self.loaded.scenario.platform;
        for k in 0..m.x_o_m.len().min(m.y_o_m.len()).min(m.heading_rad.len()) {
            let [x, y] = super::series::b_of(params, [m.x_o_m[k], m.y_o_m[k], m.heading_rad[k]]);
            if let Some([px, py]) = self.t.last_b {
                self.t.path_length_m += crate::math::hypot(x - px, y - py);
            }
            self.t.last_b = Some([x, y]);
        }
    }

    fn tracking_pairs(&mut self, tools: Vec<[f64; 3]>, desired: Vec<[f64; 3]>) {
        self.t.desired_entries += desired.len() as u64;
        let settle_s = self.loaded.scenario.metrics.settle_s;
        let move_end_s = self.move_end_s;
        let (paired, last, whole, after, after_move_end, dt) = (
            &mut self.t.paired,
            &mut self.t.last_error,
            &mut self.t.whole,
            &mut self.t.after,
            &mut self.t.after_move_end,
            self.arm_period_s,
        );
        self.tracking.extend(tools, desired, |t, d| {
            *paired += 1;
            let e = [t[0] - d[0], t[1] - d[1], t[2] - d[2]];
            *last = e;
            whole.add(e);
            // This pair is plant sample `paired` (the state after step paired − 1).
            let t_s = *paired as f64 * dt;
            if t_s >= settle_s {
                after.add(e);
            }
            if t_s >= move_end_s {
                after_move_end.add(e);
            }
        });
    }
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
    let s = &loaded.scenario;
    let mut precompensator_firing = no_firings(&loaded.precompensator_rules.block);
    let platform_rules = &loaded.platform_rules;
    let platform_firing = no_firings(&platform_rules.block);
    let mut p = Pass {
        loaded,
        move_end_s: loaded.trajectory().end_s(),
        arm_period_s: s.timing.arm_period_nanos as f64 * 1e-9,
        t: Totals::default(),
        tracking: Pairs::default(),
        joints: Pairs::default(),
        firing_joint0: Firing::new(loaded, 0, &mut precompensator_firing),
        firing_buffer: vec![0.0; platform_firing.labels.len()],
        platform_firing,
        platform_controller: PlatformController::new(
            platform_rules.engine.clone(),
            s.platform_controller.clone(),
            s.platform.clone(),
        ),
    };
    let integrity = pass(open, path, ends_with_magic, &mut |topic, data| {
        p.message(path, topic, data)
    })?;
    let (totals, platform_firing, arm_period_s) = (p.t, p.platform_firing, p.arm_period_s);
    for joint in 1..3 {
        if totals.precompensator_steps == 0 {
            break;
        }
        let mut f = Firing::new(loaded, joint, &mut precompensator_firing);
        pass(open, path, ends_with_magic, &mut |topic, data| {
            if topic == names::PRECOMPENSATOR_OUTPUT {
                f.add(&wire::PrecompensatorOutput::decode(data).map_err(|e| undecodable(path, topic, e))?);
            }
            Ok(())
        })?;
    }
    let firings = (precompensator_firing, platform_firing);
    let extent = Extent {
        samples: totals.tool_samples,
        desired_entries: totals.desired_entries,
    };
    Ok((
        totals.metrics(loaded, path, arm_period_s, &integrity, firings),
        extent,
    ))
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
                m.ee_final_error_m = Some(crate::math::sqrt((0..3).map(|i| e[i].powi(2)).sum()));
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
