//! The physics does not know where the world's origin is (issue 28): every shipped scenario and
//! a sample of the robustness grid, moved rigidly (the task and the start pose turned about the
//! world's z axis and translated along the floor, together) by seeded random motions, tracks as
//! it does unmoved. The chapter's multiplicative form is shown failing the same test where its
//! limitation says it must (B on a world axis).

use mm::math::Bounded;
use std::path::Path;

use mm::control::NetworkForm;
use mm::scenario::{LoadedScenario, RuleOverrides};
use mm::sim::{run, NoObserver, RunSummary};
use rand::{Rng, SeedableRng};

/// A rigid motion of the floor: turn by `turn_rad` about the world's z axis, then move by
/// `shift_m`.
#[derive(Debug, Clone, Copy)]
struct Motion {
    turn_rad: f64,
    shift_m: [f64; 2],
}

impl Motion {
    /// The same experiment, moved: the task's points and the start heading (the start pose
    /// is built from the task's start, so B moves with it).
    fn apply(&self, loaded: &LoadedScenario) -> LoadedScenario {
        loaded.moved_on_floor(self.turn_rad, self.shift_m)
    }
}

/// Seeded motions: turns anywhere on the circle, shifts up to 50 m.
fn motions(seed: u64, n: usize) -> Vec<Motion> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| Motion {
            turn_rad: rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            shift_m: [rng.random_range(-50.0..50.0), rng.random_range(-50.0..50.0)],
        })
        .collect()
}

/// How far apart two runs' metrics are: errors in metres, counts and effort relative.
#[derive(Debug, Default, Clone, Copy)]
struct Deviation {
    error_m: f64,
    relative: f64,
}

impl Deviation {
    fn between(a: &RunSummary, b: &RunSummary) -> Deviation {
        let errors = [
            (a.after_settle.rms_m(), b.after_settle.rms_m()),
            (a.after_settle.max_m, b.after_settle.max_m),
            (a.whole_run.rms_m(), b.whole_run.rms_m()),
            (a.whole_run.max_m, b.whole_run.max_m),
        ];
        // Relative, against a floor: a joint that never moves has an effort of 1e-24 N²m²s,
        // rounding noise whose relative change means nothing.
        let rel = |x: f64, y: f64| (x - y).abs() / x.abs().at_least(y.abs()).at_least(1e-6);
        let mut relative = rel(a.network_iterations as f64, b.network_iterations as f64);
        for j in 0..3 {
            relative = relative
                .at_least(rel(a.saturated_steps[j] as f64, b.saturated_steps[j] as f64))
                .at_least(rel(
                    a.saturated_steps_after_settle[j] as f64,
                    b.saturated_steps_after_settle[j] as f64,
                ))
                .at_least(rel(a.control_effort_nm2s[j], b.control_effort_nm2s[j]));
        }
        Deviation {
            error_m: errors.iter().map(|(x, y)| (x - y).abs()).fold(0.0, mm::math::max),
            relative,
        }
    }

    fn max(self, o: Deviation) -> Deviation {
        Deviation {
            error_m: self.error_m.at_least(o.error_m),
            relative: self.relative.at_least(o.relative),
        }
    }
}

fn load(path: &Path) -> LoadedScenario {
    LoadedScenario::load(path, &RuleOverrides::default()).unwrap()
}

/// The worst deviation of `loaded` moved by each motion from `loaded` unmoved.
fn worst_deviation(loaded: &LoadedScenario, motions: &[Motion]) -> Deviation {
    let unmoved = run(loaded, &mut NoObserver);
    motions.iter().fold(Deviation::default(), |worst, m| {
        let moved = run(&m.apply(loaded), &mut NoObserver);
        let d = Deviation::between(&unmoved, &moved);
        eprintln!(
            "{} moved by {m:?}: after settle max {:.6} mm vs {:.6} mm, iterations {} vs {}; deviation {:.2e} m, {:.2e} relative",
            loaded.scenario.name,
            moved.after_settle.max_m * 1e3,
            unmoved.after_settle.max_m * 1e3,
            moved.network_iterations,
            unmoved.network_iterations,
            d.error_m,
            d.relative
        );
        worst.max(d)
    })
}

