"""The optimal adversary for a fixed policy (Theorem 1, Eq. 6).

For a fixed observation policy pi, the adversary faces an ordinary MDP whose actions at s
are the states of B(s) (Zhang et al. 2020, Lemma 1), so a deterministic stationary optimal
adversary exists and one adversary is worst in every state at once. It is found by value
iteration on the optimal-adversary Bellman operator of Eq. 6:

    (T^pi V)(s) = min_{s_hat in B(s)} r(s, s_hat)
                  + gamma * sum_a pi(a | s_hat) sum_s' P(s'|s, a) V(s')

with r(s, s_hat) = R(s) for ``reward_on="true_state"`` and R(s_hat) for ``"believed"``.
Policy iteration over the adversary's deterministic choices solves the same fixed point
exactly (each evaluation a linear solve of Eq. 4 for pi o nu); it is the default on small
problems and at discounts of :data:`~neural_samm.samdp.operators.HIGH_GAMMA` or more, where
the backups cannot reach their tolerance in floating point (see
:mod:`neural_samm.samdp.operators`). Its evaluations are dense up to
:data:`~neural_samm.samdp.operators.HIGH_GAMMA_DENSE_MAX_STATES` states and sparse LU solves
beyond.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP, expected_next_value, fused
from ..samdp.fused import fused_enabled
from ..samdp.operators import (
    HIGH_GAMMA,
    HIGH_GAMMA_DENSE_MAX_STATES,
    IMPROVEMENT_BACKUPS,
    SparseSolve,
    _check_policy,
    _check_reward,
    _tolerance_reached,
    action_average,
    check_reward_on,
)
from ..samdp.threads import small_problem_single_threaded
from ._select import choose, first_best
from .base import Adversary, require

__all__ = ["OptimalAdversary", "OptimalAdversaryResult", "solve_optimal_adversary"]


@dataclass(frozen=True)
class OptimalAdversaryResult:
    """The optimal adversary nu*(pi) and the values it leaves the agent.

    Attributes:
        sparse: the deterministic kernel as a :class:`PerturbationKernel`.
        shown: ``[S]`` long, nu*(s), the state shown at each true state.
        values: ``[S]`` V_{pi o nu*}(s), the agent's values under the optimal attack.
        value: E_{s ~ P0} V_{pi o nu*}(s), the RSO objective of Eq. 8 at pi.
        iterations: full Bellman backups of T^pi (value iteration) or policy-iteration
            rounds.
        sweeps: all sweeps over the states, evaluation sweeps included.
    """

    sparse: PerturbationKernel
    shown: Tensor
    values: Tensor
    value: float
    iterations: int
    sweeps: int = 0

    @property
    def kernel(self) -> Tensor:
        """``[S, S]`` dense nu*(s_hat | s) (small problems; use ``sparse`` for large ones)."""
        return self.sparse.dense()


#: problems up to this many states use policy iteration (dense solves) by default
POLICY_ITERATION_MAX_STATES = 500
SOLVERS = ("auto", "value_iteration", "policy_iteration")


@small_problem_single_threaded
def solve_optimal_adversary(samdp: TabularSAMDP, policy: Tensor, reward: Tensor, *,
                            reward_on: str = "true_state", tol: float = 1e-10,
                            max_iter: int = 100_000, solver: str = "auto", check: bool = True
                            ) -> OptimalAdversaryResult:
    """The optimal adversary nu*(pi) via the optimal-adversary Bellman operator (Eq. 6).

    ``solver="value_iteration"`` iterates T^pi to ``tol`` (scales to millions of states);
    ``"policy_iteration"`` alternates exact evaluation of the adversary (dense up to
    :data:`~neural_samm.samdp.operators.HIGH_GAMMA_DENSE_MAX_STATES` states, sparse LU
    beyond) with greedy improvement under T^pi and stops when the adversary no longer
    changes (exact); ``"auto"`` picks policy iteration up to
    ``POLICY_ITERATION_MAX_STATES`` states and, at a discount of
    :data:`~neural_samm.samdp.operators.HIGH_GAMMA` or more, at every size (module docs).

    Args:
        samdp: the SA-MDP.
        policy: ``[S, A]`` observation policy pi(a | s_hat).
        reward: ``[S]`` state reward.
        reward_on: ``"true_state"`` (R(s), Eq. 6) or ``"believed"`` (R(s_hat)).
        tol: sup-norm accuracy of the values (value iteration).
        solver: ``"auto"``, ``"value_iteration"`` or ``"policy_iteration"``.
        check: validate ``policy`` and ``reward``. ``False`` is for solvers that call this
            thousands of times on tables they built themselves (the RSO ascent, on softmax
            policies): the caller guarantees a float64 ``[S, A]`` table of distributions and
            a finite float64 ``[S]`` reward on the problem's device, and the result is the
            same without the dozen checking operations per call.

    Returns:
        :class:`OptimalAdversaryResult`; ties between shown states go to the first entry
        of B(s).

    Cost: ``O(S * (A * M + J * A))`` per backup, ``O(S * J * A)`` memory.
    """
    reward_on = check_reward_on(reward_on)
    if check:
        policy = _check_policy(samdp, policy)
        reward = _check_reward(samdp, reward)
    if reward_on == "true_state":
        r = reward.unsqueeze(1).expand(samdp.perturb_set.shape)
    else:
        r = reward[samdp.perturb_set]
    inf = torch.finfo(torch.float64).max
    invalid = ~samdp.perturb_mask
    gamma = samdp.gamma
    v = (r.masked_fill(invalid, inf)).min(1).values

    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {', '.join(SOLVERS)}; got {solver!r}")
    if solver == "policy_iteration" or (solver == "auto" and (
            samdp.num_states <= POLICY_ITERATION_MAX_STATES or gamma >= HIGH_GAMMA)):
        pi_shown = policy[samdp.perturb_set]  # [S, J, A]

        def backup(v: Tensor) -> Tensor:
            ev = expected_next_value(samdp, v)  # [S, A]
            return r + gamma * torch.bmm(pi_shown, ev.unsqueeze(2)).squeeze(2)  # "sja,sa->sj"

        return _policy_iteration(samdp, policy, r, backup, max_iter=max_iter)
    v, it, sweeps, totals = _value_iteration(samdp, policy, r, v, tol=tol, max_iter=max_iter)
    j = first_best(totals, samdp.perturb_mask, largest=False, tie_tol=1e-11)
    kernel = choose(samdp, j)
    return OptimalAdversaryResult(sparse=kernel, shown=kernel.index[:, 0], values=v,
                                  value=float(samdp.initial @ v), iterations=it,
                                  sweeps=sweeps)


#: rows per chunk of the value-iteration backup: temporaries stay small (cache-friendly,
#: and below glibc's mmap threshold, so no fresh pages are faulted in every backup)
_CHUNK_ELEMENTS = 1 << 20
#: evaluation sweeps with the adversary held fixed between two full backups (modified
#: policy iteration; each costs about a fifth of a full backup)
_EVALUATION_SWEEPS = 20


def _value_iteration(samdp: TabularSAMDP, policy: Tensor, r: Tensor, v: Tensor, *,
                     tol: float, max_iter: int) -> tuple[Tensor, int, int, Tensor]:
    """Fixed point of T^pi (Eq. 6) by modified policy iteration, in row chunks.

    Alternates one full backup of T^pi (which also picks the minimising shown state j)
    with ``_EVALUATION_SWEEPS`` backups of the fixed adversary j. Stops when a full backup
    moves V by at most ``tol * (1 - gamma) / gamma`` (so ||V - V*|| <= tol). Returns
    (V, full backups, all sweeps, the totals ``[S, J]`` of one more backup of V, from which
    the caller picks the adversary). The policy of the shown states, ``[S, J, A]``, is
    never held whole: ``W`` is built chunk by chunk (at 10^7 states that table alone is
    1.6 GB).
    """
    S, J = samdp.perturb_set.shape
    gamma = samdp.gamma
    succ, P = samdp.successors()  # [S, K], [S, A, K]
    K = succ.shape[1]
    step = max(1, _CHUNK_ELEMENTS // (J * K + K))
    chunks = [(lo, min(S, lo + step)) for lo in range(0, S, step)]
    # W[s, j, k] = sum_a pi(a | B(s)_j) P(succ[s, k] | s, a): fixed while pi is
    W = torch.empty(S, J, K, dtype=torch.float64, device=v.device)
    for lo, hi in chunks:
        torch.bmm(policy[samdp.perturb_set[lo:hi]], P[lo:hi], out=W[lo:hi])
    # invalid entries of B(s) can never be the minimum
    r_pen = r.masked_fill(~samdp.perturb_mask, float("inf")).unsqueeze(2).contiguous()

    def totals(v: Tensor) -> Tensor:  # [S, J]: r + gamma * T^pi's expectation, by chunks
        out = torch.empty(S, J, dtype=torch.float64, device=v.device)
        for lo, hi in chunks:
            out[lo:hi] = torch.baddbmm(r[lo:hi].unsqueeze(2), W[lo:hi],
                                       v[succ[lo:hi]].unsqueeze(2), alpha=gamma).squeeze(2)
        return out

    v_new = torch.empty_like(v)
    j = torch.zeros(S, dtype=torch.long, device=v.device)
    sweeps = 0
    fuse = fused_enabled(S, v.device)  # one compiled loop per sweep (neural_samm.samdp.fused)
    for it in range(1, max_iter + 1):
        if fuse:
            v_new, j = fused.min_backup(W, succ, v, r_pen.squeeze(2), gamma)
        else:
            for lo, hi in chunks:  # a full backup of T^pi, remembering the minimising j
                total = torch.baddbmm(r_pen[lo:hi], W[lo:hi], v[succ[lo:hi]].unsqueeze(2),
                                      alpha=gamma).squeeze(2)
                v_new[lo:hi], j[lo:hi] = total.min(1)
        delta = float((v_new - v).abs().max())
        v, v_new = v_new, v
        sweeps += 1
        if _tolerance_reached(delta, gamma, tol):
            return v, it, sweeps, totals(v)
        # modified policy iteration: cheap evaluation sweeps with the adversary held at j
        w_j = W.gather(1, j.view(S, 1, 1).expand(S, 1, K)).squeeze(1)  # [S, K]
        r_j = r_pen.squeeze(2).gather(1, j.unsqueeze(1)).squeeze(1)
        for _ in range(_EVALUATION_SWEEPS):
            if fuse:
                v_new = fused.backup(w_j, succ, v, r_j, gamma)
            else:
                for lo, hi in chunks:
                    v_new[lo:hi] = r_j[lo:hi] + gamma * (w_j[lo:hi] * v[succ[lo:hi]]).sum(1)
            v, v_new = v_new, v
        sweeps += _EVALUATION_SWEEPS
    raise RuntimeError(f"optimal adversary did not reach tol={tol} in {max_iter} backups")


def _policy_iteration(samdp: TabularSAMDP, policy: Tensor, r: Tensor, backup, *,
                      max_iter: int) -> OptimalAdversaryResult:
    """Policy iteration for the adversary's MDP (actions = B(s)), the fixed point of Eq. 6;
    exact.

    Up to :data:`~neural_samm.samdp.operators.HIGH_GAMMA_DENSE_MAX_STATES` states each evaluation is
    a dense solve; beyond, a sparse LU solve (:class:`~neural_samm.samdp.operators.SparseSolve`),
    and each improvement is taken after :data:`~neural_samm.samdp.operators.IMPROVEMENT_BACKUPS`
    backups of T^pi from the evaluated values (a multi-step lookahead, as in
    :func:`neural_samm.rl.value_iteration._sparse_policy_iteration`: V_nu >= T^pi V_nu, so the
    backups fall monotonically towards V* and their greedy adversary does at least as well as nu;
    once they stop lowering V the rounds are one-step). The stopping test is always the one-step
    test on the evaluated values.
    """
    S = samdp.num_states
    rows = torch.arange(S, device=samdp.device)
    # the first member of each B(s): column 0 may be padding (a TabularSAMDP does not require
    # B(s)[0] to be valid), and _improve only leaves a column for a strictly better one
    j = samdp.perturb_mask.to(torch.int8).argmax(1)
    sparse = S > HIGH_GAMMA_DENSE_MAX_STATES
    if sparse:
        succ, P_succ = samdp.successors()  # [S, K], [S, A, K], zero from terminal states
        # W[s, j, k] = sum_a pi(a | B(s)_j) P(succ[s, k] | s, a): T^pi as one batched
        # product (half the time of ``backup`` at 10^5 states)
        W = torch.bmm(policy[samdp.perturb_set], P_succ)
        r_col = r.unsqueeze(2)

        def backup(v: Tensor) -> Tensor:
            return torch.baddbmm(r_col, W, v[succ].unsqueeze(2), alpha=samdp.gamma).squeeze(2)
    else:
        P = samdp.dense_transitions() * (~samdp.terminal).view(-1, 1, 1)
        eye = torch.eye(S, dtype=torch.float64, device=samdp.device)
    inf = torch.finfo(torch.float64).max
    lookahead, previous, sweeps = sparse, None, 0
    for it in range(1, max_iter + 1):
        if sparse:
            v = SparseSolve(W[rows, j], succ, samdp.gamma).values(r[rows, j])
        else:
            shown = samdp.perturb_set[rows, j]
            P_pi = action_average(policy[shown], P)
            v = torch.linalg.solve(eye - samdp.gamma * P_pi, r[rows, j])
        totals = backup(v)
        sweeps += 1
        j_new = _improve(samdp, totals, j)
        if torch.equal(j_new, j):
            break
        if lookahead and previous is not None and not bool(
                (v < previous - 1e-11 * (1 + v.abs())).any()):
            lookahead = False  # no progress from the lookahead: one-step from here
        if lookahead:
            previous, w = v, v
            for _ in range(IMPROVEMENT_BACKUPS):
                w = backup(w).masked_fill(~samdp.perturb_mask, inf).min(1).values
            sweeps += IMPROVEMENT_BACKUPS
            ahead = _improve(samdp, backup(w), j)
            if torch.equal(ahead, j):
                lookahead = False
            else:
                j_new = ahead
        j = j_new
    else:
        raise RuntimeError(f"adversary policy iteration did not settle in {max_iter} rounds")
    kernel = choose(samdp, j)
    return OptimalAdversaryResult(sparse=kernel, shown=kernel.index[:, 0], values=v,
                                  value=float(samdp.initial @ v), iterations=it,
                                  sweeps=sweeps)


def _improve(samdp: TabularSAMDP, totals: Tensor, j: Tensor) -> Tensor:
    """``[S]`` long: the choice ``j``, switched where the first best entry of B(s) under the
    backed-up ``totals [S, J]`` lowers the total beyond a relative 1e-11 (ties keep j)."""
    rows = torch.arange(j.shape[0], device=j.device)
    j_best = first_best(totals, samdp.perturb_mask, largest=False, tie_tol=1e-11)
    current = totals[rows, j]
    improves = totals[rows, j_best] < current - 1e-11 * (1 + current.abs())
    return torch.where(improves, j_best, j)


class OptimalAdversary(Adversary):
    """The exact optimal adversary nu*(pi) for the agent's policy and reward (Eq. 6).

    Its expert is RSO-robust (Eq. 8: the policy meets its own optimal adversary). On a grid
    environment it samples a given kernel (e.g. ``solve_optimal_adversary(...).sparse``
    against a fixed policy): the optimal adversary of a policy still being learned is not
    available step by step.
    """

    name = "optimal"
    needs = frozenset({"kernel"})
    adaptive = True
    expert = "robust"
    summary = "the exact optimal adversary against the agent's policy (Theorem 1, Eq. 6)"

    def __init__(self, *, tol: float = 1e-10):
        super().__init__()  # no config keys: the solve is exact (tol: value iteration's)
        self.tol = tol

    def _attack(self, samdp, *, policy, reward, values, q, reward_on) -> PerturbationKernel:
        return solve_optimal_adversary(
            samdp, require(policy, "the agent's policy", "optimal"),
            require(reward, "the agent's reward", "optimal"), reward_on=reward_on,
            tol=self.tol).sparse

    def _grid_attack(self, grid, obs_mode, *, q_network, kernel, seed):
        from .env_attacks import KernelAttack

        return KernelAttack(kernel, grid, obs_mode, seed=seed, name=self.name)
