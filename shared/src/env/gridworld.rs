//! A plain gridworld whose layout comes from text, with an exact shortest-path solver.
//!
//! Layout characters: `#` wall, `.` free, `S` start (one or more; episodes start at one drawn
//! uniformly), `G` goal (one or more; entering one ends the episode with the goal reward). The
//! agent perceives only the index of its cell (`Observation::Discrete`); four moves, a move into
//! a wall or off the grid leaves the agent in place.

use super::{Action, EnvError, Environment, Evaluable, Observation, Space, Step, TrueState};
use crate::param_error::ParamError;
use crate::rl::{FiniteMdp, Next, RlError};
use crate::seed::{Rng, Seed};
use rand::RngExt;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::Arc;

/// The four moves, in action-index order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Move {
    /// Action 0: one row up.
    Up,
    /// Action 1: one column right.
    Right,
    /// Action 2: one row down.
    Down,
    /// Action 3: one column left.
    Left,
}

impl Move {
    /// All moves, indexed by action.
    pub const ALL: [Move; 4] = [Move::Up, Move::Right, Move::Down, Move::Left];

    fn delta(self) -> (isize, isize) {
        match self {
            Move::Up => (-1, 0),
            Move::Right => (0, 1),
            Move::Down => (1, 0),
            Move::Left => (0, -1),
        }
    }

    /// An arrow for maps of policies.
    pub fn arrow(self) -> char {
        match self {
            Move::Up => '↑',
            Move::Right => '→',
            Move::Down => '↓',
            Move::Left => '←',
        }
    }
}

