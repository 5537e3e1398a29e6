//! The `rljc` job: learn a joint classifier of percepts and continuous actions (thesis ch. 7),
//! evaluate its greedy policy against the task's optimum, and draw what it learned.
//!
//! Outputs: `model.json` (the joint classifier: selected perceptual features and action
//! thresholds, the tree, the action box, and Q over the joint classes), `stages.csv`,
//! `report.json`, `report.txt`, and for continuous navigation `heading.png` (the greedy
//! heading over the photograph, coloured by its error against the straight line to the goal),
//! `value.png` and `partition.png` (how a few views' joint classes cut the headings, Fig. 7.5).

use super::ReportHeader;
use super::evaluation::{CarGrid, Evaluator};
use super::progress::{Plan, Reporting};
use super::refinement::{self, Learner, Staged, StagesReport};
use crate::run_dir::RunDir;
use image::Rgb;
use serde::Serialize;
use std::fmt::Write as _;
use vcp_core::env::{
    Action, EvaluationReport, NavigationActions, NavigationParams, Observation, Space, TaskSpec,
    render,
};
use vcp_core::exec::Executor;
use vcp_core::job::RljcJob;
use vcp_core::policy::{MODEL_FORMAT_VERSION, Policy, RljcModelFile};
use vcp_core::rljc::{JointStageReport, RljcModel, learn_observed};
use vcp_core::rlvc::PerceptFeatures;
use vcp_core::seed::Seed;

#[derive(Serialize)]
struct Report<'a> {
    #[serde(flatten)]
    header: ReportHeader<'a>,
    joint_classes: usize,
    percept_features: usize,
    /// Thresholds on the action among the selected features.
    action_splits: usize,
    #[serde(flatten)]
    refinement: StagesReport<'a, JointStageReport>,
    evaluation: &'a EvaluationReport,
    evaluation_seconds: f64,
    /// Car-on-the-hill: the policy and the reference over the 289 standard starts.
    #[serde(flatten)]
    car: Option<CarGrid>,
    /// Continuous navigation: the greedy heading against the straight line to the goal over
    /// a 20×20 lattice of the photograph.
    heading: Option<HeadingField>,
    peak_memory_mib: Option<f64>,
}

/// The greedy headings over the lattice of a navigation photograph.
#[derive(Serialize, Clone, Copy)]
struct HeadingField {
    /// Lattice points outside the goal.
    points: usize,
    /// Mean |angle error| in degrees.
    mean_error_degrees: f64,
    /// Points whose error is under 22.5° (the heading is within one of 8 compass sectors).
    within_22_5_degrees: usize,
}

/// What the driver counts: stages 0 to `max_stages`, fewer once no split is left to make.
pub fn plan(job: &RljcJob) -> Plan {
    refinement::plan("rljc", job.rljc.max_stages)
}

/// Runs the job; returns the summary printed at the end.
pub fn run(
    job: &RljcJob,
    executor: &impl Executor,
    dir: &RunDir,
    reporting: &Reporting,
) -> anyhow::Result<String> {
    let root = Seed::job(job.seed);
    let mut env = super::training_env(&super::training_task(&job.task, job.rljc.exploring_starts))?;
    if !matches!(env.action_space(), Space::Box { .. }) {
        anyhow::bail!(
            "rljc needs continuous actions, the task has {:?}",
            env.action_space()
        );
    }

    // ALGORITHM: RLJC, then an evaluation of its greedy policy as a batch of tasks.
    let evaluator = Evaluator::new(executor, &job.task, &job.evaluation, root.child("eval"));
    let learner = Learner::new(
        plan(job),
        |m: &RljcModel| Policy::Rljc(m.clone()),
        stage_line,
    );
    let staged = Staged::learn(evaluator, learner, reporting, |observer| {
        learn_observed(
            env.as_mut(),
            &job.rljc,
            root.child("rljc"),
            executor,
            observer,
        )
    })?;
    let model = &staged.run.model;
    let evaluation = EvaluationReport::from_outcomes(&staged.outcomes);
    let car = CarGrid::of(&job.task, &mut |o| model.act_on(o))?;
    let evaluation_seconds = staged.evaluation_started.elapsed().as_secs_f64();

    // PLUMBING: outputs.
    let heading = match &job.task {
        TaskSpec::ContinuousNavigation(p) => Some(write_navigation_maps(dir, p, model)?),
        _ => None,
    };
    let action_splits = model.classifier.action_features();
    let report = Report {
        header: ReportHeader::of_learner(&job.name, "rljc", job.seed, &job.task, &model.features),
        joint_classes: model.classifier.tree.n_classes,
        percept_features: model.classifier.tree.features.len() - action_splits,
        action_splits,
        refinement: staged.report(),
        evaluation: &evaluation,
        evaluation_seconds,
        car,
        heading,
        peak_memory_mib: super::peak_memory_mib(),
    };
    let model_file = RljcModelFile {
        kind: "rljc".into(),
        format_version: MODEL_FORMAT_VERSION,
        model: model.clone(),
    };
    let stages_csv = staged.stages_csv(STAGE_COLUMNS, stage_row);
    let summary = summary_text(job, &report);
    refinement::write_files(dir, &model_file, &report, &summary, &stages_csv)?;
    Ok(summary)
}

