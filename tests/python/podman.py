"""Helpers for the tests that build and run the real images with podman (test_container.py,
test_compose.py). The base images come from deploy/base-images/build (no registry here);
deploy/podman/containers.conf sets the runtime and limits these machines need."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import time

import pytest

from conftest import REPO, server_bin

BASE_ARGS = {
    "RUST_IMAGE": "localhost/rust:1.95-bookworm",
    "RUNTIME_IMAGE": "localhost/debian:bookworm-slim",
    "PYTHON_IMAGE": "localhost/python:3.11-slim",
}
SERVER_IMAGE = "localhost/reward-critic:test"
# Facts measured while testing (build seconds, image bytes), kept with the run's artifacts.
REPORT = REPO / "target" / "test-artifacts" / "containers.json"


def env() -> dict[str, str]:
    return {**os.environ, "CONTAINERS_CONF": str(REPO / "deploy" / "podman" / "containers.conf"), "BUILDAH_FORMAT": "docker"}


def podman(*args: str, check: bool = True, timeout: float = 600, **kw) -> subprocess.CompletedProcess:
    if shutil.which("podman") is None:
        pytest.fail("podman is missing: scripts/test installs it (apt-get install podman runc mmdebstrap)")
    run = subprocess.run(["podman", *args], capture_output=True, text=True, env=env(), timeout=timeout, **kw)
    if check and run.returncode != 0:
        pytest.fail(f"podman {' '.join(args)} failed ({run.returncode}):\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}")
    return run


def record(**facts) -> None:
    REPORT.parent.mkdir(parents=True, exist_ok=True)
    old = json.loads(REPORT.read_text()) if REPORT.exists() else {}
    REPORT.write_text(json.dumps({**old, **facts}, indent=2))


def base_images() -> None:
    t = time.monotonic()
    run = subprocess.run([str(REPO / "deploy" / "base-images" / "build")], capture_output=True, text=True, env=env(), timeout=1800)
    if run.returncode != 0:
        pytest.fail(f"deploy/base-images/build failed:\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}")
    record(base_images_seconds=round(time.monotonic() - t, 1))


def build(dockerfile: str, tag: str, *build_args: str) -> None:
    t = time.monotonic()
    args = [f"--build-arg={k}={v}" for k, v in BASE_ARGS.items() if k in build_args]
    podman("build", "-f", dockerfile, "-t", tag, *args, str(REPO), timeout=3600)
    record(**{f"build_seconds[{tag}]": round(time.monotonic() - t, 1), f"image_bytes[{tag}]": image_bytes(tag)})


def image_bytes(tag: str) -> int:
    return int(podman("image", "inspect", "--format", "{{.Size}}", tag).stdout.strip())


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_serving(address: str, timeout: float = 60) -> None:
    """Health from the host, with the repository's own binary (--health-check)."""
    deadline = time.monotonic() + timeout
    while subprocess.run([server_bin(), "--health-check", "--listen", address], capture_output=True).returncode != 0:
        if time.monotonic() > deadline:
            pytest.fail(f"nothing SERVING at {address} after {timeout} s")
        time.sleep(0.2)
