"""Adversaries: none, uniform ("Uniform"), goal-distance ("RS"), critic, optimal.

The environment attacks (:mod:`.env_attacks`: the TorchRL ``ObservationAttack`` transform
and its strategies; :mod:`.gym_wrappers`: ``ObservationAttackWrapper``) are exported here
too, imported lazily so tabular users do not pay for importing TorchRL.
"""

from .._lazy import lazy_exports
from .base import Adversary
from .critic import CRITIC_MODES, CriticAdversary
from .optimal import OptimalAdversary, OptimalAdversaryResult, solve_optimal_adversary
from .registry import ADVERSARY_KINDS, make_adversary
from .simple import GoalDistanceAdversary, NoAdversary, RandomAdversary

#: environment-attack names, imported on first use (they import torchrl / gymnasium)
_LAZY = {
    **dict.fromkeys(
        ("ENV_ATTACK_KINDS", "PGD_OBJECTIVES", "CriticAttack", "EnvAttack", "EpsBallAttack",
         "GoalDistanceAttack", "GridAttack", "NoAttack", "ObservationAttack", "OptimalAttack",
         "PGDAttack", "Perturbation", "UniformSetAttack", "make_env_attack",
         "observation_attack_factory"), ".env_attacks"),
    "ObservationAttackWrapper": ".gym_wrappers",
}


__getattr__ = lazy_exports(__name__, _LAZY, globals())


__all__ = [
    "ADVERSARY_KINDS",
    "CRITIC_MODES",
    "Adversary",
    "CriticAdversary",
    "GoalDistanceAdversary",
    "NoAdversary",
    "OptimalAdversary",
    "OptimalAdversaryResult",
    "RandomAdversary",
    "make_adversary",
    "solve_optimal_adversary",
    *_LAZY,
]
