//! The engine against an independent FCL engine: fuzzylite (pyfuzzylite, from PyPI), which
//! integrates the centroid numerically. At a resolution of 2·10⁵ samples its answers must equal our
//! exact centroid to 1e-7.
//!
//! `tools/test` creates the Python environment and sets `MM_PYTHON`; without it this test
//! says so and passes, unless `MM_REQUIRE_PYTHON=1` (set by `tools/test` and CI), where a
//! missing environment is a failure.

mod common;

use std::fmt::Write;
use std::path::Path;
use std::process::Command;

use mm::fuzzy::{fcl, Activation, AndMethod, Defuzzification, Engine, FunctionBlock, Membership, OrMethod};

/// fuzzylite's FLL for a function block: point-form terms become `Discrete` (linear between
/// the points, constant outside, as in FCL), singletons `Constant`.
fn to_fll(fb: &FunctionBlock, resolution: u32) -> String {
    let mut s = format!("Engine: {}\n", fb.name);
    let range_of = |terms: &[mm::fuzzy::Term], range: Option<(f64, f64)>| {
        range.unwrap_or_else(|| {
            let xs = terms.iter().flat_map(|t| match &t.membership {
                Membership::Points(p) => p.iter().map(|q| q.0).collect::<Vec<_>>(),
                Membership::Singleton(v) => vec![*v],
            });
            xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                (lo.min(x), hi.max(x))
            })
        })
    };
    let term_line = |s: &mut String, t: &mm::fuzzy::Term| match &t.membership {
        Membership::Points(p) => {
            let _ = write!(s, "  term: {} Discrete", t.name);
            for (x, y) in p {
                let _ = write!(s, " {x:?} {y:?}");
            }
            s.push('\n');
        }
        Membership::Singleton(v) => {
            let _ = writeln!(s, "  term: {} Constant {v:?}", t.name);
        }
    };
    for v in &fb.inputs {
        let (lo, hi) = range_of(&v.terms, v.range);
        let _ = writeln!(
            s,
            "InputVariable: {}\n  enabled: true\n  range: {lo:?} {hi:?}\n  lock-range: false",
            v.name
        );
        v.terms.iter().for_each(|t| term_line(&mut s, t));
    }
    for v in &fb.outputs {
        let (lo, hi) = range_of(&v.terms, v.range);
        let defuzzifier = match v.method {
            Defuzzification::Cog => format!("Centroid {resolution}"),
            Defuzzification::Cogs => "WeightedAverage".into(),
        };
        let _ = writeln!(
            s,
            "OutputVariable: {}\n  enabled: true\n  range: {lo:?} {hi:?}\n  lock-range: false\n  aggregation: Maximum\n  defuzzifier: {defuzzifier}\n  default: {:?}\n  lock-previous: false",
            v.name,
            v.default.unwrap_or(f64::NAN)
        );
        v.terms.iter().for_each(|t| term_line(&mut s, t));
    }
    for b in &fb.rule_blocks {
        let conjunction = match b.and {
            AndMethod::Min => "Minimum",
            AndMethod::Prod => "AlgebraicProduct",
        };
        let disjunction = match b.or {
            OrMethod::Max => "Maximum",
            OrMethod::Asum => "AlgebraicSum",
        };
        let implication = match b.activation {
            Activation::Min => "Minimum",
            Activation::Prod => "AlgebraicProduct",
        };
        let _ = writeln!(
            s,
            "RuleBlock: {}\n  enabled: true\n  conjunction: {conjunction}\n  disjunction: {disjunction}\n  implication: {implication}\n  activation: General",
            if b.name.is_empty() { "rules" } else { &b.name }
        );
        for r in &b.rules {
            let conn = match r.connective {
                mm::fuzzy::Connective::And => " and ",
                mm::fuzzy::Connective::Or => " or ",
            };
            let ants: Vec<String> = r
                .antecedents
                .iter()
                .map(|a| {
                    let v = &fb.inputs[a.input];
                    format!(
                        "{} is {}{}",
                        v.name,
                        if a.negated { "not " } else { "" },
                        v.terms[a.term].name
                    )
                })
                .collect();
            let cons: Vec<String> = r
                .consequents
                .iter()
                .map(|c| {
                    format!(
                        "{} is {}",
                        fb.outputs[c.output].name, fb.outputs[c.output].terms[c.term].name
                    )
                })
                .collect();
            let weight = if r.weight != 1.0 {
                format!(" with {:?}", r.weight)
            } else {
                String::new()
            };
            let _ = writeln!(
                s,
                "  rule: if {} then {}{weight}",
                ants.join(conn),
                cons.join(" and ")
            );
        }
    }
    s
}

fn compare_with_fuzzylite(name: &str, text: &str, points: &[[f64; 2]]) {
    let Some(python) = common::python("fuzzylite comparison") else {
        return;
    };
    let fb = fcl::parse(text, Path::new(name)).unwrap();
    let engine = Engine::new(&fb, Path::new(name)).unwrap();
    let dir = std::env::temp_dir().join(format!("mm-fuzzylite-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let fll = dir.join("rules.fll");
    std::fs::write(&fll, to_fll(&fb, 200_000)).unwrap();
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
        worst = worst.max((ours[0] - t).abs());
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
