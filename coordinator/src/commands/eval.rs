//! `vcp eval MODEL JOB.toml`: re-evaluate a learned model on a job's task.

use crate::UsageError;
use crate::cli::EvalArgs;
use vcp_shared::env::{EvaluationParams, EvaluationReport, evaluate_policy};
use vcp_shared::policy::load_model;
use vcp_shared::seed::Seed;
use vcp_worker::InProcessExecutor;

#[derive(serde::Deserialize)]
struct EvalSection {
    seed: Option<u64>,
    #[serde(default)]
    evaluation: Option<toml::Value>,
}

pub fn eval(args: EvalArgs) -> anyhow::Result<()> {
    let policy = load_model(&args.model).map_err(|e| UsageError(e.to_string()))?;
    let task = vcp_shared::job::load_task(&args.job)?;
    let text = std::fs::read_to_string(&args.job)?;
    let section: EvalSection = toml::from_str(&text)
        .map_err(|e| UsageError(format!("job file {} is invalid: {e}", args.job.display())))?;
    let mut params: EvaluationParams = match section.evaluation {
        Some(value) => value.try_into().map_err(|e| {
            UsageError(format!(
                "job file {}: [evaluation] is invalid: {e}",
                args.job.display()
            ))
        })?,
        None => EvaluationParams::default(),
    };
    if let Some(episodes) = args.episodes {
        params.episodes = episodes;
    }
    params
        .validate()
        .map_err(|(key, expected)| UsageError(format!("evaluation.{key}: expected {expected}")))?;
    let seed = Seed::job(args.seed.or(section.seed).unwrap_or(0)).child("eval");
    let executor = InProcessExecutor::new("eval", args.threads)?;
    let outcomes = evaluate_policy(&executor, &task, &policy, &params, seed)?;
    let report = EvaluationReport::from_outcomes(&outcomes);
    if let Some(path) = &args.outcomes {
        let mut csv = String::from("episode,success,steps,optimal_steps,return\n");
        for o in &outcomes {
            csv.push_str(&format!(
                "{},{},{},{},{}\n",
                o.episode,
                o.success,
                o.steps,
                o.optimal_steps.map_or(String::new(), |s| s.to_string()),
                o.total_reward
            ));
        }
        std::fs::write(path, csv)
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{} episodes on {}: {}",
            report.episodes,
            task.name(),
            report.summary()
        );
    }
    Ok(())
}