/// What is wrong with a layout text; positions are 1-based.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LayoutError {
    /// The text has no rows.
    #[error("layout is empty")]
    Empty,
    /// A character other than `# . S G`.
    #[error(
        "layout row {row}, column {column}: unexpected character {found:?} (expected '#', '.', 'S' or 'G')"
    )]
    BadCharacter {
        /// Row.
        row: usize,
        /// Column.
        column: usize,
        /// The character found.
        found: char,
    },
    /// Rows of different lengths.
    #[error(
        "layout row {row} has {found} cells but row 1 has {expected}: rows must all be the same width"
    )]
    Ragged {
        /// Row.
        row: usize,
        /// Its width.
        found: usize,
        /// The first row's width.
        expected: usize,
    },
    /// More cells than [`crate::limits::MAX_LAYOUT_CELLS`].
    #[error(
        "layout has {cells} cells (columns × rows), more than the {} the exact solver and tabular learners are built for",
        crate::limits::MAX_LAYOUT_CELLS
    )]
    TooLarge {
        /// Columns × rows.
        cells: usize,
    },
    /// No `S` or no `G`.
    #[error("layout has no {0} cell")]
    Missing(&'static str),
    /// A start from which no goal can be reached.
    #[error("no goal is reachable from the start at row {row}, column {column}")]
    Unreachable {
        /// Row.
        row: usize,
        /// Column.
        column: usize,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cell {
    Wall,
    Free,
    Start,
    Goal,
}

/// A parsed, validated layout with its shortest-path solution.
#[derive(Debug, Clone, PartialEq)]
pub struct GridLayout {
    width: usize,
    height: usize,
    cells: Vec<Cell>,
    /// Grid index of each state (non-wall cells in row-major order).
    state_cells: Vec<usize>,
    /// State index of each grid cell, `None` for walls.
    cell_states: Vec<Option<usize>>,
    starts: Vec<usize>,
    /// Shortest number of moves from each state to a goal (`None` if unreachable).
    distances: Vec<Option<u32>>,
}

impl GridLayout {
    /// Parses a layout. Leading and trailing blank lines and trailing spaces are ignored.
    pub fn parse(text: &str) -> Result<Self, LayoutError> {
        let rows: Vec<&str> = text.lines().map(str::trim_end).collect();
        let first = rows.iter().position(|r| !r.trim().is_empty());
        let last = rows.iter().rposition(|r| !r.trim().is_empty());
        let (Some(first), Some(last)) = (first, last) else {
            return Err(LayoutError::Empty);
        };
        let rows = &rows[first..=last];
        let width = rows[0].chars().count();
        let size = width.saturating_mul(rows.len());
        if size > crate::limits::MAX_LAYOUT_CELLS {
            return Err(LayoutError::TooLarge { cells: size });
        }
        let mut cells = Vec::with_capacity(size);
        for (r, row) in rows.iter().enumerate() {
            let found = row.chars().count();
            if found != width {
                return Err(LayoutError::Ragged {
                    row: r + 1,
                    found,
                    expected: width,
                });
            }
            for (c, ch) in row.chars().enumerate() {
                cells.push(match ch {
                    '#' => Cell::Wall,
                    '.' => Cell::Free,
                    'S' => Cell::Start,
                    'G' => Cell::Goal,
                    found => {
                        return Err(LayoutError::BadCharacter {
                            row: r + 1,
                            column: c + 1,
                            found,
                        });
                    }
                });
            }
        }
        let height = rows.len();
        let mut state_cells = Vec::new();
        let mut cell_states = vec![None; cells.len()];
        for (i, cell) in cells.iter().enumerate() {
            if *cell != Cell::Wall {
                cell_states[i] = Some(state_cells.len());
                state_cells.push(i);
            }
        }
        let starts: Vec<usize> = (0..cells.len())
            .filter(|&i| cells[i] == Cell::Start)
            .collect();
        if starts.is_empty() {
            return Err(LayoutError::Missing("start 'S'"));
        }
        if !cells.contains(&Cell::Goal) {
            return Err(LayoutError::Missing("goal 'G'"));
        }
        let mut layout = GridLayout {
            width,
            height,
            cells,
            state_cells,
            cell_states,
            starts,
            distances: Vec::new(),
        };
        layout.distances = layout.shortest_distances();
        for &start in &layout.starts {
            if layout.distance(layout.state_of(start)).is_none() {
                return Err(LayoutError::Unreachable {
                    row: start / width + 1,
                    column: start % width + 1,
                });
            }
        }
        Ok(layout)
    }

    /// Breadth-first search from every goal; moves are reversible, so distances to a goal are
    /// distances from it.
    fn shortest_distances(&self) -> Vec<Option<u32>> {
        let mut distances = vec![None; self.state_cells.len()];
        let mut queue = VecDeque::new();
        for (s, &cell) in self.state_cells.iter().enumerate() {
            if self.cells[cell] == Cell::Goal {
                distances[s] = Some(0);
                queue.push_back(s);
            }
        }
        while let Some(s) = queue.pop_front() {
            let d = distances[s].unwrap_or(0);
            for m in Move::ALL {
                let t = self.moved(s, m);
                if distances[t].is_none() {
                    distances[t] = Some(d + 1);
                    queue.push_back(t);
                }
            }
        }
        distances
    }

    fn state_of(&self, cell: usize) -> usize {
        self.cell_states[cell].unwrap_or(0)
    }

    /// Grid width in cells.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Grid height in cells.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Number of states (non-wall cells).
    pub fn n_states(&self) -> usize {
        self.state_cells.len()
    }

    /// (row, column), 0-based, of a state.
    pub fn position(&self, state: usize) -> (usize, usize) {
        let cell = self.state_cells[state];
        (cell / self.width, cell % self.width)
    }

    /// The state at (row, column), if that cell is not a wall.
    pub fn state_at(&self, row: usize, column: usize) -> Option<usize> {
        if row >= self.height || column >= self.width {
            return None;
        }
        self.cell_states[row * self.width + column]
    }

    /// The start states.
    pub fn starts(&self) -> Vec<usize> {
        self.starts.iter().map(|&c| self.state_of(c)).collect()
    }

    /// Whether a state is a goal.
    pub fn is_goal(&self, state: usize) -> bool {
        self.cells[self.state_cells[state]] == Cell::Goal
    }

    /// The state reached by `m` from `state` (the same state if blocked).
    pub fn moved(&self, state: usize, m: Move) -> usize {
        let (row, column) = self.position(state);
        let (dr, dc) = m.delta();
        let (Some(r), Some(c)) = (row.checked_add_signed(dr), column.checked_add_signed(dc)) else {
            return state;
        };
        self.state_at(r, c).unwrap_or(state)
    }

    /// The shortest number of moves from `state` to a goal.
    pub fn distance(&self, state: usize) -> Option<u32> {
        self.distances.get(state).copied().flatten()
    }

    /// The actions that start a shortest path from `state` (empty at goals and dead ends).
    pub fn optimal_actions(&self, state: usize) -> Vec<usize> {
        let Some(d) = self.distance(state) else {
            return Vec::new();
        };
        if d == 0 {
            return Vec::new();
        }
        (0..4)
            .filter(|&a| self.distance(self.moved(state, Move::ALL[a])) == Some(d - 1))
            .collect()
    }

    /// Mean shortest distance over the start states (the optimum of mean steps per episode).
    pub fn mean_optimal_steps(&self) -> f64 {
        let starts = self.starts();
        let total: f64 = starts
            .iter()
            .map(|&s| f64::from(self.distance(s).unwrap_or(0)))
            .sum();
        total / starts.len() as f64
    }

    /// The layout with each free cell replaced by the arrow of `policy` (`?` where undefined).
    pub fn render_policy(&self, policy: &[Option<usize>]) -> String {
        let mut out = String::new();
        for row in 0..self.height {
            for column in 0..self.width {
                let cell = row * self.width + column;
                let ch = match (self.cells[cell], self.cell_states[cell]) {
                    (Cell::Wall, _) | (_, None) => '#',
                    (Cell::Goal, _) => 'G',
                    (_, Some(s)) => match policy.get(s).copied().flatten() {
                        Some(a) if a < 4 => Move::ALL[a].arrow(),
                        _ => '?',
                    },
                };
                out.push(ch);
            }
            out.push('\n');
        }
        out
    }
}

/// A gridworld as a job file describes it: `[task.gridworld]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridworldParams {
    /// The layout text (`#` wall, `.` free, `S` start, `G` goal); or give `layout_file`.
    pub layout: String,
    /// A file holding the layout, relative to the job file; read when the job is loaded.
    pub layout_file: Option<std::path::PathBuf>,
    /// Reward for entering a goal cell (ends the episode).
    pub goal_reward: f64,
    /// Reward of every other move.
    pub step_reward: f64,
    /// Probability that a move is replaced by one of the four moves drawn uniformly.
    pub slip: f64,
    /// Start episodes in any non-goal cell instead of the `S` cells ("exploring starts").
    pub start_anywhere: bool,
}

impl Default for GridworldParams {
    fn default() -> Self {
        GridworldParams {
            layout: String::new(),
            layout_file: None,
            goal_reward: 1.0,
            step_reward: 0.0,
            slip: 0.0,
            start_anywhere: false,
        }
    }
}

impl GridworldParams {
    /// Reads `layout_file` into `layout`, so the task carries its content.
    pub fn resolve_files<'a>(
        &mut self,
        files: impl Into<crate::files::JobFiles<'a>>,
    ) -> Result<(), ParamError> {
        let Some(file) = self.layout_file.take() else {
            return Ok(());
        };
        if !self.layout.is_empty() {
            return Err(ParamError::new(
                "layout_file",
                "either `layout` or `layout_file`, not both",
            ));
        }
        self.layout = files
            .into()
            .read_to_string(&file, crate::limits::MAX_LAYOUT_FILE_BYTES)
            .map_err(|e| ParamError::new("layout_file", e.to_string()))?;
        Ok(())
    }

    /// Parses the layout and builds the environment.
    pub fn build(&self) -> Result<Gridworld, LayoutError> {
        let layout = GridLayout::parse(&self.layout)?;
        Ok(Gridworld::new(Arc::new(layout), self.clone()))
    }

    /// Checks ranges and the layout; the error names the offending field.
    pub fn validate(&self) -> Result<(), ParamError> {
        if self.layout.trim().is_empty() && self.layout_file.is_none() {
            return Err(ParamError::new(
                "layout",
                "a layout text (or a `layout_file`)",
            ));
        }
        if self.layout_file.is_none() {
            GridLayout::parse(&self.layout)
                .map_err(|e| ParamError::new("layout", format!("a valid layout, but {e}")))?;
        }
        if !self.goal_reward.is_finite() {
            return Err(ParamError::new("goal_reward", "a finite number"));
        }
        if !self.step_reward.is_finite() {
            return Err(ParamError::new("step_reward", "a finite number"));
        }
        if !(0.0..=1.0).contains(&self.slip) {
            return Err(ParamError::new("slip", "a probability in [0, 1]"));
        }
        Ok(())
    }
}

