//! The "neural-like network" coordinator of chapter §5–6, eq. (34)–(56), as reconstructed in
//! ARCHITECTURE.md ("The neural-like network").
//!
//! The network is the forward kinematics, eq. (1), written as a graph whose inputs are scaled
//! by weights W = (w11, w22, w33, b1, b2):
//!
//! ```text
//! layer 1: x11 = cos(w11 θ), x13 = w22 θ2, x12 = cos x13, x14 = x13 + w33 θ3
//! layer 2: x21 = sin(w11 θ), x22 = l2 x12 + l3 cos x14, x23 = l2 sin x13, x24 = l3 sin x14
//! layer 3: x31 = b1 x_B + x11 x22, x32 = b2 y_B + x21 x22, x33 = l1 − x23 − x24
//! ```
//!
//! Two departures from the printed text, both because the derivative of the graph wins over a
//! printed equation (ARCHITECTURE.md, "The neural-like network"): x21 is sin(w11 θ), not √(1 − x11²) = |sin|, so that negative
//! headings work; and x13 is w22 θ2 itself rather than arccos(cos(w22 θ2)) = |w22 θ2|, which has
//! the same value for θ2 ≥ 0 but the wrong sign for a raised arm and an infinite derivative at
//! θ2 = 0 (eq. (43)'s 1/√(1 − x12²)). Each control step the weights start at 1, are trained to
//! bring the outputs onto the target, and the references are W ∘ q, eq. (56).

use serde::{Deserialize, Serialize};

use nalgebra::{Matrix3, SMatrix, Vector3};

use crate::math::sin_cos;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
/// Which of the chapter's update rules trains the network (ARCHITECTURE.md, "The neural-like network").
pub enum NetworkUpdate {
    /// Back-propagation with steepest descent, eq. (46)–(52).
    SteepestDescent,
    /// Levenberg–Marquardt, eq. (53): Δw = −[JᵀJ + μI]⁻¹Jᵀe with the full 3×5 Jacobian,
    /// solved as Jᵀ(JJᵀ + μI)⁻¹e (the same vector, a 3×3 solve instead of 5×5).
    LevenbergMarquardt,
    /// The chapter's diagonal form, eq. (54)–(55): JᵀJ replaced by its diagonal, so that each
    /// weight is corrected as if it alone had to remove the error.
    DiagonalLevenbergMarquardt,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// The network's training parameters.
pub struct NetworkConfig {
    /// The update rule.
    pub update: NetworkUpdate,
    /// μ of §7: the step scale, 0.05 at the start of a run.
    pub learning_rate: f64,
    /// ×μ_inc after an iteration that lowered E_p, ×μ_dec after one that did not (§7).
    pub rate_increase: f64,
    /// ×μ_dec after an iteration that did not lower E_p (the step is undone).
    pub rate_decrease: f64,
    /// Lower bound of the learning rate.
    pub rate_min: f64,
    /// Upper bound of the learning rate (1.0: at most a full Gauss–Newton step).
    pub rate_max: f64,
    /// Iteration budget per control step.
    pub max_iterations: u32,
    /// Training stops once the end-effector distance to the target is below this.
    pub tolerance_m: f64,
    /// The μ added to the diagonal of JᵀJ in eq. (53); keeps the step finite where a
    /// weight has (almost) no effect, e.g. θ3 ≈ 0.
    pub lm_damping: f64,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        NetworkConfig {
            update: NetworkUpdate::LevenbergMarquardt,
            learning_rate: 0.05,
            rate_increase: 1.05,
            rate_decrease: 0.95,
            rate_min: 1e-9,
            rate_max: 1.0,
            max_iterations: 100,
            tolerance_m: 1e-7,
            lm_damping: 1e-9,
        }
    }
}

/// The network's input vector q of §5: [θ, θ2, θ3, x_B, y_B] with θ = θ1 + φ.
pub type NetworkQ = [f64; 5];
/// W = [w11, w22, w33, b1, b2].
pub type NetworkWeights = [f64; 5];

/// Every node of the graph, kept so that back-propagation can reuse them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NetworkNodes {
    /// cos(w11 θ).
    pub x11: f64,
    /// cos(w22 θ2).
    pub x12: f64,
    /// w22 θ2.
    pub x13: f64,
    /// x13 + w33 θ3.
    pub x14: f64,
    /// sin(w11 θ).
    pub x21: f64,
    /// l2 x12 + l3 cos x14: the arm's horizontal reach.
    pub x22: f64,
    /// l2 sin x13.
    pub x23: f64,
    /// l3 sin x14.
    pub x24: f64,
    /// End-effector x: b1 x_B + x11 x22.
    pub x31: f64,
    /// End-effector y: b2 y_B + x21 x22.
    pub x32: f64,
    /// End-effector z: l1 − x23 − x24.
    pub x33: f64,
    /// sin x13 and sin x14, cos x14: by-products of layer 2 that the derivatives need.
    s13: f64,
    c13: f64,
    s14: f64,
    c14: f64,
}

