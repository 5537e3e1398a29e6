//! Environments, shaped like Gymnasium's API, and vcp's built-in tasks.
//!
//! `reset(seed) -> observation`; `step(action) -> Step { observation, reward, terminated,
//! truncated }`. Every environment declares its observation and action [`Space`]s. Learners see
//! only observations and rewards: a task's true state is reachable only through [`Evaluable`],
//! which learners never take as a bound.
//!
//! `terminated` means the task reached a terminal state (no bootstrap after it); `truncated`
//! means an outside limit cut the episode ([`TimeLimit`]), and the value of the last state is
//! still that of a non-terminal state. Confusing the two is the classic bug of RL code.

mod binary_gridworld;
mod campus;
mod car_on_hill;
mod evaluate;
mod gridworld;
mod navigation;
mod photo;
mod preview;
pub mod render;
mod spec;
mod views;
mod visual_gridworld;

pub use binary_gridworld::{BinaryGridworld, BinaryGridworldParams};
pub use campus::{Campus, CampusParams, PlaceSpec, ViewSet};
pub use car_on_hill::{
    CarForces, CarObservation, CarOnHill, CarOnHillParams, CarState, GridScore, ScoreError, hill,
    hill_slope,
};
pub use evaluate::{
    EpisodeOutcome, EvalEpisodes, EvaluationParams, EvaluationReport, TabularPolicy,
    evaluate_policy,
};
pub use gridworld::{GridLayout, Gridworld, GridworldParams, LayoutError, Move};
pub use navigation::{Navigation, NavigationActions, NavigationParams, Region};
pub use photo::{Photo, PhotoError, bundled_photos, crop};
pub use preview::{Sample, sample_observations, task_pictures};
pub use spec::{ParamInfo, TaskInfo, TaskSpec, catalog};
pub use views::{NAVIGATION_LATTICE, TrueView, true_views};
pub use visual_gridworld::{VisualGridworld, VisualGridworldParams, layout_preset};

use crate::seed::Seed;
use serde::{Deserialize, Serialize};

/// A set of observations or actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Space {
    /// The integers `0..n`.
    Discrete(usize),
    /// Real vectors with per-component bounds (`low[i] ≤ x[i] ≤ high[i]`).
    Box {
        /// Lower bounds.
        low: Vec<f32>,
        /// Upper bounds.
        high: Vec<f32>,
    },
    /// RGB images of a fixed size.
    Image {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
}

impl Space {
    /// The index a discrete `action` names in this space, or why it is not in it.
    pub fn discrete_index(&self, action: &Action) -> Result<usize, EnvError> {
        match (self, action) {
            (Space::Discrete(n), Action::Discrete(a)) if a < n => Ok(*a),
            _ => Err(EnvError::InvalidAction {
                action: action.clone(),
                space: self.clone(),
            }),
        }
    }

    /// Whether `observation` belongs to this space.
    pub fn contains(&self, observation: &Observation) -> bool {
        match (self, observation) {
            (Space::Discrete(n), Observation::Discrete(i)) => i < n,
            (Space::Box { low, high }, Observation::Vector(x)) => {
                x.len() == low.len()
                    && x.iter()
                        .zip(low.iter().zip(high))
                        .all(|(v, (l, h))| (l..=h).contains(&v))
            }
            (Space::Image { width, height }, Observation::Image(img)) => {
                img.width() == *width && img.height() == *height
            }
            _ => false,
        }
    }

    /// Whether `action` belongs to this space.
    pub fn contains_action(&self, action: &Action) -> bool {
        match (self, action) {
            (Space::Discrete(n), Action::Discrete(i)) => i < n,
            (Space::Box { low, high }, Action::Continuous(x)) => {
                x.len() == low.len()
                    && x.iter()
                        .zip(low.iter().zip(high))
                        .all(|(v, (l, h))| (l..=h).contains(&v))
            }
            _ => false,
        }
    }
}