fn summary_text(job: &RljcJob, report: &Report) -> String {
    let mut text = format!(
        "job        {} (rljc, seed {})\n\
         task       {}\n\
         learning   {} stages, {} joint classes ({} perceptual features, {} action splits), \
         {} interactions, {:.2} s\n\
         stopped    {}\n\
         evaluation {} episodes: {}",
        job.name,
        job.seed,
        report.header.task,
        report.refinement.stages.len(),
        report.joint_classes,
        report.percept_features,
        report.action_splits,
        report.refinement.interactions,
        report.refinement.learning_seconds,
        report.refinement.stopped,
        report.evaluation.episodes,
        report.evaluation.summary(),
    );
    if let Some(car) = &report.car {
        text.push_str(&car.lines());
    }
    if let Some(h) = report.heading {
        let _ = write!(
            text,
            "\nheadings   {} of {} points of a 20×20 lattice outside the goal head within \
             22.5° of the straight line (mean error {:.1}°)",
            h.within_22_5_degrees, h.points, h.mean_error_degrees
        );
    }
    if let Some(mib) = report.peak_memory_mib {
        let _ = write!(text, "\nmemory     peak {mib:.0} MiB");
    }
    text
}

/// The columns of `stages.csv` that [`stage_row`] fills.
const STAGE_COLUMNS: &str = "stage,joint_classes,aliased,splits,action_splits,percept_features,\
                             action_features,interactions,percepts,candidates,value_iterations,\
                             elapsed_seconds";

/// A stage's row of `stages.csv`, [`STAGE_COLUMNS`].
fn stage_row(s: &JointStageReport) -> String {
    format!(
        "{},{},{},{},{},{},{},{},{},{},{},{}",
        s.stage,
        s.classes,
        s.aliased,
        s.splits,
        s.action_splits,
        s.percept_features,
        s.action_features,
        s.interactions,
        s.percepts,
        s.candidates,
        s.value_iterations,
        s.elapsed_seconds,
    )
}

