//! Where a correction runs and how a round commits: inference inline or on a
//! blocking thread, the round permits (the tenant's, then the server's), the
//! copy a round trains, its store, and the swap.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use super::{read, write, Limit, Registry, ServiceError, Session};
use crate::metric;
use reward_critic::critic::{Checked, CheckedSamples, CriticConfig, InvalidArgument, Outcome, Rounds, Samples};
use reward_critic::nn;

/// What a training call's blocking part did: its answer, or that it must run a
/// round and holds no permit (the async caller then waits for one on the runtime).
enum Work {
    Done(Outcome),
    NeedsPermit,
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

impl Registry {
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
        session.resident.touch();
        if !train && rows * session.config().feature_dim() <= INLINE_VALUES && !session.config().decodes_slowly() {
            let samples = decode(session.config())?.check(session.config())?;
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
        // holds a blocking thread only while it trains. Streamed calls of one session
        // may race between this look and the training lock: a call that finds it must
        // train after all comes back for its permit (never waiting on a blocking thread).
        let mut permit = if train && read(&session.state).trains_on(rows) {
            Some(self.round_permit(&session.meta().owner).await)
        } else {
            None
        };
        // Decoded and checked once, on the first pass; a second pass reuses them.
        let samples = Arc::new(std::sync::Mutex::new(None::<CheckedSamples>));
        let mut decode = Some(decode);
        loop {
            let decode = decode.take();
            let (this, stop, samples) = (session.clone(), stop.clone(), samples.clone());
            let holds_permit = permit.is_some();
            let work = self
                .off_runtime(move |r| {
                    let mut slot = samples.lock().unwrap_or_else(|p| p.into_inner());
                    if slot.is_none() {
                        *slot = Some(decode.expect("decoded on the first pass")(this.config())?.check(this.config())?);
                    }
                    r.train_or_correct(&this, &slot.as_ref().expect("set above").batch(), train, &stop, permit)
                })
                .await?;
            match work {
                Work::Done(outcome) => return Ok(outcome),
                Work::NeedsPermit => {
                    debug_assert!(!holds_permit, "a call holding a permit never asks for one");
                    permit = Some(self.round_permit(&session.meta().owner).await);
                }
            }
        }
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
    ///
    /// For callers in process, outside any runtime: a round's permit is waited for
    /// on this thread (a private runtime's `block_on`, no polling), and `stop` is
    /// seen once the permit is held.
    pub fn correct_blocking(
        &self,
        session: &Session,
        batch: &Checked,
        train: bool,
        stop: &AtomicBool,
    ) -> Result<Outcome, ServiceError> {
        match self.train_or_correct(session, batch, train, stop, None)? {
            Work::Done(outcome) => Ok(outcome),
            Work::NeedsPermit => {
                let waiter = tokio::runtime::Builder::new_current_thread()
                    .build()
                    .map_err(|e| ServiceError::Internal(format!("cannot wait for a round permit: {e}")))?;
                let permit = waiter.block_on(self.round_permit(&session.meta().owner));
                match self.train_or_correct(session, batch, train, stop, Some(permit))? {
                    Work::Done(outcome) => Ok(outcome),
                    Work::NeedsPermit => unreachable!("a call holding a permit never asks for one"),
                }
            }
        }
    }

    /// [`Registry::correct_blocking`] with the round permit the caller may hold
    /// already; a call that must run a round without one asks for it
    /// ([`Work::NeedsPermit`]) instead of waiting on this thread.
    fn train_or_correct(
        &self,
        session: &Session,
        batch: &Checked,
        train: bool,
        stop: &AtomicBool,
        permit: Option<RoundPermit>,
    ) -> Result<Work, ServiceError> {
        if !train {
            // On this thread alone: a rayon call would queue behind the rounds that keep
            // the training pool busy, and a large inference call would wait them out.
            return Ok(Work::Done(nn::on_calling_thread(|| read(&session.state).submit_readonly(batch))));
        }
        let closing = || ServiceError::Unavailable("the server is shutting down; train again after it restarts".into());
        if self.closing.load(Ordering::SeqCst) {
            return Err(closing());
        }
        let _training = session.training.lock().unwrap_or_else(|p| p.into_inner());
        // Training calls run one at a time: delete and shutdown wait for this lock.
        if session.deleted.load(Ordering::SeqCst) {
            return Err(ServiceError::NotFound(session.meta().id.clone()));
        }
        let halt =
            || stop.load(Ordering::SeqCst) || session.deleting.load(Ordering::SeqCst) || self.closing.load(Ordering::SeqCst);
        let cancelled = || {
            if self.closing.load(Ordering::SeqCst) {
                closing()
            } else if session.deleting.load(Ordering::SeqCst) {
                ServiceError::NotFound(format!(
                    "{} was deleted while its round ran, so the call's samples were not taken",
                    session.meta().id
                ))
            } else {
                ServiceError::Cancelled("the call was cancelled, so its samples were not taken".into())
            }
        };
        if halt() {
            return Err(cancelled());
        }
        if !read(&session.state).trains_on(batch.len()) {
            return self.append(session, batch).map(Work::Done);
        }
        let Some(_permit) = permit else {
            return Ok(Work::NeedsPermit);
        };
        let mut next = read(&session.state).clone();
        let started = Instant::now();
        // On a training thread: the round computes at the training threads' priority
        // (--train-nice), so inference calls, on this runtime's threads, come first.
        let outcome = nn::on_training_thread(|| next.submit_until(batch, true, &halt)).ok_or_else(cancelled)?;
        metrics::counter!(metric::ROUNDS).increment(1);
        metrics::histogram!(metric::ROUND_SECONDS).record(started.elapsed().as_secs_f64());
        if halt() {
            return Err(cancelled()); // last chance before the round is committed
        }
        self.store_state(session, &next).map_err(|e| {
            ServiceError::Unavailable(format!("cannot store the trained session, so the round was not applied: {e}"))
        })?;
        self.clear_log(&session.meta().id);
        session.resident.set_snapshot(&next);
        let previous = std::mem::replace(&mut *write(&session.state), next);
        drop(previous); // outside the lock
        crate::heap::trim_at_most_every_second();
        Ok(Work::Done(outcome))
    }

    /// Streamed samples short of a round: corrected and logged (fsynced) under the
    /// read lock, so inference goes on meanwhile, then appended in place under the
    /// write lock, which is held for the copy alone. The caller holds the session's
    /// training lock, so nothing else changes the state between.
    fn append(&self, session: &Session, batch: &Checked) -> Result<Outcome, ServiceError> {
        let refused =
            |e: std::io::Error| ServiceError::Unavailable(format!("cannot log the samples, so they were not taken: {e}"));
        if session.log_suspect.load(Ordering::SeqCst) {
            self.store_state(session, &read(&session.state)).map_err(refused)?;
            self.store.clear_log(&session.meta().id).map_err(refused)?;
            session.log_suspect.store(false, Ordering::SeqCst);
        }
        let received = read(&session.state).received();
        self.store.append_log(&session.meta().id, received, batch.batch()).map_err(|e| {
            self.store_ok.store(false, Ordering::SeqCst);
            session.log_suspect.store(true, Ordering::SeqCst);
            metrics::counter!(metric::PERSIST_FAILURES).increment(1);
            refused(e)
        })?;
        // No round runs, so the critic that corrects is the one before the append.
        let outcome = nn::on_calling_thread(|| read(&session.state).submit_readonly(batch));
        let mut state = write(&session.state);
        state.append_pending(batch);
        session.resident.set_snapshot(&state);
        Ok(outcome)
    }

    /// The batch-size limit on a row count, checked before any array is decoded.
    ///
    /// # Errors
    /// RESOURCE_EXHAUSTED above `--max-batch-samples`.
    fn check_rows(&self, rows: usize) -> Result<(), ServiceError> {
        if rows > self.limits.max_batch_samples {
            return Err(ServiceError::Exhausted {
                limit: Limit::BatchSamples,
                message: format!(
                    "rewards: batch of {rows} samples above the server's max batch samples ({})",
                    self.limits.max_batch_samples
                ),
            });
        }
        Ok(())
    }
}
