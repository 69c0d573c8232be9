"""Correlation between the actual and the recovered reward (the paper's Table 1b metric).

Table 1b reports the Pearson (PCC) and Spearman (SCC) correlation coefficients between the
expert's actual reward R* = w* . phi and the reward recovered by IRL, R_eps = w_eps . phi,
over the states of the grid. Both are invariant to a positive affine rescaling of either
reward, which is what IRL can identify at best (max-margin weights have ||w||_2 <= 1).

The same function also gives Table 1a's correlation of Eq. 12's per-feature products: pass
``w* * mu_E`` and ``w* * mu_pi`` (``[k]`` each) as the two vectors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy import stats
from torch import Tensor

from ._checks import as_vector

__all__ = ["Correlation", "reward_correlation"]


@dataclass(frozen=True)
class Correlation:
    """Pearson and Spearman correlation of two rewards over states.

    Attributes:
        pcc: Pearson correlation coefficient in [-1, 1] (``nan`` if either input is constant).
        scc: Spearman rank correlation in [-1, 1], ties get average ranks (``nan`` likewise).
        n: the number of states compared.
    """

    pcc: float
    scc: float
    n: int

    def as_dict(self) -> dict[str, float]:
        return {"pcc": self.pcc, "scc": self.scc}


def _vector(x, name: str) -> Tensor:
    return as_vector(x, name, "a state reward [S]")


def _state_mask(states, num_states: int) -> Tensor:
    """``[S]`` bool from a bool mask ``[S]`` or a list/tensor of state indices."""
    if isinstance(states, np.ndarray):
        states = torch.from_numpy(states)
    states = torch.as_tensor(states)
    if states.dtype == torch.bool:
        if states.shape != (num_states,):
            raise ValueError(f"states mask must be bool [S]=[{num_states}], "
                             f"got {tuple(states.shape)}")
        return states.cpu()
    if states.is_floating_point() or states.dim() != 1:
        raise ValueError("states must be a bool mask [S] or a 1-D list of state indices, got "
                         f"{states.dtype} of shape {tuple(states.shape)}")
    states = states.long().cpu()
    if states.numel() and (states.min() < 0 or states.max() >= num_states):
        raise ValueError(f"states holds indices outside [0, {num_states})")
    mask = torch.zeros(num_states, dtype=torch.bool)
    mask[states] = True
    return mask


def reward_correlation(true_reward, recovered_reward, *, states=None) -> Correlation:
    """PCC and SCC between the actual and the recovered state reward (Table 1b).

    Args:
        true_reward: ``[S]`` the actual reward R*(s) (torch or numpy).
        recovered_reward: ``[S]`` the recovered reward R_eps(s).
        states: optional restriction, a bool mask ``[S]`` or state indices (e.g. only the
            states the expert visits, or all but the absorbing goal).

    Returns:
        :class:`Correlation` computed with ``scipy.stats.pearsonr`` and ``spearmanr``.
        If either reward is constant over the chosen states the coefficients are undefined
        and both are ``nan``: this is checked before calling scipy, so no
        ``ConstantInputWarning`` is emitted (a run that recovers a constant reward would
        otherwise print one per evaluation).

    Raises:
        ValueError: shapes differ or are not ``[S]``, non-finite entries, a bad ``states``
            argument, or fewer than 2 states to compare.

    Examples:
        >>> c = reward_correlation([0.0, 1.0, 2.0, 3.0], [0.0, 1.0, 4.0, 9.0])
        >>> round(c.pcc, 4), c.scc
        (0.9583, 1.0)
    """
    x = _vector(true_reward, "true_reward")
    y = _vector(recovered_reward, "recovered_reward")
    if x.shape != y.shape:
        raise ValueError(f"true_reward {tuple(x.shape)} and recovered_reward {tuple(y.shape)} "
                         "must have the same shape [S]")
    x, y = x.cpu(), y.cpu()
    if states is not None:
        mask = _state_mask(states, x.shape[0])
        x, y = x[mask], y[mask]
    n = int(x.shape[0])
    if n < 2:
        raise ValueError(f"need at least 2 states to correlate rewards, got {n}")
    for name, v in (("true_reward", x), ("recovered_reward", y)):
        if not bool(torch.isfinite(v).all()):
            raise ValueError(f"{name} has non-finite entries")
    if bool((x == x[0]).all()) or bool((y == y[0]).all()):
        return Correlation(pcc=math.nan, scc=math.nan, n=n)
    xn, yn = x.numpy(), y.numpy()
    pcc = float(stats.pearsonr(xn, yn).statistic)
    scc = float(stats.spearmanr(xn, yn).statistic)
    return Correlation(pcc=pcc, scc=scc, n=n)
