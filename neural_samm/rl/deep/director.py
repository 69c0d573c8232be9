"""A learned adversary for a fixed deep victim on continuous observations: a director that
learns which action to induce, and PGD that induces it (PA-AD: Sun et al. 2022, "Who Is the
Strongest Enemy? Towards Optimal and Efficient Evasion Attacks in Deep RL", Section 4; the
adversary's MDP of a fixed victim as in ATLA, Zhang et al. 2021, Section 3).

Against a fixed greedy victim a(s_hat) = argmax_a Q(s_hat, a), every perturbation in the
L-inf ball B_eps(s) does one thing: it picks the action the victim takes. PA-AD splits the
adversary accordingly:

- the **director**, an RL agent in the adversary's MDP: its state is the true observation
  s, its action a target action k of the victim, its reward the victim's reward negated
  (with the victim's discount); it is learned here by DQN over the A targets
  (:func:`~neural_samm.rl.deep.train_dqn`), so it can plan: drive the cart one way for
  several steps rather than flip each action to the one that looks worst now;
- the **actor**, which finds s_hat in B_eps(s) making the victim take k: targeted PGD on the
  victim's Q-network (:meth:`~neural_samm.adversaries.ball_attacks.PGDAttack.perturb_towards`,
  the cross-entropy towards k; when PGD cannot reach k the victim takes whatever it takes on
  the s_hat found).

The myopic attack this must beat is the same PGD aimed at the worst clean action at every
step (``pgd_objective: target_cross_entropy``): a director that always picks
argmin_a Q(s, a) is exactly that attack, so the learned one can only lose to it by failing to
learn (``benchmarks/learned_adversary.py`` measures both on the shipped CartPole models).

Why a hand-written environment and not a TorchRL transform: the director's action replaces
the env's action (a transform cannot change the action space of the env below it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor, nn
from torchrl.data import OneHot
from torchrl.envs import EnvBase

from ...adversaries.ball_attacks import PGDAttack
from ...adversaries.env_attacks import EnvAttack, Perturbation, check_q_network
from .networks import action_count

__all__ = ["DirectorAttack", "DirectorEnv", "LearnedDirector", "learn_director"]

_FLAGS = ("done", "terminated", "truncated")


class DirectorEnv(EnvBase):
    """The adversary's MDP of a fixed greedy victim under an L-inf observation attack.

    Args:
        base: the victim's clean environment (unbatched, an ``"observation"`` key, discrete
            actions), e.g. TorchRL's ``GymEnv("CartPole-v1")``.
        victim: the victim's Q-network ``[..., *obs] -> [..., A]`` (held fixed).
        eps: the L-inf radius (raw observation units).
        pgd_steps: steps of the targeted PGD (the actor).
        low, high: optional bounds of valid observations.

    Keys: ``"observation"`` (the true one; the director sees it), ``"action"`` one-hot
    ``[A]`` (the target action), ``("next", "reward")`` = minus the victim's reward, and the
    base env's done flags.
    """

    batch_locked = True

    def __init__(self, base: EnvBase, victim: nn.Module, eps: float, *, pgd_steps: int = 10,
                 low=None, high=None) -> None:
        if not isinstance(base, EnvBase):
            raise ValueError(f"base must be a TorchRL EnvBase, got {type(base).__name__}")
        if base.batch_size.numel() != 1 or len(base.batch_size) > 0:
            raise ValueError(f"base must be an unbatched env; got batch size "
                             f"{tuple(base.batch_size)}")
        super().__init__(device="cpu", batch_size=torch.Size([]))
        self.base = base
        self.victim = check_q_network(victim)
        self.actor = PGDAttack(victim, eps, steps=pgd_steps, targeted=True, low=low, high=high)
        self._base_spec = base.action_spec
        self._A = action_count(self._base_spec)
        self._one_hot = isinstance(self._base_spec, OneHot)
        self.observation_spec = base.observation_spec.clone()
        self.action_spec = OneHot(self._A, shape=(self._A,))
        self.reward_spec = base.reward_spec.clone()
        self.done_spec = base.full_done_spec.clone()

    def _set_seed(self, seed: int | None) -> None:
        self.base.set_seed(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        out = self.base.reset()
        return out.select("observation", *_FLAGS, strict=False)

    def _victim_action(self, observation: Tensor, target: Tensor) -> Tensor:
        shown = self.actor.perturb_towards(observation.unsqueeze(0), target.view(1)).observation
        with torch.no_grad():
            return self.victim(shown)[0].argmax(-1)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        target = tensordict.get("action").to(torch.uint8).argmax(-1)
        a = self._victim_action(obs, target)
        action = (torch.nn.functional.one_hot(a, self._A).to(self._base_spec.dtype)
                  if self._one_hot else a.to(self._base_spec.dtype))
        nxt = self.base.step(TensorDict({"observation": obs, "action": action},
                                        batch_size=[])).get("next")
        out = nxt.select("observation", *_FLAGS, strict=False)
        out.set("reward", -nxt.get("reward"))
        return out


class DirectorAttack(EnvAttack):
    """The learned adversary's environment face: the director's greedy target action, then
    the targeted PGD that induces it (module docs).

    Args:
        director: the director's Q-network ``[..., *obs] -> [..., A]``.
        victim: the victim's Q-network (what PGD descends on).
        eps, pgd_steps, low, high: as in :class:`DirectorEnv`.
    """

    name = "learned"

    def __init__(self, director: nn.Module, victim: nn.Module, eps: float, *,
                 pgd_steps: int = 10, low=None, high=None):
        self.director = check_q_network(director)
        self.actor = PGDAttack(victim, eps, steps=pgd_steps, targeted=True, low=low, high=high)
        self.eps = self.actor.eps

    def perturb(self, observation: Tensor, state: Tensor | None = None) -> Perturbation:
        with torch.no_grad():
            target = self.director(observation).argmax(-1)
        return self.actor.perturb_towards(observation, target)

    def __repr__(self) -> str:
        return f"DirectorAttack(eps={self.eps}, pgd_steps={self.actor.steps})"


@dataclass(frozen=True)
class LearnedDirector:
    """What :func:`learn_director` returns: the ``attack`` (:class:`DirectorAttack`), the
    director's ``q_network`` and its training ``result``
    (:class:`~neural_samm.rl.deep.DQNResult`; its returns are the victim's, negated)."""

    attack: DirectorAttack
    q_network: nn.Module
    result: object


def learn_director(env_fn: Callable[[], EnvBase], victim: nn.Module, eps: float, *,
                   config=None, pgd_steps: int = 10, low=None, high=None,
                   progress: bool = False) -> LearnedDirector:
    """Learn the director of a fixed ``victim`` by DQN in :class:`DirectorEnv` over
    ``env_fn()``'s clean env (``config``: a :class:`~neural_samm.rl.deep.DQNConfig`,
    default the CartPole preset; the run returns the snapshot whose greedy evaluation hurt
    the victim most, the preset's selection rule read on the negated return)."""
    from .config import DQNConfig
    from .loop import train_dqn

    cfg = config or DQNConfig.cartpole()

    def make() -> DirectorEnv:
        return DirectorEnv(env_fn(), victim, eps, pgd_steps=pgd_steps, low=low, high=high)

    res = train_dqn(make, cfg, progress=progress, obs_kind="vector")
    attack = DirectorAttack(res.q_network, victim, eps, pgd_steps=pgd_steps, low=low,
                            high=high)
    return LearnedDirector(attack=attack, q_network=res.q_network, result=res)
