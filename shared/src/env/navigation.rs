//! Visual navigation on a real photograph (thesis §4.6.3) and its continuous-action variant
//! (§7.5, for RLJC).
//!
//! The agent is at a point of the unit square laid over a photograph; it perceives the
//! `window`×`window` sub-image around its position. With `actions = "moves"` it moves by `step`
//! in one of four directions; with `"heading"` it moves by `step` along an angle in [0, 2π)
//! (0 is east, π/2 is south: image coordinates); with `"heading-and-length"` it also chooses a
//! length in [0, step]. Every move is perturbed by isotropic Gaussian noise of deviation `noise`
//! and clamped to the square. Entering the goal region ends the episode with the goal reward.
//!
//! The reference optimum: for moves, breadth-first search on a grid four times finer than the
//! step (a fine discretisation, ignoring noise); for headings, the straight-line distance to the
//! goal region divided by the step.

use super::{
    Action, EnvError, Environment, Evaluable, Observation, Photo, Space, Step, TrueState, crop,
};
use crate::param_error::ParamError;
use crate::seed::{Rng, Seed, standard_normal};
use image::RgbImage;
use rand::RngExt;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::f64::consts::TAU;

/// An axis-aligned rectangle of the unit square (y downwards).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Region {
    /// Left edge.
    pub x0: f64,
    /// Top edge.
    pub y0: f64,
    /// Right edge.
    pub x1: f64,
    /// Bottom edge.
    pub y1: f64,
}

impl Region {
    /// Whether (x, y) lies inside (edges included).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        (self.x0..=self.x1).contains(&x) && (self.y0..=self.y1).contains(&y)
    }

    /// Euclidean distance from (x, y) to the region (0 inside).
    pub fn distance(&self, x: f64, y: f64) -> f64 {
        let dx = (self.x0 - x).max(0.0).max(x - self.x1);
        let dy = (self.y0 - y).max(0.0).max(y - self.y1);
        dx.hypot(dy)
    }

    /// The point of the region nearest to (x, y).
    pub fn nearest(&self, x: f64, y: f64) -> (f64, f64) {
        (x.clamp(self.x0, self.x1), y.clamp(self.y0, self.y1))
    }
}

/// How the agent acts in a navigation task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NavigationActions {
    /// Four moves: 0 up, 1 right, 2 down, 3 left.
    Moves,
    /// One continuous angle in [0, 2π).
    Heading,
    /// An angle in [0, 2π) and a length in [0, step].
    HeadingAndLength,
}

/// `[task.navigation]` and `[task.continuous-navigation]` in a job file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavigationParams {
    /// The photograph laid over the square: a bundled name or a PNG/JPEG path.
    pub photo: Photo,
    /// `[width, height]`: the photograph is resampled to this size first (unset: as it is).
    /// The world is a square, so a square photograph makes a move span as many pixels down
    /// as across, and the views of neighbouring points overlap as much either way.
    pub photo_size: Option<[u32; 2]>,
    /// Side of the perceived window, in pixels.
    pub window: u32,
    /// Length of a move, as a fraction of the square's side.
    pub step: f64,
    /// Standard deviation of the Gaussian noise added to each coordinate of a move.
    pub noise: f64,
    /// The goal region.
    pub goal: Region,
    /// A fixed start `[x, y]`; unset: uniform over the square outside the goal.
    pub start: Option<[f64; 2]>,
    /// Action space; unset: `"moves"` for navigation, `"heading"` for continuous-navigation.
    pub actions: Option<NavigationActions>,
    /// Reward for entering the goal region.
    pub goal_reward: f64,
    /// Reward of every other move.
    pub step_reward: f64,
}

impl Default for NavigationParams {
    fn default() -> Self {
        NavigationParams {
            photo: Photo::Bundled("astronaut".into()),
            photo_size: None,
            window: 32,
            step: 0.05,
            noise: 0.01,
            goal: Region {
                x0: 0.85,
                y0: 0.85,
                x1: 1.0,
                y1: 1.0,
            },
            start: None,
            actions: None,
            goal_reward: 1.0,
            step_reward: 0.0,
        }
    }
}

