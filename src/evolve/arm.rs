//! Φ_F of the GA: how well a precompensator rule base serves the PID on the arm alone.
//!
//! Each test trajectory is run closed loop (precompensator + PID per joint at the arm period,
//! the arm's dynamics by RK4, exactly as in the full simulation) and scored by its integral of
//! squared joint error, ISE = ∫ Σⱼ (θdⱼ − θⱼ)² dt, divided by the ISE of the PID alone on the
//! same trajectory. Dividing makes trajectories of very different error sizes count alike and
//! makes Φ_F readable: below 1 the precompensator helps, above 1 it hurts. Torque saturation
//! adds `saturation_penalty` × the fraction of joint steps at the torque limit.

use crate::math::Bounded;
use nalgebra::Vector3;

use super::config::{ArmFitnessConfig, ArmTrajectory};
use super::evaluate::PartedCost;
use crate::control::Precompensator;
use crate::error::{Error, Result};
use crate::fuzzy::Engine;
use crate::model::{ArmDynamics, ArmState};
use crate::scenario::{CoordinationMode, LoadedScenario, Scenario};
use crate::sim::{control_joint, holding_pids, initial_state, Observer, PlantSample, Simulation};

/// Φ_F of a rule base whose run blew up (non-finite state): worse than any real one.
pub(crate) const DIVERGED_COST: f64 = 1e6;

/// A joint reference sampled at every arm tick: position and rate.
#[derive(Debug, Clone)]
pub struct JointTrajectory {
    /// θd per tick.
    pub q_rad: Vec<[f64; 3]>,
    /// θ̇d per tick.
    pub qd_rad_per_s: Vec<[f64; 3]>,
}

/// The test set, sampled once, with the PID-alone ISE of each trajectory.
#[derive(Debug, Clone)]
pub struct ArmFitness {
    scenario: Scenario,
    dynamics: ArmDynamics,
    dt_s: f64,
    trajectories: Vec<JointTrajectory>,
    baseline_ise: Vec<f64>,
    saturation_penalty: f64,
    sweep: Option<super::sweep::SweepTestSet>,
}

/// One rule base's score, with its parts.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmCost {
    /// Φ_F: the mean ISE ratio plus the saturation penalty.
    pub total: f64,
    /// ISE with the rule base / ISE of the PID alone, per trajectory.
    pub ise_ratio: Vec<f64>,
    /// Fraction of joint steps whose torque saturated.
    pub saturated_fraction: f64,
    /// With a sweep as test set: its aggregate error [m], whose weighted millimetres are in
    /// `total`.
    pub sweep_error_m: Option<f64>,
}

struct Collect(Vec<[f64; 3]>);
impl Observer for Collect {
    fn plant(&mut self, s: &PlantSample) {
        self.0.push(s.arm.q_rad.into());
    }
}

impl ArmFitness {
    /// `config_origin` is the config file the test set came from, named in its errors.
    pub fn new(
        loaded: &LoadedScenario,
        config: &ArmFitnessConfig,
        config_origin: &std::path::Path,
    ) -> Result<Self> {
        let s = &loaded.scenario;
        let dt_s = s.timing.arm_period_nanos as f64 * 1e-9;
        let start = initial_state(loaded).0.q_rad;
        let trajectories: Vec<JointTrajectory> = config
            .trajectories
            .iter()
            .map(|t| match t {
                ArmTrajectory::Scenario { duration_s } => scenario_trajectory(loaded, *duration_s, dt_s),
                ArmTrajectory::Move {
                    offset_rad,
                    move_s,
                    hold_s,
                } => move_trajectory(start.into(), *offset_rad, *move_s, *hold_s, dt_s),
            })
            .collect();
        let mut fitness = ArmFitness {
            scenario: s.clone(),
            dynamics: ArmDynamics::new(s.arm.clone()),
            dt_s,
            baseline_ise: vec![1.0; trajectories.len()],
            trajectories,
            saturation_penalty: config.saturation_penalty,
            sweep: None,
        };
        let engine = &loaded.precompensator_rules.engine;
        for k in 0..fitness.trajectories.len() {
            let (ise, _) = fitness.run(engine, k, false);
            if !(ise.is_finite() && ise > 0.0) {
                return Err(Error::invalid(
                    config_origin,
                    format!("ga.fitness.trajectories[{k}]"),
                    format!("the PID alone gives an ISE of {ise} on it; a test trajectory must move the arm"),
                ));
            }
            fitness.baseline_ise[k] = ise;
        }
        Ok(fitness)
    }

