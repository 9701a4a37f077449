//! `reward-critic-server`: parses flags (and `REWARD_CRITIC_*` variables), sets
//! up logging and metrics, binds, and serves until SIGINT/SIGTERM.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use reward_critic_server::auth::Auth;
use reward_critic_server::metric;
use reward_critic_server::registry::{Limits, TenantLimits};
use reward_critic_server::server::{run, ServerConfig, Tls, WebConfig, SERVICE_NAME};

#[derive(Clone, Copy, Debug, ValueEnum)]
enum LogFormat {
    Text,
    Json,
}

#[derive(Parser, Debug)]
#[command(version, about = "Reward-correction service (gRPC): distributional reward critics for RL under corrupted rewards")]
struct Args {
    /// gRPC listen address (port 0: any free port; the bound address is printed on stdout).
    #[arg(long, env = "REWARD_CRITIC_LISTEN", default_value = "127.0.0.1:50051")]
    listen: String,
    /// Directory of the embedded session store.
    #[arg(long, env = "REWARD_CRITIC_DATA_DIR", default_value = "./reward-critic-data")]
    data_dir: PathBuf,
    /// HTTP on this address (off when unset): Prometheus metrics at /metrics and a
    /// live page of the sessions at / (with auth on, the page asks for a token).
    #[arg(long, env = "REWARD_CRITIC_METRICS_LISTEN")]
    metrics_listen: Option<SocketAddr>,
    /// Accepted bearer tokens, one per line; when set, every RewardCritic call needs one.
    /// Reread on SIGHUP: new tokens work and removed ones are refused from the next call.
    #[arg(long, env = "REWARD_CRITIC_AUTH_TOKEN_FILE")]
    auth_token_file: Option<PathBuf>,
    /// TLS certificate chain (PEM); needs --tls-key.
    #[arg(long, env = "REWARD_CRITIC_TLS_CERT", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// TLS private key (PEM); needs --tls-cert.
    #[arg(long, env = "REWARD_CRITIC_TLS_KEY", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// CA certificates (PEM) that client certificates must chain to: mutual TLS. A
    /// RewardCritic call without a bearer token then needs a client certificate, whose
    /// identity (its first URI, DNS or email SAN, else its subject's CN) is the tenant.
    /// Needs --tls-cert.
    #[arg(long, env = "REWARD_CRITIC_TLS_CLIENT_CA", requires = "tls_cert")]
    tls_client_ca: Option<PathBuf>,
    /// Live sessions at most, over all tokens; CreateSession beyond it gets RESOURCE_EXHAUSTED.
    #[arg(long, env = "REWARD_CRITIC_MAX_SESSIONS", default_value_t = Limits::default().max_sessions)]
    max_sessions: usize,
    /// Samples in one batch; also the largest round_size and replay.
    #[arg(long, env = "REWARD_CRITIC_MAX_BATCH_SAMPLES", default_value_t = Limits::default().max_batch_samples)]
    max_batch_samples: usize,
    /// Width of a session's critic input (features).
    #[arg(long, env = "REWARD_CRITIC_MAX_FEATURE_DIM", default_value_t = Limits::default().max_feature_dim)]
    max_feature_dim: usize,
    /// Parameters of one session's networks (all its critics), checked at create.
    #[arg(long, env = "REWARD_CRITIC_MAX_SESSION_PARAMS", default_value_t = Limits::default().max_session_params)]
    max_session_params: u64,
    /// Parameters x train steps of one session's round (work per sample), checked at create.
    #[arg(long, env = "REWARD_CRITIC_MAX_ROUND_WORK", default_value_t = Limits::default().max_round_work)]
    max_round_work: u64,
    /// Parameters of all sessions together, checked at create.
    #[arg(long, env = "REWARD_CRITIC_MAX_TOTAL_PARAMS", default_value_t = Limits::default().max_total_params)]
    max_total_params: u64,
    /// Bytes all sessions may keep together, each charged the most it can keep
    /// (parameters, optimiser moments, windows, pending samples), checked at create.
    #[arg(long, env = "REWARD_CRITIC_MAX_TOTAL_MEMORY", default_value_t = Limits::default().max_total_memory)]
    max_total_memory: u64,
    /// Training rounds running at once, server-wide (further ones wait).
    #[arg(long, env = "REWARD_CRITIC_MAX_CONCURRENT_ROUNDS", default_value_t = Limits::default().max_concurrent_rounds)]
    max_concurrent_rounds: usize,
    /// Sessions of one tenant (token; without auth, all callers) at most; beyond it
    /// CreateSession gets RESOURCE_EXHAUSTED with a QuotaFailure naming the tenant. Unset: none.
    #[arg(long, env = "REWARD_CRITIC_MAX_SESSIONS_PER_TENANT")]
    max_sessions_per_tenant: Option<usize>,
    /// Parameters of one tenant's sessions together, checked at create. Unset: none.
    #[arg(long, env = "REWARD_CRITIC_MAX_PARAMS_PER_TENANT")]
    max_params_per_tenant: Option<u64>,
    /// Bytes one tenant's sessions may keep together, each charged the most it can keep;
    /// checked at create. Unset: none.
    #[arg(long, env = "REWARD_CRITIC_MAX_MEMORY_PER_TENANT")]
    max_memory_per_tenant: Option<u64>,
    /// Training rounds of one tenant running at once (further ones wait for the tenant's
    /// turn without holding a server-wide one). Unset: none.
    #[arg(long, env = "REWARD_CRITIC_MAX_ROUNDS_PER_TENANT")]
    max_rounds_per_tenant: Option<usize>,
    /// Keep streamed train=true samples short of a round in memory only, instead
    /// of logging them (fsync) before answering: faster per-step calls, but a
    /// crash loses the samples since the last round.
    #[arg(long, env = "REWARD_CRITIC_NO_SAMPLE_LOG")]
    no_sample_log: bool,
    /// Largest gRPC message, in bytes.
    #[arg(long, env = "REWARD_CRITIC_MAX_MESSAGE_BYTES", default_value_t = 64 << 20)]
    max_message_bytes: usize,
    /// Seconds shutdown waits for in-flight calls before closing connections.
    #[arg(long, env = "REWARD_CRITIC_SHUTDOWN_TIMEOUT", default_value_t = 10.0)]
    shutdown_timeout: f64,
    /// Seconds a connection with no call in flight stays open (gRPC's
    /// max_connection_idle; clients reconnect on their next call). 0: forever.
    #[arg(long, env = "REWARD_CRITIC_MAX_CONNECTION_IDLE", default_value_t = 600.0)]
    max_connection_idle: f64,
    /// Seconds between the HTTP/2 pings that find connections whose peer is gone
    /// (half-open, or a frozen process); one unanswered for --keepalive-timeout is closed.
    #[arg(long, env = "REWARD_CRITIC_KEEPALIVE_INTERVAL", default_value_t = 30.0)]
    keepalive_interval: f64,
    /// Seconds an HTTP/2 ping may go unanswered before its connection is closed.
    #[arg(long, env = "REWARD_CRITIC_KEEPALIVE_TIMEOUT", default_value_t = 10.0)]
    keepalive_timeout: f64,
    /// Seconds without a call after which a session leaves memory: only its id,
    /// config and statistics stay, and its next call reads it back from its file
    /// (same state, same answers). 0: sessions stay loaded.
    #[arg(long, env = "REWARD_CRITIC_SESSION_IDLE_UNLOAD", default_value_t = 300)]
    session_idle_unload: u64,
    /// Seconds without a call after which a session is deleted, files included,
    /// for sessions created without a ttl of their own. 0: kept until deleted.
    #[arg(long, env = "REWARD_CRITIC_SESSION_TTL", default_value_t = 0)]
    session_ttl: u64,
    /// Log lines on stderr: human-readable text, or one JSON object per line (for log shippers).
    #[arg(long, env = "REWARD_CRITIC_LOG_FORMAT", value_enum, default_value = "text")]
    log_format: LogFormat,
    /// Threads a training round may use (the rounds' pool; default: one per core, or
    /// RAYON_NUM_THREADS). A server that shares its cores with the trainer it serves
    /// does better with fewer: a round on every core slows the trainer's own steps.
    #[arg(long, env = "REWARD_CRITIC_TRAIN_THREADS", value_parser = clap::value_parser!(u16).range(1..))]
    train_threads: Option<u16>,
    /// How many nice levels the training threads run below the server's own (0-19;
    /// the result at most 19). Above 0, rounds yield the cores to inference calls,
    /// which run at the server's priority: 10 for a server that answers inference
    /// beside training (docs/server.md).
    #[arg(long, env = "REWARD_CRITIC_TRAIN_NICE", default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=19))]
    train_nice: u8,
    /// Instead of serving: ask the server at --listen for its gRPC health and
    /// exit 0 when SERVING, 1 otherwise (for container health checks).
    #[arg(long)]
    health_check: bool,
}

