//! Opening a channel to a coordinator (or a peer worker): `http://` or `https://` (TLS,
//! optionally with a client certificate for mutual TLS), a bearer token attached to every call,
//! and [`TokenCheck`], the servers' side of that token.

use std::path::PathBuf;
use std::time::Duration;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};
use tonic::{Request, Status};

/// How to reach a coordinator.
#[derive(Debug, Clone, Default)]
pub struct ConnectOptions {
    /// `http://HOST:PORT` or `https://HOST:PORT`.
    pub url: String,
    /// The shared bearer token, if the coordinator requires one.
    pub token: Option<String>,
    /// PEM file of the CA that signed the coordinator's certificate (https only; without it the
    /// system's roots are not consulted, so give it for any self-run CA).
    pub tls_ca: Option<PathBuf>,
    /// PEM certificate and key of this client, for mutual TLS.
    pub tls_identity: Option<(PathBuf, PathBuf)>,
    /// The name the coordinator's certificate is checked against (default: the URL's host).
    pub tls_domain: Option<String>,
}

/// Why a channel could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    /// The URL or a TLS setting is unusable (the user's input).
    #[error("{0}")]
    Config(String),
    /// The coordinator did not answer.
    #[error("cannot reach the coordinator at {url}: {reason}")]
    Unreachable {
        /// Where we tried.
        url: String,
        /// The transport's account.
        reason: String,
    },
}

/// Adds `authorization: Bearer <token>` to every request (nothing when there is no token).
#[derive(Clone)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl BearerToken {
    /// The interceptor for `token`; refuses a token that cannot be a header value.
    pub fn new(token: Option<&str>) -> Result<Self, ConnectError> {
        let value = token
            .map(|t| {
                format!("Bearer {t}").parse().map_err(|_| {
                    ConnectError::Config(
                        "the token must be printable ASCII without line breaks".into(),
                    )
                })
            })
            .transpose()?;
        Ok(BearerToken(value))
    }
}

impl Interceptor for BearerToken {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(value) = &self.0 {
            request
                .metadata_mut()
                .insert(crate::AUTHORIZATION, value.clone());
        }
        Ok(request)
    }
}

/// Checks `authorization: Bearer <token>` on every call, in constant time: the interceptor of
/// every vcp server (coordinator services, a worker's piece service).
#[derive(Clone)]
pub struct TokenCheck {
    /// BLAKE3 of the expected token; `blake3::Hash` compares in constant time.
    expected: Option<blake3::Hash>,
}

impl TokenCheck {
    /// A check for `token` (none: every call passes).
    pub fn new(token: Option<&str>) -> Self {
        TokenCheck {
            expected: token.map(|t| blake3::hash(t.as_bytes())),
        }
    }
}

impl Interceptor for TokenCheck {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(expected) = self.expected else {
            return Ok(request);
        };
        let presented = request
            .metadata()
            .get(crate::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        match presented {
            None => Err(crate::ErrorKind::BadToken.status(
                "this coordinator requires a token: pass --token, --token-file or VCP_TOKEN",
            )),
            Some(token) if blake3::hash(token.as_bytes()) == expected => Ok(request),
            Some(_) => {
                Err(crate::ErrorKind::BadToken
                    .status("wrong token: it is not the coordinator's token"))
            }
        }
    }
}

fn read_file(what: &str, path: &PathBuf) -> Result<Vec<u8>, ConnectError> {
    std::fs::read(path)
        .map_err(|e| ConnectError::Config(format!("cannot read {what} {}: {e}", path.display())))
}

/// HTTP/2 flow-control windows and the largest frame a vcp node accepts, for clients and
/// servers alike: a 1 MiB piece or a multi-megabyte result then crosses in a few frames, without
/// waiting for window updates (h2's defaults are 64 KiB–2 MiB windows and 16 KiB frames).
pub const HTTP2_STREAM_WINDOW: u32 = 8 << 20;
/// See [`HTTP2_STREAM_WINDOW`].
pub const HTTP2_CONNECTION_WINDOW: u32 = 32 << 20;
/// See [`HTTP2_STREAM_WINDOW`].
pub const HTTP2_MAX_FRAME: u32 = 1 << 20;

