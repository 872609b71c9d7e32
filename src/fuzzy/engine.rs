//! A compiled, allocation-free evaluator of one [`FunctionBlock`].
//!
//! The centroid (COG) is exact: with triangular or any point-form terms, min or product
//! activation and max accumulation, the aggregated output set is piecewise linear, so its area
//! and first moment are sums of closed-form integrals over the pieces. The pieces' ends are
//! (a) every term's points, fixed at compile time, and (b) per evaluation, where a line meets a
//! clipping level or two clipped lines cross. Between consecutive ends the aggregate is one
//! straight line, so the trapezoid and moment formulas integrate it without error.

use std::path::Path;

use super::model::*;
use crate::error::{Error, Result};

/// Most terms one input or output may have, and most output pieces that may overlap in one
/// interval; bounds the stack buffers that keep evaluation free of allocation.
pub(crate) const MAX_TERMS_TOTAL: usize = 256;
const MAX_OVERLAP: usize = 8;
const NO_TERM: u32 = u32::MAX;
const MAX_CANDIDATES: usize = 2 + MAX_OVERLAP + 3 * MAX_OVERLAP * (MAX_OVERLAP - 1) / 2;

#[derive(Debug, Clone, Copy)]
enum InputTerm {
    Points { start: u32, len: u32 },
    Singleton(f64),
}

#[derive(Debug, Clone, Copy)]
struct CompiledRule {
    antecedent_start: u32,
    antecedent_len: u32,
    consequent_start: u32,
    consequent_len: u32,
    connective: Connective,
    and: AndMethod,
    or: OrMethod,
    weight: f64,
}

/// One straight piece of one output term inside one interval of the output universe.
#[derive(Debug, Clone, Copy)]
struct Piece {
    term: u32,
    slope: f64,
    intercept: f64,
}

#[derive(Debug, Clone, Copy)]
struct Interval {
    lo: f64,
    hi: f64,
    piece_start: u32,
    piece_len: u32,
}

#[derive(Debug, Clone)]
struct CompiledOutput {
    method: Defuzzification,
    activation: Activation,
    default: f64,
    term_offset: usize,
    term_count: usize,
    /// COGS: each term's singleton value.
    singletons: Vec<f64>,
    /// COG: the universe cut where any term has a point.
    intervals: Vec<Interval>,
    pieces: Vec<Piece>,
}

#[derive(Debug, Clone)]
/// A rule base compiled for evaluation without allocation: flat term, rule and antecedent tables, rules indexed by their first term.
pub struct Engine {
    input_count: usize,
    input_term_offset: Vec<usize>,
    input_terms: Vec<InputTerm>,
    points: Vec<(f64, f64)>,
    rules: Vec<CompiledRule>,
    /// Rules indexed by their first antecedent's flat input term, for AND rules whose first
    /// antecedent is not negated: such a rule cannot fire unless that term has a non-zero
    /// degree, so evaluation visits only the rules of the (few) active terms.
    /// `by_first_term[by_first_offset[t]..by_first_offset[t + 1]]` are term t's rules.
    by_first_offset: Vec<u32>,
    /// (rule, its second antecedent's flat term or `NO_TERM`): the second term is checked
    /// before the rule is evaluated, which skips most rules of a grid for a few loads.
    by_first_term: Vec<(u32, u32)>,
    /// The rules that must always be evaluated (OR, or a negated first antecedent).
    always: Vec<u32>,
    /// (flat input term index, negated)
    antecedents: Vec<(u32, bool)>,
    /// flat output term index
    consequents: Vec<u32>,
    outputs: Vec<CompiledOutput>,
    output_term_total: usize,
}

