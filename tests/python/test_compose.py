"""deploy/compose.yaml for real: podman-compose builds and starts the server and the example
trainer; the trainer's rewards reach the server and come back corrected; everything is torn
down after. Needs podman and podman-compose (a test dependency), like test_container.py."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import uuid

import pytest

import reward_critic as rc
from conftest import REPO
from podman import BASE_ARGS, base_images, env, free_port, podman, record, wait_serving


def compose(project: str, extra_env: dict[str, str], *args: str, timeout: float = 3600) -> subprocess.CompletedProcess:
    exe = shutil.which("podman-compose", path=os.path.dirname(sys.executable)) or shutil.which("podman-compose")
    if exe is None:
        pytest.fail("podman-compose is missing: it is a test dependency of clients/python")
    cmd = [exe, "-p", project, "-f", str(REPO / "deploy" / "compose.yaml"), *args]
    return subprocess.run(cmd, capture_output=True, text=True, env={**env(), **extra_env}, timeout=timeout)


def test_compose_runs_the_server_and_the_trainer(tmp_path, server_image):
    # server_image built deploy/Dockerfile first: podman-compose builds its two images in
    # parallel, and from a cold cache both would compile the server at once on 2 cores.
    base_images()
    tokens = tmp_path / "tokens.txt"
    tokens.write_text("compose-token\n")
    tokens.chmod(0o644)
    project = f"rc-compose-{uuid.uuid4().hex[:8]}"
    port = free_port()
    settings = {
        **BASE_ARGS,
        "RC_TOKENS_FILE": str(tokens),
        "RC_GRPC_PORT": str(port),
        "RC_METRICS_PORT": str(free_port()),
    }
    try:
        up = compose(project, settings, "up", "-d", "--build")
        assert up.returncode == 0, up.stdout[-3000:] + up.stderr[-3000:]
        trainer = f"{project}_trainer_1"
        # The trainer runs its iterations and exits; its exit code is the test's first fact.
        code = podman("wait", trainer, timeout=900).stdout.strip()
        logs = podman("logs", trainer)
        out = logs.stdout + logs.stderr
        assert code == "0", out[-3000:]
        m = re.search(r"trainer done: session (\S+) rounds (\d+) samples (\d+) right observed ([\d.]+) corrected ([\d.]+) final true return (\d+)", out)
        assert m, out[-3000:]
        session_id, rounds, samples = m.group(1), int(m.group(2)), int(m.group(3))
        observed, corrected, final = float(m.group(4)), float(m.group(5)), int(m.group(6))
        record(compose_trainer=dict(rounds=rounds, samples=samples, right_observed=observed, right_corrected=corrected, final_true_return=final))
        assert rounds >= 5 and observed < 0.8 and corrected > 0.95, out[-2000:]
        # The server (still up) holds the trainer's session: its samples reached it.
        address = f"127.0.0.1:{port}"
        wait_serving(address)
        with rc.Client(address, token="compose-token") as client:
            st = client.get_session(session_id).stats()
            assert st.samples_seen == samples and st.rounds == rounds
    finally:
        down = compose(project, settings, "down", "-v", timeout=300)
        assert down.returncode == 0, down.stderr[-2000:]
    left = podman("ps", "-a", "--filter", f"name={project}", "--format", "{{.Names}}").stdout.split()
    assert left == [], left
    volumes = podman("volume", "ls", "--format", "{{.Name}}").stdout.split()
    assert not [v for v in volumes if v.startswith(project)], volumes
