//! The evolution config: one TOML file, every field defaulted, unknown keys rejected, ranges
//! checked with the field named (as scenarios are).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// Everything `mm-evolve` can be told (`fixtures/defaults/evolve.toml` writes out every default).
pub struct EvolveConfig {
    /// The scenario that supplies the plant, the controllers' settings and the rule bases whose
    /// antecedents are kept (relative to the config file). Unset: the default scenario.
    pub scenario: Option<PathBuf>,
    /// Every random draw derives from (seed, generation, index); `--seed` overrides it.
    pub seed: u64,
    /// The GA for the precompensator.
    pub ga: GaConfig,
    /// The EP for the platform controller.
    pub ep: EpConfig,
}

impl Default for EvolveConfig {
    fn default() -> Self {
        EvolveConfig {
            scenario: None,
            seed: 1,
            ga: GaConfig::default(),
            ep: EpConfig::default(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
/// How the GA picks parents.
pub enum Selection {
    /// The best of `tournament_size` individuals drawn with replacement.
    Tournament,
    /// Fitness-proportional, with fitness 1 / (1 + Φ_F) since Φ_F is a cost.
    Roulette,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
/// How two parents make a child.
pub enum Crossover {
    /// One cut: the first parent's genes up to it, the second's after.
    OnePoint,
    /// Each gene from either parent with probability ½.
    Uniform,
}

/// GA = {M(t), l, D, Φ_F, sel, pcross, pmut}, eq. (28): l is the rule count of the base rule
/// base (49 for 7×7), the alleles are its output terms (S_m).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GaConfig {
    /// D.
    pub population: usize,
    /// Generations after the initial population.
    pub generations: usize,
    /// Tournament or roulette.
    pub selection: Selection,
    /// Contestants per tournament.
    pub tournament_size: usize,
    /// One-point or uniform.
    pub crossover: Crossover,
    /// pcross: the chance that a child is a crossover of its two parents (else a copy of the
    /// first).
    pub crossover_probability: f64,
    /// pmut: per gene, the chance of becoming another element of S_m.
    pub mutation_probability: f64,
    /// The best this many pass unchanged to the next generation.
    pub elite: usize,
    /// Φ_F: the test set and its weights.
    pub fitness: ArmFitnessConfig,
}

impl Default for GaConfig {
    fn default() -> Self {
        GaConfig {
            population: 50,
            generations: 100,
            selection: Selection::Tournament,
            tournament_size: 3,
            crossover: Crossover::OnePoint,
            crossover_probability: 0.9,
            mutation_probability: 0.02,
            elite: 2,
            fitness: ArmFitnessConfig::default(),
        }
    }
}

/// Φ_F for the precompensator: closed-loop runs of the arm alone (PID + precompensator + the
/// arm's dynamics) along test trajectories.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmFitnessConfig {
    /// Added per unit of the fraction of joint steps whose torque hit its limit.
    pub saturation_penalty: f64,
    /// The test set.
    pub trajectories: Vec<ArmTrajectory>,
    /// A sweep as a test set as well: its aggregate error × weight is added to Φ_F.
    pub sweep: Option<super::sweep::SweepFitnessConfig>,
}

impl Default for ArmFitnessConfig {
    fn default() -> Self {
        ArmFitnessConfig {
            saturation_penalty: 10.0,
            trajectories: vec![
                ArmTrajectory::Scenario { duration_s: 4.0 },
                ArmTrajectory::Move {
                    offset_rad: [0.2, -0.15, 0.25],
                    move_s: 1.0,
                    hold_s: 0.5,
                },
            ],
            sweep: None,
        }
    }
}

/// A joint-space reference for the arm-only runs, starting at rest in the scenario's initial
/// posture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ArmTrajectory {
    /// The joint references the scenario's task produces (the network in kinematic
    /// coordination) over its first `duration_s`: the motion the controller must serve.
    Scenario {
        /// How much of the scenario's references.
        duration_s: f64,
    },
    /// A minimum-jerk (quintic) move by `offset_rad` in `move_s`, then `hold_s` at rest.
    Move {
        /// The move per joint.
        offset_rad: [f64; 3],
        /// Duration of the move.
        move_s: f64,
        /// Time at rest after it.
        hold_s: f64,
    },
}

/// EP = {I(t), L, μ, λ, sel, pmut, f, g}, eq. (33).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpConfig {
    /// μ, the parents kept.
    pub mu: usize,
    /// λ, the offspring per generation.
    pub lambda: usize,
    /// Generations after the initial population.
    pub generations: usize,
    /// σ of every consequent in the first population.
    pub initial_sigma_deg: f64,
    /// σ never falls below this, so the search never freezes completely.
    pub min_sigma_deg: f64,
    /// The first population holds the base rule base's consequents (its terms' values) as
    /// one individual, beside μ − 1 random ones: evolution refines the expert's rules.
    pub include_base: bool,
    /// f: the test set and its weights.
    pub fitness: PlatformFitnessConfig,
}

impl Default for EpConfig {
    fn default() -> Self {
        EpConfig {
            mu: 15,
            lambda: 30,
            generations: 150,
            initial_sigma_deg: 20.0,
            min_sigma_deg: 0.5,
            include_base: true,
            fitness: PlatformFitnessConfig::default(),
        }
    }
}

/// Where a reaching run starts: the control point B and the heading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartPose {
    /// B's start, world x.
    pub x_m: f64,
    /// B's start, world y.
    pub y_m: f64,
    /// The start heading.
    pub heading_deg: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// A goal for B.
pub struct Goal {
    /// World x.
    pub x_m: f64,
    /// World y.
    pub y_m: f64,
}

/// A tracking run: the goal moves from `from` to `to` at `speed_mps`, given to the controller
/// one control period ahead, as the network gives the platform its next reference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Track {
    /// Where the goal starts.
    pub from: Goal,
    /// Where it stops.
    pub to: Goal,
    /// How fast it moves.
    pub speed_mps: f64,
}

