"""Feature subsets for ablations: keep or drop named features of another feature map.

A subset is written as a spec string (the ``features.kind`` of a config)::

    paper_grid                          every feature of the base kind
    paper_grid[goal_reached,danger]     keep these, in this order
    paper_grid[-danger_zone]            drop these, keep the rest in the base's order

The paper's five features also answer to the short names of :data:`FEATURE_ALIASES`
(``goal``, ``horizontal``, ``vertical``, ``danger``, ``boundary``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from types import MappingProxyType
from typing import NamedTuple

import torch
from torch import Tensor

from .base import FeatureMap
from .grid import PAPER_FEATURE_NAMES, OneHotFeatures, PaperGridFeatures

__all__ = ["FEATURE_ALIASES", "FeatureSpec", "FeatureSubset", "feature_lipschitz_bounds",
           "parse_feature_spec", "resolve_feature_names", "select_features"]

#: Short names of the paper's five grid features (Section 5.1).
FEATURE_ALIASES = MappingProxyType({
    "goal": "goal_reached",
    "horizontal": "horizontal_direction",
    "vertical": "vertical_direction",
    "danger": "danger_zone",
    "boundary": "near_boundary",
})
assert set(FEATURE_ALIASES.values()) == set(PAPER_FEATURE_NAMES)

_SPEC = re.compile(r"^\s*(?P<kind>[A-Za-z_][A-Za-z0-9_]*)\s*(?:\[(?P<items>[^\[\]]*)\])?\s*$")
_NAME = re.compile(r"^[^\s,\[\]]+$")


class FeatureSpec(NamedTuple):
    """A parsed feature spec: the base kind and which of its features to use.

    ``keep`` is ``None`` for "all but ``drop``"; otherwise the names to keep, in order (and
    ``drop`` is empty). Names of ``paper_grid`` specs are canonical (aliases resolved).
    """

    kind: str
    keep: tuple[str, ...] | None
    drop: tuple[str, ...]

    @property
    def is_subset(self) -> bool:
        return self.keep is not None or bool(self.drop)


def resolve_feature_names(requested: Sequence[str], allowed: Sequence[str], *,
                          what: str = "features") -> tuple[str, ...]:
    """Canonical names of ``requested`` among ``allowed`` (aliases resolved).

    Raises:
        ValueError: a name neither allowed nor an alias of an allowed name (the message lists
            the allowed names and aliases), or a feature named twice.
    """
    allowed = tuple(allowed)
    out: list[str] = []
    for name in requested:
        canon = name if name in allowed else FEATURE_ALIASES.get(name)
        if canon is None or canon not in allowed:
            aliases = [f"{a}={t}" for a, t in FEATURE_ALIASES.items() if t in allowed]
            extra = f" (aliases: {', '.join(aliases)})" if aliases else ""
            raise ValueError(f"{what}: unknown feature {name!r}; allowed: "
                             f"{', '.join(allowed)}{extra}")
        if canon in out:
            raise ValueError(f"{what}: feature {canon!r} named twice")
        out.append(canon)
    return tuple(out)


def parse_feature_spec(spec: str, allowed: Sequence[str] | None = None) -> FeatureSpec:
    """Parse ``"kind"``, ``"kind[a,b]"`` (keep) or ``"kind[-a,-b]"`` (drop).

    Args:
        spec: the spec string.
        allowed: the base's feature names to check the names against; default
            :data:`~neural_samm.features.PAPER_FEATURE_NAMES` for ``paper_grid`` and no check
            for other kinds (their names depend on the grid: :func:`select_features` checks
            them against the built map).

    Raises:
        ValueError: a malformed spec (empty brackets, empty items, keep and drop mixed), an
            unknown or repeated name, or a drop list that drops every feature.

    Examples:
        >>> parse_feature_spec("paper_grid[-danger]")
        FeatureSpec(kind='paper_grid', keep=None, drop=('danger_zone',))
        >>> parse_feature_spec("paper_grid[goal, vertical]").keep
        ('goal_reached', 'vertical_direction')
    """
    if not isinstance(spec, str):
        raise ValueError(f"feature spec must be a string, got {spec!r}")
    m = _SPEC.match(spec)
    if m is None:
        raise ValueError(f"feature spec {spec!r} is not 'kind', 'kind[name,...]' (keep) or "
                         "'kind[-name,...]' (drop)")
    kind, items = m["kind"], m["items"]
    if items is None:
        return FeatureSpec(kind, None, ())
    parts = [p.strip() for p in items.split(",")]
    if not parts or any(not p or p == "-" for p in parts):
        raise ValueError(f"feature spec {spec!r}: empty feature name in the brackets")
    dropping = [p.startswith("-") for p in parts]
    if any(dropping) and not all(dropping):
        raise ValueError(f"feature spec {spec!r}: give either names to keep or names to drop "
                         "('-name'), not both")
    names = [p[1:].strip() if p.startswith("-") else p for p in parts]
    for n in names:
        if not _NAME.match(n):
            raise ValueError(f"feature spec {spec!r}: bad feature name {n!r}")
    if allowed is None and kind == "paper_grid":
        allowed = PAPER_FEATURE_NAMES
    if allowed is not None:
        names = list(resolve_feature_names(names, allowed, what=f"feature spec {spec!r}"))
        if all(dropping) and len(set(names)) == len(allowed):
            raise ValueError(f"feature spec {spec!r} drops every feature")
    elif len(set(names)) != len(names):
        raise ValueError(f"feature spec {spec!r}: a feature is named twice")
    if all(dropping):
        return FeatureSpec(kind, None, tuple(names))
    return FeatureSpec(kind, tuple(names), ())


def feature_lipschitz_bounds(feature_map: FeatureMap) -> tuple[float, ...] | None:
    """Certified per-feature Lipschitz constants L_i of ``feature_map`` (None if unknown).

    ``|phi_i(x) - phi_i(y)| <= L_i ||x - y||_2`` on the same domain as the map's own
    :meth:`~FeatureMap.lipschitz_bound`. A map may provide them by a
    ``feature_lipschitz_bounds()`` method; for the handcrafted grid maps (whose bounds hold
    over the grid's cells, at distance >= 1 apart) they are derived here: an indicator
    changes by at most 1 <= ||x - y||, and the paper's direction features are
    1/(C-1)- and 1/(R-1)-Lipschitz (see :class:`PaperGridFeatures`).
    """
    own = getattr(feature_map, "feature_lipschitz_bounds", None)
    if callable(own):
        return own()
    if isinstance(feature_map, PaperGridFeatures):
        per = {"goal_reached": 1.0, "horizontal_direction": 1 / max(feature_map.cols - 1, 1),
               "vertical_direction": 1 / max(feature_map.rows - 1, 1), "danger_zone": 1.0,
               "near_boundary": 1.0}
        return tuple(per[n] for n in feature_map.names)
    if isinstance(feature_map, OneHotFeatures):
        return (1.0,) * feature_map.dim
    return None


class FeatureSubset(FeatureMap):
    """The named features of another feature map: phi_S(obs) = phi(obs)[..., S].

    Reads the same observations as ``base`` (same ``obs_mode``); ``base`` is a submodule, so
    its parameters (if learned) are this map's parameters.

    Args:
        base: the full feature map.
        names: the features to keep, in the order given (aliases allowed).

    Lipschitz bound: a coordinate projection has norm 1, so the base's bound holds. When
    per-feature constants L_i are known (:func:`feature_lipschitz_bounds`),
    ``||phi_S(x) - phi_S(y)||^2 = sum_{i in S} |phi_i(x) - phi_i(y)|^2
    <= sum_{i in S} L_i^2 ||x - y||^2``. A base with a ``subset_lipschitz_bound(indices)``
    method (the learned encoders) certifies the kept rows directly. The bound is the
    smallest of those available.

    Examples:
        >>> from neural_samm.samdp import paper_grid
        >>> from neural_samm.features import PaperGridFeatures
        >>> sub = FeatureSubset(PaperGridFeatures(paper_grid()), ["goal", "danger"])
        >>> sub.names, round(sub.lipschitz_bound() ** 2, 6)
        (('goal_reached', 'danger_zone'), 2.0)
    """

    def __init__(self, base: FeatureMap, names: Sequence[str]):
        if not isinstance(base, FeatureMap):
            raise ValueError(f"FeatureSubset: base must be a FeatureMap, got {type(base)}")
        if isinstance(names, str):
            raise ValueError(f"FeatureSubset: names must be a sequence of names, got {names!r}")
        canon = resolve_feature_names(list(names), base.names,
                                      what=f"FeatureSubset of {type(base).__name__}")
        if not canon:
            raise ValueError("FeatureSubset: keep at least one feature")
        super().__init__(canon)
        self.base = base
        self.obs_mode = base.obs_mode
        self.register_buffer("index", torch.tensor([base.names.index(n) for n in canon],
                                                   dtype=torch.long), persistent=False)

    def forward(self, obs: Tensor) -> Tensor:
        return self.base(obs)[..., self.index]

    def feature_lipschitz_bounds(self) -> tuple[float, ...] | None:
        per = feature_lipschitz_bounds(self.base)
        return None if per is None else tuple(per[i] for i in self.index.tolist())

    def lipschitz_bound(self) -> float | None:
        per = self.feature_lipschitz_bounds()
        bounds = [self.base.lipschitz_bound(),
                  None if per is None else math.sqrt(sum(x * x for x in per))]
        subset_bound = getattr(self.base, "subset_lipschitz_bound", None)
        if callable(subset_bound):
            bounds.append(subset_bound(self.index.tolist()))
        bounds = [b for b in bounds if b is not None]
        return min(bounds) if bounds else None


def select_features(base: FeatureMap, keep: Sequence[str] | None = None,
                    drop: Sequence[str] = ()) -> FeatureMap:
    """``base`` itself when keeping everything, else a :class:`FeatureSubset` of it.

    ``keep`` (names in order) and ``drop`` (names to remove) are exclusive; names may be
    aliases. Raises ValueError on unknown names or when nothing would be left.
    """
    if keep is not None and drop:
        raise ValueError("select_features: give keep or drop, not both")
    what = f"features of {type(base).__name__}"
    if keep is not None:
        return FeatureSubset(base, resolve_feature_names(keep, base.names, what=what))
    if not drop:
        return base
    dropped = set(resolve_feature_names(drop, base.names, what=what))
    kept = [n for n in base.names if n not in dropped]
    if not kept:
        raise ValueError(f"{what}: dropping {sorted(dropped)} leaves no feature")
    return FeatureSubset(base, kept)
