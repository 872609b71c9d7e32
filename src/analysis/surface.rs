//! `mm-fuzzy surface`: a two-input rule base's control surface as PNG, drawn with the
//! recording figures' pieces (`analysis::plots`) but for a rule base, not a recording.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::plots::{axes_3d, axis_titles_3d, png, span, FONT};
use crate::error::{Error, Result};
use crate::math::Bounded;

/// The largest `mm-fuzzy surface --resolution`: a 900 px picture shows no finer grid (200
/// points is 4 px a cell), and drawing is what grows: the largest accepted rule base's most
/// jagged surface (16 384 rules, a checkerboard of ±1e9) draws in 1.6 s at 200 and 23 s at
/// 1000 (README, "Limits on inputs").
pub const MAX_SURFACE_RESOLUTION: usize = 200;

/// A two-input rule base's control surface: its first output over the inputs' ranges (their
/// RANGE, else the extent of their terms), evaluated on a `resolution`² grid.
pub fn control_surface(rules: &crate::scenario::RuleBase, path: &Path, resolution: usize) -> Result<PathBuf> {
    let block = &rules.block;
    if block.inputs.len() != 2 || block.outputs.is_empty() {
        return Err(Error::invalid(
            &rules.origin,
            "VAR_INPUT",
            format!(
                "a control surface needs two inputs and an output; this rule base has {} inputs",
                block.inputs.len()
            ),
        ));
    }
    let (r0, r1) = (block.inputs[0].universe(), block.inputs[1].universe());
    if !(2..=MAX_SURFACE_RESOLUTION).contains(&resolution) {
        return Err(Error::invalid(
            path,
            "--resolution",
            format!("must be 2 to {MAX_SURFACE_RESOLUTION} points per input, got {resolution}"),
        ));
    }
    let n = resolution;
    let at = |(lo, hi): (f64, f64), k: usize| lo + (hi - lo) * k as f64 / (n - 1) as f64;
    let grid = |r: (f64, f64)| (0..n).map(move |k| at(r, k));
    let output = &block.outputs[0];
    let fallback = output.default.unwrap_or(0.0);
    let mut out = vec![0.0; block.outputs.len()];
    let values: Vec<f64> = (0..n * n)
        .map(|i| {
            rules.engine.eval(&[at(r0, i / n), at(r1, i % n)], &mut out);
            if out[0].is_finite() {
                out[0]
            } else {
                fallback
            }
        })
        .collect();
    // Each grid point is evaluated once; the drawing looks its value up by position.
    let index = |(lo, hi): (f64, f64), x: f64| {
        let k = if hi > lo {
            (x - lo) / (hi - lo) * (n - 1) as f64
        } else {
            0.0
        };
        (k.round().at_least(0.0) as usize).min(n - 1)
    };
    let eval = |a: f64, b: f64| values[index(r0, a) * n + index(r1, b)];
    let yr = span(values.iter().copied());
    let (lo, hi) = (yr.start, yr.end);
    let title = format!("{}: control surface of {}", block.name, output.name);
    let (in0, in1, out_name) = (
        block.inputs[0].name.clone(),
        block.inputs[1].name.clone(),
        output.name.clone(),
    );
    png(path, (900, 800), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT, 22))
            .margin(20)
            .margin_top(50)
            .build_cartesian_3d(r0.0..r0.1, yr, r1.0..r1.1)?;
        axes_3d(&mut chart, 0.7, 0.35, 0.8)?;
        let style = |y: &f64| {
            let u = ((*y - lo) / (hi - lo)).clamp(0.0, 1.0);
            HSLColor(0.66 * (1.0 - u), 0.75, 0.5).mix(0.85).filled()
        };
        chart.draw_series(SurfaceSeries::xoz(grid(r0), grid(r1), eval).style_func(&style))?;
        axis_titles_3d(root, &chart, [r0, (lo, hi), r1], [&in0, &out_name, &in1])?;
        Ok(())
    })
}
