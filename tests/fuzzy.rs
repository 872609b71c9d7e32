#![allow(clippy::disallowed_methods)] // independent derivations use std's libm on purpose: compared within tolerances, not bits
//! The fuzzy engine against a second, deliberately naive implementation (sampled centroid at
//! high resolution), hand-computed values, and the FCL reader/writer.

use std::path::Path;

use mm::fuzzy::{fcl, Activation, AndMethod, Connective, Defuzzification, Engine, FunctionBlock, Membership};

const PRECOMP: &str = include_str!("../fixtures/rulebases/precompensator.fcl");
/// The first design's base (turn-and-drive), whose values are worked out by hand below.
const PLATFORM: &str = include_str!("../fixtures/rulebases/platform-turn-and-drive.fcl");
/// The default base (steer-b), which claims γ = θ exactly.
const STEER_B: &str = include_str!("../fixtures/rulebases/platform.fcl");

fn parse(text: &str) -> FunctionBlock {
    fcl::parse(text, Path::new("test.fcl")).unwrap()
}

fn engine(fb: &FunctionBlock) -> Engine {
    Engine::new(fb, Path::new("test.fcl")).unwrap()
}

/// Linear interpolation through the points, constant outside: written again here on purpose.
fn naive_degree(m: &Membership, x: f64) -> f64 {
    match m {
        Membership::Singleton(v) => (x == *v) as u8 as f64,
        Membership::Points(p) => {
            if x <= p[0].0 {
                return p[0].1;
            }
            if x >= p[p.len() - 1].0 {
                return p[p.len() - 1].1;
            }
            let k = p.iter().position(|q| q.0 >= x).unwrap();
            let (a, b) = (p[k - 1], p[k]);
            a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0)
        }
    }
}

/// Mamdani inference straight from the definitions, the centroid by the midpoint rule on
/// `samples` points of the output range.
fn naive_eval(fb: &FunctionBlock, inputs: &[f64], samples: usize) -> Vec<f64> {
    let mut out = Vec::new();
    for (o, var) in fb.outputs.iter().enumerate() {
        let mut alpha = vec![0.0f64; var.terms.len()];
        let mut act = Activation::Min;
        for block in &fb.rule_blocks {
            for rule in &block.rules {
                let degrees: Vec<f64> = rule
                    .antecedents
                    .iter()
                    .map(|a| {
                        let d = naive_degree(&fb.inputs[a.input].terms[a.term].membership, inputs[a.input]);
                        if a.negated {
                            1.0 - d
                        } else {
                            d
                        }
                    })
                    .collect();
                let strength = match (rule.connective, block.and) {
                    (Connective::And, AndMethod::Min) => degrees.iter().copied().fold(1.0, f64::min),
                    (Connective::And, AndMethod::Prod) => degrees.iter().product(),
                    (Connective::Or, _) => degrees.iter().copied().fold(0.0, f64::max),
                } * rule.weight;
                for c in rule.consequents.iter().filter(|c| c.output == o) {
                    alpha[c.term] = alpha[c.term].max(strength);
                    act = block.activation;
                }
            }
        }
        let value = match var.method {
            Defuzzification::Cogs => {
                let num: f64 = alpha
                    .iter()
                    .zip(&var.terms)
                    .map(|(a, t)| a * t.membership.peak())
                    .sum();
                let den: f64 = alpha.iter().sum();
                if den > 0.0 {
                    num / den
                } else {
                    var.default.unwrap_or(f64::NAN)
                }
            }
            Defuzzification::Cog => {
                let (lo, hi) = var.range.unwrap();
                let h = (hi - lo) / samples as f64;
                let (mut area, mut moment) = (0.0, 0.0);
                for k in 0..samples {
                    let x = lo + (k as f64 + 0.5) * h;
                    let mut y = 0.0f64;
                    for (t, a) in var.terms.iter().zip(&alpha) {
                        let mu = naive_degree(&t.membership, x);
                        y = y.max(match act {
                            Activation::Min => mu.min(*a),
                            Activation::Prod => mu * a,
                        });
                    }
                    area += y * h;
                    moment += x * y * h;
                }
                if area > 0.0 {
                    moment / area
                } else {
                    var.default.unwrap_or(f64::NAN)
                }
            }
        };
        out.push(value);
    }
    out
}