/// The gridworld environment.
pub struct Gridworld {
    layout: Arc<GridLayout>,
    params: GridworldParams,
    rng: Rng,
    state: usize,
    running: bool,
    reached_goal: bool,
}

impl Gridworld {
    /// A gridworld over `layout`; call [`Environment::reset`] before stepping.
    pub fn new(layout: Arc<GridLayout>, params: GridworldParams) -> Self {
        let state = layout.starts().first().copied().unwrap_or(0);
        Gridworld {
            layout,
            params,
            rng: Seed(0).rng(),
            state,
            running: false,
            reached_goal: false,
        }
    }

    /// The layout.
    pub fn layout(&self) -> &GridLayout {
        &self.layout
    }

    /// The exact finite MDP of this gridworld with discount `discount`: goal cells are states
    /// with no action; entering a goal is a terminal outcome with the goal reward.
    pub fn to_mdp(&self, discount: f64) -> Result<FiniteMdp, RlError> {
        let layout = &self.layout;
        let mut mdp = FiniteMdp::new(layout.n_states(), 4, discount)?;
        for s in 0..layout.n_states() {
            if layout.is_goal(s) {
                continue;
            }
            for a in 0..4 {
                let mut outcomes = Vec::new();
                let mut reward = 0.0;
                for (m, p) in self.move_distribution(a) {
                    let t = layout.moved(s, m);
                    if layout.is_goal(t) {
                        outcomes.push((Next::Terminal, p));
                        reward += p * self.params.goal_reward;
                    } else {
                        outcomes.push((Next::State(t), p));
                        reward += p * self.params.step_reward;
                    }
                }
                mdp.set(s, a, reward, &outcomes)?;
            }
        }
        Ok(mdp)
    }

