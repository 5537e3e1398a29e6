//! Pictures of tasks, policies and learning: PNG maps like the thesis's Figs 4.11–4.12 and
//! learning curves.
//!
//! Maps are drawn over a background (a grid's cells, or the task's photograph): the policy as
//! arrows, the value function as a heat map (viridis, dark = low) with a colour bar naming its
//! unit, start and goal marked. Learning curves are charts with labelled axes, a second axis
//! for a second unit, and whole-number ticks on counts (text in the bundled DejaVu Sans).

use super::{GridLayout, Move};
use image::{Rgb, RgbImage};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontTransform;
use plotters::style::colors::colormaps::{ColorMap, ViridisRGB};
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::sync::Once;

/// Why a picture could not be made or written.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// Drawing failed.
    #[error("cannot draw {what}: {message}")]
    Draw {
        /// The picture.
        what: &'static str,
        /// The backend's message.
        message: String,
    },
    /// Writing failed.
    #[error("cannot write {path}: {message}")]
    Write {
        /// The file.
        path: String,
        /// Why.
        message: String,
    },
}

const FONT: &str = "vcp-sans";

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");
        // The bundled font is valid; should registration ever fail, text is simply not drawn.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, bytes);
    });
}

fn draw_error<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> RenderError {
    move |e| RenderError::Draw {
        what,
        message: format!("{e:?}"),
    }
}

/// Writes `image` as a PNG file.
pub fn save_png(image: &RgbImage, path: &std::path::Path) -> Result<(), RenderError> {
    image.save(path).map_err(|e| RenderError::Write {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// The colour of `value` on a viridis scale over [min, max].
pub fn heat_colour(value: f64, min: f64, max: f64) -> Rgb<u8> {
    let (lo, hi) = if max > min {
        (min, max)
    } else {
        (min, min + 1.0)
    };
    let c: RGBColor = ViridisRGB.get_color_normalized(value.clamp(lo, hi), lo, hi);
    Rgb([c.0, c.1, c.2])
}

/// A picture of a grid layout with `cell` pixels per cell: walls dark, free cells light, goals
/// green; `views`, when given, fills each free cell with the image the agent sees there.
pub fn grid_background(
    layout: &GridLayout,
    cell: u32,
    views: Option<&dyn Fn(usize) -> Option<RgbImage>>,
) -> RgbImage {
    let (w, h) = (layout.width() as u32 * cell, layout.height() as u32 * cell);
    let mut img = RgbImage::from_pixel(w, h, Rgb([60, 60, 60]));
    for s in 0..layout.n_states() {
        let (row, column) = layout.position(s);
        let (x0, y0) = (column as u32 * cell, row as u32 * cell);
        let view = views.and_then(|f| f(s)).map(|v| {
            image::imageops::resize(&v, cell, cell, image::imageops::FilterType::Triangle)
        });
        for dy in 0..cell {
            for dx in 0..cell {
                let border = dx == 0 || dy == 0;
                let colour = match (&view, border) {
                    (_, true) => Rgb([150, 150, 150]),
                    (Some(v), false) => *v.get_pixel(dx, dy),
                    (None, false) if layout.is_goal(s) => Rgb([120, 200, 120]),
                    (None, false) => Rgb([235, 235, 235]),
                };
                img.put_pixel(x0 + dx, y0 + dy, colour);
            }
        }
    }
    img
}

/// A heat map of `values` over the free cells of `layout`, the start and goal cells marked and
/// a colour bar saying what a colour means (`unit`). Goal cells are terminal: they keep the
/// goal's colour and stay off the scale (a goal's value of 0 is no verdict on the cell); cells
/// with a NaN value stay blank.
pub fn grid_value_map(
    layout: &GridLayout,
    values: &[f64],
    cell: u32,
    unit: &str,
) -> Result<RgbImage, RenderError> {
    let mut img = grid_background(layout, cell, None);
    let on_scale: Vec<f64> = (0..layout.n_states())
        .map(|s| match values.get(s) {
            Some(&v) if !layout.is_goal(s) => v,
            _ => f64::NAN,
        })
        .collect();
    let (min, max) = finite_range(&on_scale);
    for (s, &v) in on_scale.iter().enumerate() {
        if !v.is_finite() {
            continue;
        }
        let (row, column) = layout.position(s);
        let colour = heat_colour(v, min, max);
        for dy in 1..cell {
            for dx in 1..cell {
                img.put_pixel(column as u32 * cell + dx, row as u32 * cell + dy, colour);
            }
        }
    }
    let marked = mark_grid_ends(&img, layout, cell)?;
    let with_bar = with_colour_bar(&marked, (min, max), unit)?;
    with_caption(&with_bar, &[VALUE_ENDS_CAPTION.into()])
}

/// What the S and G marks of a map mean.
pub const ENDS_CAPTION: &str = "S start, G goal";

/// What the S and G marks of a value map mean.
pub const VALUE_ENDS_CAPTION: &str = "S start, G goal (terminal: it has no value; off the scale)";

/// An arrow from (x, y) in direction `angle` (radians, 0 east, π/2 south) of `length` pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arrow {
    /// Tail x in pixels.
    pub x: f64,
    /// Tail y in pixels.
    pub y: f64,
    /// Direction.
    pub angle: f64,
    /// Length in pixels.
    pub length: f64,
}

/// Draws `arrows` over `background`.
pub fn draw_arrows(
    background: &RgbImage,
    arrows: &[Arrow],
    colour: Rgb<u8>,
) -> Result<RgbImage, RenderError> {
    let (w, h) = background.dimensions();
    let mut buffer = background.as_raw().clone();
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (w, h)).into_drawing_area();
        let style = RGBColor(colour[0], colour[1], colour[2]);
        for a in arrows {
            let (dx, dy) = (a.angle.cos() * a.length, a.angle.sin() * a.length);
            let tip = (a.x + dx, a.y + dy);
            let px = |x: f64, y: f64| (x.round() as i32, y.round() as i32);
            root.draw(&PathElement::new(
                vec![px(a.x, a.y), px(tip.0, tip.1)],
                style.stroke_width(2),
            ))
            .map_err(draw_error("an arrow"))?;
            let head = a.length * 0.35;
            let left = (
                tip.0 - head * (a.angle - 0.5).cos(),
                tip.1 - head * (a.angle - 0.5).sin(),
            );
            let right = (
                tip.0 - head * (a.angle + 0.5).cos(),
                tip.1 - head * (a.angle + 0.5).sin(),
            );
            root.draw(&Polygon::new(
                vec![px(tip.0, tip.1), px(left.0, left.1), px(right.0, right.1)],
                style.filled(),
            ))
            .map_err(draw_error("an arrowhead"))?;
        }
        root.present().map_err(draw_error("arrows"))?;
    }
    RgbImage::from_raw(w, h, buffer).ok_or(RenderError::Draw {
        what: "arrows",
        message: "buffer size mismatch".into(),
    })
}