/// Deterministic pseudo-random points in a box (a tiny LCG: no global RNG in tests either).
fn points(n: usize, lo: [f64; 2], hi: [f64; 2], seed: u64) -> Vec<[f64; 2]> {
    let mut s = seed;
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..n)
        .map(|_| [lo[0] + (hi[0] - lo[0]) * next(), lo[1] + (hi[1] - lo[1]) * next()])
        .collect()
}

fn assert_matches_naive(text: &str, lo: [f64; 2], hi: [f64; 2], tolerance: f64) {
    let fb = parse(text);
    let e = engine(&fb);
    let mut out = [0.0];
    let mut worst = 0.0f64;
    for p in points(60, lo, hi, 7) {
        e.eval(&p, &mut out);
        let naive = naive_eval(&fb, &p, 200_000)[0];
        worst = worst.max((out[0] - naive).abs());
        assert!(
            (out[0] - naive).abs() < tolerance,
            "at {p:?}: exact {} vs sampled {naive}",
            out[0]
        );
    }
    // A coarse sampling must visibly disagree, or the comparison could not fail.
    let p = [0.41, -0.23];
    e.eval(&p, &mut out);
    let coarse = naive_eval(&fb, &p, 7)[0];
    assert!(
        (coarse - out[0]).abs() > 1e-4,
        "coarse {coarse} vs exact {}",
        out[0]
    );
    assert!(worst < tolerance);
}

#[test]
fn exact_centroid_equals_high_resolution_sampling_min_activation() {
    assert_matches_naive(PRECOMP, [-1.2, -1.2], [1.2, 1.2], 1e-7);
}

#[test]
fn exact_centroid_equals_high_resolution_sampling_prod_activation_and_prod_and() {
    let text = PRECOMP
        .replace("ACT : MIN;", "ACT : PROD;")
        .replace("AND : MIN;", "AND : PROD;");
    let fb = parse(&text);
    assert_eq!(fb.rule_blocks[0].activation, Activation::Prod);
    assert_matches_naive(&text, [-1.0, -1.0], [1.0, 1.0], 1e-7);
}

#[test]
fn exact_centroid_handles_overlapping_irregular_terms() {
    // Three wide, unevenly overlapping output terms so that clipped lines cross inside
    // intervals, plus a trapezoid and a shoulder.
    let text = r#"
FUNCTION_BLOCK odd
VAR_INPUT a : REAL; b : REAL; END_VAR
VAR_OUTPUT y : REAL; END_VAR
FUZZIFY a
  TERM lo := (0, 1) (1, 0);
  TERM mid := (0, 0) (0.4, 1) (1, 0);
  TERM hi := (0, 0) (1, 1);
END_FUZZIFY
FUZZIFY b
  TERM lo := (0, 1) (1, 0);
  TERM hi := (0, 0) (1, 1);
END_FUZZIFY
DEFUZZIFY y
  TERM left := (-2, 1) (0.5, 0);
  TERM wide := (-1.5, 0) (-0.2, 1) (0.3, 1) (1.8, 0);
  TERM right := (-0.5, 0) (2, 1);
  METHOD : COG;
  DEFAULT := 0;
  RANGE := (-2 .. 2);
END_DEFUZZIFY
RULEBLOCK r
  AND : MIN; ACT : MIN; ACCU : MAX;
  RULE 1 : IF a IS lo AND b IS lo THEN y IS left;
  RULE 2 : IF a IS mid THEN y IS wide;
  RULE 3 : IF a IS hi OR b IS hi THEN y IS right;
  RULE 4 : IF a IS NOT mid AND b IS lo THEN y IS wide WITH 0.5;
END_RULEBLOCK
END_FUNCTION_BLOCK
"#;
    assert_matches_naive(text, [0.0, 0.0], [1.0, 1.0], 1e-7);
}

