//! Scenarios: one TOML file per experiment, every field optional with a default, unknown keys
//! rejected. The default is the chapter's §7 run: the end effector from P1 (1, 1, 0.2) to
//! P2 (5, 5, 0.5) along a straight line at uniform speed.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::control::{NetworkConfig, PidConfig, PlatformControllerConfig, PrecompensatorConfig};
use crate::error::{Error, Result};
use crate::fuzzy::{fcl, Engine, FunctionBlock};
use crate::model::{ArmParams, PlatformParams, Trajectory};

/// The shipped hand-designed rule bases, compiled in so that the default scenario needs no
/// files.
pub const DEFAULT_PRECOMPENSATOR_FCL: &str = include_str!("../fixtures/rulebases/precompensator.fcl");
/// The shipped hand-designed platform rule base (the default).
pub const DEFAULT_PLATFORM_FCL: &str = include_str!("../fixtures/rulebases/platform.fcl");

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// A scenario: everything a run depends on (every field has a default; unknown keys are errors).
pub struct Scenario {
    /// Its name (the default output file's stem).
    pub name: String,
    /// Durations, periods, epoch.
    pub timing: Timing,
    /// X_E(t): the line P1 → P2 unless `kind` says otherwise.
    pub task: Task,
    /// The start pose.
    pub initial: Initial,
    /// How the network, arm and platform work together.
    pub coordination: Coordination,
    /// The arm's physical parameters.
    pub arm: ArmParams,
    /// The platform's geometry and limits.
    pub platform: PlatformParams,
    /// The joint PIDs.
    pub pid: PidConfig,
    /// The precompensators' scale factors.
    pub precompensator: PrecompensatorConfig,
    /// The platform controller's mapping to wheel speeds.
    pub platform_controller: PlatformControllerConfig,
    /// The network's training.
    pub network: NetworkConfig,
    /// What the summary measures.
    pub metrics: MetricsConfig,
    /// What shapes the recording.
    pub recording: RecordingConfig,
}

impl Default for Scenario {
    fn default() -> Self {
        Scenario {
            name: "chapter-p1-p2".into(),
            timing: Timing::default(),
            task: Task::default(),
            initial: Initial::default(),
            coordination: Coordination::default(),
            arm: ArmParams::default(),
            platform: PlatformParams::default(),
            pid: PidConfig::default(),
            precompensator: PrecompensatorConfig::default(),
            platform_controller: PlatformControllerConfig::default(),
            network: NetworkConfig::default(),
            metrics: MetricsConfig::default(),
            recording: RecordingConfig::default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// Simulated time: durations and periods in integer nanoseconds.
pub struct Timing {
    /// Simulated time; the run has duration / arm period arm steps.
    pub duration_s: f64,
    /// The plant and the joint controllers (precompensator + PID) run at this period.
    pub arm_period_nanos: u64,
    /// The network and the platform controller run at this period, a multiple of the arm's.
    pub coordinator_period_nanos: u64,
    /// log_time = epoch + simulation time (ARCHITECTURE.md, "Determinism"): a fixed, non-zero instant.
    pub epoch_nanos: u64,
}

impl Default for Timing {
    fn default() -> Self {
        Timing {
            duration_s: 20.0,
            arm_period_nanos: 1_000_000,
            coordinator_period_nanos: 20_000_000,
            // 2024-01-01T00:00:00Z.
            epoch_nanos: 1_704_067_200_000_000_000,
        }
    }
}

/// Which trajectory a `[task]` table describes (ARCHITECTURE.md, "Trajectories").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum TaskKind {
    /// P1 → P2 at uniform speed: the chapter's §7 task, and the task of a table without `kind`.
    #[default]
    Line,
    /// A horizontal circle.
    Circle,
    /// Straight segments at one speed, corners rounded by tangent arcs.
    Waypoints,
    /// A sampled path from a CSV file, through a cubic spline.
    Samples,
}

impl TaskKind {
    /// The name as the scenario file spells it.
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::Line => "line",
            TaskKind::Circle => "circle",
            TaskKind::Waypoints => "waypoints",
            TaskKind::Samples => "samples",
        }
    }

    /// The keys of its table besides `kind`.
    pub fn keys(self) -> &'static [&'static str] {
        match self {
            TaskKind::Line => &["start_m", "goal_m", "move_duration_s"],
            TaskKind::Circle => &["center_m", "radius_m", "period_s", "turns", "start_angle_rad"],
            TaskKind::Waypoints => &["points_m", "speed_mps", "corner_radius_m"],
            TaskKind::Samples => &["file"],
        }
    }
}

/// The `[task]` table: X_E(t) as the file writes it. Every kind's keys are optional here so
/// that a key of another kind can be named with its line (`validate`); the trajectory
/// itself is [`crate::model::Trajectory`], built from a validated table. A table without
/// `kind` is the §7 line and serialises exactly as it always has (recordings keep their bytes).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Task {
    /// The trajectory's kind; `None` is a line.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kind: Option<TaskKind>,
    /// line: P1, the line's start (world frame).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_m: Option<[f64; 3]>,
    /// line: P2, the line's end.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goal_m: Option<[f64; 3]>,
    /// line: time to travel it at uniform speed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub move_duration_s: Option<f64>,
    /// circle: its centre; the circle lies at this height.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub center_m: Option<[f64; 3]>,
    /// circle: its radius.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub radius_m: Option<f64>,
    /// circle: the time of one turn; negative turns clockwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub period_s: Option<f64>,
    /// circle: how many turns (1 by default; fractions allowed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub turns: Option<f64>,
    /// circle: where it starts, centre + r (cos a, sin a, 0) (0 by default).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_angle_rad: Option<f64>,
    /// waypoints: the points, at least two.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub points_m: Option<Vec<[f64; 3]>>,
    /// waypoints: the tool's speed along the path.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub speed_mps: Option<f64>,
    /// waypoints: the radius of the arcs that round the corners (0 by default: sharp).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub corner_radius_m: Option<f64>,
    /// samples: the CSV file (`t_s,x_m,y_m,z_m`), relative to the scenario file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub file: Option<PathBuf>,
}

/// The §7 task's P1.
pub(crate) const DEFAULT_START_M: [f64; 3] = [1.0, 1.0, 0.2];
/// The §7 task's P2.
pub(crate) const DEFAULT_GOAL_M: [f64; 3] = [5.0, 5.0, 0.5];
/// The §7 task's duration.
pub(crate) const DEFAULT_MOVE_DURATION_S: f64 = 20.0;

/// Two tables are the same task when they are with every default written out: a line that
/// names P1 is the line that leaves it to the default.
impl PartialEq for Task {
    fn eq(&self, other: &Task) -> bool {
        let (a, b) = (self.written_out(), other.written_out());
        (
            a.kind(),
            a.start_m,
            a.goal_m,
            a.move_duration_s,
            a.center_m,
            a.radius_m,
            a.period_s,
        ) == (
            b.kind(),
            b.start_m,
            b.goal_m,
            b.move_duration_s,
            b.center_m,
            b.radius_m,
            b.period_s,
        ) && (
            a.turns,
            a.start_angle_rad,
            &a.points_m,
            a.speed_mps,
            a.corner_radius_m,
            &a.file,
        ) == (
            b.turns,
            b.start_angle_rad,
            &b.points_m,
            b.speed_mps,
            b.corner_radius_m,
            &b.file,
        )
    }
}

