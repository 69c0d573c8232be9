"""Whether a network still computes what it computed when a result was cached from it."""

from __future__ import annotations

import itertools

import torch
from torch import Tensor, nn

__all__ = ["ParameterSnapshot"]


class ParameterSnapshot:
    """A copy of a module's parameters, buffers and ``training`` flags, to tell whether the
    module has changed since.

    Compared value for value (``torch.equal``), not by the tensors' version counters: fused
    optimizers (``torch.optim.Adam(fused=True)``, what the DQN loop runs; measured on torch
    2.13, CPU) and writes through ``.data`` change parameters without bumping
    ``Tensor._version``, so a version-keyed cache would go stale. An equal snapshot means
    the same function for any module whose output depends only on its input, parameters,
    buffers and modes (not, e.g., dropout in training mode: such a module has to be called
    every time).

    Args:
        module: the module to copy.
    """

    def __init__(self, module: nn.Module):
        self.tensors = [t.detach().clone() for t in _state(module)]
        self.modes = _modes(module)

    def matches(self, module: nn.Module) -> bool:
        """True when every parameter and buffer of ``module`` equals the copy (same shape,
        dtype, device and values) and every submodule is in the same mode."""
        if _modes(module) != self.modes:
            return False
        now = _state(module)
        if len(now) != len(self.tensors):
            return False
        for a, b in zip(now, self.tensors, strict=True):
            if a.device != b.device or a.dtype != b.dtype or not torch.equal(a, b):
                return False
        return True


def _state(module: nn.Module) -> list[Tensor]:
    return list(itertools.chain(module.parameters(), module.buffers()))


def _modes(module: nn.Module) -> tuple[bool, ...]:
    return tuple(m.training for m in module.modules())
