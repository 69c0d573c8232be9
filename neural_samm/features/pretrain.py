"""Self-supervised pretraining of learned encoders (the paper's future work, Section 5.2).

Two objectives on observations (from demonstrations and exploration), each trained with
Adam on small auxiliary heads that are thrown away afterwards:

- ``autoencoder``: a decoder reconstructs the observation from phi(obs) (squared error).
  The features must keep what tells observations apart.
- ``dynamics``: a forward model predicts phi(obs') from (phi(obs), a) and an inverse model
  predicts a from (phi(obs), phi(obs')) (squared error + cross-entropy). The features must
  keep what the agent's actions change, and the inverse term stops them from collapsing.

- ``neighbourhood`` (``image`` observations: channel 0 the agent, the others static maps
  such as goal, danger and object colours): a decoder reconstructs the static channels,
  plus an "inside the grid" mask, in the (2r + 1) x (2r + 1) window centred on the agent
  (zero outside the grid; :func:`neighbourhood_targets`). The features must describe what
  surrounds the agent, e.g. a danger cell underfoot, a wall, an object within r cells.
- ``presence`` (``image`` observations): a decoder predicts, for every static channel and
  the inside mask and every radius k = 0..r, the largest value of that channel within
  Chebyshev distance k of the agent (:func:`presence_targets`): "is there a goal / danger
  cell / wall-free ring / object of colour c within k cells". A multi-scale summary of the
  same window. Caveat: an objectworld's reward is defined by exactly such Chebyshev-radius
  indicators, so this objective's inductive bias matches that testbed's reward family.

All leave the encoder's interface alone: features stay in [0, 1] (sigmoid head).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from ..devices import module_device
from ..rng import isolated, resolve
from .base import FeatureMap

__all__ = ["PRETRAIN_OBJECTIVES", "PretrainResult", "neighbourhood_targets", "presence_targets",
           "pretrain"]

PRETRAIN_OBJECTIVES = ("none", "autoencoder", "dynamics", "neighbourhood", "presence")
#: Default window radius r of the ``neighbourhood`` objective.
NEIGHBOURHOOD_RADIUS = 3


def neighbourhood_targets(images: Tensor, radius: int = NEIGHBOURHOOD_RADIUS) -> Tensor:
    """``[N, C * (2r + 1)^2]`` the static channels around the agent of each image.

    Args:
        images: ``[N, C, rows, cols]`` with the agent one-hot in channel 0 (its argmax
            is the agent's cell) and static maps in channels 1..C-1.
        radius: r >= 0.

    Returns:
        For each image, channels 1..C-1 and a ones ("inside the grid") channel, zero-padded
        by r and cropped to the window centred on the agent, flattened channel-major.
    """
    if isinstance(radius, bool) or not isinstance(radius, int) or radius < 0:
        raise ValueError(f"neighbourhood radius must be an int >= 0, got {radius!r}")
    if images.dim() != 4 or images.shape[1] < 2:
        raise ValueError(f"the neighbourhood objective reads images [N, C >= 2, rows, cols]"
                         f"; got {tuple(images.shape)}")
    n, _, rows, cols = images.shape
    images = images.float()
    static = torch.cat([images[:, 1:], images.new_ones(n, 1, rows, cols)], 1)
    padded = nn.functional.pad(static, (radius,) * 4)
    pos = images[:, 0].reshape(n, -1).argmax(1)
    k = 2 * radius + 1
    offs = torch.arange(k, device=images.device)
    r = (pos // cols).unsqueeze(1) + offs  # [N, k] padded rows of the window
    c = (pos % cols).unsqueeze(1) + offs
    win = padded[torch.arange(n, device=images.device)[:, None, None], :, r[:, :, None],
                 c[:, None, :]]  # [N,k,k,C]
    return win.permute(0, 3, 1, 2).reshape(n, -1)


def presence_targets(images: Tensor, radius: int = NEIGHBOURHOOD_RADIUS) -> Tensor:
    """``[N, (r + 1) * C]`` multi-scale presence around the agent of each image.

    Column ``k * C + c`` is the max of static channel c (channels 1.., then the ones
    "inside" mask, as in :func:`neighbourhood_targets`) over the cells within Chebyshev
    distance k of the agent, for k = 0..r.
    """
    n = images.shape[0] if images.dim() == 4 else 0
    win = neighbourhood_targets(images, radius)
    k = 2 * radius + 1
    win = win.reshape(n, -1, k, k)
    return torch.cat([win[:, :, radius - j:radius + j + 1, radius - j:radius + j + 1]
                      .amax((-2, -1)) for j in range(radius + 1)], 1)


@dataclass(frozen=True)
class PretrainResult:
    """Losses of a pretraining run: ``losses [steps]`` and the objective's name."""

    objective: str
    losses: Tensor


def _mlp(n_in: int, n_out: int, hidden: int = 64) -> nn.Module:
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, n_out))


