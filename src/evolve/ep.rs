//! The (μ+λ)-EP of §4.2, eq. (33): an individual is the L consequents (floating point, in
//! [−90°, 90°]) and their L standard deviations; offspring by Gaussian mutation with
//! self-adaptive, log-normal σ; the best μ of parents and offspring survive.
//!
//! Mutation (Schwefel's rule, as in Bäck's EP): with one N(0,1) draw n₀ per offspring and
//! one nⱼ per component, σ'ⱼ = σⱼ·exp(τ'·n₀ + τ·nⱼ), τ = 1/√(2√L), τ' = 1/√(2L), then
//! m'ⱼ = mⱼ + σ'ⱼ·N(0,1), clamped to the output range.
//!
//! Each rule's consequent becomes a singleton term of its own, so the output is the
//! firing-weighted mean of the rules' consequents (COGS).

use crate::math::Bounded;
use std::ops::ControlFlow;

use super::config::{EpConfig, PlatformFitnessConfig};
use super::ga::check_evolvable;
use super::platform::PlatformFitness;
use super::random::Stream;
use super::{evaluate, ranking, spread, Generation, RuleBaseProblem};
use crate::error::Result;
use crate::fuzzy::{Defuzzification, Engine, FunctionBlock, Membership, Term};
use crate::scenario::LoadedScenario;

/// Steering range of γ, eq. (32).
pub(crate) const CONSEQUENT_RANGE_DEG: (f64, f64) = (-90.0, 90.0);

#[derive(Debug, Clone, PartialEq)]
/// An EP individual: L consequents and their L standard deviations.
pub struct Individual {
    /// γ per rule, in [−90°, 90°].
    pub consequents_deg: Vec<f64>,
    /// σ per rule, self-adapted.
    pub sigmas_deg: Vec<f64>,
}

#[derive(Debug, Clone)]
/// The platform rule base to evolve and its fitness.
pub struct EpProblem {
    base: FunctionBlock,
    /// f.
    pub fitness: PlatformFitness,
}

#[derive(Debug, Clone)]
/// The best rule base found and how the run went.
pub struct EpOutcome {
    /// The best individual.
    pub best: Individual,
    /// Its cost.
    pub best_cost: f64,
    /// It as a function block.
    pub block: FunctionBlock,
    /// Fitness evaluations in all.
    pub evaluations: u64,
}

impl EpProblem {
    /// The base is the scenario's platform rule base: its antecedents are kept.
    pub fn new(loaded: &LoadedScenario, config: &PlatformFitnessConfig) -> Result<Self> {
        let rules = &loaded.platform_rules;
        check_evolvable(&rules.block, &rules.origin)?;
        Ok(EpProblem {
            base: rules.block.clone(),
            fitness: PlatformFitness::new(loaded, config),
        })
    }

    /// L.
    pub fn length(&self) -> usize {
        self.base.rule_blocks[0].rules.len()
    }

    /// The base rule base's consequents: the value of each rule's output term.
    pub fn base_consequents_deg(&self) -> Vec<f64> {
        let terms = &self.base.outputs[0].terms;
        let rules = &self.base.rule_blocks[0].rules;
        rules
            .iter()
            .map(|r| terms[r.consequents[0].term].membership.peak())
            .collect()
    }
}

impl RuleBaseProblem for EpProblem {
    type Genome = [f64];
    type Cost = f64;
    const ORIGIN: &'static str = "<ep>";

    /// The base rule base with rule r's consequent replaced by a singleton at
    /// `consequents_deg[r]`, named after the rule.
    fn block(&self, consequents_deg: &[f64]) -> FunctionBlock {
        let mut block = self.base.clone();
        let rules = &mut block.rule_blocks[0].rules;
        let output = &mut block.outputs[0];
        output.method = Defuzzification::Cogs;
        output.terms = rules
            .iter()
            .zip(consequents_deg)
            .map(|(rule, &v)| Term {
                name: format!("R{}", rule.label),
                membership: Membership::Singleton(v),
            })
            .collect();
        for (r, rule) in rules.iter_mut().enumerate() {
            rule.consequents[0].term = r;
        }
        block
    }

    /// f.
    fn score(&self, engine: &Engine) -> f64 {
        self.fitness.cost(engine)
    }
}

