//! `--plots DIR`: the chapter's Figures 12–21 from a recording, plus rule-firing heat maps, as
//! PNG drawn in Rust (plotters with a bundled DejaVu Sans, so no system fonts are needed).

use crate::math::Bounded;
use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::cartesian::Cartesian3d;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::figures::Figures;
use super::series::Sample;
use super::{Metrics, Recording, RuleFiring};
use crate::error::{Error, Result};

pub(crate) type Draw = std::result::Result<(), Box<dyn std::error::Error>>;

pub(crate) const SIZE: (u32, u32) = (1000, 640);
pub(crate) const FONT: &str = "sans-serif";
pub(crate) const DESIRED: RGBColor = RGBColor(0, 90, 200);
pub(crate) const MEASURED: RGBColor = RGBColor(220, 60, 30);
pub(crate) const PLATFORM: RGBColor = RGBColor(40, 150, 60);

/// Registers the bundled font once per process.
pub(crate) fn fonts() {
    static REGISTER: Once = Once::new();
    REGISTER.call_once(|| {
        let _ =
            plotters::style::register_font(FONT, FontStyle::Normal, include_bytes!("fonts/DejaVuSans.ttf"));
    });
}

/// Runs a drawing function into `dir/name`, turning drawing errors into one error naming the file.
pub(crate) fn png(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend, Shift>) -> Draw,
) -> Result<PathBuf> {
    fonts();
    // Figures are rewritten in place (a re-run refreshes them), but never left half-drawn.
    let output = crate::fsutil::Output::new(path, true, "png")?;
    let root = BitMapBackend::new(output.path(), size).into_drawing_area();
    let result = root
        .fill(&WHITE)
        .map_err(|e| e.into())
        .and_then(|()| draw(&root))
        .and_then(|()| root.present().map_err(|e| e.into()));
    drop(root);
    result.map_err(|e| Error::invalid(path, "png", e.to_string()))?;
    output.commit()
}

/// The range of values with a margin, never narrower than what the quantity means something
/// at: a millionth of its unit (figures are in m, rad and s) or 1e-4 of its magnitude. Data
/// that varies by rounding only (Figure 16's θ1 wobbling by 1e-13 rad on a start along the
/// line) then draws as the flat line it is, on ticks that say where it sits, instead of as
/// noise blown up to the full height on ten ticks that all read "0.0".
pub(crate) fn span(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.at_most(v), b.at_least(v))
        });
    if !lo.is_finite() {
        return -1.0..1.0;
    }
    let mid = 0.5 * (lo + hi);
    let least = (1e-4 * mid.abs()).at_least(1e-6);
    if hi - lo < least {
        return (mid - 0.5 * least)..(mid + 0.5 * least);
    }
    let pad = (hi - lo) * 0.05;
    (lo - pad)..(hi + pad)
}

/// A tick label for `v` on an axis `width` wide: as many decimals as the finest tick step
/// plotters may choose (a tenth of the width) needs to tell neighbours apart, and scientific
/// notation where that would take more than six.
pub(crate) fn tick_text(v: f64, width: f64) -> String {
    let step = (width / 10.0).at_least(f64::MIN_POSITIVE);
    let decimals = (-crate::math::log10(step)).ceil().at_least(0.0) as i32;
    // A tick within rounding of zero reads "0", not "-0.00".
    if v.abs() < 0.5 * step {
        return "0".into();
    }
    if decimals <= 6 {
        format!("{v:.*}", decimals as usize)
    } else {
        let magnitude = crate::math::log10(v.abs().at_least(step)).floor() as i32;
        format!("{v:.*e}", (decimals + magnitude).max(1) as usize)
    }
}

pub(crate) struct Series<'a> {
    pub(crate) label: &'a str,
    pub(crate) color: RGBColor,
    pub(crate) points: Vec<(f64, f64)>,
}

/// The axes' value ranges: from the points drawn, or from bounds known beforehand (a thinned
/// path's points may miss its extremes; its bounds do not).
pub(crate) enum Ranges {
    OfPoints,
    Known([(f64, f64); 2]),
}

