//! `mm-sweep`'s figures, drawn from a summary alone so that a merged summary draws the same
//! figures as an unsharded run (ARCHITECTURE.md, "Sweeps"). They use the recording figures'
//! drawing pieces (`analysis::plots`); the sweep depends on the analysis, never the reverse.

use crate::math::Bounded;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::analysis::plots::{line_chart, png, Ranges, Series, DESIRED, FONT, MEASURED, PLATFORM, SIZE};
use crate::error::Result;

/// The value of the cell whose middle is at `v` on a category axis, or nothing between cells.
fn cell_label(values: &[f64], v: f64) -> String {
    let k = v.round();
    if (v - k).abs() > 1e-6 || k < 0.0 {
        return String::new();
    }
    values
        .get(k as usize)
        .map_or_else(String::new, |x| format!("{x:.4}"))
}

/// The metric the sweep figures show: the tracking error after settling, worst case.
const SWEEP_METRIC: &str = "ee_error_after_settle.max_m";

/// `mm-sweep`'s figures: for each numeric axis, the metric's worst and median against it; a
/// heat map of the worst over the first two numeric axes; and, with rule-base sets, each set's
/// metric at every grid point with how often each is the better. Returns the files written.
pub fn draw(summary: &super::Summary, dir: &Path) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let numeric = |axis: &str| {
        summary
            .runs
            .iter()
            .all(|r| r.axes.get(axis).is_some_and(serde_json::Value::is_number))
    };
    let numeric_axes: Vec<&String> = summary.axes.iter().filter(|a| numeric(a)).collect();
    for axis in &numeric_axes {
        written.extend(axis_figure(summary, axis, dir)?);
    }
    if let [a, b, ..] = numeric_axes[..] {
        written.push(heat_map(summary, a, b, dir)?);
    }
    if summary.axes.iter().any(|a| a == "rulebases") {
        written.push(rulebase_figure(summary, dir)?);
    }
    Ok(written)
}

/// Errors are drawn in millimetres.
fn mm(v: f64) -> f64 {
    v * 1e3
}

/// The metric's worst and median against one numeric axis; none when the summary has no
/// aggregate for it.
fn axis_figure(summary: &super::Summary, axis: &str, dir: &Path) -> Result<Option<PathBuf>> {
    let Some(by_value) = summary.aggregates.get(axis) else {
        return Ok(None);
    };
    let mut worst = Vec::new();
    let mut median = Vec::new();
    for (label, metrics) in by_value {
        if let (Ok(x), Some(a)) = (label.parse::<f64>(), metrics.get(SWEEP_METRIC)) {
            worst.push((x, mm(a.worst)));
            median.push((x, mm(a.median)));
        }
    }
    worst.sort_by(|a, b| a.0.total_cmp(&b.0));
    median.sort_by(|a, b| a.0.total_cmp(&b.0));
    let file = dir.join(format!("sweep_{}.png", axis.replace(['.', '/'], "_")));
    let title = format!("{SWEEP_METRIC} against {axis} (worst and median over the other axes)");
    png(&file, SIZE, |root| {
        line_chart(
            root,
            (&title, axis, "error [mm]"),
            &[
                Series {
                    label: "worst",
                    color: MEASURED,
                    points: worst,
                },
                Series {
                    label: "median",
                    color: DESIRED,
                    points: median,
                },
            ],
            Ranges::OfPoints,
            false,
        )
    })
    .map(Some)
}

