#![allow(clippy::disallowed_methods)] // independent derivations use std's libm on purpose: compared within tolerances, not bits
//! mm-evolve: the GA and the EP as libraries and as a command — reproducibility across thread
//! counts, fitness values checked against independent derivations, the recording against the
//! rule base it produced, the shipped evolved rule bases against the hand-designed ones, and
//! bad configs.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use mm::evolve::config::{
    ArmFitnessConfig, ArmTrajectory, EvolveConfig, Goal, PlatformFitnessConfig, StartPose,
};
use mm::evolve::{ep, ga, parallel, RuleBaseProblem};
use mm::scenario::{LoadedScenario, RuleBase, RuleOverrides};
use prost::Message;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn scratch(test: &str) -> PathBuf {
    common::scratch("evolve", test)
}

/// Small enough for a test: a few generations over short runs.
const SMALL: &str = r#"
seed = 5

[ga]
population = 8
generations = 4

[[ga.fitness.trajectories]]
kind = "move"
offset_rad = [0.1, -0.1, 0.15]
move_s = 0.3
hold_s = 0.1

[ep]
mu = 4
lambda = 6
generations = 4

[ep.fitness]
starts = [{ x_m = 0.0, y_m = 0.0, heading_deg = 90.0 }]
goals = [{ x_m = 1.0, y_m = 0.5 }, { x_m = -0.5, y_m = -0.5 }]
tracks = [{ from = { x_m = 0.0, y_m = 0.0 }, to = { x_m = 0.5, y_m = 0.5 }, speed_mps = 0.28 }]
scenario_duration_s = 0.3
max_time_s = 8.0
"#;

fn evolve(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mm-evolve"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap()
}

fn small_config(dir: &Path) -> PathBuf {
    let path = dir.join("small.toml");
    std::fs::write(&path, SMALL).unwrap();
    path
}

#[test]
fn one_and_two_threads_write_identical_rule_bases_and_recordings() {
    let dir = scratch("threads");
    small_config(&dir);
    let sweep = small_sweep(&dir, "");
    let sweep = sweep.to_str().unwrap();
    // With a sweep in the test set each generation is candidates × runs in one map
    // (`mm::evolve::evaluate`), so candidates' runs land on both threads.
    for (algorithm, with_sweep) in [("ga", false), ("ep", false), ("ga", true), ("ep", true)] {
        let name = if with_sweep {
            format!("{algorithm}-sweep")
        } else {
            algorithm.to_string()
        };
        let mut files = Vec::new();
        for threads in ["1", "2"] {
            let (fcl, mcap) = (format!("{name}-{threads}.fcl"), format!("{name}-{threads}.mcap"));
            let mut args = vec![
                algorithm,
                "--config",
                "small.toml",
                "--out",
                &fcl,
                "--record",
                &mcap,
                "--threads",
                threads,
            ];
            if with_sweep {
                args.extend(["--sweep", sweep]);
            }
            let out = evolve(&args, &dir);
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            files.push((
                std::fs::read(dir.join(fcl)).unwrap(),
                std::fs::read(dir.join(mcap)).unwrap(),
            ));
        }
        assert!(
            files[0].0 == files[1].0,
            "{name}: FCL differs between 1 and 2 threads"
        );
        assert!(
            files[0].1 == files[1].1,
            "{name}: recording differs between 1 and 2 threads"
        );
    }
    // A different seed is a different run.
    let out = evolve(
        &[
            "ga",
            "--config",
            "small.toml",
            "--out",
            "ga-seed.fcl",
            "--seed",
            "6",
        ],
        &dir,
    );
    assert!(out.status.success());
    assert_ne!(
        std::fs::read(dir.join("ga-seed.fcl")).unwrap(),
        std::fs::read(dir.join("ga-1.fcl")).unwrap()
    );
}

#[test]
fn parallel_map_keeps_item_order_whatever_the_thread_count() {
    let items: Vec<u64> = (0..97).collect();
    // Uneven costs, so threads finish out of order.
    let f = |&x: &u64| (0..(x % 7) * 1000).fold(x as f64, |a, k| a + (k as f64).sin() * 1e-9);
    let one = parallel::map(&items, 1, f);
    for threads in [2, 3, 8] {
        assert_eq!(parallel::map(&items, threads, f), one);
    }
}

