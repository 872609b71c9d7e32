//! Reading and writing IEC 61131-7 Fuzzy Control Language.
//!
//! Written files are plain IEC FCL (point-form terms, `ACCU` inside the `RULEBLOCK`), which
//! jFuzzyLogic and fuzzylite both import. Read files may also be in fuzzylite's dialect:
//! `ACCU` inside `DEFUZZIFY`, terms as `Triangle a b c` / `Trapezoid a b c d`, `DEFAULT := nan`.

use std::path::Path;

use super::model::*;
use crate::error::{Error, Result};

/// Largest FCL text parsed.
pub(crate) const MAX_FCL_BYTES: usize = 1 << 20;

/// The largest magnitude of any number in a rule base.
pub(crate) const MAX_MAGNITUDE: f64 = 1e9;

/// Parses FCL text; `path` only names the source in errors.
pub fn parse(text: &str, path: &Path) -> Result<FunctionBlock> {
    // The token list and the model take ~25 bytes per byte of text; 1 MiB is 300 times the
    // shipped rule bases and keeps any parse, from a file or a recording, within the budget.
    crate::error::check_length(text, MAX_FCL_BYTES, path, "a rule base")?;
    let tokens = lex(text, path)?;
    let mut p = Parser {
        tokens,
        pos: 0,
        path,
        end: end_position(text),
    };
    p.function_block()
}

/// Reads and parses an FCL file.
pub fn read(path: &Path) -> Result<FunctionBlock> {
    parse(&crate::input::read_text(path)?, path)
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Ident(String),
    Number(f64),
    Punct(&'static str),
}

#[derive(Debug, Clone)]
struct Token {
    tok: Tok,
    line: usize,
    column: usize,
}

fn end_position(text: &str) -> (usize, usize) {
    crate::error::line_column(text, text.len())
}

fn lex(text: &str, path: &Path) -> Result<Vec<Token>> {
    let bytes = text.as_bytes();
    let mut tokens = Vec::new();
    let mut i = 0;
    // Line and column of `i`, advanced incrementally (recounting from the start for every
    // token would make lexing quadratic in the file's length).
    let mut cursor = (0usize, 1usize, 1usize);
    let mut position = |i: usize| {
        let (at, mut line, mut column) = cursor;
        for ch in text[at..i].chars() {
            if ch == '\n' {
                line += 1;
                column = 1;
            } else {
                column += 1;
            }
        }
        cursor = (i, line, column);
        (line, column)
    };
    let err = |i: usize, message: String| {
        let (line, column) = crate::error::line_column(text, i);
        Error::Parse {
            path: path.to_path_buf(),
            line,
            column,
            message,
        }
    };
    while i < bytes.len() {
        let c = bytes[i];
        if c.is_ascii_whitespace() {
            i += 1;
            continue;
        }
        // Comments: (* ... *), /* ... */, // ... and # ... to end of line.
        if text[i..].starts_with("(*") || text[i..].starts_with("/*") {
            let close = if c == b'(' { "*)" } else { "*/" };
            match text[i + 2..].find(close) {
                Some(k) => i = i + 2 + k + 2,
                None => return Err(err(i, "comment is never closed".into())),
            }
            continue;
        }
        if text[i..].starts_with("//") || c == b'#' {
            i = text[i..].find('\n').map_or(bytes.len(), |k| i + k);
            continue;
        }
        let (line, column) = position(i);
        let start = i;
        let tok = if c.is_ascii_alphabetic() || c == b'_' {
            while i < bytes.len() && (bytes[i].is_ascii_alphanumeric() || bytes[i] == b'_') {
                i += 1;
            }
            Tok::Ident(text[start..i].to_string())
        } else if c.is_ascii_digit()
            || ((c == b'-' || c == b'+' || c == b'.')
                && bytes.get(i + 1).is_some_and(|b| b.is_ascii_digit() || *b == b'.')
                && !text[i..].starts_with(".."))
        {
            let (tok, end) = lex_number(text, start, &err)?;
            i = end;
            tok
        } else {
            let punct = lex_punct(text, i, &err)?;
            i += punct.len();
            Tok::Punct(punct)
        };
        tokens.push(Token { tok, line, column });
    }
    Ok(tokens)
}

/// A number starting at `start` (sign, digits, point, exponent; `..` ends it), and where it
/// ends. Every number of a rule base (ranges, points, singletons however written, shape
/// parameters, defaults, weights) is bounded here, where it is read, so no evaluation on
/// finite inputs can overflow to ∞ or NaN (COG's moments stay below 1e27) and no surface or
/// export meets a span it cannot step through.
fn lex_number(text: &str, start: usize, err: &dyn Fn(usize, String) -> Error) -> Result<(Tok, usize)> {
    let bytes = text.as_bytes();
    let mut i = start + 1;
    while i < bytes.len() {
        let b = bytes[i];
        let exponent_sign = (b == b'-' || b == b'+') && matches!(bytes[i - 1], b'e' | b'E');
        let decimal_point = b == b'.' && !text[i..].starts_with("..");
        if b.is_ascii_digit() || b == b'e' || b == b'E' || exponent_sign || decimal_point {
            i += 1;
        } else {
            break;
        }
    }
    let s = &text[start..i];
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v.abs() <= MAX_MAGNITUDE => Ok((Tok::Number(v), i)),
        Ok(v) if v.is_finite() => Err(err(
            start,
            format!(
                "{v:e} is out of range: numbers in a rule base must be finite and at most {MAX_MAGNITUDE:e} in magnitude"
            ),
        )),
        _ => Err(err(start, format!("`{s}` is not a number"))),
    }
}

