use std::fmt;

/// A membership function. `Points` is FCL's point form: straight lines between the points,
/// constant beyond the first and last (IEC 61131-7 §5.3.2). `Singleton` is a crisp value (used
/// by COGS outputs).
#[derive(Debug, Clone, PartialEq)]
pub enum Membership {
    Points(Vec<(f64, f64)>),
    Singleton(f64),
}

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
                let top = points.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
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
pub struct Term {
    pub name: String,
    pub membership: Membership,
}

#[derive(Debug, Clone, PartialEq)]
pub struct InputVariable {
    pub name: String,
    pub terms: Vec<Term>,
    pub range: Option<(f64, f64)>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Defuzzification {
    /// Centre of gravity of the aggregated output set, integrated exactly.
    Cog,
    /// Centre of gravity of singletons: Σ αₜ·vₜ / Σ αₜ, each term's α accumulated first.
    Cogs,
}

#[derive(Debug, Clone, PartialEq)]
pub struct OutputVariable {
    pub name: String,
    pub terms: Vec<Term>,
    pub method: Defuzzification,
    /// Value when no rule fires. `None` is FCL's `NC` ("no change"), which the engine reports
    /// as NaN so that the caller decides.
    pub default: Option<f64>,
    pub range: Option<(f64, f64)>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AndMethod {
    Min,
    Prod,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OrMethod {
    Max,
    /// Probabilistic sum a + b − ab (FCL `ASUM`).
    Asum,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Min,
    Prod,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Connective {
    And,
    Or,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Antecedent {
    pub input: usize,
    pub term: usize,
    pub negated: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Consequent {
    pub output: usize,
    pub term: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Rule {
    /// The number after `RULE`, kept so that a written file reads like the original.
    pub label: String,
    pub connective: Connective,
    pub antecedents: Vec<Antecedent>,
    pub consequents: Vec<Consequent>,
    pub weight: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RuleBlock {
    pub name: String,
    pub and: AndMethod,
    pub or: OrMethod,
    pub activation: Activation,
    pub rules: Vec<Rule>,
}

/// One FCL `FUNCTION_BLOCK`.
#[derive(Debug, Clone, PartialEq)]
pub struct FunctionBlock {
    pub name: String,
    pub inputs: Vec<InputVariable>,
    pub outputs: Vec<OutputVariable>,
    pub rule_blocks: Vec<RuleBlock>,
}

impl FunctionBlock {
    pub fn input_index(&self, name: &str) -> Option<usize> {
        self.inputs.iter().position(|v| v.name.eq_ignore_ascii_case(name))
    }

    pub fn output_index(&self, name: &str) -> Option<usize> {
        self.outputs
            .iter()
            .position(|v| v.name.eq_ignore_ascii_case(name))
    }

    pub fn rule_count(&self) -> usize {
        self.rule_blocks.iter().map(|b| b.rules.len()).sum()
    }
}

impl fmt::Display for FunctionBlock {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&super::fcl::write(self))
    }
}
