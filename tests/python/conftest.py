"""Fixtures: the real reward-critic-server binary on a free loopback port."""

from __future__ import annotations

import os
import pathlib
import subprocess
import time

import pytest

import reward_critic as rc

REPO = pathlib.Path(__file__).resolve().parents[2]


def server_bin() -> str:
    path = os.environ.get("REWARD_CRITIC_SERVER_BIN", str(REPO / "target" / "release" / "reward-critic-server"))
    if not os.path.exists(path):
        pytest.fail(f"{path} is missing: build it first (cargo build --release -p reward-critic-server)")
    return path


class Server:
    """A running server process; ``restart`` keeps its data dir and flags."""

    def __init__(self, data_dir: pathlib.Path, *args: str) -> None:
        self.data_dir, self.args = data_dir, list(args)
        self.proc: subprocess.Popen | None = None
        self.start()

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [server_bin(), "--listen", "127.0.0.1:0", "--data-dir", str(self.data_dir), *self.args],
            stdout=subprocess.PIPE,
            env={**os.environ, "RUST_LOG": "warn"},
            text=True,
        )
        line = self.proc.stdout.readline()
        assert line.startswith("listening on "), f"unexpected first line {line!r}"
        self.address = line.split()[-1]
        deadline = time.monotonic() + 30
        while subprocess.run([server_bin(), "--health-check", "--listen", self.address], capture_output=True).returncode != 0:
            assert time.monotonic() < deadline, "server never became SERVING"
            time.sleep(0.05)

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            self.proc.wait(timeout=30)
            self.proc = None

    def restart(self) -> None:
        self.stop()
        self.start()


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("data"), "--max-batch-samples", "50000", "--max-sessions", "200")
    yield s
    s.stop()


@pytest.fixture(scope="session")
def auth_server(tmp_path_factory):
    d = tmp_path_factory.mktemp("auth")
    (d / "tokens").write_text("alpha-token\nbeta-token\n")
    s = Server(d / "data", "--auth-token-file", str(d / "tokens"))
    yield s
    s.stop()


def wait_for_first_round(session, timeout=120.0):
    """Waits until ``session`` has committed a round. A pipelined hook trains its rounds in
    the background, so on a loaded machine the first one can still be training when the
    steps a test judges are corrected; a test that judges corrections after the first
    round calls this once that round's samples are sent."""
    deadline = time.monotonic() + timeout
    while session.stats().rounds < 1:
        assert time.monotonic() < deadline, "the first round did not finish"
        time.sleep(0.05)


@pytest.fixture
def client(server):
    with rc.Client(server.address) as c:
        yield c


@pytest.fixture(scope="session")
def server_image():
    """The server image built from deploy/Dockerfile with podman (test_container, test_kube)."""
    import podman

    podman.base_images()
    podman.build("deploy/Dockerfile", podman.SERVER_IMAGE, "RUST_IMAGE", "RUNTIME_IMAGE")
    return podman.SERVER_IMAGE
