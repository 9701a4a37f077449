"""The results file: one JSON record a line, appended as each run finishes.

Appending whole lines (flushed and fsynced) makes the file its own checkpoint: a session
that ends mid-run loses only the run in flight, and ``run`` skips every key already here.
A torn last line (a crash mid-write) is ignored when reading.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import pathlib
from collections.abc import Iterator
from typing import Any


def load(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Every complete record of ``path`` (none if it does not exist)."""
    p = pathlib.Path(path)
    if not p.exists():
        return []
    return list(_records(p))


def _records(p: pathlib.Path) -> Iterator[dict[str, Any]]:
    for line in p.read_text().splitlines():
        if not line.strip():
            continue
        try:
            yield json.loads(line)
        except json.JSONDecodeError:
            continue  # a line torn by a crash mid-write


def done_keys(path: str | os.PathLike[str]) -> set[str]:
    return {r["key"] for r in load(path)}


def claim(claims: str | os.PathLike[str], key: str) -> bool:
    """Takes run ``key`` for this process among the lanes that share the ``claims``
    directory: True for the first to ask (a directory is made atomically), False after."""
    try:
        os.mkdir(os.path.join(claims, key))
    except FileExistsError:
        return False
    except FileNotFoundError:
        raise RuntimeError(f"the lanes' claims directory {claims} is gone: the grid was stopped") from None
    return True


def release(claims: str | os.PathLike[str], key: str) -> None:
    """Gives a claimed run back (it failed: a lane that starts later may retry it)."""
    with contextlib.suppress(FileNotFoundError):
        os.rmdir(os.path.join(claims, key))


def append(path: str | os.PathLike[str], record: dict[str, Any]) -> None:
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    # A torn line left by a crash must not swallow this record: start on a fresh line.
    needs_newline = False
    with p.open("a+b") as f:
        # Lanes may share a file: one append at a time, so that long lines never interleave.
        fcntl.flock(f, fcntl.LOCK_EX)
        f.seek(0, os.SEEK_END)
        if f.tell() > 0:
            f.seek(-1, os.SEEK_END)
            needs_newline = f.read(1) != b"\n"
        f.write((("\n" if needs_newline else "") + json.dumps(record) + "\n").encode())
        f.flush()
        os.fsync(f.fileno())