#[test]
fn precompensator_values_by_hand() {
    let e = engine(&parse(PRECOMP));
    let mut out = [0.0];
    // Only (ZE, ZE) → ZE fires, fully: the symmetric triangle's centroid is 0.
    e.eval(&[0.0, 0.0], &mut out);
    assert_eq!(out[0], 0.0);
    // Only (PB, PB) → PB fires: the right half of PB's triangle survives the range,
    // a right triangle on [0.66, 1] rising to 1, centroid at 0.66 + 2/3 · 0.34.
    e.eval(&[1.0, 1.0], &mut out);
    assert!((out[0] - (0.66 + 2.0 / 3.0 * 0.34)).abs() < 1e-14, "{}", out[0]);
    // Odd symmetry of the diagonal table.
    for p in points(20, [-1.0, -1.0], [1.0, 1.0], 3) {
        let mut neg = [0.0];
        e.eval(&p, &mut out);
        e.eval(&[-p[0], -p[1]], &mut neg);
        assert!((out[0] + neg[0]).abs() < 1e-12, "{p:?}: {} vs {}", out[0], neg[0]);
    }
    // Along the diagonal the correction has the sign of the error. (It is not monotone:
    // Mamdani COG with max aggregation dips where a new term starts to fire.)
    for k in 1..=20 {
        let x = k as f64 * 0.05;
        e.eval(&[x, x], &mut out);
        assert!(out[0] > 0.0, "{x}: {}", out[0]);
    }
}

/// The steer-b base's claim (ARCHITECTURE.md, "The platform controller"): with its θ terms a
/// partition of unity, each singleton at its term's peak and AND = PROD, COGS interpolates the
/// peaks linearly and γ is θ itself, for every ρ; and by hand at one point between two ρ
/// terms and two θ terms.
#[test]
fn the_steer_b_base_steers_straight_at_the_goal() {
    let e = engine(&parse(STEER_B));
    let mut out = [0.0];
    // ρ = 0.03 m: VS 0.5, S 0.5. θ = 20°: PZ (10°) 0.5, PS (30°) 0.5. PROD: each term's α is
    // max(0.5 · 0.5, 0.5 · 0.5) = 0.25, so γ = (10 · 0.25 + 30 · 0.25) / 0.5 = 20°.
    e.eval(&[0.03, 20.0], &mut out);
    assert!((out[0] - 20.0).abs() < 1e-12, "{}", out[0]);
    for rho_m in [0.0, 0.004, 0.01, 0.03, 0.12, 0.5, 0.9, 3.0] {
        for k in 0..=360 {
            let theta_deg = -90.0 + 0.5 * k as f64;
            e.eval(&[rho_m, theta_deg], &mut out);
            assert!(
                (out[0] - theta_deg).abs() < 1e-12,
                "rho {rho_m}, theta {theta_deg}: gamma {}",
                out[0]
            );
        }
    }
}

#[test]
fn platform_cogs_by_hand() {
    let fb = parse(PLATFORM);
    let e = engine(&fb);
    let mut out = [0.0];
    // ρ = 1 m is fully B; θ = 40° is fully PS → PM (60°).
    e.eval(&[1.0, 40.0], &mut out);
    assert!((out[0] - 60.0).abs() < 1e-12);
    // θ = 70°: PS 0.5, PM 0.5 → (PM 60° · 0.5 + PB 90° · 0.5) / 1 = 75°.
    e.eval(&[1.0, 70.0], &mut out);
    assert!((out[0] - 75.0).abs() < 1e-12, "{}", out[0]);
    // At the goal the platform does not steer.
    e.eval(&[0.0, 120.0], &mut out);
    assert_eq!(out[0], 0.0);
    assert_eq!(naive_eval(&fb, &[0.3, -25.0], 10)[0], {
        e.eval(&[0.3, -25.0], &mut out);
        out[0]
    });
}

