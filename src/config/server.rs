//! `[server]` and `[log]`.

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::Deserialize;

/// `[server]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ServerConfig {
    /// gRPC listen address (port 0 picks a free port).
    pub grpc_addr: SocketAddr,
    /// HTTP listen address (port 0 picks a free port).
    pub http_addr: SocketAddr,
    /// Directory of the database.
    pub data_dir: PathBuf,
    /// Largest accepted message, bytes.
    pub max_message_bytes: usize,
    /// Grace period for in-flight requests at shutdown, seconds.
    pub shutdown_timeout_secs: u64,
    /// Start on a non-loopback address without TLS or without tokens (`--insecure`).
    pub insecure: bool,
    /// `[server.tls]`.
    pub tls: TlsConfig,
    /// `[server.auth]`.
    pub auth: AuthConfig,
    /// `[server.limits]`.
    pub limits: LimitsConfig,
}

/// `[server.limits]`: admission limits (0 turns a rate off).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    /// Keyframes and pose updates per second, per token.
    pub keyframes_per_second: u32,
    /// Keyframes a token may send at once above its rate.
    pub keyframe_burst: u32,
    /// Place queries per second, per token.
    pub place_queries_per_second: u32,
    /// Place queries a token may send at once above its rate.
    pub place_query_burst: u32,
    /// Open `StreamKeyframes` streams per token.
    pub max_streams_per_token: usize,
    /// Open streams in total.
    pub max_streams: usize,
    /// Place queries whose networks run at once (0: half the cores, at least 1).
    pub place_query_concurrency: usize,
    /// Place queries that may wait for a slot; callers beyond are refused.
    pub place_query_queue: usize,
    /// Deadline of a unary request, seconds (0: none). Streams are not cut.
    pub request_timeout_secs: u64,
}

impl ServerConfig {
    /// Whether a listen address is reachable from other hosts (not loopback).
    pub fn exposed(&self) -> bool {
        !(self.grpc_addr.ip().is_loopback() && self.http_addr.ip().is_loopback())
    }
}

/// `[server.tls]`: PEM files; TLS is on when `cert` and `key` are set.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TlsConfig {
    /// Certificate chain (PEM), leaf first; "" = plaintext.
    pub cert: PathBuf,
    /// Private key (PEM: PKCS#8, PKCS#1 or SEC1).
    pub key: PathBuf,
    /// CA certificates (PEM) that client certificates must chain to; "" = no client
    /// certificates (mutual TLS off).
    pub client_ca: PathBuf,
    /// How often the files are checked for changes, seconds (0: only on SIGHUP).
    pub reload_secs: u64,
}

impl TlsConfig {
    /// Whether TLS is configured.
    pub fn enabled(&self) -> bool {
        !self.cert.as_os_str().is_empty() || !self.key.as_os_str().is_empty()
    }
}

/// `[server.auth]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AuthConfig {
    /// When requests must carry a token.
    pub mode: crate::auth::AuthMode,
    /// Whether `/metrics` needs a token (admin or unscoped viewer).
    pub protect_metrics: bool,
}

/// `[log]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LogConfig {
    /// `text` or `json`.
    pub format: LogFormat,
    /// tracing filter directive.
    pub filter: String,
}

/// Log output format.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line.
    Json,
}
