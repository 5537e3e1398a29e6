//! The `q-learning` job: tabular Q-learning on a task with discrete observations, then an
//! evaluation of the greedy policy against the task's optimum.
//!
//! Outputs: `model.json` (Q-table and greedy policy), `q_table.csv`, `policy.txt` and
//! `policy.png` (the policy as arrows over the layout), `value.png` (a heat map of max Q),
//! `learning_curve.csv` and `.png` (steps, return and ε per training episode), `summary.png`,
//! `report.json` and `report.txt`.

use super::progress::{Plan, Progress, Reporting, Total};
use crate::run_dir::RunDir;
use anyhow::Context;
use serde::Serialize;
use std::fmt::Write as _;
use std::time::Instant;
use vcp_core::env::render::{Axis, Chart, Series};
use vcp_core::env::{
    EvaluationReport, GridLayout, TabularPolicy, TaskSpec, evaluate_policy, render,
};
use vcp_core::exec::{Executor, Shared};
use vcp_core::job::QLearningJob;
use vcp_core::rl::{EpisodeSummary, QTable, SolveOptions, q_learning, value_iteration};
use vcp_core::seed::Seed;

/// The learned model, as `model.json` stores it.
#[derive(Serialize)]
struct Model<'a> {
    kind: &'static str,
    format_version: u32,
    n_states: usize,
    n_actions: usize,
    /// Q(s, a), row-major by state.
    q: Vec<&'a [f64]>,
    policy: &'a [Option<usize>],
}

/// What `report.json` holds.
#[derive(Serialize)]
struct Report<'a> {
    #[serde(flatten)]
    header: super::ReportHeader<'a>,
    states: usize,
    training_episodes: u64,
    training_steps: u64,
    training_seconds: f64,
    evaluation: &'a EvaluationReport,
    /// The exact optimal policy (value iteration on the task's true MDP), run on the same
    /// episode seeds: the reference for tasks with noise, where shortest paths are a bound.
    optimal_policy_evaluation: &'a EvaluationReport,
    /// evaluation.mean_steps / optimal_policy_evaluation.mean_steps.
    steps_ratio_to_optimal_policy: Option<f64>,
    evaluation_seconds: f64,
}

/// What the driver counts: the training episodes.
pub fn plan(job: &QLearningJob) -> Plan {
    Plan {
        what: "training",
        unit: "episodes",
        total: Total::Exact(job.q_learning.episodes),
    }
}

/// Runs the job; returns the one-paragraph summary printed at the end.
pub fn run(
    job: &QLearningJob,
    executor: &impl Executor,
    dir: &RunDir,
    reporting: &Reporting,
) -> anyhow::Result<String> {
    let root = Seed::job(job.seed);
    let TaskSpec::Gridworld(grid) = &job.task else {
        anyhow::bail!("q-learning needs a gridworld task, not {}", job.task.name());
    };
    let mut env = grid.build().context("cannot build the task")?;
    let layout: GridLayout = env.layout().clone();

    // ALGORITHM: learn Q online, then evaluate the greedy policy as a batch of tasks.
    let started = Instant::now();
    let bar = Progress::planned(&plan(job), reporting);
    let mut recent = std::collections::VecDeque::new();
    let run = q_learning(
        &mut env,
        &job.q_learning,
        root.child("train"),
        &mut |e: &EpisodeSummary| {
            recent.push_back(e.terminated);
            if recent.len() > 50 {
                recent.pop_front();
            }
            let rate = recent.iter().filter(|&&t| t).count() as f64 / recent.len() as f64;
            bar.step(format!(
                "ε {:.2}, reached goal in {:.0}% of the last {}",
                e.epsilon,
                rate * 100.0,
                recent.len()
            ));
        },
    )?;
    bar.finish(String::new());
    let training_seconds = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let policy = TabularPolicy {
        actions: run.q.greedy_policy(),
    };
    // Both evaluations share the task's encoded form.
    let evaluation_task = Shared::from(job.task.clone());
    let evaluating = Progress::evaluating(reporting.terminal, job.evaluation.episodes);
    let outcomes = evaluate_policy(
        executor,
        evaluation_task.clone(),
        vcp_core::policy::Policy::Tabular(policy.clone()),
        &job.evaluation,
        root.child("eval"),
    )?;
    evaluating.clear();
    let evaluation = EvaluationReport::from_outcomes(&outcomes);
    let exact = value_iteration(
        &env.to_mdp(job.q_learning.discount)?,
        SolveOptions::default(),
    )?;
    let optimal_policy = TabularPolicy {
        actions: exact.policy,
    };
    let outcomes = evaluate_policy(
        executor,
        evaluation_task,
        vcp_core::policy::Policy::Tabular(optimal_policy.clone()),
        &job.evaluation,
        root.child("eval"),
    )?;
    let optimal_evaluation = EvaluationReport::from_outcomes(&outcomes);
    let steps_ratio_to_optimal_policy = match (evaluation.mean_steps, optimal_evaluation.mean_steps)
    {
        (Some(mine), Some(best)) if best > 0.0 => Some(mine / best),
        _ => None,
    };
    let evaluation_seconds = started.elapsed().as_secs_f64();

    // PLUMBING: outputs.
    let training_steps: u64 = run.episodes.iter().map(|e| e.steps as u64).sum();
    let report = Report {
        header: super::ReportHeader {
            job: &job.name,
            feature_config: None,
            kind: "q-learning",
            seed: job.seed,
            task: job.task.name(),
        },
        states: layout.n_states(),
        training_episodes: run.episodes.len() as u64,
        training_steps,
        training_seconds,
        evaluation: &evaluation,
        optimal_policy_evaluation: &optimal_evaluation,
        steps_ratio_to_optimal_policy,
        evaluation_seconds,
    };
    let summary = summary_text(job, &report, &evaluation);
    let model = Model {
        kind: "q-learning",
        format_version: 1,
        n_states: run.q.n_states(),
        n_actions: run.q.n_actions(),
        q: (0..run.q.n_states()).map(|s| run.q.row(s)).collect(),
        policy: &policy.actions,
    };
    dir.write("model.json", &serde_json::to_vec_pretty(&model)?)?;
    dir.write("q_table.csv", q_table_csv(&run.q, &layout).as_bytes())?;
    dir.write(
        "policy.txt",
        layout.render_policy(&policy.actions).as_bytes(),
    )?;
    dir.write(
        "learning_curve.csv",
        learning_curve_csv(&run.episodes).as_bytes(),
    )?;
    dir.write("report.json", &serde_json::to_vec_pretty(&report)?)?;
    let text = format!(
        "{summary}\n\ngreedy policy:\n{}",
        layout.render_policy(&policy.actions)
    );
    dir.write("report.txt", text.as_bytes())?;
    write_maps(dir, &job.task, &layout, &run.q, &policy, &run.episodes)?;
    Ok(summary)
}

