//! The platform's fuzzy steering controller, chapter §4.2, eq. (31)–(32), and the mapping from
//! its steering angle γ to wheel speeds, which the chapter leaves open.
//!
//! γ is read as "turn by γ over the next `steering_time_s`": yaw rate ω = γ / T_steer. The
//! forward speed covers the along-axis part of the distance in `reach_time_s`:
//! v = min(v_max, ρ cos θ / T_reach), and 0 when the goal is behind (|θ| ≥ 90°), where the
//! platform turns on the spot. With T_reach equal to the coordinator period, B arrives at the
//! network's next reference just as the network produces the one after, so the platform does
//! not lag its references by a whole period. The wheel speeds follow from eq. (8)–(9).

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use crate::fuzzy::Engine;
use crate::math::{atan2, cos, deg_from_rad, hypot, rad_from_deg, wrap_angle_rad};
use crate::model::{PlatformParams, WheelSpeeds};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// The mapping from the fuzzy controller's steering γ and the distance ρ to wheel speeds (ARCHITECTURE.md, "The platform controller").
pub struct PlatformControllerConfig {
    /// FCL file with inputs `rho` [m] and `theta` [deg] and output `gamma` [deg]; relative to
    /// the scenario file. Unset: the shipped `fixtures/rulebases/platform.fcl`.
    pub rules: Option<PathBuf>,
    /// T_reach: the forward speed is ρ cos θ / T_reach, so B reaches the reference in that time.
    pub reach_time_s: f64,
    /// T_steer: the yaw rate is γ / T_steer.
    pub steering_time_s: f64,
    /// v_max, the forward speed limit.
    pub max_speed_mps: f64,
}

impl Default for PlatformControllerConfig {
    fn default() -> Self {
        PlatformControllerConfig {
            rules: None,
            reach_time_s: 0.02,
            steering_time_s: 2.0,
            max_speed_mps: 1.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
/// The platform controller's input: the goal for B and the measured pose.
pub struct PlatformControlInput {
    /// Goal for B, world x.
    pub goal_x_m: f64,
    /// Goal for B, world y.
    pub goal_y_m: f64,
    /// Measured control point B and heading φ.
    pub b_x_m: f64,
    /// Measured B, world y.
    pub b_y_m: f64,
    /// Measured heading φ.
    pub heading_rad: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
/// The platform controller's output: the fuzzy inputs, γ, and the wheel commands.
pub struct PlatformControlOutput {
    /// ρ of eq. (31): the distance from B to the goal.
    pub rho_m: f64,
    /// θ of eq. (32): angle from the platform's axis to the line B → goal, positive left.
    pub bearing_deg: f64,
    /// γ of eq. (32), in [−90°, 90°].
    pub steering_deg: f64,
    /// Forward speed commanded.
    pub speed_mps: f64,
    /// Yaw rate commanded.
    pub yaw_rate_rad_per_s: f64,
    /// The wheel speeds that realise them, eq. (8)–(9) inverted and limited.
    pub wheels: WheelSpeeds,
}

/// Stateless: every step is a function of its input alone.
#[derive(Debug, Clone)]
pub struct PlatformController {
    engine: Engine,
    config: PlatformControllerConfig,
    params: PlatformParams,
}

impl PlatformController {
    /// `engine` must have inputs (rho, theta) and one output (gamma), as the loader checks.
    pub fn new(engine: Engine, config: PlatformControllerConfig, params: PlatformParams) -> Self {
        PlatformController {
            engine,
            config,
            params,
        }
    }

    /// Each rule's firing strength for the (ρ, θ) of this output, in file order.
    pub fn firing(&self, output: &PlatformControlOutput, firing: &mut [f64]) {
        let mut gamma = [0.0];
        self.engine
            .eval_with_firing(&[output.rho_m, output.bearing_deg], &mut gamma, firing);
    }

    /// How many rules its rule base has.
    pub fn rule_count(&self) -> usize {
        self.engine.rule_count()
    }

    /// (ρ, θ) → γ by the fuzzy rules, then γ and ρ → wheel speeds.
    pub fn step(&self, input: &PlatformControlInput) -> PlatformControlOutput {
        let dx = input.goal_x_m - input.b_x_m;
        let dy = input.goal_y_m - input.b_y_m;
        let rho_m = hypot(dx, dy);
        let bearing_rad = if rho_m > 0.0 {
            wrap_angle_rad(atan2(dy, dx) - input.heading_rad)
        } else {
            0.0
        };
        let bearing_deg = deg_from_rad(bearing_rad);
        let mut gamma = [0.0];
        self.engine.eval(&[rho_m, bearing_deg], &mut gamma);
        let steering_deg = if gamma[0].is_finite() {
            gamma[0].clamp(-90.0, 90.0)
        } else {
            0.0
        };
        let along_m = rho_m * cos(bearing_rad);
        let speed_mps = (along_m / self.config.reach_time_s).clamp(0.0, self.config.max_speed_mps);
        let yaw_rate_rad_per_s = rad_from_deg(steering_deg) / self.config.steering_time_s;
        PlatformControlOutput {
            rho_m,
            bearing_deg,
            steering_deg,
            speed_mps,
            yaw_rate_rad_per_s,
            wheels: self.params.wheel_speeds_for(speed_mps, yaw_rate_rad_per_s),
        }
    }
}
