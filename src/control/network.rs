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
//!
//! Three tool outputs leave two of the five weights free, and the chapter lets the update rule's
//! minimum step pick them. That makes the platform chase every millimetre the arm lags (and the
//! platform's turning, which swings the arm, feeds the lag back), and lets the arm's posture
//! drift over a long task. With a posture preference ([`NetworkPosture`]) the training error
//! gets two more rows, the arm's reach x22 and its heading w11 θ, each aimed a fraction of the
//! way from the previous references towards a preferred posture; five rows fix all five
//! weights, so the platform does the travelling and the arm keeps its reach and turns back,
//! slowly, to its preferred yaw (ARCHITECTURE.md, "The neural-like network").

use crate::math::Bounded;
use serde::{Deserialize, Serialize};

use nalgebra::{SMatrix, SVector};

use crate::math::{on_turn_of_rad, sin_cos};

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

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
/// How a weight acts on its input (ARCHITECTURE.md, "The network's form").
pub enum NetworkForm {
    /// The weight moves its input by `(w − 1)` units (1 rad, or 1/√2 m for B) from the
    /// measured value: u = q + s (w − 1). Translating the task and the start along the floor, or turning both
    /// about the vertical, moves every training step with them, so the tracking is the same.
    Invariant,
    /// The chapter's eq. (48)–(52): the weight multiplies its input, u = w q. A coordinate that
    /// is 0 cannot be moved (B on a world axis, θ = 0), and a weight's reach grows with the
    /// distance from the world's origin.
    Chapter,
}

impl NetworkForm {
    /// The unit s_i a weight's (w_i − 1) is measured in: 1 rad for the angles, 1/√2 m for B.
    /// The training error is E_p = Σ e², so a weight's curvature is 2 s_i² |∂x/∂u_i|²: for
    /// B's weights 2 s² = 1, and steepest descent at its largest rate (`rate_max` = 1) is then
    /// exactly the Newton step for B. With 1 m it would be the neutral step, e → −e, which
    /// neither lowers nor raises E_p: the rate would sit there with B's error flipping sign
    /// each iteration, and the moved coordinates' rounding would decide every accept
    /// (ARCHITECTURE.md, "The network's form").
    const INVARIANT_UNIT: NetworkQ = [
        1.0,
        1.0,
        1.0,
        std::f64::consts::FRAC_1_SQRT_2,
        std::f64::consts::FRAC_1_SQRT_2,
    ];

    /// The network's inputs as the weights place them: u = W ∘ q (chapter) or q + s (W − 1).
    pub fn apply(self, q: &NetworkQ, w: &NetworkWeights) -> NetworkQ {
        match self {
            NetworkForm::Chapter => std::array::from_fn(|i| w[i] * q[i]),
            NetworkForm::Invariant => std::array::from_fn(|i| q[i] + Self::INVARIANT_UNIT[i] * (w[i] - 1.0)),
        }
    }

