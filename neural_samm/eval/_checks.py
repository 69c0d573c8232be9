"""Input checks shared by the metrics."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def as_vector(x, name: str, what: str) -> Tensor:
    """``x`` as a 1-d float64 CPU tensor; ``what`` names the expected vector in errors
    (e.g. ``"a state reward [S]"``)."""
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    try:
        x = torch.as_tensor(x, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError) as e:
        raise TypeError(f"{name} must be a tensor or array of numbers: {e}") from e
    if x.dim() != 1:
        raise ValueError(f"{name} must be {what}, got shape {tuple(x.shape)}")
    return x.cpu()
