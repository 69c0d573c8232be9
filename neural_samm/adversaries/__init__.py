"""Adversaries: none, uniform ("Uniform"), goal-distance ("RS"), critic, optimal."""

from .base import Adversary
from .critic import CRITIC_MODES, CriticAdversary
from .optimal import OptimalAdversary, OptimalAdversaryResult, solve_optimal_adversary
from .registry import ADVERSARY_KINDS, make_adversary
from .simple import GoalDistanceAdversary, NoAdversary, RandomAdversary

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
]