/// The angle of a grid move.
pub fn move_angle(m: Move) -> f64 {
    use std::f64::consts::{FRAC_PI_2, PI};
    match m {
        Move::Up => -FRAC_PI_2,
        Move::Right => 0.0,
        Move::Down => FRAC_PI_2,
        Move::Left => PI,
    }
}

/// The policy of a grid task as arrows over `background` (from [`grid_background`] with the
/// same `cell`).
pub fn grid_policy_map(
    layout: &GridLayout,
    policy: &[Option<usize>],
    background: &RgbImage,
    cell: u32,
) -> Result<RgbImage, RenderError> {
    let arrows: Vec<Arrow> = (0..layout.n_states())
        .filter(|&s| !layout.is_goal(s))
        .filter_map(|s| {
            let a = policy.get(s).copied().flatten().filter(|&a| a < 4)?;
            let (row, column) = layout.position(s);
            let c = f64::from(cell);
            let angle = move_angle(Move::ALL[a]);
            let length = c * 0.6;
            Some(Arrow {
                x: column as f64 * c + c / 2.0 - angle.cos() * length / 2.0,
                y: row as f64 * c + c / 2.0 - angle.sin() * length / 2.0,
                angle,
                length,
            })
        })
        .collect();
    mark_grid_ends(
        &draw_arrows(background, &arrows, Rgb([200, 20, 20]))?,
        layout,
        cell,
    )
}

