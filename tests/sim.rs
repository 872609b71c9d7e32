#![allow(clippy::disallowed_methods)] // independent derivations use std's libm on purpose: compared within tolerances, not bits
//! Whole runs: the chapter's targets, determinism, and the plant sample's self-consistency.

use mm::math::Bounded;
use std::path::Path;

use mm::control::NetworkUpdate;
use mm::scenario::{CoordinationMode, LoadedScenario, RuleOverrides, Scenario};
use mm::sim::{Observer, PlantSample, RunSummary};

fn run(scenario: Scenario) -> RunSummary {
    let loaded =
        LoadedScenario::from_scenario(scenario, "<test>".into(), None, &RuleOverrides::default()).unwrap();
    mm::sim::run(&loaded, &mut mm::sim::NoObserver)
}

/// Folds every plant sample's bits into one FNV-1a hash: two runs agree iff (with
/// overwhelming probability) every recorded number is the same bit pattern.
struct BitHash(u64, u64);
impl Observer for BitHash {
    fn plant(&mut self, s: &PlantSample) {
        let values = [
            s.arm.q_rad.as_slice(),
            s.arm.qd_rad_per_s.as_slice(),
            s.qdd_rad_per_s2.as_slice(),
            s.applied_torque_nm.as_slice(),
            &[s.platform.x_o_m, s.platform.y_o_m, s.platform.heading_rad],
            s.tool_world_m.as_slice(),
        ];
        for v in values.iter().flat_map(|v| v.iter()) {
            for b in v.to_bits().to_le_bytes() {
                self.0 = (self.0 ^ b as u64).wrapping_mul(0x100000001b3);
            }
        }
        self.1 += 1;
    }
}

#[test]
fn kinematic_coordination_tracks_the_line_to_a_tenth_of_a_millimetre() {
    let mut s = Scenario::default();
    s.coordination.mode = CoordinationMode::Kinematic;
    let r = run(s);
    assert!(r.whole_run.max_m <= 1e-4, "max error {} m", r.whole_run.max_m);
    assert!(r.whole_run.samples == 20_000);
}