pub(crate) fn line_chart(
    area: &DrawingArea<BitMapBackend, Shift>,
    (title, x_desc, y_desc): (&str, &str, &str),
    series: &[Series],
    ranges: Ranges,
    equal: bool,
) -> Draw {
    let (mut xr, mut yr) = match ranges {
        Ranges::OfPoints => (
            span(series.iter().flat_map(|s| s.points.iter().map(|p| p.0))),
            span(series.iter().flat_map(|s| s.points.iter().map(|p| p.1))),
        ),
        Ranges::Known([x, y]) => (span([x.0, x.1].into_iter()), span([y.0, y.1].into_iter())),
    };
    if equal {
        // Same metres per pixel on both axes, so paths keep their shape.
        let (w, h) = area.dim_in_pixel();
        let (sx, sy) = (
            (xr.end - xr.start) / f64::from(w),
            (yr.end - yr.start) / f64::from(h),
        );
        let s = sx.at_least(sy);
        let (cx, cy) = ((xr.start + xr.end) / 2.0, (yr.start + yr.end) / 2.0);
        xr = (cx - s * f64::from(w) / 2.0)..(cx + s * f64::from(w) / 2.0);
        yr = (cy - s * f64::from(h) / 2.0)..(cy + s * f64::from(h) / 2.0);
    }
    let (xr_width, yr_width) = (xr.end - xr.start, yr.end - yr.start);
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(xr, yr)?;
    let (x_width, y_width) = (xr_width, yr_width);
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_label_formatter(&|v| tick_text(*v, x_width))
        .y_label_formatter(&|v| tick_text(*v, y_width))
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .draw()?;
    for s in series {
        let color = s.color;
        chart
            .draw_series(LineSeries::new(s.points.iter().copied(), color.stroke_width(2)))?
            .label(s.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(2)));
    }
    if series.len() > 1 {
        chart
            .configure_series_labels()
            .label_font((FONT, 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()?;
    }
    Ok(())
}

/// Every figure a recording in memory has the data for; returns the files written.
pub fn draw_all(r: &Recording, m: &Metrics, dir: &Path) -> Result<Vec<PathBuf>> {
    let mut f = Figures::new(r.extent(), r.arm_period_s, r.loaded.scenario.arm.link_lengths_m);
    r.for_each_sample(&mut |s| {
        f.add(s);
        Ok(())
    })?;
    draw(&f, m, dir)
}

/// Every figure the data has; returns the files written.
pub fn draw(f: &Figures, m: &Metrics, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = Vec::new();
    if f.have_tracking {
        tracking_figures(f, dir, &mut out)?;
    }
    if f.samples > 0 {
        let path = f.path.samples();
        path_figure(f, &path, dir, &mut out)?;
        angle_figures(f, dir, &mut out)?;
        let file = dir.join("fig20_xyz_paths.png");
        out.push(png(&file, (900, 800), |root| xyz_paths(root, f, &path, false))?);
        let file = dir.join("fig21_perspective.png");
        out.push(png(&file, (900, 800), |root| xyz_paths(root, f, &path, true))?);
    }
    for (name, firing) in [
        ("precompensator", &m.precompensator_rule_firing),
        ("platform", &m.platform_rule_firing),
    ] {
        if let Some(firing) = firing {
            let path = dir.join(format!("rules_{name}.png"));
            out.push(png(&path, (900, 760), |root| {
                heat_map(root, &format!("{name} rule firings"), firing)
            })?);
        }
    }
    Ok(out)
}

/// Figures 12–14: desired and measured x, y, z of the tool, with the error below.
fn tracking_figures(f: &Figures, dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let t = |n: u64| f.time_s(n);
    for (axis, name, fig) in [(0, "x", 12), (1, "y", 13), (2, "z", 14)] {
        let path = dir.join(format!("fig{fig}_{name}.png"));
        out.push(png(&path, (SIZE.0, 820), |root| {
            let (top, bottom) = root.split_vertically(480);
            line_chart(
                &top,
                (
                    &format!("Figure {fig}: desired and measured {name} of the end effector"),
                    "time [s]",
                    &format!("{name} [m]"),
                ),
                &[
                    Series {
                        label: "desired",
                        color: DESIRED,
                        points: f.desired_m[axis].points(t),
                    },
                    Series {
                        label: "measured",
                        color: MEASURED,
                        points: f.measured_m[axis].points(t),
                    },
                ],
                Ranges::OfPoints,
                false,
            )?;
            line_chart(
                &bottom,
                (
                    &format!("tracking error in {name} (measured − desired)"),
                    "time [s]",
                    &format!("error {name} [mm]"),
                ),
                &[Series {
                    label: "error",
                    color: BLACK,
                    points: f.error_mm[axis].points(t),
                }],
                Ranges::OfPoints,
                false,
            )
        })?);
    }
    Ok(())
}

/// The lowest and highest of two optional ranges.
fn union(a: Option<(f64, f64)>, b: Option<(f64, f64)>) -> (f64, f64) {
    match (a, b) {
        (Some(a), Some(b)) => (a.0.at_most(b.0), a.1.at_least(b.1)),
        (Some(r), None) | (None, Some(r)) => r,
        (None, None) => (f64::NAN, f64::NAN),
    }
}

/// Figure 15: the X–Y paths of the tool, the platform's point B and the desired line.
fn path_figure(f: &Figures, path: &[Sample], dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let file = dir.join("fig15_xy_paths.png");
    let mut series = vec![
        Series {
            label: "end effector",
            color: MEASURED,
            points: path.iter().map(|s| (s.tool_m[0], s.tool_m[1])).collect(),
        },
        Series {
            label: "platform (point B)",
            color: PLATFORM,
            points: path.iter().filter_map(|s| s.b_m).map(|b| (b[0], b[1])).collect(),
        },
    ];
    let axis = |i: usize| union(f.tool_bounds.axis(i), f.b_bounds.axis(i));
    let mut ranges = [axis(0), axis(1)];
    if f.have_tracking {
        series.insert(
            0,
            Series {
                label: "desired path",
                color: DESIRED,
                points: path
                    .iter()
                    .filter_map(|s| s.desired_tool_m)
                    .map(|d| (d[0], d[1]))
                    .collect(),
            },
        );
        for (i, r) in ranges.iter_mut().enumerate() {
            *r = union(Some(*r), f.desired_bounds.axis(i));
        }
    }
    out.push(png(&file, (900, 900), |root| {
        line_chart(
            root,
            (
                "Figure 15: X–Y paths of the end effector and the platform",
                "x [m]",
                "y [m]",
            ),
            &series,
            Ranges::Known(ranges),
            true,
        )
    })?);
    Ok(())
}

/// Figures 16–19: θ1, θ2, θ3 and φ over time.
fn angle_figures(f: &Figures, dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let t = |n: u64| f.time_s(n);
    let angles = [
        (
            16,
            "theta1",
            "θ1: arm yaw relative to the platform",
            &f.q_rad[0],
            MEASURED,
        ),
        (
            17,
            "theta2",
            "θ2: shoulder pitch (positive lowers the arm)",
            &f.q_rad[1],
            MEASURED,
        ),
        (18, "theta3", "θ3: elbow pitch", &f.q_rad[2], MEASURED),
        (19, "phi", "φ, the platform's heading", &f.heading_rad, PLATFORM),
    ];
    for (fig, file, title, series, color) in angles {
        let path = dir.join(format!("fig{fig}_{file}.png"));
        out.push(png(&path, SIZE, |root| {
            line_chart(
                root,
                (&format!("Figure {fig}: {title}"), "time [s]", "angle [rad]"),
                &[Series {
                    label: file,
                    color,
                    points: series.points(t),
                }],
                Ranges::OfPoints,
                false,
            )
        })?);
    }
    Ok(())
}

type Chart3d<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian3d<RangedCoordf64, RangedCoordf64, RangedCoordf64>>;

/// Sets a 3D chart's view (angles in radians) and draws its axes and grid.
pub(crate) fn axes_3d(chart: &mut Chart3d, yaw_rad: f64, pitch_rad: f64, scale: f64) -> Draw {
    chart.with_projection(|mut p| {
        p.yaw = yaw_rad;
        p.pitch = pitch_rad;
        p.scale = scale;
        p.into_matrix()
    });
    chart
        .configure_axes()
        .label_style((FONT, 13))
        .light_grid_style(BLACK.mix(0.1))
        .max_light_lines(3)
        .draw()?;
    Ok(())
}

/// Titles for a 3D chart's axes, in plotters' axis order (first horizontal, vertical, second
/// horizontal): plotters 0.3 draws a 3D chart's ticks but no axis titles. Each title goes beside
/// the edge plotters draws that axis's ticks on, found the way plotters 0.3.7 finds it
/// (`Cartesian3d` `draw_axis_panel` and `draw_axis`): every axis has a back panel at the end
/// whose corner is deeper; an axis is drawn on one of the edges its two neighbours' panels
/// share with it, the least deep, then the highest on screen; its labels point away from the
/// plotting area's middle, horizontally or vertically, whichever is more across the edge. A
/// horizontal axis's title sits past the middle of its labels, the vertical one's level with the top
/// of its edge. (Titles at an axis's far end land next to the other axis's ticks.)
pub(crate) fn axis_titles_3d(
    root: &DrawingArea<BitMapBackend, Shift>,
    chart: &Chart3d,
    ranges: [(f64, f64); 3],
    titles: [&str; 3],
) -> Draw {
    let coord = chart.as_coord_spec();
    let px = |p: [f64; 3]| coord.translate(&(p[0], p[1], p[2]));
    let depth = |p: [f64; 3]| coord.projected_depth(&p[0], &p[1], &p[2]);
    let lo = [ranges[0].0, ranges[1].0, ranges[2].0];
    let panel = |i: usize| {
        let mut c = lo;
        c[i] = ranges[i].1;
        if depth(lo) >= depth(c) {
            ranges[i].0
        } else {
            ranges[i].1
        }
    };
    let (x_pixels, y_pixels) = chart.plotting_area().get_pixel_range();
    let middle = (
        (x_pixels.start + x_pixels.end) / 2,
        (y_pixels.start + y_pixels.end) / 2,
    );
    let style = (FONT, 17)
        .into_text_style(root)
        .pos(plotters::style::text_anchor::Pos::new(
            plotters::style::text_anchor::HPos::Center,
            plotters::style::text_anchor::VPos::Center,
        ));
    for (axis, title) in titles.iter().enumerate() {
        let mut edges = Vec::new();
        for i in (0..3).filter(|&i| i != axis) {
            let j = 3 - axis - i;
            for end_j in [ranges[j].0, ranges[j].1] {
                let mut start = lo;
                start[i] = panel(i);
                start[j] = end_j;
                start[axis] = ranges[axis].0;
                let mut end = start;
                end[axis] = ranges[axis].1;
                edges.push((start, end));
            }
        }
        let (start, end) = edges
            .into_iter()
            .min_by_key(|&(s, e)| (depth(s) + depth(e), px(s).1 + px(e).1))
            .expect("four candidate edges");
        let (begin, finish) = (px(start), px(end));
        let along = (finish.0 - begin.0, finish.1 - begin.1);
        let x_dir = if begin.0 < middle.0 { -1 } else { 1 };
        let y_dir = if begin.1 < middle.1 { -1 } else { 1 };
        let place = if axis == 1 {
            // The vertical axis: level with the top of its edge, past its labels' width (its
            // top end may meet another axis's last label).
            let top = if finish.1 < begin.1 { finish } else { begin };
            (top.0 + x_dir * 62, top.1 - 14)
        } else {
            let mid = ((begin.0 + finish.0) / 2, (begin.1 + finish.1) / 2);
            // The side the labels are on, and how far they reach: their width when they stand
            // beside the edge, their height when above or below it.
            let (dir, reach) = if (x_dir * along.0).abs() < (y_dir * along.1).abs() {
                ((x_dir, 0), 75.0)
            } else {
                ((0, y_dir), 48.0)
            };
            // Out along the edge's normal on the labels' side, so a slanted edge's title clears
            // the labels of its neighbouring ticks too.
            let (ax, ay) = (f64::from(along.0), f64::from(along.1));
            let norm = crate::math::hypot(ax, ay).at_least(1.0);
            let (mut nx, mut ny) = (-ay / norm, ax / norm);
            if nx * f64::from(dir.0) + ny * f64::from(dir.1) < 0.0 {
                (nx, ny) = (-nx, -ny);
            }
            (mid.0 + (nx * reach) as i32, mid.1 + (ny * reach) as i32)
        };
        root.draw(&Text::new(title.to_string(), place, style.clone()))?;
    }
    Ok(())
}

/// Figure 20 (the X–Y–Z paths) and, with `robot`, Figure 21: the same in perspective with the
/// mobile manipulator drawn at a few instants.
fn xyz_paths(root: &DrawingArea<BitMapBackend, Shift>, f: &Figures, path: &[Sample], robot: bool) -> Draw {
    let l = f.link_lengths_m;
    let ground = |i: usize| union(f.tool_bounds.axis(i), f.b_bounds.axis(i));
    let height = union(f.tool_bounds.axis(2), Some((0.0, l[0])));
    let (xr, yr, mut zr) = (
        span([ground(0).0, ground(0).1].into_iter()),
        span([ground(1).0, ground(1).1].into_iter()),
        span([height.0, height.1].into_iter()),
    );
    if robot {
        // plotters draws every axis the same length: give height a range a third of the
        // ground's, so the arm is not stretched tenfold against the floor.
        let ground = (xr.end - xr.start).at_least(yr.end - yr.start);
        zr = 0.0..zr.end.at_least(ground / 3.0);
    }
    let title = if robot {
        "Figure 21: 3D perspective of the mobile manipulator"
    } else {
        "Figure 20: X–Y–Z paths"
    };
    // plotters' 3D charts have their second axis vertical: (x, z, y) puts world z up.
    // Figure 21's steeper view lifts the box's top corner towards the title: a smaller scale
    // keeps its ticks and the vertical axis's title clear of it.
    let ranges = [(xr.start, xr.end), (zr.start, zr.end), (yr.start, yr.end)];
    let mut chart = ChartBuilder::on(root)
        .caption(title, (FONT, 22))
        .margin(20)
        .margin_top(60)
        .build_cartesian_3d(xr, zr, yr)?;
    axes_3d(
        &mut chart,
        -0.5,
        if robot { 0.45 } else { 0.3 },
        if robot { 0.7 } else { 0.8 },
    )?;
    axis_titles_3d(root, &chart, ranges, ["x [m]", "z [m]", "y [m]"])?;
    // World (x, y, z) as plotters' (x, z, y).
    let paths = [
        (
            "desired",
            DESIRED,
            path.iter()
                .filter_map(|s| s.desired_tool_m)
                .map(|d| (d[0], d[2], d[1]))
                .collect::<Vec<_>>(),
        ),
        (
            "end effector",
            MEASURED,
            path.iter()
                .map(|s| (s.tool_m[0], s.tool_m[2], s.tool_m[1]))
                .collect(),
        ),
        (
            "platform (B)",
            PLATFORM,
            path.iter()
                .filter_map(|s| s.b_m)
                .map(|b| (b[0], 0.0, b[1]))
                .collect(),
        ),
    ];
    for (label, color, points) in paths {
        if points.is_empty() {
            continue;
        }
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(2)));
    }
    if robot {
        for s in &f.robot {
            draw_robot(&mut chart, l, s)?;
        }
    }
    chart
        .configure_series_labels()
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// The mobile manipulator at one sample: its links (eq. 1–2) and the platform's outline.
fn draw_robot(chart: &mut Chart3d, l: [f64; 3], s: &Sample) -> Draw {
    let (Some(p), Some(b)) = (s.platform, s.b_m) else {
        return Ok(());
    };
    let (q, (bx, by), phi) = (s.q_rad, (b[0], b[1]), p[2]);
    // The links of eq. (1)–(2): base column, shoulder to elbow, elbow to tool.
    let yaw = q[0] + phi;
    let (sy, cy) = crate::math::sin_cos(yaw);
    let elbow_r = l[1] * crate::math::cos(q[1]);
    let elbow_z = l[0] - l[1] * crate::math::sin(q[1]);
    let joints = [
        (bx, 0.0, by),
        (bx, l[0], by),
        (bx + cy * elbow_r, elbow_z, by + sy * elbow_r),
        (s.tool_m[0], s.tool_m[2], s.tool_m[1]),
    ];
    chart.draw_series(LineSeries::new(joints, BLACK.stroke_width(3)))?;
    chart.draw_series(joints.iter().map(|p| Circle::new(*p, 3, BLACK.filled())))?;
    // The platform body: a rectangle on the ground around the axle centre O.
    let (ps, pc) = crate::math::sin_cos(phi);
    let (ox, oy) = (p[0], p[1]);
    let corner = |f: f64, w: f64| (ox + pc * f - ps * w, 0.0, oy + ps * f + pc * w);
    let body = [
        corner(-0.2, -0.3),
        corner(0.45, -0.3),
        corner(0.45, 0.3),
        corner(-0.2, 0.3),
        corner(-0.2, -0.3),
    ];
    chart.draw_series(LineSeries::new(body, PLATFORM.stroke_width(2)))?;
    Ok(())
}

