//! The visual gridworlds (thesis §4.6.2): a gridworld in which the agent perceives, in each
//! cell, a crop of a real photograph assigned to that cell.
//!
//! Cell (row r, column c) of a w×h layout shows the `view`×`view` crop whose top-left corner is
//! `(c·(W − view)/(w − 1), r·(H − view)/(h − 1))` of a W×H photo: neighbouring cells overlap
//! partly, as neighbouring places do in the world. Dynamics and rewards are the gridworld's.

use super::{
    Action, EnvError, Environment, GridLayout, Gridworld, GridworldParams, Observation, Photo,
    Space, Step, crop,
};
use crate::param_error::ParamError;
use crate::seed::Seed;
use image::RgbImage;
use serde::{Deserialize, Serialize};

/// The small topology: 16 free cells around two blocks.
const SMALL: &str = "\
#######
#S....#
#.##..#
#..#..#
#...#G#
#######
";

/// The large topology: 47 free cells in a maze of corridors.
const LARGE: &str = "\
###########
#S........#
#.###..##.#
#...#...#.#
#...#.#.#.#
#.....#...#
#.#...###.#
#...#....G#
###########
";

/// A layout by preset name: `"small"` or `"large"` (47 free cells, as in the thesis).
pub fn layout_preset(name: &str) -> Option<&'static str> {
    match name {
        "small" => Some(SMALL),
        "large" => Some(LARGE),
        _ => None,
    }
}

/// `[task.visual-gridworld]` in a job file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisualGridworldParams {
    /// `"small"` or `"large"`; ignored when `layout` is given.
    pub preset: String,
    /// A layout text of one's own (`#` wall, `.` free, `S` start, `G` goal).
    pub layout: String,
    /// The photograph the cells' views are cut from: a bundled name or a PNG/JPEG path.
    pub photo: Photo,
    /// Side of each cell's view, in pixels.
    pub view: u32,
    /// Reward for entering a goal.
    pub goal_reward: f64,
    /// Reward of every other move.
    pub step_reward: f64,
    /// Probability that a move is replaced by a uniformly drawn one.
    pub slip: f64,
    /// Start episodes in any non-goal cell instead of the `S` cells ("exploring starts").
    pub start_anywhere: bool,
}

impl Default for VisualGridworldParams {
    fn default() -> Self {
        VisualGridworldParams {
            preset: "small".into(),
            layout: String::new(),
            photo: Photo::Bundled("coffee".into()),
            view: 48,
            goal_reward: 1.0,
            step_reward: 0.0,
            slip: 0.0,
            start_anywhere: false,
        }
    }
}

impl VisualGridworldParams {
    fn layout_text(&self) -> Result<&str, ParamError> {
        if !self.layout.trim().is_empty() {
            return Ok(&self.layout);
        }
        layout_preset(&self.preset)
            .ok_or_else(|| ParamError::new("preset", "\"small\" or \"large\""))
    }

    fn grid(&self) -> Result<GridworldParams, ParamError> {
        Ok(GridworldParams {
            layout: self.layout_text()?.to_owned(),
            layout_file: None,
            goal_reward: self.goal_reward,
            step_reward: self.step_reward,
            slip: self.slip,
            start_anywhere: self.start_anywhere,
        })
    }

    /// Cells an agent can stand in (every character of the layout but walls): each has one
    /// view, so a database of any size holds at most this many distinct percepts.
    pub fn open_cells(&self) -> Option<u64> {
        let text = self.layout_text().ok()?;
        Some(
            text.chars()
                .filter(|c| matches!(c, '.' | 'S' | 'G'))
                .count() as u64,
        )
    }

    /// Checks ranges, the layout and the photo's size; the error names the offending field.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.grid()?.validate()?;
        crate::limits::check_view_side("view", self.view, 8)?;
        let photo = self
            .photo
            .load()
            .map_err(|e| ParamError::new("photo", format!("a readable image, but {e}")))?;
        if photo.width() < self.view || photo.height() < self.view {
            return Err(ParamError::new(
                "view",
                format!(
                    "a view no larger than the photo, but {} is {}×{} and the view {}×{}",
                    self.photo.label(),
                    photo.width(),
                    photo.height(),
                    self.view,
                    self.view
                ),
            ));
        }
        Ok(())
    }

    /// Builds the environment.
    pub fn build(&self) -> Result<VisualGridworld, EnvError> {
        let params = self.grid()?;
        let grid = params
            .build()
            .map_err(|e| EnvError::Config(e.to_string()))?;
        let photo = self.photo.load()?;
        if photo.width() < self.view || photo.height() < self.view {
            return Err(EnvError::Config(format!(
                "photo {} ({}×{}) is smaller than the {}-pixel view",
                self.photo.label(),
                photo.width(),
                photo.height(),
                self.view
            )));
        }
        let views = cell_views(grid.layout(), &photo, self.view);
        Ok(VisualGridworld {
            grid,
            views,
            view: self.view,
        })
    }
}

/// The view of every state of `layout`.
fn cell_views(layout: &GridLayout, photo: &RgbImage, view: u32) -> Vec<RgbImage> {
    let span = |cells: usize, pixels: u32| {
        f64::from(pixels.saturating_sub(view)) / (cells.saturating_sub(1).max(1)) as f64
    };
    let (sx, sy) = (
        span(layout.width(), photo.width()),
        span(layout.height(), photo.height()),
    );
    (0..layout.n_states())
        .map(|s| {
            let (row, column) = layout.position(s);
            let x = (column as f64 * sx).round() as i64;
            let y = (row as f64 * sy).round() as i64;
            crop(photo, x, y, view, view)
        })
        .collect()
}

/// The visual gridworld environment.
pub struct VisualGridworld {
    grid: Gridworld,
    views: Vec<RgbImage>,
    view: u32,
}

impl VisualGridworld {
    /// The layout.
    pub fn layout(&self) -> &GridLayout {
        self.grid.layout()
    }

    /// The view shown in state `s` (for maps and `vcp render`).
    pub fn view_of(&self, state: usize) -> Option<&RgbImage> {
        self.views.get(state)
    }

    /// The underlying gridworld (its exact MDP and solver).
    pub fn gridworld(&self) -> &Gridworld {
        &self.grid
    }
}

impl Environment for VisualGridworld {
    fn observation_space(&self) -> Space {
        Space::Image {
            width: self.view,
            height: self.view,
        }
    }

    fn action_space(&self) -> Space {
        Space::Discrete(4)
    }

    fn reset(&mut self, seed: Seed) -> Observation {
        self.grid.reset(seed);
        Observation::Image(self.views[self.grid.state()].clone())
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let step = self.grid.step(action)?;
        Ok(Step {
            observation: Observation::Image(self.views[self.grid.state()].clone()),
            ..step
        })
    }
}

super::gridworld::evaluable_as_its_grid!(VisualGridworld);
