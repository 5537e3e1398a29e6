//! The binary gridworld (thesis §4.5): a gridworld perceived as a vector of bits.
//!
//! The percept of a cell is the binary code of its row and of its column (the informative bits)
//! followed by `distractor_bits` fair coin flips drawn afresh at every step. A feature is "bit i
//! is 1"; a good percept classifier uses only the informative bits.

use super::{
    Action, EnvError, Environment, GridLayout, Gridworld, GridworldParams, Observation, Space, Step,
};
use crate::param_error::ParamError;
use crate::seed::{Rng, Seed};
use rand::RngExt;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// `[task.binary-gridworld]` in a job file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BinaryGridworldParams {
    /// The layout text (`#` wall, `.` free, `S` start, `G` goal).
    pub layout: String,
    /// Random bits appended to each percept.
    pub distractor_bits: usize,
    /// Reward for entering a goal.
    pub goal_reward: f64,
    /// Reward of every other move.
    pub step_reward: f64,
    /// Probability that a move is replaced by a uniformly drawn one.
    pub slip: f64,
    /// Start episodes in any non-goal cell instead of the `S` cells ("exploring starts").
    pub start_anywhere: bool,
}

impl Default for BinaryGridworldParams {
    fn default() -> Self {
        BinaryGridworldParams {
            layout: "#######\n#S....#\n#.##..#\n#..#..#\n#.....#\n#..#.G#\n#######\n".into(),
            distractor_bits: 4,
            goal_reward: 1.0,
            step_reward: 0.0,
            slip: 0.0,
            start_anywhere: false,
        }
    }
}

impl BinaryGridworldParams {
    fn grid(&self) -> GridworldParams {
        GridworldParams {
            layout: self.layout.clone(),
            layout_file: None,
            goal_reward: self.goal_reward,
            step_reward: self.step_reward,
            slip: self.slip,
            start_anywhere: self.start_anywhere,
        }
    }

    /// Checks ranges and the layout; the error names the offending field.
    pub fn validate(&self) -> Result<(), ParamError> {
        crate::limits::at_most(
            self.distractor_bits,
            crate::limits::MAX_DISTRACTOR_BITS,
            "every bit is a candidate feature of every percept",
        )
        .map_err(|e| ParamError::new("distractor_bits", e))?;
        self.grid().validate()
    }

    /// Builds the environment.
    pub fn build(&self) -> Result<BinaryGridworld, EnvError> {
        let grid = self
            .grid()
            .build()
            .map_err(|e| EnvError::Config(e.to_string()))?;
        let layout = grid.layout().clone();
        let row_bits = bits_for(layout.height());
        let column_bits = bits_for(layout.width());
        Ok(BinaryGridworld {
            grid,
            layout: Arc::new(layout),
            row_bits,
            column_bits,
            distractor_bits: self.distractor_bits,
            rng: Seed(0).rng(),
        })
    }
}

fn bits_for(n: usize) -> usize {
    (usize::BITS - n.saturating_sub(1).leading_zeros()).max(1) as usize
}

/// The binary gridworld environment.
pub struct BinaryGridworld {
    grid: Gridworld,
    layout: Arc<GridLayout>,
    row_bits: usize,
    column_bits: usize,
    distractor_bits: usize,
    rng: Rng,
}

impl BinaryGridworld {
    /// The layout.
    pub fn layout(&self) -> &GridLayout {
        &self.layout
    }

    /// Number of informative bits (row code, then column code).
    pub fn informative_bits(&self) -> usize {
        self.row_bits + self.column_bits
    }

    fn percept(&mut self) -> Observation {
        let (row, column) = self.layout.position(self.grid.state());
        let mut bits = Vec::with_capacity(self.informative_bits() + self.distractor_bits);
        bits.extend((0..self.row_bits).rev().map(|i| ((row >> i) & 1) as f32));
        bits.extend(
            (0..self.column_bits)
                .rev()
                .map(|i| ((column >> i) & 1) as f32),
        );
        bits.extend(
            (0..self.distractor_bits).map(|_| f32::from(u8::from(self.rng.random_bool(0.5)))),
        );
        Observation::Vector(bits)
    }
}

impl Environment for BinaryGridworld {
    fn observation_space(&self) -> Space {
        let n = self.informative_bits() + self.distractor_bits;
        Space::Box {
            low: vec![0.0; n],
            high: vec![1.0; n],
        }
    }

    fn action_space(&self) -> Space {
        Space::Discrete(4)
    }

    fn reset(&mut self, seed: Seed) -> Observation {
        self.grid.reset(seed);
        self.rng = seed.child("distractors").rng();
        self.percept()
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let step = self.grid.step(action)?;
        Ok(Step {
            observation: self.percept(),
            ..step
        })
    }
}

super::gridworld::evaluable_as_its_grid!(BinaryGridworld);
