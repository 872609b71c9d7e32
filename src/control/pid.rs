//! Joint PID with pole-placement gains, chapter eq. (22)–(27).

use serde::{Deserialize, Serialize};

/// How the integrator behaves while the torque is saturated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AntiWindup {
    /// Conditional integration: while the output is clipped and the error would drive it
    /// further into the limit, the integral is frozen. No extra tuning constant.
    Conditional,
    /// Integrate regardless (the textbook law of eq. (22)).
    None,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// The PID's tuning, eq. (26)–(27): pole-placement parameters, torque limits and anti-windup.
pub struct PidConfig {
    /// β of eq. (26): the double closed-loop pole sits at −β.
    pub beta_rad_per_s: f64,
    /// n of eq. (26): the third pole sits at −nβ.
    pub pole_ratio: f64,
    /// |τ| never exceeds this, per joint.
    pub torque_limit_nm: [f64; 3],
    /// How the integrator behaves while the output is clipped.
    pub anti_windup: AntiWindup,
}

impl Default for PidConfig {
    fn default() -> Self {
        PidConfig {
            beta_rad_per_s: 20.0,
            pole_ratio: 3.0,
            torque_limit_nm: [40.0, 80.0, 30.0],
            anti_windup: AntiWindup::Conditional,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
/// k_P, k_I, k_D of eq. (22), from pole placement, eq. (27).
pub struct PidGains {
    /// Proportional gain k_P = J(2n+1)β².
    pub kp_nm_per_rad: f64,
    /// Integral gain k_I = Jnβ³.
    pub ki_nm_per_rad_s: f64,
    /// Derivative gain k_D = J(2+n)β.
    pub kd_nms_per_rad: f64,
}

impl PidGains {
    /// Eq. (27): matching s³ + (k_D/J)s² + (k_P/J)s + k_I/J to (s+β)²(s+nβ).
    pub fn pole_placement(inertia_kgm2: f64, beta_rad_per_s: f64, pole_ratio: f64) -> Self {
        let (j, b, n) = (inertia_kgm2, beta_rad_per_s, pole_ratio);
        PidGains {
            kp_nm_per_rad: j * (2.0 * n + 1.0) * b * b,
            ki_nm_per_rad_s: j * n * b * b * b,
            kd_nms_per_rad: j * (2.0 + n) * b,
        }
    }
}

/// The integrator: the PID's only state.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PidState {
    /// ∫e′ dt so far.
    pub integral_rad_s: f64,
}

/// One step's inputs, eq. (16)–(17).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PidInput {
    /// e' = θc − θ.
    pub error_rad: f64,
    /// ė = θ̇d − θ̇.
    pub error_rate_rad_per_s: f64,
    /// The arm period, for the integral.
    pub dt_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
/// One PID step's result.
pub struct PidOutput {
    /// The torque applied: eq. (22) clipped to the limit.
    pub torque_nm: f64,
    /// What eq. (22) asked for before the limit.
    pub unsaturated_torque_nm: f64,
    /// Whether the limit clipped it.
    pub saturated: bool,
}

#[derive(Debug, Clone, PartialEq)]
/// One joint's PID, eq. (22), with its integrator.
pub struct Pid {
    /// The gains.
    pub gains: PidGains,
    /// |τ| limit.
    pub torque_limit_nm: f64,
    /// How the integrator behaves at the limit.
    pub anti_windup: AntiWindup,
    /// The integrator.
    pub state: PidState,
}

impl Pid {
    /// A PID with an empty integrator.
    pub fn new(gains: PidGains, torque_limit_nm: f64, anti_windup: AntiWindup) -> Self {
        Pid {
            gains,
            torque_limit_nm,
            anti_windup,
            state: PidState::default(),
        }
    }

    /// τ = k_P e′ + k_I ∫e′ + k_D ė, clipped; the integral advances by e′ dt unless anti-windup freezes it.
    pub fn step(&mut self, input: &PidInput) -> PidOutput {
        let g = &self.gains;
        let law = |integral: f64| {
            g.kp_nm_per_rad * input.error_rad
                + g.kd_nms_per_rad * input.error_rate_rad_per_s
                + g.ki_nm_per_rad_s * integral
        };
        let integrated = self.state.integral_rad_s + input.error_rad * input.dt_s;
        let mut raw = law(integrated);
        let limit = self.torque_limit_nm;
        let saturated = raw.abs() > limit;
        let winding_up = saturated && (raw > 0.0) == (input.error_rad > 0.0);
        if self.anti_windup == AntiWindup::Conditional && winding_up {
            raw = law(self.state.integral_rad_s);
        } else {
            self.state.integral_rad_s = integrated;
        }
        PidOutput {
            torque_nm: raw.clamp(-limit, limit),
            unsaturated_torque_nm: raw,
            saturated: raw.abs() > limit,
        }
    }
}
