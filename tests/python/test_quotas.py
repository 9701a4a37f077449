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


def rss_bytes(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


# The largest windows a session may ask for: the range window at its cap, the replay
# window and the round at the server's batch limit.
BATCH = 20_000
WIDEST = dict(method="gdrc", range_window=1_000_000, round_size=BATCH, replay=BATCH)
# Headroom for the working memory of calls in progress, which no session is charged.
WORKING = 48 << 20


def test_memory_quotas_charge_every_window_and_hold_the_servers_memory(tmp_path, tokens):
    obs_dim = 8
    # What one widest session is charged, read from a server without memory limits.
    probe = Server(tmp_path / "probe", "--max-batch-samples", str(BATCH))
    try:
        with rc.Client(probe.address) as client:
            bound = client.create_session(obs_dim, 1, **WIDEST).stats().memory_bound_bytes
            plain = client.create_session(obs_dim, 1, method="gdrc").stats().memory_bound_bytes
            # The windows are in it: 4 bytes a reward of the range window, and the replay rows.
            assert bound >= plain + 4 * (1_000_000 - 80_000) + 4 * (obs_dim + 2) * BATCH
            with pytest.raises(rc.InvalidArgument) as e:
                client.create_session(obs_dim, 1, method="gdrc", range_window=1_000_001)
            assert e.value.field == "range_window"
    finally:
        probe.stop()

    # Room for two such sessions per tenant, and three in all.
    total = 3 * bound + bound // 2
    server = Server(tmp_path / "data", "--auth-token-file", str(tokens), "--max-batch-samples", str(BATCH),
                    "--max-memory-per-tenant", str(2 * bound + bound // 2), "--max-total-memory", str(total))
    try:
        assert server.proc is not None
        before = rss_bytes(server.proc.pid)
        with rc.Client(server.address, token="alpha-token") as alpha, rc.Client(server.address, token="beta-token") as beta:
            kept = [alpha.create_session(obs_dim, 1, **WIDEST) for _ in range(2)]
            with pytest.raises(rc.ResourceExhausted) as e:
                alpha.create_session(obs_dim, 1, **WIDEST)
            assert "above its max memory" in str(e.value) and e.value.subject is not None
            beta.create_session(obs_dim, 1, **WIDEST)
            # The server-wide total refuses the fourth, whoever asks.
            with pytest.raises(rc.ResourceExhausted) as e:
                beta.create_session(obs_dim, 1, **WIDEST)
            assert "above the server's max total memory" in str(e.value) and e.value.subject is None
            # Fill the tenant's windows: enough rounds for the range window's million rewards.
            rng = np.random.default_rng(0)
            obs = rng.normal(size=(BATCH, obs_dim)).astype(np.float32)
            act = rng.normal(size=(BATCH, 1)).astype(np.float32)
            for _ in range(1_000_000 // BATCH):
                for s in kept:
                    s.correct(obs, act, rng.normal(size=BATCH).astype(np.float32))
            for s in kept:
                stats = s.stats()
                assert stats.memory_bound_bytes == bound
                # Full windows: most of what the bound allows is held, and never more.
                assert 0.5 * bound <= stats.memory_bytes <= bound, (stats.memory_bytes, bound)
            # What the sessions keep is under the total; the process also holds the working
            # memory of its calls (batches, a round's copy and search, allocator arenas), which
            # the bound leaves out: measured here at about 22 MB over rounds of this size.
            grown = rss_bytes(server.proc.pid) - before
            assert grown <= total + WORKING, f"the server grew by {grown} bytes, above {total} + {WORKING} working"
    finally:
        server.stop()
