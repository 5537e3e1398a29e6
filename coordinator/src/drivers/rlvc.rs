//! The `rlvc` job: learn a percept classifier and a policy (thesis ch. 4), evaluate it against
//! the task's optimum, and draw what it learned.
//!
//! Outputs: `model.json` (selected features with their descriptors, the classifier tree, Q over
//! the visual classes), `stages.csv`, `learning_curve.png` (classes, aliased classes and features
//! per stage), `report.json`, `report.txt`, and for grid and navigation tasks `classes.png`
//! (visual classes over the grid or photograph), `policy.png` and `value.png`.

use super::maps::{Reading, optimal_actions_line, write_maps};
use super::progress::Progress;
use crate::run_dir::RunDir;
use anyhow::Context;
use image::RgbImage;
use serde::Serialize;
use std::fmt::Write as _;
use std::time::Instant;
use vcp_shared::env::{
    CarObservation, EvaluationReport, Observation, TaskSpec, evaluate_policy, render,
};
use vcp_shared::exec::Executor;
use vcp_shared::job::RlvcJob;
use vcp_shared::policy::{MODEL_FORMAT_VERSION, Policy, RlvcModelFile};
use vcp_shared::rlvc::ViewCheck;
use vcp_shared::rlvc::{PerceptFeatures, RlvcModel, StageReport, StopReason, learn};
use vcp_shared::seed::Seed;
use vcp_shared::vision::FeatureConfig;

#[derive(Serialize)]
struct Report<'a> {
    job: &'a str,
    /// The features learned with, `detector = "auto"` resolved to its calibrated threshold.
    feature_config: &'a FeatureConfig,
    kind: &'static str,
    seed: u64,
    task: &'static str,
    classes: usize,
    features: usize,
    stages: &'a [StageReport],
    /// Why refinement ended.
    stopped: &'a StopReason,
    interactions: usize,
    learning_seconds: f64,
    evaluation: &'a EvaluationReport,
    /// Car-on-the-hill (p, s) only: J, the mean discounted return over the 289 standard starts.
    score: Option<f64>,
    evaluation_seconds: f64,
    /// Places whose greedy action starts a shortest path, of all: the non-goal cells of a grid
    /// (optimal from every start cell when equal), the lattice points of a navigation map.
    cells_with_optimal_action: Option<[usize; 2]>,
    /// Before learning: views without local features, identical-looking views.
    perception: Option<&'a ViewCheck>,
}

