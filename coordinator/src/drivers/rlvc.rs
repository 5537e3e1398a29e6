//! The `rlvc` job: learn a percept classifier and a policy (thesis ch. 4), evaluate it against
//! the task's optimum, and draw what it learned.
//!
//! Outputs: `model.json` (selected features with their descriptors, the classifier tree — a
//! decision diagram with `compaction` — and Q over the visual classes), `stages.csv`,
//! `learning_curve.png` (each stage's policy evaluated, and classes before and after merging,
//! aliased classes and features per stage), `summary.png`, `report.json`, `report.txt`,
//! with composite features `composites.txt` (each as the tree of its parts) and
//! `composites.png` (where they are found in a view), and for grid and navigation tasks
//! `classes.png` (visual classes over the grid or
//! photograph), `policy.png` and `value.png`.

use super::ReportHeader;
use super::evaluation::{Evaluator, Judged};
use super::maps::Reading;
use super::progress::{Plan, Reporting};
use super::refinement::{self, Learner, Staged, StagesReport};
use crate::run_dir::RunDir;
use image::RgbImage;
use serde::Serialize;
use std::fmt::Write as _;
use vcp_core::env::render::{Axis, Chart, Series};
use vcp_core::env::{EvaluationReport, Observation, TaskSpec};
use vcp_core::exec::Executor;
use vcp_core::job::RlvcJob;
use vcp_core::policy::{MODEL_FORMAT_VERSION, Policy, RlvcModelFile};
use vcp_core::rlvc::{Composite, Feature, Refresh};

use vcp_core::rlvc::{PerceptFeatures, RlvcModel, StageReport, StopReason, learn_observed};
use vcp_core::seed::Seed;

#[derive(Serialize)]
struct Report<'a> {
    #[serde(flatten)]
    header: ReportHeader<'a>,
    classes: usize,
    features: usize,
    /// The stages; their policies (C_k, Q_k) evaluated on the way.
    #[serde(flatten)]
    refinement: StagesReport<'a, StageReport>,
    #[serde(flatten)]
    judged: Judged<'a>,
}

/// What the driver counts: stages 0 to `max_stages`, fewer once no split is left to make.
pub fn plan(job: &RlvcJob) -> Plan {
    refinement::plan("rlvc", job.rlvc.max_stages)
}

