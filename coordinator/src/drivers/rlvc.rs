//! The `rlvc` job: learn a percept classifier and a policy (thesis ch. 4), evaluate it against
//! the task's optimum, and draw what it learned.
//!
//! Outputs: `model.json` (selected features with their descriptors, the classifier tree — a
//! decision diagram with `compaction` — and Q over the visual classes), `stages.csv`,
//! `learning_curve.png` (each stage's policy evaluated, and classes before and after merging,
//! aliased classes and features per stage), `summary.png`, `report.json`, `report.txt`,
//! and for grid and navigation tasks `classes.png` (visual classes over the grid or
//! photograph), `policy.png` and `value.png`.

use super::ReportHeader;
use super::evaluation::{self, Evaluator, Judged, Learning};
use super::maps::Reading;
use super::progress::{Plan, Reporting, Total};
use crate::run_dir::RunDir;
use image::RgbImage;
use serde::Serialize;
use std::fmt::Write as _;
use std::time::Instant;
use vcp_core::env::render::{Axis, Chart, Series};
use vcp_core::env::{EvaluationReport, Observation};
use vcp_core::exec::Executor;
use vcp_core::job::RlvcJob;
use vcp_core::policy::{MODEL_FORMAT_VERSION, Policy, RlvcModelFile};
use vcp_core::rlvc::Refresh;

use vcp_core::rlvc::{PerceptFeatures, RlvcModel, StageReport, StopReason, learn_observed};
use vcp_core::seed::Seed;

#[derive(Serialize)]
struct Report<'a> {
    #[serde(flatten)]
    header: ReportHeader<'a>,
    classes: usize,
    features: usize,
    stages: &'a [StageReport],
    /// The policy of every stage (C_k, Q_k) on the job's evaluation episodes, when
    /// `[evaluation] during_learning`; the last one is `evaluation`.
    stage_evaluations: &'a [EvaluationReport],
    /// Why refinement ended.
    stopped: &'a StopReason,
    interactions: usize,
    learning_seconds: f64,
    #[serde(flatten)]
    judged: Judged<'a>,
}

/// What the driver counts: stages 0 to `max_stages`, fewer once no split is left to make.
pub fn plan(job: &RlvcJob) -> Plan {
    Plan {
        what: "rlvc",
        unit: "stages",
        total: Total::AtMost(job.rlvc.max_stages as u64 + 1),
    }
}

/// Runs the job; returns the summary printed at the end.
pub fn run(
    job: &RlvcJob,
    executor: &impl Executor,
    dir: &RunDir,
    reporting: &Reporting,
) -> anyhow::Result<String> {
    let root = Seed::job(job.seed);
    let mut env = super::training_env(&job.task, job.rlvc.exploring_starts)?;
    let n_actions = match env.action_space() {
        vcp_core::env::Space::Discrete(n) => n,
        other => anyhow::bail!("rlvc needs discrete actions, the task has {other:?}"),
    };

    // Before learning: can the features tell the states apart?
    let perception = super::perception::check(&job.task, &job.rlvc.features, dir)?;

    // ALGORITHM: RLVC, then an evaluation of its greedy policy as a batch of tasks.
    let evaluator = Evaluator::new(executor, &job.task, &job.evaluation, root.child("eval"));
    let mut learning = Learning::start(&plan(job), reporting, evaluator);
    let (params, seed) = (&job.rlvc, root.child("rlvc"));
    let run = {
        let mut observer = learning.observer("success", rlvc_policy, stage_line);
        learn_observed(env.as_mut(), params, seed, executor, &mut observer)?
    };
    let (mut evaluator, learning_seconds) = learning.finish(format!("stopped: {}", run.stopped));

    let started = Instant::now();
    let policy = Policy::Rlvc(run.model.clone());
    let stage_evaluations = evaluator.reports_on_the_way();
    let outcomes = evaluator.final_outcomes_reusing_the_last(policy.clone(), reporting.terminal)?;
    let mut judged = Judged::of(&evaluator, &policy, &outcomes, reporting.terminal, started)?;

    // PLUMBING: outputs.
    let maps = judged.draw_maps(dir, &job.task, &|img: &RgbImage| reading(&run.model, img))?;
    judged.perception = perception.as_ref();
    let report = Report {
        header: ReportHeader {
            job: &job.name,
            feature_config: Some(&run.model.features),
            kind: "rlvc",
            seed: job.seed,
            task: job.task.name(),
        },
        classes: run.model.classifier.n_classes,
        features: run.model.classifier.features.len(),
        stages: &run.stages,
        stage_evaluations: &stage_evaluations,
        stopped: &run.stopped,
        interactions: run.interactions_collected,
        learning_seconds,
        judged,
    };
    let model_file = RlvcModelFile {
        kind: "rlvc".into(),
        format_version: MODEL_FORMAT_VERSION,
        n_actions,
        model: run.model.clone(),
    };
    dir.write("model.json", &serde_json::to_vec_pretty(&model_file)?)?;
    dir.write("report.json", &serde_json::to_vec_pretty(&report)?)?;
    let summary = summary_text(job, &report);
    dir.write("report.txt", format!("{summary}\n").as_bytes())?;
    dir.write(
        "stages.csv",
        stages_csv(&run.stages, &stage_evaluations).as_bytes(),
    )?;
    let curve = write_learning_curve(dir, job, &run.stages, &stage_evaluations)?;
    super::pictures::write_summary(dir, &job.task, maps.as_ref().map(|m| &m.policy), &curve)?;
    Ok(summary)
}

