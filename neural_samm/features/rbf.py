"""Gaussian radial-basis features on cell coordinates."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from ..samdp import GridWorld
from .base import FeatureMap

__all__ = ["RBFFeatures"]


def _lattice(n: int, size: int) -> list[float]:
    """``n`` evenly spaced centres over ``[0, size - 1]`` (one, in the middle, if size is 1)."""
    if size == 1 or n == 1:
        return [(size - 1) / 2]
    return [i * (size - 1) / (n - 1) for i in range(n)]


class RBFFeatures(FeatureMap):
    """phi_i(x) = exp(-||x - c_i||^2 / (2 sigma^2)), one Gaussian bump per centre c_i.

    Reads ``coords`` observations ``[..., 2]`` (row, col) and is defined (and smooth) on all
    of R^2, so it also accepts continuous, off-grid coordinates. Values lie in (0, 1].

    Args:
        grid: the grid world (its size places the default centres).
        centers: ``[k, 2]`` (row, col) centres; default a regular ``per_axis x per_axis``
            lattice spanning the grid from cell (0, 0) to cell (rows - 1, cols - 1) (an axis
            of length 1 gets a single centre).
        per_axis: n, centres per axis of the default lattice (ignored if ``centers`` given).
        bandwidth: sigma > 0, in cells; default the larger lattice spacing
            (``max(rows - 1, cols - 1) / (per_axis - 1)``, or ``max(rows, cols) / 2`` for a
            single centre), so neighbouring bumps overlap at exp(-1/2).

    Feature names are ``rbf_{row}_{col}`` of each centre (``rbf_2_4``, ``rbf_0.5_1``).

    Lipschitz bound (L2, certified on all of R^2): the gradient of one bump is
    ``-(x - c_i) / sigma^2 * phi_i(x)``, of norm ``(d / sigma^2) exp(-d^2 / (2 sigma^2))`` at
    distance d, maximal at d = sigma, so ``||grad phi_i|| <= L_1 = exp(-1/2) / sigma``. The
    Jacobian J(x) has these k gradients as rows, so
    ``||J(x)||_2 <= ||J(x)||_F <= sqrt(k) * L_1`` everywhere, and by the mean-value
    inequality along the segment from y to x, ``||phi(x) - phi(y)|| <= sqrt(k) L_1 ||x - y||``.
    Each single feature is ``L_1``-Lipschitz (:meth:`feature_lipschitz_bounds`).

    Examples:
        >>> from neural_samm.samdp import paper_grid
        >>> rbf = RBFFeatures(paper_grid())
        >>> rbf.names[:3], rbf.dim
        (('rbf_0_0', 'rbf_0_2', 'rbf_0_4'), 9)
        >>> round(float(rbf(torch.tensor([0.0, 2.0]))[1]), 4)   # at a centre
        1.0
    """

    obs_mode = "coords"

    def __init__(self, grid: GridWorld, *, centers: Tensor | Sequence[Sequence[float]] | None
                 = None, per_axis: int = 3, bandwidth: float | None = None):
        if centers is None:
            if isinstance(per_axis, bool) or not isinstance(per_axis, int) or per_axis < 1:
                raise ValueError(f"RBFFeatures: per_axis must be an int >= 1, got {per_axis!r}")
            rs, cs = _lattice(per_axis, grid.rows), _lattice(per_axis, grid.cols)
            centers_t = torch.tensor([[r, c] for r in rs for c in cs], dtype=torch.float64)
            if bandwidth is None:
                spacing = max(rs[1] - rs[0] if len(rs) > 1 else 0.0,
                              cs[1] - cs[0] if len(cs) > 1 else 0.0)
                bandwidth = spacing if spacing > 0 else max(grid.rows, grid.cols) / 2
        else:
            centers_t = torch.as_tensor(centers, dtype=torch.float64)
            if centers_t.ndim != 2 or centers_t.shape[1] != 2 or centers_t.shape[0] < 1:
                raise ValueError(f"RBFFeatures: centers must be [k, 2] (row, col) with k >= 1, "
                                 f"got shape {tuple(centers_t.shape)}")
            if not torch.isfinite(centers_t).all():
                raise ValueError("RBFFeatures: centers must be finite")
            if bandwidth is None:
                raise ValueError("RBFFeatures: give bandwidth with explicit centers")
        bandwidth = float(bandwidth)
        if not (math.isfinite(bandwidth) and bandwidth > 0):
            raise ValueError(f"RBFFeatures: bandwidth must be a number > 0, got {bandwidth}")
        names = tuple(f"rbf_{float(r):g}_{float(c):g}" for r, c in centers_t.tolist())
        if len(set(names)) != len(names):
            raise ValueError(f"RBFFeatures: centers must be distinct, got {names}")
        super().__init__(names)
        self.bandwidth = bandwidth
        self.register_buffer("centers", centers_t)  # [k, 2], float64 (cast to the obs dtype)

    def forward(self, obs: Tensor) -> Tensor:
        """``[..., k]`` features of coords ``obs [..., 2]``, in the obs's float dtype."""
        if obs.shape[-1:] != (2,):
            raise ValueError(f"RBFFeatures reads coords [..., 2]; got {tuple(obs.shape)}")
        dtype = obs.dtype if obs.is_floating_point() else torch.float32
        diff = obs.to(dtype).unsqueeze(-2) - self.centers.to(dtype)  # [..., k, 2]
        return torch.exp(-(diff * diff).sum(-1) / (2 * self.bandwidth ** 2))

    def feature_lipschitz_bounds(self) -> tuple[float, ...]:
        """Per-feature certified Lipschitz constants: exp(-1/2) / sigma each."""
        return (math.exp(-0.5) / self.bandwidth,) * self.dim

    def lipschitz_bound(self) -> float:
        """sqrt(k) * exp(-1/2) / sigma (certified on R^2; see the class docstring)."""
        return math.sqrt(self.dim) * math.exp(-0.5) / self.bandwidth

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, bandwidth={self.bandwidth:g}"
