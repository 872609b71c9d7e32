//! A `samples` task's path: its CSV, read and checked cell by cell.

use std::path::PathBuf;

use super::validate::WORLD_M;
use crate::error::{Error, Result};

/// A `samples` task's CSV as loaded: where it came from, its text (to be stored in
/// recordings, as rule bases are) and the spline through it.
#[derive(Debug, Clone)]
pub struct SampledPath {
    /// Where it came from (a file, or `file:attachment` inside a recording).
    pub origin: PathBuf,
    /// The CSV text as read.
    pub text: String,
    /// The spline through its rows.
    pub spline: crate::model::trajectory::Samples,
}

/// The columns a sampled path's CSV must have (others are ignored).
pub(crate) const SAMPLES_COLUMNS: [&str; 4] = ["t_s", "x_m", "y_m", "z_m"];

/// Fewest rows of a sampled path: a cubic needs four points to be more than a parabola.
pub(crate) const MIN_SAMPLES: usize = 4;

impl SampledPath {
    /// Parses CSV text with the header `t_s,x_m,y_m,z_m` (in any order, other columns
    /// ignored): times strictly increasing, every number finite, at least `MIN_SAMPLES` rows.
    /// Errors name `origin`, the line and the column.
    pub fn parse(text: String, origin: PathBuf) -> Result<Self> {
        let at = |line: usize, column: usize, message: String| Error::Parse {
            path: origin.clone(),
            line,
            column,
            message,
        };
        let mut lines = text
            .trim_start_matches('\u{feff}')
            .lines()
            .enumerate()
            .map(|(k, l)| (k + 1, l.trim_end_matches('\r')))
            .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
        let Some((header_line, header)) = lines.next() else {
            return Err(at(
                1,
                1,
                format!(
                    "empty; a sampled path needs the header {}",
                    SAMPLES_COLUMNS.join(",")
                ),
            ));
        };
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let mut index = [0usize; 4];
        for (k, want) in SAMPLES_COLUMNS.iter().enumerate() {
            index[k] = names.iter().position(|n| n == want).ok_or_else(|| {
                at(
                    header_line,
                    1,
                    format!(
                        "no column `{want}` in the header ({header:?}); a sampled path needs {}",
                        SAMPLES_COLUMNS.join(",")
                    ),
                )
            })?;
        }
        let mut times_s = Vec::new();
        let mut points_m = Vec::new();
        for (line, row) in lines {
            let cells: Vec<&str> = row.split(',').collect();
            if cells.len() != names.len() {
                return Err(at(
                    line,
                    1,
                    format!("{} fields; the header has {}", cells.len(), names.len()),
                ));
            }
            let v = sample_row(&cells, &index, line, &at)?;
            if let Some(&previous) = times_s.last() {
                if v[0] <= previous {
                    return Err(at(
                        line,
                        column_of(&cells, index[0]),
                        format!("t_s: {} does not increase on the row before ({previous})", v[0]),
                    ));
                }
            }
            times_s.push(v[0]);
            points_m.push([v[1], v[2], v[3]]);
        }
        if times_s.len() < MIN_SAMPLES {
            return Err(at(
                header_line,
                1,
                format!(
                    "{} rows; a sampled path needs at least {MIN_SAMPLES}",
                    times_s.len()
                ),
            ));
        }
        if times_s[times_s.len() - 1] - times_s[0] > 1e7 {
            return Err(at(header_line, 1, "t_s: the path lasts more than 10⁷ s".into()));
        }
        let spline = crate::model::trajectory::Samples::new(&times_s, &points_m);
        Ok(SampledPath { origin, text, spline })
    }
}

/// The 1-based character column where field `k` of a CSV row starts.
pub(super) fn column_of(cells: &[&str], k: usize) -> usize {
    cells[..k].iter().map(|c| c.chars().count() + 1).sum::<usize>() + 1
}

/// One sampled-path row's `t_s, x_m, y_m, z_m` (in [`SAMPLES_COLUMNS`] order, read from the
/// header's positions `index`): numbers, finite, in range; errors name the line and column.
pub(super) fn sample_row(
    cells: &[&str],
    index: &[usize; 4],
    line: usize,
    at: &dyn Fn(usize, usize, String) -> Error,
) -> Result<[f64; 4]> {
    let mut v = [0.0f64; 4];
    for k in 0..4 {
        let column = column_of(cells, index[k]);
        let cell = cells[index[k]].trim();
        let x: f64 = cell.parse().map_err(|_| {
            at(
                line,
                column,
                format!("{}: {cell:?} is not a number", SAMPLES_COLUMNS[k]),
            )
        })?;
        if !x.is_finite() {
            return Err(at(
                line,
                column,
                format!("{}: must be finite, got {x}", SAMPLES_COLUMNS[k]),
            ));
        }
        if x.abs() > if k == 0 { 1e9 } else { WORLD_M } {
            return Err(at(
                line,
                column,
                format!("{}: {x} is out of range", SAMPLES_COLUMNS[k]),
            ));
        }
        v[k] = x;
    }
    Ok(v)
}
