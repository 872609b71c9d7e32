//! One `mm-evolve` run: config and scenario in, evolved FCL (and optionally a recording) out.

use crate::math::Bounded;
use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use super::config::EvolveConfig;
use super::evaluate::{self, PartedCost};
use super::record::{EvolutionHeader, EvolutionRecorder};
use super::sweep::{RuleSlot, SweepTestSet};
use super::{ep, ga, Generation};
use crate::error::{Error, Result};
use crate::fsutil::{same_file, Output};
use crate::scenario::{LoadedScenario, RuleOverrides};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
/// Which rule base to evolve, and how.
pub enum Algorithm {
    /// The GA for the arm precompensator.
    Ga,
    /// The (μ+λ)-EP for the platform controller.
    Ep,
}

impl Algorithm {
    /// "ga" or "ep", as the command line and the recording name it.
    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Ga => "ga",
            Algorithm::Ep => "ep",
        }
    }
}

#[derive(Debug, Clone)]
/// What `mm-evolve` was asked to do.
pub struct JobOptions {
    /// GA or EP.
    pub algorithm: Algorithm,
    /// Unset: every default.
    pub config: Option<PathBuf>,
    /// The evolved rule base's FCL file.
    pub out: PathBuf,
    /// The MCAP recording of the generations, if wanted.
    pub record: Option<PathBuf>,
    /// Fitness evaluations in parallel on this many threads (the result does not depend on it).
    pub threads: usize,
    /// Overrides the config's seed.
    pub seed: Option<u64>,
    /// A sweep file (relative to the working directory) for the evolved rule base's fitness,
    /// instead of the config's `fitness.sweep.file`.
    pub sweep: Option<PathBuf>,
    /// Overwrite existing output files.
    pub force: bool,
    /// Serve the generations live, as they come, over the Foxglove WebSocket protocol.
    pub live: Option<std::sync::Arc<crate::record::live::LiveServer>>,
    /// With `live`: start evolving once a client has subscribed.
    pub wait_for_subscriber: bool,
    /// Set (Ctrl-C, SIGTERM): the run ends after the generation under way, and writes its
    /// best rule base and a whole recording as a run of that many generations would.
    pub stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

#[derive(Debug, Clone, PartialEq)]
/// What a run found.
pub struct JobReport {
    /// GA or EP.
    pub algorithm: Algorithm,
    /// The seed used.
    pub seed: u64,
    /// The last generation.
    pub generations: u32,
    /// The generations the config asked for; more than `generations` when interrupted.
    pub planned_generations: u32,
    /// Fitness evaluations in all.
    pub evaluations: u64,
    /// Fitness (a cost) of the scenario's rule base and of the evolved one.
    pub base_fitness: f64,
    /// The best cost found.
    pub best_fitness: f64,
    /// The base rule base's file.
    pub base_origin: PathBuf,
}

/// Where a run is, for a progress line: the generation just completed and what the run will
/// take in all.
#[derive(Debug, Clone, Copy)]
pub struct Progress<'a> {
    /// The generation just completed.
    pub generation: &'a Generation,
    /// The generations the config asked for.
    pub planned_generations: u32,
    /// Fitness evaluations the whole run takes (the base rule base's not counted).
    pub planned_evaluations: u64,
    /// Simulated runs per evaluation (test trajectories or runs, and the sweep's runs).
    pub runs_per_evaluation: usize,
}

impl Progress<'_> {
    /// The line a terminal shows: generation, best and mean cost, diversity, evaluations and
    /// runs per second, and the time left at that pace. `elapsed_s` is the wall time since
    /// evaluating began; it is never recorded (ARCHITECTURE.md "Determinism").
    pub fn line(&self, elapsed_s: f64) -> String {
        let g = self.generation;
        let rate = g.evaluations as f64 / elapsed_s.at_least(1e-9);
        let left = self.planned_evaluations.saturating_sub(g.evaluations) as f64 / rate.at_least(1e-9);
        format!(
            "generation {}/{}  best {:.6}  mean {:.6}  diversity {:.3}  {:.1} evaluations/s ({:.0} runs/s)  ETA {}",
            g.generation,
            self.planned_generations,
            g.best,
            g.mean,
            g.diversity,
            rate,
            rate * self.runs_per_evaluation as f64,
            duration_text(left)
        )
    }
}

