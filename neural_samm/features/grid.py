"""Handcrafted grid features: the paper's five (Section 5.1) and one-hot."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..samdp import GridWorld
from .base import FeatureMap

__all__ = ["PAPER_FEATURE_NAMES", "OneHotFeatures", "PaperGridFeatures"]

PAPER_FEATURE_NAMES = ("goal_reached", "horizontal_direction", "vertical_direction",
                       "danger_zone", "near_boundary")


class PaperGridFeatures(FeatureMap):
    """The paper's five grid features (Section 5.1, Tables 1a and 4), on ``coords`` obs.

    For an observed cell (r, c) with goal (g_r, g_c) on an R x C grid:

    - ``goal_reached``: 1 at the goal, else 0;
    - ``horizontal_direction``: 1 - |c - g_c| / (C - 1), closeness to the goal's column;
    - ``vertical_direction``: 1 - |r - g_r| / (R - 1), closeness to the goal's row;
    - ``danger_zone``: 1 on a danger cell, else 0;
    - ``near_boundary``: 1 on the outer ring of cells, else 0.

    The paper names the features but not their formulas; these are this library's choice
    (documented in ``docs/paper_grid.md``). All lie in [0, 1].

    Lipschitz bound (L2 on cell coordinates, over the grid's cells): each indicator
    changes by at most 1 between distinct cells (distance >= 1) and the direction
    features by at most 1/(C-1) and 1/(R-1) per unit, so
    L <= sqrt(3 + 1/(C-1)^2 + 1/(R-1)^2).
    """

    obs_mode = "coords"

    def __init__(self, grid: GridWorld):
        super().__init__(PAPER_FEATURE_NAMES)
        self.rows, self.cols = grid.rows, grid.cols
        self.register_buffer("goal", torch.tensor(grid.goal, dtype=torch.float32))
        danger = torch.zeros(grid.rows, grid.cols)
        for r, c in grid.danger:
            danger[r, c] = 1.0
        self.register_buffer("danger", danger)

    def forward(self, obs: Tensor) -> Tensor:
        if obs.shape[-1] != 2:
            raise ValueError(f"PaperGridFeatures reads coords [..., 2]; got {tuple(obs.shape)}")
        obs = obs.to(self.goal.dtype)
        rc = obs.round().long()
        r = rc[..., 0].clamp(0, self.rows - 1)
        c = rc[..., 1].clamp(0, self.cols - 1)
        at_goal = ((rc[..., 0] == self.goal[0].long()) & (rc[..., 1] == self.goal[1].long()))
        horiz = 1 - (obs[..., 1] - self.goal[1]).abs() / max(self.cols - 1, 1)
        vert = 1 - (obs[..., 0] - self.goal[0]).abs() / max(self.rows - 1, 1)
        danger = self.danger[r, c]
        ring = (r == 0) | (c == 0) | (r == self.rows - 1) | (c == self.cols - 1)
        feats = torch.stack([at_goal.to(obs.dtype), horiz.clamp(0, 1), vert.clamp(0, 1),
                             danger, ring.to(obs.dtype)], -1)
        return feats

    def lipschitz_bound(self) -> float:
        return math.sqrt(3 + 1 / max(self.cols - 1, 1) ** 2 + 1 / max(self.rows - 1, 1) ** 2)


class OneHotFeatures(FeatureMap):
    """One indicator per cell, on ``coords`` obs: phi(s) = e_s (k = rows * cols).

    Any two distinct cells are at L2 distance >= 1 and their features at distance sqrt(2),
    so L = sqrt(2) over the grid's cells.
    """

    obs_mode = "coords"

    def __init__(self, grid: GridWorld):
        super().__init__(tuple(f"cell_{r}_{c}" for r in range(grid.rows)
                               for c in range(grid.cols)))
        self.rows, self.cols = grid.rows, grid.cols

    def forward(self, obs: Tensor) -> Tensor:
        if obs.shape[-1] != 2:
            raise ValueError(f"OneHotFeatures reads coords [..., 2]; got {tuple(obs.shape)}")
        rc = obs.round().long()
        r = rc[..., 0].clamp(0, self.rows - 1)
        c = rc[..., 1].clamp(0, self.cols - 1)
        return torch.nn.functional.one_hot(r * self.cols + c, self.dim).to(
            obs.dtype if obs.is_floating_point() else torch.float32)

    def lipschitz_bound(self) -> float:
        return math.sqrt(2)
