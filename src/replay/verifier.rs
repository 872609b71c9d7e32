//! The verifier: a state machine fed one recorded message at a time in log_time order. Each
//! controller channel has its method; an input is kept until its output arrives, then the
//! controller is stepped on the recorded input and every output field is compared with the
//! recorded one by its bits.

use crate::math::Bounded;
use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use prost::Message;

use super::alternative::Alternative;
use super::report::{Comparison, FieldSummary, Mismatch, ReplayReport, Verdict};
use super::ReplayOptions;
use crate::control::{PlatformController, Precompensator};
use crate::error::{Error, Result};
use crate::format::block::{ShortBlock, JOINTS};
use crate::format::{convert, names};
use crate::math::ulps;
use crate::read::{Damage, Integrity, Walk};
use crate::scenario::LoadedScenario;
use crate::sim::{Controllers, NoObserver, Simulation};
use crate::wire;

/// A compared field's name, formatted only when it mismatches (the common case allocates
/// nothing).
#[derive(Debug, Clone, Copy)]
pub(super) enum Field {
    Plain(&'static str),
    /// `name[joint j+1]`.
    Joint(&'static str, usize),
    /// `name[element]`.
    Element(&'static str, &'static str),
}

impl fmt::Display for Field {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Field::Plain(n) => f.write_str(n),
            Field::Joint(n, j) => write!(f, "{n}[joint {}]", j + 1),
            Field::Element(n, e) => write!(f, "{n}[{e}]"),
        }
    }
}

/// Compares values and keeps the tally of mismatches in the report.
struct Checker {
    report: ReplayReport,
    keep_going: bool,
    arm_period_nanos: u64,
}

impl Checker {
    /// Compares each (field, recorded, recomputed) by its bits; breaks at a mismatch unless
    /// `--keep-going`.
    fn check(&mut self, controller: &str, channel: &str, step: u64, fields: &[(Field, f64, f64)]) -> Walk {
        for &(field, recorded, recomputed) in fields {
            if recorded.to_bits() != recomputed.to_bits()
                && !self.mismatch(controller, channel, step, field, recorded, recomputed)
            {
                return Walk::Break(());
            }
        }
        Walk::Continue(())
    }

    /// Records a mismatch; returns whether to go on.
    fn mismatch(
        &mut self,
        controller: &str,
        channel: &str,
        step: u64,
        field: Field,
        recorded: f64,
        recomputed: f64,
    ) -> bool {
        let field = field.to_string();
        let report = &mut self.report;
        report.mismatch_count += 1;
        let key = format!("{channel} {}", field.split('[').next().unwrap_or(&field));
        let e = report.mismatches_by_field.entry(key).or_insert(FieldSummary {
            count: 0,
            max_abs_difference: 0.0,
            first_step: step,
            last_step: step,
        });
        e.count += 1;
        e.max_abs_difference = e.max_abs_difference.at_least((recorded - recomputed).abs());
        e.last_step = step;
        if report.first_mismatch.is_none() {
            report.first_mismatch = Some(Mismatch {
                controller: controller.into(),
                channel: channel.into(),
                step,
                time_s: (step * self.arm_period_nanos) as f64 * 1e-9,
                field,
                recorded,
                recomputed,
                ulps: ulps(recorded, recomputed),
            });
        }
        self.keep_going
    }
}

/// The precompensators on another rule base (`--rules-arm`).
type AltPrecompensator = Alternative<[Precompensator; 3]>;

/// One joint step's (field, recorded, recomputed), or a block too short to hold it.
type StepFields<const N: usize> = std::result::Result<[(Field, f64, f64); N], ShortBlock>;

/// Inputs waiting for their outputs.
#[derive(Default)]
struct Pending {
    precompensator: Option<wire::PrecompensatorInput>,
    pid: Option<wire::PidInput>,
    network: Option<wire::NetworkInput>,
    platform: Option<wire::PlatformControlInput>,
}

/// The input channels a complete file of the scenario's mode must hold.
const REQUIRED: [&str; 4] = [
    names::PRECOMPENSATOR_INPUT,
    names::PID_INPUT,
    names::NETWORK_INPUT,
    names::PLATFORM_INPUT,
];

/// The error for a block shorter than its step count; allocates nothing until it is called.
fn short<'p>(path: &'p Path, topic: &'p str) -> impl Fn(ShortBlock) -> Error + 'p {
    move |e| Error::invalid(path, topic, e.to_string())
}

/// One message as it arrived, decoded on demand.
struct Raw<'m> {
    path: &'m Path,
    topic: &'m str,
    log_time: u64,
    data: &'m [u8],
}

impl Raw<'_> {
    /// Decodes the message as `M`, named `what` in the error.
    fn decode<M: Message + Default>(&self, what: &str) -> Result<M> {
        M::decode(self.data).map_err(|e| {
            Error::invalid(
                self.path,
                self.topic,
                format!("cannot decode {what} at log_time {}: {e}", self.log_time),
            )
        })
    }
}

