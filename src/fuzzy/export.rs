//! Rule bases for other engines: C++ fuzzylite 6's FCL dialect and its own FLL.
//!
//! mm's FCL is plain IEC 61131-7, which fuzzylite 6's importer does not take as it is: it stops
//! at the first `(* *)` comment, wants `ACCU` inside `DEFUZZIFY` rather than the `RULEBLOCK`,
//! and parses rules with its own lower-case keywords (`if`, `is`, `and`), so an upper-case
//! `IF … IS …` rule loads but never fires. ARCHITECTURE.md "Rule bases for other engines".
//!
//! Two semantic differences are bridged, not just the syntax:
//! - **COGS.** fuzzylite's `WeightedAverage` sums every rule's activation separately, where mm's
//!   COGS (IEC 61131-7 §5.4) first accumulates each output term's activations by MAX. Rules
//!   that share a COGS consequent are therefore written as one rule whose antecedent is the
//!   disjunction of theirs, `(a is X and b is Y) or (a is Z and b is W)`, which fuzzylite
//!   evaluates with MAX: the same α per term. Where that cannot be exact (the block's OR is not
//!   MAX, or the shared rules carry different weights) the export is refused, naming the rules.
//! - **COG.** fuzzylite integrates the centroid numerically over the output range with a fixed
//!   number of samples (100 through its FCL importer, `resolution` in FLL), mm integrates it
//!   exactly; the outputs agree to the sampling error, O(h²) for a piecewise-linear aggregate.

use std::fmt::Write;
use std::path::Path;

// The one number format of mm's rule-base writers (issue 25).
use super::fcl::format_number as number;
use super::model::*;
use crate::error::{Error, Result};

/// Which of fuzzylite's formats to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dialect {
    /// FCL as fuzzylite 6's `FclImporter` reads it.
    FuzzyliteFcl,
    /// fuzzylite's FuzzyLite Language.
    Fll,
}

impl Dialect {
    /// The names `mm-fuzzy export --to` takes.
    pub fn parse(name: &str) -> Option<Dialect> {
        match name {
            "fuzzylite-fcl" => Some(Dialect::FuzzyliteFcl),
            "fll" => Some(Dialect::Fll),
            _ => None,
        }
    }
}

/// Samples fuzzylite's `Centroid` takes across an output's range when FLL does not say:
/// fuzzylite's own default is 100; 1000 keeps the centroid within ~1e-5 of the exact one on
/// the shipped rule bases at a cost fuzzylite still evaluates in microseconds.
pub const DEFAULT_CENTROID_RESOLUTION: u32 = 1000;

/// Most centroid samples an export may ask fuzzylite for; beyond this fuzzylite's evaluation
/// becomes the slow part and the sampling error is already below f64 print precision.
pub(crate) const MAX_CENTROID_RESOLUTION: u32 = 1_000_000;

/// One rule as fuzzylite will see it: a disjunction of the original rules' antecedents (one
/// member unless rules sharing a COGS consequent were merged), its consequents and weight.
struct ExportRule<'a> {
    members: Vec<&'a Rule>,
    consequents: Vec<&'a Consequent>,
    weight: f64,
}

/// Writes `fb` in `dialect`. `origin` names the source file in a refusal; `resolution` is the
/// FLL centroid's sample count (the FCL dialect cannot carry one).
pub fn export(fb: &FunctionBlock, dialect: Dialect, resolution: u32, origin: &Path) -> Result<String> {
    if !(2..=MAX_CENTROID_RESOLUTION).contains(&resolution) {
        return Err(Error::invalid(
            origin,
            "--resolution",
            format!("must be between 2 and {MAX_CENTROID_RESOLUTION}, got {resolution}"),
        ));
    }
    check_exportable(fb, origin)?;
    let blocks = fb
        .rule_blocks
        .iter()
        .map(|b| export_rules(fb, b, origin))
        .collect::<Result<Vec<_>>>()?;
    Ok(match dialect {
        Dialect::FuzzyliteFcl => write_fcl(fb, &blocks),
        Dialect::Fll => write_fll(fb, &blocks, resolution),
    })
}

/// What fuzzylite has no equivalent for.
fn check_exportable(fb: &FunctionBlock, origin: &Path) -> Result<()> {
    for v in &fb.inputs {
        if let Some(t) = v
            .terms
            .iter()
            .find(|t| matches!(t.membership, Membership::Singleton(_)))
        {
            return Err(Error::invalid(
                origin,
                format!("FUZZIFY {}", v.name),
                format!(
                    "term `{}` is a crisp input singleton, which fuzzylite has no term for",
                    t.name
                ),
            ));
        }
    }
    Ok(())
}

