"""Gymnasium registration of the grid env (imports gymnasium only, not TorchRL)."""

from __future__ import annotations

import gymnasium

__all__ = ["ENV_ID", "MAX_EPISODE_STEPS", "register_envs"]

#: the gymnasium id of :class:`neural_samm.samdp.GridGymEnv`
ENV_ID = "neural_samm/Grid-v0"
#: the registered truncation horizon (GridGymEnv's own max_steps default)
MAX_EPISODE_STEPS = 100


def register_envs() -> None:
    """Register ``"neural_samm/Grid-v0"`` with gymnasium (idempotent), with
    ``max_episode_steps`` (:data:`MAX_EPISODE_STEPS`) so gymnasium's ``TimeLimit`` truncates
    and ``env.spec.max_episode_steps`` says so (``gym.make(ENV_ID, max_episode_steps=N)``
    changes it; the env's own ``max_steps`` is then off)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="neural_samm.samdp.gym_env:GridGymEnv",
                           max_episode_steps=MAX_EPISODE_STEPS, kwargs={"max_steps": None})
