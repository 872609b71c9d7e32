//! The 3-DOF RRR arm of chapter §3.2, eq. (3): τ = M(θ)θ̈ + B(θ,θ̇)θ̇ + F(θ̇) + G(θ).
//!
//! Joint 1 is a yaw about the platform's vertical axis, joints 2 and 3 pitch in the vertical
//! plane that joint 1 turns; positive θ2 lowers the arm (ARCHITECTURE.md, "The model"). The closed forms below
//! come from the Lagrangian of that geometry:
//!
//! * link 1: solid cylinder of radius ρ1 about its own (vertical) axis, I1 = ½ m1 ρ1²;
//! * links 2 and 3: uniform slender rods, centres of mass at mid-link.
//!
//! Because yaw velocity is perpendicular to the arm's plane, the kinetic energy splits into a
//! yaw part ½ M11(θ) θ̇1² and a planar two-link part, so M12 = M13 = 0. With
//! K2 = m2 l2²/3 + m3 l2², K23 = m3 l2 l3, K3 = m3 l3²/3:
//!
//! ```text
//! M11 = I1 + K2 cos²θ2 + K23 cosθ2 cos(θ2+θ3) + K3 cos²(θ2+θ3)
//! M22 = K2 + K3 + K23 cosθ3,  M23 = K3 + ½ K23 cosθ3,  M33 = K3
//! G2  = −g (m2 l2/2 + m3 l2) cosθ2 − g m3 l3/2 cos(θ2+θ3),  G3 = −g m3 l3/2 cos(θ2+θ3)
//! ```
//!
//! The Coriolis/centrifugal vector is h = Ṁθ̇ − ½ ∂(θ̇ᵀMθ̇)/∂θ, evaluated from the analytic
//! ∂M/∂θ2 and ∂M/∂θ3 (M does not depend on θ1). The arm is modelled with a fixed base, as the
//! chapter does: the platform's motion does not feed back into the arm's dynamics.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::math::{sin_cos, tanh};

/// Physical parameters of the arm. Defaults are ARCHITECTURE.md's ("The model"; the chapter gives none).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmParams {
    /// l1 (base column), l2, l3.
    pub link_lengths_m: [f64; 3],
    /// Link masses m1, m2, m3.
    pub link_masses_kg: [f64; 3],
    /// Radius of the solid cylinder that link 1 is; it sets link 1's own yaw inertia.
    pub link1_radius_m: f64,
    /// Viscous friction per joint.
    pub viscous_friction_nms_per_rad: [f64; 3],
    /// Coulomb friction magnitude; smoothed as c·tanh(θ̇/ω_s) so that the fixed-step
    /// integrator never sees a discontinuity.
    pub coulomb_friction_nm: [f64; 3],
    /// ω_s of the Coulomb term c·tanh(θ̇/ω_s): the smoothing that keeps RK4 away from a discontinuity.
    pub coulomb_smoothing_rad_per_s: f64,
    /// Gravity acts along −z with this magnitude.
    pub gravity_mps2: f64,
    /// A point mass at the tool (the end of link 3), in the plant only: the controllers keep
    /// the nominal J of eq. (25)–(27) and hold the arm against the nominal gravity, so a
    /// payload is model mismatch the precompensator has to absorb (chapter §4). It adds
    /// m_p l2², 2 m_p l2 l3, m_p l3² to K2, K23, K3 and g m_p l2, g m_p l3 to the gravity
    /// amplitudes: a point at distance l3 along link 3.
    #[serde(skip_serializing_if = "is_zero")]
    pub payload_kg: f64,
    /// The plant's viscous friction is this factor times `viscous_friction_nms_per_rad`, which
    /// is what the controllers are told the arm has.
    #[serde(skip_serializing_if = "is_one")]
    pub plant_viscous_friction_factor: f64,
    /// The plant's Coulomb friction, when it differs from `coulomb_friction_nm` (what the
    /// controllers are told).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plant_coulomb_friction_nm: Option<[f64; 3]>,
}

