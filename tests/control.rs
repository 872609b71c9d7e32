#![allow(clippy::disallowed_methods)] // independent derivations use std's libm on purpose: compared within tolerances, not bits
#![allow(clippy::needless_range_loop)] // index loops read like the equations they check

//! The controllers: every derivative the network uses against finite differences, its update
//! rules against the printed equations, PID gains against the poles they place.

use mm::control::network::{error_sq_m2, forward, gradient, jacobian, NetworkQ};
use mm::control::NetworkForm;
use mm::control::{
    AntiWindup, Network, NetworkConfig, NetworkInput, NetworkUpdate, Pid, PidGains, PidInput,
    PlatformControlInput, PlatformController, PlatformControllerConfig, PlatformMapping, Precompensator,
    PrecompensatorConfig, PrecompensatorInput,
};
use mm::math::Bounded;
use mm::model::kinematics::world_from_tool_m;
use mm::model::PlatformParams;
use mm::scenario::LoadedScenario;
use nalgebra::Vector3;

const L: [f64; 3] = [0.3, 0.4, 0.3];

/// Both forms of the network: every derivative is checked in each.
const FORMS: [NetworkForm; 2] = [NetworkForm::Invariant, NetworkForm::Chapter];
const CHAPTER: NetworkForm = NetworkForm::Chapter;

fn cases() -> Vec<(NetworkQ, [f64; 5], [f64; 3])> {
    vec![
        ([0.785, -0.43, 1.53, 0.65, 0.65], [1.0; 5], [1.0, 1.0, 0.2]),
        (
            [-2.1, 0.6, -0.9, -1.5, 3.0],
            [1.02, 0.97, 1.1, 0.99, 1.01],
            [-1.2, 2.5, 0.1],
        ),
        (
            [0.3, 0.0, 0.4, 2.0, -1.0],
            [0.9, 1.3, 0.8, 1.05, 0.95],
            [2.0, -1.0, 0.6],
        ),
        (
            [3.0, -1.2, 2.2, 0.1, 0.2],
            [1.0, 1.0, 1.0, 1.0, 1.0],
            [0.0, 0.0, 0.0],
        ),
    ]
}

#[test]
fn network_with_unit_weights_is_the_forward_kinematics() {
    for (form, (q, _, _)) in FORMS
        .into_iter()
        .flat_map(|f| cases().into_iter().map(move |c| (f, c)))
    {
        let heading = 0.4;
        let nodes = forward(form, &L, &q, &[1.0; 5]);
        let fk = world_from_tool_m(&L, q[3], q[4], heading, &Vector3::new(q[0] - heading, q[1], q[2]));
        for i in 0..3 {
            assert!(
                (nodes.outputs()[i] - fk[i]).abs() < 1e-14,
                "{q:?}: {:?} vs {fk:?}",
                nodes.outputs()
            );
        }
    }
}

#[test]
fn network_gradient_matches_finite_differences() {
    let h = 1e-7;
    for (form, (q, w, target)) in FORMS
        .into_iter()
        .flat_map(|f| cases().into_iter().map(move |c| (f, c)))
    {
        let g = gradient(form, &L, &q, &forward(form, &L, &q, &w), &target);
        for i in 0..5 {
            let (mut wp, mut wm) = (w, w);
            wp[i] += h;
            wm[i] -= h;
            let fd = (error_sq_m2(&forward(form, &L, &q, &wp), &target)
                - error_sq_m2(&forward(form, &L, &q, &wm), &target))
                / (2.0 * h);
            assert!(
                (g[i] - fd).abs() < 1e-6 * (1.0 + fd.abs()),
                "{form:?}: ∂E/∂w{i} at {q:?}: {} vs {fd}",
                g[i]
            );
        }
    }
}

#[test]
fn network_jacobian_matches_finite_differences() {
    let h = 1e-7;
    for (form, (q, w, _)) in FORMS
        .into_iter()
        .flat_map(|f| cases().into_iter().map(move |c| (f, c)))
    {
        let j = jacobian(form, &L, &q, &forward(form, &L, &q, &w));
        for c in 0..5 {
            let (mut wp, mut wm) = (w, w);
            wp[c] += h;
            wm[c] -= h;
            let (op, om) = (
                forward(form, &L, &q, &wp).outputs(),
                forward(form, &L, &q, &wm).outputs(),
            );
            for r in 0..3 {
                let fd = (op[r] - om[r]) / (2.0 * h);
                assert!(
                    (j[r][c] - fd).abs() < 1e-7,
                    "{form:?}: J[{r}][{c}] at {q:?}: {} vs {fd}",
                    j[r][c]
                );
            }
        }
    }
}

