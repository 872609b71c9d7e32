//! What a replay found, as data (serialised for `--json`) and as text ([`std::fmt::Display`]).

use crate::math::Bounded;
use std::collections::BTreeMap;
use std::fmt;
use std::path::PathBuf;

use serde::Serialize;

/// How another rule base's outputs differ from the recorded ones on the recorded inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Comparison {
    /// Where the other rule base came from.
    pub rules: String,
    /// Controller steps compared.
    pub steps: u64,
    /// Per output field: RMS and max |difference|.
    pub fields: BTreeMap<String, DifferenceStats>,
    /// Steps at which the set of rules that fire differs between the two rule bases.
    pub steps_with_different_fired_rules: u64,
    /// The other rule base's rules weighted by how much they fire while its output differs:
    /// Σ firing · |difference|, largest first (at most ten).
    pub top_rules: Vec<(String, f64)>,
}

impl Comparison {
    /// Whether any output or fired-rule set differs.
    pub fn differs(&self) -> bool {
        self.fields.values().any(|f| f.max_abs > 0.0) || self.steps_with_different_fired_rules > 0
    }
}

/// RMS and max of a difference, accumulated in step order.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct DifferenceStats {
    /// Root mean square of the differences so far.
    pub rms: f64,
    /// Largest |difference| so far.
    pub max_abs: f64,
    #[serde(skip)]
    sum_sq: f64,
    #[serde(skip)]
    count: u64,
}

impl DifferenceStats {
    /// Adds one difference.
    pub fn add(&mut self, d: f64) {
        self.sum_sq += d * d;
        self.count += 1;
        self.max_abs = self.max_abs.at_least(d.abs());
        self.rms = (self.sum_sq / self.count as f64).sqrt();
    }
}

/// One recorded output that the recomputation does not reproduce.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Mismatch {
    /// The controller that recomputed it.
    pub controller: String,
    /// The channel it was recorded on.
    pub channel: String,
    /// Arm step.
    pub step: u64,
    /// Simulated time of the step.
    pub time_s: f64,
    /// The field, with its joint or element.
    pub field: String,
    /// The value in the file.
    pub recorded: f64,
    /// The value recomputed from the recorded inputs.
    pub recomputed: f64,
    /// Distance in units in the last place (0 only for identical bits).
    pub ulps: u64,
}

/// All mismatches of one field (`--keep-going`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FieldSummary {
    /// How many steps mismatch.
    pub count: u64,
    /// Largest |recorded − recomputed|.
    pub max_abs_difference: f64,
    /// First mismatching step.
    pub first_step: u64,
    /// Last mismatching step.
    pub last_step: u64,
}

/// What a replay can vouch for (ARCHITECTURE.md, "Verdicts"); the binary's exit code is
/// [`Verdict::exit_code`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The whole file was read, it agrees with its own summary, and every controller output
    /// it declares was recomputed bit for bit. Exit 0.
    Verified,
    /// A recomputed output differs from the recorded one. Exit 1.
    Diverged,
    /// Damage before the file's end, a disagreement with its summary, a gap or reordering,
    /// or a controller that could not be checked: `problems` says which. Exit 1.
    #[default]
    Damaged,
    /// The file was cut short at its tail (a crash, a copy in progress): everything that is
    /// there was verified, up to [`ReplayReport::verified_to_step`]. Exit 3.
    CutShort,
    /// `--from-step`: every controller output from [`ReplayReport::started_at_step`] to
    /// [`ReplayReport::verified_to_step`] was recomputed bit for bit, and nothing before it
    /// was checked (its records, the step-0 snapshot). Not a verification of the file, so
    /// not exit 0: exit 4.
    WindowVerified,
}

impl Verdict {
    /// 0 verified, 1 diverged or damaged, 3 cut short, 4 a window verified (2 is a bad
    /// input, before any verdict).
    pub fn exit_code(&self) -> u8 {
        match self {
            Verdict::Verified => 0,
            Verdict::Diverged | Verdict::Damaged => 1,
            Verdict::CutShort => 3,
            Verdict::WindowVerified => 4,
        }
    }
}

