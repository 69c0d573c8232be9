"""``env``: the world (the SA-MDP's dynamics, start distribution and perturbations)."""

from __future__ import annotations

import math
import warnings
from typing import Annotated, Any, ClassVar, Literal, get_args

from pydantic import Field, ValidationInfo, field_validator, model_validator

from ..samdp.operators import REWARD_ON, REWARD_ON_RENAMED
from .base import ConfigModel
from .errors import Issues
from .fields import Bool, Cell, Float, Int, NonNegInt, listed

__all__ = ["CONTINUOUS_ENV_KINDS", "ENV_KINDS", "INITIAL_SUM_TOL", "OBJECTWORLD_MIN_SIDE",
           "REWARD_ON", "EnvConfig"]

#: Environment kinds (``env.kind``): the paper's grid, a grid with coloured objects whose
#: reward the paper's features cannot express (``neural_samm.samdp.ObjectWorld``), or
#: gymnasium's CartPole-v1 (deep experts only: ``neural-samm train-expert``).
EnvKind = Literal["grid", "objectworld", "cartpole"]
ENV_KINDS: tuple[str, ...] = get_args(EnvKind)
#: Env kinds with continuous observations (adversary keys marked ``continuous`` apply there).
CONTINUOUS_ENV_KINDS: tuple[str, ...] = ("cartpole",)
#: Smallest side of an objectworld (``neural_samm.samdp.ObjectWorld``).
OBJECTWORLD_MIN_SIDE = 5
#: Tolerance on ``sum(p for r, c, p in env.initial) == 1``.
INITIAL_SUM_TOL = 1e-6
#: The grid keys a CartPole env does not use (they must stay at their defaults there).
GRID_KEYS = ("rows", "cols", "goal", "danger", "initial", "slip", "perturb_radius",
             "perturb_goal", "terminal_goal")

InitialState = Annotated[tuple[Int, Int, Annotated[Float, Field(gt=0)]],
                         listed("[row, col, probability]", length=3)]
GridObject = Annotated[tuple[Int, Int, NonNegInt], listed("[row, col, colour]", length=3)]


def _inside(issues: Issues, loc: tuple, cell: tuple[int, int], data: dict[str, Any]) -> bool:
    """Add an issue if ``cell`` lies outside the grid (when ``rows``/``cols`` are valid)."""
    rows, cols = data.get("rows"), data.get("cols")
    if rows is None or cols is None or (0 <= cell[0] < rows and 0 <= cell[1] < cols):
        return True
    issues.add(loc, f"{list(cell)} is outside the {rows}x{cols} grid; row must be in "
                    f"0..{rows - 1} and col in 0..{cols - 1}")
    return False


def _distinct_cells(issues: Issues, key: str, cells, data: dict[str, Any], what: str) -> None:
    """Each cell of ``env.<key>`` inside the grid, distinct and not the goal."""
    seen: dict[tuple[int, int], int] = {}
    goal = data.get("goal")
    for i, entry in enumerate(cells):
        cell = tuple(entry[:2])
        if not _inside(issues, (key, i), cell, data):
            continue
        if cell == goal:
            issues.add((key, i), f"{list(cell)} is the goal cell; {what} must differ from "
                                 "env.goal")
        elif cell in seen:
            issues.add((key, i), f"{list(cell)} duplicates env.{key}[{seen[cell]}]; {what} "
                                 "must be distinct")
        else:
            seen[cell] = i


