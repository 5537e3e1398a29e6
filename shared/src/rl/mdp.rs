//! The finite MDP type and tabular state-action values.

use super::RlError;
use serde::{Deserialize, Serialize};

/// Where a transition leads: another state, or the end of the episode (value 0 afterwards).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Next {
    /// A state of the MDP.
    State(usize),
    /// An absorbing terminal outcome.
    Terminal,
}

/// What happens when an action is taken in a state: an expected reward and a distribution over
/// next states, the rest of the mass (`terminal`) ending the episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateAction {
    /// Expected immediate reward R(s, a).
    pub reward: f64,
    /// Sparse T(s, a, ·) over states: (next state, probability), probabilities > 0.
    pub outcomes: Vec<(usize, f64)>,
    /// Probability that the episode ends.
    pub terminal: f64,
}

/// A finite Markov decision process ⟨S, A, T, R⟩ with discount γ.
///
/// States are `0..n_states`, actions `0..n_actions`. An action is either defined in a state (a
/// [`StateAction`]) or unavailable there; a state with no available action has value 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FiniteMdp {
    n_states: usize,
    n_actions: usize,
    discount: f64,
    /// Row-major `[state * n_actions + action]`.
    table: Vec<Option<StateAction>>,
}

impl FiniteMdp {
    /// An MDP with every action unavailable everywhere; fill it with [`FiniteMdp::set`].
    pub fn new(n_states: usize, n_actions: usize, discount: f64) -> Result<Self, RlError> {
        if n_actions == 0 {
            return Err(RlError::InvalidMdp(
                "an MDP needs at least one action".into(),
            ));
        }
        if !(0.0..1.0).contains(&discount) {
            return Err(RlError::InvalidMdp(format!(
                "discount must be in [0, 1), got {discount}"
            )));
        }
        Ok(FiniteMdp {
            n_states,
            n_actions,
            discount,
            table: vec![None; n_states * n_actions],
        })
    }

    /// Defines action `action` in `state`: expected reward and outcome probabilities, which
    /// must be non-negative and sum to 1 (within 1e-9). Repeated next states are merged.
    pub fn set(
        &mut self,
        state: usize,
        action: usize,
        reward: f64,
        outcomes: &[(Next, f64)],
    ) -> Result<(), RlError> {
        self.check_pair(state, action)?;
        if !reward.is_finite() {
            return Err(RlError::InvalidMdp(format!(
                "reward of state {state} action {action} is {reward}"
            )));
        }
        let mut merged: Vec<(usize, f64)> = Vec::new();
        let mut terminal = 0.0;
        let mut total = 0.0;
        for &(next, p) in outcomes {
            if !(p.is_finite() && p >= 0.0) {
                return Err(RlError::InvalidMdp(format!(
                    "probability {p} in state {state} action {action}"
                )));
            }
            total += p;
            match next {
                Next::Terminal => terminal += p,
                Next::State(s) if s >= self.n_states => {
                    return Err(RlError::InvalidMdp(format!(
                        "state {state} action {action} leads to state {s}, but there are {} states",
                        self.n_states
                    )));
                }
                Next::State(s) => match merged.iter_mut().find(|(t, _)| *t == s) {
                    Some(entry) => entry.1 += p,
                    None => merged.push((s, p)),
                },
            }
        }
        if (total - 1.0).abs() > 1e-9 {
            return Err(RlError::InvalidMdp(format!(
                "probabilities of state {state} action {action} sum to {total}, not 1"
            )));
        }
        merged.retain(|&(_, p)| p > 0.0);
        merged.sort_by_key(|&(s, _)| s);
        self.table[state * self.n_actions + action] = Some(StateAction {
            reward,
            outcomes: merged,
            terminal,
        });
        Ok(())
    }

