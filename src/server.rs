//! Assembles and runs the servers: gRPC (loopd.v1 + health + reflection) and HTTP, over one
//! service and one store, with graceful shutdown.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::{ReceiverStream, TcpListenerStream};

use crate::api::grpc::GrpcApi;
use crate::api::http;
use crate::auth::AuthMode;
use crate::config::{Config, ServerConfig};
use crate::service::{AuthState, Service};
use crate::store::Store;
use crate::tls::{self, TlsState};

/// A started server.
pub struct RunningServer {
    /// Where gRPC listens.
    pub grpc_addr: SocketAddr,
    /// Where HTTP listens.
    pub http_addr: SocketAddr,
    /// The service both APIs call.
    pub service: Arc<Service>,
    shutdown: watch::Sender<bool>,
    tasks: Vec<JoinHandle<()>>,
    grace: Duration,
}

/// Failure to start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// The store could not be opened.
    #[error("cannot open the store: {0}")]
    Store(#[from] crate::error::Error),
    /// The loop-closure pipeline could not start (its threads). Models that fail to load (missing
    /// or corrupt weights or vocabulary) are reported after the ports open, by readiness and
    /// [`RunningServer::pipeline_failure`].
    #[error("cannot start the loop-closure pipeline: {0}")]
    Pipeline(String),
    /// TLS is configured but its files cannot be used.
    #[error("{0}; check [server.tls] (or --tls-cert/--tls-key/--tls-client-ca)")]
    Tls(#[from] tls::TlsError),
    /// A non-loopback listen address without TLS or tokens.
    #[error("{0}")]
    Insecure(String),
    /// A listen address could not be bound.
    #[error(
        "cannot listen on {addr} ({what}): {source}; is another loopd running? choose another address with --{what}-addr"
    )]
    Bind {
        /// `grpc` or `http`.
        what: &'static str,
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
}

/// Binds `addr` and returns the listener with the address it actually got (port 0 picks one).
async fn bind(
    what: &'static str,
    addr: SocketAddr,
) -> Result<(TcpListener, SocketAddr), StartError> {
    let err = |source| StartError::Bind { what, addr, source };
    let listener = TcpListener::bind(addr).await.map_err(err)?;
    let bound = listener.local_addr().map_err(err)?;
    Ok((listener, bound))
}

/// What a server listening beyond loopback lacks to be safe, as the message that says how to fix
/// it; `None` when it is safe (or loopback only).
pub fn exposure_problem(server: &ServerConfig, active_tokens: usize) -> Option<String> {
    if !server.exposed() {
        return None;
    }
    let mut missing = Vec::new();
    if !server.tls.enabled() {
        missing.push(
            "TLS: set [server.tls] cert and key (PEM files), or --tls-cert/--tls-key".to_string(),
        );
    }
    if server.auth.mode == AuthMode::Off {
        missing.push(
            "authentication: [server.auth] mode is \"off\"; use \"auto\" or \"required\"".into(),
        );
    } else if active_tokens == 0 {
        missing.push(format!(
            "a token: run `loopd token create --role admin --name admin --data-dir {}` (and robot \
             tokens with --role robot --map MAP)",
            server.data_dir.display()
        ));
    }
    if missing.is_empty() {
        return None;
    }
    Some(format!(
        "refusing to listen on {} / {} (not loopback) without {}; or pass --insecure (only on a \
         network you trust entirely)",
        server.grpc_addr,
        server.http_addr,
        missing.join(", and ")
    ))
}

