//! The live sessions: a concurrent map from id to session, limits, and the
//! persistence of each session after every training round.
//!
//! Why std locks: every critical section is short map work or runs on a
//! blocking thread (training), never across an `.await`. Each session has its
//! own `RwLock`: training takes it for writing (so one session's training
//! never blocks another session), inference for reading (so corrections of
//! one session run in parallel).

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, RwLock};
use std::time::Duration;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use tonic::Status;

use super::metric;
use super::store::{SessionMeta, Skipped, Store};
use crate::critic::{Batch, CriticConfig, InvalidArgument, Outcome, Rounds, Stats};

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
            ServiceError::Invalid(_) => Status::invalid_argument(msg),
            ServiceError::NotFound(_) => Status::not_found(msg),
            ServiceError::PermissionDenied(_) => Status::permission_denied(msg),
            ServiceError::Exhausted(_) => Status::resource_exhausted(msg),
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
    /// Set by delete, so that a round finishing afterwards does not write the file back.
    deleted: AtomicBool,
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
    /// Rounds running now, against `limits.max_concurrent_rounds`.
    rounds_running: Mutex<usize>,
    round_done: Condvar,
}

/// A slot among the concurrent rounds, given back on drop.
struct RoundSlot<'a>(&'a Registry);

impl Drop for RoundSlot<'_> {
    fn drop(&mut self) {
        *self.0.rounds_running.lock().unwrap_or_else(|p| p.into_inner()) -= 1;
        self.0.round_done.notify_one();
    }
}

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
            deleted: AtomicBool::new(false),
        }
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
            limits,
            ready: AtomicBool::new(false),
            store_ok: AtomicBool::new(true),
            rounds_running: Mutex::new(0),
            round_done: Condvar::new(),
        }
    }

    /// Waits for a free round slot; `None` once `stop` is set while waiting.
    fn round_slot(&self, stop: &AtomicBool) -> Option<RoundSlot<'_>> {
        let mut running = self.rounds_running.lock().unwrap_or_else(|p| p.into_inner());
        while *running >= self.limits.max_concurrent_rounds.max(1) {
            if stop.load(Ordering::SeqCst) {
                return None;
            }
            running = self.round_done.wait_timeout(running, Duration::from_millis(50)).unwrap_or_else(|p| p.into_inner()).0;
        }
        *running += 1;
        Some(RoundSlot(self))
    }

    /// Whether the latest store (or probe) succeeded.
    pub fn store_healthy(&self) -> bool {
        self.store_ok.load(Ordering::SeqCst)
    }

    /// After a failed store: probes the disk and marks the store healthy again
    /// when it takes a write (blocking I/O).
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

    /// Stores a session's state, recording the outcome for health and metrics.
    fn store(&self, meta: &SessionMeta, state: &Rounds) -> std::io::Result<()> {
        let saved = self.store.save(meta, state);
        if let Err(e) = &saved {
            metrics::counter!(metric::PERSIST_FAILURES).increment(1);
            tracing::error!(session = %meta.id, error = %e, "cannot store session state");
        }
        self.store_ok.store(saved.is_ok(), Ordering::SeqCst);
        saved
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

    /// Applies the logged streamed batches that the stored state does not hold
    /// yet, stores the result and clears the log.
    fn replay_log(&self, meta: &SessionMeta, rounds: &mut Rounds) {
        let mut applied = 0;
        for (seq, s) in self.store.read_log(&meta.id) {
            if seq < rounds.received() {
                continue; // already in the stored state
            }
            let batch = Batch { obs: &s.obs, actions: &s.actions, rewards: &s.rewards, next_obs: s.next_obs.as_deref() };
            if let Err(e) = rounds.submit(&batch, true) {
                tracing::error!(session = %meta.id, error = %e, "a logged batch does not fit its session; replay stops there");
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
        if let Err(e) = self.store.clear_log(&meta.id) {
            tracing::warn!(session = %meta.id, error = %e, "cannot remove the sample log (its records are stale)");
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
        self.check_cost(&config)?;
        let rounds = Rounds::new(config)?;
        let meta = SessionMeta { id: uuid::Uuid::new_v4().to_string(), owner: owner.to_string(), created_unix: now_unix() };
        let session = Arc::new(Session::new(meta, rounds));
        {
            let mut map = write(&self.sessions);
            if map.len() >= self.limits.max_sessions {
                return Err(ServiceError::Exhausted(format!("session limit reached ({})", self.limits.max_sessions)));
            }
            map.insert(session.meta.id.clone(), session.clone());
            metrics::gauge!(metric::SESSIONS).set(map.len() as f64);
        }
        // Stored at once, so that a session survives a restart before its first round.
        if let Err(e) = self.store(&session.meta, &read(&session.state)) {
            let len = {
                let mut map = write(&self.sessions);
                map.remove(&session.meta.id);
                map.len()
            };
            metrics::gauge!(metric::SESSIONS).set(len as f64);
            return Err(ServiceError::Unavailable(format!("cannot store the session, so it was not created: {e}")));
        }
        Ok(session)
    }

    /// RESOURCE_EXHAUSTED when the config's networks or rounds cost more than the
    /// limits allow, checked before anything is allocated.
    fn check_cost(&self, config: &CriticConfig) -> Result<(), ServiceError> {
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
        Ok(())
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
        let _guard = write(&session.state); // no round in flight past this point
        self.store
            .remove(id)
            .map_err(|e| ServiceError::Unavailable(format!("cannot remove the session's file, so it was not deleted: {e}")))?;
        session.deleted.store(true, Ordering::SeqCst);
        let len = {
            let mut map = write(&self.sessions);
            map.remove(id);
            map.len()
        };
        metrics::gauge!(metric::SESSIONS).set(len as f64);
        Ok(())
    }

    /// Corrects a batch (blocking: may train).
    ///
    /// A call that runs a round trains a copy of the session while inference
    /// keeps reading the committed state, stores the copy, and only then swaps
    /// it in: an answer means stored, and a failure (store, `stop`) leaves the
    /// session as it was. `stop` is the caller's cancellation (checked between
    /// training steps and while waiting for a round slot).
    ///
    /// # Errors
    /// INVALID_ARGUMENT for a bad batch, RESOURCE_EXHAUSTED over the batch limit,
    /// UNAVAILABLE when the trained state cannot be stored, CANCELLED on `stop`.
    pub fn correct(&self, session: &Session, batch: &Batch, train: bool, stop: &AtomicBool) -> Result<Outcome, ServiceError> {
        self.check_batch(batch)?;
        if !train || session.deleted.load(Ordering::SeqCst) {
            return Ok(read(&session.state).submit_readonly(batch)?);
        }
        let _training = session.training.lock().unwrap_or_else(|p| p.into_inner());
        if !read(&session.state).trains_on(batch.len()) {
            // Streaming samples short of a round: logged (fsynced) first, then
            // appended in place, so an answer means they survive a crash.
            batch.validate(&session.config)?;
            let mut state = write(&session.state);
            self.store.append_log(&session.meta.id, state.received(), batch).map_err(|e| {
                self.store_ok.store(false, Ordering::SeqCst);
                metrics::counter!(metric::PERSIST_FAILURES).increment(1);
                ServiceError::Unavailable(format!("cannot log the samples, so they were not taken: {e}"))
            })?;
            let outcome = state.submit(batch, true)?;
            *session.snapshot.lock().unwrap_or_else(|p| p.into_inner()) = Snapshot::of(&state);
            return Ok(outcome);
        }
        let cancelled = || ServiceError::Cancelled("the call was cancelled, so its round was not applied".into());
        let _slot = self.round_slot(stop).ok_or_else(cancelled)?;
        let mut next = read(&session.state).clone();
        let started = Instant::now();
        let outcome = next.submit_until(batch, true, stop)?.ok_or_else(cancelled)?;
        metrics::counter!(metric::ROUNDS).increment(1);
        metrics::histogram!(metric::ROUND_SECONDS).record(started.elapsed().as_secs_f64());
        if !session.deleted.load(Ordering::SeqCst) {
            self.store(&session.meta, &next).map_err(|e| {
                ServiceError::Unavailable(format!("cannot store the trained session, so the round was not applied: {e}"))
            })?;
            self.clear_log(&session.meta.id);
        }
        *session.snapshot.lock().unwrap_or_else(|p| p.into_inner()) = Snapshot::of(&next);
        *write(&session.state) = next;
        Ok(outcome)
    }

    /// Inference without blocking: `None` when a round holds the session (then
    /// use [`Registry::correct`] on a blocking thread).
    pub fn try_infer(&self, session: &Session, batch: &Batch) -> Option<Result<Outcome, ServiceError>> {
        if let Err(e) = self.check_batch(batch) {
            return Some(Err(e));
        }
        let state = match session.state.try_read() {
            Ok(s) => s,
            Err(std::sync::TryLockError::Poisoned(p)) => p.into_inner(),
            Err(std::sync::TryLockError::WouldBlock) => return None,
        };
        Some(state.submit_readonly(batch).map_err(ServiceError::from))
    }

    fn check_batch(&self, batch: &Batch) -> Result<(), ServiceError> {
        if batch.len() > self.limits.max_batch_samples {
            return Err(ServiceError::Exhausted(format!(
                "rewards: batch of {} samples above the server's max batch samples ({})",
                batch.len(),
                self.limits.max_batch_samples
            )));
        }
        Ok(())
    }

    /// Stores every session (at shutdown; waits for rounds in flight). Returns
    /// how many could not be stored.
    pub fn persist_all(&self) -> usize {
        let sessions: Vec<_> = read(&self.sessions).values().cloned().collect();
        let mut failed = 0;
        for s in sessions {
            let state = write(&s.state);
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
