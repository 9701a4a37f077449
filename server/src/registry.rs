//! The live sessions: a concurrent map from id to session, limits, and the
//! persistence of each session after every training round.
//!
//! Why std locks: every critical section is short map work or runs on a
//! blocking thread (training), never across an `.await`. Each session has its
//! own `RwLock`: training takes it for writing (so one session's training
//! never blocks another session), inference for reading (so corrections of
//! one session run in parallel).

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tonic::Status;

use crate::metric;
use crate::store::{SaveError, SessionMeta, Skipped, Store};
use reward_critic::critic::{Batch, Checked, CriticConfig, InvalidArgument, Outcome, RoundRecord, Rounds, Samples, Stats};
use reward_critic::nn;

/// Server-side limits.
#[derive(Clone, Debug)]
pub struct Limits {
    pub max_sessions: usize,
    /// Samples in one batch, and the largest `round_size` / `replay`.
    pub max_batch_samples: usize,
    /// Width of a session's critic input.
    pub max_feature_dim: usize,
    /// Parameters of a session's networks (all critics; Adam keeps two more copies).
    pub max_session_params: u64,
    /// Parameter updates of one training round per sample: parameters x train steps.
    pub max_round_work: u64,
    /// Training rounds running at once, server-wide (each trains a copy of its session).
    pub max_concurrent_rounds: usize,
    /// Parameters of all sessions together.
    pub max_total_params: u64,
    /// Per tenant (a bearer token; without auth every caller is one tenant), beside the
    /// server-wide limits, so that one tenant cannot take every slot: sessions,
    /// parameters of its sessions together, and its rounds running at once (a round
    /// over it waits for the tenant's own turn, holding no server-wide permit).
    /// `None`: no per-tenant limit.
    pub tenant: TenantLimits,
}

/// Per-tenant limits (see [`Limits::tenant`]).
#[derive(Clone, Debug, Default)]
pub struct TenantLimits {
    pub max_sessions: Option<usize>,
    pub max_params: Option<u64>,
    pub max_concurrent_rounds: Option<usize>,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_sessions: 1000,
            max_batch_samples: 100_000,
            max_feature_dim: 4096,
            // 16M parameters: 192 MB with Adam's moments; the default GDRC ensemble has 0.7M.
            max_session_params: 16_000_000,
            // 40 steps of 16M parameters.
            max_round_work: 640_000_000,
            max_concurrent_rounds: 4,
            // 2.4 GB with Adam's moments.
            max_total_params: 200_000_000,
            tenant: TenantLimits::default(),
        }
    }
}

/// Errors of registry operations, mapped onto gRPC codes.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error("{0}")]
    Invalid(#[from] InvalidArgument),
    #[error("session {0} not found")]
    NotFound(String),
    #[error("session {0} belongs to another token")]
    PermissionDenied(String),
    #[error("{0}")]
    Exhausted(String),
    /// Over a tenant's own limit: `subject` names the tenant for the QuotaFailure detail.
    #[error("{message}")]
    Quota { subject: String, message: String },
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    Cancelled(String),
    #[error("{0}")]
    Internal(String),
}

impl From<ServiceError> for Status {
    fn from(e: ServiceError) -> Status {
        let msg = e.to_string();
        match e {
            // The field also goes as a google.rpc.BadRequest detail, for clients to read.
            ServiceError::Invalid(ia) => {
                let details = tonic_types::ErrorDetails::with_bad_request_violation(ia.field, ia.reason);
                <Status as tonic_types::StatusExt>::with_error_details(tonic::Code::InvalidArgument, msg, details)
            }
            ServiceError::NotFound(_) => Status::not_found(msg),
            ServiceError::PermissionDenied(_) => Status::permission_denied(msg),
            ServiceError::Exhausted(_) => Status::resource_exhausted(msg),
            // The tenant and its limit also go as a google.rpc.QuotaFailure detail.
            ServiceError::Quota { subject, message } => {
                let details = tonic_types::ErrorDetails::with_quota_failure_violation(subject, message);
                <Status as tonic_types::StatusExt>::with_error_details(tonic::Code::ResourceExhausted, msg, details)
            }
            ServiceError::Unavailable(_) => Status::unavailable(msg),
            ServiceError::Cancelled(_) => Status::cancelled(msg),
            ServiceError::Internal(_) => Status::internal(msg),
        }
    }
}

