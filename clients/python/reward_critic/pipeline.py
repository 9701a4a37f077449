"""Training rounds that run while the loop goes on.

A training call waits for its round (the critic trains, is stored, then answers). A
*pipelined* integration instead corrects each batch with the critic the server has
committed (an inference call, answered at once) and hands the samples to a
:class:`BackgroundRounds`, which sends them as training calls from one background
thread. The loop then waits for a round only when the next one is due before the last
has finished. The price is staleness: rewards are corrected by the critic of the rounds
before, never by one trained on themselves.

Nothing is lost: samples are sent in order, the remainder is sent by :meth:`flush`
(on ``close``), and a failed training call is raised in the loop's thread at the next
:meth:`submit`, :meth:`wait` or :meth:`flush`.

With ``merge=True`` the loop never waits for a round: a batch that comes while a round
still trains is queued, and the next batch that finds the server idle is sent together
with it, as one training call (up to ``MERGE_LIMIT`` samples). Rounds then come as fast
as the server trains them, each on more samples, instead of one per batch. Use it where
a round outlasts the loop's work between two batches (fast simulators, many envs).
"""

from __future__ import annotations

import concurrent.futures
from typing import Any

import numpy as np
import numpy.typing as npt

from .client import Correction, Session

#: Samples one merged training call holds at most (the server's default
#: ``--max-batch-samples`` is 100,000): more stays queued for the next call.
MERGE_LIMIT = 65_536


class BackgroundRounds:
    """Sends training samples of ``session`` from a background thread, ``chunk`` at a time.

    :param chunk: samples per training call (the session's ``round_size``, when it has
        one, makes each call one round); None sends each :meth:`submit` as it comes
        (a session without ``round_size``: each call is one round).
    :param merge: never wait for a round: what comes while one trains goes with the next
        call (see above).
    """

    def __init__(self, session: Session, chunk: int | None = None, *, merge: bool = False) -> None:
        self.session = session
        self.chunk = chunk
        self.merge = merge
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="reward-critic-rounds")
        self._pending: concurrent.futures.Future[Correction] | None = None
        self._parts: list[dict[str, npt.NDArray[Any]]] = []
        self._buffered = 0
        #: Samples sent for training, and the answer to the latest finished training call.
        self.sent = 0
        self.last: Correction | None = None

    def submit(self, **arrays: npt.NDArray[Any] | None) -> None:
        """Queues one batch: ``obs``, ``actions``, ``rewards`` and optionally ``next_obs``,
        ``terminated``, ``truncated``, ``trusted`` (arrays with one row per sample)."""
        self._raise_if_failed()
        part = {k: np.asarray(v) for k, v in arrays.items() if v is not None}
        if "trusted" not in part and self._parts and "trusted" in self._parts[0]:
            part["trusted"] = np.zeros(len(part["rewards"]), dtype=bool)
        elif "trusted" in part and self._parts and "trusted" not in self._parts[0]:
            for queued in self._parts:  # the first trusted rows: the queued ones were not
                queued["trusted"] = np.zeros(len(queued["rewards"]), dtype=bool)
        if len(part["rewards"]) == 0:
            return
        self._parts.append(part)
        self._buffered += len(part["rewards"])
        if self.merge:
            if not self.busy():
                self._send_merged()
            return
        if self.chunk is None:
            self._send(self._take(self._buffered))
        while self.chunk is not None and self._buffered >= self.chunk:
            self._send(self._take(self.chunk))  # one round per chunk, as the steps would have sent them

    def _send_merged(self) -> None:
        """Sends what is queued as one call: whole chunks (all of it without a chunk), at
        most MERGE_LIMIT samples (or one chunk); nothing while short of a chunk."""
        rows = self._buffered if self.chunk is None else self._buffered - self._buffered % self.chunk
        limit = MERGE_LIMIT if self.chunk is None else max(self.chunk, MERGE_LIMIT - MERGE_LIMIT % self.chunk)
        if rows > 0:
            self._send(self._take(min(rows, limit)))

    def busy(self) -> bool:
        """A training call is still running."""
        return self._pending is not None and not self._pending.done()

    def wait(self) -> Correction | None:
        """Waits for the running training call; its answer (None if none ran)."""
        if self._pending is None:
            return self.last
        self.last = self._pending.result()
        self._pending = None
        return self.last

    def flush(self) -> Correction | None:
        """Sends what is queued (even short of a chunk) and waits for it."""
        while self._buffered > MERGE_LIMIT:
            self._send(self._take(MERGE_LIMIT))
        if self._parts:
            self._send(self._take(self._buffered))
        return self.wait()

    def close(self) -> None:
        """Flushes, then stops the thread."""
        try:
            self.flush()
        finally:
            self._pool.shutdown(wait=True)

    def _take(self, rows: int) -> dict[str, npt.NDArray[Any]]:
        """The first ``rows`` queued samples, removed from the queue."""
        keys = self._parts[0].keys()
        queued = {k: np.concatenate([p[k] for p in self._parts]) for k in keys}
        rest = {k: v[rows:] for k, v in queued.items()}
        self._parts = [rest] if len(rest["rewards"]) else []
        self._buffered = len(rest["rewards"])
        return {k: v[:rows] for k, v in queued.items()}

    def _send(self, batch: dict[str, npt.NDArray[Any]]) -> None:
        self.wait()  # one training call at a time, in order
        self.sent += len(batch["rewards"])
        self._pending = self._pool.submit(
            self.session.correction,
            batch["obs"],
            batch["actions"],
            batch["rewards"],
            batch.get("next_obs"),
            True,
            terminated=batch.get("terminated"),
            truncated=batch.get("truncated"),
            trusted=batch.get("trusted"),
        )

    def _raise_if_failed(self) -> None:
        if self._pending is not None and self._pending.done():
            self.wait()  # raises the call's error here, in the loop's thread
