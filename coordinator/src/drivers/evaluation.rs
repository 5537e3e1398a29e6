//! The evaluation of a learner's policies on its way (`[evaluation] during_learning`) and at
//! the end, shared by the RLVC, RLJC and V-API drivers.

use super::maps::{
    Maps, OptimalViews, Reading, campus_views_with_optimal_action, optimal_actions_line,
    optimal_views_line, write_maps,
};
use super::progress::{Plan, Progress, Reporting};
use crate::run_dir::RunDir;
use image::RgbImage;
use serde::Serialize;
use std::fmt::Write as _;
use std::time::Instant;
use vcp_core::env::{
    Action, EpisodeOutcome, EvaluationParams, EvaluationReport, GridScore, Observation, TaskSpec,
    evaluate_policy,
};
use vcp_core::exec::{ExecError, Executor, Shared, TaskError};
use vcp_core::policy::Policy;
use vcp_core::rlvc::ViewCheck;
use vcp_core::seed::Seed;

/// What a learner's driver keeps while its loop runs: the progress bar of its plan, the
/// evaluator that scores each stage's policy on the way, and the clock.
pub struct Learning<'a, E: Executor> {
    bar: Progress,
    evaluator: Evaluator<'a, E>,
    started: Instant,
}

impl<'a, E: Executor> Learning<'a, E> {
    /// Starts the clock and the bar of `plan`.
    pub fn start(plan: &Plan, reporting: &Reporting, evaluator: Evaluator<'a, E>) -> Self {
        Learning {
            bar: Progress::planned(plan, reporting),
            evaluator,
            started: Instant::now(),
        }
    }

    /// The observer a learning loop calls after every stage (or iteration) with its report
    /// and model: it evaluates the model's `policy` when the job asks, and shows
    /// `line(report, evaluated)`, where `evaluated` is `", {label} {success}%"` or nothing.
    pub fn observer<R, M>(
        &mut self,
        label: &'static str,
        policy: impl Fn(&M) -> Policy,
        line: impl Fn(&R, &str) -> String,
    ) -> impl FnMut(&R, &M) -> Result<(), ExecError> {
        move |report, model| {
            let evaluated = self.evaluator.on_the_way(|| policy(model), label)?;
            self.bar.step(line(report, &evaluated));
            Ok(())
        }
    }

    /// Ends the bar with `message`; returns the evaluator and the seconds learning took.
    pub fn finish(self, message: String) -> (Evaluator<'a, E>, f64) {
        self.bar.finish(message);
        (self.evaluator, self.started.elapsed().as_secs_f64())
    }
}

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

/// Car-on-the-hill: a policy over the 289 standard starts, beside the task's reference policy
/// over the same starts. In `report.json` these are the keys `grid` and `reference_grid`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct CarGrid {
    /// The learned policy: J with the starts that missed the goal and the mean length of the
    /// successful trials (on views as on states, as thesis §5.2.4).
    #[serde(rename = "grid")]
    pub policy: GridScore,
    /// The same figures for the task's reference policy on the true state.
    #[serde(rename = "reference_grid")]
    pub reference: GridScore,
    /// Cells per axis of the reference's discretisation.
    #[serde(skip)]
    pub reference_resolution: usize,
}

impl CarGrid {
    /// The policy `act` on `task`'s grid, when the task is car-on-the-hill.
    pub fn of(
        task: &TaskSpec,
        act: &mut dyn FnMut(&Observation) -> Result<Action, TaskError>,
    ) -> anyhow::Result<Option<Self>> {
        let TaskSpec::CarOnTheHill(p) = task else {
            return Ok(None);
        };
        let (policy, reference) = p.grid_score_beside_reference(act)?;
        Ok(Some(CarGrid {
            policy,
            reference,
            reference_resolution: p.reference_resolution,
        }))
    }

    /// `report.txt`'s lines: the policy's score, then the reference's.
    pub fn lines(&self) -> String {
        let n = self.reference_resolution;
        format!(
            "\nscore      {}\nreference  the task's reference policy (value iteration on {n}×{n} \
             cells), on the true state: {}",
            grid_score_text(&self.policy),
            grid_score_text(&self.reference)
        )
    }
}

/// J, the goals missed and the successful trials' length, as `report.txt` words them.
fn grid_score_text(g: &GridScore) -> String {
    let mut text = format!(
        "J = {:.4} over the {} standard starts; goal missed from {} ({:.1} %)",
        g.j,
        g.starts,
        g.goal_missed,
        100.0 * g.goal_missed as f64 / g.starts.max(1) as f64,
    );
    if let Some(m) = g.mean_successful_steps {
        let _ = write!(text, ", successful trials {m:.2} steps on average");
    }
    text
}