/// The controllers as the recording's snapshot left them.
fn controllers_at(loaded: &LoadedScenario, snapshot: &wire::Snapshot, path: &Path) -> Result<Controllers> {
    let snap = convert::snapshot_from_wire(snapshot).map_err(|_| {
        Error::invalid(
            path,
            names::SNAPSHOT,
            format!("malformed snapshot at step {}", snapshot.step),
        )
    })?;
    let mut c = Controllers::new(loaded);
    c.restore(&snap);
    Ok(c)
}

/// Arm steps between state snapshots (written every `snapshot_period_nanos`).
pub(super) fn snapshot_every(s: &crate::scenario::Scenario) -> u64 {
    (s.recording.snapshot_period_nanos / s.timing.arm_period_nanos).max(1)
}

/// The steps a verification covers: the snapshot it starts from (the latest at or before
/// `from_step`, also when that step is past the run) and the snapshot an `--end` window stops
/// at (the first at or after the end; `u64::MAX` without one).
pub(super) fn window_steps(s: &crate::scenario::Scenario, options: &ReplayOptions) -> (u64, u64) {
    let every = snapshot_every(s);
    let total_steps = crate::sim::total_ticks(&s.timing);
    let from_step = options.from_step.min(total_steps.saturating_sub(1));
    let until_step = options.end_s.map_or(u64::MAX, |end_s| {
        let step = (end_s * 1e9 / s.timing.arm_period_nanos as f64).ceil() as u64;
        step.div_ceil(every) * every
    });
    (from_step / every * every, until_step)
}

/// Replay of one file: fed by [`Verifier::message`], closed by [`Verifier::finish`].
pub(super) struct Verifier<'a> {
    loaded: &'a LoadedScenario,
    path: &'a Path,
    options: &'a ReplayOptions,
    checker: Checker,
    controllers: Option<Controllers>,
    seen_header: bool,
    pending: Pending,
    verified: BTreeMap<&'static str, u64>,
    last_time_nanos: u64,
    required_seen: [bool; 4],
    snapshot_every: u64,
    start_step: u64,
    total_steps: u64,
    /// `--rules-*`: second controllers on the other rule bases, fed the same recorded inputs.
    alt_precompensator: Option<AltPrecompensator>,
    alt_platform: Option<Alternative<PlatformController>>,
    /// `--resim`: the whole run again, stepped along as the recorded plant states arrive.
    resim: Option<Simulation>,
    /// Per controller, the step its next recorded block or tick must start at: a gap or a
    /// reordering (swapped chunks, a lost one) stops the verification instead of pairing
    /// inputs with the wrong outputs.
    next_step: BTreeMap<&'static str, u64>,
    /// Arm steps per coordinator tick.
    steps_per_tick: u64,
    /// A gap or reordering found, which ends the walk.
    out_of_order: Option<String>,
    /// The step after the last one any controller input in the file covers: where the
    /// recorded run ends (before the scenario's end when it was interrupted).
    end_step: u64,
    /// The snapshot the current segment started from.
    segment_start: u64,
    /// `--end`: the snapshot step the window ends at (the first at or after the end).
    until_step: u64,
    /// The walk reached `until_step`'s snapshot.
    window_ended: bool,
    /// A worker's job ends at this snapshot step (`u64::MAX`: at the file's end).
    segment_until: u64,
    /// The job reached `segment_until`'s snapshot: everything after it is the next job's.
    segment_done: bool,
    /// The snapshot this verifier started from, which the merge checks the previous job's
    /// state against.
    start_snapshot: Option<wire::Snapshot>,
}

impl<'a> Verifier<'a> {
    pub(super) fn new(loaded: &'a LoadedScenario, path: &'a Path, options: &'a ReplayOptions) -> Self {
        Self::segment(loaded, path, options, window_steps(&loaded.scenario, options).0)
    }

    /// A verifier that starts at the snapshot of `start_step` (one segment of a parallel
    /// verification, or the first).
    pub(super) fn segment(
        loaded: &'a LoadedScenario,
        path: &'a Path,
        options: &'a ReplayOptions,
        start_step: u64,
    ) -> Self {
        let s = &loaded.scenario;
        let snapshot_every = snapshot_every(s);
        let total_steps = crate::sim::total_ticks(&s.timing);
        Verifier {
            loaded,
            path,
            options,
            checker: Checker {
                report: ReplayReport {
                    file: path.to_path_buf(),
                    scenario: s.name.clone(),
                    ..Default::default()
                },
                keep_going: options.keep_going,
                arm_period_nanos: s.timing.arm_period_nanos,
            },
            controllers: None,
            seen_header: false,
            pending: Pending::default(),
            verified: BTreeMap::new(),
            last_time_nanos: 0,
            required_seen: [false; 4],
            snapshot_every,
            start_step,
            total_steps,
            alt_precompensator: None,
            alt_platform: None,
            resim: options.resim.then(|| Simulation::new(loaded)),
            next_step: BTreeMap::new(),
            steps_per_tick: (s.timing.coordinator_period_nanos / s.timing.arm_period_nanos).max(1),
            out_of_order: None,
            end_step: 0,
            segment_start: start_step,
            until_step: window_steps(s, options).1,
            window_ended: false,
            segment_until: u64::MAX,
            segment_done: false,
            start_snapshot: None,
        }
    }