// Fields left at their defaults are not written, so that a recording's embedded scenario (and
// so every golden file) is byte for byte what it was before the fields existed.
fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn is_one(v: &f64) -> bool {
    *v == 1.0
}

impl ArmParams {
    /// The arm the controllers are designed for: no payload, the friction they are told.
    pub fn nominal(&self) -> ArmParams {
        ArmParams {
            payload_kg: 0.0,
            plant_viscous_friction_factor: 1.0,
            plant_coulomb_friction_nm: None,
            ..self.clone()
        }
    }
}

impl Default for ArmParams {
    fn default() -> Self {
        ArmParams {
            link_lengths_m: [0.30, 0.40, 0.30],
            link_masses_kg: [3.0, 2.0, 1.0],
            link1_radius_m: 0.06,
            viscous_friction_nms_per_rad: [0.10, 0.10, 0.05],
            coulomb_friction_nm: [0.0; 3],
            coulomb_smoothing_rad_per_s: 0.01,
            gravity_mps2: 9.81,
            payload_kg: 0.0,
            plant_viscous_friction_factor: 1.0,
            plant_coulomb_friction_nm: None,
        }
    }
}

/// Position and velocity of the three joints.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ArmState {
    /// Joint angles θ1, θ2, θ3.
    pub q_rad: Vector3<f64>,
    /// Joint rates θ̇.
    pub qd_rad_per_s: Vector3<f64>,
}

/// The arm's equations of motion with every constant folded once, so that the 1 kHz loop
/// evaluates only trigonometry and a handful of products.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmDynamics {
    /// The parameters the closed forms were built from.
    pub params: ArmParams,
    i1: f64,
    k2: f64,
    k23: f64,
    k3: f64,
    /// g (m2 l2/2 + m3 l2 + m_p l2) and g (m3 l3/2 + m_p l3): the gravity torque amplitudes.
    g2: f64,
    g3: f64,
    /// The friction the plant has: viscous per joint, Coulomb per joint.
    viscous_nms_per_rad: [f64; 3],
    coulomb_nm: [f64; 3],
}

/// Sines and cosines of one configuration, shared by M, ∂M, G.
#[derive(Debug, Clone, Copy)]
struct Trig {
    s2: f64,
    c2: f64,
    s3: f64,
    c3: f64,
    s23: f64,
    c23: f64,
}

impl Trig {
    #[inline]
    fn of(q: &Vector3<f64>) -> Self {
        let (s2, c2) = sin_cos(q[1]);
        let (s3, c3) = sin_cos(q[2]);
        let (s23, c23) = sin_cos(q[1] + q[2]);
        Trig {
            s2,
            c2,
            s3,
            c3,
            s23,
            c23,
        }
    }
}

impl ArmDynamics {
    /// Precomputes the constant coefficients of M, B and G for `params`.
    pub fn new(params: ArmParams) -> Self {
        let [_, l2, l3] = params.link_lengths_m;
        let [m1, m2, m3] = params.link_masses_kg;
        let mp = params.payload_kg;
        let g = params.gravity_mps2;
        let factor = params.plant_viscous_friction_factor;
        ArmDynamics {
            i1: 0.5 * m1 * params.link1_radius_m * params.link1_radius_m,
            k2: m2 * l2 * l2 / 3.0 + m3 * l2 * l2 + mp * l2 * l2,
            k23: m3 * l2 * l3 + 2.0 * mp * l2 * l3,
            k3: m3 * l3 * l3 / 3.0 + mp * l3 * l3,
            g2: g * (0.5 * m2 * l2 + m3 * l2 + mp * l2),
            g3: g * (0.5 * m3 * l3 + mp * l3),
            viscous_nms_per_rad: params.viscous_friction_nms_per_rad.map(|v| v * factor),
            coulomb_nm: params
                .plant_coulomb_friction_nm
                .unwrap_or(params.coulomb_friction_nm),
            params,
        }
    }

