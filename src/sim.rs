//! The multi-rate simulation of a scenario: plant and joint controllers at the arm period,
//! network and platform controller at the coordinator period (ARCHITECTURE.md, "The data path").
//!
//! Per arm tick n (time t = n·dt):
//! 1. on coordinator ticks, the network reads the measured state and the desired end-effector
//!    position one coordinator period ahead and produces the references for then; the platform
//!    controller turns the B reference into wheel speeds held until the next coordinator tick;
//! 2. each joint's reference θd moves linearly from the previous coordinator reference to the
//!    new one (θ̇d is that slope), so the PID sees a continuous ramp, not a staircase;
//! 3. per joint, the precompensator makes θc and the PID the torque;
//! 4. the arm is integrated by RK4 and the platform by its odometry over dt.
//!
//! Time is integer nanoseconds (ARCHITECTURE.md, "Determinism"); seconds are derived from it, never summed.

use crate::math::Bounded;
use nalgebra::Vector3;

use crate::control::network::{CoordinatedReference, NetworkForm, NetworkPosture};
use crate::control::{
    Network, NetworkInput, NetworkOutput, Pid, PidGains, PidInput, PidOutput, PlatformControlInput,
    PlatformControlOutput, PlatformController, Precompensator, PrecompensatorInput, PrecompensatorOutput,
};
use crate::math::on_turn_of_rad;
use crate::model::kinematics::{arm_pitch_for, arm_reach_and_height_m, world_from_tool_m};
use crate::model::{ArmDynamics, ArmState, PlatformParams, PlatformState, Trajectory, WheelSpeeds};
use crate::scenario::{CoordinationMode, LoadedScenario, Scenario};

/// Everything about the plant at one instant, as a later recording stores it: per joint q, qd,
/// qdd (forward dynamics at this state and torque), applied and friction torque, so that the
/// dynamics can be checked from the record alone.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantSample {
    /// Simulation time of the sample.
    pub time_nanos: u64,
    /// Joint angles and rates.
    pub arm: ArmState,
    /// Joint accelerations θ̈ from the forward dynamics.
    pub qdd_rad_per_s2: Vector3<f64>,
    /// Torque applied over the step that led here.
    pub applied_torque_nm: Vector3<f64>,
    /// Friction torque F(θ̇) at this state.
    pub friction_torque_nm: Vector3<f64>,
    /// The platform's pose and wheel angles.
    pub platform: PlatformState,
    /// Wheel speeds over the step that led here.
    pub wheels: WheelSpeeds,
    /// Tool position in the world, from the forward kinematics.
    pub tool_world_m: Vector3<f64>,
    /// Where the tool should be now (the task's line).
    pub desired_tool_world_m: Vector3<f64>,
}

/// One joint's controller step: precompensator then PID.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointStep {
    /// 0, 1 or 2.
    pub joint: usize,
    /// θ̇d, the reference's slope, for ė.
    pub desired_rate_rad_per_s: f64,
    /// The precompensator's input.
    pub precompensator_input: PrecompensatorInput,
    /// The precompensator's output.
    pub precompensator_output: PrecompensatorOutput,
    /// The PID's input.
    pub pid_input: PidInput,
    /// The PID's output.
    pub pid_output: PidOutput,
}

/// One joint's control step, as every loop applies it (the simulation, the GA's arm-only
/// runs): the precompensator turns θd into θc, eq. (16)–(21), and the PID acts on
/// e' = θc − θ and ė = θ̇d − θ̇.
/// With `firing`, the precompensator's rule firing strengths land there from the same
/// evaluation ([`Precompensator::step_with_firing`]).
pub(crate) fn control_joint(
    precompensator: &mut Precompensator,
    pid: &mut Pid,
    joint: usize,
    [desired_rad, desired_rate_rad_per_s]: [f64; 2],
    [measured_rad, measured_rate_rad_per_s]: [f64; 2],
    dt_s: f64,
    firing: Option<&mut [f64]>,
) -> JointStep {
    let precompensator_input = PrecompensatorInput {
        desired_rad,
        measured_rad,
    };
    let precompensator_output = precompensator.step_with_firing(&precompensator_input, firing);
    let pid_input = PidInput {
        error_rad: precompensator_output.corrected_rad - measured_rad,
        error_rate_rad_per_s: desired_rate_rad_per_s - measured_rate_rad_per_s,
        dt_s,
    };
    let pid_output = pid.step(&pid_input);
    JointStep {
        joint,
        desired_rate_rad_per_s,
        precompensator_input,
        precompensator_output,
        pid_input,
        pid_output,
    }
}

/// Hooks called as the run proceeds, in simulation order; the recorder implements them.
pub trait Observer {
    /// A coordinator tick: the network's input and output.
    fn coordinator(&mut self, _time_nanos: u64, _input: &NetworkInput, _output: &NetworkOutput) {}
    /// A coordinator tick: the platform controller's input and output.
    fn platform_control(
        &mut self,
        _time_nanos: u64,
        _input: &PlatformControlInput,
        _output: &PlatformControlOutput,
    ) {
    }
    /// One joint's controller step.
    fn joint(&mut self, _time_nanos: u64, _step: &JointStep) {}
    /// The plant after a tick; also called once for the initial state.
    fn plant(&mut self, _sample: &PlantSample) {}
    /// Asked before each arm tick; a `true` gets [`Observer::snapshot`] of the state then.
    fn wants_snapshot(&self, _tick: u64) -> bool {
        false
    }
    /// The state at a tick it asked for with [`Observer::wants_snapshot`].
    fn snapshot(&mut self, _snapshot: &Snapshot) {}
    /// The first sample from the settle time on whose tool error exceeds
    /// `metrics.max_error_after_settle_m`: the run is not tracking (it goes on to its end).
    fn lost_track(&mut self, _lost: &LostTrack) {}
    /// Asked before each arm tick's joint steps: `true` has each precompensator's rule
    /// firing strengths handed to [`Observer::precompensator_firing`], from its own
    /// evaluation (what an analysis of the recording recomputes from e and Δe).
    fn wants_precompensator_firing(&self) -> bool {
        false
    }
    /// One joint's precompensator rule firing strengths, in rule order, right after its
    /// [`Observer::joint`].
    fn precompensator_firing(&mut self, _joint: usize, _firing: &[f64]) {}
    /// Checked before each arm tick: `true` ends the run there (Ctrl-C, a failed write).
    fn should_stop(&self) -> bool {
        false
    }
}

