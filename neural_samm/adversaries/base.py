"""The :class:`Adversary` interface: one class per kind, with both of its faces.

What a user calls "the critic" is one class here. It has

- a **tabular face**, :meth:`Adversary.attack`: the kernel nu(s_hat | s) on B(s) of an
  SA-MDP (for the adaptive kinds, against the agent's policy, reward or value tables),
  returned as a sparse :class:`~neural_samm.samdp.PerturbationKernel` (:meth:`kernel`
  gives the dense ``[S, S]`` matrix for small problems); every kernel is checked to stay
  inside B(s);
- an **environment face**, :meth:`Adversary.env_attack`: the strategy
  (:class:`~neural_samm.adversaries.env_attacks.EnvAttack`) that perturbs the observations
  of a running environment, on a grid's discrete sets B(s) (``grid=...``) or in an L-inf
  ball of continuous observations; :meth:`observation_attack` wraps it in the TorchRL
  transform, :meth:`attack_factory` builds that transform for a learner's own Q-network,
  and :class:`~neural_samm.adversaries.gym_wrappers.ObservationAttackWrapper` applies it to
  a gymnasium env.

A kind declares, once, on its class: ``name`` (the config name), ``Params`` (a pydantic
model of its config keys, ``adversary.<key>``, which the config schema validates through
:data:`neural_samm.registry.ADVERSARIES`), ``faces`` (where it applies) and ``needs``
(what its environment face must be given). Registering the class
(:mod:`.registry`) is the only other line a new kind needs.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import TYPE_CHECKING, ClassVar

import torch
from torch import Tensor

from ..config.base import ConfigModel
from ..rng import resolve
from ..samdp import GridWorld, PerturbationKernel, TabularSAMDP, check_reward_on

if TYPE_CHECKING:  # the environment face imports torchrl; tabular users do not pay for it
    from torch import nn

    from .env_attacks import EnvAttack
    from .transform import ObservationAttack

__all__ = ["ENV_CONTEXT", "EXPERT_SOLVES", "FACES", "Adversary", "AdversaryParams", "require"]

#: Where a kind applies: SA-MDP kernels, grid environments (discrete B(s)), environments
#: with continuous observations (an L-inf ball of radius ``eps`` in raw units).
FACES = ("tabular", "grid", "continuous")
#: What an environment face may be given besides the world (see :meth:`Adversary.env_attack`).
ENV_CONTEXT = ("q_network", "kernel", "env_fn")
#: How the jobs make this kind's expert (the best policy in the model the adversary defines):
#: ``clean`` value iteration, the ``best_response`` to its kernel against the clean expert,
#: or ``robust`` (RSO, Eq. 8: the policy meets its own optimal adversary).
EXPERT_SOLVES = ("clean", "best_response", "robust")


class AdversaryParams(ConfigModel):
    """The config keys of an adversary kind (none for this base model).

    A kind subclasses it with pydantic fields (the strict types of
    :mod:`neural_samm.config.fields`, a default, constraints and a ``description``); a field
    with ``json_schema_extra={"env": "continuous"}`` is read only by the continuous
    face, one with ``{"env": "discrete"}`` only by the tabular and grid faces, and the config
    refuses each elsewhere. Bad values raise :class:`~neural_samm.config.ConfigError` (a
    ``ValueError``) naming ``adversary.<key>`` and what is allowed.
    """

    section: ClassVar[str] = "adversary"


class Adversary(ABC):
    """Base class of every adversary kind (see the module docs).

    Subclasses set ``name`` and implement :meth:`_attack` (the tabular face). The
    environment face defaults to: on a grid, sampling the tabular kernel of the grid's
    SA-MDP (:class:`~neural_samm.adversaries.env_attacks.KernelAttack`; fine for every kind
    whose kernel does not depend on the agent); no continuous face. Adaptive kinds override
    :meth:`_grid_attack` / :meth:`_continuous_attack`.

    Constructor keywords are the kind's ``Params`` fields; ``self.params`` holds them
    validated.
    """

    name: ClassVar[str] = "adversary"
    Params: ClassVar[type[AdversaryParams]] = AdversaryParams
    #: where the kind applies (a subset of :data:`FACES`)
    faces: ClassVar[frozenset[str]] = frozenset({"tabular", "grid"})
    #: what its environment face needs from :data:`ENV_CONTEXT`
    needs: ClassVar[frozenset[str]] = frozenset()
    #: where one face needs something else than ``needs`` (``{"grid": {"kernel"}}``)
    needs_by_face: ClassVar[dict[str, frozenset[str]]] = {}
    #: the faces on which ``train-expert`` trains against this kind by alternating the
    #: learner's and the adversary's training (ATLA; :mod:`neural_samm.rl.deep.alternation`)
    #: although its environment face needs more than the learner's Q-network
    alternates_on: ClassVar[frozenset[str]] = frozenset()
    #: whether the kernel depends on the agent (policy, reward or value tables)
    adaptive: ClassVar[bool] = False
    #: how its expert is made (one of :data:`EXPERT_SOLVES`)
    expert: ClassVar[str] = "best_response"
    #: one line for listings and the generated config reference
    summary: ClassVar[str] = ""

    def __init__(self, **params):
        self.params = self.Params(**params)

    @classmethod
    def needs_on(cls, face: str) -> frozenset[str]:
        """What the environment face ``face`` (``grid`` or ``continuous``) must be given."""
        return cls.needs_by_face.get(face, cls.needs)

    @classmethod
    def build(cls, *, grid: GridWorld | None = None, **params) -> Adversary:
        """The adversary of a config: ``params`` are its ``Params`` keys; kinds that read the
        world (the goal, coordinates) take it from ``grid``."""
        return cls(**params)

    # ------------------------------------------------------------------ tabular face
    def attack(self, samdp: TabularSAMDP, *, policy: Tensor | None = None,
               reward: Tensor | None = None, values: Tensor | None = None,
               q: Tensor | None = None, reward_on: str = "true_state") -> PerturbationKernel:
        """The sparse kernel nu(. | s) of this adversary on ``samdp``.

        Adaptive kinds read ``policy [S, A]`` (an observation policy), ``reward [S]``,
        ``values [S]`` or ``q [S, A]``; ``reward_on`` says where the agent's reward is
        collected (``believed`` | ``true_state``).
        """
        if "tabular" not in self.faces:
            raise ValueError(f"the {self.name} adversary has no tabular face "
                             f"(it applies to: {', '.join(sorted(self.faces))})")
        kernel = self._attack(samdp, policy=policy, reward=reward, values=values, q=q,
                              reward_on=check_reward_on(reward_on))
        samdp.check_kernel(kernel)
        return kernel

    def kernel(self, samdp: TabularSAMDP, **context) -> Tensor:
        """The dense ``[S, S]`` kernel nu(s_hat | s) (small problems); see :meth:`attack`."""
        return self.attack(samdp, **context).dense()

    def induced_kernel(self, samdp: TabularSAMDP, q_table: Tensor) -> PerturbationKernel:
        """The tabular kernel this adversary's grid face applies to a greedy agent whose
        Q-network gives ``q_table [S, A]`` at every state's observation (e.g. a trained
        DQN expert; the learner of tabular IRL then meets the same attack)."""
        return self.attack(samdp)

    @abstractmethod
    def _attack(self, samdp: TabularSAMDP, *, policy, reward, values, q,
                reward_on) -> PerturbationKernel: ...

    # ------------------------------------------------------------------ environment face
    def env_attack(self, *, grid: GridWorld | None = None, obs_mode: str | None = None,
                   q_network: nn.Module | None = None, kernel: PerturbationKernel | None = None,
                   env_fn: Callable[[], object] | None = None, low=None, high=None,
                   seed: int | None = None,
                   generator: torch.Generator | None = None) -> EnvAttack:
        """The strategy that perturbs an environment's observations.

        Args:
            grid, obs_mode: a grid world and the environment's observation mode (the
                discrete face); without ``grid`` the continuous face (an L-inf ball).
            q_network: the agent's live Q-network ``[..., *obs] -> [..., A]`` (kinds that
                need it: the critic).
            kernel: a tabular kernel to sample (the optimal adversary against a fixed
                policy).
            env_fn: builds the clean environment (kinds that learn in it against a fixed
                ``q_network``: the learned adversary's continuous face).
            low, high: bounds of valid continuous observations.
            seed: seed of the attack's own generator.
            generator: the attack draws from this generator instead (it becomes the
                attack's ``generator``; :mod:`neural_samm.rng`).

        Raises:
            ValueError: the kind has no face for that world, or lacks an input it needs.
        """
        if grid is None and obs_mode is not None:
            raise ValueError(f"obs_mode={obs_mode!r} without a grid: pass grid= for the grid "
                             "face (no grid means continuous observations)")
        face = "grid" if grid is not None else "continuous"
        if face not in self.faces:
            raise ValueError(f"the {self.name} adversary cannot attack {face} observations "
                             f"(it applies to: {', '.join(sorted(self.faces))})")
        given = {"q_network": q_network, "kernel": kernel, "env_fn": env_fn}
        needs = self.needs_on(face)
        missing = [k for k in sorted(needs) if given[k] is None]
        if missing:
            raise ValueError(f"the {self.name} adversary's environment face needs "
                             f"{' and '.join(missing)}")
        if grid is not None:
            if obs_mode is None:
                raise ValueError(f"the {self.name} adversary on a grid needs obs_mode, the "
                                 "environment's observation mode")
            attack = self._grid_attack(grid, obs_mode, q_network=q_network, kernel=kernel,
                                       seed=seed)
        else:
            extra = {"env_fn": env_fn} if "env_fn" in needs else {}
            attack = self._continuous_attack(q_network=q_network, low=low, high=high,
                                             seed=seed, **extra)
        if generator is not None:  # every attack draws from its ``generator`` attribute
            attack.generator = resolve(None, generator)
        return attack

    def _grid_attack(self, grid: GridWorld, obs_mode: str, *, q_network, kernel,
                     seed) -> EnvAttack:
        from .env_attacks import KernelAttack

        if self.adaptive:
            raise NotImplementedError(f"{type(self).__name__} is adaptive and must define "
                                      "its own grid face (_grid_attack)")
        return KernelAttack(self.attack(grid.build()), grid, obs_mode, seed=seed,
                            name=self.name)

    def _continuous_attack(self, *, q_network, low, high, seed) -> EnvAttack:
        raise NotImplementedError(f"{type(self).__name__} declares a continuous face but "
                                  "does not define _continuous_attack")

    def observation_attack(self, **context) -> ObservationAttack:
        """:meth:`env_attack` as the TorchRL transform (keys as in
        :class:`~neural_samm.adversaries.transform.ObservationAttack`)."""
        from .transform import ObservationAttack

        keys = {k: context.pop(k) for k in ObservationAttack.KEY_ARGUMENTS if k in context}
        return ObservationAttack(self.env_attack(**context), **keys)

    def attack_factory(self, **context) -> Callable[[nn.Module], ObservationAttack]:
        """``q_network -> ObservationAttack``: the hook a learner (the DQN loop) calls with
        its own Q-network, so a critic reads the live weights; the other ``context`` is
        that of :meth:`env_attack`."""
        context.pop("q_network", None)

        def build(q_network: nn.Module) -> ObservationAttack:
            face = "grid" if context.get("grid") is not None else "continuous"
            needs_q = "q_network" in self.needs_on(face)
            return self.observation_attack(**context, q_network=q_network if needs_q else None)

        return build

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={v!r}" for k, v in self.params.model_dump().items())
        return f"{type(self).__name__}({fields})"


def require(value, what: str, adversary: str):
    """Raise a clear error when an adaptive adversary lacks an input it needs."""
    if value is None:
        raise ValueError(f"the {adversary} adversary needs {what}")
    return value