/// The punctuation at `i`: `:=` and `..` before their one-character prefixes.
fn lex_punct(text: &str, i: usize, err: &dyn Fn(usize, String) -> Error) -> Result<&'static str> {
    if text[i..].starts_with(":=") {
        return Ok(":=");
    }
    if text[i..].starts_with("..") {
        return Ok("..");
    }
    Ok(match text.as_bytes()[i] {
        b':' => ":",
        b';' => ";",
        b'(' => "(",
        b')' => ")",
        b',' => ",",
        b'|' => "|",
        _ => {
            let ch = text[i..].chars().next().unwrap_or('?');
            return Err(err(i, format!("unexpected character `{ch}`")));
        }
    })
}

struct Parser<'a> {
    tokens: Vec<Token>,
    pos: usize,
    path: &'a Path,
    end: (usize, usize),
}

/// Where each piece of a function block was declared, so that semantic errors point at it.
#[derive(Default)]
struct Places {
    fuzzify: Vec<(usize, usize)>,
    defuzzify: Vec<(usize, usize)>,
}

struct PendingOutput {
    var: OutputVariable,
}

/// What a function block has declared so far: names in order (terms arrive later in FUZZIFY /
/// DEFUZZIFY blocks), which have had their block, and where.
#[derive(Default)]
struct Declarations {
    outputs: Vec<PendingOutput>,
    input_declared: Vec<bool>,
    output_declared: Vec<bool>,
    places: Places,
}

impl<'a> Parser<'a> {
    fn error_at(&self, line: usize, column: usize, message: impl Into<String>) -> Error {
        Error::Parse {
            path: self.path.to_path_buf(),
            line,
            column,
            message: message.into(),
        }
    }

    fn here(&self) -> (usize, usize) {
        self.tokens.get(self.pos).map_or(self.end, |t| (t.line, t.column))
    }

    fn error(&self, message: impl Into<String>) -> Error {
        let (line, column) = self.here();
        self.error_at(line, column, message)
    }

    fn describe_current(&self) -> String {
        match self.tokens.get(self.pos).map(|t| &t.tok) {
            None => "end of file".into(),
            Some(Tok::Ident(s)) => format!("`{s}`"),
            Some(Tok::Number(v)) => format!("`{v}`"),
            Some(Tok::Punct(p)) => format!("`{p}`"),
        }
    }

    fn peek_keyword(&self, kw: &str) -> bool {
        matches!(self.tokens.get(self.pos), Some(Token { tok: Tok::Ident(s), .. }) if s.eq_ignore_ascii_case(kw))
    }

    fn eat_keyword(&mut self, kw: &str) -> bool {
        if self.peek_keyword(kw) {
            self.pos += 1;
            true
        } else {
            false
        }
    }

    fn expect_keyword(&mut self, kw: &str) -> Result<()> {
        if self.eat_keyword(kw) {
            Ok(())
        } else {
            Err(self.error(format!("expected `{kw}`, found {}", self.describe_current())))
        }
    }