impl Engine {
    /// Compiles a function block. `origin` names the file in errors.
    pub fn new(fb: &FunctionBlock, origin: &Path) -> Result<Engine> {
        let invalid = |field: String, message: String| Error::invalid(origin, field, message);
        let (input_term_offset, input_terms, points) = compile_inputs(fb);
        if input_terms.len() > MAX_TERMS_TOTAL {
            return Err(invalid(
                "FUZZIFY".into(),
                format!(
                    "{} input terms in all; at most {MAX_TERMS_TOTAL} are supported",
                    input_terms.len()
                ),
            ));
        }

        let mut output_term_offset = vec![0];
        for v in &fb.outputs {
            output_term_offset.push(output_term_offset.last().unwrap() + v.terms.len());
        }
        let output_term_total = *output_term_offset.last().unwrap();
        if output_term_total > MAX_TERMS_TOTAL {
            return Err(invalid(
                "DEFUZZIFY".into(),
                format!("{output_term_total} output terms in all; at most {MAX_TERMS_TOTAL} are supported"),
            ));
        }

        let (rules, antecedents, consequents, activation) =
            compile_rules(fb, &input_term_offset, &output_term_offset).map_err(|(f, m)| invalid(f, m))?;

        let outputs =
            compile_outputs(fb, &activation, &output_term_offset).map_err(|(f, m)| invalid(f, m))?;

        let (by_first_offset, by_first_term, always) =
            index_by_first_term(&rules, &antecedents, input_terms.len());

        Ok(Engine {
            by_first_offset,
            by_first_term,
            always,
            input_count: fb.inputs.len(),
            input_term_offset,
            input_terms,
            points,
            rules,
            antecedents,
            consequents,
            outputs,
            output_term_total,
        })
    }

    /// How many inputs [`Engine::eval`] takes.
    pub fn input_count(&self) -> usize {
        self.input_count
    }

    /// How many outputs it writes.
    pub fn output_count(&self) -> usize {
        self.outputs.len()
    }

    /// How many rules, in file order (the length of a firing-strength buffer).
    pub fn rule_count(&self) -> usize {
        self.rules.len()
    }

    /// Evaluates the rule base: `inputs` in declaration order, `outputs` filled likewise. A NaN
    /// input gives NaN outputs; an output no rule fires gets its DEFAULT (NaN for NC).
    #[inline]
    pub fn eval(&self, inputs: &[f64], outputs: &mut [f64]) {
        self.eval_inner(inputs, outputs, None);
    }

    /// As [`Engine::eval`], and writes each rule's firing strength (after its weight) into
    /// `firing`, in file order, for tools that ask which rules fired.
    pub fn eval_with_firing(&self, inputs: &[f64], outputs: &mut [f64], firing: &mut [f64]) {
        self.eval_inner(inputs, outputs, Some(firing));
    }

    /// Dispatches to a copy of the evaluator whose stack buffers fit this rule base, so that
    /// small rule bases do not pay for clearing buffers sized for the largest.
    #[inline]
    fn eval_inner(&self, inputs: &[f64], outputs: &mut [f64], firing: Option<&mut [f64]>) {
        let needed = self.input_terms.len().max(self.output_term_total);
        if needed <= 16 {
            self.eval_sized::<16>(inputs, outputs, firing)
        } else if needed <= 64 {
            self.eval_sized::<64>(inputs, outputs, firing)
        } else {
            self.eval_sized::<MAX_TERMS_TOTAL>(inputs, outputs, firing)
        }
    }

