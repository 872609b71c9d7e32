//! Model ↔ wire conversions, each beside its inverse (as rerun's `re_log_encoding` keeps
//! them): the recorder uses the `*_to_wire` and `push_*` halves, replay the `*_from_wire` and
//! `*_at` halves, and the unit tests below round-trip every pair. None of them does IO.
//!
//! Coordinator-rate messages carry one step; arm-rate messages are blocks laid out as
//! [`super::block`] says.

use super::block::{self, ShortBlock, JOINTS};
use crate::control::network::CoordinatedReference;
use crate::control::{
    NetworkInput, NetworkOutput, PidInput, PidOutput, PlatformControlInput, PlatformControlOutput,
    PrecompensatorInput, PrecompensatorOutput,
};
use crate::model::{ArmState, PlatformState, WheelSpeeds};
use crate::sim::{PlantSample, Snapshot};
use crate::wire;

/// A wire message whose arrays have the wrong lengths for its model type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Malformed;

fn array<const N: usize>(v: &[f64]) -> Result<[f64; N], Malformed> {
    v.try_into().map_err(|_| Malformed)
}

// ---- the run header (`/run`, once) ----

/// `/run`: what the run is, written before its first step. `steps_per_message` is the arm
/// blocks' length.
pub(crate) fn run_header_to_wire(s: &crate::scenario::Scenario, steps_per_message: u32) -> wire::RunHeader {
    wire::RunHeader {
        format_version: super::FORMAT_VERSION,
        program_version: super::program_version(),
        scenario_name: s.name.clone(),
        arm_period_nanos: s.timing.arm_period_nanos,
        coordinator_period_nanos: s.timing.coordinator_period_nanos,
        epoch_nanos: s.timing.epoch_nanos,
        arm_steps: crate::sim::total_ticks(&s.timing),
        arm_steps_per_message: steps_per_message,
        coordination_mode: s.coordination.mode.name().into(),
        joints: JOINTS as u32,
    }
}

/// The reader's half of [`run_header_to_wire`]: a header of a newer schema revision than this
/// program's is refused (the message says why); the rest a reader takes from the embedded
/// scenario, which the header repeats for people and other tools.
pub(crate) fn run_header_from_wire(w: &wire::RunHeader) -> Result<u32, String> {
    if w.format_version > super::FORMAT_VERSION {
        return Err(format!(
            "schema version {} is newer than this program's {}",
            w.format_version,
            super::FORMAT_VERSION
        ));
    }
    Ok(w.format_version)
}

// ---- the network (coordinator rate) ----

/// `/coordinator/nln/input` at arm step `step`.
pub(crate) fn network_input_to_wire(step: u64, i: &NetworkInput) -> wire::NetworkInput {
    wire::NetworkInput {
        step,
        q: i.q.to_vec(),
        heading_rad: i.heading_rad,
        target_m: i.target_m.to_vec(),
        previous_posture: i.previous_posture.to_vec(),
    }
}

/// The inverse of [`network_input_to_wire`] (the step is the message's own).
pub(crate) fn network_input_from_wire(w: &wire::NetworkInput) -> Result<NetworkInput, Malformed> {
    Ok(NetworkInput {
        q: array(&w.q)?,
        heading_rad: w.heading_rad,
        target_m: array(&w.target_m)?,
        // Absent from files made before the posture preference, whose networks had none.
        previous_posture: if w.previous_posture.is_empty() {
            [0.0; 2]
        } else {
            array(&w.previous_posture)?
        },
    })
}

/// `/coordinator/nln/output` at arm step `step`.
pub(crate) fn network_output_to_wire(step: u64, o: &NetworkOutput) -> wire::NetworkOutput {
    wire::NetworkOutput {
        step,
        weights: o.weights.to_vec(),
        arm_q_rad: o.reference.arm_q_rad.to_vec(),
        arm_heading_world_rad: o.reference.arm_heading_world_rad,
        b_x_m: o.reference.b_x_m,
        b_y_m: o.reference.b_y_m,
        initial_error_m: o.initial_error_m,
        final_error_m: o.final_error_m,
        iterations: o.iterations,
        accepted: o.accepted,
    }
}