#[test]
fn network_nodes_match_the_layer_equations() {
    let (q, w, _) = cases()[1];
    let n = forward(CHAPTER, &L, &q, &w);
    assert!((n.x11 - (w[0] * q[0]).cos()).abs() < 1e-15);
    assert!(
        (n.x21 - (w[0] * q[0]).sin()).abs() < 1e-15,
        "sin, not sqrt(1 - x11²): heading is negative"
    );
    assert!((n.x12 - (w[1] * q[1]).cos()).abs() < 1e-15);
    assert!((n.x14 - (w[1] * q[1] + w[2] * q[2])).abs() < 1e-15);
    assert!((n.x22 - (0.4 * n.x12 + 0.3 * n.x14.cos())).abs() < 1e-15);
    assert!((n.x33 - (0.3 - n.x23 - n.x24)).abs() < 1e-15);
    assert!((n.x31 - (w[3] * q[3] + n.x11 * n.x22)).abs() < 1e-15);
}

fn one_iteration(update: NetworkUpdate) -> (Network, NetworkInput) {
    let config = NetworkConfig {
        form: CHAPTER,
        update,
        max_iterations: 1,
        ..NetworkConfig::default()
    };
    let net = Network::new(config, L);
    let input = NetworkInput {
        q: [0.785, -0.43, 1.53, 0.65, 0.65],
        heading_rad: 0.785,
        target_m: [1.004, 1.003, 0.2003],
        previous_posture: [0.0; 2],
    };
    (net, input)
}

#[test]
fn steepest_descent_is_equation_46() {
    let (mut net, input) = one_iteration(NetworkUpdate::SteepestDescent);
    let g = gradient(
        CHAPTER,
        &L,
        &input.q,
        &forward(CHAPTER, &L, &input.q, &[1.0; 5]),
        &input.target_m,
    );
    let out = net.step(&input);
    assert_eq!(out.accepted, 1);
    for i in 0..5 {
        assert_eq!(out.weights[i], 1.0 - 0.05 * g[i]);
    }
    assert_eq!(
        net.state.learning_rate,
        0.05 * 1.05,
        "rate grows after an improvement"
    );
    // References are W ∘ q, eq. (56), with θ1 = θ − φ.
    let r = out.reference;
    assert_eq!(r.b_x_m, out.weights[3] * input.q[3]);
    assert_eq!(r.arm_q_rad[0], out.weights[0] * input.q[0] - input.heading_rad);
    assert_eq!(r.arm_q_rad[2], out.weights[2] * input.q[2]);
}

#[test]
fn diagonal_levenberg_marquardt_is_equation_54() {
    let (mut net, input) = one_iteration(NetworkUpdate::DiagonalLevenbergMarquardt);
    let nodes = forward(CHAPTER, &L, &input.q, &[1.0; 5]);
    let j = jacobian(CHAPTER, &L, &input.q, &nodes);
    let o = nodes.outputs();
    let e: Vec<f64> = (0..3).map(|r| o[r] - input.target_m[r]).collect();
    let out = net.step(&input);
    assert_eq!(out.accepted, 1);
    for i in 0..5 {
        let jte: f64 = (0..3).map(|r| j[r][i] * e[r]).sum();
        let jtj: f64 = (0..3).map(|r| j[r][i] * j[r][i]).sum();
        let want = 1.0 - 0.05 * jte / (jtj + 1e-9);
        assert!(
            (out.weights[i] - want).abs() < 1e-15,
            "w{i}: {} vs {want}",
            out.weights[i]
        );
    }
}

