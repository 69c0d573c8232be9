"""Pretraining an encoder across the *pretrain* layouts of a family, then freezing it.

Features that are to hold up on layouts nobody tuned on are learned on other layouts of the
same family (:mod:`neural_samm.samdp.families`; ``layouts.pretrain``, a range disjoint from
the tune and report layouts), never on the layouts a result is reported on. Two
objectives, both on every state's ``image`` observation of each pretrain layout (a
size-agnostic encoder such as :class:`~neural_samm.features.CoordEncoder` reads all sizes):

- ``presence`` (self-supervised, no reward needed): a shared decoder predicts, for every
  static channel and the inside-the-grid mask and every radius k = 0..r, whether it occurs
  within Chebyshev distance k of the agent
  (:func:`~neural_samm.features.pretrain.presence_targets`), on every layout.
- ``rewards`` (multi-task, the pretrain layouts' *known* rewards): the encoder is trained
  so that each pretrain layout's true reward lies in the span of its features: the relative
  least-squares residual of R on [phi, 1] (ridge 1e-3) is minimised, averaged over layouts.
  SAMM-IRL on a report layout then has a feature space in which the family's reward rule is
  linear, and must still find the weights from the expert's perturbed demonstrations.
  This is transfer from known rewards: it is only as general as the reward family of the
  pretrain layouts, which every report of it must name, and it must be measured also on a
  reward rule the encoder was not trained on.
- ``reward_rule`` (the same known rewards, one readout): as ``rewards``, but the readout
  coefficients are *shared* by every layout (:func:`shared_span_residual`; per-layout
  offsets only). ``rewards`` lets each layout read its reward through other coefficients,
  so a weight vector that is right on one layout can be wrong on the next (measured on the
  tune layouts: the per-layout readouts of a dim-3 encoder have cosines down to 0.26
  between layouts); the family's rule is one function of the observation, and with a
  shared readout it is one direction of the feature space on every layout.

Everything is seeded; run it with one torch thread for bit-identical encoders
(:func:`neural_samm.jobs.build.single_threaded`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from ..config.features import ACROSS_OBJECTIVES, REWARD_OBJECTIVES
from ..devices import module_device
from ..rng import isolated, resolve
from .base import FeatureMap
from .pretrain import NEIGHBOURHOOD_RADIUS, PretrainResult, presence_targets

__all__ = ["ACROSS_OBJECTIVES", "LayoutData", "pretrain_across_layouts", "shared_span_residual",
           "span_residual"]

#: ridge of the least-squares fit of the ``rewards`` objective
RIDGE = 1e-3


@dataclass(frozen=True)
class LayoutData:
    """One pretrain layout as the pretraining sees it: every state's ``observations
    [S, C, H, W]`` and, for ``rewards``, its true ``reward [S]``."""

    observations: Tensor
    reward: Tensor | None = None


def span_residual(features: Tensor, reward: Tensor, *, ridge: float = RIDGE) -> Tensor:
    """The relative residual of ``reward [S]`` (or ``[S, m]``) regressed on
    ``[features, 1]``: 0 when the reward is an affine function of the features, 1 when the
    features explain none of it (differentiable in ``features``)."""
    r = reward.reshape(reward.shape[0], -1).to(features.dtype)
    r = r - r.mean(0)
    z = features - features.mean(0)
    eye = torch.eye(z.shape[1], dtype=z.dtype, device=z.device)
    coef = torch.linalg.solve(z.T @ z + ridge * eye, z.T @ r)
    res = r - z @ coef
    return (res.pow(2).sum(0) / r.pow(2).sum(0).clamp_min(1e-12)).mean()


def shared_span_residual(features: Sequence[Tensor], rewards: Sequence[Tensor], *,
                         ridge: float = RIDGE) -> Tensor:
    """The mean relative residual of each layout's ``reward [S_i]`` regressed on its
    ``features [S_i, k]`` with *one* coefficient vector c for every layout and an offset per
    layout: min_c mean_i ||r_i - z_i c||^2 / ||r_i||^2 (r_i, z_i centred per layout; ridge
    ``ridge`` on c), solved in closed form, differentiable in the features. 0 when one
    affine readout gives every layout's reward, 1 when the features explain none of it."""
    zs, rs, norms = [], [], []
    for z, r in zip(features, rewards, strict=True):
        r = r.reshape(-1).to(z.dtype)
        rs.append(r - r.mean())
        zs.append(z - z.mean(0))
        norms.append(rs[-1].pow(2).sum().clamp_min(1e-12))
    k = zs[0].shape[1]
    gram = ridge * torch.eye(k, dtype=zs[0].dtype, device=zs[0].device)
    rhs = torch.zeros(k, dtype=zs[0].dtype, device=zs[0].device)
    for z, r, n in zip(zs, rs, norms, strict=True):
        gram = gram + z.T @ z / n
        rhs = rhs + z.T @ r / n
    coef = torch.linalg.solve(gram, rhs)
    return torch.stack([(r - z @ coef).pow(2).sum() / n
                        for z, r, n in zip(zs, rs, norms, strict=True)]).mean()


