//! Verifying a recording: every controller is rebuilt from the scenario and rule bases stored
//! in the file, started from the file's first state snapshot, fed the recorded inputs in
//! log_time order, and each recomputed output is compared with the recorded one bit for bit.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use prost::Message;
use serde::Serialize;

use crate::control::network::CoordinatedReference;
use crate::control::{
    NetworkInput, PidInput, PlatformControlInput, PlatformController, Precompensator, PrecompensatorInput,
};
use crate::error::{Error, Result};
use crate::record::{names, FORMAT_VERSION};
use crate::scenario::{LoadedScenario, RuleBase};
use crate::sim::Controllers;
use crate::wire;

#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Go on after the first mismatch and summarise all of them per field.
    pub keep_going: bool,
    /// Start verifying at the latest state snapshot at or before this arm step.
    pub from_step: u64,
    /// Show progress on stderr (the binary sets this when stderr is a terminal).
    pub progress: bool,
    /// Also re-run plant and controllers closed loop from the initial state and check that
    /// every recorded plant state is reproduced bit for bit.
    pub resim: bool,
    /// Replay the recorded inputs through these rule bases too (open loop) and report how
    /// their outputs differ from the recorded ones.
    pub compare_precompensator: Option<RuleBase>,
    pub compare_platform: Option<RuleBase>,
}

/// How another rule base's outputs differ from the recorded ones on the recorded inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Comparison {
    pub rules: String,
    pub steps: u64,
    /// Per output field: RMS and max |difference|.
    pub fields: BTreeMap<String, DifferenceStats>,
    /// Steps at which the set of rules that fire differs between the two rule bases.
    pub steps_with_different_fired_rules: u64,
    /// The other rule base's rules weighted by how much they fire while its output differs:
    /// Σ firing · |difference|, largest first (at most ten).
    pub top_rules: Vec<(String, f64)>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct DifferenceStats {
    pub rms: f64,
    pub max_abs: f64,
    #[serde(skip)]
    sum_sq: f64,
    #[serde(skip)]
    count: u64,
}

impl DifferenceStats {
    fn add(&mut self, d: f64) {
        self.sum_sq += d * d;
        self.count += 1;
        self.max_abs = self.max_abs.max(d.abs());
        self.rms = (self.sum_sq / self.count as f64).sqrt();
    }
}

impl Comparison {
    pub fn differs(&self) -> bool {
        self.fields.values().any(|f| f.max_abs > 0.0) || self.steps_with_different_fired_rules > 0
    }
}

/// A controller on another rule base, run beside the recorded one, with its scratch buffers
/// for firing strengths and the per-rule weights of `Comparison::top_rules`.
struct Alternative<C> {
    controller: C,
    comparison: Comparison,
    new_firing: Vec<f64>,
    old_firing: Vec<f64>,
    weight: Vec<f64>,
}

impl<C> Alternative<C> {
    fn new(controller: C, comparison: Comparison, rules: usize, recorded_rules: usize) -> Self {
        Alternative {
            controller,
            comparison,
            new_firing: vec![0.0; rules],
            old_firing: vec![0.0; recorded_rules],
            weight: vec![0.0; rules],
        }
    }
}

/// Rule labels as the file names them, for the report.
fn rule_labels(rules: &RuleBase) -> Vec<String> {
    rules
        .block
        .rule_blocks
        .iter()
        .flat_map(|b| b.rules.iter().map(|r| format!("RULE {}", r.label)))
        .collect()
}

fn fired_set_differs(a: &[f64], b: &[f64]) -> bool {
    a.len() != b.len() || a.iter().zip(b).any(|(x, y)| (*x > 0.0) != (*y > 0.0))
}

/// One recorded output that the recomputation does not reproduce.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Mismatch {
    pub controller: String,
    pub channel: String,
    pub step: u64,
    pub time_s: f64,
    pub field: String,
    pub recorded: f64,
    pub recomputed: f64,
    /// Distance in units in the last place (0 only for identical bits).
    pub ulps: u64,
}

/// All mismatches of one field (`--keep-going`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FieldSummary {
    pub count: u64,
    pub max_abs_difference: f64,
    pub first_step: u64,
    pub last_step: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ReplayReport {
    pub file: PathBuf,
    pub scenario: String,
    /// Steps verified per controller (joint steps count once per joint).
    pub verified_steps: BTreeMap<String, u64>,
    pub first_mismatch: Option<Mismatch>,
    pub mismatch_count: u64,
    pub mismatches_by_field: BTreeMap<String, FieldSummary>,
    /// Where a damaged file ends, when it does not end properly.
    pub truncated: Option<String>,
    /// The snapshot verification started from.
    pub started_at_step: u64,
    /// `--rules-arm` / `--rules-platform`: how the other rule bases differ.
    pub comparisons: BTreeMap<String, Comparison>,
    /// `--resim` with `--rules-*`: the recorded run's tracking and the new run's, closed loop.
    pub resimulated: Option<ResimComparison>,
}

/// Tracking metrics of a run after its settle time.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct TrackingMetrics {
    pub ee_error_rms_m: f64,
    pub ee_error_max_m: f64,
    pub ee_error_rms_axis_m: [f64; 3],
    pub ee_error_max_axis_m: [f64; 3],
    pub control_effort_nm2s: [f64; 3],
}

