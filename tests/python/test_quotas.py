"""Per-tenant limits against the real server: one tenant at its quota is refused with a
QuotaFailure naming it while another is still served, and a tenant's rounds beyond its
own limit wait without holding a server-wide turn another tenant needs."""

import threading
import time

import numpy as np
import pytest

import reward_critic as rc
from conftest import Server


@pytest.fixture
def tokens(tmp_path):
    path = tmp_path / "tokens"
    path.write_text("alpha-token\nbeta-token\n")
    return path


def test_a_tenant_at_its_quota_is_refused_and_another_is_served(tmp_path, tokens):
    # Two sessions and 20,000 parameters per tenant: a DRC critic 4 -> 16 -> 16 -> 2 has 386.
    server = Server(tmp_path / "data", "--auth-token-file", str(tokens), "--max-sessions-per-tenant", "2",
                    "--max-params-per-tenant", "20000")
    try:
        small = dict(method="drc", n_bins=2, reward_range=(-2, 2), hidden=(16, 16))
        with rc.Client(server.address, token="alpha-token") as alpha, rc.Client(server.address, token="beta-token") as beta:
            with pytest.raises(rc.ResourceExhausted) as e:
                beta.create_session(4, 0, **{**small, "hidden": (256, 256)})
            assert e.value.subject is not None and e.value.subject.startswith("tenant:")
            assert "max params (20000)" in str(e.value)
            kept = [alpha.create_session(4, 0, **small) for _ in range(2)]
            with pytest.raises(rc.ResourceExhausted) as e:
                alpha.create_session(4, 0, **small)
            assert "this tenant's session limit reached (2)" in str(e.value)
            alpha_subject = e.value.subject
            # The other tenant is served, and is named otherwise.
            theirs = [beta.create_session(4, 0, **small) for _ in range(2)]
            with pytest.raises(rc.ResourceExhausted) as e:
                beta.create_session(4, 0, **small)
            assert e.value.subject not in (None, alpha_subject)
            # A deleted session frees its tenant's slot.
            kept[0].delete()
            alpha.create_session(4, 0, **small)
            assert len(alpha.list_sessions()) == 2 and len(theirs) == 2
        # Over a server-wide limit there is no tenant to name.
        with rc.Client(server.address, token="alpha-token") as alpha:
            with pytest.raises(rc.ResourceExhausted) as e:
                alpha.create_session(4, 0, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8192, 8192))
            assert e.value.subject is None
    finally:
        server.stop()


def timed_round(session, rows, finished, name):
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(rows, 8)).astype(np.float32)
    session.correct(obs, np.zeros((rows, 0), np.float32), np.sign(obs[:, 0]).astype(np.float32))
    finished[name] = time.monotonic()


def test_a_tenants_rounds_over_its_limit_leave_the_others_turn_free(tmp_path, tokens):
    # Two rounds at once server-wide, one per tenant: alpha's second round waits for
    # alpha's turn, so beta's round starts at once instead of after one of alpha's.
    server = Server(tmp_path / "data", "--auth-token-file", str(tokens), "--max-concurrent-rounds", "2",
                    "--max-rounds-per-tenant", "1")
    try:
        long = dict(method="drc", n_bins=2, reward_range=(-2, 2), hidden=(512, 512), train_steps=60)
        with rc.Client(server.address, token="alpha-token") as alpha, rc.Client(server.address, token="beta-token") as beta:
            a1, a2 = alpha.create_session(8, 0, **long), alpha.create_session(8, 0, **long)
            b = beta.create_session(8, 0, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(16,), train_steps=5)
            finished: dict[str, float] = {}
            threads = [threading.Thread(target=timed_round, args=(s, 4000, finished, n)) for s, n in ((a1, "a1"), (a2, "a2"))]
            for t in threads:
                t.start()
            time.sleep(0.3)  # both of alpha's rounds are in: one runs, one waits for alpha's turn
            timed_round(b, 500, finished, "b")
            for t in threads:
                t.join()
            assert finished["b"] < min(finished["a1"], finished["a2"]), f"beta's round waited for alpha's: {finished}"
    finally:
        server.stop()
