"""An attack on a random fraction of the observations: :class:`IntermittentAttack`.

Adversarial training that mixes clean and attacked inputs (the clean and adversarial terms
of Goodfellow et al. 2015's objective, applied per observation): the agent trained under it
must act well on both, where training under the attack alone lets it co-adapt with the
attack and lose its clean return (``docs/results.md``, robust training on CartPole). The
DQN loop applies it when ``dqn.attack_fraction < 1`` (:func:`with_attack_fraction`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

from .env_attacks import EnvAttack, Perturbation, attack_generator

__all__ = ["IntermittentAttack", "with_attack_fraction"]


def _check_fraction(fraction) -> float:
    try:
        value = float(fraction)
    except (TypeError, ValueError):
        value = math.nan
    if isinstance(fraction, bool) or not 0 < value <= 1:
        raise ValueError(f"fraction must be a number in (0, 1], got {fraction!r}")
    return value


class IntermittentAttack(EnvAttack):
    """``attack`` on each observation with probability ``fraction``; the rest stay clean.

    Every observation of a batch (each entry of the leading ``[*B]`` dimensions, the last
    ``event_dims`` being one observation) is attacked independently with probability
    ``fraction``, drawn from this wrapper's own generator (the inner attack's draws are its
    own). Only the chosen observations are passed to ``attack`` (as one ``[N, *obs]``
    batch), so an attack that runs a Q-network runs it on fewer rows, and not at all when
    none is chosen. For grid attacks the shown state of a clean observation is its true
    state.

    Args:
        attack: the :class:`EnvAttack` applied to the chosen observations.
        fraction: probability in (0, 1] that an observation is attacked.
        event_dims: trailing dimensions of one observation (1: vectors; 3: images); grid
            attacks take the batch from the true states instead.
        seed: seed of the wrapper's generator.
        generator: that generator itself instead (:mod:`neural_samm.rng`).
    """

    def __init__(self, attack: EnvAttack, fraction: float, *, event_dims: int = 1,
                 seed: int | None = None, generator: torch.Generator | None = None):
        if not isinstance(attack, EnvAttack):
            raise ValueError(f"attack must be an EnvAttack, got {type(attack).__name__}")
        if isinstance(event_dims, bool) or not isinstance(event_dims, int) or event_dims < 0:
            raise ValueError(f"event_dims must be an int >= 0, got {event_dims!r}")
        self.attack = attack
        self.fraction = _check_fraction(fraction)
        self.event_dims = event_dims
        self.generator = attack_generator(seed, generator)
        self.needs_state = attack.needs_state
        self.is_grid = attack.is_grid
        self.name = f"intermittent_{attack.name}"

    def perturb(self, observation: Tensor, state: Tensor | None = None) -> Perturbation:
        if self.is_grid:
            if state is None:
                raise ValueError("IntermittentAttack over a grid attack needs the true "
                                 "states (the env's 'state' key)")
            state = torch.as_tensor(state, dtype=torch.long)
            batch = state.shape
        elif observation.dim() < self.event_dims:
            raise ValueError(f"IntermittentAttack: observation of shape "
                             f"{tuple(observation.shape)} has fewer than event_dims = "
                             f"{self.event_dims} dimensions")
        else:
            batch = observation.shape[:observation.dim() - self.event_dims]
        draw = torch.rand(batch, generator=self.generator, dtype=torch.float64)
        chosen = (draw < self.fraction).to(observation.device)
        out = observation.clone()
        shown = None if state is None or not self.is_grid else state.clone()
        if bool(chosen.any()):
            sub = self.attack.perturb(observation[chosen],
                                      None if state is None else state[chosen])
            out[chosen] = sub.observation
            if shown is not None:
                shown[chosen] = sub.shown_state.to(shown.device)
        return Perturbation(out, shown)

    def __repr__(self) -> str:
        return f"IntermittentAttack({self.attack!r}, fraction={self.fraction})"


def with_attack_fraction(adversary: Callable, fraction: float, *, seed: int) -> Callable:
    """``adversary`` (``q_network -> Transform``) with every
    :class:`~neural_samm.adversaries.ObservationAttack` it builds applying its attack to a
    ``fraction`` of the observations (:class:`IntermittentAttack`); ``adversary`` itself
    when ``fraction`` is 1. Every transform built draws from a generator seeded ``seed`` (+ its
    position in a ``Compose``), so the selection's fresh envs face the same draws."""
    fraction = _check_fraction(fraction)
    if fraction == 1.0:
        return adversary

    def build(q_network):
        from .transform import observation_attacks

        transform = adversary(q_network)
        attacks = observation_attacks(transform)
        if not attacks:
            raise ValueError(f"attack_fraction {fraction} needs an adversary transform that "
                             f"is an ObservationAttack; got {type(transform).__name__}")
        for i, t in enumerate(attacks):
            t.attack = IntermittentAttack(t.attack, fraction, seed=seed + i)
        return transform

    return build
