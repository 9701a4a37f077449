"""Faults against the real binary: a full or read-only data dir (a small tmpfs, mounted
for the test: needs root, which CI has), and requests that cost too much. The rule: an OK
means stored, a failure leaves the session as it was, and no request takes the server down."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest

import reward_critic as rc

from conftest import Server, server_bin

needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tmpfs needs root")


@pytest.fixture
def tmpfs(tmp_path):
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], check=True)
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def healthy(server: Server) -> bool:
    return subprocess.run([server_bin(), "--health-check", "--listen", server.address], capture_output=True).returncode == 0


def wait_health(server: Server, want: bool, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while healthy(server) != want:
        assert time.monotonic() < deadline, f"health never became {'SERVING' if want else 'NOT_SERVING'}"
        time.sleep(0.1)


def batch(rng: np.random.Generator, n: int = 200):
    return rng.normal(size=(n, 3)), rng.normal(size=(n, 1)), rng.choice([-1.0, 1.0], size=n)


def fill(mnt) -> None:
    """Fills the tmpfs to the last byte."""
    try:
        with open(mnt / "filler", "wb", buffering=0) as f:
            while True:
                f.write(b"\0" * 4096)
    except OSError:
        pass


@needs_root
def test_full_disk_fails_the_round_instead_of_losing_it_and_health_follows(tmpfs):
    server = Server(tmpfs / "data")
    try:
        rng = np.random.default_rng(0)
        with rc.Client(server.address) as client:
            s = client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8,), train_steps=2)
            s.correct(*batch(rng))
            fill(tmpfs)
            with pytest.raises(rc.Unavailable, match="not applied"):
                s.correct(*batch(rng))
            assert s.stats().rounds == 1, "the failed round left the session as it was"
            wait_health(server, False)
            assert not list((tmpfs / "data" / "sessions").glob("*.tmp")), "no temp file left behind"
            with pytest.raises(rc.Unavailable, match="not created"):
                client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8,))
            assert [x.id for x in client.list_sessions()] == [s.id]
            (tmpfs / "filler").unlink()
            wait_health(server, True)
            s.correct(*batch(rng))
            assert s.stats().rounds == 2
        server.restart()
        with rc.Client(server.address) as client:
            assert client.get_session(s.id).stats().rounds == 2, "every acknowledged round survived the restart"
    finally:
        server.stop()


@needs_root
def test_delete_on_a_read_only_disk_fails_and_keeps_the_session(tmpfs):
    server = Server(tmpfs / "data")
    try:
        with rc.Client(server.address) as client:
            s = client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8,))
            subprocess.run(["mount", "-o", "remount,ro", str(tmpfs)], check=True)
            with pytest.raises(rc.Unavailable, match="not deleted"):
                s.delete()
            assert client.get_session(s.id).id == s.id, "still there, as its file is"
            subprocess.run(["mount", "-o", "remount,rw", str(tmpfs)], check=True)
            s.delete()
            with pytest.raises(rc.NotFound):
                client.get_session(s.id)
        server.restart()
        with rc.Client(server.address) as client:
            assert client.list_sessions() == [], "a deleted session does not come back"
    finally:
        server.stop()


def test_costly_sessions_are_refused_before_allocation_and_the_server_lives(server):
    with rc.Client(server.address) as client:
        with pytest.raises(rc.ResourceExhausted, match="max session params"):
            client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(65536, 65536))
        with pytest.raises(rc.ResourceExhausted, match="max session params"):
            client.create_session(3, 1, method="gdrc", hidden=(4096, 4096))
        with pytest.raises(rc.ResourceExhausted, match="max round work"):
            client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), train_steps=4_000_000_000)
        s = client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8,))
        s.delete()
    assert healthy(server)


def test_all_sessions_together_are_bounded(tmp_path):
    # A 256x256 DRC critic on 4 features has ~68k parameters: two fit under 150k, three do not.
    server = Server(tmp_path / "data", "--max-total-params", "150000")
    try:
        with rc.Client(server.address) as client:
            kw = dict(method="drc", n_bins=2, reward_range=(-2, 2))
            a, b = client.create_session(3, 1, **kw), client.create_session(3, 1, **kw)
            with pytest.raises(rc.ResourceExhausted, match="max total params"):
                client.create_session(3, 1, **kw)
            a.delete()
            client.create_session(3, 1, **kw)  # room again
            assert len(client.list_sessions()) == 2 and b.id in [s.id for s in client.list_sessions()]
    finally:
        server.stop()


def test_persist_failure_metric_exists_from_start(tmp_path):
    port = _free_port()
    server = Server(tmp_path / "data", "--metrics-listen", f"127.0.0.1:{port}")
    try:
        text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read().decode()
        assert "reward_critic_persist_failures_total 0" in text, text
    finally:
        server.stop()


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_inference_answers_while_a_round_trains_and_a_cancelled_round_frees_the_session(server):
    """A round trains a copy: inference reads the committed critic meanwhile. A call whose
    deadline passes stops its round at the next step and leaves the session unchanged."""
    import threading

    rng = np.random.default_rng(3)
    with rc.Client(server.address) as client:
        s = client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), train_steps=3000)
        s.correct(*batch(rng, 10))  # a short first round: inference now corrects
        big = batch(rng, 20_000)
        failed: list[BaseException] = []

        def long_round() -> None:
            with rc.Client(server.address, timeout=1.5) as impatient:
                try:
                    impatient.get_session(s.id).correct(*big)
                except rc.RewardCriticError as e:
                    failed.append(e)

        t = threading.Thread(target=long_round)
        t.start()
        time.sleep(0.3)
        answered = 0
        while t.is_alive() and answered < 20:
            out = s.correct(*batch(rng, 1), train=False)
            assert len(out) == 1
            answered += 1
        assert answered == 20 and t.is_alive(), "inference answered while the round was still training"
        t.join(timeout=30)
        assert failed and failed[0].code is not None and failed[0].code.name == "DEADLINE_EXCEEDED", [(e.code, str(e)) for e in failed]
        cancelled_at = time.monotonic()
        assert s.stats().rounds == 1, "the cancelled round left the session as it was"
        # The next round waits for the cancelled one to stop: at its next step, not its end (minutes).
        s.correct(*batch(rng, 10))
        assert time.monotonic() - cancelled_at < 10, "the cancelled round kept the session"
        assert s.stats().rounds == 2
        s.delete()


def _stream(session, rng: np.random.Generator, calls: int, rows: int = 10) -> list:
    return [session.correct(*batch(rng, rows)) for _ in range(calls)]


def test_sigkill_loses_no_acknowledged_streamed_sample(tmp_path):
    """Streamed train=true samples are logged before their answer: after kill -9 the
    session holds every one, and trains exactly as a server that never died."""
    kw = dict(method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8,), train_steps=2, round_size=1000, replay=4000)
    killed = Server(tmp_path / "killed")
    steady = Server(tmp_path / "steady")
    try:
        with rc.Client(killed.address) as a, rc.Client(steady.address) as b:
            sa, sb = a.create_session(3, 1, **kw), b.create_session(3, 1, **kw)
            _stream(sa, np.random.default_rng(5), 250)
            _stream(sb, np.random.default_rng(5), 250)
            assert sa.stats().pending_samples == 500 and sa.stats().rounds == 2
        killed.proc.kill()
        killed.proc.wait()
        killed.proc = None
        killed.start()
        with rc.Client(killed.address) as a, rc.Client(steady.address) as b:
            sa, sb = a.get_session(sa.id), b.get_session(sb.id)
            assert sa.stats().pending_samples == 500, "the 500 acknowledged samples since the last round are back"
            rng_a, rng_b = np.random.default_rng(6), np.random.default_rng(6)
            out_a, out_b = _stream(sa, rng_a, 50), _stream(sb, rng_b, 50)
            assert sa.stats().rounds == 3 == sb.stats().rounds
            probe = batch(np.random.default_rng(7), 100)
            assert np.array_equal(sa.correct(*probe, train=False), sb.correct(*probe, train=False)), "same round as the steady server"
            assert all(np.array_equal(x, y) for x, y in zip(out_a, out_b))
        assert not list((tmp_path / "killed" / "sessions").glob("*.wal")), "the log is cleared once a round is stored"
    finally:
        killed.stop()
        steady.stop()


def test_a_session_file_that_fails_its_checksum_is_set_aside_not_loaded(tmp_path):
    server = Server(tmp_path / "data")
    try:
        with rc.Client(server.address) as client:
            s = client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8,), train_steps=2)
            s.correct(*batch(np.random.default_rng(8)))
            keep = client.create_session(3, 1, method="none")
        server.stop()
        path = tmp_path / "data" / "sessions" / f"{s.id}.rcs"
        data = bytearray(path.read_bytes())
        data[-200] ^= 0x01  # one bit in the weights
        path.write_bytes(bytes(data))
        server.start()
        with rc.Client(server.address) as client:
            assert [x.id for x in client.list_sessions()] == [keep.id], "the corrupt session is not served"
        assert not path.exists() and path.with_suffix(".rcs.corrupt").exists(), "set aside under another name, not deleted"
    finally:
        server.stop()


def test_refused_calls_are_counted_tokens_match_exactly_and_both_reflection_versions_answer(tmp_path):
    import grpc

    (tmp_path / "tokens").write_text("alpha-token\n")
    port = _free_port()
    server = Server(tmp_path / "data", "--auth-token-file", str(tmp_path / "tokens"), "--metrics-listen", f"127.0.0.1:{port}")
    try:
        with rc.Client(server.address, token=" alpha-token ") as spaced:
            with pytest.raises(rc.Unauthenticated):
                spaced.list_sessions()
        with rc.Client(server.address, token="alpha-token") as ok:
            assert ok.list_sessions() == []
        text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read().decode()
        refused = [line for line in text.splitlines() if line.startswith("reward_critic_requests_total") and 'method="(auth)"' in line]
        assert refused and refused[0].endswith(" 1"), refused
        with grpc.insecure_channel(server.address) as channel:
            for version in ("v1", "v1alpha"):
                call = channel.stream_stream(f"/grpc.reflection.{version}.ServerReflection/ServerReflectionInfo")
                # ServerReflectionRequest { list_services: "" } (field 7), hand-encoded.
                answer = next(iter(call(iter([b"\x3a\x00"]), timeout=5)))
                assert b"reward_critic.v1.RewardCritic" in answer, version
    finally:
        server.stop()


def _long_round_in_background(server: Server, session_id: str, rng: np.random.Generator, timeout: float | None = None, stream: bool = False):
    """Starts a training call whose round takes minutes; returns (thread, errors, results)."""
    import threading

    big = batch(rng, 20_000)
    errors: list[BaseException] = []
    results: list = []
    c = rc.Client(server.address, timeout=timeout)

    def run() -> None:
        try:
            s = c.get_session(session_id)
            if stream:
                results.extend(s.correct_stream([dict(obs=big[0], actions=big[1], rewards=big[2])]))
            else:
                results.append(s.correct(*big))
        except Exception as e:  # a closed channel may surface as grpc's own error
            errors.append(e)
        finally:
            if not stream:
                c.close()

    t = threading.Thread(target=run)
    t.start()
    time.sleep(0.5)
    if stream:
        time.sleep(1.0)
        c.close()  # the client goes away mid-stream: its round must stop
    return t, errors, results


LONG = dict(method="drc", n_bins=2, reward_range=(-2, 2), train_steps=3000)


def test_a_cancelled_stream_stops_its_round(server):
    rng = np.random.default_rng(9)
    with rc.Client(server.address) as client:
        s = client.create_session(3, 1, **LONG)
        t, errors, results = _long_round_in_background(server, s.id, rng, stream=True)
        t.join(timeout=30)
        assert errors and not results, (errors, results)
        started = time.monotonic()
        s.correct(*batch(rng, 10))  # waits for the stream's round to stop, not to finish
        assert time.monotonic() - started < 10 and s.stats().rounds == 1
        s.delete()


def test_delete_stops_a_running_round_and_the_round_never_writes_the_file_back(tmp_path):
    server = Server(tmp_path / "data")
    try:
        rng = np.random.default_rng(10)
        with rc.Client(server.address) as client:
            s = client.create_session(3, 1, **LONG)
            t, errors, results = _long_round_in_background(server, s.id, rng)
            started = time.monotonic()
            s.delete()
            assert time.monotonic() - started < 10, "delete stopped the round instead of waiting it out"
            t.join(timeout=30)
            assert errors and not results, "the stopped round's call did not answer OK"
            # The call is told its session went away, not that it was cancelled: it cancelled nothing.
            assert isinstance(errors[0], rc.NotFound), repr(errors[0])
            assert "was deleted while its round ran" in str(errors[0]), str(errors[0])
            assert client.list_sessions() == []
        assert not list((tmp_path / "data" / "sessions").iterdir()), "no file came back"
    finally:
        server.stop()


def test_shutdown_during_a_round_answers_no_ok_and_keeps_the_last_stored_state(tmp_path):
    server = Server(tmp_path / "data", "--shutdown-timeout", "1")
    try:
        rng = np.random.default_rng(11)
        with rc.Client(server.address) as client:
            s = client.create_session(3, 1, **LONG)
            s.correct(*batch(rng, 10))
            t, errors, results = _long_round_in_background(server, s.id, rng)
            started = time.monotonic()
            server.stop()  # SIGTERM: drain for 1 s, then the round stops and the sessions are stored
            assert time.monotonic() - started < 15, "shutdown waited out the round"
            t.join(timeout=30)
            assert errors and not results, "the interrupted round did not answer OK"
        server.start()
        with rc.Client(server.address) as client:
            assert client.get_session(s.id).stats().rounds == 1
    finally:
        server.stop()


def rss_mib(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_memory_goes_back_to_the_os_after_sessions_are_deleted(tmp_path):
    """Finding 7: RSS stayed at 1.5 GB after a 2.06 GB peak. Large sessions, one round
    each, then deleted: the server's RSS must come most of the way back down."""
    server = Server(tmp_path / "data")
    try:
        rng = np.random.default_rng(0)
        base = rss_mib(server.proc.pid)
        with rc.Client(server.address) as client:
            sessions = []
            for _ in range(6):
                s = client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(1536, 1536), train_steps=2)
                s.correct(*batch(rng))
                sessions.append(s)
            peak = rss_mib(server.proc.pid)
            assert peak - base > 100, f"the load did not use memory ({base:.0f} -> {peak:.0f} MiB)"
            for s in sessions:
                s.delete()
        after = rss_mib(server.proc.pid)
        assert after - base < 0.25 * (peak - base), f"RSS {base:.0f} -> peak {peak:.0f} -> after delete {after:.0f} MiB"
    finally:
        server.stop()


