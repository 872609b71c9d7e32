//! Validation: every value of a scenario in its range, named by its dotted field and placed at its line.

use std::path::Path;

use super::*;
use crate::error::{Error, Result};

pub(super) struct Checker<'a> {
    pub(super) origin: &'a Path,
}

impl Checker<'_> {
    fn err(&self, field: &str, message: String) -> Error {
        Error::invalid(self.origin, field, message)
    }

    fn finite(&self, field: &str, v: f64) -> Result<f64> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be a finite number, got {v}")))
        }
    }

    fn positive(&self, field: &str, v: f64) -> Result<()> {
        if self.finite(field, v)? > 0.0 {
            Ok(())
        } else {
            Err(self.err(field, format!("must be positive, got {v}")))
        }
    }

    /// A period the simulation can keep exactly: a positive multiple of the arm period.
    fn multiple_of_arm_period(&self, field: &str, period_nanos: u64, arm_period_nanos: u64) -> Result<()> {
        if period_nanos == 0 || period_nanos % arm_period_nanos != 0 {
            return Err(self.err(
                field,
                format!("must be a positive multiple of timing.arm_period_nanos ({arm_period_nanos})"),
            ));
        }
        Ok(())
    }

    /// A value within the physically meaningful `[lo, hi]` (which also keeps every product
    /// the simulation forms of them finite: ARCHITECTURE.md, "Finite numbers").
    fn within(&self, field: &str, v: f64, lo: f64, hi: f64) -> Result<()> {
        if self.finite(field, v)? >= lo && v <= hi {
            Ok(())
        } else {
            Err(self.err(
                field,
                format!(
                    "must be between {} and {}, got {}",
                    readable(lo),
                    readable(hi),
                    readable(v)
                ),
            ))
        }
    }

    /// [`Checker::within`] for each element.
    fn within_each<const N: usize>(&self, field: &str, v: &[f64; N], lo: f64, hi: f64) -> Result<()> {
        for (i, x) in v.iter().enumerate() {
            self.within(&format!("{field}[{i}]"), *x, lo, hi)?;
        }
        Ok(())
    }
}