#[test]
fn firing_strengths_are_reported_per_rule() {
    let fb = parse(PRECOMP);
    let e = engine(&fb);
    let mut out = [0.0];
    let mut firing = vec![0.0; e.rule_count()];
    e.eval_with_firing(&[0.165, 0.0], &mut out, &mut firing);
    // e is halfway between ZE and PS, de exactly ZE: rules (ZE, ZE) and (PS, ZE) at 0.5.
    let fired: Vec<usize> = (0..49).filter(|&k| firing[k] > 0.0).collect();
    assert_eq!(fired, vec![3 * 7 + 3, 4 * 7 + 3]);
    assert!((firing[24] - 0.5).abs() < 1e-12);
}

#[test]
fn written_fcl_reads_back_identically() {
    for text in [PRECOMP, PLATFORM] {
        let fb = parse(text);
        let written = fcl::write(&fb);
        let again = parse(&written);
        assert_eq!(fb, again);
        assert_eq!(written, fcl::write(&again));
    }
}

#[test]
fn fuzzylite_dialect_reads_like_iec() {
    // fuzzylite: ACCU inside DEFUZZIFY, Triangle terms, DEFAULT := nan.
    let fuzzylite = r#"
FUNCTION_BLOCK precompensator
VAR_INPUT
  e: REAL;
  de: REAL;
END_VAR
VAR_OUTPUT
  m: REAL;
END_VAR
FUZZIFY e
  RANGE := (-1.000 .. 1.000);
  TERM N := Triangle -2.000 -1.000 0.000;
  TERM Z := Triangle -1.000 0.000 1.000;
  TERM P := Triangle 0.000 1.000 2.000;
END_FUZZIFY
FUZZIFY de
  RANGE := (-1.000 .. 1.000);
  TERM N := Triangle -2.000 -1.000 0.000;
  TERM P := Triangle 0.000 1.000 2.000;
END_FUZZIFY
DEFUZZIFY m
  RANGE := (-1.000 .. 1.000);
  TERM N := Triangle -1.500 -1.000 -0.500;
  TERM Z := Trapezoid -0.500 -0.100 0.100 0.500;
  TERM P := Triangle 0.500 1.000 1.500;
  METHOD : COG;
  ACCU : MAX;
  DEFAULT := nan;
END_DEFUZZIFY
RULEBLOCK
  AND : MIN;
  ACT : MIN;
  RULE 1 : if e is N and de is N then m is N;
  RULE 2 : if e is Z then m is Z;
  RULE 3 : if e is P or de is P then m is P;
END_RULEBLOCK
END_FUNCTION_BLOCK
"#;
    let iec = r#"
FUNCTION_BLOCK precompensator
VAR_INPUT e : REAL; de : REAL; END_VAR
VAR_OUTPUT m : REAL; END_VAR
FUZZIFY e
  TERM N := (-2, 0) (-1, 1) (0, 0);
  TERM Z := (-1, 0) (0, 1) (1, 0);
  TERM P := (0, 0) (1, 1) (2, 0);
  RANGE := (-1 .. 1);
END_FUZZIFY
FUZZIFY de
  TERM N := (-2, 0) (-1, 1) (0, 0);
  TERM P := (0, 0) (1, 1) (2, 0);
  RANGE := (-1 .. 1);
END_FUZZIFY
DEFUZZIFY m
  TERM N := (-1.5, 0) (-1, 1) (-0.5, 0);
  TERM Z := (-0.5, 0) (-0.1, 1) (0.1, 1) (0.5, 0);
  TERM P := (0.5, 0) (1, 1) (1.5, 0);
  METHOD : COG;
  DEFAULT := NC;
  RANGE := (-1 .. 1);
END_DEFUZZIFY
RULEBLOCK No1
  AND : MIN; ACT : MIN; ACCU : MAX;
  RULE 1 : IF e IS N AND de IS N THEN m IS N;
  RULE 2 : IF e IS Z THEN m IS Z;
  RULE 3 : IF e IS P OR de IS P THEN m IS P;
END_RULEBLOCK
END_FUNCTION_BLOCK
"#;
    let a = parse(fuzzylite);
    let b = parse(iec);
    assert_eq!(a.inputs, b.inputs);
    assert_eq!(a.outputs, b.outputs);
    let (ea, eb) = (engine(&a), engine(&b));
    let (mut oa, mut ob) = ([0.0], [0.0]);
    for p in points(50, [-1.0, -1.0], [1.0, 1.0], 11) {
        ea.eval(&p, &mut oa);
        eb.eval(&p, &mut ob);
        assert_eq!(oa[0].to_bits(), ob[0].to_bits());
    }
    assert_eq!(
        a.outputs[0].default, None,
        "fuzzylite's `nan` default is FCL's NC"
    );
}