    /// The probability of each actual move when action `a` is chosen.
    fn move_distribution(&self, a: usize) -> Vec<(Move, f64)> {
        let slip = self.params.slip;
        Move::ALL
            .iter()
            .enumerate()
            .map(|(i, &m)| {
                let intended = if i == a { 1.0 - slip } else { 0.0 };
                (m, intended + slip / 4.0)
            })
            .filter(|&(_, p)| p > 0.0)
            .collect()
    }
}

impl Environment for Gridworld {
    fn observation_space(&self) -> Space {
        Space::Discrete(self.layout.n_states())
    }

    fn action_space(&self) -> Space {
        Space::Discrete(4)
    }

    fn reset(&mut self, seed: Seed) -> Observation {
        self.rng = seed.rng();
        self.state = if self.params.start_anywhere {
            let free: Vec<usize> = (0..self.layout.n_states())
                .filter(|&s| !self.layout.is_goal(s))
                .collect();
            free[self.rng.random_range(0..free.len())]
        } else {
            let starts = self.layout.starts();
            starts[self.rng.random_range(0..starts.len())]
        };
        self.running = true;
        self.reached_goal = false;
        Observation::Discrete(self.state)
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let a = self.action_space().discrete_index(action)?;
        if !self.running {
            return Err(EnvError::NotRunning);
        }
        let mut m = Move::ALL[a];
        if self.params.slip > 0.0 && self.rng.random_bool(self.params.slip) {
            m = Move::ALL[self.rng.random_range(0..4)];
        }
        self.state = self.layout.moved(self.state, m);
        let terminated = self.layout.is_goal(self.state);
        if terminated {
            self.running = false;
            self.reached_goal = true;
        }
        Ok(Step::towards_goal(
            Observation::Discrete(self.state),
            terminated,
            self.params.goal_reward,
            self.params.step_reward,
        ))
    }
}

impl Gridworld {
    /// The current state index (evaluation and wrappers only).
    pub fn state(&self) -> usize {
        self.state
    }
}

impl Evaluable for Gridworld {
    fn true_state(&self) -> TrueState {
        let (row, column) = self.layout.position(self.state);
        TrueState::Cell { row, column }
    }

    fn optimal_steps_to_go(&self) -> Option<f64> {
        self.layout.distance(self.state).map(f64::from)
    }

    fn succeeded(&self) -> bool {
        self.reached_goal
    }
}

/// [`Evaluable`] for a task that is a [`Gridworld`] (its field `grid`) seen another way: its
/// true state, distance to go and success are the grid's.
macro_rules! evaluable_as_its_grid {
    ($task:ty) => {
        impl super::Evaluable for $task {
            fn true_state(&self) -> super::TrueState {
                self.grid.true_state()
            }
            fn optimal_steps_to_go(&self) -> Option<f64> {
                self.grid.optimal_steps_to_go()
            }
            fn succeeded(&self) -> bool {
                self.grid.succeeded()
            }
        }
    };
}
pub(super) use evaluable_as_its_grid;
