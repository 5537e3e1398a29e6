//! Car-on-the-hill (Ernst, Geurts & Wehenkel 2005; the thesis's visual version §5.2.4).
//!
//! A car of mass 1 on the hill `Hill(p) = p² + p` (p < 0), `p / √(1 + 5p²)` (p ≥ 0) pushes
//! with force u ∈ {−4, +4} (actions 0 and 1), or with `forces = "continuous"` any force
//! u ∈ [−4, 4] (a box action space, for RLJC). Speed obeys
//! `ṡ = (u − g·Hill'(p) − s²·Hill'(p)·Hill''(p)) / (1 + Hill'(p)²)`, g = 9.81, integrated by
//! Runge–Kutta steps of 1 ms over each
//! 100 ms decision period. Leaving on the left (p < −1) or going
//! too fast (|s| > 3) ends the episode with reward −1; reaching p > 1 with |s| ≤ 3 ends it with
//! reward +1. The agent sees either (p, s) or a rendered image: the hill, the car, and a speed
//! gauge whose cursor moves with s.

use super::{Action, EnvError, Environment, Evaluable, Observation, Space, Step, TrueState};
use crate::param_error::ParamError;
use crate::rl::{FiniteMdp, Next, SolveOptions, value_iteration};
use crate::seed::{Rng, Seed};
use image::{Rgb, RgbImage};
use rand::RngExt;
use serde::{Deserialize, Serialize};

const GRAVITY: f64 = 9.81;
const DECISION_PERIOD: f64 = 0.1;
const INTEGRATION_STEP: f64 = 0.001;
const FORCES: [f64; 2] = [-4.0, 4.0];

/// The hill's height at p.
pub fn hill(p: f64) -> f64 {
    if p < 0.0 {
        p * p + p
    } else {
        p / (1.0 + 5.0 * p * p).sqrt()
    }
}

/// Hill'(p) and Hill''(p).
pub fn hill_slope(p: f64) -> (f64, f64) {
    if p < 0.0 {
        (2.0 * p + 1.0, 2.0)
    } else {
        let q = 1.0 + 5.0 * p * p;
        (q.powf(-1.5), -15.0 * p * q.powf(-2.5))
    }
}

/// Position and speed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CarState {
    /// p.
    pub position: f64,
    /// s.
    pub speed: f64,
}

impl CarState {
    /// The state one decision period after pushing with `force`.
    pub fn advance(self, force: f64) -> CarState {
        let acceleration = |p: f64, s: f64| {
            let (d1, d2) = hill_slope(p);
            (force - GRAVITY * d1 - s * s * d1 * d2) / (1.0 + d1 * d1)
        };
        let (mut p, mut s) = (self.position, self.speed);
        let h = INTEGRATION_STEP;
        let substeps = (DECISION_PERIOD / h).round() as usize;
        for _ in 0..substeps {
            // Classical Runge–Kutta: the ODE solution to ~1e-9, unlike Euler's ~1e-2 drift
            // over a second, so the task is the continuous system and not its discretisation.
            (p, s) = runge_kutta_step(p, s, h, &acceleration);
        }
        CarState {
            position: p,
            speed: s,
        }
    }

    /// The reward and whether the state is terminal.
    pub fn outcome(self) -> (f64, bool) {
        if self.position < -1.0 || self.speed.abs() > 3.0 {
            (-1.0, true)
        } else if self.position > 1.0 {
            (1.0, true)
        } else {
            (0.0, false)
        }
    }
}

/// What the agent perceives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CarObservation {
    /// The rendered image.
    Image,
    /// The vector (p, s): the non-visual variant.
    State,
}

/// `[task.car-on-the-hill]` in a job file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CarOnHillParams {
    /// `"image"` (the visual task) or `"state"` (position and speed).
    pub observation: CarObservation,
    /// Rendered image width in pixels.
    pub width: u32,
    /// Rendered image height in pixels.
    pub height: u32,
    /// A fixed start `[p, s]`; unset: uniform over p ∈ [−1, 1), s ∈ [−3, 3].
    pub start: Option<[f64; 2]>,
    /// Cells per axis of the discretisation that gives the reference optimal policy.
    pub reference_resolution: usize,
    /// `"two"` (push left or right, u = ∓4) or `"continuous"` (any u in [−4, 4]).
    pub forces: CarForces,
}