impl From<&crate::sim::RunSummary> for TrackingMetrics {
    fn from(r: &crate::sim::RunSummary) -> Self {
        TrackingMetrics {
            ee_error_rms_m: r.after_settle.rms_m(),
            ee_error_max_m: r.after_settle.max_m,
            ee_error_rms_axis_m: r.after_settle.rms_axis_m(),
            ee_error_max_axis_m: r.after_settle.max_axis_m,
            control_effort_nm2s: r.control_effort_nm2s,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ResimComparison {
    pub settle_s: f64,
    pub recorded: TrackingMetrics,
    pub new: TrackingMetrics,
}

impl ReplayReport {
    pub fn diverged(&self) -> bool {
        self.mismatch_count > 0
    }

    pub fn text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(s, "{}: scenario {}", self.file.display(), self.scenario);
        if self.started_at_step > 0 {
            let _ = writeln!(
                s,
                "  started from the state snapshot at step {}",
                self.started_at_step
            );
        }
        for (controller, steps) in &self.verified_steps {
            let _ = writeln!(s, "  {controller:<16} {steps:>8} steps verified");
        }
        if let Some(t) = &self.truncated {
            let _ = writeln!(s, "  file cut short: {t}");
        }
        for (controller, c) in &self.comparisons {
            let _ = writeln!(
                s,
                "{controller} through {} ({} steps, open loop):",
                c.rules, c.steps
            );
            for (field, d) in &c.fields {
                let _ = writeln!(
                    s,
                    "  {field:<24} RMS difference {:.6e}, max {:.6e}",
                    d.rms, d.max_abs
                );
            }
            let _ = writeln!(
                s,
                "  steps whose fired rules differ: {}",
                c.steps_with_different_fired_rules
            );
            if !c.top_rules.is_empty() {
                let top: Vec<String> = c
                    .top_rules
                    .iter()
                    .take(5)
                    .map(|(r, w)| format!("{r} ({w:.3e})"))
                    .collect();
                let _ = writeln!(s, "  rules contributing most: {}", top.join(", "));
            }
        }
        if let Some(r) = &self.resimulated {
            let _ = writeln!(
                s,
                "closed-loop re-simulation, after {:.1} s:   recorded run     new rule bases",
                r.settle_s
            );
            let row = |s: &mut String, label: &str, a: f64, b: f64| {
                let _ = writeln!(s, "  {label:<30} {:>14.6e} {:>16.6e}", a, b);
            };
            row(
                &mut s,
                "tool error RMS [m]",
                r.recorded.ee_error_rms_m,
                r.new.ee_error_rms_m,
            );
            row(
                &mut s,
                "tool error max [m]",
                r.recorded.ee_error_max_m,
                r.new.ee_error_max_m,
            );
            for (i, axis) in ["x", "y", "z"].iter().enumerate() {
                row(
                    &mut s,
                    &format!("  {axis} RMS / max [m]"),
                    r.recorded.ee_error_rms_axis_m[i],
                    r.new.ee_error_rms_axis_m[i],
                );
                row(
                    &mut s,
                    "",
                    r.recorded.ee_error_max_axis_m[i],
                    r.new.ee_error_max_axis_m[i],
                );
            }
            for i in 0..3 {
                row(
                    &mut s,
                    &format!("control effort joint {} [N²m²s]", i + 1),
                    r.recorded.control_effort_nm2s[i],
                    r.new.control_effort_nm2s[i],
                );
            }
        }
        match &self.first_mismatch {
            None => {
                let _ = writeln!(s, "all recomputed outputs equal the recorded ones bit for bit");
            }
            Some(m) => {
                let _ = writeln!(
                    s,
                    "divergence: {} on {}, step {} (t = {:.3} s), {}: recorded {:e}, recomputed {:e} ({} ULPs)",
                    m.controller, m.channel, m.step, m.time_s, m.field, m.recorded, m.recomputed, m.ulps
                );
                if self.mismatches_by_field.len() > 1 || self.mismatch_count > 1 {
                    for (field, f) in &self.mismatches_by_field {
                        let _ = writeln!(
                            s,
                            "  {field}: {} mismatches, max |difference| {:e}, steps {}..{}",
                            f.count, f.max_abs_difference, f.first_step, f.last_step
                        );
                    }
                }
            }
        }
        s
    }
}

/// ULP distance between two doubles (ordered by bit pattern across the sign).
pub fn ulps(a: f64, b: f64) -> u64 {
    let key = |x: f64| {
        let bits = x.to_bits() as i64;
        if bits < 0 {
            i64::MIN - bits
        } else {
            bits
        }
    };
    key(a).abs_diff(key(b))
}

struct Checker<'a> {
    report: &'a mut ReplayReport,
    keep_going: bool,
    arm_period_nanos: u64,
}

impl Checker<'_> {
    /// Compares one value; returns false when replay should stop.
    fn check(
        &mut self,
        controller: &str,
        channel: &str,
        step: u64,
        field: &dyn Fn() -> String,
        recorded: f64,
        recomputed: f64,
    ) -> bool {
        // `field` is formatted only on a mismatch: the common case allocates nothing.
        if recorded.to_bits() == recomputed.to_bits() {
            return true;
        }
        let field = field();
        let field = field.as_str();
        let m = Mismatch {
            controller: controller.into(),
            channel: channel.into(),
            step,
            time_s: (step * self.arm_period_nanos) as f64 * 1e-9,
            field: field.into(),
            recorded,
            recomputed,
            ulps: ulps(recorded, recomputed),
        };
        self.report.mismatch_count += 1;
        let key = format!("{channel} {}", field.split('[').next().unwrap_or(field));
        let e = self
            .report
            .mismatches_by_field
            .entry(key)
            .or_insert(FieldSummary {
                count: 0,
                max_abs_difference: 0.0,
                first_step: step,
                last_step: step,
            });
        e.count += 1;
        e.max_abs_difference = e.max_abs_difference.max((recorded - recomputed).abs());
        e.last_step = step;
        if self.report.first_mismatch.is_none() {
            self.report.first_mismatch = Some(m);
        }
        self.keep_going
    }
}