#[test]
fn closed_loop_meets_the_chapter_bounds_with_every_network_update() {
    for update in [
        NetworkUpdate::LevenbergMarquardt,
        NetworkUpdate::DiagonalLevenbergMarquardt,
        NetworkUpdate::SteepestDescent,
    ] {
        let mut s = Scenario::default();
        s.network.update = update;
        let r = run(s);
        let e = &r.after_settle;
        assert!(
            e.rms_m() <= 0.01 && e.max_m <= 0.03,
            "{update:?}: RMS {} m, max {} m",
            e.rms_m(),
            e.max_m
        );
        // The tool ends at P2.
        let miss: f64 = (0..3)
            .map(|i| (r.final_tool_world_m[i] - [5.0, 5.0, 0.5][i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(miss < 0.01, "{update:?}: ends {miss} m from P2");
    }
}

#[test]
fn default_closed_loop_is_sub_millimetre() {
    // ARCHITECTURE.md ("The neural-like network"): aim for sub-millimetre, not merely the bound. Guard the margin.
    let r = run(Scenario::default());
    assert!(r.after_settle.rms_m() < 1e-4, "RMS {} m", r.after_settle.rms_m());
    assert!(r.after_settle.max_m < 5e-4, "max {} m", r.after_settle.max_m);
    assert_eq!(r.saturated_steps, [0, 0, 0]);
    assert!(
        r.platform_path_length_m > 5.0,
        "the platform carries the arm: {} m",
        r.platform_path_length_m
    );
}

/// Issue 10's default: the platform starts facing world +x, 45° off the line, so it turns
/// (φ spans ≥ 0.3 rad) and the arm's yaw compensates (θ1 spans ≥ 0.1 rad), while the tool stays
/// within 0.5 mm RMS and 2 mm after the first second. φ is read from the plant samples.
#[test]
fn the_default_start_turns_the_platform_and_the_arm_compensates() {
    struct Heading(f64, f64);
    impl Observer for Heading {
        fn plant(&mut self, s: &PlantSample) {
            self.0 = self.0.at_most(s.platform.heading_rad);
            self.1 = self.1.at_least(s.platform.heading_rad);
        }
    }
    let s = Scenario::default();
    assert_eq!(s.initial.heading_rad, 0.0);
    let loaded = LoadedScenario::from_scenario(s, "<test>".into(), None, &RuleOverrides::default()).unwrap();
    let mut heading = Heading(f64::INFINITY, f64::NEG_INFINITY);
    let r = mm::sim::run(&loaded, &mut heading);
    let phi_span = heading.1 - heading.0;
    let theta1_span = r.arm_q_max_rad[0] - r.arm_q_min_rad[0];
    assert!(phi_span >= 0.3, "φ spans {phi_span} rad");
    assert!(theta1_span >= 0.1, "θ1 spans {theta1_span} rad");
    assert!(r.after_settle.rms_m() <= 0.5e-3 && r.after_settle.max_m <= 2e-3);
    assert_eq!(r.saturated_steps_after_settle, [0, 0, 0]);
}

#[test]
fn precompensator_with_a_zero_rule_base_equals_the_pid_alone() {
    // A rule base whose every consequent is ZE makes m ≡ 0: the run must be exactly the
    // precompensator-disabled run, bit for bit.
    let text = mm::scenario::DEFAULT_PRECOMPENSATOR_FCL;
    let zero: String = text
        .lines()
        .map(|l| match l.find("THEN m IS") {
            Some(k) => format!("{}THEN m IS ZE;", &l[..k]),
            None => l.to_string(),
        })
        .collect::<Vec<_>>()
        .join("\n");
    let dir = std::env::temp_dir().join(format!("mm-zero-rules-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("zero.fcl");
    std::fs::write(&path, zero).unwrap();
    let mut s = Scenario::default();
    s.timing.duration_s = 2.0;
    let overrides = RuleOverrides {
        precompensator: Some(path),
        platform: None,
    };
    let with_zero = LoadedScenario::from_scenario(s.clone(), "<test>".into(), None, &overrides).unwrap();
    let mut a = BitHash(0xcbf29ce484222325, 0);
    mm::sim::run(&with_zero, &mut a);
    s.precompensator.enabled = false;
    let disabled =
        LoadedScenario::from_scenario(s.clone(), "<test>".into(), None, &RuleOverrides::default()).unwrap();
    let mut b = BitHash(0xcbf29ce484222325, 0);
    mm::sim::run(&disabled, &mut b);
    assert_eq!(a.0, b.0);
    // And the real rule base does change the run.
    s.precompensator.enabled = true;
    let real = LoadedScenario::from_scenario(s, "<test>".into(), None, &RuleOverrides::default()).unwrap();
    let mut c = BitHash(0xcbf29ce484222325, 0);
    mm::sim::run(&real, &mut c);
    assert_ne!(a.0, c.0);
}

#[test]
fn two_runs_are_identical_bit_for_bit() {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let mut a = BitHash(0xcbf29ce484222325, 0);
    let mut b = BitHash(0xcbf29ce484222325, 0);
    let ra = mm::sim::run(&loaded, &mut a);
    // The second run on another thread: nothing may depend on thread-local state.
    let loaded2 = loaded.clone();
    let (rb, b) = std::thread::spawn(move || {
        let r = mm::sim::run(&loaded2, &mut b);
        (r, b)
    })
    .join()
    .unwrap();
    assert_eq!(a.1, 20_001);
    assert_eq!(a.0, b.0);
    assert_eq!(ra, rb);
}

#[test]
fn the_shipped_chapter_scenario_file_is_the_default() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/defaults/scenario.toml");
    let from_file = LoadedScenario::load(&path, &RuleOverrides::default()).unwrap();
    let mut expected = Scenario::default();
    expected.precompensator.rules = Some("../rulebases/precompensator.fcl".into());
    expected.platform_controller.rules = Some("../rulebases/platform.fcl".into());
    assert_eq!(from_file.scenario, expected);
    // Same rule-base text as the built-in one, so the same run.
    let builtin = LoadedScenario::default_scenario().unwrap();
    assert_eq!(
        from_file.precompensator_rules.text,
        builtin.precompensator_rules.text
    );
    assert_eq!(from_file.platform_rules.text, builtin.platform_rules.text);
    // Everything serialises and reads back to the same scenario.
    let text = mm::scenario::to_toml(&from_file.scenario);
    assert_eq!(
        mm::scenario::parse_scenario(&text, Path::new("x")).unwrap(),
        from_file.scenario
    );
}

/// A recorded sample is enough to check the dynamics: τ = M·qdd + B·qd + F + G, with the
/// plant's friction written out independently: `viscous` × q̇ + `coulomb` tanh(q̇/ω_s).
struct DynamicsCheck {
    dynamics: mm::model::ArmDynamics,
    viscous: [f64; 3],
    coulomb: [f64; 3],
    worst_nm: f64,
    worst_friction_nm: f64,
    first_torque_nm: Option<nalgebra::Vector3<f64>>,
}
impl Observer for DynamicsCheck {
    fn plant(&mut self, s: &PlantSample) {
        let tau = self.dynamics.inverse_dynamics_nm(&s.arm, &s.qdd_rad_per_s2);
        self.worst_nm = self.worst_nm.at_least((tau - s.applied_torque_nm).abs().max());
        self.first_torque_nm.get_or_insert(s.applied_torque_nm);
        let smoothing = self.dynamics.params.coulomb_smoothing_rad_per_s;
        let friction = nalgebra::Vector3::from_fn(|i, _| {
            let v = s.arm.qd_rad_per_s[i];
            self.viscous[i] * v + self.coulomb[i] * (v / smoothing).tanh()
        });
        self.worst_friction_nm = self
            .worst_friction_nm
            .at_least((friction - s.friction_torque_nm).abs().max());
    }
}

/// The nominal plant, and one with a 1 kg payload and 3× viscous plus 0.3 N·m Coulomb friction
/// the controllers do not know of: in both the recorded τ is exactly the plant's
/// M q̈ + C + G + F, and the controllers start from the nominal arm's holding torque.
#[test]
fn plant_samples_are_consistent_with_the_dynamics() {
    for (payload_kg, factor, coulomb) in [(0.0, 1.0, None), (1.0, 3.0, Some([0.3; 3]))] {
        let mut s = Scenario::default();
        s.timing.duration_s = 2.0;
        s.arm.payload_kg = payload_kg;
        s.arm.plant_viscous_friction_factor = factor;
        s.arm.plant_coulomb_friction_nm = coulomb;
        let loaded =
            LoadedScenario::from_scenario(s, "<test>".into(), None, &RuleOverrides::default()).unwrap();
        let arm = &loaded.scenario.arm;
        let mut check = DynamicsCheck {
            dynamics: mm::model::ArmDynamics::new(arm.clone()),
            viscous: arm.viscous_friction_nms_per_rad.map(|v| v * factor),
            coulomb: coulomb.unwrap_or(arm.coulomb_friction_nm),
            worst_nm: 0.0,
            worst_friction_nm: 0.0,
            first_torque_nm: None,
        };
        mm::sim::run(&loaded, &mut check);
        assert!(
            check.worst_nm < 1e-10,
            "payload {payload_kg}: τ mismatch {}",
            check.worst_nm
        );
        assert!(check.worst_friction_nm < 1e-15, "{}", check.worst_friction_nm);
        // The first torque is the nominal arm's gravity hold, whatever the payload.
        let q0 = mm::sim::initial_state(&loaded).0.q_rad;
        let nominal_hold = mm::model::ArmDynamics::new(mm::model::ArmParams::default()).gravity_nm(&q0);
        assert_eq!(
            check.first_torque_nm.unwrap(),
            nominal_hold,
            "payload {payload_kg}"
        );
    }
}

/// A payload in the plant only: the PIDs keep the nominal arm's pole-placement gains, and the
/// loop still carries the heavier arm to the line (the integrators absorb the extra gravity).
#[test]
fn a_payload_the_controllers_do_not_know_is_carried() {
    let mut s = Scenario::default();
    s.timing.duration_s = 4.0;
    let nominal_q0 = mm::sim::initial_state_at(&s, s.task.start_m()).0.q_rad;
    let nominal = mm::sim::holding_pids(&s, &nominal_q0);
    s.arm.payload_kg = 1.0;
    let heavy = mm::sim::holding_pids(&s, &nominal_q0);
    for (a, b) in nominal.iter().zip(&heavy) {
        assert_eq!(a.gains, b.gains);
        assert_eq!(a.state.integral_rad_s, b.state.integral_rad_s);
    }
    let loaded = LoadedScenario::from_scenario(s, "<test>".into(), None, &RuleOverrides::default()).unwrap();
    let summary = mm::sim::run(&loaded, &mut mm::sim::NoObserver);
    assert!(summary.non_finite.is_none());
    let last = summary.after_settle.max_m;
    assert!(
        last.is_finite() && last < 0.05,
        "max error after settling {last} m"
    );
}

/// Collects every plant sample from a given tick on.
struct Tail(u64, Vec<PlantSample>);
impl Observer for Tail {
    fn plant(&mut self, s: &PlantSample) {
        if s.time_nanos >= self.0 {
            self.1.push(*s);
        }
    }
}

#[test]
fn a_run_resumed_from_a_snapshot_continues_bit_for_bit() {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let mut whole = mm::sim::Simulation::new(&loaded);
    let mut reference = Tail(7_000_000_000, Vec::new());
    let mut snapshot = None;
    struct Grab<'a>(&'a mut Tail, &'a mut Option<mm::sim::Snapshot>);
    impl Observer for Grab<'_> {
        fn plant(&mut self, s: &PlantSample) {
            self.0.plant(s);
        }
        fn wants_snapshot(&self, tick: u64) -> bool {
            tick == 7000
        }
        fn snapshot(&mut self, s: &mm::sim::Snapshot) {
            *self.1 = Some(*s);
        }
    }
    whole.run(&mut Grab(&mut reference, &mut snapshot));
    let snapshot = snapshot.expect("snapshot at tick 7000");
    // A fresh simulation, put into the snapshot's state, then run to the end.
    let mut resumed = mm::sim::Simulation::new(&loaded);
    resumed.restore(&snapshot);
    let mut tail = Tail(7_000_000_000, Vec::new());
    resumed.run(&mut tail);
    // `run` reports the state it starts from too; the first sample is the snapshot's.
    assert_eq!(tail.1.len(), reference.1.len());
    for (a, b) in tail.1.iter().zip(&reference.1) {
        assert_eq!(a.time_nanos, b.time_nanos);
        assert_eq!(a.arm, b.arm);
        assert_eq!(a.platform, b.platform);
        assert_eq!(a.applied_torque_nm, b.applied_torque_nm);
    }
}