/// How the learned policy did: the part of `report.json` (and the lines of `report.txt`) that
/// the learners of discrete actions share.
#[derive(Serialize)]
pub struct Judged<'a> {
    /// On the views learning saw (a campus's training views).
    pub evaluation: EvaluationReport,
    /// A campus with `test_views_per_pose`: the same episodes shown the views held out from
    /// learning.
    pub test_evaluation: Option<EvaluationReport>,
    /// Car-on-the-hill: J, the mean discounted return over the 289 standard starts (the
    /// grid's `j`, under the key reports have always had).
    pub score: Option<f64>,
    /// Car-on-the-hill: the policy and the reference over the 289 starts.
    #[serde(flatten)]
    pub car: Option<CarGrid>,
    /// The final evaluation's wall time.
    pub evaluation_seconds: f64,
    /// Places whose greedy action starts a shortest path, of all: the non-goal cells of a grid
    /// (optimal from every start cell when equal), the lattice points of a navigation map.
    pub cells_with_optimal_action: Option<[usize; 2]>,
    /// A campus's views whose greedy action is optimal, training and test views apart.
    pub views_with_optimal_action: Option<OptimalViews>,
    /// Before learning: views without local features, identical-looking views.
    pub perception: Option<&'a ViewCheck>,
    /// Peak resident memory of the process that ran the job (Linux), MiB.
    pub peak_memory_mib: Option<f64>,
}

impl<'a> Judged<'a> {
    /// The final figures of `policy`, whose outcomes on the evaluation episodes are `outcomes`:
    /// the same episodes shown a campus's held-out views, and on car-on-the-hill J, the goals
    /// missed and the successful trials' length over the 289 standard starts. `started` is when
    /// the final evaluation began. The maps' figures ([`Judged::draw_maps`]) and the perception
    /// check are the driver's to fill in.
    pub fn of<E: Executor>(
        evaluator: &Evaluator<'_, E>,
        policy: &Policy,
        outcomes: &[EpisodeOutcome],
        terminal: bool,
        started: Instant,
    ) -> anyhow::Result<Self> {
        let test_evaluation = evaluator
            .test_view_outcomes(policy.clone(), terminal)?
            .map(|outcomes| EvaluationReport::from_outcomes(&outcomes));
        let car = CarGrid::of(&evaluator.task, &mut |o| policy.act(o))?;
        Ok(Judged {
            evaluation: EvaluationReport::from_outcomes(outcomes),
            test_evaluation,
            score: car.map(|g| g.policy.j),
            car,
            evaluation_seconds: started.elapsed().as_secs_f64(),
            cells_with_optimal_action: None,
            views_with_optimal_action: None,
            perception: None,
            peak_memory_mib: super::peak_memory_mib(),
        })
    }

    /// Draws the maps of `task` (grid and navigation tasks) as `read` sees its views, and takes
    /// their figures and a campus's; returns the maps.
    pub fn draw_maps(
        &mut self,
        dir: &RunDir,
        task: &TaskSpec,
        read: &dyn Fn(&RgbImage) -> anyhow::Result<Reading>,
    ) -> anyhow::Result<Option<Maps>> {
        let maps = write_maps(dir, task, read)?;
        self.cells_with_optimal_action = maps.as_ref().map(|m| m.optimal);
        self.views_with_optimal_action = campus_views_with_optimal_action(task, read)?;
        Ok(maps)
    }

    /// The lines of `report.txt` after the evaluation's: held-out views, J, optimal actions,
    /// perception and memory, each when there is one.
    pub fn lines(&self, task: &TaskSpec) -> String {
        let mut text = String::new();
        if let Some(t) = &self.test_evaluation {
            let _ = write!(
                text,
                "\ntest views {} episodes on views held out from learning: {}",
                t.episodes,
                t.summary()
            );
        }
        if let Some(car) = &self.car {
            text.push_str(&car.lines());
        }
        if let Some(count) = self.cells_with_optimal_action {
            text.push_str(&optimal_actions_line(task, count));
        }
        if let Some(views) = &self.views_with_optimal_action {
            text.push_str(&optimal_views_line(views));
        }
        if let Some(check) = self.perception {
            let _ = write!(text, "\n{}", super::perception::summary_line(check));
        }
        if let Some(mib) = self.peak_memory_mib {
            let _ = write!(text, "\nmemory     peak resident {mib:.0} MiB");
        }
        text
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