    fn check_pair(&self, state: usize, action: usize) -> Result<(), RlError> {
        if state >= self.n_states || action >= self.n_actions {
            return Err(RlError::InvalidMdp(format!(
                "(state {state}, action {action}) is outside {} states × {} actions",
                self.n_states, self.n_actions
            )));
        }
        Ok(())
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.n_states
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// The discount factor γ.
    pub fn discount(&self) -> f64 {
        self.discount
    }

    /// The dynamics of `action` in `state`, or `None` if it is unavailable there.
    pub fn get(&self, state: usize, action: usize) -> Option<&StateAction> {
        self.table
            .get(state * self.n_actions + action)
            .and_then(Option::as_ref)
    }

    /// Q(s, a) = R(s, a) + γ Σ T(s, a, s') V(s') for an available pair.
    pub(crate) fn backup(&self, sa: &StateAction, values: &[f64]) -> f64 {
        let future: f64 = sa.outcomes.iter().map(|&(s, p)| p * values[s]).sum();
        sa.reward + self.discount * future
    }

    /// The state-action values implied by state values `values`.
    pub fn q_from_values(&self, values: &[f64]) -> QTable {
        let mut q = QTable::new(self.n_states, self.n_actions, 0.0);
        for s in 0..self.n_states {
            for a in 0..self.n_actions {
                match self.get(s, a) {
                    Some(sa) => q.set(s, a, self.backup(sa, values)),
                    None => q.disable(s, a),
                }
            }
        }
        q
    }
}

/// Tabular state-action values, with a mask of the actions available in each state.
///
/// Greedy choices break ties towards the lowest action index, so runs are reproducible. A table
/// read from a file or the wire is checked to hold `n_states × n_actions` entries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "QTableFields")]
pub struct QTable {
    n_states: usize,
    n_actions: usize,
    values: Vec<f64>,
    available: Vec<bool>,
}

/// [`QTable`] as serialised, before its shape is checked.
#[derive(Deserialize)]
struct QTableFields {
    n_states: usize,
    n_actions: usize,
    values: Vec<f64>,
    available: Vec<bool>,
}

impl TryFrom<QTableFields> for QTable {
    type Error = String;
    fn try_from(q: QTableFields) -> Result<QTable, String> {
        let entries = q.n_states.checked_mul(q.n_actions);
        if entries != Some(q.values.len()) || entries != Some(q.available.len()) {
            return Err(format!(
                "a Q table of {} states × {} actions needs that many values and availabilities, \
                 but has {} values and {} availabilities",
                q.n_states,
                q.n_actions,
                q.values.len(),
                q.available.len()
            ));
        }
        Ok(QTable {
            n_states: q.n_states,
            n_actions: q.n_actions,
            values: q.values,
            available: q.available,
        })
    }
}

impl QTable {
    /// A table with every value `initial` and every action available.
    pub fn new(n_states: usize, n_actions: usize, initial: f64) -> Self {
        QTable {
            n_states,
            n_actions,
            values: vec![initial; n_states * n_actions],
            available: vec![true; n_states * n_actions],
        }
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.n_states
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// Q(s, a); 0 for an unavailable pair.
    pub fn get(&self, state: usize, action: usize) -> f64 {
        self.values[state * self.n_actions + action]
    }

    /// Sets Q(s, a).
    pub fn set(&mut self, state: usize, action: usize, value: f64) {
        self.values[state * self.n_actions + action] = value;
    }

    /// Marks (s, a) as unavailable: never chosen, value 0.
    pub fn disable(&mut self, state: usize, action: usize) {
        let i = state * self.n_actions + action;
        self.available[i] = false;
        self.values[i] = 0.0;
    }

    /// Whether `action` may be chosen in `state`.
    pub fn is_available(&self, state: usize, action: usize) -> bool {
        self.available[state * self.n_actions + action]
    }

    /// The values of one state, one per action.
    pub fn row(&self, state: usize) -> &[f64] {
        &self.values[state * self.n_actions..(state + 1) * self.n_actions]
    }

    /// The greedy action (lowest index among ties), or `None` if no action is available.
    pub fn greedy(&self, state: usize) -> Option<usize> {
        let mut best: Option<(usize, f64)> = None;
        for (a, &v) in self.row(state).iter().enumerate() {
            if !self.is_available(state, a) {
                continue;
            }
            if best.is_none_or(|(_, bv)| v > bv) {
                best = Some((a, v));
            }
        }
        best.map(|(a, _)| a)
    }

    /// max_a Q(s, a) over available actions; 0 if none is available.
    pub fn max(&self, state: usize) -> f64 {
        self.greedy(state).map_or(0.0, |a| self.get(state, a))
    }

    /// The greedy policy of every state.
    pub fn greedy_policy(&self) -> Vec<Option<usize>> {
        (0..self.n_states).map(|s| self.greedy(s)).collect()
    }
}