/// Every piece of mutable state of a [`Simulation`] before arm tick `tick`: restoring it into
/// a simulation of the same scenario continues the run bit for bit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Snapshot {
    /// The arm tick the state belongs to (before that tick's step).
    pub tick: u64,
    /// The arm's state.
    pub arm: ArmState,
    /// The platform's state.
    pub platform: PlatformState,
    /// The wheel speeds being applied.
    pub wheels: WheelSpeeds,
    /// Each PID's integrator.
    pub pid_integral_rad_s: [f64; 3],
    /// Each precompensator's e(k−1).
    pub precompensator_previous_error_rad: [Option<f64>; 3],
    /// The network's learning rate.
    pub network_learning_rate: f64,
    /// Joint references at the last coordinator tick.
    pub arm_reference_from_rad: [f64; 3],
    /// Their slope towards the next tick.
    pub arm_reference_rate_rad_per_s: [f64; 3],
    /// B's reference at the last coordinator tick.
    pub b_reference_from_m: [f64; 2],
    /// Its slope.
    pub b_reference_rate_mps: [f64; 2],
    /// The network's last output, if it has run.
    pub last_reference: Option<CoordinatedReference>,
    /// The torque of the last step.
    pub last_applied_torque_nm: Vector3<f64>,
}

/// An observer that keeps nothing.
pub struct NoObserver;
impl Observer for NoObserver {}

/// End-effector tracking error statistics over a window of samples.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ErrorStats {
    /// Samples in the window.
    pub samples: u64,
    sum_sq_axis_m2: [f64; 3],
    /// Largest |error| per world axis.
    pub max_axis_m: [f64; 3],
    /// Largest error norm.
    pub max_m: f64,
}

impl ErrorStats {
    fn add(&mut self, error_m: &Vector3<f64>) {
        self.samples += 1;
        for i in 0..3 {
            self.sum_sq_axis_m2[i] += error_m[i] * error_m[i];
            self.max_axis_m[i] = self.max_axis_m[i].at_least(error_m[i].abs());
        }
        self.max_m = self.max_m.at_least(error_m.norm());
    }

    /// RMS error per world axis.
    pub(crate) fn rms_axis_m(&self) -> [f64; 3] {
        let n = self.samples.max(1) as f64;
        self.sum_sq_axis_m2.map(|s| (s / n).sqrt())
    }

    /// RMS of the Euclidean distance.
    pub fn rms_m(&self) -> f64 {
        let n = self.samples.max(1) as f64;
        (self.sum_sq_axis_m2.iter().sum::<f64>() / n).sqrt()
    }
}

#[derive(Debug, Clone, PartialEq, Default)]
/// What a run measured, as `mm-record` prints it and the tests check it.
pub struct RunSummary {
    /// Arm steps simulated.
    pub arm_steps: u64,
    /// The run ended before its duration because an observer asked it to.
    pub stopped_early: bool,
    /// Coordinator ticks run.
    pub coordinator_steps: u64,
    /// Simulated time.
    pub duration_s: f64,
    /// Tool error over the whole run.
    pub whole_run: ErrorStats,
    /// Tool error from the settle time on.
    pub after_settle: ErrorStats,
    /// The settle time (`metrics.settle_s`).
    pub settle_s: f64,
    /// ∫τ²dt per joint.
    pub control_effort_nm2s: [f64; 3],
    /// Torque-saturated steps per joint.
    pub saturated_steps: [u64; 3],
    /// Of those, the ones whose sample is at or after the settle time.
    pub saturated_steps_after_settle: [u64; 3],
    /// Network training iterations in all.
    pub network_iterations: u64,
    /// The network's worst residual √E_p after training.
    pub network_max_residual_m: f64,
    /// Length of B's path.
    pub platform_path_length_m: f64,
    /// Where the tool ended.
    pub final_tool_world_m: [f64; 3],
    /// Where B ended.
    pub final_platform_b_m: [f64; 2],
    /// The arm's final posture.
    pub final_arm_q_rad: [f64; 3],
    /// Extremes of θ2, θ3 over the run: how far the arm was driven from its start posture.
    pub arm_q_min_rad: [f64; 3],
    /// Largest θ per joint over the run.
    pub arm_q_max_rad: [f64; 3],
    /// The run stopped at the first non-finite state or output (ARCHITECTURE.md, "Finite
    /// numbers"): the step and the quantity.
    pub non_finite: Option<NonFinite>,
    /// The first sample after the settle time whose error broke the scenario's limit
    /// (`metrics.max_error_after_settle_m`); `None` for a run that tracked.
    pub lost_track: Option<LostTrack>,
    /// Where the arm came closest to the edge of its reach (issue 20: a demanding path runs,
    /// and says how close it came).
    pub closest_reach: ReachMargin,
}

/// How close the arm came to the edge of its workspace: the shoulder-to-tool distance d
/// against full stretch l2 + l3 and the fold |l2 − l3|.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReachMargin {
    /// Simulated time of the closest sample.
    pub time_nanos: u64,
    /// The smaller of (l2 + l3) − d and d − |l2 − l3| there.
    pub margin_m: f64,
    /// d there.
    pub shoulder_to_tool_m: f64,
    /// Whether that margin was to full stretch (else to the fold).
    pub stretched: bool,
}

