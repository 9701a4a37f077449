"""The server image built from deploy/Dockerfile and run with podman, checked from the host:
health, a Python client through the published port, SIGTERM and a restart on the same named
volume (bit-identical corrections), the uid, a read-only token file, the image's own
HEALTHCHECK, and the image's size. No podman is a failure, not a skip."""

from __future__ import annotations

import uuid

import numpy as np
import pytest

import reward_critic as rc
from podman import free_port, image_bytes, podman, record, wait_serving

UID = "10001"


@pytest.fixture
def image(server_image):
    return server_image


@pytest.fixture
def names():
    """Unique names for containers and volumes; whatever a test made is removed after it."""
    made: list[tuple[str, str]] = []

    def name(kind: str) -> str:
        n = f"rc-test-{kind}-{uuid.uuid4().hex[:8]}"
        made.append((kind, n))
        return n

    yield name
    for kind, n in reversed(made):
        if kind == "volume":
            podman("volume", "rm", "-f", n, check=False)
        else:
            podman("rm", "-f", "-t", "0", n, check=False)


def run(image: str, name: str, *args: str) -> str:
    """Starts a container publishing the gRPC port on a free loopback port; returns host:port."""
    port = free_port()
    podman("run", "-d", "--name", name, "-p", f"127.0.0.1:{port}:50051", *args, image)
    address = f"127.0.0.1:{port}"
    wait_serving(address)
    return address


def test_the_image_serves_corrects_and_keeps_sessions_across_sigterm(image, names):
    volume = names("volume")
    podman("volume", "create", volume)
    first = names("server")
    address = run(image, first, "-v", f"{volume}:/data")

    rng = np.random.default_rng(0)
    obs, acts = rng.normal(size=(600, 4)).astype(np.float32), np.eye(2, dtype=np.float32)[rng.integers(0, 2, 600)]
    observed = np.where(rng.random(600) < 0.3, -1.0, 1.0).astype(np.float32)
    with rc.Client(address) as client:
        s = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(32,), seed=1)
        s.correct(obs, acts, observed)  # one training round, stored before the answer
        before = s.correct(obs, acts, observed, train=False)
    assert np.mean(before == 1.0) > 0.95, "DRC corrected the flips through the published port"

    # The process runs as the image's user and wrote the session to the volume.
    status = podman("exec", first, "cat", "/proc/1/status").stdout
    assert [line.split()[1] for line in status.splitlines() if line.startswith("Uid:")] == [UID]
    files = podman("exec", first, "ls", "/data/sessions").stdout.split()
    assert f"{s.id}.rcs" in files, files
    # The image's own HEALTHCHECK command succeeds inside the container.
    assert podman("healthcheck", "run", first, check=False).returncode == 0

    podman("stop", "-t", "30", first)  # SIGTERM (the image's STOPSIGNAL): drain, store, exit
    assert podman("inspect", "--format", "{{.State.ExitCode}}", first).stdout.strip() == "0"
    logs = podman("logs", first).stdout + podman("logs", first).stderr
    assert "sessions stored; stopped" in logs, logs[-2000:]

    second = names("server")
    address = run(image, second, "-v", f"{volume}:/data")
    with rc.Client(address) as client:
        again = client.get_session(s.id)
        assert again.stats().rounds == 1
        after = again.correct(obs, acts, observed, train=False)
    assert after.tobytes() == before.tobytes(), "bit-identical corrections after the restart"


def test_a_read_only_token_file_turns_auth_on(image, names, tmp_path):
    tokens = tmp_path / "tokens"
    tokens.write_text("# one per line\ncontainer-token\n")
    tokens.chmod(0o644)  # readable by uid 10001
    name = names("auth")
    address = run(
        image, name, "-v", f"{tokens}:/run/secrets/tokens:ro", "-e", "REWARD_CRITIC_AUTH_TOKEN_FILE=/run/secrets/tokens"
    )
    with rc.Client(address) as anonymous, pytest.raises(rc.Unauthenticated):
        anonymous.list_sessions()
    with rc.Client(address, token="container-token") as client:
        client.create_session(obs_dim=2, act_dim=1)
        assert len(client.list_sessions()) == 1
    with rc.Client(address, token="wrong") as intruder, pytest.raises(rc.Unauthenticated):
        intruder.list_sessions()
    # Health needs no token: the HEALTHCHECK still passes with auth on.
    assert podman("healthcheck", "run", name, check=False).returncode == 0
    # The mount is read-only inside the container.
    assert podman("exec", name, "sh", "-c", "echo x >> /run/secrets/tokens", check=False).returncode != 0


def test_image_size_is_reported_and_small(image):
    size = image_bytes(image)
    record(server_image_mb=round(size / 1e6, 1))
    # Debian minbase (180 MB here; the official slim image is ~75 MB) plus a ~20 MB stripped binary.
    assert size < 300e6, f"{size / 1e6:.0f} MB"
