//! The fuzzy precompensator of chapter §4.1.2, eq. (16)–(21): it bends each joint's reference
//! ahead of the error, θc = θd + m, with m = F(e, Δe) from a 7×7 rule base.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use crate::fuzzy::Engine;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// The precompensator's scale factors per joint (normalising e and Δe to [−1, 1], scaling m back).
pub struct PrecompensatorConfig {
    /// Off: θc = θd, the PID alone.
    pub enabled: bool,
    /// FCL file with inputs `e`, `de` and output `m` on [−1, 1]; relative to the scenario
    /// file. Unset: the shipped hand-designed `fixtures/rulebases/precompensator.fcl`.
    pub rules: Option<PathBuf>,
    /// e is divided by this before inference (then clipped to [−1, 1] by the terms' shoulders).
    pub error_scale_rad: [f64; 3],
    /// Δe = e(k) − e(k−1) at the arm rate is divided by this.
    pub delta_error_scale_rad: [f64; 3],
    /// m (normalised) is multiplied by this.
    pub output_scale_rad: [f64; 3],
}

impl Default for PrecompensatorConfig {
    fn default() -> Self {
        PrecompensatorConfig {
            enabled: true,
            rules: None,
            error_scale_rad: [0.01; 3],
            delta_error_scale_rad: [0.0005; 3],
            output_scale_rad: [0.005; 3],
        }
    }
}

/// e(k−1): the one thing Δe needs from the past. `None` before the first step, when Δe is 0.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PrecompensatorState {
    /// e(k−1), `None` before the first step.
    pub previous_error_rad: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
/// One joint's precompensator input.
pub struct PrecompensatorInput {
    /// θd, the reference.
    pub desired_rad: f64,
    /// θ, as measured.
    pub measured_rad: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
/// One joint's precompensator output.
pub struct PrecompensatorOutput {
    /// e = θd − θ, eq. (16).
    pub error_rad: f64,
    /// Δe = e(k) − e(k−1), eq. (17).
    pub delta_error_rad: f64,
    /// m of eq. (18), in radians.
    pub correction_rad: f64,
    /// θc = θd + m, eq. (18): the PID's reference.
    pub corrected_rad: f64,
}

#[derive(Debug, Clone)]
/// One joint's fuzzy precompensator, eq. (16)–(21): θc = θd + m(e, Δe).
pub struct Precompensator {
    engine: Engine,
    enabled: bool,
    error_scale_rad: f64,
    delta_error_scale_rad: f64,
    output_scale_rad: f64,
    /// e(k−1).
    pub state: PrecompensatorState,
}

impl Precompensator {
    /// `engine` must have inputs (e, de) and one output (m), as validated by the scenario loader.
    pub fn new(engine: Engine, config: &PrecompensatorConfig, joint: usize) -> Self {
        Precompensator {
            engine,
            enabled: config.enabled,
            error_scale_rad: config.error_scale_rad[joint],
            delta_error_scale_rad: config.delta_error_scale_rad[joint],
            output_scale_rad: config.output_scale_rad[joint],
            state: PrecompensatorState::default(),
        }
    }

    /// The normalised inputs the rule base sees: what a rule-base designer reasons about.
    pub fn normalised_inputs(&self, error_rad: f64, delta_error_rad: f64) -> [f64; 2] {
        [
            (error_rad / self.error_scale_rad).clamp(-1.0, 1.0),
            (delta_error_rad / self.delta_error_scale_rad).clamp(-1.0, 1.0),
        ]
    }

    /// Each rule's firing strength for these (unnormalised) inputs, in file order.
    pub fn firing(&self, error_rad: f64, delta_error_rad: f64, firing: &mut [f64]) {
        let mut m = [0.0];
        self.engine.eval_with_firing(
            &self.normalised_inputs(error_rad, delta_error_rad),
            &mut m,
            firing,
        );
    }

    /// How many rules its table has.
    pub fn rule_count(&self) -> usize {
        self.engine.rule_count()
    }

    /// θd, θ → e, Δe → (normalised) 7×7 rules → m → θc.
    pub fn step(&mut self, input: &PrecompensatorInput) -> PrecompensatorOutput {
        self.step_with_firing(input, None)
    }

    /// [`Precompensator::step`], also writing into `firing` (when given) the rule firing
    /// strengths of its (e, Δe), the numbers [`Precompensator::firing`] gives, from the step's
    /// own evaluation: an observer that counts firings needs no second one (a disabled
    /// precompensator evaluates for them all the same, and still corrects nothing).
    pub(crate) fn step_with_firing(
        &mut self,
        input: &PrecompensatorInput,
        firing: Option<&mut [f64]>,
    ) -> PrecompensatorOutput {
        let error_rad = input.desired_rad - input.measured_rad;
        let delta_error_rad = self.state.previous_error_rad.map_or(0.0, |p| error_rad - p);
        self.state.previous_error_rad = Some(error_rad);
        let mut m = [0.0];
        match firing {
            Some(f) => {
                self.engine
                    .eval_with_firing(&self.normalised_inputs(error_rad, delta_error_rad), &mut m, f)
            }
            None if self.enabled => self
                .engine
                .eval(&self.normalised_inputs(error_rad, delta_error_rad), &mut m),
            None => {}
        }
        let correction_rad = if self.enabled {
            m[0] * self.output_scale_rad
        } else {
            0.0
        };
        PrecompensatorOutput {
            error_rad,
            delta_error_rad,
            correction_rad,
            corrected_rad: input.desired_rad + correction_rad,
        }
    }
}
