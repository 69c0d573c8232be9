"""Value iteration on the clean MDP (Eq. 2): the optimal policy without an adversary."""

from __future__ import annotations

import torch
from torch import Tensor

from ..samdp import TabularSAMDP, expected_next_value
from ..samdp.operators import (
    IMPROVEMENT_BACKUPS,
    _check_reward,
    _tolerance_reached,
    factorised,
    policy_evaluation_dense,
    sparse_solve,
    use_dense,
    use_sparse,
)
from ..samdp.threads import small_problem_single_threaded
from .result import PolicyResult

__all__ = ["POLICY_ITERATION_MAX_STATES", "value_iteration"]

#: up to this many states value iteration runs policy iteration with dense solves, which is
#: faster there (slippery grids, one thread: 25 states 8 vs 24 ms, 100 states 10 vs 30 ms;
#: at 256 states the sweeps win, 67 vs 50 ms, at 400 280 vs 45 ms)
POLICY_ITERATION_MAX_STATES = 150


@small_problem_single_threaded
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
    of every inner solve). Larger problems at such a discount
    (:func:`~neural_samm.samdp.operators.use_sparse`), and at any discount those of more
    than :data:`~neural_samm.samdp.operators.DENSE_MAX_STATES` and at most
    :data:`~neural_samm.samdp.operators.SPARSE_MAX_STATES` states
    whose LU factors stay sparse (:func:`~neural_samm.samdp.operators.factorised`: about
    1.7x faster than the sweeps on 24 x 24 and 32 x 32 grids at gamma 0.9), run policy
    iteration with sparse LU evaluations and a lookahead improvement
    (:func:`_sparse_policy_iteration`); the sweeps remain between
    :data:`POLICY_ITERATION_MAX_STATES` and ``DENSE_MAX_STATES`` states, above
    ``SPARSE_MAX_STATES`` and on structures that fill in.

    Args:
        samdp: the problem (its perturbation sets are ignored).
        reward: ``[S]`` state reward.

    Returns:
        :class:`PolicyResult` with a one-hot ``policy [S, A]``.
    """
    r = _check_reward(samdp, reward)
    if use_dense(samdp) or samdp.num_states <= POLICY_ITERATION_MAX_STATES:
        v = _policy_iteration(samdp, r, max_iter)
    elif use_sparse(samdp) or factorised(samdp):
        v = _sparse_policy_iteration(samdp, r, max_iter)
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


def _improve(samdp: TabularSAMDP, v: Tensor, action: Tensor) -> Tensor:
    """``[S]`` long: ``action`` switched, where the greedy action for V beats it by more than
    :func:`_greedy`'s tie tolerance, to that action (the lowest index among the best); on
    ties the current action stays."""
    q = expected_next_value(samdp, v)
    best = q.max(1, keepdim=True).values
    first = (q >= best - 1e-12 * (1 + q.abs())).to(torch.int8).argmax(1)
    current = q.gather(1, action.unsqueeze(1))
    better = (current < best - 1e-12 * (1 + best.abs())).squeeze(1)
    return torch.where(better, first, action)


def _sparse_policy_iteration(samdp: TabularSAMDP, r: Tensor, max_iter: int) -> Tensor:
    """Optimal values (Eq. 2) of a large problem at a high discount: policy iteration whose
    evaluations are sparse LU solves (:func:`~neural_samm.samdp.operators.sparse_solve`).

    Two changes to :func:`_policy_iteration`, both for size:

    - A policy switches only where another action is better beyond the tie tolerance (ties
      keep the current action; the adversary's policy iteration does the same). At gamma
      0.9999 values are ~10^4 and a grid has thousands of actions within that tolerance of
      each other; Howard's step towards the lowest tied index there kept changing the
      policy for 30+ more evaluations on a 316 x 316 grid, at values equal to a relative
      10^-11.
    - The improvement is greedy after :data:`~neural_samm.samdp.operators.IMPROVEMENT_BACKUPS`
      Bellman optimality backups of the evaluated values (h-greedy policy iteration with h = k + 1,
      Efroni, Dalal, Scherrer and Mannor 2018, "Beyond the one-step greedy approach in reinforcement
      learning"): V_pi <= T V_pi, so the backups rise monotonically towards V* and their greedy
      policy pi' has V_pi' >= T^(k+1) V_pi >= V_pi. Without it a deterministic grid needs about one
      evaluation per cell of its diameter (198 on 100 x 100), since a policy's values carry no
      information beyond the states from which it reaches the reward. Once the lookahead stops
      raising V (or changes nothing), the remaining rounds are one-step.

    The stopping test is the one-step test on V_pi itself (no action better beyond the
    tolerance), so the values returned are those of an optimal policy.
    """
    action = _greedy(samdp, r).argmax(1)
    lookahead, previous = True, None
    for _ in range(max_iter):
        policy = torch.nn.functional.one_hot(action, samdp.num_actions).to(torch.float64)
        v = sparse_solve(samdp, policy).values(r)
        improved = _improve(samdp, v, action)
        if torch.equal(improved, action):
            return v
        if lookahead and previous is not None and not bool(
                (v > previous + 1e-12 * (1 + v.abs())).any()):
            lookahead = False  # no progress from the lookahead: one-step from here
        if lookahead:
            previous, w = v, v
            for _ in range(IMPROVEMENT_BACKUPS):
                w = r + samdp.gamma * expected_next_value(samdp, w).max(1).values
            ahead = _improve(samdp, w, action)
            if torch.equal(ahead, action):
                lookahead = False
            else:
                improved = ahead
        action = improved
    raise RuntimeError(f"value_iteration (sparse policy iteration) did not settle in "
                       f"{max_iter} improvements")