/// A heat map of `values` (row-major `n_rows × n_cols` samples over the picture) blended with
/// `background` at `opacity`, on the scale of [`finite_range`]; NaN samples leave the picture
/// as it is.
pub fn heat_overlay(
    background: &RgbImage,
    values: &[f64],
    n_rows: usize,
    n_cols: usize,
    opacity: f64,
) -> RgbImage {
    let (w, h) = background.dimensions();
    let finite = values.iter().copied().filter(|v| v.is_finite());
    let (min, max) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    let mut out = background.clone();
    if n_rows == 0 || n_cols == 0 || values.len() < n_rows * n_cols {
        return out;
    }
    for (x, y, pixel) in out.enumerate_pixels_mut() {
        let r = ((y as usize * n_rows) / h as usize).min(n_rows - 1);
        let c = ((x as usize * n_cols) / w as usize).min(n_cols - 1);
        let value = values[r * n_cols + c];
        if !value.is_finite() {
            continue;
        }
        let heat = heat_colour(value, min, max);
        for k in 0..3 {
            let blended = (1.0 - opacity) * f64::from(pixel[k]) + opacity * f64::from(heat[k]);
            pixel[k] = blended.round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// One named series of a chart.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// (x, y) points.
    pub points: Vec<(f64, f64)>,
    /// Drawn dashed: a reference (an optimum) rather than a measurement.
    pub dashed: bool,
}

impl Series {
    /// A solid line.
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series {
            label: label.into(),
            points,
            dashed: false,
        }
    }

    /// A dashed line.
    pub fn dashed(label: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series {
            dashed: true,
            ..Series::line(label, points)
        }
    }
}

/// An axis of a chart.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// What is plotted along it, with its unit.
    pub label: String,
    /// Counts: ticks only at whole numbers, printed without decimals.
    pub integer: bool,
    /// A range the axis always covers (e.g. 0–100 for a percentage), widened by the data.
    pub covers: Option<(f64, f64)>,
}

impl Axis {
    /// An axis of real values.
    pub fn real(label: impl Into<String>) -> Axis {
        Axis {
            label: label.into(),
            integer: false,
            covers: None,
        }
    }

    /// An axis of counts.
    pub fn count(label: impl Into<String>) -> Axis {
        Axis {
            integer: true,
            ..Axis::real(label)
        }
    }

    /// An axis of real values that always shows 0.
    pub fn from_zero(label: impl Into<String>) -> Axis {
        Axis {
            covers: Some((0.0, 0.0)),
            ..Axis::real(label)
        }
    }

    /// An axis of percentages, always showing 0–100.
    pub fn percent(label: impl Into<String>) -> Axis {
        Axis {
            covers: Some((0.0, 100.0)),
            ..Axis::real(label)
        }
    }
}

/// One panel of a learning-curve picture: series against the left axis and, optionally,
/// series of another unit against a right axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Chart {
    /// Title above the panel.
    pub title: String,
    /// The horizontal axis.
    pub x: Axis,
    /// The left axis.
    pub left: Axis,
    /// Series read on the left axis.
    pub left_series: Vec<Series>,
    /// The right axis and the series read on it.
    pub right: Option<(Axis, Vec<Series>)>,
}

/// The range of `points` on each axis, widened to what `x` and `y` must cover; one-point or
/// empty data still gets a drawable range.
fn data_range(points: &[(f64, f64)], x: &Axis, y: &Axis) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(px, py) in points
        .iter()
        .filter(|(a, b)| a.is_finite() && b.is_finite())
    {
        (x0, x1, y0, y1) = (x0.min(px), x1.max(px), y0.min(py), y1.max(py));
    }
    if let Some((lo, hi)) = x.covers {
        (x0, x1) = (x0.min(lo), x1.max(hi));
    }
    if let Some((lo, hi)) = y.covers {
        (y0, y1) = (y0.min(lo), y1.max(hi));
    }
    if x0.partial_cmp(&x1) != Some(std::cmp::Ordering::Less) {
        (x0, x1) = if x0.is_finite() {
            (x0 - 1.0, x0 + 1.0)
        } else {
            (0.0, 1.0)
        };
    }
    if y0.partial_cmp(&y1) != Some(std::cmp::Ordering::Less) {
        (y0, y1) = if y0.is_finite() {
            (y0.min(0.0) - 1.0, y1.max(0.0) + 1.0)
        } else {
            (0.0, 1.0)
        };
    }
    let margin = (y1 - y0) * 0.05;
    ((x0, x1), (y0 - margin, y1 + margin))
}

