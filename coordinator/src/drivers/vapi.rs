//! The `vapi` job: approximate policy iteration with Extra-Trees over raw visual features
//! (thesis ch. 6), evaluated against the task's optimum.
//!
//! Outputs: `model.json` with one `q-action-N.forest` per action (the compact Extra-Trees
//! format), `iterations.csv`, `learning_curve.png` (each iteration's policy evaluated, policy
//! change and selection success per iteration), `summary.png`, `report.json`, `report.txt`, and
//! for grid and navigation tasks `policy.png` and `value.png`.

use super::ReportHeader;
use super::evaluation::{self, Evaluator, Judged, Learning, csv_cell};
use super::maps::Reading;
use super::progress::{Plan, Reporting, Total};
use crate::run_dir::RunDir;
use image::RgbImage;
use serde::Serialize;
use std::fmt::Write as _;
use std::time::Instant;
use vcp_core::env::render::{Axis, Chart, Series};
use vcp_core::env::{EvaluationReport, Observation, Space};
use vcp_core::exec::Executor;
use vcp_core::job::VapiJob;
use vcp_core::policy::{Policy, VapiModelFile};
use vcp_core::seed::Seed;
use vcp_core::vapi::{IterationReport, RawFeatures, VapiModel, learn_observed};

#[derive(Serialize)]
struct Report<'a> {
    #[serde(flatten)]
    header: ReportHeader<'a>,
    interactions: usize,
    selection_steps: u64,
    percepts: usize,
    samples_per_action: &'a [usize],
    iterations: &'a [IterationReport],
    /// The policy of every iteration on the job's evaluation episodes, when `[evaluation]
    /// during_learning`; the best iteration's is `evaluation`.
    iteration_evaluations: &'a [EvaluationReport],
    best_iteration: usize,
    nodes: usize,
    learning_seconds: f64,
    #[serde(flatten)]
    judged: Judged<'a>,
}

/// What the driver counts: policy iterations, fewer once an iteration changes the policy
/// nowhere.
pub fn plan(job: &VapiJob) -> Plan {
    Plan {
        what: "vapi",
        unit: "iterations",
        total: Total::AtMost(job.vapi.iterations as u64),
    }
}

/// Runs the job; returns the summary printed at the end.
pub fn run(
    job: &VapiJob,
    executor: &impl Executor,
    dir: &RunDir,
    reporting: &Reporting,
) -> anyhow::Result<String> {
    let root = Seed::job(job.seed);
    let n_actions = match job.task.build()?.action_space() {
        Space::Discrete(n) => n,
        other => anyhow::bail!("vapi needs discrete actions, the task has {other:?}"),
    };

    // Before learning: can the features tell the states apart?
    let perception = super::perception::check(&job.task, &job.vapi.features, dir)?;

    // ALGORITHM: V-API, then an evaluation of its greedy policy as a batch of tasks.
    let evaluator = Evaluator::new(executor, &job.task, &job.evaluation, root.child("eval"));
    let mut learning = Learning::start(&plan(job), reporting, evaluator);
    let run = {
        let mut observer = learning.observer("evaluation success", vapi_policy, iteration_line);
        learn_observed(
            &job.task,
            &job.vapi,
            root.child("vapi"),
            executor,
            &mut observer,
        )?
    };
    let (mut evaluator, learning_seconds) =
        learning.finish(if run.iterations.len() < job.vapi.iterations {
            "stopped: the policy no longer changes".to_owned()
        } else {
            "stopped: iteration cap (iterations)".to_owned()
        });

    let started = Instant::now();
    let iteration_evaluations = evaluator.reports_on_the_way();
    let policy = Policy::Vapi(run.model.clone());
    let outcomes =
        evaluator.final_outcomes(Some(run.best_iteration), policy.clone(), reporting.terminal)?;
    let mut judged = Judged::of(&evaluator, &policy, &outcomes, reporting.terminal, started)?;

    // PLUMBING: outputs.
    let maps = judged.draw_maps(dir, &job.task, &|img: &RgbImage| reading(&run.model, img))?;
    judged.perception = perception.as_ref();
    let (model_file, forest_files) = VapiModelFile::of(&run.model);
    anyhow::ensure!(
        model_file.n_actions == n_actions,
        "the model has {} actions, the task {n_actions}",
        model_file.n_actions
    );
    for (name, bytes) in &forest_files {
        dir.write(name, bytes)?;
    }
    dir.write("model.json", &serde_json::to_vec_pretty(&model_file)?)?;
    let report = Report {
        header: ReportHeader {
            job: &job.name,
            feature_config: Some(&run.model.features),
            kind: "vapi",
            seed: job.seed,
            task: job.task.name(),
        },
        interactions: run.interactions,
        selection_steps: run.selection_steps,
        percepts: run.percepts,
        samples_per_action: &run.samples_per_action,
        iterations: &run.iterations,
        iteration_evaluations: &iteration_evaluations,
        best_iteration: run.best_iteration,
        nodes: run
            .model
            .forests
            .iter()
            .flatten()
            .map(|f| f.n_nodes())
            .sum(),
        learning_seconds,
        judged,
    };
    dir.write("report.json", &serde_json::to_vec_pretty(&report)?)?;
    let summary = summary_text(job, &report);
    dir.write("report.txt", format!("{summary}\n").as_bytes())?;
    dir.write(
        "iterations.csv",
        iterations_csv(&run.iterations, &iteration_evaluations).as_bytes(),
    )?;
    let curve = write_learning_curve(dir, job, &run, &iteration_evaluations)?;
    super::pictures::write_summary(dir, &job.task, maps.as_ref().map(|m| &m.policy), &curve)?;
    Ok(summary)
}

