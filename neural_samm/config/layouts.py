"""``layouts``: a family of layouts and its tune / report split.

With ``env.kind: grid_family`` or ``objectworld_family`` the world is not one layout but a
family (``neural_samm.samdp.families``): layout ``i`` is generated from seed ``i``. The
family's generator keys live here, beside three disjoint index ranges: encoders trained
across layouts (``features.pretrain_on: tune``) learn from the ``pretrain`` layouts (whatever
the env kind), settings are chosen on ``tune`` layouts and numbers reported from ``report``
layouts; ``use`` says which of the last two a job runs.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import Field, model_validator

from .base import ConfigModel
from .errors import Issues
from .fields import Bool, Int, NonNegInt, listed

__all__ = ["FAMILY_DEFAULTS", "LAYOUT_ROLES", "LayoutsConfig"]

IntPair = Annotated[tuple[Int, Int], listed("an inclusive range [lo, hi]", length=2)]
IndexRange = Annotated[tuple[NonNegInt, NonNegInt],
                       listed("a half-open range of layout indices [lo, hi)", length=2)]
LayoutRole = Literal["tune", "report"]
LAYOUT_ROLES: tuple[str, ...] = ("pretrain", "tune", "report")
GoalPlacement = Literal["anywhere", "corner", "border"]

#: The family generator's defaults by world (``null`` keys take these).
FAMILY_DEFAULTS = {
    "grid": {"rows": (7, 10), "n_danger": (3, 6), "n_initial": (2, 4), "n_objects": (0, 0)},
    "objectworld": {"rows": (10, 16), "n_danger": (0, 0), "n_initial": (2, 4),
                    "n_objects": (6, 12)},
}
FAMILY_KEYS = ("rows", "cols", "n_danger", "n_initial", "goal", "n_objects")


class LayoutsConfig(ConfigModel):
    """``layouts``: the family generator (``rows`` .. ``n_objects``; ``null``: the world's
    default, :data:`FAMILY_DEFAULTS`) and the ``tune`` / ``report`` split."""

    section: ClassVar[str] = "layouts"

    rows: IntPair | None = Field(None, description="inclusive range of rows (null: 7-10 on "
                                                   "grids, 10-16 on object worlds)")
    cols: IntPair | None = Field(None, description="inclusive range of columns (null: square "
                                                   "layouts)")
    n_danger: IntPair | None = Field(None, description="inclusive range of danger cells (null: "
                                                       "3-6 on grids, 0 on object worlds)")
    n_initial: IntPair | None = Field(None, description="inclusive range of start cells (null: "
                                                        "2-4)")
    goal: GoalPlacement = Field("anywhere", description="where the goal is placed")
    n_objects: IntPair | None = Field(None, description="object worlds: inclusive range of "
                                                        "objects (null: 6-12)")
    pretrain: IndexRange = Field((0, 20), description="layouts [lo, hi) encoders trained "
                                                      "across layouts learn from")
    tune: IndexRange = Field((20, 40), description="layouts [lo, hi) settings are chosen on")
    report: IndexRange = Field((1000, 1020), description="layouts [lo, hi) numbers are "
                                                         "reported from")
    use: LayoutRole = Field("report", description="the layouts a family run uses")
    index: NonNegInt | None = Field(None, description="the one layout of an irl run (null: "
                                                      "the first of `use`)")
    transfer: Bool = Field(True, description="also score the recovered weights on the next "
                                             "layout of the same role (transfer_scc, "
                                             "transfer_evd)")

    @model_validator(mode="after")
    def _split(self) -> LayoutsConfig:
        issues = Issues(in_field=False)
        for role in LAYOUT_ROLES:
            lo, hi = getattr(self, role)
            if not lo < hi:
                issues.add((role,), f"[{lo}, {hi}) is empty; must be [lo, hi) with lo < hi")
        for i, first in enumerate(LAYOUT_ROLES):
            for second in LAYOUT_ROLES[i + 1:]:
                (a, b), (c, d) = getattr(self, first), getattr(self, second)
                if a < d and c < b:
                    issues.add((second,), f"[{c}, {d}) overlaps layouts.{first} [{a}, {b}): a "
                                          "layout has one role only")
        if self.index is not None:
            lo, hi = getattr(self, self.use)
            if not lo <= self.index < hi:
                issues.add(("index",), f"{self.index} is not a {self.use} layout "
                                       f"(layouts.{self.use} = [{lo}, {hi}))")
        for key in ("rows", "cols", "n_danger", "n_initial", "n_objects"):
            pair = getattr(self, key)
            if pair is not None and not 0 <= pair[0] <= pair[1]:
                issues.add((key,), f"{list(pair)} must be [lo, hi] with 0 <= lo <= hi")
        issues.raise_any()
        return self

    def family_spec(self, world: str) -> dict:
        """The generator keys for a ``grid`` or ``objectworld`` family (nulls resolved)."""
        spec = {k: getattr(self, k) for k in FAMILY_KEYS}
        for key, value in FAMILY_DEFAULTS[world].items():
            if spec[key] is None:
                spec[key] = value
        if world == "grid":
            spec.pop("n_objects")
        return spec

    def indices(self, role: str | None = None) -> range:
        """The layout indices of ``role`` (default ``use``)."""
        return range(*getattr(self, role or self.use))

    def run_index(self) -> int:
        """The layout of a one-layout run: ``index``, else the first of ``use``."""
        return self.index if self.index is not None else self.indices()[0]