/// Where a run stopped tracking: the first sample from the settle time on whose tool error
/// exceeds `metrics.max_error_after_settle_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LostTrack {
    /// The arm step of the sample.
    pub step: u64,
    /// Its simulated time.
    pub time_nanos: u64,
    /// The tool's distance from X_E(t) there.
    pub error_m: f64,
    /// The scenario's limit.
    pub limit_m: f64,
}

/// Where a run's numbers stopped being finite.
#[derive(Debug, Clone, PartialEq)]
pub struct NonFinite {
    /// The arm step whose sample holds it.
    pub step: u64,
    /// The quantity, with its element (`q_rad[2]`).
    pub quantity: String,
    /// Its value (NaN or ±∞).
    pub value: f64,
}

impl RunSummary {
    /// The error for a run that went non-finite, naming the step and the quantity; `None`
    /// for a finite run. `origin` is the scenario's file.
    pub fn non_finite_error(&self, origin: &std::path::Path) -> Option<crate::Error> {
        self.non_finite.as_ref().map(|n| {
            crate::Error::invalid(
                origin,
                n.quantity.as_str(),
                format!(
                    "became {} at step {} (t = {:.3} s); the run stopped there and its recording is finished up to that step",
                    n.value,
                    n.step,
                    self.duration_s
                ),
            )
        })
    }
}

/// The first non-finite number of a sample: its name and value.
fn first_non_finite(s: &PlantSample) -> Option<(String, f64)> {
    let vectors: [(&str, &Vector3<f64>); 6] = [
        ("q_rad", &s.arm.q_rad),
        ("qd_rad_per_s", &s.arm.qd_rad_per_s),
        ("qdd_rad_per_s2", &s.qdd_rad_per_s2),
        ("applied_torque_nm", &s.applied_torque_nm),
        ("friction_torque_nm", &s.friction_torque_nm),
        ("tool_world_m", &s.tool_world_m),
    ];
    for (name, v) in vectors {
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Some((format!("{name}[{i}]"), v[i]));
        }
    }
    let p = &s.platform;
    for (name, value) in [
        ("platform.x_o_m", p.x_o_m),
        ("platform.y_o_m", p.y_o_m),
        ("platform.heading_rad", p.heading_rad),
        ("wheels.right_rad_per_s", s.wheels.right_rad_per_s),
        ("wheels.left_rad_per_s", s.wheels.left_rad_per_s),
    ] {
        if !value.is_finite() {
            return Some((name.into(), value));
        }
    }
    None
}

/// Every controller of a run, built from a scenario and its rule bases: the simulation runs
/// them, replay rebuilds them to recompute recorded outputs.
#[derive(Debug, Clone)]
pub struct Controllers {
    /// One per joint.
    pub precompensators: [Precompensator; 3],
    /// One per joint.
    pub pids: [Pid; 3],
    /// The platform's fuzzy controller.
    pub platform: PlatformController,
    /// The coordinator.
    pub network: Network,
}

/// The joint PIDs with pole-placement gains, their integrators holding the arm against
/// gravity at `q_rad`.
pub fn holding_pids(s: &Scenario, q_rad: &Vector3<f64>) -> [Pid; 3] {
    // The controllers' model: the nominal arm, without the plant's payload or friction.
    let dynamics = ArmDynamics::new(s.arm.nominal());
    let inertia = dynamics.constant_inertia_kgm2();
    let holding_nm = dynamics.gravity_nm(q_rad);
    std::array::from_fn(|i| {
        let gains = PidGains::pole_placement(inertia[i], s.pid.beta_rad_per_s, s.pid.pole_ratio);
        let mut pid = Pid::new(gains, s.pid.torque_limit_nm[i], s.pid.anti_windup);
        pid.state.integral_rad_s = holding_nm[i] / gains.ki_nm_per_rad_s;
        pid
    })
}

impl Controllers {
    /// Controllers in their initial state: integrators holding the arm against gravity at
    /// the start posture (bumpless start), so the run begins in equilibrium instead of with a
    /// sag the PID must undo.
    pub fn new(loaded: &LoadedScenario) -> Self {
        let s = &loaded.scenario;
        Controllers {
            pids: holding_pids(s, &initial_state(loaded).0.q_rad),
            precompensators: std::array::from_fn(|i| {
                Precompensator::new(loaded.precompensator_rules.engine.clone(), &s.precompensator, i)
            }),
            platform: PlatformController::new(
                loaded.platform_rules.engine.clone(),
                s.platform_controller.clone(),
                s.platform.clone(),
            ),
            network: Network::new(s.network.clone(), s.arm.link_lengths_m).with_posture(
                NetworkPosture::resolve(
                    &s.network,
                    s.initial.reach_m,
                    s.initial.arm_yaw_rad,
                    s.timing.coordinator_period_nanos as f64 * 1e-9,
                ),
            ),
        }
    }

    /// Puts the controllers in the state a snapshot recorded.
    pub fn restore(&mut self, s: &Snapshot) {
        for i in 0..3 {
            self.pids[i].state.integral_rad_s = s.pid_integral_rad_s[i];
            self.precompensators[i].state.previous_error_rad = s.precompensator_previous_error_rad[i];
        }
        self.network.state.learning_rate = s.network_learning_rate;
    }
}

/// The network's work over a run, for the summary.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct NetworkTotals {
    iterations: u64,
    max_residual_m: f64,
}