/// The forces the car can push with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CarForces {
    /// Two actions: 0 pushes with u = −4, 1 with u = +4 (Ernst et al.).
    Two,
    /// One continuous action, the force u ∈ [−4, 4]. The reference optimum stays the two-force
    /// one: full pushes are what an optimal policy of this task uses.
    Continuous,
}

impl Default for CarOnHillParams {
    fn default() -> Self {
        CarOnHillParams {
            observation: CarObservation::Image,
            width: 64,
            height: 48,
            start: Some([-0.5, 0.0]),
            reference_resolution: 81,
            forces: CarForces::Two,
        }
    }
}

impl CarOnHillParams {
    /// Checks ranges; the error names the offending field.
    pub fn validate(&self) -> Result<(), ParamError> {
        crate::limits::check_view_side("width", self.width, 16)?;
        crate::limits::check_view_side("height", self.height, 16)?;
        if let Some([p, s]) = self.start {
            let state = CarState {
                position: p,
                speed: s,
            };
            if !(p.is_finite() && s.is_finite()) || state.outcome().1 {
                return Err(ParamError::new(
                    "start",
                    "a non-terminal [p, s] with p in [−1, 1] and |s| ≤ 3",
                ));
            }
        }
        if !(11..=401).contains(&self.reference_resolution) {
            return Err(ParamError::new(
                "reference_resolution",
                "between 11 and 401",
            ));
        }
        Ok(())
    }

    /// Builds the environment and solves its reference discretisation.
    pub fn build(&self) -> Result<CarOnHill, EnvError> {
        self.validate()?;
        Ok(CarOnHill {
            params: self.clone(),
            reference: Reference::solve(self.reference_resolution)?,
            rng: Seed(0).rng(),
            state: CarState {
                position: -0.5,
                speed: 0.0,
            },
            running: false,
            reached_goal: false,
        })
    }
}

/// Why [`CarOnHillParams::score`] has no score: the task or the policy failed.
#[derive(Debug, thiserror::Error)]
pub enum ScoreError<E: std::error::Error + 'static> {
    /// The task could not be built or stepped.
    #[error(transparent)]
    Task(#[from] EnvError),
    /// The policy gave no action.
    #[error(transparent)]
    Policy(E),
}

/// The score J of Ernst, Geurts & Wehenkel (2005): the mean discounted return (γ = 0.95,
/// horizon 100) of a policy over the 289 start states p = 0.125·i, s = 0.375·j, i, j ∈ −8..8.
pub const SCORE_DISCOUNT: f64 = 0.95;
/// The horizon of [`CarOnHillParams::score`].
pub const SCORE_HORIZON: usize = 100;

/// A policy over the 289 standard starts, as the thesis reports car-on-the-hill (§5.2.4): J,
/// how often the goal is missed, and how long the successful trials are.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GridScore {
    /// J: the mean discounted return (γ = `SCORE_DISCOUNT`, horizon `SCORE_HORIZON`).
    pub j: f64,
    /// Starts tried (289).
    pub starts: usize,
    /// Starts from which the goal was not reached within the horizon (crashed or timed out).
    pub goal_missed: usize,
    /// Mean steps of the trials that reached the goal (`None` when none did).
    pub mean_successful_steps: Option<f64>,
}

