//! One module per subcommand.

mod run;
mod tasks;

use crate::cli::{Cli, Command};

/// Runs the parsed command.
pub fn dispatch(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run(args) => run::run(args),
        Command::Tasks(args) => tasks::tasks(args),
    }
}