fn invalid(path: &Path, what: &str, message: impl Into<String>) -> Error {
    Error::invalid(path, what, message)
}

/// Reads the scenario and rule bases a recording carries (its metadata records, written
/// before any message).
pub fn load_embedded(mut source: impl Read, path: &Path) -> Result<LoadedScenario> {
    let mut metadata: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    records(
        &mut source,
        path,
        &mut |record| {
            Ok(match record {
                mcap::records::Record::Metadata(m) => {
                    metadata.insert(m.name, m.metadata);
                    true
                }
                // The writer puts its three metadata records right after the first chunk (the
                // schemas and channels); the messages come after them.
                mcap::records::Record::Chunk { .. } => metadata.len() < 3,
                _ => true,
            })
        },
        false,
    )?;
    let get = |record: &str, key: &str| -> Result<String> {
        metadata
            .get(record)
            .and_then(|m| m.get(key))
            .cloned()
            .ok_or_else(|| {
                invalid(
                    path,
                    record,
                    format!("metadata record `{record}` with key `{key}` is missing"),
                )
            })
    };
    let format: u32 = get(names::META_BUILD, "format_version")?
        .parse()
        .map_err(|_| invalid(path, names::META_BUILD, "format_version is not a number"))?;
    if format > FORMAT_VERSION {
        return Err(invalid(
            path,
            names::META_BUILD,
            format!("format version {format} is newer than this program's {FORMAT_VERSION}"),
        ));
    }
    let toml = get(names::META_SCENARIO, "toml")?;
    let scenario_origin = PathBuf::from(format!("{}:{}", path.display(), names::ATTACH_SCENARIO));
    let scenario = crate::scenario::parse_scenario(&toml, &scenario_origin)?;
    // The file's own rule bases, never the paths its scenario names.
    let precompensator = RuleBase::parse(
        get(names::META_RULES, "precompensator")?,
        PathBuf::from(format!("{}:{}", path.display(), names::ATTACH_PRECOMPENSATOR)),
    )?;
    let platform = RuleBase::parse(
        get(names::META_RULES, "platform")?,
        PathBuf::from(format!("{}:{}", path.display(), names::ATTACH_PLATFORM)),
    )?;
    LoadedScenario::from_parts(scenario, scenario_origin, precompensator, platform)
}

/// The controllers as the recording's snapshot left them.
fn controllers_at(loaded: &LoadedScenario, snapshot: &wire::Snapshot, path: &Path) -> Result<Controllers> {
    let snap = crate::record::model_snapshot(snapshot).ok_or_else(|| {
        invalid(
            path,
            names::SNAPSHOT,
            format!("malformed snapshot at step {}", snapshot.step),
        )
    })?;
    let mut c = Controllers::new(loaded);
    c.restore(&snap);
    Ok(c)
}

/// Verifies a recording file, streaming it chunk by chunk (memory does not grow with the
/// file). Bad files are errors (exit 2); divergences are in the report.
pub fn verify_file(path: &Path, options: &ReplayOptions) -> Result<ReplayReport> {
    let open = || {
        std::fs::File::open(path)
            .map(|f| std::io::BufReader::with_capacity(1 << 20, f))
            .map_err(|e| Error::io(path, e))
    };
    let ends_with_magic = (|| -> std::io::Result<bool> {
        use std::io::{Seek, SeekFrom};
        let mut f = std::fs::File::open(path)?;
        if f.metadata()?.len() < 16 {
            return Ok(false);
        }
        f.seek(SeekFrom::End(-8))?;
        let mut tail = [0u8; 8];
        f.read_exact(&mut tail)?;
        Ok(tail == *mcap::MAGIC)
    })()
    .unwrap_or(false);
    verify(&mut || open(), path, options, ends_with_magic)
}

/// [`verify_file`] for a recording in memory.
pub fn verify_bytes(bytes: &[u8], path: &Path, options: &ReplayOptions) -> Result<ReplayReport> {
    verify(
        &mut || Ok(std::io::Cursor::new(bytes)),
        path,
        options,
        bytes.len() >= 16 && bytes.ends_with(mcap::MAGIC),
    )
}