/// The smallest angle between two headings, in radians.
fn angle_between(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

/// `heading.png` (the greedy heading at each point of a 20×20 lattice: blue within 22.5° of the
/// straight line to the goal, orange within 45°, red beyond), `heading.csv` (the same points
/// with the greedy class, its box of headings, samples and Q) and `value.png` (V over the same
/// lattice); returns the headings' figures.
fn write_navigation_maps(
    dir: &RunDir,
    params: &NavigationParams,
    model: &RljcModel,
) -> anyhow::Result<HeadingField> {
    let env = params.build(NavigationActions::Heading)?;
    let photo = env.photo().clone();
    let (w, h) = (f64::from(photo.width()), f64::from(photo.height()));
    let n = 20usize;
    let mut arrows: [Vec<render::Arrow>; 3] = Default::default();
    let mut values = Vec::with_capacity(n * n);
    let mut csv = String::from(
        "x,y,heading,optimal_heading,error_degrees,class,box_low,box_high,class_samples,q,\
         compatible_classes\n",
    );
    let (mut points, mut within, mut total_error) = (0usize, 0usize, 0.0f64);
    for i in 0..n {
        for j in 0..n {
            let (x, y) = ((j as f64 + 0.5) / n as f64, (i as f64 + 0.5) / n as f64);
            let percept =
                PerceptFeatures::of(&Observation::Image(env.view_at(x, y)), &model.features)
                    .map_err(anyhow::Error::msg)?;
            let greedy = model.greedy(&percept);
            if params.goal.contains(x, y) {
                values.push(f64::NAN);
                continue;
            }
            values.push(greedy.value.unwrap_or(f64::NAN));
            let heading = f64::from(greedy.action[0]);
            let Action::Continuous(best) = env.optimal_action(x, y) else {
                continue;
            };
            let error = angle_between(heading, f64::from(best[0]));
            points += 1;
            total_error += error;
            let degrees = error.to_degrees();
            within += usize::from(degrees < 22.5);
            let _ = writeln!(
                csv,
                "{x},{y},{},{},{degrees},{},{},{},{},{},{}",
                // As the box's bounds, in the action's own precision.
                greedy.action[0],
                best[0],
                greedy.class,
                greedy.region.low[0],
                greedy.region.high[0],
                model.samples.get(greedy.class).copied().unwrap_or(0),
                greedy.value.map_or(String::new(), |v| v.to_string()),
                model.classifier.compatible(&percept).len(),
            );
            let length = w.min(h) / n as f64 * 0.6;
            let bucket = if degrees < 22.5 {
                0
            } else if degrees < 45.0 {
                1
            } else {
                2
            };
            arrows[bucket].push(render::Arrow {
                x: x * w - heading.cos() * length / 2.0,
                y: y * h - heading.sin() * length / 2.0,
                angle: heading,
                length,
            });
        }
    }
    let mut field = photo.clone();
    for (bucket, colour) in [Rgb([40, 90, 255]), Rgb([255, 150, 0]), Rgb([230, 20, 20])]
        .into_iter()
        .enumerate()
    {
        field = render::draw_arrows(&field, &arrows[bucket], colour)?;
    }
    let mark =
        |picture: &image::RgbImage| render::mark_region_ends(picture, &params.goal, params.start);
    let ends_caption = render::navigation_starts_caption(params.start);
    render::save_png(
        &render::with_caption(
            &mark(&field)?,
            &[
                "greedy heading against the straight line to the goal: blue < 22.5°, orange \
                 < 45°, red beyond"
                    .into(),
                ends_caption.clone(),
            ],
        )?,
        &dir.path().join("heading.png"),
    )?;
    super::maps::write_navigation_values(
        dir,
        params,
        &photo,
        &values,
        n,
        "V(view): best Q of the compatible joint classes",
    )?;
    dir.write("heading.csv", csv.as_bytes())?;
    write_partition(dir, &env, model)?;
    Ok(HeadingField {
        points,
        mean_error_degrees: if points > 0 {
            (total_error / points as f64).to_degrees()
        } else {
            0.0
        },
        within_22_5_degrees: within,
    })
}

/// `partition.png` (thesis Fig. 7.5, the image-to-action mapping): for eight views along the
/// diagonal of the photograph, the view and a strip of the headings [0, 2π) coloured by the Q of
/// the joint class each heading falls in (other action components at the greedy action's),
/// with a dark line where the class changes and a white tick at the greedy heading.
fn write_partition(
    dir: &RunDir,
    env: &vcp_core::env::Navigation,
    model: &RljcModel,
) -> anyhow::Result<()> {
    const ROW: u32 = 64;
    const STRIP: u32 = 360;
    let rows = 8u32;
    let (lo, hi) = (
        model.classifier.actions.low[0],
        model.classifier.actions.high[0],
    );
    let (q_min, q_max) = render::finite_range(&model.q);
    let mut canvas = image::RgbImage::from_pixel(ROW + 8 + STRIP, rows * (ROW + 4), Rgb([255; 3]));
    for r in 0..rows {
        let t = (f64::from(r) + 0.5) / f64::from(rows) * 0.8;
        let view = env.view_at(t, t);
        let percept = PerceptFeatures::of(&Observation::Image(view.clone()), &model.features)
            .map_err(anyhow::Error::msg)?;
        let greedy = model.greedy(&percept);
        let thumb = image::imageops::resize(&view, ROW, ROW, image::imageops::FilterType::Triangle);
        let top = r * (ROW + 4);
        image::imageops::replace(&mut canvas, &thumb, 0, i64::from(top));
        let tick = ((greedy.action[0] - lo) / (hi - lo) * STRIP as f32) as u32;
        let mut previous = None;
        for u in 0..STRIP {
            let mut action = greedy.action.clone();
            action[0] = lo + (hi - lo) * (u as f32 + 0.5) / STRIP as f32;
            let class = model.classifier.classify(&percept, &action);
            let colour = if previous.is_some_and(|p| p != class) {
                Rgb([20, 20, 20])
            } else {
                render::heat_colour(model.q[class], q_min, q_max)
            };
            previous = Some(class);
            for y in 0..ROW {
                let white = u.abs_diff(tick) <= 1 && !(10..ROW - 10).contains(&y);
                canvas.put_pixel(
                    ROW + 8 + u,
                    top + y,
                    if white { Rgb([255; 3]) } else { colour },
                );
            }
        }
    }
    let legend = render::with_colour_bar(&canvas, (q_min, q_max), "Q of the joint class")?;
    render::save_png(
        &render::with_caption(
            &legend,
            &[
                "views at (t, t) along the diagonal, t from 0.05 (top) to 0.75; headings 0 to 2π \
                 left to right (0 east, π/2 south)"
                    .into(),
                "a dark line where the joint class changes; a white tick at the greedy heading"
                    .into(),
            ],
        )?,
        &dir.path().join("partition.png"),
    )?;
    Ok(())
}

/// A stage's progress line.
fn stage_line(s: &JointStageReport, evaluated: &str) -> String {
    format!(
        "stage {}: {} joint classes, {} aliased, {} action splits{evaluated}, {:.1} s",
        s.stage, s.classes, s.aliased, s.action_features, s.elapsed_seconds
    )
}
