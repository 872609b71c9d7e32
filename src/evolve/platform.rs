//! f of the EP: how well a steering rule base drives the platform alone to a point.
//!
//! Every start pose is run towards every goal, the controller at the coordinator period, the
//! odometry at the arm period, as in the full simulation. A run that brings B within
//! `tolerance_m` of the goal costs its time relative to the straight line driven at full
//! speed, plus `path_weight` × the path's excess length over that line; a run that has not
//! arrived by `max_time_s` costs `failure_penalty` plus its remaining distance relative to the
//! line. A tracking run chases a goal moving along a line, handed to the controller one
//! control period ahead (as the network hands the platform its next reference); it costs
//! `track_weight` × the RMS distance from B to the goal it was given one period earlier,
//! relative to the distance the goal moves in a period. The scenario run is the scenario
//! itself, closed loop for `scenario_duration_s`; it costs `scenario_weight_per_mm` × its RMS
//! end-effector error in millimetres. f is the mean over all runs.

use super::config::{PlatformFitnessConfig, Track};
use super::evaluate::PartedCost;
use crate::control::{PlatformControlInput, PlatformController};
use crate::fuzzy::Engine;
use crate::math::Bounded;
use crate::math::{hypot, rad_from_deg};
use crate::model::PlatformParams;
use crate::scenario::LoadedScenario;

#[derive(Debug, Clone)]
/// f, the platform controller's fitness: reaching, tracking and closed-loop runs.
pub struct PlatformFitness {
    loaded: LoadedScenario,
    runs: Vec<Run>,
    config: PlatformFitnessConfig,
    sweep: Option<super::sweep::SweepTestSet>,
}

/// One reaching run: B's start and heading, the goal, the straight-line distance.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Run {
    start_b_m: [f64; 2],
    heading_rad: f64,
    goal_m: [f64; 2],
    straight_m: f64,
}

/// The outcome of one run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reach {
    /// Time of arrival; `None` when the run failed.
    pub reached_s: Option<f64>,
    /// Length of B's path.
    pub path_length_m: f64,
    /// The straight-line distance.
    pub straight_m: f64,
    /// Distance left at the end.
    pub final_distance_m: f64,
    /// The run's cost.
    pub cost: f64,
}

impl PlatformFitness {
    /// The test set of `config`, for the scenario's platform.
    pub fn new(loaded: &LoadedScenario, config: &PlatformFitnessConfig) -> Self {
        let mut runs = Vec::new();
        for s in &config.starts {
            for g in &config.goals {
                let straight_m = hypot(g.x_m - s.x_m, g.y_m - s.y_m);
                // A goal on the start is no test of steering.
                if straight_m > config.tolerance_m {
                    runs.push(Run {
                        start_b_m: [s.x_m, s.y_m],
                        heading_rad: rad_from_deg(s.heading_deg),
                        goal_m: [g.x_m, g.y_m],
                        straight_m,
                    });
                }
            }
        }
        PlatformFitness {
            loaded: loaded.clone(),
            runs,
            config: config.clone(),
            sweep: None,
        }
    }

    /// The same fitness with a sweep's runs in its test set too: weight × their aggregate
    /// error in millimetres is added to the mean run cost.
    pub fn with_sweep(mut self, sweep: super::sweep::SweepTestSet) -> Self {
        self.sweep = Some(sweep);
        self
    }

    /// Runs per evaluation.
    pub(crate) fn run_count(&self) -> usize {
        self.runs.len() + self.config.tracks.len() + usize::from(self.config.scenario_duration_s > 0.0)
    }

    fn controller(&self, engine: &Engine) -> PlatformController {
        let s = &self.loaded.scenario;
        PlatformController::new(engine.clone(), s.platform_controller.clone(), s.platform.clone())
    }

    /// f of a steering rule base: the mean run cost.
    pub fn cost(&self, engine: &Engine) -> f64 {
        PartedCost::cost(self, engine)
    }

