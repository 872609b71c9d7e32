//! Scenarios: one TOML file per experiment, every field optional with a default, unknown keys
//! rejected. The default is the chapter's §7 run: the end effector from P1 (1, 1, 0.2) to
//! P2 (5, 5, 0.5) along a straight line at uniform speed.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::control::{NetworkConfig, PidConfig, PlatformControllerConfig, PrecompensatorConfig};
use crate::fuzzy::{fcl, Engine, FunctionBlock};
use crate::model::{ArmParams, PlatformParams, Trajectory};

mod load;
mod samples;
mod validate;

pub(crate) use load::parse_recorded_scenario;
pub use load::{parse_scenario, to_toml};
pub use samples::SampledPath;
pub(crate) use validate::at_line;

/// The shipped hand-designed rule bases, compiled in so that the default scenario needs no
/// files.
pub const DEFAULT_PRECOMPENSATOR_FCL: &str = include_str!("../../fixtures/rulebases/precompensator.fcl");
/// The shipped hand-designed platform rule base (the default).
pub const DEFAULT_PLATFORM_FCL: &str = include_str!("../../fixtures/rulebases/platform.fcl");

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

/// Which rule bases to use instead of the scenario's (command-line overrides).
#[derive(Debug, Clone, Default)]
pub struct RuleOverrides {
    /// `--rules-arm`: another precompensator rule base.
    pub precompensator: Option<PathBuf>,
    /// `--rules-platform`: another platform rule base.
    pub platform: Option<PathBuf>,
}
