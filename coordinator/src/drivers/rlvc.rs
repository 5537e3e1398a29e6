//! The `rlvc` job: learn a percept classifier and a policy (thesis ch. 4), evaluate it against
//! the task's optimum, and draw what it learned.
//!
//! Outputs: `model.json` (selected features with their descriptors, the classifier tree, Q over
//! the visual classes), `stages.csv`, `learning_curve.png` (classes, aliased classes and features
//! per stage), `report.json`, `report.txt`, and for grid and navigation tasks `classes.png`
//! (visual classes over the grid or photograph), `policy.png` and `value.png`.

use crate::run_dir::RunDir;
use anyhow::Context;
use image::{Rgb, RgbImage};
use serde::Serialize;
use std::fmt::Write as _;
use std::time::Instant;
use vcp_shared::env::{
    EvalEpisodes, EvaluationReport, NavigationActions, Observation, TaskSpec, render,
};
use vcp_shared::exec::Executor;
use vcp_shared::job::RlvcJob;
use vcp_shared::policy::{MODEL_FORMAT_VERSION, Policy, RlvcModelFile};
use vcp_shared::rlvc::{PerceptFeatures, RlvcModel, StageReport, learn};
use vcp_shared::seed::Seed;

#[derive(Serialize)]
struct Report<'a> {
    job: &'a str,
    kind: &'static str,
    seed: u64,
    task: &'static str,
    classes: usize,
    features: usize,
    stages: &'a [StageReport],
    interactions: usize,
    learning_seconds: f64,
    evaluation: &'a EvaluationReport,
    evaluation_seconds: f64,
    /// For grid tasks: free cells whose greedy action starts a shortest path, of all non-goal
    /// cells (optimal from every start cell when equal).
    cells_with_optimal_action: Option<[usize; 2]>,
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

    // ALGORITHM: RLVC, then an evaluation of its greedy policy as a batch of tasks.
    let started = Instant::now();
    let bar = super::progress_bar(job.rlvc.max_stages as u64 + 1, progress, "rlvc");
    let run = learn(
        env.as_mut(),
        &job.rlvc,
        root.child("rlvc"),
        executor,
        &mut |s: &StageReport| {
            bar.set_message(format!(
                "stage {}: {} classes, {} aliased, {} features, {:.1} s",
                s.stage, s.classes, s.aliased, s.features, s.elapsed_seconds
            ));
            bar.inc(1);
        },
    )?;
    bar.finish_and_clear();
    let learning_seconds = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let policy = Policy::Rlvc(run.model.clone());
    let tasks = EvalEpisodes::batch(
        &job.task,
        &policy,
        &job.evaluation,
        root.child("eval"),
        executor.parallelism() * 4,
    );
    let outcomes: Vec<_> = executor.run(tasks)?.into_iter().flatten().collect();
    let evaluation = EvaluationReport::from_outcomes(&outcomes);
    let evaluation_seconds = started.elapsed().as_secs_f64();

    // PLUMBING: outputs.
    let cells_with_optimal_action = write_maps(dir, &job.task, &run.model)?;
    let report = Report {
        job: &job.name,
        kind: "rlvc",
        seed: job.seed,
        task: job.task.name(),
        classes: run.model.classifier.n_classes,
        features: run.model.classifier.features.len(),
        stages: &run.stages,
        interactions: run.interactions_collected,
        learning_seconds,
        evaluation: &evaluation,
        evaluation_seconds,
        cells_with_optimal_action,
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
    let e = report.evaluation;
    let fmt = |v: Option<f64>| v.map_or("n/a".to_owned(), |v| format!("{v:.2}"));
    format!(
        "job        {} (rlvc, seed {})\n\
         task       {}\n\
         learning   {} stages, {} visual classes, {} features, {} interactions, {:.2} s\n\
         evaluation {} episodes: success {:.1}%, mean steps {} (optimum {}, ratio {}){}",
        job.name,
        job.seed,
        report.task,
        report.stages.len(),
        report.classes,
        report.features,
        report.interactions,
        report.learning_seconds,
        e.episodes,
        e.success_rate * 100.0,
        fmt(e.mean_steps),
        fmt(e.mean_optimal_steps),
        e.steps_ratio
            .map_or("n/a".to_owned(), |r| format!("{r:.3}")),
        report
            .cells_with_optimal_action
            .map_or(String::new(), |[good, all]| {
                format!("\ncells      {good} of {all} non-goal cells take an optimal action")
            }),
    )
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

/// A distinct colour per class (golden-angle hues).
fn class_colour(class: usize) -> Rgb<u8> {
    let hue = (class as f64 * 137.508) % 360.0;
    let (s, v) = (0.65, 0.95);
    let c = v * s;
    let x = c * (1.0 - ((hue / 60.0) % 2.0 - 1.0).abs());
    let (r, g, b) = match (hue / 60.0) as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    let byte = |u: f64| ((u + m) * 255.0).round() as u8;
    Rgb([byte(r), byte(g), byte(b)])
}

/// Classes, policy and value maps over the grid (visual gridworld) or the photograph
/// (navigation); for grids, returns [cells whose greedy action is optimal, non-goal cells].
fn write_maps(
    dir: &RunDir,
    task: &TaskSpec,
    model: &RlvcModel,
) -> anyhow::Result<Option<[usize; 2]>> {
    let classify = |img: &RgbImage| -> anyhow::Result<usize> {
        let percept = PerceptFeatures::of(&Observation::Image(img.clone()), &model.features)
            .map_err(anyhow::Error::msg)?;
        Ok(model.classifier.classify(&percept))
    };
    let value = |class: usize| {
        if class < model.q.n_states() {
            model.q.max(class)
        } else {
            0.0
        }
    };
    let action = |class: usize| {
        if class < model.q.n_states() {
            model.q.greedy(class)
        } else {
            None
        }
    };
    match task {
        TaskSpec::VisualGridworld(p) => {
            const CELL: u32 = 48;
            let env = p.build()?;
            let layout = env.layout();
            let mut classes = Vec::with_capacity(layout.n_states());
            for s in 0..layout.n_states() {
                let view = env.view_of(s).context("a state without a view")?;
                classes.push(classify(view)?);
            }
            let views = |s: usize| env.view_of(s).cloned();
            let background = render::grid_background(layout, CELL, Some(&views));
            let policy: Vec<Option<usize>> = classes.iter().map(|&c| action(c)).collect();
            render::save_png(
                &render::grid_policy_map(layout, &policy, &background, CELL)?,
                &dir.path().join("policy.png"),
            )?;
            let values: Vec<f64> = classes.iter().map(|&c| value(c)).collect();
            render::save_png(
                &render::grid_value_map(layout, &values, CELL),
                &dir.path().join("value.png"),
            )?;
            let mut class_map = render::grid_background(layout, CELL, None);
            for (s, &c) in classes.iter().enumerate() {
                let (row, column) = layout.position(s);
                for dy in 1..CELL {
                    for dx in 1..CELL {
                        class_map.put_pixel(
                            column as u32 * CELL + dx,
                            row as u32 * CELL + dy,
                            class_colour(c),
                        );
                    }
                }
            }
            render::save_png(&class_map, &dir.path().join("classes.png"))?;
            let cells: Vec<usize> = (0..layout.n_states())
                .filter(|&s| !layout.is_goal(s))
                .collect();
            let optimal = cells
                .iter()
                .filter(|&&s| policy[s].is_some_and(|a| layout.optimal_actions(s).contains(&a)))
                .count();
            return Ok(Some([optimal, cells.len()]));
        }
        TaskSpec::Navigation(p) => {
            let env = p.build(NavigationActions::Moves)?;
            let photo = env.photo().clone();
            let (w, h) = (f64::from(photo.width()), f64::from(photo.height()));
            let n = 20usize;
            let mut classes = Vec::with_capacity(n * n);
            let mut arrows = Vec::new();
            for i in 0..n {
                for j in 0..n {
                    let (x, y) = ((j as f64 + 0.5) / n as f64, (i as f64 + 0.5) / n as f64);
                    let class = classify(&env.view_at(x, y))?;
                    classes.push(class);
                    if let Some(a) = action(class) {
                        let angle = render::move_angle(vcp_shared::env::Move::ALL[a.min(3)]);
                        let length = w.min(h) / n as f64 * 0.6;
                        arrows.push(render::Arrow {
                            x: x * w - angle.cos() * length / 2.0,
                            y: y * h - angle.sin() * length / 2.0,
                            angle,
                            length,
                        });
                    }
                }
            }
            render::save_png(
                &render::draw_arrows(&photo, &arrows, Rgb([230, 20, 20]))?,
                &dir.path().join("policy.png"),
            )?;
            let values: Vec<f64> = classes.iter().map(|&c| value(c)).collect();
            render::save_png(
                &render::heat_overlay(&photo, &values, n, n, 0.6),
                &dir.path().join("value.png"),
            )?;
            let mut class_map = photo.clone();
            for (x, y, pixel) in class_map.enumerate_pixels_mut() {
                let r = ((y as usize * n) / photo.height() as usize).min(n - 1);
                let c = ((x as usize * n) / photo.width() as usize).min(n - 1);
                let colour = class_colour(classes[r * n + c]);
                for k in 0..3 {
                    pixel[k] = ((u16::from(pixel[k]) + 2 * u16::from(colour[k])) / 3) as u8;
                }
            }
            render::save_png(&class_map, &dir.path().join("classes.png"))?;
        }
        _ => {}
    }
    Ok(None)
}
