//! The evaluation of a learner's policies on its way (`[evaluation] during_learning`) and at
//! the end, shared by the RLVC, RLJC and V-API drivers.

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
    /// The task showing views held out from learning, when it has some.
    test_views: Option<Shared<TaskSpec>>,
    params: &'a EvaluationParams,
    seed: Seed,
    /// The outcomes of every policy evaluated on the way, in order.
    on_the_way: Vec<Vec<EpisodeOutcome>>,
    /// The last policy evaluated on the way, so that a final policy equal to it is not run
    /// again.
    last_on_the_way: Option<Policy>,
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
            test_views: task.with_test_views().map(Shared::from),
            params,
            seed,
            on_the_way: Vec::new(),
            last_on_the_way: None,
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
        let policy = policy();
        let outcomes = evaluate_policy(
            self.executor,
            self.task.clone(),
            policy.clone(),
            self.params,
            self.seed,
        )?;
        let success = EvaluationReport::from_outcomes(&outcomes).success_rate;
        self.on_the_way.push(outcomes);
        self.last_on_the_way = Some(policy);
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
        &mut self,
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

    /// The final policy's outcomes, reusing those of the last policy evaluated on the way when
    /// it is the same (a learner whose last stage is its result).
    pub fn final_outcomes_reusing_the_last(
        &mut self,
        policy: Policy,
        terminal: bool,
    ) -> anyhow::Result<Vec<EpisodeOutcome>> {
        let already = (self.last_on_the_way.as_ref() == Some(&policy))
            .then(|| self.on_the_way.len().saturating_sub(1));
        self.final_outcomes(already, policy, terminal)
    }

    /// The final policy's outcomes on the views held out from learning, over the same episodes
    /// (the same starts), or `None` for a task without such views.
    pub fn test_view_outcomes(
        &self,
        policy: Policy,
        terminal: bool,
    ) -> anyhow::Result<Option<Vec<EpisodeOutcome>>> {
        let Some(task) = &self.test_views else {
            return Ok(None);
        };
        let evaluating = Progress::evaluating(terminal, self.params.episodes);
        let outcomes =
            evaluate_policy(self.executor, task.clone(), policy, self.params, self.seed)?;
        evaluating.clear();
        Ok(Some(outcomes))
    }
}

/// The line of `report.txt` for the evaluation on held-out views, when there was one.
pub fn test_views_line(test: Option<&EvaluationReport>) -> String {
    test.map_or(String::new(), |t| {
        format!(
            "\ntest views {} episodes on views held out from learning: {}",
            t.episodes,
            t.summary()
        )
    })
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
