//! Evaluation shared by every learner: run a policy for N episodes from the task's start
//! distribution with a step cap, and compare its path lengths with the optimum.
//!
//! Episodes are [`EvalEpisodes`] tasks; episode `i` is seeded by `seed / i`, so the report is the
//! same however the episodes are batched or distributed. The tasks of a batch share the policy
//! and the task ([`Shared`] fields): each is encoded once per batch and sent once per worker,
//! however many tasks the episodes are cut into.

use super::{Action, Evaluable, Observation, TaskSpec};
use crate::exec::{Shared, Task, TaskError, TaskId};
use crate::policy::Policy;
use crate::seed::Seed;
use serde::{Deserialize, Serialize};

/// How a policy is evaluated: `[evaluation]` in a job file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvaluationParams {
    /// Number of evaluation episodes.
    pub episodes: u64,
    /// Step cap of an episode (an episode that reaches it counts as a failure).
    pub max_steps: usize,
    /// RLVC and V-API: also evaluate the policy of every stage (iteration), with the same
    /// episodes, for the learning curve. Off by default: it costs one evaluation per stage
    /// (3.6× the learning time of the small visual gridworld) and changes no model byte.
    pub during_learning: bool,
}

impl Default for EvaluationParams {
    fn default() -> Self {
        EvaluationParams {
            episodes: 100,
            max_steps: 200,
            during_learning: false,
        }
    }
}

impl EvaluationParams {
    /// Checks ranges; the error names the offending field.
    pub fn validate(&self) -> Result<(), crate::param_error::ParamError> {
        crate::limits::check_episodes(
            ["episodes", "max_steps"],
            (self.episodes, crate::limits::MAX_EVALUATION_EPISODES),
            self.max_steps,
            "each evaluation episode keeps its outcome for the report",
        )
    }
}

/// A policy over discrete observations: one action per state (`None`: no action known).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TabularPolicy {
    /// The action of each observation index.
    pub actions: Vec<Option<usize>>,
}

impl TabularPolicy {
    /// The action for `observation`, or an error for observations a table cannot index.
    pub fn act(&self, observation: &Observation) -> Result<Action, TaskError> {
        match observation {
            Observation::Discrete(s) => match self.actions.get(*s).copied().flatten() {
                Some(a) => Ok(Action::Discrete(a)),
                // An unknown state still needs an action: the lowest index, deterministically.
                None => Ok(Action::Discrete(0)),
            },
            other => Err(TaskError::InvalidInput(format!(
                "a tabular policy needs discrete observations, got {}",
                match other {
                    Observation::Vector(_) => "a vector",
                    Observation::Image(_) => "an image",
                    Observation::Discrete(_) => "a discrete index",
                }
            ))),
        }
    }
}

/// What happened in one evaluation episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// Episode index.
    pub episode: u64,
    /// Whether the task was achieved before the step cap.
    pub success: bool,
    /// Steps taken.
    pub steps: usize,
    /// Undiscounted return.
    pub total_reward: f64,
    /// Steps an optimal policy needs from the same start, if the task knows.
    pub optimal_steps: Option<f64>,
}

/// Runs one episode of `act` on `env`.
pub fn run_episode<E: Evaluable + ?Sized>(
    env: &mut E,
    act: &dyn Fn(&Observation) -> Result<Action, TaskError>,
    episode: u64,
    seed: Seed,
    max_steps: usize,
) -> Result<EpisodeOutcome, TaskError> {
    let mut observation = env.reset(seed);
    let optimal_steps = env.optimal_steps_to_go();
    let mut steps = 0;
    let mut total_reward = 0.0;
    while steps < max_steps {
        let action = act(&observation)?;
        let step = env
            .step(&action)
            .map_err(|e| TaskError::Failed(format!("episode {episode}: {e}")))?;
        steps += 1;
        total_reward += step.reward;
        observation = step.observation;
        if step.terminated || step.truncated {
            break;
        }
    }
    Ok(EpisodeOutcome {
        episode,
        success: env.succeeded(),
        steps,
        total_reward,
        optimal_steps,
    })
}

/// The task of running evaluation episodes `first..first + count` of a policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalEpisodes {
    /// The task to evaluate on (a photograph's bytes, for some).
    pub task: Shared<TaskSpec>,
    /// The policy (a V-API policy is its forests).
    pub policy: Shared<Policy>,
    /// First episode index.
    pub first: u64,
    /// Number of episodes.
    pub count: u64,
    /// Step cap.
    pub max_steps: usize,
    /// The evaluation's seed; episode `i` uses `seed / i`.
    pub seed: Seed,
}

impl Task for EvalEpisodes {
    const KIND: &'static str = "eval-episodes";
    type Output = Vec<EpisodeOutcome>;