/// Splits each rule by consequent kind and merges the rules that share a COGS term.
fn export_rules<'a>(fb: &'a FunctionBlock, b: &'a RuleBlock, origin: &Path) -> Result<Vec<ExportRule<'a>>> {
    let is_cogs = |c: &Consequent| fb.outputs[c.output].method == Defuzzification::Cogs;
    let mut rules: Vec<ExportRule<'a>> = Vec::new();
    // (output, term) → index into `rules` of the merged COGS rule for that term.
    let mut merged: Vec<((usize, usize), usize)> = Vec::new();
    for r in &b.rules {
        let centroid: Vec<&Consequent> = r.consequents.iter().filter(|c| !is_cogs(c)).collect();
        if !centroid.is_empty() {
            rules.push(ExportRule {
                members: vec![r],
                consequents: centroid,
                weight: r.weight,
            });
        }
        for c in r.consequents.iter().filter(|c| is_cogs(c)) {
            let key = (c.output, c.term);
            match merged.iter().find(|(k, _)| *k == key) {
                Some(&(_, at)) => {
                    let into = &mut rules[at];
                    let first = into.members[0];
                    let term = &fb.outputs[c.output].terms[c.term].name;
                    let refuse = |why: String| {
                        Error::invalid(
                            origin,
                            format!("RULEBLOCK {}", b.name),
                            format!(
                                "rules {} and {} both conclude `{} IS {term}` (COGS): {why}",
                                first.label, r.label, fb.outputs[c.output].name
                            ),
                        )
                    };
                    if r.weight != into.weight {
                        return Err(refuse(format!(
                            "their weights differ ({} and {}), and fuzzylite's weighted average \
                             cannot take the larger of two weighted activations",
                            into.weight, r.weight
                        )));
                    }
                    if b.or != OrMethod::Max {
                        return Err(refuse(
                            "fuzzylite would join them with the block's OR, which is not MAX".into(),
                        ));
                    }
                    into.members.push(r);
                }
                None => {
                    merged.push((key, rules.len()));
                    rules.push(ExportRule {
                        members: vec![r],
                        consequents: vec![c],
                        weight: r.weight,
                    });
                }
            }
        }
    }
    Ok(rules)
}

/// `if … then …` in fuzzylite's rule syntax (shared by both dialects).
fn rule_text(fb: &FunctionBlock, r: &ExportRule<'_>) -> String {
    let mut s = String::from("if ");
    let many = r.members.len() > 1;
    for (m, member) in r.members.iter().enumerate() {
        if m > 0 {
            s.push_str(" or ");
        }
        let parens = many && member.antecedents.len() > 1;
        if parens {
            s.push('(');
        }
        let conn = match member.connective {
            Connective::And => " and ",
            Connective::Or => " or ",
        };
        for (k, a) in member.antecedents.iter().enumerate() {
            if k > 0 {
                s.push_str(conn);
            }
            let input = &fb.inputs[a.input];
            let not = if a.negated { "not " } else { "" };
            let _ = write!(s, "{} is {not}{}", input.name, input.terms[a.term].name);
        }
        if parens {
            s.push(')');
        }
    }
    s.push_str(" then ");
    for (k, c) in r.consequents.iter().enumerate() {
        if k > 0 {
            s.push_str(" and ");
        }
        let output = &fb.outputs[c.output];
        let _ = write!(s, "{} is {}", output.name, output.terms[c.term].name);
    }
    if r.weight != 1.0 {
        let _ = write!(s, " with {}", number(r.weight));
    }
    s
}