/// The worst of the metric over two numeric axes, one coloured cell per grid point.
fn heat_map(summary: &super::Summary, a: &str, b: &str, dir: &Path) -> Result<PathBuf> {
    let values = |axis: &str| {
        let mut v: Vec<f64> = summary
            .runs
            .iter()
            .filter_map(|r| r.axes[axis].as_f64())
            .collect();
        v.sort_by(f64::total_cmp);
        v.dedup();
        v
    };
    let (xs, ys) = (values(a), values(b));
    let mut cell = vec![f64::NEG_INFINITY; xs.len() * ys.len()];
    for r in &summary.runs {
        let (Some(x), Some(y), Some(v)) = (
            r.axes[a].as_f64(),
            r.axes[b].as_f64(),
            r.metrics.get(SWEEP_METRIC),
        ) else {
            continue;
        };
        let i = xs.iter().position(|q| *q == x).expect("a value of the axis");
        let j = ys.iter().position(|q| *q == y).expect("a value of the axis");
        let c = &mut cell[i * ys.len() + j];
        *c = c.at_least(mm(*v));
    }
    let file = dir.join(format!(
        "sweep_heat_{}_{}.png",
        a.replace('.', "_"),
        b.replace('.', "_")
    ));
    let title = format!("worst {SWEEP_METRIC} [mm] over {a} × {b}");
    png(&file, SIZE, |root| {
        let finite = cell.iter().copied().filter(|v| v.is_finite());
        let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
            (l.at_most(v), h.at_least(v))
        });
        let mut chart = ChartBuilder::on(root)
            .caption(&title, (FONT, 20))
            .margin(12)
            .x_label_area_size(50)
            .y_label_area_size(90)
            // Cell k spans k ± 0.5, so the integer ticks are the cells' middles.
            .build_cartesian_2d(-0.5..xs.len() as f64 - 0.5, -0.5..ys.len() as f64 - 0.5)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(a)
            .y_desc(b)
            .x_labels(xs.len())
            .y_labels(ys.len())
            .x_label_formatter(&|v| cell_label(&xs, *v))
            .y_label_formatter(&|v| cell_label(&ys, *v))
            .label_style((FONT, 12))
            .draw()?;
        // Colour by log error: the grid spans orders of magnitude.
        let (l0, l1) = (
            crate::math::log10(lo.at_least(1e-6)),
            crate::math::log10(hi.at_least(1e-6)),
        );
        for i in 0..xs.len() {
            for j in 0..ys.len() {
                let v = cell[i * ys.len() + j];
                if !v.is_finite() {
                    continue;
                }
                let u = if l1 > l0 {
                    ((crate::math::log10(v.at_least(1e-6)) - l0) / (l1 - l0)).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (x0, y0) = (i as f64 - 0.5, j as f64 - 0.5);
                chart.draw_series([Rectangle::new(
                    [(x0, y0), (x0 + 1.0, y0 + 1.0)],
                    HSLColor(0.66 * (1.0 - u), 0.75, 0.5).filled(),
                )])?;
                chart.draw_series([Text::new(
                    if v < 1.0 {
                        format!("{v:.2}")
                    } else {
                        format!("{v:.1}")
                    },
                    (x0 + 0.1, y0 + 0.6),
                    (FONT, 11).into_font(),
                )])?;
            }
        }
        Ok(())
    })
}

/// Each rule-base set's metric at every grid point of the other axes, and how often each set
/// is the better.
fn rulebase_figure(summary: &super::Summary, dir: &Path) -> Result<PathBuf> {
    // Each set's metric at every grid point of the other axes, in run order.
    let mut sets: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    let mut points: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
    for r in &summary.runs {
        let set = r.axes["rulebases"].as_str().unwrap_or("").to_string();
        let mut others = r.axes.clone();
        others.remove("rulebases");
        let key = serde_json::to_string(&others).unwrap_or_default();
        if let Some(v) = r.metrics.get(SWEEP_METRIC) {
            points.entry(key).or_default().insert(set, mm(*v));
        }
    }
    let mut wins: BTreeMap<String, usize> = BTreeMap::new();
    for (k, (_, by_set)) in points.iter().enumerate() {
        for (set, v) in by_set {
            sets.entry(set.clone()).or_default().push((k as f64, *v));
        }
        if let Some((winner, _)) = by_set.iter().min_by(|a, b| a.1.total_cmp(b.1)) {
            *wins.entry(winner.clone()).or_default() += 1;
        }
    }
    let tally: Vec<String> = wins.iter().map(|(s, n)| format!("{s} better at {n}")).collect();
    let title = format!(
        "{SWEEP_METRIC} per grid point, by rule-base set ({})",
        tally.join(", ")
    );
    let colors = [MEASURED, DESIRED, PLATFORM, BLACK];
    let labels: Vec<String> = sets.keys().cloned().collect();
    let series: Vec<Series> = sets
        .into_values()
        .zip(&labels)
        .enumerate()
        .map(|(k, (points, label))| Series {
            label,
            color: colors[k % colors.len()],
            points,
        })
        .collect();
    let file = dir.join("sweep_rulebases.png");
    png(&file, SIZE, |root| {
        line_chart(
            root,
            (&title, "grid point (the other axes, in run order)", "error [mm]"),
            &series,
            Ranges::OfPoints,
            false,
        )
    })
}
