#![allow(clippy::disallowed_methods)] // independent derivations use std's libm on purpose: compared within tolerances, not bits
//! The plant checked against independent derivations: kinetic energy of the link geometry,
//! Lagrange's equations by finite differences, energy conservation, closed-form platform motion.

use mm::model::kinematics::{arm_pitch_for, tool_jacobian_m_per_rad, world_from_tool_m};
use mm::model::{ArmDynamics, ArmParams, ArmState, PlatformParams, PlatformState, WheelSpeeds};
use nalgebra::{Matrix3, Vector3};

fn grid() -> Vec<Vector3<f64>> {
    let mut out = Vec::new();
    for i in 0..5 {
        for j in 0..7 {
            for k in 0..7 {
                out.push(Vector3::new(
                    -2.0 + i as f64,
                    -3.0 + j as f64 * 1.0,
                    -3.0 + k as f64 * 1.0,
                ));
            }
        }
    }
    out
}

/// World positions of a point at distance s along link 2 or 3 (link = 2 or 3), from the
/// geometry alone: yaw about z, pitch "down positive".
fn point_m(p: &ArmParams, q: &Vector3<f64>, link: usize, s: f64) -> Vector3<f64> {
    let [l1, l2, _] = p.link_lengths_m;
    let (radial, height) = if link == 2 {
        (s * q[1].cos(), l1 - s * q[1].sin())
    } else {
        (
            l2 * q[1].cos() + s * (q[1] + q[2]).cos(),
            l1 - l2 * q[1].sin() - s * (q[1] + q[2]).sin(),
        )
    };
    Vector3::new(radial * q[0].cos(), radial * q[0].sin(), height)
}

/// Kinetic energy by integrating ½ ρ |v|² along the rods (Simpson's rule, exact because |v|²
/// is quadratic in s), with v from central differences of positions; link 1 spins in place.
fn kinetic_energy_independent(p: &ArmParams, q: &Vector3<f64>, qd: &Vector3<f64>) -> f64 {
    let h = 1e-6;
    let velocity = |link: usize, s: f64| {
        (point_m(p, &(q + qd * h), link, s) - point_m(p, &(q - qd * h), link, s)) / (2.0 * h)
    };
    let mut t = 0.5 * (0.5 * p.link_masses_kg[0] * p.link1_radius_m.powi(2)) * qd[0] * qd[0];
    for (link, len, mass) in [
        (2, p.link_lengths_m[1], p.link_masses_kg[1]),
        (3, p.link_lengths_m[2], p.link_masses_kg[2]),
    ] {
        let v2 = |s: f64| velocity(link, s).norm_squared();
        let integral = len / 6.0 * (v2(0.0) + 4.0 * v2(0.5 * len) + v2(len));
        t += 0.5 * mass / len * integral;
    }
    // The payload: a point at the end of link 3.
    t += 0.5 * p.payload_kg * velocity(3, p.link_lengths_m[2]).norm_squared();
    t
}

fn potential_energy_independent(p: &ArmParams, q: &Vector3<f64>) -> f64 {
    let [l1, l2, l3] = p.link_lengths_m;
    let [m1, m2, m3] = p.link_masses_kg;
    let g = p.gravity_mps2;
    g * (m1 * 0.5 * l1
        + m2 * point_m(p, q, 2, 0.5 * l2)[2]
        + m3 * point_m(p, q, 3, 0.5 * l3)[2]
        + p.payload_kg * point_m(p, q, 3, l3)[2])
}

#[test]
fn mass_matrix_is_symmetric_positive_definite_on_a_grid() {
    let dynamics = ArmDynamics::new(ArmParams::default());
    for q in grid() {
        let m = dynamics.mass_matrix(&q);
        assert_eq!(m, m.transpose(), "M not symmetric at {q:?}");
        let eig = m.symmetric_eigenvalues();
        assert!(eig.min() > 1e-4, "M not positive definite at {q:?}: {eig:?}");
    }
}

/// The default arm and one carrying a 0.7 kg payload at the tool.
fn arms() -> [ArmParams; 2] {
    [
        ArmParams::default(),
        ArmParams {
            payload_kg: 0.7,
            ..Default::default()
        },
    ]
}

