//! The engine against an independent FCL engine: fuzzylite (pyfuzzylite, from PyPI), which
//! integrates the centroid numerically. At a resolution of 2·10⁵ samples its answers must equal our
//! exact centroid to 1e-7.
//!
//! `tools/test` creates the Python environment and sets `MM_PYTHON`; without it this test
//! says so and passes, unless `MM_REQUIRE_PYTHON=1` (set by `tools/test` and CI), where a
//! missing environment is a failure.
//!
//! The second half runs what `mm-fuzzy export` writes through C++ fuzzylite 6's own
//! command-line tool (Debian's `fuzzylite`, which `tools/test` installs; required when
//! `MM_REQUIRE_FUZZYLITE=1`): every shipped rule base, in both dialects, evaluated by fuzzylite on
//! a grid that reaches past every input's range, against mm's engine.

mod common;

use mm::math::Bounded;
use std::fmt::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use mm::fuzzy::export::{export, Dialect};
use mm::fuzzy::{fcl, Defuzzification, Engine};

fn compare_with_fuzzylite(name: &str, text: &str, points: &[[f64; 2]]) {
    let Some(python) = common::python("fuzzylite comparison") else {
        return;
    };
    let fb = fcl::parse(text, Path::new(name)).unwrap();
    let engine = Engine::new(&fb, Path::new(name)).unwrap();
    let dir = common::scratch("fuzzylite", name);
    let fll = dir.join("rules.fll");
    // The same FLL `mm-fuzzy export --to fll` writes, at a resolution where the sampled
    // centroid is within 1e-7 of the exact one.
    std::fs::write(&fll, export(&fb, Dialect::Fll, 200_000, Path::new(name)).unwrap()).unwrap();
    let mut table = format!("{} {}\n", fb.inputs[0].name, fb.inputs[1].name);
    for p in points {
        let _ = writeln!(table, "{:?} {:?}", p[0], p[1]);
    }
    let pts = dir.join("points.txt");
    std::fs::write(&pts, table).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/fuzzylite_eval.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(&fll)
        .arg(&pts)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "fuzzylite failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let theirs: Vec<f64> = text.lines().map(|l| l.trim().parse().unwrap()).collect();
    assert_eq!(theirs.len(), points.len());
    let mut worst = 0.0f64;
    let mut ours = [0.0];
    for (p, t) in points.iter().zip(&theirs) {
        engine.eval(p, &mut ours);
        worst = worst.at_least((ours[0] - t).abs());
        assert!(
            (ours[0] - t).abs() < 1e-7,
            "{name} at {p:?}: ours {} vs fuzzylite {t}",
            ours[0]
        );
    }
    eprintln!(
        "{name}: {} points, largest difference from fuzzylite {worst:.2e}",
        points.len()
    );
}

fn grid(lo: f64, hi: f64, n: usize) -> Vec<[f64; 2]> {
    let mut out = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let a = lo + (hi - lo) * (i as f64 + 0.37) / n as f64;
            let b = lo + (hi - lo) * (j as f64 + 0.61) / n as f64;
            out.push([a, b]);
        }
    }
    out
}

const PRECOMP: &str = include_str!("../fixtures/rulebases/precompensator.fcl");

#[test]
fn precompensator_matches_fuzzylite() {
    compare_with_fuzzylite("precompensator", PRECOMP, &grid(-1.1, 1.1, 9));
}

#[test]
fn precompensator_with_product_operators_matches_fuzzylite() {
    let text = PRECOMP
        .replace("ACT : MIN;", "ACT : PROD;")
        .replace("AND : MIN;", "AND : PROD;");
    compare_with_fuzzylite("precompensator-prod", &text, &grid(-1.0, 1.0, 7));
}

/// The fuzzylite binary, or `None` (the test skips) when it is absent and not required.
fn fuzzylite_binary() -> Option<PathBuf> {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join("fuzzylite"))
            .find(|p| p.is_file())
    });
    if found.is_none() {
        assert!(
            std::env::var("MM_REQUIRE_FUZZYLITE").as_deref() != Ok("1"),
            "MM_REQUIRE_FUZZYLITE=1 but the fuzzylite binary is not on PATH: apt-get install fuzzylite"
        );
        eprintln!("fuzzylite round trip skipped: no fuzzylite binary (tools/test installs it)");
    }
    found
}

