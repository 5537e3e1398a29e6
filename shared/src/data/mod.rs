//! Interaction databases: the percepts an agent saw (stored once each, by content hash) and the
//! interactions ⟨s, a, r, s', terminal⟩ between them.
//!
//! Collection explores with uniformly random actions or ε-greedily on a current policy; episodes
//! reset after a terminal state or a step cap, each from a seed derived from its index.

use crate::env::{Action, Environment, Observation, Space};
use crate::learn_error::LearnError;
use crate::seed::Seed;
use rand::RngExt;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Index of a distinct percept in an [`InteractionDatabase`].
pub type PerceptId = u32;

/// One interaction between stored percepts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PerceptInteraction {
    /// s_t.
    pub percept: PerceptId,
    /// a_t.
    pub action: usize,
    /// r_{t+1}.
    pub reward: f64,
    /// s_{t+1}.
    pub next_percept: PerceptId,
    /// Whether s_{t+1} is terminal (a truncation is not).
    pub terminal: bool,
}

/// Distinct percepts and the interactions between them.
#[derive(Debug, Clone, Default)]
pub struct InteractionDatabase {
    /// Distinct observations, in order of first sight (none once taken:
    /// [`InteractionDatabase::take_observations`]).
    pub percepts: Vec<Observation>,
    /// The content hash of each percept.
    pub hashes: Vec<[u8; 32]>,
    /// The interactions.
    pub interactions: Vec<PerceptInteraction>,
    /// The action of each interaction, where the action space is a box (RLJC's continuous
    /// actions; `action` is then 0); empty for discrete actions.
    pub continuous_actions: Vec<Vec<f32>>,
    /// Episodes collected.
    pub episodes: u64,
    index: HashMap<[u8; 32], PerceptId>,
}

/// The content hash of an observation (images by their pixels and size).
pub fn observation_hash(observation: &Observation) -> [u8; 32] {
    let mut hasher = blake3::Hasher::new_derive_key("vcp percept v1");
    match observation {
        Observation::Discrete(i) => {
            hasher.update(&[0]);
            hasher.update(&(*i as u64).to_le_bytes());
        }
        Observation::Vector(v) => {
            hasher.update(&[1]);
            for x in v {
                hasher.update(&x.to_le_bytes());
            }
        }
        Observation::Image(img) => {
            hasher.update(&[2]);
            hasher.update(&img.width().to_le_bytes());
            hasher.update(&img.height().to_le_bytes());
            hasher.update(img.as_raw());
        }
    }
    *hasher.finalize().as_bytes()
}

impl InteractionDatabase {
    /// How many distinct percepts there are (also once their observations were taken).
    pub fn n_percepts(&self) -> usize {
        self.hashes.len()
    }

    /// Takes the observations out, keeping each percept's id and hash and the interactions: for
    /// a learner that reads every observation once (RLVC extracting features, when the database
    /// is collected once), so the views need not stay in memory beside what was taken from them
    /// (20,000 navigation views are 1 GB). Nothing may be collected into it afterwards.
    pub fn take_observations(&mut self) -> Vec<Observation> {
        std::mem::take(&mut self.percepts)
    }

    /// Stores `observation` once and returns its id.
    pub fn intern(&mut self, observation: Observation) -> PerceptId {
        debug_assert_eq!(
            self.percepts.len(),
            self.hashes.len(),
            "collecting into a database whose observations were taken"
        );
        let hash = observation_hash(&observation);
        if let Some(&id) = self.index.get(&hash) {
            return id;
        }
        let id = self.percepts.len() as PerceptId;
        self.percepts.push(observation);
        self.hashes.push(hash);
        self.index.insert(hash, id);
        id
    }
}