    /// This verifier covers one job, up to the snapshot at `step`: the walk breaks there, and
    /// the merge checks that snapshot against this verifier's state (`absorb`).
    pub(super) fn ending_at(mut self, step: u64) -> Self {
        self.segment_until = step;
        self
    }

    /// Notes that the file's run reaches `end` (exclusive).
    fn reaches(&mut self, end: u64) {
        self.end_step = self.end_step.max(end.min(self.total_steps));
    }

    /// Whether the walk was stopped before the file's end (a mismatch without
    /// `--keep-going`, or a gap): then it has not seen the whole file.
    pub(super) fn stopped_early(&self) -> bool {
        self.window_ended
            || self.out_of_order.is_some()
            || (self.checker.report.first_mismatch.is_some() && !self.options.keep_going)
    }

    /// Checks that `controller`'s next record starts at `step`, the one after the last it
    /// verified, and notes where the one after this must start (`step + steps`).
    fn in_order(&mut self, controller: &'static str, topic: &str, step: u64, steps: u64) -> Walk {
        let expected = *self.next_step.entry(controller).or_insert(self.segment_start);
        if step != expected {
            self.out_of_order = Some(format!(
                "{controller}: {topic} holds step {step} where step {expected} comes next (a gap or a reordering)"
            ));
            return Walk::Break(());
        }
        self.next_step.insert(controller, step + steps);
        Walk::Continue(())
    }

    /// The error for a message before the run header.
    pub(super) fn before_header(path: &Path, topic: &str, log_time: u64) -> Error {
        Error::invalid(
            path,
            topic,
            format!(
                "a message at {log_time} ns comes before the run header `{}`, which a recording \
                 writes first: the file's records are reordered",
                names::RUN
            ),
        )
    }

    /// One recorded message, in file order.
    pub(super) fn message(&mut self, topic: &str, log_time: u64, data: &[u8]) -> Result<Walk> {
        if self.segment_done {
            return Ok(Walk::Break(()));
        }
        self.last_time_nanos = log_time;
        // A recording writes its run header first; anything before it means the records were
        // moved, and naming that beats "the run header is missing" at the end.
        if !self.seen_header && topic != names::RUN {
            return Err(Self::before_header(self.path, topic, log_time));
        }
        let m = Raw {
            path: self.path,
            topic,
            log_time,
            data,
        };
        // The plant's samples say how far the run got: sample k follows step k − 1, so a
        // block whose last sample is N shows steps 0..N ran. A coordinator tick says only
        // that its own step ran (an interrupted run may stop inside its period).
        if topic == names::PLANT {
            let span = crate::format::block::BlockSpan::read(data).map_err(|e| {
                Error::invalid(
                    self.path,
                    topic,
                    format!("cannot decode wire::PlantState at log_time {log_time}: {e}"),
                )
            })?;
            if span.steps > 0 {
                self.reaches(span.first_step.saturating_add(u64::from(span.steps) - 1));
            }
        }
        match topic {
            names::RUN => self.run_header(m.decode("wire::RunHeader")?)?,
            names::PLANT if self.resim.is_some() => return self.plant(topic, m.decode("wire::PlantState")?),
            names::SNAPSHOT => return self.snapshot(m.decode("wire::Snapshot")?),
            names::PRECOMPENSATOR_INPUT => {
                let input: wire::PrecompensatorInput = m.decode("wire::PrecompensatorInput")?;
                self.reaches(input.first_step.saturating_add(u64::from(input.steps)));
                self.pending.precompensator = Some(input);
                self.required_seen[0] = true;
            }
            names::PRECOMPENSATOR_OUTPUT => {
                return self.precompensator(topic, m.decode("wire::PrecompensatorOutput")?)
            }
            names::PID_INPUT => {
                let input: wire::PidInput = m.decode("wire::PidInput")?;
                self.reaches(input.first_step.saturating_add(u64::from(input.steps)));
                self.pending.pid = Some(input);
                self.required_seen[1] = true;
            }
            names::PID_OUTPUT => return self.pid(topic, m.decode("wire::PidOutput")?),
            names::NETWORK_INPUT => {
                let input: wire::NetworkInput = m.decode("wire::NetworkInput")?;
                self.progress(input.step);
                self.reaches(input.step.saturating_add(1));
                self.pending.network = Some(input);
                self.required_seen[2] = true;
            }
            names::NETWORK_OUTPUT => return self.network(topic, m.decode("wire::NetworkOutput")?),
            names::PLATFORM_INPUT => {
                let input: wire::PlatformControlInput = m.decode("wire::PlatformControlInput")?;
                self.reaches(input.step.saturating_add(1));
                self.pending.platform = Some(input);
                self.required_seen[3] = true;
            }
            names::PLATFORM_OUTPUT => return self.platform(topic, m.decode("wire::PlatformControlOutput")?),
            _ => {}
        }
        Ok(Walk::Continue(()))
    }