    /// The same fitness with a sweep's runs in its test set too.
    pub fn with_sweep(mut self, sweep: super::sweep::SweepTestSet) -> Self {
        self.sweep = Some(sweep);
        self
    }

    /// The test set.
    pub fn trajectories(&self) -> &[JointTrajectory] {
        &self.trajectories
    }

    /// ISE of the PID alone, per trajectory.
    pub fn baseline_ise(&self) -> &[f64] {
        &self.baseline_ise
    }

    /// Φ_F of a precompensator rule base (the same for all three joints, scaled per joint by
    /// the scenario's precompensator settings).
    pub fn cost(&self, engine: &Engine) -> ArmCost {
        PartedCost::cost(self, engine)
    }

    /// One closed-loop run of trajectory `k`: its ISE [rad²·s] and saturated joint steps.
    fn run(&self, engine: &Engine, k: usize, precompensate: bool) -> (f64, u64) {
        let s = &self.scenario;
        let t = &self.trajectories[k];
        let mut config = s.precompensator.clone();
        config.enabled = precompensate;
        let mut pre: [Precompensator; 3] =
            std::array::from_fn(|j| Precompensator::new(engine.clone(), &config, j));
        let q0 = Vector3::from(t.q_rad[0]);
        let mut pids = holding_pids(s, &q0);
        let mut arm = ArmState {
            q_rad: q0,
            qd_rad_per_s: Vector3::zeros(),
        };
        let (mut ise, mut saturated) = (0.0, 0u64);
        for n in 0..t.q_rad.len() - 1 {
            let mut torque = Vector3::zeros();
            for j in 0..3 {
                let step = control_joint(
                    &mut pre[j],
                    &mut pids[j],
                    j,
                    [t.q_rad[n][j], t.qd_rad_per_s[n][j]],
                    [arm.q_rad[j], arm.qd_rad_per_s[j]],
                    self.dt_s,
                    None,
                );
                torque[j] = step.pid_output.torque_nm;
                saturated += u64::from(step.pid_output.saturated);
            }
            arm = self.dynamics.rk4_step(&arm, &torque, self.dt_s);
            let e_sq: f64 = (0..3)
                .map(|j| {
                    let e = t.q_rad[n + 1][j] - arm.q_rad[j];
                    e * e
                })
                .sum();
            if !e_sq.is_finite() {
                return (f64::INFINITY, saturated);
            }
            ise += e_sq * self.dt_s;
        }
        (ise, saturated)
    }
}

/// The scenario's joint references: a kinematic-coordination run (the arm is put exactly on
/// the network's references), so they do not depend on any rule base. Rates are the slopes
/// between samples (the references are ramps between coordinator ticks).
fn scenario_trajectory(loaded: &LoadedScenario, duration_s: f64, dt_s: f64) -> JointTrajectory {
    let mut kinematic = loaded.clone();
    kinematic.scenario.coordination.mode = CoordinationMode::Kinematic;
    kinematic.scenario.timing.duration_s = duration_s;
    let mut collect = Collect(Vec::new());
    Simulation::new(&kinematic).run(&mut collect);
    let q_rad = collect.0;
    let qd_rad_per_s = (0..q_rad.len())
        .map(|n| match q_rad.get(n + 1) {
            Some(next) => std::array::from_fn(|j| (next[j] - q_rad[n][j]) / dt_s),
            None => [0.0; 3],
        })
        .collect();
    JointTrajectory { q_rad, qd_rad_per_s }
}