/// Everything a replay found.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ReplayReport {
    /// What the replay vouches for.
    pub verdict: Verdict,
    /// Why the file is not verified whole (with [`Verdict::Damaged`] or
    /// [`Verdict::CutShort`]): each names the place and what could not be checked.
    pub problems: Vec<String>,
    /// Every controller was verified from the start step up to (not including) this step.
    pub verified_to_step: u64,
    /// The run's steps, from its header.
    pub total_steps: u64,
    /// The file replayed.
    pub file: PathBuf,
    /// Its scenario's name.
    pub scenario: String,
    /// Steps verified per controller (joint steps count once per joint).
    pub verified_steps: BTreeMap<String, u64>,
    /// The first output that differs, if any.
    pub first_mismatch: Option<Mismatch>,
    /// How many outputs differ.
    pub mismatch_count: u64,
    /// Mismatches per channel and field.
    pub mismatches_by_field: BTreeMap<String, FieldSummary>,
    /// Where a damaged file ends, when it does not end properly.
    pub truncated: Option<String>,
    /// The snapshot verification started from.
    pub started_at_step: u64,
    /// Later state snapshots the recomputed controller state was checked against bit for
    /// bit (each ends a segment, ARCHITECTURE.md "Parallel verification").
    pub snapshots_checked: u64,
    /// `--rules-arm` / `--rules-platform`: how the other rule bases differ.
    pub comparisons: BTreeMap<String, Comparison>,
    /// `--resim` with `--rules-*`: the recorded run's tracking and the new run's, closed loop.
    pub resimulated: Option<ResimComparison>,
}

/// Tracking metrics of a run after its settle time.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct TrackingMetrics {
    /// Tool error RMS.
    pub ee_error_rms_m: f64,
    /// Tool error max.
    pub ee_error_max_m: f64,
    /// Tool error RMS per world axis.
    pub ee_error_rms_axis_m: [f64; 3],
    /// Tool error max per world axis.
    pub ee_error_max_axis_m: [f64; 3],
    /// ∫τ² dt per joint.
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

/// The recorded run and a closed-loop re-run on other rule bases, side by side.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ResimComparison {
    /// The settle time the metrics start at.
    pub settle_s: f64,
    /// The recorded rule bases.
    pub recorded: TrackingMetrics,
    /// The other rule bases.
    pub new: TrackingMetrics,
}

impl ReplayReport {
    /// Whether any recomputed output differs from the recorded one.
    pub fn diverged(&self) -> bool {
        self.mismatch_count > 0
    }

    /// The exit code `mm-replay` ends with: the verdict's, or 1 for `--fail-on-diff` when
    /// another rule base's outputs differ.
    pub fn exit_code(&self, fail_on_diff: bool) -> u8 {
        let differs = fail_on_diff && self.comparisons.values().any(|c| c.differs());
        match self.verdict.exit_code() {
            0 if differs => 1,
            code => code,
        }
    }

    /// The report as text (the same as its [`Display`](fmt::Display)).
    pub fn text(&self) -> String {
        self.to_string()
    }
}

