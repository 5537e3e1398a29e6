//! Resolving cluster settings: flag or environment variable (clap), then the config file, then
//! the default; and turning gRPC statuses into messages (and exit codes) a user can act on.

use crate::UsageError;
use crate::cluster_cli::ConnectArgs;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use vcp_proto::connect::ConnectOptions;

/// The default coordinator address.
pub const DEFAULT_COORDINATOR: &str = "http://127.0.0.1:7878";

/// A config file (`--config` / `VCP_CONFIG`): every key optional, unknown keys refused.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    /// Coordinator URL (workers, clients).
    pub coordinator: Option<String>,
    /// The shared token.
    pub token: Option<String>,
    /// A file holding it.
    pub token_file: Option<PathBuf>,
    /// CA of the coordinator's certificate (workers, clients).
    pub tls_ca: Option<PathBuf>,
    /// This node's certificate (coordinator: served; others: client identity for mTLS).
    pub tls_cert: Option<PathBuf>,
    /// This node's key.
    pub tls_key: Option<PathBuf>,
    /// Name the coordinator's certificate is checked against.
    pub tls_domain: Option<String>,
    /// Coordinator: CA of client certificates (mutual TLS).
    pub tls_client_ca: Option<PathBuf>,
    /// Coordinator: address to listen on.
    pub listen: Option<String>,
    /// Coordinator: data directory.
    pub data_dir: Option<PathBuf>,
    /// Coordinator: lease time in milliseconds.
    pub lease_ms: Option<u64>,
    /// Coordinator: attempts per task.
    pub retry_budget: Option<u32>,
    /// Coordinator: the memory budget of submitted jobs; worker: of running tasks (MiB).
    pub memory_mb: Option<u64>,
    /// Coordinator: fraction of tasks verified on a second worker.
    pub verify_fraction: Option<f64>,
    /// Worker: tasks at once.
    pub threads: Option<usize>,
    /// Worker: its name.
    pub name: Option<String>,
    /// Worker: address its piece service listens on.
    pub piece_listen: Option<String>,
    /// Worker: URL other workers reach its piece service at.
    pub advertise: Option<String>,
    /// Worker: directory of its blob cache.
    pub cache_dir: Option<PathBuf>,
    /// Worker: memory for cached blobs, in MiB.
    pub cache_mb: Option<u64>,
}

impl ConfigFile {
    /// Reads `path`, or gives the empty config when there is none. Relative paths inside
    /// are relative to the config file.
    pub fn load(path: Option<&Path>) -> anyhow::Result<ConfigFile> {
        let Some(path) = path else {
            return Ok(ConfigFile::default());
        };
        let text = std::fs::read_to_string(path)
            .map_err(|e| UsageError(format!("cannot read config file {}: {e}", path.display())))?;
        let mut config: ConfigFile = toml::from_str(&text)
            .map_err(|e| UsageError(format!("config file {} is invalid: {e}", path.display())))?;
        let base = path.parent().unwrap_or(Path::new("."));
        for file in [
            &mut config.token_file,
            &mut config.tls_ca,
            &mut config.tls_cert,
            &mut config.tls_key,
            &mut config.tls_client_ca,
            &mut config.data_dir,
            &mut config.cache_dir,
        ]
        .into_iter()
        .flatten()
        {
            *file = base.join(&*file);
        }
        Ok(config)
    }
}

/// The token from a flag/variable, else its file, else the config's token, else its file.
pub fn resolve_token(
    token: Option<&str>,
    token_file: Option<&Path>,
    config: &ConfigFile,
) -> anyhow::Result<Option<String>> {
    let from_file = |path: &Path| -> anyhow::Result<String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| UsageError(format!("cannot read token file {}: {e}", path.display())))?;
        let token = text.trim().to_owned();
        if token.is_empty() {
            return Err(UsageError(format!("token file {} is empty", path.display())).into());
        }
        Ok(token)
    };
    if let Some(token) = token {
        return Ok(Some(token.to_owned()));
    }
    if let Some(path) = token_file {
        return from_file(path).map(Some);
    }
    if let Some(token) = &config.token {
        return Ok(Some(token.clone()));
    }
    if let Some(path) = &config.token_file {
        return from_file(path).map(Some);
    }
    Ok(None)
}