/// How a job explores while collecting (`exploration` in `[rlvc]` and `[vapi]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ExplorationKind {
    /// Uniformly random actions.
    Uniform,
    /// From each view, the action tried fewest times from it so far, ties broken at random
    /// (balanced wandering). A batch then covers every (view, action) pair of the views it
    /// reaches sooner than uniform draws do; where views never repeat, it is uniform. Where
    /// momentum matters (car-on-the-hill, whose rendered views repeat), alternating actions
    /// keeps the walk near its start: it suits grid-like tasks.
    Balanced,
    /// ε-greedy on the current policy, from RLVC's second database on (the first is uniform).
    EpsilonGreedy,
}

/// How actions are chosen while collecting.
pub enum Explorer<'a> {
    /// Uniformly random actions.
    Uniform,
    /// The least-tried action from the current view, ties at random.
    Balanced,
    /// With probability `epsilon` a random action, otherwise `policy`'s.
    EpsilonGreedy {
        /// Exploration rate.
        epsilon: f64,
        /// The current policy.
        policy: &'a dyn Fn(&Observation) -> usize,
    },
}

/// How many times each (percept, action) pair of a database was tried.
struct Tries {
    n_actions: usize,
    counts: Vec<u32>,
}

impl Tries {
    fn of(db: &InteractionDatabase, n_actions: usize) -> Self {
        let mut tries = Tries {
            n_actions,
            counts: Vec::new(),
        };
        for it in &db.interactions {
            tries.add(it.percept, it.action);
        }
        tries
    }

    /// The counts of `percept`'s actions (zeros for a percept not seen yet).
    fn row(&mut self, percept: PerceptId) -> &[u32] {
        let start = percept as usize * self.n_actions;
        if self.counts.len() < start + self.n_actions {
            self.counts.resize(start + self.n_actions, 0);
        }
        &self.counts[start..start + self.n_actions]
    }

    fn add(&mut self, percept: PerceptId, action: usize) {
        let start = percept as usize * self.n_actions;
        self.row(percept);
        self.counts[start + action] = self.counts[start + action].saturating_add(1);
    }
}

