//! The evaluation of a learner's policies on its way (`[evaluation] during_learning`) and at
//! the end, shared by the RLVC and V-API drivers.

use super::progress::Progress;
use std::fmt::Write as _;
use vcp_core::env::{
    EpisodeOutcome, EvaluationParams, EvaluationReport, TaskSpec, evaluate_policy,
};
use vcp_core::exec::{ExecError, Executor, Shared};
use vcp_core::policy::Policy;
use vcp_core::seed::Seed;

/// Evaluates policies on the final evaluation's episodes (the same seed every time), so that a
/// final policy already evaluated on the way is not run twice, and a learning curve's point is
/// the very evaluation it stands for.
pub struct Evaluator<'a, E: Executor> {
    executor: &'a E,
    /// Shared by every evaluation of the run: encoded once.
    task: Shared<TaskSpec>,
    params: &'a EvaluationParams,
    seed: Seed,
    /// The outcomes of every policy evaluated on the way, in order.
    on_the_way: Vec<Vec<EpisodeOutcome>>,
}

impl<'a, E: Executor> Evaluator<'a, E> {
    /// An evaluator of `params.episodes` episodes of `task`, drawn from `seed`.
    pub fn new(
        executor: &'a E,
        task: &'a TaskSpec,
        params: &'a EvaluationParams,
        seed: Seed,
    ) -> Self {
        Evaluator {
            executor,
            task: Shared::from(task.clone()),
            params,
            seed,
            on_the_way: Vec::new(),
        }
    }

    /// Evaluates one policy on the way if the job asks for it (`during_learning`), and returns
    /// the text its progress line gets: `", {label} {success}%"`, or nothing.
    pub fn on_the_way(
        &mut self,
        policy: impl FnOnce() -> Policy,
        label: &str,
    ) -> Result<String, ExecError> {
        if !self.params.during_learning {
            return Ok(String::new());
        }
        let outcomes = evaluate_policy(
            self.executor,
            self.task.clone(),
            policy(),
            self.params,
            self.seed,
        )?;
        let success = EvaluationReport::from_outcomes(&outcomes).success_rate;
        self.on_the_way.push(outcomes);
        Ok(format!(", {label} {:.0}%", success * 100.0))
    }

    /// The report of every policy evaluated on the way, in order.
    pub fn reports_on_the_way(&self) -> Vec<EvaluationReport> {
        self.on_the_way
            .iter()
            .map(|outcomes| EvaluationReport::from_outcomes(outcomes))
            .collect()
    }

    /// The final policy's outcomes: those of the `already`-th policy evaluated on the way when
    /// it is the final one and was evaluated, otherwise a new evaluation (with a spinner on a
    /// terminal).
    pub fn final_outcomes(
        mut self,
        already: Option<usize>,
        policy: Policy,
        terminal: bool,
    ) -> anyhow::Result<Vec<EpisodeOutcome>> {
        if let Some(outcomes) = already.filter(|&k| k < self.on_the_way.len()) {
            return Ok(self.on_the_way.swap_remove(outcomes));
        }
        let evaluating = Progress::evaluating(terminal, self.params.episodes);
        let outcomes = evaluate_policy(
            self.executor,
            self.task.clone(),
            policy,
            self.params,
            self.seed,
        )?;
        evaluating.clear();
        Ok(outcomes)
    }
}

/// The header of the evaluation columns that end `stages.csv` and `iterations.csv`.
pub const CSV_COLUMNS: &str = "evaluation_success,evaluation_mean_steps,evaluation_optimal_steps";

/// The cells of those columns for one row: blank where the row's policy was not evaluated (or
/// no episode succeeded, for the step counts).
pub fn csv_cells(evaluation: Option<&EvaluationReport>) -> String {
    let mut cells = csv_cell(evaluation.map(|e| e.success_rate));
    let _ = write!(
        cells,
        ",{},{}",
        csv_cell(evaluation.and_then(|e| e.mean_steps)),
        csv_cell(evaluation.and_then(|e| e.mean_optimal_steps))
    );
    cells
}

/// A CSV cell of a figure that may be missing: blank then.
pub fn csv_cell(value: Option<f64>) -> String {
    value.map_or(String::new(), |v| v.to_string())
}
