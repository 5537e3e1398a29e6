//! Global appearance (thesis §3.2): the whole view as one small real-valued vector, its colour
//! layout — the mean colour of each cell of an n×n grid laid over the view.
//!
//! Local descriptors see only where a detector fires and drop colour; a view of plain colour
//! or of smooth texture then has no feature at all, and two views that differ only in hue look
//! the same. The colour layout sees every view and every colour. V-API appends it to each of a
//! view's rows (so trees can split on appearance); RLVC tests it with thresholds `[x_i < t]`.
//!
//! Means are exact area averages: cell `i` of a side of `W` pixels covers `[i·W/n, (i+1)·W/n)`,
//! a pixel counts by the length it shares with it, and everything is summed in integers before
//! one division, so the vector is the same on every machine and for every thread count.

use crate::param_error::ParamError;
use image::RgbImage;
use serde::{Deserialize, Serialize};

/// Which colour coordinates each cell's mean is given in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ColourSpace {
    /// Opponent colours (van de Sande et al. 2010): O1 = (R − G)/√2, O2 = (R + G − 2B)/√6,
    /// O3 = (R + G + B)/√3. Decorrelated, with intensity on its own axis, so an axis-aligned
    /// threshold separates hue from brightness.
    Opponent,
    /// Red, green, blue in [0, 1].
    Rgb,
}

/// `[features.appearance]`: the global colour layout of a view.
///
/// ```toml
/// [rlvc.features.appearance]
/// enabled = true       # false: local descriptors only
/// grid = 4             # cells per side: grid × grid × 3 values
/// colour = "opponent"  # or "rgb"
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AppearanceConfig {
    /// Whether image percepts carry the colour layout.
    pub enabled: bool,
    /// Cells per side of the grid.
    pub grid: usize,
    /// The colour coordinates.
    pub colour: ColourSpace,
}

/// Largest `grid` a job may ask for (16 × 16 × 3 = 768 values, a pixel thumbnail's size).
pub const MAX_GRID: usize = 16;

/// Values per cell.
const CHANNELS: usize = 3;

impl Default for AppearanceConfig {
    fn default() -> Self {
        AppearanceConfig {
            enabled: true,
            grid: 4,
            colour: ColourSpace::Opponent,
        }
    }
}

impl AppearanceConfig {
    /// No global appearance: percepts are their local descriptors alone.
    pub fn off() -> Self {
        AppearanceConfig {
            enabled: false,
            ..AppearanceConfig::default()
        }
    }

    /// Number of values of a view's vector (0 when off).
    pub fn dim(&self) -> usize {
        if self.enabled {
            self.grid * self.grid * CHANNELS
        } else {
            0
        }
    }

    /// Checks what a job file can get wrong; the error names the field.
    pub fn validate(&self) -> Result<(), ParamError> {
        if !(1..=MAX_GRID).contains(&self.grid) {
            return Err(ParamError::new(
                "features.appearance.grid",
                format!("cells per side between 1 and {MAX_GRID}"),
            ));
        }
        Ok(())
    }

    /// What value `index` of the vector is, for explanations: its cell and colour axis.
    pub fn describe(&self, index: usize) -> String {
        let axes = match self.colour {
            ColourSpace::Opponent => ["O1 (red−green)", "O2 (yellow−blue)", "O3 (intensity)"],
            ColourSpace::Rgb => ["red", "green", "blue"],
        };
        if index >= self.dim() {
            return format!("value {index} (beyond the {} of the layout)", self.dim());
        }
        let cell = index / CHANNELS;
        format!(
            "{} of cell (row {}, column {})",
            axes[index % CHANNELS],
            cell / self.grid,
            cell % self.grid
        )
    }
}

/// For each of `n` cells along a side of `len` pixels, the pixels it overlaps and the overlap
/// in units of 1/n pixel: cell `i` is `[i·len, (i+1)·len)` and pixel `x` is `[x·n, (x+1)·n)`.
fn overlaps(len: usize, n: usize) -> Vec<Vec<(usize, u64)>> {
    (0..n)
        .map(|i| {
            let (start, end) = (i * len, (i + 1) * len);
            (start / n..end.div_ceil(n))
                .filter_map(|x| {
                    let shared = end.min((x + 1) * n).saturating_sub(start.max(x * n));
                    (shared > 0).then_some((x, shared as u64))
                })
                .collect()
        })
        .collect()
}