/// Reads the file twice: once for its scenario and rule bases, once to verify.
fn verify<R: Read>(
    open: &mut dyn FnMut() -> Result<R>,
    path: &Path,
    options: &ReplayOptions,
    ends_with_magic: bool,
) -> Result<ReplayReport> {
    let loaded = load_embedded(open()?, path)?;
    let s = &loaded.scenario;
    let mut report = ReplayReport {
        file: path.to_path_buf(),
        scenario: s.name.clone(),
        ..Default::default()
    };
    let mut checker = Checker {
        report: &mut report,
        keep_going: options.keep_going,
        arm_period_nanos: s.timing.arm_period_nanos,
    };
    let mut controllers: Option<Controllers> = None;
    let mut seen_header = false;
    let mut pending_precomp: Option<wire::PrecompensatorInput> = None;
    let mut pending_pid: Option<wire::PidInput> = None;
    let mut pending_network: Option<wire::NetworkInput> = None;
    let mut pending_platform: Option<wire::PlatformControlInput> = None;
    let mut verified: BTreeMap<&'static str, u64> = BTreeMap::new();
    let mut last_time_nanos = 0u64;
    let mut required_seen = [false; 4];

    // Snapshots are written every `snapshot_period_nanos`; the latest at or before
    // --from-step is the one to start from.
    let snapshot_every = (s.recording.snapshot_period_nanos / s.timing.arm_period_nanos).max(1);
    let start_step = options.from_step / snapshot_every * snapshot_every;
    let total_steps = crate::sim::total_ticks(&s.timing);
    // --rules-*: second controllers on the other rule bases, fed the same recorded inputs.
    let mut alt_precomp: Option<Alternative<[Precompensator; 3]>> = None;
    let mut alt_platform: Option<Alternative<PlatformController>> = None;
    // --resim: the whole run again, stepped along as the recorded plant states arrive.
    let mut resim = options.resim.then(|| crate::sim::Simulation::new(&loaded));
    let mut on_message = |topic: &str, log_time: u64, data: &[u8]| -> Result<bool> {
        last_time_nanos = log_time;
        let decode_error = |what: &str, e: prost::DecodeError| {
            invalid(
                path,
                topic,
                format!("cannot decode {what} at log_time {log_time}: {e}"),
            )
        };
        macro_rules! decode {
            ($t:ty) => {
                <$t>::decode(data).map_err(|e| decode_error(stringify!($t), e))?
            };
        }
        match topic {
            names::RUN => {
                let header = decode!(wire::RunHeader);
                if header.format_version > FORMAT_VERSION {
                    return Err(invalid(
                        path,
                        names::RUN,
                        format!(
                            "schema version {} is newer than this program's {FORMAT_VERSION}",
                            header.format_version
                        ),
                    ));
                }
                seen_header = true;
            }
            names::PLANT if resim.is_some() => {
                let p = decode!(wire::PlantState);
                let sim = resim.as_mut().expect("checked");
                for k in 0..p.steps as usize {
                    let index = p.first_step + k as u64;
                    while sim.tick() < index {
                        sim.step(&mut crate::sim::NoObserver);
                    }
                    let now = sim.sample();
                    let short = || invalid(path, topic, "block shorter than its step count");
                    let three = |v: &Vec<f64>| -> Result<[f64; 3]> {
                        v.get(3 * k..3 * k + 3)
                            .map(|s| [s[0], s[1], s[2]])
                            .ok_or_else(short)
                    };
                    let one = |v: &Vec<f64>| -> Result<f64> { v.get(k).copied().ok_or_else(short) };
                    let mut fields: Vec<(&str, f64, f64)> = Vec::with_capacity(24);
                    for (name, recorded, ours) in [
                        ("q_rad", three(&p.q_rad)?, now.arm.q_rad),
                        ("qd_rad_per_s", three(&p.qd_rad_per_s)?, now.arm.qd_rad_per_s),
                        ("qdd_rad_per_s2", three(&p.qdd_rad_per_s2)?, now.qdd_rad_per_s2),
                        (
                            "applied_torque_nm",
                            three(&p.applied_torque_nm)?,
                            now.applied_torque_nm,
                        ),
                        ("tool_m", three(&p.tool_m)?, now.tool_world_m),
                    ] {
                        for i in 0..3 {
                            fields.push((name, recorded[i], ours[i]));
                        }
                    }
                    fields.push(("x_o_m", one(&p.x_o_m)?, now.platform.x_o_m));
                    fields.push(("y_o_m", one(&p.y_o_m)?, now.platform.y_o_m));
                    fields.push(("heading_rad", one(&p.heading_rad)?, now.platform.heading_rad));
                    for (n, (name, recorded, ours)) in fields.into_iter().enumerate() {
                        let field = || {
                            if n < 15 {
                                format!("{name}[joint {}]", n % 3 + 1)
                            } else {
                                name.to_string()
                            }
                        };
                        if !checker.check("resimulation", topic, index, &field, recorded, ours) {
                            return Ok(false);
                        }
                    }
                    *verified.entry("resimulation").or_default() += 1;
                }
            }
            names::SNAPSHOT => {
                let snap = decode!(wire::Snapshot);
                // Replay starts at the snapshot `start_step`; everything before it is skipped
                // (no controller exists yet to check it).
                if controllers.is_none() && snap.step == start_step {
                    controllers = Some(controllers_at(&loaded, &snap, path)?);
                    checker.report.started_at_step = snap.step;
                    if let Some(rules) = &options.compare_precompensator {
                        let mut other = loaded.clone();
                        other.precompensator_rules = rules.clone();
                        let c = controllers_at(&other, &snap, path)?;
                        let n = rules.engine.rule_count();
                        let comparison = Comparison {
                            rules: rules.origin.display().to_string(),
                            ..Default::default()
                        };
                        let old_n = loaded.precompensator_rules.engine.rule_count();
                        alt_precomp = Some(Alternative::new(c.precompensators, comparison, n, old_n));
                    }
                    if let Some(rules) = &options.compare_platform {
                        let ctl = PlatformController::new(
                            rules.engine.clone(),
                            s.platform_controller.clone(),
                            s.platform.clone(),
                        );
                        let n = rules.engine.rule_count();
                        let comparison = Comparison {
                            rules: rules.origin.display().to_string(),
                            ..Default::default()
                        };
                        let old_n = loaded.platform_rules.engine.rule_count();
                        alt_platform = Some(Alternative::new(ctl, comparison, n, old_n));
                    }
                }
            }
            names::PRECOMPENSATOR_INPUT => {
                pending_precomp = Some(decode!(wire::PrecompensatorInput));
                required_seen[0] = true;
            }
            names::PRECOMPENSATOR_OUTPUT => {
                let out = decode!(wire::PrecompensatorOutput);
                let (Some(c), Some(input)) = (controllers.as_mut(), pending_precomp.take()) else {
                    return Ok(true);
                };
                let joints = 3usize;
                for k in 0..input.steps as usize {
                    for j in 0..joints {
                        let n = k * joints + j;
                        let (Some(&desired), Some(&measured)) =
                            (input.desired_rad.get(n), input.measured_rad.get(n))
                        else {
                            return Err(invalid(path, topic, "block shorter than its step count"));
                        };
                        let r = c.precompensators[j].step(&PrecompensatorInput {
                            desired_rad: desired,
                            measured_rad: measured,
                        });
                        let step = input.first_step + k as u64;
                        if let Some(Alternative {
                            controller: alts,
                            comparison: cmp,
                            new_firing,
                            old_firing,
                            weight,
                        }) = alt_precomp.as_mut()
                        {
                            let a = alts[j].step(&PrecompensatorInput {
                                desired_rad: desired,
                                measured_rad: measured,
                            });
                            let d = a.correction_rad - r.correction_rad;
                            cmp.fields.entry("correction_rad".into()).or_default().add(d);
                            cmp.fields
                                .entry("corrected_rad".into())
                                .or_default()
                                .add(a.corrected_rad - r.corrected_rad);
                            alts[j].firing(a.error_rad, a.delta_error_rad, new_firing);
                            c.precompensators[j].firing(r.error_rad, r.delta_error_rad, old_firing);
                            if fired_set_differs(new_firing, old_firing) {
                                cmp.steps_with_different_fired_rules += 1;
                            }
                            for (w, f) in weight.iter_mut().zip(new_firing.iter()) {
                                *w += f * d.abs();
                            }
                            cmp.steps += 1;
                        }
                        let fields = [
                            ("error_rad", out.error_rad.get(n), r.error_rad),
                            ("delta_error_rad", out.delta_error_rad.get(n), r.delta_error_rad),
                            ("correction_rad", out.correction_rad.get(n), r.correction_rad),
                            ("corrected_rad", out.corrected_rad.get(n), r.corrected_rad),
                        ];
                        for (name, recorded, recomputed) in fields {
                            let recorded = *recorded
                                .ok_or_else(|| invalid(path, topic, "block shorter than its step count"))?;
                            let field = || format!("{name}[joint {}]", j + 1);
                            if !checker.check("precompensator", topic, step, &field, recorded, recomputed) {
                                return Ok(false);
                            }
                        }
                    }
                    *verified.entry("precompensator").or_default() += 1;
                }
            }
            names::PID_INPUT => {
                pending_pid = Some(decode!(wire::PidInput));
                required_seen[1] = true;
            }
            names::PID_OUTPUT => {
                let out = decode!(wire::PidOutput);
                let (Some(c), Some(input)) = (controllers.as_mut(), pending_pid.take()) else {
                    return Ok(true);
                };
                for k in 0..input.steps as usize {
                    for j in 0..3 {
                        let n = k * 3 + j;
                        let (Some(&e), Some(&rate)) =
                            (input.error_rad.get(n), input.error_rate_rad_per_s.get(n))
                        else {
                            return Err(invalid(path, topic, "block shorter than its step count"));
                        };
                        let r = c.pids[j].step(&PidInput {
                            error_rad: e,
                            error_rate_rad_per_s: rate,
                            dt_s: input.dt_s,
                        });
                        let step = input.first_step + k as u64;
                        let saturated = out.saturated.get(n).map(|&b| b as u8 as f64);
                        let fields = [
                            ("torque_nm", out.torque_nm.get(n).copied(), r.torque_nm),
                            (
                                "unsaturated_torque_nm",
                                out.unsaturated_torque_nm.get(n).copied(),
                                r.unsaturated_torque_nm,
                            ),
                            ("saturated", saturated, r.saturated as u8 as f64),
                        ];
                        for (name, recorded, recomputed) in fields {
                            let recorded = recorded
                                .ok_or_else(|| invalid(path, topic, "block shorter than its step count"))?;
                            let field = || format!("{name}[joint {}]", j + 1);
                            if !checker.check("pid", topic, step, &field, recorded, recomputed) {
                                return Ok(false);
                            }
                        }
                    }
                    *verified.entry("pid").or_default() += 1;
                }
            }
            names::NETWORK_INPUT => {
                let input = decode!(wire::NetworkInput);
                if options.progress && input.step % (50 * snapshot_every.max(1)) == 0 {
                    eprint!("\rverifying: step {} of {}", input.step, total_steps);
                }
                pending_network = Some(input);
                required_seen[2] = true;
            }
            names::NETWORK_OUTPUT => {
                let out = decode!(wire::NetworkOutput);
                let (Some(c), Some(input)) = (controllers.as_mut(), pending_network.take()) else {
                    return Ok(true);
                };
                if input.q.len() != 5
                    || input.target_m.len() != 3
                    || out.weights.len() != 5
                    || out.arm_q_rad.len() != 3
                {
                    return Err(invalid(
                        path,
                        topic,
                        format!("malformed network step {}", input.step),
                    ));
                }
                let r = c.network.step(&NetworkInput {
                    q: std::array::from_fn(|i| input.q[i]),
                    heading_rad: input.heading_rad,
                    target_m: std::array::from_fn(|i| input.target_m[i]),
                });
                let mut fields: Vec<(String, f64, f64)> = Vec::new();
                for (i, name) in ["w11", "w22", "w33", "b1", "b2"].iter().enumerate() {
                    fields.push((format!("weights[{name}]"), out.weights[i], r.weights[i]));
                }
                for i in 0..3 {
                    fields.push((
                        format!("arm_q_rad[{}]", i + 1),
                        out.arm_q_rad[i],
                        r.reference.arm_q_rad[i],
                    ));
                }
                let CoordinatedReference {
                    arm_heading_world_rad,
                    b_x_m,
                    b_y_m,
                    ..
                } = r.reference;
                fields.push((
                    "arm_heading_world_rad".into(),
                    out.arm_heading_world_rad,
                    arm_heading_world_rad,
                ));
                fields.push(("b_x_m".into(), out.b_x_m, b_x_m));
                fields.push(("b_y_m".into(), out.b_y_m, b_y_m));
                fields.push(("final_error_m".into(), out.final_error_m, r.final_error_m));
                fields.push(("iterations".into(), out.iterations as f64, r.iterations as f64));
                for (field, recorded, recomputed) in fields {
                    if !checker.check(
                        "network",
                        topic,
                        input.step,
                        &|| field.clone(),
                        recorded,
                        recomputed,
                    ) {
                        return Ok(false);
                    }
                }
                *verified.entry("network").or_default() += 1;
            }
            names::PLATFORM_INPUT => {
                pending_platform = Some(decode!(wire::PlatformControlInput));
                required_seen[3] = true;
            }
            names::PLATFORM_OUTPUT => {
                let out = decode!(wire::PlatformControlOutput);
                let (Some(c), Some(i)) = (controllers.as_ref(), pending_platform.take()) else {
                    return Ok(true);
                };
                let r = c.platform.step(&PlatformControlInput {
                    goal_x_m: i.goal_x_m,
                    goal_y_m: i.goal_y_m,
                    b_x_m: i.b_x_m,
                    b_y_m: i.b_y_m,
                    heading_rad: i.heading_rad,
                });
                if let Some(Alternative {
                    controller: alt,
                    comparison: cmp,
                    new_firing,
                    old_firing,
                    weight,
                }) = alt_platform.as_mut()
                {
                    let a = alt.step(&PlatformControlInput {
                        goal_x_m: i.goal_x_m,
                        goal_y_m: i.goal_y_m,
                        b_x_m: i.b_x_m,
                        b_y_m: i.b_y_m,
                        heading_rad: i.heading_rad,
                    });
                    let d = a.steering_deg - r.steering_deg;
                    cmp.fields.entry("steering_deg".into()).or_default().add(d);
                    cmp.fields
                        .entry("yaw_rate_rad_per_s".into())
                        .or_default()
                        .add(a.yaw_rate_rad_per_s - r.yaw_rate_rad_per_s);
                    cmp.fields
                        .entry("wheel_right_rad_per_s".into())
                        .or_default()
                        .add(a.wheels.right_rad_per_s - r.wheels.right_rad_per_s);
                    cmp.fields
                        .entry("wheel_left_rad_per_s".into())
                        .or_default()
                        .add(a.wheels.left_rad_per_s - r.wheels.left_rad_per_s);
                    alt.firing(&a, new_firing);
                    c.platform.firing(&r, old_firing);
                    if fired_set_differs(new_firing, old_firing) {
                        cmp.steps_with_different_fired_rules += 1;
                    }
                    for (w, f) in weight.iter_mut().zip(new_firing.iter()) {
                        *w += f * d.abs();
                    }
                    cmp.steps += 1;
                }
                let fields = [
                    ("rho_m", out.rho_m, r.rho_m),
                    ("bearing_deg", out.bearing_deg, r.bearing_deg),
                    ("steering_deg", out.steering_deg, r.steering_deg),
                    ("speed_mps", out.speed_mps, r.speed_mps),
                    ("yaw_rate_rad_per_s", out.yaw_rate_rad_per_s, r.yaw_rate_rad_per_s),
                    (
                        "wheel_right_rad_per_s",
                        out.wheel_right_rad_per_s,
                        r.wheels.right_rad_per_s,
                    ),
                    (
                        "wheel_left_rad_per_s",
                        out.wheel_left_rad_per_s,
                        r.wheels.left_rad_per_s,
                    ),
                ];
                for (field, recorded, recomputed) in fields {
                    if !checker.check(
                        "platform",
                        topic,
                        i.step,
                        &|| field.to_string(),
                        recorded,
                        recomputed,
                    ) {
                        return Ok(false);
                    }
                }
                *verified.entry("platform").or_default() += 1;
            }
            _ => {}
        }
        Ok(true)
    };
    let mut source = open()?;
    let damage_seen = scan(&mut source, path, &mut on_message)?;
    if options.progress {
        eprint!("\r\x1b[2K");
    }
    if let Some(reason) = damage_seen.filter(|_| checker.report.truncated.is_none()) {
        checker.report.truncated = Some(format!(
            "after {:.3} s of recorded time ({reason}); everything before it was verified",
            last_time_nanos.saturating_sub(s.timing.epoch_nanos) as f64 * 1e-9
        ));
    }
    let finish = |(cmp, weight, rules): (Comparison, Vec<f64>, &RuleBase)| {
        let mut cmp = cmp;
        let labels = rule_labels(rules);
        let mut ranked: Vec<(String, f64)> =
            labels.into_iter().zip(weight).filter(|(_, w)| *w > 0.0).collect();
        // Largest first; ties in file order, so the report is deterministic.
        ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
        ranked.truncate(10);
        cmp.top_rules = ranked;
        cmp
    };
    if let (Some(a), Some(rules)) = (alt_precomp, &options.compare_precompensator) {
        let c = finish((a.comparison, a.weight, rules));
        checker.report.comparisons.insert("precompensator".into(), c);
    }
    if let (Some(a), Some(rules)) = (alt_platform, &options.compare_platform) {
        let c = finish((a.comparison, a.weight, rules));
        checker.report.comparisons.insert("platform".into(), c);
    }
    if options.resim && (options.compare_precompensator.is_some() || options.compare_platform.is_some()) {
        let recorded = crate::sim::run(&loaded, &mut crate::sim::NoObserver);
        let mut other = loaded.clone();
        if let Some(r) = &options.compare_precompensator {
            other.precompensator_rules = r.clone();
        }
        if let Some(r) = &options.compare_platform {
            other.platform_rules = r.clone();
        }
        let new = crate::sim::run(&other, &mut crate::sim::NoObserver);
        checker.report.resimulated = Some(ResimComparison {
            settle_s: recorded.settle_s,
            recorded: (&recorded).into(),
            new: (&new).into(),
        });
    }
    if checker.report.truncated.is_none() && !ends_with_magic {
        checker.report.truncated =
            Some("the file ends inside its summary section (no footer); every message was read".into());
    }
    if !seen_header {
        return Err(invalid(path, names::RUN, "the run header channel is missing"));
    }
    if controllers.is_none() {
        return Err(invalid(
            path,
            names::SNAPSHOT,
            format!("no state snapshot at step {start_step} to start from"),
        ));
    }
    let mode = s.coordination.mode;
    let required = [
        (names::PRECOMPENSATOR_INPUT, mode.has_arm_control()),
        (names::PID_INPUT, mode.has_arm_control()),
        (names::NETWORK_INPUT, mode.has_network()),
        (names::PLATFORM_INPUT, mode.has_platform_control()),
    ];
    // A file cut short may legitimately lack later channels; a complete one may not.
    if checker.report.truncated.is_none() && checker.report.first_mismatch.is_none() {
        for ((channel, needed), seen) in required.iter().zip(required_seen) {
            if *needed && !seen {
                return Err(invalid(path, channel, "required channel is missing"));
            }
        }
    }
    report.verified_steps = verified.into_iter().map(|(k, v)| (k.to_string(), v)).collect();
    Ok(report)
}

