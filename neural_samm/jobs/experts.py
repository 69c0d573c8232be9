"""The expert job: an expert per adversary on the configured grid, and its values.

For each adversary kind the (exact) expert is the best policy in the model the learner
will use; the kind says which (its ``expert`` attribute,
:data:`neural_samm.adversaries.base.EXPERT_SOLVES`):

- ``clean`` (``none``): value iteration on the clean MDP (Eq. 2);
- ``best_response`` (``uniform``, ``rs``, ``critic``, and any kind by default): the best
  response to the kind's kernel against the clean expert (the critic reads the clean
  expert's fixed value table, so the expert is optimal against the kernel it demonstrates
  under);
- ``robust`` (``optimal``): RSO (Eq. 8) against its own optimal adversary.

Each expert is reported by three values: under its own adversary, without attack, and
under the optimal adversary for its policy (its worst case). The default table leaves out,
with a warning, the kinds that cannot attack under the config's ``env.reward_on`` (a kind
lists those it can in ``reward_settings``; ``learned`` needs ``true_state``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

from ..irl import SOLVER_KINDS
from ..registry import ADVERSARIES
from ..rl import (
    PolicyResult,
    best_response,
    evaluate,
    optimal_adversary,
    rso_optimize,
    sarsa,
    value_iteration,
)
from ..samdp import PerturbationKernel
from .build import Problem

__all__ = ["Expert", "expert_table", "format_expert_table", "train_expert"]


@dataclass(frozen=True)
class Expert:
    """An expert policy, the adversary kernel it acts under, and its values."""

    adversary: str
    result: PolicyResult
    kernel: PerturbationKernel
    value_attacked: float
    value_clean: float
    value_worst: float


def _sarsa_expert(problem: Problem, kernel, *, modified: bool, seed: int) -> PolicyResult:
    learned = sarsa(problem.samdp, problem.true_reward, kernel, reward_on=problem.reward_on,
                    modified=modified, seed=seed)
    return learned.to_policy_result(problem.samdp, problem.true_reward, kernel,
                                    problem.reward_on)


def train_expert(problem: Problem, adversary: str, *, seed: int = 0, solver: str = "exact",
                 rounds: int = 5) -> Expert:
    """The expert of one adversary kind (see the module docs).

    Args:
        problem: the world and its true reward.
        adversary: the adversary's config name.
        seed: seeds restarts / SARSA exploration.
        solver: ``exact`` or the paper-faithful ``sarsa`` / ``modified_sarsa`` (Eq. 65/66,
            Table 3 defaults). With SARSA the optimal adversary's expert comes from
            Algorithm 2 (``rounds`` alternations of SARSA and nu*), keeping the round with
            the best value under its own optimal adversary.
    """
    if solver not in SOLVER_KINDS:
        raise ValueError(f"expert solver must be one of {', '.join(SOLVER_KINDS)}; "
                         f"got {solver!r}")
    samdp, reward, reward_on = problem.samdp, problem.true_reward, problem.reward_on
    clean = value_iteration(samdp, reward)
    modified = solver == "modified_sarsa"
    model = problem.adversary(adversary)
    if model.expert == "clean":
        kernel = samdp.as_kernel(None)
        result = clean if solver == "exact" else _sarsa_expert(problem, None, modified=modified,
                                                               seed=seed)
    elif model.expert == "robust" and solver == "exact":
        result = rso_optimize(samdp, reward, reward_on=reward_on, seed=seed)
        kernel = result.adversary.sparse
    elif model.expert == "robust":  # Algorithm 2 with SARSA as the RL step
        kernel, best = samdp.as_kernel(None), None
        for i in range(rounds):
            result = _sarsa_expert(problem, kernel, modified=modified, seed=seed * 100 + i)
            adv = optimal_adversary(samdp, result.policy, reward, reward_on=reward_on)
            if best is None or adv.value > best[1].value:
                best = (result, adv)
            kernel = adv.sparse
        result, kernel = best[0], best[1].sparse
    else:
        kernel = model.attack(samdp, policy=clean.policy, reward=reward, reward_on=reward_on)
        if solver == "exact":
            result = best_response(samdp, reward, kernel, reward_on=reward_on, seed=seed)
        else:
            result = _sarsa_expert(problem, kernel, modified=modified, seed=seed)
    value_attacked = evaluate(samdp, result.policy, reward, kernel, reward_on=reward_on).value
    return Expert(adversary=adversary, result=result, kernel=kernel,
                  value_attacked=value_attacked,
                  value_clean=evaluate(samdp, result.policy, reward).value,
                  value_worst=optimal_adversary(samdp, result.policy, reward,
                                                reward_on=reward_on).value)


def expert_table(problem: Problem, adversaries=None, *, seed: int = 0,
                 solver: str = "exact") -> list[Expert]:
    """One expert per adversary kind (default: every registered kind with a tabular face
    that can attack under ``problem.reward_on``; the others are named in a warning)."""
    if adversaries is None:
        tabular = {k: cls for k, cls in ADVERSARIES.items() if "tabular" in cls.faces}
        adversaries = [k for k, cls in tabular.items()
                       if problem.reward_on in getattr(cls, "reward_settings", {problem.reward_on})]
        for kind in (k for k in tabular if k not in adversaries):
            needs = " or ".join(sorted(tabular[kind].reward_settings))
            warnings.warn(f"experts: the {kind!r} adversary is left out of the table: it "
                          f"needs env.reward_on: {needs} (this config: {problem.reward_on})",
                          UserWarning, stacklevel=2)
    return [train_expert(problem, kind, seed=seed, solver=solver) for kind in adversaries]


def format_expert_table(experts: list[Expert]) -> str:
    """A Markdown table of the experts' values."""
    lines = ["| adversary | solver | E_P0 V under its adversary | clean | worst case |",
             "|---|---|---:|---:|---:|"]
    for e in experts:
        lines.append(f"| {e.adversary} | {e.result.method} | {e.value_attacked:.4f} | "
                     f"{e.value_clean:.4f} | {e.value_worst:.4f} |")
    return "\n".join(lines)
