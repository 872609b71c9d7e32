//! The workloads whose instruction counts `tests/budgets.rs` holds to `benches/budgets.toml`
//! under callgrind. Each is set up first and then run inside `measured`, the one function
//! callgrind collects (`--toggle-collect`, with the writer thread's `write_batches`), so
//! process start-up and set-up do not count. Not a user tool: built only with the `budgets`
//! feature. `cargo run --release --features budgets --bin mm-budget-workload -- NAME` runs
//! one natively.

use std::hint::black_box;
use std::path::Path;

use mm::scenario::LoadedScenario;
use mm::sim::{NoObserver, Simulation};

/// Everything callgrind counts happens in here.
#[inline(never)]
fn measured(work: &mut dyn FnMut()) {
    work();
}

fn record(loaded: &LoadedScenario) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    mm::record::record_to(loaded, &mut out, None).expect("records into memory");
    out.into_inner()
}

fn main() {
    let name = std::env::args().nth(1).unwrap_or_default();
    let loaded = LoadedScenario::default_scenario().expect("the default scenario loads");
    match name.as_str() {
        // 10 000 evaluations of the 7×7 precompensator table over a grid of (e, Δe).
        "fuzzy_7x7_eval" => {
            let engine = &loaded.precompensator_rules.engine;
            let mut out = [0.0];
            measured(&mut || {
                for i in 0..100 {
                    for j in 0..100 {
                        let x = [i as f64 / 49.5 - 1.0, j as f64 / 49.5 - 1.0];
                        engine.eval(black_box(&x), &mut out);
                        black_box(out[0]);
                    }
                }
            });
        }
        // 1 000 control steps from mid-run (20 coordinator ticks: network, platform, joints).
        "control_step" => {
            let mut sim = Simulation::new(&loaded);
            for _ in 0..10_000 {
                sim.step(&mut NoObserver);
            }
            measured(&mut || {
                for _ in 0..1_000 {
                    sim.step(&mut NoObserver);
                }
            });
            black_box(sim.sample());
        }
        // The default 20 s scenario, no recording.
        "run_20s" => measured(&mut || {
            black_box(mm::sim::run(&loaded, &mut NoObserver));
        }),
        // The default 20 s scenario's metrics as it runs, nothing encoded (`mm-sweep
        // --no-record`): held to at most 1.15× run_20s by tests/budgets.rs.
        "metrics_20s" => measured(&mut || {
            black_box(mm::analysis::stream::metrics_of_run(
                &loaded,
                Path::new("budget.mcap"),
                None,
            ));
        }),
        // The default 20 s scenario recorded into memory (both threads count).
        "record_20s" => measured(&mut || {
            black_box(record(&loaded));
        }),
        // Bit-exact verification of the default recording, on one thread (the parallel
        // path's count would move with the threads' interleaving).
        "verify_20s" => {
            let bytes = record(&loaded);
            let one_thread = mm::replay::ReplayOptions {
                threads: 1,
                ..Default::default()
            };
            measured(&mut || {
                let r = mm::replay::verify_bytes(&bytes, Path::new("budget.mcap"), &one_thread)
                    .expect("verifies");
                assert!(!r.diverged());
            });
        }
        // Not budgets: the whole-process pair of issue 22's sweep target, run natively and
        // interleaved (README, "Sweeps"): the robustness grid with `--no-record` on 2 threads,
        // and its scenarios simulated bare on 2 threads. Both load the sweep first.
        "sweep_robustness_no_record" | "sweep_robustness_bare" => {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/sweeps/robustness.toml");
            let sweep = mm::sweep::Sweep::load(&path, 10_000).expect("the robustness grid loads");
            if name == "sweep_robustness_bare" {
                let scenarios: Vec<_> = (0..sweep.len())
                    .map(|i| sweep.scenario(i).expect("its scenarios load"))
                    .collect();
                measured(&mut || {
                    black_box(mm::parallel::map(&scenarios, 2, |loaded| {
                        mm::sim::run(loaded, &mut NoObserver).arm_steps
                    }));
                });
            } else {
                let options = mm::sweep::SweepOptions {
                    threads: 2,
                    ..Default::default()
                };
                measured(&mut || {
                    black_box(sweep.run(&options).expect("the grid runs"));
                });
            }
        }
        other => {
            eprintln!(
                "unknown workload `{other}`: fuzzy_7x7_eval, control_step, run_20s, metrics_20s, record_20s, verify_20s, sweep_robustness_no_record, sweep_robustness_bare"
            );
            std::process::exit(2);
        }
    }
}
