//! `vcp render JOB.toml -o DIR`: what the agent of a job will see, before any learning.

use crate::UsageError;
use crate::cli::RenderArgs;
use crate::drivers;
use crate::run_dir::RunDir;
use std::fmt::Write as _;
use vcp_shared::env::{Observation, render, sample_observations, task_pictures};
use vcp_shared::job::{Job, load_job, load_task};
use vcp_shared::seed::Seed;

pub fn render(args: RenderArgs) -> anyhow::Result<()> {
    let task = load_task(&args.job)?;
    let dir = RunDir::create(&args.out).map_err(|e| UsageError(e.to_string()))?;
    let mut written = Vec::new();
    for (name, picture) in task_pictures(&task)? {
        let file = format!("{name}.png");
        render::save_png(&picture, &dir.path().join(&file))?;
        written.push(file);
    }
    let samples = sample_observations(&task, args.episodes, args.steps, Seed::job(args.seed))?;
    let mut index = String::from("episode\tstep\ttrue state\tobservation\n");
    for sample in &samples {
        let shown = match &sample.observation {
            Observation::Image(img) => {
                let file = format!("observation-{}-{}.png", sample.episode, sample.step);
                render::save_png(img, &dir.path().join(&file))?;
                written.push(file.clone());
                format!("{file} ({}×{})", img.width(), img.height())
            }
            Observation::Vector(v) => format!("{v:?}"),
            Observation::Discrete(i) => format!("state {i}"),
        };
        let _ = writeln!(
            index,
            "{}\t{}\t{:?}\t{shown}",
            sample.episode, sample.step, sample.true_state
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
