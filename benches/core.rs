//! The speed targets of the core: one 7×7 precompensator evaluation, one full control step
//! (three joints, platform, network), one evaluation of each trajectory kind (issue 20: at
//! most 5 % of an arm step), and the whole default 20 s scenario without recording.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use mm::scenario::LoadedScenario;
use mm::sim::{NoObserver, Simulation};

fn precompensator(c: &mut Criterion) {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let engine = &loaded.precompensator_rules.engine;
    let mut out = [0.0];
    // A point where four rules fire and two output terms overlap: the common, non-trivial case.
    c.bench_function("precompensator_7x7_eval", |b| {
        b.iter(|| {
            engine.eval(black_box(&[0.41, -0.23]), &mut out);
            black_box(out[0])
        })
    });
    let platform = &loaded.platform_rules.engine;
    c.bench_function("platform_5x8_eval", |b| {
        b.iter(|| {
            platform.eval(black_box(&[0.03, 17.0]), &mut out);
            black_box(out[0])
        })
    });
}

fn control_step(c: &mut Criterion) {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let mut sim = Simulation::new(&loaded);
    // Advance to mid-run, then time the step of a coordinator tick: network + platform
    // controller + three joints + plant.
    for _ in 0..10_000 {
        sim.step(&mut NoObserver);
    }
    c.bench_function("full_control_step_coordinator_tick", |b| {
        b.iter_batched_ref(|| sim.clone(), |s| s.step(&mut NoObserver), BatchSize::SmallInput)
    });
    let mut between = sim.clone();
    between.step(&mut NoObserver);
    c.bench_function("arm_step_between_coordinator_ticks", |b| {
        b.iter_batched_ref(
            || between.clone(),
            |s| s.step(&mut NoObserver),
            BatchSize::SmallInput,
        )
    });
}

/// X_E(t) of each shipped trajectory kind at a time inside its path (a sampled path's
/// bisection, a waypoint path's piece search included), and a step of each scenario between
/// coordinator ticks, the baseline it is held against.
fn trajectory(c: &mut Criterion) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenarios");
    let mut group = c.benchmark_group("trajectory");
    for name in ["circle", "square", "figure-eight", "spiral"] {
        let loaded = LoadedScenario::load(&root.join(format!("{name}.toml")), &Default::default()).unwrap();
        let t = loaded.trajectory();
        let at_s = 0.37 * t.end_s();
        group.bench_function(format!("{name}_position"), |b| {
            b.iter(|| black_box(t.position_m(black_box(at_s))))
        });
        group.bench_function(format!("{name}_motion"), |b| {
            b.iter(|| black_box(t.motion(black_box(at_s))))
        });
        let mut sim = Simulation::new(&loaded);
        for _ in 0..501 {
            sim.step(&mut NoObserver);
        }
        group.bench_function(format!("{name}_arm_step"), |b| {
            b.iter_batched_ref(|| sim.clone(), |s| s.step(&mut NoObserver), BatchSize::SmallInput)
        });
    }
    group.finish();
}

fn whole_scenario(c: &mut Criterion) {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let mut group = c.benchmark_group("scenario");
    group.sample_size(20);
    group.bench_function("default_20s_no_recording", |b| {
        b.iter(|| black_box(mm::sim::run(&loaded, &mut NoObserver)))
    });
    group.finish();
}

criterion_group!(benches, precompensator, control_step, trajectory, whole_scenario);
criterion_main!(benches);
