"""Forward solvers for the IRL loop's inner step (Algorithm 1/3, step 8).

**Warm starts on large problems.** The exact best response above
:data:`~neural_samm.samdp.operators.DENSE_MAX_STATES` states is Frank-Wolfe with Newton
steps (:func:`~neural_samm.rl.frank_wolfe.frank_wolfe_newton`) from deterministic starts:
the clean greedy policy of the new reward and, from the second IRL iteration on, the
previous iterate's policy (the warm start; it replaces the uniform start,
:func:`~neural_samm.rl.best_response`). Each start is a full local ascent of a non-concave
problem, and the warm start seldom pays under some adversaries: on a tune layout of
``benchmarks/pipeline_scaling.py`` (32 x 32, seed 100; IRL iterations 2-30) it beat the
clean greedy start by more than 1e-6 of J in 3 of 29 calls under the uniform adversary (by
at most 7.6e-6) at 1.2x its evaluations, but in 12 of 29 under the critic (by up to 5.3%,
all 12 by more than 1e-4). So
``warm_start="won_recently"`` (the default) keeps it only while it wins: after a call in
which it did not beat the clean start by more than :data:`WARM_START_WIN` of |J|, it sits
out the next 1, 2, 4, ... calls (the m-th miss in a row: 2^(m-1), at most
:data:`WARM_START_SIT_OUT`), those calls running the clean greedy start alone, and it runs
again after that; a win resets the count. ``warm_start="always"`` runs it at every call
(the behaviour before). The softmax ascent up to DENSE_MAX_STATES states (the paper grid)
keeps its starts either way. Measurements: ``docs/results.md``, "The whole pipeline as the
grid grows".
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from ..rl import PolicyResult, best_response, rso_optimize, sarsa, value_iteration
from ..samdp import PerturbationKernel, TabularSAMDP
from ..samdp.operators import DENSE_MAX_STATES

__all__ = ["INNER_SOLVERS", "SOLVER_KINDS", "WARM_STARTS", "WARM_START_SIT_OUT",
           "WARM_START_WIN", "InnerSolver", "make_inner_solver"]

INNER_SOLVERS = ("best_response", "robust", "clean")
SOLVER_KINDS = ("exact", "sarsa", "modified_sarsa")
#: ``make_inner_solver(warm_start=...)`` above DENSE_MAX_STATES states (module docs)
WARM_STARTS = ("won_recently", "always")
#: a warm start wins a call when its J exceeds the clean greedy start's by more than this
#: much of |J| (the uniform adversary's wins on the tune layouts were below 1e-5, the
#: critic's mostly above 1e-3)
WARM_START_WIN = 1e-4
#: the most calls a losing warm start sits out in a row
WARM_START_SIT_OUT = 8

#: (reward [S], adversary kernel or None, warm-start policy or None) -> PolicyResult
InnerSolver = Callable[[Tensor, PerturbationKernel | None, Tensor | None], PolicyResult]


def make_inner_solver(samdp: TabularSAMDP, inner: str, *, solver: str = "exact",
                      reward_on: str = "believed", restarts: int = 2, steps: int = 100,
                      seed: int = 0, generator: torch.Generator | None = None,
                      warm_start: str = "won_recently") -> InnerSolver:
    """The policy optimiser of each IRL iteration, as an :data:`InnerSolver`.

    Args:
        samdp: the SA-MDP.
        inner: ``best_response`` (to the kernel passed in, Figure 3b), ``robust`` (RSO,
            Eq. 8: the policy meets its own optimal adversary, the kernel passed in is
            ignored) or ``clean`` (the clean MDP, Algorithm 1).
        solver: ``exact`` (:mod:`neural_samm.rl`'s exact solvers) or the paper-faithful
            ``sarsa`` (Eq. 65) / ``modified_sarsa`` (Eq. 66) with Table 3's defaults.
        reward_on: ``believed`` or ``true_state``.
        restarts, steps: of the exact policy-gradient solvers.
        seed: seeds restarts / SARSA's exploration (the same starts at every call).
        generator: draw them from this generator instead (new draws at every call;
            :mod:`neural_samm.rng`).
        warm_start: ``won_recently`` or ``always``: when the best response above
            DENSE_MAX_STATES states runs the warm start beside the clean greedy one (module
            docs; with ``restarts >= 2``).
    """
    if inner not in INNER_SOLVERS:
        raise ValueError(f"inner must be one of {', '.join(INNER_SOLVERS)}; got {inner!r}")
    if solver not in SOLVER_KINDS:
        raise ValueError(f"solver must be one of {', '.join(SOLVER_KINDS)}; got {solver!r}")
    if warm_start not in WARM_STARTS:
        raise ValueError(f"warm_start must be one of {', '.join(WARM_STARTS)}; got "
                         f"{warm_start!r}")
    if solver != "exact":
        if inner == "robust":
            raise ValueError("inner='robust' (RSO) needs solver='exact'; SARSA learns a best "
                             "response to a fixed adversary")
        calls = [0]

        def solve_sarsa(reward: Tensor, kernel, init):
            calls[0] += 1
            kernel = None if inner == "clean" else kernel
            learned = sarsa(samdp, reward, kernel, reward_on=reward_on,
                            modified=solver == "modified_sarsa", seed=seed * 1000 + calls[0],
                            generator=generator)
            return learned.to_policy_result(samdp, reward, kernel, reward_on)

        return solve_sarsa

    selective = warm_start == "won_recently" and restarts >= 2 and \
        samdp.num_states > DENSE_MAX_STATES
    misses, sit_out = [0], [0]  # the warm start's losses in a row; calls left to sit out

    def respond(reward: Tensor, kernel, init: Tensor | None, starts: int) -> PolicyResult:
        return best_response(samdp, reward, kernel, reward_on=reward_on, restarts=starts,
                             steps=steps, seed=seed, init=init, generator=generator)

    def solve(reward: Tensor, kernel: PerturbationKernel | None, init: Tensor | None):
        if inner == "clean":
            return value_iteration(samdp, reward)
        if inner == "robust":
            return rso_optimize(samdp, reward, reward_on=reward_on, restarts=restarts,
                                steps=steps, seed=seed, init=init, generator=generator)
        if not selective or init is None:
            return respond(reward, kernel, init, restarts)
        if sit_out[0] > 0:  # the clean greedy start alone
            sit_out[0] -= 1
            return respond(reward, kernel, None, 1)
        result = respond(reward, kernel, init, restarts)
        clean_J, warm_J = result.restarts[0], result.restarts[-1]
        if warm_J > clean_J + WARM_START_WIN * abs(clean_J):
            misses[0] = 0
        else:
            misses[0] += 1
            sit_out[0] = min(2 ** (misses[0] - 1), WARM_START_SIT_OUT)
        return result

    return solve
