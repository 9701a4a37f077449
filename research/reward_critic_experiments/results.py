"""The results file: one JSON record a line, appended as each run finishes.

Appending whole lines (flushed and fsynced) makes the file its own checkpoint: a session
that ends mid-run loses only the run in flight, and ``run`` skips every key already here.
A torn last line (a crash mid-write) is ignored when reading.
"""

from __future__ import annotations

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


def append(path: str | os.PathLike[str], record: dict[str, Any]) -> None:
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    # A torn line left by a crash must not swallow this record: start on a fresh line.
    needs_newline = False
    if p.exists() and p.stat().st_size > 0:
        with p.open("rb") as f:
            f.seek(-1, os.SEEK_END)
            needs_newline = f.read(1) != b"\n"
    with p.open("a") as f:
        f.write(("\n" if needs_newline else "") + json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())