/// What an agent perceives.
#[derive(Debug, Clone, PartialEq)]
pub enum Observation {
    /// An index in a [`Space::Discrete`] (a tabular percept).
    Discrete(usize),
    /// A feature vector.
    Vector(Vec<f32>),
    /// A camera image.
    Image(image::RgbImage),
}

/// What an agent does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Action {
    /// One of a finite set of actions.
    Discrete(usize),
    /// A point of a box action space.
    Continuous(Vec<f32>),
}

/// The result of one [`Environment::step`].
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The observation after the action.
    pub observation: Observation,
    /// The reward of the transition.
    pub reward: f64,
    /// The task reached a terminal state.
    pub terminated: bool,
    /// An outside limit (a step cap) ended the episode.
    pub truncated: bool,
}

impl Step {
    /// A step of a task whose terminal states are its goals: `goal_reward` when the goal was
    /// `reached` (which ends the episode), `step_reward` otherwise. Never truncated: step caps
    /// are [`TimeLimit`]'s.
    pub fn towards_goal(
        observation: Observation,
        reached: bool,
        goal_reward: f64,
        step_reward: f64,
    ) -> Step {
        Step {
            observation,
            reward: if reached { goal_reward } else { step_reward },
            terminated: reached,
            truncated: false,
        }
    }
}

/// Errors raised by environments.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    /// The action is not in the action space.
    #[error("action {action:?} is not in the action space {space:?}")]
    InvalidAction {
        /// The offending action.
        action: Action,
        /// The declared space.
        space: Space,
    },
    /// `step` was called before `reset` or after the episode ended.
    #[error("step called on an episode that is not running (call reset first)")]
    NotRunning,
    /// The task's configuration is unusable.
    #[error("{0}")]
    Config(String),
    /// A parameter of the task is out of range (a task built without its job file's checks).
    #[error("{}: expected {}", .0.key, .0.expected)]
    Invalid(#[from] crate::param_error::ParamError),
}

/// A task an agent interacts with.
pub trait Environment: Send {
    /// The set of observations.
    fn observation_space(&self) -> Space;
    /// The set of actions.
    fn action_space(&self) -> Space;
    /// Which components of a box of actions wrap around, as a heading does (its upper bound
    /// is its lower bound again); empty, the default: none.
    fn periodic_actions(&self) -> Vec<bool> {
        Vec::new()
    }
    /// Starts an episode; all randomness of the episode derives from `seed`.
    fn reset(&mut self, seed: Seed) -> Observation;
    /// Applies `action`.
    fn step(&mut self, action: &Action) -> Result<Step, EnvError>;
}

impl<E: Environment + ?Sized> Environment for Box<E> {
    fn observation_space(&self) -> Space {
        (**self).observation_space()
    }
    fn action_space(&self) -> Space {
        (**self).action_space()
    }
    fn periodic_actions(&self) -> Vec<bool> {
        (**self).periodic_actions()
    }
    fn reset(&mut self, seed: Seed) -> Observation {
        (**self).reset(seed)
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        (**self).step(action)
    }
}

/// A task's true state, for evaluation and plots only.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum TrueState {
    /// A grid cell.
    Cell {
        /// Row, from the top.
        row: usize,
        /// Column, from the left.
        column: usize,
    },
    /// A point of the unit square (navigation tasks), y downwards.
    Position {
        /// Horizontal coordinate in [0, 1].
        x: f64,
        /// Vertical coordinate in [0, 1].
        y: f64,
    },
    /// Car-on-the-hill's position and speed.
    Car {
        /// Position p.
        position: f64,
        /// Speed s.
        speed: f64,
    },
    /// A place and a heading (0 north, 1 east, 2 south, 3 west).
    Pose {
        /// Place index.
        place: usize,
        /// Heading.
        heading: usize,
    },
}