/// Runs the job; returns the summary printed at the end.
pub fn run(
    job: &RlvcJob,
    executor: &impl Executor,
    dir: &RunDir,
    progress: bool,
) -> anyhow::Result<String> {
    let root = Seed::job(job.seed);
    let training_task = if job.rlvc.exploring_starts {
        job.task.with_exploring_starts()
    } else {
        job.task.clone()
    };
    let mut env = training_task.build().context("cannot build the task")?;
    let n_actions = match env.action_space() {
        vcp_shared::env::Space::Discrete(n) => n,
        other => anyhow::bail!("rlvc needs discrete actions, the task has {other:?}"),
    };

    // Before learning: can the features tell the states apart?
    let perception = super::perception::check(&job.task, &job.rlvc.features, dir)?;

    // ALGORITHM: RLVC, then an evaluation of its greedy policy as a batch of tasks.
    let started = Instant::now();
    // Stages 0 to max_stages; RLVC stops earlier once no split is left to make.
    let bar = Progress::at_most(job.rlvc.max_stages as u64 + 1, progress, "rlvc", "stages");
    let run = learn(
        env.as_mut(),
        &job.rlvc,
        root.child("rlvc"),
        executor,
        &mut |s: &StageReport| {
            bar.step(format!(
                "stage {}: {} classes, {} aliased, {} features, {:.1} s",
                s.stage, s.classes, s.aliased, s.features, s.elapsed_seconds
            ));
        },
    )?;
    bar.finish(format!("stopped: {}", run.stopped));
    let learning_seconds = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let policy = Policy::Rlvc(run.model.clone());
    let evaluating = Progress::evaluating(progress, job.evaluation.episodes);
    let outcomes = evaluate_policy(
        executor,
        &job.task,
        &policy,
        &job.evaluation,
        root.child("eval"),
    )?;
    evaluating.clear();
    let evaluation = EvaluationReport::from_outcomes(&outcomes);
    let score = match &job.task {
        TaskSpec::CarOnTheHill(p) if p.observation == CarObservation::State => Some(
            p.score(&mut |o: &Observation| {
                PerceptFeatures::of(o, &run.model.features).map(|f| run.model.act(&f))
            })
            .map_err(anyhow::Error::msg)?,
        ),
        _ => None,
    };
    let evaluation_seconds = started.elapsed().as_secs_f64();

    // PLUMBING: outputs.
    let cells_with_optimal_action =
        write_maps(dir, &job.task, &|img: &RgbImage| reading(&run.model, img))?;
    let report = Report {
        job: &job.name,
        feature_config: &run.model.features,
        kind: "rlvc",
        seed: job.seed,
        task: job.task.name(),
        classes: run.model.classifier.n_classes,
        features: run.model.classifier.features.len(),
        stages: &run.stages,
        stopped: &run.stopped,
        interactions: run.interactions_collected,
        learning_seconds,
        evaluation: &evaluation,
        score,
        evaluation_seconds,
        cells_with_optimal_action,
        perception: perception.as_ref(),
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
    dir.write("stages.csv", stages_csv(&run.stages).as_bytes())?;
    write_learning_curve(dir, &run.stages)?;
    Ok(summary)
}

fn summary_text(job: &RlvcJob, report: &Report) -> String {
    format!(
        "job        {} (rlvc, seed {})\n\
         task       {}\n\
         learning   {} stages, {} visual classes, {} features, {} interactions, {:.2} s\n\
         stopped    {}{}\n\
         evaluation {} episodes: {}{}{}{}",
        job.name,
        job.seed,
        report.task,
        report.stages.len(),
        report.classes,
        report.features,
        report.interactions,
        report.learning_seconds,
        report.stopped,
        stop_hint(report.stopped),
        report.evaluation.episodes,
        report.evaluation.summary(),
        report.score.map_or(String::new(), |score| format!(
            "\nscore      J = {score:.4} over the 289 standard starts"
        )),
        report
            .cells_with_optimal_action
            .map_or(String::new(), |count| optimal_actions_line(
                &job.task, count
            )),
        report.perception.map_or(String::new(), |check| format!(
            "\n{}",
            super::perception::summary_line(check)
        )),
    )
}

/// What to change when refinement stopped for want of evidence rather than of aliasing.
fn stop_hint(stopped: &StopReason) -> &'static str {
    match stopped {
        StopReason::NoSignificantFeature { .. } => {
            "; more interactions (or longer episodes) give the t-test more samples"
        }
        StopReason::StageCap | StopReason::ClassCap | StopReason::NoAliasedClass => "",
    }
}

fn stages_csv(stages: &[StageReport]) -> String {
    let mut out = String::from(
        "stage,classes,aliased,splits,features,interactions,percepts,candidates,elapsed_seconds\n",
    );
    for s in stages {
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{}",
            s.stage,
            s.classes,
            s.aliased,
            s.splits,
            s.features,
            s.interactions,
            s.percepts,
            s.candidates,
            s.elapsed_seconds
        );
    }
    out
}

fn write_learning_curve(dir: &RunDir, stages: &[StageReport]) -> anyhow::Result<()> {
    let series = |label: &str, f: &dyn Fn(&StageReport) -> usize| render::Series {
        label: label.into(),
        points: stages
            .iter()
            .map(|s| (s.stage as f64, f(s) as f64))
            .collect(),
    };
    let curve = render::learning_curve(
        "RLVC refinement",
        "stage",
        "count",
        &[
            series("visual classes", &|s| s.classes),
            series("aliased classes", &|s| s.aliased),
            series("features selected", &|s| s.features),
        ],
    )?;
    render::save_png(&curve, &dir.path().join("learning_curve.png"))?;
    Ok(())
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