def established(port: int) -> int:
    """Established TCP connections to the server's ``port`` on this host (its side of each)."""
    n = 0
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if os.path.exists(table):
            for line in open(table).read().splitlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                n += int(local.rsplit(":", 1)[1], 16) == port and state == "01"
    return n


def test_idle_connections_are_closed_and_quiet_streams_are_not(tmp_path):
    """Finding 7: 50 idle connections were held for 60 s. With --max-connection-idle 1 a
    connection without a call is closed after about a second; a stream that stays quiet
    longer keeps its connection, and the client reconnects for its next unary call."""
    server = Server(tmp_path / "data", "--max-connection-idle", "1")
    try:
        host, port = server.address.rsplit(":", 1)
        preface = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"  # + empty SETTINGS
        opened = time.monotonic()  # before any accept: no socket can be closed sooner than 1 s after this
        socks = [socket.create_connection((host, int(port))) for _ in range(30)]
        for sock in socks[::2]:
            sock.sendall(preface)  # half speak HTTP/2, half say nothing

        def closed_after(sock: socket.socket) -> float:
            sock.settimeout(10)
            while sock.recv(4096):  # the server's SETTINGS, then EOF
                pass
            return time.monotonic() - opened

        waits = [closed_after(sock) for sock in socks]
        assert 1.0 <= min(waits) and max(waits) < 5, f"closed after {min(waits):.1f}-{max(waits):.1f} s"
        rng = np.random.default_rng(0)
        with rc.Client(server.address) as client:
            s = client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8,), train_steps=2, round_size=100)
            with s.stream() as stream:
                stream.correct(*batch(rng, 10))
                time.sleep(2.5)  # quiet for longer than the limit, with the stream open
                assert len(stream.correct(*batch(rng, 10))) == 10
                assert established(int(port)) == 1
            time.sleep(2.5)  # now the connection is idle: closed
            assert established(int(port)) == 0, "the idle connection was closed"
            assert s.stats().pending_samples == 20, "the next call reconnects"
            assert established(int(port)) == 1
    finally:
        server.stop()


