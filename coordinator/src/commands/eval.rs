//! `vcp eval MODEL... JOB.toml`: re-evaluate learned models on a job's task.

use crate::UsageError;
use crate::cli::EvalArgs;
use vcp_core::env::{EpisodeOutcome, EvaluationParams, EvaluationReport, evaluate_policy};
use vcp_core::policy::load_model;
use vcp_core::seed::Seed;
use vcp_worker::InProcessExecutor;

#[derive(serde::Deserialize)]
struct EvalSection {
    seed: Option<u64>,
    #[serde(default)]
    evaluation: Option<toml::Value>,
}

pub fn eval(args: EvalArgs) -> anyhow::Result<()> {
    let Some((job, models)) = args.paths.split_last() else {
        return Err(UsageError("vcp eval needs a model and a job file".into()).into());
    };
    if models.is_empty() {
        return Err(UsageError(format!(
            "vcp eval needs a model before the job file {}",
            job.display()
        ))
        .into());
    }
    if models.len() > 1 && args.outcomes.is_some() {
        return Err(UsageError(format!(
            "--outcomes writes the episodes of one model, but {} were given",
            models.len()
        ))
        .into());
    }
    if !job.is_file() {
        return Err(UsageError(format!(
            "the last argument of vcp eval is the job file, but {} is not a file{}",
            job.display(),
            if job.is_dir() {
                " (a run directory? put the job file after the models)"
            } else {
                ""
            }
        ))
        .into());
    }
    // Every model is read before any is evaluated, so a bad path fails at once.
    let policies = models
        .iter()
        .map(|m| load_model(m).map_err(|e| UsageError(e.to_string())))
        .collect::<Result<Vec<_>, _>>()?;
    let task = vcp_core::job::load_task(job)?;
    let text = std::fs::read_to_string(job)?;
    let section: EvalSection = toml::from_str(&text)
        .map_err(|e| UsageError(format!("job file {} is invalid: {e}", job.display())))?;
    let mut params: EvaluationParams = match section.evaluation {
        Some(value) => value.try_into().map_err(|e| {
            UsageError(format!(
                "job file {}: [evaluation] is invalid: {e}",
                job.display()
            ))
        })?,
        None => EvaluationParams::default(),
    };
    if let Some(episodes) = args.episodes {
        params.episodes = episodes;
    }
    params
        .validate()
        .map_err(|e| UsageError(e.within("evaluation").to_string()))?;
    let seed = Seed::job(args.seed.or(section.seed).unwrap_or(0)).child("eval");
    let executor = InProcessExecutor::new("eval", args.threads)?;
    let mut reports = Vec::with_capacity(policies.len());
    // Every model's evaluation shares the task's encoded form.
    let task = vcp_core::exec::Shared::from(task);
    for (model, policy) in models.iter().zip(policies) {
        let outcomes = evaluate_policy(&executor, task.clone(), policy, &params, seed)?;
        if let Some(path) = &args.outcomes {
            write_outcomes(path, &outcomes)?;
        }
        let report = EvaluationReport::from_outcomes(&outcomes);
        if !args.json {
            let line = format!(
                "{} episodes on {}: {}",
                report.episodes,
                task.name(),
                report.summary()
            );
            if models.len() > 1 {
                println!("{}: {line}", model.display());
            } else {
                println!("{line}");
            }
        }
        reports.push(report);
    }
    if args.json {
        match reports.as_slice() {
            [one] => println!("{}", serde_json::to_string_pretty(one)?),
            several => {
                let listed: Vec<serde_json::Value> = models
                    .iter()
                    .zip(several)
                    .map(|(model, report)| {
                        serde_json::json!({ "model": model.display().to_string(), "report": report })
                    })
                    .collect();
                println!("{}", serde_json::to_string_pretty(&listed)?);
            }
        }
    }
    Ok(())
}

fn write_outcomes(path: &std::path::Path, outcomes: &[EpisodeOutcome]) -> anyhow::Result<()> {
    let mut csv = String::from("episode,success,steps,optimal_steps,return\n");
    for o in outcomes {
        csv.push_str(&format!(
            "{},{},{},{},{}\n",
            o.episode,
            o.success,
            o.steps,
            o.optimal_steps.map_or(String::new(), |s| s.to_string()),
            o.total_reward
        ));
    }
    std::fs::write(path, csv).map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))
}
