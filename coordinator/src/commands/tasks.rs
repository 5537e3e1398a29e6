//! `vcp tasks`: the built-in tasks and their parameters.

use crate::cli::TasksArgs;
use vcp_core::env::catalog;

pub fn tasks(args: TasksArgs) -> anyhow::Result<()> {
    let tasks = catalog();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&tasks)?);
        return Ok(());
    }
    for task in &tasks {
        println!("{} ({}) — {}", task.name, task.thesis, task.summary);
        println!("  observation: {}", task.observation);
        println!("  actions:     {}", task.actions);
        println!(
            "  parameters ([task.{}] in a job file; key, default, meaning):",
            task.name
        );
        let width = task.params.iter().map(|p| p.name.len()).max().unwrap_or(0);
        for p in &task.params {
            println!("    {:width$}  {:<22} {}", p.name, p.default_text(), p.doc);
        }
        println!();
    }
    Ok(())
}
