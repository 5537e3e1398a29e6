//! What the RLVC and RLJC drivers share: both learners refine a classifier stage by stage, so
//! their drivers count stages, evaluate each stage's policy on the way when the job asks, take
//! the final policy's outcomes, and write the same files about the stages. Each driver keeps
//! what is its learner's own: its figures, its maps and its report's other keys.

use super::evaluation::{self, Evaluator, Learning};
use super::progress::{Plan, Reporting, Total};
use crate::run_dir::RunDir;
use serde::Serialize;
use std::fmt::Write as _;
use std::time::Instant;
use vcp_core::env::{EpisodeOutcome, EvaluationReport};
use vcp_core::exec::{ExecError, Executor};
use vcp_core::learn_error::LearnError;
use vcp_core::policy::Policy;
use vcp_core::rlvc::{Run, StopReason};

/// What a refinement driver counts: stages 0 to `max_stages`, fewer once no split is left to
/// make.
pub fn plan(what: &'static str, max_stages: usize) -> Plan {
    Plan {
        what,
        unit: "stages",
        total: Total::AtMost(max_stages as u64 + 1),
    }
}

/// A refinement learner as its driver runs it, with models `M` and stage reports `R`.
pub struct Learner<M, R> {
    /// The progress bar's plan ([`plan`]).
    plan: Plan,
    /// The policy of a stage's model.
    policy: fn(&M) -> Policy,
    /// A stage's progress line, given `", success N%"` when the stage was evaluated.
    stage_line: fn(&R, &str) -> String,
}

impl<M, R> Learner<M, R> {
    /// A learner counting `plan`'s stages, whose models act as `policy` and whose stages the
    /// bar shows as `stage_line`.
    pub fn new(plan: Plan, policy: fn(&M) -> Policy, stage_line: fn(&R, &str) -> String) -> Self {
        Learner {
            plan,
            policy,
            stage_line,
        }
    }
}

/// A refinement run, learned and evaluated.
pub struct Staged<'a, E: Executor, M, R> {
    /// What the learner returned.
    pub run: Run<M, R>,
    /// The wall time of learning, with the evaluations on the way.
    pub learning_seconds: f64,
    /// Each stage's policy on the evaluation episodes, when `[evaluation] during_learning`.
    pub stage_evaluations: Vec<EvaluationReport>,
    /// The final policy's outcomes on those episodes.
    pub outcomes: Vec<EpisodeOutcome>,
    /// When the final evaluation began.
    pub evaluation_started: Instant,
    /// The evaluator, for the driver's further figures (held-out views, J).
    pub evaluator: Evaluator<'a, E>,
}

impl<'a, E: Executor, M, R> Staged<'a, E, M, R> {
    /// Runs `learn` (handed the observer of its stages) under `learner`'s progress bar, each
    /// stage's policy scored by `evaluator` on the way when the job asks, then evaluates the
    /// final model, reusing the last stage's outcomes when that stage was evaluated: its model
    /// is the final one.
    pub fn learn(
        evaluator: Evaluator<'a, E>,
        learner: Learner<M, R>,
        reporting: &Reporting,
        learn: impl FnOnce(
            &mut dyn FnMut(&R, &M) -> Result<(), ExecError>,
        ) -> Result<Run<M, R>, LearnError>,
    ) -> anyhow::Result<Self> {
        let mut learning = Learning::start(&learner.plan, reporting, evaluator);
        let run = {
            let mut observer = learning.observer("success", learner.policy, learner.stage_line);
            learn(&mut observer)?
        };
        let (mut evaluator, learning_seconds) =
            learning.finish(format!("stopped: {}", run.stopped));
        let evaluation_started = Instant::now();
        let stage_evaluations = evaluator.reports_on_the_way();
        let outcomes = evaluator
            .final_outcomes_reusing_the_last((learner.policy)(&run.model), reporting.terminal)?;
        Ok(Staged {
            run,
            learning_seconds,
            stage_evaluations,
            outcomes,
            evaluation_started,
            evaluator,
        })
    }

    /// The keys of `report.json` about the stages.
    pub fn report(&self) -> StagesReport<'_, R> {
        StagesReport {
            stages: &self.run.stages,
            stage_evaluations: &self.stage_evaluations,
            stopped: &self.run.stopped,
            interactions: self.run.interactions_collected,
            learning_seconds: self.learning_seconds,
        }
    }

    /// `stages.csv`: the `columns` of [`Staged::run`]'s stages, each stage's `row` of them,
    /// then its evaluation's cells (blank where it was not evaluated).
    pub fn stages_csv(&self, columns: &str, row: impl Fn(&R) -> String) -> String {
        let mut out = format!("{columns},{}\n", evaluation::CSV_COLUMNS);
        for (k, stage) in self.run.stages.iter().enumerate() {
            let cells = evaluation::csv_cells(self.stage_evaluations.get(k));
            let _ = writeln!(out, "{},{cells}", row(stage));
        }
        out
    }
}

/// The keys of a refinement job's `report.json` about its stages.
#[derive(Serialize)]
pub struct StagesReport<'a, R> {
    /// Every stage's report.
    pub stages: &'a [R],
    /// The policy of every stage on the job's evaluation episodes, when `[evaluation]
    /// during_learning`; the last one is `evaluation`.
    pub stage_evaluations: &'a [EvaluationReport],
    /// Why refinement ended.
    pub stopped: &'a StopReason,
    /// Interactions collected in all.
    pub interactions: usize,
    /// The wall time of learning.
    pub learning_seconds: f64,
}

/// Writes a refinement learner's `model.json`, `report.json`, `report.txt` (`summary`) and
/// `stages.csv`.
pub fn write_files(
    dir: &RunDir,
    model_file: &impl Serialize,
    report: &impl Serialize,
    summary: &str,
    stages_csv: &str,
) -> anyhow::Result<()> {
    dir.write("model.json", &serde_json::to_vec_pretty(model_file)?)?;
    dir.write("report.json", &serde_json::to_vec_pretty(report)?)?;
    dir.write("report.txt", format!("{summary}\n").as_bytes())?;
    dir.write("stages.csv", stages_csv.as_bytes())
}
