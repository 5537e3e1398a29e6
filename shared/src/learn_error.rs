//! Why a learning loop (Q-learning, RLVC, V-API) stopped without a model.
//!
//! The loops meet four kinds of failure that a user tells apart: a parameter out of range and a
//! task that cannot be learned from are the user's input to fix; a model that cannot be built
//! and an executor that cannot run the loop's tasks are not.

use crate::exec::ExecError;
use crate::param_error::ParamError;

/// Errors of the learning loops.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    /// A learner's parameter is out of its range; its key is the full dotted path, as in a job
    /// file: `rlvc.discount`.
    #[error(transparent)]
    InvalidParameter(ParamError),
    /// The task cannot be learned from: it cannot be built, its spaces or observations do not
    /// fit the learner, or it returned something unusable (a reward that is not a number).
    #[error("the task cannot be learned from: {0}")]
    Environment(String),
    /// What was learned does not make a model: an estimated MDP that does not solve, a forest
    /// or approximator that cannot be assembled.
    #[error("the learned model cannot be built: {0}")]
    Model(String),
    /// A buffer sized from the collected data could not be allocated: a machine with more
    /// memory may succeed.
    #[error(transparent)]
    OutOfMemory(#[from] crate::limits::OutOfMemory),
    /// The executor could not run the loop's tasks.
    #[error(transparent)]
    Executor(#[from] ExecError),
}

impl LearnError {
    /// A parameter of `section` (the job file's table, `rlvc`) out of range, from its
    /// `validate()`.
    pub fn parameter(section: &str, invalid: ParamError) -> LearnError {
        LearnError::InvalidParameter(invalid.within(section))
    }

    /// Whether the user's input is at fault (a parameter, the task), not vcp or the machine.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            LearnError::InvalidParameter(_) | LearnError::Environment(_)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_kind_says_what_failed_and_only_the_executor_says_unavailable() {
        let parameter =
            LearnError::parameter("vapi", ParamError::new("discount", "a number in [0, 1)"));
        assert_eq!(
            parameter.to_string(),
            "`vapi.discount` is invalid: expected a number in [0, 1)"
        );
        let environment = LearnError::Environment("episode 0: the task returned reward NaN".into());
        assert_eq!(
            environment.to_string(),
            "the task cannot be learned from: episode 0: the task returned reward NaN"
        );
        let model = LearnError::Model("value iteration did not converge".into());
        assert_eq!(
            model.to_string(),
            "the learned model cannot be built: value iteration did not converge"
        );
        for error in [&parameter, &environment, &model] {
            assert!(!error.to_string().contains("unavailable"), "{error}");
        }
        let executor = LearnError::from(ExecError::Unavailable("no worker".into()));
        assert_eq!(executor.to_string(), "executor unavailable: no worker");
    }

    #[test]
    fn parameters_and_tasks_are_bad_input_models_memory_and_executors_are_not() {
        assert!(
            LearnError::parameter("rlvc", ParamError::new("alpha", "in (0, 1)")).is_bad_input()
        );
        assert!(LearnError::Environment("no discrete actions".into()).is_bad_input());
        assert!(!LearnError::Model("no backup ran".into()).is_bad_input());
        let memory = LearnError::from(crate::limits::OutOfMemory {
            what: "the learning set".into(),
            bytes: 3 << 30,
        });
        assert_eq!(
            memory.to_string(),
            "cannot allocate 3.0 GiB for the learning set: the machine is out of memory"
        );
        assert!(!memory.is_bad_input());
        assert!(!LearnError::from(ExecError::Unavailable("gone".into())).is_bad_input());
    }
}