#[test]
fn mass_matrix_matches_kinetic_energy_of_the_geometry() {
    for p in arms() {
        let dynamics = ArmDynamics::new(p.clone());
        for q in grid().into_iter().step_by(7) {
            let m = dynamics.mass_matrix(&q);
            // Polarisation: M_ij = T(e_i + e_j) − T(e_i) − T(e_j) for the quadratic form T = ½q̇ᵀMq̇.
            let e = |i: usize| Vector3::from_fn(|r, _| (r == i) as u8 as f64);
            let t = |v: Vector3<f64>| kinetic_energy_independent(&p, &q, &v);
            let independent = Matrix3::from_fn(|i, j| {
                if i == j {
                    2.0 * t(e(i))
                } else {
                    t(e(i) + e(j)) - t(e(i)) - t(e(j))
                }
            });
            assert!(
                (m - independent).abs().max() < 1e-7,
                "payload {} at {q:?}\n{m}\nvs\n{independent}",
                p.payload_kg
            );
        }
    }
}

#[test]
fn constant_inertia_matches_design_values() {
    let j = ArmDynamics::new(ArmParams::default()).constant_inertia_kgm2();
    for (got, want) in j.iter().zip([0.1537, 0.2967, 0.0300]) {
        assert!((got - want).abs() < 5e-5, "{j:?}");
    }
    // And J is the mean of M_ii over θ2, θ3 (its constant Fourier term).
    let dynamics = ArmDynamics::new(ArmParams::default());
    let n = 64;
    let mut mean = [0.0; 3];
    for a in 0..n {
        for b in 0..n {
            let q = Vector3::new(
                0.0,
                a as f64 * std::f64::consts::TAU / n as f64,
                b as f64 * std::f64::consts::TAU / n as f64,
            );
            let m = dynamics.mass_matrix(&q);
            for i in 0..3 {
                mean[i] += m[(i, i)] / (n * n) as f64;
            }
        }
    }
    assert!((mean[0] - j[0]).abs() < 1e-12, "{mean:?} vs {j:?}");
}

#[test]
fn coriolis_and_gravity_follow_from_lagrange_by_finite_differences() {
    for p in arms() {
        let dynamics = ArmDynamics::new(p.clone());
        let h = 1e-6;
        for (k, q) in grid().into_iter().enumerate().step_by(5) {
            let qd = Vector3::new(
                0.7 - 0.1 * (k % 7) as f64,
                -1.3 + 0.2 * (k % 5) as f64,
                2.1 - 0.3 * (k % 3) as f64,
            );
            // h = Ṁq̇ − ½∂(q̇ᵀMq̇)/∂q with both derivatives by central differences of M.
            let m_dot =
                (dynamics.mass_matrix(&(q + qd * h)) - dynamics.mass_matrix(&(q - qd * h))) / (2.0 * h);
            let mut expected = m_dot * qd;
            for i in 0..3 {
                let mut dq = Vector3::zeros();
                dq[i] = h;
                let dm = (dynamics.mass_matrix(&(q + dq)) - dynamics.mass_matrix(&(q - dq))) / (2.0 * h);
                expected[i] -= 0.5 * qd.dot(&(dm * qd));
            }
            let got = dynamics.coriolis_nm(&q, &qd);
            assert!(
                (got - expected).abs().max() < 1e-7,
                "coriolis at {q:?}: {got:?} vs {expected:?}"
            );

            let gravity = Vector3::from_fn(|i, _| {
                let mut dq = Vector3::zeros();
                dq[i] = h;
                (potential_energy_independent(&p, &(q + dq)) - potential_energy_independent(&p, &(q - dq)))
                    / (2.0 * h)
            });
            let got = dynamics.gravity_nm(&q);
            assert!(
                (got - gravity).abs().max() < 1e-7,
                "gravity at {q:?}: {got:?} vs {gravity:?}"
            );
            let v = dynamics.potential_energy_j(&q) - potential_energy_independent(&p, &q);
            assert!(v.abs() < 1e-12);
        }
    }
}