/// The running system: plant, controllers and the references between coordinator ticks.
#[derive(Debug, Clone)]
pub struct Simulation {
    /// The scenario being run.
    pub scenario: Scenario,
    /// Its task's X_E(t).
    pub trajectory: Trajectory,
    dynamics: ArmDynamics,
    platform_params: PlatformParams,
    /// The arm's state now.
    pub arm: ArmState,
    /// The platform's state now.
    pub platform: PlatformState,
    /// The controllers and their state.
    pub controllers: Controllers,
    wheels: WheelSpeeds,
    /// The wheel speeds of the last step: `wheels` at the ramps' pace ([`Simulation::ramp_s`]).
    applied_wheels: WheelSpeeds,
    /// Joint references at the last coordinator tick and the slope towards the next one;
    /// element 0 is the arm's heading in the world, θ = θ1 + φ (see [`Simulation::step`]).
    arm_reference_from_rad: [f64; 3],
    arm_reference_rate_rad_per_s: [f64; 3],
    /// B reference (kinematic mode interpolates B like the joints).
    b_reference_from_m: [f64; 2],
    b_reference_rate_mps: [f64; 2],
    last_reference: Option<CoordinatedReference>,
    tick: u64,
    ticks_per_coordinator: u64,
    last_applied_torque_nm: Vector3<f64>,
    network_totals: NetworkTotals,
    /// The arm's posture at the start: what `arm-only` and `platform-only` hold.
    start_q_rad: [f64; 3],
    /// A joint step's precompensator firing strengths, for an observer that wants them.
    firing_buffer: Vec<f64>,
}

/// Arm steps in a run of the scenario's duration.
pub(crate) fn total_ticks(t: &crate::scenario::Timing) -> u64 {
    (t.duration_s * 1e9 / t.arm_period_nanos as f64).round() as u64
}

/// Initial plant state: the tool at X_E(0) with the arm in the configured posture.
pub fn initial_state(loaded: &LoadedScenario) -> (ArmState, PlatformState) {
    initial_state_at(&loaded.scenario, loaded.trajectory().position_m(0.0))
}

/// [`initial_state`] with the tool at `start_m`.
pub fn initial_state_at(s: &Scenario, start_m: [f64; 3]) -> (ArmState, PlatformState) {
    let [x0, y0, z0] = start_m;
    let heading_rad = s.initial.heading_rad;
    let (q2, q3) = arm_pitch_for(&s.arm.link_lengths_m, s.initial.reach_m, z0, s.initial.elbow_up)
        .expect("validated: the start posture is reachable");
    let q1 = s.initial.arm_yaw_rad;
    let (sin_t, cos_t) = crate::math::sin_cos(q1 + heading_rad);
    let b_x = x0 - s.initial.reach_m * cos_t;
    let b_y = y0 - s.initial.reach_m * sin_t;
    let arm = ArmState {
        q_rad: Vector3::new(q1, q2, q3),
        qd_rad_per_s: Vector3::zeros(),
    };
    (arm, s.platform.state_with_control_point(b_x, b_y, heading_rad))
}

impl Simulation {
    /// The scenario's start: the arm at its start posture, PIDs holding it against gravity.
    pub fn new(loaded: &LoadedScenario) -> Self {
        let s = loaded.scenario.clone();
        let dynamics = ArmDynamics::new(s.arm.clone());
        let trajectory = loaded.trajectory();
        let (arm, platform) = initial_state_at(&s, trajectory.position_m(0.0));
        let controllers = Controllers::new(loaded);
        // What the PIDs apply before the first step: their integrators' holding torque, from
        // the nominal arm (a payload makes the plant sag from there).
        let holding_nm = ArmDynamics::new(s.arm.nominal()).gravity_nm(&arm.q_rad);
        let (b_x, b_y) = s.platform.control_point_m(&platform);
        Simulation {
            ticks_per_coordinator: s.timing.coordinator_period_nanos / s.timing.arm_period_nanos,
            platform_params: s.platform.clone(),
            dynamics,
            arm,
            platform,
            controllers,
            network_totals: NetworkTotals::default(),
            wheels: WheelSpeeds::default(),
            applied_wheels: WheelSpeeds::default(),
            arm_reference_from_rad: [arm.q_rad[0] + platform.heading_rad, arm.q_rad[1], arm.q_rad[2]],
            arm_reference_rate_rad_per_s: [0.0; 3],
            b_reference_from_m: [b_x, b_y],
            b_reference_rate_mps: [0.0; 2],
            last_reference: None,
            tick: 0,
            last_applied_torque_nm: holding_nm,
            start_q_rad: arm.q_rad.into(),
            firing_buffer: vec![0.0; loaded.precompensator_rules.engine.rule_count()],
            scenario: s,
            trajectory,
        }
    }