    #[inline]
    fn eval_sized<const N: usize>(
        &self,
        inputs: &[f64],
        outputs: &mut [f64],
        mut firing: Option<&mut [f64]>,
    ) {
        assert_eq!(inputs.len(), self.input_count, "wrong number of inputs");
        assert_eq!(outputs.len(), self.outputs.len(), "wrong number of outputs");
        if inputs.iter().any(|x| x.is_nan()) {
            outputs.fill(f64::NAN);
            if let Some(f) = firing {
                f.fill(f64::NAN);
            }
            return;
        }
        let mut degree = [0.0f64; N];
        for (i, &x) in inputs.iter().enumerate() {
            let (start, end) = (self.input_term_offset[i], self.input_term_offset[i + 1]);
            for (d, term) in degree[start..end].iter_mut().zip(&self.input_terms[start..end]) {
                *d = match *term {
                    InputTerm::Singleton(v) => (x == v) as u8 as f64,
                    InputTerm::Points { start, len } => {
                        points_degree(&self.points[start as usize..(start + len) as usize], x)
                    }
                };
            }
        }
        let mut alpha = [0.0f64; N];
        if let Some(f) = firing.as_deref_mut() {
            f.fill(0.0);
        }
        // Max accumulation is exact and order-free, so visiting rules by active term gives
        // the same bits as visiting them in file order.
        let input_term_count = self.input_terms.len();
        for (t, &d) in degree[..input_term_count].iter().enumerate() {
            if d > 0.0 {
                let range = self.by_first_offset[t] as usize..self.by_first_offset[t + 1] as usize;
                for &(k, second) in &self.by_first_term[range] {
                    if second == NO_TERM || degree[second as usize] > 0.0 {
                        self.fire(k as usize, &degree, &mut alpha, firing.as_deref_mut());
                    }
                }
            }
        }
        for &k in &self.always {
            self.fire(k as usize, &degree, &mut alpha, firing.as_deref_mut());
        }
        for (out, value) in self.outputs.iter().zip(outputs.iter_mut()) {
            let alpha = &alpha[out.term_offset..out.term_offset + out.term_count];
            *value = match out.method {
                Defuzzification::Cogs => cogs(alpha, &out.singletons, out.default),
                Defuzzification::Cog => cog(out, alpha),
            };
        }
    }
}

impl Engine {
    #[inline]
    fn fire(&self, k: usize, degree: &[f64], alpha: &mut [f64], firing: Option<&mut [f64]>) {
        let r = &self.rules[k];
        let ants =
            &self.antecedents[r.antecedent_start as usize..(r.antecedent_start + r.antecedent_len) as usize];
        let degree_of = |&(t, negated): &(u32, bool)| {
            let d = degree[t as usize];
            if negated {
                1.0 - d
            } else {
                d
            }
        };
        // Plain comparisons: inputs are known not to be NaN here.
        let strength: f64 = match (r.connective, r.and, r.or) {
            (Connective::And, AndMethod::Min, _) => {
                ants.iter()
                    .map(degree_of)
                    .fold(1.0, |a, d| if d < a { d } else { a })
            }
            (Connective::And, AndMethod::Prod, _) => ants.iter().map(degree_of).product(),
            (Connective::Or, _, OrMethod::Max) => {
                ants.iter()
                    .map(degree_of)
                    .fold(0.0, |a, d| if d > a { d } else { a })
            }
            (Connective::Or, _, OrMethod::Asum) => ants.iter().map(degree_of).fold(0.0, |a, d| a + d - a * d),
        } * r.weight;
        if let Some(f) = firing {
            f[k] = strength;
        }
        if strength > 0.0 {
            for &c in &self.consequents
                [r.consequent_start as usize..(r.consequent_start + r.consequent_len) as usize]
            {
                let a = &mut alpha[c as usize];
                if strength > *a {
                    *a = strength;
                }
            }
        }
    }
}

fn cogs(alpha: &[f64], singletons: &[f64], default: f64) -> f64 {
    let mut num = 0.0;
    let mut den = 0.0;
    for (a, v) in alpha.iter().zip(singletons) {
        num += a * v;
        den += a;
    }
    if den > 0.0 {
        num / den
    } else {
        default
    }
}

