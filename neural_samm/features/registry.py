"""Feature maps by config name: one class and one line here per kind."""

from __future__ import annotations

from ..samdp import GridWorld
from .base import FeatureMap
from .grid import OneHotFeatures, PaperGridFeatures

__all__ = ["FEATURE_KINDS", "make_features"]

_BUILDERS = {
    "paper_grid": PaperGridFeatures,
    "one_hot": OneHotFeatures,
}
FEATURE_KINDS = tuple(_BUILDERS)


def make_features(kind: str, grid: GridWorld) -> FeatureMap:
    """Build a feature map by its config name (``paper_grid``, ``one_hot``)."""
    try:
        return _BUILDERS[kind](grid)
    except KeyError:
        raise ValueError(f"features kind must be one of {', '.join(FEATURE_KINDS)}; "
                         f"got {kind!r}") from None
