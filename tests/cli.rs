//! The binaries as a user meets them: exit codes, and one clear line for bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use common::bin;

fn fixtures() -> PathBuf {
    common::fixtures()
}

fn scratch(test: &str) -> PathBuf {
    common::scratch("cli", test)
}

fn fuzzy_eval(rules: &Path, points: &Path) -> Output {
    bin("mm-fuzzy")
        .arg("eval")
        .arg(rules)
        .arg("--points")
        .arg(points)
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Exit code 2, exactly one line on stderr, no panic; returns that line.
fn assert_bad_input(o: &Output) -> String {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.lines().count(), 1, "one line, got: {err}");
    err.trim_end().to_string()
}

fn record_with_scenario(test: &str, toml: &str) -> (PathBuf, Output) {
    let dir = scratch(test);
    let path = dir.join("scenario.toml");
    std::fs::write(&path, toml).unwrap();
    let out = bin("mm-record").arg("--scenario").arg(&path).output().unwrap();
    (path, out)
}

#[test]
fn default_run_records_and_prints_its_summary() {
    let dir = scratch("default");
    let out = bin("mm-record").current_dir(&dir).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.starts_with("scenario chapter-p1-p2: 20.000 s simulated, 20000 arm steps"),
        "{text}"
    );
    assert!(text.contains("after 1.0 s"));
    assert!(text.contains("wrote chapter-p1-p2.mcap ("), "{text}");
    assert!(dir.join("chapter-p1-p2.mcap").exists());
}

#[test]
fn nan_in_a_scenario_names_the_field() {
    let (path, out) = record_with_scenario("nan", "[arm]\nlink_masses_kg = [3.0, nan, 1.0]\n");
    let line = assert_bad_input(&out);
    assert_eq!(
        line,
        format!(
            "mm-record: {}:2:1: arm.link_masses_kg[1]: must be a finite number, got NaN",
            path.display()
        )
    );
}

#[test]
fn negative_length_names_the_field() {
    let (path, out) = record_with_scenario("negative", "[arm]\nlink_lengths_m = [0.3, -0.4, 0.3]\n");
    let line = assert_bad_input(&out);
    assert_eq!(
        line,
        format!(
            "mm-record: {}:2:1: arm.link_lengths_m[1]: must be between 0.001 and 100, got -0.4",
            path.display()
        )
    );
}

#[test]
fn unknown_key_names_line_and_column() {
    let (path, out) = record_with_scenario(
        "unknown",
        "name = \"x\"\n\n[pid]\nbeta_rad_per_s = 20.0\nbeta = 3\n",
    );
    let line = assert_bad_input(&out);
    assert!(
        line.starts_with(&format!(
            "mm-record: {}:5:1: unknown field `beta`",
            path.display()
        )),
        "{line}"
    );
}

#[test]
fn missing_rule_base_file_names_the_scenario_field_and_the_file() {
    let (path, out) = record_with_scenario("missing", "[precompensator]\nrules = \"nowhere.fcl\"\n");
    let line = assert_bad_input(&out);
    let missing = path.parent().unwrap().join("nowhere.fcl");
    assert!(
        line.starts_with(&format!(
            "mm-record: {}:2:1: precompensator.rules: cannot read rule base {}:",
            path.display(),
            missing.display()
        )),
        "{line}"
    );
}

#[test]
fn malformed_fcl_names_file_line_and_column() {
    let dir = scratch("malformed");
    let rules = dir.join("bad.fcl");
    let text = std::fs::read_to_string(fixtures().join("rulebases/precompensator.fcl"))
        .unwrap()
        .replace(
            "RULE 7 : IF e IS NB AND de IS PB THEN m IS ZE;",
            "RULE 7 : IF e IS NB AND de PB THEN m IS ZE;",
        );
    std::fs::write(&rules, &text).unwrap();
    let line_no = text.lines().position(|l| l.contains("RULE 7 :")).unwrap() + 1;
    let col = text.lines().nth(line_no - 1).unwrap().find("de PB").unwrap() + 4;

    // Through the command-line override...
    let out = bin("mm-record").arg("--rules-arm").arg(&rules).output().unwrap();
    let line = assert_bad_input(&out);
    assert_eq!(
        line,
        format!(
            "mm-record: {}:{line_no}:{col}: expected `IS`, found `PB`",
            rules.display()
        )
    );
    // ...through a scenario, and through mm-fuzzy.
    let (_, out) = record_with_scenario(
        "malformed-scenario",
        &format!("[precompensator]\nrules = {:?}\n", rules),
    );
    assert_eq!(assert_bad_input(&out), line);
    let out = bin("mm-fuzzy")
        .arg("eval")
        .arg(&rules)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(assert_bad_input(&out), line.replace("mm-record", "mm-fuzzy"));
}

