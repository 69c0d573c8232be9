"""The demonstrations file: a ``torch.save`` of a dict of tensors, read with weights_only.

Format (version 1): the six fields of :data:`~neural_samm.data.DEMONSTRATION_FIELDS` as CPU
tensors, ``gamma`` (0-d float64) and ``version`` (0-d long), nothing else. No Python
object is pickled, so :func:`load_demonstrations` reads it with
``torch.load(..., weights_only=True)`` and refuses any file that holds more.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import Tensor

from ..atomic import atomic_write
from .demonstrations import DEMONSTRATION_FIELDS, Demonstrations

__all__ = ["load_demonstrations", "save_demonstrations"]

_FILE_VERSION = 1


def save_demonstrations(demos: Demonstrations, path: str | os.PathLike[str]) -> Path:
    """Write ``demos`` to ``path`` atomically; return the path.

    The file is a ``torch.save`` of a dict of CPU tensors: the fields of
    :data:`DEMONSTRATION_FIELDS`, ``gamma`` (0-d float64) and ``version`` (0-d long). It is
    written to a temporary file in the same directory that then replaces ``path``.
    """
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"expected Demonstrations, got {type(demos).__name__}")
    path = Path(path)
    payload = {n: getattr(demos, n).detach().cpu() for n in DEMONSTRATION_FIELDS}
    payload["gamma"] = torch.tensor(demos.gamma, dtype=torch.float64)
    payload["version"] = torch.tensor(_FILE_VERSION, dtype=torch.long)
    return atomic_write(path, lambda fh: torch.save(payload, fh), binary=True)


def load_demonstrations(path: str | os.PathLike[str], *,
                        device: torch.device | str | None = None) -> Demonstrations:
    """Read demonstrations written by :func:`save_demonstrations`.

    Loads with ``torch.load(..., weights_only=True)`` onto the CPU, then moves to ``device``
    if given.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a demonstrations file (not loadable with weights_only,
            not a dict, a missing or unknown field, a field that is not a tensor, an
            unsupported version) or its content fails :class:`Demonstrations` validation.
    """
    path = Path(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as e:  # foreign bytes: UnpicklingError, EOFError, UnicodeDecodeError, ...
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise ValueError(f"{path} is not a demonstrations file (refused by "
                         f"torch.load(weights_only=True)): {first}") from e
    if not isinstance(payload, dict):
        raise ValueError(f"{path} holds a {type(payload).__name__}, not a dict of tensors")
    expected = (*DEMONSTRATION_FIELDS, "gamma", "version")
    missing = [n for n in expected if n not in payload]
    if missing:
        raise ValueError(f"{path} lacks the field(s) {', '.join(missing)}")
    unknown = sorted(str(k) for k in payload if k not in expected)
    if unknown:
        raise ValueError(f"{path} holds unknown field(s) {', '.join(unknown)}")
    for n in expected:
        if not isinstance(payload[n], Tensor):
            raise ValueError(f"{path}: field {n} must be a tensor, "
                             f"got {type(payload[n]).__name__}")
    version = payload["version"]
    if version.numel() != 1 or int(version) != _FILE_VERSION:
        raise ValueError(f"{path}: field version is {version.tolist()}, this library reads "
                         f"version {_FILE_VERSION}")
    gamma = payload["gamma"]
    if gamma.numel() != 1 or not gamma.is_floating_point():
        raise ValueError(f"{path}: field gamma must be a 0-d floating tensor, got shape "
                         f"{tuple(gamma.shape)} of {gamma.dtype}")
    try:
        demos = Demonstrations(**{n: payload[n] for n in DEMONSTRATION_FIELDS},
                               gamma=float(gamma))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: {e}") from e
    return demos if device is None else demos.to(device)
