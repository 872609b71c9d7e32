//! `mm-diff` (issue 23): two runs lined up by controller step, checked against a second
//! derivation of the same differences from `mm-export`'s CSV tables.

// The second derivation uses std's f64::max on exact values (no CPU dependence in question).
#![allow(clippy::disallowed_methods)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use common::bin;

fn record(name: &str, args: &[&str]) -> PathBuf {
    let dir = common::scratch("diff", "recordings");
    let file = dir.join(format!("{name}.mcap"));
    let o = bin("mm-record")
        .arg("--out")
        .arg(&file)
        .arg("--force")
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    file
}

/// The default run, and the same with the evolved precompensator.
fn runs() -> &'static (PathBuf, PathBuf) {
    static RUNS: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    RUNS.get_or_init(|| {
        let evolved = common::fixtures().join("rulebases/precompensator-evolved.fcl");
        (
            record("default", &[]),
            record("evolved", &["--rules-arm", evolved.to_str().unwrap()]),
        )
    })
}

fn diff(a: &Path, b: &Path, args: &[&str]) -> Output {
    bin("mm-diff").arg(a).arg(b).args(args).output().unwrap()
}

/// A channel's entry in a report.
fn channel<'r>(report: &'r serde_json::Value, topic: &str) -> &'r serde_json::Value {
    report["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["topic"] == topic)
        .unwrap_or_else(|| panic!("no {topic} in {report:#}"))
}

fn json(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&o.stderr)))
}

#[test]
fn a_run_and_its_rerun_are_identical_and_exit_0() {
    let (a, _) = runs();
    let again = record("again", &[]);
    let o = diff(a, &again, &["--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stdout));
    let r = json(&o);
    assert_eq!(r["identical"], true);
    let pid = channel(&r, "/arm/pid/output");
    assert_eq!(pid["steps_compared"], 20_000);
    assert_eq!(pid["steps_differing"], 0);
    assert_eq!(r["better_after_settle"], "same");
}

/// The rows of an exported CSV table: its header and each row's cells.
fn table(dir: &Path, file: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(dir.join(file)).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(str::to_string).collect();
    (
        header,
        lines
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect(),
    )
}

#[test]
fn another_rule_base_differs_where_the_exported_tables_say_and_exit_1() {
    let (a, b) = runs();
    let o = diff(a, b, &["--json"]);
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stderr));
    let r = json(&o);
    assert_eq!(r["identical"], false);
    // The second derivation: both runs exported, row by row.
    let dir = common::fresh_scratch("diff", "tables");
    for (run, name) in [(a, "a"), (b, "b")] {
        let o = bin("mm-export")
            .arg(run)
            .args(["--to", "csv", "--topics", "/arm/pid/output", "--out"])
            .arg(dir.join(name))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (header, rows_a) = table(&dir.join("a"), "arm.pid.output.csv");
    let (_, rows_b) = table(&dir.join("b"), "arm.pid.output.csv");
    let pid = channel(&r, "/arm/pid/output");
    for field in pid["fields"].as_array().unwrap() {
        let name = field["field"].as_str().unwrap();
        let col = header.iter().position(|h| h == name).unwrap();
        let pairs: Vec<(f64, f64)> = rows_a
            .iter()
            .zip(&rows_b)
            .map(|(x, y)| (x[col].parse().unwrap(), y[col].parse().unwrap()))
            .collect();
        let differing: Vec<usize> = (0..pairs.len())
            .filter(|&i| pairs[i].0.to_bits() != pairs[i].1.to_bits())
            .collect();
        assert_eq!(field["steps_differing"], differing.len() as u64, "{name}");
        let first = differing[0];
        assert_eq!(
            field["first_step"],
            rows_a[first][1].parse::<u64>().unwrap(),
            "{name}"
        );
        let (x, y) = pairs[first];
        assert_eq!(
            field["first_a"]
                .as_str()
                .unwrap()
                .parse::<f64>()
                .unwrap()
                .to_bits(),
            x.to_bits()
        );
        assert_eq!(
            field["first_b"]
                .as_str()
                .unwrap()
                .parse::<f64>()
                .unwrap()
                .to_bits(),
            y.to_bits()
        );
        // ULPs counted by stepping from one to the other when they are close, else by the
        // bit patterns of two numbers of one sign.
        if x.signum() == y.signum() {
            assert_eq!(field["first_ulps"], x.to_bits().abs_diff(y.to_bits()), "{name}");
        }
        let max = pairs.iter().map(|(x, y)| (y - x).abs()).fold(0.0, f64::max);
        assert_eq!(
            field["max_abs"].as_f64().unwrap().to_bits(),
            max.to_bits(),
            "{name}"
        );
        let rms = (pairs.iter().map(|(x, y)| (y - x) * (y - x)).sum::<f64>() / pairs.len() as f64).sqrt();
        assert!(
            (field["rms"].as_f64().unwrap() - rms).abs() <= 1e-12 * rms,
            "{name}"
        );
    }
    assert!(pid["fields"]
        .as_array()
        .unwrap()
        .iter()
        .any(|f| f["field"] == "torque_nm_0"));
    // Which run tracks better, as mm-analyze measures each.
    let after = |f: &Path| {
        let o = bin("mm-analyze").arg(f).arg("--json").output().unwrap();
        json(&o)["ee_error_after_settle"]["rms_m"].as_f64().unwrap()
    };
    let better = if after(b) < after(a) { "b" } else { "a" };
    assert_eq!(r["better_after_settle"], better);
    let text = String::from_utf8(diff(a, b, &[]).stdout).unwrap();
    assert!(
        text.contains(&format!(
            "after the settle time, {} tracks better",
            better.to_uppercase()
        )),
        "{text}"
    );
}

#[test]
fn fail_on_turns_a_metric_threshold_into_the_exit_code() {
    let (a, b) = runs();
    let r = json(&diff(a, b, &["--json"]));
    let m = r["metrics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["key"] == "ee_error_whole_run.max_m")
        .unwrap();
    let increase = m["b"].as_f64().unwrap() - m["a"].as_f64().unwrap();
    let below = format!("ee_error_whole_run.max_m={}", increase.abs() * 2.0);
    let o = diff(a, b, &["--fail-on", &below]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stdout));
    let above = format!("ee_error_whole_run.max_m={}", increase - increase.abs() - 1e-12);
    let o = diff(a, b, &["--fail-on", &above]);
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stdout));
    assert!(String::from_utf8_lossy(&o.stdout).contains("FAIL ee_error_whole_run.max_m"));
    let err = common::refused(&diff(a, b, &["--fail-on", "no_such_metric=1"]));
    assert!(err.contains("no_such_metric"), "{err}");
    let err = common::refused(&diff(a, b, &["--fail-on", "ee_error_whole_run.max_m"]));
    assert!(err.contains("KEY=X"), "{err}");
}