    fn peek_punct(&self, p: &str) -> bool {
        matches!(self.tokens.get(self.pos), Some(Token { tok: Tok::Punct(q), .. }) if *q == p)
    }

    fn eat_punct(&mut self, p: &str) -> bool {
        if self.peek_punct(p) {
            self.pos += 1;
            true
        } else {
            false
        }
    }

    fn expect_punct(&mut self, p: &str) -> Result<()> {
        if self.eat_punct(p) {
            Ok(())
        } else {
            Err(self.error(format!("expected `{p}`, found {}", self.describe_current())))
        }
    }

    fn ident(&mut self, what: &str) -> Result<String> {
        match self.tokens.get(self.pos) {
            Some(Token {
                tok: Tok::Ident(s), ..
            }) => {
                let s = s.clone();
                self.pos += 1;
                Ok(s)
            }
            _ => Err(self.error(format!("expected {what}, found {}", self.describe_current()))),
        }
    }

    /// A name after a keyword; FCL allows numbers as rule and block labels.
    fn label(&mut self, what: &str) -> Result<String> {
        match self.tokens.get(self.pos) {
            Some(Token {
                tok: Tok::Number(v), ..
            }) => {
                // A label, not a quantity: `RULE 7` stays "7".
                let s = if v.fract() == 0.0 && v.abs() < 1e15 {
                    format!("{}", *v as i64)
                } else {
                    format!("{v}")
                };
                self.pos += 1;
                Ok(s)
            }
            _ => self.ident(what),
        }
    }

    fn number(&mut self) -> Result<f64> {
        match self.tokens.get(self.pos) {
            Some(Token {
                tok: Tok::Number(v), ..
            }) => {
                // Bounded by the tokenizer (`MAX_MAGNITUDE`).
                let v = *v;
                self.pos += 1;
                Ok(v)
            }
            _ => Err(self.error(format!("expected a number, found {}", self.describe_current()))),
        }
    }

    fn function_block(&mut self) -> Result<FunctionBlock> {
        self.expect_keyword("FUNCTION_BLOCK")?;
        let name = if self.peek_keyword("VAR_INPUT")
            || self.peek_keyword("VAR_OUTPUT")
            || self.peek_keyword("FUZZIFY")
            || self.peek_keyword("END_FUNCTION_BLOCK")
        {
            String::new()
        } else {
            self.label("a function block name")?
        };
        let mut fb = FunctionBlock {
            name,
            inputs: Vec::new(),
            outputs: Vec::new(),
            rule_blocks: Vec::new(),
        };
        let mut d = Declarations::default();
        loop {
            let (line, column) = self.here();
            if self.eat_keyword("END_FUNCTION_BLOCK") {
                break;
            } else if self.eat_keyword("VAR_INPUT") {
                self.var_inputs(&mut fb, &mut d)?;
            } else if self.eat_keyword("VAR_OUTPUT") {
                self.var_outputs(&mut d)?;
            } else if self.eat_keyword("FUZZIFY") {
                self.fuzzify(&mut fb, &mut d, (line, column))?;
            } else if self.eat_keyword("DEFUZZIFY") {
                self.defuzzify(&mut d, (line, column))?;
            } else if self.eat_keyword("RULEBLOCK") {
                let outputs: Vec<OutputVariable> = d.outputs.iter().map(|o| o.var.clone()).collect();
                let block = self.rule_block(&fb, &outputs)?;
                fb.rule_blocks.push(block);
            } else {
                return Err(self.error(format!(
                    "expected `VAR_INPUT`, `VAR_OUTPUT`, `FUZZIFY`, `DEFUZZIFY`, `RULEBLOCK` or `END_FUNCTION_BLOCK`, found {}",
                    self.describe_current()
                )));
            }
        }
        if self.pos < self.tokens.len() {
            return Err(self.error(format!(
                "unexpected {} after END_FUNCTION_BLOCK",
                self.describe_current()
            )));
        }
        fb.outputs = d.outputs.into_iter().map(|o| o.var).collect();
        self.validate(&fb, &d.places)?;
        Ok(fb)
    }

