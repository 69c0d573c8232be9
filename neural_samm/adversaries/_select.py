"""Choosing a shown state of B(s) per state: the deterministic kernels of the greedy kinds
(goal-distance, critic, optimal) and their grid faces share these two helpers."""

from __future__ import annotations

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP

__all__ = ["choose", "first_best"]


def first_best(score: Tensor, mask: Tensor, *, largest: bool, tie_tol: float = 1e-12) -> Tensor:
    """``[S]``: per row, the first valid column whose score is best (within ``tie_tol``)."""
    inf = torch.finfo(score.dtype).max
    if largest:
        s = score.masked_fill(~mask, -inf)
        ok = s >= s.max(1, keepdim=True).values - tie_tol * (1 + s.abs())
    else:
        s = score.masked_fill(~mask, inf)
        ok = s <= s.min(1, keepdim=True).values + tie_tol * (1 + s.abs())
    return (ok & mask).to(torch.int8).argmax(1)


def choose(samdp: TabularSAMDP, j: Tensor) -> PerturbationKernel:
    """The deterministic kernel that shows ``perturb_set[s, j[s]]`` at s."""
    return PerturbationKernel.deterministic(samdp.perturb_set.gather(1, j.unsqueeze(1))[:, 0])
