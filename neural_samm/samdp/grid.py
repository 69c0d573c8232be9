"""Grid worlds: the paper's 5 x 5 experiment (Section 5.1, Appendix B) and random grids.

A :class:`GridWorld` is a plain spec; :meth:`GridWorld.build` turns it into a
:class:`~neural_samm.samdp.TabularSAMDP` with vectorised torch code (a 1000 x 1000 grid
builds in about a second).

Conventions:

- State ``s = row * cols + col``; row 0 is the top.
- Actions ``0 up, 1 down, 2 left, 3 right`` (``ACTION_NAMES``); a move into a wall stays put.
- With probability ``slip`` the agent moves in one of the three other directions instead
  (``slip / 3`` each).
- The goal is absorbing (it keeps paying its reward) unless ``terminal_goal`` is set, in
  which case the episode ends there.
- B(s) is s and its shifts by 1..r cells up, down, left and right, clipped at the walls
  (Appendix B.2), duplicates removed. With ``perturb_goal=False`` the goal cell cannot be
  perturbed (B(goal) = {goal}); other cells may still be shown as the goal.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from ..rng import resolve
from .tabular import TabularSAMDP

__all__ = ["ACTION_NAMES", "MOVES", "OBSERVATION_MODES", "GridWorld", "paper_grid",
           "random_grid"]

ACTION_NAMES = ("up", "down", "left", "right")
MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))
OBSERVATION_MODES = ("index", "coords", "one_hot", "image")
Cell = tuple[int, int]


def _cell(value, name: str) -> Cell:
    try:
        r, c = value
        if isinstance(r, bool) or isinstance(c, bool):
            raise TypeError
        return int(r), int(c)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a [row, col] pair of ints, got {value!r}") from None


@dataclass(frozen=True)
class GridWorld:
    """Spec of a grid-world SA-MDP.

    Args:
        rows, cols: grid size (each >= 1, at least 2 cells).
        goal: ``(row, col)`` of the goal.
        danger: cells of the danger zones (a feature; they do not end the episode).
        initial: ``((row, col, prob), ...)``, the initial distribution P0 (sums to 1).
        slip: probability of moving in another direction, in [0, 1).
        gamma: discount factor in [0, 1).
        perturb_radius: r >= 0, the largest shift the adversary may apply.
        perturb_goal: may the adversary perturb the goal cell.
        terminal_goal: end the episode at the goal instead of making it absorbing.

    Examples:
        >>> g = GridWorld(rows=3, cols=3, goal=(2, 2), initial=((0, 0, 1.0),))
        >>> m = g.build()
        >>> m.num_states, m.num_actions
        (9, 4)
        >>> m.perturbation_sets()[0]   # (0, 0): itself, down, right
        [0, 3, 1]
    """

    rows: int
    cols: int
    goal: Cell
    danger: tuple[Cell, ...] = ()
    initial: tuple[tuple[int, int, float], ...] = field(default=())
    slip: float = 0.0
    gamma: float = 0.9
    perturb_radius: int = 1
    perturb_goal: bool = True
    terminal_goal: bool = False

    def __post_init__(self) -> None:
        for name in ("rows", "cols", "perturb_radius"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"GridWorld.{name} must be an int, got {v!r}")
        if self.rows < 1 or self.cols < 1 or self.rows * self.cols < 2:
            raise ValueError(f"GridWorld needs rows, cols >= 1 and at least 2 cells; got "
                             f"rows={self.rows}, cols={self.cols}")
        if self.perturb_radius < 0:
            raise ValueError(f"GridWorld.perturb_radius must be >= 0, got {self.perturb_radius}")
        goal = _cell(self.goal, "GridWorld.goal")
        self._check_inside(goal, "goal")
        object.__setattr__(self, "goal", goal)
        danger = tuple(_cell(d, "GridWorld.danger entry") for d in self.danger)
        for d in danger:
            self._check_inside(d, "danger cell")
            if d == goal:
                raise ValueError(f"GridWorld.danger: cell {d} is the goal")
        if len(set(danger)) != len(danger):
            raise ValueError(f"GridWorld.danger lists a cell twice: {danger}")
        object.__setattr__(self, "danger", danger)
        initial = []
        for entry in self.initial:
            try:
                r, c, p = entry
            except (TypeError, ValueError):
                raise ValueError(f"GridWorld.initial entries must be [row, col, prob], "
                                 f"got {entry!r}") from None
            cell = _cell((r, c), "GridWorld.initial cell")
            self._check_inside(cell, "initial cell")
            if not float(p) > 0:
                raise ValueError(f"GridWorld.initial: probability of {cell} must be > 0, got {p}")
            initial.append((cell[0], cell[1], float(p)))
        if not initial:
            raise ValueError("GridWorld.initial is empty; give at least one [row, col, prob]")
        cells = [(r, c) for r, c, _ in initial]
        if len(set(cells)) != len(cells):
            raise ValueError(f"GridWorld.initial lists a cell twice: {cells}")
        total = sum(p for _, _, p in initial)
        if abs(total - 1.0) > 1e-6:
            raise ValueError(f"GridWorld.initial probabilities sum to {total:.6g}, not 1")
        object.__setattr__(self, "initial", tuple(initial))
        if not 0.0 <= float(self.slip) < 1.0:
            raise ValueError(f"GridWorld.slip must be in [0, 1), got {self.slip}")
        if not 0.0 <= float(self.gamma) < 1.0:
            raise ValueError(f"GridWorld.gamma must be in [0, 1), got {self.gamma}")

    def _check_inside(self, cell: Cell, what: str) -> None:
        r, c = cell
        if not (0 <= r < self.rows and 0 <= c < self.cols):
            raise ValueError(f"GridWorld: {what} {cell} is outside the {self.rows}x{self.cols} "
                             "grid")

    # ---------------------------------------------------------------- indexing
    @property
    def num_states(self) -> int:
        return self.rows * self.cols

    def state(self, row: int, col: int) -> int:
        """The state index of a cell."""
        self._check_inside((row, col), "cell")
        return row * self.cols + col

    @property
    def goal_state(self) -> int:
        return self.state(*self.goal)

    def coords(self, device: torch.device | str | None = None) -> Tensor:
        """``[S, 2]`` float64 ``(row, col)`` of every state."""
        s = torch.arange(self.num_states, device=device)
        return torch.stack([s // self.cols, s % self.cols], 1).to(torch.float64)

    def danger_mask(self, device: torch.device | str | None = None) -> Tensor:
        """``[S]`` bool, True on danger cells."""
        m = torch.zeros(self.num_states, dtype=torch.bool, device=device)
        if self.danger:
            m[torch.tensor([self.state(*d) for d in self.danger], device=device)] = True
        return m

    def observe(self, states: Tensor, mode: str = "coords") -> Tensor:
        """Observations of states: ``index [...]``, ``coords [..., 2]``, ``one_hot [..., S]``
        or ``image [..., 3, rows, cols]`` (channels: agent, goal, danger).

        A perturbed state is observed as the observation of nu(s): pass the shown states.
        """
        states = torch.as_tensor(states, dtype=torch.long)
        if mode == "index":
            return states
        if mode == "coords":
            return torch.stack([states // self.cols, states % self.cols], -1).to(torch.float32)
        if mode == "one_hot":
            return torch.nn.functional.one_hot(states, self.num_states).to(torch.float32)
        if mode == "image":
            img = torch.zeros(*states.shape, 3, self.rows * self.cols, device=states.device)
            img[..., 0, :] = torch.nn.functional.one_hot(states, self.num_states).float()
            img[..., 1, self.goal_state] = 1.0
            img[..., 2, :] = self.danger_mask(states.device).float()
            return img.reshape(*states.shape, 3, self.rows, self.cols)
        raise ValueError(f"observation mode must be one of {', '.join(OBSERVATION_MODES)}; "
                         f"got {mode!r}")

    def observation_table(self, mode: str = "coords", *, limit: int | None = None
                          ) -> Tensor | None:
        """Every state's observation, ``observe(arange(S), mode)`` (``[S, *obs]``), or
        ``None`` when it would hold more than ``limit`` entries (one-hot or image
        observations of a large grid: the caller then observes the states it needs)."""
        per_state = self.observe(torch.zeros((), dtype=torch.long), mode).numel()
        if limit is not None and self.num_states * max(1, per_state) > limit:
            return None
        return self.observe(torch.arange(self.num_states), mode)

    # ---------------------------------------------------------------- build
    def _shift(self, rc: Tensor, dr: int, dc: int) -> Tensor:
        r = (rc[:, 0] + dr).clamp(0, self.rows - 1)
        c = (rc[:, 1] + dc).clamp(0, self.cols - 1)
        return r * self.cols + c

    def build(self, device: torch.device | str | None = None) -> TabularSAMDP:
        """The :class:`TabularSAMDP` of this grid (vectorised; O(S) memory)."""
        S, goal = self.num_states, self.goal_state
        s = torch.arange(S, device=device)
        rc = torch.stack([s // self.cols, s % self.cols], 1)
        moved = torch.stack([self._shift(rc, dr, dc) for dr, dc in MOVES], 1)  # [S, 4]
        if self.slip > 0:
            # outcome m = the direction actually taken; intended with 1 - slip
            next_state = moved.unsqueeze(1).expand(S, 4, 4).clone()
            prob = torch.full((4, 4), self.slip / 3, dtype=torch.float64, device=device)
            prob.fill_diagonal_(1.0 - self.slip)
            prob = prob.unsqueeze(0).expand(S, 4, 4).clone()
        else:
            next_state = moved.unsqueeze(2).clone()
            prob = torch.ones(S, 4, 1, dtype=torch.float64, device=device)
        next_state[goal] = goal  # absorbing; with terminal_goal the row is never used
        initial = torch.zeros(S, dtype=torch.float64, device=device)
        for r, c, p in self.initial:
            initial[self.state(r, c)] += p
        initial /= initial.sum()
        ps, pm = self._perturbation_sets(rc)
        terminal = torch.zeros(S, dtype=torch.bool, device=device)
        if self.terminal_goal:
            terminal[goal] = True
        return TabularSAMDP(next_state.contiguous(), prob.contiguous(), initial,
                            float(self.gamma), ps, pm, terminal)

    def _perturbation_sets(self, rc: Tensor) -> tuple[Tensor, Tensor]:
        S = rc.shape[0]
        s = torch.arange(S, device=rc.device)
        cands = [s]
        # a shift clamps at the border (_shift), so shifts beyond max(rows, cols) - 1 add no
        # cell: B(s) is the same set, and a huge radius allocates nothing
        for k in range(1, min(self.perturb_radius, max(self.rows, self.cols) - 1) + 1):
            cands += [self._shift(rc, k * dr, k * dc) for dr, dc in MOVES]
        ps = torch.stack(cands, 1)  # [S, J]
        pm = ~_repeats(ps)
        if not self.perturb_goal:
            pm[self.goal_state, 1:] = False
        ps = torch.where(pm, ps, s.unsqueeze(1))
        return ps, pm


def paper_grid(**overrides) -> GridWorld:
    """The paper's 5 x 5 grid world (Section 5.1, Appendix B).

    The paper fixes the size, the goal (4, 4), gamma = 0.9 (Table 3) and shifts of one cell
    up/down/left/right (Appendix B.2). It does not give the danger cells, P0 or the slip;
    this library chooses (and documents in ``docs/paper_grid.md``):

    - danger cells (1, 1), (1, 3), (3, 2): they sit on the direct routes to the goal from the
      initial cells, so the expert must trade path length against risk;
    - P0: (0, 0) with 0.4, (0, 4), (4, 0) and (2, 0) with 0.2 each ("multiple initial states
      with different probabilities");
    - deterministic moves (slip 0), perturbation radius 1, an absorbing goal;
    - ``perturb_goal=False``: the adversary may show the goal elsewhere but cannot hide it
      from an agent standing on it (otherwise RS/critic erase the goal feature from every
      believed trajectory; see ``../shared/notes/algorithms.md``).

    Keyword arguments override any field.
    """
    spec = dict(rows=5, cols=5, goal=(4, 4), danger=((1, 1), (1, 3), (3, 2)),
                initial=((0, 0, 0.4), (0, 4, 0.2), (4, 0, 0.2), (2, 0, 0.2)), slip=0.0,
                gamma=0.9, perturb_radius=1, perturb_goal=False, terminal_goal=False)
    spec.update(overrides)
    return GridWorld(**spec)


def random_grid(rows: int, cols: int, n_danger: int, seed: int | None = None, *,
                n_initial: int = 4, generator: torch.Generator | None = None,
                **overrides) -> GridWorld:
    """A random grid for held-out and scaling work.

    The goal, ``n_danger`` danger cells and ``n_initial`` initial cells (random weights) are
    drawn without overlap from ``generator``, or from a ``torch.Generator`` seeded with
    ``seed`` (one of the two is required; :mod:`neural_samm.rng`). Other fields take the
    :class:`GridWorld` defaults unless overridden.
    """
    S = rows * cols
    if n_danger < 0 or n_initial < 1 or 1 + n_danger + n_initial > S:
        raise ValueError(f"random_grid: cannot place 1 goal, {n_danger} danger and "
                         f"{n_initial} initial cells on a {rows}x{cols} grid")
    if seed is None and generator is None:
        raise ValueError("random_grid needs seed= or generator=")
    gen = resolve(seed, generator)
    if S <= 1_000_000:
        cells = torch.randperm(S, generator=gen)[: 1 + n_danger + n_initial].tolist()
    else:  # avoid an O(S) permutation for huge grids
        cells: list[int] = []
        while len(cells) < 1 + n_danger + n_initial:
            c = int(torch.randint(S, (1,), generator=gen))
            if c not in cells:
                cells.append(c)
    rc = [(c // cols, c % cols) for c in cells]
    weights = torch.rand(n_initial, generator=gen, dtype=torch.float64) + 0.5
    weights = (weights / weights.sum()).tolist()
    weights[-1] = 1.0 - sum(weights[:-1])
    initial = tuple((r, c, p) for (r, c), p in zip(rc[1 + n_danger:], weights, strict=True))
    spec = dict(rows=rows, cols=cols, goal=rc[0], danger=tuple(rc[1: 1 + n_danger]),
                initial=initial)
    spec.update(overrides)
    return GridWorld(**spec)


def _repeats(ps: Tensor) -> Tensor:
    """``[S, J]`` bool: whether ``ps[s, j]`` equals an entry of its row before column j. By a
    stable sort of each row (O(S J) memory; comparing every pair of columns took S J^2
    booleans, 8 GB on a 150 x 150 grid at radius 149): within a run of equal values the
    stable order keeps the earliest column first, and every later one repeats it."""
    values, order = torch.sort(ps, dim=1, stable=True)
    later = torch.zeros_like(ps, dtype=torch.bool)
    later[:, 1:] = values[:, 1:] == values[:, :-1]
    return torch.zeros_like(later).scatter_(1, order, later)
