"""Token rotation without a restart: the real server rereads its token file on SIGHUP."""

import signal
import time

import numpy as np
import pytest
from conftest import Server

import reward_critic as rc


def wait_until(check, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not check():
        assert time.monotonic() < deadline, "the server did not take the new token file"
        time.sleep(0.05)


def accepted(address, token):
    try:
        with rc.Client(address, token=token) as c:
            c.list_sessions()
        return True
    except rc.Unauthenticated:
        return False


def hangup(server):
    server.proc.send_signal(signal.SIGHUP)


def batch(n=64):
    rng = np.random.default_rng(0)
    return rng.normal(size=(n, 3)), rng.normal(size=(n, 1)), rng.normal(size=n)


@pytest.fixture
def rotating(tmp_path):
    tokens = tmp_path / "tokens"
    tokens.write_text("alpha\nbeta\n")
    server = Server(tmp_path / "data", "--auth-token-file", str(tokens))
    yield server, tokens
    server.stop()


def test_sighup_adds_and_removes_tokens_and_sessions_keep_their_owner(rotating):
    server, tokens = rotating
    with rc.Client(server.address, token="beta") as beta:
        kept = beta.create_session(obs_dim=3, act_dim=1, method="none")
    assert accepted(server.address, "alpha") and not accepted(server.address, "gamma")
    tokens.write_text("beta\ngamma\n")
    hangup(server)
    wait_until(lambda: accepted(server.address, "gamma"))
    assert not accepted(server.address, "alpha"), "a removed token is refused from the next call"
    with rc.Client(server.address, token="beta") as beta:
        assert beta.get_session(kept.id).id == kept.id, "the session still belongs to beta's token"
    with rc.Client(server.address, token="gamma") as gamma, pytest.raises(rc.PermissionDenied):
        gamma.get_session(kept.id)


def test_an_unusable_file_keeps_the_tokens_in_force(rotating):
    server, tokens = rotating
    tokens.write_text("# nothing but a comment\n")
    hangup(server)
    time.sleep(0.5)
    assert accepted(server.address, "alpha") and accepted(server.address, "beta")
    tokens.unlink()
    hangup(server)
    time.sleep(0.5)
    assert accepted(server.address, "alpha")
    assert server.proc.poll() is None, "still serving"


def test_an_open_stream_of_a_removed_token_is_closed(rotating):
    server, tokens = rotating
    with rc.Client(server.address, token="alpha") as alpha:
        s = alpha.create_session(obs_dim=3, act_dim=1, method="none")
        with s.stream() as st:
            st.correct(*batch(), train=False)
            tokens.write_text("beta\n")
            hangup(server)
            wait_until(lambda: not accepted(server.address, "alpha"))
            with pytest.raises(rc.Unauthenticated, match="removed"):
                st.correct(*batch(), train=False)
    with rc.Client(server.address, token="beta") as beta:  # another tenant's stream is untouched by it
        s = beta.create_session(obs_dim=3, act_dim=1, method="none")
        with s.stream() as st:
            st.correct(*batch(), train=False)
            tokens.write_text("beta\ndelta\n")
            hangup(server)
            wait_until(lambda: accepted(server.address, "delta"))
            assert st.correct(*batch(), train=False).shape == (64,)
