"""Inverse RL: Max-Margin IRL (Algorithm 1) and SAMM-IRL (Algorithm 3)."""

from .max_margin import MarginStep, max_margin_step, mixture_weights, projection_step
from .samm import (
    ADVERSARY_MODES,
    EXPECTATIONS,
    QP_KINDS,
    SELECTIONS,
    IRLIteration,
    IRLResult,
    max_margin_irl,
    samm_irl,
)
from .solvers import INNER_SOLVERS, SOLVER_KINDS, InnerSolver, make_inner_solver

__all__ = [
    "ADVERSARY_MODES",
    "EXPECTATIONS",
    "INNER_SOLVERS",
    "QP_KINDS",
    "SELECTIONS",
    "SOLVER_KINDS",
    "IRLIteration",
    "IRLResult",
    "InnerSolver",
    "MarginStep",
    "make_inner_solver",
    "max_margin_irl",
    "max_margin_step",
    "mixture_weights",
    "projection_step",
    "samm_irl",
]
