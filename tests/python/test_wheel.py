"""The wheel as a Python user gets it: built by ./scripts/wheel (maturin) with the server
binary inside, installed into a fresh venv with no cargo or rustc on PATH, and the README's
quickstart run as written."""

import os
import pathlib
import re
import shutil
import subprocess
import sys
import zipfile

import pytest

from conftest import REPO


def built_wheel() -> pathlib.Path:
    wheels = sorted((REPO / "target" / "wheels").glob("reward_critic-*.whl"))
    if len(wheels) != 1:
        pytest.fail(f"expected one wheel in target/wheels (./scripts/wheel builds it), found {wheels}")
    return wheels[0]


QUICKSTART = REPO / "examples" / "quickstart.py"


def readme_quickstart() -> str:
    text = (REPO / "README.md").read_text()
    m = re.search(r"<!-- quickstart -->\n```python\n(.*?)```", text, re.S)
    assert m, "README.md has no quickstart block"
    return m.group(1)


def test_the_readme_shows_the_quickstart_file_as_it_is():
    assert readme_quickstart() == QUICKSTART.read_text()


def test_the_wheel_carries_the_server_binary_and_not_the_experiments():
    wheel = built_wheel()
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        script = next(n for n in names if n.endswith(".data/scripts/reward-critic-server"))
        assert z.getinfo(script).external_attr >> 16 & 0o111, "the binary is executable"
    assert "reward_critic/__init__.py" in names and "reward_critic/_pb/reward_critic_pb2.py" in names
    assert not [n for n in names if "__pycache__" in n]
    # The research code is a package of its own (research/), not shipped to every user.
    assert not [n for n in names if "experiments" in n], [n for n in names if "experiments" in n]


def test_quickstart_runs_from_a_fresh_venv_without_cargo(tmp_path):
    wheel = built_wheel()
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    # PATH without the Rust toolchain: a Python user has no cargo.
    path = os.pathsep.join([str(venv / "bin")] + [d for d in os.environ["PATH"].split(os.pathsep) if not (pathlib.Path(d) / "cargo").exists()])
    assert shutil.which("cargo", path=path) is None and shutil.which("rustc", path=path) is None
    env = {k: v for k, v in os.environ.items() if not k.startswith(("CARGO", "RUSTUP", "REWARD_CRITIC_"))}
    env.update(PATH=path, VIRTUAL_ENV=str(venv))
    python = str(venv / "bin" / "python")
    subprocess.run([python, "-m", "pip", "install", "-q", "--disable-pip-version-check", str(wheel)], check=True, env=env, cwd=tmp_path)
    found = subprocess.run([python, "-c", "import reward_critic as rc; print(rc.server_binary())"], check=True, env=env, cwd=tmp_path, capture_output=True, text=True)
    binary = found.stdout.strip()
    assert binary == str(venv / "bin" / "reward-critic-server")

    run = subprocess.run([python, str(QUICKSTART)], env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    m = re.search(r"rewards right: (\d+)% observed, (\d+)% corrected", run.stdout)
    assert m, run.stdout
    observed, corrected = map(int, m.groups())
    assert observed < 80 and corrected >= 95, run.stdout
    # The README shows what it prints.
    shown = re.search(r"It prints [^\n]*:\n\n```text\n(.*?)\n```", (REPO / "README.md").read_text(), re.S)
    assert shown and shown.group(1) == run.stdout.strip(), (shown and shown.group(1), run.stdout)
    # rc.serve stopped its server on exit.
    assert subprocess.run(["pgrep", "-f", binary], capture_output=True).returncode == 1
