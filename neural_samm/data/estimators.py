"""Discounted feature sums and expectations of demonstrations (paper Eq. 10 and Eq. 11).

The two discounted feature expectations of SAMM-IRL are estimated from demonstrations by
:func:`empirical_feature_expectations`, averaging over episodes:

- the *actual* perturbed feature expectation mu (Definition 2, Eq. 10):
  (1/N) sum_i sum_t gamma^t phi(s_t^i), on the true states;
- the *believed* perturbed feature expectation mu~ (Definition 3, Eq. 11):
  (1/N) sum_i sum_t gamma^t phi(o_t^i), on the states shown, o_t = nu(s_t).

Both are unbiased for the exact expectations of
:func:`neural_samm.samdp.feature_expectations` up to the truncation at ``max_steps`` (an
episode that hits a terminal state is complete; one cut at ``max_steps`` misses a tail of
weight at most gamma^T / (1 - gamma) per feature).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from .demonstrations import Demonstrations

__all__ = ["discounted_feature_sums", "discounted_return", "empirical_feature_expectations"]

Features = Tensor | Callable[[Tensor], Tensor]


def _phi(features: Features, x: Tensor, name: str) -> Tensor:
    """Features of the valid steps ``x [n, *obs]`` -> ``[n, k]`` float64."""
    if isinstance(features, Tensor):
        if features.dim() != 2:
            raise ValueError(f"features table must be [S, k], got {tuple(features.shape)}")
        if x.dtype != torch.long or x.dim() != 1:
            raise ValueError(f"a features table [S, k] needs tabular demonstrations "
                             f"(long states [N, T]); {name} is {x.dtype} with per-step shape "
                             f"{tuple(x.shape[1:])}; pass a callable feature map instead")
        S = features.shape[0]
        if x.numel() and (int(x.min()) < 0 or int(x.max()) >= S):
            raise ValueError(f"demonstrations.{name} holds states outside the features table "
                             f"[0, {S}): min {int(x.min())}, max {int(x.max())}")
        return features.to(device=x.device, dtype=torch.float64)[x]
    if not callable(features):
        raise TypeError(f"features must be an [S, k] tensor or a callable, "
                        f"got {type(features).__name__}")
    phi = features(x)
    if not isinstance(phi, Tensor) or phi.dim() != 2 or phi.shape[0] != x.shape[0]:
        shape = tuple(phi.shape) if isinstance(phi, Tensor) else type(phi).__name__
        raise ValueError(f"features({name}) must map [n, *obs] to [n, k]; for n={x.shape[0]} "
                         f"it returned {shape}")
    return phi.to(torch.float64)


def discounted_feature_sums(demos: Demonstrations,
                            features: Features) -> tuple[Tensor, Tensor]:
    """Per-episode discounted feature sums, actual and believed.

    Args:
        demos: the demonstrations.
        features: ``[S, k]`` table phi indexed by state (tabular demos), or a callable
            mapping observations ``[n, *obs]`` to ``[n, k]`` (it sees only valid steps).

    Returns:
        ``(actual, believed)``, each ``[N, k]`` float64: sum_t gamma^t phi(s_t) and
        sum_t gamma^t phi(o_t) over the valid steps of each episode (the per-episode terms of
        Eq. 10 and Eq. 11).
    """
    valid = demos.valid
    w = demos.discounts().expand_as(valid)[valid]  # [n]
    episode = torch.arange(demos.num_episodes, device=demos.device)
    episode = episode.unsqueeze(1).expand_as(valid)[valid]  # [n]
    out = []
    for name in ("state", "observed"):
        phi = _phi(features, getattr(demos, name)[valid], name)  # [n, k]
        sums = torch.zeros(demos.num_episodes, phi.shape[1], dtype=torch.float64,
                           device=phi.device)
        out.append(sums.index_add_(0, episode.to(phi.device),
                                   phi * w.to(phi.device).unsqueeze(1)))
    return out[0], out[1]


def empirical_feature_expectations(demos: Demonstrations,
                                   features: Features) -> tuple[Tensor, Tensor]:
    """Empirical actual (Eq. 10) and believed (Eq. 11) perturbed feature expectations.

    mu = (1/N) sum_i sum_t gamma^t phi(s_t^i) and mu~ = (1/N) sum_i sum_t gamma^t phi(o_t^i)
    over valid steps, estimates of ``feature_expectations(...).actual`` / ``.believed``.

    Args:
        demos: the demonstrations.
        features: ``[S, k]`` table or a callable ``[n, *obs] -> [n, k]``.

    Returns:
        ``(actual_mu, believed_mu)``, each ``[k]`` float64.
    """
    actual, believed = discounted_feature_sums(demos, features)
    return actual.mean(0), believed.mean(0)


def discounted_return(demos: Demonstrations) -> Tensor:
    """``[N]`` float64: sum_t gamma^t r_t over the valid steps of each episode."""
    return (demos.reward * demos.discounts() * demos.valid).sum(1)