/// How many tick labels an axis over `range` gets: at most one per whole number on a count.
fn tick_count(axis: &Axis, (lo, hi): (f64, f64)) -> usize {
    if axis.integer {
        ((hi.floor() - lo.ceil()) as usize + 1).clamp(2, 10)
    } else {
        10
    }
}

/// A tick label: counts without decimals, and none between whole numbers.
fn tick_label(axis: &Axis, value: f64) -> String {
    if axis.integer {
        if (value - value.round()).abs() < 1e-9 {
            format!("{}", value.round() as i64)
        } else {
            String::new()
        }
    } else {
        // -0 prints as 0.
        let value = value + 0.0;
        let magnitude = value.abs();
        if magnitude == 0.0 || (0.01..1e5).contains(&magnitude) {
            let text = format!("{value:.2}");
            text.trim_end_matches('0').trim_end_matches('.').to_owned()
        } else {
            format!("{value:.1e}")
        }
    }
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
];

/// Series with more points than this are drawn as lines alone, without a dot per point.
const MAX_DOTTED_POINTS: usize = 40;

/// Draws `chart` on `area`: the plot, and under it a legend row (a legend inside the plot
/// would hide the curves where they matter most, near 100 %).
fn draw_chart<DB: DrawingBackend>(
    panel: &DrawingArea<DB, Shift>,
    chart: &Chart,
) -> Result<(), RenderError> {
    const LEGEND_ROW: u32 = 26;
    let (area, legend_area) =
        panel.split_vertically(panel.dim_in_pixel().1.saturating_sub(LEGEND_ROW));
    let mut legend_entries: Vec<(String, ShapeStyle, bool)> = Vec::new();
    let left_points: Vec<(f64, f64)> = chart
        .left_series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .collect();
    let right_points: Vec<(f64, f64)> = chart
        .right
        .iter()
        .flat_map(|(_, series)| series.iter().flat_map(|s| s.points.iter().copied()))
        .collect();
    let all_points: Vec<(f64, f64)> = left_points.iter().chain(&right_points).copied().collect();
    let ((x0, x1), _) = data_range(&all_points, &chart.x, &chart.left);
    let (_, (y0, y1)) = data_range(&left_points, &chart.x, &chart.left);
    let right_axis = chart.right.as_ref().map(|(axis, _)| axis);
    let (_, (r0, r1)) = match right_axis {
        Some(axis) => data_range(&right_points, &chart.x, axis),
        None => ((x0, x1), (y0, y1)),
    };
    let mut context = ChartBuilder::on(&area)
        .caption(&chart.title, (FONT, 17))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .right_y_label_area_size(if right_axis.is_some() { 64 } else { 0 })
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(draw_error("a chart"))?
        .set_secondary_coord(x0..x1, r0..r1);
    let x_format = |v: &f64| tick_label(&chart.x, *v);
    let y_format = |v: &f64| tick_label(&chart.left, *v);
    context
        .configure_mesh()
        .x_desc(chart.x.label.as_str())
        .y_desc(chart.left.label.as_str())
        .x_labels(tick_count(&chart.x, (x0, x1)))
        .y_labels(tick_count(&chart.left, (y0, y1)))
        .x_label_formatter(&x_format)
        .y_label_formatter(&y_format)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(draw_error("a chart's axes"))?;
    if let Some(axis) = right_axis {
        let r_format = |v: &f64| tick_label(axis, *v);
        context
            .configure_secondary_axes()
            .y_desc(axis.label.as_str())
            .y_labels(tick_count(axis, (r0, r1)))
            .y_label_formatter(&r_format)
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .draw()
            .map_err(draw_error("a chart's right axis"))?;
    }
    let mut colours = PALETTE.iter().cycle().copied();
    for series in &chart.left_series {
        let colour = colours.next().unwrap_or(BLACK);
        let style = colour.stroke_width(2);
        let points = series.points.iter().copied();
        if series.dashed {
            context.draw_series(DashedLineSeries::new(points, 6, 4, style))
        } else {
            context.draw_series(LineSeries::new(points, style))
        }
        .map_err(draw_error("a chart's series"))?;
        if !series.dashed && series.points.len() <= MAX_DOTTED_POINTS {
            context
                .draw_series(
                    series
                        .points
                        .iter()
                        .map(|&p| Circle::new(p, 3, colour.filled())),
                )
                .map_err(draw_error("a chart's points"))?;
        }
        legend_entries.push((series.label.clone(), style, series.dashed));
    }
    for series in chart.right.iter().flat_map(|(_, series)| series) {
        let colour = colours.next().unwrap_or(BLACK);
        let style = colour.stroke_width(2);
        let points = series.points.iter().copied();
        if series.dashed {
            context.draw_secondary_series(DashedLineSeries::new(points, 6, 4, style))
        } else {
            context.draw_secondary_series(LineSeries::new(points, style))
        }
        .map_err(draw_error("a chart's series"))?;
        if !series.dashed && series.points.len() <= MAX_DOTTED_POINTS {
            context
                .draw_secondary_series(
                    series
                        .points
                        .iter()
                        .map(|&p| Circle::new(p, 3, colour.filled())),
                )
                .map_err(draw_error("a chart's points"))?;
        }
        legend_entries.push((
            format!("{} (right axis)", series.label),
            style,
            series.dashed,
        ));
    }
    draw_legend_row(&legend_area, &legend_entries)
}