    fn run_header(&mut self, header: wire::RunHeader) -> Result<()> {
        convert::run_header_from_wire(&header).map_err(|m| Error::invalid(self.path, names::RUN, m))?;
        self.seen_header = true;
        Ok(())
    }

    fn progress(&self, step: u64) {
        if self.options.progress && step % (50 * self.snapshot_every) == 0 {
            eprint!("\rverifying: step {step} of {}", self.total_steps);
        }
    }

    /// `--resim`: steps the re-run to each recorded plant sample and compares the states.
    fn plant(&mut self, topic: &str, p: wire::PlantState) -> Result<Walk> {
        // A block past the run's end would have the re-run simulate toward it for ever.
        if p.first_step.saturating_add(u64::from(p.steps)) > self.total_steps + 1 {
            return Err(Error::invalid(
                self.path,
                topic,
                format!(
                    "a plant block at step {} lies past the run's {} steps",
                    p.first_step, self.total_steps
                ),
            ));
        }
        let sim = self.resim.as_mut().expect("plant is verified only with --resim");
        for k in 0..p.steps as usize {
            let index = p.first_step + k as u64;
            while sim.tick() < index {
                sim.step(&mut NoObserver);
            }
            let now = convert::PlantRow::from(&sim.sample());
            let recorded = convert::plant_at(&p, k).map_err(short(self.path, topic))?;
            let mut fields = Vec::with_capacity(18);
            for (name, recorded, ours) in [
                ("q_rad", recorded.q_rad, now.q_rad),
                ("qd_rad_per_s", recorded.qd_rad_per_s, now.qd_rad_per_s),
                ("qdd_rad_per_s2", recorded.qdd_rad_per_s2, now.qdd_rad_per_s2),
                (
                    "applied_torque_nm",
                    recorded.applied_torque_nm,
                    now.applied_torque_nm,
                ),
                ("tool_m", recorded.tool_world_m, now.tool_world_m),
            ] {
                fields.extend((0..JOINTS).map(|j| (Field::Joint(name, j), recorded[j], ours[j])));
            }
            let (a, b) = (recorded.platform, now.platform);
            fields.push((Field::Plain("x_o_m"), a.x_o_m, b.x_o_m));
            fields.push((Field::Plain("y_o_m"), a.y_o_m, b.y_o_m));
            fields.push((Field::Plain("heading_rad"), a.heading_rad, b.heading_rad));
            if self
                .checker
                .check("resimulation", topic, index, &fields)
                .is_break()
            {
                return Ok(Walk::Break(()));
            }
            *self.verified.entry("resimulation").or_default() += 1;
        }
        Ok(Walk::Continue(()))
    }

    /// Replay starts at the snapshot `start_step`; everything before it is skipped (no
    /// controller exists yet to check it). Each later snapshot ends a segment
    /// ([`Verifier::segment_end`]).
    fn snapshot(&mut self, snap: wire::Snapshot) -> Result<Walk> {
        if self.controllers.is_some() {
            if snap.step >= self.segment_until && self.segment_until < self.until_step {
                // A worker's job ends here; the merge checks this snapshot (`absorb`).
                self.segment_done = true;
                return Ok(Walk::Break(()));
            }
            if snap.step > self.segment_start {
                return self.segment_end(&snap);
            }
            return Ok(Walk::Continue(()));
        }
        if snap.step != self.start_step {
            return Ok(Walk::Continue(()));
        }
        let (loaded, options) = (self.loaded, self.options);
        self.controllers = Some(controllers_at(loaded, &snap, self.path)?);
        self.start_snapshot = Some(snap.clone());
        self.checker.report.started_at_step = snap.step;
        let comparison = |rules: &crate::scenario::RuleBase| Comparison {
            rules: rules.origin.display().to_string(),
            ..Default::default()
        };
        if let Some(rules) = &options.compare_precompensator {
            let mut other = loaded.clone();
            other.precompensator_rules = rules.clone();
            let c = controllers_at(&other, &snap, self.path)?;
            let recorded_rules = loaded.precompensator_rules.engine.rule_count();
            self.alt_precompensator = Some(Alternative::new(
                c.precompensators,
                comparison(rules),
                rules,
                recorded_rules,
            ));
        }
        if let Some(rules) = &options.compare_platform {
            let s = &loaded.scenario;
            let ctl = PlatformController::new(
                rules.engine.clone(),
                s.platform_controller.clone(),
                s.platform.clone(),
            );
            let recorded_rules = loaded.platform_rules.engine.rule_count();
            self.alt_platform = Some(Alternative::new(ctl, comparison(rules), rules, recorded_rules));
        }
        Ok(Walk::Continue(()))
    }

