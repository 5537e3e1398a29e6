//! `vcp render JOB.toml -o DIR`: what the agent of a job will see, before any learning.

use crate::UsageError;
use crate::cli::RenderArgs;
use crate::drivers;
use crate::run_dir::RunDir;
use anyhow::Context as _;
use std::fmt::Write as _;
use vcp_core::env::{
    Move, Observation, TaskSpec, TrueState, VisualGridworldParams, render, sample_observations,
    task_pictures,
};
use vcp_core::job::{Job, load_job, load_task};
use vcp_core::seed::Seed;

/// A true state as `observations.tsv` columns: their names and values.
fn state_columns(state: &TrueState) -> ([&'static str; 2], [String; 2]) {
    match *state {
        TrueState::Cell { row, column } => {
            (["row", "column"], [row, column].map(|v| v.to_string()))
        }
        TrueState::Position { x, y } => (["x", "y"], [x, y].map(|v| v.to_string())),
        TrueState::Car { position, speed } => (
            ["position", "speed"],
            [position, speed].map(|v| v.to_string()),
        ),
        TrueState::Pose { place, heading } => (
            ["place", "heading"],
            [place, heading].map(|v| v.to_string()),
        ),
    }
}

pub fn render(args: RenderArgs) -> anyhow::Result<()> {
    let observations = (args.episodes as u64).saturating_mul(args.steps as u64);
    vcp_core::limits::at_most(
        observations,
        vcp_core::limits::MAX_RENDER_OBSERVATIONS,
        "each observation is an image file written",
    )
    .map_err(|e| UsageError(format!("--episodes × --steps: {e}")))?;
    let task = load_task(&args.job)?;
    let views_of = match &task {
        TaskSpec::VisualGridworld(params) if args.views => Some(params),
        other if args.views => {
            return Err(UsageError(format!(
                "--views needs a visual-gridworld task, but this job's task is {}",
                other.name()
            ))
            .into());
        }
        _ => None,
    };
    let dir = RunDir::create(&args.out).map_err(|e| UsageError(e.to_string()))?;
    let mut written = Vec::new();
    for (name, picture) in task_pictures(&task)? {
        let file = format!("{name}.png");
        render::save_png(&picture, &dir.path().join(&file))?;
        written.push(file);
    }
    if let Some(params) = views_of {
        written.extend(write_views(params, &dir)?);
    }
    let samples = sample_observations(&task, args.episodes, args.steps, Seed::job(args.seed))?;
    let mut index = String::new();
    for (n, sample) in samples.iter().enumerate() {
        let (state_names, state) = state_columns(&sample.true_state);
        let (observation_names, observation) = match &sample.observation {
            Observation::Image(img) => {
                let file = format!("observation-{}-{}.png", sample.episode, sample.step);
                render::save_png(img, &dir.path().join(&file))?;
                written.push(file.clone());
                let names = ["image", "width", "height"].map(String::from).to_vec();
                (
                    names,
                    vec![file, img.width().to_string(), img.height().to_string()],
                )
            }
            Observation::Vector(v) => (
                (0..v.len()).map(|i| format!("percept_{i}")).collect(),
                v.iter().map(|x| x.to_string()).collect(),
            ),
            Observation::Discrete(i) => (vec!["observation".to_owned()], vec![i.to_string()]),
        };
        // One task, one kind of state and of observation: the first row names the columns.
        if n == 0 {
            let _ = writeln!(
                index,
                "episode\tstep\t{}\t{}",
                state_names.join("\t"),
                observation_names.join("\t")
            );
        }
        let _ = writeln!(
            index,
            "{}\t{}\t{}\t{}",
            sample.episode,
            sample.step,
            state.join("\t"),
            observation.join("\t")
        );
    }
    dir.write("observations.tsv", index.as_bytes())?;
    written.push("observations.tsv".into());
    // What the job's learner will perceive, when the job names one with visual features.
    let perception = match load_job(&args.job)
        .ok()
        .as_ref()
        .and_then(Job::feature_config)
    {
        Some(config) => drivers::perception::check(&task, config, &dir)?,
        None => None,
    };
    if perception.is_some() {
        written.push(drivers::perception::PERCEPTION_FILE.into());
    }
    println!(
        "{} task: {} files in {} ({} sample observations)",
        task.name(),
        written.len(),
        dir.path().display(),
        samples.len()
    );
    if let Some(check) = &perception {
        println!("{}", drivers::perception::summary_line(check));
    }
    Ok(())
}

/// `views.json` and `views/state-N.png`: every cell of a visual gridworld with its view, where
/// each move leads, and the moves that start a shortest path, so that a learner outside vcp
/// (the pixel baseline of `bench/generalisation`) sees and is judged on exactly vcp's task.
fn write_views(params: &VisualGridworldParams, dir: &RunDir) -> anyhow::Result<Vec<String>> {
    let env = params.build()?;
    let layout = env.layout();
    let starts = layout.starts();
    std::fs::create_dir(dir.path().join("views"))?;
    let mut cells = Vec::with_capacity(layout.n_states());
    let mut written = Vec::with_capacity(layout.n_states() + 1);
    for state in 0..layout.n_states() {
        let file = format!("views/state-{state}.png");
        let view = env.view_of(state).context("a cell without a view")?;
        render::save_png(view, &dir.path().join(&file))?;
        let (row, column) = layout.position(state);
        cells.push(serde_json::json!({
            "state": state,
            "row": row,
            "column": column,
            "start": starts.contains(&state),
            "goal": layout.is_goal(state),
            "steps_to_goal": layout.distance(state),
            "optimal_actions": layout.optimal_actions(state),
            "next": Move::ALL.map(|m| layout.moved(state, m)),
            "view": file,
        }));
        written.push(file);
    }
    let table = serde_json::json!({
        "task": "visual-gridworld",
        "actions": Move::ALL.map(|m| format!("{m:?}").to_lowercase()),
        "goal_reward": params.goal_reward,
        "step_reward": params.step_reward,
        "slip": params.slip,
        "cells": cells,
    });
    dir.write("views.json", &serde_json::to_vec_pretty(&table)?)?;
    written.push("views.json".into());
    Ok(written)
}