#[test]
fn wrong_kind_of_rule_base_is_refused() {
    let out = bin("mm-record")
        .arg("--rules-arm")
        .arg(fixtures().join("rulebases/platform.fcl"))
        .output()
        .unwrap();
    let line = assert_bad_input(&out);
    assert!(
        line.contains("a precompensator rule base needs inputs (e, de)"),
        "{line}"
    );
}

#[test]
fn missing_scenario_file_is_an_error_not_a_panic() {
    let out = bin("mm-record")
        .arg("--scenario")
        .arg("/nonexistent/s.toml")
        .output()
        .unwrap();
    let line = assert_bad_input(&out);
    assert!(line.starts_with("mm-record: /nonexistent/s.toml: "), "{line}");
}

#[test]
fn fuzzy_eval_reads_points_from_a_file_or_stdin() {
    let dir = scratch("eval");
    let points = dir.join("points.fld");
    // Columns in the other order than the rule base declares them.
    std::fs::write(&points, "theta rho\n# a comment\n40 1.0\n70 1\n\n0 0\n").unwrap();
    // The turn-and-drive base, whose values tests/fuzzy.rs works out by hand.
    let rules = fixtures().join("rulebases/platform-turn-and-drive.fcl");
    let out = fuzzy_eval(&rules, &points);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        String::from_utf8(out.stdout).unwrap(),
        "theta rho gamma\n40 1 60\n70 1 75\n0 0 0\n"
    );

    let mut child = bin("mm-fuzzy")
        .arg("eval")
        .arg(fixtures().join("rulebases/precompensator.fcl"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write;
    child.stdin.take().unwrap().write_all(b"e de\n1 1\n").unwrap();
    let out = child.wait_with_output().unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("e de m"));
    let row: Vec<f64> = lines
        .next()
        .unwrap()
        .split(' ')
        .map(|v| v.parse().unwrap())
        .collect();
    // Only rule (PB, PB) → PB fires: the centroid of PB's right triangle on [0.66, 1].
    assert_eq!(&row[..2], &[1.0, 1.0]);
    assert!((row[2] - (0.66 + 2.0 / 3.0 * 0.34)).abs() < 1e-15, "{text}");
    assert_eq!(lines.next(), None);
}

#[test]
fn fuzzy_eval_rejects_bad_points_with_their_place() {
    let dir = scratch("bad-points");
    let points = dir.join("points.fld");
    std::fs::write(&points, "rho theta\n1.0 40\n1.0 forty\n").unwrap();
    let rules = fixtures().join("rulebases/platform.fcl");
    let out = fuzzy_eval(&rules, &points);
    let line = assert_bad_input(&out);
    assert_eq!(
        line,
        format!(
            "mm-fuzzy: {}:3:5: `forty` is not a finite number",
            points.display()
        )
    );

    std::fs::write(&points, "rho speed\n1 2\n").unwrap();
    let out = fuzzy_eval(&rules, &points);
    let line = assert_bad_input(&out);
    assert!(
        line.ends_with(":1:1: the header has no column for input `theta`"),
        "{line}"
    );
}