    /// Everything a replay needs to resume from this tick.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            tick: self.tick,
            arm: self.arm,
            platform: self.platform,
            wheels: self.wheels,
            pid_integral_rad_s: std::array::from_fn(|i| self.controllers.pids[i].state.integral_rad_s),
            precompensator_previous_error_rad: std::array::from_fn(|i| {
                self.controllers.precompensators[i].state.previous_error_rad
            }),
            network_learning_rate: self.controllers.network.state.learning_rate,
            arm_reference_from_rad: self.arm_reference_from_rad,
            arm_reference_rate_rad_per_s: self.arm_reference_rate_rad_per_s,
            b_reference_from_m: self.b_reference_from_m,
            b_reference_rate_mps: self.b_reference_rate_mps,
            last_reference: self.last_reference,
            last_applied_torque_nm: self.last_applied_torque_nm,
        }
    }

    /// Puts the simulation in the state a snapshot recorded (of the same scenario).
    pub fn restore(&mut self, s: &Snapshot) {
        self.tick = s.tick;
        self.arm = s.arm;
        self.platform = s.platform;
        self.wheels = s.wheels;
        self.applied_wheels = s.wheels;
        self.controllers.restore(s);
        self.arm_reference_from_rad = s.arm_reference_from_rad;
        self.arm_reference_rate_rad_per_s = s.arm_reference_rate_rad_per_s;
        self.b_reference_from_m = s.b_reference_from_m;
        self.b_reference_rate_mps = s.b_reference_rate_mps;
        self.last_reference = s.last_reference;
        self.last_applied_torque_nm = s.last_applied_torque_nm;
    }

    /// The next arm tick to run.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Simulation time now.
    pub fn time_nanos(&self) -> u64 {
        self.tick * self.scenario.timing.arm_period_nanos
    }

    /// Arm ticks in the whole run.
    pub(crate) fn total_ticks(&self) -> u64 {
        total_ticks(&self.scenario.timing)
    }

    fn seconds(nanos: u64) -> f64 {
        nanos as f64 * 1e-9
    }

    /// Tool position in the world now.
    pub fn tool_world_m(&self) -> Vector3<f64> {
        let (b_x, b_y) = self.platform_params.control_point_m(&self.platform);
        world_from_tool_m(
            &self.scenario.arm.link_lengths_m,
            b_x,
            b_y,
            self.platform.heading_rad,
            &self.arm.q_rad,
        )
    }

    /// The plant as it is now, with qdd evaluated for the torque last applied.
    pub fn sample(&self) -> PlantSample {
        let t_nanos = self.time_nanos();
        let desired = self.trajectory.position_m(Self::seconds(t_nanos));
        PlantSample {
            time_nanos: t_nanos,
            arm: self.arm,
            qdd_rad_per_s2: self
                .dynamics
                .forward_dynamics(&self.arm, &self.last_applied_torque_nm),
            applied_torque_nm: self.last_applied_torque_nm,
            friction_torque_nm: self.dynamics.friction_nm(&self.arm.qd_rad_per_s),
            platform: self.platform,
            wheels: self.applied_wheels,
            tool_world_m: self.tool_world_m(),
            desired_tool_world_m: Vector3::from(desired),
        }
    }

    fn coordinate(&mut self, observer: &mut dyn Observer) {
        match self.scenario.coordination.mode {
            CoordinationMode::ClosedLoop | CoordinationMode::Kinematic => {
                self.coordinate_by_network(observer)
            }
            CoordinationMode::ArmOnly => self.hold_or_step_arm(),
            CoordinationMode::PlatformOnly => self.drive_platform_to_goal(observer),
        }
    }

    /// `arm-only`: the start posture, plus the configured step once its time has come; the
    /// platform stays where it is.
    fn hold_or_step_arm(&mut self) {
        let c = &self.scenario.coordination;
        let stepped = Self::seconds(self.time_nanos()) >= c.arm_step_time_s;
        let q0 = self.start_q_rad;
        self.arm_reference_from_rad = std::array::from_fn(|i| {
            let base = if i == 0 {
                q0[0] + self.platform.heading_rad
            } else {
                q0[i]
            };
            if stepped {
                base + c.arm_step_rad[i]
            } else {
                base
            }
        });
        self.arm_reference_rate_rad_per_s = [0.0; 3];
        self.wheels = WheelSpeeds::default();
    }

    /// `platform-only`: the platform controller drives B to the task's goal; the arm's
    /// references keep its start posture relative to the platform (the yaw reference turns
    /// with the platform, so θ1's reference stays put).
    fn drive_platform_to_goal(&mut self, observer: &mut dyn Observer) {
        let heading = self.platform.heading_rad;
        let goal = self.trajectory.position_m(self.trajectory.end_s());
        self.steer_platform_to(goal[0], goal[1], observer);
        let q0 = self.start_q_rad;
        self.arm_reference_from_rad = [q0[0] + heading, q0[1], q0[2]];
        self.arm_reference_rate_rad_per_s = [self.platform_params.yaw_rate_rad_per_s(&self.wheels), 0.0, 0.0];
    }

    fn coordinate_by_network(&mut self, observer: &mut dyn Observer) {
        let t_nanos = self.time_nanos();
        let period_nanos = self.scenario.timing.coordinator_period_nanos;
        let period_s = Self::seconds(period_nanos);
        let (b_x, b_y) = self.platform_params.control_point_m(&self.platform);
        let heading = self.platform.heading_rad;
        let q = &self.arm.q_rad;
        let l = &self.scenario.arm.link_lengths_m;
        // In the chapter's form with the posture preference θ = θ1 + φ is given on the turn
        // [π, 3π): its row needs w11 to move θ, a multiplicative weight cannot move a
        // coordinate that is 0, and the arm's heading in the world is 0 whenever it points
        // along world x (ARCHITECTURE.md, "The neural-like network"). The invariant form moves
        // θ by an offset, which needs no such turn, and gets θ as it is.
        let q0_world_rad = q[0] + heading;
        let network = &self.controllers.network;
        let theta_rad = if network.posture.is_some() && network.config.form == NetworkForm::Chapter {
            on_turn_of_rad(q0_world_rad, 2.0 * std::f64::consts::PI)
        } else {
            q0_world_rad
        };
        let mut previous_posture = match &self.last_reference {
            Some(r) => [
                arm_reach_and_height_m(l, &Vector3::from(r.arm_q_rad)).0,
                r.arm_heading_world_rad,
            ],
            None => [arm_reach_and_height_m(l, q).0, theta_rad],
        };
        let target_m = self.trajectory.position_m(Self::seconds(t_nanos + period_nanos));
        // The posture preference pulls the arm's yaw T/τ of the way to the platform's heading
        // per step: on a path that turns, that pull lags the platform by the turn still to
        // come, and undoes the lag where the turning stops (a stop, a corner's end), which
        // swings the platform round under the arm (a circle at 0.3 m/s: 5.5 mm at its stop).
        // So the pull aims ahead by the path's turn over the next τ (Ω τ on a circle, what is
        // left of a corner's arc): leading its starting point by that × (T/τ) / (1 − T/τ)
        // makes this step's target lead by exactly it (ARCHITECTURE.md, "Trajectories"). A
        // straight path turns by exactly 0.
        if let Some(posture) = &network.posture {
            let f = posture.step_fraction;
            if f < 1.0 {
                let ahead_s = period_s / f;
                let t_s = Self::seconds(t_nanos);
                let turn_rad = turn_over_rad(&self.trajectory, t_s, t_s + ahead_s)
                    .clamp(-MAX_TURN_LEAD_RAD, MAX_TURN_LEAD_RAD);
                if turn_rad != 0.0 {
                    previous_posture[1] += turn_rad * f / (1.0 - f);
                }
            }
        }
        let input = NetworkInput {
            q: [theta_rad, q[1], q[2], b_x, b_y],
            heading_rad: heading,
            target_m,
            previous_posture,
        };
        let output = self.controllers.network.step(&input);
        self.network_totals.iterations += output.iterations as u64;
        self.network_totals.max_residual_m =
            self.network_totals.max_residual_m.at_least(output.final_error_m);
        observer.coordinator(t_nanos, &input, &output);
        // Back from the network's turn to the arm's own: θ1's reference must be the measured
        // θ1's neighbour, not a full turn away.
        let mut r = output.reference;
        r.arm_heading_world_rad = on_turn_of_rad(r.arm_heading_world_rad, q0_world_rad);
        r.arm_q_rad[0] = r.arm_heading_world_rad - heading;
        // The ramp starts where the previous one was heading: continuous references.
        let world_reference =
            |r: &CoordinatedReference| [r.arm_heading_world_rad, r.arm_q_rad[1], r.arm_q_rad[2]];
        if let Some(prev) = self.last_reference {
            self.arm_reference_from_rad = world_reference(&prev);
            self.b_reference_from_m = [prev.b_x_m, prev.b_y_m];
        }
        let to = world_reference(&r);
        self.arm_reference_rate_rad_per_s =
            std::array::from_fn(|i| (to[i] - self.arm_reference_from_rad[i]) / period_s);
        self.b_reference_rate_mps = [
            (r.b_x_m - self.b_reference_from_m[0]) / period_s,
            (r.b_y_m - self.b_reference_from_m[1]) / period_s,
        ];
        self.last_reference = Some(r);

        if self.scenario.coordination.mode == CoordinationMode::ClosedLoop {
            self.steer_platform_to(r.b_x_m, r.b_y_m, observer);
        }
    }

    /// One platform-controller step towards the goal; its wheel speeds hold until the next.
    fn steer_platform_to(&mut self, goal_x_m: f64, goal_y_m: f64, observer: &mut dyn Observer) {
        let (b_x_m, b_y_m) = self.platform_params.control_point_m(&self.platform);
        let input = PlatformControlInput {
            goal_x_m,
            goal_y_m,
            b_x_m,
            b_y_m,
            heading_rad: self.platform.heading_rad,
        };
        let output = self.controllers.platform.step(&input);
        observer.platform_control(self.time_nanos(), &input, &output);
        self.wheels = output.wheels;
    }

    /// How far along this coordinator period's ramps arm tick `tick` is, in seconds, and how
    /// fast they are followed through the step (1: at the clock's pace). The references ramp
    /// from the previous tick's to this tick's, which the network aimed at the desired point
    /// one period ahead; when the desired motion changes speed inside the period (a move that
    /// ends between two ticks) a ramp at the clock's pace cuts the corner by up to v T / 4.
    /// So the ramps, and the platform's wheels, follow the desired path's progress along the
    /// period's chord instead (ARCHITECTURE.md, "The end of a move"). On a path at constant
    /// speed the progress is the clock's.
    fn ramp_s(&self, tick: u64) -> (f64, f64) {
        let since_s = self.since_coordinator_s(tick);
        if !self.scenario.coordination.mode.has_network() {
            return (since_s, 1.0);
        }
        let timing = &self.scenario.timing;
        let period_s = Self::seconds(timing.coordinator_period_nanos);
        let dt_s = Self::seconds(timing.arm_period_nanos);
        let tick_nanos = (tick - tick % self.ticks_per_coordinator) * timing.arm_period_nanos;
        let task = &self.trajectory;
        let next_tick_nanos = tick_nanos + timing.coordinator_period_nanos;
        if task.is_affine_over(Self::seconds(tick_nanos), Self::seconds(next_tick_nanos)) {
            // The path's progress is the clock's, so the clock itself keeps every bit.
            return (since_s, 1.0);
        }
        let from = Vector3::from(task.position_m(Self::seconds(tick_nanos)));
        let chord = Vector3::from(task.position_m(Self::seconds(next_tick_nanos))) - from;
        // Below 0.1 mm of chord the progress is the clock's: a period in which the path
        // hardly moves carries the references' corrections, not travel.
        let weight = 1.0 / (chord.norm_squared() + WARP_FLOOR_M * WARP_FLOOR_M);
        let progress_s = |since_s: f64| {
            let along = Vector3::from(task.position_m(Self::seconds(tick_nanos) + since_s)) - from;
            since_s + period_s * (along - chord * (since_s / period_s)).dot(&chord) * weight
        };
        let (now_s, next_s) = (progress_s(since_s), progress_s(since_s + dt_s));
        (now_s, (next_s - now_s) / dt_s)
    }

    /// Seconds since the last coordinator tick at arm tick `tick`.
    fn since_coordinator_s(&self, tick: u64) -> f64 {
        let phase = tick % self.ticks_per_coordinator;
        Self::seconds(phase * self.scenario.timing.arm_period_nanos)
    }

    /// Advances by one arm period.
    pub fn step(&mut self, observer: &mut dyn Observer) {
        if self.tick % self.ticks_per_coordinator == 0 {
            self.coordinate(observer);
        }
        let t_nanos = self.time_nanos();
        let dt_s = Self::seconds(self.scenario.timing.arm_period_nanos);
        match self.scenario.coordination.mode {
            CoordinationMode::ClosedLoop | CoordinationMode::ArmOnly | CoordinationMode::PlatformOnly => {
                let (since_s, pace) = self.ramp_s(self.tick);
                // Forward on the path's clock, turning on the simulation's: a turn sped up with the
                // ramps (5x in a stop 4 ms into a period) spins the platform under the arm faster
                // than joint 0's torque can follow (a square's stop at 0.3 m/s saturated it).
                let applied = self.wheels.with_forward_scaled(pace);
                // θ1 = θ − φ (eq. 56) with the heading and yaw rate of this instant.
                let heading_rate_rad_per_s = self.platform_params.yaw_rate_rad_per_s(&applied);
                let mut torque = Vector3::zeros();
                let wants_firing = observer.wants_precompensator_firing();
                for i in 0..3 {
                    let (mut rate, mut desired) = (
                        self.arm_reference_rate_rad_per_s[i] * pace,
                        self.arm_reference_from_rad[i] + self.arm_reference_rate_rad_per_s[i] * since_s,
                    );
                    if i == 0 {
                        rate -= heading_rate_rad_per_s;
                        desired -= self.platform.heading_rad;
                    }
                    let step = control_joint(
                        &mut self.controllers.precompensators[i],
                        &mut self.controllers.pids[i],
                        i,
                        [desired, rate],
                        [self.arm.q_rad[i], self.arm.qd_rad_per_s[i]],
                        dt_s,
                        wants_firing.then_some(&mut self.firing_buffer[..]),
                    );
                    torque[i] = step.pid_output.torque_nm;
                    observer.joint(t_nanos, &step);
                    if wants_firing {
                        observer.precompensator_firing(i, &self.firing_buffer);
                    }
                }
                self.arm = self.dynamics.rk4_step(&self.arm, &torque, dt_s);
                self.platform = self.platform_params.step(&self.platform, &applied, dt_s);
                self.applied_wheels = applied;
                self.last_applied_torque_nm = torque;
            }
            CoordinationMode::Kinematic => {
                // References are the state: no dynamics, no controllers.
                let (since_s, pace) = self.ramp_s(self.tick);
                let since_s = since_s + pace * dt_s;
                let mut q = std::array::from_fn::<f64, 3, _>(|i| {
                    self.arm_reference_from_rad[i] + self.arm_reference_rate_rad_per_s[i] * since_s
                });
                q[0] -= self.platform.heading_rad;
                self.arm = ArmState {
                    q_rad: Vector3::from(q),
                    qd_rad_per_s: Vector3::from(self.arm_reference_rate_rad_per_s.map(|r| r * pace)),
                };
                let b_x = self.b_reference_from_m[0] + self.b_reference_rate_mps[0] * since_s;
                let b_y = self.b_reference_from_m[1] + self.b_reference_rate_mps[1] * since_s;
                self.platform =
                    self.platform_params
                        .state_with_control_point(b_x, b_y, self.platform.heading_rad);
            }
        }
        self.tick += 1;
    }

    /// How far the tool is from the edge of the arm's reach (outer or inner sphere around the
    /// shoulder). The shoulder sits l1 above B: d = |tool − (B, l1)|, from what each step has
    /// anyway.
    fn reach_margin(&self, tool_m: &Vector3<f64>, (b_x, b_y): (f64, f64), time_nanos: u64) -> ReachMargin {
        let [l1, l2, l3] = self.scenario.arm.link_lengths_m;
        let (dx, dy, dz) = (tool_m[0] - b_x, tool_m[1] - b_y, tool_m[2] - l1);
        let d = crate::math::sqrt(dx * dx + dy * dy + dz * dz);
        let (out_m, in_m) = (l2 + l3 - d, d - (l2 - l3).abs());
        ReachMargin {
            time_nanos,
            margin_m: out_m.at_most(in_m),
            shoulder_to_tool_m: d,
            stretched: out_m <= in_m,
        }
    }

    /// One step's sample into the summary: tracking error (whole run and after settling, and
    /// where track was lost), control effort, saturation and the joint range.
    fn add_to_summary(
        &self,
        summary: &mut RunSummary,
        sample: &PlantSample,
        dt_s: f64,
        observer: &mut dyn Observer,
    ) {
        let error = sample.tool_world_m - sample.desired_tool_world_m;
        summary.whole_run.add(&error);
        let settled = Self::seconds(sample.time_nanos) >= summary.settle_s;
        if settled {
            summary.after_settle.add(&error);
            // Only the network's modes track X_E(t); arm-only and platform-only runs hold
            // a posture or drive to a point by design.
            let limit_m = self.scenario.metrics.max_error_after_settle_m;
            let tracks = self.scenario.coordination.mode.has_network();
            if tracks && summary.lost_track.is_none() && error.norm() > limit_m {
                let lost = LostTrack {
                    step: self.tick,
                    time_nanos: sample.time_nanos,
                    error_m: error.norm(),
                    limit_m,
                };
                observer.lost_track(&lost);
                summary.lost_track = Some(lost);
            }
        }
        for i in 0..3 {
            let tau = sample.applied_torque_nm[i];
            summary.control_effort_nm2s[i] += tau * tau * dt_s;
            if tau.abs() >= self.scenario.pid.torque_limit_nm[i] {
                summary.saturated_steps[i] += 1;
                summary.saturated_steps_after_settle[i] += u64::from(settled);
            }
            summary.arm_q_min_rad[i] = summary.arm_q_min_rad[i].at_most(sample.arm.q_rad[i]);
            summary.arm_q_max_rad[i] = summary.arm_q_max_rad[i].at_least(sample.arm.q_rad[i]);
        }
    }

    /// Runs the scenario to its end.
    pub fn run(&mut self, observer: &mut dyn Observer) -> RunSummary {
        let total = self.total_ticks();
        let settle_s = self.scenario.metrics.settle_s;
        let mut summary = RunSummary {
            arm_steps: total,
            settle_s,
            arm_q_min_rad: self.arm.q_rad.into(),
            arm_q_max_rad: self.arm.q_rad.into(),
            ..RunSummary::default()
        };
        observer.plant(&self.sample());
        summary.closest_reach = self.reach_margin(
            &self.tool_world_m(),
            self.platform_params.control_point_m(&self.platform),
            0,
        );
        let dt_s = Self::seconds(self.scenario.timing.arm_period_nanos);
        let mut previous_b = self.platform_params.control_point_m(&self.platform);
        while self.tick < total {
            if observer.should_stop() {
                summary.stopped_early = true;
                break;
            }
            if observer.wants_snapshot(self.tick) {
                observer.snapshot(&self.snapshot());
            }
            if self.tick % self.ticks_per_coordinator == 0 {
                summary.coordinator_steps += 1;
            }
            self.step(observer);
            let sample = self.sample();
            observer.plant(&sample);
            // The sample is recorded, then the run ends: nothing after it would be a number.
            if let Some((quantity, value)) = first_non_finite(&sample) {
                summary.non_finite = Some(NonFinite {
                    step: self.tick,
                    quantity,
                    value,
                });
                break;
            }
            self.add_to_summary(&mut summary, &sample, dt_s, observer);
            let b = self.platform_params.control_point_m(&self.platform);
            let reach = self.reach_margin(&sample.tool_world_m, b, sample.time_nanos);
            if reach.margin_m < summary.closest_reach.margin_m {
                summary.closest_reach = reach;
            }
            summary.platform_path_length_m += crate::math::hypot(b.0 - previous_b.0, b.1 - previous_b.1);
            previous_b = b;
        }
        summary.arm_steps = self.tick;
        summary.network_iterations = self.network_totals.iterations;
        summary.network_max_residual_m = self.network_totals.max_residual_m;
        summary.duration_s = Self::seconds(self.time_nanos());
        let tool = self.tool_world_m();
        summary.final_tool_world_m = tool.into();
        summary.final_platform_b_m = [previous_b.0, previous_b.1];
        summary.final_arm_q_rad = self.arm.q_rad.into();
        summary
    }
}