    /// J_i of eq. (25): the configuration-independent (Fourier mean) part of M_ii, the inertia
    /// the pole-placement gains are designed for (build from [`ArmParams::nominal`] for that).
    pub fn constant_inertia_kgm2(&self) -> [f64; 3] {
        [
            self.i1 + 0.5 * self.k2 + 0.5 * self.k3,
            self.k2 + self.k3,
            self.k3,
        ]
    }

    #[inline]
    fn mass_matrix_trig(&self, t: &Trig) -> Matrix3<f64> {
        let m11 = self.i1 + self.k2 * t.c2 * t.c2 + self.k23 * t.c2 * t.c23 + self.k3 * t.c23 * t.c23;
        let m22 = self.k2 + self.k3 + self.k23 * t.c3;
        let m23 = self.k3 + 0.5 * self.k23 * t.c3;
        let m33 = self.k3;
        Matrix3::new(m11, 0.0, 0.0, 0.0, m22, m23, 0.0, m23, m33)
    }

    /// M(θ) of eq. (3), symmetric positive definite.
    pub fn mass_matrix(&self, q_rad: &Vector3<f64>) -> Matrix3<f64> {
        self.mass_matrix_trig(&Trig::of(q_rad))
    }

    /// ∂M/∂θ2 and ∂M/∂θ3 (∂M/∂θ1 = 0).
    #[inline]
    fn mass_matrix_partials_trig(&self, t: &Trig) -> (Matrix3<f64>, Matrix3<f64>) {
        let d11_2 = -2.0 * self.k2 * t.c2 * t.s2
            - self.k23 * (t.s2 * t.c23 + t.c2 * t.s23)
            - 2.0 * self.k3 * t.c23 * t.s23;
        let d11_3 = -self.k23 * t.c2 * t.s23 - 2.0 * self.k3 * t.c23 * t.s23;
        let d22_3 = -self.k23 * t.s3;
        let d23_3 = -0.5 * self.k23 * t.s3;
        let dm_dq2 = Matrix3::new(d11_2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let dm_dq3 = Matrix3::new(d11_3, 0.0, 0.0, 0.0, d22_3, d23_3, 0.0, d23_3, 0.0);
        (dm_dq2, dm_dq3)
    }

    /// ∂M/∂θ2 and ∂M/∂θ3 (M does not depend on θ1), for the Coriolis terms.
    pub fn mass_matrix_partials(&self, q_rad: &Vector3<f64>) -> (Matrix3<f64>, Matrix3<f64>) {
        self.mass_matrix_partials_trig(&Trig::of(q_rad))
    }

    #[inline]
    fn coriolis_trig(&self, t: &Trig, qd: &Vector3<f64>) -> Vector3<f64> {
        let (dm2, dm3) = self.mass_matrix_partials_trig(t);
        let m_dot = dm2 * qd[1] + dm3 * qd[2];
        let half_quadratic = Vector3::new(0.0, 0.5 * qd.dot(&(dm2 * qd)), 0.5 * qd.dot(&(dm3 * qd)));
        m_dot * qd - half_quadratic
    }

    /// B(θ,θ̇)θ̇ of eq. (3): Coriolis and centrifugal torques.
    pub fn coriolis_nm(&self, q_rad: &Vector3<f64>, qd_rad_per_s: &Vector3<f64>) -> Vector3<f64> {
        self.coriolis_trig(&Trig::of(q_rad), qd_rad_per_s)
    }

    /// F(θ̇) of eq. (3).
    pub fn friction_nm(&self, qd_rad_per_s: &Vector3<f64>) -> Vector3<f64> {
        let smoothing = self.params.coulomb_smoothing_rad_per_s;
        Vector3::from_fn(|i, _| {
            let v = qd_rad_per_s[i];
            let coulomb = if self.coulomb_nm[i] == 0.0 {
                0.0
            } else {
                self.coulomb_nm[i] * tanh(v / smoothing)
            };
            self.viscous_nms_per_rad[i] * v + coulomb
        })
    }

    #[inline]
    fn gravity_trig(&self, t: &Trig) -> Vector3<f64> {
        let g3 = -self.g3 * t.c23;
        Vector3::new(0.0, -self.g2 * t.c2 + g3, g3)
    }

    /// G(θ) of eq. (3).
    pub fn gravity_nm(&self, q_rad: &Vector3<f64>) -> Vector3<f64> {
        self.gravity_trig(&Trig::of(q_rad))
    }

    /// τ for a given motion: eq. (3) read left to right.
    pub fn inverse_dynamics_nm(&self, state: &ArmState, qdd_rad_per_s2: &Vector3<f64>) -> Vector3<f64> {
        let t = Trig::of(&state.q_rad);
        self.mass_matrix_trig(&t) * qdd_rad_per_s2
            + self.coriolis_trig(&t, &state.qd_rad_per_s)
            + self.friction_nm(&state.qd_rad_per_s)
            + self.gravity_trig(&t)
    }

    /// θ̈ = M⁻¹(τ − Bθ̇ − F − G). M is block diagonal (yaw | pitch pair), so the solve is a
    /// division and a 2×2 Cramer's rule: exact to rounding and branch-free.
    pub fn forward_dynamics(&self, state: &ArmState, torque_nm: &Vector3<f64>) -> Vector3<f64> {
        let t = Trig::of(&state.q_rad);
        let rhs = torque_nm
            - self.coriolis_trig(&t, &state.qd_rad_per_s)
            - self.friction_nm(&state.qd_rad_per_s)
            - self.gravity_trig(&t);
        let m = self.mass_matrix_trig(&t);
        let det = m[(1, 1)] * m[(2, 2)] - m[(1, 2)] * m[(1, 2)];
        Vector3::new(
            rhs[0] / m[(0, 0)],
            (rhs[1] * m[(2, 2)] - m[(1, 2)] * rhs[2]) / det,
            (m[(1, 1)] * rhs[2] - m[(1, 2)] * rhs[1]) / det,
        )
    }

    /// ½ θ̇ᵀ M θ̇.
    pub fn kinetic_energy_j(&self, state: &ArmState) -> f64 {
        0.5 * state
            .qd_rad_per_s
            .dot(&(self.mass_matrix(&state.q_rad) * state.qd_rad_per_s))
    }

    /// Gravitational potential energy with z measured from the arm's base plane (z_B = 0).
    pub fn potential_energy_j(&self, q_rad: &Vector3<f64>) -> f64 {
        let p = &self.params;
        let [l1, l2, l3] = p.link_lengths_m;
        let [m1, m2, m3] = p.link_masses_kg;
        let t = Trig::of(q_rad);
        let z1 = 0.5 * l1;
        let z2 = l1 - 0.5 * l2 * t.s2;
        let z3 = l1 - l2 * t.s2 - 0.5 * l3 * t.s23;
        let z_tool = l1 - l2 * t.s2 - l3 * t.s23;
        p.gravity_mps2 * (m1 * z1 + m2 * z2 + m3 * z3 + p.payload_kg * z_tool)
    }

    /// One classical RK4 step of length `dt_s` with the torque held constant over the step.
    /// Fixed step, never adaptive: replay needs the same schedule every time (ARCHITECTURE.md, "The model").
    pub fn rk4_step(&self, state: &ArmState, torque_nm: &Vector3<f64>, dt_s: f64) -> ArmState {
        let f = |s: &ArmState| (s.qd_rad_per_s, self.forward_dynamics(s, torque_nm));
        let shifted = |k: &(Vector3<f64>, Vector3<f64>), h: f64| ArmState {
            q_rad: state.q_rad + k.0 * h,
            qd_rad_per_s: state.qd_rad_per_s + k.1 * h,
        };
        let k1 = f(state);
        let k2 = f(&shifted(&k1, 0.5 * dt_s));
        let k3 = f(&shifted(&k2, 0.5 * dt_s));
        let k4 = f(&shifted(&k3, dt_s));
        let w = dt_s / 6.0;
        ArmState {
            q_rad: state.q_rad + (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0) * w,
            qd_rad_per_s: state.qd_rad_per_s + (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1) * w,
        }
    }
}
