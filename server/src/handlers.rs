//! The `RewardCritic` gRPC methods. Each reads its request, calls the registry
//! (Correct: one async call that decides where the work runs; create and delete
//! touch disk, so they run on a blocking thread), and counts itself in the
//! request metrics.

use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::mpsc;
use tokio::sync::watch;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::auth::{Auth, Tenant};
use crate::convert::{batch_rows, config_from_pb, config_to_pb, record_to_pb, samples_from_pb, stats_to_pb, to_tensor};
use crate::metric;
use crate::pb::{self, reward_critic_server::RewardCritic};
use crate::registry::{Registry, Resident, ServiceError};
use reward_critic::critic::{InvalidArgument, Outcome};

pub struct Handlers {
    registry: Arc<Registry>,
    /// The tokens in force: an open stream ends once its tenant's token is removed.
    auth: Auth,
}

impl Handlers {
    pub fn new(registry: Arc<Registry>) -> Self {
        Handlers { registry, auth: Auth::disabled() }
    }

    /// The same, with the interceptor's `auth` (reloaded tokens close open streams).
    pub fn with_auth(self, auth: Auth) -> Self {
        Handlers { auth, ..self }
    }
}

/// The gRPC status of a registry error: the one place the domain meets the transport.
impl From<ServiceError> for Status {
    fn from(e: ServiceError) -> Status {
        let msg = e.to_string();
        if let ServiceError::Exhausted { limit, .. } | ServiceError::Quota { limit, .. } = &e {
            metrics::counter!(metric::LIMIT_REFUSALS, "limit" => limit.flag()).increment(1);
        }
        match e {
            // The field also goes as a google.rpc.BadRequest detail, for clients to read.
            ServiceError::Invalid(ia) => {
                let details = tonic_types::ErrorDetails::with_bad_request_violation(ia.field, ia.reason);
                <Status as tonic_types::StatusExt>::with_error_details(tonic::Code::InvalidArgument, msg, details)
            }
            ServiceError::NotFound(_) => Status::not_found(msg),
            ServiceError::PermissionDenied(_) => Status::permission_denied(msg),
            ServiceError::Exhausted { .. } => Status::resource_exhausted(msg),
            // The tenant and its limit also go as a google.rpc.QuotaFailure detail.
            ServiceError::Quota { subject, message, .. } => {
                let details = tonic_types::ErrorDetails::with_quota_failure_violation(subject, message);
                <Status as tonic_types::StatusExt>::with_error_details(tonic::Code::ResourceExhausted, msg, details)
            }
            ServiceError::Unavailable(_) => Status::unavailable(msg),
            ServiceError::Cancelled(_) => Status::cancelled(msg),
            ServiceError::Internal(_) => Status::internal(msg),
        }
    }
}

/// Resolves once a token reload leaves `owner` without an accepted token; never
/// without auth.
async fn token_removed(auth: &Auth, owner: &str, changes: &mut Option<watch::Receiver<u64>>) {
    let Some(rx) = changes else { return std::future::pending().await };
    loop {
        if rx.changed().await.is_err() {
            return std::future::pending().await;
        }
        if !auth.accepts(owner) {
            return;
        }
    }
}

fn tenant<T>(req: &Request<T>) -> String {
    req.extensions().get::<Tenant>().map(|t| t.id.clone()).unwrap_or_default()
}

/// How much sooner than the caller's deadline a call gives up: tonic's own timer,
/// which started when the request arrived (before this handler ran), would answer
/// CANCELLED "Timeout expired"; ours answers DEADLINE_EXCEEDED, as gRPC specifies.
const DEADLINE_MARGIN: Duration = Duration::from_millis(10);