    /// The end of a segment (ARCHITECTURE.md, "Parallel verification"): every controller's
    /// records reach the snapshot's step, and the state the recomputation arrived at equals
    /// the recorded snapshot bit for bit. Then the next segment starts from the recorded
    /// snapshot, exactly as a worker verifying that segment alone starts from it, so the
    /// report is the same for any number of threads.
    fn segment_end(&mut self, snap: &wire::Snapshot) -> Result<Walk> {
        let step = snap.step;
        if let Some((controller, next)) = self.next_step.iter().find(|(_, &next)| next != step) {
            self.out_of_order = Some(format!(
                "{controller}: its records stop at step {next}, where the snapshot at step {step} begins the next segment (a gap or a reordering)"
            ));
            return Ok(Walk::Break(()));
        }
        let recorded = convert::snapshot_from_wire(snap).map_err(|_| {
            Error::invalid(
                self.path,
                names::SNAPSHOT,
                format!("malformed snapshot at step {step}"),
            )
        })?;
        let c = self
            .controllers
            .as_mut()
            .expect("a segment ends only once started");
        let unset = |e: Option<f64>| e.unwrap_or(f64::NAN);
        // Only the state of a controller the segment stepped: one whose records are missing
        // is reported as such (coverage, required channels), not as a state that differs.
        let stepped = |controller: &str| self.next_step.contains_key(controller);
        let mut fields = Vec::with_capacity(7);
        for j in 0..JOINTS {
            if stepped("pid") {
                fields.push((
                    Field::Joint("pid_integral_rad_s", j),
                    recorded.pid_integral_rad_s[j],
                    c.pids[j].state.integral_rad_s,
                ));
            }
            if stepped("precompensator") {
                fields.push((
                    Field::Joint("precompensator_previous_error_rad", j),
                    unset(recorded.precompensator_previous_error_rad[j]),
                    unset(c.precompensators[j].state.previous_error_rad),
                ));
            }
        }
        if stepped("network") {
            fields.push((
                Field::Plain("network_learning_rate"),
                recorded.network_learning_rate,
                c.network.state.learning_rate,
            ));
        }
        c.restore(&recorded);
        self.next_step.clear();
        self.pending = Pending::default();
        self.segment_start = step;
        if self
            .checker
            .check("snapshot", names::SNAPSHOT, step, &fields)
            .is_break()
        {
            return Ok(Walk::Break(()));
        }
        self.checker.report.snapshots_checked += 1;
        if step >= self.until_step {
            self.window_ended = true;
            return Ok(Walk::Break(()));
        }
        Ok(Walk::Continue(()))
    }

    /// Adds the findings of the segment that follows this one (verified on its own, from its
    /// own snapshot) as if this verifier had gone on into it: counts add up, the first
    /// mismatch stays the earliest, each field's range widens.
    pub(super) fn absorb(&mut self, later: Verifier<'a>) -> Result<()> {
        // A verifier that never found its start snapshot checked nothing, and a one-thread
        // walk would not have started at a later one.
        if self.controllers.is_none() || self.stopped_early() {
            return Ok(());
        }
        // The snapshot between the two: checked against this one's state, where a one-thread
        // walk checks it.
        if let Some(snap) = &later.start_snapshot {
            if self.segment_end(snap)?.is_break() {
                return Ok(());
            }
        }
        self.controllers = later.controllers;
        self.next_step = later.next_step;
        self.pending = later.pending;
        let (report, next) = (&mut self.checker.report, later.checker.report);
        report.mismatch_count += next.mismatch_count;
        report.snapshots_checked += next.snapshots_checked;
        for (key, f) in next.mismatches_by_field {
            let e = report.mismatches_by_field.entry(key).or_insert(FieldSummary {
                count: 0,
                max_abs_difference: 0.0,
                first_step: f.first_step,
                last_step: f.last_step,
            });
            e.count += f.count;
            e.max_abs_difference = e.max_abs_difference.at_least(f.max_abs_difference);
            e.last_step = f.last_step;
        }
        if report.first_mismatch.is_none() {
            report.first_mismatch = next.first_mismatch;
        }
        for (controller, n) in later.verified {
            *self.verified.entry(controller).or_default() += n;
        }
        for (seen, later) in self.required_seen.iter_mut().zip(later.required_seen) {
            *seen |= later;
        }
        self.end_step = self.end_step.max(later.end_step);
        self.last_time_nanos = later.last_time_nanos;
        self.out_of_order = self.out_of_order.take().or(later.out_of_order);
        self.segment_start = later.segment_start;
        self.window_ended = later.window_ended;
        self.segment_until = later.segment_until;
        self.segment_done = later.segment_done;
        Ok(())
    }

    /// Whether this verifier found its start snapshot.
    pub(super) fn started(&self) -> bool {
        self.controllers.is_some()
    }

