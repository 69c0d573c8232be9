"""The :class:`FeatureMap` interface: handcrafted and learned features behind one API.

A feature map is an ``nn.Module`` from observations to features in [0, 1]^k (the paper's
phi: S -> [0, 1]^k, Section 3.2). It declares which observation it reads (``obs_mode``:
``index``, ``coords``, ``one_hot`` or ``image``, see
:meth:`neural_samm.samdp.GridWorld.observe`) so the tabular code can evaluate it on every
state's observation with :func:`feature_table`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import Tensor, nn

from ..devices import module_device
from ..samdp import GridWorld

__all__ = ["FeatureMap", "feature_table"]


class FeatureMap(nn.Module, ABC):
    """phi(obs) -> ``[..., k]`` with values in [0, 1].

    Subclasses implement :meth:`forward` and set ``names`` (one per feature) and
    ``obs_mode``. :meth:`lipschitz_bound` returns a certified Lipschitz constant L of phi in
    the L2 norm of the observation (the L of Lemma 1), or ``None`` when unknown.
    """

    obs_mode: str = "coords"

    def __init__(self, names: tuple[str, ...]):
        super().__init__()
        if not names or len(set(names)) != len(names):
            raise ValueError(f"feature names must be non-empty and unique, got {names}")
        self.names = tuple(names)

    @property
    def dim(self) -> int:
        """k, the number of features."""
        return len(self.names)

    @abstractmethod
    def forward(self, obs: Tensor) -> Tensor:
        """Features ``[..., k]`` in [0, 1] of observations ``obs [..., *obs_shape]``."""

    def lipschitz_bound(self) -> float | None:
        """A certified L with ||phi(x) - phi(y)||_2 <= L ||x - y||_2 (None if unknown)."""
        return None

    def extra_repr(self) -> str:
        return f"dim={self.dim}, obs_mode={self.obs_mode!r}"


def feature_table(feature_map: FeatureMap, grid: GridWorld, *,
                  dtype: torch.dtype = torch.float64) -> Tensor:
    """``[S, k]``: phi of every state's observation (the tabular code's feature matrix), on
    the feature map's device."""
    obs = grid.observe(torch.arange(grid.num_states), feature_map.obs_mode)
    obs = obs.to(module_device(feature_map))
    with torch.no_grad():
        phi = feature_map(obs)
    if phi.shape != (grid.num_states, feature_map.dim):
        raise ValueError(f"{type(feature_map).__name__} returned {tuple(phi.shape)}, expected "
                         f"[{grid.num_states}, {feature_map.dim}]")
    if not bool(torch.isfinite(phi).all()):
        raise ValueError(f"{type(feature_map).__name__} returned non-finite features (NaN or "
                         "inf)")
    return phi.to(dtype)
