"""TorchScript for the few per-step functions where Python's dispatch outweighs the work.

Why TorchScript although torch 2.13 deprecates ``torch.jit.script``: a one-environment
DQN trained under PGD runs the attack once per frame on a single observation, where
each of its ~60 tensor operations costs a few microseconds of Python and dispatcher
overhead against well under a microsecond of arithmetic. On the CPU, where TorchScript's
fuser is off, its interpreter runs the same ATen kernels with the same arguments (so the
same bits; the tests compare the scripted and the plain-Python function; other devices run
the Python function, :meth:`_Scripted.on`), without Python between them and without a C++
toolchain, which ``torch.compile`` on the CPU needs (and its first call costs tens of
seconds, more than the runs it would speed up). Where scripting fails (a torch without
TorchScript) the plain function runs instead: the same operations, only slower.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import torch

__all__ = ["scripted"]


class _Scripted:
    """``fn``, compiled by ``torch.jit.script`` on the first call (not at import)."""

    def __init__(self, fn: Callable):
        self.python = fn
        self._compiled: Callable | None = None

    @property
    def compiled(self) -> Callable:
        """The TorchScript function, or the Python one where scripting failed."""
        if self._compiled is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                try:
                    self._compiled = torch.jit.script(self.python)
                except Exception:  # any failure: run the same operations in Python
                    self._compiled = self.python
        return self._compiled

    def __call__(self, *args):
        return self.compiled(*args)

    def on(self, device: torch.device) -> Callable:
        """What runs for tensors on ``device``: the TorchScript function on the CPU, the
        Python one elsewhere (on CUDA, TorchScript's fuser would write its own kernels for
        chains of element-wise operations, which need not round as the eager ones do; and a
        GPU's launches, not Python, bound small work there)."""
        return self.compiled if device.type == "cpu" else self.python


def scripted(fn: Callable) -> _Scripted:
    """``fn`` scripted lazily; ``.python`` is the plain function, ``.compiled`` what runs."""
    return _Scripted(fn)