fn init_logging(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => tracing::info!("SIGINT"),
        () = term => tracing::info!("SIGTERM"),
    }
}

async fn health_check(args: &Args) -> ExitCode {
    use tonic_health::pb::{health_client::HealthClient, HealthCheckRequest};
    let scheme = if args.tls_cert.is_some() { "https" } else { "http" };
    let mut endpoint = match tonic::transport::Endpoint::from_shared(format!("{scheme}://{}", args.listen)) {
        Ok(e) => e.timeout(Duration::from_secs(3)).connect_timeout(Duration::from_secs(3)),
        Err(e) => {
            eprintln!("health check: bad --listen {}: {e}", args.listen);
            return ExitCode::FAILURE;
        }
    };
    if let Some(cert) = &args.tls_cert {
        // The server's own certificate as the trust root (self-signed deployments).
        let pem = match std::fs::read(cert) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("health check: {}: {e}", cert.display());
                return ExitCode::FAILURE;
            }
        };
        let tls = tonic::transport::ClientTlsConfig::new()
            .ca_certificate(tonic::transport::Certificate::from_pem(pem))
            .domain_name("localhost");
        endpoint = match endpoint.tls_config(tls) {
            Ok(e) => e,
            Err(e) => {
                eprintln!("health check: TLS: {e}");
                return ExitCode::FAILURE;
            }
        };
    }
    let status = async {
        let channel = endpoint.connect().await.map_err(|e| e.to_string())?;
        let reply = HealthClient::new(channel)
            .check(HealthCheckRequest { service: SERVICE_NAME.into() })
            .await
            .map_err(|e| e.message().to_string())?;
        Ok::<i32, String>(reply.into_inner().status)
    }
    .await;
    match status {
        Ok(s) if s == tonic_health::pb::health_check_response::ServingStatus::Serving as i32 => {
            println!("SERVING");
            ExitCode::SUCCESS
        }
        Ok(s) => {
            println!("NOT SERVING (status {s})");
            ExitCode::FAILURE
        }
        Err(e) => {
            println!("UNREACHABLE: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Raises the calling thread's nice value by `by` (to at most 19; on Linux a nice
/// value is per thread, and a new thread starts at the process's). A failure is
/// logged and the thread keeps its priority: the server works the same, only
/// inference beside training gets no precedence.
fn lower_priority(by: i32) {
    if by == 0 {
        return;
    }
    #[cfg(target_os = "linux")]
    // SAFETY: plain syscalls on the calling thread's own id, and errno of this thread.
    let ok = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        *libc::__errno_location() = 0;
        let now = libc::getpriority(libc::PRIO_PROCESS, tid);
        *libc::__errno_location() == 0 && libc::setpriority(libc::PRIO_PROCESS, tid, (now + by).min(19)) == 0
    };
    #[cfg(not(target_os = "linux"))]
    let ok = false;
    if !ok {
        tracing::warn!(by, error = %std::io::Error::last_os_error(), "cannot lower a training thread's priority");
    }
}

#[tokio::main]
async fn main() -> ExitCode {
    let args = Args::parse();
    if args.health_check {
        return health_check(&args).await;
    }
    init_logging(args.log_format);
    let nice = i32::from(args.train_nice);
    if let Err(e) = reward_critic::nn::init_training_threads(args.train_threads.map(usize::from), move || lower_priority(nice)) {
        tracing::error!(error = %e, "cannot start the training threads");
        return ExitCode::FAILURE;
    }

    let auth = match &args.auth_token_file {
        Some(path) => match Auth::from_file(path) {
            Ok(a) => a,
            Err(e) => {
                tracing::error!("{e}");
                return ExitCode::FAILURE;
            }
        },
        None => Auth::disabled(),
    };
    let auth = auth.with_client_certificates(args.tls_client_ca.is_some());
    let client_ca = args.tls_client_ca.as_ref().map(std::fs::read).transpose();
    let tls = match (&args.tls_cert, &args.tls_key, client_ca) {
        (Some(cert), Some(key), Ok(client_ca_pem)) => match (std::fs::read(cert), std::fs::read(key)) {
            (Ok(cert_pem), Ok(key_pem)) => Some(Tls { cert_pem, key_pem, client_ca_pem }),
            (Err(e), _) | (_, Err(e)) => {
                tracing::error!(error = %e, "cannot read the TLS certificate or key");
                return ExitCode::FAILURE;
            }
        },
        (_, _, Err(e)) => {
            tracing::error!(error = %e, "cannot read the TLS client CA");
            return ExitCode::FAILURE;
        }
        _ => None,
    };
    // At most 100 days: hyper and the idle timer add these to `Instant`s, which must not overflow.
    let seconds = |v: f64| Duration::try_from_secs_f64(v).ok().filter(|d| d.as_secs() <= 100 * 86_400);
    let (Some(shutdown_timeout), Some(max_connection_idle), Some(keepalive_interval), Some(keepalive_timeout)) = (
        seconds(args.shutdown_timeout),
        seconds(args.max_connection_idle),
        seconds(args.keepalive_interval).filter(|d| !d.is_zero()),
        seconds(args.keepalive_timeout).filter(|d| !d.is_zero()),
    ) else {
        tracing::error!(
            "--shutdown-timeout and --max-connection-idle must be 0 to 100 days in seconds, the keepalive ones more than 0"
        );
        return ExitCode::FAILURE;
    };
    let web = match args.metrics_listen {
        Some(addr) => {
            let installed = metrics_exporter_prometheus::PrometheusBuilder::new()
                .set_buckets_for_metric(
                    metrics_exporter_prometheus::Matcher::Full(metric::ROUND_SECONDS.into()),
                    &[0.01, 0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0],
                )
                .and_then(|b| b.install_recorder());
            let handle = match installed {
                Ok(h) => h,
                Err(e) => {
                    tracing::error!(error = %e, "cannot install the metrics recorder");
                    return ExitCode::FAILURE;
                }
            };
            // The exporter's own listener would do this; ours must (histograms drain here).
            let upkeep = handle.clone();
            tokio::spawn(async move {
                loop {
                    tokio::time::sleep(Duration::from_secs(5)).await;
                    upkeep.run_upkeep();
                }
            });
            // Exported from the start, so that an alert on it needs no first failure.
            for name in [metric::PERSIST_FAILURES, metric::SESSION_UNLOADS, metric::SESSION_RELOADS, metric::SESSION_EXPIRIES] {
                metrics::counter!(name).absolute(0);
            }
            Some(WebConfig { addr, metrics: Some(handle) })
        }
        None => None,
    };

    let listener = match tokio::net::TcpListener::bind(&args.listen).await {
        Ok(l) => l,
        Err(e) => {
            tracing::error!(error = %e, listen = %args.listen, "cannot bind");
            return ExitCode::FAILURE;
        }
    };
    let addr = listener.local_addr().map(|a| a.to_string()).unwrap_or_default();
    // One line on stdout, for scripts and tests that started us on port 0.
    println!("listening on {addr}");
    tracing::info!(%addr, data_dir = %args.data_dir.display(), tls = tls.is_some(), auth = args.auth_token_file.is_some(), "reward-critic-server starting");

    let config = ServerConfig {
        data_dir: args.data_dir,
        auth,
        tls,
        limits: Limits {
            max_sessions: args.max_sessions,
            max_batch_samples: args.max_batch_samples,
            max_feature_dim: args.max_feature_dim,
            max_session_params: args.max_session_params,
            max_round_work: args.max_round_work,
            max_concurrent_rounds: args.max_concurrent_rounds,
            max_total_params: args.max_total_params,
            max_total_memory: args.max_total_memory,
            tenant: TenantLimits {
                max_sessions: args.max_sessions_per_tenant,
                max_params: args.max_params_per_tenant,
                max_memory: args.max_memory_per_tenant,
                max_concurrent_rounds: args.max_rounds_per_tenant,
            },
        },
        max_message_bytes: args.max_message_bytes,
        shutdown_timeout,
        sample_log: !args.no_sample_log,
        max_connection_idle: (!max_connection_idle.is_zero()).then_some(max_connection_idle),
        keepalive: (keepalive_interval, keepalive_timeout),
        session_idle_unload: (args.session_idle_unload > 0).then(|| Duration::from_secs(args.session_idle_unload)),
        session_ttl: (args.session_ttl > 0).then_some(args.session_ttl),
        web,
    };
    match run(listener, config, shutdown_signal()).await {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!(error = %e, "server failed");
            ExitCode::FAILURE
        }
    }
}