/// One legend entry after another, left to right: a line sample (dashed for references) and
/// the series' label.
fn draw_legend_row<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, ShapeStyle, bool)],
) -> Result<(), RenderError> {
    let style = (FONT, 14)
        .into_font()
        .color(&BLACK)
        .pos(Pos::new(HPos::Left, VPos::Center));
    let y = (area.dim_in_pixel().1 / 2) as i32;
    let mut x = 70i32;
    for (label, line, dashed) in entries {
        let segments: Vec<(i32, i32)> = if *dashed {
            vec![(x, x + 7), (x + 12, x + 19), (x + 24, x + 30)]
        } else {
            vec![(x, x + 30)]
        };
        for (a, b) in segments {
            area.draw(&PathElement::new(vec![(a, y), (b, y)], *line))
                .map_err(draw_error("a legend"))?;
        }
        let (width, _) = area
            .estimate_text_size(label, &style)
            .map_err(draw_error("a legend"))?;
        area.draw(&Text::new(label.as_str(), (x + 36, y), style.clone()))
            .map_err(draw_error("a legend"))?;
        x += 36 + width as i32 + 28;
    }
    Ok(())
}

/// Charts stacked top to bottom, `width` × `height` pixels each.
pub fn charts(charts: &[Chart], width: u32, height: u32) -> Result<RgbImage, RenderError> {
    register_font();
    let total = height * charts.len().max(1) as u32;
    let mut buffer = vec![255u8; (width * total * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (width, total)).into_drawing_area();
        let panels = root.split_evenly((charts.len().max(1), 1));
        for (chart, panel) in charts.iter().zip(&panels) {
            draw_chart(panel, chart)?;
        }
        root.present().map_err(draw_error("charts"))?;
    }
    RgbImage::from_raw(width, total, buffer).ok_or(RenderError::Draw {
        what: "charts",
        message: "buffer size mismatch".into(),
    })
}

/// Text to write on a picture.
#[derive(Debug, Clone, PartialEq)]
pub struct Label {
    /// Centre of the text, in pixels.
    pub x: i32,
    /// Centre of the text, in pixels.
    pub y: i32,
    /// The text.
    pub text: String,
    /// Font size in pixels.
    pub size: u32,
    /// Text colour.
    pub colour: Rgb<u8>,
    /// A box behind the text, so it reads on any picture.
    pub background: Option<Rgb<u8>>,
}