fn write_fcl(fb: &FunctionBlock, blocks: &[Vec<ExportRule<'_>>]) -> String {
    let mut s = String::new();
    let name = if fb.name.is_empty() { "mm" } else { &fb.name };
    let _ = writeln!(s, "FUNCTION_BLOCK {name}\n");
    s.push_str("VAR_INPUT\n");
    for v in &fb.inputs {
        let _ = writeln!(s, "  {}: REAL;", v.name);
    }
    s.push_str("END_VAR\n\nVAR_OUTPUT\n");
    for v in &fb.outputs {
        let _ = writeln!(s, "  {}: REAL;", v.name);
    }
    s.push_str("END_VAR\n");
    let term_fcl = |s: &mut String, t: &Term| {
        let _ = write!(s, "  TERM {} :=", t.name);
        match &t.membership {
            Membership::Singleton(v) => {
                let _ = write!(s, " {}", number(*v));
            }
            Membership::Points(p) if p.len() == 1 => {
                let _ = write!(s, " Constant {}", number(p[0].1));
            }
            Membership::Points(p) => {
                for (x, y) in p {
                    let _ = write!(s, " ({}, {})", number(*x), number(*y));
                }
            }
        }
        s.push_str(";\n");
    };
    for v in &fb.inputs {
        let (lo, hi) = v.universe();
        let _ = writeln!(
            s,
            "\nFUZZIFY {}\n  RANGE := ({} .. {});",
            v.name,
            number(lo),
            number(hi)
        );
        for t in &v.terms {
            term_fcl(&mut s, t);
        }
        s.push_str("END_FUZZIFY\n");
    }
    for v in &fb.outputs {
        let (lo, hi) = v.universe();
        let _ = writeln!(
            s,
            "\nDEFUZZIFY {}\n  RANGE := ({} .. {});",
            v.name,
            number(lo),
            number(hi)
        );
        for t in &v.terms {
            term_fcl(&mut s, t);
        }
        let method = v.method.fcl_name();
        let _ = writeln!(s, "  METHOD : {method};\n  ACCU : MAX;");
        match v.default {
            Some(d) => {
                let _ = writeln!(s, "  DEFAULT := {};", number(d));
            }
            None => s.push_str("  DEFAULT := nan | NC;\n"),
        }
        s.push_str("END_DEFUZZIFY\n");
    }
    for (b, rules) in fb.rule_blocks.iter().zip(blocks) {
        let _ = writeln!(
            s,
            "\nRULEBLOCK {}\n  AND : {};\n  OR : {};\n  ACT : {};",
            if b.name.is_empty() { "rules" } else { &b.name },
            b.and.fcl_name(),
            b.or.fcl_name(),
            b.activation.fcl_name()
        );
        for (k, r) in rules.iter().enumerate() {
            let _ = writeln!(s, "  RULE {} : {};", k + 1, rule_text(fb, r));
        }
        s.push_str("END_RULEBLOCK\n");
    }
    s.push_str("\nEND_FUNCTION_BLOCK\n");
    s
}

fn write_fll(fb: &FunctionBlock, blocks: &[Vec<ExportRule<'_>>], resolution: u32) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "Engine: {}", if fb.name.is_empty() { "mm" } else { &fb.name });
    let term_fll = |s: &mut String, t: &Term| {
        let _ = write!(s, "  term: {}", t.name);
        match &t.membership {
            Membership::Singleton(v) => {
                let _ = write!(s, " Constant {}", number(*v));
            }
            Membership::Points(p) if p.len() == 1 => {
                let _ = write!(s, " Constant {}", number(p[0].1));
            }
            Membership::Points(p) => {
                s.push_str(" Discrete");
                for (x, y) in p {
                    let _ = write!(s, " {} {}", number(*x), number(*y));
                }
            }
        }
        s.push('\n');
    };
    for v in &fb.inputs {
        let (lo, hi) = v.universe();
        let _ = writeln!(
            s,
            "InputVariable: {}\n  enabled: true\n  range: {} {}\n  lock-range: false",
            v.name,
            number(lo),
            number(hi)
        );
        for t in &v.terms {
            term_fll(&mut s, t);
        }
    }
    for v in &fb.outputs {
        let (lo, hi) = v.universe();
        let (aggregation, defuzzifier) = match v.method {
            Defuzzification::Cog => ("Maximum".to_string(), format!("Centroid {resolution}")),
            Defuzzification::Cogs => ("none".to_string(), "WeightedAverage TakagiSugeno".to_string()),
        };
        let (default, lock_previous) = match v.default {
            Some(d) => (number(d), false),
            None => ("nan".to_string(), true),
        };
        let _ = writeln!(
            s,
            "OutputVariable: {}\n  enabled: true\n  range: {} {}\n  lock-range: false\n  \
             aggregation: {aggregation}\n  defuzzifier: {defuzzifier}\n  default: {default}\n  \
             lock-previous: {lock_previous}",
            v.name,
            number(lo),
            number(hi)
        );
        for t in &v.terms {
            term_fll(&mut s, t);
        }
    }
    for (b, rules) in fb.rule_blocks.iter().zip(blocks) {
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
            "RuleBlock: {}\n  enabled: true\n  conjunction: {conjunction}\n  disjunction: {disjunction}\n  \
             implication: {implication}\n  activation: General",
            b.name
        );
        for r in rules {
            let _ = writeln!(s, "  rule: {}", rule_text(fb, r));
        }
    }
    s
}
