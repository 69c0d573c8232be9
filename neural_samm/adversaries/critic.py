"""Critic adversaries: perturb towards the states the agent's own critic likes least."""

from __future__ import annotations

from ..samdp import PerturbationKernel, policy_evaluation
from .base import Adversary, require
from .simple import choose, first_best

__all__ = ["CRITIC_MODES", "CriticAdversary"]

CRITIC_MODES = ("value", "q")


class CriticAdversary(Adversary):
    """Greedy one-step attacks that read the agent's value tables.

    Modes:
        ``"value"`` (the paper's, Appendix B.2 item 3): show argmin_{s_hat in B(s)} V(s_hat).
            It ranks fake states by their own value and ignores the true state.
        ``"q"`` (true state in the critic): show
            argmin_{s_hat in B(s)} sum_a pi(a | s_hat) Q(s, a), the one-step greedy version of
            the optimal-adversary Bellman operator (Eq. 6); it needs the policy. With
            ``reward_on="believed"`` the immediate reward R(s_hat) enters the score too.

    Tables come from :meth:`attack`'s ``values`` / ``q``; when absent they are the clean
    values of ``policy`` for ``reward`` (the agent's critic trained without attack).

    Args:
        mode: ``"value"`` or ``"q"``.
    """

    name = "critic"
    adaptive = True

    def __init__(self, mode: str = "value"):
        if mode not in CRITIC_MODES:
            raise ValueError(f"CriticAdversary mode must be one of {', '.join(CRITIC_MODES)}; "
                             f"got {mode!r}")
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

    def __repr__(self) -> str:
        return f"CriticAdversary(mode={self.mode!r})"