/// The payload's torque by Newton's law for the point, independently of the closed forms:
/// the plant with a payload needs τ_nominal + Jᵀ m_p (J q̈ + J̇ q̇ + g ẑ), with J the tool
/// Jacobian and J̇q̇ by central differences of J along q̇. The plant's friction is its own
/// (3× viscous, 0.3 N·m Coulomb) while the nominal arm's stays what the controllers assume.
#[test]
fn a_payload_adds_newtons_force_on_a_point_at_the_tool() {
    let plant = ArmParams {
        payload_kg: 0.8,
        plant_viscous_friction_factor: 3.0,
        plant_coulomb_friction_nm: Some([0.3; 3]),
        ..Default::default()
    };
    let with_payload = ArmDynamics::new(plant.clone());
    // The same friction without the payload: the nominal arm with the plant's friction.
    let bare = ArmDynamics::new(ArmParams {
        payload_kg: 0.0,
        ..plant.clone()
    });
    let g = plant.gravity_mps2;
    let h = 1e-6;
    let mut worst = 0.0f64;
    for (k, q) in grid().into_iter().enumerate().step_by(3) {
        let qd = Vector3::new(
            0.4 - 0.1 * (k % 5) as f64,
            1.1 - 0.3 * (k % 7) as f64,
            -0.6 + 0.2 * (k % 4) as f64,
        );
        let qdd = Vector3::new(
            2.0 - (k % 3) as f64,
            -1.5 + 0.5 * (k % 6) as f64,
            3.0 - (k % 5) as f64,
        );
        let state = ArmState {
            q_rad: q,
            qd_rad_per_s: qd,
        };
        let j = tool_jacobian_m_per_rad(&plant.link_lengths_m, 0.0, &q);
        let j_dot_qd = (tool_jacobian_m_per_rad(&plant.link_lengths_m, 0.0, &(q + qd * h))
            - tool_jacobian_m_per_rad(&plant.link_lengths_m, 0.0, &(q - qd * h)))
            / (2.0 * h)
            * qd;
        let force = plant.payload_kg * (j * qdd + j_dot_qd + Vector3::new(0.0, 0.0, g));
        let expected = bare.inverse_dynamics_nm(&state, &qdd) + j.transpose() * force;
        let got = with_payload.inverse_dynamics_nm(&state, &qdd);
        worst = worst.max((got - expected).abs().max());
    }
    assert!(worst < 1e-7, "{worst}");
    // The plant's friction, and the nominal arm's.
    let qd = Vector3::new(0.5, -2.0, 1.0);
    let f = with_payload.friction_nm(&qd);
    for i in 0..3 {
        let want = 3.0 * plant.viscous_friction_nms_per_rad[i] * qd[i]
            + 0.3 * (qd[i] / plant.coulomb_smoothing_rad_per_s).tanh();
        assert!((f[i] - want).abs() < 1e-12, "{f:?}");
    }
    let nominal = ArmDynamics::new(plant.nominal()).friction_nm(&qd);
    assert_eq!(nominal, ArmDynamics::new(ArmParams::default()).friction_nm(&qd));
    assert_eq!(
        ArmDynamics::new(plant.nominal()).constant_inertia_kgm2(),
        ArmDynamics::new(ArmParams::default()).constant_inertia_kgm2()
    );
}

#[test]
fn inverse_and_forward_dynamics_agree() {
    let p = ArmParams {
        coulomb_friction_nm: [0.5, 0.3, 0.1],
        ..Default::default()
    };
    let dynamics = ArmDynamics::new(p);
    for (k, q) in grid().into_iter().enumerate() {
        let state = ArmState {
            q_rad: q,
            qd_rad_per_s: Vector3::new(
                0.3 * (k % 4) as f64 - 0.5,
                1.0 - 0.4 * (k % 6) as f64,
                0.2 * (k % 9) as f64 - 0.8,
            ),
        };
        let tau = Vector3::new(
            3.0 - (k % 7) as f64,
            10.0 - 2.0 * (k % 11) as f64,
            1.5 - 0.5 * (k % 5) as f64,
        );
        let qdd = dynamics.forward_dynamics(&state, &tau);
        let back = dynamics.inverse_dynamics_nm(&state, &qdd);
        let scale = tau.abs().max().max(1.0);
        assert!(
            (back - tau).abs().max() < 1e-12 * scale * 10.0,
            "{back:?} vs {tau:?}"
        );
    }
}

