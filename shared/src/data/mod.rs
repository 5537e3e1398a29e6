//! Interaction databases: the percepts an agent saw (stored once each, by content hash) and the
//! interactions ⟨s, a, r, s', terminal⟩ between them.
//!
//! Collection explores with uniformly random actions or ε-greedily on a current policy; episodes
//! reset after a terminal state or a step cap, each from a seed derived from its index.

use crate::env::{Action, Environment, Observation, Space};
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
    /// Distinct observations, in order of first sight.
    pub percepts: Vec<Observation>,
    /// The content hash of each percept.
    pub hashes: Vec<[u8; 32]>,
    /// The interactions.
    pub interactions: Vec<PerceptInteraction>,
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
    /// Stores `observation` once and returns its id.
    pub fn intern(&mut self, observation: Observation) -> PerceptId {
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

/// How actions are chosen while collecting.
pub enum Explorer<'a> {
    /// Uniformly random actions.
    Uniform,
    /// With probability `epsilon` a random action, otherwise `policy`'s.
    EpsilonGreedy {
        /// Exploration rate.
        epsilon: f64,
        /// The current policy.
        policy: &'a dyn Fn(&Observation) -> usize,
    },
}

/// Collects `n` interactions from `env` (discrete actions), resetting after a terminal state or
/// `max_steps` steps. Episode `i` resets with `seed / i`; action choices draw from
/// `seed / "explore"`.
pub fn collect(
    env: &mut dyn Environment,
    n: usize,
    max_steps: usize,
    explorer: &Explorer<'_>,
    seed: Seed,
    db: &mut InteractionDatabase,
) -> Result<(), String> {
    let Space::Discrete(n_actions) = env.action_space() else {
        return Err("collecting interactions needs a discrete action space".into());
    };
    if n_actions == 0 {
        return Err("the action space is empty".into());
    }
    let mut rng = seed.child("explore").rng();
    let mut collected = 0;
    while collected < n {
        let episode = db.episodes;
        db.episodes += 1;
        let mut observation = env.reset(seed.child(episode));
        let mut percept = db.intern(observation.clone());
        for _ in 0..max_steps {
            let action = match explorer {
                Explorer::EpsilonGreedy { epsilon, policy } if !rng.random_bool(*epsilon) => {
                    policy(&observation).min(n_actions - 1)
                }
                _ => rng.random_range(0..n_actions),
            };
            let step = env
                .step(&Action::Discrete(action))
                .map_err(|e| format!("episode {episode}: {e}"))?;
            if !step.reward.is_finite() {
                return Err(format!(
                    "episode {episode}: the task returned reward {}",
                    step.reward
                ));
            }
            let next = db.intern(step.observation.clone());
            db.interactions.push(PerceptInteraction {
                percept,
                action,
                reward: step.reward,
                next_percept: next,
                terminal: step.terminated,
            });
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
