//! Wiring: the RewardCritic service behind the auth interceptor, gRPC health
//! (no token, reflects loading and shutdown), reflection, TLS, and a graceful
//! shutdown that drains with its own deadline and then stores every session.

use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio_stream::StreamExt;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::server::TcpIncoming;
use tonic::transport::{Certificate, Identity, Server, ServerTlsConfig};
use tonic_health::ServingStatus;

use crate::auth::Auth;
use crate::handlers::Handlers;
use crate::idle::{CountStreams, IdleIo};
use crate::pb::reward_critic_server::RewardCriticServer;
use crate::pb::FILE_DESCRIPTOR_SET;
use crate::registry::{Limits, Registry};
use crate::store::Store;
use crate::web::{self, Web};

/// Idle time before the kernel probes a connection's peer. A backstop only: the
/// HTTP/2 pings (`--keepalive-interval`, default 30 s) find a gone peer first; this
/// catches a peer that went away before the HTTP/2 handshake finished.
const TCP_KEEPALIVE: Duration = Duration::from_secs(60);

/// The gRPC service name health reports on (besides the whole server, "").
pub const SERVICE_NAME: &str = "reward_critic.v1.RewardCritic";

/// PEM certificate chain and private key, and the CA that client certificates
/// must chain to (mutual TLS; `None`: clients present none).
#[derive(Clone, Debug)]
pub struct Tls {
    pub cert_pem: Vec<u8>,
    pub key_pem: Vec<u8>,
    pub client_ca_pem: Option<Vec<u8>>,
}

#[derive(Clone, Debug)]
pub struct ServerConfig {
    pub data_dir: PathBuf,
    pub auth: Auth,
    pub tls: Option<Tls>,
    pub limits: Limits,
    /// Largest gRPC message in either direction (bigger ones: OUT_OF_RANGE).
    pub max_message_bytes: usize,
    /// How long shutdown waits for in-flight calls and open streams.
    pub shutdown_timeout: Duration,
    /// Log streamed samples before answering (durable across a crash).
    pub sample_log: bool,
    /// Close a connection with no call in flight after this long (`None`: never).
    pub max_connection_idle: Option<Duration>,
    /// HTTP/2 ping interval, and how long a ping may go unanswered before the
    /// connection is closed.
    pub keepalive: (Duration, Duration),
    /// Sessions without a call this long leave memory until their next call (`None`: never).
    pub session_idle_unload: Option<Duration>,
    /// Seconds without a call after which a session created without a ttl is deleted (`None`: never).
    pub session_ttl: Option<u64>,
    /// The HTTP listener (`/metrics` and the session page); `None`: none.
    pub web: Option<WebConfig>,
}

/// Where the HTTP listener binds, and the Prometheus recorder it renders.
#[derive(Clone)]
pub struct WebConfig {
    pub addr: std::net::SocketAddr,
    pub metrics: Option<metrics_exporter_prometheus::PrometheusHandle>,
}

impl std::fmt::Debug for WebConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WebConfig").field("addr", &self.addr).field("metrics", &self.metrics.is_some()).finish()
    }
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            data_dir: PathBuf::from("./reward-critic-data"),
            auth: Auth::disabled(),
            tls: None,
            limits: Limits::default(),
            max_message_bytes: 64 << 20,
            shutdown_timeout: Duration::from_secs(10),
            sample_log: true,
            max_connection_idle: Some(Duration::from_secs(600)),
            keepalive: (Duration::from_secs(30), Duration::from_secs(10)),
            session_idle_unload: Some(Duration::from_secs(300)),
            session_ttl: None,
            web: None,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("data dir: {0}")]
    Store(std::io::Error),
    #[error("cannot start the HTTP listener on {0}: {1}")]
    Web(std::net::SocketAddr, std::io::Error),
    #[error("transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    #[error("reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("server task failed: {0}")]
    Join(#[from] tokio::task::JoinError),
    #[error("{0} sessions could not be stored at shutdown")]
    Unstored(usize),
}

