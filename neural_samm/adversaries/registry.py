"""Adversaries by config name: one class and one line here per kind.

The registry itself is :data:`neural_samm.registry.ADVERSARIES` (the config schema reads it
to validate ``adversary.kind`` and the kind's keys); this module fills it with the
built-in kinds (``learned``, which runs a deep learner, is registered by
:mod:`neural_samm.rl`, the layer that holds the learner). A new kind is a subclass of
:class:`~neural_samm.adversaries.Adversary` and one ``ADVERSARIES.register(name, cls)`` line
(here, or in user code before the config is parsed).
"""

from __future__ import annotations

from ..registry import ADVERSARIES
from ..samdp import GridWorld
from .base import Adversary
from .critic import CriticAdversary
from .optimal import OptimalAdversary
from .simple import GoalDistanceAdversary, NoAdversary, RandomAdversary

__all__ = ["ADVERSARIES", "kinds_for", "make_adversary"]

for _cls in (NoAdversary, RandomAdversary, GoalDistanceAdversary, CriticAdversary,
             OptimalAdversary):
    ADVERSARIES.register(_cls.name, _cls)


def make_adversary(kind: str, *, grid: GridWorld | None = None, **params) -> Adversary:
    """Build an adversary from its config name (``none``, ``uniform``, ``rs``, ``critic``,
    ``optimal``, ``learned``, or any registered kind); ``params`` are the kind's config keys (e.g.
    ``mode="q"`` for the critic), and kinds that read the world take ``grid``."""
    try:
        cls = ADVERSARIES[kind]
    except KeyError as exc:
        raise ValueError(str(exc)) from None
    return cls.build(grid=grid, **params)


def kinds_for(face: str, *, provided: frozenset[str] = frozenset()) -> tuple[str, ...]:
    """The registered kinds with a ``face`` (``tabular``, ``grid`` or ``continuous``) whose
    environment face needs nothing beyond ``provided`` (e.g. ``{"q_network"}`` for a DQN
    learner)."""
    out = []
    for name, cls in ADVERSARIES.items():
        if face in cls.faces and (face == "tabular" or cls.needs_on(face) <= provided):
            out.append(name)
    return tuple(out)