#[test]
fn unactuated_frictionless_arm_conserves_energy_for_ten_seconds() {
    let p = ArmParams {
        viscous_friction_nms_per_rad: [0.0; 3],
        ..Default::default()
    };
    let dynamics = ArmDynamics::new(p);
    let mut state = ArmState {
        q_rad: Vector3::new(0.0, 0.3, -0.6),
        qd_rad_per_s: Vector3::new(1.0, 0.5, -0.5),
    };
    let energy = |s: &ArmState| dynamics.kinetic_energy_j(s) + dynamics.potential_energy_j(&s.q_rad);
    let e0 = energy(&state);
    assert!(
        e0.abs() > 1.0,
        "the test needs a meaningful energy scale, E0 = {e0}"
    );
    let mut worst = 0.0f64;
    let mut max_speed = 0.0f64;
    for _ in 0..10_000 {
        state = dynamics.rk4_step(&state, &Vector3::zeros(), 1e-3);
        worst = worst.max((energy(&state) - e0).abs() / e0.abs());
        max_speed = max_speed.max(state.qd_rad_per_s.abs().max());
    }
    assert!(
        max_speed > 3.0,
        "the arm should swing hard under gravity, max |q̇| = {max_speed}"
    );
    assert!(worst < 1e-6, "relative energy drift {worst:e}");
}

#[test]
fn friction_dissipates_energy() {
    let dynamics = ArmDynamics::new(ArmParams::default());
    let mut state = ArmState {
        q_rad: Vector3::new(0.0, 0.3, -0.6),
        qd_rad_per_s: Vector3::new(1.0, 0.5, -0.5),
    };
    let energy = |s: &ArmState| dynamics.kinetic_energy_j(s) + dynamics.potential_energy_j(&s.q_rad);
    let mut previous = energy(&state);
    for _ in 0..2000 {
        state = dynamics.rk4_step(&state, &Vector3::zeros(), 1e-3);
        let e = energy(&state);
        assert!(e <= previous + 1e-9, "energy rose from {previous} to {e}");
        previous = e;
    }
}

#[test]
fn tool_jacobian_matches_finite_differences() {
    let lengths = ArmParams::default().link_lengths_m;
    let h = 1e-6;
    for q in grid().into_iter().step_by(3) {
        for heading in [-2.0, 0.0, 0.785, 2.5] {
            let j = tool_jacobian_m_per_rad(&lengths, heading, &q);
            for c in 0..3 {
                let mut dq = Vector3::zeros();
                dq[c] = h;
                let fd = (world_from_tool_m(&lengths, 1.0, 2.0, heading, &(q + dq))
                    - world_from_tool_m(&lengths, 1.0, 2.0, heading, &(q - dq)))
                    / (2.0 * h);
                assert!((j.column(c) - fd).abs().max() < 1e-8, "column {c} at {q:?}");
            }
        }
    }
}

#[test]
fn forward_kinematics_is_equation_1() {
    let lengths = [0.3, 0.4, 0.3];
    let q = Vector3::new(0.2, 0.4, -0.9);
    let (xb, yb, phi) = (1.5, -0.5, 0.7);
    let p = world_from_tool_m(&lengths, xb, yb, phi, &q);
    let theta: f64 = q[0] + phi;
    let r = 0.4 * q[1].cos() + 0.3 * (q[1] + q[2]).cos();
    assert!((p[0] - (xb + theta.cos() * r)).abs() < 1e-15);
    assert!((p[1] - (yb + theta.sin() * r)).abs() < 1e-15);
    assert!((p[2] - (0.3 - 0.4 * q[1].sin() - 0.3 * (q[1] + q[2]).sin())).abs() < 1e-15);
}

#[test]
fn inverse_kinematics_reaches_the_requested_point() {
    let lengths = [0.3, 0.4, 0.3];
    for (reach, height) in [(0.5, 0.2), (0.3, 0.5), (0.65, 0.3), (0.2, -0.1)] {
        for elbow_up in [true, false] {
            let (q2, q3) = arm_pitch_for(&lengths, reach, height, elbow_up).unwrap();
            let p = world_from_tool_m(&lengths, 0.0, 0.0, 0.0, &Vector3::new(0.0, q2, q3));
            assert!(
                (p[0] - reach).abs() < 1e-12 && (p[2] - height).abs() < 1e-12,
                "{reach} {height}: {p:?}"
            );
        }
    }
    assert!(arm_pitch_for(&lengths, 0.8, 0.3, true).is_none());
}

