"""Feature maps phi: observations -> [0, 1]^k, handcrafted and (later) learned."""

from .base import FeatureMap, feature_table
from .grid import PAPER_FEATURE_NAMES, OneHotFeatures, PaperGridFeatures
from .registry import FEATURE_KINDS, make_features

__all__ = [
    "FEATURE_KINDS",
    "PAPER_FEATURE_NAMES",
    "FeatureMap",
    "OneHotFeatures",
    "PaperGridFeatures",
    "feature_table",
    "make_features",
]
