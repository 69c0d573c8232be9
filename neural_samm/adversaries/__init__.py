"""Adversaries: none, uniform ("Uniform"), goal-distance ("RS"), critic, optimal, and the
optimal adversary of a fixed policy learned by DQN in its MDP (``adversary.kind: learned``:
a kind of this registry that lives and registers in :mod:`neural_samm.rl`, beside its learner
:mod:`neural_samm.rl.deep.adversary`).

One class per kind (:class:`Adversary`), registered by name in
:data:`neural_samm.registry.ADVERSARIES` (:mod:`.registry`), with a tabular face (a kernel
nu(s_hat | s) on B(s)) and an environment face (an observation attack on grid or continuous
observations; :mod:`.env_attacks`, :mod:`.ball_attacks`, the TorchRL transform
:class:`ObservationAttack` and the gymnasium :class:`ObservationAttackWrapper`). The
environment pieces import TorchRL / gymnasium and are loaded on first use.
"""

from .._lazy import lazy_exports
from .base import FACES, Adversary, AdversaryParams
from .critic import CRITIC_MODES, CriticAdversary
from .optimal import OptimalAdversary, OptimalAdversaryResult, solve_optimal_adversary
from .registry import ADVERSARIES, kinds_for, make_adversary
from .simple import GoalDistanceAdversary, NoAdversary, RandomAdversary

#: environment-attack names, imported on first use (they import torchrl / gymnasium)
_LAZY = {
    **dict.fromkeys(("CriticAttack", "EnvAttack", "GridAttack", "KernelAttack", "NoAttack",
                     "Perturbation", "UniformSetAttack"), ".env_attacks"),
    **dict.fromkeys(("PGD_OBJECTIVES", "EpsBallAttack", "PGDAttack", "check_ball",
                     "project_ball"), ".ball_attacks"),
    "ObservationAttack": ".transform",
    "ObservationAttackWrapper": ".gym_wrappers",
}


__getattr__ = lazy_exports(__name__, _LAZY, globals())


__all__ = [
    "ADVERSARIES",
    "CRITIC_MODES",
    "FACES",
    "Adversary",
    "AdversaryParams",
    "CriticAdversary",
    "GoalDistanceAdversary",
    "NoAdversary",
    "OptimalAdversary",
    "OptimalAdversaryResult",
    "RandomAdversary",
    "kinds_for",
    "make_adversary",
    "solve_optimal_adversary",
    *_LAZY,
]