impl CarOnHillParams {
    /// J of the policy `act` (discount `SCORE_DISCOUNT`, horizon `SCORE_HORIZON`): the fitted-Q
    /// literature's figure of merit.
    pub fn score<E: std::error::Error + 'static>(
        &self,
        act: &mut dyn FnMut(&Observation) -> Result<Action, E>,
    ) -> Result<f64, ScoreError<E>> {
        Ok(self.grid_score(act)?.j)
    }

    /// [`Self::score`] with the goal missed and the successful trials' mean length, over the
    /// same trials. The views are this task's observations (state or image), and the actions
    /// its forces (an index of the two, or a continuous force).
    pub fn grid_score<E: std::error::Error + 'static>(
        &self,
        act: &mut dyn FnMut(&Observation) -> Result<Action, E>,
    ) -> Result<GridScore, ScoreError<E>> {
        grid_trials(&mut self.build()?, &mut |_, o| act(o))
    }

    /// The reference policy (value iteration on the task discretised on `reference_resolution`
    /// cells per axis, acting on the true state) over the same starts: a yardstick for what the
    /// grid allows, since some of its starts are lost whatever the policy (high speeds near the
    /// borders). It is optimal only up to its discretisation: at 81 cells a learner can beat it.
    pub fn reference_grid_score(&self) -> Result<GridScore, EnvError> {
        reference_trials(&mut self.build()?)
    }

    /// [`Self::grid_score`] of `act` and [`Self::reference_grid_score`], on one build of the
    /// task: the reference's value iteration is solved once.
    pub fn grid_score_beside_reference<E: std::error::Error + 'static>(
        &self,
        act: &mut dyn FnMut(&Observation) -> Result<Action, E>,
    ) -> Result<(GridScore, GridScore), ScoreError<E>> {
        let mut env = self.build()?;
        let policy = grid_trials(&mut env, &mut |_, o| act(o))?;
        Ok((policy, reference_trials(&mut env)?))
    }
}

/// The reference policy's trials of [`CarOnHillParams::reference_grid_score`] on `env`.
fn reference_trials(env: &mut CarOnHill) -> Result<GridScore, EnvError> {
    let trials = grid_trials(env, &mut |env, _| {
        let push = env.reference_action(env.state);
        Ok::<_, EnvError>(match env.params.forces {
            CarForces::Two => Action::Discrete(push),
            CarForces::Continuous => Action::Continuous(vec![FORCES[push] as f32]),
        })
    });
    trials.map_err(|e| match e {
        ScoreError::Task(e) | ScoreError::Policy(e) => e,
    })
}

/// The trials of [`CarOnHillParams::grid_score`] on `env`, `act` choosing each action from the
/// environment (its true state) and the observation.
fn grid_trials<E: std::error::Error + 'static>(
    env: &mut CarOnHill,
    act: &mut dyn FnMut(&CarOnHill, &Observation) -> Result<Action, E>,
) -> Result<GridScore, ScoreError<E>> {
    let mut total = 0.0;
    let mut starts = 0;
    let (mut reached, mut successful_steps) = (0usize, 0usize);
    for i in -8..=8 {
        for j in -8..=8 {
            let mut observation = env.reset_to(CarState {
                position: 0.125 * f64::from(i),
                speed: 0.375 * f64::from(j),
            });
            let mut discount = 1.0;
            for steps in 1..=SCORE_HORIZON {
                let action = act(env, &observation).map_err(ScoreError::Policy)?;
                let step = env.step(&action)?;
                total += discount * step.reward;
                discount *= SCORE_DISCOUNT;
                observation = step.observation;
                if step.terminated {
                    if step.reward > 0.0 {
                        reached += 1;
                        successful_steps += steps;
                    }
                    break;
                }
            }
            starts += 1;
        }
    }
    Ok(GridScore {
        j: total / starts as f64,
        starts,
        goal_missed: starts - reached,
        mean_successful_steps: (reached > 0).then(|| successful_steps as f64 / reached as f64),
    })
}

/// The optimal policy of the task discretised on an n×n grid over p ∈ [−1, 1], s ∈ [−3, 3]
/// (nearest-neighbour transitions, γ = 0.95), used for reference trajectories.
struct Reference {
    n: usize,
    policy: Vec<usize>,
}