fn summary_text(job: &QLearningJob, report: &Report, evaluation: &EvaluationReport) -> String {
    let fmt = |v: Option<f64>| v.map_or("n/a".to_owned(), |v| format!("{v:.2}"));
    let ratio = |r: Option<f64>| r.map_or("n/a".to_owned(), |r| format!("{r:.3}"));
    format!(
        "job        {} (q-learning, seed {})\n\
         task       {} with {} states\n\
         training   {} episodes, {} steps, {:.2} s\n\
         evaluation {} episodes: success {:.1}%, mean steps {} (shortest path {}, ratio {})\n\
         optimal    the exact optimal policy on the same episodes: mean steps {} (ratio {})",
        job.name,
        job.seed,
        report.header.task,
        report.states,
        report.training_episodes,
        report.training_steps,
        report.training_seconds,
        evaluation.episodes,
        evaluation.success_rate * 100.0,
        fmt(evaluation.mean_steps),
        fmt(evaluation.mean_optimal_steps),
        ratio(evaluation.steps_ratio),
        fmt(report.optimal_policy_evaluation.mean_steps),
        ratio(report.steps_ratio_to_optimal_policy),
    )
}

fn q_table_csv(q: &QTable, layout: &GridLayout) -> String {
    let mut out = String::from("state,row,column,q_up,q_right,q_down,q_left,greedy\n");
    for s in 0..q.n_states() {
        let (row, column) = layout.position(s);
        let _ = write!(out, "{s},{row},{column}");
        for v in q.row(s) {
            let _ = write!(out, ",{v}");
        }
        let greedy = q.greedy(s).map_or(String::new(), |a| a.to_string());
        let _ = writeln!(out, ",{greedy}");
    }
    out
}

fn learning_curve_csv(episodes: &[EpisodeSummary]) -> String {
    let mut out = String::from("episode,steps,return,terminated,epsilon\n");
    for e in episodes {
        let _ = writeln!(
            out,
            "{},{},{},{},{}",
            e.episode, e.steps, e.total_reward, e.terminated, e.epsilon
        );
    }
    out
}

/// `policy.png` (arrows over the grid), `value.png` (max_a Q as a heat map),
/// `learning_curve.png` (steps, return and ε, averaged over windows of episodes) and
/// `summary.png`.
fn write_maps(
    dir: &RunDir,
    task: &TaskSpec,
    layout: &GridLayout,
    q: &QTable,
    policy: &TabularPolicy,
    episodes: &[EpisodeSummary],
) -> anyhow::Result<()> {
    const CELL: u32 = 40;
    let background = render::grid_background(layout, CELL, None);
    let policy_map = render::grid_policy_map(layout, &policy.actions, &background, CELL)?;
    render::save_png(&policy_map, &dir.path().join("policy.png"))?;
    let values: Vec<f64> = (0..q.n_states()).map(|s| q.max(s)).collect();
    render::save_png(
        &render::grid_value_map(layout, &values, CELL, super::maps::VALUE_UNIT)?,
        &dir.path().join("value.png"),
    )?;
    let window = (episodes.len() / 100).max(1);
    let averaged = |f: &dyn Fn(&EpisodeSummary) -> f64| -> Vec<(f64, f64)> {
        episodes
            .chunks(window)
            .map(|chunk| {
                let x = chunk[chunk.len() - 1].episode as f64;
                (x, chunk.iter().map(f).sum::<f64>() / chunk.len() as f64)
            })
            .collect()
    };
    let mean_over = if window == 1 {
        "each episode".to_owned()
    } else {
        format!("mean over {window} episodes")
    };
    let chart = Chart {
        title: format!("Q-learning training ({mean_over})"),
        x: Axis::count("training episode"),
        left: Axis::real("steps per episode"),
        left_series: vec![Series::line("steps", averaged(&|e| e.steps as f64))],
        right: Some((
            Axis::real("return per episode; exploration ε"),
            vec![
                Series::line("return", averaged(&|e| e.total_reward)),
                Series::line("ε", averaged(&|e| e.epsilon)),
            ],
        )),
    };
    let curve = super::pictures::save_learning_curve(dir, &[chart])?;
    super::pictures::write_summary(dir, task, Some(&policy_map), &curve)?;
    Ok(())
}