/// Cuts the output universe at every term point, and records, per interval, the straight line
/// each non-zero term follows there.
fn compile_cog(v: &OutputVariable, out: &mut CompiledOutput) -> std::result::Result<(), String> {
    let all_points = || {
        v.terms.iter().flat_map(|t| match &t.membership {
            Membership::Points(p) => p.clone(),
            Membership::Singleton(_) => Vec::new(),
        })
    };
    // A COG output has no singletons, so its universe is its RANGE or its points' span.
    let (lo, hi) = v.universe();
    let mut cuts: Vec<f64> = all_points().map(|p| p.0).filter(|x| *x > lo && *x < hi).collect();
    cuts.push(lo);
    cuts.push(hi);
    cuts.sort_by(f64::total_cmp);
    cuts.dedup();
    for w in cuts.windows(2) {
        let (a, b) = (w[0], w[1]);
        let mid = 0.5 * (a + b);
        let piece_start = out.pieces.len() as u32;
        for (ti, t) in v.terms.iter().enumerate() {
            let Membership::Points(p) = &t.membership else {
                continue;
            };
            // The line through the term's values just inside both ends of the interval.
            let (ya, yb) = line_ends(p, a, b, mid);
            if ya == 0.0 && yb == 0.0 {
                continue;
            }
            let slope = (yb - ya) / (b - a);
            out.pieces.push(Piece {
                term: ti as u32,
                slope,
                intercept: ya - slope * a,
            });
        }
        let piece_len = out.pieces.len() as u32 - piece_start;
        if piece_len as usize > MAX_OVERLAP {
            return Err(format!(
                "{piece_len} terms overlap on ({a} .. {b}); at most {MAX_OVERLAP} are supported"
            ));
        }
        out.intervals.push(Interval {
            lo: a,
            hi: b,
            piece_start,
            piece_len,
        });
    }
    Ok(())
}

/// A term's values at the ends of an interval that contains none of its points, read along the
/// segment that covers the interval's middle (so vertical edges at the ends do not leak in).
fn line_ends(p: &[(f64, f64)], a: f64, b: f64, mid: f64) -> (f64, f64) {
    if mid <= p[0].0 {
        return (p[0].1, p[0].1);
    }
    for w in p.windows(2) {
        let ((xa, ya), (xb, yb)) = (w[0], w[1]);
        if mid < xb && xb > xa {
            let at = |x: f64| ya + (yb - ya) * (x - xa) / (xb - xa);
            return (at(a), at(b));
        }
    }
    let last = p[p.len() - 1].1;
    (last, last)
}

#[inline]
fn cog(out: &CompiledOutput, alpha: &[f64]) -> f64 {
    let mut area2 = 0.0;
    let mut moment6 = 0.0;
    // Active pieces of the current interval: (level, slope, intercept).
    let mut act = [(0.0f64, 0.0f64, 0.0f64); MAX_OVERLAP];
    let prod = out.activation == Activation::Prod;
    for iv in &out.intervals {
        let mut k = 0;
        for p in &out.pieces[iv.piece_start as usize..(iv.piece_start + iv.piece_len) as usize] {
            let a = alpha[p.term as usize];
            if a > 0.0 {
                act[k] = if prod {
                    // α·(m x + c) is itself a line that never exceeds α.
                    (f64::INFINITY, a * p.slope, a * p.intercept)
                } else {
                    (a, p.slope, p.intercept)
                };
                k += 1;
            }
        }
        if k == 0 {
            continue;
        }
        // Accumulate 2·area and 6·moment; the constant factors are applied once at the end.
        let mut piece = |x0: f64, f0: f64, x1: f64, f1: f64| {
            let h = x1 - x0;
            area2 += h * (f0 + f1);
            moment6 += h * (x0 * (2.0 * f0 + f1) + x1 * (f0 + 2.0 * f1));
        };
        if k == 1 {
            // One clipped line: at most one corner, where it meets its level.
            let (level, m, c) = act[0];
            let at = |x: f64| {
                let y = m * x + c;
                if y < level {
                    y
                } else {
                    level
                }
            };
            let corner = if m != 0.0 && level.is_finite() {
                (level - c) / m
            } else {
                f64::NAN
            };
            if corner > iv.lo && corner < iv.hi {
                piece(iv.lo, at(iv.lo), corner, level);
                piece(corner, level, iv.hi, at(iv.hi));
            } else {
                piece(iv.lo, at(iv.lo), iv.hi, at(iv.hi));
            }
            continue;
        }
        if k == 2 {
            envelope::<5>(&act[..k], iv.lo, iv.hi, &mut piece);
        } else if k == 3 {
            envelope::<12>(&act[..k], iv.lo, iv.hi, &mut piece);
        } else {
            envelope::<MAX_CANDIDATES>(&act[..k], iv.lo, iv.hi, &mut piece);
        }
    }
    if area2 > 0.0 {
        // moment / area = (moment6 / 6) / (area2 / 2).
        moment6 / (3.0 * area2)
    } else {
        out.default
    }
}

