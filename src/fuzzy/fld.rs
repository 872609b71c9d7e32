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

/// Parses a point table for `fb`: the header names every input once; each row has a number per
/// column. Errors name the line and column.
pub fn parse(text: &str, path: &Path, fb: &FunctionBlock) -> Result<Points> {
    let err = |line: usize, column: usize, message: String| Error::Parse {
        path: path.to_path_buf(),
        line,
        column,
        message,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.split('#').next().unwrap_or("")))
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((header_line, header)) = lines.next() else {
        return Err(err(1, 1, "no header line of input names".into()));
    };
    let columns: Vec<String> = header.split_whitespace().map(str::to_string).collect();
    let mut input_column = Vec::new();
    for input in &fb.inputs {
        match columns.iter().position(|c| c.eq_ignore_ascii_case(&input.name)) {
            Some(c) => input_column.push(c),
            None => {
                return Err(err(
                    header_line,
                    1,
                    format!("the header has no column for input `{}`", input.name),
                ))
            }
        }
    }
    for (k, c) in columns.iter().enumerate() {
        if fb.input_index(c).is_none() {
            let col = column_of(header, k);
            return Err(err(
                header_line,
                col,
                format!("`{c}` is not an input of the rule base"),
            ));
        }
    }
    let mut rows = Vec::new();
    for (line, l) in lines {
        let fields: Vec<&str> = l.split_whitespace().collect();
        if fields.len() != columns.len() {
            return Err(err(
                line,
                1,
                format!("{} values where the header names {}", fields.len(), columns.len()),
            ));
        }
        let mut row = Vec::with_capacity(fields.len());
        for (k, f) in fields.iter().enumerate() {
            match f.parse::<f64>() {
                Ok(v) if !v.is_nan() => row.push(v),
                _ => return Err(err(line, column_of(l, k), format!("`{f}` is not a number"))),
            }
        }
        rows.push(row);
    }
    Ok(Points {
        columns,
        input_column,
        rows,
    })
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
        let mut first = true;
        for v in row.iter().chain(outputs.iter()) {
            if !first {
                s.push(' ');
            }
            first = false;
            let _ = write!(s, "{v}");
        }
        s.push('\n');
    }
    s
}
