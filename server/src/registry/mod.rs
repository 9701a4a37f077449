//! The stored sessions: a concurrent map from id to session, admission
//! (limits and quotas), and what each call finds (loading a session that idled
//! out of memory). Where corrections run and how rounds commit is in
//! [`rounds`]; loading, unloading and expiry in [`residency`].
//!
//! Why std locks: every critical section is short map work or runs on a
//! blocking thread (training, file I/O), never across an `.await`. Each session
//! has its own `RwLock`: training takes it for writing only to swap in a stored
//! copy (so one session's training never blocks another session), inference
//! for reading (so corrections of one session run in parallel).

mod error;
mod residency;
mod rounds;
mod session;

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{SystemTime, UNIX_EPOCH};

use tokio::sync::Semaphore;

pub use error::{Limit, ServiceError};
pub use session::{Resident, Session, Snapshot};

use crate::metric;
use crate::store::{SaveError, SessionMeta, Store};
use reward_critic::critic::{CriticConfig, InvalidArgument, Rounds};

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
    /// Bytes all sessions together may keep, each charged its
    /// [`CriticConfig::memory_bound`] (parameters, optimiser moments, windows, pending
    /// samples), checked at create. The working memory of calls in progress is on top.
    pub max_total_memory: u64,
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
    /// Bytes of one tenant's sessions together, each charged its memory bound.
    pub max_memory: Option<u64>,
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
            // 16 GiB: a default GDRC session keeps at most about 4 MB.
            max_total_memory: 16 << 30,
            tenant: TenantLimits::default(),
        }
    }
}

/// One stored session: its resident part always, its state while loaded.
struct Slot {
    resident: Arc<Resident>,
    loaded: Option<Arc<Session>>,
}

