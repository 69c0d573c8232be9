"""Objects from a config: the grid, its SA-MDP, features, true reward and adversary."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..adversaries import Adversary, make_adversary
from ..config import EnvConfig, ExperimentConfig
from ..features import FeatureMap, feature_table, make_features
from ..samdp import GridWorld, TabularSAMDP

__all__ = ["Problem", "build_problem", "grid_from_config"]


def grid_from_config(env: EnvConfig) -> GridWorld:
    """The :class:`GridWorld` of an ``env`` config section."""
    return GridWorld(rows=env.rows, cols=env.cols, goal=tuple(env.goal),
                     danger=tuple(tuple(d) for d in env.danger),
                     initial=tuple(tuple(i) for i in env.initial), slip=env.slip,
                     gamma=env.gamma, perturb_radius=env.perturb_radius,
                     perturb_goal=env.perturb_goal, terminal_goal=env.terminal_goal)


@dataclass(frozen=True)
class Problem:
    """Everything a job needs about the world.

    Attributes:
        grid: the spec.
        samdp: its tabular SA-MDP.
        feature_map: phi.
        features: ``[S, k]`` phi of every state.
        true_weights: ``[k]`` w*.
        true_reward: ``[S]`` R = phi w*.
        reward_on: ``"believed"`` or ``"true"``.
    """

    grid: GridWorld
    samdp: TabularSAMDP
    feature_map: FeatureMap
    features: Tensor
    true_weights: Tensor
    true_reward: Tensor
    reward_on: str

    def adversary(self, kind: str) -> Adversary:
        """The adversary of a config name on this grid."""
        return make_adversary(kind, grid=self.grid)


def build_problem(cfg: ExperimentConfig) -> Problem:
    """Build the world of an experiment config."""
    grid = grid_from_config(cfg.env)
    feature_map = make_features(cfg.features.kind, grid)
    phi = feature_table(feature_map, grid)
    w = torch.tensor(cfg.true_weights, dtype=torch.float64)
    if w.shape != (phi.shape[1],):
        raise ValueError(f"true_weights has {w.numel()} entries; features "
                         f"'{cfg.features.kind}' has {phi.shape[1]}")
    return Problem(grid=grid, samdp=grid.build(), feature_map=feature_map, features=phi,
                   true_weights=w, true_reward=phi @ w, reward_on=cfg.env.reward_on)