/// The endpoint described by `options`, with TLS configured for `https://`.
pub fn endpoint(options: &ConnectOptions) -> Result<Endpoint, ConnectError> {
    let url = options.url.trim();
    let https = url.starts_with("https://");
    if !https && !url.starts_with("http://") {
        return Err(ConnectError::Config(format!(
            "coordinator URL {url:?} must start with http:// or https://"
        )));
    }
    let mut endpoint = Endpoint::from_shared(url.to_owned())
        .map_err(|e| ConnectError::Config(format!("coordinator URL {url:?} is invalid: {e}")))?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true)
        .http2_keep_alive_interval(Duration::from_secs(10))
        .keep_alive_timeout(Duration::from_secs(20))
        .keep_alive_while_idle(true)
        .initial_stream_window_size(HTTP2_STREAM_WINDOW)
        .initial_connection_window_size(HTTP2_CONNECTION_WINDOW)
        .max_frame_size(HTTP2_MAX_FRAME);
    if https {
        let mut tls = ClientTlsConfig::new();
        if let Some(ca) = &options.tls_ca {
            tls = tls.ca_certificate(Certificate::from_pem(read_file("CA certificate", ca)?));
        } else {
            tls = tls.with_enabled_roots();
        }
        if let Some((cert, key)) = &options.tls_identity {
            tls = tls.identity(Identity::from_pem(
                read_file("client certificate", cert)?,
                read_file("client key", key)?,
            ));
        }
        if let Some(domain) = &options.tls_domain {
            tls = tls.domain_name(domain.clone());
        }
        endpoint = endpoint
            .tls_config(tls)
            .map_err(|e| ConnectError::Config(format!("TLS configuration is unusable: {e}")))?;
    } else if options.tls_ca.is_some() || options.tls_identity.is_some() {
        return Err(ConnectError::Config(format!(
            "TLS files were given but the coordinator URL {url:?} is http://; use https://"
        )));
    }
    Ok(endpoint)
}

/// Connects now (fails fast when the coordinator is not there). A TLS problem no retry can
/// fix (see [`tls_problem`]) is a [`ConnectError::Config`].
pub async fn connect(options: &ConnectOptions) -> Result<Channel, ConnectError> {
    endpoint(options)?.connect().await.map_err(|e| {
        let reason = error_chain(&e);
        match tls_problem(&reason) {
            Some(problem) => ConnectError::Config(format!(
                "cannot use the coordinator at {}: {problem} ({reason})",
                options.url
            )),
            None => ConnectError::Unreachable {
                url: options.url.clone(),
                reason,
            },
        }
    })
}

/// What is wrong with a TLS set-up, recognised in the account of a failed call or connection
/// (rustls's words for the peer's certificate, or the alert the peer sent about ours): a
/// problem of configuration that no retry fixes, in words a person can act on.
pub fn tls_problem(account: &str) -> Option<&'static str> {
    const REFUSED_CERTIFICATE: &str = "the coordinator does not accept this node's client \
        certificate: it is not signed by the CA the coordinator trusts (its --tls-client-ca)";
    const NOT_FROM_OUR_CA: &str = "the coordinator's certificate is not signed by the CA given \
        with --tls-ca (without --tls-ca: by none of the public CAs compiled into vcp, so give \
        the CA of a private certificate with --tls-ca)";
    const PROBLEMS: &[(&str, &str)] = &[
        (
            "alert: CertificateRequired",
            "the coordinator requires a client certificate (mutual TLS): give --tls-cert and \
             --tls-key",
        ),
        ("alert: UnknownCA", REFUSED_CERTIFICATE),
        ("alert: BadCertificate", REFUSED_CERTIFICATE),
        ("alert: CertificateUnknown", REFUSED_CERTIFICATE),
        ("UnknownIssuer", NOT_FROM_OUR_CA),
        // A CA of the same name as the issuer, but another key.
        ("invalid peer certificate: BadSignature", NOT_FROM_OUR_CA),
        (
            "not valid for name",
            "the coordinator's certificate is not valid for the host name used: connect with a \
             name it lists, or give that name with --tls-domain",
        ),
        (
            "invalid peer certificate: Expired",
            "the coordinator's certificate has expired",
        ),
    ];
    PROBLEMS
        .iter()
        .find(|(marker, _)| account.contains(marker))
        .map(|(_, problem)| *problem)
}

/// What it means when every call over https sees its connection cut (CANCELLED) before any
/// answer: rustls does not always get to read the alert a refusing server sends.
pub const CONNECTIONS_CUT_OVER_TLS: &str = "the coordinator closes every connection as soon \
    as a call is made: over https a coordinator does so when it requires a client certificate \
    and none was given, or when it does not accept this node's client certificate; check \
    --tls-cert and --tls-key";

/// A failed call's message with the chain of its sources (where TLS problems are told).
pub fn status_account(status: &Status) -> String {
    let mut account = status.message().to_owned();
    if let Some(source) = std::error::Error::source(status) {
        let chain = error_chain(source);
        if !account.contains(&chain) {
            account.push_str(" (");
            account.push_str(&chain);
            account.push(')');
        }
    }
    account
}

/// An error and its sources on one line (tonic's transport errors hide the cause otherwise).
pub fn error_chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        let cause_text = cause.to_string();
        if !text.contains(&cause_text) {
            text.push_str(": ");
            text.push_str(&cause_text);
        }
        source = cause.source();
    }
    text
}
