//! The gRPC link to a loopd server.
//!
//! [`stream::run`] keeps one `StreamKeyframes` stream open, sends keyframes with a bounded number
//! in flight, and holds each one until the server acknowledges it (the server acknowledges only
//! after its commit). If the link drops it reconnects with backoff and resends every
//! unacknowledged keyframe; the server acknowledges an identical resend again, so nothing is lost
//! or stored twice.

pub mod stream;

use std::time::Duration;

use loopd_proto::connect::{AuthedChannel, Bearer, ClientTls};
use loopd_proto::v1::loop_closure_client::LoopClosureClient;
use tonic::transport::Endpoint;

/// A client of the loopd service that sends the bearer token with every call.
pub type Client = LoopClosureClient<AuthedChannel>;

/// How to reach a secured server: TLS files and the token.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ConnectArgs {
    /// Bearer token (`loopd token create`), sent as `authorization: Bearer <token>`.
    #[arg(long, env = "LOOPD_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// CA certificate (PEM) that signed the server's certificate; needed for https:// URLs.
    #[arg(long, env = "LOOPD_CA_CERT")]
    pub ca_cert: Option<std::path::PathBuf>,
    /// Client certificate (PEM) for mutual TLS.
    #[arg(long, env = "LOOPD_CLIENT_CERT", requires = "client_key")]
    pub client_cert: Option<std::path::PathBuf>,
    /// Client private key (PEM) for mutual TLS.
    #[arg(long, env = "LOOPD_CLIENT_KEY", requires = "client_cert")]
    pub client_key: Option<std::path::PathBuf>,
}

/// Where and how to connect.
#[derive(Debug, Clone)]
pub struct Target {
    /// The endpoint, with TLS when the URL is https://.
    pub endpoint: Endpoint,
    /// The token interceptor.
    pub bearer: Bearer,
}

impl Target {
    /// The target for `url` with `args`.
    pub fn new(url: &str, args: &ConnectArgs) -> Result<Self, LinkError> {
        let bad = |reason: String| LinkError::BadUrl {
            url: url.to_string(),
            reason,
        };
        let tls = ClientTls {
            ca_cert: args.ca_cert.clone(),
            client_cert: args.client_cert.clone(),
            client_key: args.client_key.clone(),
        };
        Ok(Target {
            endpoint: tls.apply(endpoint(url)?).map_err(bad)?,
            bearer: Bearer::new(args.token.as_deref()).map_err(bad)?,
        })
    }

    /// A plaintext target without a token.
    pub fn plain(url: &str) -> Result<Self, LinkError> {
        Self::new(url, &ConnectArgs::default())
    }
}

/// Errors of the link.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The URL is not a valid gRPC endpoint.
    #[error(
        "invalid server URL or connection flags for `{url}`: {reason} (expected e.g. http://127.0.0.1:50051, or https://HOST:50051 with --ca-cert)"
    )]
    BadUrl {
        /// The URL given.
        url: String,
        /// Why it is invalid.
        reason: String,
    },
    /// The server could not be reached within the reconnect deadline.
    #[error("cannot reach the loopd server at {url} ({reason}); is `loopd serve` running there?")]
    Unreachable {
        /// The server URL.
        url: String,
        /// The last connection error.
        reason: String,
    },
    /// The server answered a call with an error.
    #[error("the server refused {call}: {status}")]
    Refused {
        /// The call.
        call: &'static str,
        /// The server's status.
        status: tonic::Status,
    },
}

impl LinkError {
    /// `map_err` adapter for a unary call: the server's error status as [`LinkError::Refused`].
    pub fn refused(call: &'static str) -> impl FnOnce(tonic::Status) -> Self {
        move |status| Self::Refused { call, status }
    }
}

/// The endpoint for `url`, with keep-alive so a dead link is noticed.
pub fn endpoint(url: &str) -> Result<Endpoint, LinkError> {
    let bad = |reason: String| LinkError::BadUrl {
        url: url.to_string(),
        reason,
    };
    let e = Endpoint::from_shared(url.to_string()).map_err(|e| bad(e.to_string()))?;
    Ok(e.connect_timeout(Duration::from_secs(5))
        .http2_keep_alive_interval(Duration::from_secs(10))
        .keep_alive_timeout(Duration::from_secs(10))
        .keep_alive_while_idle(true))
}

/// Connects, retrying with exponential backoff until `deadline` has passed.
pub async fn connect(target: &Target, deadline: Duration) -> Result<Client, LinkError> {
    let endpoint = &target.endpoint;
    let start = std::time::Instant::now();
    let mut wait = Duration::from_millis(100);
    loop {
        match endpoint.connect().await {
            Ok(ch) => {
                return Ok(
                    LoopClosureClient::with_interceptor(ch, target.bearer.clone())
                        .max_decoding_message_size(usize::MAX)
                        .max_encoding_message_size(usize::MAX),
                );
            }
            Err(e) => {
                if start.elapsed() >= deadline {
                    return Err(LinkError::Unreachable {
                        url: endpoint.uri().to_string(),
                        reason: format!(
                            "{e}: {}",
                            std::error::Error::source(&e)
                                .map(|s| s.to_string())
                                .unwrap_or_default()
                        ),
                    });
                }
                tracing::debug!(error = %e, wait_ms = wait.as_millis() as u64, "connect failed; retrying");
                tokio::time::sleep(wait).await;
                wait = (wait * 2).min(Duration::from_secs(2));
            }
        }
    }
}