#[test]
fn default_applies_when_no_rule_fires() {
    let text = PRECOMP.replace("RULE 25 : IF e IS ZE AND de IS ZE THEN m IS ZE;", "");
    let fb = parse(&text);
    assert_eq!(fb.rule_count(), 48);
    let e = engine(&fb);
    let mut out = [1.0];
    e.eval(&[0.0, 0.0], &mut out);
    assert_eq!(out[0], 0.0, "DEFAULT := 0.0");
    let nc = parse(&text.replace("DEFAULT := 0.0;", "DEFAULT := NC;"));
    engine(&nc).eval(&[0.0, 0.0], &mut out);
    assert!(out[0].is_nan());
    engine(&fb).eval(&[f64::NAN, 0.0], &mut out);
    assert!(out[0].is_nan());
}

fn parse_error(text: &str) -> String {
    fcl::parse(text, Path::new("rules/bad.fcl"))
        .unwrap_err()
        .to_string()
}

#[test]
fn parse_errors_name_file_line_and_column() {
    let bad_term = PRECOMP.replacen("THEN m IS NB;", "THEN m IS XX;", 1);
    let line = bad_term.lines().position(|l| l.contains("m IS XX")).unwrap() + 1;
    let column = bad_term.lines().nth(line - 1).unwrap().find("XX").unwrap() + 1;
    assert_eq!(
        parse_error(&bad_term),
        format!("rules/bad.fcl:{line}:{column}: output `m` has no term `XX`")
    );

    let missing_semicolon = "FUNCTION_BLOCK f\nVAR_INPUT\n  x : REAL\nEND_VAR\n";
    assert_eq!(
        parse_error(missing_semicolon),
        "rules/bad.fcl:4:1: expected `;`, found `END_VAR`"
    );

    let bad_number = "FUNCTION_BLOCK f\nVAR_INPUT x : REAL; END_VAR\nFUZZIFY x\n  TERM a := (0, 1) (1, 1.5);\nEND_FUZZIFY\n";
    assert_eq!(
        parse_error(bad_number),
        "rules/bad.fcl:4:24: membership degree 1.5 is outside [0, 1]"
    );

    let unterminated = "FUNCTION_BLOCK f (* never closed";
    assert_eq!(
        parse_error(unterminated),
        "rules/bad.fcl:1:18: comment is never closed"
    );

    let truncated = &PRECOMP[..PRECOMP.len() / 2];
    assert!(
        parse_error(truncated).starts_with("rules/bad.fcl:"),
        "{}",
        parse_error(truncated)
    );

    let unsupported = PRECOMP.replace("METHOD : COG;", "METHOD : MM;");
    assert!(parse_error(&unsupported).contains("METHOD `MM` is not supported"));

    let unsorted = PRECOMP.replacen("(-1.0, 1.0) (-0.66, 0.0)", "(-0.66, 0.0) (-1.0, 1.0)", 1);
    assert!(parse_error(&unsorted).contains("points must be in increasing x"));
}

#[test]
fn garbage_never_panics() {
    // Every prefix and a set of byte-level corruptions either parse or give a located error.
    for cut in (0..PRECOMP.len()).step_by(37) {
        if let Err(e) = fcl::parse(&PRECOMP[..cut], Path::new("x.fcl")) {
            assert!(e.to_string().starts_with("x.fcl:"));
        }
    }
    let bytes = PRECOMP.as_bytes();
    for k in (0..bytes.len()).step_by(53) {
        let mut b = bytes.to_vec();
        b[k] = b"#);(:=.x9"[k % 9];
        if let Ok(text) = std::str::from_utf8(&b) {
            let _ = fcl::parse(text, Path::new("x.fcl"));
        }
    }
}