#[test]
fn platform_obeys_the_nonholonomic_constraint_at_every_step() {
    let params = PlatformParams::default();
    let mut state = PlatformState {
        x_o_m: 0.3,
        y_o_m: -0.2,
        heading_rad: 0.4,
        ..Default::default()
    };
    for k in 0..5000 {
        let wheels = WheelSpeeds {
            right_rad_per_s: 5.0 * ((k as f64) * 0.01).sin() + 2.0,
            left_rad_per_s: 4.0 * ((k as f64) * 0.013).cos() - 1.0,
        };
        let next = params.step(&state, &wheels, 1e-3);
        let (dx, dy) = (next.x_o_m - state.x_o_m, next.y_o_m - state.y_o_m);
        // Eq. (4) over a step: O moves along its axis (at the mid-step heading).
        let mid = 0.5 * (state.heading_rad + next.heading_rad);
        let lateral = dy * mid.cos() - dx * mid.sin();
        assert!(lateral.abs() < 1e-15, "step {k}: lateral motion {lateral:e}");
        // And eq. (8)–(9): the moved distance and turn follow the wheel increments.
        let along = dx * mid.cos() + dy * mid.sin();
        let r = params.wheel_radius_m;
        let want_along = 0.5 * r * (wheels.right_rad_per_s + wheels.left_rad_per_s) * 1e-3;
        assert!((along - want_along).abs() < 1e-15);
        state = next;
    }
}

#[test]
fn straight_driving_and_turning_on_the_spot_match_closed_forms() {
    let params = PlatformParams::default();
    let start = params.state_with_control_point(1.0, 2.0, 0.6);
    let (bx0, by0) = params.control_point_m(&start);
    assert!((bx0 - 1.0).abs() < 1e-15 && (by0 - 2.0).abs() < 1e-15);

    let w = 7.0;
    let mut s = start;
    for _ in 0..3000 {
        s = params.step(
            &s,
            &WheelSpeeds {
                right_rad_per_s: w,
                left_rad_per_s: w,
            },
            1e-3,
        );
    }
    let distance = params.wheel_radius_m * w * 3.0;
    assert!((s.x_o_m - (start.x_o_m + distance * 0.6f64.cos())).abs() < 1e-12);
    assert!((s.y_o_m - (start.y_o_m + distance * 0.6f64.sin())).abs() < 1e-12);
    assert_eq!(s.heading_rad, 0.6);
    assert!((s.wheel_right_rad - w * 3.0).abs() < 1e-12);

    let mut s = start;
    for _ in 0..2000 {
        s = params.step(
            &s,
            &WheelSpeeds {
                right_rad_per_s: w,
                left_rad_per_s: -w,
            },
            1e-3,
        );
    }
    let turned = params.wheel_radius_m / params.half_track_m * w * 2.0;
    assert!((s.heading_rad - (0.6 + turned)).abs() < 1e-12);
    assert!((s.x_o_m - start.x_o_m).abs() < 1e-15 && (s.y_o_m - start.y_o_m).abs() < 1e-15);
    // B swings round O on a circle of radius d.
    let (bx, by) = params.control_point_m(&s);
    let d = ((bx - s.x_o_m).powi(2) + (by - s.y_o_m).powi(2)).sqrt();
    assert!((d - params.control_point_offset_m).abs() < 1e-12);
}

#[test]
fn wheel_commands_invert_equations_8_and_9_and_respect_the_limit() {
    let params = PlatformParams::default();
    let w = params.wheel_speeds_for(0.5, 0.8);
    let r = params.wheel_radius_m;
    let v = 0.5 * r * (w.right_rad_per_s + w.left_rad_per_s);
    let omega = params.yaw_rate_rad_per_s(&w);
    assert!((v - 0.5).abs() < 1e-12 && (omega - 0.8).abs() < 1e-12);
    let fast = params.wheel_speeds_for(10.0, 4.0);
    assert!(
        fast.right_rad_per_s.abs().max(fast.left_rad_per_s.abs())
            <= params.wheel_speed_limit_rad_per_s + 1e-12
    );
    // Same curvature as asked for.
    let v = 0.5 * r * (fast.right_rad_per_s + fast.left_rad_per_s);
    assert!((v / params.yaw_rate_rad_per_s(&fast) - 10.0 / 4.0).abs() < 1e-12);
}