/// Opens the store and starts both servers; returns once they listen.
pub async fn start(config: &Config) -> Result<RunningServer, StartError> {
    let (store, active_tokens) = tokio::task::spawn_blocking({
        let dir = config.server.data_dir.clone();
        move || -> crate::error::Result<(Store, usize)> {
            let store = Store::open(&dir)?;
            let now = crate::store::unix_now();
            let active = store.tokens()?.iter().filter(|t| t.is_active(now)).count();
            Ok((store, active))
        }
    })
    .await
    .map_err(|e| crate::error::Error::Internal(e.to_string()))??;
    if let Some(problem) = exposure_problem(&config.server, active_tokens) {
        if config.server.insecure {
            tracing::warn!("INSECURE: {problem}");
            tracing::warn!(
                "INSECURE: anyone who can reach this host can read, write and delete every map"
            );
        } else {
            return Err(StartError::Insecure(problem));
        }
    }
    let tls_state = if config.server.tls.enabled() {
        Some(TlsState::load(&config.server.tls)?)
    } else {
        None
    };
    let auth = AuthState::new(config.server.auth.mode, config.server.exposed());
    let pipeline_config = config.pipeline.clone();
    let service =
        tokio::task::spawn_blocking(move || Service::with_pipeline(store, pipeline_config))
            .await
            .map_err(|e| StartError::Pipeline(format!("pipeline start panicked: {e}")))?
            .map_err(|e| StartError::Pipeline(e.to_string()))?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let limits = crate::service::Limits::new(&config.server.limits, cores);
    let service = Arc::new(service.with_auth(auth).with_limits(limits));
    let (shutdown_tx, shutdown_rx) = watch::channel(false);
    let max = config.server.max_message_bytes;

    let (grpc_listener, grpc_addr) = bind("grpc", config.server.grpc_addr).await?;
    let (http_listener, http_addr) = bind("http", config.server.http_addr).await?;

    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    // The first answer already says whether the models are still loading.
    report_health(&health_reporter, &service).await;
    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(loopd_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .map_err(|e| crate::error::Error::Internal(format!("reflection: {e}")))?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(loopd_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()
        .map_err(|e| crate::error::Error::Internal(format!("reflection: {e}")))?;
    let grpc_api = GrpcApi::new(service.clone(), shutdown_rx.clone());
    let admin = grpc_api.clone().into_admin_server();
    let api = grpc_api.into_server(max);

    let mut grpc_shutdown = shutdown_rx.clone();
    let mut grpc_builder = tonic::transport::Server::builder();
    if config.server.limits.request_timeout_secs > 0 {
        // tonic's deadline covers the answer's headers: a stream's body is not cut.
        grpc_builder = grpc_builder.timeout(Duration::from_secs(
            config.server.limits.request_timeout_secs,
        ));
    }
    let grpc_routes = grpc_builder
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(api)
        .add_service(admin);
    let grpc_stop = async move {
        let _ = grpc_shutdown.wait_for(|s| *s).await;
    };
    let grpc_task = match &tls_state {
        None => tokio::spawn(async move {
            let r = grpc_routes
                .serve_with_incoming_shutdown(TcpListenerStream::new(grpc_listener), grpc_stop)
                .await;
            if let Err(e) = r {
                tracing::error!(error = %e, "gRPC server failed");
            }
        }),
        Some(t) => {
            let rx = tls::incoming(
                grpc_listener,
                t.clone(),
                tls::Listener::Grpc,
                shutdown_rx.clone(),
            );
            let streams = ReceiverStream::new(rx).map(|(s, _)| Ok::<_, std::io::Error>(s));
            tokio::spawn(async move {
                let r = grpc_routes
                    .serve_with_incoming_shutdown(streams, grpc_stop)
                    .await;
                if let Err(e) = r {
                    tracing::error!(error = %e, "gRPC server failed");
                }
            })
        }
    };

    let router = http::router(
        service.clone(),
        http::HttpOptions {
            max_body_bytes: max,
            protect_metrics: config.server.auth.protect_metrics,
            request_timeout: Duration::from_secs(config.server.limits.request_timeout_secs),
        },
    );
    let mut http_shutdown = shutdown_rx.clone();
    let http_stop = async move {
        let _ = http_shutdown.wait_for(|s| *s).await;
    };
    let http_task = match &tls_state {
        None => tokio::spawn(async move {
            let r = axum::serve(http_listener, router)
                .with_graceful_shutdown(http_stop)
                .await;
            if let Err(e) = r {
                tracing::error!(error = %e, "HTTP server failed");
            }
        }),
        Some(t) => {
            let listener = tls::HttpsListener {
                rx: tls::incoming(
                    http_listener,
                    t.clone(),
                    tls::Listener::Http,
                    shutdown_rx.clone(),
                ),
                local: http_addr,
            };
            tokio::spawn(async move {
                let r = axum::serve(listener, router)
                    .with_graceful_shutdown(http_stop)
                    .await;
                if let Err(e) = r {
                    tracing::error!(error = %e, "HTTP server failed");
                }
            })
        }
    };
    if let Some(t) = &tls_state {
        t.clone().watch(shutdown_rx.clone());
    }
    spawn_readiness_probe(service.clone(), health_reporter, shutdown_rx.clone());

    tracing::info!(%grpc_addr, %http_addr, tls = tls_state.is_some(), mutual_tls = !config.server.tls.client_ca.as_os_str().is_empty(), auth = ?config.server.auth.mode, data_dir = %config.server.data_dir.display(), "loopd listening");
    Ok(RunningServer {
        grpc_addr,
        http_addr,
        service,
        shutdown: shutdown_tx,
        tasks: vec![grpc_task, http_task],
        grace: Duration::from_secs(config.server.shutdown_timeout_secs),
    })
}

impl RunningServer {
    /// Resolves with the reason when the pipeline's models fail to load (never otherwise):
    /// `loopd serve` then stops with that error.
    pub async fn pipeline_failure(&self) -> String {
        let mut state = self.service.pipeline().model_state();
        loop {
            if let crate::pipeline::ModelState::Failed(e) = &*state.borrow_and_update() {
                return e.clone();
            }
            if state.changed().await.is_err() {
                std::future::pending::<()>().await;
            }
        }
    }

    /// Stops taking new work, lets in-flight commits finish (up to the grace period), and returns
    /// when both servers have stopped.
    pub async fn shutdown(self) {
        self.service.begin_shutdown();
        let _ = self.shutdown.send(true);
        let all = futures::future::join_all(self.tasks);
        if tokio::time::timeout(self.grace, all).await.is_err() {
            tracing::warn!(
                grace_secs = self.grace.as_secs(),
                "shutdown grace period elapsed; stopping anyway"
            );
        }
        self.service.stop_pipeline().await;
        tracing::info!("loopd stopped");
    }
}

/// How often the store's ability to commit is probed.
const PROBE_EVERY: Duration = Duration::from_secs(5);

/// The gRPC health services: the server's (`""`) and `loopd.v1.LoopClosure`.
const HEALTH_SERVICES: [&str; 2] = [
    "",
    <loopd_proto::v1::loop_closure_server::LoopClosureServer<GrpcApi> as tonic::server::NamedService>::NAME,
];

/// Sets gRPC health from [`Service::not_ready`].
async fn report_health(health: &tonic_health::server::HealthReporter, service: &Service) {
    let status = if service.not_ready().is_none() {
        tonic_health::ServingStatus::Serving
    } else {
        tonic_health::ServingStatus::NotServing
    };
    for n in HEALTH_SERVICES {
        health.set_service_status(n, status).await;
    }
}

/// Probes the store now and every [`PROBE_EVERY`], and reports the answer in gRPC health
/// (`""` and `loopd.v1.LoopClosure`) and `/readyz`.
fn spawn_readiness_probe(
    service: Arc<Service>,
    health: tonic_health::server::HealthReporter,
    mut shutdown: watch::Receiver<bool>,
) {
    let mut models = service.pipeline().model_state();
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(PROBE_EVERY);
        loop {
            let stop = async {
                let _ = shutdown.wait_for(|s| *s).await;
            };
            // A change of the models' state (loaded, failed) is reported at once.
            let loaded = async {
                if models.changed().await.is_err() {
                    std::future::pending::<()>().await;
                }
            };
            tokio::select! {
                _ = stop => {
                    for n in HEALTH_SERVICES {
                        health.set_service_status(n, tonic_health::ServingStatus::NotServing).await;
                    }
                    break;
                }
                _ = loaded => report_health(&health, &service).await,
                _ = tick.tick() => {
                    let _ = service.probe_store().await;
                    report_health(&health, &service).await;
                }
            }
        }
    });
}