pub struct Registry {
    sessions: RwLock<HashMap<String, Slot>>,
    store: Store,
    limits: Limits,
    /// Sessions idle this long leave memory (`None`: they stay); see [`residency`].
    idle_unload: Option<std::time::Duration>,
    /// The ttl of sessions created without one (`None`: kept until deleted).
    default_ttl: Option<u64>,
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

/// Bytes for a message: exact, with the MiB beside them.
fn bytes(n: u64) -> String {
    format!("{n} bytes ({:.1} MiB)", n as f64 / (1u64 << 20) as f64)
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

impl Registry {
    pub fn new(store: Store, limits: Limits) -> Self {
        Registry {
            sessions: RwLock::new(HashMap::new()),
            store,
            idle_unload: None,
            default_ttl: None,
            ready: AtomicBool::new(false),
            store_ok: AtomicBool::new(true),
            round_permits: Arc::new(Semaphore::new(limits.max_concurrent_rounds.max(1))),
            tenant_rounds: Mutex::new(HashMap::new()),
            limits,
            closing: AtomicBool::new(false),
        }
    }

    /// Sessions with no call for `idle` leave memory until their next call
    /// ([`Registry::unload_idle`] does it; `None` keeps them loaded).
    pub fn with_idle_unload(mut self, idle: Option<std::time::Duration>) -> Self {
        self.idle_unload = idle;
        self
    }

    /// Sessions created without a ttl get this one (seconds; `None`: none).
    pub fn with_default_ttl(mut self, ttl: Option<u64>) -> Self {
        self.default_ttl = ttl;
        self
    }

    /// Shutdown: running rounds stop at their next step and further training
    /// calls fail UNAVAILABLE, so that [`Registry::persist_all`] stores states
    /// no round will replace.
    pub fn close(&self) {
        self.closing.store(true, Ordering::SeqCst);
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

    /// Stores a loaded session's state (as [`Registry::store`]) and notes how
    /// many streamed samples the file now holds.
    fn store_state(&self, session: &Session, state: &Rounds) -> std::io::Result<()> {
        self.store(session.meta(), state)?;
        session.stored_received.store(state.received(), Ordering::SeqCst);
        Ok(())
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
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
    pub fn create(&self, owner: &str, config: CriticConfig, ttl_seconds: Option<u64>) -> Result<Arc<Session>, ServiceError> {
        self.check_ready()?;
        let max = self.limits.max_batch_samples;
        for (field, v) in [("round_size", config.round_size), ("replay", config.replay)] {
            if v.is_some_and(|v| v > max) {
                return Err(InvalidArgument::new(field, format!("above the server's max batch samples ({max})")).into());
            }
        }
        if config.feature_dim() > self.limits.max_feature_dim {
            return Err(ServiceError::Exhausted {
                limit: Limit::FeatureDim,
                message: format!(
                    "features: width {} above the server's max feature dim ({})",
                    config.feature_dim(),
                    self.limits.max_feature_dim
                ),
            });
        }
        let params = self.check_cost(&config)?;
        let memory = config.memory_bound();
        // Checked before the store, and again under the map's write lock.
        let refusal = |map: &HashMap<String, Slot>| {
            if map.len() >= self.limits.max_sessions {
                return Some(ServiceError::Exhausted {
                    limit: Limit::Sessions,
                    message: format!("session limit reached ({})", self.limits.max_sessions),
                });
            }
            if let Some(e) = self.tenant_refusal(owner, map, params, memory) {
                return Some(e);
            }
            let held = map.values().map(|s| s.resident.memory_bound).fold(0u64, u64::saturating_add).saturating_add(memory);
            if held > self.limits.max_total_memory {
                return Some(ServiceError::Exhausted {
                    limit: Limit::TotalMemory,
                    message: format!(
                        "a session that can hold {} would bring all sessions to {} above the server's max total memory ({})",
                        bytes(memory),
                        bytes(held),
                        bytes(self.limits.max_total_memory)
                    ),
                });
            }
            let total = map.values().map(|s| s.resident.config.param_count()).sum::<u64>().saturating_add(params);
            (total > self.limits.max_total_params).then(|| ServiceError::Exhausted {
                limit: Limit::TotalParams,
                message: format!(
                    "hidden: {params} more parameters would bring all sessions to {total} above the server's max total params ({})",
                    self.limits.max_total_params
                ),
            })
        };
        if let Some(e) = refusal(&read(&self.sessions)) {
            return Err(e);
        }
        let rounds = Rounds::new(config)?;
        let meta = SessionMeta {
            id: uuid::Uuid::new_v4().to_string(),
            owner: owner.to_string(),
            created_unix: now_unix(),
            ttl_seconds: ttl_seconds.or(self.default_ttl),
        };
        // Stored before anyone can see it, so that it survives a restart before its first round.
        self.store(&meta, &rounds)
            .map_err(|e| ServiceError::Unavailable(format!("cannot store the session, so it was not created: {e}")))?;
        let resident = Arc::new(Resident::new(meta, &rounds, now_unix()));
        let session = Arc::new(Session::new(resident.clone(), rounds));
        let mut map = write(&self.sessions);
        if let Some(e) = refusal(&map) {
            drop(map);
            let _ = self.store.remove(&resident.meta.id);
            return Err(e);
        }
        map.insert(resident.meta.id.clone(), Slot { resident, loaded: Some(session.clone()) });
        Self::set_gauges(&map);
        Ok(session)
    }

    /// The tenant's own limits on a new session of `params` parameters.
    fn tenant_refusal(&self, owner: &str, map: &HashMap<String, Slot>, params: u64, memory: u64) -> Option<ServiceError> {
        let limits = &self.limits.tenant;
        if limits.max_sessions.is_none() && limits.max_params.is_none() && limits.max_memory.is_none() {
            return None;
        }
        let mine = || map.values().map(|s| &s.resident).filter(|s| s.meta.owner == owner);
        // A token's id is a hash of it: its first 16 hex digits name the tenant, never the token.
        let subject = format!("tenant:{}", owner.get(..16).unwrap_or(owner));
        if let Some(max) = limits.max_sessions.filter(|&max| mine().count() >= max) {
            return Some(ServiceError::Quota {
                limit: Limit::TenantSessions,
                subject,
                message: format!("this tenant's session limit reached ({max})"),
            });
        }
        let held = mine().map(|s| s.memory_bound).fold(0u64, u64::saturating_add).saturating_add(memory);
        if let Some(max) = limits.max_memory.filter(|&max| held > max) {
            return Some(ServiceError::Quota {
                limit: Limit::TenantMemory,
                subject,
                message: format!(
                    "a session that can hold {} would bring this tenant's sessions to {} above its max memory ({})",
                    bytes(memory),
                    bytes(held),
                    bytes(max)
                ),
            });
        }
        let total = mine().map(|s| s.config.param_count()).sum::<u64>().saturating_add(params);
        limits.max_params.filter(|&max| total > max).map(|max| ServiceError::Quota {
            limit: Limit::TenantParams,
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
            return Err(ServiceError::Exhausted {
                limit: Limit::SessionParams,
                message: format!(
                    "hidden: {params} parameters above the server's max session params ({})",
                    self.limits.max_session_params
                ),
            });
        }
        let work = params.saturating_mul(config.steps_per_round() as u64);
        if work > self.limits.max_round_work {
            return Err(ServiceError::Exhausted {
                limit: Limit::RoundWork,
                message: format!(
                    "train_steps: {work} parameter updates per sample and round above the server's max round work ({})",
                    self.limits.max_round_work
                ),
            });
        }
        Ok(params)
    }

    /// The caller's slot of session `id`, seen through `view` under the map's read lock.
    ///
    /// # Errors
    /// NOT_FOUND, or PERMISSION_DENIED for another tenant's session.
    fn slot<T>(&self, owner: &str, id: &str, view: impl FnOnce(&Slot) -> T) -> Result<T, ServiceError> {
        self.check_ready()?;
        let map = read(&self.sessions);
        let slot = map.get(id).ok_or_else(|| ServiceError::NotFound(id.to_string()))?;
        if slot.resident.meta.owner != owner {
            return Err(ServiceError::PermissionDenied(id.to_string()));
        }
        Ok(view(slot))
    }

    /// The caller's session as it stays in memory, and whether it is loaded: what
    /// GetSession and the session list show (never reads a file).
    ///
    /// # Errors
    /// NOT_FOUND, or PERMISSION_DENIED for another tenant's session.
    pub fn resident(&self, owner: &str, id: &str) -> Result<(Arc<Resident>, bool), ServiceError> {
        self.slot(owner, id, |s| (s.resident.clone(), s.loaded.is_some()))
    }

    /// The caller's session, when it is in memory; `Ok(None)` when it must be
    /// loaded first ([`Registry::get`]).
    fn get_loaded(&self, owner: &str, id: &str) -> Result<Option<Arc<Session>>, ServiceError> {
        self.slot(owner, id, |s| s.loaded.clone())
    }

    /// The caller's session, loaded: from memory, or read back from its file
    /// when it idled out (blocking I/O then).
    ///
    /// # Errors
    /// NOT_FOUND, or PERMISSION_DENIED for another tenant's session;
    /// UNAVAILABLE when its file cannot be read back.
    pub fn get(&self, owner: &str, id: &str) -> Result<Arc<Session>, ServiceError> {
        match self.get_loaded(owner, id)? {
            Some(session) => Ok(session),
            None => self.load_session(owner, id),
        }
    }

    /// [`Registry::get`] for the async path: a session in memory is returned at
    /// once; reading one back runs on a blocking thread.
    ///
    /// # Errors
    /// As [`Registry::get`].
    pub async fn get_async(self: &Arc<Self>, owner: &str, id: &str) -> Result<Arc<Session>, ServiceError> {
        if let Some(session) = self.get_loaded(owner, id)? {
            return Ok(session);
        }
        let (registry, owner, id) = (self.clone(), owner.to_string(), id.to_string());
        tokio::task::spawn_blocking(move || registry.load_session(&owner, &id))
            .await
            .unwrap_or_else(|e| Err(ServiceError::Internal(format!("worker failed: {e}"))))
    }

    /// The caller's sessions, oldest first, each with whether it is loaded.
    ///
    /// # Errors
    /// UNAVAILABLE while loading.
    pub fn list(&self, owner: &str) -> Result<Vec<(Arc<Resident>, bool)>, ServiceError> {
        self.check_ready()?;
        let mut v: Vec<_> = read(&self.sessions)
            .values()
            .filter(|s| s.resident.meta.owner == owner)
            .map(|s| (s.resident.clone(), s.loaded.is_some()))
            .collect();
        v.sort_by(|(a, _), (b, _)| (a.meta.created_unix, &a.meta.id).cmp(&(b.meta.created_unix, &b.meta.id)));
        Ok(v)
    }

    fn set_gauges(map: &HashMap<String, Slot>) {
        metrics::gauge!(metric::SESSIONS).set(map.len() as f64);
        metrics::gauge!(metric::SESSIONS_LOADED).set(map.values().filter(|s| s.loaded.is_some()).count() as f64);
    }

    /// Deletes a session: its file first, then the session in memory, so a
    /// delete that fails leaves the session as it was (blocking: waits for a
    /// running round).
    ///
    /// # Errors
    /// As [`Registry::resident`]; UNAVAILABLE when the file cannot be removed.
    pub fn delete(&self, owner: &str, id: &str) -> Result<(), ServiceError> {
        let (resident, _) = self.resident(owner, id)?;
        self.remove(&resident, &|| true).map(|_| ())
    }

    /// Removes a session (file, log, memory) if `still_wanted` holds once
    /// nothing else can touch it; returns whether it was removed. A loaded
    /// session's running round stops at its next step; an unloaded one is
    /// kept from loading meanwhile.
    fn remove(&self, resident: &Arc<Resident>, still_wanted: &dyn Fn() -> bool) -> Result<bool, ServiceError> {
        let id = resident.meta.id.as_str();
        // No load starts while this is held, so a session unloaded now stays so.
        let _loading = resident.loading.lock().unwrap_or_else(|p| p.into_inner());
        let loaded = {
            let map = read(&self.sessions);
            match map.get(id) {
                Some(slot) if Arc::ptr_eq(&slot.resident, resident) => slot.loaded.clone(),
                _ => return Err(ServiceError::NotFound(id.to_string())),
            }
        };
        let _training = loaded.as_ref().map(|session| {
            // A round in progress stops at its next step; then no training call runs.
            session.deleting.store(true, Ordering::SeqCst);
            session.training.lock().unwrap_or_else(|p| p.into_inner())
        });
        let undo = || {
            if let Some(s) = &loaded {
                s.deleting.store(false, Ordering::SeqCst);
            }
        };
        if loaded.as_ref().is_some_and(|s| s.deleted.load(Ordering::SeqCst)) {
            return Err(ServiceError::NotFound(id.to_string()));
        }
        if !still_wanted() {
            undo();
            return Ok(false);
        }
        if let Err(e) = self.store.remove(id) {
            undo();
            return Err(ServiceError::Unavailable(format!("cannot remove the session's file, so it was not deleted: {e}")));
        }
        // Removing the file commits the delete; its sample log only holds samples of it.
        if let Some(s) = &loaded {
            s.deleted.store(true, Ordering::SeqCst);
        }
        self.clear_log(id);
        {
            let mut map = write(&self.sessions);
            map.remove(id);
            Self::set_gauges(&map);
        }
        // The last reference, unless a call still holds the session: its memory goes back now.
        drop(_training);
        drop(loaded);
        crate::heap::trim();
        Ok(true)
    }

    /// Stores every loaded session (at shutdown, after [`Registry::close`]:
    /// waits for each session's training call, which stops at its next step;
    /// an unloaded session's file is its state already). Returns how many
    /// could not be stored.
    pub fn persist_all(&self) -> usize {
        let sessions: Vec<_> = read(&self.sessions).values().filter_map(|s| s.loaded.clone()).collect();
        let mut failed = 0;
        for s in sessions {
            let _training = s.training.lock().unwrap_or_else(|p| p.into_inner());
            let state = read(&s.state);
            if s.deleted.load(Ordering::SeqCst) {
                continue;
            }
            if self.store_state(&s, &state).is_err() {
                failed += 1;
            } else {
                self.clear_log(&s.meta().id);
            }
        }
        failed
    }
}