/// How far the path's horizontal direction turns over [t0, t1] as the posture lead sees it.
/// The direction is a chord's, X(t + h) − X(t − h) with h = [`TURN_CHORD_S`]: a logged path's
/// noise turns its velocity at random (1 mm at 20 Hz, at rest: 50 rad/s), its chords hardly;
/// a circle's chord is parallel to its tangent. The turn is the sum of the wrapped changes of
/// direction between 33 instants, each weighted by v²/(v² + v0²) (v0 =
/// [`TURN_SPEED_FLOOR_MPS`]): a slow path's direction is noise, not where the platform goes.
/// Up to the path's end; past it, the turn rate it ended with, so that a path that stops
/// while turning has the arm at its preferred yaw when it stops; once the path holds still
/// nothing is ahead. A line is straight by definition: exactly 0, whatever the rounding.
fn turn_over_rad(trajectory: &Trajectory, t0_s: f64, t1_s: f64) -> f64 {
    const N: usize = 32;
    let end_s = trajectory.end_s();
    if matches!(trajectory, Trajectory::Line(_)) || t0_s >= end_s {
        return 0.0;
    }
    let direction = |t_s: f64| {
        let a = trajectory.position_m(t_s - TURN_CHORD_S);
        let b = trajectory.position_m(t_s + TURN_CHORD_S);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let speed_sq = (dx * dx + dy * dy) / (4.0 * TURN_CHORD_S * TURN_CHORD_S);
        let weight = speed_sq / (speed_sq + TURN_SPEED_FLOOR_MPS * TURN_SPEED_FLOOR_MPS);
        (crate::math::atan2(dy, dx), weight)
    };
    let turn = |(from_rad, w0): (f64, f64), (to_rad, w1): (f64, f64)| {
        crate::math::wrap_angle_rad(to_rad - from_rad) * w0.at_most(w1)
    };
    let moving_s = t1_s.at_most(end_s);
    let dt_s = (moving_s - t0_s) / N as f64;
    let mut previous = direction(t0_s);
    let mut turn_rad = 0.0;
    for k in 1..=N {
        let next = direction(t0_s + dt_s * k as f64);
        turn_rad += turn(previous, next);
        previous = next;
    }
    if t1_s > end_s {
        let rate = turn(
            direction(end_s - 2.0 * TURN_CHORD_S),
            direction(end_s - TURN_CHORD_S),
        ) / TURN_CHORD_S;
        turn_rad += rate * (t1_s - end_s);
    }
    turn_rad
}

/// Half the chord whose direction is the path's for the posture lead.
const TURN_CHORD_S: f64 = 0.1;

/// The speed below which a path's turning counts less for the posture lead (a 1 m circle at
/// 0.3 m/s counts 99.6 % of its turn).
const TURN_SPEED_FLOOR_MPS: f64 = 0.02;

/// The most the posture lead aims ahead: a quarter turn (a square's corner).
const MAX_TURN_LEAD_RAD: f64 = std::f64::consts::FRAC_PI_2;

/// Chords shorter than this follow the clock ([`Simulation::ramp_s`]).
const WARP_FLOOR_M: f64 = 1e-4;

/// Runs a loaded scenario from its initial state and summarises it.
pub fn run(loaded: &LoadedScenario, observer: &mut dyn Observer) -> RunSummary {
    Simulation::new(loaded).run(observer)
}