impl NetworkNodes {
    /// The network's outputs [x31, x32, x33]: the end-effector position.
    pub fn outputs(&self) -> [f64; 3] {
        [self.x31, self.x32, self.x33]
    }
}

/// Forward pass of the graph.
pub fn forward(link_lengths_m: &[f64; 3], q: &NetworkQ, w: &NetworkWeights) -> NetworkNodes {
    let [l1, l2, l3] = *link_lengths_m;
    let (x21, x11) = sin_cos(w[0] * q[0]);
    let x13 = w[1] * q[1];
    let (s13, c13) = sin_cos(x13);
    let x12 = c13;
    let x14 = x13 + w[2] * q[2];
    let (s14, c14) = sin_cos(x14);
    let x22 = l2 * x12 + l3 * c14;
    let x23 = l2 * s13;
    let x24 = l3 * s14;
    NetworkNodes {
        x11,
        x12,
        x13,
        x14,
        x21,
        x22,
        x23,
        x24,
        x31: w[3] * q[3] + x11 * x22,
        x32: w[4] * q[4] + x21 * x22,
        x33: l1 - x23 - x24,
        s13,
        c13,
        s14,
        c14,
    }
}

/// E_p of eq. (35).
pub fn error_sq_m2(nodes: &NetworkNodes, target_m: &[f64; 3]) -> f64 {
    let o = nodes.outputs();
    (0..3).map(|i| (o[i] - target_m[i]) * (o[i] - target_m[i])).sum()
}

/// ∂E_p/∂W by back-propagation of the error signals ε, eq. (37)–(47), with ε = ∂E_p/∂x
/// (the chapter's ε31 = 2(x_d − x31) has the opposite sign; its eq. (48)–(52) then mix signs).
pub fn gradient(
    link_lengths_m: &[f64; 3],
    q: &NetworkQ,
    nodes: &NetworkNodes,
    target_m: &[f64; 3],
) -> NetworkWeights {
    let [_, l2, l3] = *link_lengths_m;
    // Output layer, eq. (37).
    let e31 = 2.0 * (nodes.x31 - target_m[0]);
    let e32 = 2.0 * (nodes.x32 - target_m[1]);
    let e33 = 2.0 * (nodes.x33 - target_m[2]);
    // Layer 2, eq. (40).
    let e21 = e32 * nodes.x22;
    let e22 = e31 * nodes.x11 + e32 * nodes.x21;
    let e23 = -e33;
    let e24 = -e33;
    // Layer 1, eq. (42)–(45), in terms of the pre-activations w11 θ, x13 and x14.
    // ∂E/∂(w11 θ): x11 = cos, x21 = sin.
    let e_theta = -e31 * nodes.x22 * nodes.x21 + e21 * nodes.x11;
    // x14 feeds x22 (through l3 cos x14) and x24 (l3 sin x14): eq. (45).
    let e14 = l3 * (e24 * nodes.c14 - e22 * nodes.s14);
    // x13 feeds x12 → x22, x23, and x14: eq. (43)–(44) without the arccos detour.
    let e13 = -e22 * l2 * nodes.s13 + e23 * l2 * nodes.c13 + e14;
    [e_theta * q[0], e13 * q[1], e14 * q[2], e31 * q[3], e32 * q[4]]
}

/// ∂(x31, x32, x33)/∂W: rows are outputs, columns weights.
pub fn jacobian(link_lengths_m: &[f64; 3], q: &NetworkQ, nodes: &NetworkNodes) -> [[f64; 5]; 3] {
    let [_, l2, l3] = *link_lengths_m;
    let dreach_d13 = -l2 * nodes.s13 - l3 * nodes.s14;
    let dreach_d14 = -l3 * nodes.s14;
    let dz_d13 = -l2 * nodes.c13 - l3 * nodes.c14;
    let dz_d14 = -l3 * nodes.c14;
    let (c, s, r) = (nodes.x11, nodes.x21, nodes.x22);
    [
        [
            -s * r * q[0],
            c * dreach_d13 * q[1],
            c * dreach_d14 * q[2],
            q[3],
            0.0,
        ],
        [
            c * r * q[0],
            s * dreach_d13 * q[1],
            s * dreach_d14 * q[2],
            0.0,
            q[4],
        ],
        [0.0, dz_d13 * q[1], dz_d14 * q[2], 0.0, 0.0],
    ]
}

/// The adaptive learning rate: the network's only state carried from step to step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NetworkState {
    /// The learning rate μ, carried from step to step.
    pub learning_rate: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
/// The network's input at one coordinator step.
pub struct NetworkInput {
    /// Measured q = [θ1 + φ, θ2, θ3, x_B, y_B].
    pub q: NetworkQ,
    /// Measured heading φ, for θ1 = θ − φ in eq. (56).
    pub heading_rad: f64,
    /// Desired end-effector position at the next coordinator step.
    pub target_m: [f64; 3],
}