/// A bound as a reader writes it: plain from 0.001 to 10⁶, scientific beyond.
pub(super) fn readable(x: f64) -> String {
    if x == 0.0 || (1e-3..1e6).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// Positions in the world: a kilometre either way is far more than any shop floor.
pub(super) const WORLD_M: f64 = 1e3;
/// The smallest positive length, mass, gain or time accepted: below it the dynamics are
/// singular in all but name.
pub(super) const TINY: f64 = 1e-6;

/// Every field in a physically meaningful range, in file order: the first problem is the
/// one reported.
pub(super) fn validate(s: &Scenario, origin: &Path) -> Result<()> {
    let c = Checker { origin };
    validate_timing(&c, s)?;
    validate_task(&c, s)?;
    validate_plant(&c, s)?;
    validate_controllers(&c, s)?;
    validate_recording(&c, s)
}

/// Shortest arm period a scenario may ask for.
pub(crate) const MIN_ARM_PERIOD_NANOS: u64 = 10_000;

/// Most arm steps one run may take: about 15 s of simulation on one core and a 6 GB recording.
pub(crate) const MAX_ARM_STEPS: f64 = 1e7;

/// Periods, duration and epoch.
pub(super) fn validate_timing(c: &Checker, s: &Scenario) -> Result<()> {
    let t = &s.timing;
    c.positive("timing.duration_s", t.duration_s)?;
    // 10 µs to 1 s: finer steps than 100 kHz are no arm controller's, and a 1 ns step (a fuzz
    // finding) turned 20 s into 2·10¹⁰ steps, hours of simulation that looked like a hang.
    if !(MIN_ARM_PERIOD_NANOS..=1_000_000_000).contains(&t.arm_period_nanos) {
        return Err(c.err(
            "timing.arm_period_nanos",
            format!(
                "must be between {MIN_ARM_PERIOD_NANOS} and 1000000000, got {}",
                t.arm_period_nanos
            ),
        ));
    }
    c.multiple_of_arm_period(
        "timing.coordinator_period_nanos",
        t.coordinator_period_nanos,
        t.arm_period_nanos,
    )?;
    if t.epoch_nanos == 0 {
        return Err(c.err(
            "timing.epoch_nanos",
            "must not be 0 (Foxglove treats 0 as no time)".into(),
        ));
    }
    let steps = t.duration_s * 1e9 / t.arm_period_nanos as f64;
    if steps > MAX_ARM_STEPS {
        return Err(c.err(
            "timing.duration_s",
            format!("{steps:.3e} arm steps; a run may have at most {MAX_ARM_STEPS:e} (2.8 h at 1 kHz)"),
        ));
    }
    Ok(())
}

/// The trajectory's keys (its kind's only, the required ones present, each in range) and the
/// start pose.
pub(super) fn validate_task(c: &Checker, s: &Scenario) -> Result<()> {
    let t = &s.task;
    let kind = t.kind();
    for key in t.given() {
        if !kind.keys().contains(&key) {
            let owner = [
                TaskKind::Line,
                TaskKind::Circle,
                TaskKind::Waypoints,
                TaskKind::Samples,
            ]
            .into_iter()
            .find(|k| k.keys().contains(&key))
            .map_or("", TaskKind::name);
            return Err(c.err(
                &format!("task.{key}"),
                format!(
                    "is a key of a {owner}, not of a {} (whose keys are {})",
                    kind.name(),
                    kind.keys().join(", ")
                ),
            ));
        }
    }
    let required = |key: &str, present: bool| {
        if present {
            Ok(())
        } else {
            Err(c.err(&format!("task.{key}"), format!("a {} needs it", kind.name())))
        }
    };
    match kind {
        TaskKind::Line => {
            c.within_each("task.start_m", &t.start_m(), -WORLD_M, WORLD_M)?;
            c.within_each("task.goal_m", &t.goal_m(), -WORLD_M, WORLD_M)?;
            c.within("task.move_duration_s", t.move_duration_s(), 0.0, 1e7)?;
        }
        TaskKind::Circle => validate_circle(c, t, &required)?,
        TaskKind::Waypoints => validate_waypoints(c, t, &required)?,
        TaskKind::Samples => required("file", t.file.is_some())?,
    }
    c.within("initial.reach_m", s.initial.reach_m, TINY, 100.0)?;
    c.within("initial.arm_yaw_rad", s.initial.arm_yaw_rad, -100.0, 100.0)?;
    c.within("initial.heading_rad", s.initial.heading_rad, -100.0, 100.0)?;
    Ok(())
}

/// A circle's centre, radius, period, turns and start angle.
pub(super) fn validate_circle(
    c: &Checker,
    t: &Task,
    required: &dyn Fn(&str, bool) -> Result<()>,
) -> Result<()> {
    required("center_m", t.center_m.is_some())?;
    required("radius_m", t.radius_m.is_some())?;
    required("period_s", t.period_s.is_some())?;
    c.within_each(
        "task.center_m",
        &t.center_m.unwrap_or_default(),
        -WORLD_M,
        WORLD_M,
    )?;
    let radius_m = t.radius_m.unwrap_or_default();
    c.positive("task.radius_m", radius_m)?;
    c.within("task.radius_m", radius_m, TINY, WORLD_M)?;
    let period_s = c.finite("task.period_s", t.period_s.unwrap_or_default())?;
    if period_s.abs() < 1e-3 || period_s.abs() > 1e7 {
        return Err(c.err(
            "task.period_s",
            format!("must be 0.001 to 10⁷ s either way (negative turns clockwise), got {period_s}"),
        ));
    }
    let turns = t.turns.unwrap_or(1.0);
    c.positive("task.turns", turns)?;
    if turns * period_s.abs() > 1e7 {
        return Err(c.err("task.turns", format!("{turns} turns last more than 10⁷ s")));
    }
    c.within(
        "task.start_angle_rad",
        t.start_angle_rad.unwrap_or(0.0),
        -100.0,
        100.0,
    )?;
    Ok(())
}

/// A waypoint path's points (at least two, no two equal in a row), speed, corner radius and
/// duration.
pub(super) fn validate_waypoints(
    c: &Checker,
    t: &Task,
    required: &dyn Fn(&str, bool) -> Result<()>,
) -> Result<()> {
    required("points_m", t.points_m.is_some())?;
    required("speed_mps", t.speed_mps.is_some())?;
    let points = t.points_m.as_deref().unwrap_or_default();
    if points.len() < 2 {
        return Err(c.err(
            "task.points_m",
            format!("has {} point(s); a path needs at least 2", points.len()),
        ));
    }
    for (k, p) in points.iter().enumerate() {
        c.within_each(&format!("task.points_m[{k}]"), p, -WORLD_M, WORLD_M)?;
        if k > 0 && points[k - 1] == *p {
            return Err(c.err(
                &format!("task.points_m[{k}]"),
                format!("{p:?} equals the point before it (two equal consecutive waypoints)"),
            ));
        }
    }
    let speed_mps = t.speed_mps.unwrap_or_default();
    c.positive("task.speed_mps", speed_mps)?;
    c.within("task.speed_mps", speed_mps, TINY, 1e3)?;
    c.within(
        "task.corner_radius_m",
        t.corner_radius_m.unwrap_or(0.0),
        0.0,
        WORLD_M,
    )?;
    let length_m: f64 = points
        .windows(2)
        .map(|w| crate::model::trajectory::norm_m(std::array::from_fn(|i| w[1][i] - w[0][i])))
        .sum();
    if length_m / speed_mps > 1e7 {
        return Err(c.err(
            "task.speed_mps",
            "the path lasts more than 10⁷ s at this speed".into(),
        ));
    }
    Ok(())
}

/// The arm's and the platform's physical parameters.
pub(super) fn validate_plant(c: &Checker, s: &Scenario) -> Result<()> {
    let a = &s.arm;
    // Ranges wide enough for any arm a lab builds (links of 1 mm to 100 m, masses of 1 mg
    // to 100 t), narrow enough that M(q), its inverse and the torques stay finite.
    c.within_each("arm.link_lengths_m", &a.link_lengths_m, 1e-3, 100.0)?;
    c.within_each("arm.link_masses_kg", &a.link_masses_kg, TINY, 1e5)?;
    c.within("arm.link1_radius_m", a.link1_radius_m, 1e-4, 10.0)?;
    c.within_each(
        "arm.viscous_friction_nms_per_rad",
        &a.viscous_friction_nms_per_rad,
        0.0,
        1e4,
    )?;
    c.within_each("arm.coulomb_friction_nm", &a.coulomb_friction_nm, 0.0, 1e4)?;
    c.within(
        "arm.coulomb_smoothing_rad_per_s",
        a.coulomb_smoothing_rad_per_s,
        TINY,
        1e3,
    )?;
    c.within("arm.gravity_mps2", a.gravity_mps2, 0.0, 100.0)?;
    c.within("arm.payload_kg", a.payload_kg, 0.0, 1e5)?;
    c.within(
        "arm.plant_viscous_friction_factor",
        a.plant_viscous_friction_factor,
        0.0,
        1e3,
    )?;
    if let Some(coulomb) = &a.plant_coulomb_friction_nm {
        c.within_each("arm.plant_coulomb_friction_nm", coulomb, 0.0, 1e4)?;
    }
    let p = &s.platform;
    c.within("platform.wheel_radius_m", p.wheel_radius_m, 1e-3, 10.0)?;
    c.within("platform.half_track_m", p.half_track_m, 1e-3, 100.0)?;
    // B must lie off the axle: steering it divides by d (its sideways motion is ω d), so
    // d = 0 made the run NaN at its first step. 1 mm, like the other lengths here.
    c.within(
        "platform.control_point_offset_m",
        p.control_point_offset_m,
        1e-3,
        100.0,
    )?;
    c.within(
        "platform.wheel_speed_limit_rad_per_s",
        p.wheel_speed_limit_rad_per_s,
        TINY,
        1e4,
    )?;
    Ok(())
}

/// PID, precompensator, platform controller, network, metrics, coordination.
pub(super) fn validate_controllers(c: &Checker, s: &Scenario) -> Result<()> {
    // Poles from 1 mrad/s to 10⁴ rad/s: the arm period (≥ 1 ns) resolves them all.
    c.within("pid.beta_rad_per_s", s.pid.beta_rad_per_s, 1e-3, 1e4)?;
    if c.finite("pid.pole_ratio", s.pid.pole_ratio)? <= 1.0 {
        return Err(c.err(
            "pid.pole_ratio",
            format!("must be greater than 1 (eq. 27), got {}", s.pid.pole_ratio),
        ));
    }
    c.within("pid.pole_ratio", s.pid.pole_ratio, 1.0, 1e3)?;
    c.within_each("pid.torque_limit_nm", &s.pid.torque_limit_nm, TINY, 1e6)?;
    let pc = &s.precompensator;
    c.within_each("precompensator.error_scale_rad", &pc.error_scale_rad, TINY, 1e3)?;
    c.within_each(
        "precompensator.delta_error_scale_rad",
        &pc.delta_error_scale_rad,
        TINY,
        1e3,
    )?;
    c.within_each("precompensator.output_scale_rad", &pc.output_scale_rad, 0.0, 1e3)?;
    let pl = &s.platform_controller;
    let n = &s.network;
    // Learning rates reach down to 1e-9 (the default floor of the adaptive rate).
    for (field, v, lo, hi) in [
        ("platform_controller.reach_time_s", pl.reach_time_s, TINY, 1e6),
        (
            "platform_controller.steering_time_s",
            pl.steering_time_s,
            TINY,
            1e6,
        ),
        ("platform_controller.max_speed_mps", pl.max_speed_mps, TINY, 1e3),
        ("network.learning_rate", n.learning_rate, 1e-15, 1e6),
        ("network.rate_increase", n.rate_increase, TINY, 1e3),
        ("network.rate_decrease", n.rate_decrease, TINY, 1e3),
        ("network.rate_min", n.rate_min, 1e-15, 1e6),
        ("network.rate_max", n.rate_max, 1e-15, 1e6),
    ] {
        c.within(field, v, lo, hi)?;
    }
    if n.rate_min > n.rate_max {
        return Err(c.err(
            "network.rate_min",
            format!("must not exceed network.rate_max ({})", n.rate_max),
        ));
    }
    c.within("network.tolerance_m", n.tolerance_m, 0.0, 1.0)?;
    c.within("network.lm_damping", n.lm_damping, 0.0, 1e12)?;
    c.within("metrics.settle_s", s.metrics.settle_s, 0.0, 1e7)?;
    let limit_m = s.metrics.max_error_after_settle_m;
    if !(limit_m.is_finite() && limit_m > 0.0 && limit_m <= 1e3) {
        return Err(c.err(
            "metrics.max_error_after_settle_m",
            format!("must be positive, finite and at most 1000 (metres), got {limit_m}"),
        ));
    }
    c.within_each(
        "coordination.arm_step_rad",
        &s.coordination.arm_step_rad,
        -100.0,
        100.0,
    )?;
    c.within(
        "coordination.arm_step_time_s",
        s.coordination.arm_step_time_s,
        0.0,
        1e7,
    )?;
    Ok(())
}

/// What shapes the file's bytes.
pub(super) fn validate_recording(c: &Checker, s: &Scenario) -> Result<()> {
    let r = &s.recording;
    if r.arm_steps_per_message == 0 || r.arm_steps_per_message > 100_000 {
        return Err(c.err(
            "recording.arm_steps_per_message",
            format!("must be 1 to 100000, got {}", r.arm_steps_per_message),
        ));
    }
    for (field, v) in [
        ("recording.visual_period_nanos", r.visual_period_nanos),
        ("recording.scene_period_nanos", r.scene_period_nanos),
        ("recording.path_sample_period_nanos", r.path_sample_period_nanos),
        ("recording.snapshot_period_nanos", r.snapshot_period_nanos),
        ("recording.chunk_period_nanos", r.chunk_period_nanos),
    ] {
        c.multiple_of_arm_period(field, v, s.timing.arm_period_nanos)?;
    }
    if r.path_max_poses == 0 {
        return Err(c.err("recording.path_max_poses", "must be at least 1".into()));
    }
    if !(-7..=19).contains(&r.zstd_level) {
        return Err(c.err(
            "recording.zstd_level",
            format!("must be -7 to 19, got {}", r.zstd_level),
        ));
    }
    Ok(())
}

/// The start posture exists: the arm reaches X_E(0) at the start reach.
pub(super) fn validate_reach(c: &Checker, loaded: &LoadedScenario) -> Result<()> {
    let s = &loaded.scenario;
    let height = loaded.trajectory().position_m(0.0)[2];
    if crate::model::kinematics::arm_pitch_for(
        &s.arm.link_lengths_m,
        s.initial.reach_m,
        height,
        s.initial.elbow_up,
    )
    .is_none()
    {
        return Err(c.err(
            "initial.reach_m",
            format!(
                "the arm cannot reach {} m out at height {height} m with links {:?}",
                s.initial.reach_m, s.arm.link_lengths_m
            ),
        ));
    }
    Ok(())
}

/// Refuses a trajectory the platform and arm cannot follow (issue 20), with the numbers:
/// a path that outruns the platform's speed plus what the arm's reach can add, or a height
/// the arm cannot reach. A path that is only demanding (tight curves the platform cannot
/// follow, so the arm takes them) runs. Modes without the network do not track the task.
pub(super) fn check_feasible(loaded: &LoadedScenario) -> Result<()> {
    let s = &loaded.scenario;
    // The line keeps its behaviour (issue 20: "today's task, unchanged"): one too fast to
    // follow runs and is reported as not tracking (exit 1), as it always was.
    if !s.coordination.mode.has_network() || s.task.kind() == TaskKind::Line {
        return Ok(());
    }
    let c = Checker {
        origin: &loaded.origin,
    };
    let trajectory = loaded.trajectory();
    let field = match s.task.kind() {
        TaskKind::Line => "task.move_duration_s",
        TaskKind::Circle => "task.period_s",
        TaskKind::Waypoints => "task.speed_mps",
        TaskKind::Samples => "task.file",
    };
    let [l1, l2, l3] = s.arm.link_lengths_m;
    let (low_m, high_m) = trajectory.height_range_m();
    let (floor_m, ceiling_m) = (l1 - (l2 + l3), l1 + (l2 + l3));
    if low_m <= floor_m || high_m >= ceiling_m {
        let (which, z) = if low_m <= floor_m {
            ("lowest", low_m)
        } else {
            ("highest", high_m)
        };
        return Err(c.err(
            field,
            format!(
                "the path's {which} point is at z = {z:.4} m; the arm (shoulder at {l1} m, links {l2} + {l3} m) reaches only between {floor_m:.4} and {ceiling_m:.4} m"
            ),
        ));
    }
    // The platform carries B at most max_speed_mps; the tool stays within the arm's reach
    // of B, so over a window it can gain at most twice the reach on B.
    let speed_mps = s.platform_controller.max_speed_mps;
    let reach_m = l2 + l3;
    if let Some((t0_s, window_s, distance_m)) = trajectory.outruns(speed_mps, 2.0 * reach_m) {
        return Err(c.err(
            field,
            format!(
                "the tool moves {distance_m:.3} m in {window_s:.3} s from t = {t0_s:.3} s ({:.3} m/s); the platform carries B at most {speed_mps} m/s (platform_controller.max_speed_mps: {:.3} m then) and the arm's reach adds at most 2 × {reach_m} m",
                distance_m / window_s,
                speed_mps * window_s
            ),
        ));
    }
    Ok(())
}

/// A validation error of the file `path` (text `text`) with the line of its field, so that a
/// refusal reads `file:line:column: field: why`; other errors as they are.
pub(crate) fn at_line(e: Error, path: &Path, text: &str) -> Error {
    match e {
        Error::Invalid {
            path: p,
            field,
            message,
        } if p == path => match locate_field(text, &field) {
            Some((line, column)) => Error::Parse {
                path: p,
                line,
                column,
                message: format!("{field}: {message}"),
            },
            None => Error::Invalid {
                path: p,
                field,
                message,
            },
        },
        e => e,
    }
}

/// Where a dotted field (`task.points_m[2]`, `network.form`) is written in a TOML text:
/// 1-based line and column of its key, or of its section when the key is not written there
/// (a default the validation refused). `None` when neither is in the text.
pub(crate) fn locate_field(text: &str, field: &str) -> Option<(usize, usize)> {
    let doc = toml_edit::ImDocument::parse(text).ok()?;
    let path: Vec<&str> = field.split('.').collect();
    let mut table: &dyn toml_edit::TableLike = doc.as_table();
    let mut found: Option<std::ops::Range<usize>> = None;
    for part in path {
        let name = part.split('[').next().unwrap_or(part);
        let Some(key) = table.key(name) else { break };
        found = key.span().or(found);
        match table.get(name) {
            Some(item) => match item.as_table_like() {
                Some(t) => {
                    if let Some(span) = item.span() {
                        found = Some(span);
                    }
                    table = t;
                }
                None => break,
            },
            None => break,
        }
    }
    found.map(|span| crate::error::line_column(text, span.start))
}