impl NavigationParams {
    /// The photograph as the agent's world holds it: decoded, then resampled to
    /// [`NavigationParams::photo_size`] (Catmull-Rom: deterministic, the same pixels on every
    /// machine).
    pub fn image(&self) -> Result<RgbImage, EnvError> {
        let photo = self.photo.load()?;
        Ok(match self.photo_size {
            Some([w, h]) if [w, h] != [photo.width(), photo.height()] => {
                image::imageops::resize(&photo, w, h, image::imageops::FilterType::CatmullRom)
            }
            _ => photo,
        })
    }

    /// Checks ranges and the photo's size; `default_actions` is the task's action space.
    pub fn validate(&self, default_actions: NavigationActions) -> Result<(), ParamError> {
        let unit = |v: f64| (0.0..=1.0).contains(&v);
        if !(self.step > 0.0 && self.step <= 0.5) {
            return Err(ParamError::new("step", "a move length in (0, 0.5]"));
        }
        if !(self.noise >= 0.0 && self.noise <= 0.5) {
            return Err(ParamError::new("noise", "a deviation in [0, 0.5]"));
        }
        let g = self.goal;
        if !(unit(g.x0) && unit(g.x1) && unit(g.y0) && unit(g.y1) && g.x0 < g.x1 && g.y0 < g.y1) {
            return Err(ParamError::new(
                "goal",
                "x0 < x1 and y0 < y1, all in [0, 1]",
            ));
        }
        if let Some([x, y]) = self.start
            && (!(unit(x) && unit(y)) || g.contains(x, y))
        {
            return Err(ParamError::new(
                "start",
                "a point of [0, 1]² outside the goal",
            ));
        }
        let actions = self.actions.unwrap_or(default_actions);
        if (default_actions == NavigationActions::Moves) != (actions == NavigationActions::Moves) {
            return Err(ParamError::new(
                "actions",
                if default_actions == NavigationActions::Moves {
                    "\"moves\" (use the continuous-navigation task for headings)"
                } else {
                    "\"heading\" or \"heading-and-length\" (use the navigation task for moves)"
                },
            ));
        }
        if !(self.goal_reward.is_finite() && self.step_reward.is_finite()) {
            return Err(ParamError::new("goal_reward", "finite rewards"));
        }
        crate::limits::check_view_side("window", self.window, 8)?;
        if let Some([w, h]) = self.photo_size
            && !((16..=8192).contains(&w) && (16..=8192).contains(&h))
        {
            return Err(ParamError::new(
                "photo_size",
                format!("a width and height between 16 and 8192 pixels, not {w}×{h}"),
            ));
        }
        let photo = self
            .image()
            .map_err(|e| ParamError::new("photo", format!("a readable image, but {e}")))?;
        if photo.width() <= self.window || photo.height() <= self.window {
            return Err(ParamError::new(
                "window",
                format!(
                    "a window smaller than the photo, but {} is {}×{} and the window {}",
                    self.photo.label(),
                    photo.width(),
                    photo.height(),
                    self.window
                ),
            ));
        }
        Ok(())
    }

    /// Builds the environment with the given default action space.
    pub fn build(&self, default_actions: NavigationActions) -> Result<Navigation, EnvError> {
        self.validate(default_actions)?;
        let photo = self.image()?;
        let actions = self.actions.unwrap_or(default_actions);
        let fine = FineGrid::solve(self.step, &self.goal);
        Ok(Navigation {
            params: self.clone(),
            actions,
            photo,
            fine,
            rng: Seed(0).rng(),
            x: 0.0,
            y: 0.0,
            running: false,
            reached_goal: false,
        })
    }
}

/// Breadth-first distances on a grid of spacing step/4 where a move spans 4 cells.
#[derive(Debug, Clone)]
struct FineGrid {
    n: usize,
    spacing: f64,
    hop: usize,
    distances: Vec<Option<u32>>,
}

