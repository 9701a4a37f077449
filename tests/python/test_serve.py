"""rc.serve(): the bundled server from Python (the wheel installed in this venv)."""

import pathlib
import subprocess
import sys
import sysconfig

import numpy as np
import pytest

import reward_critic as rc
from conftest import REPO


def test_serve_passes_flags_and_a_data_dir_that_outlives_it(tmp_path):
    obs, acts = np.zeros((4, 3)), np.zeros((4, 1))
    with rc.serve(tmp_path, max_sessions=1) as client:
        host, port = client.address.rsplit(":", 1)
        assert host == "127.0.0.1" and int(port) > 0
        s = client.create_session(3, 1, method="drc", n_bins=2, reward_range=(0, 2))
        s.correct(obs, acts, np.full(4, 0.5))
        with pytest.raises(rc.ResourceExhausted):  # max_sessions=1 reached the server
            client.create_session(3, 1)
    # The server was stopped with SIGTERM, which stores every session: a new one loads it.
    with rc.serve(tmp_path) as client:
        again = client.get_session(s.id)
        assert again.stats().rounds == 1


def test_serve_with_auth_and_a_token(tmp_path):
    tokens = tmp_path / "tokens"
    tokens.write_text("secret-token\n")
    with rc.serve(auth_token_file=tokens, token="secret-token") as client:
        assert client.list_sessions() == []
        with rc.Client(client.address) as anonymous, pytest.raises(rc.Unauthenticated):
            anonymous.list_sessions()


def test_serve_says_why_the_server_did_not_start(tmp_path):
    with pytest.raises(rc.RewardCriticError, match="before listening"), rc.serve(tmp_path, tls_cert=tmp_path / "missing.pem", tls_key=tmp_path / "missing.key"):
        pass
    with pytest.raises(TypeError, match="port="):
        rc.serve(listen="0.0.0.0:1").__enter__()


def test_server_binary_is_the_installed_one_or_the_override(monkeypatch):
    monkeypatch.delenv("REWARD_CRITIC_SERVER_BIN", raising=False)
    found = rc.server_binary()
    assert pathlib.Path(found).parent == pathlib.Path(sysconfig.get_path("scripts")), "the wheel's script, not PATH's"
    assert subprocess.run([found, "--version"], capture_output=True, text=True).returncode == 0
    monkeypatch.setenv("REWARD_CRITIC_SERVER_BIN", str(REPO / "nowhere"))
    assert rc.server_binary() == str(REPO / "nowhere")


def test_importing_the_client_pulls_in_no_gymnasium_torch_or_matplotlib():
    code = "import sys, reward_critic as rc; rc.Client; print(sorted(m for m in ('gymnasium', 'torch', 'matplotlib', 'tqdm') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]", out


def test_corrected_rewards_are_a_writable_float32_array(client):
    s = client.create_session(2, 1)
    out = s.correct(np.zeros((3, 2)), np.zeros((3, 1)), [1.0, 2.0, 3.0])
    assert out.dtype == np.float32 and out.flags.writeable
    out[0] = 5.0  # a user may normalise in place
    s.delete()