/// A generation's costs come from one map over candidates × runs (issue 22): they equal each
/// candidate's cost computed alone, bit for bit, on any number of threads, for the GA's and
/// the EP's fitness with a sweep in the test set; and a single candidate's runs are shared
/// among the threads rather than given to one.
#[test]
fn a_generation_is_one_map_over_candidates_and_runs_whatever_the_thread_count() {
    use mm::evolve::evaluate::{costs, PartedCost};
    use mm::evolve::sweep::{RuleSlot, SweepFitnessConfig, SweepTestSet};
    let dir = scratch("one-map");
    let config = EvolveConfig::load(&small_config(&dir)).unwrap();
    let sweep = |slot| {
        let file = small_sweep(&dir, "");
        let fitness = SweepFitnessConfig {
            file,
            metric: Default::default(),
            aggregate: mm::evolve::sweep::SweepAggregate::Mean,
            weight_per_mm: 1.0,
        };
        SweepTestSet::load(&fitness, Path::new(""), slot).unwrap()
    };
    let loaded = LoadedScenario::default_scenario().unwrap();

    let ga = ga::GaProblem::new(&loaded, &config.ga.fitness, Path::new("small.toml")).unwrap();
    let arm = ga.fitness.clone().with_sweep(sweep(RuleSlot::Precompensator));
    assert_eq!(arm.part_count(), 1 + 4);
    let k = ga.alleles().len() as u8;
    let genes: Vec<ga::Genes> = (0..5u8)
        .map(|c| (0..ga.length() as u8).map(|i| (i * 3 + c) % k).collect())
        .chain([ga.base_genes()])
        .collect();
    let engines: Vec<_> = genes.iter().map(|g| ga.engine(g)).collect();
    let alone: Vec<_> = engines.iter().map(|e| arm.cost(e)).collect();
    assert!(alone.iter().all(|c| c.sweep_error_m.is_some_and(f64::is_finite)));
    for threads in [1, 2, 3, 7] {
        assert_eq!(costs(&arm, &engines, threads), alone, "GA, {threads} threads");
    }

    let ep = ep::EpProblem::new(&loaded, &config.ep.fitness).unwrap();
    let platform = ep.fitness.clone().with_sweep(sweep(RuleSlot::Platform));
    assert_eq!(platform.part_count(), 2 + 1 + 1 + 4);
    let engines: Vec<_> = (0..4)
        .map(|c| {
            let consequents: Vec<f64> = ep
                .base_consequents_deg()
                .iter()
                .enumerate()
                .map(|(i, v)| (v + (c * 7 + i) as f64 % 11.0 - 5.0).clamp(-90.0, 90.0))
                .collect();
            ep.engine(&consequents)
        })
        .collect();
    let alone: Vec<f64> = engines.iter().map(|e| platform.cost(e)).collect();
    for threads in [1, 2, 3, 7] {
        let mapped = costs(&platform, &engines, threads);
        assert_eq!(
            mapped.iter().map(|c| c.to_bits()).collect::<Vec<_>>(),
            alone.iter().map(|c| c.to_bits()).collect::<Vec<_>>(),
            "EP, {threads} threads"
        );
    }

    // One candidate of eight slow runs on two threads: both threads take some of its runs.
    struct Slow(std::sync::Mutex<Vec<std::thread::ThreadId>>);
    impl PartedCost for Slow {
        type Part = usize;
        type Cost = Vec<usize>;
        fn part_count(&self) -> usize {
            8
        }
        fn part(&self, _: &mm::fuzzy::Engine, index: usize) -> usize {
            std::thread::sleep(std::time::Duration::from_millis(30));
            self.0.lock().unwrap().push(std::thread::current().id());
            index
        }
        fn combine(&self, parts: Vec<usize>) -> Vec<usize> {
            parts
        }
    }
    let slow = Slow(Default::default());
    let one = [loaded.precompensator_rules.engine.clone()];
    assert_eq!(costs(&slow, &one, 2), vec![(0..8).collect::<Vec<_>>()]);
    let mut ids = slow.0.into_inner().unwrap();
    ids.sort_by_key(|id| format!("{id:?}"));
    ids.dedup();
    assert_eq!(
        ids.len(),
        2,
        "one candidate's runs ran on {} thread(s)",
        ids.len()
    );
}