/// Runs the job; returns the summary printed at the end.
pub fn run(
    job: &RlvcJob,
    executor: &impl Executor,
    dir: &RunDir,
    reporting: &Reporting,
) -> anyhow::Result<String> {
    let root = Seed::job(job.seed);
    let training_task = super::training_task(&job.task, job.rlvc.exploring_starts);
    let mut env = super::training_env(&training_task)?;
    let n_actions = match env.action_space() {
        vcp_core::env::Space::Discrete(n) => n,
        other => anyhow::bail!("rlvc needs discrete actions, the task has {other:?}"),
    };

    // Before learning: can the features tell the states apart?
    let perception = super::perception::check(&job.task, &job.rlvc.features, dir)?;

    // ALGORITHM: RLVC, then an evaluation of its greedy policy as a batch of tasks.
    let evaluator = Evaluator::new(executor, &job.task, &job.evaluation, root.child("eval"));
    let learner = Learner::new(
        plan(job),
        |m: &RlvcModel| Policy::Rlvc(m.clone()),
        stage_line,
    );
    let staged = Staged::learn(evaluator, learner, reporting, |observer| {
        learn_observed(
            env.as_mut(),
            &job.rlvc,
            root.child("rlvc"),
            executor,
            observer,
        )
    })?;
    let run = &staged.run;
    let policy = Policy::Rlvc(run.model.clone());
    let mut judged = Judged::of(
        &staged.evaluator,
        &policy,
        &staged.outcomes,
        reporting.terminal,
        staged.evaluation_started,
    )?;

    // PLUMBING: outputs.
    let maps = judged.draw_maps(dir, &job.task, &|img: &RgbImage| reading(&run.model, img))?;
    judged.perception = perception.as_ref();
    let report = Report {
        header: ReportHeader::of_learner(
            &job.name,
            "rlvc",
            job.seed,
            &job.task,
            &run.model.features,
        ),
        classes: run.model.classifier.n_classes,
        features: run.model.classifier.features.len(),
        refinement: staged.report(),
        judged,
    };
    let model_file = RlvcModelFile {
        kind: "rlvc".into(),
        format_version: MODEL_FORMAT_VERSION,
        n_actions,
        model: run.model.clone(),
    };
    let stages_csv = staged.stages_csv(STAGE_COLUMNS, stage_row);
    let summary = summary_text(job, &report);
    refinement::write_files(dir, &model_file, &report, &summary, &stages_csv)?;
    let curve = write_learning_curve(dir, job, &run.stages, &staged.stage_evaluations)?;
    write_composites(
        dir,
        &training_task,
        &run.model,
        root.child("composites-picture"),
    )?;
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
        report.refinement.stages.len(),
        report.classes,
        report.features,
        report.refinement.interactions,
        report.refinement.learning_seconds,
        report.refinement.stopped,
        stop_hint(report.refinement.stopped),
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

/// The columns of `stages.csv` that [`stage_row`] fills.
const STAGE_COLUMNS: &str = "stage,classes,classes_before_merge,aliased,splits,features,\
                             interactions,percepts,candidates,composites,elapsed_seconds";

/// A stage's row of `stages.csv`, [`STAGE_COLUMNS`].
fn stage_row(s: &StageReport) -> String {
    format!(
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
        s.composites,
        s.elapsed_seconds,
    )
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

/// Views drawn from the task to find one that shows the model's composites.
const COMPOSITE_VIEWS_TRIED: usize = 64;

/// When the model has composite features: `composites.txt`, each composite as the tree of its
/// parts with its colour in the picture, and `composites.png`, the view (of
/// [`COMPOSITE_VIEWS_TRIED`] drawn from `task` by `seed`) in which the most of them are found,
/// enlarged, each found composite's κ1 and κ2 circled and joined in its colour, down its tree.
fn write_composites(
    dir: &RunDir,
    task: &TaskSpec,
    model: &RlvcModel,
    seed: Seed,
) -> anyhow::Result<()> {
    let composites: Vec<(usize, &Composite)> = model
        .classifier
        .features
        .iter()
        .enumerate()
        .filter_map(|(i, f)| match f {
            Feature::Composite(c) => Some((i, c.as_ref())),
            _ => None,
        })
        .collect();
    if composites.is_empty() {
        return Ok(());
    }
    const COLOURS: [&str; 6] = ["green", "red", "blue", "yellow", "magenta", "cyan"];
    let mut text = String::new();
    for (k, (i, c)) in composites.iter().enumerate() {
        let _ = writeln!(
            text,
            "feature {i} ({} in composites.png), depth {}:\n{}",
            COLOURS[k % COLOURS.len()],
            c.depth(),
            c.tree()
        );
    }
    dir.write("composites.txt", text.as_bytes())?;

    let eps2 = model.classifier.epsilon * model.classifier.epsilon;
    let mut env = super::training_env(task)?;
    let mut best: Option<(usize, RgbImage, PerceptFeatures)> = None;
    for k in 0..COMPOSITE_VIEWS_TRIED {
        let Observation::Image(view) = env.reset(seed.child(k)) else {
            return Ok(());
        };
        let percept = PerceptFeatures::of(&Observation::Image(view.clone()), &model.features)
            .map_err(anyhow::Error::msg)?;
        let found = composites
            .iter()
            .filter(|(i, _)| percept.has(&model.classifier.features[*i], eps2))
            .count();
        if best.as_ref().is_none_or(|(most, _, _)| found > *most) {
            best = Some((found, view, percept));
        }
    }
    let Some((found, view, percept)) = best else {
        return Ok(());
    };
    if found == 0 {
        tracing::info!("no view drawn shows a composite feature: composites.png not written");
        return Ok(());
    }
    let scale = (512 / view.width().max(1)).max(1);
    let mut picture = image::imageops::resize(
        &view,
        view.width() * scale,
        view.height() * scale,
        image::imageops::FilterType::Nearest,
    );
    for (k, (_, c)) in composites.iter().enumerate() {
        let colour = vcp_core::vision::palette_colour(k);
        draw_composite(&mut picture, &percept, c, None, eps2, scale as f32, colour);
    }
    vcp_core::vision::save_png(&picture, &dir.path().join("composites.png"))?;
    Ok(())
}

/// Draws where `composite` is found in `percept` (only with κ1 at `at` when given), scaled by
/// `scale`, and within each match, where its composite parts are.
fn draw_composite(
    picture: &mut RgbImage,
    percept: &PerceptFeatures,
    composite: &Composite,
    at: Option<[f32; 2]>,
    eps2: f32,
    scale: f32,
    colour: image::Rgb<u8>,
) {
    let place = |p: [f32; 2]| [(p[0] + 0.5) * scale - 0.5, (p[1] + 0.5) * scale - 0.5];
    for (p, q) in percept.composite_matches(composite, eps2) {
        if at.is_some_and(|a| a != p) {
            continue;
        }
        let (from, to) = (place(p), place(q));
        vcp_core::vision::draw_circle(picture, from[0], from[1], 1.5 * scale, colour);
        vcp_core::vision::draw_circle(picture, to[0], to[1], scale, colour);
        vcp_core::vision::draw_segment(picture, from, to, colour);
        if let Feature::Composite(first) = &composite.first {
            draw_composite(picture, percept, first, Some(p), eps2, scale, colour);
        }
        if let Feature::Composite(second) = &composite.second {
            draw_composite(picture, percept, second, Some(q), eps2, scale, colour);
        }
    }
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

/// A stage's progress line.
fn stage_line(s: &StageReport, evaluated: &str) -> String {
    format!(
        "stage {}: {} classes, {} aliased, {} features{evaluated}, {:.1} s",
        s.stage, s.classes, s.aliased, s.features, s.elapsed_seconds
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use vcp_core::env::{CarObservation, CarOnHillParams};
    use vcp_core::rl::QTable;
    use vcp_core::rlvc::PerceptClassifier;
    use vcp_core::vision::FeatureConfig;

    #[test]
    fn composites_are_drawn_where_they_are_found_and_written_as_trees() {
        let params = CarOnHillParams {
            observation: CarObservation::Image,
            width: 64,
            height: 48,
            ..CarOnHillParams::default()
        };
        let task = TaskSpec::CarOnTheHill(params.clone());
        let seed = Seed(5);
        let features = FeatureConfig {
            max_keypoints: 20,
            ..FeatureConfig::default()
        };
        // A composite of two keypoints of the first view drawn: found there, by construction.
        let Observation::Image(view) = task.build().unwrap().reset(seed.child(0usize)) else {
            panic!("an image task")
        };
        let percept = PerceptFeatures::of(&Observation::Image(view), &features).unwrap();
        let PerceptFeatures::Descriptors {
            dim,
            rows,
            positions,
            ..
        } = &percept
        else {
            panic!("an image percept")
        };
        assert!(positions.len() >= 2);
        let (p, q) = (positions[0], positions[1]);
        let composite = Feature::Composite(Box::new(Composite {
            first: Feature::Descriptor(rows[..*dim].to_vec()),
            second: Feature::Descriptor(rows[*dim..2 * dim].to_vec()),
            offset: [q[0] - p[0], q[1] - p[1]],
            tolerance: 1.0,
        }));
        let mut classifier = PerceptClassifier::single_class(features.epsilon());
        classifier.split(0, composite).unwrap();
        let model = RlvcModel {
            classifier,
            q: QTable::new(2, 2, 0.0),
            features,
        };
        let dir = tempfile::tempdir().unwrap();
        let run_dir = RunDir::create(&dir.path().join("run")).unwrap();
        write_composites(&run_dir, &task, &model, seed).unwrap();

        let text = std::fs::read_to_string(run_dir.path().join("composites.txt")).unwrap();
        assert!(
            text.starts_with("feature 0 (green in composites.png), depth 1:"),
            "{text}"
        );
        assert!(text.contains("  κ1: descriptor d:"), "{text}");
        let picture = image::open(run_dir.path().join("composites.png"))
            .unwrap()
            .to_rgb8();
        assert_eq!(picture.width(), 64 * 8);
        let green = vcp_core::vision::palette_colour(0);
        assert!(
            picture.pixels().any(|px| *px == green),
            "the composite is drawn"
        );
        // A model without composites writes neither file.
        let plain = RlvcModel {
            classifier: PerceptClassifier::single_class(features.epsilon()),
            q: QTable::new(1, 2, 0.0),
            features,
        };
        let empty = RunDir::create(&dir.path().join("plain")).unwrap();
        write_composites(&empty, &task, &plain, seed).unwrap();
        assert!(!empty.path().join("composites.png").exists());
        assert!(!empty.path().join("composites.txt").exists());
    }
}