impl Task {
    /// A straight line P1 → P2 in `move_duration_s`.
    pub fn line(start_m: [f64; 3], goal_m: [f64; 3], move_duration_s: f64) -> Self {
        Task {
            start_m: Some(start_m),
            goal_m: Some(goal_m),
            move_duration_s: Some(move_duration_s),
            ..Task::default()
        }
    }

    /// Its kind (a table without `kind` is a line).
    pub fn kind(&self) -> TaskKind {
        self.kind.unwrap_or_default()
    }

    /// The line's P1 (the default when unset).
    pub fn start_m(&self) -> [f64; 3] {
        self.start_m.unwrap_or(DEFAULT_START_M)
    }

    /// The line's P2.
    pub fn goal_m(&self) -> [f64; 3] {
        self.goal_m.unwrap_or(DEFAULT_GOAL_M)
    }

    /// The line's duration.
    pub fn move_duration_s(&self) -> f64 {
        self.move_duration_s.unwrap_or(DEFAULT_MOVE_DURATION_S)
    }

    /// The keys this table sets, by name, whatever their kind.
    fn given(&self) -> Vec<&'static str> {
        let set = [
            ("start_m", self.start_m.is_some()),
            ("goal_m", self.goal_m.is_some()),
            ("move_duration_s", self.move_duration_s.is_some()),
            ("center_m", self.center_m.is_some()),
            ("radius_m", self.radius_m.is_some()),
            ("period_s", self.period_s.is_some()),
            ("turns", self.turns.is_some()),
            ("start_angle_rad", self.start_angle_rad.is_some()),
            ("points_m", self.points_m.is_some()),
            ("speed_mps", self.speed_mps.is_some()),
            ("corner_radius_m", self.corner_radius_m.is_some()),
            ("file", self.file.is_some()),
        ];
        set.iter().filter(|(_, on)| *on).map(|(k, _)| *k).collect()
    }

    /// The table with every key of its kind written out, as a recording stores it; a line
    /// without `kind` stays without it.
    fn written_out(&self) -> Task {
        let mut t = self.clone();
        match self.kind() {
            TaskKind::Line => {
                t.start_m = Some(self.start_m());
                t.goal_m = Some(self.goal_m());
                t.move_duration_s = Some(self.move_duration_s());
            }
            TaskKind::Circle => {
                t.turns = Some(self.turns.unwrap_or(1.0));
                t.start_angle_rad = Some(self.start_angle_rad.unwrap_or(0.0));
            }
            TaskKind::Waypoints => t.corner_radius_m = Some(self.corner_radius_m.unwrap_or(0.0)),
            TaskKind::Samples => {}
        }
        t
    }
}

/// Where the run starts: the end effector at `task.start_m` with the arm in this posture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Initial {
    /// Horizontal distance from B to the tool.
    pub reach_m: f64,
    /// θ1: the arm's yaw relative to the platform's axis.
    pub arm_yaw_rad: f64,
    /// Platform heading φ at the start: 0 faces world +x, so the default task (a line at 45°)
    /// starts with the platform turning and the arm compensating (issue 10).
    pub heading_rad: f64,
    /// Start elbow up (θ3 > 0, the README's start posture); false for elbow down.
    pub elbow_up: bool,
}

