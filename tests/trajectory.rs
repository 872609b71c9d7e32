#![allow(clippy::disallowed_methods)] // independent derivations use std's libm on purpose: compared within tolerances, not bits
//! Trajectory kinds (issue 20): each kind's velocity and acceleration are the finite
//! differences of its position, corners are arcs tangent to both segments, a sampled path
//! passes through its rows and the shipped paths are their formulas, a sampled path travels
//! inside its recording, and every bad `[task]` is one line naming the file, line and field.

use mm::math::Bounded;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use mm::model::trajectory::{Circle, Samples, Waypoints};
use mm::model::Trajectory;
use mm::scenario::{LoadedScenario, RuleOverrides, SampledPath};

fn fixtures() -> PathBuf {
    common::fixtures()
}

fn scratch(test: &str) -> PathBuf {
    common::scratch("trajectory", test)
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Central differences of position (velocity) and velocity (acceleration) against the
/// analytic values, at `times` (none within h of a kink).
fn check_derivatives(t: &Trajectory, times: &[f64], tolerance: f64) {
    let h = 1e-5;
    for &ts in times {
        let m = t.motion(ts);
        assert_eq!(m.position_m, t.position_m(ts), "t = {ts}");
        let (p0, p1) = (t.position_m(ts - h), t.position_m(ts + h));
        let fd_v: [f64; 3] = std::array::from_fn(|i| (p1[i] - p0[i]) / (2.0 * h));
        let (v0, v1) = (t.motion(ts - h).velocity_mps, t.motion(ts + h).velocity_mps);
        let fd_a: [f64; 3] = std::array::from_fn(|i| (v1[i] - v0[i]) / (2.0 * h));
        let scale_v = norm(m.velocity_mps).at_least(1e-3);
        let scale_a = norm(m.acceleration_mps2).at_least(1e-2);
        assert!(
            norm(sub(fd_v, m.velocity_mps)) <= tolerance * scale_v,
            "velocity at {ts}: {fd_v:?} vs {:?}",
            m.velocity_mps
        );
        assert!(
            norm(sub(fd_a, m.acceleration_mps2)) <= tolerance * scale_a,
            "acceleration at {ts}: {fd_a:?} vs {:?}",
            m.acceleration_mps2
        );
    }
}

fn loaded(path: &Path) -> LoadedScenario {
    LoadedScenario::load(path, &RuleOverrides::default()).unwrap()
}

#[test]
fn a_circle_is_its_formula_and_its_derivatives() {
    // Clockwise (negative period), a turn and a half from 30°.
    let c = Circle::new([1.0, -2.0, 0.4], 0.7, -8.0, 1.5, 0.5);
    let t = Trajectory::Circle(c);
    assert_eq!(t.end_s(), 12.0);
    for k in 0..=24 {
        let ts = 0.5 * k as f64;
        let a = 0.5 - 2.0 * std::f64::consts::PI / 8.0 * ts;
        let p = t.position_m(ts);
        let want = [1.0 + 0.7 * a.cos(), -2.0 + 0.7 * a.sin(), 0.4];
        assert!(norm(sub(p, want)) < 1e-12, "t = {ts}: {p:?} vs {want:?}");
    }
    check_derivatives(&t, &[0.3, 2.0, 5.55, 11.9], 1e-6);
    // The speed is 2π r / |period|, and the tool then holds where the turns ended.
    let speed = norm(t.motion(3.0).velocity_mps);
    assert!((speed - 2.0 * std::f64::consts::PI * 0.7 / 8.0).abs() < 1e-12);
    assert_eq!(t.position_m(12.0), t.position_m(50.0));
    assert_eq!(t.motion(13.0).velocity_mps, [0.0; 3]);
}

#[test]
fn waypoint_corners_are_arcs_tangent_to_both_segments() {
    // A square of 2 m sides with 0.2 m corners, as fixtures/scenarios/square.toml.
    let points = [
        [3.5, 1.0, 0.3],
        [4.0, 1.0, 0.3],
        [4.0, 3.0, 0.3],
        [2.0, 3.0, 0.3],
        [2.0, 1.0, 0.3],
        [3.5, 1.0, 0.3],
    ];
    let (speed, r) = (0.3, 0.2);
    let w = Waypoints::new(&points, speed, r).unwrap();
    // Each 90° corner trades 2 r of straight line for a quarter circle.
    let length = 0.5 + 2.0 + 2.0 + 2.0 + 1.5 - 4.0 * (2.0 * r - std::f64::consts::FRAC_PI_2 * r);
    assert!(
        (w.length_m() - length).abs() < 1e-12,
        "{} vs {length}",
        w.length_m()
    );
    let t = Trajectory::Waypoints(w);
    let end = t.end_s();
    // The velocity is continuous everywhere, and of constant magnitude.
    let n = 20_000;
    let mut previous = t.motion(0.0).velocity_mps;
    for k in 1..n {
        let v = t.motion(end * k as f64 / n as f64).velocity_mps;
        assert!((norm(v) - speed).abs() < 1e-12);
        assert!(norm(sub(v, previous)) < 0.01, "velocity jumps at step {k}");
        previous = v;
    }
    // The path passes the corner (4, 1) at r (√2 − 1) at its closest, on the inside.
    let closest = (0..n)
        .map(|k| norm(sub(t.position_m(end * k as f64 / n as f64), [4.0, 1.0, 0.3])))
        .fold(f64::INFINITY, mm::math::min);
    assert!((closest - r * (2f64.sqrt() - 1.0)).abs() < 1e-4, "{closest}");
    // Derivatives inside a segment and inside the first arc (it runs from 0.3 m to 0.614 m).
    check_derivatives(&t, &[0.5, 1.5, 1.9, 5.0, end - 0.5], 1e-6);
    assert_eq!(t.position_m(end + 1.0), [3.5, 1.0, 0.3]);
    // Straight stretches are affine (the ramps keep the clock), arcs are not.
    assert!(t.is_affine_over(0.1, 0.2));
    assert!(!t.is_affine_over(1.5, 1.52));
}

#[test]
fn corners_that_cannot_be_rounded_are_refused_with_the_numbers() {
    let e = Waypoints::new(&[[0.0, 0.0, 0.3], [1.0, 0.0, 0.3], [1.0, 0.3, 0.3]], 0.3, 0.2).unwrap_err();
    assert_eq!(e.waypoint, 1);
    assert!(e.message.contains("more than half the shorter"), "{}", e.message);
    let e = Waypoints::new(&[[0.0, 0.0, 0.3], [1.0, 0.0, 0.3], [0.0, 0.0, 0.3]], 0.3, 0.1).unwrap_err();
    assert!(e.message.contains("reverses"), "{}", e.message);
}

/// The figure-eight's formula, as tools/make-paths.py writes it.
fn figure_eight(t: f64) -> [f64; 3] {
    let ramp_s = 2.0;
    let total_s = 20.0;
    let ramp =
        |s: f64| s / 2.0 - ramp_s * (std::f64::consts::PI * s / ramp_s).sin() / (2.0 * std::f64::consts::PI);
    let cruise = total_s - ramp_s;
    let g = if t < ramp_s {
        ramp(t)
    } else if t > total_s - ramp_s {
        cruise - ramp(total_s - t)
    } else {
        ramp_s / 2.0 + (t - ramp_s)
    };
    let a = 2.0 * std::f64::consts::PI * g / cruise;
    [3.0 + a.sin(), 2.0 + 0.5 * (2.0 * a).sin(), 0.35]
}

#[test]
fn a_sampled_path_passes_through_its_rows_and_the_fixture_is_its_formula() {
    let path = fixtures().join("paths/figure-eight.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let sampled = SampledPath::parse(text, path).unwrap();
    let (times, points) = sampled.spline.rows();
    assert_eq!(times.len(), 401);
    for (t, p) in times.iter().zip(points) {
        // The committed rows are the formula (a hand edit shows here).
        assert!(norm(sub(*p, figure_eight(*t))) < 1e-12, "row at {t}");
    }
    let t = Trajectory::Samples(sampled.spline.clone());
    for (ts, p) in times.iter().zip(points).take(400) {
        assert!(norm(sub(t.position_m(*ts), *p)) < 1e-12, "through row {ts}");
    }
    // Between rows the spline follows the curve it sampled to well under a micrometre.
    let worst = (0..4000)
        .map(|k| {
            let ts = 0.005 * k as f64 + 0.0025;
            norm(sub(t.position_m(ts), figure_eight(ts)))
        })
        .fold(0.0, mm::math::max);
    assert!(worst < 1e-6, "spline error {worst} m");
    check_derivatives(&t, &[0.51, 3.333, 10.02, 17.7], 1e-5);
    // A cubic through 4 points of a cubic is that cubic: the spline of x = t³ (natural ends
    // differ, so only the interior agrees well) stays close.
    let cubic = Samples::new(
        &[0.0, 1.0, 2.0, 3.0],
        &[[0.0; 3], [1.0, 0.0, 0.0], [8.0, 0.0, 0.0], [27.0, 0.0, 0.0]],
    );
    let c = Trajectory::Samples(cubic);
    assert_eq!(c.position_m(2.0), [8.0, 0.0, 0.0]);
    assert_eq!(c.end_s(), 3.0);
}

#[test]
fn the_shipped_trajectory_scenarios_start_the_tool_on_the_path_and_draw_it_whole() {
    for name in ["circle", "square", "figure-eight", "spiral"] {
        let l = loaded(&fixtures().join(format!("scenarios/{name}.toml")));
        let t = l.trajectory();
        let (arm, platform) = mm::sim::initial_state(&l);
        let (bx, by) = l.scenario.platform.control_point_m(&platform);
        let tool = mm::model::kinematics::world_from_tool_m(
            &l.scenario.arm.link_lengths_m,
            bx,
            by,
            platform.heading_rad,
            &arm.q_rad,
        );
        assert!(norm(sub(tool.into(), t.position_m(0.0))) < 1e-12, "{name}");
        let drawn = t.drawn_m();
        assert!(
            drawn.len() > 2 && drawn.len() <= mm::model::trajectory::MAX_DRAWN_POINTS,
            "{name}"
        );
        assert!(norm(sub(drawn[0], t.position_m(0.0))) < 1e-9, "{name}");
        assert!(
            norm(sub(*drawn.last().unwrap(), t.position_m(t.end_s()))) < 1e-9,
            "{name}"
        );
    }
}

fn record(scenario: &Path, out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mm-record"))
        .arg("--scenario")
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// A sampled path is stored in its recording: replay needs nothing else, even once the CSV
/// is gone.
#[test]
fn a_sampled_path_travels_inside_its_recording() {
    let dir = scratch("embedded");
    let csv = std::fs::read_to_string(fixtures().join("paths/spiral.csv")).unwrap();
    std::fs::write(dir.join("path.csv"), &csv).unwrap();
    std::fs::write(
        dir.join("s.toml"),
        "name = \"embedded\"\n[timing]\nduration_s = 0.3\n[task]\nkind = \"samples\"\nfile = \"path.csv\"\n",
    )
    .unwrap();
    let out = dir.join("s.mcap");
    let _ = std::fs::remove_file(&out);
    let o = record(&dir.join("s.toml"), &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_file(dir.join("path.csv")).unwrap();
    let embedded = mm::read::load_embedded(std::fs::File::open(&out).unwrap(), &out).unwrap();
    assert_eq!(embedded.samples.as_ref().unwrap().text, csv);
    let o = Command::new(env!("CARGO_BIN_EXE_mm-replay"))
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Exit 2, one line on stderr that starts with `file:line:` and names `field`, and no
/// recording written.
fn assert_refused(scenario_text: &str, extra: Option<(&str, &str)>, want: &[&str], test: &str) {
    let dir = scratch(test);
    if let Some((name, text)) = extra {
        std::fs::write(dir.join(name), text).unwrap();
    }
    let scenario = dir.join("s.toml");
    std::fs::write(&scenario, scenario_text).unwrap();
    let out = dir.join("s.mcap");
    let _ = std::fs::remove_file(&out);
    let o = record(&scenario, &out);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "{test}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{test}: {err}");
    assert!(!err.contains("panicked"), "{test}: {err}");
    for w in want {
        assert!(err.contains(w), "{test}: wants {w:?} in {err}");
    }
    assert!(!out.exists(), "{test}: a recording was written");
}

#[test]
fn bad_tasks_are_one_line_naming_the_file_line_and_field() {
    let circle = "[task]\nkind = \"circle\"\ncenter_m = [3.0, 2.0, 0.35]\n";
    for (test, text, want) in [
        ("unknown-kind", "[task]\nkind = \"spiral\"\n".to_string(), vec!["s.toml:2:", "unknown variant"]),
        (
            "other-kind-key",
            "[task]\nstart_m = [1.0, 1.0, 0.2]\nradius_m = 1.0\n".to_string(),
            vec!["s.toml:3:", "task.radius_m", "a key of a circle, not of a line"],
        ),
        (
            "one-waypoint",
            "[task]\nkind = \"waypoints\"\nspeed_mps = 0.3\npoints_m = [[1.0, 1.0, 0.3]]\n".to_string(),
            vec!["s.toml:4:", "task.points_m", "at least 2"],
        ),
        (
            "equal-waypoints",
            "[task]\nkind = \"waypoints\"\nspeed_mps = 0.3\npoints_m = [[1.0, 1.0, 0.3], [1.0, 1.0, 0.3]]\n".to_string(),
            vec!["s.toml:4:", "task.points_m[1]", "equal consecutive"],
        ),
        (
            "zero-radius",
            format!("{circle}radius_m = 0.0\nperiod_s = 20.0\n"),
            vec!["s.toml:4:", "task.radius_m", "positive"],
        ),
        (
            "zero-period",
            format!("{circle}radius_m = 1.0\nperiod_s = 0.0\n"),
            vec!["s.toml:5:", "task.period_s"],
        ),
        (
            "no-turns",
            format!("{circle}radius_m = 1.0\nperiod_s = 20.0\nturns = -1.0\n"),
            vec!["s.toml:6:", "task.turns", "positive"],
        ),
        (
            "corner-too-big",
            "[task]\nkind = \"waypoints\"\nspeed_mps = 0.3\npoints_m = [[1.0, 1.0, 0.3], [2.0, 1.0, 0.3], [2.0, 1.5, 0.3]]\ncorner_radius_m = 0.3\n".to_string(),
            vec!["s.toml:5:", "task.corner_radius_m", "half the shorter"],
        ),
        (
            "too-fast",
            format!("{circle}radius_m = 3.0\nperiod_s = 6.0\n"),
            vec!["s.toml:5:", "task.period_s", "platform_controller.max_speed_mps"],
        ),
        (
            "too-high",
            "[task]\nkind = \"waypoints\"\nspeed_mps = 0.3\npoints_m = [[1.0, 1.0, 0.3], [2.0, 1.0, 1.2]]\n".to_string(),
            vec!["s.toml:3:", "task.speed_mps", "reaches only between"],
        ),
    ] {
        let want: Vec<&str> = want.to_vec();
        assert_refused(&text, None, &want, test);
    }
}

#[test]
fn bad_sampled_paths_are_one_line_naming_the_csv_line_and_column() {
    let scenario = "[task]\nkind = \"samples\"\nfile = \"p.csv\"\n";
    let header = "t_s,x_m,y_m,z_m\n";
    let rows = "0.0,1,1,0.3\n1.0,1.1,1,0.3\n2.0,1.2,1,0.3\n3.0,1.3,1,0.3\n";
    for (test, csv, want) in [
        (
            "not-increasing",
            format!("{header}0.0,1,1,0.3\n1.0,1.1,1,0.3\n1.0,1.2,1,0.3\n3.0,1.3,1,0.3\n"),
            vec!["p.csv:4:1:", "t_s", "does not increase"],
        ),
        (
            "non-finite",
            format!("{header}0.0,1,1,0.3\n1.0,NaN,1,0.3\n2.0,1.2,1,0.3\n3.0,1.3,1,0.3\n"),
            vec!["p.csv:3:", "x_m", "finite"],
        ),
        (
            "missing-column",
            "t_s,x_m,y_m\n0,1,1\n".to_string(),
            vec!["p.csv:1:", "no column `z_m`"],
        ),
        (
            "three-rows",
            format!("{header}0.0,1,1,0.3\n1.0,1.1,1,0.3\n2.0,1.2,1,0.3\n"),
            vec!["p.csv:1:", "at least 4"],
        ),
        (
            "not-a-number",
            format!("{header}{rows}4.0,x,1,0.3\n"),
            vec!["p.csv:6:", "x_m", "not a number"],
        ),
    ] {
        assert_refused(scenario, Some(("p.csv", &csv)), &want, test);
    }
    // Over the 16 MiB text cap.
    let big = format!("{header}{}", "0.0,1,1,0.3\n".repeat((16 << 20) / 12 + 1));
    assert_refused(
        scenario,
        Some(("p.csv", &big)),
        &["p.csv", "16777216 bytes"],
        "too-big",
    );
    // A missing file names the scenario's field.
    assert_refused(
        scenario,
        None,
        &["s.toml:3:", "task.file", "cannot read sampled path"],
        "missing-file",
    );
}

mod common;
