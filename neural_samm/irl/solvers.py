"""Forward solvers for the IRL loop's inner step (Algorithm 1/3, step 8)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from ..rl import PolicyResult, best_response, rso_optimize, sarsa, value_iteration
from ..samdp import PerturbationKernel, TabularSAMDP

__all__ = ["INNER_SOLVERS", "SOLVER_KINDS", "InnerSolver", "make_inner_solver"]

INNER_SOLVERS = ("best_response", "robust", "clean")
SOLVER_KINDS = ("exact", "sarsa", "modified_sarsa")

#: (reward [S], adversary kernel or None, warm-start policy or None) -> PolicyResult
InnerSolver = Callable[[Tensor, PerturbationKernel | None, Tensor | None], PolicyResult]


def make_inner_solver(samdp: TabularSAMDP, inner: str, *, solver: str = "exact",
                      reward_on: str = "believed", restarts: int = 2, steps: int = 100,
                      seed: int = 0, generator: torch.Generator | None = None
                      ) -> InnerSolver:
    """The policy optimiser of each IRL iteration, as an :data:`InnerSolver`.

    Args:
        samdp: the SA-MDP.
        inner: ``best_response`` (to the kernel passed in, Figure 3b), ``robust`` (RSO,
            Eq. 8: the policy meets its own optimal adversary, the kernel passed in is
            ignored) or ``clean`` (the clean MDP, Algorithm 1).
        solver: ``exact`` (:mod:`neural_samm.rl`'s exact solvers) or the paper-faithful
            ``sarsa`` (Eq. 65) / ``modified_sarsa`` (Eq. 66) with Table 3's defaults.
        reward_on: ``believed`` or ``true``.
        restarts, steps: of the exact policy-gradient solvers.
        seed: seeds restarts / SARSA's exploration (the same starts at every call).
        generator: draw them from this generator instead (new draws at every call;
            :mod:`neural_samm.rng`).
    """
    if inner not in INNER_SOLVERS:
        raise ValueError(f"inner must be one of {', '.join(INNER_SOLVERS)}; got {inner!r}")
    if solver not in SOLVER_KINDS:
        raise ValueError(f"solver must be one of {', '.join(SOLVER_KINDS)}; got {solver!r}")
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

    def solve(reward: Tensor, kernel: PerturbationKernel | None, init: Tensor | None):
        if inner == "clean":
            return value_iteration(samdp, reward)
        if inner == "robust":
            return rso_optimize(samdp, reward, reward_on=reward_on, restarts=restarts,
                                steps=steps, seed=seed, init=init, generator=generator)
        return best_response(samdp, reward, kernel, reward_on=reward_on, restarts=restarts,
                             steps=steps, seed=seed, init=init, generator=generator)

    return solve