/// Everything needed to open a channel to the coordinator.
pub fn connect_options(args: &ConnectArgs) -> anyhow::Result<ConnectOptions> {
    let config = ConfigFile::load(args.config.as_deref())?;
    connect_options_with(args, &config)
}

/// As [`connect_options`], with the config file already read.
pub fn connect_options_with(
    args: &ConnectArgs,
    config: &ConfigFile,
) -> anyhow::Result<ConnectOptions> {
    let token = resolve_token(args.token.as_deref(), args.token_file.as_deref(), config)?;
    let cert = args.tls_cert.clone().or_else(|| config.tls_cert.clone());
    let key = args.tls_key.clone().or_else(|| config.tls_key.clone());
    let tls_identity = match (cert, key) {
        (Some(cert), Some(key)) => Some((cert, key)),
        (None, None) => None,
        _ => {
            return Err(
                UsageError("--tls-cert and --tls-key go together (mutual TLS)".into()).into(),
            );
        }
    };
    Ok(ConnectOptions {
        url: args
            .coordinator
            .clone()
            .or_else(|| config.coordinator.clone())
            .unwrap_or_else(|| DEFAULT_COORDINATOR.to_owned()),
        token,
        tls_ca: args.tls_ca.clone().or_else(|| config.tls_ca.clone()),
        tls_identity,
        tls_domain: args
            .tls_domain
            .clone()
            .or_else(|| config.tls_domain.clone()),
    })
}

/// A current-thread-plus-pool tokio runtime for one command.
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("vcp-rt")
        .build()?)
}

/// A status from the coordinator as an error: the user's fault (exit 2) for a refused token,
/// a malformed job or an unknown id; exit 1 otherwise.
pub fn status_error(status: tonic::Status, url: &str) -> anyhow::Error {
    use vcp_proto::ErrorKind;
    let account = vcp_proto::connect::status_account(&status);
    if let Some(problem) = vcp_proto::connect::tls_problem(&account) {
        return UsageError(format!(
            "cannot use the coordinator at {url}: {problem} ({account})"
        ))
        .into();
    }
    let message = status.message().to_owned();
    match ErrorKind::of(&status) {
        Some(ErrorKind::BadToken) => UsageError(format!(
            "the coordinator at {url} refused the token: {message}"
        ))
        .into(),
        Some(ErrorKind::Forbidden) => UsageError(format!(
            "the coordinator at {url} refused access: {message}"
        ))
        .into(),
        Some(ErrorKind::InvalidRequest | ErrorKind::NotFound | ErrorKind::OtherVersion) => {
            UsageError(message).into()
        }
        Some(ErrorKind::OutOfRange) => UsageError(format!(
            "the coordinator at {url} refused a request too large: {message} (a message may \
             carry at most {} MiB)",
            vcp_proto::MAX_MESSAGE_BYTES >> 20
        ))
        .into(),
        Some(ErrorKind::Unavailable) => {
            anyhow::anyhow!("cannot reach the coordinator at {url}: {account}")
        }
        // A connection cut mid-call (h2's CANCEL) is also how a TLS server refuses a client
        // certificate before rustls can say so.
        Some(ErrorKind::CutOff) if url.starts_with("https://") => anyhow::anyhow!(
            "the coordinator at {url} closed the connection during the call ({account}); over \
             https this is also how a coordinator that requires a client certificate refuses a \
             missing or foreign one: check --tls-cert and --tls-key"
        ),
        _ => anyhow::anyhow!(
            "the coordinator at {url} answered {:?}: {account}",
            status.code()
        ),
    }
}