/// Largest sane expansion of a chunk. Ours expand about 1.5×; a header claiming more than this
/// is corrupt, and decompressing it would ask for an absurd allocation.
const MAX_CHUNK_EXPANSION: u64 = 4096;
const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// Receives (topic, log_time, data) of each message; returns false to stop.
type OnMessage<'a> = dyn FnMut(&str, u64, &[u8]) -> Result<bool> + 'a;

/// Calls `on_message(topic, log_time, data)` for every message in file order, until it
/// returns false. Returns where and why the file stops being readable, if it does.
pub(crate) fn scan(
    source: &mut impl Read,
    path: &Path,
    on_message: &mut OnMessage<'_>,
) -> Result<Option<String>> {
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    records(
        source,
        path,
        &mut |record| {
            match record {
                mcap::records::Record::Channel(c) => {
                    topics.insert(c.id, c.topic);
                }
                mcap::records::Record::Message { header, data } => {
                    if let Some(topic) = topics.get(&header.channel_id) {
                        return on_message(topic, header.log_time, &data);
                    }
                }
                _ => {}
            }
            Ok(true)
        },
        true,
    )
}

/// Walks the data section's records one at a time from a reader, unpacking chunks, and hands
/// each to `each` until it returns false or the data section ends. Returns the damage that
/// ended the walk early, if any. Only one chunk is ever in memory.
///
/// Chunks are decompressed here rather than by `mcap::MessageStream`, because a corrupt
/// length inside a chunk makes that reader reserve an impossible buffer and panic: here every
/// length is checked against what is actually there, and every chunk's CRC is verified.
fn records(
    source: &mut impl Read,
    path: &Path,
    each: &mut dyn FnMut(mcap::records::Record<'_>) -> Result<bool>,
    unpack_chunks: bool,
) -> Result<Option<String>> {
    let mut magic = [0u8; 8];
    if source.read_exact(&mut magic).is_err() || magic != *mcap::MAGIC {
        return Err(invalid(
            path,
            "file",
            "not an MCAP file (no MCAP magic at the start)",
        ));
    }
    let mut offset = 8u64;
    let mut body = Vec::new();
    loop {
        let mut head = [0u8; 9];
        match read_fully(source, &mut head) {
            Ok(0) => {
                return Ok(Some(format!(
                    "the file ends at byte {offset} without a data-end record"
                )))
            }
            Ok(9) => {}
            Ok(_) => return Ok(Some(format!("the file ends in a record header at byte {offset}"))),
            Err(e) => return Err(Error::io(path, e)),
        }
        let op = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        if len > MAX_CHUNK_BYTES {
            return Ok(Some(format!("the record at byte {offset} claims {len} bytes")));
        }
        body.resize(len as usize, 0);
        match read_fully(source, &mut body) {
            Ok(n) if n == body.len() => {}
            Ok(_) => {
                return Ok(Some(format!(
                    "the file ends in the middle of the record at byte {offset}"
                )))
            }
            Err(e) => return Err(Error::io(path, e)),
        }
        let at = offset;
        offset += 9 + len;
        if op == mcap::records::op::DATA_END || op == mcap::records::op::FOOTER {
            return Ok(None);
        }
        let record = match mcap::parse_record(op, &body) {
            Ok(r) => r,
            Err(e) => return Ok(Some(format!("the record at byte {at} is corrupt: {e}"))),
        };
        let mcap::records::Record::Chunk { header, data } = record else {
            if !each(record)? {
                return Ok(None);
            }
            continue;
        };
        if !unpack_chunks {
            if !each(mcap::records::Record::Chunk { header, data })? {
                return Ok(None);
            }
            continue;
        }
        let corrupt = |why: String| Ok(Some(format!("the chunk at byte {at} is corrupt: {why}")));
        let claimed = header.uncompressed_size;
        if claimed > MAX_CHUNK_BYTES || claimed > (data.len() as u64).saturating_mul(MAX_CHUNK_EXPANSION) {
            return corrupt(format!("it claims {claimed} bytes uncompressed"));
        }
        let owned;
        let inner: &[u8] = match header.compression.as_str() {
            "" => &data,
            "zstd" => match zstd::bulk::decompress(&data, claimed as usize) {
                Ok(d) => {
                    owned = d;
                    &owned
                }
                Err(e) => return corrupt(format!("zstd: {e}")),
            },
            other => return corrupt(format!("unsupported compression `{other}`")),
        };
        if inner.len() as u64 != claimed {
            return corrupt(format!(
                "{} bytes uncompressed where it claims {claimed}",
                inner.len()
            ));
        }
        if header.uncompressed_crc != 0 && crc32fast::hash(inner) != header.uncompressed_crc {
            return corrupt("CRC mismatch".into());
        }
        let mut i = 0usize;
        while i < inner.len() {
            let Some(h) = inner.get(i..i + 9) else {
                return corrupt("a record header runs past the chunk".into());
            };
            let len = u64::from_le_bytes(h[1..9].try_into().expect("8 bytes"));
            let start = i + 9;
            let Some(b) = usize::try_from(len)
                .ok()
                .and_then(|l| inner.get(start..start.checked_add(l)?))
            else {
                return corrupt("a record runs past the chunk".into());
            };
            i = start + b.len();
            match mcap::parse_record(h[0], b) {
                Ok(r) => {
                    if !each(r)? {
                        return Ok(None);
                    }
                }
                Err(e) => return corrupt(e.to_string()),
            }
        }
    }
}

/// `read_exact` that reports how much it got instead of failing at end of file.
fn read_fully(source: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match source.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}