/// Writes `labels` on a copy of `image`.
pub fn draw_labels(image: &RgbImage, labels: &[Label]) -> Result<RgbImage, RenderError> {
    register_font();
    let (w, h) = image.dimensions();
    let mut buffer = image.as_raw().clone();
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (w, h)).into_drawing_area();
        for label in labels {
            let colour = RGBColor(label.colour[0], label.colour[1], label.colour[2]);
            let style = (FONT, label.size)
                .into_font()
                .color(&colour)
                .pos(Pos::new(HPos::Center, VPos::Center));
            if let Some(b) = label.background {
                let (tw, th) = root
                    .estimate_text_size(&label.text, &style)
                    .map_err(draw_error("a label"))?;
                let (hw, hh) = (tw as i32 / 2 + 3, th as i32 / 2 + 2);
                root.draw(&Rectangle::new(
                    [(label.x - hw, label.y - hh), (label.x + hw, label.y + hh)],
                    RGBColor(b[0], b[1], b[2]).filled(),
                ))
                .map_err(draw_error("a label's box"))?;
            }
            root.draw(&Text::new(label.text.as_str(), (label.x, label.y), style))
                .map_err(draw_error("a label"))?;
        }
        root.present().map_err(draw_error("labels"))?;
    }
    RgbImage::from_raw(w, h, buffer).ok_or(RenderError::Draw {
        what: "labels",
        message: "buffer size mismatch".into(),
    })
}

/// The colour of start markers.
pub const START_COLOUR: Rgb<u8> = Rgb([20, 90, 230]);
/// The colour of goal markers.
pub const GOAL_COLOUR: Rgb<u8> = Rgb([10, 150, 40]);

/// A frame `thickness` pixels wide just inside the rectangle (x0, y0)–(x1, y1) (exclusive).
fn frame(image: &mut RgbImage, (x0, y0, x1, y1): (u32, u32, u32, u32), thickness: u32, c: Rgb<u8>) {
    let (w, h) = image.dimensions();
    for y in y0..y1.min(h) {
        for x in x0..x1.min(w) {
            let edge = x < x0 + thickness
                || y < y0 + thickness
                || x + thickness >= x1
                || y + thickness >= y1;
            if edge {
                image.put_pixel(x, y, c);
            }
        }
    }
}

/// Marks the start cells (a blue frame and "S") and the goal cells (a green frame and "G") of a
/// grid picture with `cell` pixels per cell.
pub fn mark_grid_ends(
    image: &RgbImage,
    layout: &GridLayout,
    cell: u32,
) -> Result<RgbImage, RenderError> {
    let mut marked = image.clone();
    let mut labels = Vec::new();
    let starts = layout.starts();
    for s in 0..layout.n_states() {
        let (mark, colour) = if layout.is_goal(s) {
            ("G", GOAL_COLOUR)
        } else if starts.contains(&s) {
            ("S", START_COLOUR)
        } else {
            continue;
        };
        let (row, column) = layout.position(s);
        let (x0, y0) = (column as u32 * cell, row as u32 * cell);
        frame(
            &mut marked,
            (x0 + 1, y0 + 1, x0 + cell, y0 + cell),
            3,
            colour,
        );
        labels.push(Label {
            x: (x0 + 12) as i32,
            y: (y0 + 12) as i32,
            text: mark.into(),
            size: 14,
            colour: Rgb([255, 255, 255]),
            background: Some(colour),
        });
    }
    draw_labels(&marked, &labels)
}

/// Marks the goal region (a green frame and "G") and, when fixed, the start (a blue "S") of a
/// navigation picture; coordinates are fractions of the picture's sides.
pub fn mark_region_ends(
    image: &RgbImage,
    goal: &super::Region,
    start: Option<[f64; 2]>,
) -> Result<RgbImage, RenderError> {
    let (w, h) = (f64::from(image.width()), f64::from(image.height()));
    let mut marked = image.clone();
    let px = |u: f64, side: f64| (u.clamp(0.0, 1.0) * side).round() as u32;
    frame(
        &mut marked,
        (
            px(goal.x0, w),
            px(goal.y0, h),
            px(goal.x1, w),
            px(goal.y1, h),
        ),
        3,
        GOAL_COLOUR,
    );
    let mut labels = vec![Label {
        x: px((goal.x0 + goal.x1) / 2.0, w) as i32,
        y: px((goal.y0 + goal.y1) / 2.0, h) as i32,
        text: "G".into(),
        size: 16,
        colour: Rgb([255, 255, 255]),
        background: Some(GOAL_COLOUR),
    }];
    if let Some([x, y]) = start {
        labels.push(Label {
            x: px(x, w) as i32,
            y: px(y, h) as i32,
            text: "S".into(),
            size: 16,
            colour: Rgb([255, 255, 255]),
            background: Some(START_COLOUR),
        });
    }
    draw_labels(&marked, &labels)
}

