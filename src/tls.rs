//! TLS for both listeners (rustls with ring): certificates from PEM files, swapped without a
//! restart (SIGHUP, or a change of the files' modification times), optional client
//! certificates (mutual TLS).
//!
//! Each accepted TCP connection is handshaken in its own task with the configuration current at
//! that moment; connections already open keep theirs, so a reload never drops a stream. A failed
//! reload (a missing or mismatched file) keeps serving the previous certificate and logs why.

use std::io;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};
use std::time::{Duration, SystemTime};

use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, watch};
use tokio_rustls::TlsAcceptor;
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::rustls::server::WebPkiClientVerifier;
use tokio_rustls::rustls::{self, RootCertStore, ServerConfig};
pub use tokio_rustls::server::TlsStream;

use crate::config::TlsConfig;

/// A TLS configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// A PEM file could not be read or holds nothing usable.
    #[error("TLS {what} {path}: {reason}")]
    File {
        /// `certificate`, `private key` or `client CA`.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// rustls refused the combination (a key that does not match the certificate, ...).
    #[error("TLS configuration refused: {0}")]
    Rustls(String),
    /// Only one of `cert` and `key` is set.
    #[error("[server.tls] needs both `cert` and `key` (one is empty)")]
    Incomplete,
}

/// ring, as tonic's `tls-ring` client uses: it builds with a C compiler alone, where aws-lc-rs
/// (rustls' default, with post-quantum key exchange) needs cmake and a long C build. rustls
/// 0.23.48 deprecates ring's provider for lacking post-quantum key exchange; the classical
/// suites (X25519, P-256/384 with AES-GCM and ChaCha20-Poly1305) stay secure today.
#[allow(deprecated)]
pub(crate) fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

pub(crate) fn read_certs(
    what: &'static str,
    path: &Path,
) -> Result<Vec<CertificateDer<'static>>, TlsError> {
    let err = |reason: String| TlsError::File {
        what,
        path: path.to_path_buf(),
        reason,
    };
    let certs = CertificateDer::pem_file_iter(path)
        .map_err(|e| err(e.to_string()))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| err(e.to_string()))?;
    if certs.is_empty() {
        return Err(err("holds no PEM CERTIFICATE block".into()));
    }
    Ok(certs)
}

/// The PEM private key at `path`.
pub(crate) fn read_key(path: &Path) -> Result<PrivateKeyDer<'static>, TlsError> {
    PrivateKeyDer::from_pem_file(path).map_err(|e| TlsError::File {
        what: "private key",
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Builds a server configuration from the files of `cfg`, offering `alpn`.
pub fn server_config(cfg: &TlsConfig, alpn: &[&[u8]]) -> Result<ServerConfig, TlsError> {
    if cfg.cert.as_os_str().is_empty() || cfg.key.as_os_str().is_empty() {
        return Err(TlsError::Incomplete);
    }
    let chain = read_certs("certificate", &cfg.cert)?;
    let key = read_key(&cfg.key)?;
    let builder = ServerConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .map_err(|e| TlsError::Rustls(e.to_string()))?;
    let builder = if cfg.client_ca.as_os_str().is_empty() {
        builder.with_no_client_auth()
    } else {
        let mut roots = RootCertStore::empty();
        for c in read_certs("client CA", &cfg.client_ca)? {
            roots.add(c).map_err(|e| TlsError::File {
                what: "client CA",
                path: cfg.client_ca.clone(),
                reason: e.to_string(),
            })?;
        }
        let verifier = WebPkiClientVerifier::builder_with_provider(Arc::new(roots), provider())
            .build()
            .map_err(|e| TlsError::Rustls(e.to_string()))?;
        builder.with_client_cert_verifier(verifier)
    };
    let mut config = builder
        .with_single_cert(chain, key)
        .map_err(|e| TlsError::Rustls(e.to_string()))?;
    config.alpn_protocols = alpn.iter().map(|p| p.to_vec()).collect();
    Ok(config)
}

/// Which listener a configuration is for (they differ in ALPN only).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Listener {
    /// gRPC: HTTP/2 only.
    Grpc,
    /// The HTTP API: HTTP/1.1.
    Http,
}

impl Listener {
    fn alpn(self) -> &'static [&'static [u8]] {
        match self {
            Listener::Grpc => &[b"h2"],
            Listener::Http => &[b"http/1.1"],
        }
    }
}

/// The current server configurations, replaced on reload.
pub struct TlsState {
    files: TlsConfig,
    grpc: RwLock<Arc<ServerConfig>>,
    http: RwLock<Arc<ServerConfig>>,
    stamp: RwLock<Vec<Option<SystemTime>>>,
}

fn stamp(files: &TlsConfig) -> Vec<Option<SystemTime>> {
    [&files.cert, &files.key, &files.client_ca]
        .iter()
        .map(|p| std::fs::metadata(p).and_then(|m| m.modified()).ok())
        .collect()
}

