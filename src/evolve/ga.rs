//! The GA of §4.1.2: chromosomes of l consequents drawn from S_m (the output terms of the base
//! rule base), selection, crossover, per-gene mutation and elitism, eq. (28)–(30).

use crate::math::Bounded;
use std::ops::ControlFlow;

use super::arm::{ArmCost, ArmFitness};
use super::config::{ArmFitnessConfig, Crossover, GaConfig, Selection};
use super::random::Stream;
use super::{evaluate, ranking, spread, Generation, RuleBaseProblem};
use crate::error::{Error, Result};
use crate::fuzzy::{Engine, FunctionBlock};
use crate::scenario::LoadedScenario;

/// A chromosome: per rule, the index of its output term (an element of S_m).
pub type Genes = Vec<u8>;

/// What the GA evolves and how it is scored.
#[derive(Debug, Clone)]
pub struct GaProblem {
    base: FunctionBlock,
    /// S_m: each output term's peak, in term order.
    alleles: Vec<f64>,
    /// Φ_F.
    pub fitness: ArmFitness,
}

/// The best rule base found and how the run went.
#[derive(Debug, Clone)]
pub struct GaOutcome {
    /// The best chromosome (indices into S_m).
    pub best_genes: Genes,
    /// Its cost.
    pub best_cost: f64,
    /// It as a function block.
    pub block: FunctionBlock,
    /// Fitness evaluations in all.
    pub evaluations: u64,
}

impl GaProblem {
    /// The base is the scenario's precompensator rule base: its antecedents are kept and its
    /// output terms are S_m. It must have one rule block whose rules each have one consequent.
    /// `config_origin` is the config file the test set came from, named in its errors.
    pub fn new(
        loaded: &LoadedScenario,
        config: &ArmFitnessConfig,
        config_origin: &std::path::Path,
    ) -> Result<Self> {
        let rules = &loaded.precompensator_rules;
        check_evolvable(&rules.block, &rules.origin)?;
        let alleles = rules.block.outputs[0]
            .terms
            .iter()
            .map(|t| t.membership.peak())
            .collect();
        Ok(GaProblem {
            base: rules.block.clone(),
            alleles,
            fitness: ArmFitness::new(loaded, config, config_origin)?,
        })
    }

    /// l: the chromosome length.
    pub fn length(&self) -> usize {
        self.base.rule_blocks[0].rules.len()
    }

    /// S_m: the values a gene can take.
    pub fn alleles(&self) -> &[f64] {
        &self.alleles
    }

    /// The base rule base's own chromosome.
    pub fn base_genes(&self) -> Genes {
        let rules = &self.base.rule_blocks[0].rules;
        rules.iter().map(|r| r.consequents[0].term as u8).collect()
    }

    /// A chromosome's consequent values (for the recording).
    pub fn values(&self, genes: &[u8]) -> Vec<f64> {
        genes.iter().map(|&g| self.alleles[usize::from(g)]).collect()
    }
}

impl RuleBaseProblem for GaProblem {
    type Genome = [u8];
    type Cost = ArmCost;
    const ORIGIN: &'static str = "<ga>";

    /// The rule base a chromosome encodes.
    fn block(&self, genes: &[u8]) -> FunctionBlock {
        let mut block = self.base.clone();
        for (rule, &g) in block.rule_blocks[0].rules.iter_mut().zip(genes) {
            rule.consequents[0].term = usize::from(g);
        }
        block
    }

    /// Φ_F.
    fn score(&self, engine: &Engine) -> ArmCost {
        self.fitness.cost(engine)
    }
}

/// A rule base evolution can rewrite: one rule block, one consequent per rule, on output 0.
pub(crate) fn check_evolvable(block: &FunctionBlock, origin: &std::path::Path) -> Result<()> {
    let ok = block.rule_blocks.len() == 1
        && !block.rule_blocks[0].rules.is_empty()
        && block.rule_blocks[0]
            .rules
            .iter()
            .all(|r| r.consequents.len() == 1 && r.consequents[0].output == 0)
        && block.outputs.len() == 1
        && block.outputs[0].terms.len() <= usize::from(u8::MAX);
    if ok {
        Ok(())
    } else {
        Err(Error::invalid(
            origin,
            "RULEBLOCK",
            "evolution needs one rule block whose rules each set the single output once",
        ))
    }
}