/// "42 s", "3 min 05 s", "2 h 07 min".
pub fn duration_text(seconds: f64) -> String {
    let s = seconds.at_least(0.0).round() as u64;
    match s {
        0..=59 => format!("{s} s"),
        60..=3599 => format!("{} min {:02} s", s / 60, s % 60),
        _ => format!("{} h {:02} min", s / 3600, s % 3600 / 60),
    }
}

/// Loads the config (defaults when none), and the scenario it names relative to it.
pub fn load(config_path: Option<&Path>) -> Result<(EvolveConfig, LoadedScenario)> {
    let config = match config_path {
        Some(p) => EvolveConfig::load(p)?,
        None => EvolveConfig::default(),
    };
    let loaded = match (&config.scenario, config_path) {
        (None, _) => LoadedScenario::default_scenario()?,
        (Some(s), base) => {
            let resolved = match base.and_then(Path::parent) {
                Some(dir) if s.is_relative() => dir.join(s),
                _ => s.clone(),
            };
            let text = match base {
                // An unreadable scenario is the config's `scenario` key's error, at its line.
                Some(config) => crate::input::read_referenced(&resolved, config, "scenario", "scenario")
                    .map_err(|e| match crate::input::read_text(config) {
                        Ok(config_text) => crate::scenario::at_line(e, config, &config_text),
                        Err(_) => e,
                    })?,
                None => crate::input::read_text(&resolved)?,
            };
            LoadedScenario::load_text(&resolved, text, &RuleOverrides::default())?
        }
    };
    Ok((config, loaded))
}

/// Runs the job. `progress` sees every generation as it completes.
pub fn run(options: &JobOptions, progress: &mut dyn FnMut(&Progress)) -> Result<JobReport> {
    let (mut config, loaded) = load(options.config.as_deref())?;
    if let Some(seed) = options.seed {
        config.seed = seed;
    }
    if let Some(file) = &options.sweep {
        sweep_from_command_line(&mut config, options.algorithm, file)?;
    }
    let (problem, base) = build_problem(options, &config, &loaded)?;
    // Outputs are opened before the run, so a bad path fails now rather than after it.
    if let Some(record) = &options.record {
        if same_file(record, &options.out) {
            return Err(Error::invalid(
                record,
                "--record",
                "is the same file as --out; give the recording its own name",
            ));
        }
    }
    let out_file = Output::new(&options.out, options.force, "--out")?;
    let mut out = out_file.create()?;
    let mut recorder = open_recorder(options, &config, &loaded, base)?;
    if let Some(live) = &options.live {
        live.advertise(&[super::record::live_channel()])
            .map_err(|e| Error::invalid(&options.out, "--live", e))?;
        if options.wait_for_subscriber {
            live.wait_for_subscriber(options.stop.as_deref());
        }
    }
    let epoch_nanos = loaded.scenario.timing.epoch_nanos;
    let plan = Plan::of(&problem, &config);
    let mut write_error = None;
    let mut last_generation = 0;
    let mut on_generation = |g: &Generation| {
        last_generation = g.generation;
        if let Some(live) = &options.live {
            let (t, message) = super::record::generation_message(options.algorithm.name(), epoch_nanos, g);
            live.log(
                super::record::LIVE_CHANNEL_ID,
                t,
                &prost::Message::encode_to_vec(&message),
            );
        }
        if let (Some(r), None) = (recorder.as_mut(), &write_error) {
            if let Err(e) = r.write(g) {
                write_error = Some(e);
            }
        }
        progress(&Progress {
            generation: g,
            planned_generations: plan.generations,
            planned_evaluations: plan.evaluations,
            runs_per_evaluation: plan.runs_per_evaluation,
        });
        let stop = options.stop.as_ref();
        if stop.is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed)) {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    let threads = options.threads.max(1);
    let evolved = evolve(&problem, &config, &base.engine, threads, &mut on_generation);
    let text = rule_base_text(
        options.algorithm,
        &config,
        base,
        &evolved,
        last_generation,
        plan.generations,
    );
    out.write_all(text.as_bytes())
        .and_then(|()| out.flush())
        .map_err(|e| Error::io(&options.out, e))?;
    drop(out);
    out_file.commit()?;
    // The rule base is written even when the recording failed: the run is not lost.
    if let Some(e) = write_error {
        return Err(e);
    }
    if let Some(r) = recorder {
        r.finish(&text)?;
    }
    Ok(JobReport {
        algorithm: options.algorithm,
        seed: config.seed,
        generations: last_generation,
        planned_generations: plan.generations,
        evaluations: evolved.evaluations,
        base_fitness: evolved.base_fitness,
        best_fitness: evolved.best_fitness,
        base_origin: base.origin.clone(),
    })
}

