//! The sweep's cost: the shipped robustness grid (`fixtures/sweeps/robustness.toml`, 192 runs
//! since issue 28 added the fast move; 96 before),
//! without recording, on 1 and 2 threads in the same process (the ratio is the parallel
//! efficiency, issue 10's ≥ 85 %), the same runs as bare simulations on 2 threads (the
//! baseline of issue 22's ≤ 1.2×), two GA candidates evaluated on the grid (issue 22's
//! evolution target), and recorded to a scratch directory on 2 threads.
//!
//! `cargo bench --bench sweep`; each sample is a whole sweep (6–16 s), so the group takes 10
//! samples and several minutes.

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use mm::sweep::{Sweep, SweepOptions};

fn grid(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/sweeps/robustness.toml");
    let sweep = Sweep::load(&path, 10_000).unwrap();
    let scratch = std::env::temp_dir().join(format!("mm-bench-sweep-{}", std::process::id()));
    let mut group = c.benchmark_group("robustness_192_runs");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(60));
    for threads in [1, 2] {
        group.bench_function(format!("no_record_threads_{threads}"), |b| {
            let options = SweepOptions {
                threads,
                ..Default::default()
            };
            b.iter(|| black_box(sweep.run(&options).unwrap()))
        });
    }
    // The baseline of issue 22's target: the same 192 scenarios (built before the clock
    // starts) simulated bare, nothing observed, over 2 threads. `no_record_threads_2` over
    // this is what a sweep costs beyond the simulations it runs (target ≤ 1.2).
    let scenarios: Vec<_> = (0..sweep.len()).map(|i| sweep.scenario(i).unwrap()).collect();
    group.bench_function("bare_threads_2", |b| {
        b.iter(|| {
            black_box(mm::parallel::map(&scenarios, 2, |loaded| {
                mm::sim::run(loaded, &mut mm::sim::NoObserver).arm_steps
            }))
        })
    });
    // Issue 22's evolution target: a GA generation on this grid is candidates × (the GA's own
    // test trajectories + these 192 runs) in one map. Two candidates (the hand-designed and
    // the shipped evolved rule base) on 2 threads, against `bare_threads_2` × 2: the ratio is
    // evaluations per second over (bare runs per second × threads) / runs per evaluation.
    let hand = mm::scenario::LoadedScenario::default_scenario().unwrap();
    let evolved = mm::scenario::RuleBase::read(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/rulebases/precompensator-evolved.fcl"),
    )
    .unwrap();
    let set = mm::evolve::sweep::SweepTestSet::load(
        &mm::evolve::sweep::SweepFitnessConfig {
            file: path.clone(),
            metric: Default::default(),
            aggregate: Default::default(),
            weight_per_mm: 1.0,
        },
        std::path::Path::new(""),
        mm::evolve::sweep::RuleSlot::Precompensator,
    )
    .unwrap();
    let config = mm::evolve::EvolveConfig::default();
    let fitness =
        mm::evolve::arm::ArmFitness::new(&hand, &config.ga.fitness, std::path::Path::new("<default>"))
            .unwrap()
            .with_sweep(set);
    let engines = [hand.precompensator_rules.engine.clone(), evolved.engine];
    group.bench_function("ga_2_candidates_threads_2", |b| {
        b.iter(|| black_box(mm::evolve::evaluate::costs(&fitness, &engines, 2)))
    });
    group.bench_function("recorded_threads_2", |b| {
        std::fs::create_dir_all(&scratch).unwrap();
        let options = SweepOptions {
            out_dir: Some(scratch.clone()),
            threads: 2,
            ..Default::default()
        };
        b.iter(|| black_box(sweep.run(&options).unwrap()))
    });
    group.finish();
    let _ = std::fs::remove_dir_all(&scratch);
}

criterion_group!(benches, grid);
criterion_main!(benches);