#[test]
fn rejected_iterations_lower_the_rate_and_keep_the_weights() {
    let config = NetworkConfig {
        update: NetworkUpdate::SteepestDescent,
        learning_rate: 50.0,
        rate_max: 100.0,
        max_iterations: 1,
        ..NetworkConfig::default()
    };
    let mut net = Network::new(config, L);
    let out = net.step(&NetworkInput {
        q: [0.785, -0.43, 1.53, 3.0, 3.0],
        heading_rad: 0.785,
        target_m: [3.5, 3.5, 0.3],
        previous_posture: [0.0; 2],
    });
    assert_eq!(out.accepted, 0);
    assert_eq!(out.weights, [1.0; 5]);
    assert_eq!(net.state.learning_rate, 50.0 * 0.95);
}

#[test]
fn every_update_rule_reaches_a_nearby_target() {
    for (form, update) in FORMS.into_iter().flat_map(|f| {
        [
            NetworkUpdate::LevenbergMarquardt,
            NetworkUpdate::DiagonalLevenbergMarquardt,
            NetworkUpdate::SteepestDescent,
        ]
        .map(|u| (f, u))
    }) {
        let config = NetworkConfig {
            form,
            update,
            learning_rate: if update == NetworkUpdate::SteepestDescent {
                0.05
            } else {
                1.0
            },
            max_iterations: 5000,
            tolerance_m: 1e-9,
            ..NetworkConfig::default()
        };
        let mut net = Network::new(config, L);
        let input = NetworkInput {
            q: [0.785, -0.43, 1.53, 0.65, 0.65],
            heading_rad: 0.7,
            target_m: [1.004, 1.003, 0.2003],
            previous_posture: [0.0; 2],
        };
        let out = net.step(&input);
        // Independent check: put the references through eq. (1).
        let r = out.reference;
        let fk = world_from_tool_m(
            &L,
            r.b_x_m,
            r.b_y_m,
            input.heading_rad,
            &Vector3::from(r.arm_q_rad),
        );
        let miss = (fk - Vector3::from(input.target_m)).norm();
        assert!(
            miss < 1e-8,
            "{form:?} {update:?}: misses by {miss:e} after {} iterations",
            out.iterations
        );
        assert!((out.final_error_m - miss).abs() < 1e-12);
    }
}

/// With a posture preference the five rows fix all five coordinates: the references put the
/// tool on the target (eq. 1), their reach is T/τ of the way from the previous one to the
/// preferred one, and so is their heading in the world, checked by the kinematics, not the
/// network's nodes.
#[test]
fn the_posture_rows_fix_the_reach_and_the_yaw() {
    use mm::control::network::NetworkPosture;
    use mm::model::kinematics::arm_reach_and_height_m;
    let tau_s = 0.5;
    let period_s = 0.02;
    for (form, update) in FORMS.into_iter().flat_map(|f| {
        [
            NetworkUpdate::LevenbergMarquardt,
            NetworkUpdate::DiagonalLevenbergMarquardt,
        ]
        .map(|u| (f, u))
    }) {
        let config = NetworkConfig {
            form,
            update,
            learning_rate: 1.0,
            max_iterations: 5000,
            tolerance_m: 1e-10,
            posture_time_s: tau_s,
            preferred_reach_m: Some(0.45),
            preferred_arm_yaw_rad: Some(0.2),
            ..NetworkConfig::default()
        };
        let posture = NetworkPosture::resolve(&config, 0.5, 0.0, period_s);
        let mut net = Network::new(config, L).with_posture(posture);
        let heading_rad = 0.6;
        // The arm's heading in the world given on the turn [π, 3π), as the simulation does.
        let theta_rad = 0.785 + 2.0 * std::f64::consts::PI;
        let q = [theta_rad, -0.43, 1.53, 0.65, 0.65];
        let previous_reach_m = arm_reach_and_height_m(&L, &Vector3::new(0.0, -0.43, 1.53)).0;
        let previous_yaw_rad = 0.79;
        let input = NetworkInput {
            q,
            heading_rad,
            target_m: [1.004, 1.003, 0.2003],
            previous_posture: [previous_reach_m, previous_yaw_rad],
        };
        let out = net.step(&input);
        let r = out.reference;
        let fk = world_from_tool_m(&L, r.b_x_m, r.b_y_m, heading_rad, &Vector3::from(r.arm_q_rad));
        let miss = (fk - Vector3::from(input.target_m)).norm();
        assert!(miss < 1e-9, "{update:?}: tool misses by {miss:e}");
        let k = period_s / tau_s;
        let want_reach_m = previous_reach_m + k * (0.45 - previous_reach_m);
        let reach_m = arm_reach_and_height_m(&L, &Vector3::from(r.arm_q_rad)).0;
        assert!(
            (reach_m - want_reach_m).abs() < 1e-9,
            "{update:?}: reach {reach_m} vs {want_reach_m}"
        );
        let want_yaw_rad = previous_yaw_rad + k * (0.2 + heading_rad - previous_yaw_rad);
        let yaw_rad = mm::math::wrap_angle_rad(r.arm_q_rad[0] + heading_rad);
        assert!(
            (yaw_rad - want_yaw_rad).abs() < 1e-9,
            "{update:?}: yaw {yaw_rad} vs {want_yaw_rad}"
        );
        assert!(
            (yaw_rad - mm::math::wrap_angle_rad(r.arm_heading_world_rad)).abs() < 1e-9,
            "the heading output is the yaw in the world"
        );
    }
}

