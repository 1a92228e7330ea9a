//! Assembles and runs the servers: gRPC (loopd.v1 + health + reflection) and HTTP, over one
//! service and one store, with graceful shutdown.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio_stream::wrappers::TcpListenerStream;

use crate::api::grpc::GrpcApi;
use crate::api::http;
use crate::config::Config;
use crate::service::Service;
use crate::store::Store;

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
    /// The loop-closure pipeline could not start (missing weights, vocabulary, bad backend).
    #[error("cannot start the loop-closure pipeline: {0}")]
    Pipeline(String),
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

/// Opens the store and starts both servers; returns once they listen.
pub async fn start(config: &Config) -> Result<RunningServer, StartError> {
    let store = tokio::task::spawn_blocking({
        let dir = config.server.data_dir.clone();
        move || Store::open(&dir)
    })
    .await
    .map_err(|e| crate::error::Error::Internal(e.to_string()))??;
    let pipeline_config = config.pipeline.clone();
    let service =
        tokio::task::spawn_blocking(move || Service::with_pipeline(store, pipeline_config))
            .await
            .map_err(|e| StartError::Pipeline(format!("pipeline start panicked: {e}")))?
            .map_err(|e| StartError::Pipeline(e.to_string()))?;
    let service = Arc::new(service);
    let (shutdown_tx, shutdown_rx) = watch::channel(false);
    let max = config.server.max_message_bytes;

    let (grpc_listener, grpc_addr) = bind("grpc", config.server.grpc_addr).await?;
    let (http_listener, http_addr) = bind("http", config.server.http_addr).await?;

    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    health_reporter
        .set_serving::<loopd_proto::v1::loop_closure_server::LoopClosureServer<GrpcApi>>()
        .await;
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
    let api = GrpcApi::new(service.clone(), shutdown_rx.clone()).into_server(max);

    let mut grpc_shutdown = shutdown_rx.clone();
    let grpc_task = tokio::spawn(async move {
        let result = tonic::transport::Server::builder()
            .add_service(health_service)
            .add_service(reflection_v1)
            .add_service(reflection_v1alpha)
            .add_service(api)
            .serve_with_incoming_shutdown(TcpListenerStream::new(grpc_listener), async move {
                let _ = grpc_shutdown.wait_for(|s| *s).await;
            })
            .await;
        if let Err(e) = result {
            tracing::error!(error = %e, "gRPC server failed");
        }
    });

    let router = http::router(service.clone(), max);
    let mut http_shutdown = shutdown_rx.clone();
    let http_task = tokio::spawn(async move {
        let result = axum::serve(http_listener, router)
            .with_graceful_shutdown(async move {
                let _ = http_shutdown.wait_for(|s| *s).await;
            })
            .await;
        if let Err(e) = result {
            tracing::error!(error = %e, "HTTP server failed");
        }
    });

    tracing::info!(%grpc_addr, %http_addr, data_dir = %config.server.data_dir.display(), "loopd listening");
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
