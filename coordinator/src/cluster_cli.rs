//! The cluster subcommands' flags, as clap parses them. Doc comments are the `--help` texts.
//!
//! Every setting can come from a flag, an environment variable or a config file (`--config` or
//! `VCP_CONFIG`), in that order of precedence.

use std::path::PathBuf;

/// How to reach a coordinator (workers and client commands).
#[derive(Debug, Clone, clap::Args)]
pub struct ConnectArgs {
    /// Coordinator URL, http:// or https:// [default: http://127.0.0.1:7878].
    #[arg(long, env = "VCP_COORDINATOR", value_name = "URL")]
    pub coordinator: Option<String>,
    /// The cluster's shared token (prefer --token-file or VCP_TOKEN: flags show in `ps`).
    #[arg(long, env = "VCP_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// A file holding the token (surrounding whitespace ignored).
    #[arg(long, env = "VCP_TOKEN_FILE", value_name = "FILE")]
    pub token_file: Option<PathBuf>,
    /// PEM CA certificate to check the coordinator's certificate against (https).
    #[arg(long, env = "VCP_TLS_CA", value_name = "FILE")]
    pub tls_ca: Option<PathBuf>,
    /// PEM client certificate, for mutual TLS (with --tls-key).
    #[arg(long, env = "VCP_TLS_CERT", value_name = "FILE")]
    pub tls_cert: Option<PathBuf>,
    /// PEM client key, for mutual TLS (with --tls-cert).
    #[arg(long, env = "VCP_TLS_KEY", value_name = "FILE")]
    pub tls_key: Option<PathBuf>,
    /// Name to check the coordinator's certificate against [default: the URL's host].
    #[arg(long, env = "VCP_TLS_DOMAIN", value_name = "NAME")]
    pub tls_domain: Option<String>,
    /// A TOML config file with any of these settings (see the README, "Cluster").
    #[arg(long, env = "VCP_CONFIG", value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// `vcp coordinator`.
#[derive(Debug, clap::Args)]
pub struct CoordinatorArgs {
    /// Address to listen on, e.g. 0.0.0.0:7878; port 0 picks a free port [default: 127.0.0.1:7878].
    #[arg(long, env = "VCP_LISTEN", value_name = "ADDR")]
    pub listen: Option<String>,
    /// Directory of the coordinator's database and artefacts (created if missing).
    #[arg(long, env = "VCP_DATA_DIR", value_name = "DIR")]
    pub data_dir: Option<PathBuf>,
    /// Write the bound address (HOST:PORT) to this file once listening.
    #[arg(long, value_name = "FILE")]
    pub address_file: Option<PathBuf>,
    /// The cluster's shared token; without one (and without --token-file) anyone who reaches
    /// the port can use the coordinator.
    #[arg(long, env = "VCP_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// A file holding the token.
    #[arg(long, env = "VCP_TOKEN_FILE", value_name = "FILE")]
    pub token_file: Option<PathBuf>,
    /// PEM server certificate: serve TLS (with --tls-key).
    #[arg(long, env = "VCP_TLS_CERT", value_name = "FILE")]
    pub tls_cert: Option<PathBuf>,
    /// PEM server key.
    #[arg(long, env = "VCP_TLS_KEY", value_name = "FILE")]
    pub tls_key: Option<PathBuf>,
    /// PEM CA: require client certificates it signed (mutual TLS).
    #[arg(long, env = "VCP_TLS_CLIENT_CA", value_name = "FILE")]
    pub tls_client_ca: Option<PathBuf>,
    /// Lease of a task without a heartbeat, in milliseconds [default: 15000]; an expired task
    /// is queued again within 1.25 leases.
    #[arg(long, env = "VCP_LEASE_MS", value_name = "MS")]
    pub lease_ms: Option<u64>,
    /// Attempts per task before its job fails with the worker's error [default: 4].
    #[arg(long, env = "VCP_RETRY_BUDGET", value_name = "N")]
    pub retry_budget: Option<u32>,
    /// Refuse a submitted job whose estimated memory exceeds this many MiB (its driver runs
    /// here) [default: three quarters of this machine's memory].
    #[arg(long, env = "VCP_MEMORY_MB", value_name = "MIB")]
    pub memory_mb: Option<u64>,
    /// Fraction of tasks (0 to 1, chosen by task hash) run on a second, distinct worker; an
    /// output is stored only once two workers returned the same bytes, and a worker outvoted
    /// gets no more tasks. Costs about (1 + F) times the compute [default: 0].
    #[arg(long, env = "VCP_VERIFY_FRACTION", value_name = "F")]
    pub verify_fraction: Option<f64>,
    /// A TOML config file with any of these settings.
    #[arg(long, env = "VCP_CONFIG", value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// `vcp worker`.
#[derive(Debug, clap::Args)]
pub struct WorkerArgs {
    /// Where the coordinator is and how to reach it.
    #[command(flatten)]
    pub connect: ConnectArgs,
    /// Tasks run at once (0: one per core) [default: 0].
    #[arg(long, env = "VCP_THREADS", value_name = "N")]
    pub threads: Option<usize>,
    /// Name shown by `vcp workers` [default: the host name].
    #[arg(long, env = "VCP_WORKER_NAME")]
    pub name: Option<String>,
    /// Serve this worker's cached pieces to other workers on this address, e.g.
    /// 127.0.0.1:0 (any free port) or 0.0.0.0:7879 (every interface) [default: serve none].
    #[arg(long, env = "VCP_WORKER_LISTEN", value_name = "HOST:PORT")]
    pub listen: Option<String>,
    /// The URL other workers reach this worker's piece service at [default: http://
    /// (https:// with --tls-cert) and the bound address; on every interface, this machine's
    /// address towards the coordinator].
    #[arg(long, env = "VCP_WORKER_ADVERTISE", value_name = "URL")]
    pub advertise: Option<String>,
    /// Also keep whole blobs (task inputs such as learning sets) in this directory, so a
    /// restarted worker fetches them again only if they fail verification.
    #[arg(long, env = "VCP_CACHE_DIR", value_name = "DIR")]
    pub cache_dir: Option<PathBuf>,
    /// Memory for cached blobs, in MiB; least recently used blobs are evicted [default: 1024].
    #[arg(long, env = "VCP_CACHE_MB", value_name = "MIB")]
    pub cache_mb: Option<u64>,
    /// Memory for running tasks, in MiB: tasks run at once only while their estimates fit
    /// together, and a task whose estimate alone exceeds it fails here (and is retried
    /// elsewhere) [default: three quarters of this machine's memory].
    #[arg(long, env = "VCP_MEMORY_MB", value_name = "MIB")]
    pub memory_mb: Option<u64>,
}

/// `vcp submit`.
#[derive(Debug, clap::Args)]
pub struct SubmitArgs {
    /// The job file (TOML); files it names are read here and sent with it.
    pub job: PathBuf,
    /// `--set` and `--seed`.
    #[command(flatten)]
    pub overrides: crate::cli::JobOverrideArgs,
    /// Follow the job until it finishes (exit code 0 only if it succeeds).
    #[arg(long)]
    pub watch: bool,
    /// Where the coordinator is and how to reach it.
    #[command(flatten)]
    pub connect: ConnectArgs,
}

/// `vcp status`.
#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// One job's id (default: every job).
    pub job: Option<String>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Where the coordinator is and how to reach it.
    #[command(flatten)]
    pub connect: ConnectArgs,
}

/// `vcp watch`.
#[derive(Debug, clap::Args)]
pub struct WatchArgs {
    /// The job's id, as `vcp submit` printed it (e.g. job-3).
    pub job: String,
    /// Print each status as one line of JSON (as `vcp status --json` gives it) instead of a
    /// progress bar.
    #[arg(long)]
    pub json: bool,
    /// Where the coordinator is and how to reach it.
    #[command(flatten)]
    pub connect: ConnectArgs,
}

/// `vcp cancel`.
#[derive(Debug, clap::Args)]
pub struct JobArgs {
    /// The job's id, as `vcp submit` printed it (e.g. job-3).
    pub job: String,
    /// Where the coordinator is and how to reach it.
    #[command(flatten)]
    pub connect: ConnectArgs,
}

/// `vcp result`.
#[derive(Debug, clap::Args)]
pub struct ResultArgs {
    /// The job's id.
    pub job: String,
    /// Directory to write the job's files to (new or empty).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Where the coordinator is and how to reach it.
    #[command(flatten)]
    pub connect: ConnectArgs,
}

/// `vcp workers`.
#[derive(Debug, clap::Args)]
pub struct WorkersArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Where the coordinator is and how to reach it.
    #[command(flatten)]
    pub connect: ConnectArgs,
}
