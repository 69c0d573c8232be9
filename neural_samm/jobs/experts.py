"""The expert job: an expert per adversary on the configured grid, and its values.

For each adversary kind the expert is the best policy in the model the learner will use:

- ``none``: value iteration on the clean MDP (Eq. 2);
- ``uniform``, ``rs``: the best response to that fixed adversary;
- ``critic``: the best response to the critic adversary of the clean expert (the critic
  reads a fixed value table, so the expert is optimal against the kernel it demonstrates
  under);
- ``optimal``: RSO (Eq. 8) against its own optimal adversary.

Each expert is reported by three values: under its own adversary, without attack, and
under the optimal adversary for its policy (its worst case).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..adversaries import ADVERSARY_KINDS
from ..rl import (
    PolicyResult,
    best_response,
    evaluate,
    optimal_adversary,
    rso_optimize,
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


def train_expert(problem: Problem, adversary: str, *, seed: int = 0) -> Expert:
    """The exact expert of one adversary kind (see the module docs)."""
    samdp, reward, reward_on = problem.samdp, problem.true_reward, problem.reward_on
    clean = value_iteration(samdp, reward)
    if adversary == "none":
        result, kernel = clean, samdp.as_kernel(None)
    elif adversary == "optimal":
        result = rso_optimize(samdp, reward, reward_on=reward_on, seed=seed)
        kernel = result.adversary.sparse
    else:
        kernel = problem.adversary(adversary).attack(samdp, policy=clean.policy, reward=reward,
                                                     reward_on=reward_on)
        result = best_response(samdp, reward, kernel, reward_on=reward_on, seed=seed)
    value_attacked = evaluate(samdp, result.policy, reward, kernel, reward_on=reward_on).value
    return Expert(adversary=adversary, result=result, kernel=kernel,
                  value_attacked=value_attacked,
                  value_clean=evaluate(samdp, result.policy, reward).value,
                  value_worst=optimal_adversary(samdp, result.policy, reward,
                                                reward_on=reward_on).value)


def expert_table(problem: Problem, adversaries=ADVERSARY_KINDS, *, seed: int = 0
                 ) -> list[Expert]:
    """One expert per adversary kind."""
    return [train_expert(problem, kind, seed=seed) for kind in adversaries]


def format_expert_table(experts: list[Expert]) -> str:
    """A Markdown table of the experts' values."""
    lines = ["| adversary | solver | E_P0 V under its adversary | clean | worst case |",
             "|---|---|---:|---:|---:|"]
    for e in experts:
        lines.append(f"| {e.adversary} | {e.result.method} | {e.value_attacked:.4f} | "
                     f"{e.value_clean:.4f} | {e.value_worst:.4f} |")
    return "\n".join(lines)
