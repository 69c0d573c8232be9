"""Gymnasium registration of the grid env (imports gymnasium only, not TorchRL)."""

from __future__ import annotations

import gymnasium

__all__ = ["ENV_ID", "register_envs"]

#: the gymnasium id of :class:`neural_samm.samdp.GridGymEnv`
ENV_ID = "neural_samm/Grid-v0"


def register_envs() -> None:
    """Register ``"neural_samm/Grid-v0"`` with gymnasium (idempotent)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="neural_samm.samdp.gym_env:GridGymEnv")
