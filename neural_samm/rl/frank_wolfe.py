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
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP
from .linear import ObservationObjective

__all__ = ["MIN_STEP", "PROGRESS_WINDOW", "frank_wolfe"]

#: iterations over which the stalled-progress rule measures the gain
PROGRESS_WINDOW = 10
#: the smallest step tried by the line search
MIN_STEP = 2.0**-20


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