/// Integrates the upper envelope of clipped lines `(level, slope, intercept)` over (lo, hi)
/// by cutting it wherever a line meets a level or two pieces cross; C bounds the cuts,
/// k + 3k(k−1)/2 for k lines.
#[inline]
fn envelope<const C: usize>(
    act: &[(f64, f64, f64)],
    lo: f64,
    hi: f64,
    piece: &mut impl FnMut(f64, f64, f64, f64),
) {
    let f = |x: f64| {
        let mut y = 0.0f64;
        for &(level, m, c) in act {
            let line = m * x + c;
            let clipped = if line < level { line } else { level };
            if clipped > y {
                y = clipped;
            }
        }
        y
    };
    let mut xs = [0.0f64; C];
    let mut n = 0;
    let mut push = |x: f64| {
        if x > lo && x < hi {
            xs[n] = x;
            n += 1;
        }
    };
    for (i, &(li, mi, ci)) in act.iter().enumerate() {
        if mi != 0.0 && li.is_finite() {
            push((li - ci) / mi);
        }
        for &(lj, mj, cj) in &act[..i] {
            if mi != mj {
                push((cj - ci) / (mi - mj));
            }
            if mi != 0.0 && lj.is_finite() {
                push((lj - ci) / mi);
            }
            if mj != 0.0 && li.is_finite() {
                push((li - cj) / mj);
            }
        }
    }
    let inner = &mut xs[..n];
    insertion_sort(inner);
    let mut x0 = lo;
    let mut f0 = f(x0);
    for &x1 in inner.iter().chain(std::iter::once(&hi)) {
        let f1 = f(x1);
        piece(x0, f0, x1, f1);
        x0 = x1;
        f0 = f1;
    }
}

#[inline]
fn insertion_sort(xs: &mut [f64]) {
    for i in 1..xs.len() {
        let v = xs[i];
        let mut j = i;
        while j > 0 && xs[j - 1] > v {
            xs[j] = xs[j - 1];
            j -= 1;
        }
        xs[j] = v;
    }
}

/// Input terms flattened across inputs: each input's first term index, the terms, and the
/// points of every point-form term back to back.
fn compile_inputs(fb: &FunctionBlock) -> (Vec<usize>, Vec<InputTerm>, Vec<(f64, f64)>) {
    let mut input_term_offset = vec![0];
    let mut input_terms = Vec::new();
    let mut points = Vec::new();
    for v in &fb.inputs {
        for t in &v.terms {
            input_terms.push(match &t.membership {
                Membership::Singleton(x) => InputTerm::Singleton(*x),
                Membership::Points(p) => {
                    let start = points.len() as u32;
                    points.extend_from_slice(p);
                    InputTerm::Points {
                        start,
                        len: p.len() as u32,
                    }
                }
            });
        }
        input_term_offset.push(input_terms.len());
    }
    (input_term_offset, input_terms, points)
}

/// A field and a message, for [`Error::invalid`] once the origin is known.
type Refusal = (String, String);

/// Rules with their antecedents and consequents as flat term indices, and each output's
/// activation method (all rule blocks feeding an output must agree).
#[allow(clippy::type_complexity)]
fn compile_rules(
    fb: &FunctionBlock,
    input_term_offset: &[usize],
    output_term_offset: &[usize],
) -> std::result::Result<
    (
        Vec<CompiledRule>,
        Vec<(u32, bool)>,
        Vec<u32>,
        Vec<Option<Activation>>,
    ),
    Refusal,
