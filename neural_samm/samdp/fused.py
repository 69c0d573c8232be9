"""Fused sweeps for large tabular problems: the successor-form backups compiled into one loop.

Why: a backup ``r + gamma * sum_k w[s, k] v[succ[s, k]]`` in eager torch is a gather, a
multiply, a sum and an add, each writing an ``[S, K]`` or ``[S]`` temporary; at 10^6 states
that is ~5x the memory traffic the backup needs (w, succ and r read once, V written once),
and the tabular solvers spend nearly all their time in these sweeps (issue 15: policy
evaluation and the optimal adversary at 10^6 states ran at 0.13-0.16 of the machine's memory
bandwidth). ``torch.compile`` (Inductor's C++ backend on CPU) turns each backup into one
loop over states with no temporaries. TorchRL and torch offer no fused gather-reduce for
this, so the two backups are written here as plain torch functions and compiled.

What is fused: :func:`backup` (policy evaluation, and the optimal adversary's evaluation
sweeps with the adversary held fixed) and :func:`min_backup` (the optimal adversary's full
backup, Eq. 6: the minimum over B(s) and the minimising entry). The same arithmetic as the
eager path; the compiled loop may sum the K products in another order, so values agree to
rounding (~1e-16 relative per sweep), not bitwise (``tests/test_fused.py``).

When: on CPU problems of at least :data:`FUSED_MIN_STATES` states, when ``torch.compile``
works here (a C++ compiler is needed). The first call in a process compiles (a few seconds;
Inductor caches the result on disk, so later processes load it). If compiling fails, the
eager path runs and one warning says why. Each problem size gets its own loop, compiled for
its static shapes (a dynamic-shape loop ran 9x slower at 10^6 states); past torch's limit of
compiled variants per function (``torch._dynamo.config.cache_size_limit``, 8) torch runs the
function eagerly. ``NEURAL_SAMM_FUSED=0``
in the environment turns fusion off, ``=1`` forces it at every size (for tests); unset or
``auto``: by size.
"""

from __future__ import annotations

import os
import warnings

import torch
from torch import Tensor

__all__ = ["FUSED_MIN_STATES", "backup", "fused_enabled", "min_backup"]

#: smallest problem whose sweeps are compiled: loading the compiled loops costs a process
#: ~4-5 s even from Inductor's disk cache (the first compilation ~12 s), about what fusion
#: saves on an optimal-adversary solve of this size (benchmarks/tabular_scaling.py)
FUSED_MIN_STATES = 500_000

_compiled: dict[str, object] = {}
_failed: list[str] = []


def _backup(w: Tensor, succ: Tensor, v: Tensor, r: Tensor, gamma: Tensor) -> Tensor:
    return r + gamma * (w * v[succ]).sum(1)


def _min_backup(W: Tensor, succ: Tensor, v: Tensor, r_pen: Tensor, gamma: Tensor
                ) -> tuple[Tensor, Tensor]:
    total = r_pen + gamma * (W * v[succ].unsqueeze(1)).sum(2)  # [S, J]
    return total.min(1)


def fused_enabled(num_states: int, device: torch.device) -> bool:
    """Whether sweeps of a problem of ``num_states`` states on ``device`` are compiled."""
    mode = os.environ.get("NEURAL_SAMM_FUSED", "auto").strip().lower()
    if mode in ("0", "false", "off", "no") or _failed or device.type != "cpu":
        return False
    if mode in ("1", "true", "on", "yes"):
        return True
    return num_states >= FUSED_MIN_STATES


def _run(name: str, fn, *args):
    compiled = _compiled.get(name)
    if compiled is None:
        compiled = _compiled[name] = torch.compile(fn, dynamic=False, fullgraph=True)
    try:
        return compiled(*args)
    except Exception as exc:
        if not _failed:
            warnings.warn(f"neural_samm.samdp.fused: torch.compile failed "
                          f"({type(exc).__name__}: {str(exc).splitlines()[0][:200]}); the "
                          "tabular sweeps run eagerly (NEURAL_SAMM_FUSED=0 silences this)",
                          RuntimeWarning, stacklevel=3)
        _failed.append(name)
        return fn(*args)


def backup(w: Tensor, succ: Tensor, v: Tensor, r: Tensor, gamma: float) -> Tensor:
    """``[S]`` r + gamma * sum_k w[s, k] v[succ[s, k]], compiled (module docs)."""
    g = torch.tensor(gamma, dtype=v.dtype, device=v.device)
    if _failed:
        return _backup(w, succ, v, r, g)
    return _run("backup", _backup, w, succ, v, r, g)


def min_backup(W: Tensor, succ: Tensor, v: Tensor, r_pen: Tensor, gamma: float
               ) -> tuple[Tensor, Tensor]:
    """``(values [S], argmin [S])`` of r_pen[s, j] + gamma * sum_k W[s, j, k] v[succ[s, k]]
    minimised over j, compiled (module docs)."""
    g = torch.tensor(gamma, dtype=v.dtype, device=v.device)
    if _failed:
        return _min_backup(W, succ, v, r_pen, g)
    return _run("min_backup", _min_backup, W, succ, v, r_pen, g)