/// The call's deadline from its `grpc-timeout` header (digits and a unit, gRPC over HTTP/2).
fn deadline<T>(req: &Request<T>) -> Option<Duration> {
    let value = req.metadata().get("grpc-timeout")?.to_str().ok()?;
    let (digits, unit) = value.split_at(value.len().checked_sub(1)?);
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// Runs a request within its deadline (dropping it at the deadline stops a round it
/// started) and counts it by method and status code.
async fn observed<T>(
    method: &'static str,
    deadline: Option<Duration>,
    fut: impl Future<Output = Result<T, Status>>,
) -> Result<T, Status> {
    let result = match deadline {
        Some(d) => tokio::time::timeout(d.saturating_sub(DEADLINE_MARGIN), fut).await.unwrap_or_else(|_| {
            Err(Status::deadline_exceeded("the call's deadline passed before it finished; a round it started was not applied"))
        }),
        None => fut.await,
    };
    let code = match &result {
        Ok(_) => "Ok".to_string(),
        Err(s) => format!("{:?}", s.code()),
    };
    metrics::counter!(metric::REQUESTS, "method" => method, "code" => code).increment(1);
    result
}

/// Runs blocking registry work off the async runtime.
async fn blocking<T: Send + 'static>(f: impl FnOnce() -> Result<T, ServiceError> + Send + 'static) -> Result<T, Status> {
    match tokio::task::spawn_blocking(f).await {
        Ok(r) => r.map_err(Status::from),
        Err(e) => Err(Status::internal(format!("worker failed: {e}"))),
    }
}

fn session_pb(s: &Resident, loaded: bool) -> pb::Session {
    let snap = s.snapshot();
    pb::Session {
        id: s.meta.id.clone(),
        config: Some(config_to_pb(&s.config)),
        stats: Some(stats_to_pb(&snap.stats, snap.pending, snap.buffer_bytes, s.memory_bound)),
        created_unix: s.meta.created_unix,
        ttl_seconds: s.meta.ttl_seconds.unwrap_or(0),
        last_active_unix: s.last_active_unix(),
        loaded,
    }
}

/// One Correct request, unary or from a stream.
/// Sets its flag when dropped: when tonic drops a call's future (the client
/// cancelled, its deadline passed, or shutdown's drain deadline aborted it), the
/// round the call started stops at its next training step.
struct StopOnDrop(Arc<AtomicBool>);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::SeqCst);
    }
}

async fn correct(registry: Arc<Registry>, tenant: String, req: pb::CorrectRequest) -> Result<pb::CorrectResponse, Status> {
    let stop = Arc::new(AtomicBool::new(false));
    let _stop_on_drop = StopOnDrop(stop.clone());
    let session = registry.get_async(&tenant, &req.session_id).await?;
    let rows = batch_rows(req.rewards.as_ref()).map_err(ServiceError::from)?;
    let train = req.train;
    let outcome = registry.correct(session, rows, train, move |config| samples_from_pb(&req, rows, config), stop).await?;
    Ok(respond(rows, outcome))
}

/// The answer, with `rounds`/`chosen_bins` of the critic that corrected (from the outcome,
/// not a later snapshot: a round landing in between must not be described instead).
fn respond(rows: usize, outcome: Outcome) -> pb::CorrectResponse {
    metrics::counter!(metric::SAMPLES_CORRECTED).increment(rows as u64);
    pb::CorrectResponse {
        rewards: Some(to_tensor(&outcome.correction.rewards)),
        corrected: outcome.correction.corrected,
        trained: outcome.trained,
        rounds: outcome.rounds,
        chosen_bins: outcome.chosen_bins,
        held: outcome.correction.held,
        unsure: outcome.correction.unsure,
        trusted: outcome.correction.trusted,
    }
}

/// GetHistory's default and largest page sizes.
const HISTORY_PAGE: usize = 500;
const HISTORY_PAGE_MAX: usize = 5000;

#[tonic::async_trait]
impl RewardCritic for Handlers {
    async fn create_session(&self, req: Request<pb::CreateSessionRequest>) -> Result<Response<pb::Session>, Status> {
        let registry = self.registry.clone();
        let owner = tenant(&req);
        observed("CreateSession", deadline(&req), async move {
            let req = req.into_inner();
            let config = req.config.ok_or_else(|| ServiceError::from(InvalidArgument::new("config", "missing")))?;
            let config = config_from_pb(&config).map_err(ServiceError::from)?;
            let ttl = (req.ttl_seconds > 0).then_some(req.ttl_seconds);
            let session = blocking(move || registry.create(&owner, config, ttl)).await?;
            tracing::info!(session = %session.meta().id, method = ?session.config().method(), "session created");
            Ok(Response::new(session_pb(&session.resident, true)))
        })
        .await
    }

