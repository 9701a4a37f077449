"""Client of the reward-critic gRPC service: sessions and corrections, numpy in and out."""

from __future__ import annotations

import dataclasses
import inspect
import queue
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, Literal, Protocol, TypeVar, cast, get_args, overload

import grpc
import numpy as np
import numpy.typing as npt

from ._pb import reward_critic_pb2 as pb
from ._pb import reward_critic_pb2_grpc as pb_grpc
from .errors import RewardCriticError, Unavailable, from_rpc_error

T = TypeVar("T")

ArrayLike = npt.ArrayLike  # numpy arrays, or anything np.asarray takes


def _tensor(values: ArrayLike, rows: int | None = None) -> pb.Tensor:
    """Packs an array as little-endian float32: ``[B]`` for rewards (``rows`` None),
    else ``[B, width]`` with each row flattened. A leading size other than ``rows`` is
    sent as it is, so that the server's error names the field."""
    a = np.ascontiguousarray(values, dtype="<f4")
    if rows is None:
        shape = [a.size]
    elif a.ndim >= 1 and a.shape[0] == rows:
        shape = [rows, a.size // rows if rows else 0]
    else:
        shape = list(a.shape)
    return pb.Tensor(shape=shape, data=a.tobytes())


def _array(t: pb.Tensor) -> npt.NDArray[np.float32]:
    # A writable float32 copy: np.frombuffer over the message's bytes would be read-only.
    return np.frombuffer(t.data, dtype="<f4").astype(np.float32, copy=True)


#: The correction methods (``create_session(method=...)``).
Method = Literal["none", "re", "sr_w", "sr", "drc", "gdrc"]
#: What the critic reads (``features=``).
Feature = Literal["obs", "action", "next_obs"]
Loss = Literal["plain", "ordinal"]
Selector = Literal["paper", "knee"]
Bins = Literal["lattice", "candidates"]
RangeEstimate = Literal["percentile", "edge"]
BinValue = Literal["center", "upper_edge"]
Decoder = Literal["mode", "posterior", "gated", "likelihood", "mixture"]
#: ``""``: a setting the session's method does not use, as the server echoes it.
Unused = Literal[""]

_Closed = TypeVar("_Closed", bound=str)


def _member(field: str, value: str, allowed: tuple[_Closed, ...]) -> _Closed:
    """``value`` as the member of a closed set it equals. A value outside the set comes
    from a server newer than this client: say so rather than hand on an unknown name."""
    for member in allowed:
        if member == value:
            return member
    raise ValueError(f"the server's {field} {value!r} is not one this client knows ({', '.join(map(repr, allowed))}): upgrade reward-critic")


# typing.get_args gives each Literal's members, so the sets are written once.
_METHODS: tuple[Method, ...] = get_args(Method)
_FEATURES: tuple[Feature, ...] = get_args(Feature)
_LOSSES: tuple[Loss | Unused, ...] = (*get_args(Loss), "")
_SELECTORS: tuple[Selector | Unused, ...] = (*get_args(Selector), "")
_BINS: tuple[Bins | Unused, ...] = (*get_args(Bins), "")
_RANGE_ESTIMATES: tuple[RangeEstimate | Unused, ...] = (*get_args(RangeEstimate), "")
_BIN_VALUES: tuple[BinValue | Unused, ...] = (*get_args(BinValue), "")
_DECODERS: tuple[Decoder | Unused, ...] = (*get_args(Decoder), "")


@dataclasses.dataclass(frozen=True)
class SessionConfig:
    """A session's settings in effect, as the server echoes them (``Session.config``).

    Settings the server resolves (``hidden``, ``train_steps``, ``vote_decay``, ...) hold
    the values in use; ``None`` means unset (no ``n_bins`` for gdrc, no streaming rounds).
    """

    method: Method
    obs_dim: int
    act_dim: int
    features: tuple[Feature, ...]
    n_bins: int | None
    reward_range: tuple[float, float] | None
    candidates: tuple[int, ...]
    #: ``n_bins x n_bins`` rows (true bin), or ``None``.
    confusion_matrix: tuple[tuple[float, ...], ...] | None
    hidden: tuple[int, ...]
    lr: float | None
    train_steps: int | None
    loss: Loss | Unused
    selector: Selector | Unused
    vote_decay: float | None
    range_percentiles: tuple[float, float] | None
    range_window: int | None
    sr_key_step: float | None
    sr_bin_value: BinValue | Unused
    round_size: int | None
    replay: int | None
    seed: int
    range_estimate: RangeEstimate | Unused
    bins: Bins | Unused
    margin: float
    #: The decoder in effect (drc with a ``confusion_matrix``: ``"mixture"`` or
    #: ``"likelihood"``); ``""`` where the method has none.
    decoder: Decoder | Unused
    #: gdrc on the lattice: rounds without a lattice that keep the last one; ``None`` elsewhere.
    lattice_hold: int | None = None

    def __getitem__(self, key: str) -> Any:
        return getattr(self, key)

    @classmethod
    def from_pb(cls, c: pb.SessionConfig) -> SessionConfig:
        n = int(np.sqrt(len(c.confusion_matrix)))
        matrix = tuple(tuple(c.confusion_matrix[i * n : (i + 1) * n]) for i in range(n)) if n else None
        has_percentiles = c.HasField("range_percentile_low") and c.HasField("range_percentile_high")
        return cls(
            method=_member("method", c.method, _METHODS),
            obs_dim=c.obs_dim,
            act_dim=c.act_dim,
            features=tuple(_member("feature", f, _FEATURES) for f in c.features),
            n_bins=c.n_bins if c.HasField("n_bins") else None,
            reward_range=(c.reward_range.lo, c.reward_range.hi) if c.HasField("reward_range") else None,
            candidates=tuple(c.candidates),
            confusion_matrix=matrix,
            hidden=tuple(c.hidden),
            lr=c.lr if c.HasField("lr") else None,
            train_steps=c.train_steps if c.HasField("train_steps") else None,
            loss=_member("loss", c.loss, _LOSSES),
            selector=_member("selector", c.selector, _SELECTORS),
            vote_decay=c.vote_decay if c.HasField("vote_decay") else None,
            range_percentiles=(c.range_percentile_low, c.range_percentile_high) if has_percentiles else None,
            range_window=c.range_window if c.HasField("range_window") else None,
            sr_key_step=c.sr_key_step if c.HasField("sr_key_step") else None,
            sr_bin_value=_member("sr_bin_value", c.sr_bin_value, _BIN_VALUES),
            round_size=c.round_size if c.HasField("round_size") else None,
            replay=c.replay if c.HasField("replay") else None,
            seed=c.seed,
            range_estimate=_member("range_estimate", c.range_estimate, _RANGE_ESTIMATES),
            bins=_member("bins", c.bins, _BINS),
            margin=c.margin,
            decoder=_member("decoder", c.decoder, _DECODERS),
            lattice_hold=c.lattice_hold if c.HasField("lattice_hold") else None,
        )

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain Python values (JSON-ready)."""
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class SelfCheck:
    """How a DRC/GDRC critic predicted a round's observed rewards before it trained on them.

    An ``agreement`` at or below ``base_rate`` (``guessing``) means the critic predicts the
    observations no better than always naming the most frequent bin: treat its corrections
    with doubt (where one bin holds most rewards such a critic can still help: Humanoid in
    the replay suite). ``decoder="posterior"`` keeps those rewards as observed.
    """

    #: Share of the checked samples whose observed bin is the critic's mode.
    agreement: float
    #: Share of the most frequent observed bin among them.
    base_rate: float
    samples: int
    #: False: a new critic's first round, checked on what it had just trained on (with
    #: ``decoder="gated"``, the fifth of its fresh samples it left out of training: true).
    held_out: bool
    #: The noise strength ``decoder="posterior"`` assumes: the smaller of
    #: ``1 - confident_agreement`` (exact for a right critic, too high for a weak one) and
    #: ``floor_noise``.
    noise: float
    #: The temperature that calibrates the critic's logits on the checked samples (1 in-sample).
    temperature: float = 1.0
    #: The agreement on the fifth of the samples the critic is surest of.
    confident_agreement: float = 0.0
    #: ``(bins - 1)`` x the mean median probability the calibrated critic gives the bins
    #: other than its mode: the noise floor it predicts.
    floor_noise: float = 0.0
    #: The agreement at which the critic's mode is right as often as the observations: the
    #: larger of ``(1 - w)**2 + w**2 / (bins - 1)``, ``w = 1 - confident_agreement``, and
    #: ``pair_agreement``. ``decoder="gated"`` corrects only above it
    #: (``SessionStats.gated``).
    break_even: float = 0.0
    #: Share of the checked samples whose observed bin is their nearest neighbour's: how
    #: often two observations of nearly one state agree (``decoder="gated"`` only; 0 otherwise).
    pair_agreement: float = 0.0

    @property
    def guessing(self) -> bool:
        """The critic's mode agrees with the observations no more than the base rate does."""
        return self.agreement <= self.base_rate

    @classmethod
    def from_pb(cls, c: pb.SelfCheck) -> SelfCheck:
        return cls(agreement=c.agreement, base_rate=c.base_rate, samples=c.samples, held_out=c.held_out, noise=c.noise,
                   temperature=c.temperature, confident_agreement=c.confident_agreement, floor_noise=c.floor_noise,
                   break_even=c.break_even, pair_agreement=c.pair_agreement)


@dataclasses.dataclass(frozen=True)
class SessionStats:
    """Live statistics of a session (also readable as ``stats["rounds"]``)."""

    samples_seen: int
    rounds: int
    reward_range: tuple[float, float] | None
    candidates: tuple[int, ...]
    chosen_bins: int | None
    round_choice: int | None
    votes: tuple[float, ...]
    cross_entropy: tuple[float, ...]
    train_loss: float | None
    memory_bytes: int
    pending_samples: int
    #: gdrc with ``bins="lattice"``: ``"lattice"`` (rewards move by whole steps of
    #: ``lattice_spacing`` and are corrected), ``"no_lattice"`` (they pass through), or
    #: ``None`` before the first round and for other methods.
    regime: str | None = None
    lattice_spacing: float | None = None
    lattice_confidence: float | None = None
    #: drc, gdrc: the latest round's self-check (``None`` before a round).
    self_check: SelfCheck | None = None
    #: The most memory the session can hold, from its config: what the server's
    #: ``--max-total-memory`` and ``--max-memory-per-tenant`` charge it at create.
    memory_bound_bytes: int = 0
    #: Trusted anchors the session keeps (``trusted=`` rows of training calls).
    anchors: int = 0
    #: drc, gdrc with anchors: anchors per true bin of the critic's bins, and the confusion
    #: matrix they give (``[n, n]``, rows: true bin); ``None`` without anchors.
    anchors_per_bin: tuple[int, ...] = ()
    anchor_matrix: npt.NDArray[np.float64] | None = None
    #: drc, gdrc with ``decoder="gated"``: corrections pass the rewards through, because the
    #: critic has not yet been checked on samples it had not trained on, or that check's
    #: ``agreement`` is at or below ``break_even``.
    gated: bool = False

    def __getitem__(self, key: str) -> Any:
        return getattr(self, key)

    @classmethod
    def from_pb(cls, s: pb.SessionStats) -> SessionStats:
        return cls(
            samples_seen=s.samples_seen,
            rounds=s.rounds,
            reward_range=(s.reward_range.lo, s.reward_range.hi) if s.HasField("reward_range") else None,
            candidates=tuple(s.candidates),
            chosen_bins=s.chosen_bins if s.HasField("chosen_bins") else None,
            round_choice=s.round_choice if s.HasField("round_choice") else None,
            votes=tuple(s.votes),
            cross_entropy=tuple(s.cross_entropy),
            train_loss=s.train_loss if s.HasField("train_loss") else None,
            memory_bytes=s.memory_bytes,
            pending_samples=s.pending_samples,
            regime=s.regime or None,
            lattice_spacing=s.lattice_spacing if s.HasField("lattice_spacing") else None,
            lattice_confidence=s.lattice_confidence if s.HasField("lattice_confidence") else None,
            self_check=SelfCheck.from_pb(s.self_check) if s.HasField("self_check") else None,
            memory_bound_bytes=s.memory_bound_bytes,
            anchors=s.anchors,
            anchors_per_bin=tuple(s.anchors_per_bin),
            anchor_matrix=(
                np.array(s.anchor_matrix, dtype=np.float64).reshape(len(s.anchors_per_bin), -1) if s.anchors_per_bin else None
            ),
            gated=s.gated,
        )


@dataclasses.dataclass(frozen=True)
class RoundRecord:
    """What one training round saw, chose and did (:meth:`Session.history`)."""

    round: int
    #: Samples the round trained on, and seen by the session after it.
    samples: int
    samples_seen: int
    #: Wall time of the round, and when it ended (seconds since the Unix epoch).
    seconds: float
    unix_time: float
    reward_range: tuple[float, float] | None
    candidates: tuple[int, ...]
    cross_entropy: tuple[float, ...]
    votes: tuple[float, ...]
    chosen_bins: int | None
    round_choice: int | None
    #: Share of the round's rewards the correction changed, and the mean absolute change.
    changed: float
    mean_abs_change: float
    train_loss: float | None
    regime: str | None
    lattice_spacing: float | None
    lattice_confidence: float | None
    #: drc, gdrc: the self-check after the round.
    self_check: SelfCheck | None = None
    #: Trusted anchors the session kept after the round.
    anchors: int = 0
    #: The round's corrections passed the rewards through (``SessionStats.gated``).
    gated: bool = False

    @classmethod
    def from_pb(cls, r: pb.RoundRecord) -> RoundRecord:
        return cls(
            round=r.round,
            samples=r.samples,
            samples_seen=r.samples_seen,
            seconds=r.seconds,
            unix_time=r.unix_time,
            reward_range=(r.reward_range.lo, r.reward_range.hi) if r.HasField("reward_range") else None,
            candidates=tuple(r.candidates),
            cross_entropy=tuple(r.cross_entropy),
            votes=tuple(r.votes),
            chosen_bins=r.chosen_bins if r.HasField("chosen_bins") else None,
            round_choice=r.round_choice if r.HasField("round_choice") else None,
            changed=r.changed,
            mean_abs_change=r.mean_abs_change,
            train_loss=r.train_loss if r.HasField("train_loss") else None,
            regime=r.regime or None,
            lattice_spacing=r.lattice_spacing if r.HasField("lattice_spacing") else None,
            lattice_confidence=r.lattice_confidence if r.HasField("lattice_confidence") else None,
            self_check=SelfCheck.from_pb(r.self_check) if r.HasField("self_check") else None,
            anchors=r.anchors,
            gated=r.gated,
        )


class History(Sequence[RoundRecord]):
    """A session's per-round records, oldest first: a list of :class:`RoundRecord`, and
    columns as numpy arrays (``h.column("changed")``; ``None`` becomes NaN)."""

    def __init__(self, records: Iterable[RoundRecord]) -> None:
        self.records: list[RoundRecord] = list(records)

    def __len__(self) -> int:
        return len(self.records)

    @overload
    def __getitem__(self, i: int) -> RoundRecord: ...
    @overload
    def __getitem__(self, i: slice) -> list[RoundRecord]: ...
    def __getitem__(self, i: int | slice) -> RoundRecord | list[RoundRecord]:
        return self.records[i]

    def __repr__(self) -> str:
        span = f"rounds {self.records[0].round}-{self.records[-1].round}" if self.records else "empty"
        return f"History({len(self)} records, {span})"

    def column(self, name: str) -> npt.NDArray[np.float64]:
        """One scalar field over the records (``round``, ``seconds``, ``changed``, ``chosen_bins``, ...)."""
        values = [getattr(r, name) for r in self.records]
        return np.array([np.nan if v is None else v for v in values], dtype=np.float64)

    @property
    def rounds(self) -> npt.NDArray[np.float64]:
        return self.column("round")

    def reward_range(self) -> npt.NDArray[np.float64]:
        """``[n, 2]`` (lo, hi) per record; NaN before a range was known."""
        return np.array([r.reward_range if r.reward_range else (np.nan, np.nan) for r in self.records], dtype=np.float64).reshape(-1, 2)

    def cross_entropy(self) -> tuple[tuple[int, ...], npt.NDArray[np.float64]]:
        """The latest record's candidates, and ``[n, len(candidates)]`` cross-entropy per record (NaN where a
        record had no such candidate)."""
        candidates = self.records[-1].candidates if self.records else ()
        out = np.full((len(self.records), len(candidates)), np.nan)
        for i, r in enumerate(self.records):
            for j, c in enumerate(candidates):
                if c in r.candidates and r.candidates.index(c) < len(r.cross_entropy):
                    out[i, j] = r.cross_entropy[r.candidates.index(c)]
        return candidates, out


@dataclasses.dataclass(frozen=True)
class Correction:
    """The full answer to one correct call."""

    rewards: npt.NDArray[np.float32]
    corrected: bool
    trained: bool
    rounds: int
    chosen_bins: int | None
    #: Rewards kept as observed although the critic's mode differed (by the session's
    #: ``margin``, or by ``decoder="posterior"``).
    held: int = 0
    #: Rewards moved although the critic found the new bin less than twice as likely as the observed one.
    unsure: int = 0
    #: Trusted rows (``trusted=``), returned as given.
    trusted: int = 0


def _request(
    session_id: str,
    obs: ArrayLike,
    actions: ArrayLike,
    rewards: ArrayLike,
    next_obs: ArrayLike | None,
    train: bool,
    terminated: ArrayLike | None,
    truncated: ArrayLike | None,
    trusted: ArrayLike | None = None,
) -> pb.CorrectRequest:
    r = np.asarray(rewards, dtype="<f4").reshape(-1)
    rows = r.shape[0]
    req = pb.CorrectRequest(
        session_id=session_id,
        obs=_tensor(obs, rows),
        actions=_tensor(actions, rows),
        rewards=_tensor(r),
        train=bool(train),
    )
    if next_obs is not None:
        req.next_obs.CopyFrom(_tensor(next_obs, rows))
    if terminated is not None:
        req.terminated.extend(np.asarray(terminated, dtype=bool).reshape(-1).tolist())
    if truncated is not None:
        req.truncated.extend(np.asarray(truncated, dtype=bool).reshape(-1).tolist())
    if trusted is not None:
        req.trusted.extend(np.asarray(trusted, dtype=bool).reshape(-1).tolist())
    return req


def _correction(resp: pb.CorrectResponse) -> Correction:
    return Correction(
        rewards=_array(resp.rewards),
        corrected=resp.corrected,
        trained=resp.trained,
        rounds=resp.rounds,
        chosen_bins=resp.chosen_bins if resp.HasField("chosen_bins") else None,
        held=resp.held,
        unsure=resp.unsure,
        trusted=resp.trusted,
    )


class Session:
    """One critic on the server. Get it from :meth:`Client.create_session` or :meth:`Client.get_session`."""

    def __init__(self, client: Client, msg: pb.Session) -> None:
        self._client = client
        self.id: str = msg.id
        #: The settings in effect.
        self.config: SessionConfig = SessionConfig.from_pb(msg.config)
        self.created_unix: int = msg.created_unix
        #: Seconds without a call after which the server deletes the session (``None``: no ttl).
        self.ttl: int | None = msg.ttl_seconds or None
        #: The latest call on the session as of ``msg`` (seconds since the Unix epoch).
        self.last_active_unix: int = msg.last_active_unix
        #: Whether the server held it in memory as of ``msg`` (an idle session is read back
        #: from its file by its next call, unchanged).
        self.loaded: bool = msg.loaded
        #: The answer to the latest :meth:`correct` call (``corrected``, ``trained``, ...).
        self.last: Correction | None = None
        #: The statistics the server sent with ``msg`` (:meth:`stats` fetches fresh ones).
        self.last_stats: SessionStats = SessionStats.from_pb(msg.stats)

    def __repr__(self) -> str:
        return f"Session(id={self.id!r}, method={self.config.method!r})"

    @property
    def method(self) -> str:
        return self.config.method

    @property
    def round_size(self) -> int | None:
        return self.config.round_size

    def correct(
        self,
        obs: ArrayLike,
        actions: ArrayLike,
        rewards: ArrayLike,
        next_obs: ArrayLike | None = None,
        train: bool = True,
        *,
        terminated: ArrayLike | None = None,
        truncated: ArrayLike | None = None,
        trusted: ArrayLike | None = None,
    ) -> npt.NDArray[np.float32]:
        """Corrected rewards, float32 ``[B]``.

        :param obs: ``[B, obs_dim]`` observations (each row flattened).
        :param actions: ``[B, act_dim]`` actions; discrete actions one-hot.
        :param rewards: ``[B]`` observed rewards.
        :param next_obs: ``[B, obs_dim]``, needed when the session's features include next_obs.
        :param train: train on these samples (one round, or toward the next streaming round);
            False for inference only (nothing is stored; retried when the server is unavailable).
        :param trusted: ``[B]`` bools, rows whose reward is known to be right (a verifier, a
            human check, a calibrated sensor), given in ``rewards`` as the true value. They come
            back as given, never train the critic as noisy labels, and (``train=True``) are kept
            as anchors, from which drc and gdrc estimate the confusion rows of the bins they
            visit and decode by likelihood: this corrects rows whose mode is wrong.
        :raises InvalidArgument: shapes, NaN/Inf, empty batch (the message names the field).
        """
        self.last = self.correction(
            obs, actions, rewards, next_obs, train, terminated=terminated, truncated=truncated, trusted=trusted
        )
        return self.last.rewards

    def correction(
        self,
        obs: ArrayLike,
        actions: ArrayLike,
        rewards: ArrayLike,
        next_obs: ArrayLike | None = None,
        train: bool = True,
        *,
        terminated: ArrayLike | None = None,
        truncated: ArrayLike | None = None,
        trusted: ArrayLike | None = None,
    ) -> Correction:
        """As :meth:`correct`, returning the whole answer (rewards, rounds, held, unsure, ...)
        and leaving :attr:`last` alone, so calls from several threads do not race on it."""
        req = _request(self.id, obs, actions, rewards, next_obs, train, terminated, truncated, trusted)
        return _correction(self._client._call(self._client._stub.Correct, req, retry=not train))

    def stats(self) -> SessionStats:
        return self._client.get_session(self.id).last_stats

    def history(self, after_round: int = 0, page_size: int = 500) -> History:
        """The per-round records after round ``after_round``, oldest first (all pages).
        The server keeps at most 1000 per session, thinning older rounds past that."""
        records: list[RoundRecord] = []
        while True:
            req = pb.GetHistoryRequest(session_id=self.id, after_round=after_round, limit=page_size)
            page = self._client._call(self._client._stub.GetHistory, req, retry=True)
            records.extend(RoundRecord.from_pb(r) for r in page.records)
            if not page.more:
                return History(records)
            after_round = page.next_after_round

    def delete(self) -> None:
        self._client.delete_session(self.id)

    def correct_stream(self, batches: Iterable[dict[str, Any]], train: bool = True) -> Iterator[npt.NDArray[np.float32]]:
        """Corrects many batches over one stream (for remote jobs), pipelined; yields in order.

        Each batch is a dict with ``obs``, ``actions``, ``rewards`` and optionally
        ``next_obs``, ``terminated``, ``truncated``, ``train``, ``trusted``.
        """
        requests = (
            _request(
                self.id,
                b["obs"],
                b["actions"],
                b["rewards"],
                b.get("next_obs"),
                b.get("train", train),
                b.get("terminated"),
                b.get("truncated"),
                b.get("trusted"),
            )
            for b in batches
        )
        self._client._check_open()
        call = self._client._stub.CorrectStream(requests, metadata=self._client._metadata)
        try:
            for resp in call:
                self.last = _correction(resp)
                yield self.last.rewards
        except grpc.RpcError as e:
            raise from_rpc_error(e) from None
        finally:
            call.cancel()  # a caller that stops iterating ends the stream: its calls in flight stop

    def stream(self) -> CorrectStream:
        """A lock-step stream: ``with session.stream() as s: r = s.correct(obs, actions, rewards)``."""
        return CorrectStream(self)


class CorrectStream:
    """One open CorrectStream; each :meth:`correct` sends a batch and waits for its answer."""

    _CLOSE = object()

    def __init__(self, session: Session) -> None:
        self._session = session
        self._queue: queue.Queue[Any] = queue.Queue()
        self._lock = threading.Lock()

        def requests() -> Iterator[pb.CorrectRequest]:
            while (item := self._queue.get()) is not self._CLOSE:
                yield item

        client = session._client
        client._check_open()
        self._responses = client._stub.CorrectStream(requests(), metadata=client._metadata)

    def correct(
        self,
        obs: ArrayLike,
        actions: ArrayLike,
        rewards: ArrayLike,
        next_obs: ArrayLike | None = None,
        train: bool = True,
        *,
        terminated: ArrayLike | None = None,
        truncated: ArrayLike | None = None,
        trusted: ArrayLike | None = None,
    ) -> npt.NDArray[np.float32]:
        with self._lock:
            self._queue.put(_request(self._session.id, obs, actions, rewards, next_obs, train, terminated, truncated, trusted))
            try:
                resp = next(self._responses)
            except grpc.RpcError as e:
                raise from_rpc_error(e) from None
            except StopIteration:
                raise Unavailable("stream ended by the server") from None
            self._session.last = _correction(resp)
            return self._session.last.rewards

    def close(self) -> None:
        self._queue.put(self._CLOSE)
        self._responses.cancel()

    def __enter__(self) -> CorrectStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Stub(Protocol):
    """The generated ``RewardCriticStub``'s attributes, typed (grpcio-tools writes no stub types)."""

    CreateSession: grpc.UnaryUnaryMultiCallable[pb.CreateSessionRequest, pb.Session]
    GetSession: grpc.UnaryUnaryMultiCallable[pb.GetSessionRequest, pb.Session]
    ListSessions: grpc.UnaryUnaryMultiCallable[pb.ListSessionsRequest, pb.ListSessionsResponse]
    DeleteSession: grpc.UnaryUnaryMultiCallable[pb.DeleteSessionRequest, pb.DeleteSessionResponse]
    Correct: grpc.UnaryUnaryMultiCallable[pb.CorrectRequest, pb.CorrectResponse]
    CorrectStream: grpc.StreamStreamMultiCallable[pb.CorrectRequest, pb.CorrectResponse]
    GetHistory: grpc.UnaryUnaryMultiCallable[pb.GetHistoryRequest, pb.GetHistoryResponse]


#: ``create_session``'s settings that could once be passed by position, in that order.
_LEGACY_POSITIONAL = (
    "method", "features", "n_bins", "reward_range", "candidates", "confusion_matrix", "hidden", "lr", "train_steps", "round_size", "replay", "seed",
)


class Client:
    """A connection to a reward-critic server.

    :param address: ``host:port``.
    :param token: bearer token, sent on every call (the server's ``--auth-token-file``).
    :param root_certificates: PEM bytes or a path: connect with TLS, trusting these roots
        (``tls=True`` alone uses the system roots).
    :param tls_domain: TLS server name when it differs from ``address``'s host.
    :param client_certificate: ``(certificate chain, private key)``, PEM bytes or paths: mutual
        TLS with a server started with ``--tls-client-ca``, where the certificate names the
        tenant when no ``token`` is given.
    :param timeout: deadline of each call in seconds (``None``: none). Training rounds take seconds.
    :param retries: attempts for calls that are safe to repeat (get, list, inference) when
        the server is UNAVAILABLE, with exponential backoff.
    """

    def __init__(
        self,
        address: str = "127.0.0.1:50051",
        token: str | None = None,
        *,
        tls: bool = False,
        root_certificates: bytes | str | Path | None = None,
        tls_domain: str | None = None,
        client_certificate: tuple[bytes | str | Path, bytes | str | Path] | None = None,
        timeout: float | None = 300.0,
        retries: int = 3,
    ) -> None:
        #: ``host:port`` this client talks to.
        self.address = address
        options: list[tuple[str, int | str]] = [("grpc.max_send_message_length", -1), ("grpc.max_receive_message_length", -1)]
        if tls_domain:
            options.append(("grpc.ssl_target_name_override", tls_domain))
        def pem(value: bytes | str | Path | None) -> bytes | None:
            return Path(value).read_bytes() if isinstance(value, (str, Path)) else value

        if tls or root_certificates is not None or client_certificate is not None:
            chain, key = client_certificate if client_certificate is not None else (None, None)
            credentials = grpc.ssl_channel_credentials(root_certificates=pem(root_certificates), private_key=pem(key), certificate_chain=pem(chain))
            self._channel = grpc.secure_channel(address, credentials, options=options)
        else:
            self._channel = grpc.insecure_channel(address, options=options)
        # The generated stub is untyped; _Stub gives its attributes their types.
        self._stub = cast(_Stub, pb_grpc.RewardCriticStub(self._channel))
        self._metadata: tuple[tuple[str, str], ...] = (("authorization", f"Bearer {token}"),) if token else ()
        self.timeout = timeout
        self.retries = max(1, retries)
        self._closed = False

    def _check_open(self) -> None:
        if self._closed:
            raise RewardCriticError(f"the client of {self.address} is closed (rc.serve() or a with block ended): make a new one")

    def _call(self, method: Callable[..., T], request: Any, retry: bool = False) -> T:
        self._check_open()
        attempts = self.retries if retry else 1
        for attempt in range(attempts):
            try:
                return method(request, timeout=self.timeout, metadata=self._metadata)
            except grpc.RpcError as e:
                err = from_rpc_error(e)
                if isinstance(err, Unavailable) and attempt + 1 < attempts:
                    time.sleep(0.1 * 2**attempt)
                    continue
                raise err from None
        raise AssertionError("unreachable")

    def create_session(
        self,
        obs_dim: int,
        act_dim: int,
        *legacy: Any,
        method: Method = "gdrc",
        features: Sequence[Feature] = ("obs", "action"),
        n_bins: int | None = None,
        reward_range: tuple[float, float] | None = None,
        candidates: Sequence[int] | None = None,
        confusion_matrix: ArrayLike | None = None,
        hidden: Sequence[int] | None = None,
        lr: float | None = None,
        train_steps: int | None = None,
        round_size: int | None = None,
        replay: int | None = None,
        seed: int = 0,
        loss: Loss | None = None,
        selector: Selector | None = None,
        vote_decay: float | None = None,
        range_percentiles: tuple[float, float] | None = None,
        range_estimate: RangeEstimate | None = None,
        range_window: int | None = None,
        sr_key_step: float | None = None,
        sr_bin_value: BinValue | None = None,
        bins: Bins | None = None,
        margin: float | None = None,
        decoder: Decoder | None = None,
        lattice_hold: int | None = None,
        ttl: float | None = None,
    ) -> Session:
        """Creates a session. Arguments left ``None`` take the method's defaults
        (``hidden`` 128x128 and ``lr`` 2e-3 for gdrc on the lattice, 256x256 and 1e-3 for drc
        and gdrc's candidates, 64x64 for re; ``train_steps`` 40 for drc/gdrc, 80 for re;
        see docs/algorithms.md for the rest).

        :param method: none | re | sr_w | sr | drc | gdrc.
        :param n_bins: drc, sr_w, sr: required.
        :param reward_range: ``(lo, hi)``; drc, sr_w, sr: required; gdrc: replaces the estimate.
            For discrete rewards centre each value in its own bin (CartPole's {-1, 1}: ``(-2, 2)``, 2 bins).
        :param confusion_matrix: sr_w: ``n_bins x n_bins``, rows summing to 1 (required).
            drc: optional; when given, each reward's true bin is the row of the matrix that best
            explains the critic's predicted distribution, not its mode (right even where rows
            peak off the diagonal, as the paper's GCM does at omega 0.9 with 17 bins).
        :param round_size: streaming rounds (per-step callers): train once this many samples arrived.
        :param replay: streaming: train on this many most recent samples.
        :param bins: gdrc: ``"lattice"`` (default: find the spacing the perturbation moves
            rewards along, correct on it, pass rewards through where there is none) or
            ``"candidates"`` (the paper's ensemble of candidate bin counts and votes).
        :param margin: drc, gdrc: move a reward only where the critic's log-probability for
            the bin it moves to beats the observed bin's by at least this much, in nats (0.405:
            a probability ratio of 1.5; 0: always the mode); kept rewards are counted in
            ``Correction.held``. A reward outside the critic's bins always moves.
        :param decoder: drc with a ``confusion_matrix``: ``"likelihood"`` (default) or
            ``"mixture"`` (better on synthetic continuous states, not in the Pendulum loop).
            drc without one, and gdrc: ``"mode"`` (default, the paper) or ``"posterior"``
            (weigh the observed reward too: a reward moves only where the critic, as sure as
            its held-out self-check says it is, outweighs the observation; kept rewards are
            counted in ``Correction.held``; not with a ``margin``) or ``"gated"`` (the mode,
            only while the critic's held-out check shows it more often right than the
            observations: ``stats().gated``; not with a ``margin``). See docs/algorithms.md.
        :param lattice_hold: gdrc on the lattice: rounds in a row that may find no lattice
            while the critic of the last one found keeps training and correcting on its grid
            (``stats.regime == "held"``); 0 (default): rewards pass through from the first.
        :param ttl: seconds: the server deletes the session once it had no call for this long
            (for jobs that may end without deleting it; whole seconds, at least 1). ``None``:
            the server's ``--session-ttl`` (off by default).
        Every setting after ``act_dim`` is keyword-only. Passing ``method`` to ``seed``
        positionally, in their old order, still works but warns (``DeprecationWarning``) and
        goes in the next release.

        :raises InvalidArgument: naming the bad setting.
        """
        if legacy:
            return self._create_session_positional(obs_dim, act_dim, legacy, {k: v for k, v in locals().items() if k in _CREATE_DEFAULTS})
        c = pb.SessionConfig(method=method, obs_dim=int(obs_dim), act_dim=int(act_dim), features=list(features), seed=int(seed))
        if lr is not None:
            c.lr = float(lr)
        if n_bins is not None:
            c.n_bins = int(n_bins)
        if reward_range is not None:
            c.reward_range.CopyFrom(pb.Range(lo=float(reward_range[0]), hi=float(reward_range[1])))
        if candidates is not None:
            c.candidates.extend(int(v) for v in candidates)
        if confusion_matrix is not None:
            c.confusion_matrix.extend(np.asarray(confusion_matrix, dtype=np.float64).reshape(-1).tolist())
        if hidden is not None:
            c.hidden.extend(int(h) for h in hidden)
        if train_steps is not None:
            c.train_steps = int(train_steps)
        if round_size is not None:
            c.round_size = int(round_size)
        if replay is not None:
            c.replay = int(replay)
        if loss is not None:
            c.loss = loss
        if selector is not None:
            c.selector = selector
        if vote_decay is not None:
            c.vote_decay = float(vote_decay)
        if range_percentiles is not None:
            c.range_percentile_low, c.range_percentile_high = (float(p) for p in range_percentiles)
        if range_estimate is not None:
            c.range_estimate = range_estimate
        if range_window is not None:
            c.range_window = int(range_window)
        if sr_key_step is not None:
            c.sr_key_step = float(sr_key_step)
        if sr_bin_value is not None:
            c.sr_bin_value = sr_bin_value
        if bins is not None:
            c.bins = bins
        if margin is not None:
            c.margin = float(margin)
        if decoder is not None:
            c.decoder = decoder
        if lattice_hold is not None:
            c.lattice_hold = int(lattice_hold)
        ttl_seconds = 0 if ttl is None else max(1, round(ttl))
        msg = self._call(self._stub.CreateSession, pb.CreateSessionRequest(config=c, ttl_seconds=ttl_seconds))
        return self._session(msg)

    def _create_session_positional(self, obs_dim: int, act_dim: int, legacy: tuple[Any, ...], given: dict[str, Any]) -> Session:
        """``create_session`` called with settings by position (deprecated)."""
        if len(legacy) > len(_LEGACY_POSITIONAL):
            raise TypeError(f"create_session takes at most {2 + len(_LEGACY_POSITIONAL)} positional arguments, got {2 + len(legacy)}")
        warnings.warn(
            "create_session: pass the settings after obs_dim and act_dim by keyword; positional settings are "
            "deprecated and go in the next release",
            DeprecationWarning,
            stacklevel=3,
        )
        defaults = _CREATE_DEFAULTS
        named = dict(zip(_LEGACY_POSITIONAL, legacy))
        twice = [k for k in named if _differs(given[k], defaults[k])]
        if twice:
            raise TypeError(f"create_session got {twice[0]!r} both by position and by keyword")
        return self.create_session(obs_dim, act_dim, **{**given, **named})

    def create_session_from(self, config: SessionConfig, *, ttl: float | None = None) -> Session:
        """Creates a session with the settings of ``config``, as another session reports
        them (``session.config``) or as :func:`dataclasses.replace` changed them: a fresh
        critic with the same settings.

        :raises InvalidArgument: naming the bad setting.
        """
        c = config
        return self.create_session(
            c.obs_dim, c.act_dim, method=c.method, features=c.features, n_bins=c.n_bins,
            reward_range=c.reward_range, candidates=c.candidates or None, confusion_matrix=c.confusion_matrix,
            hidden=c.hidden or None, lr=c.lr, train_steps=c.train_steps,
            round_size=c.round_size, replay=c.replay, seed=c.seed,
            loss=c.loss or None, selector=c.selector or None,
            vote_decay=c.vote_decay, range_percentiles=c.range_percentiles,
            range_estimate=c.range_estimate or None,
            range_window=c.range_window, sr_key_step=c.sr_key_step,
            sr_bin_value=c.sr_bin_value or None,
            bins=c.bins or None, margin=c.margin,
            decoder=c.decoder or None, lattice_hold=c.lattice_hold, ttl=ttl,
        )

    def _session(self, msg: pb.Session) -> Session:
        return Session(self, msg)

    def get_session(self, session_id: str) -> Session:
        """Reattaches to a session (also after a server restart).

        :raises NotFound: no such session. :raises PermissionDenied: another token's session.
        """
        return self._session(self._call(self._stub.GetSession, pb.GetSessionRequest(session_id=session_id), retry=True))

    def list_sessions(self) -> list[Session]:
        resp = self._call(self._stub.ListSessions, pb.ListSessionsRequest(), retry=True)
        return [self._session(m) for m in resp.sessions]

    def delete_session(self, session_id: str) -> None:
        self._call(self._stub.DeleteSession, pb.DeleteSessionRequest(session_id=session_id))

    def close(self) -> None:
        self._closed = True
        self._channel.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["Client", "Correction", "CorrectStream", "RewardCriticError", "Session", "SessionStats"]


#: ``create_session``'s keyword settings and their defaults (read from its signature).
_CREATE_DEFAULTS: dict[str, Any] = {
    name: p.default for name, p in inspect.signature(Client.create_session).parameters.items() if p.kind is inspect.Parameter.KEYWORD_ONLY
}


def _differs(value: Any, default: Any) -> bool:
    """Whether a keyword setting was given (differs from its default; arrays count as given)."""
    if value is default:
        return False
    try:
        return bool(value != default)
    except (TypeError, ValueError):
        return True