/// What the marks of a navigation map mean.
pub fn navigation_starts_caption(start: Option<[f64; 2]>) -> String {
    match start {
        Some(_) => "S start, G goal region".into(),
        None => "G goal region; episodes start anywhere outside it".into(),
    }
}

/// The smallest and largest finite value (NaN when there is none).
pub fn finite_range(values: &[f64]) -> (f64, f64) {
    let range = values
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if range.0.is_finite() {
        range
    } else {
        (f64::NAN, f64::NAN)
    }
}

/// `image` with a colour bar on its right: the viridis scale over [min, max], its ends and
/// middle labelled, and `unit` (what a colour means) written along it.
pub fn with_colour_bar(
    image: &RgbImage,
    (min, max): (f64, f64),
    unit: &str,
) -> Result<RgbImage, RenderError> {
    register_font();
    const BAR: u32 = 18;
    const SPACE: u32 = 110;
    let (w, h) = image.dimensions();
    let height = h.max(200);
    let (total_w, total_h) = (w + SPACE, height);
    let mut out = RgbImage::from_pixel(total_w, total_h, Rgb([255, 255, 255]));
    image::imageops::overlay(&mut out, image, 0, 0);
    let (top, bottom) = (14u32, total_h - 14);
    let bar_x = w + 10;
    let (lo, hi) = if min.is_finite() && max.is_finite() {
        (min, max)
    } else {
        (0.0, 0.0)
    };
    for y in top..bottom {
        let t = f64::from(bottom - 1 - y) / f64::from((bottom - top - 1).max(1));
        let colour = if hi > lo {
            heat_colour(lo + t * (hi - lo), lo, hi)
        } else {
            heat_colour(0.0, 0.0, 1.0)
        };
        for x in bar_x..bar_x + BAR {
            out.put_pixel(x, y, colour);
        }
    }
    let axis = Axis::real("");
    let mut buffer = out.as_raw().clone();
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (total_w, total_h)).into_drawing_area();
        let style = (FONT, 13)
            .into_font()
            .color(&BLACK)
            .pos(Pos::new(HPos::Left, VPos::Center));
        let ticks: Vec<(u32, f64)> = if hi > lo {
            vec![
                (top, hi),
                ((top + bottom) / 2, (lo + hi) / 2.0),
                (bottom - 1, lo),
            ]
        } else {
            vec![((top + bottom) / 2, lo)]
        };
        for (y, value) in ticks {
            root.draw(&PathElement::new(
                vec![
                    ((bar_x + BAR) as i32, y as i32),
                    ((bar_x + BAR + 4) as i32, y as i32),
                ],
                BLACK.stroke_width(1),
            ))
            .map_err(draw_error("a colour bar tick"))?;
            root.draw(&Text::new(
                tick_label(&axis, value),
                ((bar_x + BAR + 6) as i32, y as i32),
                style.clone(),
            ))
            .map_err(draw_error("a colour bar label"))?;
        }
        let along = (FONT, 13)
            .into_font()
            .transform(FontTransform::Rotate270)
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Center));
        root.draw(&Text::new(
            unit,
            ((total_w - 14) as i32, (total_h / 2) as i32),
            along,
        ))
        .map_err(draw_error("a colour bar's unit"))?;
        root.present().map_err(draw_error("a colour bar"))?;
    }
    RgbImage::from_raw(total_w, total_h, buffer).ok_or(RenderError::Draw {
        what: "a colour bar",
        message: "buffer size mismatch".into(),
    })
}

