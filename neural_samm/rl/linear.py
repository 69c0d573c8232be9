"""Fast linear-algebra kernels shared by the exact solvers (no input validation here).

The public, validated operators live in :mod:`neural_samm.samdp.operators`; the solvers
call these inner loops thousands of times, so they skip the checks and pick a dense direct
solve for small problems and warm-started iteration for large ones.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP, expected_next_value
from ..samdp.operators import DENSE_MAX_STATES, Sweeper


class LinearModel:
    """Evaluation and occupancy of true-state (effective) policies on one SA-MDP.

    Args:
        samdp: the problem.
        dense: force dense (True) or iterative (False) solves; default by size.
        tol: sup-norm accuracy of the iterative solves.
    """

    def __init__(self, samdp: TabularSAMDP, *, dense: bool | None = None, tol: float = 1e-10):
        self.samdp = samdp
        self.dense = samdp.num_states <= DENSE_MAX_STATES if dense is None else dense
        self.tol = tol
        self.gamma = samdp.gamma
        self.live = (~samdp.terminal).to(torch.float64)
        if self.dense:
            self.P = samdp.dense_transitions() * self.live.view(-1, 1, 1)  # [S, A, S]
            self.eye = torch.eye(samdp.num_states, dtype=torch.float64, device=samdp.device)
        self.flat_next, self.succ_prob = samdp.successors()  # [S, K], [S, A, K]

    def _flat_weights(self, policy_eff: Tensor) -> Tensor:
        return torch.bmm(policy_eff.unsqueeze(1), self.succ_prob).squeeze(1)

    def values(self, policy_eff: Tensor, reward_eff: Tensor, v0: Tensor | None = None) -> Tensor:
        """``[S]`` V solving V = R + gamma P_pi V."""
        if self.dense:
            P_pi = torch.einsum("sa,sat->st", policy_eff, self.P)
            return torch.linalg.solve(self.eye - self.gamma * P_pi, reward_eff)
        sweeper = Sweeper(self._flat_weights(policy_eff), self.flat_next, self.gamma)
        v = reward_eff if v0 is None else v0
        for _ in range(100_000):
            v_new = sweeper.backup(v, reward_eff)
            delta = float((v_new - v).abs().max())
            v = v_new
            if delta * self.gamma <= self.tol * (1 - self.gamma):
                return v.clone()
        raise RuntimeError("policy evaluation did not converge")

    def values_and_occupancy(self, policy_eff: Tensor, reward_eff: Tensor
                             ) -> tuple[Tensor, Tensor]:
        """``([S], [S])``: V and the discounted occupancy, sharing one LU factorisation."""
        if not self.dense:
            return self.values(policy_eff, reward_eff), self.occupancy(policy_eff)
        P_pi = torch.einsum("sa,sat->st", policy_eff, self.P)
        lu, pivots = torch.linalg.lu_factor(self.eye - self.gamma * P_pi)
        v = torch.linalg.lu_solve(lu, pivots, reward_eff.unsqueeze(1))[:, 0]
        d = torch.linalg.lu_solve(lu, pivots, self.samdp.initial.unsqueeze(1), adjoint=True)
        return v, d[:, 0]

    def q_values(self, v: Tensor, reward_eff: Tensor) -> Tensor:
        """``[S, A]`` Q(s, a) = R(s) + gamma sum_s' P(s'|s,a) V(s')."""
        return reward_eff.unsqueeze(1) + self.gamma * expected_next_value(self.samdp, v)

    def occupancy(self, policy_eff: Tensor, d0: Tensor | None = None) -> Tensor:
        """``[S]`` discounted occupancy from P0."""
        p0 = self.samdp.initial
        if self.dense:
            P_pi = torch.einsum("sa,sat->st", policy_eff, self.P)
            return torch.linalg.solve(self.eye - self.gamma * P_pi.T, p0)
        sweeper = Sweeper(self._flat_weights(policy_eff), self.flat_next, self.gamma)
        d = p0 if d0 is None else d0
        for _ in range(100_000):
            d_new = sweeper.push(d, p0)
            delta = float((d_new - d).abs().sum())
            d = d_new
            if delta * self.gamma <= self.tol * (1 - self.gamma):
                return d.clone()
        raise RuntimeError("occupancy did not converge")


def observation_gradient(kernel: PerturbationKernel, d: Tensor, q: Tensor) -> tuple[Tensor, Tensor]:
    """Exact policy gradient over observations and the observation occupancy.

    dJ/dpi(a | o) = sum_s d(s) nu(o | s) Q(s, a)   and   d_obs(o) = sum_s d(s) nu(o | s).

    Returns ``([S, A], [S])``.
    """
    S, A = q.shape
    dw = d.unsqueeze(1) * kernel.weight  # [S, J]
    flat = kernel.index.reshape(-1)
    grad = torch.zeros(S, A, dtype=q.dtype, device=q.device).index_add_(
        0, flat, (dw.unsqueeze(-1) * q.unsqueeze(1)).reshape(-1, A))
    d_obs = torch.zeros(S, dtype=q.dtype, device=q.device).index_add_(0, flat, dw.reshape(-1))
    return grad, d_obs
