"""``adversary.kind: learned``: the optimal adversary of the agent's policy, learned by DQN
in the adversary's MDP (:mod:`neural_samm.rl.deep.adversary`; Zhang et al. 2021, ATLA)
instead of solved from the tables (``optimal``).

The kind lives in ``rl`` (layer 2), beside the learner it runs, not in ``adversaries``
(layer 1), which may not import ``rl``; :mod:`neural_samm.rl` registers it when imported
(``import neural_samm`` does), so configs name it like any other kind. A module apart from
:mod:`neural_samm.rl.deep` so that registering the kind does not import TorchRL: its attack
imports the deep learner when it runs.
"""

from __future__ import annotations

from typing import Annotated, ClassVar

from pydantic import Field, Strict

from ..adversaries.base import Adversary, AdversaryParams, require
from ..config.fields import NonNegInt
from ..samdp import PerturbationKernel

__all__ = ["LearnedAdversary", "LearnedParams"]


class LearnedParams(AdversaryParams):
    """Config keys of the learned adversary."""

    frames: Annotated[int, Strict(), Field(ge=256, le=10_000_000)] = Field(
        20_480, description="DQN frames in the "
                           "adversary's MDP (epsilon decays over 30% of them; the grid DQN "
                           "preset's other hyper-parameters)")
    dqn_seed: NonNegInt = Field(0, description="seed of the adversary's DQN and its MDP")


class LearnedAdversary(Adversary):
    """The optimal adversary nu*(pi) of the agent's policy, learned from episodes of the
    adversary's MDP by DQN over the B(s) choices (one-hot state observations), not solved
    from the tables: the check of a learned attack against the exact one
    (``benchmarks/learned_adversary.py``). Its expert best-responds to the adversary learned
    against the clean expert (one round of ATLA's alternation). Each tabular attack trains a
    DQN (about 15 s on the paper grid), so SAMM-IRL against it trains one per iteration."""

    name = "learned"
    Params = LearnedParams
    faces = frozenset({"tabular"})
    adaptive = True
    summary = "the optimal adversary of the agent's policy learned by DQN in its MDP (ATLA)"
    #: the ``env.reward_on`` settings it can attack under: its MDP pays -R(true state)
    #: (:class:`~neural_samm.rl.deep.adversary.AdversaryMDPEnv`), which is the agent's reward
    #: only when the agent is paid on the true state
    reward_settings: ClassVar[frozenset[str]] = frozenset({"true_state"})

    def _attack(self, samdp, *, policy, reward, values, q, reward_on) -> PerturbationKernel:
        from .deep import DQNConfig
        from .deep.adversary import learn_adversary

        if reward_on not in self.reward_settings:
            raise ValueError("the learned adversary is paid the agent's reward on the true "
                             "state, negated: it needs reward_on='true_state'")
        frames = self.params.frames  # epsilon decays over 30% of them, as in the preset
        cfg = DQNConfig.grid(frames=frames, eps_frames=max(256, round(0.3 * frames)),
                             init_random_frames=min(512, 256 * (frames // 2560)),
                             seed=self.params.dqn_seed)
        return learn_adversary(samdp, require(policy, "the agent's policy", "learned"),
                               require(reward, "the agent's reward", "learned"),
                               config=cfg).kernel
