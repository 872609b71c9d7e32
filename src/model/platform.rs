//! The differential-drive platform of chapter §3.3, eq. (4)–(15).
//!
//! Two driven rear wheels of radius r on an axle whose centre is O; `half_track_m` is R, the
//! distance from O to each wheel (the chapter calls R "the width"; eq. (9) only holds with R as
//! the half-track, so that is what it is here). The controlled point B, where the arm is
//! mounted, lies d ahead of O on the symmetry axis, eq. (10)–(11). The platform is kinematic, as
//! in the chapter: commanded wheel speeds (within their limit) are the wheel speeds.

use crate::math::Bounded;
use serde::{Deserialize, Serialize};

use crate::math::{cos, sin, sin_cos};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// The platform's geometry and limits, eq. (4)–(15).
pub struct PlatformParams {
    /// Wheel radius r.
    pub wheel_radius_m: f64,
    /// R: the distance from the axle centre O to each wheel (the chapter's "width", which eq. (9) needs as the half-track).
    pub half_track_m: f64,
    /// d: distance from the axle centre O forward to the control point B.
    pub control_point_offset_m: f64,
    /// Largest wheel speed either wheel may be commanded.
    pub wheel_speed_limit_rad_per_s: f64,
}

impl Default for PlatformParams {
    fn default() -> Self {
        PlatformParams {
            wheel_radius_m: 0.1,
            half_track_m: 0.25,
            control_point_offset_m: 0.3,
            wheel_speed_limit_rad_per_s: 20.0,
        }
    }
}

/// Pose of the axle centre O in the world frame plus the wheel angles (the odometry of
/// eq. (12)–(15) integrates wheel angle increments).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlatformState {
    /// Axle centre O, world x.
    pub x_o_m: f64,
    /// Axle centre O, world y.
    pub y_o_m: f64,
    /// Heading φ: the platform's x axis from world x, counter-clockwise.
    pub heading_rad: f64,
    /// Right wheel angle (odometry).
    pub wheel_right_rad: f64,
    /// Left wheel angle (odometry).
    pub wheel_left_rad: f64,
}

/// Angular speeds of the two wheels.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelSpeeds {
    /// Right wheel speed.
    pub right_rad_per_s: f64,
    /// Left wheel speed.
    pub left_rad_per_s: f64,
}

impl WheelSpeeds {
    /// The forward speed at `factor` times, the turning rate as it is: the platform drives
    /// ahead on a faster clock without spinning faster under the arm.
    pub(crate) fn with_forward_scaled(&self, factor: f64) -> WheelSpeeds {
        if factor == 1.0 {
            return *self;
        }
        let forward = (self.right_rad_per_s + self.left_rad_per_s) / 2.0 * factor;
        let turn = (self.right_rad_per_s - self.left_rad_per_s) / 2.0;
        WheelSpeeds {
            right_rad_per_s: forward + turn,
            left_rad_per_s: forward - turn,
        }
    }
}

impl PlatformParams {
    /// Point B in the world frame, eq. (10)–(11).
    pub fn control_point_m(&self, state: &PlatformState) -> (f64, f64) {
        let (s, c) = sin_cos(state.heading_rad);
        (
            state.x_o_m + self.control_point_offset_m * c,
            state.y_o_m + self.control_point_offset_m * s,
        )
    }

    /// Places O so that B lands on the given point with the given heading.
    pub fn state_with_control_point(&self, x_b_m: f64, y_b_m: f64, heading_rad: f64) -> PlatformState {
        PlatformState {
            x_o_m: x_b_m - self.control_point_offset_m * cos(heading_rad),
            y_o_m: y_b_m - self.control_point_offset_m * sin(heading_rad),
            heading_rad,
            ..PlatformState::default()
        }
    }

    /// Wheel speeds for a forward speed v of O and yaw rate ω, inverting eq. (8)–(9). When a
    /// wheel would exceed its limit both are scaled by the same factor, which keeps the
    /// curvature v/ω and so the path, only slower.
    pub fn wheel_speeds_for(&self, speed_mps: f64, yaw_rate_rad_per_s: f64) -> WheelSpeeds {
        let r = self.wheel_radius_m;
        let right = (speed_mps + self.half_track_m * yaw_rate_rad_per_s) / r;
        let left = (speed_mps - self.half_track_m * yaw_rate_rad_per_s) / r;
        let largest = right.abs().at_least(left.abs());
        let scale = if largest > self.wheel_speed_limit_rad_per_s {
            self.wheel_speed_limit_rad_per_s / largest
        } else {
            1.0
        };
        WheelSpeeds {
            right_rad_per_s: right * scale,
            left_rad_per_s: left * scale,
        }
    }

    /// φ̇ for the given wheel speeds, eq. (9).
    pub fn yaw_rate_rad_per_s(&self, wheels: &WheelSpeeds) -> f64 {
        let limit = self.wheel_speed_limit_rad_per_s;
        let right = wheels.right_rad_per_s.clamp(-limit, limit);
        let left = wheels.left_rad_per_s.clamp(-limit, limit);
        0.5 * self.wheel_radius_m / self.half_track_m * (right - left)
    }

    /// Advances the platform by `dt_s` with the wheel speeds held, by the chapter's odometry,
    /// eq. (12)–(15): the displacement ΔD is taken along the mid-step heading φ + Δφ/2.
    pub fn step(&self, state: &PlatformState, wheels: &WheelSpeeds, dt_s: f64) -> PlatformState {
        let limit = self.wheel_speed_limit_rad_per_s;
        let dq_right = wheels.right_rad_per_s.clamp(-limit, limit) * dt_s;
        let dq_left = wheels.left_rad_per_s.clamp(-limit, limit) * dt_s;
        let r = self.wheel_radius_m;
        let distance_m = 0.5 * r * (dq_right + dq_left);
        let dheading_rad = 0.5 * r / self.half_track_m * (dq_right - dq_left);
        let (s, c) = sin_cos(state.heading_rad + 0.5 * dheading_rad);
        PlatformState {
            x_o_m: state.x_o_m + distance_m * c,
            y_o_m: state.y_o_m + distance_m * s,
            heading_rad: state.heading_rad + dheading_rad,
            wheel_right_rad: state.wheel_right_rad + dq_right,
            wheel_left_rad: state.wheel_left_rad + dq_left,
        }
    }
}
