"""Object worlds: grid worlds whose reward depends on coloured objects (after Levine et al. 2011).

An :class:`ObjectWorld` is a :class:`~neural_samm.samdp.GridWorld` (same dynamics, initial
distribution, perturbation sets B(s) and observation modes) with coloured objects placed on
some cells. The objects change nothing about the dynamics; they only define the *true*
reward. It is the testbed for "five features are not enough" (GitHub issue #4, item 5): the
paper's five handcrafted features (goal reached, horizontal / vertical direction to the goal,
danger zone, near boundary; :class:`neural_samm.features.PaperGridFeatures`) know the goal,
the danger cells and the walls but nothing about the objects, so no weighting of them can
express a reward that is laid out around the objects. A learned feature map (e.g. a CNN on
``image`` observations, which carry one channel per colour) or the "ideal" handcrafted
:meth:`ObjectWorld.distance_features` can.

Distance. ``d_c(s)`` is the Chebyshev (king-move) distance from cell s = (r, c) to the
nearest object of colour c: ``min over objects (r', c') of colour c of
max(|r - r'|, |c - c'|)``; it is +inf when there is no object of that colour. Chebyshev
distances are integers, so ``d_c(s) <= k`` for k = 1, 2, 3 are squares of side 3, 5, 7
centred on the objects.

Reward rule (exactly; ``goal_reward`` defaults to 1)::

    R(s) = -1 * [d_0(s) <= 3]  +  2 * [d_1(s) <= 2]  +  goal_reward * [s == goal]

Colours 2, 3, ... are distractors: they appear in the image but never in the reward.
This is Levine et al.'s rule made linear. Theirs is +1 within 3 of colour 0 AND within 2 of
colour 1, -1 within 3 of colour 0 only, 0 otherwise; it is a product of indicators, so not
in the span of the indicators themselves. The rule above agrees with theirs on every cell
except those within 2 of colour 1 but farther than 3 from colour 0, which get +2 instead of
0 (both: -1 + 2 = +1; colour 0 only: -1; neither: 0). The goal term keeps a goal for the
agent; the object terms also apply on the goal cell.

Linear span. Let ``distance_features()`` be the ``[S, n_colours * max_dist]`` indicators
``[d_c(s) <= k]`` for c = 0..n_colours-1 and k = 1..max_dist (column ``c * max_dist + k - 1``)
and ``ideal_features()`` those plus the goal indicator as the last column. Then
``true_reward() == ideal_features() @ true_reward_weights()`` exactly (no bias term needed:
``max_dist >= 3`` is enforced so both indicators in the rule are columns).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from ..rng import resolve
from .grid import GridWorld
from .tabular import TabularSAMDP

__all__ = ["OBJECT_REWARD_TERMS", "ObjectWorld", "random_objectworld"]

#: The reward rule's object terms: ``(colour, radius, weight)``, i.e.
#: ``R(s) += weight * [d_colour(s) <= radius]``; the goal term is ``goal_reward * [s == goal]``.
OBJECT_REWARD_TERMS: tuple[tuple[int, int, float], ...] = ((0, 3, -1.0), (1, 2, 2.0))
_MIN_MAX_DIST = max(k for _, k, _ in OBJECT_REWARD_TERMS)
_MIN_SIDE = 5

ObjectCell = tuple[int, int, int]


def _int(value, name: str) -> int:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an int, got {value!r}")
    try:
        as_int = int(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an int, got {value!r}") from None
    if as_int != value:
        raise ValueError(f"{name} must be an int, got {value!r}")
    return as_int


@dataclass(frozen=True)
class ObjectWorld(GridWorld):
    """A :class:`GridWorld` with coloured objects that define the true reward.

    Args:
        rows, cols, goal, danger, initial, slip, gamma, perturb_radius, perturb_goal,
            terminal_goal: as in :class:`GridWorld`, with ``rows, cols >= 5``.
        objects: ``((row, col, colour), ...)``, at most one object per cell, ``colour`` in
            ``[0, n_colours)``. Objects may sit on any cell (goal and danger included).
        n_colours: number of colours, >= 2 (colours 0 and 1 are in the reward, the others
            are distractors).
        goal_reward: the goal bonus in the true reward (finite; 0 for none).
        max_dist: the largest radius k of :meth:`distance_features`, >= 3.

    Raises:
        ValueError: naming the wrong field (``ObjectWorld.objects`` outside the grid, colour
            out of range, a cell twice; ``ObjectWorld.rows`` < 5; ...).

    Examples:
        >>> w = ObjectWorld(rows=5, cols=5, goal=(4, 0), initial=((0, 0, 1.0),),
        ...                 objects=((0, 0, 0), (4, 4, 1)))
        >>> w.true_reward().view(5, 5)[2].tolist()
        [-1.0, -1.0, 1.0, 1.0, 2.0]
        >>> w.observe(torch.tensor([0]), "image").shape   # agent, goal, danger, 2 colours
        torch.Size([1, 5, 5, 5])
    """

    objects: tuple[ObjectCell, ...] = ()
    n_colours: int = 2
    goal_reward: float = 1.0
    max_dist: int = _MIN_MAX_DIST

    def __post_init__(self) -> None:
        for name in ("rows", "cols"):
            v = getattr(self, name)
            if isinstance(v, int) and not isinstance(v, bool) and v < _MIN_SIDE:
                raise ValueError(f"ObjectWorld.{name} must be >= {_MIN_SIDE}, got {v}")
        super().__post_init__()
        n_colours = _int(self.n_colours, "ObjectWorld.n_colours")
        if n_colours < 2:
            raise ValueError(f"ObjectWorld.n_colours must be >= 2 (colours 0 and 1 define the "
                             f"reward), got {n_colours}")
        object.__setattr__(self, "n_colours", n_colours)
        max_dist = _int(self.max_dist, "ObjectWorld.max_dist")
        if max_dist < _MIN_MAX_DIST:
            raise ValueError(f"ObjectWorld.max_dist must be >= {_MIN_MAX_DIST} so the distance "
                             f"features span the reward, got {max_dist}")
        object.__setattr__(self, "max_dist", max_dist)
        try:
            goal_reward = float(self.goal_reward)
        except (TypeError, ValueError):
            raise ValueError(f"ObjectWorld.goal_reward must be a number, got "
                             f"{self.goal_reward!r}") from None
        if isinstance(self.goal_reward, bool) or not math.isfinite(goal_reward):
            raise ValueError(f"ObjectWorld.goal_reward must be a finite number, got "
                             f"{self.goal_reward!r}")
        object.__setattr__(self, "goal_reward", goal_reward)
        objects = []
        try:
            entries = tuple(self.objects)
        except TypeError:
            raise ValueError(f"ObjectWorld.objects must be a sequence of [row, col, colour], "
                             f"got {self.objects!r}") from None
        for entry in entries:
            try:
                r, c, colour = entry
            except (TypeError, ValueError):
                raise ValueError(f"ObjectWorld.objects entries must be [row, col, colour], "
                                 f"got {entry!r}") from None
            r = _int(r, f"ObjectWorld.objects entry {entry!r}: row")
            c = _int(c, f"ObjectWorld.objects entry {entry!r}: col")
            colour = _int(colour, f"ObjectWorld.objects entry {entry!r}: colour")
            if not (0 <= r < self.rows and 0 <= c < self.cols):
                raise ValueError(f"ObjectWorld.objects: object at {(r, c)} is outside the "
                                 f"{self.rows}x{self.cols} grid")
            if not 0 <= colour < n_colours:
                raise ValueError(f"ObjectWorld.objects: object at {(r, c)} has colour {colour}, "
                                 f"outside [0, {n_colours})")
            objects.append((r, c, colour))
        cells = [(r, c) for r, c, _ in objects]
        if len(set(cells)) != len(cells):
            dup = sorted({x for x in cells if cells.count(x) > 1})
            raise ValueError(f"ObjectWorld.objects: more than one object on cell(s) {dup}")
        object.__setattr__(self, "objects", tuple(objects))

    # ---------------------------------------------------------------- structure
    def grid(self) -> GridWorld:
        """The underlying :class:`GridWorld` (same dynamics, P0, B(s); no objects)."""
        return GridWorld(**{f.name: getattr(self, f.name) for f in fields(GridWorld)})

    def build(self, device: torch.device | str | None = None) -> TabularSAMDP:
        """The :class:`TabularSAMDP`; identical to ``self.grid().build(device)``."""
        return self.grid().build(device)

    @property
    def image_channels(self) -> int:
        """Channels of ``image`` observations: agent, goal, danger, then one per colour."""
        return 3 + self.n_colours

    def object_masks(self, device: torch.device | str | None = None) -> Tensor:
        """``[n_colours, S]`` bool: True on the cells holding an object of each colour."""
        m = torch.zeros(self.n_colours, self.num_states, dtype=torch.bool, device=device)
        for r, c, colour in self.objects:
            m[colour, r * self.cols + c] = True
        return m

    def nearest_distance(self, device: torch.device | str | None = None) -> Tensor:
        """``[S, n_colours]`` float64: Chebyshev distance to the nearest object of each colour
        (+inf where that colour has no object)."""
        rc = self.coords(device)
        d = torch.full((self.num_states, self.n_colours), math.inf, dtype=torch.float64,
                       device=device)
        for r, c, colour in self.objects:
            dist = torch.maximum((rc[:, 0] - r).abs(), (rc[:, 1] - c).abs())
            d[:, colour] = torch.minimum(d[:, colour], dist)
        return d

    # ---------------------------------------------------------------- features / reward
    def distance_feature_names(self) -> tuple[str, ...]:
        """Names of the :meth:`distance_features` columns, ``colour{c}_within_{k}``."""
        return tuple(f"colour{c}_within_{k}" for c in range(self.n_colours)
                     for k in range(1, self.max_dist + 1))

    def distance_features(self, device: torch.device | str | None = None) -> Tensor:
        """``[S, n_colours * max_dist]`` float64 indicators ``[d_c(s) <= k]``, k = 1..max_dist;
        column ``c * max_dist + (k - 1)``."""
        d = self.nearest_distance(device)  # [S, C]
        k = torch.arange(1, self.max_dist + 1, dtype=torch.float64, device=device)
        return (d.unsqueeze(2) <= k).to(torch.float64).reshape(self.num_states, -1)

    def goal_indicator(self, device: torch.device | str | None = None) -> Tensor:
        """``[S]`` float64, 1 at the goal."""
        g = torch.zeros(self.num_states, dtype=torch.float64, device=device)
        g[self.goal_state] = 1.0
        return g

    def ideal_features(self, device: torch.device | str | None = None) -> Tensor:
        """``[S, n_colours * max_dist + 1]``: :meth:`distance_features` then the goal
        indicator; the true reward is exactly linear in them (:meth:`true_reward_weights`)."""
        return torch.cat([self.distance_features(device),
                          self.goal_indicator(device).unsqueeze(1)], 1)

    def true_reward_weights(self, device: torch.device | str | None = None) -> Tensor:
        """``[n_colours * max_dist + 1]`` float64 w with ``ideal_features() @ w ==
        true_reward()``."""
        w = torch.zeros(self.n_colours * self.max_dist + 1, dtype=torch.float64, device=device)
        for colour, radius, weight in OBJECT_REWARD_TERMS:
            w[colour * self.max_dist + radius - 1] += weight
        w[-1] = self.goal_reward
        return w

    def true_reward(self, device: torch.device | str | None = None) -> Tensor:
        """``[S]`` float64, the true reward (module docstring):
        ``-[d_0 <= 3] + 2 [d_1 <= 2] + goal_reward [s == goal]``."""
        d = self.nearest_distance(device)
        R = self.goal_reward * self.goal_indicator(device)
        for colour, radius, weight in OBJECT_REWARD_TERMS:
            R = R + weight * (d[:, colour] <= radius).to(torch.float64)
        return R

    # ---------------------------------------------------------------- observations
    def observe(self, states: Tensor, mode: str = "coords") -> Tensor:
        """As :meth:`GridWorld.observe`, except ``image [..., 3 + n_colours, rows, cols]``:
        channels agent, goal, danger, then one per colour (1 on that colour's objects)."""
        if mode != "image":
            return super().observe(states, mode)
        states = torch.as_tensor(states, dtype=torch.long)
        base = super().observe(states, "image")  # [..., 3, rows, cols]
        masks = self.object_masks(states.device).to(base.dtype)
        masks = masks.reshape(self.n_colours, self.rows, self.cols)
        masks = masks.expand(*states.shape, self.n_colours, self.rows, self.cols)
        return torch.cat([base, masks], dim=-3)


def random_objectworld(rows: int, cols: int, n_objects: int, n_colours: int = 2, *,
                       seed: int | None = None, n_danger: int = 0, n_initial: int = 4,
                       generator: torch.Generator | None = None,
                       **overrides) -> ObjectWorld:
    """A random :class:`ObjectWorld`, reproducible from ``seed`` (a ``torch.Generator``
    seeded with it), or drawn from ``generator`` (one of the two is required;
    :mod:`neural_samm.rng`).

    The goal, ``n_danger`` danger cells, ``n_objects`` objects and ``n_initial`` initial
    cells (random weights in [0.5, 1.5), normalised) are drawn on distinct cells, so no object
    is on the goal, a danger cell or an initial cell. The first ``min(n_objects, n_colours)``
    objects take colours 0, 1, ... (every colour present when ``n_objects >= n_colours``);
    the rest take uniformly random colours. Other fields take the :class:`ObjectWorld`
    defaults unless overridden.
    """
    for name, v in (("rows", rows), ("cols", cols), ("n_objects", n_objects),
                    ("n_colours", n_colours), ("n_danger", n_danger),
                    ("n_initial", n_initial)):
        _int(v, f"random_objectworld: {name}")
    S = rows * cols
    needed = 1 + n_danger + n_objects + n_initial
    if rows < _MIN_SIDE or cols < _MIN_SIDE:
        raise ValueError(f"random_objectworld: rows and cols must be >= {_MIN_SIDE}, got "
                         f"rows={rows}, cols={cols}")
    if n_colours < 2:
        raise ValueError(f"random_objectworld: n_colours must be >= 2, got {n_colours}")
    if n_danger < 0 or n_objects < 0 or n_initial < 1 or needed > S:
        raise ValueError(f"random_objectworld: cannot place 1 goal, {n_danger} danger, "
                         f"{n_objects} object and {n_initial} initial cells on a {rows}x{cols} "
                         "grid")
    if seed is None and generator is None:
        raise ValueError("random_objectworld needs seed= or generator=")
    gen = resolve(seed, generator)
    cells = torch.randperm(S, generator=gen)[:needed].tolist()
    rc = [(s // cols, s % cols) for s in cells]
    goal, rest = rc[0], rc[1:]
    danger, rest = tuple(rest[:n_danger]), rest[n_danger:]
    obj_cells, init_cells = rest[:n_objects], rest[n_objects:]
    extra = torch.randint(n_colours, (max(n_objects - n_colours, 0),), generator=gen).tolist()
    colours = list(range(min(n_objects, n_colours))) + extra
    objects = tuple((r, c, k) for (r, c), k in zip(obj_cells, colours, strict=True))
    weights = torch.rand(n_initial, generator=gen, dtype=torch.float64) + 0.5
    weights = (weights / weights.sum()).tolist()
    weights[-1] = 1.0 - sum(weights[:-1])
    initial = tuple((r, c, p) for (r, c), p in zip(init_cells, weights, strict=True))
    spec = dict(rows=rows, cols=cols, goal=goal, danger=danger, initial=initial,
                objects=objects, n_colours=n_colours)
    spec.update(overrides)
    return ObjectWorld(**spec)
