//! FLD-style point tables (as fuzzylite's FldExporter writes them): a header line of variable
//! names, then one whitespace-separated row per point. `#` starts a comment.

use std::fmt::Write;
use std::path::Path;

use super::{Engine, FunctionBlock};
use crate::error::{Error, Result};

/// Rows of input values, reordered to the function block's input order.
#[derive(Debug, Clone, PartialEq)]
pub struct Points {
    /// The header as written, so that output echoes the user's column order.
    pub columns: Vec<String>,
    /// For each block input, the column that holds it.
    pub input_column: Vec<usize>,
    /// One row per point, the inputs in the function block's order.
    pub rows: Vec<Vec<f64>>,
}

/// The header of a point table: the columns as written and where each input is.
struct Header {
    columns: Vec<String>,
    input_column: Vec<usize>,
}

fn parse_error(path: &Path, line: usize, column: usize, message: String) -> Error {
    Error::Parse {
        path: path.to_path_buf(),
        line,
        column,
        message,
    }
}

/// The header line: every input of `fb` once, nothing else.
fn header(path: &Path, line: usize, text: &str, fb: &FunctionBlock) -> Result<Header> {
    let columns: Vec<String> = text.split_whitespace().map(str::to_string).collect();
    let mut input_column = Vec::new();
    for input in &fb.inputs {
        match columns.iter().position(|c| c.eq_ignore_ascii_case(&input.name)) {
            Some(c) => input_column.push(c),
            None => {
                return Err(parse_error(
                    path,
                    line,
                    1,
                    format!("the header has no column for input `{}`", input.name),
                ))
            }
        }
    }
    for (k, c) in columns.iter().enumerate() {
        if fb.input_index(c).is_none() {
            return Err(parse_error(
                path,
                line,
                column_of(text, k),
                format!("`{c}` is not an input of the rule base"),
            ));
        }
    }
    Ok(Header {
        columns,
        input_column,
    })
}

/// One row: a finite number per column, into `row`.
fn row(path: &Path, line: usize, text: &str, columns: usize, row: &mut Vec<f64>) -> Result<()> {
    row.clear();
    for (k, f) in text.split_whitespace().enumerate() {
        match f.parse::<f64>() {
            // An infinite input has no degree of membership worth printing.
            Ok(v) if v.is_finite() => row.push(v),
            _ => {
                return Err(parse_error(
                    path,
                    line,
                    column_of(text, k),
                    format!("`{f}` is not a finite number"),
                ))
            }
        }
    }
    if row.len() != columns {
        return Err(parse_error(
            path,
            line,
            1,
            format!("{} values where the header names {columns}", row.len()),
        ));
    }
    Ok(())
}

/// The part of a line before its comment, or `None` for a blank one.
fn content(line: &str) -> Option<&str> {
    let l = line.split('#').next().unwrap_or("");
    (!l.trim().is_empty()).then_some(l)
}

/// Parses a point table for `fb`: the header names every input once; each row has a number per
/// column. Errors name the line and column.
pub fn parse(text: &str, path: &Path, fb: &FunctionBlock) -> Result<Points> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter_map(|(i, l)| content(l).map(|l| (i + 1, l)));
    let Some((header_line, header_text)) = lines.next() else {
        return Err(parse_error(path, 1, 1, "no header line of input names".into()));
    };
    let Header {
        columns,
        input_column,
    } = header(path, header_line, header_text, fb)?;
    let mut rows = Vec::new();
    for (line, l) in lines {
        let mut values = Vec::with_capacity(columns.len());
        row(path, line, l, columns.len(), &mut values)?;
        rows.push(values);
    }
    Ok(Points {
        columns,
        input_column,
        rows,
    })
}

/// Longest line of a points stream: a longer one is refused rather than buffered.
pub(crate) const MAX_LINE_BYTES: u64 = 1 << 20;