/// The inverse of [`network_output_to_wire`].
pub(crate) fn network_output_from_wire(w: &wire::NetworkOutput) -> Result<NetworkOutput, Malformed> {
    Ok(NetworkOutput {
        weights: array(&w.weights)?,
        reference: reference_from_wire(w)?,
        initial_error_m: w.initial_error_m,
        final_error_m: w.final_error_m,
        iterations: w.iterations,
        accepted: w.accepted,
    })
}

/// The coordinated reference alone, as a snapshot keeps it (the other fields stay zero).
fn reference_to_wire(r: &CoordinatedReference) -> wire::NetworkOutput {
    wire::NetworkOutput {
        arm_q_rad: r.arm_q_rad.to_vec(),
        arm_heading_world_rad: r.arm_heading_world_rad,
        b_x_m: r.b_x_m,
        b_y_m: r.b_y_m,
        ..Default::default()
    }
}

fn reference_from_wire(w: &wire::NetworkOutput) -> Result<CoordinatedReference, Malformed> {
    Ok(CoordinatedReference {
        arm_q_rad: array(&w.arm_q_rad)?,
        arm_heading_world_rad: w.arm_heading_world_rad,
        b_x_m: w.b_x_m,
        b_y_m: w.b_y_m,
    })
}

// ---- the platform controller (coordinator rate) ----

/// `/platform/flc/input` at arm step `step`.
pub(crate) fn platform_input_to_wire(step: u64, i: &PlatformControlInput) -> wire::PlatformControlInput {
    wire::PlatformControlInput {
        step,
        goal_x_m: i.goal_x_m,
        goal_y_m: i.goal_y_m,
        b_x_m: i.b_x_m,
        b_y_m: i.b_y_m,
        heading_rad: i.heading_rad,
    }
}

/// The inverse of [`platform_input_to_wire`].
pub(crate) fn platform_input_from_wire(w: &wire::PlatformControlInput) -> PlatformControlInput {
    PlatformControlInput {
        goal_x_m: w.goal_x_m,
        goal_y_m: w.goal_y_m,
        b_x_m: w.b_x_m,
        b_y_m: w.b_y_m,
        heading_rad: w.heading_rad,
    }
}

/// `/platform/flc/output` at arm step `step`.
pub(crate) fn platform_output_to_wire(step: u64, o: &PlatformControlOutput) -> wire::PlatformControlOutput {
    wire::PlatformControlOutput {
        step,
        rho_m: o.rho_m,
        bearing_deg: o.bearing_deg,
        steering_deg: o.steering_deg,
        speed_mps: o.speed_mps,
        yaw_rate_rad_per_s: o.yaw_rate_rad_per_s,
        wheel_right_rad_per_s: o.wheels.right_rad_per_s,
        wheel_left_rad_per_s: o.wheels.left_rad_per_s,
    }
}

/// The inverse of [`platform_output_to_wire`].
pub(crate) fn platform_output_from_wire(w: &wire::PlatformControlOutput) -> PlatformControlOutput {
    PlatformControlOutput {
        rho_m: w.rho_m,
        bearing_deg: w.bearing_deg,
        steering_deg: w.steering_deg,
        speed_mps: w.speed_mps,
        yaw_rate_rad_per_s: w.yaw_rate_rad_per_s,
        wheels: WheelSpeeds {
            right_rad_per_s: w.wheel_right_rad_per_s,
            left_rad_per_s: w.wheel_left_rad_per_s,
        },
    }
}

// ---- the joint controllers (arm rate, blocks) ----

/// Appends one joint's precompensator step to the open input and output blocks.
pub(crate) fn push_precompensator(
    input_block: &mut wire::PrecompensatorInput,
    output_block: &mut wire::PrecompensatorOutput,
    i: &PrecompensatorInput,
    o: &PrecompensatorOutput,
) {
    input_block.desired_rad.push(i.desired_rad);
    input_block.measured_rad.push(i.measured_rad);
    output_block.error_rad.push(o.error_rad);
    output_block.delta_error_rad.push(o.delta_error_rad);
    output_block.correction_rad.push(o.correction_rad);
    output_block.corrected_rad.push(o.corrected_rad);
}

/// The inverse of [`push_precompensator`] for the input: joint `joint` at block step `k`.
pub(crate) fn precompensator_input_at(
    b: &wire::PrecompensatorInput,
    k: usize,
    joint: usize,
) -> Result<PrecompensatorInput, ShortBlock> {
    Ok(PrecompensatorInput {
        desired_rad: block::joint_at(&b.desired_rad, k, joint)?,
        measured_rad: block::joint_at(&b.measured_rad, k, joint)?,
    })
}