/// f for the platform controller: reaching runs of the platform alone from every start to
/// every goal, and tracking runs of a moving goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlatformFitnessConfig {
    /// Start poses of the reaching runs.
    pub starts: Vec<StartPose>,
    /// Goals of the reaching runs (every start to every goal).
    pub goals: Vec<Goal>,
    /// In the chapter's task the platform chases the network's reference a few millimetres
    /// ahead, where reaching runs (which end at `tolerance_m`) never test the rules.
    pub tracks: Vec<Track>,
    /// Weight of each tracking run's cost: its RMS distance behind the reference, relative to
    /// the distance the reference moves in a control period.
    pub track_weight: f64,
    /// The scenario itself, closed loop (network, arm and platform) for this long (0: not
    /// run): the platform's rules must also serve the coordination they are part of.
    pub scenario_duration_s: f64,
    /// Weight of that run's RMS end-effector error, per millimetre.
    pub scenario_weight_per_mm: f64,
    /// A run that has not come within `tolerance_m` of its goal by then failed.
    pub max_time_s: f64,
    /// "Reached" means B within this of the goal.
    pub tolerance_m: f64,
    /// Weight of the path's excess length over the straight line (relative).
    pub path_weight: f64,
    /// Cost of a failed run, plus its remaining distance relative to the straight line.
    pub failure_penalty: f64,
    /// A sweep as a test set as well: its aggregate error × weight is added to f.
    pub sweep: Option<super::sweep::SweepFitnessConfig>,
}

impl Default for PlatformFitnessConfig {
    fn default() -> Self {
        let start = |heading_deg| StartPose {
            x_m: 0.0,
            y_m: 0.0,
            heading_deg,
        };
        PlatformFitnessConfig {
            starts: vec![start(0.0), start(90.0), start(180.0), start(-120.0)],
            goals: vec![
                Goal { x_m: 3.0, y_m: 0.5 },
                Goal { x_m: 1.0, y_m: 2.0 },
                Goal { x_m: -1.5, y_m: -1.0 },
            ],
            // The chapter's P1 → P2 reference for B: 4 m diagonal in 20 s.
            tracks: vec![Track {
                from: Goal { x_m: 0.0, y_m: 0.0 },
                to: Goal { x_m: 4.0, y_m: 4.0 },
                speed_mps: 0.28,
            }],
            track_weight: 10.0,
            scenario_duration_s: 5.0,
            scenario_weight_per_mm: 100.0,
            max_time_s: 20.0,
            tolerance_m: 0.01,
            path_weight: 2.0,
            failure_penalty: 10.0,
            sweep: None,
        }
    }
}

