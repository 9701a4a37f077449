"""Plots of what a critic is doing, from its per-round history (needs matplotlib:
``pip install "reward-critic[plot]"`` or matplotlib itself).

    import reward_critic as rc
    fig = rc.plot.session(session)          # or rc.plot.session(session.history())
    fig.savefig("critic.png")

The panels are the live page's: chosen bins and each round's own choice, votes and
cross-entropy per candidate at the latest round, cross-entropy over rounds, the reward
range over rounds, and the share of rewards the correction changed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .client import History, Session

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

PANELS = ("chosen_bins", "votes", "cross_entropy_latest", "cross_entropy", "reward_range", "changed")


def chosen_bins(ax: Axes, h: History) -> None:
    ax.step(h.rounds, h.column("chosen_bins"), where="post", label="chosen")
    ax.plot(h.rounds, h.column("round_choice"), ".", label="round's own choice", alpha=0.6)
    ax.set(title="Chosen bins over rounds", xlabel="round", ylabel="bins")
    ax.legend(fontsize="small")


def _latest_bars(ax: Axes, h: History, field: str, empty: str, **labels: str) -> None:
    """A bar per candidate of the latest record's ``field`` (votes, cross_entropy)."""
    last = h[-1] if len(h) else None
    values = getattr(last, field) if last is not None else ()
    if last is None or not values:
        ax.text(0.5, 0.5, empty, ha="center", transform=ax.transAxes)
    else:
        ax.bar([str(c) for c in last.candidates], values)
    ax.set(xlabel="candidate bins", **labels)


def votes(ax: Axes, h: History) -> None:
    _latest_bars(ax, h, "votes", "no votes (not GDRC candidates)", title="Votes per candidate (latest round)")


def cross_entropy_latest(ax: Axes, h: History) -> None:
    _latest_bars(ax, h, "cross_entropy", "no cross-entropy yet", title="Cross-entropy per candidate (latest round)", ylabel="nats")


def cross_entropy(ax: Axes, h: History) -> None:
    candidates, ce = h.cross_entropy()
    for j, c in enumerate(candidates):
        ax.plot(h.rounds, ce[:, j], label=f"{c} bins")
    ax.set(title="Cross-entropy over rounds", xlabel="round", ylabel="nats")
    if candidates:
        ax.legend(fontsize="small", ncol=2)


def reward_range(ax: Axes, h: History) -> None:
    r = h.reward_range()
    ax.plot(h.rounds, r[:, 0], label="lo")
    ax.plot(h.rounds, r[:, 1], "--", label="hi")
    ax.set(title="Reward range over rounds", xlabel="round")
    ax.legend(fontsize="small")


def changed(ax: Axes, h: History) -> None:
    ax.plot(h.rounds, h.column("changed"))
    ax.set(title="Share of rewards changed", xlabel="round", ylim=(0, max(0.05, float(np.nanmax(h.column("changed"), initial=0)) * 1.1)))


DRAW = {
    "chosen_bins": chosen_bins,
    "votes": votes,
    "cross_entropy_latest": cross_entropy_latest,
    "cross_entropy": cross_entropy,
    "reward_range": reward_range,
    "changed": changed,
}


def session(source: Session | History, panels: tuple[str, ...] = PANELS, fig: Figure | None = None, **subplots: Any) -> Figure:
    """The standard panels of one session: a :class:`Session` (its history is fetched) or a
    :class:`History`. Returns the matplotlib figure."""
    import matplotlib.pyplot as plt

    h = source.history() if isinstance(source, Session) else source
    unknown = set(panels) - set(DRAW)
    if unknown:
        raise ValueError(f"unknown panels {sorted(unknown)}; choose from {PANELS}")
    cols = 3 if len(panels) > 4 else 2
    rows = -(-len(panels) // cols)
    if fig is None:
        fig = plt.figure(figsize=(5 * cols, 3.4 * rows), **subplots)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax, name in zip(axes, panels):
        DRAW[name](ax, h)
    for ax in axes[len(panels) :]:
        ax.set_visible(False)
    title = f"{len(h)} rounds" if len(h) else "no rounds yet"
    if isinstance(source, Session):
        title = f"session {source.id[:8]} ({source.method}): {title}"
    fig.suptitle(title)
    fig.tight_layout()
    return fig
