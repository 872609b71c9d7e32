//! Evolution of the rule bases: the chapter's GA for the precompensator's consequents, §4.1.2,
//! eq. (28)–(30), and (μ+λ)-EP for the platform's, §4.2, eq. (33).
//!
//! Both minimise a cost (Φ_F, f) computed from closed-loop simulations; "fitness" below is
//! that cost, lower is better. Runs are reproducible whatever the thread count: random draws
//! come from per-(seed, generation, index) streams ([`random`]), evaluations are pure and
//! stored by index ([`parallel`]), and sorting breaks ties by index.

pub mod arm;
pub mod config;
pub mod ep;
pub mod evaluate;
pub mod ga;
pub mod job;
/// Moved to the crate root (sweeps use it too); kept here for the existing paths.
pub use crate::parallel;
pub mod platform;
pub mod random;
pub mod record;
pub mod sweep;

pub use config::EvolveConfig;

/// The problem shape the GA and the EP share: a genome is written into the base rule base
/// ([`RuleBaseProblem::block`]), compiled, and scored by the fitness ([`RuleBaseProblem::score`]).
/// Only the genome and the score differ; compiling, and the cost of a genome, are this trait's.
pub trait RuleBaseProblem {
    /// The GA's S_m indices, the EP's consequents in degrees.
    type Genome: ?Sized;
    /// Φ_F with its parts for the GA, f for the EP.
    type Cost;
    /// How a compiled candidate names its origin in errors (`<ga>`, `<ep>`).
    const ORIGIN: &'static str;

    /// The rule base a genome encodes.
    fn block(&self, genome: &Self::Genome) -> crate::fuzzy::FunctionBlock;

    /// The fitness of a compiled rule base.
    fn score(&self, engine: &crate::fuzzy::Engine) -> Self::Cost;

    /// The rule base a genome encodes, compiled.
    fn engine(&self, genome: &Self::Genome) -> crate::fuzzy::Engine {
        crate::fuzzy::Engine::new(&self.block(genome), std::path::Path::new(Self::ORIGIN))
            .expect("a compiled rule base with other consequents of its own kind compiles")
    }

    /// The fitness of a genome.
    fn cost(&self, genome: &Self::Genome) -> Self::Cost {
        self.score(&self.engine(genome))
    }
}

/// What one generation looked like, for progress and the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Generation {
    /// 0 is the initial population.
    pub generation: u32,
    /// Fitness evaluations so far, this generation's included.
    pub evaluations: u64,
    /// Lowest cost of the generation.
    pub best: f64,
    /// Mean cost, summed in index order.
    pub mean: f64,
    /// Highest cost.
    pub worst: f64,
    /// GA: mean pairwise Hamming distance / l; EP: mean per-consequent standard deviation
    /// across the population [deg].
    pub diversity: f64,
    /// The best individual's consequents (GA: the S_m values).
    pub best_consequents: Vec<f64>,
    /// EP only: the best individual's σ [deg].
    pub best_sigmas: Vec<f64>,
}

/// Indices of `costs` from best to worst; ties keep index order, so the ranking is a function
/// of the costs alone.
pub(crate) fn ranking(costs: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..costs.len()).collect();
    order.sort_by(|&a, &b| costs[a].total_cmp(&costs[b]).then(a.cmp(&b)));
    order
}

/// (best, mean, worst) of the costs, summed in index order.
pub(crate) fn spread(costs: &[f64]) -> (f64, f64, f64) {
    let best = costs.iter().copied().fold(f64::INFINITY, crate::math::min);
    let worst = costs.iter().copied().fold(f64::NEG_INFINITY, crate::math::max);
    (best, costs.iter().sum::<f64>() / costs.len() as f64, worst)
}
