"""The exact projection onto an L-inf ball that every continuous attack ends with.

:func:`project_ball` is the public function; :func:`project_exact` is its arithmetic on
tensors, written in the subset of Python that TorchScript compiles, so that the scripted
PGD descent (:mod:`.mlp_gradient`) runs the same operations without leaving TorchScript.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ._script import scripted

__all__ = ["as_bound", "project_ball", "project_exact"]


def as_bound(value, like: Tensor) -> Tensor | None:
    """``value`` (``None``, a scalar, an array) as a float64 tensor on ``like``'s device."""
    if value is None:
        return None
    return torch.as_tensor(value, dtype=torch.float64, device=like.device)


def project_exact(x: Tensor, observation: Tensor, eps: float, low: Tensor | None,
                  high: Tensor | None) -> tuple[Tensor, bool]:
    """:func:`project_ball` on tensors, its bounds already float64 (or ``None``), and
    whether every entry ended inside the ball (``False`` for NaN, or if 8 ``nextafter``
    steps did not bring an entry back, which rounding to float16 or float32 never needs)."""
    od = observation.to(torch.float64)
    xd = x.to(torch.float64)
    if low is not None:
        xd = torch.maximum(xd, low)
    if high is not None:
        xd = torch.minimum(xd, high)
    out = torch.clamp(xd, od - eps, od + eps).to(observation.dtype)
    for _ in range(8):
        inside = (out.to(torch.float64) - od).abs() <= eps  # NaN counts as outside
        if bool(inside.all()):
            return out, True
        out = torch.where(inside, out, torch.nextafter(out, observation))
    return out, False


_project = scripted(project_exact)


def project_ball(x: Tensor, observation: Tensor, eps: float, low=None, high=None) -> Tensor:
    """Project ``x`` onto {y : |y - obs|_inf <= eps} (and into [low, high] where that
    keeps it in the ball), exactly in the observation's dtype.

    Computed in float64 and rounded to ``observation.dtype``; entries the rounding pushes
    out of the ball are stepped back towards the observation with ``nextafter``.

    Args:
        x, observation: ``[*B, *obs]`` floating tensors.
        eps: the radius (raw units).
        low, high: optional bounds broadcastable to ``[*obs]``.
    """
    observation = observation.detach()
    return _project.on(observation.device)(x.detach(), observation, float(eps),
                                           as_bound(low, observation),
                                           as_bound(high, observation))[0]