/// `--sweep FILE` replaces (or adds) the evolved rule base's fitness sweep. The path is
/// relative to the working directory, which the joined path keeps (a sweep in the config is
/// relative to the config).
fn sweep_from_command_line(config: &mut EvolveConfig, algorithm: Algorithm, file: &Path) -> Result<()> {
    let fitness_sweep = match algorithm {
        Algorithm::Ga => &mut config.ga.fitness.sweep,
        Algorithm::Ep => &mut config.ep.fitness.sweep,
    };
    let cwd = std::env::current_dir().map_err(|e| Error::io(file, e))?;
    let file = cwd.join(file);
    match fitness_sweep {
        Some(s) => s.file = file,
        None => {
            *fitness_sweep = Some(super::sweep::SweepFitnessConfig {
                file,
                metric: Default::default(),
                aggregate: Default::default(),
                weight_per_mm: 1.0,
            })
        }
    }
    Ok(())
}

/// The problem and the rule base it starts from. Built (and the test set checked) before any
/// output is opened, so a config the fitness cannot use leaves no empty files behind.
fn build_problem<'a>(
    options: &JobOptions,
    config: &EvolveConfig,
    loaded: &'a LoadedScenario,
) -> Result<(Problem, &'a crate::scenario::RuleBase)> {
    let config_origin = options
        .config
        .clone()
        .unwrap_or_else(|| PathBuf::from("<default>"));
    let config_dir = options
        .config
        .as_deref()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .unwrap_or_default();
    Ok(match options.algorithm {
        Algorithm::Ga => {
            let mut problem = ga::GaProblem::new(loaded, &config.ga.fitness, &config_origin)?;
            if let Some(s) = &config.ga.fitness.sweep {
                let set = SweepTestSet::load(s, &config_dir, RuleSlot::Precompensator)?;
                problem.fitness = problem.fitness.with_sweep(set);
            }
            (Problem::Ga(Box::new(problem)), &loaded.precompensator_rules)
        }
        Algorithm::Ep => {
            let mut problem = ep::EpProblem::new(loaded, &config.ep.fitness)?;
            if let Some(s) = &config.ep.fitness.sweep {
                let set = SweepTestSet::load(s, &config_dir, RuleSlot::Platform)?;
                problem.fitness = problem.fitness.with_sweep(set);
            }
            (Problem::Ep(Box::new(problem)), &loaded.platform_rules)
        }
    })
}

/// The evolution's recording, when `--record` asked for one.
fn open_recorder(
    options: &JobOptions,
    config: &EvolveConfig,
    loaded: &LoadedScenario,
    base: &crate::scenario::RuleBase,
) -> Result<Option<EvolutionRecorder<std::io::BufWriter<std::fs::File>>>> {
    let Some(path) = &options.record else {
        return Ok(None);
    };
    let config_toml = config.to_toml();
    let scenario_toml = crate::scenario::to_toml(&loaded.scenario);
    EvolutionRecorder::create(
        path,
        options.force,
        &EvolutionHeader {
            algorithm: options.algorithm.name(),
            seed: config.seed,
            config_toml: &config_toml,
            scenario_toml: &scenario_toml,
            base_rules_fcl: &base.text,
            epoch_nanos: loaded.scenario.timing.epoch_nanos,
        },
    )
    .map(Some)
}