    /// Every reaching run's outcome, in (start, goal) order.
    pub fn reaches(&self, engine: &Engine) -> Vec<Reach> {
        let controller = self.controller(engine);
        let params = &self.loaded.scenario.platform;
        self.runs
            .iter()
            .map(|run| self.reach(&controller, params, run))
            .collect()
    }

    /// RMS end-effector error of the scenario's closed-loop run with this rule base, if the
    /// test set has it.
    pub(crate) fn scenario_error_m(&self, engine: &Engine) -> Option<f64> {
        if self.config.scenario_duration_s <= 0.0 {
            return None;
        }
        let mut loaded = self.loaded.clone();
        loaded.scenario.timing.duration_s = self.config.scenario_duration_s;
        loaded.platform_rules.engine = engine.clone();
        Some(
            crate::sim::run(&loaded, &mut crate::sim::NoObserver)
                .whole_run
                .rms_m(),
        )
    }

    /// Every tracking run's relative RMS lag, in config order.
    pub fn tracking(&self, engine: &Engine) -> Vec<f64> {
        let controller = self.controller(engine);
        self.config
            .tracks
            .iter()
            .map(|track| self.track_lag(&controller, track))
            .collect()
    }

    /// A tracking run's RMS lag relative to the distance its goal moves in a period.
    fn track_lag(&self, controller: &PlatformController, track: &Track) -> f64 {
        let s = &self.loaded.scenario;
        let t = &s.timing;
        let dt_s = t.arm_period_nanos as f64 * 1e-9;
        let period_s = t.coordinator_period_nanos as f64 * 1e-9;
        let ticks_per_control = t.coordinator_period_nanos / t.arm_period_nanos;
        let params = &s.platform;
        let (dx, dy) = (track.to.x_m - track.from.x_m, track.to.y_m - track.from.y_m);
        let length_m = hypot(dx, dy);
        let duration_s = length_m / track.speed_mps;
        let goal_at = |t_s: f64| {
            let u = (t_s / duration_s).at_most(1.0);
            [track.from.x_m + u * dx, track.from.y_m + u * dy]
        };
        let heading_rad = crate::math::atan2(dy, dx);
        let mut state = params.state_with_control_point(track.from.x_m, track.from.y_m, heading_rad);
        let controls = (duration_s / period_s).ceil() as u64;
        let mut sum_sq_m2 = 0.0;
        let mut given = goal_at(0.0);
        for k in 0..controls {
            let (x, y) = params.control_point_m(&state);
            if k > 0 {
                sum_sq_m2 += (given[0] - x) * (given[0] - x) + (given[1] - y) * (given[1] - y);
            }
            given = goal_at((k + 1) as f64 * period_s);
            let out = controller.step(&PlatformControlInput {
                goal_x_m: given[0],
                goal_y_m: given[1],
                b_x_m: x,
                b_y_m: y,
                heading_rad: state.heading_rad,
            });
            for _ in 0..ticks_per_control {
                state = params.step(&state, &out.wheels, dt_s);
            }
        }
        let rms_m = crate::math::sqrt(sum_sq_m2 / (controls.max(2) - 1) as f64);
        rms_m / (track.speed_mps * period_s)
    }