/// `image` with `lines` of text under it (the canvas widens to fit them).
pub fn with_caption(image: &RgbImage, lines: &[String]) -> Result<RgbImage, RenderError> {
    register_font();
    const LINE: u32 = 18;
    let style = (FONT, 14)
        .into_font()
        .color(&BLACK)
        .pos(Pos::new(HPos::Left, VPos::Top));
    let (w, h) = image.dimensions();
    // Text width is measured on a scratch area: the canvas size depends on it.
    let mut widest = 0;
    {
        let mut scratch = vec![0u8; 3];
        let probe = BitMapBackend::with_buffer(&mut scratch, (1, 1)).into_drawing_area();
        for line in lines {
            let (tw, _) = probe
                .estimate_text_size(line, &style)
                .map_err(draw_error("a caption"))?;
            widest = widest.max(tw + 24);
        }
    }
    let (total_w, total_h) = (w.max(widest), h + LINE * lines.len() as u32 + 8);
    let mut out = RgbImage::from_pixel(total_w, total_h, Rgb([255, 255, 255]));
    image::imageops::overlay(&mut out, image, 0, 0);
    let mut buffer = out.as_raw().clone();
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (total_w, total_h)).into_drawing_area();
        for (i, line) in lines.iter().enumerate() {
            let y = h + 5 + LINE * i as u32;
            root.draw(&Text::new(line.as_str(), (6, y as i32), style.clone()))
                .map_err(draw_error("a caption"))?;
        }
        root.present().map_err(draw_error("a caption"))?;
    }
    RgbImage::from_raw(total_w, total_h, buffer).ok_or(RenderError::Draw {
        what: "a caption",
        message: "buffer size mismatch".into(),
    })
}

/// Pictures side by side, each scaled to `height` pixels (aspect kept) under its title.
pub fn side_by_side(pictures: &[(&str, &RgbImage)], height: u32) -> Result<RgbImage, RenderError> {
    const TITLE: u32 = 30;
    const GAP: u32 = 16;
    let scaled: Vec<RgbImage> = pictures
        .iter()
        .map(|(_, p)| {
            let width = (u64::from(p.width()) * u64::from(height) / u64::from(p.height().max(1)))
                .max(1) as u32;
            image::imageops::resize(*p, width, height, image::imageops::FilterType::Triangle)
        })
        .collect();
    let total_w = scaled.iter().map(|p| p.width() + GAP).sum::<u32>() + GAP;
    let mut out = RgbImage::from_pixel(total_w, height + TITLE + GAP, Rgb([255, 255, 255]));
    let mut labels = Vec::new();
    let mut x = GAP;
    for ((title, _), picture) in pictures.iter().zip(&scaled) {
        image::imageops::overlay(&mut out, picture, i64::from(x), i64::from(TITLE));
        labels.push(Label {
            x: (x + picture.width() / 2) as i32,
            y: (TITLE / 2) as i32,
            text: (*title).to_owned(),
            size: 18,
            colour: Rgb([0, 0, 0]),
            background: None,
        });
        x += picture.width() + GAP;
    }
    draw_labels(&out, &labels)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_get_whole_number_ticks_without_decimals() {
        let count = Axis::count("stage");
        assert_eq!(tick_label(&count, 2.0), "2");
        assert_eq!(tick_label(&count, 200.0), "200");
        assert_eq!(
            tick_label(&count, 2.5),
            "",
            "no tick label between whole numbers"
        );
        assert!(tick_count(&count, (0.0, 3.0)) <= 4);
        let real = Axis::real("value");
        assert_eq!(tick_label(&real, 0.25), "0.25");
        assert_eq!(tick_label(&real, -0.0), "0");
    }

    #[test]
    fn a_value_map_marks_start_and_goal_keeps_the_goal_off_the_scale_and_has_a_bar() {
        let layout = GridLayout::parse("#####\n#S.G#\n#####\n").unwrap();
        const CELL: u32 = 40;
        // The goal's value (0) is the lowest: drawn on the scale, it would be the darkest cell.
        let values: Vec<f64> = (0..layout.n_states())
            .map(|s| {
                if layout.is_goal(s) {
                    0.0
                } else {
                    0.5 + s as f64
                }
            })
            .collect();
        let map = grid_value_map(&layout, &values, CELL, "max Q").unwrap();
        assert!(
            map.width() > layout.width() as u32 * CELL,
            "a colour bar on the right"
        );
        let goal = (0..layout.n_states()).find(|&s| layout.is_goal(s)).unwrap();
        let start = layout.starts()[0];
        let inside = |s: usize, dx: u32, dy: u32| {
            let (row, column) = layout.position(s);
            *map.get_pixel(column as u32 * CELL + dx, row as u32 * CELL + dy)
        };
        // Near the cell's corner (the frame), and well inside (the fill), away from the letter.
        assert_eq!(inside(goal, 2, CELL - 3), GOAL_COLOUR);
        assert_eq!(inside(start, 2, CELL - 3), START_COLOUR);
        assert_eq!(inside(goal, CELL - 8, CELL - 8), Rgb([120, 200, 120]));
    }
}
