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
pub const MAX_TERMS_TOTAL: usize = 256;
const MAX_OVERLAP: usize = 16;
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
pub struct Engine {
    input_count: usize,
    input_term_offset: Vec<usize>,
    input_terms: Vec<InputTerm>,
    points: Vec<(f64, f64)>,
    rules: Vec<CompiledRule>,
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
                            return Err(invalid(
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
                    compile_cog(v, &mut out).map_err(|m| invalid(format!("DEFUZZIFY {}", v.name), m))?;
                }
            }
            outputs.push(out);
        }

        Ok(Engine {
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

    pub fn input_count(&self) -> usize {
        self.input_count
    }

    pub fn output_count(&self) -> usize {
        self.outputs.len()
    }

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

    #[inline]
    fn eval_inner(&self, inputs: &[f64], outputs: &mut [f64], mut firing: Option<&mut [f64]>) {
        assert_eq!(inputs.len(), self.input_count, "wrong number of inputs");
        assert_eq!(outputs.len(), self.outputs.len(), "wrong number of outputs");
        if inputs.iter().any(|x| x.is_nan()) {
            outputs.fill(f64::NAN);
            if let Some(f) = firing {
                f.fill(f64::NAN);
            }
            return;
        }
        let mut degree = [0.0f64; MAX_TERMS_TOTAL];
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
        let mut alpha = [0.0f64; MAX_TERMS_TOTAL];
        for (k, r) in self.rules.iter().enumerate() {
            let ants = &self.antecedents
                [r.antecedent_start as usize..(r.antecedent_start + r.antecedent_len) as usize];
            let mut strength: f64 = match r.connective {
                Connective::And => 1.0,
                Connective::Or => 0.0,
            };
            for &(t, negated) in ants {
                let d = if negated {
                    1.0 - degree[t as usize]
                } else {
                    degree[t as usize]
                };
                strength = match (r.connective, r.and, r.or) {
                    (Connective::And, AndMethod::Min, _) => strength.min(d),
                    (Connective::And, AndMethod::Prod, _) => strength * d,
                    (Connective::Or, _, OrMethod::Max) => strength.max(d),
                    (Connective::Or, _, OrMethod::Asum) => strength + d - strength * d,
                };
            }
            strength *= r.weight;
            if let Some(f) = firing.as_deref_mut() {
                f[k] = strength;
            }
            if strength > 0.0 {
                for &c in &self.consequents
                    [r.consequent_start as usize..(r.consequent_start + r.consequent_len) as usize]
                {
                    let a = &mut alpha[c as usize];
                    *a = a.max(strength);
                }
            }
        }
        debug_assert!(self.output_term_total <= MAX_TERMS_TOTAL);
        for (out, value) in self.outputs.iter().zip(outputs.iter_mut()) {
            let alpha = &alpha[out.term_offset..out.term_offset + out.term_count];
            *value = match out.method {
                Defuzzification::Cogs => cogs(alpha, &out.singletons, out.default),
                Defuzzification::Cog => cog(out, alpha),
            };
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
    let (lo, hi) = match v.range {
        Some(r) => r,
        None => {
            let xs: Vec<f64> = all_points().map(|p| p.0).collect();
            (
                xs.iter().copied().fold(f64::INFINITY, f64::min),
                xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            )
        }
    };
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
    let mut area = 0.0;
    let mut moment = 0.0;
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
        let act = &act[..k];
        let f = |x: f64| {
            let mut y = 0.0f64;
            for &(level, m, c) in act {
                y = y.max(level.min(m * x + c));
            }
            y
        };
        let mut xs = [0.0f64; MAX_CANDIDATES];
        let mut n = 0;
        let mut push = |x: f64, xs: &mut [f64; MAX_CANDIDATES]| {
            if x > iv.lo && x < iv.hi {
                xs[n] = x;
                n += 1;
            }
        };
        // Where a line meets its clipping level, and where two clipped lines can cross.
        for (i, &(li, mi, ci)) in act.iter().enumerate() {
            if mi != 0.0 && li.is_finite() {
                push((li - ci) / mi, &mut xs);
            }
            for &(lj, mj, cj) in &act[..i] {
                if mi != mj {
                    push((cj - ci) / (mi - mj), &mut xs);
                }
                if mi != 0.0 && lj.is_finite() {
                    push((lj - ci) / mi, &mut xs);
                }
                if mj != 0.0 && li.is_finite() {
                    push((li - cj) / mj, &mut xs);
                }
            }
        }
        let inner = &mut xs[..n];
        insertion_sort(inner);
        let mut x0 = iv.lo;
        let mut f0 = f(x0);
        for &x1 in inner.iter().chain(std::iter::once(&iv.hi)) {
            let f1 = f(x1);
            let h = x1 - x0;
            area += 0.5 * h * (f0 + f1);
            moment += h * (x0 * (2.0 * f0 + f1) + x1 * (f0 + 2.0 * f1)) / 6.0;
            x0 = x1;
            f0 = f1;
        }
    }
    if area > 0.0 {
        moment / area
    } else {
        out.default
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