/// The colour layout of `image`: for cell (row r, column c) and axis k, value
/// `(r·grid + c)·3 + k`. Empty when the config is off or the image has no pixel.
pub fn colour_layout(image: &RgbImage, config: &AppearanceConfig) -> Vec<f32> {
    let (width, height) = (image.width() as usize, image.height() as usize);
    if !config.enabled || width == 0 || height == 0 || config.grid == 0 {
        return Vec::new();
    }
    let n = config.grid;
    let columns = overlaps(width, n);
    let rows = overlaps(height, n);
    // Every cell's weights add up to width·height (in units of 1/n² pixel).
    let area = (width * height) as f64 * 255.0;
    let mut out = Vec::with_capacity(config.dim());
    for row in &rows {
        for column in &columns {
            let mut sum = [0u64; CHANNELS];
            for &(y, wy) in row {
                for &(x, wx) in column {
                    let pixel = image.get_pixel(x as u32, y as u32).0;
                    for (s, &v) in sum.iter_mut().zip(&pixel) {
                        *s += wx * wy * u64::from(v);
                    }
                }
            }
            let [r, g, b] = sum.map(|s| s as f64 / area);
            let values = match config.colour {
                ColourSpace::Rgb => [r, g, b],
                ColourSpace::Opponent => [
                    (r - g) / std::f64::consts::SQRT_2,
                    (r + g - 2.0 * b) / 6f64.sqrt(),
                    (r + g + b) / 3f64.sqrt(),
                ],
            };
            out.extend(values.map(|v| v as f32));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    fn rgb(config: AppearanceConfig) -> AppearanceConfig {
        AppearanceConfig {
            colour: ColourSpace::Rgb,
            ..config
        }
    }

    #[test]
    fn a_plain_image_has_its_colour_in_every_cell() {
        let image = RgbImage::from_pixel(37, 23, Rgb([255, 51, 0]));
        let layout = colour_layout(&image, &rgb(AppearanceConfig::default()));
        assert_eq!(layout.len(), 48);
        for cell in layout.chunks_exact(3) {
            assert_eq!(cell, [1.0, 0.2, 0.0]);
        }
    }

    #[test]
    fn cells_average_exactly_the_pixels_they_cover_even_in_part() {
        // 3 pixels into 2 cells: the middle pixel is half in each.
        let mut image = RgbImage::new(3, 1);
        image.put_pixel(0, 0, Rgb([0, 0, 0]));
        image.put_pixel(1, 0, Rgb([102, 102, 102]));
        image.put_pixel(2, 0, Rgb([255, 255, 255]));
        let config = rgb(AppearanceConfig {
            grid: 2,
            ..AppearanceConfig::default()
        });
        let layout = colour_layout(&image, &config);
        // Left cell: (0 + 0.5·102) / 1.5 = 34; right: (0.5·102 + 255) / 1.5 = 204.
        let left = (34.0 / 255.0f64) as f32;
        let right = (204.0 / 255.0f64) as f32;
        // Rows: one pixel tall, both grid rows see it whole.
        assert_eq!(&layout[0..3], [left; 3]);
        assert_eq!(&layout[3..6], [right; 3]);
        assert_eq!(&layout[6..9], [left; 3]);
    }

    #[test]
    fn an_image_smaller_than_the_grid_still_fills_every_cell() {
        let image = RgbImage::from_pixel(2, 2, Rgb([10, 20, 30]));
        let layout = colour_layout(&image, &rgb(AppearanceConfig::default()));
        assert_eq!(layout.len(), 48);
        assert!(layout.chunks_exact(3).all(|c| *c == layout[0..3]));
    }

    #[test]
    fn opponent_axes_separate_hue_from_intensity() {
        let config = AppearanceConfig {
            grid: 1,
            ..AppearanceConfig::default()
        };
        let grey = colour_layout(&RgbImage::from_pixel(4, 4, Rgb([128, 128, 128])), &config);
        assert!(grey[0].abs() < 1e-6 && grey[1].abs() < 1e-6 && grey[2] > 0.8);
        // Red and green of equal sum: same intensity, opposite O1.
        let red = colour_layout(&RgbImage::from_pixel(4, 4, Rgb([200, 0, 0])), &config);
        let green = colour_layout(&RgbImage::from_pixel(4, 4, Rgb([0, 200, 0])), &config);
        assert_eq!(red[2], green[2]);
        assert!(red[0] > 0.5 && green[0] < -0.5);
    }

    #[test]
    fn off_gives_nothing_and_describe_names_cell_and_axis() {
        let image = RgbImage::from_pixel(8, 8, Rgb([1, 2, 3]));
        assert!(colour_layout(&image, &AppearanceConfig::off()).is_empty());
        assert_eq!(AppearanceConfig::off().dim(), 0);
        let config = AppearanceConfig::default();
        assert_eq!(
            config.describe(17),
            "O3 (intensity) of cell (row 1, column 1)"
        );
        assert!(config.describe(48).contains("beyond"));
        assert!(AppearanceConfig { grid: 0, ..config }.validate().is_err());
    }
}