/// The references of eq. (56) for the low-level controllers.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CoordinatedReference {
    /// θ1 = θ − φ with φ as measured at this step, eq. (56).
    pub arm_q_rad: [f64; 3],
    /// θ = w11·θ itself: the arm's heading in the world. The joint loop re-derives θ1 from it
    /// with the heading of the moment, so that the platform turning between coordinator
    /// steps does not swing the tool.
    pub arm_heading_world_rad: f64,
    /// B's reference, world x: b1 x_B.
    pub b_x_m: f64,
    /// B's reference, world y: b2 y_B.
    pub b_y_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
/// The network's output at one coordinator step.
pub struct NetworkOutput {
    /// The trained weights W.
    pub weights: NetworkWeights,
    /// The references for the low-level controllers, eq. (56).
    pub reference: CoordinatedReference,
    /// √E_p before and after training: the end-effector miss of q and of W ∘ q.
    pub initial_error_m: f64,
    /// √E_p after training.
    pub final_error_m: f64,
    /// Training iterations used.
    pub iterations: u32,
    /// Iterations whose step was kept (E_p went down).
    pub accepted: u32,
}

#[derive(Debug, Clone)]
/// The neural-like network coordinator with its adaptive learning rate.
pub struct Network {
    /// Its training parameters.
    pub config: NetworkConfig,
    link_lengths_m: [f64; 3],
    /// The learning rate carried between steps.
    pub state: NetworkState,
}

impl Network {
    /// A network for an arm with these link lengths; the learning rate starts at the config's.
    pub fn new(config: NetworkConfig, link_lengths_m: [f64; 3]) -> Self {
        Network {
            state: NetworkState {
                learning_rate: config.learning_rate,
            },
            config,
            link_lengths_m,
        }
    }

    /// One training step: candidate updates that lower E_p are kept and raise the rate,
    /// others are undone and lower it. Stops at the tolerance or the iteration budget.
    pub fn step(&mut self, input: &NetworkInput) -> NetworkOutput {
        let cfg = &self.config;
        let l = &self.link_lengths_m;
        let q = &input.q;
        let target = &input.target_m;
        let tolerance_sq = cfg.tolerance_m * cfg.tolerance_m;
        let mut w: NetworkWeights = [1.0; 5];
        let mut nodes = forward(l, q, &w);
        let mut e_sq = error_sq_m2(&nodes, target);
        let initial_error_m = e_sq.sqrt();
        let mut rate = self.state.learning_rate;
        let mut iterations = 0;
        let mut accepted = 0;
        while iterations < cfg.max_iterations && e_sq > tolerance_sq {
            iterations += 1;
            let step = match cfg.update {
                NetworkUpdate::SteepestDescent => {
                    let g = gradient(l, q, &nodes, target);
                    g.map(|gi| -rate * gi)
                }
                NetworkUpdate::LevenbergMarquardt => {
                    let j = jacobian(l, q, &nodes);
                    let o = nodes.outputs();
                    let e = Vector3::new(o[0] - target[0], o[1] - target[1], o[2] - target[2]);
                    let jm = SMatrix::<f64, 3, 5>::from_fn(|r, c| j[r][c]);
                    let jjt = jm * jm.transpose() + Matrix3::identity() * cfg.lm_damping;
                    match jjt.cholesky() {
                        Some(ch) => {
                            let dw = jm.transpose() * ch.solve(&e);
                            std::array::from_fn(|i| -rate * dw[i])
                        }
                        // Singular without damping: no step this iteration.
                        None => [0.0; 5],
                    }
                }
                NetworkUpdate::DiagonalLevenbergMarquardt => {
                    // Δw_i = −(Jᵀe)_i / ((JᵀJ)_ii + μ), eq. (53) with JᵀJ by its diagonal.
                    let j = jacobian(l, q, &nodes);
                    let o = nodes.outputs();
                    let e = [o[0] - target[0], o[1] - target[1], o[2] - target[2]];
                    std::array::from_fn(|i| {
                        let jte = j[0][i] * e[0] + j[1][i] * e[1] + j[2][i] * e[2];
                        let jtj = j[0][i] * j[0][i] + j[1][i] * j[1][i] + j[2][i] * j[2][i];
                        -rate * jte / (jtj + cfg.lm_damping)
                    })
                }
            };
            let candidate: NetworkWeights = std::array::from_fn(|i| w[i] + step[i]);
            let candidate_nodes = forward(l, q, &candidate);
            let candidate_e_sq = error_sq_m2(&candidate_nodes, target);
            if candidate_e_sq < e_sq {
                w = candidate;
                nodes = candidate_nodes;
                e_sq = candidate_e_sq;
                accepted += 1;
                rate = (rate * cfg.rate_increase).min(cfg.rate_max);
            } else {
                rate = (rate * cfg.rate_decrease).max(cfg.rate_min);
            }
        }
        self.state.learning_rate = rate;
        let theta_ref = w[0] * q[0];
        NetworkOutput {
            weights: w,
            reference: CoordinatedReference {
                arm_q_rad: [theta_ref - input.heading_rad, w[1] * q[1], w[2] * q[2]],
                arm_heading_world_rad: theta_ref,
                b_x_m: w[3] * q[3],
                b_y_m: w[4] * q[4],
            },
            initial_error_m,
            final_error_m: e_sq.sqrt(),
            iterations,
            accepted,
        }
    }
}