    fn reach(&self, controller: &PlatformController, params: &PlatformParams, run: &Run) -> Reach {
        let t = &self.loaded.scenario.timing;
        let c = &self.config;
        let dt_s = t.arm_period_nanos as f64 * 1e-9;
        let ticks_per_control = t.coordinator_period_nanos / t.arm_period_nanos;
        let max_ticks = (c.max_time_s / dt_s).round() as u64;
        let mut state = params.state_with_control_point(run.start_b_m[0], run.start_b_m[1], run.heading_rad);
        let mut b = run.start_b_m;
        let mut path_length_m = 0.0;
        let mut wheels = Default::default();
        let distance = |b: [f64; 2]| hypot(run.goal_m[0] - b[0], run.goal_m[1] - b[1]);
        let mut reached_s = None;
        for tick in 0..max_ticks {
            if tick % ticks_per_control == 0 {
                let out = controller.step(&PlatformControlInput {
                    goal_x_m: run.goal_m[0],
                    goal_y_m: run.goal_m[1],
                    b_x_m: b[0],
                    b_y_m: b[1],
                    heading_rad: state.heading_rad,
                });
                wheels = out.wheels;
            }
            state = params.step(&state, &wheels, dt_s);
            let (x, y) = params.control_point_m(&state);
            path_length_m += hypot(x - b[0], y - b[1]);
            b = [x, y];
            if distance(b) < c.tolerance_m {
                reached_s = Some((tick + 1) as f64 * dt_s);
                break;
            }
        }
        let final_distance_m = distance(b);
        let ideal_s = run.straight_m / self.loaded.scenario.platform_controller.max_speed_mps;
        let cost = match reached_s {
            Some(t_s) => t_s / ideal_s + c.path_weight * (path_length_m / run.straight_m - 1.0).at_least(0.0),
            None => c.failure_penalty + final_distance_m / run.straight_m,
        };
        Reach {
            reached_s,
            path_length_m,
            straight_m: run.straight_m,
            final_distance_m,
            cost: if cost.is_finite() {
                cost
            } else {
                super::arm::DIVERGED_COST
            },
        }
    }
}

/// One run of f's test set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlatformPart {
    /// A reaching run.
    Reach(Reach),
    /// A tracking run's relative RMS lag.
    Track(f64),
    /// The scenario run's RMS end-effector error [m].
    Scenario(f64),
    /// A sweep run's error [m] (NaN: it diverged).
    Sweep(f64),
}

/// Reaching runs, tracking runs, the scenario run, then the sweep's runs in sweep order.
impl PartedCost for PlatformFitness {
    type Part = PlatformPart;
    type Cost = f64;

    fn part_count(&self) -> usize {
        self.run_count() + self.sweep.as_ref().map_or(0, |s| s.len())
    }

    fn part(&self, engine: &Engine, index: usize) -> PlatformPart {
        let (reaching, tracks) = (self.runs.len(), self.config.tracks.len());
        let scenario = usize::from(self.config.scenario_duration_s > 0.0);
        if index < reaching {
            let params = &self.loaded.scenario.platform;
            PlatformPart::Reach(self.reach(&self.controller(engine), params, &self.runs[index]))
        } else if index < reaching + tracks {
            PlatformPart::Track(
                self.track_lag(&self.controller(engine), &self.config.tracks[index - reaching]),
            )
        } else if index < reaching + tracks + scenario {
            PlatformPart::Scenario(
                self.scenario_error_m(engine)
                    .expect("the test set has a scenario run"),
            )
        } else {
            let sweep = self.sweep.as_ref().expect("parts past the runs are sweep runs");
            PlatformPart::Sweep(sweep.run_error_m(engine, index - reaching - tracks - scenario))
        }
    }

    fn combine(&self, parts: Vec<PlatformPart>) -> f64 {
        let (mut reaches, mut lags, mut scenario, mut sweep_errors_m) =
            (Vec::new(), Vec::new(), None, Vec::new());
        for part in parts {
            match part {
                PlatformPart::Reach(r) => reaches.push(r.cost),
                PlatformPart::Track(t) => lags.push(t),
                PlatformPart::Scenario(e) => scenario = Some(e),
                PlatformPart::Sweep(e) => sweep_errors_m.push(e),
            }
        }
        let n = self.run_count();
        let sweep = self
            .sweep
            .as_ref()
            .map_or(0.0, |s| s.cost_of(s.aggregate_of(&sweep_errors_m)));
        if n == 0 {
            return if sweep.is_finite() {
                sweep
            } else {
                super::arm::DIVERGED_COST
            };
        }
        let reaching: f64 = reaches.iter().sum();
        let tracking: f64 = lags.iter().map(|t| self.config.track_weight * t).sum();
        let scenario = scenario.map_or(0.0, |rms_m| self.config.scenario_weight_per_mm * rms_m * 1e3);
        let f = (reaching + tracking + scenario) / n as f64 + sweep;
        if f.is_finite() {
            f
        } else {
            super::arm::DIVERGED_COST
        }
    }
}