/// What the config asks of a run, for the progress line.
struct Plan {
    generations: u32,
    /// Fitness evaluations in all (the base rule base's not counted).
    evaluations: u64,
    runs_per_evaluation: usize,
}

impl Plan {
    fn of(problem: &Problem, config: &EvolveConfig) -> Plan {
        match problem {
            Problem::Ga(p) => {
                let c = &config.ga;
                let per_generation = (c.population - c.elite) as u64;
                Plan {
                    generations: c.generations as u32,
                    evaluations: c.population as u64 + c.generations as u64 * per_generation,
                    runs_per_evaluation: p.fitness.part_count(),
                }
            }
            Problem::Ep(p) => {
                let c = &config.ep;
                Plan {
                    generations: c.generations as u32,
                    evaluations: c.mu as u64 + c.generations as u64 * c.lambda as u64,
                    runs_per_evaluation: p.fitness.part_count(),
                }
            }
        }
    }
}

/// The FCL file: a comment saying how the rule base was evolved and what it scores, then the
/// block.
fn rule_base_text(
    algorithm: Algorithm,
    config: &EvolveConfig,
    base: &crate::scenario::RuleBase,
    evolved: &Evolved,
    last_generation: u32,
    planned_generations: u32,
) -> String {
    let describe = if last_generation < planned_generations {
        format!(
            "{}; interrupted after generation {last_generation} (the best of it, as a run of {last_generation} generations gives)",
            evolved.describe
        )
    } else {
        evolved.describe.clone()
    };
    format!(
        "(* Evolved by {} {}: {describe}; seed {}.\n   Fitness (a cost, lower is better) {:.6}; the base rule base {} has {:.6}.\n   Antecedents and terms are the base's. *)\n{}",
        crate::format::program_version(),
        algorithm.name(),
        config.seed,
        evolved.best_fitness,
        base.origin.display(),
        evolved.base_fitness,
        crate::fuzzy::fcl::write(&evolved.block),
    )
}

/// The GA's or the EP's problem.
enum Problem {
    Ga(Box<ga::GaProblem>),
    Ep(Box<ep::EpProblem>),
}

/// What a run found, and how it was run, for the FCL header.
struct Evolved {
    block: crate::fuzzy::FunctionBlock,
    base_fitness: f64,
    best_fitness: f64,
    evaluations: u64,
    describe: String,
}

/// Runs the GA or the EP; `base` is the rule base the problem starts from, scored too.
fn evolve(
    problem: &Problem,
    config: &EvolveConfig,
    base: &crate::fuzzy::Engine,
    threads: usize,
    on_generation: &mut dyn FnMut(&Generation) -> ControlFlow<()>,
) -> Evolved {
    // Each arm: the base's cost first, then the run, then how it was run.
    let (base_fitness, (block, best_fitness, evaluations), describe) = match problem {
        Problem::Ga(problem) => {
            let base_fitness =
                evaluate::costs(&problem.fitness, std::slice::from_ref(base), threads)[0].total;
            let o = ga::run(problem, &config.ga, config.seed, threads, on_generation);
            let c = &config.ga;
            let describe = format!(
                "GA, eq. (28): D = {}, {} generations, {:?} selection, {:?} crossover (p = {}), mutation p = {}, elite {}",
                c.population, c.generations, c.selection, c.crossover, c.crossover_probability, c.mutation_probability, c.elite
            );
            (base_fitness, (o.block, o.best_cost, o.evaluations), describe)
        }
        Problem::Ep(problem) => {
            let base_fitness = evaluate::costs(&problem.fitness, std::slice::from_ref(base), threads)[0];
            let o = ep::run(problem, &config.ep, config.seed, threads, on_generation);
            let c = &config.ep;
            let describe = format!(
                "(mu+lambda)-EP, eq. (33): mu = {}, lambda = {}, {} generations, initial sigma {} deg",
                c.mu, c.lambda, c.generations, c.initial_sigma_deg
            );
            (base_fitness, (o.block, o.best_cost, o.evaluations), describe)
        }
    };
    Evolved {
        block,
        base_fitness,
        best_fitness,
        evaluations,
        describe,
    }
}