/// The inverse of [`push_precompensator`] for the output.
pub(crate) fn precompensator_output_at(
    b: &wire::PrecompensatorOutput,
    k: usize,
    joint: usize,
) -> Result<PrecompensatorOutput, ShortBlock> {
    Ok(PrecompensatorOutput {
        error_rad: block::joint_at(&b.error_rad, k, joint)?,
        delta_error_rad: block::joint_at(&b.delta_error_rad, k, joint)?,
        correction_rad: block::joint_at(&b.correction_rad, k, joint)?,
        corrected_rad: block::joint_at(&b.corrected_rad, k, joint)?,
    })
}

/// Appends one joint's PID step to the open input and output blocks. `dt_s` is per block
/// (the caller sets it when the block opens).
pub(crate) fn push_pid(
    input_block: &mut wire::PidInput,
    output_block: &mut wire::PidOutput,
    i: &PidInput,
    o: &PidOutput,
) {
    input_block.error_rad.push(i.error_rad);
    input_block.error_rate_rad_per_s.push(i.error_rate_rad_per_s);
    output_block.torque_nm.push(o.torque_nm);
    output_block.unsaturated_torque_nm.push(o.unsaturated_torque_nm);
    output_block.saturated.push(o.saturated);
}

/// The inverse of [`push_pid`] for the input.
pub(crate) fn pid_input_at(b: &wire::PidInput, k: usize, joint: usize) -> Result<PidInput, ShortBlock> {
    Ok(PidInput {
        error_rad: block::joint_at(&b.error_rad, k, joint)?,
        error_rate_rad_per_s: block::joint_at(&b.error_rate_rad_per_s, k, joint)?,
        dt_s: b.dt_s,
    })
}

/// The inverse of [`push_pid`] for the output.
pub(crate) fn pid_output_at(b: &wire::PidOutput, k: usize, joint: usize) -> Result<PidOutput, ShortBlock> {
    Ok(PidOutput {
        torque_nm: block::joint_at(&b.torque_nm, k, joint)?,
        unsaturated_torque_nm: block::joint_at(&b.unsaturated_torque_nm, k, joint)?,
        saturated: block::joint_at(&b.saturated, k, joint)?,
    })
}

// ---- the plant (arm rate, blocks) ----

/// One plant sample as `/plant/state` holds it (the desired tool position travels on
/// `/reference`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct PlantRow {
    /// Joint angles θ.
    pub q_rad: [f64; JOINTS],
    /// Joint rates θ̇.
    pub qd_rad_per_s: [f64; JOINTS],
    /// Joint accelerations θ̈.
    pub qdd_rad_per_s2: [f64; JOINTS],
    /// Torque applied to the plant.
    pub applied_torque_nm: [f64; JOINTS],
    /// Friction torque of the plant.
    pub friction_torque_nm: [f64; JOINTS],
    /// Tool position in the world frame.
    pub tool_world_m: [f64; 3],
    /// The platform's axle midpoint, heading and wheel angles.
    pub platform: PlatformState,
    /// Wheel speeds.
    pub wheels: WheelSpeeds,
}

impl From<&PlantSample> for PlantRow {
    fn from(s: &PlantSample) -> Self {
        PlantRow {
            q_rad: s.arm.q_rad.into(),
            qd_rad_per_s: s.arm.qd_rad_per_s.into(),
            qdd_rad_per_s2: s.qdd_rad_per_s2.into(),
            applied_torque_nm: s.applied_torque_nm.into(),
            friction_torque_nm: s.friction_torque_nm.into(),
            tool_world_m: s.tool_world_m.into(),
            platform: s.platform,
            wheels: s.wheels,
        }
    }
}

