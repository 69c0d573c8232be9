"""Self-supervised pretraining of learned encoders (the paper's future work, Section 5.2).

Two objectives on observations (from demonstrations and exploration), each trained with
Adam on small auxiliary heads that are thrown away afterwards:

- ``autoencoder``: a decoder reconstructs the observation from phi(obs) (squared error).
  The features must keep what tells observations apart.
- ``dynamics``: a forward model predicts phi(obs') from (phi(obs), a) and an inverse model
  predicts a from (phi(obs), phi(obs')) (squared error + cross-entropy). The features must
  keep what the agent's actions change, and the inverse term stops them from collapsing.

Both leave the encoder's interface alone: features stay in [0, 1] (sigmoid head).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .base import FeatureMap

__all__ = ["PRETRAIN_OBJECTIVES", "PretrainResult", "pretrain"]

PRETRAIN_OBJECTIVES = ("none", "autoencoder", "dynamics")


@dataclass(frozen=True)
class PretrainResult:
    """Losses of a pretraining run: ``losses [steps]`` and the objective's name."""

    objective: str
    losses: Tensor


def _mlp(n_in: int, n_out: int, hidden: int = 64) -> nn.Module:
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, n_out))


def pretrain(encoder: FeatureMap, objective: str, obs: Tensor, *, next_obs: Tensor | None = None,
             actions: Tensor | None = None, num_actions: int = 4, steps: int = 300,
             lr: float = 3e-3, batch_size: int = 256, seed: int = 0) -> PretrainResult:
    """Pretrain ``encoder`` in place on observations.

    Args:
        encoder: the learned :class:`FeatureMap` (its parameters are updated).
        objective: ``none``, ``autoencoder`` or ``dynamics``.
        obs: ``[N, *obs_shape]`` observations (float).
        next_obs: ``[N, *obs_shape]`` the observations after ``actions`` (``dynamics``).
        actions: ``[N]`` long (``dynamics``).
        num_actions: size of the action set (``dynamics``).
        steps, lr, batch_size, seed: Adam steps, learning rate, minibatch, seed.

    Returns:
        :class:`PretrainResult` with the loss of every step.
    """
    if objective not in PRETRAIN_OBJECTIVES:
        raise ValueError(f"pretrain objective must be one of {', '.join(PRETRAIN_OBJECTIVES)};"
                         f" got {objective!r}")
    if objective == "none":
        return PretrainResult(objective, torch.zeros(0))
    obs = obs.float()
    n = obs.shape[0]
    if n == 0:
        raise ValueError("pretrain needs at least one observation")
    k = encoder.dim
    obs_flat_dim = int(obs[0].numel())
    gen = torch.Generator().manual_seed(int(seed))
    with torch.random.fork_rng():
        torch.manual_seed(int(seed))
        if objective == "autoencoder":
            heads = nn.ModuleDict({"decoder": _mlp(k, obs_flat_dim)})
        else:
            if next_obs is None or actions is None:
                raise ValueError("the dynamics objective needs next_obs and actions")
            if next_obs.shape != obs.shape or actions.shape != (n,):
                raise ValueError(f"next_obs must be {tuple(obs.shape)} and actions [{n}]; got "
                                 f"{tuple(next_obs.shape)} and {tuple(actions.shape)}")
            next_obs = next_obs.float()
            heads = nn.ModuleDict({"forward_model": _mlp(k + num_actions, k),
                                   "inverse_model": _mlp(2 * k, num_actions)})
    params = [p for p in encoder.parameters() if p.requires_grad]
    if not params:
        raise ValueError("the encoder has no trainable parameters (frozen?)")
    opt = torch.optim.Adam([*params, *heads.parameters()], lr=lr)
    losses = torch.empty(steps)
    encoder.train()
    for step in range(steps):
        idx = torch.randint(n, (min(batch_size, n),), generator=gen)
        z = encoder(obs[idx])
        if objective == "autoencoder":
            target = obs[idx].reshape(len(idx), -1)
            loss = (heads["decoder"](z) - target).pow(2).mean()
        else:
            z_next = encoder(next_obs[idx])
            a = actions[idx].long()
            one_hot = nn.functional.one_hot(a, num_actions).float()
            pred = torch.sigmoid(heads["forward_model"](torch.cat([z, one_hot], -1)))
            loss = (pred - z_next.detach()).pow(2).mean() + nn.functional.cross_entropy(
                heads["inverse_model"](torch.cat([z, z_next], -1)), a)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses[step] = loss.item()
    encoder.eval()
    return PretrainResult(objective, losses)
