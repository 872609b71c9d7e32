//! The platform's fuzzy steering controller, chapter §4.2, eq. (31)–(32), and the mapping from
//! its steering angle γ to wheel speeds, which the chapter leaves open (ARCHITECTURE.md, "The
//! platform controller").
//!
//! Two mappings. The default, `steer-b`, uses B's full actuation: B lies d ahead of the axle, so
//! its velocity can point any way, v_B = v (cos φ, sin φ) + ω d (−sin φ, cos φ). γ is the
//! direction of B's velocity from the axis of the platform's *leading* end (the rear when the
//! goal is behind, |θ| > 90°: the platform reverses instead of turning round), and ρ sets its
//! speed, ρ / T_reach, so that B reaches the goal in T_reach. Over that time the platform turns by
//! ω T_reach and carries B's body-frame velocity with it; the command is aimed back by half that
//! turn and lengthened by the chord's sinc, so that B ends on the goal, not beside it.
//!
//! `turn-and-drive` is the first design: γ read as "turn by γ over `steering_time_s`", forward
//! speed ρ cos θ / T_reach and turning on the spot when the goal is behind. It only tracks when
//! the platform already faces along the task (issue 10's table), and is kept to compare with.
//! Either way the wheel speeds follow from eq. (8)–(9).

use crate::math::Bounded;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use crate::fuzzy::Engine;
use crate::math::{atan2, cos, deg_from_rad, hypot, rad_from_deg, sin, wrap_angle_rad};
use crate::model::{PlatformParams, WheelSpeeds};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// The mapping from the fuzzy controller's steering γ and the distance ρ to wheel speeds (ARCHITECTURE.md, "The platform controller").
pub struct PlatformControllerConfig {
    /// How γ and ρ become wheel speeds.
    pub mapping: PlatformMapping,
    /// FCL file with inputs `rho` [m] and `theta` [deg] and output `gamma` [deg]; relative to
    /// the scenario file. Unset: the shipped `fixtures/rulebases/platform.fcl`.
    pub rules: Option<PathBuf>,
    /// T_reach: B's speed is ρ / T_reach (`steer-b`; ρ cos θ / T_reach forward in
    /// `turn-and-drive`), so B reaches the reference in that time.
    pub reach_time_s: f64,
    /// T_steer of `turn-and-drive`: the yaw rate is γ / T_steer.
    pub steering_time_s: f64,
    /// v_max: B's speed limit (`steer-b`), the forward speed limit (`turn-and-drive`).
    pub max_speed_mps: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
/// The mapping from (γ, ρ) to wheel speeds.
pub enum PlatformMapping {
    /// γ steers B's velocity from the leading end's axis, reversing when the goal is behind.
    #[default]
    SteerB,
    /// γ / T_steer is the yaw rate, ρ cos θ / T_reach the forward speed (the first design).
    TurnAndDrive,
}

impl Default for PlatformControllerConfig {
    fn default() -> Self {
        PlatformControllerConfig {
            mapping: PlatformMapping::SteerB,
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
    /// θ of eq. (32) as the rules saw it: the angle from the platform's axis to the line
    /// B → goal, positive left; in `steer-b` from the leading end's axis, so in [−90°, 90°]
    /// (the rear's when `speed_mps` < 0).
    pub bearing_deg: f64,
    /// γ of eq. (32), in [−90°, 90°].
    pub steering_deg: f64,
    /// Forward speed of the axle centre O commanded (negative in reverse).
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
        let reverse =
            self.config.mapping == PlatformMapping::SteerB && bearing_rad.abs() > std::f64::consts::FRAC_PI_2;
        // In reverse the rules see the goal from the rear: θ + 180°, back into [−90°, 90°].
        let seen_rad = if reverse {
            wrap_angle_rad(bearing_rad + std::f64::consts::PI)
        } else {
            bearing_rad
        };
        let bearing_deg = deg_from_rad(seen_rad);
        let mut gamma = [0.0];
        self.engine.eval(&[rho_m, bearing_deg], &mut gamma);
        let steering_deg = if gamma[0].is_finite() {
            gamma[0].clamp(-90.0, 90.0)
        } else {
            0.0
        };
        let (speed_mps, yaw_rate_rad_per_s) = match self.config.mapping {
            PlatformMapping::SteerB => self.steer_b(rho_m, rad_from_deg(steering_deg), reverse),
            PlatformMapping::TurnAndDrive => {
                let along_m = rho_m * cos(bearing_rad);
                (
                    (along_m / self.config.reach_time_s).clamp(0.0, self.config.max_speed_mps),
                    rad_from_deg(steering_deg) / self.config.steering_time_s,
                )
            }
        };
        PlatformControlOutput {
            rho_m,
            bearing_deg,
            steering_deg,
            speed_mps,
            yaw_rate_rad_per_s,
            wheels: self.params.wheel_speeds_for(speed_mps, yaw_rate_rad_per_s),
        }
    }

    /// (v, ω) that move B by ρ in the direction γ from the leading end's axis within T_reach.
    ///
    /// Held for T, (v, ω) move B by R(φ) R(ωT/2) sinc(ωT/2) T (v, ω d): the body-frame velocity
    /// turns with the platform. So the body-frame direction is aimed ωT/2 short of γ and the
    /// speed divided by the sinc; ω depends on the aim, and three fixed-point rounds leave an
    /// error of order (ωT)⁴, far below a micrometre at the speeds the task asks for.
    fn steer_b(&self, rho_m: f64, steering_rad: f64, reverse: bool) -> (f64, f64) {
        let t_s = self.config.reach_time_s;
        let d_m = self.params.control_point_offset_m;
        let speed_b_mps = (rho_m / t_s).at_most(self.config.max_speed_mps);
        // The direction of B's velocity from the platform's forward axis.
        let direction_rad = if reverse {
            steering_rad + std::f64::consts::PI
        } else {
            steering_rad
        };
        let mut yaw_rate_rad_per_s = 0.0;
        let mut body_speed_mps = speed_b_mps;
        let mut aim_rad = direction_rad;
        for _ in 0..3 {
            let half_turn_rad = 0.5 * yaw_rate_rad_per_s * t_s;
            let sinc = if half_turn_rad.abs() > 1e-9 {
                sin(half_turn_rad) / half_turn_rad
            } else {
                1.0
            };
            aim_rad = direction_rad - half_turn_rad;
            body_speed_mps = speed_b_mps / sinc;
            yaw_rate_rad_per_s = body_speed_mps * sin(aim_rad) / d_m;
        }
        (body_speed_mps * cos(aim_rad), yaw_rate_rad_per_s)
    }
}