/// A grid over each input's range widened by a fifth on both sides, so that fuzzylite's and
/// mm's handling of inputs past the range (no clamping, terms constant beyond their ends) are
/// compared too.
fn widened_grid(fb: &mm::fuzzy::FunctionBlock, n: usize) -> Vec<[f64; 2]> {
    let span = |i: usize| {
        let (lo, hi) = fb.inputs[i]
            .range
            .expect("shipped rule bases give every input a RANGE");
        let w = 0.2 * (hi - lo);
        (lo - w, hi + w)
    };
    let ((a0, a1), (b0, b1)) = (span(0), span(1));
    let mut out = Vec::new();
    for i in 0..n {
        for j in 0..n {
            // Off-lattice offsets keep points off the terms' breakpoints and the 0.33 steps.
            let a = a0 + (a1 - a0) * (i as f64 + 0.37) / n as f64;
            let b = b0 + (b1 - b0) * (j as f64 + 0.61) / n as f64;
            out.push([a, b]);
        }
    }
    out
}

/// `mm-fuzzy export RULES --to DIALECT`, then `fuzzylite -i … -of fld -d POINTS`; returns
/// fuzzylite's output column and the worst difference from mm's engine, which must be within
/// `tolerance`.
fn export_and_evaluate(fuzzylite: &Path, rules: &Path, dialect: &str, extra: &[&str], tolerance: f64) -> f64 {
    let text = std::fs::read_to_string(rules).unwrap();
    let fb = fcl::parse(&text, rules).unwrap();
    let engine = Engine::new(&fb, rules).unwrap();
    let stem = rules.file_stem().unwrap().to_string_lossy().to_string();
    let dir = common::scratch("fl-cli", &format!("{stem}-{dialect}"));
    let ext = if dialect == "fll" { "fll" } else { "fcl" };
    let exported = dir.join(format!("rules.{ext}"));
    let out = Command::new(env!("CARGO_BIN_EXE_mm-fuzzy"))
        .args(["export"])
        .arg(rules)
        .args(["--to", dialect, "--force", "--out"])
        .arg(&exported)
        .args(extra)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let written = std::fs::read_to_string(&exported).unwrap();
    assert!(!written.contains("(*"), "fuzzylite's importer stops at a comment");

    let points = widened_grid(&fb, 23);
    let mut table = format!("{} {}\n", fb.inputs[0].name, fb.inputs[1].name);
    for p in &points {
        let _ = writeln!(table, "{:?} {:?}", p[0], p[1]);
    }
    let fld = dir.join("points.fld");
    std::fs::write(&fld, table).unwrap();
    let out = Command::new(fuzzylite)
        .arg("-i")
        .arg(&exported)
        .args(["-if", ext, "-of", "fld", "-d"])
        .arg(&fld)
        .args(["-dheader", "false", "-dinputs", "false", "-decimals", "17"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    // fuzzylite prints import errors and exits 0; an error shows as rows that are missing.
    let theirs: Vec<f64> = stdout
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            l.trim()
                .parse()
                .unwrap_or_else(|_| panic!("fuzzylite said: {stdout}"))
        })
        .collect();
    assert_eq!(
        theirs.len(),
        points.len(),
        "fuzzylite said: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut worst = 0.0f64;
    let mut ours = [0.0];
    let mut distinct = Vec::new();
    for (p, t) in points.iter().zip(&theirs) {
        engine.eval(p, &mut ours);
        let d = (ours[0] - t).abs();
        assert!(
            d <= tolerance,
            "{stem} ({dialect}) at {p:?}: mm {} vs fuzzylite {t}",
            ours[0]
        );
        worst = worst.at_least(d);
        if !distinct.iter().any(|v: &f64| (v - t).abs() < 1e-6) {
            distinct.push(*t);
        }
    }
    // A rule base whose rules fuzzylite parsed but never fired would give the default
    // everywhere; the shipped ones vary across the grid (the steer-b base, γ = θ clipped at
    // ±90°, takes 19 values on it).
    assert!(
        distinct.len() > 15,
        "{stem} ({dialect}): fuzzylite gave only {distinct:?}"
    );
    eprintln!(
        "{stem} ({dialect} {extra:?}): {} points, worst |mm − fuzzylite| {worst:.2e}",
        points.len()
    );
    worst
}

/// The midpoint-sampled centroid fuzzylite takes with `n` samples over a range of width `w` is
/// off from the exact one by O(h²), h = w/n: the aggregate is continuous and piecewise linear,
/// and only the samples whose interval holds a kink err, each by O(h²·slope). The constant 5·h²
/// is the bound's, checked to shrink 100-fold with h below.
fn centroid_tolerance(fb: &mm::fuzzy::FunctionBlock, samples: f64) -> f64 {
    let (lo, hi) = fb.outputs[0].range.unwrap();
    let h = (hi - lo) / samples;
    5.0 * h * h
}

#[test]
fn every_shipped_rule_base_evaluates_the_same_in_fuzzylite_in_both_dialects() {
    let Some(fuzzylite) = fuzzylite_binary() else {
        return;
    };
    let names = common::fixture_files("rulebases", "fcl");
    assert!(names.len() >= 4, "{names:?}");
    for rules in &names {
        let fb = fcl::parse(&std::fs::read_to_string(rules).unwrap(), rules).unwrap();
        match fb.outputs[0].method {
            // Weighted average of singletons: exact in both engines up to rounding.
            Defuzzification::Cogs => {
                for dialect in ["fuzzylite-fcl", "fll"] {
                    export_and_evaluate(&fuzzylite, rules, dialect, &[], 1e-9);
                }
            }
            Defuzzification::Cog => {
                // fuzzylite's FCL importer samples 100 points; FLL carries the resolution.
                let coarse = centroid_tolerance(&fb, 100.0);
                let fcl_worst = export_and_evaluate(&fuzzylite, rules, "fuzzylite-fcl", &[], coarse);
                let fine = centroid_tolerance(&fb, 1000.0);
                let fll_worst =
                    export_and_evaluate(&fuzzylite, rules, "fll", &["--resolution", "1000"], fine);
                let ll_worst =
                    export_and_evaluate(&fuzzylite, rules, "fll", &["--resolution", "100"], coarse);
                // Ten times the samples, about a hundredth of the error: what is left is
                // fuzzylite's sampling, not a different rule base.
                assert!(
                    fll_worst * 30.0 < ll_worst,
                    "{}: {fll_worst} vs {ll_worst}",
                    rules.display()
                );
                assert!(
                    fcl_worst > 0.0 && (fcl_worst - ll_worst).abs() < 1e-12,
                    "{fcl_worst} vs {ll_worst}"
                );
            }
        }
    }
}

/// Rules that share a COGS consequent are joined into one `or` rule for fuzzylite, whose
/// weighted average does not accumulate by term; without the join the hand-designed platform
/// base differs by up to 3°. A merge that cannot be exact is refused.
#[test]
fn rules_sharing_a_cogs_term_with_different_weights_are_refused() {
    let text = "FUNCTION_BLOCK t\nVAR_INPUT\n x : REAL;\nEND_VAR\nVAR_OUTPUT\n y : REAL;\nEND_VAR\n\
        FUZZIFY x\n TERM a := (0, 1) (1, 0);\n TERM b := (0, 0) (1, 1);\nEND_FUZZIFY\n\
        DEFUZZIFY y\n TERM lo := -1;\n TERM hi := 1;\n METHOD : COGS;\n DEFAULT := 0;\nEND_DEFUZZIFY\n\
        RULEBLOCK r\n AND : MIN;\n OR : MAX;\n ACT : MIN;\n ACCU : MAX;\n\
        RULE 1 : IF x IS a THEN y IS lo;\n RULE 2 : IF x IS b THEN y IS lo WITH 0.5;\n\
        RULE 3 : IF x IS b THEN y IS hi;\nEND_RULEBLOCK\nEND_FUNCTION_BLOCK\n";
    let fb = fcl::parse(text, Path::new("t.fcl")).unwrap();
    let err = export(&fb, Dialect::Fll, 1000, Path::new("t.fcl"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("t.fcl") && err.contains("rules 1 and 2") && err.contains("weights differ"),
        "{err}"
    );
    // Equal weights merge, and the merged rule is what fuzzylite is given.
    let equal = text.replace(" WITH 0.5", "");
    let fb = fcl::parse(&equal, Path::new("t.fcl")).unwrap();
    let fll = export(&fb, Dialect::Fll, 1000, Path::new("t.fcl")).unwrap();
    assert!(fll.contains("rule: if x is a or x is b then y is lo\n"), "{fll}");
    assert!(fll.contains("rule: if x is b then y is hi\n"), "{fll}");
}