    /// Steps every joint of every step of a block and checks the fields `step` returns
    /// (recorded, recomputed); counts each step verified under `controller`.
    fn joint_block<const N: usize>(
        &mut self,
        controller: &'static str,
        topic: &str,
        (first_step, steps): (u64, u32),
        mut step: impl FnMut(&mut Controllers, &mut Option<AltPrecompensator>, usize, usize) -> StepFields<N>,
    ) -> Result<Walk> {
        if self.controllers.is_none() {
            return Ok(Walk::Continue(()));
        }
        if self
            .in_order(controller, topic, first_step, u64::from(steps))
            .is_break()
        {
            return Ok(Walk::Break(()));
        }
        let c = self.controllers.as_mut().expect("checked above");
        for k in 0..steps as usize {
            for j in 0..JOINTS {
                let fields = step(c, &mut self.alt_precompensator, k, j).map_err(short(self.path, topic))?;
                if self
                    .checker
                    .check(controller, topic, first_step + k as u64, &fields)
                    .is_break()
                {
                    return Ok(Walk::Break(()));
                }
            }
            *self.verified.entry(controller).or_default() += 1;
        }
        Ok(Walk::Continue(()))
    }

    fn precompensator(&mut self, topic: &str, out: wire::PrecompensatorOutput) -> Result<Walk> {
        let Some(input) = self.pending.precompensator.take() else {
            return Ok(Walk::Continue(()));
        };
        let block = (input.first_step, input.steps);
        if (out.first_step, out.steps) != block {
            return Ok(self.unpaired("precompensator", topic, out.first_step, block.0));
        }
        self.joint_block("precompensator", topic, block, |c, alt, k, j| {
            let i = convert::precompensator_input_at(&input, k, j)?;
            let recorded = &mut c.precompensators[j];
            let r = recorded.step(&i);
            if let Some(alt) = alt.as_mut() {
                let a = alt.controller[j].step(&i);
                let diffs = [
                    ("correction_rad", a.correction_rad - r.correction_rad),
                    ("corrected_rad", a.corrected_rad - r.corrected_rad),
                ];
                alt.add_step(&diffs, |other, new, old| {
                    other[j].firing(a.error_rad, a.delta_error_rad, new);
                    recorded.firing(r.error_rad, r.delta_error_rad, old);
                });
            }
            let o = convert::precompensator_output_at(&out, k, j)?;
            Ok([
                (Field::Joint("error_rad", j), o.error_rad, r.error_rad),
                (
                    Field::Joint("delta_error_rad", j),
                    o.delta_error_rad,
                    r.delta_error_rad,
                ),
                (
                    Field::Joint("correction_rad", j),
                    o.correction_rad,
                    r.correction_rad,
                ),
                (Field::Joint("corrected_rad", j), o.corrected_rad, r.corrected_rad),
            ])
        })
    }

    fn pid(&mut self, topic: &str, out: wire::PidOutput) -> Result<Walk> {
        let Some(input) = self.pending.pid.take() else {
            return Ok(Walk::Continue(()));
        };
        let block = (input.first_step, input.steps);
        if (out.first_step, out.steps) != block {
            return Ok(self.unpaired("pid", topic, out.first_step, block.0));
        }
        self.joint_block("pid", topic, block, |c, _, k, j| {
            let r = c.pids[j].step(&convert::pid_input_at(&input, k, j)?);
            let o = convert::pid_output_at(&out, k, j)?;
            Ok([
                (Field::Joint("torque_nm", j), o.torque_nm, r.torque_nm),
                (
                    Field::Joint("unsaturated_torque_nm", j),
                    o.unsaturated_torque_nm,
                    r.unsaturated_torque_nm,
                ),
                (
                    Field::Joint("saturated", j),
                    o.saturated as u8 as f64,
                    r.saturated as u8 as f64,
                ),
            ])
        })
    }

    fn network(&mut self, topic: &str, out: wire::NetworkOutput) -> Result<Walk> {
        let input = self.pending.network.take();
        let (Some(_), Some(input)) = (self.controllers.as_ref(), input) else {
            return Ok(Walk::Continue(()));
        };
        if self
            .tick_in_order("network", topic, out.step, input.step)
            .is_break()
        {
            return Ok(Walk::Break(()));
        }
        let c = self.controllers.as_mut().expect("checked above");
        let malformed = || Error::invalid(self.path, topic, format!("malformed network step {}", input.step));
        let i = convert::network_input_from_wire(&input).map_err(|_| malformed())?;
        let o = convert::network_output_from_wire(&out).map_err(|_| malformed())?;
        let r = c.network.step(&i);
        let mut fields = Vec::with_capacity(13);
        for (e, name) in ["w11", "w22", "w33", "b1", "b2"].into_iter().enumerate() {
            fields.push((Field::Element("weights", name), o.weights[e], r.weights[e]));
        }
        for (e, name) in ["1", "2", "3"].into_iter().enumerate() {
            fields.push((
                Field::Element("arm_q_rad", name),
                o.reference.arm_q_rad[e],
                r.reference.arm_q_rad[e],
            ));
        }
        let (a, b) = (o.reference, r.reference);
        fields.extend([
            (
                Field::Plain("arm_heading_world_rad"),
                a.arm_heading_world_rad,
                b.arm_heading_world_rad,
            ),
            (Field::Plain("b_x_m"), a.b_x_m, b.b_x_m),
            (Field::Plain("b_y_m"), a.b_y_m, b.b_y_m),
            (Field::Plain("final_error_m"), o.final_error_m, r.final_error_m),
            (
                Field::Plain("iterations"),
                o.iterations as f64,
                r.iterations as f64,
            ),
        ]);
        if self
            .checker
            .check("network", topic, input.step, &fields)
            .is_break()
        {
            return Ok(Walk::Break(()));
        }
        *self.verified.entry("network").or_default() += 1;
        Ok(Walk::Continue(()))
    }