impl FineGrid {
    fn solve(step: f64, goal: &Region) -> Self {
        let hop = 4;
        let spacing = step / hop as f64;
        let n = (1.0 / spacing).ceil() as usize + 1;
        let mut distances = vec![None; n * n];
        let mut queue = VecDeque::new();
        for i in 0..n {
            for j in 0..n {
                let (x, y) = ((j as f64 * spacing).min(1.0), (i as f64 * spacing).min(1.0));
                if goal.contains(x, y) {
                    distances[i * n + j] = Some(0);
                    queue.push_back((i, j));
                }
            }
        }
        while let Some((i, j)) = queue.pop_front() {
            let d = distances[i * n + j].unwrap_or(0);
            // Reverse moves: a cell k hops away in any direction reaches (i, j) in one move
            // (moves clamp at the border, so border cells also reach from "beyond").
            let candidates = [
                (i.saturating_sub(hop), j),
                ((i + hop).min(n - 1), j),
                (i, j.saturating_sub(hop)),
                (i, (j + hop).min(n - 1)),
            ];
            for (a, b) in candidates {
                if distances[a * n + b].is_none() {
                    distances[a * n + b] = Some(d + 1);
                    queue.push_back((a, b));
                }
            }
        }
        FineGrid {
            n,
            spacing,
            hop,
            distances,
        }
    }

    fn cell(&self, x: f64, y: f64) -> (usize, usize) {
        let index = |v: f64| ((v / self.spacing).round() as usize).min(self.n - 1);
        (index(y), index(x))
    }

    fn distance(&self, x: f64, y: f64) -> Option<u32> {
        let (i, j) = self.cell(x, y);
        self.distances[i * self.n + j]
    }

    /// The distance left after each of the four moves from (x, y) (`u32::MAX`: unreachable).
    fn distances_after_moves(&self, x: f64, y: f64) -> [u32; 4] {
        let (i, j) = self.cell(x, y);
        let n = self.n;
        let targets = [
            (i.saturating_sub(self.hop), j),
            (i, (j + self.hop).min(n - 1)),
            ((i + self.hop).min(n - 1), j),
            (i, j.saturating_sub(self.hop)),
        ];
        targets.map(|(r, c)| self.distances[r * n + c].unwrap_or(u32::MAX))
    }

    fn best_move(&self, x: f64, y: f64) -> usize {
        let after = self.distances_after_moves(x, y);
        (0..4).min_by_key(|&a| after[a]).unwrap_or(0)
    }

    fn optimal_moves(&self, x: f64, y: f64) -> Vec<usize> {
        let after = self.distances_after_moves(x, y);
        let best = after.iter().min().copied().unwrap_or(u32::MAX);
        (0..4).filter(|&a| after[a] == best).collect()
    }
}

/// The navigation environment.
pub struct Navigation {
    params: NavigationParams,
    actions: NavigationActions,
    photo: RgbImage,
    fine: FineGrid,
    rng: Rng,
    x: f64,
    y: f64,
    running: bool,
    reached_goal: bool,
}

impl Navigation {
    /// The photograph.
    pub fn photo(&self) -> &RgbImage {
        &self.photo
    }

    /// The parameters.
    pub fn params(&self) -> &NavigationParams {
        &self.params
    }

    /// The window perceived at (x, y).
    pub fn view_at(&self, x: f64, y: f64) -> RgbImage {
        let w = self.params.window;
        let left = (x * f64::from(self.photo.width() - w)).round() as i64;
        let top = (y * f64::from(self.photo.height() - w)).round() as i64;
        crop(&self.photo, left, top, w, w)
    }

    /// The reference optimal action at (x, y).
    pub fn optimal_action(&self, x: f64, y: f64) -> Action {
        match self.actions {
            NavigationActions::Moves => Action::Discrete(self.fine.best_move(x, y)),
            NavigationActions::Heading | NavigationActions::HeadingAndLength => {
                let (gx, gy) = self.params.goal.nearest(x, y);
                let heading = (gy - y).atan2(gx - x).rem_euclid(TAU) as f32;
                if self.actions == NavigationActions::Heading {
                    Action::Continuous(vec![heading])
                } else {
                    let length = self.params.goal.distance(x, y).min(self.params.step) as f32;
                    Action::Continuous(vec![heading, length.max(0.0)])
                }
            }
        }
    }

    /// Every move that starts a shortest path from (x, y) (ties: moving right or down both
    /// shorten the way to a corner goal); empty for continuous actions.
    pub fn optimal_moves(&self, x: f64, y: f64) -> Vec<usize> {
        match self.actions {
            NavigationActions::Moves => self.fine.optimal_moves(x, y),
            _ => Vec::new(),
        }
    }

