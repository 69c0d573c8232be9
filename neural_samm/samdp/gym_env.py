"""A gymnasium environment over a :class:`~neural_samm.samdp.GridWorld` spec.

:class:`GridGymEnv` is one grid, stepped from numpy copies of the grid's
:class:`~neural_samm.samdp.TabularSAMDP` tables, with the same semantics as the batched
TorchRL :class:`~neural_samm.samdp.GridEnv`:

- ``s_0 ~ P0``; at step t the agent in true state ``s_t`` takes ``a_t`` (``0 up, 1 down,
  2 left, 3 right``) and moves to ``s_{t+1} ~ P(. | s_t, a_t)``. The goal is always terminal.
- ``reward_timing="arrival"`` (the default, as FrozenLake and MiniGrid): the step pays
  ``r_t = R(s_{t+1})``, the reward of the cell arrived at, and arriving at the goal ends the
  episode there (``terminated=True`` with ``R(goal)``). The start cell's reward is never
  paid (an episode started on the goal pays ``R(goal)`` on its first step and ends). The
  discounted return from ``s_0`` is ``(V(s_0) - R(s_0)) / gamma`` in expectation, with V the
  tabular values of ``grid.build()`` (``terminal_goal=True``).
- ``reward_timing="departure"`` (the tabular convention, :class:`~neural_samm.samdp.GridEnv`
  and the exact solvers): the step pays ``r_t = R(s_t)``, the reward of the cell left, and
  the step taken *on* the goal pays ``R(goal)`` and returns ``terminated=True``; the
  discounted return from ``s_0`` is ``V(s_0)`` in expectation. ``docs/environments.md``
  gives both relations.
- ``truncated=True`` once ``max_steps`` steps have been taken (``None``: never).
- ``info["state"]`` is the true state index (the observation may be perturbed by a wrapper).

After ``import neural_samm`` (or :func:`register_envs`), ``gymnasium.make("neural_samm/Grid-v0",
**kwargs)`` builds it.

Examples:
    >>> env = GridGymEnv(rows=3, cols=3, goal=(2, 2), obs_mode="index")
    >>> obs, info = env.reset(seed=0)
    >>> obs, info["state"]
    (0, 0)
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import gymnasium
import numpy as np
import torch
from gymnasium import spaces

from .grid import ACTION_NAMES, GridWorld, paper_grid
from .registration import ENV_ID, register_envs
from .torch_env import (
    _OBS_TABLE_LIMIT,
    REWARD_TIMINGS,
    _check_max_steps,
    check_obs_mode,
    grid_reward,
    initial_cdf,
    transition_cdf,
)

__all__ = ["ENV_ID", "REWARD_TIMINGS", "GridGymEnv", "register_envs"]

_SPEC_FIELDS = ("rows", "cols", "goal", "danger", "initial", "slip", "gamma",
                "perturb_radius", "perturb_goal")


def _spec(grid: GridWorld | None, given: dict) -> GridWorld:
    given = {k: v for k, v in given.items() if v is not None}
    if grid is not None:
        if not isinstance(grid, GridWorld):
            raise ValueError(f"grid must be a GridWorld, got {type(grid).__name__}")
        if given:
            raise ValueError(f"give either grid or the spec fields, not both (got grid and "
                             f"{', '.join(sorted(given))})")
        return dataclasses.replace(grid, terminal_goal=True)
    if "rows" not in given and "cols" not in given:
        return paper_grid(**given, terminal_goal=True)
    rows, cols = given.get("rows", 5), given.get("cols", 5)
    spec = dict(goal=(rows - 1, cols - 1) if isinstance(rows, int) and isinstance(cols, int)
                else None, initial=((0, 0, 1.0),))
    spec.update(given)
    spec.update(rows=rows, cols=cols, terminal_goal=True)
    return GridWorld(**spec)


#: pixels per cell and the colours of the ``rgb_array`` picture
_CELL = 16
_RGB = {"free": (235, 235, 235), "danger": (214, 39, 40), "goal": (44, 160, 44),
        "agent": (31, 119, 180), "line": (90, 90, 90)}


class GridGymEnv(gymnasium.Env):
    """One grid-world SA-MDP as a gymnasium ``Env`` (see the module docstring).

    Spec: pass ``grid=GridWorld(...)`` or the fields ``rows, cols, goal, danger, initial,
    slip, gamma, perturb_radius, perturb_goal`` (``initial`` as ``((row, col, prob), ...)``).
    With none of them the spec is :func:`~neural_samm.samdp.paper_grid`. Without ``rows`` and
    ``cols`` the given fields override the paper grid's; with ``rows`` or ``cols`` (a new
    grid) the rest take :class:`GridWorld`'s defaults, the goal defaults to the bottom-right
    cell and P0 to the top-left cell. The goal is always terminal.

    Args:
        obs_mode: ``"index"`` (``Discrete(S)``), ``"coords"`` (``Box [2]`` float32
            ``(row, col)``), ``"one_hot"`` (``Box [S]``) or ``"image"`` (``Box [3, rows,
            cols]``, channels agent, goal, danger); values equal ``grid.observe(s, mode)``.
        reward: ``[S]`` per-state reward R(s) (default +1 goal, -1 danger, 0 elsewhere).
        max_steps: truncation horizon (default 100; ``None``: never).
        reward_timing: ``"arrival"`` (default: the step pays the reward of the cell arrived
            at and ends on arrival at the goal) or ``"departure"`` (the tabular convention:
            the step pays the reward of the cell left); see the module docs.
        render_mode: ``None``, ``"ansi"`` (a text picture: ``A`` agent, ``G`` goal,
            ``X`` danger) or ``"rgb_array"`` (``[rows * 16, cols * 16, 3]`` uint8: agent
            blue, goal green, danger red, free cells light grey, grid lines dark), for
            ``RecordVideo`` and notebooks. ``"human"`` is refused: there is no window
            backend; show the ``rgb_array`` frames instead.

    Attributes:
        grid, samdp: the spec (``terminal_goal=True``) and its tabular model.
        action_names: ``("up", "down", "left", "right")``.
        reward_table: ``[S]`` float64 numpy R(s).

    Raises:
        ValueError: naming the field (a spec field, ``obs_mode``, ``reward``, ``max_steps``,
            ``render_mode``, ``reward_timing``).
    """

    metadata: ClassVar[dict] = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}
    action_names = ACTION_NAMES

    def __init__(self, rows: int | None = None, cols: int | None = None, goal=None,
                 danger=None, initial=None, slip: float | None = None,
                 gamma: float | None = None, perturb_radius: int | None = None,
                 perturb_goal: bool | None = None, *, grid: GridWorld | None = None,
                 obs_mode: str = "coords", reward=None, max_steps: int | None = 100,
                 render_mode: str | None = None, reward_timing: str = "arrival") -> None:
        given = dict(rows=rows, cols=cols, goal=goal, danger=danger, initial=initial,
                     slip=slip, gamma=gamma, perturb_radius=perturb_radius,
                     perturb_goal=perturb_goal)
        self.grid = _spec(grid, given)
        self.obs_mode = check_obs_mode(obs_mode)
        self.max_steps = _check_max_steps(max_steps)
        if reward_timing not in REWARD_TIMINGS:
            raise ValueError(f"reward_timing must be one of {', '.join(REWARD_TIMINGS)}; got "
                             f"{reward_timing!r}")
        self.reward_timing = reward_timing
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of "
                             f"{', '.join(self.metadata['render_modes'])}; got {render_mode!r}")
        self.render_mode = render_mode
        self.samdp = self.grid.build()
        S, A, _ = self.samdp.next_state.shape
        self._num_states = S
        self.reward_table = grid_reward(self.grid, reward, dtype=torch.float64).numpy()
        self._next_state = self.samdp.next_state.numpy()  # [S, A, M]
        self._cdf = transition_cdf(self.samdp.prob).numpy()  # [S, A, M]
        support, init_cdf = initial_cdf(self.samdp.initial)
        self._init_support, self._init_cdf = support.numpy(), init_cdf.numpy()  # [K], [K]
        self._terminal = self.samdp.terminal.numpy()
        g = self.grid
        self.action_space = spaces.Discrete(A)
        if self.obs_mode == "index":
            self.observation_space = spaces.Discrete(S)
        elif self.obs_mode == "coords":
            self.observation_space = spaces.Box(
                low=np.zeros(2, np.float32),
                high=np.array([g.rows - 1, g.cols - 1], np.float32), dtype=np.float32)
        else:
            shape = (S,) if self.obs_mode == "one_hot" else (3, g.rows, g.cols)
            self.observation_space = spaces.Box(0.0, 1.0, shape=shape, dtype=np.float32)
        self._obs_table = None
        if self.obs_mode != "index" and S * int(np.prod(self.observation_space.shape)) \
                <= _OBS_TABLE_LIMIT:
            self._obs_table = g.observe(torch.arange(S), self.obs_mode).numpy()
        self._state = 0
        self._steps = 0

    # ---------------------------------------------------------------- helpers
    def _obs(self, state: int):
        if self.obs_mode == "index":
            return int(state)
        if self._obs_table is not None:
            return self._obs_table[state].copy()
        return self.grid.observe(torch.tensor(state), self.obs_mode).numpy()

    def _info(self) -> dict:
        return {"state": int(self._state), "step": self._steps}

    # ---------------------------------------------------------------- gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode at ``s_0 ~ P0`` (or ``options["state"]``, a state index)."""
        super().reset(seed=seed)
        if options and "state" in options:
            s = options["state"]
            if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or \
                    not 0 <= int(s) < self._num_states:
                raise ValueError(f"options['state'] must be a state index in "
                                 f"[0, {self._num_states}), got {s!r}")
            self._state = int(s)
        else:
            k = int(np.searchsorted(self._init_cdf, self.np_random.random(), side="right"))
            self._state = int(self._init_support[k])
        self._steps = 0
        return self._obs(self._state), self._info()

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action must be one of 0..{self.action_space.n - 1} "
                             f"({', '.join(ACTION_NAMES)}), got {action!r}")
        s, a = self._state, int(action)
        cdf = self._cdf[s, a]
        m = 0 if cdf.shape[0] == 1 else int(np.searchsorted(cdf, self.np_random.random(),
                                                             side="right"))
        if self.reward_timing == "departure" or self._terminal[s]:
            # the reward of the cell left (an arrival episode can only stand on the goal
            # when it started there: it pays R(goal) and ends, as on arrival)
            reward, terminated = float(self.reward_table[s]), bool(self._terminal[s])
            self._state = int(self._next_state[s, a, m])
        else:  # arrival: the reward of the cell arrived at, which may end the episode
            self._state = int(self._next_state[s, a, m])
            reward = float(self.reward_table[self._state])
            terminated = bool(self._terminal[self._state])
        self._steps += 1
        truncated = self.max_steps is not None and self._steps >= self.max_steps
        return self._obs(self._state), reward, terminated, truncated, self._info()

    def render(self):
        if self.render_mode == "rgb_array":
            return self._rgb()
        if self.render_mode != "ansi":
            return None
        g = self.grid
        danger = set(g.danger)
        lines = []
        for r in range(g.rows):
            row = []
            for c in range(g.cols):
                if g.state(r, c) == self._state:
                    row.append("A")
                elif (r, c) == g.goal:
                    row.append("G")
                elif (r, c) in danger:
                    row.append("X")
                else:
                    row.append(".")
            lines.append(" ".join(row))
        return "\n".join(lines) + "\n"

    def _rgb(self) -> np.ndarray:
        """``[rows * CELL, cols * CELL, 3]`` uint8 picture of the grid and the agent."""
        g = self.grid
        img = np.full((g.rows, g.cols, 3), _RGB["free"], np.uint8)
        for r, c in g.danger:
            img[r, c] = _RGB["danger"]
        img[g.goal] = _RGB["goal"]
        img[divmod(self._state, g.cols)] = _RGB["agent"]
        big = np.repeat(np.repeat(img, _CELL, 0), _CELL, 1)
        big[::_CELL, :] = _RGB["line"]
        big[:, ::_CELL] = _RGB["line"]
        return big