/// The gRPC and HTTP configurations from one read of the files.
fn both(files: &TlsConfig) -> Result<(Arc<ServerConfig>, Arc<ServerConfig>), TlsError> {
    Ok((
        Arc::new(server_config(files, Listener::Grpc.alpn())?),
        Arc::new(server_config(files, Listener::Http.alpn())?),
    ))
}

impl TlsState {
    /// Loads the files of `files` (an error names the file and the problem).
    pub fn load(files: &TlsConfig) -> Result<Arc<Self>, TlsError> {
        let (grpc, http) = both(files)?;
        Ok(Arc::new(TlsState {
            grpc: RwLock::new(grpc),
            http: RwLock::new(http),
            stamp: RwLock::new(stamp(files)),
            files: files.clone(),
        }))
    }

    /// Re-reads the files; on failure the previous certificates stay in use.
    pub fn reload(&self) -> Result<(), TlsError> {
        let (grpc, http) = both(&self.files)?;
        *crate::sync::write(&self.grpc) = grpc;
        *crate::sync::write(&self.http) = http;
        *crate::sync::write(&self.stamp) = stamp(&self.files);
        Ok(())
    }

    fn changed(&self) -> bool {
        *crate::sync::read(&self.stamp) != stamp(&self.files)
    }

    fn acceptor(&self, which: Listener) -> TlsAcceptor {
        let c = match which {
            Listener::Grpc => crate::sync::read(&self.grpc).clone(),
            Listener::Http => crate::sync::read(&self.http).clone(),
        };
        TlsAcceptor::from(c)
    }

    fn reload_logged(&self, why: &str) {
        match self.reload() {
            Ok(()) => {
                tracing::info!(reason = why, cert = %self.files.cert.display(), "TLS certificates reloaded")
            }
            Err(e) => {
                tracing::error!(reason = why, error = %e, "TLS reload failed; still serving the previous certificates")
            }
        }
    }

    /// Reloads on SIGHUP and, every `reload_secs`, when a file's modification time changed;
    /// ends at shutdown.
    pub fn watch(self: Arc<Self>, mut shutdown: watch::Receiver<bool>) {
        let every = self.files.reload_secs;
        tokio::spawn(async move {
            #[cfg(unix)]
            let mut hup =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup()).ok();
            let mut tick = tokio::time::interval(Duration::from_secs(every.max(1)));
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                #[cfg(unix)]
                let hangup = async {
                    match hup.as_mut() {
                        Some(h) => {
                            h.recv().await;
                        }
                        None => std::future::pending().await,
                    }
                };
                #[cfg(not(unix))]
                let hangup = std::future::pending::<()>();
                let stop = async {
                    let _ = shutdown.wait_for(|s| *s).await;
                };
                tokio::select! {
                    _ = stop => break,
                    _ = hangup => self.reload_logged("SIGHUP"),
                    _ = tick.tick(), if every > 0 => {
                        if self.changed() {
                            self.reload_logged("files changed");
                        }
                    }
                }
            }
        });
    }
}

/// How long a client may take to finish its handshake.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// Accepts on `listener` and handshakes each connection in its own task; yields the established
/// streams. A failed handshake (wrong CA, no client certificate, plaintext) is logged at debug
/// level and dropped; it never blocks other connections.
pub fn incoming(
    listener: TcpListener,
    tls: Arc<TlsState>,
    which: Listener,
    mut shutdown: watch::Receiver<bool>,
) -> mpsc::Receiver<(TlsStream<TcpStream>, SocketAddr)> {
    let (tx, rx) = mpsc::channel(64);
    tokio::spawn(async move {
        loop {
            let stop = async {
                let _ = shutdown.wait_for(|s| *s).await;
            };
            let (tcp, peer) = tokio::select! {
                _ = stop => break,
                r = listener.accept() => match r {
                    Ok(c) => c,
                    Err(e) => {
                        // Out of file descriptors and the like: wait, as axum and tonic do.
                        tracing::warn!(error = %e, "accept failed");
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        continue;
                    }
                },
            };
            let acceptor = tls.acceptor(which);
            let tx = tx.clone();
            tokio::spawn(async move {
                match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(tcp)).await {
                    Ok(Ok(s)) => {
                        let _ = tx.send((s, peer)).await;
                    }
                    Ok(Err(e)) => tracing::debug!(%peer, error = %e, "TLS handshake failed"),
                    Err(_) => tracing::debug!(%peer, "TLS handshake timed out"),
                }
            });
        }
    });
    rx
}

/// The established TLS streams of [`incoming`] as an axum listener.
pub struct HttpsListener {
    /// Established streams.
    pub rx: mpsc::Receiver<(TlsStream<TcpStream>, SocketAddr)>,
    /// The bound address.
    pub local: SocketAddr,
}

impl axum::serve::Listener for HttpsListener {
    type Io = TlsStream<TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match self.rx.recv().await {
            Some(c) => c,
            // The accept loop ended (shutdown): wait for axum's graceful shutdown to stop us.
            None => std::future::pending().await,
        }
    }

    fn local_addr(&self) -> io::Result<Self::Addr> {
        Ok(self.local)
    }
}
