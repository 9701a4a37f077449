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
use std::sync::{Arc, RwLock};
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
}

impl Default for Limits {
    fn default() -> Self {
        Limits { max_sessions: 1000, max_batch_samples: 100_000, max_feature_dim: 4096 }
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
    pub state: RwLock<Rounds>,
    snapshot: std::sync::Mutex<Snapshot>,
    /// Set by delete, so that a round finishing afterwards does not write the file back.
    deleted: AtomicBool,
}

pub struct Registry {
    sessions: RwLock<HashMap<String, Arc<Session>>>,
    store: Store,
    limits: Limits,
    /// False until stored sessions are loaded.
    ready: AtomicBool,
}

fn now_unix() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs())
}

fn read<T>(l: &RwLock<T>) -> std::sync::RwLockReadGuard<'_, T> {
    // A panic while holding the lock cannot leave a session half-updated (a
    // rejected batch changes nothing; training replaces state at the end), so
    // a poisoned lock is still usable.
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
            snapshot: std::sync::Mutex::new(Snapshot::of(&rounds)),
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
        Registry { sessions: RwLock::new(HashMap::new()), store, limits, ready: AtomicBool::new(false) }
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
        for l in loaded {
            map.insert(l.meta.id.clone(), Arc::new(Session::new(l.meta, l.rounds)));
        }
        metrics::gauge!(metric::SESSIONS).set(map.len() as f64);
        drop(map);
        self.ready.store(true, Ordering::SeqCst);
        Ok(failed)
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
        if let Err(e) = self.store.save(&session.meta, &read(&session.state)) {
            write(&self.sessions).remove(&session.meta.id);
            return Err(ServiceError::Internal(format!("cannot store the session: {e}")));
        }
        Ok(session)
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

    /// Deletes a session and its file (blocking: waits for a running round).
    ///
    /// # Errors
    /// As [`Registry::get`].
    pub fn delete(&self, owner: &str, id: &str) -> Result<(), ServiceError> {
        let session = self.get(owner, id)?;
        let _guard = write(&session.state); // no round in flight past this point
        session.deleted.store(true, Ordering::SeqCst);
        let len = {
            let mut map = write(&self.sessions);
            map.remove(id);
            map.len()
        };
        metrics::gauge!(metric::SESSIONS).set(len as f64);
        self.store.remove(id).map_err(|e| ServiceError::Internal(format!("session deleted, but its file remains: {e}")))
    }

    /// Corrects a batch (blocking: may train). After a round the session is stored.
    ///
    /// # Errors
    /// INVALID_ARGUMENT for a bad batch, RESOURCE_EXHAUSTED over the batch limit.
    pub fn correct(&self, session: &Session, batch: &Batch, train: bool) -> Result<Outcome, ServiceError> {
        self.check_batch(batch)?;
        if !train || session.deleted.load(Ordering::SeqCst) {
            return Ok(read(&session.state).submit_readonly(batch)?);
        }
        let mut state = write(&session.state);
        let started = Instant::now();
        let outcome = state.submit(batch, true)?;
        *session.snapshot.lock().unwrap_or_else(|p| p.into_inner()) = Snapshot::of(&state);
        if outcome.trained {
            metrics::counter!(metric::ROUNDS).increment(1);
            metrics::histogram!(metric::ROUND_SECONDS).record(started.elapsed().as_secs_f64());
            self.persist(session, &state);
        }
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

    fn persist(&self, session: &Session, state: &Rounds) {
        if session.deleted.load(Ordering::SeqCst) {
            return;
        }
        if let Err(e) = self.store.save(&session.meta, state) {
            metrics::counter!(metric::PERSIST_FAILURES).increment(1);
            tracing::error!(session = %session.meta.id, error = %e, "cannot store session state");
        }
    }

    /// Stores every session (at shutdown; waits for rounds in flight).
    pub fn persist_all(&self) {
        let sessions: Vec<_> = read(&self.sessions).values().cloned().collect();
        for s in sessions {
            let state = write(&s.state);
            self.persist(&s, &state);
        }
    }
}
