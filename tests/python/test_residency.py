"""Sessions that leave memory and sessions that end by themselves, against the real server:
an idle session is unloaded and read back by its next call with the same answers and the
same training as a twin that never left memory; samples short of a round survive the unload
without a sample log; a restart brings sessions back unloaded; a session idle past its ttl
is deleted with its file while a busy one and one without a ttl stay; the counters say so."""

import re
import time
import urllib.request

import numpy as np
import pytest

import reward_critic as rc
from conftest import Server
from test_faults import _free_port

DRC = dict(method="drc", n_bins=2, reward_range=(-2.0, 2.0), hidden=(32, 32), round_size=400, replay=800, seed=3)


def batch(seed, n=400):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 4)).astype(np.float32)
    actions = rng.integers(0, 2, size=(n, 1)).astype(np.float32)
    rewards = np.where(rng.random(n) < 0.8, 1.0, -1.0).astype(np.float32)
    return obs, actions, rewards


def counter(port, name):
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read().decode()
    m = re.search(rf"^{name} (\S+)$", text, re.M)
    return float(m.group(1)) if m else None


def loaded(client, session_id):
    # ListSessions is no call on a session: polling it does not keep one in memory.
    return next(s.loaded for s in client.list_sessions() if s.id == session_id)


def wait_until(predicate, timeout=15.0):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.2)


def test_an_idle_session_leaves_memory_and_comes_back_unchanged(tmp_path):
    port = _free_port()
    idle = Server(tmp_path / "idle", "--session-idle-unload", "1", "--metrics-listen", f"127.0.0.1:{port}", "--no-sample-log")
    resident = Server(tmp_path / "resident", "--session-idle-unload", "0")
    try:
        with rc.Client(idle.address) as ci, rc.Client(resident.address) as cr:
            a, b = ci.create_session(4, 1, **DRC), cr.create_session(4, 1, **DRC)
            for s in (a, b):
                s.correct(*batch(0), train=True)
            probe = batch(99, n=200)
            before = a.correct(*probe, train=False)
            wait_until(lambda: not loaded(ci, a.id))
            assert counter(port, "reward_critic_session_unloads_total") >= 1
            assert counter(port, "reward_critic_sessions_loaded") == 0
            # Read back by the next call: the same answers, bit for bit, and the twin's.
            after = a.correct(*probe, train=False)
            np.testing.assert_array_equal(after, before)
            np.testing.assert_array_equal(after, b.correct(*probe, train=False))
            assert counter(port, "reward_critic_session_reloads_total") == 1
            assert loaded(ci, a.id)
            # Samples short of a round, without a sample log, are stored before the unload.
            for s in (a, b):
                s.correct(*batch(1, n=150), train=True)
            wait_until(lambda: not loaded(ci, a.id))
            st = ci.get_session(a.id).stats()
            assert st.pending_samples == 150 and st.samples_seen == 400
            # Training goes on as in the twin that never left memory.
            for s in (a, b):
                s.correct(*batch(2, n=250), train=True)
            assert a.stats().rounds == b.stats().rounds == 2
            np.testing.assert_array_equal(a.correct(*probe, train=False), b.correct(*probe, train=False))
            assert [r.round for r in a.history()] == [r.round for r in b.history()] == [1, 2]
            # A restart brings the session back unloaded; its first call reads it.
            idle.restart()
            with rc.Client(idle.address) as again:
                assert loaded(again, a.id) is False
                np.testing.assert_array_equal(again.get_session(a.id).correct(*probe, train=False),
                                              b.correct(*probe, train=False))
    finally:
        idle.stop()
        resident.stop()


def test_a_session_idle_past_its_ttl_is_deleted_with_its_file(tmp_path):
    port = _free_port()
    server = Server(tmp_path / "data", "--session-ttl", "2", "--session-idle-unload", "1", "--metrics-listen", f"127.0.0.1:{port}")
    try:
        with rc.Client(server.address) as client:
            short = client.create_session(4, 1, **DRC)  # the server's default ttl
            busy = client.create_session(4, 1, **DRC, ttl=2)
            kept = client.create_session(4, 1, **DRC, ttl=3600)
            short.correct(*batch(0), train=True)
            assert short.ttl == 2 and busy.ttl == 2 and kept.ttl == 3600
            files = tmp_path / "data" / "sessions"
            assert (files / f"{short.id}.rcs").exists()
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:  # a call every 0.5 s keeps a session
                busy.correct(*batch(1, n=10), train=False)
                time.sleep(0.5)
            ids = [s.id for s in client.list_sessions()]
            assert short.id not in ids and busy.id in ids and kept.id in ids
            assert not (files / f"{short.id}.rcs").exists()
            with pytest.raises(rc.NotFound):
                client.get_session(short.id)
            assert counter(port, "reward_critic_session_expiries_total") == 1
            wait_until(lambda: busy.id not in [s.id for s in client.list_sessions()], timeout=10)
            assert kept.id in [s.id for s in client.list_sessions()]
            assert counter(port, "reward_critic_session_expiries_total") == 2
    finally:
        server.stop()
