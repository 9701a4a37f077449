"""Per-round history: GetHistory through the Python client, paged, stored with the session
(back after a restart), bounded, owned like the session; and rc.plot drawing it."""

import numpy as np
import pytest

import reward_critic as rc
from reward_critic._pb import reward_critic_pb2 as pb
from conftest import REPO, Server

ARTIFACTS = REPO / "target" / "test-artifacts"


def flipped(n, seed):
    rng = np.random.default_rng(seed)
    obs, acts = rng.normal(size=(n, 3)).astype(np.float32), rng.normal(size=(n, 1)).astype(np.float32)
    return obs, acts, np.where(rng.random(n) < 0.3, -1.0, 1.0).astype(np.float32)


def test_each_round_is_recorded_with_what_it_did(tmp_path):
    server = Server(tmp_path / "data")
    try:
        with rc.Client(server.address) as client:
            s = client.create_session(3, 1, method="gdrc", bins="candidates", candidates=[2, 4], hidden=(16,), train_steps=20, seed=2)
            changed = []
            for k in range(6):
                obs, acts, observed = flipped(300, k)
                out = s.correct(obs, acts, observed)
                changed.append(float(np.mean(np.abs(out - observed) > 1e-6)))
            s.correct(*flipped(50, 99), train=False)  # inference is not a round
            h = s.history()
            assert [r.round for r in h] == [1, 2, 3, 4, 5, 6]
            assert all(r.samples == 300 for r in h) and h[-1].samples_seen == 1800
            # The record's changed share is what the training call's answer changed.
            np.testing.assert_allclose(h.column("changed"), changed)
            st = s.stats()
            assert h[-1].candidates == st.candidates and h[-1].chosen_bins == st.chosen_bins
            assert h[-1].votes == pytest.approx(st.votes) and h[-1].cross_entropy == pytest.approx(st.cross_entropy)
            assert all(r.seconds > 0 and r.reward_range is not None for r in h)
            candidates, ce = h.cross_entropy()
            assert candidates == (2, 4) and ce.shape == (6, 2) and np.isfinite(ce).all()
            # Pages of 4 give the same records as one fetch.
            assert s.history(page_size=4).records == h.records
            assert [r.round for r in s.history(after_round=4)] == [5, 6]

            server.restart()
        with rc.Client(server.address) as client:
            again = client.get_session(s.id).history()
            assert again.records == h.records, "stored with the session"

            fig = rc.plot.session(client.get_session(s.id))
            assert len([ax for ax in fig.axes if ax.get_visible()]) == 6
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            fig.savefig(ARTIFACTS / "history-plot.png", dpi=80)
            assert (ARTIFACTS / "history-plot.png").stat().st_size > 10_000
    finally:
        server.stop()


def test_history_is_bounded_and_keeps_the_first_and_latest_rounds(client):
    # method none: a round is cheap, so more rounds than the bound take seconds.
    s = client.create_session(1, 1, method="none")
    one = np.zeros((1, 1), np.float32)
    with s.stream() as stream:
        for _ in range(1100):
            stream.correct(one, one, [1.0])
    h = s.history()
    rounds = h.rounds
    assert s.stats().rounds == 1100
    assert len(h) <= 1000 and rounds[0] == 1 and rounds[-1] == 1100
    assert np.all(np.diff(rounds) > 0)
    s.delete()


def test_history_belongs_to_the_sessions_token(auth_server):
    with rc.Client(auth_server.address, token="alpha-token") as alpha, rc.Client(auth_server.address, token="beta-token") as beta:
        s = alpha.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8,), train_steps=5)
        s.correct(*flipped(100, 0))
        assert len(s.history()) == 1
        with pytest.raises(rc.PermissionDenied):
            beta._call(beta._stub.GetHistory, pb.GetHistoryRequest(session_id=s.id))
        s.delete()