/// One run of Φ_F's test set: a test trajectory or a run of the sweep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ArmPart {
    /// ISE [rad²·s] and saturated joint steps of a test trajectory.
    Trajectory {
        /// ∫ Σⱼ e² dt.
        ise: f64,
        /// Joint steps at the torque limit.
        saturated: u64,
    },
    /// A sweep run's error [m] (NaN: it diverged).
    Sweep(f64),
}

/// The test trajectories first, then the sweep's runs in sweep order.
impl PartedCost for ArmFitness {
    type Part = ArmPart;
    type Cost = ArmCost;

    fn part_count(&self) -> usize {
        self.trajectories.len() + self.sweep.as_ref().map_or(0, |s| s.len())
    }

    fn part(&self, engine: &Engine, index: usize) -> ArmPart {
        match index.checked_sub(self.trajectories.len()) {
            None => {
                let (ise, saturated) = self.run(engine, index, true);
                ArmPart::Trajectory { ise, saturated }
            }
            Some(run) => ArmPart::Sweep(
                self.sweep
                    .as_ref()
                    .expect("parts past the trajectories are sweep runs")
                    .run_error_m(engine, run),
            ),
        }
    }

    fn combine(&self, parts: Vec<ArmPart>) -> ArmCost {
        let mut ise_ratio = Vec::with_capacity(self.trajectories.len());
        let mut sweep_errors_m = Vec::new();
        let (mut saturated, mut steps) = (0u64, 0u64);
        for (k, part) in parts.into_iter().enumerate() {
            match part {
                ArmPart::Trajectory { ise, saturated: sat } => {
                    ise_ratio.push(ise / self.baseline_ise[k]);
                    saturated += sat;
                    steps += 3 * (self.trajectories[k].q_rad.len() as u64 - 1);
                }
                ArmPart::Sweep(e) => sweep_errors_m.push(e),
            }
        }
        let saturated_fraction = saturated as f64 / steps.max(1) as f64;
        let mean = ise_ratio.iter().sum::<f64>() / ise_ratio.len() as f64;
        let sweep_error_m = self.sweep.as_ref().map(|s| s.aggregate_of(&sweep_errors_m));
        let sweep_cost = self
            .sweep
            .as_ref()
            .zip(sweep_error_m)
            .map_or(0.0, |(s, e)| s.cost_of(e));
        let total = mean + self.saturation_penalty * saturated_fraction + sweep_cost;
        ArmCost {
            total: if total.is_finite() { total } else { DIVERGED_COST },
            ise_ratio,
            saturated_fraction,
            sweep_error_m,
        }
    }
}

/// Minimum-jerk move: q = q0 + Δ·s(u), s = 10u³ − 15u⁴ + 6u⁵, u = t / T; then at rest.
fn move_trajectory(
    start_rad: [f64; 3],
    offset_rad: [f64; 3],
    move_s: f64,
    hold_s: f64,
    dt_s: f64,
) -> JointTrajectory {
    let ticks = ((move_s + hold_s) / dt_s).round() as usize;
    let (mut q_rad, mut qd_rad_per_s) = (Vec::with_capacity(ticks + 1), Vec::with_capacity(ticks + 1));
    for n in 0..=ticks {
        let u = (n as f64 * dt_s / move_s).at_most(1.0);
        let s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
        let ds = 30.0 * u * u * (1.0 - u) * (1.0 - u) / move_s;
        q_rad.push(std::array::from_fn(|j| start_rad[j] + offset_rad[j] * s));
        qd_rad_per_s.push(std::array::from_fn(|j| offset_rad[j] * ds));
    }
    JointTrajectory { q_rad, qd_rad_per_s }
}
