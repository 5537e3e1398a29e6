//! Reinforcement learning on finite MDPs (thesis ch. 2).
//!
//! - [`FiniteMdp`]: states, actions, transition probabilities, rewards and a discount; an action
//!   may be *unavailable* in a state (used for never-tried pairs of an estimated MDP).
//! - [`value_iteration`] and [`policy_iteration`] (with exact policy evaluation) solve one.
//! - [`estimate_mdp`] builds one from a batch of [`Interaction`]s by frequencies (model-based RL).
//! - [`bellman_residuals`] gives each interaction's temporal difference under a [`QTable`].
//! - [`q_learning`] learns a [`QTable`] online from an [`crate::env::Environment`].

mod estimate;
mod mdp;
mod qlearning;
mod solve;

pub use estimate::{EstimatedMdp, Interaction, UnvisitedPairs, bellman_residuals, estimate_mdp};
pub use mdp::{FiniteMdp, Next, QTable, StateAction};
pub use qlearning::{
    EpisodeSummary, Exploration, QLearningParams, QLearningRun, StepSize, q_learning,
};
pub use solve::{Solution, SolveOptions, policy_evaluation, policy_iteration, value_iteration};

/// Errors of the RL core: malformed models, bad interaction data, non-convergence. (The
/// learning loops' own errors are [`crate::learn_error::LearnError`].)
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RlError {
    /// A model or parameter is malformed.
    #[error("invalid MDP: {0}")]
    InvalidMdp(String),
    /// An interaction of a batch is unusable.
    #[error("interaction {index}: {message}")]
    InvalidInteraction {
        /// Position of the interaction in its batch.
        index: usize,
        /// What is wrong with it.
        message: String,
    },
    /// An iterative solver did not reach its tolerance.
    #[error("{method} did not converge within {iterations} iterations (last change {change:e})")]
    NotConverged {
        /// Which solver.
        method: &'static str,
        /// Iterations performed.
        iterations: usize,
        /// Sup-norm of the last change.
        change: f64,
    },
}

#[cfg(test)]
mod tests;
