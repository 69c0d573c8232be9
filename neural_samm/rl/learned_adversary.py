"""``adversary.kind: learned``: the optimal adversary of the agent's policy, learned by DQN
in the adversary's MDP (:mod:`neural_samm.rl.deep.adversary`; Zhang et al. 2021, ATLA)
instead of solved from the tables (``optimal``); on continuous observations (CartPole), the
adversary of a fixed deep victim learned as a PA-AD director over the victim's actions with
targeted PGD as its actor (:mod:`neural_samm.rl.deep.director`; Sun et al. 2022).

The kind lives in ``rl`` (layer 2), beside the learner it runs, not in ``adversaries``
(layer 1), which may not import ``rl``; :mod:`neural_samm.rl` registers it when imported
(``import neural_samm`` does), so configs name it like any other kind. A module apart from
:mod:`neural_samm.rl.deep` so that registering the kind does not import TorchRL: its attack
imports the deep learner when it runs.
"""

from __future__ import annotations

from typing import Annotated, ClassVar

from pydantic import Field, Strict

from ..adversaries.base import Adversary, require
from ..adversaries.critic import MAX_PGD_STEPS
from ..adversaries.simple import EpsParams
from ..config.fields import NonNegInt, PosInt
from ..samdp import PerturbationKernel

__all__ = ["SELECT_EPISODES", "LearnedAdversary", "LearnedParams"]

#: greedy episodes of the adversary's MDP per evaluation of its snapshots (tabular face)
SELECT_EPISODES = 32


class LearnedParams(EpsParams):
    """Config keys of the learned adversary."""

    frames: Annotated[int, Strict(), Field(ge=256, le=10_000_000)] = Field(
        20_480, description="DQN frames in the "
                           "adversary's MDP (grids: epsilon decays over 30% of them, the grid "
                           "DQN preset's other hyper-parameters, the best greedy snapshot of "
                           "evaluations after every tenth of them kept; continuous "
                           "observations: the CartPole preset's, epsilon over 16%)")
    dqn_seed: NonNegInt = Field(0, description="seed of the adversary's DQN and its MDP")
    pgd_steps: PosInt = Field(10, le=MAX_PGD_STEPS, json_schema_extra={"env": "continuous"},
                              description="steps of the targeted PGD that induces the "
                                          "director's action (continuous observations only)")


class LearnedAdversary(Adversary):
    """The optimal adversary nu*(pi) of the agent's policy, learned from episodes of the
    adversary's MDP by DQN over the B(s) choices (one-hot state observations), not solved
    from the tables: the check of a learned attack against the exact one
    (``benchmarks/learned_adversary.py``). Its expert best-responds to the adversary learned
    against the clean expert (one round of ATLA's alternation). Each tabular attack trains a
    DQN (about 12 s on the paper grid), so SAMM-IRL against it trains one per iteration.

    On a grid environment it samples a given kernel (the one learned against a fixed
    expert: ``neural-samm evaluate --attacks learned`` learns it from the model's greedy
    policy); ``train-expert`` on a grid trains against it by ATLA's alternation
    (:mod:`neural_samm.rl.deep.alternation`: the adversary re-learned against the
    learner at every checkpoint boundary)."""

    name = "learned"
    Params = LearnedParams
    faces = frozenset({"tabular", "grid", "continuous"})
    #: the continuous face learns in the clean env (``env_fn``) against a fixed victim
    #: (``q_network``): ``neural-samm evaluate --attacks learned`` provides both;
    #: ``train-expert`` on CartPole, whose victim is still learning, does not
    needs = frozenset({"q_network", "env_fn"})
    #: the grid face samples a kernel learned beforehand
    needs_by_face: ClassVar[dict[str, frozenset[str]]] = {"grid": frozenset({"kernel"})}
    alternates_on = frozenset({"grid"})
    adaptive = True
    summary = "the optimal adversary of the agent's policy learned by DQN in its MDP (ATLA)"
    #: the ``env.reward_on`` settings it can attack under: its MDP pays -R(true state)
    #: (:class:`~neural_samm.rl.deep.adversary.AdversaryMDPEnv`), which is the agent's reward
    #: only when the agent is paid on the true state
    reward_settings: ClassVar[frozenset[str]] = frozenset({"true_state"})

    def grid_config(self):
        """The :class:`~neural_samm.rl.deep.DQNConfig` of the tabular face: the grid preset
        at ``frames``, epsilon decaying over 30% of them, and the run's best greedy snapshot
        kept (:mod:`~neural_samm.rl.deep.selection`: ``SELECT_EPISODES`` episodes of the
        adversary's MDP after every tenth of the batches and at the end; episodes only, no
        table). One-hot observations of the true state (``learn_adversary``'s default).
        Chosen on the tune layouts 20, 21, 24 of the default family, DQN seeds 100-102
        (``benchmarks/learned_adversary.py --no-paper-grid --layouts 20 21 24 --seeds 100
        101 102 --variants kind one_hot_last coords_last``): the shortfall from the exact
        optimum was 0.148 mean / 0.490 max with coords observations and no selection, 0.016
        / 0.071 one-hot without selection, 0.007 / 0.014 one-hot with it."""
        from .deep import DQNConfig

        frames = self.params.frames
        batch = DQNConfig.grid().frames_per_batch
        batches = -(-frames // batch)
        return DQNConfig.grid(frames=frames, eps_frames=max(256, round(0.3 * frames)),
                              init_random_frames=min(512, 256 * (frames // 2560)),
                              select_every=batch * max(1, batches // 10),
                              select_episodes=SELECT_EPISODES, seed=self.params.dqn_seed)

    def _attack(self, samdp, *, policy, reward, values, q, reward_on) -> PerturbationKernel:
        from .deep.adversary import learn_adversary

        if reward_on not in self.reward_settings:
            raise ValueError("the learned adversary is paid the agent's reward on the true "
                             "state, negated: it needs reward_on='true_state'")
        return learn_adversary(samdp, require(policy, "the agent's policy", "learned"),
                               require(reward, "the agent's reward", "learned"),
                               config=self.grid_config()).kernel

    def _grid_attack(self, grid, obs_mode, *, q_network, kernel, seed):
        from ..adversaries.env_attacks import KernelAttack

        return KernelAttack(kernel, grid, obs_mode, seed=seed, name=self.name)

    def _continuous_attack(self, *, q_network, low, high, seed, env_fn):
        """The PA-AD director of the fixed ``q_network``, learned by DQN in ``env_fn()``'s
        env (:func:`~neural_samm.rl.deep.director.learn_director`; about 3 min for the
        default 20,480 CartPole frames on one core); ``seed`` is unused (the attack is
        deterministic; ``dqn_seed`` seeds the learning)."""
        from .deep import DQNConfig
        from .deep.director import learn_director

        frames = self.params.frames
        cfg = DQNConfig.cartpole(frames=frames, eps_frames=max(256, round(0.16 * frames)),
                                 init_random_frames=min(1024, 256 * (frames // 2560)),
                                 seed=self.params.dqn_seed)
        return learn_director(env_fn, q_network, self.params.eps, config=cfg,
                              pgd_steps=self.params.pgd_steps, low=low, high=high).attack
