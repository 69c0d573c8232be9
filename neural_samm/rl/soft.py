"""Soft-optimal control (maximum causal entropy, Ziebart et al. 2010) on SA-MDPs.

Without an adversary, :func:`soft_value_iteration` solves the soft Bellman equations in the
project's state-reward convention:

    Q(s, a) = R(s) + gamma * sum_s' P(s' | s, a) V(s')
    V(s)    = T * log sum_a exp(Q(s, a) / T),        pi(a | s) = exp((Q(s, a) - V(s)) / T)

(terminal states have V = R(s), as in the exact solvers). As T -> 0 it becomes value
iteration (Eq. 2). V is the optimum of E[sum_t gamma^t (R(s_t) + T H(pi(. | s_t)))].

With an adversary nu (a fixed :class:`~neural_samm.samdp.PerturbationKernel`), the *soft
expert of an SA-MDP* is defined as the MaxEnt analogue of the paper's expert, whose policy
is fixed and fed the shown state nu(s): it plans softly on the true states with the reward
it collects under nu (``reward_on``: ``believed`` gives R_nu(s) = sum_o nu(o | s) R(o),
``true_state`` gives R(s); :func:`~neural_samm.samdp.effective_reward`), and acts on what it
is shown, a ~ pi(. | o), o ~ nu(. | s). ``values_under_attack`` is the (entropy-free) value
of that behaviour, V_{pi o nu} of Eq. 4. This is not the soft-optimal *observation* policy
against nu (a partially observed problem without a closed form); ``docs/equations.md``
states the definition. The sweeps reuse the exact solvers' sparse tables, so the cost per
sweep is that of a policy-evaluation backup (10^6 states scale the same way).

Two solvers of the same fixed point (``solver``): ``iteration``, the sweeps above (a
gamma-contraction: about log(tol) / log(gamma) sweeps, 250-330 at gamma 0.9 and tol 1e-13);
``newton``, Newton's method on V - B(V) = 0, whose Jacobian is I - gamma P_pi with pi the
current soft policy, so each step is soft policy iteration, V <- (I - gamma P_pi)^{-1}
(R + T H(pi)): monotone and quadratically convergent, a handful of linear solves (dense up
to :data:`NEWTON_MAX_STATES` states, sparse LU beyond,
:class:`~neural_samm.samdp.operators.SparseSolve`). ``auto`` takes ``newton`` up to
:data:`NEWTON_MAX_STATES` states and ``iteration`` beyond, except at a discount of
:data:`~neural_samm.samdp.operators.HIGH_GAMMA` or more, where it takes ``newton`` at every
size (the sweeps need about log(tol) / log(gamma) backups and cannot certify their
tolerance there; :mod:`neural_samm.samdp.operators`). Both stop on the same sup-norm bound of
the error of V.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP, expected_next_value, policy_evaluation
from ..samdp.operators import (
    HIGH_GAMMA,
    SparseSolve,
    _flat_dynamics,
    _tolerance_reached,
    check_reward_on,
    effective_reward,
)
from ..samdp.threads import small_problem_single_threaded

__all__ = ["NEWTON_MAX_STATES", "SOFT_SOLVERS", "SoftResult", "soft_value_iteration"]

SOFT_SOLVERS = ("auto", "iteration", "newton")
#: largest problem ``solver="auto"`` solves by Newton steps below HIGH_GAMMA, and the largest
#: whose Newton steps are dense S x S solves (sparse LU beyond)
NEWTON_MAX_STATES = 2048


@dataclass(frozen=True)
class SoftResult:
    """A soft-optimal policy.

    Attributes:
        policy: ``[S, A]`` pi(a | o), a row per *observation* (with no adversary, per state).
        values: ``[S]`` soft values V of the planning MDP.
        q: ``[S, A]`` soft action values.
        values_under_attack: ``[S]`` V_{pi o nu} (Eq. 4) of the policy fed shown states, on
            the reward it collects (``None`` without an adversary).
        iterations: soft backups used.
    """

    policy: Tensor
    values: Tensor
    q: Tensor
    values_under_attack: Tensor | None
    iterations: int


@small_problem_single_threaded
def soft_value_iteration(samdp: TabularSAMDP, reward: Tensor,
                         adversary_kernel: PerturbationKernel | Tensor | None = None, *,
                         temperature: float = 1.0, reward_on: str = "believed",
                         tol: float = 1e-10, max_iter: int = 100_000,
                         init: Tensor | None = None, solver: str = "auto",
                         value_under_attack: bool = True) -> SoftResult:
    """Soft value iteration (module docs).

    Args:
        samdp: the problem.
        reward: ``[S]`` state reward R.
        adversary_kernel: ``None`` (no attack), a kernel, or a dense ``[S, S]`` nu.
        temperature: T > 0 (the entropy weight).
        reward_on: where the expert collects its reward under the adversary.
        tol: sup-norm accuracy of V (the soft backup is a gamma-contraction).
        max_iter: backups (or Newton steps) before giving up (``RuntimeError``).
        solver: ``auto``, ``iteration`` or ``newton`` (module docs).
        init: ``[S]`` the values to start from (default R): a warm start, e.g. the previous
            solve's ``values`` for a nearby reward; the fixed point, and so the result to
            ``tol``, does not depend on it.
        value_under_attack: also evaluate ``values_under_attack`` (one policy evaluation;
            ``False`` leaves it ``None``, for callers that only need the policy).
    """
    if solver not in SOFT_SOLVERS:
        raise ValueError(f"solver must be one of {', '.join(SOFT_SOLVERS)}; got {solver!r}")
    T = float(temperature)
    if isinstance(temperature, bool) or not (math.isfinite(T) and T > 0):
        raise ValueError(f"temperature must be a finite number > 0, got {temperature!r}")
    reward_on = check_reward_on(reward_on)
    attacked = adversary_kernel is not None
    kernel = samdp.as_kernel(adversary_kernel)
    r = effective_reward(samdp, reward, kernel, reward_on)
    gamma = samdp.gamma
    terminal = samdp.terminal
    if init is None:
        v = r.clone()
    else:
        if init.shape != r.shape:
            raise ValueError(f"init must have shape {tuple(r.shape)}, got {tuple(init.shape)}")
        v = torch.where(terminal, r, init.to(r))
    newton = solver == "newton" or (solver == "auto" and (
        samdp.num_states <= NEWTON_MAX_STATES or gamma >= HIGH_GAMMA))
    v, it = (_newton if newton else _iterate)(samdp, r, v, T, tol, max_iter)
    q = r.unsqueeze(1) + gamma * expected_next_value(samdp, v)
    policy = torch.softmax(q / T, dim=1)
    under = None
    if attacked and value_under_attack:
        under = policy_evaluation(samdp, policy, reward, kernel, reward_on=reward_on).v
    return SoftResult(policy=policy, values=v, q=q, values_under_attack=under, iterations=it)


def _soft_backup(samdp: TabularSAMDP, r: Tensor, v: Tensor, T: float) -> tuple[Tensor, Tensor]:
    """``(B(V) [S], Q [S, A])``: the soft backup, R on terminal states."""
    q = r.unsqueeze(1) + samdp.gamma * expected_next_value(samdp, v)
    return torch.where(samdp.terminal, r, T * torch.logsumexp(q / T, dim=1)), q


def _iterate(samdp: TabularSAMDP, r: Tensor, v: Tensor, T: float, tol: float,
             max_iter: int) -> tuple[Tensor, int]:
    for it in range(1, max_iter + 1):
        v_new, _ = _soft_backup(samdp, r, v, T)
        delta = float((v_new - v).abs().max())
        v = v_new
        if _tolerance_reached(delta, samdp.gamma, tol):
            return v, it
    raise RuntimeError(f"soft_value_iteration did not reach tol={tol} in {max_iter} backups")


def _newton(samdp: TabularSAMDP, r: Tensor, v: Tensor, T: float, tol: float,
            max_iter: int) -> tuple[Tensor, int]:
    """Newton's method on V - B(V) = 0 (module docs): each step evaluates the current soft
    policy exactly by a dense solve (a sparse LU solve above :data:`NEWTON_MAX_STATES`
    states). Stops when the residual bounds the error of V:
    ||V - V*|| <= ||B(V) - V|| / (1 - gamma) <= tol, where the residual bound is floored at
    16 ulps of max |V| (a tol below the rounding of V, e.g. 1e-13 for values of 50, cannot be
    certified by any residual). Should the residual stall within a factor 1e6 of that floor,
    the contraction sweeps finish from where Newton stopped."""
    S, gamma = samdp.num_states, samdp.gamma
    dense = S <= NEWTON_MAX_STATES
    if dense:
        eye = torch.eye(S, dtype=v.dtype, device=v.device)
    eps = torch.finfo(v.dtype).eps
    last = math.inf
    for it in range(1, max_iter + 1):
        bv, q = _soft_backup(samdp, r, v, T)
        residual = float((bv - v).abs().max())
        floor = 16 * eps * max(1.0, float(bv.abs().max()))
        if residual <= max(tol * (1.0 - gamma), floor) or gamma == 0.0:
            return bv, it
        if residual > 0.5 * last and residual < 1e6 * floor:  # stalled near rounding
            v, more = _iterate(samdp, r, bv, T, tol, max_iter - it)
            return v, it + more
        last = residual
        pi = torch.softmax(q / T, dim=1)
        weights, succ = _flat_dynamics(samdp, pi)  # zero rows from terminal states
        # B(V) = R + gamma P_pi V + T H(pi) on non-terminal states: solve for pi's soft value
        if dense:
            p_pi = torch.zeros(S, S, dtype=v.dtype, device=v.device).scatter_add_(1, succ,
                                                                                 weights)
            v = torch.linalg.solve(eye - gamma * p_pi, bv - gamma * (p_pi @ v))
        else:
            rhs = bv - gamma * (weights * v[succ]).sum(1)
            v = SparseSolve(weights, succ, gamma).values(rhs)
    raise RuntimeError(f"soft_value_iteration (newton) did not reach tol={tol} in "
                       f"{max_iter} steps")