    fn platform(&mut self, topic: &str, out: wire::PlatformControlOutput) -> Result<Walk> {
        let input = self.pending.platform.take();
        let (Some(_), Some(input)) = (self.controllers.as_ref(), input) else {
            return Ok(Walk::Continue(()));
        };
        if self
            .tick_in_order("platform", topic, out.step, input.step)
            .is_break()
        {
            return Ok(Walk::Break(()));
        }
        let c = self.controllers.as_ref().expect("checked above");
        let i = convert::platform_input_from_wire(&input);
        let r = c.platform.step(&i);
        if let Some(alt) = self.alt_platform.as_mut() {
            let a = alt.controller.step(&i);
            let diffs = [
                ("steering_deg", a.steering_deg - r.steering_deg),
                ("yaw_rate_rad_per_s", a.yaw_rate_rad_per_s - r.yaw_rate_rad_per_s),
                (
                    "wheel_right_rad_per_s",
                    a.wheels.right_rad_per_s - r.wheels.right_rad_per_s,
                ),
                (
                    "wheel_left_rad_per_s",
                    a.wheels.left_rad_per_s - r.wheels.left_rad_per_s,
                ),
            ];
            alt.add_step(&diffs, |other, new, old| {
                other.firing(&a, new);
                c.platform.firing(&r, old);
            });
        }
        let o = convert::platform_output_from_wire(&out);
        let fields = [
            (Field::Plain("rho_m"), o.rho_m, r.rho_m),
            (Field::Plain("bearing_deg"), o.bearing_deg, r.bearing_deg),
            (Field::Plain("steering_deg"), o.steering_deg, r.steering_deg),
            (Field::Plain("speed_mps"), o.speed_mps, r.speed_mps),
            (
                Field::Plain("yaw_rate_rad_per_s"),
                o.yaw_rate_rad_per_s,
                r.yaw_rate_rad_per_s,
            ),
            (
                Field::Plain("wheel_right_rad_per_s"),
                o.wheels.right_rad_per_s,
                r.wheels.right_rad_per_s,
            ),
            (
                Field::Plain("wheel_left_rad_per_s"),
                o.wheels.left_rad_per_s,
                r.wheels.left_rad_per_s,
            ),
        ];
        if self
            .checker
            .check("platform", topic, input.step, &fields)
            .is_break()
        {
            return Ok(Walk::Break(()));
        }
        *self.verified.entry("platform").or_default() += 1;
        Ok(Walk::Continue(()))
    }

    /// A coordinator-rate output that is its pending input's and follows the previous tick;
    /// breaks the walk at a gap or reordering.
    fn tick_in_order(
        &mut self,
        controller: &'static str,
        topic: &str,
        output_step: u64,
        input_step: u64,
    ) -> Walk {
        if output_step != input_step {
            return self.unpaired(controller, topic, output_step, input_step);
        }
        self.in_order(controller, topic, input_step, self.steps_per_tick)
    }

    /// An output whose step is not its pending input's: the file lost or reordered records.
    fn unpaired(&mut self, controller: &'static str, topic: &str, output_step: u64, input_step: u64) -> Walk {
        self.out_of_order = Some(format!(
            "{controller}: {topic} holds step {output_step}, its input step {input_step} (a gap or a reordering)"
        ));
        Walk::Break(())
    }