/// Appends one plant sample to the open `/plant/state` block.
pub(crate) fn push_plant(b: &mut wire::PlantState, s: &PlantSample) {
    b.q_rad.extend_from_slice(s.arm.q_rad.as_slice());
    b.qd_rad_per_s.extend_from_slice(s.arm.qd_rad_per_s.as_slice());
    b.qdd_rad_per_s2.extend_from_slice(s.qdd_rad_per_s2.as_slice());
    b.applied_torque_nm
        .extend_from_slice(s.applied_torque_nm.as_slice());
    b.friction_torque_nm
        .extend_from_slice(s.friction_torque_nm.as_slice());
    b.x_o_m.push(s.platform.x_o_m);
    b.y_o_m.push(s.platform.y_o_m);
    b.heading_rad.push(s.platform.heading_rad);
    b.wheel_right_rad.push(s.platform.wheel_right_rad);
    b.wheel_left_rad.push(s.platform.wheel_left_rad);
    b.wheel_right_rad_per_s.push(s.wheels.right_rad_per_s);
    b.wheel_left_rad_per_s.push(s.wheels.left_rad_per_s);
    b.tool_m.extend_from_slice(s.tool_world_m.as_slice());
}

/// What the metrics read of a plant block, in order: each sample's tool position (world
/// frame) and applied torques, and the platform poses [x_O, y_O, φ] as far as all three of
/// their arrays reach (a block cut short keeps what it has).
pub(crate) fn plant_tools_m(b: &wire::PlantState) -> impl Iterator<Item = [f64; 3]> + '_ {
    block::steps(&b.tool_m)
}

/// See [`plant_tools_m`].
pub(crate) fn plant_torques_nm(b: &wire::PlantState) -> impl Iterator<Item = [f64; JOINTS]> + '_ {
    block::steps(&b.applied_torque_nm)
}

/// See [`plant_tools_m`].
pub(crate) fn plant_platform_poses(b: &wire::PlantState) -> impl Iterator<Item = [f64; 3]> + '_ {
    b.x_o_m
        .iter()
        .zip(&b.y_o_m)
        .zip(&b.heading_rad)
        .map(|((x, y), heading)| [*x, *y, *heading])
}

/// Appends a sample's desired tool position to the open `/reference` block (samples from 1
/// on: sample 0, the initial state, has none).
pub(crate) fn push_reference(b: &mut wire::Reference, s: &PlantSample) {
    b.desired_tool_m
        .extend_from_slice(s.desired_tool_world_m.as_slice());
}

/// The inverse of [`push_reference`]: the block's desired tool positions, in order.
pub(crate) fn reference_desired_m(b: &wire::Reference) -> impl Iterator<Item = [f64; 3]> + '_ {
    block::steps(&b.desired_tool_m)
}

/// The inverse of [`push_plant`]: the sample at block step `k`.
pub(crate) fn plant_at(b: &wire::PlantState, k: usize) -> Result<PlantRow, ShortBlock> {
    Ok(PlantRow {
        q_rad: block::joints_at(&b.q_rad, k)?,
        qd_rad_per_s: block::joints_at(&b.qd_rad_per_s, k)?,
        qdd_rad_per_s2: block::joints_at(&b.qdd_rad_per_s2, k)?,
        applied_torque_nm: block::joints_at(&b.applied_torque_nm, k)?,
        friction_torque_nm: block::joints_at(&b.friction_torque_nm, k)?,
        tool_world_m: block::joints_at(&b.tool_m, k)?,
        platform: PlatformState {
            x_o_m: block::step_at(&b.x_o_m, k)?,
            y_o_m: block::step_at(&b.y_o_m, k)?,
            heading_rad: block::step_at(&b.heading_rad, k)?,
            wheel_right_rad: block::step_at(&b.wheel_right_rad, k)?,
            wheel_left_rad: block::step_at(&b.wheel_left_rad, k)?,
        },
        wheels: WheelSpeeds {
            right_rad_per_s: block::step_at(&b.wheel_right_rad_per_s, k)?,
            left_rad_per_s: block::step_at(&b.wheel_left_rad_per_s, k)?,
        },
    })
}

// ---- snapshots ----

