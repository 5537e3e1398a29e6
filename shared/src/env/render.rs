//! Pictures of tasks, policies and learning: PNG maps like the thesis's Figs 4.11–4.12 and
//! learning curves.
//!
//! Maps are drawn over a background (a grid's cells, or the task's photograph): the policy as
//! arrows, the value function as a heat map (viridis, dark = low). Learning curves are line
//! plots with labelled axes (text in the bundled DejaVu Sans).

use super::{GridLayout, Move};
use image::{Rgb, RgbImage};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::colors::colormaps::{ColorMap, ViridisRGB};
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

/// Colours each free cell of `layout` by its value.
pub fn grid_value_map(layout: &GridLayout, values: &[f64], cell: u32) -> RgbImage {
    let mut img = grid_background(layout, cell, None);
    let finite = values.iter().copied().filter(|v| v.is_finite());
    let (min, max) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    for (s, &v) in values.iter().enumerate().take(layout.n_states()) {
        let (row, column) = layout.position(s);
        let colour = heat_colour(v, min, max);
        for dy in 1..cell {
            for dx in 1..cell {
                img.put_pixel(column as u32 * cell + dx, row as u32 * cell + dy, colour);
            }
        }
    }
    img
}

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
    draw_arrows(background, &arrows, Rgb([200, 20, 20]))
}

/// A heat map of `values` (row-major `n_rows × n_cols` samples over the picture) blended with
/// `background` at `opacity`.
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
        let heat = heat_colour(values[r * n_cols + c], min, max);
        for k in 0..3 {
            let blended = (1.0 - opacity) * f64::from(pixel[k]) + opacity * f64::from(heat[k]);
            pixel[k] = blended.round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// One named series of a learning curve.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// (x, y) points.
    pub points: Vec<(f64, f64)>,
}

/// A learning curve: one line per series, labelled axes, a legend.
pub fn learning_curve(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<RgbImage, RenderError> {
    register_font();
    let (w, h) = (800u32, 480u32);
    let mut buffer = vec![255u8; (w * h * 3) as usize];
    {
        let root: DrawingArea<_, Shift> =
            BitMapBackend::with_buffer(&mut buffer, (w, h)).into_drawing_area();
        let points = series.iter().flat_map(|s| s.points.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(x, y) in points.filter(|(x, y)| x.is_finite() && y.is_finite()) {
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
        // An empty or one-point series still gets a drawable range.
        if x0.partial_cmp(&x1) != Some(std::cmp::Ordering::Less) {
            (x0, x1) = (0.0, 1.0);
        }
        if y0.partial_cmp(&y1) != Some(std::cmp::Ordering::Less) {
            (y0, y1) = (y0.min(0.0) - 1.0, y1.max(0.0) + 1.0);
        }
        let margin = (y1 - y0) * 0.05;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT, 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, (y0 - margin)..(y1 + margin))
            .map_err(draw_error("the learning curve"))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .label_style((FONT, 14))
            .draw()
            .map_err(draw_error("the learning curve's axes"))?;
        let palette = [
            RGBColor(31, 119, 180),
            RGBColor(214, 39, 40),
            RGBColor(44, 160, 44),
            RGBColor(148, 103, 189),
        ];
        for (i, s) in series.iter().enumerate() {
            let colour = palette[i % palette.len()];
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().copied(),
                    colour.stroke_width(2),
                ))
                .map_err(draw_error("a learning curve series"))?
                .label(s.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .label_font((FONT, 14))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(draw_error("the legend"))?;
        root.present().map_err(draw_error("the learning curve"))?;
    }
    RgbImage::from_raw(w, h, buffer).ok_or(RenderError::Draw {
        what: "the learning curve",
        message: "buffer size mismatch".into(),
    })
}