impl fmt::Display for ReplayReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}: scenario {}", self.file.display(), self.scenario)?;
        if self.started_at_step > 0 {
            writeln!(
                f,
                "  started from the state snapshot at step {}",
                self.started_at_step
            )?;
        }
        for (controller, steps) in &self.verified_steps {
            writeln!(f, "  {controller:<16} {steps:>8} steps verified")?;
        }
        if self.snapshots_checked > 0 {
            writeln!(
                f,
                "  {:<16} {:>8} states equal the recorded snapshots",
                "snapshots", self.snapshots_checked
            )?;
        }
        // Damage before the end is among the problems; "cut short" is for a tail cut.
        if let Some(t) = self
            .truncated
            .as_ref()
            .filter(|_| self.verdict != Verdict::Damaged)
        {
            writeln!(f, "  file cut short: {t}")?;
        }
        for p in &self.problems {
            writeln!(f, "  not verified: {p}")?;
        }
        for (controller, c) in &self.comparisons {
            write_comparison(f, controller, c)?;
        }
        if let Some(r) = &self.resimulated {
            write_resimulation(f, r)?;
        }
        match &self.first_mismatch {
            None => match self.verdict {
                Verdict::Verified if self.verified_to_step < self.total_steps => writeln!(
                    f,
                    "all recomputed outputs equal the recorded ones bit for bit; the run was stopped at step {} of {}",
                    self.verified_to_step, self.total_steps
                ),
                Verdict::Verified => writeln!(f, "all recomputed outputs equal the recorded ones bit for bit"),
                Verdict::WindowVerified => writeln!(
                    f,
                    "window verified: steps {} to {} of {} recomputed bit for bit; the {} steps before it were not checked (replay without --from-step to verify the file)",
                    self.started_at_step, self.verified_to_step, self.total_steps, self.started_at_step
                ),
                Verdict::CutShort => writeln!(
                    f,
                    "verified up to step {} of {}: the file is cut short; everything in it equals the recomputation bit for bit",
                    self.verified_to_step, self.total_steps
                ),
                _ => writeln!(
                    f,
                    "NOT VERIFIED: the file is damaged or incomplete ({} problem{}); what was checked matched",
                    self.problems.len(),
                    if self.problems.len() == 1 { "" } else { "s" }
                ),
            },
            Some(m) => {
                writeln!(
                    f,
                    "divergence: {} on {}, step {} (t = {:.3} s), {}: recorded {:e}, recomputed {:e} ({} ULPs)",
                    m.controller, m.channel, m.step, m.time_s, m.field, m.recorded, m.recomputed, m.ulps
                )?;
                if self.mismatches_by_field.len() > 1 || self.mismatch_count > 1 {
                    for (field, s) in &self.mismatches_by_field {
                        writeln!(
                            f,
                            "  {field}: {} mismatches, max |difference| {:e}, steps {}..{}",
                            s.count, s.max_abs_difference, s.first_step, s.last_step
                        )?;
                    }
                }
                Ok(())
            }
        }
    }
}

fn write_comparison(f: &mut fmt::Formatter<'_>, controller: &str, c: &Comparison) -> fmt::Result {
    writeln!(
        f,
        "{controller} through {} ({} steps, open loop):",
        c.rules, c.steps
    )?;
    for (field, d) in &c.fields {
        writeln!(
            f,
            "  {field:<24} RMS difference {:.6e}, max {:.6e}",
            d.rms, d.max_abs
        )?;
    }
    writeln!(
        f,
        "  steps whose fired rules differ: {}",
        c.steps_with_different_fired_rules
    )?;
    if !c.top_rules.is_empty() {
        let top: Vec<String> = c
            .top_rules
            .iter()
            .take(5)
            .map(|(r, w)| format!("{r} ({w:.3e})"))
            .collect();
        writeln!(f, "  rules contributing most: {}", top.join(", "))?;
    }
    Ok(())
}

fn write_resimulation(f: &mut fmt::Formatter<'_>, r: &ResimComparison) -> fmt::Result {
    writeln!(
        f,
        "closed-loop re-simulation, after {:.1} s:   recorded run     new rule bases",
        r.settle_s
    )?;
    let mut row = |label: &str, a: f64, b: f64| writeln!(f, "  {label:<30} {:>14.6e} {:>16.6e}", a, b);
    let (old, new) = (&r.recorded, &r.new);
    row("tool error RMS [m]", old.ee_error_rms_m, new.ee_error_rms_m)?;
    row("tool error max [m]", old.ee_error_max_m, new.ee_error_max_m)?;
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        row(
            &format!("  {axis} RMS / max [m]"),
            old.ee_error_rms_axis_m[i],
            new.ee_error_rms_axis_m[i],
        )?;
        row("", old.ee_error_max_axis_m[i], new.ee_error_max_axis_m[i])?;
    }
    for i in 0..3 {
        row(
            &format!("control effort joint {} [N²m²s]", i + 1),
            old.control_effort_nm2s[i],
            new.control_effort_nm2s[i],
        )?;
    }
    Ok(())
}
