//! One module per subcommand.

mod act;
mod client;
mod connect;
mod coordinator;
mod eval;
mod features;
mod keys;
mod manual;
mod predict;
mod render;
mod run;
mod tasks;
mod worker;

use crate::cli::{Cli, Command};

/// Runs the parsed command.
pub fn dispatch(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run(args) => run::run(args),
        Command::Tasks(args) => tasks::tasks(args),
        Command::Keys(args) => keys::keys(args),
        Command::Render(args) => render::render(args),
        Command::Features(args) => features::features(args),
        Command::Predict(args) => predict::predict(args),
        Command::Act(args) => act::act(args),
        Command::Eval(args) => eval::eval(args),
        Command::Coordinator(args) => coordinator::coordinator(args),
        Command::Worker(args) => worker::worker(args),
        Command::Submit(args) => client::submit(args),
        Command::Status(args) => client::status(args),
        Command::Watch(args) => client::watch(args),
        Command::Cancel(args) => client::cancel(args),
        Command::Result(args) => client::result(args),
        Command::Workers(args) => client::workers(args),
        Command::Completions(args) => manual::completions(args),
        Command::Man(args) => manual::man(args),
    }
}