/// Runs the GA; `on_generation` sees generation 0 (the random population) and every one after.
pub fn run(
    problem: &GaProblem,
    config: &GaConfig,
    seed: u64,
    threads: usize,
    on_generation: &mut dyn FnMut(&Generation) -> ControlFlow<()>,
) -> GaOutcome {
    let l = problem.length();
    let k = problem.alleles.len();
    let d = config.population;
    // Candidates × test runs as one map (`evaluate`): the same costs as `problem.cost`.
    let evaluate = |pop: &[Genes]| {
        let engines: Vec<Engine> = pop.iter().map(|g| problem.engine(g)).collect();
        let costs = evaluate::costs(&problem.fitness, &engines, threads);
        costs.into_iter().map(|c| c.total).collect::<Vec<f64>>()
    };

    let mut population: Vec<Genes> = (0..d)
        .map(|i| {
            let mut rng = Stream::new(seed, 0, i as u32);
            (0..l).map(|_| rng.below(k) as u8).collect()
        })
        .collect();
    let mut costs = evaluate(&population);
    let mut evaluations = d as u64;
    let mut go_on = on_generation(&summarise(problem, 0, evaluations, &population, &costs)).is_continue();

    for generation in 1..=config.generations as u32 {
        // A `Break` (an interrupt) ends the run with the generation it saw: the outcome is
        // what a run of that many generations gives.
        if !go_on {
            break;
        }
        let order = ranking(&costs);
        let elite: Vec<usize> = order[..config.elite].to_vec();
        let children: Vec<Genes> = (config.elite..d)
            .map(|i| {
                let mut rng = Stream::new(seed, generation, i as u32);
                breed(&mut rng, config, &population, &costs, k)
            })
            .collect();
        let child_costs = evaluate(&children);
        evaluations += children.len() as u64;
        let mut next: Vec<Genes> = elite.iter().map(|&i| population[i].clone()).collect();
        let mut next_costs: Vec<f64> = elite.iter().map(|&i| costs[i]).collect();
        next.extend(children);
        next_costs.extend(child_costs);
        population = next;
        costs = next_costs;
        go_on =
            on_generation(&summarise(problem, generation, evaluations, &population, &costs)).is_continue();
    }
    let best = ranking(&costs)[0];
    GaOutcome {
        block: problem.block(&population[best]),
        best_genes: population[best].clone(),
        best_cost: costs[best],
        evaluations,
    }
}

fn breed(rng: &mut Stream, config: &GaConfig, population: &[Genes], costs: &[f64], k: usize) -> Genes {
    let a = select(rng, config, costs);
    let b = select(rng, config, costs);
    let (pa, pb) = (&population[a], &population[b]);
    let mut child = if rng.unit() < config.crossover_probability {
        match config.crossover {
            Crossover::OnePoint if pa.len() < 2 => pa.clone(),
            Crossover::OnePoint => {
                let cut = 1 + rng.below(pa.len() - 1);
                pa[..cut].iter().chain(&pb[cut..]).copied().collect()
            }
            Crossover::Uniform => pa
                .iter()
                .zip(pb)
                .map(|(&x, &y)| if rng.unit() < 0.5 { y } else { x })
                .collect(),
        }
    } else {
        pa.clone()
    };
    for gene in child.iter_mut() {
        if rng.unit() < config.mutation_probability {
            // Another element of S_m, uniformly.
            let other = rng.below(k - 1) as u8;
            *gene = if other >= *gene { other + 1 } else { other };
        }
    }
    child
}

fn select(rng: &mut Stream, config: &GaConfig, costs: &[f64]) -> usize {
    match config.selection {
        Selection::Tournament => {
            let mut best = rng.below(costs.len());
            for _ in 1..config.tournament_size {
                let c = rng.below(costs.len());
                if (costs[c], c) < (costs[best], best) {
                    best = c;
                }
            }
            best
        }
        Selection::Roulette => {
            let weight = |c: f64| 1.0 / (1.0 + c.at_least(0.0));
            let total: f64 = costs.iter().map(|&c| weight(c)).sum();
            let mut r = rng.unit() * total;
            for (i, &c) in costs.iter().enumerate() {
                r -= weight(c);
                if r < 0.0 {
                    return i;
                }
            }
            costs.len() - 1
        }
    }
}

fn summarise(
    problem: &GaProblem,
    generation: u32,
    evaluations: u64,
    population: &[Genes],
    costs: &[f64],
) -> Generation {
    let (best, mean, worst) = spread(costs);
    let l = problem.length() as f64;
    let mut distance = 0usize;
    let mut pairs = 0usize;
    for (i, a) in population.iter().enumerate() {
        for b in &population[i + 1..] {
            distance += a.iter().zip(b).filter(|(x, y)| x != y).count();
            pairs += 1;
        }
    }
    let best_index = ranking(costs)[0];
    Generation {
        generation,
        evaluations,
        best,
        mean,
        worst,
        diversity: distance as f64 / (pairs.max(1) as f64 * l),
        best_consequents: problem.values(&population[best_index]),
        best_sigmas: Vec::new(),
    }
}
