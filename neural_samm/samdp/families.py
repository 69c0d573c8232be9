"""Layout families: seeded generators of grid layouts, and the tune / report split.

A result measured on one grid is a result about that grid. A *family* draws layouts of one
kind (their size, danger cells, goal and start cells, objects) from a seed, so a method can
be chosen on some layouts and reported on others:

- :class:`GridFamily`: paper-style grids (Section 5.1: a goal, danger cells, several start
  cells with weights; the true reward on the paper's five features);
- :class:`ObjectWorldFamily`: object worlds (:class:`~neural_samm.samdp.ObjectWorld`:
  coloured objects whose rule, outside the span of the five features, defines the reward).

Layout ``i`` of a family is generated from a ``torch.Generator`` seeded with ``i`` only, so
it is the same on every machine and in every process. :class:`LayoutSplit` holds three
disjoint index ranges: ``pretrain`` (encoders trained across layouts learn there), ``tune``
(every choice of method, encoder, dimension, pretraining objective or hyper-parameter is
made there) and ``report`` (every reported number comes from there).
:meth:`LayoutSplit.check` refuses an index of one role where another is expected.

Examples:
    >>> fam = GridFamily(rows=(7, 10), n_danger=(3, 6))
    >>> g = fam.layout(1000)
    >>> 7 <= g.rows <= 10 and g.rows == g.cols and 3 <= len(g.danger) <= 6
    True
    >>> fam.layout(1000) == g
    True
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .grid import GridWorld
from .objectworld import ObjectWorld

__all__ = ["GOAL_PLACEMENTS", "LAYOUT_ROLES", "GridFamily", "LayoutSplit", "ObjectWorldFamily"]

#: where a family puts its goal: any cell, a corner, or on the outer ring
GOAL_PLACEMENTS = ("anywhere", "corner", "border")
#: the roles of layout indices (each index has at most one)
LAYOUT_ROLES = ("pretrain", "tune", "report")

IntRange = tuple[int, int]


def _range(value, name: str, low: int) -> IntRange:
    """An inclusive ``(lo, hi)`` of ints >= ``low`` (a single int means ``(v, v)``)."""
    if isinstance(value, int) and not isinstance(value, bool):
        value = (value, value)
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an int or an inclusive [lo, hi] pair; got "
                         f"{value!r}") from None
    if any(isinstance(v, bool) or not isinstance(v, int) for v in (lo, hi)) or lo > hi \
            or lo < low:
        raise ValueError(f"{name} must be ints with {low} <= lo <= hi; got {value!r}")
    return int(lo), int(hi)


def _draw(gen: torch.Generator, bounds: IntRange) -> int:
    lo, hi = bounds
    return lo + int(torch.randint(hi - lo + 1, (), generator=gen))


def _start_weights(gen: torch.Generator, n: int) -> list[float]:
    w = torch.rand(n, generator=gen, dtype=torch.float64) + 0.5
    w = (w / w.sum()).tolist()
    w[-1] = 1.0 - sum(w[:-1])
    return w


@dataclass(frozen=True)
class GridFamily:
    """Paper-style grid layouts: a goal, danger cells and weighted start cells.

    Args:
        rows: inclusive range of the number of rows (each >= 3).
        cols: inclusive range of the number of columns; ``None``: square grids.
        n_danger: inclusive range of the number of danger cells.
        n_initial: inclusive range of the number of start cells (weights uniform in
            [0.5, 1.5), normalised).
        goal: ``anywhere``, ``corner`` or ``border`` (see :data:`GOAL_PLACEMENTS`).
        slip, gamma, perturb_radius, perturb_goal, terminal_goal: as in
            :class:`~neural_samm.samdp.GridWorld`, the same for every layout.

    The goal, the danger cells and the start cells are distinct cells; every cell is
    reachable (danger cells do not block), so the goal is reachable from every start.
    """

    rows: IntRange = (7, 10)
    cols: IntRange | None = None
    n_danger: IntRange = (3, 6)
    n_initial: IntRange = (2, 4)
    goal: str = "anywhere"
    slip: float = 0.0
    gamma: float = 0.9
    perturb_radius: int = 1
    perturb_goal: bool = False
    terminal_goal: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "rows", _range(self.rows, "rows", 3))
        if self.cols is not None:
            object.__setattr__(self, "cols", _range(self.cols, "cols", 3))
        object.__setattr__(self, "n_danger", _range(self.n_danger, "n_danger", 0))
        object.__setattr__(self, "n_initial", _range(self.n_initial, "n_initial", 1))
        if self.goal not in GOAL_PLACEMENTS:
            raise ValueError(f"goal must be one of {', '.join(GOAL_PLACEMENTS)}; got "
                             f"{self.goal!r}")
        smallest = self.rows[0] * (self.rows[0] if self.cols is None else self.cols[0])
        if 1 + self.n_danger[1] + self.n_initial[1] > smallest:
            raise ValueError(f"a {self.rows[0]}-row layout has {smallest} cells: too few for "
                             f"1 goal, {self.n_danger[1]} danger and {self.n_initial[1]} start "
                             "cells")

    def _goal_cell(self, gen: torch.Generator, rows: int, cols: int) -> int:
        if self.goal == "corner":
            corners = [0, cols - 1, (rows - 1) * cols, rows * cols - 1]
            return corners[int(torch.randint(4, (), generator=gen))]
        if self.goal == "border":
            ring = [s for s in range(rows * cols)
                    if s // cols in (0, rows - 1) or s % cols in (0, cols - 1)]
            return ring[int(torch.randint(len(ring), (), generator=gen))]
        return int(torch.randint(rows * cols, (), generator=gen))

    def _cells(self, gen: torch.Generator) -> tuple[int, int, int, list[int], int]:
        """(rows, cols, goal, the other distinct cells in random order, n_danger)."""
        rows = _draw(gen, self.rows)
        cols = rows if self.cols is None else _draw(gen, self.cols)
        n_danger, n_initial = _draw(gen, self.n_danger), _draw(gen, self.n_initial)
        goal = self._goal_cell(gen, rows, cols)
        others = [s for s in torch.randperm(rows * cols, generator=gen).tolist() if s != goal]
        return rows, cols, goal, others[: n_danger + n_initial], n_danger

    def _spec(self, rows: int, cols: int, goal: int, cells: list[int], n_danger: int,
              gen: torch.Generator) -> dict:
        rc = [(s // cols, s % cols) for s in cells]
        starts = rc[n_danger:]
        weights = _start_weights(gen, len(starts))
        return dict(rows=rows, cols=cols, goal=(goal // cols, goal % cols),
                    danger=tuple(rc[:n_danger]),
                    initial=tuple((r, c, p) for (r, c), p in zip(starts, weights, strict=True)),
                    slip=self.slip, gamma=self.gamma, perturb_radius=self.perturb_radius,
                    perturb_goal=self.perturb_goal, terminal_goal=self.terminal_goal)

    def layout(self, index: int) -> GridWorld:
        """Layout ``index`` (>= 0) of the family: the same grid for the same index."""
        gen = _generator(index)
        return GridWorld(**self._spec(*self._cells(gen), gen))

    def layouts(self, indices) -> list[GridWorld]:
        return [self.layout(i) for i in indices]


@dataclass(frozen=True)
class ObjectWorldFamily(GridFamily):
    """Object-world layouts (:class:`~neural_samm.samdp.ObjectWorld`): a grid family plus
    ``n_objects`` coloured objects on distinct free cells; the first ``n_colours`` objects
    take colours 0, 1, ... (every colour of the reward rule present), the rest random
    colours. The true reward is the object rule of :class:`ObjectWorld`."""

    rows: IntRange = (10, 16)
    n_danger: IntRange = (0, 0)
    n_objects: IntRange = (6, 12)
    n_colours: int = 2

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "n_objects", _range(self.n_objects, "n_objects", 0))
        if self.rows[0] < 5 or (self.cols is not None and self.cols[0] < 5):
            raise ValueError("an object world needs rows and cols >= 5")
        if isinstance(self.n_colours, bool) or not isinstance(self.n_colours, int) \
                or self.n_colours < 2:
            raise ValueError(f"n_colours must be an int >= 2; got {self.n_colours!r}")

    def layout(self, index: int) -> ObjectWorld:
        gen = _generator(index)
        rows, cols, goal, cells, n_danger = self._cells(gen)
        n_objects = _draw(gen, self.n_objects)
        free = [s for s in range(rows * cols) if s != goal and s not in cells]
        order = torch.randperm(len(free), generator=gen).tolist()
        obj = [free[j] for j in order[:n_objects]]
        extra = torch.randint(self.n_colours, (max(n_objects - self.n_colours, 0),),
                              generator=gen).tolist()
        colours = list(range(min(n_objects, self.n_colours))) + extra
        spec = self._spec(rows, cols, goal, cells, n_danger, gen)
        return ObjectWorld(**spec, objects=tuple((s // cols, s % cols, k)
                                                 for s, k in zip(obj, colours, strict=True)),
                           n_colours=self.n_colours)


def _generator(index: int) -> torch.Generator:
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise ValueError(f"a layout index must be an int >= 0; got {index!r}")
    return torch.Generator().manual_seed(int(index))


@dataclass(frozen=True)
class LayoutSplit:
    """Disjoint half-open ranges of layout indices, one per role:

    - ``pretrain = [a, b)``: what encoders trained across layouts learn from;
    - ``tune = [c, d)``: where settings (method, encoder, dimension, objective,
      hyper-parameters) are compared and chosen;
    - ``report = [e, f)``: where every reported number comes from.

    No layout has two roles, so a choice is never made on the layouts it is scored on and
    an encoder is never scored on a layout it learned from.
    """

    pretrain: IntRange = (0, 20)
    tune: IntRange = (20, 40)
    report: IntRange = (1000, 1020)

    def __post_init__(self) -> None:
        for name in LAYOUT_ROLES:
            lo, hi = getattr(self, name)
            if any(isinstance(v, bool) or not isinstance(v, int) for v in (lo, hi)) \
                    or not 0 <= lo < hi:
                raise ValueError(f"layouts.{name} must be [lo, hi) with 0 <= lo < hi; got "
                                 f"{getattr(self, name)!r}")
            object.__setattr__(self, name, (int(lo), int(hi)))
        for i, first in enumerate(LAYOUT_ROLES):
            for second in LAYOUT_ROLES[i + 1:]:
                (a, b), (c, d) = getattr(self, first), getattr(self, second)
                if a < d and c < b:
                    raise ValueError(f"layouts.{first} {[a, b]} and layouts.{second} "
                                     f"{[c, d]} overlap: a layout has one role only")

    def indices(self, role: str) -> range:
        """The layout indices of ``role`` (``pretrain``, ``tune`` or ``report``)."""
        if role not in LAYOUT_ROLES:
            raise ValueError(f"role must be one of {', '.join(LAYOUT_ROLES)}; got {role!r}")
        return range(*getattr(self, role))

    def role_of(self, index: int) -> str | None:
        """The role of a layout index, or ``None`` (an index in no range)."""
        for role in LAYOUT_ROLES:
            lo, hi = getattr(self, role)
            if lo <= index < hi:
                return role
        return None

    def check(self, indices, role: str) -> None:
        """Raise ``ValueError`` unless every index is a ``role`` layout (pretraining on a
        tune or report layout is refused, tuning on a report layout, and so on)."""
        allowed = self.indices(role)
        bad = [i for i in indices if i not in allowed]
        if bad:
            raise ValueError(f"layouts {bad[:5]} are not {role} layouts "
                             f"(layouts.{role} = [{allowed.start}, {allowed.stop})): a "
                             f"{role} step may only use {role} layouts")