/// What the model makes of one view: its greedy action and value.
fn reading(model: &VapiModel, img: &RgbImage) -> anyhow::Result<Reading> {
    let raw = RawFeatures::of(&Observation::Image(img.clone()), &model.features)
        .map_err(anyhow::Error::msg)?;
    let q = model.q_values(&raw).map_err(anyhow::Error::msg)?;
    let action = model.act(&raw).map_err(anyhow::Error::msg)?;
    Ok(Reading {
        class: None,
        action: Some(action),
        value: q[action],
    })
}

fn summary_text(job: &VapiJob, report: &Report) -> String {
    format!(
        "job        {} (vapi, seed {})\n\
         task       {}\n\
         learning   {} iterations (best: {}), {} interactions + {} selection steps, {} percepts, \
         {} nodes, {:.2} s\n\
         evaluation {} episodes: {}{}",
        job.name,
        job.seed,
        report.header.task,
        report.iterations.len(),
        report.best_iteration,
        report.interactions,
        report.selection_steps,
        report.percepts,
        report.nodes,
        report.learning_seconds,
        report.judged.evaluation.episodes,
        report.judged.evaluation.summary(),
        report.judged.lines(&job.task),
    )
}

fn iterations_csv(iterations: &[IterationReport], evaluations: &[EvaluationReport]) -> String {
    let mut out = format!(
        "iteration,backups,changed_percepts,changed_fraction,selection_success,selection_mean_steps,selection_score,elapsed_seconds,\
         {}\n",
        evaluation::CSV_COLUMNS
    );
    for (k, it) in iterations.iter().enumerate() {
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{}",
            it.iteration,
            it.backups,
            it.changed_percepts,
            it.changed_fraction,
            csv_cell(it.selection.as_ref().map(|s| s.success_rate)),
            csv_cell(it.selection.as_ref().and_then(|s| s.mean_steps)),
            csv_cell(it.selection_score),
            it.elapsed_seconds,
            evaluation::csv_cells(evaluations.get(k)),
        );
    }
    out
}

/// `learning_curve.png`: the evaluation of every iteration's policy (when evaluated), above the
/// share of percepts whose greedy action changed and the selection episodes' success. Returns
/// the evaluation panel (or the other, without one) for `summary.png`.
fn write_learning_curve(
    dir: &RunDir,
    job: &VapiJob,
    run: &vcp_core::vapi::VapiRun,
    evaluations: &[EvaluationReport],
) -> anyhow::Result<RgbImage> {
    let iterations = &run.iterations;
    let x_axis = Axis::count(format!(
        "iteration ({} interactions collected once{})",
        run.interactions,
        if run.selection_steps > 0 {
            format!(", + {} selection steps in all", run.selection_steps)
        } else {
            String::new()
        }
    ));
    let mut panels = Vec::new();
    if !evaluations.is_empty() {
        let points: Vec<(f64, &EvaluationReport)> = iterations
            .iter()
            .map(|it| it.iteration as f64)
            .zip(evaluations)
            .collect();
        panels.push(super::pictures::evaluation_chart(
            format!(
                "V-API: each iteration's policy on {} evaluation episodes",
                job.evaluation.episodes
            ),
            x_axis.clone(),
            &points,
        ));
    }
    let mut series = vec![Series::line(
        "policy changed (% of percepts)",
        iterations
            .iter()
            .map(|it| (it.iteration as f64, it.changed_fraction * 100.0))
            .collect(),
    )];
    if iterations.iter().all(|it| it.selection.is_some()) {
        series.push(Series::line(
            "selection success (%)",
            iterations
                .iter()
                .filter_map(|it| {
                    it.selection
                        .as_ref()
                        .map(|s| (it.iteration as f64, s.success_rate * 100.0))
                })
                .collect(),
        ));
    }
    let title = if evaluations.is_empty() {
        "V-API iterations (no per-iteration evaluation: [evaluation] during_learning = false)"
            .to_owned()
    } else {
        "V-API iterations".to_owned()
    };
    panels.push(Chart {
        title,
        x: x_axis,
        left: Axis::percent("%"),
        left_series: series,
        right: None,
    });
    super::pictures::save_learning_curve(dir, &panels)
}

fn vapi_policy(model: &VapiModel) -> Policy {
    Policy::Vapi(model.clone())
}

/// An iteration's progress line.
fn iteration_line(it: &IterationReport, evaluated: &str) -> String {
    let selection = it.selection.as_ref().map_or(String::new(), |s| {
        format!(", selection success {:.0}%", s.success_rate * 100.0)
    });
    format!(
        "iteration {}: policy changed on {:.1}% of percepts{selection}{evaluated}, {:.1} s",
        it.iteration,
        it.changed_fraction * 100.0,
        it.elapsed_seconds
    )
}