impl EvolveConfig {
    /// Reads and validates a config file; errors name the file and the line or field.
    pub fn load(path: &Path) -> Result<Self> {
        let text = crate::input::read_text(path)?;
        let config = Self::parse(&text, path)?;
        config.validate(path)?;
        Ok(config)
    }

    /// Parses a config; syntax errors and unknown keys name the line, bad values the field.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        crate::input::parse_toml(text, path)
    }

    /// Every field with its value, defaults included: what a recording of the run stores.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serialises")
    }

    /// Every field in range; the first problem is reported, naming its dotted field.
    pub fn validate(&self, origin: &Path) -> Result<()> {
        let c = Check { origin };
        self.validate_ga(&c)?;
        self.validate_ep(&c)
    }

    fn validate_ga(&self, c: &Check) -> Result<()> {
        let ga = &self.ga;
        c.count("ga.population", ga.population, 2, MAX_POPULATION)?;
        c.count("ga.generations", ga.generations, 1, MAX_GENERATIONS)?;
        c.count("ga.tournament_size", ga.tournament_size, 1, MAX_POPULATION)?;
        if ga.tournament_size > ga.population {
            c.err(
                "ga.tournament_size",
                format!(
                    "must not exceed ga.population ({}), got {}",
                    ga.population, ga.tournament_size
                ),
            )?;
        }
        c.probability("ga.crossover_probability", ga.crossover_probability)?;
        c.probability("ga.mutation_probability", ga.mutation_probability)?;
        if ga.elite >= ga.population {
            c.err(
                "ga.elite",
                format!(
                    "must be below ga.population ({}), got {}",
                    ga.population, ga.elite
                ),
            )?;
        }
        c.non_negative("ga.fitness.saturation_penalty", ga.fitness.saturation_penalty)?;
        if let Some(sw) = &ga.fitness.sweep {
            c.non_negative("ga.fitness.sweep.weight_per_mm", sw.weight_per_mm)?;
        }
        if ga.fitness.trajectories.is_empty() {
            c.err(
                "ga.fitness.trajectories",
                "the test set is empty: give at least one trajectory".into(),
            )?;
        }
        for (k, t) in ga.fitness.trajectories.iter().enumerate() {
            let field = |name: &str| format!("ga.fitness.trajectories[{k}].{name}");
            match t {
                ArmTrajectory::Scenario { duration_s } => {
                    c.seconds(&field("duration_s"), *duration_s, false)?
                }
                ArmTrajectory::Move {
                    offset_rad,
                    move_s,
                    hold_s,
                } => {
                    for v in offset_rad {
                        c.finite(&field("offset_rad"), *v)?;
                    }
                    if offset_rad.iter().all(|v| *v == 0.0) {
                        c.err(
                            &field("offset_rad"),
                            "is all zero: the move would not move the arm".into(),
                        )?;
                    }
                    c.seconds(&field("move_s"), *move_s, false)?;
                    c.seconds(&field("hold_s"), *hold_s, true)?;
                }
            }
        }

        Ok(())
    }

    fn validate_ep(&self, c: &Check) -> Result<()> {
        let ep = &self.ep;
        c.count("ep.mu", ep.mu, 1, MAX_POPULATION)?;
        c.count("ep.lambda", ep.lambda, 1, MAX_POPULATION)?;
        c.count("ep.generations", ep.generations, 1, MAX_GENERATIONS)?;
        c.positive("ep.initial_sigma_deg", ep.initial_sigma_deg)?;
        c.positive("ep.min_sigma_deg", ep.min_sigma_deg)?;
        if let Some(sw) = &ep.fitness.sweep {
            c.non_negative("ep.fitness.sweep.weight_per_mm", sw.weight_per_mm)?;
        }
        let f = &ep.fitness;
        if f.starts.is_empty() {
            c.err(
                "ep.fitness.starts",
                "the test set is empty: give at least one start pose".into(),
            )?;
        }
        if f.goals.is_empty() {
            c.err(
                "ep.fitness.goals",
                "the test set is empty: give at least one goal".into(),
            )?;
        }
        for (k, s) in f.starts.iter().enumerate() {
            for (name, v) in [("x_m", s.x_m), ("y_m", s.y_m), ("heading_deg", s.heading_deg)] {
                c.finite(&format!("ep.fitness.starts[{k}].{name}"), v)?;
            }
        }
        for (k, g) in f.goals.iter().enumerate() {
            for (name, v) in [("x_m", g.x_m), ("y_m", g.y_m)] {
                c.finite(&format!("ep.fitness.goals[{k}].{name}"), v)?;
            }
        }
        for (k, t) in f.tracks.iter().enumerate() {
            let field = |name: &str| format!("ep.fitness.tracks[{k}].{name}");
            for (name, v) in [
                ("from.x_m", t.from.x_m),
                ("from.y_m", t.from.y_m),
                ("to.x_m", t.to.x_m),
                ("to.y_m", t.to.y_m),
            ] {
                c.finite(&field(name), v)?;
            }
            c.positive(&field("speed_mps"), t.speed_mps)?;
            if t.from == t.to {
                c.err(&field("to"), "equals from: the goal would not move".into())?;
            }
        }
        c.non_negative("ep.fitness.track_weight", f.track_weight)?;
        c.seconds("ep.fitness.scenario_duration_s", f.scenario_duration_s, true)?;
        c.non_negative("ep.fitness.scenario_weight_per_mm", f.scenario_weight_per_mm)?;
        c.seconds("ep.fitness.max_time_s", f.max_time_s, false)?;
        c.positive("ep.fitness.tolerance_m", f.tolerance_m)?;
        c.non_negative("ep.fitness.path_weight", f.path_weight)?;
        c.non_negative("ep.fitness.failure_penalty", f.failure_penalty)?;
        Ok(())
    }
}

