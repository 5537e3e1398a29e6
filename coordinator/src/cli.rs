//! The command line, as clap parses it. Doc comments here are the `--help` texts.

use crate::job_overrides::JobOverride;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// vcp learns visual control policies: mappings from camera images straight to actions, by
/// reinforcement learning (RLVC, V-API, RLJC).
#[derive(Debug, Parser)]
#[command(name = "vcp", version, propagate_version = true)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a job on this machine and write its model and report to a directory.
    Run(RunArgs),
    /// List the built-in tasks and their parameters.
    Tasks(TasksArgs),
    /// List every key of a job kind's file: its type, default and meaning.
    Keys(KeysArgs),
    /// Write sample observations and maps of a job's task, to check what the agent will see.
    Render(RenderArgs),
    /// Detect an image's local features: print the keypoint count, draw them with -o.
    Features(FeaturesArgs),
    /// Predict with an Extra-Trees model (from an extra-trees job) on a CSV file.
    Predict(PredictArgs),
    /// Print the action a learned model chooses for an image.
    Act(ActArgs),
    /// Re-evaluate a learned model on a job's task.
    Eval(EvalArgs),
    /// Run a coordinator: the cluster's jobs, task queue and artefacts.
    Coordinator(crate::cluster_cli::CoordinatorArgs),
    /// Run a worker: pull tasks from a coordinator and run them.
    Worker(crate::cluster_cli::WorkerArgs),
    /// Submit a job to a coordinator; prints its id.
    Submit(crate::cluster_cli::SubmitArgs),
    /// Show jobs on a coordinator (a table, or --json).
    Status(crate::cluster_cli::StatusArgs),
    /// Follow a job until it finishes.
    Watch(crate::cluster_cli::WatchArgs),
    /// Cancel a job: its tasks stop everywhere.
    Cancel(crate::cluster_cli::JobArgs),
    /// Download a finished job's files (model, report, plots) to a directory.
    Result(crate::cluster_cli::ResultArgs),
    /// List the workers of a coordinator with their load and last heartbeat.
    Workers(crate::cluster_cli::WorkersArgs),
    /// Print shell completions, e.g. `vcp completions bash > ~/.local/share/bash-completion/completions/vcp`.
    Completions(CompletionsArgs),
    /// Print vcp's manual page (roff), or write one page per command with --out.
    Man(ManArgs),
}

impl Command {
    /// Whether the command runs on this machine alone, opening no network connection.
    pub fn is_local(&self) -> bool {
        matches!(
            self,
            Command::Run(_)
                | Command::Tasks(_)
                | Command::Keys(_)
                | Command::Render(_)
                | Command::Features(_)
                | Command::Predict(_)
                | Command::Act(_)
                | Command::Eval(_)
                | Command::Completions(_)
                | Command::Man(_)
        )
    }
}

/// `vcp run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// The job file (TOML). See examples/ for one per kind.
    pub job: PathBuf,
    /// `--set` and `--seed`.
    #[command(flatten)]
    pub overrides: JobOverrideArgs,
    /// Output directory [default: runs/<job-name>-<UTC timestamp>]. Must be new or empty.
    // The doc comment is the --help text, placeholders and all; rustdoc would read them as tags.
    #[allow(rustdoc::invalid_html_tags)]
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Worker threads for the job's tasks (0: one per core; at most 1024).
    #[arg(long, default_value_t = 0, value_parser = thread_count)]
    pub threads: usize,
    /// Refuse a job whose estimated memory exceeds this many MiB [default: three quarters of
    /// this machine's memory].
    #[arg(long, value_name = "MIB")]
    pub memory_mb: Option<u64>,
    /// Print no progress, only the final summary.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Changes to a job file's keys from the command line (`vcp run`, `vcp submit`).
#[derive(Debug, clap::Args)]
pub struct JobOverrideArgs {
    /// The job's root seed instead of the file's `seed` (applied after every --set).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(i64).range(0..))]
    pub seed: Option<i64>,
    /// Set a key of the job file, the value typed as TOML types it (repeatable, applied in
    /// order, checked like the file's own keys): --set rlvc.interactions=2000
    /// --set task.visual-gridworld.photo=kite.png (a value that is not TOML is a string).
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = JobOverride::parse)]
    pub set: Vec<JobOverride>,
}

impl JobOverrideArgs {
    /// Every override, in the order they apply.
    pub fn overrides(&self) -> Vec<JobOverride> {
        let mut all = self.set.clone();
        all.extend(self.seed.map(JobOverride::seed));
        all
    }
}