    /// ∂u_i/∂w_i: q_i in the chapter's form, the unit s_i in the invariant one.
    pub(crate) fn sensitivity(self, q: &NetworkQ) -> NetworkQ {
        match self {
            NetworkForm::Chapter => *q,
            NetworkForm::Invariant => Self::INVARIANT_UNIT,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// The network's training parameters.
pub struct NetworkConfig {
    /// How a weight acts on its input.
    pub form: NetworkForm,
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
    /// τ of the posture preference: each coordinator period T the reach and yaw targets move
    /// T/τ of the way from the previous references to the preferred posture. 0 turns the
    /// preference off (the chapter's three-output training).
    pub posture_time_s: f64,
    /// The preferred reach, x22; unset: the start posture's (`initial.reach_m`).
    pub preferred_reach_m: Option<f64>,
    /// The preferred yaw θ1 of the arm on the platform; unset: the start's (`initial.arm_yaw_rad`).
    pub preferred_arm_yaw_rad: Option<f64>,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        NetworkConfig {
            form: NetworkForm::Invariant,
            update: NetworkUpdate::LevenbergMarquardt,
            learning_rate: 0.05,
            rate_increase: 1.05,
            rate_decrease: 0.95,
            rate_min: 1e-9,
            rate_max: 1.0,
            max_iterations: 100,
            tolerance_m: 1e-7,
            lm_damping: 1e-9,
            posture_time_s: 1.0,
            preferred_reach_m: None,
            preferred_arm_yaw_rad: None,
        }
    }
}

/// The network's input vector q of §5: [θ, θ2, θ3, x_B, y_B] with θ = θ1 + φ.
pub type NetworkQ = [f64; 5];
/// W = [w11, w22, w33, b1, b2].
pub(crate) type NetworkWeights = [f64; 5];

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
    /// The inputs as the weights placed them, u = W ∘ q or q + s (W − 1): the references.
    placed: NetworkQ,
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

    /// The inputs as the weights placed them: [θ, θ2, θ3, x_B, y_B] of the references, eq. (56).
    pub fn placed_inputs(&self) -> NetworkQ {
        self.placed
    }
}

/// Forward pass of the graph, the weights acting on q as `form` says.
pub fn forward(
    form: NetworkForm,
    link_lengths_m: &[f64; 3],
    q: &NetworkQ,
    w: &NetworkWeights,
) -> NetworkNodes {
    let [l1, l2, l3] = *link_lengths_m;
    let u = form.apply(q, w);
    let (x21, x11) = sin_cos(u[0]);
    let x13 = u[1];
    let (s13, c13) = sin_cos(x13);
    let x12 = c13;
    let x14 = x13 + u[2];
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
        x31: u[3] + x11 * x22,
        x32: u[4] + x21 * x22,
        x33: l1 - x23 - x24,
        placed: u,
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
    form: NetworkForm,
    link_lengths_m: &[f64; 3],
    q: &NetworkQ,
    nodes: &NetworkNodes,
    target_m: &[f64; 3],
) -> NetworkWeights {
    let [_, l2, l3] = *link_lengths_m;
    let du = form.sensitivity(q);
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
    [
        e_theta * du[0],
        e13 * du[1],
        e14 * du[2],
        e31 * du[3],
        e32 * du[4],
    ]
}

/// ∂(x31, x32, x33)/∂W: rows are outputs, columns weights.
pub fn jacobian(
    form: NetworkForm,
    link_lengths_m: &[f64; 3],
    q: &NetworkQ,
    nodes: &NetworkNodes,
) -> [[f64; 5]; 3] {
    let [_, l2, l3] = *link_lengths_m;
    let q = &form.sensitivity(q);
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

/// Δw = Jᵀ(JJᵀ + μI)⁻¹e over the first `R` rows: eq. (53)'s [JᵀJ + μI]⁻¹Jᵀe, the same
/// vector by an R×R solve instead of 5×5. No step where the damped matrix is still singular.
fn lm_step<const R: usize>(j: &[[f64; 5]; 5], e: &[f64; 5], damping: f64) -> [f64; 5] {
    let jm = SMatrix::<f64, R, 5>::from_fn(|r, c| j[r][c]);
    let ev = SVector::<f64, R>::from_fn(|r, _| e[r]);
    let jjt = jm * jm.transpose() + SMatrix::<f64, R, R>::identity() * damping;
    match jjt.cholesky() {
        Some(ch) => {
            let dw = jm.transpose() * ch.solve(&ev);
            std::array::from_fn(|i| dw[i])
        }
        None => [0.0; 5],
    }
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
    /// The posture the previous references asked for, [reach x22, heading w11 θ] (the start's
    /// at the first step): where the posture rows' targets start from. Unused without a
    /// posture preference.
    pub previous_posture: [f64; 2],
}

/// The posture preference resolved for one run: what the two extra rows aim at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkPosture {
    /// The preferred reach x22.
    pub reach_m: f64,
    /// The preferred yaw θ1 on the platform.
    pub arm_yaw_rad: f64,
    /// T/τ, at most 1: the fraction of the way to the preferred posture per step.
    pub step_fraction: f64,
}

impl NetworkPosture {
    /// The preference of `config` for a run that starts at `start_reach_m` and `start_arm_yaw_rad`
    /// with coordinator period `period_s`; `None` when `posture_time_s` is 0.
    pub fn resolve(
        config: &NetworkConfig,
        start_reach_m: f64,
        start_arm_yaw_rad: f64,
        period_s: f64,
    ) -> Option<Self> {
        (config.posture_time_s > 0.0).then(|| NetworkPosture {
            reach_m: config.preferred_reach_m.unwrap_or(start_reach_m),
            arm_yaw_rad: config.preferred_arm_yaw_rad.unwrap_or(start_arm_yaw_rad),
            step_fraction: (period_s / config.posture_time_s).at_most(1.0),
        })
    }

