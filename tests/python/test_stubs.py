"""The shipped gRPC stubs match proto/."""

import subprocess
import sys

from conftest import REPO


def test_stubs_match_proto():
    result = subprocess.run([sys.executable, str(REPO / "clients/python/tools/gen_stubs.py"), "--check"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
