//! Issue 21, item 1: no interrupted or terminated run leaves a file that says less than the
//! truth. `mm-record`, `mm-evolve --record` and `mm-sweep` are each stopped by `kill -INT` or
//! `kill -TERM` at 50 points in all (pseudo-random delays from a fixed seed, so a failure
//! reproduces), and every output file they leave must verify, or be absent: no temporary
//! file, no recording that `mm-replay` calls damaged, no rule base without its recording.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::Duration;

use mm::replay::{verify_file, ReplayOptions, Verdict};

fn scratch(test: &str) -> PathBuf {
    common::fresh_scratch("interrupts", test)
}

/// The delays and signals, from splitmix64 over a fixed seed.
struct Points(u64);

impl Points {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// A delay in [lo, hi) milliseconds and INT or TERM.
    fn point(&mut self, lo_ms: u64, hi_ms: u64) -> (Duration, &'static str) {
        let ms = lo_ms + self.next() % (hi_ms - lo_ms);
        let signal = if self.next() % 2 == 0 { "INT" } else { "TERM" };
        (Duration::from_millis(ms), signal)
    }
}

/// Starts `command`, signals it after `delay`, and waits for it.
fn interrupt(mut command: Command, delay: Duration, signal: &str) -> (ExitStatus, String) {
    let child = command
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(delay);
    // The shell's own `kill`: no package needed beyond the shell.
    let _ = Command::new("sh")
        .arg("-c")
        .arg(format!("kill -{signal} {}", child.id()))
        .status();
    let o = child.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(!text.contains("panicked"), "{text}");
    (o.status, text)
}

/// Killed by the signal itself: only before the handler is installed, when nothing is open.
fn died_of_signal(status: &ExitStatus) -> bool {
    use std::os::unix::process::ExitStatusExt;
    status.signal().is_some()
}

/// The files in `dir` whose names contain `part`.
fn files_with(dir: &Path, part: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().contains(part))
        .collect();
    v.sort();
    v
}