class EnvConfig(ConfigModel):
    """``env``: the grid world (the SA-MDP's dynamics, start distribution and perturbations).

    Cells are ``(row, col)`` with ``(0, 0)`` the top-left corner. ``initial`` lists
    ``(row, col, probability)`` start states. The keys and their ranges are in
    ``docs/config.md``.
    """

    section: ClassVar[str] = "env"

    kind: EnvKind = Field("grid", description="the world: the paper's grid, an objectworld "
                          "(coloured objects define the true reward) or gymnasium's CartPole-v1 "
                          "(deep experts only)")
    rows: Int = Field(5, ge=2, description="grid rows")
    cols: Int = Field(5, ge=2, description="grid columns")
    goal: Cell = Field((4, 4), description="the goal cell [row, col], inside the grid")
    danger: Annotated[tuple[Cell, ...], listed("a list of cells [[row, col], ...]")] = Field(
        ((1, 1), (1, 3), (3, 2)),
        description="danger cells: inside the grid, distinct, not the goal")
    initial: Annotated[tuple[InitialState, ...],
                       listed("a list of [row, col, probability]",
                              empty="must list at least one [row, col, probability]")] = Field(
        ((0, 0, 0.4), (0, 4, 0.2), (4, 0, 0.2), (2, 0, 0.2)),
        description=f"start states [row, col, probability] (P0): distinct, not the goal, "
                    f"probabilities > 0 summing to 1 (within {INITIAL_SUM_TOL:g})")
    slip: Float = Field(0.0, ge=0, lt=1, description="probability that a move slips")
    gamma: Float = Field(0.9, ge=0, lt=1, description="discount factor")
    perturb_radius: NonNegInt = Field(1, description="the adversary's largest shift of an "
                                                     "observed state (cells), B(s)")
    perturb_goal: Bool = Field(False, description="may the adversary perturb an observation "
                                                  "of the goal?")
    terminal_goal: Bool = Field(False, description="does the episode end at the goal?")
    reward_on: Literal[REWARD_ON] = Field(
        "believed", description="the state the reward is computed on: the believed (shown) "
                                "state or the true one (the old spelling 'true' is read as "
                                "true_state, with a DeprecationWarning)")
    objects: Annotated[tuple[GridObject, ...], listed("a list of [row, col, colour]")] = Field(
        (), description="objectworld only: objects [row, col, colour] (the true reward rule of "
                        "neural_samm.samdp.ObjectWorld), one per cell")
    n_colours: Int = Field(2, ge=2, description="objectworld only: number of object colours")

    @field_validator("goal")
    @classmethod
    def _goal_inside(cls, goal: tuple[int, int], info: ValidationInfo) -> tuple[int, int]:
        issues = Issues(in_field=True)
        _inside(issues, ("goal",), goal, info.data)
        issues.raise_any()
        return goal

    @field_validator("danger", "initial")
    @classmethod
    def _cells_of_the_grid(cls, cells: tuple, info: ValidationInfo) -> tuple:
        issues = Issues(in_field=True)
        what = {"danger": "danger cells", "initial": "initial states"}[info.field_name]
        _distinct_cells(issues, info.field_name, cells, info.data, what)
        if info.field_name == "initial":
            total = math.fsum(p for _, _, p in cells)
            if abs(total - 1.0) > INITIAL_SUM_TOL:
                issues.add(("initial",), f"probabilities sum to {total:.10g}; they must sum "
                                         f"to 1 (within {INITIAL_SUM_TOL:g})")
        issues.raise_any()
        return cells

    @field_validator("reward_on", mode="before")
    @classmethod
    def _renamed_reward_on(cls, value: Any) -> Any:
        old = "true" if value is True else value  # YAML reads an unquoted true as a boolean
        if isinstance(old, str) and old in REWARD_ON_RENAMED:
            new = REWARD_ON_RENAMED[old]
            warnings.warn(f"env.reward_on: {old!r} is renamed {new!r}; the old spelling will "
                          "be refused in the next release", DeprecationWarning, stacklevel=2)
            return new
        return value

    @model_validator(mode="after")
    def _kind_keys(self) -> EnvConfig:
        issues = Issues(in_field=False)
        defaults = type(self).model_fields
        if self.kind == "cartpole":
            changed = [k for k in GRID_KEYS if getattr(self, k) != defaults[k].default]
            if changed:
                issues.add((changed[0],), f"grid keys are not used with env.kind cartpole "
                                          f"(given: {', '.join(changed)})")
        if self.kind != "objectworld":
            for key in ("objects", "n_colours"):
                if getattr(self, key) != defaults[key].default:
                    issues.add((key,), f"only used with env.kind objectworld; env.kind is "
                                       f"{self.kind!r}")
        else:
            self._objectworld_rules(issues)
        issues.raise_any()
        return self

    def _objectworld_rules(self, issues: Issues) -> None:
        if min(self.rows, self.cols) < OBJECTWORLD_MIN_SIDE:
            key = "rows" if self.rows < OBJECTWORLD_MIN_SIDE else "cols"
            issues.add((key,), f"an objectworld needs both >= {OBJECTWORLD_MIN_SIDE} (rows and "
                               f"cols), got {self.rows}x{self.cols}")
        if not self.objects:
            issues.add(("objects",), "an objectworld needs at least one [row, col, colour]")
        data = {"rows": self.rows, "cols": self.cols}
        seen: dict[tuple[int, int], int] = {}
        for i, (r, c, colour) in enumerate(self.objects):
            if colour >= self.n_colours:
                issues.add(("objects", i, 2), f"colour {colour} must be < env.n_colours "
                                              f"({self.n_colours})")
            if not _inside(issues, ("objects", i), (r, c), data):
                continue
            if (r, c) in seen:
                issues.add(("objects", i), f"{[r, c]} duplicates env.objects[{seen[r, c]}]; one "
                                           "object per cell")
            seen[r, c] = i