/// Resolves on SIGINT or SIGTERM.
pub async fn termination_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(s) => s,
                Err(_) => {
                    let _ = ctrl_c.await;
                    return;
                }
            };
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn server(grpc: &str, http: &str) -> ServerConfig {
        let mut c = Config::defaults().unwrap().server;
        c.grpc_addr = grpc.parse().unwrap();
        c.http_addr = http.parse().unwrap();
        c
    }

    #[test]
    fn loopback_needs_nothing_and_an_exposed_address_needs_tls_and_a_token() {
        let local = server("127.0.0.1:50051", "[::1]:8080");
        assert_eq!(exposure_problem(&local, 0), None);
        let mut exposed = server("0.0.0.0:50051", "127.0.0.1:8080");
        let p = exposure_problem(&exposed, 0).unwrap();
        assert!(
            p.contains("TLS") && p.contains("loopd token create") && p.contains("--insecure"),
            "{p}"
        );
        exposed.tls.cert = "cert.pem".into();
        exposed.tls.key = "key.pem".into();
        let p = exposure_problem(&exposed, 0).unwrap();
        assert!(
            !p.contains("TLS:") && p.contains("loopd token create"),
            "{p}"
        );
        assert_eq!(exposure_problem(&exposed, 1), None);
        exposed.auth.mode = AuthMode::Off;
        assert!(exposure_problem(&exposed, 1).unwrap().contains("\"off\""));
    }
}