fn verified(path: &Path) -> mm::replay::ReplayReport {
    verify_file(path, &ReplayOptions::default()).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn interrupted_and_terminated_runs_leave_files_that_verify_or_none() {
    let mut points = Points(21);
    let mut cases = 0;
    // How each case ended: (tool, "stopped cleanly" / "finished first" / "died at the signal").
    let mut outcomes: std::collections::BTreeMap<(&str, &str), u32> = Default::default();

    // mm-record on a 2 000 s run: 22 points over its first 1.5 s.
    let dir = scratch("record");
    std::fs::write(
        dir.join("long.toml"),
        "name = \"long\"\n[timing]\nduration_s = 2000.0\n",
    )
    .unwrap();
    for case in 0..22 {
        let (delay, signal) = points.point(30, 1500);
        let out = dir.join(format!("run-{case}.mcap"));
        let mut c = Command::new(env!("CARGO_BIN_EXE_mm-record"));
        c.args(["--scenario", "long.toml", "--out"])
            .arg(&out)
            .current_dir(&dir);
        let (status, text) = interrupt(c, delay, signal);
        let what = format!("mm-record, SIG{signal} after {delay:?}: {text}");
        assert!(files_with(&dir, ".partial-").is_empty(), "{what}");
        if died_of_signal(&status) {
            assert!(!out.exists(), "{what}");
            *outcomes.entry(("mm-record", "died at the signal")).or_default() += 1;
        } else {
            *outcomes.entry(("mm-record", "stopped cleanly")).or_default() += 1;
            assert_eq!(status.code(), Some(0), "{what}");
            assert!(text.contains("interrupted: the run stopped early"), "{what}");
            let r = verified(&out);
            assert_eq!(r.verdict, Verdict::Verified, "{what}\n{r}");
            assert!(
                r.verified_to_step > 0 && r.verified_to_step < r.total_steps,
                "{what}\n{r}"
            );
            std::fs::remove_file(&out).unwrap();
        }
        cases += 1;
    }

    // mm-evolve --record: a GA of many short generations, 14 points over its first 2 s.
    let dir = scratch("evolve");
    let config = |generations: u32| {
        format!(
            "seed = 3\n[ga]\npopulation = 6\ngenerations = {generations}\n[[ga.fitness.trajectories]]\nkind = \"move\"\n\
             offset_rad = [0.1, 0.1, 0.1]\nmove_s = 0.2\nhold_s = 0.1\n"
        )
    };
    std::fs::write(dir.join("ga.toml"), config(100_000)).unwrap();
    let mut compared = false;
    for case in 0..14 {
        let (delay, signal) = points.point(30, 2000);
        let (fcl, mcap) = (
            dir.join(format!("ga-{case}.fcl")),
            dir.join(format!("ga-{case}.mcap")),
        );
        let mut c = Command::new(env!("CARGO_BIN_EXE_mm-evolve"));
        c.args(["ga", "--config", "ga.toml", "--threads", "1", "--out"])
            .arg(&fcl)
            .arg("--record")
            .arg(&mcap)
            .current_dir(&dir);
        let (status, text) = interrupt(c, delay, signal);
        let what = format!("mm-evolve, SIG{signal} after {delay:?}: {text}");
        assert!(files_with(&dir, ".partial-").is_empty(), "{what}");
        if died_of_signal(&status) {
            assert!(!fcl.exists() && !mcap.exists(), "{what}");
            *outcomes.entry(("mm-evolve", "died at the signal")).or_default() += 1;
            cases += 1;
            continue;
        }
        *outcomes.entry(("mm-evolve", "stopped cleanly")).or_default() += 1;
        assert_eq!(status.code(), Some(0), "{what}");
        let generations: u32 = text
            .split("interrupted after generation ")
            .nth(1)
            .and_then(|t| t.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("{what}"));
        // The rule base loads, and the recording is whole: every generation from 0 on, its
        // summary, and the rule base as its attachment.
        let rules = std::fs::read_to_string(&fcl).unwrap();
        mm::scenario::RuleBase::parse(rules.clone(), fcl.clone()).unwrap();
        let bytes = std::fs::read(&mcap).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary section");
        let messages: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap_or_else(|e| panic!("{what}: {e}")))
            .collect();
        assert_eq!(messages.len() as u32, generations + 1, "{what}");
        let attached = summary
            .attachment_indexes
            .iter()
            .find(|a| a.name == mm::format::names::ATTACH_RESULT)
            .map(|a| mcap::read::attachment(&bytes, a).unwrap().data.into_owned())
            .unwrap_or_else(|| panic!("{what}: no evolved rule base attached"));
        assert_eq!(attached, rules.as_bytes(), "{what}");
        // Once: the interrupted run's rules are those of a run asked for that many
        // generations (the header comment says how each was run; the rules after it agree).
        if !compared && generations >= 2 {
            compared = true;
            std::fs::write(dir.join("g.toml"), config(generations)).unwrap();
            let o = Command::new(env!("CARGO_BIN_EXE_mm-evolve"))
                .args(["ga", "--config", "g.toml", "--threads", "2", "--out", "g.fcl"])
                .current_dir(&dir)
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let body = |t: &str| t.split_once("*)").unwrap().1.to_string();
            let whole = std::fs::read_to_string(dir.join("g.fcl")).unwrap();
            assert_eq!(body(&rules), body(&whole), "{what}");
        }
        std::fs::remove_file(&fcl).unwrap();
        std::fs::remove_file(&mcap).unwrap();
        cases += 1;
    }
    assert!(compared, "no interrupted evolution reached generation 2");

    // mm-sweep writing recordings: 14 points over its first 2.5 s.
    let dir = scratch("sweep");
    std::fs::write(
        dir.join("s.toml"),
        "[set]\n\"timing.duration_s\" = 20.0\n\"task.move_duration_s\" = 2.0\n\"metrics.max_error_after_settle_m\" = 1000.0\n\
         [axes]\n\"arm.payload_kg\" = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5]\n\"initial.heading_rad\" = [0.0, 1.0]\n",
    )
    .unwrap();
    let mut resumed_summary = None;
    for case in 0..14 {
        // The sweep takes ~3 s on two cores.
        let (delay, signal) = points.point(30, 2500);
        let out = dir.join(format!("out-{case}"));
        let mut c = Command::new(env!("CARGO_BIN_EXE_mm-sweep"));
        c.args(["s.toml", "--threads", "2", "--out"])
            .arg(&out)
            .current_dir(&dir);
        let (status, text) = interrupt(c, delay, signal);
        let what = format!("mm-sweep, SIG{signal} after {delay:?}: {text}");
        if died_of_signal(&status) {
            assert!(!out.exists() || files_with(&out, "").is_empty(), "{what}");
            *outcomes.entry(("mm-sweep", "died at the signal")).or_default() += 1;
            cases += 1;
            continue;
        }
        assert!(files_with(&out, ".partial-").is_empty(), "{what}");
        let recordings: Vec<PathBuf> = files_with(&out, "run-")
            .into_iter()
            .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
            .collect();
        // Each finished run left its entry for `--resume` beside its recording.
        let entries = files_with(&out, ".json")
            .into_iter()
            .filter(|p| p.to_string_lossy().contains("run-"))
            .count();
        assert_eq!(entries, recordings.len(), "{what}");
        match status.code() {
            // Interrupted: no summary of part of the grid; it says what was kept.
            Some(130) => {
                *outcomes.entry(("mm-sweep", "stopped cleanly")).or_default() += 1;
                assert!(!out.join("summary.json").exists(), "{what}");
                assert!(
                    text.contains(&format!(
                        "{} of 16 runs finished, no summary was written",
                        recordings.len()
                    )),
                    "{what}"
                );
            }
            // Finished before the signal.
            Some(0) => {
                *outcomes.entry(("mm-sweep", "finished first")).or_default() += 1;
                assert_eq!(recordings.len(), 16, "{what}");
            }
            other => panic!("exit {other:?}: {what}"),
        }
        for r in &recordings {
            let report = verified(r);
            assert_eq!(report.verdict, Verdict::Verified, "{what}\n{report}");
            assert_eq!(report.verified_to_step, report.total_steps, "{what}\n{report}");
        }
        // Once, an interrupted sweep resumed: it keeps what was finished, runs the rest, and
        // its summary is the bytes of the sweep that finished before its signal.
        if status.code() == Some(130) && resumed_summary.is_none() && !recordings.is_empty() {
            let o = Command::new(env!("CARGO_BIN_EXE_mm-sweep"))
                .args(["s.toml", "--threads", "2", "--resume"])
                .arg(&out)
                .current_dir(&dir)
                .output()
                .unwrap();
            let said = String::from_utf8_lossy(&o.stdout);
            assert_eq!(
                o.status.code(),
                Some(0),
                "{what}: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            assert!(
                said.contains(&format!("{} of 16 runs kept", recordings.len())),
                "{what}: {said}"
            );
            resumed_summary = Some((
                out.clone(),
                std::fs::read_to_string(out.join("summary.json")).unwrap(),
            ));
        }
        cases += 1;
    }
    // The summaries name their own directories' files; with those made alike, the resumed
    // one is the unbroken sweep's.
    let (resumed_dir, resumed_text) =
        resumed_summary.expect("no interrupted sweep had a finished run to resume");
    let whole = dir.join("whole");
    let o = Command::new(env!("CARGO_BIN_EXE_mm-sweep"))
        .args(["s.toml", "--threads", "2", "--out"])
        .arg(&whole)
        .current_dir(&dir)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let whole_text = std::fs::read_to_string(whole.join("summary.json")).unwrap();
    assert_eq!(
        resumed_text.replace(&resumed_dir.display().to_string(), "OUT"),
        whole_text.replace(&whole.display().to_string(), "OUT"),
        "the resumed sweep's summary differs from an unbroken one's"
    );
    assert_eq!(cases, 50);
    println!("{outcomes:?}");
    // The points are where the tools are at work, not before or after it (here all 50 are;
    // a faster machine finishes some sweeps first, hence the margin).
    for tool in ["mm-record", "mm-evolve", "mm-sweep"] {
        let clean = outcomes.get(&(tool, "stopped cleanly")).copied().unwrap_or(0);
        assert!(clean >= 5, "{tool}: {outcomes:?}");
    }
}

mod common;