def pretrain(encoder: FeatureMap, objective: str, obs: Tensor, *, next_obs: Tensor | None = None,
             actions: Tensor | None = None, num_actions: int = 4, steps: int = 300,
             lr: float = 3e-3, batch_size: int = 256, seed: int = 0,
             radius: int = NEIGHBOURHOOD_RADIUS,
             generator: torch.Generator | None = None) -> PretrainResult:
    """Pretrain ``encoder`` in place on observations.

    Args:
        encoder: the learned :class:`FeatureMap` (its parameters are updated).
        objective: ``none``, ``autoencoder``, ``dynamics``, ``neighbourhood`` or
            ``presence``.
        obs: ``[N, *obs_shape]`` observations (float).
        next_obs: ``[N, *obs_shape]`` the observations after ``actions`` (``dynamics``).
        actions: ``[N]`` long (``dynamics``).
        num_actions: size of the action set (``dynamics``).
        steps, lr, batch_size, seed: Adam steps, learning rate, minibatch, seed (of the
            heads' initialisation and the minibatches).
        radius: the window radius r of ``neighbourhood`` and ``presence``.
        generator: draw those from this generator instead of ``seed``
            (:mod:`neural_samm.rng`).

    Returns:
        :class:`PretrainResult` with the loss of every step.
    """
    if objective not in PRETRAIN_OBJECTIVES:
        raise ValueError(f"pretrain objective must be one of {', '.join(PRETRAIN_OBJECTIVES)};"
                         f" got {objective!r}")
    if objective == "none":
        return PretrainResult(objective, torch.zeros(0))
    dev = module_device(encoder)  # the data and heads follow the encoder (neural_samm.devices)
    obs = obs.to(dev).float()
    n = obs.shape[0]
    if n == 0:
        raise ValueError("pretrain needs at least one observation")
    k = encoder.dim
    obs_flat_dim = int(obs[0].numel())
    gen = resolve(seed, generator)
    with isolated(seed, generator):
        if objective == "autoencoder":
            heads = nn.ModuleDict({"decoder": _mlp(k, obs_flat_dim)})
        elif objective in ("neighbourhood", "presence"):
            targets = (neighbourhood_targets if objective == "neighbourhood"
                       else presence_targets)(obs, radius)
            heads = nn.ModuleDict({"decoder": _mlp(k, targets.shape[1])})
        else:
            if next_obs is None or actions is None:
                raise ValueError("the dynamics objective needs next_obs and actions")
            if next_obs.shape != obs.shape or actions.shape != (n,):
                raise ValueError(f"next_obs must be {tuple(obs.shape)} and actions [{n}]; got "
                                 f"{tuple(next_obs.shape)} and {tuple(actions.shape)}")
            next_obs, actions = next_obs.to(dev).float(), actions.to(dev)
            heads = nn.ModuleDict({"forward_model": _mlp(k + num_actions, k),
                                   "inverse_model": _mlp(2 * k, num_actions)})
    heads.to(dev)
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
        elif objective in ("neighbourhood", "presence"):
            loss = (heads["decoder"](z) - targets[idx]).pow(2).mean()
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
