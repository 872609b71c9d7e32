/// A membership function. `Points` is FCL's point form: straight lines between the points,
/// constant beyond the first and last (IEC 61131-7 §5.3.2). `Singleton` is a crisp value (used
/// by COGS outputs).
#[derive(Debug, Clone, PartialEq)]
pub enum Membership {
    /// Piecewise-linear through (x, μ) points, constant beyond the ends.
    Points(Vec<(f64, f64)>),
    /// A singleton at x (for COGS outputs).
    Singleton(f64),
}
use crate::math::Bounded;

impl Membership {
    /// Degree of membership of `x`.
    #[inline]
    pub fn degree(&self, x: f64) -> f64 {
        match self {
            Membership::Singleton(v) => {
                if x == *v {
                    1.0
                } else {
                    0.0
                }
            }
            Membership::Points(points) => points_degree(points, x),
        }
    }

    /// Where the term's membership is highest (the middle of a plateau); a singleton's value.
    pub fn peak(&self) -> f64 {
        match self {
            Membership::Singleton(v) => *v,
            Membership::Points(points) => {
                let top = points
                    .iter()
                    .map(|p| p.1)
                    .fold(f64::NEG_INFINITY, crate::math::max);
                let first = points.iter().find(|p| p.1 == top).map_or(0.0, |p| p.0);
                let last = points.iter().rev().find(|p| p.1 == top).map_or(0.0, |p| p.0);
                0.5 * (first + last)
            }
        }
    }
}

/// Piecewise-linear interpolation through sorted points, constant outside.
#[inline]
pub(crate) fn points_degree(points: &[(f64, f64)], x: f64) -> f64 {
    let (x0, y0) = points[0];
    if x <= x0 {
        return y0;
    }
    for w in points.windows(2) {
        let (xa, ya) = w[0];
        let (xb, yb) = w[1];
        if x <= xb {
            if xb == xa {
                return yb;
            }
            return ya + (yb - ya) * (x - xa) / (xb - xa);
        }
    }
    points[points.len() - 1].1
}

#[derive(Debug, Clone, PartialEq)]
/// A named linguistic term.
pub struct Term {
    /// Its name, as rules refer to it.
    pub name: String,
    /// Its membership function.
    pub membership: Membership,
}

#[derive(Debug, Clone, PartialEq)]
/// An input (FUZZIFY) variable.
pub struct InputVariable {
    /// Its name.
    pub name: String,
    /// Its terms, in file order.
    pub terms: Vec<Term>,
    /// `RANGE`, when given.
    pub range: Option<(f64, f64)>,
}

/// A variable's universe: its `RANGE`, or the span of its terms' points and singletons when
/// the file gives none (what the engine's COG integrates over, and what plots and exports use).
pub fn universe(terms: &[Term], range: Option<(f64, f64)>) -> (f64, f64) {
    range.unwrap_or_else(|| {
        let xs = terms.iter().flat_map(|t| match &t.membership {
            Membership::Points(p) => p.iter().map(|q| q.0).collect::<Vec<_>>(),
            Membership::Singleton(v) => vec![*v],
        });
        xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.at_most(x), hi.at_least(x))
        })
    })
}

impl InputVariable {
    /// Its [`universe`].
    pub fn universe(&self) -> (f64, f64) {
        universe(&self.terms, self.range)
    }
}