/// A snapshot on the wire (`/snapshot`).
pub(crate) fn snapshot_to_wire(s: &Snapshot) -> wire::Snapshot {
    let started = s.precompensator_previous_error_rad.iter().all(Option::is_some);
    wire::Snapshot {
        step: s.tick,
        arm_q_rad: s.arm.q_rad.as_slice().to_vec(),
        arm_qd_rad_per_s: s.arm.qd_rad_per_s.as_slice().to_vec(),
        x_o_m: s.platform.x_o_m,
        y_o_m: s.platform.y_o_m,
        heading_rad: s.platform.heading_rad,
        wheel_right_rad: s.platform.wheel_right_rad,
        wheel_left_rad: s.platform.wheel_left_rad,
        wheel_right_rad_per_s: s.wheels.right_rad_per_s,
        wheel_left_rad_per_s: s.wheels.left_rad_per_s,
        pid_integral_rad_s: s.pid_integral_rad_s.to_vec(),
        precompensator_previous_error_rad: if started {
            s.precompensator_previous_error_rad
                .iter()
                .map(|e| e.unwrap_or(0.0))
                .collect()
        } else {
            Vec::new()
        },
        precompensator_started: started,
        network_learning_rate: s.network_learning_rate,
        arm_reference_from_rad: s.arm_reference_from_rad.to_vec(),
        arm_reference_rate_rad_per_s: s.arm_reference_rate_rad_per_s.to_vec(),
        b_reference_from_m: s.b_reference_from_m.to_vec(),
        b_reference_rate_mps: s.b_reference_rate_mps.to_vec(),
        has_last_reference: s.last_reference.is_some(),
        last_reference: s.last_reference.as_ref().map(reference_to_wire),
        last_applied_torque_nm: s.last_applied_torque_nm.as_slice().to_vec(),
    }
}

/// The inverse of [`snapshot_to_wire`].
pub(crate) fn snapshot_from_wire(w: &wire::Snapshot) -> Result<Snapshot, Malformed> {
    let vec3 = |v: &[f64]| array::<3>(v).map(nalgebra::Vector3::from);
    let previous = if w.precompensator_started {
        array::<3>(&w.precompensator_previous_error_rad)?.map(Some)
    } else {
        [None; 3]
    };
    let last_reference = match (&w.last_reference, w.has_last_reference) {
        (Some(r), true) => Some(reference_from_wire(r)?),
        (_, true) => return Err(Malformed),
        _ => None,
    };
    Ok(Snapshot {
        tick: w.step,
        arm: ArmState {
            q_rad: vec3(&w.arm_q_rad)?,
            qd_rad_per_s: vec3(&w.arm_qd_rad_per_s)?,
        },
        platform: PlatformState {
            x_o_m: w.x_o_m,
            y_o_m: w.y_o_m,
            heading_rad: w.heading_rad,
            wheel_right_rad: w.wheel_right_rad,
            wheel_left_rad: w.wheel_left_rad,
        },
        wheels: WheelSpeeds {
            right_rad_per_s: w.wheel_right_rad_per_s,
            left_rad_per_s: w.wheel_left_rad_per_s,
        },
        pid_integral_rad_s: array(&w.pid_integral_rad_s)?,
        precompensator_previous_error_rad: previous,
        network_learning_rate: w.network_learning_rate,
        arm_reference_from_rad: array(&w.arm_reference_from_rad)?,
        arm_reference_rate_rad_per_s: array(&w.arm_reference_rate_rad_per_s)?,
        b_reference_from_m: array(&w.b_reference_from_m)?,
        b_reference_rate_mps: array(&w.b_reference_rate_mps)?,
        last_reference,
        last_applied_torque_nm: vec3(&w.last_applied_torque_nm)?,
    })
}

#[cfg(test)]
mod run_header_tests {
    use super::*;

