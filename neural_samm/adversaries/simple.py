"""Adversaries that ignore the agent: none, uniform ("Uniform") and goal-distance ("RS")."""

from __future__ import annotations

import torch
from torch import Tensor

from ..samdp import GridWorld, PerturbationKernel, TabularSAMDP
from .base import Adversary

__all__ = ["GoalDistanceAdversary", "NoAdversary", "RandomAdversary"]


class NoAdversary(Adversary):
    """No perturbation: every state is shown as itself (the clean MDP)."""

    name = "none"

    def _attack(self, samdp, **_) -> PerturbationKernel:
        return PerturbationKernel.identity(samdp.num_states, device=samdp.device)


class RandomAdversary(Adversary):
    """Uniform over B(s): the paper's "Uniform"/random perturbation (Appendix B.2, item 1)."""

    name = "uniform"

    def _attack(self, samdp, **_) -> PerturbationKernel:
        mask = samdp.perturb_mask.to(torch.float64)
        return PerturbationKernel(samdp.perturb_set, mask / mask.sum(1, keepdim=True))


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


class GoalDistanceAdversary(Adversary):
    """Shows the state of B(s) farthest from the goal in Manhattan distance.

    This is the paper's "RS adversary" (Appendix B.2, item 2: argmax over B(s) of
    Cost(s', g) - Cost(s, g) with Cost the Manhattan distance); it shares only the acronym
    with Zhang et al.'s Robust-Sarsa attack. Ties go to the first entry of B(s), which for
    grids is s itself (no perturbation unless it helps the adversary).

    Args:
        coords: ``[S, 2]`` coordinates of every state.
        goal: ``[2]`` coordinates of the goal.
    """

    name = "rs"

    def __init__(self, coords: Tensor, goal: Tensor):
        self.coords = torch.as_tensor(coords, dtype=torch.float64)
        self.goal = torch.as_tensor(goal, dtype=torch.float64)
        if self.coords.dim() != 2 or self.goal.shape != self.coords.shape[1:]:
            raise ValueError(f"coords must be [S, d] and goal [d]; got "
                             f"{tuple(self.coords.shape)} and {tuple(self.goal.shape)}")

    @classmethod
    def from_grid(cls, grid: GridWorld) -> GoalDistanceAdversary:
        return cls(grid.coords(), torch.tensor(grid.goal, dtype=torch.float64))

    def _attack(self, samdp, **_) -> PerturbationKernel:
        if self.coords.shape[0] != samdp.num_states:
            raise ValueError(f"GoalDistanceAdversary has coordinates for {self.coords.shape[0]}"
                             f" states, the SA-MDP has {samdp.num_states}")
        dist = (self.coords.to(samdp.device) - self.goal.to(samdp.device)).abs().sum(1)
        j = first_best(dist[samdp.perturb_set], samdp.perturb_mask, largest=True)
        return choose(samdp, j)

    def __repr__(self) -> str:
        return f"GoalDistanceAdversary(goal={self.goal.tolist()})"