/// A grid of the rules by their two inputs' terms, shaded by how often each fired.
fn heat_map(root: &DrawingArea<BitMapBackend, Shift>, title: &str, f: &RuleFiring) -> Draw {
    let mut rows: Vec<String> = Vec::new();
    let mut cols: Vec<String> = Vec::new();
    for (a, b) in &f.terms {
        if !rows.contains(a) {
            rows.push(a.clone());
        }
        if !cols.contains(b) {
            cols.push(b.clone());
        }
    }
    let most = f.fired.iter().copied().max().unwrap_or(0).max(1) as f64;
    let (nr, nc) = (rows.len() as f64, cols.len() as f64);
    let mut chart = ChartBuilder::on(root)
        .caption(format!("{title} ({} evaluations)", f.evaluations), (FONT, 22))
        .margin(16)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..nc, 0.0..nr)?;
    let (rows_c, cols_c) = (rows.clone(), cols.clone());
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(cols.len() * 2 + 1)
        .y_labels(rows.len() * 2 + 1)
        .x_label_formatter(&move |x| label_at(&cols_c, *x))
        .y_label_formatter(&move |y| label_at(&rows_c, *y))
        .x_desc(format!("{} term", f.input_names.1))
        .y_desc(format!("{} term", f.input_names.0))
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .draw()?;
    for k in 0..f.labels.len() {
        let i = rows.iter().position(|r| *r == f.terms[k].0).unwrap_or(0) as f64;
        let j = cols.iter().position(|c| *c == f.terms[k].1).unwrap_or(0) as f64;
        // Log shading, so rules that fire rarely still show.
        let level = if f.fired[k] == 0 {
            0.0
        } else {
            crate::math::ln(1.0 + f.fired[k] as f64) / crate::math::ln(1.0 + most)
        };
        let shade = |c: u8| (255.0 - level * (255.0 - f64::from(c))) as u8;
        let color = RGBColor(shade(20), shade(60), shade(160));
        chart.draw_series(std::iter::once(Rectangle::new(
            [(j, i), (j + 1.0, i + 1.0)],
            color.filled(),
        )))?;
        chart.draw_series(std::iter::once(Rectangle::new(
            [(j, i), (j + 1.0, i + 1.0)],
            BLACK.mix(0.3),
        )))?;
        let text_color = if level > 0.6 { WHITE } else { BLACK };
        chart.draw_series(std::iter::once(Text::new(
            format!("{}", f.fired[k]),
            (j + 0.12, i + 0.6),
            (FONT, 13).into_font().color(&text_color),
        )))?;
    }
    Ok(())
}