    /// `VAR_INPUT ... END_VAR`: declares inputs, whose terms come in FUZZIFY.
    fn var_inputs(&mut self, fb: &mut FunctionBlock, d: &mut Declarations) -> Result<()> {
        while !self.eat_keyword("END_VAR") {
            let (l, c) = self.here();
            let name = self.var_decl()?;
            if fb.input_index(&name).is_some() {
                return Err(self.error_at(l, c, format!("input `{name}` is declared twice")));
            }
            fb.inputs.push(InputVariable {
                name,
                terms: Vec::new(),
                range: None,
            });
            d.input_declared.push(false);
            d.places.fuzzify.push((l, c));
        }
        Ok(())
    }

    /// `VAR_OUTPUT ... END_VAR`: declares outputs, whose terms come in DEFUZZIFY.
    fn var_outputs(&mut self, d: &mut Declarations) -> Result<()> {
        while !self.eat_keyword("END_VAR") {
            let (l, c) = self.here();
            let name = self.var_decl()?;
            if d.outputs.iter().any(|o| o.var.name.eq_ignore_ascii_case(&name)) {
                return Err(self.error_at(l, c, format!("output `{name}` is declared twice")));
            }
            d.outputs.push(PendingOutput {
                var: OutputVariable {
                    name,
                    terms: Vec::new(),
                    method: Defuzzification::Cog,
                    default: Some(0.0),
                    range: None,
                },
            });
            d.output_declared.push(false);
            d.places.defuzzify.push((l, c));
        }
        Ok(())
    }

    /// `FUZZIFY name ... END_FUZZIFY` (after the keyword at `at`).
    fn fuzzify(
        &mut self,
        fb: &mut FunctionBlock,
        d: &mut Declarations,
        (line, column): (usize, usize),
    ) -> Result<()> {
        let name = self.ident("an input name")?;
        let Some(i) = fb.input_index(&name) else {
            return Err(self.error_at(line, column, format!("FUZZIFY `{name}`: no such VAR_INPUT")));
        };
        if d.input_declared[i] {
            return Err(self.error_at(line, column, format!("input `{name}` is fuzzified twice")));
        }
        d.input_declared[i] = true;
        d.places.fuzzify[i] = (line, column);
        while !self.eat_keyword("END_FUZZIFY") {
            if self.eat_keyword("TERM") {
                let term = self.term()?;
                fb.inputs[i].terms.push(term);
            } else if self.eat_keyword("RANGE") {
                fb.inputs[i].range = Some(self.range()?);
            } else if self.eat_keyword("LOCK") || self.eat_keyword("ENABLED") {
                self.skip_statement();
            } else {
                return Err(self.error(format!(
                    "expected `TERM`, `RANGE` or `END_FUZZIFY`, found {}",
                    self.describe_current()
                )));
            }
        }
        Ok(())
    }

    /// `DEFUZZIFY name ... END_DEFUZZIFY` (after the keyword at `at`).
    fn defuzzify(&mut self, d: &mut Declarations, (line, column): (usize, usize)) -> Result<()> {
        let name = self.ident("an output name")?;
        let Some(i) = d
            .outputs
            .iter()
            .position(|o| o.var.name.eq_ignore_ascii_case(&name))
        else {
            return Err(self.error_at(line, column, format!("DEFUZZIFY `{name}`: no such VAR_OUTPUT")));
        };
        if d.output_declared[i] {
            return Err(self.error_at(line, column, format!("output `{name}` is defuzzified twice")));
        }
        d.output_declared[i] = true;
        d.places.defuzzify[i] = (line, column);
        while !self.eat_keyword("END_DEFUZZIFY") {
            let out = &mut d.outputs[i];
            if self.eat_keyword("TERM") {
                let term = self.term()?;
                d.outputs[i].var.terms.push(term);
            } else if self.eat_keyword("METHOD") {
                out.var.method = self.operator(
                    "METHOD",
                    &[
                        ("COG", "CENTROID", Defuzzification::Cog),
                        ("COGS", "WEIGHTEDAVERAGE", Defuzzification::Cogs),
                    ],
                )?;
            } else if self.eat_keyword("ACCU") {
                self.accu()?;
            } else if self.eat_keyword("DEFAULT") {
                self.expect_punct(":=")?;
                let default = if self.eat_keyword("NC") || self.eat_keyword("nan") {
                    None
                } else {
                    Some(self.number()?)
                };
                d.outputs[i].var.default = default;
                // fuzzylite writes `DEFAULT := 0.000 | NC;`
                if self.eat_punct_pipe() {
                    self.eat_keyword("NC");
                }
                self.expect_punct(";")?;
            } else if self.eat_keyword("RANGE") {
                d.outputs[i].var.range = Some(self.range()?);
            } else if self.eat_keyword("LOCK") || self.eat_keyword("ENABLED") {
                self.skip_statement();
            } else {
                return Err(self.error(format!(
                    "expected `TERM`, `METHOD`, `ACCU`, `DEFAULT`, `RANGE` or `END_DEFUZZIFY`, found {}",
                    self.describe_current()
                )));
            }
        }
        Ok(())
    }