FROZEN_CLIENT = """
import sys, time, numpy as np, reward_critic as rc
client = rc.Client(sys.argv[1])
s = client.get_session(sys.argv[2])
with s.stream() as stream:
    stream.correct(np.zeros((4, 3)), np.zeros((4, 1)), np.ones(4))
    print("streaming", flush=True)
    time.sleep(float(sys.argv[3]))  # frozen (SIGSTOP) for part of this
    try:
        stream.correct(np.zeros((4, 3)), np.zeros((4, 1)), np.ones(4))
        print("still connected", flush=True)
    except rc.RewardCriticError as e:
        print("connection closed:", type(e).__name__, flush=True)
"""


def test_a_peer_that_stops_answering_is_dropped_even_with_a_stream_open(tmp_path):
    """Finding 7, half-open connections: a client frozen mid-stream (SIGSTOP: its kernel
    still ACKs, its HTTP/2 stack answers no ping) is closed by the server's keepalive; the
    open stream does not keep it (--max-connection-idle only closes connections without one)."""
    server = Server(tmp_path / "data", "--keepalive-interval", "1", "--keepalive-timeout", "1")
    try:
        with rc.Client(server.address) as client:
            s = client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8,), train_steps=2, round_size=100)
        for freeze, want in ((0.0, "still connected"), (4.0, "connection closed")):
            proc = subprocess.Popen([sys.executable, "-c", FROZEN_CLIENT, server.address, s.id, "5"], stdout=subprocess.PIPE, text=True)
            try:
                assert proc.stdout.readline().strip() == "streaming"
                if freeze:
                    proc.send_signal(signal.SIGSTOP)
                    time.sleep(freeze)  # pings every 1 s, unanswered for 1 s: closed
                    proc.send_signal(signal.SIGCONT)
                out, _ = proc.communicate(timeout=30)
                assert out.startswith(want), f"frozen {freeze} s: {out!r}"
            finally:
                proc.kill()
    finally:
        server.stop()
