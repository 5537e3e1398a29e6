//! `vcp completions SHELL` and `vcp man`: the command line's own description (clap's), as shell
//! completions and manual pages, so they never drift from the flags.

use crate::UsageError;
use crate::cli::{Cli, CompletionsArgs, ManArgs};
use anyhow::Context;
use clap::CommandFactory;

pub fn completions(args: CompletionsArgs) -> anyhow::Result<()> {
    let mut command = Cli::command();
    clap_complete::generate(args.shell, &mut command, "vcp", &mut std::io::stdout());
    Ok(())
}

pub fn man(args: ManArgs) -> anyhow::Result<()> {
    let command = Cli::command();
    let Some(dir) = args.out else {
        clap_mangen::Man::new(command)
            .render(&mut std::io::stdout())
            .context("cannot write the manual page to standard output")?;
        return Ok(());
    };
    std::fs::create_dir_all(&dir).map_err(|e| {
        UsageError(format!(
            "cannot create the directory {}: {e}",
            dir.display()
        ))
    })?;
    clap_mangen::generate_to(command, &dir).map_err(|e| {
        UsageError(format!(
            "cannot write manual pages to {}: {e}",
            dir.display()
        ))
    })?;
    println!("manual pages in {} (vcp.1, vcp-run.1, …)", dir.display());
    Ok(())
}