/// `vcp completions`.
#[derive(Debug, clap::Args)]
pub struct CompletionsArgs {
    /// The shell to complete vcp's commands and flags in.
    #[arg(value_enum)]
    pub shell: clap_complete::Shell,
}

/// `vcp man`.
#[derive(Debug, clap::Args)]
pub struct ManArgs {
    /// Write vcp.1 and one page per command (vcp-run.1, …) to this directory (created if
    /// missing; pages already there are replaced), e.g. ~/.local/share/man/man1.
    #[arg(long, short)]
    pub out: Option<std::path::PathBuf>,
}

/// `vcp tasks`.
#[derive(Debug, clap::Args)]
pub struct TasksArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `vcp keys`.
#[derive(Debug, clap::Args)]
pub struct KeysArgs {
    /// The job kind, as in `kind = "..."` [default: every kind].
    #[arg(value_parser = clap::builder::PossibleValuesParser::new(crate::job_keys::job_kinds()))]
    pub kind: Option<String>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `vcp render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// The job file whose `[task.*]` section is shown (any kind).
    pub job: PathBuf,
    /// Output directory (created; must be new or empty).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Random-walk episodes to sample observations from.
    #[arg(long, default_value_t = 3)]
    pub episodes: usize,
    /// Steps per random-walk episode.
    #[arg(long, default_value_t = 5)]
    pub steps: usize,
    /// Seed of the random walks.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also write every cell's view (`views/state-N.png`) and the grid's dynamics and optimal
    /// moves (`views.json`): a visual gridworld as a whole, for baselines outside vcp.
    #[arg(long)]
    pub views: bool,
}

/// `vcp act`.
#[derive(Debug, clap::Args)]
pub struct ActArgs {
    /// The model: a run directory or its `model.json`.
    pub model: PathBuf,
    /// The image (PNG or JPEG).
    pub image: PathBuf,
    /// Also print the visual class and the Q-value of every action.
    #[arg(long, short)]
    pub verbose: bool,
}

/// `vcp eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// One or more models (run directories or their `model.json`), then the job file whose
    /// task and `[evaluation]` section to evaluate them on: `vcp eval runs/x-*/ job.toml`
    /// evaluates every run the pattern matches.
    #[arg(required = true, num_args = 2.., value_name = "MODEL... JOB.toml")]
    pub paths: Vec<PathBuf>,
    /// Episodes (default: the job's `[evaluation] episodes`).
    #[arg(long)]
    pub episodes: Option<u64>,
    /// Seed of the evaluation episodes (default: the job's seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Worker threads (0: one per core; at most 1024).
    #[arg(long, default_value_t = 0, value_parser = thread_count)]
    pub threads: usize,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// Also write every episode's outcome to this CSV file (episode, success, steps, optimal
    /// steps, return): where the mean hides a few long episodes, this shows them. One model only.
    #[arg(long, value_name = "FILE")]
    pub outcomes: Option<PathBuf>,
}

/// `vcp features`.
#[derive(Debug, clap::Args)]
pub struct FeaturesArgs {
    /// The image (PNG or JPEG).
    pub image: PathBuf,
    /// Write the image with its keypoints drawn (circles at their scale, a tick for orientation).
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Interest point detector: "auto" (DoG calibrated on the image), "dog", "harris" or "dense".
    #[arg(long, default_value = "auto")]
    pub detector: String,
    /// Local descriptor: "sift" or "jet".
    #[arg(long, default_value = "sift")]
    pub descriptor: String,
    /// Keep at most this many keypoints, the strongest first (0: all).
    #[arg(long, default_value_t = 300)]
    pub max_keypoints: usize,
}

/// `vcp predict`.
#[derive(Debug, clap::Args)]
pub struct PredictArgs {
    /// The model: an extra-trees run directory, or its `model.bin` (with `columns.json` beside it).
    pub model: PathBuf,
    /// The CSV file: a header row naming at least the model's attribute columns.
    pub csv: PathBuf,
    /// Write the predictions here instead of standard output.
    #[arg(long, short)]
    pub out: Option<PathBuf>,
}

/// `--threads`: a count up to [`vcp_core::limits::MAX_THREADS`] (clap names the flag).
pub fn thread_count(text: &str) -> Result<usize, String> {
    let n: usize = text
        .parse()
        .map_err(|_| format!("a thread count, not {text:?}"))?;
    check_threads(n)
}

/// A thread count up to [`vcp_core::limits::MAX_THREADS`], or why not.
pub fn check_threads(n: usize) -> Result<usize, String> {
    vcp_core::limits::at_most(
        n,
        vcp_core::limits::MAX_THREADS,
        "more threads than any machine's cores only cost memory",
    )?;
    Ok(n)
}
