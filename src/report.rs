//! Human-readable text for a run summary.

use std::fmt;

use crate::sim::{ErrorStats, RunSummary};

fn stats_line(f: &mut fmt::Formatter<'_>, label: &str, e: &ErrorStats) -> fmt::Result {
    let [rx, ry, rz] = e.rms_axis_m();
    let [mx, my, mz] = e.max_axis_m;
    writeln!(f,
        "  {label:<22} RMS {:>8.4} mm (x {:.4}, y {:.4}, z {:.4})   max {:>8.4} mm (x {:.4}, y {:.4}, z {:.4})",
        e.rms_m() * 1e3,
        rx * 1e3,
        ry * 1e3,
        rz * 1e3,
        e.max_m * 1e3,
        mx * 1e3,
        my * 1e3,
        mz * 1e3
    )?;
    Ok(())
}

/// A run summary under its scenario's name, as `mm-record` prints it (its `Display`).
pub struct SummaryText<'a> {
    /// The scenario's name.
    pub name: &'a str,
    /// The run.
    pub summary: &'a RunSummary,
}

impl fmt::Display for SummaryText<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (name, r) = (self.name, self.summary);
        writeln!(
            f,
            "scenario {name}: {:.3} s simulated, {} arm steps, {} coordinator steps",
            r.duration_s, r.arm_steps, r.coordinator_steps
        )?;
        f.write_str("end-effector error\n")?;
        stats_line(f, "whole run", &r.whole_run)?;
        stats_line(f, &format!("after {:.1} s", r.settle_s), &r.after_settle)?;
        writeln!(
            f,
            "network: {} iterations, worst residual {:.3e} m",
            r.network_iterations, r.network_max_residual_m
        )?;
        writeln!(
            f,
            "control effort (∫τ²dt): {:.3} {:.3} {:.3} N²m²s; saturated steps {:?} ({:?} after {:.1} s)",
            r.control_effort_nm2s[0],
            r.control_effort_nm2s[1],
            r.control_effort_nm2s[2],
            r.saturated_steps,
            r.saturated_steps_after_settle,
            r.settle_s
        )?;
        writeln!(
            f,
            "arm range [rad]: θ1 {:.3}..{:.3}, θ2 {:.3}..{:.3}, θ3 {:.3}..{:.3}",
            r.arm_q_min_rad[0],
            r.arm_q_max_rad[0],
            r.arm_q_min_rad[1],
            r.arm_q_max_rad[1],
            r.arm_q_min_rad[2],
            r.arm_q_max_rad[2]
        )?;
        let c = &r.closest_reach;
        writeln!(
            f,
            "arm reach: closest to its limits at t = {:.3} s, {:.4} m from {} (shoulder to tool {:.4} m)",
            c.time_nanos as f64 * 1e-9,
            c.margin_m,
            if c.stretched { "full stretch" } else { "folding" },
            c.shoulder_to_tool_m
        )?;
        writeln!(
            f,
            "platform: path {:.3} m, B ends at ({:.4}, {:.4}); tool ends at ({:.4}, {:.4}, {:.4})",
            r.platform_path_length_m,
            r.final_platform_b_m[0],
            r.final_platform_b_m[1],
            r.final_tool_world_m[0],
            r.final_tool_world_m[1],
            r.final_tool_world_m[2]
        )?;
        if let Some(lost) = &r.lost_track {
            writeln!(
                f,
                "NOT TRACKING: the tool error reached {:.3} mm at t = {:.3} s (step {}), past metrics.max_error_after_settle_m = {:.3} mm; worst after {:.1} s {:.3} mm",
                lost.error_m * 1e3,
                lost.time_nanos as f64 * 1e-9,
                lost.step,
                lost.limit_m * 1e3,
                r.settle_s,
                r.after_settle.max_m * 1e3
            )?;
        }
        Ok(())
    }
}