    /// `|` only appears in fuzzylite's `DEFAULT := x | NC;`.
    fn eat_punct_pipe(&mut self) -> bool {
        self.eat_punct("|")
    }

    fn skip_statement(&mut self) {
        while self.pos < self.tokens.len() && !self.eat_punct(";") {
            self.pos += 1;
        }
    }

    fn var_decl(&mut self) -> Result<String> {
        let name = self.ident("a variable name or `END_VAR`")?;
        self.expect_punct(":")?;
        let (l, c) = self.here();
        let ty = self.ident("a type")?;
        if !ty.eq_ignore_ascii_case("REAL") {
            return Err(self.error_at(l, c, format!("type `{ty}` is not supported (REAL is)")));
        }
        self.expect_punct(";")?;
        Ok(name)
    }

    fn range(&mut self) -> Result<(f64, f64)> {
        self.expect_punct(":=")?;
        self.expect_punct("(")?;
        let (l, c) = self.here();
        let lo = self.number()?;
        self.expect_punct("..")?;
        let hi = self.number()?;
        self.expect_punct(")")?;
        self.expect_punct(";")?;
        if lo >= hi || lo.is_nan() || hi.is_nan() {
            return Err(self.error_at(l, c, format!("RANGE ({lo} .. {hi}) is empty")));
        }
        Ok((lo, hi))
    }

    fn accu(&mut self) -> Result<()> {
        self.operator("ACCU", &[("MAX", "MAXIMUM", ())])
    }

    /// `: NAME ;` after an operator keyword; `options` are (IEC name, fuzzylite's name, value),
    /// matched case-insensitively.
    fn operator<T: Copy>(&mut self, keyword: &str, options: &[(&str, &str, T)]) -> Result<T> {
        self.expect_punct(":")?;
        let (l, c) = self.here();
        let name = self.ident(&format!("a method for {keyword}"))?;
        let known = |o: &&(&str, &str, T)| o.0.eq_ignore_ascii_case(&name) || o.1.eq_ignore_ascii_case(&name);
        let Some(&(_, _, value)) = options.iter().find(known) else {
            let supported: Vec<&str> = options.iter().map(|o| o.0).collect();
            return Err(self.error_at(
                l,
                c,
                format!(
                    "{keyword} `{name}` is not supported ({} are)",
                    supported.join(" and ")
                ),
            ));
        };
        self.expect_punct(";")?;
        Ok(value)
    }

    fn term(&mut self) -> Result<Term> {
        let name = self.ident("a term name")?;
        self.expect_punct(":=")?;
        let (l, c) = self.here();
        let membership = if self.peek_punct("(") {
            let mut points = Vec::new();
            while self.eat_punct("(") {
                let x = self.number()?;
                self.expect_punct(",")?;
                let (yl, yc) = self.here();
                let y = self.number()?;
                if !(0.0..=1.0).contains(&y) {
                    return Err(self.error_at(yl, yc, format!("membership degree {y} is outside [0, 1]")));
                }
                self.expect_punct(")")?;
                points.push((x, y));
            }
            if points.windows(2).any(|w| w[1].0 < w[0].0) {
                return Err(self.error_at(l, c, format!("term `{name}`: points must be in increasing x")));
            }
            Membership::Points(points)
        } else if let Some(Token {
            tok: Tok::Number(v), ..
        }) = self.tokens.get(self.pos)
        {
            let v = *v;
            self.pos += 1;
            Membership::Singleton(v)
        } else {
            let shape = self.ident("a membership function")?;
            let mut params = Vec::new();
            while let Some(Token {
                tok: Tok::Number(v), ..
            }) = self.tokens.get(self.pos)
            {
                params.push(*v);
                self.pos += 1;
            }
            let sorted = params.windows(2).all(|w| w[0] <= w[1]);
            match (shape.to_ascii_lowercase().as_str(), params.as_slice()) {
                ("triangle", [a, b, c2]) if sorted => Membership::Points(vec![(*a, 0.0), (*b, 1.0), (*c2, 0.0)]),
                ("trapezoid", [a, b, c2, d]) if sorted => {
                    Membership::Points(vec![(*a, 0.0), (*b, 1.0), (*c2, 1.0), (*d, 0.0)])
                }
                ("constant" | "singleton", [v]) => Membership::Singleton(*v),
                ("triangle" | "trapezoid", _) => {
                    return Err(self.error_at(
                        l,
                        c,
                        format!("term `{name}`: {shape} takes 3 or 4 increasing numbers"),
                    ))
                }
                _ => {
                    return Err(self.error_at(
                        l,
                        c,
                        format!("term `{name}`: membership function `{shape}` is not supported (points, a singleton, Triangle and Trapezoid are)"),
                    ))
                }
            }
        };
        self.expect_punct(";")?;
        Ok(Term { name, membership })
    }