#[test]
fn runs_at_other_arm_rates_cannot_be_lined_up_and_exit_2() {
    let (a, _) = runs();
    let dir = common::scratch("diff", "rates");
    let scenario = dir.join("slow-arm.toml");
    std::fs::write(
        &scenario,
        "[timing]\nduration_s = 2.0\narm_period_nanos = 2000000\n",
    )
    .unwrap();
    let slow = record("slow-arm", &["--scenario", scenario.to_str().unwrap()]);
    let err = common::refused(&diff(a, &slow, &[]));
    assert!(
        err.contains("steps every 2000000 ns") && err.contains("cannot be lined up"),
        "{err}"
    );
}

#[test]
fn a_cut_short_run_is_compared_up_to_its_cut_and_exits_3() {
    let (a, _) = runs();
    let dir = common::scratch("diff", "cut");
    let bytes = std::fs::read(a).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let o = diff(a, &cut, &["--json"]);
    assert_eq!(o.status.code(), Some(3), "{}", String::from_utf8_lossy(&o.stderr));
    let r = json(&o);
    assert!(r["partial"].as_str().unwrap().contains("cut short"), "{r:#}");
    let pid = channel(&r, "/arm/pid/output");
    // What both have is the same bits; the rest is A's alone.
    assert_eq!(pid["steps_differing"], 0);
    let (compared, only_a) = (
        pid["steps_compared"].as_u64().unwrap(),
        pid["steps_only_in_a"].as_u64().unwrap(),
    );
    assert_eq!(compared + only_a, 20_000);
    assert!(compared > 5_000, "{compared}");
}