/// Decodes every generation message of an evolution recording.
fn generations(bytes: &[u8]) -> Vec<mm::wire::EvolutionGeneration> {
    mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            assert_eq!(m.channel.topic, mm::format::names::GENERATION);
            mm::wire::EvolutionGeneration::decode(&m.data[..]).unwrap()
        })
        .collect()
}

#[test]
fn the_recording_tells_the_run_and_its_best_is_the_rule_base_written() {
    let dir = scratch("recording");
    let config_path = small_config(&dir);
    let out = evolve(
        &[
            "ga",
            "--config",
            "small.toml",
            "--out",
            "ga.fcl",
            "--record",
            "ga.mcap",
        ],
        &dir,
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(dir.join("ga.mcap")).unwrap();
    let gens = generations(&bytes);
    assert_eq!(gens.len(), 5, "generation 0 and four more");
    for (k, g) in gens.iter().enumerate() {
        assert_eq!(g.generation as usize, k);
        assert_eq!(g.algorithm, "ga");
        assert!(g.best_fitness <= g.mean_fitness && g.mean_fitness <= g.worst_fitness);
        assert_eq!(g.best_consequents.len(), 49);
        assert_eq!(g.evaluations, 8 + 6 * k as u64, "elites are not re-evaluated");
    }
    // Elitism: the best never gets worse.
    for w in gens.windows(2) {
        assert!(w[1].best_fitness <= w[0].best_fitness);
    }
    // The file written is the recorded best: scoring it again gives the recorded fitness, and
    // its consequents are the recorded chromosome.
    let (config, loaded) = mm::evolve::job::load(Some(&config_path)).unwrap();
    let written = RuleBase::read(&dir.join("ga.fcl")).unwrap();
    let problem = ga::GaProblem::new(&loaded, &config.ga.fitness, &config_path).unwrap();
    let last = gens.last().unwrap();
    assert_eq!(problem.fitness.cost(&written.engine).total, last.best_fitness);
    let terms = &written.block.outputs[0].terms;
    let values: Vec<f64> = written.block.rule_blocks[0]
        .rules
        .iter()
        .map(|r| terms[r.consequents[0].term].membership.peak())
        .collect();
    assert_eq!(values, last.best_consequents);
    // The config and the seed are in the file.
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(summary
        .metadata_indexes
        .iter()
        .any(|m| m.name == mm::format::names::META_EVOLUTION));
}

#[test]
fn ep_offspring_stay_in_range_and_the_written_file_scores_as_recorded() {
    let dir = scratch("ep");
    let config_path = small_config(&dir);
    let out = evolve(
        &[
            "ep",
            "--config",
            "small.toml",
            "--out",
            "ep.fcl",
            "--record",
            "ep.mcap",
        ],
        &dir,
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let gens = generations(&std::fs::read(dir.join("ep.mcap")).unwrap());
    assert_eq!(gens.len(), 5);
    for g in &gens {
        assert_eq!(g.best_consequents.len(), 40);
        assert_eq!(g.best_sigmas_deg.len(), 40);
        assert!(g.best_consequents.iter().all(|v| (-90.0..=90.0).contains(v)));
        assert!(g.best_sigmas_deg.iter().all(|s| *s >= 0.5));
        assert_eq!(g.evaluations, 4 + 6 * g.generation as u64);
    }
    for w in gens.windows(2) {
        assert!(
            w[1].best_fitness <= w[0].best_fitness,
            "(mu+lambda) keeps the best"
        );
    }
    let (config, loaded) = mm::evolve::job::load(Some(&config_path)).unwrap();
    let written = RuleBase::read(&dir.join("ep.fcl")).unwrap();
    let problem = ep::EpProblem::new(&loaded, &config.ep.fitness).unwrap();
    let last = gens.last().unwrap();
    assert_eq!(problem.fitness.cost(&written.engine), last.best_fitness);
    assert_eq!(problem.cost(&last.best_consequents), last.best_fitness);
}

#[test]
fn a_rule_base_that_never_corrects_scores_exactly_one() {
    // Φ_F is ISE with the rule base / ISE of the PID alone: all-ZE consequents give m = 0, so
    // the two runs are the same computation and the ratio is exactly 1.
    let loaded = LoadedScenario::default_scenario().unwrap();
    let problem = ga::GaProblem::new(&loaded, &ArmFitnessConfig::default(), Path::new("<default>")).unwrap();
    let ze = problem.alleles().iter().position(|&v| v == 0.0).unwrap() as u8;
    let cost = problem.cost(&vec![ze; problem.length()]);
    assert_eq!(cost.ise_ratio, vec![1.0, 1.0]);
    assert_eq!(cost.total, 1.0);
    // The hand-designed table helps: below 1 on both trajectories.
    let hand = problem.cost(&problem.base_genes());
    assert!(hand.ise_ratio.iter().all(|&r| r < 1.0), "{hand:?}");
}

#[test]
fn the_move_trajectory_is_minimum_jerk_with_consistent_rates() {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let config = ArmFitnessConfig {
        saturation_penalty: 0.0,
        trajectories: vec![ArmTrajectory::Move {
            offset_rad: [0.2, -0.1, 0.3],
            move_s: 1.0,
            hold_s: 0.5,
        }],
        sweep: None,
    };
    let problem = ga::GaProblem::new(&loaded, &config, Path::new("<test>")).unwrap();
    let t = &problem.fitness.trajectories()[0];
    assert_eq!(t.q_rad.len(), 1501);
    let dt = 1e-3;
    let start = t.q_rad[0];
    for j in 0..3 {
        // Midway the quintic is at half the offset with its peak rate 15/8 · Δ/T.
        let offset = [0.2, -0.1, 0.3][j];
        assert!((t.q_rad[500][j] - start[j] - 0.5 * offset).abs() < 1e-12);
        assert!((t.qd_rad_per_s[500][j] - 1.875 * offset).abs() < 1e-12);
        assert!((t.q_rad[1500][j] - start[j] - offset).abs() < 1e-12);
        // Rates agree with central differences of the positions to O(dt²).
        for n in (1..1000).step_by(37) {
            let fd = (t.q_rad[n + 1][j] - t.q_rad[n - 1][j]) / (2.0 * dt);
            assert!(
                (fd - t.qd_rad_per_s[n][j]).abs() < 1e-5 * offset.abs().max(1e-3),
                "n {n}"
            );
        }
    }
}

#[test]
fn a_straight_reaching_run_takes_the_time_the_speed_law_predicts() {
    // Goal straight ahead at D: the controller asks v = min(v_max, ρ / T_reach), so B drives at
    // v_max until ρ = v_max·T_reach, then ρ decays with time constant T_reach down to the
    // tolerance: t ≈ (D − v_max·T_reach) / v_max + T_reach·ln(v_max·T_reach / tol).
    let loaded = LoadedScenario::default_scenario().unwrap();
    let (d, tol) = (2.0, 0.01);
    let config = PlatformFitnessConfig {
        starts: vec![StartPose {
            x_m: 0.0,
            y_m: 0.0,
            heading_deg: 0.0,
        }],
        goals: vec![Goal { x_m: d, y_m: 0.0 }],
        tracks: vec![],
        scenario_duration_s: 0.0,
        tolerance_m: tol,
        ..PlatformFitnessConfig::default()
    };
    let fitness = mm::evolve::platform::PlatformFitness::new(&loaded, &config);
    let reach = fitness.reaches(&loaded.platform_rules.engine)[0];
    let pc = &loaded.scenario.platform_controller;
    let (v, t_reach) = (pc.max_speed_mps, pc.reach_time_s);
    let predicted = (d - v * t_reach) / v + t_reach * (v * t_reach / tol).ln();
    let t = reach.reached_s.expect("reached");
    // The controller samples every 20 ms: within two periods.
    assert!(
        (t - predicted).abs() < 0.04,
        "reached at {t} s, predicted {predicted} s"
    );
    assert!((reach.path_length_m - (d - tol)).abs() < 1e-3, "{reach:?}");
    // Its cost: the time relative to D / v_max, and no excess path.
    assert!((reach.cost - t / (d / v)).abs() < 1e-9 + 2.0 * 1e-3 / d * 2.0);
}

#[test]
fn the_shipped_evolved_rule_bases_beat_the_hand_designed_ones() {
    let hand = LoadedScenario::default_scenario().unwrap();
    let evolved = LoadedScenario::from_scenario(
        Default::default(),
        "<default>".into(),
        None,
        &RuleOverrides {
            precompensator: Some(root().join("fixtures/rulebases/precompensator-evolved.fcl")),
            platform: Some(root().join("fixtures/rulebases/platform-evolved.fcl")),
        },
    )
    .unwrap();
    let config = EvolveConfig::default();
    // On the GA's fitness.
    let arm = mm::evolve::arm::ArmFitness::new(&hand, &config.ga.fitness, Path::new("<default>")).unwrap();
    let (hand_phi, evolved_phi) = (
        arm.cost(&hand.precompensator_rules.engine).total,
        arm.cost(&evolved.precompensator_rules.engine).total,
    );
    assert!(
        evolved_phi < 0.8 * hand_phi,
        "GA fitness {evolved_phi} vs {hand_phi}"
    );
    // On the chapter's P1 → P2 run: end-effector RMS once the platform's first turn is over
    // (the GA's fitness is the arm's step responses; the start's transient is the platform's),
    // evolved precompensator only.
    let mut arm_only = hand.clone();
    arm_only.precompensator_rules = evolved.precompensator_rules.clone();
    let rms = |l: &LoadedScenario| mm::sim::run(l, &mut mm::sim::NoObserver).after_settle.rms_m();
    let (hand_rms, evolved_rms) = (rms(&hand), rms(&arm_only));
    assert!(
        evolved_rms < 0.8 * hand_rms,
        "P1→P2 RMS {evolved_rms} vs {hand_rms}"
    );
    // On the EP's fitness, in the setting the platform base was evolved in (turn-and-drive, the
    // chapter's network, the start facing along the line) against that mapping's hand base.
    let mut turn_and_drive = mm::scenario::Scenario::default();
    turn_and_drive.platform_controller.mapping = mm::control::PlatformMapping::TurnAndDrive;
    turn_and_drive.network.posture_time_s = 0.0;
    turn_and_drive.initial.heading_rad = std::f64::consts::FRAC_PI_4;
    let hand_td = LoadedScenario::from_scenario(
        turn_and_drive,
        "<turn-and-drive>".into(),
        None,
        &RuleOverrides {
            precompensator: None,
            platform: Some(root().join("fixtures/rulebases/platform-turn-and-drive.fcl")),
        },
    )
    .unwrap();
    let platform = mm::evolve::platform::PlatformFitness::new(&hand_td, &config.ep.fitness);
    let (hand_f, evolved_f) = (
        platform.cost(&hand_td.platform_rules.engine),
        platform.cost(&evolved.platform_rules.engine),
    );
    assert!(evolved_f < 0.9 * hand_f, "EP fitness {evolved_f} vs {hand_f}");
}

/// Exit code 2 and one line naming the field.
fn assert_rejected(config: &str, field: &str) {
    let dir = scratch(&format!("bad-{}", field.replace(['.', '[', ']'], "-")));
    std::fs::write(dir.join("bad.toml"), config).unwrap();
    let out = evolve(&["ga", "--config", "bad.toml", "--out", "x.fcl"], &dir);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("bad.toml") && err.contains(field),
        "`{field}` not in: {err}"
    );
    assert!(!err.contains("panicked"));
    assert!(!dir.join("x.fcl").exists(), "nothing written for a bad config");
}

#[test]
fn bad_configs_name_the_field_and_exit_2() {
    assert_rejected("[ga]\npopulation = 1\n", "ga.population");
    assert_rejected("[ga]\ncrossover_probability = 1.5\n", "ga.crossover_probability");
    assert_rejected("[ga]\nmutation_probability = -0.1\n", "ga.mutation_probability");
    assert_rejected("[ga]\nmutation_probability = nan\n", "ga.mutation_probability");
    assert_rejected("[ga.fitness]\ntrajectories = []\n", "ga.fitness.trajectories");
    assert_rejected("[ep]\nmu = 0\n", "ep.mu");
    // μ > μ + λ would need λ < 0: the parser refuses it, naming the line.
    assert_rejected("[ep]\nlambda = -3\n", "bad.toml:2");
    assert_rejected("[ep]\nlambda = 0\n", "ep.lambda");
    assert_rejected("[ep.fitness]\nstarts = []\n", "ep.fitness.starts");
    assert_rejected("[ep.fitness]\ngoals = []\n", "ep.fitness.goals");
    assert_rejected("[ga]\npopulaton = 50\n", "bad.toml:2");
}

#[test]
fn an_existing_output_is_refused_without_force() {
    let dir = scratch("exists");
    small_config(&dir);
    std::fs::write(dir.join("x.fcl"), "keep me").unwrap();
    let out = evolve(&["ga", "--config", "small.toml", "--out", "x.fcl"], &dir);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--force"));
    assert_eq!(std::fs::read_to_string(dir.join("x.fcl")).unwrap(), "keep me");
    let out = evolve(
        &[
            "ga",
            "--config",
            "small.toml",
            "--out",
            "x.fcl",
            "--force",
            "--quiet",
        ],
        &dir,
    );
    assert!(out.status.success());
    assert!(RuleBase::read(&dir.join("x.fcl")).is_ok());
}

#[test]
fn the_shipped_config_writes_out_every_default() {
    let path = root().join("fixtures/defaults/evolve.toml");
    assert_eq!(EvolveConfig::load(&path).unwrap(), EvolveConfig::default());
}

/// A sweep as a test set (issue 10): four short runs over two start headings and two payloads.
fn small_sweep(dir: &Path, rulebases: &str) -> PathBuf {
    let path = dir.join(format!("sweep{}.toml", rulebases.len()));
    let base = root().join("fixtures/defaults/scenario.toml");
    std::fs::write(
        &path,
        format!(
            "base = {:?}\n[set]\n\"timing.duration_s\" = 1.5\n\"metrics.settle_s\" = 0.5\n\
             [axes]\n\"initial.heading_rad\" = [0.0, 2.0]\n\"arm.payload_kg\" = [0.0, 1.0]\n{rulebases}",
            base.display().to_string()
        ),
    )
    .unwrap();
    path
}

/// The sweep test set scores a candidate by what `mm-sweep` reports for it: each run's error
/// equals the sweep's own metric (recorded and analysed) for the same rule base, put in by the
/// sweep's `[rulebases]` (an independent way in), and the fitness adds weight × the worst.
#[test]
fn a_sweep_test_set_scores_what_the_sweep_measures() {
    use mm::evolve::sweep::{RuleSlot, SweepFitnessConfig, SweepTestSet};
    use mm::sweep::{Sweep, SweepOptions};
    let dir = scratch("sweep-set");
    let evolved = root().join("fixtures/rulebases/precompensator-evolved.fcl");
    let plain = small_sweep(&dir, "");
    let with_evolved = small_sweep(
        &dir,
        &format!(
            "[rulebases]\nevolved = {{ arm = {:?} }}\n",
            evolved.display().to_string()
        ),
    );
    let config = SweepFitnessConfig {
        file: plain.clone(),
        metric: Default::default(),
        aggregate: Default::default(),
        weight_per_mm: 2.5,
    };
    let set = SweepTestSet::load(&config, Path::new(""), RuleSlot::Precompensator).unwrap();
    assert_eq!(set.len(), 4);
    let evolved_engine = RuleBase::parse(std::fs::read_to_string(&evolved).unwrap(), evolved.clone())
        .unwrap()
        .engine;
    let options = SweepOptions {
        threads: 2,
        ..Default::default()
    };
    let measured = |file: &Path| -> Vec<f64> {
        Sweep::load(file, 100)
            .unwrap()
            .run(&options)
            .unwrap()
            .runs
            .iter()
            .map(|r| r.metrics["ee_error_after_settle.max_m"])
            .collect()
    };
    let ours = set.errors_m(&evolved_engine);
    let theirs = measured(&with_evolved);
    for (a, b) in ours.iter().zip(&theirs) {
        assert!((a - b).abs() <= 1e-12 * b.abs(), "{ours:?} vs {theirs:?}");
    }
    let hand = LoadedScenario::default_scenario().unwrap();
    let hand_errors = set.errors_m(&hand.precompensator_rules.engine);
    assert_eq!(hand_errors.len(), 4);
    assert_ne!(hand_errors, ours, "the candidate is the one that runs");
    for (a, b) in hand_errors.iter().zip(&measured(&plain)) {
        assert!((a - b).abs() <= 1e-12 * b.abs());
    }
    // Φ_F with the sweep: Φ_F without it plus 2.5 per mm of the worst run.
    let evolve_config = EvolveConfig::default();
    let arm =
        mm::evolve::arm::ArmFitness::new(&hand, &evolve_config.ga.fitness, Path::new("<default>")).unwrap();
    let alone = arm.cost(&evolved_engine).total;
    let with = arm.with_sweep(set).cost(&evolved_engine);
    let worst = ours.iter().fold(0.0f64, |a, &b| a.max(b));
    assert_eq!(with.sweep_error_m, Some(worst));
    assert!(
        (with.total - (alone + 2.5 * worst * 1e3)).abs() < 1e-9,
        "{} vs {alone}",
        with.total
    );
}

/// `mm-evolve ga --sweep FILE` evolves against the sweep: the FCL is written and its recorded
/// base fitness includes the sweep's term (larger than the same run's without it).
#[test]
fn mm_evolve_takes_a_sweep_as_its_test_set() {
    let dir = scratch("sweep-cli");
    small_config(&dir);
    let sweep = small_sweep(&dir, "");
    let with = evolve(
        &[
            "ga",
            "--config",
            "small.toml",
            "--out",
            "with.fcl",
            "--sweep",
            sweep.to_str().unwrap(),
            "--quiet",
        ],
        &dir,
    );
    assert!(with.status.success(), "{}", String::from_utf8_lossy(&with.stderr));
    let without = evolve(
        &["ga", "--config", "small.toml", "--out", "without.fcl", "--quiet"],
        &dir,
    );
    assert!(without.status.success());
    let base_fitness = |file: &str| -> f64 {
        let text = std::fs::read_to_string(dir.join(file)).unwrap();
        let at = text.find("has ").unwrap() + 4;
        text[at..]
            .split(['.', ' '])
            .take(2)
            .collect::<Vec<_>>()
            .join(".")
            .parse()
            .unwrap()
    };
    assert!(
        base_fitness("with.fcl") > base_fitness("without.fcl"),
        "{} vs {}",
        base_fitness("with.fcl"),
        base_fitness("without.fcl")
    );
    // A sweep file that does not exist is one line naming it, exit 2.
    let bad = evolve(
        &[
            "ga",
            "--config",
            "small.toml",
            "--out",
            "bad.fcl",
            "--sweep",
            "nope.toml",
        ],
        &dir,
    );
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("nope.toml"));
    assert!(
        !dir.join("bad.fcl").exists(),
        "nothing written for a bad test set"
    );
}

/// The progress line's rates and time left, from its own numbers: 20 of 100 evaluations in
/// 10 s is 2 per second, 2 × 197 runs per second, and 80 left at that pace is 40 s.
#[test]
fn the_progress_line_tells_the_rate_and_the_time_left() {
    use mm::evolve::job::{duration_text, Progress};
    let generation = mm::evolve::Generation {
        generation: 3,
        evaluations: 20,
        best: 0.5,
        mean: 0.75,
        worst: 1.0,
        diversity: 0.25,
        best_consequents: Vec::new(),
        best_sigmas: Vec::new(),
    };
    let progress = Progress {
        generation: &generation,
        planned_generations: 12,
        planned_evaluations: 100,
        runs_per_evaluation: 197,
    };
    assert_eq!(
        progress.line(10.0),
        "generation 3/12  best 0.500000  mean 0.750000  diversity 0.250  2.0 evaluations/s (394 runs/s)  ETA 40 s"
    );
    assert_eq!(duration_text(3.0 * 60.0 + 5.4), "3 min 05 s");
    assert_eq!(duration_text(2.0 * 3600.0 + 7.0 * 60.0 + 29.0), "2 h 07 min");
    assert_eq!(duration_text(-1.0), "0 s");
}

mod common;
