//! Evolution costs: fitness evaluations per second, and the parallel efficiency of evaluating
//! a whole population on 1 and 2 threads (the ratio, measured in the same run, is the target).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use mm::evolve::random::Stream;
use mm::evolve::{ep, ga, parallel, EvolveConfig, RuleBaseProblem};
use mm::scenario::LoadedScenario;

fn population_evaluation(c: &mut Criterion) {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let config = EvolveConfig::default();
    let ga_problem =
        ga::GaProblem::new(&loaded, &config.ga.fitness, std::path::Path::new("<default>")).unwrap();
    let ep_problem = ep::EpProblem::new(&loaded, &config.ep.fitness).unwrap();
    // Random individuals, as in a first generation.
    let genes: Vec<ga::Genes> = (0..48)
        .map(|i| {
            let mut rng = Stream::new(1, 0, i);
            (0..49).map(|_| rng.below(7) as u8).collect()
        })
        .collect();
    let consequents: Vec<Vec<f64>> = (0..30)
        .map(|i| {
            let mut rng = Stream::new(1, 0, i);
            (0..40).map(|_| -90.0 + 180.0 * rng.unit()).collect()
        })
        .collect();

    let mut group = c.benchmark_group("ga_generation");
    group.sample_size(10);
    group.throughput(Throughput::Elements(genes.len() as u64));
    for threads in [1, 2] {
        group.bench_function(format!("threads_{threads}"), |b| {
            b.iter(|| black_box(parallel::map(&genes, threads, |g| ga_problem.cost(g).total)))
        });
    }
    group.finish();

    let mut group = c.benchmark_group("ep_generation");
    group.sample_size(10);
    group.throughput(Throughput::Elements(consequents.len() as u64));
    for threads in [1, 2] {
        group.bench_function(format!("threads_{threads}"), |b| {
            b.iter(|| black_box(parallel::map(&consequents, threads, |m| ep_problem.cost(m))))
        });
    }
    group.finish();
}

criterion_group!(benches, population_evaluation);
criterion_main!(benches);