    fn id(&self) -> TaskId {
        TaskId(format!(
            "eval/episodes-{}-{}",
            self.first,
            self.first + self.count.saturating_sub(1)
        ))
    }

    fn run(&self) -> Result<Self::Output, TaskError> {
        let cache = std::cell::RefCell::new(crate::policy::ActionCache::default());
        let act = |o: &Observation| cache.borrow_mut().act(&self.policy, o);
        let mut env = self
            .task
            .build()
            .map_err(|e| TaskError::InvalidInput(e.to_string()))?;
        (self.first..self.first + self.count)
            .map(|i| run_episode(env.as_mut(), &act, i, self.seed.child(i), self.max_steps))
            .collect()
    }
}

impl EvalEpisodes {
    /// Cuts `params.episodes` episodes into about `parts` tasks, which share `task` and
    /// `policy`.
    pub fn batch(
        task: impl Into<Shared<TaskSpec>>,
        policy: impl Into<Shared<Policy>>,
        params: &EvaluationParams,
        seed: Seed,
        parts: usize,
    ) -> Vec<EvalEpisodes> {
        let (task, policy) = (task.into(), policy.into());
        let per_task = params.episodes.div_ceil(parts.max(1) as u64).max(1);
        (0..params.episodes)
            .step_by(per_task as usize)
            .map(|first| EvalEpisodes {
                task: task.clone(),
                policy: policy.clone(),
                first,
                count: per_task.min(params.episodes - first),
                max_steps: params.max_steps,
                seed,
            })
            .collect()
    }
}

/// Runs `params.episodes` episodes of `policy` on `task` through `executor`, about four tasks
/// per executor thread; outcomes come back in episode order, whatever ran them. A caller that
/// evaluates on one task many times passes the same [`Shared`] each time, so it is encoded once.
pub fn evaluate_policy(
    executor: &impl crate::exec::Executor,
    task: impl Into<Shared<TaskSpec>>,
    policy: impl Into<Shared<Policy>>,
    params: &EvaluationParams,
    seed: Seed,
) -> Result<Vec<EpisodeOutcome>, crate::exec::ExecError> {
    let tasks = EvalEpisodes::batch(task, policy, params, seed, executor.parallelism() * 4);
    Ok(executor.run(tasks)?.into_iter().flatten().collect())
}

/// Success rate and path length against the optimum over a set of episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluationReport {
    /// Episodes run.
    pub episodes: u64,
    /// Episodes that succeeded.
    pub successes: u64,
    /// successes / episodes.
    pub success_rate: f64,
    /// Mean steps of the successful episodes (`None` if none succeeded).
    pub mean_steps: Option<f64>,
    /// Mean optimal steps from the starts of the same successful episodes.
    pub mean_optimal_steps: Option<f64>,
    /// mean_steps / mean_optimal_steps: 1.0 is optimal.
    pub steps_ratio: Option<f64>,
    /// Mean undiscounted return over all episodes.
    pub mean_return: f64,
}

impl EvaluationReport {
    /// One line for people: `success 97.0%, mean steps 21.47 (optimum 15.37, ratio 1.397)`.
    pub fn summary(&self) -> String {
        let fmt = |v: Option<f64>| v.map_or("n/a".to_owned(), |v| format!("{v:.2}"));
        format!(
            "success {:.1}%, mean steps {} (optimum {}, ratio {})",
            self.success_rate * 100.0,
            fmt(self.mean_steps),
            fmt(self.mean_optimal_steps),
            self.steps_ratio
                .map_or("n/a".to_owned(), |r| format!("{r:.3}")),
        )
    }

    /// Summarises outcomes.
    pub fn from_outcomes(outcomes: &[EpisodeOutcome]) -> Self {
        let episodes = outcomes.len() as u64;
        let succeeded: Vec<&EpisodeOutcome> = outcomes.iter().filter(|o| o.success).collect();
        let successes = succeeded.len() as u64;
        let mean = |values: Vec<f64>| {
            (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
        };
        let mean_steps = mean(succeeded.iter().map(|o| o.steps as f64).collect());
        let optimal: Option<Vec<f64>> = succeeded.iter().map(|o| o.optimal_steps).collect();
        let mean_optimal_steps = optimal.and_then(mean);
        let steps_ratio = match (mean_steps, mean_optimal_steps) {
            (Some(m), Some(o)) if o > 0.0 => Some(m / o),
            _ => None,
        };
        EvaluationReport {
            episodes,
            successes,
            success_rate: if episodes == 0 {
                0.0
            } else {
                successes as f64 / episodes as f64
            },
            mean_steps,
            mean_optimal_steps,
            steps_ratio,
            mean_return: mean(outcomes.iter().map(|o| o.total_reward).collect()).unwrap_or(0.0),
        }
    }
}