/// The tolerances the issue asks for: 1 µm on every error metric, 1e-6 relative on counts and
/// effort. (Measured: 6·10⁻¹⁴ m and 10⁻⁹; the iteration counts are equal.)
const TOLERANCE: Deviation = Deviation {
    error_m: 1e-6,
    relative: 1e-6,
};

#[test]
fn every_shipped_scenario_tracks_the_same_when_moved_rigidly() {
    let paths = common::fixture_files("scenarios", "toml");
    assert!(paths.len() >= 8, "the shipped scenarios: {paths:?}");
    let mut checked = 0;
    for (i, path) in paths.iter().enumerate() {
        let loaded = load(path);
        if loaded.scenario.network.form == NetworkForm::Chapter {
            // Its limitation is tested below, not hidden: the chapter's form is not invariant.
            continue;
        }
        let worst = worst_deviation(&loaded, &motions(28 + i as u64, 3));
        let tol = TOLERANCE;
        assert!(
            worst.error_m <= tol.error_m && worst.relative <= tol.relative,
            "{}: moved rigidly, its metrics change by {:.3e} m / {:.3e} relative (tolerance {:?})",
            path.display(),
            worst.error_m,
            worst.relative,
            tol
        );
        checked += 1;
    }
    assert!(checked >= 7, "only {checked} scenarios checked");
}

#[test]
fn a_sample_of_the_robustness_grid_tracks_the_same_when_moved_rigidly() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/sweeps/robustness.toml");
    let sweep = mm::sweep::Sweep::load(&path, 10_000).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2028);
    for _ in 0..4 {
        let k = rng.random_range(0..sweep.len());
        let loaded = sweep.scenario(k).unwrap();
        let worst = worst_deviation(&loaded, &motions(k as u64, 2));
        let tol = TOLERANCE;
        assert!(
            worst.error_m <= tol.error_m && worst.relative <= tol.relative,
            "robustness run {k}: moved rigidly, its metrics change by {:.3e} m / {:.3e} relative",
            worst.error_m,
            worst.relative
        );
    }
}

/// The chapter's form, kept as a mode, fails exactly where ARCHITECTURE.md says it must: the
/// §7 run moved so that B starts on the world's x axis. The invariant form does not.
#[test]
fn the_chapters_form_is_not_invariant_and_says_why() {
    let mut base = LoadedScenario::from_scenario(
        Default::default(),
        "<default>".into(),
        None,
        &RuleOverrides::default(),
    )
    .unwrap();
    base.scenario.timing.duration_s = 4.0;
    base.scenario.task.move_duration_s = Some(4.0);
    base.scenario.task.goal_m = Some([1.8, 1.8, 0.3]);
    // B starts 0.5 m behind the tool along heading 0: at (0.5, 1); moved by (0, −1) it is on
    // the x axis.
    let onto_axis = Motion {
        turn_rad: 0.0,
        shift_m: [0.0, -1.0],
    };
    let mut chapter = base.clone();
    chapter.scenario.network.form = NetworkForm::Chapter;
    let unmoved = run(&chapter, &mut NoObserver);
    let moved = run(&onto_axis.apply(&chapter), &mut NoObserver);
    assert!(
        unmoved.after_settle.max_m < 1e-3,
        "the chapter's form tracks off the axes: {}",
        unmoved.after_settle.max_m
    );
    assert!(
        moved.after_settle.max_m > 10.0 * unmoved.after_settle.max_m + 1e-3,
        "the chapter's form on the axis: {} m after settle vs {} unmoved",
        moved.after_settle.max_m,
        unmoved.after_settle.max_m
    );
    let invariant = worst_deviation(&base, &[onto_axis]);
    assert!(invariant.error_m < 1e-6, "invariant form: {invariant:?}");
}

mod common;