/// The name of the cell whose centre is at `v` (labels fall on half-integers), else nothing.
fn label_at(names: &[String], v: f64) -> String {
    let k = v - 0.5;
    if (k - k.round()).abs() < 1e-6 && k >= 0.0 {
        names.get(k.round() as usize).cloned().unwrap_or_default()
    } else {
        String::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::coord::ranged1d::Ranged;

    /// The labels plotters would print on an axis over `values`: its own tick choice
    /// (`key_points` of the same range) through our formatter.
    fn labels(values: &[f64]) -> (Vec<f64>, Vec<String>) {
        let range = span(values.iter().copied());
        let width = range.end - range.start;
        let ticks = RangedCoordf64::from(range).key_points(10);
        let text = ticks.iter().map(|v| tick_text(*v, width)).collect();
        (ticks, text)
    }

    #[test]
    fn an_axis_of_barely_varying_data_has_distinct_ticks_that_read_back() {
        for values in [
            vec![1e-12, -1e-12, 3e-13],           // Figure 16 on a start along the line
            vec![1.529_000_000_000_1, 1.529],     // a joint that holds still
            vec![std::f64::consts::FRAC_PI_4; 3], // exactly constant
            vec![-2.0, 3.5],                      // an ordinary range
            vec![0.0, 2e-4],                      // a fifth of a millimetre
            vec![5.0, 5.0 + 1e-9],                // metres, nanometre noise
            vec![-1234.5, -1234.5],               // large magnitude
            vec![-1.8e-4, 1e-5],                  // an error axis that ends just above zero
        ] {
            let (ticks, text) = labels(&values);
            assert!(ticks.len() >= 3, "{values:?}: {ticks:?}");
            let mut sorted = text.clone();
            sorted.sort();
            sorted.dedup();
            assert_eq!(sorted.len(), text.len(), "{values:?}: {text:?}");
            let step = ticks[1] - ticks[0];
            for (t, s) in ticks.iter().zip(&text) {
                let read: f64 = s.parse().unwrap();
                assert!((read - t).abs() <= 0.5 * step, "{values:?}: {s} for {t}");
                assert!(!s.starts_with("-0") || read != 0.0, "{values:?}: {s}");
            }
            // The data lies inside the axis.
            let range = span(values.iter().copied());
            assert!(values.iter().all(|v| range.contains(v)), "{values:?}: {range:?}");
        }
    }
}
