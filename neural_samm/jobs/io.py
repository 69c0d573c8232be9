"""Atomic writes of run-directory files."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from ..atomic import atomic_write

__all__ = ["atomic_write_text", "write_json"]


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (see :mod:`neural_samm.atomic`)."""
    return atomic_write(path, lambda fh: fh.write(text))


def _finite(value):
    """JSON has no NaN/Infinity: write them as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def append_json_line(path: str | os.PathLike, data) -> None:
    """Append ``data`` as one JSON line to ``path`` (non-finite floats become null) and
    flush it to disk, so a line survives the process being killed."""
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(_finite(data)) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def write_json(path: str | os.PathLike, data) -> Path:
    """Atomically write ``data`` as indented JSON (non-finite floats become null)."""
    return atomic_write_text(path, json.dumps(_finite(data), indent=2, sort_keys=False) + "\n")
