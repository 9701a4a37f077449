from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Method(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    METHOD_UNSPECIFIED: _ClassVar[Method]
    METHOD_NONE: _ClassVar[Method]
    METHOD_RE: _ClassVar[Method]
    METHOD_SR_W: _ClassVar[Method]
    METHOD_SR: _ClassVar[Method]
    METHOD_DRC: _ClassVar[Method]
    METHOD_GDRC: _ClassVar[Method]

class Bins(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    BINS_UNSPECIFIED: _ClassVar[Bins]
    BINS_LATTICE: _ClassVar[Bins]
    BINS_CANDIDATES: _ClassVar[Bins]

class Decoder(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    DECODER_UNSPECIFIED: _ClassVar[Decoder]
    DECODER_MODE: _ClassVar[Decoder]
    DECODER_POSTERIOR: _ClassVar[Decoder]
    DECODER_GATED: _ClassVar[Decoder]
    DECODER_LIKELIHOOD: _ClassVar[Decoder]
    DECODER_MIXTURE: _ClassVar[Decoder]

class Loss(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    LOSS_UNSPECIFIED: _ClassVar[Loss]
    LOSS_PLAIN: _ClassVar[Loss]
    LOSS_ORDINAL: _ClassVar[Loss]

class Selector(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SELECTOR_UNSPECIFIED: _ClassVar[Selector]
    SELECTOR_PAPER: _ClassVar[Selector]
    SELECTOR_KNEE: _ClassVar[Selector]
METHOD_UNSPECIFIED: Method
METHOD_NONE: Method
METHOD_RE: Method
METHOD_SR_W: Method
METHOD_SR: Method
METHOD_DRC: Method
METHOD_GDRC: Method
BINS_UNSPECIFIED: Bins
BINS_LATTICE: Bins
BINS_CANDIDATES: Bins
DECODER_UNSPECIFIED: Decoder
DECODER_MODE: Decoder
DECODER_POSTERIOR: Decoder
DECODER_GATED: Decoder
DECODER_LIKELIHOOD: Decoder
DECODER_MIXTURE: Decoder
LOSS_UNSPECIFIED: Loss
LOSS_PLAIN: Loss
LOSS_ORDINAL: Loss
SELECTOR_UNSPECIFIED: Selector
SELECTOR_PAPER: Selector
SELECTOR_KNEE: Selector

class Tensor(_message.Message):
    __slots__ = ("shape", "data")
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    shape: _containers.RepeatedScalarFieldContainer[int]
    data: bytes
    def __init__(self, shape: _Optional[_Iterable[int]] = ..., data: _Optional[bytes] = ...) -> None: ...

class Range(_message.Message):
    __slots__ = ("lo", "hi")
    LO_FIELD_NUMBER: _ClassVar[int]
    HI_FIELD_NUMBER: _ClassVar[int]
    lo: float
    hi: float
    def __init__(self, lo: _Optional[float] = ..., hi: _Optional[float] = ...) -> None: ...

class SessionConfig(_message.Message):
    __slots__ = ("method", "obs_dim", "act_dim", "features", "n_bins", "reward_range", "candidates", "confusion_matrix", "hidden", "lr", "train_steps", "loss", "selector", "vote_decay", "range_percentile_low", "range_percentile_high", "range_window", "sr_key_step", "sr_bin_value", "round_size", "replay", "seed", "range_estimate", "bins", "margin", "decoder", "lattice_hold", "method_enum", "bins_enum", "decoder_enum", "loss_enum", "selector_enum")
    METHOD_FIELD_NUMBER: _ClassVar[int]
    OBS_DIM_FIELD_NUMBER: _ClassVar[int]
    ACT_DIM_FIELD_NUMBER: _ClassVar[int]
    FEATURES_FIELD_NUMBER: _ClassVar[int]
    N_BINS_FIELD_NUMBER: _ClassVar[int]
    REWARD_RANGE_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    CONFUSION_MATRIX_FIELD_NUMBER: _ClassVar[int]
    HIDDEN_FIELD_NUMBER: _ClassVar[int]
    LR_FIELD_NUMBER: _ClassVar[int]
    TRAIN_STEPS_FIELD_NUMBER: _ClassVar[int]
    LOSS_FIELD_NUMBER: _ClassVar[int]
    SELECTOR_FIELD_NUMBER: _ClassVar[int]
    VOTE_DECAY_FIELD_NUMBER: _ClassVar[int]
    RANGE_PERCENTILE_LOW_FIELD_NUMBER: _ClassVar[int]
    RANGE_PERCENTILE_HIGH_FIELD_NUMBER: _ClassVar[int]
    RANGE_WINDOW_FIELD_NUMBER: _ClassVar[int]
    SR_KEY_STEP_FIELD_NUMBER: _ClassVar[int]
    SR_BIN_VALUE_FIELD_NUMBER: _ClassVar[int]
    ROUND_SIZE_FIELD_NUMBER: _ClassVar[int]
    REPLAY_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    RANGE_ESTIMATE_FIELD_NUMBER: _ClassVar[int]
    BINS_FIELD_NUMBER: _ClassVar[int]
    MARGIN_FIELD_NUMBER: _ClassVar[int]
    DECODER_FIELD_NUMBER: _ClassVar[int]
    LATTICE_HOLD_FIELD_NUMBER: _ClassVar[int]
    METHOD_ENUM_FIELD_NUMBER: _ClassVar[int]
    BINS_ENUM_FIELD_NUMBER: _ClassVar[int]
    DECODER_ENUM_FIELD_NUMBER: _ClassVar[int]
    LOSS_ENUM_FIELD_NUMBER: _ClassVar[int]
    SELECTOR_ENUM_FIELD_NUMBER: _ClassVar[int]
    method: str
    obs_dim: int
    act_dim: int
    features: _containers.RepeatedScalarFieldContainer[str]
    n_bins: int
    reward_range: Range
    candidates: _containers.RepeatedScalarFieldContainer[int]
    confusion_matrix: _containers.RepeatedScalarFieldContainer[float]
    hidden: _containers.RepeatedScalarFieldContainer[int]
    lr: float
    train_steps: int
    loss: str
    selector: str
    vote_decay: float
    range_percentile_low: float
    range_percentile_high: float
    range_window: int
    sr_key_step: float
    sr_bin_value: str
    round_size: int
    replay: int
    seed: int
    range_estimate: str
    bins: str
    margin: float
    decoder: str
    lattice_hold: int
    method_enum: Method
    bins_enum: Bins
    decoder_enum: Decoder
    loss_enum: Loss
    selector_enum: Selector
    def __init__(self, method: _Optional[str] = ..., obs_dim: _Optional[int] = ..., act_dim: _Optional[int] = ..., features: _Optional[_Iterable[str]] = ..., n_bins: _Optional[int] = ..., reward_range: _Optional[_Union[Range, _Mapping]] = ..., candidates: _Optional[_Iterable[int]] = ..., confusion_matrix: _Optional[_Iterable[float]] = ..., hidden: _Optional[_Iterable[int]] = ..., lr: _Optional[float] = ..., train_steps: _Optional[int] = ..., loss: _Optional[str] = ..., selector: _Optional[str] = ..., vote_decay: _Optional[float] = ..., range_percentile_low: _Optional[float] = ..., range_percentile_high: _Optional[float] = ..., range_window: _Optional[int] = ..., sr_key_step: _Optional[float] = ..., sr_bin_value: _Optional[str] = ..., round_size: _Optional[int] = ..., replay: _Optional[int] = ..., seed: _Optional[int] = ..., range_estimate: _Optional[str] = ..., bins: _Optional[str] = ..., margin: _Optional[float] = ..., decoder: _Optional[str] = ..., lattice_hold: _Optional[int] = ..., method_enum: _Optional[_Union[Method, str]] = ..., bins_enum: _Optional[_Union[Bins, str]] = ..., decoder_enum: _Optional[_Union[Decoder, str]] = ..., loss_enum: _Optional[_Union[Loss, str]] = ..., selector_enum: _Optional[_Union[Selector, str]] = ...) -> None: ...

class SelfCheck(_message.Message):
    __slots__ = ("agreement", "base_rate", "samples", "held_out", "noise", "temperature", "confident_agreement", "floor_noise", "break_even", "pair_agreement")
    AGREEMENT_FIELD_NUMBER: _ClassVar[int]
    BASE_RATE_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    HELD_OUT_FIELD_NUMBER: _ClassVar[int]
    NOISE_FIELD_NUMBER: _ClassVar[int]
    TEMPERATURE_FIELD_NUMBER: _ClassVar[int]
    CONFIDENT_AGREEMENT_FIELD_NUMBER: _ClassVar[int]
    FLOOR_NOISE_FIELD_NUMBER: _ClassVar[int]
    BREAK_EVEN_FIELD_NUMBER: _ClassVar[int]
    PAIR_AGREEMENT_FIELD_NUMBER: _ClassVar[int]
    agreement: float
    base_rate: float
    samples: int
    held_out: bool
    noise: float
    temperature: float
    confident_agreement: float
    floor_noise: float
    break_even: float
    pair_agreement: float
    def __init__(self, agreement: _Optional[float] = ..., base_rate: _Optional[float] = ..., samples: _Optional[int] = ..., held_out: _Optional[bool] = ..., noise: _Optional[float] = ..., temperature: _Optional[float] = ..., confident_agreement: _Optional[float] = ..., floor_noise: _Optional[float] = ..., break_even: _Optional[float] = ..., pair_agreement: _Optional[float] = ...) -> None: ...

class SessionStats(_message.Message):
    __slots__ = ("samples_seen", "rounds", "reward_range", "candidates", "chosen_bins", "round_choice", "votes", "cross_entropy", "train_loss", "memory_bytes", "pending_samples", "regime", "lattice_spacing", "lattice_confidence", "self_check", "memory_bound_bytes", "anchors", "anchors_per_bin", "anchor_matrix", "gated")
    SAMPLES_SEEN_FIELD_NUMBER: _ClassVar[int]
    ROUNDS_FIELD_NUMBER: _ClassVar[int]
    REWARD_RANGE_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    CHOSEN_BINS_FIELD_NUMBER: _ClassVar[int]
    ROUND_CHOICE_FIELD_NUMBER: _ClassVar[int]
    VOTES_FIELD_NUMBER: _ClassVar[int]
    CROSS_ENTROPY_FIELD_NUMBER: _ClassVar[int]
    TRAIN_LOSS_FIELD_NUMBER: _ClassVar[int]
    MEMORY_BYTES_FIELD_NUMBER: _ClassVar[int]
    PENDING_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    REGIME_FIELD_NUMBER: _ClassVar[int]
    LATTICE_SPACING_FIELD_NUMBER: _ClassVar[int]
    LATTICE_CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    SELF_CHECK_FIELD_NUMBER: _ClassVar[int]
    MEMORY_BOUND_BYTES_FIELD_NUMBER: _ClassVar[int]
    ANCHORS_FIELD_NUMBER: _ClassVar[int]
    ANCHORS_PER_BIN_FIELD_NUMBER: _ClassVar[int]
    ANCHOR_MATRIX_FIELD_NUMBER: _ClassVar[int]
    GATED_FIELD_NUMBER: _ClassVar[int]
    samples_seen: int
    rounds: int
    reward_range: Range
    candidates: _containers.RepeatedScalarFieldContainer[int]
    chosen_bins: int
    round_choice: int
    votes: _containers.RepeatedScalarFieldContainer[float]
    cross_entropy: _containers.RepeatedScalarFieldContainer[float]
    train_loss: float
    memory_bytes: int
    pending_samples: int
    regime: str
    lattice_spacing: float
    lattice_confidence: float
    self_check: SelfCheck
    memory_bound_bytes: int
    anchors: int
    anchors_per_bin: _containers.RepeatedScalarFieldContainer[int]
    anchor_matrix: _containers.RepeatedScalarFieldContainer[float]
    gated: bool
    def __init__(self, samples_seen: _Optional[int] = ..., rounds: _Optional[int] = ..., reward_range: _Optional[_Union[Range, _Mapping]] = ..., candidates: _Optional[_Iterable[int]] = ..., chosen_bins: _Optional[int] = ..., round_choice: _Optional[int] = ..., votes: _Optional[_Iterable[float]] = ..., cross_entropy: _Optional[_Iterable[float]] = ..., train_loss: _Optional[float] = ..., memory_bytes: _Optional[int] = ..., pending_samples: _Optional[int] = ..., regime: _Optional[str] = ..., lattice_spacing: _Optional[float] = ..., lattice_confidence: _Optional[float] = ..., self_check: _Optional[_Union[SelfCheck, _Mapping]] = ..., memory_bound_bytes: _Optional[int] = ..., anchors: _Optional[int] = ..., anchors_per_bin: _Optional[_Iterable[int]] = ..., anchor_matrix: _Optional[_Iterable[float]] = ..., gated: _Optional[bool] = ...) -> None: ...

class Session(_message.Message):
    __slots__ = ("id", "config", "stats", "created_unix", "ttl_seconds", "last_active_unix", "loaded")
    ID_FIELD_NUMBER: _ClassVar[int]
    CONFIG_FIELD_NUMBER: _ClassVar[int]
    STATS_FIELD_NUMBER: _ClassVar[int]
    CREATED_UNIX_FIELD_NUMBER: _ClassVar[int]
    TTL_SECONDS_FIELD_NUMBER: _ClassVar[int]
    LAST_ACTIVE_UNIX_FIELD_NUMBER: _ClassVar[int]
    LOADED_FIELD_NUMBER: _ClassVar[int]
    id: str
    config: SessionConfig
    stats: SessionStats
    created_unix: int
    ttl_seconds: int
    last_active_unix: int
    loaded: bool
    def __init__(self, id: _Optional[str] = ..., config: _Optional[_Union[SessionConfig, _Mapping]] = ..., stats: _Optional[_Union[SessionStats, _Mapping]] = ..., created_unix: _Optional[int] = ..., ttl_seconds: _Optional[int] = ..., last_active_unix: _Optional[int] = ..., loaded: _Optional[bool] = ...) -> None: ...

class GetHistoryRequest(_message.Message):
    __slots__ = ("session_id", "after_round", "limit")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    AFTER_ROUND_FIELD_NUMBER: _ClassVar[int]
    LIMIT_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    after_round: int
    limit: int
    def __init__(self, session_id: _Optional[str] = ..., after_round: _Optional[int] = ..., limit: _Optional[int] = ...) -> None: ...

class GetHistoryResponse(_message.Message):
    __slots__ = ("records", "more", "next_after_round")
    RECORDS_FIELD_NUMBER: _ClassVar[int]
    MORE_FIELD_NUMBER: _ClassVar[int]
    NEXT_AFTER_ROUND_FIELD_NUMBER: _ClassVar[int]
    records: _containers.RepeatedCompositeFieldContainer[RoundRecord]
    more: bool
    next_after_round: int
    def __init__(self, records: _Optional[_Iterable[_Union[RoundRecord, _Mapping]]] = ..., more: _Optional[bool] = ..., next_after_round: _Optional[int] = ...) -> None: ...

class RoundRecord(_message.Message):
    __slots__ = ("round", "samples", "samples_seen", "seconds", "unix_time", "reward_range", "candidates", "cross_entropy", "votes", "chosen_bins", "round_choice", "changed", "mean_abs_change", "train_loss", "regime", "lattice_spacing", "lattice_confidence", "self_check", "anchors", "gated")
    ROUND_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_SEEN_FIELD_NUMBER: _ClassVar[int]
    SECONDS_FIELD_NUMBER: _ClassVar[int]
    UNIX_TIME_FIELD_NUMBER: _ClassVar[int]
    REWARD_RANGE_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    CROSS_ENTROPY_FIELD_NUMBER: _ClassVar[int]
    VOTES_FIELD_NUMBER: _ClassVar[int]
    CHOSEN_BINS_FIELD_NUMBER: _ClassVar[int]
    ROUND_CHOICE_FIELD_NUMBER: _ClassVar[int]
    CHANGED_FIELD_NUMBER: _ClassVar[int]
    MEAN_ABS_CHANGE_FIELD_NUMBER: _ClassVar[int]
    TRAIN_LOSS_FIELD_NUMBER: _ClassVar[int]
    REGIME_FIELD_NUMBER: _ClassVar[int]
    LATTICE_SPACING_FIELD_NUMBER: _ClassVar[int]
    LATTICE_CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    SELF_CHECK_FIELD_NUMBER: _ClassVar[int]
    ANCHORS_FIELD_NUMBER: _ClassVar[int]
    GATED_FIELD_NUMBER: _ClassVar[int]
    round: int
    samples: int
    samples_seen: int
    seconds: float
    unix_time: float
    reward_range: Range
    candidates: _containers.RepeatedScalarFieldContainer[int]
    cross_entropy: _containers.RepeatedScalarFieldContainer[float]
    votes: _containers.RepeatedScalarFieldContainer[float]
    chosen_bins: int
    round_choice: int
    changed: float
    mean_abs_change: float
    train_loss: float
    regime: str
    lattice_spacing: float
    lattice_confidence: float
    self_check: SelfCheck
    anchors: int
    gated: bool
    def __init__(self, round: _Optional[int] = ..., samples: _Optional[int] = ..., samples_seen: _Optional[int] = ..., seconds: _Optional[float] = ..., unix_time: _Optional[float] = ..., reward_range: _Optional[_Union[Range, _Mapping]] = ..., candidates: _Optional[_Iterable[int]] = ..., cross_entropy: _Optional[_Iterable[float]] = ..., votes: _Optional[_Iterable[float]] = ..., chosen_bins: _Optional[int] = ..., round_choice: _Optional[int] = ..., changed: _Optional[float] = ..., mean_abs_change: _Optional[float] = ..., train_loss: _Optional[float] = ..., regime: _Optional[str] = ..., lattice_spacing: _Optional[float] = ..., lattice_confidence: _Optional[float] = ..., self_check: _Optional[_Union[SelfCheck, _Mapping]] = ..., anchors: _Optional[int] = ..., gated: _Optional[bool] = ...) -> None: ...

class CreateSessionRequest(_message.Message):
    __slots__ = ("config", "ttl_seconds")
    CONFIG_FIELD_NUMBER: _ClassVar[int]
    TTL_SECONDS_FIELD_NUMBER: _ClassVar[int]
    config: SessionConfig
    ttl_seconds: int
    def __init__(self, config: _Optional[_Union[SessionConfig, _Mapping]] = ..., ttl_seconds: _Optional[int] = ...) -> None: ...

class GetSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class ListSessionsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListSessionsResponse(_message.Message):
    __slots__ = ("sessions",)
    SESSIONS_FIELD_NUMBER: _ClassVar[int]
    sessions: _containers.RepeatedCompositeFieldContainer[Session]
    def __init__(self, sessions: _Optional[_Iterable[_Union[Session, _Mapping]]] = ...) -> None: ...

class DeleteSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class DeleteSessionResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class CorrectRequest(_message.Message):
    __slots__ = ("session_id", "obs", "actions", "rewards", "next_obs", "terminated", "truncated", "train", "trusted")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    OBS_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    REWARDS_FIELD_NUMBER: _ClassVar[int]
    NEXT_OBS_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    TRAIN_FIELD_NUMBER: _ClassVar[int]
    TRUSTED_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    obs: Tensor
    actions: Tensor
    rewards: Tensor
    next_obs: Tensor
    terminated: _containers.RepeatedScalarFieldContainer[bool]
    truncated: _containers.RepeatedScalarFieldContainer[bool]
    train: bool
    trusted: _containers.RepeatedScalarFieldContainer[bool]
    def __init__(self, session_id: _Optional[str] = ..., obs: _Optional[_Union[Tensor, _Mapping]] = ..., actions: _Optional[_Union[Tensor, _Mapping]] = ..., rewards: _Optional[_Union[Tensor, _Mapping]] = ..., next_obs: _Optional[_Union[Tensor, _Mapping]] = ..., terminated: _Optional[_Iterable[bool]] = ..., truncated: _Optional[_Iterable[bool]] = ..., train: _Optional[bool] = ..., trusted: _Optional[_Iterable[bool]] = ...) -> None: ...

class CorrectResponse(_message.Message):
    __slots__ = ("rewards", "corrected", "trained", "rounds", "chosen_bins", "held", "unsure", "trusted")
    REWARDS_FIELD_NUMBER: _ClassVar[int]
    CORRECTED_FIELD_NUMBER: _ClassVar[int]
    TRAINED_FIELD_NUMBER: _ClassVar[int]
    ROUNDS_FIELD_NUMBER: _ClassVar[int]
    CHOSEN_BINS_FIELD_NUMBER: _ClassVar[int]
    HELD_FIELD_NUMBER: _ClassVar[int]
    UNSURE_FIELD_NUMBER: _ClassVar[int]
    TRUSTED_FIELD_NUMBER: _ClassVar[int]
    rewards: Tensor
    corrected: bool
    trained: bool
    rounds: int
    chosen_bins: int
    held: int
    unsure: int
    trusted: int
    def __init__(self, rewards: _Optional[_Union[Tensor, _Mapping]] = ..., corrected: _Optional[bool] = ..., trained: _Optional[bool] = ..., rounds: _Optional[int] = ..., chosen_bins: _Optional[int] = ..., held: _Optional[int] = ..., unsure: _Optional[int] = ..., trusted: _Optional[int] = ...) -> None: ...