def pretrain_across_layouts(encoder: FeatureMap, layouts: Sequence[LayoutData], objective: str,
                            *, steps: int = 400, lr: float = 3e-3, seed: int = 0,
                            radius: int = NEIGHBOURHOOD_RADIUS,
                            layouts_per_step: int | None = None,
                            generator: torch.Generator | None = None) -> PretrainResult:
    """Train ``encoder`` in place on ``layouts`` (see the module docs); returns the losses.

    Args:
        encoder: a learned :class:`FeatureMap` on ``image`` observations of any size.
        layouts: the pretrain layouts' :class:`LayoutData`.
        objective: ``presence``, ``rewards`` or ``reward_rule``.
        steps, lr, seed: Adam steps, learning rate, seed (of the decoder and the layout
            sampling).
        radius: the window radius of ``presence``.
        layouts_per_step: layouts per Adam step (default all).
        generator: draw the decoder and the layout sampling from this generator instead of
            ``seed`` (:mod:`neural_samm.rng`).
    """
    if objective not in ACROSS_OBJECTIVES:
        raise ValueError(f"cross-layout pretraining objective must be one of "
                         f"{', '.join(ACROSS_OBJECTIVES)}; got {objective!r}")
    if not layouts:
        raise ValueError("cross-layout pretraining needs at least one layout")
    if objective in REWARD_OBJECTIVES and any(d.reward is None for d in layouts):
        raise ValueError(f"the {objective} objective needs every layout's true reward")
    params = [p for p in encoder.parameters() if p.requires_grad]
    if not params:
        raise ValueError("the encoder has no trainable parameters (frozen?)")
    gen = resolve(seed, generator)
    dev = module_device(encoder)  # the data follow the encoder (neural_samm.devices)
    obs = [d.observations.to(dev).float() for d in layouts]
    rewards = [None if d.reward is None else d.reward.to(dev) for d in layouts]
    heads = nn.ModuleList()
    if objective == "presence":
        targets = [presence_targets(o, radius) for o in obs]
        with isolated(seed, generator):
            heads.append(nn.Sequential(nn.Linear(encoder.dim, 64), nn.ReLU(),
                                       nn.Linear(64, targets[0].shape[1])))
        heads.to(dev)
    opt = torch.optim.Adam([*params, *heads.parameters()], lr=lr)
    per_step = len(layouts) if layouts_per_step is None else min(layouts_per_step, len(layouts))
    losses = torch.empty(steps)
    encoder.train()
    for step in range(steps):
        pick = (range(len(layouts)) if per_step == len(layouts)
                else torch.randperm(len(layouts), generator=gen)[:per_step].tolist())
        if objective == "reward_rule":
            loss = shared_span_residual([encoder(obs[i]) for i in pick],
                                        [rewards[i] for i in pick])
        else:
            loss = torch.zeros((), device=dev)
            for i in pick:
                z = encoder(obs[i])
                if objective == "rewards":
                    loss = loss + span_residual(z, rewards[i])
                else:
                    loss = loss + (heads[0](z) - targets[i]).pow(2).mean()
            loss = loss / per_step
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses[step] = loss.item()
    encoder.eval()
    return PretrainResult(f"{objective}_across_layouts", losses)