    #[test]
    fn a_run_header_round_trips_and_a_newer_revision_is_refused() {
        let s = crate::scenario::Scenario::default();
        let w = run_header_to_wire(&s, 50);
        assert_eq!(run_header_from_wire(&w), Ok(super::super::FORMAT_VERSION));
        assert_eq!(w.arm_steps, crate::sim::total_ticks(&s.timing));
        assert_eq!(
            w.arm_steps * w.arm_period_nanos,
            s.timing.duration_s as u64 * 1_000_000_000,
            "the header's steps cover the scenario's duration"
        );
        assert_eq!(
            (w.epoch_nanos, w.joints, w.arm_steps_per_message),
            (s.timing.epoch_nanos, 3, 50)
        );
        let newer = wire::RunHeader {
            format_version: w.format_version + 1,
            ..w
        };
        let e = run_header_from_wire(&newer).unwrap_err();
        assert!(e.contains("is newer than this program's"), "{e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// Distinct, non-round values so that a swapped field cannot round-trip by accident.
    fn v(seed: f64, i: usize) -> f64 {
        seed + 0.1234567 * (i as f64 + 1.0)
    }

    #[test]
    fn network_round_trips() {
        let input = NetworkInput {
            q: std::array::from_fn(|i| v(1.0, i)),
            heading_rad: -0.7,
            target_m: std::array::from_fn(|i| v(2.0, i)),
            previous_posture: std::array::from_fn(|i| v(3.0, i)),
        };
        let w = network_input_to_wire(42, &input);
        assert_eq!(w.step, 42);
        assert_eq!(network_input_from_wire(&w), Ok(input));
        let output = NetworkOutput {
            weights: std::array::from_fn(|i| v(3.0, i)),
            reference: CoordinatedReference {
                arm_q_rad: std::array::from_fn(|i| v(4.0, i)),
                arm_heading_world_rad: 0.3,
                b_x_m: -1.5,
                b_y_m: 2.5,
            },
            initial_error_m: 1e-3,
            final_error_m: 1e-9,
            iterations: 7,
            accepted: 5,
        };
        let w = network_output_to_wire(42, &output);
        assert_eq!(network_output_from_wire(&w), Ok(output));
        let mut short = w.clone();
        short.weights.pop();
        assert_eq!(network_output_from_wire(&short), Err(Malformed));
    }

    #[test]
    fn platform_round_trips() {
        let input = PlatformControlInput {
            goal_x_m: 1.0,
            goal_y_m: -2.0,
            b_x_m: 0.25,
            b_y_m: 0.5,
            heading_rad: 3.0,
        };
        assert_eq!(
            platform_input_from_wire(&platform_input_to_wire(9, &input)),
            input
        );
        let output = PlatformControlOutput {
            rho_m: 0.1,
            bearing_deg: 12.0,
            steering_deg: -45.0,
            speed_mps: 0.3,
            yaw_rate_rad_per_s: -0.2,
            wheels: WheelSpeeds {
                right_rad_per_s: 4.0,
                left_rad_per_s: 5.0,
            },
        };
        assert_eq!(
            platform_output_from_wire(&platform_output_to_wire(9, &output)),
            output
        );
    }

    #[test]
    fn joint_blocks_round_trip_step_major() {
        let (mut pi, mut po) = Default::default();
        let (mut di, mut dout) = Default::default();
        let mut expected = Vec::new();
        for k in 0..4 {
            for j in 0..JOINTS {
                let x = (10 * k + j) as f64;
                let p_in = PrecompensatorInput {
                    desired_rad: x + 0.1,
                    measured_rad: x + 0.2,
                };
                let p_out = PrecompensatorOutput {
                    error_rad: x + 0.3,
                    delta_error_rad: x + 0.4,
                    correction_rad: x + 0.5,
                    corrected_rad: x + 0.6,
                };
                let d_in = PidInput {
                    error_rad: x + 0.7,
                    error_rate_rad_per_s: x + 0.8,
                    dt_s: 1e-3,
                };
                let d_out = PidOutput {
                    torque_nm: x + 0.9,
                    unsaturated_torque_nm: x + 1.0,
                    saturated: (k + j) % 2 == 0,
                };
                push_precompensator(&mut pi, &mut po, &p_in, &p_out);
                push_pid(&mut di, &mut dout, &d_in, &d_out);
                expected.push((k, j, p_in, p_out, d_in, d_out));
            }
        }
        di.dt_s = 1e-3;
        for (k, j, p_in, p_out, d_in, d_out) in expected {
            assert_eq!(precompensator_input_at(&pi, k, j), Ok(p_in));
            assert_eq!(precompensator_output_at(&po, k, j), Ok(p_out));
            assert_eq!(pid_input_at(&di, k, j), Ok(d_in));
            assert_eq!(pid_output_at(&dout, k, j), Ok(d_out));
        }
        assert_eq!(precompensator_input_at(&pi, 4, 0), Err(ShortBlock));
        assert_eq!(pid_output_at(&dout, 4, 0), Err(ShortBlock));
    }

    #[test]
    fn plant_block_round_trips() {
        let mut b = wire::PlantState::default();
        let samples: Vec<PlantSample> = (0..3)
            .map(|k| {
                let x = k as f64;
                PlantSample {
                    time_nanos: k * 1_000_000,
                    arm: ArmState {
                        q_rad: Vector3::new(x, x + 0.01, x + 0.02),
                        qd_rad_per_s: Vector3::new(x + 0.1, x + 0.11, x + 0.12),
                    },
                    qdd_rad_per_s2: Vector3::new(x + 0.2, x + 0.21, x + 0.22),
                    applied_torque_nm: Vector3::new(x + 0.3, x + 0.31, x + 0.32),
                    friction_torque_nm: Vector3::new(x + 0.4, x + 0.41, x + 0.42),
                    platform: PlatformState {
                        x_o_m: x + 0.5,
                        y_o_m: x + 0.51,
                        heading_rad: x + 0.52,
                        wheel_right_rad: x + 0.53,
                        wheel_left_rad: x + 0.54,
                    },
                    wheels: WheelSpeeds {
                        right_rad_per_s: x + 0.6,
                        left_rad_per_s: x + 0.61,
                    },
                    tool_world_m: Vector3::new(x + 0.7, x + 0.71, x + 0.72),
                    desired_tool_world_m: Vector3::new(x + 0.8, x + 0.81, x + 0.82),
                }
            })
            .collect();
        for s in &samples {
            push_plant(&mut b, s);
        }
        for (k, s) in samples.iter().enumerate() {
            assert_eq!(plant_at(&b, k), Ok(PlantRow::from(s)));
        }
        let mut r = wire::Reference::default();
        for s in &samples {
            push_reference(&mut r, s);
        }
        // The streaming readers' views agree with the sample-at-a-time one.
        let rows: Vec<PlantRow> = samples.iter().map(PlantRow::from).collect();
        let tools: Vec<[f64; 3]> = plant_tools_m(&b).collect();
        let torques: Vec<[f64; 3]> = plant_torques_nm(&b).collect();
        let poses: Vec<[f64; 3]> = plant_platform_poses(&b).collect();
        let desired: Vec<[f64; 3]> = reference_desired_m(&r).collect();
        for (k, (row, s)) in rows.iter().zip(&samples).enumerate() {
            assert_eq!(tools[k], row.tool_world_m);
            assert_eq!(torques[k], row.applied_torque_nm);
            let p = row.platform;
            assert_eq!(poses[k], [p.x_o_m, p.y_o_m, p.heading_rad]);
            assert_eq!(desired[k], <[f64; 3]>::from(s.desired_tool_world_m));
        }
        assert_eq!((tools.len(), poses.len(), desired.len()), (3, 3, 3));
        assert_eq!(plant_at(&b, 3), Err(ShortBlock));
        b.heading_rad.pop();
        assert_eq!(plant_at(&b, 2), Err(ShortBlock));
    }

    #[test]
    fn snapshot_round_trips_with_and_without_optional_parts() {
        let mut s = Snapshot {
            tick: 500,
            arm: ArmState {
                q_rad: Vector3::new(0.1, -0.4, 1.5),
                qd_rad_per_s: Vector3::new(0.01, 0.02, 0.03),
            },
            platform: PlatformState {
                x_o_m: 1.0,
                y_o_m: 2.0,
                heading_rad: 0.5,
                wheel_right_rad: 3.0,
                wheel_left_rad: 4.0,
            },
            wheels: WheelSpeeds {
                right_rad_per_s: 0.7,
                left_rad_per_s: 0.8,
            },
            pid_integral_rad_s: [1e-4, 2e-4, 3e-4],
            precompensator_previous_error_rad: [Some(1e-3), Some(2e-3), Some(3e-3)],
            network_learning_rate: 0.05,
            arm_reference_from_rad: [0.1, 0.2, 0.3],
            arm_reference_rate_rad_per_s: [0.4, 0.5, 0.6],
            b_reference_from_m: [0.7, 0.8],
            b_reference_rate_mps: [0.9, 1.0],
            last_reference: Some(CoordinatedReference {
                arm_q_rad: [0.11, 0.22, 0.33],
                arm_heading_world_rad: 0.44,
                b_x_m: 0.55,
                b_y_m: 0.66,
            }),
            last_applied_torque_nm: Vector3::new(5.0, 6.0, 7.0),
        };
        assert_eq!(snapshot_from_wire(&snapshot_to_wire(&s)), Ok(s));
        s.precompensator_previous_error_rad = [None; 3];
        s.last_reference = None;
        assert_eq!(snapshot_from_wire(&snapshot_to_wire(&s)), Ok(s));
        let mut lying = snapshot_to_wire(&s);
        lying.has_last_reference = true;
        assert_eq!(snapshot_from_wire(&lying), Err(Malformed));
    }
}
