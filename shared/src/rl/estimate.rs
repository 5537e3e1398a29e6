//! Model-based RL: a finite MDP estimated from a batch of interactions, and Bellman residuals.

use super::RlError;
use super::mdp::{FiniteMdp, Next, QTable};
use serde::{Deserialize, Serialize};

/// One interaction ⟨s, a, r, s'⟩ over finite states, with whether s' ended the episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interaction {
    /// s_t.
    pub state: usize,
    /// a_t.
    pub action: usize,
    /// r_{t+1}.
    pub reward: f64,
    /// s_{t+1} (ignored for the value when `terminal`).
    pub next_state: usize,
    /// Whether the episode terminated at s_{t+1} (not merely truncated by a step cap).
    pub terminal: bool,
}

/// How an estimated MDP treats (state, action) pairs that no interaction tried.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum UnvisitedPairs {
    /// The action is unavailable in that state: never chosen; a state with no tried action has
    /// value 0. The safe choice when rewards can be negative.
    Unavailable,
    /// The pair is assumed to end the episode with this reward, so Q(s, a) = value. With
    /// non-negative sparse rewards, 0 is the thesis's usual choice.
    Value(f64),
}

/// An MDP estimated by frequencies, with the visit count of every (state, action).
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatedMdp {
    /// T̂ and R̂ as frequencies and means.
    pub mdp: FiniteMdp,
    /// n(s, a), row-major `[state * n_actions + action]`.
    pub visits: Vec<u64>,
}

fn check_interaction(
    index: usize,
    it: &Interaction,
    n_states: usize,
    n_actions: usize,
) -> Result<(), RlError> {
    let bad = |message: String| RlError::InvalidInteraction { index, message };
    if it.state >= n_states || it.next_state >= n_states {
        return Err(bad(format!(
            "state {} → {} is outside the {n_states} states",
            it.state, it.next_state
        )));
    }
    if it.action >= n_actions {
        return Err(bad(format!(
            "action {} is outside the {n_actions} actions",
            it.action
        )));
    }
    if !it.reward.is_finite() {
        return Err(bad(format!("reward is {}", it.reward)));
    }
    Ok(())
}

/// Estimates T(s, a, s') = n(s, a, s') / n(s, a) and R(s, a) = mean reward, terminal outcomes
/// counting as mass that leads to value 0. Unvisited pairs follow `unvisited`.
pub fn estimate_mdp(
    n_states: usize,
    n_actions: usize,
    discount: f64,
    interactions: &[Interaction],
    unvisited: UnvisitedPairs,
) -> Result<EstimatedMdp, RlError> {
    let mut mdp = FiniteMdp::new(n_states, n_actions, discount)?;
    let pairs = n_states * n_actions;
    let mut visits = vec![0u64; pairs];
    let mut reward_sums = vec![0.0f64; pairs];
    let mut terminal_counts = vec![0u64; pairs];
    let mut next_counts: Vec<Vec<(usize, u64)>> = vec![Vec::new(); pairs];
    for (index, it) in interactions.iter().enumerate() {
        check_interaction(index, it, n_states, n_actions)?;
        let i = it.state * n_actions + it.action;
        visits[i] += 1;
        reward_sums[i] += it.reward;
        if it.terminal {
            terminal_counts[i] += 1;
        } else {
            match next_counts[i].iter_mut().find(|(s, _)| *s == it.next_state) {
                Some(entry) => entry.1 += 1,
                None => next_counts[i].push((it.next_state, 1)),
            }
        }
    }
    for s in 0..n_states {
        for a in 0..n_actions {
            let i = s * n_actions + a;
            let n = visits[i];
            if n == 0 {
                if let UnvisitedPairs::Value(value) = unvisited {
                    mdp.set(s, a, value, &[(Next::Terminal, 1.0)])?;
                }
                continue;
            }
            let total = n as f64;
            let mut outcomes: Vec<(Next, f64)> = next_counts[i]
                .iter()
                .map(|&(t, c)| (Next::State(t), c as f64 / total))
                .collect();
            if terminal_counts[i] > 0 {
                outcomes.push((Next::Terminal, terminal_counts[i] as f64 / total));
            }
            mdp.set(s, a, reward_sums[i] / total, &outcomes)?;
        }
    }
    Ok(EstimatedMdp { mdp, visits })
}

/// The Bellman residual of each interaction under `q`:
/// Δ = r + γ·max_a' Q(s', a') − Q(s, a), without the bootstrap term when s' is terminal.
pub fn bellman_residuals(
    q: &QTable,
    discount: f64,
    interactions: &[Interaction],
) -> Result<Vec<f64>, RlError> {
    interactions
        .iter()
        .enumerate()
        .map(|(index, it)| {
            check_interaction(index, it, q.n_states(), q.n_actions())?;
            let future = if it.terminal {
                0.0
            } else {
                discount * q.max(it.next_state)
            };
            Ok(it.reward + future - q.get(it.state, it.action))
        })
        .collect()
}