/// Reads a point table from `source` and writes each row with its outputs to `out` as it goes
/// (the same text as [`parse`] then [`evaluate`]), in memory bounded by one line: `mm-fuzzy
/// eval` on any length of stdin. `path` names the source in errors; errors writing `out` are
/// `on_write_error`'s.
pub fn eval_stream(
    source: &mut dyn std::io::BufRead,
    path: &Path,
    fb: &FunctionBlock,
    engine: &Engine,
    out: &mut dyn std::io::Write,
    on_write_error: &dyn Fn(std::io::Error) -> Error,
) -> Result<()> {
    use std::io::{BufRead as _, Read as _};
    let mut text = String::new();
    let mut number = 0usize;
    let mut next_line = |text: &mut String| -> Result<Option<usize>> {
        text.clear();
        number += 1;
        let n = (&mut *source)
            .take(MAX_LINE_BYTES + 1)
            .read_line(text)
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::InvalidData => {
                    parse_error(path, number, 1, "the line is not valid UTF-8".into())
                }
                _ => Error::io(path, e),
            })?;
        if n as u64 > MAX_LINE_BYTES {
            return Err(parse_error(
                path,
                number,
                1,
                format!("the line is longer than {MAX_LINE_BYTES} bytes"),
            ));
        }
        Ok((n > 0).then_some(number))
    };
    let (header_line, h) = loop {
        let Some(line) = next_line(&mut text)? else {
            return Err(parse_error(path, 1, 1, "no header line of input names".into()));
        };
        if let Some(l) = content(&text) {
            break (line, header(path, line, l, fb)?);
        }
    };
    let _ = header_line;
    let names: Vec<&str> = h
        .columns
        .iter()
        .map(String::as_str)
        .chain(fb.outputs.iter().map(|o| o.name.as_str()))
        .collect();
    writeln!(out, "{}", names.join(" ")).map_err(on_write_error)?;
    let mut values = Vec::with_capacity(h.columns.len());
    let mut inputs = vec![0.0; fb.inputs.len()];
    let mut outputs = vec![0.0; fb.outputs.len()];
    let mut line_out = String::new();
    while let Some(line) = next_line(&mut text)? {
        let Some(l) = content(&text) else { continue };
        row(path, line, l, h.columns.len(), &mut values)?;
        for (i, &c) in h.input_column.iter().enumerate() {
            inputs[i] = values[c];
        }
        engine.eval(&inputs, &mut outputs);
        line_out.clear();
        write_row(&mut line_out, &values, &outputs);
        out.write_all(line_out.as_bytes()).map_err(on_write_error)?;
    }
    out.flush().map_err(on_write_error)
}

/// One output row: the inputs as given, then the outputs, shortest round-trip form.
fn write_row(s: &mut String, values: &[f64], outputs: &[f64]) {
    let mut first = true;
    for v in values.iter().chain(outputs.iter()) {
        if !first {
            s.push(' ');
        }
        first = false;
        let _ = write!(s, "{v}");
    }
    s.push('\n');
}

/// 1-based column of the k-th whitespace-separated field.
fn column_of(line: &str, k: usize) -> usize {
    let mut count = 0;
    let mut in_field = false;
    for (i, ch) in line.char_indices() {
        if ch.is_whitespace() {
            in_field = false;
        } else if !in_field {
            if count == k {
                return line[..i].chars().count() + 1;
            }
            count += 1;
            in_field = true;
        }
    }
    1
}

/// Evaluates every row and writes the table back with the outputs appended. Numbers are
/// written in Rust's shortest round-trip form, so the text carries the exact f64.
pub fn evaluate(points: &Points, fb: &FunctionBlock, engine: &Engine) -> String {
    let mut s = String::new();
    let names: Vec<&str> = points
        .columns
        .iter()
        .map(String::as_str)
        .chain(fb.outputs.iter().map(|o| o.name.as_str()))
        .collect();
    s.push_str(&names.join(" "));
    s.push('\n');
    let mut inputs = vec![0.0; fb.inputs.len()];
    let mut outputs = vec![0.0; fb.outputs.len()];
    for row in &points.rows {
        for (i, &c) in points.input_column.iter().enumerate() {
            inputs[i] = row[c];
        }
        engine.eval(&inputs, &mut outputs);
        write_row(&mut s, row, &outputs);
    }
    s
}
