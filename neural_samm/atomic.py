"""Atomic file writes: a temp file in the same folder, fsync, then ``os.replace``.

Readers never see a partial file; on any error the temp file is removed. One place for the
whole library (configs, demonstrations, run-directory JSON).
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = ["TEMP_GLOB", "atomic_write", "is_temp_name"]

#: the names of atomic_write's temporary files (``.NAME.<random>.tmp`` beside ``NAME``),
#: which a SIGKILL mid-write can leave behind
TEMP_GLOB = ".*.tmp"
_TEMP_NAME = re.compile(r"\..+\.tmp")


def is_temp_name(name: str) -> bool:
    """Whether ``name`` is one of :func:`atomic_write`'s temporary files (:data:`TEMP_GLOB`)."""
    return _TEMP_NAME.fullmatch(name) is not None


def atomic_write(path: str | os.PathLike, write: Callable[[IO], None], *,
                 binary: bool = False) -> Path:
    """Call ``write(file)`` on a temp file next to ``path``, then rename it over ``path``.

    Missing parent folders are created; an existing file's permissions are kept (new files
    get 0o644).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        mode = stat.S_IMODE(os.stat(path).st_mode)
    except FileNotFoundError:
        mode = 0o644
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else
                                                        {"encoding": "utf-8"})) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path