impl Reference {
    fn solve(n: usize) -> Result<Self, EnvError> {
        let point = |i: usize, j: usize| CarState {
            position: -1.0 + 2.0 * i as f64 / (n - 1) as f64,
            speed: -3.0 + 6.0 * j as f64 / (n - 1) as f64,
        };
        let mut mdp =
            FiniteMdp::new(n * n, 2, 0.95).map_err(|e| EnvError::Config(e.to_string()))?;
        for i in 0..n {
            for j in 0..n {
                for (a, &force) in FORCES.iter().enumerate() {
                    let next = point(i, j).advance(force);
                    let (reward, terminal) = next.outcome();
                    let outcome = if terminal {
                        Next::Terminal
                    } else {
                        Next::State(Self::index_of(n, next))
                    };
                    mdp.set(i * n + j, a, reward, &[(outcome, 1.0)])
                        .map_err(|e| EnvError::Config(e.to_string()))?;
                }
            }
        }
        let solution = value_iteration(
            &mdp,
            SolveOptions {
                tolerance: 1e-9,
                ..SolveOptions::default()
            },
        )
        .map_err(|e| EnvError::Config(e.to_string()))?;
        Ok(Reference {
            n,
            policy: solution.policy.iter().map(|a| a.unwrap_or(1)).collect(),
        })
    }

    fn index_of(n: usize, state: CarState) -> usize {
        let cell = |v: f64, lo: f64, hi: f64| {
            (((v - lo) / (hi - lo) * (n - 1) as f64).round().max(0.0) as usize).min(n - 1)
        };
        cell(state.position, -1.0, 1.0) * n + cell(state.speed, -3.0, 3.0)
    }

    fn action(&self, state: CarState) -> usize {
        self.policy[Self::index_of(self.n, state)]
    }

    /// Steps the reference policy needs from `state` to reach the goal on the true dynamics.
    fn steps_to_goal(&self, mut state: CarState) -> Option<f64> {
        for steps in 1..=1000 {
            state = state.advance(FORCES[self.action(state)]);
            let (reward, terminal) = state.outcome();
            if terminal {
                return (reward > 0.0).then_some(steps as f64);
            }
        }
        None
    }
}

/// The car-on-the-hill environment.
pub struct CarOnHill {
    params: CarOnHillParams,
    reference: Reference,
    rng: Rng,
    state: CarState,
    running: bool,
    reached_goal: bool,
}

impl CarOnHill {
    /// The reference policy's action (0: push left, 1: push right) in `state`.
    pub fn reference_action(&self, state: CarState) -> usize {
        self.reference.action(state)
    }

    /// The image of `state`: sky, hill, the car, and a speed gauge along the top.
    pub fn render(&self, state: CarState) -> RgbImage {
        let (w, h) = (self.params.width, self.params.height);
        let gauge = (h / 6).max(4);
        let mut img = RgbImage::from_pixel(w, h, Rgb([200, 225, 250]));
        let (lo, hi) = (-0.3, 0.45);
        let to_row = |height: f64| {
            let t = (height - lo) / (hi - lo);
            f64::from(h - 1) - t * f64::from(h - 1 - gauge)
        };
        for x in 0..w {
            let p = -1.0 + 2.0 * f64::from(x) / f64::from(w - 1);
            let ground = to_row(hill(p));
            for y in gauge..h {
                if f64::from(y) >= ground {
                    img.put_pixel(x, y, Rgb([70, 140, 60]));
                }
            }
        }
        // The car: a red disc sitting on the hill.
        let radius = (f64::from(w.min(h)) / 14.0).max(2.0);
        let cx = (state.position.clamp(-1.0, 1.0) + 1.0) / 2.0 * f64::from(w - 1);
        let cy = to_row(hill(state.position.clamp(-1.0, 1.0))) - radius;
        // The gauge: a grey band with a centre tick and a dark cursor at the speed.
        let cursor = (state.speed.clamp(-3.0, 3.0) + 3.0) / 6.0 * f64::from(w - 1);
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (f64::from(x), f64::from(y));
                if y < gauge {
                    let mut colour = Rgb([160, 160, 160]);
                    if x == w / 2 {
                        colour = Rgb([255, 255, 255]);
                    }
                    if (fx - cursor).abs() <= 1.0 {
                        colour = Rgb([20, 20, 20]);
                    }
                    img.put_pixel(x, y, colour);
                } else if (fx - cx).hypot(fy - cy) <= radius {
                    img.put_pixel(x, y, Rgb([210, 30, 30]));
                }
            }
        }
        img
    }

    /// Starts an episode in `state` (a scoring start, not drawn from the task's starts).
    pub fn reset_to(&mut self, state: CarState) -> Observation {
        self.state = state;
        self.running = true;
        self.reached_goal = false;
        self.observe()
    }

    fn observe(&self) -> Observation {
        match self.params.observation {
            CarObservation::Image => Observation::Image(self.render(self.state)),
            CarObservation::State => Observation::Vector(vec![
                self.state.position.clamp(-2.0, 2.0) as f32,
                self.state.speed.clamp(-10.0, 10.0) as f32,
            ]),
        }
    }
}