/// A run that does not track says so (issue 28): the chapter's network form with B starting at
/// the world's origin never moves the tool. mm-record prints one NOT TRACKING line and exits 1,
/// the recording is whole and verifies, and its /log marks the first step past the limit, the
/// same step an independent pass over the plant samples finds.
#[test]
fn a_run_that_does_not_track_exits_1_and_marks_the_step_in_its_log() {
    use mcap::records::Record;
    use prost::Message;
    let toml = "name = \"lost\"\n[timing]\nduration_s = 3.0\n\
                [task]\nstart_m = [0.5, 0.0, 0.3]\ngoal_m = [2.0, 0.0, 0.3]\nmove_duration_s = 3.0\n\
                [network]\nform = \"chapter\"\n[metrics]\nmax_error_after_settle_m = 0.02\n";
    let dir = scratch("lost-track");
    let path = dir.join("scenario.toml");
    std::fs::write(&path, toml).unwrap();
    let file = dir.join("lost.mcap");
    let out = bin("mm-record")
        .arg("--scenario")
        .arg(&path)
        .arg("--out")
        .arg(&file)
        .arg("--force")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert_eq!(out.status.code(), Some(1), "{text}{}", stderr(&out));
    let lines: Vec<&str> = text.lines().filter(|l| l.contains("NOT TRACKING")).collect();
    assert_eq!(lines.len(), 1, "{text}");
    assert!(text.contains("wrote "), "{text}");
    let replay = Command::new(env!("CARGO_BIN_EXE_mm-replay"))
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(
        replay.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&replay.stdout)
    );

    // Independently: the first plant sample from 1 s on whose tool is more than 20 mm from its
    // desired point.
    struct First {
        limit_m: f64,
        step: Option<u64>,
    }
    impl mm::sim::Observer for First {
        fn plant(&mut self, s: &mm::sim::PlantSample) {
            let late = s.time_nanos >= 1_000_000_000;
            if self.step.is_none() && late && (s.tool_world_m - s.desired_tool_world_m).norm() > self.limit_m
            {
                self.step = Some(s.time_nanos / 1_000_000);
            }
        }
    }
    let loaded = mm::scenario::LoadedScenario::load(&path, &Default::default()).unwrap();
    let mut first = First {
        limit_m: 0.02,
        step: None,
    };
    let summary = mm::sim::run(&loaded, &mut first);
    let step = first.step.expect("the tool is left behind");
    assert_eq!(summary.lost_track.unwrap().step, step);
    assert!(lines[0].contains(&format!("(step {step})")), "{}", lines[0]);

    let bytes = std::fs::read(&file).unwrap();
    let mut channels = std::collections::BTreeMap::new();
    let mut errors = vec![];
    for record in mcap::read::ChunkFlattener::new(&bytes).unwrap() {
        match record.unwrap() {
            Record::Channel(c) => {
                channels.insert(c.id, c.topic.clone());
            }
            Record::Message { header, data } if channels[&header.channel_id] == "/log" => {
                let log = foxglove::messages::Log::decode(&data[..]).unwrap();
                if log.level == foxglove::messages::log::Level::Error as i32 {
                    errors.push((header.log_time, log.message));
                }
            }
            _ => {}
        }
    }
    assert_eq!(errors.len(), 1, "{errors:?}");
    let (log_time, message) = &errors[0];
    assert_eq!(*log_time, loaded.scenario.timing.epoch_nanos + step * 1_000_000);
    assert!(message.starts_with("not tracking: tool error"), "{message}");
}

#[test]
fn a_tracking_limit_that_is_not_positive_and_finite_is_refused_with_its_range() {
    for bad in ["0.0", "-1.0", "nan", "inf"] {
        let (path, out) = record_with_scenario(
            &format!("limit-{bad}"),
            &format!("[metrics]\nmax_error_after_settle_m = {bad}\n"),
        );
        let line = assert_bad_input(&out);
        assert!(
            line.starts_with(&format!(
                "mm-record: {}:2:1: metrics.max_error_after_settle_m: must be positive, finite and at most 1000 (metres), got",
                path.display()
            )),
            "{line}"
        );
    }
}

#[test]
fn an_unknown_network_form_names_the_file_line_and_key() {
    let (path, out) = record_with_scenario("form", "name = \"x\"\n\n[network]\nform = \"polar\"\n");
    let line = assert_bad_input(&out);
    assert!(
        line.starts_with(&format!(
            "mm-record: {}:4:8: unknown variant `polar`, expected `invariant` or `chapter`",
            path.display()
        )),
        "{line}"
    );
}

mod common;
