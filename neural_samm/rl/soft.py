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
(R + T H(pi)): monotone and quadratically convergent, a handful of linear solves with the
Jacobian factorised (:class:`PolicySystem`: dense LU up to :data:`NEWTON_MAX_STATES` states,
sparse LU beyond, :class:`~neural_samm.samdp.operators.SparseSolve`). A factorisation is
reused for the next steps (chord steps, V <- V + J_old^{-1} (B(V) - V)) as long as each
shrinks the residual ||B(V) - V|| at least :data:`CHORD_CONTRACTION`-fold; a step that does
not is refactorised at the current policy (and one that made the residual grow is undone
first). The last factorisation comes back in :attr:`SoftResult.system`: the next solve of
a nearby reward can start from it (``system=``), and the occupancy of the result's policy
is a few refinement steps with it (:meth:`PolicySystem.occupancy`). ``auto`` takes
``newton`` up to :data:`NEWTON_AUTO_MAX_STATES` states and ``iteration`` beyond, and hands
over to the sweeps after the first Newton step when the sparse factorisation fills in more
than :data:`NEWTON_FILL_PER_STATE` entries per state (dynamics that jump across the state
space; the returned ``system`` remembers it, so a solve started from it sweeps at once);
at a discount of :data:`~neural_samm.samdp.operators.HIGH_GAMMA` or more it takes
``newton`` at every size and never hands over (the sweeps need about log(tol) / log(gamma)
backups and cannot certify their tolerance there; :mod:`neural_samm.samdp.operators`).
Cold solves at gamma 0.9, tol 1e-13 on one core (n x n grids; random MDPs with 8 random
successors a state): grid 2,500 states sweeps 78 ms, Newton 19 ms; 10^4: 245 / 74 ms;
10^5: 3.5 / 2.2 s; random 2,000 states: sweeps 94 ms, Newton 871 ms (fill 770 a state).
Both stop on the same
sup-norm bound of the error of V, so the result does not depend on the solver, the start or
the reused factorisation beyond ``tol``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP, expected_next_value, policy_evaluation
from ..samdp.operators import (
    FILL_PER_STATE_MAX,
    HIGH_GAMMA,
    SparsePattern,
    SparseSolve,
    Sweeper,
    _flat_dynamics,
    _tolerance_reached,
    check_reward_on,
    effective_reward,
)
from ..samdp.threads import small_problem_single_threaded

__all__ = ["CHORD_CONTRACTION", "NEWTON_AUTO_MAX_STATES", "NEWTON_FILL_PER_STATE",
           "NEWTON_MAX_STATES", "SOFT_SOLVERS", "PolicySystem", "SoftResult",
           "soft_value_iteration"]

