//! Which sessions are in memory: the load of every stored session at start,
//! a session's reload from its file on the first call after it idled out,
//! the sweep that unloads idle sessions, and the one that deletes sessions
//! idle past their ttl.
//!
//! The invariant that makes an unload safe: a session leaves memory only when
//! its file holds all of its state (stored first when samples arrived since)
//! and no call holds it (the map is its one owner, checked under the map's
//! write lock, so no call can take it meanwhile). Until it is loaded again
//! nothing writes its file, so the reload is the state it had, bit for bit.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use super::{now_unix, read, write, Registry, Resident, ServiceError, Session, Slot};
use crate::metric;
use crate::store::{SessionMeta, Skipped};
use reward_critic::critic::Rounds;

impl Registry {
    /// Loads every stored session (blocking I/O): with idle unload on, only the
    /// resident part stays in memory (the first call reads the state back).
    /// Unreadable files are returned with the reason and skipped.
    ///
    /// # Errors
    /// When the store directory cannot be read.
    pub fn load(&self) -> std::io::Result<Skipped> {
        let keep_loaded = self.idle_unload.is_none();
        let failed = self.store.load_each(|mut l| {
            let stored = self.replay_log(&l.meta, &mut l.rounds);
            // Idle time counts from the latest store: calls since it are not on disk.
            let active = l.meta.created_unix.max(l.stored_unix);
            let resident = Arc::new(Resident::new(l.meta, &l.rounds, active));
            let session = Arc::new(Session::new(resident.clone(), l.rounds));
            if !stored {
                // The log could not be folded into the file: the state is only whole in memory.
                session.stored_received.store(0, Ordering::SeqCst);
            }
            let loaded = (keep_loaded || !stored).then_some(session);
            write(&self.sessions).insert(resident.meta.id.clone(), Slot { resident, loaded });
        })?;
        Self::set_gauges(&read(&self.sessions));
        crate::heap::trim();
        self.ready.store(true, Ordering::SeqCst);
        Ok(failed)
    }

    /// Applies the logged streamed batches that continue the stored state
    /// (sequence == its received count; older ones are in it already), stores
    /// the result and clears the log. A log that does not continue the state
    /// (a gap, a batch that does not fit) is set aside as `.wal.corrupt`.
    /// Returns whether the file now holds the whole state.
    fn replay_log(&self, meta: &SessionMeta, rounds: &mut Rounds) -> bool {
        let (mut applied, mut whole) = (0, true);
        for (seq, s) in self.store.read_log(&meta.id) {
            if seq < rounds.received() {
                continue;
            }
            let batch = s.as_batch();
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
                return false; // the log stays: it is replayed again next start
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
        true
    }

    /// Reads an unloaded session back from its file (blocking I/O). One load
    /// of a session at a time: a call that waited finds it loaded.
    pub(super) fn load_session(&self, owner: &str, id: &str) -> Result<Arc<Session>, ServiceError> {
        let (resident, _) = self.resident(owner, id)?;
        let _loading = resident.loading.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(session) = self.get_loaded(owner, id)? {
            return Ok(session);
        }
        let mut loaded = self.store.load(id).map_err(|e| {
            tracing::error!(session = %id, error = %e, "cannot read an unloaded session back");
            ServiceError::Unavailable(format!("cannot read the session back from its file: {e}"))
        })?;
        let whole = self.replay_log(&resident.meta, &mut loaded.rounds);
        let session = Arc::new(Session::new(resident.clone(), loaded.rounds));
        if !whole {
            session.stored_received.store(0, Ordering::SeqCst);
        }
        let mut map = write(&self.sessions);
        // A delete waits for `loading`, so the slot is still this session's.
        let slot = map.get_mut(id).ok_or_else(|| ServiceError::NotFound(id.to_string()))?;
        slot.loaded = Some(session.clone());
        Self::set_gauges(&map);
        metrics::counter!(metric::SESSION_RELOADS).increment(1);
        Ok(session)
    }

    /// Unloads every loaded session idle for the configured time (blocking:
    /// may store). A session busy with a call or a round stays. Returns how
    /// many were unloaded.
    pub fn unload_idle(&self) -> usize {
        let Some(idle) = self.idle_unload else { return 0 };
        let now = now_unix();
        let idle_secs = idle.as_secs();
        let candidates: Vec<Arc<Session>> = read(&self.sessions)
            .values()
            .filter(|s| s.resident.idle_for(idle_secs, now))
            .filter_map(|s| s.loaded.clone())
            .collect();
        let mut unloaded = 0;
        for session in candidates {
            if self.unload(session, idle_secs, now) {
                unloaded += 1;
            }
        }
        if unloaded > 0 {
            crate::heap::trim();
            tracing::debug!(sessions = unloaded, "unloaded idle sessions");
        }
        unloaded
    }

    /// Unloads one session if it is still idle and nothing holds it.
    fn unload(&self, session: Arc<Session>, idle_secs: u64, now: u64) -> bool {
        // A training call in progress keeps it; holding this, no append or round starts.
        let Ok(_training) = session.training.try_lock() else { return false };
        if session.deleted.load(Ordering::SeqCst) || self.closing.load(Ordering::SeqCst) {
            return false;
        }
        {
            let state = read(&session.state);
            if state.received() != session.stored_received.load(Ordering::SeqCst) {
                // Samples since the latest store: the file must hold them before memory lets go.
                if self.store_state(&session, &state).is_err() {
                    return false;
                }
                self.clear_log(&session.meta().id);
            }
        }
        let mut map = write(&self.sessions);
        let Some(slot) = map.get_mut(&session.meta().id) else { return false };
        // Two owners: the map and `session`. Any other is a call in progress.
        let only_owner = slot.loaded.as_ref().is_some_and(|s| Arc::ptr_eq(s, &session)) && Arc::strong_count(&session) == 2;
        if !only_owner || !session.resident.idle_for(idle_secs, now) {
            return false;
        }
        slot.loaded = None;
        Self::set_gauges(&map);
        metrics::counter!(metric::SESSION_UNLOADS).increment(1);
        true
    }

    /// Deletes every session idle past its ttl, files included (blocking I/O).
    /// Returns how many were deleted.
    pub fn expire(&self) -> usize {
        let now = now_unix();
        let due: Vec<Arc<Resident>> = read(&self.sessions)
            .values()
            .map(|s| &s.resident)
            .filter(|r| r.expires_unix().is_some_and(|t| t <= now))
            .cloned()
            .collect();
        let mut expired = 0;
        for resident in due {
            // A call that came since keeps it.
            let still_due = || resident.expires_unix().is_some_and(|t| t <= now_unix());
            match self.remove(&resident, &still_due) {
                Ok(true) => {
                    expired += 1;
                    metrics::counter!(metric::SESSION_EXPIRIES).increment(1);
                    tracing::info!(session = %resident.meta.id, ttl_seconds = resident.meta.ttl_seconds, "session expired: deleted after its ttl without a call");
                }
                Ok(false) | Err(ServiceError::NotFound(_)) => {}
                Err(e) => {
                    tracing::warn!(session = %resident.meta.id, error = %e, "cannot delete an expired session; retried at the next sweep")
                }
            }
        }
        expired
    }
}