/// Largest population, μ or λ.
pub(crate) const MAX_POPULATION: usize = 10_000;
/// Most generations.
pub(crate) const MAX_GENERATIONS: usize = 100_000;
/// Longest simulated test case, in seconds.
pub(crate) const MAX_TEST_SECONDS: f64 = 3600.0;

/// The range checks of [`EvolveConfig::validate`], each an error naming the field.
struct Check<'a> {
    origin: &'a Path,
}

impl Check<'_> {
    fn err(&self, field: &str, message: String) -> Result<()> {
        Err(Error::invalid(self.origin, field, message))
    }

    fn probability(&self, field: &str, p: f64) -> Result<()> {
        if (0.0..=1.0).contains(&p) {
            Ok(())
        } else {
            self.err(field, format!("must be a probability in [0, 1], got {p}"))
        }
    }

    fn positive(&self, field: &str, v: f64) -> Result<()> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            self.err(field, format!("must be a positive number, got {v}"))
        }
    }

    fn non_negative(&self, field: &str, v: f64) -> Result<()> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            self.err(field, format!("must be a non-negative number, got {v}"))
        }
    }

    /// A count in `min..=max`: the upper bound keeps memory and time finite (a population
    /// of 10⁹ would ask for tens of gigabytes).
    fn count(&self, field: &str, v: usize, min: usize, max: usize) -> Result<()> {
        if (min..=max).contains(&v) {
            Ok(())
        } else {
            self.err(field, format!("must be {min} to {max}, got {v}"))
        }
    }

    /// A duration of simulated time: positive (or zero when `zero_ok`) and at most
    /// [`MAX_TEST_SECONDS`], since every fitness evaluation simulates it.
    fn seconds(&self, field: &str, v: f64, zero_ok: bool) -> Result<()> {
        let low_ok = if zero_ok { v >= 0.0 } else { v > 0.0 };
        if v.is_finite() && low_ok && v <= MAX_TEST_SECONDS {
            Ok(())
        } else {
            let low = if zero_ok { "0" } else { "above 0" };
            self.err(
                field,
                format!("must be {low} and at most {MAX_TEST_SECONDS} s, got {v}"),
            )
        }
    }

    fn finite(&self, field: &str, v: f64) -> Result<()> {
        if v.is_finite() {
            Ok(())
        } else {
            self.err(field, format!("must be a finite number, got {v}"))
        }
    }
}
