//! Q-learning with ε-greedy exploration and a step-size schedule (thesis §2.4.2).

use super::mdp::QTable;
use crate::env::{Action, Environment, Observation, Space};
use crate::learn_error::LearnError;
use crate::param_error::ParamError;
use crate::seed::Seed;
use rand::RngExt;
use serde::{Deserialize, Serialize};

/// Parameters of Q-learning: `[q_learning]` in a job file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QLearningParams {
    /// Training episodes.
    pub episodes: u64,
    /// Step cap of a training episode (the cut is a truncation: the last state still bootstraps).
    pub max_steps: usize,
    /// Discount factor γ in [0, 1).
    pub discount: f64,
    /// Exploration rate ε at the first episode.
    pub epsilon: f64,
    /// Exploration rate reached after `epsilon_decay_episodes` (linear decay; then constant).
    pub epsilon_final: f64,
    /// Episodes over which ε decays linearly from `epsilon` to `epsilon_final` (0: no decay).
    pub epsilon_decay_episodes: u64,
    /// Step-size schedule: `"constant"` (α = alpha) or `"visits"` (α = alpha / n(s,a)^exponent).
    pub step_size: StepSize,
    /// α, or its initial value for the `"visits"` schedule; in (0, 1].
    pub alpha: f64,
    /// ω of the `"visits"` schedule, in (0.5, 1] for the Robbins–Monro conditions.
    pub step_size_exponent: f64,
    /// Initial value of every Q(s, a).
    pub initial_q: f64,
}

impl Default for QLearningParams {
    fn default() -> Self {
        QLearningParams {
            episodes: 500,
            max_steps: 200,
            discount: 0.95,
            epsilon: 1.0,
            epsilon_final: 0.1,
            epsilon_decay_episodes: 250,
            step_size: StepSize::Visits,
            alpha: 1.0,
            step_size_exponent: 0.8,
            initial_q: 0.0,
        }
    }
}

/// The step-size schedule of Q-learning.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StepSize {
    /// α stays at `alpha`.
    Constant,
    /// α = alpha / n(s, a)^exponent, n counting the current visit.
    Visits,
}

/// The exploration schedule: ε decays linearly, then stays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exploration {
    /// ε at episode 0.
    pub start: f64,
    /// ε after the decay.
    pub end: f64,
    /// Length of the decay in episodes.
    pub decay_episodes: u64,
}

impl Exploration {
    /// ε during `episode`.
    pub fn epsilon(&self, episode: u64) -> f64 {
        if self.decay_episodes == 0 || episode >= self.decay_episodes {
            return self.end;
        }
        let t = episode as f64 / self.decay_episodes as f64;
        self.start + t * (self.end - self.start)
    }
}

impl QLearningParams {
    /// Checks ranges; the error names the offending field and what was expected.
    pub fn validate(&self) -> Result<(), ParamError> {
        let probability = |v: f64| (0.0..=1.0).contains(&v);
        crate::limits::check_episodes(
            ["episodes", "max_steps"],
            (self.episodes, crate::limits::MAX_EPISODES),
            self.max_steps,
            "each training episode keeps a summary for the learning curve",
        )?;
        if !(0.0..1.0).contains(&self.discount) {
            return Err(ParamError::new("discount", "a number in [0, 1)"));
        }
        if !probability(self.epsilon) {
            return Err(ParamError::new("epsilon", "a probability in [0, 1]"));
        }
        if !probability(self.epsilon_final) {
            return Err(ParamError::new("epsilon_final", "a probability in [0, 1]"));
        }
        if !(self.alpha > 0.0 && self.alpha <= 1.0) {
            return Err(ParamError::new("alpha", "a step size in (0, 1]"));
        }
        if !(self.step_size_exponent > 0.5 && self.step_size_exponent <= 1.0) {
            return Err(ParamError::new(
                "step_size_exponent",
                "a number in (0.5, 1]",
            ));
        }
        if !self.initial_q.is_finite() {
            return Err(ParamError::new("initial_q", "a finite number"));
        }
        Ok(())
    }

    /// The exploration schedule these parameters describe.
    pub fn exploration(&self) -> Exploration {
        Exploration {
            start: self.epsilon,
            end: self.epsilon_final,
            decay_episodes: self.epsilon_decay_episodes,
        }
    }