    /// Reference optimal steps from (x, y) to the goal.
    pub fn optimal_steps_from(&self, x: f64, y: f64) -> Option<f64> {
        match self.actions {
            NavigationActions::Moves => self.fine.distance(x, y).map(f64::from),
            _ => Some((self.params.goal.distance(x, y) / self.params.step).ceil()),
        }
    }

    fn displacement(&self, action: &Action) -> Option<(f64, f64)> {
        let step = self.params.step;
        match (self.actions, action) {
            (NavigationActions::Moves, Action::Discrete(a)) if *a < 4 => {
                Some([(0.0, -step), (step, 0.0), (0.0, step), (-step, 0.0)][*a])
            }
            (NavigationActions::Heading, Action::Continuous(v)) if v.len() == 1 => {
                let h = f64::from(v[0]);
                h.is_finite().then(|| (step * h.cos(), step * h.sin()))
            }
            (NavigationActions::HeadingAndLength, Action::Continuous(v)) if v.len() == 2 => {
                let (h, l) = (f64::from(v[0]), f64::from(v[1]));
                (h.is_finite() && (0.0..=step * (1.0 + 1e-6)).contains(&l))
                    .then(|| (l * h.cos(), l * h.sin()))
            }
            _ => None,
        }
    }
}

impl Environment for Navigation {
    fn observation_space(&self) -> Space {
        Space::Image {
            width: self.params.window,
            height: self.params.window,
        }
    }

    fn action_space(&self) -> Space {
        let step = self.params.step as f32;
        match self.actions {
            NavigationActions::Moves => Space::Discrete(4),
            NavigationActions::Heading => Space::Box {
                low: vec![0.0],
                high: vec![TAU as f32],
            },
            NavigationActions::HeadingAndLength => Space::Box {
                low: vec![0.0, 0.0],
                high: vec![TAU as f32, step],
            },
        }
    }

    fn periodic_actions(&self) -> Vec<bool> {
        match self.actions {
            NavigationActions::Moves => Vec::new(),
            NavigationActions::Heading => vec![true],
            NavigationActions::HeadingAndLength => vec![true, false],
        }
    }

    fn reset(&mut self, seed: Seed) -> Observation {
        self.rng = seed.rng();
        (self.x, self.y) = match self.params.start {
            Some([x, y]) => (x, y),
            None => {
                let mut point = (0.0, 0.0);
                // The goal covers less than the whole square (validated), so this ends fast.
                for _ in 0..10_000 {
                    point = (self.rng.random::<f64>(), self.rng.random::<f64>());
                    if !self.params.goal.contains(point.0, point.1) {
                        break;
                    }
                }
                point
            }
        };
        self.running = true;
        self.reached_goal = false;
        Observation::Image(self.view_at(self.x, self.y))
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let Some((dx, dy)) = self.displacement(action) else {
            return Err(EnvError::InvalidAction {
                action: action.clone(),
                space: self.action_space(),
            });
        };
        if !self.running {
            return Err(EnvError::NotRunning);
        }
        let sigma = self.params.noise;
        let (nx, ny) = if sigma > 0.0 {
            (
                standard_normal(&mut self.rng) * sigma,
                standard_normal(&mut self.rng) * sigma,
            )
        } else {
            (0.0, 0.0)
        };
        self.x = (self.x + dx + nx).clamp(0.0, 1.0);
        self.y = (self.y + dy + ny).clamp(0.0, 1.0);
        let terminated = self.params.goal.contains(self.x, self.y);
        if terminated {
            self.running = false;
            self.reached_goal = true;
        }
        Ok(Step::towards_goal(
            Observation::Image(self.view_at(self.x, self.y)),
            terminated,
            self.params.goal_reward,
            self.params.step_reward,
        ))
    }
}

impl Evaluable for Navigation {
    fn true_state(&self) -> TrueState {
        TrueState::Position {
            x: self.x,
            y: self.y,
        }
    }
    fn optimal_steps_to_go(&self) -> Option<f64> {
        self.optimal_steps_from(self.x, self.y)
    }
    fn succeeded(&self) -> bool {
        self.reached_goal
    }
}