    /// This step's targets [reach, heading in the world] from the previous references'
    /// posture, the heading on the turn of `theta_rad` (the network's θ input) so that
    /// w11 ≈ 1 reaches it.
    fn targets(&self, previous: [f64; 2], heading_rad: f64, theta_rad: f64) -> [f64; 2] {
        let [reach_m, yaw_world_rad] = previous;
        let preferred_world_rad = on_turn_of_rad(self.arm_yaw_rad + heading_rad, yaw_world_rad);
        let yaw_target_rad = yaw_world_rad + self.step_fraction * (preferred_world_rad - yaw_world_rad);
        [
            reach_m + self.step_fraction * (self.reach_m - reach_m),
            on_turn_of_rad(yaw_target_rad, theta_rad),
        ]
    }
}

/// The training residual: the tool's miss (metres) and, with a posture preference, the reach's
/// miss and the heading's times the preferred reach (metres of arc at the tool).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Objective {
    form: NetworkForm,
    target_m: [f64; 3],
    /// [reach target, heading target, preferred reach]; `None` without a preference.
    posture: Option<[f64; 3]>,
}

impl Objective {
    const ROWS: usize = 5;

    fn residual(&self, nodes: &NetworkNodes) -> [f64; Self::ROWS] {
        let o = nodes.outputs();
        let mut e = [
            o[0] - self.target_m[0],
            o[1] - self.target_m[1],
            o[2] - self.target_m[2],
            0.0,
            0.0,
        ];
        if let Some([reach_m, heading_rad, scale_m]) = self.posture {
            e[3] = nodes.x22 - reach_m;
            e[4] = scale_m * (nodes.placed[0] - heading_rad);
        }
        e
    }

    /// E_p over every row: the training's measure of a step.
    fn error_sq(residual: &[f64; Self::ROWS]) -> f64 {
        residual.iter().map(|e| e * e).sum()
    }

    /// ∂(residual)/∂W, rows as [`Objective::residual`].
    fn jacobian(&self, l: &[f64; 3], q: &NetworkQ, nodes: &NetworkNodes) -> [[f64; 5]; Self::ROWS] {
        let j = jacobian(self.form, l, q, nodes);
        let mut rows = [j[0], j[1], j[2], [0.0; 5], [0.0; 5]];
        if let Some([_, _, scale_m]) = self.posture {
            let [_, l2, l3] = *l;
            let q = &self.form.sensitivity(q);
            rows[3] = [
                0.0,
                (-l2 * nodes.s13 - l3 * nodes.s14) * q[1],
                -l3 * nodes.s14 * q[2],
                0.0,
                0.0,
            ];
            rows[4] = [scale_m * q[0], 0.0, 0.0, 0.0, 0.0];
        }
        rows
    }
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
    /// The posture preference, resolved for the run.
    pub posture: Option<NetworkPosture>,
    link_lengths_m: [f64; 3],
    /// The learning rate carried between steps.
    pub state: NetworkState,
}

impl Network {
    /// A network for an arm with these link lengths, without a posture preference (the
    /// chapter's); the learning rate starts at the config's.
    pub fn new(config: NetworkConfig, link_lengths_m: [f64; 3]) -> Self {
        Network {
            state: NetworkState {
                learning_rate: config.learning_rate,
            },
            config,
            posture: None,
            link_lengths_m,
        }
    }

    /// The same network training towards a posture as well.
    pub fn with_posture(mut self, posture: Option<NetworkPosture>) -> Self {
        self.posture = posture;
        self
    }

