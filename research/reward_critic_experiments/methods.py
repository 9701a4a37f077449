"""Session settings of each correction method for a run (no transport, no training here).

Known-discretization methods (drc, drc_w, sr_w, sr) get the perturbation's own bins: the
GCM's ``n_r`` and range, or CartPole's {-1, +1} centred in two bins of (-2, 2). ``sr_w``
and ``drc_w`` also get the true confusion matrix: ``drc_w`` is a ``drc`` session that
decodes each reward's bin under that matrix (the server's default decoder, the
likelihood) instead of taking the mode.
``gdrc``, ``re`` and ``none`` get nothing: they know nothing of the perturbation.
``gdrc_trusted`` is the default GDRC with a share of steps (``RunSpec.trusted_share``) whose
true reward is sent as trusted (``perturb.TrustedRewards``, read by ``VecRewardCorrection``).
``clean`` is the agent on the true reward (what a perfect correction gives): it runs through
the same hook with a ``none`` session, so its wall time is comparable, and it is what each
method's gap closure ``(method - none) / (clean - none)`` is measured against.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from reward_critic import perturb

from .spec import RunSpec

METHODS = ("clean", "none", "re", "sr_w", "sr", "drc", "drc_w", "gdrc", "gdrc_relabel", "gdrc_hold", "gdrc_trusted")
#: Experiment methods that are a server method with more knowledge (or, for clean, a better reward).
SERVER_METHOD = {"drc_w": "drc", "clean": "none", "gdrc_relabel": "gdrc", "gdrc_hold": "gdrc", "gdrc_trusted": "gdrc"}
#: Methods told the perturbation's bins, and those also told its confusion matrix.
KNOWN_BINS = ("drc", "drc_w", "sr_w", "sr")
KNOWN_MATRIX = ("sr_w", "drc_w")
#: Streaming rounds for per-step (off-policy) hooks: train every 1000 steps on the latest 4000.
OFF_POLICY_STREAM = {"round_size": 1000, "replay": 4000}
#: Off-policy methods whose hook is ReplayRelabelCallback: the same rounds as
#: OFF_POLICY_STREAM (every 1000 steps, on the latest 4000), and after each the whole replay
#: buffer re-corrected by the latest critic. Insert-time correction leaves a reward as the
#: critic of its step corrected it; GDRC's lattice can show only after thousands of steps.
RELABEL = ("gdrc_relabel",)
RELABEL_ROUNDS = {"every": 1000, "window": 4000}
#: ``gdrc_hold``: GDRC whose lattice, once found, holds through rounds that find none
#: (``lattice_hold``): on a random policy's data the search misses most rounds.
HOLD_ROUNDS = 10


def confusion_matrix(spec: RunSpec) -> npt.NDArray[np.float64]:
    """The true confusion matrix of ``spec``'s perturbation (rows: true bin)."""
    p = spec.perturbation
    if p.kind == "gcm":
        # GCMPerturbation draws its matrix from default_rng(matrix_seed or seed): the same here.
        assert p.n_bins is not None, "Perturbation requires n_bins for gcm"
        which = p.matrix_seed if p.matrix_seed is not None else spec.seed
        return perturb.gcm_matrix(int(p.n_bins), p.omega, np.random.default_rng(which))
    if p.kind == "sink":
        assert p.n_bins is not None, "Perturbation requires n_bins for sink"
        return perturb.sink_matrix(int(p.n_bins), p.omega)
    if p.kind == "flip":
        # Bin 0 holds -1 (never the true reward), bin 1 holds +1, flipped with probability omega.
        return np.array([[1.0, 0.0], [p.omega, 1.0 - p.omega]])
    raise ValueError(f"{p.kind} has no confusion matrix: sr_w and drc_w need a discrete perturbation (gcm or flip)")


def session_kwargs(spec: RunSpec, off_policy: bool) -> dict[str, Any]:
    """``Client.create_session`` keyword arguments (beyond dims and seed) for ``spec``.

    :raises ValueError: a method that needs a known discretization on a perturbation without one.
    """
    if spec.method not in METHODS:
        raise ValueError(f"unknown method {spec.method!r}; one of {METHODS}")
    kw: dict[str, Any] = {"method": SERVER_METHOD.get(spec.method, spec.method)}
    if spec.method in KNOWN_BINS:
        known = spec.perturbation.known_discretization(spec.env)
        if known is None:
            raise ValueError(f"{spec.method} needs a known discretization; {spec.perturbation.kind} has none (use gdrc)")
        kw["n_bins"], kw["reward_range"] = known
        if spec.method in KNOWN_MATRIX:
            kw["confusion_matrix"] = confusion_matrix(spec)
    if (spec.method == "gdrc_trusted") != (spec.trusted_share > 0):
        raise ValueError("gdrc_trusted, and only it, runs with a trusted_share > 0")
    if spec.method == "gdrc_trusted" and not off_policy:
        raise ValueError("gdrc_trusted reads info['trusted_reward'] in VecRewardCorrection: an off-policy algorithm only")
    if spec.method in RELABEL and not off_policy:
        raise ValueError(f"{spec.method} relabels a replay buffer: an off-policy algorithm only")
    if SERVER_METHOD.get(spec.method, spec.method) == "gdrc":
        # Named, so that runs recorded before the lattice default (the paper's candidates)
        # and after it never share a run key.
        kw["bins"] = "lattice"
    if spec.method == "gdrc_hold":
        kw["lattice_hold"] = HOLD_ROUNDS
    if off_policy and spec.method not in RELABEL:
        kw.update(OFF_POLICY_STREAM)
    if spec.method not in ("none", "clean"):
        kw.update(spec.session_kwargs)
    return kw


def recovery_tolerance(spec: RunSpec) -> float | None:
    """A corrected reward within this of the true one counts as recovered: 5% of the
    perturbation's bin width; None for perturbations without bins."""
    known = spec.perturbation.known_discretization(spec.env)
    if known is None:
        return None
    n, (lo, hi) = known
    return 0.05 * (hi - lo) / n