#[test]
fn pole_placement_puts_the_poles_where_equation_26_says() {
    for (j, beta, n) in [(0.1537, 20.0, 3.0), (0.2967, 8.0, 1.5), (0.03, 50.0, 10.0)] {
        let g = PidGains::pole_placement(j, beta, n);
        // Characteristic polynomial J s³ + kD s² + kP s + kI, eq. (25).
        let p = |s: f64| j * s * s * s + g.kd_nms_per_rad * s * s + g.kp_nm_per_rad * s + g.ki_nm_per_rad_s;
        let dp = |s: f64| 3.0 * j * s * s + 2.0 * g.kd_nms_per_rad * s + g.kp_nm_per_rad;
        let scale = j * (n * beta).powi(3);
        assert!(p(-beta).abs() < 1e-12 * scale, "−β is a root");
        assert!(dp(-beta).abs() < 1e-12 * scale / beta, "−β is a double root");
        assert!(p(-n * beta).abs() < 1e-12 * scale, "−nβ is a root");
    }
}

#[test]
fn pid_on_a_pure_inertia_matches_the_closed_loop_step_response() {
    // J θ̈ = τ under the PID with n = 1: all three poles at −β. With θ̇d = 0 after the step,
    // ė = −θ̇, so E(s) = (J s³ + k_D s²)/(J (s+β)³) · 1/s = (s² + 3βs)/(s+β)³, whose inverse
    // Laplace transform is e(t) = e^{−βt}(1 + βt − (βt)²).
    let (j, beta) = (0.3, 20.0);
    let mut pid = Pid::new(PidGains::pole_placement(j, beta, 1.0), 1e9, AntiWindup::None);
    let (mut q, mut qd) = (0.0f64, 0.0f64);
    let dt = 1e-5;
    let mut worst = 0.0f64;
    for k in 1..=(10.0 / beta / dt) as usize {
        let out = pid.step(&PidInput {
            error_rad: 1.0 - q,
            error_rate_rad_per_s: -qd,
            dt_s: dt,
        });
        qd += out.torque_nm / j * dt;
        q += qd * dt;
        let bt = beta * k as f64 * dt;
        let analytic = (-bt).exp() * (1.0 + bt - bt * bt);
        worst = worst.at_least(((1.0 - q) - analytic).abs());
    }
    assert!(
        worst < 2e-3,
        "largest departure from the analytic response: {worst}"
    );
}

#[test]
fn conditional_anti_windup_freezes_the_integral_in_saturation() {
    let gains = PidGains::pole_placement(0.3, 20.0, 3.0);
    let mut frozen = Pid::new(gains, 5.0, AntiWindup::Conditional);
    let mut winding = Pid::new(gains, 5.0, AntiWindup::None);
    let input = PidInput {
        error_rad: 0.5,
        error_rate_rad_per_s: 0.0,
        dt_s: 1e-3,
    };
    for _ in 0..100 {
        let a = frozen.step(&input);
        let b = winding.step(&input);
        assert_eq!(a.torque_nm, 5.0);
        assert_eq!(b.torque_nm, 5.0);
        assert!(a.saturated);
    }
    assert_eq!(frozen.state.integral_rad_s, 0.0);
    assert!((winding.state.integral_rad_s - 0.05).abs() < 1e-12);
    // Saturated by a wound-up integral while the error has turned: integrating unwinds, so
    // it is allowed.
    frozen.state.integral_rad_s = 0.05;
    let back = frozen.step(&PidInput {
        error_rad: -0.001,
        ..input
    });
    assert_eq!(back.torque_nm, 5.0);
    assert!((frozen.state.integral_rad_s - (0.05 - 0.001 * 1e-3)).abs() < 1e-15);
}

