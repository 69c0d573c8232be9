"""Gaussian RBF features on bounded continuous observations (e.g. CartPole's 4-vector)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from .base import FeatureMap

__all__ = ["CARTPOLE_BOUNDS", "BoxRBFFeatures"]

#: Where CartPole-v1's observations live in practice: cart position (terminates at +-2.4),
#: cart velocity, pole angle (terminates at +-0.2095 rad), pole angular velocity.
CARTPOLE_BOUNDS = ((-2.4, 2.4), (-3.0, 3.0), (-0.21, 0.21), (-3.5, 3.5))


class BoxRBFFeatures(FeatureMap):
    """phi_{d,j}(x) = exp(-(x_d - c_{d,j})^2 / (2 sigma_d^2)): per-dimension Gaussian bumps.

    ``per_dim`` centres spread evenly over ``[low_d, high_d]`` on each of the D observation
    dimensions, sigma_d = the spacing of dimension d's centres; k = D * per_dim features in
    (0, 1], defined (and smooth) on all of R^D, so out-of-box observations are fine.

    Lipschitz (L2): feature (d, j) depends on x_d alone with slope at most
    1 / (sigma_d sqrt(e)); the per_dim features of one dimension move together, so
    ``||phi(x) - phi(y)||_2 <= sqrt(per_dim) max_d 1 / (sigma_d sqrt(e)) ||x - y||_2``.

    Args:
        bounds: ``((low, high), ...)`` per observation dimension (default CartPole's).
        per_dim: centres per dimension (>= 2).
    """

    obs_mode = "vector"

    def __init__(self, bounds: Sequence[tuple[float, float]] = CARTPOLE_BOUNDS, *,
                 per_dim: int = 5):
        bounds = [tuple(map(float, b)) for b in bounds]
        if not bounds or any(len(b) != 2 or not b[0] < b[1] for b in bounds):
            raise ValueError(f"bounds must be ((low, high), ...) with low < high; got {bounds}")
        if isinstance(per_dim, bool) or not isinstance(per_dim, int) or per_dim < 2:
            raise ValueError(f"per_dim must be an int >= 2, got {per_dim!r}")
        names = tuple(f"rbf_d{d}_{j}" for d in range(len(bounds)) for j in range(per_dim))
        super().__init__(names)
        low = torch.tensor([b[0] for b in bounds])
        high = torch.tensor([b[1] for b in bounds])
        frac = torch.linspace(0.0, 1.0, per_dim)
        self.register_buffer("centers", low[:, None] + (high - low)[:, None] * frac[None])
        self.register_buffer("sigma", (high - low) / (per_dim - 1))
        self.per_dim = per_dim

    def forward(self, obs: Tensor) -> Tensor:
        D = self.centers.shape[0]
        if obs.shape[-1:] != (D,):
            raise ValueError(f"BoxRBFFeatures reads [..., {D}] observations; got "
                             f"{tuple(obs.shape)}")
        x = obs.to(self.centers.dtype).unsqueeze(-1)                 # [..., D, 1]
        z = (x - self.centers) / self.sigma.unsqueeze(-1)            # [..., D, per_dim]
        return torch.exp(-0.5 * z.square()).flatten(-2)

    def lipschitz_bound(self) -> float:
        return math.sqrt(self.per_dim) * float((1.0 / self.sigma).max()) / math.sqrt(math.e)