    fn rule_block(&mut self, fb: &FunctionBlock, outputs: &[OutputVariable]) -> Result<RuleBlock> {
        let name =
            if self.peek_keyword("RULE") || self.peek_keyword("AND") || self.peek_keyword("END_RULEBLOCK") {
                String::new()
            } else {
                self.label("a rule block name")?
            };
        let mut block = RuleBlock {
            name,
            and: AndMethod::Min,
            or: OrMethod::Max,
            activation: Activation::Min,
            rules: Vec::new(),
        };
        while !self.eat_keyword("END_RULEBLOCK") {
            if self.eat_keyword("AND") {
                block.and = self.operator(
                    "AND",
                    &[
                        ("MIN", "MINIMUM", AndMethod::Min),
                        ("PROD", "ALGEBRAICPRODUCT", AndMethod::Prod),
                    ],
                )?;
            } else if self.eat_keyword("OR") {
                block.or = self.operator(
                    "OR",
                    &[
                        ("MAX", "MAXIMUM", OrMethod::Max),
                        ("ASUM", "ALGEBRAICSUM", OrMethod::Asum),
                    ],
                )?;
            } else if self.eat_keyword("ACT") {
                block.activation = self.operator(
                    "ACT",
                    &[
                        ("MIN", "MINIMUM", Activation::Min),
                        ("PROD", "ALGEBRAICPRODUCT", Activation::Prod),
                    ],
                )?;
            } else if self.eat_keyword("ACCU") {
                self.accu()?;
            } else if self.eat_keyword("RULE") {
                let rule = self.rule(fb, outputs)?;
                block.rules.push(rule);
            } else {
                return Err(self.error(format!(
                    "expected `AND`, `OR`, `ACT`, `ACCU`, `RULE` or `END_RULEBLOCK`, found {}",
                    self.describe_current()
                )));
            }
        }
        Ok(block)
    }

    fn rule(&mut self, fb: &FunctionBlock, outputs: &[OutputVariable]) -> Result<Rule> {
        let label = self.label("a rule number")?;
        self.expect_punct(":")?;
        self.expect_keyword("IF")?;
        let mut antecedents = Vec::new();
        let mut connective = None;
        loop {
            let (l, c) = self.here();
            let var = self.ident("an input name")?;
            let Some(input) = fb.input_index(&var) else {
                return Err(self.error_at(l, c, format!("`{var}` is not an input variable")));
            };
            self.expect_keyword("IS")?;
            let negated = self.eat_keyword("NOT");
            let (tl, tc) = self.here();
            let term_name = self.ident("a term name")?;
            let Some(term) = fb.inputs[input]
                .terms
                .iter()
                .position(|t| t.name.eq_ignore_ascii_case(&term_name))
            else {
                return Err(self.error_at(tl, tc, format!("input `{var}` has no term `{term_name}`")));
            };
            antecedents.push(Antecedent { input, term, negated });
            let (cl, cc) = self.here();
            let next = if self.eat_keyword("AND") {
                Some(Connective::And)
            } else if self.eat_keyword("OR") {
                Some(Connective::Or)
            } else {
                None
            };
            match (next, connective) {
                (None, _) => break,
                (Some(n), None) => connective = Some(n),
                (Some(n), Some(prev)) if n == prev => {}
                (Some(_), Some(_)) => {
                    return Err(self.error_at(cl, cc, "mixing AND and OR in one rule is not supported"));
                }
            }
        }
        self.expect_keyword("THEN")?;
        let mut consequents = Vec::new();
        loop {
            let (l, c) = self.here();
            let var = self.ident("an output name")?;
            let Some(output) = outputs.iter().position(|o| o.name.eq_ignore_ascii_case(&var)) else {
                return Err(self.error_at(l, c, format!("`{var}` is not an output variable")));
            };
            self.expect_keyword("IS")?;
            let (tl, tc) = self.here();
            let term_name = self.ident("a term name")?;
            let Some(term) = outputs[output]
                .terms
                .iter()
                .position(|t| t.name.eq_ignore_ascii_case(&term_name))
            else {
                return Err(self.error_at(tl, tc, format!("output `{var}` has no term `{term_name}`")));
            };
            consequents.push(Consequent { output, term });
            if !self.eat_punct(",") {
                break;
            }
        }
        let mut weight = 1.0;
        if self.eat_keyword("WITH") {
            let (l, c) = self.here();
            weight = self.number()?;
            if !(0.0..=1.0).contains(&weight) {
                return Err(self.error_at(l, c, format!("rule weight {weight} is outside [0, 1]")));
            }
        }
        self.expect_punct(";")?;
        Ok(Rule {
            label,
            connective: connective.unwrap_or(Connective::And),
            antecedents,
            consequents,
            weight,
        })
    }

