"""Adversaries by config name: one class and one line here per kind."""

from __future__ import annotations

from ..samdp import GridWorld
from .base import Adversary
from .critic import CriticAdversary
from .optimal import OptimalAdversary
from .simple import GoalDistanceAdversary, NoAdversary, RandomAdversary

__all__ = ["ADVERSARY_KINDS", "make_adversary"]

_BUILDERS = {
    "none": lambda grid, **kw: NoAdversary(**kw),
    "uniform": lambda grid, **kw: RandomAdversary(**kw),
    "rs": lambda grid, **kw: GoalDistanceAdversary.from_grid(_need_grid(grid)),
    "critic": lambda grid, **kw: CriticAdversary(**kw),
    "optimal": lambda grid, **kw: OptimalAdversary(**kw),
}
ADVERSARY_KINDS = tuple(_BUILDERS)


def _need_grid(grid: GridWorld | None) -> GridWorld:
    if grid is None:
        raise ValueError("the 'rs' (goal-distance) adversary needs the grid (goal, coordinates)")
    return grid


def make_adversary(kind: str, *, grid: GridWorld | None = None, **kwargs) -> Adversary:
    """Build an adversary from its config name (``none``, ``uniform``, ``rs``, ``critic``,
    ``optimal``); ``kwargs`` go to the class (e.g. ``mode="q"`` for the critic)."""
    try:
        builder = _BUILDERS[kind]
    except KeyError:
        raise ValueError(f"adversary kind must be one of {', '.join(ADVERSARY_KINDS)}; "
                         f"got {kind!r}") from None
    return builder(grid, **kwargs)
