//! Value iteration and policy iteration (thesis §2.2.4–2.2.5).

use super::RlError;
use super::mdp::{FiniteMdp, QTable};

/// Stopping rules of the iterative solvers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveOptions {
    /// Stop when the sup-norm change of V between two sweeps falls below this.
    pub tolerance: f64,
    /// Give up (with [`RlError::NotConverged`]) after this many sweeps or improvements.
    pub max_iterations: usize,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            tolerance: 1e-12,
            max_iterations: 1_000_000,
        }
    }
}

/// An optimal (or evaluated) value function with its greedy policy.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// V(s).
    pub values: Vec<f64>,
    /// Q(s, a), unavailable pairs masked.
    pub q: QTable,
    /// The greedy action of each state (`None` where no action is available).
    pub policy: Vec<Option<usize>>,
    /// Sweeps (value iteration) or improvement steps (policy iteration) performed.
    pub iterations: usize,
}

/// Value iteration: V ← max_a [R + γ T V] until the change is below the tolerance.
///
/// With change δ at the last sweep, the error of V is at most δ·γ/(1−γ).
pub fn value_iteration(mdp: &FiniteMdp, options: SolveOptions) -> Result<Solution, RlError> {
    let n = mdp.n_states();
    let mut values = vec![0.0; n];
    let mut next = vec![0.0; n];
    for iteration in 1..=options.max_iterations {
        let mut change: f64 = 0.0;
        for (s, slot) in next.iter_mut().enumerate() {
            let best = (0..mdp.n_actions())
                .filter_map(|a| mdp.get(s, a).map(|sa| mdp.backup(sa, &values)))
                .fold(None, |acc: Option<f64>, v| {
                    Some(acc.map_or(v, |b| b.max(v)))
                });
            *slot = best.unwrap_or(0.0);
            change = change.max((*slot - values[s]).abs());
        }
        std::mem::swap(&mut values, &mut next);
        if change < options.tolerance {
            let q = mdp.q_from_values(&values);
            let policy = q.greedy_policy();
            return Ok(Solution {
                values,
                q,
                policy,
                iterations: iteration,
            });
        }
        if iteration == options.max_iterations {
            return Err(RlError::NotConverged {
                method: "value iteration",
                iterations: iteration,
                change,
            });
        }
    }
    Err(RlError::NotConverged {
        method: "value iteration",
        iterations: 0,
        change: f64::INFINITY,
    })
}

/// Exact evaluation of a deterministic policy: solves (I − γ P_π) V = R_π by Gaussian
/// elimination with partial pivoting. States whose action is `None` have value 0.
pub fn policy_evaluation(mdp: &FiniteMdp, policy: &[Option<usize>]) -> Result<Vec<f64>, RlError> {
    let n = mdp.n_states();
    if policy.len() != n {
        return Err(RlError::InvalidMdp(format!(
            "policy has {} entries for {n} states",
            policy.len()
        )));
    }
    // Dense augmented matrix [A | b], row-major, n × (n + 1).
    let width = n + 1;
    let mut m = vec![0.0; n * width];
    for s in 0..n {
        m[s * width + s] = 1.0;
        let Some(a) = policy[s] else { continue };
        let sa = mdp.get(s, a).ok_or_else(|| {
            RlError::InvalidMdp(format!("policy picks unavailable action {a} in state {s}"))
        })?;
        for &(t, p) in &sa.outcomes {
            m[s * width + t] -= mdp.discount() * p;
        }
        m[s * width + n] = sa.reward;
    }
    for col in 0..n {
        let pivot = (col..n)
            .max_by(|&i, &j| {
                m[i * width + col]
                    .abs()
                    .total_cmp(&m[j * width + col].abs())
            })
            .unwrap_or(col);
        // I − γP is strictly diagonally dominant for γ < 1, so the pivot is never zero.
        if m[pivot * width + col].abs() < 1e-300 {
            return Err(RlError::InvalidMdp(
                "singular policy evaluation system".into(),
            ));
        }
        if pivot != col {
            for k in 0..width {
                m.swap(col * width + k, pivot * width + k);
            }
        }
        let diag = m[col * width + col];
        for row in col + 1..n {
            let factor = m[row * width + col] / diag;
            if factor == 0.0 {
                continue;
            }
            for k in col..width {
                m[row * width + k] -= factor * m[col * width + k];
            }
        }
    }
    let mut values = vec![0.0; n];
    for row in (0..n).rev() {
        let tail: f64 = (row + 1..n).map(|k| m[row * width + k] * values[k]).sum();
        values[row] = (m[row * width + n] - tail) / m[row * width + row];
    }
    Ok(values)
}

/// Policy iteration: exact evaluation, then greedy improvement, until the policy is stable.
///
/// The current action is kept unless another is better by more than 1e-12 (relative), which
/// prevents cycling between equally good policies.
pub fn policy_iteration(mdp: &FiniteMdp, options: SolveOptions) -> Result<Solution, RlError> {
    let n = mdp.n_states();
    let mut policy: Vec<Option<usize>> = (0..n)
        .map(|s| (0..mdp.n_actions()).find(|&a| mdp.get(s, a).is_some()))
        .collect();
    for iteration in 1..=options.max_iterations {
        let values = policy_evaluation(mdp, &policy)?;
        let q = mdp.q_from_values(&values);
        let mut stable = true;
        for (s, current) in policy.iter_mut().enumerate() {
            let (Some(a), Some(best)) = (*current, q.greedy(s)) else {
                continue;
            };
            let margin = 1e-12 * (1.0 + q.get(s, a).abs());
            if q.get(s, best) > q.get(s, a) + margin {
                *current = Some(best);
                stable = false;
            }
        }
        if stable {
            return Ok(Solution {
                values,
                q,
                policy,
                iterations: iteration,
            });
        }
    }
    Err(RlError::NotConverged {
        method: "policy iteration",
        iterations: options.max_iterations,
        change: f64::NAN,
    })
}
