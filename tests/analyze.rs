#![allow(clippy::disallowed_methods)] // independent derivations use std's libm on purpose: compared within tolerances, not bits
//! mm-analyze and mm-fuzzy surface: metrics against the simulation's own summary and an
//! independent count of rule firings, figures that contain their data, CSV that round-trips,
//! a recording without a channel, and bad input.

use mm::math::Bounded;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use mm::analysis::{self, Recording};
use mm::scenario::LoadedScenario;

fn scratch(test: &str) -> PathBuf {
    common::scratch("analyze", test)
}

fn record_default(dir: &Path) -> PathBuf {
    record(dir, "chapter", None)
}

/// Records `scenario` (the default without one) into `dir/name.mcap`.
fn record(dir: &Path, name: &str, scenario: Option<&Path>) -> PathBuf {
    let path = dir.join(format!("{name}.mcap"));
    let mut command = Command::new(env!("CARGO_BIN_EXE_mm-record"));
    if let Some(scenario) = scenario {
        command.arg("--scenario").arg(scenario);
    }
    let out = command.arg("--out").arg(&path).arg("--force").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    path
}

fn analyze(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mm-analyze"))
        .args(args)
        .output()
        .unwrap()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().at_least(b.abs()).at_least(1e-300)
}

#[test]
fn metrics_from_the_file_equal_the_simulation_summary() {
    let dir = scratch("metrics");
    let path = record_default(&dir);
    let m = analysis::metrics(&Recording::read(&path).unwrap());
    assert!(m.missing.is_empty(), "{:?}", m.missing);
    // The summary is computed inside the simulation; the metrics from the recorded messages.
    let summary = mm::sim::run(
        &LoadedScenario::default_scenario().unwrap(),
        &mut mm::sim::NoObserver,
    );
    let whole = m.ee_error_whole_run.as_ref().unwrap();
    let after = m.ee_error_after_settle.as_ref().unwrap();
    assert_eq!(whole.samples, summary.whole_run.samples);
    assert_eq!(after.samples, summary.after_settle.samples);
    assert!(
        close(whole.rms_m, summary.whole_run.rms_m()),
        "{} vs {}",
        whole.rms_m,
        summary.whole_run.rms_m()
    );
    assert!(close(after.rms_m, summary.after_settle.rms_m()));
    assert_eq!(whole.max_m, summary.whole_run.max_m);
    assert_eq!(after.max_axis_m, summary.after_settle.max_axis_m);
    assert_eq!(m.ee_error_rms_m, Some(whole.rms_m));
    for j in 0..3 {
        assert!(close(
            m.control_effort_nm2s.unwrap()[j],
            summary.control_effort_nm2s[j]
        ));
    }
    assert_eq!(m.saturated_steps.unwrap(), summary.saturated_steps);
    assert!(close(
        m.platform_path_length_m.unwrap(),
        summary.platform_path_length_m
    ));
    let final_tool = summary.final_tool_world_m;
    let goal = [5.0, 5.0, 0.5];
    let d = (0..3)
        .map(|i| (final_tool[i] - goal[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(close(m.ee_final_error_m.unwrap(), d));
}

#[test]
fn rule_firings_match_a_count_from_the_normalised_inputs() {
    // The centre rule (e ZE, de ZE) has triangles vanishing at ±0.33: it fires exactly when
    // both normalised inputs are strictly inside (−0.33, 0.33). Count that from the recorded
    // e and Δe directly and compare with the engine's firing counts.
    let dir = scratch("firing");
    let r = Recording::read(&record_default(&dir)).unwrap();
    let m = analysis::metrics(&r);
    let f = m.precompensator_rule_firing.unwrap();
    let centre = f.terms.iter().position(|t| t.0 == "ZE" && t.1 == "ZE").unwrap();
    let s = LoadedScenario::default_scenario()
        .unwrap()
        .scenario
        .precompensator;
    let mut expected = 0u64;
    for (e, de) in r
        .precompensator_error_rad
        .iter()
        .zip(&r.precompensator_delta_error_rad)
    {
        for j in 0..3 {
            let en = (e[j] / s.error_scale_rad[j]).clamp(-1.0, 1.0);
            let dn = (de[j] / s.delta_error_scale_rad[j]).clamp(-1.0, 1.0);
            expected += u64::from(en.abs() < 0.33 && dn.abs() < 0.33);
        }
    }
    assert_eq!(f.evaluations, 3 * 20_000);
    assert_eq!(f.fired[centre], expected);
    // A partition of triangles: one to four rules fire at each evaluation.
    let total: u64 = f.fired.iter().sum();
    assert!(total >= f.evaluations && total <= 4 * f.evaluations, "{total}");
    // The platform rule base is evaluated once per coordinator step.
    assert_eq!(m.platform_rule_firing.unwrap().evaluations, 1000);
}

#[test]
fn plots_show_the_run_and_csv_round_trips() {
    let dir = scratch("plots");
    let path = record_default(&dir);
    let (plots, csv) = (dir.join("plots"), dir.join("csv"));
    let out = analyze(&[
        path.to_str().unwrap(),
        "--plots",
        plots.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let expected = [
        "fig12_x",
        "fig13_y",
        "fig14_z",
        "fig15_xy_paths",
        "fig16_theta1",
        "fig17_theta2",
        "fig18_theta3",
        "fig19_phi",
        "fig20_xyz_paths",
        "fig21_perspective",
        "rules_precompensator",
        "rules_platform",
    ];
    for name in expected {
        let img = image::open(plots.join(format!("{name}.png"))).unwrap().to_rgb8();
        assert!(img.width() >= 800 && img.height() >= 600, "{name}");
        // Not blank: a good share of the pixels carry ink.
        let ink = img.pixels().filter(|p| p.0 != [255, 255, 255]).count();
        assert!(
            ink > (img.width() * img.height()) as usize / 100,
            "{name}: {ink} inked pixels"
        );
    }
    // Figure 12 draws the measured x in red over the desired in blue.
    let fig = image::open(plots.join("fig12_x.png")).unwrap().to_rgb8();
    let red = fig.pixels().filter(|p| p.0 == [220, 60, 30]).count();
    assert!(red > 500, "{red} red pixels");
    // The heat map's darkest cell is the centre rule, the one that fires most.
    let text = std::fs::read_to_string(csv.join("rules_precompensator.csv")).unwrap();
    let busiest = text
        .lines()
        .skip(1)
        .max_by_key(|l| l.split(',').nth(3).unwrap().parse::<u64>().unwrap())
        .unwrap();
    assert!(busiest.starts_with("RULE 25,ZE,ZE,"), "{busiest}");

    let series = std::fs::read_to_string(csv.join("time_series.csv")).unwrap();
    let lines: Vec<&str> = series.lines().collect();
    assert_eq!(lines.len(), 1 + 20_001);
    assert!(lines[0].starts_with("time_s,desired_x_m"));
    let last: Vec<f64> = lines[20_001].split(',').map(|v| v.parse().unwrap()).collect();
    let summary = mm::sim::run(
        &LoadedScenario::default_scenario().unwrap(),
        &mut mm::sim::NoObserver,
    );
    assert_eq!(last[0], 20.0);
    for i in 0..3 {
        assert_eq!(
            last[4 + i].to_bits(),
            summary.final_tool_world_m[i].to_bits(),
            "tool {i}"
        );
        assert_eq!(
            last[10 + i].to_bits(),
            summary.final_arm_q_rad[i].to_bits(),
            "theta {i}"
        );
    }
}

#[test]
fn a_recording_without_the_reference_names_the_metric_and_reports_the_rest() {
    let dir = scratch("missing");
    let path = record_default(&dir);
    // Copy the file without its /reference channel.
    let bytes = std::fs::read(&path).unwrap();
    let stripped = dir.join("no-reference.mcap");
    {
        let mut w = mcap::WriteOptions::new()
            .create(std::io::BufWriter::new(std::fs::File::create(&stripped).unwrap()))
            .unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        for m in summary.metadata_indexes.iter() {
            let meta = mcap::read::metadata(&bytes, m).unwrap();
            w.write_metadata(&meta).unwrap();
        }
        for message in mcap::MessageStream::new(&bytes).unwrap() {
            let message = message.unwrap();
            if message.channel.topic != mm::record::names::REFERENCE {
                w.write(&message).unwrap();
            }
        }
        w.finish().unwrap();
    }
    let out = analyze(&[stripped.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        text.contains("missing: end-effector error — needs channel /reference, which the file does not have"),
        "{text}"
    );
    assert!(
        text.contains("control effort"),
        "the others are still there: {text}"
    );
    let out = analyze(&[stripped.to_str().unwrap(), "--json"]);
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(json["ee_error_rms_m"].is_null());
    assert!(json["joint_error_rms_rad"].is_array());
    assert_eq!(json["missing"][0]["metric"], "end-effector error");
}

#[test]
fn json_has_the_stable_keys() {
    let dir = scratch("json");
    let path = record_default(&dir);
    let out = analyze(&[path.to_str().unwrap(), "--json"]);
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "ee_error_rms_m",
        "ee_error_max_m",
        "ee_error_whole_run",
        "ee_error_after_settle",
        "joint_error_rms_rad",
        "control_effort_nm2s",
        "saturated_steps",
        "platform_path_length_m",
        "platform_final_error_m",
        "precompensator_rule_firing",
        "platform_rule_firing",
    ] {
        assert!(!json[key].is_null(), "{key}");
    }
    // The default run's targets (issue 10): after the first second, RMS ≤ 0.5 mm, max ≤ 2 mm.
    assert_eq!(json["settle_s"], 1.0);
    assert!(json["ee_error_after_settle"]["rms_m"].as_f64().unwrap() < 0.5e-3);
    assert!(json["ee_error_after_settle"]["max_m"].as_f64().unwrap() < 2e-3);
    assert!(json["ee_error_rms_m"].as_f64().unwrap() < 1e-3);
}

#[test]
fn bad_input_is_one_line_and_exit_2() {
    let dir = scratch("bad");
    let not_mcap = dir.join("not.mcap");
    std::fs::write(&not_mcap, "hello").unwrap();
    for args in [vec![not_mcap.to_str().unwrap()], vec!["/nonexistent/x.mcap"]] {
        let out = analyze(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(!err.contains("panicked"));
    }
}

#[test]
fn mm_fuzzy_draws_a_control_surface_and_refuses_a_one_input_rule_base() {
    let dir = scratch("surface");
    let png = dir.join("surface.png");
    let rules = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/rulebases/precompensator.fcl");
    let out = Command::new(env!("CARGO_BIN_EXE_mm-fuzzy"))
        .args(["surface", rules.to_str().unwrap(), "--png", png.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let img = image::open(&png).unwrap().to_rgb8();
    // The surface is coloured by height: both ends of the hue scale are present.
    let blue = img.pixels().filter(|p| p.0[2] > 150 && p.0[0] < 100).count();
    let red = img
        .pixels()
        .filter(|p| p.0[0] > 150 && p.0[2] < 100 && p.0[1] < 150)
        .count();
    assert!(blue > 1000 && red > 1000, "blue {blue}, red {red}");
    let one = dir.join("one.fcl");
    std::fs::write(
        &one,
        "FUNCTION_BLOCK f\nVAR_INPUT a : REAL; END_VAR\nVAR_OUTPUT o : REAL; END_VAR\n\
         FUZZIFY a\nTERM l := (0,1) (1,0);\nEND_FUZZIFY\nDEFUZZIFY o\nTERM l := 0.0;\nMETHOD : COGS;\nEND_DEFUZZIFY\n\
         RULEBLOCK r\nRULE 1 : IF a IS l THEN o IS l;\nEND_RULEBLOCK\nEND_FUNCTION_BLOCK\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_mm-fuzzy"))
        .args(["surface", one.to_str().unwrap(), "--png", png.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("one.fcl") && err.contains("two inputs"), "{err}");
}

/// The streamed metrics (one pass, plus one per joint for the firing strengths) are a second
/// implementation of the in-memory ones: equal to the last bit, on a whole recording, one cut
/// short mid-chunk, and runs that lack channels (arm-only, platform-only).
#[test]
fn streamed_metrics_equal_the_in_memory_ones_bit_for_bit() {
    let dir = scratch("streamed");
    let whole = record_default(&dir);
    let bytes = std::fs::read(&whole).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let mut files = vec![whole, cut];
    for scenario in ["arm-only-step", "platform-only"] {
        let toml = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("fixtures/scenarios/{scenario}.toml"));
        let path = record(&dir, scenario, Some(&toml));
        files.push(path);
    }
    for path in &files {
        let in_memory = analysis::metrics(&Recording::read(path).unwrap());
        let streamed = analysis::stream::metrics_of_file(path).unwrap();
        assert_eq!(streamed, in_memory, "{}", path.display());
    }
    // The cut copy is reported as such, and the full one is not.
    assert!(analysis::stream::metrics_of_file(&files[1])
        .unwrap()
        .truncated
        .is_some());
    assert!(analysis::stream::metrics_of_file(&files[0])
        .unwrap()
        .truncated
        .is_none());
}

/// The figures and CSV that mm-analyze draws while streaming equal, byte for byte, the ones
/// drawn from the whole recording in memory: the streamed pass lines up each plant sample with
/// its desired entry across messages, the in-memory one indexes two vectors. Checked on a whole
/// recording, one cut mid-chunk, and runs that lack channels.
#[test]
fn streamed_figures_and_csv_equal_the_in_memory_ones_byte_for_byte() {
    let dir = scratch("streamed-outputs");
    let whole = record_default(&dir);
    let bytes = std::fs::read(&whole).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let mut files = vec![whole, cut];
    for scenario in ["arm-only-step", "platform-only"] {
        let toml = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("fixtures/scenarios/{scenario}.toml"));
        files.push(record(&dir, scenario, Some(&toml)));
    }
    for (k, path) in files.iter().enumerate() {
        let (memory, streamed) = (dir.join(format!("memory-{k}")), dir.join(format!("streamed-{k}")));
        let r = Recording::read(path).unwrap();
        let m = analysis::metrics(&r);
        let mut expected = analysis::plots::draw_all(&r, &m, &memory).unwrap();
        expected.extend(analysis::csv::write(&r, &m, &memory).unwrap());
        let outputs = analysis::stream::Outputs {
            plots: Some(&streamed),
            csv: Some(&streamed),
        };
        let (metrics, written) = analysis::stream::analyze_file(path, &outputs).unwrap();
        assert_eq!(metrics, m, "{}", path.display());
        let names = |files: &[PathBuf]| -> Vec<String> {
            files
                .iter()
                .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
                .collect()
        };
        assert_eq!(names(&written), names(&expected), "{}", path.display());
        assert!(names(&written).contains(&"time_series.csv".to_string()));
        for (a, b) in expected.iter().zip(&written) {
            assert!(
                std::fs::read(a).unwrap() == std::fs::read(b).unwrap(),
                "{} differs for {}",
                b.display(),
                path.display()
            );
        }
    }
}

/// Issue 22: a run's metrics computed as it runs (`MetricsObserver`, what `mm-sweep
/// --no-record` uses) equal to the last bit those `mm-analyze` computes from its recording:
/// on every run of the robustness grid, on arm-only and platform-only runs (channels absent),
/// on a circle, and on a run cut short by a non-finite number. Compared through `Debug`, which
/// prints each f64 exactly (and NaN as NaN).
#[test]
fn metrics_of_a_run_without_its_recording_equal_the_recordings_bit_for_bit() {
    use mm::analysis::stream::{metrics_of_bytes, metrics_of_bytes_of, metrics_of_run};
    use mm::scenario::{LoadedScenario, RuleOverrides};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let compare = |loaded: &LoadedScenario, what: &str| {
        let path = Path::new("run.mcap");
        let mut out = std::io::Cursor::new(Vec::new());
        let (recorded_summary, _) = mm::record::record_inline_to(loaded, &mut out, false, None)
            .ok()
            .unwrap();
        let bytes = out.into_inner();
        // As mm-analyze reads it, scenario and all, unless the scenario is past validation.
        let recorded = match recorded_summary.non_finite {
            None => metrics_of_bytes(&bytes, path).unwrap(),
            Some(_) => metrics_of_bytes_of(&bytes, path, loaded).unwrap(),
        };
        let (observed, summary) = metrics_of_run(loaded, path, None);
        assert_eq!(format!("{observed:?}"), format!("{recorded:?}"), "{what}");
        assert_eq!(format!("{summary:?}"), format!("{recorded_summary:?}"), "{what}");
        recorded
    };
    let sweep = mm::sweep::Sweep::load(&root.join("fixtures/sweeps/robustness.toml"), 10_000).unwrap();
    let runs: Vec<usize> = (0..sweep.len()).collect();
    assert_eq!(runs.len(), 192);
    std::thread::scope(|scope| {
        for half in runs.chunks(96) {
            let sweep = &sweep;
            scope.spawn(move || {
                for &i in half {
                    let m = compare(&sweep.scenario(i).unwrap(), &format!("robustness run {i}"));
                    assert!(m.precompensator_rule_firing.is_some() && m.platform_rule_firing.is_some());
                }
            });
        }
    });
    for scenario in ["arm-only-step", "platform-only", "circle"] {
        let path = root.join(format!("fixtures/scenarios/{scenario}.toml"));
        let loaded = LoadedScenario::load(&path, &RuleOverrides::default()).unwrap();
        let m = compare(&loaded, scenario);
        if scenario == "arm-only-step" {
            assert!(!m.missing.is_empty(), "the platform's metrics are missing");
        }
    }
    // Past validation, as a programmatic caller can: one link of infinite mass.
    let mut loaded = LoadedScenario::default_scenario().unwrap();
    loaded.scenario.timing.duration_s = 1.0;
    loaded.scenario.arm.link_masses_kg[2] = f64::INFINITY;
    let m = compare(&loaded, "non-finite");
    assert!(m.arm_steps < 1000, "the run stopped early: {} steps", m.arm_steps);
}

mod common;

/// `mm-analyze --start/--end` reads a window through the chunk index, and its metrics are
/// those of the window's samples, derived here independently from the whole recording in
/// memory: the error over plant samples n (tool n against desired n − 1) timed within the
/// window, ∫τ²dt over them, the saturation and rule-firing counts of the window's steps and
/// coordinator ticks. The same window read from a copy without a summary (the linear walk)
/// gives the same numbers; a window over the whole run gives the whole run's metrics.
#[test]
fn a_window_reads_through_the_index_and_covers_only_its_samples() {
    let dir = scratch("window");
    let path = record_default(&dir);
    let r = Recording::read(&path).unwrap();
    let period_s = r.arm_period_s;
    let whole = analysis::stream::metrics_of_file(&path).unwrap();
    let select = |start: f64, end: f64| analysis::stream::Selection {
        window: mm::read::window::Window {
            start_s: Some(start),
            end_s: Some(end),
        },
        topics: None,
    };
    let outputs = analysis::stream::Outputs::default();
    // 5.0005 s rounds up to sample 5001; 6.2 s holds sample 6200.
    let (start, end) = (5.0005, 6.2);
    let (m, _) = analysis::stream::analyze_selected(&path, &outputs, &select(start, end)).unwrap();
    let coverage = m.coverage.clone().expect("a window says what it covers");
    assert_eq!(coverage.samples, [5001, 6200]);
    assert!(coverage.indexed);
    let all_chunks = coverage.chunks_in_file.unwrap();
    assert!(
        coverage.chunks_read * 4 < all_chunks,
        "{} of {all_chunks} chunks read for 1.2 s of 20 s",
        coverage.chunks_read
    );

    // The independent derivation, sample by sample.
    let samples = 5001..=6200usize;
    let errors: Vec<[f64; 3]> = samples
        .clone()
        .map(|n| {
            let (t, d) = (r.tool_m[n], r.desired_tool_m[n - 1]);
            [t[0] - d[0], t[1] - d[1], t[2] - d[2]]
        })
        .collect();
    let norm = |e: &[f64; 3]| (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
    let max = errors.iter().map(norm).fold(0.0, f64::max);
    let rms = (errors.iter().map(|e| norm(e).powi(2)).sum::<f64>() / errors.len() as f64).sqrt();
    let e = m.ee_error_whole_run.as_ref().unwrap();
    assert_eq!(e.samples, 1200);
    assert!(close(e.max_m, max), "{} against {max}", e.max_m);
    assert!((e.rms_m - rms).abs() <= 1e-12 * rms, "{} against {rms}", e.rms_m);
    let last = errors.last().unwrap();
    assert!(close(m.ee_final_error_m.unwrap(), norm(last)));
    for j in 0..3 {
        let effort: f64 = samples
            .clone()
            .map(|n| r.applied_torque_nm[n][j].powi(2) * period_s)
            .sum();
        let got = m.control_effort_nm2s.unwrap()[j];
        assert!(
            (got - effort).abs() <= 1e-9 * effort.abs().at_least(1e-12),
            "joint {j}: {got} against {effort}"
        );
    }
    // Arm steps k timed k × dt in the window: 5001 to 6200, three joints each.
    let firing = m.precompensator_rule_firing.as_ref().unwrap();
    assert_eq!(firing.evaluations, 3 * 1200);
    // Coordinator ticks by their time (their arm step × dt): those from 5.001 s to 6.2 s.
    let ticks = r
        .platform_input
        .iter()
        .filter(|i| (5001..=6200).contains(&i.step))
        .count() as u64;
    assert_eq!(m.platform_rule_firing.as_ref().unwrap().evaluations, ticks);
    assert!(ticks > 50);

    // The linear walk of a copy without its summary gives the same numbers.
    let bytes = std::fs::read(&path).unwrap();
    let unfinished = dir.join("no-summary.mcap");
    // Cut inside the summary: every message is there, the index is not.
    let data_end = bytes.len() - 200;
    std::fs::write(&unfinished, &bytes[..data_end]).unwrap();
    let (linear, _) = analysis::stream::analyze_selected(&unfinished, &outputs, &select(start, end)).unwrap();
    assert!(!linear.coverage.as_ref().unwrap().indexed);
    assert_eq!(linear.ee_error_whole_run, m.ee_error_whole_run);
    assert_eq!(linear.control_effort_nm2s, m.control_effort_nm2s);
    assert_eq!(linear.precompensator_rule_firing, m.precompensator_rule_firing);
    assert_eq!(linear.platform_rule_firing, m.platform_rule_firing);

    // A window over the whole run is the whole run, but says it was asked for.
    let (all, _) =
        analysis::stream::analyze_selected(&path, &outputs, &select(0.0, whole.duration_s)).unwrap();
    assert!(all.coverage.is_some());
    assert_eq!(
        analysis::Metrics {
            coverage: None,
            ..all
        },
        whole
    );
}

/// `--topics` reads only the topics named; the metrics that need another are missing and say
/// that --topics left their channel out. `--plots`/`--csv` of a window draw and list only the
/// window's samples, at their own times.
#[test]
fn topics_leave_metrics_out_by_name_and_csv_follows_the_window() {
    let dir = scratch("window-topics");
    let path = record_default(&dir);
    let out = analyze(&[
        path.to_str().unwrap(),
        "--topics",
        "/plant/state,/reference",
        "--json",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(json["ee_error_whole_run"]["max_m"].as_f64().unwrap() > 0.0);
    assert!(json["joint_error_rms_rad"].is_null());
    let missing = json["missing"].as_array().unwrap();
    assert_eq!(missing.len(), 5, "{missing:?}");
    for m in missing {
        assert!(
            m["reason"]
                .as_str()
                .unwrap()
                .ends_with("which --topics leaves out"),
            "{m}"
        );
    }
    assert_eq!(
        json["coverage"]["topics"],
        serde_json::json!(["/plant/state", "/reference"])
    );

    let csv_dir = dir.join("csv");
    let out = analyze(&[
        path.to_str().unwrap(),
        "--start",
        "2",
        "--end",
        "2.5",
        "--csv",
        csv_dir.to_str().unwrap(),
        "--plots",
        dir.join("plots").to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(csv_dir.join("time_series.csv")).unwrap();
    let times: Vec<f64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(times.len(), 501);
    assert!(
        close(times[0], 2.0) && close(times[500], 2.5),
        "{} … {}",
        times[0],
        times[500]
    );
    // Every row has its desired position (the window starts after sample 0).
    assert!(text
        .lines()
        .skip(1)
        .all(|l| !l.split(',').nth(1).unwrap().is_empty()));
    assert!(dir.join("plots").read_dir().unwrap().count() >= 10);
}

/// A window outside the run, an end not after the start, an unknown topic: one line, exit 2.
#[test]
fn bad_windows_and_topics_are_one_line_and_exit_2() {
    let dir = scratch("window-bad");
    let path = record_default(&dir);
    let file = path.to_str().unwrap();
    for (args, words) in [
        (vec!["--start", "30"], "past the run's end"),
        (vec!["--start", "3", "--end", "2"], "is not after --start"),
        (vec!["--start=-1"], "is not a time in the run"),
        (vec!["--topics", "/nope"], "the file has no topic `/nope`"),
    ] {
        let mut all = vec![file];
        all.extend(args.iter().copied());
        let out = analyze(&all);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = common::refused(&out);
        assert!(err.contains(words), "{args:?}: {err}");
        assert!(err.contains(file), "{err}");
    }
}