/// What GetSession shows, refreshed after every training call, so that
/// reading it never waits for a round in progress.
#[derive(Clone, Debug)]
pub struct Snapshot {
    pub stats: Stats,
    pub pending: usize,
    pub buffer_bytes: usize,
}

impl Snapshot {
    fn of(r: &Rounds) -> Self {
        Snapshot { stats: r.critic().stats(), pending: r.pending(), buffer_bytes: r.buffer_bytes() }
    }
}

/// One session.
pub struct Session {
    pub meta: SessionMeta,
    /// The session's config (immutable; also inside `state`).
    pub config: CriticConfig,
    /// The committed state: what inference reads. A round trains a copy and
    /// swaps it in only once stored, so inference never waits out a round.
    pub state: RwLock<Rounds>,
    /// Held by the one training call of this session in progress.
    training: Mutex<()>,
    snapshot: Mutex<Snapshot>,
    /// Set by delete before it waits for the training call in progress: that
    /// call's round stops at its next step.
    deleting: AtomicBool,
    /// Set once delete removed the file: later calls find no session.
    deleted: AtomicBool,
    /// Set when a log append failed: its log may end in a partial record, so
    /// the next append first stores the state (which holds every sample taken)
    /// and starts a fresh log.
    log_suspect: AtomicBool,
    /// Seconds since the Unix epoch of the latest correct call (creation before one).
    last_active_unix: AtomicU64,
}

pub struct Registry {
    sessions: RwLock<HashMap<String, Arc<Session>>>,
    store: Store,
    limits: Limits,
    /// False until stored sessions are loaded.
    ready: AtomicBool,
    /// False since a store failed, until a store or probe succeeds (health
    /// reports NOT_SERVING meanwhile).
    store_ok: AtomicBool,
    /// One permit per round that may run at once (`limits.max_concurrent_rounds`).
    /// The async path takes its permit before it moves to a blocking thread, so a
    /// queued round waits on the runtime, not on a blocking thread.
    round_permits: Arc<Semaphore>,
    /// Per tenant, one permit per round it may run at once (with a tenant limit only).
    tenant_rounds: Mutex<HashMap<String, Arc<Semaphore>>>,
    /// Set at shutdown before the final stores: rounds stop, train calls are refused.
    closing: AtomicBool,
}

/// The permits one training round holds: its tenant's (with a tenant limit) and the server's.
struct RoundPermit {
    _tenant: Option<OwnedSemaphorePermit>,
    _server: OwnedSemaphorePermit,
}

/// Inference batches up to this many input values run on the async worker when
/// the session is free (a forward pass of this size takes well under a
/// millisecond); larger ones, every training call, and sessions whose decoder
/// costs more than the pass (`CriticConfig::decodes_slowly`) go to a blocking thread.
/// Measured: the hop costs ~0.03-0.05 ms of a ~0.25 ms one-sample round trip.
const INLINE_VALUES: usize = 16 * 1024;

fn now_unix() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs())
}

fn read<T>(l: &RwLock<T>) -> std::sync::RwLockReadGuard<'_, T> {
    // A panic while holding the lock cannot leave a session half-updated: a
    // round trains a copy and the write lock is held only to append streamed
    // samples (after validation) or to swap in a stored copy. So a poisoned
    // lock is still usable.
    l.read().unwrap_or_else(|p| p.into_inner())
}

fn write<T>(l: &RwLock<T>) -> std::sync::RwLockWriteGuard<'_, T> {
    l.write().unwrap_or_else(|p| p.into_inner())
}

