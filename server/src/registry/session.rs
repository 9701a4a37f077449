//! One session in memory: what stays resident for every stored session
//! ([`Resident`]: id, owner, config, statistics, activity) and, while it is
//! loaded, its critic state ([`Session`]).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};

use crate::store::SessionMeta;
use reward_critic::critic::{CriticConfig, RoundRecord, Rounds, Stats};

use super::{now_unix, read};

/// What GetSession shows, refreshed after every training call, so that
/// reading it never waits for a round in progress (or loads the session).
#[derive(Clone, Debug)]
pub struct Snapshot {
    pub stats: Stats,
    pub pending: usize,
    pub buffer_bytes: usize,
}

impl Snapshot {
    pub(super) fn of(r: &Rounds) -> Self {
        Snapshot { stats: r.critic().stats(), pending: r.pending(), buffer_bytes: r.buffer_bytes() }
    }
}

/// What the server keeps of every stored session, loaded or not: a few
/// kilobytes, so that many more sessions can be stored than fit in memory.
pub struct Resident {
    pub meta: SessionMeta,
    /// The session's config (immutable; also inside the state).
    pub config: CriticConfig,
    /// The most memory the session keeps ([`CriticConfig::memory_bound`]): what the
    /// memory limits charge it.
    pub memory_bound: u64,
    snapshot: Mutex<Snapshot>,
    /// Seconds since the Unix epoch of the latest call on the session.
    last_active_unix: AtomicU64,
    /// Held while the session is read from its file, and by a delete of an
    /// unloaded session: one load at a time, and none racing a delete.
    pub(super) loading: Mutex<()>,
}

impl Resident {
    pub(super) fn new(meta: SessionMeta, rounds: &Rounds, last_active_unix: u64) -> Self {
        Resident {
            meta,
            config: rounds.critic().config().clone(),
            memory_bound: rounds.critic().config().memory_bound(),
            snapshot: Mutex::new(Snapshot::of(rounds)),
            last_active_unix: AtomicU64::new(last_active_unix),
            loading: Mutex::new(()),
        }
    }

    /// Statistics as of the latest call that trained.
    pub fn snapshot(&self) -> Snapshot {
        self.snapshot.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    pub(super) fn set_snapshot(&self, rounds: &Rounds) {
        *self.snapshot.lock().unwrap_or_else(|p| p.into_inner()) = Snapshot::of(rounds);
    }

    /// Seconds since the Unix epoch of the latest call on the session (after a
    /// restart: of its latest store, if later than its creation).
    pub fn last_active_unix(&self) -> u64 {
        self.last_active_unix.load(Ordering::Relaxed)
    }

    /// Marks a call on the session: idle time (unload, ttl) counts from here.
    pub fn touch(&self) {
        self.last_active_unix.fetch_max(now_unix(), Ordering::Relaxed);
    }

    /// When the session expires if no call comes first (`None`: no ttl).
    pub fn expires_unix(&self) -> Option<u64> {
        self.meta.ttl_seconds.map(|ttl| self.last_active_unix().saturating_add(ttl))
    }

    /// Idle for at least `seconds`, as of `now`.
    pub(super) fn idle_for(&self, seconds: u64, now: u64) -> bool {
        now.saturating_sub(self.last_active_unix()) >= seconds
    }
}

/// A loaded session: its resident part and its critic state.
pub struct Session {
    pub resident: Arc<Resident>,
    /// The committed state: what inference reads. A round trains a copy and
    /// swaps it in only once stored, so inference never waits out a round.
    /// Private to the registry: only its commit path replaces it.
    pub(super) state: RwLock<Rounds>,
    /// Held by the one training call of this session in progress.
    pub(super) training: Mutex<()>,
    /// Set by delete before it waits for the training call in progress: that
    /// call's round stops at its next step.
    pub(super) deleting: AtomicBool,
    /// Set once delete removed the file: later calls find no session.
    pub(super) deleted: AtomicBool,
    /// Set when a log append failed: its log may end in a partial record, so
    /// the next append first stores the state (which holds every sample taken)
    /// and starts a fresh log.
    pub(super) log_suspect: AtomicBool,
    /// The state's `received` count as of its latest store: samples past it are
    /// only in the sample log (or, without one, only in memory).
    pub(super) stored_received: AtomicU64,
}

impl Session {
    /// A session whose state is what its file holds.
    pub(super) fn new(resident: Arc<Resident>, rounds: Rounds) -> Self {
        Session {
            resident,
            stored_received: AtomicU64::new(rounds.received()),
            state: RwLock::new(rounds),
            training: Mutex::new(()),
            deleting: AtomicBool::new(false),
            deleted: AtomicBool::new(false),
            log_suspect: AtomicBool::new(false),
        }
    }

    pub fn meta(&self) -> &SessionMeta {
        &self.resident.meta
    }

    pub fn config(&self) -> &CriticConfig {
        &self.resident.config
    }

    /// The committed state, for reading (never waits for a round in progress).
    pub fn committed(&self) -> std::sync::RwLockReadGuard<'_, Rounds> {
        read(&self.state)
    }

    /// Up to `limit` per-round records after round `after_round`, and whether more follow.
    /// Reads the committed state: never waits for a round in progress.
    pub fn history_page(&self, after_round: u64, limit: usize) -> (Vec<RoundRecord>, bool) {
        let state = read(&self.state);
        let (page, more) = state.history().page(after_round, limit);
        (page.to_vec(), more)
    }
}