#[test]
fn precompensator_follows_equations_18_to_21() {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let config = PrecompensatorConfig::default();
    let mut pre = Precompensator::new(loaded.precompensator_rules.engine.clone(), &config, 1);
    let first = pre.step(&PrecompensatorInput {
        desired_rad: 0.5,
        measured_rad: 0.49,
    });
    assert!((first.error_rad - 0.01).abs() < 1e-15);
    assert_eq!(first.delta_error_rad, 0.0, "no e(k−1) yet");
    let second = pre.step(&PrecompensatorInput {
        desired_rad: 0.5,
        measured_rad: 0.4902,
    });
    assert!((second.delta_error_rad - (second.error_rad - first.error_rad)).abs() < 1e-18);
    // m = F(e/Se, Δe/SΔe)·Sm and θc = θd + m.
    let mut m = [0.0];
    loaded.precompensator_rules.engine.eval(
        &pre.normalised_inputs(second.error_rad, second.delta_error_rad),
        &mut m,
    );
    assert_eq!(second.correction_rad, m[0] * 0.005);
    assert_eq!(second.corrected_rad, 0.5 + second.correction_rad);
    assert!(second.correction_rad > 0.0, "positive error, positive push");

    let off = PrecompensatorConfig {
        enabled: false,
        ..config
    };
    let mut pre = Precompensator::new(loaded.precompensator_rules.engine.clone(), &off, 0);
    let out = pre.step(&PrecompensatorInput {
        desired_rad: 0.3,
        measured_rad: 0.1,
    });
    assert_eq!(out.corrected_rad, 0.3);
}

#[test]
fn turn_and_drive_steers_towards_the_goal() {
    let mut loaded = LoadedScenario::default_scenario().unwrap();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/rulebases/platform-turn-and-drive.fcl");
    loaded.platform_rules =
        mm::scenario::RuleBase::parse(std::fs::read_to_string(&path).unwrap(), path).unwrap();
    let params = PlatformParams::default();
    let config = PlatformControllerConfig {
        mapping: PlatformMapping::TurnAndDrive,
        ..PlatformControllerConfig::default()
    };
    let ctl = PlatformController::new(
        loaded.platform_rules.engine.clone(),
        config.clone(),
        params.clone(),
    );
    let at = |gx: f64, gy: f64| {
        ctl.step(&PlatformControlInput {
            goal_x_m: gx,
            goal_y_m: gy,
            b_x_m: 0.0,
            b_y_m: 0.0,
            heading_rad: 0.0,
        })
    };
    let ahead = at(0.01, 0.0);
    assert_eq!(ahead.bearing_deg, 0.0);
    assert_eq!(ahead.steering_deg, 0.0);
    assert!((ahead.speed_mps - 0.01 / config.reach_time_s).abs() < 1e-12);
    assert_eq!(ahead.wheels.right_rad_per_s, ahead.wheels.left_rad_per_s);
    let far = at(3.0, 0.0);
    assert_eq!(far.speed_mps, config.max_speed_mps);
    let left = at(1.0, 1.0);
    assert!((left.bearing_deg - 45.0).abs() < 1e-12);
    assert!(left.steering_deg > 0.0 && left.yaw_rate_rad_per_s > 0.0);
    assert!(left.wheels.right_rad_per_s > left.wheels.left_rad_per_s);
    let right = at(1.0, -1.0);
    assert_eq!(right.steering_deg, -left.steering_deg);
    let behind = at(-1.0, 0.1);
    assert_eq!(behind.speed_mps, 0.0, "turns on the spot first");
    assert!(behind.steering_deg > 80.0);
    assert!((behind.wheels.right_rad_per_s + behind.wheels.left_rad_per_s).abs() < 1e-12);
}

