"""Run the reward-critic server that the wheel carries, from Python.

    import reward_critic as rc
    with rc.serve() as client:          # a server on a free loopback port, a client on it
        session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2))

The wheel installs the ``reward-critic-server`` binary as a script (next to ``python`` in a
venv), as ruff and uv ship theirs; ``server_binary()`` finds it.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import sysconfig
import tempfile
import time
from collections.abc import Iterator
from typing import Any

import grpc

from .client import Client
from .errors import RewardCriticError

BINARY = "reward-critic-server"


def server_binary() -> str:
    """The path of the server binary: ``$REWARD_CRITIC_SERVER_BIN``, else the one this
    package installed (its environment's scripts folder, or the user scheme's), else PATH."""
    explicit = os.environ.get("REWARD_CRITIC_SERVER_BIN")
    if explicit:
        return explicit
    name = BINARY + (".exe" if sys.platform == "win32" else "")
    schemes = [sysconfig.get_path("scripts")]
    with contextlib.suppress(KeyError):
        schemes.append(sysconfig.get_path("scripts", scheme=sysconfig.get_preferred_scheme("user")))
    for folder in schemes:
        candidate = pathlib.Path(folder) / name
        if candidate.is_file():
            return str(candidate)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(
            f"{BINARY} not found: install the reward-critic wheel (it carries the server), "
            "build it with cargo, or set REWARD_CRITIC_SERVER_BIN"
        )
    return found


def _flag_args(flags: dict[str, Any]) -> list[str]:
    """``max_sessions=200`` -> ``--max-sessions 200``; ``True`` -> a bare flag; ``None``/``False`` -> omitted."""
    args: list[str] = []
    for key, value in flags.items():
        if value is None or value is False:
            continue
        args.append("--" + key.replace("_", "-"))
        if value is not True:
            args.append(str(value))
    return args


@contextlib.contextmanager
def serve(
    data_dir: str | os.PathLike[str] | None = None,
    port: int = 0,
    *,
    token: str | None = None,
    startup_timeout: float = 60.0,
    **flags: Any,
) -> Iterator[Client]:
    """Starts the bundled server on ``127.0.0.1:port`` (0: a free port), waits until its
    gRPC health is SERVING, yields a connected :class:`Client`, and on exit stops the server
    with SIGTERM (it drains calls and stores every session) and closes the client.

    ``data_dir=None`` keeps sessions in a temporary folder removed on exit. Other keyword
    arguments are server flags (``max_sessions=200``, ``auth_token_file="tokens"``; see
    ``reward-critic-server --help``); ``token`` is what the client sends when auth is on.
    The client's address is ``client.address``.
    """
    if "listen" in flags or "data_dir" in flags:
        raise TypeError("serve(): pass port= and data_dir=, not listen/data_dir flags")
    binary = server_binary()
    with contextlib.ExitStack() as stack:
        if data_dir is None:
            data_dir = stack.enter_context(tempfile.TemporaryDirectory(prefix="reward-critic-"))
        cmd = [binary, "--listen", f"127.0.0.1:{port}", "--data-dir", os.fspath(data_dir), *_flag_args(flags)]
        # The server logs to stderr; warnings and errors only, unless RUST_LOG says otherwise.
        env = {"RUST_LOG": "warn", **os.environ}
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, env=env, text=True)
        stack.callback(_stop, proc)
        address = _bound_address(proc, cmd)
        _wait_serving(address, proc, startup_timeout)
        client = stack.enter_context(Client(address, token=token))
        yield client


def _bound_address(proc: subprocess.Popen[str], cmd: list[str]) -> str:
    # The server's first stdout line is "listening on HOST:PORT" (the bound port when 0 was asked).
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.startswith("listening on "):
        code = proc.wait(timeout=10)
        raise RewardCriticError(f"{' '.join(cmd)} exited with {code} before listening (its stderr says why)")
    return line.split()[-1]


def _wait_serving(address: str, proc: subprocess.Popen[str], timeout: float) -> None:
    """Follows the server's gRPC health (Watch: the server pushes each change) until SERVING."""
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    deadline = time.monotonic() + timeout
    last = "no answer"
    with grpc.insecure_channel(address) as channel:
        health = health_pb2_grpc.HealthStub(channel)
        while time.monotonic() < deadline:
            try:
                for update in health.Watch(health_pb2.HealthCheckRequest(service=""), timeout=deadline - time.monotonic()):
                    if update.status == health_pb2.HealthCheckResponse.SERVING:
                        return
                    last = health_pb2.HealthCheckResponse.ServingStatus.Name(update.status)
            except grpc.RpcError as e:  # not answering yet, or the deadline
                last = str(e.code())
            if proc.poll() is not None:
                raise RewardCriticError(f"the server exited with {proc.returncode} while starting")
            time.sleep(0.05)
    raise RewardCriticError(f"the server at {address} was not SERVING after {timeout:.0f} s ({last})")


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.stdout is not None:
        proc.stdout.close()
