"""Frank-Wolfe (conditional gradient) ascent of the best response to a fixed adversary, for
large problems.

The objective is J(pi) = E_P0 V_{pi o nu} over observation policies pi (one simplex per shown
state), the best-response problem of :func:`~neural_samm.rl.best_response` (the observer's
inner problem of SAMM-IRL, paper Figure 3b, and the expert's problem against a fixed
adversary, Eq. 4-5). Its exact gradient is dJ/dpi(a | o) = sum_s d(s) nu(o | s) Q(s, a)
(:func:`~neural_samm.rl.linear.observation_gradient`). One iteration:

1. the linear maximiser over the simplices, pi_g(o) = argmax_a dJ/dpi(o, a) (the greedy
   observation policy; observations never shown keep their row);
2. the Frank-Wolfe gap g = <grad, pi_g - pi> >= 0, zero exactly at a stationary point;
3. a backtracking step pi <- (1 - alpha) pi + alpha pi_g, alpha starting at twice the last
   accepted one (at most 1) and halved until J increases.

Why not the softmax ascent here: the logit gradient of a softmax vanishes as a row becomes
deterministic, so the ascent spends most of its steps creeping towards the vertices where
best responses sit, and each step costs one evaluation. Frank-Wolfe moves along simplex
edges towards the greedy vertex: with no adversary (nu = identity) and alpha = 1 it is policy
iteration. On a 16 x 16 grid under the uniform adversary it reached the softmax ascent's
value (500 steps from 4 starts) after about 100 iterations from one start, in a twentieth of
the CPU time (the numbers are in ``docs/results.md``; the benchmark is
``benchmarks/pipeline_scaling.py``). It is written here rather than taken from a library
because its linear step and its line search need the SA-MDP's own evaluation (one solve of
V and the occupancy per trial point).

Stopping: after ``steps`` iterations, when the gap falls to ``tol * |J|`` or below, when
the last ``PROGRESS_WINDOW`` iterations together raised J by at most ``progress_tol *
|J|``, or when no step of at least ``MIN_STEP`` improves J.

:func:`frank_wolfe_newton` (``method="auto"`` above 400 states) runs these same iterations,
skipping the line-search trials that a series of J along the segment predicts to fail
(nearly all that do fail, about half of all trials on a 32 x 32 grid), and once the
iterate has settled (a small gap) replaces the slow tail, a zig-zag that mostly shaves
residual mass off actions the local optimum does not use and balances the few
observations where it is stochastic, by Newton steps on the face of the product of
simplices. Its docstring has the details and the measurements.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP
from .face_newton import face_hessian, project_rows, trust_region_step
from .linear import ObservationObjective, observation_gradient
from .segment_series import segment_series, surely_worse

__all__ = ["ACTIVE_MASS", "FACE_MAX", "MIN_STEP", "NEWTON_AFTER", "NEWTON_GAP",
           "NEWTON_LATE_GAP", "NEWTON_PROGRESS_TOL", "NEWTON_STEPS", "PROGRESS_WINDOW",
           "frank_wolfe", "frank_wolfe_newton"]

#: iterations over which the stalled-progress rule measures the gain
PROGRESS_WINDOW = 10
#: the smallest step tried by the line search
MIN_STEP = 2.0**-20
#: :func:`frank_wolfe_newton` takes Newton steps once the Frank-Wolfe gap is at most
#: ``NEWTON_GAP * |J|``, or at most ``NEWTON_LATE_GAP * |J|`` after ``NEWTON_AFTER``
#: iterations, and the face has at most ``FACE_MAX`` free coordinates
NEWTON_GAP = 1e-4
NEWTON_LATE_GAP = 1e-3
NEWTON_AFTER = 30
FACE_MAX = 80
#: an unused-looking action (its gradient below the row's reference action's) with at most
#: this much mass is estimated to be zero at the optimum and its mass dropped
ACTIVE_MASS = 0.05
#: the fractions of the Newton step tried
NEWTON_STEPS = (1.0, 0.25, 0.0625)
#: :func:`frank_wolfe_newton`'s stalled-progress tolerance (:func:`frank_wolfe`: 1e-7)
NEWTON_PROGRESS_TOL = 1e-6


def frank_wolfe(samdp: TabularSAMDP, kernel: PerturbationKernel, reward_eff: Tensor,
                start: Tensor, *, steps: int = 500, tol: float = 1e-10,
                progress_tol: float = 1e-7, objective: ObservationObjective | None = None
                ) -> tuple[Tensor, float, Tensor, list[float], float]:
    """Frank-Wolfe ascent of J from the observation policy ``start [S, A]`` (module docs).

    Args:
        samdp: the SA-MDP.
        kernel: the fixed adversary nu.
        reward_eff: ``[S]`` the reward earned in each true state
            (:func:`~neural_samm.samdp.effective_reward`).
        start: ``[S, A]`` the first iterate.
        steps: at most this many iterations.
        tol: stop when the Frank-Wolfe gap is at most ``tol * |J|``.
        progress_tol: stop when the last :data:`PROGRESS_WINDOW` iterations raised J by at
            most ``progress_tol * |J|`` in all.
        objective: the :class:`~neural_samm.rl.linear.ObservationObjective` of (samdp,
            kernel, reward_eff) to evaluate with (built when ``None``; share one across
            starts).

    Returns:
        ``(policy [S, A], J, V [S], history, gap)``: the last iterate, its objective and
        values, J after every accepted iteration (the start first) and the last gap.
    """
    objective = objective or ObservationObjective(samdp, kernel, reward_eff)

    def evaluate(pi: Tensor):
        J, grad, d_obs, v = objective.gradient(pi)
        return float(J), grad, d_obs, v

    pi = start.to(torch.float64)
    J, grad, d_obs, v = evaluate(pi)
    history, alpha, gap = [J], 1.0, float("inf")
    A = samdp.num_actions
    for _ in range(steps):
        greedy = torch.nn.functional.one_hot(grad.argmax(1), A).to(pi.dtype)
        greedy = torch.where((d_obs > 0).unsqueeze(1), greedy, pi)  # unseen rows stay
        gap = float(((greedy - pi) * grad).sum())
        if gap <= tol * max(abs(J), 1e-300):
            break
        alpha = min(1.0, 2.0 * alpha)
        while alpha >= MIN_STEP:
            cand = torch.lerp(pi, greedy, alpha)
            Jc, gc, dc, vc = evaluate(cand)
            if Jc > J:
                break
            alpha *= 0.5
        else:
            break  # no step of at least MIN_STEP improves J
        pi, J, grad, d_obs, v = cand, Jc, gc, dc, vc
        history.append(J)
        if len(history) > PROGRESS_WINDOW and \
                J - history[-1 - PROGRESS_WINDOW] <= progress_tol * abs(J):
            break
    return pi, J, v, history, gap


class _Point:
    """An iterate of :func:`frank_wolfe_newton` and what one factorisation gives there."""

    def __init__(self, objective: ObservationObjective, pi: Tensor):
        model, kernel, r = objective.model, objective.kernel, objective.r
        self.pi = pi
        self.solve = model.solver(kernel.believe(pi))
        self.v = self.solve.values(r)
        self.d = self.solve.occupancy(objective.samdp.initial)
        q = model.q_values(self.v, r)
        self.grad, self.d_obs = observation_gradient(kernel, self.d, q)
        self.J = float(objective.samdp.initial @ self.v)


class _Segment:
    """The Frank-Wolfe segment from an iterate to its greedy vertex, with its series
    (:func:`segment_series`) computed on first use."""

    def __init__(self, samdp: TabularSAMDP, kernel: PerturbationKernel, point: _Point,
                 greedy: Tensor):
        self.samdp, self.kernel, self.point, self.greedy = samdp, kernel, point, greedy
        self._series: list[float] | None = None

    def surely_worse(self, alpha: float) -> bool:
        """:func:`surely_worse` at ``alpha`` along this segment."""
        if self._series is None:
            p = self.point
            self._series = segment_series(self.samdp, self.kernel, p.v, p.d, p.solve,
                                          self.greedy - p.pi)
        return surely_worse(self._series, alpha, 1e-13 * abs(self.point.J))


class _NewtonStep:
    """Step 2 of :func:`frank_wolfe_newton` at ``point``: the iterate with the ``drop [S, A]``
    masses moved onto the reference actions ``ref``, plus alpha times the damped Newton
    step over the ``free [m, 2]`` (row, action) coordinates (reduced gradient ``u``), its
    rows projected onto the simplex."""

    def __init__(self, objective: ObservationObjective, point: _Point, ref: Tensor,
                 u: Tensor, drop: Tensor, free: Tensor):
        samdp, pi = objective.samdp, point.pi
        self.objective, self.point = objective, point
        is_ref = torch.nn.functional.one_hot(ref, samdp.num_actions).to(pi.dtype)
        base = torch.where(drop, torch.zeros_like(pi), pi)
        self.base = base + is_ref * (pi - base).sum(1, keepdim=True)
        self.delta, self.moved = torch.zeros_like(pi), drop.any(1)
        if free.shape[0]:
            rows, acts = free[:, 0], free[:, 1]
            H = face_hessian(samdp, objective.kernel, point.v, point.d, point.solve, rows,
                             acts, ref[rows])
            step = trust_region_step(H, u[rows, acts], 1.5 * rows.unique().numel() ** 0.5)
            delta = self.delta.index_put_((rows, acts), step)
            self.delta = delta - is_ref * delta.sum(1, keepdim=True)
            self.moved = self.moved | (self.delta != 0).any(1)

    def take(self) -> _Point | None:
        """The first candidate, for alpha in :data:`NEWTON_STEPS`, that raises J (or None;
        only alpha = 1 when there is no Newton step, only drops)."""
        steps = NEWTON_STEPS if bool((self.delta != 0).any()) else (1.0,)
        for a in steps:
            cand = self.base.clone()
            cand[self.moved] = project_rows(self.base[self.moved] + a * self.delta[self.moved])
            new = _Point(self.objective, cand)
            if new.J > self.point.J:
                return new
        return None


def frank_wolfe_newton(samdp: TabularSAMDP, kernel: PerturbationKernel, reward_eff: Tensor,
                       start: Tensor, *, steps: int = 500, tol: float = 1e-10,
                       progress_tol: float = NEWTON_PROGRESS_TOL,
                       objective: ObservationObjective | None = None,
                       newton_gap: float = NEWTON_GAP, late_gap: float = NEWTON_LATE_GAP,
                       newton_after: int = NEWTON_AFTER, face_max: int = FACE_MAX,
                       active_mass: float = ACTIVE_MASS
                       ) -> tuple[Tensor, float, Tensor, list[float], float]:
    """Frank-Wolfe with a predicted line search, then projected Newton steps on the face
    (an active-set method); the default best-response solver above 400 states.

    The same problem, arguments and returns as :func:`frank_wolfe` (the best response to a
    fixed adversary, max_pi E_P0 V_{pi o nu}: the observer's inner problem of paper
    Figure 3b, Eq. 4-5), one factorisation of I - gamma P_{pi o nu} per evaluated point.

    **Line search.** Each iteration tries :func:`frank_wolfe`'s step sizes in the same order
    and accepts the same one, but first asks the Taylor series of J along the segment
    (:func:`segment_series`, ten solves with the factorisation the iterate already has) and
    its Pade approximants whether a trial fails (:func:`surely_worse`); a trial predicted
    to fail is not evaluated. So until Newton steps begin the iterates are Frank-Wolfe's
    own, bit for bit (unless a skipped trial would have been accepted: none was among the
    recorded ones, see :func:`surely_worse`), at about one evaluation per iteration
    instead of two.

    **Newton steps** begin once the gap is at most ``newton_gap * |J|`` (or, after
    ``newton_after`` iterations, ``late_gap * |J|``) and the face below has at most
    ``face_max`` free coordinates: up to then the path, and so which local optimum of this
    non-concave problem it heads for, is Frank-Wolfe's. At an iterate pi with gradient g:

    1. the face: in each shown observation o the reference action ref(o) = argmax_a
       pi(o, a), and the reduced gradient u(o, a) = g(o, a) - g(o, ref(o)). An action with
       u < 0 and no mass, or at most ``active_mass``, is estimated to be unused at the
       optimum (the epsilon-active set of Bertsekas' projected Newton method, SIAM J.
       Control Optim. 20(2), 1982; over the simplex as in Cristofari, De Santis, Lucidi &
       Rinaldi, Comput. Optim. Appl. 77, 2020) and its mass is moved onto ref(o). Every
       other non-reference action of a shown observation is a free coordinate
       x(o, a) = pi(o, a) (ref(o) absorbing the change), an unused one with u > 0 included
       (the direction in which the face grows);
    2. the exact Hessian H of J over the free coordinates
       (:func:`~neural_samm.rl.face_newton.face_hessian`: one solve per coordinate with the
       iterate's factorisation) and the trust-region step on u
       (:func:`~neural_samm.rl.face_newton.trust_region_step`: Newton's where H is
       negative definite and its step short, else of norm 1.5 per row it moves); the
       candidates are the dropped iterate plus alpha times the step, each row projected
       onto its simplex (:func:`~neural_samm.rl.face_newton.project_rows`, Bertsekas'
       projection arc), for alpha in
       :data:`NEWTON_STEPS`, the first one that raises J taken;
    3. when none raises J (or the face is too large), a Frank-Wolfe step as above, its line
       search stopping after 4 halvings when a Newton step was tried.

    Near a local maximum whose face Hessian is negative definite (strict complementarity)
    the face is identified and the steps converge quadratically: on a 32 x 32 grid under
    the uniform adversary a few Newton steps take the gap from 1e-4 to 1e-12 of |J|, which
    Frank-Wolfe does not reach in 100 iterations. Measured on recorded SAMM-IRL inner
    problems (24 x 24 and 32 x 32 tune layouts, uniform and critic adversaries, 264 calls
    of two starts each; ``docs/results.md``): 2.9-7.5x fewer evaluations than
    :func:`frank_wolfe` with its 100-iteration cap (the least under the critic adversary,
    whose inner problems are mostly walks between vertices), J higher by more than 1e-6
    (relative) in 143 calls, within 1e-6 in 118 and lower in 3 (by 1.7e-5, 2.8e-6 and
    3.4e-3: the two paths end at different local maxima). The gap is no bound on the
    suboptimality (J is not concave); the stopping rules are :func:`frank_wolfe`'s, the
    stalled-progress one at ``progress_tol`` = :data:`NEWTON_PROGRESS_TOL` (1e-6 of |J| over
    :data:`PROGRESS_WINDOW` iterations; 1e-7 before, still :func:`frank_wolfe`'s). Where the
    face stays above ``face_max`` free coordinates no Newton step is taken and Frank-Wolfe's
    tail crawls: on a 100 x 100 tune layout under the uniform adversary (the expert's and the
    first IRL iterations' 16 calls) the expert's starts ended with 415 and 460 free
    coordinates after 120-136 iterations, the last 10 of which gained 9e-8 of J; at 1e-6 the
    16 calls took 31% fewer evaluations (905 -> 623) and ended lower by at most 2.4e-6 of J
    (on a 32 x 32 tune layout it saves 2%, J lower by at most 2e-9; ``docs/results.md``).
    Problems above
    :data:`~neural_samm.rl.linear.SPARSE_MAX_STATES` states (no factorisation to reuse)
    run :func:`frank_wolfe` itself.

    Extra args:
        newton_gap, late_gap, newton_after: when Newton steps begin (above).
        face_max: the most free coordinates a Newton step takes (its Hessian costs that many
            solves and an eigendecomposition).
        active_mass: the mass up to which an action with a negative reduced gradient is
            dropped.
    """
    objective = objective or ObservationObjective(samdp, kernel, reward_eff)
    model = objective.model
    if not (model.dense or model.sparse):
        return frank_wolfe(samdp, kernel, reward_eff, start, steps=steps, tol=tol,
                           progress_tol=progress_tol, objective=objective)
    A = samdp.num_actions
    point = _Point(objective, start.to(torch.float64))
    history, alpha, gap = [point.J], 1.0, float("inf")
    newton = False
    for _ in range(steps):
        pi, grad, J = point.pi, point.grad, point.J
        seen = (point.d_obs > 0).unsqueeze(1)
        greedy = torch.nn.functional.one_hot(grad.argmax(1), A).to(pi.dtype)
        greedy = torch.where(seen, greedy, pi)  # unseen rows stay
        gap = float(((greedy - pi) * grad).sum())
        if gap <= tol * max(abs(J), 1e-300):
            break
        # step 1: the face
        ref = pi.argmax(1)
        u = grad - grad.gather(1, ref.unsqueeze(1))
        is_ref = torch.nn.functional.one_hot(ref, A).to(torch.bool)
        movable = seen & ~is_ref & ~((u <= 0) & (pi == 0))
        drop = movable & (u < 0) & (pi <= active_mass)
        free = (movable & ~drop).nonzero()
        newton = newton or (free.shape[0] <= face_max and (
            gap <= newton_gap * abs(J)
            or (len(history) > newton_after and gap <= late_gap * abs(J))))
        segment = _Segment(samdp, kernel, point, greedy)
        new, after_newton = None, False
        if newton and free.shape[0] <= face_max and (free.shape[0] or bool(drop.any())):
            new, after_newton = _NewtonStep(objective, point, ref, u, drop, free).take(), True
        if new is None:  # Frank-Wolfe's backtracking line search
            alpha = min(1.0, 2.0 * alpha)
            floor = alpha / 16 if after_newton else MIN_STEP
            while alpha >= floor:
                if not segment.surely_worse(alpha):  # else predicted worse: not evaluated
                    new = _Point(objective, torch.lerp(pi, greedy, alpha))
                    if new.J > J:
                        break
                    new = None
                alpha *= 0.5
        if new is None:
            break  # no step improves J
        point = new
        history.append(point.J)
        if len(history) > PROGRESS_WINDOW and \
                point.J - history[-1 - PROGRESS_WINDOW] <= progress_tol * abs(point.J):
            break
    return point.pi, point.J, point.v, history, gap
