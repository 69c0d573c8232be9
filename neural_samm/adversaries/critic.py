"""Critic adversaries: perturb towards the states the agent's own critic likes least."""

from __future__ import annotations

from typing import Literal

import torch
from pydantic import Field
from torch import Tensor

from ..config.fields import PosInt
from ..samdp import PerturbationKernel, policy_evaluation
from ._select import choose, first_best
from .base import Adversary, require
from .simple import ALL_FACES, EpsParams

__all__ = ["CRITIC_MODES", "CriticAdversary", "CriticParams"]

CRITIC_MODES = ("value", "q")


#: most PGD steps per observation (each is a forward and a backward pass of the Q-network;
#: SA-DQN's attack uses 10)
MAX_PGD_STEPS = 1_000

class CriticParams(EpsParams):
    """Config keys of the critic adversary."""

    mode: Literal["value", "q"] = Field(
        "value", json_schema_extra={"env": "discrete"},
        description="value: argmin over B(s) of V(s_hat) (the paper's); q: argmin of "
                    "sum_a pi(a|s_hat) Q(s, a) (true state in the critic); tabular and grid "
                    "faces only")
    pgd_steps: PosInt = Field(10, le=MAX_PGD_STEPS, json_schema_extra={"env": "continuous"},
                           description="signed-gradient steps of the PGD attack on the "
                                       "Q-network (continuous observations only)")
    pgd_objective: Literal["clean_action_q", "target_cross_entropy"] = Field(
        "clean_action_q", json_schema_extra={"env": "continuous"},
        description="what PGD minimises: the Q-value of the clean greedy action, or the "
                    "cross-entropy towards the worst clean action (SA-DQN's attack; it flips "
                    "more actions) (continuous observations only)")


class CriticAdversary(Adversary):
    """Greedy one-step attacks that read the agent's value tables (or its live Q-network).

    Modes (tabular face and grid face):
        ``"value"`` (the paper's, Appendix B.2 item 3): show argmin_{s_hat in B(s)} V(s_hat).
            It ranks fake states by their own value and ignores the true state.
        ``"q"`` (true state in the critic): show
            argmin_{s_hat in B(s)} sum_a pi(a | s_hat) Q(s, a), the one-step greedy version of
            the optimal-adversary Bellman operator (Eq. 6); it needs the policy. With
            ``reward_on="believed"`` the immediate reward R(s_hat) enters the score too.

    Tabular tables come from :meth:`attack`'s ``values`` / ``q``; when absent they are the
    clean values of ``policy`` for ``reward`` (the agent's critic trained without attack).
    On a grid environment the critic is the agent's live Q-network: V(s_hat) =
    max_a Q(obs(s_hat), a), or for ``"q"`` Q(obs(s), greedy(obs(s_hat))). On continuous
    observations it is PGD on the Q-network in the L-inf ball of radius ``eps``
    (``pgd_steps`` steps; SA-DQN's attack, Zhang et al. 2020).

    Args:
        mode: ``"value"`` or ``"q"``.
        eps, pgd_steps: the continuous face's radius and steps.
    """

    name = "critic"
    Params = CriticParams
    faces = ALL_FACES
    needs = frozenset({"q_network"})
    adaptive = True
    summary = "argmin over B(s) of the agent's critic; PGD on its Q-network for continuous " \
              "observations"

    def __init__(self, mode: str = "value", **params):
        if mode not in CRITIC_MODES:
            raise ValueError(f"CriticAdversary mode must be one of {', '.join(CRITIC_MODES)}; "
                             f"got {mode!r}")
        super().__init__(mode=mode, **params)
        self.mode = mode

    def _attack(self, samdp, *, policy, reward, values, q, reward_on) -> PerturbationKernel:
        if self.mode == "value":
            if values is None:
                clean = policy_evaluation(
                    samdp, require(policy, "a policy (or values)", "critic"),
                    require(reward, "a reward (or values)", "critic"))
                values = clean.v
            score = samdp.perturb_values(values.to(samdp.prob), invalid=0.0)
        else:
            policy = require(policy, "a policy", "critic (mode 'q')").to(samdp.prob)
            if q is None:
                q = policy_evaluation(samdp, policy, require(reward, "a reward (or q)",
                                                             "critic (mode 'q')")).q
            pi_shown = policy[samdp.perturb_set]  # [S, J, A]
            score = (pi_shown * q.to(samdp.prob).unsqueeze(1)).sum(-1)
            if reward_on == "believed":
                # Q(s, a) holds R(s); with the reward on the shown state the backup of Eq. 6
                # earns R(o) instead: swap it in.
                r = require(reward, "the reward (reward_on='believed')", "critic (mode 'q')")
                r = r.to(samdp.prob)
                score = score + r[samdp.perturb_set] - r.unsqueeze(1)
        return choose(samdp, first_best(score, samdp.perturb_mask, largest=False))

    def induced_kernel(self, samdp, q_table: Tensor) -> PerturbationKernel:
        """The grid face's choice against a greedy agent with Q-table ``q_table [S, A]``."""
        q_table = q_table.to(torch.float64)
        if self.mode == "value":
            return self.attack(samdp, values=q_table.max(1).values)
        greedy = torch.nn.functional.one_hot(q_table.argmax(1), q_table.shape[1])
        return self.attack(samdp, policy=greedy.to(torch.float64), q=q_table)

    def _grid_attack(self, grid, obs_mode, *, q_network, kernel, seed):
        from .env_attacks import CriticAttack

        return CriticAttack(q_network, grid, obs_mode, mode=self.mode, seed=seed)

    def _continuous_attack(self, *, q_network, low, high, seed):
        from .ball_attacks import PGDAttack

        return PGDAttack(q_network, self.params.eps, steps=self.params.pgd_steps, low=low,
                         high=high, seed=seed,
                         targeted=self.params.pgd_objective == "target_cross_entropy")

    def __repr__(self) -> str:
        return f"CriticAdversary(mode={self.mode!r})"