    fn validate(&self, fb: &FunctionBlock, places: &Places) -> Result<()> {
        for (i, input) in fb.inputs.iter().enumerate() {
            let (l, c) = places.fuzzify[i];
            if input.terms.is_empty() {
                return Err(self.error_at(l, c, format!("input `{}` has no terms", input.name)));
            }
            check_unique_terms(&input.terms).map_err(|m| self.error_at(l, c, m))?;
        }
        for (i, output) in fb.outputs.iter().enumerate() {
            let (l, c) = places.defuzzify[i];
            if output.terms.is_empty() {
                return Err(self.error_at(l, c, format!("output `{}` has no terms", output.name)));
            }
            check_unique_terms(&output.terms).map_err(|m| self.error_at(l, c, m))?;
            if output.method == Defuzzification::Cogs {
                if let Some(t) = output
                    .terms
                    .iter()
                    .find(|t| !matches!(t.membership, Membership::Singleton(_)))
                {
                    return Err(self.error_at(
                        l,
                        c,
                        format!(
                            "output `{}`: METHOD COGS needs singleton terms, `{}` is not one",
                            output.name, t.name
                        ),
                    ));
                }
            } else if output
                .terms
                .iter()
                .any(|t| matches!(t.membership, Membership::Singleton(_)))
            {
                return Err(self.error_at(
                    l,
                    c,
                    format!("output `{}`: singleton terms need METHOD COGS", output.name),
                ));
            } else if output.range.is_none() {
                let unbounded = output.terms.iter().any(|t| match &t.membership {
                    Membership::Points(p) => p[0].1 > 0.0 || p[p.len() - 1].1 > 0.0,
                    Membership::Singleton(_) => false,
                });
                if unbounded {
                    return Err(self.error_at(
                        l,
                        c,
                        format!(
                            "output `{}`: a term reaches the edge of the universe, so COG needs a RANGE",
                            output.name
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}

fn check_unique_terms(terms: &[Term]) -> std::result::Result<(), String> {
    for (i, t) in terms.iter().enumerate() {
        if terms[..i].iter().any(|u| u.name.eq_ignore_ascii_case(&t.name)) {
            return Err(format!("term `{}` is defined twice", t.name));
        }
    }
    Ok(())
}

/// Shortest text that parses back to the same f64 (Rust's `Display` guarantees round-trip),
/// with a `.0` on whole numbers so they read as reals. The one number format of every rule
/// base mm writes: its own FCL and the fuzzylite exports (`strtod` reads it the same).
pub(crate) fn format_number(v: f64) -> String {
    if v == v.trunc() && v.abs() < 1e15 {
        format!("{v:.1}")
    } else {
        format!("{v}")
    }
}

/// A function block displays as its FCL. Here rather than in `model`, so that the model does not
/// depend on the format that reads and writes it (issue 25).
impl std::fmt::Display for FunctionBlock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&write(self))
    }
}

/// Writes a function block as IEC 61131-7 FCL. Numbers are written so that they read back to
/// the same bits, so `parse(write(fb)) == fb`.
pub fn write(fb: &FunctionBlock) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "FUNCTION_BLOCK {}",
        if fb.name.is_empty() { "mm" } else { &fb.name }
    );
    s.push('\n');
    s.push_str("VAR_INPUT\n");
    for v in &fb.inputs {
        let _ = writeln!(s, "    {} : REAL;", v.name);
    }
    s.push_str("END_VAR\n\nVAR_OUTPUT\n");
    for v in &fb.outputs {
        let _ = writeln!(s, "    {} : REAL;", v.name);
    }
    s.push_str("END_VAR\n");
    for v in &fb.inputs {
        let _ = writeln!(s, "\nFUZZIFY {}", v.name);
        write_terms(&mut s, &v.terms);
        if let Some((lo, hi)) = v.range {
            let _ = writeln!(
                s,
                "    RANGE := ({} .. {});",
                format_number(lo),
                format_number(hi)
            );
        }
        s.push_str("END_FUZZIFY\n");
    }
    for v in &fb.outputs {
        let _ = writeln!(s, "\nDEFUZZIFY {}", v.name);
        write_terms(&mut s, &v.terms);
        let method = v.method.fcl_name();
        let _ = writeln!(s, "    METHOD : {method};");
        match v.default {
            Some(d) => {
                let _ = writeln!(s, "    DEFAULT := {};", format_number(d));
            }
            None => s.push_str("    DEFAULT := NC;\n"),
        }
        if let Some((lo, hi)) = v.range {
            let _ = writeln!(
                s,
                "    RANGE := ({} .. {});",
                format_number(lo),
                format_number(hi)
            );
        }
        s.push_str("END_DEFUZZIFY\n");
    }
    for b in &fb.rule_blocks {
        write_rule_block(&mut s, fb, b);
    }
    s.push_str("\nEND_FUNCTION_BLOCK\n");
    s
}

/// Every term of a variable, numbers written to read back to the same bits.
fn write_terms(s: &mut String, terms: &[Term]) {
    use std::fmt::Write;
    for t in terms {
        let _ = write!(s, "    TERM {} :=", t.name);
        match &t.membership {
            Membership::Singleton(v) => {
                let _ = write!(s, " {}", format_number(*v));
            }
            Membership::Points(points) => {
                for (x, y) in points {
                    let _ = write!(s, " ({}, {})", format_number(*x), format_number(*y));
                }
            }
        }
        s.push_str(";\n");
    }
}

/// One RULEBLOCK: its operators and its rules.
fn write_rule_block(s: &mut String, fb: &FunctionBlock, b: &RuleBlock) {
    use std::fmt::Write;
    let _ = writeln!(
        s,
        "\nRULEBLOCK {}",
        if b.name.is_empty() { "rules" } else { &b.name }
    );
    let (and, or, act) = (b.and.fcl_name(), b.or.fcl_name(), b.activation.fcl_name());
    let _ = writeln!(
        s,
        "    AND : {and};\n    OR : {or};\n    ACT : {act};\n    ACCU : MAX;"
    );
    for r in &b.rules {
        write_rule(s, fb, r);
    }
    s.push_str("END_RULEBLOCK\n");
}

/// One rule: `RULE label : IF a IS x AND ... THEN c IS z [WITH w];`.
fn write_rule(s: &mut String, fb: &FunctionBlock, r: &Rule) {
    use std::fmt::Write;
    let _ = write!(s, "    RULE {} : IF ", r.label);
    let conn = match r.connective {
        Connective::And => " AND ",
        Connective::Or => " OR ",
    };
    for (k, a) in r.antecedents.iter().enumerate() {
        if k > 0 {
            s.push_str(conn);
        }
        let input = &fb.inputs[a.input];
        let _ = write!(
            s,
            "{} IS {}{}",
            input.name,
            if a.negated { "NOT " } else { "" },
            input.terms[a.term].name
        );
    }
    s.push_str(" THEN ");
    for (k, c) in r.consequents.iter().enumerate() {
        if k > 0 {
            s.push_str(", ");
        }
        let output = &fb.outputs[c.output];
        let _ = write!(s, "{} IS {}", output.name, output.terms[c.term].name);
    }
    if r.weight != 1.0 {
        let _ = write!(s, " WITH {}", format_number(r.weight));
    }
    s.push_str(";\n");
}