SOFT_SOLVERS = ("auto", "iteration", "newton")
#: largest problem whose Newton steps factorise I - gamma P_pi densely (LU); sparse LU beyond.
#: One cold Newton solve on n x n grids at gamma 0.9, tol 1e-13, one core (7 steps): dense
#: 16 ms at 400 states, 300 ms at 1024, 1.4 s at 2025; sparse LU 24 ms at 2116 states
NEWTON_MAX_STATES = 400
#: largest problem ``solver="auto"`` solves by Newton steps below HIGH_GAMMA (sweeps beyond)
NEWTON_AUTO_MAX_STATES = 100_000
#: below HIGH_GAMMA, ``auto`` hands over to the sweeps when a sparse factorisation holds more
#: than this many entries (L and U) per state (module docs): the operators' threshold,
#: :data:`~neural_samm.samdp.operators.FILL_PER_STATE_MAX`, where its measurements are
NEWTON_FILL_PER_STATE = FILL_PER_STATE_MAX
#: a factorisation is reused while each step shrinks the residual at least this much
CHORD_CONTRACTION = 0.25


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
        system: Newton only: the last factorisation of I - gamma P_pi (for a policy of the
            last steps: for ``policy`` itself to within the solve's tolerance, unless
            ``auto`` handed over to the sweeps), to start the next solve of a nearby reward
            from (``system=``) and to solve with ``policy``'s dynamics
            (:meth:`PolicySystem.occupancy`); ``None`` from the sweeps alone.
    """

    policy: Tensor
    values: Tensor
    q: Tensor
    values_under_attack: Tensor | None
    iterations: int
    system: PolicySystem | None = field(default=None, repr=False, compare=False)


class PolicySystem:
    """I - gamma P_pi factorised for a true-state policy ``pi [S, A]`` (the matrix of Eq. 4
    without an adversary; rows of terminal states are the identity's): a dense LU up to
    :data:`NEWTON_MAX_STATES` states, a sparse LU beyond (:class:`SparseSolve`; the
    sparsity pattern is computed once and passed on to the systems built ``like`` this one).

    ``solve(b)`` gives x with (I - gamma P_pi) x = b, ``solve(b, transpose=True)`` with the
    transposed system. :meth:`occupancy` solves the occupancy of *another*, nearby policy
    by iterative refinement with this factorisation as its preconditioner.
    """

    def __init__(self, samdp: TabularSAMDP, policy: Tensor, *,
                 like: PolicySystem | None = None):
        weights, succ = _flat_dynamics(samdp, policy)  # zero rows from terminal states
        S, gamma = samdp.num_states, samdp.gamma
        self.num_states, self.gamma, self._succ = S, gamma, succ
        self.dense = S <= NEWTON_MAX_STATES
        self._pattern: SparsePattern | None = None
        if self.dense:
            p = torch.zeros(S, S, dtype=weights.dtype, device=weights.device)
            p.scatter_add_(1, succ, weights)
            eye = torch.eye(S, dtype=weights.dtype, device=weights.device)
            self._lu = torch.linalg.lu_factor(eye - gamma * p)
        else:
            if like is not None and like._pattern is not None and like._succ is succ:
                self._pattern = like._pattern
            else:
                self._pattern = SparsePattern(succ)
            self._sparse = SparseSolve(weights, succ, gamma, pattern=self._pattern)

    @property
    def filled(self) -> bool:
        """Whether the sparse factorisation holds more than :data:`NEWTON_FILL_PER_STATE`
        entries per state (``auto`` then prefers the sweeps below HIGH_GAMMA)."""
        if self.dense:
            return False
        lu = self._sparse.lu
        return lu.L.nnz + lu.U.nnz > NEWTON_FILL_PER_STATE * self.num_states

    def fits(self, samdp: TabularSAMDP) -> bool:
        """Whether this system was built on ``samdp``'s transition tables and discount."""
        return (samdp.num_states == self.num_states and samdp.gamma == self.gamma
                and samdp.successors()[0] is self._succ)

    def solve(self, b: Tensor, *, transpose: bool = False) -> Tensor:
        """``[S]`` x with (I - gamma P_pi) x = b (or its transpose)."""
        if self.dense:
            return torch.linalg.lu_solve(*self._lu, b.unsqueeze(1),
                                         adjoint=transpose).squeeze(1)
        return self._sparse.occupancy(b) if transpose else self._sparse.values(b)

    def occupancy(self, samdp: TabularSAMDP, policy: Tensor, *, tol: float = 1e-13,
                  max_steps: int = 50) -> Tensor | None:
        """``[S]`` the discounted occupancy d = P0 + gamma P_policy^T d of a true-state
        ``policy [S, A]`` near this system's (e.g. :attr:`SoftResult.policy` and its
        :attr:`SoftResult.system`): iterative refinement, d <- d + J^{-T} (P0 + gamma
        P_policy^T d - d), one solve and one sparse push a step, stopped when the residual
        bounds the l1 error, ||d - d*||_1 <= ||residual||_1 / (1 - gamma) <= tol (or at the
        rounding of d). ``None`` when the steps stop contracting (the policies are too far
        apart; the caller solves afresh)."""
        gamma = self.gamma
        sweeper = Sweeper(*_flat_dynamics(samdp, policy), gamma)
        p0 = samdp.initial
        d = self.solve(p0, transpose=True)
        eps = torch.finfo(d.dtype).eps
        last = math.inf
        for _ in range(max_steps):
            residual = sweeper.push(d, p0) - d
            size = float(residual.abs().sum())
            floor = 16 * eps * max(1.0, float(d.abs().sum()))
            if size <= max(tol * (1.0 - gamma), floor):
                return d
            if size > 0.5 * last:
                return d if size < 1e6 * floor else None  # stalled at rounding, or diverging
            d = d + self.solve(residual, transpose=True)
            last = size
        return None


@small_problem_single_threaded
def soft_value_iteration(samdp: TabularSAMDP, reward: Tensor,
                         adversary_kernel: PerturbationKernel | Tensor | None = None, *,
                         temperature: float = 1.0, reward_on: str = "believed",
                         tol: float = 1e-10, max_iter: int = 100_000,
                         init: Tensor | None = None, solver: str = "auto",
                         value_under_attack: bool = True,
                         system: PolicySystem | None = None) -> SoftResult:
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
        system: Newton only: a factorisation from a previous solve on the same problem
            (:attr:`SoftResult.system`) to take the first steps with (a warm start, like
            ``init``; the result to ``tol`` does not depend on it).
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
    if system is not None and not (isinstance(system, PolicySystem) and system.fits(samdp)):
        raise ValueError("system must be the SoftResult.system of a solve on this samdp")
    handover = solver == "auto" and gamma < HIGH_GAMMA  # to the sweeps, on a filled LU
    newton = solver == "newton" or (solver == "auto" and (gamma >= HIGH_GAMMA or (
        samdp.num_states <= NEWTON_AUTO_MAX_STATES
        and not (system is not None and system.filled))))
    if newton:
        v, it, system = _newton(samdp, r, v, T, tol, max_iter, system, handover)
    else:
        v, it = _iterate(samdp, r, v, T, tol, max_iter)
    q = r.unsqueeze(1) + gamma * expected_next_value(samdp, v)
    policy = torch.softmax(q / T, dim=1)
    under = None
    if attacked and value_under_attack:
        under = policy_evaluation(samdp, policy, reward, kernel, reward_on=reward_on).v
    return SoftResult(policy=policy, values=v, q=q, values_under_attack=under, iterations=it,
                      system=system)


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
            max_iter: int, system: PolicySystem | None, handover: bool = False
            ) -> tuple[Tensor, int, PolicySystem | None]:
    """Newton's method on V - B(V) = 0 (module docs): a step solves J d = B(V) - V with J =
    I - gamma P_pi factorised at the current soft policy (soft policy iteration), or at an
    earlier one while each step shrinks the residual :data:`CHORD_CONTRACTION`-fold (a
    chord step; one that made it grow is undone and refactorised). Stops when the residual
    bounds the error of V: ||V - V*|| <= ||B(V) - V|| / (1 - gamma) <= tol, where the
    residual bound is floored at 16 ulps of max |V| (a tol below the rounding of V, e.g.
    1e-13 for values of 50, cannot be certified by any residual). Should the residual stall
    within a factor 1e6 of that floor after a fresh factorisation, the contraction sweeps
    finish from where Newton stopped; with ``handover`` they also finish after the first
    step with a :attr:`~PolicySystem.filled` factorisation. Returns ``(V, backups, last
    factorisation)``."""
    gamma = samdp.gamma
    eps = torch.finfo(v.dtype).eps
    last = math.inf
    fresh = False  # whether the step that gave v was taken with a fresh factorisation
    saved = None  # (v, B(v), Q, residual) before a chord step, to undo it
    for it in range(1, max_iter + 1):
        bv, q = _soft_backup(samdp, r, v, T)
        step = bv - v
        residual = float(step.abs().max())
        floor = 16 * eps * max(1.0, float(bv.abs().max()))
        if residual <= max(tol * (1.0 - gamma), floor) or gamma == 0.0:
            return bv, it, system
        if system is None or residual > CHORD_CONTRACTION * last:
            if not fresh and saved is not None and residual > saved[3]:
                v, bv, q, residual = saved  # the chord step made it worse: undo it
                step = bv - v
            elif fresh and residual > 0.5 * last and residual < 1e6 * floor:
                v, more = _iterate(samdp, r, bv, T, tol, max_iter - it)  # stalled at rounding
                return v, it + more, system
            system = PolicySystem(samdp, torch.softmax(q / T, dim=1), like=system)
            fresh, saved = True, None
            if handover and system.filled:  # this factorisation costs more than the sweeps
                v, more = _iterate(samdp, r, v + system.solve(step), T, tol, max_iter - it)
                return v, it + more, system
        else:
            fresh, saved = False, (v, bv, q, residual)
        v = v + system.solve(step)
        last = residual
    raise RuntimeError(f"soft_value_iteration (newton) did not reach tol={tol} in "
                       f"{max_iter} steps")
