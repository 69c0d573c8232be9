"""Adversaries that ignore the agent: none, uniform ("Uniform") and goal-distance ("RS")."""

from __future__ import annotations

import torch
from pydantic import Field
from torch import Tensor

from ..config.fields import Float
from ..samdp import GridWorld, PerturbationKernel
from ._select import choose, first_best
from .base import Adversary, AdversaryParams

__all__ = ["EpsParams", "GoalDistanceAdversary", "NoAdversary", "RandomAdversary"]

ALL_FACES = frozenset({"tabular", "grid", "continuous"})


class NoAdversary(Adversary):
    """No perturbation: every state is shown as itself (the clean MDP)."""

    name = "none"
    faces = ALL_FACES
    expert = "clean"
    summary = "no perturbation (the clean MDP)"

    def _attack(self, samdp, **_) -> PerturbationKernel:
        return PerturbationKernel.identity(samdp.num_states, device=samdp.device)

    def _grid_attack(self, grid, obs_mode, **_):
        from .env_attacks import NoAttack

        return NoAttack()

    def _continuous_attack(self, **_):
        from .env_attacks import NoAttack

        return NoAttack()


class EpsParams(AdversaryParams):
    """The radius of the L-inf ball of continuous observations."""

    eps: Float = Field(0.1, ge=0, json_schema_extra={"env": "continuous"},
                       description="L-inf radius in raw observation units (continuous "
                                   "observations only, e.g. CartPole)")


class RandomAdversary(Adversary):
    """Uniform over B(s): the paper's "Uniform"/random perturbation (Appendix B.2, item 1).

    On a grid environment it samples nu(s) ~ Uniform(B(s)) at every step; on continuous
    observations it adds uniform noise in the L-inf ball of radius ``eps``.
    """

    name = "uniform"
    Params = EpsParams
    faces = ALL_FACES
    summary = "uniform over B(s); uniform noise in the eps-ball on continuous observations"

    def _attack(self, samdp, **_) -> PerturbationKernel:
        mask = samdp.perturb_mask.to(torch.float64)
        return PerturbationKernel(samdp.perturb_set, mask / mask.sum(1, keepdim=True))

    def _grid_attack(self, grid, obs_mode, *, q_network, kernel, seed):
        from .env_attacks import UniformSetAttack

        return UniformSetAttack(grid, obs_mode, seed=seed)

    def _continuous_attack(self, *, q_network, low, high, seed):
        from .ball_attacks import EpsBallAttack

        return EpsBallAttack(self.params.eps, low, high, seed=seed)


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
    summary = "the state of B(s) farthest from the goal (the paper's RS adversary)"

    def __init__(self, coords: Tensor, goal: Tensor):
        super().__init__()
        self.coords = torch.as_tensor(coords, dtype=torch.float64)
        self.goal = torch.as_tensor(goal, dtype=torch.float64)
        if self.coords.dim() != 2 or self.goal.shape != self.coords.shape[1:]:
            raise ValueError(f"coords must be [S, d] and goal [d]; got "
                             f"{tuple(self.coords.shape)} and {tuple(self.goal.shape)}")

    @classmethod
    def from_grid(cls, grid: GridWorld) -> GoalDistanceAdversary:
        return cls(grid.coords(), torch.tensor(grid.goal, dtype=torch.float64))

    @classmethod
    def build(cls, *, grid: GridWorld | None = None, **params) -> GoalDistanceAdversary:
        cls.Params(**params)  # no keys: refuses any
        if grid is None:
            raise ValueError("the 'rs' (goal-distance) adversary needs the grid (goal, "
                             "coordinates)")
        return cls.from_grid(grid)

    def _attack(self, samdp, **_) -> PerturbationKernel:
        if self.coords.shape[0] != samdp.num_states:
            raise ValueError(f"GoalDistanceAdversary has coordinates for {self.coords.shape[0]}"
                             f" states, the SA-MDP has {samdp.num_states}")
        dist = (self.coords.to(samdp.device) - self.goal.to(samdp.device)).abs().sum(1)
        j = first_best(dist[samdp.perturb_set], samdp.perturb_mask, largest=True)
        return choose(samdp, j)

    def __repr__(self) -> str:
        return f"GoalDistanceAdversary(goal={self.goal.tolist()})"