/// Evaluation-only access to a task's true state and its optimal reference.
///
/// Learners never take this bound; evaluation and plots do.
pub trait Evaluable: Environment {
    /// The current true state.
    fn true_state(&self) -> TrueState;
    /// Steps an optimal policy needs from the current state to succeed, if the task knows.
    fn optimal_steps_to_go(&self) -> Option<f64>;
    /// Whether the episode so far ended in success (e.g. the goal was reached).
    fn succeeded(&self) -> bool;
}

/// Truncates episodes after `max_steps` steps, as Gymnasium's `TimeLimit` wrapper.
pub struct TimeLimit<E> {
    inner: E,
    max_steps: usize,
    elapsed: usize,
}

impl<E: Environment> TimeLimit<E> {
    /// Wraps `inner`.
    pub fn new(inner: E, max_steps: usize) -> Self {
        TimeLimit {
            inner,
            max_steps,
            elapsed: 0,
        }
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    /// Steps taken in the current episode.
    pub fn elapsed(&self) -> usize {
        self.elapsed
    }
}

impl<E: Environment> Environment for TimeLimit<E> {
    fn observation_space(&self) -> Space {
        self.inner.observation_space()
    }
    fn action_space(&self) -> Space {
        self.inner.action_space()
    }
    fn periodic_actions(&self) -> Vec<bool> {
        self.inner.periodic_actions()
    }
    fn reset(&mut self, seed: Seed) -> Observation {
        self.elapsed = 0;
        self.inner.reset(seed)
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let mut step = self.inner.step(action)?;
        self.elapsed += 1;
        if self.elapsed >= self.max_steps && !step.terminated {
            step.truncated = true;
        }
        Ok(step)
    }
}

/// Checks the Gymnasium contract on `make()`'s environments: observations lie in the declared
/// space, and two environments reset with the same seed and driven by the same actions give
/// exactly the same roll-out. Returns a message naming the likely bug.
pub fn check_environment<E: Environment>(
    make: impl Fn() -> E,
    seed: Seed,
    steps: usize,
) -> Result<(), String> {
    let mut a = make();
    let mut b = make();
    let space = a.observation_space();
    let actions = a.action_space();
    let first_a = a.reset(seed);
    let first_b = b.reset(seed);
    if !space.contains(&first_a) {
        return Err(format!("reset returned {first_a:?}, outside {space:?}"));
    }
    if first_a != first_b {
        return Err("two resets with one seed gave different observations: reset ignores its seed or reads shared state".into());
    }
    let mut pick = seed.child("check").rng();
    for t in 0..steps {
        let action = sample_action(&actions, &mut pick)
            .ok_or_else(|| format!("cannot sample from action space {actions:?}"))?;
        let sa = a.step(&action).map_err(|e| format!("step {t}: {e}"))?;
        let sb = b.step(&action).map_err(|e| format!("step {t}: {e}"))?;
        if sa != sb {
            return Err(format!(
                "step {t} differs between two identically seeded environments: the dynamics draw from an unseeded source"
            ));
        }
        if !space.contains(&sa.observation) {
            return Err(format!(
                "step {t} returned an observation outside {space:?}"
            ));
        }
        if sa.terminated || sa.truncated {
            let next = seed.child(t);
            if a.reset(next) != b.reset(next) {
                return Err("re-reset with one seed gave different observations".into());
            }
        }
    }
    Ok(())
}

/// A uniformly random action of `space` (discrete or box).
pub fn sample_action(space: &Space, rng: &mut crate::seed::Rng) -> Option<Action> {
    use rand::RngExt;
    match space {
        Space::Discrete(0) => None,
        Space::Discrete(n) => Some(Action::Discrete(rng.random_range(0..*n))),
        Space::Box { low, high } => Some(Action::Continuous(
            low.iter()
                .zip(high)
                .map(|(&l, &h)| if h > l { rng.random_range(l..=h) } else { l })
                .collect(),
        )),
        Space::Image { .. } => None,
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod task_tests;