fn summary_text(job: &RlvcJob, report: &Report) -> String {
    format!(
        "job        {} (rlvc, seed {})\n\
         task       {}\n\
         learning   {} stages, {} visual classes, {} features, {} interactions, {:.2} s\n\
         stopped    {}{}\n\
         evaluation {} episodes: {}{}",
        job.name,
        job.seed,
        report.header.task,
        report.stages.len(),
        report.classes,
        report.features,
        report.interactions,
        report.learning_seconds,
        report.stopped,
        stop_hint(report.stopped),
        report.judged.evaluation.episodes,
        report.judged.evaluation.summary(),
        report.judged.lines(&job.task),
    )
}

/// What to change when refinement stopped for want of evidence rather than of aliasing.
fn stop_hint(stopped: &StopReason) -> &'static str {
    match stopped {
        StopReason::NoSignificantFeature { .. } => {
            "; more interactions (or longer episodes) give the significance test more samples"
        }
        StopReason::StageCap | StopReason::ClassCap | StopReason::NoAliasedClass => "",
    }
}

fn stages_csv(stages: &[StageReport], evaluations: &[EvaluationReport]) -> String {
    let mut out = format!(
        "stage,classes,classes_before_merge,aliased,splits,features,interactions,percepts,\
         candidates,elapsed_seconds,{}\n",
        evaluation::CSV_COLUMNS
    );
    for (k, s) in stages.iter().enumerate() {
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{}",
            s.stage,
            s.classes,
            s.classes_before_merge,
            s.aliased,
            s.splits,
            s.features,
            s.interactions,
            s.percepts,
            s.candidates,
            s.elapsed_seconds,
            evaluation::csv_cells(evaluations.get(k)),
        );
    }
    out
}

/// `learning_curve.png`: the evaluation of every stage's policy (when evaluated) against the
/// interactions collected so far (against the stage when all were collected at once), above
/// the classes, aliased classes and features of every stage. Returns the evaluation panel (or
/// the counts, without one) for `summary.png`.
fn write_learning_curve(
    dir: &RunDir,
    job: &RlvcJob,
    stages: &[StageReport],
    evaluations: &[EvaluationReport],
) -> anyhow::Result<RgbImage> {
    let collected_once = job.rlvc.refresh == Refresh::Once;
    let mut collected = 0u64;
    let xs: Vec<f64> = stages
        .iter()
        .map(|s| {
            if s.stage == 0 || !collected_once {
                collected += s.interactions as u64;
            }
            if collected_once {
                s.stage as f64
            } else {
                collected as f64
            }
        })
        .collect();
    let x_axis = if collected_once {
        Axis::count(format!(
            "stage ({} interactions, all collected before stage 0)",
            stages.first().map_or(0, |s| s.interactions)
        ))
    } else {
        Axis::count("interactions collected (fresh ones every stage)")
    };
    let mut panels = Vec::new();
    if !evaluations.is_empty() {
        let points: Vec<(f64, &EvaluationReport)> = xs.iter().copied().zip(evaluations).collect();
        panels.push(super::pictures::evaluation_chart(
            format!(
                "RLVC: each stage's policy on {} evaluation episodes",
                job.evaluation.episodes
            ),
            x_axis.clone(),
            &points,
        ));
    }
    let series = |label: &str, f: &dyn Fn(&StageReport) -> usize| {
        Series::line(
            label,
            stages
                .iter()
                .zip(&xs)
                .map(|(s, &x)| (x, f(s) as f64))
                .collect(),
        )
    };
    let counts_title = if evaluations.is_empty() {
        "RLVC refinement (no per-stage evaluation: [evaluation] during_learning = false)".to_owned()
    } else {
        "RLVC refinement".to_owned()
    };
    panels.push(Chart {
        title: counts_title,
        x: x_axis,
        left: Axis::count("count"),
        left_series: if job.rlvc.compaction {
            vec![
                series("visual classes before merging", &|s| s.classes_before_merge),
                series("visual classes after merging", &|s| s.classes),
                series("aliased classes", &|s| s.aliased),
                series("features selected", &|s| s.features),
            ]
        } else {
            vec![
                series("visual classes", &|s| s.classes),
                series("aliased classes", &|s| s.aliased),
                series("features selected", &|s| s.features),
            ]
        },
        right: None,
    });
    super::pictures::save_learning_curve(dir, &panels)
}

/// What the model makes of one view: its visual class, greedy action and value.
fn reading(model: &RlvcModel, img: &RgbImage) -> anyhow::Result<Reading> {
    let percept = PerceptFeatures::of(&Observation::Image(img.clone()), &model.features)
        .map_err(anyhow::Error::msg)?;
    let class = model.classifier.classify(&percept);
    let known = class < model.q.n_states();
    Ok(Reading {
        class: Some(class),
        action: if known { model.q.greedy(class) } else { None },
        value: if known { model.q.max(class) } else { 0.0 },
    })
}

fn rlvc_policy(model: &RlvcModel) -> Policy {
    Policy::Rlvc(model.clone())
}

/// A stage's progress line.
fn stage_line(s: &StageReport, evaluated: &str) -> String {
    format!(
        "stage {}: {} classes, {} aliased, {} features{evaluated}, {:.1} s",
        s.stage, s.classes, s.aliased, s.features, s.elapsed_seconds
    )
}