impl OutputVariable {
    /// Its [`universe`].
    pub fn universe(&self) -> (f64, f64) {
        universe(&self.terms, self.range)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
/// How an output's aggregated set becomes a number.
pub enum Defuzzification {
    /// Centre of gravity of the aggregated output set, integrated exactly.
    Cog,
    /// Centre of gravity of singletons: Σ αₜ·vₜ / Σ αₜ, each term's α accumulated first.
    Cogs,
}

#[derive(Debug, Clone, PartialEq)]
/// An output (DEFUZZIFY) variable.
pub struct OutputVariable {
    /// Its name.
    pub name: String,
    /// Its terms, in file order.
    pub terms: Vec<Term>,
    /// `METHOD`.
    pub method: Defuzzification,
    /// Value when no rule fires. `None` is FCL's `NC` ("no change"), which the engine reports
    /// as NaN so that the caller decides.
    pub default: Option<f64>,
    /// `RANGE`, when given.
    pub range: Option<(f64, f64)>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
/// `AND` of a rule block.
pub enum AndMethod {
    /// min(a, b).
    Min,
    /// a·b.
    Prod,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
/// `OR` of a rule block.
pub enum OrMethod {
    /// max(a, b).
    Max,
    /// Probabilistic sum a + b − ab (FCL `ASUM`).
    Asum,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
/// `ACT`: how a rule's strength shapes its consequent.
pub enum Activation {
    /// The consequent clipped at the strength.
    Min,
    /// The consequent scaled by the strength.
    Prod,
}

impl Defuzzification {
    /// Its FCL `METHOD` keyword.
    pub(crate) fn fcl_name(self) -> &'static str {
        match self {
            Defuzzification::Cog => "COG",
            Defuzzification::Cogs => "COGS",
        }
    }
}

impl AndMethod {
    /// Its FCL keyword.
    pub(crate) fn fcl_name(self) -> &'static str {
        match self {
            AndMethod::Min => "MIN",
            AndMethod::Prod => "PROD",
        }
    }
}

impl OrMethod {
    /// Its FCL keyword.
    pub(crate) fn fcl_name(self) -> &'static str {
        match self {
            OrMethod::Max => "MAX",
            OrMethod::Asum => "ASUM",
        }
    }
}

impl Activation {
    /// Its FCL keyword.
    pub(crate) fn fcl_name(self) -> &'static str {
        match self {
            Activation::Min => "MIN",
            Activation::Prod => "PROD",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
/// How a rule's antecedents combine.
pub enum Connective {
    /// All of them (the block's AND).
    And,
    /// Any of them (the block's OR).
    Or,
}

#[derive(Debug, Clone, PartialEq)]
/// `input IS [NOT] term`.
pub struct Antecedent {
    /// Index into the function block's inputs.
    pub input: usize,
    /// Index into that input's terms.
    pub term: usize,
    /// `IS NOT`: 1 − μ.
    pub negated: bool,
}

#[derive(Debug, Clone, PartialEq)]
/// `output IS term`.
pub struct Consequent {
    /// Index into the function block's outputs.
    pub output: usize,
    /// Index into that output's terms.
    pub term: usize,
}

#[derive(Debug, Clone, PartialEq)]
/// One rule.
pub struct Rule {
    /// The number after `RULE`, kept so that a written file reads like the original.
    pub label: String,
    /// AND or OR between the antecedents.
    pub connective: Connective,
    /// The antecedents, in file order.
    pub antecedents: Vec<Antecedent>,
    /// The consequents, in file order.
    pub consequents: Vec<Consequent>,
    /// `WITH w` (1 when absent).
    pub weight: f64,
}

#[derive(Debug, Clone, PartialEq)]
/// A RULEBLOCK: operators and rules.
pub struct RuleBlock {
    /// Its name.
    pub name: String,
    /// `AND`.
    pub and: AndMethod,
    /// `OR`.
    pub or: OrMethod,
    /// `ACT`.
    pub activation: Activation,
    /// Its rules, in file order.
    pub rules: Vec<Rule>,
}

/// One FCL `FUNCTION_BLOCK`.
#[derive(Debug, Clone, PartialEq)]
pub struct FunctionBlock {
    /// Its name (`mm` when written without one).
    pub name: String,
    /// Inputs in declaration order.
    pub inputs: Vec<InputVariable>,
    /// Outputs in declaration order.
    pub outputs: Vec<OutputVariable>,
    /// Rule blocks in file order.
    pub rule_blocks: Vec<RuleBlock>,
}

impl FunctionBlock {
    /// Position of the input called `name` (case-insensitive, as FCL).
    pub(crate) fn input_index(&self, name: &str) -> Option<usize> {
        self.inputs.iter().position(|v| v.name.eq_ignore_ascii_case(name))
    }

    /// Position of the output called `name` (case-insensitive, as FCL).
    pub fn output_index(&self, name: &str) -> Option<usize> {
        self.outputs
            .iter()
            .position(|v| v.name.eq_ignore_ascii_case(name))
    }

    /// Rules in all blocks.
    pub fn rule_count(&self) -> usize {
        self.rule_blocks.iter().map(|b| b.rules.len()).sum()
    }
}