/// Collects `n` interactions from `env`, resetting after a terminal state or `max_steps` steps.
/// Episode `i` resets with `seed / i`; action choices draw from `seed / "explore"`. A box
/// action space is explored uniformly (each component drawn from its interval; the actions go
/// to [`InteractionDatabase::continuous_actions`]). A task that cannot be explored so is a
/// [`LearnError::Environment`].
pub fn collect(
    env: &mut dyn Environment,
    n: usize,
    max_steps: usize,
    explorer: &Explorer<'_>,
    seed: Seed,
    db: &mut InteractionDatabase,
) -> Result<(), LearnError> {
    let task_error = LearnError::Environment;
    let space = env.action_space();
    let n_actions = match &space {
        Space::Discrete(0) => return Err(task_error("the action space is empty".into())),
        Space::Discrete(n) => *n,
        Space::Box { low, high } => {
            if !matches!(explorer, Explorer::Uniform) {
                return Err(task_error(
                    "a box action space is explored with uniform draws only".into(),
                ));
            }
            if low.is_empty()
                || low.len() != high.len()
                || low
                    .iter()
                    .zip(high)
                    .any(|(l, h)| l.is_nan() || h.is_nan() || l > h)
            {
                return Err(task_error(format!("the action box {space:?} is empty")));
            }
            1
        }
        Space::Image { .. } => {
            return Err(task_error("the action space is a set of images".into()));
        }
    };
    let mut rng = seed.child("explore").rng();
    let mut tries = Tries::of(db, n_actions);
    let mut collected = 0;
    while collected < n {
        let episode = db.episodes;
        db.episodes += 1;
        let mut observation = env.reset(seed.child(episode));
        let mut percept = db.intern(observation.clone());
        for _ in 0..max_steps {
            let (action, taken) = match (explorer, &space) {
                (_, Space::Box { .. }) => match crate::env::sample_action(&space, &mut rng) {
                    Some(Action::Continuous(a)) => (0, Action::Continuous(a)),
                    _ => return Err(task_error(format!("cannot draw from {space:?}"))),
                },
                (Explorer::EpsilonGreedy { epsilon, policy }, _) if !rng.random_bool(*epsilon) => {
                    let a = policy(&observation).min(n_actions - 1);
                    (a, Action::Discrete(a))
                }
                (Explorer::Balanced, _) => {
                    let row = tries.row(percept);
                    let fewest = row.iter().copied().min().unwrap_or(0);
                    let least: Vec<usize> = (0..n_actions).filter(|&a| row[a] == fewest).collect();
                    let a = least[rng.random_range(0..least.len())];
                    (a, Action::Discrete(a))
                }
                _ => {
                    let a = rng.random_range(0..n_actions);
                    (a, Action::Discrete(a))
                }
            };
            tries.add(percept, action);
            let step = env
                .step(&taken)
                .map_err(|e| task_error(format!("episode {episode}: {e}")))?;
            if !step.reward.is_finite() {
                return Err(task_error(format!(
                    "episode {episode}: the task returned reward {}",
                    step.reward
                )));
            }
            let next = db.intern(step.observation.clone());
            db.interactions.push(PerceptInteraction {
                percept,
                action,
                reward: step.reward,
                next_percept: next,
                terminal: step.terminated,
            });
            if let Action::Continuous(a) = taken {
                db.continuous_actions.push(a);
            }
            collected += 1;
            observation = step.observation;
            percept = next;
            if step.terminated || step.truncated || collected >= n {
                break;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Gridworld, GridworldParams};

    fn tries_per_percept(db: &InteractionDatabase, n_actions: usize) -> Vec<Vec<u32>> {
        let mut counts = vec![vec![0u32; n_actions]; db.percepts.len()];
        for it in &db.interactions {
            counts[it.percept as usize][it.action] += 1;
        }
        counts
    }

    fn gridworld() -> Gridworld {
        GridworldParams {
            layout: "#######\n#S....#\n#.##..#\n#....G#\n#######\n".into(),
            start_anywhere: true,
            ..Default::default()
        }
        .build()
        .unwrap()
    }

    #[test]
    fn balanced_exploration_tries_every_action_of_a_view_before_repeating_one() {
        let mut db = InteractionDatabase::default();
        collect(
            &mut gridworld(),
            400,
            20,
            &Explorer::Balanced,
            Seed(7),
            &mut db,
        )
        .unwrap();
        let counts = tries_per_percept(&db, 4);
        for (percept, row) in counts.iter().enumerate() {
            let (fewest, most) = (row.iter().min().unwrap(), row.iter().max().unwrap());
            // The goal is entered, never left: it has no tries at all.
            assert!(most - fewest <= 1, "percept {percept}: tries {row:?}");
        }
        // Uniform draws from the same seed leave some pair of a visited view untried or
        // unbalanced: balanced wandering is what makes the difference.
        let mut uniform = InteractionDatabase::default();
        collect(
            &mut gridworld(),
            400,
            20,
            &Explorer::Uniform,
            Seed(7),
            &mut uniform,
        )
        .unwrap();
        let spread = tries_per_percept(&uniform, 4)
            .iter()
            .map(|row| row.iter().max().unwrap() - row.iter().min().unwrap())
            .max()
            .unwrap();
        assert!(spread > 1, "uniform tries are as balanced as balanced ones");
    }

    #[test]
    fn balanced_exploration_continues_the_balance_of_a_database_it_extends() {
        let mut db = InteractionDatabase::default();
        collect(
            &mut gridworld(),
            150,
            20,
            &Explorer::Uniform,
            Seed(3),
            &mut db,
        )
        .unwrap();
        collect(
            &mut gridworld(),
            400,
            20,
            &Explorer::Balanced,
            Seed(4),
            &mut db,
        )
        .unwrap();
        let counts = tries_per_percept(&db, 4);
        // 550 tries over the 13 non-goal cells: every action of every cell is tried, and the
        // uniform start's imbalance is evened out to within one try where the walk allowed.
        assert!(
            counts
                .iter()
                .filter(|row| row.iter().any(|&c| c > 0))
                .all(|row| row.iter().all(|&c| c > 0)),
            "{counts:?}"
        );
    }
}