/// Serves on `listener` until `shutdown` resolves, then drains (at most
/// `shutdown_timeout`) and stores every session.
///
/// # Errors
/// When the data dir cannot be opened, TLS is misconfigured, or the transport fails.
pub async fn run(listener: TcpListener, config: ServerConfig, shutdown: impl Future<Output = ()>) -> Result<(), RunError> {
    crate::heap::mmap_large_blocks();
    let store = Store::open(&config.data_dir).map_err(RunError::Store)?;
    let store = if config.sample_log { store } else { store.without_sample_log() };
    let registry = Arc::new(
        Registry::new(store, config.limits.clone())
            .with_idle_unload(config.session_idle_unload)
            .with_default_ttl(config.session_ttl),
    );
    // Aborted when `run` returns: a browser's keep-alive connection must not hold shutdown.
    let _web = match &config.web {
        Some(w) => {
            let listener = TcpListener::bind(w.addr).await.map_err(|e| RunError::Web(w.addr, e))?;
            let addr = listener.local_addr().map_or(w.addr, |a| a);
            let app = web::router(Web { registry: registry.clone(), auth: config.auth.clone(), metrics: w.metrics.clone() });
            tracing::info!(%addr, "sessions page on http://{addr}/, metrics on http://{addr}/metrics");
            Some(AbortOnDrop(tokio::spawn(async move {
                if let Err(e) = axum::serve(listener, app).await {
                    tracing::error!(error = %e, "HTTP listener failed");
                }
            })))
        }
        None => None,
    };

    let (health, health_service) = tonic_health::server::health_reporter();
    for name in ["", SERVICE_NAME] {
        health.set_service_status(name, ServingStatus::NotServing).await;
    }
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    // Both versions: grpcio-reflection and older tools still speak v1alpha.
    let (reflection_v1, reflection_v1alpha) = (reflection().build_v1()?, reflection().build_v1alpha()?);
    let critic = RewardCriticServer::new(Handlers::new(registry.clone()).with_auth(config.auth.clone()))
        .max_decoding_message_size(config.max_message_bytes)
        .max_encoding_message_size(config.max_message_bytes);
    let auth = config.auth.clone();
    let critic = InterceptedService::new(critic, move |req| auth.check(req));

    // HTTP/2 pings close connections whose peer went away (half-open ones too);
    // `idle` closes live ones that stay without a call.
    let mut builder =
        Server::builder().http2_keepalive_interval(Some(config.keepalive.0)).http2_keepalive_timeout(Some(config.keepalive.1));
    if let Some(tls) = &config.tls {
        let mut tls_config = ServerTlsConfig::new().identity(Identity::from_pem(&tls.cert_pem, &tls.key_pem));
        if let Some(ca) = &tls.client_ca_pem {
            // Optional at the handshake, so that health checks need no certificate; a
            // certificate that is presented must chain to the CA, and RewardCritic calls
            // without a token need one (the auth interceptor).
            tls_config = tls_config.client_ca_root(Certificate::from_pem(ca)).client_auth_optional(true);
        }
        builder = builder.tls_config(tls_config)?;
    }
    let router = builder
        .layer(CountStreams)
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(critic);

    // Stored sessions load while the listener already answers health (NOT_SERVING).
    let mut loader = {
        let (registry, health) = (registry.clone(), health.clone());
        tokio::spawn(async move {
            let loading = registry.clone();
            match tokio::task::spawn_blocking(move || loading.load()).await {
                Ok(Ok(failed)) => {
                    for (path, reason) in failed {
                        tracing::error!(file = %path.display(), %reason, "skipped a session file that cannot be loaded");
                    }
                    tracing::info!("sessions loaded; serving");
                    let sweeps = tokio::spawn(sweep_sessions(registry.clone()));
                    let _sweeps = AbortOnDrop(sweeps);
                    watch_store(&registry, &health).await;
                }
                Ok(Err(e)) => tracing::error!(error = %e, "cannot read the session store; not serving"),
                Err(e) => tracing::error!(error = %e, "session loader failed"),
            }
        })
    };

    // SIGHUP rereads the token file (rotation without a restart).
    let _reload = config.auth.enabled().then(|| AbortOnDrop(tokio::spawn(reload_tokens_on_hangup(config.auth.clone()))));

    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    // No Nagle: with it, a response's last segment waits for the client's
    // delayed ACK (~40 ms per 4000-sample correction, measured).
    // TCP keepalive is set here: with our own listener the builder's setting is not used.
    let idle_limit = config.max_connection_idle;
    let incoming = TcpIncoming::from(listener)
        .with_nodelay(Some(true))
        .with_keepalive(Some(TCP_KEEPALIVE))
        .map(move |conn| conn.map(|tcp| IdleIo::new(tcp, idle_limit)));
    let mut server = tokio::spawn(router.serve_with_incoming_shutdown(incoming, async {
        let _ = stop_rx.await;
    }));
    tokio::select! {
        () = shutdown => {}
        result = &mut server => {
            loader.abort();
            result??;
            return Ok(());
        }
    }

    tracing::info!("shutting down: draining calls");
    loader.abort(); // the store watcher must not turn health back on
    let _ = (&mut loader).await;
    for name in ["", SERVICE_NAME] {
        health.set_service_status(name, ServingStatus::NotServing).await;
    }
    let _ = stop_tx.send(());
    // tonic's graceful shutdown waits for every connection to close; a client
    // holding a stream open would hold us forever, so the drain has a deadline.
    match tokio::time::timeout(config.shutdown_timeout, &mut server).await {
        Ok(result) => result??,
        Err(_) => {
            tracing::warn!(timeout = ?config.shutdown_timeout, "drain deadline passed; closing remaining connections");
            server.abort();
        }
    }
    // Connections still open keep their tasks; closing stops their rounds and
    // refuses new training, so the states stored now are final.
    registry.close();
    let unstored = tokio::task::spawn_blocking(move || registry.persist_all()).await?;
    if unstored > 0 {
        return Err(RunError::Unstored(unstored));
    }
    tracing::info!("sessions stored; stopped");
    Ok(())
}

struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Deletes expired sessions and unloads idle ones, on a blocking thread, every
/// second while the server runs (a pass over the map's resident parts: well
/// under a millisecond for 10,000 sessions when none is due).
async fn sweep_sessions(registry: Arc<Registry>) {
    loop {
        tokio::time::sleep(Duration::from_secs(1)).await;
        let registry = registry.clone();
        let _ = tokio::task::spawn_blocking(move || {
            registry.expire();
            registry.unload_idle();
        })
        .await;
    }
}

/// Health follows the store: SERVING while stores succeed, NOT_SERVING from a
/// failed store until a probe write succeeds again (checked every second), so
/// that a trainer's probe and a load balancer see a full or read-only disk.
async fn watch_store(registry: &Arc<Registry>, health: &tonic_health::server::HealthReporter) {
    let mut serving = None;
    loop {
        let registry = registry.clone();
        let ok = tokio::task::spawn_blocking(move || registry.recheck_store()).await.unwrap_or(false);
        if serving != Some(ok) {
            let status = if ok { ServingStatus::Serving } else { ServingStatus::NotServing };
            for name in ["", SERVICE_NAME] {
                health.set_service_status(name, status).await;
            }
            if serving.is_some() {
                tracing::warn!(store_ok = ok, "session store health changed");
            }
            serving = Some(ok);
        }
        tokio::time::sleep(std::time::Duration::from_secs(1)).await;
    }
}

/// Rereads the token file on every SIGHUP; a file that cannot be used keeps the
/// tokens in force (logged).
async fn reload_tokens_on_hangup(auth: Auth) {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let mut hangups = match signal(SignalKind::hangup()) {
            Ok(s) => s,
            Err(e) => {
                tracing::error!(error = %e, "cannot listen for SIGHUP: the token file will not be reread");
                return;
            }
        };
        while hangups.recv().await.is_some() {
            match auth.reload() {
                Ok(n) => {
                    metrics::counter!(crate::metric::TOKEN_RELOADS, "result" => "ok").increment(1);
                    tracing::info!(tokens = n, "SIGHUP: token file reread");
                }
                Err(e) => {
                    metrics::counter!(crate::metric::TOKEN_RELOADS, "result" => "kept").increment(1);
                    tracing::warn!(error = %e, "SIGHUP: token file not usable; the tokens in force are kept");
                }
            }
        }
    }
    #[cfg(not(unix))]
    std::future::pending::<()>().await;
}
