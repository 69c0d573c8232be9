"""Adversary kernels nu(s_hat | s) in a sparse row form.

An adversary kernel maps each true state ``s`` to a distribution over the states it may
show instead, supported on the perturbation set B(s) (paper Section 4, Figure 1). A dense
``[S, S]`` matrix does not fit for large grids, so the library stores a kernel as
``index [S, J]`` (candidate shown states) and ``weight [S, J]`` (their probabilities):
row ``s`` puts mass ``weight[s, j]`` on state ``index[s, j]``. Padding entries have weight 0.

Every operator of the library (policy evaluation under attack, believed features, the
optimal adversary) works on this form with gathers, so its cost is ``O(S * J)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["PROB_ATOL", "RENORMALISE_ABOVE", "PerturbationKernel"]

_ATOL = 1e-9
#: How far a probability row (transitions, initial distribution, kernel, policy) may sum
#: from 1: the one tolerance of the package. Wide enough for tables built in float32
#: (~8 float32 ulps of a row of a few entries); rows within it are renormalised where the
#: package stores them.
PROB_ATOL = 1e-6
#: Rows within PROB_ATOL of 1 that deviate more than this are renormalised: rows built in
#: float32 are made exact, rows built in float64 (deviations ~1e-16) stay bit-identical.
RENORMALISE_ABOVE = 1e-9


@dataclass(frozen=True, eq=False)
class PerturbationKernel:
    """A row-stochastic kernel nu(s_hat | s) over S states, stored sparsely.

    Args:
        index: ``[S, J]`` long, the states row ``s`` may show.
        weight: ``[S, J]`` float64, their probabilities (rows sum to 1 within
            :data:`PROB_ATOL`, non-negative); a row off by more than
            :data:`RENORMALISE_ABOVE` is stored divided by its sum.

    Examples:
        >>> import torch
        >>> k = PerturbationKernel.identity(3)
        >>> k.dense()
        tensor([[1., 0., 0.],
                [0., 1., 0.],
                [0., 0., 1.]], dtype=torch.float64)
    """

    index: Tensor
    weight: Tensor

    def __post_init__(self) -> None:
        if self.index.dim() != 2 or self.weight.shape != self.index.shape:
            raise ValueError(
                f"PerturbationKernel: index and weight must both be [S, J]; got "
                f"{tuple(self.index.shape)} and {tuple(self.weight.shape)}"
            )
        if self.index.dtype != torch.long:
            raise ValueError(f"PerturbationKernel.index must be long, got {self.index.dtype}")
        S = self.index.shape[0]
        if S and (self.index.min() < 0 or self.index.max() >= S):
            raise ValueError(f"PerturbationKernel.index holds states outside [0, {S})")
        if not bool(torch.isfinite(self.weight).all()):
            raise ValueError("PerturbationKernel.weight has non-finite entries (NaN or inf)")
        if (self.weight < -_ATOL).any():
            raise ValueError("PerturbationKernel.weight has negative entries")
        sums = self.weight.sum(1)
        bad = (sums - 1).abs() > PROB_ATOL
        if bad.any():
            s = int(bad.nonzero()[0, 0])
            raise ValueError(
                f"PerturbationKernel: row {s} sums to {float(sums[s]):.6g}, not 1"
            )
        off = (sums - 1).abs() > RENORMALISE_ABOVE  # float32-built rows: made exact
        if off.any():
            object.__setattr__(self, "weight", torch.where(
                off.unsqueeze(1), self.weight / sums.unsqueeze(1), self.weight))

    # ---------------------------------------------------------------- construction
    @staticmethod
    def identity(num_states: int, *, device: torch.device | str | None = None):
        """The kernel of no adversary: every state is shown as itself."""
        idx = torch.arange(num_states, device=device).unsqueeze(1)
        return PerturbationKernel(idx, torch.ones(num_states, 1, dtype=torch.float64,
                                                  device=device))

    @staticmethod
    def deterministic(shown: Tensor) -> PerturbationKernel:
        """A deterministic adversary from ``shown [S]`` (long): s is shown as ``shown[s]``."""
        shown = torch.as_tensor(shown, dtype=torch.long)
        return PerturbationKernel(shown.unsqueeze(1),
                                  torch.ones(shown.shape[0], 1, dtype=torch.float64,
                                             device=shown.device))

    @staticmethod
    def from_dense(kernel: Tensor) -> PerturbationKernel:
        """Convert a dense ``[S, S]`` row-stochastic matrix (small problems only)."""
        kernel = torch.as_tensor(kernel, dtype=torch.float64)
        if kernel.dim() != 2 or kernel.shape[0] != kernel.shape[1]:
            raise ValueError(f"kernel must be [S, S], got {tuple(kernel.shape)}")
        J = max(int((kernel > 0).sum(1).max()), 1)
        weight, index = kernel.topk(J, dim=1)
        return PerturbationKernel(index, weight.clamp_min(0.0))

    # ---------------------------------------------------------------- views
    @property
    def num_states(self) -> int:
        return self.index.shape[0]

    @property
    def shape(self) -> tuple[int, int]:
        """The shape of the dense kernel it stands for, ``(S, S)``."""
        return (self.num_states, self.num_states)

    def dense(self) -> Tensor:
        """The dense ``[S, S]`` matrix nu(s_hat | s) (small S only)."""
        S = self.num_states
        if S > 50_000:
            raise ValueError(
                f"a dense kernel over {S} states needs {S * S * 8 / 2**30:.0f} GiB; "
                "use the sparse form (.index, .weight) instead"
            )
        out = torch.zeros(S, S, dtype=torch.float64, device=self.index.device)
        return out.scatter_add_(1, self.index, self.weight.to(torch.float64))

    @property
    def is_deterministic(self) -> bool:
        return bool((self.weight.max(1).values > 1 - 1e-12).all())

    def shown_state(self) -> Tensor:
        """``[S]``: the most likely shown state of each row (the choice, if deterministic)."""
        j = self.weight.argmax(1, keepdim=True)
        return self.index.gather(1, j).squeeze(1)

    # ---------------------------------------------------------------- operators
    def believe(self, values: Tensor) -> Tensor:
        """Average a per-state table over the shown state: ``out[s] = sum nu(o|s) x[o]``.

        Args:
            values: ``[S, ...]`` (a reward ``[S]``, features ``[S, k]``, a policy ``[S, A]``).

        Returns:
            ``[S, ...]``: for features this is E[phi(nu(s))] (the integrand of Eq. 11); for an
            observation policy pi it is the effective policy (pi o nu)(a | s) of Eq. 4.
        """
        gathered = values[self.index]  # [S, J, ...]
        w = self.weight.to(values.dtype)
        w = w.reshape(*w.shape, *([1] * (values.dim() - 1)))
        return (w * gathered).sum(1)

    def supported_on(self, perturb_set: Tensor, perturb_mask: Tensor) -> Tensor:
        """``[S]`` bool: whether each row puts all its mass inside B(s). Membership by a
        binary search in each row's sorted members (O(S J) memory; comparing every pair of
        entries took S J J' booleans, 8 GB on a 150 x 150 grid at radius 149)."""
        members = torch.where(perturb_mask, perturb_set, -1)  # padding matches no state
        members = members.sort(dim=1).values
        index = self.index.to(members.dtype)
        at = torch.searchsorted(members, index).clamp_max(members.shape[1] - 1)
        in_set = members.gather(1, at) == index  # [S, J]
        outside_mass = (self.weight * (~in_set)).sum(1)
        return outside_mass <= _ATOL

    def to(self, device: torch.device | str) -> PerturbationKernel:
        return PerturbationKernel(self.index.to(device), self.weight.to(device))