/// steer-b's claim, checked by driving the platform: the (v, ω) it commands, held for T_reach
/// and integrated by the odometry in 10 000 sub-steps, bring B onto the goal, forward when the
/// goal is ahead and in reverse when it is behind; γ is the bearing from the leading end.
#[test]
fn steer_b_puts_b_on_the_goal_in_one_reach_time() {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let params = PlatformParams::default();
    let config = PlatformControllerConfig::default();
    assert_eq!(config.mapping, PlatformMapping::SteerB);
    let ctl = PlatformController::new(
        loaded.platform_rules.engine.clone(),
        config.clone(),
        params.clone(),
    );
    let heading_rad = 0.3;
    let start = params.state_with_control_point(1.0, 2.0, heading_rad);
    for k in 0..24 {
        // Goals all round B, 6 mm away (a period's travel at the task's speed) and 0.25 m away
        // (capped at v_max · T_reach).
        for distance_m in [0.006, 0.25] {
            let direction_rad = heading_rad + 0.1 + k as f64 * std::f64::consts::TAU / 24.0;
            let goal = [
                1.0 + distance_m * direction_rad.cos(),
                2.0 + distance_m * direction_rad.sin(),
            ];
            let out = ctl.step(&PlatformControlInput {
                goal_x_m: goal[0],
                goal_y_m: goal[1],
                b_x_m: 1.0,
                b_y_m: 2.0,
                heading_rad,
            });
            let bearing_rad = mm::math::wrap_angle_rad(direction_rad - heading_rad);
            let reverse = bearing_rad.abs() > std::f64::consts::FRAC_PI_2;
            assert_eq!(out.speed_mps < 0.0, reverse, "bearing {bearing_rad}");
            let seen_rad = if reverse {
                mm::math::wrap_angle_rad(bearing_rad + std::f64::consts::PI)
            } else {
                bearing_rad
            };
            assert!((out.bearing_deg - seen_rad.to_degrees()).abs() < 1e-9);
            assert!((out.steering_deg - out.bearing_deg).abs() < 1e-9, "γ = θ");
            let n = 10_000;
            let mut state = start;
            for _ in 0..n {
                state = params.step(&state, &out.wheels, config.reach_time_s / n as f64);
            }
            let (bx, by) = params.control_point_m(&state);
            let travelled_m = distance_m.at_most(config.max_speed_mps * config.reach_time_s);
            let want = [
                1.0 + travelled_m * direction_rad.cos(),
                2.0 + travelled_m * direction_rad.sin(),
            ];
            let miss_m = (bx - want[0]).hypot(by - want[1]);
            assert!(
                miss_m < 2e-6 * travelled_m / 0.006,
                "k {k}, {distance_m} m: B misses by {miss_m:e} m"
            );
        }
    }
}

/// The invariant form's references are u = q + s (W − 1), s = 1 rad for the angles and 1/√2 m
/// for B: the weights offset the measured inputs instead of scaling them (ARCHITECTURE.md,
/// "The network's form").
#[test]
fn the_invariant_form_offsets_its_inputs() {
    let (q, w, _) = cases()[1];
    let n = forward(NetworkForm::Invariant, &L, &q, &w);
    let s = [1.0, 1.0, 1.0, 0.5f64.sqrt(), 0.5f64.sqrt()];
    let u: [f64; 5] = std::array::from_fn(|i| q[i] + s[i] * (w[i] - 1.0));
    assert_eq!(n.placed_inputs(), u);
    assert!((n.x11 - u[0].cos()).abs() < 1e-15);
    assert!((n.x14 - (u[1] + u[2])).abs() < 1e-15);
    assert!((n.x31 - (u[3] + n.x11 * n.x22)).abs() < 1e-15);
}

