"""Gymnasium face of the environment attacks (:mod:`.env_attacks`).

:class:`ObservationAttackWrapper` applies any :class:`~.env_attacks.EnvAttack` (the paper's
Uniform / RS / critic adversaries of Appendix B.2, the optimal adversary of Theorem 1, or
the continuous eps-ball and PGD attacks) to the observations of a gymnasium ``Env``, at
reset and at every step. The clean observation goes to ``info["clean_observation"]``; grid
attacks read the true state from ``info["state"]`` (``GridGymEnv`` provides it) and write
the shown state nu(s) to ``info["shown_state"]``.

Examples:
    >>> import gymnasium as gym
    >>> from neural_samm.adversaries import EpsBallAttack, ObservationAttackWrapper
    >>> env = ObservationAttackWrapper(gym.make("CartPole-v1"), EpsBallAttack(0.05, seed=0))
    >>> obs, info = env.reset(seed=0)
    >>> bool(abs(obs - info["clean_observation"]).max() <= 0.05)
    True
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from .env_attacks import EnvAttack

__all__ = ["ObservationAttackWrapper"]


class ObservationAttackWrapper(gym.Wrapper):
    """Show a gymnasium agent ``attack``'s perturbation of each observation.

    Observations keep their type, shape and dtype (a numpy array, or a Python/numpy int
    for index observations). Attacks run on torch tensors of the observation (a single
    unbatched observation ``[*obs]``; a Q-network must accept it and return ``[A]``).

    Args:
        env: the gymnasium environment.
        attack: an :class:`~.env_attacks.EnvAttack`.
        state_key: the ``info`` key holding the true state index (grid attacks). Without
            it, grid attacks recover the state from the clean observation.

    ``reset(seed=k)`` also reseeds the attack's generator with ``k`` (reproducible episodes).
    """

    def __init__(self, env: gym.Env, attack: EnvAttack, *, state_key: str = "state"):
        if not isinstance(attack, EnvAttack):
            raise ValueError(f"attack must be an EnvAttack (an adversary's env_attack), got "
                             f"{type(attack).__name__}")
        super().__init__(env)
        self.attack = attack
        self.state_key = state_key

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None and hasattr(self.attack, "generator"):
            self.attack.generator.manual_seed(int(seed))
        return self._perturb(obs, info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._perturb(obs, info)
        return obs, reward, terminated, truncated, info

    def _perturb(self, obs, info: dict):
        info = dict(info)
        clean = np.asarray(obs)
        state = None
        if self.attack.needs_state and self.state_key in info:
            state = torch.as_tensor(np.asarray(info[self.state_key]), dtype=torch.long)
        out = self.attack.perturb(torch.as_tensor(clean.copy()), state)
        obs_hat = out.observation.detach().cpu().numpy().astype(clean.dtype, copy=False)
        obs_hat = obs_hat.reshape(clean.shape)
        if np.isscalar(obs) or isinstance(obs, np.generic):
            obs_hat = type(obs)(obs_hat.item())
            info["clean_observation"] = obs
        else:
            info["clean_observation"] = clean.copy()
        if self.attack.is_grid:
            shown = out.shown_state.reshape(-1)
            info["shown_state"] = int(shown[0]) if shown.numel() == 1 else shown.numpy()
        return obs_hat, info
