"""Value iteration on the clean MDP (Eq. 2): the optimal policy without an adversary."""

from __future__ import annotations

import torch
from torch import Tensor

from ..samdp import TabularSAMDP, expected_next_value
from ..samdp.operators import (
    _check_reward,
    _tolerance_reached,
    policy_evaluation_dense,
    use_dense,
)
from .result import PolicyResult

__all__ = ["POLICY_ITERATION_MAX_STATES", "value_iteration"]

#: up to this many states value iteration runs policy iteration with dense solves, which is
#: faster there (slippery grids, one thread: 25 states 8 vs 24 ms, 100 states 10 vs 30 ms;
#: at 256 states the sweeps win, 67 vs 50 ms, at 400 280 vs 45 ms)
POLICY_ITERATION_MAX_STATES = 150


def value_iteration(samdp: TabularSAMDP, reward: Tensor, *, tol: float = 1e-10,
                    max_iter: int = 100_000) -> PolicyResult:
    """Optimal values and a deterministic greedy policy of the clean MDP.

    V <- R + gamma * max_a sum_s' P(s'|s,a) V(s') (the Bellman optimality operator; the
    policy is optimal in every state, Eq. 2). Ties go to the lowest action index.

    Problems of up to :data:`POLICY_ITERATION_MAX_STATES` states, and
    those up to :data:`~neural_samm.samdp.operators.HIGH_GAMMA_DENSE_MAX_STATES` at a
    discount of :data:`~neural_samm.samdp.operators.HIGH_GAMMA` or more (where the sweeps
    cannot converge in floating point; :func:`~neural_samm.samdp.operators.use_dense`), run
    policy iteration with dense evaluations instead (Howard's: exact in a finite number of
    improvements, at most ``max_iter``), which reaches the same optimal values: a handful of
    small solves instead of hundreds of sweeps (the exact solvers call this for every start
    of every inner solve).

    Args:
        samdp: the problem (its perturbation sets are ignored).
        reward: ``[S]`` state reward.

    Returns:
        :class:`PolicyResult` with a one-hot ``policy [S, A]``.
    """
    r = _check_reward(samdp, reward)
    if use_dense(samdp) or samdp.num_states <= POLICY_ITERATION_MAX_STATES:
        v = _policy_iteration(samdp, r, max_iter)
    else:
        v = r.clone()
        for _ in range(1, max_iter + 1):
            v_new = r + samdp.gamma * expected_next_value(samdp, v).max(1).values
            delta = float((v_new - v).abs().max())
            v = v_new
            if _tolerance_reached(delta, samdp.gamma, tol):
                break
        else:
            raise RuntimeError(f"value_iteration did not reach tol={tol} in {max_iter} "
                               "backups")
    policy = _greedy(samdp, v)
    return PolicyResult(policy=policy, value=float(samdp.initial @ v), values=v,
                        method="value_iteration", history=(float(samdp.initial @ v),),
                        restarts=(float(samdp.initial @ v),))


def _greedy(samdp: TabularSAMDP, v: Tensor) -> Tensor:
    """``[S, A]`` one-hot greedy policy for V (ties, to a relative 1e-12, to the lowest
    action index)."""
    q = expected_next_value(samdp, v)
    best = q >= q.max(1, keepdim=True).values - 1e-12 * (1 + q.abs())
    action = best.to(torch.int8).argmax(1)
    return torch.nn.functional.one_hot(action, samdp.num_actions).to(torch.float64)


def _policy_iteration(samdp: TabularSAMDP, r: Tensor, max_iter: int) -> Tensor:
    """Optimal values by policy iteration with dense evaluations (the high-discount path):
    stops when the greedy policy of the values no longer changes."""
    policy = _greedy(samdp, r)
    for _ in range(max_iter):
        v = policy_evaluation_dense(samdp, policy, r).v
        improved = _greedy(samdp, v)
        if torch.equal(improved, policy):
            return v
        policy = improved
    raise RuntimeError(f"value_iteration (policy iteration) did not settle in {max_iter} "
                       "improvements")