/// One training step moved rigidly: the task and the measured state turned by α about the
/// world's z axis and moved by (dx, dy). The invariant form's references move with it (B's
/// by the same motion, the heading by α, the arm's joints not at all) for every update rule,
/// from a B on a world axis and at the origin too; the chapter's form cannot move a B that
/// sits on an axis along it.
#[test]
fn one_step_is_invariant_under_rigid_motions_of_the_world() {
    use mm::control::network::NetworkPosture;
    let motions = [
        (0.0, 0.0, 0.0),
        (0.7, 3.0, -2.0),
        (-2.4, -0.65, -0.65),
        (std::f64::consts::PI, 12.0, 0.0),
    ];
    let base = NetworkInput {
        q: [0.785, -0.43, 1.53, 0.65, 0.65],
        heading_rad: 0.7,
        target_m: [1.004, 1.003, 0.2003],
        previous_posture: [0.5, 0.79],
    };
    let moved = |(a, dx, dy): (f64, f64, f64)| {
        let (s, c) = f64::sin_cos(a);
        let turn = |x: f64, y: f64| (c * x - s * y + dx, s * x + c * y + dy);
        let (bx, by) = turn(base.q[3], base.q[4]);
        let (tx, ty) = turn(base.target_m[0], base.target_m[1]);
        NetworkInput {
            q: [base.q[0] + a, base.q[1], base.q[2], bx, by],
            heading_rad: base.heading_rad + a,
            target_m: [tx, ty, base.target_m[2]],
            previous_posture: [base.previous_posture[0], base.previous_posture[1] + a],
        }
    };
    for update in [
        NetworkUpdate::LevenbergMarquardt,
        NetworkUpdate::DiagonalLevenbergMarquardt,
        NetworkUpdate::SteepestDescent,
    ] {
        for posture_time_s in [0.0, 1.0] {
            let config = NetworkConfig {
                update,
                posture_time_s,
                ..NetworkConfig::default()
            };
            let net = || {
                let posture = NetworkPosture::resolve(&config, 0.5, 0.1, 0.02);
                Network::new(config.clone(), L).with_posture(posture)
            };
            let reference = net().step(&base);
            for motion in motions {
                let (a, dx, dy) = motion;
                let input = moved(motion);
                let out = net().step(&input);
                let (s, c) = f64::sin_cos(a);
                let r0 = reference.reference;
                let want_b = (c * r0.b_x_m - s * r0.b_y_m + dx, s * r0.b_x_m + c * r0.b_y_m + dy);
                let r = out.reference;
                let what = format!("{update:?} τ {posture_time_s} moved by {motion:?}");
                // Equal iteration counts, equal references up to the moved coordinates'
                // rounding: every update rule's step is equivariant (ARCHITECTURE.md, "The
                // network's form").
                let close = 1e-12;
                assert_eq!(out.iterations, reference.iterations, "{what}: iterations");
                assert!(
                    (r.b_x_m - want_b.0).abs() < close,
                    "{what}: B x {} vs {}",
                    r.b_x_m,
                    want_b.0
                );
                assert!(
                    (r.b_y_m - want_b.1).abs() < close,
                    "{what}: B y {} vs {}",
                    r.b_y_m,
                    want_b.1
                );
                assert!(
                    (r.arm_heading_world_rad - (r0.arm_heading_world_rad + a)).abs() < close,
                    "{what}"
                );
                for i in 0..3 {
                    assert!(
                        (r.arm_q_rad[i] - r0.arm_q_rad[i]).abs() < close,
                        "{what}: θ{}",
                        i + 1
                    );
                }
                assert!(
                    (out.final_error_m - reference.final_error_m).abs() < close,
                    "{what}"
                );
            }
        }
    }
    // The chapter's limitation: with B on the world's x axis, b2 y_B is 0 whatever b2 is.
    let on_axis = NetworkInput {
        q: [0.0, -0.43, 1.53, 2.0, 0.0],
        heading_rad: 0.0,
        target_m: [2.5, 0.3, 0.2],
        previous_posture: [0.5, 0.0],
    };
    let chapter = Network::new(
        NetworkConfig {
            form: CHAPTER,
            posture_time_s: 0.0,
            ..NetworkConfig::default()
        },
        L,
    )
    .step(&on_axis);
    assert_eq!(
        chapter.reference.b_y_m, 0.0,
        "the chapter's B cannot leave the x axis"
    );
    let invariant = Network::new(
        NetworkConfig {
            posture_time_s: 0.0,
            ..NetworkConfig::default()
        },
        L,
    )
    .step(&on_axis);
    assert!(
        invariant.final_error_m < 1e-7,
        "the invariant form reaches it: {}",
        invariant.final_error_m
    );
}