    /// One training step: candidate updates that lower E_p are kept and raise the rate,
    /// others are undone and lower it. Stops at the tolerance or the iteration budget.
    pub fn step(&mut self, input: &NetworkInput) -> NetworkOutput {
        let cfg = &self.config;
        let l = &self.link_lengths_m;
        let q = &input.q;
        let target = &input.target_m;
        let tolerance_sq = cfg.tolerance_m * cfg.tolerance_m;
        let form = cfg.form;
        let objective = Objective {
            form,
            target_m: *target,
            posture: self.posture.map(|p| {
                let [reach_m, heading_rad] = p.targets(input.previous_posture, input.heading_rad, q[0]);
                [reach_m, heading_rad, p.reach_m]
            }),
        };
        let mut w: NetworkWeights = [1.0; 5];
        let mut nodes = forward(form, l, q, &w);
        // The residual of the weights kept, reused by the next iteration's step.
        let mut e = objective.residual(&nodes);
        let mut e_sq = Objective::error_sq(&e);
        let initial_error_m = error_sq_m2(&nodes, target).sqrt();
        let mut rate = self.state.learning_rate;
        let mut iterations = 0;
        let mut accepted = 0;
        while iterations < cfg.max_iterations && e_sq > tolerance_sq {
            iterations += 1;
            let step = match cfg.update {
                NetworkUpdate::SteepestDescent => {
                    let mut g = gradient(form, l, q, &nodes, target);
                    if objective.posture.is_some() {
                        // The posture rows' part of ∂E/∂W: 2 Σ e_r ∂e_r/∂W.
                        let j = objective.jacobian(l, q, &nodes);
                        for (i, gi) in g.iter_mut().enumerate() {
                            *gi += 2.0 * (e[3] * j[3][i] + e[4] * j[4][i]);
                        }
                    }
                    g.map(|gi| -rate * gi)
                }
                NetworkUpdate::LevenbergMarquardt => {
                    let j = objective.jacobian(l, q, &nodes);
                    let dw = match objective.posture {
                        None => lm_step::<3>(&j, &e, cfg.lm_damping),
                        Some(_) => lm_step::<5>(&j, &e, cfg.lm_damping),
                    };
                    dw.map(|d| -rate * d)
                }
                NetworkUpdate::DiagonalLevenbergMarquardt => {
                    // Δw_i = −(Jᵀe)_i / ((JᵀJ)_ii + μ), eq. (53) with JᵀJ by its diagonal.
                    let j = objective.jacobian(l, q, &nodes);
                    std::array::from_fn(|i| {
                        let jte: f64 = (0..Objective::ROWS).map(|r| j[r][i] * e[r]).sum();
                        let jtj: f64 = (0..Objective::ROWS).map(|r| j[r][i] * j[r][i]).sum();
                        -rate * jte / (jtj + cfg.lm_damping)
                    })
                }
            };
            let candidate: NetworkWeights = std::array::from_fn(|i| w[i] + step[i]);
            let candidate_nodes = forward(form, l, q, &candidate);
            let candidate_e = objective.residual(&candidate_nodes);
            let candidate_e_sq = Objective::error_sq(&candidate_e);
            if candidate_e_sq < e_sq {
                w = candidate;
                nodes = candidate_nodes;
                e = candidate_e;
                e_sq = candidate_e_sq;
                accepted += 1;
                rate = (rate * cfg.rate_increase).at_most(cfg.rate_max);
            } else {
                rate = (rate * cfg.rate_decrease).at_least(cfg.rate_min);
            }
        }
        self.state.learning_rate = rate;
        let u = nodes.placed;
        NetworkOutput {
            weights: w,
            reference: CoordinatedReference {
                arm_q_rad: [u[0] - input.heading_rad, u[1], u[2]],
                arm_heading_world_rad: u[0],
                b_x_m: u[3],
                b_y_m: u[4],
            },
            initial_error_m,
            final_error_m: error_sq_m2(&nodes, target).sqrt(),
            iterations,
            accepted,
        }
    }
}
