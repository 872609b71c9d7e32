//! Forward kinematics of the whole manipulator, eq. (1)–(2), and its Jacobian.

use nalgebra::{Matrix3, Vector3};

use crate::math::sin_cos;

/// Joint-space radius r = l2 cos θ2 + l3 cos(θ2+θ3) and height above B, l1 − l2 sin θ2 − l3 sin(θ2+θ3),
/// of the tool in the arm's vertical plane.
#[inline]
pub fn arm_reach_and_height_m(link_lengths_m: &[f64; 3], q_rad: &Vector3<f64>) -> (f64, f64) {
    let [l1, l2, l3] = *link_lengths_m;
    let (s2, c2) = sin_cos(q_rad[1]);
    let (s23, c23) = sin_cos(q_rad[1] + q_rad[2]);
    (l2 * c2 + l3 * c23, l1 - l2 * s2 - l3 * s23)
}

/// End-effector position in the world frame, eq. (1), with θ = θ1 + φ (eq. 2) and z_B = 0.
#[inline]
pub fn world_from_tool_m(
    link_lengths_m: &[f64; 3],
    x_b_m: f64,
    y_b_m: f64,
    heading_rad: f64,
    q_rad: &Vector3<f64>,
) -> Vector3<f64> {
    let (reach, height) = arm_reach_and_height_m(link_lengths_m, q_rad);
    let (s, c) = sin_cos(q_rad[0] + heading_rad);
    Vector3::new(x_b_m + c * reach, y_b_m + s * reach, height)
}

/// ∂(x_E, y_E, z_E)/∂(θ1, θ2, θ3) at a fixed platform pose.
pub fn tool_jacobian_m_per_rad(
    link_lengths_m: &[f64; 3],
    heading_rad: f64,
    q_rad: &Vector3<f64>,
) -> Matrix3<f64> {
    let [_, l2, l3] = *link_lengths_m;
    let (s2, c2) = sin_cos(q_rad[1]);
    let (s23, c23) = sin_cos(q_rad[1] + q_rad[2]);
    let (s, c) = sin_cos(q_rad[0] + heading_rad);
    let reach = l2 * c2 + l3 * c23;
    let dreach_dq2 = -l2 * s2 - l3 * s23;
    let dreach_dq3 = -l3 * s23;
    let dz_dq2 = -l2 * c2 - l3 * c23;
    let dz_dq3 = -l3 * c23;
    Matrix3::new(
        -s * reach,
        c * dreach_dq2,
        c * dreach_dq3,
        c * reach,
        s * dreach_dq2,
        s * dreach_dq3,
        0.0,
        dz_dq2,
        dz_dq3,
    )
}

/// Arm angles (θ2, θ3) that put the tool at `reach_m` from the yaw axis and `height_m` above B,
/// by the two-link inverse kinematics. `elbow_up` picks the branch with the elbow above the
/// line from shoulder to tool. None when the point is out of reach.
pub fn arm_pitch_for(
    link_lengths_m: &[f64; 3],
    reach_m: f64,
    height_m: f64,
    elbow_up: bool,
) -> Option<(f64, f64)> {
    use crate::math::{acos, atan2, hypot};
    let [l1, l2, l3] = *link_lengths_m;
    // In the arm plane with "down" positive (θ2 > 0 lowers the arm), the tool sits at
    // (reach, l1 − height) from the shoulder.
    let drop = l1 - height_m;
    let dist = hypot(reach_m, drop);
    let cos_q3 = (dist * dist - l2 * l2 - l3 * l3) / (2.0 * l2 * l3);
    if !(-1.0..=1.0).contains(&cos_q3) {
        return None;
    }
    let q3_abs = acos(cos_q3);
    // Elbow up means the elbow is higher than the shoulder–tool line: link 3 bends down
    // relative to link 2, i.e. θ3 > 0 in the "down positive" convention.
    let q3 = if elbow_up { q3_abs } else { -q3_abs };
    let q2 = atan2(drop, reach_m) - atan2(l3 * crate::math::sin(q3), l2 + l3 * crate::math::cos(q3));
    Some((q2, q3))
}