impl Session {
    fn new(meta: SessionMeta, rounds: Rounds) -> Self {
        Session {
            meta,
            config: rounds.critic().config().clone(),
            snapshot: Mutex::new(Snapshot::of(&rounds)),
            training: Mutex::new(()),
            state: RwLock::new(rounds),
            deleting: AtomicBool::new(false),
            deleted: AtomicBool::new(false),
            log_suspect: AtomicBool::new(false),
            last_active_unix: AtomicU64::new(now_unix()),
        }
    }

    /// Up to `limit` per-round records after round `after_round`, and whether more follow.
    /// Reads the committed state: never waits for a round in progress.
    pub fn history_page(&self, after_round: u64, limit: usize) -> (Vec<RoundRecord>, bool) {
        let state = read(&self.state);
        let (page, more) = state.history().page(after_round, limit);
        (page.to_vec(), more)
    }

    /// Seconds since the Unix epoch of the latest correct call.
    pub fn last_active_unix(&self) -> u64 {
        self.last_active_unix.load(Ordering::Relaxed)
    }

    fn touch(&self) {
        self.last_active_unix.store(now_unix(), Ordering::Relaxed);
    }

    /// Statistics as of the latest call that trained.
    pub fn snapshot(&self) -> Snapshot {
        self.snapshot.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

impl Registry {
    pub fn new(store: Store, limits: Limits) -> Self {
        Registry {
            sessions: RwLock::new(HashMap::new()),
            store,
            ready: AtomicBool::new(false),
            store_ok: AtomicBool::new(true),
            round_permits: Arc::new(Semaphore::new(limits.max_concurrent_rounds.max(1))),
            tenant_rounds: Mutex::new(HashMap::new()),
            limits,
            closing: AtomicBool::new(false),
        }
    }

    /// Shutdown: running rounds stop at their next step and further training
    /// calls fail UNAVAILABLE, so that [`Registry::persist_all`] stores states
    /// no round will replace.
    pub fn close(&self) {
        self.closing.store(true, Ordering::SeqCst);
    }

    /// The tenant's round semaphore, when it has a limit of its own.
    fn tenant_round_permits(&self, owner: &str) -> Option<Arc<Semaphore>> {
        let max = self.limits.tenant.max_concurrent_rounds?;
        let mut map = self.tenant_rounds.lock().unwrap_or_else(|p| p.into_inner());
        Some(map.entry(owner.to_string()).or_insert_with(|| Arc::new(Semaphore::new(max.max(1)))).clone())
    }

    /// A round's permits: the tenant's first (a round over its tenant's limit waits
    /// holding nothing another tenant needs), then the server's.
    async fn round_permit(&self, owner: &str) -> RoundPermit {
        let tenant = match self.tenant_round_permits(owner) {
            Some(s) => Some(s.acquire_owned().await.expect("a round semaphore is never closed")),
            None => None,
        };
        let server = self.round_permits.clone().acquire_owned().await.expect("a round semaphore is never closed");
        RoundPermit { _tenant: tenant, _server: server }
    }

    /// [`Registry::round_permit`] for a caller outside the runtime (the async path
    /// brings its own): polls, since a blocking thread has no waker; `None` once
    /// `stop()` says so.
    fn round_permit_blocking(&self, owner: &str, stop: &dyn Fn() -> bool) -> Option<RoundPermit> {
        let poll = |s: &Arc<Semaphore>| loop {
            if let Ok(permit) = s.clone().try_acquire_owned() {
                return Some(permit);
            }
            if stop() {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        let tenant = match self.tenant_round_permits(owner) {
            Some(s) => Some(poll(&s)?),
            None => None,
        };
        Some(RoundPermit { _tenant: tenant, _server: poll(&self.round_permits)? })
    }

    /// Whether the latest store (or probe) succeeded.
    pub fn store_healthy(&self) -> bool {
        self.store_ok.load(Ordering::SeqCst)
    }

    /// After a failed store: probes the disk and marks the store healthy again
    /// when it takes a write (blocking I/O). Only this turns health back on, so
    /// another session's successful store does not hide a failure.
    pub fn recheck_store(&self) -> bool {
        if !self.store_healthy() && self.store.probe().is_ok() {
            self.store_ok.store(true, Ordering::SeqCst);
        }
        self.store_healthy()
    }

    /// Removes a session's sample log once its state is stored; a log that
    /// stays is harmless (its records are older than the state).
    fn clear_log(&self, id: &str) {
        if let Err(e) = self.store.clear_log(id) {
            tracing::warn!(session = %id, error = %e, "cannot remove the sample log (its records are stale)");
        }
    }

    /// Stores a session's state. `Ok` means the new state is what the disk
    /// holds; a failure before the new file replaced the old one is `Err` (the
    /// disk holds the previous state). Any failure marks the store unhealthy
    /// until a probe write succeeds ([`Registry::recheck_store`]).
    fn store(&self, meta: &SessionMeta, state: &Rounds) -> std::io::Result<()> {
        match self.store.save(meta, state) {
            Ok(()) => Ok(()),
            Err(SaveError { replaced, error }) => {
                metrics::counter!(metric::PERSIST_FAILURES).increment(1);
                self.store_ok.store(false, Ordering::SeqCst);
                if replaced {
                    // The new file is in place, so memory must follow it; only the
                    // directory entry's durability is in doubt.
                    tracing::error!(session = %meta.id, error = %error, "stored, but the directory could not be synced");
                    Ok(())
                } else {
                    tracing::error!(session = %meta.id, error = %error, "cannot store session state");
                    Err(error)
                }
            }
        }
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Loads every stored session (blocking I/O). Unreadable files are
    /// returned with the reason and skipped.
    ///
    /// # Errors
    /// When the store directory cannot be read.
    pub fn load(&self) -> std::io::Result<Skipped> {
        let (loaded, failed) = self.store.load_all()?;
        let mut map = write(&self.sessions);
        for mut l in loaded {
            self.replay_log(&l.meta, &mut l.rounds);
            map.insert(l.meta.id.clone(), Arc::new(Session::new(l.meta, l.rounds)));
        }
        metrics::gauge!(metric::SESSIONS).set(map.len() as f64);
        drop(map);
        self.ready.store(true, Ordering::SeqCst);
        Ok(failed)
    }

    /// Applies the logged streamed batches that continue the stored state
    /// (sequence == its received count; older ones are in it already), stores
    /// the result and clears the log. A log that does not continue the state
    /// (a gap, a batch that does not fit) is set aside as `.wal.corrupt`.
    fn replay_log(&self, meta: &SessionMeta, rounds: &mut Rounds) {
        let (mut applied, mut whole) = (0, true);
        for (seq, s) in self.store.read_log(&meta.id) {
            if seq < rounds.received() {
                continue;
            }
            let batch = Batch { obs: &s.obs, actions: &s.actions, rewards: &s.rewards, next_obs: s.next_obs.as_deref() };
            if seq > rounds.received() {
                tracing::error!(session = %meta.id, seq, received = rounds.received(), "the sample log skips samples; replay stops there");
                whole = false;
                break;
            }
            if let Err(e) = rounds.submit(&batch, true) {
                tracing::error!(session = %meta.id, error = %e, "a logged batch does not fit its session; replay stops there");
                whole = false;
                break;
            }
            applied += 1;
        }
        if applied > 0 {
            tracing::info!(session = %meta.id, batches = applied, "replayed streamed samples from the sample log");
            if self.store(meta, rounds).is_err() {
                return; // the log stays: it is replayed again next start
            }
        }
        if whole {
            self.clear_log(&meta.id);
        } else {
            match self.store.set_log_aside(&meta.id) {
                Ok(p) => tracing::error!(session = %meta.id, path = %p.display(), "sample log set aside"),
                Err(e) => tracing::warn!(session = %meta.id, error = %e, "cannot set the sample log aside"),
            }
        }
    }

    fn check_ready(&self) -> Result<(), ServiceError> {
        if self.ready.load(Ordering::SeqCst) {
            Ok(())
        } else {
            Err(ServiceError::Unavailable("loading stored sessions; retry shortly".into()))
        }
    }

    /// Creates, stores and registers a session.
    ///
    /// # Errors
    /// INVALID_ARGUMENT for a bad config, RESOURCE_EXHAUSTED over the limits.
    pub fn create(&self, owner: &str, config: CriticConfig) -> Result<Arc<Session>, ServiceError> {
        self.check_ready()?;
        let max = self.limits.max_batch_samples;
        for (field, v) in [("round_size", config.round_size), ("replay", config.replay)] {
            if v.is_some_and(|v| v > max) {
                return Err(InvalidArgument::new(field, format!("above the server's max batch samples ({max})")).into());
            }
        }
        if config.feature_dim() > self.limits.max_feature_dim {
            return Err(ServiceError::Exhausted(format!(
                "features: width {} above the server's max feature dim ({})",
                config.feature_dim(),
                self.limits.max_feature_dim
            )));
        }
        let params = self.check_cost(&config)?;
        // Checked before the store, and again under the map's write lock.
        let refusal = |map: &HashMap<String, Arc<Session>>| {
            if map.len() >= self.limits.max_sessions {
                return Some(ServiceError::Exhausted(format!("session limit reached ({})", self.limits.max_sessions)));
            }
            if let Some(e) = self.tenant_refusal(owner, map, params) {
                return Some(e);
            }
            let total = map.values().map(|s| s.config.param_count()).sum::<u64>().saturating_add(params);
            (total > self.limits.max_total_params).then(|| {
                ServiceError::Exhausted(format!(
                    "hidden: {params} more parameters would bring all sessions to {total} above the server's max total params ({})",
                    self.limits.max_total_params
                ))
            })
        };
        if let Some(e) = refusal(&read(&self.sessions)) {
            return Err(e);
        }
        let rounds = Rounds::new(config)?;
        let meta = SessionMeta { id: uuid::Uuid::new_v4().to_string(), owner: owner.to_string(), created_unix: now_unix() };
        // Stored before anyone can see it, so that it survives a restart before its first round.
        self.store(&meta, &rounds)
            .map_err(|e| ServiceError::Unavailable(format!("cannot store the session, so it was not created: {e}")))?;
        let session = Arc::new(Session::new(meta, rounds));
        let mut map = write(&self.sessions);
        if let Some(e) = refusal(&map) {
            drop(map);
            let _ = self.store.remove(&session.meta.id);
            return Err(e);
        }
        map.insert(session.meta.id.clone(), session.clone());
        metrics::gauge!(metric::SESSIONS).set(map.len() as f64);
        Ok(session)
    }

    /// The tenant's own limits on a new session of `params` parameters.
    fn tenant_refusal(&self, owner: &str, map: &HashMap<String, Arc<Session>>, params: u64) -> Option<ServiceError> {
        let limits = &self.limits.tenant;
        if limits.max_sessions.is_none() && limits.max_params.is_none() {
            return None;
        }
        let mine = || map.values().filter(|s| s.meta.owner == owner);
        // A token's id is a hash of it: its first 16 hex digits name the tenant, never the token.
        let subject = format!("tenant:{}", owner.get(..16).unwrap_or(owner));
        if let Some(max) = limits.max_sessions.filter(|&max| mine().count() >= max) {
            return Some(ServiceError::Quota { subject, message: format!("this tenant's session limit reached ({max})") });
        }
        let total = mine().map(|s| s.config.param_count()).sum::<u64>().saturating_add(params);
        limits.max_params.filter(|&max| total > max).map(|max| ServiceError::Quota {
            subject,
            message: format!(
                "hidden: {params} more parameters would bring this tenant's sessions to {total} above its max params ({max})"
            ),
        })
    }

    /// RESOURCE_EXHAUSTED when the config's networks or rounds cost more than the
    /// limits allow, checked before anything is allocated.
    /// Returns the config's parameter count.
    fn check_cost(&self, config: &CriticConfig) -> Result<u64, ServiceError> {
        let params = config.param_count();
        if params > self.limits.max_session_params {
            return Err(ServiceError::Exhausted(format!(
                "hidden: {params} parameters above the server's max session params ({})",
                self.limits.max_session_params
            )));
        }
        let work = params.saturating_mul(config.steps_per_round() as u64);
        if work > self.limits.max_round_work {
            return Err(ServiceError::Exhausted(format!(
                "train_steps: {work} parameter updates per sample and round above the server's max round work ({})",
                self.limits.max_round_work
            )));
        }
        Ok(params)
    }

    /// The caller's session.
    ///
    /// # Errors
    /// NOT_FOUND, or PERMISSION_DENIED for another tenant's session.
    pub fn get(&self, owner: &str, id: &str) -> Result<Arc<Session>, ServiceError> {
        self.check_ready()?;
        let session = read(&self.sessions).get(id).cloned().ok_or_else(|| ServiceError::NotFound(id.to_string()))?;
        if session.meta.owner != owner {
            return Err(ServiceError::PermissionDenied(id.to_string()));
        }
        Ok(session)
    }

    /// The caller's sessions, oldest first.
    ///
    /// # Errors
    /// UNAVAILABLE while loading.
    pub fn list(&self, owner: &str) -> Result<Vec<Arc<Session>>, ServiceError> {
        self.check_ready()?;
        let mut v: Vec<_> = read(&self.sessions).values().filter(|s| s.meta.owner == owner).cloned().collect();
        v.sort_by(|a, b| (a.meta.created_unix, &a.meta.id).cmp(&(b.meta.created_unix, &b.meta.id)));
        Ok(v)
    }

    /// Deletes a session: its file first, then the session in memory, so a
    /// delete that fails leaves the session as it was (blocking: waits for a
    /// running round).
    ///
    /// # Errors
    /// As [`Registry::get`]; UNAVAILABLE when the file cannot be removed.
    pub fn delete(&self, owner: &str, id: &str) -> Result<(), ServiceError> {
        let session = self.get(owner, id)?;
        // A round in progress stops at its next step; then no training call runs.
        session.deleting.store(true, Ordering::SeqCst);
        let _training = session.training.lock().unwrap_or_else(|p| p.into_inner());
        if session.deleted.load(Ordering::SeqCst) {
            return Err(ServiceError::NotFound(id.to_string()));
        }
        if let Err(e) = self.store.remove(id) {
            session.deleting.store(false, Ordering::SeqCst);
            return Err(ServiceError::Unavailable(format!("cannot remove the session's file, so it was not deleted: {e}")));
        }
        // Removing the file commits the delete; its sample log only holds samples of it.
        session.deleted.store(true, Ordering::SeqCst);
        self.clear_log(id);
        let len = {
            let mut map = write(&self.sessions);
            map.remove(id);
            map.len()
        };
        metrics::gauge!(metric::SESSIONS).set(len as f64);
        // The last reference, unless a call still holds the session: its memory goes back now.
        drop(_training);
        drop(session);
        crate::heap::trim();
        Ok(())
    }

    /// Corrects a batch: the one entry of Correct and CorrectStream, which owns
    /// where the work runs. The limit on `rows` comes first; `decode` (wire to
    /// samples) then runs where the work runs, and its samples are checked once.
    /// Small inference runs inline on the async worker when the session is free;
    /// training, large batches, and inference that finds a round's swap holding
    /// the session go to a blocking thread.
    ///
    /// # Errors
    /// As [`Registry::correct_blocking`], and `decode`'s rejections.
    pub async fn correct(
        self: &Arc<Self>,
        session: Arc<Session>,
        rows: usize,
        train: bool,
        decode: impl FnOnce(&CriticConfig) -> Result<Samples, InvalidArgument> + Send + 'static,
        stop: Arc<AtomicBool>,
    ) -> Result<Outcome, ServiceError> {
        self.check_rows(rows)?;
        session.touch();
        if !train && rows * session.config.feature_dim() <= INLINE_VALUES && !session.config.decodes_slowly() {
            let samples = decode(&session.config)?.check(&session.config)?;
            // On this worker's own thread: a rayon call would wait for the pool the rounds keep busy.
            let inline = |state: &Rounds| nn::on_calling_thread(|| state.submit_readonly(&samples.batch()));
            match session.state.try_read() {
                Ok(state) => return Ok(inline(&state)),
                Err(std::sync::TryLockError::Poisoned(p)) => return Ok(inline(&p.into_inner())),
                Err(std::sync::TryLockError::WouldBlock) => {}
            }
            return self.off_runtime(move |r| r.correct_blocking(&session, &samples.batch(), false, &stop)).await;
        }
        // A call that will run a round waits for its permit here, on the runtime, and
        // holds a blocking thread only while it trains.
        let permit =
            if train && read(&session.state).trains_on(rows) { Some(self.round_permit(&session.meta.owner).await) } else { None };
        self.off_runtime(move |r| {
            let samples = decode(&session.config)?.check(&session.config)?;
            r.train_or_correct(&session, &samples.batch(), train, &stop, permit)
        })
        .await
    }

    /// Runs registry work on a blocking thread.
    async fn off_runtime<T: Send + 'static>(
        self: &Arc<Self>,
        work: impl FnOnce(&Registry) -> Result<T, ServiceError> + Send + 'static,
    ) -> Result<T, ServiceError> {
        let registry = self.clone();
        tokio::task::spawn_blocking(move || work(&registry))
            .await
            .unwrap_or_else(|e| Err(ServiceError::Internal(format!("worker failed: {e}"))))
    }

    /// Corrects a checked batch (blocking: may train).
    ///
    /// A call that runs a round trains a copy of the session while inference
    /// keeps reading the committed state, stores the copy, and only then swaps
    /// it in: an answer means stored, and a failure (store, `stop`) leaves the
    /// session as it was. `stop` is the caller's cancellation (checked between
    /// training steps and while waiting for a round slot).
    ///
    /// # Errors
    /// UNAVAILABLE when the trained state cannot be stored or the server is
    /// closing, CANCELLED on `stop`, NOT_FOUND once the session was deleted.
    pub fn correct_blocking(
        &self,
        session: &Session,
        batch: &Checked,
        train: bool,
        stop: &AtomicBool,
    ) -> Result<Outcome, ServiceError> {
        self.train_or_correct(session, batch, train, stop, None)
    }

    /// [`Registry::correct_blocking`] with the round permit the caller may hold
    /// already; without one, a round waits for its permit on this thread.
    fn train_or_correct(
        &self,
        session: &Session,
        batch: &Checked,
        train: bool,
        stop: &AtomicBool,
        permit: Option<RoundPermit>,
    ) -> Result<Outcome, ServiceError> {
        if !train {
            return Ok(read(&session.state).submit_readonly(batch));
        }
        let closing = || ServiceError::Unavailable("the server is shutting down; train again after it restarts".into());
        if self.closing.load(Ordering::SeqCst) {
            return Err(closing());
        }
        let _training = session.training.lock().unwrap_or_else(|p| p.into_inner());
        // Training calls run one at a time: delete and shutdown wait for this lock.
        if session.deleted.load(Ordering::SeqCst) {
            return Err(ServiceError::NotFound(session.meta.id.clone()));
        }
        let halt =
            || stop.load(Ordering::SeqCst) || session.deleting.load(Ordering::SeqCst) || self.closing.load(Ordering::SeqCst);
        let cancelled = || {
            if self.closing.load(Ordering::SeqCst) {
                closing()
            } else {
                ServiceError::Cancelled("the call was cancelled, so its samples were not taken".into())
            }
        };
        if halt() {
            return Err(cancelled());
        }
        if !read(&session.state).trains_on(batch.len()) {
            return self.append(session, batch);
        }
        let _permit = match permit {
            Some(p) => p,
            None => self.round_permit_blocking(&session.meta.owner, &halt).ok_or_else(cancelled)?,
        };
        let mut next = read(&session.state).clone();
        let started = Instant::now();
        let outcome = next.submit_until(batch, true, &halt).ok_or_else(cancelled)?;
        metrics::counter!(metric::ROUNDS).increment(1);
        metrics::histogram!(metric::ROUND_SECONDS).record(started.elapsed().as_secs_f64());
        if halt() {
            return Err(cancelled()); // last chance before the round is committed
        }
        self.store(&session.meta, &next).map_err(|e| {
            ServiceError::Unavailable(format!("cannot store the trained session, so the round was not applied: {e}"))
        })?;
        self.clear_log(&session.meta.id);
        *session.snapshot.lock().unwrap_or_else(|p| p.into_inner()) = Snapshot::of(&next);
        let previous = std::mem::replace(&mut *write(&session.state), next);
        drop(previous); // outside the lock
        crate::heap::trim_at_most_every_second();
        Ok(outcome)
    }

    /// Streamed samples short of a round: logged (fsynced) under the read lock,
    /// so inference goes on meanwhile, then appended in place. The caller holds
    /// the session's training lock, so nothing else changes the state between.
    fn append(&self, session: &Session, batch: &Checked) -> Result<Outcome, ServiceError> {
        let refused =
            |e: std::io::Error| ServiceError::Unavailable(format!("cannot log the samples, so they were not taken: {e}"));
        if session.log_suspect.load(Ordering::SeqCst) {
            self.store(&session.meta, &read(&session.state)).map_err(refused)?;
            self.store.clear_log(&session.meta.id).map_err(refused)?;
            session.log_suspect.store(false, Ordering::SeqCst);
        }
        let received = read(&session.state).received();
        self.store.append_log(&session.meta.id, received, batch.batch()).map_err(|e| {
            self.store_ok.store(false, Ordering::SeqCst);
            session.log_suspect.store(true, Ordering::SeqCst);
            metrics::counter!(metric::PERSIST_FAILURES).increment(1);
            refused(e)
        })?;
        let mut state = write(&session.state);
        let outcome = state.submit_until(batch, true, &|| false).expect("short of a round: nothing to stop");
        *session.snapshot.lock().unwrap_or_else(|p| p.into_inner()) = Snapshot::of(&state);
        Ok(outcome)
    }

    /// The batch-size limit on a row count, checked before any array is decoded.
    ///
    /// # Errors
    /// RESOURCE_EXHAUSTED above `--max-batch-samples`.
    fn check_rows(&self, rows: usize) -> Result<(), ServiceError> {
        if rows > self.limits.max_batch_samples {
            return Err(ServiceError::Exhausted(format!(
                "rewards: batch of {rows} samples above the server's max batch samples ({})",
                self.limits.max_batch_samples
            )));
        }
        Ok(())
    }

    /// Stores every session (at shutdown, after [`Registry::close`]: waits for
    /// each session's training call, which stops at its next step). Returns how
    /// many could not be stored.
    pub fn persist_all(&self) -> usize {
        let sessions: Vec<_> = read(&self.sessions).values().cloned().collect();
        let mut failed = 0;
        for s in sessions {
            let _training = s.training.lock().unwrap_or_else(|p| p.into_inner());
            let state = read(&s.state);
            if s.deleted.load(Ordering::SeqCst) {
                continue;
            }
            if self.store(&s.meta, &state).is_err() {
                failed += 1;
            } else {
                self.clear_log(&s.meta.id);
            }
        }
        failed
    }
}