impl Default for Initial {
    fn default() -> Self {
        Initial {
            reach_m: 0.5,
            arm_yaw_rad: 0.0,
            heading_rad: 0.0,
            elbow_up: true,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
/// Which loops run.
pub enum CoordinationMode {
    /// The full loop: network → references → precompensator + PID on the arm dynamics, fuzzy
    /// controller on the platform; the network reads the measured state.
    ClosedLoop,
    /// The network's references are applied to the plant directly (no dynamics, no
    /// controllers): isolates the coordination itself.
    Kinematic,
    /// The arm alone: the platform parked, no network; the joint references step by
    /// `coordination.arm_step_rad` from the start posture at `arm_step_time_s`.
    ArmOnly,
    /// The platform alone: its controller drives B to the task's goal (x, y); no network; the
    /// PIDs hold the arm in its start posture relative to the platform.
    PlatformOnly,
}

impl CoordinationMode {
    /// The name as the scenario file spells it.
    pub fn name(self) -> &'static str {
        match self {
            CoordinationMode::ClosedLoop => "closed-loop",
            CoordinationMode::Kinematic => "kinematic",
            CoordinationMode::ArmOnly => "arm-only",
            CoordinationMode::PlatformOnly => "platform-only",
        }
    }

    /// The network runs (closed loop and kinematic coordination).
    pub(crate) fn has_network(self) -> bool {
        matches!(self, CoordinationMode::ClosedLoop | CoordinationMode::Kinematic)
    }

    /// The joint controllers run on the arm's dynamics.
    pub(crate) fn has_arm_control(self) -> bool {
        self != CoordinationMode::Kinematic
    }

    /// The platform's fuzzy controller runs.
    pub(crate) fn has_platform_control(self) -> bool {
        matches!(
            self,
            CoordinationMode::ClosedLoop | CoordinationMode::PlatformOnly
        )
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// How the network, arm and platform work together.
pub struct Coordination {
    /// Which loops run.
    pub mode: CoordinationMode,
    /// `arm-only`: the step added to the start posture's joint references.
    pub arm_step_rad: [f64; 3],
    /// `arm-only`: when the step happens (on the first coordinator tick at or after it).
    pub arm_step_time_s: f64,
}

impl Default for Coordination {
    fn default() -> Self {
        Coordination {
            mode: CoordinationMode::ClosedLoop,
            arm_step_rad: [0.05, 0.05, -0.05],
            arm_step_time_s: 0.2,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// What the run summary measures.
pub struct MetricsConfig {
    /// Errors are also reported from this time on, past the start-up transient.
    pub settle_s: f64,
    /// A tool error above this from the settle time on means the run is not tracking:
    /// `mm-record` says so and exits 1, and the recording's `/log` marks the first step past it.
    /// Closed-loop and kinematic runs only: arm-only and platform-only do not track the task.
    pub max_error_after_settle_m: f64,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig {
            settle_s: 1.0,
            max_error_after_settle_m: 0.05,
        }
    }
}

/// How a run is written to MCAP. Part of the scenario because it shapes the file's bytes,
/// which must be a function of the scenario and the rule bases alone.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordingConfig {
    /// Arm-rate steps per message on the arm-rate channels (see schemas/mm/v1/recording.proto).
    /// 1, the default, gives one message per controller step at that step's time, which a
    /// viewer plots as it is; larger blocks make smaller files that a viewer cannot plot per
    /// step (a message path indexes the block, not the step).
    pub arm_steps_per_message: u32,
    /// Foxglove channels (/tf, /viz/*, the target) are written at this period.
    pub visual_period_nanos: u64,
    /// The robot model on /scene and the paths on /paths/* are written at this period.
    pub scene_period_nanos: u64,
    /// The paths gain a pose at this period (a path message holds all poses so far).
    pub path_sample_period_nanos: u64,
    /// A path keeps at most this many of its latest poses, so that long runs do not write
    /// ever-growing path messages.
    pub path_max_poses: u32,
    /// A full state snapshot on /snapshot at this period (replay can start at any of them).
    pub snapshot_period_nanos: u64,
    /// A chunk is closed at least this often in simulated time, so a crash loses at most this
    /// much of the run.
    pub chunk_period_nanos: u64,
    /// zstd level of the chunks: -7 .. -1 are its fast levels, 1 .. 19 trade speed for size.
    /// -5 keeps recording within 1.5x the bare run (level 1 costs about 1.6x) for 10 % more bytes.
    pub zstd_level: i32,
}

impl Default for RecordingConfig {
    fn default() -> Self {
        RecordingConfig {
            arm_steps_per_message: 1,
            visual_period_nanos: 20_000_000,
            scene_period_nanos: 500_000_000,
            path_sample_period_nanos: 100_000_000,
            path_max_poses: 1000,
            snapshot_period_nanos: 1_000_000_000,
            chunk_period_nanos: 1_000_000_000,
            zstd_level: -5,
        }
    }
}

/// A rule base as loaded: where it came from, its text (to be stored in recordings), the
/// parsed block and its compiled engine.
#[derive(Debug, Clone)]
pub struct RuleBase {
    /// Where it came from (a file, or `file:attachment` inside a recording).
    pub origin: PathBuf,
    /// The FCL text as read.
    pub text: String,
    /// It parsed.
    pub block: FunctionBlock,
    /// It compiled.
    pub engine: Engine,
}

impl RuleBase {
    /// Parses and compiles FCL text; `origin` names it in errors.
    pub fn parse(text: String, origin: PathBuf) -> Result<Self> {
        let block = fcl::parse(&text, &origin)?;
        let engine = Engine::new(&block, &origin)?;
        Ok(RuleBase {
            origin,
            text,
            block,
            engine,
        })
    }

    /// Reads, parses and compiles an FCL file.
    pub fn read(path: &Path) -> Result<Self> {
        let text = crate::error::read_text(path)?;
        Self::parse(text, path.to_path_buf())
    }

    /// Refuses a rule base the precompensator cannot run (inputs `e`, `de`; output `m`),
    /// the same way in every tool that takes one.
    pub(crate) fn expect_precompensator(&self) -> Result<()> {
        self.expect_signature(&["e", "de"], &["m"], "precompensator")
    }

    /// Refuses a rule base the platform controller cannot run (inputs `rho`, `theta`;
    /// output `gamma`).
    pub(crate) fn expect_platform(&self) -> Result<()> {
        self.expect_signature(&["rho", "theta"], &["gamma"], "platform")
    }

    /// Checks the variable names a controller expects, so a wrong file fails at load.
    fn expect_signature(&self, inputs: &[&str], outputs: &[&str], role: &str) -> Result<()> {
        let names = |v: Vec<&str>| v.join(", ");
        let got_in: Vec<&str> = self.block.inputs.iter().map(|v| v.name.as_str()).collect();
        let got_out: Vec<&str> = self.block.outputs.iter().map(|v| v.name.as_str()).collect();
        let same = |a: &[&str], b: &[&str]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.eq_ignore_ascii_case(y))
        };
        if !same(&got_in, inputs) || !same(&got_out, outputs) {
            return Err(Error::invalid(
                &self.origin,
                "FUNCTION_BLOCK",
                format!(
                    "a {role} rule base needs inputs ({}) and outputs ({}), this one has ({}) and ({})",
                    names(inputs.to_vec()),
                    names(outputs.to_vec()),
                    names(got_in),
                    names(got_out)
                ),
            ));
        }
        Ok(())
    }
}

/// A validated scenario with its rule bases loaded: everything a run needs.
#[derive(Debug, Clone)]
pub struct LoadedScenario {
    /// The file it came from; `<default>` for the built-in scenario.
    pub origin: PathBuf,
    /// The validated scenario.
    pub scenario: Scenario,
    /// The precompensator's rule base.
    pub precompensator_rules: RuleBase,
    /// The platform controller's rule base.
    pub platform_rules: RuleBase,
    /// A `samples` task's path, as read (from its CSV file or a recording's own copy).
    pub samples: Option<SampledPath>,
}

/// A `samples` task's CSV as loaded: where it came from, its text (to be stored in
/// recordings, as rule bases are) and the spline through it.
#[derive(Debug, Clone)]
pub struct SampledPath {
    /// Where it came from (a file, or `file:attachment` inside a recording).
    pub origin: PathBuf,
    /// The CSV text as read.
    pub text: String,
    /// The spline through its rows.
    pub spline: crate::model::trajectory::Samples,
}

/// The columns a sampled path's CSV must have (others are ignored).
pub(crate) const SAMPLES_COLUMNS: [&str; 4] = ["t_s", "x_m", "y_m", "z_m"];

/// Fewest rows of a sampled path: a cubic needs four points to be more than a parabola.
pub(crate) const MIN_SAMPLES: usize = 4;

impl SampledPath {
    /// Parses CSV text with the header `t_s,x_m,y_m,z_m` (in any order, other columns
    /// ignored): times strictly increasing, every number finite, at least `MIN_SAMPLES` rows.
    /// Errors name `origin`, the line and the column.
    pub fn parse(text: String, origin: PathBuf) -> Result<Self> {
        let at = |line: usize, column: usize, message: String| Error::Parse {
            path: origin.clone(),
            line,
            column,
            message,
        };
        let mut lines = text
            .trim_start_matches('\u{feff}')
            .lines()
            .enumerate()
            .map(|(k, l)| (k + 1, l.trim_end_matches('\r')))
            .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
        let Some((header_line, header)) = lines.next() else {
            return Err(at(
                1,
                1,
                format!(
                    "empty; a sampled path needs the header {}",
                    SAMPLES_COLUMNS.join(",")
                ),
            ));
        };
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let mut index = [0usize; 4];
        for (k, want) in SAMPLES_COLUMNS.iter().enumerate() {
            index[k] = names.iter().position(|n| n == want).ok_or_else(|| {
                at(
                    header_line,
                    1,
                    format!(
                        "no column `{want}` in the header ({header:?}); a sampled path needs {}",
                        SAMPLES_COLUMNS.join(",")
                    ),
                )
            })?;
        }
        let mut times_s = Vec::new();
        let mut points_m = Vec::new();
        for (line, row) in lines {
            let cells: Vec<&str> = row.split(',').collect();
            if cells.len() != names.len() {
                return Err(at(
                    line,
                    1,
                    format!("{} fields; the header has {}", cells.len(), names.len()),
                ));
            }
            let v = sample_row(&cells, &index, line, &at)?;
            if let Some(&previous) = times_s.last() {
                if v[0] <= previous {
                    return Err(at(
                        line,
                        column_of(&cells, index[0]),
                        format!("t_s: {} does not increase on the row before ({previous})", v[0]),
                    ));
                }
            }
            times_s.push(v[0]);
            points_m.push([v[1], v[2], v[3]]);
        }
        if times_s.len() < MIN_SAMPLES {
            return Err(at(
                header_line,
                1,
                format!(
                    "{} rows; a sampled path needs at least {MIN_SAMPLES}",
                    times_s.len()
                ),
            ));
        }
        if times_s[times_s.len() - 1] - times_s[0] > 1e7 {
            return Err(at(header_line, 1, "t_s: the path lasts more than 10⁷ s".into()));
        }
        let spline = crate::model::trajectory::Samples::new(&times_s, &points_m);
        Ok(SampledPath { origin, text, spline })
    }
}

/// The 1-based character column where field `k` of a CSV row starts.
fn column_of(cells: &[&str], k: usize) -> usize {
    cells[..k].iter().map(|c| c.chars().count() + 1).sum::<usize>() + 1
}

/// One sampled-path row's `t_s, x_m, y_m, z_m` (in [`SAMPLES_COLUMNS`] order, read from the
/// header's positions `index`): numbers, finite, in range; errors name the line and column.
fn sample_row(
    cells: &[&str],
    index: &[usize; 4],
    line: usize,
    at: &dyn Fn(usize, usize, String) -> Error,
) -> Result<[f64; 4]> {
    let mut v = [0.0f64; 4];
    for k in 0..4 {
        let column = column_of(cells, index[k]);
        let cell = cells[index[k]].trim();
        let x: f64 = cell.parse().map_err(|_| {
            at(
                line,
                column,
                format!("{}: {cell:?} is not a number", SAMPLES_COLUMNS[k]),
            )
        })?;
        if !x.is_finite() {
            return Err(at(
                line,
                column,
                format!("{}: must be finite, got {x}", SAMPLES_COLUMNS[k]),
            ));
        }
        if x.abs() > if k == 0 { 1e9 } else { WORLD_M } {
            return Err(at(
                line,
                column,
                format!("{}: {x} is out of range", SAMPLES_COLUMNS[k]),
            ));
        }
        v[k] = x;
    }
    Ok(v)
}

/// Which rule bases to use instead of the scenario's (command-line overrides).
#[derive(Debug, Clone, Default)]
pub struct RuleOverrides {
    /// `--rules-arm`: another precompensator rule base.
    pub precompensator: Option<PathBuf>,
    /// `--rules-platform`: another platform rule base.
    pub platform: Option<PathBuf>,
}

impl LoadedScenario {
    /// `<name>.mcap` in the working directory, the output when none is named. Only a plain
    /// name qualifies (`crate::fsutil::is_plain_name`): a name with a path in it would
    /// write elsewhere.
    pub fn default_output(&self) -> Result<PathBuf> {
        let name = &self.scenario.name;
        if crate::fsutil::is_plain_name(name) {
            Ok(PathBuf::from(format!("{name}.mcap")))
        } else {
            Err(Error::invalid(
                &self.origin,
                "name",
                format!(
                    "{name:?} is not a plain file name (letters, digits, `.`, `_`, `-`); pass --out to name the recording"
                ),
            ))
        }
    }

    /// The built-in default scenario with the shipped rule bases.
    pub fn default_scenario() -> Result<Self> {
        Self::from_scenario(
            Scenario::default(),
            PathBuf::from("<default>"),
            None,
            &RuleOverrides::default(),
        )
    }

    /// Reads, parses and validates a scenario file, then loads its rule bases (paths in the
    /// file are relative to it; overrides relative to the working directory).
    pub fn load(path: &Path, overrides: &RuleOverrides) -> Result<Self> {
        Self::load_text(path, crate::error::read_text(path)?, overrides)
    }

    /// [`LoadedScenario::load`] of a scenario file's text, read by the caller (which names
    /// the file that pointed to it when it cannot be read).
    pub(crate) fn load_text(path: &Path, text: String, overrides: &RuleOverrides) -> Result<Self> {
        let scenario = parse_scenario(&text, path)?;
        Self::from_scenario(scenario, path.to_path_buf(), path.parent(), overrides)
            .map_err(|e| at_line(e, path, &text))
    }

    /// Validates a scenario and loads its rule bases (relative to `base_dir`, unless overridden).
    pub fn from_scenario(
        scenario: Scenario,
        origin: PathBuf,
        base_dir: Option<&Path>,
        overrides: &RuleOverrides,
    ) -> Result<Self> {
        validate(&scenario, &origin)?;
        let load = |override_path: &Option<PathBuf>,
                    configured: &Option<PathBuf>,
                    field: &str,
                    builtin: &str,
                    builtin_name: &str|
         -> Result<RuleBase> {
            if let Some(p) = override_path {
                return RuleBase::read(p);
            }
            match configured {
                None => RuleBase::parse(builtin.to_string(), PathBuf::from(builtin_name)),
                Some(p) => {
                    let resolved = match base_dir {
                        Some(dir) if p.is_relative() => dir.join(p),
                        _ => p.clone(),
                    };
                    let text = crate::error::read_referenced(&resolved, &origin, field, "rule base")?;
                    RuleBase::parse(text, resolved)
                }
            }
        };
        let precompensator_rules = load(
            &overrides.precompensator,
            &scenario.precompensator.rules,
            "precompensator.rules",
            DEFAULT_PRECOMPENSATOR_FCL,
            "fixtures/rulebases/precompensator.fcl",
        )?;
        let platform_rules = load(
            &overrides.platform,
            &scenario.platform_controller.rules,
            "platform_controller.rules",
            DEFAULT_PLATFORM_FCL,
            "fixtures/rulebases/platform.fcl",
        )?;
        let samples = match (&scenario.task.file, scenario.task.kind()) {
            (Some(p), TaskKind::Samples) => {
                let resolved = match base_dir {
                    Some(dir) if p.is_relative() => dir.join(p),
                    _ => p.clone(),
                };
                let text = crate::error::read_referenced(&resolved, &origin, "task.file", "sampled path")?;
                Some(SampledPath::parse(text, resolved)?)
            }
            _ => None,
        };
        let loaded = Self::assemble(scenario, origin, precompensator_rules, platform_rules, samples)?;
        // A recording is what happened and replays as it is; a new run must be possible.
        check_feasible(&loaded)?;
        Ok(loaded)
    }

    /// A scenario with rule bases (and sampled path) already in hand (a recording's own):
    /// its paths are not read.
    pub(crate) fn from_parts(
        scenario: Scenario,
        origin: PathBuf,
        precompensator_rules: RuleBase,
        platform_rules: RuleBase,
        samples: Option<SampledPath>,
    ) -> Result<Self> {
        validate(&scenario, &origin)?;
        Self::assemble(scenario, origin, precompensator_rules, platform_rules, samples)
    }

    /// A validated scenario with its rule bases, once they have the variables the
    /// controllers read and the trajectory can be built and starts where the arm reaches.
    fn assemble(
        scenario: Scenario,
        origin: PathBuf,
        precompensator_rules: RuleBase,
        platform_rules: RuleBase,
        samples: Option<SampledPath>,
    ) -> Result<Self> {
        precompensator_rules.expect_precompensator()?;
        platform_rules.expect_platform()?;
        if scenario.task.kind() == TaskKind::Samples && samples.is_none() {
            return Err(Error::invalid(
                &origin,
                "task.file",
                "the sampled path is missing",
            ));
        }
        let loaded = LoadedScenario {
            origin,
            scenario,
            precompensator_rules,
            platform_rules,
            samples,
        };
        build_trajectory(&loaded.scenario.task, loaded.samples.as_ref(), &loaded.origin)?;
        validate_reach(
            &Checker {
                origin: &loaded.origin,
            },
            &loaded,
        )?;
        Ok(loaded)
    }

    /// The same experiment moved on the floor: turned by `turn_rad` about the world's z axis,
    /// then shifted by `shift_m`; the task (its points, a circle's start angle, a sampled
    /// path's rows) and the start heading move together, so the physics must not notice
    /// (ARCHITECTURE.md, "The network's form").
    pub fn moved_on_floor(&self, turn_rad: f64, shift_m: [f64; 2]) -> LoadedScenario {
        let (sin, cos) = crate::math::sin_cos(turn_rad);
        let point = |p: [f64; 3]| {
            [
                cos * p[0] - sin * p[1] + shift_m[0],
                sin * p[0] + cos * p[1] + shift_m[1],
                p[2],
            ]
        };
        let mut moved = self.clone();
        let t = &mut moved.scenario.task;
        match t.kind() {
            TaskKind::Line => {
                t.start_m = Some(point(self.scenario.task.start_m()));
                t.goal_m = Some(point(self.scenario.task.goal_m()));
            }
            TaskKind::Circle => {
                t.center_m = t.center_m.map(point);
                t.start_angle_rad = Some(t.start_angle_rad.unwrap_or(0.0) + turn_rad);
            }
            TaskKind::Waypoints => {
                t.points_m = t.points_m.as_ref().map(|p| p.iter().map(|&x| point(x)).collect())
            }
            TaskKind::Samples => {}
        }
        moved.scenario.initial.heading_rad += turn_rad;
        if let Some(path) = &self.samples {
            let (times_s, points_m) = path.spline.rows();
            let points_m: Vec<[f64; 3]> = points_m.iter().map(|&p| point(p)).collect();
            let mut text = String::from("t_s,x_m,y_m,z_m\n");
            for (t, p) in times_s.iter().zip(&points_m) {
                text.push_str(&format!("{t},{},{},{}\n", p[0], p[1], p[2]));
            }
            moved.samples = Some(SampledPath {
                origin: path.origin.clone(),
                spline: crate::model::trajectory::Samples::new(times_s, &points_m),
                text,
            });
        }
        moved
    }

    /// X_E(t) of the task. A scenario changed after loading must still be valid.
    pub fn trajectory(&self) -> Trajectory {
        build_trajectory(&self.scenario.task, self.samples.as_ref(), &self.origin)
            .expect("validated when loaded: the task builds")
    }
}

/// The trajectory a validated `[task]` table describes; a waypoint corner that cannot be
/// rounded is the one error left to find here.
pub(crate) fn build_trajectory(
    task: &Task,
    samples: Option<&SampledPath>,
    origin: &Path,
) -> Result<Trajectory> {
    use crate::model::trajectory as tr;
    Ok(match task.kind() {
        TaskKind::Line => Trajectory::Line(tr::Line {
            start_m: task.start_m(),
            goal_m: task.goal_m(),
            move_duration_s: task.move_duration_s(),
        }),
        TaskKind::Circle => Trajectory::Circle(tr::Circle::new(
            task.center_m.unwrap_or_default(),
            task.radius_m.unwrap_or(1.0),
            task.period_s.unwrap_or(1.0),
            task.turns.unwrap_or(1.0),
            task.start_angle_rad.unwrap_or(0.0),
        )),
        TaskKind::Waypoints => {
            let points = task.points_m.clone().unwrap_or_default();
            let corner_field = if task.corner_radius_m.is_some() {
                "task.corner_radius_m"
            } else {
                "task.points_m"
            };
            Trajectory::Waypoints(
                tr::Waypoints::new(
                    &points,
                    task.speed_mps.unwrap_or(1.0),
                    task.corner_radius_m.unwrap_or(0.0),
                )
                .map_err(|e| {
                    Error::invalid(
                        origin,
                        if e.message.contains("equal") {
                            "task.points_m".to_string()
                        } else {
                            corner_field.to_string()
                        },
                        format!("waypoint {} {:?}: {}", e.waypoint, points[e.waypoint], e.message),
                    )
                })?,
            )
        }
        TaskKind::Samples => Trajectory::Samples(
            samples
                .ok_or_else(|| Error::invalid(origin, "task.file", "the sampled path is missing"))?
                .spline
                .clone(),
        ),
    })
}

/// Parses scenario TOML; syntax errors and unknown keys name the line and column.
pub fn parse_scenario(text: &str, path: &Path) -> Result<Scenario> {
    crate::error::parse_toml(text, path)
}

/// A scenario as a recording stores it. Recordings write every key, so a key missing from one
/// was made by a program from before the key existed, and gets that program's behaviour, not
/// today's default: no posture preference (`network.posture_time_s` = 0), the `turn-and-drive`
/// platform mapping, and a start heading along the task's line (issue 10 changed all three),
/// and the chapter's multiplicative network form (`network.form`, issue 28).
pub(crate) fn parse_recorded_scenario(text: &str, path: &Path) -> Result<Scenario> {
    // Errors are reported against the text as written.
    let scenario = parse_scenario(text, path)?;
    let Ok(mut table) = text.parse::<toml::Table>() else {
        return Ok(scenario);
    };
    let mut changed = false;
    let mut default_in = |section: &str, key: &str, value: toml::Value| {
        if let Some(toml::Value::Table(t)) = table.get_mut(section) {
            if !t.contains_key(key) {
                t.insert(key.into(), value);
                changed = true;
            }
        }
    };
    default_in("network", "posture_time_s", toml::Value::Float(0.0));
    default_in("network", "form", toml::Value::String("chapter".into()));
    default_in(
        "platform_controller",
        "mapping",
        toml::Value::String("turn-and-drive".into()),
    );
    // Recordings from before issue 20 hold lines only.
    let [x0, y0, _] = scenario.task.start_m();
    let [x1, y1, _] = scenario.task.goal_m();
    default_in(
        "initial",
        "heading_rad",
        toml::Value::Float(crate::math::atan2(y1 - y0, x1 - x0)),
    );
    if !changed {
        return Ok(scenario);
    }
    crate::error::parse_toml(&toml::to_string(&table).expect("a parsed table serialises"), path)
}

/// Every scenario, with all defaults written out: what a recording stores.
pub fn to_toml(scenario: &Scenario) -> String {
    let mut written = scenario.clone();
    written.task = scenario.task.written_out();
    toml::to_string(&written).expect("a scenario always serialises")
}

struct Checker<'a> {
    origin: &'a Path,
}

impl Checker<'_> {
    fn err(&self, field: &str, message: String) -> Error {
        Error::invalid(self.origin, field, message)
    }

    fn finite(&self, field: &str, v: f64) -> Result<f64> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be a finite number, got {v}")))
        }
    }

    fn positive(&self, field: &str, v: f64) -> Result<()> {
        if self.finite(field, v)? > 0.0 {
            Ok(())
        } else {
            Err(self.err(field, format!("must be positive, got {v}")))
        }
    }

    /// A period the simulation can keep exactly: a positive multiple of the arm period.
    fn multiple_of_arm_period(&self, field: &str, period_nanos: u64, arm_period_nanos: u64) -> Result<()> {
        if period_nanos == 0 || period_nanos % arm_period_nanos != 0 {
            return Err(self.err(
                field,
                format!("must be a positive multiple of timing.arm_period_nanos ({arm_period_nanos})"),
            ));
        }
        Ok(())
    }

    /// A value within the physically meaningful `[lo, hi]` (which also keeps every product
    /// the simulation forms of them finite: ARCHITECTURE.md, "Finite numbers").
    fn within(&self, field: &str, v: f64, lo: f64, hi: f64) -> Result<()> {
        if self.finite(field, v)? >= lo && v <= hi {
            Ok(())
        } else {
            Err(self.err(
                field,
                format!(
                    "must be between {} and {}, got {}",
                    readable(lo),
                    readable(hi),
                    readable(v)
                ),
            ))
        }
    }

    /// [`Checker::within`] for each element.
    fn within_each<const N: usize>(&self, field: &str, v: &[f64; N], lo: f64, hi: f64) -> Result<()> {
        for (i, x) in v.iter().enumerate() {
            self.within(&format!("{field}[{i}]"), *x, lo, hi)?;
        }
        Ok(())
    }
}