> {
    let mut rules = Vec::new();
    let mut antecedents = Vec::new();
    let mut consequents = Vec::new();
    let mut activation: Vec<Option<Activation>> = vec![None; fb.outputs.len()];
    for block in &fb.rule_blocks {
        for r in &block.rules {
            let antecedent_start = antecedents.len() as u32;
            for a in &r.antecedents {
                antecedents.push(((input_term_offset[a.input] + a.term) as u32, a.negated));
            }
            let consequent_start = consequents.len() as u32;
            for c in &r.consequents {
                consequents.push((output_term_offset[c.output] + c.term) as u32);
                match activation[c.output] {
                    None => activation[c.output] = Some(block.activation),
                    Some(a) if a == block.activation => {}
                    Some(_) => {
                        return Err((
                            format!("RULEBLOCK {}", block.name),
                            format!(
                                "output `{}` is fed by rule blocks with different ACT methods",
                                fb.outputs[c.output].name
                            ),
                        ))
                    }
                }
            }
            rules.push(CompiledRule {
                antecedent_start,
                antecedent_len: r.antecedents.len() as u32,
                consequent_start,
                consequent_len: r.consequents.len() as u32,
                connective: r.connective,
                and: block.and,
                or: block.or,
                weight: r.weight,
            });
        }
    }

    Ok((rules, antecedents, consequents, activation))
}

/// Each output's defuzzifier: singleton values for COGS, the exact-COG pieces for COG.
fn compile_outputs(
    fb: &FunctionBlock,
    activation: &[Option<Activation>],
    output_term_offset: &[usize],
) -> std::result::Result<Vec<CompiledOutput>, Refusal> {
    let mut outputs = Vec::new();
    for (k, v) in fb.outputs.iter().enumerate() {
        let mut out = CompiledOutput {
            method: v.method,
            activation: activation[k].unwrap_or(Activation::Min),
            default: v.default.unwrap_or(f64::NAN),
            term_offset: output_term_offset[k],
            term_count: v.terms.len(),
            singletons: Vec::new(),
            intervals: Vec::new(),
            pieces: Vec::new(),
        };
        match v.method {
            Defuzzification::Cogs => {
                for t in &v.terms {
                    out.singletons.push(t.membership.peak());
                }
            }
            Defuzzification::Cog => {
                compile_cog(v, &mut out).map_err(|m| (format!("DEFUZZIFY {}", v.name), m))?;
            }
        }
        outputs.push(out);
    }

    Ok(outputs)
}

/// Rules indexed by their first antecedent's term (AND rules with a plain first antecedent),
/// so evaluation visits only rules whose first term is active; the rest are always visited.
fn index_by_first_term(
    rules: &[CompiledRule],
    antecedents: &[(u32, bool)],
    input_term_count: usize,
) -> (Vec<u32>, Vec<(u32, u32)>, Vec<u32>) {
    let mut by_first: Vec<Vec<(u32, u32)>> = vec![Vec::new(); input_term_count];
    let mut always = Vec::new();
    for (k, r) in rules.iter().enumerate() {
        let ants =
            &antecedents[r.antecedent_start as usize..(r.antecedent_start + r.antecedent_len) as usize];
        let second = match ants.get(1) {
            Some(&(t, false)) => t,
            _ => NO_TERM,
        };
        match (r.connective, ants.first()) {
            (Connective::And, Some(&(t, false))) => by_first[t as usize].push((k as u32, second)),
            _ => always.push(k as u32),
        }
    }
    let mut by_first_offset = vec![0u32];
    let mut by_first_term = Vec::new();
    for list in &by_first {
        by_first_term.extend_from_slice(list);
        by_first_offset.push(by_first_term.len() as u32);
    }

    (by_first_offset, by_first_term, always)
}