    /// Closes the replay: damage, comparisons, the closed-loop re-run, and the checks that
    /// need the whole file (header, snapshot, required channels).
    pub(super) fn finish(
        mut self,
        damage: Option<Damage>,
        ends_with_magic: bool,
        summary: Option<std::result::Result<Vec<String>, String>>,
    ) -> Result<ReplayReport> {
        if self.options.progress {
            eprint!("\r\x1b[2K");
        }
        let epoch_nanos = self.loaded.scenario.timing.epoch_nanos;
        // Whole, cut at the tail (the crash case) or damaged before the end, as every reader
        // judges a file; the controller checks below add to the problems.
        let integrity = crate::read::integrity::assess(damage.as_ref(), ends_with_magic, summary);
        let tail_cut = matches!(integrity, Integrity::CutShort(_));
        let mut problems = match integrity {
            Integrity::Damaged(problems) => problems,
            Integrity::Whole | Integrity::CutShort(_) => Vec::new(),
        };
        let damage_text = damage.as_ref().map(|d| format!("cannot be read: {d}"));
        if let Some(gap) = self.out_of_order.take() {
            problems.push(gap);
        }
        let report = &mut self.checker.report;
        if let Some(damage) = damage.filter(|_| report.truncated.is_none()) {
            report.truncated = Some(format!(
                "after {:.3} s of recorded time ({damage}); everything before it was verified",
                self.last_time_nanos.saturating_sub(epoch_nanos) as f64 * 1e-9
            ));
        }
        if let Some(a) = self.alt_precompensator.take() {
            report.comparisons.insert("precompensator".into(), a.finish());
        }
        if let Some(a) = self.alt_platform.take() {
            report.comparisons.insert("platform".into(), a.finish());
        }
        if self.options.resim {
            report.resimulated = super::resimulate(self.loaded, self.options);
        }
        if report.truncated.is_none() && !ends_with_magic {
            report.truncated =
                Some("the file ends inside its summary section (no footer); every message was read".into());
        }
        // A walk that stopped before the run header or the start snapshot: the damage is the
        // cause, not a missing channel.
        if let Some(d) = &damage_text {
            if !self.seen_header || self.controllers.is_none() {
                return Err(Error::invalid(self.path, "file", d.clone()));
            }
        }
        self.check_complete()?;
        let (verified_to, total) = self.coverage(tail_cut, &mut problems);
        let start = self.start_step;
        let mut report = self.checker.report;
        report.verdict = if report.first_mismatch.is_some() && problems.is_empty() {
            Verdict::Diverged
        } else if !problems.is_empty() {
            Verdict::Damaged
        } else if tail_cut {
            Verdict::CutShort
        } else if start > 0 || self.window_ended {
            Verdict::WindowVerified
        } else {
            Verdict::Verified
        };
        report.problems = problems;
        report.verified_to_step = verified_to.min(total);
        report.total_steps = self.total_steps;
        report.verified_steps = self
            .verified
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        Ok(report)
    }

    /// Every controller the mode runs must have been checked for every step of the run from
    /// the start step to where the file's run ends (the scenario's end, or the step an
    /// interrupted run stopped at); how far all of them got is what a cut file verified.
    /// Returns that step and the run's last, and adds a problem per controller that stopped
    /// early in a file that is not cut short.
    fn coverage(&self, tail_cut: bool, problems: &mut Vec<String>) -> (u64, u64) {
        let mode = self.loaded.scenario.coordination.mode;
        let (start, per_tick) = (self.start_step, self.steps_per_tick);
        let total = self.end_step.max(start);
        let ticks = |from: u64| total.div_ceil(per_tick).saturating_sub(from.div_ceil(per_tick));
        let mut verified_to = total;
        for (controller, needed, per_check) in [
            ("precompensator", mode.has_arm_control(), 1),
            ("pid", mode.has_arm_control(), 1),
            ("network", mode.has_network(), per_tick),
            ("platform", mode.has_platform_control(), per_tick),
        ] {
            if !needed {
                continue;
            }
            let done = self.verified.get(controller).copied().unwrap_or(0);
            let expected = if per_check == 1 {
                total - start
            } else {
                ticks(start)
            };
            verified_to = verified_to.min(start + done * per_check);
            // A walk stopped at the first mismatch is not incomplete, it is diverged.
            let stopped_at_mismatch =
                self.checker.report.first_mismatch.is_some() && !self.options.keep_going;
            if done < expected && !tail_cut && !stopped_at_mismatch {
                problems.push(format!(
                    "{controller}: {done} of its {expected} steps were verified (its records stop at step {})",
                    start + done * per_check
                ));
            }
        }
        (verified_to, total)
    }

    fn check_complete(&self) -> Result<()> {
        if !self.seen_header {
            return Err(Error::invalid(
                self.path,
                names::RUN,
                "the run header channel is missing",
            ));
        }
        if self.controllers.is_none() {
            return Err(Error::invalid(
                self.path,
                names::SNAPSHOT,
                format!("no state snapshot at step {} to start from", self.start_step),
            ));
        }
        let mode = self.loaded.scenario.coordination.mode;
        let needed = [
            mode.has_arm_control(),
            mode.has_arm_control(),
            mode.has_network(),
            mode.has_platform_control(),
        ];
        // A file cut short may legitimately lack later channels; a complete one may not.
        let report = &self.checker.report;
        if report.truncated.is_none() && report.first_mismatch.is_none() {
            for ((channel, needed), seen) in REQUIRED.iter().zip(needed).zip(self.required_seen) {
                if needed && !seen {
                    return Err(Error::invalid(self.path, *channel, "required channel is missing"));
                }
            }
        }
        Ok(())
    }
}