/// A bound as a reader writes it: plain from 0.001 to 10⁶, scientific beyond.
fn readable(x: f64) -> String {
    if x == 0.0 || (1e-3..1e6).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// Positions in the world: a kilometre either way is far more than any shop floor.
const WORLD_M: f64 = 1e3;
/// The smallest positive length, mass, gain or time accepted: below it the dynamics are
/// singular in all but name.
const TINY: f64 = 1e-6;

/// Every field in a physically meaningful range, in file order: the first problem is the
/// one reported.
fn validate(s: &Scenario, origin: &Path) -> Result<()> {
    let c = Checker { origin };
    validate_timing(&c, s)?;
    validate_task(&c, s)?;
    validate_plant(&c, s)?;
    validate_controllers(&c, s)?;
    validate_recording(&c, s)
}

/// Shortest arm period a scenario may ask for.
pub(crate) const MIN_ARM_PERIOD_NANOS: u64 = 10_000;

/// Most arm steps one run may take: about 15 s of simulation on one core and a 6 GB recording.
pub(crate) const MAX_ARM_STEPS: f64 = 1e7;

/// Periods, duration and epoch.
fn validate_timing(c: &Checker, s: &Scenario) -> Result<()> {
    let t = &s.timing;
    c.positive("timing.duration_s", t.duration_s)?;
    // 10 µs to 1 s: finer steps than 100 kHz are no arm controller's, and a 1 ns step (a fuzz
    // finding) turned 20 s into 2·10¹⁰ steps, hours of simulation that looked like a hang.
    if !(MIN_ARM_PERIOD_NANOS..=1_000_000_000).contains(&t.arm_period_nanos) {
        return Err(c.err(
            "timing.arm_period_nanos",
            format!(
                "must be between {MIN_ARM_PERIOD_NANOS} and 1000000000, got {}",
                t.arm_period_nanos
            ),
        ));
    }
    c.multiple_of_arm_period(
        "timing.coordinator_period_nanos",
        t.coordinator_period_nanos,
        t.arm_period_nanos,
    )?;
    if t.epoch_nanos == 0 {
        return Err(c.err(
            "timing.epoch_nanos",
            "must not be 0 (Foxglove treats 0 as no time)".into(),
        ));
    }
    let steps = t.duration_s * 1e9 / t.arm_period_nanos as f64;
    if steps > MAX_ARM_STEPS {
        return Err(c.err(
            "timing.duration_s",
            format!("{steps:.3e} arm steps; a run may have at most {MAX_ARM_STEPS:e} (2.8 h at 1 kHz)"),
        ));
    }
    Ok(())
}

/// The trajectory's keys (its kind's only, the required ones present, each in range) and the
/// start pose.
fn validate_task(c: &Checker, s: &Scenario) -> Result<()> {
    let t = &s.task;
    let kind = t.kind();
    for key in t.given() {
        if !kind.keys().contains(&key) {
            let owner = [
                TaskKind::Line,
                TaskKind::Circle,
                TaskKind::Waypoints,
                TaskKind::Samples,
            ]
            .into_iter()
            .find(|k| k.keys().contains(&key))
            .map_or("", TaskKind::name);
            return Err(c.err(
                &format!("task.{key}"),
                format!(
                    "is a key of a {owner}, not of a {} (whose keys are {})",
                    kind.name(),
                    kind.keys().join(", ")
                ),
            ));
        }
    }
    let required = |key: &str, present: bool| {
        if present {
            Ok(())
        } else {
            Err(c.err(&format!("task.{key}"), format!("a {} needs it", kind.name())))
        }
    };
    match kind {
        TaskKind::Line => {
            c.within_each("task.start_m", &t.start_m(), -WORLD_M, WORLD_M)?;
            c.within_each("task.goal_m", &t.goal_m(), -WORLD_M, WORLD_M)?;
            c.within("task.move_duration_s", t.move_duration_s(), 0.0, 1e7)?;
        }
        TaskKind::Circle => validate_circle(c, t, &required)?,
        TaskKind::Waypoints => validate_waypoints(c, t, &required)?,
        TaskKind::Samples => required("file", t.file.is_some())?,
    }
    c.within("initial.reach_m", s.initial.reach_m, TINY, 100.0)?;
    c.within("initial.arm_yaw_rad", s.initial.arm_yaw_rad, -100.0, 100.0)?;
    c.within("initial.heading_rad", s.initial.heading_rad, -100.0, 100.0)?;
    Ok(())
}

/// A circle's centre, radius, period, turns and start angle.
fn validate_circle(c: &Checker, t: &Task, required: &dyn Fn(&str, bool) -> Result<()>) -> Result<()> {
    required("center_m", t.center_m.is_some())?;
    required("radius_m", t.radius_m.is_some())?;
    required("period_s", t.period_s.is_some())?;
    c.within_each(
        "task.center_m",
        &t.center_m.unwrap_or_default(),
        -WORLD_M,
        WORLD_M,
    )?;
    let radius_m = t.radius_m.unwrap_or_default();
    c.positive("task.radius_m", radius_m)?;
    c.within("task.radius_m", radius_m, TINY, WORLD_M)?;
    let period_s = c.finite("task.period_s", t.period_s.unwrap_or_default())?;
    if period_s.abs() < 1e-3 || period_s.abs() > 1e7 {
        return Err(c.err(
            "task.period_s",
            format!("must be 0.001 to 10⁷ s either way (negative turns clockwise), got {period_s}"),
        ));
    }
    let turns = t.turns.unwrap_or(1.0);
    c.positive("task.turns", turns)?;
    if turns * period_s.abs() > 1e7 {
        return Err(c.err("task.turns", format!("{turns} turns last more than 10⁷ s")));
    }
    c.within(
        "task.start_angle_rad",
        t.start_angle_rad.unwrap_or(0.0),
        -100.0,
        100.0,
    )?;
    Ok(())
}

/// A waypoint path's points (at least two, no two equal in a row), speed, corner radius and
/// duration.
fn validate_waypoints(c: &Checker, t: &Task, required: &dyn Fn(&str, bool) -> Result<()>) -> Result<()> {
    required("points_m", t.points_m.is_some())?;
    required("speed_mps", t.speed_mps.is_some())?;
    let points = t.points_m.as_deref().unwrap_or_default();
    if points.len() < 2 {
        return Err(c.err(
            "task.points_m",
            format!("has {} point(s); a path needs at least 2", points.len()),
        ));
    }
    for (k, p) in points.iter().enumerate() {
        c.within_each(&format!("task.points_m[{k}]"), p, -WORLD_M, WORLD_M)?;
        if k > 0 && points[k - 1] == *p {
            return Err(c.err(
                &format!("task.points_m[{k}]"),
                format!("{p:?} equals the point before it (two equal consecutive waypoints)"),
            ));
        }
    }
    let speed_mps = t.speed_mps.unwrap_or_default();
    c.positive("task.speed_mps", speed_mps)?;
    c.within("task.speed_mps", speed_mps, TINY, 1e3)?;
    c.within(
        "task.corner_radius_m",
        t.corner_radius_m.unwrap_or(0.0),
        0.0,
        WORLD_M,
    )?;
    let length_m: f64 = points
        .windows(2)
        .map(|w| crate::model::trajectory::norm_m(std::array::from_fn(|i| w[1][i] - w[0][i])))
        .sum();
    if length_m / speed_mps > 1e7 {
        return Err(c.err(
            "task.speed_mps",
            "the path lasts more than 10⁷ s at this speed".into(),
        ));
    }
    Ok(())
}

/// The arm's and the platform's physical parameters.
fn validate_plant(c: &Checker, s: &Scenario) -> Result<()> {
    let a = &s.arm;
    // Ranges wide enough for any arm a lab builds (links of 1 mm to 100 m, masses of 1 mg
    // to 100 t), narrow enough that M(q), its inverse and the torques stay finite.
    c.within_each("arm.link_lengths_m", &a.link_lengths_m, 1e-3, 100.0)?;
    c.within_each("arm.link_masses_kg", &a.link_masses_kg, TINY, 1e5)?;
    c.within("arm.link1_radius_m", a.link1_radius_m, 1e-4, 10.0)?;
    c.within_each(
        "arm.viscous_friction_nms_per_rad",
        &a.viscous_friction_nms_per_rad,
        0.0,
        1e4,
    )?;
    c.within_each("arm.coulomb_friction_nm", &a.coulomb_friction_nm, 0.0, 1e4)?;
    c.within(
        "arm.coulomb_smoothing_rad_per_s",
        a.coulomb_smoothing_rad_per_s,
        TINY,
        1e3,
    )?;
    c.within("arm.gravity_mps2", a.gravity_mps2, 0.0, 100.0)?;
    c.within("arm.payload_kg", a.payload_kg, 0.0, 1e5)?;
    c.within(
        "arm.plant_viscous_friction_factor",
        a.plant_viscous_friction_factor,
        0.0,
        1e3,
    )?;
    if let Some(coulomb) = &a.plant_coulomb_friction_nm {
        c.within_each("arm.plant_coulomb_friction_nm", coulomb, 0.0, 1e4)?;
    }
    let p = &s.platform;
    c.within("platform.wheel_radius_m", p.wheel_radius_m, 1e-3, 10.0)?;
    c.within("platform.half_track_m", p.half_track_m, 1e-3, 100.0)?;
    // B must lie off the axle: steering it divides by d (its sideways motion is ω d), so
    // d = 0 made the run NaN at its first step. 1 mm, like the other lengths here.
    c.within(
        "platform.control_point_offset_m",
        p.control_point_offset_m,
        1e-3,
        100.0,
    )?;
    c.within(
        "platform.wheel_speed_limit_rad_per_s",
        p.wheel_speed_limit_rad_per_s,
        TINY,
        1e4,
    )?;
    Ok(())
}

/// PID, precompensator, platform controller, network, metrics, coordination.
fn validate_controllers(c: &Checker, s: &Scenario) -> Result<()> {
    // Poles from 1 mrad/s to 10⁴ rad/s: the arm period (≥ 1 ns) resolves them all.
    c.within("pid.beta_rad_per_s", s.pid.beta_rad_per_s, 1e-3, 1e4)?;
    if c.finite("pid.pole_ratio", s.pid.pole_ratio)? <= 1.0 {
        return Err(c.err(
            "pid.pole_ratio",
            format!("must be greater than 1 (eq. 27), got {}", s.pid.pole_ratio),
        ));
    }
    c.within("pid.pole_ratio", s.pid.pole_ratio, 1.0, 1e3)?;
    c.within_each("pid.torque_limit_nm", &s.pid.torque_limit_nm, TINY, 1e6)?;
    let pc = &s.precompensator;
    c.within_each("precompensator.error_scale_rad", &pc.error_scale_rad, TINY, 1e3)?;
    c.within_each(
        "precompensator.delta_error_scale_rad",
        &pc.delta_error_scale_rad,
        TINY,
        1e3,
    )?;
    c.within_each("precompensator.output_scale_rad", &pc.output_scale_rad, 0.0, 1e3)?;
    let pl = &s.platform_controller;
    let n = &s.network;
    // Learning rates reach down to 1e-9 (the default floor of the adaptive rate).
    for (field, v, lo, hi) in [
        ("platform_controller.reach_time_s", pl.reach_time_s, TINY, 1e6),
        (
            "platform_controller.steering_time_s",
            pl.steering_time_s,
            TINY,
            1e6,
        ),
        ("platform_controller.max_speed_mps", pl.max_speed_mps, TINY, 1e3),
        ("network.learning_rate", n.learning_rate, 1e-15, 1e6),
        ("network.rate_increase", n.rate_increase, TINY, 1e3),
        ("network.rate_decrease", n.rate_decrease, TINY, 1e3),
        ("network.rate_min", n.rate_min, 1e-15, 1e6),
        ("network.rate_max", n.rate_max, 1e-15, 1e6),
    ] {
        c.within(field, v, lo, hi)?;
    }
    if n.rate_min > n.rate_max {
        return Err(c.err(
            "network.rate_min",
            format!("must not exceed network.rate_max ({})", n.rate_max),
        ));
    }
    c.within("network.tolerance_m", n.tolerance_m, 0.0, 1.0)?;
    c.within("network.lm_damping", n.lm_damping, 0.0, 1e12)?;
    c.within("metrics.settle_s", s.metrics.settle_s, 0.0, 1e7)?;
    let limit_m = s.metrics.max_error_after_settle_m;
    if !(limit_m.is_finite() && limit_m > 0.0 && limit_m <= 1e3) {
        return Err(c.err(
            "metrics.max_error_after_settle_m",
            format!("must be positive, finite and at most 1000 (metres), got {limit_m}"),
        ));
    }
    c.within_each(
        "coordination.arm_step_rad",
        &s.coordination.arm_step_rad,
        -100.0,
        100.0,
    )?;
    c.within(
        "coordination.arm_step_time_s",
        s.coordination.arm_step_time_s,
        0.0,
        1e7,
    )?;
    Ok(())
}

/// What shapes the file's bytes.
fn validate_recording(c: &Checker, s: &Scenario) -> Result<()> {
    let r = &s.recording;
    if r.arm_steps_per_message == 0 || r.arm_steps_per_message > 100_000 {
        return Err(c.err(
            "recording.arm_steps_per_message",
            format!("must be 1 to 100000, got {}", r.arm_steps_per_message),
        ));
    }
    for (field, v) in [
        ("recording.visual_period_nanos", r.visual_period_nanos),
        ("recording.scene_period_nanos", r.scene_period_nanos),
        ("recording.path_sample_period_nanos", r.path_sample_period_nanos),
        ("recording.snapshot_period_nanos", r.snapshot_period_nanos),
        ("recording.chunk_period_nanos", r.chunk_period_nanos),
    ] {
        c.multiple_of_arm_period(field, v, s.timing.arm_period_nanos)?;
    }
    if r.path_max_poses == 0 {
        return Err(c.err("recording.path_max_poses", "must be at least 1".into()));
    }
    if !(-7..=19).contains(&r.zstd_level) {
        return Err(c.err(
            "recording.zstd_level",
            format!("must be -7 to 19, got {}", r.zstd_level),
        ));
    }
    Ok(())
}

/// The start posture exists: the arm reaches X_E(0) at the start reach.
fn validate_reach(c: &Checker, loaded: &LoadedScenario) -> Result<()> {
    let s = &loaded.scenario;
    let height = loaded.trajectory().position_m(0.0)[2];
    if crate::model::kinematics::arm_pitch_for(
        &s.arm.link_lengths_m,
        s.initial.reach_m,
        height,
        s.initial.elbow_up,
    )
    .is_none()
    {
        return Err(c.err(
            "initial.reach_m",
            format!(
                "the arm cannot reach {} m out at height {height} m with links {:?}",
                s.initial.reach_m, s.arm.link_lengths_m
            ),
        ));
    }
    Ok(())
}

/// Refuses a trajectory the platform and arm cannot follow (issue 20), with the numbers:
/// a path that outruns the platform's speed plus what the arm's reach can add, or a height
/// the arm cannot reach. A path that is only demanding (tight curves the platform cannot
/// follow, so the arm takes them) runs. Modes without the network do not track the task.
fn check_feasible(loaded: &LoadedScenario) -> Result<()> {
    let s = &loaded.scenario;
    // The line keeps its behaviour (issue 20: "today's task, unchanged"): one too fast to
    // follow runs and is reported as not tracking (exit 1), as it always was.
    if !s.coordination.mode.has_network() || s.task.kind() == TaskKind::Line {
        return Ok(());
    }
    let c = Checker {
        origin: &loaded.origin,
    };
    let trajectory = loaded.trajectory();
    let field = match s.task.kind() {
        TaskKind::Line => "task.move_duration_s",
        TaskKind::Circle => "task.period_s",
        TaskKind::Waypoints => "task.speed_mps",
        TaskKind::Samples => "task.file",
    };
    let [l1, l2, l3] = s.arm.link_lengths_m;
    let (low_m, high_m) = trajectory.height_range_m();
    let (floor_m, ceiling_m) = (l1 - (l2 + l3), l1 + (l2 + l3));
    if low_m <= floor_m || high_m >= ceiling_m {
        let (which, z) = if low_m <= floor_m {
            ("lowest", low_m)
        } else {
            ("highest", high_m)
        };
        return Err(c.err(
            field,
            format!(
                "the path's {which} point is at z = {z:.4} m; the arm (shoulder at {l1} m, links {l2} + {l3} m) reaches only between {floor_m:.4} and {ceiling_m:.4} m"
            ),
        ));
    }
    // The platform carries B at most max_speed_mps; the tool stays within the arm's reach
    // of B, so over a window it can gain at most twice the reach on B.
    let speed_mps = s.platform_controller.max_speed_mps;
    let reach_m = l2 + l3;
    if let Some((t0_s, window_s, distance_m)) = trajectory.outruns(speed_mps, 2.0 * reach_m) {
        return Err(c.err(
            field,
            format!(
                "the tool moves {distance_m:.3} m in {window_s:.3} s from t = {t0_s:.3} s ({:.3} m/s); the platform carries B at most {speed_mps} m/s (platform_controller.max_speed_mps: {:.3} m then) and the arm's reach adds at most 2 × {reach_m} m",
                distance_m / window_s,
                speed_mps * window_s
            ),
        ));
    }
    Ok(())
}

/// A validation error of the file `path` (text `text`) with the line of its field, so that a
/// refusal reads `file:line:column: field: why`; other errors as they are.
pub(crate) fn at_line(e: Error, path: &Path, text: &str) -> Error {
    match e {
        Error::Invalid {
            path: p,
            field,
            message,
        } if p == path => match locate_field(text, &field) {
            Some((line, column)) => Error::Parse {
                path: p,
                line,
                column,
                message: format!("{field}: {message}"),
            },
            None => Error::Invalid {
                path: p,
                field,
                message,
            },
        },
        e => e,
    }
}

/// Where a dotted field (`task.points_m[2]`, `network.form`) is written in a TOML text:
/// 1-based line and column of its key, or of its section when the key is not written there
/// (a default the validation refused). `None` when neither is in the text.
pub(crate) fn locate_field(text: &str, field: &str) -> Option<(usize, usize)> {
    let doc = toml_edit::ImDocument::parse(text).ok()?;
    let path: Vec<&str> = field.split('.').collect();
    let mut table: &dyn toml_edit::TableLike = doc.as_table();
    let mut found: Option<std::ops::Range<usize>> = None;
    for part in path {
        let name = part.split('[').next().unwrap_or(part);
        let Some(key) = table.key(name) else { break };
        found = key.span().or(found);
        match table.get(name) {
            Some(item) => match item.as_table_like() {
                Some(t) => {
                    if let Some(span) = item.span() {
                        found = Some(span);
                    }
                    table = t;
                }
                None => break,
            },
            None => break,
        }
    }
    found.map(|span| crate::error::line_column(text, span.start))
}