#[test]
fn ulps_count_representable_doubles_between_two_values() {
    let next = |x: f64| f64::from_bits(x.to_bits() + 1);
    assert_eq!(mm::diff::ulps(1.0, 1.0), 0);
    assert_eq!(mm::diff::ulps(1.0, next(1.0)), 1);
    assert_eq!(mm::diff::ulps(next(next(1.0)), 1.0), 2);
    // Across zero: the smallest subnormals either side are two steps apart, the zeros none.
    let tiny = f64::from_bits(1);
    assert_eq!(mm::diff::ulps(-tiny, tiny), 2);
    assert_eq!(mm::diff::ulps(-0.0, 0.0), 0);
    assert_eq!(mm::diff::ulps(-1.0, -next(1.0)), 1);
}

/// `--start/--end/--topics` compare only the window's steps of the topics named, read
/// through each file's chunk index: checked against the whole runs' exported tables cut to
/// the window here, and the metrics against `mm-analyze` of the same window.
#[test]
fn a_window_compares_only_its_steps_and_its_metrics() {
    let (a, b) = runs();
    let o = diff(
        a,
        b,
        &[
            "--start",
            "5",
            "--end",
            "6",
            "--topics",
            "/arm/pid/output",
            "--json",
        ],
    );
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stderr));
    let r = json(&o);
    assert_eq!(r["window"], serde_json::json!({"start_s": 5.0, "end_s": 6.0}));
    let channels = r["channels"].as_array().unwrap();
    assert_eq!(channels.len(), 1, "{r:#}");
    let pid = channel(&r, "/arm/pid/output");
    assert_eq!(pid["steps_compared"], 1001);
    let dir = common::fresh_scratch("diff", "window-tables");
    for (run, name) in [(a, "a"), (b, "b")] {
        let o = bin("mm-export")
            .arg(run)
            .args(["--to", "csv", "--topics", "/arm/pid/output", "--out"])
            .arg(dir.join(name))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (header, rows_a) = table(&dir.join("a"), "arm.pid.output.csv");
    let (_, rows_b) = table(&dir.join("b"), "arm.pid.output.csv");
    // Column 1 is the step; the window holds steps 5000 to 6000 (1 ms each).
    let in_window = |row: &&Vec<String>| (5000..=6000).contains(&row[1].parse::<u64>().unwrap());
    let (wa, wb): (Vec<_>, Vec<_>) = (
        rows_a.iter().filter(in_window).collect(),
        rows_b.iter().filter(in_window).collect(),
    );
    assert_eq!(wa.len(), 1001);
    for field in pid["fields"].as_array().unwrap() {
        let name = field["field"].as_str().unwrap();
        let col = header.iter().position(|h| h == name).unwrap();
        let differing: Vec<u64> = wa
            .iter()
            .zip(&wb)
            .filter(|(x, y)| {
                x[col].parse::<f64>().unwrap().to_bits() != y[col].parse::<f64>().unwrap().to_bits()
            })
            .map(|(x, _)| x[1].parse().unwrap())
            .collect();
        assert_eq!(field["steps_differing"], differing.len() as u64, "{name}");
        assert_eq!(field["first_step"], differing[0], "{name}");
    }
    // The metrics are the window's, as mm-analyze gives them.
    let window_max = |f: &Path| {
        let o = bin("mm-analyze")
            .arg(f)
            .args(["--start", "5", "--end", "6", "--json"])
            .output()
            .unwrap();
        json(&o)["ee_error_whole_run"]["max_m"].as_f64().unwrap()
    };
    let metric = r["metrics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["key"] == "ee_error_whole_run.max_m")
        .unwrap();
    assert_eq!(metric["a"].as_f64().unwrap().to_bits(), window_max(a).to_bits());
    assert_eq!(metric["b"].as_f64().unwrap().to_bits(), window_max(b).to_bits());
    // Bad windows and topics are refused in one line.
    let err = common::refused(&diff(a, b, &["--topics", "/nope"]));
    assert!(err.contains("no topic `/nope`"), "{err}");
    let err = common::refused(&diff(a, b, &["--start", "50"]));
    assert!(err.contains("past the run's end"), "{err}");
}

/// `--view` writes both runs into one file, A under /a and B under /b with their frames
/// renamed below the shared world, and /diff channels whose values are derived here again
/// from the two recordings read in memory. The messages are in log-time order (a viewer's
/// streamed read then equals its indexed one) and an existing file is not replaced.
#[test]
fn the_view_holds_both_runs_and_their_differences() {
    use prost::Message;
    let (a, b) = runs();
    let dir = common::fresh_scratch("diff", "view");
    let view = dir.join("view.mcap");
    let o = diff(a, b, &["--view", view.to_str().unwrap(), "--json"]);
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stderr));
    let report = json(&o);
    assert_eq!(report["view"]["samples_compared"], 20_001);
    let bytes = std::fs::read(&view).unwrap();
    let (ra, rb) = (
        mm::analysis::Recording::read(a).unwrap(),
        mm::analysis::Recording::read(b).unwrap(),
    );
    let source_a = std::fs::read(a).unwrap();
    let plant_a: Vec<Vec<u8>> = mcap::MessageStream::new(&source_a)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic == "/plant/state")
        .map(|m| m.data.into_owned())
        .collect();
    let mut copied_plant = Vec::new();
    let (mut last_time, mut tool_diffs, mut error_rows) = (0u64, 0u64, 0u64);
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert!(m.log_time >= last_time, "{} before {last_time}", m.log_time);
        last_time = m.log_time;
        match m.channel.topic.as_str() {
            "/a/plant/state" => copied_plant.push(m.data.into_owned()),
            "/b/tf" => {
                let tf = foxglove::messages::FrameTransforms::decode(&m.data[..]).unwrap();
                for t in &tf.transforms {
                    assert!(t.child_frame_id.starts_with("b/"), "{}", t.child_frame_id);
                    assert!(t.parent_frame_id == "world" || t.parent_frame_id.starts_with("b/"));
                }
            }
            "/diff/tool" => {
                let d = mm::wire::ToolDifference::decode(&m.data[..]).unwrap();
                let n = d.step as usize;
                let expected: Vec<f64> = (0..3).map(|i| rb.tool_m[n][i] - ra.tool_m[n][i]).collect();
                assert_eq!(
                    [d.dx_m.to_bits(), d.dy_m.to_bits(), d.dz_m.to_bits()],
                    [
                        expected[0].to_bits(),
                        expected[1].to_bits(),
                        expected[2].to_bits()
                    ],
                    "step {n}"
                );
                let distance = expected.iter().map(|v| v * v).sum::<f64>().sqrt();
                assert!((d.distance_m - distance).abs() <= 1e-15 * distance.max(1e-300));
                // Timed at its sample, on A's clock.
                assert_eq!(m.log_time, 1_704_067_200_000_000_000 + d.step * 1_000_000);
                tool_diffs += 1;
            }
            "/diff/torque" => {
                let d = mm::wire::TorqueDifference::decode(&m.data[..]).unwrap();
                let n = d.step as usize;
                let expected = rb.applied_torque_nm[n][1] - ra.applied_torque_nm[n][1];
                assert_eq!(d.joint2_nm.to_bits(), expected.to_bits(), "step {n}");
            }
            "/diff/error" => {
                let d = mm::wire::TrackingErrors::decode(&m.data[..]).unwrap();
                let n = d.step as usize;
                let error = |r: &mm::analysis::Recording| {
                    (0..3)
                        .map(|i| (r.tool_m[n][i] - r.desired_tool_m[n - 1][i]).powi(2))
                        .sum::<f64>()
                        .sqrt()
                };
                assert!(
                    (d.a_m - error(&ra)).abs() <= 1e-15 * error(&ra).max(1e-300),
                    "step {n}"
                );
                assert!(
                    (d.b_m - error(&rb)).abs() <= 1e-15 * error(&rb).max(1e-300),
                    "step {n}"
                );
                error_rows += 1;
            }
            _ => {}
        }
    }
    assert_eq!(copied_plant, plant_a, "A's plant blocks are copied byte for byte");
    assert_eq!(tool_diffs, 20_001);
    // Every sample but the initial state has a desired position.
    assert_eq!(error_rows, 20_000);
    let err = common::refused(&diff(a, b, &["--view", view.to_str().unwrap()]));
    assert!(err.contains("exists; pass --force"), "{err}");
}