    async fn get_session(&self, req: Request<pb::GetSessionRequest>) -> Result<Response<pb::Session>, Status> {
        observed("GetSession", deadline(&req), async {
            let (session, loaded) = self.registry.resident(&tenant(&req), &req.get_ref().session_id)?;
            session.touch();
            Ok(Response::new(session_pb(&session, loaded)))
        })
        .await
    }

    async fn list_sessions(&self, req: Request<pb::ListSessionsRequest>) -> Result<Response<pb::ListSessionsResponse>, Status> {
        observed("ListSessions", deadline(&req), async {
            let sessions = self.registry.list(&tenant(&req))?;
            let sessions = sessions.iter().map(|(s, loaded)| session_pb(s, *loaded)).collect();
            Ok(Response::new(pb::ListSessionsResponse { sessions }))
        })
        .await
    }

    async fn delete_session(
        &self,
        req: Request<pb::DeleteSessionRequest>,
    ) -> Result<Response<pb::DeleteSessionResponse>, Status> {
        let registry = self.registry.clone();
        let owner = tenant(&req);
        observed("DeleteSession", deadline(&req), async move {
            let id = req.into_inner().session_id;
            blocking(move || registry.delete(&owner, &id)).await?;
            Ok(Response::new(pb::DeleteSessionResponse {}))
        })
        .await
    }

    async fn get_history(&self, req: Request<pb::GetHistoryRequest>) -> Result<Response<pb::GetHistoryResponse>, Status> {
        observed("GetHistory", deadline(&req), async {
            let r = req.get_ref();
            let session = self.registry.get_async(&tenant(&req), &r.session_id).await?;
            session.resident.touch();
            // AIP-158: 0 is the default page size; larger than the maximum is coerced to it.
            let limit = match r.limit {
                0 => HISTORY_PAGE,
                n => (n as usize).min(HISTORY_PAGE_MAX),
            };
            let (records, more) = session.history_page(r.after_round, limit);
            let next_after_round = records.last().map_or(r.after_round, |x| x.round);
            Ok(Response::new(pb::GetHistoryResponse {
                records: records.iter().map(record_to_pb).collect(),
                more,
                next_after_round,
            }))
        })
        .await
    }

    async fn correct(&self, req: Request<pb::CorrectRequest>) -> Result<Response<pb::CorrectResponse>, Status> {
        let (owner, deadline) = (tenant(&req), deadline(&req));
        observed("Correct", deadline, correct(self.registry.clone(), owner, req.into_inner())).await.map(Response::new)
    }

    type CorrectStreamStream = ReceiverStream<Result<pb::CorrectResponse, Status>>;

    async fn correct_stream(
        &self,
        req: Request<Streaming<pb::CorrectRequest>>,
    ) -> Result<Response<Self::CorrectStreamStream>, Status> {
        let owner = tenant(&req);
        let registry = self.registry.clone();
        let auth = self.auth.clone();
        // A certificate's tenant is not in the token file: a reload never removes it.
        let by_certificate = req.extensions().get::<Tenant>().is_some_and(|t| t.by_certificate);
        let mut changes = if by_certificate { None } else { auth.changes() };
        let mut inbound = req.into_inner();
        // Requests are answered one at a time, so responses come in request order.
        let (tx, rx) = mpsc::channel(4);
        tokio::spawn(async move {
            loop {
                // A client that goes away (cancel, deadline, dropped connection) closes
                // `tx`: dropping the call in flight then stops its round.
                let result = tokio::select! {
                    message = inbound.message() => match message {
                        Ok(Some(msg)) => tokio::select! {
                            r = observed("CorrectStream", None, correct(registry.clone(), owner.clone(), msg)) => r,
                            () = tx.closed() => break,
                        },
                        Ok(None) => break,
                        Err(status) => Err(status),
                    },
                    () = tx.closed() => break,
                    () = token_removed(&auth, &owner, &mut changes) => {
                        let _ = tx.send(Err(Status::unauthenticated("the stream's token was removed from the server's token file"))).await;
                        break;
                    }
                };
                let failed = result.is_err();
                if tx.send(result).await.is_err() || failed {
                    break;
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }
}