impl Environment for CarOnHill {
    fn observation_space(&self) -> Space {
        match self.params.observation {
            CarObservation::Image => Space::Image {
                width: self.params.width,
                height: self.params.height,
            },
            CarObservation::State => Space::Box {
                low: vec![-2.0, -10.0],
                high: vec![2.0, 10.0],
            },
        }
    }

    fn action_space(&self) -> Space {
        match self.params.forces {
            CarForces::Two => Space::Discrete(2),
            CarForces::Continuous => Space::Box {
                low: vec![FORCES[0] as f32],
                high: vec![FORCES[1] as f32],
            },
        }
    }

    fn reset(&mut self, seed: Seed) -> Observation {
        self.rng = seed.rng();
        self.state = match self.params.start {
            Some([p, s]) => CarState {
                position: p,
                speed: s,
            },
            None => CarState {
                position: self.rng.random_range(-1.0..1.0),
                speed: self.rng.random_range(-3.0..=3.0),
            },
        };
        self.running = true;
        self.reached_goal = false;
        self.observe()
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let space = self.action_space();
        let force = match (self.params.forces, action) {
            (CarForces::Continuous, Action::Continuous(u)) if space.contains_action(action) => {
                f64::from(u[0])
            }
            (CarForces::Two, _) => FORCES[space.discrete_index(action)?],
            _ => {
                return Err(EnvError::InvalidAction {
                    action: action.clone(),
                    space,
                });
            }
        };
        if !self.running {
            return Err(EnvError::NotRunning);
        }
        self.state = self.state.advance(force);
        let (reward, terminated) = self.state.outcome();
        if terminated {
            self.running = false;
            self.reached_goal = reward > 0.0;
        }
        Ok(Step {
            observation: self.observe(),
            reward,
            terminated,
            truncated: false,
        })
    }
}

impl Evaluable for CarOnHill {
    fn true_state(&self) -> TrueState {
        TrueState::Car {
            position: self.state.position,
            speed: self.state.speed,
        }
    }
    fn optimal_steps_to_go(&self) -> Option<f64> {
        self.reference.steps_to_goal(self.state)
    }
    fn succeeded(&self) -> bool {
        self.reached_goal
    }
}

/// One classical Runge–Kutta step of length `h` of the car's position `p` and speed `s`, whose
/// acceleration at (p, s) is `acceleration(p, s)`.
pub(crate) fn runge_kutta_step(
    p: f64,
    s: f64,
    h: f64,
    acceleration: &impl Fn(f64, f64) -> f64,
) -> (f64, f64) {
    let (k1p, k1s) = (s, acceleration(p, s));
    let (k2p, k2s) = (
        s + h / 2.0 * k1s,
        acceleration(p + h / 2.0 * k1p, s + h / 2.0 * k1s),
    );
    let (k3p, k3s) = (
        s + h / 2.0 * k2s,
        acceleration(p + h / 2.0 * k2p, s + h / 2.0 * k2s),
    );
    let (k4p, k4s) = (s + h * k3s, acceleration(p + h * k3p, s + h * k3s));
    (
        p + h / 6.0 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p),
        s + h / 6.0 * (k1s + 2.0 * k2s + 2.0 * k3s + k4s),
    )
}
