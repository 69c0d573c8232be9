"""The optimal adversary for a fixed policy (Theorem 1, Eq. 6).

For a fixed observation policy pi, the adversary faces an ordinary MDP whose actions at s
are the states of B(s) (Zhang et al. 2020, Lemma 1), so a deterministic stationary optimal
adversary exists and one adversary is worst in every state at once. It is found by value
iteration on the optimal-adversary Bellman operator of Eq. 6:

    (T^pi V)(s) = min_{s_hat in B(s)} r(s, s_hat)
                  + gamma * sum_a pi(a | s_hat) sum_s' P(s'|s, a) V(s')

with r(s, s_hat) = R(s) for ``reward_on="true"`` and R(s_hat) for ``"believed"``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP, expected_next_value
from ..samdp.operators import REWARD_ON, _check_policy, _check_reward, _tolerance_reached
from .base import Adversary, require
from .simple import choose, first_best

__all__ = ["OptimalAdversary", "OptimalAdversaryResult", "solve_optimal_adversary"]


@dataclass(frozen=True)
class OptimalAdversaryResult:
    """The optimal adversary nu*(pi) and the values it leaves the agent.

    Attributes:
        sparse: the deterministic kernel as a :class:`PerturbationKernel`.
        shown: ``[S]`` long, nu*(s), the state shown at each true state.
        values: ``[S]`` V_{pi o nu*}(s), the agent's values under the optimal attack.
        value: E_{s ~ P0} V_{pi o nu*}(s), the RSO objective of Eq. 8 at pi.
        iterations: Bellman backups used.
    """

    sparse: PerturbationKernel
    shown: Tensor
    values: Tensor
    value: float
    iterations: int

    @property
    def kernel(self) -> Tensor:
        """``[S, S]`` dense nu*(s_hat | s) (small problems; use ``sparse`` for large ones)."""
        return self.sparse.dense()


#: problems up to this many states use policy iteration (dense solves) by default
POLICY_ITERATION_MAX_STATES = 500
SOLVERS = ("auto", "value_iteration", "policy_iteration")


def solve_optimal_adversary(samdp: TabularSAMDP, policy: Tensor, reward: Tensor, *,
                            reward_on: str = "true", tol: float = 1e-10,
                            max_iter: int = 100_000, solver: str = "auto"
                            ) -> OptimalAdversaryResult:
    """The optimal adversary nu*(pi) via the optimal-adversary Bellman operator (Eq. 6).

    ``solver="value_iteration"`` iterates T^pi to ``tol`` (scales to millions of states);
    ``"policy_iteration"`` alternates exact dense evaluation of the adversary with greedy
    improvement under T^pi and stops when the adversary no longer changes (exact; small
    problems); ``"auto"`` picks policy iteration up to
    ``POLICY_ITERATION_MAX_STATES`` states.

    Args:
        samdp: the SA-MDP.
        policy: ``[S, A]`` observation policy pi(a | s_hat).
        reward: ``[S]`` state reward.
        reward_on: ``"true"`` (R(s), Eq. 6) or ``"believed"`` (R(s_hat)).
        tol: sup-norm accuracy of the values (value iteration).
        solver: ``"auto"``, ``"value_iteration"`` or ``"policy_iteration"``.

    Returns:
        :class:`OptimalAdversaryResult`; ties between shown states go to the first entry
        of B(s).

    Cost: ``O(S * (A * M + J * A))`` per backup, ``O(S * J * A)`` memory.
    """
    if reward_on not in REWARD_ON:
        raise ValueError(f"reward_on must be one of {', '.join(REWARD_ON)}; got {reward_on!r}")
    policy = _check_policy(samdp, policy)
    reward = _check_reward(samdp, reward)
    pi_shown = policy[samdp.perturb_set]  # [S, J, A]
    if reward_on == "true":
        r = reward.unsqueeze(1).expand(samdp.perturb_set.shape)
    else:
        r = reward[samdp.perturb_set]
    inf = torch.finfo(torch.float64).max
    invalid = ~samdp.perturb_mask
    gamma = samdp.gamma
    v = (r.masked_fill(invalid, inf)).min(1).values

    def backup(v: Tensor) -> Tensor:
        ev = expected_next_value(samdp, v)  # [S, A]
        return r + gamma * torch.einsum("sja,sa->sj", pi_shown, ev)

    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {', '.join(SOLVERS)}; got {solver!r}")
    if solver == "policy_iteration" or (
            solver == "auto" and samdp.num_states <= POLICY_ITERATION_MAX_STATES):
        return _policy_iteration(samdp, policy, r, backup, max_iter=max_iter)
    for it in range(1, max_iter + 1):
        v_new = backup(v).masked_fill(invalid, inf).min(1).values
        delta = float((v_new - v).abs().max())
        v = v_new
        if _tolerance_reached(delta, gamma, tol):
            break
    else:
        raise RuntimeError(f"optimal adversary did not reach tol={tol} in {max_iter} backups")
    j = first_best(backup(v), samdp.perturb_mask, largest=False, tie_tol=1e-11)
    kernel = choose(samdp, j)
    return OptimalAdversaryResult(sparse=kernel, shown=kernel.index[:, 0], values=v,
                                  value=float(samdp.initial @ v), iterations=it)


def _policy_iteration(samdp: TabularSAMDP, policy: Tensor, r: Tensor, backup, *,
                      max_iter: int) -> OptimalAdversaryResult:
    """Policy iteration for the adversary's MDP (actions = B(s)); exact for small S."""
    S = samdp.num_states
    P = samdp.dense_transitions() * (~samdp.terminal).view(-1, 1, 1)
    eye = torch.eye(S, dtype=torch.float64, device=samdp.device)
    rows = torch.arange(S, device=samdp.device)
    j = torch.zeros(S, dtype=torch.long, device=samdp.device)
    for it in range(1, max_iter + 1):
        shown = samdp.perturb_set[rows, j]
        P_pi = torch.einsum("sa,sat->st", policy[shown], P)
        v = torch.linalg.solve(eye - samdp.gamma * P_pi, r[rows, j])
        totals = backup(v)
        j_best = first_best(totals, samdp.perturb_mask, largest=False, tie_tol=1e-11)
        current = totals[rows, j]
        improves = totals[rows, j_best] < current - 1e-11 * (1 + current.abs())
        if not improves.any():
            break
        j = torch.where(improves, j_best, j)
    else:
        raise RuntimeError(f"adversary policy iteration did not settle in {max_iter} rounds")
    kernel = choose(samdp, j)
    return OptimalAdversaryResult(sparse=kernel, shown=kernel.index[:, 0], values=v,
                                  value=float(samdp.initial @ v), iterations=it)


class OptimalAdversary(Adversary):
    """The exact optimal adversary nu*(pi) for the agent's policy and reward (Eq. 6)."""

    name = "optimal"
    adaptive = True

    def __init__(self, *, tol: float = 1e-10):
        self.tol = tol

    def _attack(self, samdp, *, policy, reward, values, q, reward_on) -> PerturbationKernel:
        return solve_optimal_adversary(
            samdp, require(policy, "the agent's policy", "optimal"),
            require(reward, "the agent's reward", "optimal"), reward_on=reward_on,
            tol=self.tol).sparse