/// Runs the (μ+λ)-EP of eq. (33); `on_generation` sees each generation.
pub fn run(
    problem: &EpProblem,
    config: &EpConfig,
    seed: u64,
    threads: usize,
    on_generation: &mut dyn FnMut(&Generation) -> ControlFlow<()>,
) -> EpOutcome {
    let l = problem.length();
    let (lo, hi) = CONSEQUENT_RANGE_DEG;
    // Candidates × test runs as one map (`evaluate`): the same costs as `problem.cost`.
    let evaluate = |pop: &[Individual]| {
        let engines: Vec<Engine> = pop
            .iter()
            .map(|ind| problem.engine(&ind.consequents_deg))
            .collect();
        evaluate::costs(&problem.fitness, &engines, threads)
    };
    let mut population: Vec<Individual> = (0..config.mu)
        .map(|i| {
            let mut rng = Stream::new(seed, 0, i as u32);
            Individual {
                consequents_deg: if i == 0 && config.include_base {
                    problem.base_consequents_deg()
                } else {
                    (0..l).map(|_| lo + (hi - lo) * rng.unit()).collect()
                },
                sigmas_deg: vec![config.initial_sigma_deg; l],
            }
        })
        .collect();
    let mut costs = evaluate(&population);
    let mut evaluations = population.len() as u64;
    let mut go_on = on_generation(&summarise(0, evaluations, &population, &costs)).is_continue();
    // Parents stay in rank order from here on (the survivors below are taken in rank order);
    // offspring k descends from parent k mod μ.
    let order = ranking(&costs);
    population = order.iter().map(|&i| population[i].clone()).collect();
    costs = order.iter().map(|&i| costs[i]).collect();

    let tau = 1.0 / crate::math::sqrt(2.0 * crate::math::sqrt(l as f64));
    let tau_prime = 1.0 / crate::math::sqrt(2.0 * l as f64);
    for generation in 1..=config.generations as u32 {
        // A `Break` (an interrupt) ends the run with the generation it saw: the outcome is
        // what a run of that many generations gives.
        if !go_on {
            break;
        }
        let offspring: Vec<Individual> = (0..config.lambda)
            .map(|k| {
                let parent = &population[k % config.mu];
                let mut rng = Stream::new(seed, generation, k as u32);
                let common = tau_prime * rng.normal();
                let sigmas_deg: Vec<f64> = parent
                    .sigmas_deg
                    .iter()
                    .map(|s| {
                        (s * crate::math::exp(common + tau * rng.normal())).at_least(config.min_sigma_deg)
                    })
                    .collect();
                let consequents_deg = parent
                    .consequents_deg
                    .iter()
                    .zip(&sigmas_deg)
                    .map(|(m, s)| (m + s * rng.normal()).clamp(lo, hi))
                    .collect();
                Individual {
                    consequents_deg,
                    sigmas_deg,
                }
            })
            .collect();
        let offspring_costs = evaluate(&offspring);
        evaluations += offspring.len() as u64;
        // (μ+λ): parents first, so a tie keeps the parent.
        population.extend(offspring);
        costs.extend(offspring_costs);
        let order = ranking(&costs);
        population = order[..config.mu]
            .iter()
            .map(|&i| population[i].clone())
            .collect();
        costs = order[..config.mu].iter().map(|&i| costs[i]).collect();
        go_on = on_generation(&summarise(generation, evaluations, &population, &costs)).is_continue();
    }
    let best = ranking(&costs)[0];
    EpOutcome {
        block: problem.block(&population[best].consequents_deg),
        best: population[best].clone(),
        best_cost: costs[best],
        evaluations,
    }
}

fn summarise(generation: u32, evaluations: u64, population: &[Individual], costs: &[f64]) -> Generation {
    let (best, mean, worst) = spread(costs);
    let n = population.len() as f64;
    let l = population[0].consequents_deg.len();
    let mut std_sum = 0.0;
    for j in 0..l {
        let mean_j = population.iter().map(|p| p.consequents_deg[j]).sum::<f64>() / n;
        let var_j = population
            .iter()
            .map(|p| {
                let d = p.consequents_deg[j] - mean_j;
                d * d
            })
            .sum::<f64>()
            / n;
        std_sum += crate::math::sqrt(var_j);
    }
    let b = &population[ranking(costs)[0]];
    Generation {
        generation,
        evaluations,
        best,
        mean,
        worst,
        diversity: std_sum / l as f64,
        best_consequents: b.consequents_deg.clone(),
        best_sigmas: b.sigmas_deg.clone(),
    }
}