    fn alpha_for(&self, visits: u64) -> f64 {
        match self.step_size {
            StepSize::Constant => self.alpha,
            StepSize::Visits => self.alpha / (visits.max(1) as f64).powf(self.step_size_exponent),
        }
    }
}

/// One training episode, as reported to progress observers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    /// Episode index.
    pub episode: u64,
    /// Steps taken.
    pub steps: usize,
    /// Undiscounted return.
    pub total_reward: f64,
    /// Whether it ended in a terminal state (rather than at the step cap).
    pub terminated: bool,
    /// ε used.
    pub epsilon: f64,
}

/// The result of [`q_learning`].
#[derive(Debug, Clone, PartialEq)]
pub struct QLearningRun {
    /// The learned values.
    pub q: QTable,
    /// Every training episode (the learning curve).
    pub episodes: Vec<EpisodeSummary>,
    /// n(s, a) over the whole run.
    pub visits: Vec<u64>,
}

fn discrete(observation: &Observation, n: usize) -> Result<usize, LearnError> {
    match observation {
        Observation::Discrete(s) if *s < n => Ok(*s),
        Observation::Discrete(s) => Err(LearnError::Environment(format!(
            "observation {s} is outside the declared {n} states"
        ))),
        _ => Err(LearnError::Environment(
            "tabular Q-learning needs discrete observations".into(),
        )),
    }
}

/// Learns Q by Q-learning on `env`. Episode `i` is reset with `seed / "episode" / i`, and
/// exploration draws from `seed / "explore"`. `on_episode` sees each finished episode.
pub fn q_learning<E: Environment>(
    env: &mut E,
    params: &QLearningParams,
    seed: Seed,
    on_episode: &mut dyn FnMut(&EpisodeSummary),
) -> Result<QLearningRun, LearnError> {
    params
        .validate()
        .map_err(|invalid| LearnError::parameter("q_learning", invalid))?;
    let (Space::Discrete(n_states), Space::Discrete(n_actions)) =
        (env.observation_space(), env.action_space())
    else {
        return Err(LearnError::Environment(
            "tabular Q-learning needs discrete observation and action spaces".into(),
        ));
    };
    if n_actions == 0 {
        return Err(LearnError::Environment("the action space is empty".into()));
    }
    let mut q = QTable::new(n_states, n_actions, params.initial_q);
    let mut visits = vec![0u64; n_states * n_actions];
    let mut explore = seed.child("explore").rng();
    let exploration = params.exploration();
    let mut episodes = Vec::with_capacity(params.episodes as usize);
    for episode in 0..params.episodes {
        let epsilon = exploration.epsilon(episode);
        let mut state = discrete(&env.reset(seed.child("episode").child(episode)), n_states)?;
        let mut total_reward = 0.0;
        let mut steps = 0;
        let mut terminated = false;
        while steps < params.max_steps {
            let action = if explore.random_bool(epsilon) {
                explore.random_range(0..n_actions)
            } else {
                q.greedy(state).unwrap_or(0)
            };
            let step = env
                .step(&Action::Discrete(action))
                .map_err(|e| LearnError::Environment(e.to_string()))?;
            if !step.reward.is_finite() {
                return Err(LearnError::Environment(format!(
                    "episode {episode} step {steps}: reward is {}",
                    step.reward
                )));
            }
            let next = discrete(&step.observation, n_states)?;
            steps += 1;
            total_reward += step.reward;
            // Bootstrap only when the episode did not *terminate*; a truncation still bootstraps.
            let future = if step.terminated {
                0.0
            } else {
                params.discount * q.max(next)
            };
            let i = state * n_actions + action;
            visits[i] += 1;
            let alpha = params.alpha_for(visits[i]);
            let old = q.get(state, action);
            q.set(state, action, old + alpha * (step.reward + future - old));
            state = next;
            if step.terminated || step.truncated {
                terminated = step.terminated;
                break;
            }
        }
        let summary = EpisodeSummary {
            episode,
            steps,
            total_reward,
            terminated,
            epsilon,
        };
        on_episode(&summary);
        episodes.push(summary);
    }
    Ok(QLearningRun {
        q,
        episodes,
        visits,
    })
}
